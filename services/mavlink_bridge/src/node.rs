//! The `mavlink_bridge` process: the plant side of a deployment that flies a real PX4. A
//! receiving thread cuts the link's bytes into checked frames ([`crate::frame`]) and hands the
//! decoded messages over a bounded channel (full: dropped and counted, never blocking the
//! link); the loop waits on the inner loop's `rate_thrust_sp` (iceoryx2 event, so a setpoint
//! leaves for PX4 as soon as it is published), takes the link's messages, and runs the
//! [`Bridge`]: PX4's estimate out as `state` (while flying) and `monitor`, setpoints out as
//! SET_ATTITUDE_TARGET, `link_status` at 10 Hz and on every change, `health` as every
//! process. The judge of the in-process flight scores the flight from PX4's estimate.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flight::judge::{FlightOutcome, Judge, Percentiles, Segment};
use ipc::convert::state_to_msg;
use ipc::Received;
use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, SigningConfig, SigningData};
use nalgebra::Vector3;
use runtime::convert::segment_of;
use runtime::deployment::Deployment;
use runtime::{Args, HealthReporter};
use shared_types::{
    put_text, ChangeKind, ChangeResult, LinkStatus, Process, RateThrustSetpoint, ReferenceSegment,
    ThrustVectorSetpoint, Topic, VehicleCommand, VehicleCommandKind, VehicleState,
};

use crate::bridge::{Bridge, Event, Phase, Request};
use crate::frame::{self, Counters, Parser};
use crate::transport::{self, Got, Tx};

/// The longest the loop sleeps (waiting for a setpoint or a frame) before it looks at the
/// clock: the idle stream and the link timeout need no finer grain.
const POLL: Duration = Duration::from_millis(2);
/// Messages from the link waiting for the loop; beyond, dropped and counted.
const CHANNEL: usize = 1024;
/// After the flight: how long the bridge waits for PX4's answer to the end command.
const END_GRACE: Duration = Duration::from_secs(3);

pub(crate) struct Incoming {
    pub at: Instant,
    pub system_id: u8,
    pub component_id: u8,
    pub version: MavlinkVersion,
    pub msg: MavMessage,
}

/// What the receiving thread counted, shared with the loop.
#[derive(Default)]
pub(crate) struct Shared {
    pub counters: Mutex<Counters>,
    pub undecodable: AtomicU64,
    pub dropped: AtomicU64,
}

pub(crate) fn signing(d: &Deployment, outgoing: bool) -> Result<Option<SigningData>> {
    let Some(m) = &d.mavlink else { return Ok(None) };
    let Some(path) = &m.signing_key else {
        return Ok(None);
    };
    let key = frame::read_key(path)?;
    Ok(Some(SigningData::from_config(SigningConfig::new(
        key,
        m.signing_link_id,
        outgoing,
        false,
    ))))
}

/// An eventfd the receiving thread signals after it handed messages over: the loop sleeps on it
/// and on the setpoint topic's wake-up at once, so a frame is taken the moment it arrives.
pub(crate) struct Doorbell(i32);

impl Doorbell {
    pub fn new() -> Result<Self> {
        // SAFETY: eventfd has no memory arguments; the descriptor is owned here.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            anyhow::bail!("eventfd: {}", std::io::Error::last_os_error());
        }
        Ok(Self(fd))
    }
    fn ring(&self) {
        let one: u64 = 1;
        // SAFETY: writes 8 bytes from a live u64 to our own descriptor.
        unsafe {
            libc::write(self.0, (&one as *const u64).cast(), 8);
        }
    }
    fn clear(&self) {
        let mut v: u64 = 0;
        // SAFETY: reads 8 bytes into a live u64 from our own non-blocking descriptor.
        unsafe {
            libc::read(self.0, (&mut v as *mut u64).cast(), 8);
        }
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        // SAFETY: closes our own descriptor once.
        unsafe {
            libc::close(self.0);
        }
    }
}

pub(crate) fn spawn_receiver(
    mut rx: transport::Rx,
    parser_signing: Option<SigningData>,
    stop: Arc<AtomicBool>,
    shared: Arc<Shared>,
    bell: Arc<Doorbell>,
) -> Result<(Receiver<Incoming>, std::thread::JoinHandle<()>)> {
    let (tx, rxc) = sync_channel::<Incoming>(CHANNEL);
    let h = std::thread::Builder::new()
        .name("mavlink-rx".into())
        .spawn(move || {
            let mut parser = Parser::new(parser_signing);
            let mut buf = vec![0u8; 64 * 1024];
            while !stop.load(Ordering::Relaxed) {
                let got = match rx.read(&mut buf) {
                    Ok(g) => g,
                    Err(e) => {
                        tracing::warn!("link read: {e}");
                        std::thread::sleep(Duration::from_millis(100));
                        continue;
                    }
                };
                let (n, from) = match got {
                    Got::Stream(n) => (n, None),
                    Got::Datagram(n, from) => (n, Some(from)),
                    Got::Nothing => continue,
                };
                let at = Instant::now();
                let mut handed = false;
                let before = parser.counters.frames_ok;
                // In pieces the parser's buffer holds (a stream read after a stall can be
                // larger than it).
                for piece in buf[..n].chunks(frame::PUSH_MAX) {
                    parser.push(piece);
                    while let Some(f) = parser.next_frame() {
                        match f.decode() {
                            Ok(msg) => {
                                let item = Incoming {
                                    at,
                                    system_id: f.system_id,
                                    component_id: f.component_id,
                                    version: f.version,
                                    msg,
                                };
                                match tx.try_send(item) {
                                    Ok(()) => handed = true,
                                    Err(TrySendError::Full(_)) => {
                                        shared.dropped.fetch_add(1, Ordering::Relaxed);
                                    }
                                    Err(TrySendError::Disconnected(_)) => return,
                                }
                            }
                            Err(_) => {
                                shared.undecodable.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                }
                if handed {
                    bell.ring();
                }
                if let Some(from) = from {
                    parser.end_datagram();
                    if parser.counters.frames_ok > before {
                        rx.heard_from(from);
                    }
                }
                *shared.counters.lock().unwrap_or_else(|e| e.into_inner()) = parser.counters;
            }
        })
        .context("starting the receiving thread")?;
    Ok((rxc, h))
}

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
    // Inputs first (their producers started before this, the plant side, and wait for it),
    // then the outputs and their consumers.
    let mut rate_in = bus.inbox::<RateThrustSetpoint>(Topic::RateThrustSp)?;
    let mut sp_in = bus.inbox::<ThrustVectorSetpoint>(Topic::ThrustVectorSp)?;
    let mut ref_in = bus.inbox::<ReferenceSegment>(Topic::Reference)?.unordered();
    // A ground station's commands (through the ground link, when the deployment runs it),
    // answered on change_result once PX4 acknowledged them.
    let mut command_in = if d.processes.contains(&Process::GroundLink) {
        Some(
            bus.inbox::<VehicleCommand>(Topic::VehicleCommand)?
                .unordered(),
        )
    } else {
        None
    };
    let mut ground = Ground {
        out: bus.outbox::<ChangeResult>(Topic::ChangeResult)?,
        asked: std::collections::VecDeque::new(),
    };
    let mut state_out = bus.outbox::<VehicleState>(Topic::State)?;
    let mut monitor_out = bus.outbox::<VehicleState>(Topic::Monitor)?;
    let mut link_out = bus.outbox::<LinkStatus>(Topic::LinkStatus)?;
    runtime::await_consumers(d, &mut state_out)?;
    let mut health = HealthReporter::new(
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
    let mut bridge = Bridge::new(cfg.clone(), hover_n, Duration::from_secs_f64(sc.duration_s))
        .with_inner_loop_hz(sc.rates.attitude_hz as f64);
    if cfg.auto_offboard {
        tracing::info!(
            "offboard is asked for once the setpoint stream has run 1 s{}",
            if cfg.auto_arm { ", then arming" } else { "" }
        );
    }
    let t0 = Instant::now();
    let dt_ns = 1_000_000_000 / sc.rates.plant_hz as u64;
    let mut raw = MAVLinkV2MessageRaw::new();
    let mut seq: u8 = 0;
    let mut send_errors: u64 = 0;
    let mut send = |m: &MavMessage, tx: &Tx| -> Result<bool> {
        let header = MavHeader {
            system_id: cfg.system_id as u32,
            component_id: cfg.component_id,
            sequence: seq,
        };
        seq = seq.wrapping_add(1);
        let bytes = frame::encode(&mut raw, header, m, tx_signing.as_ref());
        // A link error (no route, a full buffer) loses this frame and is counted; it never
        // ends the process (the link-loss rule covers a link that stays broken).
        match tx.send(bytes) {
            Ok(sent) => Ok(sent),
            Err(e) => {
                send_errors += 1;
                if send_errors.is_power_of_two() {
                    tracing::warn!("link send: {e} ({send_errors} so far)");
                }
                Ok(false)
            }
        }
    };
    let mut events: Vec<Event> = Vec::with_capacity(64);
    let mut clock = ClockMap::default();
    let mut judge: Option<Judge> = None;
    let mut flight = FlightMarks::default();
    let mut last_k: Option<u64> = None;
    let mut last_ts: u64 = 0;
    let mut last_monitor: Option<Instant> = None;
    let mut thrust = hover_n;
    let mut omega_d = Vector3::zeros();
    let mut last_status: Option<Instant> = None;
    let mut status_seq = 0u64;
    let mut last_shape = (false, Phase::WaitPx4, false);
    // Latency: PX4's estimate received → the setpoint computed from it leaves the socket,
    // and the bridge's own part (rate_thrust_sp received → sent) [µs].
    let mut est_rx: Vec<(u64, Instant)> = vec![(u64::MAX, t0); 256];
    let mut e2e: Vec<f64> = Vec::with_capacity(1 << 20);
    let mut own: Vec<f64> = Vec::with_capacity(1 << 20);
    let mut completed = true;
    let mut stale: u64 = 0;
    let mut judged_lost = false;

    loop {
        if ipc::stop_requested() {
            completed = false;
            break;
        }
        // 1. A setpoint from the inner loop: straight to PX4.
        let woken = rate_in.wait_next_or(POLL, bell.0)?;
        bell.clear();
        if let Received::Message(sp) = woken {
            let got = Instant::now();
            let now = got - t0;
            if let Some(m) = bridge.on_setpoint(now, &sp, &mut events) {
                if send(&m, &tx)? {
                    let sent = Instant::now();
                    if own.len() < own.capacity() {
                        own.push((sent - got).as_secs_f64() * 1e6);
                    }
                    let (k, at) = est_rx[(sp.seq % 256) as usize];
                    if k == sp.seq && e2e.len() < e2e.capacity() {
                        e2e.push((sent - at).as_secs_f64() * 1e6);
                    }
                }
                thrust = sp.thrust_n;
                omega_d = Vector3::from(sp.rates_frd_rad_s);
                if let Some(j) = judge.as_mut() {
                    j.record_command(sp.seq, thrust, &omega_d);
                }
            }
        }
        // 2. The link.
        while let Ok(inc) = incoming.try_recv() {
            let now = inc.at.saturating_duration_since(t0);
            bridge.on_message(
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
                        let rx_ns = inc.at.saturating_duration_since(t0).as_nanos() as i128;
                        let local = clock.local_ns(rx_ns, px4_time_ns, inc.at);
                        // Older than the estimate timeout when it arrived (PX4's clock mapped
                        // onto ours): not passed on.
                        let now_ns = t0.elapsed().as_nanos() as i128;
                        if (now_ns - local) as f64 * 1e-9 > cfg.estimate_timeout_s {
                            stale += 1;
                            continue;
                        }
                        if last_monitor.is_none_or(|t| {
                            inc.at.saturating_duration_since(t) >= Duration::from_millis(20)
                        }) {
                            last_monitor = Some(inc.at);
                            let ts = local.max(0) as u64;
                            monitor_out.send(state_to_msg(&state, ts, ts / dt_ns))?;
                        }
                        let Some(ft0) = flight.t0 else { continue };
                        if bridge.phase != Phase::Flying {
                            continue;
                        }
                        let start_ns = ft0.saturating_duration_since(t0).as_nanos() as i128;
                        let t_ns = (local - start_ns).max(0) as u64;
                        let Some(k) = step_of(t_ns, dt_ns, last_k) else {
                            continue; // two estimates in one step: the first one stands
                        };
                        let ts = t_ns.max(last_ts + 1);
                        last_k = Some(k);
                        last_ts = ts;
                        est_rx[(k % 256) as usize] = (k, inc.at);
                        state_out.send(state_to_msg(&state, ts, k))?;
                        health.stats.tick_sample(ts);
                        // The judge starts with the reference position_control starts with: the
                        // trajectory flown to from where the vehicle is.
                        let j = judge.get_or_insert_with(|| {
                            let mut j = Judge::new(sc, None, state.p);
                            j.set_reference(Segment::take_off(sc.trajectory, 0.0, &state.p));
                            j
                        });
                        while let Some(r) = ref_in.try_next()? {
                            if let Some(s) = segment_of(&r) {
                                j.set_reference(s);
                            }
                        }
                        if let Some(s) = sp_in.latest()? {
                            j.set_mass_estimate(s.mass_estimate_kg);
                        }
                        if !judged_lost
                            && !flight.handed_over
                            && !j.step(k, &state.p, thrust, &omega_d)
                        {
                            judged_lost = true;
                            tracing::warn!(
                                "the judge scores the flight lost at t = {:.2} s (error beyond {} m or a crash); PX4 keeps flying",
                                t_ns as f64 * 1e-9,
                                flight::judge::DIVERGED_M
                            );
                        }
                    }
                    other => handle(other, &mut send, &tx, &mut health, &mut flight, &mut ground)?,
                }
            }
        }
        // 3. A ground station's commands.
        if let Some(inbox) = command_in.as_mut() {
            while let Some(c) = inbox.try_next()? {
                let request = VehicleCommandKind::from_index(c.command).map(Request::from);
                let refusal = match (request, bridge.px4.is_some(), bridge.link_up) {
                    (None, _, _) => Some(format!("unknown vehicle command {}", c.command)),
                    (_, false, _) => Some("no PX4 heard yet".to_string()),
                    (_, _, false) => Some("the link to PX4 is lost".to_string()),
                    (Some(r), true, true) => {
                        tracing::info!("a ground station asks for {r}");
                        bridge.request(r);
                        ground.asked.push_back((c.request_id, r));
                        None
                    }
                };
                if let Some(reason) = refusal {
                    ground
                        .out
                        .send(vehicle_answer(c.request_id, false, &reason))?;
                }
            }
        }
        // 4. Time.
        let now = Instant::now();
        bridge.tick(now - t0, &mut events);
        for e in events.drain(..) {
            handle(e, &mut send, &tx, &mut health, &mut flight, &mut ground)?;
        }
        if flight.just_started {
            // What position_control published before the flight (its initial reference) is
            // not what it flies: it starts from where PX4 is, on the first state.
            flight.just_started = false;
            while ref_in.try_next()?.is_some() {}
        }
        // 5. Reports.
        let counters = *shared.counters.lock().unwrap_or_else(|e| e.into_inner());
        let shape = (
            bridge.link_up,
            bridge.phase,
            bridge.estimate_stale(now - t0),
        );
        if shape != last_shape
            || last_status
                .is_none_or(|t| now.saturating_duration_since(t) >= Duration::from_millis(100))
        {
            last_shape = shape;
            last_status = Some(now);
            status_seq += 1;
            link_out.send(link_status(
                &bridge,
                &counters,
                &shared,
                now - t0,
                status_seq,
            ))?;
        }
        health.rejected = counters.bad_crc
            + counters.unsigned
            + bridge.counters.foreign
            + bridge.counters.undecodable
            + bridge.counters.setpoints_refused
            + shared.undecodable.load(Ordering::Relaxed);
        health.input_age_us[0] = bridge
            .last_estimate
            .map_or(0.0, |t| (now - t0).saturating_sub(t).as_secs_f64() * 1e6);
        health.input_age_us[1] = rate_in.age().map_or(0.0, |a| a.as_secs_f64() * 1e6);
        health.maybe_publish()?;
        if let Some(e) = flight.ended_at {
            if !bridge.busy() || now.saturating_duration_since(e) > END_GRACE {
                break;
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = rx_thread.join();
    health.publish_final()?;
    let wall = t0.elapsed().as_secs_f64();
    let flown = flight.t0.map_or(0.0, |t| t.elapsed().as_secs_f64());
    if stale > 0 {
        tracing::warn!(
            "{stale} estimates arrived older than {} s and were not passed on",
            cfg.estimate_timeout_s
        );
    }
    tracing::info!(
        "{} setpoints sent, {} not due (the stream keeps to setpoint_hz), {} flown blind (never sent); hover thrust {:.3} ({}); frames: {:?}",
        bridge.counters.setpoints_sent,
        bridge.counters.setpoints_not_due,
        bridge.counters.setpoints_blind,
        bridge.hover,
        if cfg.estimate_hover_thrust {
            "estimated in flight"
        } else {
            "configured"
        },
        *shared.counters.lock().unwrap_or_else(|e| e.into_inner())
    );
    let e2e = Percentiles::of(&mut e2e);
    if let Some(e2) = e2e {
        tracing::info!(
            "PX4 estimate in → SET_ATTITUDE_TARGET out: p50 {:.0} µs, p99 {:.0} µs; the bridge's own part (rate_thrust_sp → socket): {:?}",
            e2.p50,
            e2.p99,
            Percentiles::of(&mut own).map(|p| (p.p50, p.p99))
        );
    }
    if let (Some(path), Some(j)) = (&args.result, judge) {
        let (result, _) = j.finish();
        let outcome = FlightOutcome {
            result,
            completed: completed && flight.t0.is_some(),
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

/// The plant step of an estimate at flight time `t_ns` (steps of `dt_ns`, one per estimate
/// at the estimate rate): the nearest step, or the step after the last one if that is at most
/// ¾ of a step ahead of the estimate's time — so estimates arriving with jitter around a
/// step's edge each get a step of their own and the step count keeps to the clock; `None`
/// for a second estimate within one step.
pub fn step_of(t_ns: u64, dt_ns: u64, last: Option<u64>) -> Option<u64> {
    let nearest = (t_ns + dt_ns / 2) / dt_ns;
    match last {
        None => Some(nearest),
        Some(l) if nearest > l => Some(nearest),
        Some(l) if (l + 1) * dt_ns <= t_ns + 3 * dt_ns / 4 => Some(l + 1),
        Some(_) => None,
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
}

/// Ground stations' commands waiting for PX4's answer, and where the answers go.
struct Ground {
    out: ipc::Outbox<ChangeResult>,
    asked: std::collections::VecDeque<(u64, Request)>,
}

/// One event of the bridge: sent, logged, marked, and PX4's answer (or the bridge's giving
/// up) to a ground station's command sent back to it on change_result — to the oldest asked
/// request of the same kind.
fn handle(
    e: Event,
    send: &mut impl FnMut(&MavMessage, &Tx) -> Result<bool>,
    tx: &Tx,
    health: &mut HealthReporter,
    flight: &mut FlightMarks,
    ground: &mut Ground,
) -> Result<()> {
    let answered = match &e {
        Event::Accepted(r) => Some((*r, true, "")),
        Event::Refused { request, reason } => Some((*request, false, reason.as_str())),
        _ => None,
    };
    if let Some((r, ok, reason)) = answered {
        if let Some(i) = ground.asked.iter().position(|(_, q)| *q == r) {
            if let Some((id, _)) = ground.asked.remove(i) {
                ground.out.send(vehicle_answer(id, ok, reason))?;
            }
        }
    }
    match e {
        Event::Send(m) => {
            send(&m, tx)?;
        }
        Event::FlightStarted => {
            // Flying again after a hand-over keeps the first flight's clock: the chain's
            // steps run on.
            flight.t0.get_or_insert_with(Instant::now);
            flight.just_started = true;
            tracing::info!("armed and offboard: the flight starts; PX4's estimate is the state");
        }
        Event::HandedOver(why) => {
            // The judge scores the law's flight only: what PX4 flies from here is not it.
            flight.handed_over = true;
            tracing::warn!("{why}");
            health.last_refusal = put_text(&why);
            health.publish()?;
        }
        Event::FlightEnded => {
            flight.ended_at = Some(Instant::now());
            tracing::info!("the flight is over");
        }
        Event::Info(s) => tracing::info!("{s}"),
        Event::Warn(s) => tracing::warn!("{s}"),
        Event::Accepted(r) => tracing::info!("PX4 accepted {r}"),
        Event::Refused { reason, .. } => {
            tracing::warn!("{reason}");
            health.changes_refused += 1;
            health.last_refusal = put_text(&reason);
        }
        Event::Estimate { .. } => {}
    }
    Ok(())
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

pub(crate) fn link_status(
    b: &Bridge,
    c: &Counters,
    shared: &Shared,
    now: Duration,
    seq: u64,
) -> LinkStatus {
    let px4 = b.px4;
    LinkStatus {
        timestamp_ns: now.as_nanos() as u64,
        seq,
        px4_system_id: px4.map_or(0, |p| p.system_id as u32),
        px4_component_id: px4.map_or(0, |p| p.component_id as u32),
        link_up: b.link_up as u32,
        armed: px4.is_some_and(|p| p.armed) as u32,
        custom_mode: px4.map_or(0, |p| p.custom_mode),
        phase: b.phase as u32,
        mavlink_version: px4.map_or(0, |p| match p.version {
            MavlinkVersion::V1 => 1,
            MavlinkVersion::V2 => 2,
        }),
        _pad: 0,
        estimate_age_s: b
            .last_estimate
            .map_or(-1.0, |t| now.saturating_sub(t).as_secs_f64()),
        setpoints_sent: b.counters.setpoints_sent,
        setpoint_rate_hz: b.setpoint_rate_hz,
        hover_thrust: b.hover,
        frames_ok: c.frames_ok,
        frames_bad_crc: c.bad_crc,
        frames_unknown_id: c.unknown_id,
        frames_foreign: b.counters.foreign,
        frames_unsigned: c.unsigned,
        frames_undecodable: shared.undecodable.load(Ordering::Relaxed) + b.counters.undecodable,
        bytes_skipped: c.bytes_skipped,
        frames_dropped: shared.dropped.load(Ordering::Relaxed),
        commands_refused: b.counters.commands_refused,
        last_refusal: put_text(&b.last_refusal),
    }
}

#[cfg(test)]
mod tests {
    use super::{step_of, ClockMap};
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
