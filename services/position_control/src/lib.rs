//! The `position_control` process: `state` in, `thrust_vector_sp` out at the position rate
//! (every n_pos-th plant step); change requests in (`gains`, `control_law`, `trajectory`),
//! applied at a loop boundary — at the first position step at or after the request's
//! `apply_at_seq` — through the same [`PositionSide::apply`] the in-process flight uses, each
//! answered on `change_result` with the configuration version; a new reference goes out on
//! `reference` before the setpoint computed from it.

use anyhow::Result;
use flight::changes::ChangeWhat;
use flight::faults::Stamped;
use flight::port::{Passed, StateGate};
use flight::sim::PositionSide;
use ipc::convert::{msg_to_state, sp_to_msg};
use ipc::{Bus, Inbox, Outbox, Received};
use runtime::deployment::Deployment;
use shared_types::{
    put_text, ChangeKind, ChangeResult, GainsRequest, LawRequest, Process, ReferenceSegment,
    ThrustVectorSetpoint, Topic, TrajectoryRequest, VehicleState,
};

use runtime::convert::{
    gains_change, law_change, law_index, result_msg, segment_msg, trajectory_change, Answering,
    Outcome, RequestError,
};
use runtime::inject::ProcessFaults;
use runtime::{period_us, Args, HealthReporter, STALL};

/// Requests held until their step, reserved up front (a scenario's scripted ones are at most
/// this many).
pub const MAX_PENDING: usize = flight::changes::MAX_CHANGES;

/// A request waiting for its step.
struct Pending {
    at_seq: u64,
    /// Never applied after this ([`shared_types::monotonic_ns`]).
    deadline_ns: u64,
    request_id: u64,
    kind: ChangeKind,
    what: Result<ChangeWhat, RequestError>,
}

fn collect(
    gains_in: &mut Inbox<GainsRequest>,
    law_in: &mut Inbox<LawRequest>,
    traj_in: &mut Inbox<TrajectoryRequest>,
    pending: &mut Vec<Pending>,
) -> Result<()> {
    while let Some(m) = gains_in.try_next()? {
        pending.push(Pending {
            at_seq: m.apply_at_seq,
            deadline_ns: m.deadline_ns,
            request_id: m.request_id,
            kind: ChangeKind::Gains,
            what: gains_change(&m),
        });
    }
    while let Some(m) = law_in.try_next()? {
        pending.push(Pending {
            at_seq: m.apply_at_seq,
            deadline_ns: m.deadline_ns,
            request_id: m.request_id,
            kind: ChangeKind::Law,
            what: law_change(&m),
        });
    }
    while let Some(m) = traj_in.try_next()? {
        pending.push(Pending {
            at_seq: m.apply_at_seq,
            deadline_ns: m.deadline_ns,
            request_id: m.request_id,
            kind: ChangeKind::Trajectory,
            what: trajectory_change(&m),
        });
    }
    Ok(())
}

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let mut pos = PositionProcess::open(d, args)?;
    loop {
        match pos.state_in.wait_next(STALL)? {
            Received::Message(m) => pos.on_state(&m)?,
            Received::Timeout => {
                pos.health.stats.miss();
                tracing::debug!("no state within {STALL:?}");
            }
            Received::Stop => break,
        }
        pos.health.rejected = pos.state_in.rejected() + pos.state_gate.refused();
        pos.health.input_age_us[0] = pos.state_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        pos.health.maybe_publish()?;
    }
    pos.health.publish_final()?;
    Ok(())
}

/// The position process between its set-up and its end: the topics, the law, the change
/// requests waiting for their step, the gate at its state input.
struct PositionProcess {
    gains_in: Inbox<GainsRequest>,
    law_in: Inbox<LawRequest>,
    traj_in: Inbox<TrajectoryRequest>,
    sp_out: Outbox<ThrustVectorSetpoint>,
    ref_out: Outbox<ReferenceSegment>,
    result_out: Outbox<ChangeResult>,
    state_in: Inbox<VehicleState>,
    side: PositionSide,
    health: HealthReporter,
    due: runtime::Due,
    /// The same injector and check the in-process flight puts at this port.
    state_gate: StateGate,
    inject: ProcessFaults,
    pending: Vec<Pending>,
    /// A real vehicle (PX4 through the MAVLink bridge) starts where it is: the trajectory is
    /// flown to from there.
    take_off: bool,
    /// Last: the ports above close before their node.
    _bus: Bus,
}

impl PositionProcess {
    fn open(d: &Deployment, args: &Args) -> Result<Self> {
        let bus = runtime::bus(args, Process::PositionControl)?;
        // Requests first: the supervisor sends a scenario's scripted changes once these exist.
        let mut gains_in = bus.inbox::<GainsRequest>(Topic::Gains)?.unordered();
        let mut law_in = bus.inbox::<LawRequest>(Topic::Law)?.unordered();
        let mut traj_in = bus
            .inbox::<TrajectoryRequest>(Topic::Trajectory)?
            .unordered();
        let mut sp_out = bus.outbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
        let mut ref_out = bus.outbox::<ReferenceSegment>(Topic::Reference)?;
        let result_out = bus.outbox::<ChangeResult>(Topic::ChangeResult)?;
        runtime::await_consumers(d, &mut sp_out)?;
        runtime::await_consumers(d, &mut ref_out)?;
        let state_in = bus
            .inbox::<VehicleState>(Topic::State)?
            .with_spin(runtime::spin(d));
        let side = PositionSide::new(&d.scenario);
        let sched = side.schedule;
        let health = HealthReporter::new(
            &bus,
            Process::PositionControl,
            d.mode,
            2.0 * period_us(d, sched.n_pos),
        )?;
        let mut pending: Vec<Pending> = Vec::with_capacity(MAX_PENDING);
        // The scripted changes were sent before the plant started: have them all before step
        // 0, so a lockstep flight applies each at its step (start-up only, bounded).
        let scripted = d.scenario.changes.len();
        let deadline = std::time::Instant::now() + STALL;
        let seen = loop {
            collect(&mut gains_in, &mut law_in, &mut traj_in, &mut pending)?;
            if pending.len() >= scripted || std::time::Instant::now() >= deadline {
                break pending.len();
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        };
        if seen < scripted {
            // A first start without them would fly another flight than the scenario's. A
            // restart (the topics' history gave back the last 16 per topic) flies on with what
            // it has: a position loop with an older tuning beats none.
            if args.restarts == 0 {
                anyhow::bail!("only {seen} of the scenario's {scripted} scripted changes arrived");
            }
            tracing::warn!(
                "restarted: {seen} of the scenario's {scripted} scripted changes given back; flying on"
            );
        } else if args.restarts > 0 && scripted > 0 {
            tracing::info!("restarted: the scenario's {scripted} scripted changes given back");
        }
        ref_out.send(segment_msg(&side.segment(), 0, 0, 0))?;
        Ok(Self {
            gains_in,
            law_in,
            traj_in,
            sp_out,
            ref_out,
            result_out,
            state_in,
            health,
            due: runtime::Due::every(sched.n_pos),
            state_gate: StateGate::state(&d.scenario.faults, Topic::State, sched.dt),
            inject: ProcessFaults::new(d, Process::PositionControl, args.restarts),
            pending,
            take_off: d.graph().plant_side() == Some(Process::MavlinkBridge),
            side,
            _bus: bus,
        })
    }

    /// A state through the gate. Every due step of a sample taken is answered: with a
    /// setpoint, or — its state refused — with none (`no_output`), so attitude control goes
    /// on.
    fn on_state(&mut self, m: &VehicleState) -> Result<()> {
        self.inject.at(m.seq);
        // A consumer of `reference` that joined after the segment went out (the recorder,
        // started beside the chain and not waited for, on a loaded machine) gets it from the
        // topic's history now, not at the next change of trajectory, which a hover never has.
        self.ref_out.connect()?;
        // A ground link restarted mid-flight learns the configuration flown (the version, the
        // gains changed) from the last answers in `change_result`'s history, now, not at the
        // next change: else it would answer gains reads with the deployment's defaults.
        self.result_out.connect()?;
        let passed = self
            .state_gate
            .pass(Stamped::new(m.seq, m.timestamp_ns, msg_to_state(m)));
        if let Passed::Refused(s, r) = passed {
            self.health.last_refusal = put_text(&self.state_gate.describe(s.seq, r));
        }
        let sample = passed.taken();
        let due_now = self.due.take(m.seq);
        if due_now && sample.is_none() {
            self.health.stats.tick_sample(m.timestamp_ns);
            let law = self.side.controller().law();
            let mut none = sp_to_msg(
                &vehicle::ThrustVectorSp::level(0.0),
                m.timestamp_ns,
                m.seq,
                law_index(law.kind()),
                law.terms().mass_estimate_kg,
            );
            none.no_output = 1;
            self.sp_out.send(none)?;
        }
        let Some(s) = sample.filter(|_| due_now) else {
            return Ok(());
        };
        self.health.stats.tick_sample(m.timestamp_ns);
        let k = m.seq;
        let x = s.value;
        if self.take_off {
            self.take_off = false;
            let s = self.side.start_from(k, &x);
            let version = self.side.controller().version();
            self.ref_out
                .send(segment_msg(&s, k, m.timestamp_ns, version))?;
            tracing::info!(
                "step {k}: the trajectory is flown to from ({:.2}, {:.2}, {:.2}) m NED over {:.1} s",
                x.p.x,
                x.p.y,
                x.p.z,
                s.transfer_s
            );
        }
        collect(
            &mut self.gains_in,
            &mut self.law_in,
            &mut self.traj_in,
            &mut self.pending,
        )?;
        let answered = self.health.changes_applied + self.health.changes_refused;
        self.apply_due(k, &x, m.timestamp_ns)?;
        // A change is reported in health at once, not at the next 10 Hz report.
        if self.health.changes_applied + self.health.changes_refused != answered {
            self.health.publish()?;
        }
        let sp = self.side.update(k, &x);
        let law = self.side.controller().law();
        self.sp_out.send(sp_to_msg(
            &sp,
            m.timestamp_ns,
            k,
            law_index(law.kind()),
            law.terms().mass_estimate_kg,
        ))?;
        Ok(())
    }

    /// The requests due at step `k` applied (or refused, or expired), in arrival order, each
    /// answered on `change_result`.
    fn apply_due(&mut self, k: u64, x: &vehicle::State, timestamp_ns: u64) -> Result<()> {
        let health = &mut self.health;
        let side = &mut self.side;
        let mut i = 0;
        while i < self.pending.len() {
            if self.pending[i].at_seq > k {
                i += 1;
                continue;
            }
            let p = self.pending.remove(i);
            // The deadline first: one that passed (position_control stopped or busy meanwhile,
            // a request replayed from history after a restart) is answered `expired` and
            // changes nothing.
            let now = shared_types::monotonic_ns();
            let outcome = if p.deadline_ns == shared_types::DEADLINE_MISSING {
                Err(Some(
                    "deadline_ns: missing (a change request carries the time after which it is not applied)"
                        .to_string(),
                ))
            } else if p.deadline_ns != shared_types::DEADLINE_SCRIPTED && now > p.deadline_ns {
                Err(None)
            } else {
                match &p.what {
                    Ok(w) => side.apply(k, x, w).map_err(|e| Some(e.0)),
                    Err(e) => Err(Some(e.to_string())),
                }
            };
            let c = side.controller();
            match &outcome {
                Err(None) => {
                    health.changes_refused += 1;
                    health.last_refusal = put_text("a change expired before its step");
                    tracing::warn!(
                        "step {k}: change {} expired {:.0} ms before it could be applied; not applied",
                        p.request_id,
                        now.saturating_sub(p.deadline_ns) as f64 * 1e-6
                    );
                }
                Ok(a) => {
                    health.changes_applied += 1;
                    if let Some(s) = a.segment {
                        self.ref_out
                            .send(segment_msg(&s, k, timestamp_ns, a.version))?;
                    }
                    tracing::info!(
                        "step {k}: applied change {} (version {})",
                        p.request_id,
                        a.version
                    );
                }
                Err(Some(r)) => {
                    health.changes_refused += 1;
                    health.last_refusal = put_text(r);
                    tracing::warn!("step {k}: refused change {}: {r}", p.request_id);
                }
            }
            let answering = Answering {
                what: p.kind,
                request_id: p.request_id,
                seq: k,
                timestamp_ns,
            };
            let answer = match &outcome {
                Ok(_) => Outcome::Applied,
                Err(Some(r)) => Outcome::Refused(r),
                Err(None) => Outcome::Expired,
            };
            self.result_out
                .send(result_msg(&answering, &answer, c, p.what.as_ref().ok()))?;
        }
        Ok(())
    }
}
