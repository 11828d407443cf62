//! `ground_link`: the one network-facing process of a deployment. It watches the flight on
//! the stack's shared-memory topics like a monitor (nothing on the control chain waits for
//! it) and speaks Zenoh 1.x to ground stations, under `quadstack/<vehicle_id>/`:
//!
//! | key | kind | body |
//! |---|---|---|
//! | `telemetry/state` | published at `telemetry_hz` | position, velocity, attitude, rates |
//! | `telemetry/tracking` | published at `telemetry_hz` | the reference at the state's time and the error |
//! | `telemetry/health` | published at 1 Hz | each process's health |
//! | `telemetry/control` | published on change and at 1 Hz | active law, its gains, version |
//! | `gains/<LAW>` | queryable | that law's gains and the version |
//! | `gains/<LAW>/set` | queryable | `{"kp": 6.0, ...}` → `{"ok": true, "applied": {...}, "version": N, "margins": {...}}` |
//! | `gains/<LAW>/check` | queryable | the same body, nothing applied → `{"ok": true, "would_apply": {...}, "margins": {...}}` or the refusal |
//! | `gains/<LAW>/applied` | published after each applied set | the law's gains after it |
//! | `control/law` | queryable | `{"law": "SM"}` |
//! | `setpoint/trajectory` | queryable | `{"kind": "circular", ...}`, `{"kind": "hold"}`, `{"kind": "land"}` |
//! | `control/vehicle` | queryable | `{"command": "arm"}` (disarm, offboard, land, hold): PX4, through the MAVLink bridge; answered once PX4 acknowledged it |
//!
//! A request is validated here first ([`requests`]: the load-time rules) and refused with the
//! reason, nothing sent; otherwise it goes to position_control as a live change, and the
//! reply is sent when position_control's `change_result` for it arrives — after it was
//! applied at a loop boundary, not when it was received. Telemetry is best-effort with
//! congestion control Drop and priority DataLow (a slow subscriber never stalls this
//! process, and this process is never on the control chain anyway); a reply carries the QoS
//! of its query, and `gcs` queries reliably (congestion control Block), express, at priority
//! InteractiveHigh, above telemetry; `gains/<LAW>/applied` is published the same way. Zenoh runs its network on its
//! own tokio runtime; this process's one thread reads the stack, answers queries from the
//! queryables' channels and publishes, never blocking on a client.

pub mod client;
pub mod keys;
pub mod requests;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use flight::changes::ChangeWhat;
use ipc::{Inbox, Outbox};
use position_control::gains::GainSet;
use position_control::LawKind;
use runtime::convert::{law_index, law_of, request_of, Request};
use runtime::deployment::{Deployment, Encoding, Geofence, GroundLink};
use serde_json::{json, Value};
use shared_types::{
    text, ChangeResult, GainsRequest, Health, LawRequest, Process, ReferenceSegment, Topic,
    TrajectoryRequest, VehicleState,
};
use zenoh::bytes::Encoding as ZEncoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::Wait;

/// How long a request waits for position_control's answer before it is answered with a
/// timeout.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);
/// How long after a request's deadline (sent now + [`ANSWER_TIMEOUT`]) its answer is still
/// waited for before the operator is told "not answered in time": position_control checks
/// the deadline before it applies a change, so an answer still on its way when the deadline
/// passes says what happened; past this grace, nothing was applied (it never will be).
pub const ANSWER_GRACE: Duration = Duration::from_millis(500);
/// Request ids of the ground link start here (the supervisor's scripted changes count from 1).
pub const REQUEST_ID_BASE: u64 = 1 << 40;

/// Set Zenoh configuration entries (`path`, value); each value is written as JSON, so strings
/// and paths are quoted and arrays are arrays.
pub fn configure(c: &mut zenoh::Config, entries: &[(&str, Value)]) -> Result<()> {
    for (k, v) in entries {
        // The value is not in the message: it may be a password.
        c.insert_json5(k, &v.to_string())
            .map_err(|e| anyhow!("zenoh config {k}: {e}"))?;
    }
    Ok(())
}

/// The Zenoh configuration of the ground link: a peer listening on the deployment's
/// endpoint, multicast scouting off, connecting to the deployment's routers if any (a
/// fleet); ground stations connect to it or to a router.
pub fn zenoh_config(g: &GroundLink) -> Result<zenoh::Config> {
    let mut c = match &g.zenoh_config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| anyhow!("zenoh configuration {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    if let Some((cert, key)) = &g.tls {
        configure(
            &mut c,
            &[
                ("transport/link/tls/listen_certificate", json!(cert)),
                ("transport/link/tls/listen_private_key", json!(key)),
            ],
        )?;
    }
    if let Some(d) = &g.usrpwd_dictionary {
        configure(
            &mut c,
            &[("transport/auth/usrpwd/dictionary_file", json!(d))],
        )?;
    }
    configure(
        &mut c,
        &[
            ("mode", json!("peer")),
            ("scouting/multicast/enabled", json!(false)),
            ("listen/endpoints", json!([g.listen])),
            ("connect/endpoints", json!(g.connect)),
            (
                "connect/retry",
                json!({"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}),
            ),
        ],
    )?;
    Ok(c)
}

pub use keys::key;

/// A request sent to position_control, waiting for its answer.
struct Pending {
    query: Query,
    what: Kind,
    deadline: Instant,
    /// The margins of the gains asked for, computed while position_control applies them.
    margins: Option<Value>,
}

#[derive(Clone, Copy)]
enum Kind {
    Gains(LawKind),
    /// The law asked for: it is active from position_control's next loop step on (the
    /// answer comes at the step that hands over).
    Law(LawKind),
    Trajectory,
    /// A command for PX4, answered by the MAVLink bridge.
    Vehicle(shared_types::VehicleCommandKind),
}

/// What the ground link knows of position_control's configuration.
struct Control {
    gains: GainSet,
    active: LawKind,
    version: u64,
    /// The rule book position_control checks changes by (flight::rules), for the pre-check.
    rules: flight::rules::LoopModel,
}

impl Control {
    /// Learn what position_control answered: its version and active law, and all the gains
    /// of the law the answer concerns (whoever asked: a scripted change too).
    fn learn(&mut self, r: &ChangeResult) {
        self.version = r.version;
        if let Some(l) = law_of(r.law) {
            self.active = l;
        }
        let Some(l) = law_of(r.gains_law) else {
            return;
        };
        let mut t = toml::Table::new();
        for g in &r.gains[..(r.count as usize).min(r.gains.len())] {
            t.insert(text(&g.name), toml::Value::Float(g.value));
        }
        if t.is_empty() {
            return;
        }
        let mut root = toml::Table::new();
        root.insert(l.name().into(), toml::Value::Table(t));
        match self.gains.with_tables(&root) {
            Ok(g) => self.gains = g,
            Err(e) => tracing::warn!("position_control's gains of {l}: {e}"),
        }
    }
}

impl Control {
    fn json(&self) -> Value {
        json!({
            "law": self.active.name(),
            "gains": gains_json(&self.gains, self.active),
            "version": self.version,
        })
    }
}

/// A law's closed-loop margins in the deployment's loop (`flight::rules::LoopModel::margins`):
/// per axis the gain margins up and down (null: none within 100×), the phase margin [deg]
/// (null: none to 180°) and the rightmost pole [1/s]; with a warning when a margin is within
/// 25% (gain) or 10° (phase) of the rule book's.
fn margins_json(rules: &flight::rules::LoopModel, g: &position_control::LawGains) -> Value {
    let axis = |a: &flight::margins::AxisMargins| {
        json!({
            "gain_up": a.gain_up,
            "gain_down": a.gain_down,
            "phase_deg": a.phase_deg,
            "pole_per_s": [a.pole.re, a.pole.im],
        })
    };
    match rules.margins(g) {
        Ok(m) => {
            let s = rules.spec;
            let near = rules.near(g, &m);
            json!({
                "xy": axis(&m.xy),
                "z": axis(&m.z),
                "xy_saturated_phase_deg": m.xy_saturated.phase_deg,
                "stated": {"gain": s.gain, "phase_deg": s.phase_deg, "saturated_phase_deg": s.saturated_phase_deg},
                "warning": near,
            })
        }
        Err(e) => json!({"error": e}),
    }
}

fn gains_json(g: &GainSet, law: LawKind) -> Value {
    Value::Object(
        g.get(law)
            .named()
            .into_iter()
            .map(|(k, v)| (k, json!(v)))
            .collect(),
    )
}

fn state_json(s: &VehicleState) -> Value {
    json!({
        "t_s": s.timestamp_ns as f64 * 1e-9,
        "seq": s.seq,
        "position_ned_m": s.p_ned_m,
        "velocity_ned_m_s": s.v_ned_m_s,
        "attitude_wxyz": s.q_wxyz,
        "rates_frd_rad_s": s.w_frd_rad_s,
    })
}

/// This process's CPU time so far (user + system) [s], from /proc/self/stat.
fn own_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) start after its ')'.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz.max(1.0))
}

fn health_json(h: &Health) -> Value {
    let mut v = health_fields(h);
    if h.process == Process::GroundLink as u32 {
        v["cpu_s"] = json!(own_cpu_s());
    }
    v
}

fn health_fields(h: &Health) -> Value {
    json!({
        "process": Process::from_index(h.process).map(|p| p.name()).unwrap_or("?"),
        "iterations": h.iterations,
        "failsafe": flight::failsafe::Mode::name_of(h.failsafe),
        "failsafe_changes": h.failsafe_changes,
        "period_p99_us": h.period_p99_us,
        "deadline_misses": h.deadline_misses,
        "rejected_inputs": h.rejected_inputs,
        "rss_kib": h.rss_kib,
        "changes_applied": h.changes_applied,
        "changes_refused": h.changes_refused,
        // The last refusal, or the MAVLink bridge's hand-over to PX4 and why.
        "last_refusal": shared_types::text(&h.last_refusal),
    })
}

fn error(e: impl std::fmt::Display) -> Vec<u8> {
    json!({"ok": false, "error": e.to_string()})
        .to_string()
        .into_bytes()
}

/// Requests answered and refused, for this process's health.
#[derive(Default)]
struct Counts {
    answered: u64,
    refused: u64,
    last_refusal: String,
}

/// Whether a position_control node of this instance is alive (its iceoryx2 node; a failed
/// look counts as alive: the request then goes out and is answered or times out).
fn position_control_alive(bus: &ipc::Bus) -> bool {
    ipc::Bus::live_nodes(bus.instance()).map_or(true, |nodes| {
        nodes
            .iter()
            .any(|(name, _)| name == Process::PositionControl.name())
    })
}

/// The process: run until stopped.
pub fn run(d: &Deployment, args: &runtime::Args) -> Result<()> {
    let g = &d.ground_link;
    let id = g.vehicle_id.clone();
    let bus = runtime::bus(args, Process::GroundLink)?;
    let mut health = runtime::HealthReporter::new(&bus, Process::GroundLink, d.mode, 1000.0)?;
    let session = zenoh::open(zenoh_config(g)?)
        .wait()
        .map_err(|e| anyhow!("opening the zenoh session on {}: {e}", g.listen))?;
    tracing::info!("vehicle `{id}` on {} (keys quadstack/{id}/...)", g.listen);
    let mut telemetry = Telemetry::open(&session, &id, d)?;
    let queryable =
        |suffix: &str| -> Result<Queryable<zenoh::handlers::FifoChannelHandler<Query>>> {
            session
                .declare_queryable(key(&id, suffix))
                .wait()
                .map_err(|e| anyhow!("zenoh queryable {suffix}: {e}"))
        };
    let q_gains = queryable(keys::GAINS_ALL)?;
    let q_control = queryable(keys::CONTROL_ALL)?;
    let q_setpoint = queryable(keys::SETPOINT_ALL)?;
    let mut requests = Requests::open(&bus, d)?;
    let mut health_in: Inbox<Health> = bus.inbox::<Health>(Topic::Health)?.unordered();
    let mut references: Inbox<ReferenceSegment> = bus.inbox(Topic::Reference)?;

    while !ipc::stop_requested() {
        let now = Instant::now();
        telemetry.take(&bus, &mut health_in, &mut references)?;
        requests.take_answers(
            &session,
            &id,
            &telemetry.pub_control,
            d.ground_link.encoding,
        )?;
        requests.expire(now);
        // New queries.
        for q in [&q_gains, &q_control, &q_setpoint] {
            while let Ok(Some(query)) = q.try_recv() {
                requests.take_query(query, &bus, &id, &g.geofence, now);
            }
        }
        telemetry.publish(now, &requests.control, d.ground_link.encoding);
        let counts = &requests.counts;
        health.stats.iterations += 1;
        health.changes_applied = counts.answered;
        health.changes_refused = counts.refused;
        health.last_refusal = shared_types::put_text(&counts.last_refusal);
        health.maybe_publish()?;
        std::thread::sleep(Duration::from_micros(500));
    }
    health.publish_final()?;
    Ok(())
}

/// The flight's own gains as position_control starts with them, over the defaults.
fn flight_gains(d: &Deployment) -> Result<GainSet> {
    let mut t = toml::Table::new();
    let own: toml::Table = d
        .scenario
        .law
        .named()
        .into_iter()
        .map(|(k, v)| (k, toml::Value::Float(v)))
        .collect();
    t.insert(d.scenario.law.kind().name().into(), toml::Value::Table(own));
    GainSet::defaults()
        .with_tables(&t)
        .map_err(|e| anyhow!("the flight's gains: {e}"))
}

/// The stack's side of the requests: change requests and vehicle commands out, their answers
/// in, the ones waiting, what position_control's configuration is.
struct Requests {
    gains_out: Outbox<GainsRequest>,
    law_out: Outbox<LawRequest>,
    traj_out: Outbox<TrajectoryRequest>,
    vehicle_out: Outbox<shared_types::VehicleCommand>,
    results: Inbox<ChangeResult>,
    control: Control,
    pending: BTreeMap<u64, Pending>,
    next_id: u64,
    counts: Counts,
}

impl Requests {
    fn open(bus: &ipc::Bus, d: &Deployment) -> Result<Self> {
        Ok(Self {
            gains_out: bus.outbox(Topic::Gains)?,
            law_out: bus.outbox(Topic::Law)?,
            traj_out: bus.outbox(Topic::Trajectory)?,
            vehicle_out: bus.outbox(Topic::VehicleCommand)?,
            results: bus.inbox(Topic::ChangeResult)?,
            control: Control {
                gains: flight_gains(d)?,
                active: d.scenario.law.kind(),
                version: 0,
                rules: flight::rules::LoopModel::of(&d.scenario),
            },
            pending: BTreeMap::new(),
            next_id: REQUEST_ID_BASE,
            counts: Counts::default(),
        })
    }

    /// The answers (position_control's, the MAVLink bridge's): each to its query, an applied
    /// gain change also on its `gains/applied` key, the configuration republished.
    fn take_answers(
        &mut self,
        session: &zenoh::Session,
        id: &str,
        pub_control: &zenoh::pubsub::Publisher<'_>,
        encoding: Encoding,
    ) -> Result<()> {
        while let Some(r) = self.results.try_next()? {
            // position_control's answers carry its configuration; the MAVLink bridge's do not.
            if r.what != shared_types::ChangeKind::Vehicle as u32 {
                self.control.learn(&r);
            }
            let Some(p) = self.pending.remove(&r.request_id) else {
                continue;
            };
            let reply = answer(&mut self.control, &p, &r);
            if let Kind::Gains(l) = p.what {
                if r.accepted == 1 {
                    // As the replies: reliable, express, above telemetry.
                    let _ = session
                        .put(key(id, &keys::gains_applied(l.name())), reply.clone())
                        .encoding(ZEncoding::APPLICATION_JSON)
                        .congestion_control(CongestionControl::Block)
                        .priority(Priority::InteractiveHigh)
                        .express(true)
                        .wait();
                }
            }
            if r.accepted == 1 {
                self.counts.answered += 1;
            } else {
                self.counts.refused += 1;
                self.counts.last_refusal = text(&r.reason);
            }
            reply_to(&p.query, reply);
            publish_control(pub_control, &self.control, encoding);
        }
        Ok(())
    }

    /// Requests not answered in time: refused to their asker.
    fn expire(&mut self, now: Instant) {
        let late: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now >= p.deadline)
            .map(|(k, _)| *k)
            .collect();
        for k in late {
            if let Some(p) = self.pending.remove(&k) {
                self.counts.refused += 1;
                reply_to(
                    &p.query,
                    error(match p.what {
                        Kind::Vehicle(_) => {
                            "the MAVLink bridge did not answer in time (PX4 unanswered?)"
                        }
                        _ => "position_control did not answer in time; the request expired and will not be applied",
                    }),
                );
            }
        }
    }

    /// One query: answered at once, refused, or sent on (its answer then waits in `pending`).
    fn take_query(
        &mut self,
        query: Query,
        bus: &ipc::Bus,
        id: &str,
        fence: &Geofence,
        now: Instant,
    ) {
        let prefix = key(id, "");
        let suffix = query
            .key_expr()
            .as_str()
            .strip_prefix(&prefix)
            .unwrap_or("")
            .to_string();
        let body: Vec<u8> = query
            .payload()
            .map(|p| p.to_bytes().to_vec())
            .unwrap_or_default();
        match handle(&suffix, &body, &self.control, fence) {
            Ok(Handled::Reply(v)) => reply_to(&query, v.to_string().into_bytes()),
            // Only to a running position_control: a request sent while none is (a restart's
            // window) would stay in the topic's history and be applied by the next one, after
            // the operator was told it was not; and the flight recorder reads these topics
            // too, so a delivery alone does not say position_control heard it.
            Ok(Handled::Send(..)) if !position_control_alive(bus) => {
                self.counts.refused += 1;
                reply_to(&query, error("position_control is not running"));
            }
            Ok(Handled::Send(what, kind)) => self.send_change(query, &what, kind, now),
            Ok(Handled::Vehicle(c)) => self.send_vehicle(query, c, now),
            Err(e) => {
                self.counts.refused += 1;
                self.counts.last_refusal = e.clone();
                reply_to(&query, error(e));
            }
        }
    }

    /// A change to position_control, never applied after the time this link waits for its
    /// answer.
    fn send_change(&mut self, query: Query, what: &ChangeWhat, kind: Kind, now: Instant) {
        self.next_id += 1;
        let deadline_ns =
            shared_types::monotonic_ns().saturating_add(ANSWER_TIMEOUT.as_nanos() as u64);
        let sent = match request_of(what, self.next_id, 0, deadline_ns) {
            Request::Gains(m) => self.gains_out.send(*m),
            Request::Law(m) => self.law_out.send(m),
            Request::Trajectory(m) => self.traj_out.send(m),
        };
        match sent {
            Ok(n) if n >= 1 => {
                // Sent first: the margins of the gains it sets are computed while
                // position_control applies them, for the answer.
                let control = &self.control;
                let margins = match (what, kind) {
                    (ChangeWhat::Gains { values, .. }, Kind::Gains(l)) => control
                        .gains
                        .get(l)
                        .with_overrides(values)
                        .ok()
                        .map(|g| margins_json(&control.rules, &g)),
                    (_, Kind::Law(l)) => Some(margins_json(&control.rules, &control.gains.get(l))),
                    _ => None,
                };
                self.pending.insert(
                    self.next_id,
                    Pending {
                        query,
                        what: kind,
                        deadline: now + ANSWER_TIMEOUT + ANSWER_GRACE,
                        margins,
                    },
                );
            }
            Ok(_) => {
                self.counts.refused += 1;
                reply_to(&query, error("position_control is not listening"));
            }
            Err(e) => {
                self.counts.refused += 1;
                reply_to(&query, error(format!("sending the request: {e}")));
            }
        }
    }

    /// A command for PX4, through the MAVLink bridge.
    fn send_vehicle(&mut self, query: Query, c: shared_types::VehicleCommandKind, now: Instant) {
        self.next_id += 1;
        let m = shared_types::VehicleCommand {
            request_id: self.next_id,
            command: c as u32,
            ..Default::default()
        };
        match self.vehicle_out.send(m) {
            Ok(n) if n >= 1 => {
                self.pending.insert(
                    self.next_id,
                    Pending {
                        query,
                        what: Kind::Vehicle(c),
                        // PX4 may take three tries of 0.5 s to answer.
                        deadline: now + ANSWER_TIMEOUT + Duration::from_secs(2),
                        margins: None,
                    },
                );
            }
            Ok(_) => {
                self.counts.refused += 1;
                reply_to(
                    &query,
                    error("no MAVLink bridge is listening: this deployment flies no PX4"),
                );
            }
            Err(e) => {
                self.counts.refused += 1;
                reply_to(&query, error(format!("sending the command: {e}")));
            }
        }
    }
}

/// Telemetry out: the state and tracking at the telemetry rate, health and the configuration
/// at 1 Hz, from what the stack's topics say.
struct Telemetry {
    pub_state: zenoh::pubsub::Publisher<'static>,
    pub_tracking: zenoh::pubsub::Publisher<'static>,
    pub_health: zenoh::pubsub::Publisher<'static>,
    pub_control: zenoh::pubsub::Publisher<'static>,
    /// The plant's monitor topic, once the plant has created it.
    monitor: Option<Inbox<VehicleState>>,
    segment: flight::judge::Segment,
    healths: BTreeMap<u32, Health>,
    period: Duration,
    next_state: Instant,
    next_slow: Instant,
    last_state: Option<VehicleState>,
}

impl Telemetry {
    fn open(session: &zenoh::Session, id: &str, d: &Deployment) -> Result<Self> {
        let telemetry = |suffix: &str| {
            session
                .declare_publisher(key(id, suffix))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::DataLow)
                .wait()
                .map_err(|e| anyhow!("zenoh publisher {suffix}: {e}"))
        };
        let now = Instant::now();
        Ok(Self {
            pub_state: telemetry(keys::STATE)?,
            pub_tracking: telemetry(keys::TRACKING)?,
            pub_health: telemetry(keys::HEALTH)?,
            pub_control: telemetry(keys::CONTROL)?,
            monitor: None,
            segment: flight::judge::Segment::initial(&d.scenario),
            healths: BTreeMap::new(),
            period: Duration::from_secs_f64(1.0 / d.ground_link.telemetry_hz),
            next_state: now,
            next_slow: now,
            last_state: None,
        })
    }

    /// What the stack's topics say now: the flight's state, each process's health, the
    /// reference position_control flies.
    fn take(
        &mut self,
        bus: &ipc::Bus,
        health_in: &mut Inbox<Health>,
        references: &mut Inbox<ReferenceSegment>,
    ) -> Result<()> {
        if self.monitor.is_none() {
            self.monitor = bus.try_inbox(Topic::Monitor)?;
        }
        if let Some(m) = self.monitor.as_mut() {
            if let Some(s) = m.latest()? {
                self.last_state = Some(s);
            }
        }
        while let Some(h) = health_in.try_next()? {
            self.healths.insert(h.process, h);
        }
        while let Some(m) = references.try_next()? {
            if let Some(seg) = runtime::convert::segment_of(&m) {
                self.segment = seg;
            }
        }
        Ok(())
    }

    /// What is due: the state and tracking, and each second health and the configuration.
    fn publish(&mut self, now: Instant, control: &Control, encoding: Encoding) {
        if now >= self.next_state {
            self.next_state += self.period;
            if self.next_state < now {
                self.next_state = now + self.period;
            }
            if let Some(s) = &self.last_state {
                let tracking = runtime::convert::tracking(&self.segment, s);
                let e = tracking.error_ned_m;
                let json_tracking = || {
                    json!({
                        "t_s": s.timestamp_ns as f64 * 1e-9,
                        "reference_ned_m": tracking.reference_ned_m,
                        "reference_velocity_ned_m_s": tracking.reference_velocity_ned_m_s,
                        "error_ned_m": e,
                    })
                };
                put(&self.pub_tracking, encoding, &tracking, json_tracking);
                put(&self.pub_state, encoding, s, || state_json(s));
            }
        }
        if now >= self.next_slow {
            self.next_slow = now + Duration::from_secs(1);
            match encoding {
                Encoding::Json => {
                    let hs: Vec<Value> = self.healths.values().map(health_json).collect();
                    let _ = self
                        .pub_health
                        .put(Value::Array(hs).to_string())
                        .encoding(ZEncoding::APPLICATION_JSON)
                        .wait();
                }
                // One wire-codec `Health` sample per process.
                Encoding::Wire => {
                    for h in self.healths.values() {
                        put(&self.pub_health, Encoding::Wire, h, || Value::Null);
                    }
                }
            }
            publish_control(&self.pub_control, control, encoding);
        }
    }
}

enum Handled {
    Reply(Value),
    Send(ChangeWhat, Kind),
    Vehicle(shared_types::VehicleCommandKind),
}

/// One query: answered at once (a get, a refusal) or a change to send.
fn handle(suffix: &str, body: &[u8], c: &Control, fence: &Geofence) -> Result<Handled, String> {
    let parts: Vec<&str> = suffix.split('/').collect();
    match parts.as_slice() {
        ["gains", law] => {
            let l = requests::law(law)?;
            Ok(Handled::Reply(json!({
                "ok": true,
                "law": l.name(),
                "gains": gains_json(&c.gains, l),
                "version": c.version,
                "active": l == c.active,
            })))
        }
        ["gains", law, "set"] => {
            let l = requests::law(law)?;
            Ok(Handled::Send(
                requests::gains_set(l, &c.gains, &c.rules, body)?,
                Kind::Gains(l),
            ))
        }
        // `gcs gains set --dry-run`: the same rule book, nothing sent; the margins it would
        // fly with.
        ["gains", law, "check"] => {
            let l = requests::law(law)?;
            let ChangeWhat::Gains { values, .. } =
                requests::gains_set(l, &c.gains, &c.rules, body)?
            else {
                return Err("not a gains change".into());
            };
            let g = c
                .gains
                .get(l)
                .with_overrides(&values)
                .map_err(|e| e.within("gains").to_string())?;
            Ok(Handled::Reply(json!({
                "ok": true,
                "law": l.name(),
                "dry_run": true,
                "would_apply": Value::Object(g.named().into_iter().map(|(k, v)| (k, json!(v))).collect()),
                "margins": margins_json(&c.rules, &g),
            })))
        }
        ["control", "law"] => {
            let what = requests::law_set(&c.gains, &c.rules, body)?;
            let ChangeWhat::Law(l) = what else {
                return Err("not a law".into());
            };
            Ok(Handled::Send(what, Kind::Law(l)))
        }
        ["control", "vehicle"] => Ok(Handled::Vehicle(requests::vehicle_command(body)?)),
        ["setpoint", "trajectory"] => Ok(Handled::Send(
            requests::trajectory_set(body, fence)?,
            Kind::Trajectory,
        )),
        _ => Err(format!("unknown key `{suffix}`")),
    }
}

/// The reply to an answered request, and what it changes in the ground link's view.
/// (The view itself learnt from the answer already: [`Control::learn`].)
fn answer(c: &mut Control, p: &Pending, r: &ChangeResult) -> Vec<u8> {
    if r.accepted == shared_types::CHANGE_EXPIRED {
        return json!({"ok": false, "expired": true, "error": text(&r.reason)})
            .to_string()
            .into_bytes();
    }
    if r.accepted != shared_types::CHANGE_APPLIED {
        return error(text(&r.reason));
    }
    match p.what {
        Kind::Gains(l) | Kind::Law(l) => {
            if matches!(p.what, Kind::Law(_)) {
                c.active = l;
            }
            json!({
                "ok": true,
                "law": l.name(),
                "applied": gains_json(&c.gains, l),
                "version": r.version,
                "margins": p.margins.clone().unwrap_or_else(|| margins_json(&c.rules, &c.gains.get(l))),
            })
            .to_string()
            .into_bytes()
        }
        Kind::Trajectory => json!({"ok": true, "version": r.version})
            .to_string()
            .into_bytes(),
        Kind::Vehicle(c) => json!({"ok": true, "command": c.name()})
            .to_string()
            .into_bytes(),
    }
}

fn reply_to(q: &Query, body: Vec<u8>) {
    let k = q.key_expr().clone();
    if let Err(e) = q
        .reply(k, body)
        .encoding(ZEncoding::APPLICATION_JSON)
        .wait()
    {
        tracing::warn!("reply on {}: {e}", q.key_expr());
    }
}

fn publish_control(p: &zenoh::pubsub::Publisher<'_>, c: &Control, enc: Encoding) {
    let named = c.gains.get(c.active).named();
    let (gains, count) = runtime::convert::named(&named);
    let m = shared_types::ControlSummary {
        timestamp_ns: 0,
        version: c.version,
        law: law_index(c.active),
        count,
        gains,
    };
    put(p, enc, &m, || c.json());
}

/// Publish `msg` in the deployment's encoding: the wire codec (`application/octet-stream`)
/// or JSON (`application/json`, from `json`). Best-effort: a failure is the next sample's.
fn put<T: shared_types::wire::Wire>(
    p: &zenoh::pubsub::Publisher<'_>,
    enc: Encoding,
    msg: &T,
    json: impl FnOnce() -> Value,
) {
    let _ = match enc {
        Encoding::Json => p
            .put(json().to_string())
            .encoding(ZEncoding::APPLICATION_JSON)
            .wait(),
        Encoding::Wire => match shared_types::wire::encode(msg) {
            Ok(b) => p
                .put(b)
                .encoding(ZEncoding::APPLICATION_OCTET_STREAM)
                .wait(),
            Err(_) => Ok(()),
        },
    };
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_shipped_zenoh_configuration_loads() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/zenoh");
        let mut n = 0;
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            zenoh::Config::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
        assert!(n >= 1);
    }
}
