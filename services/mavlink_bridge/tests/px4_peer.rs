//! The MAVLink bridge against an independent peer: `peers/px4_standin.py`, a stand-in PX4
//! written with pymavlink (PyPI), over UDP and over a serial pty pair (socat). `.ci/run` makes
//! a venv with pymavlink and sets QUADSTACK_PYTHON; without it these tests say so and do
//! nothing. They run one at a time (a lock): each flies in real time.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "../../peer_test.rs"]
mod common;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn quadstack() -> PathBuf {
    // target/release/deps/px4_peer-… → target/release/quadstack (the workspace build makes it).
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().join("quadstack")
}

fn python(test: &str) -> Option<PathBuf> {
    common::python(test, "the pymavlink stand-in")
}

fn standin() -> &'static str {
    concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/px4_standin.py")
}

/// Children killed and reaped, the instance's shared memory purged, on drop.
struct Guard {
    children: Vec<Child>,
    instance: String,
    dir: PathBuf,
}

impl Drop for Guard {
    fn drop(&mut self) {
        common::stop_and_reap(&mut self.children);
        let _ = ipc::Bus::kill_and_purge(&self.instance);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

struct Flight {
    guard: Guard,
    log: PathBuf,
    json: PathBuf,
    report: PathBuf,
}

impl Flight {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
    fn report(&self) -> Value {
        let text = std::fs::read_to_string(&self.report).unwrap_or_else(|e| {
            let peer = std::fs::read_to_string(self.report.with_file_name("peer.log"));
            panic!(
                "no stand-in report ({e}); the stand-in's stderr:\n{}\nup's log:\n{}",
                peer.unwrap_or_default(),
                self.log()
            )
        });
        serde_json::from_str(&text).unwrap()
    }
    fn json(&self) -> Value {
        let text = std::fs::read_to_string(&self.json)
            .unwrap_or_else(|e| panic!("no up --json ({e}); up's log:\n{}", self.log()));
        serde_json::from_str(&text).unwrap()
    }
    /// Wait (with a deadline) until up's log contains `what`.
    fn wait_log(&self, what: &str, within: Duration) -> String {
        common::wait_log(&self.log, "up", what, within)
    }
    /// Wait for every child to exit (the stand-in ends after its duration, up after the land).
    fn wait_all(&mut self, within: Duration) {
        let end = Instant::now() + within;
        for c in self.guard.children.iter_mut() {
            loop {
                if c.try_wait().unwrap().is_some() {
                    break;
                }
                assert!(
                    Instant::now() < end,
                    "a process still runs after {within:?}"
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

/// The controller's model of the stand-in's vehicle, in `dir`: the Iris with the stand-in's
/// rate loop as `[px4_rate_loop]` — a 50 ms first-order lag and no dead time, as built and as
/// identified (`the_stand_ins_rate_loop_is_identified_from_a_recorded_flight`: 0 ms, 48.9 ms) — so a link to
/// it loads (a vehicle whose loop is not identified is refused on a link to PX4).
fn stand_in_vehicle(dir: &Path) -> PathBuf {
    let iris = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/vehicles/iris.toml"),
    )
    .unwrap();
    let p = dir.join("stand-in.toml");
    std::fs::write(
        &p,
        format!(
            "{}\n[px4_rate_loop]\nroll = {{ delay_s = 0.0, tau_s = 0.05 }}\npitch = {{ delay_s = 0.0, tau_s = 0.05 }}\n",
            iris.replace("name = \"iris\"", "name = \"stand-in\"")
        ),
    )
    .unwrap();
    p
}

/// Start `quadstack up` on a px4-offboard deployment with `mavlink` lines (besides the
/// connection) and a `flight` table, and the stand-in with `args` on `peer`.
fn fly(
    tag: &str,
    connection: &str,
    ground_link: Option<u16>,
    mavlink: &str,
    flight: &str,
    peer: (&Path, &str, &[&str]),
) -> Flight {
    let (gl_process, gl_section) = match ground_link {
        Some(port) => (
            ", \"ground_link\"".to_string(),
            format!("[ground_link]\nlisten = \"tcp/127.0.0.1:{port}\"\nvehicle_id = \"t1\"\n"),
        ),
        None => (String::new(), String::new()),
    };
    fly_with(
        tag,
        connection,
        (&gl_process, &gl_section),
        mavlink,
        flight,
        peer,
    )
}

/// [`fly`] with more processes (`, "name"` each) and their sections.
fn fly_with(
    tag: &str,
    connection: &str,
    (gl_process, gl_section): (&str, &str),
    mavlink: &str,
    flight: &str,
    (python, peer, args): (&Path, &str, &[&str]),
) -> Flight {
    let instance = format!("{tag}{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("quadstack-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dep = dir.join("d.toml");
    // The stand-in's identified model unless the flight names a vehicle.
    let vehicle = if flight.contains("vehicle =") {
        String::new()
    } else {
        format!("vehicle = \"{}\"\n", stand_in_vehicle(&dir).display())
    };
    std::fs::write(
        &dep,
        format!(
            "mode = \"realtime\"\nprocesses = [\"mavlink_bridge\", \"position_control\", \"attitude_control\"{gl_process}]\n\
             restart = {{ policy = \"never\" }}\n{gl_section}\
             [mavlink]\nconnection = \"{connection}\"\n{mavlink}\n\
             [flight]\n{vehicle}{flight}\n\
             [flight.rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50\n"
        ),
    )
    .unwrap();
    let log = dir.join("up.log");
    let json = dir.join("up.json");
    let report = dir.join("report.json");
    let up = Command::new(quadstack())
        .arg("up")
        .arg("--deployment")
        .arg(&dep)
        .arg("--instance")
        .arg(&instance)
        .arg("--json")
        .arg(&json)
        .stdout(std::fs::File::create(dir.join("up.out")).unwrap())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut guard = Guard {
        children: vec![up],
        instance,
        dir,
    };
    let f = Flight {
        guard: Guard {
            children: vec![],
            instance: String::new(),
            dir: PathBuf::new(),
        },
        log: log.clone(),
        json: json.clone(),
        report: report.clone(),
    };
    // The bridge listens before the stand-in talks (over UDP a first heartbeat would be lost,
    // which PX4's next one repairs anyway).
    f.wait_log("this bridge is system", Duration::from_secs(30));
    let peer = Command::new(python)
        .arg(standin())
        .arg("--connect")
        .arg(peer)
        .arg("--report")
        .arg(&report)
        .args(args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(guard.dir.join("peer.log")).unwrap())
        .spawn()
        .unwrap();
    guard.children.push(peer);
    Flight { guard, ..f }
}

fn udp_port() -> u16 {
    ipc::free_loopback_ports(1).unwrap()[0]
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The setpoint stream as the stand-in PX4 received it, between `from` and `to` (its clock):
/// the configured 100 Hz, as a functional check and not a timing one (2 shared cores, a
/// Python peer, socat, and the stack: a CI run once counted 82 Hz with gaps of 19-30 ms while
/// the bridge had sent every setpoint on time). What must hold is what PX4 needs to stay in
/// offboard: the stream is the configured one (at least 60% of its rate, not a fallback or a
/// divided rate) and never pauses for 0.5 s (half PX4's default offboard-loss timeout,
/// COM_OF_LOSS_T = 1 s). How close to 100 Hz it keeps is measured by `bench`, not asserted.
fn assert_setpoint_stream(st: &[f64], from: f64, to: f64, what: &str) {
    let inside: Vec<f64> = st
        .iter()
        .copied()
        .filter(|t| *t > from && *t < to)
        .collect();
    let rate = inside.len() as f64 / (to - from);
    let gaps = |min: f64| -> Vec<(f64, f64)> {
        inside
            .windows(2)
            .filter(|w| w[1] - w[0] > min)
            .map(|w| (w[0], w[1] - w[0]))
            .collect()
    };
    assert!(
        rate >= 60.0,
        "{what}: setpoint rate {rate:.1} Hz; gaps over 15 ms at {:?}",
        gaps(0.015)
    );
    let long = gaps(0.5);
    assert!(long.is_empty(), "{what}: the stream paused at {long:?}");
}

#[test]
fn a_stand_in_px4_is_flown_offboard_over_udp_and_a_short_link_loss_pauses_the_stream() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) =
        python("a_stand_in_px4_is_flown_offboard_over_udp_and_a_short_link_loss_pauses_the_stream")
    else {
        return;
    };
    let port = udp_port();
    let mut f = fly(
        "mbu",
        &format!("udpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true\nhover_thrust = 0.5\nestimate_hover_thrust = true",
        "law = \"PID\"\nduration_s = 14.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }",
        // The stand-in's vehicle needs 0.42 to hover (the bridge is told 0.5 and estimates it);
        // it goes silent 9 s after arming, for 0.8 s: longer than the bridge's link timeout
        // (0.5 s), shorter than PX4's offboard-loss timeout (1 s; a longer silence is PX4
        // leaving offboard, which hands the vehicle over: its own test).
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &[
                "--hover-thrust",
                "0.42",
                "--silent-at",
                "9",
                "--silent-for",
                "0.8",
                "--duration",
                "22",
            ],
        ),
    );
    f.wait_all(Duration::from_secs(60));
    let r = f.report();
    let log = f.log();
    // The heartbeat: an onboard controller, its own ids, 1 Hz.
    assert_eq!(r["heartbeat_type"], 18, "MAV_TYPE_ONBOARD_CONTROLLER");
    assert_eq!(r["heartbeat_ids"], serde_json::json!([1, 191]));
    let hb = f64s(&r["heartbeat_times"]);
    let gaps: Vec<f64> = hb.windows(2).map(|w| w[1] - w[0]).collect();
    let mut sorted = gaps.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    // About 1 Hz (its timing is the bridge's 1 s clock; on 2 busy cores the peer hears them
    // late or bunched, so the bar is a generous one).
    assert!(
        (0.5..1.5).contains(&median),
        "heartbeat every {median} s: {gaps:?}"
    );
    // PX4 found from a MAVLink 1 heartbeat, then 2.
    assert!(r["sent_mavlink1"].as_u64().unwrap() >= 1);
    assert!(log.contains("MAVLink 1)"), "{log}");
    // The streams, each acknowledged.
    assert_eq!(r["intervals"]["331"], 100.0);
    assert_eq!(
        r["intervals"]["105"], 100.0,
        "HIGHRES_IMU at the estimate rate"
    );
    assert!(log.contains("PX4 accepted message 331 at 100 Hz"), "{log}");
    // Mode then arm; the mode asked for only after > 1 s of stream.
    assert_eq!(r["sequence"], serde_json::json!(["offboard", "arm"]));
    // The bridge asks after more than 1 s of its stream by its own clock (unit-tested in
    // bridge.rs); the stand-in times both at receipt, each up to a loop of its (2 ms sleeps,
    // late by a few ms on a loaded machine: 0.994 s seen once in a full-suite run).
    let stream_s = r["mode_requests"][0]["stream_s"].as_f64().unwrap();
    assert!(
        stream_s > px4_link::bridge::STREAM_BEFORE_OFFBOARD_S - 0.05,
        "offboard asked after {stream_s} s of stream"
    );
    assert_eq!(r["arm_requests"][0]["mode"], 6 << 16, "armed in offboard");
    // The setpoint stream: rates only, to PX4, at the configured 100 Hz while flying.
    assert_eq!(
        r["type_masks"],
        serde_json::json!([128]),
        "ATTITUDE_IGNORE only"
    );
    assert_eq!(r["targets"], serde_json::json!([[1, 1]]));
    let armed = r["armed_at"].as_f64().unwrap();
    let st = f64s(&r["setpoint_times"]);
    assert_setpoint_stream(&st, armed + 1.0, armed + 8.0, "while flying");
    assert!(f64s(&r["thrusts"]).iter().all(|u| (0.0..=1.0).contains(u)));
    // Thrust normalisation: hovering, the vehicle gets the thrust that holds it (0.42), and
    // the bridge's estimate of it found that value from 0.5.
    let hu = f64s(&r["hover_u"]);
    let tail = &hu[hu.len() - hu.len() / 4..];
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    assert!(
        (mean - 0.42).abs() < 0.02,
        "hovering at normalised thrust {mean}"
    );
    let j = f.json();
    let hover = j["link"]["hover_thrust"].as_f64().unwrap();
    assert!((hover - 0.42).abs() < 0.03, "hover thrust estimate {hover}");
    // Link loss: the stream stopped at once (no estimate, no setpoint), the bridge noticed
    // within its 0.5 s timeout, and when the link came back (before PX4's failsafe) the
    // stream resumed without a restart.
    // (A setpoint answering the last estimate before the silence may still arrive, and the
    // inner loop's own clock holds its last command until it finds the state lost — 50 ms
    // at 100 Hz — after which it flies blind, which the bridge never forwards: within 100 ms
    // of the silence's start, nothing after.)
    let silence = &r["silence"];
    let start = silence["start"].as_f64().unwrap();
    let late: Vec<f64> = f64s(&silence["setpoints_during"])
        .into_iter()
        .filter(|t| *t > start + 0.1)
        .collect();
    assert!(late.is_empty(), "setpoints during PX4's silence: {late:?}");
    assert!(
        log.contains("link lost: no frame from PX4 for 500 ms"),
        "{log}"
    );
    assert!(log.contains("link back"), "{log}");
    assert!(
        r["failsafe_at"].is_null(),
        "PX4's failsafe did not act: {}",
        r["failsafe_at"]
    );
    assert!(!log.contains("handed over"), "{log}");
    let resumed = silence["resumed_at"].as_f64().expect("the stream resumed");
    // Resumed with the link (its promptness is a timing figure; the bar only says "resumed,
    // not after a restart").
    assert!(
        resumed - silence["end"].as_f64().unwrap() < 2.0,
        "{silence}"
    );
    // The end: land, on the ground, disarmed.
    assert_eq!(r["land_requests"], 1);
    assert!(r["landed_at"].as_f64().is_some() && r["armed_final"] == false);
    // What the link carried besides: counted, not read.
    let link = &j["link"];
    assert!(link["frames_bad_crc"].as_u64().unwrap() > 0, "{link}");
    assert!(link["frames_unknown_id"].as_u64().unwrap() > 0, "{link}");
    assert!(link["frames_foreign"].as_u64().unwrap() > 0, "{link}");
    assert_eq!(link["frames_dropped"], 0);
    // The judge scored the flight from PX4's estimate, in compare's format.
    let run = &j["runs"][0];
    assert_eq!(run["diverged"], false, "{run}");
    // Real-time control quality depends on the machine's timing: printed, and bounded only
    // as "flew the hover" (a lost or a diverged flight is metres).
    let mae_z = run["metrics"]["z"]["mae"].as_f64().unwrap();
    eprintln!("stand-in PX4 over UDP: altitude MAE {mae_z:.3} m");
    assert!(mae_z < 0.5, "altitude MAE {mae_z} m");
    // The take-off from the ground is flown (a reference from where the vehicle stood), not
    // counted as an error: the largest altitude error is not the 2 m from the ground to the
    // hover point (it was, before the judge started from the take-off).
    let max_z = run["metrics"]["z"]["max"].as_f64().unwrap();
    assert!(max_z < 1.0, "altitude max error {max_z} m");
    // Ran to its end: the whole 14 s judged.
    assert_eq!(j["completed"], true);
    assert!(j["ended_early"].is_null(), "{}", j["ended_early"]);
    let flown = j["flown_s"].as_f64().unwrap();
    assert!((flown - 14.0).abs() < 0.05, "flown {flown} s");
}

#[test]
fn a_refused_arming_is_reported_with_px4s_result_and_reason() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("a_refused_arming_is_reported_with_px4s_result_and_reason") else {
        return;
    };
    let port = udp_port();
    let f = fly(
        "mbr",
        &format!("udpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true",
        "law = \"PID\"\nduration_s = 30.0\ntrajectory = { kind = \"hover\" }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--refuse-arm", "--duration", "20"],
        ),
    );
    let log = f.wait_log("PX4 refused arming", Duration::from_secs(30));
    assert!(
        log.contains(
            "PX4 refused arming: MAV_RESULT_DENIED — \"Arming denied: Preflight checks failed\""
        ),
        "{log}"
    );
    assert!(!log.contains("the flight starts"), "{log}");
}

#[test]
fn a_px4_that_never_answers_is_reported_and_nothing_stalls() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("a_px4_that_never_answers_is_reported_and_nothing_stalls") else {
        return;
    };
    let port = udp_port();
    let f = fly(
        "mbn",
        &format!("udpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true",
        "law = \"PID\"\nduration_s = 30.0\ntrajectory = { kind = \"hover\" }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--no-ack", "--duration", "20"],
        ),
    );
    f.wait_log(
        "no COMMAND_ACK from PX4 for message 331 at 100 Hz after 3 tries",
        Duration::from_secs(30),
    );
    // Still alive: the next request (offboard, after 1 s of stream) goes out and is given up
    // on in turn; the flight never starts.
    let log = f.wait_log(
        "no COMMAND_ACK from PX4 for offboard mode after 3 tries",
        Duration::from_secs(10),
    );
    assert!(!log.contains("the flight starts"), "{log}");
    assert!(!log.contains("ERROR"), "{log}");
}

#[test]
fn over_a_serial_pty_with_signing_and_the_local_position_estimate() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("over_a_serial_pty_with_signing_and_the_local_position_estimate") else {
        return;
    };
    if Command::new("socat").arg("-V").output().is_err() {
        panic!("socat is not installed (apt-get install socat; .ci/run installs it)");
    }
    let dir = std::env::temp_dir().join(format!("quadstack-pty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (a, b) = (dir.join("bridge"), dir.join("px4"));
    let socat = Command::new("socat")
        .arg(format!("pty,raw,echo=0,link={}", a.display()))
        .arg(format!("pty,raw,echo=0,link={}", b.display()))
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let _socat = Guard {
        children: vec![socat],
        instance: format!("pty{}", std::process::id()),
        dir: dir.clone(),
    };
    let end = Instant::now() + Duration::from_secs(10);
    while !(a.exists() && b.exists()) {
        assert!(Instant::now() < end, "socat made no pty pair");
        std::thread::sleep(Duration::from_millis(20));
    }
    let key = "42".repeat(32);
    let key_file = dir.join("key.hex");
    std::fs::write(&key_file, &key).unwrap();
    let mut f = fly(
        "mbs",
        &format!("serial:{}:921600", a.display()),
        None,
        &format!(
            // A serial link is a real flight controller: the bridge never arms it (refused at
            // load); the stand-in's pilot arms from the RC once offboard is engaged.
            "offboard = true\nestimate = \"local-position\"\nsigning_key = \"{}\"",
            key_file.display()
        ),
        "law = \"PID\"\nduration_s = 8.0\ntrajectory = { kind = \"hover\", altitude_m = 1.5 }",
        (
            &py,
            &b.display().to_string(),
            &["--sign", &key, "--pilot-arms", "--duration", "16"],
        ),
    );
    f.wait_all(Duration::from_secs(60));
    let r = f.report();
    // The stand-in accepts signed frames only: the whole sequence went through.
    assert_eq!(
        r["sequence"],
        serde_json::json!(["offboard", "pilot arms"]),
        "{}",
        f.log()
    );
    assert_eq!(r["intervals"]["32"], 100.0);
    assert_eq!(r["intervals"]["31"], 100.0);
    let armed = r["armed_at"].as_f64().unwrap();
    let st = f64s(&r["setpoint_times"]);
    assert_setpoint_stream(
        &st,
        armed + 1.0,
        armed + 6.0,
        &format!("over the serial pty\n{}", f.log()),
    );
    // What the bridge's stream limiter held back (for the record of a run; see the log).
    if let Some(l) = f.log().lines().find(|l| l.contains("setpoints sent")) {
        eprintln!("{l}");
    }
    assert_eq!(r["land_requests"], 1);
    let j = f.json();
    // The stand-in's unsigned noise was refused as unsigned.
    assert!(
        j["link"]["frames_unsigned"].as_u64().unwrap() > 0,
        "{}",
        j["link"]
    );
    assert_eq!(j["runs"][0]["diverged"], false);
}

#[test]
fn a_ground_station_asks_px4_for_offboard_and_arming_and_hears_its_answers() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) =
        python("a_ground_station_asks_px4_for_offboard_and_arming_and_hears_its_answers")
    else {
        return;
    };
    let port = udp_port();
    let zport = udp_port();
    // The operator commands: no automatic offboard or arming.
    let f = fly(
        "mbg",
        &format!("udpin:127.0.0.1:{port}"),
        Some(zport),
        "offboard = false\narm = false",
        "law = \"PID\"\nduration_s = 30.0\ntrajectory = { kind = \"hover\" }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--refuse-arm", "--duration", "25"],
        ),
    );
    f.wait_log("PX4 accepted message 331", Duration::from_secs(30));
    let gcs = |args: &[&str]| {
        let o = Command::new(quadstack().with_file_name("gcs"))
            .args([
                "--connect",
                &format!("tcp/127.0.0.1:{zport}"),
                "--vehicle",
                "t1",
            ])
            .args(["--timeout", "8"])
            .args(args)
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
        )
    };
    // Offboard once the bridge's stream has run (> 1 s since PX4 was found).
    let end = Instant::now() + Duration::from_secs(20);
    loop {
        let (ok, out) = gcs(&["offboard"]);
        if ok {
            assert!(out.contains("\"command\":\"offboard\""), "{out}");
            break;
        }
        assert!(Instant::now() < end, "offboard never accepted: {out}");
        std::thread::sleep(Duration::from_millis(300));
    }
    let (ok, out) = gcs(&["arm"]);
    assert!(!ok, "arming is refused by this PX4: {out}");
    assert!(
        out.contains("MAV_RESULT_DENIED") && out.contains("Arming denied: Preflight checks failed"),
        "{out}"
    );
    let (ok, out) = gcs(&["disarm"]);
    assert!(ok, "{out}");
    let log = f.log();
    assert!(
        log.contains("a ground station asks for offboard mode"),
        "{log}"
    );
    assert!(log.contains("a ground station asks for arming"), "{log}");
}

#[test]
fn over_tcp_the_bridge_serves_a_connecting_px4() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("over_tcp_the_bridge_serves_a_connecting_px4") else {
        return;
    };
    let port = udp_port();
    let mut f = fly(
        "mbt",
        &format!("tcpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true",
        "law = \"PD\"\nduration_s = 6.0\ntrajectory = { kind = \"hover\", altitude_m = 1.0 }",
        (&py, &format!("tcp:127.0.0.1:{port}"), &["--duration", "14"]),
    );
    f.wait_all(Duration::from_secs(60));
    let r = f.report();
    assert_eq!(
        r["sequence"],
        serde_json::json!(["offboard", "arm"]),
        "{}",
        f.log()
    );
    let armed = r["armed_at"].as_f64().unwrap();
    let st = f64s(&r["setpoint_times"]);
    assert_setpoint_stream(&st, armed + 1.0, armed + 5.0, "over TCP");
    assert_eq!(r["land_requests"], 1);
    assert_eq!(f.json()["runs"][0]["diverged"], false);
}

#[test]
fn a_flood_on_the_link_is_counted_and_the_flight_goes_on() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("a_flood_on_the_link_is_counted_and_the_flight_goes_on") else {
        return;
    };
    let port = udp_port();
    let mut f = fly(
        "mbf",
        &format!("udpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true",
        "law = \"PID\"\nduration_s = 9.0\ntrajectory = { kind = \"hover\", altitude_m = 1.5 }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--flood-at", "4", "--flood-for", "3", "--duration", "16"],
        ),
    );
    f.wait_all(Duration::from_secs(60));
    let r = f.report();
    let flood = &r["flood"];
    let (start, end) = (
        flood["start"].as_f64().unwrap(),
        flood["end"].as_f64().unwrap(),
    );
    let sent = flood["sent"].as_u64().unwrap();
    assert!(sent > 10_000, "a flood: {sent} datagrams");
    // The stream held through it (the stand-in's own loop slows under the flood, so the bar
    // is PX4's minimum, not the configured rate).
    // The stream held through it: never a pause of 0.5 s (half PX4's offboard-loss timeout).
    // Its rate meanwhile is the machine's (the stand-in's own loop slows under the flood):
    // printed, not asserted.
    let st = f64s(&r["setpoint_times"]);
    let inside: Vec<f64> = st
        .iter()
        .copied()
        .filter(|t| *t > start && *t < end)
        .collect();
    let rate = inside.len() as f64 / (end - start);
    let pauses: Vec<f64> = inside
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|g| *g > 0.5)
        .collect();
    assert!(
        !inside.is_empty() && pauses.is_empty(),
        "setpoints during the flood: {} ({rate:.0} Hz), pauses {pauses:?}",
        inside.len()
    );
    assert_eq!(r["land_requests"], 1, "the flight ran to its end");
    let j = f.json();
    let link = &j["link"];
    eprintln!(
        "flood: {sent} datagrams in {:.1} s, setpoints {rate:.0} Hz meanwhile; link {link}",
        end - start
    );
    assert!(link["frames_foreign"].as_u64().unwrap() > 5_000, "{link}");
    assert!(link["bytes_skipped"].as_u64().unwrap() > 100_000, "{link}");
    assert_eq!(j["runs"][0]["diverged"], false);
}

/// A fault of the stand-in PX4's (`--fault`, 5 s after arming) in a 2 m PID hover: the run,
/// the stand-in's report, up's log and up's `--json`.
fn fly_fault(test: &str, tag: &str, fault: &str) -> Option<(Value, String, Value)> {
    fly_fault_on(test, tag, fault, "")
}

/// [`fly_fault`] with more `[mavlink]` lines (the attitude interface).
fn fly_fault_on(
    test: &str,
    tag: &str,
    fault: &str,
    mavlink: &str,
) -> Option<(Value, String, Value)> {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let py = python(test)?;
    let port = udp_port();
    let mut f = fly(
        tag,
        &format!("udpin:127.0.0.1:{port}"),
        None,
        &format!("offboard = true\narm = true\nhover_thrust = 0.5\n{mavlink}"),
        "law = \"PID\"\nduration_s = 12.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--fault", fault, "--fault-at", "5", "--duration", "24"],
        ),
    );
    f.wait_all(Duration::from_secs(60));
    Some((f.report(), f.log(), f.json()))
}

/// Handed over: the stream stopped after the fault (the last setpoint within `deadline` s of
/// it: a generous bar for 2 busy cores; the 0.5 s target is asserted in simulated time by the
/// bridge's unit tests), PX4 asked into AUTO.LAND (the default `on_failsafe`) and landed, and
/// never a zero thrust while it was in the air.
fn assert_handed_over(r: &Value, log: &str, why: &str, deadline: f64) {
    let fault = r["fault_at"].as_f64().expect("the fault happened");
    assert!(log.contains(&format!("handed over to PX4: {why}")), "{log}");
    let last = f64s(&r["setpoint_times"])
        .into_iter()
        .fold(0.0f64, f64::max);
    eprintln!("{why}: last setpoint {:.3} s after the fault", last - fault);
    assert!(
        last - fault < deadline,
        "setpoints went on {:.2} s after the fault",
        last - fault
    );
    let land = r["mode_requests"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["custom_main"] == 4.0 && m["custom_sub"] == 6.0)
        .unwrap_or_else(|| panic!("no AUTO.LAND asked: {}", r["mode_requests"]));
    assert!(land["t"].as_f64().unwrap() > fault);
    assert!(r["landed_at"].as_f64().is_some(), "PX4 landed it");
    assert_eq!(r["zero_thrust_airborne"], 0, "thrust 0 to PX4 in the air");
}

#[test]
fn a_stuck_px4_estimate_is_handed_to_px4s_land_and_never_cut() {
    let Some((r, log, _)) = fly_fault(
        "a_stuck_px4_estimate_is_handed_to_px4s_land_and_never_cut",
        "mbs",
        "stuck",
    ) else {
        return;
    };
    assert_handed_over(&r, &log, "the chain flies blind", 2.0);
}

#[test]
fn on_the_attitude_interface_a_stuck_px4_estimate_is_handed_to_px4s_land_and_never_cut() {
    // The same hand-over when PX4's attitude loop flies the law's thrust axis: the inner
    // loop's failsafe sends its own rates, the bridge stops the stream and asks for AUTO.LAND.
    let Some((r, log, _)) = fly_fault_on(
        "on_the_attitude_interface_a_stuck_px4_estimate_is_handed_to_px4s_land_and_never_cut",
        "mbt",
        "stuck",
        "interface = \"attitude\"",
    ) else {
        return;
    };
    assert!(
        r["attitude_setpoints_flying"].as_f64().unwrap_or(0.0) > 100.0,
        "flown on the attitude interface before the fault: {}",
        r["type_masks"]
    );
    assert_handed_over(&r, &log, "the chain flies blind", 2.0);
}

#[test]
fn a_stopped_px4_estimate_stream_is_handed_to_px4s_land() {
    let Some((r, log, _)) = fly_fault(
        "a_stopped_px4_estimate_stream_is_handed_to_px4s_land",
        "mbe",
        "stop-estimate",
    ) else {
        return;
    };
    assert_handed_over(&r, &log, "PX4's estimate stream stopped", 2.0);
}

#[test]
fn an_ekf_reset_is_re_anchored_and_the_flight_runs_to_its_landing() {
    let Some((r, log, _)) = fly_fault(
        "an_ekf_reset_is_re_anchored_and_the_flight_runs_to_its_landing",
        "mbk",
        "ekf-reset",
    ) else {
        return;
    };
    assert!(r["fault_at"].as_f64().is_some());
    assert!(
        log.contains("PX4's estimator reset (reset_counter 1): re-anchored"),
        "{log}"
    );
    assert!(!log.contains("handed over"), "{log}");
    assert_eq!(r["land_requests"], 1, "the flight ran to its end");
    assert_eq!(r["zero_thrust_airborne"], 0);
}

#[test]
fn px4_leaving_offboard_stops_the_stream_and_ends_the_judged_flight() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("px4_leaving_offboard_stops_the_stream_and_ends_the_judged_flight")
    else {
        return;
    };
    let port = udp_port();
    let zport = udp_port();
    let mut f = fly(
        "mbo",
        &format!("udpin:127.0.0.1:{port}"),
        Some(zport),
        "offboard = true\narm = true\nhover_thrust = 0.5",
        "law = \"PID\"\nduration_s = 14.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &[
                "--fault",
                "leave-offboard",
                "--fault-at",
                "5",
                "--duration",
                "26",
            ],
        ),
    );
    // The operator hears it: the bridge's health over the ground link carries the hand-over
    // (`watch --raw` ends after --count messages; coreutils' timeout bounds it should the
    // telemetry end first).
    f.wait_log("handed over to PX4", Duration::from_secs(45));
    let o = Command::new("timeout")
        .arg("8")
        .arg(quadstack().with_file_name("gcs"))
        .args([
            "--connect",
            &format!("tcp/127.0.0.1:{zport}"),
            "--vehicle",
            "t1",
        ])
        .args(["watch", "--raw", "--count", "5000"])
        .output()
        .unwrap();
    let heard = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        heard.contains("handed over to PX4: PX4 left offboard for POSCTL"),
        "the ground link's health telemetry: {}",
        heard
            .lines()
            .filter(|l| l.contains("mavlink_bridge"))
            .take(5)
            .collect::<Vec<_>>()
            .join("\n")
    );
    f.wait_all(Duration::from_secs(60));
    let (r, log) = (f.report(), f.log());
    let left = r["left_offboard_at"].as_f64().expect("left offboard");
    let last = f64s(&r["setpoint_times"])
        .into_iter()
        .fold(0.0f64, f64::max);
    eprintln!(
        "left offboard: last setpoint {:.3} s after PX4's heartbeat said POSCTL",
        last - left
    );
    assert!(
        log.contains("handed over to PX4: PX4 left offboard for POSCTL"),
        "{log}"
    );
    let after: Vec<f64> = f64s(&r["setpoint_times"])
        .into_iter()
        .filter(|t| *t > left + 2.0)
        .collect();
    assert!(
        after.is_empty(),
        "setpoints after leaving offboard: {}",
        after.len()
    );
    // PX4's mode is the pilot's: nothing asked of it, no land at the end.
    assert!(
        r["mode_requests"]
            .as_array()
            .unwrap()
            .iter()
            .all(|m| m["t"].as_f64().unwrap() < left),
        "{}",
        r["mode_requests"]
    );
    assert_eq!(r["land_requests"], 0);
    assert_eq!(r["zero_thrust_airborne"], 0);
    // Reported as PX4 ended it: not completed, the judged time up to the hand-over (the
    // pilot's switch 5 s after arming), and why.
    let j = f.json();
    assert_eq!(j["completed"], false);
    let early = j["ended_early"].as_str().unwrap_or_default();
    assert!(
        early.contains("handed over to PX4: PX4 left offboard for POSCTL"),
        "{early}"
    );
    let flown = j["flown_s"].as_f64().unwrap();
    assert!((3.5..7.0).contains(&flown), "flown {flown} s of 14");
}

#[test]
fn px4_disarming_in_flight_is_reported_with_the_time_flown() {
    // PX4's land detector, or its kill switch, disarms the vehicle 5 s after arming while it
    // stays in offboard (the SITL flights of ISM: down, and disarmed by PX4 on the ground).
    let Some((r, log, j)) = fly_fault(
        "px4_disarming_in_flight_is_reported_with_the_time_flown",
        "mbd",
        "disarm",
    ) else {
        return;
    };
    assert!(r["fault_at"].as_f64().is_some());
    assert!(
        log.contains("the flight ended before its duration: PX4 disarmed the vehicle"),
        "{log}"
    );
    assert_eq!(j["completed"], false);
    let early = j["ended_early"].as_str().unwrap_or_default();
    assert!(early.starts_with("PX4 disarmed the vehicle"), "{early}");
    let flown = j["flown_s"].as_f64().unwrap();
    assert!((3.5..7.0).contains(&flown), "flown {flown} s of 12");
}

/// Told to stop while flying — the supervisor ends the flight when a process of the chain
/// dies under `restart = never`, an operator stops the service — the bridge hands the vehicle
/// to PX4 (`on_failsafe`, AUTO.LAND by default) before it exits, rather than leaving it to
/// PX4's offboard-loss timeout; and never sends a zero thrust in the air.
#[test]
fn a_stack_stopped_in_flight_hands_the_vehicle_to_px4s_land() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("a_stack_stopped_in_flight_hands_the_vehicle_to_px4s_land") else {
        return;
    };
    let port = udp_port();
    let mut f = fly(
        "mbt",
        &format!("udpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true\nhover_thrust = 0.5",
        "law = \"PID\"\nduration_s = 120.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--duration", "20"],
        ),
    );
    f.wait_log("the flight starts", Duration::from_secs(60));
    // As systemd stops the service: SIGTERM to the supervisor, which stops every process.
    let up = f.guard.children[0].id() as i32;
    // SAFETY: kill(2) on this test's own child.
    unsafe {
        libc::kill(up, libc::SIGTERM);
    }
    f.wait_all(Duration::from_secs(90));
    let (r, log) = (f.report(), f.log());
    assert!(
        log.contains("handed over to PX4: quadstack is stopping"),
        "{log}"
    );
    assert!(
        r["mode_requests"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m["custom_main"] == 4.0 && m["custom_sub"] == 6.0),
        "no AUTO.LAND asked: {}",
        r["mode_requests"]
    );
    assert_eq!(r["zero_thrust_airborne"], 0, "thrust 0 to PX4 in the air");
}

/// A flight of the stand-in with `args` recorded through the bridge (`[recorder]`, as
/// `up --record` adds it), then `quadstack px4 identify` on the file (`--deployment` the
/// flight's own with `derive`): (success, stdout, stderr, up's log).
fn identify_recorded(
    py: &Path,
    tag: &str,
    flight: &str,
    args: &[&str],
    derive: bool,
) -> (bool, String, String, String) {
    let port = udp_port();
    let rec = std::env::temp_dir().join(format!("quadstack-{tag}-{}.mcap", std::process::id()));
    let mut f = fly_with(
        tag,
        &format!("udpin:127.0.0.1:{port}"),
        (
            ", \"recorder\"",
            &format!("[recorder]\npath = \"{}\"\n", rec.display()),
        ),
        "offboard = true\narm = true\nhover_thrust = 0.5",
        flight,
        (py, &format!("udpout:127.0.0.1:{port}"), args),
    );
    f.wait_all(Duration::from_secs(60));
    let mut identify = Command::new(quadstack());
    identify.args(["px4", "identify"]).arg(&rec);
    if derive {
        identify
            .arg("--deployment")
            .arg(f.log.with_file_name("d.toml"));
    }
    let out = identify.output().unwrap();
    let _ = std::fs::remove_file(&rec);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        f.log(),
    )
}

#[test]
fn the_stand_ins_rate_loop_is_identified_from_a_recorded_flight() {
    // The stand-in's vehicle follows the rate setpoint with a 50 ms first-order lag: a calm
    // 1 m circle at 1.5 rad/s recorded, then identified: that lag on roll and pitch.
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("the_stand_ins_rate_loop_is_identified_from_a_recorded_flight") else {
        return;
    };
    let (ok, text, err, log) = identify_recorded(
        &py,
        "mbi",
        "law = \"PID\"\nduration_s = 16.0\n\
         trajectory = { kind = \"circular\", radius_m = 1.0, omega_rad_s = 1.5, altitude_m = 2.0 }",
        &["--duration", "26"],
        false,
    );
    assert!(ok, "{text}\n{err}\nup's log:\n{log}");
    eprintln!("{text}");
    for axis in ["roll", "pitch"] {
        let row = text
            .lines()
            .find(|l| l.starts_with(&format!("| {axis} |")))
            .unwrap_or_else(|| panic!("no {axis} row: {text}"));
        let cells: Vec<f64> = row
            .split('|')
            .filter_map(|c| c.trim().parse().ok())
            .collect();
        let (dead_ms, tau_ms, r2) = (cells[0], cells[1], cells[4]);
        assert!(
            (40.0..60.0).contains(&tau_ms),
            "{axis}: time constant {tau_ms} ms: {row}"
        );
        assert!(dead_ms < 40.0, "{axis}: dead time {dead_ms} ms: {row}");
        assert!(r2 > 0.9, "{axis}: R² {r2}: {row}");
    }
    assert!(text.contains("[px4_rate_loop]"), "{text}");
    // In turbulence the chain corrects, a hover's rates are moved by more than the setpoints:
    // refused with the reason, not fitted with a dead time and a lag traded for each other —
    // the fit explaining too little of the rate's variance, or (the turbulence is random) its
    // lag driven to the search's 2 ms limit, as in CI on 2026-12-25; either is the refusal.
    let (ok, text, err, _) = identify_recorded(
        &py,
        "mbj",
        "law = \"PID\"\nduration_s = 16.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }",
        &["--duration", "26", "--rate-noise", "1.0"],
        false,
    );
    assert!(!ok, "{text}");
    assert!(
        err.contains("not identified")
            && (err.contains("of the measured rate's variance")
                || err.contains("came out at the search's limit")),
        "{err}"
    );
}

#[test]
fn a_vehicle_not_identified_flies_its_identification_flight_on_a_stated_bound() {
    // The Iris as a real vehicle's first flight: no [px4_rate_loop], so the deployment states
    // a bound and flies the gains derived for it (the real-vehicle deployments' own: 50 ms +
    // 70 ms, configs/gains/px4-first-flight.toml, k3 2.45; PID, whose loop the cross-term
    // weight does not enter, so the shipped one stands). Recorded and identified with that
    // deployment: the stand-in's loop (50 ms lag) lies within the bound, so the flight's gains
    // keep the margins in the loop identified, and the gains for it are derived.
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) =
        python("a_vehicle_not_identified_flies_its_identification_flight_on_a_stated_bound")
    else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let (ok, text, err, log) = identify_recorded(
        &py,
        "mbk",
        &format!(
            "vehicle = \"iris\"\nlaw = \"PID\"\nduration_s = 16.0\n\
             px4_rate_loop_bound = {{ delay_s = 0.05, tau_s = 0.07 }}\n\
             gains_file = \"{}\"\nattitude_gains = {{ k3 = 2.45 }}\n\
             trajectory = {{ kind = \"circular\", radius_m = 1.0, omega_rad_s = 1.5, altitude_m = 2.0 }}",
            root.join("configs/gains/px4-first-flight.toml").display()
        ),
        &["--duration", "26"],
        true,
    );
    assert!(ok, "{text}\n{err}\nup's log:\n{log}");
    assert!(
        text.contains("flown on a stated bound (PX4's rate loop (50 ms dead time, 70 ms lag: a stated bound, not identified)")
            && text.contains("the bound held"),
        "{text}"
    );
    assert!(
        text.contains("[px4_rate_loop]") && text.contains("| PID |"),
        "{text}"
    );
}

#[test]
fn on_the_attitude_interface_the_stand_ins_attitude_loop_flies_the_laws_thrust_axis() {
    // `[mavlink] interface = "attitude"`: SET_ATTITUDE_TARGET carries the law's thrust axis
    // and heading as an attitude (body rates ignored, type_mask 7) and its thrust; the
    // stand-in closes PX4's attitude loop (2 K sign(w) v, K 6.5) into its rate loop.
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) =
        python("on_the_attitude_interface_the_stand_ins_attitude_loop_flies_the_laws_thrust_axis")
    else {
        return;
    };
    let port = udp_port();
    let mut f = fly(
        "mba",
        &format!("udpin:127.0.0.1:{port}"),
        None,
        "offboard = true\narm = true\nhover_thrust = 0.5\ninterface = \"attitude\"",
        "law = \"PID\"\nduration_s = 12.0\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }",
        (
            &py,
            &format!("udpout:127.0.0.1:{port}"),
            &["--duration", "24"],
        ),
    );
    f.wait_all(Duration::from_secs(60));
    let (r, log, j) = (f.report(), f.log(), f.json());
    assert!(
        log.contains("the attitude interface: PX4's attitude loop closes the inner loop"),
        "{log}"
    );
    // Every setpoint of the flight an attitude, none a rate one once they flow (the bridge's
    // own idle stream, mask 128, runs until the flight starts).
    let flying = r["setpoints_while_flying"].as_f64().unwrap_or(0.0);
    let attitude = r["attitude_setpoints_flying"].as_f64().unwrap_or(0.0);
    assert!(
        attitude > 500.0 && attitude >= flying - 5.0,
        "{attitude} of {flying}\n{log}"
    );
    // A rate setpoint among them only where the inner loop's failsafe overrode the law or
    // position_control's setpoint came late (CI on 2026-12-25 saw one of 1,198 on 2 busy
    // cores, before a missed sample kept the attitude): at most as many as the bar above.
    let rates_after = r["rates_after_attitude"].as_f64().unwrap_or(0.0);
    assert!(
        rates_after <= 5.0,
        "{rates_after} rate setpoints among the attitude ones\n{log}"
    );
    assert_eq!(
        r["type_masks"],
        serde_json::json!([128, 7]),
        "{}",
        r["type_masks"]
    );
    // Flown to its end, held within centimetres of the reference (judged on PX4's estimate).
    let run = &j["runs"][0];
    assert_eq!(run["diverged"], false, "{run}");
    for axis in ["x", "y", "z"] {
        let mae = run["metrics"][axis]["mae"].as_f64().unwrap();
        assert!(mae < 0.1, "{axis}: MAE {mae} m\n{log}");
    }
    assert_eq!(r["land_requests"], 1, "the flight ran to its end");
    assert_eq!(r["zero_thrust_airborne"], 0, "thrust 0 to PX4 in the air");
}
