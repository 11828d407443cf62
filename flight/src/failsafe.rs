//! The failsafes as one state machine, the same in-process and in every process
//! (design.md §6):
//!
//! ```text
//!            input missed            input lost (> 2 more consumer periods late)
//!  Nominal ───────────────▶ Degraded ─────────────────────────▶ Hold ──(HOLD_S)──▶ Land ──(landed)──▶ MotorsOff
//!     ▲  ◀── a good sample ───┘                                   │                   │
//!     └───────────── RECOVER_SAMPLES good samples in a row ───────┴───────────────────┘
//! ```
//!
//! - **Nominal**: every input fresh and plausible; the law's output is flown as it is.
//! - **Degraded**: the last due sample did not come or was refused, but the input is not lost
//!   yet: the last good one is used (a zero-order hold over a missed sample).
//! - **Hold** (position setpoints lost, at the attitude loop): level, vertical velocity held
//!   at zero by a vertical-speed loop that starts on the thrust that held the vehicle before
//!   the loss and adapts it (integral action, [`VZ_INTEGRAL_GAIN`]), for [`HOLD_S`] — a
//!   restarted position_control picks the flight up from here without a descent.
//! - **Land**: level, descending at [`LAND_SPEED_M_S`] (a bounded rate, PX4's
//!   MPC_LAND_SPEED is 0.7 m/s) on the same adapting loop, so the descent holds its speed
//!   whatever the trim error, until the land detector ([`LandDetector`], PX4's three stages:
//!   ground contact → maybe landed → landed) says the vehicle is down.
//! - **MotorsOff**: rotors commanded to zero — after a landing only (on the ground), or for a
//!   tilt that cannot be leveled (a flip); at the plant, when the attitude loop's commands are
//!   lost (the ESCs' own timeout, the built-in plant's safe state). After a landing it stays;
//!   at the plant it ends when commands come back.
//! - Back to **Nominal** from Degraded at the next good sample, from Hold and Land after
//!   [`RECOVER_SAMPLES`] good samples in a row (a producer that answers steadily again).
//! - **Blind** (the state lost, at the attitude loop; reported as Land): level on the held
//!   trim for [`blind_hold_s`], then a slow blind descent; never motors off, since nothing but
//!   a state can tell that the vehicle is down.
//!
//! A consumer notices a stale or invalid input within 3 of its own periods: the input is
//! *lost* at the consumer's first run more than 2 of its periods after the sample that did
//! not come was due ([`Watch`]). A sample is refused when it is not finite, when its seq or
//! timestamp does not move forward ([`SampleCheck`]), and a state also when it jumps further
//! than any vehicle can move in the time between, or is bit-for-bit stuck while airborne
//! ([`StateCheck`]).

use nalgebra::Vector3;
use vehicle::{State, ThrustVectorSp, G};

mod checks;
mod land;
mod report;
pub use checks::*;
pub use land::*;
pub use report::*;

/// The failsafe modes, by severity (their numbers go into `health` and telemetry).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
#[repr(u32)]
pub enum Mode {
    #[default]
    Nominal = 0,
    Degraded = 1,
    Hold = 2,
    Land = 3,
    MotorsOff = 4,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Nominal => "nominal",
            Mode::Degraded => "degraded",
            Mode::Hold => "hold",
            Mode::Land => "land",
            Mode::MotorsOff => "motors-off",
        }
    }
    /// The name of the mode numbered `i` (as health and actuator commands carry it), `?` for
    /// a number that is none.
    pub fn name_of(i: u32) -> &'static str {
        Self::from_index(i).map_or("?", Self::name)
    }

    pub fn from_index(i: u32) -> Option<Self> {
        [
            Mode::Nominal,
            Mode::Degraded,
            Mode::Hold,
            Mode::Land,
            Mode::MotorsOff,
        ]
        .get(i as usize)
        .copied()
    }
}

/// How many of its own periods a consumer takes at most to notice a lost input.
pub const DETECT_PERIODS: u64 = 3;
/// How long the attitude loop holds before it lands [s].
pub const HOLD_S: f64 = 1.0;
/// The failsafe landing's descent rate [m/s].
pub const LAND_SPEED_M_S: f64 = 0.5;
/// Vertical-speed loop gain of hold and land [m/s² per m/s]: PX4's MPC_Z_VEL_P_ACC default.
/// The thrust goes straight to the rotors (level attitude), so the loop's bandwidth is bounded
/// by the motor lag (12.5-50 ms on the shipped vehicles: 3-11° of phase at 4 rad/s), not by
/// the attitude loop.
pub const VZ_GAIN: f64 = 4.0;
/// Its integral gain [1/s²]: VZ_GAIN²/4. The vertical dynamics are an integrator,
/// m v̇_z = m g − T (NED); with T = T_i + m̂ K_p e and Ṫ_i = m̂ K_i e (e = v_z − v_ref) a trim
/// error d = (T_i − m g)/m obeys ë + K_p ė + K_i e = 0: K_i = K_p²/4 is critical damping
/// (ω_n = 2 rad/s), so a trim error is taken out without overshoot in ≈ 2 s, and a step d of it
/// costs at most d/(e ω_n) = 0.18 d of speed error (0.45 m/s for a 25% mass step).
pub const VZ_INTEGRAL_GAIN: f64 = VZ_GAIN * VZ_GAIN / 4.0;
/// How far the adapted trim may leave the trim held at the loss (bounded integral action):
/// [0.5, 1.5] × — the bound the trim estimate itself has against m̂ g.
pub const TRIM_ADAPT: f64 = 0.5;
/// The land detector (PX4's land_detector, MulticopterLandDetector): no vertical motion is
/// |v_z| under this [m/s] (LNDMC_Z_VEL_MAX)...
pub const LAND_Z_VEL_MAX: f64 = 0.25;
/// ... and no horizontal motion under this [m/s] (LNDMC_XY_VEL_MAX) ...
pub const LAND_XY_VEL_MAX: f64 = 1.5;
/// ... no rotation under this [rad/s] (LNDMC_ROT_MAX, 20°/s) ...
pub const LAND_ROT_MAX: f64 = 20.0 * std::f64::consts::PI / 180.0;
/// ... low thrust: commanded under this share of the trim held at the loss (LNDMC_LOW_T_THR).
/// In the air a descent needs about the vehicle's weight — 0.75 × the trim or more for a
/// trim 25% too high — so only a vehicle the ground carries commands this little while not
/// moving vertically.
pub const LAND_LOW_THRUST: f64 = 0.3;
/// ... each stage held for a third of this [s] (LNDMC_TRIG_TIME).
pub const LAND_TRIGGER_S: f64 = 1.0;
/// Where the height above the ground is known (the local frame's z = 0 is the ground: the
/// built-in plant, PX4's home), maybe-landed also needs it under this [m] — one more
/// condition, never the only one (an estimate's height may be off by decimetres).
pub const LAND_NEAR_GROUND_M: f64 = 1.0;
/// From ground contact on, the landing thrust is spooled down at this share per second of
/// the loop's thrust, so the low-thrust condition is reached in ≈ 1.5 s whatever the trim.
/// A ground contact believed in the air (hovering while commanded down, height unknown)
/// costs little: the vehicle sinks past [`LAND_Z_VEL_MAX`] after √(2·0.25/(0.5 g)) = 0.32 s,
/// having lost at most 16% of its thrust, and the contact ends (PX4's "twitch").
pub const GROUND_SPOOL_DOWN_PER_S: f64 = 0.5;
/// Blind flight (the state lost): how far off the held trim may be [share]: the protocol's
/// model error (a 10% mass error), what a payload release or a misjudged hover thrust gives.
pub const BLIND_TRIM_ERROR: f64 = 0.1;
/// ... and how far a blind hover may drift vertically before it must descend instead [m].
pub const BLIND_BOUND_M: f64 = 0.5;
/// How long a level hover on the held trim stays within [`BLIND_BOUND_M`] of its height
/// without a state when the trim is off by [`BLIND_TRIM_ERROR`]: ½ ε g t² = b, t = √(2b/(ε g))
/// ≈ 1.0 s [s] — longer than an estimator restart (0.25-0.3 s measured) or a 0.4 s stall, so a
/// returning state takes the vehicle back from where it was. (Attitude drifts with zero
/// torque at the rate it had: at a hover, hundredths of a rad/s.)
pub fn blind_hold_s() -> f64 {
    (2.0 * BLIND_BOUND_M / (BLIND_TRIM_ERROR * G)).sqrt()
}
/// Thrust of the blind descent after [`blind_hold_s`], relative to the held trim: 1 − ε, so
/// the vehicle comes down (or at worst hovers) whatever its trim error within ε. It is never
/// cut: without a state nothing can say the vehicle is on the ground.
pub const BLIND_THRUST_RATIO: f64 = 1.0 - BLIND_TRIM_ERROR;
/// Good samples in a row that end Hold or Land.
pub const RECOVER_SAMPLES: u32 = 3;
/// The most acceleration a multirotor can have (4 g), for the jump check [m/s²].
pub const MAX_ACCEL_M_S2: f64 = 4.0 * G;
/// What an estimate may move beyond that between two samples (estimator corrections) [m],
/// [m/s].
pub const JUMP_MARGIN_M: f64 = 0.2;
pub const JUMP_MARGIN_M_S: f64 = 2.0;
/// Samples in a row bit-for-bit equal = a stuck estimate (while airborne and moving: see
/// [`StateCheck`]).
pub const STUCK_SAMPLES: u32 = 3;

/// A tilt beyond the limit that the attitude loop could not level within this long stops
/// the motors [s]. The thrust-axis loop's time constant is 1/k3 ≈ 0.14 s (eq. 62, Table I's
/// k3 = 7/s): a vehicle just past the limit and still under control is back under it within
/// one or two; one still beyond it after 0.5 s (more than three) is not under control (a
/// flip, two rotors lost) — PX4's failure detector trips on a tilt beyond FD_FAIL_R/P after
/// FD_FAIL_R_TTRI = 0.3 s.
pub const TILT_OFF_S: f64 = 0.5;
/// Back under the tilt limit this long = leveled [s] (a tumbling vehicle crosses it for
/// moments only).
pub const LEVELED_S: f64 = 0.1;
/// The trim estimate's low-pass time constant [s]: long against the attitude and position
/// loops' sample-to-sample noise, short against a flight's changes of mass or wind.
pub const TRIM_TAU_S: f64 = 0.3;

/// The flight's limits (a scenario's `limits = { ... }`, `[flight.limits]` in a deployment):
/// the attitude loop's failsafe watches the state against them. Leaving the geofence or
/// tilting beyond `max_tilt_rad` latches a landing — level, descending at
/// [`LAND_SPEED_M_S`], motors off once landed — that does not end when the setpoints are good
/// (the law is what took the vehicle there); a tilt that cannot be leveled within
/// [`TILT_OFF_S`] stops the motors. The fence is around the local frame's origin (PX4's
/// home / EKF origin; the trajectories' centre): a horizontal radius from it and a height
/// above the ground (NED z = 0). None set: nothing is watched.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Limits {
    /// The largest tilt of the body's thrust axis from the vertical [rad].
    pub max_tilt_rad: Option<f64>,
    /// The largest horizontal distance from the origin [m].
    pub fence_radius_m: Option<f64>,
    /// The largest height above the ground [m].
    pub fence_max_altitude_m: Option<f64>,
}

/// Which limit a state breaks, with by how much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Breach {
    /// Tilt [rad].
    Tilt(f64),
    /// Horizontal distance from the origin [m].
    FenceRadius(f64),
    /// Height above the ground [m].
    FenceAltitude(f64),
}

impl Breach {
    pub fn describe(&self, l: &Limits) -> String {
        match *self {
            Breach::Tilt(t) => format!(
                "tilt {:.0}° beyond limits.max_tilt_deg {:.0}°",
                t.to_degrees(),
                l.max_tilt_rad.unwrap_or(0.0).to_degrees()
            ),
            Breach::FenceRadius(r) => format!(
                "{r:.1} m from the origin, beyond limits.fence_radius_m {}",
                l.fence_radius_m.unwrap_or(0.0)
            ),
            Breach::FenceAltitude(h) => format!(
                "{h:.1} m above the ground, beyond limits.fence_max_altitude_m {}",
                l.fence_max_altitude_m.unwrap_or(0.0)
            ),
        }
    }
}

impl Limits {
    pub fn any(&self) -> bool {
        self.max_tilt_rad.is_some()
            || self.fence_radius_m.is_some()
            || self.fence_max_altitude_m.is_some()
    }

    /// The tilt of `x` [rad]: the angle between the body's z axis and NED down.
    pub fn tilt(x: &State) -> f64 {
        (x.q * Vector3::z()).z.clamp(-1.0, 1.0).acos()
    }

    /// The first limit `x` breaks.
    pub fn breach(&self, x: &State) -> Option<Breach> {
        let tilt = Self::tilt(x);
        if self.max_tilt_rad.is_some_and(|m| tilt > m) {
            return Some(Breach::Tilt(tilt));
        }
        let r = x.p.xy().norm();
        if self.fence_radius_m.is_some_and(|m| r > m) {
            return Some(Breach::FenceRadius(r));
        }
        let h = -x.p.z;
        if self.fence_max_altitude_m.is_some_and(|m| h > m) {
            return Some(Breach::FenceAltitude(h));
        }
        None
    }
}

/// The freshness of one input at its consumer, in plant steps.
#[derive(Debug, Clone, Copy)]
pub struct Watch {
    input_period: u64,
    consumer_period: u64,
    last_good: u64,
    grace: u64,
}

impl Watch {
    /// An input produced every `input_period` plant steps, read every `consumer_period`;
    /// counted as fresh at step 0.
    pub fn new(input_period: u64, consumer_period: u64) -> Self {
        Self {
            input_period: input_period.max(1),
            consumer_period: consumer_period.max(1),
            last_good: 0,
            grace: 0,
        }
    }
    /// Real time: this many plant steps more before a sample counts as missed or the input
    /// as lost ([`REALTIME_GRACE_S`]).
    pub fn with_grace(mut self, steps: u64) -> Self {
        self.grace = steps;
        self
    }
    /// A good sample of step `k` was used.
    pub fn good(&mut self, k: u64) {
        self.last_good = self.last_good.max(k);
    }
    /// The last due sample is missing (or refused): not there after its due step (at the due
    /// step itself a real-time producer may still be computing it).
    pub fn missed(&self, k: u64) -> bool {
        k > self.last_good + self.input_period + self.grace
    }
    /// More than 2 consumer periods past the due time of a sample that did not come.
    pub fn lost(&self, k: u64) -> bool {
        k > self.last_good
            + self.input_period
            + (DETECT_PERIODS - 1) * self.consumer_period
            + self.grace
    }
}

/// Real time: how much later than its due time a sample may come before it counts as missed
/// [s]. On a shared 2-core machine a loop is kept off the CPU for a few milliseconds now and
/// then (loop periods p99 2.3 ms, max 4.6 ms measured on this VM idle, more under load): with
/// 3 periods of a 1 kHz loop as the only bound, the ESCs would time out every few tenths of a
/// second. 20 ms of a held command move a hovering vehicle by millimetres (½ g t² = 2 mm with
/// the motors off), so the failsafe acts on real losses and not on scheduling. Lockstep
/// needs none: nothing is late there.
pub const REALTIME_GRACE_S: f64 = 0.02;

/// A change of mode, for reports (`detected_after_s`, `recovered_after_s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub k: u64,
    pub from: Mode,
    pub to: Mode,
}

/// Enter `to` at step `k` if it is not the mode already; returns whether it changed.
fn change(
    mode: &mut Mode,
    last: &mut Option<Transition>,
    transitions: &mut u64,
    k: u64,
    to: Mode,
) -> bool {
    if to == *mode {
        return false;
    }
    *last = Some(Transition { k, from: *mode, to });
    *transitions += 1;
    *mode = to;
    true
}

/// The attitude loop's failsafe on its position setpoint input.
#[derive(Debug, Clone)]
pub struct AttitudeFailsafe {
    pub mode: Mode,
    sp: Watch,
    state: Watch,
    /// Flying without a state (it is lost): level thrust, zero torque, since this step.
    blind_since: Option<u64>,
    dt: f64,
    entered: u64,
    good_run: u32,
    /// The vertical thrust [N] that holds the vehicle (its trim): estimated while the law
    /// flies, frozen while a failsafe does.
    hold_thrust_n: f64,
    /// The last good setpoint's vertical thrust [N].
    sp_vertical_n: f64,
    hover_estimate_n: f64,
    max_thrust_n: f64,
    /// The trim adapted by hold's and land's vertical-speed loop (its integral), from the
    /// trim held at the loss; none while the law flies.
    trim_i: Option<f64>,
    /// The landing thrust's spool-down factor (1 until ground contact).
    spool: f64,
    /// The thrust commanded at the last step [N] (the land detector's low-thrust condition).
    last_thrust_n: f64,
    land: LandDetector,
    /// Whether NED z = 0 is the ground ([`LAND_NEAR_GROUND_M`]).
    height_known: bool,
    /// The step of the last call of `step` while the law flew (the trim's).
    last_step: Option<u64>,
    /// The step of the last call of `step`.
    last_any: Option<u64>,
    limits: Limits,
    /// The first limit broken (latched: the flight lands).
    pub breach: Option<Breach>,
    /// A tilt breach: when it began, since when the vehicle is back under the limit, and
    /// whether it has been leveled.
    tilt_breach: Option<u64>,
    level_since: Option<u64>,
    leveled: bool,
    pub last: Option<Transition>,
    pub transitions: u64,
}

impl AttitudeFailsafe {
    /// `n_pos`, `n_att`: the loops' periods in plant steps; `dt` the plant step [s];
    /// `hover_estimate_n` = m̂ g; `max_thrust_n` the vehicle's.
    pub fn new(n_pos: u64, n_att: u64, dt: f64, hover_estimate_n: f64, max_thrust_n: f64) -> Self {
        Self {
            mode: Mode::Nominal,
            sp: Watch::new(n_pos, n_att),
            state: Watch::new(1, n_att),
            blind_since: None,
            dt,
            entered: 0,
            good_run: 0,
            hold_thrust_n: hover_estimate_n,
            sp_vertical_n: hover_estimate_n,
            hover_estimate_n,
            max_thrust_n,
            trim_i: None,
            spool: 1.0,
            last_thrust_n: hover_estimate_n,
            land: LandDetector::default(),
            height_known: true,
            last_step: None,
            last_any: None,
            limits: Limits::default(),
            breach: None,
            tilt_breach: None,
            level_since: None,
            leveled: false,
            last: None,
            transitions: 0,
        }
    }

    /// The flight's limits ([`Limits`]).
    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// Whether the local frame's z = 0 is the ground (true by default: the built-in plant's
    /// flat ground, PX4's home); where it is not, the land detector does without the height.
    pub fn with_height_known(mut self, known: bool) -> Self {
        self.height_known = known;
        self
    }

    /// The land detector's stage.
    pub fn land_stage(&self) -> LandStage {
        self.land.stage
    }

    /// The trim hold and land fly on now [N]: the adapted one while they fly, else the trim
    /// held for them.
    pub fn trim_n(&self) -> f64 {
        self.trim_i.unwrap_or(self.hold_thrust_n)
    }

    /// The limits watched.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Real time: [`REALTIME_GRACE_S`] in plant steps on both inputs.
    pub fn with_grace(mut self, steps: u64) -> Self {
        self.sp = self.sp.with_grace(steps);
        self.state = self.state.with_grace(steps);
        self
    }

    fn enter(&mut self, k: u64, to: Mode) {
        if change(&mut self.mode, &mut self.last, &mut self.transitions, k, to) {
            self.entered = k;
        }
    }

    /// A good setpoint arrived at step `k` (after the checks). Freshness is arrival: a stream
    /// that keeps coming, late or not, is alive (its lateness shows in the flight).
    pub fn good_setpoint(&mut self, k: u64, sp: &ThrustVectorSp) {
        self.sp.good(k);
        self.good_run = self.good_run.saturating_add(1);
        self.sp_vertical_n = sp.td * sp.r3d.z;
    }

    /// The trim: the vertical thrust that holds the vehicle, from the law's vertical thrust
    /// T and the vertical acceleration it gave (NED, down positive): m (g − a_z) = T, so
    /// m g = T g / (g − a_z) — the thrust of a climb or a descent is not taken for the trim —
    /// low-passed over [`TRIM_TAU_S`] and bounded to [0.5, 1.5] × m̂ g.
    fn track_trim(&mut self, x: &State, dt: f64) {
        let trim = self.sp_vertical_n * G / (G - x.a.z).max(0.3 * G);
        let trim = trim.clamp(0.5 * self.hover_estimate_n, 1.5 * self.hover_estimate_n);
        self.hold_thrust_n += (dt / TRIM_TAU_S).min(1.0) * (trim - self.hold_thrust_n);
    }

    /// A setpoint was refused (not finite, not forward, or no setpoint: `no_output`). One
    /// that merely did not come is the [`Watch`]'s to judge.
    pub fn bad_setpoint(&mut self) {
        self.good_run = 0;
    }

    /// What the motors get of the inner loop's command `c` in this mode: no thrust with the
    /// motors off, no torque with the motors off or the loop blind (its state lost).
    pub fn limit(&self, mut c: hil_bridge::Command) -> hil_bridge::Command {
        if self.mode == Mode::MotorsOff {
            c.thrust = 0.0;
        }
        if self.mode == Mode::MotorsOff || self.blind() {
            c.torque = nalgebra::Vector3::zeros();
        }
        c
    }

    /// A good state of step `k` arrived (after the checks).
    pub fn good_state(&mut self, k: u64) {
        self.state.good(k);
    }

    /// Whether the loop flies blind (its state lost): the caller then commands zero torque
    /// with the thrust [`AttitudeFailsafe::step`] returns.
    pub fn blind(&self) -> bool {
        self.blind_since.is_some()
    }

    /// The mode at step `k` (an attitude step) and what to fly, with `x` the last good state:
    /// the law's setpoint `sp` in Nominal and Degraded (a missed state or setpoint: the last
    /// good one is used), a level vertical-speed hold or landing when the setpoints are lost.
    /// With the state lost the loop cannot close: it flies blind ([`AttitudeFailsafe::blind`]:
    /// the caller commands zero torque), reported as Land — level on the held trim for
    /// [`blind_hold_s`], then a blind descent at [`BLIND_THRUST_RATIO`] of it — and never
    /// stops the motors (only a state can say the vehicle is down).
    pub fn step(&mut self, k: u64, x: &State, sp: &ThrustVectorSp) -> ThrustVectorSp {
        let out = self.step_inner(k, x, sp);
        self.last_thrust_n = out.td;
        self.last_any = Some(k);
        out
    }

    fn step_inner(&mut self, k: u64, x: &State, sp: &ThrustVectorSp) -> ThrustVectorSp {
        if self.mode != Mode::MotorsOff && self.state.lost(k) {
            // The trim is tracked again only from a step the law flies after this one.
            self.last_step = None;
            let since = *self.blind_since.get_or_insert(k);
            self.enter(k, Mode::Land);
            self.land.reset();
            self.spool = 1.0;
            let ratio = if (k - since) as f64 * self.dt < blind_hold_s() {
                1.0
            } else {
                BLIND_THRUST_RATIO
            };
            return ThrustVectorSp::level((ratio * self.trim_n()).clamp(0.0, self.max_thrust_n));
        }
        if self.blind_since.is_some() && self.mode != Mode::MotorsOff {
            // The state is back: the setpoints decide again (a latched breach lands on).
            self.blind_since = None;
            let to = if self.breach.is_some() {
                Mode::Land
            } else {
                Mode::Degraded
            };
            self.enter(k, to);
        }
        if self.limits.any() && self.mode != Mode::MotorsOff {
            let now = self.limits.breach(x);
            if self.breach.is_none() {
                self.breach = now;
            }
            if self.breach.is_some() {
                // Latched: land (a Hold under way lands now).
                if self.mode < Mode::Land {
                    self.enter(k, Mode::Land);
                    self.land.reset();
                }
                // A tilt: leveled once back under the limit for LEVELED_S; not leveled within
                // TILT_OFF_S of the breach, the motors stop (a tumbling vehicle passes under
                // the limit only for moments).
                let tilted = matches!(now, Some(Breach::Tilt(_)));
                // A new tilt after a leveled one starts the rule again.
                if tilted && (self.tilt_breach.is_none() || self.leveled) {
                    self.tilt_breach = Some(k);
                    self.leveled = false;
                    self.level_since = None;
                }
                if let (Some(at), false) = (self.tilt_breach, self.leveled) {
                    if tilted {
                        self.level_since = None;
                    } else {
                        let since = *self.level_since.get_or_insert(k);
                        self.leveled = (k - since) as f64 * self.dt >= LEVELED_S;
                    }
                    // Past the deadline a vehicle tilted beyond the limit stops; one back under
                    // it is given LEVELED_S to show it stays there.
                    if !self.leveled && tilted && (k - at) as f64 * self.dt >= TILT_OFF_S {
                        self.enter(k, Mode::MotorsOff);
                    }
                }
            }
        }
        // The trim from consecutive steps the law flies (not across a failsafe: its thrust
        // is not the law's, and its acceleration not the setpoint's).
        if matches!(self.mode, Mode::Nominal | Mode::Degraded) && x.a.z.is_finite() {
            if let Some(prev) = self.last_step {
                let dt = self.dt * k.saturating_sub(prev).max(1) as f64;
                self.track_trim(x, dt);
            }
            self.last_step = Some(k);
        } else {
            self.last_step = None;
        }
        let lost = self.sp.lost(k);
        // A run of good samples is broken by one that did not come in time (the Watch knows:
        // in real time a setpoint computed at the same step may still be on its way) or by a
        // refused one (`bad_setpoint`).
        if self.sp.missed(k) {
            self.good_run = 0;
        }
        match self.mode {
            Mode::MotorsOff => {}
            Mode::Nominal | Mode::Degraded => {
                if lost {
                    self.enter(k, Mode::Hold);
                } else if self.sp.missed(k) || self.state.missed(k) {
                    self.enter(k, Mode::Degraded);
                } else {
                    self.enter(k, Mode::Nominal);
                }
            }
            Mode::Hold | Mode::Land => {
                if !lost && self.good_run >= RECOVER_SAMPLES && self.breach.is_none() {
                    self.enter(k, Mode::Nominal);
                } else if self.mode == Mode::Hold && (k - self.entered) as f64 * self.dt >= HOLD_S {
                    self.enter(k, Mode::Land);
                    self.land.reset();
                }
            }
        }
        // The time since the last step, for hold's and land's loop (bounded: a loop that
        // was not stepped for a while does not integrate the gap).
        let dt = self.dt * k.saturating_sub(self.last_any.unwrap_or(k)).clamp(1, 100) as f64;
        if self.mode == Mode::Land {
            let stage = self.land.update(
                k,
                self.dt,
                x,
                self.last_thrust_n,
                self.hold_thrust_n,
                self.height_known,
            );
            if stage == LandStage::Landed {
                self.enter(k, Mode::MotorsOff);
            } else if stage >= LandStage::GroundContact {
                self.spool = (self.spool - GROUND_SPOOL_DOWN_PER_S * dt).max(0.0);
            } else {
                self.spool = 1.0;
            }
        }
        match self.mode {
            Mode::Nominal | Mode::Degraded => {
                self.trim_i = None;
                self.spool = 1.0;
                *sp
            }
            Mode::Hold => self.level(x, 0.0, dt),
            Mode::Land => self.level(x, LAND_SPEED_M_S, dt),
            Mode::MotorsOff => ThrustVectorSp::level(0.0),
        }
    }

    /// Level, vertical velocity (NED, down positive) driven to `vz_ref` by a PI loop on the
    /// trim ([`VZ_GAIN`], [`VZ_INTEGRAL_GAIN`]): T = s (T_i + m̂ K_p e), Ṫ_i = m̂ K_i e with
    /// e = v_z − v_ref, m̂ = trim/g, T_i bounded to [`TRIM_ADAPT`] around the held trim (and not
    /// pushed further into a thrust limit), s the spool-down from ground contact on.
    fn level(&mut self, x: &State, vz_ref: f64, dt: f64) -> ThrustVectorSp {
        let held = self.hold_thrust_n;
        let m_hat = held / G;
        let e = x.v.z - vz_ref;
        let ti = *self.trim_i.get_or_insert(held);
        let raw = ti + m_hat * VZ_GAIN * e;
        let saturated = (raw >= self.max_thrust_n && e > 0.0) || (raw <= 0.0 && e < 0.0);
        if !saturated {
            let next = ti + m_hat * VZ_INTEGRAL_GAIN * e * dt;
            self.trim_i = Some(next.clamp((1.0 - TRIM_ADAPT) * held, (1.0 + TRIM_ADAPT) * held));
        }
        let t = self.spool * raw;
        ThrustVectorSp::level(t.clamp(0.0, self.max_thrust_n))
    }
}

/// The plant's failsafe on its actuator input (the ESCs' command timeout): commands lost →
/// rotors to zero until commands come back.
#[derive(Debug, Clone)]
pub struct EscFailsafe {
    pub mode: Mode,
    cmd: Watch,
    pub last: Option<Transition>,
    pub transitions: u64,
}

impl EscFailsafe {
    /// Commands every `n_att` plant steps, checked every step; "lost" within 3 of the attitude
    /// loop's periods.
    pub fn new(n_att: u64) -> Self {
        Self {
            mode: Mode::Nominal,
            cmd: Watch::new(n_att, n_att),
            last: None,
            transitions: 0,
        }
    }

    /// Real time: [`REALTIME_GRACE_S`] in plant steps.
    pub fn with_grace(mut self, steps: u64) -> Self {
        self.cmd = self.cmd.with_grace(steps);
        self
    }

    /// A good command arrived at plant step `k`.
    pub fn good_command(&mut self, k: u64) {
        self.cmd.good(k);
    }

    /// The mode at plant step `k`: MotorsOff while commands are lost.
    pub fn step(&mut self, k: u64) -> Mode {
        let to = if self.cmd.lost(k) {
            Mode::MotorsOff
        } else if self.cmd.missed(k) {
            Mode::Degraded
        } else {
            Mode::Nominal
        };
        change(&mut self.mode, &mut self.last, &mut self.transitions, k, to);
        self.mode
    }

    /// What the rotors get at plant step `k`: the last good command, or zero while commands
    /// are lost.
    pub fn fly(&mut self, k: u64, held: &hil_bridge::Command) -> hil_bridge::Command {
        if self.step(k) == Mode::MotorsOff {
            hil_bridge::Command {
                thrust: 0.0,
                torque: Vector3::zeros(),
            }
        } else {
            *held
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frozen_estimate_in_motion_is_stuck_and_an_exact_equilibrium_is_not() {
        let at = |v: f64| State {
            v: Vector3::new(v, 0.0, 0.0),
            ..State::at_rest(Vector3::new(0.0, 0.0, -2.0))
        };
        for (v, stuck) in [(0.0, false), (1e-20, false), (1e-3, true)] {
            let mut c = StateCheck::default();
            let x = at(v);
            let refused = (0..10u64)
                .filter(|&k| c.check(k, 1_000_000 * (k + 1), &x).is_err())
                .count();
            assert_eq!(refused > 0, stuck, "v = {v}: {refused} refused");
        }
    }

    fn hover_state(z: f64, vz: f64) -> State {
        State {
            p: Vector3::new(0.0, 0.0, z),
            v: Vector3::new(0.0, 0.0, vz),
            ..State::at_rest(Vector3::zeros())
        }
    }

    #[test]
    fn a_lost_setpoint_is_noticed_within_three_attitude_periods_then_hold_land_off() {
        // 1 kHz plant, position every 10 steps, attitude every 4.
        let mut f = AttitudeFailsafe::new(10, 4, 1e-3, 14.0, 40.0);
        let sp = ThrustVectorSp::level(14.0);
        // Descending at the landing rate (as it would under Land).
        let x = hover_state(-2.0, LAND_SPEED_M_S);
        let mut last_sp = 0;
        let mut lost_at = None;
        for k in (0..4000).step_by(4) {
            if k % 10 == 0 && k < 1000 {
                f.good_setpoint(k, &sp);
                last_sp = k;
            }
            f.good_state(k);
            f.step(k, &x, &sp);
            if f.mode >= Mode::Hold && lost_at.is_none() {
                lost_at = Some(k);
            }
        }
        // The first missing setpoint was due at last_sp + 10.
        let due = last_sp + 10;
        let lost_at = lost_at.unwrap();
        assert!(
            lost_at > due && lost_at <= due + 3 * 4,
            "due {due}, noticed {lost_at}"
        );
        assert_eq!(
            f.mode,
            Mode::Land,
            "holds 1 s, then lands (still airborne here)"
        );
        // On the ground: ground contact, the thrust spooled down, maybe landed, landed —
        // motors off, and not before a third of LAND_TRIGGER_S per stage.
        let ground = hover_state(0.0, 0.0);
        let mut off_at = None;
        for k in (4000..7000).step_by(4) {
            f.good_state(k);
            f.step(k, &ground, &sp);
            if f.mode == Mode::MotorsOff && off_at.is_none() {
                off_at = Some(k);
            }
        }
        let off_at = off_at.expect("landed");
        assert!(
            (4000 + 1000..4000 + 3000).contains(&off_at),
            "motors off {} s after the touchdown",
            (off_at - 4000) as f64 * 1e-3
        );
        f.good_state(7000);
        assert_eq!(f.step(7000, &ground, &sp).td, 0.0);
    }

    #[test]
    fn hold_keeps_level_and_vertical_velocity_and_recovers_on_steady_setpoints() {
        let mut f = AttitudeFailsafe::new(10, 4, 1e-3, 14.0, 40.0);
        let sp = ThrustVectorSp::level(13.0);
        // 2 s of a steady hover on 13 N (m̂ g is 14 N: the trim is learnt), then no more
        // setpoints.
        for k in (0..2000).step_by(4) {
            if k % 10 == 0 {
                f.good_setpoint(k, &sp);
            }
            f.good_state(k);
            f.step(k, &hover_state(-2.0, 0.0), &sp);
        }
        for k in (2000..2200).step_by(4) {
            f.good_state(k);
            f.step(k, &hover_state(-2.0, 0.0), &sp);
        }
        assert_eq!(f.mode, Mode::Hold);
        f.good_state(2200);
        let falling = f.step(2200, &hover_state(-2.0, 0.5), &sp);
        f.good_state(2204);
        let still = f.step(2204, &hover_state(-2.0, 0.0), &sp);
        // The thrust that held it (the one 4 ms step of sinking adds 0.01 N of integral).
        assert!(
            (still.td - 13.0).abs() < 0.02,
            "the thrust that held it: {}",
            still.td
        );
        assert!(falling.td > still.td, "more thrust when sinking");
        assert_eq!(falling.r3d, Vector3::z(), "level");
        for (i, k) in [2210u64, 2220, 2230].into_iter().enumerate() {
            f.good_setpoint(k, &sp);
            f.good_state(k);
            f.step(k, &hover_state(-2.0, 0.0), &sp);
            assert_eq!(
                f.mode == Mode::Nominal,
                i == 2,
                "three good ones end the hold"
            );
        }
    }

    #[test]
    fn a_tilt_beyond_the_limit_lands_a_second_one_after_leveling_counts_again() {
        let limits = Limits {
            max_tilt_rad: Some(30f64.to_radians()),
            ..Limits::default()
        };
        let mut f = AttitudeFailsafe::new(10, 4, 1e-3, 14.0, 40.0).with_limits(limits);
        let sp = ThrustVectorSp::level(14.0);
        let level = hover_state(-5.0, 0.0);
        // Landing: descending at the landing rate, so never "landed" in this test.
        let descending = hover_state(-5.0, LAND_SPEED_M_S);
        let tilted = State {
            q: nalgebra::UnitQuaternion::from_euler_angles(0.7, 0.0, 0.0),
            ..descending
        };
        let run = |f: &mut AttitudeFailsafe, from: u64, to: u64, x: &State| {
            for k in (from..to).step_by(4) {
                f.good_setpoint(k, &sp);
                f.good_state(k);
                f.step(k, x, &sp);
            }
        };
        run(&mut f, 0, 1000, &level);
        assert_eq!(f.mode, Mode::Nominal);
        // 40° for 0.2 s, then level: land (latched), motors on.
        run(&mut f, 1000, 1200, &tilted);
        assert_eq!(f.mode, Mode::Land);
        run(&mut f, 1200, 2000, &descending);
        assert_eq!(f.mode, Mode::Land, "leveled: still landing, not nominal");
        // Tilted again and held there: motors off TILT_OFF_S after this second breach.
        run(&mut f, 2000, 2480, &tilted);
        assert_eq!(f.mode, Mode::Land, "not before TILT_OFF_S");
        run(&mut f, 2480, 2520, &tilted);
        assert_eq!(f.mode, Mode::MotorsOff);
    }

    #[test]
    fn a_landing_begun_in_a_climb_is_not_landed_while_the_climb_slows() {
        let limits = Limits {
            fence_max_altitude_m: Some(1.5),
            ..Limits::default()
        };
        let mut f = AttitudeFailsafe::new(10, 4, 1e-3, 14.0, 40.0).with_limits(limits);
        let sp = ThrustVectorSp::level(14.0);
        // Over the fence climbing at 3 m/s for 1.5 s (longer than LANDED_S): still landing.
        for k in (0..1500).step_by(4) {
            f.good_setpoint(k, &sp);
            f.good_state(k);
            f.step(k, &hover_state(-1.6, -3.0), &sp);
        }
        assert_eq!(f.mode, Mode::Land);
        // On the ground (not moving): motors off once the land detector says landed.
        for k in (1500..5000).step_by(4) {
            f.good_state(k);
            f.step(k, &hover_state(0.0, 0.0), &sp);
        }
        assert_eq!(f.mode, Mode::MotorsOff);
    }

    #[test]
    fn the_trim_is_the_thrust_that_holds_not_the_thrust_of_a_climb() {
        // A climb: 1.3 × the 14 N that holds the vehicle, accelerating up at 0.3 g: the trim
        // stays 14 N (T g / (g − a_z)), where the setpoint's thrust alone would say 18.2.
        let mut f = AttitudeFailsafe::new(10, 4, 1e-3, 12.0, 40.0);
        let sp = ThrustVectorSp::level(1.3 * 14.0);
        let mut climbing = hover_state(-2.0, -0.5);
        climbing.a = Vector3::new(0.0, 0.0, -0.3 * G);
        for k in (0..2000).step_by(4) {
            if k % 10 == 0 {
                f.good_setpoint(k, &sp);
            }
            f.good_state(k);
            f.step(k, &climbing, &sp);
        }
        assert!((f.hold_thrust_n - 14.0).abs() < 0.01, "{}", f.hold_thrust_n);
    }

    #[test]
    fn a_lost_state_flies_blind_never_stops_the_motors_and_a_returning_state_recovers() {
        let mut f = AttitudeFailsafe::new(10, 4, 1e-3, 14.0, 40.0);
        let sp = ThrustVectorSp::level(14.0);
        let x = hover_state(-2.0, 0.0);
        for k in (0..100).step_by(4) {
            f.good_setpoint(k, &sp);
            f.good_state(k);
            f.step(k, &x, &sp);
        }
        assert_eq!(f.mode, Mode::Nominal);
        // No good state from step 100 on (setpoints keep coming).
        let mut blind_at = None;
        for k in (100..400).step_by(4) {
            f.good_setpoint(k, &sp);
            let out = f.step(k, &x, &sp);
            if f.blind() && blind_at.is_none() {
                blind_at = Some(k);
                assert!((out.td - 14.0).abs() < 1e-9, "level on the held trim");
                assert_eq!(f.mode, Mode::Land);
            }
        }
        let blind_at = blind_at.unwrap();
        assert!(
            blind_at > 97 && blind_at <= 97 + 12,
            "last good state 96: {blind_at}"
        );
        // It comes back within the second: the setpoints fly again.
        f.good_state(400);
        f.good_setpoint(400, &sp);
        f.step(400, &x, &sp);
        assert!(!f.blind());
        assert!(f.mode <= Mode::Degraded, "{:?}", f.mode);
        // Lost for good: level on the held trim for blind_hold_s, then the blind descent —
        // and the motors are never stopped blind.
        let mut thrusts = Vec::new();
        let mut blind_from = None;
        for k in (404..20_000).step_by(4) {
            let t = f.step(k, &x, &sp).td;
            if f.blind() {
                blind_from.get_or_insert(k);
                thrusts.push((k, t));
                assert_eq!(f.mode, Mode::Land, "step {k}");
            } else {
                assert!(blind_from.is_none(), "blind once, blind until a state: {k}");
            }
        }
        let blind_from = blind_from.unwrap();
        assert!(blind_from <= 400 + 12, "last good state 400: {blind_from}");
        for (k, t) in thrusts {
            let s = (k.saturating_sub(blind_from)) as f64 * 1e-3;
            if s < blind_hold_s() - 0.02 {
                assert!((t - 14.0).abs() < 1e-9, "{k}: {t}");
            } else if s > blind_hold_s() + 0.02 {
                assert!((t - BLIND_THRUST_RATIO * 14.0).abs() < 1e-9, "{k}: {t}");
            }
        }
        // The state back: the setpoints fly again.
        f.good_state(20_000);
        f.good_setpoint(20_000, &sp);
        f.step(20_000, &x, &sp);
        assert!(!f.blind() && f.mode <= Mode::Degraded, "{:?}", f.mode);
    }

    #[test]
    fn the_esc_timeout_stops_the_rotors_within_three_attitude_periods_and_resumes() {
        let mut e = EscFailsafe::new(4);
        e.good_command(100);
        let mut off_at = None;
        for k in 100..200 {
            if e.step(k) == Mode::MotorsOff && off_at.is_none() {
                off_at = Some(k);
            }
        }
        let off_at = off_at.unwrap();
        assert!(off_at > 104 && off_at <= 104 + 12, "{off_at}");
        e.good_command(200);
        assert_eq!(e.step(200), Mode::Nominal);
    }

    #[test]
    fn implausible_states_are_refused() {
        let mut c = StateCheck::default();
        let ms = 1_000_000;
        // Hovering, sinking at 1 cm/s (a frozen estimate of it should have moved).
        let x = hover_state(-2.0, 0.01);
        assert!(c.check(1, ms, &x).is_ok());
        let mut nan = x;
        nan.v.x = f64::NAN;
        assert_eq!(c.check(2, 2 * ms, &nan), Err(Refusal::NotFinite));
        assert_eq!(c.check(1, 3 * ms, &x), Err(Refusal::SeqNotForward));
        assert_eq!(c.check(3, ms, &x), Err(Refusal::TimeNotForward));
        let mut jump = x;
        jump.p.x += 1.0;
        assert_eq!(c.check(4, 4 * ms, &jump), Err(Refusal::Jump));
        let mut moved = x;
        moved.p.x += 1e-4;
        assert!(c.check(5, 5 * ms, &moved).is_ok(), "a small, possible move");
        // Bit-for-bit the same three times while airborne and moving.
        assert!(c.check(6, 6 * ms, &moved).is_ok());
        assert_eq!(c.check(7, 7 * ms, &moved), Err(Refusal::Stuck));
        // On the ground a still state is a still vehicle.
        let mut g = StateCheck::default();
        let ground = hover_state(0.0, 0.0);
        for k in 1..10 {
            assert!(g.check(k, k * ms, &ground).is_ok());
        }
    }

    #[test]
    fn a_report_says_recovered_landed_or_lost() {
        let mut t = FaultTracker::new(100, 1e-3);
        let small = Vector3::new(0.01, 0.0, 0.0);
        let big = Vector3::new(0.3, 0.0, 0.0);
        for k in 0..100 {
            t.step(k, &big, Mode::Hold, 0.0, 2.0, false);
        }
        assert_eq!(
            t.report().detected_after_s,
            None,
            "before the fault nothing counts"
        );
        for k in 100..150 {
            t.step(k, &big, Mode::Hold, 0.0, 2.0, false);
        }
        for k in 150..600 {
            t.step(k, &small, Mode::Nominal, 0.0, 2.0, false);
        }
        let r = t.report();
        assert_eq!(r.detected_after_s, Some(0.0));
        assert!((r.recovered_after_s.unwrap() - 0.05).abs() < 1e-9, "{r:?}");
        assert!((r.max_deviation_m - 0.3).abs() < 1e-12);
        assert_eq!(t.outcome(), "recovered");
        let mut l = FaultTracker::new(0, 1e-3);
        l.step(0, &big, Mode::Land, 0.5, 0.001, false);
        l.step(1, &big, Mode::Land, 0.0, 0.0, true);
        assert_eq!(l.outcome(), "landed");
        assert_eq!(l.report().touchdown_m_s, Some(0.5));
        assert_eq!(l.report().motors_off_height_m, None);
        let mut c = FaultTracker::new(0, 1e-3);
        c.step(0, &big, Mode::MotorsOff, 5.0, 1.2, false);
        c.step(1, &big, Mode::MotorsOff, 0.0, 0.0, true);
        assert_eq!(c.outcome(), "lost", "5 m/s into the ground is no landing");
        assert_eq!(c.report().motors_off_height_m, Some(1.2));
        assert!(c.report().motors_off_in_the_air());
    }
    #[test]
    fn the_blind_hold_lasts_as_long_as_a_ten_percent_trim_error_takes_to_drift_half_a_metre() {
        let t = blind_hold_s();
        assert!((0.5 * BLIND_TRIM_ERROR * G * t * t - BLIND_BOUND_M).abs() < 1e-12);
        assert!(t > 0.9 && t < 1.1, "{t}");
    }

    #[test]
    fn the_land_detector_lands_on_the_ground_and_not_in_the_air() {
        let dt = 1e-3;
        // Hovering at 5 m, commanded down but not moving (a trim too high), thrust at the
        // trim: never beyond ground contact, and not even that where the height is known.
        let air = hover_state(-5.0, 0.0);
        let mut d = LandDetector::default();
        for k in 0..5000 {
            assert_eq!(d.update(k, dt, &air, 14.0, 14.0, true), LandStage::Airborne);
        }
        let mut d = LandDetector::default();
        for k in 0..5000 {
            assert!(d.update(k, dt, &air, 14.0, 14.0, false) <= LandStage::GroundContact);
        }
        // Low thrust in the air is a fall: vertical motion, no contact.
        let falling = hover_state(-0.5, 2.0);
        for k in 0..5000 {
            assert_eq!(
                d.update(k, dt, &falling, 1.0, 14.0, true),
                LandStage::Airborne
            );
        }
        // On the ground with low thrust: each stage a third of LAND_TRIGGER_S.
        let ground = hover_state(0.0, 0.0);
        let mut d = LandDetector::default();
        let mut at = Vec::new();
        let mut last = LandStage::Airborne;
        for k in 0..2000 {
            let s = d.update(k, dt, &ground, 2.0, 14.0, true);
            if s != last {
                at.push((k, s));
                last = s;
            }
        }
        assert_eq!(
            at,
            vec![
                (334, LandStage::GroundContact),
                (669, LandStage::MaybeLanded),
                (1004, LandStage::Landed)
            ]
        );
        // A rotation or a motion drops the stage at once (short of landed).
        let mut d = LandDetector::default();
        for k in 0..700 {
            d.update(k, dt, &ground, 2.0, 14.0, true);
        }
        assert_eq!(d.stage, LandStage::MaybeLanded);
        let mut spinning = ground;
        spinning.w = Vector3::new(0.0, 0.0, 1.0);
        assert_eq!(
            d.update(700, dt, &spinning, 2.0, 14.0, true),
            LandStage::GroundContact
        );
    }

    /// A vertical point mass, m v̇ = m g − T (NED), flown by hold and land from 5 m with the
    /// trim held at the loss off by −25 … +25%: the descent settles at the landing speed,
    /// the touchdown is at most 1 m/s, and the motors stop only on the ground.
    #[test]
    fn land_holds_its_descent_speed_whatever_the_trim_and_stops_on_the_ground() {
        for ratio in [0.75, 0.85, 1.0, 1.15, 1.25] {
            let trim = 14.0;
            let m = ratio * trim / G;
            let dt = 1e-3;
            let mut f = AttitudeFailsafe::new(10, 4, dt, trim, 4.0 * trim);
            let sp = ThrustVectorSp::level(trim);
            let mut x = hover_state(-5.0, 0.0);
            let mut thrust = trim;
            let mut touchdown = None;
            let mut speeds = Vec::new();
            for k in 0..60_000u64 {
                if k % 4 == 0 {
                    if k < 100 && k % 10 == 0 {
                        f.good_setpoint(k, &sp);
                    }
                    f.good_state(k);
                    thrust = f.step(k, &x, &sp).td;
                    if f.mode == Mode::MotorsOff {
                        assert!(-x.p.z < MOTORS_OFF_GROUND_M, "{ratio}: off at {}", -x.p.z);
                        break;
                    }
                }
                let a = G - thrust / m;
                x.v.z += a * dt;
                x.p.z += x.v.z * dt;
                if x.p.z >= 0.0 {
                    touchdown.get_or_insert(x.v.z);
                    x.p.z = 0.0;
                    x.v.z = 0.0;
                }
                if f.mode == Mode::Land && -x.p.z < 3.0 && -x.p.z > 0.5 {
                    speeds.push(x.v.z);
                }
            }
            assert_eq!(f.mode, Mode::MotorsOff, "{ratio}: landed");
            let v = touchdown.expect("touched down");
            assert!(v <= 1.0 && v > 0.3, "{ratio}: touchdown {v} m/s");
            let last = speeds.last().copied().unwrap();
            assert!(
                (last - LAND_SPEED_M_S).abs() < 0.05,
                "{ratio}: descending at {last} m/s near the ground"
            );
        }
    }
}
