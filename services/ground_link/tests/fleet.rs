//! A fleet: three stacks (vehicle ids 1-3) on one machine, each ground link connected to one
//! Zenoh router (`gcs router`, a session in router mode), and one ground station connected
//! to the router that sees all three, in either telemetry encoding.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

struct Router(std::process::Child);

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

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
    let flight = "law = \"PID\"\nduration_s = 120.0\ntrajectory = { kind = \"hover\" }";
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
    let mut last = serde_json::Value::Null;
    common::wait_until(
        "all three vehicles in the fleet table",
        Duration::from_secs(60),
        || {
            let o = Command::new(env!("CARGO_BIN_EXE_gcs"))
                .arg("--connect")
                .arg(format!("tcp/127.0.0.1:{rport}"))
                .args(["watch", "--seconds", "2", "--json"])
                .output()
                .unwrap();
            let out = String::from_utf8_lossy(&o.stdout);
            last = out
                .lines()
                .last()
                .and_then(|l| serde_json::from_str(l).ok())
                .unwrap_or(serde_json::Value::Null);
            ["1", "2", "3"]
                .iter()
                .all(|id| last[id]["position_ned_m"].is_array() && last[id]["law"] == "PID")
        },
    );
    for id in ["1", "2", "3"] {
        assert_eq!(last[id]["processes"], 5, "{last}");
        assert!(last[id]["error_ned_m"].is_array(), "{last}");
    }
    drop(router);
}
