//! `quadstack sweep`: campaigns are validated at load naming the field, replay exactly from
//! their seed, and their worst draws re-fly with `quadstack sim` to the same numbers. And the
//! judge counts a crash into the ground as a lost vehicle.

use std::path::Path;

use quadstack::sweep::campaign::Campaign;

fn campaign(text: &str) -> Result<Campaign, String> {
    Campaign::from_toml_str(text, Path::new("c.toml")).map_err(|e| e.to_string())
}

const SMALL: &str = "name = \"t\"\nseed = 3\ndraws_per_law = 6\nlaws = [\"PID\", \"SM\"]\nduration_s = 10.0\n\
[draw]\nmass_estimate_ratio = { uniform = [0.8, 1.2] }\nwind_speed_m_s = { uniform = [0.0, 10.0] }\n\
wind_direction_deg = { uniform = [0.0, 360.0] }\nturbulence_w20_kt = { uniform = [0.0, 30.0] }\n";

#[test]
fn bad_campaigns_are_refused_naming_the_file_and_field() {
    for (text, field) in [
        ("draws_per_law = 0", "draws_per_law"),
        ("draws_per_law = 5\ncolour = 1", "colour"),
        ("draws_per_law = 5\nlaws = [\"LQR\"]", "laws[0]"),
        ("draws_per_law = 5\nlaws = []", "laws"),
        (
            "draws_per_law = 5\ntrajectories = [\"loop\"]",
            "trajectories[0]",
        ),
        (
            "draws_per_law = 5\n[draw]\nwind_speed_m_s = { uniform = [5.0, 1.0] }",
            "draw.wind_speed_m_s",
        ),
        (
            "draws_per_law = 5\n[draw]\nwind_speed_m_s = { uniform = [2.0, 2.0] }",
            "draw.wind_speed_m_s",
        ),
        (
            "draws_per_law = 5\n[draw]\nmass_estimate_ratio = { uniform = [nan, 1.0] }",
            "draw.mass_estimate_ratio",
        ),
        (
            "draws_per_law = 5\n[draw]\nmass_estimate_ratio = { fixed = 9.0 }",
            "draw.mass_estimate_ratio",
        ),
        (
            "draws_per_law = 5\n[draw]\nwind_speed_m_s = { normal = [1.0, 2.0] }",
            "normal",
        ),
        ("draws_per_law = 5\nduration_s = -1.0", "duration_s"),
        (
            "draws_per_law = 5\n[draw]\nfix_delay_s = { uniform = [0.0, 0.1] }",
            "draw.sensor_noise_scale",
        ),
        ("draws_per_law = 5\nestimator = \"kalman\"", "estimator"),
        (
            "draws_per_law = 5\n[draw]\nmotor_lag_ratio = { uniform = [0.1, 2.0] }",
            "draw.motor_lag_ratio",
        ),
        (
            "draws_per_law = 5\n[draw]\ninitial_offset_m = { uniform = [-1.0, 1.0] }",
            "draw.initial_offset_m",
        ),
        (
            "draws_per_law = 5\ngains_file = \"nope.toml\"",
            "gains_file",
        ),
    ] {
        let e = campaign(text).expect_err(text);
        assert!(
            e.starts_with("c.toml: ") && e.contains(field),
            "{text}: {e}"
        );
    }
}

#[test]
fn a_campaign_replays_from_its_seed_and_its_worst_draws_refly() {
    let c = campaign(SMALL).unwrap();
    // The shipped smoke campaign flies too.
    let smoke =
        Campaign::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/campaigns/smoke.toml"))
            .unwrap();
    let r = quadstack::sweep::sweep(&smoke, None, false).unwrap();
    assert_eq!(r.laws.len(), 2);
    assert!(r.laws.iter().all(|l| l.draws == 8));
    let dir = std::env::temp_dir().join(format!("quadstack-sweep-{}", std::process::id()));
    let a = quadstack::sweep::sweep(&c, Some(&dir), false).unwrap();
    let b = quadstack::sweep::sweep(&c, None, false).unwrap();
    let strip = |r: &quadstack::sweep::SweepReport| {
        let mut v = serde_json::to_value(r).unwrap();
        v["wall_s"] = 0.into();
        v["vehicle_s_per_s"] = 0.into();
        for l in v["laws"].as_array_mut().unwrap() {
            for w in l["worst"].as_array_mut().unwrap() {
                w.as_object_mut().unwrap().remove("scenario_file");
            }
        }
        v
    };
    assert_eq!(strip(&a), strip(&b), "same seed, same campaign");
    assert_eq!(a.laws.len(), 2);
    assert_eq!(a.laws[0].draws, 6);
    // Each draw is a function of (seed, law, index) alone.
    assert_eq!(
        c.draw(position_control::LawKind::Sm, 4),
        c.draw(position_control::LawKind::Sm, 4)
    );
    assert_ne!(
        c.draw(position_control::LawKind::Sm, 4),
        c.draw(position_control::LawKind::Sm, 5)
    );
    // The four figures are drawn.
    for f in [
        "boxes.png",
        "cdf_max_error.png",
        "lost_vs_wind.png",
        "lost_vs_mass_ratio.png",
    ] {
        let n = std::fs::metadata(dir.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(n > 10_000, "{f}: {n} bytes");
    }
    // The worst draw's scenario file flies to the same max error with `sim`'s loader.
    let w = &a.laws[1].worst[0];
    let file = dir.join(w.scenario_file.as_ref().unwrap());
    let s = flight::scenario::Scenario::load(&file).unwrap();
    let (r, _) = flight::sim::run(&s, None);
    let max = [r.metrics.x.max, r.metrics.y.max, r.metrics.z.max]
        .into_iter()
        .fold(0.0, f64::max);
    match w.max_error_m {
        Some(m) => assert_eq!(max, m, "{}", file.display()),
        None => assert!(r.diverged),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A vehicle on the ground while its reference is in the air has crashed: the judge counts it
/// as lost (and stops the flight), as it counts one 50 m off; a landing's touchdown is not.
#[test]
fn a_crash_into_the_ground_is_a_lost_vehicle_and_a_touchdown_is_not() {
    let s = flight::scenario::Scenario::from_toml_str(
        "law = \"PID\"\ntrajectory = { kind = \"hover\", altitude_m = 2.0 }\n",
        Path::new("h.toml"),
    )
    .unwrap();
    let mut j = flight::judge::Judge::new(&s, None, nalgebra::Vector3::new(0.0, 0.0, -2.0));
    let w = nalgebra::Vector3::zeros();
    assert!(j.step(0, &nalgebra::Vector3::new(0.0, 0.0, -1.0), 15.0, &w));
    assert!(
        !j.step(1, &nalgebra::Vector3::new(0.0, 0.0, 0.0), 15.0, &w),
        "crashed"
    );
    assert!(j.finish().0.diverged);
    let mut j = flight::judge::Judge::new(&s, None, nalgebra::Vector3::new(0.0, 0.0, -2.0));
    j.set_reference(flight::judge::Segment {
        trajectory: position_control::Trajectory::Land {
            north_m: 0.0,
            east_m: 0.0,
            altitude_m: 2.0,
            descent_rate_m_s: 1.0,
        },
        start_s: 0.0,
        from: None,
        transfer_s: 0.0,
    });
    // 3 s in, the land's reference is on the ground: touching it is the landing.
    assert!(j.step(3000, &nalgebra::Vector3::new(0.0, 0.0, 0.0), 0.0, &w));
    assert!(!j.finish().0.diverged);
}

/// A campaign run as shards (an array job) and merged gives the table one run gives, and the
/// merged report records each shard (its file, host, wall time); a shard outside 1..N, a
/// missing or repeated shard, a shard of another campaign (seed, contents), another binary or
/// another shard count is refused naming the file.
#[test]
fn two_shards_merged_equal_one_run_and_bad_shards_are_refused() {
    use quadstack::sweep::{merge, sweep, sweep_shard, Shard, ShardResult};
    let c = campaign(SMALL).unwrap();
    let one = sweep(&c, None, false).unwrap();
    // Through the file format, as `--shard-out` and `sweep merge` pass them.
    let shard = |s: &str| -> ShardResult {
        let r = sweep_shard(&c, Shard::parse(s).unwrap(), false).unwrap();
        serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap()
    };
    let (a, b) = (shard("1/2"), shard("2/2"));
    assert_eq!(a.flights + b.flights, 12);
    let f = |name: &str, s: &ShardResult| (name.to_string(), s.clone());
    let merged = merge(&c, &[f("b.json", &b), f("a.json", &a)], None).unwrap();
    let strip = |r: &quadstack::sweep::SweepReport| {
        let mut v = serde_json::to_value(r).unwrap();
        v["wall_s"] = 0.into();
        v["vehicle_s_per_s"] = 0.into();
        if let Some(o) = v.as_object_mut() {
            o.remove("shards");
        }
        v
    };
    assert_eq!(strip(&merged), strip(&one));
    let info = &merged.shards;
    assert_eq!(info.len(), 2);
    assert_eq!(
        (info[0].shard.as_str(), info[0].file.as_str()),
        ("2/2", "b.json")
    );
    assert_eq!(info[0].host, quadstack::sweep::host_name());
    assert_eq!(info[0].flights + info[1].flights, 12);
    assert!(info
        .iter()
        .all(|i| i.wall_s > 0.0 && i.started_unix_s > 1.7e9));
    for bad in ["0/2", "3/2", "1/0", "x", "1-2"] {
        assert!(Shard::parse(bad).is_err(), "{bad}");
    }
    let refusal =
        |shards: &[(String, ShardResult)]| merge(&c, shards, None).unwrap_err().to_string();
    let e = refusal(&[f("a.json", &a)]);
    assert!(e.contains("shard 2/2 is missing"), "{e}");
    let e = refusal(&[f("a.json", &a), f("a2.json", &a)]);
    assert!(e.contains("a.json and a2.json are both shard 1/2"), "{e}");
    let mut other = b.clone();
    other.seed += 1;
    let e = refusal(&[f("a.json", &a), f("other.json", &other)]);
    assert!(e.contains("other.json") && e.contains("seed"), "{e}");
    let mut other = b.clone();
    other.campaign_digest = "0".repeat(64);
    let e = refusal(&[f("a.json", &a), f("other.json", &other)]);
    assert!(e.contains("other.json: flown from other contents"), "{e}");
    let mut other = b.clone();
    other.binary = "quadstack 0.0.1 (0123456789ab)".into();
    let e = refusal(&[f("a.json", &a), f("other.json", &other)]);
    assert!(e.contains("other.json: flown by quadstack 0.0.1"), "{e}");
    let mut other = b.clone();
    other.shard = Shard { index: 1, count: 3 };
    let e = refusal(&[f("a.json", &a), f("other.json", &other)]);
    assert!(
        e.contains("other.json: shard 2/3, but a.json is of 2 shards"),
        "{e}"
    );
    // A file claiming an index past its count (edited by hand, corrupt): refused, not a panic.
    for bad in [Shard { index: 5, count: 2 }, Shard { index: 0, count: 0 }] {
        let mut other = b.clone();
        other.shard = bad;
        let e = refusal(&[f("a.json", &a), f("other.json", &other)]);
        assert!(
            e.contains("other.json: shard index") && e.contains("is not a shard"),
            "{e}"
        );
    }
    // Another campaign's contents under the same name: another digest.
    let mut changed = c.clone();
    changed.duration_s += 1.0;
    assert_ne!(changed.digest(), c.digest());
}

/// Issue 9's envelope, at a reduced N: no law is lost anywhere in it. And its hardest corner
/// on its own — mean wind 7-10 m/s, where before the thrust limit and the roll/pitch-first
/// allocation 12-28% of the sliding-mode flights were lost (SM, ISM, STSM) — so the test has
/// the power to see the old failure: 60 draws per law there.
#[test]
fn no_law_is_lost_inside_the_envelope() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = root.join("configs/campaigns/envelope.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.contains("draws_per_law = 1000"),
        "the shipped N is 1000"
    );
    let reduced = text.replace("draws_per_law = 1000", "draws_per_law = 60");
    let strong = reduced.replace("seed = 1\n", "seed = 7\n").replace(
        "wind_speed_m_s = { uniform = [0.0, 10.0] }",
        "wind_speed_m_s = { uniform = [7.0, 10.0] }",
    );
    assert_ne!(strong, reduced);
    for (name, text) in [("envelope", &reduced), ("envelope, 7-10 m/s", &strong)] {
        let c = Campaign::from_toml_str(text, &path).unwrap();
        let r = quadstack::sweep::sweep(&c, None, false).unwrap();
        assert_eq!(r.laws.len(), 9, "every law");
        for l in &r.laws {
            assert_eq!(l.draws, 60);
            assert_eq!(
                l.diverged_share,
                0.0,
                "{name}: {} lost {:.1}% of its flights; worst: {:?}",
                l.law,
                100.0 * l.diverged_share,
                l.worst.first()
            );
            // Every flight's largest error is known (finite): the error spread per law is the
            // README's envelope table.
            let worst = l.max_error_m.as_ref().and_then(|s| s.worst);
            assert!(worst.is_some_and(f64::is_finite), "{name}: {}", l.law);
        }
    }
}

/// The new draws reach the flight: a start off the reference, slower motors and late, noisy
/// sensors through the complementary filter; the worst draw's scenario file re-flies exactly.
#[test]
fn offset_motor_lag_and_sensor_draws_are_flown_and_replay_from_their_files() {
    let text = "name = \"d\"\nseed = 5\ndraws_per_law = 3\nlaws = [\"PID\"]\nduration_s = 8.0\n\
        trajectories = [\"hover\"]\nestimator = \"complementary\"\n[draw]\n\
        initial_offset_m = { uniform = [0.5, 1.0] }\nmotor_lag_ratio = { uniform = [1.5, 2.0] }\n\
        sensor_noise_scale = { uniform = [1.0, 3.0] }\nfix_delay_s = { uniform = [0.05, 0.1] }\n";
    let c = campaign(text).unwrap();
    let d = c.draw(position_control::LawKind::Pid, 0);
    let off = nalgebra::Vector3::from(d.initial_offset_ned_m).norm();
    assert!((0.5..1.0).contains(&off), "{off}");
    assert!((1.5..2.0).contains(&d.motor_lag_ratio));
    let s = d
        .scenario(&c, &position_control::gains::GainSet::defaults())
        .unwrap();
    assert_eq!(s.estimator, estimator::EstimatorKind::Complementary);
    assert!((0.05..0.1).contains(&s.sensors.fix_delay_s));
    // The start is off by the drawn offset: the first error sample is that far.
    let (r, _) = flight::sim::run(&s, None);
    let max = [r.metrics.x.max, r.metrics.y.max, r.metrics.z.max]
        .into_iter()
        .fold(0.0, f64::max);
    assert!(
        max >= off / 3f64.sqrt() - 1e-9,
        "max error {max} for an offset of {off}"
    );
    assert!(!r.diverged);
    let dir = std::env::temp_dir().join(format!("quadstack-draws-{}", std::process::id()));
    let rep = quadstack::sweep::sweep(&c, Some(&dir), false).unwrap();
    let w = &rep.laws[0].worst[0];
    let file = dir.join(w.scenario_file.as_ref().unwrap());
    let s2 = flight::scenario::Scenario::load(&file).unwrap();
    assert_eq!(
        s2.plant.motor_lag_ratio,
        c.draw(position_control::LawKind::Pid, w.index)
            .motor_lag_ratio
    );
    let (r2, _) = flight::sim::run(&s2, None);
    let max2 = [r2.metrics.x.max, r2.metrics.y.max, r2.metrics.z.max]
        .into_iter()
        .fold(0.0, f64::max);
    assert_eq!(Some(max2), w.max_error_m, "{}", file.display());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 9's reported case: ISM on the circle in a steady 5 m/s wind towards (4, −3, 0) m/s.
/// It was lost within 1.5 s (43 m off); now it tracks the circle.
#[test]
fn the_reported_ism_breeze_flies() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let s =
        flight::scenario::Scenario::load(&root.join("configs/scenarios/ism-breeze.toml")).unwrap();
    let (r, _) = flight::sim::run(&s, None);
    assert!(!r.diverged);
    let max = [r.metrics.x.max, r.metrics.y.max, r.metrics.z.max]
        .into_iter()
        .fold(0.0, f64::max);
    let mae = [r.metrics.x.mae, r.metrics.y.mae, r.metrics.z.mae]
        .into_iter()
        .fold(0.0, f64::max);
    // The circle's start (at rest while the reference moves at 1 m/s) is its largest error.
    assert!(max < 0.5 && mae < 0.02, "max {max} m, MAE {mae} m");
}

/// Trajectory parameters are drawn too, and the scenario file carries them.
#[test]
fn trajectory_parameters_are_drawn() {
    let text = "name = \"tp\"\ndraws_per_law = 4\nlaws = [\"BS\"]\ntrajectories = [\"circular\"]\n\
        [draw]\ncircle_radius_m = { uniform = [1.0, 3.0] }\ncircle_omega_rad_s = { uniform = [0.25, 1.0] }\n\
        altitude_m = { uniform = [1.0, 5.0] }\n";
    let c = campaign(text).unwrap();
    let d = c.draw(position_control::LawKind::Bs, 2);
    let Some(position_control::Trajectory::Circular {
        radius_m,
        omega_rad_s,
        altitude_m,
    }) = d.trajectory()
    else {
        panic!("a circle");
    };
    assert!((1.0..3.0).contains(&radius_m) && radius_m != 2.0);
    assert!((0.25..1.0).contains(&omega_rad_s));
    assert!((1.0..5.0).contains(&altitude_m));
    let file = c.name.clone() + ".toml";
    let path = std::env::temp_dir().join(format!("{}-{file}", std::process::id()));
    std::fs::write(&path, d.scenario_toml(&c)).unwrap();
    let s = flight::scenario::Scenario::load(&path).unwrap();
    assert_eq!(Some(s.trajectory), d.trajectory());
    let _ = std::fs::remove_file(&path);
    assert!(
        campaign("draws_per_law = 2\n[draw]\ncircle_radius_m = { uniform = [0.0, 1.0] }")
            .unwrap_err()
            .contains("draw.circle_radius_m")
    );
}
