//! The lockstep schedule: which loop runs at which plant step, derived from the rates alone,
//! so every process of a deployment computes the same one.

use serde::{Deserialize, Serialize};
use vehicle::FieldError;

/// Loop rates. The plant rate must be a multiple of both loop rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Rates {
    /// The plant's integration step rate, a multiple of both loops' [Hz].
    #[serde(default = "d_plant")]
    pub plant_hz: u32,
    /// The attitude (inner) loop's rate [Hz].
    #[serde(default = "d_att")]
    pub attitude_hz: u32,
    /// The position (outer) loop's rate [Hz].
    #[serde(default = "d_pos")]
    pub position_hz: u32,
}
fn d_plant() -> u32 {
    1000
}
fn d_att() -> u32 {
    1000
}
fn d_pos() -> u32 {
    250
}
impl Default for Rates {
    fn default() -> Self {
        Self {
            plant_hz: d_plant(),
            attitude_hz: d_att(),
            position_hz: d_pos(),
        }
    }
}

impl Rates {
    pub fn validate(&self) -> Result<(), FieldError> {
        let (p, a, o) = (self.plant_hz, self.attitude_hz, self.position_hz);
        if !(10..=100_000).contains(&p) {
            return Err(FieldError::new(
                "plant_hz",
                format!("must be in [10, 100000], got {p}"),
            ));
        }
        if a == 0 || a > p || p % a != 0 {
            return Err(FieldError::new(
                "attitude_hz",
                format!("must divide the plant rate {p} Hz and not exceed it, got {a}"),
            ));
        }
        if o == 0 || o > a || p % o != 0 {
            return Err(FieldError::new(
                "position_hz",
                format!("must divide the plant rate {p} Hz and not exceed the attitude rate {a} Hz, got {o}"),
            ));
        }
        Ok(())
    }
}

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
    pub fn new(rates: &Rates, duration_s: f64) -> Self {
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

/// When a loop that runs every `n` plant steps is due: on the first sample at or past its
/// next step. In lockstep every due step's sample arrives (the plant waits for the chain), so
/// this is `k % n == 0`; in real time a topic holds the newest value and a consumer that was
/// kept off the CPU may see step k+1 without step k: the loop then runs on k+1 instead of
/// skipping a whole period. (The law still integrates with its nominal period: a run one
/// step late is off by 1/n of a period in its integral and derivative terms, as any
/// real-time jitter is.)
#[derive(Debug, Clone, Copy)]
pub struct Due {
    n: u64,
    next: u64,
}

impl Due {
    pub fn every(n: u64) -> Self {
        Self {
            n: n.max(1),
            next: 0,
        }
    }

    /// Whether the loop runs on the sample of step `k` (and if so, the next due step moves on).
    pub fn take(&mut self, k: u64) -> bool {
        if k < self.next {
            return false;
        }
        self.next = (k / self.n + 1) * self.n;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::Due;

    #[test]
    fn a_loop_is_due_on_its_steps_and_on_the_first_sample_past_a_skipped_one() {
        let mut d = Due::every(4);
        let ran: Vec<u64> = (0..13).filter(|&k| d.take(k)).collect();
        assert_eq!(
            ran,
            vec![0, 4, 8, 12],
            "every sample seen: exactly the multiples"
        );
        let mut d = Due::every(4);
        let ran: Vec<u64> = [0, 1, 2, 3, 5, 6, 9, 13, 14, 16]
            .into_iter()
            .filter(|&k| d.take(k))
            .collect();
        assert_eq!(
            ran,
            vec![0, 5, 9, 13, 16],
            "4, 8 and 12 skipped: the next sample runs"
        );
    }
}
