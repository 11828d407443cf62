//! The `attitude_control` process: `state` and `thrust_vector_sp` in, `rate_thrust_sp` and
//! `actuator` out, at the attitude rate. In lockstep, on a step where the position law runs,
//! it waits for that step's setpoint; in real time it uses the newest one, and without one
//! newer than the staleness bound it holds level and descends slowly (design.md §6).

use anyhow::{bail, Result};
use flight::deployment::{Deployment, Mode};
use flight::sim::{initial_setpoint, AttitudeSide};
use ipc::convert::{msg_to_sp, msg_to_state};
use ipc::Received;
use shared_types::{
    ActuatorCommand, Process, RateThrustSetpoint, ThrustVectorSetpoint, Topic, VehicleState,
};
use vehicle::ThrustVectorSp;

use crate::{period_us, Args, HealthReporter, STALL};

/// A position setpoint older than this many position periods is treated as lost.
const STALE_PERIODS: u64 = 5;
/// Fraction of hover thrust used to descend when the position input is lost.
const LAND_THRUST_RATIO: f64 = 0.95;

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let bus = crate::bus(args, Process::AttitudeControl)?;
    let mut rate_out = bus.outbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
    let mut act_out = bus.outbox::<ActuatorCommand>(Topic::Actuator)?;
    let mut sp_in = bus
        .inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?
        .with_spin(crate::spin(d));
    let mut state_in = bus
        .inbox::<VehicleState>(Topic::State)?
        .with_spin(crate::spin(d))
        .with_due_poll(crate::due_poll(d));
    let mut side = AttitudeSide::new(&d.scenario);
    let sched = side.schedule;
    let mut sp = initial_setpoint(&d.scenario);
    let mut sp_seq: Option<u64> = None;
    let hover = d.scenario.vehicle.mass_kg * d.scenario.mass_estimate_ratio * vehicle::G;
    let mut health = HealthReporter::new(
        &bus,
        Process::AttitudeControl,
        d.mode,
        2.0 * period_us(d, sched.n_att),
    )?;
    let mut due = crate::Due::every(sched.n_att);
    loop {
        let m = match state_in.wait_next(STALL)? {
            Received::Message(m) => m,
            Received::Timeout => {
                health.stats.miss();
                tracing::debug!("no state within {STALL:?}");
                health.maybe_publish()?;
                continue;
            }
            Received::Stop => break,
        };
        if !due.take(m.seq) {
            continue;
        }
        health.stats.tick();
        let k = m.seq;
        if d.mode == Mode::Lockstep && sched.position_due(k) {
            match sp_in.wait_for(STALL, |s| s.seq >= k)? {
                Received::Message(s) => {
                    sp = msg_to_sp(&s);
                    sp_seq = Some(s.seq);
                }
                Received::Timeout => bail!("no thrust_vector_sp for step {k} within {STALL:?}"),
                Received::Stop => break,
            }
        } else if let Some(s) = sp_in.latest()? {
            sp = msg_to_sp(&s);
            sp_seq = Some(s.seq);
        }
        // Position input lost (real time): hold level, descend at a bounded rate.
        let used: ThrustVectorSp = match sp_seq {
            Some(s) if k.saturating_sub(s) > STALE_PERIODS * sched.n_pos => {
                health.stats.miss();
                ThrustVectorSp::level(LAND_THRUST_RATIO * hover)
            }
            _ => sp,
        };
        let x = msg_to_state(&m);
        let (out, cmd) = side.update(&x, &used);
        // The rate setpoint is written first and woken last: the plant reads it after the
        // actuator command it waits on, so its wake-up stays off the critical path.
        rate_out.post(RateThrustSetpoint {
            timestamp_ns: m.timestamp_ns,
            seq: k,
            rates_frd_rad_s: out.omega_d.into(),
            thrust_n: out.thrust_n,
            thrust_normalised: out.thrust_normalised,
        })?;
        act_out.send(ActuatorCommand {
            timestamp_ns: m.timestamp_ns,
            seq: k,
            thrust_n: cmd.thrust,
            torque_frd_nm: cmd.torque.into(),
        })?;
        rate_out.wake()?;
        health.rejected = state_in.rejected() + sp_in.rejected();
        health.input_age_us[0] = state_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.input_age_us[1] = sp_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
    }
    health.publish_final()?;
    Ok(())
}
