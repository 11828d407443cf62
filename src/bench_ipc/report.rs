//! The report of `bench ipc`, every figure typed, and its printout with the targets' ratios.

use std::collections::BTreeMap;

use serde::Serialize;
use vehicle::stats::Percentiles;

pub(super) const NOTES: &str = "one hop = round trip / 2 at 1 kHz with a 136-byte message; end_to_end = plant publishes step k until actuator k is back (real time, all loops 1 kHz, the whole stack over that transport: iceoryx2, UDP loopback, Zenoh peer TCP loopback via zenoh_transport's zenoh_node), median_us the median over the interleaved runs in runs_us; pinned = the chain on one CPU with SCHED_FIFO along it (see scheduling); ring3 = three processes in a ring relaying the message (the chain's shape plant -> estimator -> attitude -> plant, without the control computation), round trip; zenoh's hops absent when zenoh_bench is not built, its stack when zenoh_transport's zenoh_node is not (cargo build --release --workspace builds both)";

/// `bench ipc --json`: every figure typed.
#[derive(Debug, Serialize)]
pub(super) struct BenchIpcReport {
    pub(super) one_hop_us: OneHop,
    pub(super) ring3_round_trip_us: Ring,
    /// By scheduling (default, pinned), then by transport.
    pub(super) end_to_end: BTreeMap<String, BTreeMap<String, EndToEnd>>,
    pub(super) scheduling: BTreeMap<String, String>,
    pub(super) lockstep_realtime_factor: BTreeMap<String, f64>,
    pub(super) rss_mib: BTreeMap<String, f64>,
    /// By mode (lockstep, realtime), then by process.
    pub(super) loop_allocations: BTreeMap<String, BTreeMap<String, u64>>,
    pub(super) notes: &'static str,
}

#[derive(Debug, Serialize)]
pub(super) struct OneHop {
    pub(super) iceoryx2_event: Option<Percentiles>,
    pub(super) iceoryx2_poll_100us: Option<Percentiles>,
    pub(super) udp: Option<Percentiles>,
    pub(super) zenoh: Option<Percentiles>,
}

#[derive(Debug, Serialize)]
pub(super) struct Ring {
    pub(super) iceoryx2: Option<Percentiles>,
    pub(super) udp: Option<Percentiles>,
    pub(super) zenoh: Option<Percentiles>,
}

#[derive(Debug, Serialize)]
pub(super) struct EndToEnd {
    pub(super) median_us: Option<Percentiles>,
    pub(super) runs_us: Vec<Percentiles>,
}

/// `p50 … µs  p99 …  p99.9 …  max …` of a latency summary (NaN where absent).
pub(super) fn percentiles(v: Option<&Percentiles>) -> String {
    let p = v.copied().unwrap_or(Percentiles {
        p50: f64::NAN,
        p99: f64::NAN,
        p999: f64::NAN,
        max: f64::NAN,
        n: 0,
    });
    format!(
        "p50 {:>7.1} µs  p99 {:>7.1}  p99.9 {:>8.1}  max {:>8.1}",
        p.p50, p.p99, p.p999, p.max
    )
}

/// The per-run figures' medians (p50 of the runs' p50s, ...); `None` when no run measured.
pub(super) fn median_of_runs(runs: &[Percentiles]) -> Option<Percentiles> {
    if runs.is_empty() {
        return None;
    }
    let med = |f: fn(&Percentiles) -> f64| {
        let mut xs: Vec<f64> = runs.iter().map(f).collect();
        xs.sort_unstable_by(|a, b| a.total_cmp(b));
        vehicle::stats::quantile(&xs, 0.5)
    };
    Some(Percentiles {
        p50: med(|p| p.p50),
        p99: med(|p| p.p99),
        p999: med(|p| p.p999),
        max: med(|p| p.max),
        n: runs.iter().map(|p| p.n).sum(),
    })
}

/// Print the figures and the targets' ratios (iceoryx2 below UDP and ≥ 2× below Zenoh).
pub(super) fn print(report: &BenchIpcReport) {
    let o = &report.one_hop_us;
    for (name, v) in [
        ("iceoryx2 (event)", &o.iceoryx2_event),
        ("iceoryx2 (spin ≤100 µs)", &o.iceoryx2_poll_100us),
        ("UDP loopback", &o.udp),
        ("Zenoh peer, TCP loopback", &o.zenoh),
    ] {
        println!("one hop {name:<24} {}", percentiles(v.as_ref()));
    }
    let r = &report.ring3_round_trip_us;
    for (name, v) in [
        ("iceoryx2", &r.iceoryx2),
        ("UDP loopback", &r.udp),
        ("Zenoh peer", &r.zenoh),
    ] {
        println!("3-hop ring {name:<21} {}", percentiles(v.as_ref()));
    }
    for (sched, by) in &report.end_to_end {
        println!(
            "end to end, {sched} scheduling: {}",
            report.scheduling[sched]
        );
        for (name, t) in [
            ("iceoryx2", "iceoryx2"),
            ("UDP loopback", "udp"),
            ("Zenoh peer", "zenoh"),
        ] {
            if let Some(e) = by.get(t) {
                println!(
                    "  stack {name:<18} {}  (median of {} runs)",
                    percentiles(e.median_us.as_ref()),
                    e.runs_us.len()
                );
            }
        }
        let ice = by.get("iceoryx2").and_then(|e| e.median_us);
        for (name, t, want) in [("UDP", "udp", 1.0), ("Zenoh", "zenoh", 2.0)] {
            let (Some(ice), Some(other)) = (ice, by.get(t).and_then(|e| e.median_us)) else {
                continue;
            };
            let (r50, r99) = (other.p50 / ice.p50, other.p99 / ice.p99);
            println!(
                "  {name}/iceoryx2: p50 {r50:.2}x, p99 {r99:.2}x (target above {want}x: {})",
                if r50 > want && r99 > want {
                    "met"
                } else {
                    "not met"
                }
            );
        }
    }
    if let (Some(u), Some(e), Some(p)) = (o.udp, o.iceoryx2_event, o.iceoryx2_poll_100us) {
        println!(
            "ratio UDP/iceoryx2 one hop, p50: {:.2} (event), {:.2} (poll)",
            u.p50 / e.p50,
            u.p50 / p.p50
        );
    }
    println!(
        "lockstep real-time factor by transport: {}",
        report
            .lockstep_realtime_factor
            .iter()
            .map(|(t, f)| format!("{t} {f:.1}x"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("resident memory (MiB): {:?}", report.rss_mib);
    println!(
        "allocations per loop iteration: {:?}",
        report.loop_allocations
    );
}
