//! The in-process closed loop: plant → estimator → position law → inner loop → plant, in
//! lockstep at the plant rate, with the loops at their own rates (zero-order hold between
//! updates), judged by [`crate::judge::Judge`]. No IPC and no clock: the multi-process stack
//! runs the same sides, one per process, and applies the same changes at the same steps.
//!
//! No heap allocation inside the step loop: metrics are accumulated online and the optional
//! recorder's buffer is reserved before the loop starts (a change allocates when applied).

use attitude_control::{AttitudeController, AttitudeOutput};
use estimator::{Complementary, EstimatorKind, Truth};
use hil_bridge::lanes::L;
use hil_bridge::{Command, Plant, PlantOptions, SensorModel, Wind};
use nalgebra::Vector3;
use position_control::gains::GainSet;
use position_control::{Model, PositionController, Refused, ThrustVectorSp};
use vehicle::{SensorSample, State};

use crate::changes::ChangeWhat;
use crate::failsafe::{AttitudeFailsafe, EscFailsafe, FaultReport, FaultTracker, Mode};
use crate::faults::{fault_step, FaultKind, Layer, Stamped};
pub use crate::judge::{
    EstimationError, Judge, MassStepResult, Recording, RunResult, Sample, Segment, OFFSET_WINDOW_S,
};
use crate::port::{Gate, Passed, StateGate};
use crate::scenario::Scenario;
use crate::schedule::Due;
pub use crate::schedule::Schedule;
use shared_types::Topic;

mod faulted;

/// The plant side of a flight: the plant, the wind and the disturbances (the external force,
/// the mass step), the sensor model. The plant process is a shell around this; the judge is
/// apart ([`Judge`]).
pub struct PlantSide {
    scenario: Scenario,
    pub schedule: Schedule,
    plant: Plant,
    wind: Wind,
    step_applied: bool,
    sensors: SensorModel,
    /// The plant faults ([`crate::faults`]) by step, in order, and the next to land.
    faults: Vec<(u64, FaultKind)>,
    next_fault: usize,
    /// A gust in progress: its velocity (NED) and the step it ends at.
    gust: Option<(Vector3<f64>, u64)>,
}

impl PlantSide {
    /// The plant at rest on the first reference point (plus the scenario's initial offset),
    /// with its motors' lag scaled by `plant.motor_lag_ratio`.
    pub fn new(scenario: &Scenario) -> Self {
        let mut v = scenario.vehicle.clone();
        v.motor_time_constant_up_s *= scenario.plant.motor_lag_ratio;
        v.motor_time_constant_down_s *= scenario.plant.motor_lag_ratio;
        let r0 = scenario.trajectory.sample(0.0);
        let mut plant = Plant::new(
            &v,
            PlantOptions {
                ideal_actuators: scenario.plant.ideal_actuators,
                drag: scenario.plant.drag,
                ground: true,
            },
            r0.p + Vector3::from(scenario.plant.initial_offset_ned_m),
        );
        plant.set_external_force(Vector3::from(scenario.disturbances.force_ned_n));
        let schedule = Schedule::new(&scenario.rates, scenario.duration_s);
        let mut faults: Vec<(u64, FaultKind)> = scenario
            .faults
            .iter()
            .filter(|f| f.layer() == Layer::Plant)
            .map(|f| (fault_step(schedule.dt, f.at_s), f.kind))
            .collect();
        faults.sort_by_key(|f| f.0);
        Self {
            faults,
            next_fault: 0,
            gust: None,
            schedule,
            plant,
            wind: Wind::new(scenario.disturbances.wind),
            step_applied: false,
            sensors: SensorModel::new(scenario.sensors),
            scenario: scenario.clone(),
        }
    }

    /// The true state at t_k (before step k).
    #[inline]
    pub fn truth(&self) -> State {
        self.plant.truth()
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// A judge of this flight, starting where the plant starts.
    pub fn judge(&self, record_hz: Option<f64>) -> Judge {
        Judge::new(&self.scenario, record_hz, self.plant.truth().p)
    }

    /// The sensors at t_k (before step k).
    #[inline]
    pub fn sensors(&mut self, k: u64) -> SensorSample {
        self.sensors.sample(self.schedule.t(k), &self.plant)
    }

    /// Advance step k with the rotor command held; returns the true position at t_{k+1}.
    #[inline]
    pub fn step(&mut self, k: u64, cmd: &Command) -> Vector3<f64> {
        let wind = self.disturb(k);
        self.plant.step(cmd, &wind, self.schedule.dt);
        self.plant.state().p
    }

    /// Advance step k with rotor speed commands held (PX4 as the controller,
    /// [`Plant::step_rotors`]); returns the true position at t_{k+1}.
    pub fn step_rotors(&mut self, k: u64, rotor_cmd: &nalgebra::Vector4<f64>) -> Vector3<f64> {
        let wind = self.disturb(k);
        self.plant.step_rotors(rotor_cmd, &wind, self.schedule.dt);
        self.plant.state().p
    }

    /// The disturbances of step k: the mass step when due, and the wind over the step.
    #[inline]
    pub(crate) fn disturb(&mut self, k: u64) -> Vector3<f64> {
        let sc = &self.scenario;
        let t = self.schedule.t(k);
        if let Some(m) = sc.disturbances.mass_step {
            if !self.step_applied && t >= m.at_s {
                self.plant.set_mass_kg(sc.vehicle.mass_kg * m.ratio);
                self.step_applied = true;
            }
        }
        while let Some(&(at, kind)) = self.faults.get(self.next_fault) {
            if at > k {
                break;
            }
            self.next_fault += 1;
            match kind {
                FaultKind::ImuBias {
                    accel_m_s2,
                    gyro_rad_s,
                } => self.sensors.add_bias(accel_m_s2, gyro_rad_s),
                FaultKind::Gust {
                    velocity_ned_m_s,
                    duration_s,
                } => {
                    let end = fault_step(self.schedule.dt, t + duration_s);
                    self.gust = Some((Vector3::from(velocity_ned_m_s), end));
                }
                FaultKind::MotorLoss {
                    rotor,
                    thrust_ratio,
                } => self.plant.set_rotor_thrust_ratio(rotor, thrust_ratio),
                FaultKind::MassStep { ratio } => self
                    .plant
                    .set_mass_kg(self.scenario.vehicle.mass_kg * ratio),
                _ => {}
            }
        }
        let altitude = -self.plant.state().p.z;
        let wind = self.wind.step(altitude, self.schedule.dt);
        match self.gust {
            Some((g, end)) if k < end => wind + g,
            Some(_) => {
                self.gust = None;
                wind
            }
            None => wind,
        }
    }

    /// The plant, to place the vehicle (on the ground for PX4) before the flight.
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    /// The wind now (NED) [m/s].
    pub fn wind(&self) -> Vector3<f64> {
        self.wind.current()
    }
}

/// What an applied change did.
#[derive(Debug, Clone, PartialEq)]
pub struct Applied {
    /// The configuration version after it (the law and gains are the controller's).
    pub version: u64,
    /// A new reference segment, when the trajectory changed.
    pub segment: Option<Segment>,
}

/// How close to the ground a landing vehicle must be to stop its motors [m].
const TOUCHDOWN_M: f64 = 0.05;

/// The position-control side: the controller (law, gains, bumpless switching) and the
/// reference it flies.
pub struct PositionSide {
    controller: PositionController,
    segment: Segment,
    landed: bool,
    pub schedule: Schedule,
    /// The rule book every change is checked by, as loading checked the flight's law.
    rules: crate::rules::LoopModel,
}

impl PositionSide {
    pub fn new(scenario: &Scenario) -> Self {
        let v = &scenario.vehicle;
        let model = Model {
            mass_kg: v.mass_kg * scenario.mass_estimate_ratio,
            max_thrust_n: v.max_thrust_n() * scenario.thrust_coefficient_ratio,
        };
        Self {
            controller: PositionController::new(scenario.law, &GainSet::defaults(), model),
            segment: Segment::initial(scenario),
            landed: false,
            schedule: Schedule::new(&scenario.rates, scenario.duration_s),
            rules: crate::rules::LoopModel::of(scenario),
        }
    }

    /// The law's update on the state at t_k. After a land has touched down, the motors are
    /// stopped (T_d = 0) until another trajectory is flown.
    #[inline]
    pub fn update(&mut self, k: u64, x: &State) -> ThrustVectorSp {
        let t = self.schedule.t(k);
        let r = self.segment.sample(t);
        let sp = self.controller.update(x, &r, self.schedule.dt_pos());
        if !self.landed {
            if let Some(td) = self.segment.trajectory.touchdown_s() {
                self.landed = t - self.segment.start_s >= td && -x.p.z < TOUCHDOWN_M;
            }
        }
        if self.landed {
            return ThrustVectorSp::level(0.0);
        }
        sp
    }

    /// A real vehicle starts where it is (on the ground, say), not at the trajectory's start:
    /// the scenario's trajectory is flown *to* from a hold at `x`, as after a change of
    /// trajectory ([`Segment::then`]), so the take-off is bounded by the transfer's speed and
    /// acceleration. Returns the reference from now on.
    pub fn start_from(&mut self, k: u64, x: &State) -> Segment {
        let t = self.schedule.t(k);
        self.segment = Segment::take_off(self.segment.trajectory, t, &x.p);
        self.controller.bump_version();
        self.segment
    }

    /// Fly `segment` from now on, as it is (no transfer): a plant side that brought the vehicle
    /// to rest at the trajectory's start before its judged part (PX4 through its offboard link)
    /// starts the trajectory itself there, as the in-process flight does at t = 0.
    pub fn fly(&mut self, segment: Segment) {
        self.segment = segment;
        self.landed = false;
        self.controller.bump_version();
    }

    /// Apply a change at the position step k (before its update), with the vehicle at `x`;
    /// refused as a whole, changing nothing, when it does not validate.
    pub fn apply(&mut self, k: u64, x: &State, what: &ChangeWhat) -> Result<Applied, Refused> {
        let mut segment = None;
        // Loading's rule book, with loading's message (`gains.ki: ...`,
        // `attitude_gains.cross_term_weight: ...`): nothing is applied if it refuses.
        match what {
            ChangeWhat::Gains(patch) => {
                let from = self.controller.gains_of(patch.law());
                let g = from
                    .patched(patch)
                    .map_err(|e| Refused(e.within("gains").to_string()))?;
                self.rules
                    .check_change(&from, &g)
                    .map_err(|e| Refused(e.to_string()))?;
                self.controller.set_gains(g)?;
            }
            ChangeWhat::Law(law) => {
                self.rules
                    .check(&self.controller.gains_of(*law))
                    .map_err(|e| Refused(e.to_string()))?;
                self.controller.switch_to(*law)
            }
            ChangeWhat::Trajectory(change) => {
                change
                    .validate()
                    .map_err(|e| Refused(format!("trajectory: {e}")))?;
                let s = self.segment.then(change.resolve(&x.p), self.schedule.t(k));
                self.segment = s;
                self.landed = false;
                self.controller.bump_version();
                segment = Some(s);
            }
        }
        Ok(Applied {
            version: self.controller.version(),
            segment,
        })
    }

    pub fn controller(&self) -> &PositionController {
        &self.controller
    }

    /// The reference flown now.
    pub fn segment(&self) -> Segment {
        self.segment
    }
}

/// The attitude-control side: the inner loop and the conversion to the rotor command.
pub struct AttitudeSide {
    attitude: AttitudeController,
    thrust_scale: f64,
    pub schedule: Schedule,
    /// The inner loop's period, [`Schedule::dt_att`] once (not a u64 → f64 each step).
    dt_att: f64,
}

impl AttitudeSide {
    pub fn new(scenario: &Scenario) -> Self {
        let schedule = Schedule::new(&scenario.rates, scenario.duration_s);
        Self {
            attitude: AttitudeController::new(scenario.attitude, &scenario.vehicle),
            thrust_scale: 1.0 / scenario.thrust_coefficient_ratio,
            dt_att: schedule.dt_att(),
            schedule,
        }
    }

    /// The inner loop's controller (a lane of a batch of them: [`AttitudeController::lane`]).
    pub fn controller(&self) -> &AttitudeController {
        &self.attitude
    }

    /// What the command is scaled by: the rotors make 1/ratio of what is asked.
    pub fn thrust_scale(&self) -> f64 {
        self.thrust_scale
    }

    /// The inner loop's period [s].
    pub fn dt_att(&self) -> f64 {
        self.dt_att
    }

    /// The inner loop on the state at t_k with the latest setpoint. The command is what the
    /// rotors receive: with a thrust-coefficient error they make 1/ratio of what is asked.
    #[inline]
    pub fn update(&mut self, x: &State, sp: &ThrustVectorSp) -> (AttitudeOutput, Command) {
        let out = self.attitude.update(x, sp, self.dt_att);
        let one = |v: f64| L([v]);
        let (thrust, torque) = rotor_command(
            one(out.thrust_n),
            &[one(out.torque.x), one(out.torque.y), one(out.torque.z)],
            one(sp.td),
            one(self.thrust_scale),
        );
        let cmd = Command {
            thrust: thrust.0[0],
            torque: Vector3::new(torque[0].0[0], torque[1].0[0], torque[2].0[0]),
        };
        (out, cmd)
    }
}

/// The rotor command of inner-loop outputs (thrust [N], torque [N m]), lane by lane: stopped
/// where T_d ≤ 0 (landed: no torque either), else scaled by `scale` = 1/ratio of the thrust
/// coefficient. [`AttitudeSide::update`] is its one lane; a batch's inner loops in lanes
/// ([`crate::batch`]) use it for all of theirs.
#[inline(always)]
pub(crate) fn rotor_command<const N: usize>(
    thrust_n: L<N>,
    torque: &[L<N>; 3],
    td: L<N>,
    scale: L<N>,
) -> (L<N>, [L<N>; 3]) {
    let on = |v: L<N>| v.zip(td, |v, td| if td <= 0.0 { 0.0 } else { v });
    let torque = [
        on(torque[0] * scale),
        on(torque[1] * scale),
        on(torque[2] * scale),
    ];
    (on(thrust_n * scale), torque)
}

/// The estimator side: the truth pass-through or the complementary filter.
pub enum EstimatorSide {
    Truth(Truth),
    Complementary(Box<Complementary>),
}

impl EstimatorSide {
    pub fn new(scenario: &Scenario) -> Self {
        match scenario.estimator {
            EstimatorKind::Truth => EstimatorSide::Truth(Truth),
            EstimatorKind::Complementary => {
                let r0 = scenario.trajectory.sample(0.0);
                let n = (scenario.sensors.fix_delay_s * scenario.rates.plant_hz as f64).ceil()
                    as usize
                    + 8;
                EstimatorSide::Complementary(Box::new(Complementary::new(
                    scenario.estimator_gains,
                    r0.p,
                    nalgebra::UnitQuaternion::identity(),
                    n,
                )))
            }
        }
    }

    /// The estimate at t_k from the truth (pass-through) or the sensors (filter).
    #[inline]
    pub fn update(&mut self, truth: &State, sensors: &SensorSample) -> State {
        match self {
            EstimatorSide::Truth(t) => t.update(truth),
            EstimatorSide::Complementary(c) => c.update(sensors),
        }
    }
}

/// The level, hover-thrust setpoint the inner loop holds before the first law output.
pub fn initial_setpoint(scenario: &Scenario) -> ThrustVectorSp {
    ThrustVectorSp::level(scenario.vehicle.mass_kg * scenario.mass_estimate_ratio * vehicle::G)
}

/// The plant step from which a change scripted at `at_s` applies: the first position-loop
/// step at or after it.
pub fn change_step(schedule: &Schedule, at_s: f64) -> u64 {
    let k = (at_s / schedule.dt - 1e-9).ceil().max(0.0) as u64;
    k.div_ceil(schedule.n_pos) * schedule.n_pos
}

/// Fly one scenario in-process, lockstep: the same sides the processes run, in one loop,
/// with the scenario's scripted changes applied at their steps (and its faults injected,
/// [`fly`]).
pub fn run(scenario: &Scenario, record_hz: Option<f64>) -> (RunResult, Option<Recording>) {
    let f = fly(scenario, record_hz);
    (f.result, f.recording)
}

/// A flight's result, its recording, and what its faults did.
#[derive(Debug, Clone)]
pub struct Flown {
    pub result: RunResult,
    pub recording: Option<Recording>,
    /// With faults: detection, recovery, deviation, outcome ([`crate::failsafe`]).
    pub faults: Option<FaultReport>,
    /// With faults: the failsafe transitions (attitude loop, plant ESCs) in flight.
    pub transitions: Vec<(f64, &'static str, Mode, Mode)>,
}

/// [`run`], with the faults' report. Process faults (kill, stop, load) need the processes:
/// the caller refuses them ([`Scenario::faults`] holds them all).
pub fn fly(scenario: &Scenario, record_hz: Option<f64>) -> Flown {
    fly_tapped(scenario, record_hz, &mut NoTap)
}

/// What an in-process flight shows of its topics: each sample the processes would publish,
/// when they would publish it (the flight recorder's view, `quadstack sim --record`). `k` is
/// the plant step. Every method does nothing unless implemented.
pub trait Tap {
    /// The plant's true state at the start of step `k` (the `truth` topic).
    fn truth(&mut self, _k: u64, _x: &State) {}
    /// The sensor sample of step `k`, with a fusing estimator.
    fn sensors(&mut self, _k: u64, _s: &SensorSample) {}
    /// The estimate published for step `k` (`state`).
    fn estimate(&mut self, _k: u64, _x: &State) {}
    /// Position control's output (`thrust_vector_sp`).
    fn setpoint(&mut self, _k: u64, _sp: &ThrustVectorSp, _c: &PositionController) {}
    /// The inner loop's output (`rate_thrust_sp`, `actuator`), in the failsafe's mode.
    fn command(&mut self, _k: u64, _out: &AttitudeOutput, _cmd: &Command, _mode: Mode) {}
    /// The reference flown from step `k` on (`reference`), with the configuration's version.
    fn reference(&mut self, _k: u64, _segment: &Segment, _version: u64) {}
    /// A scripted change, applied or refused (`change_result`).
    fn change(
        &mut self,
        _k: u64,
        _what: &ChangeWhat,
        _outcome: &Result<Applied, Refused>,
        _c: &PositionController,
    ) {
    }
}

/// A flight nobody watches.
pub struct NoTap;
impl Tap for NoTap {}

/// [`fly`], showing its topics to `tap`.
pub fn fly_tapped<T: Tap>(scenario: &Scenario, record_hz: Option<f64>, tap: &mut T) -> Flown {
    if scenario.faults.iter().any(|f| f.in_process()) || scenario.limits.any() {
        return faulted::fly_faulted(scenario, record_hz, tap);
    }
    let mut f = Nominal::new(scenario, record_hz, tap);
    for k in 0..f.sides.sched.steps {
        let cmd = f.control(k, tap);
        let p = f.sides.plant.step(k, &cmd);
        if !f.judge(k, &p) {
            break;
        }
    }
    f.finish()
}

/// What [`Nominal::outer`] did at a step: the estimate, whether the position loop ran (a new
/// setpoint) and whether the inner loop is due.
pub(crate) struct Outer {
    pub(crate) x: State,
    pub(crate) position_ran: bool,
    pub(crate) attitude_due: bool,
}

/// A flight without in-process faults or limits, one plant step at a time: the loops at
/// their rates before the plant step ([`Nominal::control`]), the judge after it
/// ([`Nominal::judge`]). [`fly_tapped`] steps the plant between them alone; a batch
/// ([`crate::batch`]) steps the plants of several such flights together, and may step their
/// inner loops together too ([`Nominal::outer`] up to the inner loop, then
/// [`Nominal::commanded`] with its output).
pub(crate) struct Nominal<'a> {
    pub(crate) sides: Sides,
    changes: Scripted<'a>,
    sp: ThrustVectorSp,
    cmd: Command,
    thrust: f64,
    omega_d: Vector3<f64>,
    /// The next steps the position and inner loops are due at ([`Schedule::position_due`]
    /// and [`Schedule::attitude_due`] for steps taken in order, without a division a step).
    next_pos: u64,
    next_att: u64,
}

impl<'a> Nominal<'a> {
    pub(crate) fn new<T: Tap>(scenario: &'a Scenario, record_hz: Option<f64>, tap: &mut T) -> Self {
        let sides = Sides::new(scenario, record_hz);
        let position = &sides.position;
        tap.reference(0, &position.segment(), position.controller().version());
        Self {
            changes: Scripted::new(scenario, &sides.sched),
            sp: initial_setpoint(scenario),
            cmd: Command::hover(&scenario.vehicle),
            thrust: scenario.vehicle.hover_thrust_n(),
            omega_d: Vector3::zeros(),
            next_pos: 0,
            next_att: 0,
            sides,
        }
    }

    /// Step k up to the plant: sensors, estimate, the position loop and the inner loop when
    /// due. Returns the command the plant holds over the step. Steps come in order, from 0.
    #[inline]
    pub(crate) fn control<T: Tap>(&mut self, k: u64, tap: &mut T) -> Command {
        let outer = self.outer(k, tap);
        if outer.attitude_due {
            let (out, c) = self.sides.attitude.update(&outer.x, &self.sp);
            tap.command(k, &out, &c, Mode::Nominal);
            self.cmd = c;
            self.commanded(k, out.thrust_n, out.omega_d);
        }
        self.cmd
    }

    /// Step k up to the inner loop: sensors, estimate, the position loop when due (its
    /// setpoint then [`Self::setpoint`]). The inner loop, when due, flies the estimate
    /// returned and the setpoint, and its output goes to [`Self::commanded`].
    #[inline(always)]
    pub(crate) fn outer<T: Tap>(&mut self, k: u64, tap: &mut T) -> Outer {
        debug_assert!(k <= self.next_pos && k <= self.next_att, "steps in order");
        let s = &mut self.sides;
        let truth = s.plant.truth();
        tap.truth(k, &truth);
        let x = if s.fusing {
            let sensors = s.plant.sensors(k);
            tap.sensors(k, &sensors);
            s.estimator.update(&truth, &sensors)
        } else {
            s.estimator.update(&truth, &IDLE)
        };
        tap.estimate(k, &x);
        if s.fusing {
            s.judge.record_estimate(&x, &truth);
        }
        let position_ran = k == self.next_pos;
        if position_ran {
            self.next_pos += s.sched.n_pos;
            self.changes
                .apply_due(k, &x, &mut s.position, &mut s.judge, tap);
            self.sp = s.position.update(k, &x);
            tap.setpoint(k, &self.sp, s.position.controller());
            s.judge
                .set_mass_estimate(s.position.controller().law().terms().mass_estimate_kg);
        }
        let attitude_due = k == self.next_att;
        if attitude_due {
            self.next_att += s.sched.n_att;
        }
        Outer {
            x,
            position_ran,
            attitude_due,
        }
    }

    /// The inner loop's collective thrust and ω_d of step k (before the thrust-coefficient
    /// scaling: what the judge's effort and chattering take). [`Self::control`] calls it; a
    /// batch whose inner loops step in lanes calls it instead and holds the rotor command
    /// itself (the one [`Self::control`] would return).
    #[inline]
    pub(crate) fn commanded(&mut self, k: u64, thrust_n: f64, omega_d: Vector3<f64>) {
        self.thrust = thrust_n;
        self.omega_d = omega_d;
        self.sides
            .judge
            .record_command(k, self.thrust, &self.omega_d);
    }

    /// The thrust-vector setpoint the inner loop flies.
    pub(crate) fn setpoint(&self) -> &ThrustVectorSp {
        &self.sp
    }

    /// The inner loop's side.
    pub(crate) fn attitude(&self) -> &AttitudeSide {
        &self.sides.attitude
    }

    /// Judge the position `p` the plant step k reached; false once the vehicle is lost.
    #[inline]
    pub(crate) fn judge(&mut self, k: u64, p: &Vector3<f64>) -> bool {
        self.sides.judge.step(k, p, self.thrust, &self.omega_d)
    }

    pub(crate) fn finish(self) -> Flown {
        let (result, recording) = self.sides.judge.finish();
        Flown {
            result,
            recording,
            faults: None,
            transitions: Vec::new(),
        }
    }
}

/// The sides of one in-process flight and its judge.
pub(crate) struct Sides {
    pub(crate) plant: PlantSide,
    judge: Judge,
    position: PositionSide,
    attitude: AttitudeSide,
    estimator: EstimatorSide,
    fusing: bool,
    pub(crate) sched: Schedule,
}

impl Sides {
    fn new(scenario: &Scenario, record_hz: Option<f64>) -> Self {
        let plant = PlantSide::new(scenario);
        Self {
            judge: plant.judge(record_hz),
            position: PositionSide::new(scenario),
            attitude: AttitudeSide::new(scenario),
            estimator: EstimatorSide::new(scenario),
            fusing: scenario.estimator != EstimatorKind::Truth,
            sched: plant.schedule,
            plant,
        }
    }
}

/// With the truth estimator nothing reads the sensors: they are not sampled (6% of a
/// flight's time; the sensor model's own generator makes the results the same either way).
const IDLE: SensorSample = SensorSample {
    t_s: 0.0,
    accel: Vector3::new(0.0, 0.0, 0.0),
    gyro: Vector3::new(0.0, 0.0, 0.0),
    fix: None,
};

/// The scenario's scripted changes, applied at their steps.
struct Scripted<'a> {
    changes: Vec<(u64, &'a ChangeWhat)>,
    next: usize,
}

impl<'a> Scripted<'a> {
    fn new(scenario: &'a Scenario, sched: &Schedule) -> Self {
        Self {
            changes: scenario
                .changes
                .iter()
                .map(|c| (change_step(sched, c.at_s), &c.what))
                .collect(),
            next: 0,
        }
    }

    fn apply_due<T: Tap>(
        &mut self,
        k: u64,
        x: &State,
        position: &mut PositionSide,
        judge: &mut Judge,
        tap: &mut T,
    ) {
        while self.next < self.changes.len() && self.changes[self.next].0 <= k {
            // Scripted changes were validated at load; one refused here is a defect of that
            // check, and the flight goes on without it (as the stack's would).
            let what = self.changes[self.next].1;
            let outcome = position.apply(k, x, what);
            tap.change(k, what, &outcome, position.controller());
            if let Ok(a) = outcome {
                if let Some(s) = a.segment {
                    judge.set_reference(s);
                    tap.reference(k, &s, a.version);
                }
            }
            self.next += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use position_control::gains::GainPatch;
    use position_control::LawKind;

    /// A switch or gains a load would refuse (SM with c = 1 on the Iris: the cross-term
    /// bound) are refused where every live and scripted change is applied, with the load's
    /// message, and change nothing.
    #[test]
    fn a_change_a_load_would_refuse_is_refused_with_its_message() {
        let sc = Scenario::from_toml_str(
            "law = \"PID\"\ntrajectory = { kind = \"hover\" }\n[attitude_gains]\ncross_term_weight = 1.0\n",
            std::path::Path::new("t.toml"),
        )
        .unwrap();
        let mut side = PositionSide::new(&sc);
        let x = State::at_rest(Vector3::new(0.0, 0.0, -2.0));
        let mut mu = GainPatch::new(LawKind::Sm);
        mu.set("mu", 2.0).unwrap();
        for what in [ChangeWhat::Law(LawKind::Sm), ChangeWhat::Gains(mu)] {
            let Err(Refused(e)) = side.apply(0, &x, &what) else {
                panic!("{what:?} was applied")
            };
            assert!(
                e.starts_with("attitude_gains.cross_term_weight: 1 is above"),
                "{e}"
            );
        }
        assert_eq!(side.controller().version(), 0, "nothing changed");
        assert_eq!(side.controller().kind(), LawKind::Pid);
    }
}
