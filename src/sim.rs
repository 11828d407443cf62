//! The in-process closed loop: plant → (truth) estimator → position law → inner loop →
//! plant, in lockstep at the plant rate, with the loops at their own rates (zero-order hold
//! between updates). No IPC and no clock: the multi-process stack runs the same library
//! calls, one per process.
//!
//! No heap allocation inside the step loop: metrics are accumulated online and the optional
//! recorder's buffer is reserved before the loop starts.

use attitude_control::{AttitudeController, AttitudeOutput};
use estimator::Truth;
use hil_bridge::{Command, Plant, PlantOptions, Wind};
use nalgebra::Vector3;
use position_control::{Law, LawKind, Model, ThrustVectorSp};
use serde::Serialize;

use crate::metrics::{AxisSet, Effort, EffortAccumulator, Tracking, WindowMean, ST_BAND};
use crate::scenario::Scenario;

/// Errors beyond this mean the vehicle is lost: the run stops and is marked diverged.
const DIVERGED_M: f64 = 50.0;
/// Window at the end of a run over which the steady offset is measured [s].
pub const OFFSET_WINDOW_S: f64 = 20.0;

/// What a mass step did to the altitude loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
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
#[derive(Debug, Clone, Serialize)]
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

/// A run's loop configuration, derived from the scenario.
pub struct Simulation {
    scenario: Scenario,
    plant: Plant,
    wind: Wind,
    estimator: Truth,
    law: Law,
    attitude: AttitudeController,
}

impl Simulation {
    pub fn new(scenario: &Scenario) -> Self {
        let v = &scenario.vehicle;
        let r0 = scenario.trajectory.sample(0.0);
        let plant = Plant::new(
            v,
            PlantOptions {
                ideal_actuators: scenario.plant.ideal_actuators,
                drag: scenario.plant.drag,
            },
            r0.p,
        );
        let model = Model {
            mass_kg: v.mass_kg * scenario.mass_estimate_ratio,
            max_thrust_n: v.max_thrust_n() * scenario.thrust_coefficient_ratio,
        };
        let mut plant = plant;
        plant.set_external_force(Vector3::from(scenario.disturbances.force_ned_n));
        Self {
            plant,
            wind: Wind::new(scenario.disturbances.wind),
            estimator: Truth,
            law: Law::new(scenario.law, model),
            attitude: AttitudeController::new(scenario.attitude, v),
            scenario: scenario.clone(),
        }
    }

    /// Fly the scenario. With `record_hz`, also return the time series at that rate.
    pub fn run(mut self, record_hz: Option<f64>) -> (RunResult, Option<Recording>) {
        let sc = &self.scenario;
        let rates = sc.rates;
        let dt = 1.0 / rates.plant_hz as f64;
        let n_att = (rates.plant_hz / rates.attitude_hz) as u64;
        let n_pos = (rates.plant_hz / rates.position_hz) as u64;
        let dt_att = n_att as f64 * dt;
        let dt_pos = n_pos as f64 * dt;
        let steps = (sc.duration_s * rates.plant_hz as f64).round() as u64;
        let l = sc.trajectory.characteristic_length_m();

        let mut recording = record_hz.map(|hz| {
            let every = ((rates.plant_hz as f64 / hz).round() as u64).max(1);
            (every, Vec::with_capacity((steps / every + 2) as usize))
        });

        let mut tracking = Tracking::new(l);
        let mut effort = EffortAccumulator::default();
        let mut offset = WindowMean::default();
        let offset_from = sc.duration_s - OFFSET_WINDOW_S;
        let mass_step = sc.disturbances.mass_step;
        let st_band = ST_BAND * l;
        let mut step_peak = 0.0f64;
        let mut step_last_out: Option<f64> = None;
        let mut step_applied = false;

        let thrust_scale = 1.0 / sc.thrust_coefficient_ratio;
        let mut sp = ThrustVectorSp::level(self.law.terms().mass_estimate_kg * vehicle::G);
        let mut out = AttitudeOutput {
            thrust_n: sc.vehicle.hover_thrust_n(),
            thrust_normalised: 0.0,
            torque: Vector3::zeros(),
            omega_d: Vector3::zeros(),
            z3: Vector3::zeros(),
        };
        let mut cmd = Command::hover(&sc.vehicle);
        let mut diverged = false;
        let mut t = 0.0;
        let e0 = self.plant.truth().p - sc.trajectory.sample(0.0).p;
        tracking.push(0.0, &e0);

        for k in 0..steps {
            t = k as f64 * dt;
            let truth = self.plant.truth();
            let x = self.estimator.update(&truth);
            if k % n_pos == 0 {
                let r = sc.trajectory.sample(t);
                sp = self.law.update(&x, &r, dt_pos);
            }
            if k % n_att == 0 {
                out = self.attitude.update(&x, &sp, dt_att);
                // A thrust-coefficient error: the rotors make 1/ratio of what is asked.
                cmd = Command {
                    thrust: out.thrust_n * thrust_scale,
                    torque: out.torque * thrust_scale,
                };
                effort.push(t, dt_att, out.thrust_n, &out.omega_d);
            }
            if let Some(m) = mass_step {
                if !step_applied && t >= m.at_s {
                    self.plant.set_mass_kg(sc.vehicle.mass_kg * m.ratio);
                    step_applied = true;
                }
            }
            let wind = self.wind.step(-truth.p.z, dt);
            self.plant.step(&cmd, &wind, dt);

            let tn = (k + 1) as f64 * dt;
            let p = self.plant.state().p;
            let pd = sc.trajectory.sample(tn).p;
            let e = p - pd;
            if !e.iter().all(|v| v.is_finite()) || e.norm() > DIVERGED_M {
                diverged = true;
                t = tn;
                break;
            }
            tracking.push(tn, &e);
            if tn >= offset_from {
                offset.push(&e);
            }
            if step_applied {
                step_peak = step_peak.max(e.z.abs());
                if e.z.abs() > st_band {
                    step_last_out = Some(tn);
                }
            }
            if let Some((every, buf)) = recording.as_mut() {
                if (k + 1) % *every == 0 {
                    buf.push(Sample {
                        t: tn,
                        p,
                        p_d: pd,
                        thrust_n: out.thrust_n,
                        omega_d: out.omega_d,
                        mass_estimate_kg: self.law.terms().mass_estimate_kg,
                    });
                }
            }
            t = tn;
        }

        let metrics = tracking.finish();
        let mass_step = mass_step.map(|m| {
            let last = step_last_out;
            let settled_at_end = last.is_none_or(|tl| tl < t);
            MassStepResult {
                at_s: m.at_s,
                ratio: m.ratio,
                recovery_s: if diverged || !settled_at_end {
                    None
                } else {
                    Some(last.map_or(0.0, |tl| tl + dt - m.at_s))
                },
                peak_error_m: step_peak,
                mass_estimate_final_kg: self.law.terms().mass_estimate_kg,
                mass_true_kg: sc.vehicle.mass_kg * m.ratio,
            }
        });
        let result = RunResult {
            law: self.law.kind(),
            trajectory: sc.trajectory.name().to_string(),
            condition: sc.condition.clone(),
            vehicle: sc.vehicle.name.clone(),
            duration_s: sc.duration_s,
            st_sum_s: if diverged { None } else { metrics.st_sum() },
            metrics,
            effort: effort.finish(),
            steady_offset_m: offset.mean().into(),
            mass_step,
            diverged,
        };
        (result, recording.map(|(_, samples)| Recording { samples }))
    }
}

/// Fly one scenario.
pub fn run(scenario: &Scenario, record_hz: Option<f64>) -> (RunResult, Option<Recording>) {
    Simulation::new(scenario).run(record_hz)
}
