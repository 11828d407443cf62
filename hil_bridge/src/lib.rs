//! `hil_bridge` library: the plant.
//!
//! - [`plant`]: the thesis's rigid-body model, eqs. (1)-(15), in NED/FRD, with the quad-X
//!   mixer of eq. (3), rotor speed limits (thrust saturation), first-order motor lag, rotor
//!   drag against the air-relative velocity, the disturbance force h of eq. (10), a mass
//!   change at a given time, integrated by fixed-step RK4 with quaternion renormalisation.
//! - [`wind`]: mean wind plus Dryden turbulence (MIL-F-8785C low-altitude forms), seeded.
//!
//! Time is injected: `Plant::step(command, wind, dt)` never reads a clock, so a closed loop
//! runs as fast as the machine allows and replays exactly. The plant process (and later the
//! PX4 HIL simulator and the MAVLink bridge) are thin shells around this library.

pub mod batch;
pub mod lanes;
pub mod plant;
pub mod sensors;
pub mod wind;

pub use batch::{BatchError, PlantBatch};
pub use plant::{Command, Plant, PlantOptions, PlantState};
pub use sensors::{SensorConfig, SensorModel};
pub use wind::{Dryden, DrydenParams, Wind, WindConfig};
