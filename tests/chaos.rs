//! `quadstack chaos` on the process stack: the smoke campaign (SIGKILL and SIGSTOP of each
//! control process while hovering, a NaN burst and a frozen `state`), flown as a user would,
//! read back from its JSON; and campaigns with bad entries refused before anything flies.
//! Every case runs in its own instance (`chaos-<pid>-<case>`), so its iceoryx2 prefix is its
//! own; the supervisor kills and reaps its children.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("qs-chaos-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn chaos(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_quadstack"))
        .arg("chaos")
        .args(args)
        .output()
        .unwrap()
}

fn field<'a>(case: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    &case[name]
}

#[test]
fn the_smoke_campaign_recovers_or_lands_every_case_and_leaves_nothing() {
    let json = tmp("smoke").join("smoke.json");
    let campaign = root().join("configs/chaos/smoke.toml");
    let out = chaos(&[
        "--campaign",
        campaign.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--check",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(cases.len(), 8, "{stdout}");
    for c in &cases {
        let o = field(c, "outcome").as_str().unwrap();
        assert!(o == "recovered" || o == "landed", "{c}\n{stderr}");
        assert_eq!(field(c, "leftover_resources"), 0, "{c}");
        for key in [
            "fault",
            "process",
            "topic",
            "detected_after_s",
            "recovered_after_s",
            "max_deviation_m",
            "outcome",
            "leftover_resources",
        ] {
            assert!(c.get(key).is_some(), "{key} missing in {c}");
        }
    }
    let case = |fault: &str| {
        cases
            .iter()
            .find(|c| field(c, "fault") == fault)
            .unwrap_or_else(|| panic!("no case `{fault}` in {stdout}"))
    };
    // The targets: a killed position_control restarted and tracking again within
    // 0.5 s of flight time, at most 0.5 m off the hover; a killed attitude_control has the
    // rotors safe within 3 of its periods (250 Hz: 12 ms).
    let k = case("kill position_control");
    assert_eq!(field(k, "restarts"), 1, "{k}");
    let rec = field(k, "recovered_after_s").as_f64().expect("recovered");
    assert!(rec <= 0.5, "{k}");
    assert!(field(k, "max_deviation_m").as_f64().unwrap() <= 0.5, "{k}");
    let a = case("kill attitude_control");
    assert_eq!(field(a, "restarts"), 1, "{a}");
    let off = field(a, "motors_off_after_s")
        .as_f64()
        .expect("rotors stopped");
    assert!(off <= 3.0 * 0.004 + 1e-9, "{a}");
    // Detection within 3 periods of the consumer's loop (lockstep) for every case.
    for c in &cases {
        let d = field(c, "detected_after_s").as_f64().expect("noticed");
        assert!(d <= 3.0 * 0.01 + 1e-9, "{c}");
    }
    assert!(stdout.contains("| kill position_control |"), "{stdout}");
}

#[test]
fn campaigns_with_bad_entries_are_refused_naming_the_field() {
    let dir = tmp("bad");
    let dep = root().join("configs/chaos/stack-lockstep.toml");
    for (case, field, says) in [
        (
            "kind = \"kill\"\nprocess = \"nope\"\nat_s = 1.0",
            "cases[0].process",
            "unknown process",
        ),
        (
            "kind = \"kill\"\nprocess = \"ground_link\"\nat_s = 1.0",
            "cases[0].process",
            "does not run in this deployment",
        ),
        (
            "kind = \"drop\"\ntopic = \"gains\"\nrate = 0.5\nat_s = 1.0\nduration_s = 1.0",
            "cases[0].topic",
            "unknown topic",
        ),
        (
            "kind = \"drop\"\ntopic = \"state\"\nrate = -1.0\nat_s = 1.0\nduration_s = 1.0",
            "cases[0].rate",
            "must be in",
        ),
        (
            "kind = \"explode\"\nat_s = 1.0",
            "cases[0].kind",
            "unknown fault",
        ),
        (
            "kind = \"kill\"\nprocess = \"estimator\"\nat_s = 9.0",
            "cases[0].at_s",
            "outside the flight",
        ),
        (
            "kind = \"drop\"\ntopic = \"sensors\"\nrate = 0.5\nat_s = 1.0\nduration_s = 1.0",
            "cases[0].topic",
            "does not flow",
        ),
    ] {
        let p = dir.join("c.toml");
        std::fs::write(
            &p,
            format!(
                "deployment = \"{}\"\nduration_s = 8.0\n[[cases]]\n{case}\n",
                dep.display()
            ),
        )
        .unwrap();
        let out = chaos(&["--campaign", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{case}");
        assert!(
            err.contains(&format!("{}: {field}", p.display())) && err.contains(says),
            "{case}: {err}"
        );
        assert!(!err.contains("cases against"), "nothing flew: {err}");
    }
    // An unknown key of the campaign itself.
    let p = dir.join("k.toml");
    std::fs::write(
        &p,
        format!("deployment = \"{}\"\nduraton_s = 8.0\n[[cases]]\nkind = \"kill\"\nprocess = \"estimator\"\nat_s = 1.0\n", dep.display()),
    )
    .unwrap();
    let out = chaos(&["--campaign", p.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("duraton_s"), "{err}");
    let _ = Path::new(&dir);
}
