//! `quadstack bench ipc`: what the transport costs, measured on this machine.
//!
//! - one hop: a 136-byte `VehicleState` sent at 1 kHz to a peer process that sends it straight
//!   back; one hop = round trip / 2. Transports: iceoryx2 woken by its event service,
//!   iceoryx2 busy-polled for up to 100 µs before blocking (two processes, two cores), and UDP
//!   on loopback (blocking socket).
//! - end to end: the real-time stack (`configs/deployments/sim-realtime.toml`, but with every
//!   loop at 1 kHz) measures plant → estimator → position → attitude → plant per step, under
//!   two schedulings for every transport: the OS default, and "pinned" (the four control
//!   processes on one CPU with SCHED_FIFO priorities along the chain, [`pinned_scheduling`]).
//! - lockstep speed, resident memory and allocations per loop from a lockstep flight.

use std::net::UdpSocket;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use ipc::{Bus, Received};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use shared_types::{Process, Topic, VehicleState};
use vehicle::stats::Percentiles;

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

fn topic(name: &str) -> Result<Topic> {
    Ok(match name {
        "ping" => Topic::BenchPing,
        "hop" => Topic::BenchHop,
        "pong" => Topic::BenchPong,
        other => bail!("unknown bench topic `{other}`"),
    })
}

fn msg(i: u64) -> VehicleState {
    VehicleState {
        timestamp_ns: i,
        seq: i,
        ..Default::default()
    }
}

fn as_bytes(m: &VehicleState) -> [u8; std::mem::size_of::<VehicleState>()] {
    let mut b = [0u8; std::mem::size_of::<VehicleState>()];
    b[..8].copy_from_slice(&m.timestamp_ns.to_le_bytes());
    b[8..16].copy_from_slice(&m.seq.to_le_bytes());
    b
}

/// Run the echo peer until stopped.
pub fn peer(a: &BenchPeerArgs) -> Result<()> {
    ipc::install_signal_handlers()?;
    match a.transport.as_str() {
        "iceoryx2" => {
            let bus = Bus::open(&a.instance, &format!("bench-peer-{}", a.from))?;
            let mut out = bus.outbox::<VehicleState>(topic(&a.to)?)?;
            let mut inbox = bus
                .inbox::<VehicleState>(topic(&a.from)?)?
                .with_spin(Duration::from_micros(a.poll_us));
            loop {
                match inbox.wait_next(Duration::from_secs(5))? {
                    Received::Message(m) => {
                        out.send(m)?;
                    }
                    Received::Timeout => continue,
                    Received::Stop => return Ok(()),
                }
            }
        }
        "udp" => {
            let sock = UdpSocket::bind(("127.0.0.1", a.port))?;
            sock.set_read_timeout(Some(Duration::from_millis(200)))?;
            let mut buf = [0u8; 256];
            loop {
                if ipc::stop_requested() {
                    return Ok(());
                }
                if let Ok((n, from)) = sock.recv_from(&mut buf) {
                    match a.forward {
                        Some(port) => sock.send_to(&buf[..n], ("127.0.0.1", port))?,
                        None => sock.send_to(&buf[..n], from)?,
                    };
                }
            }
        }
        other => bail!("--transport: unknown `{other}` (iceoryx2, udp)"),
    }
}

struct PeerGuard(std::process::Child);
impl Drop for PeerGuard {
    fn drop(&mut self) {
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_peer(args: &[&str]) -> Result<PeerGuard> {
    let exe = std::env::current_exe()?;
    let c = std::process::Command::new(exe)
        .args(["bench", "ipc-peer"])
        .args(args)
        .spawn()
        .context("starting the benchmark peer")?;
    Ok(PeerGuard(c))
}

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

fn iceoryx2_one_hop(n: usize, poll_us: u64) -> Result<Vec<f64>> {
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
fn iceoryx2_ring(n: usize) -> Result<Vec<f64>> {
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

fn udp_ring(n: usize) -> Result<Vec<f64>> {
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

/// Zenoh (peer mode, TCP loopback) through `zenoh_bench` from the zenoh_transport crate, the only
/// crate allowed to link zenoh: `hops` = 1 (echo) or 2 relays + the origin (a 3-hop ring).
/// Returns round trips [µs], or None when the binary is not built.
fn zenoh_round_trips(n: usize, relays: usize) -> Result<Option<Vec<f64>>> {
    let dir = std::env::current_exe()?
        .parent()
        .map(|p| p.to_path_buf())
        .unwrap_or_default();
    let exe = dir.join("zenoh_bench");
    if !exe.exists() {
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

fn udp_one_hop(n: usize) -> Result<Vec<f64>> {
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

fn stats(mut xs: Vec<f64>) -> Option<Percentiles> {
    Percentiles::of(&mut xs)
}

fn flight(deployment: &str, flight: &str) -> Result<FlightFigures> {
    flight_scheduled(deployment, "", flight)
}

/// The `[scheduling]` of the bench's pinned runs: every control process on one CPU (the last
/// this process may use), SCHED_FIFO plant 40 > attitude 30 > estimator 20 > position 10
/// where permitted (affinity only otherwise), and a description of it.
pub fn pinned_scheduling() -> Result<(String, String)> {
    let cpu = *nodes::sched::available_cpus()?
        .last()
        .ok_or_else(|| anyhow::anyhow!("no CPU available"))?;
    let fifo = nodes::sched::fifo_permitted(40);
    let mut t = String::from("[scheduling]\n");
    // Priority rising downstream along the chain (position 10 < estimator 20 < attitude 30
    // < plant 40): each hand-over is a preemption on the one CPU.
    let prio = |p: Process| match p {
        Process::PositionControl => 10,
        Process::Estimator => 20,
        Process::AttitudeControl => 30,
        Process::HilBridge => 40,
    };
    for k in shared_types::PROCESS_TABLE {
        let (p, prio) = (k.name, prio(k.process));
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

fn flight_scheduled(deployment: &str, scheduling: &str, flight: &str) -> Result<FlightFigures> {
    let dir = std::env::temp_dir().join(format!("quadstack-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let p = dir.join("d.toml");
    let processes: Vec<String> = Process::names().map(|n| format!("\"{n}\"")).collect();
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
    let mut runs: BTreeMap<(&str, &str), Vec<Percentiles>> = Default::default();
    let mut rt: Option<FlightFigures> = None;
    for r in 0..a.stack_runs {
        for (sname, sched) in &schedulings {
            for t in &transports {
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
                if let Some(e) = v.end_to_end_us {
                    runs.entry((sname, t)).or_default().push(e);
                }
                if *t == "iceoryx2" && *sname == "default" {
                    rt = Some(v);
                }
            }
        }
    }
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
        end_to_end: ["default", "pinned"]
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
            .collect(),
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
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

const NOTES: &str = "one hop = round trip / 2 at 1 kHz with a 136-byte message; end_to_end = plant publishes step k until actuator k is back (real time, all loops 1 kHz, the whole stack over that transport: iceoryx2, UDP loopback, Zenoh peer TCP loopback via zenoh_transport's zenoh_node), median_us the median over the interleaved runs in runs_us; pinned = the chain on one CPU with SCHED_FIFO along it (see scheduling); ring3 = three processes in a ring relaying the message (the chain's shape plant -> estimator -> attitude -> plant, without the control computation), round trip; zenoh absent when zenoh_transport is not built (cargo build --release -p zenoh_transport)";

/// `bench ipc --json`: every figure typed.
#[derive(Debug, Serialize)]
struct BenchIpcReport {
    one_hop_us: OneHop,
    ring3_round_trip_us: Ring,
    /// By scheduling (default, pinned), then by transport.
    end_to_end: BTreeMap<String, BTreeMap<String, EndToEnd>>,
    scheduling: BTreeMap<String, String>,
    lockstep_realtime_factor: BTreeMap<String, f64>,
    rss_mib: BTreeMap<String, f64>,
    /// By mode (lockstep, realtime), then by process.
    loop_allocations: BTreeMap<String, BTreeMap<String, u64>>,
    notes: &'static str,
}

#[derive(Debug, Serialize)]
struct OneHop {
    iceoryx2_event: Option<Percentiles>,
    iceoryx2_poll_100us: Option<Percentiles>,
    udp: Option<Percentiles>,
    zenoh: Option<Percentiles>,
}

#[derive(Debug, Serialize)]
struct Ring {
    iceoryx2: Option<Percentiles>,
    udp: Option<Percentiles>,
    zenoh: Option<Percentiles>,
}

#[derive(Debug, Serialize)]
struct EndToEnd {
    median_us: Option<Percentiles>,
    runs_us: Vec<Percentiles>,
}

/// What `bench ipc` reads of `up --json` (typed, not looked up by string).
#[derive(Debug, Deserialize)]
struct FlightFigures {
    realtime_factor: f64,
    end_to_end_us: Option<Percentiles>,
    health: BTreeMap<String, ProcessFigures>,
}

#[derive(Debug, Deserialize)]
struct ProcessFigures {
    rss_mib: f64,
    loop_allocations: u64,
}

/// `p50 … µs  p99 …  p99.9 …  max …` of a latency summary (NaN where absent).
fn percentiles(v: Option<&Percentiles>) -> String {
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
fn median_of_runs(runs: &[Percentiles]) -> Option<Percentiles> {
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

/// zenoh_transport's `zenoh_node` next to this executable (built by `cargo build --release
/// --workspace` or `-p zenoh_transport`).
fn zenoh_node_built() -> bool {
    let built = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("zenoh_node").exists()))
        .unwrap_or(false);
    if !built {
        eprintln!(
            "zenoh_node not built (cargo build --release -p zenoh_transport): no Zenoh stack"
        );
    }
    built
}
