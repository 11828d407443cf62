//! The `attitude_control` binary on the one bootstrap (see `services/bootstrap_test.rs`).

#[path = "../../bootstrap_test.rs"]
mod bootstrap;

#[test]
fn a_deployment_that_cannot_be_loaded_is_refused_naming_it() {
    bootstrap::refuses_a_missing_deployment(env!("CARGO_BIN_EXE_attitude_control"));
}

#[test]
fn missing_arguments_are_refused_naming_them() {
    bootstrap::refuses_missing_arguments(env!("CARGO_BIN_EXE_attitude_control"));
}
