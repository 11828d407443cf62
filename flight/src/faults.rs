//! Faults injected into a flight at given times (`[[faults]]` in a scenario or a deployment,
//! `quadstack chaos`), one process or topic at a time:
//!
//! ```toml
//! [[faults]]
//! at_s = 10.0
//! kind = "kill"                 # SIGKILL; the supervisor restarts it (processes only)
//! process = "position_control"
//! [[faults]]
//! at_s = 12.0
//! kind = "stop"                 # SIGSTOP, SIGCONT after duration_s (processes only)
//! process = "estimator"
//! duration_s = 0.3
//! [[faults]]
//! at_s = 13.0
//! kind = "hang"                 # alive and running, but answering nothing for duration_s
//! process = "estimator"         # (a deadlock, a blocking call): the control processes only
//! duration_s = 3.0
//! [[faults]]
//! at_s = 15.0
//! kind = "drop"                 # or delay (latency_ms), corrupt (corrupt = ...), freeze
//! topic = "thrust_vector_sp"
//! rate = 1.0                    # the share of samples lost
//! duration_s = 0.5
//! [[faults]]
//! at_s = 20.0
//! kind = "motor_loss"           # or imu_bias, gust, mass_step (the plant side)
//! rotor = 1                     # 1..4, the vehicle's rotor order
//! thrust_ratio = 0.7
//! ```
//!
//! Where each lands:
//! - **topic faults** (`delay`, `drop`, `corrupt`, `freeze`) at the port seam of every
//!   consumer of the topic, after the transport and before the sample is used
//!   ([`TopicFault`]): the in-process flight and every process apply the same injector, and its
//!   decisions depend only on the sample's step (`seq`), so a lockstep case replays
//!   identically. The consumer's checks and failsafe ([`crate::failsafe`]) then see what a real
//!   fault would show them;
//! - **plant faults** (`imu_bias`, `gust`, `motor_loss`, `mass_step`) in the plant side
//!   ([`crate::sim::PlantSide`]) at the first step at or after `at_s`;
//! - **process faults** (`kill`, `stop`, `hang`) and **load** (`cpu_hog`, `memory_pressure`) need the
//!   processes: the supervisor (`quadstack up`, `quadstack chaos`) injects them; the in-process
//!   `sim` refuses them.
//!
//! Every entry is checked at load; a bad one is refused naming the file and the field
//! (`faults[2].rate`), and nothing of the flight starts.

use shared_types::{Process, Topic};
use vehicle::FieldError;

mod parse;
pub use parse::parse;

/// What a corrupted sample carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corruption {
    /// A NaN in its first floating-point field.
    Nan,
    /// Its timestamp stuck at the fault's start (seq and payload fresh).
    Stale,
    /// Its timestamp 1 ms before the previous one's: time runs backwards.
    Backward,
    /// The seq of the sample before the fault, again and again (payload fresh).
    Repeat,
}

impl Corruption {
    pub const ALL: [Corruption; 4] = [
        Corruption::Nan,
        Corruption::Stale,
        Corruption::Backward,
        Corruption::Repeat,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Corruption::Nan => "nan",
            Corruption::Stale => "stale",
            Corruption::Backward => "backward",
            Corruption::Repeat => "repeat",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == s)
    }
}

/// One fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// SIGKILL of a process (the supervisor restarts it under the restart policy).
    Kill { process: Process },
    /// SIGSTOP of a process, SIGCONT after `duration_s`.
    Stop { process: Process, duration_s: f64 },
    /// The process takes no sample for `duration_s` while it lives and runs (a deadlock, a
    /// blocking call): nothing outside it can tell but a wait. Raised by the process itself.
    Hang { process: Process, duration_s: f64 },
    /// Every sample of `topic` reaches its consumers `latency_s` late.
    Delay {
        topic: Topic,
        latency_s: f64,
        duration_s: f64,
    },
    /// A share `rate` of the samples of `topic` is lost.
    Drop {
        topic: Topic,
        rate: f64,
        duration_s: f64,
    },
    /// Every sample of `topic` is corrupted.
    Corrupt {
        topic: Topic,
        how: Corruption,
        duration_s: f64,
    },
    /// The producer alive, its value stuck: samples keep coming (fresh seq and timestamp) with
    /// the payload of the fault's first sample.
    Freeze { topic: Topic, duration_s: f64 },
    /// The IMU's bias steps by these amounts (FRD) and stays.
    ImuBias {
        accel_m_s2: [f64; 3],
        gyro_rad_s: [f64; 3],
    },
    /// A gust: this wind velocity (NED) is added for `duration_s`.
    Gust {
        velocity_ned_m_s: [f64; 3],
        duration_s: f64,
    },
    /// One rotor (index 0..3, the mixer's order) keeps `thrust_ratio` of its thrust.
    MotorLoss { rotor: usize, thrust_ratio: f64 },
    /// The true mass becomes `ratio` × the vehicle's.
    MassStep { ratio: f64 },
    /// `threads` busy processes at normal priority for `duration_s` (0: one per CPU).
    CpuHog { threads: usize, duration_s: f64 },
    /// A process that allocates and touches `mib` MiB for `duration_s`.
    MemoryPressure { mib: u64, duration_s: f64 },
}

/// Where a fault is injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layer {
    /// At the consumers of a topic.
    Topic(Topic),
    /// The plant side.
    Plant,
    /// A process, by the supervisor.
    Process(Process),
    /// The machine, by the supervisor.
    Load,
}

/// A fault at a flight time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    /// Flight time [s]; injected at the first plant step at or after it.
    pub at_s: f64,
    pub kind: FaultKind,
}

/// The fault kinds by name, as written in `kind = "..."`.
pub const KINDS: [&str; 13] = [
    "kill",
    "stop",
    "hang",
    "delay",
    "drop",
    "corrupt",
    "freeze",
    "imu_bias",
    "gust",
    "motor_loss",
    "mass_step",
    "cpu_hog",
    "memory_pressure",
];

/// The topics a topic fault may name: the periodic control chain.
pub const FAULT_TOPICS: [Topic; 5] = [
    Topic::Truth,
    Topic::Sensors,
    Topic::State,
    Topic::ThrustVectorSp,
    Topic::Actuator,
];

/// The processes a process fault may name. The plant side is the simulated world (or the
/// link to PX4), not a part of the vehicle's software that can fail and restart.
pub const FAULT_PROCESSES: [Process; 4] = [
    Process::Estimator,
    Process::PositionControl,
    Process::AttitudeControl,
    Process::GroundLink,
];

/// The processes that raise a `kill`, `stop` or `hang` on themselves at the fault's step (exact in
/// lockstep: `runtime::inject`); for the others of [`FAULT_PROCESSES`] (the ground link, which
/// has no plant step) the supervisor raises it at the fault's flight time, read on `monitor`.
pub const SELF_INJECTING: [Process; 3] = [
    Process::Estimator,
    Process::PositionControl,
    Process::AttitudeControl,
];

/// Longest latency a delay fault may add (the consumers' delay line is sized for it) [s].
pub const MAX_LATENCY_S: f64 = 0.5;

impl Fault {
    pub fn name(&self) -> &'static str {
        match self.kind {
            FaultKind::Kill { .. } => "kill",
            FaultKind::Stop { .. } => "stop",
            FaultKind::Hang { .. } => "hang",
            FaultKind::Delay { .. } => "delay",
            FaultKind::Drop { .. } => "drop",
            FaultKind::Corrupt { .. } => "corrupt",
            FaultKind::Freeze { .. } => "freeze",
            FaultKind::ImuBias { .. } => "imu_bias",
            FaultKind::Gust { .. } => "gust",
            FaultKind::MotorLoss { .. } => "motor_loss",
            FaultKind::MassStep { .. } => "mass_step",
            FaultKind::CpuHog { .. } => "cpu_hog",
            FaultKind::MemoryPressure { .. } => "memory_pressure",
        }
    }

    pub fn layer(&self) -> Layer {
        match self.kind {
            FaultKind::Kill { process }
            | FaultKind::Stop { process, .. }
            | FaultKind::Hang { process, .. } => Layer::Process(process),
            FaultKind::Delay { topic, .. }
            | FaultKind::Drop { topic, .. }
            | FaultKind::Corrupt { topic, .. }
            | FaultKind::Freeze { topic, .. } => Layer::Topic(topic),
            FaultKind::ImuBias { .. }
            | FaultKind::Gust { .. }
            | FaultKind::MotorLoss { .. }
            | FaultKind::MassStep { .. } => Layer::Plant,
            FaultKind::CpuHog { .. } | FaultKind::MemoryPressure { .. } => Layer::Load,
        }
    }

    /// How long it lasts [s] (0: a step that stays, or a kill).
    pub fn duration_s(&self) -> f64 {
        match self.kind {
            FaultKind::Stop { duration_s, .. }
            | FaultKind::Hang { duration_s, .. }
            | FaultKind::Delay { duration_s, .. }
            | FaultKind::Drop { duration_s, .. }
            | FaultKind::Corrupt { duration_s, .. }
            | FaultKind::Freeze { duration_s, .. }
            | FaultKind::Gust { duration_s, .. }
            | FaultKind::CpuHog { duration_s, .. }
            | FaultKind::MemoryPressure { duration_s, .. } => duration_s,
            _ => 0.0,
        }
    }

    /// The process it targets, if any.
    pub fn process(&self) -> Option<Process> {
        match self.layer() {
            Layer::Process(p) => Some(p),
            _ => None,
        }
    }

    /// The topic it targets, if any.
    pub fn topic(&self) -> Option<Topic> {
        match self.layer() {
            Layer::Topic(t) => Some(t),
            _ => None,
        }
    }

    /// Whether the in-process flight can inject it (topic and plant faults).
    pub fn in_process(&self) -> bool {
        matches!(self.layer(), Layer::Topic(_) | Layer::Plant)
    }
}

/// The plant step at which a fault at `at_s` lands: the first at or after it.
pub fn fault_step(dt: f64, at_s: f64) -> u64 {
    (at_s / dt - 1e-9).ceil().max(0.0) as u64
}

/// A uniform number in [0, 1) from a step and a fault's index: the drop decision of a sample,
/// the same in every consumer and every run.
fn unit_hash(seq: u64, salt: u64) -> f64 {
    // SplitMix64's finaliser.
    let mut z = seq
        .wrapping_add(salt.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// A sample as a consumer sees it: its step, its timestamp, its value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    pub seq: u64,
    pub timestamp_ns: u64,
    pub value: T,
}

impl<T> Stamped<T> {
    pub fn new(seq: u64, timestamp_ns: u64, value: T) -> Self {
        Self {
            seq,
            timestamp_ns,
            value,
        }
    }
}

/// A value a corruption can poison with a NaN.
pub trait Poison {
    fn poison(&mut self);
}

impl Poison for vehicle::State {
    fn poison(&mut self) {
        self.p.x = f64::NAN;
    }
}
impl Poison for vehicle::ThrustVectorSp {
    fn poison(&mut self) {
        self.td = f64::NAN;
    }
}
impl Poison for hil_bridge::Command {
    fn poison(&mut self) {
        self.thrust = f64::NAN;
    }
}
/// An actuator command with the attitude loop's failsafe mode (the plant's port).
impl Poison for (hil_bridge::Command, u32) {
    fn poison(&mut self) {
        self.0.thrust = f64::NAN;
    }
}
impl Poison for vehicle::SensorSample {
    fn poison(&mut self) {
        self.accel.x = f64::NAN;
    }
}

/// The faults of one topic at one consumer: the same in-process and in a process.
/// No allocation per sample (the delay line is reserved up front).
#[derive(Debug, Clone)]
pub struct TopicFault<T> {
    windows: Vec<(u64, u64, FaultKind, u64)>,
    dt_ns: u64,
    line: std::collections::VecDeque<Stamped<T>>,
    frozen: Option<T>,
    stale_ts: Option<u64>,
    /// Backward: the last timestamp given out; repeat: the seq given out again and again.
    back_ts: Option<u64>,
    repeat_seq: Option<u64>,
    last: Option<(u64, u64)>,
}

impl<T: Copy + Poison> TopicFault<T> {
    /// The faults of `faults` on `topic`, for a flight with plant step `dt` [s].
    pub fn new(faults: &[Fault], topic: Topic, dt: f64) -> Self {
        let mut windows = Vec::new();
        let mut max_latency = 0.0f64;
        for (i, f) in faults.iter().enumerate() {
            if f.topic() != Some(topic) {
                continue;
            }
            let k0 = fault_step(dt, f.at_s);
            let k1 = fault_step(dt, f.at_s + f.duration_s());
            if let FaultKind::Delay { latency_s, .. } = f.kind {
                max_latency = max_latency.max(latency_s);
            }
            windows.push((k0, k1, f.kind, i as u64));
        }
        let cap = if max_latency > 0.0 {
            (max_latency / dt).ceil() as usize + 2
        } else {
            0
        };
        Self {
            windows,
            dt_ns: (dt * 1e9).round() as u64,
            line: std::collections::VecDeque::with_capacity(cap),
            frozen: None,
            stale_ts: None,
            back_ts: None,
            repeat_seq: None,
            last: None,
        }
    }

    /// Whether any fault is scheduled on this topic.
    pub fn any(&self) -> bool {
        !self.windows.is_empty()
    }

    /// What the consumer gets for the sample `s` (None: nothing arrives).
    #[inline]
    pub fn apply(&mut self, s: Stamped<T>) -> Option<Stamped<T>> {
        if self.windows.is_empty() {
            return Some(s);
        }
        let k = s.seq;
        let active = self.windows.iter().find(|w| k >= w.0 && k < w.1).copied();
        let prev = self.last;
        self.last = Some((s.seq, s.timestamp_ns));
        let Some((_, _, kind, salt)) = active else {
            self.frozen = None;
            self.stale_ts = None;
            self.back_ts = None;
            self.repeat_seq = None;
            if !self.line.is_empty() {
                // The delay ended: what was held is delivered late, in order, the newest wins.
                self.line.clear();
            }
            return Some(s);
        };
        match kind {
            FaultKind::Drop { rate, .. } => (unit_hash(k, salt) >= rate).then_some(s),
            FaultKind::Freeze { .. } => {
                let v = *self.frozen.get_or_insert(s.value);
                Some(Stamped { value: v, ..s })
            }
            FaultKind::Corrupt { how, .. } => {
                let mut out = s;
                match how {
                    Corruption::Nan => out.value.poison(),
                    Corruption::Stale => {
                        out.timestamp_ns = *self.stale_ts.get_or_insert(s.timestamp_ns);
                    }
                    Corruption::Backward => {
                        // Each 1 ms before the one given out before it: time runs backwards.
                        let base = self.back_ts.or(prev.map(|p| p.1)).unwrap_or(s.timestamp_ns);
                        out.timestamp_ns = base.saturating_sub(1_000_000);
                        self.back_ts = Some(out.timestamp_ns);
                    }
                    Corruption::Repeat => {
                        // The seq of the sample before the fault, again and again.
                        out.seq = *self.repeat_seq.get_or_insert(prev.map_or(s.seq, |p| p.0));
                    }
                }
                Some(out)
            }
            FaultKind::Delay { latency_s, .. } => {
                let lat = (latency_s * 1e9).round() as u64;
                if self.line.len() == self.line.capacity() {
                    self.line.pop_front();
                }
                self.line.push_back(s);
                // The newest held sample that is at least `latency` old by now.
                let now = s.timestamp_ns.max(k * self.dt_ns);
                let mut out = None;
                while let Some(f) = self.line.front() {
                    if f.timestamp_ns + lat <= now {
                        out = self.line.pop_front();
                    } else {
                        break;
                    }
                }
                out
            }
            _ => Some(s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(text: &str) -> Result<Vec<Fault>, FieldError> {
        let t: toml::Table = toml::from_str(text).unwrap();
        parse(&[t], 20.0)
    }

    #[test]
    fn every_kind_parses() {
        for text in [
            "at_s = 1.0\nkind = \"kill\"\nprocess = \"position_control\"",
            "at_s = 1.0\nkind = \"stop\"\nprocess = \"estimator\"\nduration_s = 0.5",
            "at_s = 1.0\nkind = \"delay\"\ntopic = \"state\"\nlatency_ms = 20\nduration_s = 1",
            "at_s = 1.0\nkind = \"drop\"\ntopic = \"actuator\"\nrate = 0.5\nduration_s = 1",
            "at_s = 1.0\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"nan\"\nduration_s = 1",
            "at_s = 1.0\nkind = \"freeze\"\ntopic = \"state\"\nduration_s = 1",
            "at_s = 1.0\nkind = \"imu_bias\"\naccel_m_s2 = [0.5, 0, 0]",
            "at_s = 1.0\nkind = \"gust\"\nvelocity_ned_m_s = [5, 0, 0]\nduration_s = 2",
            "at_s = 1.0\nkind = \"motor_loss\"\nrotor = 2\nthrust_ratio = 0.8",
            "at_s = 1.0\nkind = \"mass_step\"\nratio = 1.2",
            "at_s = 1.0\nkind = \"cpu_hog\"\nduration_s = 5",
            "at_s = 1.0\nkind = \"memory_pressure\"\nmib = 256\nduration_s = 5",
        ] {
            let f = one(text).unwrap_or_else(|e| panic!("{text}: {e:?}"));
            assert_eq!(f.len(), 1);
            assert!(text.contains(f[0].name()), "{text}");
        }
    }

    #[test]
    fn bad_entries_are_refused_naming_the_field() {
        for (text, field, says) in [
            ("at_s = 1.0\nkind = \"explode\"", "faults[0].kind", "unknown fault"),
            ("at_s = 1.0\nkind = \"kill\"\nprocess = \"nope\"", "faults[0].process", "unknown process"),
            ("at_s = 1.0\nkind = \"kill\"\nprocess = \"hil_bridge\"", "faults[0].process", "plant side"),
            ("at_s = 1.0\nkind = \"drop\"\ntopic = \"gains\"\nrate = 0.5\nduration_s = 1", "faults[0].topic", "unknown topic"),
            ("at_s = 1.0\nkind = \"drop\"\ntopic = \"state\"\nrate = -0.5\nduration_s = 1", "faults[0].rate", "must be in"),
            ("at_s = 1.0\nkind = \"drop\"\ntopic = \"state\"\nrate = nan\nduration_s = 1", "faults[0].rate", "finite"),
            ("at_s = 25.0\nkind = \"kill\"\nprocess = \"estimator\"", "faults[0].at_s", "outside the flight"),
            ("at_s = -1.0\nkind = \"kill\"\nprocess = \"estimator\"", "faults[0].at_s", "outside the flight"),
            ("at_s = 19.0\nkind = \"stop\"\nprocess = \"estimator\"\nduration_s = 2", "faults[0].duration_s", "after the flight"),
            ("at_s = 1.0\nkind = \"stop\"\nprocess = \"estimator\"\nduration_s = -2", "faults[0].duration_s", "positive"),
            ("at_s = 1.0\nkind = \"kill\"\nprocess = \"estimator\"\nrate = 1", "faults[0].rate", "unknown field"),
            ("at_s = 1.0\nkind = \"delay\"\ntopic = \"state\"\nlatency_ms = 900\nduration_s = 1", "faults[0].latency_ms", "must be in"),
            ("at_s = 1.0\nkind = \"motor_loss\"\nrotor = 5\nthrust_ratio = 0.5", "faults[0].rotor", "1..4"),
            ("at_s = 1.0\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"bits\"\nduration_s = 1", "faults[0].corrupt", "unknown corruption"),
            ("kind = \"kill\"\nprocess = \"estimator\"", "faults[0].at_s", "missing"),
        ] {
            let e = one(text).expect_err(text);
            assert_eq!(e.field, field, "{text}: {e:?}");
            assert!(e.reason.contains(says), "{text}: {e:?}");
        }
    }

    fn s(k: u64) -> Stamped<vehicle::State> {
        let mut x = vehicle::State::at_rest(nalgebra::Vector3::zeros());
        x.p.x = k as f64;
        Stamped {
            seq: k,
            timestamp_ns: k * 1_000_000,
            value: x,
        }
    }

    fn injector(text: &str) -> TopicFault<vehicle::State> {
        TopicFault::new(&one(text).unwrap(), Topic::State, 1e-3)
    }

    #[test]
    fn drops_are_deterministic_and_at_their_rate() {
        let mut a =
            injector("at_s = 1.0\nkind = \"drop\"\ntopic = \"state\"\nrate = 0.3\nduration_s = 10");
        let mut b = a.clone();
        let got_a: Vec<bool> = (0..20_000).map(|k| a.apply(s(k)).is_some()).collect();
        let got_b: Vec<bool> = (0..20_000).map(|k| b.apply(s(k)).is_some()).collect();
        assert_eq!(got_a, got_b);
        assert!(
            got_a[..1000].iter().all(|x| *x),
            "nothing dropped before the fault"
        );
        assert!(
            got_a[11_000..].iter().all(|x| *x),
            "nothing dropped after it"
        );
        let lost = got_a[1000..11_000].iter().filter(|x| !**x).count();
        assert!(
            (2700..3300).contains(&lost),
            "{lost} of 10000 lost at rate 0.3"
        );
    }

    #[test]
    fn freeze_delay_and_corruptions_do_what_they_say() {
        let mut f =
            injector("at_s = 0.01\nkind = \"freeze\"\ntopic = \"state\"\nduration_s = 0.01");
        let out: Vec<_> = (0..30).map(|k| f.apply(s(k)).unwrap()).collect();
        assert_eq!(
            out[15].value.p.x, 10.0,
            "stuck at the first sample of the fault"
        );
        assert_eq!(out[15].seq, 15, "seq goes on");
        assert_eq!(out[25].value.p.x, 25.0, "released after");

        let mut d = injector(
            "at_s = 0.01\nkind = \"delay\"\ntopic = \"state\"\nlatency_ms = 5\nduration_s = 0.02",
        );
        let out: Vec<_> = (0..40).map(|k| d.apply(s(k))).collect();
        assert!(out[9].is_some_and(|x| x.seq == 9));
        assert!(out[12].is_none(), "nothing 5 ms old yet");
        assert_eq!(out[20].unwrap().seq, 15, "5 steps late");
        assert_eq!(out[35].unwrap().seq, 35, "on time after");

        let mut n = injector("at_s = 0.01\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"nan\"\nduration_s = 0.01");
        let out: Vec<_> = (0..30).map(|k| n.apply(s(k)).unwrap()).collect();
        assert!(out[12].value.p.x.is_nan() && out[25].value.p.x.is_finite());

        let mut r = injector("at_s = 0.01\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"repeat\"\nduration_s = 0.01");
        let out: Vec<_> = (0..30).map(|k| r.apply(s(k)).unwrap()).collect();
        assert_eq!(
            (out[10].seq, out[12].seq, out[19].seq, out[20].seq),
            (9, 9, 9, 20)
        );

        let mut b = injector("at_s = 0.01\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"backward\"\nduration_s = 0.01");
        let out: Vec<_> = (0..30).map(|k| b.apply(s(k)).unwrap()).collect();
        assert_eq!(out[10].timestamp_ns, 8_000_000);
        assert_eq!(
            out[12].timestamp_ns, 6_000_000,
            "backwards, each 1 ms before the last"
        );
        assert_eq!(out[20].timestamp_ns, 20_000_000);

        let mut st = injector("at_s = 0.01\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"stale\"\nduration_s = 0.01");
        let out: Vec<_> = (0..30).map(|k| st.apply(s(k)).unwrap()).collect();
        assert_eq!(out[15].timestamp_ns, 10_000_000);
        assert_eq!(out[15].seq, 15);
    }
}
