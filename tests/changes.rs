//! Changes in flight, in-process: a law switch is bumpless (the bound of
//! `position_control::controller` holds on a real flight), and scripted changes with bad
//! fields are refused at load naming the file and the field.

use flight::changes::ChangeWhat;
use flight::scenario::Scenario;
use flight::sim::{
    change_step, initial_setpoint, AttitudeSide, EstimatorSide, PlantSide, PositionSide,
};
use hil_bridge::Command;
use nalgebra::Vector3;
use position_control::controller::SWITCH_BLEND_S;
use position_control::LawKind;

/// The thrust vector T_d r3d [N] at every position step of the scenario, with the law
/// switched to `to` at `at_s` (or not); with it, the switch offset at each step and the jump
/// a hard switch would have made.
fn thrust_vectors(
    sc: &Scenario,
    switch: Option<(f64, LawKind)>,
) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>, f64) {
    let mut plant = PlantSide::new(sc);
    let mut position = PositionSide::new(sc);
    let mut attitude = AttitudeSide::new(sc);
    let mut estimator = EstimatorSide::new(sc);
    let sched = plant.schedule;
    let mut sp = initial_setpoint(sc);
    let mut cmd = Command::hover(&sc.vehicle);
    let mut out = Vec::new();
    let mut offsets = Vec::new();
    for k in 0..sched.steps {
        let truth = plant.truth();
        let sensors = plant.sensors(k);
        let x = estimator.update(&truth, &sensors);
        if sched.position_due(k) {
            if let Some((at, to)) = switch {
                if k == change_step(&sched, at) {
                    position.apply(k, &x, &ChangeWhat::Law(to)).unwrap();
                }
            }
            sp = position.update(k, &x);
            out.push(sp.r3d * sp.td);
            offsets.push(position.controller().switch_offset_n());
        }
        if sched.attitude_due(k) {
            cmd = attitude.update(&x, &sp).1;
        }
        plant.step(k, &cmd);
    }
    let jump = position.controller().last_switch_jump_n();
    (out, offsets, jump)
}

fn scenario(law: &str, extra: &str) -> Scenario {
    let text = format!(
        "law = \"{law}\"\nduration_s = 40.0\ntrajectory = {{ kind = \"circular\" }}\n{extra}"
    );
    Scenario::from_toml_str(&text, std::path::Path::new("t.toml")).unwrap()
}

#[test]
fn a_law_switch_in_flight_adds_no_step_and_then_blends() {
    let wind = "[disturbances]\nwind = { mean_ned_m_s = [4.0, 0.0, 0.0], turbulence_w20_kt = 15.0, seed = 1 }";
    for (from, to) in [
        ("PID", LawKind::Sm),
        ("PD", LawKind::Bs),
        ("SM", LawKind::Cascade),
        ("CASCADE", LawKind::Pid),
    ] {
        let sc = scenario(from, wind);
        let at = 20.0;
        let sched = plant_schedule(&sc);
        let (plain, _, _) = thrust_vectors(&sc, None);
        let (switched, offsets, jump) = thrust_vectors(&sc, Some((at, to)));
        let i = (change_step(&sched, at) / sched.n_pos) as usize;
        // At the switch step: the old law's own output (same state, same reference).
        assert!(
            (switched[i] - plain[i]).norm() < 1e-9,
            "{from}->{to}: switch step"
        );
        // After it, the offset (what is left of ΔF after the integrator took its share) only
        // decays: each step moves it by at most its start · dt/τ, and 5τ later it is < 1%.
        let start = offsets[i].norm();
        let share = start * sched.dt_pos() / SWITCH_BLEND_S;
        for k in i + 1..i + 1 + (5.0 * SWITCH_BLEND_S / sched.dt_pos()) as usize {
            let moved = (offsets[k] - offsets[k - 1]).norm();
            assert!(
                moved <= share + 1e-12,
                "{from}->{to}: offset moved {moved} > {share}"
            );
        }
        let later = offsets[i + (5.0 * SWITCH_BLEND_S / sched.dt_pos()) as usize].norm();
        assert!(
            later <= 0.01 * start + 1e-9,
            "{from}->{to}: offset {later} of {start}"
        );
        let step = |v: &[Vector3<f64>]| {
            v.windows(2)
                .map(|w| (w[1] - w[0]).norm())
                .fold(0.0, f64::max)
        };
        let (before, after) = (step(&plain[i - 250..=i]), step(&switched[i..i + 251]));
        println!(
            "{from}->{to}: a hard switch would jump {jump:.3} N; bumpless, the largest thrust-vector step in the second after is {after:.4} N (in the second before {before:.4} N); offset left after the integrator {start:.3} N"
        );
        // Bumpless beats a hard switch wherever the two laws differ noticeably.
        if jump > 10.0 * before {
            assert!(after < jump, "{from}->{to}: {after} vs hard {jump}");
        }
        assert!(
            switched.iter().all(|f| f.norm().is_finite() && f.z > 0.0),
            "{from}->{to}: flies on"
        );
    }
}

fn plant_schedule(sc: &Scenario) -> flight::sim::Schedule {
    flight::sim::Schedule::new(&sc.rates, sc.duration_s)
}

#[test]
fn bad_scripted_changes_are_refused_at_load_naming_the_file_and_field() {
    for (change, field) in [
        ("at_s = 10.0\nlaw = \"LQR\"", "changes[0].law"),
        ("at_s = 10.0\ngains = { kq = 1.0 }", "changes[0].gains.kq"),
        ("at_s = 10.0\ngains = { kp = nan }", "changes[0].gains.kp"),
        ("at_s = 10.0\ngains = { kp = -1.0 }", "changes[0].gains.kp"),
        ("at_s = 50.0\nlaw = \"SM\"", "changes[0].at_s"),
        (
            "at_s = 10.0\ntrajectory = { kind = \"hover\", colour = 1 }",
            "changes[0].trajectory",
        ),
    ] {
        let text = format!(
            "law = \"PID\"\nduration_s = 40.0\ntrajectory = {{ kind = \"hover\" }}\n[[changes]]\n{change}\n"
        );
        let e = Scenario::from_toml_str(&text, std::path::Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("s.toml: ") && e.contains(field),
            "{change}: {e}"
        );
    }
}

/// Every law flies to a far point, holds, and lands at the fastest descent allowed, in calm
/// and in wind, without being lost; a law that sits below its reference (PD) touches down
/// before the reference does, which is a landing, not a crash.
#[test]
fn every_law_flies_to_a_point_holds_and_lands() {
    for law in LawKind::ALL {
        for wind in [0.0, 5.0] {
            let text = format!(
                "law = \"{law}\"\ntrajectory = {{ kind = \"circular\" }}\n\
                 [disturbances]\nwind = {{ mean_ned_m_s = [{wind:?}, 0.0, 0.0] }}\n\
                 [[changes]]\nat_s = 20.0\ntrajectory = {{ kind = \"hover-at\", north_m = -3.0, east_m = 4.0, altitude_m = 6.0 }}\n\
                 [[changes]]\nat_s = 35.0\ntrajectory = {{ kind = \"hold\" }}\n\
                 [[changes]]\nat_s = 40.0\ntrajectory = {{ kind = \"land\", descent_rate_m_s = 1.5 }}\n"
            );
            let s = Scenario::from_toml_str(&text, std::path::Path::new("l.toml")).unwrap();
            let (r, _) = flight::sim::run(&s, None);
            assert!(!r.diverged, "{law} in {wind} m/s");
            assert_eq!(
                r.effort.thrust_min_n, 0.0,
                "{law} in {wind} m/s: motors off on the ground"
            );
        }
    }
}
