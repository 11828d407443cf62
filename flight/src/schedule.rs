//! The lockstep schedule: which loop runs at which plant step, derived from the rates alone,
//! so every process of a deployment computes the same one.

/// Which loop runs at which plant step. Plant step k covers [t_k, t_k+1), t_k = k·dt; the
/// position law runs when k is a multiple of `n_pos`, the inner loop when k is a multiple of
/// `n_att`, each on the state at t_k. Every process of a lockstep deployment uses this same
/// schedule, which is what makes it deterministic and equal to the in-process run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Plant step [s].
    pub dt: f64,
    /// Plant step [ns].
    pub dt_ns: u64,
    pub n_att: u64,
    pub n_pos: u64,
    /// Plant steps in the flight.
    pub steps: u64,
}

impl Schedule {
    pub fn new(rates: &crate::scenario::Rates, duration_s: f64) -> Self {
        Self {
            dt: 1.0 / rates.plant_hz as f64,
            dt_ns: 1_000_000_000 / rates.plant_hz as u64,
            n_att: (rates.plant_hz / rates.attitude_hz) as u64,
            n_pos: (rates.plant_hz / rates.position_hz) as u64,
            steps: (duration_s * rates.plant_hz as f64).round() as u64,
        }
    }
    /// t_k [s].
    #[inline]
    pub fn t(&self, k: u64) -> f64 {
        k as f64 * self.dt
    }
    #[inline]
    pub fn position_due(&self, k: u64) -> bool {
        k.is_multiple_of(self.n_pos)
    }
    #[inline]
    pub fn attitude_due(&self, k: u64) -> bool {
        k.is_multiple_of(self.n_att)
    }
    pub fn dt_pos(&self) -> f64 {
        self.n_pos as f64 * self.dt
    }
    pub fn dt_att(&self) -> f64 {
        self.n_att as f64 * self.dt
    }
}
