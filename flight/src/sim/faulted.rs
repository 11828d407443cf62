//! The in-process flight with faults ([`fly_faulted`]).

use super::*;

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
    let Sides {
        mut plant,
        mut judge,
        mut position,
        mut attitude,
        mut estimator,
        fusing,
        sched,
    } = Sides::new(scenario, record_hz);
    let dt = sched.dt;
    let faults = &scenario.faults;
    let mut changes = Scripted::new(scenario, &sched);
    let mut truth_in = Gate::truth(faults, dt);
    let mut sensors_in = Gate::sensors(faults, dt);
    let mut state_pos = StateGate::state(faults, Topic::State, dt);
    let mut state_att = state_pos.clone();
    let mut sp_in = Gate::setpoint(faults, dt);
    let mut act_in = Gate::actuator(faults, dt);
    let mut pos_due = Due::every(sched.n_pos);
    let mut att_due = Due::every(sched.n_att);
    let v = &scenario.vehicle;
    let mut att_fs = AttitudeFailsafe::new(
        sched.n_pos,
        sched.n_att,
        dt,
        v.mass_kg * scenario.mass_estimate_ratio * vehicle::G,
        v.max_thrust_n(),
    )
    .with_limits(scenario.limits);
    let mut esc = EscFailsafe::new(sched.n_att);
    let first_fault = faults
        .iter()
        .filter(|f| f.in_process())
        .map(|f| fault_step(dt, f.at_s))
        .min()
        .unwrap_or(0);
    let mut tracker = FaultTracker::new(first_fault, dt);
    let mut transitions = Vec::new();
    let mut sp = initial_setpoint(scenario);
    let mut held = Command::hover(v);
    let mut thrust = v.hover_thrust_n();
    let mut omega_d = Vector3::zeros();
    let stamp = |k: u64| k * sched.dt_ns;
    let mut refusals = 0u64;
    let mut last_estimate: Option<State> = None;
    let mut x_att = plant.truth();
    // Down after a failsafe landing: the judge has ended the judged flight.
    let mut down = false;
    tap.reference(0, &position.segment(), position.controller().version());
    for k in 0..sched.steps {
        let truth = plant.truth();
        tap.truth(k, &truth);
        // The estimator's input: the truth or the sensors of step k.
        let taken = if fusing {
            let s = plant.sensors(k);
            tap.sensors(k, &s);
            sensors_in
                .pass(Stamped::new(k, stamp(k), s))
                .taken()
                .map(|s| (truth, s.value))
        } else {
            truth_in
                .pass(Stamped::new(k, stamp(k), truth))
                .taken()
                .map(|s| (s.value, IDLE))
        };
        let estimate = match taken {
            // The estimate goes out as step k's, whatever (delayed) sample it came from.
            Some((t, s)) => {
                let x = estimator.update(&t, &s);
                if fusing {
                    judge.record_estimate(&x, &truth);
                }
                last_estimate = Some(x);
                tap.estimate(k, &x);
                Some(Stamped::new(k, stamp(k), x))
            }
            // A refused input: the estimator publishes its last estimate again (its consumers
            // see a stuck estimate), as the process does.
            None => last_estimate.map(|x| {
                tap.estimate(k, &x);
                Stamped::new(k, stamp(k), x)
            }),
        };
        // Position control: it answers every due step of the samples it takes — with a
        // setpoint, or with none when its state was lost or refused (the lockstep answer
        // that lets attitude control go on).
        let mut sp_out: Option<Option<Stamped<ThrustVectorSp>>> = None;
        if let Some(e) = estimate {
            let got = state_pos.pass(e).taken();
            if pos_due.take(e.seq) {
                sp_out = Some(got.map(|s| {
                    changes.apply_due(e.seq, &s.value, &mut position, &mut judge, tap);
                    let out = position.update(e.seq, &s.value);
                    tap.setpoint(e.seq, &out, position.controller());
                    judge.set_mass_estimate(position.controller().law().terms().mass_estimate_kg);
                    Stamped {
                        seq: e.seq,
                        timestamp_ns: e.timestamp_ns,
                        value: out,
                    }
                }));
            }
        }
        // Attitude control: its setpoint input, then its loop on the last good state.
        match sp_out {
            Some(Some(s)) => {
                let passed = sp_in.pass(s);
                att_fs.setpoint(k, &passed);
                if let Passed::Taken(s) = passed {
                    sp = s.value;
                }
            }
            Some(None) => att_fs.bad_setpoint(),
            None => {}
        }
        let mut cmd_out = None;
        if let Some(e) = estimate {
            if let Some(s) = state_att.pass(e).taken() {
                att_fs.good_state(e.seq);
                x_att = s.value;
            }
            if att_due.take(e.seq) {
                let before = att_fs.mode;
                let used = att_fs.step(e.seq, &x_att, &sp);
                if att_fs.mode != before {
                    transitions.push((sched.t(k), "attitude_control", before, att_fs.mode));
                }
                let (out, c) = attitude.update(&x_att, &used);
                let c = att_fs.limit(c);
                tap.command(e.seq, &out, &c, att_fs.mode);
                thrust = out.thrust_n;
                omega_d = out.omega_d;
                judge.record_command(k, thrust, &omega_d);
                cmd_out = Some(Stamped {
                    seq: e.seq,
                    timestamp_ns: e.timestamp_ns,
                    value: c,
                });
            }
        }
        // The plant: its actuator input and its ESC timeout.
        if let Some(c) = cmd_out.and_then(|c| act_in.pass(c).taken()) {
            esc.good_command(k);
            held = c.value;
        }
        let before = esc.mode;
        let cmd = esc.fly(k, &held);
        if esc.mode != before {
            transitions.push((sched.t(k), "hil_bridge", before, esc.mode));
        }
        let p = plant.step(k, &cmd);
        let alive = down || judge.step(k, &p, thrust, &omega_d);
        let refused = truth_in.refused()
            + sensors_in.refused()
            + state_pos.refused()
            + state_att.refused()
            + sp_in.refused()
            + act_in.refused();
        let noticed = refused > refusals;
        refusals = refused;
        let worst = att_fs.mode.max(esc.mode).max(if noticed {
            Mode::Degraded
        } else {
            Mode::Nominal
        });
        tracker.step(
            k,
            &judge.last_error(),
            worst,
            plant.plant().state().v.z,
            -plant.plant().state().p.z,
            plant.plant().on_ground(),
        );
        if !alive {
            // A failsafe landing's touchdown ends the judged flight, not the flight: it goes
            // on until the failsafe stops the motors on the ground (or the flight's end).
            if tracker.report().landed && att_fs.mode != Mode::MotorsOff {
                down = true;
                continue;
            }
            tracker.lost();
            break;
        }
        if down && att_fs.mode == Mode::MotorsOff {
            break;
        }
    }
    let (result, recording) = judge.finish();
    Flown {
        result,
        recording,
        // A flight with limits and no faults has nothing to report recovery from.
        faults: faults
            .iter()
            .any(|f| f.in_process())
            .then(|| tracker.report()),
        transitions,
    }
}
