//! The commands behind the CLI (kept in the library so they can be tested).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use position_control::gains::GainSet;
use position_control::LawKind;
use serde::Serialize;

use crate::compare::{run_all, Matrix};
use crate::findings::{self, Finding};
use crate::scenario::{Condition, Scenario};
use crate::sim::{Recording, RunResult};

/// Options of `quadstack compare`.
#[derive(Debug, Clone, Default)]
pub struct CompareOptions {
    pub laws: Option<Vec<String>>,
    pub trajectories: Option<Vec<String>>,
    pub conditions: Option<Vec<String>>,
    pub vehicle: String,
    pub json: Option<PathBuf>,
    pub out: Option<PathBuf>,
    /// Record every run as MCAP into this directory.
    pub record: Option<PathBuf>,
    /// PX4 SITL's `px4` binary: adds the `PX4` row (PX4's own controllers on our plant) and
    /// the `LAW via PX4` rows.
    pub px4: Option<PathBuf>,
    /// The `LAW via PX4` rows' interface.
    pub px4_interface: Px4Interface,
}

/// What the laws send PX4 in `compare --px4`'s `LAW via PX4` rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Px4Interface {
    /// Body rates and thrust (quadstack's inner loop on PX4's rate loop): `LAW via PX4`.
    #[default]
    Rates,
    /// The attitude and thrust (PX4's attitude loop): `LAW via PX4 att`.
    Attitude,
    Both,
    /// PX4's own row only.
    None,
}

impl Px4Interface {
    /// px4_sim's `--interface` values and the rows' suffix.
    fn flown(self) -> &'static [(&'static str, &'static str)] {
        match self {
            Px4Interface::Rates => &[("rates", "")],
            Px4Interface::Attitude => &[("attitude", " att")],
            Px4Interface::Both => &[("rates", ""), ("attitude", " att")],
            Px4Interface::None => &[],
        }
    }
}

/// The JSON document of compare and sim.
#[derive(Debug, Serialize)]
pub struct Report<'a> {
    pub runs: &'a [RunResult],
    #[serde(skip_serializing_if = "<[Finding]>::is_empty")]
    pub findings: &'a [Finding],
    /// Other controllers on the same plant, judged alike (`PX4` with `compare --px4`).
    #[serde(skip_serializing_if = "<[OtherRun]>::is_empty")]
    pub others: &'a [OtherRun],
}

/// A run flown by another controller than the laws.
#[derive(Debug, Clone, Serialize)]
pub struct OtherRun {
    pub controller: String,
    #[serde(flatten)]
    pub run: RunResult,
    /// Simulated seconds per wall second (PX4 in lockstep).
    pub speed: f64,
}

/// The environment variable that names PX4 SITL's binary for compare's `PX4` row.
pub const PX4_ENV: &str = "QUADSTACK_PX4";

/// The `px4_sim` binary beside this one.
pub fn px4_sim_beside() -> Result<std::path::PathBuf> {
    let sim = std::env::current_exe()?
        .parent()
        .map(|d| d.join("px4_sim"))
        .context("no directory around quadstack")?;
    if !sim.exists() {
        bail!(
            "{}: not found; build it with `cargo build --release -p {}`",
            sim.display(),
            shared_types::Process::Px4Sim.kind().package
        );
    }
    Ok(sim)
}

/// `--px4 PATH` names a file (PX4 SITL's binary).
pub fn check_px4_binary(px4: &Path) -> Result<()> {
    if !px4.is_file() {
        bail!(
            "--px4 {}: no such file (PX4-Autopilot/build/px4_sitl_default/bin/px4)",
            px4.display()
        );
    }
    Ok(())
}

/// The PX4 rows: each calm and wind cell of the matrix flown by PX4 SITL on the plant
/// (`px4_sim --matrix`, lockstep), one flight after the other (PX4 takes the simulator port):
/// PX4's own position controller from offboard position setpoints of the same trajectory
/// (`PX4`), then each law through PX4 (`LAW via PX4`: the law and inner loop from PX4's
/// estimate, body rates and thrust to PX4's rate loop, with the k3 and gains derived for the
/// rate loop the vehicle file identifies). A law PX4 could not be flown with (no gains keep
/// the margins, no identified loop) is said and left out; a lost flight is a row like any.
fn px4_rows(
    px4: &Path,
    matrix: &Matrix,
    vehicle: &str,
    interface: Px4Interface,
) -> Result<Vec<OtherRun>> {
    let sim = px4_sim_beside()?;
    check_px4_binary(px4)?;
    let dir = std::env::temp_dir().join(format!("quadstack-compare-px4-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut out = Vec::new();
    let mut not_flown: Vec<String> = Vec::new();
    for c in &matrix.conditions {
        if *c == Condition::MassStep {
            eprintln!("PX4 rows: the mass step is not flown (PX4's hover-thrust estimator is its own adaptive part; see docs/px4-hil.md)");
            continue;
        }
        for t in &matrix.trajectories {
            let cell = format!("{t}:{}", c.name());
            let flights = std::iter::once(None).chain(
                interface
                    .flown()
                    .iter()
                    .flat_map(|i| matrix.laws.iter().map(move |l| Some((*l, *i)))),
            );
            for law in flights {
                let controller = law.map_or("PX4".to_string(), |(l, (_, suffix))| {
                    format!("{l} via PX4{suffix}")
                });
                let tag = format!(
                    "{t}-{}-{}",
                    c.name(),
                    law.map_or("px4".to_string(), |(l, (i, _))| format!(
                        "{}-{i}",
                        l.name().to_lowercase()
                    ))
                );
                let result = dir.join(format!("{tag}.bin"));
                let log = dir.join(format!("{tag}.log"));
                eprintln!(
                    "PX4 rows: {controller}, {cell}, PX4 SITL in lockstep (log {})",
                    log.display()
                );
                let t0 = Instant::now();
                let mut cmd = std::process::Command::new(&sim);
                cmd.arg("--matrix")
                    .arg(&cell)
                    .arg("--vehicle")
                    .arg(vehicle)
                    .arg("--px4")
                    .arg(px4)
                    .arg("--offboard")
                    .arg("udpin:0.0.0.0:14540")
                    .arg("--px4-workdir")
                    .arg(dir.join(format!("px4-{tag}")))
                    .arg("--timeout-s")
                    .arg("60")
                    .arg("--result")
                    .arg(&result);
                if let Some((l, (i, _))) = law {
                    cmd.arg("--law").arg(l.name()).arg("--interface").arg(i);
                }
                let status = cmd
                    .stdout(std::process::Stdio::null())
                    .stderr(std::fs::File::create(&log)?)
                    .status()
                    .context("running px4_sim")?;
                let text = || std::fs::read_to_string(&log).unwrap_or_default();
                if !status.success() {
                    let text = text();
                    let tail: Vec<&str> = text.lines().rev().take(8).collect();
                    let last = text
                        .lines()
                        .rev()
                        .find(|l| !l.trim().is_empty())
                        .unwrap_or("");
                    if law.is_some() {
                        // One law that cannot fly PX4 does not stop the others.
                        let why = format!("{controller}, {cell}: not flown: {}", last.trim());
                        eprintln!("PX4 rows: {why}");
                        not_flown.push(why);
                        continue;
                    }
                    bail!(
                        "PX4 row, {cell}: px4_sim failed ({status}); the end of its log ({}):\n{}",
                        log.display(),
                        tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                    );
                }
                let bytes = std::fs::read(&result)?;
                let o: flight::judge::FlightOutcome = shared_types::wire::decode(&bytes)
                    .with_context(|| format!("{}: not a flight outcome", result.display()))?;
                // PX4's working directory (its ULog, parameters, dataman: ~35 MB a flight,
                // 3.5 GB for the full matrix on both interfaces) is kept only for a flight
                // that failed, where it is what one reads; the flight's own log stays.
                if o.completed {
                    let _ = std::fs::remove_dir_all(dir.join(format!("px4-{tag}")));
                }
                eprintln!(
                    "PX4 rows: {controller}, {cell} flown in {:.0} s wall ({:.2}× real time){}",
                    t0.elapsed().as_secs_f64(),
                    o.realtime_factor,
                    if o.completed { "" } else { ", NOT completed" }
                );
                out.push(OtherRun {
                    controller,
                    run: o.result,
                    speed: o.realtime_factor,
                });
            }
        }
    }
    if !not_flown.is_empty() {
        eprintln!(
            "PX4 rows: {} flight(s) not flown:\n  {}",
            not_flown.len(),
            not_flown.join("\n  ")
        );
    }
    Ok(out)
}

/// Rate of the recorded time series written with `--out` [Hz].
pub const RECORD_HZ: f64 = 100.0;

/// Build the matrix from the option lists, refusing unknown names.
pub fn matrix_from(opts: &CompareOptions) -> Result<Matrix> {
    let mut m = Matrix::full();
    if let Some(laws) = &opts.laws {
        m.laws = laws
            .iter()
            .map(|s| LawKind::parse(s.trim()).context("--laws"))
            .collect::<Result<_>>()?;
    }
    if let Some(ts) = &opts.trajectories {
        m.trajectories = ts
            .iter()
            .map(|s| {
                let s = s.trim();
                if position_control::Trajectory::by_name(s).is_none() {
                    bail!("--trajectories: unknown trajectory `{s}` (expected hover, ascending, circular, circular-ascending)");
                }
                Ok(s.to_string())
            })
            .collect::<Result<_>>()?;
    }
    if let Some(cs) = &opts.conditions {
        m.conditions = cs
            .iter()
            .map(|s| {
                Condition::from_name(s.trim()).with_context(|| {
                    format!(
                        "--conditions: unknown condition `{s}` (expected calm, wind, mass-step)"
                    )
                })
            })
            .collect::<Result<_>>()?;
    }
    if m.laws.is_empty() || m.conditions.is_empty() || m.trajectories.is_empty() {
        bail!("nothing to run: --laws, --trajectories and --conditions must not be empty");
    }
    Ok(m)
}

/// `quadstack compare`.
pub fn compare(opts: CompareOptions) -> Result<()> {
    let matrix = matrix_from(&opts)?;
    let vehicle = crate::config::load_vehicle(&opts.vehicle)?;
    let scenarios = matrix.scenarios(&vehicle, &GainSet::defaults());
    let record = opts.out.as_ref().map(|_| RECORD_HZ);
    let t0 = Instant::now();
    let results = match &opts.record {
        Some(dir) => crate::record::record_all(&scenarios, record, dir)?,
        None => run_all(&scenarios, record, true),
    };
    let wall = t0.elapsed();
    let runs: Vec<RunResult> = results.iter().map(|(r, _)| r.clone()).collect();
    let flown = findings::Flown::of(&scenarios, &GainSet::defaults());
    let found = findings::check(&runs, &flown);
    let px4 = opts
        .px4
        .clone()
        .or_else(|| std::env::var_os(PX4_ENV).map(PathBuf::from));
    let others = match &px4 {
        Some(p) => px4_rows(p, &matrix, &opts.vehicle, opts.px4_interface)?,
        None => Vec::new(),
    };
    let rows: Vec<(String, RunResult)> = others
        .iter()
        .map(|o| (o.controller.clone(), o.run.clone()))
        .collect();
    let text = crate::report::render_with(&runs, &found, &rows);
    let ratios: std::collections::BTreeSet<String> = scenarios
        .iter()
        .map(|s| format!("{}", s.mass_estimate_ratio))
        .collect();
    println!(
        "quadstack compare: {} runs, vehicle {}, plant 1 kHz RK4, mass_estimate_ratio {}, in {:.2} s wall on {} threads",
        runs.len(),
        vehicle.name,
        ratios.into_iter().collect::<Vec<_>>().join(", "),
        wall.as_secs_f64(),
        rayon::current_num_threads()
    );
    print!("{text}");
    if px4.is_none() {
        println!("\n(the PX4 row is skipped: give --px4 PATH/px4 or set {PX4_ENV} to fly PX4 SITL's own controllers on this plant — docs/px4-hil.md)");
    }
    finish_outputs(
        &runs,
        &found,
        &results,
        &others,
        &text,
        opts.json.as_deref(),
        opts.out.as_deref(),
    )
}

/// `quadstack sim --scenario FILE`.
pub fn sim(
    path: &Path,
    json: Option<&Path>,
    out: Option<&Path>,
    record_to: Option<&Path>,
) -> Result<()> {
    let scenario = Scenario::load(path)?;
    if let Some(w) = flight::rules::LoopModel::of(&scenario).near_margins(&scenario.law) {
        eprintln!("warning: {}: {w}", path.display());
    }
    if let Some((i, f)) = scenario
        .faults
        .iter()
        .enumerate()
        .find(|(_, f)| !f.in_process())
    {
        anyhow::bail!(
            "{}: faults[{i}]: a `{}` fault needs the processes: fly it with `quadstack up` (a deployment) or `quadstack chaos`",
            path.display(),
            f.name()
        );
    }
    let record = out.map(|_| RECORD_HZ);
    let flown = match record_to {
        Some(file) => {
            let text = std::fs::read(path).unwrap_or_default();
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let (f, s) = crate::record::fly_recorded(
                &scenario,
                record,
                file,
                "quadstack sim",
                Some((&name, &text)),
            )?;
            eprintln!(
                "recorded {} messages on {} channels to {} ({} bytes)",
                s.messages.values().sum::<u64>(),
                s.messages.len(),
                file.display(),
                std::fs::metadata(file).map(|m| m.len()).unwrap_or(0)
            );
            f
        }
        None => flight::sim::fly(&scenario, record),
    };
    let (r, rec) = (flown.result, flown.recording);
    println!(
        "quadstack sim: {} — {} on {} ({}), vehicle {}, {} s, mass_estimate_ratio {}",
        scenario.name,
        r.law,
        r.trajectory,
        r.condition,
        r.vehicle,
        r.duration_s,
        scenario.mass_estimate_ratio
    );
    let runs = vec![r];
    let mut text = crate::report::render(&runs, &[]);
    if let Some(f) = &flown.faults {
        text.push_str(&fault_lines(f, &flown.transitions));
    }
    print!("{text}");
    let results = vec![(runs[0].clone(), rec)];
    finish_outputs(&runs, &[], &results, &[], &text, json, out)
}

/// What a flight's faults did, for `sim` and `up`.
pub fn fault_lines(
    f: &flight::failsafe::FaultReport,
    transitions: &[(
        f64,
        &'static str,
        flight::failsafe::Mode,
        flight::failsafe::Mode,
    )],
) -> String {
    let s = |x: Option<f64>| x.map_or("never".to_string(), |v| format!("{v:.3} s"));
    let mut out = format!(
        "\nFaults: {} — detected after {}, recovered after {}, settled after {}, max deviation {:.3} m, worst failsafe {}\n",
        flight::failsafe::outcome(f),
        s(f.detected_after_s),
        s(f.recovered_after_s),
        s(f.settled_after_s),
        f.max_deviation_m,
        flight::failsafe::Mode::name_of(f.worst_mode),
    );
    for (t, who, from, to) in transitions.iter().take(20) {
        out.push_str(&format!(
            "  {t:>8.3} s  {who}: {} -> {}\n",
            from.name(),
            to.name()
        ));
    }
    if transitions.len() > 20 {
        out.push_str(&format!(
            "  ... {} more transitions\n",
            transitions.len() - 20
        ));
    }
    out
}

fn finish_outputs(
    runs: &[RunResult],
    found: &[Finding],
    results: &[(RunResult, Option<Recording>)],
    others: &[OtherRun],
    text: &str,
    json: Option<&Path>,
    out: Option<&Path>,
) -> Result<()> {
    let doc = serde_json::to_string_pretty(&Report {
        runs,
        findings: found,
        others,
    })?;
    if let Some(p) = json {
        std::fs::write(p, &doc).with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir.join("runs"))
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        std::fs::write(dir.join("report.txt"), text)?;
        std::fs::write(dir.join("results.json"), &doc)?;
        let mut groups: BTreeMap<(String, String), Vec<(&RunResult, &Recording)>> = BTreeMap::new();
        for (r, rec) in results {
            if let Some(rec) = rec {
                let f = dir.join("runs").join(format!(
                    "{}_{}_{}.csv",
                    r.trajectory,
                    r.condition,
                    r.law.name()
                ));
                rec.write_csv(&f)
                    .with_context(|| format!("{}: cannot write", f.display()))?;
                groups
                    .entry((r.trajectory.clone(), r.condition.clone()))
                    .or_default()
                    .push((r, rec));
            }
        }
        let mut n = 0;
        for ((t, c), rs) in &groups {
            let written = crate::plots::write_group(dir, t, c, rs)
                .map_err(|e| anyhow::anyhow!("plotting {t}/{c}: {e}"))?;
            n += written.len();
        }
        eprintln!(
            "wrote {} CSV series, {n} figures, report.txt and results.json to {}",
            results.len(),
            dir.display()
        );
    }
    Ok(())
}

/// Options of `quadstack bench sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchSimArgs {
    /// Repetitions of each measurement.
    #[arg(long, default_value_t = 15)]
    pub repeats: usize,
    /// Write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// A Python with `rotorpy` installed: time RotorPy on the same hover and circle in the same
    /// run (bench/rotorpy_bench.py) and report the ratio.
    #[arg(long)]
    pub rotorpy: Option<PathBuf>,
    /// RotorPy's simulation rate (its default is 100 Hz; 1000 matches our plant but one 60 s
    /// hover then takes ~200 s).
    #[arg(long, default_value_t = 100)]
    pub rotorpy_rate_hz: u32,
}

/// Median and 99th percentile of a sample [s].
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Stat {
    pub median_s: f64,
    pub p99_s: f64,
    pub n: usize,
}

pub fn stat(mut xs: Vec<f64>) -> Stat {
    xs.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| vehicle::stats::quantile(&xs, p);
    Stat {
        median_s: q(0.5),
        p99_s: q(0.99),
        n: xs.len(),
    }
}

#[derive(Debug, Serialize)]
struct BenchReport {
    single_run_60s: BTreeMap<String, Stat>,
    matrix_runs: usize,
    matrix_wall: Stat,
    threads: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    rotorpy: Option<serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ratio_rotorpy_over_quadstack: Option<BTreeMap<String, f64>>,
}

/// `quadstack bench sim`.
pub fn bench_sim(a: &BenchSimArgs) -> Result<()> {
    if a.repeats == 0 {
        bail!("--repeats: must be at least 1");
    }
    let vehicle = crate::config::load_vehicle("iris")?;
    let gains = GainSet::defaults();
    let mut single = BTreeMap::new();
    for traj in ["hover", "circular"] {
        for law in LawKind::ALL {
            let s = Scenario::for_matrix(&vehicle, &gains, law, traj, Condition::Calm)
                .context("matrix scenario")?;
            let mut times = Vec::with_capacity(a.repeats);
            std::hint::black_box(crate::sim::run(&s, None)); // warm-up, not timed
            for _ in 0..a.repeats {
                let t0 = Instant::now();
                let (r, _) = crate::sim::run(&s, None);
                times.push(t0.elapsed().as_secs_f64());
                std::hint::black_box(r);
            }
            single.insert(format!("{traj}/{law}"), stat(times));
        }
    }
    let scenarios = Matrix::full().scenarios(&vehicle, &gains);
    let mut mt = Vec::new();
    for _ in 0..a.repeats.clamp(1, 5) {
        let t0 = Instant::now();
        let r = run_all(&scenarios, None, false);
        mt.push(t0.elapsed().as_secs_f64());
        std::hint::black_box(r);
    }
    let mut report = BenchReport {
        single_run_60s: single,
        matrix_runs: scenarios.len(),
        matrix_wall: stat(mt),
        threads: rayon::current_num_threads(),
        rotorpy: None,
        ratio_rotorpy_over_quadstack: None,
    };
    if let Some(py) = &a.rotorpy {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/rotorpy_bench.py");
        let out = std::process::Command::new(py)
            .arg(&script)
            .args([
                "--repeats",
                &a.repeats.clamp(1, 5).to_string(),
                "--rate-hz",
                "1000",
            ])
            .output()
            .with_context(|| format!("running {} {}", py.display(), script.display()))?;
        if !out.status.success() {
            bail!(
                "RotorPy benchmark failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let v: serde_json::Value =
            serde_json::from_slice(&out.stdout).context("RotorPy benchmark output is not JSON")?;
        let mut ratios = BTreeMap::new();
        for (ours, theirs) in [("hover/PID", "hover"), ("circular/PID", "circle")] {
            if let (Some(o), Some(t)) = (
                report.single_run_60s.get(ours),
                v["runs"][theirs]["median_s"].as_f64(),
            ) {
                ratios.insert(
                    format!("{theirs} (RotorPy SE3 vs quadstack PID)"),
                    t / o.median_s,
                );
            }
        }
        report.rotorpy = Some(v);
        report.ratio_rotorpy_over_quadstack = Some(ratios);
    }
    println!("Single 60 s run, plant 1 kHz RK4, position 250 Hz, attitude 1 kHz, one core (median / p99 of {}):", a.repeats);
    for (k, s) in &report.single_run_60s {
        println!(
            "  {:<22} {:>8.2} ms / {:>8.2} ms   {:>7.0}x real time",
            k,
            s.median_s * 1e3,
            s.p99_s * 1e3,
            60.0 / s.median_s
        );
    }
    println!(
        "Whole matrix ({} runs) on {} threads: median {:.3} s, p99 {:.3} s",
        report.matrix_runs, report.threads, report.matrix_wall.median_s, report.matrix_wall.p99_s
    );
    if let Some(r) = &report.ratio_rotorpy_over_quadstack {
        for (k, v) in r {
            println!("  RotorPy/quadstack wall-time ratio, {k}: {v:.0}x");
        }
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}
