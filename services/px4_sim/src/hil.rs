//! The built-in plant as PX4's simulator, without I/O: the messages PX4's `simulator_mavlink`
//! reads (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION) made from the plant's true state and
//! the sensor model, and HIL_ACTUATOR_CONTROLS checked and mapped to rotor speeds.
//!
//! Frames: the plant's NED (origin at [`Home`]) and FRD body are PX4's, so the accelerometer
//! is the specific force R^T (p̈ − g e3) in FRD — z ≈ −g at rest — and the gyroscope the FRD
//! body rates. Geodetic positions use PX4's own azimuthal-equidistant projection about home
//! (`MapProjection::reproject`, radius 6 371 km), so PX4's local frame and the plant's agree
//! where PX4 takes its origin.

use mavlink::dialects::common::{
    HilSensorUpdatedFlags, MavMessage, MavModeFlag, HIL_ACTUATOR_CONTROLS_DATA, HIL_GPS_DATA,
    HIL_SENSOR_DATA, HIL_STATE_QUATERNION_DATA,
};
use nalgebra::{Vector3, Vector4};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use runtime::hil::{Hil, Home};

/// PX4's Earth radius for the local projection (CONSTANTS_RADIUS_OF_EARTH) [m].
pub const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// Every HIL_SENSOR field: accelerometer, gyroscope, magnetometer, absolute and differential
/// pressure, pressure altitude, temperature (bits 0-12). Each message carries fresh values of
/// all of them.
pub const ALL_FIELDS: u32 = 0x1FFF;

/// The standard atmosphere (ISA) at pressure altitude `h` [m]: pressure [Pa], temperature [°C].
pub fn isa(h_m: f64) -> (f64, f64) {
    let t = 288.15 - 0.0065 * h_m;
    (101_325.0 * (t / 288.15).powf(5.255_88), t - 273.15)
}

/// NED (about `home`) to latitude, longitude [deg] — PX4's `MapProjection::reproject`.
pub fn reproject(home: &Home, north_m: f64, east_m: f64) -> (f64, f64) {
    let lat0 = home.lat_deg.to_radians();
    let lon0 = home.lon_deg.to_radians();
    let x = north_m / EARTH_RADIUS_M;
    let y = east_m / EARTH_RADIUS_M;
    let c = (x * x + y * y).sqrt();
    if c == 0.0 {
        return (home.lat_deg, home.lon_deg);
    }
    let (sin_c, cos_c) = c.sin_cos();
    let (sin_lat0, cos_lat0) = lat0.sin_cos();
    let lat = (cos_c * sin_lat0 + x * sin_c * cos_lat0 / c).asin();
    let lon = lon0 + (y * sin_c).atan2(c * cos_lat0 * cos_c - x * sin_lat0 * sin_c);
    (lat.to_degrees(), lon.to_degrees())
}

/// Latitude, longitude [deg] to NED about `home` [m] — PX4's `MapProjection::project`, the
/// inverse of [`reproject`].
pub fn project(home: &Home, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
    let (lat0, lon0) = (home.lat_deg.to_radians(), home.lon_deg.to_radians());
    let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
    let cos_d = lat0.sin() * lat.sin() + lat0.cos() * lat.cos() * (lon - lon0).cos();
    let c = cos_d.clamp(-1.0, 1.0).acos();
    let k = if c > 0.0 { c / c.sin() } else { 1.0 };
    let x =
        k * (lat0.cos() * lat.sin() - lat0.sin() * lat.cos() * (lon - lon0).cos()) * EARTH_RADIUS_M;
    let y = k * lat.cos() * (lon - lon0).sin() * EARTH_RADIUS_M;
    (x, y)
}

/// What the simulator senses of the plant at one instant (true values; noise is added here).
#[derive(Debug, Clone, Copy)]
pub struct Truth {
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    pub q: nalgebra::UnitQuaternion<f64>,
    pub w: Vector3<f64>,
    /// IMU sample (specific force, FRD, with the sensor model's noise and bias) [m/s²].
    pub accel: Vector3<f64>,
    /// IMU sample (FRD body rates, noise and bias) [rad/s].
    pub gyro: Vector3<f64>,
    /// True specific force, FRD [m/s²] (ground truth's acceleration).
    pub specific_force: Vector3<f64>,
    /// Air-relative speed [m/s].
    pub airspeed: f64,
}

/// The sensors beyond the IMU (magnetometer, barometer, GPS), seeded.
pub struct Sensors {
    cfg: Hil,
    rng: Pcg64Mcg,
}

fn sat_i16(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}
fn sat_u16(x: f64) -> u16 {
    x.round().clamp(0.0, u16::MAX as f64 - 1.0) as u16
}

impl Sensors {
    pub fn new(cfg: &Hil, seed: u64) -> Self {
        Self {
            cfg: cfg.clone(),
            rng: Pcg64Mcg::seed_from_u64(seed ^ 0x4849_4c5f_5345_4e53),
        }
    }

    fn n(&mut self, sigma: f64) -> f64 {
        let z: f64 = StandardNormal.sample(&mut self.rng);
        sigma * z
    }

    /// HIL_SENSOR at `time_usec`.
    pub fn sensor(&mut self, time_usec: u64, x: &Truth) -> MavMessage {
        let field = Vector3::from(self.cfg.mag_field_gauss);
        let mag_sigma = self.cfg.mag_noise_gauss;
        let mag = x.q.inverse_transform_vector(&field)
            + Vector3::new(self.n(mag_sigma), self.n(mag_sigma), self.n(mag_sigma));
        let h = self.cfg.home.alt_m - x.p.z + self.n(self.cfg.baro_noise_m);
        let (pa, temp_c) = isa(h);
        MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
            time_usec,
            xacc: x.accel.x as f32,
            yacc: x.accel.y as f32,
            zacc: x.accel.z as f32,
            xgyro: x.gyro.x as f32,
            ygyro: x.gyro.y as f32,
            zgyro: x.gyro.z as f32,
            xmag: mag.x as f32,
            ymag: mag.y as f32,
            zmag: mag.z as f32,
            abs_pressure: (pa / 100.0) as f32,
            diff_pressure: 0.0,
            pressure_alt: h as f32,
            temperature: temp_c as f32,
            fields_updated: HilSensorUpdatedFlags::from_bits_truncate(ALL_FIELDS),
            id: 0,
        })
    }

    /// HIL_GPS at `time_usec`: a 3-D fix, 10 satellites.
    pub fn gps(&mut self, time_usec: u64, x: &Truth) -> MavMessage {
        let s = self.cfg.gps_noise_m;
        let p = x.p + Vector3::new(self.n(s), self.n(s), self.n(s));
        let sv = 0.1 * s;
        let v = x.v + Vector3::new(self.n(sv), self.n(sv), self.n(sv));
        let (lat, lon) = reproject(&self.cfg.home, p.x, p.y);
        let ground = v.xy().norm();
        let cog = if ground > 0.2 {
            (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).min(35_999.0) as u16
        } else {
            u16::MAX
        };
        MavMessage::HIL_GPS(HIL_GPS_DATA {
            time_usec,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((self.cfg.home.alt_m - p.z) * 1000.0).round() as i32,
            // PX4 reads eph/epv as centimetres of accuracy.
            eph: sat_u16((3.0 * s).max(0.3) * 100.0),
            epv: sat_u16((4.0 * s).max(0.4) * 100.0),
            vel: sat_u16(ground * 100.0),
            vn: sat_i16(v.x * 100.0),
            ve: sat_i16(v.y * 100.0),
            vd: sat_i16(v.z * 100.0),
            cog,
            fix_type: 3,
            satellites_visible: 10,
            id: 0,
            yaw: 0,
        })
    }

    /// HIL_STATE_QUATERNION (ground truth) at `time_usec`.
    pub fn state(&self, time_usec: u64, x: &Truth) -> MavMessage {
        let (lat, lon) = reproject(&self.cfg.home, x.p.x, x.p.y);
        let q = x.q.quaternion();
        let mg = x.specific_force / vehicle::G * 1000.0;
        MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
            time_usec,
            attitude_quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            rollspeed: x.w.x as f32,
            pitchspeed: x.w.y as f32,
            yawspeed: x.w.z as f32,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((self.cfg.home.alt_m - x.p.z) * 1000.0).round() as i32,
            vx: sat_i16(x.v.x * 100.0),
            vy: sat_i16(x.v.y * 100.0),
            vz: sat_i16(x.v.z * 100.0),
            ind_airspeed: sat_u16(x.airspeed * 100.0),
            true_airspeed: sat_u16(x.airspeed * 100.0),
            xacc: sat_i16(mg.x),
            yacc: sat_i16(mg.y),
            zacc: sat_i16(mg.z),
        })
    }
}

/// Why an actuator message is not flown.
#[derive(Debug, Clone, PartialEq)]
pub enum BadActuators {
    NonFinite { channel: usize },
    OutOfRange { channel: usize, value: f32 },
}

impl std::fmt::Display for BadActuators {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NonFinite { channel } => write!(
                f,
                "HIL_ACTUATOR_CONTROLS: control {channel} is not a number"
            ),
            Self::OutOfRange { channel, value } => write!(
                f,
                "HIL_ACTUATOR_CONTROLS: control {channel} = {value} is outside the motors' [0, 1]"
            ),
        }
    }
}

/// A checked actuator message: PX4's first four outputs (its quad-X motor order, the plant's)
/// and whether PX4 is armed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuators {
    pub time_usec: u64,
    pub controls: [f64; 4],
    pub armed: bool,
}

/// Controls within this of [0, 1] are rounding and taken as the bound; beyond, refused.
pub const CONTROL_TOLERANCE: f32 = 1e-3;

impl Actuators {
    /// Check HIL_ACTUATOR_CONTROLS: the four motor channels finite and in [0, 1] (a message
    /// with any of them NaN or out of range is refused whole — the plant never steps on it).
    pub fn check(m: &HIL_ACTUATOR_CONTROLS_DATA) -> Result<Self, BadActuators> {
        let mut controls = [0.0; 4];
        for (i, c) in m.controls[..4].iter().enumerate() {
            if !c.is_finite() {
                return Err(BadActuators::NonFinite { channel: i });
            }
            if *c < -CONTROL_TOLERANCE || *c > 1.0 + CONTROL_TOLERANCE {
                return Err(BadActuators::OutOfRange {
                    channel: i,
                    value: *c,
                });
            }
            controls[i] = f64::from(c.clamp(0.0, 1.0));
        }
        Ok(Self {
            time_usec: m.time_usec,
            controls,
            armed: m.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        })
    }

    /// Rotor speed commands as PX4's SITL models take them: Gazebo's Iris maps an armed
    /// motor output u to Ω = zero_position_armed + input_scaling · u = 100 + 1000 u rad/s
    /// (iris.sdf.jinja; velocity control, then its motor lag and the 1100 rad/s limit), so
    /// here Ω = Ω_idle + u (Ω_max − Ω_idle) — linear in u, with PX4's thrust curve
    /// (THR_MDL_FAC) left to account for T ∝ Ω². Disarmed, the rotors stop.
    pub fn rotor_commands(&self, omega_idle: f64, omega_max: f64) -> Vector4<f64> {
        if !self.armed {
            return Vector4::zeros();
        }
        Vector4::from(self.controls).map(|u| omega_idle + u * (omega_max - omega_idle))
    }
}

/// The motor output (PX4's normalised thrust, its mixer linear in it: THR_MDL_FAC 0) that
/// holds `v` in hover on this plant: each rotor's hover speed sqrt(m g / (4 c_T)) on the
/// output map [`Actuators::rotor_commands`] (ω = ω_idle + u (ω_max − ω_idle)). The Iris: 0.70.
pub fn hover_output(v: &vehicle::Vehicle, omega_idle: f64) -> f64 {
    let omega_hover = (v.mass_kg * vehicle::G / (4.0 * v.thrust_coefficient)).sqrt();
    ((omega_hover - omega_idle) / (v.rotor_speed_max_rad_s - omega_idle)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home() -> Home {
        runtime::hil::PX4_HOME
    }

    #[test]
    fn isa_at_sea_level_and_at_488_m() {
        let (p, t) = isa(0.0);
        assert!((p - 101_325.0).abs() < 1e-6 && (t - 15.0).abs() < 1e-9);
        // 488 m: 95 598 Pa in the standard atmosphere (500 m: 95 461 Pa), 11.8 °C.
        let (p, t) = isa(488.0);
        assert!((p - 95_598.0).abs() < 10.0, "{p}");
        assert!((t - 11.828).abs() < 0.01, "{t}");
    }

    #[test]
    fn reprojection_round_trips_with_the_local_projection() {
        // PX4's project(): lat/lon → NED about home, the inverse of reproject.
        let h = home();
        for (n, e) in [(0.0, 0.0), (10.0, -3.0), (-250.0, 400.0), (1e4, 2e3)] {
            let (lat, lon) = reproject(&h, n, e);
            let (x, y) = project(&h, lat, lon);
            assert!(
                (x - n).abs() < 1e-4 && (y - e).abs() < 1e-4,
                "{n} {e}: {x} {y}"
            );
        }
        // 1 m north is 1/111 195 of a degree of latitude.
        let (lat, _) = reproject(&h, 1.0, 0.0);
        assert!(((lat - h.lat_deg) * 111_194.9 - 1.0).abs() < 1e-4);
    }

    fn controls(c: [f32; 4], armed: bool) -> HIL_ACTUATOR_CONTROLS_DATA {
        let mut controls = [0.0f32; 16];
        controls[..4].copy_from_slice(&c);
        // Unused channels are often NaN or −1 from PX4: only the motors are read.
        controls[4] = f32::NAN;
        controls[5] = -1.0;
        HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: 4000,
            controls,
            mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                MavModeFlag::empty()
            },
            flags: Default::default(),
        }
    }

    #[test]
    fn actuators_are_checked_and_mapped() {
        // Gazebo's Iris: Ω = 100 + 1000 u.
        let a = Actuators::check(&controls([0.5, 0.25, 1.0, 0.0], true)).unwrap();
        assert_eq!(
            a.rotor_commands(100.0, 1100.0),
            Vector4::new(600.0, 350.0, 1100.0, 100.0)
        );
        let d = Actuators::check(&controls([0.5, 0.5, 0.5, 0.5], false)).unwrap();
        assert_eq!(d.rotor_commands(100.0, 1100.0), Vector4::zeros());
        assert_eq!(
            Actuators::check(&controls([0.5, f32::NAN, 0.5, 0.5], true)),
            Err(BadActuators::NonFinite { channel: 1 })
        );
        assert_eq!(
            Actuators::check(&controls([0.5, 0.5, 1.2, 0.5], true)),
            Err(BadActuators::OutOfRange {
                channel: 2,
                value: 1.2
            })
        );
        assert!(Actuators::check(&controls([-0.5, 0.5, 0.5, 0.5], true)).is_err());
        // Rounding at the bounds is the bound.
        let r = Actuators::check(&controls([1.0005, -0.0005, 0.5, 0.5], true)).unwrap();
        assert_eq!(r.controls[0], 1.0);
        assert_eq!(r.controls[1], 0.0);
    }

    #[test]
    fn sensors_at_rest_read_standing_still() {
        let cfg = Hil::new(
            &flight::scenario::Scenario::for_matrix(
                &vehicle::Vehicle::from_toml_str(include_str!(
                    "../../../configs/vehicles/iris.toml"
                ))
                .unwrap(),
                &position_control::gains::GainSet::defaults(),
                position_control::LawKind::Pid,
                "hover",
                flight::scenario::Condition::Calm,
            )
            .unwrap(),
        );
        let mut s = Sensors::new(&cfg, 1);
        let g = Vector3::new(0.0, 0.0, -vehicle::G);
        let x = Truth {
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            q: nalgebra::UnitQuaternion::identity(),
            w: Vector3::zeros(),
            accel: g,
            gyro: Vector3::zeros(),
            specific_force: g,
            airspeed: 0.0,
        };
        let MavMessage::HIL_SENSOR(m) = s.sensor(4000, &x) else {
            unreachable!()
        };
        assert!((m.zacc + 9.80665).abs() < 1e-5);
        assert_eq!(m.fields_updated.bits(), ALL_FIELDS);
        assert!((m.abs_pressure - 955.98).abs() < 0.2, "{}", m.abs_pressure);
        assert!((m.pressure_alt - 488.0).abs() < 0.2);
        assert!((m.xmag - 0.215).abs() < 0.01 && (m.zmag - 0.427).abs() < 0.01);
        let MavMessage::HIL_GPS(g) = s.gps(4000, &x) else {
            unreachable!()
        };
        assert_eq!(g.fix_type, 3);
        assert!((g.lat - 473_977_420).abs() < 10 && (g.lon - 85_455_940).abs() < 10);
        assert!((g.alt - 488_000).abs() < 200);
        assert_eq!(g.cog, u16::MAX);
    }
}
