//! The MAVLink bridge process (started by `quadstack up` from the deployment's process list),
//! on the bootstrap every process shares (`runtime::main`).

fn main() {
    runtime::main(
        shared_types::Process::MavlinkBridge,
        mavlink_bridge::node::run,
    );
}
