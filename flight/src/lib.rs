//! `flight`: one flight, defined and judged, with no IPC and no clock.
//!
//! - [`scenario`]: the flight's definition (vehicle, law, gains, trajectory, disturbances,
//!   rates, model error) from TOML, validated with errors naming file and field;
//! - [`sim`]: the loop split into its plant side and its controller side with one
//!   [`sim::Schedule`], and the in-process lockstep runner built from them. The separate
//!   processes run the same sides, one per process, so a lockstep multi-process flight and
//!   an in-process one compute the same numbers;
//! - [`judge`]: a flight's metrics from what was flown (truth, reference, commands), the
//!   same for every plant side, and the typed [`judge::FlightOutcome`];
//! - [`changes`]: changes in flight (gains, law, trajectory), scripted or live;
//! - [`faults`]: faults injected at given times (`[[faults]]`), and [`failsafe`]: the
//!   failsafes as one state machine, with the checks that refuse implausible input;
//! - [`port`]: the gate at every input port (faults, then the check), the same in the
//!   processes and in-process;
//! - [`metrics`]: MAE, IAE, ST, AT, max, RMS, effort, chattering, online.

pub mod batch;
pub mod changes;
pub mod config;
pub mod failsafe;
pub mod faults;
pub mod fuzz;
pub mod identify;
pub mod judge;
pub mod margins;
pub mod metrics;
pub mod port;
pub mod rules;
pub mod scenario;
pub mod schedule;
pub mod sim;
