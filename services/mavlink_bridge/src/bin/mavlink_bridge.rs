//! The MAVLink bridge process (started by `quadstack up` from the deployment's process list).

use anyhow::Context;
use clap::Parser;
use runtime::deployment::Deployment;
use shared_types::Process;

fn main() {
    runtime::init_logging("mavlink_bridge");
    // Stop with the supervisor, as every process of a deployment does.
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    let args = runtime::Args::parse();
    let r = ipc::install_signal_handlers().and_then(|_| {
        let d = Deployment::load(&args.deployment).context("loading the deployment")?;
        if let Some(s) = d.scheduling.get(Process::MavlinkBridge.name()) {
            runtime::sched::apply(Process::MavlinkBridge.name(), s)?;
        }
        if d.mode == runtime::deployment::Mode::Realtime {
            runtime::sched::tight_timers();
        }
        mavlink_bridge::node::run(&d, &args)
    });
    if let Err(e) = r {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}
