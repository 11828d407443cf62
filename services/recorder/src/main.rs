//! The `recorder` process of a quadstack deployment (`quadstack up --record FILE`): every
//! topic into an MCAP file; see `runtime::recorder`.

#[global_allocator]
static ALLOC: ipc::alloc::Counting = ipc::alloc::Counting;

fn main() {
    runtime::main(shared_types::Process::Recorder, recorder_process::run);
}
