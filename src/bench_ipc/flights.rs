//! Whole flights for `bench ipc`: the real-time stack per transport and scheduling, and the
//! lockstep stack, through `quadstack up --json`, read back typed.

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use serde::Deserialize;
use shared_types::Process;
use vehicle::stats::Percentiles;

pub(super) fn flight(deployment: &str, flight: &str) -> Result<FlightFigures> {
    flight_scheduled(deployment, "", flight)
}

/// The `[scheduling]` of the bench's pinned runs: every control process on one CPU (the last
/// this process may use), SCHED_FIFO plant 40 > attitude 30 > estimator 20 > position 10
/// where permitted (affinity only otherwise), and a description of it.
pub fn pinned_scheduling() -> Result<(String, String)> {
    let cpu = *runtime::sched::available_cpus()?
        .last()
        .ok_or_else(|| anyhow::anyhow!("no CPU available"))?;
    let fifo = runtime::sched::fifo_permitted(40);
    let mut t = String::from("[scheduling]\n");
    // Priority rising downstream along the chain (position 10 < estimator 20 < attitude 30
    // < plant 40): each hand-over is a preemption on the one CPU.
    let prio = |p: Process| match p {
        Process::PositionControl => Some(10),
        Process::Estimator => Some(20),
        Process::AttitudeControl => Some(30),
        Process::HilBridge => Some(40),
        // Off the control chain: the bench's stacks do not run it.
        _ => None,
    };
    for k in shared_types::PROCESS_TABLE {
        let Some(prio) = prio(k.process) else {
            continue;
        };
        let p = k.name;
        if fifo {
            t += &format!("{p} = {{ cpus = [{cpu}], fifo_priority = {prio} }}\n");
        } else {
            t += &format!("{p} = {{ cpus = [{cpu}] }}\n");
        }
    }
    let what = if fifo {
        format!("every control process on CPU {cpu}, SCHED_FIFO hil_bridge 40 > attitude_control 30 > estimator 20 > position_control 10; the supervisor unpinned, default policy")
    } else {
        format!("every control process on CPU {cpu}, default policy (SCHED_FIFO not permitted for this user); the supervisor unpinned")
    };
    Ok((t, what))
}

pub(super) fn flight_scheduled(
    deployment: &str,
    scheduling: &str,
    flight: &str,
) -> Result<FlightFigures> {
    let dir = std::env::temp_dir().join(format!("quadstack-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let p = dir.join("d.toml");
    // The control chain on the built-in plant: not the ground link (off the chain, iceoryx2
    // only), nor the plant sides that fly a PX4 (mavlink_bridge, px4_sim).
    let processes: Vec<String> = [
        Process::HilBridge,
        Process::Estimator,
        Process::PositionControl,
        Process::AttitudeControl,
    ]
    .iter()
    .map(|p| format!("\"{}\"", p.name()))
    .collect();
    std::fs::write(
        &p,
        format!(
            "{deployment}\nprocesses = [{}]\n{scheduling}\n[flight]\n{flight}\n",
            processes.join(", ")
        ),
    )?;
    let json = dir.join("r.json");
    let o = std::process::Command::new(std::env::current_exe()?)
        .args(["up", "--deployment"])
        .arg(&p)
        .arg("--json")
        .arg(&json)
        .args(["--instance", &format!("bench-{}", std::process::id())])
        .output()?;
    if !o.status.success() {
        bail!(
            "benchmark flight failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let v: FlightFigures = serde_json::from_str(&std::fs::read_to_string(&json)?)
        .context("reading the benchmark flight's figures")?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(v)
}

/// What `bench ipc` reads of `up --json` (typed, not looked up by string).
#[derive(Debug, Deserialize)]
pub(super) struct FlightFigures {
    pub(super) realtime_factor: f64,
    pub(super) end_to_end_us: Option<Percentiles>,
    pub(super) health: BTreeMap<String, ProcessFigures>,
}

#[derive(Debug, Deserialize)]
pub(super) struct ProcessFigures {
    pub(super) rss_mib: f64,
    pub(super) loop_allocations: u64,
}

/// zenoh_transport's `zenoh_node` next to this executable (built by `cargo build --release
/// --workspace` or `-p zenoh_transport`).
pub(super) fn zenoh_node_built() -> bool {
    let built = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("zenoh_node").exists()))
        .unwrap_or(false);
    if !built {
        eprintln!("zenoh_node not built (cargo build --release --workspace): no Zenoh stack");
    }
    built
}
