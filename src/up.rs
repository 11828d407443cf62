//! The supervisor, `quadstack up --deployment FILE`: starts every process of a deployment,
//! shows a live status line, stops them all on Ctrl-C or SIGTERM, reaps its children,
//! restarts a crashed one under the restart policy, removes the stale iceoryx2 resources of
//! dead nodes, and at the end prints the flight's metrics table (and `--json`).

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use flight::deployment::{Deployment, Mode, RestartPolicy, PROCESSES};
use flight::sim::RunResult;
use ipc::{Bus, Received};
use serde::Serialize;
use shared_types::{Health, Process, Topic, VehicleState};

/// Options of `quadstack up`.
#[derive(Debug, Clone)]
pub struct UpOptions {
    pub deployment: PathBuf,
    /// Override the flight's duration [s].
    pub duration: Option<f64>,
    pub json: Option<PathBuf>,
    /// Instance name (default: the deployment's name): services and files are named after it.
    pub instance: Option<String>,
    /// Directory of the process binaries (default: next to this executable).
    pub bin_dir: Option<PathBuf>,
    /// Print the live status line even when stderr is not a terminal.
    pub status_line: bool,
}

/// The last health of a process, as reported in `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct HealthSummary {
    pub period_p50_us: f64,
    pub period_p99_us: f64,
    pub period_max_us: f64,
    pub iterations: u64,
    pub deadline_misses: u64,
    pub rejected_inputs: u64,
    pub input_age_us: [f64; 4],
    pub rss_mib: f64,
    pub loop_allocations: u64,
    pub restarts: u32,
}

fn summary(h: &Health, restarts: u32) -> HealthSummary {
    HealthSummary {
        period_p50_us: h.period_p50_us,
        period_p99_us: h.period_p99_us,
        period_max_us: h.period_max_us,
        iterations: h.iterations,
        deadline_misses: h.deadline_misses,
        rejected_inputs: h.rejected_inputs,
        input_age_us: h.input_age_us,
        rss_mib: h.rss_kib as f64 / 1024.0,
        loop_allocations: h.loop_allocations,
        restarts,
    }
}

struct Proc {
    name: &'static str,
    child: Option<Child>,
    restarts: u32,
}

/// Children are killed and reaped when the supervisor unwinds.
struct Children(Vec<Proc>);

impl Drop for Children {
    fn drop(&mut self) {
        stop_all(&mut self.0, Duration::from_secs(2));
    }
}

fn stop_all(procs: &mut [Proc], grace: Duration) {
    for p in procs.iter_mut() {
        if let Some(c) = &p.child {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
        }
    }
    let deadline = Instant::now() + grace;
    for p in procs.iter_mut() {
        if let Some(mut c) = p.child.take() {
            loop {
                match c.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    _ => {
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
    }
}

fn bin_dir(opts: &UpOptions) -> Result<PathBuf> {
    if let Some(d) = &opts.bin_dir {
        return Ok(d.clone());
    }
    let exe = std::env::current_exe().context("locating the quadstack executable")?;
    Ok(exe.parent().map(Path::to_path_buf).unwrap_or_default())
}

/// Loopback ports for the Zenoh peers, one per process in start order (bound and released
/// together, so they are distinct and were free a moment ago).
fn free_ports(n: usize) -> Result<Vec<u16>> {
    let socks = (0..n)
        .map(|_| std::net::TcpListener::bind("127.0.0.1:0"))
        .collect::<std::io::Result<Vec<_>>>()
        .context("finding free loopback ports for the zenoh peers")?;
    socks.iter().map(|s| Ok(s.local_addr()?.port())).collect()
}

fn spawn(
    dir: &Path,
    name: &str,
    deployment: &Path,
    instance: &str,
    result: &Path,
    zenoh_ports: Option<&[u16]>,
) -> Result<Child> {
    // transport = "zenoh": ground_link's zenoh_node runs the process.
    let (exe, build) = match zenoh_ports {
        Some(_) => (
            dir.join("zenoh_node"),
            "cargo build --release -p ground_link",
        ),
        None => (dir.join(name), "cargo build --release"),
    };
    if !exe.exists() {
        bail!(
            "{}: process binary not found; build it with `{build}`",
            exe.display()
        );
    }
    let mut cmd = Command::new(&exe);
    if let Some(ports) = zenoh_ports {
        // It listens on its own port and connects to the peers started before it.
        let i = PROCESSES.iter().position(|p| *p == name).unwrap_or(0);
        let earlier: Vec<String> = ports[..i].iter().map(u16::to_string).collect();
        cmd.arg(name)
            .env(flight::deployment::ZENOH_LISTEN_ENV, ports[i].to_string())
            .env(flight::deployment::ZENOH_CONNECT_ENV, earlier.join(","));
    }
    cmd.arg("--deployment")
        .arg(deployment)
        .arg("--instance")
        .arg(instance);
    if name == "hil_bridge" {
        cmd.arg("--result").arg(result);
    }
    cmd.spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

/// Run a deployment to the end of its flight (or until Ctrl-C / SIGTERM).
pub fn up(opts: &UpOptions) -> Result<()> {
    // Everything is validated before any process starts.
    let mut deployment = Deployment::load(&opts.deployment)?;
    if let Some(dur) = opts.duration {
        if !(dur.is_finite() && dur > 0.0 && dur <= 86_400.0) {
            bail!("--duration: must be in (0, 86400] s, got {dur}");
        }
        deployment.scenario.duration_s = dur;
        deployment
            .scenario
            .validate()
            .map_err(|e| anyhow::anyhow!("--duration: {e}"))?;
    }
    let instance = opts
        .instance
        .clone()
        .unwrap_or_else(|| deployment.name.clone());
    if instance.is_empty()
        || !instance
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        bail!("--instance: `{instance}`: use letters, digits, - and _ only");
    }
    nodes::sched::check(&deployment, &opts.deployment)?;
    let dir = bin_dir(opts)?;
    ipc::install_signal_handlers()?;

    // A previous run of this instance that was killed leaves dead nodes: clean them first.
    // Only the stack's own nodes mean "running"; monitors (status, probes) may be attached.
    let live = Bus::live_nodes(&instance)?;
    let stack: Vec<String> = live
        .iter()
        .filter(|(n, _)| n == "supervisor" || PROCESSES.contains(&n.as_str()))
        .map(|(n, p)| format!("{n} (pid {})", p.unwrap_or(-1)))
        .collect();
    if !stack.is_empty() {
        bail!(
            "instance `{instance}` is already running: {}",
            stack.join(", ")
        );
    }
    // No live node at all: every file of the instance is stale (a killed run). Purge refuses
    // if a monitor attached meanwhile; then fall back to iceoryx2's dead-node cleanup.
    let purged = if live.is_empty() {
        Bus::purge(&instance).ok()
    } else {
        None
    };
    if let Some(removed) = purged {
        if removed > 0 {
            eprintln!("quadstack up: removed the stale resources of `{instance}` ({removed} files of dead nodes)");
        }
    } else {
        let removed = remove_dead_nodes_bounded(&instance, Duration::from_secs(2));
        if removed > 0 {
            eprintln!("quadstack up: removed the stale resources of {removed} dead node(s) of `{instance}`");
        }
    }

    // The deployment file the children read: with the duration override applied.
    let work = std::env::temp_dir().join(format!("quadstack-{instance}-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let dep_path = if opts.duration.is_some() {
        let text = std::fs::read_to_string(&opts.deployment)?;
        let mut doc: toml::Table = toml::from_str(&text)?;
        if let Some(toml::Value::Table(f)) = doc.get_mut("flight") {
            f.insert(
                "duration_s".into(),
                toml::Value::Float(deployment.scenario.duration_s),
            );
        }
        // Keep a relative vehicle path working from the copy.
        let p = work.join(opts.deployment.file_name().unwrap_or_default());
        if let Some(toml::Value::Table(f)) = doc.get_mut("flight") {
            if let Some(toml::Value::String(v)) = f.get("vehicle").cloned() {
                if !flight::config::BUILTIN_VEHICLES
                    .iter()
                    .any(|(n, _)| *n == v)
                {
                    let abs = flight::config::relative_to(&opts.deployment, &v);
                    f.insert(
                        "vehicle".into(),
                        toml::Value::String(abs.display().to_string()),
                    );
                }
            }
        }
        std::fs::write(&p, toml::to_string(&doc)?)?;
        p
    } else {
        opts.deployment.clone()
    };
    let result_path = work.join("result.json");

    ipc::udp::purge(&instance);
    let bus = Bus::open(&instance, "supervisor")?;
    let mut health_in = bus.inbox::<Health>(Topic::Health)?.unordered();
    // The plant creates `monitor` when it starts: opened once it exists.
    let mut truth_in: Option<ipc::Inbox<VehicleState>> = None;

    let zenoh_ports = match deployment.transport {
        flight::deployment::Transport::Zenoh => Some(free_ports(PROCESSES.len())?),
        _ => None,
    };
    let zp = zenoh_ports.as_deref();
    let mut children = Children(Vec::new());
    for name in PROCESSES {
        let child = spawn(&dir, name, &dep_path, &instance, &result_path, zp)?;
        children.0.push(Proc {
            name,
            child: Some(child),
            restarts: 0,
        });
    }
    let started = Instant::now();
    let mut health: BTreeMap<&'static str, Health> = BTreeMap::new();
    let tty = std::io::stderr().is_terminal() || opts.status_line;
    let mut last_status = Instant::now();
    let sc = &deployment.scenario;
    let mut outcome: Option<String> = None;
    let mut plant_done: Option<ExitStatus> = None;

    'run: loop {
        if ipc::stop_requested() {
            outcome = Some("stopped by signal".into());
            break;
        }
        // Wake on health (a few per second per process) or every 100 ms.
        match health_in.wait_next(Duration::from_millis(100))? {
            Received::Message(h) => {
                if let Some(p) = Process::from_index(h.process) {
                    health.insert(p.name(), h);
                }
                while let Some(h) = health_in.try_next()? {
                    if let Some(p) = Process::from_index(h.process) {
                        health.insert(p.name(), h);
                    }
                }
            }
            Received::Timeout => {}
            Received::Stop => {
                outcome = Some("stopped by signal".into());
                break;
            }
        }
        if truth_in.is_none() {
            truth_in = bus.try_inbox::<VehicleState>(Topic::Monitor)?;
        }
        let x = match truth_in.as_mut() {
            Some(i) => i.latest()?,
            None => None,
        };
        // Reap and restart.
        for i in 0..children.0.len() {
            let status = match children.0[i].child.as_mut() {
                Some(c) => c.try_wait()?,
                None => None,
            };
            let Some(status) = status else { continue };
            let name = children.0[i].name;
            children.0[i].child = None;
            if name == "hil_bridge" {
                plant_done = Some(status);
                break 'run;
            }
            let restart = deployment.restart.policy == RestartPolicy::OnFailure
                && !status.success()
                && children.0[i].restarts < deployment.restart.max_restarts;
            if restart {
                let cleaned = remove_dead_nodes_bounded(&instance, Duration::from_secs(2));
                eprintln!(
                    "\nquadstack up: {name} exited ({status}); restarting it ({} of {}){}",
                    children.0[i].restarts + 1,
                    deployment.restart.max_restarts,
                    if cleaned > 0 {
                        format!(", removed {cleaned} dead node(s)")
                    } else {
                        String::new()
                    }
                );
                children.0[i].child =
                    Some(spawn(&dir, name, &dep_path, &instance, &result_path, zp)?);
                children.0[i].restarts += 1;
            } else {
                outcome = Some(format!("{name} exited ({status}) and is not restarted"));
                break 'run;
            }
        }
        if tty && last_status.elapsed() > Duration::from_millis(200) {
            last_status = Instant::now();
            let mut line = format!(
                "\r[{:>6.1} s wall] {} {} ",
                started.elapsed().as_secs_f64(),
                deployment.name,
                sc.law.kind()
            );
            if let Some(x) = x {
                let t = x.timestamp_ns as f64 * 1e-9;
                let pd = sc.trajectory.sample(t).p;
                let e = nalgebra::Vector3::from(x.p_ned_m) - pd;
                line.push_str(&format!(
                    "t {:>6.2} s  p ({:+.2} {:+.2} {:+.2}) m  |e| {:.3} m ",
                    t,
                    x.p_ned_m[0],
                    x.p_ned_m[1],
                    x.p_ned_m[2],
                    e.norm()
                ));
            }
            for (n, h) in &health {
                line.push_str(&format!(
                    "| {} p99 {:.0} µs miss {} ",
                    short(n),
                    h.period_p99_us,
                    h.deadline_misses
                ));
            }
            eprint!("{line}\x1b[K");
            let _ = std::io::stderr().flush();
        }
    }
    if tty {
        eprintln!();
    }
    // Stop everything and reap; each process publishes its last health as it stops.
    let restarts: BTreeMap<&'static str, u32> =
        children.0.iter().map(|p| (p.name, p.restarts)).collect();
    stop_all(&mut children.0, Duration::from_secs(2));
    drop(children);
    let _ = remove_dead_nodes_bounded(&instance, Duration::from_secs(2));
    while let Some(h) = health_in.try_next()? {
        if let Some(p) = Process::from_index(h.process) {
            health.insert(p.name(), h);
        }
    }

    if let Some(o) = &outcome {
        eprintln!("quadstack up: {o}");
    }
    let status = plant_done;
    let doc: Option<serde_json::Value> = std::fs::read_to_string(&result_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let _ = std::fs::remove_dir_all(&work);
    let Some(doc) = doc else {
        bail!(
            "the flight did not finish: {}",
            outcome.unwrap_or_else(|| format!(
                "hil_bridge exited ({})",
                status.map_or("?".into(), |s| s.to_string())
            ))
        );
    };
    let result: RunResult =
        serde_json::from_value(doc["result"].clone()).context("reading the flight result")?;
    let completed = doc["completed"].as_bool().unwrap_or(false);
    let factor = doc["realtime_factor"].as_f64().unwrap_or(0.0);
    println!(
        "quadstack up: {} ({}), {} on {}, {:.1} s flown{} at {:.1}x real time",
        deployment.name,
        match deployment.mode {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "real time",
        },
        result.law,
        result.trajectory,
        result.duration_s,
        if completed { "" } else { " (stopped early)" },
        factor
    );
    print!(
        "{}",
        crate::report::render(std::slice::from_ref(&result), &[])
    );
    if let Some(e) = doc["end_to_end_us"].as_object() {
        let f = |k: &str| e.get(k).and_then(|v| v.as_f64()).unwrap_or(0.0);
        println!(
            "\nEnd to end (plant publishes step k -> actuator command k back), µs: p50 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} ({} steps)",
            f("p50"),
            f("p99"),
            f("p999"),
            f("max"),
            f("n")
        );
    }
    println!("\nProcess health (loop period p50 / p99 / max µs, deadline misses, rejected inputs, RSS MiB, allocations per loop, restarts):");
    let mut hs = BTreeMap::new();
    for (n, h) in &health {
        let r = restarts.get(n).copied().unwrap_or(0);
        let s = summary(h, r);
        println!(
            "  {:<17} {:>8.1} {:>8.1} {:>9.1} {:>8} {:>6} {:>7.1} {:>4} {:>3}",
            n,
            s.period_p50_us,
            s.period_p99_us,
            s.period_max_us,
            s.deadline_misses,
            s.rejected_inputs,
            s.rss_mib,
            s.loop_allocations,
            r
        );
        hs.insert(n.to_string(), s);
    }
    if let Some(p) = &opts.json {
        let v = serde_json::json!({
            "runs": [result],
            "health": hs,
            "mode": match deployment.mode { Mode::Lockstep => "lockstep", Mode::Realtime => "realtime" },
            "realtime_factor": factor,
            "completed": completed,
            "end_to_end_us": doc["end_to_end_us"].clone(),
        });
        std::fs::write(p, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("{}: cannot write", p.display()))?;
    }
    if !completed {
        bail!("the flight stopped early");
    }
    Ok(())
}

/// iceoryx2's dead-node cleanup, abandoned after `timeout` (it can wait on a segment a killed
/// process left half-built); returns how many nodes were cleaned.
fn remove_dead_nodes_bounded(instance: &str, timeout: Duration) -> usize {
    let (tx, rx) = std::sync::mpsc::channel();
    let inst = instance.to_string();
    std::thread::spawn(move || {
        let _ = tx.send(Bus::remove_dead_nodes(&inst).unwrap_or(0));
    });
    rx.recv_timeout(timeout).unwrap_or(0)
}

fn short(n: &str) -> &str {
    match n {
        "hil_bridge" => "plant",
        "estimator" => "est",
        "position_control" => "pos",
        "attitude_control" => "att",
        other => other,
    }
}

/// `quadstack status`: the running instances, their nodes and last health.
pub fn status(instance: Option<&str>) -> Result<()> {
    let instances: Vec<String> = match instance {
        Some(i) => vec![i.to_string()],
        None => discover_instances(),
    };
    if instances.is_empty() {
        println!("no quadstack deployment is running");
        return Ok(());
    }
    for inst in instances {
        let live = Bus::live_nodes(&inst)?;
        if live.is_empty() {
            continue;
        }
        println!("instance {inst}: {} live node(s)", live.len());
        let bus = Bus::open(&inst, &format!("status-{}", std::process::id()))?;
        let mut health_in = bus.inbox::<Health>(Topic::Health)?.unordered();
        let mut health: BTreeMap<&'static str, Health> = BTreeMap::new();
        let until = Instant::now() + Duration::from_millis(400);
        while Instant::now() < until {
            if let Received::Message(h) = health_in.wait_next(Duration::from_millis(50))? {
                if let Some(p) = Process::from_index(h.process) {
                    health.insert(p.name(), h);
                }
            }
        }
        println!(
            "  {:<17} {:>8} {:>9} {:>9} {:>9} {:>7} {:>8} {:>8} {:>9}  scheduling",
            "node", "pid", "p50 µs", "p99 µs", "max µs", "misses", "rejected", "RSS MiB", "iters"
        );
        for (name, pid) in live {
            if name.starts_with("status-") {
                continue;
            }
            let h = health.get(name.as_str());
            match h {
                Some(h) => println!(
                    "  {:<17} {:>8} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>8} {:>8.1} {:>9}  {}",
                    name,
                    pid.unwrap_or(-1),
                    h.period_p50_us,
                    h.period_p99_us,
                    h.period_max_us,
                    h.deadline_misses,
                    h.rejected_inputs,
                    h.rss_kib as f64 / 1024.0,
                    h.iterations,
                    pid.map_or("?".into(), nodes::sched::describe)
                ),
                None => println!(
                    "  {:<17} {:>8}  (no health yet)  {}",
                    name,
                    pid.unwrap_or(-1),
                    pid.map_or("?".into(), nodes::sched::describe)
                ),
            }
        }
    }
    Ok(())
}

/// Instance names seen in iceoryx2's files (prefix `qs_<instance>_`).
fn discover_instances() -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2/nodes",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2",
    ] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                if let Some(rest) = n.strip_prefix("qs_") {
                    if let Some(pos) = rest.rfind('_') {
                        let inst = rest[..pos].to_string();
                        if !inst.is_empty() && !out.contains(&inst) {
                            out.push(inst);
                        }
                    }
                }
            }
        }
    }
    out
}
