//! `mavlink_bridge`: quadstack flies a real PX4 (or PX4 SITL). The process takes the built-in
//! plant's place in a deployment (`configs/deployments/px4-offboard.toml`): PX4 is the plant
//! and the estimator, quadstack's position law and inner loop compute body rates and thrust,
//! PX4's rate loop executes them — the thesis's own arrangement.
//!
//! - [`frame`]: MAVLink 1/2 framing with every dropped frame counted, signing;
//! - [`transport`]: UDP, TCP and serial links from connection strings;
//! - [`bridge`]: the logic (PX4 found, streams requested, offboard then arming, link loss,
//!   thrust normalisation, the flight's start and end), without I/O;
//! - [`node`]: the process around it (iceoryx2 topics, the judge);
//! - [`hil`] and [`sim`]: the other direction — the built-in plant as PX4's simulator
//!   (`px4_sim`: TCP 4560, HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION out,
//!   HIL_ACTUATOR_CONTROLS in, lockstep), PX4's own controllers judged on the thesis's plant.
//!
//! The `mavlink` crate (rust-mavlink 0.21, common dialect) gives the message types, their
//! payloads, CRC_EXTRA, the checksum and signing.

pub mod bridge;
pub mod frame;
pub mod hil;
pub mod node;
pub mod sim;
pub mod transport;

pub use mavlink;
