//! Metrics of `shared/evaluation.md`, computed online (no per-sample storage, no allocation
//! in the loop), per axis of z1 = p − p_d:
//!
//! - MAE = mean |e| over the run's samples (fixed sample rate).
//! - IAE = ∫|e| dt, trapezoidal [m s].
//! - ST (5%): the earliest time after which |e| stays within 0.05·L until the end; `None`
//!   ("never") when the last sample is outside the band.
//! - AT (15%): the first time |e| is within 0.15·L.
//! - max |e|, RMS.
//!
//! L is the trajectory's characteristic length (hover and ascending: final altitude;
//! circular: radius).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Settling band as a fraction of L (ST).
pub const ST_BAND: f64 = 0.05;
/// Achieved-time band as a fraction of L (AT).
pub const AT_BAND: f64 = 0.15;

/// The metrics of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisMetrics {
    /// Mean absolute error [m].
    pub mae: f64,
    /// Integral absolute error [m s].
    pub iae: f64,
    /// Settling time into the 5% band [s]; `None` if never settled.
    pub st: Option<f64>,
    /// Achieved time into the 15% band [s]; `None` if never reached.
    pub at: Option<f64>,
    /// Largest |e| [m].
    pub max: f64,
    /// Root mean square error [m].
    pub rms: f64,
}

/// Online accumulator for one signal.
#[derive(Debug, Clone, Copy)]
pub struct AxisAccumulator {
    st_band: f64,
    at_band: f64,
    n: u64,
    sum_abs: f64,
    sum_sq: f64,
    iae: f64,
    max: f64,
    prev: Option<(f64, f64)>,
    at: Option<f64>,
    /// Time of the first sample after the last out-of-band sample.
    settle_candidate: Option<f64>,
    last_out: bool,
}

impl AxisAccumulator {
    /// Bands in metres (0.05 L and 0.15 L).
    pub fn new(st_band: f64, at_band: f64) -> Self {
        Self {
            st_band,
            at_band,
            n: 0,
            sum_abs: 0.0,
            sum_sq: 0.0,
            iae: 0.0,
            max: 0.0,
            prev: None,
            at: None,
            settle_candidate: None,
            last_out: false,
        }
    }

    /// Add the sample e at time t (samples in increasing t, fixed rate).
    #[inline]
    pub fn push(&mut self, t: f64, e: f64) {
        let a = e.abs();
        self.n += 1;
        self.sum_abs += a;
        self.sum_sq += a * a;
        if a > self.max {
            self.max = a;
        }
        if let Some((tp, ap)) = self.prev {
            self.iae += 0.5 * (a + ap) * (t - tp);
        }
        self.prev = Some((t, a));
        if self.at.is_none() && a <= self.at_band {
            self.at = Some(t);
        }
        if a > self.st_band {
            self.last_out = true;
            self.settle_candidate = None;
        } else if self.settle_candidate.is_none() {
            self.settle_candidate = Some(t);
            self.last_out = false;
        }
    }

    pub fn finish(&self) -> AxisMetrics {
        let n = self.n.max(1) as f64;
        AxisMetrics {
            mae: self.sum_abs / n,
            iae: self.iae,
            st: if self.last_out {
                None
            } else {
                self.settle_candidate
            },
            at: self.at,
            max: self.max,
            rms: (self.sum_sq / n).sqrt(),
        }
    }
}

/// x, y, z accumulators.
#[derive(Debug, Clone, Copy)]
pub struct Tracking {
    pub axes: [AxisAccumulator; 3],
}

impl Tracking {
    pub fn new(characteristic_length_m: f64) -> Self {
        let a = AxisAccumulator::new(
            ST_BAND * characteristic_length_m,
            AT_BAND * characteristic_length_m,
        );
        Self { axes: [a; 3] }
    }

    #[inline]
    pub fn push(&mut self, t: f64, e: &Vector3<f64>) {
        for (acc, x) in self.axes.iter_mut().zip(e.iter()) {
            acc.push(t, *x);
        }
    }

    pub fn finish(&self) -> AxisSet {
        AxisSet {
            x: self.axes[0].finish(),
            y: self.axes[1].finish(),
            z: self.axes[2].finish(),
        }
    }
}

/// Metrics of the three axes, as in the JSON (`"metrics": {"x": …, "y": …, "z": …}`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisSet {
    pub x: AxisMetrics,
    pub y: AxisMetrics,
    pub z: AxisMetrics,
}

impl AxisSet {
    pub fn axis(&self, i: usize) -> &AxisMetrics {
        match i {
            0 => &self.x,
            1 => &self.y,
            _ => &self.z,
        }
    }

    /// Sum of the three settling times, as the thesis reports PID's; `None` if any axis
    /// never settles.
    pub fn st_sum(&self) -> Option<f64> {
        Some(self.x.st? + self.y.st? + self.z.st?)
    }
}

/// Control effort and chattering, sampled at the attitude loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Effort {
    /// ∫‖ω_d‖ dt [rad].
    pub omega_d_integral_rad: f64,
    /// Smallest, largest and mean collective thrust commanded [N].
    pub thrust_min_n: f64,
    pub thrust_max_n: f64,
    pub thrust_mean_n: f64,
    /// Chattering: RMS of ω_d after a first-order high-pass at [`CHATTER_HP_HZ`], over the
    /// run after the first [`CHATTER_SKIP_S`] seconds [rad/s]. A smooth rate reference scores
    /// near zero; sliding-mode switching shows up here.
    pub chatter_rad_s: f64,
}

/// High-pass cut-off of the chattering measure [Hz].
pub const CHATTER_HP_HZ: f64 = 5.0;
/// Transient left out of the chattering measure [s].
pub const CHATTER_SKIP_S: f64 = 5.0;

/// Online effort accumulator.
#[derive(Debug, Clone, Copy)]
pub struct EffortAccumulator {
    omega_int: f64,
    t_min: f64,
    t_max: f64,
    t_sum: f64,
    n: u64,
    hp: Vector3<f64>,
    prev_w: Option<Vector3<f64>>,
    hp_sq: f64,
    hp_n: u64,
}

impl Default for EffortAccumulator {
    fn default() -> Self {
        Self {
            omega_int: 0.0,
            t_min: f64::INFINITY,
            t_max: f64::NEG_INFINITY,
            t_sum: 0.0,
            n: 0,
            hp: Vector3::zeros(),
            prev_w: None,
            hp_sq: 0.0,
            hp_n: 0,
        }
    }
}

impl EffortAccumulator {
    #[inline]
    pub fn push(&mut self, t: f64, dt: f64, thrust: f64, omega_d: &Vector3<f64>) {
        self.omega_int += omega_d.norm() * dt;
        self.t_min = self.t_min.min(thrust);
        self.t_max = self.t_max.max(thrust);
        self.t_sum += thrust;
        self.n += 1;
        if let Some(prev) = self.prev_w {
            let rc = 1.0 / (2.0 * std::f64::consts::PI * CHATTER_HP_HZ);
            let a = rc / (rc + dt);
            self.hp = (self.hp + omega_d - prev) * a;
            if t >= CHATTER_SKIP_S {
                self.hp_sq += self.hp.norm_squared();
                self.hp_n += 1;
            }
        }
        self.prev_w = Some(*omega_d);
    }

    pub fn finish(&self) -> Effort {
        Effort {
            omega_d_integral_rad: self.omega_int,
            thrust_min_n: if self.n > 0 { self.t_min } else { 0.0 },
            thrust_max_n: if self.n > 0 { self.t_max } else { 0.0 },
            thrust_mean_n: self.t_sum / self.n.max(1) as f64,
            chatter_rad_s: (self.hp_sq / self.hp_n.max(1) as f64).sqrt(),
        }
    }
}

/// Mean of a signed signal over a time window [from, to] (for steady offsets).
#[derive(Debug, Clone, Copy, Default)]
pub struct WindowMean {
    sum: Vector3<f64>,
    n: u64,
}

impl WindowMean {
    #[inline]
    pub fn push(&mut self, e: &Vector3<f64>) {
        self.sum += e;
        self.n += 1;
    }
    pub fn mean(&self) -> Vector3<f64> {
        self.sum / self.n.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(signal: impl Fn(f64) -> f64, dt: f64, t_end: f64, l: f64) -> AxisMetrics {
        let mut a = AxisAccumulator::new(ST_BAND * l, AT_BAND * l);
        let n = (t_end / dt).round() as usize;
        for i in 0..=n {
            let t = i as f64 * dt;
            a.push(t, signal(t));
        }
        a.finish()
    }

    #[test]
    fn constant_error() {
        // e = −0.2 for 10 s: MAE 0.2, IAE 2.0, RMS 0.2, max 0.2; band 0.1 (L = 2): never settles,
        // but inside 0.3 from the start.
        let m = run(|_| -0.2, 0.01, 10.0, 2.0);
        assert!((m.mae - 0.2).abs() < 1e-12);
        assert!((m.iae - 2.0).abs() < 1e-9);
        assert!((m.rms - 0.2).abs() < 1e-12);
        assert!((m.max - 0.2).abs() < 1e-12);
        assert_eq!(m.st, None);
        assert_eq!(m.at, Some(0.0));
    }

    #[test]
    fn exponential_decay_hand_computed() {
        // e = e^{−t} from 1 with L = 2: 15% band 0.3 entered at ln(1/0.3) = 1.204 s,
        // 5% band 0.1 at ln 10 = 2.303 s; IAE = 1 − e^{−10} ≈ 1; MAE = IAE/T approx.
        let dt = 1e-3;
        let m = run(|t: f64| (-t).exp(), dt, 10.0, 2.0);
        assert!((m.at.unwrap() - (1.0f64 / 0.3).ln()).abs() < dt + 1e-9);
        assert!((m.st.unwrap() - 10f64.ln()).abs() < dt + 1e-9);
        assert!((m.iae - (1.0 - (-10f64).exp())).abs() < 1e-6);
        let mae_exact = (1.0 - (-10f64).exp()) / 10.0;
        assert!((m.mae - mae_exact).abs() < 1e-3);
        assert!((m.rms - ((1.0 - (-20f64).exp()) / 20.0).sqrt()).abs() < 1e-3);
        assert_eq!(m.max, 1.0);
    }

    #[test]
    fn settling_restarts_when_the_error_leaves_the_band() {
        // Inside, out at t = 5 s (a spike), then back: ST is after the spike.
        let m = run(
            |t| if (5.0..5.5).contains(&t) { 1.0 } else { 0.0 },
            0.01,
            10.0,
            2.0,
        );
        let st = m.st.unwrap();
        assert!((st - 5.5).abs() < 0.011, "{st}");
        // Leaving at the very end: never settled.
        let m = run(|t| if t > 9.9 { 1.0 } else { 0.0 }, 0.01, 10.0, 2.0);
        assert_eq!(m.st, None);
    }

    #[test]
    fn sinusoid_mae_and_rms() {
        // e = a sin(ωt) over whole periods: MAE = 2a/π, RMS = a/√2.
        let a = 0.3;
        let m = run(
            |t: f64| a * (2.0 * std::f64::consts::PI * t).sin(),
            1e-4,
            10.0,
            1.0,
        );
        assert!((m.mae - 2.0 * a / std::f64::consts::PI).abs() < 1e-4);
        assert!((m.rms - a / 2f64.sqrt()).abs() < 1e-4);
        assert!((m.iae - 10.0 * 2.0 * a / std::f64::consts::PI).abs() < 1e-3);
    }

    #[test]
    fn chatter_separates_smooth_from_switching() {
        let dt = 1e-3;
        let (mut smooth, mut chatter) =
            (EffortAccumulator::default(), EffortAccumulator::default());
        for i in 0..20_000 {
            let t = i as f64 * dt;
            let slow = Vector3::new((0.5 * t).sin(), 0.0, 0.0);
            let sw = if i % 10 < 5 { 0.2 } else { -0.2 };
            smooth.push(t, dt, 15.0, &slow);
            chatter.push(t, dt, 15.0, &(slow + Vector3::new(sw, 0.0, 0.0)));
        }
        let (s, c) = (smooth.finish(), chatter.finish());
        // A 0.5 rad/s sine through the 5 Hz high-pass: gain ≈ 0.5/(2π·5), RMS that/√2.
        let expect = 0.5 / (2.0 * std::f64::consts::PI * CHATTER_HP_HZ) / 2f64.sqrt();
        assert!(
            (s.chatter_rad_s / expect - 1.0).abs() < 0.1,
            "{} vs {expect}",
            s.chatter_rad_s
        );
        assert!(c.chatter_rad_s > 0.15, "{}", c.chatter_rad_s);
        assert_eq!(s.thrust_mean_n, 15.0);
    }
}
