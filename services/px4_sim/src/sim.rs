//! The `px4_sim` process: the built-in plant as PX4's simulator. PX4 (SITL, or a board in HIL
//! mode) connects on TCP 4560 as to Gazebo and flies the thesis's plant with its own
//! estimator and controllers; an optional offboard link (PX4 SITL's UDP 14540) flies the
//! flight's trajectory as position setpoints, and the same judge as every other plant side
//! scores PX4's tracking — a `PX4` row beside the thesis's laws.
//!
//! One thread runs the loop; the offboard link's frames come from the MAVLink bridge's
//! receiving thread. Lockstep (the deployment's `mode = "lockstep"`, as Gazebo's
//! mavlink_interface): after PX4's first actuator message, the plant advances one sensor
//! period (plant steps at the plant rate) per HIL_ACTUATOR_CONTROLS and PX4's clock follows
//! HIL_SENSOR's `time_usec` — deterministic on our side, as fast as PX4 computes. Before
//! that message (PX4 booting), and always in real time, the plant steps on the wall clock.
//!
//! Bad input never steps the plant: actuator messages with a motor output NaN or outside
//! [0, 1] are refused and counted, garbage is counted by the framing, a second client is
//! refused, a silent or vanished client is dropped (the rotors stop, the vehicle falls as a
//! vehicle whose autopilot died would) and the next connection is served.

use std::hash::{DefaultHasher, Hasher};
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flight::judge::{FlightOutcome, Judge, Percentiles, Segment};
use flight::scenario::Scenario;
use flight::sim::PlantSide;
use hil_bridge::SensorModel;
use ipc::convert::state_to_msg;
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use nalgebra::{Vector3, Vector4};
use runtime::hil::{Hil, Px4Launch};
use shared_types::{LinkStatus, Process, Topic, VehicleState};

use crate::bridge::{Bridge, Event, Phase, Request, Stream};
use crate::frame::{self, Counters, Parser};
use crate::hil::{Actuators, Sensors, Truth};
use crate::node::{link_status, spawn_receiver, Doorbell, Shared};
use crate::transport;

/// The simulator's MAVLink ids on the HIL link (Gazebo's mavlink_interface uses system 1,
/// component 51 for its own messages; PX4 does not check them).
const SIM_SYSTEM: u8 = 1;
const SIM_COMPONENT: u8 = 51;
/// The environment variable naming PX4 SITL's binary (also read by `compare --px4`).
pub const PX4_ENV: &str = "QUADSTACK_PX4";
/// After the flight's end: how long (simulated) the plant keeps PX4 flying while it lands.
const LANDING_S: f64 = 20.0;

/// The iceoryx2 side when run in a deployment (`quadstack up`): `monitor` at 50 Hz of
/// simulated time, `link_status` of the offboard link, `health`.
pub struct Ports {
    pub monitor: ipc::Outbox<VehicleState>,
    pub link: ipc::Outbox<LinkStatus>,
    pub health: runtime::HealthReporter,
}

/// What a run of the simulator gives.
pub struct SimOutcome {
    pub outcome: Option<FlightOutcome>,
    /// Lockstep speed: simulated seconds per wall second, over the flown part.
    pub speed: f64,
    /// Real time: HIL_SENSOR send instants against their schedule [µs].
    pub sensor_jitter_us: Option<Percentiles>,
    /// Lockstep: wall time from one HIL_SENSOR to the next once PX4 steps [µs] — PX4's
    /// compute plus ours plus the two socket hops.
    pub lockstep_period_us: Option<Percentiles>,
    pub counters: SimCounters,
}

/// What the HIL link counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimCounters {
    pub connections: u64,
    pub second_clients_refused: u64,
    pub clients_dropped: u64,
    pub sensors_sent: u64,
    pub gps_sent: u64,
    pub actuators_ok: u64,
    pub actuators_refused: u64,
    pub steps: u64,
}

/// PX4 SITL started by the simulator (a fresh working directory each run), killed with its
/// process group when dropped.
pub struct Px4Process {
    child: Child,
    pub workdir: PathBuf,
}

impl Px4Process {
    /// Start `px4 -d -w WORKDIR ETC` with the airframe, its output in WORKDIR/px4.log.
    pub fn start(l: &Px4Launch, workdir: &Path) -> Result<Self> {
        let etc = l
            .binary
            .parent()
            .and_then(|b| b.parent())
            .map(|b| b.join("etc"))
            .context("PX4's binary has no build directory around it")?;
        if !etc.is_dir() {
            anyhow::bail!(
                "{}: PX4's etc directory not found beside {} (a PX4 SITL build: build/px4_sitl_default/bin/px4)",
                etc.display(),
                l.binary.display()
            );
        }
        let _ = std::fs::remove_dir_all(workdir);
        std::fs::create_dir_all(workdir).with_context(|| {
            format!(
                "{}: cannot create PX4's working directory",
                workdir.display()
            )
        })?;
        let log = std::fs::File::create(workdir.join("px4.log"))?;
        let mut cmd = Command::new(&l.binary);
        cmd.arg("-d")
            .arg("-w")
            .arg(workdir)
            .arg(&etc)
            .env("PX4_SYS_AUTOSTART", l.airframe.to_string())
            .env_remove("PX4_SIMULATOR")
            .env_remove("PX4_SIM_MODEL")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        use std::os::unix::process::CommandExt;
        cmd.process_group(0);
        // SAFETY: prctl in the child before exec only sets its parent-death signal.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting PX4 ({})", l.binary.display()))?;
        tracing::info!(
            "PX4 SITL started (airframe {}, pid {}, log {})",
            l.airframe,
            child.id(),
            workdir.join("px4.log").display()
        );
        Ok(Self {
            child,
            workdir: workdir.to_path_buf(),
        })
    }
}

impl Drop for Px4Process {
    fn drop(&mut self) {
        let pid = self.child.id() as i32;
        // SAFETY: signals our own child's process group.
        unsafe {
            libc::kill(-pid, libc::SIGKILL);
        }
        let _ = self.child.wait();
    }
}

/// One PX4 connected to the HIL port.
struct Client {
    stream: TcpStream,
    peer: SocketAddr,
    parser: Parser,
    connected_at: Instant,
    last_frame: Option<Instant>,
    /// The first actuator message came: lockstep from now on.
    stepping: bool,
    seq: u8,
}

enum ClientEvent {
    Actuators(Actuators),
    Gone(String),
}

impl Client {
    fn new(stream: TcpStream, peer: SocketAddr) -> io::Result<Self> {
        stream.set_nonblocking(true)?;
        stream.set_nodelay(true)?;
        stream.set_write_timeout(Some(Duration::from_secs(2)))?;
        Ok(Self {
            stream,
            peer,
            parser: Parser::new(None),
            connected_at: Instant::now(),
            last_frame: None,
            stepping: false,
            seq: 0,
        })
    }

    /// Send one message; with `digest`, its payload after `time_usec` (the first 8 bytes of
    /// every HIL message) is folded into it.
    fn send(
        &mut self,
        raw: &mut MAVLinkV2MessageRaw,
        m: &MavMessage,
        digest: Option<&mut DefaultHasher>,
    ) -> io::Result<()> {
        let header = MavHeader {
            system_id: SIM_SYSTEM as u32,
            component_id: SIM_COMPONENT,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let bytes = frame::encode(raw, header, m, None);
        if let Some(h) = digest {
            // MAVLink 2: 10 header bytes, the payload, 2 checksum bytes.
            if bytes.len() > 20 {
                h.write(&bytes[18..bytes.len() - 2]);
            }
        }
        // Non-blocking socket: a full buffer is waited for (PX4 reads its socket in its own
        // thread), up to the write timeout.
        let mut off = 0;
        let t0 = Instant::now();
        while off < bytes.len() {
            match self.stream.write(&bytes[off..]) {
                Ok(0) => return Err(io::ErrorKind::WriteZero.into()),
                Ok(n) => off += n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if t0.elapsed() > Duration::from_secs(2) {
                        return Err(io::ErrorKind::TimedOut.into());
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// Read what is there (waiting at most `wait` for the first byte); the actuator messages
    /// in it, checked. `Gone` when the peer closed or the socket failed.
    fn read(
        &mut self,
        wait: Duration,
        buf: &mut [u8],
        counters: &mut SimCounters,
        last_refusal: &mut String,
        out: &mut Vec<ClientEvent>,
    ) {
        if !wait.is_zero() {
            let _ = ipc::poll_fds(&[self.stream.as_raw_fd()], wait);
        }
        loop {
            match self.stream.read(buf) {
                Ok(0) => {
                    out.push(ClientEvent::Gone(format!(
                        "{} closed the connection",
                        self.peer
                    )));
                    return;
                }
                Ok(n) => {
                    for piece in buf[..n].chunks(frame::PUSH_MAX) {
                        self.parser.push(piece);
                        while let Some(f) = self.parser.next_frame() {
                            self.last_frame = Some(Instant::now());
                            let Ok(msg) = f.decode() else { continue };
                            if let MavMessage::HIL_ACTUATOR_CONTROLS(a) = msg {
                                match Actuators::check(&a) {
                                    Ok(a) => {
                                        counters.actuators_ok += 1;
                                        out.push(ClientEvent::Actuators(a));
                                    }
                                    Err(e) => {
                                        counters.actuators_refused += 1;
                                        let reason = e.to_string();
                                        if counters.actuators_refused.is_power_of_two() {
                                            tracing::warn!(
                                                "{reason}: refused, the plant does not step on it ({} refused so far)",
                                                counters.actuators_refused
                                            );
                                        }
                                        *last_refusal = reason;
                                    }
                                }
                            }
                        }
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    out.push(ClientEvent::Gone(format!("{}: {e}", self.peer)));
                    return;
                }
            }
        }
    }
}

/// The offboard link: the MAVLink bridge's logic with a position stream.
struct Offboard {
    bridge: Bridge,
    tx: Arc<transport::Tx>,
    incoming: std::sync::mpsc::Receiver<crate::node::Incoming>,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    raw: MAVLinkV2MessageRaw,
    /// Our system and component id on the link (the config's).
    ids: (u8, u8),
    seq: u8,
    events: Vec<Event>,
    /// truth − PX4's local position, averaged on the ground before the flight (PX4's local
    /// origin is where its estimator started; the plant's is home).
    offset: Option<Vector3<f64>>,
    /// PX4's attitude target (body rates setpoint, normalised thrust), for effort/chattering.
    rates_sp: Vector3<f64>,
    status_seq: u64,
    last_status: Option<Duration>,
}

impl Offboard {
    fn open(cfg: &runtime::deployment::Mavlink, hover_n: f64, duration_s: f64) -> Result<Self> {
        let (rx, tx) = transport::open(&cfg.connection)?;
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared::default());
        let bell = Arc::new(Doorbell::new()?);
        let (incoming, thread) = spawn_receiver(rx, None, stop.clone(), shared.clone(), bell)?;
        let mut bridge = Bridge::new(cfg.clone(), hover_n, Duration::from_secs_f64(duration_s));
        bridge.stream = Stream::Position;
        tracing::info!(
            "offboard link {:?}: PX4's own controllers fly the trajectory from position setpoints at {} Hz",
            cfg.connection,
            cfg.setpoint_hz
        );
        Ok(Self {
            bridge,
            ids: (cfg.system_id, cfg.component_id),
            tx,
            incoming,
            shared,
            stop,
            thread: Some(thread),
            raw: MAVLinkV2MessageRaw::new(),
            seq: 0,
            events: Vec::with_capacity(32),
            offset: None,
            rates_sp: Vector3::zeros(),
            status_seq: 0,
            last_status: None,
        })
    }

    fn send(&mut self, m: &MavMessage) {
        let header = MavHeader {
            system_id: self.ids.0 as u32,
            component_id: self.ids.1,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let bytes = frame::encode(&mut self.raw, header, m, None);
        if let Err(e) = self.tx.send(bytes) {
            tracing::debug!("offboard send: {e}");
        }
    }
}

impl Drop for Offboard {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// PX4's flight: from the ground to the trajectory's start, settled there, then the judged
/// part — the laws' own start (in the air at rest at the trajectory's first point), so PX4's
/// row and theirs score the same thing — then the landing.
struct Flight {
    /// Armed in offboard at [s of PX4's clock].
    armed_at_s: f64,
    /// Within the settle band since [s].
    settled_since: Option<f64>,
    /// The judged part, once started.
    judge: Option<Judge>,
    segment: Segment,
    /// The plant step the judged part started at.
    k0: u64,
    ended_at_s: Option<f64>,
    lost: bool,
}

/// Settled at the trajectory's start: within the judge's own settling band (5% of the
/// trajectory's characteristic length, [`flight::metrics::ST_BAND`]) and slower than that
/// band per second ...
/// ... for this long [s]; the judged part starts anyway after [`CLIMB_MAX_S`].
const SETTLE_HOLD_S: f64 = 2.0;
const CLIMB_MAX_S: f64 = 30.0;

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GENERIC,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Run the simulator for `sc` until its flight is over (or a signal, or, without an
/// offboard link, `duration_s` of simulated time after PX4's first actuator message).
pub fn simulate(
    sc: &Scenario,
    hil: &Hil,
    lockstep: bool,
    mut ports: Option<Ports>,
    px4_workdir: Option<&Path>,
) -> Result<SimOutcome> {
    let listener = TcpListener::bind(hil.listen).with_context(|| {
        format!(
            "binding PX4's simulator port {} (another simulator running?)",
            hil.listen
        )
    })?;
    listener.set_nonblocking(true)?;
    tracing::info!(
        "PX4's simulator: listening on tcp {} ({}, HIL_SENSOR {} Hz, HIL_GPS {} Hz)",
        listener.local_addr()?,
        if lockstep { "lockstep" } else { "real time" },
        hil.sensor_hz,
        hil.gps_hz
    );
    let _px4 = match (&hil.px4, px4_workdir) {
        (Some(l), Some(w)) => Some(Px4Process::start(l, w)?),
        (Some(l), None) => Some(Px4Process::start(
            l,
            &std::env::temp_dir().join(format!("quadstack-px4-{}", std::process::id())),
        )?),
        _ => None,
    };

    let mut side = PlantSide::new(sc);
    // On the ground below the trajectory's start, rotors still.
    {
        let p = side.plant_mut();
        let mut s = *p.state();
        s.p.z = 0.0;
        s.rotor = Vector4::zeros();
        p.set_state(s);
    }
    let omega_max = sc.vehicle.rotor_speed_max_rad_s;
    let plant_hz = sc.rates.plant_hz;
    let substeps = hil.sensor_substeps(plant_hz).max(1);
    let dt_sensor = Duration::from_secs_f64(1.0 / hil.sensor_hz);
    let gps_every = (hil.sensor_hz / hil.gps_hz).round().max(1.0) as u64;
    let state_every = (hil.sensor_hz / hil.state_hz).round().max(1.0) as u64;
    let hb_every = hil.sensor_hz.round().max(1.0) as u64;
    let monitor_every = (plant_hz as f64 / 50.0).round().max(1.0) as u64;
    let att_every = (plant_hz / sc.rates.attitude_hz).max(1) as u64;
    let mut imu = SensorModel::new(sc.sensors);
    let mut sensors = Sensors::new(hil, sc.sensors.seed);
    // PX4's boot (the vehicle at rest, nothing stepping) has noise of its own.
    let boot_seed = sc.sensors.seed ^ 0xb007;
    let mut boot_imu = SensorModel::new(hil_bridge::SensorConfig {
        seed: boot_seed,
        ..sc.sensors
    });
    let mut boot_sensors = Sensors::new(hil, boot_seed);
    let mut boot_us: u64 = 0;
    let dt_sensor_us = (1e6 / hil.sensor_hz).round() as u64;
    let hover_n = sc.vehicle.mass_kg * sc.mass_estimate_ratio * vehicle::G;
    let mut offboard = match &hil.offboard {
        // The bridge's own end is a backstop: the flight's end is the judged part's.
        Some(cfg) => Some(Offboard::open(
            cfg,
            hover_n,
            sc.duration_s + CLIMB_MAX_S + LANDING_S,
        )?),
        None => None,
    };

    let mut counters = SimCounters::default();
    let mut last_refusal = String::new();
    let mut drop_after: Option<String> = None;
    let mut raw = MAVLinkV2MessageRaw::new();
    let mut buf = vec![0u8; 64 * 1024];
    let mut events: Vec<ClientEvent> = Vec::with_capacity(16);
    // Lockstep: one sensor period per actuator message. Messages that came together (a client
    // answering sensors queued while it booted) are flown one per step, never merged, so what
    // is simulated does not depend on how the socket delivered them.
    let mut queued: std::collections::VecDeque<Actuators> =
        std::collections::VecDeque::with_capacity(16);
    let mut client: Option<Client> = None;
    let mut cmd: Option<Actuators> = None;
    let mut k: u64 = 0; // plant steps so far
    let mut n_sensor: u64 = 0;
    let mut wall0 = Instant::now();
    let mut next_due = Instant::now();
    let mut waiting_since = Instant::now();
    let mut flight: Option<Flight> = None;
    let mut first_actuator_s: Option<f64> = None;
    let mut stepped_wall = Duration::ZERO;
    let mut jitter: Vec<f64> = Vec::with_capacity(1 << 16);
    let mut periods: Vec<f64> = Vec::with_capacity(1 << 16);
    let mut last_send: Option<Instant> = None;
    let mut completed = false;
    let t_dt = 1.0 / plant_hz as f64;
    // What PX4 was sent once the plant steps (lockstep: a function of the scenario and PX4's
    // answers alone), time stamps aside.
    let mut digest = DefaultHasher::new();
    let mut digested: u64 = 0;

    'run: loop {
        if ipc::stop_requested() {
            tracing::info!("stopped by signal");
            break;
        }
        let now_sim = k as f64 * t_dt;
        // A PX4 to serve.
        if client.is_none() {
            match listener.accept() {
                Ok((s, peer)) => {
                    counters.connections += 1;
                    tracing::info!("PX4 connected from {peer}");
                    match Client::new(s, peer) {
                        Ok(c) => {
                            client = Some(c);
                            next_due = Instant::now();
                        }
                        Err(e) => tracing::warn!("{peer}: {e}"),
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if waiting_since.elapsed().as_secs_f64() > hil.connect_timeout_s {
                        anyhow::bail!(
                            "no PX4 connected to tcp {} within {} s",
                            hil.listen,
                            hil.connect_timeout_s
                        );
                    }
                    if lockstep || k == 0 {
                        // Nothing to simulate for: time stands still until PX4 is there.
                        let _ = ipc::poll_fds(&[listener.as_raw_fd()], Duration::from_millis(50));
                        continue 'run;
                    }
                }
                Err(e) => return Err(e).context("accepting PX4's connection"),
            }
        } else {
            // One PX4 at a time: another is refused with a reason in the log.
            match listener.accept() {
                Ok((s, peer)) => {
                    counters.second_clients_refused += 1;
                    last_refusal = format!(
                        "a second client from {peer} refused: PX4 from {} is being served",
                        client.as_ref().map_or("?".into(), |c| c.peer.to_string())
                    );
                    tracing::warn!("{last_refusal}");
                    let _ = s.shutdown(std::net::Shutdown::Both);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) => tracing::warn!("accept: {e}"),
            }
        }

        // The actuator command for this step: lockstep waits for it, real time takes what
        // came by the step's deadline.
        if let Some(c) = client.as_mut() {
            events.clear();
            if lockstep && c.stepping && !queued.is_empty() {
                // This step's command came with an earlier one.
            } else if lockstep && c.stepping {
                let t0 = Instant::now();
                loop {
                    let left =
                        Duration::from_secs_f64(hil.client_timeout_s).saturating_sub(t0.elapsed());
                    if left.is_zero() {
                        events.push(ClientEvent::Gone(format!(
                            "no actuator message from {} for {} s",
                            c.peer, hil.client_timeout_s
                        )));
                        break;
                    }
                    if ipc::stop_requested() {
                        break 'run;
                    }
                    c.read(
                        left.min(Duration::from_millis(100)),
                        &mut buf,
                        &mut counters,
                        &mut last_refusal,
                        &mut events,
                    );
                    if events.iter().any(|e| matches!(e, ClientEvent::Gone(_)))
                        || events
                            .iter()
                            .any(|e| matches!(e, ClientEvent::Actuators(_)))
                    {
                        break;
                    }
                }
            } else {
                next_due += dt_sensor;
                loop {
                    let left = next_due.saturating_duration_since(Instant::now());
                    c.read(
                        left,
                        &mut buf,
                        &mut counters,
                        &mut last_refusal,
                        &mut events,
                    );
                    if left.is_zero() || events.iter().any(|e| matches!(e, ClientEvent::Gone(_))) {
                        break;
                    }
                }
                if !lockstep {
                    let late = Instant::now().saturating_duration_since(next_due);
                    jitter.push(late.as_secs_f64() * 1e6);
                    if late > 10 * dt_sensor {
                        // A pause (the machine, a debugger): the schedule restarts from now.
                        next_due = Instant::now();
                    }
                }
                // Silent since connecting: not PX4, or a PX4 that is stuck.
                let silent = c
                    .last_frame
                    .unwrap_or(c.connected_at)
                    .elapsed()
                    .as_secs_f64();
                if silent > hil.client_timeout_s {
                    events.push(ClientEvent::Gone(format!(
                        "{} sent nothing for {} s",
                        c.peer, hil.client_timeout_s
                    )));
                }
            }
            let mut gone = None;
            let mut fresh = false;
            for e in events.drain(..) {
                match e {
                    ClientEvent::Actuators(a) => {
                        if !c.stepping {
                            c.stepping = true;
                            if first_actuator_s.is_none() {
                                first_actuator_s = Some(now_sim);
                                wall0 = Instant::now();
                            }
                            tracing::info!(
                                "first actuator message at t = {now_sim:.3} s{}",
                                if lockstep {
                                    ": lockstep from now on"
                                } else {
                                    ""
                                }
                            );
                        }
                        if lockstep {
                            if queued.len() < queued.capacity() {
                                queued.push_back(a);
                            }
                        } else {
                            cmd = Some(a);
                            fresh = true;
                        }
                    }
                    ClientEvent::Gone(why) => gone = Some(why),
                }
            }
            if lockstep {
                if let Some(a) = queued.pop_front() {
                    cmd = Some(a);
                    fresh = true;
                }
            }
            // Actuator messages that came before the peer hung up are flown first (in
            // lockstep, whether the close is seen in the same read or the next must not
            // change what is simulated); the drop follows the step.
            if fresh && gone.is_some() {
                drop_after = gone.take();
            }
            if let Some(why) = gone {
                counters.clients_dropped += 1;
                last_refusal = format!("PX4 link dropped at t = {now_sim:.2} s: {why}");
                tracing::warn!(
                    "PX4 link dropped at t = {now_sim:.2} s: {why}; the rotors stop, the next connection is served ({} frames, {} with a bad checksum, {} bytes skipped)",
                    c.parser.counters.frames_ok,
                    c.parser.counters.bad_crc,
                    c.parser.counters.bytes_skipped
                );
                client = None;
                last_send = None;
                cmd = None;
                queued.clear();
                waiting_since = Instant::now();
                continue 'run;
            }
        } else {
            // Real time without a PX4: the plant goes on (rotors stopped) on the wall clock.
            next_due += dt_sensor;
            std::thread::sleep(next_due.saturating_duration_since(Instant::now()));
        }

        // One sensor period of plant steps with the command held — except while PX4 boots:
        // until its first actuator message the vehicle rests on the ground with its rotors
        // stopped, where nothing changes, so the plant (and its noise and gusts) stands still
        // and only PX4's clock advances. What follows is then the same whenever PX4 got
        // there.
        let booting = first_actuator_s.is_none() && cmd.is_none() && side.plant().on_ground();
        let rotor_cmd = cmd.map_or(Vector4::zeros(), |a| {
            a.rotor_commands(hil.rotor_idle_rad_s, omega_max)
        });
        let step_t0 = Instant::now();
        if booting {
            boot_us += dt_sensor_us;
        }
        for _ in 0..if booting { 0 } else { substeps } {
            let p = side.step_rotors(k, &rotor_cmd);
            k += 1;
            if let Some((f, judge)) = flight
                .as_mut()
                .filter(|f| f.ended_at_s.is_none())
                .and_then(|f| f.judge.take().map(|j| (f, j)))
            {
                let mut judge = judge;
                let kf = k - 1 - f.k0;
                let (thrust, _) = side.plant().rotor_wrench();
                let rates = offboard.as_ref().map_or(Vector3::zeros(), |o| o.rates_sp);
                if kf.is_multiple_of(att_every) {
                    judge.record_command(kf, thrust, &rates);
                }
                let alive = f.lost || judge.step(kf, &p, thrust, &rates);
                f.judge = Some(judge);
                if !alive {
                    f.lost = true;
                    tracing::warn!(
                        "the judge scores the flight lost at t = {:.2} s (error beyond {} m or a crash)",
                        kf as f64 * t_dt,
                        flight::judge::DIVERGED_M
                    );
                }
            }
            if let Some(p) = ports.as_mut() {
                if k.is_multiple_of(monitor_every) {
                    let x = side.truth();
                    let _ = p
                        .monitor
                        .send(state_to_msg(&x, (k as f64 * t_dt * 1e9) as u64, k));
                }
            }
        }
        counters.steps = k;
        n_sensor += 1;
        let t_us = boot_us + (k as f64 * t_dt * 1e6).round() as u64;
        let now = Duration::from_micros(t_us);

        // What PX4 senses at the new instant.
        if let Some(c) = client.as_mut() {
            let (imu, sensors) = if booting {
                (&mut boot_imu, &mut boot_sensors)
            } else {
                (&mut imu, &mut sensors)
            };
            let s = imu.sample(k as f64 * t_dt, side.plant());
            let plant = side.plant();
            let st = plant.state();
            let truth = Truth {
                p: st.p,
                v: st.v,
                q: st.q,
                w: st.w,
                accel: s.accel,
                gyro: s.gyro,
                specific_force: plant.specific_force_body(),
                airspeed: (st.v - side.wind()).norm(),
            };
            if lockstep && !booting {
                let at = Instant::now();
                if let Some(l) = last_send.replace(at) {
                    periods.push((at - l).as_secs_f64() * 1e6);
                }
            }
            let mut d = (!booting).then_some(&mut digest);
            let mut r = c.send(&mut raw, &sensors.sensor(t_us, &truth), d.as_deref_mut());
            counters.sensors_sent += 1;
            if !booting {
                digested += 1;
            }
            if r.is_ok() && n_sensor.is_multiple_of(gps_every) {
                r = c.send(&mut raw, &sensors.gps(t_us, &truth), d.as_deref_mut());
                counters.gps_sent += 1;
            }
            if r.is_ok() && n_sensor.is_multiple_of(state_every) {
                r = c.send(&mut raw, &sensors.state(t_us, &truth), d);
            }
            if r.is_ok() && n_sensor.is_multiple_of(hb_every) {
                r = c.send(&mut raw, &heartbeat(), None);
            }
            // A peer that hung up with actuator messages still queued: they are flown (and
            // their sensors digested, the writes failing or not) before the drop.
            let peer_gone = drop_after.is_some();
            if peer_gone && !queued.is_empty() {
                // Not yet: the queue drains first.
            } else if let Some(why) = drop_after.take() {
                counters.clients_dropped += 1;
                last_refusal = format!("PX4 link dropped at t = {:.2} s: {why}", now.as_secs_f64());
                tracing::warn!(
                    "PX4 link dropped at t = {:.2} s: {why}; the rotors stop, the next connection is served",
                    now.as_secs_f64()
                );
                client = None;
                last_send = None;
                cmd = None;
                queued.clear();
                waiting_since = Instant::now();
            } else if let (Err(e), false) = (r, peer_gone) {
                counters.clients_dropped += 1;
                tracing::warn!(
                    "PX4 link dropped at t = {:.2} s: sending: {e}",
                    now.as_secs_f64()
                );
                client = None;
                last_send = None;
                cmd = None;
                queued.clear();
                waiting_since = Instant::now();
            }
        }
        if first_actuator_s.is_some() {
            stepped_wall += step_t0.elapsed();
        }

        // The offboard link, on simulated time (PX4's clock in lockstep).
        if let Some(o) = offboard.as_mut() {
            while let Ok(m) = o.incoming.try_recv() {
                if let MavMessage::ATTITUDE_TARGET(a) = &m.msg {
                    o.rates_sp = Vector3::new(
                        a.body_roll_rate as f64,
                        a.body_pitch_rate as f64,
                        a.body_yaw_rate as f64,
                    );
                }
                o.bridge.on_message(
                    now,
                    m.system_id,
                    m.component_id,
                    m.version,
                    &m.msg,
                    &mut o.events,
                );
            }
            let truth = side.truth();
            if o.bridge.phase != Phase::Flying && o.bridge.phase != Phase::Ended {
                o.bridge.hold = truth.p - o.offset.unwrap_or(Vector3::zeros());
                o.bridge.hold.z = o.bridge.hold.z.min(0.0);
            }
            o.bridge.tick(now, &mut o.events);
            let mut events = std::mem::take(&mut o.events);
            for e in events.drain(..) {
                match e {
                    Event::Send(m) => o.send(&m),
                    Event::Estimate { state, .. } => {
                        if flight.is_none() {
                            let d = truth.p - state.p;
                            o.offset = Some(match o.offset {
                                Some(off) => off + (d - off) * 0.1,
                                None => d,
                            });
                        }
                    }
                    Event::FlightStarted => {
                        tracing::info!(
                            "PX4 armed in offboard at t = {:.2} s: climbing to the trajectory's start (PX4's local origin at {:?} m NED of home)",
                            now.as_secs_f64(),
                            o.offset.map(|v| [v.x, v.y, v.z])
                        );
                        // PX4's attitude target for the effort and chattering figures.
                        o.bridge.request(Request::Interval {
                            id: 83,
                            hz: sc.rates.attitude_hz.min(250) as f64,
                        });
                        flight = Some(Flight {
                            armed_at_s: now.as_secs_f64(),
                            settled_since: None,
                            judge: None,
                            segment: Segment::initial(sc),
                            k0: k,
                            ended_at_s: None,
                            lost: false,
                        });
                    }
                    Event::HandedOver(why) => tracing::warn!("{why}"),
                    Event::FlightEnded => {
                        // PX4 disarmed (the bridge's own duration is a backstop only).
                        if let Some(f) = flight.as_mut() {
                            if f.ended_at_s.is_none() {
                                f.ended_at_s = Some(now.as_secs_f64());
                                tracing::warn!(
                                    "PX4 ended the flight at t = {:.2} s before its {} s were judged",
                                    now.as_secs_f64(),
                                    sc.duration_s
                                );
                            }
                        }
                    }
                    Event::Info(s) => tracing::info!("{s}"),
                    Event::Warn(s) => tracing::warn!("{s}"),
                    Event::Accepted(r) => tracing::info!("PX4 accepted {r}"),
                    Event::Refused { reason, .. } => tracing::warn!("{reason}"),
                }
            }
            o.events = events;
            if let Some(f) = flight.as_mut().filter(|f| f.ended_at_s.is_none()) {
                let t_now = now.as_secs_f64();
                if f.judge.is_none() {
                    // To the trajectory's start, and settle there.
                    let r0 = sc.trajectory.sample(0.0);
                    let band = flight::metrics::ST_BAND * sc.trajectory.characteristic_length_m();
                    let near = (truth.p - r0.p).norm() < band && truth.v.norm() < band;
                    f.settled_since = if near {
                        f.settled_since.or(Some(t_now))
                    } else {
                        None
                    };
                    let settled = f.settled_since.is_some_and(|t| t_now - t >= SETTLE_HOLD_S);
                    let late = t_now - f.armed_at_s > CLIMB_MAX_S;
                    if settled || late {
                        if late && !settled {
                            tracing::warn!(
                                "PX4 did not settle within {band:.2} m of the trajectory's start in {CLIMB_MAX_S} s: judged from where it is"
                            );
                        }
                        tracing::info!(
                            "at the trajectory's start at t = {t_now:.2} s ({:.1} s after arming): the judged {} s begin",
                            t_now - f.armed_at_s,
                            sc.duration_s
                        );
                        f.judge = Some(Judge::new(sc, None, truth.p));
                        f.k0 = k;
                    }
                }
                let r = if f.judge.is_some() {
                    let t = (k - f.k0) as f64 * t_dt;
                    if t >= sc.duration_s {
                        f.ended_at_s = Some(t_now);
                        completed = !f.lost;
                        o.bridge.request(Request::Land);
                        tracing::info!(
                            "the flight's {} s are over: PX4 is asked to land",
                            sc.duration_s
                        );
                    }
                    f.segment.sample(t)
                } else {
                    sc.trajectory.sample(0.0)
                };
                let off = o.offset.unwrap_or(Vector3::zeros());
                let (v, a) = if f.judge.is_some() {
                    (r.v, r.a)
                } else {
                    (Vector3::zeros(), Vector3::zeros())
                };
                if f.ended_at_s.is_none() {
                    if let Some(m) = o.bridge.on_position(now, &(r.p - off), &v, &a) {
                        o.send(&m);
                    }
                }
            }
            if let Some(p) = ports.as_mut() {
                if o.last_status
                    .is_none_or(|t| now.saturating_sub(t) >= Duration::from_millis(100))
                {
                    o.last_status = Some(now);
                    o.status_seq += 1;
                    let c: Counters = *o.shared.counters.lock().unwrap_or_else(|e| e.into_inner());
                    let _ = p
                        .link
                        .send(link_status(&o.bridge, &c, &o.shared, now, o.status_seq));
                }
            }
            // Landed and disarmed after the end, or PX4 never landing: the run is over.
            if let Some(end) = flight.as_ref().and_then(|f| f.ended_at_s) {
                let disarmed = o.bridge.px4.is_some_and(|p| !p.armed);
                if disarmed || now.as_secs_f64() - end > LANDING_S {
                    break 'run;
                }
            }
            if o.bridge.phase == Phase::Ended && flight.is_none() {
                break 'run;
            }
        } else if let Some(t1) = first_actuator_s {
            if now.as_secs_f64() - t1 >= sc.duration_s {
                completed = true;
                break 'run;
            }
        }

        if let Some(p) = ports.as_mut() {
            p.health.rejected = counters.actuators_refused;
            if !last_refusal.is_empty() {
                p.health.last_refusal = shared_types::put_text(&last_refusal);
                last_refusal.clear();
            }
            p.health.stats.tick();
            p.health.maybe_publish()?;
        }
    }

    if let Some(p) = ports.as_mut() {
        let _ = p.health.publish_final();
    }
    let wall = wall0.elapsed().as_secs_f64();
    let speed = if wall > 0.0 && first_actuator_s.is_some() {
        (k as f64 * t_dt - first_actuator_s.unwrap_or(0.0)) / wall
    } else {
        0.0
    };
    tracing::info!(
        "simulated {:.2} s ({} plant steps, {:.2}× real time since PX4's first actuator message; the plant's own share {:.1} µs per sensor period); HIL: {} connection(s), {} HIL_SENSOR, {} HIL_GPS, {} actuator messages flown, {} refused, {} second client(s) refused, {} dropped",
        k as f64 * t_dt,
        k,
        speed,
        if n_sensor > 0 { stepped_wall.as_secs_f64() * 1e6 / n_sensor as f64 } else { 0.0 },
        counters.connections,
        counters.sensors_sent,
        counters.gps_sent,
        counters.actuators_ok,
        counters.actuators_refused,
        counters.second_clients_refused,
        counters.clients_dropped
    );
    tracing::info!(
        "sensor stream digest {:016x} over {digested} HIL_SENSOR since the plant first stepped",
        digest.finish()
    );
    let sensor_jitter_us = if lockstep {
        None
    } else {
        Percentiles::of(&mut jitter)
    };
    if let Some(j) = &sensor_jitter_us {
        tracing::info!(
            "HIL_SENSOR lateness against its schedule: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
            j.p50,
            j.p99,
            j.max
        );
    }
    let outcome = flight.and_then(|f| f.judge.map(|j| (j, f.lost))).map(|(judge, lost)| {
        let (result, _) = judge.finish();
        let m = &result.metrics;
        tracing::info!(
            "PX4's flight, judged: MAE x/y/z {:.3}/{:.3}/{:.3} m, IAE {:.2}/{:.2}/{:.2} m s, max {:.3}/{:.3}/{:.3} m, rate-setpoint chatter {:.3} rad/s{}",
            m.x.mae, m.y.mae, m.z.mae, m.x.iae, m.y.iae, m.z.iae, m.x.max, m.y.max, m.z.max,
            result.effort.chatter_rad_s,
            if lost { ", LOST" } else { "" }
        );
        FlightOutcome {
            result,
            completed: completed && !lost,
            wall_s: wall,
            realtime_factor: speed,
            end_to_end_us: None,
            faults: None,
        }
    });
    let lockstep_period_us = Percentiles::of(&mut periods);
    if let Some(p) = &lockstep_period_us {
        tracing::info!(
            "lockstep period (HIL_SENSOR to HIL_SENSOR, wall): p50 {:.0} µs, p99 {:.0} µs",
            p.p50,
            p.p99
        );
    }
    Ok(SimOutcome {
        outcome,
        speed,
        sensor_jitter_us,
        lockstep_period_us,
        counters,
    })
}

/// The process in a deployment (`quadstack up`).
pub fn run(d: &runtime::deployment::Deployment, args: &runtime::Args) -> Result<()> {
    let mut hil = d
        .hil
        .clone()
        .context("the deployment has no [hil] section")?;
    // PX4 SITL started here when the deployment names no binary but the environment does
    // (as for `compare --px4`).
    if hil.px4.is_none() {
        if let Some(p) = std::env::var_os(PX4_ENV) {
            let binary = PathBuf::from(p);
            if !binary.is_file() {
                anyhow::bail!("{PX4_ENV}={}: no such file", binary.display());
            }
            hil.px4 = Some(Px4Launch {
                binary,
                airframe: runtime::hil::PX4_HIL_AIRFRAME,
            });
        }
    }
    if hil.px4.is_none() {
        tracing::info!(
            "waiting for PX4 on tcp {} (start it: PX4_SYS_AUTOSTART={} px4 -d; or set {PX4_ENV})",
            hil.listen,
            runtime::hil::PX4_HIL_AIRFRAME
        );
    }
    let bus = runtime::bus(args, Process::Px4Sim)?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        tracing::info!("removed the stale resources of {removed} dead node(s)");
    }
    let mut monitor = bus.outbox::<VehicleState>(Topic::Monitor)?;
    let link = bus.outbox::<LinkStatus>(Topic::LinkStatus)?;
    runtime::await_consumers(d, &mut monitor)?;
    let lockstep = d.mode == runtime::deployment::Mode::Lockstep;
    // A period beyond two sensor periods is a miss in real time; in lockstep PX4 paces.
    let deadline_us = if lockstep {
        hil.client_timeout_s * 1e6
    } else {
        2e6 / hil.sensor_hz
    };
    let health = runtime::HealthReporter::new(&bus, Process::Px4Sim, d.mode, deadline_us)?;
    let workdir = std::env::temp_dir().join(format!("quadstack-px4-{}", args.instance));
    let out = simulate(
        &d.scenario,
        &hil,
        lockstep,
        Some(Ports {
            monitor,
            link,
            health,
        }),
        Some(&workdir),
    )?;
    write_result(args.result.as_deref(), out.outcome.as_ref())
}

/// Write the flight outcome (the supervisor's and compare's format).
pub fn write_result(path: Option<&Path>, outcome: Option<&FlightOutcome>) -> Result<()> {
    if let (Some(path), Some(o)) = (path, outcome) {
        let bytes = shared_types::wire::encode(o)?;
        std::fs::write(path, bytes)
            .with_context(|| format!("{}: cannot write the flight outcome", path.display()))?;
    }
    Ok(())
}
