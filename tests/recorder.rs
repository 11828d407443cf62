//! The flight recorder (`sim --record`, `up --record`), read back by an independent reader:
//! the PyPI `mcap` package (`python/read_flight.py`; `.ci/run` installs it in its venv and
//! sets QUADSTACK_PYTHON) and by our own reader. Channels, schemas, message counts per topic
//! against what the flight published, and the values round trip exactly.

mod common;
use common::{nest, serial};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use flight::sim::Tap;
use hil_bridge::Command as Cmd;
use serde_json::Value;
use vehicle::State;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_quadstack"))
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadstack-rec-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `quadstack sim --scenario SC --record FILE`, which must succeed.
fn sim_record(scenario: &Path, file: &Path) {
    let o = bin()
        .args(["sim", "--scenario"])
        .arg(scenario)
        .arg("--record")
        .arg(file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A 4 s circle with the fusing estimator (so `sensors` flies), a gain change and a new
/// trajectory: every topic of an in-process flight has messages.
const SCENARIO: &str = r#"
name = "recorded"
vehicle = "iris"
law = "PID"
duration_s = 4.0
estimator = "complementary"
trajectory = { kind = "circular", radius_m = 1.0, omega_rad_s = 0.5, altitude_m = 2.0 }
[[changes]]
at_s = 1.0
gains = { kp = 6.0 }
[[changes]]
at_s = 2.0
trajectory = { kind = "hover", altitude_m = 2.5 }
"#;

/// A flight of 0.5 s, without the changes.
fn short(flight: &str) -> String {
    let head = flight.split("[[changes]]").next().unwrap_or(flight);
    head.replace("duration_s = 4.0", "duration_s = 0.5")
}

/// What the flight published, seen through the in-process flight's tap.
#[derive(Default)]
struct Capture {
    states: BTreeMap<u64, [f64; 3]>,
    thrust: BTreeMap<u64, f64>,
}

impl Tap for Capture {
    fn estimate(&mut self, k: u64, x: &State) {
        self.states.insert(k, x.p.into());
    }
    fn command(
        &mut self,
        k: u64,
        _out: &attitude_control::AttitudeOutput,
        cmd: &Cmd,
        _mode: flight::failsafe::Mode,
    ) {
        self.thrust.insert(k, cmd.thrust);
    }
}

fn capture(scenario: &flight::scenario::Scenario) -> Capture {
    let mut c = Capture::default();
    flight::sim::fly_tapped(scenario, None, &mut c);
    c
}

/// `test` did not run all of itself, and why: on the process's stderr itself (libtest
/// captures `eprintln!`, not a write to the handle), so it shows in every run, and `.ci/run`
/// fails on it.
fn not_run(test: &str, why: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "NOT RUN: {test}: {why}");
}

/// The independent reader's view, when the venv is there (else `test` says it did not run).
fn independent(test: &str, file: &Path) -> Option<Value> {
    let Some(python) = std::env::var_os("QUADSTACK_PYTHON") else {
        not_run(
            test,
            "QUADSTACK_PYTHON is not set, the PyPI mcap reader did not run (.ci/run sets it); \
             our own reader checked the file",
        );
        return None;
    };
    let o = Command::new(python)
        .arg(root().join("python/read_flight.py"))
        .arg(file)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "read_flight.py failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    Some(serde_json::from_slice(&o.stdout).unwrap())
}

#[test]
fn sim_records_every_topic_and_the_independent_reader_reads_what_was_published() {
    let _serial = serial();
    let d = tmp("sim");
    let sc = d.join("recorded.toml");
    std::fs::write(&sc, SCENARIO).unwrap();
    let file = d.join("flight.mcap");
    sim_record(&sc, &file);
    let scenario = flight::scenario::Scenario::load(&sc).unwrap();
    let published = capture(&scenario);
    // What the schedule publishes: 4 s at the plant's 1 kHz, the position loop at its rate,
    // the monitor at 50 Hz, one reference per trajectory (the first and the change), one
    // answer per change.
    let r = &scenario.rates;
    let steps = (scenario.duration_s * r.plant_hz as f64) as u64;
    let expected: BTreeMap<&str, u64> = [
        ("/state", steps),
        ("/sensors", steps),
        ("/monitor", steps / 20),
        (
            "/thrust_vector_sp",
            steps / (r.plant_hz / r.position_hz) as u64,
        ),
        (
            "/rate_thrust_sp",
            steps / (r.plant_hz / r.attitude_hz) as u64,
        ),
        ("/actuator", steps / (r.plant_hz / r.attitude_hz) as u64),
        ("/reference", 2),
        ("/change_result", 2),
    ]
    .into_iter()
    .collect();
    assert_eq!(published.states.len() as u64, steps);

    // Our reader.
    let ours = recorder::read(&file).unwrap();
    for (ch, n) in &expected {
        assert_eq!(ours.messages(ch).len() as u64, *n, "{ch}");
    }
    for ch in [
        "/vehicle/pose",
        "/reference/pose",
        "/truth/pose",
        "/tf",
        "/tracking",
    ] {
        assert!(!ours.messages(ch).is_empty(), "{ch} is empty");
    }
    assert_eq!(ours.metadata["quadstack"]["law"], "PID");
    assert_eq!(
        ours.metadata["recorder"]["messages /state"],
        steps.to_string()
    );
    // The applied changes, in the metadata too.
    let changes = &ours.metadata["changes"];
    assert_eq!(changes.len(), 2, "{changes:?}");
    assert!(
        changes["request 1"].starts_with("gains at 1.000 s (step 1000): applied, version 1"),
        "{changes:?}"
    );
    assert!(
        changes["request 2"].contains("trajectory at 2.000 s"),
        "{changes:?}"
    );
    assert_eq!(ours.attachments[0].0, "recorded.toml");
    assert_eq!(ours.attachments[0].2, SCENARIO.as_bytes());
    let results = ours.messages("/change_result");
    assert_eq!(results[0].1["accepted"], 1);
    let kp = results[0].1["gains"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["name"] == "kp")
        .map(|g| g["value"].clone());
    assert_eq!(kp, Some(serde_json::json!(6.0)), "{}", results[0].1);

    // The independent reader.
    let Some(v) = independent(
        "sim_records_every_topic_and_the_independent_reader_reads_what_was_published",
        &file,
    ) else {
        return;
    };
    assert_eq!(v["profile"], "quadstack");
    for (ch, n) in &expected {
        let c = &v["channels"][ch];
        assert_eq!(c["count"].as_u64(), Some(*n), "{ch}: {c}");
        assert_eq!(c["message_encoding"], "json", "{ch}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{ch}");
        assert_eq!(c["schema_is_json"], true, "{ch}");
    }
    assert_eq!(
        v["channels"]["/state"]["schema"],
        "quadstack.VehicleState.v1"
    );
    assert_eq!(
        v["channels"]["/vehicle/pose"]["schema"],
        "foxglove.PoseInFrame"
    );
    assert_eq!(v["channels"]["/tf"]["schema"], "foxglove.FrameTransform");
    assert_eq!(v["attachments"][0]["name"], "recorded.toml");
    // Every published state and thrust, to the last bit.
    let states = v["state"].as_array().unwrap();
    assert_eq!(states.len() as u64, steps);
    for s in states {
        let k = s[0].as_u64().unwrap();
        let p: [f64; 3] = std::array::from_fn(|i| s[i + 1].as_f64().unwrap());
        assert_eq!(published.states[&k], p, "state {k}");
    }
    let thrust = v["actuator"].as_array().unwrap();
    assert_eq!(thrust.len(), published.thrust.len());
    for t in thrust {
        let k = t[0].as_u64().unwrap();
        assert_eq!(published.thrust[&k], t[1].as_f64().unwrap(), "thrust {k}");
    }
}

/// The scenario without the fusing estimator (lockstep processes fly it bit for bit as the
/// in-process flight does).
fn stack_flight() -> String {
    SCENARIO.replace("estimator = \"complementary\"\n", "")
}

#[test]
fn up_records_the_running_stack_and_counts_what_it_missed() {
    let _serial = serial();
    let d = tmp("up");
    let dep = d.join("d.toml");
    std::fs::write(
        &dep,
        format!(
            "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\n{}\n",
            nest(&stack_flight())
        ),
    )
    .unwrap();
    let file = d.join("flight.mcap");
    let inst = format!("t{}-rec", std::process::id());
    let json = d.join("up.json");
    let o = bin()
        .args(["up", "--deployment"])
        .arg(&dep)
        .args(["--instance", &inst, "--json"])
        .arg(&json)
        .arg("--record")
        .arg(&file)
        .output()
        .unwrap();
    let _ = ipc::Bus::kill_and_purge(&inst);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        ipc::Bus::leftovers(&inst).is_empty(),
        "{:?}",
        ipc::Bus::leftovers(&inst)
    );
    let up: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(up["health"]["recorder"].is_object(), "{up}");

    let scenario = flight::scenario::Scenario::from_toml_str(&stack_flight(), &dep).unwrap();
    let published = capture(&scenario);
    let steps = published.states.len() as u64;
    let ours = recorder::read(&file).unwrap();
    assert_eq!(ours.metadata["quadstack"]["source"], "recorder process");
    assert_eq!(ours.attachments[0].0, "d.toml");
    // Nothing missed silently: every state the estimator wrote was recorded, or never seen
    // (missed, from the board's write counter), or read but dropped before the writer (its
    // queue full) — each counted per channel in the metadata, and the three add up exactly.
    let missed = |ch: &str| -> u64 {
        ours.metadata["recorder"]
            .get(&format!("missed {ch}"))
            .map_or(0, |n| n.parse().unwrap())
    };
    // All channels together (a dropped report of the counts included).
    let dropped: u64 = ours.metadata["recorder"]["dropped (writer queue full)"]
        .parse()
        .unwrap();
    // And per channel (services/recorder/src/lib.rs: every chain topic listed, 0 if none dropped).
    let dropped_on = ours
        .metadata
        .get("dropped (writer queue full)")
        .unwrap_or_else(|| {
            panic!(
                "no per-channel `dropped (writer queue full)` metadata: {:?}",
                ours.metadata.keys()
            )
        });
    let dropped_state: u64 = dropped_on["/state"].parse().unwrap();
    let per_channel: u64 = dropped_on.values().map(|n| n.parse::<u64>().unwrap()).sum();
    assert!(
        per_channel <= dropped,
        "dropped per channel {dropped_on:?} sum to more than the {dropped} dropped in all"
    );
    let got = ours.messages("/state");
    assert_eq!(
        got.len() as u64 + missed("/state") + dropped_state,
        steps,
        "/state: {} recorded + {} missed + {dropped_state} dropped must be the {steps} written",
        got.len(),
        missed("/state")
    );
    // How many it kept beside a lockstep flight on a shared machine is a throughput figure
    // (timing), not a pass/fail bound: printed, and only an empty recording fails.
    eprintln!(
        "recorder kept {} of {steps} states ({} missed, {dropped_state} dropped)",
        got.len(),
        missed("/state")
    );
    assert!(!got.is_empty(), "the recorder recorded no state");
    // The processes' states are the in-process flight's, bit for bit (lockstep).
    for (_, m) in got {
        let k = m["seq"].as_u64().unwrap();
        let p: [f64; 3] = std::array::from_fn(|i| m["p_ned_m"][i].as_f64().unwrap());
        assert_eq!(published.states[&k], p, "state {k}");
    }
    assert_eq!(ours.messages("/reference").len(), 2);
    assert_eq!(ours.messages("/change_result").len(), 2);
    assert!(!ours.messages("/health").is_empty());

    let Some(v) = independent(
        "up_records_the_running_stack_and_counts_what_it_missed",
        &file,
    ) else {
        return;
    };
    assert_eq!(
        v["channels"]["/state"]["count"].as_u64(),
        Some(got.len() as u64)
    );
    // The scripted changes are sent before the recorder starts: they are in the log as
    // position_control's answers.
    assert_eq!(v["channels"]["/change_result"]["count"].as_u64(), Some(2));
    assert_eq!(v["metadata"]["quadstack"]["source"], "recorder process");
}

#[test]
fn an_unwritable_log_is_reported_in_health_and_the_flight_goes_on() {
    let _serial = serial();
    let d = tmp("unwritable");
    let dep = d.join("d.toml");
    std::fs::write(
        &dep,
        format!(
            "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\n{}\n",
            nest(&short(&stack_flight()))
        ),
    )
    .unwrap();
    let inst = format!("t{}-recbad", std::process::id());
    let json = d.join("up.json");
    let o = bin()
        .args(["up", "--deployment"])
        .arg(&dep)
        .args(["--instance", &inst, "--json"])
        .arg(&json)
        .args(["--record", "/proc/quadstack-no/flight.mcap"])
        .output()
        .unwrap();
    let _ = ipc::Bus::kill_and_purge(&inst);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let up: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let why = up["health"]["recorder"]["last_refusal"].as_str().unwrap();
    assert!(why.contains("not recording"), "{why}");
    assert!(why.contains("/proc/quadstack-no/flight.mcap"), "{why}");
    assert_eq!(up["health"]["recorder"]["restarts"], 0, "{up}");
}

#[test]
fn truncated_foreign_and_absent_logs_are_refused_with_the_reason() {
    let _serial = serial();
    let d = tmp("bad");
    let sc = d.join("s.toml");
    std::fs::write(&sc, short(SCENARIO)).unwrap();
    let good = d.join("good.mcap");
    sim_record(&sc, &good);
    let bytes = std::fs::read(&good).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let text = d.join("notes.mcap");
    std::fs::write(&text, "not a flight").unwrap();
    for (f, why) in [
        (&cut, "truncated"),
        (&text, "not an MCAP file"),
        (&d.join("absent.mcap"), "No such file"),
    ] {
        let e = recorder::read(f).unwrap_err().to_string();
        assert!(
            e.contains(why) && e.contains(&f.display().to_string()),
            "{e}"
        );
    }
    // An MCAP file of another tool: no quadstack channels.
    let other = d.join("other.mcap");
    {
        let w = mcap_writer(&other);
        w.finish().unwrap();
    }
    let e = recorder::read(&other).unwrap_err().to_string();
    assert!(e.contains("not a quadstack flight"), "{e}");
}

fn mcap_writer(p: &Path) -> recorder::Log<std::io::BufWriter<std::fs::File>> {
    recorder::Log::create(p).unwrap()
}

#[test]
fn a_recorded_flight_exports_as_ulog_that_pyulog_reads() {
    let _serial = serial();
    let d = tmp("ulog");
    let sc = d.join("s.toml");
    std::fs::write(&sc, short(SCENARIO)).unwrap();
    let log = d.join("f.mcap");
    sim_record(&sc, &log);
    let ulg = d.join("f.ulg");
    let o = bin()
        .arg("export")
        .arg(&log)
        .arg("--ulog")
        .arg(&ulg)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ours = recorder::read(&log).unwrap();
    // A file that is not a flight is refused, nothing written.
    let bad = d.join("bad.ulg");
    let o = bin()
        .arg("export")
        .arg(&sc)
        .arg("--ulog")
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!o.status.success() && !bad.exists());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not an MCAP file"));
    let Some(python) = std::env::var_os("QUADSTACK_PYTHON") else {
        not_run(
            "a_recorded_flight_exports_as_ulog_that_pyulog_reads",
            "QUADSTACK_PYTHON is not set, pyulog did not read the export (.ci/run sets it)",
        );
        return;
    };
    let o = Command::new(python)
        .arg(root().join("python/read_ulog.py"))
        .arg(&ulg)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "read_ulog.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    // Every topic of the export (src/ulog.rs) against its channel: the count, the first and
    // last timestamps [µs], and one field of the first and the last sample (as the f32 the
    // export writes).
    fn at(m: &Value, k: &str, i: usize) -> f32 {
        m[k][i].as_f64().unwrap() as f32
    }
    type Field = fn(&Value) -> f32;
    let topics: [(&str, &str, &str, Field); 5] = [
        ("vehicle_local_position", "/state", "z", |m| {
            at(m, "p_ned_m", 2)
        }),
        ("vehicle_attitude", "/state", "q[0]", |m| at(m, "q_wxyz", 0)),
        ("vehicle_angular_velocity", "/state", "xyz[2]", |m| {
            at(m, "w_frd_rad_s", 2)
        }),
        ("vehicle_local_position_setpoint", "/tracking", "x", |m| {
            at(m, "reference_ned_m", 0)
        }),
        (
            "vehicle_rates_setpoint",
            "/rate_thrust_sp",
            "thrust_body[2]",
            |m| -(m["thrust_normalised"].as_f64().unwrap() as f32),
        ),
    ];
    for (topic, channel, f, of) in topics {
        let t = &v["topics"][topic];
        let msgs = ours.messages(channel);
        assert!(!msgs.is_empty(), "{channel} is empty");
        let (first, last) = (&msgs[0], msgs.last().unwrap());
        assert_eq!(
            t["count"].as_u64(),
            Some(msgs.len() as u64),
            "{topic}: count against {channel}'s: {t}"
        );
        assert_eq!(
            t["first_timestamp_us"].as_u64(),
            Some(first.0 / 1000),
            "{topic}: first timestamp: {t}"
        );
        assert_eq!(
            t["last_timestamp_us"].as_u64(),
            Some(last.0 / 1000),
            "{topic}: last timestamp: {t}"
        );
        assert_eq!(
            t["first"][f].as_f64().map(|x| x as f32),
            Some(of(&first.1)),
            "{topic}.{f}: first sample against {channel}'s {}",
            first.1
        );
        assert_eq!(
            t["last"][f].as_f64().map(|x| x as f32),
            Some(of(&last.1)),
            "{topic}.{f}: last sample against {channel}'s {}",
            last.1
        );
    }
    assert_eq!(v["info"]["sys_name"], "quadstack", "{}", v["info"]);
}

#[test]
fn a_full_disk_stops_the_log_not_the_flight_and_health_says_so() {
    let _serial = serial();
    // /dev/full takes the file's creation and refuses every write (ENOSPC), as a full disk.
    if !Path::new("/dev/full").exists() {
        eprintln!("no /dev/full here: the full-disk case did not run");
        return;
    }
    let d = tmp("full");
    let dep = d.join("d.toml");
    std::fs::write(
        &dep,
        format!(
            "mode = \"lockstep\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\n{}\n",
            nest(&stack_flight())
        ),
    )
    .unwrap();
    let inst = format!("t{}-recfull", std::process::id());
    let json = d.join("up.json");
    let o = bin()
        .args(["up", "--deployment"])
        .arg(&dep)
        .args(["--instance", &inst, "--json"])
        .arg(&json)
        .args(["--record", "/dev/full"])
        .output()
        .unwrap();
    let _ = ipc::Bus::kill_and_purge(&inst);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let up: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(up["runs"][0]["diverged"], false, "{up}");
    let why = up["health"]["recorder"]["last_refusal"].as_str().unwrap();
    assert!(why.contains("recording stopped"), "{why}");
    assert!(why.contains("No space left"), "{why}");
}
