//! The `estimator` process: `truth` in, `state` out (truth pass-through).

use anyhow::Result;
use flight::deployment::Deployment;
use ipc::convert::{msg_to_state, state_to_msg};
use ipc::{Bus, Received};
use shared_types::{Process, Topic, VehicleState};

use crate::{Args, HealthReporter, STALL, STARTUP};

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = Bus::open(&args.instance, Process::Estimator.name())?;
    let state_out = bus.outbox::<VehicleState>(Topic::State)?;
    ipc::wait_until(
        "position_control and attitude_control to subscribe to state",
        STARTUP,
        || {
            let (s, l) = state_out.consumers();
            s >= 2 && l >= 2
        },
    )?;
    let mut truth_in = bus
        .inbox::<VehicleState>(Topic::Truth)?
        .with_spin(crate::spin(d));
    let mut health = HealthReporter::new(
        &bus,
        Process::Estimator,
        d.mode,
        1e6 / d.scenario.rates.plant_hz as f64 * 2.0,
    )?;
    let mut est = estimator::Truth;
    loop {
        match truth_in.wait_next(STALL)? {
            Received::Message(m) => {
                health.stats.tick();
                let x = est.update(&msg_to_state(&m));
                state_out.send(state_to_msg(&x, m.timestamp_ns, m.seq))?;
            }
            Received::Timeout => {
                health.stats.miss();
                if std::env::var_os("QS_DEBUG").is_some() {
                    eprintln!("estimator: input timeout");
                }
            }
            Received::Stop => break,
        }
        health.rejected = truth_in.rejected();
        health.input_age_us[0] = truth_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
    }
    health.publish()?;
    Ok(())
}
