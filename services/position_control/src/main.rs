//! The `position_control` process of a quadstack deployment (started by `quadstack up`); see the
//! library of this crate for what it subscribes to and publishes.

#[global_allocator]
static ALLOC: ipc::alloc::Counting = ipc::alloc::Counting;

fn main() {
    runtime::main(
        shared_types::Process::PositionControl,
        position_control_process::run,
    );
}
