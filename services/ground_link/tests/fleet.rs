//! A fleet: three stacks (vehicle ids 1-3) on one machine, each ground link connected to one
//! Zenoh router (`gcs router`, a session in router mode), and one ground station connected
//! to the router that sees all three, in either telemetry encoding.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

struct Router(std::process::Child);

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Three real-time stacks and a router share the machine's cores (two in CI), so the stacks
/// fly at low rates (the plant 100 Hz, both loops on every step or every other: what a PX4
/// deployment flies at, `configs/deployments/px4-offboard.toml`), and nothing waits on them
/// but a generous deadline: each vehicle's whole telemetry row — its position, law, all five
/// processes and the tracking error — must appear within it, however long the stacks take to
/// start.
#[test]
fn a_ground_station_sees_three_vehicles_through_one_router() {
    let rport = ipc::free_loopback_ports(1).unwrap()[0];
    let router = Router(
        Command::new(env!("CARGO_BIN_EXE_gcs"))
            .args(["router", "--listen"])
            .arg(format!("tcp/127.0.0.1:{rport}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Longer than the deadline below: the stacks fly until they are dropped.
    let flight = "law = \"PID\"\nduration_s = 600.0\ntrajectory = { kind = \"hover\" }\n\
                  [flight.rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50";
    let _stacks: Vec<_> = (1..=3)
        .map(|i| {
            common::start_gl(
                &format!("fl{i}x"),
                "realtime",
                // Vehicle 2 in the default encoding (the wire codec), the others in JSON: the
                // ground station reads both.
                &format!(
                    "vehicle_id = \"{i}\"\n{}\ntelemetry_hz = 10.0\nconnect = [\"tcp/127.0.0.1:{rport}\"]",
                    if i == 2 { "" } else { "encoding = \"json\"" }
                ),
                flight,
                None,
            )
        })
        .collect();
    let deadline = Duration::from_secs(180);
    let end = Instant::now() + deadline;
    loop {
        let o = Command::new(env!("CARGO_BIN_EXE_gcs"))
            .arg("--connect")
            .arg(format!("tcp/127.0.0.1:{rport}"))
            .args(["watch", "--seconds", "2", "--json"])
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        let last = out
            .lines()
            .last()
            .and_then(|l| serde_json::from_str(l).ok())
            .unwrap_or(serde_json::Value::Null);
        let complete = ["1", "2", "3"].iter().all(|id| {
            last[id]["position_ned_m"].is_array()
                && last[id]["law"] == "PID"
                && last[id]["processes"] == 5
                && last[id]["error_ned_m"].is_array()
        });
        if complete {
            break;
        }
        assert!(
            Instant::now() < end,
            "all three vehicles in the fleet table, each with its position, law PID, 5 \
             processes and the tracking error: not within {deadline:?}; the last table: {last}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(router);
}
