//! `quadstack gains`: every law's closed-loop margins for a vehicle or a deployment
//! (`check`), and the model checked against flight (`sweep`): each law's main gains raised
//! step by step in the in-process flight until it is lost or leaves a 1 m bound, beside the
//! gain at which the model ([`flight::margins`]) says the loop is lost.

use anyhow::{Context, Result};
use flight::rules::{LoopMargins, LoopModel};
use flight::scenario::Scenario;
use position_control::LawKind;

/// The gains swept, per law: the ones that set its bandwidth.
pub const MAIN_GAINS: [(LawKind, &[&str]); 9] = [
    (LawKind::Pd, &["kp", "kd"]),
    (LawKind::Pid, &["kp", "ki"]),
    (LawKind::Bs, &["k1", "k2"]),
    (LawKind::Ibs, &["k1", "ki"]),
    (LawKind::Sm, &["lambda", "mu"]),
    (LawKind::Abs, &["k1", "gamma"]),
    (LawKind::Ism, &["ki", "mu"]),
    (LawKind::Stsm, &["k_alpha", "lambda"]),
    (LawKind::Cascade, &["xy_p", "xy_vel_p"]),
];

/// The sweep's step: each value 1.25× the last.
pub const STEP: f64 = 1.25;
/// Steps at most (1.25^30 ≈ 800×).
pub const STEPS: usize = 30;
/// A flight leaves the bound when any axis's error exceeds this [m].
pub const BOUND_M: f64 = 1.0;
/// The grid on which every value the rule book accepts is flown: each 1.05× the last (the
/// scan's ×1.25 steps over losses that come and go with the gain: STSM λ on the Iris hover
/// is lost at 17.5-18.0 and flies at 19).
pub const ACCEPTED_STEP: f64 = 1.05;

/// The two trajectories of the sweep.
pub fn trajectories() -> [(&'static str, &'static str); 2] {
    [
        (
            "hover",
            "trajectory = { kind = \"hover\", altitude_m = 2.0 }\n\
             [plant]\ninitial_offset_ned_m = [0.2, -0.2, 0.1]\n",
        ),
        (
            "circle",
            "trajectory = { kind = \"circular\", radius_m = 2.0, omega_rad_s = 0.5, altitude_m = 2.0 }\n",
        ),
    ]
}

/// The scenario of the sweep (the issue's: 20 s, m̂/m 0.9).
pub fn scenario(vehicle: &str, law: LawKind, trajectory: &str) -> Result<Scenario> {
    let text = format!(
        "vehicle = \"{vehicle}\"\nlaw = \"{}\"\nduration_s = 20.0\nmass_estimate_ratio = 0.9\n{trajectory}",
        law.name()
    );
    Scenario::from_toml_str(&text, std::path::Path::new("gains-sweep.toml"))
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// One gain swept on one vehicle and trajectory.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SweepRow {
    pub law: LawKind,
    pub gain: String,
    pub vehicle: String,
    pub trajectory: String,
    pub shipped: f64,
    /// The first value flown that was lost or left the bound (`None`: none within the sweep):
    /// the scan's, bisected to 1.5%, or the first accepted value lost when that comes first.
    pub flown_limit: Option<f64>,
    /// The first value the model finds unstable, linear or saturated (`None`: none).
    pub model_limit: Option<f64>,
    /// The first value the model finds unstable as linear.
    pub linear_limit: Option<f64>,
    /// The first value the rule book refuses ([`flight::rules::LoopModel::check`]).
    pub rule_limit: Option<f64>,
    /// How many values the rule book accepts were flown ([`ACCEPTED_STEP`] apart, from the
    /// shipped one), and the first of them that was lost or left the bound (`None`: none).
    pub accepted_flown: usize,
    pub accepted_lost: Option<f64>,
    /// The largest ω_d chatter among the accepted values' flights [rad/s]
    /// ([`flight::metrics::Effort::chatter_rad_s`]).
    pub accepted_chatter_rad_s: f64,
}

/// Whether the model says the loop is lost (either loop unstable).
pub fn unstable(m: &LoopMargins) -> bool {
    !(m.xy.stable && m.z.stable && m.xy_saturated.stable)
}

/// Sweep `gain` of `law` (module docs): a scan in steps of [`STEP`], then a bisection to
/// 1.5% between the last value that holds and the first that does not.
pub fn sweep_one(vehicle: &str, law: LawKind, gain: &str, traj: (&str, &str)) -> Result<SweepRow> {
    let base = scenario(vehicle, law, traj.1)?;
    let shipped = base.law;
    let v0 = shipped
        .value_of(gain)
        .with_context(|| format!("{} has no {gain}", law.name()))?;
    // The model of the flight as flown (its 10% mass error included), and the rule book's.
    let model = LoopModel::flown(&base);
    let rules = LoopModel::of(&base);
    let with = |v: f64| shipped.with_value(gain, v).ok();
    let mut values = Vec::new();
    for i in 0..STEPS {
        let v = v0 * STEP.powi(i as i32);
        // Beyond a gain's range the sweep ends.
        if with(v).is_none() {
            break;
        }
        values.push(v);
    }
    let flight_of = |v: f64| {
        let mut s = base.clone();
        s.law = with(v).unwrap_or(shipped);
        s
    };
    let lost = |r: &flight::judge::RunResult| {
        r.diverged || r.metrics.x.max.max(r.metrics.y.max).max(r.metrics.z.max) > BOUND_M
    };
    let scenarios: Vec<Scenario> = values.iter().map(|v| flight_of(*v)).collect();
    let flown = flight::batch::run_all(&scenarios);
    let flown_limit = flown.iter().position(lost).map(|i| {
        refine(&values, i, |v| {
            lost(&flight::sim::run(&flight_of(v), None).0)
        })
    });
    let model_lost = |v: f64, linear_only: bool| match with(v).map(|g| model.margins(&g)) {
        Some(Ok(m)) if linear_only => !(m.xy.stable && m.z.stable),
        Some(Ok(m)) => unstable(&m),
        _ => true,
    };
    let first = |linear_only: bool| {
        values
            .iter()
            .position(|v| model_lost(*v, linear_only))
            .map(|i| refine(&values, i, |v| model_lost(v, linear_only)))
    };
    // Every value the rule book accepts, flown.
    let mut accepted = Vec::new();
    for i in 0.. {
        let v = v0 * ACCEPTED_STEP.powi(i);
        match with(v) {
            Some(g) if rules.check(&g).is_ok() && i < 1000 => accepted.push(v),
            _ => break,
        }
    }
    let accepted_flights =
        flight::batch::run_all(&accepted.iter().map(|v| flight_of(*v)).collect::<Vec<_>>());
    let accepted_lost = accepted
        .iter()
        .zip(&accepted_flights)
        .find(|(_, r)| lost(r))
        .map(|(v, _)| *v);
    let accepted_chatter_rad_s = accepted_flights
        .iter()
        .map(|r| r.effort.chatter_rad_s)
        .fold(0.0, f64::max);
    // A loss among the accepted values comes first (the scan stepped over it).
    let flown_limit = match (flown_limit, accepted_lost) {
        (Some(f), Some(a)) => Some(f.min(a)),
        (f, a) => f.or(a),
    };
    Ok(SweepRow {
        law,
        gain: gain.to_string(),
        vehicle: vehicle.to_string(),
        trajectory: traj.0.to_string(),
        shipped: v0,
        flown_limit,
        model_limit: first(false),
        linear_limit: first(true),
        rule_limit: {
            let refused = |v: f64| with(v).is_none_or(|g| rules.check(&g).is_err());
            values
                .iter()
                .position(|v| refused(*v))
                .map(|i| refine(&values, i, refused))
        },
        accepted_flown: accepted.len(),
        accepted_lost,
        accepted_chatter_rad_s,
    })
}

/// The first value lost between `values[i-1]` (holds) and `values[i]` (lost), by bisection
/// on a geometric scale to 1.5%.
fn refine(values: &[f64], i: usize, lost: impl Fn(f64) -> bool) -> f64 {
    if i == 0 {
        return values[0];
    }
    let (mut lo, mut hi) = (values[i - 1], values[i]);
    while hi / lo > 1.015 {
        let mid = (lo * hi).sqrt();
        if lost(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// Every row of the sweep.
pub fn sweep(vehicles: &[&str]) -> Result<Vec<SweepRow>> {
    let mut rows = Vec::new();
    for v in vehicles {
        for (law, gains) in MAIN_GAINS {
            for gain in gains {
                for t in trajectories() {
                    rows.push(sweep_one(v, law, gain, t)?);
                }
            }
        }
    }
    Ok(rows)
}

/// The sweep as a table: shipped value, flown limit, model limit, their ratio.
pub fn sweep_table(rows: &[SweepRow]) -> String {
    let f = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.3}"));
    let mut out = String::from(
        "| law | gain | vehicle | trajectory | shipped | flown limit | model limit | model/flown | linear limit | refused from | accepted: flown, first lost | accepted: worst chatter [rad/s] |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let ratio = match (r.model_limit, r.flown_limit) {
            (Some(m), Some(f)) => format!("{:.2}", m / f),
            _ => "-".into(),
        };
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}, {} | {:.3} |\n",
            r.law.name(),
            r.gain,
            r.vehicle,
            r.trajectory,
            r.shipped,
            f(r.flown_limit),
            f(r.model_limit),
            ratio,
            f(r.linear_limit),
            f(r.rule_limit),
            r.accepted_flown,
            f(r.accepted_lost),
            r.accepted_chatter_rad_s,
        ));
    }
    out
}

/// `quadstack gains check`: each law's margins in the loop of `sc` (its vehicle, rates,
/// attitude gains and plant; the model errors left out: the rule book's loop), with the
/// rule book's verdict.
pub fn check_table(
    sc: &Scenario,
    laws: &[LawKind],
    gains: &position_control::gains::GainSet,
    spec: flight::rules::MarginSpec,
) -> String {
    let mut model = LoopModel::of(sc);
    model.spec = spec;
    let mut out = format!(
        "quadstack gains check: {} ({}); stated: gain margin ≥ {} both ways, phase ≥ {}° (x,y and z), \
         phase ≥ {}° while saturated (x,y)\n\n\
         | law | x,y gain margin (up / down) | x,y phase | z gain margin (up / down) | z phase | saturated x,y phase | rightmost pole x,y / z [1/s] | verdict | main gains accepted up to |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        model.vehicle,
        model.flight.describe(),
        spec.gain,
        spec.phase_deg,
        spec.saturated_phase_deg
    );
    let g = |x: Option<f64>| x.map_or("∞".to_string(), |v| format!("{v:.2}"));
    let p = |x: Option<f64>| x.map_or("> 180°".to_string(), |v| format!("{v:.0}°"));
    let pole = |z: nalgebra::Complex<f64>| format!("{:.2}{:+.2}j", z.re, z.im);
    for law in laws {
        let gs = if *law == sc.law.kind() {
            sc.law
        } else {
            gains.get(*law)
        };
        let verdict = match model.check(&gs) {
            Ok(()) => "accepted".to_string(),
            Err(e) => format!("refused: {}", e.reason),
        };
        // How far each main gain may be raised (×100 at most) before the rule refuses it.
        let headroom = MAIN_GAINS
            .iter()
            .find(|(k, _)| k == law)
            .map(|(_, names)| {
                names
                    .iter()
                    .map(|n| match model.limit_of(&gs, n, 100.0) {
                        Some(v) => format!("{n} {v:.3}"),
                        None if model.check(&gs).is_ok() => format!("{n} > 100×"),
                        None => format!("{n} -"),
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default();
        match model.margins(&gs) {
            Ok(m) => out.push_str(&format!(
                "| {} | {} / {} | {} | {} / {} | {} | {} | {} / {} | {} | {headroom} |\n",
                law.name(),
                g(m.xy.gain_up),
                g(m.xy.gain_down),
                p(m.xy.phase_deg),
                g(m.z.gain_up),
                g(m.z.gain_down),
                p(m.z.phase_deg),
                p(m.xy_saturated.phase_deg),
                pole(m.xy.pole),
                pole(m.z.pole),
                verdict
            )),
            Err(e) => out.push_str(&format!(
                "| {} | - | - | - | - | - | - | {verdict}: {e} | {headroom} |\n",
                law.name()
            )),
        }
    }
    out
}

/// Rows where both limits exist, and how many of them agree within `tolerance` (0.2: 20%).
pub fn agreement(rows: &[SweepRow], tolerance: f64) -> (usize, usize) {
    let both: Vec<f64> = rows
        .iter()
        .filter_map(|r| Some(r.model_limit? / r.flown_limit?))
        .collect();
    let within = both
        .iter()
        .filter(|x| (**x - 1.0).abs() <= tolerance)
        .count();
    (within, both.len())
}
