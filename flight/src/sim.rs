//! The in-process closed loop: plant → estimator → position law → inner loop → plant, in
//! lockstep at the plant rate, with the loops at their own rates (zero-order hold between
//! updates), judged by [`crate::judge::Judge`]. No IPC and no clock: the multi-process stack
//! runs the same sides, one per process, and applies the same changes at the same steps.
//!
//! No heap allocation inside the step loop: metrics are accumulated online and the optional
//! recorder's buffer is reserved before the loop starts (a change allocates when applied).

use attitude_control::{AttitudeController, AttitudeOutput};
use estimator::{Complementary, EstimatorKind, Truth};
use hil_bridge::{Command, Plant, PlantOptions, SensorModel, Wind};
use nalgebra::Vector3;
use position_control::gains::GainSet;
use position_control::{Model, PositionController, Refused, ThrustVectorSp};
use vehicle::{SensorSample, State};

use crate::changes::ChangeWhat;
pub use crate::judge::{
    EstimationError, Judge, MassStepResult, Recording, RunResult, Sample, Segment, OFFSET_WINDOW_S,
};
use crate::scenario::Scenario;
pub use crate::schedule::Schedule;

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
        Self {
            schedule: Schedule::new(&scenario.rates, scenario.duration_s),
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
    fn disturb(&mut self, k: u64) -> Vector3<f64> {
        let sc = &self.scenario;
        let t = self.schedule.t(k);
        if let Some(m) = sc.disturbances.mass_step {
            if !self.step_applied && t >= m.at_s {
                self.plant.set_mass_kg(sc.vehicle.mass_kg * m.ratio);
                self.step_applied = true;
            }
        }
        let altitude = -self.plant.state().p.z;
        self.wind.step(altitude, self.schedule.dt)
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

    /// Apply a change at the position step k (before its update), with the vehicle at `x`;
    /// refused as a whole, changing nothing, when it does not validate.
    pub fn apply(&mut self, k: u64, x: &State, what: &ChangeWhat) -> Result<Applied, Refused> {
        let mut segment = None;
        match what {
            ChangeWhat::Gains { law, values } => {
                self.controller.set_gains(*law, values)?;
            }
            ChangeWhat::Law(law) => self.controller.switch_to(*law),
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
}

impl AttitudeSide {
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            attitude: AttitudeController::new(scenario.attitude, &scenario.vehicle),
            thrust_scale: 1.0 / scenario.thrust_coefficient_ratio,
            schedule: Schedule::new(&scenario.rates, scenario.duration_s),
        }
    }

    /// The inner loop on the state at t_k with the latest setpoint. The command is what the
    /// rotors receive: with a thrust-coefficient error they make 1/ratio of what is asked.
    #[inline]
    pub fn update(&mut self, x: &State, sp: &ThrustVectorSp) -> (AttitudeOutput, Command) {
        let out = self.attitude.update(x, sp, self.schedule.dt_att());
        // T_d = 0: the motors are stopped (landed), no torque either.
        if sp.td <= 0.0 {
            let off = Command {
                thrust: 0.0,
                torque: Vector3::zeros(),
            };
            return (out, off);
        }
        let cmd = Command {
            thrust: out.thrust_n * self.thrust_scale,
            torque: out.torque * self.thrust_scale,
        };
        (out, cmd)
    }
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
/// with the scenario's scripted changes applied at their steps.
pub fn run(scenario: &Scenario, record_hz: Option<f64>) -> (RunResult, Option<Recording>) {
    let mut plant = PlantSide::new(scenario);
    let mut judge = plant.judge(record_hz);
    let mut position = PositionSide::new(scenario);
    let mut attitude = AttitudeSide::new(scenario);
    let mut estimator = EstimatorSide::new(scenario);
    let fusing = scenario.estimator != EstimatorKind::Truth;
    let sched = plant.schedule;
    let changes: Vec<(u64, &ChangeWhat)> = scenario
        .changes
        .iter()
        .map(|c| (change_step(&sched, c.at_s), &c.what))
        .collect();
    let mut next_change = 0;
    let mut sp = initial_setpoint(scenario);
    let mut cmd = Command::hover(&scenario.vehicle);
    let mut thrust = scenario.vehicle.hover_thrust_n();
    let mut omega_d = Vector3::zeros();
    // With the truth estimator nothing reads the sensors: they are not sampled (6% of a
    // flight's time; the sensor model's own generator makes the results the same either way).
    let idle = SensorSample {
        t_s: 0.0,
        accel: Vector3::zeros(),
        gyro: Vector3::zeros(),
        fix: None,
    };
    for k in 0..sched.steps {
        let sensors = if fusing { plant.sensors(k) } else { idle };
        let truth = plant.truth();
        let x = estimator.update(&truth, &sensors);
        if fusing {
            judge.record_estimate(&x, &truth);
        }
        if sched.position_due(k) {
            while next_change < changes.len() && changes[next_change].0 <= k {
                // Scripted changes were validated at load; one refused here is a defect of
                // that check, and the flight goes on without it (as the stack's would).
                if let Ok(a) = position.apply(k, &x, changes[next_change].1) {
                    if let Some(s) = a.segment {
                        judge.set_reference(s);
                    }
                }
                next_change += 1;
            }
            sp = position.update(k, &x);
            judge.set_mass_estimate(position.controller().law().terms().mass_estimate_kg);
        }
        if sched.attitude_due(k) {
            let (out, c) = attitude.update(&x, &sp);
            cmd = c;
            thrust = out.thrust_n;
            omega_d = out.omega_d;
            judge.record_command(k, thrust, &omega_d);
        }
        let p = plant.step(k, &cmd);
        if !judge.step(k, &p, thrust, &omega_d) {
            break;
        }
    }
    judge.finish()
}
