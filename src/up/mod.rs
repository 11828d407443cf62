//! The supervisor, `quadstack up --deployment FILE`: starts the deployment's processes from
//! the process table in start order, sends the scenario's scripted changes to position
//! control, shows a live status line, stops them all on Ctrl-C or SIGTERM, reaps its
//! children, restarts a crashed one under the restart policy (cleaning the stale iceoryx2
//! resources of dead nodes first), and at the end reads the plant side's typed flight outcome
//! and prints the flight's metrics table (and `--json`).

mod prepare;
mod status;
mod supervisor;

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use flight::judge::{FlightOutcome, Percentiles};
use flight::sim::RunResult;
use runtime::deployment::Mode;
use serde::Serialize;
use shared_types::Health;

pub use status::status;
pub(crate) use supervisor::Loads;

/// Options of `quadstack up`.
#[derive(Debug, Clone)]
pub struct UpOptions {
    pub deployment: PathBuf,
    /// Override the flight's duration [s].
    pub duration: Option<f64>,
    pub json: Option<PathBuf>,
    /// Instance name (default: the deployment's name): services and files are named after it.
    pub instance: Option<String>,
    /// Directory of the process binaries (default: next to this executable).
    pub bin_dir: Option<PathBuf>,
    /// Print the live status line even when stderr is not a terminal.
    pub status_line: bool,
    /// Faults added to the deployment's (`quadstack chaos`), as `[[faults]]` entries.
    pub faults: Vec<toml::Table>,
    /// CPUs added to the deployment's `keep_awake` (`up --keep-awake`, `bench loops`).
    pub keep_awake: Vec<usize>,
    /// Record the flight to this MCAP file: the `recorder` process is added to the
    /// deployment (`up --record`).
    pub record: Option<PathBuf>,
}

/// The last health of a process, as reported in `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct HealthSummary {
    pub period_p50_us: f64,
    pub period_p99_us: f64,
    pub period_max_us: f64,
    pub iterations: u64,
    pub deadline_misses: u64,
    pub rejected_inputs: u64,
    pub input_age_us: [f64; 4],
    pub rss_mib: f64,
    pub loop_allocations: u64,
    pub changes_applied: u64,
    pub changes_refused: u64,
    /// Why the last change or input was refused (empty if none was).
    pub last_refusal: String,
    pub restarts: u32,
    /// The failsafe mode at the end (`nominal`, `degraded`, `hold`, `land`, `motors-off`)
    /// and how often it changed.
    pub failsafe: &'static str,
    pub failsafe_changes: u32,
}

impl HealthSummary {
    fn of(h: &Health, restarts: u32) -> Self {
        Self {
            period_p50_us: h.period_p50_us,
            period_p99_us: h.period_p99_us,
            period_max_us: h.period_max_us,
            iterations: h.iterations,
            deadline_misses: h.deadline_misses,
            rejected_inputs: h.rejected_inputs,
            input_age_us: h.input_age_us,
            rss_mib: h.rss_kib as f64 / 1024.0,
            loop_allocations: h.loop_allocations,
            changes_applied: h.changes_applied,
            changes_refused: h.changes_refused,
            failsafe: flight::failsafe::Mode::name_of(h.failsafe),
            failsafe_changes: h.failsafe_changes,
            last_refusal: shared_types::text(&h.last_refusal),
            restarts,
        }
    }
}

/// The MAVLink bridge's last link status, as reported in `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct LinkSummary {
    pub px4_system_id: u32,
    pub link_up: bool,
    pub armed: bool,
    pub custom_mode: u32,
    pub phase: u32,
    pub mavlink_version: u32,
    pub estimate_age_s: f64,
    pub setpoints_sent: u64,
    pub setpoint_rate_hz: f64,
    pub hover_thrust: f64,
    pub frames_ok: u64,
    pub frames_bad_crc: u64,
    pub frames_unknown_id: u64,
    pub frames_foreign: u64,
    pub frames_unsigned: u64,
    pub frames_undecodable: u64,
    pub bytes_skipped: u64,
    pub frames_dropped: u64,
    pub commands_refused: u64,
    pub last_refusal: String,
}

impl LinkSummary {
    fn of(l: &shared_types::LinkStatus) -> Self {
        Self {
            px4_system_id: l.px4_system_id,
            link_up: l.link_up == 1,
            armed: l.armed == 1,
            custom_mode: l.custom_mode,
            phase: l.phase,
            mavlink_version: l.mavlink_version,
            estimate_age_s: l.estimate_age_s,
            setpoints_sent: l.setpoints_sent,
            setpoint_rate_hz: l.setpoint_rate_hz,
            hover_thrust: l.hover_thrust,
            frames_ok: l.frames_ok,
            frames_bad_crc: l.frames_bad_crc,
            frames_unknown_id: l.frames_unknown_id,
            frames_foreign: l.frames_foreign,
            frames_unsigned: l.frames_unsigned,
            frames_undecodable: l.frames_undecodable,
            bytes_skipped: l.bytes_skipped,
            frames_dropped: l.frames_dropped,
            commands_refused: l.commands_refused,
            last_refusal: shared_types::text(&l.last_refusal),
        }
    }
}

/// The `--json` document of `up`: compare's run format plus the stack's own figures.
#[derive(Debug, Serialize)]
pub struct UpReport<'a> {
    pub runs: [&'a RunResult; 1],
    pub health: BTreeMap<String, HealthSummary>,
    pub mode: &'static str,
    pub realtime_factor: f64,
    pub completed: bool,
    /// The flight time judged [s]: the duration, or less when the flight ended early.
    pub flown_s: f64,
    /// Why the flight ended before its duration (PX4 disarmed, a hand-over to PX4).
    pub ended_early: Option<String>,
    pub end_to_end_us: Option<Percentiles>,
    /// The MAVLink bridge's link to PX4, when the deployment flies one.
    pub link: Option<LinkSummary>,
}

/// What a run of the stack left: its deployment as prepared, how it ended, the plant side's
/// flight outcome (if it wrote one).
pub(crate) struct Flew {
    pub prepared: prepare::Prepared,
    pub ended: supervisor::Ended,
    pub outcome: Option<FlightOutcome>,
}

/// Prepare, supervise to the end, clean up: the part of `up` that `chaos` runs per case.
pub(crate) fn fly(opts: &UpOptions) -> Result<Flew> {
    let prepared = prepare::prepare(opts)?;
    let ended = supervisor::supervise(opts, &prepared);
    // Every process is reaped and the supervisor's own node closed: what iceoryx2 leaves of
    // the instance (its node-id management segment, empty node directories) goes too, so
    // runs do not pile files up in /dev/shm (unless another node of the instance is live —
    // a `status` attached — then the next start cleans up). Also when the flight could not
    // start (a process binary missing): nothing of it is left behind.
    match ipc::Bus::purge(&prepared.instance) {
        Ok(n) => tracing::debug!("removed {n} iceoryx2 file(s) of `{}`", prepared.instance),
        Err(e) => tracing::debug!("{e}"),
    }
    let ended = match ended {
        Ok(e) => e,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&prepared.work);
            return Err(e);
        }
    };
    let outcome: Option<FlightOutcome> = std::fs::read(&prepared.result_path)
        .ok()
        .map(|b| shared_types::wire::decode::<FlightOutcome>(&b))
        .transpose()
        .context("reading the plant side's flight outcome")?;
    let _ = std::fs::remove_dir_all(&prepared.work);
    Ok(Flew {
        prepared,
        ended,
        outcome,
    })
}

/// Run a deployment to the end of its flight (or until Ctrl-C / SIGTERM).
pub fn up(opts: &UpOptions) -> Result<()> {
    let Flew {
        prepared,
        ended,
        outcome,
    } = fly(opts)?;
    let d = &prepared.deployment;
    if let Some(o) = &ended.outcome_note {
        eprintln!("quadstack up: {o}");
    }
    let Some(outcome) = outcome else {
        bail!(
            "the flight did not finish: {}",
            ended
                .outcome_note
                .clone()
                .unwrap_or_else(|| "the plant side left no outcome".into())
        );
    };
    let mode = match d.mode {
        Mode::Lockstep => "lockstep",
        Mode::Realtime => "realtime",
    };
    let result = &outcome.result;
    let flown_by = if d.processes.contains(&shared_types::Process::Px4Sim) {
        "PX4".to_string()
    } else {
        result.law.to_string()
    };
    println!(
        "quadstack up: {} ({}), {} on {}, {:.1} s flown{} at {:.1}x real time",
        d.name,
        mode,
        flown_by,
        result.trajectory,
        outcome.flown_s,
        if outcome.completed {
            String::new()
        } else {
            format!(" of {:.1} (stopped early)", result.duration_s)
        },
        outcome.realtime_factor
    );
    if let Some(why) = &outcome.ended_early {
        println!(
            "the flight ended early: {why}; the figures below are of the judged {:.1} s",
            outcome.flown_s
        );
    }
    // PX4's own controllers flew (quadstack as PX4's simulator): its row, not a law's.
    let text = if d.processes.contains(&shared_types::Process::Px4Sim) {
        crate::report::render_with(&[], &[], &[("PX4".to_string(), result.clone())])
    } else {
        crate::report::render(std::slice::from_ref(result), &[])
    };
    print!("{text}");
    if let Some(f) = &outcome.faults {
        print!("{}", crate::cli::fault_lines(f, &[]));
    }
    if let Some(e) = &outcome.end_to_end_us {
        println!(
            "\nEnd to end (plant publishes step k -> actuator command k back), µs: p50 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} ({} steps)",
            e.p50, e.p99, e.p999, e.max, e.n
        );
    }
    println!("\nProcess health (loop period p50 / p99 / max µs, deadline misses, rejected inputs, RSS MiB, allocations per loop, changes applied/refused, restarts):");
    let mut health = BTreeMap::new();
    for (name, h) in &ended.health {
        let s = HealthSummary::of(h, ended.restarts.get(name).copied().unwrap_or(0));
        println!(
            "  {:<17} {:>8.1} {:>8.1} {:>9.1} {:>8} {:>6} {:>7.1} {:>4} {:>4}/{:<3} {:>3}",
            name,
            s.period_p50_us,
            s.period_p99_us,
            s.period_max_us,
            s.deadline_misses,
            s.rejected_inputs,
            s.rss_mib,
            s.loop_allocations,
            s.changes_applied,
            s.changes_refused,
            s.restarts
        );
        if !s.last_refusal.is_empty() {
            println!("  {:<17} last refusal: {}", "", s.last_refusal);
        }
        if s.failsafe_changes > 0 {
            println!(
                "  {:<17} failsafe {} at the end, {} changes",
                "", s.failsafe, s.failsafe_changes
            );
        }
        health.insert(name.to_string(), s);
    }
    if let Some(p) = &opts.json {
        let report = UpReport {
            runs: [result],
            health,
            mode,
            realtime_factor: outcome.realtime_factor,
            completed: outcome.completed,
            flown_s: outcome.flown_s,
            ended_early: outcome.ended_early.clone(),
            end_to_end_us: outcome.end_to_end_us,
            link: ended.link.as_ref().map(LinkSummary::of),
        };
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("{}: cannot write", p.display()))?;
    }
    if !outcome.completed {
        bail!("the flight stopped early");
    }
    Ok(())
}
