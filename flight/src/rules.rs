//! The one rule book for a law's gains: loading a scenario or deployment, a scripted
//! `[[changes]]` entry and a live request over the ground link are checked by the same
//! function ([`LoopModel::check`]) against the same model, and refused with the same message
//! (only the location in front of it differs: `gains.`, `changes[2].`, the request).
//!
//! What it checks of a law's gains, as loading always has: every gain's range and the outer
//! loop's own Routh conditions ([`LawGains::validate`]), the attitude gains
//! ([`AttitudeGains::validate`]), and for the laws with a cross term the bound on its weight
//! from the loop it closes through the rate loop and the slower motor lag
//! ([`attitude_control::stability::weight_bound`]) with the deployment's vehicle and inner
//! loop — the check a scripted or live switch to SM skipped before.

use attitude_control::AttitudeGains;
use position_control::LawGains;
use vehicle::FieldError;

use crate::scenario::Scenario;

/// The loop a law's gains fly in: the inner loop's gains, the most thrust the outer loop may
/// ask for as the controller believes it, and the slower motor lag.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopModel {
    pub attitude: AttitudeGains,
    /// T_max/m̂, the thrust-to-mass ratio as the controller believes it [m/s²].
    pub n_max: f64,
    /// The slower of the vehicle's motor time constants [s].
    pub tau_s: f64,
    /// The vehicle's name, for the messages.
    pub vehicle: String,
}

impl LoopModel {
    /// The loop of a flight (its vehicle, model error and attitude gains).
    pub fn of(sc: &Scenario) -> Self {
        let v = &sc.vehicle;
        Self {
            attitude: sc.attitude,
            n_max: v.max_thrust_n() * sc.thrust_coefficient_ratio
                / (v.mass_kg * sc.mass_estimate_ratio),
            tau_s: v.motor_time_constant_up_s.max(v.motor_time_constant_down_s),
            vehicle: v.name.clone(),
        }
    }

    /// The largest cross-term weight the law `g` allows in this loop: half the weight at
    /// which the loop the cross term of eq. 62 closes through the rate loop and the motor lag
    /// loses stability, at T_max/m̂; `None` for a law without a cross term.
    pub fn cross_term_bound(&self, g: &LawGains) -> Option<f64> {
        let outer = g.linear_outer()?;
        let a = &self.attitude;
        Some(attitude_control::stability::weight_bound(
            &attitude_control::stability::CrossLoop {
                kz: outer.kz,
                kv: outer.kv,
                sz: outer.sz,
                n: self.n_max,
                k3: a.k3,
                k4: a.k4,
                tau_s: self.tau_s,
                omega_d_dot_lp_hz: a.omega_d_dot_lp_hz,
            },
        ))
    }

    /// Every check loading makes on the law `g` flown in this loop, with loading's field
    /// names (`gains.<name>`, `attitude_gains.<name>`) and messages.
    pub fn check(&self, g: &LawGains) -> Result<(), FieldError> {
        g.validate().map_err(|e| e.within("gains"))?;
        self.attitude
            .validate()
            .map_err(|e| e.within("attitude_gains"))?;
        let c = self.attitude.cross_term_weight;
        if c == 0.0 {
            return Ok(());
        }
        if let Some(bound) = self.cross_term_bound(g) {
            if c > bound {
                return Err(FieldError::new(
                    "attitude_gains.cross_term_weight",
                    format!(
                        "{c} is above {bound:.3}, the bound for {} on {} with this model: half \
                         the weight at which the cross term's loop through the rate loop and the \
                         {:.0} ms motor lag loses stability at T_max/m̂ = {:.1} m/s² \
                         (attitude_control::stability)",
                        g.kind(),
                        self.vehicle,
                        1000.0 * self.tau_s,
                        self.n_max,
                    ),
                ));
            }
        }
        Ok(())
    }
}
