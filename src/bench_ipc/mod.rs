//! `quadstack bench ipc`: what the transport costs, measured on this machine.
//!
//! - one hop: a 136-byte `VehicleState` sent at 1 kHz to a peer process that sends it straight
//!   back; one hop = round trip / 2. Transports: iceoryx2 woken by its event service,
//!   iceoryx2 busy-polled for up to 100 µs before blocking (two processes, two cores), and UDP
//!   on loopback (blocking socket).
//! - end to end: the real-time stack (`configs/deployments/sim-realtime.toml`, but with every
//!   loop at 1 kHz) measures plant → estimator → position → attitude → plant per step, under
//!   two schedulings for every transport: the OS default, and "pinned" (the four control
//!   processes on one CPU with SCHED_FIFO priorities along the chain, [`flights::pinned_scheduling`]).
//! - lockstep speed, resident memory and allocations per loop from a lockstep flight.

mod flights;
mod hops;
mod peer;
mod report;

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Result};
use vehicle::stats::Percentiles;

use flights::{flight, flight_scheduled, pinned_scheduling, zenoh_node_built, FlightFigures};
use hops::{iceoryx2_one_hop, iceoryx2_ring, stats, udp_one_hop, udp_ring, zenoh_round_trips};
pub use peer::peer;
use report::{median_of_runs, percentiles, BenchIpcReport, EndToEnd, OneHop, Ring, NOTES};

/// Options of `quadstack bench ipc`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchIpcArgs {
    /// Round trips per transport (at 1 kHz).
    #[arg(long, default_value_t = 5000)]
    pub samples: usize,
    /// Real-time stack runs per transport, interleaved (iceoryx2, UDP, Zenoh, iceoryx2, ...):
    /// this VM's latency drifts between runs, so each transport gets several.
    #[arg(long, default_value_t = 3)]
    pub stack_runs: usize,
    /// Flight length of each real-time stack run [s].
    #[arg(long, default_value_t = 10.0)]
    pub stack_seconds: f64,
    /// Only one hop (iceoryx2 event and UDP, printed and not written), for a quick A/B.
    #[arg(long)]
    pub one_hop_only: bool,
    /// Write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The peer side (started by the benchmark itself).
#[derive(Debug, Clone, clap::Args)]
pub struct BenchPeerArgs {
    #[arg(long)]
    pub transport: String,
    #[arg(long)]
    pub instance: String,
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    #[arg(long, default_value_t = 0)]
    pub poll_us: u64,
    /// iceoryx2: the topic to relay from and to (ping, hop, pong).
    #[arg(long, default_value = "ping")]
    pub from: String,
    #[arg(long, default_value = "pong")]
    pub to: String,
    /// UDP: forward to this port instead of answering the sender.
    #[arg(long)]
    pub forward: Option<u16>,
}

/// `quadstack bench ipc`.
pub fn bench_ipc(a: &BenchIpcArgs) -> Result<()> {
    if a.samples < 100 {
        bail!("--samples: at least 100");
    }
    eprintln!(
        "one hop at 1 kHz, {} round trips per transport ...",
        a.samples
    );
    if a.one_hop_only {
        let ice = stats(iceoryx2_one_hop(a.samples, 0)?);
        let udp = stats(udp_one_hop(a.samples)?);
        for (name, v) in [("iceoryx2 (event)", &ice), ("UDP loopback", &udp)] {
            println!("one hop {name:<18} {}", percentiles(v.as_ref()));
        }
        return Ok(());
    }
    let ice_event = stats(iceoryx2_one_hop(a.samples, 0)?);
    let ice_poll = stats(iceoryx2_one_hop(a.samples, 100)?);
    let udp = stats(udp_one_hop(a.samples)?);
    eprintln!("three-hop ring (the chain's shape, no control), iceoryx2 and UDP ...");
    let ice_ring = stats(iceoryx2_ring(a.samples)?);
    let udp_ring = stats(udp_ring(a.samples)?);
    eprintln!("zenoh (peer, TCP loopback), one hop and three-hop ring ...");
    let zenoh_hop =
        zenoh_round_trips(a.samples, 1)?.map(|v| stats(v.into_iter().map(|x| x / 2.0).collect()));
    let zenoh_ring = zenoh_round_trips(a.samples, 2)?.map(stats);
    // End to end through the real-time stack, every loop at 1 kHz, per transport; the runs
    // are interleaved so a slow phase of the VM hits every transport alike.
    let zenoh_built = zenoh_node_built();
    let mut transports = vec!["iceoryx2", "udp"];
    if zenoh_built {
        transports.push("zenoh");
    }
    // Two schedulings, each for every transport: the OS default (no [scheduling]) and the
    // chain pinned to one CPU with real-time priorities (see `pinned_scheduling`).
    let (pinned, pinned_what) = pinned_scheduling()?;
    let schedulings = [("default", String::new()), ("pinned", pinned)];
    let (runs, rt) = end_to_end_runs(a, &transports, &schedulings)?;
    eprintln!("lockstep over UDP and Zenoh: 10 s circular flights ...");
    let mut ls_factor = BTreeMap::new();
    for t in &transports[1..] {
        let v = flight(
            &format!("mode = \"lockstep\"\ntransport = \"{t}\""),
            "law = \"PID\"\nduration_s = 10.0\ntrajectory = { kind = \"circular\" }",
        )?;
        ls_factor.insert(t.to_string(), v.realtime_factor);
    }
    eprintln!("lockstep: 60 s circular flight ...");
    let ls = flight(
        "mode = \"lockstep\"",
        "law = \"PID\"\nduration_s = 60.0\ntrajectory = { kind = \"circular\" }",
    )?;
    ls_factor.insert("iceoryx2".into(), ls.realtime_factor);
    let report = BenchIpcReport {
        one_hop_us: OneHop {
            iceoryx2_event: ice_event,
            iceoryx2_poll_100us: ice_poll,
            udp,
            zenoh: zenoh_hop.flatten(),
        },
        ring3_round_trip_us: Ring {
            iceoryx2: ice_ring,
            udp: udp_ring,
            zenoh: zenoh_ring.flatten(),
        },
        end_to_end: end_to_end_table(&transports, &runs),
        scheduling: [
            (
                "default".to_string(),
                "no [scheduling], the OS places and time-shares every process".to_string(),
            ),
            ("pinned".to_string(), pinned_what),
        ]
        .into_iter()
        .collect(),
        lockstep_realtime_factor: ls_factor,
        rss_mib: ls
            .health
            .iter()
            .map(|(k, h)| (k.clone(), h.rss_mib))
            .collect(),
        loop_allocations: [
            (
                "lockstep".to_string(),
                ls.health
                    .iter()
                    .map(|(k, h)| (k.clone(), h.loop_allocations))
                    .collect(),
            ),
            (
                "realtime".to_string(),
                rt.map(|r| {
                    r.health
                        .iter()
                        .map(|(k, h)| (k.clone(), h.loop_allocations))
                        .collect()
                })
                .unwrap_or_default(),
            ),
        ]
        .into_iter()
        .collect(),
        notes: NOTES,
    };
    report::print(&report);
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// The end-to-end runs by (scheduling, transport).
type Runs = BTreeMap<(&'static str, &'static str), Vec<Percentiles>>;

/// End to end through the real-time stack, every loop at 1 kHz, per scheduling and transport,
/// interleaved `a.stack_runs` times (so a slow phase of the VM hits every transport alike);
/// with the figures of the first iceoryx2 run on the default scheduling.
fn end_to_end_runs(
    a: &BenchIpcArgs,
    transports: &[&'static str],
    schedulings: &[(&'static str, String)],
) -> Result<(Runs, Option<FlightFigures>)> {
    let mut runs: Runs = Default::default();
    let mut rt: Option<FlightFigures> = None;
    for r in 0..a.stack_runs {
        for (sname, sched) in schedulings {
            for t in transports {
                eprintln!(
                    "end to end: real-time stack over {t}, {sname} scheduling, every loop at 1 kHz, {} s (run {} of {}) ...",
                    a.stack_seconds,
                    r + 1,
                    a.stack_runs
                );
                let v = flight_scheduled(
                    &format!("mode = \"realtime\"\ntransport = \"{t}\""),
                    sched,
                    &format!("law = \"PID\"\nduration_s = {:.1}\ntrajectory = {{ kind = \"hover\" }}\n[flight.rates]\nplant_hz = 1000\nattitude_hz = 1000\nposition_hz = 1000", a.stack_seconds),
                )?;
                // A run whose chain answered only a few steps in time (it came up late, or
                // a stall) measures nothing: reported, not counted in the median.
                let steps = (a.stack_seconds * 1000.0) as u64;
                match v.end_to_end_us {
                    Some(e) if e.n * 10 >= steps => {
                        runs.entry((sname, t)).or_default().push(e);
                    }
                    e => eprintln!(
                        "  (not counted: {} end-to-end samples of {steps} steps)",
                        e.map_or(0, |e| e.n)
                    ),
                }
                if *t == "iceoryx2" && *sname == "default" {
                    rt = Some(v);
                }
            }
        }
    }
    Ok((runs, rt))
}

/// The end-to-end figures per scheduling and transport: every run and their median.
fn end_to_end_table(
    transports: &[&'static str],
    runs: &Runs,
) -> BTreeMap<String, BTreeMap<String, EndToEnd>> {
    ["default", "pinned"]
        .into_iter()
        .map(|s| {
            let by = transports
                .iter()
                .map(|t| {
                    let rs = runs.get(&(s, *t)).cloned().unwrap_or_default();
                    (
                        t.to_string(),
                        EndToEnd {
                            median_us: median_of_runs(&rs),
                            runs_us: rs,
                        },
                    )
                })
                .collect();
            (s.to_string(), by)
        })
        .collect()
}
