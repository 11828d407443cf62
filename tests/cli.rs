//! The CLI as a user runs it: outputs, JSON format, and refusals of bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_quadstack"))
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmpdir(name: &str) -> PathBuf {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("quadstack-test-{}-{name}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn compare_subset_writes_the_documented_json_and_figures() {
    let d = tmpdir("compare");
    let json = d.join("r.json");
    let out = d.join("out");
    let o = bin()
        .args([
            "compare",
            "--laws",
            "PD,ABS",
            "--trajectories",
            "hover",
            "--conditions",
            "calm,mass-step",
        ])
        .arg("--json")
        .arg(&json)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("Table II"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    for r in runs {
        for k in ["law", "trajectory", "condition", "vehicle", "duration_s"] {
            assert!(!r[k].is_null(), "{k} missing in {r}");
        }
        for a in ["x", "y", "z"] {
            for m in ["mae", "iae", "st", "at", "max", "rms"] {
                assert!(r["metrics"][a].get(m).is_some(), "{a}.{m} missing");
            }
        }
    }
    // PD never settles in altitude: st is null.
    let pd = runs
        .iter()
        .find(|r| r["law"] == "PD" && r["condition"] == "calm")
        .unwrap();
    assert!(pd["metrics"]["z"]["st"].is_null());
    let ms = runs
        .iter()
        .find(|r| r["law"] == "ABS" && r["condition"] == "mass-step")
        .unwrap();
    assert_eq!(ms["trajectory"], "hover");
    assert!(ms["mass_step"]["recovery_s"].as_f64().unwrap() > 0.0);
    for f in [
        "errors_hover_calm.png",
        "actuation_hover_calm.png",
        "errors_hover_mass-step.png",
        "runs/hover_calm_PD.csv",
        "report.txt",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let csv = std::fs::read_to_string(out.join("runs/hover_calm_PD.csv")).unwrap();
    assert!(csv.lines().count() > 5000, "100 Hz for 60 s");
}

/// Every `configs/scenarios/*.toml` flies through `sim --json` and writes one run, and each is
/// named in the book's table of shipped files (docs/getting-started.md).
#[test]
fn sim_runs_every_shipped_scenario_with_json() {
    let dir = root().join("configs/scenarios");
    let mut scenarios: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    scenarios.sort();
    assert!(scenarios.len() >= 7, "{scenarios:?}");
    let book = std::fs::read_to_string(root().join("docs/getting-started.md")).unwrap();
    for p in &scenarios {
        // Named as itself in the table: `NAME` or `configs/scenarios/NAME` (so that
        // `circular-ascending.toml` does not stand for `ascending.toml`).
        let file = p.file_name().unwrap().to_string_lossy();
        assert!(
            book.contains(&format!("`{file}`"))
                || book.contains(&format!("`configs/scenarios/{file}`")),
            "{file} is shipped but docs/getting-started.md does not name it"
        );
    }
    for path in &scenarios {
        let name = path.file_stem().unwrap().to_string_lossy();
        let d = tmpdir(&format!("sim-{name}"));
        let json = d.join("r.json");
        let o = bin()
            .arg("sim")
            .arg("--scenario")
            .arg(path)
            .arg("--json")
            .arg(&json)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(v["runs"].as_array().unwrap().len(), 1, "{name}: {v}");
    }
}

fn refused(args: &[&str], file_text: Option<(&str, &str)>) -> String {
    let d = tmpdir("bad");
    let mut cmd = bin();
    if let Some((name, text)) = file_text {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        for a in args {
            cmd.arg(a.replace("FILE", p.to_str().unwrap()));
        }
    } else {
        cmd.args(args);
    }
    let o = cmd.output().unwrap();
    assert_eq!(o.status.code(), Some(2), "must be refused: {args:?}");
    assert!(
        o.stdout.is_empty(),
        "nothing ran: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

const GOOD: &str = "law = \"PID\"\ntrajectory = { kind = \"hover\" }\n";

#[test]
fn bad_scenarios_are_refused_naming_file_and_field() {
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}colour = 1\n"))),
    );
    assert!(e.contains("s.toml") && e.contains("colour"), "{e}");
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}[gains]\nkp = nan\n"))),
    );
    assert!(
        e.contains("s.toml") && e.contains("gains.kp") && e.contains("finite"),
        "{e}"
    );
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}[gains]\nkp = 5000.0\n"))),
    );
    assert!(e.contains("gains.kp") && e.contains("(0, 1000]"), "{e}");
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some((
            "s.toml",
            "law = \"LQR\"\ntrajectory = { kind = \"hover\" }\n",
        )),
    );
    assert!(
        e.contains("s.toml") && e.contains("law") && e.contains("LQR"),
        "{e}"
    );
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}vehicle = \"blimp\"\n"))),
    );
    assert!(e.contains("vehicle") && e.contains("blimp"), "{e}");
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}mass_estimate_ratio = nan\n"))),
    );
    assert!(e.contains("mass_estimate_ratio"), "{e}");
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}[rates]\nposition_hz = 300\n"))),
    );
    assert!(e.contains("rates.position_hz"), "{e}");
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some((
            "s.toml",
            "law = \"PID\"\ntrajectory = { kind = \"circular\", radius_m = -1.0 }\n",
        )),
    );
    assert!(e.contains("trajectory.radius_m"), "{e}");
    let e = refused(
        &["sim", "--scenario", "FILE"],
        Some(("s.toml", &format!("{GOOD}[attitude_gains]\nk4 = inf\n"))),
    );
    assert!(e.contains("attitude_gains.k4"), "{e}");
}

#[test]
fn bad_vehicle_files_and_names_are_refused() {
    let iris = std::fs::read_to_string(root().join("configs/vehicles/iris.toml")).unwrap();
    let e = refused(
        &["compare", "--laws", "PD", "--vehicle", "FILE"],
        Some(("v.toml", &iris.replace("mass_kg = 1.535", "mass_kg = nan"))),
    );
    assert!(e.contains("v.toml") && e.contains("mass_kg"), "{e}");
    let e = refused(
        &["compare", "--laws", "PD", "--vehicle", "FILE"],
        Some(("v.toml", &format!("{iris}\nwheels = 4\n"))),
    );
    assert!(e.contains("v.toml") && e.contains("wheels"), "{e}");
    let e = refused(&["compare", "--vehicle", "zeppelin"], None);
    assert!(e.contains("zeppelin"), "{e}");
    let e = refused(&["compare", "--laws", "PD,MPC"], None);
    assert!(e.contains("--laws") && e.contains("MPC"), "{e}");
    let e = refused(&["compare", "--conditions", "storm"], None);
    assert!(e.contains("storm"), "{e}");
}

#[test]
fn plant_replay_refuses_bad_rows_and_replays_good_ones() {
    let e = refused(
        &[
            "plant-replay",
            "--vehicle",
            "iris",
            "--inputs",
            "FILE",
            "--out",
            "/dev/null",
        ],
        Some((
            "in.csv",
            "t,T,tau_x,tau_y,tau_z\n0,15,0,0,0\n0.5,15,0,0,0\n0.5,15,0,0,0\n",
        )),
    );
    assert!(e.contains("in.csv:4") && e.contains("increase"), "{e}");
    let e = refused(
        &[
            "plant-replay",
            "--vehicle",
            "iris",
            "--inputs",
            "FILE",
            "--out",
            "/dev/null",
        ],
        Some(("in.csv", "t,T,tau_x,tau_y,tau_z\n0,15,0,0,0\n1,nan,0,0,0\n")),
    );
    assert!(e.contains("in.csv:3") && e.contains("finite"), "{e}");

    // A pure roll torque with ideal actuators and no drag: ω_x = τ_x t / J_x.
    let d = tmpdir("replay");
    let input = d.join("in.csv");
    let out = d.join("out.csv");
    let v = quadstack::config::load_vehicle("iris").unwrap();
    let t = v.hover_thrust_n();
    std::fs::write(
        &input,
        format!("t,T,tau_x,tau_y,tau_z\n0,{t},0.01,0,0\n0.2,{t},0.01,0,0\n"),
    )
    .unwrap();
    let o = bin()
        .args([
            "plant-replay",
            "--vehicle",
            "iris",
            "--ideal-actuators",
            "--no-drag",
        ])
        .arg("--inputs")
        .arg(&input)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 201);
    let last = rows.last().unwrap();
    assert!((last[0] - 0.2).abs() < 1e-9);
    let expect = 0.01 * 0.2 / v.inertia_kg_m2[0];
    assert!(
        (last[11] - expect).abs() < 1e-6 * expect.max(1.0),
        "ω_x {} vs {expect}",
        last[11]
    );
}

#[test]
fn px4_campaign_refuses_bad_input_naming_it_before_any_px4_is_started() {
    let stand_in = root().join("Cargo.toml"); // any file: only checked to exist before PX4 runs
    let vehicle = root().join("configs/vehicles/px4-sih-quadx.toml");
    let cases: [(Vec<String>, &str); 7] = [
        (
            vec!["--px4".into(), "/no/such/px4".into()],
            "--px4 /no/such/px4: no such file",
        ),
        (
            vec!["--runs".into(), "0".into()],
            "--runs 0: must be in [1, 100]",
        ),
        (
            vec!["--duration-s".into(), "NaN".into()],
            "--duration-s NaN: must be in [5, 600] s",
        ),
        (
            vec!["--interface".into(), "thrust".into()],
            "--interface thrust: expected rates or attitude",
        ),
        (
            vec!["--trajectories".into(), "hover,loop".into()],
            "unknown trajectory `loop`",
        ),
        (vec!["--laws".into(), "PID,XYZ".into()], "--laws"),
        (
            vec!["--vehicle".into(), "/no/such/vehicle.toml".into()],
            "--vehicle /no/such/vehicle.toml: no such file",
        ),
    ];
    for (args, want) in cases {
        let mut c = bin();
        c.args(["px4", "campaign"]);
        if !args.contains(&"--px4".to_string()) {
            c.arg("--px4").arg(&stand_in);
        }
        if !args.contains(&"--vehicle".to_string()) {
            c.arg("--vehicle").arg(&vehicle);
        }
        let o = c.args(&args).env_remove("QUADSTACK_PX4").output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(
            !err.contains("campaign 1/"),
            "{args:?}: a flight was started: {err}"
        );
    }
    // No PX4 given and none in the environment.
    let o = bin()
        .args(["px4", "campaign"])
        .env_remove("QUADSTACK_PX4")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("give --px4 PATH"));
}
