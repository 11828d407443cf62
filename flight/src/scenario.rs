//! A scenario: one flight — vehicle, law, gains, trajectory, disturbances, duration and the
//! controller's model error — from a TOML file (`quadstack sim --scenario FILE`), or built
//! from a cell of the comparison matrix.
//!
//! ```toml
//! vehicle = "iris"                 # built-in name or path to a vehicle file
//! law = "PID"                      # PD PID BS IBS SM ABS ISM STSM CASCADE
//! duration_s = 60.0
//! mass_estimate_ratio = 0.9        # the controller believes m is 10% less than it is
//! trajectory = { kind = "circular", radius_m = 2.0, omega_rad_s = 0.5, altitude_m = 2.0 }
//! gains_file = "tuned.toml"        # optional: this law's table of a gains file (`quadstack tune`)
//! [gains]                          # overrides of configs/gains/position.toml for this law
//! ki = 4.0
//! [attitude_gains]                 # overrides of configs/gains/attitude.toml
//! [disturbances]
//! wind = { mean_ned_m_s = [4.0, 0.0, 0.0], turbulence_w20_kt = 15.0, seed = 1 }
//! force_ned_n = [0.0, 0.0, 0.0]
//! mass_step = { at_s = 55.0, ratio = 1.2 }
//! [rates]
//! plant_hz = 1000
//! attitude_hz = 1000
//! position_hz = 250
//! [plant]
//! drag = true
//! ideal_actuators = false
//! [sensors]                        # the sensor model (defaults: consumer IMU, motion capture)
//! fix_rate_hz = 50.0
//! [estimator_gains]                # the complementary filter's bandwidths
//! position_omega = 4.0
//! [limits]                         # the failsafe's tilt and geofence (crate::failsafe::Limits)
//! max_tilt_deg = 45.0
//! fence_radius_m = 10.0
//! fence_max_altitude_m = 5.0
//! [[changes]]                      # scripted changes in flight (crate::changes)
//! at_s = 30.0
//! law = "SM"
//! ```
//!
//! `estimator = "truth"` (default) or `"complementary"` (IMU + delayed pose fix) is a
//! top-level key, and so is `rate_loop = "plant"` (default) or `"px4"` (what executes the
//! attitude loop's command, for the margins' model: a deployment with the MAVLink bridge
//! sets `px4`).

use std::path::Path;

use attitude_control::AttitudeGains;
use estimator::{ComplementaryGains, EstimatorKind};
use hil_bridge::{SensorConfig, WindConfig};
use nalgebra::Vector3;
use position_control::gains::GainSet;
use position_control::{LawGains, LawKind, Trajectory};
use serde::{Deserialize, Serialize};
use vehicle::validate::{finite3, in_range, positive_up_to};
use vehicle::{FieldError, Vehicle};

use crate::changes::{self, Change};
use crate::config::{self, ConfigError};
use crate::rules::{FlightLoop, LoopModel, MARGINS};
use crate::schedule::Schedule;

pub use crate::schedule::Rates;

/// The scenario file's JSON Schema (its keys, types, defaults and descriptions), for
/// `quadstack config` and editors.
pub fn file_schema() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(ScenarioFile)).unwrap_or_default()
}

/// The scenario file as written: one flight of the in-process simulation (`quadstack sim`),
/// or a deployment's `[flight]`.
#[derive(Debug, Clone, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// The flight's name in reports (default: the file's stem).
    #[serde(default)]
    pub name: Option<String>,
    /// A vehicle file of configs/vehicles by name (`iris`, `x500`, `thesis`, ...), or a path.
    #[serde(default = "default_vehicle")]
    pub vehicle: String,
    /// The position law: PD, PID, BS, IBS, SM, ABS, ISM, STSM or CASCADE.
    pub law: String,
    /// The reference the law flies: `kind` and its parameters.
    pub trajectory: Trajectory,
    /// How long the flight lasts [s].
    #[serde(default = "default_duration")]
    pub duration_s: f64,
    /// The controller's mass estimate over the true mass (the thesis's model error) [-].
    #[serde(default = "default_mass_ratio")]
    pub mass_estimate_ratio: f64,
    /// The controller's thrust coefficient over the true one (a motor model error) [-].
    #[serde(default = "one")]
    pub thrust_coefficient_ratio: f64,
    /// A gains file (one table per law, e.g. what `quadstack tune` writes): its table for
    /// this law overrides configs/gains/position.toml; `[gains]` then overrides both.
    #[serde(default)]
    pub gains_file: Option<String>,
    /// Gains of the flight's law by name (`kp = 6.0`), over the shipped ones
    /// (configs/gains/position.toml lists each law's); checked against the closed-loop margins.
    #[serde(default)]
    #[schemars(with = "std::collections::BTreeMap<String, f64>")]
    pub gains: toml::Table,
    /// Inner-loop gains by name (`k3`, `k4`, `cross_term_weight`, `omega_d_dot_lp_hz`,
    /// `yaw_p`), over configs/gains/attitude.toml.
    #[serde(default)]
    #[schemars(with = "std::collections::BTreeMap<String, f64>")]
    pub attitude_gains: toml::Table,
    /// Wind, a constant external force and a mass step.
    #[serde(default)]
    pub disturbances: Disturbances,
    /// The plant's and the loops' rates.
    #[serde(default)]
    pub rates: Rates,
    /// Which plant effects are modelled, and where the vehicle starts.
    #[serde(default)]
    pub plant: PlantConfig,
    /// `truth` (the plant's state) or `complementary` (IMU + delayed pose fix).
    #[serde(default)]
    pub estimator: EstimatorKind,
    /// The sensor model the `complementary` estimator reads.
    #[serde(default)]
    pub sensors: SensorConfig,
    /// The complementary filter's bandwidths.
    #[serde(default)]
    pub estimator_gains: ComplementaryGains,
    /// What executes the attitude loop's command, for the margins' model: `plant` (eq. 69's
    /// torque on the built-in plant) or `px4` (PX4's rate controller; a deployment with the
    /// MAVLink bridge sets it).
    #[serde(default)]
    pub rate_loop: RateLoop,
    /// PX4's rate loop stated as a bound (`{ delay_s, tau_s }`, the tilt axes: dead time and
    /// first-order lag no longer than these), for the flight that identifies a vehicle whose
    /// file has no `[px4_rate_loop]` yet: the margins' model flies the bound, and
    /// `quadstack px4 identify --deployment` then says whether the identified loop kept the
    /// flight's margins (docs/px4-rate-loop.md).
    #[serde(default)]
    #[schemars(with = "Option<std::collections::BTreeMap<String, f64>>")]
    pub px4_rate_loop_bound: Option<vehicle::RateAxis>,
    /// Changes in flight, in time order: `at_s` and one of `gains = {...}`, `law = "SM"`,
    /// `trajectory = {...}` (docs/research/simulate.md).
    #[serde(default)]
    #[schemars(with = "Vec<std::collections::BTreeMap<String, serde_json::Value>>")]
    pub changes: Vec<toml::Table>,
    /// Faults injected in flight: `kind`, `at_s` and the kind's fields (docs/faults.md).
    #[serde(default)]
    #[schemars(with = "Vec<std::collections::BTreeMap<String, serde_json::Value>>")]
    pub faults: Vec<toml::Table>,
    /// The flight's tilt and geofence limits: beyond them the failsafe lands.
    #[serde(default)]
    pub limits: LimitsFile,
}

/// `limits = { max_tilt_deg = 45.0, fence_radius_m = 10.0, fence_max_altitude_m = 5.0 }`:
/// each optional; the fence is around the local frame's origin, its height above the ground.
#[derive(Debug, Clone, Copy, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LimitsFile {
    /// The thrust axis's largest tilt from the vertical [deg] (none: no limit).
    #[serde(default)]
    pub max_tilt_deg: Option<f64>,
    /// Horizontal distance from the local origin (PX4's home) [m] (none: no fence).
    #[serde(default)]
    pub fence_radius_m: Option<f64>,
    /// Height above the ground [m] (none: no ceiling).
    #[serde(default)]
    pub fence_max_altitude_m: Option<f64>,
}

impl LimitsFile {
    /// Checked: a tilt in (0, 90]°, a positive radius and height (finite).
    pub fn limits(&self) -> Result<crate::failsafe::Limits, FieldError> {
        let positive = |f: &str, v: Option<f64>, hi: f64| -> Result<Option<f64>, FieldError> {
            match v {
                Some(x) if !(x.is_finite() && x > 0.0 && x <= hi) => Err(FieldError::new(
                    format!("limits.{f}"),
                    format!("must be in (0, {hi}], got {x}"),
                )),
                _ => Ok(v),
            }
        };
        Ok(crate::failsafe::Limits {
            max_tilt_rad: positive("max_tilt_deg", self.max_tilt_deg, 90.0)?.map(f64::to_radians),
            fence_radius_m: positive("fence_radius_m", self.fence_radius_m, 1.0e5)?,
            fence_max_altitude_m: positive(
                "fence_max_altitude_m",
                self.fence_max_altitude_m,
                1.0e4,
            )?,
        })
    }
}

fn default_vehicle() -> String {
    "iris".into()
}
fn default_duration() -> f64 {
    60.0
}
fn default_mass_ratio() -> f64 {
    0.9
}
fn one() -> f64 {
    1.0
}

/// External influences on the flight.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    /// A mean wind and Dryden turbulence.
    #[serde(default)]
    pub wind: WindConfig,
    /// Constant external force in NED [N] (part of h, eq. 10).
    #[serde(default)]
    pub force_ned_n: [f64; 3],
    /// The true mass changes at a time (a payload picked up or dropped).
    #[serde(default)]
    pub mass_step: Option<MassStep>,
}

/// The true mass changes at a given time (a payload picked up or dropped).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MassStep {
    /// When [s].
    pub at_s: f64,
    /// New mass / old mass [-].
    pub ratio: f64,
}

/// Which plant effects are modelled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Rotor drag (the thesis's model has it).
    #[serde(default = "yes")]
    pub drag: bool,
    /// Rotors that make their command at once (no motor lag).
    #[serde(default)]
    pub ideal_actuators: bool,
    /// Where the vehicle starts, from the reference's first point, NED [m] (at rest, level).
    #[serde(default)]
    pub initial_offset_ned_m: [f64; 3],
    /// The true motors' time constants over the vehicle file's (the controller keeps the
    /// file's: an actuator-lag model error) [-].
    #[serde(default = "one")]
    pub motor_lag_ratio: f64,
}
fn yes() -> bool {
    true
}
impl PlantConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        finite3("initial_offset_ned_m", self.initial_offset_ned_m)?;
        let o = Vector3::from(self.initial_offset_ned_m);
        if o.norm() > 50.0 {
            return Err(FieldError::new(
                "initial_offset_ned_m",
                format!("must be within 50 m, got {:.1} m", o.norm()),
            ));
        }
        in_range("motor_lag_ratio", self.motor_lag_ratio, 0.2, 5.0)?;
        Ok(())
    }
}
impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            drag: true,
            ideal_actuators: false,
            initial_offset_ned_m: [0.0; 3],
            motor_lag_ratio: 1.0,
        }
    }
}

/// What executes the attitude loop's command.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum RateLoop {
    /// The built-in plant: eq. (69)'s torque, through the motors' lag.
    #[default]
    Plant,
    /// PX4's rate controller, from the body rates and thrust the bridge sends; modelled as
    /// tracking them ideally at the attitude rate until it is identified.
    Px4,
}

/// A validated scenario, ready to fly.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub vehicle: Vehicle,
    pub law: LawGains,
    pub attitude: AttitudeGains,
    pub trajectory: Trajectory,
    pub duration_s: f64,
    pub mass_estimate_ratio: f64,
    pub thrust_coefficient_ratio: f64,
    pub disturbances: Disturbances,
    pub rates: Rates,
    pub plant: PlantConfig,
    pub estimator: EstimatorKind,
    pub sensors: SensorConfig,
    pub estimator_gains: ComplementaryGains,
    pub rate_loop: RateLoop,
    /// PX4's rate loop as a stated bound, for a vehicle not identified yet
    /// ([`ScenarioFile::px4_rate_loop_bound`]).
    pub px4_rate_loop_bound: Option<vehicle::RateAxis>,
    /// Scripted changes, validated against the flight.
    pub changes: Vec<Change>,
    /// Faults injected in flight, validated against the flight ([`crate::faults`]).
    pub faults: Vec<crate::faults::Fault>,
    /// Tilt and geofence limits the attitude loop's failsafe watches (none by default).
    pub limits: crate::failsafe::Limits,
    /// The condition label used in reports (calm, wind, mass-step, or custom).
    pub condition: String,
}

impl Scenario {
    /// Load and validate a scenario file. Every error names the file and the field.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = config::read(path)?;
        Self::from_toml_str(&text, path)
    }

    /// Parse a scenario; `path` names it in errors and anchors a relative vehicle path.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        Self::parse(text, path, true)
    }

    /// [`Scenario::from_toml_str`] with every field checked but the flight's gains against
    /// the margins: for a derivation that replaces them (`quadstack px4 derive`: the shipped
    /// gains need not keep the margins in the loop they are derived for). Never flown.
    pub fn for_derivation(text: &str, path: &Path) -> Result<Self, ConfigError> {
        Self::parse(text, path, false)
    }

    fn parse(text: &str, path: &Path, gains_checked: bool) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let f: ScenarioFile = config::parse(text, &file)?;
        let fe = |e: FieldError| ConfigError::field(&file, e);
        let kind = LawKind::parse(&f.law).map_err(|e| fe(FieldError::new("law", e.to_string())))?;
        let vehicle = if config::BUILTIN_VEHICLES
            .iter()
            .any(|(n, _)| *n == f.vehicle)
        {
            config::load_vehicle(&f.vehicle)?
        } else {
            let p = config::relative_to(path, &f.vehicle);
            if !p.exists() {
                return Err(fe(FieldError::new(
                    "vehicle",
                    format!(
                        "unknown vehicle `{}`: not iris, x500, thesis, nor a file",
                        f.vehicle
                    ),
                )));
            }
            config::load_vehicle(&p.display().to_string())?
        };
        let mut base = GainSet::defaults().get(kind);
        if let Some(g) = &f.gains_file {
            let p = config::relative_to(path, g);
            let set = config::load_gains_file(&p)
                .map_err(|e| fe(FieldError::new("gains_file", e.to_string())))?;
            let root: toml::Table = config::parse(&config::read(&p)?, &p.display().to_string())?;
            if !root.contains_key(kind.name()) {
                return Err(fe(FieldError::new(
                    "gains_file",
                    format!("{} has no [{}] table", p.display(), kind.name()),
                )));
            }
            base = set.get(kind);
        }
        let law = base
            .with_overrides(&f.gains)
            .map_err(|e| fe(e.within("gains")))?;
        let attitude = AttitudeGains::defaults()
            .with_overrides(&f.attitude_gains)
            .map_err(|e| fe(e.within("attitude_gains")))?;
        let s = Scenario {
            name: f.name.unwrap_or_else(|| {
                path.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            }),
            vehicle,
            law,
            attitude,
            trajectory: f.trajectory,
            duration_s: f.duration_s,
            mass_estimate_ratio: f.mass_estimate_ratio,
            thrust_coefficient_ratio: f.thrust_coefficient_ratio,
            disturbances: f.disturbances,
            rates: f.rates,
            plant: f.plant,
            estimator: f.estimator,
            sensors: f.sensors,
            estimator_gains: f.estimator_gains,
            rate_loop: f.rate_loop,
            px4_rate_loop_bound: f.px4_rate_loop_bound,
            changes: Vec::new(),
            faults: Vec::new(),
            limits: f.limits.limits().map_err(fe)?,
            condition: String::new(),
        };
        let mut s = s;
        s.condition = s.derived_condition().into();
        let checked = if gains_checked {
            s.validate()
        } else {
            s.validate_except_gains()
        };
        checked
            .map_err(|e| {
                // Refused by the margins: name the gain [gains] changed and its nearest
                // acceptable value from the law's defaults (or the gains file's).
                if e.field == "gains" {
                    LoopModel::of(&s)
                        .check_change(&base, &s.law)
                        .err()
                        .unwrap_or(e)
                } else {
                    e
                }
            })
            .map_err(fe)?;
        s.changes =
            changes::parse(&f.changes, s.law, s.duration_s, &LoopModel::of(&s)).map_err(fe)?;
        s.faults = crate::faults::parse(&f.faults, s.duration_s).map_err(fe)?;
        Ok(s)
    }

    /// The report label of the disturbances: mass-step, wind, or calm.
    pub fn derived_condition(&self) -> &'static str {
        let d = &self.disturbances;
        if d.mass_step.is_some() {
            "mass-step"
        } else if d.wind.turbulence_w20_kt > 0.0
            || d.wind.mean_ned_m_s.iter().any(|v| *v != 0.0)
            || d.force_ned_n.iter().any(|v| *v != 0.0)
        {
            "wind"
        } else {
            "calm"
        }
    }

    /// A rate-loop bound: in range, for PX4 only, and only while the vehicle's loop is not
    /// identified (an identified loop is what the margins fly then).
    fn validate_rate_loop_bound(&self) -> Result<(), FieldError> {
        let Some(b) = self.px4_rate_loop_bound else {
            return Ok(());
        };
        b.validate("px4_rate_loop_bound")?;
        if self.rate_loop != RateLoop::Px4 {
            return Err(FieldError::new(
                "px4_rate_loop_bound",
                "is PX4's rate loop's, and the built-in plant executes the rates here (rate_loop = \"plant\"; a deployment with the MAVLink bridge sets \"px4\")",
            ));
        }
        if let Some(r) = self.vehicle.px4_rate_loop {
            let t = r.tilt();
            return Err(FieldError::new(
                "px4_rate_loop_bound",
                format!(
                    "{}'s rate loop is identified ({:.0} ms dead time, {:.0} ms lag, its [px4_rate_loop]) and the margins fly it: a bound is for a vehicle not identified yet; remove it",
                    self.vehicle.name,
                    1e3 * t.delay_s,
                    1e3 * t.tau_s
                ),
            ));
        }
        Ok(())
    }

    /// Every field that the types alone do not check, but the law's gains against the
    /// margins ([`Scenario::validate`] adds them).
    pub fn validate_except_gains(&self) -> Result<(), FieldError> {
        positive_up_to("duration_s", self.duration_s, 86_400.0)?;
        in_range("mass_estimate_ratio", self.mass_estimate_ratio, 0.2, 5.0)?;
        in_range(
            "thrust_coefficient_ratio",
            self.thrust_coefficient_ratio,
            0.2,
            5.0,
        )?;
        self.trajectory
            .validate()
            .map_err(|e| e.within("trajectory"))?;
        let d = &self.disturbances;
        d.wind
            .validate()
            .map_err(|e| e.within("disturbances.wind"))?;
        finite3("disturbances.force_ned_n", d.force_ned_n)?;
        if let Some(m) = d.mass_step {
            in_range("disturbances.mass_step.at_s", m.at_s, 0.0, self.duration_s)?;
            in_range("disturbances.mass_step.ratio", m.ratio, 0.2, 5.0)?;
        }
        self.plant.validate().map_err(|e| e.within("plant"))?;
        let start = self.trajectory.sample(0.0).p + Vector3::from(self.plant.initial_offset_ned_m);
        if start.z >= 0.0 {
            return Err(FieldError::new(
                "plant.initial_offset_ned_m",
                format!(
                    "starts the vehicle {:.2} m below the ground (z = 0, NED: up is negative)",
                    start.z
                ),
            ));
        }
        self.rates.validate().map_err(|e| e.within("rates"))?;
        self.sensors.validate().map_err(|e| e.within("sensors"))?;
        self.estimator_gains
            .validate()
            .map_err(|e| e.within("estimator_gains"))?;
        self.validate_rate_loop_bound()?;
        for (i, c) in self.changes.iter().enumerate() {
            if c.at_s >= self.duration_s {
                return Err(FieldError::new(
                    format!("changes[{i}].at_s"),
                    format!(
                        "must be inside the flight [0, {}) s, got {}",
                        self.duration_s, c.at_s
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Every field that the types alone do not check, and the law's gains by the rule book
    /// every change is checked by too (crate::rules), on a loop whose every part has been
    /// checked first.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.validate_except_gains()?;
        LoopModel::of(self).check(&self.law)
    }

    /// The largest cross-term weight this flight's law, vehicle and model allow, with
    /// T_max/m̂ ([`crate::rules::LoopModel::cross_term_bound`]); `None` for a law without a
    /// cross term.
    pub fn cross_term_bound(&self) -> Option<(f64, f64)> {
        let m = LoopModel::of(self);
        m.cross_term_bound(&self.law).map(|c| (c, m.n_max))
    }

    /// A cell of the comparison matrix: the evaluation protocol's conditions.
    pub fn for_matrix(
        vehicle: &Vehicle,
        gains: &GainSet,
        law: LawKind,
        trajectory: &str,
        condition: Condition,
    ) -> Option<Self> {
        let trajectory = Trajectory::by_name(trajectory)?;
        let mut disturbances = Disturbances::default();
        let mut duration_s = 60.0;
        match condition {
            Condition::Calm => {}
            Condition::Wind => disturbances.wind = WIND_CONDITION,
            Condition::MassStep => {
                disturbances.mass_step = Some(MassStep {
                    at_s: MASS_STEP_AT_S,
                    ratio: MASS_STEP_RATIO,
                });
                duration_s = MASS_STEP_DURATION_S;
            }
        }
        Some(Scenario {
            name: format!("{}-{}-{}", trajectory.name(), condition.name(), law.name()),
            vehicle: vehicle.clone(),
            law: gains.get(law),
            attitude: AttitudeGains::defaults(),
            trajectory,
            duration_s,
            mass_estimate_ratio: 0.9,
            thrust_coefficient_ratio: 1.0,
            disturbances,
            rates: Rates::default(),
            plant: PlantConfig::default(),
            estimator: EstimatorKind::Truth,
            sensors: SensorConfig::default(),
            estimator_gains: ComplementaryGains::default(),
            rate_loop: RateLoop::Plant,
            px4_rate_loop_bound: None,
            changes: Vec::new(),
            faults: Vec::new(),
            limits: Default::default(),
            condition: condition.name().into(),
        })
    }
}

/// The evaluation's wind: 4 m/s mean from the south (towards +x, north), light Dryden
/// turbulence (W20 = 15 kt), fixed seed (the same gusts for every law).
pub const WIND_CONDITION: WindConfig = WindConfig {
    mean_ned_m_s: [4.0, 0.0, 0.0],
    turbulence_w20_kt: 15.0,
    seed: 20_240_601,
    min_airspeed_m_s: 1.0,
};

/// The adaptive experiment: at 55 s the true mass grows by 20% (thesis Sec. VI; evaluation.md).
pub const MASS_STEP_AT_S: f64 = 55.0;
pub const MASS_STEP_RATIO: f64 = 1.2;
/// Long enough after the step to see a 13 s recovery and to judge settling (35 s after it).
pub const MASS_STEP_DURATION_S: f64 = 90.0;

/// The conditions of the comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Condition {
    Calm,
    Wind,
    MassStep,
}

impl Condition {
    pub const ALL: [Condition; 3] = [Condition::Calm, Condition::Wind, Condition::MassStep];
    pub fn name(self) -> &'static str {
        match self {
            Condition::Calm => "calm",
            Condition::Wind => "wind",
            Condition::MassStep => "mass-step",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == s)
    }
}

/// The rule book's loops of a scenario ([`crate::rules`]; the rule book itself knows no
/// scenario).
impl FlightLoop {
    /// The loop the controller believes it flies: the vehicle file's mass as m̂ (so the
    /// thrust it asks for is the thrust that holds the vehicle, b = 1), its thrust coefficient
    /// and motor time constant — what the rule book checks. A scenario's model errors
    /// (`mass_estimate_ratio`, `thrust_coefficient_ratio`, `plant.motor_lag_ratio`) are what
    /// the margins are for, and a robustness sweep flies gains into them on purpose.
    pub fn of(sc: &Scenario) -> Self {
        Self::with_errors(sc, false)
    }

    /// The loop the flight flies, the scenario's model errors included (the sweep's check of
    /// the model against flight).
    pub fn flown(sc: &Scenario) -> Self {
        Self::with_errors(sc, true)
    }

    fn with_errors(sc: &Scenario, errors: bool) -> Self {
        let v = &sc.vehicle;
        let sched = Schedule::new(&sc.rates, 1.0);
        let ideal = sc.plant.ideal_actuators;
        let hover_rotor = (v.mass_kg * vehicle::G / (4.0 * v.thrust_coefficient)).sqrt();
        let e = |x: f64| if errors { x } else { 1.0 };
        Self {
            dt: sched.dt,
            n_pos: sched.n_pos,
            n_att: sched.n_att,
            mass_estimate_kg: v.mass_kg * e(sc.mass_estimate_ratio),
            mass_kg: v.mass_kg,
            thrust_ratio: if ideal {
                1.0
            } else {
                e(sc.thrust_coefficient_ratio)
            },
            tau_s: (!ideal).then(|| {
                v.motor_time_constant_up_s.max(v.motor_time_constant_down_s)
                    * e(sc.plant.motor_lag_ratio)
            }),
            drag_per_s: if sc.plant.drag {
                4.0 * hover_rotor * v.rotor_drag_coefficient / v.mass_kg
            } else {
                0.0
            },
            px4_rates: sc.rate_loop == RateLoop::Px4,
            rate_loop: v
                .px4_rate_loop
                .map(|r| r.tilt())
                .or(sc.px4_rate_loop_bound)
                .filter(|_| sc.rate_loop == RateLoop::Px4),
            rate_loop_bound: v.px4_rate_loop.is_none()
                && sc.px4_rate_loop_bound.is_some()
                && sc.rate_loop == RateLoop::Px4,
        }
    }
}

impl LoopModel {
    /// The loop of a flight (its vehicle, model error and attitude gains).
    pub fn of(sc: &Scenario) -> Self {
        let v = &sc.vehicle;
        Self {
            attitude: sc.attitude,
            n_max: v.max_thrust_n() * sc.thrust_coefficient_ratio
                / (v.mass_kg * sc.mass_estimate_ratio),
            tau_s: v.motor_time_constant_up_s.max(v.motor_time_constant_down_s),
            vehicle: v.name.clone(),
            flight: FlightLoop::of(sc),
            spec: MARGINS,
        }
    }

    /// The loop of [`LoopModel::of`] as the flight flies it, with the scenario's model
    /// errors ([`FlightLoop::flown`]): not the rule book's, the model's check against flight.
    pub fn flown(sc: &Scenario) -> Self {
        Self {
            flight: FlightLoop::flown(sc),
            ..Self::of(sc)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use position_control::LawKind;

    fn scenario(vehicle: &str, law: LawKind, extra: &str) -> Result<Scenario, ConfigError> {
        let text = format!(
            "law = \"{law}\"\nvehicle = \"{vehicle}\"\ntrajectory = {{ kind = \"hover\" }}\n{extra}"
        );
        Scenario::from_toml_str(&text, Path::new("t.toml"))
    }

    #[test]
    fn the_shipped_cross_term_weight_is_inside_its_bound_across_the_envelope() {
        for (vehicle, _) in config::BUILTIN_VEHICLES {
            for law in LawKind::ALL {
                for (mr, kr) in [(0.8, 1.1), (1.0, 1.0), (1.2, 0.9)] {
                    let extra =
                        format!("mass_estimate_ratio = {mr}\nthrust_coefficient_ratio = {kr}\n");
                    let s = scenario(vehicle, law, &extra)
                        .unwrap_or_else(|e| panic!("{vehicle} {law} {mr} {kr}: {e}"));
                    if let Some((bound, n_max)) = s.cross_term_bound() {
                        eprintln!("{vehicle:6} {law:5} m̂/m {mr} k̂/k {kr}: n_max {n_max:5.1} bound {bound:.3}");
                        assert!(s.attitude.cross_term_weight <= bound);
                    }
                }
            }
        }
    }

    #[test]
    fn a_start_under_the_ground_or_a_bad_motor_lag_is_refused() {
        // The hover reference is at 2 m: 3 m down is under the ground.
        let e = scenario(
            "iris",
            LawKind::Pid,
            "[plant]\ninitial_offset_ned_m = [0.0, 0.0, 3.0]\n",
        )
        .expect_err("under the ground");
        assert!(e.to_string().contains("plant.initial_offset_ned_m"), "{e}");
        let e =
            scenario("iris", LawKind::Pid, "[plant]\nmotor_lag_ratio = nan\n").expect_err("NaN");
        assert!(e.to_string().contains("plant.motor_lag_ratio"), "{e}");
        assert!(scenario(
            "iris",
            LawKind::Pid,
            "[plant]\ninitial_offset_ned_m = [1.0, 0.0, 0.5]\nmotor_lag_ratio = 2.0\n"
        )
        .is_ok());
    }

    #[test]
    fn a_cross_term_weight_beyond_the_bound_is_refused_naming_it() {
        // The thesis's ρ = 1 (c = 1) with the Iris's 25 ms motors.
        let e = scenario(
            "iris",
            LawKind::Sm,
            "[attitude_gains]\ncross_term_weight = 1.0\n",
        )
        .expect_err("c = 1 is beyond the bound");
        let msg = e.to_string();
        assert!(
            msg.contains("t.toml") && msg.contains("attitude_gains.cross_term_weight"),
            "{msg}"
        );
        // The laws without a cross term do not use it.
        assert!(scenario(
            "iris",
            LawKind::Pid,
            "[attitude_gains]\ncross_term_weight = 1.0\n"
        )
        .is_ok());
    }

    #[test]
    fn a_scripted_switch_or_gain_change_is_held_to_the_load_time_rules_with_their_message() {
        // SM loaded with c = 1 is refused; so is a PID flight that switches to SM, or sets
        // SM's gains, in the same loop — with the same message after its location.
        let load = scenario(
            "iris",
            LawKind::Sm,
            "[attitude_gains]\ncross_term_weight = 1.0\n",
        )
        .unwrap_err()
        .to_string();
        let (_, load_msg) = load
            .split_once("attitude_gains.cross_term_weight: ")
            .unwrap();
        for (change, field) in [
            (
                "law = \"SM\"",
                "changes[0].attitude_gains.cross_term_weight",
            ),
            (
                "for_law = \"SM\"\ngains = { mu = 2.0 }",
                "changes[0].attitude_gains.cross_term_weight",
            ),
        ] {
            let e = scenario(
                "iris",
                LawKind::Pid,
                &format!(
                    "[attitude_gains]\ncross_term_weight = 1.0\n[[changes]]\nat_s = 5.0\n{change}\n"
                ),
            )
            .expect_err(change)
            .to_string();
            let (_, msg) = e
                .split_once(&format!("{field}: "))
                .unwrap_or_else(|| panic!("{change}: {e}"));
            if change.starts_with("law") {
                assert_eq!(msg, load_msg, "{change}");
            } else {
                // The same rule; the bound is that of the new gains (mu moves it).
                let rule = |m: &str| m.split_once(", the bound").map(|x| x.1.to_string());
                assert!(msg.starts_with("1 is above "), "{msg}");
                assert_eq!(rule(msg), rule(load_msg), "{change}");
            }
        }
        // Inside the bound the same switch is accepted.
        assert!(scenario(
            "iris",
            LawKind::Pid,
            "[[changes]]\nat_s = 5.0\nlaw = \"SM\"\n"
        )
        .is_ok());
    }
}
