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
//! | `telemetry/thrust_setpoint` | published at `telemetry_hz` | position_control's thrust and its axis, yaw |
//! | `telemetry/rate_setpoint` | published at `telemetry_hz` | attitude_control's body rates and thrust |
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
pub mod web;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use flight::changes::ChangeWhat;
use ipc::{Inbox, Outbox};
use position_control::gains::{GainPatch, GainSet};
use position_control::LawKind;
use requests::Refusal;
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
/// How long a PX4 command (through the MAVLink bridge) waits for its answer: PX4 may take
/// three tries of 0.5 s to acknowledge one.
pub const VEHICLE_ANSWER_TIMEOUT: Duration = ANSWER_TIMEOUT.saturating_add(Duration::from_secs(2));
/// The longest a ground station waits for any answer of the ground link: past it, the
/// ground link has answered or given up (a change past its deadline is never applied).
pub const LONGEST_ANSWER: Duration = {
    let change = ANSWER_TIMEOUT.saturating_add(ANSWER_GRACE);
    if change.as_nanos() > VEHICLE_ANSWER_TIMEOUT.as_nanos() {
        change
    } else {
        VEHICLE_ANSWER_TIMEOUT
    }
};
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

mod link;
use link::{Requests, Telemetry};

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
        let mut patch = GainPatch::new(l);
        for g in &r.gains[..(r.count as usize).min(r.gains.len())] {
            if let Err(e) = patch.set(&text(&g.name), g.value) {
                tracing::warn!("position_control's gains of {l}: {e}");
                return;
            }
        }
        if patch.is_empty() {
            return;
        }
        match self.gains.get(l).patched(&patch) {
            Ok(g) => self.gains = self.gains.with(g),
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
        Err(e) => json!({"error": e.to_string()}),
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

/// Each gain's range (`position_control::gain_range`): `{"lo", "hi", "lo_open"}`, the
/// bounds outside which a change is refused before the margins are checked.
fn ranges_json(law: LawKind) -> Value {
    Value::Object(
        law.gain_names()
            .iter()
            .filter_map(|n| Some((n.to_string(), json!(position_control::gain_range(n)?))))
            .collect(),
    )
}

/// position_control's setpoint (`telemetry/thrust_setpoint`): the thrust T_d [N] along the
/// axis r3d (NED, unit; eqs. 44, 53, 54, 59), the yaw reference and the mass estimate.
pub fn thrust_json(t: &shared_types::ThrustVectorSetpoint) -> Value {
    json!({
        "t_s": t.timestamp_ns as f64 * 1e-9,
        "thrust_n": t.td_n,
        "thrust_axis_ned": t.r3d_ned,
        "yaw_rad": t.yaw_rad,
        "mass_estimate_kg": t.mass_estimate_kg,
    })
}

/// attitude_control's setpoint (`telemetry/rate_setpoint`): the body rates ω_d [rad/s] and
/// the thrust, in N and normalised.
pub fn rates_json(r: &shared_types::RateThrustSetpoint) -> Value {
    json!({
        "t_s": r.timestamp_ns as f64 * 1e-9,
        "rates_frd_rad_s": r.rates_frd_rad_s,
        "thrust_n": r.thrust_n,
        "thrust_normalised": r.thrust_normalised,
        "failsafe": flight::failsafe::Mode::name_of(r.failsafe),
    })
}

/// `telemetry/tracking`'s JSON form.
pub fn tracking_json(t: &shared_types::Tracking) -> Value {
    json!({
        "t_s": t.timestamp_ns as f64 * 1e-9,
        "reference_ned_m": t.reference_ned_m,
        "reference_velocity_ned_m_s": t.reference_velocity_ned_m_s,
        "error_ned_m": t.error_ned_m,
    })
}

/// `telemetry/state`'s JSON form.
pub fn state_json(s: &VehicleState) -> Value {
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

/// One process's health as `telemetry/health` carries it in JSON (without the ground link's
/// own CPU time, which only the ground link knows).
pub fn health_fields(h: &Health) -> Value {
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
    // The password dictionary and TLS files are this machine's: not needed to load, needed here.
    if let Some(m) = d
        .missing_secrets()
        .into_iter()
        .find(|m| m.starts_with("ground_link."))
    {
        return Err(anyhow!("{m}"));
    }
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

enum Handled {
    Reply(Value),
    Send(ChangeWhat, Kind),
    Vehicle(shared_types::VehicleCommandKind),
}

/// One query: answered at once (a get, a refusal) or a change to send.
fn handle(suffix: &str, body: &[u8], c: &Control, fence: &Geofence) -> Result<Handled, Refusal> {
    let parts: Vec<&str> = suffix.split('/').collect();
    match parts.as_slice() {
        ["gains", law] => {
            let l = requests::law(law)?;
            Ok(Handled::Reply(json!({
                "ok": true,
                "law": l.name(),
                "gains": gains_json(&c.gains, l),
                "ranges": ranges_json(l),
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
            let (_, g) = requests::gains_check(l, &c.gains, &c.rules, body)?;
            Ok(Handled::Reply(json!({
                "ok": true,
                "law": l.name(),
                "dry_run": true,
                "would_apply": Value::Object(g.named().into_iter().map(|(k, v)| (k, json!(v))).collect()),
                "margins": margins_json(&c.rules, &g),
            })))
        }
        ["control", "law"] => {
            let l = requests::law_set(&c.gains, &c.rules, body)?;
            Ok(Handled::Send(ChangeWhat::Law(l), Kind::Law(l)))
        }
        ["control", "vehicle"] => Ok(Handled::Vehicle(requests::vehicle_command(body)?)),
        ["setpoint", "trajectory"] => Ok(Handled::Send(
            requests::trajectory_set(body, fence)?,
            Kind::Trajectory,
        )),
        _ => Err(Refusal::UnknownRequest(suffix.to_string())),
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

fn publish_control(
    p: &zenoh::pubsub::Publisher<'_>,
    c: &Control,
    enc: Encoding,
    ts: zenoh::time::Timestamp,
) {
    let named = c.gains.get(c.active).named();
    let (gains, count) = runtime::convert::named(&named);
    let m = shared_types::ControlSummary {
        timestamp_ns: 0,
        version: c.version,
        law: law_index(c.active),
        count,
        gains,
    };
    put(p, enc, &m, || c.json(), ts);
}

/// Publish `msg` in the deployment's encoding: the wire codec (`application/octet-stream`)
/// or JSON (`application/json`, from `json`), stamped with the time the ground link published
/// it (`ts`, the session's clock: a ground station takes the sample's age from it).
/// Best-effort: a failure is the next sample's.
fn put<T: shared_types::wire::Wire>(
    p: &zenoh::pubsub::Publisher<'_>,
    enc: Encoding,
    msg: &T,
    json: impl FnOnce() -> Value,
    ts: zenoh::time::Timestamp,
) {
    let _ = match enc {
        Encoding::Json => p
            .put(json().to_string())
            .encoding(ZEncoding::APPLICATION_JSON)
            .timestamp(ts)
            .wait(),
        Encoding::Wire => match shared_types::wire::encode(msg) {
            Ok(b) => p
                .put(b)
                .encoding(ZEncoding::APPLICATION_OCTET_STREAM)
                .timestamp(ts)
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
