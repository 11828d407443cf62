//! `quadstack gains`: the margin rule against flight (the sweep of `quadstack::gains`), and the
//! command's output and bad input.

use std::process::Command;

use quadstack::gains::{agreement, sweep};

/// The rows where the rule book accepts a gain the flight loses (docs/gains.md says which and
/// why): pure super-twisting's λ on the Iris hover, lost at 17.5-18.0 by a growing 2 Hz tilt
/// oscillation of large angles (ω_d up to 20 rad/s) that the small-angle, per-axis model does
/// not see, refused only from 19.9; the same on the thesis vehicle (hover 17.8, circle 16.9).
const KNOWN_GAPS: [(position_control::LawKind, &str, &str, &str); 3] = [
    (position_control::LawKind::Stsm, "lambda", "iris", "hover"),
    (position_control::LawKind::Stsm, "lambda", "thesis", "hover"),
    (
        position_control::LawKind::Stsm,
        "lambda",
        "thesis",
        "circle",
    ),
];

/// Every law's main gains raised in flight (Iris, x500 and the thesis vehicle, hover and circle) until the flight
/// is lost or leaves 1 m, and every value the rule book accepts upward from the shipped one flown 5% apart: the rule book
/// refuses every value at and beyond the first lost one and accepts no value the flight
/// loses, but on the rows of [`KNOWN_GAPS`]; it accepts the shipped value; the model's own limit (the linear or the saturated loop
/// unstable) is within 0.1-2× of the flown one on every row with both — the agreement the
/// book's table reports row by row (within 20% on the rows it counts).
#[test]
fn the_margin_rule_refuses_every_gain_the_sweep_loses_and_accepts_the_shipped_ones() {
    let rows = sweep(&["iris", "x500", "thesis"]).unwrap();
    assert_eq!(
        rows.len(),
        3 * 18 * 2,
        "every law's two main gains, two trajectories, three vehicles"
    );
    for r in &rows {
        let what = format!(
            "{} {} on {} ({}): flown limit {:?}, refused from {:?}, model {:?}",
            r.law.name(),
            r.gain,
            r.vehicle,
            r.trajectory,
            r.flown_limit,
            r.rule_limit,
            r.model_limit
        );
        let known_gap = KNOWN_GAPS.contains(&(
            r.law,
            r.gain.as_str(),
            r.vehicle.as_str(),
            r.trajectory.as_str(),
        ));
        if known_gap {
            assert!(
                r.accepted_lost.is_some(),
                "the rule book now refuses what it used to accept: take this row out of KNOWN_GAPS (and the book's list): {what}"
            );
        } else {
            assert_eq!(
                r.accepted_lost, None,
                "a gain the rule book accepts is lost: {what}"
            );
            if let Some(f) = r.flown_limit {
                let refused = r.rule_limit.expect(&what);
                assert!(refused <= f, "a gain the flight loses is accepted: {what}");
            }
        }
        assert!(
            r.rule_limit.is_none_or(|l| l > r.shipped),
            "the shipped gain is refused: {what}"
        );
        if let (Some(m), Some(f)) = (r.model_limit, r.flown_limit) {
            assert!((0.1..=2.0).contains(&(m / f)), "{what}");
        }
    }
    let (within, both) = agreement(&rows, 0.2);
    eprintln!("model within 20% of flight: {within} of {both}");
    assert!(both > 0);
}

#[test]
fn gains_check_prints_every_law_and_refuses_a_margin_out_of_range() {
    let q = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_quadstack"))
            .arg("gains")
            .args(args)
            .output()
            .unwrap()
    };
    let o = q(&["check", "--vehicle", "x500"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    for law in [
        "PD", "PID", "BS", "IBS", "SM", "ABS", "ISM", "STSM", "CASCADE",
    ] {
        assert!(
            out.lines().any(|l| {
                // Accepted, with each main gain's headroom: a number, not "-".
                l.starts_with(&format!("| {law} |"))
                    && l.contains("| accepted |")
                    && !l.ends_with(" - |")
            }),
            "{law}: {out}"
        );
    }
    for (args, says) in [
        (&["check", "--gain-margin", "20"][..], "--gain-margin"),
        (&["check", "--phase-margin", "nan"], "--phase-margin"),
        (&["check", "--law", "LQR"], "--law"),
    ] {
        let o = q(args);
        assert!(!o.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?} printed a table");
    }
}

/// ABS's mass estimate drifts up while a horizontal error lasts (α̂̇ = −γ z2ᵀF, F's horizontal
/// part m̂ (k1 + k2) z2 about hover), so a raised k1 is flown with the loop gain of the
/// projection's upper bound: on the Iris hover started 0.2 m off, k1 5.2 flies a sustained
/// oscillation that commands the rotors to zero thrust, and on the thesis vehicle k1 6 leaves
/// the 1 m bound. The rule book refuses both, naming the bound; the shipped k1 is accepted.
#[test]
fn abs_is_checked_at_the_mass_its_adaptation_drifts_to() {
    use flight::rules::LoopModel;
    use position_control::LawKind;
    let hover = quadstack::gains::trajectories()[0].1;
    for (vehicle, k1) in [("iris", 5.2), ("thesis", 6.0)] {
        let base = quadstack::gains::scenario(vehicle, LawKind::Abs, hover).unwrap();
        let rules = LoopModel::of(&base);
        assert!(
            rules.check(&base.law).is_ok(),
            "{vehicle}: shipped ABS refused"
        );
        let mut s = base.clone();
        s.law = base.law.with_value("k1", k1).unwrap();
        let (r, _) = flight::sim::run(&s, None);
        let m = &r.metrics;
        let worst = m.x.max.max(m.y.max).max(m.z.max);
        assert!(
            worst > 1.0 || (r.effort.chatter_rad_s > 1.0 && r.effort.thrust_min_n < 0.1),
            "{vehicle} ABS k1 {k1} flew well: max error {worst:.2} m, chatter {:.2} rad/s, \
             thrust from {:.2} N",
            r.effort.chatter_rad_s,
            r.effort.thrust_min_n
        );
        let refused = rules.check(&s.law).expect_err("ABS k1 accepted");
        assert!(
            refused.reason.contains("projection's bound"),
            "{vehicle}: {}",
            refused.reason
        );
    }
}
