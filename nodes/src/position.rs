//! The `position_control` process: `state` in, `thrust_vector_sp` out, at the position rate
//! (every n_pos-th plant step).

use anyhow::Result;
use flight::deployment::Deployment;
use flight::sim::PositionSide;
use ipc::convert::{msg_to_state, sp_to_msg};
use ipc::Received;
use shared_types::{Process, ThrustVectorSetpoint, Topic, VehicleState};

use crate::{period_us, Args, HealthReporter, STALL, STARTUP};

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = crate::bus(args, Process::PositionControl)?;
    let sp_out = bus.outbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
    // Both consumers (attitude_control, and hil_bridge for the flight record): waiting for
    // only one could let a transport that sends to the consumers it knows of (UDP) start
    // without attitude_control and lose step 0's setpoint.
    ipc::wait_until(
        "attitude_control and hil_bridge to subscribe to thrust_vector_sp",
        STARTUP,
        || {
            let (s, l) = sp_out.consumers();
            s >= 2 && l >= 2
        },
    )?;
    let mut state_in = bus
        .inbox::<VehicleState>(Topic::State)?
        .with_spin(crate::spin(d));
    let mut side = PositionSide::new(&d.scenario);
    let sched = side.schedule;
    let law = side.law().kind() as u32;
    let mut health = HealthReporter::new(
        &bus,
        Process::PositionControl,
        d.mode,
        2.0 * period_us(d, sched.n_pos),
    )?;
    let mut due = crate::Due::every(sched.n_pos);
    loop {
        match state_in.wait_next(STALL)? {
            Received::Message(m) => {
                if due.take(m.seq) {
                    health.stats.tick();
                    let sp = side.update(m.seq, &msg_to_state(&m));
                    let mass = side.law().terms().mass_estimate_kg;
                    sp_out.send(sp_to_msg(&sp, m.timestamp_ns, m.seq, law, mass))?;
                }
            }
            Received::Timeout => {
                health.stats.miss();
                if std::env::var_os("QS_DEBUG").is_some() {
                    eprintln!("position: input timeout");
                }
            }
            Received::Stop => break,
        }
        health.rejected = state_in.rejected();
        health.input_age_us[0] = state_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
    }
    health.publish_final()?;
    Ok(())
}
