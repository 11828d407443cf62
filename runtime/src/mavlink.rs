//! `[mavlink]` of a deployment: the MAVLink bridge's link to PX4 — its address, ids, rates,
//! what PX4 is asked at the end and on a failsafe — read and checked field by field.

use std::path::Path;

use serde::Deserialize;

use flight::config::{self, ConfigError};
use flight::scenario::Scenario;

#[derive(Debug, Clone, Default, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct MavlinkFile {
    /// How the bridge reaches PX4: `udpin:HOST:PORT` (listen; PX4 SITL sends to 14540),
    /// `udpout:HOST:PORT`, `tcpin:HOST:PORT`, `tcpout:HOST:PORT` or
    /// `serial:/dev/ttyACM0:921600` (8N1, no flow control).
    connection: String,
    /// The bridge's own MAVLink system id, 1-255 (default 1).
    #[serde(default)]
    system_id: Option<i64>,
    /// The bridge's component id, 1-255 (default 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    #[serde(default)]
    component_id: Option<i64>,
    /// PX4's system id, 1-255 (default: the first autopilot heard).
    #[serde(default)]
    target_system: Option<i64>,
    /// SET_ATTITUDE_TARGET rate [Hz], 50 up to the attitude rate (default: the attitude rate).
    #[serde(default)]
    setpoint_hz: Option<f64>,
    /// The rate asked of PX4's estimate [Hz], 10 up to the attitude rate (default: the attitude
    /// rate).
    #[serde(default)]
    estimate_hz: Option<f64>,
    /// Which of PX4's estimate messages the bridge asks for: `odometry` (default) or
    /// `local-position` (LOCAL_POSITION_NED + ATTITUDE_QUATERNION).
    #[serde(default)]
    estimate: Option<EstimateSource>,
    /// The normalised thrust that holds hover, PX4's MPC_THR_HOVER convention, 0.05-0.95
    /// (default 0.5).
    #[serde(default)]
    hover_thrust: Option<f64>,
    /// Estimate the hover thrust in flight from HIGHRES_IMU, starting from `hover_thrust`
    /// (default false).
    #[serde(default)]
    estimate_hover_thrust: Option<bool>,
    /// PX4's thrust curve. Absent (default): PX4's normalised thrust is proportional to thrust
    /// (PX4 linearises it with THR_MDL_FAC; SIH's is linear). A number s in [0, 0.9]: each
    /// rotor's speed is linear in the output from s of its maximum at output 0 and thrust goes
    /// as speed², so thrust ∝ (r + u)² with r = s/(1 − s) (THR_MDL_FAC = 0 on such rotors:
    /// PX4 SITL on quadstack's plant, Gazebo's Iris).
    #[serde(default)]
    thrust_curve_idle_speed: Option<f64>,
    /// No frame from PX4 for this long and the link is lost [s], 0.05-0.5 (default 0.5).
    #[serde(default)]
    link_timeout_s: Option<f64>,
    /// An estimate older than this is stale, not passed on [s], 0.01-1 (default 0.1).
    #[serde(default)]
    estimate_timeout_s: Option<f64>,
    /// Ask PX4 for offboard once the setpoint stream has run 1 s (default false).
    #[serde(default)]
    offboard: Option<bool>,
    /// Then arm (default false; refused on a serial link: a real flight controller is armed by
    /// its pilot).
    #[serde(default)]
    arm: Option<bool>,
    /// What PX4 is asked when the flight's duration is over: `land` (default), `hold` or
    /// `nothing`.
    #[serde(default)]
    at_end: Option<AtEnd>,
    /// What PX4 is handed when the chain cannot fly: `land` (default, AUTO.LAND), `loiter`
    /// (AUTO.LOITER) or `stop-stream` (PX4's offboard-loss failsafe acts).
    #[serde(default)]
    on_failsafe: Option<OnFailsafe>,
    /// A MAVLink 2 signing key file (32 bytes, raw or as 64 hex digits): sign every frame,
    /// accept only frames signed with it. A secret: it must exist when `up` starts.
    #[serde(default)]
    signing_key: Option<String>,
    /// The signing link id, 0-255 (default 0).
    #[serde(default)]
    signing_link_id: Option<i64>,
    /// Give the laws the acceleration from HIGHRES_IMU instead of none (default false: on PX4
    /// SIH it doubles the rate chatter, docs/px4-offboard.md).
    #[serde(default)]
    imu_acceleration: Option<bool>,
    /// What the laws send PX4: `rates` (default: body rates and thrust, quadstack's inner loop
    /// closes the attitude, PX4's rate loop executes it) or `attitude` (the law's thrust axis
    /// and heading as an attitude with the thrust: PX4's attitude loop closes the inner loop).
    #[serde(default)]
    interface: Option<Px4Interface>,
    /// An identification manoeuvre [rad/s]: a random binary sequence of this amplitude added
    /// to the roll and pitch rate setpoints in the air (each held 10-80 ms), for a recording
    /// `quadstack px4 identify` reads; (0, 1], rates interface only, never in a failsafe
    /// (default none).
    #[serde(default)]
    excite_rad_s: Option<f64>,
}

/// What the laws send PX4 in SET_ATTITUDE_TARGET (`[mavlink] interface`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Px4Interface {
    /// Body rates FRD and the normalised thrust (type_mask ATTITUDE_IGNORE).
    #[default]
    Rates,
    /// The attitude whose body z is the law's thrust axis and whose heading is its yaw, and
    /// the thrust (the body rates ignored): PX4's attitude and rate loops close the inner loop.
    Attitude,
}

/// Where the MAVLink bridge reaches PX4 (`[mavlink] connection`), in the connection-string
/// form of MAVSDK and rust-mavlink.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MavlinkAddress {
    /// `udpin:HOST:PORT`: listen; answer whoever sent last (PX4 SITL sends to 14540).
    UdpIn(std::net::SocketAddr),
    /// `udpout:HOST:PORT`: send to PX4 there.
    UdpOut(std::net::SocketAddr),
    /// `tcpin:HOST:PORT`: listen, serve one PX4 at a time.
    TcpIn(std::net::SocketAddr),
    /// `tcpout:HOST:PORT`: connect (and reconnect) to PX4.
    TcpOut(std::net::SocketAddr),
    /// `serial:/dev/ttyACM0:921600`: a serial port at a baud rate (8N1, no flow control).
    Serial { path: std::path::PathBuf, baud: u32 },
}

/// What is wrong with a MAVLink connection string (each message quotes it).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AddressError {
    #[error("`{0}`: expected SCHEME:ADDRESS with SCHEME udpin, udpout, tcpin, tcpout or serial")]
    NoScheme(String),
    #[error("`{given}`: `{address}` is not HOST:PORT ({why})")]
    NotHostPort {
        given: String,
        address: String,
        why: String,
    },
    #[error("`{given}`: `{address}` resolves to no address")]
    NoAddress { given: String, address: String },
    #[error("`{0}`: expected serial:PATH:BAUD, e.g. serial:/dev/ttyACM0:921600")]
    NotSerial(String),
    #[error("`{given}`: baud rate `{baud}` is not a number")]
    BaudNotANumber { given: String, baud: String },
    #[error("`{0}`: expected serial:PATH:BAUD with a baud rate in [1200, 4000000]")]
    BaudOutOfRange(String),
    #[error("`{given}`: unknown scheme `{scheme}` (udpin, udpout, tcpin, tcpout, serial)")]
    UnknownScheme { given: String, scheme: String },
}

impl MavlinkAddress {
    /// Parse a connection string; the error says what is wrong with it.
    pub fn parse(s: &str) -> Result<Self, AddressError> {
        let given = || s.to_string();
        let (scheme, rest) = s
            .split_once(':')
            .ok_or_else(|| AddressError::NoScheme(given()))?;
        let sock = || -> Result<std::net::SocketAddr, AddressError> {
            use std::net::ToSocketAddrs;
            rest.to_socket_addrs()
                .map_err(|e| AddressError::NotHostPort {
                    given: given(),
                    address: rest.to_string(),
                    why: e.to_string(),
                })?
                .next()
                .ok_or_else(|| AddressError::NoAddress {
                    given: given(),
                    address: rest.to_string(),
                })
        };
        Ok(match scheme {
            "udpin" => Self::UdpIn(sock()?),
            "udpout" | "udp" => Self::UdpOut(sock()?),
            "tcpin" => Self::TcpIn(sock()?),
            "tcpout" | "tcp" => Self::TcpOut(sock()?),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| AddressError::NotSerial(given()))?;
                let baud: u32 = baud.parse().map_err(|_| AddressError::BaudNotANumber {
                    given: given(),
                    baud: baud.to_string(),
                })?;
                if !(1200..=4_000_000).contains(&baud) || path.is_empty() {
                    return Err(AddressError::BaudOutOfRange(given()));
                }
                Self::Serial {
                    path: path.into(),
                    baud,
                }
            }
            other => {
                return Err(AddressError::UnknownScheme {
                    given: given(),
                    scheme: other.to_string(),
                })
            }
        })
    }
}

/// Which of PX4's estimate messages the bridge asks for.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum EstimateSource {
    /// ODOMETRY: position, velocity, attitude and rates in one message.
    #[default]
    Odometry,
    /// LOCAL_POSITION_NED + ATTITUDE_QUATERNION (older PX4, or a thinner link).
    LocalPosition,
}

/// What the bridge asks PX4 to do when the flight's duration is over.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum AtEnd {
    /// MAV_CMD_NAV_LAND: PX4 lands where it is.
    #[default]
    Land,
    /// PX4's hold (AUTO.LOITER).
    Hold,
    /// Nothing: the setpoint stream stops and PX4's offboard-loss failsafe acts.
    Nothing,
}

/// What the bridge hands PX4 when the companion computer's chain cannot fly it (the state
/// lost or stuck, a process of the chain dead, a latched limit breach, a motors-off while
/// PX4 says it is airborne): the setpoint stream stops in every case, and PX4 is asked into
/// a mode of its own, which flies on PX4's estimator and failsafes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum OnFailsafe {
    /// AUTO.LOITER: PX4 holds where it is, for the pilot or the operator to take over.
    Loiter,
    /// AUTO.LAND (the default): PX4 lands where it is. A companion computer that has lost its
    /// picture of the vehicle cannot know that anyone is there to take over; landing under
    /// PX4's own estimator is what needs nobody.
    #[default]
    Land,
    /// Only stop the stream: PX4's offboard-loss failsafe acts after COM_OF_LOSS_T, as
    /// COM_OBL_RC_ACT says.
    StopStream,
}

impl OnFailsafe {
    pub fn name(self) -> &'static str {
        match self {
            OnFailsafe::Loiter => "loiter",
            OnFailsafe::Land => "land",
            OnFailsafe::StopStream => "stop-stream",
        }
    }
}

/// `[mavlink]`: the MAVLink bridge's link to PX4 (deployments with `mavlink_bridge`).
#[derive(Debug, Clone, PartialEq)]
pub struct Mavlink {
    pub connection: MavlinkAddress,
    /// The bridge's own ids: an onboard controller (default system 1, component 191,
    /// MAV_COMP_ID_ONBOARD_COMPUTER).
    pub system_id: u8,
    pub component_id: u8,
    /// PX4's system id; `None`: the first autopilot heard.
    pub target_system: Option<u8>,
    /// SET_ATTITUDE_TARGET rate [Hz], in [50, attitude_hz] (default: the attitude rate).
    pub setpoint_hz: f64,
    /// The rate asked of PX4's estimate [Hz] (default: the attitude rate).
    pub estimate_hz: f64,
    pub estimate: EstimateSource,
    /// The normalised thrust that holds hover (PX4's MPC_THR_HOVER convention).
    pub hover_thrust: f64,
    /// Estimate it in flight from HIGHRES_IMU, starting from `hover_thrust`.
    pub estimate_hover_thrust: bool,
    /// PX4's thrust curve: `None` linear; `Some(s)`: the rotors' speed at output 0 as a share
    /// of their maximum, thrust ∝ (r + u)², r = s/(1 − s).
    pub thrust_curve_idle_speed: Option<f64>,
    /// No frame from PX4 for this long: the link is lost [s].
    pub link_timeout_s: f64,
    /// An estimate older than this is stale: not passed on [s].
    pub estimate_timeout_s: f64,
    /// Ask for offboard once the setpoint stream has run 1 s, then arm (if `arm`).
    pub auto_offboard: bool,
    pub auto_arm: bool,
    pub at_end: AtEnd,
    /// What PX4 is handed when the chain cannot fly ([`OnFailsafe`]).
    pub on_failsafe: OnFailsafe,
    /// A MAVLink 2 signing key file (32 bytes, raw or as 64 hex digits): sign every frame,
    /// accept only frames signed with it.
    pub signing_key: Option<std::path::PathBuf>,
    pub signing_link_id: u8,
    /// Give the laws the acceleration from HIGHRES_IMU (R f + g e3) instead of none. Off by
    /// default: on PX4 SITL (SIH) it closes a loop tilt → lateral acceleration → the laws'
    /// ṙ3d feed-forward → rates through PX4's rate loop (~90 ms lag there) and doubles the
    /// rate chatter (docs/px4-offboard.md).
    pub imu_acceleration: bool,
    /// What the laws send PX4 ([`Px4Interface`]).
    pub interface: Px4Interface,
    /// The identification manoeuvre's amplitude on roll and pitch rates [rad/s]
    /// ([`flight::identify::Excitation`], added by attitude_control in the air).
    pub excite_rad_s: Option<f64>,
}

pub(crate) fn mavlink_of(
    m: &MavlinkFile,
    scenario: &Scenario,
    path: &Path,
    field: &dyn Fn(&str, String) -> ConfigError,
) -> Result<Mavlink, ConfigError> {
    let connection = MavlinkAddress::parse(&m.connection)
        .map_err(|e| field("mavlink.connection", e.to_string()))?;
    let id = |f: &str, v: Option<i64>, default: u8, lo: i64| -> Result<u8, ConfigError> {
        match v {
            None => Ok(default),
            Some(v) if (lo..=255).contains(&v) => Ok(v as u8),
            Some(v) => Err(field(
                &format!("mavlink.{f}"),
                format!("must be in [{lo}, 255], got {v}"),
            )),
        }
    };
    let system_id = id("system_id", m.system_id, 1, 1)?;
    let component_id = id("component_id", m.component_id, 191, 1)?;
    let target_system = match m.target_system {
        None => None,
        Some(v) => Some(id("target_system", Some(v), 1, 1)?),
    };
    let att_hz = scenario.rates.attitude_hz as f64;
    let rate = |f: &str, v: Option<f64>, lo: f64, hi: f64| -> Result<f64, ConfigError> {
        let v = v.unwrap_or(att_hz);
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(field(
                &format!("mavlink.{f}"),
                format!("must be in [{lo}, {hi}] Hz (at most the attitude rate), got {v}"),
            ))
        }
    };
    let setpoint_hz = rate("setpoint_hz", m.setpoint_hz, 50.0, att_hz)?;
    let estimate_hz = rate("estimate_hz", m.estimate_hz, 10.0, att_hz)?;
    let hover_thrust = m.hover_thrust.unwrap_or(0.5);
    if !(hover_thrust.is_finite() && (0.05..=0.95).contains(&hover_thrust)) {
        return Err(field(
            "mavlink.hover_thrust",
            format!("must be in [0.05, 0.95] (PX4's MPC_THR_HOVER), got {hover_thrust}"),
        ));
    }
    if let Some(s) = m.thrust_curve_idle_speed {
        if !(s.is_finite() && (0.0..=0.9).contains(&s)) {
            return Err(field(
                "mavlink.thrust_curve_idle_speed",
                format!("must be in [0, 0.9] (the rotors' speed at output 0 over their maximum), got {s}"),
            ));
        }
    }
    let secs = |f: &str, v: Option<f64>, d: f64, lo: f64, hi: f64| -> Result<f64, ConfigError> {
        let v = v.unwrap_or(d);
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(field(
                &format!("mavlink.{f}"),
                format!("must be in [{lo}, {hi}] s, got {v}"),
            ))
        }
    };
    let link_timeout_s = secs("link_timeout_s", m.link_timeout_s, 0.5, 0.05, 0.5)?;
    let estimate_timeout_s = secs("estimate_timeout_s", m.estimate_timeout_s, 0.1, 0.01, 1.0)?;
    // A secret of the machine that flies: checked before anything starts
    // (`Deployment::missing_secrets`), not at load.
    let signing_key = m.signing_key.as_ref().map(|p| config::relative_to(path, p));
    let signing_link_id = id("signing_link_id", m.signing_link_id, 0, 0)?;
    if m.arm == Some(true) && matches!(connection, MavlinkAddress::Serial { .. }) {
        return Err(field(
            "mavlink.arm",
            "true is refused on a serial link: that is a real flight controller, and arming \
             it is the pilot's act (RC, QGroundControl, or `gcs arm`), never a companion \
             computer's by itself"
                .into(),
        ));
    }
    let excite_rad_s = m.excite_rad_s;
    if let Some(a) = excite_rad_s {
        if !(a.is_finite() && a > 0.0 && a <= 1.0) {
            return Err(field(
                "mavlink.excite_rad_s",
                format!("must be in (0, 1] rad/s, got {a}"),
            ));
        }
        if m.interface == Some(Px4Interface::Attitude) {
            return Err(field(
                "mavlink.excite_rad_s",
                "excites the rate setpoints, and the attitude interface sends none: identify on the rates interface".to_string(),
            ));
        }
    }
    Ok(Mavlink {
        connection,
        system_id,
        component_id,
        target_system,
        setpoint_hz,
        estimate_hz,
        estimate: m.estimate.unwrap_or_default(),
        hover_thrust,
        estimate_hover_thrust: m.estimate_hover_thrust.unwrap_or(false),
        thrust_curve_idle_speed: m.thrust_curve_idle_speed,
        link_timeout_s,
        estimate_timeout_s,
        auto_offboard: m.offboard.unwrap_or(false),
        auto_arm: m.arm.unwrap_or(false),
        at_end: m.at_end.unwrap_or_default(),
        on_failsafe: m.on_failsafe.unwrap_or_default(),
        signing_key,
        signing_link_id,
        imu_acceleration: m.imu_acceleration.unwrap_or(false),
        interface: m.interface.unwrap_or_default(),
        excite_rad_s,
    })
}
