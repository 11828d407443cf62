//! Reference trajectories of `shared/evaluation.md`, NED, with analytic derivatives up to snap.
//!
//! | kind | p_d(t) |
//! |---|---|
//! | hover | (0, 0, −h) |
//! | ascending | (0, 0, −alt(t)), alt climbing at c from h0 to h1, then holding; the top corner is blended over ±`blend_s` by a septic smoothstep so p̈_d, p⃛_d and the snap stay bounded and continuous |
//! | circular | (r cos ωt, r sin ωt, −h) |
//! | circular-ascending | (r cos ωt, r sin ωt, −(h0 + c t)) |
//! | hover-at | (n, e, −h) |
//! | land | (n, e, −max(h − c t, 0)): straight down at c to the ground (z = 0) |
//!
//! Yaw reference is 0 throughout. A trajectory's time is its own: flown from a change at
//! flight time t₀, it is sampled at t − t₀ ([`TrajectoryChange`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use vehicle::validate::{in_range, positive_up_to};
use vehicle::FieldError;

/// A reference sample: position and its first four derivatives, and yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// p_d, NED [m].
    pub p: Vector3<f64>,
    /// ṗ_d [m/s].
    pub v: Vector3<f64>,
    /// p̈_d [m/s²].
    pub a: Vector3<f64>,
    /// p⃛_d (jerk) [m/s³].
    pub j: Vector3<f64>,
    /// p_d⁽⁴⁾ (snap) [m/s⁴].
    pub s: Vector3<f64>,
    /// ψ_d [rad].
    pub yaw: f64,
    /// ψ̇_d [rad/s].
    pub yaw_rate: f64,
}

impl Reference {
    /// Hold a point.
    pub fn hold(p: Vector3<f64>) -> Self {
        Self {
            p,
            v: Vector3::zeros(),
            a: Vector3::zeros(),
            j: Vector3::zeros(),
            s: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        }
    }
}

/// A trajectory with its parameters, as written in a scenario (`kind = "circular"`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Trajectory {
    /// Hover over the origin.
    Hover {
        /// Height above the ground [m].
        #[serde(default = "d_alt")]
        altitude_m: f64,
    },
    /// Climb at a constant rate from one height to another (the thesis's ascending).
    Ascending {
        /// Height at the start [m].
        #[serde(default = "d_h0")]
        start_altitude_m: f64,
        /// Climb rate [m/s].
        #[serde(default = "d_climb")]
        climb_rate_m_s: f64,
        /// Height it climbs to [m].
        #[serde(default = "d_h1")]
        final_altitude_m: f64,
        /// Time over which the climb starts and ends smoothly [s].
        #[serde(default = "d_blend")]
        blend_s: f64,
    },
    /// A horizontal circle about the origin (the thesis's circular).
    Circular {
        /// Circle radius [m].
        #[serde(default = "d_radius")]
        radius_m: f64,
        /// Angular rate around the circle [rad/s].
        #[serde(default = "d_omega")]
        omega_rad_s: f64,
        /// Height above the ground [m].
        #[serde(default = "d_alt")]
        altitude_m: f64,
    },
    /// The circle while climbing (a helix).
    CircularAscending {
        /// Circle radius [m].
        #[serde(default = "d_radius")]
        radius_m: f64,
        /// Angular rate around the circle [rad/s].
        #[serde(default = "d_omega")]
        omega_rad_s: f64,
        /// Height at the start [m].
        #[serde(default = "d_h0")]
        start_altitude_m: f64,
        /// Climb rate [m/s].
        #[serde(default = "d_slow_climb")]
        climb_rate_m_s: f64,
    },
    /// Hover at a point.
    HoverAt {
        /// North of the origin [m].
        #[serde(default)]
        north_m: f64,
        /// East of the origin [m].
        #[serde(default)]
        east_m: f64,
        /// Height above the ground [m].
        #[serde(default = "d_alt")]
        altitude_m: f64,
    },
    /// Descend straight down from a point at a bounded rate to the ground, then stay there
    /// (the position side stops the motors on touchdown).
    Land {
        /// North of the origin [m].
        #[serde(default)]
        north_m: f64,
        /// East of the origin [m].
        #[serde(default)]
        east_m: f64,
        /// Height above the ground [m].
        #[serde(default = "d_alt")]
        altitude_m: f64,
        /// Descent rate [m/s].
        #[serde(default = "d_land")]
        descent_rate_m_s: f64,
    },
}

/// PX4's MPC_LAND_SPEED default [m/s].
fn d_land() -> f64 {
    0.7
}
/// The fastest descent a land may ask for: PX4's MPC_Z_VEL_MAX_DN default [m/s].
pub const MAX_DESCENT_RATE_M_S: f64 = 1.5;

fn d_alt() -> f64 {
    2.0
}
fn d_h0() -> f64 {
    1.0
}
fn d_h1() -> f64 {
    5.0
}
fn d_climb() -> f64 {
    0.5
}
fn d_slow_climb() -> f64 {
    0.1
}
fn d_blend() -> f64 {
    1.0
}
fn d_radius() -> f64 {
    2.0
}
fn d_omega() -> f64 {
    0.5
}

/// Names used on the command line and in JSON, in matrix order.
pub const TRAJECTORY_NAMES: [&str; 4] = ["hover", "ascending", "circular", "circular-ascending"];

/// Septic smoothstep S(x) = 35x⁴ − 84x⁵ + 70x⁶ − 20x⁷ on [0, 1]: S', S'', S''' vanish at both
/// ends. Returns (∫₀ˣS, S, S', S'', S''').
fn smoothstep7(x: f64) -> [f64; 5] {
    let x = x.clamp(0.0, 1.0);
    let x2 = x * x;
    let x3 = x2 * x;
    let x4 = x3 * x;
    [
        7.0 * x4 * x - 14.0 * x3 * x3 + 10.0 * x4 * x3 - 2.5 * x4 * x4,
        35.0 * x4 - 84.0 * x4 * x + 70.0 * x3 * x3 - 20.0 * x4 * x3,
        140.0 * x3 - 420.0 * x4 + 420.0 * x4 * x - 140.0 * x3 * x3,
        420.0 * x2 - 1680.0 * x3 + 2100.0 * x4 - 840.0 * x4 * x,
        840.0 * x - 5040.0 * x2 + 8400.0 * x3 - 4200.0 * x4,
    ]
}

/// The septic smoothstep and its first four derivatives in x: (S, S', S'', S''', S'''') on
/// [0, 1] (0 and 1 outside it, derivatives 0): for blends whose position, velocity,
/// acceleration and jerk are continuous at both ends.
pub fn smoothstep7_derivatives(x: f64) -> [f64; 5] {
    if x <= 0.0 {
        return [0.0; 5];
    }
    if x >= 1.0 {
        return [1.0, 0.0, 0.0, 0.0, 0.0];
    }
    let [_, s, s1, s2, s3] = smoothstep7(x);
    let x2 = x * x;
    [
        s,
        s1,
        s2,
        s3,
        840.0 - 10080.0 * x + 25200.0 * x2 - 16800.0 * x2 * x,
    ]
}

impl Trajectory {
    /// The default-parameter trajectory of `shared/evaluation.md` with this name.
    pub fn by_name(name: &str) -> Option<Self> {
        Some(match name {
            "hover" => Trajectory::Hover {
                altitude_m: d_alt(),
            },
            "ascending" => Trajectory::Ascending {
                start_altitude_m: d_h0(),
                climb_rate_m_s: d_climb(),
                final_altitude_m: d_h1(),
                blend_s: d_blend(),
            },
            "circular" => Trajectory::Circular {
                radius_m: d_radius(),
                omega_rad_s: d_omega(),
                altitude_m: d_alt(),
            },
            "circular-ascending" => Trajectory::CircularAscending {
                radius_m: d_radius(),
                omega_rad_s: d_omega(),
                start_altitude_m: d_h0(),
                climb_rate_m_s: d_slow_climb(),
            },
            _ => return None,
        })
    }

    pub fn name(&self) -> &'static str {
        match self {
            Trajectory::Hover { .. } => "hover",
            Trajectory::Ascending { .. } => "ascending",
            Trajectory::Circular { .. } => "circular",
            Trajectory::CircularAscending { .. } => "circular-ascending",
            Trajectory::HoverAt { .. } => "hover-at",
            Trajectory::Land { .. } => "land",
        }
    }

    /// Time at which a land reaches the ground [s of its own time]; `None` for the others.
    pub fn touchdown_s(&self) -> Option<f64> {
        match *self {
            Trajectory::Land {
                altitude_m,
                descent_rate_m_s,
                ..
            } => Some(altitude_m.max(0.0) / descent_rate_m_s),
            _ => None,
        }
    }

    /// The characteristic length L of the ST/AT bands: hover and ascending, the final
    /// altitude; circular ones, the radius.
    pub fn characteristic_length_m(&self) -> f64 {
        match *self {
            Trajectory::Hover { altitude_m }
            | Trajectory::HoverAt { altitude_m, .. }
            | Trajectory::Land { altitude_m, .. } => altitude_m,
            Trajectory::Ascending {
                final_altitude_m, ..
            } => final_altitude_m,
            Trajectory::Circular { radius_m, .. }
            | Trajectory::CircularAscending { radius_m, .. } => radius_m,
        }
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            Trajectory::Hover { altitude_m } => {
                in_range("altitude_m", altitude_m, 0.1, 1000.0)?;
            }
            Trajectory::Ascending {
                start_altitude_m,
                climb_rate_m_s,
                final_altitude_m,
                blend_s,
            } => {
                in_range("start_altitude_m", start_altitude_m, 0.1, 1000.0)?;
                positive_up_to("climb_rate_m_s", climb_rate_m_s, 20.0)?;
                in_range(
                    "final_altitude_m",
                    final_altitude_m,
                    start_altitude_m,
                    1000.0,
                )?;
                let ramp = (final_altitude_m - start_altitude_m) / climb_rate_m_s;
                in_range("blend_s", blend_s, 0.0, ramp.max(0.0))?;
            }
            Trajectory::Circular {
                radius_m,
                omega_rad_s,
                altitude_m,
            } => {
                positive_up_to("radius_m", radius_m, 1000.0)?;
                in_range("omega_rad_s", omega_rad_s, -10.0, 10.0)?;
                in_range("altitude_m", altitude_m, 0.1, 1000.0)?;
            }
            Trajectory::CircularAscending {
                radius_m,
                omega_rad_s,
                start_altitude_m,
                climb_rate_m_s,
            } => {
                positive_up_to("radius_m", radius_m, 1000.0)?;
                in_range("omega_rad_s", omega_rad_s, -10.0, 10.0)?;
                in_range("start_altitude_m", start_altitude_m, 0.1, 1000.0)?;
                in_range("climb_rate_m_s", climb_rate_m_s, -20.0, 20.0)?;
            }
            Trajectory::HoverAt {
                north_m,
                east_m,
                altitude_m,
            } => {
                in_range("north_m", north_m, -10_000.0, 10_000.0)?;
                in_range("east_m", east_m, -10_000.0, 10_000.0)?;
                in_range("altitude_m", altitude_m, 0.1, 1000.0)?;
            }
            Trajectory::Land {
                north_m,
                east_m,
                altitude_m,
                descent_rate_m_s,
            } => {
                in_range("north_m", north_m, -10_000.0, 10_000.0)?;
                in_range("east_m", east_m, -10_000.0, 10_000.0)?;
                in_range("altitude_m", altitude_m, 0.0, 1000.0)?;
                positive_up_to("descent_rate_m_s", descent_rate_m_s, MAX_DESCENT_RATE_M_S)?;
            }
        }
        Ok(())
    }

    /// The reference at time `t` [s].
    pub fn sample(&self, t: f64) -> Reference {
        match *self {
            Trajectory::Hover { altitude_m } => {
                Reference::hold(Vector3::new(0.0, 0.0, -altitude_m))
            }
            Trajectory::Ascending {
                start_altitude_m: h0,
                climb_rate_m_s: c,
                final_altitude_m: h1,
                blend_s: d,
            } => {
                let t1 = (h1 - h0) / c; // the unblended corner
                let ta = t1 - d;
                let (alt, dalt, ddalt, d3, d4) = if t <= ta {
                    (h0 + c * t, c, 0.0, 0.0, 0.0)
                } else if t >= t1 + d || d == 0.0 {
                    (h1, 0.0, 0.0, 0.0, 0.0)
                } else {
                    // Climb rate blended c → 0 over [t1 − d, t1 + d]; symmetric, so the hold
                    // altitude is exactly h1.
                    let w = 2.0 * d;
                    let x = (t - ta) / w;
                    let s = smoothstep7(x);
                    (
                        h0 + c * ta + c * ((t - ta) - w * s[0]),
                        c * (1.0 - s[1]),
                        -c * s[2] / w,
                        -c * s[3] / (w * w),
                        -c * s[4] / (w * w * w),
                    )
                };
                Reference {
                    p: Vector3::new(0.0, 0.0, -alt),
                    v: Vector3::new(0.0, 0.0, -dalt),
                    a: Vector3::new(0.0, 0.0, -ddalt),
                    j: Vector3::new(0.0, 0.0, -d3),
                    s: Vector3::new(0.0, 0.0, -d4),
                    yaw: 0.0,
                    yaw_rate: 0.0,
                }
            }
            Trajectory::Circular {
                radius_m,
                omega_rad_s,
                altitude_m,
            } => circle(radius_m, omega_rad_s, t, -altitude_m, 0.0),
            Trajectory::CircularAscending {
                radius_m,
                omega_rad_s,
                start_altitude_m,
                climb_rate_m_s,
            } => circle(
                radius_m,
                omega_rad_s,
                t,
                -(start_altitude_m + climb_rate_m_s * t),
                -climb_rate_m_s,
            ),
            Trajectory::HoverAt {
                north_m,
                east_m,
                altitude_m,
            } => Reference::hold(Vector3::new(north_m, east_m, -altitude_m)),
            Trajectory::Land {
                north_m,
                east_m,
                altitude_m,
                descent_rate_m_s: c,
            } => {
                let alt = altitude_m - c * t.max(0.0);
                if alt <= 0.0 {
                    Reference::hold(Vector3::new(north_m, east_m, 0.0))
                } else {
                    let mut r = Reference::hold(Vector3::new(north_m, east_m, -alt));
                    r.v.z = c;
                    r
                }
            }
        }
    }
}

/// A change of trajectory asked for in flight or scripted in a scenario (`[[changes]]`
/// `trajectory = { kind = ... }`): a trajectory flown from its own start, or one of the two
/// that depend on where the vehicle is when the change is applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrajectoryChange {
    Fly(Trajectory),
    /// Stay where you are: hover at the position at the time of the change.
    Hold,
    /// Descend from where you are at this rate [m/s] and stop the motors on the ground.
    Land {
        descent_rate_m_s: f64,
    },
}

impl TrajectoryChange {
    /// Parse `{ kind = "...", ... }`: the trajectory kinds of a scenario, plus `hold` and
    /// `land` (with an optional `descent_rate_m_s`). Unknown kinds and keys, NaN and
    /// out-of-range values are refused, naming the field.
    pub fn from_toml(t: &toml::Table) -> Result<Self, FieldError> {
        let kind = match t.get("kind") {
            Some(toml::Value::String(k)) => k.as_str(),
            Some(_) => return Err(FieldError::new("kind", "must be a string")),
            None => return Err(FieldError::new("kind", "missing")),
        };
        let only = |allowed: &[&str]| -> Result<(), FieldError> {
            for k in t.keys() {
                if k != "kind" && !allowed.contains(&k.as_str()) {
                    return Err(FieldError::new(
                        k.clone(),
                        format!("unknown field for kind `{kind}`"),
                    ));
                }
            }
            Ok(())
        };
        let c = match kind {
            "hold" => {
                only(&[])?;
                TrajectoryChange::Hold
            }
            "land" => {
                only(&["descent_rate_m_s"])?;
                let descent_rate_m_s = match t.get("descent_rate_m_s") {
                    None => d_land(),
                    Some(v) => v
                        .as_float()
                        .or_else(|| v.as_integer().map(|i| i as f64))
                        .ok_or_else(|| FieldError::new("descent_rate_m_s", "must be a number"))?,
                };
                TrajectoryChange::Land { descent_rate_m_s }
            }
            _ => {
                let tr: Trajectory = toml::Value::Table(t.clone())
                    .try_into()
                    .map_err(|e: toml::de::Error| FieldError::new("", e.message().to_string()))?;
                TrajectoryChange::Fly(tr)
            }
        };
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            TrajectoryChange::Fly(t) => t.validate(),
            TrajectoryChange::Hold => Ok(()),
            TrajectoryChange::Land { descent_rate_m_s } => {
                positive_up_to("descent_rate_m_s", descent_rate_m_s, MAX_DESCENT_RATE_M_S)
                    .map(|_| ())
            }
        }
    }

    /// The trajectory it asks for, with the vehicle at `p` (NED) when it is applied.
    pub fn resolve(&self, p: &Vector3<f64>) -> Trajectory {
        match *self {
            TrajectoryChange::Fly(t) => t,
            TrajectoryChange::Hold => Trajectory::HoverAt {
                north_m: p.x,
                east_m: p.y,
                altitude_m: (-p.z).max(0.1),
            },
            TrajectoryChange::Land { descent_rate_m_s } => Trajectory::Land {
                north_m: p.x,
                east_m: p.y,
                altitude_m: (-p.z).max(0.0),
                descent_rate_m_s,
            },
        }
    }
}

fn circle(r: f64, w: f64, t: f64, z: f64, vz: f64) -> Reference {
    let (s, c) = (w * t).sin_cos();
    let w2 = w * w;
    Reference {
        p: Vector3::new(r * c, r * s, z),
        v: Vector3::new(-r * w * s, r * w * c, vz),
        a: Vector3::new(-r * w2 * c, -r * w2 * s, 0.0),
        j: Vector3::new(r * w2 * w * s, -r * w2 * w * c, 0.0),
        s: Vector3::new(r * w2 * w2 * c, r * w2 * w2 * s, 0.0),
        yaw: 0.0,
        yaw_rate: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each derivative matches the central difference of the one below it.
    fn check_derivatives(tr: &Trajectory, t0: f64, t1: f64) {
        let h = 1e-5;
        let mut t = t0;
        while t < t1 {
            let (m, p, c) = (tr.sample(t - h), tr.sample(t + h), tr.sample(t));
            let fd = |a: Vector3<f64>, b: Vector3<f64>| (b - a) / (2.0 * h);
            assert!((fd(m.p, p.p) - c.v).norm() < 1e-5, "{} v at {t}", tr.name());
            assert!((fd(m.v, p.v) - c.a).norm() < 1e-4, "{} a at {t}", tr.name());
            assert!((fd(m.a, p.a) - c.j).norm() < 1e-3, "{} j at {t}", tr.name());
            assert!((fd(m.j, p.j) - c.s).norm() < 1e-2, "{} s at {t}", tr.name());
            t += 0.0137;
        }
    }

    #[test]
    fn derivatives_are_consistent() {
        for name in TRAJECTORY_NAMES {
            let tr = Trajectory::by_name(name).unwrap();
            tr.validate().unwrap();
            check_derivatives(&tr, 0.01, 20.0);
        }
    }

    #[test]
    fn ascending_is_continuous_and_reaches_the_top() {
        let tr = Trajectory::by_name("ascending").unwrap();
        assert!((tr.sample(0.0).p.z + 1.0).abs() < 1e-12);
        assert!((tr.sample(60.0).p.z + 5.0).abs() < 1e-12);
        // Continuous at the blend edges (t1 = 8 s, blend ±1 s).
        for te in [7.0, 9.0] {
            let (a, b) = (tr.sample(te - 1e-9), tr.sample(te + 1e-9));
            assert!(
                (a.p - b.p).norm() < 1e-8 && (a.v - b.v).norm() < 1e-7 && (a.a - b.a).norm() < 1e-6
            );
        }
        let peak = (0..2000)
            .map(|i| tr.sample(i as f64 * 0.01).a.norm())
            .fold(0.0, f64::max);
        assert!(peak < 1.0, "bounded p̈_d, got {peak}");
    }

    #[test]
    fn changes_parse_resolve_and_refuse_bad_fields() {
        let t = |s: &str| -> toml::Table { toml::from_str(s).unwrap() };
        let p = Vector3::new(1.0, -2.0, -3.0);
        let hold = TrajectoryChange::from_toml(&t("kind = \"hold\"")).unwrap();
        assert_eq!(hold.resolve(&p).sample(5.0).p, p);
        let land =
            TrajectoryChange::from_toml(&t("kind = \"land\"\ndescent_rate_m_s = 0.5")).unwrap();
        let l = land.resolve(&p);
        assert_eq!(l.touchdown_s(), Some(6.0));
        assert!((l.sample(2.0).p.z + 2.0).abs() < 1e-12 && l.sample(2.0).v.z == 0.5);
        assert_eq!(l.sample(100.0).p, Vector3::new(1.0, -2.0, 0.0));
        let hover = TrajectoryChange::from_toml(&t("kind = \"hover\"\naltitude_m = 3.0")).unwrap();
        assert_eq!(
            hover,
            TrajectoryChange::Fly(Trajectory::Hover { altitude_m: 3.0 })
        );
        for (bad, field) in [
            (
                "kind = \"land\"\ndescent_rate_m_s = 9.0",
                "descent_rate_m_s",
            ),
            ("kind = \"hold\"\naltitude_m = 2.0", "altitude_m"),
            ("altitude_m = 2.0", "kind"),
            ("kind = \"hover\"\naltitude_m = nan", "altitude_m"),
        ] {
            let e = TrajectoryChange::from_toml(&t(bad)).unwrap_err();
            assert_eq!(e.field, field, "{bad}: {e}");
        }
        assert!(TrajectoryChange::from_toml(&t("kind = \"loop\"")).is_err());
    }

    #[test]
    fn names_round_trip_and_bad_params_refused() {
        for n in TRAJECTORY_NAMES {
            assert_eq!(Trajectory::by_name(n).unwrap().name(), n);
        }
        assert!(Trajectory::by_name("loop").is_none());
        let bad = Trajectory::Circular {
            radius_m: f64::NAN,
            omega_rad_s: 0.5,
            altitude_m: 2.0,
        };
        assert_eq!(bad.validate().unwrap_err().field, "radius_m");
    }
}
