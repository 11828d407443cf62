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

impl FlightLoop {
    /// The loop of a flight's scenario.
    pub fn of(sc: &Scenario) -> Self {
        let v = &sc.vehicle;
        let sched = crate::schedule::Schedule::new(&sc.rates, 1.0);
        let ideal = sc.plant.ideal_actuators;
        let hover_rotor = (v.mass_kg * vehicle::G / (4.0 * v.thrust_coefficient)).sqrt();
        Self {
            dt: sched.dt,
            n_pos: sched.n_pos,
            n_att: sched.n_att,
            mass_estimate_kg: v.mass_kg * sc.mass_estimate_ratio,
            mass_kg: v.mass_kg,
            thrust_ratio: if ideal {
                1.0
            } else {
                sc.thrust_coefficient_ratio
            },
            tau_s: (!ideal).then(|| {
                v.motor_time_constant_up_s.max(v.motor_time_constant_down_s)
                    * sc.plant.motor_lag_ratio
            }),
            drag_per_s: if sc.plant.drag {
                4.0 * hover_rotor * v.rotor_drag_coefficient / v.mass_kg
            } else {
                0.0
            },
        }
    }
}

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
    /// What the margins' model needs of the flight ([`crate::margins`]).
    pub flight: FlightLoop,
}

/// The flight a law's margins are computed for: rates, the model errors, the plant.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightLoop {
    /// Plant step [s] and the loops' periods in plant steps.
    pub dt: f64,
    pub n_pos: u64,
    pub n_att: u64,
    /// m̂ [kg], the true mass m [kg] and k̂ (the believed thrust coefficient over the true;
    /// 1 with ideal actuators, whose command is the thrust).
    pub mass_estimate_kg: f64,
    pub mass_kg: f64,
    pub thrust_ratio: f64,
    /// The true motors' time constant (the slower), `None` with ideal actuators [s].
    pub tau_s: Option<f64>,
    /// Horizontal drag at hover, 4 Ω_h c_d/m [1/s] (0 without rotor drag).
    pub drag_per_s: f64,
}

/// Both axes' margins ([`crate::margins::AxisMargins`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopMargins {
    pub xy: crate::margins::AxisMargins,
    pub z: crate::margins::AxisMargins,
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
            flight: FlightLoop::of(sc),
        }
    }

    /// The margins of the law `g` flown in this loop, both axes (ABS at its model mass and
    /// at the true one, the worse of the two); an operating point the law cannot hold (hover
    /// beyond the thrust it believes it has) or a loop that cannot be evaluated is an error.
    pub fn margins(&self, g: &LawGains) -> Result<LoopMargins, String> {
        use crate::margins::{AxisLoop, AxisPlant, Inner};
        use position_control::linear::{Axis, Operating};
        let f = &self.flight;
        let masses: Vec<f64> = match g {
            LawGains::Abs(_) => vec![f.mass_estimate_kg, f.mass_kg * f.thrust_ratio],
            _ => vec![f.mass_estimate_kg],
        };
        let a = &self.attitude;
        let inner = Inner {
            k3: a.k3,
            k4: a.k4,
            cross_term_weight: a.cross_term_weight,
            omega_d_dot_lp_hz: a.omega_d_dot_lp_hz,
        };
        let mut worst: Option<LoopMargins> = None;
        for m_law in masses {
            // b: the thrust the law asks for over the thrust that holds the vehicle.
            let b = m_law / (f.thrust_ratio * f.mass_kg);
            let n_hat = vehicle::G / b;
            if n_hat >= self.n_max {
                return Err(format!(
                    "cannot be linearised: the hover needs {n_hat:.1} m/s² of the {:.1} m/s² \
                     the law believes the rotors make (T_max/m̂)",
                    self.n_max
                ));
            }
            let op = Operating {
                n_hat,
                h: f.n_pos as f64 * f.dt,
                abs_mass_kg: m_law,
                acceleration: true,
            };
            let axis = |axis: Axis, gain: f64, drag: f64| AxisLoop {
                axis,
                law: g.linearise(axis, &op),
                inner,
                plant: AxisPlant {
                    drag_per_s: drag,
                    tau_s: f.tau_s,
                    gain,
                },
                dt: f.dt,
                n_pos: f.n_pos,
                n_att: f.n_att,
            };
            let xy = axis(Axis::Horizontal, 1.0 / f.thrust_ratio, f.drag_per_s)
                .margins()
                .map_err(|e| format!("cannot be evaluated: {}", e.0))?;
            let z = axis(Axis::Vertical, b, 0.0)
                .margins()
                .map_err(|e| format!("cannot be evaluated: {}", e.0))?;
            let this = LoopMargins { xy, z };
            let score = |m: &LoopMargins| m.xy.gain().min(m.z.gain());
            if worst.as_ref().is_none_or(|w| score(&this) < score(w)) {
                worst = Some(this);
            }
        }
        worst.ok_or_else(|| "no operating point".into())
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
