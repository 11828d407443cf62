//! The ground link process (started by `quadstack up` from the deployment's process list).

use clap::Parser;

fn main() {
    runtime::init_logging("ground_link");
    // Stop with the supervisor, as every process of a deployment does.
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    let args = runtime::Args::parse();
    let r = ipc::install_signal_handlers().and_then(|_| ground_link::start(args));
    if let Err(e) = r {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}
