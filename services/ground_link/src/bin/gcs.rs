//! `gcs`: the ground station (`quadstack gcs ...` runs it). Connects as a Zenoh client to a
//! vehicle's ground link (or a router) and reads or changes it. A refusal or a timeout prints
//! the reason and exits non-zero.

use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use clap::{Parser, Subcommand};
use ground_link::client::{self, client_config};
use ground_link::{configure, keys};
use serde_json::{json, Value};

#[derive(Parser)]
#[command(name = "gcs", about = "quadstack ground station over Zenoh")]
struct Cli {
    /// The endpoint to connect to (a vehicle's ground link or a router).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: String,
    /// The vehicle's id (key space quadstack/<vehicle>/...); `watch` without it shows every
    /// vehicle seen.
    #[arg(long)]
    vehicle: Option<String>,
    /// How long to wait for an answer [s].
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
    /// User name for an authenticated session (Zenoh user/password); the password is read
    /// from the environment variable QUADSTACK_GCS_PASSWORD, never from the command line.
    #[arg(long)]
    user: Option<String>,
    /// For a `tls/...` endpoint: the CA certificate (PEM) the vehicle's certificate must be
    /// signed by.
    #[arg(long)]
    ca: Option<std::path::PathBuf>,
    #[command(subcommand)]
    what: What,
}

#[derive(Subcommand)]
enum What {
    /// A live table of every vehicle seen (through a router or a vehicle) — position, error,
    /// law and health — once a second, or of one with `--vehicle ID`; `--seconds S` stops
    /// after S, `--json` prints the table as one JSON object per second; `--raw` prints one
    /// vehicle's telemetry samples as they arrive (JSON lines; `--count N` stops after N).
    #[command(alias = "fleet")]
    Watch {
        #[arg(long)]
        seconds: Option<f64>,
        #[arg(long)]
        json: bool,
        #[arg(long)]
        raw: bool,
        #[arg(long)]
        count: Option<u64>,
    },
    /// Timing, not a test: the control loops' deadline misses and period p99 (from the
    /// vehicle's health telemetry) and the ground link's CPU share, with no extra telemetry
    /// subscribers and with `--subscribers N` client sessions each subscribed to all of the
    /// vehicle's telemetry, in interleaved phases of `--seconds S`, `--repeats R` times.
    Load {
        /// Instead of subscribers, flood the ground link with bad gain requests in the
        /// "with" phases.
        #[arg(long)]
        flood: bool,
        #[arg(long, default_value_t = 20)]
        subscribers: usize,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
    /// A Zenoh router on ENDPOINT, for a fleet: vehicles' ground links connect to it
    /// (`[ground_link] connect`), ground stations too (a session in router mode, not zenohd:
    /// see docs/ground-station.md).
    Router {
        #[arg(long, default_value = "tcp/127.0.0.1:7446")]
        listen: String,
    },
    /// The browser ground station: serve the page on LISTEN (http://LISTEN/) and bridge it to
    /// the ground link at --connect (`--ca` for TLS). Each page logs in with the ground link's
    /// credentials and gets a Zenoh session of its own with them (docs/ground-station.md).
    Web {
        #[arg(long, default_value = "127.0.0.1:8080")]
        listen: std::net::SocketAddr,
        /// Serve HTTPS with this certificate chain (PEM); with --tls-private-key.
        #[arg(long, requires = "tls_private_key")]
        tls_certificate: Option<std::path::PathBuf>,
        /// The certificate's private key (PEM).
        #[arg(long, requires = "tls_certificate")]
        tls_private_key: Option<std::path::PathBuf>,
        /// Pages logged in at once at most (each holds a Zenoh session): a login beyond is
        /// refused until one logs out or expires (10 min without its page open).
        #[arg(long, default_value_t = ground_link::web::MAX_PAGES)]
        max_pages: usize,
    },
    /// Gains of a law.
    Gains {
        #[command(subcommand)]
        op: GainsOp,
    },
    /// Switch the active law (bumpless).
    Law {
        #[command(subcommand)]
        op: LawOp,
    },
    /// Fly a trajectory: KIND [NAME=VALUE...] (circular radius_m=2 omega_rad_s=0.5, hover-at ...).
    Trajectory { kind: String, values: Vec<String> },
    /// Hold the current position (quadstack's law holds; `--px4`: PX4's own hold, AUTO.LOITER).
    Hold {
        #[arg(long)]
        px4: bool,
    },
    /// Land where the vehicle is (quadstack's law lands and stops the motors; `--px4`: PX4's
    /// own landing, AUTO.LAND).
    Land {
        #[arg(long)]
        px4: bool,
    },
    /// PX4 (through the MAVLink bridge): arm. Answered once PX4 acknowledged it, or refused
    /// with PX4's result and reason.
    Arm,
    /// PX4: disarm.
    Disarm,
    /// PX4: switch to offboard (quadstack's laws fly; the setpoint stream must be running).
    Offboard,
    /// Timing, not a test: gain-change round trips (query sent → applied in position_control
    /// → reply received), alternating kp between two values of LAW's current one and 1.1×
    /// it, against gains-get round trips (answered by the ground link alone) interleaved.
    /// Back to back, a change tends to arrive at the same phase of the position loop (it is
    /// applied at that loop's next step); `--random-phase` pauses a uniform 0-10 ms before
    /// each, so the changes arrive as an operator's would, at any phase.
    Bench {
        #[arg(long, default_value = "PID")]
        law: String,
        #[arg(long, default_value_t = 200)]
        count: usize,
        #[arg(long)]
        random_phase: bool,
    },
}

#[derive(Subcommand)]
enum GainsOp {
    Get {
        law: String,
    },
    Set {
        law: String,
        values: Vec<String>,
        /// Check the change against the deployment's rule book and return the margins it
        /// would fly with; nothing is applied.
        #[arg(long)]
        dry_run: bool,
    },
}

#[derive(Subcommand)]
enum LawOp {
    Set { name: String },
}

fn pairs(values: &[String]) -> Result<serde_json::Map<String, Value>> {
    let mut m = serde_json::Map::new();
    for v in values {
        let (k, x) = v
            .split_once('=')
            .ok_or_else(|| anyhow!("`{v}`: expected NAME=VALUE"))?;
        let val = match x.parse::<f64>() {
            Ok(f) => json!(f),
            Err(_) => json!(x),
        };
        m.insert(k.to_string(), val);
    }
    Ok(m)
}

fn main() {
    let cli = Cli::parse();
    // `QUADSTACK_PARSE_ONLY` set: parsed, nothing run (the docs check, `.ci/doccheck.py`).
    if std::env::var_os("QUADSTACK_PARSE_ONLY").is_some() {
        eprintln!("gcs: QUADSTACK_PARSE_ONLY is set: the command line parsed, nothing was run");
        return;
    }
    if let Err(e) = run(cli) {
        eprintln!("gcs: {e:#}");
        std::process::exit(1);
    }
}

fn router(listen: &str) -> Result<()> {
    let mut c = zenoh::Config::default();
    configure(
        &mut c,
        &[
            ("mode", json!("router")),
            ("scouting/multicast/enabled", json!(false)),
            ("listen/endpoints", json!([listen])),
        ],
    )?;
    let _session = client::open(c).map_err(|e| anyhow!("router on {listen}: {e}"))?;
    eprintln!("gcs router: listening on {listen}");
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

/// What the fleet table shows of one vehicle.
#[derive(Default, Clone)]
struct Seen {
    position: Option<Value>,
    error: Option<Value>,
    law: Option<String>,
    version: Option<u64>,
    processes: usize,
    misses: u64,
    health: std::collections::BTreeMap<String, u64>,
}

fn fleet(
    session: &zenoh::Session,
    vehicle: Option<&str>,
    seconds: Option<f64>,
    as_json: bool,
) -> Result<()> {
    let sub = client::subscribe(session, &keys::key(vehicle.unwrap_or("*"), keys::TELEMETRY))?;
    let start = std::time::Instant::now();
    let mut table: std::collections::BTreeMap<String, Seen> = Default::default();
    let mut last_print = std::time::Instant::now();
    loop {
        if seconds.is_some_and(|s| start.elapsed().as_secs_f64() >= s) {
            break;
        }
        if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(100)) {
            let k = s.key_expr().as_str().to_string();
            let parts: Vec<&str> = k.split('/').collect();
            if parts.len() < 4 {
                continue;
            }
            let e = table.entry(parts[1].to_string()).or_default();
            let v = client::sample_json(&s);
            match (parts[3], v) {
                ("state", Some(v)) => e.position = v.get("position_ned_m").cloned(),
                ("state", None) => {}
                ("tracking", Some(v)) => e.error = v.get("error_ned_m").cloned(),
                ("control", Some(v)) => {
                    e.law = v.get("law").and_then(Value::as_str).map(str::to_string);
                    e.version = v.get("version").and_then(Value::as_u64);
                }
                ("health", Some(Value::Array(hs))) => {
                    for h in hs {
                        let n = h["process"].as_str().unwrap_or("?").to_string();
                        e.health
                            .insert(n, h["deadline_misses"].as_u64().unwrap_or(0));
                    }
                    e.processes = e.health.len();
                    e.misses = e.health.values().sum();
                }
                _ => {}
            }
        }
        if last_print.elapsed() >= Duration::from_secs(1) {
            last_print = std::time::Instant::now();
            print_fleet(&table, as_json);
        }
    }
    print_fleet(&table, as_json);
    Ok(())
}

fn print_fleet(t: &std::collections::BTreeMap<String, Seen>, as_json: bool) {
    if as_json {
        let m: serde_json::Map<String, Value> = t
            .iter()
            .map(|(id, s)| {
                (
                    id.clone(),
                    json!({"position_ned_m": s.position, "error_ned_m": s.error, "law": s.law,
                           "version": s.version, "processes": s.processes, "deadline_misses": s.misses}),
                )
            })
            .collect();
        println!("{}", Value::Object(m));
        return;
    }
    println!(
        "{:<16} {:>26} {:>22} {:>8} {:>7} {:>10}",
        "vehicle", "position NED m", "error m", "law", "procs", "misses"
    );
    let f3 = |v: &Option<Value>| match v.as_ref().and_then(Value::as_array) {
        Some(a) => a
            .iter()
            .map(|x| format!("{:7.2}", x.as_f64().unwrap_or(f64::NAN)))
            .collect::<Vec<_>>()
            .join(" "),
        None => "-".into(),
    };
    for (id, s) in t {
        println!(
            "{:<16} {:>26} {:>22} {:>8} {:>7} {:>10}",
            id,
            f3(&s.position),
            f3(&s.error),
            s.law.as_deref().unwrap_or("-"),
            s.processes,
            s.misses
        );
    }
}

/// One phase of `load`: the health telemetry over `seconds`.
fn phase(session: &zenoh::Session, vehicle: &str, seconds: f64) -> Result<Value> {
    let sub = client::subscribe(session, &keys::key(vehicle, keys::HEALTH))?;
    let start = std::time::Instant::now();
    // Per process: its first and last report in the phase (time, report), the worst p99.
    let mut first: std::collections::BTreeMap<String, (f64, Value)> = Default::default();
    let mut last: std::collections::BTreeMap<String, (f64, Value)> = Default::default();
    let mut p99_max: std::collections::BTreeMap<String, f64> = Default::default();
    while start.elapsed().as_secs_f64() < seconds {
        if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(200)) {
            let Some(Value::Array(hs)) = client::sample_json(&s) else {
                continue;
            };
            let t = start.elapsed().as_secs_f64();
            for h in hs {
                let name = h["process"].as_str().unwrap_or("?").to_string();
                let p = h["period_p99_us"].as_f64().unwrap_or(0.0);
                let e = p99_max.entry(name.clone()).or_insert(0.0);
                *e = e.max(p);
                first.entry(name.clone()).or_insert((t, h.clone()));
                last.insert(name, (t, h));
            }
        }
    }
    if last.is_empty() {
        bail!("no health telemetry from vehicle `{vehicle}` in {seconds} s");
    }
    let mut out = serde_json::Map::new();
    for (n, (t1, h)) in &last {
        let Some((t0, h0)) = first.get(n) else {
            continue;
        };
        let misses = h["deadline_misses"].as_u64().unwrap_or(0)
            - h0["deadline_misses"].as_u64().unwrap_or(0);
        let mut e = json!({"deadline_misses": misses, "period_p99_us_max": p99_max.get(n)});
        if let (Some(c1), Some(c0)) = (h["cpu_s"].as_f64(), h0["cpu_s"].as_f64()) {
            e["cpu_share"] = json!((c1 - c0) / (t1 - t0).max(1e-3));
        }
        out.insert(n.to_string(), e);
    }
    Ok(Value::Object(out))
}

fn load(
    cli: &Cli,
    session: &zenoh::Session,
    vehicle: &str,
    n: usize,
    seconds: f64,
    repeats: usize,
    flood: bool,
) -> Result<()> {
    // The subscribers' sessions are opened once; a phase "with" declares a subscription to
    // all of the vehicle's telemetry in each, a phase "without" has none.
    let t0 = std::time::Instant::now();
    let mut sessions = Vec::new();
    for _ in 0..n {
        sessions.push(
            client::open(client_config(
                &cli.connect,
                cli.user.as_deref(),
                cli.ca.as_deref(),
            )?)
            .map_err(|e| anyhow!("subscriber session: {e}"))?,
        );
    }
    eprintln!("{n} sessions open in {:.1} s", t0.elapsed().as_secs_f64());
    let mut phases = Vec::new();
    for r in 0..repeats {
        let quiet = phase(session, vehicle, seconds)?;
        if flood {
            // The "with" phase under a flood of bad requests from one session, as fast as it
            // can send them (each refused by the ground link, none reaching position_control).
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let sent = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
            let flooder = {
                let (stop, sent) = (stop.clone(), sent.clone());
                let s = client::open(client_config(
                    &cli.connect,
                    cli.user.as_deref(),
                    cli.ca.as_deref(),
                )?)
                .map_err(|e| anyhow!("flood session: {e}"))?;
                let key = keys::key(vehicle, &keys::gains_set("PID"));
                std::thread::spawn(move || {
                    let mut inflight = Vec::new();
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        if let Ok(r) = client::query(
                            &s,
                            &key,
                            Some(b"{\"kp\": -1.0}".to_vec()),
                            Duration::from_secs(1),
                            false,
                        ) {
                            inflight.push(r);
                        }
                        sent.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if inflight.len() >= 64 {
                            for r in inflight.drain(..) {
                                let _ = r.recv();
                            }
                        }
                    }
                })
            };
            let loaded = phase(session, vehicle, seconds)?;
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = flooder.join();
            let n = sent.load(std::sync::atomic::Ordering::Relaxed);
            eprintln!("repeat {} of {repeats} done ({n} bad requests)", r + 1);
            phases.push(json!({"without": quiet, "with": loaded, "bad_requests_sent": n}));
            continue;
        }
        let subs = sessions
            .iter()
            .map(|s| client::subscribe(s, &keys::key(vehicle, keys::TELEMETRY)))
            .collect::<Result<Vec<_>>>()?;
        let loaded = phase(session, vehicle, seconds)?;
        let received: usize = subs.iter().map(|sub| sub.len()).sum();
        drop(subs);
        eprintln!("repeat {} of {repeats} done", r + 1);
        phases.push(
            json!({"without": quiet, "with": loaded, "samples_queued_at_subscribers": received}),
        );
    }
    println!(
        "{}",
        json!({"subscribers": if flood { 0 } else { n }, "flood": flood, "seconds_per_phase": seconds, "repeats": phases})
    );
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    if let What::Router { listen } = &cli.what {
        return router(listen);
    }
    if let What::Web {
        listen,
        tls_certificate,
        tls_private_key,
        max_pages,
    } = &cli.what
    {
        if *max_pages == 0 {
            bail!("--max-pages: at least 1, got 0");
        }
        return ground_link::web::serve(ground_link::web::WebOptions {
            listen: *listen,
            connect: cli.connect.clone(),
            ca: cli.ca.clone(),
            tls: tls_certificate.clone().zip(tls_private_key.clone()),
            max_pages: *max_pages,
        });
    }
    let session = client::open(client_config(
        &cli.connect,
        cli.user.as_deref(),
        cli.ca.as_deref(),
    )?)
    .map_err(|e| anyhow!("connecting to {}: {e}", cli.connect))?;
    let needs_vehicle = !matches!(
        cli.what,
        What::Watch { raw: false, .. } | What::Router { .. } | What::Web { .. }
    );
    if needs_vehicle && cli.vehicle.is_none() {
        bail!("--vehicle ID is required for this command");
    }
    let vehicle = cli.vehicle.clone().unwrap_or_default();
    let key = |s: &str| keys::key(&vehicle, s);
    let timeout = Duration::from_secs_f64(cli.timeout);
    let query = |suffix: &str, body: Option<Value>| -> Result<Value> {
        let body_sent = body.is_some();
        // Commands: reliable, express, above telemetry (the reply carries the query's QoS).
        let replies = client::query(
            &session,
            &key(suffix),
            body.map(|b| b.to_string().into_bytes()),
            timeout,
            true,
        )?;
        let Ok(r) = replies.recv() else {
            // A change the vehicle received may still be applied until its deadline (the
            // ground link's answer timeout, ground_link::ANSWER_TIMEOUT): say so when this
            // wait was shorter.
            let late = if body_sent && timeout < ground_link::ANSWER_TIMEOUT {
                format!(
                    "; the vehicle may still apply the change until its {:?} deadline (`gains get` or `law get` tells)",
                    ground_link::ANSWER_TIMEOUT
                )
            } else {
                String::new()
            };
            bail!(
                "no answer from vehicle `{}` on {suffix} within {timeout:?}{late}",
                vehicle
            );
        };
        let bytes = match r.result() {
            Ok(s) => s.payload().to_bytes().to_vec(),
            Err(e) => e.payload().to_bytes().to_vec(),
        };
        let v: Value = serde_json::from_slice(&bytes)
            .map_err(|e| anyhow!("{suffix}: the answer is not JSON: {e}"))?;
        Ok(v)
    };
    let print = |v: Value| -> Result<()> {
        println!("{v}");
        if v.get("ok") == Some(&Value::Bool(true)) {
            Ok(())
        } else {
            bail!(
                "refused: {}",
                v.get("error")
                    .and_then(Value::as_str)
                    .unwrap_or("(no reason given)")
            )
        }
    };
    match cli.what {
        What::Load {
            flood,
            subscribers,
            seconds,
            repeats,
        } => load(
            &cli,
            &session,
            &vehicle,
            subscribers,
            seconds,
            repeats,
            flood,
        ),
        What::Watch {
            seconds,
            json,
            raw: false,
            ..
        } => fleet(&session, cli.vehicle.as_deref(), seconds, json),
        What::Router { .. } | What::Web { .. } => Ok(()),
        What::Watch { count, .. } => {
            let sub = client::subscribe(&session, &key(keys::TELEMETRY))?;
            let mut n = 0;
            while count.is_none_or(|c| n < c) {
                let s = sub.recv().map_err(|e| anyhow!("telemetry: {e}"))?;
                let shown = client::sample_json(&s)
                    .map(|v| v.to_string())
                    .unwrap_or_else(|| format!("\"<{} bytes>\"", s.payload().len()));
                println!("{{\"key\": \"{}\", \"value\": {shown}}}", s.key_expr());
                n += 1;
            }
            Ok(())
        }
        What::Gains {
            op: GainsOp::Get { law },
        } => print(query(&keys::gains(&law), None)?),
        What::Gains {
            op:
                GainsOp::Set {
                    law,
                    values,
                    dry_run,
                },
        } => print(query(
            &if dry_run {
                keys::gains_check(&law)
            } else {
                keys::gains_set(&law)
            },
            Some(Value::Object(pairs(&values)?)),
        )?),
        What::Law {
            op: LawOp::Set { name },
        } => print(query(keys::LAW, Some(json!({ "law": name })))?),
        What::Trajectory { kind, values } => {
            let mut m = pairs(&values)?;
            m.insert("kind".into(), json!(kind));
            print(query(keys::TRAJECTORY, Some(Value::Object(m)))?)
        }
        What::Bench {
            law,
            count,
            random_phase,
        } => gains_bench(&query, &law, count, random_phase),
        What::Hold { px4: false } => print(query(keys::TRAJECTORY, Some(json!({"kind": "hold"})))?),
        What::Land { px4: false } => print(query(keys::TRAJECTORY, Some(json!({"kind": "land"})))?),
        What::Hold { px4: true } => print(query(keys::VEHICLE, Some(json!({"command": "hold"})))?),
        What::Land { px4: true } => print(query(keys::VEHICLE, Some(json!({"command": "land"})))?),
        What::Arm => print(query(keys::VEHICLE, Some(json!({"command": "arm"})))?),
        What::Disarm => print(query(keys::VEHICLE, Some(json!({"command": "disarm"})))?),
        What::Offboard => print(query(keys::VEHICLE, Some(json!({"command": "offboard"})))?),
    }
}

/// `gcs bench`: gain changes timed through the ground link — applied (the gain ±10%), read
/// back, and refused by the margins (30× and 31×) — each `count` times, with a random pause
/// of 0-10 ms before each when `random_phase` (so changes arrive at any phase of the position
/// loop); median, p90, p99 and the ratios against a read, as JSON.
fn gains_bench(
    query: &impl Fn(&str, Option<Value>) -> Result<Value>,
    law: &str,
    count: usize,
    random_phase: bool,
) -> Result<()> {
    use rand::Rng;
    let mut rng = rand::thread_rng();
    let mut pause = || {
        if random_phase {
            std::thread::sleep(std::time::Duration::from_secs_f64(
                rng.gen_range(0.0..0.010),
            ));
        }
    };
    let now = query(&keys::gains(law), None)?;
    let name = if law == "SM" || law == "ISM" {
        "mu"
    } else {
        "kp"
    };
    let base = now["gains"][name]
        .as_f64()
        .ok_or_else(|| anyhow!("{law} has no gain {name}"))?;
    let (mut set_us, mut get_us) = (Vec::new(), Vec::new());
    for i in 0..count {
        let v = if i % 2 == 0 { base * 1.1 } else { base };
        pause();
        let t0 = std::time::Instant::now();
        let r = query(&keys::gains_set(law), Some(json!({ name: v })))?;
        set_us.push(t0.elapsed().as_secs_f64() * 1e6);
        if r["ok"] != Value::Bool(true) {
            bail!("refused during the bench: {r}");
        }
        let t0 = std::time::Instant::now();
        query(&keys::gains(law), None)?;
        get_us.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    // Refused by the margins (the ground link answers alone, with the margin and
    // the nearest acceptable value): 30× the gain, then 31×.
    let mut refused_us = Vec::new();
    for i in 0..count {
        let v = base * if i % 2 == 0 { 30.0 } else { 31.0 };
        pause();
        let t0 = std::time::Instant::now();
        let r = query(&keys::gains_set(law), Some(json!({ name: v })));
        refused_us.push(t0.elapsed().as_secs_f64() * 1e6);
        if r.as_ref().is_ok_and(|r| r["ok"] == Value::Bool(true)) {
            bail!("{name} = {v} was accepted during the bench");
        }
    }
    let pct = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    let (s50, s90, s99) = (
        pct(&mut set_us, 0.5),
        pct(&mut set_us, 0.9),
        pct(&mut set_us, 0.99),
    );
    let (g50, g99) = (pct(&mut get_us, 0.5), pct(&mut get_us, 0.99));
    let (r50, r99) = (pct(&mut refused_us, 0.5), pct(&mut refused_us, 0.99));
    println!(
        "{}",
        json!({
            "count": count,
            "random_phase": random_phase,
            "gain_set_round_trip_us": {"p50": s50, "p90": s90, "p99": s99, "max": pct(&mut set_us, 1.0)},
            "gains_get_round_trip_us": {"p50": g50, "p99": g99},
            "refused_set_round_trip_us": {"p50": r50, "p99": r99},
            "ratio_set_over_get": {"p50": s50 / g50, "p99": s99 / g99},
            "ratio_refused_over_get": {"p50": r50 / g50, "p99": r99 / g99},
        })
    );
    Ok(())
}
