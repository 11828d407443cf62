//! The judge: a flight's metrics from what was flown — the vehicle's true position (or, for
//! a plant side without truth, its best state), the reference position control flew
//! ([`Segment`]s, published on the `reference` topic), the commands (effort, chattering), the
//! mass estimate and the estimate against the truth. Outside the plant: the in-process
//! flight (`sim`, `compare`) and the plant-side process of `up` feed it the same samples at
//! the same steps, and any plant side (the built-in plant, later PX4 through the MAVLink
//! bridge) is judged by this code. No allocation per step.

use nalgebra::Vector3;
use position_control::{LawKind, Trajectory};
use serde::{Deserialize, Serialize};
use vehicle::State;

use crate::metrics::{AxisSet, Effort, EffortAccumulator, Tracking, WindowMean, ST_BAND};
use crate::scenario::Scenario;
use crate::schedule::Schedule;

/// Errors beyond this mean the vehicle is lost: the run stops and is marked diverged.
pub const DIVERGED_M: f64 = 50.0;
/// Touching the ground (z ≥ 0, NED) while the reference is more than this above it is a
/// crash: the vehicle is lost as surely as at 50 m (before the plant had a ground, such a
/// flight fell through it and diverged) [m]. Not while landing: a law with a steady altitude
/// error below its reference (PD's 0.22 m under the protocol's mass error) touches down
/// before its descending reference does, and that is a landing.
pub const CRASH_CLEARANCE_M: f64 = 0.2;
/// Window at the end of a run over which the steady offset is measured [s].
pub const OFFSET_WINDOW_S: f64 = 20.0;

/// A piece of the reference: `trajectory` flown on its own time from flight time `start_s`,
/// p_d(t) = trajectory(t − start_s); after a change, taken over from the reference flown
/// before (`from`, on its own time) over `transfer_s` with a septic smoothstep S,
/// p_d = from + S (trajectory − from), so the reference's position, velocity, acceleration
/// and jerk stay continuous — a new trajectory is flown to, not jumped to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub trajectory: Trajectory,
    pub start_s: f64,
    /// The trajectory taken over from and its own start [s] (`None`: no transfer).
    pub from: Option<(Trajectory, f64)>,
    pub transfer_s: f64,
}

/// The reference's extra speed during a transfer stays below this [m/s]: the speed the
/// evaluation's trajectories fly at (the circle 1 m/s, the climb 0.5 m/s), the regime every
/// law was designed and checked in, so a change of trajectory is no larger an input than the
/// trajectories themselves.
pub const TRANSFER_SPEED_M_S: f64 = 1.0;
/// ... and its extra acceleration below this [m/s²] (the circle's is 0.5 m/s²).
pub const TRANSFER_ACCEL_M_S2: f64 = 1.0;
/// The shortest transfer [s].
pub const TRANSFER_MIN_S: f64 = 1.0;
/// max |S'| and max |S''| of the septic smoothstep on [0, 1].
const S1_MAX: f64 = 35.0 / 16.0;
const S2_MAX: f64 = 7.513;

impl Segment {
    /// The scenario's own trajectory, from t = 0.
    pub fn initial(scenario: &Scenario) -> Self {
        Self {
            trajectory: scenario.trajectory,
            start_s: 0.0,
            from: None,
            transfer_s: 0.0,
        }
    }

    /// A real vehicle's start: `trajectory` flown to, from a hold at `p` (where the vehicle
    /// is, on the ground say) at flight time `t` — see [`Segment::then`].
    pub fn take_off(trajectory: Trajectory, t: f64, p: &Vector3<f64>) -> Self {
        let here = Self {
            trajectory: position_control::TrajectoryChange::Hold.resolve(p),
            start_s: t,
            from: None,
            transfer_s: 0.0,
        };
        here.then(trajectory, t)
    }

    /// `trajectory` from flight time `t`, taken over from this segment: the transfer lasts
    /// long enough that the blend adds at most [`TRANSFER_SPEED_M_S`] and
    /// [`TRANSFER_ACCEL_M_S2`] to the reference, at least [`TRANSFER_MIN_S`]. A change during
    /// a transfer takes over from that transfer's target.
    pub fn then(&self, trajectory: Trajectory, t: f64) -> Self {
        let here = self.sample(t);
        let there = trajectory.sample(0.0);
        let dp = (there.p - here.p).norm();
        let dv = (there.v - here.v).norm();
        let transfer_s = (S1_MAX * dp / TRANSFER_SPEED_M_S)
            .max((S2_MAX * dp / TRANSFER_ACCEL_M_S2).sqrt())
            .max(2.0 * dv / TRANSFER_ACCEL_M_S2)
            .max(TRANSFER_MIN_S);
        Self {
            trajectory,
            start_s: t,
            from: Some((self.trajectory, self.start_s)),
            transfer_s,
        }
    }

    #[inline]
    pub fn sample(&self, t: f64) -> position_control::Reference {
        let b = self.trajectory.sample(t - self.start_s);
        let Some((from, from_start)) = self.from else {
            return b;
        };
        let tau = t - self.start_s;
        if tau >= self.transfer_s {
            return b;
        }
        let a = from.sample(t - from_start);
        let big_t = self.transfer_s;
        let [s0, s1, s2, s3, s4] =
            position_control::trajectory::smoothstep7_derivatives(tau / big_t);
        let (d1, d2, d3, d4) = (
            s1 / big_t,
            s2 / (big_t * big_t),
            s3 / (big_t * big_t * big_t),
            s4 / (big_t * big_t * big_t * big_t),
        );
        let (dp, dv, da, dj, ds) = (b.p - a.p, b.v - a.v, b.a - a.a, b.j - a.j, b.s - a.s);
        position_control::Reference {
            p: a.p + dp * s0,
            v: a.v + dv * s0 + dp * d1,
            a: a.a + da * s0 + dv * (2.0 * d1) + dp * d2,
            j: a.j + dj * s0 + da * (3.0 * d1) + dv * (3.0 * d2) + dp * d3,
            s: a.s + ds * s0 + dj * (4.0 * d1) + da * (6.0 * d2) + dv * (4.0 * d3) + dp * d4,
            yaw: a.yaw + (b.yaw - a.yaw) * s0,
            yaw_rate: a.yaw_rate + (b.yaw_rate - a.yaw_rate) * s0 + (b.yaw - a.yaw) * d1,
        }
    }
}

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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// With a mass step only (`null` otherwise).
    pub mass_step: Option<MassStepResult>,
    /// True when the vehicle was lost (|e| > 50 m, a non-finite state, or a crash into the
    /// ground away from a landing) and the run stopped.
    pub diverged: bool,
    /// How far the estimate was from the truth (`null` with the truth estimator).
    #[serde(default)]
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

/// The judge of one flight.
pub struct Judge {
    scenario: Scenario,
    schedule: Schedule,
    segment: Segment,
    tracking: Tracking,
    effort: EffortAccumulator,
    offset: WindowMean,
    offset_from: f64,
    st_band: f64,
    step_peak: f64,
    step_last_out: Option<f64>,
    diverged: bool,
    /// The vehicle has been clear of the ground (a flight that starts on it — a real
    /// vehicle's take-off — cannot crash before it has left it).
    airborne: bool,
    t_end: f64,
    mass_estimate_kg: f64,
    recording: Option<(u64, Vec<Sample>)>,
    est_sq: [f64; 3],
    est_n: u64,
    last_error: Vector3<f64>,
}

impl Judge {
    /// A judge of `scenario` starting at `p0` (NED). With `record_hz`, a time series is kept
    /// (its buffer reserved now, so judging never allocates).
    pub fn new(scenario: &Scenario, record_hz: Option<f64>, p0: Vector3<f64>) -> Self {
        Self::from_segment(scenario, record_hz, p0, Segment::initial(scenario))
    }

    /// A judge whose first reference is `segment` (a real vehicle's take-off,
    /// [`Segment::take_off`]): its first sample is `p0` against that segment's start, so the
    /// distance from the ground to the trajectory's first point is flown, not counted as an
    /// error.
    pub fn from_segment(
        scenario: &Scenario,
        record_hz: Option<f64>,
        p0: Vector3<f64>,
        segment: Segment,
    ) -> Self {
        let schedule = Schedule::new(&scenario.rates, scenario.duration_s);
        let l = scenario.trajectory.characteristic_length_m();
        let mut tracking = Tracking::new(l);
        tracking.push(0.0, &(p0 - segment.sample(0.0).p));
        let recording = record_hz.map(|hz| {
            let every = ((scenario.rates.plant_hz as f64 / hz).round() as u64).max(1);
            (
                every,
                Vec::with_capacity((schedule.steps / every + 2) as usize),
            )
        });
        Self {
            schedule,
            segment,
            tracking,
            effort: EffortAccumulator::default(),
            offset: WindowMean::default(),
            offset_from: scenario.duration_s - OFFSET_WINDOW_S,
            st_band: ST_BAND * l,
            step_peak: 0.0,
            step_last_out: None,
            diverged: false,
            airborne: -p0.z > CRASH_CLEARANCE_M,
            t_end: 0.0,
            mass_estimate_kg: scenario.vehicle.mass_kg * scenario.mass_estimate_ratio,
            recording,
            est_sq: [0.0; 3],
            est_n: 0,
            last_error: Vector3::zeros(),
            scenario: scenario.clone(),
        }
    }

    /// The position error (NED) of the last judged step [m].
    pub fn last_error(&self) -> Vector3<f64> {
        self.last_error
    }

    /// The reference from now on (position control published a new segment).
    pub fn set_reference(&mut self, segment: Segment) {
        self.segment = segment;
    }

    /// The controller's current mass estimate (for the mass-step report).
    pub fn set_mass_estimate(&mut self, kg: f64) {
        self.mass_estimate_kg = kg;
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

    /// Judge the estimate of the state at t_k against the truth at t_k.
    #[inline]
    pub fn record_estimate(&mut self, estimate: &State, truth: &State) {
        self.est_sq[0] += (estimate.p - truth.p).norm_squared();
        self.est_sq[1] += (estimate.v - truth.v).norm_squared();
        self.est_sq[2] += estimate.q.angle_to(&truth.q).to_degrees().powi(2);
        self.est_n += 1;
    }

    /// Judge the position `p` (NED) reached by plant step k, at t_{k+1}, with the commands
    /// held over the step. Returns false once the vehicle is lost (the flight then stops).
    #[inline]
    pub fn step(
        &mut self,
        k: u64,
        p: &Vector3<f64>,
        thrust_n: f64,
        omega_d: &Vector3<f64>,
    ) -> bool {
        let tn = self.schedule.t(k + 1);
        let pd = self.segment.sample(tn).p;
        let e = p - pd;
        self.last_error = e;
        self.t_end = tn;
        let landing = self.segment.trajectory.touchdown_s().is_some();
        self.airborne |= -p.z > CRASH_CLEARANCE_M;
        let crashed = self.airborne && p.z >= 0.0 && !landing && -pd.z > CRASH_CLEARANCE_M;
        if !e.iter().all(|v| v.is_finite()) || e.norm() > DIVERGED_M || crashed {
            self.diverged = true;
            return false;
        }
        self.tracking.push(tn, &e);
        if tn >= self.offset_from {
            self.offset.push(&e);
        }
        if let Some(m) = self.scenario.disturbances.mass_step {
            // The plant applies the step at the first t_k ≥ at_s.
            if self.schedule.t(k) >= m.at_s {
                self.step_peak = self.step_peak.max(e.z.abs());
                if e.z.abs() > self.st_band {
                    self.step_last_out = Some(tn);
                }
            }
        }
        if let Some((every, buf)) = self.recording.as_mut() {
            if (k + 1).is_multiple_of(*every) {
                buf.push(Sample {
                    t: tn,
                    p: *p,
                    p_d: pd,
                    thrust_n,
                    omega_d: *omega_d,
                    mass_estimate_kg: self.mass_estimate_kg,
                });
            }
        }
        true
    }

    /// The flight time judged so far: up to the last step judged (the flight's duration
    /// once it ran to its end) [s].
    pub fn judged_s(&self) -> f64 {
        self.t_end
    }

    /// The flight's result.
    pub fn finish(self) -> (RunResult, Option<Recording>) {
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
            law: sc.law.kind(),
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
            estimation: (self.est_n > 0).then(|| {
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

/// Order statistics of a latency sample [µs].
pub use vehicle::stats::Percentiles;

/// How a flight ended, from the plant side, as the supervisor reads it (the wire codec
/// carries it in a file: typed, versioned, never read by string keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightOutcome {
    pub result: RunResult,
    /// The flight ran to its end (not stopped by a signal or a lost chain, nor ended by PX4).
    pub completed: bool,
    /// The flight time judged: the duration when it ran to its end, less when it ended early
    /// (PX4 disarmed, a hand-over, a signal) [s].
    pub flown_s: f64,
    /// Why a flight ended before its duration, when something other than the stack ended it
    /// (PX4 disarmed the vehicle, the vehicle was handed over to PX4).
    pub ended_early: Option<String>,
    pub wall_s: f64,
    /// Flight time / wall time.
    pub realtime_factor: f64,
    /// Real time: plant publishes step k → the actuator command of step k is back [µs].
    pub end_to_end_us: Option<Percentiles>,
    /// A flight with faults: what they did (`quadstack chaos`).
    pub faults: Option<crate::failsafe::FaultReport>,
}

impl shared_types::wire::Wire for FlightOutcome {
    fn wire_name() -> &'static str {
        "quadstack.FlightOutcome.v3"
    }
}
