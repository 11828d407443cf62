//! The `hil_bridge` process with the built-in plant, the plant side of the process table:
//! `actuator` in, `truth` or `sensors` out, paced in lockstep or real time. It feeds the judge
//! ([`flight::judge::Judge`], the same the in-process flight uses) from its own truth and the
//! topics it reads — `rate_thrust_sp` (effort), `thrust_vector_sp` (mass estimate),
//! `reference` (what position control flies), `state` (a fusing estimator's estimate) — and at
//! the end writes the typed [`FlightOutcome`] with the wire codec (`--result`).

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flight::failsafe::{EscFailsafe, FaultTracker, Mode as Failsafe};
use flight::faults::{fault_step, Stamped};
use flight::judge::{FlightOutcome, Percentiles};
use flight::port::{Gate, Passed};
use flight::sim::PlantSide;
use hil_bridge::Command;
use ipc::convert::{sensors_to_msg, state_to_msg};
use ipc::Received;
use nalgebra::Vector3;
use runtime::deployment::{Deployment, Mode};
use shared_types::{
    put_text, ActuatorCommand, Process, RateThrustSetpoint, ReferenceSegment, Sensors,
    ThrustVectorSetpoint, Topic, VehicleState,
};

use runtime::convert::segment_of;
use runtime::{period_us, Args, HealthReporter, Waited, STALL};

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = runtime::bus(args, Process::HilBridge)?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        tracing::info!("removed the stale resources of {removed} dead node(s)");
    }
    let mut act_in = bus
        .inbox::<ActuatorCommand>(Topic::Actuator)?
        .with_spin(runtime::spin(d))
        .with_due_poll(runtime::due_poll(d));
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
    let mut held = Command::hover(&sc.vehicle);
    let mut thrust = sc.vehicle.hover_thrust_n();
    let mut omega_d = Vector3::zeros();
    // Real time: step k starts at the pacer's start + k·dt (absolute deadlines).
    let pacer = runtime::sched::Pacer::start();
    let t0 = pacer.started;
    let mut completed = true;
    let monitor_every = (sc.rates.plant_hz as u64 / 50).max(1);
    // End-to-end latencies (real time), reserved up front: no allocation in the loop.
    let mut e2e: Vec<f64> = Vec::with_capacity(if d.mode == Mode::Realtime { 1 << 20 } else { 0 });
    // The actuator port: the fault injector and check of the in-process flight, and the
    // ESCs' command timeout (rotors to zero while commands are lost).
    let mut act_gate = Gate::actuator_with_mode(&sc.faults, sched.dt);
    let mut esc = EscFailsafe::new(sched.n_att).with_grace(runtime::grace_steps(d));
    // The attitude loop's failsafe mode, from its last command.
    let mut att_mode = Failsafe::Nominal;
    let first_fault = sc.faults.iter().map(|f| fault_step(sched.dt, f.at_s)).min();
    let mut tracker = first_fault.map(|k| FaultTracker::new(k, sched.dt));
    let mut refusals = 0u64;
    // Lockstep: wait for each attitude step's command while the chain answers; when it does
    // not (a process gone or stalled), fly on the ESC failsafe without waiting, paced on the
    // clock (so a restart takes its real time in flight time too), until it answers again.
    let mut waiting = true;
    let mut chain = runtime::Chain::new(d, args, Process::HilBridge);
    let mut paced_from: Option<(Instant, u64)> = None;
    // Lockstep: the newest command taken. One for a step ahead (the attitude loop's own clock
    // runs ahead of a plant that follows it) answers that step too: waited for again, it
    // would never come — the attitude loop answers each step once.
    let mut ahead: Option<ActuatorCommand> = None;
    // Down after a failsafe landing: the judge has ended the judged flight.
    let mut down = false;

    for k in 0..sched.steps {
        if ipc::stop_requested() {
            completed = false;
            break;
        }
        let ts = k * sched.dt_ns;
        let outage = !waiting || att_mode >= Failsafe::Hold || esc.mode == Failsafe::MotorsOff;
        if d.mode == Mode::Realtime {
            // Pace on the monotonic clock: step k starts at t0 + k·dt.
            pacer.sleep_until(Duration::from_nanos(ts));
        } else if outage {
            let (at, k0) = *paced_from.get_or_insert((Instant::now(), k));
            sleep_until(at + Duration::from_nanos((k - k0) * sched.dt_ns));
        } else {
            paced_from = None;
        }
        health.stats.tick_sample(ts);
        let x = side.truth();
        let sensors = side.sensors(k);
        let sent = Instant::now();
        chain_out.send(&x, &sensors, k, &sched)?;
        let mut received: Option<ActuatorCommand> = None;
        match d.mode {
            Mode::Lockstep => {
                if sched.attitude_due(k) {
                    if waiting && ahead.is_some_and(|a| a.seq >= k) {
                        // Taken, checked and flown at the last step: it holds this one.
                        esc.good_command(k);
                    } else if waiting {
                        match runtime::wait_input(&mut act_in, &mut chain, |m| m.seq >= k)? {
                            Waited::Got(a) => received = Some(a),
                            Waited::Stop => {
                                completed = false;
                                break;
                            }
                            Waited::GaveUp(why) => {
                                waiting = false;
                                health.stats.miss();
                                if !why.starts_with(Process::AttitudeControl.name()) {
                                    // The attitude loop lives and runs on its own clock
                                    // soon (`runtime::LOCKSTEP_HANDOVER`): the ESCs hold.
                                    let n =
                                        runtime::LOCKSTEP_HANDOVER.as_nanos() as u64 / sched.dt_ns;
                                    esc.good_command(k + n);
                                }
                                tracing::warn!(
                                    "step {k}: no actuator command ({why}); the ESCs' timeout flies, paced on the clock"
                                );
                            }
                        }
                    } else {
                        received = act_in.latest()?;
                    }
                    if received.is_some() {
                        ahead = received;
                        // The same step's rate setpoint was sent just before the command.
                        let r = if waiting {
                            match rate_in.wait_for(STALL, |m| m.seq >= k)? {
                                Received::Message(r) => Some(r),
                                _ => None,
                            }
                        } else {
                            rate_in.latest()?
                        };
                        if let Some(r) = r {
                            thrust = r.thrust_n;
                            omega_d = Vector3::from(r.rates_frd_rad_s);
                        }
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
                    let e = if waiting {
                        match inbox.wait_for(STALL, |m| m.seq >= k)? {
                            Received::Message(e) => Some(e),
                            _ => None,
                        }
                    } else {
                        inbox.latest()?
                    };
                    if let Some(e) = e {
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
                received = act_in.latest()?;
                if received.is_some() {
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
            }
        }
        // The actuator port: injector, check, ESC timeout.
        let passed = received.filter(|a| a.no_output == 0).map(|a| {
            act_gate.pass(Stamped::new(
                a.seq,
                a.timestamp_ns,
                (
                    Command {
                        thrust: a.thrust_n,
                        torque: Vector3::from(a.torque_frd_nm),
                    },
                    a.failsafe,
                ),
            ))
        });
        match passed {
            Some(Passed::Taken(s)) => {
                let (c, mode) = s.value;
                esc.good_command(k);
                held = c;
                att_mode = Failsafe::from_index(mode).unwrap_or(Failsafe::Nominal);
                if att_mode != Failsafe::Nominal {
                    if let Some(t) = tracker.as_mut() {
                        t.noticed_at(s.seq.min(k));
                    }
                }
                if !waiting && d.mode == Mode::Lockstep && att_mode < Failsafe::Hold {
                    waiting = true;
                    tracing::info!("step {k}: the chain answers again (its step {})", s.seq);
                }
            }
            Some(Passed::Refused(s, r)) => {
                health.last_refusal = put_text(&act_gate.describe(s.seq, r));
            }
            Some(Passed::Lost) | None => {}
        }
        let before = esc.mode;
        let cmd = esc.fly(k, &held);
        if esc.mode != before {
            if esc.mode.max(before) == Failsafe::MotorsOff {
                tracing::warn!(
                    "step {k}: ESC failsafe {} -> {}",
                    before.name(),
                    esc.mode.name()
                );
            }
            health.failsafe = esc.mode as u32;
            health.failsafe_changes += 1;
        }
        // The live status's sample, off the critical path: after this step's command.
        if k.is_multiple_of(monitor_every) {
            monitor_out.send(state_to_msg(&x, ts, k))?;
        }
        health.rejected =
            act_in.rejected() + rate_in.rejected() + sp_in.rejected() + act_gate.refused();
        health.input_age_us[0] = act_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        let p = side.step(k, &cmd);
        let alive = down || judge.step(k, &p, thrust, &omega_d);
        if let Some(t) = tracker.as_mut() {
            let noticed = act_gate.refused() > refusals;
            refusals = act_gate.refused();
            let worst = esc.mode.max(att_mode).max(if noticed {
                Failsafe::Degraded
            } else {
                Failsafe::Nominal
            });
            let plant = side.plant();
            t.step(
                k,
                &judge.last_error(),
                worst,
                plant.state().v.z,
                -plant.state().p.z,
                plant.on_ground(),
            );
            if !alive {
                // A failsafe landing's touchdown ends the judged flight, not the flight: it
                // goes on until the attitude loop stops the motors on the ground.
                if t.report().landed && att_mode != Failsafe::MotorsOff {
                    down = true;
                } else {
                    t.lost();
                }
            }
        }
        if down && att_mode == Failsafe::MotorsOff {
            break;
        }
        if !alive && !down {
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
            faults: tracker.map(|t| t.report()),
        };
        let bytes = shared_types::wire::encode(&outcome)?;
        std::fs::write(path, bytes)
            .with_context(|| format!("{}: cannot write the flight outcome", path.display()))?;
    }
    Ok(())
}

fn sleep_until(due: Instant) {
    let now = Instant::now();
    if due > now {
        std::thread::sleep(due - now);
    }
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
            ChainOut::Truth(o) => runtime::await_consumers(d, o),
            ChainOut::Sensors(o) => runtime::await_consumers(d, o),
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
