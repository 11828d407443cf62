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
    assert_eq!(cases.len(), 9, "{stdout}");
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
    // The lockstep deployment's attitude loop period (the default 1 kHz): detection and the
    // ESCs' timeout are counted in its steps.
    let att = 1e-3;
    // A killed position_control restarted and flying again (the restart takes its wall-clock
    // time in flight time too, so its length is the machine's: measured in the README, only
    // bounded here by the flight), not far off the hover: the attitude loop held it level.
    let k = case("kill position_control");
    assert_eq!(field(k, "restarts"), 1, "{k}");
    let rec = field(k, "recovered_after_s").as_f64().expect("recovered");
    assert!(rec <= 5.0, "{k}");
    assert!(field(k, "max_deviation_m").as_f64().unwrap() <= 0.5, "{k}");
    // A killed or stopped estimator: the attitude loop flies the blind hold on its own clock
    // until the state is back — the rotors are never commanded off in the air.
    // Recovered, and never a fall: no motors off in the air, the blind hold within 0.1 m.
    // A hung estimator (alive and running, so the chain looks whole) too: the attitude loop
    // starts its clock after runtime::PATIENCE without a state, while the ESCs hold.
    for f in [
        "kill estimator",
        "stop estimator 0.4 s",
        "hang estimator 3 s",
    ] {
        let e = case(f);
        assert_eq!(field(e, "outcome"), "recovered", "{e}");
        let h = field(e, "motors_off_height_m").as_f64();
        assert!(h.is_none(), "motors off in the air: {e}");
        let dev = field(e, "max_deviation_m").as_f64().unwrap();
        assert!(dev <= 0.1, "the blind hold let it fall or drift: {e}");
    }
    let a = case("kill attitude_control");
    assert_eq!(field(a, "restarts"), 1, "{a}");
    let off = field(a, "motors_off_after_s")
        .as_f64()
        .expect("rotors stopped");
    assert!(off <= 3.0 * att + 1e-9, "{a}");
    // Detection within 3 periods of the consumer's loop (lockstep) for every case: the
    // attitude loop's for the chain's processes (it notices first), and at most the
    // position loop's (4 ms) for a frozen estimate position control also sees.
    // A lost estimator is the exception: in lockstep simulated time stands still until the
    // attitude loop finds the chain broken and starts its own clock, and the plant sees its
    // failsafe only then — within runtime::LOCKSTEP_HANDOVER (80 ms), while the ESCs hold.
    for c in &cases {
        let d = field(c, "detected_after_s").as_f64().expect("noticed");
        let bound = if field(c, "process") == "estimator" {
            runtime::LOCKSTEP_HANDOVER.as_secs_f64()
        } else {
            3.0 * 0.004
        };
        assert!(d <= bound + 1e-9, "{c}");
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
            "kind = \"hang\"\nprocess = \"ground_link\"\nat_s = 1.0\nduration_s = 1.0",
            "cases[0].process",
            "a hang is raised by the process itself",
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
