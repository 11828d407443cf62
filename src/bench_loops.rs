//! `quadstack bench loops`: the deadline misses of every control loop of a real-time stack,
//! on an idle machine and beside a CPU hog (a busy process at normal priority on every CPU),
//! for each deployment given — and each again with CPUs kept awake (`--keep-awake`).
//!
//! A loop misses its deadline when it starts serving a sample more than one of its periods
//! after the sample's release (`ipc::LoopStats::tick_sample`). Each flight is a `quadstack up`
//! of the deployment for `--duration` seconds; the figures are each process's last health.
//! The variants run interleaved (`--repeats`), so a phase of the machine touches them alike.
//!
//! The baseline, after each flight under the same load: cyclictest (Debian's `rt-tests`), the
//! field's measure of what a host's timers allow, run as the plant runs — its period, its CPU
//! affinity and SCHED_FIFO priority from the deployment's `[scheduling]`, the CPUs kept awake —
//! for the same duration, counting the wake-ups late by more than one period (its histogram
//! up to the period: the overflows). The plant, the one loop that sleeps on a timer, is then
//! read as a ratio to it: a plant that misses no more than cyclictest is on time as far as
//! the machine's timers let anything be.

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde::Serialize;

use crate::up::{fly, UpOptions};

#[derive(clap::Args, Debug)]
pub struct BenchLoopsArgs {
    /// Real-time deployments to fly (default: sim-realtime.toml and sim-realtime-pinned.toml).
    #[arg(long)]
    pub deployment: Vec<PathBuf>,
    /// Flight time per run [s].
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Also fly each deployment with these CPUs kept awake (e.g. `--keep-awake 1`).
    #[arg(long, value_delimiter = ',')]
    pub keep_awake: Vec<usize>,
    /// Interleaved repeats of the whole matrix.
    #[arg(long, default_value_t = 1)]
    pub repeats: usize,
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Directory holding the process binaries (default: next to quadstack).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
}

/// One process's loop in one run.
#[derive(Debug, Clone, Serialize)]
pub struct LoopFigures {
    pub process: String,
    pub iterations: u64,
    pub deadline_misses: u64,
    pub miss_percent: f64,
    pub period_p50_us: f64,
    pub period_p99_us: f64,
    pub period_max_us: f64,
}

/// One run: a deployment (± CPUs kept awake) under one load.
#[derive(Debug, Clone, Serialize)]
pub struct LoopRun {
    pub deployment: String,
    pub keep_awake: Vec<usize>,
    pub load: &'static str,
    pub repeat: usize,
    pub completed: bool,
    /// Why the flight ended early (a process exited, ...), if it did.
    pub note: Option<String>,
    pub end_to_end_p50_us: Option<f64>,
    pub end_to_end_p99_us: Option<f64>,
    pub loops: Vec<LoopFigures>,
    /// cyclictest under the same load, as the plant is scheduled (`None`: not installed).
    pub baseline: Option<Baseline>,
}

/// cyclictest's wake-ups: how many, how many late by more than one period, the worst.
#[derive(Debug, Clone, Serialize)]
pub struct Baseline {
    pub command: String,
    pub cycles: u64,
    pub late: u64,
    pub late_percent: f64,
    pub max_us: f64,
}

/// A file removed when dropped.
struct TempFile(std::path::PathBuf);
impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// cyclictest as the deployment's plant runs (module docs), under `load`, for `duration` s;
/// `Ok(None)` when cyclictest is not installed.
fn baseline(
    dep: &runtime::deployment::Deployment,
    awake: &[usize],
    hog: bool,
    duration: f64,
) -> Result<Option<Baseline>> {
    use std::process::Command;
    let period_us = (1e6 / dep.scenario.rates.plant_hz as f64).round() as u64;
    let sched = dep
        .scheduling
        .get("hil_bridge")
        .cloned()
        .unwrap_or_default();
    let json =
        std::env::temp_dir().join(format!("quadstack-cyclictest-{}.json", std::process::id()));
    let mut args: Vec<String> = vec![
        "-m".into(),
        "-q".into(),
        format!("-i{period_us}"),
        format!("-h{period_us}"),
        format!("-D{}", duration.round().max(1.0) as u64),
        format!("--json={}", json.display()),
    ];
    match sched.fifo_priority {
        Some(p) => args.push(format!("-p{p}")),
        None => args.extend(["--policy=other".to_string(), "-p0".to_string()]),
    }
    if !sched.cpus.is_empty() {
        args.push(format!(
            "-a{}",
            sched
                .cpus
                .iter()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(",")
        ));
    }
    // The loads of the flight: the CPUs it kept awake (the variant's and the deployment's
    // own) and the hog; killed and reaped however the baseline ends.
    let mut cpus: Vec<usize> = awake.iter().chain(dep.keep_awake.iter()).copied().collect();
    cpus.sort_unstable();
    cpus.dedup();
    let loads = (
        crate::up::Loads::keep_awake(&cpus)?,
        if hog {
            Some(crate::up::Loads::cpu_hog(duration)?)
        } else {
            None
        },
    );
    let out = Command::new("cyclictest").args(&args).output();
    drop(loads);
    let _cleanup = TempFile(json.clone());
    let out = match out {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => bail!("cyclictest: {e}"),
    };
    if !out.status.success() {
        bail!(
            "cyclictest {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = std::fs::read_to_string(&json)?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let t = v
        .pointer("/thread/0")
        .ok_or_else(|| anyhow::anyhow!("cyclictest --json: no thread 0 in {text:.200}"))?;
    let cycles = t
        .get("cycles")
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(0);
    let within: u64 = t
        .get("histogram")
        .and_then(serde_json::Value::as_object)
        .map(|h| h.values().filter_map(serde_json::Value::as_u64).sum())
        .unwrap_or(0);
    let late = cycles.saturating_sub(within);
    Ok(Some(Baseline {
        command: format!(
            "cyclictest {}",
            args.iter()
                .filter(|a| !a.starts_with("--json"))
                .cloned()
                .collect::<Vec<_>>()
                .join(" ")
        ),
        cycles,
        late,
        late_percent: 100.0 * late as f64 / cycles.max(1) as f64,
        max_us: t
            .get("max")
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(f64::NAN),
    }))
}

const CHAIN: [&str; 5] = [
    "hil_bridge",
    "estimator",
    "position_control",
    "attitude_control",
    "mavlink_bridge",
];

pub fn bench_loops(a: &BenchLoopsArgs) -> Result<Vec<LoopRun>> {
    if !(a.duration.is_finite() && a.duration >= 2.0) {
        bail!("--duration: at least 2 s, got {}", a.duration);
    }
    if a.repeats == 0 {
        bail!("--repeats: at least 1");
    }
    let deployments = if a.deployment.is_empty() {
        vec![
            PathBuf::from("configs/deployments/sim-realtime.toml"),
            PathBuf::from("configs/deployments/sim-realtime-pinned.toml"),
        ]
    } else {
        a.deployment.clone()
    };
    let mut loaded = std::collections::BTreeMap::new();
    for d in &deployments {
        let dep = runtime::deployment::Deployment::load(d)?;
        if dep.mode != runtime::deployment::Mode::Realtime {
            bail!(
                "{}: not a real-time deployment (lockstep has no deadlines)",
                d.display()
            );
        }
        loaded.insert(d.clone(), dep);
    }
    let mut variants: Vec<(PathBuf, Vec<usize>)> =
        deployments.iter().map(|d| (d.clone(), vec![])).collect();
    if !a.keep_awake.is_empty() {
        variants.extend(
            deployments
                .iter()
                .map(|d| (d.clone(), a.keep_awake.clone())),
        );
    }
    let mut hog = toml::Table::new();
    hog.insert("kind".into(), "cpu_hog".into());
    hog.insert("at_s".into(), 0.0.into());
    hog.insert("duration_s".into(), a.duration.into());
    hog.insert("threads".into(), 0.into());
    let mut runs = Vec::new();
    for repeat in 0..a.repeats {
        for (dep, awake) in &variants {
            for (load, faults) in [("idle", vec![]), ("cpu hog", vec![hog.clone()])] {
                let label = format!(
                    "{}{}",
                    dep.file_name().unwrap_or_default().to_string_lossy(),
                    if awake.is_empty() {
                        String::new()
                    } else {
                        format!(" + keep_awake {awake:?}")
                    }
                );
                eprintln!("bench loops: {label}, {load}, {} s ...", a.duration);
                let flew = fly(&UpOptions {
                    deployment: dep.clone(),
                    duration: Some(a.duration),
                    json: None,
                    instance: Some(format!("bench-loops-{}", std::process::id())),
                    bin_dir: a.bin_dir.clone(),
                    status_line: false,
                    faults,
                    keep_awake: awake.clone(),
                    record: None,
                })?;
                let loops = CHAIN
                    .iter()
                    .filter_map(|p| {
                        let h = flew.ended.health.get(p)?;
                        Some(LoopFigures {
                            process: p.to_string(),
                            iterations: h.iterations,
                            deadline_misses: h.deadline_misses,
                            miss_percent: 100.0 * h.deadline_misses as f64
                                / h.iterations.max(1) as f64,
                            period_p50_us: h.period_p50_us,
                            period_p99_us: h.period_p99_us,
                            period_max_us: h.period_max_us,
                        })
                    })
                    .collect();
                let e2e = flew.outcome.as_ref().and_then(|o| o.end_to_end_us);
                let base = match loaded.get(dep) {
                    Some(d) => baseline(d, awake, load == "cpu hog", a.duration)?,
                    None => None,
                };
                runs.push(LoopRun {
                    deployment: label,
                    keep_awake: awake.clone(),
                    load,
                    repeat,
                    completed: flew.outcome.as_ref().is_some_and(|o| o.completed),
                    note: flew.ended.outcome_note.clone(),
                    end_to_end_p50_us: e2e.map(|p| p.p50),
                    end_to_end_p99_us: e2e.map(|p| p.p99),
                    loops,
                    baseline: base,
                });
            }
        }
    }
    print_table(&runs);
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&runs)?)?;
    }
    Ok(runs)
}

fn print_table(runs: &[LoopRun]) {
    println!(
        "Deadline misses (an iteration started more than one period after its sample's release), per control loop:"
    );
    println!(
        "{:<44} {:<8} {:<17} {:>9} {:>7} {:>8} {:>9} {:>9}",
        "deployment", "load", "loop", "iters", "misses", "miss %", "p99 µs", "max µs"
    );
    for r in runs {
        for l in &r.loops {
            println!(
                "{:<44} {:<8} {:<17} {:>9} {:>7} {:>8.3} {:>9.0} {:>9.0}",
                r.deployment,
                r.load,
                l.process,
                l.iterations,
                l.deadline_misses,
                l.miss_percent,
                l.period_p99_us,
                l.period_max_us
            );
        }
        if let (Some(p50), Some(p99)) = (r.end_to_end_p50_us, r.end_to_end_p99_us) {
            println!(
                "{:<44} {:<8} end to end p50 {p50:.0} µs, p99 {p99:.0} µs{}",
                r.deployment,
                r.load,
                if r.completed { "" } else { " (not completed)" }
            );
        }
        match &r.baseline {
            Some(b) => {
                let plant = r.loops.iter().find(|l| l.process == "hil_bridge");
                let ratio = plant.map_or(String::new(), |p| {
                    if b.late > 0 {
                        format!(", hil_bridge / cyclictest {:.2}", p.miss_percent / b.late_percent)
                    } else {
                        format!(", cyclictest none late (hil_bridge {:.3}%)", p.miss_percent)
                    }
                });
                println!(
                    "{:<44} {:<8} baseline: cyclictest as the plant (`{}`): {} of {} wake-ups late by more than a period ({:.3}%), max {:.0} µs{ratio}",
                    r.deployment, r.load, b.command, b.late, b.cycles, b.late_percent, b.max_us
                );
            }
            None => println!(
                "{:<44} {:<8} baseline: cyclictest is not installed (Debian: apt install rt-tests): no baseline",
                r.deployment, r.load
            ),
        }
        if !r.completed {
            println!(
                "{:<44} {:<8} NOT COMPLETED: {}",
                r.deployment,
                r.load,
                r.note.as_deref().unwrap_or("the flight did not finish")
            );
        }
    }
}
