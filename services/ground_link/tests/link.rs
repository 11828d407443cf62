//! The ground link in a running stack, driven by the `gcs` ground station over Zenoh on
//! loopback: gains read and set (the reply after position_control applied them), bad
//! requests refused with a reason and nothing changed, a law switch, telemetry.

use std::path::PathBuf;
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

fn quadstack() -> PathBuf {
    // target/release/deps/link-… → target/release/quadstack (the workspace build makes it).
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().join("quadstack")
}

struct Stack {
    child: Option<Child>,
    instance: String,
}

impl Drop for Stack {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // SIGTERM first: the supervisor stops its processes; then make sure.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
            let deadline = Instant::now() + Duration::from_secs(5);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        if let Ok(nodes) = ipc::Bus::live_nodes(&self.instance) {
            for (_, pid) in nodes.into_iter().flat_map(|(n, p)| p.map(|p| (n, p))) {
                unsafe {
                    libc::kill(pid, libc::SIGKILL);
                }
            }
        }
        let _ = ipc::Bus::purge(&self.instance);
    }
}

fn gcs(port: u16, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gcs"))
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .arg("--vehicle")
        .arg("t1")
        .arg("--timeout")
        .arg("2")
        .args(args)
        .output()
        .unwrap()
}

fn json(o: &Output) -> serde_json::Value {
    let s = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(s.lines().next().unwrap_or("null")).unwrap_or(serde_json::Value::Null)
}

#[test]
fn a_ground_station_reads_and_changes_a_flying_stack() {
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let instance = format!("gl{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("quadstack-gl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dep = dir.join("d.toml");
    std::fs::write(
        &dep,
        format!(
            "mode = \"realtime\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"ground_link\"]\n\
             [ground_link]\nlisten = \"tcp/127.0.0.1:{port}\"\nvehicle_id = \"t1\"\nencoding = \"json\"\n\
             [flight]\nlaw = \"PID\"\nduration_s = 120.0\ntrajectory = {{ kind = \"hover\" }}\n"
        ),
    )
    .unwrap();
    let child = Command::new(quadstack())
        .arg("up")
        .arg("--deployment")
        .arg(&dep)
        .arg("--instance")
        .arg(&instance)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let _stack = Stack {
        child: Some(child),
        instance,
    };
    // Up when the ground link answers.
    let deadline = Instant::now() + Duration::from_secs(30);
    let first = loop {
        let o = gcs(port, &["gains", "get", "PID"]);
        if o.status.success() {
            break json(&o);
        }
        assert!(Instant::now() < deadline, "the ground link never answered");
        std::thread::sleep(Duration::from_millis(100));
    };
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
    let v = json(&gcs(port, &["gains", "get", "PID"]));
    assert_eq!(v["gains"]["kp"], 6.0);
    assert_eq!(v["version"], 1);

    let o = gcs(port, &["law", "set", "SM"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&o)["law"], "SM");
    assert_eq!(json(&o)["version"], 2);

    // Telemetry: the state (JSON, as the deployment asks) and the control summary.
    let o = gcs(port, &["watch", "--count", "40"]);
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("quadstack/t1/telemetry/state"), "{out}");
    assert!(out.contains("position_ned_m"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}
