//! The ground link in a running stack, driven by the `gcs` ground station over Zenoh on
//! loopback: gains read and set (the reply after position_control applied them), bad
//! requests refused with a reason and nothing changed, a law switch, telemetry.

mod common;

use std::process::Output;

use common::gcs;

fn json(o: &Output) -> serde_json::Value {
    let s = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(s.lines().next().unwrap_or("null")).unwrap_or(serde_json::Value::Null)
}

#[test]
fn a_ground_station_reads_and_changes_a_flying_stack() {
    let (_stack, port) = common::start("gl");
    // Up when the ground link answers.
    let first = common::ready(port);
    assert_eq!(first["gains"]["kp"], 5.0);
    assert_eq!(first["version"], 0);

    let o = gcs(port, &["gains", "set", "PID", "kp=6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    assert_eq!(v["ok"], true);
    assert_eq!(v["applied"]["kp"], 6.0);
    assert_eq!(
        v["version"], 1,
        "answered after position_control applied it"
    );

    // Refused with the reason, nothing changed.
    for (args, why) in [
        (&["gains", "set", "PID", "kp=-1"][..], "kp"),
        (&["gains", "set", "PID", "ki=61"], "unstable"),
        (&["gains", "set", "PID", "kq=1"], "kq"),
        (&["gains", "set", "LQR", "kp=1"], "unknown law"),
        (&["law", "set", "LQR"], "unknown law"),
        (&["trajectory", "circular", "radius_m=-2"], "radius_m"),
    ] {
        let o = gcs(port, args);
        assert!(!o.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(why), "{args:?}: {err}");
    }
    // The answer carries the margins the applied gains fly with (the rule book's model).
    let m = &v["margins"];
    assert!(m["xy"]["gain_up"].as_f64().is_some_and(|g| g > 1.7), "{v}");
    assert!(
        m["z"]["phase_deg"].as_f64().is_some_and(|p| p > 30.0),
        "{v}"
    );
    // A gain short of margin is refused with the margin and the nearest acceptable value;
    // a dry run answers the margins and applies nothing.
    let o = gcs(port, &["gains", "set", "PID", "kp=150"]);
    assert!(!o.status.success(), "kp 150 was accepted");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("gains.kp") && err.contains("margin") && err.contains("nearest acceptable"),
        "{err}"
    );
    let o = gcs(port, &["gains", "set", "--dry-run", "PID", "kp=7"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let d = json(&o);
    assert_eq!(d["dry_run"], true, "{d}");
    assert_eq!(d["would_apply"]["kp"], 7.0, "{d}");
    assert!(d["margins"]["xy"]["phase_deg"].is_number(), "{d}");
    let o = gcs(port, &["gains", "set", "--dry-run", "PID", "kp=150"]);
    assert!(!o.status.success(), "a dry run of kp 150 was accepted");
    let v = json(&gcs(port, &["gains", "get", "PID"]));
    assert_eq!(
        v["gains"]["kp"], 6.0,
        "nothing applied by the refusal or the dry runs"
    );
    assert_eq!(v["version"], 1);

    let o = gcs(port, &["law", "set", "SM"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&o)["law"], "SM");
    assert_eq!(json(&o)["version"], 2);

    // Telemetry: the state (JSON, as the deployment asks) and the control summary.
    let o = gcs(port, &["watch", "--raw", "--count", "40"]);
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("quadstack/t1/telemetry/state"), "{out}");
    assert!(out.contains("position_ned_m"), "{out}");
}

/// Kills and reaps its processes, and removes the instance, on drop.
struct Procs(Vec<std::process::Child>, String);

impl Drop for Procs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = ipc::Bus::kill_and_purge(&self.1);
    }
}

/// With no position_control running (the window of a restart, here: none started), a change
/// is refused at once, naming why, and never sent: it cannot wait in the topic's history for
/// the next position_control to apply after the operator was told it was not. The flight
/// recorder reads the change topics too, so its delivery must not pass for position_control's.
#[test]
fn a_change_with_no_position_control_running_is_refused_and_not_sent() {
    let dir = std::env::temp_dir().join(format!("quadstack-glnopos-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let dep = dir.join("d.toml");
    std::fs::write(
        &dep,
        format!(
            "mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"ground_link\", \"recorder\"]\n\
             [ground_link]\nlisten = \"tcp/127.0.0.1:{port}\"\nvehicle_id = \"t1\"\nencoding = \"json\"\n\
             [recorder]\npath = \"{}\"\n\
             [flight]\nlaw = \"PID\"\nduration_s = 60.0\ntrajectory = {{ kind = \"hover\" }}\n",
            dir.join("rec.mcap").display()
        ),
    )
    .unwrap();
    let instance = format!("glnopos{}", std::process::id());
    let bin = common::quadstack().parent().unwrap().to_path_buf();
    let spawn = |name: &str| {
        std::process::Command::new(bin.join(name))
            .arg("--deployment")
            .arg(&dep)
            .arg("--instance")
            .arg(&instance)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let procs = Procs(
        vec![spawn("recorder"), spawn("ground_link")],
        instance.clone(),
    );
    common::ready(port);
    // The recorder is reading the gains topic: a send would be delivered to it.
    common::wait_until(
        "the recorder's node",
        std::time::Duration::from_secs(30),
        || {
            ipc::Bus::live_nodes(&instance)
                .unwrap()
                .iter()
                .any(|(n, _)| n == "recorder")
        },
    );
    let o = gcs(port, &["gains", "set", "PID", "kp=6"]);
    assert!(!o.status.success(), "accepted with no position_control");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("position_control is not running"), "{err}");
    let v = json(&gcs(port, &["gains", "get", "PID"]));
    assert_eq!(v["gains"]["kp"], 5.0, "{v}");
    drop(procs);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pid of `process` in `instance`.
fn pid_of(instance: &str, process: &str) -> i32 {
    ipc::Bus::live_nodes(instance)
        .unwrap()
        .into_iter()
        .find(|(n, _)| n == process)
        .and_then(|(_, p)| p)
        .unwrap_or_else(|| panic!("{process} is not running"))
}

/// A request whose deadline passes while position_control is stopped (SIGSTOP) is answered
/// "not in time" and never applied when position_control runs again: the next change's
/// answer, which carries all the law's applied gains, still has the old kp.
#[test]
fn a_request_whose_deadline_passed_is_never_applied() {
    let (stack, port) = common::start("gldl");
    common::ready(port);
    // Stopped in its loop, not in its start-up (which would time out and restart it).
    common::stepping(port, "position_control");
    let pid = pid_of(stack.instance(), "position_control");
    unsafe {
        libc::kill(pid, libc::SIGSTOP);
    }
    // gcs waits longer than the ground link's answer timeout (3 s) and its grace: the answer
    // is the ground link's "not in time", given after the deadline passed.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args([
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--vehicle",
            "t1",
        ])
        .args(["--timeout", "8", "gains", "set", "PID", "kp=6"])
        .output()
        .unwrap();
    unsafe {
        libc::kill(pid, libc::SIGCONT);
    }
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("did not answer in time"),
        "answered while position_control was stopped: {err}"
    );
    let o = gcs(port, &["gains", "set", "PID", "kd=5.5"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    assert_eq!(v["applied"]["kd"], 5.5, "{v}");
    assert_eq!(v["applied"]["kp"], 5.0, "the expired kp=6 was applied: {v}");
    let v = json(&gcs(port, &["gains", "get", "PID"]));
    assert_eq!(v["gains"]["kp"], 5.0, "{v}");
}

/// The ground link's view of the gains follows position_control's answers, scripted
/// `[[changes]]` included: `gains get` shows the scripted gains under the new version.
#[test]
fn gains_get_shows_the_scripted_changes() {
    let (_stack, port) = common::start_with(
        "glsc",
        "realtime",
        "law = \"PID\"\nduration_s = 120.0\ntrajectory = { kind = \"hover\" }\n\
         [[flight.changes]]\nat_s = 1.0\ngains = { kp = 7.0 }\n",
        None,
    );
    common::ready(port);
    let mut last = serde_json::Value::Null;
    common::wait_until(
        "the scripted kp = 7 in gains get",
        std::time::Duration::from_secs(30),
        || {
            last = json(&gcs(port, &["gains", "get", "PID"]));
            last["gains"]["kp"] == 7.0
        },
    );
    assert!(last["version"].as_u64().unwrap() >= 1, "{last}");
}
