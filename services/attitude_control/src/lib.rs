//! attitude_control
