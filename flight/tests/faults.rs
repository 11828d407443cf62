//! Faults flown in-process (`quadstack sim`): the injectors, checks and failsafes the
//! processes run at their ports, on real flights of the built-in plant. Every figure comes
//! from the flight.

use std::path::Path;

use flight::failsafe::{outcome, FaultReport, Mode};
use flight::scenario::Scenario;
use flight::sim::{fly, Flown};

fn scenario(extra: &str) -> Scenario {
    let text = format!(
        "law = \"PID\"\nduration_s = 10.0\ntrajectory = {{ kind = \"hover\", altitude_m = 2.0 }}\n{extra}"
    );
    Scenario::from_toml_str(&text, Path::new("faults-test.toml")).unwrap()
}

fn flown(extra: &str) -> (Flown, FaultReport) {
    let f = fly(&scenario(extra), None);
    let r = f.faults.expect("a flight with faults reports them");
    (f, r)
}

/// The attitude loop's period of the tests' flights [s] (the default rates).
fn attitude_period() -> f64 {
    1.0 / scenario("").rates.attitude_hz as f64
}

fn first(f: &Flown, who: &str, to: Mode) -> Option<f64> {
    f.transitions
        .iter()
        .find(|t| t.1 == who && t.3 == to)
        .map(|t| t.0)
}

#[test]
fn the_faulted_chain_with_nothing_injected_flies_exactly_the_plain_flight() {
    // A drop of rate 0 on every topic switches the whole fault path on (injectors, checks,
    // failsafes, the loops' due logic) without touching a sample.
    let mut extra = String::new();
    for t in ["truth", "state", "thrust_vector_sp", "actuator"] {
        extra.push_str(&format!(
            "[[faults]]\nat_s = 1.0\nkind = \"drop\"\ntopic = \"{t}\"\nrate = 0.0\nduration_s = 8.0\n"
        ));
    }
    for traj in ["hover", "circular"] {
        let with = Scenario::from_toml_str(
            &format!("law = \"SM\"\nduration_s = 10.0\ntrajectory = {{ kind = \"{traj}\" }}\n[disturbances]\nwind = {{ mean_ned_m_s = [4.0, 0.0, 0.0], turbulence_w20_kt = 15.0, seed = 3 }}\n{extra}"),
            Path::new("t.toml"),
        )
        .unwrap();
        let mut plain = with.clone();
        plain.faults.clear();
        let a = fly(&with, None);
        let b = fly(&plain, None);
        assert!(a.faults.is_some() && b.faults.is_none());
        assert_eq!(a.result.metrics, b.result.metrics, "{traj}");
        assert_eq!(a.result.effort, b.result.effort, "{traj}");
        assert!(a.transitions.is_empty(), "{traj}: {:?}", a.transitions);
        let r = a.faults.unwrap();
        assert_eq!(r.detected_after_s, None, "{traj}: nothing to notice");
        assert_eq!(outcome(&r), "recovered");
    }
}

#[test]
fn lost_position_setpoints_hold_within_three_attitude_periods_and_recover() {
    // Every thrust_vector_sp lost for 0.5 s at 4 s (plant and attitude 1 kHz, position
    // 250 Hz by default): noticed within 3 of the attitude loop's periods of the due time
    // of the first setpoint that did not come (README: "within 3 of its own periods").
    let att = attitude_period();
    let (f, r) = flown(
        "[[faults]]\nat_s = 4.0\nkind = \"drop\"\ntopic = \"thrust_vector_sp\"\nrate = 1.0\nduration_s = 0.5\n",
    );
    let hold = first(&f, "attitude_control", Mode::Hold).expect("held");
    // The first setpoint that did not come was due at 4.0 s.
    assert!(
        hold > 4.0 && hold <= 4.0 + 3.0 * att + 1e-9,
        "hold at {hold}"
    );
    assert_eq!(outcome(&r), "recovered", "{r:?}");
    let rec = r.recovered_after_s.unwrap();
    assert!(rec < 1.0, "tracking again {rec} s after the fault");
    assert!(r.max_deviation_m < 0.2, "{r:?}");
    assert_eq!(
        r.worst_mode,
        Mode::Hold as u32,
        "0.5 s is inside the hold: no landing"
    );
}

#[test]
fn setpoints_lost_for_good_land_at_a_bounded_rate() {
    let (f, r) = flown(
        "[[faults]]\nat_s = 3.0\nkind = \"drop\"\ntopic = \"thrust_vector_sp\"\nrate = 1.0\nduration_s = 7.0\n",
    );
    let hold = first(&f, "attitude_control", Mode::Hold).unwrap();
    let land = first(&f, "attitude_control", Mode::Land)
        .unwrap_or_else(|| panic!("{:?} {r:?}", f.transitions));
    assert!(
        (land - hold - flight::failsafe::HOLD_S).abs() < 0.01,
        "{hold} {land}"
    );
    assert!(r.landed, "{r:?} {:?}", f.transitions);
    assert_eq!(outcome(&r), "landed");
    // It came down the whole 2 m (the judge ends the flight at the touchdown).
    assert!(r.max_deviation_m > 1.9, "{r:?}");
}

#[test]
fn lost_actuator_commands_stop_the_rotors_within_three_attitude_periods() {
    let (f, r) = flown(
        "[[faults]]\nat_s = 4.0\nkind = \"drop\"\ntopic = \"actuator\"\nrate = 1.0\nduration_s = 0.1\n",
    );
    let att = attitude_period();
    let off = first(&f, "hil_bridge", Mode::MotorsOff).expect("rotors stopped");
    assert!(off > 4.0 && off <= 4.0 + 3.0 * att + 1e-9, "{off}");
    let back = f
        .transitions
        .iter()
        .find(|t| t.1 == "hil_bridge" && t.2 == Mode::MotorsOff)
        .map(|t| t.0)
        .unwrap();
    assert!((back - 4.1).abs() < 0.005, "commands back at 4.1 s: {back}");
    assert!(
        r.motors_off_after_s.is_some_and(|t| t <= 3.0 * att + 1e-9),
        "{r:?}"
    );
    // 0.1 s without thrust from 2 m: it drops and comes back.
    assert_eq!(outcome(&r), "recovered", "{r:?}");
    assert!(r.max_deviation_m > 0.02 && r.max_deviation_m < 0.5, "{r:?}");
}

#[test]
fn a_nan_burst_and_a_frozen_estimate_are_refused_and_flown_through() {
    let (_, r) = flown(
        "[[faults]]\nat_s = 4.0\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"nan\"\nduration_s = 0.2\n",
    );
    assert_eq!(r.detected_after_s, Some(0.0), "refused at once: {r:?}");
    assert_eq!(outcome(&r), "recovered", "{r:?}");
    assert!(r.max_deviation_m < 0.5, "{r:?}");
    let (f, r) =
        flown("[[faults]]\nat_s = 4.0\nkind = \"freeze\"\ntopic = \"state\"\nduration_s = 0.5\n");
    // Stuck for 3 samples (3 ms) is refused; the loops then fly blind until it moves again.
    assert!(r.detected_after_s.is_some_and(|t| t <= 0.004), "{r:?}");
    assert!(
        first(&f, "attitude_control", Mode::Land).is_some(),
        "{:?}",
        f.transitions
    );
    assert_eq!(outcome(&r), "recovered", "{r:?}");
    for how in ["stale", "backward", "repeat"] {
        let (_, r) = flown(&format!(
            "[[faults]]\nat_s = 4.0\nkind = \"corrupt\"\ntopic = \"state\"\ncorrupt = \"{how}\"\nduration_s = 0.2\n"
        ));
        assert!(
            r.detected_after_s.is_some_and(|t| t <= 0.001),
            "{how}: {r:?}"
        );
        assert_eq!(outcome(&r), "recovered", "{how}: {r:?}");
    }
}

#[test]
fn plant_faults_land_at_their_time_and_the_law_holds() {
    // A rotor at 70%: the mixer does not know; PID's integrator takes the difference.
    let (_, r) =
        flown("[[faults]]\nat_s = 4.0\nkind = \"motor_loss\"\nrotor = 1\nthrust_ratio = 0.7\n");
    assert_eq!(outcome(&r), "recovered", "{r:?}");
    assert!(r.max_deviation_m > 0.01, "the loss is felt: {r:?}");
    let (_, r) = flown(
        "[[faults]]\nat_s = 4.0\nkind = \"gust\"\nvelocity_ned_m_s = [8.0, 0.0, 0.0]\nduration_s = 2.0\n",
    );
    assert!(r.max_deviation_m > 0.02 && r.max_deviation_m < 1.0, "{r:?}");
    let (_, r) = flown("[[faults]]\nat_s = 4.0\nkind = \"mass_step\"\nratio = 1.3\n");
    assert!(r.max_deviation_m > 0.02 && !r.lost, "{r:?}");
    // Nothing happens before the fault's time.
    let (f, _) =
        flown("[[faults]]\nat_s = 9.5\nkind = \"motor_loss\"\nrotor = 2\nthrust_ratio = 0.0\n");
    let plain = fly(&scenario(""), None);
    assert!(f.result.metrics.z.mae > plain.result.metrics.z.mae);
}

/// The attitude loop's mode changes of a flight: (time, mode).
fn attitude_modes(f: &Flown) -> Vec<(f64, Mode)> {
    f.transitions
        .iter()
        .filter(|t| t.1 == "attitude_control")
        .map(|t| (t.0, t.3))
        .collect()
}

#[test]
fn leaving_the_geofence_lands_and_stops_the_motors_for_good() {
    // A hover at 1 m inside a fence 1.5 m high, told at 3 s to hover at 2.5 m: the climb
    // crosses the fence, the vehicle lands (good setpoints keep coming: the landing is
    // latched), motors off once down.
    let climb = Scenario::from_toml_str(
        "law = \"PID\"\nduration_s = 20.0\ntrajectory = { kind = \"hover\", altitude_m = 1.0 }\n[limits]\nfence_max_altitude_m = 1.5\n[[changes]]\nat_s = 3.0\ntrajectory = { kind = \"hover\", altitude_m = 2.5 }\n",
        Path::new("climb.toml"),
    )
    .unwrap();
    let f = fly(&climb, Some(100.0));
    let modes = attitude_modes(&f);
    // Land, then motors off once on the ground (the judge ends the judged flight at the
    // touchdown; the flight goes on until the land detector stops the motors).
    assert_eq!(
        modes.iter().map(|m| m.1).collect::<Vec<_>>(),
        vec![Mode::Land, Mode::MotorsOff],
        "{modes:?}"
    );
    // Crossed on the climb after 3 s; then down, at about the landing rate.
    let land = modes[0].0;
    assert!(land > 3.0 && land < 5.0, "{modes:?}");
    let rec = f.recording.expect("recorded");
    let at = |t: f64| {
        rec.samples
            .iter()
            .find(|s| s.t >= t)
            .unwrap_or_else(|| rec.samples.last().unwrap())
    };
    let top = rec.samples.iter().map(|s| -s.p.z).fold(0.0, f64::max);
    assert!(top > 1.5 && top < 2.0, "over the fence, not far: {top} m");
    let last = rec.samples.last().unwrap();
    assert!(-last.p.z < 0.1, "down: {:?}", last.p);
    let (a, b) = (at(land + 1.5), at(land + 2.5));
    let rate = (b.p.z - a.p.z) / (b.t - a.t);
    assert!(
        (rate - flight::failsafe::LAND_SPEED_M_S).abs() < 0.15,
        "descending at {rate} m/s"
    );
    // Horizontal: a 2 m circle around the origin inside a 1.5 m fence lands the same way.
    let circle = Scenario::from_toml_str(
        "law = \"PID\"\nduration_s = 20.0\ntrajectory = { kind = \"circular\" }\n[limits]\nfence_radius_m = 1.5\n",
        Path::new("fence.toml"),
    )
    .unwrap();
    let f = fly(&circle, None);
    let modes = attitude_modes(&f);
    assert_eq!(
        modes.iter().map(|m| m.1).collect::<Vec<_>>(),
        vec![Mode::Land, Mode::MotorsOff],
        "{modes:?}"
    );
    // Inside generous limits the same flight is the plain one, bit for bit.
    let roomy = Scenario::from_toml_str(
        "law = \"PID\"\nduration_s = 20.0\ntrajectory = { kind = \"circular\" }\n[limits]\nfence_radius_m = 10.0\nfence_max_altitude_m = 10.0\nmax_tilt_deg = 45.0\n",
        Path::new("roomy.toml"),
    )
    .unwrap();
    let mut plain = roomy.clone();
    plain.limits = Default::default();
    let (a, b) = (fly(&roomy, None), fly(&plain, None));
    assert!(a.transitions.is_empty(), "{:?}", a.transitions);
    assert_eq!(a.result.metrics, b.result.metrics);
}

#[test]
fn a_tilt_that_cannot_be_leveled_stops_the_motors_and_one_that_can_lands() {
    // Both front rotors dead at 4 s (1 and 3: front-right and front-left): the vehicle
    // pitches past 30° and cannot be leveled — the loop lands, and the motors stop TILT_OFF_S
    // after the breach. (One rotor lost, or a diagonal pair, the loop still levels the
    // vehicle — it falls level, landing as best it can, motors on.)
    // Hovering at 10 m, so the fall outlasts TILT_OFF_S.
    let high = Scenario::from_toml_str(
        "law = \"PID\"\nduration_s = 10.0\ntrajectory = { kind = \"hover\", altitude_m = 10.0 }\n[limits]\nmax_tilt_deg = 30.0\n[[faults]]\nat_s = 4.0\nkind = \"motor_loss\"\nrotor = 1\nthrust_ratio = 0.0\n[[faults]]\nat_s = 4.0\nkind = \"motor_loss\"\nrotor = 3\nthrust_ratio = 0.0\n",
        Path::new("tilt.toml"),
    )
    .unwrap();
    let f = fly(&high, None);
    let modes = attitude_modes(&f);
    let land = modes
        .iter()
        .find(|m| m.1 == Mode::Land)
        .unwrap_or_else(|| panic!("{modes:?}"));
    let off = modes
        .iter()
        .find(|m| m.1 == Mode::MotorsOff)
        .unwrap_or_else(|| panic!("{modes:?}"));
    assert!(
        land.0 > 4.0 && land.0 < 4.5,
        "breach soon after the loss: {modes:?}"
    );
    let after = off.0 - land.0;
    assert!(
        (flight::failsafe::TILT_OFF_S - 0.01..flight::failsafe::TILT_OFF_S + 0.05).contains(&after),
        "motors off {after} s after the breach: {modes:?}"
    );
    // A 6 m/s gust tilts the vehicle past 10° but the loop levels it: it lands, motors
    // still on until it is down (not TILT_OFF_S after the breach).
    let f = fly(
        &scenario(
            "[limits]\nmax_tilt_deg = 10.0\n[[faults]]\nat_s = 4.0\nkind = \"gust\"\nvelocity_ned_m_s = [6.0, 0.0, 0.0]\nduration_s = 1.0\n",
        ),
        None,
    );
    let modes = attitude_modes(&f);
    let land = modes
        .iter()
        .find(|m| m.1 == Mode::Land)
        .unwrap_or_else(|| panic!("the gust tilts past 10°: {modes:?}"));
    if let Some(off) = modes.iter().find(|m| m.1 == Mode::MotorsOff) {
        assert!(off.0 - land.0 > 1.0, "landed first: {modes:?}");
    }
}

#[test]
fn bad_limits_are_refused_naming_the_field() {
    for (limits, field) in [
        ("max_tilt_deg = 0.0", "limits.max_tilt_deg"),
        ("max_tilt_deg = 120.0", "limits.max_tilt_deg"),
        ("fence_radius_m = nan", "limits.fence_radius_m"),
        ("fence_max_altitude_m = -1.0", "limits.fence_max_altitude_m"),
        ("fence_height_m = 3.0", "fence_height_m"),
    ] {
        let text =
            format!("law = \"PID\"\ntrajectory = {{ kind = \"hover\" }}\n[limits]\n{limits}\n");
        let e = Scenario::from_toml_str(&text, Path::new("l.toml"))
            .expect_err(limits)
            .to_string();
        assert!(e.contains("l.toml") && e.contains(field), "{limits}: {e}");
    }
}

/// The issue-27 case and its relatives: hovering at 2 m or 5 m, the position setpoints lost
/// at 10 s for good, 0.5 s later the true mass 0.75-1.25 × (a payload released or taken on,
/// a hover thrust misjudged by as much). Every law: the failsafe holds, lands at a bounded
/// rate on its adapting trim, and stops the motors only on the ground.
#[test]
fn a_lost_setpoint_lands_every_law_whatever_the_mass_after_the_loss() {
    let laws = [
        "PD", "PID", "BS", "IBS", "SM", "ABS", "ISM", "STSM", "CASCADE",
    ];
    let mut failed = Vec::new();
    let mut worst_touchdown: f64 = 0.0;
    for law in laws {
        for altitude in [2.0, 5.0] {
            for ratio in [0.75, 0.92, 1.0, 1.1, 1.25] {
                let text = format!(
                    "law = \"{law}\"\nduration_s = 40.0\ntrajectory = {{ kind = \"hover\", altitude_m = {altitude} }}\n\
                     [[faults]]\nat_s = 10.0\nkind = \"drop\"\ntopic = \"thrust_vector_sp\"\nrate = 1.0\nduration_s = 30.0\n\
                     [[faults]]\nat_s = 10.5\nkind = \"mass_step\"\nratio = {ratio}\n"
                );
                let sc = Scenario::from_toml_str(&text, Path::new("land-grid.toml")).unwrap();
                let f = fly(&sc, None);
                let r = f.faults.expect("faults reported");
                let v = r.touchdown_m_s.unwrap_or(f64::INFINITY);
                worst_touchdown = worst_touchdown.max(v);
                let ok = r.landed
                    && !r.lost
                    && v <= flight::failsafe::MAX_TOUCHDOWN_M_S
                    && r.motors_off_after_s.is_some()
                    && !r.motors_off_in_the_air();
                if !ok {
                    failed.push(format!(
                        "{law} {altitude} m × {ratio}: landed {} lost {} touchdown {v:.2} m/s, motors off {:?} at {:?} m",
                        r.landed, r.lost, r.motors_off_after_s, r.motors_off_height_m
                    ));
                }
            }
        }
    }
    assert!(failed.is_empty(), "{}", failed.join("\n"));
    assert!(
        worst_touchdown > 0.3,
        "a descent, not a drop onto legs: {worst_touchdown}"
    );
}
