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
use flight::judge::{FlightOutcome, Judge, Percentiles};
use flight::port::{Gate, Ordered, Passed};
use flight::sim::{PlantSide, Schedule};
use hil_bridge::Command;
use ipc::convert::{sensors_to_msg, state_to_msg};
use ipc::{Bus, Inbox, Outbox, Received};
use nalgebra::Vector3;
use runtime::deployment::{Deployment, Mode};
use shared_types::{
    put_text, ActuatorCommand, Process, RateThrustSetpoint, ReferenceSegment, Sensors,
    ThrustVectorSetpoint, Topic, VehicleState,
};

use runtime::convert::segment_of;
use runtime::{period_us, Args, HealthReporter, Waited, STALL};

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let mut plant = PlantProcess::open(d, args)?;
    let completed = plant.fly()?;
    plant.finish(args, completed)
}

/// The actuator port's gate: the command with the attitude loop's failsafe mode.
type ActuatorGate = Gate<(Command, u32), Ordered<(Command, u32)>>;

/// What the inputs of a lockstep step gave: the step's command (if one was taken), or a stop.
enum Step {
    Command(Option<ActuatorCommand>),
    Stop,
}

/// The plant process between its set-up and its end: the topics, the plant and its judge,
/// the actuator port with the ESCs' failsafe, the lockstep hand-over.
struct PlantProcess<'d> {
    d: &'d Deployment,
    act_in: Inbox<ActuatorCommand>,
    rate_in: Inbox<RateThrustSetpoint>,
    sp_in: Inbox<ThrustVectorSetpoint>,
    ref_in: Inbox<ReferenceSegment>,
    /// With a fusing estimator the plant also judges the estimate (subscribes to state).
    state_in: Option<Inbox<VehicleState>>,
    chain_out: ChainOut,
    monitor_out: Outbox<VehicleState>,
    side: PlantSide,
    judge: Judge,
    sched: Schedule,
    health: HealthReporter,
    held: Command,
    thrust: f64,
    omega_d: Vector3<f64>,
    /// Real time: step k starts at the pacer's start + k·dt (absolute deadlines).
    pacer: runtime::sched::Pacer,
    t0: Instant,
    monitor_every: u64,
    /// End-to-end latencies (real time), reserved up front: no allocation in the loop.
    e2e: Vec<f64>,
    /// The actuator port: the fault injector and check of the in-process flight, and the
    /// ESCs' command timeout (rotors to zero while commands are lost).
    act_gate: ActuatorGate,
    esc: EscFailsafe,
    /// The attitude loop's failsafe mode, from its last command.
    att_mode: Failsafe,
    tracker: Option<FaultTracker>,
    refusals: u64,
    /// Lockstep: wait for each attitude step's command while the chain answers; when it does
    /// not (a process gone or stalled), fly on the ESC failsafe without waiting, paced on the
    /// clock (so a restart takes its real time in flight time too), until it answers again.
    waiting: bool,
    chain: runtime::Chain,
    paced_from: Option<(Instant, u64)>,
    /// Lockstep: the newest command taken. One for a step ahead (the attitude loop's own
    /// clock runs ahead of a plant that follows it) answers that step too: waited for again,
    /// it would never come — the attitude loop answers each step once.
    ahead: Option<ActuatorCommand>,
    /// Down after a failsafe landing: the judge has ended the judged flight.
    down: bool,
    /// Last: the ports above close before their node.
    _bus: Bus,
}

impl<'d> PlantProcess<'d> {
    fn open(d: &'d Deployment, args: &Args) -> Result<Self> {
        let bus = runtime::bus(args, Process::HilBridge)?;
        let removed = bus.cleanup_dead_nodes();
        if removed > 0 {
            tracing::info!("removed the stale resources of {removed} dead node(s)");
        }
        let act_in = bus
            .inbox::<ActuatorCommand>(Topic::Actuator)?
            .with_spin(runtime::spin(d))
            .with_due_poll(runtime::due_poll(d));
        let rate_in = bus.inbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
        let sp_in = bus.inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
        let ref_in = bus.inbox::<ReferenceSegment>(Topic::Reference)?.unordered();
        let fusing = d.scenario.estimator != estimator::EstimatorKind::Truth;
        let state_in = if fusing {
            Some(bus.inbox::<VehicleState>(Topic::State)?)
        } else {
            None
        };
        let mut chain_out = ChainOut::open(&bus, fusing)?;
        let monitor_out = bus.outbox::<VehicleState>(Topic::Monitor)?;
        chain_out.await_consumers(d)?;
        let sc = &d.scenario;
        let side = PlantSide::new(sc);
        let judge = side.judge(None);
        let sched = side.schedule;
        let health = HealthReporter::new(&bus, Process::HilBridge, d.mode, 2.0 * period_us(d, 1))?;
        let pacer = runtime::sched::Pacer::start();
        let first_fault = sc.faults.iter().map(|f| fault_step(sched.dt, f.at_s)).min();
        Ok(Self {
            d,
            act_in,
            rate_in,
            sp_in,
            ref_in,
            state_in,
            chain_out,
            monitor_out,
            side,
            judge,
            health,
            held: Command::hover(&sc.vehicle),
            thrust: sc.vehicle.hover_thrust_n(),
            omega_d: Vector3::zeros(),
            t0: pacer.started,
            pacer,
            monitor_every: (sc.rates.plant_hz as u64 / 50).max(1),
            e2e: Vec::with_capacity(if d.mode == Mode::Realtime { 1 << 20 } else { 0 }),
            act_gate: Gate::actuator_with_mode(&sc.faults, sched.dt),
            esc: EscFailsafe::new(sched.n_att).with_grace(runtime::grace_steps(d)),
            att_mode: Failsafe::Nominal,
            tracker: first_fault.map(|k| FaultTracker::new(k, sched.dt)),
            refusals: 0,
            waiting: true,
            chain: runtime::Chain::new(d, args, Process::HilBridge),
            paced_from: None,
            ahead: None,
            down: false,
            sched,
            _bus: bus,
        })
    }

    /// The flight, step by step: paced, the chain's sample out, the step's inputs, the
    /// actuator port, the plant stepped and judged. False when stopped before its end.
    fn fly(&mut self) -> Result<bool> {
        for k in 0..self.sched.steps {
            if ipc::stop_requested() {
                return Ok(false);
            }
            let ts = k * self.sched.dt_ns;
            self.pace(k, ts);
            self.health.stats.tick_sample(ts);
            let x = self.side.truth();
            let sensors = self.side.sensors(k);
            let sent = Instant::now();
            self.chain_out.send(&x, &sensors, k, &self.sched)?;
            let received = match self.d.mode {
                Mode::Lockstep => match self.lockstep_inputs(k, &x)? {
                    Step::Command(c) => c,
                    Step::Stop => return Ok(false),
                },
                Mode::Realtime => self.realtime_inputs(k, ts, &x, sent)?,
            };
            self.actuator_port(k, received);
            if !self.step(k, &x, ts)? {
                break;
            }
        }
        Ok(true)
    }

    /// Real time: step k starts at t0 + k·dt on the monotonic clock. Lockstep: as fast as the
    /// chain answers, and on the clock while it does not (an outage).
    fn pace(&mut self, k: u64, ts: u64) {
        let outage = !self.waiting
            || self.att_mode >= Failsafe::Hold
            || self.esc.mode == Failsafe::MotorsOff;
        if self.d.mode == Mode::Realtime {
            self.pacer.sleep_until(Duration::from_nanos(ts));
        } else if outage {
            let (at, k0) = *self.paced_from.get_or_insert((Instant::now(), k));
            sleep_until(at + Duration::from_nanos((k - k0) * self.sched.dt_ns));
        } else {
            self.paced_from = None;
        }
    }

    /// Lockstep: the step's command waited for (while the chain answers), its rate setpoint,
    /// the reference and mass estimate for the judge, and the step's estimate.
    fn lockstep_inputs(&mut self, k: u64, x: &vehicle::State) -> Result<Step> {
        let sched = self.sched;
        let mut received: Option<ActuatorCommand> = None;
        if sched.attitude_due(k) {
            if self.waiting && self.ahead.is_some_and(|a| a.seq >= k) {
                // Taken, checked and flown at the last step: it holds this one.
                self.esc.good_command(k);
            } else if self.waiting {
                match runtime::wait_input(&mut self.act_in, &mut self.chain, |m| m.seq >= k)? {
                    Waited::Got(a) => received = Some(a),
                    Waited::Stop => return Ok(Step::Stop),
                    Waited::GaveUp(why) => {
                        self.waiting = false;
                        self.health.stats.miss();
                        if !why.starts_with(Process::AttitudeControl.name()) {
                            // The attitude loop lives and runs on its own clock soon
                            // (`runtime::LOCKSTEP_HANDOVER`): the ESCs hold.
                            let n = runtime::LOCKSTEP_HANDOVER.as_nanos() as u64 / sched.dt_ns;
                            self.esc.good_command(k + n);
                        }
                        tracing::warn!(
                            "step {k}: no actuator command ({why}); the ESCs' timeout flies, paced on the clock"
                        );
                    }
                }
            } else {
                received = self.act_in.latest()?;
            }
            if received.is_some() {
                self.ahead = received;
                // The same step's rate setpoint was sent just before the command.
                let r = if self.waiting {
                    match self.rate_in.wait_for(STALL, |m| m.seq >= k)? {
                        Received::Message(r) => Some(r),
                        _ => None,
                    }
                } else {
                    self.rate_in.latest()?
                };
                if let Some(r) = r {
                    self.thrust = r.thrust_n;
                    self.omega_d = Vector3::from(r.rates_frd_rad_s);
                }
            }
            if sched.position_due(k) {
                // Position control sent any new reference before this setpoint.
                while let Some(r) = self.ref_in.try_next()? {
                    if let Some(s) = segment_of(&r) {
                        self.judge.set_reference(s);
                    }
                }
                if let Some(s) = self.sp_in.latest()? {
                    self.judge.set_mass_estimate(s.mass_estimate_kg);
                }
            }
            self.judge.record_command(k, self.thrust, &self.omega_d);
        }
        // The estimate of step k (the attitude loop has used it by now).
        if let Some(inbox) = self.state_in.as_mut() {
            let e = if self.waiting {
                match inbox.wait_for(STALL, |m| m.seq >= k)? {
                    Received::Message(e) => Some(e),
                    _ => None,
                }
            } else {
                inbox.latest()?
            };
            if let Some(e) = e {
                self.judge
                    .record_estimate(&ipc::convert::msg_to_state(&e), x);
            }
        }
        Ok(Step::Command(received))
    }

    /// Real time: the newest command, and the chain's answer for this step if it comes before
    /// the next tick (the end-to-end latency plant → estimator → position → attitude → plant).
    fn realtime_inputs(
        &mut self,
        k: u64,
        ts: u64,
        x: &vehicle::State,
        sent: Instant,
    ) -> Result<Option<ActuatorCommand>> {
        let sched = self.sched;
        if let Some(inbox) = self.state_in.as_mut() {
            if let Some(e) = inbox.latest()? {
                self.judge
                    .record_estimate(&ipc::convert::msg_to_state(&e), x);
            }
        }
        while let Some(r) = self.ref_in.try_next()? {
            if let Some(s) = segment_of(&r) {
                self.judge.set_reference(s);
            }
        }
        if sched.attitude_due(k) {
            let next_tick = self.t0 + Duration::from_nanos(ts + sched.dt_ns);
            let wait = next_tick.saturating_duration_since(Instant::now());
            if let Received::Message(_) = self.act_in.peek_for(wait, |m| m.seq >= k)? {
                if self.e2e.len() < self.e2e.capacity() {
                    self.e2e.push(sent.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
        let received = self.act_in.latest()?;
        if received.is_some() {
            if let Some(r) = self.rate_in.latest()? {
                self.thrust = r.thrust_n;
                self.omega_d = Vector3::from(r.rates_frd_rad_s);
            }
            if let Some(s) = self.sp_in.latest()? {
                self.judge.set_mass_estimate(s.mass_estimate_kg);
            }
            if sched.attitude_due(k) {
                self.judge.record_command(k, self.thrust, &self.omega_d);
            }
        }
        Ok(received)
    }

    /// The actuator port: injector, check, the ESCs told; the attitude loop's mode read.
    fn actuator_port(&mut self, k: u64, received: Option<ActuatorCommand>) {
        let passed = received.filter(|a| a.no_output == 0).map(|a| {
            self.act_gate.pass(Stamped::new(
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
                self.esc.good_command(k);
                self.held = c;
                self.att_mode = Failsafe::from_index(mode).unwrap_or(Failsafe::Nominal);
                if self.att_mode != Failsafe::Nominal {
                    if let Some(t) = self.tracker.as_mut() {
                        t.noticed_at(s.seq.min(k));
                    }
                }
                if !self.waiting && self.d.mode == Mode::Lockstep && self.att_mode < Failsafe::Hold
                {
                    self.waiting = true;
                    tracing::info!("step {k}: the chain answers again (its step {})", s.seq);
                }
            }
            Some(Passed::Refused(s, r)) => {
                self.health.last_refusal = put_text(&self.act_gate.describe(s.seq, r));
            }
            Some(Passed::Lost) | None => {}
        }
    }

    /// The ESCs fly the held command (or their failsafe), the plant steps and is judged, the
    /// fault tracked. False when the flight ends here (lost, or down with the motors off).
    fn step(&mut self, k: u64, x: &vehicle::State, ts: u64) -> Result<bool> {
        let before = self.esc.mode;
        let cmd = self.esc.fly(k, &self.held);
        if self.esc.mode != before {
            if self.esc.mode.max(before) == Failsafe::MotorsOff {
                tracing::warn!(
                    "step {k}: ESC failsafe {} -> {}",
                    before.name(),
                    self.esc.mode.name()
                );
            }
            self.health.failsafe = self.esc.mode as u32;
            self.health.failsafe_changes += 1;
        }
        // The live status's sample, off the critical path: after this step's command.
        if k.is_multiple_of(self.monitor_every) {
            self.monitor_out.send(state_to_msg(x, ts, k))?;
        }
        self.health.rejected = self.act_in.rejected()
            + self.rate_in.rejected()
            + self.sp_in.rejected()
            + self.act_gate.refused();
        self.health.input_age_us[0] = self.act_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        let p = self.side.step(k, &cmd);
        let alive = self.down || self.judge.step(k, &p, self.thrust, &self.omega_d);
        if let Some(t) = self.tracker.as_mut() {
            let noticed = self.act_gate.refused() > self.refusals;
            self.refusals = self.act_gate.refused();
            let worst = self.esc.mode.max(self.att_mode).max(if noticed {
                Failsafe::Degraded
            } else {
                Failsafe::Nominal
            });
            let plant = self.side.plant();
            t.step(
                k,
                &self.judge.last_error(),
                worst,
                plant.state().v.z,
                -plant.state().p.z,
                plant.on_ground(),
            );
            if !alive {
                // A failsafe landing's touchdown ends the judged flight, not the flight: it
                // goes on until the attitude loop stops the motors on the ground.
                if t.report().landed && self.att_mode != Failsafe::MotorsOff {
                    self.down = true;
                } else {
                    t.lost();
                }
            }
        }
        if self.down && self.att_mode == Failsafe::MotorsOff {
            return Ok(false);
        }
        if !alive && !self.down {
            return Ok(false);
        }
        self.health.maybe_publish()?;
        Ok(true)
    }

    /// The end: the last health, the judged flight's outcome written (`--result`).
    fn finish(mut self, args: &Args, completed: bool) -> Result<()> {
        self.health.publish_final()?;
        let wall = self.t0.elapsed().as_secs_f64();
        let flown_s = self.judge.judged_s();
        let (result, _) = self.judge.finish();
        if let Some(path) = &args.result {
            let outcome = FlightOutcome {
                result,
                completed,
                flown_s,
                ended_early: None,
                wall_s: wall,
                realtime_factor: self.d.scenario.duration_s / wall.max(1e-9),
                end_to_end_us: Percentiles::of(&mut self.e2e),
                faults: self.tracker.map(|t| t.report()),
            };
            let bytes = shared_types::wire::encode(&outcome)?;
            std::fs::write(path, bytes)
                .with_context(|| format!("{}: cannot write the flight outcome", path.display()))?;
        }
        Ok(())
    }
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
        Ok(match self {
            ChainOut::Truth(o) => runtime::await_consumers(d, o),
            ChainOut::Sensors(o) => runtime::await_consumers(d, o),
        }?)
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
