//! `mavlink_bench`: the MAVLink bridge's two figures, each against a baseline measured in the
//! same run (docs/px4-offboard.md → benchmarks).
//!
//! 1. Frames parsed per second on one core: a recorded-like PX4 stream (ODOMETRY, HIGHRES_IMU,
//!    ATTITUDE, HEARTBEAT, a frame of an unknown message, one with a bad checksum) cut into
//!    1,500-byte datagrams, through the bridge's parser and the dialect's decoder; baseline:
//!    rust-mavlink's own reader (`MavlinkReader::read_any_message`) over the same bytes.
//! 2. Latency from a `rate_thrust_sp` publish (another thread, as attitude_control does) to
//!    its SET_ATTITUDE_TARGET leaving the UDP socket, through the bridge's own path (iceoryx2
//!    inbox woken by the event, [`Bridge::on_setpoint`], [`frame::encode`], the link's
//!    [`Tx`]); baseline: the bare iceoryx2 hop (publish → the inbox has it) in the same run.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ipc::Received;
use mavlink::dialects::common::*;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader, MavlinkVersion};
use px4_link::bridge::{Bridge, Phase};
use px4_link::frame::{self, Parser as FrameParser};
use runtime::deployment::{AtEnd, EstimateSource, Mavlink, MavlinkAddress};
use shared_types::{RateThrustSetpoint, Topic};
use vehicle::stats::Percentiles;

#[derive(Parser)]
struct Args {
    /// Setpoints for the latency figure (at 250 Hz).
    #[arg(long, default_value_t = 5000)]
    samples: usize,
    /// Frames in the parsing figure.
    #[arg(long, default_value_t = 200_000)]
    frames: usize,
}

fn stream(n: usize) -> Vec<u8> {
    let h = |seq| MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: seq,
    };
    let msgs = [
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: 123_456,
            x: 1.0,
            z: -2.0,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..ODOMETRY_DATA::DEFAULT
        }),
        MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
            zacc: -9.8,
            ..HIGHRES_IMU_DATA::DEFAULT
        }),
        MavMessage::ATTITUDE(ATTITUDE_DATA::DEFAULT),
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT),
    ];
    let mut out = Vec::new();
    let mut raw = MAVLinkV2MessageRaw::new();
    for i in 0..n {
        let seq = i as u8;
        match i % 50 {
            // A message id the dialect does not know.
            48 => out.extend([0xFD, 2, 0, 0, seq, 1, 1, 0x10, 0xA4, 0x00, 1, 2, 0x55, 0xAA]),
            // A bad checksum.
            49 => {
                let b = frame::encode(&mut raw, h(seq), &msgs[2], None);
                let mut b = b.to_vec();
                let last = b.len() - 1;
                b[last] ^= 0xFF;
                out.extend(b);
            }
            k => out.extend(frame::encode(&mut raw, h(seq), &msgs[k % msgs.len()], None)),
        }
    }
    out
}

fn parse_ours(bytes: &[u8]) -> (usize, Duration) {
    let t = Instant::now();
    let mut p = FrameParser::new(None);
    let mut n = 0;
    for d in bytes.chunks(1500) {
        p.push(d);
        while let Some(f) = p.next_frame() {
            if f.decode().is_ok() {
                n += 1;
            }
        }
    }
    (n, t.elapsed())
}

fn parse_baseline(bytes: &[u8]) -> (usize, Duration) {
    let t = Instant::now();
    let mut r = MavlinkReader::new(std::io::Cursor::new(bytes));
    let mut n = 0;
    while let Ok((_, m)) = r.read_any_message::<MavMessage>() {
        std::hint::black_box(&m);
        n += 1;
    }
    (n, t.elapsed())
}

fn cfg() -> Result<Mavlink> {
    Ok(Mavlink {
        connection: MavlinkAddress::parse("udpout:127.0.0.1:9").map_err(anyhow::Error::msg)?,
        system_id: 1,
        component_id: 191,
        target_system: None,
        setpoint_hz: 250.0,
        estimate_hz: 250.0,
        estimate: EstimateSource::Odometry,
        hover_thrust: 0.5,
        estimate_hover_thrust: false,
        thrust_curve_idle_speed: None,
        link_timeout_s: 0.5,
        estimate_timeout_s: 0.1,
        auto_offboard: false,
        auto_arm: false,
        at_end: AtEnd::Nothing,
        on_failsafe: runtime::deployment::OnFailsafe::StopStream,
        signing_key: None,
        signing_link_id: 0,
        imu_acceleration: false,
        interface: Default::default(),
        excite_rad_s: None,
    })
}

/// Publish `n` setpoints at 250 Hz, each stamped with its publish time (ns since `t0`).
fn publisher(instance: String, n: usize, t0: Instant) -> std::thread::JoinHandle<Result<()>> {
    std::thread::spawn(move || -> Result<()> {
        let bus = ipc::Bus::open(&instance, "attitude_control")?;
        let mut out = bus.outbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
        ipc::wait_until("the bench's consumer", Duration::from_secs(10), || {
            out.consumers() >= 1
        })?;
        std::thread::sleep(Duration::from_millis(100));
        for k in 0..n as u64 {
            let due = t0 + Duration::from_micros(200_000 + 4000 * k);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            out.send(RateThrustSetpoint {
                timestamp_ns: t0.elapsed().as_nanos() as u64,
                seq: k + 1,
                rates_frd_rad_s: [0.1, 0.2, 0.3],
                thrust_n: 15.0,
                thrust_normalised: 0.5,
                ..Default::default()
            })?;
        }
        Ok(())
    })
}

/// The two latencies [µs]: bare hop and hop + bridge + socket.
fn latency(n: usize, through_bridge: bool) -> Result<Vec<f64>> {
    let instance = format!("mbbench{}{}", std::process::id(), through_bridge as u8);
    let t0 = Instant::now();
    let sink = UdpSocket::bind("127.0.0.1:0")?;
    let addr = MavlinkAddress::UdpOut(sink.local_addr()?);
    let (_rx, tx) = px4_link::transport::open(&addr)?;
    let mut bridge = Bridge::new(cfg()?, 15.0, Duration::from_secs(3600));
    // PX4 heard, armed, offboard: flying, so setpoints go out.
    let mut ev = vec![];
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 6 << 16,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        ..HEARTBEAT_DATA::DEFAULT
    });
    bridge.on_message(Duration::ZERO, 1, 1, MavlinkVersion::V2, &hb, &mut ev);
    bridge.tick(Duration::from_millis(1), &mut ev);
    anyhow::ensure!(
        bridge.phase == Phase::Flying,
        "the bench's bridge is not flying"
    );
    let pubr = publisher(instance.clone(), n, t0);
    let bus = ipc::Bus::open(&instance, "mavlink_bridge")?;
    let mut inbox = bus.inbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
    let mut raw = MAVLinkV2MessageRaw::new();
    let mut lat = Vec::with_capacity(n);
    let mut bridge_t = Duration::from_millis(2);
    while lat.len() < n {
        match inbox.wait_next(Duration::from_secs(5))? {
            Received::Message(sp) => {
                if through_bridge {
                    bridge_t += Duration::from_millis(4);
                    if let Some(m) = bridge.on_setpoint(bridge_t, &sp, &mut ev) {
                        let header = MavHeader {
                            system_id: 1,
                            component_id: 191,
                            sequence: sp.seq as u8,
                        };
                        tx.send(frame::encode(&mut raw, header, &m, None))?;
                    }
                }
                let now = t0.elapsed().as_nanos() as u64;
                lat.push(now.saturating_sub(sp.timestamp_ns) as f64 * 1e-3);
            }
            Received::Timeout => anyhow::bail!("no setpoint within 5 s"),
            Received::Stop => break,
        }
    }
    pubr.join()
        .map_err(|_| anyhow::anyhow!("publisher panicked"))??;
    drop(inbox);
    drop(bus);
    let _ = ipc::Bus::purge(&instance);
    Ok(lat)
}

fn main() -> Result<()> {
    let a = Args::parse();
    let bytes = stream(a.frames);
    // Warm-up, then three interleaved rounds; the best of each.
    let _ = (parse_ours(&bytes), parse_baseline(&bytes));
    let mut ours = Duration::MAX;
    let mut base = Duration::MAX;
    let (mut n_ours, mut n_base) = (0, 0);
    for _ in 0..3 {
        let (n, t) = parse_ours(&bytes);
        n_ours = n;
        ours = ours.min(t);
        let (n, t) = parse_baseline(&bytes);
        n_base = n;
        base = base.min(t);
    }
    let fps = |n: usize, t: Duration| n as f64 / t.as_secs_f64();
    println!(
        "parse: {} frames ({} bytes; 1 in 50 unknown, 1 in 50 bad CRC): bridge parser {:.0} frames/s, rust-mavlink reader {:.0} frames/s (ratio {:.2}; {} and {} frames decoded)",
        a.frames,
        bytes.len(),
        fps(n_ours, ours),
        fps(n_base, base),
        fps(n_ours, ours) / fps(n_base, base),
        n_ours,
        n_base
    );
    let mut bare = latency(a.samples, false).context("the bare hop")?;
    let mut full = latency(a.samples, true).context("the bridge's path")?;
    let (b, f) = (
        Percentiles::of(&mut bare).context("no sample")?,
        Percentiles::of(&mut full).context("no sample")?,
    );
    println!(
        "latency, {} setpoints at 250 Hz: rate_thrust_sp publish → SET_ATTITUDE_TARGET out of the socket p50 {:.1} µs, p99 {:.1} µs; the bare iceoryx2 hop p50 {:.1} µs, p99 {:.1} µs (ratio {:.2} / {:.2})",
        a.samples,
        f.p50,
        f.p99,
        b.p50,
        b.p99,
        f.p50 / b.p50,
        f.p99 / b.p99
    );
    Ok(())
}
