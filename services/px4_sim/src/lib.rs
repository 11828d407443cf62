//! `px4_sim`: the built-in plant as PX4's simulator (TCP 4560: HIL_SENSOR / HIL_GPS /
//! HIL_STATE_QUATERNION out, HIL_ACTUATOR_CONTROLS in, lockstep) — PX4's own controllers flown
//! and judged on the thesis's plant.
//!
//! - [`hil`]: the HIL messages of the plant's state and sensors, and the actuators PX4 sends;
//! - [`sim`]: the server (PX4 found, lockstep, optional offboard link, the judge) and its
//!   process `run` in a deployment;
//! - [`standalone`]: `px4_sim` on its own (`--scenario` or `--matrix`, no deployment).

pub mod hil;
pub mod sim;
pub mod standalone;
