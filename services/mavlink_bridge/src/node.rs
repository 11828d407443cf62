//! The `mavlink_bridge` process: the plant side of a deployment that flies a real PX4. A
//! receiving thread ([`px4_link::receiver`]) cuts the link's bytes into checked frames and hands
//! the decoded messages over a bounded channel (full: dropped and counted, never blocking the
//! link); the loop waits on the inner loop's `rate_thrust_sp` (iceoryx2 event, so a setpoint
//! leaves for PX4 as soon as it is published), takes the link's messages, and runs the
//! [`Bridge`]: PX4's estimate out as `state` (while flying) and `monitor`, setpoints out as
//! SET_ATTITUDE_TARGET, `link_status` at 10 Hz and on every change, `health` as every
//! process. The judge of the in-process flight scores the flight from PX4's estimate.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flight::judge::{FlightOutcome, Judge, Percentiles, Segment};
use flight::scenario::Scenario;
use ipc::convert::state_to_msg;
use ipc::{Bus, Inbox, Outbox, Received};
use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningData};
use nalgebra::Vector3;
use runtime::convert::segment_of;
use runtime::deployment::{Deployment, Mavlink};
use runtime::{Args, HealthReporter};
use shared_types::{
    put_text, ChangeKind, ChangeResult, LinkStatus, Process, RateThrustSetpoint, ReferenceSegment,
    ThrustVectorSetpoint, Topic, VehicleCommand, VehicleCommandKind, VehicleState,
};
use vehicle::State;

use px4_link::bridge::{step_of, Bridge, Event, Phase, Request};
use px4_link::frame;
use px4_link::receiver::{link_status, signing, spawn_receiver, Doorbell, Incoming, Shared};
use px4_link::transport::{self, Tx};

/// The longest the loop sleeps (waiting for a setpoint or a frame) before it looks at the
/// clock: the idle stream and the link timeout need no finer grain.
const POLL: Duration = Duration::from_millis(2);
/// After the flight: how long the bridge waits for PX4's answer to the end command.
const END_GRACE: Duration = Duration::from_secs(3);
/// Told to stop while flying, the bridge hands the vehicle to PX4 and waits at most this long
/// for PX4's answer before it exits: under the supervisor's 2 s before SIGKILL.
const STOP_GRACE: Duration = Duration::from_millis(1500);

/// Maps PX4's clock onto this one: offset = the smallest (receive time − PX4 time) over the
/// last two windows of [`CLOCK_WINDOW`] — the transport's fastest delivery, so a late frame
/// does not pull it, while a drift between the clocks (PX4 SITL's clock runs at its own rate)
/// is followed within two windows.
#[derive(Default)]
struct ClockMap {
    window: Option<(Instant, i128)>,
    previous: Option<i128>,
}

const CLOCK_WINDOW: Duration = Duration::from_secs(2);

impl ClockMap {
    fn local_ns(&mut self, rx_ns: i128, px4_ns: u64, at: Instant) -> i128 {
        let sample = rx_ns - px4_ns as i128;
        let (start, min) = match self.window {
            Some((start, min)) if at.saturating_duration_since(start) < CLOCK_WINDOW => {
                (start, min.min(sample))
            }
            Some((_, min)) => {
                self.previous = Some(min);
                (at, sample)
            }
            None => (at, sample),
        };
        self.window = Some((start, min));
        let offset = self.previous.map_or(min, |p| p.min(min));
        px4_ns as i128 + offset
    }
}

pub fn run(d: &Deployment, args: &Args) -> Result<()> {
    let mut node = Node::open(d, args)?;
    let completed = node.fly()?;
    node.finish(args, completed)
}

/// MAVLink frames to PX4: this bridge's system and component, a running sequence, signing.
struct Sender {
    tx: Arc<Tx>,
    signing: Option<SigningData>,
    system_id: u8,
    component_id: u8,
    raw: MAVLinkV2MessageRaw,
    seq: u8,
    errors: u64,
}

impl Sender {
    /// Sends `m`; whether it left. A link error (no route, a full buffer) loses this frame and
    /// is counted; it never ends the process (the link-loss rule covers a link that stays
    /// broken).
    fn send(&mut self, m: &MavMessage) -> Result<bool> {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let bytes = frame::encode(&mut self.raw, header, m, self.signing.as_ref());
        match self.tx.send(bytes) {
            Ok(sent) => Ok(sent),
            Err(e) => {
                self.errors += 1;
                if self.errors.is_power_of_two() {
                    tracing::warn!("link send: {e} ({} so far)", self.errors);
                }
                Ok(false)
            }
        }
    }
}

/// The process between its set-up and its end: the link, the topics, the bridge, the judge.
struct Node<'d> {
    cfg: Mavlink,
    sc: &'d Scenario,
    out: Sender,
    rate_in: Inbox<RateThrustSetpoint>,
    sp_in: Inbox<ThrustVectorSetpoint>,
    /// position_control's newest setpoint (the attitude interface flies its thrust axis; the
    /// judge reads its mass estimate).
    tv: Option<ThrustVectorSetpoint>,
    ref_in: Inbox<ReferenceSegment>,
    command_in: Option<Inbox<VehicleCommand>>,
    ground: Ground,
    state_out: Outbox<VehicleState>,
    monitor_out: Outbox<VehicleState>,
    link_out: Outbox<LinkStatus>,
    health: HealthReporter,
    stop: Arc<AtomicBool>,
    shared: Arc<Shared>,
    bell: Arc<Doorbell>,
    incoming: Receiver<Incoming>,
    rx_thread: Option<JoinHandle<()>>,
    bridge: Bridge,
    t0: Instant,
    dt_ns: u64,
    events: Vec<Event>,
    clock: ClockMap,
    judge: Option<Judge>,
    flight: FlightMarks,
    last_k: Option<u64>,
    last_ts: u64,
    last_monitor: Option<Instant>,
    thrust: f64,
    omega_d: Vector3<f64>,
    last_status: Option<Instant>,
    status_seq: u64,
    last_shape: (bool, Phase, bool),
    /// Latency: PX4's estimate received → the setpoint computed from it leaves the socket
    /// (`e2e`), and the bridge's own part (rate_thrust_sp received → sent, `own`) [µs].
    est_rx: Vec<(u64, Instant)>,
    e2e: Vec<f64>,
    own: Vec<f64>,
    stale: u64,
    judged_lost: bool,
    /// Last: the ports above close before their node.
    _bus: Bus,
}

impl<'d> Node<'d> {
    /// The link opened, the topics opened (inputs first: their producers started before this,
    /// the plant side, and wait for it; then the outputs and their consumers), the receiving
    /// thread started, the bridge made.
    fn open(d: &'d Deployment, args: &Args) -> Result<Self> {
        let cfg = d
            .mavlink
            .clone()
            .context("the deployment has no [mavlink] section")?;
        let sc = &d.scenario;
        let tx_signing = signing(d, true)?;
        let (rx, tx) = transport::open(&cfg.connection)?;
        tracing::info!(
            "link {:?}; this bridge is system {} component {}",
            cfg.connection,
            cfg.system_id,
            cfg.component_id
        );
        let bus = runtime::bus(args, Process::MavlinkBridge)?;
        let removed = bus.cleanup_dead_nodes();
        if removed > 0 {
            tracing::info!("removed the stale resources of {removed} dead node(s)");
        }
        let rate_in = bus.inbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
        let sp_in = bus.inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
        let ref_in = bus.inbox::<ReferenceSegment>(Topic::Reference)?.unordered();
        // A ground station's commands (through the ground link, when the deployment runs it),
        // answered on change_result once PX4 acknowledged them.
        let command_in = if d.processes.contains(&Process::GroundLink) {
            Some(
                bus.inbox::<VehicleCommand>(Topic::VehicleCommand)?
                    .unordered(),
            )
        } else {
            None
        };
        let ground = Ground {
            out: bus.outbox::<ChangeResult>(Topic::ChangeResult)?,
            asked: std::collections::VecDeque::new(),
        };
        let mut state_out = bus.outbox::<VehicleState>(Topic::State)?;
        let monitor_out = bus.outbox::<VehicleState>(Topic::Monitor)?;
        let link_out = bus.outbox::<LinkStatus>(Topic::LinkStatus)?;
        runtime::await_consumers(d, &mut state_out)?;
        let health = HealthReporter::new(
            &bus,
            Process::MavlinkBridge,
            d.mode,
            1e6 / cfg.estimate_hz * 2.0,
        )?;

        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared::default());
        let bell = Arc::new(Doorbell::new()?);
        let (incoming, rx_thread) = spawn_receiver(
            rx,
            signing(d, false)?,
            stop.clone(),
            shared.clone(),
            bell.clone(),
        )?;

        let hover_n = sc.vehicle.mass_kg * sc.mass_estimate_ratio * vehicle::G;
        let bridge = Bridge::new(cfg.clone(), hover_n, Duration::from_secs_f64(sc.duration_s))
            .with_inner_loop_hz(sc.rates.attitude_hz as f64);
        if cfg.interface == runtime::mavlink::Px4Interface::Attitude {
            tracing::info!(
                "the attitude interface: PX4's attitude loop closes the inner loop on the law's thrust axis and heading (the inner loop's failsafes send their rates); the rule book's margins were computed for the rate interface (k3 = {:.2}) and do not cover PX4's attitude gains",
                sc.attitude.k3
            );
        }
        if cfg.auto_offboard {
            tracing::info!(
                "offboard is asked for once the setpoint stream has run 1 s{}",
                if cfg.auto_arm { ", then arming" } else { "" }
            );
        }
        let t0 = Instant::now();
        Ok(Self {
            out: Sender {
                tx,
                signing: tx_signing,
                system_id: cfg.system_id,
                component_id: cfg.component_id,
                raw: MAVLinkV2MessageRaw::new(),
                seq: 0,
                errors: 0,
            },
            cfg,
            sc,
            rate_in,
            sp_in,
            tv: None,
            ref_in,
            command_in,
            ground,
            state_out,
            monitor_out,
            link_out,
            health,
            stop,
            shared,
            bell,
            incoming,
            rx_thread: Some(rx_thread),
            bridge,
            t0,
            dt_ns: 1_000_000_000 / sc.rates.plant_hz as u64,
            events: Vec::with_capacity(64),
            clock: ClockMap::default(),
            judge: None,
            flight: FlightMarks::default(),
            last_k: None,
            last_ts: 0,
            last_monitor: None,
            thrust: hover_n,
            omega_d: Vector3::zeros(),
            last_status: None,
            status_seq: 0,
            last_shape: (false, Phase::WaitPx4, false),
            est_rx: vec![(u64::MAX, t0); 256],
            e2e: Vec::with_capacity(1 << 20),
            own: Vec::with_capacity(1 << 20),
            stale: 0,
            judged_lost: false,
            _bus: bus,
        })
    }

    /// The loop, until the flight is over (true) or the process is told to stop (false).
    fn fly(&mut self) -> Result<bool> {
        let mut stopping_since: Option<Instant> = None;
        loop {
            if ipc::stop_requested() {
                // A flight in progress is handed to PX4 (`on_failsafe`) and its command sent
                // and answered before the process ends; outside a flight, at once.
                let since = *stopping_since.get_or_insert_with(|| {
                    self.bridge.stopping(&mut self.events);
                    Instant::now()
                });
                if !self.bridge.busy() || since.elapsed() > STOP_GRACE {
                    return Ok(false);
                }
                // The waits below return at once now: do not spin on the loop's CPU.
                std::thread::sleep(Duration::from_millis(1));
            }
            self.take_setpoint()?;
            self.take_link()?;
            self.take_commands()?;
            let now = Instant::now();
            self.tick(now)?;
            self.report(now)?;
            if let Some(e) = self.flight.ended_at {
                if !self.bridge.busy() || now.saturating_duration_since(e) > END_GRACE {
                    return Ok(true);
                }
            }
        }
    }

    /// 1. A setpoint from the inner loop (or a frame: the doorbell): straight to PX4.
    fn take_setpoint(&mut self) -> Result<()> {
        let woken = self.rate_in.wait_next_or(POLL, self.bell.fd())?;
        self.bell.clear();
        let Received::Message(sp) = woken else {
            return Ok(());
        };
        let got = Instant::now();
        let now = got - self.t0;
        self.refresh_tv()?;
        let attitude = self.attitude_for(&sp);
        let Some(m) = self
            .bridge
            .on_setpoint_as(now, &sp, attitude.as_ref(), &mut self.events)
        else {
            return Ok(());
        };
        if self.out.send(&m)? {
            let sent = Instant::now();
            if self.own.len() < self.own.capacity() {
                self.own.push((sent - got).as_secs_f64() * 1e6);
            }
            let (k, at) = self.est_rx[(sp.seq % 256) as usize];
            if k == sp.seq && self.e2e.len() < self.e2e.capacity() {
                self.e2e.push((sent - at).as_secs_f64() * 1e6);
            }
        }
        self.thrust = sp.thrust_n;
        self.omega_d = Vector3::from(sp.rates_frd_rad_s);
        if let Some(j) = self.judge.as_mut() {
            j.record_command(sp.seq, self.thrust, &self.omega_d);
        }
        Ok(())
    }

    /// position_control's newest setpoint, kept.
    fn refresh_tv(&mut self) -> Result<()> {
        if let Some(t) = self.sp_in.latest()? {
            self.tv = Some(t);
        }
        Ok(())
    }

    /// On the attitude interface, the attitude PX4's attitude loop is to fly for the inner
    /// loop's setpoint `sp`: the thrust axis and heading of position_control's setpoint of the
    /// same or the last position period. `None` (the rates go): the rate interface, a failsafe
    /// of the inner loop that overrides the law (hold, land, motors off: its own rates and
    /// thrust — never the law's attitude the failsafe overrides; a missed sample, degraded,
    /// still flies the law's setpoint), or no fresh position setpoint.
    fn attitude_for(&self, sp: &RateThrustSetpoint) -> Option<nalgebra::UnitQuaternion<f64>> {
        if self.cfg.interface != runtime::mavlink::Px4Interface::Attitude
            || sp.failsafe >= flight::failsafe::Mode::Hold as u32
        {
            return None;
        }
        let tv = self.tv.filter(|t| t.no_output == 0)?;
        let period = (self.sc.rates.plant_hz / self.sc.rates.position_hz.max(1)) as u64;
        if sp.seq.saturating_sub(tv.seq) > 2 * period.max(1) {
            return None;
        }
        Some(ipc::convert::msg_to_sp(&tv).attitude())
    }

    /// 2. The link's messages, through the bridge.
    fn take_link(&mut self) -> Result<()> {
        let mut events = std::mem::take(&mut self.events);
        while let Ok(inc) = self.incoming.try_recv() {
            let now = inc.at.saturating_duration_since(self.t0);
            self.bridge.on_message(
                now,
                inc.system_id,
                inc.component_id,
                inc.version,
                &inc.msg,
                &mut events,
            );
            for e in events.drain(..) {
                match e {
                    Event::Estimate { state, px4_time_ns } => {
                        self.on_estimate(&state, px4_time_ns, inc.at)?
                    }
                    other => self.handle(other)?,
                }
            }
        }
        self.events = events;
        Ok(())
    }

    /// PX4's estimate, received at `at`: out as `monitor` (50 Hz) and, while flying, as the
    /// chain's `state` on the plant step of its time, judged.
    fn on_estimate(&mut self, state: &State, px4_time_ns: u64, at: Instant) -> Result<()> {
        let rx_ns = at.saturating_duration_since(self.t0).as_nanos() as i128;
        let local = self.clock.local_ns(rx_ns, px4_time_ns, at);
        // Older than the estimate timeout when it arrived (PX4's clock mapped onto ours): not
        // passed on.
        let now_ns = self.t0.elapsed().as_nanos() as i128;
        if (now_ns - local) as f64 * 1e-9 > self.cfg.estimate_timeout_s {
            self.stale += 1;
            return Ok(());
        }
        if self
            .last_monitor
            .is_none_or(|t| at.saturating_duration_since(t) >= Duration::from_millis(20))
        {
            self.last_monitor = Some(at);
            let ts = local.max(0) as u64;
            self.monitor_out
                .send(state_to_msg(state, ts, ts / self.dt_ns))?;
        }
        let Some(ft0) = self.flight.t0 else {
            return Ok(());
        };
        if self.bridge.phase != Phase::Flying {
            return Ok(());
        }
        let start_ns = ft0.saturating_duration_since(self.t0).as_nanos() as i128;
        let t_ns = (local - start_ns).max(0) as u64;
        let Some(k) = step_of(t_ns, self.dt_ns, self.last_k) else {
            return Ok(()); // two estimates in one step: the first one stands
        };
        // The chain runs on the estimate's arrival: the state is stamped with it (the flight's
        // clock), so each process's lateness is its own — not PX4's sending jitter, which
        // stamped with PX4's time of the estimate made nearly every step late (PX4 SITL: the
        // estimate's age on arrival varies by 5-12 ms, 3,100-3,700 misses in 40 s). PX4's
        // time still decides the step (above) and staleness (before).
        let arrived_ns = (rx_ns - start_ns).max(0) as u64;
        let ts = arrived_ns.max(self.last_ts + 1);
        self.last_k = Some(k);
        self.last_ts = ts;
        self.est_rx[(k % 256) as usize] = (k, at);
        self.state_out.send(state_to_msg(state, ts, k))?;
        self.health.stats.tick_sample(ts);
        // The judge starts with the reference position_control starts with: the trajectory
        // flown to from where the vehicle is.
        let sc = self.sc;
        let j = self.judge.get_or_insert_with(|| {
            Judge::from_segment(
                sc,
                None,
                state.p,
                Segment::take_off(sc.trajectory, 0.0, &state.p),
            )
        });
        while let Some(r) = self.ref_in.try_next()? {
            if let Some(s) = segment_of(&r) {
                j.set_reference(s);
            }
        }
        if let Some(s) = self.tv {
            j.set_mass_estimate(s.mass_estimate_kg);
        }
        if !self.judged_lost
            && !self.flight.handed_over
            && !j.step(k, &state.p, self.thrust, &self.omega_d)
        {
            self.judged_lost = true;
            tracing::warn!(
                "the judge scores the flight lost at t = {:.2} s (error beyond {} m or a crash); PX4 keeps flying",
                t_ns as f64 * 1e-9,
                flight::judge::DIVERGED_M
            );
        }
        Ok(())
    }

    /// 3. A ground station's commands: asked of PX4, or refused at once.
    fn take_commands(&mut self) -> Result<()> {
        let Some(inbox) = self.command_in.as_mut() else {
            return Ok(());
        };
        while let Some(c) = inbox.try_next()? {
            let request = VehicleCommandKind::from_index(c.command).map(Request::from);
            let refusal = match (request, self.bridge.px4.is_some(), self.bridge.link_up) {
                (None, _, _) => Some(format!("unknown vehicle command {}", c.command)),
                (_, false, _) => Some("no PX4 heard yet".to_string()),
                (_, _, false) => Some("the link to PX4 is lost".to_string()),
                (Some(r), true, true) => {
                    tracing::info!("a ground station asks for {r}");
                    self.bridge.request(r);
                    self.ground.asked.push_back((c.request_id, r));
                    None
                }
            };
            if let Some(reason) = refusal {
                self.ground
                    .out
                    .send(vehicle_answer(c.request_id, false, &reason))?;
            }
        }
        Ok(())
    }

    /// 4. Time: the bridge's timers (stream, link loss, commands outstanding).
    fn tick(&mut self, now: Instant) -> Result<()> {
        let mut events = std::mem::take(&mut self.events);
        self.bridge.tick(now - self.t0, &mut events);
        for e in events.drain(..) {
            self.handle(e)?;
        }
        self.events = events;
        if self.flight.just_started {
            // What position_control published before the flight (its initial reference) is
            // not what it flies: it starts from where PX4 is, on the first state.
            self.flight.just_started = false;
            while self.ref_in.try_next()?.is_some() {}
        }
        Ok(())
    }

    /// 5. Reports: `link_status` at 10 Hz and on every change, `health`.
    fn report(&mut self, now: Instant) -> Result<()> {
        let counters = *self
            .shared
            .counters
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let b = &self.bridge;
        let shape = (b.link_up, b.phase, b.estimate_stale(now - self.t0));
        if shape != self.last_shape
            || self
                .last_status
                .is_none_or(|t| now.saturating_duration_since(t) >= Duration::from_millis(100))
        {
            self.last_shape = shape;
            self.last_status = Some(now);
            self.status_seq += 1;
            self.link_out.send(link_status(
                b,
                &counters,
                &self.shared,
                now - self.t0,
                self.status_seq,
            ))?;
        }
        let h = &mut self.health;
        h.rejected = counters.bad_crc
            + counters.unsigned
            + b.counters.foreign
            + b.counters.undecodable
            + b.counters.setpoints_refused
            + self.shared.undecodable.load(Ordering::Relaxed);
        h.input_age_us[0] = b.last_estimate.map_or(0.0, |t| {
            (now - self.t0).saturating_sub(t).as_secs_f64() * 1e6
        });
        h.input_age_us[1] = self.rate_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        h.maybe_publish()?;
        Ok(())
    }

    /// One event of the bridge: sent, logged, marked, and PX4's answer (or the bridge's giving
    /// up) to a ground station's command sent back to it on change_result — to the oldest
    /// asked request of the same kind.
    fn handle(&mut self, e: Event) -> Result<()> {
        let answered = match &e {
            Event::Accepted(r) => Some((*r, true, "")),
            Event::Refused { request, reason } => Some((*request, false, reason.as_str())),
            _ => None,
        };
        if let Some((r, ok, reason)) = answered {
            let ground = &mut self.ground;
            if let Some(i) = ground.asked.iter().position(|(_, q)| *q == r) {
                if let Some((id, _)) = ground.asked.remove(i) {
                    ground.out.send(vehicle_answer(id, ok, reason))?;
                }
            }
        }
        match e {
            Event::Send(m) => {
                self.out.send(&m)?;
            }
            Event::FlightStarted => {
                // Flying again after a hand-over keeps the first flight's clock: the chain's
                // steps run on.
                self.flight.t0.get_or_insert_with(Instant::now);
                self.flight.just_started = true;
                tracing::info!(
                    "armed and offboard: the flight starts; PX4's estimate is the state"
                );
            }
            Event::HandedOver(why) => {
                // The judge scores the law's flight only: what PX4 flies from here is not it.
                self.flight.handed_over = true;
                tracing::warn!("{why}");
                self.health.last_refusal = put_text(&why);
                self.health.publish()?;
            }
            Event::FlightEnded { early } => {
                self.flight.ended_at = Some(Instant::now());
                match &early {
                    None => tracing::info!("the flight is over"),
                    Some(why) => tracing::warn!("the flight ended before its duration: {why}"),
                }
                self.flight.early = early;
            }
            Event::Info(s) => tracing::info!("{s}"),
            Event::Warn(s) => tracing::warn!("{s}"),
            Event::Accepted(r) => tracing::info!("PX4 accepted {r}"),
            Event::Refused { reason, .. } => {
                tracing::warn!("{reason}");
                self.health.changes_refused += 1;
                self.health.last_refusal = put_text(&reason);
            }
            Event::Estimate { .. } => {}
        }
        Ok(())
    }

    /// The end: the receiving thread stopped, the last health, the figures logged, the
    /// flight's outcome written (`--result`).
    fn finish(mut self, args: &Args, completed: bool) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.rx_thread.take() {
            let _ = h.join();
        }
        self.health.publish_final()?;
        let wall = self.t0.elapsed().as_secs_f64();
        let flown = self.flight.t0.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let cfg = &self.cfg;
        if self.stale > 0 {
            tracing::warn!(
                "{} estimates arrived older than {} s and were not passed on",
                self.stale,
                cfg.estimate_timeout_s
            );
        }
        let b = &self.bridge;
        tracing::info!(
            "{} setpoints sent, {} not due (the stream keeps to setpoint_hz), {} flown blind (never sent); {} heartbeats built before a state PX4 had accepted not taken; hover thrust {:.3} ({}); frames: {:?}",
            b.counters.setpoints_sent,
            b.counters.setpoints_not_due,
            b.counters.setpoints_blind,
            b.counters.stale_heartbeats,
            b.hover,
            if cfg.estimate_hover_thrust {
                "estimated in flight"
            } else {
                "configured"
            },
            *self.shared.counters.lock().unwrap_or_else(|e| e.into_inner())
        );
        let e2e = Percentiles::of(&mut self.e2e);
        if let Some(e2) = e2e {
            tracing::info!(
                "PX4 estimate in → SET_ATTITUDE_TARGET out: p50 {:.0} µs, p99 {:.0} µs; the bridge's own part (rate_thrust_sp → socket): {:?}",
                e2.p50,
                e2.p99,
                Percentiles::of(&mut self.own).map(|p| (p.p50, p.p99))
            );
        }
        let sc = self.sc;
        if let (Some(path), Some(j)) = (&args.result, self.judge.take()) {
            let flown_s = j.judged_s();
            let (result, _) = j.finish();
            let early = self.flight.early.take();
            let outcome = FlightOutcome {
                result,
                completed: completed && self.flight.t0.is_some() && early.is_none(),
                flown_s,
                ended_early: early,
                wall_s: wall,
                realtime_factor: if flown > 0.0 {
                    sc.duration_s.min(flown) / flown
                } else {
                    0.0
                },
                end_to_end_us: e2e,
                faults: None,
            };
            let bytes = shared_types::wire::encode(&outcome)?;
            std::fs::write(path, bytes)
                .with_context(|| format!("{}: cannot write the flight outcome", path.display()))?;
        }
        Ok(())
    }
}

/// When the flight started and ended, and whether it has just started (the loop then drops
/// the references position_control published before it).
#[derive(Default)]
struct FlightMarks {
    t0: Option<Instant>,
    ended_at: Option<Instant>,
    just_started: bool,
    /// The vehicle was handed to PX4: the judge stops there.
    handed_over: bool,
    /// Why the flight ended before its duration (PX4 disarmed, a hand-over to PX4).
    early: Option<String>,
}

/// Ground stations' commands waiting for PX4's answer, and where the answers go.
struct Ground {
    out: ipc::Outbox<ChangeResult>,
    asked: std::collections::VecDeque<(u64, Request)>,
}

/// The answer to a ground station's vehicle command.
fn vehicle_answer(request_id: u64, accepted: bool, reason: &str) -> ChangeResult {
    ChangeResult {
        request_id,
        what: ChangeKind::Vehicle as u32,
        accepted: accepted as u32,
        reason: put_text(reason),
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::ClockMap;
    use px4_link::bridge::step_of;
    use std::time::{Duration, Instant};

    #[test]
    fn the_clock_map_follows_a_drifting_px4_clock_and_a_late_frame_shows_its_age() {
        // PX4's clock 0.5% slow against ours (PX4 SITL seen so), 100 Hz estimates delivered
        // 0.2-1 ms after they were made, for a minute; one frame 150 ms late.
        let mut c = ClockMap::default();
        let t0 = Instant::now();
        let mut worst: f64 = 0.0;
        for k in 0..6000u64 {
            let ours = k as f64 * 0.01;
            let px4_ns = (ours * 0.995 * 1e9) as u64 + 5_000_000_000;
            let delay = 0.0002 + 0.0008 * ((k * 7919 % 100) as f64 / 100.0);
            let late = if k == 4000 { 0.15 } else { 0.0 };
            let rx = ours + delay + late;
            let at = t0 + Duration::from_secs_f64(rx);
            let local = c.local_ns((rx * 1e9) as i128, px4_ns, at);
            let age = rx - local as f64 * 1e-9;
            if k == 4000 {
                assert!(age > 0.1, "a frame 150 ms late is seen old: {age}");
            } else if k > 10 {
                worst = worst.max(age);
            }
        }
        assert!(worst < 0.03, "ages stay small: worst {worst} s");
    }

    #[test]
    fn estimates_with_jitter_each_get_a_step_and_the_count_keeps_to_the_clock() {
        let dt = 10_000_000;
        // 100 Hz with ±3 ms of jitter, then a pair 0.4 ms apart (a burst: the second waits
        // for the next step), then the stream on time again [µs].
        let times_us = [
            0u64, 13_000, 17_000, 31_000, 39_000, 52_000, 60_000, 60_400, 70_000,
        ];
        let mut last = None;
        let mut ks = vec![];
        for t in times_us {
            if let Some(k) = step_of(t * 1000, dt, last) {
                ks.push(k);
                last = Some(k);
            }
        }
        assert_eq!(ks, vec![0, 1, 2, 3, 4, 5, 6, 7]);
        // A gap (estimates lost) jumps to the clock's step.
        assert_eq!(step_of(120_000_000, dt, Some(7)), Some(12));
    }
}
