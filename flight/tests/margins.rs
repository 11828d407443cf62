//! The closed-loop margins of every law's gains (`flight::margins` through
//! `flight::rules::LoopModel::margins`): the model's limits against the textbook loop, and
//! the shipped gains' margins.

use std::path::Path;

use flight::rules::LoopModel;
use flight::scenario::Scenario;

fn scenario(vehicle: &str, law: &str, extra: &str) -> Scenario {
    let text = format!(
        "vehicle = \"{vehicle}\"\nlaw = \"{law}\"\nduration_s = 20.0\nmass_estimate_ratio = 0.9\n\
         trajectory = {{ kind = \"circular\", radius_m = 2.0, omega_rad_s = 0.5, altitude_m = 2.0 }}\n{extra}"
    );
    Scenario::from_toml_str(&text, Path::new("margins-test.toml")).unwrap()
}

/// The roots of a monic polynomial s^n + c[0] s^(n−1) + … + c[n−1] (companion matrix).
fn roots(c: &[f64]) -> Vec<nalgebra::Complex<f64>> {
    let n = c.len();
    let mut m = nalgebra::DMatrix::<f64>::zeros(n, n);
    for (j, v) in c.iter().enumerate() {
        m[(0, j)] = -v;
    }
    for i in 1..n {
        m[(i, i - 1)] = 1.0;
    }
    m.complex_eigenvalues().iter().copied().collect()
}

fn rightmost(r: &[nalgebra::Complex<f64>]) -> f64 {
    r.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
}

/// With ideal actuators, every loop at 4 kHz and a stiff inner loop, the sampled model's
/// rightmost pole tends to the continuous outer loop's: for PID z⃛ + b kd z̈ + b kp ż + b ki z
/// = 0 with b = m̂/m (the law's specific thrust over the one that holds the vehicle: 0.9
/// here), for BS (s + k1)(s + k2)-like s² + b(k1+k2) s + b(k1+k2)k1, both axes. A sign error,
/// a wrong gain at the edge or a misplaced delay moves it.
#[test]
fn the_sampled_model_tends_to_the_textbook_loop() {
    let fast = "[plant]\nideal_actuators = true\ndrag = false\n[rates]\nplant_hz = 4000\n\
                attitude_hz = 4000\nposition_hz = 4000\n[attitude_gains]\nk3 = 60.0\nk4 = 240.0\n\
                cross_term_weight = 0.0\n";
    let b = 0.9;
    for (law, ideal) in [
        ("PID", roots(&[b * 10.0, b * 5.0, b * 5.0])),
        ("BS", roots(&[b * 7.0, b * 7.0])),
    ] {
        let s = scenario("iris", law, fast);
        let m = LoopModel::flown(&s).margins(&s.law).unwrap();
        let want = rightmost(&ideal);
        for (axis, got) in [("xy", m.xy.pole.re), ("z", m.z.pole.re)] {
            assert!(
                (got - want).abs() < 0.03 * want.abs(),
                "{law} {axis}: model's rightmost pole {got:.4}, the textbook loop's {want:.4}"
            );
        }
    }
}

/// Every shipped law (configs/gains/position.toml) on both vehicles, with the 10%
/// mass error: stable, a gain margin of at least 2 both ways and a phase margin of at least
/// 30° on both axes (at the default rates: more than the rule book's 1.7).
#[test]
fn the_shipped_gains_have_margins_on_both_vehicles() {
    for v in ["iris", "x500"] {
        for law in [
            "PD", "PID", "BS", "IBS", "SM", "ABS", "ISM", "STSM", "CASCADE",
        ] {
            let s = scenario(v, law, "");
            let m = LoopModel::flown(&s).margins(&s.law).unwrap();
            for (axis, a) in [("xy", m.xy), ("z", m.z)] {
                assert!(
                    a.stable && a.gain() >= 2.0 && a.phase() >= 30.0,
                    "{v} {law} {axis}: {a:?}"
                );
            }
        }
    }
}

/// A scenario flying `law` with one gain changed, past the rule book (as `tune` and the sweep
/// build them): what the model says of gains loading refuses.
fn with_gain(law: &str, name: &str, value: f64) -> Scenario {
    let mut s = scenario("iris", law, "");
    s.law = s.law.with_value(name, value).unwrap();
    s
}

/// Gains the issue flew and lost are unstable or short of margin in the model; the one that
/// flew well is not.
#[test]
fn gains_that_flew_badly_are_short_of_margin() {
    let m = |law: &str, name: &str, v: f64| {
        let s = with_gain(law, name, v);
        LoopModel::flown(&s).margins(&s.law).unwrap()
    };
    let kp400 = m("PID", "kp", 400.0);
    assert!(!kp400.xy.stable && kp400.xy.pole.re > 0.0, "{kp400:?}");
    let ism = m("ISM", "ki", 200.0);
    assert!(!ism.z.stable, "{ism:?}");
    let kp150 = m("PID", "kp", 150.0);
    assert!(kp150.z.phase() < 30.0, "{kp150:?}");
    let kp60 = m("PID", "kp", 60.0);
    assert!(
        kp60.xy.stable && kp60.z.stable && kp60.xy.gain() >= 2.0,
        "{kp60:?}"
    );
}

/// The table through loading: PID kp 150 and 400, PD kp 100 and ISM ki 200 refused
/// naming the gain, the margin that failed and its nearest acceptable value; PID kp 60
/// accepted.
#[test]
fn loading_refuses_gains_short_of_margin_naming_the_margin() {
    let load = |law: &str, gain: &str| {
        let text = format!(
            "vehicle = \"iris\"\nlaw = \"{law}\"\nduration_s = 20.0\nmass_estimate_ratio = 0.9\n\
             trajectory = {{ kind = \"circular\", radius_m = 2.0, omega_rad_s = 0.5, altitude_m = 2.0 }}\n[gains]\n{gain}\n"
        );
        Scenario::from_toml_str(&text, Path::new("m.toml"))
    };
    assert!(load("PID", "kp = 60.0").is_ok());
    for (law, gain) in [
        ("PID", "kp = 150.0"),
        ("PID", "kp = 400.0"),
        ("PD", "kp = 100.0"),
        ("ISM", "ki = 200.0"),
    ] {
        let e = load(law, gain).expect_err(gain).to_string();
        let name = gain.split(' ').next().unwrap_or_default();
        assert!(
            e.contains(&format!("m.toml: gains.{name}: "))
                && e.contains(law)
                && (e.contains("margin") || e.contains("unstable"))
                && e.contains(&format!("the nearest acceptable: {name} ")),
            "{law} {gain}: {e}"
        );
    }
}

/// Accepted gains near the stated margins get a warning (loading prints it, the ground link
/// answers it): PID kp 60 (8° of phase left on the saturated loop); the shipped gains none.
#[test]
fn gains_near_the_margins_are_accepted_with_a_warning() {
    let s = with_gain("PID", "kp", 60.0);
    let m = LoopModel::of(&s);
    assert!(m.check(&s.law).is_ok());
    let w = m.near_margins(&s.law).expect("a warning");
    assert!(
        w.contains("near the stated margins") && w.contains("saturated"),
        "{w}"
    );
    for law in [
        "PD", "PID", "BS", "IBS", "SM", "ABS", "ISM", "STSM", "CASCADE",
    ] {
        let s = scenario("iris", law, "");
        assert_eq!(LoopModel::of(&s).near_margins(&s.law), None, "{law}");
    }
}

/// PX4's rate loop as identified (`quadstack px4 identify`) in the margins' model: a loop
/// with no dead time and a vanishing lag is the ideal rate loop; the 97 ms SIH loop costs the
/// shipped gains their margins (as flown through PX4 SITL: PID's x,y marginal, ISM lost), and
/// each law's gains slowed by [`LoopModel::time_scale_for`] get them back — the σ found is
/// accepted and a slightly faster one is not.
#[test]
fn an_identified_px4_rate_loop_enters_the_margins_and_slows_the_laws() {
    // SIH's airframe without its identified loop (loading would check the shipped gains in
    // it and refuse them); each case sets the loop it flies.
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/vehicles/px4-sih-quadx.toml"
    ))
    .unwrap();
    let bare = shipped.split("[px4_rate_loop]").next().unwrap();
    let dir = std::env::temp_dir().join(format!("quadstack-margins-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let vehicle_file = dir.join("px4-sih-quadx.toml");
    std::fs::write(&vehicle_file, bare).unwrap();
    let vehicle_path = vehicle_file.to_string_lossy().into_owned();
    let with_loop = |law: &str, r: Option<vehicle::RateAxis>| {
        let mut s = scenario(
            &vehicle_path,
            law,
            "rate_loop = \"px4\"\n[rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50\n\
             [attitude_gains]\nk3 = 4.0\n",
        );
        s.vehicle.px4_rate_loop = r.map(|a| vehicle::Px4RateLoop {
            roll: a,
            pitch: a,
            yaw: None,
        });
        s
    };
    let vanishing = vehicle::RateAxis {
        delay_s: 0.0,
        tau_s: 1e-5,
    };
    let sih = vehicle::RateAxis {
        delay_s: 0.035,
        tau_s: 0.062,
    };
    for law in ["PID", "BS", "SM"] {
        let ideal = with_loop(law, None);
        let near = with_loop(law, Some(vanishing));
        let (a, b) = (
            LoopModel::of(&ideal).margins(&ideal.law).unwrap().xy,
            LoopModel::of(&near).margins(&near.law).unwrap().xy,
        );
        assert!(
            (a.gain() - b.gain()).abs() < 0.02 * a.gain() && (a.phase() - b.phase()).abs() < 1.5,
            "{law}: ideal {a:?}, vanishing lag {b:?}"
        );
        let slow = with_loop(law, Some(sih));
        let model = LoopModel::of(&slow);
        let m = model.margins(&slow.law).unwrap().xy;
        assert!(
            m.gain() < a.gain() && m.phase() < a.phase(),
            "{law}: {m:?} vs {a:?}"
        );
        assert!(
            model.check(&slow.law).is_err(),
            "{law}'s shipped gains through SIH"
        );
        let t = model.time_scale_for(&slow.law).expect("a slower design");
        let (sigma, sigma_z, g) = (t.sigma, t.sigma_z, t.gains);
        assert!(sigma < 1.0 && sigma > 0.05, "{law}: {sigma}");
        assert!(model.check(&g).is_ok(), "{law}: {g:?}");
        // z apart: the thrust does not pass the rate loop's lag, so z keeps a faster design.
        assert!(sigma_z > sigma, "{law}: σ_z {sigma_z} against σ {sigma}");
        assert_eq!(g.z_time_scale(), sigma_z / sigma, "{law}");
        // Neither is faster than it must be: x,y 3% faster with z held, and z 3% faster,
        // are refused.
        let faster_xy = slow
            .law
            .time_scaled(sigma * 1.03)
            .unwrap()
            .with_value("z_time_scale", sigma_z / (sigma * 1.03))
            .unwrap();
        assert!(
            model.check(&faster_xy).is_err(),
            "{law}: σ {sigma} is not the fastest"
        );
        if sigma_z < 1.0 {
            let faster_z = g
                .with_value("z_time_scale", 1.03 * sigma_z / sigma)
                .unwrap();
            assert!(
                model.check(&faster_z).is_err(),
                "{law}: σ_z {sigma_z} is not the fastest"
            );
        }
    }
    assert!(LoopModel::of(&with_loop("PID", Some(sih)))
        .flight
        .describe()
        .contains("35 ms dead time, 62 ms lag: identified"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn gains_derived_for_a_stated_bound_keep_the_margins_in_every_loop_within_it() {
    // The shipped first-flight gains (configs/gains/px4-first-flight.toml, `px4 derive` for
    // the real-vehicle deployments' bound: 50 ms dead time, 70 ms lag, k3 2.45, cross-term weight 0.05) on the Iris:
    // accepted at the bound, and in every loop with less dead time and less lag — the bound
    // is what the identification flight is checked against, so a faster loop must not
    // refuse what the bound accepts.
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let at = |law: &str, delay_s: f64, tau_s: f64| {
        let mut s = scenario(
            "iris",
            law,
            &format!(
                "gains_file = \"{root}/configs/gains/px4-first-flight.toml\"\n\
                 rate_loop = \"px4\"\npx4_rate_loop_bound = {{ delay_s = 0.05, tau_s = 0.07 }}\n\
                 [rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50\n[attitude_gains]\nk3 = 2.45\ncross_term_weight = 0.05\n"
            ),
        );
        s.px4_rate_loop_bound = Some(vehicle::RateAxis { delay_s, tau_s });
        s
    };
    // The laws the derivation found gains for (the identification flight flies PID; with
    // the cross-term weight derived for the bound, 0.05, every law has them).
    let file =
        std::fs::read_to_string(format!("{root}/configs/gains/px4-first-flight.toml")).unwrap();
    let derived: Vec<&str> = [
        "PD", "PID", "BS", "IBS", "SM", "ABS", "ISM", "STSM", "CASCADE",
    ]
    .into_iter()
    .filter(|l| file.contains(&format!("[{l}]")))
    .collect();
    assert_eq!(derived.len(), 9, "{derived:?}");
    for &law in &derived {
        for delay_s in [0.0, 0.01, 0.02, 0.03, 0.04, 0.05] {
            for tau_s in [0.005, 0.02, 0.035, 0.05, 0.07] {
                let s = at(law, delay_s, tau_s);
                let m = LoopModel::of(&s);
                assert!(
                    m.check(&s.law).is_ok(),
                    "{law} at {delay_s} s + {tau_s} s: {:?}",
                    m.check(&s.law)
                );
            }
        }
    }
    let s = at("PID", 0.05, 0.07);
    assert!(LoopModel::of(&s)
        .flight
        .describe()
        .contains("50 ms dead time, 70 ms lag: a stated bound, not identified"));
    // Beyond the bound the same gains are not all accepted: the bound is what they hold to.
    let beyond = derived.iter().any(|law| {
        let s = at(law, 0.07, 0.1);
        LoopModel::of(&s).check(&s.law).is_err()
    });
    assert!(beyond, "a slower loop than the bound refuses some law");
}

#[test]
fn the_cross_term_weight_is_derived_for_the_rate_loop_that_executes_it() {
    // Through PX4's rate loop the cross term of eq. (62) closes a loop through its dead time
    // and lag: the derivation keeps the largest fraction of the shipped weight at which the
    // most laws with a cross term keep the margins. The Iris through SIH's identified loop
    // (35 + 62 ms, as a bound) keeps the shipped 0.1 for every law; through the real
    // vehicles' bound (50 + 70 ms) it does not.
    for (delay_s, tau_s, keeps_shipped) in [(0.035, 0.062, true), (0.05, 0.07, false)] {
        // The shipped gains do not keep the margins here: loaded as `px4 derive` loads.
        let s = Scenario::for_derivation(
            &format!(
                "vehicle = \"iris\"\nlaw = \"PID\"\ntrajectory = {{ kind = \"hover\" }}\n\
                 rate_loop = \"px4\"\npx4_rate_loop_bound = {{ delay_s = {delay_s}, tau_s = {tau_s} }}\n\
                 [rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50\n"
            ),
            Path::new("derive-test.toml"),
        )
        .unwrap();
        let d =
            flight::identify::derive_for_bound(&s, vehicle::RateAxis { delay_s, tau_s }).unwrap();
        let t = &d.cross_term_trials;
        let most = t.iter().map(|t| t.accepted).max().unwrap();
        let chosen = t.iter().find(|t| t.weight == d.cross_term_weight).unwrap();
        // The most laws, and no larger weight accepts as many.
        assert_eq!(chosen.accepted, most, "{t:?}");
        assert!(
            t.iter()
                .all(|x| x.weight <= chosen.weight || x.accepted < most),
            "{t:?}"
        );
        assert_eq!(t.last().unwrap().weight, 0.1);
        assert_eq!(d.cross_term_weight == 0.1, keeps_shipped, "{t:?}");
        // Every law has gains for it, and they keep the margins with the weight derived; at
        // the bound, the shipped weight refuses some of them.
        let mut flown = s.clone();
        flown.attitude.k3 = d.k3;
        let mut refused_with_shipped = 0;
        for (kind, slowed) in &d.laws {
            let g = slowed
                .as_ref()
                .unwrap_or_else(|| panic!("{kind:?}: no gains"))
                .gains;
            flown.attitude.cross_term_weight = d.cross_term_weight;
            let m = LoopModel::of(&flown);
            assert!(m.check(&g).is_ok(), "{kind:?}: {:?}", m.check(&g));
            flown.attitude.cross_term_weight = 0.1;
            if LoopModel::of(&flown).check(&g).is_err() {
                refused_with_shipped += 1;
            }
        }
        assert_eq!(
            refused_with_shipped > 0,
            !keeps_shipped,
            "{delay_s} + {tau_s}"
        );
    }
}

#[test]
fn a_rate_loop_bound_is_refused_where_px4_does_not_execute_the_rates() {
    let text = "vehicle = \"iris\"\nlaw = \"PID\"\ntrajectory = { kind = \"hover\" }\n\
                px4_rate_loop_bound = { delay_s = 0.05, tau_s = 0.07 }\n";
    let e = Scenario::from_toml_str(text, Path::new("b.toml")).unwrap_err();
    assert!(
        e.to_string().contains("px4_rate_loop_bound")
            && e.to_string().contains("rate_loop = \"plant\""),
        "{e}"
    );
    let e = Scenario::from_toml_str(
        &text
            .replace("0.07", "-1.0")
            .replace("hover\" }\n", "hover\" }\nrate_loop = \"px4\"\n"),
        Path::new("b.toml"),
    )
    .unwrap_err();
    assert!(e.to_string().contains("px4_rate_loop_bound.tau_s"), "{e}");
}
