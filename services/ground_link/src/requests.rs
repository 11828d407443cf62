//! A ground station's request bodies (JSON) turned into the stack's live changes, validated
//! before anything is sent: what position_control would refuse is refused here first, with
//! the same reason, and nothing is sent.

use flight::changes::ChangeWhat;
use flight::rules::LoopModel;
use position_control::gains::GainSet;
use position_control::{LawKind, TrajectoryChange};
use runtime::deployment::Geofence;
use serde_json::Value;

/// The largest request body accepted [bytes].
pub const MAX_PAYLOAD: usize = 64 * 1024;

/// Parse a body as a JSON object.
pub fn object(payload: &[u8]) -> Result<serde_json::Map<String, Value>, String> {
    if payload.len() > MAX_PAYLOAD {
        return Err(format!(
            "payload of {} bytes exceeds {MAX_PAYLOAD}",
            payload.len()
        ));
    }
    match serde_json::from_slice::<Value>(payload) {
        Ok(Value::Object(m)) => Ok(m),
        Ok(other) => Err(format!("expected a JSON object, got {}", kind_of(&other))),
        Err(e) => Err(format!("not JSON: {e}")),
    }
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// The law named in a key (`gains/<LAW>`), or why not.
pub fn law(name: &str) -> Result<LawKind, String> {
    LawKind::parse(name).map_err(|e| e.to_string())
}

/// `gains/<LAW>/set` with `{"kp": 6.0, ...}`: validated against `current` (the law's gains
/// now) by the rule book loading applies (`flight::rules`: ranges, Routh conditions, the
/// cross-term bound in `rules`' loop), with its message.
pub fn gains_set(
    law: LawKind,
    current: &GainSet,
    rules: &LoopModel,
    payload: &[u8],
) -> Result<ChangeWhat, String> {
    let m = object(payload)?;
    if m.is_empty() {
        return Err("no gains given".into());
    }
    let mut values = toml::Table::new();
    for (k, v) in &m {
        let Some(x) = v.as_f64() else {
            return Err(format!("{k}: expected a number, got {}", kind_of(v)));
        };
        values.insert(k.clone(), toml::Value::Float(x));
    }
    let from = current.get(law);
    let g = from
        .with_overrides(&values)
        .map_err(|e| e.within("gains").to_string())?;
    rules.check_change(&from, &g).map_err(|e| e.to_string())?;
    Ok(ChangeWhat::Gains { law, values })
}

/// `control/vehicle`: `{"command": "arm" | "disarm" | "offboard" | "land" | "hold"}` — a
/// command for PX4, through the MAVLink bridge.
pub fn vehicle_command(payload: &[u8]) -> Result<shared_types::VehicleCommandKind, String> {
    let m = object(payload)?;
    let name = match m.get("command") {
        Some(Value::String(s)) => s,
        Some(v) => return Err(format!("command: expected a string, got {}", kind_of(v))),
        None => return Err("command: missing".into()),
    };
    if let Some(k) = m.keys().find(|k| *k != "command") {
        return Err(format!("unknown key `{k}` (expected command)"));
    }
    shared_types::VehicleCommandKind::ALL
        .into_iter()
        .find(|k| k.name() == name)
        .ok_or_else(|| {
            format!("command: unknown `{name}` (expected arm, disarm, offboard, land or hold)")
        })
}

/// `control/law` with `{"law": "SM"}`: the law's gains (`current`) must pass the rule book
/// (`rules`), as at load.
pub fn law_set(current: &GainSet, rules: &LoopModel, payload: &[u8]) -> Result<ChangeWhat, String> {
    let m = object(payload)?;
    let name = match m.get("law") {
        Some(Value::String(s)) => s,
        Some(v) => return Err(format!("law: expected a string, got {}", kind_of(v))),
        None => return Err("law: missing".into()),
    };
    if let Some(k) = m.keys().find(|k| *k != "law") {
        return Err(format!("unknown key `{k}` (expected law)"));
    }
    let l = law(name)?;
    rules.check(&current.get(l)).map_err(|e| e.to_string())?;
    Ok(ChangeWhat::Law(l))
}

/// How far ahead a trajectory is checked against the geofence [s] (a climbing one that
/// leaves it later than this is not refused; the ground station holds or lands it).
pub const FENCE_HORIZON_S: f64 = 600.0;

/// A trajectory inside the geofence and the limits: sampled every 50 ms over
/// [`FENCE_HORIZON_S`]; the first violation, with its time, is the reason.
pub fn check_fence(t: &position_control::Trajectory, f: &Geofence) -> Result<(), String> {
    let steps = (FENCE_HORIZON_S / 0.05) as u32;
    for i in 0..=steps {
        let time = f64::from(i) * 0.05;
        let r = t.sample(time);
        let horizontal = (r.p.x * r.p.x + r.p.y * r.p.y).sqrt();
        let alt = -r.p.z;
        let why = if horizontal > f.radius_m {
            Some(format!(
                "{horizontal:.1} m from home, beyond the geofence's {} m",
                f.radius_m
            ))
        } else if alt > f.max_altitude_m {
            Some(format!(
                "altitude {alt:.1} m above the geofence's {} m",
                f.max_altitude_m
            ))
        } else if alt < f.min_altitude_m {
            Some(format!(
                "altitude {alt:.2} m below the geofence's {} m",
                f.min_altitude_m
            ))
        } else if r.v.norm() > f.max_speed_m_s {
            Some(format!(
                "speed {:.2} m/s above the limit {} m/s",
                r.v.norm(),
                f.max_speed_m_s
            ))
        } else if r.a.norm() > f.max_accel_m_s2 {
            Some(format!(
                "acceleration {:.2} m/s² above the limit {} m/s²",
                r.a.norm(),
                f.max_accel_m_s2
            ))
        } else {
            None
        };
        if let Some(w) = why {
            return Err(format!("the trajectory reaches {w} at t = {time:.1} s"));
        }
    }
    Ok(())
}

/// `setpoint/trajectory` with `{"kind": "circular", "radius_m": 2.0, ...}`, `{"kind": "hold"}`
/// or `{"kind": "land"}`: the trajectory kinds of a scenario's `[[changes]]`, inside `fence`.
pub fn trajectory_set(payload: &[u8], fence: &Geofence) -> Result<ChangeWhat, String> {
    let mut m = object(payload)?;
    // `{"kind": "hover", "position_ned_m": [n, e, d]}`: hover at that point (hover-at).
    if m.get("kind").and_then(Value::as_str) == Some("hover") {
        if let Some(p) = m.remove("position_ned_m") {
            let xs: Vec<f64> = p
                .as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).collect())
                .unwrap_or_default();
            let [n, e, d] = xs[..] else {
                return Err("position_ned_m: expected three numbers [north, east, down]".into());
            };
            if m.len() > 1 {
                return Err("hover with position_ned_m takes no other keys".into());
            }
            m.insert("kind".into(), Value::String("hover-at".into()));
            m.insert("north_m".into(), serde_json::json!(n));
            m.insert("east_m".into(), serde_json::json!(e));
            m.insert("altitude_m".into(), serde_json::json!(-d));
        }
    }
    let mut t = toml::Table::new();
    for (k, v) in &m {
        let tv = match v {
            Value::String(s) => toml::Value::String(s.clone()),
            Value::Number(n) => match n.as_f64() {
                Some(x) => toml::Value::Float(x),
                None => return Err(format!("{k}: not a finite number")),
            },
            other => {
                return Err(format!(
                    "{k}: expected a number or a string, got {}",
                    kind_of(other)
                ))
            }
        };
        t.insert(k.clone(), tv);
    }
    let change = TrajectoryChange::from_toml(&t).map_err(|e| e.to_string())?;
    if let TrajectoryChange::Fly(tr) = &change {
        check_fence(tr, fence)?;
    }
    Ok(ChangeWhat::Trajectory(change))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicle_commands_are_named_and_nothing_else_is_taken() {
        assert_eq!(
            vehicle_command(br#"{"command": "arm"}"#),
            Ok(shared_types::VehicleCommandKind::Arm)
        );
        let e = vehicle_command(br#"{"command": "flip"}"#).unwrap_err();
        assert!(e.contains("unknown `flip`"), "{e}");
        let e = vehicle_command(br#"{"command": "arm", "force": true}"#).unwrap_err();
        assert!(e.contains("unknown key `force`"), "{e}");
        let e = vehicle_command(br#"{"command": 3}"#).unwrap_err();
        assert!(e.contains("expected a string"), "{e}");
        assert!(vehicle_command(b"{").is_err());
    }

    /// The rule book of the shipped Iris hover (flight::rules), with a cross-term weight.
    fn rules_with(cross_term_weight: f64) -> LoopModel {
        let sc = flight::scenario::Scenario::from_toml_str(
            &format!("law = \"PID\"\ntrajectory = {{ kind = \"hover\" }}\n[attitude_gains]\ncross_term_weight = {cross_term_weight}\n"),
            std::path::Path::new("t.toml"),
        )
        .unwrap();
        LoopModel::of(&sc)
    }

    #[test]
    fn bad_bodies_are_refused_with_a_reason() {
        let g = GainSet::defaults();
        let rules = rules_with(0.1);
        for (body, want) in [
            (&b"{\"kp\": 6.0, \"kd\": 10.0}"[..], None),
            (b"{\"kp\": -1.0}", Some("kp")),
            (b"{\"kq\": 1.0}", Some("kq")),
            (b"{\"ki\": 60.0}", Some("unstable")),
            (b"{\"kp\": \"6\"}", Some("expected a number")),
            (b"{}", Some("no gains")),
            (b"[1, 2]", Some("JSON object")),
            (b"{\"kp\": 6.0", Some("not JSON")),
            (b"\xff\xfe", Some("not JSON")),
            (b"{\"kp\": 1e999}", Some("not JSON")),
        ] {
            let r = gains_set(LawKind::Pid, &g, &rules, body);
            match want {
                None => assert!(r.is_ok(), "{r:?}"),
                Some(w) => {
                    let e = r.expect_err(&String::from_utf8_lossy(body));
                    assert!(e.contains(w), "{}: {e}", String::from_utf8_lossy(body));
                }
            }
        }
        let big = vec![b' '; MAX_PAYLOAD + 1];
        assert!(gains_set(LawKind::Pid, &g, &rules, &big)
            .unwrap_err()
            .contains("exceeds"));
        assert!(law_set(&g, &rules, b"{\"law\": \"LQR\"}")
            .unwrap_err()
            .contains("unknown law"));
        assert!(law_set(&g, &rules, b"{\"law\": 3}")
            .unwrap_err()
            .contains("expected a string"));
        assert!(matches!(
            law_set(&g, &rules, b"{\"law\": \"SM\"}"),
            Ok(ChangeWhat::Law(LawKind::Sm))
        ));
        // A switch or gains a load would refuse (SM with c = 1 on the Iris: the cross-term
        // bound) are refused here with the load's message.
        let tight = rules_with(1.0);
        for r in [
            law_set(&g, &tight, b"{\"law\": \"SM\"}"),
            gains_set(LawKind::Sm, &g, &tight, b"{\"mu\": 2.0}"),
        ] {
            let e = r.unwrap_err();
            assert!(
                e.starts_with("attitude_gains.cross_term_weight: 1 is above"),
                "{e}"
            );
        }
        let f = Geofence::default();
        assert!(trajectory_set(b"{\"kind\": \"hold\"}", &f).is_ok());
        let hover = trajectory_set(
            b"{\"kind\": \"hover\", \"position_ned_m\": [1.0, 2.0, -3.0]}",
            &f,
        );
        assert!(
            matches!(
                hover,
                Ok(ChangeWhat::Trajectory(TrajectoryChange::Fly(
                    position_control::Trajectory::HoverAt { north_m, east_m, altitude_m }
                ))) if north_m == 1.0 && east_m == 2.0 && altitude_m == 3.0
            ),
            "{hover:?}"
        );
        assert!(
            trajectory_set(b"{\"kind\": \"hover\", \"position_ned_m\": [1.0]}", &f)
                .unwrap_err()
                .contains("three numbers")
        );
        assert!(trajectory_set(b"{\"kind\": \"loop\"}", &f).is_err());
        assert!(trajectory_set(b"{\"kind\": \"circular\", \"radius_m\": -2.0}", &f).is_err());
        assert!(trajectory_set(b"{\"kind\": \"circular\", \"radius_m\": 2.0}", &f).is_ok());
        for (body, why) in [
            (
                &b"{\"kind\": \"hover-at\", \"north_m\": 80.0}"[..],
                "geofence",
            ),
            (
                b"{\"kind\": \"hover-at\", \"altitude_m\": 40.0}",
                "above the geofence",
            ),
            (
                b"{\"kind\": \"circular\", \"radius_m\": 10.0, \"omega_rad_s\": 1.0}",
                "speed",
            ),
            (
                b"{\"kind\": \"circular\", \"radius_m\": 2.0, \"omega_rad_s\": 1.8}",
                "acceleration",
            ),
            // circular-ascending climbs 0.1 m/s from 1 m: through 30 m after 290 s.
            (
                b"{\"kind\": \"circular-ascending\"}",
                "above the geofence's 30 m at t = 290",
            ),
        ] {
            let e = trajectory_set(body, &f).expect_err(&String::from_utf8_lossy(body));
            assert!(e.contains(why), "{}: {e}", String::from_utf8_lossy(body));
        }
    }
}
