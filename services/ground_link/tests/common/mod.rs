//! A stack with a ground link, started for a test and stopped (children reaped) on drop.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

pub fn quadstack() -> PathBuf {
    // target/release/deps/link-… → target/release/quadstack (the workspace build makes it).
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().join("quadstack")
}

pub struct Stack {
    pub child: Option<Child>,
    instance: String,
    dir: PathBuf,
}

impl Stack {
    /// The stack's iceoryx2 instance (for `ipc::Bus::live_nodes`).
    pub fn instance(&self) -> &str {
        &self.instance
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        // A failing test shows what the stack said (its log is removed with the directory).
        if std::thread::panicking() {
            let log = std::fs::read_to_string(self.dir.join("up.log")).unwrap_or_default();
            let tail: Vec<&str> = log.lines().rev().take(60).collect();
            eprintln!("--- the stack's last {} log lines ---", tail.len());
            for l in tail.into_iter().rev() {
                eprintln!("{l}");
            }
        }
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
        let _ = ipc::Bus::kill_and_purge(&self.instance);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Start `quadstack up` on a real-time deployment with a ground link on a free loopback
/// port, vehicle id `t1`, JSON telemetry; returns the guard and the port.
pub fn start(tag: &str) -> (Stack, u16) {
    start_with(
        tag,
        "realtime",
        "law = \"PID\"\nduration_s = 120.0\ntrajectory = { kind = \"hover\" }",
        None,
    )
}

/// [`start`] with the mode and the `[flight]` table given, and `--json` to `json`.
pub fn start_with(
    tag: &str,
    mode: &str,
    flight: &str,
    json: Option<&std::path::Path>,
) -> (Stack, u16) {
    start_gl(
        tag,
        mode,
        "vehicle_id = \"t1\"\nencoding = \"json\"",
        flight,
        json,
    )
}

/// [`start_with`] with the `[ground_link]` lines (besides `listen`) given.
pub fn start_gl(
    tag: &str,
    mode: &str,
    ground_link: &str,
    flight: &str,
    json: Option<&std::path::Path>,
) -> (Stack, u16) {
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let s = start_listen(
        tag,
        mode,
        &format!("tcp/127.0.0.1:{port}"),
        ground_link,
        flight,
        json,
    );
    (s, port)
}

/// [`start_gl`] listening on `listen`.
pub fn start_listen(
    tag: &str,
    mode: &str,
    listen: &str,
    ground_link: &str,
    flight: &str,
    json: Option<&std::path::Path>,
) -> Stack {
    let instance = format!("{tag}{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("quadstack-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dep = dir.join("d.toml");
    std::fs::write(
        &dep,
        format!(
            "mode = \"{mode}\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\", \"ground_link\"]\n\
             [ground_link]\nlisten = \"{listen}\"\n{ground_link}\n\
             [flight]\n{flight}\n"
        ),
    )
    .unwrap();
    let mut cmd = Command::new(quadstack());
    cmd.arg("up")
        .arg("--deployment")
        .arg(&dep)
        .arg("--instance")
        .arg(&instance);
    if let Some(j) = json {
        cmd.arg("--json").arg(j);
    }
    let log = std::fs::File::create(dir.join("up.log")).unwrap();
    let child = cmd
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    Stack {
        child: Some(child),
        instance,
        dir,
    }
}

/// The `[ground_link]` lines (vehicle `t1`) that turn the shipped access control on
/// (`configs/zenoh/ground-link-acl.json5`) with a dictionary written to `dir`: users `viewer`
/// (password `view-only`) and `gcs` (`s3cret-ground`).
pub fn acl_lines(dir: &std::path::Path) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let dict = dir.join("users.txt");
    std::fs::write(&dict, "viewer:view-only\ngcs:s3cret-ground\n").unwrap();
    let acl = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/zenoh/ground-link-acl.json5"
    );
    format!(
        "vehicle_id = \"t1\"\nzenoh_config = \"{acl}\"\nusrpwd_dictionary = \"{}\"",
        dict.display()
    )
}

/// A CA and a certificate for `localhost` signed by it, made now (rcgen; no key is
/// committed), written to `dir`: the CA's, the certificate's and its key's PEM files.
pub fn localhost_pki(dir: &std::path::Path) -> (PathBuf, PathBuf, PathBuf) {
    std::fs::create_dir_all(dir).unwrap();
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    // Names of their own: with rcgen's default name on both, OpenSSL (Python's ssl) takes the
    // certificate for a self-signed one.
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "quadstack test CA");
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let key = rcgen::KeyPair::generate().unwrap();
    let mut params = rcgen::CertificateParams::new(vec!["localhost".to_string()]).unwrap();
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "localhost");
    let cert = params.signed_by(&key, &ca, &ca_key).unwrap();
    let (ca_pem, cert_pem, key_pem) = (
        dir.join("ca.pem"),
        dir.join("cert.pem"),
        dir.join("key.pem"),
    );
    std::fs::write(&ca_pem, ca.pem()).unwrap();
    std::fs::write(&cert_pem, cert.pem()).unwrap();
    std::fs::write(&key_pem, key.serialize_pem()).unwrap();
    (ca_pem, cert_pem, key_pem)
}

/// Wait (with a deadline) until `ready` holds.
pub fn wait_until(what: &str, deadline: Duration, mut ready: impl FnMut() -> bool) {
    let end = Instant::now() + deadline;
    while !ready() {
        assert!(Instant::now() < end, "{what}: not within {deadline:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `gcs --connect tcp/127.0.0.1:<port> --vehicle t1 --timeout 2 ARGS...`
pub fn gcs(port: u16, args: &[&str]) -> std::process::Output {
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

/// Wait until the ground link answers a gains query; returns the answer.
pub fn ready(port: u16) -> serde_json::Value {
    let mut first = serde_json::Value::Null;
    wait_until("the ground link answering", Duration::from_secs(30), || {
        let o = gcs(port, &["gains", "get", "PID"]);
        first = serde_json::from_str(
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .next()
                .unwrap_or("null"),
        )
        .unwrap_or(serde_json::Value::Null);
        o.status.success()
    });
    first
}

/// Wait (deadline 60 s) until `process` reports health from its loop in the vehicle's
/// telemetry (`iterations` > 0): past its start-up. [`ready`] says only that the ground link
/// answers; a process signalled before its loop runs (still waiting for its peers) would time
/// out of its start-up and be restarted, which is not what a test of its loop means to test.
pub fn stepping(port: u16, process: &str) {
    fn steps(v: &serde_json::Value, process: &str) -> bool {
        match v {
            serde_json::Value::Array(a) => a.iter().any(|x| steps(x, process)),
            serde_json::Value::Object(o) => {
                (o.get("process").and_then(|p| p.as_str()) == Some(process)
                    && o.get("iterations").and_then(|i| i.as_u64()).unwrap_or(0) > 0)
                    || o.values().any(|x| steps(x, process))
            }
            _ => false,
        }
    }
    let mut watch = Command::new(env!("CARGO_BIN_EXE_gcs"))
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .args(["--vehicle", "t1", "watch", "--raw"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let out = watch.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seen = false;
    while !seen {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) => {
                seen = serde_json::from_str::<serde_json::Value>(&line)
                    .is_ok_and(|v| steps(&v["value"], process));
            }
            Err(_) => break,
        }
    }
    let _ = watch.kill();
    let _ = watch.wait();
    assert!(
        seen,
        "{process} reported no health from its loop within 60 s"
    );
}
