//! The bridge's logic, without I/O: frames from PX4 in, the inner loop's rate setpoints in,
//! time in; MAVLink messages and events out. The processes (`mavlink_bridge`, `px4_sim`) move
//! the bytes and the shared-memory samples; everything that decides — who PX4 is, whether the
//! link is up, which command is outstanding and what PX4 answered, when offboard may be asked
//! for, when the flight starts and ends, how thrust is normalised — is here, and tested without
//! sockets.
//!
//! The sequence (PX4's offboard rules, docs.px4.io "Offboard Mode"):
//! 1. heartbeat at 1 Hz as an onboard controller, from the start;
//! 2. PX4 found from its heartbeat (an autopilot; `target_system` if set); its streams
//!    requested with MAV_CMD_SET_MESSAGE_INTERVAL, each COMMAND_ACK checked;
//! 3. a setpoint stream of the bridge's own (zero rates, zero thrust) while not flying, so PX4
//!    may switch to offboard; offboard (MAV_CMD_DO_SET_MODE, custom main mode 6) is asked for
//!    only after that stream has run more than 1 s; then arming (MAV_CMD_COMPONENT_ARM_DISARM);
//! 4. the flight starts when PX4's heartbeat says armed and offboard: from then on PX4's
//!    estimate goes to the chain as `state` and the inner loop's `rate_thrust_sp` becomes the
//!    stream;
//! 5. link lost (no frame from PX4 within the link timeout): the stream stops, so PX4's own
//!    offboard-loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) acts; when frames come back, the
//!    stream resumes — offboard is not asked for again by itself (PX4's failsafe has taken
//!    over; re-engaging is the operator's call);
//! 6. after the flight's duration: land (or hold, or nothing) as the deployment says;
//! 7. hand-over: when the chain cannot fly PX4 — the state it is given lost or stuck (it flies
//!    blind), a process of it silent, a limit breach latched, the motors stopped or zero
//!    thrust while PX4 says it is airborne, PX4's estimate stream stopped — the stream stops
//!    and PX4 is asked into its own mode (`[mavlink] on_failsafe`: AUTO.LAND, AUTO.LOITER,
//!    or none: PX4's offboard-loss failsafe). PX4 leaving offboard by itself (its failsafe, the
//!    pilot's switch) ends the stream the same way. Thrust 0 never goes to a PX4 that says it
//!    is airborne (EXTENDED_SYS_STATE; no landed state heard counts as airborne). A hand-over
//!    ends the judged flight; flying again takes a ground station's `offboard`.

use std::collections::VecDeque;
use std::time::Duration;

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage,
    MavModeFlag, MavResult, MavSeverity, MavState, MavType, PositionTargetTypemask,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavlinkVersion;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use runtime::deployment::{AtEnd, EstimateSource, Mavlink, OnFailsafe};
use shared_types::RateThrustSetpoint;
use vehicle::State;

pub use shared_types::px4::{
    main_mode, mode_name, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_SUB_AUTO_LAND, PX4_SUB_AUTO_LOITER,
};

mod commands;
mod estimate;
mod receive;
pub use estimate::{odometry_state, quaternion, EstimateRefused};
/// The chain silent this long while flying (no `rate_thrust_sp`): a process of it is dead
/// or stopped [s]. The attitude loop publishes at its own rate even without a state (its own
/// clock, blind flight), so only a dead or stopped inner loop — or everything before it in
/// lockstep — falls silent; 0.25 s is 25 periods of the slowest stream (100 Hz), far beyond
/// the 20 ms a loaded machine delays a real-time loop, and leaves half of the 0.5 s
/// hand-over budget for PX4's answer to the mode command.
pub const CHAIN_TIMEOUT_S: f64 = 0.25;
/// The chain's "blind" counts only once the bridge's estimates have flowed this long [s]: a
/// chain that still flies blind then refuses what it is given (stuck, jumped); right after
/// the link came back it has not yet seen a state.
pub const BLIND_AFTER_ESTIMATES_S: f64 = CHAIN_TIMEOUT_S;
/// The chain's "blind" is believed only when it lasts this long while PX4's estimates keep
/// coming (each within two of their periods) [s]: a chain that refuses a stuck estimate stays
/// blind; one that went blind in a gap of the stream leaves it with the next estimate, and a
/// setpoint computed in between is not a reason to hand over.
pub const BLIND_PERSIST_S: f64 = 0.1;
/// EXTENDED_SYS_STATE (PX4's landed state) asked for at this rate [Hz].
pub const LANDED_STATE_HZ: f64 = 10.0;
/// The deployment's own offboard, refused (PX4 refuses it until its estimate is valid after
/// boot), is asked again [`AUTO_RETRY`] later, this many times in all; then given up with
/// PX4's reason. A refused arming is never asked again by the bridge itself.
pub const AUTO_OFFBOARD_TRIES: u32 = 10;
/// How long the bridge's stream must have run before offboard is asked for [s].
pub const STREAM_BEFORE_OFFBOARD_S: f64 = 1.0;
/// A command unanswered this long is sent again, up to [`COMMAND_TRIES`] times.
pub const COMMAND_TIMEOUT: Duration = Duration::from_millis(500);
pub const COMMAND_TRIES: u32 = 3;
/// The hover-thrust estimate's time constant [s].
pub const HOVER_TAU_S: f64 = 2.0;
/// The deployment's own offboard or arming, refused, is asked for again after this.
pub const AUTO_RETRY: Duration = Duration::from_secs(2);
/// A ground station's command not sent to PX4 by then is dropped (the ground link gives up
/// after 5 s; a late arming is worse than none).
pub const REQUEST_EXPIRY: Duration = Duration::from_secs(4);

/// PX4 leaving offboard for the mode of a land or hold asked for at most this long before
/// is that request's doing: sent within [`REQUEST_EXPIRY`], acknowledged and in PX4's next
/// heartbeats within a second. A failsafe into the same mode later is reported as one.
pub const ASKED_WITHIN: Duration = Duration::from_secs(6);
/// Height above the flight's start from which the vehicle counts as airborne (the hover
/// thrust is estimated only then) [m]: the identification manoeuvre's too.
pub use flight::identify::AIRBORNE_M;

/// What the bridge is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Phase {
    /// No heartbeat from PX4 yet.
    WaitPx4 = 0,
    /// PX4 known; the bridge's own setpoint stream runs; waiting for armed + offboard.
    Idle = 1,
    /// Armed and offboard: PX4's estimate goes to the chain, its setpoints to PX4.
    Flying = 2,
    /// The flight's duration is over (or PX4 disarmed during it).
    Ended = 3,
    /// The chain could not fly PX4 (or PX4 left offboard): the stream stopped, PX4 flies
    /// in its own mode; a ground station's `offboard` flies again.
    HandedOver = 4,
}

/// A command for PX4.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Request {
    /// MAV_CMD_SET_MESSAGE_INTERVAL: message id at a rate [Hz].
    Interval {
        id: u32,
        hz: f64,
    },
    Offboard,
    Arm,
    Disarm,
    Land,
    Hold,
    /// MAV_CMD_DO_SET_MODE AUTO.LAND (the hand-over's land: a mode PX4 flies, where
    /// MAV_CMD_NAV_LAND is a mission item).
    AutoLand,
}

impl std::fmt::Display for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Request::Interval { id, hz } => write!(f, "message {id} at {hz} Hz"),
            Request::Offboard => write!(f, "offboard mode"),
            Request::Arm => write!(f, "arming"),
            Request::Disarm => write!(f, "disarming"),
            Request::Land => write!(f, "land"),
            Request::Hold => write!(f, "hold"),
            Request::AutoLand => write!(f, "AUTO.LAND"),
        }
    }
}

impl From<shared_types::VehicleCommandKind> for Request {
    fn from(k: shared_types::VehicleCommandKind) -> Self {
        use shared_types::VehicleCommandKind as K;
        match k {
            K::Arm => Request::Arm,
            K::Disarm => Request::Disarm,
            K::Offboard => Request::Offboard,
            K::Land => Request::Land,
            K::Hold => Request::Hold,
        }
    }
}

impl Request {
    fn command(&self) -> (MavCmd, [f32; 7]) {
        let nan = f32::NAN;
        match *self {
            Request::Interval { id, hz } => (
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, (1e6 / hz) as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            Request::Offboard => (
                MavCmd::MAV_CMD_DO_SET_MODE,
                [
                    MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                    PX4_MAIN_OFFBOARD as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            ),
            Request::Hold => (
                MavCmd::MAV_CMD_DO_SET_MODE,
                [
                    MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                    PX4_MAIN_AUTO as f32,
                    PX4_SUB_AUTO_LOITER as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            ),
            Request::AutoLand => (
                MavCmd::MAV_CMD_DO_SET_MODE,
                [
                    MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                    PX4_MAIN_AUTO as f32,
                    PX4_SUB_AUTO_LAND as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            ),
            Request::Arm => (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            Request::Disarm => (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            Request::Land => (
                MavCmd::MAV_CMD_NAV_LAND,
                [0.0, 0.0, 0.0, nan, nan, nan, nan],
            ),
        }
    }
}

/// What the bridge wants done.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A message for PX4.
    Send(MavMessage),
    /// A fresh estimate of PX4's (NED/FRD), with PX4's time of it [ns of PX4's boot clock].
    Estimate {
        state: State,
        px4_time_ns: u64,
    },
    /// Armed and offboard: the flight starts now.
    FlightStarted,
    /// The flight is over: its duration flown (`early` `None`), or ended before by PX4 (a
    /// disarm) or by a hand-over to PX4 (why, and when).
    FlightEnded {
        early: Option<String>,
    },
    /// The chain could not fly PX4: the stream stopped and PX4 was handed the vehicle (why,
    /// and what PX4 was asked to do). The judged flight ends here.
    HandedOver(String),
    Info(String),
    Warn(String),
    /// PX4 accepted a request.
    Accepted(Request),
    /// PX4 refused a request (or never answered), with PX4's result code and reason.
    Refused {
        request: Request,
        reason: String,
    },
}

/// PX4 as heard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4 {
    pub system_id: u8,
    pub component_id: u8,
    pub armed: bool,
    pub custom_mode: u32,
    pub version: MavlinkVersion,
    /// EXTENDED_SYS_STATE's landed state, once PX4 sent one.
    pub landed_state: Option<MavLandedState>,
}

impl Px4 {
    /// Armed and not known to be on the ground: PX4's landed state says in air, taking off or
    /// landing, or PX4 never said (then airborne is the safe assumption).
    pub fn airborne(&self) -> bool {
        self.armed && self.landed_state != Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    }
}

struct InFlight {
    request: Request,
    command: MavCmd,
    params: [f32; 7],
    sent_at: Duration,
    tries: u32,
    /// A ground station's (its refusal goes back to it; the bridge's own are retried or
    /// given up by the bridge).
    ground: bool,
}

/// How early (a share of the stream's period) a setpoint may come and still go
/// ([`Bridge::due`]): the inner loop's jitter on a loaded machine.
const SP_EARLY: f64 = 0.3;
/// The most setpoints the thinned stream sends back to back after a pause ([`Bridge::due`]):
/// one late setpoint and the next on time. A thinned stream's bytes over any window W stay
/// within (SP_BURST + SP_EARLY + W·setpoint_hz) messages, which a serial link is sized for.
/// A stream at the inner loop's rate is not thinned ([`Bridge::setpoint_due`]): its bound is
/// the loop's, one setpoint per estimate — a backlog of estimates after a link hiccup goes out
/// as a burst as long as the backlog.
const SP_BURST: f64 = 2.0;

/// How long after PX4 accepted offboard or arming a heartbeat saying otherwise is taken as
/// built before the change (PX4's commander changes its state within one of its cycles,
/// milliseconds; its heartbeat comes once a second, so the next one is the truth).
pub const ACK_GRACE: Duration = Duration::from_millis(500);

/// PX4's accepted state, until a heartbeat agrees ([`ACK_GRACE`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Acked {
    at: Duration,
    armed: Option<bool>,
    mode: Option<u32>,
}

/// Counters beyond the framing's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    /// Frames from another system than PX4's.
    pub foreign: u64,
    /// Payloads that did not decode, or estimates refused (non-finite, a frame we cannot
    /// read).
    pub undecodable: u64,
    pub setpoints_sent: u64,
    /// Rate setpoints from the chain refused (non-finite).
    pub setpoints_refused: u64,
    /// Rate setpoints from the chain not sent because the stream was not due
    /// (`setpoint_hz` below the attitude rate, or a burst after a pause).
    pub setpoints_not_due: u64,
    /// Rate setpoints from the chain not sent because it flew blind (no state).
    pub setpoints_blind: u64,
    pub commands_refused: u64,
    /// Heartbeats not taken: built before a state PX4 had just accepted ([`ACK_GRACE`]).
    pub stale_heartbeats: u64,
}

/// The bridge.
pub struct Bridge {
    cfg: Mavlink,
    /// T that holds hover in the controller's model, m̂ g [N]: thrust is normalised against it.
    hover_thrust_n: f64,
    duration: Duration,
    pub phase: Phase,
    pub px4: Option<Px4>,
    last_rx: Option<Duration>,
    pub link_up: bool,
    queue: VecDeque<Request>,
    inflight: Option<InFlight>,
    stream_since: Option<Duration>,
    last_sp: Option<Duration>,
    /// The stream's budget ([`Bridge::due`]): setpoints it may send now, and when it was
    /// last refilled [s].
    sp_budget: Option<(f64, f64)>,
    /// The inner loop's rate [Hz], when known ([`Bridge::with_inner_loop_hz`]).
    inner_loop_hz: Option<f64>,
    rate_window: (Duration, u64),
    pub setpoint_rate_hz: f64,
    last_heartbeat: Option<Duration>,
    offboard_asked: bool,
    arm_asked: bool,
    lpn: Option<(Duration, u64, Vector3<f64>, Vector3<f64>)>,
    att: Option<(Duration, u64, UnitQuaternion<f64>, Vector3<f64>)>,
    pub last_estimate: Option<Duration>,
    /// The normalised thrust that holds hover.
    pub hover: f64,
    last_thrust_norm: f64,
    last_imu: Option<Duration>,
    hover_means: Option<(f64, f64)>,
    /// HIGHRES_IMU's specific force (FRD) and when it came: the estimate's acceleration.
    imu: Option<(Duration, Vector3<f64>)>,
    pub flight_start: Option<Duration>,
    status_text: Option<(Duration, String)>,
    /// What PX4 last accepted (offboard, arming) and when: heartbeats contradicting it within
    /// [`ACK_GRACE`] were built before PX4's state changed ([`Bridge::on_message`]).
    acked: Option<Acked>,
    pub counters: BridgeCounters,
    pub last_refusal: String,
    warned_frame: bool,
    /// The time of the last call (for retries scheduled from answers).
    now: Duration,
    retry_at: Option<Duration>,
    /// Requests with the time they were queued (ground stations' expire).
    queued_at: VecDeque<(Duration, bool)>,
    /// The estimate's last height and the flight's start height (NED z) [m].
    last_z: Option<f64>,
    start_z: Option<f64>,
    /// What the setpoint stream carries.
    pub stream: Stream,
    /// The position stream's target while not flying (PX4's local NED) [m].
    pub hold: Vector3<f64>,
    /// Why the vehicle was last handed to PX4 ([`Phase::HandedOver`]).
    pub handed_over: Option<String>,
    /// The last request that takes PX4 out of offboard (land, hold) and when, so that PX4
    /// leaving offboard for it within [`ASKED_WITHIN`] is reported as asked, not as its
    /// failsafe or the pilot's switch. Forgotten when a flight starts.
    asked_out: Option<(Request, Duration)>,
    /// The chain's last rate setpoint [since start].
    last_chain_sp: Option<Duration>,
    /// Since when the estimates flow without a gap longer than the estimate timeout.
    estimates_since: Option<Duration>,
    /// The deployment's own offboard requests PX4 refused so far.
    offboard_refusals: u32,
    /// ODOMETRY's reset counter last seen, and the offset that keeps the chain's position
    /// continuous across PX4's estimator resets (chain = PX4 + offset) [m].
    reset_counter: Option<u8>,
    pub p_offset: Vector3<f64>,
    /// The last estimate given to the chain (its frame), for the re-anchoring.
    last_out: Option<(Duration, Vector3<f64>, Vector3<f64>)>,
    /// PX4 estimator resets re-anchored.
    pub resets: u64,
    /// When the link last came up (PX4 found, or frames again after a loss).
    link_back_at: Option<Duration>,
    /// Since when the chain flies blind on estimates that keep coming.
    blind_since: Option<Duration>,
}

/// The setpoint stream's kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// SET_ATTITUDE_TARGET: body rates and normalised thrust (quadstack's laws fly PX4).
    Attitude,
    /// SET_POSITION_TARGET_LOCAL_NED: position, velocity and acceleration (PX4's own
    /// controllers fly a trajectory; the simulator's offboard link).
    Position,
}

impl Bridge {
    /// Whether the bridge asks for offboard and arming by itself (the configuration's
    /// `auto_offboard` and `auto_arm`), from now on: a simulator that arms only once PX4's
    /// estimator has converged turns it on then.
    pub fn set_auto_engage(&mut self, on: bool) {
        self.cfg.auto_offboard = on;
        self.cfg.auto_arm = on;
    }

    /// The inner loop's rate (the deployment's attitude rate): a stream at that rate is not
    /// thinned ([`Bridge::setpoint_due`]).
    pub fn with_inner_loop_hz(mut self, hz: f64) -> Self {
        self.inner_loop_hz = Some(hz);
        self
    }

    /// A bridge for `cfg`, normalising thrust against `hover_thrust_n` (m̂ g), ending the
    /// flight after `duration`.
    pub fn new(cfg: Mavlink, hover_thrust_n: f64, duration: Duration) -> Self {
        Self {
            hover: cfg.hover_thrust,
            cfg,
            hover_thrust_n,
            duration,
            phase: Phase::WaitPx4,
            px4: None,
            last_rx: None,
            link_up: false,
            queue: VecDeque::new(),
            inflight: None,
            stream_since: None,
            last_sp: None,
            sp_budget: None,
            inner_loop_hz: None,
            rate_window: (Duration::ZERO, 0),
            setpoint_rate_hz: 0.0,
            last_heartbeat: None,
            offboard_asked: false,
            arm_asked: false,
            lpn: None,
            att: None,
            last_estimate: None,
            last_thrust_norm: 0.0,
            last_imu: None,
            hover_means: None,
            imu: None,
            flight_start: None,
            status_text: None,
            acked: None,
            counters: BridgeCounters::default(),
            last_refusal: String::new(),
            warned_frame: false,
            now: Duration::ZERO,
            retry_at: None,
            queued_at: VecDeque::new(),
            last_z: None,
            start_z: None,
            stream: Stream::Attitude,
            hold: Vector3::zeros(),
            handed_over: None,
            asked_out: None,
            last_chain_sp: None,
            estimates_since: None,
            offboard_refusals: 0,
            reset_counter: None,
            p_offset: Vector3::zeros(),
            last_out: None,
            resets: 0,
            link_back_at: None,
            blind_since: None,
        }
    }

    /// The vehicle to PX4: the stream stops (on_setpoint and the idle stream send nothing
    /// outside [`Phase::Flying`] and [`Phase::Idle`]) and PX4 is asked into the mode of
    /// `on_failsafe`, first in the queue. Only from a flight.
    fn hand_over(&mut self, why: &str, ask: bool, out: &mut Vec<Event>) {
        if self.phase != Phase::Flying {
            return;
        }
        self.phase = Phase::HandedOver;
        let asked = match (ask, self.cfg.on_failsafe) {
            (false, _) => "PX4 keeps its mode",
            (true, OnFailsafe::Land) => {
                self.own_first(Request::AutoLand);
                "PX4 asked into AUTO.LAND"
            }
            (true, OnFailsafe::Loiter) => {
                self.own_first(Request::Hold);
                "PX4 asked into AUTO.LOITER"
            }
            (true, OnFailsafe::StopStream) => "PX4's offboard-loss failsafe acts (COM_OF_LOSS_T)",
        };
        let text = format!(
            "handed over to PX4: {why}; the setpoint stream stops, {asked}; `gcs offboard` flies again"
        );
        self.handed_over = Some(text.clone());
        out.push(Event::HandedOver(text));
    }

    /// quadstack is stopping (a signal: the supervisor ends the flight because a process of
    /// the chain died, or the service is stopped): a flight in progress goes to PX4 as on a
    /// chain failure (`on_failsafe`: AUTO.LAND by default), not to PX4's offboard-loss
    /// timeout. Nothing outside a flight.
    pub fn stopping(&mut self, out: &mut Vec<Event>) {
        self.hand_over("quadstack is stopping", true, out);
    }

    /// The bridge's own command, first in line (the hand-over's mode).
    fn own_first(&mut self, r: Request) {
        self.queue.push_front(r);
        self.queued_at.push_front((self.now, false));
    }

    /// Queue a ground station's command for PX4 (one is outstanding at a time, as PX4
    /// expects): disarm goes to the front; one not sent within [`REQUEST_EXPIRY`] is dropped
    /// and reported.
    pub fn request(&mut self, r: Request) {
        match r {
            Request::Land | Request::AutoLand | Request::Hold => {
                self.asked_out = Some((r, self.now))
            }
            Request::Offboard => self.asked_out = None,
            _ => {}
        }
        if r == Request::Offboard && self.phase == Phase::HandedOver {
            // Flying again: the idle stream first (PX4 takes offboard only on a running
            // stream), then offboard as asked.
            self.phase = Phase::Idle;
        }
        if r == Request::Disarm {
            self.queue.push_front(r);
            self.queued_at.push_front((self.now, true));
        } else {
            self.queue.push_back(r);
            self.queued_at.push_back((self.now, true));
        }
    }

    /// Queue the bridge's own command (streams, the deployment's offboard and arming, the
    /// end): it does not expire.
    fn own(&mut self, r: Request) {
        self.queue.push_back(r);
        self.queued_at.push_back((self.now, false));
    }

    /// Whether a command is queued or waiting for its answer.
    pub fn busy(&self) -> bool {
        self.inflight.is_some() || !self.queue.is_empty()
    }

    /// Whether the estimate is stale (none yet, or older than the estimate timeout).
    pub fn estimate_stale(&self, now: Duration) -> bool {
        self.last_estimate
            .is_none_or(|t| now.saturating_sub(t).as_secs_f64() > self.cfg.estimate_timeout_s)
    }

    /// The thrust normalisation (PX4's MPC_THR_HOVER convention): the controller's hover thrust
    /// m̂ g maps to the normalised thrust h that holds hover, and the rest along PX4's thrust
    /// curve — linear, u = h · T / (m̂ g), or with the rotors' speed linear in the output
    /// (`thrust_curve_idle_speed` s, r = s/(1 − s)): T/(m̂ g) = ((r + u)/(r + h))², so
    /// u = (r + h) √(T/(m̂ g)) − r. A linear map on such rotors gives the law 2h/(r + h) times
    /// its designed vertical gain at hover (1.73× on the Iris through PX4 SITL).
    /// In [0, 1].
    pub fn normalise(&self, thrust_n: f64) -> f64 {
        let x = (thrust_n / self.hover_thrust_n).max(0.0);
        let u = match self.idle_ratio() {
            None => self.hover * x,
            Some(r) => (r + self.hover) * x.sqrt() - r,
        };
        u.clamp(0.0, 1.0)
    }

    /// r = s/(1 − s) of the thrust curve, if it is not linear.
    pub(crate) fn idle_ratio(&self) -> Option<f64> {
        self.cfg.thrust_curve_idle_speed.map(|s| s / (1.0 - s))
    }

    fn header_ids(&self) -> (u8, u8) {
        self.px4.map_or((0, 0), |p| (p.system_id, p.component_id))
    }

    fn time_boot_ms(now: Duration) -> u32 {
        now.as_millis() as u32
    }

    fn attitude_target(&self, now: Duration, rates: [f32; 3], thrust: f32) -> MavMessage {
        let (ts, tc) = self.header_ids();
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: Self::time_boot_ms(now),
            q: [1.0, 0.0, 0.0, 0.0],
            body_roll_rate: rates[0],
            body_pitch_rate: rates[1],
            body_yaw_rate: rates[2],
            thrust,
            target_system: ts,
            target_component: tc,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
            ..SET_ATTITUDE_TARGET_DATA::DEFAULT
        })
    }

    /// The attitude interface: PX4's attitude loop flies `q` (FRD body to NED) with the
    /// normalised thrust; the body rates are ignored.
    fn attitude_target_q(&self, now: Duration, q: &UnitQuaternion<f64>, thrust: f32) -> MavMessage {
        let (ts, tc) = self.header_ids();
        let q = q.quaternion();
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: Self::time_boot_ms(now),
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            thrust,
            target_system: ts,
            target_component: tc,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
            ..SET_ATTITUDE_TARGET_DATA::DEFAULT
        })
    }

    fn position_target(
        &self,
        now: Duration,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        a: &Vector3<f64>,
    ) -> MavMessage {
        let (ts, tc) = self.header_ids();
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: Self::time_boot_ms(now),
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            vx: v.x as f32,
            vy: v.y as f32,
            vz: v.z as f32,
            afx: a.x as f32,
            afy: a.y as f32,
            afz: a.z as f32,
            yaw: 0.0,
            yaw_rate: 0.0,
            target_system: ts,
            target_component: tc,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            // Position, velocity and acceleration all used (feed-forward), yaw held at 0.
            type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        })
    }

    /// The trajectory's reference (PX4's local NED): forwarded as
    /// SET_POSITION_TARGET_LOCAL_NED while flying, the link up and the stream due. A
    /// non-finite reference is refused and counted.
    pub fn on_position(
        &mut self,
        now: Duration,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        a: &Vector3<f64>,
    ) -> Option<MavMessage> {
        if self.phase != Phase::Flying || !self.link_up {
            return None;
        }
        if !p
            .iter()
            .chain(v.iter())
            .chain(a.iter())
            .all(|x| x.is_finite())
        {
            self.counters.setpoints_refused += 1;
            return None;
        }
        if !self.due(now) {
            return None;
        }
        let m = self.position_target(now, &(p - self.p_offset), v, a);
        self.count_sent(now);
        Some(m)
    }

    fn count_sent(&mut self, now: Duration) {
        self.counters.setpoints_sent += 1;
        self.last_sp = Some(now);
        if self.stream_since.is_none() {
            self.stream_since = Some(now);
        }
        let (start, n) = self.rate_window;
        if now.saturating_sub(start) >= Duration::from_secs(1) {
            self.setpoint_rate_hz = n as f64 / now.saturating_sub(start).as_secs_f64();
            self.rate_window = (now, 1);
        } else {
            self.rate_window = (start, n + 1);
        }
    }

    /// Whether a setpoint may go now: a budget refilled at `setpoint_hz` (a token bucket),
    /// so the stream averages at most `setpoint_hz` however fast the inner loop runs (at half
    /// the attitude rate every other setpoint goes), while jitter costs no setpoint: one up to
    /// [`SP_EARLY`] of a period early still goes, and after a late one (the chain or the link
    /// paused) the next goes even if it follows closely, up to [`SP_BURST`] in a row. A
    /// schedule that restarts after every late setpoint dropped the one after it: with the
    /// stream at the attitude rate, 5% of the setpoints on a loaded machine.
    fn due(&mut self, now: Duration) -> bool {
        let hz = self.cfg.setpoint_hz;
        let t = now.as_secs_f64();
        let (budget, at) = self.sp_budget.unwrap_or((1.0, t));
        let budget = (budget + (t - at).max(0.0) * hz).min(SP_BURST);
        let go = budget >= 1.0 - SP_EARLY;
        self.sp_budget = Some((if go { budget - 1.0 } else { budget }, t));
        go
    }

    /// Whether the inner loop's setpoint goes: every one when the loop runs no faster than
    /// the stream (`setpoint_hz` = the attitude rate, the default) — the loop's own pace
    /// bounds the stream then, and thinning it would only drop setpoints to jitter — else
    /// the stream's budget ([`Bridge::due`]) thins it to `setpoint_hz`.
    fn setpoint_due(&mut self, now: Duration) -> bool {
        self.inner_loop_hz
            .is_some_and(|hz| hz <= self.cfg.setpoint_hz)
            || self.due(now)
    }

    /// The inner loop's setpoint: forwarded as SET_ATTITUDE_TARGET while flying, the link up
    /// and the stream due (at most `setpoint_hz`). Non-finite setpoints are refused and
    /// counted. A chain that cannot fly (blind, a latched breach) hands the vehicle over, and
    /// so does a zero thrust (or the motors off) while PX4 says it is airborne: that is never
    /// sent.
    pub fn on_setpoint(
        &mut self,
        now: Duration,
        sp: &RateThrustSetpoint,
        out: &mut Vec<Event>,
    ) -> Option<MavMessage> {
        self.on_setpoint_as(now, sp, None, out)
    }

    /// [`Bridge::on_setpoint`] on the rate interface (`attitude` `None`: PX4's rate loop flies
    /// the body rates) or the attitude interface (`Some(q)`: PX4's attitude loop flies the
    /// attitude `q`, the inner loop's rates unused), with every rule of the rate interface.
    pub fn on_setpoint_as(
        &mut self,
        now: Duration,
        sp: &RateThrustSetpoint,
        attitude: Option<&UnitQuaternion<f64>>,
        out: &mut Vec<Event>,
    ) -> Option<MavMessage> {
        self.now = self.now.max(now);
        self.last_chain_sp = Some(now);
        if self.phase != Phase::Flying || !self.link_up {
            return None;
        }
        if !(sp.rates_frd_rad_s.iter().all(|r| r.is_finite())
            && sp.thrust_n.is_finite()
            && attitude.is_none_or(|q| q.coords.iter().all(|c| c.is_finite())))
        {
            self.counters.setpoints_refused += 1;
            return None;
        }
        let airborne = self.px4.is_some_and(|p| p.airborne());
        let estimates_flow = self
            .estimates_since
            .is_some_and(|t| now.saturating_sub(t).as_secs_f64() >= BLIND_AFTER_ESTIMATES_S);
        let motors_off = sp.failsafe == flight::failsafe::Mode::MotorsOff as u32;
        let delivered = self
            .last_estimate
            .is_some_and(|t| now.saturating_sub(t).as_secs_f64() <= 2.0 / self.cfg.estimate_hz);
        if sp.flags & shared_types::CHAIN_BLIND != 0 && estimates_flow && delivered {
            self.blind_since.get_or_insert(now);
        } else {
            self.blind_since = None;
        }
        if sp.flags & shared_types::CHAIN_BLIND != 0 {
            // Blind flight is PX4's to fly, not ours: a setpoint computed without a state is
            // never sent (PX4 holds the last one until the estimate is back, or the
            // hand-over below, or its own offboard-loss failsafe).
            self.counters.setpoints_blind += 1;
        }
        if self
            .blind_since
            .is_some_and(|t| now.saturating_sub(t).as_secs_f64() >= BLIND_PERSIST_S)
        {
            self.hand_over(
                "the chain flies blind on PX4's estimate (refused: stuck or jumped)",
                true,
                out,
            );
            return None;
        }
        if sp.flags & shared_types::CHAIN_BLIND != 0 {
            return None;
        }
        if sp.flags & shared_types::CHAIN_BREACH != 0 {
            self.hand_over("a limit breach is latched", true, out);
            return None;
        }
        // The law's thrust, not the output: on a rotor-speed curve output 0 is the rotors'
        // idle speed, which a law asking for little thrust may well get.
        if airborne && (motors_off || sp.thrust_n <= 0.0) {
            self.hand_over(
                "the chain commands the motors off (zero thrust) while PX4 says it is airborne",
                true,
                out,
            );
            return None;
        }
        if !self.setpoint_due(now) {
            self.counters.setpoints_not_due += 1;
            return None;
        }
        let u = self.normalise(sp.thrust_n);
        self.last_thrust_norm = u;
        let r = sp.rates_frd_rad_s;
        let m = match attitude {
            None => self.attitude_target(now, [r[0] as f32, r[1] as f32, r[2] as f32], u as f32),
            Some(q) => self.attitude_target_q(now, q, u as f32),
        };
        self.count_sent(now);
        Some(m)
    }
}

/// The plant step of an estimate at flight time `t_ns` (steps of `dt_ns`, one per estimate
/// at the estimate rate): the nearest step, or the step after the last one if that is at most
/// ¾ of a step ahead of the estimate's time — so estimates arriving with jitter around a
/// step's edge each get a step of their own and the step count keeps to the clock; `None`
/// for a second estimate within one step.
pub fn step_of(t_ns: u64, dt_ns: u64, last: Option<u64>) -> Option<u64> {
    let nearest = (t_ns + dt_ns / 2) / dt_ns;
    match last {
        None => Some(nearest),
        Some(l) if nearest > l => Some(nearest),
        Some(l) if (l + 1) * dt_ns <= t_ns + 3 * dt_ns / 4 => Some(l + 1),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavResult, COMMAND_ACK_DATA};
    use runtime::deployment::MavlinkAddress;

    fn cfg() -> Mavlink {
        Mavlink {
            connection: MavlinkAddress::parse("udpin:127.0.0.1:14540").unwrap(),
            system_id: 1,
            component_id: 191,
            target_system: None,
            setpoint_hz: 100.0,
            estimate_hz: 100.0,
            estimate: EstimateSource::Odometry,
            hover_thrust: 0.4,
            estimate_hover_thrust: false,
            thrust_curve_idle_speed: None,
            link_timeout_s: 0.5,
            estimate_timeout_s: 0.1,
            auto_offboard: true,
            auto_arm: true,
            at_end: AtEnd::Land,
            on_failsafe: OnFailsafe::Land,
            signing_key: None,
            signing_link_id: 0,
            imu_acceleration: false,
            interface: Default::default(),
            excite_rad_s: None,
        }
    }

    fn px4_heartbeat(armed: bool, custom_mode: u32) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            } else {
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            },
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    /// PX4's heartbeat (armed, custom mode) arrives at `t` ms.
    fn heard(b: &mut Bridge, t: u64, armed: bool, custom_mode: u32, out: &mut Vec<Event>) {
        b.on_message(
            ms(t),
            1,
            1,
            MavlinkVersion::V2,
            &px4_heartbeat(armed, custom_mode),
            out,
        );
    }

    fn ms(t: u64) -> Duration {
        Duration::from_millis(t)
    }

    fn commands(out: &[Event]) -> Vec<MavCmd> {
        out.iter()
            .filter_map(|e| match e {
                Event::Send(MavMessage::COMMAND_LONG(c)) => Some(c.command),
                _ => None,
            })
            .collect()
    }

    fn ack(b: &mut Bridge, t: u64, command: MavCmd, result: MavResult, out: &mut Vec<Event>) {
        let m = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            ..COMMAND_ACK_DATA::DEFAULT
        });
        b.on_message(ms(t), 1, 1, MavlinkVersion::V2, &m, out);
    }

    #[test]
    fn the_stream_keeps_every_jittered_setpoint_at_its_rate_and_thins_a_faster_loop() {
        // The inner loop at the stream's rate (100 Hz) as on a loaded machine: up to 3 ms
        // early or late, and every 100 ms a setpoint 1.5 periods late with the next 1 ms
        // after it. Every one goes (the stream restarting its schedule after a late one
        // dropped the next: 5% of the setpoints under load).
        let jittered = |k: u64| -> Duration {
            let nominal = k as i64 * 10_000;
            let t = match k % 10 {
                9 => nominal + 15_000,
                0 if k > 0 => nominal + 6_000,
                _ => nominal + [0i64, 3000, -3000, 2000, -1000][(k % 5) as usize],
            };
            Duration::from_micros(t as u64)
        };
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10)).with_inner_loop_hz(100.0);
        let sent = (0..1000).filter(|&k| b.setpoint_due(jittered(k))).count();
        assert_eq!(
            sent, 1000,
            "every setpoint of the inner loop at setpoint_hz goes"
        );
        // The budget alone keeps a mildly jittered stream whole (±1.5 ms at 100 Hz).
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mild = [0u64, 1500, 0, 3000, 1500];
        let sent = (0..1000u64)
            .filter(|&k| b.due(Duration::from_micros(k * 10_000 + mild[(k % 5) as usize])))
            .count();
        assert_eq!(sent, 1000, "a mildly jittered stream at setpoint_hz");
        // A 500 Hz inner loop: thinned to 100 Hz on average, never more than 2 in a row.
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10)).with_inner_loop_hz(500.0);
        let (mut sent, mut run, mut longest) = (0u32, 0u32, 0u32);
        for k in 0..5000u64 {
            if b.setpoint_due(Duration::from_micros(k * 2000)) {
                sent += 1;
                run += 1;
                longest = longest.max(run);
            } else {
                run = 0;
            }
        }
        assert!(
            (990..=1010).contains(&sent),
            "{sent} setpoints in 10 s at 100 Hz"
        );
        assert!(longest <= 2, "{longest} in a row");
    }

    #[test]
    fn thrust_is_normalised_so_the_models_hover_thrust_is_pxs_hover_thrust() {
        let b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        assert!((b.normalise(15.0) - 0.4).abs() < 1e-12);
        assert!((b.normalise(7.5) - 0.2).abs() < 1e-12);
        assert_eq!(b.normalise(100.0), 1.0);
        assert_eq!(b.normalise(-3.0), 0.0);
    }

    #[test]
    fn on_a_rotor_speed_curve_thrust_goes_as_the_square_of_idle_plus_output() {
        // The Iris through PX4 SITL: idle 100 of 1100 rad/s (r = 0.1), hover at 0.70.
        let mut c = cfg();
        c.hover_thrust = 0.70;
        c.thrust_curve_idle_speed = Some(100.0 / 1100.0);
        let b = Bridge::new(c, 15.0, Duration::from_secs(10));
        let r = 0.1;
        let thrust = |u: f64| ((r + u) / (r + 0.70)).powi(2) * 15.0;
        assert!((b.normalise(15.0) - 0.70).abs() < 1e-12);
        for t in [2.0, 7.5, 20.0, 25.0] {
            let u = b.normalise(t);
            assert!(
                (thrust(u) - t).abs() < 1e-9,
                "{t} N → u {u} → {} N",
                thrust(u)
            );
        }
        // Below the idle rotors' thrust: output 0 (idle), not motors off; none asked: 0.
        assert_eq!(b.normalise(0.1), 0.0);
        assert_eq!(b.normalise(-1.0), 0.0);
        assert_eq!(b.normalise(1e3), 1.0);
        // Linear, the same law's 25 N would be asked as 1.17 (clamped), 7.5 N as 0.35 where the
        // curve gives the rotors 0.47.
        assert!((b.normalise(7.5) - ((0.5f64).sqrt() * 0.8 - 0.1)).abs() < 1e-12);
    }

    #[test]
    fn the_hover_estimate_inverts_the_same_curve() {
        // PX4 holds the vehicle with output 0.66 where the bridge believed 0.70: the specific
        // force of that output on the curve gives the hover output back.
        let r = 0.1;
        for curve in [None, Some(100.0 / 1100.0)] {
            let mut c = cfg();
            c.hover_thrust = 0.70;
            c.estimate_hover_thrust = true;
            c.thrust_curve_idle_speed = curve;
            let (mut b, t) = flying(c);
            b.last_z = Some(-2.0);
            b.start_z = Some(0.0);
            b.last_thrust_norm = 0.66;
            let true_hover = 0.62;
            let f_z = match curve {
                None => -vehicle::G * 0.66 / true_hover,
                Some(_) => -vehicle::G * ((r + 0.66) / (r + true_hover)).powi(2),
            };
            for i in 0..2_000 {
                b.on_imu(ms(t + 10 * i), f_z);
            }
            assert!(
                (b.hover - true_hover).abs() < 1e-6,
                "{curve:?}: estimated {} for {true_hover}",
                b.hover
            );
        }
    }

    #[test]
    fn offboard_only_after_a_second_of_stream_then_arming_then_the_flight() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mut out = vec![];
        b.tick(ms(0), &mut out);
        assert!(matches!(out[0], Event::Send(MavMessage::HEARTBEAT(_))));
        // Nothing else before PX4 is heard: no setpoints to nobody.
        assert_eq!(out.len(), 1);
        out.clear();
        b.on_message(
            ms(5),
            1,
            1,
            MavlinkVersion::V1,
            &px4_heartbeat(false, 3 << 16),
            &mut out,
        );
        assert_eq!(b.phase, Phase::Idle);
        // The ODOMETRY, HIGHRES_IMU and EXTENDED_SYS_STATE intervals first, one at a time, each acknowledged; the
        // idle stream meanwhile.
        let mut t = 10;
        for _ in 0..3 {
            out.clear();
            b.tick(ms(t), &mut out);
            assert_eq!(commands(&out), vec![MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL]);
            ack(
                &mut b,
                t + 2,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                MavResult::MAV_RESULT_ACCEPTED,
                &mut out,
            );
            t += 5;
        }
        out.clear();
        let mut asked = None;
        while t < 1500 {
            t += 10;
            // PX4 keeps talking (its heartbeat stands for its streams).
            heard(&mut b, t, false, 3 << 16, &mut out);
            b.tick(ms(t), &mut out);
            if commands(&out).contains(&MavCmd::MAV_CMD_DO_SET_MODE) && asked.is_none() {
                asked = Some(t);
            }
        }
        let sps = out
            .iter()
            .filter(|e| matches!(e, Event::Send(MavMessage::SET_ATTITUDE_TARGET(_))))
            .count();
        assert!(sps >= 140, "idle stream at 100 Hz: {sps}");
        let asked = asked.expect("offboard asked for");
        assert!(
            asked > 1010 && asked < 1100,
            "offboard asked at {asked} ms: after 1 s of stream"
        );
        assert_eq!(b.phase, Phase::Idle, "not flying before PX4 says so");
        out.clear();
        ack(
            &mut b,
            t,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_ACCEPTED,
            &mut out,
        );
        b.tick(ms(t + 1), &mut out);
        assert_eq!(commands(&out), vec![MavCmd::MAV_CMD_COMPONENT_ARM_DISARM]);
        ack(
            &mut b,
            t + 3,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
            &mut out,
        );
        heard(&mut b, t + 4, true, 6 << 16, &mut out);
        out.clear();
        b.tick(ms(t + 5), &mut out);
        assert!(out.contains(&Event::FlightStarted));
        assert_eq!(b.phase, Phase::Flying);
        // Flying: the chain's setpoints go out, NaN ones never.
        let sp = RateThrustSetpoint {
            rates_frd_rad_s: [0.1, -0.2, 0.3],
            thrust_n: 15.0,
            ..Default::default()
        };
        match b.on_setpoint(ms(t + 20), &sp, &mut out) {
            Some(MavMessage::SET_ATTITUDE_TARGET(a)) => {
                assert_eq!(
                    a.type_mask,
                    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                );
                assert!((a.thrust - 0.4).abs() < 1e-6);
                assert_eq!(
                    [a.body_roll_rate, a.body_pitch_rate, a.body_yaw_rate],
                    [0.1, -0.2, 0.3]
                );
                assert_eq!((a.target_system, a.target_component), (1, 1));
            }
            other => panic!("{other:?}"),
        }
        let bad = RateThrustSetpoint {
            thrust_n: f64::NAN,
            ..sp
        };
        assert!(b.on_setpoint(ms(t + 40), &bad, &mut out).is_none());
        assert_eq!(b.counters.setpoints_refused, 1);
    }

    #[test]
    fn a_silent_px4_is_a_lost_link_the_stream_stops_and_resumes_when_it_talks_again() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mut out = vec![];
        heard(&mut b, 0, false, 0, &mut out);
        for t in (10..=400).step_by(10) {
            b.tick(ms(t), &mut out);
        }
        assert!(b.link_up);
        out.clear();
        for t in (410..=1000).step_by(10) {
            b.tick(ms(t), &mut out);
        }
        assert!(!b.link_up, "no frame for 0.5 s: lost");
        let lost_at = out
            .iter()
            .position(|e| matches!(e, Event::Warn(w) if w.starts_with("link lost")))
            .expect("reported");
        assert!(
            !out[lost_at..]
                .iter()
                .any(|e| matches!(e, Event::Send(MavMessage::SET_ATTITUDE_TARGET(_)))),
            "no setpoint after the loss"
        );
        out.clear();
        heard(&mut b, 1200, false, 0, &mut out);
        assert!(b.link_up);
        b.tick(ms(1205), &mut out);
        assert!(out
            .iter()
            .any(|e| matches!(e, Event::Send(MavMessage::SET_ATTITUDE_TARGET(_)))));
    }

    #[test]
    fn an_unanswered_command_is_tried_three_times_then_reported_and_the_next_goes() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mut out = vec![];
        heard(&mut b, 0, false, 0, &mut out);
        let mut sent = 0;
        let mut refused = None;
        for t in (1..=2000).step_by(10) {
            heard(&mut b, t, false, 0, &mut out);
            out.clear();
            b.tick(ms(t), &mut out);
            // The ODOMETRY request (message 331) only: the next one follows its giving up.
            sent += out
                .iter()
                .filter(|e| {
                    matches!(e, Event::Send(MavMessage::COMMAND_LONG(c))
                        if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && c.param1 == 331.0)
                })
                .count();
            for e in &out {
                if let Event::Refused { reason, .. } = e {
                    refused.get_or_insert((t, reason.clone()));
                }
            }
        }
        assert_eq!(sent, 3);
        let (t, reason) = refused.expect("reported");
        assert!((1500..1600).contains(&t), "given up at {t} ms");
        assert!(
            reason.contains("no COMMAND_ACK") && reason.contains("message 331"),
            "{reason}"
        );
        assert_eq!(b.counters.commands_refused, 1);
    }

    #[test]
    fn a_refusal_carries_px4s_result_and_its_statustext() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mut out = vec![];
        heard(&mut b, 0, false, 0, &mut out);
        b.request(Request::Arm);
        b.queue.retain(|r| *r == Request::Arm);
        b.queued_at.truncate(1);
        b.tick(ms(1), &mut out);
        let text = mavlink::dialects::common::STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: "Arming denied: Preflight checks failed".into(),
            ..Default::default()
        };
        b.on_message(
            ms(2),
            1,
            1,
            MavlinkVersion::V2,
            &MavMessage::STATUSTEXT(text),
            &mut out,
        );
        out.clear();
        ack(
            &mut b,
            3,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_DENIED,
            &mut out,
        );
        let reason = out
            .iter()
            .find_map(|e| match e {
                Event::Refused { reason, .. } => Some(reason.clone()),
                _ => None,
            })
            .expect("refused");
        assert_eq!(
            reason,
            "PX4 refused arming: MAV_RESULT_DENIED — \"Arming denied: Preflight checks failed\""
        );
    }

    #[test]
    fn frames_of_another_system_are_counted_and_ignored() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mut out = vec![];
        heard(&mut b, 0, false, 0, &mut out);
        b.on_message(
            ms(1),
            42,
            1,
            MavlinkVersion::V2,
            &px4_heartbeat(true, 6 << 16),
            &mut out,
        );
        assert_eq!(b.counters.foreign, 1);
        assert!(!b.px4.unwrap().armed);
    }

    #[test]
    fn odometry_velocity_in_the_body_frame_is_rotated_to_ned() {
        use mavlink::dialects::common::ODOMETRY_DATA;
        // Yawed 90°: body forward is east.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let o = ODOMETRY_DATA {
            x: 1.0,
            y: 2.0,
            z: -3.0,
            q: [h, 0.0, 0.0, h],
            vx: 1.0,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..ODOMETRY_DATA::DEFAULT
        };
        let s = odometry_state(&o).unwrap();
        assert!((s.v - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-6, "{}", s.v);
        assert_eq!(s.p, Vector3::new(1.0, 2.0, -3.0));
        let nan = ODOMETRY_DATA { vy: f32::NAN, ..o };
        assert!(odometry_state(&nan).is_err());
        let not_unit = ODOMETRY_DATA { q: [0.0; 4], ..o };
        assert!(odometry_state(&not_unit).is_err());
    }

    #[test]
    fn offboard_engaged_in_the_air_holds_thrust_and_flies_on_the_acknowledgement() {
        let mut c = cfg();
        c.auto_offboard = false;
        c.auto_arm = false;
        let mut b = Bridge::new(c, 15.0, Duration::from_secs(10));
        let mut out = vec![];
        // PX4 armed in position mode, flying.
        heard(&mut b, 0, true, 3 << 16, &mut out);
        out.clear();
        b.tick(ms(10), &mut out);
        let thrust = out.iter().find_map(|e| match e {
            Event::Send(MavMessage::SET_ATTITUDE_TARGET(a)) => Some(a.thrust),
            _ => None,
        });
        assert_eq!(
            thrust,
            Some(0.4),
            "armed: the idle stream holds the hover thrust"
        );
        for t in (20..1300).step_by(10) {
            heard(&mut b, t, true, 3 << 16, &mut out);
            b.tick(ms(t), &mut out);
        }
        b.inflight = None;
        b.queue.clear();
        b.queued_at.clear();
        b.request(Request::Offboard);
        out.clear();
        b.tick(ms(1300), &mut out);
        assert_eq!(commands(&out), vec![MavCmd::MAV_CMD_DO_SET_MODE]);
        ack(
            &mut b,
            1305,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_ACCEPTED,
            &mut out,
        );
        out.clear();
        b.tick(ms(1306), &mut out);
        assert!(out.contains(&Event::FlightStarted), "no heartbeat needed");
        // PX4's heartbeat built before its mode changed (still POSCTL, 8 ms after the
        // acknowledgement, as PX4 SITL sends it): not PX4 leaving offboard, no hand-over.
        out.clear();
        heard(&mut b, 1313, true, 3 << 16, &mut out);
        b.tick(ms(1314), &mut out);
        assert_eq!(b.phase, Phase::Flying, "{out:?}");
        assert!(
            !out.iter()
                .any(|e| matches!(e, Event::HandedOver(_) | Event::Info(_))),
            "{out:?}"
        );
        assert_eq!(b.counters.stale_heartbeats, 1);
        // The next one agrees; one that contradicts after it is PX4's own (a pilot's switch).
        heard(&mut b, 2300, true, 6 << 16, &mut out);
        heard(&mut b, 2400, true, 3 << 16, &mut out);
        assert_eq!(b.phase, Phase::HandedOver, "{out:?}");
        assert!(out.contains(&Event::Info("PX4 mode OFFBOARD -> POSCTL".into())));
        // Offboard again (`gcs offboard`), accepted, and PX4 never changed: its heartbeat
        // beyond the grace is the truth, and the vehicle is handed over again.
        b.request(Request::Offboard);
        let mut t = 2410;
        while b.phase != Phase::Flying && t < 4000 {
            heard(&mut b, t, true, 3 << 16, &mut out);
            b.tick(ms(t), &mut out);
            if b.inflight.is_some() {
                ack(
                    &mut b,
                    t + 1,
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    MavResult::MAV_RESULT_ACCEPTED,
                    &mut out,
                );
                b.tick(ms(t + 2), &mut out);
            }
            t += 10;
        }
        assert_eq!(b.phase, Phase::Flying, "{out:?}");
        heard(
            &mut b,
            t + ACK_GRACE.as_millis() as u64,
            true,
            3 << 16,
            &mut out,
        );
        assert_eq!(b.phase, Phase::HandedOver, "{out:?}");
        assert_eq!(b.counters.stale_heartbeats, 1);
    }

    #[test]
    fn acknowledgements_for_other_components_and_late_ground_commands_are_not_taken() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(10));
        let mut out = vec![];
        heard(&mut b, 0, false, 0, &mut out);
        b.tick(ms(1), &mut out);
        // PX4's answer to QGroundControl (component 190 of system 255), not to us.
        let other = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system: 255,
            target_component: 190,
            ..COMMAND_ACK_DATA::DEFAULT
        });
        out.clear();
        b.on_message(ms(2), 1, 1, MavlinkVersion::V2, &other, &mut out);
        assert!(out.is_empty(), "{out:?}");
        assert!(b.busy());
        // An arming asked for while PX4 answers nothing, behind the stream requests and a
        // hold: dropped before it is ever sent.
        b.request(Request::Hold);
        b.request(Request::Arm);
        let mut sent_arm = false;
        let mut dropped = false;
        for t in (10..6000).step_by(10) {
            heard(&mut b, t, false, 0, &mut out);
            out.clear();
            b.tick(ms(t), &mut out);
            sent_arm |= commands(&out).contains(&MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
            dropped |= out.iter().any(|e| matches!(e, Event::Refused { request: Request::Arm, reason } if reason.contains("dropped")));
        }
        assert!(dropped && !sent_arm);
    }

    /// A bridge flying PX4 (armed, offboard, streams acknowledged) at 1 s, its chain at
    /// 100 Hz; returns the time [ms] reached.
    fn flying(c: Mavlink) -> (Bridge, u64) {
        let mut b = Bridge::new(c, 15.0, Duration::from_secs(60)).with_inner_loop_hz(100.0);
        let mut out = vec![];
        heard(&mut b, 0, true, 6 << 16, &mut out);
        b.queue.clear();
        b.queued_at.clear();
        b.inflight = None;
        b.tick(ms(1), &mut out);
        assert_eq!(b.phase, Phase::Flying);
        (b, 1)
    }

    fn odometry(z: f32, vz: f32, reset_counter: u8) -> MavMessage {
        MavMessage::ODOMETRY(mavlink::dialects::common::ODOMETRY_DATA {
            z,
            vz,
            q: [1.0, 0.0, 0.0, 0.0],
            reset_counter,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            ..mavlink::dialects::common::ODOMETRY_DATA::DEFAULT
        })
    }

    fn chain_sp(thrust_n: f64, failsafe: u32, flags: u32) -> RateThrustSetpoint {
        RateThrustSetpoint {
            thrust_n,
            failsafe,
            flags,
            ..Default::default()
        }
    }

    /// What a 10 ms step of a flight sends: the setpoints' thrusts and the mode commands
    /// (custom main, sub mode).
    #[derive(Default)]
    struct Seen {
        thrusts: Vec<(u64, f32)>,
        modes: Vec<(u64, u8, u8)>,
        handed: Option<(u64, String)>,
    }

    impl Seen {
        fn take(&mut self, t: u64, sent: Option<MavMessage>, out: &mut Vec<Event>) {
            if let Some(MavMessage::SET_ATTITUDE_TARGET(a)) = sent {
                self.thrusts.push((t, a.thrust));
            }
            for e in out.drain(..) {
                match e {
                    Event::Send(MavMessage::SET_ATTITUDE_TARGET(a)) => {
                        self.thrusts.push((t, a.thrust))
                    }
                    Event::Send(MavMessage::COMMAND_LONG(c))
                        if c.command == MavCmd::MAV_CMD_DO_SET_MODE =>
                    {
                        self.modes.push((t, c.param2 as u8, c.param3 as u8))
                    }
                    Event::HandedOver(w) => {
                        self.handed.get_or_insert((t, w));
                    }
                    _ => {}
                }
            }
        }
    }

    /// Fly from `t0` to `t1` [ms]: PX4's heartbeat every second, its estimate from
    /// `estimate(t)` (None: none sent), HIGHRES_IMU every step, the chain's setpoint from
    /// `chain(t)`.
    fn fly_steps(
        b: &mut Bridge,
        (t0, t1): (u64, u64),
        estimate: &dyn Fn(u64) -> Option<MavMessage>,
        chain: &dyn Fn(u64) -> Option<RateThrustSetpoint>,
        seen: &mut Seen,
    ) {
        let mut out = vec![];
        for t in (t0..t1).step_by(10) {
            if t % 1000 == 0 {
                let mode = b.px4.map_or(6 << 16, |p| p.custom_mode);
                heard(b, t, true, mode, &mut out);
            }
            if let Some(m) = estimate(t) {
                b.on_message(ms(t), 1, 1, MavlinkVersion::V2, &m, &mut out);
            }
            let imu = MavMessage::HIGHRES_IMU(mavlink::dialects::common::HIGHRES_IMU_DATA {
                zacc: -9.8,
                ..Default::default()
            });
            b.on_message(ms(t), 1, 1, MavlinkVersion::V2, &imu, &mut out);
            seen.take(t, None, &mut out);
            if let Some(sp) = chain(t + 2) {
                let sent = b.on_setpoint(ms(t + 2), &sp, &mut out);
                seen.take(t + 2, sent, &mut out);
            }
            b.tick(ms(t + 5), &mut out);
            seen.take(t + 5, None, &mut out);
        }
    }

    /// The hand-over happened at `from_ms` + at most `within_ms`: no setpoint after it, the
    /// mode command sent (main 4, sub), and no zero thrust ever.
    fn handed_over(seen: &Seen, from_ms: u64, within_ms: u64, sub: Option<u8>) -> String {
        let (at, why) = seen.handed.clone().expect("handed over");
        assert!(
            at >= from_ms && at <= from_ms + within_ms,
            "handed over at {at} ms (the fault at {from_ms}): {why}"
        );
        assert!(
            seen.thrusts.iter().all(|(t, _)| *t <= at),
            "a setpoint after the hand-over"
        );
        assert!(
            seen.thrusts.iter().all(|(_, u)| *u > 0.0),
            "zero thrust sent to an airborne PX4"
        );
        match sub {
            Some(sub) => assert!(
                seen.modes
                    .iter()
                    .any(|(t, main, s)| *t >= at && *main == PX4_MAIN_AUTO && *s == sub),
                "PX4 asked into its mode: {:?}",
                seen.modes
            ),
            None => assert!(seen.modes.is_empty(), "{:?}", seen.modes),
        }
        why
    }

    #[test]
    fn a_stuck_estimate_is_handed_to_px4s_land_within_half_a_second() {
        let (mut b, _) = flying(cfg());
        let mut seen = Seen::default();
        // PX4's estimate at 2 m, bit-for-bit the same from 3 s on; the chain (its state
        // check refuses the stuck state) flies blind 60 ms after that.
        let est = |t: u64| {
            Some(odometry(
                -2.0 - if t < 3000 { t as f32 * 1e-5 } else { 0.03 },
                0.0,
                0,
            ))
        };
        let chain = |t: u64| {
            Some(chain_sp(
                15.0,
                if t < 3060 { 0 } else { 3 },
                if t < 3060 {
                    0
                } else {
                    shared_types::CHAIN_BLIND
                },
            ))
        };
        fly_steps(&mut b, (10, 5000), &est, &chain, &mut seen);
        let why = handed_over(&seen, 3060, 500, Some(PX4_SUB_AUTO_LAND));
        assert!(why.contains("blind") && why.contains("AUTO.LAND"), "{why}");
        assert_eq!(b.phase, Phase::HandedOver);
    }

    #[test]
    fn a_stopped_estimate_stream_is_handed_to_px4s_loiter_when_the_deployment_says_so() {
        let mut c = cfg();
        c.on_failsafe = OnFailsafe::Loiter;
        let (mut b, _) = flying(c);
        let mut seen = Seen::default();
        // ODOMETRY stops at 3 s; HIGHRES_IMU and the heartbeat go on (the link is up). The
        // chain flies blind at once — the bridge's estimate is stale, so that is the stream
        // rule's case, not the blind rule's.
        let est = |t: u64| (t < 3000).then(|| odometry(-2.0 - t as f32 * 1e-5, 0.0, 0));
        let chain = |t: u64| {
            Some(chain_sp(
                15.0,
                0,
                if t < 3030 {
                    0
                } else {
                    shared_types::CHAIN_BLIND
                },
            ))
        };
        fly_steps(&mut b, (10, 5000), &est, &chain, &mut seen);
        let why = handed_over(&seen, 3000, 500, Some(PX4_SUB_AUTO_LOITER));
        assert!(why.contains("estimate stream stopped"), "{why}");
    }

    #[test]
    fn an_ekf_reset_is_re_anchored_and_the_flight_goes_on() {
        let (mut b, _) = flying(cfg());
        let mut seen = Seen::default();
        let mut out = vec![];
        // 2 m up, climbing at 0.5 m/s; at 3 s PX4's estimator resets its height by 3 m
        // (reset_counter 0 → 1).
        let mut zs = vec![];
        for t in (10..5000u64).step_by(10) {
            let z = -2.0 - 0.5 * t as f32 * 1e-3 + if t >= 3000 { 3.0 } else { 0.0 };
            let m = odometry(z, -0.5, (t >= 3000) as u8);
            b.on_message(ms(t), 1, 1, MavlinkVersion::V2, &m, &mut out);
            for e in out.drain(..) {
                match e {
                    Event::Estimate { state, .. } => zs.push(state.p.z),
                    Event::HandedOver(w) => panic!("{w}"),
                    _ => {}
                }
            }
            let sent = b.on_setpoint(ms(t + 2), &chain_sp(15.0, 0, 0), &mut out);
            seen.take(t + 2, sent, &mut out);
            b.tick(ms(t + 5), &mut out);
            seen.take(t + 5, None, &mut out);
        }
        assert_eq!(b.resets, 1);
        assert_eq!(b.phase, Phase::Flying);
        // The chain's height goes on as before the reset: 5 mm per step, no jump.
        let worst = zs
            .windows(2)
            .map(|w| (w[1] - w[0] + 0.005).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-4,
            "largest departure from the climb per step: {worst} m"
        );
        assert!((b.p_offset.z + 3.0).abs() < 0.01, "{}", b.p_offset);
        assert_eq!(seen.thrusts.len(), 499, "every setpoint went");
    }

    /// A land the ground station (or px4_sim at the flight's end) asked for: PX4's AUTO.LAND
    /// is a hand-over as asked, not "its failsafe, or the pilot's switch"; a mode other than
    /// the one asked for still is.
    #[test]
    fn px4_leaving_offboard_for_the_land_it_was_asked_for_is_reported_as_asked() {
        let est = |t: u64| Some(odometry(-2.0 - t as f32 * 1e-5, 0.0, 0));
        let chain = |_| Some(chain_sp(15.0, 0, 0));
        let auto = |sub: u8| (PX4_MAIN_AUTO as u32) << 16 | (sub as u32) << 24;
        let failsafe = "(its failsafe, or the pilot's switch)";
        for (mode, after_ms, says) in [
            (
                auto(PX4_SUB_AUTO_LAND),
                100,
                "left offboard for AUTO.LAND, as asked (land)",
            ),
            (
                3 << 16,
                100,
                "left offboard for POSCTL (its failsafe, or the pilot's switch)",
            ),
            // Long after the land asked for (PX4 ignored it): PX4's own failsafe.
            (auto(PX4_SUB_AUTO_LAND), 7000, failsafe),
        ] {
            let (mut b, _) = flying(cfg());
            let mut seen = Seen::default();
            fly_steps(&mut b, (10, 3000), &est, &chain, &mut seen);
            b.request(Request::Land);
            let t = 3000 + after_ms;
            fly_steps(&mut b, (3000, t), &est, &chain, &mut seen);
            let mut out = vec![];
            heard(&mut b, t, true, mode, &mut out);
            seen.take(t, None, &mut out);
            fly_steps(&mut b, (t + 10, t + 400), &est, &chain, &mut seen);
            let (_, why) = seen.handed.clone().expect("handed over");
            assert!(why.contains(says), "{why}");
            assert_eq!(b.phase, Phase::HandedOver);
        }
    }

    #[test]
    fn px4_leaving_offboard_stops_the_stream_at_its_heartbeat_and_offboard_flies_again() {
        let (mut b, _) = flying(cfg());
        let mut seen = Seen::default();
        let est = |t: u64| Some(odometry(-2.0 - t as f32 * 1e-5, 0.0, 0));
        let chain = |_| Some(chain_sp(15.0, 0, 0));
        fly_steps(&mut b, (10, 3000), &est, &chain, &mut seen);
        // The pilot's switch: POSCTL in the heartbeat at 3.0 s.
        let mut out = vec![];
        heard(&mut b, 3000, true, 3 << 16, &mut out);
        seen.take(3000, None, &mut out);
        fly_steps(&mut b, (3010, 4000), &est, &chain, &mut seen);
        let why = handed_over(&seen, 3000, 0, None);
        assert!(why.contains("left offboard for POSCTL"), "{why}");
        // A ground station's offboard: the idle stream (hover thrust: PX4 is armed), then
        // offboard asked for after its second, then flying again on PX4's acknowledgement.
        b.request(Request::Offboard);
        assert_eq!(b.phase, Phase::Idle);
        let mut asked = false;
        for t in (4000..5500u64).step_by(10) {
            b.tick(ms(t), &mut out);
            asked |= commands(&out).contains(&MavCmd::MAV_CMD_DO_SET_MODE);
            assert!(out.iter().all(
                |e| !matches!(e, Event::Send(MavMessage::SET_ATTITUDE_TARGET(a)) if a.thrust <= 0.0)
            ));
            out.clear();
            b.on_message(
                ms(t),
                1,
                1,
                MavlinkVersion::V2,
                &odometry(-2.0, 0.0, 0),
                &mut out,
            );
            out.clear();
        }
        assert!(asked, "offboard asked for");
        ack(
            &mut b,
            5500,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavResult::MAV_RESULT_ACCEPTED,
            &mut out,
        );
        b.tick(ms(5501), &mut out);
        assert!(out.contains(&Event::FlightStarted));
        assert_eq!(b.phase, Phase::Flying);
    }

    #[test]
    fn zero_thrust_never_goes_to_an_airborne_px4_and_goes_once_it_says_landed() {
        use mavlink::dialects::common::{MavVtolState, EXTENDED_SYS_STATE_DATA};
        let landed = |s: MavLandedState| {
            MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: s,
            })
        };
        // PX4 in the air: the chain's motors-off is handed over, not sent.
        let (mut b, _) = flying(cfg());
        let mut out = vec![];
        b.on_message(
            ms(5),
            1,
            1,
            MavlinkVersion::V2,
            &landed(MavLandedState::MAV_LANDED_STATE_IN_AIR),
            &mut out,
        );
        assert!(b
            .on_setpoint(ms(10), &chain_sp(0.0, 4, 0), &mut out)
            .is_none());
        assert_eq!(b.phase, Phase::HandedOver);
        // PX4 never said: airborne is assumed.
        let (mut b, _) = flying(cfg());
        assert!(b
            .on_setpoint(ms(10), &chain_sp(0.0, 3, 0), &mut out)
            .is_none());
        assert_eq!(b.phase, Phase::HandedOver);
        // PX4 on the ground: the landing's motors-off goes (PX4 then disarms itself).
        let (mut b, _) = flying(cfg());
        b.on_message(
            ms(5),
            1,
            1,
            MavlinkVersion::V2,
            &landed(MavLandedState::MAV_LANDED_STATE_ON_GROUND),
            &mut out,
        );
        match b.on_setpoint(ms(10), &chain_sp(0.0, 4, 0), &mut out) {
            Some(MavMessage::SET_ATTITUDE_TARGET(a)) => assert_eq!(a.thrust, 0.0),
            other => panic!("{other:?}"),
        }
        assert_eq!(b.phase, Phase::Flying);
    }

    #[test]
    fn a_silent_chain_or_a_latched_breach_hands_over() {
        let mut c = cfg();
        c.on_failsafe = OnFailsafe::StopStream;
        let (mut b, _) = flying(c);
        let mut seen = Seen::default();
        let est = |t: u64| Some(odometry(-2.0 - t as f32 * 1e-5, 0.0, 0));
        let chain = |t: u64| (t < 2000).then(|| chain_sp(15.0, 0, 0));
        fly_steps(&mut b, (10, 3000), &est, &chain, &mut seen);
        let why = handed_over(&seen, 2000, 300, None);
        assert!(
            why.contains("no rate_thrust_sp") && why.contains("offboard-loss"),
            "{why}"
        );
        let (mut b, _) = flying(cfg());
        let mut seen = Seen::default();
        let chain = |t: u64| {
            Some(chain_sp(
                15.0,
                3,
                if t < 2000 {
                    0
                } else {
                    shared_types::CHAIN_BREACH
                },
            ))
        };
        fly_steps(&mut b, (10, 3000), &est, &chain, &mut seen);
        handed_over(&seen, 2000, 20, Some(PX4_SUB_AUTO_LAND));
    }

    #[test]
    fn a_refused_automatic_arming_is_never_asked_again_and_offboard_is_given_up() {
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(60));
        let mut out = vec![];
        let mut arms = 0;
        let mut modes = 0;
        let mut offboard = false;
        for t in (0..60_000u64).step_by(10) {
            if t % 100 == 0 {
                heard(
                    &mut b,
                    t,
                    false,
                    if offboard { 6 << 16 } else { 3 << 16 },
                    &mut out,
                );
            }
            out.clear();
            b.tick(ms(t), &mut out);
            for c in commands(&out) {
                match c {
                    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => ack(
                        &mut b,
                        t + 1,
                        c,
                        MavResult::MAV_RESULT_ACCEPTED,
                        &mut vec![],
                    ),
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                        arms += 1;
                        ack(&mut b, t + 1, c, MavResult::MAV_RESULT_DENIED, &mut vec![]);
                    }
                    MavCmd::MAV_CMD_DO_SET_MODE => {
                        modes += 1;
                        // Offboard refused 4 times (PX4's estimate not valid yet), then taken.
                        let r = if modes <= 4 {
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        } else {
                            MavResult::MAV_RESULT_ACCEPTED
                        };
                        offboard |= modes > 4;
                        ack(&mut b, t + 1, c, r, &mut vec![]);
                    }
                    _ => {}
                }
            }
        }
        assert_eq!(modes, 5, "offboard asked again after its refusals");
        assert_eq!(arms, 1, "arming asked once: a refusal is final");
        // Offboard refused for good: given up after AUTO_OFFBOARD_TRIES.
        let mut b = Bridge::new(cfg(), 15.0, Duration::from_secs(60));
        let (mut modes, mut gave_up) = (0, false);
        for t in (0..60_000u64).step_by(10) {
            if t % 100 == 0 {
                heard(&mut b, t, false, 3 << 16, &mut out);
            }
            out.clear();
            b.tick(ms(t), &mut out);
            for c in commands(&out) {
                let r = if c == MavCmd::MAV_CMD_DO_SET_MODE {
                    modes += 1;
                    MavResult::MAV_RESULT_DENIED
                } else {
                    MavResult::MAV_RESULT_ACCEPTED
                };
                let mut answered = vec![];
                ack(&mut b, t + 1, c, r, &mut answered);
                gave_up |= answered.iter().any(
                    |e| matches!(e, Event::Warn(w) if w.contains("automatic offboard given up")),
                );
            }
        }
        assert_eq!(modes, AUTO_OFFBOARD_TRIES);
        assert!(gave_up);
    }
}
