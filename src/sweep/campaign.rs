//! A campaign: how many flights per law, and the distributions their conditions are drawn
//! from. Every draw is a function of (seed, law, index) alone, so a campaign replays exactly
//! and any subset of its draws (a shard) is the same flights.
//!
//! ```toml
//! name = "envelope"
//! seed = 1
//! draws_per_law = 1000
//! laws = ["PID", "SM"]                    # default: every law
//! trajectories = ["hover", "circular"]    # drawn uniformly; default: the four shipped
//! vehicle = "iris"
//! duration_s = 30.0
//! safety_bound_m = 5.0                    # an error beyond this counts as leaving the bound
//! gains_file = "tuned.toml"               # optional: fly these gains (e.g. `quadstack tune`'s)
//! [draw]                                  # each a { fixed = x } or { uniform = [lo, hi] }
//! mass_estimate_ratio = { uniform = [0.8, 1.2] }
//! thrust_coefficient_ratio = { uniform = [0.9, 1.1] }
//! wind_speed_m_s = { uniform = [0.0, 10.0] }
//! wind_direction_deg = { uniform = [0.0, 360.0] }   # where the air moves towards, from north
//! turbulence_w20_kt = { uniform = [0.0, 30.0] }
//! initial_offset_m = { uniform = [0.0, 1.0] }       # start this far from the reference, any direction
//! motor_lag_ratio = { uniform = [1.0, 2.0] }        # the true motors this much slower
//! # with estimator = "complementary" (top level), the sensors too:
//! sensor_noise_scale = { uniform = [0.5, 3.0] }     # every noise and bias of the default sensors
//! fix_delay_s = { uniform = [0.0, 0.1] }            # the pose fix's delay
//! circle_radius_m = { uniform = [1.0, 4.0] }        # the circular trajectories' radius,
//! circle_omega_rad_s = { uniform = [0.25, 1.0] }    # their angular rate,
//! altitude_m = { uniform = [1.0, 5.0] }             # and hover's and circular's altitude
//! ```

use std::path::Path;

use anyhow::Result;
use estimator::EstimatorKind;
use flight::config::{self, ConfigError};
use flight::scenario::{Disturbances, PlantConfig, Rates, Scenario};
use hil_bridge::{SensorConfig, WindConfig};
use position_control::gains::GainSet;
use position_control::{LawKind, Trajectory};
use rand::{Rng, SeedableRng};
use serde::Deserialize;
use vehicle::{FieldError, Vehicle};

/// One parameter's distribution.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub enum Dist {
    Fixed(f64),
    Uniform([f64; 2]),
}

impl Dist {
    fn check(&self, field: &str, lo: f64, hi: f64) -> Result<(), FieldError> {
        let (a, b) = self.bounds();
        if !a.is_finite() || !b.is_finite() {
            return Err(FieldError::new(field, "must be finite numbers"));
        }
        if a > b || (matches!(self, Dist::Uniform(_)) && a == b) {
            return Err(FieldError::new(
                field,
                format!("empty or inverted range [{a}, {b}] (use fixed for one value)"),
            ));
        }
        if a < lo || b > hi {
            return Err(FieldError::new(
                field,
                format!("must lie within [{lo}, {hi}], got [{a}, {b}]"),
            ));
        }
        Ok(())
    }

    /// The smallest and largest value it gives.
    pub fn bounds(&self) -> (f64, f64) {
        match *self {
            Dist::Fixed(x) => (x, x),
            Dist::Uniform([a, b]) => (a, b),
        }
    }

    fn sample(&self, rng: &mut impl Rng) -> f64 {
        match *self {
            Dist::Fixed(x) => x,
            Dist::Uniform([a, b]) => rng.gen_range(a..b),
        }
    }
}

fn fixed(x: f64) -> Dist {
    Dist::Fixed(x)
}

/// The drawn conditions (defaults: the evaluation protocol's calm flight).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Draws {
    #[serde(default = "d_mass")]
    pub mass_estimate_ratio: Dist,
    #[serde(default = "d_one")]
    pub thrust_coefficient_ratio: Dist,
    #[serde(default = "d_zero")]
    pub wind_speed_m_s: Dist,
    #[serde(default = "d_zero")]
    pub wind_direction_deg: Dist,
    #[serde(default = "d_zero")]
    pub turbulence_w20_kt: Dist,
    #[serde(default = "d_zero")]
    pub initial_offset_m: Dist,
    #[serde(default = "d_one")]
    pub motor_lag_ratio: Dist,
    #[serde(default = "d_one")]
    pub sensor_noise_scale: Dist,
    #[serde(default = "d_fix_delay")]
    pub fix_delay_s: Dist,
    #[serde(default = "d_radius")]
    pub circle_radius_m: Dist,
    #[serde(default = "d_omega")]
    pub circle_omega_rad_s: Dist,
    #[serde(default = "d_altitude")]
    pub altitude_m: Dist,
}
fn d_radius() -> Dist {
    fixed(2.0)
}
fn d_omega() -> Dist {
    fixed(0.5)
}
fn d_altitude() -> Dist {
    fixed(2.0)
}
fn d_fix_delay() -> Dist {
    fixed(SensorConfig::default().fix_delay_s)
}
fn d_mass() -> Dist {
    fixed(0.9)
}
fn d_one() -> Dist {
    fixed(1.0)
}
fn d_zero() -> Dist {
    fixed(0.0)
}
impl Default for Draws {
    fn default() -> Self {
        Self {
            mass_estimate_ratio: d_mass(),
            thrust_coefficient_ratio: d_one(),
            wind_speed_m_s: d_zero(),
            wind_direction_deg: d_zero(),
            turbulence_w20_kt: d_zero(),
            initial_offset_m: d_zero(),
            motor_lag_ratio: d_one(),
            sensor_noise_scale: d_one(),
            fix_delay_s: d_fix_delay(),
            circle_radius_m: d_radius(),
            circle_omega_rad_s: d_omega(),
            altitude_m: d_altitude(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignFile {
    #[serde(default)]
    name: Option<String>,
    #[serde(default = "d_seed")]
    seed: u64,
    draws_per_law: u64,
    #[serde(default)]
    laws: Option<Vec<String>>,
    #[serde(default)]
    trajectories: Option<Vec<String>>,
    #[serde(default = "d_vehicle")]
    vehicle: String,
    #[serde(default = "d_duration")]
    duration_s: f64,
    #[serde(default = "d_bound")]
    safety_bound_m: f64,
    #[serde(default)]
    estimator: EstimatorKind,
    #[serde(default)]
    gains_file: Option<String>,
    #[serde(default)]
    draw: Draws,
}
fn d_seed() -> u64 {
    1
}
fn d_vehicle() -> String {
    "iris".into()
}
fn d_duration() -> f64 {
    30.0
}
fn d_bound() -> f64 {
    5.0
}

/// A validated campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    pub name: String,
    pub seed: u64,
    pub draws_per_law: u64,
    pub laws: Vec<LawKind>,
    pub trajectories: Vec<String>,
    pub vehicle: Vehicle,
    pub vehicle_name: String,
    pub duration_s: f64,
    pub safety_bound_m: f64,
    /// The estimator every draw flies with (the sensor draws need `complementary`).
    pub estimator: EstimatorKind,
    /// The gains every draw flies: the shipped ones, with `gains_file`'s tables applied.
    pub gains: GainSet,
    /// The gains file, when the campaign names one.
    pub gains_file: Option<std::path::PathBuf>,
    pub draw: Draws,
}

/// How far above the ground a drawn start must stay [m].
pub const START_CLEARANCE_M: f64 = 0.5;

/// The most draws per law a campaign may ask for.
pub const MAX_DRAWS: u64 = 10_000_000;

impl Campaign {
    /// A digest (SHA-256, hex) of everything the draws fly — the distributions, laws,
    /// trajectories, vehicle, gains (a gains file's contents, not its path), duration, bound,
    /// estimator, seed — so that shards flown from different contents under one name are not
    /// merged. Stable for one binary (the shards' binary is checked as well).
    pub fn digest(&self) -> String {
        use sha2::Digest;
        let mut c = self.clone();
        c.gains_file = None;
        sha2::Sha256::digest(format!("{c:?}").as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = config::read(path)?;
        Self::from_toml_str(&text, path)
    }

    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let f: CampaignFile = config::parse(text, &file)?;
        let fe = |e: FieldError| ConfigError::field(&file, e);
        if f.draws_per_law == 0 || f.draws_per_law > MAX_DRAWS {
            return Err(fe(FieldError::new(
                "draws_per_law",
                format!("must be in [1, {MAX_DRAWS}], got {}", f.draws_per_law),
            )));
        }
        let laws = match &f.laws {
            None => LawKind::ALL.to_vec(),
            Some(ls) if ls.is_empty() => {
                return Err(fe(FieldError::new("laws", "must not be empty")))
            }
            Some(ls) => ls
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    LawKind::parse(l)
                        .map_err(|e| fe(FieldError::new(format!("laws[{i}]"), e.to_string())))
                })
                .collect::<Result<_, _>>()?,
        };
        let trajectories = match &f.trajectories {
            None => position_control::trajectory::TRAJECTORY_NAMES
                .iter()
                .map(|s| s.to_string())
                .collect(),
            Some(ts) if ts.is_empty() => {
                return Err(fe(FieldError::new("trajectories", "must not be empty")))
            }
            Some(ts) => {
                for (i, t) in ts.iter().enumerate() {
                    if Trajectory::by_name(t).is_none() {
                        return Err(fe(FieldError::new(
                            format!("trajectories[{i}]"),
                            format!("unknown trajectory `{t}` (expected hover, ascending, circular, circular-ascending)"),
                        )));
                    }
                }
                ts.clone()
            }
        };
        vehicle::validate::positive_up_to("duration_s", f.duration_s, 3600.0).map_err(fe)?;
        vehicle::validate::positive_up_to("safety_bound_m", f.safety_bound_m, 50.0).map_err(fe)?;
        let d = &f.draw;
        for (name, dist, lo, hi) in [
            ("mass_estimate_ratio", d.mass_estimate_ratio, 0.2, 5.0),
            (
                "thrust_coefficient_ratio",
                d.thrust_coefficient_ratio,
                0.2,
                5.0,
            ),
            ("wind_speed_m_s", d.wind_speed_m_s, 0.0, 40.0),
            ("wind_direction_deg", d.wind_direction_deg, -360.0, 720.0),
            ("turbulence_w20_kt", d.turbulence_w20_kt, 0.0, 100.0),
            ("initial_offset_m", d.initial_offset_m, 0.0, 10.0),
            ("motor_lag_ratio", d.motor_lag_ratio, 0.2, 5.0),
            ("sensor_noise_scale", d.sensor_noise_scale, 0.0, 20.0),
            ("fix_delay_s", d.fix_delay_s, 0.0, 1.0),
            ("circle_radius_m", d.circle_radius_m, 0.1, 50.0),
            ("circle_omega_rad_s", d.circle_omega_rad_s, 0.01, 5.0),
            ("altitude_m", d.altitude_m, 0.5, 100.0),
        ] {
            dist.check(&format!("draw.{name}"), lo, hi).map_err(fe)?;
        }
        // A start off the reference must stay clear of the ground: a vehicle started a few
        // centimetres up with a downward transient is a crash of the campaign, not of the law.
        let (_, off_max) = d.initial_offset_m.bounds();
        let (alt_min, _) = d.altitude_m.bounds();
        for t in &trajectories {
            let Some(mut tr) = Trajectory::by_name(t) else {
                continue;
            };
            if let Trajectory::Hover { altitude_m } | Trajectory::Circular { altitude_m, .. } =
                &mut tr
            {
                *altitude_m = alt_min;
            }
            let h = -tr.sample(0.0).p.z;
            if off_max > h - START_CLEARANCE_M {
                return Err(fe(FieldError::new(
                    "draw.initial_offset_m",
                    format!(
                        "up to {off_max} m could start the vehicle within {START_CLEARANCE_M} m of \
                         the ground: `{t}` starts {h} m up (keep it at most {:.2} m)",
                        h - START_CLEARANCE_M
                    ),
                )));
            }
        }
        let sensors_drawn = d.sensor_noise_scale != d_one() || d.fix_delay_s != d_fix_delay();
        if sensors_drawn && f.estimator == EstimatorKind::Truth {
            return Err(fe(FieldError::new(
                "draw.sensor_noise_scale",
                "sensor draws need estimator = \"complementary\" (the truth estimator reads no sensor)",
            )));
        }
        let vehicle = if config::BUILTIN_VEHICLES
            .iter()
            .any(|(n, _)| *n == f.vehicle)
        {
            config::load_vehicle(&f.vehicle)?
        } else {
            config::load_vehicle(&config::relative_to(path, &f.vehicle).display().to_string())?
        };
        let gains_file = f.gains_file.as_ref().map(|g| config::relative_to(path, g));
        let gains = match &gains_file {
            None => GainSet::defaults(),
            Some(p) => config::load_gains_file(p)
                .map_err(|e| fe(FieldError::new("gains_file", e.to_string())))?,
        };
        Ok(Self {
            name: f.name.unwrap_or_else(|| {
                path.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            }),
            seed: f.seed,
            draws_per_law: f.draws_per_law,
            laws,
            trajectories,
            vehicle_name: f.vehicle,
            vehicle,
            duration_s: f.duration_s,
            safety_bound_m: f.safety_bound_m,
            estimator: f.estimator,
            gains,
            gains_file,
            draw: f.draw,
        })
    }

    /// Draw `index` of `law`: its own generator, seeded by (seed, law, index).
    pub fn draw(&self, law: LawKind, index: u64) -> Drawn {
        let law_i = LawKind::ALL.iter().position(|l| *l == law).unwrap_or(0) as u64;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(
            self.seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(law_i << 40)
                .wrapping_add(index),
        );
        let d = &self.draw;
        let trajectory = self.trajectories[rng.gen_range(0..self.trajectories.len())].clone();
        Drawn {
            law,
            index,
            trajectory,
            mass_estimate_ratio: d.mass_estimate_ratio.sample(&mut rng),
            thrust_coefficient_ratio: d.thrust_coefficient_ratio.sample(&mut rng),
            wind_speed_m_s: d.wind_speed_m_s.sample(&mut rng),
            wind_direction_deg: d.wind_direction_deg.sample(&mut rng),
            turbulence_w20_kt: d.turbulence_w20_kt.sample(&mut rng),
            turbulence_seed: rng.gen_range(0..=i64::MAX as u64),
            // Drawn after the first ones, so adding them kept every earlier campaign's draws.
            initial_offset_ned_m: {
                let r = d.initial_offset_m.sample(&mut rng);
                // A direction uniform on the sphere.
                let z: f64 = rng.gen_range(-1.0..1.0);
                let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                let h = (1.0 - z * z).sqrt();
                [r * h * a.cos(), r * h * a.sin(), r * z]
            },
            motor_lag_ratio: d.motor_lag_ratio.sample(&mut rng),
            sensor_noise_scale: d.sensor_noise_scale.sample(&mut rng),
            fix_delay_s: d.fix_delay_s.sample(&mut rng),
            sensor_seed: rng.gen_range(0..=i64::MAX as u64),
            circle_radius_m: d.circle_radius_m.sample(&mut rng),
            circle_omega_rad_s: d.circle_omega_rad_s.sample(&mut rng),
            altitude_m: d.altitude_m.sample(&mut rng),
        }
    }
}

/// One drawn flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Drawn {
    pub law: LawKind,
    pub index: u64,
    pub trajectory: String,
    pub mass_estimate_ratio: f64,
    pub thrust_coefficient_ratio: f64,
    pub wind_speed_m_s: f64,
    pub wind_direction_deg: f64,
    pub turbulence_w20_kt: f64,
    pub turbulence_seed: u64,
    pub initial_offset_ned_m: [f64; 3],
    pub motor_lag_ratio: f64,
    pub sensor_noise_scale: f64,
    pub fix_delay_s: f64,
    pub sensor_seed: u64,
    pub circle_radius_m: f64,
    pub circle_omega_rad_s: f64,
    pub altitude_m: f64,
}

impl Drawn {
    /// The mean wind, NED [m/s] (moving towards the drawn direction).
    pub fn wind_mean_ned(&self) -> [f64; 3] {
        let a = self.wind_direction_deg.to_radians();
        [
            self.wind_speed_m_s * a.cos(),
            self.wind_speed_m_s * a.sin(),
            0.0,
        ]
    }

    /// The drawn trajectory: the named one with the drawn radius, rate and altitude.
    pub fn trajectory(&self) -> Option<Trajectory> {
        let mut t = Trajectory::by_name(&self.trajectory)?;
        match &mut t {
            Trajectory::Hover { altitude_m } => *altitude_m = self.altitude_m,
            Trajectory::Circular {
                radius_m,
                omega_rad_s,
                altitude_m,
            } => {
                *radius_m = self.circle_radius_m;
                *omega_rad_s = self.circle_omega_rad_s;
                *altitude_m = self.altitude_m;
            }
            Trajectory::CircularAscending {
                radius_m,
                omega_rad_s,
                ..
            } => {
                *radius_m = self.circle_radius_m;
                *omega_rad_s = self.circle_omega_rad_s;
            }
            _ => {}
        }
        Some(t)
    }

    /// The scenario it flies (default gains, rates and plant; the truth estimator).
    pub fn scenario(&self, c: &Campaign, gains: &GainSet) -> Result<Scenario> {
        let mut s = Scenario::for_matrix(
            &c.vehicle,
            gains,
            self.law,
            &self.trajectory,
            flight::scenario::Condition::Calm,
        )
        .ok_or_else(|| anyhow::anyhow!("unknown trajectory `{}`", self.trajectory))?;
        s.name = format!("{}-{}-{}", c.name, self.law, self.index);
        if let Some(t) = self.trajectory() {
            s.trajectory = t;
        }
        s.duration_s = c.duration_s;
        s.mass_estimate_ratio = self.mass_estimate_ratio;
        s.thrust_coefficient_ratio = self.thrust_coefficient_ratio;
        s.disturbances = Disturbances {
            wind: WindConfig {
                mean_ned_m_s: self.wind_mean_ned(),
                turbulence_w20_kt: self.turbulence_w20_kt,
                seed: self.turbulence_seed,
                ..WindConfig::default()
            },
            ..Disturbances::default()
        };
        s.rates = Rates::default();
        s.plant = PlantConfig {
            initial_offset_ned_m: self.initial_offset_ned_m,
            motor_lag_ratio: self.motor_lag_ratio,
            ..PlantConfig::default()
        };
        s.estimator = c.estimator;
        s.sensors = self.sensors();
        s.condition = s.derived_condition().into();
        Ok(s)
    }

    /// The default sensors with every noise and bias scaled, the drawn fix delay and seed.
    pub fn sensors(&self) -> SensorConfig {
        let d = SensorConfig::default();
        let k = self.sensor_noise_scale;
        SensorConfig {
            accel_noise_m_s2: d.accel_noise_m_s2 * k,
            accel_bias_m_s2: d.accel_bias_m_s2.map(|b| b * k),
            gyro_noise_rad_s: d.gyro_noise_rad_s * k,
            gyro_bias_rad_s: d.gyro_bias_rad_s.map(|b| b * k),
            fix_delay_s: self.fix_delay_s,
            fix_position_noise_m: d.fix_position_noise_m * k,
            fix_attitude_noise_rad: d.fix_attitude_noise_rad * k,
            seed: self.sensor_seed,
            ..d
        }
    }

    /// A scenario file that `quadstack sim` flies to the same numbers.
    pub fn scenario_toml(&self, c: &Campaign) -> String {
        let tr = self
            .trajectory()
            .map(|t| {
                toml::to_string(&t)
                    .unwrap_or_default()
                    .lines()
                    .map(str::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default();
        let w = self.wind_mean_ned();
        let o = self.initial_offset_ned_m;
        let sn = self.sensors();
        let sensors = toml::to_string(&sn).unwrap_or_default();
        let estimator = match c.estimator {
            EstimatorKind::Truth => "truth",
            EstimatorKind::Complementary => "complementary",
        };
        let head = format!(
            "# Draw {} of {} in campaign `{}` (seed {}): re-run with `quadstack sim --scenario FILE`.\n\
             name = \"{}-{}-{}\"\nvehicle = \"{}\"\nlaw = \"{}\"\nduration_s = {:?}\n\
             mass_estimate_ratio = {:?}\nthrust_coefficient_ratio = {:?}\ntrajectory = {{ {} }}\n\n\
             [disturbances]\nwind = {{ mean_ned_m_s = [{:?}, {:?}, {:?}], turbulence_w20_kt = {:?}, seed = {} }}\n",
            self.index,
            self.law,
            c.name,
            c.seed,
            c.name,
            self.law,
            self.index,
            c.vehicle_name,
            self.law,
            c.duration_s,
            self.mass_estimate_ratio,
            self.thrust_coefficient_ratio,
            tr,
            w[0],
            w[1],
            w[2],
            self.turbulence_w20_kt,
            self.turbulence_seed
        );
        let gains = if c.gains_file.is_some() {
            let t: toml::Table = c
                .gains
                .get(self.law)
                .named()
                .into_iter()
                .map(|(k, v)| (k, toml::Value::Float(v)))
                .collect();
            format!("\n[gains]\n{}", toml::to_string(&t).unwrap_or_default())
        } else {
            String::new()
        };
        format!(
            "{head}{gains}\n[plant]\ninitial_offset_ned_m = [{:?}, {:?}, {:?}]\nmotor_lag_ratio = {:?}\n\n[sensors]\n{sensors}",
            o[0], o[1], o[2], self.motor_lag_ratio
        )
        .replacen(
            "trajectory = {",
            &format!("estimator = \"{estimator}\"\ntrajectory = {{"),
            1,
        )
    }
}
