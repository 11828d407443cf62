//! Thesis-style tables of a set of runs, with the thesis's own figures beside ours
//! (`reference/seed_results.csv`, Tables II-V, embedded).

use std::collections::BTreeMap;
use std::fmt::Write;

use position_control::LawKind;

use crate::findings::Finding;
use crate::sim::RunResult;

/// Tables II-V of the thesis (PX4 SITL + Gazebo, Simulink controllers).
pub const SEED_RESULTS_CSV: &str = include_str!("../reference/seed_results.csv");

/// (condition, trajectory, law, metric) → [x, y, z].
pub type ThesisTable = BTreeMap<(String, String, String, String), [f64; 3]>;

/// Parse the thesis's results.
pub fn thesis_results() -> ThesisTable {
    let mut out = BTreeMap::new();
    let body: String = SEED_RESULTS_CSV
        .lines()
        .filter(|l| !l.starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n");
    let mut rd = csv::Reader::from_reader(body.as_bytes());
    for rec in rd.records().flatten() {
        let f = |i: usize| rec.get(i).unwrap_or("").to_string();
        let n = |i: usize| {
            rec.get(i)
                .and_then(|s| s.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        out.insert((f(0), f(1), f(2), f(3)), [n(4), n(5), n(6)]);
    }
    out
}

fn opt(v: Option<f64>) -> String {
    v.map_or("never".to_string(), |x| format!("{x:.2}"))
}

/// The full text report.
pub fn render(runs: &[RunResult], findings: &[Finding]) -> String {
    render_with(runs, findings, &[])
}

/// The report with rows flown by another controller beside the laws: `(name, run)`, e.g.
/// `("PX4", …)` — PX4's own cascade on the same plant (`compare --px4`), judged alike.
pub fn render_with(
    law_runs: &[RunResult],
    findings: &[Finding],
    others: &[(String, RunResult)],
) -> String {
    let runs: Vec<RunResult> = law_runs
        .iter()
        .cloned()
        .chain(others.iter().map(|(_, r)| r.clone()))
        .collect();
    let m = Matrix::of(&runs, law_runs, others);
    let mut s = String::new();
    error_tables(&m, &mut s);
    settling_tables(&m, &mut s);
    mass_step_table(law_runs, &mut s);
    effort_table(&m, &mut s);
    estimation_table(law_runs, &mut s);
    findings_section(findings, &mut s);
    s
}

/// What the tables are made of: the conditions and trajectories flown, the rows (the laws,
/// then the other controllers by name, in the order given), the runs and the thesis's figures.
struct Matrix<'a> {
    law_runs: &'a [RunResult],
    others: &'a [(String, RunResult)],
    conditions: Vec<&'static str>,
    trajectories: Vec<String>,
    laws: Vec<Row<'a>>,
    thesis: ThesisTable,
    /// The law column's width (`ISM via PX4`).
    w: usize,
}

impl<'a> Matrix<'a> {
    fn of(
        runs: &[RunResult],
        law_runs: &'a [RunResult],
        others: &'a [(String, RunResult)],
    ) -> Self {
        let conditions: Vec<&str> = ["calm", "wind"]
            .into_iter()
            .filter(|c| runs.iter().any(|r| r.condition == *c))
            .collect();
        let mut trajectories: Vec<String> = Vec::new();
        for r in runs {
            if r.condition != "mass-step" && !trajectories.contains(&r.trajectory) {
                trajectories.push(r.trajectory.clone());
            }
        }
        let mut laws: Vec<Row> = LawKind::ALL
            .into_iter()
            .filter(|l| law_runs.iter().any(|r| r.law == *l))
            .map(Row::Law)
            .collect();
        for (name, _) in others {
            if !laws.contains(&Row::Other(name.as_str())) {
                laws.push(Row::Other(name.as_str()));
            }
        }
        Self {
            law_runs,
            others,
            conditions,
            trajectories,
            w: laws
                .iter()
                .map(|l| l.name().len())
                .max()
                .unwrap_or(0)
                .max(8),
            laws,
            thesis: thesis_results(),
        }
    }

    /// The run of row `l` on trajectory `t` in condition `c`.
    fn get(&self, l: Row, t: &str, c: &str) -> Option<&'a RunResult> {
        match l {
            Row::Law(l) => self
                .law_runs
                .iter()
                .find(|r| r.law == l && r.trajectory == t && r.condition == c),
            Row::Other(n) => self
                .others
                .iter()
                .find(|(o, r)| o == n && r.trajectory == t && r.condition == c)
                .map(|(_, r)| r),
        }
    }
}

/// MAE and IAE per condition (the thesis's Tables II-V beside ours).
fn error_tables(m: &Matrix, s: &mut String) {
    let w = m.w;
    for (metric, unit, pick) in [
        (
            "MAE",
            "m",
            (|m: &crate::metrics::AxisMetrics| m.mae) as fn(&crate::metrics::AxisMetrics) -> f64,
        ),
        ("IAE", "m s", |m: &crate::metrics::AxisMetrics| m.iae),
    ] {
        for c in &m.conditions {
            let table = match (metric, *c) {
                ("MAE", "calm") => "Table II",
                ("IAE", "calm") => "Table III",
                ("MAE", "wind") => "Table IV",
                _ => "Table V",
            };
            let _ = writeln!(s, "\n{metric} [{unit}] of z1 = p − p_d, {c}   (ours | thesis {table}, PX4 SITL + Gazebo)");
            let _ = writeln!(
                s,
                "{:<19} {:<w$} {:>8} {:>8} {:>8}  | {:>7} {:>7} {:>7}",
                "trajectory", "law", "x", "y", "z", "x", "y", "z"
            );
            for t in &m.trajectories {
                for l in &m.laws {
                    let Some(r) = m.get(*l, t, c) else { continue };
                    let r_m = &r.metrics;
                    let th = match l {
                        Row::Law(_) => m.thesis.get(&(
                            c.to_string(),
                            t.clone(),
                            l.name().to_string(),
                            metric.to_string(),
                        )),
                        Row::Other(_) => None,
                    };
                    let ths = th.map_or(String::new(), |v| {
                        format!("{:>7} {:>7} {:>7}", fmt_t(v[0]), fmt_t(v[1]), fmt_t(v[2]))
                    });
                    let flag = if r.diverged { "  DIVERGED" } else { "" };
                    let _ = writeln!(
                        s,
                        "{:<19} {:<w$} {:>8.3} {:>8.3} {:>8.3}  | {}{}",
                        t,
                        l.name(),
                        pick(&r_m.x),
                        pick(&r_m.y),
                        pick(&r_m.z),
                        ths,
                        flag
                    );
                }
            }
        }
    }
}

/// Settling times per condition.
fn settling_tables(m: &Matrix, s: &mut String) {
    let w = m.w;
    for c in &m.conditions {
        let _ = writeln!(s, "\nSettling time ST (5% band) [s], {c}: x / y / z (sum); thesis: PID sum 1 s hover, 8 s circular; PD, SM, BS altitude never");
        let _ = write!(s, "{:<w$}", "law");
        for t in &m.trajectories {
            let _ = write!(s, " {:>30}", t);
        }
        let _ = writeln!(s);
        for l in &m.laws {
            let _ = write!(s, "{:<w$}", l.name());
            for t in &m.trajectories {
                let cell = m.get(*l, t, c).map_or(String::new(), |r| {
                    format!(
                        "{}/{}/{} ({})",
                        opt(r.metrics.x.st),
                        opt(r.metrics.y.st),
                        opt(r.metrics.z.st),
                        opt(r.st_sum_s)
                    )
                });
                let _ = write!(s, " {:>30}", cell);
            }
            let _ = writeln!(s);
        }
    }
}

/// The mass step's recovery.
fn mass_step_table(law_runs: &[RunResult], s: &mut String) {
    let steps: Vec<&RunResult> = law_runs.iter().filter(|r| r.mass_step.is_some()).collect();
    if !steps.is_empty() {
        let steps_desc: std::collections::BTreeSet<String> = steps
            .iter()
            .filter_map(|r| {
                r.mass_step
                    .map(|m| format!("true mass {:+.0}% at {} s", (m.ratio - 1.0) * 100.0, m.at_s))
            })
            .collect();
        let _ = writeln!(
            s,
            "\nMass step: {}, {} (thesis Sec. VI: +20% at 55 s, adaptive BS back to zero error 13 s later)",
            steps[0].trajectory,
            steps_desc.into_iter().collect::<Vec<_>>().join("; ")
        );
        let _ = writeln!(
            s,
            "{:<8} {:>12} {:>12} {:>14} {:>14} {:>10}",
            "law", "recovery s", "peak |ez| m", "ez end-20s m", "m estimate kg", "true kg"
        );
        for r in steps {
            if let Some(m) = r.mass_step {
                let _ = writeln!(
                    s,
                    "{:<8} {:>12} {:>12.3} {:>14.3} {:>14.3} {:>10.3}",
                    r.law.name(),
                    opt(m.recovery_s),
                    m.peak_error_m,
                    r.steady_offset_m[2],
                    m.mass_estimate_final_kg,
                    m.mass_true_kg
                );
            }
        }
    }
}

/// Control effort and chattering in the first condition.
fn effort_table(m: &Matrix, s: &mut String) {
    let w = m.w;
    if let Some(c) = m.conditions.first() {
        let _ = writeln!(
            s,
            "\nControl effort and chattering, {c} (ω_d high-passed at 5 Hz, RMS after 5 s)"
        );
        let _ = writeln!(
            s,
            "{:<19} {:<w$} {:>10} {:>10} {:>10} {:>12} {:>10}",
            "trajectory", "law", "T min N", "T max N", "T mean N", "∫|ω_d| rad", "chatter"
        );
        for t in &m.trajectories {
            for l in &m.laws {
                if let Some(r) = m.get(*l, t, c) {
                    let e = &r.effort;
                    let _ = writeln!(
                        s,
                        "{:<19} {:<w$} {:>10.2} {:>10.2} {:>10.2} {:>12.2} {:>10.4}",
                        t,
                        l.name(),
                        e.thrust_min_n,
                        e.thrust_max_n,
                        e.thrust_mean_n,
                        e.omega_d_integral_rad,
                        e.chatter_rad_s
                    );
                }
            }
        }
    }
}

/// The estimator's error against the truth.
fn estimation_table(law_runs: &[RunResult], s: &mut String) {
    let est: Vec<&RunResult> = law_runs.iter().filter(|r| r.estimation.is_some()).collect();
    if !est.is_empty() {
        let _ = writeln!(
            s,
            "\nEstimation error (complementary filter vs truth, RMS over the flight)"
        );
        for r in est {
            if let Some(e) = r.estimation {
                let _ = writeln!(
                    s,
                    "{:<19} {:<8} position {:.4} m, velocity {:.4} m/s, attitude {:.3} deg ({} samples)",
                    r.trajectory, r.law.name(), e.position_rms_m, e.velocity_rms_m_s, e.attitude_rms_deg, e.samples
                );
            }
        }
    }
}

/// The thesis's findings, checked.
fn findings_section(findings: &[Finding], s: &mut String) {
    if !findings.is_empty() {
        let _ = writeln!(s, "\nThe thesis's findings, checked on this matrix");
        for f in findings {
            let verdict = match f.holds {
                Some(true) => "HOLDS",
                Some(false) => "DIFFERS",
                None => "not run",
            };
            let _ = writeln!(s, "{}. [{verdict}] {}\n   {}", f.id, f.statement, f.detail);
        }
    }
}

/// A row of the tables: one of the laws, or another controller judged alike.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Row<'a> {
    Law(LawKind),
    Other(&'a str),
}

impl Row<'_> {
    fn name(&self) -> &str {
        match self {
            Row::Law(l) => l.name(),
            Row::Other(n) => n,
        }
    }
}

fn fmt_t(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        "-".into()
    }
}
