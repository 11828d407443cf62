//! `estimator` library: turns sensor data into the [`vehicle::State`] the controllers use.
//!
//! - [`Truth`]: the plant's true state, passed through (for comparison and equivalence).
//! - [`Complementary`]: a complementary filter fusing the IMU (at the plant rate) with a
//!   delayed pose fix (motion capture at 50 Hz): attitude by gyro integration corrected toward
//!   the fix, with a gyro-bias estimate; position and velocity by integrating the
//!   accelerometer (rotated, gravity added), corrected by a third-order observer on the fix's
//!   position error (position, velocity, acceleration bias; triple pole at −ω). A delayed
//!   fix is compared with the estimate of the time it was measured (kept in a ring buffer), and
//!   the correction is applied to that stored history and to the present estimate alike.
//!
//! The `estimator` process (subscribes `truth` or `sensors`, publishes `state`) is a thin shell
//! around this library; so is the in-process loop.

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use vehicle::{SensorSample, State, G};

/// Which estimator a flight uses.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// The plant's true state, unchanged.
    #[default]
    Truth,
    /// IMU + delayed pose fix, complementary filter.
    Complementary,
}

/// The truth pass-through.
#[derive(Debug, Clone, Copy, Default)]
pub struct Truth;

impl Truth {
    /// Report the true state unchanged.
    #[inline]
    pub fn update(&mut self, truth: &State) -> State {
        *truth
    }
}

/// Bandwidths of the complementary filter (a scenario's `[estimator_gains]`).
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(deny_unknown_fields, default)]
pub struct ComplementaryGains {
    /// Position observer pole ω (triple pole at −ω) [rad/s].
    pub position_omega: f64,
    /// Attitude correction bandwidth [rad/s]; the gyro-bias estimate uses its square / 4.
    pub attitude_omega: f64,
}

impl Default for ComplementaryGains {
    fn default() -> Self {
        Self {
            position_omega: 4.0,
            attitude_omega: 3.0,
        }
    }
}

impl ComplementaryGains {
    /// Both bandwidths positive and at most 100 rad/s (far above what a 50 Hz fix supports).
    pub fn validate(&self) -> Result<(), vehicle::FieldError> {
        vehicle::validate::positive_up_to("position_omega", self.position_omega, 100.0)?;
        vehicle::validate::positive_up_to("attitude_omega", self.attitude_omega, 100.0)?;
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Past {
    t: f64,
    p: Vector3<f64>,
    q: UnitQuaternion<f64>,
}

/// The complementary filter.
#[derive(Debug, Clone)]
pub struct Complementary {
    gains: ComplementaryGains,
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: UnitQuaternion<f64>,
    /// Acceleration bias, NED [m/s²] (added to the rotated accelerometer).
    b_a: Vector3<f64>,
    /// Gyro bias, FRD [rad/s].
    b_g: Vector3<f64>,
    history: VecDeque<Past>,
    last_t: Option<f64>,
    last_fix_t: Option<f64>,
}

impl Complementary {
    /// Start from a known pose at rest (the vehicle's position before take-off, as an EKF is
    /// initialised from its first fix before arming). `history_s` must cover the fix delay.
    pub fn new(
        gains: ComplementaryGains,
        p0: Vector3<f64>,
        q0: UnitQuaternion<f64>,
        history_len: usize,
    ) -> Self {
        Self {
            gains,
            p: p0,
            v: Vector3::zeros(),
            q: q0,
            b_a: Vector3::zeros(),
            b_g: Vector3::zeros(),
            history: VecDeque::with_capacity(history_len.max(2)),
            last_t: None,
            last_fix_t: None,
        }
    }

    /// Fold one sensor sample in; returns the state estimate at the sample's time.
    pub fn update(&mut self, s: &SensorSample) -> State {
        let dt = self.last_t.map_or(0.0, |t| (s.t_s - t).max(0.0));
        self.last_t = Some(s.t_s);
        let w = s.gyro - self.b_g;
        // Predict: attitude by the gyro, velocity and position by the accelerometer.
        self.q *= UnitQuaternion::from_scaled_axis(w * dt);
        let a = self.q.transform_vector(&s.accel) + Vector3::new(0.0, 0.0, G) + self.b_a;
        self.p += self.v * dt + a * (0.5 * dt * dt);
        self.v += a * dt;
        if self.history.len() == self.history.capacity() {
            self.history.pop_front();
        }
        self.history.push_back(Past {
            t: s.t_s,
            p: self.p,
            q: self.q,
        });

        if let Some(f) = s.fix {
            let dt_fix = self
                .last_fix_t
                .map_or(0.02, |t| (f.t_meas_s - t).clamp(1e-3, 1.0));
            self.last_fix_t = Some(f.t_meas_s);
            // The estimate at the time the fix was measured.
            let past = self
                .history
                .iter()
                .rev()
                .find(|h| h.t <= f.t_meas_s + 1e-9)
                .copied()
                .unwrap_or(Past {
                    t: s.t_s,
                    p: self.p,
                    q: self.q,
                });
            // Position: third-order observer, gains 3ω, 3ω², ω³.
            let om = self.gains.position_omega;
            let e = f.p - past.p;
            let dp = e * (3.0 * om * dt_fix);
            self.p += dp;
            self.v += e * (3.0 * om * om * dt_fix);
            self.b_a += e * (om * om * om * dt_fix);
            // Attitude: rotate toward the fix; the error's integral is the gyro bias.
            let err = (past.q.inverse() * f.q).scaled_axis();
            let oa = self.gains.attitude_omega;
            let dq = UnitQuaternion::from_scaled_axis(err * (oa * dt_fix).min(1.0));
            self.q *= dq;
            self.b_g -= err * (0.25 * oa * oa * dt_fix);
            for h in self.history.iter_mut() {
                h.p += dp;
                h.q *= dq;
            }
        }
        State {
            p: self.p,
            v: self.v,
            a,
            q: self.q,
            w,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vehicle::Fix;

    #[test]
    fn converges_to_a_biased_still_imu_with_fixes() {
        // At rest at (1, 2, -3), level; the IMU reads gravity with a bias; fixes at 50 Hz,
        // 20 ms late. The estimate settles on the true pose and learns both biases.
        let p0 = Vector3::new(1.0, 2.0, -3.0);
        let mut f = Complementary::new(
            ComplementaryGains::default(),
            p0 + Vector3::new(0.3, -0.2, 0.1),
            UnitQuaternion::from_euler_angles(0.05, -0.03, 0.1),
            64,
        );
        let bias_a = Vector3::new(0.05, -0.03, 0.08);
        let bias_g = Vector3::new(0.003, -0.002, 0.001);
        let mut last = None;
        for k in 0..30_000 {
            let t = k as f64 * 1e-3;
            let fix = if k % 20 == 0 && k >= 20 {
                Some(Fix {
                    t_meas_s: t - 0.02,
                    p: p0,
                    q: UnitQuaternion::identity(),
                })
            } else {
                None
            };
            let s = SensorSample {
                t_s: t,
                accel: Vector3::new(0.0, 0.0, -G) + bias_a,
                gyro: bias_g,
                fix,
            };
            last = Some(f.update(&s));
        }
        let x = last.unwrap();
        assert!((x.p - p0).norm() < 1e-3, "{:?}", x.p);
        assert!(x.v.norm() < 1e-3);
        assert!(x.q.angle() < 1e-3);
        assert!(x.w.norm() < 1e-4, "gyro bias learnt: {:?}", x.w);
        assert!(x.a.norm() < 1e-3, "accel bias learnt: {:?}", x.a);
    }
}
