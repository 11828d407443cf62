//! The in-process flight with faults ([`fly_faulted`]).

use super::*;
use crate::port::Ordered;

/// The in-process flight with faults: each topic's samples pass the gate of their consumer
/// ([`Gate`]: the injector, then the check), each loop runs on the first good sample
/// at or past its due step ([`Due`], as the processes do), the attitude loop flies its
/// failsafe ([`AttitudeFailsafe`]) and the plant its ESC timeout ([`EscFailsafe`]) — the
/// same code the processes run at their ports.
pub(super) fn fly_faulted<T: Tap>(
    scenario: &Scenario,
    record_hz: Option<f64>,
    tap: &mut T,
) -> Flown {
    let mut f = Faulted::new(scenario, record_hz);
    tap.reference(0, &f.position.segment(), f.position.controller().version());
    for k in 0..f.sched.steps {
        let estimate = f.estimator_step(k, tap);
        let sp_out = f.position_step(estimate, tap);
        let cmd_out = f.attitude_step(k, estimate, sp_out, tap);
        match f.plant_step(k, cmd_out) {
            Flight::On => {}
            Flight::Over => break,
        }
    }
    let (result, recording) = f.judge.finish();
    Flown {
        result,
        recording,
        // A flight with limits and no faults has nothing to report recovery from.
        faults: scenario
            .faults
            .iter()
            .any(|f| f.in_process())
            .then(|| f.tracker.report()),
        transitions: f.transitions,
    }
}

/// Whether the flight goes on after a step.
enum Flight {
    On,
    Over,
}

/// The sides of the flight with the gates at their ports and the failsafes.
struct Faulted<'a> {
    plant: PlantSide,
    judge: Judge,
    position: PositionSide,
    attitude: AttitudeSide,
    estimator: EstimatorSide,
    fusing: bool,
    sched: Schedule,
    changes: Scripted<'a>,
    truth_in: Gate<State, Ordered<State>>,
    sensors_in: Gate<SensorSample, Ordered<SensorSample>>,
    state_pos: StateGate,
    state_att: StateGate,
    sp_in: Gate<ThrustVectorSp, Ordered<ThrustVectorSp>>,
    act_in: Gate<Command, Ordered<Command>>,
    pos_due: Due,
    att_due: Due,
    att_fs: AttitudeFailsafe,
    esc: EscFailsafe,
    tracker: FaultTracker,
    transitions: Vec<(f64, &'static str, Mode, Mode)>,
    sp: ThrustVectorSp,
    held: Command,
    thrust: f64,
    omega_d: Vector3<f64>,
    refusals: u64,
    last_estimate: Option<State>,
    x_att: State,
    /// Down after a failsafe landing: the judge has ended the judged flight.
    down: bool,
}

impl<'a> Faulted<'a> {
    fn new(scenario: &'a Scenario, record_hz: Option<f64>) -> Self {
        let Sides {
            plant,
            judge,
            position,
            attitude,
            estimator,
            fusing,
            sched,
        } = Sides::new(scenario, record_hz);
        let dt = sched.dt;
        let faults = &scenario.faults;
        let state_pos = StateGate::state(faults, Topic::State, dt);
        let v = &scenario.vehicle;
        let first_fault = faults
            .iter()
            .filter(|f| f.in_process())
            .map(|f| fault_step(dt, f.at_s))
            .min()
            .unwrap_or(0);
        Self {
            changes: Scripted::new(scenario, &sched),
            truth_in: Gate::truth(faults, dt),
            sensors_in: Gate::sensors(faults, dt),
            state_att: state_pos.clone(),
            state_pos,
            sp_in: Gate::setpoint(faults, dt),
            act_in: Gate::actuator(faults, dt),
            pos_due: Due::every(sched.n_pos),
            att_due: Due::every(sched.n_att),
            att_fs: AttitudeFailsafe::new(
                sched.n_pos,
                sched.n_att,
                dt,
                v.mass_kg * scenario.mass_estimate_ratio * vehicle::G,
                v.max_thrust_n(),
            )
            .with_limits(scenario.limits),
            esc: EscFailsafe::new(sched.n_att),
            tracker: FaultTracker::new(first_fault, dt),
            transitions: Vec::new(),
            sp: initial_setpoint(scenario),
            held: Command::hover(v),
            thrust: v.hover_thrust_n(),
            omega_d: Vector3::zeros(),
            refusals: 0,
            last_estimate: None,
            x_att: plant.truth(),
            down: false,
            plant,
            judge,
            position,
            attitude,
            estimator,
            fusing,
            sched,
        }
    }

    fn stamp(&self, k: u64) -> u64 {
        k * self.sched.dt_ns
    }

    /// The estimator: its input (the truth or the sensors of step k) through its gate, and
    /// the estimate of step k — or, its input refused, the last one again.
    fn estimator_step<T: Tap>(&mut self, k: u64, tap: &mut T) -> Option<Stamped<State>> {
        let truth = self.plant.truth();
        tap.truth(k, &truth);
        let ts = self.stamp(k);
        let taken = if self.fusing {
            let s = self.plant.sensors(k);
            tap.sensors(k, &s);
            self.sensors_in
                .pass(Stamped::new(k, ts, s))
                .taken()
                .map(|s| (truth, s.value))
        } else {
            self.truth_in
                .pass(Stamped::new(k, ts, truth))
                .taken()
                .map(|s| (s.value, IDLE))
        };
        match taken {
            // The estimate goes out as step k's, whatever (delayed) sample it came from.
            Some((t, s)) => {
                let x = self.estimator.update(&t, &s);
                if self.fusing {
                    self.judge.record_estimate(&x, &truth);
                }
                self.last_estimate = Some(x);
                tap.estimate(k, &x);
                Some(Stamped::new(k, ts, x))
            }
            // A refused input: the estimator publishes its last estimate again (its consumers
            // see a stuck estimate), as the process does.
            None => self.last_estimate.map(|x| {
                tap.estimate(k, &x);
                Stamped::new(k, ts, x)
            }),
        }
    }

    /// Position control: it answers every due step of the samples it takes — with a
    /// setpoint, or with none (`Some(None)`) when its state was lost or refused (the lockstep
    /// answer that lets attitude control go on).
    fn position_step<T: Tap>(
        &mut self,
        estimate: Option<Stamped<State>>,
        tap: &mut T,
    ) -> Option<Option<Stamped<ThrustVectorSp>>> {
        let e = estimate?;
        let got = self.state_pos.pass(e).taken();
        if !self.pos_due.take(e.seq) {
            return None;
        }
        Some(got.map(|s| {
            self.changes
                .apply_due(e.seq, &s.value, &mut self.position, &mut self.judge, tap);
            let out = self.position.update(e.seq, &s.value);
            tap.setpoint(e.seq, &out, self.position.controller());
            self.judge
                .set_mass_estimate(self.position.controller().law().terms().mass_estimate_kg);
            Stamped {
                seq: e.seq,
                timestamp_ns: e.timestamp_ns,
                value: out,
            }
        }))
    }

    /// Attitude control: its setpoint input, then its loop on the last good state; the
    /// command of a due step.
    fn attitude_step<T: Tap>(
        &mut self,
        k: u64,
        estimate: Option<Stamped<State>>,
        sp_out: Option<Option<Stamped<ThrustVectorSp>>>,
        tap: &mut T,
    ) -> Option<Stamped<Command>> {
        match sp_out {
            Some(Some(s)) => {
                let passed = self.sp_in.pass(s);
                self.att_fs.setpoint(k, &passed);
                if let Passed::Taken(s) = passed {
                    self.sp = s.value;
                }
            }
            Some(None) => self.att_fs.bad_setpoint(),
            None => {}
        }
        let e = estimate?;
        if let Some(s) = self.state_att.pass(e).taken() {
            self.att_fs.good_state(e.seq);
            self.x_att = s.value;
        }
        if !self.att_due.take(e.seq) {
            return None;
        }
        let before = self.att_fs.mode;
        let used = self.att_fs.step(e.seq, &self.x_att, &self.sp);
        if self.att_fs.mode != before {
            self.transitions.push((
                self.sched.t(k),
                "attitude_control",
                before,
                self.att_fs.mode,
            ));
        }
        let (out, c) = self.attitude.update(&self.x_att, &used);
        let c = self.att_fs.limit(c);
        tap.command(e.seq, &out, &c, self.att_fs.mode);
        self.thrust = out.thrust_n;
        self.omega_d = out.omega_d;
        self.judge.record_command(k, self.thrust, &self.omega_d);
        Some(Stamped {
            seq: e.seq,
            timestamp_ns: e.timestamp_ns,
            value: c,
        })
    }

    /// The plant: its actuator input and its ESC timeout, the step, the judge and the fault
    /// tracker.
    fn plant_step(&mut self, k: u64, cmd_out: Option<Stamped<Command>>) -> Flight {
        if let Some(c) = cmd_out.and_then(|c| self.act_in.pass(c).taken()) {
            self.esc.good_command(k);
            self.held = c.value;
        }
        let before = self.esc.mode;
        let cmd = self.esc.fly(k, &self.held);
        if self.esc.mode != before {
            self.transitions
                .push((self.sched.t(k), "hil_bridge", before, self.esc.mode));
        }
        let p = self.plant.step(k, &cmd);
        let alive = self.down || self.judge.step(k, &p, self.thrust, &self.omega_d);
        let refused = self.truth_in.refused()
            + self.sensors_in.refused()
            + self.state_pos.refused()
            + self.state_att.refused()
            + self.sp_in.refused()
            + self.act_in.refused();
        let noticed = refused > self.refusals;
        self.refusals = refused;
        let worst = self.att_fs.mode.max(self.esc.mode).max(if noticed {
            Mode::Degraded
        } else {
            Mode::Nominal
        });
        let state = *self.plant.plant().state();
        self.tracker.step(
            k,
            &self.judge.last_error(),
            worst,
            state.v.z,
            -state.p.z,
            self.plant.plant().on_ground(),
        );
        if !alive {
            // A failsafe landing's touchdown ends the judged flight, not the flight: it goes
            // on until the failsafe stops the motors on the ground (or the flight's end).
            if self.tracker.report().landed && self.att_fs.mode != Mode::MotorsOff {
                self.down = true;
                return Flight::On;
            }
            self.tracker.lost();
            return Flight::Over;
        }
        if self.down && self.att_fs.mode == Mode::MotorsOff {
            return Flight::Over;
        }
        Flight::On
    }
}
