//! The sensor model: an IMU at the plant rate (specific force and body rates with white noise
//! and a constant bias) and a pose fix at a lower rate (motion capture: position and attitude
//! with noise), delivered with a delay. Seeded; sampled from the plant's true state.

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use vehicle::validate::{finite3, in_range, positive_up_to};
use vehicle::{FieldError, Fix, SensorSample};

use crate::Plant;

/// Sensor noise, bias, rate and delay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Accelerometer white noise, per sample, each axis [m/s²].
    pub accel_noise_m_s2: f64,
    /// Accelerometer constant bias, FRD [m/s²].
    pub accel_bias_m_s2: [f64; 3],
    /// Gyroscope white noise, per sample [rad/s].
    pub gyro_noise_rad_s: f64,
    /// Gyroscope constant bias, FRD [rad/s].
    pub gyro_bias_rad_s: [f64; 3],
    /// Pose fix rate [Hz].
    pub fix_rate_hz: f64,
    /// Pose fix delay [s].
    pub fix_delay_s: f64,
    /// Pose fix position noise, each axis [m].
    pub fix_position_noise_m: f64,
    /// Pose fix attitude noise, each axis [rad].
    pub fix_attitude_noise_rad: f64,
    pub seed: u64,
}

impl Default for SensorConfig {
    /// A consumer-grade IMU and an indoor motion-capture system.
    fn default() -> Self {
        Self {
            accel_noise_m_s2: 0.05,
            accel_bias_m_s2: [0.05, -0.03, 0.08],
            gyro_noise_rad_s: 0.003,
            gyro_bias_rad_s: [0.003, -0.002, 0.001],
            fix_rate_hz: 50.0,
            fix_delay_s: 0.02,
            fix_position_noise_m: 0.005,
            fix_attitude_noise_rad: 0.005,
            seed: 11,
        }
    }
}

impl SensorConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        in_range("accel_noise_m_s2", self.accel_noise_m_s2, 0.0, 10.0)?;
        finite3("accel_bias_m_s2", self.accel_bias_m_s2)?;
        in_range("gyro_noise_rad_s", self.gyro_noise_rad_s, 0.0, 1.0)?;
        finite3("gyro_bias_rad_s", self.gyro_bias_rad_s)?;
        positive_up_to("fix_rate_hz", self.fix_rate_hz, 1000.0)?;
        in_range("fix_delay_s", self.fix_delay_s, 0.0, 1.0)?;
        in_range("fix_position_noise_m", self.fix_position_noise_m, 0.0, 10.0)?;
        in_range(
            "fix_attitude_noise_rad",
            self.fix_attitude_noise_rad,
            0.0,
            1.0,
        )?;
        Ok(())
    }
}

/// The sensor model of one flight.
#[derive(Debug, Clone)]
pub struct SensorModel {
    cfg: SensorConfig,
    rng: Pcg64Mcg,
    /// Fixes measured and not yet delivered (bounded by rate × delay).
    in_flight: VecDeque<Fix>,
    next_fix_s: f64,
}

impl SensorModel {
    pub fn new(cfg: SensorConfig) -> Self {
        let n = (cfg.fix_rate_hz * cfg.fix_delay_s).ceil() as usize + 2;
        Self {
            rng: Pcg64Mcg::seed_from_u64(cfg.seed),
            in_flight: VecDeque::with_capacity(n),
            next_fix_s: 0.0,
            cfg,
        }
    }

    /// The IMU's biases step by these amounts (FRD) and stay (a fault).
    pub fn add_bias(&mut self, accel_m_s2: [f64; 3], gyro_rad_s: [f64; 3]) {
        for i in 0..3 {
            self.cfg.accel_bias_m_s2[i] += accel_m_s2[i];
            self.cfg.gyro_bias_rad_s[i] += gyro_rad_s[i];
        }
    }

    fn n3(&mut self, sigma: f64) -> Vector3<f64> {
        let mut v = Vector3::zeros();
        for x in v.iter_mut() {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            *x = sigma * z;
        }
        v
    }

    /// Sample the sensors at time `t_s` from the plant's true state.
    pub fn sample(&mut self, t_s: f64, plant: &Plant) -> SensorSample {
        let c = self.cfg;
        let s = plant.state();
        let accel = plant.specific_force_body()
            + Vector3::from(c.accel_bias_m_s2)
            + self.n3(c.accel_noise_m_s2);
        let gyro = s.w + Vector3::from(c.gyro_bias_rad_s) + self.n3(c.gyro_noise_rad_s);
        if t_s + 1e-9 >= self.next_fix_s {
            self.next_fix_s += 1.0 / c.fix_rate_hz;
            let p = s.p + self.n3(c.fix_position_noise_m);
            let dq = UnitQuaternion::from_scaled_axis(self.n3(c.fix_attitude_noise_rad));
            if self.in_flight.len() < self.in_flight.capacity() {
                self.in_flight.push_back(Fix {
                    t_meas_s: t_s,
                    p,
                    q: s.q * dq,
                });
            }
        }
        let fix = match self.in_flight.front() {
            Some(f) if t_s + 1e-9 >= f.t_meas_s + c.fix_delay_s => self.in_flight.pop_front(),
            _ => None,
        };
        SensorSample {
            t_s,
            accel,
            gyro,
            fix,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Command, PlantOptions};

    #[test]
    fn noise_bias_rate_and_delay_are_as_configured() {
        let v = vehicle::Vehicle::from_toml_str(include_str!("../../configs/vehicles/iris.toml"))
            .unwrap();
        let mut plant = Plant::new(&v, PlantOptions::default(), Vector3::new(0.0, 0.0, -2.0));
        let cfg = SensorConfig::default();
        let mut m = SensorModel::new(cfg);
        let (mut sum, mut sq, mut fixes, n) = (Vector3::zeros(), 0.0, Vec::new(), 20_000);
        for k in 0..n {
            let t = k as f64 * 1e-3;
            plant.step(&Command::hover(&v), &Vector3::zeros(), 1e-3);
            let s = m.sample(t, &plant);
            // Hovering: the true specific force is (0, 0, −g).
            let e = s.accel - Vector3::new(0.0, 0.0, -vehicle::G);
            sum += e;
            sq += (e - Vector3::from(cfg.accel_bias_m_s2)).x.powi(2);
            if let Some(f) = s.fix {
                fixes.push((t, f.t_meas_s));
            }
        }
        let mean = sum / n as f64;
        assert!(
            (mean - Vector3::from(cfg.accel_bias_m_s2)).norm() < 0.003,
            "bias {mean:?}"
        );
        let sd = (sq / n as f64).sqrt();
        assert!(
            (sd / cfg.accel_noise_m_s2 - 1.0).abs() < 0.05,
            "noise σ {sd}"
        );
        assert!(
            (fixes.len() as f64 - 20.0 * 50.0).abs() <= 2.0,
            "{} fixes",
            fixes.len()
        );
        for (t, tm) in &fixes {
            assert!(
                (t - tm - cfg.fix_delay_s).abs() < 1.5e-3,
                "delay {}",
                t - tm
            );
        }
    }
}
