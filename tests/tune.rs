//! `quadstack tune`: the optimiser moves a law's gains to a lower training cost, reports the
//! held-out draws apart, writes a gains file that a scenario's `gains_file` flies, and refuses
//! bad input.

use std::path::Path;

use position_control::LawKind;
use quadstack::sweep::campaign::Campaign;
use quadstack::tune::{tune, TuneOptions};

const CAMPAIGN: &str = "name = \"t\"\nseed = 4\ndraws_per_law = 1000\nlaws = [\"SM\", \"IBS\"]\n\
duration_s = 8.0\ntrajectories = [\"circular\"]\n[draw]\nmass_estimate_ratio = { uniform = [0.8, 1.2] }\n\
wind_speed_m_s = { uniform = [0.0, 8.0] }\nwind_direction_deg = { uniform = [0.0, 360.0] }\n";

fn opts(law: LawKind) -> TuneOptions {
    TuneOptions {
        law,
        train: 4,
        validate: 6,
        iters: 6,
        effort_weight: 0.05,
        chatter_weight: 0.1,
        shards: None,
    }
}

#[test]
fn tuning_lowers_the_training_cost_and_its_gains_file_flies() {
    let c = Campaign::from_toml_str(CAMPAIGN, Path::new("t.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("quadstack-tune-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("sm.toml");
    let r = tune(&c, &opts(LawKind::Sm), Some(&file)).unwrap();
    let (shipped, tuned) = (&r.candidates[0], &r.candidates[1]);
    assert!(shipped.label.starts_with("shipped"));
    assert_eq!(
        shipped.gains,
        vec![("lambda".into(), 5.0), ("mu".into(), 5.0)]
    );
    assert!(
        tuned.train.cost < shipped.train.cost,
        "tuned {} against shipped {}",
        tuned.train.cost,
        shipped.train.cost
    );
    assert_eq!(tuned.train.flights, 4);
    assert_eq!(tuned.validation.flights, 6);
    // Held out: the validation draws are other flights than the training ones.
    assert_ne!(shipped.train.cost, shipped.validation.cost);
    assert!(r.cost_evaluations > 3);
    // The gains file: a scenario's gains_file takes it, and `[gains]` overrides it again.
    let scen = dir.join("s.toml");
    std::fs::write(
        &scen,
        "law = \"SM\"\ngains_file = \"sm.toml\"\ntrajectory = { kind = \"hover\" }\n",
    )
    .unwrap();
    let s = flight::scenario::Scenario::load(&scen).unwrap();
    assert_eq!(s.law.named(), {
        let mut g = position_control::gains::GainSet::defaults()
            .get(LawKind::Sm)
            .named();
        for (k, v) in &tuned.gains {
            g.iter_mut().find(|(n, _)| n == k).unwrap().1 = *v;
        }
        g
    });
    std::fs::write(
        &scen,
        "law = \"SM\"\ngains_file = \"sm.toml\"\ntrajectory = { kind = \"hover\" }\n[gains]\nmu = 3.0\n",
    )
    .unwrap();
    let s = flight::scenario::Scenario::load(&scen).unwrap();
    assert!(s.law.named().contains(&("mu".into(), 3.0)));
    // A gains file without the law's table, or with a bad value, is refused naming it.
    std::fs::write(dir.join("pid.toml"), "[PID]\nkp = 4.0\n").unwrap();
    std::fs::write(dir.join("bad.toml"), "[SM]\nmu = nan\n").unwrap();
    for (gains, wanted) in [
        ("pid.toml", ["gains_file", "[SM]"]),
        ("bad.toml", ["bad.toml", "SM.mu"]),
    ] {
        std::fs::write(
            &scen,
            format!(
                "law = \"SM\"\ngains_file = \"{gains}\"\ntrajectory = {{ kind = \"hover\" }}\n"
            ),
        )
        .unwrap();
        let e = flight::scenario::Scenario::load(&scen)
            .unwrap_err()
            .to_string();
        assert!(wanted.iter().all(|w| e.contains(w)), "{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_tuning_requests_are_refused() {
    let c = Campaign::from_toml_str(CAMPAIGN, Path::new("t.toml")).unwrap();
    let e = tune(&c, &opts(LawKind::Pid), None).unwrap_err().to_string();
    assert!(e.contains("does not fly PID"), "{e}");
    let e = tune(
        &c,
        &TuneOptions {
            train: 0,
            ..opts(LawKind::Sm)
        },
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--train"), "{e}");
    let e = tune(
        &c,
        &TuneOptions {
            effort_weight: f64::NAN,
            ..opts(LawKind::Sm)
        },
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--effort-weight"), "{e}");
}

/// `tune --shards 2` (the local runner: each evaluation's draws flown by two `tune-eval`
/// processes, summed in draw order) gives the local run's report to the last bit: the same
/// tuned gains, costs and evaluations. `--shards 0` and an unknown runner are refused.
#[test]
fn a_sharded_tuning_run_equals_the_local_one() {
    let dir = std::env::temp_dir().join(format!("quadstack-tune-shards-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let campaign = dir.join("t.toml");
    std::fs::write(&campaign, CAMPAIGN).unwrap();
    let run = |extra: &[&str], json: &str| -> serde_json::Value {
        let out = dir.join(json);
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_quadstack"))
            .args(["tune", "--law", "SM", "--campaign"])
            .arg(&campaign)
            .args(["--train", "4", "--validate", "4", "--iters", "4", "--json"])
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
    };
    let local = run(&[], "local.json");
    let work = dir.join("work");
    let sharded = run(
        &["--shards", "2", "--workdir", work.to_str().unwrap()],
        "sharded.json",
    );
    assert_eq!(sharded, local);
    // Every evaluation flown went through the shards: one folder each, two answers in it (an
    // infeasible point is counted and costed without flying; the four final scores fly).
    let evals = std::fs::read_dir(&work).unwrap().count() as u64;
    assert!(
        evals >= 4 && evals <= local["cost_evaluations"].as_u64().unwrap(),
        "{evals}"
    );
    assert!(work.join("eval-00000/answer-2-of-2.json").exists());
    for (args, says) in [
        (&["--shards", "0"][..], "--shards"),
        (&["--shards", "2", "--runner", "ssh"][..], "--runner"),
    ] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_quadstack"))
            .args(["tune", "--law", "SM", "--campaign"])
            .arg(&campaign)
            .args(args)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(says), "{args:?}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
