//! `quadstack`: the user-facing CLI. Parses arguments and calls the library.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};

use quadstack::cli;

#[derive(Parser)]
#[command(
    name = "quadstack",
    version,
    about = "quadstack: multirotor position controllers, compared and flown"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the thesis's comparison matrix in-process and print thesis-style tables.
    Compare(CompareArgs),
    /// Fly one scenario from a TOML file.
    Sim(SimArgs),
    /// An HTML report (one file, figures inline) from a compare JSON or `--out` folder, or a
    /// recorded flight (MCAP).
    Report(ReportArgs),
    /// A recorded flight (MCAP) as a PX4 ULog file, for Flight Review and pyulog.
    Export(ExportArgs),
    /// Drive the bare plant open-loop from a CSV of thrust and torques.
    PlantReplay(ReplayArgs),
    /// Start every process of a deployment (iceoryx2), supervise them, print the flight's metrics.
    Up(UpArgs),
    /// List the running deployments, their nodes and health.
    Status(StatusArgs),
    /// Monte Carlo flights per law from a campaign file; the spread of every metric per law.
    Sweep(SweepArgs),
    /// Optimise a law's gains over a campaign's draws (Nelder-Mead), validated on held-out draws.
    Tune(TuneArgs),
    /// One shard of a `tune --shards` evaluation (what its runner starts): fly the request's
    /// draws of this shard with its gains, write their figures.
    #[command(hide = true)]
    TuneEval(TuneEvalArgs),
    /// Every law's closed-loop stability margins (`check`), and the model checked against
    /// flight (`sweep`).
    #[command(subcommand)]
    Gains(GainsCommand),
    /// PX4 tools: identify its rate loop from a recorded flight, derive the gains for it, fly
    /// the laws beside PX4's own on SIH.
    #[command(subcommand)]
    Px4(Px4Command),
    /// The configuration files' keys: check a file, print the key reference or a JSON Schema.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// The ground station over Zenoh: runs `gcs` of services/ground_link (built with
    /// `cargo build --release -p ground_link`), so this binary links no Zenoh.
    #[command(disable_help_flag = true)]
    Gcs {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Fly a campaign of faults (kill, stop, drop, corrupt, ...) against the process stack,
    /// one case each; print detection, recovery, deviation and outcome per case.
    Chaos(ChaosArgs),
    /// Benchmarks (timing; not tests).
    Bench(BenchArgs),
    /// A load for a chaos fault (started by the supervisor): `load cpu` spins until killed,
    /// `load memory MIB` holds and touches that much memory until killed; `load awake CPU`
    /// keeps a CPU from idling (a deployment's `keep_awake`).
    #[command(hide = true)]
    Load { what: String, mib: Option<u64> },
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Load each file as the commands do (a scenario, a deployment, a sweep or a chaos
    /// campaign, a vehicle) and say `ok` or what is wrong; exit non-zero if one is wrong.
    Check {
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Every key of the scenario and deployment files (type, default, the range the loader
    /// accepts, description) as Markdown: docs/reference/config.md.
    Reference,
    /// The JSON Schema of a file kind (`scenario` or `deployment`), for an editor.
    Schema { kind: String },
}

#[derive(Subcommand)]
enum Px4Command {
    /// Identify the rate loop that executes the inner loop's body rates (dead time and
    /// first-order lag per axis) from a flight recorded through the MAVLink bridge
    /// (`up --record FILE` on a PX4 deployment, or `px4_sim --law L --record FILE`), and print
    /// the vehicle file's `[px4_rate_loop]` section (`[px4_sitl_rate_loop]` for px4_sim's).
    Identify {
        /// The recording (MCAP).
        recording: PathBuf,
        /// A PX4 deployment: derive its inner loop's k3 and cross-term weight and each law's
        /// gains for the identified loop, checked by the rule book.
        #[arg(long)]
        deployment: Option<PathBuf>,
        /// Write the derived gains as a gains file (needs --deployment).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Derive the inner loop's k3 and cross-term weight and each law's gains for a PX4
    /// deployment's rate loop
    /// without a recording: the vehicle file's identified `[px4_rate_loop]`, or the
    /// deployment's `px4_rate_loop_bound` (the flight that identifies a vehicle not
    /// identified yet). Starts from the shipped gains; the deployment's own are not read.
    Derive {
        /// The PX4 deployment.
        #[arg(long)]
        deployment: PathBuf,
        /// Write the derived gains as a gains file.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Fly each law and PX4's own position controller on PX4 SITL's own simulator (SIH,
    /// airframe 10040) in real time, several runs per cell, each scored on PX4's estimate and
    /// on SIH's ground truth; print the cells' mean and spread and the targets against PX4's
    /// own row. One PX4 per flight; nothing else should run on the machine meanwhile.
    Campaign(Px4CampaignArgs),
}

#[derive(Args)]
struct Px4CampaignArgs {
    /// PX4 SITL's binary (default: $QUADSTACK_PX4).
    #[arg(long)]
    px4: Option<PathBuf>,
    /// The laws (comma-separated; default every law). Laws whose gains cannot keep the
    /// margins in SIH's rate loop are said and left out.
    #[arg(long, value_delimiter = ',')]
    laws: Option<Vec<String>>,
    /// The trajectories (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "hover,circular")]
    trajectories: Vec<String>,
    /// Runs per cell.
    #[arg(long, default_value_t = 5)]
    runs: u32,
    /// The judged part of each flight [s] (25 s: two laps of the circle).
    #[arg(long, default_value_t = 25.0)]
    duration_s: f64,
    /// SIH's quad (its [px4_rate_loop] is SIH's, the laws' gains are derived for it).
    #[arg(long, default_value = "configs/vehicles/px4-sih-quadx.toml")]
    vehicle: PathBuf,
    /// What the laws send PX4: rates (body rates and thrust) or attitude.
    #[arg(long, default_value = "rates")]
    interface: String,
    /// Keep every flight's log, outcome and PX4 working directory (with its ULog) here.
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Write every flight's outcomes as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Fly nothing: print the table and targets of a campaign's JSON (`--json`) again.
    #[arg(long, conflicts_with_all = ["px4", "laws", "json", "dir", "trajectories", "runs", "duration_s", "vehicle", "interface"])]
    from: Option<PathBuf>,
}

#[derive(Subcommand)]
enum GainsCommand {
    /// Print each law's gain and phase margins and rightmost poles in the loop of a vehicle or a
    /// deployment, and whether the rule book accepts its gains.
    Check(GainsCheckArgs),
    /// Raise each law's main gains step by step in the in-process flight (hover and circle,
    /// 20 s, m̂/m 0.9) until the flight is lost or leaves a 1 m bound; print the flown limit
    /// beside the model's and the rule book's.
    Sweep(GainsSweepArgs),
}

#[derive(Args)]
struct GainsCheckArgs {
    /// One law only (PD, PID, BS, IBS, SM, ABS, ISM, STSM, CASCADE); default every law.
    #[arg(long)]
    law: Option<String>,
    /// The vehicle (configs/vehicles/NAME.toml or a path; default iris).
    #[arg(long, conflicts_with = "deployment")]
    vehicle: Option<String>,
    /// A deployment: its vehicle, rates, attitude gains and gains.
    #[arg(long)]
    deployment: Option<PathBuf>,
    /// A gains file (one table per law, as `tune --out` writes) over the shipped gains.
    file: Option<PathBuf>,
    /// The gain margin to keep, both ways [1, 10].
    #[arg(long, default_value_t = flight::rules::MARGINS.gain)]
    gain_margin: f64,
    /// The phase margin to keep [deg, 0-90].
    #[arg(long, default_value_t = flight::rules::MARGINS.phase_deg)]
    phase_margin: f64,
}

#[derive(Args)]
struct GainsSweepArgs {
    /// The vehicles (default iris and x500).
    #[arg(long, value_delimiter = ',')]
    vehicles: Option<Vec<String>>,
    /// Write the rows as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct ChaosArgs {
    /// The campaign file (see configs/chaos/).
    #[arg(long)]
    campaign: PathBuf,
    /// Write one object per case as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Record every case and write the campaign's HTML report into this folder
    /// (cases/case-NN.mcap, chaos.json, report.html).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Fly the campaign's realtime_deployment instead of its (lockstep) deployment.
    #[arg(long)]
    realtime: bool,
    /// Directory holding the process binaries (default: next to quadstack).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Exit non-zero if any case ends `lost` or leaves shared-memory files.
    #[arg(long)]
    check: bool,
}

#[derive(Args)]
struct UpArgs {
    /// The deployment file (see configs/deployments/).
    #[arg(long)]
    deployment: PathBuf,
    /// Override the flight's duration [s].
    #[arg(long)]
    duration: Option<f64>,
    /// Write the flight's result (compare's run format) and a health object per process.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Instance name (default: the deployment's name); two instances never share a service.
    #[arg(long)]
    instance: Option<String>,
    /// Directory holding the process binaries (default: next to quadstack).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Keep these CPUs from idling while the stack runs (real time; added to the
    /// deployment's `keep_awake`), e.g. `--keep-awake 1` or `--keep-awake 0,1`.
    #[arg(long, value_delimiter = ',')]
    keep_awake: Vec<usize>,
    /// Record the flight to this MCAP file (every topic; the `recorder` process is added).
    #[arg(long)]
    record: Option<PathBuf>,
}

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
struct SweepArgs {
    #[command(subcommand)]
    merge: Option<SweepSub>,
    /// The campaign TOML file (see configs/campaigns/).
    #[arg(long)]
    campaign: Option<PathBuf>,
    /// Write the per-law summary as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the summary and the worst draws as scenario files (worst/*.toml) here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Fly only shard I of N (1-based, e.g. a Slurm array's task id) and write its state
    /// with --shard-out, for `quadstack sweep merge`.
    #[arg(long, requires = "shard_out")]
    shard: Option<String>,
    /// Where a shard's mergeable state goes (JSON), written whole or not at all (a temporary
    /// file renamed into place: a half-written shard never carries the name).
    #[arg(long)]
    shard_out: Option<PathBuf>,
    /// Load the campaign and print what it would fly (draws per law, flights, the digest its
    /// shards record); fly nothing. A campaign that does not load is refused naming the file
    /// and the field, as a flight would be.
    #[arg(long, conflicts_with_all = ["shard", "json", "out"])]
    check: bool,
}

#[derive(Args)]
struct TuneArgs {
    /// The law to tune (PD, PID, BS, IBS, SM, ABS, ISM, STSM, CASCADE).
    #[arg(long)]
    law: String,
    /// The campaign whose draws train and validate (see configs/campaigns/).
    #[arg(long)]
    campaign: PathBuf,
    /// Training draws (the campaign's draws 0..N of the law).
    #[arg(long, default_value_t = 24)]
    train: u64,
    /// Held-out validation draws (the next ones).
    #[arg(long, default_value_t = 48)]
    validate: u64,
    /// Nelder-Mead iterations at most.
    #[arg(long, default_value_t = 40)]
    iters: u64,
    /// Weight of the mean rate effort ∫‖ω_d‖dt/T [m per rad/s] in the objective.
    #[arg(long, default_value_t = 0.05)]
    effort_weight: f64,
    /// Weight of the chattering [m per rad/s] in the objective.
    #[arg(long, default_value_t = 0.1)]
    chatter_weight: f64,
    /// Write the tuned gains here, as a gains file a scenario's `gains_file` takes.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Fly each gain set's draws as N shards (draw i on shard i mod N), summed in draw order:
    /// the same result as without, on more cores.
    #[arg(long)]
    shards: Option<u64>,
    /// Who runs the shards: `local` (N processes here) or `slurm` (one `sbatch --wait` array
    /// per evaluation, of --slurm-script).
    #[arg(long, default_value = "local", requires = "shards")]
    runner: String,
    /// Where each evaluation's request and answers go (a folder every node sees, for Slurm);
    /// default: a new folder under the system's temporary directory.
    #[arg(long, requires = "shards")]
    workdir: Option<PathBuf>,
    /// The job script of the `slurm` runner.
    #[arg(
        long,
        default_value = "deploy/slurm/tune-eval.sbatch",
        requires = "shards"
    )]
    slurm_script: PathBuf,
    /// An option for each `sbatch` (repeat: --sbatch-option=--partition=short).
    #[arg(long, requires = "shards")]
    sbatch_option: Vec<String>,
}

#[derive(Args)]
struct TuneEvalArgs {
    /// The evaluation's request (JSON, written by `tune --shards`).
    #[arg(long)]
    request: PathBuf,
    /// This shard, I/N (1-based).
    #[arg(long)]
    shard: String,
    /// Where the answer goes (written whole or not at all).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Subcommand)]
enum SweepSub {
    /// Merge the shard files of one campaign into the table a single run gives.
    Merge {
        #[arg(long)]
        campaign: PathBuf,
        /// The shard files (every shard of the campaign exactly once).
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Print a sweep's table and write its outputs.
fn sweep_outputs(
    r: &quadstack::sweep::SweepReport,
    json: Option<&std::path::Path>,
    out: Option<&std::path::Path>,
) -> Result<()> {
    let text = quadstack::sweep::render(r);
    print!("{text}");
    let doc = serde_json::to_string_pretty(r)?;
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        std::fs::write(dir.join("sweep.json"), &doc)
            .with_context(|| format!("{}: cannot write", dir.display()))?;
        std::fs::write(dir.join("sweep.txt"), &text)
            .with_context(|| format!("{}: cannot write", dir.display()))?;
    }
    if let Some(p) = json {
        std::fs::write(p, doc).with_context(|| format!("{}: cannot write", p.display()))?;
    }
    Ok(())
}

#[derive(Args)]
struct StatusArgs {
    /// Only this instance.
    #[arg(long)]
    instance: Option<String>,
}

#[derive(Args)]
struct CompareArgs {
    /// Laws, comma-separated: PD,PID,BS,IBS,SM,ABS,ISM,STSM,CASCADE (default: all).
    #[arg(long, value_delimiter = ',')]
    laws: Option<Vec<String>>,
    /// Trajectories: hover,ascending,circular,circular-ascending (default: all).
    #[arg(long, value_delimiter = ',')]
    trajectories: Option<Vec<String>>,
    /// Conditions: calm,wind,mass-step (default: all; mass-step runs on hover).
    #[arg(long, value_delimiter = ',')]
    conditions: Option<Vec<String>>,
    /// Vehicle: iris, x500, thesis, or a path to a vehicle TOML file.
    #[arg(long, default_value = "iris")]
    vehicle: String,
    /// Write the runs as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write CSV time series, PNG figures and the report into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Record every run as an MCAP file (`<trajectory>_<condition>_<law>.mcap`) into this
    /// directory: every topic, for Foxglove or PlotJuggler.
    #[arg(long)]
    record: Option<PathBuf>,
    /// PX4 SITL's binary (PX4-Autopilot/build/px4_sitl_default/bin/px4; or QUADSTACK_PX4):
    /// adds a `PX4` row — PX4's own controllers flying the same plant, trajectories and wind
    /// (quadstack as PX4's simulator, lockstep) — and a `LAW via PX4` row per law: the law
    /// flying PX4's rate loop with body rates and thrust, its gains derived for the vehicle
    /// file's `[px4_sitl_rate_loop]`.
    #[arg(long)]
    px4: Option<PathBuf>,
    /// What the laws send PX4 in the `LAW via PX4` rows: `rates` (body rates from quadstack's
    /// inner loop), `attitude` (the attitude: PX4's attitude loop closes the inner loop; rows
    /// `LAW via PX4 att`), `both`, or `none` (PX4's own row only).
    #[arg(long, value_enum, default_value_t = cli::Px4Interface::Rates)]
    px4_interface: cli::Px4Interface,
}

#[derive(Args)]
struct ExportArgs {
    /// The recorded flight (`--record`).
    input: PathBuf,
    /// Write it as ULog here.
    #[arg(long)]
    ulog: PathBuf,
}

#[derive(Args)]
struct ReportArgs {
    /// A compare JSON (`--json`, `results.json`), a `compare --out` folder, or an MCAP flight
    /// log (`--record`).
    input: PathBuf,
    /// The folder to write report.html (and its figures) into.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct SimArgs {
    /// The scenario TOML file (see configs/scenarios/).
    #[arg(long)]
    scenario: PathBuf,
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long)]
    out: Option<PathBuf>,
    /// Record the flight as an MCAP file (every topic, for Foxglove or PlotJuggler).
    #[arg(long)]
    record: Option<PathBuf>,
}

#[derive(Args)]
struct ReplayArgs {
    /// Vehicle: iris, x500, thesis, or a path to a vehicle TOML file.
    #[arg(long)]
    vehicle: String,
    /// CSV with columns t,T,tau_x,tau_y,tau_z (s, N, N m body FRD).
    #[arg(long)]
    inputs: PathBuf,
    /// Output CSV: t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz.
    #[arg(long)]
    out: PathBuf,
    /// Apply (T, τ) directly: no motor lag, no rotor saturation.
    #[arg(long)]
    ideal_actuators: bool,
    /// Leave out the rotor drag.
    #[arg(long)]
    no_drag: bool,
    /// Plant rate [Hz].
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Run this long [s] (default: until the last row's time).
    #[arg(long)]
    duration: Option<f64>,
}

#[derive(Args)]
struct BenchSweepArgs {
    /// The campaign flown (e.g. configs/campaigns/envelope.toml).
    #[arg(long)]
    campaign: PathBuf,
    /// Interleaved repeats of the matrix and the campaign.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Simulation speed: single 60 s runs per law, and the whole matrix; optional RotorPy baseline.
    Sim(cli::BenchSimArgs),
    /// Transport latency (iceoryx2 event / poll, UDP), end to end, lockstep speed, memory.
    Ipc(quadstack::bench_ipc::BenchIpcArgs),
    /// Sweep throughput (vehicle-seconds per wall second) against compare's matrix.
    Sweep(BenchSweepArgs),
    /// Deadline misses of every control loop in real time, idle and beside a CPU hog.
    Loops(quadstack::bench_loops::BenchLoopsArgs),
    /// The echo peer of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer(quadstack::bench_ipc::BenchPeerArgs),
}

/// A `--law` argument.
fn law_arg(name: &str) -> Result<position_control::LawKind> {
    position_control::LawKind::parse(name).context("--law")
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

/// Set: parse the command line and stop, running nothing (the docs check, `.ci/doccheck.py`,
/// parses every command the README and the book show). `gcs` is parsed by its own binary.
const PARSE_ONLY_ENV: &str = "QUADSTACK_PARSE_ONLY";

fn run() -> Result<()> {
    let cli = Cli::parse();
    if std::env::var_os(PARSE_ONLY_ENV).is_some() && !matches!(cli.command, Command::Gcs { .. }) {
        eprintln!("quadstack: {PARSE_ONLY_ENV} is set: the command line parsed, nothing was run");
        return Ok(());
    }
    // Diagnostics (the supervisor's restarts and cleanups) through tracing, like every
    // process's; results and progress are the command's own output.
    runtime::init_logging("quadstack");
    match cli.command {
        Command::Compare(a) => cli::compare(cli::CompareOptions {
            laws: a.laws,
            trajectories: a.trajectories,
            conditions: a.conditions,
            vehicle: a.vehicle,
            json: a.json,
            out: a.out,
            record: a.record,
            px4: a.px4,
            px4_interface: a.px4_interface,
        }),
        Command::Sim(a) => cli::sim(
            &a.scenario,
            a.json.as_deref(),
            a.out.as_deref(),
            a.record.as_deref(),
        ),
        Command::Export(a) => {
            let n = quadstack::ulog::export(&a.input, &a.ulog)?;
            println!("wrote {} ({n} samples)", a.ulog.display());
            Ok(())
        }
        Command::Report(a) => {
            let f = quadstack::report_html::report(&a.input, &a.out)?;
            println!("wrote {}", f.display());
            Ok(())
        }
        Command::PlantReplay(a) => plant_replay(a),
        Command::Up(a) => quadstack::up::up(&quadstack::up::UpOptions {
            deployment: a.deployment,
            duration: a.duration,
            json: a.json,
            instance: a.instance,
            bin_dir: a.bin_dir,
            status_line: false,
            faults: Vec::new(),
            keep_awake: a.keep_awake,
            record: a.record,
        }),
        Command::Chaos(a) => {
            let r = quadstack::chaos::chaos(&quadstack::chaos::ChaosOptions {
                campaign: a.campaign,
                json: a.json,
                out: a.out,
                realtime: a.realtime,
                bin_dir: a.bin_dir,
            })?;
            if a.check {
                quadstack::chaos::check(&r)?;
            }
            Ok(())
        }
        Command::Load { what, mib } => load(&what, mib),
        Command::Status(a) => quadstack::up::status(a.instance.as_deref()),
        Command::Sweep(a) => sweep_command(a),
        Command::Px4(Px4Command::Identify {
            recording,
            deployment,
            out,
        }) => quadstack::px4_identify::run(&recording, deployment.as_deref(), out.as_deref())
            .map(|_| ()),
        Command::Px4(Px4Command::Derive { deployment, out }) => {
            quadstack::px4_identify::derive_command(&deployment, out.as_deref()).map(|_| ())
        }
        Command::Px4(Px4Command::Campaign(a)) => px4_campaign(a),
        Command::Gains(GainsCommand::Check(a)) => gains_check(a),
        Command::Gains(GainsCommand::Sweep(a)) => gains_sweep(a),
        Command::Config(c) => config_command(c),
        Command::Tune(a) => tune_command(a),
        Command::TuneEval(a) => tune_eval(a),
        Command::Gcs { args } => gcs(args),
        Command::Bench(b) => {
            // The peer is bench ipc's own child: its parent has warned.
            if !matches!(b.what, BenchWhat::IpcPeer(_)) {
                warn_if_linted_build();
            }
            bench(b.what)
        }
    }
}

/// `px4 campaign`: the laws and PX4's own controller on PX4 SIH in real time.
fn px4_campaign(a: Px4CampaignArgs) -> Result<()> {
    if let Some(p) = &a.from {
        let text = std::fs::read_to_string(p).with_context(|| format!("--from {}", p.display()))?;
        let c: quadstack::px4_campaign::Campaign = serde_json::from_str(&text)
            .with_context(|| format!("--from {}: not a campaign's JSON", p.display()))?;
        print!("{}", quadstack::px4_campaign::report(&c));
        return Ok(());
    }
    let px4 = match a
        .px4
        .or_else(|| std::env::var_os(quadstack::cli::PX4_ENV).map(PathBuf::from))
    {
        Some(p) => p,
        None => bail!(
            "give --px4 PATH (PX4-Autopilot/build/px4_sitl_default/bin/px4) or set {}",
            quadstack::cli::PX4_ENV
        ),
    };
    let laws = match a.laws {
        Some(l) => l
            .iter()
            .map(|s| position_control::LawKind::parse(s.trim()).context("--laws"))
            .collect::<Result<Vec<_>>>()?,
        None => position_control::LawKind::ALL.to_vec(),
    };
    if let Some(p) = &a.json {
        // Found unwritable now, not after the campaign's hour.
        std::fs::write(p, "").with_context(|| format!("--json {}: cannot write", p.display()))?;
    }
    let c = quadstack::px4_campaign::run(&quadstack::px4_campaign::CampaignOptions {
        px4,
        laws,
        trajectories: a
            .trajectories
            .iter()
            .map(|t| t.trim().to_string())
            .collect(),
        runs: a.runs,
        duration_s: a.duration_s,
        vehicle: a.vehicle,
        interface: a.interface,
        dir: a.dir,
    })?;
    print!("{}", quadstack::px4_campaign::report(&c));
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&c)?)
            .with_context(|| format!("{}: cannot write the campaign", p.display()))?;
    }
    Ok(())
}

/// `plant-replay`: the bare plant driven open-loop from a CSV of thrust and torques.
fn plant_replay(a: ReplayArgs) -> Result<()> {
    if !(a.rate_hz.is_finite() && a.rate_hz >= 10.0 && a.rate_hz <= 100_000.0) {
        bail!("--rate-hz: must be in [10, 100000], got {}", a.rate_hz);
    }
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration: must be a positive number of seconds, got {d}");
        }
    }
    let vehicle = quadstack::config::load_vehicle(&a.vehicle)?;
    let rows = quadstack::replay::read_inputs(&a.inputs)?;
    let f = std::fs::File::create(&a.out)
        .with_context(|| format!("{}: cannot create", a.out.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let n = quadstack::replay::replay(
        &vehicle,
        hil_bridge::PlantOptions {
            ideal_actuators: a.ideal_actuators,
            drag: !a.no_drag,
            // Replay starts at the origin, open-loop: free space, as documented.
            ground: false,
        },
        &rows,
        a.rate_hz,
        a.duration,
        &mut w,
    )
    .with_context(|| format!("{}: write failed", a.out.display()))?;
    eprintln!("wrote {n} rows to {}", a.out.display());
    Ok(())
}

/// Write `bytes` to `path` whole or not at all: a temporary file beside it, flushed, then
/// renamed over it (a rename within one directory is atomic), so a reader — `sweep merge`, a
/// re-submitted array skipping finished shards — never sees half a file under its name.
fn write_whole(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let name = path
        .file_name()
        .with_context(|| format!("{}: not a file name", path.display()))?;
    let tmp = path.with_file_name(format!(
        ".{}.partial-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        anyhow::anyhow!("{}: cannot write: {e}", path.display())
    })
}

/// `sweep`: a campaign (or one shard of it), or `sweep merge` of its shards.
fn sweep_command(a: SweepArgs) -> Result<()> {
    use quadstack::sweep::{self, campaign::Campaign};
    let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
    if let Some(SweepSub::Merge {
        campaign,
        shards,
        json,
        out,
    }) = a.merge
    {
        let c = Campaign::load(&campaign)?;
        let parts = shards
            .iter()
            .map(|p| {
                let t = std::fs::read_to_string(p)
                    .with_context(|| format!("{}: cannot read", p.display()))?;
                let r = serde_json::from_str(&t).with_context(|| {
                    format!(
                        "{}: not a whole shard file of this binary's format",
                        p.display()
                    )
                })?;
                Ok((p.display().to_string(), r))
            })
            .collect::<Result<Vec<_>>>()?;
        let r = sweep::merge(&c, &parts, out.as_deref())?;
        return sweep_outputs(&r, json.as_deref(), out.as_deref());
    }
    let Some(path) = &a.campaign else {
        bail!("--campaign FILE is required");
    };
    let c = Campaign::load(path)?;
    if a.check {
        println!(
            "{}: campaign `{}`, seed {}, {} draws per law x {} laws = {} flights of {} s; digest {}; {}",
            path.display(),
            c.name,
            c.seed,
            c.draws_per_law,
            c.laws.len(),
            c.draws_per_law * c.laws.len() as u64,
            c.duration_s,
            c.digest(),
            sweep::binary_version()
        );
        return Ok(());
    }
    if let Some(sh) = &a.shard {
        let shard = sweep::Shard::parse(sh)?;
        let r = sweep::sweep_shard(&c, shard, progress)?;
        let p = a
            .shard_out
            .as_ref()
            .context("--shard needs --shard-out FILE")?;
        write_whole(p, serde_json::to_string(&r)?.as_bytes())?;
        eprintln!(
            "shard {}/{}: {} flights in {:.1} s; wrote {}",
            shard.index + 1,
            shard.count,
            r.flights,
            r.wall_s,
            p.display()
        );
        return Ok(());
    }
    let r = sweep::sweep(&c, a.out.as_deref(), progress)?;
    sweep_outputs(&r, a.json.as_deref(), a.out.as_deref())
}

/// `gains check`: each law's margins for a vehicle or a deployment (and a gains file).
fn gains_check(a: GainsCheckArgs) -> Result<()> {
    let laws = match &a.law {
        None => position_control::LawKind::ALL.to_vec(),
        Some(l) => vec![law_arg(l)?],
    };
    let sc = match (&a.deployment, &a.vehicle) {
        (Some(d), _) => runtime::deployment::Deployment::load(d)?.scenario,
        (None, v) => quadstack::gains::scenario(
            v.as_deref().unwrap_or("iris"),
            position_control::LawKind::Pid,
            "trajectory = { kind = \"hover\" }\n",
        )?,
    };
    // A deployment's own gains file unless FILE is given (the flown law keeps its [gains]).
    let deployment_file = match (&a.file, &a.deployment) {
        (None, Some(d)) => deployment_gains_file(d)?,
        _ => None,
    };
    let gains = match a.file.as_ref().or(deployment_file.as_ref()) {
        Some(f) => flight::config::load_gains_file(f)?,
        None => position_control::gains::GainSet::defaults(),
    };
    let mut sc = sc;
    if a.file.is_some() {
        sc.law = gains.get(sc.law.kind());
    }
    let spec = flight::rules::MarginSpec {
        gain: a.gain_margin,
        phase_deg: a.phase_margin,
        ..flight::rules::MARGINS
    };
    // Refuse a margin out of its range before anything is printed.
    flight::rules::LoopModel::of(&sc)
        .with_spec(spec)
        .map_err(|e| anyhow::anyhow!("--{}: {}", e.field.replace('_', "-"), e.reason))?;
    print!(
        "{}",
        quadstack::gains::check_table(&sc, &laws, &gains, spec)
    );
    Ok(())
}

/// A deployment's `[flight] gains_file`, resolved against the deployment's folder.
fn deployment_gains_file(d: &std::path::Path) -> Result<Option<PathBuf>> {
    Ok(quadstack::px4_identify::flight_table(d)?
        .get("gains_file")
        .and_then(|g| g.as_str())
        .map(|g| flight::config::relative_to(d, g)))
}

/// `config check | reference | schema`.
fn config_command(c: ConfigCommand) -> Result<()> {
    match c {
        ConfigCommand::Check { files } => {
            let mut bad = 0;
            for f in &files {
                match quadstack::config_keys::check(f) {
                    Ok(line) => println!("{line}"),
                    Err(e) => {
                        eprintln!("{e:#}");
                        bad += 1;
                    }
                }
            }
            if bad > 0 {
                anyhow::bail!("{bad} of {} files refused", files.len());
            }
            Ok(())
        }
        ConfigCommand::Reference => {
            print!("{}", quadstack::config_keys::reference());
            Ok(())
        }
        ConfigCommand::Schema { kind } => {
            let k = quadstack::config_keys::Kind::parse(&kind).context("config schema")?;
            println!(
                "{}",
                serde_json::to_string_pretty(&quadstack::config_keys::schema(k))?
            );
            Ok(())
        }
    }
}

/// `gains sweep`: the margin model against flights, per law and main gain.
fn gains_sweep(a: GainsSweepArgs) -> Result<()> {
    let vehicles: Vec<String> = a
        .vehicles
        .unwrap_or_else(|| vec!["iris".into(), "x500".into()]);
    let v: Vec<&str> = vehicles.iter().map(String::as_str).collect();
    let rows = quadstack::gains::sweep(&v)?;
    print!("{}", quadstack::gains::sweep_table(&rows));
    let (within, both) = quadstack::gains::agreement(&rows, 0.2);
    let flown_lost = rows.iter().filter(|r| r.flown_limit.is_some());
    let refused_first = flown_lost
        .clone()
        .filter(|r| {
            r.rule_limit
                .is_some_and(|l| r.flown_limit.is_some_and(|f| l <= f))
        })
        .count();
    let accepted: usize = rows.iter().map(|r| r.accepted_flown).sum();
    let gaps: Vec<String> = rows
        .iter()
        .filter_map(|r| {
            let v = r.accepted_lost?;
            Some(format!(
                "{} {} {v:.3} on {} ({})",
                r.law.name(),
                r.gain,
                r.vehicle,
                r.trajectory
            ))
        })
        .collect();
    println!(
        "\nmodel within 20% of the flown limit: {within} of {both} rows with both; rule book at or \
         below the flown limit: {refused_first} of {}\naccepted values flown: {accepted}; rows where one was lost: {}{}",
        flown_lost.count(),
        gaps.len(),
        if gaps.is_empty() {
            String::new()
        } else {
            format!(" (first on each row: {})", gaps.join("; "))
        }
    );
    if let Some(p) = a.json {
        std::fs::write(&p, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("{}: cannot write", p.display()))?;
    }
    Ok(())
}

/// `tune`: a law's gains optimised over a campaign's draws.
fn tune_command(a: TuneArgs) -> Result<()> {
    use quadstack::sweep::campaign::Campaign;
    use quadstack::tune::{Runner, Shards};
    let law = law_arg(&a.law)?;
    let c = Campaign::load(&a.campaign)?;
    let shards = match a.shards {
        None => None,
        Some(0) => bail!("--shards: must be at least 1, got 0"),
        Some(n) => {
            let runner = match a.runner.as_str() {
                "local" => Runner::Local,
                "slurm" => {
                    if !a.slurm_script.is_file() {
                        bail!(
                            "--slurm-script {}: no such job script",
                            a.slurm_script.display()
                        );
                    }
                    Runner::Slurm {
                        script: std::fs::canonicalize(&a.slurm_script)?,
                        options: a.sbatch_option.clone(),
                    }
                }
                other => bail!("--runner: `local` or `slurm`, got `{other}`"),
            };
            let workdir = match &a.workdir {
                Some(d) => d.clone(),
                None if matches!(runner, Runner::Slurm { .. }) => bail!(
                    "--runner slurm needs --workdir DIR, a folder every node sees (the shards read their request and write their answers there)"
                ),
                None => std::env::temp_dir().join(format!("quadstack-tune-{}", std::process::id())),
            };
            std::fs::create_dir_all(&workdir)
                .with_context(|| format!("--workdir {}: cannot create", workdir.display()))?;
            Some(Shards {
                count: n,
                runner,
                campaign: std::fs::canonicalize(&a.campaign)?,
                workdir: std::fs::canonicalize(&workdir)?,
                quadstack: std::env::current_exe()?,
            })
        }
    };
    let r = quadstack::tune::tune(
        &c,
        &quadstack::tune::TuneOptions {
            law,
            train: a.train,
            validate: a.validate,
            iters: a.iters,
            effort_weight: a.effort_weight,
            chatter_weight: a.chatter_weight,
            shards,
        },
        a.out.as_deref(),
    )?;
    print!("{}", quadstack::tune::render(&r));
    if let Some(p) = &a.out {
        println!("wrote {}", p.display());
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("{}: cannot write", p.display()))?;
    }
    Ok(())
}

/// `tune-eval`: one shard of a sharded tuning evaluation.
fn tune_eval(a: TuneEvalArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.request)
        .with_context(|| format!("--request {}: cannot read", a.request.display()))?;
    let req: quadstack::tune::EvalRequest = serde_json::from_str(&text)
        .with_context(|| format!("--request {}: not a tune-eval request", a.request.display()))?;
    let shard = quadstack::sweep::Shard::parse(&a.shard)?;
    let answer = quadstack::tune::eval_shard(&req, shard)?;
    write_whole(&a.out, serde_json::to_string(&answer)?.as_bytes())
}

/// `gcs`: the ground station (its own binary, so this one links no Zenoh).
fn gcs(args: Vec<std::ffi::OsString>) -> Result<()> {
    let exe = std::env::current_exe()?
        .parent()
        .map(|d| d.join("gcs"))
        .context("no directory of quadstack")?;
    if !exe.exists() {
        bail!(
                    "{}: the ground station is not built; build it with `cargo build --release -p ground_link`",
                    exe.display()
                );
    }
    let status = std::process::Command::new(&exe).args(&args).status()?;
    std::process::exit(status.code().unwrap_or(1));
}

/// `.ci/run` compiles the workspace through clippy-driver (`CLIPPY_ARGS` set), which turns
/// rustc's MIR optimisations off: such a binary's sweep runs ≈ 0.7× as fast, `compare`
/// ≈ 0.9× (docs/getting-started.md). Benchmarks say so instead of printing slow figures silently.
fn warn_if_linted_build() {
    if option_env!("CLIPPY_ARGS").is_some() {
        eprintln!(
            "warning: this quadstack was compiled by clippy-driver (.ci/run's lint pass), which \
             turns MIR optimisations off: the sweep runs about 0.7x as fast, compare 0.9x. Run \
             `cargo build --release` before benchmarking."
        );
    }
}

fn bench(what: BenchWhat) -> Result<()> {
    match what {
        BenchWhat::Sim(a) => cli::bench_sim(&a),
        BenchWhat::Ipc(a) => quadstack::bench_ipc::bench_ipc(&a),
        BenchWhat::IpcPeer(a) => quadstack::bench_ipc::peer(&a),
        BenchWhat::Loops(a) => quadstack::bench_loops::bench_loops(&a).map(|_| ()),
        BenchWhat::Sweep(a) => {
            let c = quadstack::sweep::campaign::Campaign::load(&a.campaign)?;
            let r = quadstack::sweep::bench(&c, a.repeats)?;
            println!(
                "sweep {} ({} flights of {} s) on {} threads, {} repeats interleaved with compare's matrix:",
                c.name, r.sweep_flights, c.duration_s, r.threads, r.repeats
            );
            for (name, t) in [("sweep", r.sweep), ("compare matrix", r.matrix)] {
                println!(
                    "  {name:<15} wall median {:.2} s / p99 {:.2} s = {:.0} / {:.0} vehicle-s per s",
                    t.median_wall_s, t.p99_wall_s, t.median_vehicle_s_per_s, t.p99_vehicle_s_per_s
                );
            }
            println!("  ratio sweep/matrix (medians): {:.2}", r.ratio);
            if let Some(p) = &a.json {
                std::fs::write(p, serde_json::to_string_pretty(&r)?)
                    .with_context(|| format!("{}: cannot write", p.display()))?;
            }
            Ok(())
        }
    }
}

/// The body of a load fault's process.
fn load(what: &str, mib: Option<u64>) -> Result<()> {
    // A load outlives nothing: it dies with the supervisor that started it, also when that
    // is SIGKILLed.
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag on this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    // The supervisor may have died before the request was made: then this was reparented.
    // SAFETY: getppid has no preconditions.
    if unsafe { libc::getppid() } == 1 {
        return Ok(());
    }
    match (what, mib) {
        ("awake", Some(cpu)) => Ok(runtime::sched::keep_awake(cpu as usize)?),
        ("cpu", None) => {
            let mut x: u64 = 1;
            loop {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        }
        ("memory", Some(mib)) => {
            let n = (mib as usize) << 20;
            let mut v = vec![0u8; n];
            loop {
                // Touch every page again and again, so it stays resident.
                for i in (0..n).step_by(4096) {
                    v[i] = v[i].wrapping_add(1);
                }
                std::hint::black_box(&v);
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        }
        _ => bail!("load: `cpu`, `memory MIB` or `awake CPU`"),
    }
}
