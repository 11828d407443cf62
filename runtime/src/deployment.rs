//! A deployment: which processes run, in which mode, flying which scenario
//! (`quadstack up --deployment FILE`).
//!
//! ```toml
//! name = "sim-lockstep"
//! mode = "lockstep"            # lockstep | realtime
//! processes = ["hil_bridge", "estimator", "position_control", "attitude_control"]
//! restart = { policy = "on-failure", max_restarts = 3 }
//! poll_us = 100                # lockstep: poll this long for an input before blocking
//! transport = "iceoryx2"       # or "udp", "zenoh": what carries the control chain
//! # due_poll = { lead_us = 20, window_us = 100 }   # realtime, iceoryx2: poll near due time
//! # keep_awake = [1]           # realtime: keep these CPUs from idling (see Deployment)
//! [scheduling]                 # optional, Linux: CPU affinity and SCHED_FIFO priority
//! hil_bridge = { cpus = [1], fifo_priority = 40 }   # fifo_priority: realtime only
//! [ground_link]                # if processes has "ground_link" (services/ground_link)
//! listen = "tcp/127.0.0.1:7447"   # the Zenoh endpoint (default: loopback only)
//! connect = ["tcp/10.0.0.1:7447"]  # routers of a fleet (default: none)
//! vehicle_id = "sim-lockstep"  # key space quadstack/<vehicle_id>/... (default: the name)
//! telemetry_hz = 50.0
//! encoding = "wire"            # or "json"
//! zenoh_config = "../zenoh/ground-link-acl.json5"   # access control (optional)
//! usrpwd_dictionary = "/etc/quadstack/users.txt"    # user:password lines (optional)
//! tls_certificate = "cert.pem"   # with listen = "tls/HOST:PORT" (and tls_private_key)
//! geofence = { radius_m = 50.0, min_altitude_m = 0.3, max_altitude_m = 30.0, max_speed_m_s = 5.0, max_accel_m_s2 = 5.0 }
//! [recorder]                   # if processes has "recorder" (or `up --record FILE`)
//! path = "flight.mcap"         # the MCAP file (relative to this file)
//! [flight]                     # a scenario, in the scenario file format
//! law = "PID"
//! estimator = "truth"          # or "complementary" (the flight's estimator)
//! trajectory = { kind = "circular" }
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use flight::config::{self, ConfigError};
use flight::scenario::Scenario;

use crate::mavlink::{mavlink_of, MavlinkFile};
pub use crate::mavlink::{AtEnd, EstimateSource, Mavlink, MavlinkAddress, OnFailsafe};
use shared_types::{Graph, Process, Topic};

/// How the loops are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The plant advances only when the command for its step has arrived: deterministic, as
    /// fast as the machine allows.
    Lockstep,
    /// The plant paces itself on the monotonic clock; the loops run at their rates.
    Realtime,
}

/// What carries the samples between the processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// iceoryx2 shared memory, woken by its event service.
    #[default]
    Iceoryx2,
    /// UDP on loopback (for comparison only).
    Udp,
    /// Zenoh 1.x, peer mode over TCP on loopback (for comparison only): the processes are then
    /// `zenoh_transport`'s `zenoh_node`, the only binary that links zenoh.
    Zenoh,
}

/// `transport = "zenoh"`: the environment variable with a process's listening port, set by
/// `quadstack up`, read by zenoh_transport's `zenoh_node`.
pub const ZENOH_LISTEN_ENV: &str = "QUADSTACK_ZENOH_LISTEN";
/// `transport = "zenoh"`: the ports (comma-separated) of the processes started before it.
pub const ZENOH_CONNECT_ENV: &str = "QUADSTACK_ZENOH_CONNECT";

impl Transport {
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
            Transport::Zenoh => "zenoh",
        }
    }
}

/// When the supervisor restarts a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Restart {
    pub policy: RestartPolicy,
    #[serde(default = "three")]
    pub max_restarts: u32,
}
fn three() -> u32 {
    3
}
impl Default for Restart {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::OnFailure,
            max_restarts: 3,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeploymentFile {
    #[serde(default)]
    name: Option<String>,
    mode: Mode,
    processes: Vec<String>,
    #[serde(default)]
    restart: Restart,
    #[serde(default = "d_poll")]
    poll_us: u64,
    #[serde(default)]
    transport: Transport,
    #[serde(default)]
    due_poll: Option<DuePollFile>,
    #[serde(default)]
    scheduling: BTreeMap<String, SchedFile>,
    #[serde(default)]
    keep_awake: Vec<i64>,
    #[serde(default)]
    ground_link: GroundLinkFile,
    #[serde(default)]
    mavlink: Option<MavlinkFile>,
    #[serde(default)]
    hil: Option<crate::hil::HilFile>,
    #[serde(default)]
    recorder: Option<RecorderFile>,
    /// Faults injected in flight, besides the flight's own `[[flight.faults]]`.
    #[serde(default)]
    faults: Vec<toml::Table>,
    flight: toml::Table,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct GroundLinkFile {
    #[serde(default)]
    listen: Option<String>,
    #[serde(default)]
    connect: Vec<String>,
    #[serde(default)]
    vehicle_id: Option<String>,
    #[serde(default)]
    telemetry_hz: Option<f64>,
    #[serde(default)]
    encoding: Option<Encoding>,
    #[serde(default)]
    geofence: Option<Geofence>,
    #[serde(default)]
    zenoh_config: Option<String>,
    #[serde(default)]
    usrpwd_dictionary: Option<String>,
    #[serde(default)]
    tls_certificate: Option<String>,
    #[serde(default)]
    tls_private_key: Option<String>,
}

/// Where and how fast a ground station may send the vehicle (`[ground_link] geofence`): a
/// cylinder about the origin (home), and limits on the reference's speed and acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geofence {
    #[serde(default = "d_fence_radius")]
    pub radius_m: f64,
    #[serde(default = "d_fence_min")]
    pub min_altitude_m: f64,
    #[serde(default = "d_fence_max")]
    pub max_altitude_m: f64,
    #[serde(default = "d_fence_speed")]
    pub max_speed_m_s: f64,
    #[serde(default = "d_fence_accel")]
    pub max_accel_m_s2: f64,
}
fn d_fence_radius() -> f64 {
    50.0
}
fn d_fence_min() -> f64 {
    0.3
}
fn d_fence_max() -> f64 {
    30.0
}
fn d_fence_speed() -> f64 {
    5.0
}
fn d_fence_accel() -> f64 {
    5.0
}
impl Default for Geofence {
    fn default() -> Self {
        Self {
            radius_m: d_fence_radius(),
            min_altitude_m: d_fence_min(),
            max_altitude_m: d_fence_max(),
            max_speed_m_s: d_fence_speed(),
            max_accel_m_s2: d_fence_accel(),
        }
    }
}

/// How ground_link encodes telemetry (the sample's Zenoh encoding says which).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Encoding {
    /// The stack's wire codec (shared_types::wire), `application/octet-stream`.
    #[default]
    Wire,
    /// JSON, `application/json`.
    Json,
}

/// `[ground_link]`: where the ground link listens and who it says it is.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundLink {
    /// The Zenoh endpoint it listens on (default `tcp/127.0.0.1:7447`: loopback only).
    pub listen: String,
    /// Routers it connects to (a fleet: every vehicle's ground link reaches the ground
    /// stations through them); empty by default.
    pub connect: Vec<String>,
    /// The vehicle's id in the key space `quadstack/<vehicle_id>/...` (default: the name).
    pub vehicle_id: String,
    /// `telemetry/state` and `telemetry/tracking` rate [Hz] (default 50).
    pub telemetry_hz: f64,
    pub encoding: Encoding,
    pub geofence: Geofence,
    /// A Zenoh configuration file (JSON5) the session starts from — the access control
    /// (`configs/zenoh/ground-link-acl.json5`); mode, endpoints and scouting are the
    /// deployment's. Resolved against the deployment file.
    pub zenoh_config: Option<std::path::PathBuf>,
    /// The user/password dictionary (`user:password` lines) clients must authenticate with.
    pub usrpwd_dictionary: Option<std::path::PathBuf>,
    /// A `tls/...` listener's certificate chain and private key (PEM).
    pub tls: Option<(std::path::PathBuf, std::path::PathBuf)>,
}

/// The ground link's default endpoint: loopback only, so nothing is reachable from outside
/// unless the deployment says so.
pub const GROUND_LINK_LISTEN: &str = "tcp/127.0.0.1:7447";

fn key_chunk_ok(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// `[scheduling]` entries as written (wide integers, so a bad value is refused by the range
/// checks below, naming the field, rather than by the parser).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SchedFile {
    #[serde(default)]
    cpus: Vec<i64>,
    #[serde(default)]
    fifo_priority: Option<i64>,
}

/// How the operating system schedules one process (Linux), applied by the process itself
/// before it opens anything, so every thread it starts inherits it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Sched {
    /// CPU affinity: the process runs only on these CPUs (empty: wherever the OS likes).
    pub cpus: Vec<usize>,
    /// SCHED_FIFO with this priority, 1-99 (none: the default time-sharing policy). Needs
    /// root, CAP_SYS_NICE or an rtprio limit; real time only.
    pub fifo_priority: Option<u8>,
}

/// The largest CPU index an affinity can name (glibc's CPU_SETSIZE).
pub const MAX_CPU: usize = 1023;

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RecorderFile {
    path: String,
}

/// `[recorder]`: where the `recorder` process writes the flight's MCAP file.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorder {
    /// Resolved against the deployment file's folder.
    pub path: std::path::PathBuf,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct DuePollFile {
    lead_us: u64,
    window_us: u64,
}
fn d_poll() -> u64 {
    100
}

/// A validated deployment.
#[derive(Debug, Clone)]
pub struct Deployment {
    pub name: String,
    pub mode: Mode,
    /// What starts, from the process table; every needed topic has a producer among them.
    pub processes: Vec<Process>,
    pub restart: Restart,
    /// Lockstep: how long a consumer polls for its input before blocking on the event [µs].
    pub poll_us: u64,
    pub transport: Transport,
    /// Real time, iceoryx2: a consumer of a periodic input blocks until `lead` before the
    /// input is due, then polls for it until `window` after ([µs], [µs]); off by default
    /// (measured slower on the 2-core development VM, see the README).
    pub due_poll_us: Option<(u64, u64)>,
    /// Per process (by name): CPU affinity and real-time priority; absent = OS default.
    pub scheduling: BTreeMap<String, Sched>,
    /// Real time: CPUs kept from idling while the stack runs (`keep_awake = [1]`). An idle
    /// CPU drops into a C-state, and waking from a deep one takes tens to hundreds of µs on
    /// bare metal (a halted vCPU waits for its host); a loop that sleeps between periods pays
    /// it whenever its CPU had nothing else to do. The supervisor runs a spinner on each
    /// (SCHED_IDLE: every other task preempts it at once) and asks for zero CPU wake-up
    /// latency (`/dev/cpu_dma_latency`, where permitted) — cyclictest's practice. Costs the
    /// CPU's idle time (power, and a host's CPU on a VM); measured in the README.
    pub keep_awake: Vec<usize>,
    pub ground_link: GroundLink,
    /// `[mavlink]`, when the deployment runs `mavlink_bridge`.
    pub mavlink: Option<Mavlink>,
    /// `[hil]`, when the deployment runs `px4_sim` (the plant as PX4's simulator).
    pub hil: Option<crate::hil::Hil>,
    /// `[recorder]`, when the deployment runs `recorder`.
    pub recorder: Option<Recorder>,
    pub scenario: Scenario,
}

impl Deployment {
    /// The deployment's processes as the process table sees them.
    pub fn graph(&self) -> Graph {
        Graph {
            processes: self.processes.clone(),
            fusing: self.scenario.estimator != estimator::EstimatorKind::Truth,
        }
    }

    /// Load and validate; every error names the file and the field. Nothing is started here.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = config::read(path)?;
        Self::from_toml_str(&text, path)
    }

    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let d: DeploymentFile = config::parse(text, &file)?;
        let field = |f: &str, r: String| ConfigError::Field {
            file: file.clone(),
            field: f.to_string(),
            reason: r,
        };
        let processes = processes_of(&d, &field)?;
        check_polling(&d, &field)?;
        let scheduling = scheduling_of(&d, &field)?;
        let keep_awake = keep_awake_of(&d, &field)?;
        let mut scenario = scenario_of(&d, &processes, path, &field)?;
        let graph = graph_of(&d, &processes, &scenario, &field)?;
        let (mavlink, hil) = plant_sections(&d, &processes, &scenario, path, &field)?;
        let recorder = recorder_of(&d, &processes, path, &field)?;
        let name = name_of(&d, path, &field)?;
        let ground_link = ground_link_of(&d, &processes, &name, path, &field)?;
        add_faults(&d, &processes, &graph, &mut scenario, &field)?;
        Ok(Self {
            name,
            mode: d.mode,
            processes,
            restart: d.restart,
            poll_us: d.poll_us,
            transport: d.transport,
            due_poll_us: d.due_poll.map(|p| (p.lead_us, p.window_us)),
            scheduling,
            keep_awake,
            ground_link,
            mavlink,
            hil,
            recorder,
            scenario,
        })
    }
}

/// Where a deployment's errors are made: the field and the reason, with the file.
type Field<'a> = &'a dyn Fn(&str, String) -> ConfigError;

/// The process named `p` at field `f`, or an error listing the processes.
fn known(field: Field, f: String, p: &str) -> Result<Process, ConfigError> {
    Process::from_name(p).ok_or_else(|| {
        field(
            &f,
            format!(
                "unknown process `{p}` (expected one of {})",
                Process::names().collect::<Vec<_>>().join(", ")
            ),
        )
    })
}

/// `processes`: each known, none twice, exactly one plant side.
fn processes_of(d: &DeploymentFile, field: Field) -> Result<Vec<Process>, ConfigError> {
    let mut processes = Vec::with_capacity(d.processes.len());
    for (i, p) in d.processes.iter().enumerate() {
        let kind = known(field, format!("processes[{i}]"), p)?;
        if processes.contains(&kind) {
            return Err(field(
                &format!("processes[{i}]"),
                format!("`{p}` is listed twice"),
            ));
        }
        processes.push(kind);
    }
    let plant_sides: Vec<&str> = processes
        .iter()
        .filter(|p| p.kind().plant_side)
        .map(|p| p.name())
        .collect();
    if plant_sides.is_empty() {
        return Err(field(
                "processes",
                "no plant side: one of them must be the plant (hil_bridge; mavlink_bridge to fly a PX4; px4_sim to be PX4's simulator)".into(),
            ));
    }
    if plant_sides.len() > 1 {
        return Err(field(
            "processes",
            format!(
                "two plant sides ({}): a flight has one",
                plant_sides.join(" and ")
            ),
        ));
    }
    Ok(processes)
}

/// `poll_us` and `due_poll`.
fn check_polling(d: &DeploymentFile, field: Field) -> Result<(), ConfigError> {
    if d.poll_us > 10_000 {
        return Err(field(
            "poll_us",
            format!("must be in [0, 10000] µs, got {}", d.poll_us),
        ));
    }
    if let Some(dp) = d.due_poll {
        if d.mode != Mode::Realtime {
            return Err(field(
                "due_poll",
                "only applies to mode = \"realtime\" (lockstep has poll_us)".into(),
            ));
        }
        if dp.lead_us + dp.window_us > 10_000 {
            return Err(field(
                "due_poll",
                format!(
                    "lead_us + window_us must be at most 10000 µs, got {}",
                    dp.lead_us + dp.window_us
                ),
            ));
        }
    }
    Ok(())
}

/// `[scheduling]`: CPUs and FIFO priorities per process.
fn scheduling_of(d: &DeploymentFile, field: Field) -> Result<BTreeMap<String, Sched>, ConfigError> {
    let mut scheduling = BTreeMap::new();
    for (p, sc) in &d.scheduling {
        known(field, format!("scheduling.{p}"), p)?;
        let mut cpus = Vec::with_capacity(sc.cpus.len());
        for (i, &c) in sc.cpus.iter().enumerate() {
            if !(0..=MAX_CPU as i64).contains(&c) {
                return Err(field(
                    &format!("scheduling.{p}.cpus[{i}]"),
                    format!("CPU {c} is out of range [0, {MAX_CPU}]"),
                ));
            }
            if sc.cpus[..i].contains(&c) {
                return Err(field(
                    &format!("scheduling.{p}.cpus[{i}]"),
                    format!("CPU {c} is listed twice"),
                ));
            }
            cpus.push(c as usize);
        }
        let fifo_priority = match sc.fifo_priority {
            None => None,
            Some(prio) => {
                if !(1..=99).contains(&prio) {
                    return Err(field(
                        &format!("scheduling.{p}.fifo_priority"),
                        format!("must be in [1, 99], got {prio}"),
                    ));
                }
                if d.mode != Mode::Realtime {
                    return Err(field(
                            &format!("scheduling.{p}.fifo_priority"),
                            "only applies to mode = \"realtime\": lockstep consumers poll for their input (poll_us), and a polling process with a real-time priority keeps its producer off the CPU".into(),
                        ));
                }
                if d.due_poll.is_some() {
                    return Err(field(
                            &format!("scheduling.{p}.fifo_priority"),
                            "does not mix with due_poll: a polling consumer with a real-time priority keeps its producer off the CPU".into(),
                        ));
                }
                Some(prio as u8)
            }
        };
        scheduling.insert(
            p.clone(),
            Sched {
                cpus,
                fifo_priority,
            },
        );
    }
    Ok(scheduling)
}

/// `keep_awake`: the CPUs kept out of deep idle states (real time only).
fn keep_awake_of(d: &DeploymentFile, field: Field) -> Result<Vec<usize>, ConfigError> {
    let mut keep_awake = Vec::with_capacity(d.keep_awake.len());
    for (i, &c) in d.keep_awake.iter().enumerate() {
        let f = format!("keep_awake[{i}]");
        if d.mode != Mode::Realtime {
            return Err(field(
                &f,
                "only applies to mode = \"realtime\" (lockstep does not sleep between periods)"
                    .into(),
            ));
        }
        if !(0..=MAX_CPU as i64).contains(&c) {
            return Err(field(&f, format!("CPU {c} is out of range [0, {MAX_CPU}]")));
        }
        if d.keep_awake[..i].contains(&c) {
            return Err(field(&f, format!("CPU {c} is listed twice")));
        }
        keep_awake.push(c as usize);
    }
    Ok(keep_awake)
}

/// `[flight]`: the scenario, its errors named `flight.<field>`.
fn scenario_of(
    d: &DeploymentFile,
    processes: &[Process],
    path: &Path,
    field: Field,
) -> Result<Scenario, ConfigError> {
    // With the MAVLink bridge PX4's rate controller executes the attitude loop's rates.
    let mut flight = d.flight.clone();
    if processes.contains(&Process::MavlinkBridge) && !flight.contains_key("rate_loop") {
        flight.insert("rate_loop".into(), toml::Value::String("px4".into()));
    }
    let flight_text = toml::to_string(&flight).map_err(|e| field("flight", e.to_string()))?;
    Scenario::from_toml_str(&flight_text, path).map_err(|e| match e {
        ConfigError::Field {
            file,
            field,
            reason,
        } => ConfigError::Field {
            file,
            field: format!("flight.{field}"),
            reason,
        },
        ConfigError::Parse { file, message } => ConfigError::Parse {
            file,
            message: format!("flight: {message}"),
        },
        other => other,
    })
}

/// The process graph: one producer per topic, every needed topic produced.
fn graph_of(
    d: &DeploymentFile,
    processes: &[Process],
    scenario: &Scenario,
    field: Field,
) -> Result<Graph, ConfigError> {
    let graph = Graph {
        processes: processes.to_vec(),
        fusing: scenario.estimator != estimator::EstimatorKind::Truth,
    };
    if let Some((topic, a, b)) = graph.second_producer() {
        return Err(field(
            "processes",
            format!(
                "both {} and {} write `{}`; it takes one producer{}",
                a.name(),
                b.name(),
                topic.name(),
                if b == Process::MavlinkBridge || a == Process::MavlinkBridge {
                    " (with PX4, PX4's estimate is the state: leave the estimator out)"
                } else {
                    ""
                }
            ),
        ));
    }
    if let Err(u) = graph.check() {
        return Err(field(
            "processes",
            format!(
                "topic `{}` that {} needs has no producer among {}",
                u.topic.name(),
                u.needed_by.name(),
                d.processes.join(", ")
            ),
        ));
    }
    Ok(graph)
}

/// `[mavlink]` and `[hil]`: present exactly when their process runs, and valid for it.
fn plant_sections(
    d: &DeploymentFile,
    processes: &[Process],
    scenario: &Scenario,
    path: &Path,
    field: Field,
) -> Result<(Option<Mavlink>, Option<crate::hil::Hil>), ConfigError> {
    let mavlink = if processes.contains(&Process::MavlinkBridge) {
        if d.mode != Mode::Realtime {
            return Err(field(
                "mode",
                "mavlink_bridge flies a real PX4: use mode = \"realtime\"".into(),
            ));
        }
        if scenario.estimator != estimator::EstimatorKind::Truth {
            return Err(field(
                    "flight.estimator",
                    "with mavlink_bridge, PX4's estimate is the state: leave estimator out (or \"truth\")".into(),
                ));
        }
        if d.transport != Transport::Iceoryx2 {
            return Err(field(
                "transport",
                "mavlink_bridge runs over iceoryx2 only".into(),
            ));
        }
        let m = d.mavlink.as_ref().ok_or_else(|| {
            field(
                "mavlink",
                "mavlink_bridge needs a [mavlink] section with at least `connection`".into(),
            )
        })?;
        Some(mavlink_of(m, scenario, path, field)?)
    } else {
        if d.mavlink.is_some() {
            return Err(field(
                "mavlink",
                "a [mavlink] section without mavlink_bridge in processes".into(),
            ));
        }
        None
    };
    let hil = if processes.contains(&Process::Px4Sim) {
        if scenario.estimator != estimator::EstimatorKind::Truth {
            return Err(field(
                    "flight.estimator",
                    "with px4_sim, PX4 estimates the state itself from the simulated sensors: leave estimator out (or \"truth\")".into(),
                ));
        }
        if scenario.plant.ideal_actuators {
            return Err(field(
                    "flight.plant.ideal_actuators",
                    "px4_sim drives the rotors from PX4's actuator outputs: ideal actuators (a commanded thrust and torque) have no meaning there".into(),
                ));
        }
        if d.transport != Transport::Iceoryx2 {
            return Err(field("transport", "px4_sim runs over iceoryx2 only".into()));
        }
        let h = d.hil.clone().unwrap_or_default();
        Some(crate::hil::Hil::from_file(&h, scenario, path, field)?)
    } else {
        if d.hil.is_some() {
            return Err(field(
                "hil",
                "a [hil] section without px4_sim in processes".into(),
            ));
        }
        None
    };
    Ok((mavlink, hil))
}

/// `[recorder]`: present exactly when the recorder runs, naming an MCAP file.
fn recorder_of(
    d: &DeploymentFile,
    processes: &[Process],
    path: &Path,
    field: Field,
) -> Result<Option<Recorder>, ConfigError> {
    let recorder = match (processes.contains(&Process::Recorder), &d.recorder) {
        (true, Some(r)) => {
            if r.path.trim().is_empty() {
                return Err(field("recorder.path", "empty: name the MCAP file".into()));
            }
            let p = config::relative_to(path, &r.path);
            if p.is_dir() {
                return Err(field(
                    "recorder.path",
                    format!("`{}` is a directory: name the MCAP file", p.display()),
                ));
            }
            Some(Recorder { path: p })
        }
        (true, None) => {
            return Err(field(
                "recorder",
                "recorder is in processes but there is no [recorder] section with its path".into(),
            ))
        }
        (false, Some(_)) => {
            return Err(field(
                "recorder",
                "a [recorder] section without recorder in processes".into(),
            ))
        }
        (false, None) => None,
    };
    Ok(recorder)
}

/// `name` (the file's stem when absent): letters, digits, - and _.
fn name_of(d: &DeploymentFile, path: &Path, field: Field) -> Result<String, ConfigError> {
    let name = d.name.clone().unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "deployment".into())
    });
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(field(
            "name",
            format!("`{name}`: use letters, digits, - and _ only"),
        ));
    }
    Ok(name)
}

/// `[ground_link]`: endpoint, vehicle id (the deployment's name when absent), rates, the
/// geofence, the Zenoh and TLS files.
fn ground_link_of(
    d: &DeploymentFile,
    processes: &[Process],
    name: &str,
    path: &Path,
    field: Field,
) -> Result<GroundLink, ConfigError> {
    let g = &d.ground_link;
    let listen = g
        .listen
        .clone()
        .unwrap_or_else(|| GROUND_LINK_LISTEN.into());
    let endpoint_ok = listen
        .split_once('/')
        .is_some_and(|(proto, addr)| matches!(proto, "tcp" | "tls" | "udp") && addr.contains(':'));
    if !endpoint_ok {
        return Err(field(
            "ground_link.listen",
            format!("`{listen}` is not a Zenoh endpoint such as tcp/127.0.0.1:7447"),
        ));
    }
    let vehicle_id = g.vehicle_id.clone().unwrap_or_else(|| name.to_string());
    if !key_chunk_ok(&vehicle_id) {
        return Err(field(
            "ground_link.vehicle_id",
            format!("`{vehicle_id}`: use letters, digits, - and _ only (it is a key chunk)"),
        ));
    }
    let telemetry_hz = g.telemetry_hz.unwrap_or(50.0);
    if !(telemetry_hz.is_finite() && telemetry_hz > 0.0 && telemetry_hz <= 1000.0) {
        return Err(field(
            "ground_link.telemetry_hz",
            format!("must be in (0, 1000] Hz, got {telemetry_hz}"),
        ));
    }
    if processes.contains(&Process::GroundLink) && d.transport != Transport::Iceoryx2 {
        return Err(field(
            "processes",
            "ground_link reads the stack over iceoryx2: use transport = \"iceoryx2\"".into(),
        ));
    }
    let geofence = g.geofence.unwrap_or_default();
    for (f, v, lo, hi) in [
        ("radius_m", geofence.radius_m, 0.1, 10_000.0),
        ("min_altitude_m", geofence.min_altitude_m, 0.0, 10_000.0),
        ("max_altitude_m", geofence.max_altitude_m, 0.1, 10_000.0),
        ("max_speed_m_s", geofence.max_speed_m_s, 0.01, 100.0),
        ("max_accel_m_s2", geofence.max_accel_m_s2, 0.01, 100.0),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(field(
                &format!("ground_link.geofence.{f}"),
                format!("must be in [{lo}, {hi}], got {v}"),
            ));
        }
    }
    if geofence.min_altitude_m >= geofence.max_altitude_m {
        return Err(field(
            "ground_link.geofence.min_altitude_m",
            format!(
                "must be below max_altitude_m ({}), got {}",
                geofence.max_altitude_m, geofence.min_altitude_m
            ),
        ));
    }
    let existing =
        |f: &str, p: &Option<String>| -> Result<Option<std::path::PathBuf>, ConfigError> {
            match p {
                None => Ok(None),
                Some(p) => {
                    let q = config::relative_to(path, p);
                    if q.is_file() {
                        Ok(Some(q))
                    } else {
                        Err(field(f, format!("{}: no such file", q.display())))
                    }
                }
            }
        };
    let zenoh_config = existing("ground_link.zenoh_config", &g.zenoh_config)?;
    let usrpwd_dictionary = existing("ground_link.usrpwd_dictionary", &g.usrpwd_dictionary)?;
    let tls = match (
        existing("ground_link.tls_certificate", &g.tls_certificate)?,
        existing("ground_link.tls_private_key", &g.tls_private_key)?,
    ) {
        (Some(c), Some(k)) => Some((c, k)),
        (None, None) => None,
        _ => {
            return Err(field(
                "ground_link.tls_certificate",
                "tls_certificate and tls_private_key go together".into(),
            ))
        }
    };
    if listen.starts_with("tls/") != tls.is_some() {
        return Err(field(
                "ground_link.listen",
                format!("`{listen}`: a tls/ endpoint needs tls_certificate and tls_private_key, and they need a tls/ endpoint"),
            ));
    }
    Ok(GroundLink {
        zenoh_config,
        usrpwd_dictionary,
        tls,
        listen,
        connect: g.connect.clone(),
        vehicle_id,
        telemetry_hz,
        encoding: g.encoding.unwrap_or_default(),
        geofence,
    })
}

/// The deployment's faults join the flight's; each must name a process that runs and a topic
/// that flows in this deployment.
fn add_faults(
    d: &DeploymentFile,
    processes: &[Process],
    graph: &Graph,
    scenario: &mut Scenario,
    field: Field,
) -> Result<(), ConfigError> {
    let own = flight::faults::parse(&d.faults, scenario.duration_s)
        .map_err(|e| field(&e.field, e.reason))?;
    let n_flight = scenario.faults.len();
    scenario.faults.extend(own);
    for (i, f) in scenario.faults.iter().enumerate() {
        let at = if i < n_flight {
            format!("flight.faults[{i}]")
        } else {
            format!("faults[{}]", i - n_flight)
        };
        if let Some(p) = f.process() {
            if !processes.contains(&p) {
                return Err(field(
                    &format!("{at}.process"),
                    format!(
                        "`{}` does not run in this deployment ({})",
                        p.name(),
                        d.processes.join(", ")
                    ),
                ));
            }
        }
        if let Some(t) = f.topic() {
            if !graph.produced(t) {
                return Err(field(
                        &format!("{at}.topic"),
                        format!(
                            "`{}` does not flow in this deployment{}",
                            t.name(),
                            match t {
                                Topic::Truth => " (it is the truth estimator's input; this flight fuses sensors)",
                                Topic::Sensors => " (it is a fusing estimator's input; this flight uses the truth estimator)",
                                _ => "",
                            }
                        ),
                    ));
            }
        }
        let plant_side = graph.plant_side();
        if f.topic() == Some(Topic::Actuator) && plant_side != Some(Process::HilBridge) {
            return Err(field(
                    &format!("{at}.topic"),
                    format!(
                        "an `actuator` fault is injected where the built-in plant (hil_bridge) reads it; this deployment's plant side is {}, which reads rate_thrust_sp, so nothing would inject it",
                        plant_side.map_or("none", |p| p.name())
                    ),
                ));
        }
        if f.layer() == flight::faults::Layer::Plant && plant_side != Some(Process::HilBridge) {
            return Err(field(
                &format!("{at}.kind"),
                format!(
                    "a `{}` fault changes the built-in plant; this deployment's plant side is {}",
                    f.name(),
                    plant_side.map_or("none", |p| p.name())
                ),
            ));
        }
    }
    Ok(())
}
