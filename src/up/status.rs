//! `quadstack status`: the running instances (found from iceoryx2's files), their live
//! nodes with pid, each process's last health and how the OS schedules it.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::Result;
use ipc::{Bus, Received};
use shared_types::{Health, Process, Topic};

/// `quadstack status`: the running instances, their nodes and last health.
pub fn status(instance: Option<&str>) -> Result<()> {
    let instances: Vec<String> = match instance {
        Some(i) => vec![i.to_string()],
        None => discover_instances(),
    };
    if instances.is_empty() {
        println!("no quadstack deployment is running");
        return Ok(());
    }
    for inst in instances {
        let live = Bus::live_nodes(&inst)?;
        if live.is_empty() {
            continue;
        }
        println!("instance {inst}: {} live node(s)", live.len());
        let bus = Bus::open(&inst, &format!("status-{}", std::process::id()))?;
        let mut health_in = bus.inbox::<Health>(Topic::Health)?.unordered();
        let mut health: BTreeMap<&'static str, Health> = BTreeMap::new();
        let until = Instant::now() + Duration::from_millis(400);
        while Instant::now() < until {
            if let Received::Message(h) = health_in.wait_next(Duration::from_millis(50))? {
                if let Some(p) = Process::from_index(h.process) {
                    health.insert(p.name(), h);
                }
            }
        }
        println!(
            "  {:<17} {:>8} {:>9} {:>9} {:>9} {:>7} {:>8} {:>8} {:>9}  scheduling",
            "node", "pid", "p50 µs", "p99 µs", "max µs", "misses", "rejected", "RSS MiB", "iters"
        );
        for (name, pid) in live {
            if name.starts_with("status-") {
                continue;
            }
            let h = health.get(name.as_str());
            match h {
                Some(h) => println!(
                    "  {:<17} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>8} {:>8.1} {:>9}  {}",
                    name,
                    pid.unwrap_or(-1),
                    h.period_p50_us,
                    h.period_p99_us,
                    h.period_max_us,
                    h.deadline_misses,
                    h.rejected_inputs,
                    h.rss_kib as f64 / 1024.0,
                    h.iterations,
                    pid.map_or("?".into(), runtime::sched::describe)
                ),
                None => println!(
                    "  {:<17} {:>8}  (no health yet)  {}",
                    name,
                    pid.unwrap_or(-1),
                    pid.map_or("?".into(), runtime::sched::describe)
                ),
            }
            // The failsafe (attitude_control, the plant's ESCs): its mode when not nominal,
            // and how often it changed.
            if let Some(h) = h.filter(|h| h.failsafe != 0 || h.failsafe_changes > 0) {
                println!(
                    "  {:<17} failsafe {} ({} changes)",
                    "",
                    flight::failsafe::Mode::name_of(h.failsafe),
                    h.failsafe_changes
                );
            }
            // Live changes (position_control): applied, refused, and why the last one was.
            if let Some(h) = h.filter(|h| h.changes_applied + h.changes_refused > 0) {
                let why = shared_types::text(&h.last_refusal);
                println!(
                    "  {:<17} changes applied {}, refused {}{}",
                    "",
                    h.changes_applied,
                    h.changes_refused,
                    if why.is_empty() {
                        String::new()
                    } else {
                        format!(" (last: {why})")
                    }
                );
            }
        }
    }
    Ok(())
}

/// Instance names seen in iceoryx2's files (prefix `qs_<instance>.`).
fn discover_instances() -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2/nodes",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2",
    ] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                if let Some(rest) = n.strip_prefix("qs_") {
                    if let Some(pos) = rest.find('.') {
                        let inst = rest[..pos].to_string();
                        if !inst.is_empty() && !out.contains(&inst) {
                            out.push(inst);
                        }
                    }
                }
            }
        }
    }
    out
}
