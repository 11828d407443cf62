//! `zenoh_node PROCESS --deployment FILE --instance ID`: one quadstack process (hil_bridge,
//! estimator, position_control, attitude_control) with its control chain carried by Zenoh
//! ([`zenoh_transport::link::ZenohLink`]) instead of iceoryx2. `quadstack up` starts these for a
//! deployment with `transport = "zenoh"`; the loop code is the same `runtime` code the iceoryx2
//! binaries run.

use std::sync::Arc;

use shared_types::Process;

#[global_allocator]
static ALLOC: ipc::alloc::Counting = ipc::alloc::Counting;

fn main() {
    let mut argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let name = argv
        .get(1)
        .and_then(|a| a.to_str())
        .unwrap_or_default()
        .to_string();
    let (process, run): (Process, runtime::Loop) = match Process::from_name(&name) {
        Some(p @ Process::HilBridge) => (p, hil_bridge_process::run),
        Some(p @ Process::Estimator) => (p, estimator_process::run),
        Some(p @ Process::PositionControl) => (p, position_control_process::run),
        Some(p @ Process::AttitudeControl) => (p, attitude_control_process::run),
        Some(p @ Process::Recorder) => (p, recorder_process::run),
        _ => {
            eprintln!("usage: zenoh_node hil_bridge|estimator|position_control|attitude_control|recorder --deployment FILE --instance ID (got `{name}`)");
            std::process::exit(2);
        }
    };
    argv.remove(1);
    argv[0] = format!("zenoh_node {name}").into();
    runtime::main_with(
        process,
        argv,
        |d, args| {
            if d.transport != runtime::deployment::Transport::Zenoh {
                anyhow::bail!(
                    "zenoh_node carries transport `zenoh` only; the deployment says `{}`",
                    d.transport.name()
                );
            }
            Ok(Some(Arc::new(zenoh_transport::link::ZenohLink::from_env(
                &args.instance,
            )?)))
        },
        run,
    );
}
