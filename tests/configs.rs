//! Every file in configs/ loads (so an example config can never rot).

use std::path::Path;

use quadstack::scenario::Scenario;

fn files(dir: &str) -> Vec<std::path::PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut v: Vec<_> = std::fs::read_dir(&d)
        .unwrap_or_else(|e| panic!("{}: {e}", d.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_config_file_loads() {
    let mut n = 0;
    for p in files("configs/vehicles") {
        quadstack::config::load_vehicle(p.to_str().unwrap()).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    for p in files("configs/scenarios") {
        Scenario::load(&p).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    for p in files("configs/deployments") {
        runtime::deployment::Deployment::load(&p).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    for p in files("configs/campaigns") {
        quadstack::sweep::campaign::Campaign::load(&p).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    // configs/chaos: the campaigns (each checks every case against its deployments) and the
    // stacks they fly.
    for p in files("configs/chaos") {
        let text = std::fs::read_to_string(&p).unwrap();
        if text.contains("[[cases]]") {
            quadstack::chaos::Campaign::load(&p).unwrap_or_else(|e| panic!("{e}"));
        } else {
            runtime::deployment::Deployment::load(&p).unwrap_or_else(|e| panic!("{e}"));
        }
        n += 1;
    }
    let pos = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/gains/position.toml"),
    )
    .unwrap();
    position_control::gains::GainSet::from_toml_str(&pos).unwrap();
    let att = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/gains/attitude.toml"),
    )
    .unwrap();
    attitude_control::AttitudeGains::from_toml_str(&att).unwrap();
    // Everything under configs/ is covered: no unknown subdirectory is skipped.
    let subdirs: Vec<String> =
        std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
    // configs/zenoh (Zenoh configurations) is loaded by services/ground_link's tests: zenoh
    // stays out of this package.
    for s in &subdirs {
        assert!(
            [
                "vehicles",
                "scenarios",
                "gains",
                "deployments",
                "campaigns",
                "chaos",
                "zenoh"
            ]
            .contains(&s.as_str()),
            "configs/{s} is not loaded by this test"
        );
    }
    assert!(n >= 3 + 4, "vehicles and one scenario per trajectory");
}

#[test]
fn one_scenario_per_trajectory_is_shipped() {
    let kinds: Vec<String> = files("configs/scenarios")
        .iter()
        .map(|p| Scenario::load(p).unwrap().trajectory.name().to_string())
        .collect();
    for t in position_control::trajectory::TRAJECTORY_NAMES {
        assert!(kinds.iter().any(|k| k == t), "no scenario flies {t}");
    }
}

#[test]
fn builtin_vehicles_match_the_reference_table() {
    // reference/vehicles.csv is the source; the TOML files must carry its numbers.
    let csv = include_str!("../reference/vehicles.csv");
    for line in csv
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("name"))
    {
        let c: Vec<&str> = line.split(',').collect();
        let v = quadstack::config::load_vehicle(c[0]).unwrap();
        let num = |i: usize| c[i].parse::<f64>().unwrap();
        assert_eq!(v.mass_kg, num(1), "{}", c[0]);
        assert_eq!(v.inertia_kg_m2, [num(2), num(3), num(4)]);
        assert_eq!(v.arm_m, num(5));
        assert_eq!(v.thrust_coefficient, num(6));
        assert_eq!(v.moment_constant_m, num(7));
        assert_eq!(v.rotor_speed_max_rad_s, num(8));
        assert_eq!(v.motor_time_constant_up_s, num(9));
        assert_eq!(v.motor_time_constant_down_s, num(10));
        assert_eq!(v.rotor_drag_coefficient, num(11));
    }
}

/// `quadstack config check` says `ok` of every shipped file (scenarios, deployments, sweep and
/// chaos campaigns, vehicles) and refuses a bad one naming its field, the others still
/// checked; `config schema` is a JSON Schema with the keys the reference lists; a kind it does
/// not know is refused.
#[test]
fn config_check_takes_every_shipped_file_and_names_a_bad_field() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let q = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_quadstack"))
            .arg("config")
            .args(args)
            .output()
            .unwrap()
    };
    let mut all: Vec<std::path::PathBuf> = Vec::new();
    for d in [
        "configs/scenarios",
        "configs/deployments",
        "configs/campaigns",
        "configs/chaos",
        "configs/vehicles",
    ] {
        all.extend(files(d));
    }
    let mut args: Vec<&std::ffi::OsStr> = vec!["check".as_ref()];
    args.extend(all.iter().map(|p| p.as_os_str()));
    let o = q(&args);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        out.lines().filter(|l| l.contains(": ok, a ")).count(),
        all.len(),
        "{out}"
    );
    let bad = std::env::temp_dir().join(format!("qs-config-bad-{}.toml", std::process::id()));
    std::fs::write(
        &bad,
        "law = \"PID\"\ntrajectory = { kind = \"hover\" }\n[plant]\nmotor_lag_ratio = 99.0\n",
    )
    .unwrap();
    let hover = root.join("configs/scenarios/hover.toml");
    let o = q(&["check".as_ref(), bad.as_os_str(), hover.as_os_str()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains(&format!(
            "{}: plant.motor_lag_ratio: must be in [0.2, 5]",
            bad.display()
        )),
        "{err}"
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("hover.toml: ok"));
    let o = q(&["schema".as_ref(), "scenario".as_ref()]);
    let schema: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(schema["properties"]["law"].is_object(), "{schema}");
    assert_eq!(schema["required"], serde_json::json!(["law", "trajectory"]));
    let o = q(&["schema".as_ref(), "vehicle".as_ref()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected scenario or deployment"));
}
