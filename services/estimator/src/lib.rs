//! The `estimator` process: `truth` in, `state` out (truth pass-through), or `sensors` in,
//! `state` out (complementary filter) — the same `flight::sim::EstimatorSide` the in-process
//! loop runs.

use anyhow::Result;
use estimator::EstimatorKind;
use flight::sim::{EstimatorSide, Schedule};
use ipc::convert::{msg_to_sensors, msg_to_state, state_to_msg};
use ipc::Received;
use runtime::deployment::Deployment;
use shared_types::{Process, Sensors, Topic, VehicleState};

use flight::faults::Stamped;
use flight::port::{Check, Gate, Passed};
use runtime::inject::ProcessFaults;
use runtime::{Args, HealthReporter, STALL};

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = runtime::bus(args, Process::Estimator)?;
    let mut state_out = bus.outbox::<VehicleState>(Topic::State)?;
    runtime::await_consumers(d, &mut state_out)?;
    let sched = Schedule::new(&d.scenario.rates, d.scenario.duration_s);
    let mut side = EstimatorSide::new(&d.scenario);
    let mut health = HealthReporter::new(
        &bus,
        Process::Estimator,
        d.mode,
        1e6 / d.scenario.rates.plant_hz as f64 * 2.0,
    )?;
    let faults = &d.scenario.faults;
    let mut inject = ProcessFaults::new(d, Process::Estimator, args.restarts);
    match d.scenario.estimator {
        EstimatorKind::Truth => {
            let inbox = bus
                .inbox::<VehicleState>(Topic::Truth)?
                .with_spin(runtime::spin(d))
                .with_due_poll(runtime::due_poll(d));
            let no_sensors = vehicle::SensorSample {
                t_s: 0.0,
                accel: nalgebra::Vector3::zeros(),
                gyro: nalgebra::Vector3::zeros(),
                fix: None,
            };
            let mut gate = Gate::truth(faults, sched.dt);
            serve(inbox, &mut state_out, &mut health, |m, health| {
                inject.at(m.seq);
                let s = Stamped::new(m.seq, m.timestamp_ns, msg_to_state(m));
                let x = taken(&mut gate, s, health);
                (x.map(|x| side.update(&x, &no_sensors)), gate.refused())
            })?;
        }
        EstimatorKind::Complementary => {
            let inbox = bus
                .inbox::<Sensors>(Topic::Sensors)?
                .with_spin(runtime::spin(d))
                .with_due_poll(runtime::due_poll(d));
            let unused = vehicle::State::at_rest(nalgebra::Vector3::zeros());
            let mut gate = Gate::sensors(faults, sched.dt);
            serve(inbox, &mut state_out, &mut health, |m, health| {
                inject.at(m.seq);
                let s = Stamped::new(
                    m.seq,
                    m.timestamp_ns,
                    msg_to_sensors(m, sched.dt, sched.dt_ns),
                );
                let sensors = taken(&mut gate, s, health);
                (sensors.map(|s| side.update(&unused, &s)), gate.refused())
            })?;
        }
    }
    health.publish_final()?;
    Ok(())
}

/// The sample through the input's gate; a refusal is health's `last_refusal`.
fn taken<T: Copy + flight::faults::Poison, C: Check<T>>(
    gate: &mut Gate<T, C>,
    s: Stamped<T>,
    health: &mut HealthReporter,
) -> Option<T> {
    match gate.pass(s) {
        Passed::Taken(s) => Some(s.value),
        Passed::Refused(s, r) => {
            health.last_refusal = shared_types::put_text(&gate.describe(s.seq, r));
            None
        }
        Passed::Lost => None,
    }
}

/// The estimator's loop: each input sample in, one state out, until stopped. `estimate`
/// gives the estimate of a sample (none: the gate did not take it) and the gate's refusals.
fn serve<T: ipc::Message>(
    mut inbox: ipc::Inbox<T>,
    state_out: &mut ipc::Outbox<VehicleState>,
    health: &mut HealthReporter,
    mut estimate: impl FnMut(&T, &mut HealthReporter) -> (Option<vehicle::State>, u64),
) -> Result<()> {
    let mut last: Option<vehicle::State> = None;
    let mut refused = 0;
    loop {
        match inbox.wait_next(STALL)? {
            Received::Message(m) => {
                health.stats.tick_sample(m.timestamp_ns());
                // For a sample the fault injector took or the check refused, the last estimate
                // goes out again (its consumers see a stuck estimate), as in-process.
                // The estimate goes out as the step of the sample taken, whatever (delayed)
                // sample it came from.
                let (e, r) = estimate(&m, health);
                // The gate's refusals count in `rejected`, as at the other processes' ports.
                refused = r;
                match e {
                    Some(e) => {
                        last = Some(e);
                        state_out.send(state_to_msg(&e, m.timestamp_ns(), m.seq()))?;
                    }
                    None => {
                        if let Some(e) = &last {
                            state_out.send(state_to_msg(e, m.timestamp_ns(), m.seq()))?;
                        }
                    }
                }
            }
            Received::Timeout => health.stats.miss(),
            Received::Stop => return Ok(()),
        }
        health.rejected = inbox.rejected() + refused;
        health.input_age_us[0] = inbox.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
    }
}
