//! `hil_bench`: quadstack as PX4's simulator, measured (docs/px4-hil.md,
//! benchmarks). Each figure against a baseline measured in the same run: an
//! ideal client — a thread of this process answering every HIL_SENSOR at once with
//! HIL_ACTUATOR_CONTROLS, so what is left is the simulator and the socket — and, with
//! `--px4 PATH`, PX4 SITL (airframe 10016) flying a hover from offboard position setpoints.
//!
//! 1. Lockstep: the wall time from one HIL_SENSOR to the next (median, p99) and the speed
//!    (simulated s per wall s).
//! 2. Real time: HIL_SENSOR's lateness against its 250 Hz schedule (median, p99).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use flight::scenario::{Condition, Scenario};
use mavlink::dialects::common::*;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use px4_link::frame::{self, Parser as FrameParser};
use px4_sim::sim::{simulate, SimOutcome};
use runtime::deployment::{AtEnd, MavlinkAddress};
use runtime::hil::{Hil, Px4Launch, PX4_HIL_AIRFRAME};
use vehicle::stats::Percentiles;

#[derive(Parser)]
struct Args {
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// PX4 SITL's binary: add PX4's runs.
    #[arg(long)]
    px4: Option<PathBuf>,
    #[arg(long, default_value = "127.0.0.1:4560")]
    listen: SocketAddr,
}

/// Answer every HIL_SENSOR with hover-ish motor outputs until the server hangs up.
fn ideal_client(addr: SocketAddr) -> Result<u64> {
    let mut s = loop {
        match TcpStream::connect(addr) {
            Ok(s) => break s,
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    };
    s.set_nodelay(true)?;
    let mut parser = FrameParser::new(None);
    let mut raw = MAVLinkV2MessageRaw::new();
    let mut buf = vec![0u8; 65536];
    let mut seq = 0u8;
    let mut answered = 0;
    loop {
        let n = match s.read(&mut buf) {
            Ok(0) | Err(_) => return Ok(answered),
            Ok(n) => n,
        };
        for piece in buf[..n].chunks(frame::PUSH_MAX) {
            parser.push(piece);
            while let Some(f) = parser.next_frame() {
                if let Ok(MavMessage::HIL_SENSOR(h)) = f.decode() {
                    let mut controls = [0.0f32; 16];
                    controls[..4].copy_from_slice(&[0.2; 4]);
                    let m = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                        time_usec: h.time_usec,
                        controls,
                        mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                        flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                    });
                    let header = MavHeader {
                        system_id: 1,
                        component_id: 1,
                        sequence: seq,
                    };
                    seq = seq.wrapping_add(1);
                    if s.write_all(frame::encode(&mut raw, header, &m, None))
                        .is_err()
                    {
                        return Ok(answered);
                    }
                    answered += 1;
                }
            }
        }
    }
}

fn run(sc: &Scenario, hil: &Hil, lockstep: bool, ideal: bool) -> Result<SimOutcome> {
    let client = ideal.then(|| {
        let addr = hil.listen;
        std::thread::spawn(move || ideal_client(addr))
    });
    let workdir = std::env::temp_dir().join(format!("quadstack-hil-bench-{}", std::process::id()));
    let out = simulate(sc, hil, lockstep, None, Some(&workdir), None)?;
    if let Some(c) = client {
        let _ = c.join();
    }
    Ok(out)
}

fn pct(p: &Option<Percentiles>) -> String {
    p.as_ref().map_or("-".into(), |p| {
        format!("p50 {:>7.0} µs  p99 {:>7.0} µs", p.p50, p.p99)
    })
}

fn main() -> Result<()> {
    runtime::init_logging("hil_bench");
    let a = Args::parse();
    let v = flight::config::load_vehicle("iris")?;
    let mut sc = Scenario::for_matrix(
        &v,
        &position_control::gains::GainSet::defaults(),
        position_control::LawKind::Pid,
        "hover",
        Condition::Calm,
    )
    .context("the hover cell")?;
    sc.duration_s = a.seconds;
    let mut hil = Hil::new(&sc);
    hil.listen = a.listen;
    hil.connect_timeout_s = 60.0;
    hil.client_timeout_s = 30.0;
    let mut rows = Vec::new();
    for lockstep in [true, false] {
        let mode = if lockstep { "lockstep" } else { "real time" };
        let o = run(&sc, &hil, lockstep, true)?;
        rows.push((mode, "ideal client", o));
        if let Some(p) = &a.px4 {
            let mut h = hil.clone();
            h.px4 = Some(Px4Launch {
                binary: p.clone(),
                airframe: PX4_HIL_AIRFRAME,
            });
            h.offboard = Some(Hil::offboard_link(
                MavlinkAddress::parse("udpin:0.0.0.0:14540").map_err(anyhow::Error::msg)?,
                50.0,
                AtEnd::Land,
            ));
            let o = run(&sc, &h, lockstep, false)?;
            rows.push((mode, "PX4 SITL", o));
        }
    }
    println!(
        "\nquadstack as PX4's simulator ({} s of hover per run, HIL_SENSOR at {} Hz):",
        a.seconds, hil.sensor_hz
    );
    for (mode, peer, o) in &rows {
        let fig = if *mode == "lockstep" {
            format!(
                "period {}  speed {:>6.2}× real time",
                pct(&o.lockstep_period_us),
                o.speed
            )
        } else {
            format!("lateness {}", pct(&o.sensor_jitter_us))
        };
        println!("  {mode:<9} {peer:<13} {fig}");
    }
    if rows.len() == 4 {
        let r = |i: usize, j: usize, f: fn(&SimOutcome) -> Option<f64>| match (
            f(&rows[i].2),
            f(&rows[j].2),
        ) {
            (Some(a), Some(b)) if b > 0.0 => format!("{:.2}", a / b),
            _ => "-".into(),
        };
        println!(
            "  ratios PX4 / ideal: lockstep period p50 {}, p99 {}; speed {}; real-time lateness p50 {}, p99 {}",
            r(1, 0, |o| o.lockstep_period_us.map(|p| p.p50)),
            r(1, 0, |o| o.lockstep_period_us.map(|p| p.p99)),
            r(1, 0, |o| Some(o.speed)),
            r(3, 2, |o| o.sensor_jitter_us.map(|p| p.p50)),
            r(3, 2, |o| o.sensor_jitter_us.map(|p| p.p99)),
        );
    }
    Ok(())
}
