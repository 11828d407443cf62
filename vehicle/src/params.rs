//! Vehicle parameters, loaded from TOML and validated.

use serde::{Deserialize, Serialize};

use crate::validate::{positive_up_to, FieldError};
use crate::G;

/// Physical parameters of a quad-X multirotor (PX4 rotor order: 1 front-right, 2 rear-left,
/// 3 front-left, 4 rear-right; 1 and 2 spin counter-clockwise seen from above).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub name: String,
    /// Mass m [kg].
    pub mass_kg: f64,
    /// Diagonal inertia J = diag(Jx, Jy, Jz) [kg m²] (eq. 15).
    pub inertia_kg_m2: [f64; 3],
    /// Distance ℓ from the centre to each rotor [m]; rotors sit at ±45° (quad-X).
    pub arm_m: f64,
    /// c_T of eq. (1): T_n = c_T Ω_n² [N/(rad/s)²].
    pub thrust_coefficient: f64,
    /// k_m: reaction torque Q_n = k_m T_n [m] (c of eq. 3, i.e. c_Q / c_T).
    pub moment_constant_m: f64,
    /// Rotor speed limit Ω_max [rad/s] (thrust saturation).
    pub rotor_speed_max_rad_s: f64,
    /// First-order motor time constant when speeding up [s].
    pub motor_time_constant_up_s: f64,
    /// First-order motor time constant when slowing down [s].
    pub motor_time_constant_down_s: f64,
    /// Gazebo's rotor drag: each rotor adds F = −|Ω_n| c v_air,⊥ (body x-y part of the
    /// air-relative velocity) [N/(m/s)/(rad/s)].
    pub rotor_drag_coefficient: f64,
    /// PX4's rate loop on this airframe as identified from a flight (`quadstack px4
    /// identify`): what the margins' model of a PX4 deployment flies. Absent: not identified.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub px4_rate_loop: Option<Px4RateLoop>,
    /// PX4 SITL's rate loop (airframe 10016, none_iris) flying this vehicle as the built-in
    /// plant over HIL (`px4_sim --law`, `compare --px4`'s third row), identified the same way.
    /// Not the real vehicle's: a deployment on a real link uses `px4_rate_loop` only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub px4_sitl_rate_loop: Option<Px4RateLoop>,
}

/// PX4's rate loop per axis: ω follows ω_d after a dead time and a first-order lag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Px4RateLoop {
    pub roll: RateAxis,
    pub pitch: RateAxis,
    /// Not needed by the margins (the tilt loop); kept when the flight identified it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw: Option<RateAxis>,
}

/// One axis of [`Px4RateLoop`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateAxis {
    /// Dead time, setpoint sent to rate measured [s].
    pub delay_s: f64,
    /// First-order time constant [s].
    pub tau_s: f64,
}

impl Px4RateLoop {
    /// The tilt axes' loop for a model that flies x and y as one: the longer dead time and
    /// the longer lag of roll and pitch (each the worse of the two).
    pub fn tilt(&self) -> RateAxis {
        RateAxis {
            delay_s: self.roll.delay_s.max(self.pitch.delay_s),
            tau_s: self.roll.tau_s.max(self.pitch.tau_s),
        }
    }

    fn validate(&self, section: &str) -> Result<(), FieldError> {
        let axes = [
            ("roll", Some(self.roll)),
            ("pitch", Some(self.pitch)),
            ("yaw", self.yaw),
        ];
        for (name, a) in axes.into_iter().filter_map(|(n, a)| a.map(|a| (n, a))) {
            a.validate(&format!("{section}.{name}"))?;
        }
        Ok(())
    }
}

impl RateAxis {
    /// Dead time in [0, 0.5] s, time constant in (0, 2] s; errors name `field.delay_s` or
    /// `field.tau_s`.
    pub fn validate(&self, field: &str) -> Result<(), FieldError> {
        crate::validate::in_range(&format!("{field}.delay_s"), self.delay_s, 0.0, 0.5)?;
        positive_up_to(&format!("{field}.tau_s"), self.tau_s, 2.0).map(|_| ())
    }
}

impl Vehicle {
    /// Parse and validate a vehicle TOML document.
    pub fn from_toml_str(text: &str) -> Result<Self, VehicleError> {
        let v: Vehicle = toml::from_str(text).map_err(|e| VehicleError::Parse(e.to_string()))?;
        v.validate().map_err(VehicleError::Field)?;
        Ok(v)
    }

    /// Check every field is finite and physically meaningful.
    pub fn validate(&self) -> Result<(), FieldError> {
        positive_up_to("mass_kg", self.mass_kg, 1000.0)?;
        for (i, j) in self.inertia_kg_m2.iter().enumerate() {
            positive_up_to(&format!("inertia_kg_m2[{i}]"), *j, 1000.0)?;
        }
        positive_up_to("arm_m", self.arm_m, 10.0)?;
        positive_up_to("thrust_coefficient", self.thrust_coefficient, 1.0)?;
        positive_up_to("moment_constant_m", self.moment_constant_m, 1.0)?;
        positive_up_to("rotor_speed_max_rad_s", self.rotor_speed_max_rad_s, 1.0e5)?;
        positive_up_to(
            "motor_time_constant_up_s",
            self.motor_time_constant_up_s,
            10.0,
        )?;
        positive_up_to(
            "motor_time_constant_down_s",
            self.motor_time_constant_down_s,
            10.0,
        )?;
        crate::validate::in_range(
            "rotor_drag_coefficient",
            self.rotor_drag_coefficient,
            0.0,
            1.0,
        )?;
        if let Some(r) = &self.px4_rate_loop {
            r.validate("px4_rate_loop")?;
        }
        if let Some(r) = &self.px4_sitl_rate_loop {
            r.validate("px4_sitl_rate_loop")?;
        }
        if self.max_thrust_n() <= self.mass_kg * G {
            return Err(FieldError::new(
                "rotor_speed_max_rad_s",
                format!(
                    "the vehicle cannot hover: maximum thrust {:.2} N is below its weight {:.2} N",
                    self.max_thrust_n(),
                    self.mass_kg * G
                ),
            ));
        }
        Ok(())
    }

    /// Maximum thrust of one rotor [N].
    pub fn max_rotor_thrust_n(&self) -> f64 {
        self.thrust_coefficient * self.rotor_speed_max_rad_s.powi(2)
    }

    /// Maximum collective thrust [N].
    pub fn max_thrust_n(&self) -> f64 {
        4.0 * self.max_rotor_thrust_n()
    }

    /// Hover thrust m g [N].
    pub fn hover_thrust_n(&self) -> f64 {
        self.mass_kg * G
    }
}

/// Why a vehicle document could not be used.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    /// Not TOML, an unknown key, or a wrong type.
    #[error("{0}")]
    Parse(String),
    /// A field with an impossible value.
    #[error("{0}")]
    Field(FieldError),
}

#[cfg(test)]
mod tests {
    use super::*;

    const IRIS: &str = include_str!("../../configs/vehicles/iris.toml");

    #[test]
    fn iris_loads() {
        let v = Vehicle::from_toml_str(IRIS).unwrap();
        assert_eq!(v.name, "iris");
        assert!(v.max_thrust_n() > 1.5 * v.hover_thrust_n());
    }

    #[test]
    fn an_identified_rate_loop_loads_and_a_bad_one_is_refused_naming_it() {
        let sih = Vehicle::from_toml_str(include_str!("../../configs/vehicles/px4-sih-quadx.toml"))
            .unwrap();
        let r = sih.px4_rate_loop.expect("SIH's identified loop");
        assert_eq!(r.tilt().delay_s, 0.035);
        assert_eq!(r.tilt().tau_s, 0.0623);
        let with = |section: &str| Vehicle::from_toml_str(&format!("{IRIS}\n{section}\n"));
        let ok = with("[px4_rate_loop]\nroll = { delay_s = 0.02, tau_s = 0.03 }\npitch = { delay_s = 0.02, tau_s = 0.03 }");
        assert!(ok.unwrap().px4_rate_loop.unwrap().yaw.is_none());
        for (section, field) in [
            ("roll = { delay_s = -0.01, tau_s = 0.03 }\npitch = { delay_s = 0.02, tau_s = 0.03 }", "px4_rate_loop.roll.delay_s"),
            ("roll = { delay_s = 0.01, tau_s = 0.03 }\npitch = { delay_s = 0.02, tau_s = nan }", "px4_rate_loop.pitch.tau_s"),
            ("roll = { delay_s = 0.01, tau_s = 0.03 }\npitch = { delay_s = 0.02, tau_s = 0.03 }\nyaw = { delay_s = 0.9, tau_s = 0.3 }", "px4_rate_loop.yaw.delay_s"),
        ] {
            let e = with(&format!("[px4_rate_loop]\n{section}")).unwrap_err();
            assert!(e.to_string().contains(field), "{e}");
        }
        let e = with("[px4_rate_loop]\nroll = { delay_s = 0.01, tau_s = 0.03 }").unwrap_err();
        assert!(e.to_string().contains("pitch"), "{e}");
    }

    #[test]
    fn refuses_unknown_key_and_nan() {
        let e = Vehicle::from_toml_str(&format!("{IRIS}\nwingspan = 3\n")).unwrap_err();
        assert!(e.to_string().contains("wingspan"), "{e}");
        let bad = IRIS.replace("mass_kg = 1.535", "mass_kg = nan");
        let e = Vehicle::from_toml_str(&bad).unwrap_err();
        assert!(e.to_string().contains("mass_kg"), "{e}");
    }
}
