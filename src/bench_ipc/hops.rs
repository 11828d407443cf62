//! Round trips at 1 kHz: one hop (echo) and a three-hop ring, over iceoryx2, UDP and Zenoh.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use ipc::{Bus, Received};
use serde_json::Value;
use shared_types::{Topic, VehicleState};
use vehicle::stats::Percentiles;

use super::peer::{as_bytes, msg, spawn_peer, PeerGuard};

/// Pace at 1 kHz and time `n` round trips of `rt`; returns one-hop latencies [µs].
fn paced(n: usize, mut rt: impl FnMut(u64) -> Result<bool>) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(n);
    // Warm-up: 200 round trips, not recorded.
    for i in 0..200u64 {
        rt(i)?;
    }
    let t0 = Instant::now();
    for i in 0..n as u64 {
        let due = t0 + Duration::from_millis(i);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let s = Instant::now();
        if rt(1000 + i)? {
            out.push(s.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
    }
    Ok(out)
}

pub(super) fn iceoryx2_one_hop(n: usize, poll_us: u64) -> Result<Vec<f64>> {
    let instance = format!("bench-{}-{poll_us}", std::process::id());
    let bus = Bus::open(&instance, "bench-main")?;
    let mut out = bus.outbox::<VehicleState>(Topic::BenchPing)?;
    let _peer = spawn_peer(&[
        "--transport",
        "iceoryx2",
        "--instance",
        &instance,
        "--poll-us",
        &poll_us.to_string(),
    ])?;
    // The peer creates `pong` (one producer per board topic); this waits for it.
    let mut inbox = bus
        .inbox::<VehicleState>(Topic::BenchPong)?
        .with_spin(Duration::from_micros(poll_us));
    ipc::wait_until("the benchmark peer", Duration::from_secs(10), || {
        out.consumers() >= 1 && inbox.producers() >= 1
    })?;
    let r = paced(n, |i| {
        out.send(msg(i))?;
        Ok(matches!(
            inbox.wait_for(Duration::from_secs(1), |m| m.seq == i)?,
            Received::Message(_)
        ))
    });
    drop(_peer);
    drop(inbox);
    drop(out);
    drop(bus);
    let _ = Bus::purge(&instance);
    r
}

/// Three hops in a ring (main → relay → relay → main), the chain's shape
/// (plant → estimator → attitude → plant) without the control computation; returns the
/// round trip [µs].
pub(super) fn iceoryx2_ring(n: usize) -> Result<Vec<f64>> {
    let instance = format!("bench-ring-{}", std::process::id());
    let bus = Bus::open(&instance, "bench-main")?;
    let mut out = bus.outbox::<VehicleState>(Topic::BenchPing)?;
    let _r2 = spawn_peer(&[
        "--transport",
        "iceoryx2",
        "--instance",
        &instance,
        "--from",
        "hop",
        "--to",
        "pong",
    ])?;
    let _r1 = spawn_peer(&[
        "--transport",
        "iceoryx2",
        "--instance",
        &instance,
        "--from",
        "ping",
        "--to",
        "hop",
    ])?;
    let mut inbox = bus.inbox::<VehicleState>(Topic::BenchPong)?;
    ipc::wait_until("the ring's relays", Duration::from_secs(10), || {
        inbox.producers() >= 1
    })?;
    ipc::wait_until("the ring's first relay", Duration::from_secs(10), || {
        out.consumers() >= 1
    })?;
    let r = paced(n, |i| {
        out.send(msg(i))?;
        Ok(matches!(
            inbox.wait_for(Duration::from_secs(1), |m| m.seq == i)?,
            Received::Message(_)
        ))
    })
    .map(|v| v.into_iter().map(|x| 2.0 * x).collect());
    drop((_r1, _r2, inbox, out, bus));
    let _ = Bus::purge(&instance);
    r
}

pub(super) fn udp_ring(n: usize) -> Result<Vec<f64>> {
    let ports = ipc::free_loopback_ports(3)?;
    let (p_main, p1, p2) = (ports[0], ports[1], ports[2]);
    let sock = UdpSocket::bind(("127.0.0.1", p_main))?;
    let _r2 = spawn_peer(&[
        "--transport",
        "udp",
        "--instance",
        "-",
        "--port",
        &p2.to_string(),
        "--forward",
        &p_main.to_string(),
    ])?;
    let _r1 = spawn_peer(&[
        "--transport",
        "udp",
        "--instance",
        "-",
        "--port",
        &p1.to_string(),
        "--forward",
        &p2.to_string(),
    ])?;
    sock.set_read_timeout(Some(Duration::from_millis(100)))?;
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut buf = [0u8; 256];
    loop {
        sock.send_to(&as_bytes(&msg(0)), ("127.0.0.1", p1))?;
        if sock.recv(&mut buf).is_ok() {
            break;
        }
        if Instant::now() > deadline {
            bail!("the UDP ring did not answer");
        }
    }
    sock.set_read_timeout(Some(Duration::from_secs(1)))?;
    paced(n, |i| {
        sock.send_to(&as_bytes(&msg(i)), ("127.0.0.1", p1))?;
        loop {
            let k = sock.recv(&mut buf)?;
            if k >= 16 && u64::from_le_bytes(buf[8..16].try_into().unwrap_or([0; 8])) == i {
                return Ok(true);
            }
        }
    })
    .map(|v| v.into_iter().map(|x| 2.0 * x).collect())
}

/// Zenoh (peer mode, TCP loopback) through the `zenoh_bench` binary (its own package: the root
/// package links no zenoh): `hops` = 1 (echo) or 2 relays + the origin (a 3-hop ring).
/// Returns round trips [µs], or None when the binary is not built (`cargo build --release
/// --workspace`: after the test command only `zenoh_bench` is left to build; `-p zenoh_bench`
/// alone would build zenoh again with fewer features).
pub(super) fn zenoh_round_trips(n: usize, relays: usize) -> Result<Option<Vec<f64>>> {
    let dir = std::env::current_exe()?
        .parent()
        .map(|p| p.to_path_buf())
        .unwrap_or_default();
    let exe = dir.join("zenoh_bench");
    if !exe.exists() {
        eprintln!("zenoh_bench not built (cargo build --release --workspace): no Zenoh hops");
        return Ok(None);
    }
    let ports = ipc::free_loopback_ports(relays + 1)?;
    let origin_port = ports[0];
    let mut keys = vec!["qs/bench/k0".to_string()];
    let mut relay_ports: Vec<u16> = Vec::new();
    let mut guards = Vec::new();
    for r in 0..relays {
        let port = ports[r + 1];
        let mut c = std::process::Command::new(&exe);
        c.args([
            "relay",
            "--listen",
            &port.to_string(),
            "--connect",
            &origin_port.to_string(),
        ]);
        for p in &relay_ports {
            c.args(["--connect", &p.to_string()]);
        }
        let from = format!("qs/bench/k{r}");
        let to = format!("qs/bench/k{}", r + 1);
        keys.push(to.clone());
        c.args(["--from", &from, "--to", &to]);
        guards.push(PeerGuard(c.stdout(std::process::Stdio::null()).spawn()?));
        relay_ports.push(port);
    }
    let mut c = std::process::Command::new(&exe);
    c.args(["origin", "--listen", &origin_port.to_string()]);
    for p in &relay_ports {
        c.args(["--connect", &p.to_string()]);
    }
    c.args([
        "--out",
        &keys[0],
        "--back",
        &keys[keys.len() - 1],
        "--samples",
        &n.to_string(),
    ]);
    let o = c.output()?;
    drop(guards);
    if !o.status.success() {
        bail!(
            "zenoh_bench origin failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let v: Value = serde_json::from_slice(&o.stdout).context("zenoh_bench output")?;
    Ok(Some(
        v["round_trip_us"]
            .as_array()
            .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
            .unwrap_or_default(),
    ))
}

pub(super) fn udp_one_hop(n: usize) -> Result<Vec<f64>> {
    let port = ipc::free_loopback_ports(1)?[0];
    let _peer = spawn_peer(&[
        "--transport",
        "udp",
        "--instance",
        "-",
        "--port",
        &port.to_string(),
    ])?;
    let sock = UdpSocket::bind("127.0.0.1:0")?;
    sock.connect(("127.0.0.1", port))?;
    sock.set_read_timeout(Some(Duration::from_millis(100)))?;
    // Wait for the peer to answer.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut buf = [0u8; 256];
    loop {
        sock.send(&as_bytes(&msg(0)))?;
        if sock.recv(&mut buf).is_ok() {
            break;
        }
        if Instant::now() > deadline {
            bail!("the UDP peer did not answer");
        }
    }
    sock.set_read_timeout(Some(Duration::from_secs(1)))?;
    paced(n, |i| {
        sock.send(&as_bytes(&msg(i)))?;
        loop {
            let k = sock.recv(&mut buf)?;
            if k >= 16 && u64::from_le_bytes(buf[8..16].try_into().unwrap_or([0; 8])) == i {
                return Ok(true);
            }
        }
    })
}

pub(super) fn stats(mut xs: Vec<f64>) -> Option<Percentiles> {
    Percentiles::of(&mut xs)
}
