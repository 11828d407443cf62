//! `[hil]`: the built-in plant as PX4's simulator (the `px4_sim` process). PX4 — SITL, or a
//! board in HIL mode through a serial-to-TCP bridge — connects to it on TCP 4560 as to
//! Gazebo, gets HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION and sends HIL_ACTUATOR_CONTROLS;
//! optionally a second MAVLink link to PX4's offboard port flies the flight's trajectory as
//! position setpoints, so the judge scores PX4's own controllers on the thesis's plant.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use flight::config::{self, ConfigError};
use flight::scenario::Scenario;

use crate::mavlink::{AtEnd, EstimateSource, Mavlink, MavlinkAddress};

/// PX4's home in its SITL worlds (Zurich, Irchel park): the NED origin of the plant.
pub const PX4_HOME: Home = Home {
    lat_deg: 47.397_742,
    lon_deg: 8.545_594,
    alt_m: 488.0,
};

/// The geomagnetic field there (WMM, NED) [gauss]: 21.5 µT north, 0.8 µT east, 42.7 µT down.
pub const PX4_HOME_MAG_GAUSS: [f64; 3] = [0.215_23, 0.007_71, 0.427_41];

/// The NED origin as a geodetic point.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Home {
    /// Latitude [deg].
    pub lat_deg: f64,
    /// Longitude [deg].
    pub lon_deg: f64,
    /// Altitude above mean sea level [m].
    pub alt_m: f64,
}

/// PX4 SITL started by the simulator itself (`compare --px4`, or a deployment that names it).
#[derive(Debug, Clone, PartialEq)]
pub struct Px4Launch {
    /// PX4's `px4` binary (PX4-Autopilot/build/px4_sitl_default/bin/px4); its `etc` is found
    /// beside `bin`.
    pub binary: PathBuf,
    /// PX4_SYS_AUTOSTART: an airframe that waits for an external simulator on TCP 4560.
    pub airframe: u32,
}

/// The simulator's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Hil {
    /// Where PX4 connects (PX4 is the TCP client).
    pub listen: SocketAddr,
    /// HIL_SENSOR rate [Hz]: one lockstep step each; divides the plant rate.
    pub sensor_hz: f64,
    pub gps_hz: f64,
    /// HIL_STATE_QUATERNION (ground truth) rate [Hz].
    pub state_hz: f64,
    pub home: Home,
    /// The geomagnetic field at home, NED [gauss].
    pub mag_field_gauss: [f64; 3],
    /// GPS position noise, each axis [m]; velocity noise is a tenth of it per second.
    pub gps_noise_m: f64,
    /// Barometer noise [m of pressure altitude].
    pub baro_noise_m: f64,
    /// Magnetometer noise, each axis [gauss].
    pub mag_noise_gauss: f64,
    /// Rotor speed of an armed motor at output 0 [rad/s] (Gazebo's zero_position_armed: 100
    /// for its Iris); output 1 is the vehicle's Ω_max.
    pub rotor_idle_rad_s: f64,
    /// Lockstep (the deployment's mode): no actuator message for this long (wall clock)
    /// after one came — PX4 is gone or stuck — and the client is dropped [s].
    pub client_timeout_s: f64,
    /// How long to wait for PX4 to connect [s].
    pub connect_timeout_s: f64,
    /// The offboard link that flies the trajectory (position + velocity + acceleration
    /// setpoints); `None`: PX4 flies whatever it is told (a mission, a ground station) and no
    /// judge runs.
    pub offboard: Option<Mavlink>,
    pub px4: Option<Px4Launch>,
}

#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
/// `[hil]`: the plant as PX4's simulator (the `px4_sim` process).
pub(crate) struct HilFile {
    /// Where PX4 connects, `tcpin:HOST:PORT` (PX4 is the TCP client; default
    /// `tcpin:0.0.0.0:4560`, PX4's simulator port).
    #[serde(default)]
    listen: Option<String>,
    /// HIL_SENSOR rate [Hz]: one lockstep step each; divides the plant rate (default 250, Gazebo's, or the plant rate if lower).
    #[serde(default)]
    sensor_hz: Option<f64>,
    /// HIL_GPS rate [Hz], at most `sensor_hz` (default 10).
    #[serde(default)]
    gps_hz: Option<f64>,
    /// HIL_STATE_QUATERNION (ground truth) rate [Hz], at most `sensor_hz` (default 50).
    #[serde(default)]
    state_hz: Option<f64>,
    /// The NED origin as a geodetic point (default: PX4 SITL's home).
    #[serde(default)]
    home: Option<Home>,
    /// The geomagnetic field at home, NED [gauss], norm 0.1-1 (default: PX4 SITL home's).
    #[serde(default)]
    mag_field_gauss: Option<[f64; 3]>,
    /// GPS position noise, each axis [m], 0-10 (default 0.02); velocity noise is a tenth of it per second.
    #[serde(default)]
    gps_noise_m: Option<f64>,
    /// Barometer noise [m of pressure altitude], 0-10 (default 0.02).
    #[serde(default)]
    baro_noise_m: Option<f64>,
    /// Magnetometer noise, each axis [gauss], 0-0.1 (default 0.001).
    #[serde(default)]
    mag_noise_gauss: Option<f64>,
    /// Rotor speed of an armed motor at output 0 [rad/s], up to half the vehicle's Ω_max
    /// (default 100, Gazebo's zero_position_armed).
    #[serde(default)]
    rotor_idle_rad_s: Option<f64>,
    /// Lockstep: no actuator message for this long (wall clock) after one came and PX4 is dropped [s], 0.1-600 (default 10).
    #[serde(default)]
    client_timeout_s: Option<f64>,
    /// How long to wait for PX4 to connect [s], 0.1-86400 (default 120).
    #[serde(default)]
    connect_timeout_s: Option<f64>,
    /// An offboard link that flies the trajectory (position, velocity and acceleration
    /// setpoints), as `[mavlink] connection`; none: PX4 flies whatever it is told and no judge
    /// runs.
    #[serde(default)]
    offboard: Option<String>,
    /// The offboard link's setpoint rate [Hz], 10 up to `sensor_hz` (default 50).
    #[serde(default)]
    setpoint_hz: Option<f64>,
    /// What the offboard link asks PX4 at the end: `land` (default), `hold` or `nothing`.
    #[serde(default)]
    at_end: Option<AtEnd>,
    /// PX4's `px4` binary to start (PX4-Autopilot/build/px4_sitl_default/bin/px4), relative to
    /// the deployment file; none: start PX4 yourself.
    #[serde(default)]
    px4: Option<String>,
    /// PX4_SYS_AUTOSTART for it: an airframe that waits for an external simulator (default
    /// 10016, none_iris).
    #[serde(default)]
    px4_airframe: Option<i64>,
}

/// Gazebo's armed idle rotor speed (its multirotor models' zero_position_armed) [rad/s].
pub const GAZEBO_ROTOR_IDLE_RAD_S: f64 = 100.0;

/// PX4's airframe for an external simulator: `none_iris` (10016), which waits on TCP 4560.
pub const PX4_HIL_AIRFRAME: u32 = 10016;

impl Hil {
    /// The defaults: PX4's simulator port, Gazebo's sensor rates, PX4's SITL home.
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            listen: SocketAddr::from(([0, 0, 0, 0], 4560)),
            sensor_hz: 250.0_f64.min(scenario.rates.plant_hz as f64),
            gps_hz: 10.0,
            state_hz: 50.0,
            home: PX4_HOME,
            mag_field_gauss: PX4_HOME_MAG_GAUSS,
            gps_noise_m: 0.02,
            baro_noise_m: 0.02,
            mag_noise_gauss: 0.001,
            rotor_idle_rad_s: GAZEBO_ROTOR_IDLE_RAD_S
                .min(0.5 * scenario.vehicle.rotor_speed_max_rad_s),
            client_timeout_s: 10.0,
            connect_timeout_s: 120.0,
            offboard: None,
            px4: None,
        }
    }

    /// The offboard link's settings on `connection` (PX4 SITL: `udpin:0.0.0.0:14540`): the
    /// MAVLink bridge's logic, position setpoints at `setpoint_hz`, offboard and arming asked
    /// for, PX4's local position read to map its frame onto the plant's.
    pub fn offboard_link(connection: MavlinkAddress, setpoint_hz: f64, at_end: AtEnd) -> Mavlink {
        Mavlink {
            connection,
            system_id: 1,
            component_id: 191,
            target_system: None,
            setpoint_hz,
            estimate_hz: 50.0,
            estimate: EstimateSource::LocalPosition,
            hover_thrust: 0.5,
            estimate_hover_thrust: false,
            thrust_curve_idle_speed: None,
            link_timeout_s: 0.5,
            estimate_timeout_s: 0.2,
            auto_offboard: true,
            auto_arm: true,
            at_end,
            on_failsafe: crate::mavlink::OnFailsafe::StopStream,
            signing_key: None,
            signing_link_id: 0,
            imu_acceleration: false,
            interface: Default::default(),
            excite_rad_s: None,
        }
    }

    /// Plant steps per HIL_SENSOR (one lockstep step).
    pub fn sensor_substeps(&self, plant_hz: u32) -> u64 {
        (plant_hz as f64 / self.sensor_hz).round() as u64
    }

    pub(crate) fn from_file(
        h: &HilFile,
        scenario: &Scenario,
        path: &Path,
        field: &dyn Fn(&str, String) -> ConfigError,
    ) -> Result<Self, ConfigError> {
        let mut c = Self::new(scenario);
        if let Some(l) = &h.listen {
            c.listen = match MavlinkAddress::parse(l).map_err(|e| field("hil.listen", e.to_string()))? {
                MavlinkAddress::TcpIn(a) => a,
                _ => {
                    return Err(field(
                        "hil.listen",
                        format!("`{l}`: PX4 connects to its simulator over TCP: use tcpin:HOST:PORT (PX4's is 4560)"),
                    ))
                }
            };
        }
        let plant_hz = scenario.rates.plant_hz as f64;
        let hz = |f: &str, v: Option<f64>, d: f64, hi: f64| -> Result<f64, ConfigError> {
            let v = v.unwrap_or(d);
            if v.is_finite() && v > 0.0 && v <= hi {
                Ok(v)
            } else {
                Err(field(
                    &format!("hil.{f}"),
                    format!("must be in (0, {hi}] Hz, got {v}"),
                ))
            }
        };
        c.sensor_hz = hz("sensor_hz", h.sensor_hz, c.sensor_hz, plant_hz)?;
        let n = plant_hz / c.sensor_hz;
        if (n - n.round()).abs() > 1e-9 {
            return Err(field(
                "hil.sensor_hz",
                format!(
                    "{} Hz does not divide the plant rate {plant_hz} Hz (one HIL_SENSOR every whole number of plant steps)",
                    c.sensor_hz
                ),
            ));
        }
        c.gps_hz = hz("gps_hz", h.gps_hz, c.gps_hz, c.sensor_hz)?;
        c.state_hz = hz("state_hz", h.state_hz, c.state_hz, c.sensor_hz)?;
        if let Some(home) = h.home {
            c.home = checked_home(home, field)?;
        }
        if let Some(m) = h.mag_field_gauss {
            let norm = m.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !(m.iter().all(|x| x.is_finite()) && (0.1..=1.0).contains(&norm)) {
                return Err(field(
                    "hil.mag_field_gauss",
                    format!("the Earth's field is 0.25-0.65 gauss: expected a finite NED vector of norm in [0.1, 1], got {m:?}"),
                ));
            }
            c.mag_field_gauss = m;
        }
        let range =
            |f: &str, v: Option<f64>, d: f64, lo: f64, hi: f64| -> Result<f64, ConfigError> {
                let v = v.unwrap_or(d);
                if v.is_finite() && v >= lo && v <= hi {
                    Ok(v)
                } else {
                    Err(field(
                        &format!("hil.{f}"),
                        format!("must be in [{lo}, {hi}], got {v}"),
                    ))
                }
            };
        c.gps_noise_m = range("gps_noise_m", h.gps_noise_m, c.gps_noise_m, 0.0, 10.0)?;
        c.baro_noise_m = range("baro_noise_m", h.baro_noise_m, c.baro_noise_m, 0.0, 10.0)?;
        c.mag_noise_gauss = range(
            "mag_noise_gauss",
            h.mag_noise_gauss,
            c.mag_noise_gauss,
            0.0,
            0.1,
        )?;
        let omega_max = scenario.vehicle.rotor_speed_max_rad_s;
        c.rotor_idle_rad_s = range(
            "rotor_idle_rad_s",
            h.rotor_idle_rad_s,
            c.rotor_idle_rad_s,
            0.0,
            0.5 * omega_max,
        )?;
        // Idle thrust must leave the vehicle on the ground.
        let idle_thrust = 4.0 * scenario.vehicle.thrust_coefficient * c.rotor_idle_rad_s.powi(2);
        if idle_thrust >= 0.5 * scenario.vehicle.mass_kg * vehicle::G {
            return Err(field(
                "hil.rotor_idle_rad_s",
                format!("at {} rad/s the idle rotors lift {idle_thrust:.1} N, half the vehicle's weight or more", c.rotor_idle_rad_s),
            ));
        }
        c.client_timeout_s = range(
            "client_timeout_s",
            h.client_timeout_s,
            c.client_timeout_s,
            0.1,
            600.0,
        )?;
        c.connect_timeout_s = range(
            "connect_timeout_s",
            h.connect_timeout_s,
            c.connect_timeout_s,
            0.1,
            86_400.0,
        )?;
        if let Some(o) = &h.offboard {
            let a = MavlinkAddress::parse(o).map_err(|e| field("hil.offboard", e.to_string()))?;
            let sp = range("setpoint_hz", h.setpoint_hz, 50.0, 10.0, c.sensor_hz)?;
            c.offboard = Some(Self::offboard_link(a, sp, h.at_end.unwrap_or_default()));
        } else if h.setpoint_hz.is_some() || h.at_end.is_some() {
            return Err(field(
                "hil.setpoint_hz",
                "setpoint_hz and at_end are the offboard link's: set `offboard` too".into(),
            ));
        }
        c.px4 = px4_launch(h, path, field)?;
        Ok(c)
    }
}

/// `[hil] home`: a place on the Earth.
fn checked_home(
    home: Home,
    field: &dyn Fn(&str, String) -> ConfigError,
) -> Result<Home, ConfigError> {
    if !(home.lat_deg.is_finite() && (-90.0..=90.0).contains(&home.lat_deg)) {
        return Err(field(
            "hil.home.lat_deg",
            format!("must be in [-90, 90], got {}", home.lat_deg),
        ));
    }
    if !(home.lon_deg.is_finite() && (-180.0..=180.0).contains(&home.lon_deg)) {
        return Err(field(
            "hil.home.lon_deg",
            format!("must be in [-180, 180], got {}", home.lon_deg),
        ));
    }
    if !(home.alt_m.is_finite() && (-500.0..=9000.0).contains(&home.alt_m)) {
        return Err(field(
            "hil.home.alt_m",
            format!("must be in [-500, 9000] m, got {}", home.alt_m),
        ));
    }
    Ok(home)
}

/// `[hil] px4` and `px4_airframe`: PX4 SITL to start, with its airframe.
fn px4_launch(
    h: &HilFile,
    path: &Path,
    field: &dyn Fn(&str, String) -> ConfigError,
) -> Result<Option<Px4Launch>, ConfigError> {
    if let Some(p) = &h.px4 {
        let binary = config::relative_to(path, p);
        if !binary.is_file() {
            return Err(field(
                "hil.px4",
                format!(
                    "{}: no such file (PX4-Autopilot/build/px4_sitl_default/bin/px4)",
                    binary.display()
                ),
            ));
        }
        let airframe = match h.px4_airframe {
            None => PX4_HIL_AIRFRAME,
            Some(a) if (1..=99_999).contains(&a) => a as u32,
            Some(a) => {
                return Err(field(
                    "hil.px4_airframe",
                    format!("must be a PX4 airframe number in [1, 99999], got {a}"),
                ))
            }
        };
        Ok(Some(Px4Launch { binary, airframe }))
    } else if h.px4_airframe.is_some() {
        Err(field(
            "hil.px4_airframe",
            "px4_airframe without `px4` (the binary to start)".into(),
        ))
    } else {
        Ok(None)
    }
}
