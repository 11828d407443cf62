//! `quadstack bench loops` runs as a user would run it: every variant flown, every control
//! loop reported; bad arguments refused before anything flies. (Its figures are timing: they
//! are not judged here.)

use std::path::PathBuf;
use std::process::Command;

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadstack-bench-loops-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn deployment(mode: &str) -> PathBuf {
    let p = dir().join(format!("{mode}.toml"));
    std::fs::write(
        &p,
        format!("mode = \"{mode}\"\nprocesses = [\"hil_bridge\", \"estimator\", \"position_control\", \"attitude_control\"]\n[flight]\nlaw = \"PID\"\nduration_s = 30.0\ntrajectory = {{ kind = \"hover\" }}\n[flight.rates]\nplant_hz = 1000\nattitude_hz = 500\nposition_hz = 100\n"),
    )
    .unwrap();
    p
}

#[test]
fn every_loop_of_every_variant_is_reported() {
    let json = dir().join("loops.json");
    let cpu = *runtime::sched::available_cpus().unwrap().last().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .args([
            "bench",
            "loops",
            "--duration",
            "2",
            "--keep-awake",
            &cpu.to_string(),
        ])
        .arg("--deployment")
        .arg(deployment("realtime"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let runs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let runs = runs.as_array().unwrap();
    // Idle and CPU hog, without and with the CPU kept awake.
    assert_eq!(runs.len(), 4, "{out}");
    let loads: Vec<&str> = runs.iter().map(|r| r["load"].as_str().unwrap()).collect();
    assert_eq!(loads, ["idle", "cpu hog", "idle", "cpu hog"]);
    assert_eq!(runs[2]["keep_awake"], serde_json::json!([cpu]));
    for r in runs {
        assert_eq!(r["completed"], true, "{r}");
        let loops = r["loops"].as_array().unwrap();
        let names: Vec<&str> = loops
            .iter()
            .map(|l| l["process"].as_str().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "hil_bridge",
                "estimator",
                "position_control",
                "attitude_control"
            ]
        );
        // 2 s: the plant's 2000 steps, the others at their rates (each counts what it served).
        assert_eq!(loops[0]["iterations"], 2000, "{r}");
        for l in loops {
            let (n, m) = (
                l["iterations"].as_u64().unwrap(),
                l["deadline_misses"].as_u64().unwrap(),
            );
            assert!(n > 0 && m <= n, "{l}");
        }
    }
    // No spinner or hog outlives the bench.
    let left = Command::new("pgrep")
        .args(["-f", "quadstack load"])
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&left.stdout).trim().is_empty(),
        "left running: {}",
        String::from_utf8_lossy(&left.stdout)
    );
}

#[test]
fn a_lockstep_deployment_or_a_short_run_is_refused_before_anything_flies() {
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_quadstack"))
            .args(["bench", "loops"])
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let lockstep = deployment("lockstep");
    let e = run(&[
        "--deployment",
        lockstep.to_str().unwrap(),
        "--duration",
        "2",
    ]);
    assert!(
        e.contains("lockstep.toml") && e.contains("real-time"),
        "{e}"
    );
    let e = run(&["--duration", "0.5"]);
    assert!(e.contains("--duration"), "{e}");
    let e = run(&["--repeats", "0"]);
    assert!(e.contains("--repeats"), "{e}");
}
