//! The `hil_bridge` process with the built-in plant: `actuator` (and `rate_thrust_sp`,
//! `thrust_vector_sp` for the flight record) in, `truth` out; it also judges the flight and,
//! at the end, writes the result in compare's run format.

use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use flight::deployment::{Deployment, Mode};
use flight::sim::PlantSide;
use hil_bridge::Command;
use ipc::convert::{sensors_to_msg, state_to_msg};
use ipc::Received;
use nalgebra::Vector3;
use shared_types::{
    ActuatorCommand, Process, RateThrustSetpoint, Sensors, ThrustVectorSetpoint, Topic,
    VehicleState,
};

use crate::{period_us, Args, HealthReporter, STALL, STARTUP};

/// A command older than this many attitude periods is treated as lost (real time).
const STALE_PERIODS: u64 = 5;

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = crate::bus(args, Process::HilBridge)?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        eprintln!("hil_bridge: removed the stale resources of {removed} dead node(s)");
    }
    let mut act_in = bus
        .inbox::<ActuatorCommand>(Topic::Actuator)?
        .with_spin(crate::spin(d))
        .with_due_poll(crate::due_poll(d));
    let mut rate_in = bus.inbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
    let mut sp_in = bus.inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
    let fusing = d.scenario.estimator != estimator::EstimatorKind::Truth;
    // With a fusing estimator the plant also judges the estimate (subscribes to state).
    let mut state_in = if fusing {
        Some(bus.inbox::<VehicleState>(Topic::State)?)
    } else {
        None
    };
    let truth_out = bus.outbox::<VehicleState>(Topic::Truth)?;
    let sensors_out = bus.outbox::<Sensors>(Topic::Sensors)?;
    let monitor_out = bus.outbox::<VehicleState>(Topic::Monitor)?;
    ipc::wait_until("the estimator to subscribe to its input", STARTUP, || {
        let (s, l) = if fusing {
            sensors_out.consumers()
        } else {
            truth_out.consumers()
        };
        s >= 1 && l >= 1
    })?;
    let sc = &d.scenario;
    let mut side = PlantSide::new(sc, None);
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
        if fusing {
            let fix_seq = sensors.fix.map(|f| (f.t_meas_s / sched.dt).round() as u64);
            sensors_out.send(sensors_to_msg(&sensors, k, sched.dt_ns, fix_seq))?;
        } else {
            truth_out.send(state_to_msg(&x, ts, k))?;
        }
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
                                if std::env::var_os("QS_DEBUG").is_some() {
                                    eprintln!("hil_bridge: step {k}: no actuator after {STALL:?}; actuator producers {}, truth consumers {:?}", act_in.producers(), truth_out.consumers());
                                }
                                resent += 1;
                                if resent > 10 {
                                    bail!("no actuator command for step {k} after {resent} tries");
                                }
                                if fusing {
                                    let fix_seq =
                                        sensors.fix.map(|f| (f.t_meas_s / sched.dt).round() as u64);
                                    sensors_out.send(sensors_to_msg(
                                        &sensors,
                                        k,
                                        sched.dt_ns,
                                        fix_seq,
                                    ))?;
                                } else {
                                    truth_out.send(state_to_msg(&x, ts, k))?;
                                }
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
                        if let Some(s) = sp_in.latest()? {
                            side.set_mass_estimate(s.mass_estimate_kg);
                        }
                    }
                    side.record_command(k, thrust, &omega_d);
                }
                // The estimate of step k (the attitude loop has used it by now).
                if let Some(inbox) = state_in.as_mut() {
                    if let Received::Message(e) = inbox.wait_for(STALL, |m| m.seq >= k)? {
                        side.record_estimate(&ipc::convert::msg_to_state(&e));
                    }
                }
            }
            Mode::Realtime => {
                if let Some(inbox) = state_in.as_mut() {
                    if let Some(e) = inbox.latest()? {
                        side.record_estimate(&ipc::convert::msg_to_state(&e));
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
                        side.set_mass_estimate(s.mass_estimate_kg);
                    }
                    if sched.attitude_due(k) {
                        side.record_command(k, thrust, &omega_d);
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
        if !side.step(k, &cmd, thrust, &omega_d) {
            break;
        }
        health.maybe_publish()?;
    }
    health.publish_final()?;
    let wall = t0.elapsed().as_secs_f64();
    let (result, _) = side.finish(sc.law.kind());
    if let Some(path) = &args.result {
        let e2e_stats = latency_stats(&mut e2e);
        let doc = serde_json::json!({
            "result": result,
            "end_to_end_us": e2e_stats,
            "completed": completed,
            "wall_s": wall,
            "realtime_factor": sc.duration_s / wall.max(1e-9),
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("{}: cannot write the result", path.display()))?;
    }
    Ok(())
}

/// p50, p99, p99.9 and max of a latency sample [µs]; `null` when empty.
pub fn latency_stats(xs: &mut [f64]) -> serde_json::Value {
    if xs.is_empty() {
        return serde_json::Value::Null;
    }
    xs.sort_unstable_by(|a, b| a.total_cmp(b));
    let q = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize];
    serde_json::json!({"p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": xs[xs.len() - 1], "n": xs.len()})
}
