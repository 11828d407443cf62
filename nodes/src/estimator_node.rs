//! The `estimator` process: `truth` in, `state` out (truth pass-through), or `sensors` in,
//! `state` out (complementary filter) — the same `flight::sim::EstimatorSide` the in-process
//! loop runs.

use anyhow::Result;
use estimator::EstimatorKind;
use flight::deployment::Deployment;
use flight::sim::{EstimatorSide, Schedule};
use ipc::convert::{msg_to_sensors, msg_to_state, state_to_msg};
use ipc::{Bus, Received};
use shared_types::{Process, Sensors, Topic, VehicleState};

use crate::{Args, HealthReporter, STALL, STARTUP};

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = Bus::open(&args.instance, Process::Estimator.name())?
        .with_udp(d.transport == flight::deployment::Transport::Udp);
    let state_out = bus.outbox::<VehicleState>(Topic::State)?;
    ipc::wait_until(
        "position_control and attitude_control to subscribe to state",
        STARTUP,
        || {
            let (s, l) = state_out.consumers();
            s >= 2 && l >= 2
        },
    )?;
    let sched = Schedule::new(&d.scenario.rates, d.scenario.duration_s);
    let mut side = EstimatorSide::new(&d.scenario);
    let mut health = HealthReporter::new(
        &bus,
        Process::Estimator,
        d.mode,
        1e6 / d.scenario.rates.plant_hz as f64 * 2.0,
    )?;
    match d.scenario.estimator {
        EstimatorKind::Truth => {
            let mut inbox = bus
                .inbox::<VehicleState>(Topic::Truth)?
                .with_spin(crate::spin(d));
            loop {
                match inbox.wait_next(STALL)? {
                    Received::Message(m) => {
                        health.stats.tick();
                        let x = msg_to_state(&m);
                        let none = vehicle::SensorSample {
                            t_s: 0.0,
                            accel: nalgebra::Vector3::zeros(),
                            gyro: nalgebra::Vector3::zeros(),
                            fix: None,
                        };
                        let e = side.update(&x, &none);
                        state_out.send(state_to_msg(&e, m.timestamp_ns, m.seq))?;
                    }
                    Received::Timeout => health.stats.miss(),
                    Received::Stop => break,
                }
                health.rejected = inbox.rejected();
                health.input_age_us[0] = inbox.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
                health.maybe_publish()?;
            }
        }
        EstimatorKind::Complementary => {
            let mut inbox = bus
                .inbox::<Sensors>(Topic::Sensors)?
                .with_spin(crate::spin(d));
            let unused = vehicle::State::at_rest(nalgebra::Vector3::zeros());
            loop {
                match inbox.wait_next(STALL)? {
                    Received::Message(m) => {
                        health.stats.tick();
                        let s = msg_to_sensors(&m, sched.dt, sched.dt_ns);
                        let e = side.update(&unused, &s);
                        state_out.send(state_to_msg(&e, m.timestamp_ns, m.seq))?;
                    }
                    Received::Timeout => health.stats.miss(),
                    Received::Stop => break,
                }
                health.rejected = inbox.rejected();
                health.input_age_us[0] = inbox.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
                health.maybe_publish()?;
            }
        }
    }
    health.publish()?;
    Ok(())
}
