//! The supervisor proper: the deployment's processes from the process table, spawned in
//! start order, watched through their health and their exit status, restarted under the
//! restart policy; the plant side's exit ends the flight.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use flight::faults::FaultKind;
use flight::sim::change_step;
use ipc::{Bus, Received};
use runtime::convert::{request_of, Request};
use runtime::deployment::{RestartPolicy, Transport, ZENOH_CONNECT_ENV, ZENOH_LISTEN_ENV};
use shared_types::{
    GainsRequest, Health, LawRequest, LinkStatus, Process, Topic, TrajectoryRequest, VehicleState,
};

use super::prepare::{remove_dead_nodes_bounded, Prepared};
use super::UpOptions;

struct Proc {
    process: Process,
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

/// How the processes are started: their own binaries, or (transport = "zenoh") the
/// `zenoh_node` of the zenoh_transport crate with a loopback port each.
struct Launcher<'a> {
    p: &'a Prepared,
    zenoh_ports: Option<BTreeMap<Process, (u16, Vec<u16>)>>,
}

impl<'a> Launcher<'a> {
    fn new(p: &'a Prepared) -> Result<Self> {
        let zenoh_ports = match p.deployment.transport {
            Transport::Zenoh => {
                // Each listens on its own port and connects to those started before it.
                let order = p.deployment.graph().start_order();
                let ports = ipc::free_loopback_ports(order.len())?;
                Some(
                    order
                        .iter()
                        .enumerate()
                        .map(|(i, proc)| (*proc, (ports[i], ports[..i].to_vec())))
                        .collect(),
                )
            }
            _ => None,
        };
        Ok(Self { p, zenoh_ports })
    }

    /// The binary that runs `process`, or an error naming it and the package that builds it.
    fn exe(&self, process: Process) -> Result<std::path::PathBuf> {
        let kind = process.kind();
        let (exe, package) = match &self.zenoh_ports {
            Some(_) => (self.p.bin_dir.join("zenoh_node"), "zenoh_transport"),
            None => (self.p.bin_dir.join(kind.binary), kind.package),
        };
        if !exe.exists() {
            bail!(
                "{}: process binary not found; build it with `cargo build --release -p {package}`",
                exe.display()
            );
        }
        Ok(exe)
    }

    fn spawn(&self, process: Process, restarts: u32) -> Result<Child> {
        let kind = process.kind();
        let exe = self.exe(process)?;
        let mut cmd = Command::new(&exe);
        if let Some(ports) = &self.zenoh_ports {
            let (listen, earlier) = &ports[&process];
            let earlier: Vec<String> = earlier.iter().map(u16::to_string).collect();
            cmd.arg(kind.name)
                .env(ZENOH_LISTEN_ENV, listen.to_string())
                .env(ZENOH_CONNECT_ENV, earlier.join(","));
        }
        cmd.arg("--deployment")
            .arg(&self.p.dep_path)
            .arg("--instance")
            .arg(&self.p.instance);
        if restarts > 0 {
            cmd.arg("--restarts").arg(restarts.to_string());
        }
        if kind.plant_side {
            cmd.arg("--result").arg(&self.p.result_path);
        }
        cmd.spawn()
            .with_context(|| format!("starting {}", exe.display()))
    }
}

/// The supervisor's ends of the change topics, kept for the whole flight: a sample is
/// readable only while its publisher lives (a subscriber that has not yet connected to a
/// publisher that is gone never sees what it sent — once in ~30 lockstep runs position_control
/// got 1 of 2 scripted changes, then refused to fly), and the topics' history (16 per topic)
/// hands a restarted position_control the changes again.
struct ScriptedChanges {
    gains: ipc::Outbox<GainsRequest>,
    law: ipc::Outbox<LawRequest>,
    traj: ipc::Outbox<TrajectoryRequest>,
}

impl ScriptedChanges {
    /// Hand new subscribers (a restarted position_control, the recorder) the history.
    fn connect(&mut self) -> Result<()> {
        self.gains.connect()?;
        self.law.connect()?;
        Ok(self.traj.connect()?)
    }
}

/// Send the scenario's scripted changes to position control, each for the step at which the
/// in-process flight applies it (request ids 1, 2, ... in order). Sent once its request
/// inboxes exist and before the plant starts, so a lockstep flight applies them exactly.
fn send_scripted_changes(bus: &Bus, p: &Prepared) -> Result<Option<ScriptedChanges>> {
    let d = &p.deployment;
    if d.scenario.changes.is_empty() {
        return Ok(None);
    }
    let sched = flight::sim::Schedule::new(&d.scenario.rates, d.scenario.duration_s);
    let mut out = ScriptedChanges {
        gains: bus.outbox::<GainsRequest>(Topic::Gains)?,
        law: bus.outbox::<LawRequest>(Topic::Law)?,
        traj: bus.outbox::<TrajectoryRequest>(Topic::Trajectory)?,
    };
    ipc::wait_until(
        "position_control to read its change requests",
        runtime::STARTUP,
        || out.gains.consumers() >= 1 && out.law.consumers() >= 1 && out.traj.consumers() >= 1,
    )?;
    // Each is sent until it is delivered: a subscriber counted as connected may not take a
    // sample for a moment after it appears (seen once in CI: 0 of 4 arrived; the outbox then
    // reconnects on its next send), and position control is the only reader yet (the recorder
    // starts after it), so a delivery of 0 means "not yet", never a duplicate.
    let deadline = std::time::Instant::now() + runtime::STARTUP;
    for (i, c) in d.scenario.changes.iter().enumerate() {
        let request = request_of(
            &c.what,
            i as u64 + 1,
            change_step(&sched, c.at_s),
            shared_types::DEADLINE_SCRIPTED,
        );
        loop {
            let delivered = match &request {
                Request::Gains(m) => out.gains.send(**m)?,
                Request::Law(m) => out.law.send(*m)?,
                Request::Trajectory(m) => out.traj.send(*m)?,
            };
            if delivered >= 1 {
                break;
            }
            if std::time::Instant::now() >= deadline {
                bail!(
                    "position_control did not take scripted change {} within {:?}",
                    i + 1,
                    runtime::STARTUP
                );
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    Ok(Some(out))
}

/// What the run ended with.
pub(crate) struct Ended {
    pub health: BTreeMap<&'static str, Health>,
    pub restarts: BTreeMap<&'static str, u32>,
    /// Why it ended, if not by the plant side finishing the flight.
    pub outcome_note: Option<String>,
    /// The MAVLink bridge's last link status (deployments that fly a PX4).
    pub link: Option<LinkStatus>,
}

pub(super) fn supervise(opts: &UpOptions, p: &Prepared) -> Result<Ended> {
    let d = &p.deployment;
    let bus = Bus::open(&p.instance, "supervisor")?;
    let mut health_in = bus.inbox::<Health>(Topic::Health)?.unordered();
    // The plant side creates `monitor` when it starts: opened once it exists.
    let mut monitor_in: Option<ipc::Inbox<VehicleState>> = None;
    // The MAVLink bridge's link status, once the bridge has created it.
    let flies_px4 =
        d.processes.contains(&Process::MavlinkBridge) || d.processes.contains(&Process::Px4Sim);
    let mut link_in: Option<ipc::Inbox<LinkStatus>> = None;
    let mut link: Option<LinkStatus> = None;
    let launcher = Launcher::new(p)?;
    let _awake = Loads::keep_awake(&d.keep_awake)?;
    let (mut children, mut scripted) = start_all(&launcher, &bus, p)?;
    let mut connect_failed = false;
    let started = Instant::now();
    let mut faults = FaultRunner::new(d);
    let mut health: BTreeMap<&'static str, Health> = BTreeMap::new();
    let tty = std::io::stderr().is_terminal() || opts.status_line;
    let mut last_status = Instant::now();
    let note: Option<String>;
    let take = |h: Health, health: &mut BTreeMap<&'static str, Health>| {
        if let Some(p) = Process::from_index(h.process) {
            health.insert(p.name(), h);
        }
    };

    'run: loop {
        if ipc::stop_requested() {
            note = Some("stopped by signal".into());
            break;
        }
        // Wake on health (a few per second per process) or every 100 ms (10 ms while a
        // fault is to be served: a stopped process to continue, a load to start or end).
        let tick = if faults.pending() {
            Duration::from_millis(10)
        } else {
            Duration::from_millis(100)
        };
        match health_in.wait_next(tick)? {
            Received::Message(h) => {
                take(h, &mut health);
                while let Some(h) = health_in.try_next()? {
                    take(h, &mut health);
                }
            }
            Received::Timeout => {}
            Received::Stop => {
                note = Some("stopped by signal".into());
                break;
            }
        }
        if monitor_in.is_none() {
            monitor_in = bus.try_inbox::<VehicleState>(Topic::Monitor)?;
        }
        let x = match monitor_in.as_mut() {
            Some(i) => i.latest()?,
            None => None,
        };
        if flies_px4 {
            if link_in.is_none() {
                link_in = bus
                    .try_inbox::<LinkStatus>(Topic::LinkStatus)?
                    .map(|i| i.unordered());
            }
            if let Some(i) = link_in.as_mut() {
                while let Some(l) = i.try_next()? {
                    link = Some(l);
                }
            }
        }
        faults.serve(&children.0, x.as_ref());
        // Reap and restart.
        if let Some(why) = reap_and_restart(&mut children, &launcher, p)? {
            note = why;
            break 'run;
        }
        // A failed hand-over (a subscriber's connection could not be made) is not worth the
        // flight: said once, tried again every tick.
        if let Some(s) = scripted.as_mut() {
            match s.connect() {
                Ok(()) => connect_failed = false,
                Err(e) if !connect_failed => {
                    connect_failed = true;
                    tracing::warn!("handing the scripted changes to a new reader: {e}");
                }
                Err(_) => {}
            }
        }
        if tty && last_status.elapsed() > Duration::from_millis(200) {
            last_status = Instant::now();
            status_line(started, d, x.as_ref(), &health, link.as_ref());
        }
    }
    if tty {
        eprintln!();
    }
    // Stop everything and reap; each process publishes its last health as it stops.
    let restarts = children
        .0
        .iter()
        .map(|c| (c.process.name(), c.restarts))
        .collect();
    faults.end();
    stop_all(&mut children.0, Duration::from_secs(2));
    drop(children);
    let _ = remove_dead_nodes_bounded(&p.instance, Duration::from_secs(2));
    while let Some(h) = health_in.try_next()? {
        take(h, &mut health);
    }
    if let Some(i) = link_in.as_mut() {
        while let Some(l) = i.try_next()? {
            link = Some(l);
        }
    }
    Ok(Ended {
        health,
        restarts,
        outcome_note: note,
        link,
    })
}

/// Every process of the deployment started in its order (after checking that every binary
/// is there: a missing one starts nothing), the scripted changes handed over once
/// position_control is up.
fn start_all(
    launcher: &Launcher,
    bus: &Bus,
    p: &Prepared,
) -> Result<(Children, Option<ScriptedChanges>)> {
    let order = p.deployment.graph().start_order();
    for process in &order {
        launcher.exe(*process)?;
    }
    let mut children = Children(Vec::new());
    let mut scripted = None;
    for process in order {
        children.0.push(Proc {
            process,
            child: Some(launcher.spawn(process, 0)?),
            restarts: 0,
        });
        if process == Process::PositionControl {
            scripted = send_scripted_changes(bus, p)?;
        }
    }
    Ok((children, scripted))
}

/// The processes that exited: restarted by the deployment's policy; Some when the flight is
/// over — the plant side ended it (with why, when it failed), or a process that is not
/// restarted (why).
fn reap_and_restart(
    children: &mut Children,
    launcher: &Launcher,
    p: &Prepared,
) -> Result<Option<Option<String>>> {
    let d = &p.deployment;
    for proc in children.0.iter_mut() {
        let Some(status) = proc.child.as_mut().map(|c| c.try_wait()).transpose()? else {
            continue;
        };
        let Some(status) = status else { continue };
        proc.child = None;
        let name = proc.process.name();
        if proc.process.kind().plant_side {
            if !status.success() {
                return Ok(Some(Some(format!("{name} exited ({status})"))));
            }
            return Ok(Some(None));
        }
        let restart = d.restart.policy == RestartPolicy::OnFailure
            && !status.success()
            && proc.restarts < d.restart.max_restarts;
        if !restart {
            return Ok(Some(Some(format!(
                "{name} exited ({status}) and is not restarted"
            ))));
        }
        let cleaned = remove_dead_nodes_bounded(&p.instance, Duration::from_secs(2));
        tracing::warn!(
            "{name} exited ({status}); restarting it ({} of {}), removed {cleaned} dead node(s)",
            proc.restarts + 1,
            d.restart.max_restarts
        );
        proc.restarts += 1;
        proc.child = Some(launcher.spawn(proc.process, proc.restarts)?);
    }
    Ok(None)
}

/// The live status line: flight time, position, error against the flight's initial
/// reference, each process's loop p99 and deadline misses.
fn status_line(
    started: Instant,
    d: &runtime::deployment::Deployment,
    x: Option<&VehicleState>,
    health: &BTreeMap<&'static str, Health>,
    link: Option<&LinkStatus>,
) {
    let sc = &d.scenario;
    let mut line = format!(
        "\r[{:>6.1} s wall] {} {} ",
        started.elapsed().as_secs_f64(),
        d.name,
        sc.law.kind()
    );
    if let Some(x) = x {
        let t = x.timestamp_ns as f64 * 1e-9;
        line.push_str(&format!(
            "t {:>6.2} s  p ({:+.2} {:+.2} {:+.2}) m ",
            t, x.p_ned_m[0], x.p_ned_m[1], x.p_ned_m[2],
        ));
    }
    if let Some(l) = link {
        line.push_str(&format!(
            "| PX4 {} {} {} sp {:.0} Hz ",
            if l.link_up == 1 { "link" } else { "LINK LOST" },
            if l.armed == 1 { "armed" } else { "disarmed" },
            shared_types::px4::mode_name(l.custom_mode),
            l.setpoint_rate_hz
        ));
    }
    for (n, h) in health {
        let short = Process::from_name(n).map_or(*n, |p| p.kind().short);
        line.push_str(&format!(
            "| {short} p99 {:.0} µs miss {} ",
            h.period_p99_us, h.deadline_misses
        ));
    }
    eprint!("{line}\x1b[K");
    let _ = std::io::stderr().flush();
}

/// The faults the supervisor serves: a process that stopped itself (a `stop` fault, raised at
/// its step: `runtime::inject`) is continued after the fault's duration; a `cpu_hog` or
/// `memory_pressure` load runs from its flight time (read on `monitor`) for its duration.
struct FaultRunner {
    /// Stop durations still to serve, per process, in order.
    stops: BTreeMap<Process, std::collections::VecDeque<f64>>,
    /// Stopped processes and when to continue them.
    stopped: Vec<(i32, Instant)>,
    /// Loads still to start: (flight time, kind), in order.
    loads: std::collections::VecDeque<(f64, FaultKind)>,
    /// Running loads and when they end.
    running: Vec<(Vec<Child>, Instant)>,
    /// Kills and stops the supervisor raises itself (processes that do not raise them at
    /// their own step, `flight::faults::SELF_INJECTING`): (flight time, kind), in order.
    signals: std::collections::VecDeque<(f64, FaultKind)>,
}

impl FaultRunner {
    fn new(d: &runtime::deployment::Deployment) -> Self {
        let mut stops: BTreeMap<Process, std::collections::VecDeque<f64>> = BTreeMap::new();
        let mut faults: Vec<&flight::faults::Fault> = d.scenario.faults.iter().collect();
        faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let mut loads = std::collections::VecDeque::new();
        let mut signals = std::collections::VecDeque::new();
        for f in faults {
            let own = f
                .process()
                .is_some_and(|p| flight::faults::SELF_INJECTING.contains(&p));
            match f.kind {
                FaultKind::Kill { .. } | FaultKind::Stop { .. } if !own => {
                    signals.push_back((f.at_s, f.kind))
                }
                FaultKind::Stop {
                    process,
                    duration_s,
                } => stops.entry(process).or_default().push_back(duration_s),
                FaultKind::CpuHog { .. } | FaultKind::MemoryPressure { .. } => {
                    loads.push_back((f.at_s, f.kind))
                }
                _ => {}
            }
        }
        Self {
            stops,
            stopped: Vec::new(),
            loads,
            running: Vec::new(),
            signals,
        }
    }

    fn pending(&self) -> bool {
        self.stops.values().any(|q| !q.is_empty())
            || !self.stopped.is_empty()
            || !self.loads.is_empty()
            || !self.running.is_empty()
            || !self.signals.is_empty()
    }

    fn serve(&mut self, procs: &[Proc], monitor: Option<&VehicleState>) {
        // A child that stopped itself: continue it after its stop's duration.
        for p in procs {
            let Some(q) = self.stops.get_mut(&p.process) else {
                continue;
            };
            let Some(c) = &p.child else { continue };
            if q.is_empty() {
                continue;
            }
            let pid = c.id() as i32;
            // SAFETY: waitid(2) on our own child; WSTOPPED without WEXITED only reports a
            // stop, so std's own reaping of an exit is untouched.
            let stopped = unsafe {
                let mut info: libc::siginfo_t = std::mem::zeroed();
                libc::waitid(
                    libc::P_PID,
                    pid as libc::id_t,
                    &mut info,
                    libc::WSTOPPED | libc::WNOHANG,
                ) == 0
                    && info.si_pid() == pid
            };
            if stopped {
                if let Some(d) = q.pop_front() {
                    tracing::warn!(
                        "{} stopped (fault); continuing it in {d} s",
                        p.process.name()
                    );
                    self.stopped
                        .push((pid, Instant::now() + Duration::from_secs_f64(d)));
                }
            }
        }
        let now = Instant::now();
        self.stopped.retain(|&(pid, at)| {
            if now < at {
                return true;
            }
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(pid, libc::SIGCONT);
            }
            false
        });
        // Loads, and the kills and stops of processes that cannot raise them at a step of
        // their own, on flight time.
        let t = monitor.map(|x| x.timestamp_ns as f64 * 1e-9);
        while let (Some(&(at, kind)), Some(t)) = (self.signals.front(), t) {
            if t < at {
                break;
            }
            self.signals.pop_front();
            let (process, sig, cont) = match kind {
                FaultKind::Kill { process } => (process, libc::SIGKILL, None),
                FaultKind::Stop {
                    process,
                    duration_s,
                } => (process, libc::SIGSTOP, Some(duration_s)),
                _ => continue,
            };
            let Some(pid) = procs
                .iter()
                .find(|p| p.process == process)
                .and_then(|p| p.child.as_ref())
                .map(|c| c.id() as i32)
            else {
                tracing::warn!("fault at {at} s: {} is not running", process.name());
                continue;
            };
            tracing::warn!(
                "t = {t:.2} s: fault injected: {} of {}",
                if cont.is_some() { "SIGSTOP" } else { "SIGKILL" },
                process.name()
            );
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(pid, sig);
            }
            if let Some(d) = cont {
                self.stopped
                    .push((pid, Instant::now() + Duration::from_secs_f64(d)));
            }
        }
        while let (Some(&(at, kind)), Some(t)) = (self.loads.front(), t) {
            if t < at {
                break;
            }
            self.loads.pop_front();
            match start_load(kind) {
                Ok((children, d)) => self
                    .running
                    .push((children, Instant::now() + Duration::from_secs_f64(d))),
                Err(e) => tracing::error!("cannot start the load fault: {e:#}"),
            }
        }
        let now = Instant::now();
        self.running.retain_mut(|(children, until)| {
            if now < *until {
                return true;
            }
            for c in children.iter_mut() {
                let _ = c.kill();
                let _ = c.wait();
            }
            false
        });
    }

    /// Continue anything still stopped and end every load.
    fn end(&mut self) {
        for (pid, _) in self.stopped.drain(..) {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(pid, libc::SIGCONT);
            }
        }
        for (children, _) in self.running.iter_mut() {
            for c in children.iter_mut() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        self.running.clear();
    }
}

/// Load processes of this executable (its hidden `load` subcommand), killed and reaped when
/// dropped (and dying with their parent if it is killed): the deployment's `keep_awake`
/// spinners, or a CPU hog (`bench loops`' baseline runs beside the same loads as the flight).
pub(crate) struct Loads(Vec<Child>);

impl Loads {
    /// The `keep_awake` spinners, one per CPU (`load awake CPU`).
    pub(crate) fn keep_awake(cpus: &[usize]) -> Result<Self> {
        let exe = std::env::current_exe()?;
        let mut out = Self(Vec::with_capacity(cpus.len()));
        for c in cpus {
            out.0.push(
                Command::new(&exe)
                    .args(["load", "awake", &c.to_string()])
                    .spawn()
                    .with_context(|| format!("keep_awake: starting the spinner of CPU {c}"))?,
            );
        }
        if !cpus.is_empty() {
            tracing::info!("keep_awake: CPUs {cpus:?} kept from idling");
        }
        Ok(out)
    }

    /// A busy process at normal priority on every CPU (the `cpu_hog` fault's load).
    pub(crate) fn cpu_hog(duration_s: f64) -> Result<Self> {
        let (children, _) = start_load(FaultKind::CpuHog {
            threads: 0,
            duration_s,
        })?;
        Ok(Self(children))
    }
}

impl Drop for Loads {
    fn drop(&mut self) {
        for c in self.0.iter_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A load: busy processes at normal priority (one per CPU unless told), or one process that
/// holds and touches memory (this executable's hidden `load` subcommand). Returns the
/// children and the duration.
fn start_load(kind: FaultKind) -> Result<(Vec<Child>, f64)> {
    let exe = std::env::current_exe()?;
    match kind {
        FaultKind::CpuHog {
            threads,
            duration_s,
        } => {
            let n = if threads == 0 {
                std::thread::available_parallelism().map_or(1, |n| n.get())
            } else {
                threads
            };
            tracing::warn!("load fault: {n} busy process(es) for {duration_s} s");
            let mut out = Vec::with_capacity(n);
            for _ in 0..n {
                out.push(Command::new(&exe).args(["load", "cpu"]).spawn()?);
            }
            Ok((out, duration_s))
        }
        FaultKind::MemoryPressure { mib, duration_s } => {
            tracing::warn!("load fault: {mib} MiB held and touched for {duration_s} s");
            let c = Command::new(&exe)
                .args(["load", "memory", &mib.to_string()])
                .spawn()?;
            Ok((vec![c], duration_s))
        }
        _ => bail!("not a load fault"),
    }
}
