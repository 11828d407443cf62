//! The in-process closed loop: plant → (truth) estimator → position law → inner loop →
//! plant, in lockstep at the plant rate, with the loops at their own rates (zero-order hold
//! between updates). No IPC and no clock: the multi-process stack runs the same library
//! calls, one per process.
//!
//! No heap allocation inside the step loop: metrics are accumulated online and the optional
//! recorder's buffer is reserved before the loop starts.

use attitude_control::{AttitudeController, AttitudeOutput};
use estimator::{Complementary, ComplementaryGains, EstimatorKind, Truth};
use hil_bridge::{Command, Plant, PlantOptions, SensorModel, Wind};
use nalgebra::Vector3;
use position_control::{Law, LawKind, Model, ThrustVectorSp};
use serde::{Deserialize, Serialize};
use vehicle::{SensorSample, State};

use crate::metrics::{AxisSet, Effort, EffortAccumulator, Tracking, WindowMean, ST_BAND};
use crate::scenario::Scenario;

/// Errors beyond this mean the vehicle is lost: the run stops and is marked diverged.
const DIVERGED_M: f64 = 50.0;
/// Window at the end of a run over which the steady offset is measured [s].
pub const OFFSET_WINDOW_S: f64 = 20.0;

/// What a mass step did to the altitude loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MassStepResult {
    pub at_s: f64,
    pub ratio: f64,
    /// Time from the step until |e_z| is back inside the 5% band for good [s]; 0 if it never
    /// left it; `None` if it never came back.
    pub recovery_s: Option<f64>,
    /// Largest |e_z| after the step [m].
    pub peak_error_m: f64,
    /// The controller's mass estimate at the end [kg] (changes only for ABS).
    pub mass_estimate_final_kg: f64,
    /// The true mass after the step [kg].
    pub mass_true_kg: f64,
}

/// The result of one run, in compare's JSON run format.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    pub law: LawKind,
    pub trajectory: String,
    pub condition: String,
    pub vehicle: String,
    pub duration_s: f64,
    pub metrics: AxisSet,
    /// Sum of the x, y, z settling times (the thesis's PID figure); `None` if any never settles.
    pub st_sum_s: Option<f64>,
    pub effort: Effort,
    /// Mean signed error over the last [`OFFSET_WINDOW_S`] seconds (steady offset) [m].
    pub steady_offset_m: [f64; 3],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_step: Option<MassStepResult>,
    /// True when the vehicle was lost (|e| > 50 m or a non-finite state) and the run stopped.
    pub diverged: bool,
    /// How far the estimate was from the truth (absent with the truth estimator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimation: Option<EstimationError>,
}

/// RMS of the estimation error over a flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimationError {
    pub position_rms_m: f64,
    pub velocity_rms_m_s: f64,
    pub attitude_rms_deg: f64,
    pub samples: u64,
}

/// One recorded sample (at the recorder's rate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub p: Vector3<f64>,
    pub p_d: Vector3<f64>,
    pub thrust_n: f64,
    pub omega_d: Vector3<f64>,
    pub mass_estimate_kg: f64,
}

/// The recorded time series of a run.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub samples: Vec<Sample>,
}

impl Recording {
    /// CSV: t, position, reference, error (NED), thrust, ω_d (FRD), mass estimate.
    pub fn write_csv(&self, path: &std::path::Path) -> std::io::Result<()> {
        use std::io::Write;
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(
            w,
            "t_s,x_m,y_m,z_m,xd_m,yd_m,zd_m,ex_m,ey_m,ez_m,thrust_n,wdx_rad_s,wdy_rad_s,wdz_rad_s,mass_estimate_kg"
        )?;
        for s in &self.samples {
            let e = s.p - s.p_d;
            writeln!(
                w,
                "{:.4},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.5},{:.6},{:.6},{:.6},{:.5}",
                s.t, s.p.x, s.p.y, s.p.z, s.p_d.x, s.p_d.y, s.p_d.z, e.x, e.y, e.z, s.thrust_n, s.omega_d.x,
                s.omega_d.y, s.omega_d.z, s.mass_estimate_kg
            )?;
        }
        w.flush()
    }
}

/// Which loop runs at which plant step. Plant step k covers [t_k, t_k+1), t_k = k·dt; the
/// position law runs when k is a multiple of `n_pos`, the inner loop when k is a multiple of
/// `n_att`, each on the state at t_k. Every process of a lockstep deployment uses this same
/// schedule, which is what makes it deterministic and equal to the in-process run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Plant step [s].
    pub dt: f64,
    /// Plant step [ns].
    pub dt_ns: u64,
    pub n_att: u64,
    pub n_pos: u64,
    /// Plant steps in the flight.
    pub steps: u64,
}

impl Schedule {
    pub fn new(rates: &crate::scenario::Rates, duration_s: f64) -> Self {
        Self {
            dt: 1.0 / rates.plant_hz as f64,
            dt_ns: 1_000_000_000 / rates.plant_hz as u64,
            n_att: (rates.plant_hz / rates.attitude_hz) as u64,
            n_pos: (rates.plant_hz / rates.position_hz) as u64,
            steps: (duration_s * rates.plant_hz as f64).round() as u64,
        }
    }
    /// t_k [s].
    #[inline]
    pub fn t(&self, k: u64) -> f64 {
        k as f64 * self.dt
    }
    #[inline]
    pub fn position_due(&self, k: u64) -> bool {
        k.is_multiple_of(self.n_pos)
    }
    #[inline]
    pub fn attitude_due(&self, k: u64) -> bool {
        k.is_multiple_of(self.n_att)
    }
    pub fn dt_pos(&self) -> f64 {
        self.n_pos as f64 * self.dt
    }
    pub fn dt_att(&self) -> f64 {
        self.n_att as f64 * self.dt
    }
}

/// The plant side of a flight: the plant, the wind and disturbances, and the judge (metrics
/// against the reference). The plant process is a shell around this.
pub struct PlantSide {
    scenario: Scenario,
    pub schedule: Schedule,
    plant: Plant,
    wind: Wind,
    tracking: Tracking,
    effort: EffortAccumulator,
    offset: WindowMean,
    offset_from: f64,
    st_band: f64,
    step_peak: f64,
    step_last_out: Option<f64>,
    step_applied: bool,
    diverged: bool,
    t_end: f64,
    mass_estimate_kg: f64,
    recording: Option<(u64, Vec<Sample>)>,
    sensors: SensorModel,
    est_sq: [f64; 3],
    est_n: u64,
}

impl PlantSide {
    /// The plant at rest on the first reference point. With `record_hz`, a time series is kept
    /// (its buffer reserved now, so stepping never allocates).
    pub fn new(scenario: &Scenario, record_hz: Option<f64>) -> Self {
        let v = &scenario.vehicle;
        let schedule = Schedule::new(&scenario.rates, scenario.duration_s);
        let r0 = scenario.trajectory.sample(0.0);
        let mut plant = Plant::new(
            v,
            PlantOptions {
                ideal_actuators: scenario.plant.ideal_actuators,
                drag: scenario.plant.drag,
            },
            r0.p,
        );
        plant.set_external_force(Vector3::from(scenario.disturbances.force_ned_n));
        let l = scenario.trajectory.characteristic_length_m();
        let mut tracking = Tracking::new(l);
        tracking.push(0.0, &(plant.truth().p - r0.p));
        let recording = record_hz.map(|hz| {
            let every = ((scenario.rates.plant_hz as f64 / hz).round() as u64).max(1);
            (
                every,
                Vec::with_capacity((schedule.steps / every + 2) as usize),
            )
        });
        Self {
            schedule,
            plant,
            wind: Wind::new(scenario.disturbances.wind),
            tracking,
            effort: EffortAccumulator::default(),
            offset: WindowMean::default(),
            offset_from: scenario.duration_s - OFFSET_WINDOW_S,
            st_band: ST_BAND * l,
            step_peak: 0.0,
            step_last_out: None,
            step_applied: false,
            diverged: false,
            t_end: 0.0,
            mass_estimate_kg: v.mass_kg * scenario.mass_estimate_ratio,
            recording,
            sensors: SensorModel::new(scenario.sensors),
            est_sq: [0.0; 3],
            est_n: 0,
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

    /// The sensors at t_k (before step k).
    #[inline]
    pub fn sensors(&mut self, k: u64) -> SensorSample {
        self.sensors.sample(self.schedule.t(k), &self.plant)
    }

    /// Judge the estimate of the state at t_k (before step k).
    #[inline]
    pub fn record_estimate(&mut self, estimate: &State) {
        let x = self.plant.truth();
        self.est_sq[0] += (estimate.p - x.p).norm_squared();
        self.est_sq[1] += (estimate.v - x.v).norm_squared();
        self.est_sq[2] += estimate.q.angle_to(&x.q).to_degrees().powi(2);
        self.est_n += 1;
    }

    /// Note what the inner loop commanded at step k (for effort and chattering).
    #[inline]
    pub fn record_command(&mut self, k: u64, thrust_n: f64, omega_d: &Vector3<f64>) {
        self.effort.push(
            self.schedule.t(k),
            self.schedule.dt_att(),
            thrust_n,
            omega_d,
        );
    }

    /// The controller's current mass estimate (for the mass-step report).
    pub fn set_mass_estimate(&mut self, kg: f64) {
        self.mass_estimate_kg = kg;
    }

    /// Advance step k with the rotor command held; judge the result. Returns false once the
    /// vehicle is lost (the flight then stops).
    #[inline]
    pub fn step(&mut self, k: u64, cmd: &Command, thrust_n: f64, omega_d: &Vector3<f64>) -> bool {
        let sc = &self.scenario;
        let dt = self.schedule.dt;
        let t = self.schedule.t(k);
        if let Some(m) = sc.disturbances.mass_step {
            if !self.step_applied && t >= m.at_s {
                self.plant.set_mass_kg(sc.vehicle.mass_kg * m.ratio);
                self.step_applied = true;
            }
        }
        let altitude = -self.plant.state().p.z;
        let wind = self.wind.step(altitude, dt);
        self.plant.step(cmd, &wind, dt);

        let tn = self.schedule.t(k + 1);
        let p = self.plant.state().p;
        let pd = sc.trajectory.sample(tn).p;
        let e = p - pd;
        self.t_end = tn;
        if !e.iter().all(|v| v.is_finite()) || e.norm() > DIVERGED_M {
            self.diverged = true;
            return false;
        }
        self.tracking.push(tn, &e);
        if tn >= self.offset_from {
            self.offset.push(&e);
        }
        if self.step_applied {
            self.step_peak = self.step_peak.max(e.z.abs());
            if e.z.abs() > self.st_band {
                self.step_last_out = Some(tn);
            }
        }
        if let Some((every, buf)) = self.recording.as_mut() {
            if (k + 1).is_multiple_of(*every) {
                buf.push(Sample {
                    t: tn,
                    p,
                    p_d: pd,
                    thrust_n,
                    omega_d: *omega_d,
                    mass_estimate_kg: self.mass_estimate_kg,
                });
            }
        }
        true
    }

    /// The flight's result.
    pub fn finish(self, law: LawKind) -> (RunResult, Option<Recording>) {
        let sc = &self.scenario;
        let metrics = self.tracking.finish();
        let dt = self.schedule.dt;
        let t = self.t_end;
        let diverged = self.diverged;
        let mass_step = sc.disturbances.mass_step.map(|m| {
            let last = self.step_last_out;
            let settled_at_end = last.is_none_or(|tl| tl < t);
            MassStepResult {
                at_s: m.at_s,
                ratio: m.ratio,
                recovery_s: if diverged || !settled_at_end {
                    None
                } else {
                    Some(last.map_or(0.0, |tl| tl + dt - m.at_s))
                },
                peak_error_m: self.step_peak,
                mass_estimate_final_kg: self.mass_estimate_kg,
                mass_true_kg: sc.vehicle.mass_kg * m.ratio,
            }
        });
        let result = RunResult {
            law,
            trajectory: sc.trajectory.name().to_string(),
            condition: sc.condition.clone(),
            vehicle: sc.vehicle.name.clone(),
            duration_s: sc.duration_s,
            st_sum_s: if diverged { None } else { metrics.st_sum() },
            metrics,
            effort: self.effort.finish(),
            steady_offset_m: self.offset.mean().into(),
            mass_step,
            diverged,
            estimation: (sc.estimator != EstimatorKind::Truth && self.est_n > 0).then(|| {
                let n = self.est_n as f64;
                EstimationError {
                    position_rms_m: (self.est_sq[0] / n).sqrt(),
                    velocity_rms_m_s: (self.est_sq[1] / n).sqrt(),
                    attitude_rms_deg: (self.est_sq[2] / n).sqrt(),
                    samples: self.est_n,
                }
            }),
        };
        (
            result,
            self.recording.map(|(_, samples)| Recording { samples }),
        )
    }
}

/// The position-control side: the law and the reference.
pub struct PositionSide {
    law: Law,
    trajectory: position_control::Trajectory,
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
            law: Law::new(scenario.law, model),
            trajectory: scenario.trajectory,
            schedule: Schedule::new(&scenario.rates, scenario.duration_s),
        }
    }

    /// The law's update on the state at t_k.
    #[inline]
    pub fn update(&mut self, k: u64, x: &State) -> ThrustVectorSp {
        let r = self.trajectory.sample(self.schedule.t(k));
        self.law.update(x, &r, self.schedule.dt_pos())
    }

    pub fn law(&self) -> &Law {
        &self.law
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
                    ComplementaryGains::default(),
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

/// Fly one scenario in-process, lockstep: the same sides the processes run, in one loop.
pub fn run(scenario: &Scenario, record_hz: Option<f64>) -> (RunResult, Option<Recording>) {
    let mut plant = PlantSide::new(scenario, record_hz);
    let mut position = PositionSide::new(scenario);
    let mut attitude = AttitudeSide::new(scenario);
    let mut estimator = EstimatorSide::new(scenario);
    let fusing = scenario.estimator != EstimatorKind::Truth;
    let sched = plant.schedule;
    let mut sp = initial_setpoint(scenario);
    let mut cmd = Command::hover(&scenario.vehicle);
    let mut thrust = scenario.vehicle.hover_thrust_n();
    let mut omega_d = Vector3::zeros();
    for k in 0..sched.steps {
        let sensors = plant.sensors(k);
        let x = estimator.update(&plant.truth(), &sensors);
        if fusing {
            plant.record_estimate(&x);
        }
        if sched.position_due(k) {
            sp = position.update(k, &x);
            plant.set_mass_estimate(position.law().terms().mass_estimate_kg);
        }
        if sched.attitude_due(k) {
            let (out, c) = attitude.update(&x, &sp);
            cmd = c;
            thrust = out.thrust_n;
            omega_d = out.omega_d;
            plant.record_command(k, thrust, &omega_d);
        }
        if !plant.step(k, &cmd, thrust, &omega_d) {
            break;
        }
    }
    plant.finish(position.law().kind())
}
