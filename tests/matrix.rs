//! The whole comparison matrix, flown once (in-process, all cores), and checked:
//! every law stabilises every trajectory, and the thesis's findings that hold on our model
//! are asserted. Findings that do not hold are asserted to differ for the reason the README
//! gives (the 1-D altitude model under the 10% mass error), not forced to match.

use std::sync::OnceLock;

use position_control::gains::GainSet;
use position_control::LawKind;
use quadstack::compare::{run_all, Matrix};
use quadstack::findings;
use quadstack::sim::RunResult;

fn flown() -> findings::Flown {
    let v = quadstack::config::load_vehicle("iris").unwrap();
    findings::Flown::of(
        &Matrix::full().scenarios(&v, &GainSet::defaults()),
        &GainSet::defaults(),
    )
}

fn matrix() -> &'static Vec<RunResult> {
    static RUNS: OnceLock<Vec<RunResult>> = OnceLock::new();
    RUNS.get_or_init(|| {
        let v = quadstack::config::load_vehicle("iris").unwrap();
        let sc = Matrix::full().scenarios(&v, &GainSet::defaults());
        run_all(&sc, None, false)
            .into_iter()
            .map(|(r, _)| r)
            .collect()
    })
}

fn get(law: LawKind, traj: &str, cond: &str) -> &'static RunResult {
    matrix()
        .iter()
        .find(|r| r.law == law && r.trajectory == traj && r.condition == cond)
        .unwrap_or_else(|| panic!("missing {law} {traj} {cond}"))
}

#[test]
fn the_matrix_is_complete() {
    // 9 laws x 4 trajectories x {calm, wind} + the mass step (hover) for every law.
    assert_eq!(matrix().len(), 9 * 4 * 2 + 9);
}

#[test]
fn every_law_stabilises_every_trajectory() {
    for r in matrix() {
        let tag = format!("{} {} {}", r.law, r.trajectory, r.condition);
        assert!(!r.diverged, "{tag} diverged");
        for (i, a) in ["x", "y", "z"].iter().enumerate() {
            let m = r.metrics.axis(i);
            assert!(m.mae < 0.4, "{tag}: {a} MAE {}", m.mae);
            assert!(m.max < 1.0, "{tag}: {a} max {}", m.max);
        }
        let off = nalgebra::Vector3::from(r.steady_offset_m).norm();
        assert!(off < 0.7, "{tag}: steady offset {off}");
    }
}

#[test]
fn finding_1_pid_lowest_and_sm_best_non_integral_hold_bs_worst_does_not() {
    let f = &findings::check(matrix(), &flown())[0];
    assert!(
        f.detail
            .starts_with("PID lowest: yes; SM best non-integral: yes; BS worst: no"),
        "{}",
        f.detail
    );
    for (t, c) in [
        ("hover", "calm"),
        ("circular", "calm"),
        ("hover", "wind"),
        ("circular", "wind"),
    ] {
        let z = |l| get(l, t, c).metrics.z;
        assert!(
            z(LawKind::Pid).mae < z(LawKind::Sm).mae && z(LawKind::Pid).iae < z(LawKind::Sm).iae
        );
        assert!(z(LawKind::Sm).mae < z(LawKind::Bs).mae && z(LawKind::Sm).mae < z(LawKind::Pd).mae);
        // BS is not the worst: PD is, because BS's altitude loop is stiffer (see the next test).
        assert!(z(LawKind::Bs).mae < z(LawKind::Pd).mae, "{t}/{c}");
    }
}

#[test]
fn steady_altitude_errors_match_the_one_dimensional_model() {
    // With the controller believing m is 10% low, the unmodelled acceleration is
    // d = g (1/0.9 − 1); the steady error is d/k_P for PD (k_P = 5), d/(k1 (k1 + k2)) for BS
    // (= 7) and atanh(d/μ)/λ for SM (μ = λ = 5). This is why finding 1's "BS is worst" and
    // finding 2's "SM never settles" do not hold here.
    let d = vehicle::G * (1.0 / 0.9 - 1.0);
    let expect = [
        (LawKind::Pd, d / 5.0),
        (LawKind::Bs, d / 7.0),
        (LawKind::Sm, (d / 5.0).atanh() / 5.0),
    ];
    // The findings' explanations compute the same figures from the gains and model flown.
    for (law, e) in expect {
        let f = flown().steady_error_m(law).unwrap();
        assert!((f - e).abs() < 1e-12, "{law}: findings say {f}, model {e}");
    }
    for (law, e) in expect {
        let got = get(law, "hover", "calm").steady_offset_m[2];
        assert!(
            (got / e - 1.0).abs() < 0.03,
            "{law}: steady z error {got:.4} vs model {e:.4}"
        );
    }
}

#[test]
fn finding_2_only_integral_laws_settle_differs_for_sm_only() {
    for (t, c) in [
        ("hover", "calm"),
        ("circular", "calm"),
        ("hover", "wind"),
        ("circular", "wind"),
    ] {
        assert!(
            get(LawKind::Pid, t, c).metrics.z.st.is_some(),
            "PID settles {t}/{c}"
        );
        assert!(
            get(LawKind::Pd, t, c).metrics.z.st.is_none(),
            "PD never settles {t}/{c}"
        );
        assert!(
            get(LawKind::Bs, t, c).metrics.z.st.is_none(),
            "BS never settles {t}/{c}"
        );
        // SM's steady error (0.044 m) is inside the 0.1 m band: it settles, unlike the thesis.
        assert!(get(LawKind::Sm, t, c).metrics.z.st.is_some(), "SM {t}/{c}");
    }
    // Our integral laws settle in altitude everywhere.
    for l in [LawKind::Ibs, LawKind::Ism, LawKind::Stsm, LawKind::Cascade] {
        for t in ["hover", "circular"] {
            assert!(get(l, t, "calm").metrics.z.st.is_some(), "{l} {t}");
        }
    }
}

#[test]
fn finding_3_wind_x_offset_holds() {
    let f = &findings::check(matrix(), &flown())[2];
    assert_eq!(f.holds, Some(true), "{}", f.detail);
    for t in ["hover", "circular"] {
        assert!(
            get(LawKind::Pid, t, "wind").steady_offset_m[0].abs() < findings::NEAR_ZERO_OFFSET_M
        );
        for l in [LawKind::Pd, LawKind::Bs, LawKind::Sm] {
            // Downwind (+x, north) offset for the non-integral laws.
            assert!(
                get(l, t, "wind").steady_offset_m[0] > findings::NEAR_ZERO_OFFSET_M,
                "{l} {t}"
            );
        }
    }
}

#[test]
fn finding_4_adaptive_law_recovers_after_the_mass_step() {
    let f = &findings::check(matrix(), &flown())[3];
    assert_eq!(f.holds, Some(true), "{}", f.detail);
    let r = get(LawKind::Abs, "hover", "mass-step");
    let m = r.mass_step.unwrap();
    assert!(
        m.recovery_s.unwrap() > 0.0,
        "the step must push the error out of the band first"
    );
    // The estimate converges to the new true mass.
    assert!(
        (m.mass_estimate_final_kg / m.mass_true_kg - 1.0).abs() < 0.02,
        "{m:?}"
    );
    // Non-adaptive, non-integral BS does not recover.
    assert!(get(LawKind::Bs, "hover", "mass-step")
        .mass_step
        .unwrap()
        .recovery_s
        .is_none());
}

#[test]
fn the_thesis_suggestions_beat_plain_sm() {
    // The thesis's conclusion: SM with an integral term could surpass PID. On our model, ISM
    // and STSM have lower altitude MAE than both SM and PID on the thesis's cells.
    for (t, c) in [
        ("hover", "calm"),
        ("circular", "calm"),
        ("hover", "wind"),
        ("circular", "wind"),
    ] {
        for l in [LawKind::Ism, LawKind::Stsm] {
            let z = get(l, t, c).metrics.z.mae;
            assert!(
                z < get(LawKind::Sm, t, c).metrics.z.mae
                    && z < get(LawKind::Pid, t, c).metrics.z.mae,
                "{l} {t}/{c}"
            );
        }
    }
}

#[test]
fn sm_rate_reference_is_smooth_and_stsm_chatters_in_discrete_time() {
    // Measured, not assumed: tanh keeps SM's ω_d smooth in our plant, while the
    // super-twisting law's ω_d chatters on the circle (the README's open item: the chatter
    // stays with the outer loop at 1 kHz, ideal actuators or no cross term).
    let sm = get(LawKind::Sm, "circular", "calm").effort.chatter_rad_s;
    let st = get(LawKind::Stsm, "circular", "calm").effort.chatter_rad_s;
    assert!(st > 50.0 * sm, "SM {sm}, STSM {st}");
}

#[test]
fn a_boundary_layer_removes_the_super_twisting_chatter() {
    // Measured: the pure STSM's ω_d chatters on the circle; with sgn(s) replaced by s/φ inside
    // |s| < 0.05 m/s (in both the twisting term and ν̇) it is smooth again, and tracks no worse.
    let v = quadstack::config::load_vehicle("iris").unwrap();
    let gains = GainSet::defaults();
    let pure = get(LawKind::Stsm, "circular", "calm");
    let mut t = toml::Table::new();
    t.insert("boundary_layer_m_s".into(), toml::Value::Float(0.05));
    let mut s = quadstack::scenario::Scenario::for_matrix(
        &v,
        &gains,
        LawKind::Stsm,
        "circular",
        quadstack::scenario::Condition::Calm,
    )
    .unwrap();
    s.law = gains.with_overrides(LawKind::Stsm, &t).unwrap();
    let (bl, _) = quadstack::sim::run(&s, None);
    assert!(
        bl.effort.chatter_rad_s * 10.0 < pure.effort.chatter_rad_s,
        "{} vs {}",
        bl.effort.chatter_rad_s,
        pure.effort.chatter_rad_s
    );
    for i in 0..3 {
        assert!(bl.metrics.axis(i).mae <= pure.metrics.axis(i).mae * 1.5 + 1e-3);
    }
}
