//! `flight`: one flight, defined and judged, with no IPC and no clock.
//!
//! - [`scenario`]: the flight's definition (vehicle, law, gains, trajectory, disturbances,
//!   rates, model error) from TOML, validated with errors naming file and field;
//! - [`sim`]: the loop split into its plant side and its controller side with one
//!   [`sim::Schedule`], and the in-process lockstep runner built from them. The separate
//!   processes run the same sides, one per process, so a lockstep multi-process flight and
//!   an in-process one compute the same numbers;
//! - [`metrics`]: MAE, IAE, ST, AT, max, RMS, effort, chattering, online.

pub mod config;
pub mod deployment;
pub mod metrics;
pub mod scenario;
pub mod sim;
