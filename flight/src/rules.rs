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
//! loop — the check a scripted or live switch to SM skipped before — and, for every law, the
//! closed-loop margins ([`MARGINS`], [`crate::margins`]): a gain set short of them is refused
//! naming the margin, and a change ([`LoopModel::check_change`]) with the nearest acceptable
//! value of the gain it changed. docs/gains.md says how the margins were chosen against
//! flight.

use attitude_control::AttitudeGains;
use position_control::LawGains;
use vehicle::FieldError;

impl FlightLoop {
    /// `25 ms motors, 250/1000 Hz` for the messages.
    pub fn describe(&self) -> String {
        let hz = |n: u64| (1.0 / (n as f64 * self.dt)).round();
        let motors = self.tau_s.map_or("ideal motors".to_string(), |t| {
            format!("{:.0} ms motors", 1e3 * t)
        });
        format!(
            "{}{motors}, {}/{} Hz",
            match (self.px4_rates, self.rate_loop) {
                (true, Some(r)) => format!(
                    "PX4's rate loop ({:.0} ms dead time, {:.0} ms lag: {}), ",
                    r.delay_s * 1e3,
                    r.tau_s * 1e3,
                    if self.rate_loop_bound {
                        "a stated bound, not identified"
                    } else {
                        "identified"
                    }
                ),
                (true, None) => "PX4's rate loop (ideal), ".to_string(),
                _ => String::new(),
            },
            hz(self.n_pos),
            hz(self.n_att)
        )
    }
}

/// Why the margins of a gain set could not be had.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarginError {
    /// The law's linearisation about hover does not exist: it believes the rotors cannot hold
    /// the vehicle.
    #[error(
        "cannot be linearised: the hover needs {needed:.1} m/s² of the {available:.1} m/s² the law believes the rotors make (T_max/m̂)"
    )]
    NotLinearisable { needed: f64, available: f64 },
    /// A loop of the model could not be evaluated (its matrices).
    #[error("cannot be evaluated: {0}")]
    NotEvaluated(String),
    #[error("no operating point")]
    NoOperatingPoint,
}

impl From<crate::margins::NotEvaluated> for MarginError {
    fn from(e: crate::margins::NotEvaluated) -> Self {
        MarginError::NotEvaluated(e.0)
    }
}

/// The margins every gain set must keep ([`LoopModel::meets_margins`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarginSpec {
    /// Gain margin, both ways [-].
    pub gain: f64,
    /// Phase margin [deg].
    pub phase_deg: f64,
    /// Phase margin of the horizontal loop while the thrust vector saturates [deg].
    pub saturated_phase_deg: f64,
}

/// The stated margins: a gain margin of 1.7 (4.6 dB) both ways and 30° of phase on the
/// linear loops, and 5° of phase on the horizontal loop while the thrust vector saturates
/// (the model finds that loop's limit up to 6% above the flown one: PD kp on the Iris, 79
/// against 75). Chosen against flight (`quadstack gains sweep`): with them every gain the
/// sweep flies out of its 1 m bound or loses on the Iris and the x500 is refused (with 2
/// too; on the thesis vehicle 3 of 28 are not: docs/gains.md), every shipped gain set
/// and Table I's is accepted, and so are the shipped attitude gains at 100 Hz (the built-in
/// plant's inner loop there leaves 1.88, which 2 would refuse: the fleet and PX4-rate
/// deployments fly at 100 Hz).
pub const MARGINS: MarginSpec = MarginSpec {
    gain: 1.7,
    phase_deg: 30.0,
    saturated_phase_deg: 5.0,
};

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
    /// The margins the rule book keeps ([`MARGINS`] unless told otherwise).
    pub spec: MarginSpec,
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
    /// PX4's rate controller executes the rates (modelled ideal at the attitude rate unless
    /// `rate_loop` says how it follows them).
    pub px4_rates: bool,
    /// PX4's rate loop as identified, tilt axes ([`vehicle::Px4RateLoop::tilt`]), or the
    /// scenario's stated bound for a vehicle not identified yet.
    pub rate_loop: Option<vehicle::RateAxis>,
    /// `rate_loop` is the stated bound, not an identified loop.
    pub rate_loop_bound: bool,
}

/// A law's design slowed per axis ([`LoopModel::time_scale_for`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeScales {
    /// x and y: the gains' time scale against the shipped design [-].
    pub sigma: f64,
    /// z's [-].
    pub sigma_z: f64,
    /// The gains: the design at σ, `z_time_scale` σ_z/σ.
    pub gains: LawGains,
}

/// The fastest s ∈ [1/20, 1] for which `ok` holds: stepping down from 1 by 10% to the first
/// s that holds, then bisection on ln s to 1% between it and the step above; `None` when
/// none down to 1/20 does. Acceptance need not grow as s falls all the way (IBS's and ABS's
/// vertical loops fail again near 1/20: [`LoopModel::time_scale_for`]), so the search comes
/// from above and finds the fastest acceptable s, not any edge.
fn fastest(ok: impl Fn(f64) -> bool) -> Option<f64> {
    if ok(1.0) {
        return Some(1.0);
    }
    let mut hi = 1.0f64;
    let lo = loop {
        let s = (hi * 0.9).max(0.05);
        if ok(s) {
            break s;
        }
        if s <= 0.05 {
            return None;
        }
        hi = s;
    };
    Some(geometric_edge(lo, hi, &ok))
}

/// Between `lo` (where `holds`) and `hi` (where it does not), the last value that holds, by
/// bisection on a geometric scale to 1%.
fn geometric_edge(mut lo: f64, mut hi: f64, holds: &impl Fn(f64) -> bool) -> f64 {
    while hi / lo > 1.01 {
        let mid = (lo * hi).sqrt();
        if holds(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// Both axes' margins ([`crate::margins::AxisMargins`]), and the horizontal loop's while the
/// thrust vector saturates (the law then leaves ṙ3d out: the inner loop tracks the tilt
/// without its rate — the loop a large error or a gust flies).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopMargins {
    pub xy: crate::margins::AxisMargins,
    pub z: crate::margins::AxisMargins,
    pub xy_saturated: crate::margins::AxisMargins,
}

impl LoopModel {
    /// This loop with other stated margins, each checked against its range (gain margin
    /// [1, 10], phases [0, 90]°); the error names the margin (`gain_margin`, `phase_margin`,
    /// `saturated_phase_margin`).
    pub fn with_spec(mut self, spec: MarginSpec) -> Result<Self, FieldError> {
        let range = |f: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(FieldError::new(
                    f,
                    format!("must be within [{lo}, {hi}], got {v}"),
                ))
            }
        };
        range("gain_margin", spec.gain, 1.0, 10.0)?;
        range("phase_margin", spec.phase_deg, 0.0, 90.0)?;
        range(
            "saturated_phase_margin",
            spec.saturated_phase_deg,
            0.0,
            90.0,
        )?;
        self.spec = spec;
        Ok(self)
    }

    /// The loops the law `g` flies in (module [`crate::margins`]): per operating point (ABS
    /// at its model mass and at the true one) the horizontal loop, the vertical loop and the
    /// horizontal loop while the thrust vector saturates. An operating point the law cannot
    /// hold (hover beyond the thrust it believes it has) is an error.
    fn loops(&self, g: &LawGains) -> Result<Vec<[crate::margins::AxisLoop; 3]>, MarginError> {
        let f = &self.flight;
        let mut masses = vec![f.mass_estimate_kg];
        // ABS once adapted (the same point when the model is right).
        let adapted = f.mass_kg * f.thrust_ratio;
        if matches!(g, LawGains::Abs(_)) && adapted != f.mass_estimate_kg {
            masses.push(adapted);
        }
        self.loops_at(g, &masses)
    }

    /// ABS's loops with its mass estimate at the projection's upper bound (`None` for
    /// every other law). About hover α̂ = 1/m̂ adapts by −γ z2ᵀF, and F's horizontal part is
    /// m̂ (k1 + k2) z2 there: while a horizontal error lasts α̂ only falls, whatever its sign,
    /// so a transient drives the estimate up, and the loop gain with it (in flight, Iris
    /// hover, k1 5.5: 1.65 kg to the clamp 4.95 kg in 1.6 s). Required stable, not the full
    /// margins: the bound is itself the worst case the law allows.
    fn drifted_loops(
        &self,
        g: &LawGains,
    ) -> Result<Option<[crate::margins::AxisLoop; 3]>, MarginError> {
        let LawGains::Abs(abs) = g else {
            return Ok(None);
        };
        let m = self.flight.mass_estimate_kg * abs.mass_max_ratio;
        Ok(self.loops_at(g, &[m])?.pop())
    }

    fn loops_at(
        &self,
        g: &LawGains,
        masses: &[f64],
    ) -> Result<Vec<[crate::margins::AxisLoop; 3]>, MarginError> {
        use crate::margins::{AxisLoop, AxisPlant, Inner};
        use position_control::linear::{Axis, Operating};
        let f = &self.flight;
        let a = &self.attitude;
        let inner = Inner {
            k3: a.k3,
            k4: a.k4,
            cross_term_weight: a.cross_term_weight,
            omega_d_dot_lp_hz: a.omega_d_dot_lp_hz,
        };
        let mut out = Vec::new();
        for &m_law in masses {
            // b: the thrust the law asks for over the thrust that holds the vehicle.
            let b = m_law / (f.thrust_ratio * f.mass_kg);
            let n_hat = vehicle::G / b;
            if n_hat >= self.n_max {
                return Err(MarginError::NotLinearisable {
                    needed: n_hat,
                    available: self.n_max,
                });
            }
            let op = Operating {
                n_hat,
                h: f.n_pos as f64 * f.dt,
                abs_mass_kg: m_law,
                acceleration: true,
            };
            let axis = |axis: Axis, gain: f64, drag: f64, saturated: bool| AxisLoop {
                axis,
                law: if saturated {
                    g.linearise(axis, &op).saturated()
                } else {
                    g.linearise(axis, &op)
                },
                inner,
                plant: AxisPlant {
                    drag_per_s: drag,
                    tau_s: f.tau_s,
                    gain,
                    ideal_rates: f.px4_rates,
                    rate_loop: f.rate_loop,
                },
                dt: f.dt,
                n_pos: f.n_pos,
                n_att: f.n_att,
            };
            let k = 1.0 / f.thrust_ratio;
            out.push([
                axis(Axis::Horizontal, k, f.drag_per_s, false),
                axis(Axis::Vertical, b, 0.0, false),
                axis(Axis::Horizontal, k, f.drag_per_s, true),
            ]);
        }
        Ok(out)
    }

    /// The margins of the law `g` flown in this loop ([`LoopMargins`]; for ABS the worse of
    /// its two operating points, or its drifted loop's when that one is unstable).
    pub fn margins(&self, g: &LawGains) -> Result<LoopMargins, MarginError> {
        let e = MarginError::from;
        let mut worst: Option<LoopMargins> = None;
        for [xy, z, sat] in self.loops(g)? {
            let this = LoopMargins {
                xy: xy.margins().map_err(e)?,
                z: z.margins().map_err(e)?,
                xy_saturated: sat.phase_only().map_err(e)?,
            };
            let score = |m: &LoopMargins| m.xy.gain().min(m.z.gain());
            if worst.as_ref().is_none_or(|w| score(&this) < score(w)) {
                worst = Some(this);
            }
        }
        if let Some([xy, z, sat]) = self.drifted_loops(g)? {
            let drifted = LoopMargins {
                xy: xy.margins().map_err(e)?,
                z: z.margins().map_err(e)?,
                xy_saturated: sat.phase_only().map_err(e)?,
            };
            if !(drifted.xy.stable && drifted.z.stable && drifted.xy_saturated.stable) {
                return Ok(drifted);
            }
        }
        worst.ok_or(MarginError::NoOperatingPoint)
    }

    /// Whether the law `g` meets the stated margins ([`LoopModel::spec`]): both axes' linear loops
    /// stable with the gain and phase margin, and the horizontal loop stable while the
    /// thrust vector saturates. The cheap test ([`crate::margins::AxisLoop::meets`]).
    pub fn meets_margins(&self, g: &LawGains) -> Result<bool, MarginError> {
        let e = MarginError::from;
        for [xy, z, sat] in self.loops(g)? {
            for l in [&xy, &z] {
                if !l.meets(self.spec.gain, self.spec.phase_deg).map_err(e)? {
                    return Ok(false);
                }
            }
            if !sat.meets(1.0, self.spec.saturated_phase_deg).map_err(e)? {
                return Ok(false);
            }
        }
        if let Some(loops) = self.drifted_loops(g)? {
            for l in &loops {
                if !l.stable().map_err(e)? {
                    return Ok(false);
                }
            }
        }
        Ok(true)
    }

    /// Why the law `g` falls short of the stated margins (`None`: it does not): the first
    /// test of [`LoopModel::meets_margins`] that fails, with the margin it found — only that
    /// one computed (a refusal stays cheap).
    pub fn margin_shortfall(&self, g: &LawGains) -> Result<Option<String>, MarginError> {
        let e = MarginError::from;
        let spec = self.spec;
        let pole = |p: nalgebra::Complex<f64>| format!("{:+.2}{:+.2}j s⁻¹", p.re, p.im);
        for [xy, z, sat] in self.loops(g)? {
            for (axis, l) in [("x,y", &xy), ("z", &z)] {
                if !l.stable().map_err(e)? {
                    return Ok(Some(format!(
                        "is unstable on {axis}: pole {}",
                        pole(l.pole().map_err(e)?)
                    )));
                }
                if !l.meets_gain(spec.gain).map_err(e)? {
                    let (up, down) = l.gain_margins().map_err(e)?;
                    let (up, down) = (up.unwrap_or(f64::INFINITY), down.unwrap_or(f64::INFINITY));
                    let (gm, dir) = if up <= down {
                        (up, "more")
                    } else {
                        (down, "less")
                    };
                    return Ok(Some(format!(
                        "leaves a gain margin of {gm:.2} on {axis} (stated {}: {gm:.2}× {dir} \
                         specific force than the model loses it)",
                        spec.gain
                    )));
                }
                if !l.meets_phase(spec.phase_deg).map_err(e)? {
                    let pm = l.phase_margin().map_err(e)?.unwrap_or(180.0);
                    return Ok(Some(format!(
                        "leaves a phase margin of {pm:.0}° on {axis} (stated {}°)",
                        spec.phase_deg
                    )));
                }
            }
            if !sat.stable().map_err(e)? {
                return Ok(Some(format!(
                    "is unstable on x,y while the thrust vector saturates (the law then leaves \
                     ṙ3d out): pole {}",
                    pole(sat.pole().map_err(e)?)
                )));
            }
            if !sat.meets_phase(spec.saturated_phase_deg).map_err(e)? {
                let pm = sat.phase_margin().map_err(e)?.unwrap_or(180.0);
                return Ok(Some(format!(
                    "leaves a phase margin of {pm:.0}° on x,y while the thrust vector saturates \
                     (the law then leaves ṙ3d out; stated {}°)",
                    spec.saturated_phase_deg
                )));
            }
        }
        if let (Some(loops), LawGains::Abs(abs)) = (self.drifted_loops(g)?, g) {
            for (axis, l) in [
                ("x,y", &loops[0]),
                ("z", &loops[1]),
                ("x,y saturated", &loops[2]),
            ] {
                if !l.stable().map_err(e)? {
                    return Ok(Some(format!(
                        "is unstable on {axis} with its mass estimate at the projection's bound \
                         ({}× the initial; a horizontal error drives it there): pole {}",
                        abs.mass_max_ratio,
                        pole(l.pole().map_err(e)?)
                    )));
                }
            }
        }
        Ok(None)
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
        if self.passes(g)? {
            return Ok(());
        }
        let why = self
            .margin_shortfall(g)
            .map_err(|why| self.margin_refusal(g, why))?
            .unwrap_or_else(|| "falls short of the stated margins".into());
        Err(self.margin_refusal(g, why))
    }

    /// The rule book without the margins' message: ranges and Routh conditions, the attitude
    /// gains and the cross term refused as at load; then whether the margins are met.
    fn passes(&self, g: &LawGains) -> Result<bool, FieldError> {
        g.validate().map_err(|e| e.within("gains"))?;
        self.attitude
            .validate()
            .map_err(|e| e.within("attitude_gains"))?;
        let c = self.attitude.cross_term_weight;
        if c != 0.0 {
            self.check_cross_term(g, c)?;
        }
        self.meets_margins(g)
            .map_err(|why| self.margin_refusal(g, why))
    }

    /// The refusal by the margins ([`LoopModel::spec`]): field `gains`, the loop and why.
    fn margin_refusal(&self, g: &LawGains, why: impl std::fmt::Display) -> FieldError {
        FieldError::new(
            "gains",
            format!(
                "{} on {} ({}) {why} (flight::margins)",
                g.kind(),
                self.vehicle,
                self.flight.describe(),
            ),
        )
    }

    /// [`LoopModel::check`] of a change from the gains `from` (flying, or the defaults a file
    /// overrides) to `to`: refused the same way, and when it is the margins that refuse, the
    /// message adds the nearest acceptable value of the gain that changed (field
    /// `gains.<name>`; of each, on the way from `from` to `to`, when several changed).
    pub fn check_change(&self, from: &LawGains, to: &LawGains) -> Result<(), FieldError> {
        let Err(e) = self.check(to) else {
            return Ok(());
        };
        if e.field != "gains" || from.kind() != to.kind() {
            return Err(e);
        }
        let a = from.named();
        let b = to.named();
        let changed: Vec<(String, f64, f64)> = a
            .iter()
            .zip(&b)
            .filter(|(x, y)| x.1 != y.1)
            .map(|(x, y)| (x.0.clone(), x.1, y.1))
            .collect();
        if changed.is_empty() {
            return Err(e);
        }
        // The gains at t ∈ [0, 1] of the way: geometric where both ends have one sign.
        let at = |t: f64| -> Option<LawGains> {
            let mut patch = position_control::gains::GainPatch::new(from.kind());
            for (n, x, y) in &changed {
                let v = if x * y > 0.0 {
                    x * (y / x).powf(t)
                } else {
                    x + (y - x) * t
                };
                patch.set(n, v).ok()?;
            }
            from.patched(&patch).ok()
        };
        // The rule book's verdict without its message (the margins' cheap test).
        let ok = |t: f64| at(t).is_some_and(|g| self.acceptable(&g));
        let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
        for _ in 0..7 {
            let mid = 0.5 * (lo + hi);
            if ok(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        // No accepted point found on the way: only a nearest value if `from` itself is
        // accepted (asked only now: the flying gains always are, and a refusal stays cheap).
        if lo == 0.0 && self.check(from).is_err() {
            return Err(e);
        }
        let Some(near) = at(lo) else {
            return Err(e);
        };
        let nearest = changed
            .iter()
            .map(|(n, x, _)| format!("{n} {:.3} (from {x})", near.value_of(n).unwrap_or(f64::NAN)))
            .collect::<Vec<_>>()
            .join(", ");
        let field = match changed.as_slice() {
            [(n, _, _)] => format!("gains.{n}"),
            _ => "gains".into(),
        };
        Err(FieldError::new(
            field,
            format!(
                "{}; the nearest acceptable: {nearest}",
                e.reason.trim_end_matches(" (flight::margins)")
            ) + " (flight::margins)",
        ))
    }

    /// The largest value of the gain `name` of `g` the rule book accepts, between its value
    /// (accepted) and `factor` times it, to 1% (`None`: `g` is refused, or the whole way is
    /// accepted) — the headroom `quadstack gains check` prints.
    pub fn limit_of(&self, g: &LawGains, name: &str, factor: f64) -> Option<f64> {
        let v0 = g.value_of(name)?;
        let ok = |v: f64| g.with_value(name, v).is_ok_and(|g| self.acceptable(&g));
        if !ok(v0) || ok(v0 * factor) {
            return None;
        }
        Some(geometric_edge(v0, v0 * factor, &ok))
    }

    /// The warning for accepted gains near the stated margins (within 25% of the gain margin,
    /// 10° of a phase margin), as loading prints it and the ground link answers it (`None`:
    /// not near, or not computable).
    pub fn near_margins(&self, g: &LawGains) -> Option<String> {
        self.near(g, &self.margins(g).ok()?)
    }

    /// [`LoopModel::near_margins`] from margins already computed for `g`.
    pub fn near(&self, g: &LawGains, m: &LoopMargins) -> Option<String> {
        let s = self.spec;
        let mut near = Vec::new();
        for (axis, a) in [("x,y", m.xy), ("z", m.z)] {
            if a.gain() < 1.25 * s.gain {
                near.push(format!(
                    "gain margin {:.2} on {axis} (stated {})",
                    a.gain(),
                    s.gain
                ));
            }
            if a.phase() < s.phase_deg + 10.0 {
                near.push(format!(
                    "phase margin {:.0}° on {axis} (stated {}°)",
                    a.phase(),
                    s.phase_deg
                ));
            }
        }
        if m.xy_saturated.phase() < s.saturated_phase_deg + 10.0 {
            near.push(format!(
                "phase margin {:.0}° on x,y while saturated (stated {}°)",
                m.xy_saturated.phase(),
                s.saturated_phase_deg
            ));
        }
        (!near.is_empty()).then(|| {
            format!(
                "{} on {}: accepted, near the stated margins: {} (quadstack gains check)",
                g.kind(),
                self.vehicle,
                near.join(", ")
            )
        })
    }

    /// The fastest time scales of `g` ([`LawGains::time_scaled`]) that this loop's rule book
    /// accepts, per axis, and the gains at them: the law's own design slowed down until it
    /// keeps the stated margins in a slower loop (PX4's identified rate loop). First σ_z ∈
    /// [1/20, 1], the fastest whose vertical loop keeps the margins (through PX4 the thrust
    /// passes the dead time, not the rate loop's lag: [`crate::margins`]); then σ, the fastest
    /// the whole rule book accepts with z held at σ_z (`z_time_scale` = σ_z/σ). CASCADE, whose
    /// z gains are its own, gets one σ (σ_z = σ). Each σ by [`fastest`], the answer checked;
    /// `None` when not even σ = 1/20 is accepted.
    pub fn time_scale_for(&self, g: &LawGains) -> Option<TimeScales> {
        let r = g.z_time_scale();
        let sigma_z = match g.kind() {
            position_control::LawKind::Cascade => None,
            _ => Some(fastest(|s| {
                g.time_scaled(s).is_ok_and(|x| self.vertical_acceptable(&x))
            })?),
        };
        let at = |s: f64| {
            let x = g.time_scaled(s).ok()?;
            let x = match sigma_z {
                Some(sz) => x.with_value("z_time_scale", r * sz / s).ok()?,
                None => x,
            };
            self.acceptable(&x).then_some(x)
        };
        let sigma = fastest(|s| at(s).is_some())?;
        at(sigma).map(|gains| TimeScales {
            sigma,
            sigma_z: sigma_z.unwrap_or(sigma),
            gains,
        })
    }

    /// Whether the vertical loop of `g` keeps the stated margins at every operating point, and
    /// ABS's drifted vertical loop stable ([`LoopModel::meets_margins`]).
    fn vertical_acceptable(&self, g: &LawGains) -> bool {
        let e = |l: &crate::margins::AxisLoop| {
            l.meets(self.spec.gain, self.spec.phase_deg)
                .unwrap_or(false)
        };
        let drifted_stable = match self.drifted_loops(g) {
            Ok(Some([_, z, _])) => z.stable().unwrap_or(false),
            Ok(None) => true,
            Err(_) => false,
        };
        drifted_stable
            && self
                .loops(g)
                .is_ok_and(|ls| ls.iter().all(|[_, z, _]| e(z)))
    }

    /// Whether [`LoopModel::check`] accepts `g`, without building its message.
    fn acceptable(&self, g: &LawGains) -> bool {
        matches!(self.passes(g), Ok(true))
    }

    fn check_cross_term(&self, g: &LawGains, c: f64) -> Result<(), FieldError> {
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
