//! The `attitude_control` process: `state` and `thrust_vector_sp` in, `rate_thrust_sp` and
//! `actuator` out, at the attitude rate. In lockstep, on a step where the position law runs,
//! it waits for that step's setpoint while position control answers; in real time it uses
//! the newest one. Each input passes the fault injector and the checks of the in-process
//! flight, and the failsafe ([`flight::failsafe::AttitudeFailsafe`]) decides what is flown:
//! the law's setpoint, a level hold, a landing at a bounded rate, motors off (design.md §6).
//! Its mode travels with every actuator command and in health.
//!
//! When no state comes, the loop runs on its own clock ([`OwnClock`]): it wakes at its
//! deadline and steps the failsafe, so a lost state flies the blind hold and descent (not
//! silence, which the ESCs would answer by stopping the rotors) and a restarted estimator
//! takes the vehicle back. In lockstep that clock runs only once the chain is found broken
//! (a process gone or stopped, [`runtime::Chain`]): while it is whole, a slow state is waited
//! for, and the flight stays deterministic.

use std::time::{Duration, Instant};

use anyhow::Result;
use flight::failsafe::{AttitudeFailsafe, Mode as Failsafe};
use flight::faults::Stamped;
use flight::port::{Gate, Ordered, Passed, StateGate};
use flight::sim::{initial_setpoint, AttitudeSide, Schedule};
use ipc::convert::{msg_to_sp, msg_to_state};
use ipc::{Bus, Inbox, Outbox, Received};
use runtime::deployment::{Deployment, Mode};
use shared_types::{
    put_text, ActuatorCommand, Process, RateThrustSetpoint, ThrustVectorSetpoint, Topic,
    VehicleState, CHAIN_BLIND, CHAIN_BREACH,
};

use runtime::inject::ProcessFaults;
use runtime::{period_us, Args, HealthReporter, Waited, LOOK_AFTER, PATIENCE, STALL};
use vehicle::ThrustVectorSp;

/// The attitude loop's own clock: the steps at which it runs when no state comes.
///
/// Real time: the step of a state is its release on the plant's clock, so from the arrival
/// of the last one (step k₀) step k is due at arrival + (k − k₀)·dt — never ahead of the
/// plant, since arrival is after release. The first step run on the clock is the first
/// attitude step at least the failsafe's grace past the next state's due step: a state that
/// is merely late is waited for, as the failsafe's watch would.
///
/// Lockstep: simulated time stands still while a consumer waits, so the clock runs only once
/// the chain is found broken; the plant then paces itself on the clock from the step it was
/// at, and this clock from the last state it had, started [`CLOCK_LAG`] late so that it
/// lags the plant's (the two find the chain broken within one of [`runtime::wait_input`]'s
/// 10 ms looks of each other): a restarted estimator's states then come with steps ahead of
/// the last one run on the clock, and are answered.
struct OwnClock {
    lockstep: bool,
    n_att: u64,
    dt_ns: u64,
    grace: u64,
    /// (when, step): the last state's arrival, or in lockstep the moment (plus the lag) the
    /// chain was found broken.
    anchor: Option<(Instant, u64)>,
    /// Lockstep: running on the clock (the chain was found broken).
    clocked: bool,
    /// The last step run (on a state or on the clock).
    last_k: Option<u64>,
    /// When the last step was run: the wait for the next state since.
    ran_at: Option<Instant>,
}

use runtime::CLOCK_LAG;

impl OwnClock {
    fn new(d: &Deployment, n_att: u64, dt_ns: u64) -> Self {
        Self {
            lockstep: d.mode == Mode::Lockstep,
            n_att,
            dt_ns,
            grace: runtime::grace_steps(d),
            anchor: None,
            clocked: false,
            last_k: None,
            ran_at: None,
        }
    }

    /// Step `k` is run now.
    fn ran(&mut self, k: u64) {
        self.last_k = Some(k);
        self.ran_at = Some(Instant::now());
    }

    /// A state of step `k` arrived now.
    fn state(&mut self, k: u64) {
        self.anchor = Some((Instant::now(), k.max(self.last_k.unwrap_or(0))));
    }

    /// The next step to run on the clock and when it is due.
    fn next(&self) -> Option<(u64, Instant)> {
        let (at, k0) = self.anchor?;
        let first = if self.lockstep {
            k0 + 1
        } else {
            k0 + self.n_att + self.grace
        };
        let after = self.last_k.map_or(first, |l| (l + 1).max(first));
        let k = after.div_ceil(self.n_att) * self.n_att;
        Some((k, at + Duration::from_nanos((k - k0) * self.dt_ns)))
    }

    /// How long to wait for a state before looking at the clock.
    fn wait(&self) -> Duration {
        if self.lockstep && !self.clocked {
            return LOOK_AFTER;
        }
        self.next().map_or(STALL, |(_, at)| {
            at.saturating_duration_since(Instant::now())
        })
    }

    /// No state came within [`OwnClock::wait`]: the step to run now, if one is due. In
    /// lockstep the clock starts when `chain` is found broken.
    fn due(&mut self, chain: &mut runtime::Chain) -> Option<u64> {
        if self.lockstep && !self.clocked {
            // Before the first state nothing flies yet; with the plant gone the flight is
            // over (lockstep has no vehicle without it).
            self.anchor?;
            // A process gone or stopped, or one that hangs: no state within PATIENCE from a
            // chain that looks whole (the plant gives up on it then too, and its ESCs hold
            // for LOCKSTEP_HANDOVER only: they must hear this clock).
            let why = match chain.broken() {
                Some(why) => why,
                None if self.ran_at.is_some_and(|t| t.elapsed() >= PATIENCE) => {
                    format!("nothing within {PATIENCE:?} from a chain that looks whole")
                }
                None => return None,
            };
            if why.starts_with(Process::HilBridge.name()) {
                return None;
            }
            tracing::warn!("no state: {why}; the attitude loop runs on its own clock");
            self.clocked = true;
            let k0 = self.anchor.map_or(0, |a| a.1);
            self.anchor = Some((Instant::now() + CLOCK_LAG, k0));
            return None;
        }
        let (k, at) = self.next()?;
        (Instant::now() >= at).then_some(k)
    }
}

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let mut att = AttitudeProcess::open(d, args)?;
    while let Some((k, ts, on_clock)) = att.next_step()? {
        if !att.take_setpoint(k, on_clock)? {
            break;
        }
        att.fly(k, ts)?;
    }
    att.health.publish_final()?;
    Ok(())
}

/// The attitude process between its set-up and its end: the topics, the inner loop, its
/// failsafe and the gates at its two inputs, the own clock.
struct AttitudeProcess<'d> {
    d: &'d Deployment,
    rate_out: Outbox<RateThrustSetpoint>,
    act_out: Outbox<ActuatorCommand>,
    sp_in: Inbox<ThrustVectorSetpoint>,
    state_in: Inbox<VehicleState>,
    side: AttitudeSide,
    sched: Schedule,
    sp: ThrustVectorSp,
    failsafe: AttitudeFailsafe,
    /// The identification manoeuvre (`[mavlink] excite_rad_s`), and the first state's altitude
    /// (the flight's start on the ground: the manoeuvre waits for the air).
    excite: Option<flight::identify::Excitation>,
    start_z: Option<f64>,
    /// The same injectors and checks the in-process flight puts at these ports.
    state_gate: StateGate,
    sp_gate: Gate<ThrustVectorSp, Ordered<ThrustVectorSp>>,
    inject: ProcessFaults,
    health: HealthReporter,
    due: runtime::Due,
    /// Lockstep: wait for each position step's setpoint while position control answers;
    /// after it did not (gone, or stalled past PATIENCE) take what comes without waiting
    /// until it answers again.
    waiting: bool,
    chain: runtime::Chain,
    /// The last good state (a refused one is not flown on).
    x: vehicle::State,
    clock: OwnClock,
    /// Last: the ports above close before their node.
    _bus: Bus,
}

impl<'d> AttitudeProcess<'d> {
    fn open(d: &'d Deployment, args: &Args) -> Result<Self> {
        let bus = runtime::bus(args, Process::AttitudeControl)?;
        let rate_out = bus.outbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
        let act_out = bus.outbox::<ActuatorCommand>(Topic::Actuator)?;
        let sp_in = bus
            .inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?
            .with_spin(runtime::spin(d));
        let state_in = bus
            .inbox::<VehicleState>(Topic::State)?
            .with_spin(runtime::spin(d))
            .with_due_poll(runtime::due_poll(d));
        let sc = &d.scenario;
        let side = AttitudeSide::new(sc);
        let sched = side.schedule;
        let hover = sc.vehicle.mass_kg * sc.mass_estimate_ratio * vehicle::G;
        let failsafe = AttitudeFailsafe::new(
            sched.n_pos,
            sched.n_att,
            sched.dt,
            hover,
            sc.vehicle.max_thrust_n(),
        )
        .with_grace(runtime::grace_steps(d))
        .with_limits(sc.limits);
        let health = HealthReporter::new(
            &bus,
            Process::AttitudeControl,
            d.mode,
            2.0 * period_us(d, sched.n_att),
        )?;
        Ok(Self {
            d,
            rate_out,
            act_out,
            sp_in,
            state_in,
            sp: initial_setpoint(sc),
            failsafe,
            excite: d
                .mavlink
                .as_ref()
                .and_then(|m| m.excite_rad_s)
                .map(flight::identify::Excitation::new),
            start_z: None,
            state_gate: StateGate::state(&sc.faults, Topic::State, sched.dt),
            sp_gate: Gate::setpoint(&sc.faults, sched.dt),
            inject: ProcessFaults::new(d, Process::AttitudeControl, args.restarts),
            health,
            due: runtime::Due::every(sched.n_att),
            waiting: d.mode == Mode::Lockstep,
            chain: runtime::Chain::new(d, args, Process::AttitudeControl),
            x: vehicle::State::at_rest(nalgebra::Vector3::from(sc.trajectory.sample(0.0).p)),
            clock: OwnClock::new(d, sched.n_att, sched.dt_ns),
            side,
            sched,
            _bus: bus,
        })
    }

    /// The step to run (its step, time stamp, and whether on the own clock): a state's, or
    /// one of the own clock's when no state came; None when the process is told to stop.
    fn next_step(&mut self) -> Result<Option<(u64, u64, bool)>> {
        loop {
            let (k, ts, on_clock) = match self.state_in.wait_next(self.clock.wait())? {
                Received::Message(m) => {
                    self.inject.at(m.seq);
                    self.on_state(&m);
                    // Every due step of a sample taken is answered, on the last good state
                    // (a step the clock already ran is not answered twice).
                    if !self.due.take(m.seq) || self.clock.last_k.is_some_and(|l| m.seq <= l) {
                        continue;
                    }
                    self.health.stats.tick_sample(m.timestamp_ns);
                    (m.seq, m.timestamp_ns, false)
                }
                Received::Timeout => match self.clock.due(&mut self.chain) {
                    Some(k) => {
                        self.health.stats.miss();
                        (k, k * self.sched.dt_ns, true)
                    }
                    None => {
                        self.health.maybe_publish()?;
                        continue;
                    }
                },
                Received::Stop => return Ok(None),
            };
            self.clock.ran(k);
            return Ok(Some((k, ts, on_clock)));
        }
    }

    /// A state through its gate: the failsafe told, the own clock anchored.
    fn on_state(&mut self, m: &VehicleState) {
        let got = self
            .state_gate
            .pass(Stamped::new(m.seq, m.timestamp_ns, msg_to_state(m)));
        // A clock that ran past this state's step counts it at its own last step.
        let at = m.seq.max(self.clock.last_k.unwrap_or(0));
        match got {
            Passed::Taken(s) => {
                self.failsafe.good_state(at);
                self.x = s.value;
                self.start_z.get_or_insert(s.value.p.z);
                if self.clock.clocked && self.chain.broken().is_none() {
                    // Lockstep: a good state from a chain that is whole again (every process
                    // live and running: not the late state of one still stopped) — off the
                    // own clock at once. Left on it, its steps, paced on the wall clock, run
                    // ahead of the plant that now waits for them, and every state comes for a
                    // step already run.
                    self.clock.clocked = false;
                    tracing::info!(
                        "state {}: the chain answers again; the attitude loop off its own clock",
                        s.seq
                    );
                }
            }
            Passed::Refused(s, r) => {
                self.health.last_refusal = put_text(&self.state_gate.describe(s.seq, r));
            }
            Passed::Lost => {}
        }
        self.clock.state(m.seq);
    }

    /// Step `k`'s setpoint: waited for in lockstep on a position step while position control
    /// answers, else the newest; through its gate, the failsafe told. False on a stop.
    fn take_setpoint(&mut self, k: u64, on_clock: bool) -> Result<bool> {
        let position_step = self.sched.position_due(k);
        let received = if self.waiting && position_step && !on_clock && !self.clock.clocked {
            match wait_setpoint(&mut self.sp_in, &mut self.chain, k)? {
                Waited::Got(m) => Some(m),
                Waited::Stop => return Ok(false),
                Waited::GaveUp(why) => {
                    self.waiting = false;
                    tracing::warn!(
                        "step {k}: no thrust_vector_sp ({why}); flying on without waiting"
                    );
                    None
                }
            }
        } else {
            self.sp_in.latest()?
        };
        // Position control's lockstep "no setpoint" answer passes the faults, and is a bad
        // setpoint when it arrives; any other passes the gate, whose answer the failsafe is
        // told as in-process ([`AttitudeFailsafe::setpoint`]). One that did not come is the
        // failsafe's watch to judge.
        let Some(m) = received else {
            return Ok(true);
        };
        let s = Stamped::new(m.seq, m.timestamp_ns, msg_to_sp(&m));
        if m.no_output == 1 {
            if self.sp_gate.inject(s).is_some() {
                self.failsafe.bad_setpoint();
            }
            return Ok(true);
        }
        let passed = self.sp_gate.pass(s);
        self.failsafe.setpoint(k, &passed);
        match passed {
            Passed::Taken(s) => {
                self.sp = s.value;
                if !self.waiting && self.d.mode == Mode::Lockstep {
                    self.waiting = true;
                    tracing::info!(
                        "step {k}: position control answers again (its step {})",
                        s.seq
                    );
                }
            }
            Passed::Refused(s, r) => {
                self.health.last_refusal = put_text(&self.sp_gate.describe(s.seq, r));
            }
            Passed::Lost => {}
        }
        Ok(true)
    }

    /// Step `k` flown: the failsafe decides the setpoint, the inner loop computes, the rate
    /// setpoint and the actuator command go out.
    fn fly(&mut self, k: u64, ts: u64) -> Result<()> {
        let failsafe = &mut self.failsafe;
        let health = &mut self.health;
        let before = failsafe.mode;
        let breached = failsafe.breach.is_some();
        let used = failsafe.step(k, &self.x, &self.sp);
        if let (false, Some(b)) = (breached, failsafe.breach) {
            let why = b.describe(failsafe.limits());
            tracing::warn!("step {k}: {why}: landing");
            health.last_refusal = put_text(&why);
        }
        if failsafe.mode != before {
            health.failsafe = failsafe.mode as u32;
            health.failsafe_changes += 1;
            // A missed sample (degraded) is routine in real time; hold, land and motors off
            // are reported at once.
            if failsafe.mode.max(before) >= Failsafe::Hold {
                tracing::warn!(
                    "step {k}: failsafe {} -> {}",
                    before.name(),
                    failsafe.mode.name()
                );
                health.publish()?;
            } else {
                tracing::debug!(
                    "step {k}: failsafe {} -> {}",
                    before.name(),
                    failsafe.mode.name()
                );
            }
        }
        let (out, cmd) = self.side.update(&self.x, &used);
        let cmd = failsafe.limit(cmd);
        let mut rates: [f64; 3] = out.omega_d.into();
        // The identification manoeuvre: in the air, and never in a failsafe.
        let airborne = self
            .start_z
            .is_some_and(|z0| z0 - self.x.p.z > flight::identify::AIRBORNE_M);
        if let Some(e) = self
            .excite
            .as_mut()
            .filter(|_| airborne && failsafe.mode == Failsafe::Nominal)
        {
            e.add_to(&mut rates);
        }
        // The rate setpoint is written first and woken last: the plant reads it after the
        // actuator command it waits on, so its wake-up stays off the critical path.
        self.rate_out.post(RateThrustSetpoint {
            timestamp_ns: ts,
            seq: k,
            rates_frd_rad_s: rates,
            thrust_n: out.thrust_n,
            thrust_normalised: out.thrust_normalised,
            failsafe: failsafe.mode as u32,
            flags: if failsafe.blind() { CHAIN_BLIND } else { 0 }
                | if failsafe.breach.is_some() {
                    CHAIN_BREACH
                } else {
                    0
                },
        })?;
        self.act_out.send(ActuatorCommand {
            timestamp_ns: ts,
            seq: k,
            thrust_n: cmd.thrust,
            torque_frd_nm: cmd.torque.into(),
            failsafe: failsafe.mode as u32,
            no_output: 0,
        })?;
        self.rate_out.wake()?;
        health.rejected = self.state_in.rejected()
            + self.sp_in.rejected()
            + self.state_gate.refused()
            + self.sp_gate.refused();
        health.input_age_us[0] = self.state_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.input_age_us[1] = self.sp_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
        Ok(())
    }
}

/// Wait for the setpoint of step `k` (lockstep) while the chain is whole
/// ([`runtime::wait_input`]).
fn wait_setpoint(
    sp_in: &mut ipc::Inbox<ThrustVectorSetpoint>,
    chain: &mut runtime::Chain,
    k: u64,
) -> Result<Waited<ThrustVectorSetpoint>> {
    Ok(runtime::wait_input(sp_in, chain, |s| s.seq >= k)?)
}
