//! The multi-process stack, started as a user starts it (`quadstack up`): every test uses its
//! own instance name (its own iceoryx2 prefix and services), kills and reaps what it started,
//! and waits on conditions with a deadline.

mod common;
use common::{nest, serial};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use runtime::deployment::Deployment;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn instance(name: &str) -> String {
    format!("t{}-{name}", std::process::id())
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadstack-stack-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Write a deployment file with the given flight and mode.
fn deployment(name: &str, mode: &str, flight: &str) -> PathBuf {
    let flight = nest(flight);
    let p = tmp(name).join("d.toml");
    std::fs::write(
        &p,
        format!(
            "mode = \"{mode}\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\n{flight}\n"
        ),
    )
    .unwrap();
    p
}

fn up(dep: &Path, inst: &str, json: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_quadstack"));
    c.arg("up")
        .arg("--deployment")
        .arg(dep)
        .arg("--instance")
        .arg(inst)
        .arg("--json")
        .arg(json);
    c
}

fn run_up(dep: &Path, inst: &str) -> (Output, serde_json::Value) {
    let json = dep.with_extension("json");
    let o = up(dep, inst, &json).output().unwrap();
    assert!(
        o.status.success(),
        "up failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    let v = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (o, v)
}

/// Kills (and reaps) a child and every process of its instance when dropped.
struct Guard {
    child: Option<Child>,
    instance: String,
    log: Option<PathBuf>,
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = ipc::Bus::kill_and_purge(&self.instance);
    }
}

/// Start `up` in the background; `piped` keeps its output for `wait_with_output`, otherwise
/// its stderr goes to a log file that a failing wait prints.
fn start(dep: &Path, inst: &str, json: &Path, piped: bool) -> Guard {
    let log = dep.with_extension("log");
    let mut cmd = up(dep, inst, json);
    if piped {
        cmd.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
    } else {
        cmd.stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap());
    }
    Guard {
        child: Some(cmd.spawn().unwrap()),
        instance: inst.to_string(),
        log: (!piped).then_some(log),
    }
}

impl Guard {
    /// Wait for a health message of `process` satisfying `f`; fail with up's log if up exits.
    fn health(
        &mut self,
        process: shared_types::Process,
        timeout: Duration,
        f: impl Fn(&shared_types::Health) -> bool,
    ) -> shared_types::Health {
        let bus = ipc::Bus::open(&self.instance, &format!("probe-{}", std::process::id())).unwrap();
        let mut inbox = bus
            .inbox::<shared_types::Health>(shared_types::Topic::Health)
            .unwrap()
            .unordered();
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(c) = self.child.as_mut() {
                if let Ok(Some(status)) = c.try_wait() {
                    let mut log = self
                        .log
                        .as_ref()
                        .and_then(|p| std::fs::read_to_string(p).ok())
                        .unwrap_or_default();
                    if let Some(mut e) = c.stderr.take() {
                        use std::io::Read;
                        let _ = e.read_to_string(&mut log);
                    }
                    panic!("up exited early ({status}) waiting for {process:?} health:\n{log}");
                }
            }
            if Instant::now() >= deadline {
                let log = self
                    .log
                    .as_ref()
                    .and_then(|p| std::fs::read_to_string(p).ok())
                    .unwrap_or_default();
                panic!("no matching health from {process:?} within {timeout:?}; up's log:\n{log}");
            }
            if let ipc::Received::Message(h) = inbox.wait_next(Duration::from_millis(200)).unwrap()
            {
                if h.process == process as u32 && f(&h) {
                    return h;
                }
            }
        }
    }
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn axis(v: &serde_json::Value, a: &str, m: &str) -> f64 {
    v["runs"][0]["metrics"][a][m].as_f64().unwrap()
}

/// Lockstep multi-process and in-process runs of one scenario compute the same numbers.
/// Tolerance: 1e-9 (m, m s) — the processes run the same library calls on bit-identical
/// inputs, so in practice the results are equal to the last bit.
#[test]
fn lockstep_processes_equal_the_in_process_run() {
    let _serial = serial();
    let dep = deployment(
        "equiv",
        "lockstep",
        "law = \"BS\"\nduration_s = 15.0\ntrajectory = { kind = \"circular\" }\n[disturbances]\nwind = { mean_ned_m_s = [4.0, 0.0, 0.0], turbulence_w20_kt = 15.0, seed = 3 }\n",
    );
    let (_, v) = run_up(&dep, &instance("equiv"));
    // A clean exit leaves no iceoryx2 file of the instance behind (shared memory, node and
    // service files; before, its node-id segment stayed in /dev/shm, one per instance).
    let prefix = shared_types::iceoryx2_prefix(&instance("equiv"));
    let mut left = Vec::new();
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/nodes",
        "/tmp/iceoryx2/services",
    ] {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.starts_with(&prefix) {
                left.push(format!("{dir}/{n}"));
            }
        }
    }
    assert!(left.is_empty(), "left behind: {left:?}");
    let d = Deployment::load(&dep).unwrap();
    let (inproc, _) = flight::sim::run(&d.scenario, None);
    for (i, a) in ["x", "y", "z"].iter().enumerate() {
        let m = inproc.metrics.axis(i);
        for (name, want) in [
            ("mae", m.mae),
            ("iae", m.iae),
            ("max", m.max),
            ("rms", m.rms),
        ] {
            let got = axis(&v, a, name);
            assert!(
                (got - want).abs() <= 1e-9,
                "{a}.{name}: processes {got} vs in-process {want}"
            );
        }
    }
    assert_eq!(v["completed"], true);
}

#[test]
fn lockstep_with_the_fusing_estimator_equals_the_in_process_run() {
    let _serial = serial();
    let dep = deployment(
        "equiv-cf",
        "lockstep",
        "law = \"SM\"\nestimator = \"complementary\"\nduration_s = 15.0\ntrajectory = { kind = \"circular\" }\n",
    );
    let (_, v) = run_up(&dep, &instance("equiv-cf"));
    let d = Deployment::load(&dep).unwrap();
    let (inproc, _) = flight::sim::run(&d.scenario, None);
    for (i, a) in ["x", "y", "z"].iter().enumerate() {
        let m = inproc.metrics.axis(i);
        for (name, want) in [("mae", m.mae), ("iae", m.iae), ("rms", m.rms)] {
            let got = axis(&v, a, name);
            assert!(
                (got - want).abs() <= 1e-9,
                "{a}.{name}: processes {got} vs in-process {want}"
            );
        }
    }
    let e = inproc.estimation.unwrap();
    let got = v["runs"][0]["estimation"]["position_rms_m"]
        .as_f64()
        .unwrap();
    assert!((got - e.position_rms_m).abs() <= 1e-9);
    // A few millimetres of position error with motion capture at 50 Hz, 20 ms late.
    assert!(e.position_rms_m < 0.02 && e.attitude_rms_deg < 1.0, "{e:?}");
}

#[test]
fn hover_and_circle_fly_from_up_and_converge() {
    let _serial = serial();
    for (name, traj) in [("hover", "hover"), ("circle", "circular")] {
        let dep = deployment(
            name,
            "lockstep",
            &format!("law = \"PID\"\nduration_s = 20.0\ntrajectory = {{ kind = \"{traj}\" }}\n"),
        );
        let (o, v) = run_up(&dep, &instance(name));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(stdout.contains("Process health"), "{stdout}");
        let r = &v["runs"][0];
        assert_eq!(r["diverged"], false);
        assert_eq!(r["trajectory"], traj);
        // PID settles in altitude within the 5% band, and tracks to centimetres.
        assert!(!r["metrics"]["z"]["st"].is_null(), "{r}");
        for a in ["x", "y", "z"] {
            assert!(
                axis(&v, a, "mae") < 0.1,
                "{name} {a} MAE {}",
                axis(&v, a, "mae")
            );
        }
        // The --json summary: compare's run format plus a health object per process.
        for p in [
            "hil_bridge",
            "estimator",
            "position_control",
            "attitude_control",
        ] {
            let h = &v["health"][p];
            assert!(h["iterations"].as_u64().unwrap() > 0, "{p}: {h}");
            assert!(h["rss_mib"].as_f64().unwrap() > 0.0);
            assert!(h.get("period_p99_us").is_some() && h.get("deadline_misses").is_some());
        }
    }
}

#[test]
fn two_deployments_side_by_side_do_not_interfere() {
    let _serial = serial();
    let a = deployment(
        "side-a",
        "lockstep",
        "law = \"PD\"\nduration_s = 20.0\ntrajectory = { kind = \"hover\" }\n",
    );
    let b = deployment(
        "side-b",
        "lockstep",
        "law = \"SM\"\nduration_s = 20.0\ntrajectory = { kind = \"circular\" }\n",
    );
    let (ia, ib) = (instance("side-a"), instance("side-b"));
    let ja = a.with_extension("json");
    let jb = b.with_extension("json");
    use std::process::Stdio;
    let ca = up(&a, &ia, &ja)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let cb = up(&b, &ib, &jb)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut ga = Guard {
        child: Some(ca),
        instance: ia,
        log: None,
    };
    let mut gb = Guard {
        child: Some(cb),
        instance: ib,
        log: None,
    };
    let oa = ga.child.take().unwrap().wait_with_output().unwrap();
    let ob = gb.child.take().unwrap().wait_with_output().unwrap();
    assert!(oa.status.success() && ob.status.success());
    // Each equals its own in-process run: nothing crossed over.
    for (dep, json) in [(&a, &ja), (&b, &jb)] {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
        let d = Deployment::load(dep).unwrap();
        let (r, _) = flight::sim::run(&d.scenario, None);
        assert_eq!(v["runs"][0]["law"], r.law.name());
        assert!((axis(&v, "z", "mae") - r.metrics.z.mae).abs() <= 1e-9);
        assert!((axis(&v, "y", "iae") - r.metrics.y.iae).abs() <= 1e-9);
    }
}

#[test]
fn a_second_up_after_a_killed_one_starts_cleanly() {
    let _serial = serial();
    let dep = deployment(
        "killed",
        "realtime",
        "law = \"PID\"\nduration_s = 600.0\ntrajectory = { kind = \"hover\" }\n",
    );
    let inst = instance("killed");
    let json = dep.with_extension("json");
    let mut g = start(&dep, &inst, &json, false);
    // Running: every process of the instance has a live node.
    wait_until("the stack to start", Duration::from_secs(30), || {
        ipc::Bus::live_nodes(&inst)
            .map(|n| n.len() >= 5)
            .unwrap_or(false)
    });
    // SIGKILL the supervisor and every process: nothing cleans up after itself.
    let nodes = ipc::Bus::live_nodes(&inst).unwrap();
    if let Some(mut c) = g.child.take() {
        c.kill().unwrap();
        c.wait().unwrap();
    }
    for (_, pid) in &nodes {
        unsafe {
            libc::kill(pid.unwrap(), libc::SIGKILL);
        }
    }
    wait_until("the killed nodes to die", Duration::from_secs(10), || {
        ipc::Bus::live_nodes(&inst)
            .map(|n| n.is_empty())
            .unwrap_or(false)
    });
    // The same instance again, lockstep and short: it must clean the dead nodes and fly.
    let dep2 = deployment(
        "killed2",
        "lockstep",
        "law = \"PID\"\nduration_s = 5.0\ntrajectory = { kind = \"hover\" }\n",
    );
    let (o, v) = run_up(&dep2, &inst);
    assert_eq!(v["completed"], true);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("removed the stale resources"), "{stderr}");
    assert!(ipc::Bus::live_nodes(&inst).unwrap().is_empty());
}

fn refused(flight: &str, head: &str) -> String {
    let p = tmp("bad").join(format!("{}.toml", flight.len() + head.len()));
    std::fs::write(&p, format!("{head}\n[flight]\n{}\n", nest(flight))).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .arg("up")
        .arg("--deployment")
        .arg(&p)
        .arg("--instance")
        .arg(instance("bad"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "must be refused");
    assert!(
        ipc::Bus::live_nodes(&instance("bad")).unwrap().is_empty(),
        "nothing started"
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The pids whose parent is `pid`.
fn children_of(pid: i32) -> Vec<i32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter(|&c| runtime::proc_stat(c).is_some_and(|(_, ppid)| ppid == pid))
        .collect()
}

fn cmdline(pid: i32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            String::from_utf8_lossy(&b)
                .replace('\0', " ")
                .trim()
                .to_string()
        })
        .unwrap_or_default()
}

/// Whether `pid` exists and is not a zombie.
fn running(pid: i32) -> bool {
    runtime::proc_stat(pid).is_some_and(|(state, _)| state != 'Z' && state != 'X')
}

#[test]
fn bad_deployments_are_refused_before_anything_starts() {
    let _serial = serial();
    let procs =
        "processes = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]";
    let good = "law = \"PID\"\ntrajectory = { kind = \"hover\" }";
    let e = refused(good, "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"mpc\"]");
    assert!(e.contains("processes[4]") && e.contains("mpc"), "{e}");
    let e = refused(
        "law = \"LQR\"\ntrajectory = { kind = \"hover\" }",
        &format!("mode = \"lockstep\"\n{procs}"),
    );
    assert!(e.contains("flight.law") && e.contains("LQR"), "{e}");
    let e = refused(
        &format!("{good}\nvehicle = \"blimp\""),
        &format!("mode = \"lockstep\"\n{procs}"),
    );
    assert!(e.contains("flight.vehicle"), "{e}");
    let e = refused(
        &format!("{good}\n[rates]\nattitude_hz = 100\nposition_hz = 250"),
        &format!("mode = \"lockstep\"\n{procs}"),
    );
    assert!(
        e.contains("flight.rates.position_hz"),
        "inner loop slower than the outer: {e}"
    );
    let e = refused(
        &format!("{good}\n[rates]\nplant_hz = 1000\nattitude_hz = 2000"),
        &format!("mode = \"lockstep\"\n{procs}"),
    );
    assert!(
        e.contains("flight.rates.attitude_hz"),
        "rate above the plant's: {e}"
    );
    let e = refused(good, &format!("mode = \"lockstep\"\n{procs}\ncolour = 3"));
    assert!(e.contains("colour"), "{e}");
    let e = refused(good, &format!("mode = \"warp\"\n{procs}"));
    assert!(e.contains("warp"), "{e}");
    let e = refused(
        good,
        &format!("mode = \"lockstep\"\n{procs}\ndue_poll = {{ lead_us = 10, window_us = 50 }}"),
    );
    assert!(e.contains("due_poll") && e.contains("realtime"), "{e}");
    let e = refused(
        good,
        &format!("mode = \"lockstep\"\ntransport = \"carrier-pigeon\"\n{procs}"),
    );
    assert!(e.contains("carrier-pigeon"), "{e}");
    // [scheduling]: names a process, bounded priorities, real time only, CPUs this machine has.
    // Each case: the deployment's head, what the error names, and why.
    let rt = format!("mode = \"realtime\"\n{procs}\n[scheduling]");
    let lockstep = format!("mode = \"lockstep\"\n{procs}\n[scheduling]");
    let polling = format!(
        "mode = \"realtime\"\n{procs}\ndue_poll = {{ lead_us = 10, window_us = 50 }}\n[scheduling]"
    );
    let fifo = "scheduling.estimator.fifo_priority";
    let cases = [
        (
            &rt,
            "mpc = { cpus = [0] }",
            "scheduling.mpc",
            "unknown process",
        ),
        (&rt, "estimator = { fifo_priority = 0 }", fifo, "[1, 99]"),
        (&rt, "estimator = { fifo_priority = 100 }", fifo, "[1, 99]"),
        (&rt, "estimator = { fifo_priority = 300 }", fifo, "[1, 99]"),
        (&rt, "estimator = { fifo_priority = -1 }", fifo, "[1, 99]"),
        (
            &lockstep,
            "estimator = { fifo_priority = 20 }",
            fifo,
            "realtime",
        ),
        (
            &polling,
            "estimator = { fifo_priority = 20 }",
            fifo,
            "due_poll",
        ),
        (&rt, "estimator = { nice = 3 }", "nice", "unknown field"),
        (
            &rt,
            "estimator = { cpus = [0, 0] }",
            "scheduling.estimator.cpus[1]",
            "twice",
        ),
        (
            &rt,
            "estimator = { cpus = [-1] }",
            "scheduling.estimator.cpus[0]",
            "out of range",
        ),
        (
            &rt,
            "estimator = { cpus = [1024] }",
            "scheduling.estimator.cpus[0]",
            "out of range",
        ),
        (
            &rt,
            "hil_bridge = { cpus = [1000] }",
            "scheduling.hil_bridge.cpus[0]",
            "not available",
        ),
    ];
    for (head, entry, field, why) in cases {
        let e = refused(good, &format!("{head}\n{entry}"));
        assert!(e.contains(field) && e.contains(why), "{entry}: {e}");
    }
    // keep_awake: real time only, CPUs in range, once each, and this machine's.
    for (mode, cpus, field, why) in [
        ("lockstep", "[0]", "keep_awake[0]", "realtime"),
        ("realtime", "[0, 0]", "keep_awake[1]", "twice"),
        ("realtime", "[-1]", "keep_awake[0]", "out of range"),
        ("realtime", "[1000]", "keep_awake[0]", "not available"),
        ("realtime", "\"all\"", "keep_awake", "invalid type"),
    ] {
        let e = refused(
            good,
            &format!("mode = \"{mode}\"\n{procs}\nkeep_awake = {cpus}"),
        );
        assert!(e.contains(field) && e.contains(why), "{cpus}: {e}");
    }
}

/// `[scheduling]` is applied by every process to itself: its CPU affinity always, SCHED_FIFO
/// where this user may use it; where it may not, `up` refuses before starting anything.
#[test]
fn scheduling_is_applied_to_every_process() {
    let _serial = serial();
    let cpu = *runtime::sched::available_cpus().unwrap().last().unwrap();
    // One decision for all four: SCHED_FIFO at the highest priority used here.
    let fifo = runtime::sched::fifo_permitted(40);
    let prio = |p: u8| {
        if fifo {
            format!(", fifo_priority = {p}")
        } else {
            String::new()
        }
    };
    let p = tmp("sched").join("d.toml");
    std::fs::write(
        &p,
        format!(
            "mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\nkeep_awake = [{cpu}]\n[scheduling]\nhil_bridge = {{ cpus = [{cpu}]{} }}\nattitude_control = {{ cpus = [{cpu}]{} }}\nestimator = {{ cpus = [{cpu}]{} }}\nposition_control = {{ cpus = [{cpu}]{} }}\n[flight]\nlaw = \"PID\"\nduration_s = 600.0\ntrajectory = {{ kind = \"hover\" }}\n",
            prio(40),
            prio(30),
            prio(20),
            prio(10)
        ),
    )
    .unwrap();
    let inst = instance("sched");
    let mut g = start(&p, &inst, &p.with_extension("json"), false);
    g.health(
        shared_types::Process::AttitudeControl,
        Duration::from_secs(30),
        |h| h.iterations > 100,
    );
    let want = [
        ("hil_bridge", 40),
        ("attitude_control", 30),
        ("estimator", 20),
        ("position_control", 10),
    ];
    let nodes = ipc::Bus::live_nodes(&inst).unwrap();
    for (name, p) in want {
        let pid = nodes
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, pid)| *pid)
            .unwrap_or_else(|| panic!("{name} not running: {nodes:?}"));
        let (policy, got, cpus) = runtime::sched::of_pid(pid).unwrap();
        assert_eq!(cpus, cpu.to_string(), "{name}: CPU affinity");
        if fifo {
            assert_eq!(
                (policy, got),
                (libc::SCHED_FIFO, p),
                "{name}: SCHED_FIFO {p}"
            );
        } else {
            assert_eq!(policy, libc::SCHED_OTHER, "{name}");
        }
    }
    // `status` shows it.
    let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .args(["status", "--instance", &inst])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let line = out
        .lines()
        .find(|l| l.trim_start().starts_with("attitude_control"))
        .unwrap_or_else(|| panic!("no attitude_control in status:\n{out}"));
    let want = if fifo {
        format!("fifo 30 cpu {cpu}")
    } else {
        format!("other cpu {cpu}")
    };
    assert!(line.ends_with(&want), "status shows `{want}`: {line}");
    // The supervisor itself keeps the default scheduling.
    let sup = g.child.as_ref().unwrap().id() as i32;
    let (policy, _, _) = runtime::sched::of_pid(sup).unwrap();
    assert_eq!(policy, libc::SCHED_OTHER);
    // Real time: every control process runs with (at most) 1 ns of timer slack, not 50 µs.
    for name in [
        "hil_bridge",
        "attitude_control",
        "estimator",
        "position_control",
    ] {
        let pid = nodes.iter().find(|(n, _)| n == name).and_then(|(_, p)| *p);
        let slack = std::fs::read_to_string(format!("/proc/{}/timerslack_ns", pid.unwrap()));
        // (A SCHED_FIFO thread has none: the kernel reports 0.)
        let slack: u64 = slack.unwrap().trim().parse().unwrap();
        assert!(slack <= 1, "{name}: timer slack {slack} ns");
    }
    // keep_awake: the supervisor's spinner on that CPU, at SCHED_IDLE (it yields to all).
    let spinner = children_of(sup)
        .into_iter()
        .find(|&c| cmdline(c).ends_with(&format!("load awake {cpu}")))
        .unwrap_or_else(|| panic!("no keep_awake spinner among {:?}", children_of(sup)));
    let (policy, _, cpus) = runtime::sched::of_pid(spinner).unwrap();
    assert_eq!((policy, cpus), (libc::SCHED_IDLE, cpu.to_string()));
    // The supervisor SIGKILLed (the guard's drop): the spinner dies with it.
    drop(g);
    wait_until("the spinner to end", Duration::from_secs(10), || {
        !running(spinner)
    });
    if !fifo {
        // Not permitted here: asking for it is refused before anything starts.
        let e = refused(
            "law = \"PID\"\ntrajectory = { kind = \"hover\" }",
            "mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[scheduling]\nestimator = { fifo_priority = 20 }",
        );
        assert!(
            e.contains("scheduling.estimator.fifo_priority") && e.contains("not permitted"),
            "{e}"
        );
    } else if unsafe { libc::geteuid() } == 0 && Path::new("/usr/bin/setpriv").exists() {
        // Permitted here as root: without CAP_SYS_NICE (as in a default container) it is not.
        let p = tmp("sched").join("nocap.toml");
        std::fs::write(&p, "mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[scheduling]\nestimator = { fifo_priority = 20 }\n[flight]\nlaw = \"PID\"\ntrajectory = { kind = \"hover\" }\n").unwrap();
        let o = Command::new("/usr/bin/setpriv")
            .args(["--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"])
            .arg(env!("CARGO_BIN_EXE_quadstack"))
            .arg("up")
            .arg("--deployment")
            .arg(&p)
            .arg("--instance")
            .arg(instance("nocap"))
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "must be refused: {e}");
        assert!(
            e.contains("scheduling.estimator.fifo_priority") && e.contains("not permitted"),
            "{e}"
        );
        assert!(ipc::Bus::live_nodes(&instance("nocap")).unwrap().is_empty());
    } else {
        eprintln!(
            "SCHED_FIFO is permitted here and cannot be dropped: its refusal is not exercised"
        );
    }
}

/// The shipped retune scenario (a gain change, a law switch, a new trajectory, a landing)
/// flown by the lockstep stack, its changes sent as messages: equal to the in-process `sim`.
#[test]
fn the_lockstep_stack_flies_the_retune_scenario_equal_to_sim() {
    let _serial = serial();
    let text = std::fs::read_to_string(root().join("configs/scenarios/retune.toml")).unwrap();
    let flight: String = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            if l == "[[changes]]" {
                "[[flight.changes]]"
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let p = tmp("retune").join("d.toml");
    std::fs::write(
        &p,
        format!("mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\n{flight}\n"),
    )
    .unwrap();
    let d = Deployment::load(&p).unwrap();
    assert_eq!(d.scenario.changes.len(), 4);
    let (inproc, _) = flight::sim::run(&d.scenario, None);
    let (_, v) = run_up(&p, &instance("retune"));
    for a in ["x", "y", "z"] {
        for m in ["mae", "iae", "max", "rms"] {
            let got = axis(&v, a, m);
            let want = serde_json::to_value(inproc.metrics).unwrap()[a][m]
                .as_f64()
                .unwrap();
            assert!(
                (got - want).abs() < 1e-9,
                "{a} {m}: stack {got} vs sim {want}"
            );
        }
    }
    let h = &v["health"]["position_control"];
    assert_eq!(h["changes_applied"], 4);
    assert_eq!(h["changes_refused"], 0);
    assert_eq!(
        v["runs"][0]["effort"]["thrust_min_n"], 0.0,
        "landed: motors off"
    );
}

#[test]
fn a_deployment_without_a_producer_for_a_needed_topic_is_refused() {
    let _serial = serial();
    let e = refused(
        "law = \"PID\"\ntrajectory = { kind = \"hover\" }",
        "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"position_control\", \"attitude_control\"]",
    );
    assert!(
        e.contains("processes") && e.contains("`state`") && e.contains("attitude_control"),
        "{e}"
    );
}

/// A machine's secrets (the ground link's password dictionary, its TLS files, the MAVLink
/// signing key) are not needed to load a deployment — `gains check --deployment` reads the
/// shipped companion deployment anywhere — but `up` starts nothing while one is missing, and
/// names it.
#[test]
fn a_missing_secret_is_not_needed_to_load_but_up_starts_nothing_without_it() {
    let _serial = serial();
    let companion =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/deployments/px4-companion.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .args(["gains", "check", "--deployment"])
        .arg(&companion)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let missing = tmp("secrets").join("users.txt");
    let _ = std::fs::remove_file(&missing);
    let e = refused(
        "law = \"PID\"\ntrajectory = { kind = \"hover\" }",
        &format!(
            "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"ground_link\"]\n\
             [ground_link]\nlisten = \"tcp/127.0.0.1:7447\"\nusrpwd_dictionary = \"{}\"",
            missing.display()
        ),
    );
    assert!(
        e.contains("ground_link.usrpwd_dictionary") && e.contains("no such file"),
        "{e}"
    );
}

#[test]
fn px4_deployments_with_a_wrong_shape_or_link_are_refused() {
    let _serial = serial();
    // A flight that loads on a link to PX4: SIH's vehicle file (its rate loop identified),
    // the gains and k3 derived for it.
    let root = root().display().to_string();
    let sih = format!(
        "vehicle = \"{root}/configs/vehicles/px4-sih-quadx.toml\"\ngains_file = \"{root}/configs/gains/px4-sih.toml\"\nattitude_gains = {{ k3 = 3.04 }}"
    );
    let good = &format!("{sih}\nlaw = \"PID\"\ntrajectory = {{ kind = \"hover\" }}");
    let px4 = "processes = [\"mavlink_bridge\", \"position_control\", \"attitude_control\"]";
    let link = "[mavlink]\nconnection = \"udpin:0.0.0.0:14540\"";
    // (the deployment's head, what the error names)
    let cases = [
        // PX4's estimate is the state: an estimator would be a second producer.
        (
            format!("mode = \"realtime\"\nprocesses = [\"mavlink_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n{link}"),
            "both estimator and mavlink_bridge write `state`",
        ),
        (
            format!("mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"mavlink_bridge\", \"position_control\", \"attitude_control\"]\n{link}"),
            "two plant sides",
        ),
        (format!("mode = \"lockstep\"\n{px4}\n{link}"), "mode"),
        (format!("mode = \"realtime\"\n{px4}"), "[mavlink] section"),
        (
            format!("mode = \"realtime\"\n{px4}\n[mavlink]\nconnection = \"bluetooth:1\""),
            "unknown scheme `bluetooth`",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n[mavlink]\nconnection = \"serial:/dev/ttyACM0:fast\""),
            "baud rate `fast`",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n[mavlink]\nconnection = \"udpin:nowhere\""),
            "mavlink.connection",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nsetpoint_hz = 20.0"),
            "mavlink.setpoint_hz",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nhover_thrust = nan"),
            "mavlink.hover_thrust",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nlink_timeout_s = 2.0"),
            "mavlink.link_timeout_s",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nsystem_id = 0"),
            "mavlink.system_id",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nsigning_key = \"/nonexistent/key\""),
            "mavlink.signing_key",
        ),
        (
            format!("mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n{link}"),
            "without mavlink_bridge",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\non_failsafe = \"hover\""),
            "on_failsafe",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n[mavlink]\nconnection = \"serial:/dev/ttyACM0:921600\"\narm = true"),
            "mavlink.arm: true is refused on a serial link",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nexcite_rad_s = 2.0"),
            "mavlink.excite_rad_s: must be in (0, 1] rad/s",
        ),
        (
            format!("mode = \"realtime\"\n{px4}\n{link}\nexcite_rad_s = 0.5\ninterface = \"attitude\""),
            "mavlink.excite_rad_s: excites the rate setpoints, and the attitude interface sends none",
        ),
    ];
    for (head, names) in cases {
        let e = refused(good, &head);
        assert!(e.contains(names), "{head}\n=> {e}");
    }
    let e = refused(
        &format!("{good}\nestimator = \"complementary\""),
        &format!("mode = \"realtime\"\n{px4}\n{link}"),
    );
    assert!(e.contains("flight.estimator"), "{e}");
    // The laws never fly PX4's rate loop on a guess: a vehicle whose loop is not identified
    // is refused, unless the flight (the one that identifies it) states a bound and its gains
    // keep the margins there; a bound beside an identified loop, or the built-in plant's
    // rate loop on a link to PX4, is refused too.
    let head = format!("mode = \"realtime\"\n{px4}\n{link}");
    let iris = "law = \"PID\"\ntrajectory = { kind = \"hover\" }";
    let bound = "px4_rate_loop_bound = { delay_s = 0.05, tau_s = 0.07 }";
    for (flight, names) in [
        (
            iris.to_string(),
            vec![
                "flight.vehicle",
                "iris has no [px4_rate_loop]",
                "px4 derive",
            ],
        ),
        // The shipped gains and k3 do not keep the margins in the bound's loop.
        (
            format!("{iris}\n{bound}"),
            vec![
                "flight.gains",
                "50 ms dead time, 70 ms lag: a stated bound, not identified",
            ],
        ),
        (
            format!("{good}\n{bound}"),
            vec![
                "flight.px4_rate_loop_bound",
                "px4-sih-quadx's rate loop is identified",
            ],
        ),
        (
            format!("{iris}\npx4_rate_loop_bound = {{ delay_s = nan, tau_s = 0.07 }}"),
            vec!["flight.px4_rate_loop_bound.delay_s"],
        ),
        (
            format!("{good}\nrate_loop = \"plant\""),
            vec![
                "flight.rate_loop",
                "PX4's rate controller executes the rates",
            ],
        ),
    ] {
        let e = refused(&flight, &head);
        for n in names {
            assert!(e.contains(n), "{flight}\n=> {e}");
        }
    }
}

#[test]
fn px4_simulator_deployments_with_a_wrong_shape_or_setting_are_refused() {
    let _serial = serial();
    let good = "law = \"PID\"\ntrajectory = { kind = \"hover\" }";
    let sim = "mode = \"lockstep\"\nprocesses = [\"px4_sim\"]";
    let cases = [
        // PX4 estimates and controls: quadstack's chain would have no state to read.
        (
            "mode = \"lockstep\"\nprocesses = [\"px4_sim\", \"position_control\", \"attitude_control\"]".to_string(),
            "has no producer",
        ),
        (
            "mode = \"lockstep\"\nprocesses = [\"px4_sim\", \"hil_bridge\"]".to_string(),
            "two plant sides",
        ),
        (
            format!("{sim}\n[hil]\nlisten = \"udpin:0.0.0.0:4560\""),
            "use tcpin:HOST:PORT",
        ),
        (
            format!("{sim}\n[hil]\nsensor_hz = 300.0"),
            "does not divide the plant rate",
        ),
        (format!("{sim}\n[hil]\ngps_hz = 0.0"), "hil.gps_hz"),
        (format!("{sim}\n[hil]\ngps_hz = nan"), "hil.gps_hz"),
        (
            format!("{sim}\n[hil]\nhome = {{ lat_deg = 91.0, lon_deg = 8.5, alt_m = 488.0 }}"),
            "hil.home.lat_deg",
        ),
        (
            format!("{sim}\n[hil]\nmag_field_gauss = [0.0, 0.0, 0.0]"),
            "hil.mag_field_gauss",
        ),
        (
            format!("{sim}\n[hil]\noffboard = \"carrier-pigeon:1\""),
            "hil.offboard",
        ),
        (format!("{sim}\n[hil]\nsetpoint_hz = 50.0"), "set `offboard` too"),
        (
            format!("{sim}\n[hil]\npx4 = \"/nonexistent/px4\""),
            "hil.px4",
        ),
        (format!("{sim}\n[hil]\nbogus = 1"), "bogus"),
        (
            "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[hil]\nsensor_hz = 250.0".to_string(),
            "without px4_sim",
        ),
    ];
    for (head, names) in cases {
        let e = refused(good, &head);
        assert!(e.contains(names), "{head}\n=> {e}");
    }
    let e = refused(&format!("{good}\nestimator = \"complementary\""), sim);
    assert!(e.contains("flight.estimator"), "{e}");
    let e = refused(
        &format!("{good}\nplant = {{ ideal_actuators = true }}"),
        sim,
    );
    assert!(e.contains("ideal_actuators"), "{e}");
    // The shipped one: defaults filled in, the offboard link set.
    let d = Deployment::load(&root().join("configs/deployments/px4-hil.toml")).unwrap();
    let h = d.hil.unwrap();
    assert_eq!(h.listen.port(), 4560);
    assert_eq!(h.sensor_substeps(d.scenario.rates.plant_hz), 4);
    assert!(h.offboard.is_some());
}

#[test]
fn every_shipped_deployment_loads() {
    let _serial = serial();
    for e in std::fs::read_dir(root().join("configs/deployments")).unwrap() {
        let p = e.unwrap().path();
        Deployment::load(&p).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn bad_payloads_are_refused_by_the_consumer_and_counted_in_health() {
    let _serial = serial();
    use ipc::convert::state_to_msg;
    // Over iceoryx2 each topic has one producer (a blackboard), so an injector cannot join
    // `state` there; over UDP it can, and the consumers' boundary check is the same code
    // (ipc/tests/board.rs checks it on the iceoryx2 path).
    let dep = tmp("payload").join("d.toml");
    std::fs::write(
        &dep,
        "mode = \"realtime\"\ntransport = \"udp\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\nlaw = \"PID\"\nduration_s = 600.0\ntrajectory = { kind = \"hover\" }\n",
    )
    .unwrap();
    let inst = instance("payload");
    let json = dep.with_extension("json");
    let mut g = start(&dep, &inst, &json, false);
    // Flying: position_control reports health with iterations.
    g.health(
        shared_types::Process::PositionControl,
        Duration::from_secs(30),
        |h| h.iterations > 10,
    );
    let bus = ipc::Bus::open(&inst, &format!("injector-{}", std::process::id()))
        .unwrap()
        .with_link(Some(std::sync::Arc::new(ipc::udp::UdpLink::new(&inst))));
    let mut out = bus
        .outbox::<shared_types::VehicleState>(shared_types::Topic::State)
        .unwrap();
    let mut bad = state_to_msg(
        &vehicle::State::at_rest(nalgebra::Vector3::zeros()),
        u64::MAX / 2,
        0,
    );
    bad.p_ned_m[2] = f64::NAN;
    out.send(bad).unwrap();
    let mut old = state_to_msg(&vehicle::State::at_rest(nalgebra::Vector3::zeros()), 0, 0);
    old.seq = 4;
    out.send(old).unwrap();
    // A datagram of another type on `state`: the wire codec's header refuses it by name.
    let mut wrong = bus
        .sender::<shared_types::ActuatorCommand>(shared_types::Topic::State)
        .unwrap();
    wrong
        .post(&shared_types::ActuatorCommand {
            timestamp_ns: u64::MAX / 2,
            ..Default::default()
        })
        .unwrap();
    // All three refused (NaN; timestamp going backwards; wrong type) and counted; the
    // vehicle keeps flying.
    let h = g.health(
        shared_types::Process::PositionControl,
        Duration::from_secs(10),
        |h| h.rejected_inputs >= 3,
    );
    assert!(h.rejected_inputs >= 3);
    // A live change that fails validation is refused, counted with its reason, and changes
    // nothing; a valid one is applied and answered with a new version.
    // Gains travel by index in the law's gains (PID: kp, kd, ki, integral_limit_m_s2).
    let req = |index: usize, value: f64, id: u64| shared_types::GainsRequest {
        request_id: id,
        law: 1, // PID
        set: 1 << index,
        values: {
            let mut v = [0.0; shared_types::MAX_GAINS];
            v[index] = value;
            v
        },
        // Applied only before this (a request without one is refused naming deadline_ns).
        deadline_ns: shared_types::monotonic_ns() + 30_000_000_000,
        ..Default::default()
    };
    let mut results = bus
        .inbox::<shared_types::ChangeResult>(shared_types::Topic::ChangeResult)
        .unwrap()
        .unordered();
    let mut gains = bus
        .outbox::<shared_types::GainsRequest>(shared_types::Topic::Gains)
        .unwrap();
    wait_until(
        "position_control to read gains",
        Duration::from_secs(10),
        || gains.consumers() >= 1,
    );
    let index = |name: &str| {
        position_control::LawKind::Pid
            .gain_names()
            .iter()
            .position(|n| *n == name)
            .unwrap()
    };
    gains.send(req(index("kd"), f64::NAN, 7)).unwrap();
    // PID has four gains: index 9 is none of them.
    gains.send(req(9, 1.0, 8)).unwrap();
    gains.send(req(index("kp"), 6.0, 9)).unwrap();
    // No deadline, and one already past: refused naming deadline_ns, and expired.
    gains
        .send(shared_types::GainsRequest {
            deadline_ns: shared_types::DEADLINE_MISSING,
            ..req(index("kp"), 7.0, 10)
        })
        .unwrap();
    gains
        .send(shared_types::GainsRequest {
            deadline_ns: shared_types::monotonic_ns() - 1,
            ..req(index("kp"), 8.0, 11)
        })
        .unwrap();
    let mut answers = Vec::new();
    while answers.len() < 5 {
        match results.wait_next(Duration::from_secs(10)).unwrap() {
            ipc::Received::Message(r) => answers.push(r),
            other => panic!("no change result: {other:?}"),
        }
    }
    answers.sort_by_key(|r| r.request_id);
    assert_eq!(answers[0].accepted, 0);
    assert!(
        shared_types::text(&answers[0].reason).contains("kd"),
        "{}",
        shared_types::text(&answers[0].reason)
    );
    assert_eq!(answers[1].accepted, 0);
    assert!(
        shared_types::text(&answers[1].reason).contains("gains[9]"),
        "{}",
        shared_types::text(&answers[1].reason)
    );
    assert_eq!(answers[0].version, 0, "a refusal changes nothing");
    assert_eq!((answers[2].accepted, answers[2].version), (1, 1));
    let kp = answers[2].gains[..answers[2].count as usize]
        .iter()
        .find(|g| shared_types::text(&g.name) == "kp")
        .map(|g| g.value);
    assert_eq!(kp, Some(6.0), "the applied gains are echoed");
    assert_eq!(answers[3].accepted, shared_types::CHANGE_REFUSED);
    assert!(
        shared_types::text(&answers[3].reason).starts_with("deadline_ns: missing"),
        "{}",
        shared_types::text(&answers[3].reason)
    );
    assert_eq!(answers[4].accepted, shared_types::CHANGE_EXPIRED);
    assert_eq!(answers[4].version, 1, "nothing applied after the kp = 6");
    let h = g.health(
        shared_types::Process::PositionControl,
        Duration::from_secs(10),
        |h| h.changes_refused >= 4 && h.changes_applied >= 1,
    );
    assert!(
        shared_types::text(&h.last_refusal).contains("expired"),
        "{}",
        shared_types::text(&h.last_refusal)
    );
    let a = g.health(
        shared_types::Process::AttitudeControl,
        Duration::from_secs(10),
        |h| h.rejected_inputs >= 2,
    );
    assert!(a.iterations > 0);
}

/// Kill position_control mid-flight: the supervisor restarts it, the restarted process picks
/// the chain up again (its own iterations, and the setpoint's age at the attitude loop at
/// the end), and the flight completes.
///
/// Real time on two shared cores (under clippy-driver in CI, 0.7-0.9× speed): how long the
/// restart takes is the machine's, not the stack's, so nothing here is a timing figure. The
/// flight is 10 s and the kill comes early (after 20 position-loop iterations, ~0.2 s), so
/// however slow the restart, the new process has seconds to fly; the bounds say only that it
/// did fly (any iteration of its own) and that its setpoints were fresh at the end (under
/// 0.5 s, where one that never came back would leave the attitude loop a setpoint seconds
/// old).
fn restart_over(transport: &str) {
    let _serial = serial();
    let p = tmp(&format!("restart-{transport}")).join("d.toml");
    std::fs::write(
        &p,
        format!("mode = \"realtime\"\ntransport = \"{transport}\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\nlaw = \"PID\"\nduration_s = 10.0\ntrajectory = {{ kind = \"hover\" }}\n[flight.rates]\nplant_hz = 1000\nattitude_hz = 500\nposition_hz = 100\n"),
    )
    .unwrap();
    let inst = instance(&format!("restart-{transport}"));
    let json = p.with_extension("json");
    let mut g = start(&p, &inst, &json, true);
    g.health(
        shared_types::Process::PositionControl,
        Duration::from_secs(30),
        |h| h.iterations > 20,
    );
    let pid = ipc::Bus::live_nodes(&inst)
        .unwrap()
        .into_iter()
        .find(|(n, _)| n == "position_control")
        .and_then(|(_, p)| p)
        .expect("position_control is running");
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    let o = g.child.take().unwrap().wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{transport}: {stderr}");
    assert!(
        stderr.contains("position_control exited") && stderr.contains("restarting"),
        "{transport}: {stderr}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["completed"], true, "{transport}");
    let pos = &v["health"]["position_control"];
    assert_eq!(pos["restarts"], 1, "{transport}");
    // The restarted process (its counters are its own) ran the position loop ...
    assert!(
        pos["iterations"].as_u64().unwrap() > 0,
        "{transport}: the restarted position_control did not pick the chain up: {pos}\n{stderr}"
    );
    // ... and its setpoints reached the attitude loop to the end: younger than 0.5 s (a
    // generous bound; without the restarted process it would be seconds).
    let sp_age = v["health"]["attitude_control"]["input_age_us"][1]
        .as_f64()
        .unwrap();
    assert!(
        sp_age < 500_000.0,
        "{transport}: attitude's setpoint is {sp_age} µs old at the end"
    );
    assert_eq!(v["runs"][0]["diverged"], false, "{transport}: {stderr}");
}

#[test]
fn a_crashed_process_is_restarted_and_the_flight_completes() {
    restart_over("iceoryx2");
}

/// A position_control killed after the scenario's scripted changes were applied gets them
/// back when it is restarted (the supervisor keeps their publishers for the whole flight, and
/// the topics' history hands them to the new subscriber): it flies on with the changed gains
/// and trajectory instead of refusing to start ("only 0 of 2 scripted changes arrived",
/// three times, then no position loop at all).
#[test]
fn a_restarted_position_control_gets_the_scripted_changes_back() {
    let _serial = serial();
    let p = deployment(
        "restart-scripted",
        "lockstep",
        "law = \"PID\"\nduration_s = 5.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }\n\
         [[changes]]\nat_s = 1.0\ngains = { kp = 6.0 }\n\
         [[changes]]\nat_s = 2.0\ntrajectory = { kind = \"hover\", altitude_m = 2.5 }\n\
         [[faults]]\nkind = \"kill\"\nprocess = \"position_control\"\nat_s = 3.0\n",
    );
    let (o, v) = run_up(&p, &instance("restart-scripted"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(v["completed"], true, "{stderr}");
    let pos = &v["health"]["position_control"];
    assert_eq!(pos["restarts"], 1, "{pos}\n{stderr}");
    // The restarted process applied both again (its counters are its own).
    assert_eq!(pos["changes_applied"], 2, "{pos}\n{stderr}");
    assert_eq!(pos["changes_refused"], 0, "{pos}");
    assert!(stderr.contains("scripted changes given back"), "{stderr}");
    assert_eq!(v["runs"][0]["diverged"], false, "{stderr}");
}

/// The same over Zenoh: the restarted `zenoh_node` listens on its port again and reconnects
/// to the processes started before it; the later ones reconnect to it.
#[test]
fn a_crashed_process_is_restarted_over_zenoh_too() {
    restart_over("zenoh");
}

#[test]
fn status_lists_the_running_nodes_and_their_health() {
    let _serial = serial();
    let dep = deployment(
        "status",
        "realtime",
        "law = \"PID\"\nduration_s = 600.0\ntrajectory = { kind = \"hover\" }\n",
    );
    let inst = instance("status");
    let json = dep.with_extension("json");
    let mut g = start(&dep, &inst, &json, false);
    g.health(
        shared_types::Process::AttitudeControl,
        Duration::from_secs(30),
        |h| h.iterations > 100,
    );
    let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .args(["status", "--instance", &inst])
        .output()
        .unwrap();
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains(&format!("instance {inst}")), "{out}");
    for p in [
        "hil_bridge",
        "estimator",
        "position_control",
        "attitude_control",
        "supervisor",
    ] {
        assert!(out.contains(p), "{p} missing from status:\n{out}");
    }
    // Health columns are filled for the control processes (not "no health yet").
    let line = out
        .lines()
        .find(|l| l.trim_start().starts_with("attitude_control"))
        .unwrap();
    assert!(!line.contains("no health"), "{line}");
}

/// Lockstep over another transport: the transport carries bytes, so the flight is the same.
fn same_flight_over(transport: &str) {
    let _serial = serial();
    let p = tmp(transport).join("d.toml");
    std::fs::write(
        &p,
        format!("mode = \"lockstep\"\ntransport = \"{transport}\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\nlaw = \"PID\"\nduration_s = 5.0\ntrajectory = {{ kind = \"circular\" }}\n"),
    )
    .unwrap();
    let (o, v) = run_up(&p, &instance(transport));
    let d = Deployment::load(&p).unwrap();
    let (r, _) = flight::sim::run(&d.scenario, None);
    for (i, a) in ["x", "y", "z"].iter().enumerate() {
        let (got, want) = (axis(&v, a, "mae"), r.metrics.axis(i).mae);
        assert!(
            (got - want).abs() <= 1e-9,
            "{transport}: {a}.mae processes {got} vs in-process {want}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    assert_eq!(v["completed"], true);
}

#[test]
fn the_stack_over_udp_computes_the_same_flight() {
    same_flight_over("udp");
}

/// The processes are zenoh_transport's `zenoh_node` (built by `cargo test --workspace` because
/// zenoh_transport has integration tests); the flight is the same as in-process.
#[test]
fn the_stack_over_zenoh_computes_the_same_flight() {
    same_flight_over("zenoh");
}

/// A `kill` and a `stop` of the ground link (a process with no plant step of its own) really
/// happen: the supervisor raises them at their flight time, restarts the killed one and
/// continues the stopped one; the flight completes.
#[test]
fn the_ground_link_is_killed_and_stopped_when_the_faults_say() {
    let _serial = serial();
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let p = tmp("gl-faults").join("d.toml");
    std::fs::write(
        &p,
        format!(
            "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"ground_link\"]\n\
             [ground_link]\nlisten = \"tcp/127.0.0.1:{port}\"\n\
             [[faults]]\nkind = \"kill\"\nprocess = \"ground_link\"\nat_s = 2.0\n\
             [[faults]]\nkind = \"stop\"\nprocess = \"ground_link\"\nat_s = 5.0\nduration_s = 0.5\n\
             [flight]\nlaw = \"PID\"\nduration_s = 8.0\ntrajectory = {{ kind = \"hover\" }}\n"
        ),
    )
    .unwrap();
    let (o, v) = run_up(&p, &instance("gl-faults"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("fault injected: SIGKILL of ground_link")
            && stderr.contains("fault injected: SIGSTOP of ground_link"),
        "{stderr}"
    );
    assert_eq!(v["completed"], true, "{stderr}");
    assert_eq!(v["health"]["ground_link"]["restarts"], 1, "{stderr}");
}

#[test]
fn a_missing_process_binary_starts_nothing_and_leaves_nothing() {
    // hil_bridge, the process started last, is missing; the others are stand-ins that leave a
    // mark when they are started at all.
    let dep = deployment(
        "missing-bin",
        "lockstep",
        "vehicle = \"iris\"\nlaw = \"PID\"\nduration_s = 2.0\ntrajectory = { kind = \"hover\" }",
    );
    let dir = tmp("missing-bin");
    let bins = dir.join("bin");
    let marks = dir.join("started");
    let _ = std::fs::remove_dir_all(&marks);
    std::fs::create_dir_all(&bins).unwrap();
    std::fs::create_dir_all(&marks).unwrap();
    for b in ["estimator", "position_control", "attitude_control"] {
        let script = bins.join(b);
        std::fs::write(
            &script,
            format!("#!/bin/sh\ntouch '{}'\n", marks.join(b).display()),
        )
        .unwrap();
        std::fs::set_permissions(&script, std::os::unix::fs::PermissionsExt::from_mode(0o755))
            .unwrap();
    }
    let _ = std::fs::remove_file(bins.join("hil_bridge"));
    let inst = instance("missing-bin");
    let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .arg("up")
        .arg("--deployment")
        .arg(&dep)
        .arg("--instance")
        .arg(&inst)
        .arg("--bin-dir")
        .arg(&bins)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "started without hil_bridge: {err}");
    assert!(
        err.contains("hil_bridge: process binary not found")
            && err.contains("cargo build --release -p hil_bridge_process"),
        "the error names the binary and its package: {err}"
    );
    // Nothing was started (every binary is checked first) and nothing of the instance is
    // left in /dev/shm or /tmp/iceoryx2.
    let started: Vec<_> = std::fs::read_dir(&marks)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert!(started.is_empty(), "started before the check: {started:?}");
    assert_eq!(
        ipc::Bus::leftovers(&inst),
        Vec::<String>::new(),
        "files of the instance left behind"
    );
}
