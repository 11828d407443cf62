//! quadstack as PX4's simulator (`px4_sim`) against an independent client:
//! `peers/hil_client.py`, a stand-in PX4 written with pymavlink (PyPI) that connects to the
//! HIL port as PX4 SITL does, reads HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION and answers
//! with HIL_ACTUATOR_CONTROLS. `.ci/run` makes the venv and sets QUADSTACK_PYTHON; without it
//! these tests do nothing and say so on the process's stderr (`NOT RUN: <test>: ...`, which
//! `.ci/run` fails on).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "../../peer_test.rs"]
mod common;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn python(test: &str) -> Option<PathBuf> {
    common::python(test, "the pymavlink HIL client")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The simulator, killed and reaped on drop.
struct Server {
    child: Child,
    log: PathBuf,
    port: u16,
}

impl Server {
    fn start(name: &str, extra: &[&str]) -> Self {
        let port = common::free_tcp_port();
        let dir = std::env::temp_dir().join(format!("qs-hil-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("px4_sim.log");
        let child = Command::new(env!("CARGO_BIN_EXE_px4_sim"))
            .arg("--scenario")
            .arg(root().join("configs/scenarios/hover.toml"))
            .arg("--listen")
            .arg(format!("127.0.0.1:{port}"))
            .arg("--timeout-s")
            .arg("3")
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let s = Self { child, log, port };
        s.wait_log("listening on tcp", Duration::from_secs(20));
        s
    }
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
    /// Stop it (SIGTERM, as the supervisor does) and wait: its log with the run's summary.
    fn stop(&mut self) -> String {
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.log()
    }
    fn wait_log(&self, what: &str, within: Duration) -> String {
        common::wait_log(&self.log, "px4_sim", what, within)
    }
    /// Run the client in `mode`; its one-line JSON report.
    fn client(&self, py: &PathBuf, mode: &str) -> Value {
        let out = Command::new(py)
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/peers/hil_client.py"
            ))
            .arg("--port")
            .arg(self.port.to_string())
            .arg("--mode")
            .arg(mode)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "client `{mode}` failed: {}\npx4_sim's log:\n{}",
            String::from_utf8_lossy(&out.stderr),
            self.log()
        );
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
            panic!(
                "client `{mode}`: no JSON ({e}): {}",
                String::from_utf8_lossy(&out.stdout)
            )
        })
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        common::stop_and_reap(std::slice::from_mut(&mut self.child));
    }
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("`{k}` missing in {v}"))
}

#[test]
fn a_pymavlink_client_gets_px4s_sensors_and_flies_the_plant_in_lockstep() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("a_pymavlink_client_gets_px4s_sensors_and_flies_the_plant_in_lockstep")
    else {
        return;
    };
    let runs: Vec<Value> = (0..2)
        .map(|i| {
            let mut s = Server::start(&format!("check{i}"), &[]);
            let mut r = s.client(&py, "check");
            let log = s.wait_log("first actuator message", Duration::from_secs(5));
            assert!(log.contains("lockstep from now on"), "{log}");
            let log = s.stop();
            let digest = log
                .lines()
                .find_map(|l| l.split("sensor stream digest ").nth(1))
                .unwrap_or_else(|| panic!("no digest in the log:\n{log}"))
                .to_string();
            r["server_digest"] = Value::String(digest);
            r
        })
        .collect();
    let r = &runs[0];
    eprintln!("{r}");
    // HIL_SENSOR every 4 ms of simulated time (250 Hz), while PX4 boots and in lockstep.
    assert_eq!(r["boot_sensor_dt_us"], serde_json::json!([4000]));
    assert_eq!(r["lockstep_sensor_dt_us"], serde_json::json!([4000]));
    // Every field fresh in each message (accel, gyro, mag, pressures, altitude, temperature).
    assert_eq!(r["fields_updated"].as_u64(), Some(0x1FFF));
    // Standing still: the accelerometer reads −g along body z (FRD), not free fall.
    for k in ["boot_zacc_mean", "rest_zacc_mean"] {
        assert!((f(r, k) + 9.80665).abs() < 0.2, "{k} {}", f(r, k));
    }
    // PX4's SITL home (488 m AMSL): ISA pressure 956.0 hPa, 11.8 °C; the field of Zurich.
    assert!((f(r, "abs_pressure_hpa") - 955.98).abs() < 0.5, "{r}");
    assert!((f(r, "pressure_alt_m") - 488.0).abs() < 0.3, "{r}");
    assert!((f(r, "temperature_c") - 11.83).abs() < 0.2, "{r}");
    let mag: Vec<f64> = r["mag_gauss"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        (mag[0] - 0.215).abs() < 0.01 && mag[1].abs() < 0.02 && (mag[2] - 0.427).abs() < 0.01,
        "{mag:?}"
    );
    // HIL_GPS at 10 Hz (every 25th sensor message), a 3-D fix at home.
    let g = &r["gps"];
    assert_eq!(g["fix_type"].as_u64(), Some(3), "{g}");
    assert!(g["satellites"].as_u64().unwrap() >= 6);
    assert!((g["lat"].as_i64().unwrap() - 473_977_420).abs() < 50, "{g}");
    assert!((g["lon"].as_i64().unwrap() - 85_455_940).abs() < 50, "{g}");
    assert!((g["alt_mm"].as_i64().unwrap() - 488_000).abs() < 200, "{g}");
    assert_eq!(r["sensors_between_gps"], serde_json::json!([25]));
    // Motors at 0: on the ground (HIL_STATE_QUATERNION's altitude, mm AMSL) — no sinking.
    assert_eq!(r["rest_alt_mm"].as_i64(), Some(488_000), "{r}");
    // Full throttle for 1 s: it climbs (Iris: 28 N of thrust for 15 N of weight).
    let climbed = (r["full_alt_mm"].as_i64().unwrap() - 488_000) as f64 / 1000.0;
    assert!(climbed > 1.0, "climbed only {climbed} m at full throttle");
    assert!(f(r, "full_vz_cm_s") < -100.0, "{r}");
    // Felt as more than 1 g upwards.
    assert!(f(r, "full_zacc_mean") < -12.0, "{r}");
    // Disarmed: the rotors stop, the climb turns into a fall.
    assert!(
        f(r, "disarmed_vz_cm_s") > f(r, "full_vz_cm_s") + 300.0,
        "{r}"
    );
    // It falls back, rests on the ground (never below it, no bounce) and takes off again.
    assert_eq!(r["landed_alt_mm"].as_i64(), Some(488_000), "{r}");
    assert_eq!(r["landed_vz_cm_s"].as_i64(), Some(0), "{r}");
    assert!(r["lowest_alt_mm"].as_i64().unwrap() >= 488_000, "{r}");
    assert!(r["again_alt_mm"].as_i64().unwrap() > 489_000, "{r}");
    // Lockstep is deterministic: the same answers give the same sensor stream, bit for bit
    // (time_usec aside: how long PX4's boot took on the wall clock moves the clock's start).
    // The server's digest covers every HIL_SENSOR/GPS/STATE payload it sent once the plant
    // stepped (750 answers here).
    let d0 = runs[0]["server_digest"].as_str().unwrap();
    assert_eq!(d0, runs[1]["server_digest"].as_str().unwrap());
    let n: u64 = d0
        .split(" over ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(n >= 1700, "{d0}");
}

#[test]
fn bad_clients_are_dropped_or_refused_and_the_next_is_served() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("bad_clients_are_dropped_or_refused_and_the_next_is_served") else {
        return;
    };
    let s = Server::start("bad", &[]);
    // Connects and sends nothing: dropped after the timeout (3 s) with a reason.
    let r = s.client(&py, "silent");
    assert!(!r["dropped_after_s"].is_null(), "never dropped: {r}");
    s.wait_log("sent nothing for 3 s", Duration::from_secs(5));
    // Garbage, a NaN output, an output of 7: refused, the plant does not step on them.
    let r = s.client(&py, "bad");
    assert_eq!(r["stepped_on_bad"], Value::Bool(false), "{r}");
    assert!(f(&r, "alt_moved_mm") <= 1.0, "{r}");
    let log = s.wait_log("is outside the motors' [0, 1]", Duration::from_secs(5));
    assert!(log.contains("control 0 is not a number"), "{log}");
    // A second client while one is served: refused with a reason; the first goes on.
    let r = s.client(&py, "second");
    assert_eq!(r["second_refused"], Value::Bool(true), "{r}");
    s.wait_log("a second client from", Duration::from_secs(5));
    // A client that disconnects mid-flight: the next connection is served, the clock goes on.
    let r = s.client(&py, "reconnect");
    assert!(
        r["second_first_time_us"].as_u64().unwrap() > r["first_last_time_us"].as_u64().unwrap(),
        "{r}"
    );
    let log = s.log();
    // Its going away was noticed: a FIN ("closed the connection"), or a RST when the client
    // closed with our frames still unread in its receive buffer (TCP's rule; the order of
    // that race is the machine's).
    assert!(
        log.contains("closed the connection") || log.contains("Connection reset by peer"),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");
}
