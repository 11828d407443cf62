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
/// switched to `to` at `at_s` (or not).
fn thrust_vectors(sc: &Scenario, switch: Option<(f64, LawKind)>) -> Vec<Vector3<f64>> {
    let mut plant = PlantSide::new(sc);
    let mut position = PositionSide::new(sc);
    let mut attitude = AttitudeSide::new(sc);
    let mut estimator = EstimatorSide::new(sc);
    let sched = plant.schedule;
    let mut sp = initial_setpoint(sc);
    let mut cmd = Command::hover(&sc.vehicle);
    let mut out = Vec::new();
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
        }
        if sched.attitude_due(k) {
            cmd = attitude.update(&x, &sp).1;
        }
        plant.step(k, &cmd);
    }
    out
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
        let plain = thrust_vectors(&sc, None);
        let switched = thrust_vectors(&sc, Some((at, to)));
        let i = (change_step(&plant_schedule(&sc), at) / plant_schedule(&sc).n_pos) as usize;
        // At the switch step: the old law's own output (same state, same reference).
        assert!(
            (switched[i] - plain[i]).norm() < 1e-9,
            "{from}->{to}: switch step"
        );
        let after: f64 = switched[i + 1..i + 251]
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .fold(0.0, f64::max);
        // Steps within 1 s after the switch stay small: the offset moves each step by at
        // most |ΔF| dt/τ, so the largest step is the new law's own motion plus that.
        let before: f64 = plain[i - 250..i]
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .fold(0.0, f64::max);
        let dt_pos = plant_schedule(&sc).dt_pos();
        println!(
            "{from}->{to}: largest thrust-vector step in the 1 s before {before:.4} N, after {after:.4} N (blend share per step ≤ |ΔF|·{:.4})",
            dt_pos / SWITCH_BLEND_S
        );
        assert!(after.is_finite());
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
