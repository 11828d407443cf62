//! The topics of the on-board graph and the process table: every process kind declared once
//! — name, binary and its package, topics in and out, start order, whether it is the plant
//! side — read by the
//! deployment loader (which processes, does every needed topic have a producer), the
//! supervisor (spawn order, restarts, how many consumers a producer waits for), `status` and
//! `bench ipc`. Adding a process kind is one entry here (and its `Process` variant) and one
//! crate under `services/`, its loop on `runtime::main`.

use serde::{Deserialize, Serialize};

/// The topics (design.md §2). Every topic is `quadstack/<instance>/<name>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// The plant's true state (VehicleState), for the `truth` estimator.
    Truth,
    Sensors,
    State,
    /// The plant's true state at 50 Hz of flight time, for monitors (the supervisor's status
    /// line, later the ground link); never part of a control chain.
    Monitor,
    ThrustVectorSp,
    RateThrustSp,
    Actuator,
    /// The reference position_control flies (ReferenceSegment), on every change.
    Reference,
    /// Change requests to position_control (GainsRequest, LawRequest, TrajectoryRequest).
    Gains,
    Law,
    Trajectory,
    /// position_control's answer to each change request (ChangeResult).
    ChangeResult,
    Health,
    /// The MAVLink bridge's link to PX4 (LinkStatus).
    LinkStatus,
    /// A ground station's commands for PX4 (VehicleCommand).
    VehicleCommand,
    /// Benchmark round trips (`quadstack bench ipc`).
    BenchPing,
    BenchHop,
    BenchPong,
}

/// How a topic travels in shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// One producer, the newest value (an iceoryx2 blackboard): the periodic control chain,
    /// where a consumer wants the newest sample and nothing may allocate.
    Newest,
    /// Every sample, queued (publish-subscribe): requests and answers that must not be
    /// overwritten unread, and `health` (one publisher per process).
    Queued,
}

impl Topic {
    pub fn name(self) -> &'static str {
        match self {
            Topic::Truth => "truth",
            Topic::Sensors => "sensors",
            Topic::State => "state",
            Topic::Monitor => "monitor",
            Topic::ThrustVectorSp => "thrust_vector_sp",
            Topic::RateThrustSp => "rate_thrust_sp",
            Topic::Actuator => "actuator",
            Topic::Reference => "reference",
            Topic::Gains => "gains",
            Topic::Law => "control_law",
            Topic::Trajectory => "trajectory",
            Topic::ChangeResult => "change_result",
            Topic::Health => "health",
            Topic::LinkStatus => "link_status",
            Topic::VehicleCommand => "vehicle_command",
            Topic::BenchPing => "bench_ping",
            Topic::BenchHop => "bench_hop",
            Topic::BenchPong => "bench_pong",
        }
    }

    pub fn delivery(self) -> Delivery {
        match self {
            Topic::Gains
            | Topic::Law
            | Topic::Trajectory
            | Topic::ChangeResult
            | Topic::Reference
            | Topic::Health
            | Topic::LinkStatus
            | Topic::VehicleCommand => Delivery::Queued,
            _ => Delivery::Newest,
        }
    }

    /// Whether another transport (UDP, Zenoh) may carry it instead of iceoryx2: the control
    /// chain may; supervision and change topics always stay in shared memory, so `up`,
    /// `status` and the health tables work the same whatever carries the chain.
    pub fn is_chain(self) -> bool {
        matches!(
            self,
            Topic::Truth
                | Topic::Sensors
                | Topic::State
                | Topic::ThrustVectorSp
                | Topic::RateThrustSp
                | Topic::Actuator
        )
    }
}

/// Service name of a topic in a deployment instance: `quadstack/<instance>/<topic>`.
pub fn service_name(instance: &str, topic: Topic) -> String {
    format!("quadstack/{instance}/{}", topic.name())
}

/// The iceoryx2 `global.prefix` for an instance: every shared-memory and node file starts
/// with it, so node lists, dead-node cleanup and purges see only this instance.
pub fn iceoryx2_prefix(instance: &str) -> String {
    // Ended by a character no instance name has (letters, digits, - and _), so one
    // instance's prefix is never the start of another's: "qs_a." is not "qs_a_b.".
    format!("qs_{instance}.")
}

/// The process kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u32)]
pub enum Process {
    #[serde(rename = "hil_bridge")]
    HilBridge = 0,
    #[serde(rename = "estimator")]
    Estimator = 1,
    #[serde(rename = "position_control")]
    PositionControl = 2,
    #[serde(rename = "attitude_control")]
    AttitudeControl = 3,
    #[serde(rename = "ground_link")]
    GroundLink = 4,
    #[serde(rename = "mavlink_bridge")]
    MavlinkBridge = 5,
    #[serde(rename = "px4_sim")]
    Px4Sim = 6,
    #[serde(rename = "recorder")]
    Recorder = 7,
}

/// When a process uses a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum When {
    Always,
    /// Only with the `truth` estimator (the plant's state passed through).
    TruthEstimator,
    /// Only with a fusing estimator (sensors in, the estimate judged against the truth).
    FusingEstimator,
    /// Read when someone produces it (requests from the supervisor or a ground station);
    /// never required.
    IfProduced,
    /// Watched, as a monitor watches (the ground link's telemetry): never required, and its
    /// producer does not wait for this reader at start-up — a ground station is never on the
    /// control chain's critical path.
    Monitoring,
}

impl When {
    /// Whether the use applies to a flight with (`fusing`) or without a fusing estimator.
    pub fn applies(self, fusing: bool) -> bool {
        match self {
            When::Always | When::IfProduced | When::Monitoring => true,
            When::TruthEstimator => !fusing,
            When::FusingEstimator => fusing,
        }
    }
}

/// One topic a process reads or writes, and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Uses {
    pub topic: Topic,
    pub when: When,
}

const fn always(topic: Topic) -> Uses {
    Uses {
        topic,
        when: When::Always,
    }
}
const fn uses(topic: Topic, when: When) -> Uses {
    Uses { topic, when }
}

/// A process kind: one entry of the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcessKind {
    pub process: Process,
    /// The name in deployments, node lists, health and logs.
    pub name: &'static str,
    /// Its binary, next to `quadstack`.
    pub binary: &'static str,
    /// The package that builds the binary (`cargo build --release -p PACKAGE`; the built-in
    /// stack's are the workspace's default members, built by `cargo build --release`).
    pub package: &'static str,
    /// The label of the supervisor's status line.
    pub short: &'static str,
    pub inputs: &'static [Uses],
    pub outputs: &'static [Uses],
    /// Started in increasing order (consumers before their producers, the plant last), so
    /// every producer finds its consumers listening.
    pub start_order: u8,
    /// The plant side: it paces the flight, judges it, and its exit ends the flight.
    pub plant_side: bool,
}

/// Every process kind, in start order.
pub const PROCESS_TABLE: [ProcessKind; 8] = [
    ProcessKind {
        process: Process::AttitudeControl,
        name: "attitude_control",
        binary: "attitude_control",
        package: "attitude_control_process",
        short: "att",
        inputs: &[always(Topic::State), always(Topic::ThrustVectorSp)],
        outputs: &[always(Topic::RateThrustSp), always(Topic::Actuator)],
        start_order: 0,
        plant_side: false,
    },
    ProcessKind {
        process: Process::PositionControl,
        name: "position_control",
        binary: "position_control",
        package: "position_control_process",
        short: "pos",
        inputs: &[
            always(Topic::State),
            uses(Topic::Gains, When::IfProduced),
            uses(Topic::Law, When::IfProduced),
            uses(Topic::Trajectory, When::IfProduced),
        ],
        outputs: &[
            always(Topic::ThrustVectorSp),
            always(Topic::Reference),
            always(Topic::ChangeResult),
        ],
        start_order: 1,
        plant_side: false,
    },
    ProcessKind {
        process: Process::Estimator,
        name: "estimator",
        binary: "estimator",
        package: "estimator_process",
        short: "est",
        inputs: &[
            uses(Topic::Truth, When::TruthEstimator),
            uses(Topic::Sensors, When::FusingEstimator),
        ],
        outputs: &[always(Topic::State)],
        start_order: 2,
        plant_side: false,
    },
    // The one network-facing process (services/ground_link): it watches the flight and turns
    // a ground station's requests into position_control's live changes. Started before the
    // plant so it is up when the flight begins; nothing waits for it.
    ProcessKind {
        process: Process::GroundLink,
        name: "ground_link",
        binary: "ground_link",
        package: "ground_link",
        short: "gnd",
        inputs: &[
            uses(Topic::Monitor, When::Monitoring),
            uses(Topic::Reference, When::Monitoring),
            uses(Topic::ChangeResult, When::Monitoring),
            uses(Topic::Health, When::Monitoring),
            uses(Topic::ThrustVectorSp, When::Monitoring),
            uses(Topic::RateThrustSp, When::Monitoring),
        ],
        outputs: &[
            uses(Topic::Gains, When::IfProduced),
            uses(Topic::Law, When::IfProduced),
            uses(Topic::Trajectory, When::IfProduced),
            uses(Topic::VehicleCommand, When::IfProduced),
        ],
        start_order: 3,
        plant_side: false,
    },
    // The flight recorder (runtime::recorder, `up --record`): every topic into an MCAP file, as
    // a monitor — nothing waits for it, and what it misses it counts.
    ProcessKind {
        process: Process::Recorder,
        name: "recorder",
        binary: "recorder",
        package: "recorder_process",
        short: "rec",
        inputs: &[
            uses(Topic::Truth, When::Monitoring),
            uses(Topic::Sensors, When::Monitoring),
            uses(Topic::State, When::Monitoring),
            uses(Topic::Monitor, When::Monitoring),
            uses(Topic::ThrustVectorSp, When::Monitoring),
            uses(Topic::RateThrustSp, When::Monitoring),
            uses(Topic::Actuator, When::Monitoring),
            uses(Topic::Reference, When::Monitoring),
            uses(Topic::Gains, When::Monitoring),
            uses(Topic::Law, When::Monitoring),
            uses(Topic::Trajectory, When::Monitoring),
            uses(Topic::ChangeResult, When::Monitoring),
            uses(Topic::Health, When::Monitoring),
            uses(Topic::LinkStatus, When::Monitoring),
            uses(Topic::VehicleCommand, When::Monitoring),
        ],
        outputs: &[],
        start_order: 3,
        plant_side: false,
    },
    ProcessKind {
        process: Process::HilBridge,
        name: "hil_bridge",
        binary: "hil_bridge",
        package: "hil_bridge_process",
        short: "plant",
        inputs: &[
            always(Topic::Actuator),
            always(Topic::RateThrustSp),
            always(Topic::ThrustVectorSp),
            always(Topic::Reference),
            uses(Topic::State, When::FusingEstimator),
        ],
        outputs: &[
            uses(Topic::Truth, When::TruthEstimator),
            uses(Topic::Sensors, When::FusingEstimator),
            always(Topic::Monitor),
        ],
        start_order: 4,
        plant_side: true,
    },
    // A real PX4 (or PX4 SITL) in the built-in plant's place (services/mavlink_bridge): PX4's
    // estimate is the state (no estimator process), the inner loop's rate setpoints go to
    // PX4's rate loop. It paces nothing: the flight runs on PX4's estimate stream.
    ProcessKind {
        process: Process::MavlinkBridge,
        name: "mavlink_bridge",
        binary: "mavlink_bridge",
        package: "mavlink_bridge",
        short: "px4",
        inputs: &[
            always(Topic::RateThrustSp),
            always(Topic::ThrustVectorSp),
            always(Topic::Reference),
            uses(Topic::VehicleCommand, When::IfProduced),
        ],
        outputs: &[
            always(Topic::State),
            always(Topic::Monitor),
            always(Topic::LinkStatus),
            always(Topic::ChangeResult),
        ],
        start_order: 4,
        plant_side: true,
    },
    // The built-in plant as PX4's simulator (services/px4_sim): PX4 (SITL
    // or a board in HIL mode) connects to it on TCP 4560 and flies the plant with its own
    // estimator and controllers; no quadstack controller runs. It paces nothing of ours:
    // lockstep follows PX4's actuator messages.
    ProcessKind {
        process: Process::Px4Sim,
        name: "px4_sim",
        binary: "px4_sim",
        package: "px4_sim",
        short: "sim",
        inputs: &[],
        outputs: &[always(Topic::Monitor), always(Topic::LinkStatus)],
        start_order: 4,
        plant_side: true,
    },
];

impl Process {
    /// Its entry in [`PROCESS_TABLE`].
    pub fn kind(self) -> &'static ProcessKind {
        // Every variant has exactly one entry (tested).
        let mut i = 0;
        while i < PROCESS_TABLE.len() - 1 && PROCESS_TABLE[i].process as u32 != self as u32 {
            i += 1;
        }
        &PROCESS_TABLE[i]
    }
    pub fn name(self) -> &'static str {
        self.kind().name
    }
    pub fn from_name(s: &str) -> Option<Self> {
        PROCESS_TABLE
            .iter()
            .find(|k| k.name == s)
            .map(|k| k.process)
    }
    pub fn from_index(i: u32) -> Option<Self> {
        PROCESS_TABLE
            .iter()
            .find(|k| k.process as u32 == i)
            .map(|k| k.process)
    }
    /// Every process name, in start order.
    pub fn names() -> impl Iterator<Item = &'static str> {
        PROCESS_TABLE.iter().map(|k| k.name)
    }
}

impl ProcessKind {
    /// Whether it reads `topic` in a flight with or without a fusing estimator.
    pub fn reads(&self, topic: Topic, fusing: bool) -> bool {
        self.inputs
            .iter()
            .any(|u| u.topic == topic && u.when.applies(fusing))
    }
    /// Whether it must have a producer of `topic` (an input it cannot do without).
    pub fn needs(&self, topic: Topic, fusing: bool) -> bool {
        self.inputs.iter().any(|u| {
            u.topic == topic
                && !matches!(u.when, When::IfProduced | When::Monitoring)
                && u.when.applies(fusing)
        })
    }
    /// Whether a producer of `topic` waits for it at start-up (it reads it, not as a monitor).
    pub fn awaited_on(&self, topic: Topic, fusing: bool) -> bool {
        self.inputs
            .iter()
            .any(|u| u.topic == topic && u.when != When::Monitoring && u.when.applies(fusing))
    }
    pub fn writes(&self, topic: Topic, fusing: bool) -> bool {
        self.outputs
            .iter()
            .any(|u| u.topic == topic && u.when.applies(fusing))
    }
}

/// The processes of a deployment, as the table sees them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Graph {
    pub processes: Vec<Process>,
    pub fusing: bool,
}

/// A needed topic nobody in the deployment produces.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unproduced {
    pub topic: Topic,
    pub needed_by: Process,
}

impl Graph {
    /// How many processes of the deployment read `topic` (a producer waits for them all at
    /// start-up, so no sample is lost to a late consumer).
    pub fn consumers(&self, topic: Topic) -> usize {
        self.processes
            .iter()
            .filter(|p| p.kind().awaited_on(topic, self.fusing))
            .count()
    }
    /// Whether a process of the deployment produces `topic`.
    pub fn produced(&self, topic: Topic) -> bool {
        self.processes
            .iter()
            .any(|p| p.kind().writes(topic, self.fusing))
    }
    /// The first needed topic without a producer, in start order.
    pub fn check(&self) -> Result<(), Unproduced> {
        let mut ps = self.processes.clone();
        ps.sort_by_key(|p| p.kind().start_order);
        for p in ps {
            for u in p.kind().inputs {
                if p.kind().needs(u.topic, self.fusing) && !self.produced(u.topic) {
                    return Err(Unproduced {
                        topic: u.topic,
                        needed_by: p,
                    });
                }
            }
        }
        Ok(())
    }
    /// Two processes of the deployment writing the same newest-value topic (one producer per
    /// blackboard: `state` from both an estimator and PX4, say), the first such pair.
    pub fn second_producer(&self) -> Option<(Topic, Process, Process)> {
        let mut ps = self.start_order();
        ps.sort_by_key(|p| p.kind().start_order);
        for (i, a) in ps.iter().enumerate() {
            for u in a.kind().outputs {
                if u.topic.delivery() != Delivery::Newest || !u.when.applies(self.fusing) {
                    continue;
                }
                if let Some(b) = ps[i + 1..]
                    .iter()
                    .find(|b| b.kind().writes(u.topic, self.fusing))
                {
                    return Some((u.topic, *a, *b));
                }
            }
        }
        None
    }
    /// The processes in start order.
    pub fn start_order(&self) -> Vec<Process> {
        let mut ps = self.processes.clone();
        ps.sort_by_key(|p| p.kind().start_order);
        ps
    }
    /// The plant-side process, if the deployment has one.
    pub fn plant_side(&self) -> Option<Process> {
        self.processes.iter().copied().find(|p| p.kind().plant_side)
    }
}
