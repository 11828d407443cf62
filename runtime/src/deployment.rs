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
use shared_types::{Graph, Process};

mod load;
use load::{
    add_faults, check_polling, graph_of, ground_link_of, keep_awake_of, name_of, plant_sections,
    processes_of, recorder_of, scenario_of, scheduling_of,
};

/// How the loops are paced.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The plant advances only when the command for its step has arrived: deterministic, as
    /// fast as the machine allows.
    Lockstep,
    /// The plant paces itself on the monotonic clock; the loops run at their rates.
    Realtime,
}

/// What carries the samples between the processes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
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
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Restart {
    /// `on-failure` (restart a process that dies) or `never` (stop the stack).
    pub policy: RestartPolicy,
    /// Restarts per process before the stack is stopped.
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

/// The deployment file's JSON Schema (its keys, types, defaults and descriptions; `[flight]`
/// is a scenario), for `quadstack config` and editors.
pub fn file_schema() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(DeploymentFile)).unwrap_or_default()
}

/// A deployment file as written: the processes `quadstack up` starts and the flight they fly.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(rename = "Deployment")]
struct DeploymentFile {
    /// The deployment's name (default: the file's stem); also the ground link's vehicle id
    /// unless `[ground_link] vehicle_id` says otherwise.
    #[serde(default)]
    name: Option<String>,
    /// `lockstep` (the plant waits for each step's command: deterministic, as fast as the
    /// machine allows) or `realtime` (the plant paces itself on the clock).
    mode: Mode,
    /// The processes to start, by name (`hil_bridge`, `estimator`, `position_control`,
    /// `attitude_control`, `ground_link`, `mavlink_bridge`, `px4_sim`, `recorder`); every topic
    /// a process reads must have a producer among them.
    processes: Vec<String>,
    /// When the supervisor restarts a process that dies.
    #[serde(default)]
    restart: Restart,
    /// Lockstep: how long a consumer polls for its input before blocking on the event [µs].
    #[serde(default = "d_poll")]
    poll_us: u64,
    /// What carries the samples between the processes: `iceoryx2` (shared memory), `udp` or
    /// `zenoh` (both for comparison only).
    #[serde(default)]
    transport: Transport,
    /// Real time, iceoryx2: a consumer of a periodic input blocks until `lead_us` before the
    /// input is due, then polls for it until `window_us` after (off by default).
    #[serde(default)]
    due_poll: Option<DuePollFile>,
    /// Per process (by name): CPU affinity and real-time priority; absent: the OS's default.
    #[serde(default)]
    scheduling: BTreeMap<String, SchedFile>,
    /// Real time: CPUs kept from idling while the stack runs (a SCHED_IDLE spinner each and a
    /// zero wake-up latency request, as cyclictest does).
    #[serde(default)]
    keep_awake: Vec<i64>,
    /// The ground link's Zenoh endpoint, identity, rate, access control and geofence.
    #[serde(default)]
    ground_link: GroundLinkFile,
    /// The MAVLink bridge's link to PX4, when the deployment runs `mavlink_bridge`.
    #[serde(default)]
    mavlink: Option<MavlinkFile>,
    /// The plant as PX4's simulator, when the deployment runs `px4_sim`.
    #[serde(default)]
    hil: Option<crate::hil::HilFile>,
    /// Where the `recorder` process writes the flight, when the deployment runs it.
    #[serde(default)]
    recorder: Option<RecorderFile>,
    /// Faults injected in flight, besides the flight's own `[[flight.faults]]`
    /// (docs/faults.md).
    #[serde(default)]
    #[schemars(with = "Vec<std::collections::BTreeMap<String, serde_json::Value>>")]
    faults: Vec<toml::Table>,
    /// The flight, in the scenario file's format.
    #[schemars(with = "flight::scenario::ScenarioFile")]
    flight: toml::Table,
}

#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct GroundLinkFile {
    /// The Zenoh endpoint it listens on (default `tcp/127.0.0.1:7447`: loopback only;
    /// `tcp/0.0.0.0:7447` for a laptop on the network, `tls/HOST:PORT` with the TLS files).
    #[serde(default)]
    listen: Option<String>,
    /// Zenoh routers it connects to (a fleet: the ground stations reach every vehicle
    /// through them).
    #[serde(default)]
    connect: Vec<String>,
    /// The vehicle's id in the key space `quadstack/<vehicle_id>/...` (`gcs --vehicle ID`;
    /// default: the deployment's name); letters, digits, `-` and `_`.
    #[serde(default)]
    vehicle_id: Option<String>,
    /// `telemetry/state` and `telemetry/tracking` rate [Hz] (default 50).
    #[serde(default)]
    telemetry_hz: Option<f64>,
    /// How telemetry is encoded: `wire` (the stack's codec) or `json`.
    #[serde(default)]
    encoding: Option<Encoding>,
    /// Where and how fast a ground station may send the vehicle.
    #[serde(default)]
    geofence: Option<Geofence>,
    /// A Zenoh configuration file (JSON5) the session starts from: the access control
    /// (configs/zenoh/ground-link-acl.json5). Relative to the deployment file.
    #[serde(default)]
    zenoh_config: Option<String>,
    /// The `user:password` dictionary clients must authenticate with (a secret: it must
    /// exist when `up` starts, not when the file is checked).
    #[serde(default)]
    usrpwd_dictionary: Option<String>,
    /// A `tls/...` listener's certificate chain (PEM).
    #[serde(default)]
    tls_certificate: Option<String>,
    /// A `tls/...` listener's private key (PEM).
    #[serde(default)]
    tls_private_key: Option<String>,
}

/// Where and how fast a ground station may send the vehicle (`[ground_link] geofence`): a
/// cylinder about the origin (home), and limits on the reference's speed and acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Geofence {
    /// Horizontal distance from the origin (home) a setpoint or trajectory may reach [m].
    #[serde(default = "d_fence_radius")]
    pub radius_m: f64,
    /// Lowest height above the ground it may ask for [m].
    #[serde(default = "d_fence_min")]
    pub min_altitude_m: f64,
    /// Highest [m].
    #[serde(default = "d_fence_max")]
    pub max_altitude_m: f64,
    /// Fastest reference speed [m/s].
    #[serde(default = "d_fence_speed")]
    pub max_speed_m_s: f64,
    /// Largest reference acceleration [m/s²].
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
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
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
#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct SchedFile {
    /// CPU affinity: the process runs only on these CPUs (empty: wherever the OS likes).
    #[serde(default)]
    cpus: Vec<i64>,
    /// SCHED_FIFO with this priority, 1-99 (none: time-sharing). Needs root, CAP_SYS_NICE or
    /// an rtprio limit; real time only.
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

#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct RecorderFile {
    /// The MCAP file, relative to the deployment file.
    path: String,
}

/// `[recorder]`: where the `recorder` process writes the flight's MCAP file.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorder {
    /// Resolved against the deployment file's folder.
    pub path: std::path::PathBuf,
}

#[derive(Debug, Clone, Copy, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct DuePollFile {
    /// Block until this long before the input is due [µs].
    lead_us: u64,
    /// Then poll until this long after [µs].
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
    /// (measured slower on the 2-core development VM, see docs/performance.md).
    pub due_poll_us: Option<(u64, u64)>,
    /// Per process (by name): CPU affinity and real-time priority; absent = OS default.
    pub scheduling: BTreeMap<String, Sched>,
    /// Real time: CPUs kept from idling while the stack runs (`keep_awake = [1]`). An idle
    /// CPU drops into a C-state, and waking from a deep one takes tens to hundreds of µs on
    /// bare metal (a halted vCPU waits for its host); a loop that sleeps between periods pays
    /// it whenever its CPU had nothing else to do. The supervisor runs a spinner on each
    /// (SCHED_IDLE: every other task preempts it at once) and asks for zero CPU wake-up
    /// latency (`/dev/cpu_dma_latency`, where permitted) — cyclictest's practice. Costs the
    /// CPU's idle time (power, and a host's CPU on a VM); measured in docs/performance.md.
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
    /// The secrets of the machine that flies (never committed, made by hand there) that its
    /// processes need and that are missing: the ground link's password dictionary, TLS
    /// certificate and key, the MAVLink signing key — each as `field: path: no such file`.
    /// `quadstack up` starts nothing while one is missing; loading does not need them, so
    /// `gains check --deployment` reads a vehicle's deployment anywhere.
    pub fn missing_secrets(&self) -> Vec<String> {
        let runs = |p: Process| self.graph().processes.contains(&p);
        let g = &self.ground_link;
        let mut wanted: Vec<(&str, &std::path::Path)> = Vec::new();
        if runs(Process::GroundLink) {
            if let Some(d) = &g.usrpwd_dictionary {
                wanted.push(("ground_link.usrpwd_dictionary", d));
            }
            if let Some((c, k)) = &g.tls {
                wanted.push(("ground_link.tls_certificate", c));
                wanted.push(("ground_link.tls_private_key", k));
            }
        }
        if let Some(k) = self.mavlink.as_ref().and_then(|m| m.signing_key.as_deref()) {
            wanted.push(("mavlink.signing_key", k));
        }
        wanted
            .into_iter()
            .filter(|(_, p)| !p.is_file())
            .map(|(f, p)| format!("{f}: {}: no such file", p.display()))
            .collect()
    }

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
