//! position_control
