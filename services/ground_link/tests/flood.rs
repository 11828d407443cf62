//! A flood of bad requests while a lockstep flight runs: every one refused by the ground link
//! with a reason, counted in its health, nothing applied, and the flight equal — to the last
//! bit — to the same flight without the flood.

mod common;

use std::time::{Duration, Instant};

use ground_link::client;

const FLIGHT: &str = "law = \"PID\"\nduration_s = 240.0\ntrajectory = { kind = \"circular\" }";

fn wait_exit(s: &mut common::Stack) {
    let c = s.child.as_mut().unwrap();
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        if let Some(st) = c.try_wait().unwrap() {
            assert!(st.success(), "up failed: {st}");
            return;
        }
        assert!(Instant::now() < deadline, "the flight did not end");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn runs(p: &std::path::Path) -> (serde_json::Value, serde_json::Value) {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    (v["runs"].clone(), v["health"]["ground_link"].clone())
}

#[test]
fn a_flood_of_bad_requests_changes_nothing_in_lockstep() {
    let dir = std::env::temp_dir().join(format!("quadstack-flood-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (ja, jb) = (dir.join("a.json"), dir.join("b.json"));

    let (mut a, _) = common::start_with("fa", "lockstep", FLIGHT, Some(&ja));
    wait_exit(&mut a);

    let (mut b, port) = common::start_with("fb", "lockstep", FLIGHT, Some(&jb));
    common::ready(port);
    let c = client::client_config(&format!("tcp/127.0.0.1:{port}"), None, None).unwrap();
    let session = client::open(c).unwrap();
    let big = vec![b'{'; 70 * 1024];
    let bodies: Vec<(&str, Vec<u8>)> = vec![
        ("gains/PID/set", b"{\"kp\": -1.0}".to_vec()),
        ("gains/PID/set", b"{\"kp\": \"NaN\"}".to_vec()),
        ("gains/PID/set", b"{\"kp\": 1e999}".to_vec()),
        ("gains/PID/set", b"{\"ki\": 1000.0}".to_vec()),
        ("gains/PID/set", b"{\"kq\": 1.0}".to_vec()),
        ("gains/PID/set", b"{\"kp\": 6.0".to_vec()),
        ("gains/PID/set", b"\xff\xfe\x00garbage".to_vec()),
        ("gains/PID/set", big.clone()),
        ("gains/PID/set", b"[1, 2, 3]".to_vec()),
        ("gains/LQR/set", b"{\"kp\": 1.0}".to_vec()),
        ("control/law", b"{\"law\": \"LQR\"}".to_vec()),
        ("control/law", b"{\"law\": 7}".to_vec()),
        ("setpoint/trajectory", b"{\"kind\": \"loop\"}".to_vec()),
        (
            "setpoint/trajectory",
            b"{\"kind\": \"circular\", \"radius_m\": -3}".to_vec(),
        ),
        ("nothing/here", b"{}".to_vec()),
    ];
    let (mut sent, mut refused, mut accepted, mut timeouts) = (0u64, 0u64, 0u64, 0u64);
    let mut inflight = Vec::new();
    while b.child.as_mut().unwrap().try_wait().unwrap().is_none() {
        let (k, body) = &bodies[sent as usize % bodies.len()];
        let r = client::query(
            &session,
            &format!("quadstack/t1/{k}"),
            Some(body.clone()),
            Duration::from_secs(2),
            false,
        )
        .unwrap();
        inflight.push(r);
        sent += 1;
        if inflight.len() >= 32 {
            for r in inflight.drain(..) {
                if let Ok(reply) = r.recv() {
                    let bytes = match reply.result() {
                        Ok(s) => s.payload().to_bytes().to_vec(),
                        Err(e) => e.payload().to_bytes().to_vec(),
                    };
                    // Zenoh's own error reply (a query timed out under the flood) is not
                    // JSON: not an acceptance either.
                    let Ok(v) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
                        timeouts += 1;
                        continue;
                    };
                    if v["ok"] == true {
                        accepted += 1;
                    } else {
                        assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()), "{v}");
                        refused += 1;
                    }
                }
            }
        }
    }
    wait_exit(&mut b);
    eprintln!(
        "flood: {sent} requests sent, {refused} refusals back during the flight, {timeouts} timed out"
    );
    assert_eq!(accepted, 0, "a bad request was accepted");
    assert!(
        refused >= 50,
        "only {refused} of {sent} refusals came back during the flight"
    );

    let (runs_a, _) = runs(&ja);
    let (runs_b, health_b) = runs(&jb);
    assert_eq!(runs_a, runs_b, "the flood changed the flight");
    let counted = health_b["changes_refused"].as_u64().unwrap();
    assert!(
        counted >= refused,
        "health counts {counted} refusals, {refused} seen"
    );
    assert_eq!(health_b["changes_applied"], 0);
    let _ = std::fs::remove_dir_all(&dir);
}
