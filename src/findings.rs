//! The thesis's findings (shared/evaluation.md), checked one by one on our matrix.
//!
//! A finding is judged on the thesis's own four laws (PD, PID, BS, SM) over the cells the
//! thesis reports (hover and circular; calm and wind); our added laws are described in the
//! detail line. Nothing here is tuned to make a finding hold: each check is the finding's
//! statement applied to the numbers.

use position_control::gains::GainSet;
use position_control::{LawGains, LawKind};
use serde::Serialize;
use vehicle::G;

use crate::scenario::Scenario;
use crate::sim::RunResult;

/// What the findings' explanations are computed from: the gains flown and the model error.
#[derive(Debug, Clone)]
pub struct Flown {
    pub gains: GainSet,
    /// Thrust the controller gets per thrust it believes it asks for: mass_estimate_ratio /
    /// thrust_coefficient_ratio (the controller believes m is ρ m and the rotors make 1/κ).
    pub rho: f64,
    /// The 5% settling band of the hover and circle [m].
    pub band_m: f64,
}

impl Flown {
    /// From the matrix's scenarios (they share the model error and L).
    pub fn of(scenarios: &[Scenario], gains: &GainSet) -> Self {
        let s = scenarios.first();
        Self {
            gains: gains.clone(),
            rho: s.map_or(0.9, |s| s.mass_estimate_ratio / s.thrust_coefficient_ratio),
            band_m: s.map_or(0.1, |s| {
                crate::metrics::ST_BAND * s.trajectory.characteristic_length_m()
            }),
        }
    }

    /// The unmodelled acceleration at hover, d = g (1/ρ − 1) [m/s²].
    pub fn d(&self) -> f64 {
        G * (1.0 / self.rho - 1.0)
    }

    /// The one-dimensional model's steady altitude error of a non-integral law at hover:
    /// PD d/k_P; BS d/(k1 (k1 + k2)) (eq. 51 with z2 = k1 z1); SM atanh(d/μ)/λ (eq. 87's
    /// reaching term balancing d; `None` if μ ≤ |d|: no sliding).
    pub fn steady_error_m(&self, law: LawKind) -> Option<f64> {
        let d = self.d();
        // The altitude loop's gains (`z_time_scale`).
        match self.gains.get(law).vertical() {
            LawGains::Pd(g) => Some(d / g.kp),
            LawGains::Bs(g) => Some(d / (g.k1 * (g.k1 + g.k2))),
            LawGains::Sm(g) => (d.abs() < g.mu).then(|| (d / g.mu).atanh() / g.lambda),
            _ => None,
        }
    }
}

/// Under wind, a steady x offset (mean over the run's last 20 s) below this counts as "near
/// zero" [m] — 1% of the 2 m characteristic length.
pub const NEAR_ZERO_OFFSET_M: f64 = 0.02;

/// One checked finding.
#[derive(Debug, Clone, Serialize)]
pub struct Finding {
    pub id: u32,
    pub statement: &'static str,
    /// `None` when the matrix lacks the runs the finding needs.
    pub holds: Option<bool>,
    pub detail: String,
}

const THESIS_LAWS: [LawKind; 4] = [LawKind::Pd, LawKind::Pid, LawKind::Bs, LawKind::Sm];
const CELLS: [(&str, &str); 4] = [
    ("hover", "calm"),
    ("circular", "calm"),
    ("hover", "wind"),
    ("circular", "wind"),
];

fn find<'a>(runs: &'a [RunResult], law: LawKind, traj: &str, cond: &str) -> Option<&'a RunResult> {
    runs.iter()
        .find(|r| r.law == law && r.trajectory == traj && r.condition == cond)
}

/// Check the four findings on a set of runs, explained from what was flown.
pub fn check(runs: &[RunResult], flown: &Flown) -> Vec<Finding> {
    vec![
        finding1(runs, flown),
        finding2(runs, flown),
        finding3(runs),
        finding4(runs),
    ]
}

fn m(x: Option<f64>) -> String {
    x.map_or("unbounded".into(), |v| format!("{v:.3} m"))
}

fn cells_with_all<'a>(
    runs: &'a [RunResult],
    laws: &[LawKind],
) -> Vec<(&'static str, &'static str, Vec<&'a RunResult>)> {
    CELLS
        .iter()
        .filter_map(|(t, c)| {
            let rs: Option<Vec<_>> = laws.iter().map(|l| find(runs, *l, t, c)).collect();
            rs.map(|rs| (*t, *c, rs))
        })
        .collect()
}

fn finding1(runs: &[RunResult], flown: &Flown) -> Finding {
    let statement =
        "PID has the lowest altitude MAE and IAE; among non-integral laws SM is best; BS is worst.";
    let cells = cells_with_all(runs, &THESIS_LAWS);
    if cells.is_empty() {
        return Finding {
            id: 1,
            statement,
            holds: None,
            detail: "needs PD, PID, BS, SM on hover/circular".into(),
        };
    }
    let (mut pid_best, mut sm_best, mut bs_worst) = (true, true, true);
    let mut detail = Vec::new();
    for (t, c, rs) in &cells {
        let by = |l: LawKind| {
            rs.iter()
                .find(|r| r.law == l)
                .map(|r| (r.metrics.z.mae, r.metrics.z.iae))
        };
        let (pd, pid, bs, sm) = (
            by(LawKind::Pd).unwrap_or_default(),
            by(LawKind::Pid).unwrap_or_default(),
            by(LawKind::Bs).unwrap_or_default(),
            by(LawKind::Sm).unwrap_or_default(),
        );
        pid_best &= pid.0 < pd.0.min(bs.0).min(sm.0) && pid.1 < pd.1.min(bs.1).min(sm.1);
        sm_best &= sm.0 < pd.0.min(bs.0) && sm.1 < pd.1.min(bs.1);
        let worst = bs.0 > pd.0.max(sm.0).max(pid.0) && bs.1 > pd.1.max(sm.1).max(pid.1);
        bs_worst &= worst;
        detail.push(format!(
            "{t}/{c}: z MAE PD {:.3} PID {:.3} BS {:.3} SM {:.3}",
            pd.0, pid.0, bs.0, sm.0
        ));
    }
    let mut d = format!(
        "PID lowest: {}; SM best non-integral: {}; BS worst: {}. ",
        yes(pid_best),
        yes(sm_best),
        yes(bs_worst)
    );
    d.push_str(&detail.join("; "));
    if !bs_worst {
        if let (LawGains::Pd(pd), LawGains::Bs(bs)) =
            (flown.gains.get(LawKind::Pd), flown.gains.get(LawKind::Bs))
        {
            d.push_str(&format!(
                ". With these gains BS's altitude loop (s²+{:.3}s+{:.3}) is stiffer than PD's (s²+{:.3}s+{:.3}): under the model error d = g(1/{:.3}−1) = {:.3} m/s² its steady error is d/{:.3} = {} against PD's d/{:.3} = {}, so PD, not BS, is worst.",
                bs.k1 + bs.k2,
                bs.k1 * (bs.k1 + bs.k2),
                pd.kd,
                pd.kp,
                flown.rho,
                flown.d(),
                bs.k1 * (bs.k1 + bs.k2),
                m(flown.steady_error_m(LawKind::Bs)),
                pd.kp,
                m(flown.steady_error_m(LawKind::Pd)),
            ));
        }
    }
    Finding {
        id: 1,
        statement,
        holds: Some(pid_best && sm_best && bs_worst),
        detail: d,
    }
}

fn finding2(runs: &[RunResult], flown: &Flown) -> Finding {
    let statement = "Only the integral laws settle within 5% in altitude.";
    let cells = cells_with_all(runs, &THESIS_LAWS);
    if cells.is_empty() {
        return Finding {
            id: 2,
            statement,
            holds: None,
            detail: "needs PD, PID, BS, SM on hover/circular".into(),
        };
    }
    let mut holds = true;
    let mut detail = Vec::new();
    for (t, c, rs) in &cells {
        for r in rs {
            let settles = r.metrics.z.st.is_some();
            let integral = r.law == LawKind::Pid;
            if settles != integral {
                holds = false;
                detail.push(format!(
                    "{} {t}/{c} {} (z MAE {:.3} m, band {:.3} m)",
                    r.law,
                    if settles { "settles" } else { "never settles" },
                    r.metrics.z.mae,
                    flown.band_m
                ));
            }
        }
    }
    let mut d = if detail.is_empty() {
        "PID settles in every cell; PD, BS and SM never do.".to_string()
    } else {
        format!("exceptions: {}", detail.join("; "))
    };
    if !holds {
        if let LawGains::Sm(sm) = flown.gains.get(LawKind::Sm) {
            let e = flown.steady_error_m(LawKind::Sm);
            d.push_str(&format!(
                ". SM's steady altitude error is atanh(d/μ)/λ = atanh({:.3}/{:.3})/{:.3} = {}, {} the {:.3} m band (the thesis measured 0.1 m), so SM {}; PD ({}) and BS ({}) {}.",
                flown.d(),
                sm.mu,
                sm.lambda,
                m(e),
                if e.is_some_and(|e| e < flown.band_m) { "inside" } else { "outside" },
                flown.band_m,
                if e.is_some_and(|e| e < flown.band_m) { "settles too" } else { "does not settle" },
                m(flown.steady_error_m(LawKind::Pd)),
                m(flown.steady_error_m(LawKind::Bs)),
                if [LawKind::Pd, LawKind::Bs].iter().all(|l| flown.steady_error_m(*l).is_some_and(|e| e > flown.band_m)) { "never do" } else { "are inside it too" },
            ));
        }
    }
    Finding {
        id: 2,
        statement,
        holds: Some(holds),
        detail: d,
    }
}

fn finding3(runs: &[RunResult]) -> Finding {
    let statement =
        "Under wind the integral laws keep the x error near zero; the others show a steady offset.";
    let mut holds = true;
    let mut any = false;
    let mut parts = Vec::new();
    for t in ["hover", "circular"] {
        for l in THESIS_LAWS {
            if let Some(r) = find(runs, l, t, "wind") {
                any = true;
                let off = r.steady_offset_m[0].abs();
                let near_zero = off < NEAR_ZERO_OFFSET_M;
                let integral = l == LawKind::Pid;
                if near_zero != integral {
                    holds = false;
                }
                parts.push(format!("{l} {t} {:+.3}", r.steady_offset_m[0]));
            }
        }
    }
    let ours: Vec<String> = runs
        .iter()
        .filter(|r| {
            r.condition == "wind" && r.trajectory == "hover" && !THESIS_LAWS.contains(&r.law)
        })
        .map(|r| format!("{} {:+.3}", r.law, r.steady_offset_m[0]))
        .collect();
    Finding {
        id: 3,
        statement,
        holds: any.then_some(holds),
        detail: format!(
            "steady x offset (mean of the last 20 s, m; near zero < {NEAR_ZERO_OFFSET_M}): {}; ours on hover: {}",
            parts.join(", "),
            ours.join(", ")
        ),
    }
}

fn finding4(runs: &[RunResult]) -> Finding {
    let statement =
        "The adaptive law brings the altitude error back into the 5% band after the mass step.";
    let Some(r) = runs
        .iter()
        .find(|r| r.law == LawKind::Abs && r.condition == "mass-step")
    else {
        return Finding {
            id: 4,
            statement,
            holds: None,
            detail: "needs ABS under mass-step".into(),
        };
    };
    let Some(m) = r.mass_step else {
        return Finding {
            id: 4,
            statement,
            holds: None,
            detail: "no mass step in the run".into(),
        };
    };
    Finding {
        id: 4,
        statement,
        holds: Some(m.recovery_s.is_some()),
        detail: format!(
            "ABS recovery {} after +{:.0}% mass at {} s (thesis: 13 s), peak |e_z| {:.3} m, mass estimate {:.3} kg (true {:.3} kg)",
            m.recovery_s.map_or("never".to_string(), |s| format!("{s:.2} s")),
            (m.ratio - 1.0) * 100.0,
            m.at_s,
            m.peak_error_m,
            m.mass_estimate_final_kg,
            m.mass_true_kg
        ),
    }
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}
