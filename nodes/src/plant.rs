//! The `hil_bridge` process with the built-in plant, the plant side of the process table:
//! `actuator` in, `truth` or `sensors` out, paced in lockstep or real time. It feeds the judge
//! ([`flight::judge::Judge`], the same the in-process flight uses) from its own truth and the
//! topics it reads — `rate_thrust_sp` (effort), `thrust_vector_sp` (mass estimate),
//! `reference` (what position control flies), `state` (a fusing estimator's estimate) — and at
//! the end writes the typed [`FlightOutcome`] with the wire codec (`--result`).

use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use flight::deployment::{Deployment, Mode};
use flight::judge::{FlightOutcome, Percentiles};
use flight::sim::PlantSide;
use hil_bridge::Command;
use ipc::convert::{sensors_to_msg, state_to_msg};
use ipc::Received;
use nalgebra::Vector3;
use shared_types::{
    ActuatorCommand, Process, RateThrustSetpoint, ReferenceSegment, Sensors, ThrustVectorSetpoint,
    Topic, VehicleState,
};

use crate::convert::segment_of;
use crate::{period_us, Args, HealthReporter, STALL};

/// A command older than this many attitude periods is treated as lost (real time).
const STALE_PERIODS: u64 = 5;

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = crate::bus(args, Process::HilBridge)?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        tracing::info!("removed the stale resources of {removed} dead node(s)");
    }
    let mut act_in = bus
        .inbox::<ActuatorCommand>(Topic::Actuator)?
        .with_spin(crate::spin(d))
        .with_due_poll(crate::due_poll(d));
    let mut rate_in = bus.inbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
    let mut sp_in = bus.inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
    let mut ref_in = bus.inbox::<ReferenceSegment>(Topic::Reference)?.unordered();
    let fusing = d.scenario.estimator != estimator::EstimatorKind::Truth;
    // With a fusing estimator the plant also judges the estimate (subscribes to state).
    let mut state_in = if fusing {
        Some(bus.inbox::<VehicleState>(Topic::State)?)
    } else {
        None
    };
    let mut chain_out = ChainOut::open(&bus, fusing)?;
    let mut monitor_out = bus.outbox::<VehicleState>(Topic::Monitor)?;
    chain_out.await_consumers(d)?;
    let sc = &d.scenario;
    let mut side = PlantSide::new(sc);
    let mut judge = side.judge(None);
    let sched = side.schedule;
    let mut health = HealthReporter::new(&bus, Process::HilBridge, d.mode, 2.0 * period_us(d, 1))?;
    let mut cmd = Command::hover(&sc.vehicle);
    let mut cmd_seq: Option<u64> = None;
    let mut thrust = sc.vehicle.hover_thrust_n();
    let mut omega_d = Vector3::zeros();
    let t0 = Instant::now();
    let mut completed = true;
    let monitor_every = (sc.rates.plant_hz as u64 / 50).max(1);
    // End-to-end latencies (real time), reserved up front: no allocation in the loop.
    let mut e2e: Vec<f64> = Vec::with_capacity(if d.mode == Mode::Realtime { 1 << 20 } else { 0 });

    for k in 0..sched.steps {
        if ipc::stop_requested() {
            completed = false;
            break;
        }
        let ts = k * sched.dt_ns;
        if d.mode == Mode::Realtime {
            // Pace on the monotonic clock: step k starts at t0 + k·dt.
            let due = t0 + Duration::from_nanos(ts);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        health.stats.tick();
        let x = side.truth();
        let sensors = side.sensors(k);
        let sent = Instant::now();
        chain_out.send(&x, &sensors, k, &sched)?;
        match d.mode {
            Mode::Lockstep => {
                if sched.attitude_due(k) {
                    let mut resent = 0;
                    let a = loop {
                        match act_in.wait_for(STALL, |m| m.seq == k)? {
                            Received::Message(a) => break a,
                            Received::Stop => {
                                completed = false;
                                break ActuatorCommand::default();
                            }
                            Received::Timeout => {
                                // A consumer died or restarted: publish step k again so the
                                // chain can pick it up; give up after a while.
                                health.stats.miss();
                                tracing::debug!(
                                    "step {k}: no actuator after {STALL:?}; actuator producers {}",
                                    act_in.producers()
                                );
                                resent += 1;
                                if resent > 10 {
                                    bail!("no actuator command for step {k} after {resent} tries");
                                }
                                chain_out.send(&x, &sensors, k, &sched)?;
                            }
                        }
                    };
                    if !completed {
                        break;
                    }
                    cmd = Command {
                        thrust: a.thrust_n,
                        torque: Vector3::from(a.torque_frd_nm),
                    };
                    cmd_seq = Some(k);
                    // The same step's rate setpoint was sent just before the actuator command.
                    if let Received::Message(r) = rate_in.wait_for(STALL, |m| m.seq >= k)? {
                        thrust = r.thrust_n;
                        omega_d = Vector3::from(r.rates_frd_rad_s);
                    }
                    if sched.position_due(k) {
                        // Position control sent any new reference before this setpoint.
                        while let Some(r) = ref_in.try_next()? {
                            if let Some(s) = segment_of(&r) {
                                judge.set_reference(s);
                            }
                        }
                        if let Some(s) = sp_in.latest()? {
                            judge.set_mass_estimate(s.mass_estimate_kg);
                        }
                    }
                    judge.record_command(k, thrust, &omega_d);
                }
                // The estimate of step k (the attitude loop has used it by now).
                if let Some(inbox) = state_in.as_mut() {
                    if let Received::Message(e) = inbox.wait_for(STALL, |m| m.seq >= k)? {
                        judge.record_estimate(&ipc::convert::msg_to_state(&e), &x);
                    }
                }
            }
            Mode::Realtime => {
                if let Some(inbox) = state_in.as_mut() {
                    if let Some(e) = inbox.latest()? {
                        judge.record_estimate(&ipc::convert::msg_to_state(&e), &x);
                    }
                }
                while let Some(r) = ref_in.try_next()? {
                    if let Some(s) = segment_of(&r) {
                        judge.set_reference(s);
                    }
                }
                // The chain's answer for this step, if it comes before the next tick: the
                // end-to-end latency plant → estimator → position → attitude → plant.
                if sched.attitude_due(k) {
                    let next_tick = t0 + Duration::from_nanos(ts + sched.dt_ns);
                    let wait = next_tick.saturating_duration_since(Instant::now());
                    if let Received::Message(_) = act_in.peek_for(wait, |m| m.seq >= k)? {
                        if e2e.len() < e2e.capacity() {
                            e2e.push(sent.elapsed().as_secs_f64() * 1e6);
                        }
                    }
                }
                if let Some(a) = act_in.latest()? {
                    cmd = Command {
                        thrust: a.thrust_n,
                        torque: Vector3::from(a.torque_frd_nm),
                    };
                    cmd_seq = Some(a.seq);
                    if let Some(r) = rate_in.latest()? {
                        thrust = r.thrust_n;
                        omega_d = Vector3::from(r.rates_frd_rad_s);
                    }
                    if let Some(s) = sp_in.latest()? {
                        judge.set_mass_estimate(s.mass_estimate_kg);
                    }
                    if sched.attitude_due(k) {
                        judge.record_command(k, thrust, &omega_d);
                    }
                }
                // Command lost: rotors to a safe state (off).
                if let Some(s) = cmd_seq {
                    if k.saturating_sub(s) > STALE_PERIODS * sched.n_att {
                        health.stats.miss();
                        cmd = Command {
                            thrust: 0.0,
                            torque: Vector3::zeros(),
                        };
                    }
                }
            }
        }
        // The live status's sample, off the critical path: after this step's command.
        if k.is_multiple_of(monitor_every) {
            monitor_out.send(state_to_msg(&x, ts, k))?;
        }
        health.rejected = act_in.rejected() + rate_in.rejected() + sp_in.rejected();
        health.input_age_us[0] = act_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        let p = side.step(k, &cmd);
        if !judge.step(k, &p, thrust, &omega_d) {
            break;
        }
        health.maybe_publish()?;
    }
    health.publish_final()?;
    let wall = t0.elapsed().as_secs_f64();
    let (result, _) = judge.finish();
    if let Some(path) = &args.result {
        let outcome = FlightOutcome {
            result,
            completed,
            wall_s: wall,
            realtime_factor: sc.duration_s / wall.max(1e-9),
            end_to_end_us: Percentiles::of(&mut e2e),
        };
        let bytes = shared_types::wire::encode(&outcome)?;
        std::fs::write(path, bytes)
            .with_context(|| format!("{}: cannot write the flight outcome", path.display()))?;
    }
    Ok(())
}

/// The plant's output to the estimator: its truth, or its sensors (a fusing estimator).
enum ChainOut {
    Truth(ipc::Outbox<VehicleState>),
    Sensors(ipc::Outbox<Sensors>),
}

impl ChainOut {
    fn open(bus: &ipc::Bus, fusing: bool) -> Result<Self> {
        Ok(if fusing {
            ChainOut::Sensors(bus.outbox(Topic::Sensors)?)
        } else {
            ChainOut::Truth(bus.outbox(Topic::Truth)?)
        })
    }

    fn await_consumers(&mut self, d: &Deployment) -> Result<()> {
        match self {
            ChainOut::Truth(o) => crate::await_consumers(d, o),
            ChainOut::Sensors(o) => crate::await_consumers(d, o),
        }
    }

    /// Step k's sample.
    #[inline]
    fn send(
        &mut self,
        x: &vehicle::State,
        sensors: &vehicle::SensorSample,
        k: u64,
        sched: &flight::sim::Schedule,
    ) -> Result<()> {
        match self {
            ChainOut::Truth(o) => o.send(state_to_msg(x, k * sched.dt_ns, k))?,
            ChainOut::Sensors(o) => {
                let fix_seq = sensors.fix.map(|f| (f.t_meas_s / sched.dt).round() as u64);
                o.send(sensors_to_msg(sensors, k, sched.dt_ns, fix_seq))?
            }
        };
        Ok(())
    }
}
