//! The `px4_sim` process: the built-in plant as PX4's simulator. PX4 (SITL, or a board in HIL
//! mode) connects on TCP 4560 as to Gazebo and flies the thesis's plant with its own
//! estimator and controllers; an optional offboard link (PX4 SITL's UDP 14540) flies the
//! flight's trajectory as position setpoints, and the same judge as every other plant side
//! scores PX4's tracking — a `PX4` row beside the thesis's laws.
//!
//! One thread runs the loop; the offboard link's frames come from px4_link's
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
use std::net::{SocketAddr, TcpStream};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flight::judge::{FlightOutcome, Judge, Percentiles, Segment};
use flight::scenario::Scenario;
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use nalgebra::Vector3;
use runtime::hil::Px4Launch;
use shared_types::{LinkStatus, Process, Topic, VehicleState};

use crate::hil::Actuators;
use px4_link::bridge::{Bridge, Event, Request, Stream};
use px4_link::frame::{self, Parser};
use px4_link::receiver::{spawn_receiver, Doorbell, Incoming, Shared};
use px4_link::transport;

/// The simulator's MAVLink ids on the HIL link (Gazebo's mavlink_interface uses system 1,
/// component 51 for its own messages; PX4 does not check them).
mod chain;
mod server;
pub mod sih;
pub use chain::{chain_scenario, ChainGains, Interface, LawChain, LoopSource, CHAIN_ATTITUDE_HZ};
pub use server::simulate;

/// quadstack's laws fly PX4 over the offboard link (body rates and thrust from PX4's estimate,
/// [`LawChain`]) instead of PX4's position controller flying position setpoints.
#[derive(Debug, Clone)]
pub struct OffboardLaws {
    /// The chain's scenario: its law and gains, inner-loop gains and loop rates (the flight's
    /// trajectory, duration and plant are the simulated scenario's).
    pub chain: Box<Scenario>,
    /// Record the chain's `/state` and `/rate_thrust_sp` here (MCAP; `quadstack px4 identify`).
    pub record: Option<PathBuf>,
    /// An identification manoeuvre on the roll and pitch rate setpoints of this amplitude
    /// [rad/s] ([`LawChain`]).
    pub excite_rad_s: Option<f64>,
    pub interface: Interface,
}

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
        Self::spawn(l, workdir, false)
    }

    /// PX4 on its own simulator, SIH (airframe [`sih::SIH_AIRFRAME`]).
    pub fn start_sih(binary: &Path, workdir: &Path) -> Result<Self> {
        let l = Px4Launch {
            binary: binary.to_path_buf(),
            airframe: sih::SIH_AIRFRAME,
        };
        Self::spawn(&l, workdir, true)
    }

    fn spawn(l: &Px4Launch, workdir: &Path, sih: bool) -> Result<Self> {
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
            .env_remove("PX4_SIM_MODEL");
        if sih {
            cmd.env("PX4_SIMULATOR", "sihsim")
                .env("PX4_SIM_MODEL", "sihsim_quadx");
        }
        cmd.stdin(Stdio::null())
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
    incoming: std::sync::mpsc::Receiver<Incoming>,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    raw: MAVLinkV2MessageRaw,
    /// Our system and component id on the link (the config's).
    ids: (u8, u8),
    /// quadstack's laws flying PX4 (body rates and thrust); `None`: PX4's own position
    /// controller flies position setpoints.
    laws: Option<LawChain>,
    /// PX4's newest estimate (the plant's frame) not yet answered by the laws.
    latest: Option<vehicle::State>,
    /// Lockstep with the laws: steps the plant waited for PX4's due estimate, and waits given
    /// up (server::PACE_WAIT).
    pace_waits: u64,
    pace_gave_up: u64,
    seq: u8,
    events: Vec<Event>,
    /// truth − PX4's local position, averaged on the ground before the flight (PX4's local
    /// origin is where its estimator started; the plant's is home).
    offset: Option<Vector3<f64>>,
    /// PX4's attitude target (body rates setpoint, normalised thrust), for effort/chattering.
    rates_sp: Vector3<f64>,
    status_seq: u64,
    last_status: Option<Duration>,
    /// A flight's judged part starts at the latest this long after arming [s].
    climb_max_s: f64,
}

impl Offboard {
    fn open(
        cfg: &runtime::deployment::Mavlink,
        hover_n: f64,
        duration_s: f64,
        laws: Option<&OffboardLaws>,
    ) -> Result<Self> {
        let (rx, tx) = transport::open(&cfg.connection)?;
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared::default());
        let bell = Arc::new(Doorbell::new()?);
        let (incoming, thread) = spawn_receiver(rx, None, stop.clone(), shared.clone(), bell)?;
        let mut bridge = Bridge::new(cfg.clone(), hover_n, Duration::from_secs_f64(duration_s));
        let laws = match laws {
            Some(l) => {
                bridge = bridge.with_inner_loop_hz(l.chain.rates.attitude_hz as f64);
                tracing::info!(
                    "offboard link {:?}: quadstack's laws fly PX4 ({:?} interface)",
                    cfg.connection,
                    l.interface
                );
                Some(LawChain::new(
                    &l.chain,
                    l.record.as_deref(),
                    l.excite_rad_s,
                    l.interface,
                )?)
            }
            None => {
                bridge.stream = Stream::Position;
                tracing::info!(
                    "offboard link {:?}: PX4's own controllers fly the trajectory from position setpoints at {} Hz",
                    cfg.connection,
                    cfg.setpoint_hz
                );
                None
            }
        };
        Ok(Self {
            bridge,
            ids: (cfg.system_id, cfg.component_id),
            laws,
            latest: None,
            pace_waits: 0,
            pace_gave_up: 0,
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
            climb_max_s: CLIMB_MAX_S,
        })
    }

    /// One of PX4's messages at `now`: PX4's attitude target kept (for effort and chattering),
    /// the message through the bridge.
    fn take(&mut self, now: Duration, m: &Incoming) {
        if let MavMessage::ATTITUDE_TARGET(a) = &m.msg {
            self.rates_sp = Vector3::new(
                a.body_roll_rate as f64,
                a.body_pitch_rate as f64,
                a.body_yaw_rate as f64,
            );
        }
        self.bridge.on_message(
            now,
            m.system_id,
            m.component_id,
            m.version,
            &m.msg,
            &mut self.events,
        );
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
    /// PX4 ended the flight before its judged seconds were flown: how.
    early: Option<String>,
    lost: bool,
    /// The judged part starts anyway this long after arming [s] ([`CLIMB_MAX_S`]).
    climb_max_s: f64,
}

/// Settled at the trajectory's start: within the judge's own settling band (5% of the
/// trajectory's characteristic length, [`flight::metrics::ST_BAND`]) and slower than that
/// band per second ...
/// ... for this long [s]; the judged part starts anyway after [`CLIMB_MAX_S`].
const SETTLE_HOLD_S: f64 = 2.0;
const CLIMB_MAX_S: f64 = 30.0;

/// One event of the offboard bridge at `now` (plant step `k`, the plant's `truth`).
fn on_offboard_event(
    e: Event,
    o: &mut Offboard,
    flight: &mut Option<Flight>,
    sc: &Scenario,
    k: u64,
    now: Duration,
    truth: &vehicle::State,
) {
    match e {
        Event::Send(m) => o.send(&m),
        Event::Estimate { state, .. } => {
            if flight.is_none() {
                let d = truth.p - state.p;
                o.offset = Some(match o.offset {
                    Some(off) => off + (d - off) * 0.1,
                    None => d,
                });
            } else if o.laws.is_some() {
                // The laws fly PX4's estimate in the plant's frame (home), where the
                // reference is: PX4's local position plus its origin's offset; the newest of
                // those that came together is answered ([`fly_laws`]).
                let mut x = state;
                x.p += o.offset.unwrap_or(Vector3::zeros());
                o.latest = Some(x);
            }
        }
        Event::FlightStarted => {
            tracing::info!(
                "PX4 armed in offboard at t = {:.2} s: climbing to the trajectory's start ({})",
                now.as_secs_f64(),
                match o.offset {
                    Some(v) => format!(
                        "PX4's local origin at [{:.3}, {:.3}, {:.3}] m NED of home",
                        v.x, v.y, v.z
                    ),
                    None => "in PX4's local frame".to_string(),
                }
            );
            if let Some(c) = o.laws.as_mut() {
                c.start(now);
            }
            if o.laws
                .as_ref()
                .is_none_or(|c| c.interface == Interface::Attitude)
            {
                // PX4's attitude target for the effort and chattering figures: the rates
                // PX4's own attitude loop sets.
                o.bridge.request(Request::Interval {
                    id: 83,
                    hz: sc.rates.attitude_hz.min(250) as f64,
                });
            }
            *flight = Some(Flight {
                armed_at_s: now.as_secs_f64(),
                settled_since: None,
                judge: None,
                segment: Segment::initial(sc),
                k0: k,
                ended_at_s: None,
                early: None,
                lost: false,
                climb_max_s: o.climb_max_s,
            });
        }
        // After the judged part PX4 leaving offboard is the landing asked for.
        Event::HandedOver(why) if flight.as_ref().is_some_and(|f| f.ended_at_s.is_some()) => {
            tracing::info!("{why}")
        }
        Event::HandedOver(why) => tracing::warn!("{why}"),
        Event::FlightEnded { early } => {
            // PX4 disarmed (the bridge's own duration is a backstop only).
            if let Some(f) = flight.as_mut() {
                if f.ended_at_s.is_none() {
                    f.ended_at_s = Some(now.as_secs_f64());
                    let why = format!(
                        "PX4 ended the flight at t = {:.2} s before its {} s were judged",
                        now.as_secs_f64(),
                        sc.duration_s
                    );
                    tracing::warn!("{why}");
                    f.early = Some(match early {
                        Some(e) => format!("{why}: {e}"),
                        None => why,
                    });
                }
            }
        }
        Event::Info(s) => tracing::info!("{s}"),
        Event::Warn(s) => tracing::warn!("{s}"),
        Event::Accepted(r) => tracing::info!("PX4 accepted {r}"),
        Event::Refused { reason, .. } => tracing::warn!("{reason}"),
    }
}

/// The laws' answer to PX4's newest estimate at `now` (plant steps of PX4's lockstep clock):
/// the chain's setpoint through the bridge's rules to PX4, recorded when it went. They fly on
/// after the judged part until PX4 takes over for the landing (a silent chain before that is a
/// hand-over, as on the MAVLink bridge).
fn fly_laws(o: &mut Offboard, flight: &mut Option<Flight>, now: Duration) {
    let Some(x) = o.latest.take() else {
        return;
    };
    let Some((sp, q)) = o.laws.as_mut().and_then(|c| c.on_estimate(now, &x)) else {
        return;
    };
    if q.is_none() {
        // PX4 flies these rates (on the attitude interface its own attitude loop's come back
        // in ATTITUDE_TARGET, as for its own controllers).
        o.rates_sp = Vector3::from(sp.rates_frd_rad_s);
    }
    let mut ev = Vec::new();
    if let Some(m) = o.bridge.on_setpoint_as(now, &sp, q.as_ref(), &mut ev) {
        o.send(&m);
        if let Some(c) = o.laws.as_mut() {
            c.record(&x, &sp);
        }
    }
    for e in ev {
        match e {
            // The chain could not fly PX4 (the bridge's rules): the judged flight ends here.
            Event::HandedOver(why) => match flight.as_mut().filter(|f| f.ended_at_s.is_none()) {
                Some(f) => {
                    tracing::warn!("{why}");
                    f.ended_at_s = Some(now.as_secs_f64());
                    f.early = Some(why);
                }
                // After the judged part: the landing asked for.
                None => tracing::info!("{why}"),
            },
            Event::Send(m) => o.send(&m),
            other => tracing::debug!("{other:?}"),
        }
    }
}

impl Flight {
    /// To the trajectory's start, and settle there: the judged part starts (plant step `k`)
    /// once settled, or after [`CLIMB_MAX_S`] from where the vehicle is.
    fn start_when_settled(&mut self, sc: &Scenario, truth: &vehicle::State, t_now: f64, k: u64) {
        let r0 = sc.trajectory.sample(0.0);
        let band = flight::metrics::ST_BAND * sc.trajectory.characteristic_length_m();
        let near = (truth.p - r0.p).norm() < band && truth.v.norm() < band;
        self.settled_since = if near {
            self.settled_since.or(Some(t_now))
        } else {
            None
        };
        let settled = self
            .settled_since
            .is_some_and(|t| t_now - t >= SETTLE_HOLD_S);
        let late = t_now - self.armed_at_s > self.climb_max_s;
        if settled || late {
            if late && !settled {
                tracing::warn!(
                    "PX4 did not settle within {band:.2} m of the trajectory's start in {} s: judged from where it is",
                    self.climb_max_s
                );
            }
            tracing::info!(
                "at the trajectory's start at t = {t_now:.2} s ({:.1} s after arming): the judged {} s begin",
                t_now - self.armed_at_s,
                sc.duration_s
            );
            self.judge = Some(Judge::new(sc, None, truth.p));
            self.k0 = k;
        }
    }
}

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
        None,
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
