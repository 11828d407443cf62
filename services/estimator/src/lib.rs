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

use flight::failsafe::{finite_sensors, finite_state, SampleCheck};
use flight::faults::{Stamped, TopicFault};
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
    let mut check = SampleCheck::default();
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
            let mut fault = TopicFault::<vehicle::State>::new(faults, Topic::Truth, sched.dt);
            serve(inbox, &mut state_out, &mut health, |m| {
                inject.at(m.seq);
                let s = fault.apply(Stamped {
                    seq: m.seq,
                    timestamp_ns: m.timestamp_ns,
                    value: msg_to_state(m),
                })?;
                check
                    .check(s.seq, s.timestamp_ns, finite_state(&s.value))
                    .ok()?;
                Some(side.update(&s.value, &no_sensors))
            })?;
        }
        EstimatorKind::Complementary => {
            let inbox = bus
                .inbox::<Sensors>(Topic::Sensors)?
                .with_spin(runtime::spin(d))
                .with_due_poll(runtime::due_poll(d));
            let unused = vehicle::State::at_rest(nalgebra::Vector3::zeros());
            let mut fault =
                TopicFault::<vehicle::SensorSample>::new(faults, Topic::Sensors, sched.dt);
            serve(inbox, &mut state_out, &mut health, |m| {
                inject.at(m.seq);
                let s = fault.apply(Stamped {
                    seq: m.seq,
                    timestamp_ns: m.timestamp_ns,
                    value: msg_to_sensors(m, sched.dt, sched.dt_ns),
                })?;
                check
                    .check(s.seq, s.timestamp_ns, finite_sensors(&s.value))
                    .ok()?;
                Some(side.update(&unused, &s.value))
            })?;
        }
    }
    health.publish_final()?;
    Ok(())
}

/// The estimator's loop: each input sample in, one state out, until stopped.
fn serve<T: ipc::Message>(
    mut inbox: ipc::Inbox<T>,
    state_out: &mut ipc::Outbox<VehicleState>,
    health: &mut HealthReporter,
    mut estimate: impl FnMut(&T) -> Option<vehicle::State>,
) -> Result<()> {
    let mut last: Option<vehicle::State> = None;
    loop {
        match inbox.wait_next(STALL)? {
            Received::Message(m) => {
                health.stats.tick_sample(m.timestamp_ns());
                // For a sample the fault injector took or the check refused, the last estimate
                // goes out again (its consumers see a stuck estimate), as in-process.
                // The estimate goes out as the step of the sample taken, whatever (delayed)
                // sample it came from.
                match estimate(&m) {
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
        health.rejected = inbox.rejected();
        health.input_age_us[0] = inbox.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
    }
}
