//! `attitude_control` library: the inner loop of the thesis, eqs. (55)-(69).
//!
//! Input: the vehicle state and the outer loop's [`ThrustVectorSp`] (T_d, r3d, ṙ3d and the
//! cross term). Output ([`AttitudeOutput`]):
//! - the body-rate reference ω_d (eq. 62; eq. 81 for the laws without a cross term), with a
//!   yaw channel in the component eq. (62) leaves free — the **rate + thrust** setpoint a PX4
//!   rate loop takes (SET_ATTITUDE_TARGET body rates + normalised thrust);
//! - the torque n of eq. (69) and the collective thrust T = T_d r3ᵀ r3d of eq. (48), for the
//!   built-in plant (mixed into rotor commands by [`vehicle::Mixer`]).
//!
//! The `attitude_control` process reads `state` and `thrust_vector_sp` and writes
//! `rate_thrust_sp` and `actuator`; it runs this same code, with the gains of the deployment's
//! flight (the inner loop takes no live gain changes yet). No IPC, no clock here.

pub mod lanes;
pub mod stability;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use vehicle::validate::{in_range, positive_up_to};
use vehicle::{FieldError, State, ThrustVectorSp, Vehicle};

/// The default gains file, embedded (`configs/gains/attitude.toml`).
pub const DEFAULT_GAINS_TOML: &str = include_str!("../../../configs/gains/attitude.toml");

/// Inner-loop gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeGains {
    /// k3 of eq. (62) [1/s].
    pub k3: f64,
    /// k4 of eq. (69) [1/s].
    pub k4: f64,
    /// Yaw error gain [1/s].
    pub yaw_p: f64,
    /// Weight c of the cross term (T_d/m) S(r3) z2 in eq. (62): c = 1/ρ for the Lyapunov
    /// function V3 = V2 + (ρ/2)|z3|². The thesis uses ρ = 1 (c = 1) [s·rad/m² per unit].
    pub cross_term_weight: f64,
    /// Cut-off of the low-pass on dω_d/dt used in eq. (69); 0 leaves the term out [Hz].
    pub omega_d_dot_lp_hz: f64,
}

impl AttitudeGains {
    pub fn validate(&self) -> Result<(), FieldError> {
        positive_up_to("k3", self.k3, 1000.0)?;
        positive_up_to("k4", self.k4, 1000.0)?;
        in_range("yaw_p", self.yaw_p, 0.0, 100.0)?;
        in_range("cross_term_weight", self.cross_term_weight, 0.0, 10.0)?;
        in_range("omega_d_dot_lp_hz", self.omega_d_dot_lp_hz, 0.0, 10_000.0)?;
        Ok(())
    }

    /// Parse and validate (unknown keys refused).
    pub fn from_toml_str(text: &str) -> Result<Self, FieldError> {
        let g: Self =
            toml::from_str(text).map_err(|e| FieldError::new("", e.message().to_string()))?;
        g.validate()?;
        Ok(g)
    }

    /// Apply overrides from a table; unknown keys and bad values refused, self unchanged.
    pub fn with_overrides(&self, t: &toml::Table) -> Result<Self, FieldError> {
        let mut base: toml::Table =
            toml::Table::try_from(self).map_err(|e| FieldError::new("", e.to_string()))?;
        for (k, v) in t {
            if !base.contains_key(k) {
                return Err(FieldError::new(k.clone(), "unknown attitude gain (known: k3, k4, yaw_p, cross_term_weight, omega_d_dot_lp_hz)"));
            }
            base.insert(k.clone(), v.clone());
        }
        let g: Self = toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| FieldError::new("", e.message().to_string()))?;
        g.validate()?;
        Ok(g)
    }

    /// The shipped defaults.
    pub fn defaults() -> Self {
        Self::from_toml_str(DEFAULT_GAINS_TOML)
            .unwrap_or_else(|e| panic!("configs/gains/attitude.toml: {e}"))
    }
}

/// What the inner loop commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeOutput {
    /// Collective thrust T = T_d r3ᵀ r3d (eq. 48), within [0, T_max] [N].
    pub thrust_n: f64,
    /// T / T_max [-] (PX4's normalised thrust).
    pub thrust_normalised: f64,
    /// Body torque n of eq. (69), FRD [N m].
    pub torque: Vector3<f64>,
    /// Body-rate reference ω_d, FRD [rad/s] (eq. 62 and the yaw channel).
    pub omega_d: Vector3<f64>,
    /// Thrust-axis error z3 = r3 − r3d (NED) [-].
    pub z3: Vector3<f64>,
}

/// The inner loop.
#[derive(Debug, Clone)]
pub struct AttitudeController {
    pub gains: AttitudeGains,
    /// What it knows of the vehicle (inertia, thrust limit) and its memory (the last ω_d,
    /// the low-passed dω_d/dt and the low-pass's coefficient): one lane of [`lanes`].
    lanes: lanes::Lanes<1>,
}

impl AttitudeController {
    /// The controller knows the vehicle's inertia and thrust limit (the evaluation's model
    /// error is in the mass, which the outer loop carries).
    pub fn new(gains: AttitudeGains, vehicle: &Vehicle) -> Self {
        use vehicle::lanes::L;
        let zero = [L([0.0]); 3];
        Self {
            gains,
            lanes: lanes::Lanes {
                gains: lanes::GainLanes::of(&gains),
                inertia: vehicle.inertia_kg_m2.map(|j| L([j])),
                max_thrust_n: L([vehicle.max_thrust_n()]),
                has_prev: [false],
                prev_omega_d: zero,
                omega_d_dot: zero,
                lp: [(f64::NAN, f64::NAN, 0.0)],
            },
        }
    }

    pub fn reset(&mut self) {
        self.lanes.has_prev = [false];
        self.lanes.omega_d_dot = [vehicle::lanes::L([0.0]); 3];
    }

    /// The controller as a lane, gains included (for a batch of controllers).
    pub fn lane(&self) -> lanes::Lanes<1> {
        let mut l = self.lanes;
        l.gains = lanes::GainLanes::of(&self.gains);
        l
    }

    /// One inner-loop step ([`lanes::Lanes::update`], one lane):
    ///
    /// - eq. (62): Π ω_d = Π Rᵀ ((T_d/m) S(r3) z2 + S(r3d) ṙ3d − k3 S(r3) z3), the cross term
    ///   weighted by c = 1/ρ of V3 = V2 + (ρ/2)|z3|² (the thesis has ρ = 1); with no cross
    ///   term (coupling = 0) this is eq. (81);
    /// - yaw, the component eq. (62) leaves free: ψ̇ = ψ̇_d − k_ψ (ψ − ψ_d), mapped to the body
    ///   z rate by eqs. (8)-(9), ψ̇ = (sφ ω_y + cφ ω_z)/cθ, with R32 = cθ sφ, R33 = cθ cφ from
    ///   eq. (7) (no trigonometry but the yaw's atan2);
    /// - dω_d/dt for eq. (69): the first difference, low-passed;
    /// - eq. (69): n = J(−Rᵀ S(r3) z3 − k4 z4 + ω̇_d) + S(ω) J ω, z4 = ω − ω_d;
    /// - eq. (48): T = T_d r3ᵀ r3d within [0, T_max].
    pub fn update(&mut self, x: &State, sp: &ThrustVectorSp, dt: f64) -> AttitudeOutput {
        self.lanes.gains = lanes::GainLanes::of(&self.gains);
        self.lanes.update(&lanes::Input::of(x, sp), dt).lane(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn iris() -> Vehicle {
        Vehicle::from_toml_str(include_str!("../../../configs/vehicles/iris.toml")).unwrap()
    }

    #[test]
    fn level_hover_needs_no_torque() {
        let v = iris();
        let mut c = AttitudeController::new(AttitudeGains::defaults(), &v);
        let x = State::at_rest(Vector3::new(0.0, 0.0, -2.0));
        let out = c.update(&x, &ThrustVectorSp::level(v.hover_thrust_n()), 0.001);
        assert!(out.torque.norm() < 1e-12 && out.omega_d.norm() < 1e-12);
        assert!((out.thrust_n - v.hover_thrust_n()).abs() < 1e-12);
    }

    #[test]
    fn rate_reference_turns_r3_towards_r3d() {
        // Want the thrust axis tilted towards +y (r3d,y > 0): the body must roll left
        // (negative roll rate, FRD), which moves r3 = R e3 towards +y.
        let v = iris();
        let mut c = AttitudeController::new(AttitudeGains::defaults(), &v);
        let x = State::at_rest(Vector3::zeros());
        let mut sp = ThrustVectorSp::level(15.0);
        sp.r3d = Vector3::new(0.0, 0.2, 1.0).normalize();
        let out = c.update(&x, &sp, 0.001);
        assert!(out.omega_d.x < 0.0, "{:?}", out.omega_d);
        // And the torque drives ω towards ω_d.
        assert!(out.torque.x < 0.0);
        // Check against kinematics: ṙ3 = R S(ω) e3 moves r3 towards r3d.
        let r3dot = x.r() * out.omega_d.cross(&Vector3::z());
        assert!(r3dot.dot(&(sp.r3d - Vector3::z())) > 0.0);
    }

    #[test]
    fn yaw_error_commands_opposite_yaw_rate() {
        let v = iris();
        let mut c = AttitudeController::new(AttitudeGains::defaults(), &v);
        let mut x = State::at_rest(Vector3::zeros());
        x.q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3);
        let out = c.update(&x, &ThrustVectorSp::level(15.0), 0.001);
        assert!((out.omega_d.z + 2.8 * 0.3).abs() < 1e-9);
    }

    #[test]
    fn gains_refuse_bad_values() {
        let g = AttitudeGains::defaults();
        let mut t = toml::Table::new();
        t.insert("k4".into(), toml::Value::Float(-1.0));
        assert_eq!(g.with_overrides(&t).unwrap_err().field, "k4");
        let mut t = toml::Table::new();
        t.insert("k5".into(), toml::Value::Float(1.0));
        assert_eq!(g.with_overrides(&t).unwrap_err().field, "k5");
    }
}
