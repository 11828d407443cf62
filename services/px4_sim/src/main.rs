//! `px4_sim`: the built-in plant as PX4's simulator. Started by `quadstack up` from a
//! deployment (`--deployment FILE --instance NAME`) on the bootstrap every process shares, or on
//! its own (`px4_sim::standalone`: `px4_sim --scenario FILE` or `--matrix TRAJECTORY:CONDITION`).

fn main() {
    if std::env::args().any(|a| a == "--deployment") {
        runtime::main(shared_types::Process::Px4Sim, px4_sim::sim::run);
        return;
    }
    if let Err(e) = px4_sim::standalone::main() {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}
