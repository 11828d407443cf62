//! `px4_sim` on its own (no deployment, no iceoryx2):
//!
//!   px4_sim --scenario configs/scenarios/hover.toml [--listen 0.0.0.0:4560] [--realtime]
//!           [--offboard udpin:0.0.0.0:14540] [--px4 PATH/px4] [--result FILE]
//!   px4_sim --matrix hover:calm --vehicle configs/vehicles/iris.toml ...   (compare's cells)

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use flight::scenario::{Condition, Scenario};
use runtime::deployment::{AtEnd, MavlinkAddress};
use runtime::hil::{Hil, Px4Launch, PX4_HIL_AIRFRAME};

/// The simulator on its own (no deployment, no iceoryx2).
#[derive(Parser, Debug)]
#[command(
    name = "px4_sim",
    about = "the built-in plant as PX4's simulator (TCP 4560)"
)]
struct Standalone {
    /// A scenario file (vehicle, trajectory, wind, duration, sensors).
    #[arg(long, conflicts_with = "matrix")]
    scenario: Option<PathBuf>,
    /// A cell of compare's matrix, TRAJECTORY:CONDITION (hover:calm, circular:wind, ...).
    #[arg(long, requires = "vehicle")]
    matrix: Option<String>,
    /// The vehicle of a --matrix cell: iris, x500, thesis, or a vehicle TOML file.
    #[arg(long)]
    vehicle: Option<String>,
    /// Where PX4 connects.
    #[arg(long, default_value = "0.0.0.0:4560")]
    listen: std::net::SocketAddr,
    /// Step on the wall clock instead of in lockstep with PX4.
    #[arg(long)]
    realtime: bool,
    /// PX4's offboard link, to fly the scenario's trajectory with position setpoints
    /// (PX4 SITL: udpin:0.0.0.0:14540).
    #[arg(long)]
    offboard: Option<String>,
    /// Start PX4 SITL from this binary (airframe --airframe).
    #[arg(long)]
    px4: Option<PathBuf>,
    #[arg(long, default_value_t = PX4_HIL_AIRFRAME)]
    airframe: u32,
    /// PX4's working directory (fresh each run).
    #[arg(long)]
    px4_workdir: Option<PathBuf>,
    /// HIL_SENSOR rate [Hz].
    #[arg(long)]
    sensor_hz: Option<f64>,
    /// Give up when PX4 has not connected (or, after connecting, sends nothing) for this long [s].
    #[arg(long)]
    timeout_s: Option<f64>,
    /// Write the flight outcome (compare's format) here.
    #[arg(long)]
    result: Option<PathBuf>,
    /// quadstack's law flies PX4 over the offboard link (body rates and thrust from PX4's
    /// estimate) instead of PX4's position controller: PD, PID, BS, ... (needs --offboard).
    #[arg(long, requires = "offboard")]
    law: Option<String>,
    /// The law's gains from this gains file (a table per law) instead of those derived for
    /// the vehicle's identified rate loop.
    #[arg(long, requires = "law")]
    gains: Option<PathBuf>,
    /// The inner loop's k3 instead of the one derived for the vehicle's identified rate loop.
    #[arg(long, requires = "law")]
    k3: Option<f64>,
    /// Record the chain's /state and /rate_thrust_sp (MCAP) for `quadstack px4 identify`.
    #[arg(long, requires = "law")]
    record: Option<PathBuf>,
    /// An identification manoeuvre: a random binary sequence of this amplitude on the roll
    /// and pitch rate setpoints, each value held 10-80 ms [rad/s] (with --record).
    #[arg(long, requires = "record")]
    excite: Option<f64>,
    /// What the law sends PX4: `rates` (body rates and thrust from quadstack's inner loop,
    /// PX4's rate loop flies them) or `attitude` (the attitude and thrust, PX4's attitude
    /// loop closes the inner loop).
    #[arg(long, requires = "law", value_enum, default_value_t = Iface::Rates)]
    interface: Iface,
    /// No plant of ours: PX4 SITL flies its own simulator, SIH (airframe 10040), in real
    /// time; the flight is scored on PX4's estimate (--result) and on SIH's ground truth
    /// (--truth-result). Needs --px4 and --offboard.
    #[arg(long, requires_all = ["px4", "offboard"], conflicts_with_all = ["realtime", "sensor_hz", "record", "airframe", "listen"])]
    sih: bool,
    /// With --sih: the flight outcome scored on SIH's ground truth.
    #[arg(long, requires = "sih")]
    truth_result: Option<PathBuf>,
    /// The judged part's duration instead of the scenario's [s].
    #[arg(long)]
    duration_s: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Iface {
    Rates,
    Attitude,
}

/// The simulator on its own, from the command line's arguments (logging and signals set up).
pub fn main() -> Result<()> {
    runtime::init_logging("px4_sim");
    ipc::install_signal_handlers()?;
    fly(&Standalone::parse())
}

fn fly(a: &Standalone) -> Result<()> {
    let sc = match (&a.scenario, &a.matrix) {
        (Some(p), _) => Scenario::load(p)?,
        (None, Some(m)) => {
            let (traj, cond) = m
                .split_once(':')
                .with_context(|| format!("--matrix `{m}`: expected TRAJECTORY:CONDITION"))?;
            let condition = match cond {
                "calm" => Condition::Calm,
                "wind" => Condition::Wind,
                "mass-step" => Condition::MassStep,
                other => anyhow::bail!(
                    "--matrix `{m}`: unknown condition `{other}` (calm, wind, mass-step)"
                ),
            };
            let name = a.vehicle.as_ref().context("--matrix needs --vehicle")?;
            let v = flight::config::load_vehicle(name)?;
            let gains = position_control::gains::GainSet::defaults();
            Scenario::for_matrix(&v, &gains, position_control::LawKind::Pid, traj, condition)
                .with_context(|| format!("--matrix `{m}`: unknown trajectory `{traj}`"))?
        }
        (None, None) => anyhow::bail!("give --scenario FILE or --matrix TRAJECTORY:CONDITION"),
    };
    let mut sc = sc;
    if let Some(d) = a.duration_s {
        if !(d.is_finite() && (1.0..=600.0).contains(&d)) {
            anyhow::bail!("--duration-s {d}: must be in [1, 600] s");
        }
        sc.duration_s = d;
    }
    if a.sih {
        // The judge's clock: PX4's estimate arrives at 100 Hz.
        sc.rates.plant_hz = crate::sim::CHAIN_ATTITUDE_HZ;
        sc.rates.attitude_hz = crate::sim::CHAIN_ATTITUDE_HZ;
        sc.rates.position_hz = crate::sim::CHAIN_ATTITUDE_HZ / 2;
    }
    let mut hil = Hil::new(&sc);
    hil.listen = a.listen;
    if let Some(hz) = a.sensor_hz {
        let n = sc.rates.plant_hz as f64 / hz;
        if !(hz.is_finite() && hz > 0.0 && (n - n.round()).abs() < 1e-9) {
            anyhow::bail!(
                "--sensor-hz {hz}: must divide the plant rate {} Hz",
                sc.rates.plant_hz
            );
        }
        hil.sensor_hz = hz;
    }
    if let Some(t) = a.timeout_s {
        if !(t.is_finite() && t > 0.0) {
            anyhow::bail!("--timeout-s {t}: must be a positive number of seconds");
        }
        hil.client_timeout_s = t;
        hil.connect_timeout_s = t.max(hil.connect_timeout_s.min(t * 10.0));
    }
    if let Some(o) = &a.offboard {
        let addr = MavlinkAddress::parse(o).map_err(|e| anyhow::anyhow!("--offboard: {e}"))?;
        hil.offboard = Some(Hil::offboard_link(addr, 50.0, AtEnd::Land));
    }
    let laws = match &a.law {
        Some(name) => {
            let law = position_control::LawKind::parse(name).context("--law")?;
            let gains = match &a.gains {
                Some(p) => Some(flight::config::load_gains_file(p)?.get(law)),
                None => None,
            };
            if let Some(k3) = a.k3 {
                if !(k3.is_finite() && k3 > 0.0) {
                    anyhow::bail!("--k3 {k3}: must be a positive number");
                }
            }
            let source = if a.sih {
                crate::sim::LoopSource::Vehicle
            } else {
                crate::sim::LoopSource::SitlOnPlant
            };
            let chain = crate::sim::chain_scenario(
                &sc,
                law,
                &crate::sim::ChainGains { gains, k3: a.k3 },
                source,
            )?;
            if let (Some(cfg), true) = (hil.offboard.as_mut(), a.sih) {
                // SIH: thrust linear in the output (SIH_T_MAX u per rotor), so the output
                // that holds hover is m g / (4 c_T ω_max²) of the vehicle file.
                cfg.estimate = runtime::deployment::EstimateSource::Odometry;
                cfg.estimate_hz = crate::sim::CHAIN_ATTITUDE_HZ as f64;
                cfg.setpoint_hz = crate::sim::CHAIN_ATTITUDE_HZ as f64;
                cfg.estimate_hover_thrust = true;
                let v = &sc.vehicle;
                cfg.hover_thrust = (v.mass_kg * vehicle::G
                    / (4.0 * v.thrust_coefficient * v.rotor_speed_max_rad_s.powi(2)))
                .clamp(0.05, 0.95);
                cfg.thrust_curve_idle_speed = None;
            } else if let Some(cfg) = hil.offboard.as_mut() {
                // PX4's estimate at the chain's rate (ODOMETRY: pose, velocity and rates in
                // one message), the setpoints at it, thrust normalised through the hover
                // thrust estimated in flight (the mavlink bridge's deployments).
                cfg.estimate = runtime::deployment::EstimateSource::Odometry;
                cfg.estimate_hz = crate::sim::CHAIN_ATTITUDE_HZ as f64;
                cfg.setpoint_hz = crate::sim::CHAIN_ATTITUDE_HZ as f64;
                cfg.estimate_hover_thrust = true;
                // The thrust that holds hover on this plant through PX4's mixer, from the
                // vehicle and the motor map (PX4's MPC_THR_HOVER for it), refined in flight.
                cfg.hover_thrust = crate::hil::hover_output(&sc.vehicle, hil.rotor_idle_rad_s);
                // PX4 SITL's airframe leaves THR_MDL_FAC at 0 and the plant's rotors turn at
                // a speed linear in the output: thrust goes as (r + u)².
                cfg.thrust_curve_idle_speed =
                    Some(hil.rotor_idle_rad_s / sc.vehicle.rotor_speed_max_rad_s);
            }
            if let Some(e) = a.excite {
                if !(e.is_finite() && e > 0.0 && e <= 2.0) {
                    anyhow::bail!("--excite {e}: must be in (0, 2] rad/s");
                }
                if a.interface == Iface::Attitude {
                    anyhow::bail!("--excite: the manoeuvre is on the rate setpoints, which the attitude interface does not send (fly it with --interface rates)");
                }
            }
            if a.record.is_some() && a.interface == Iface::Attitude {
                anyhow::bail!("--record: the recording is of the rate setpoints PX4's rate loop flew, and the attitude interface sends none (an identification is flown with --interface rates)");
            }
            let interface = match a.interface {
                Iface::Rates => crate::sim::Interface::Rates,
                Iface::Attitude => {
                    tracing::warn!(
                        "the attitude interface: PX4's attitude loop closes the inner loop; the rule book's margins were computed for the rate interface (k3 = {:.2} on the identified rate loop) and do not cover PX4's attitude gains",
                        chain.attitude.k3
                    );
                    crate::sim::Interface::Attitude
                }
            };
            Some(crate::sim::OffboardLaws {
                chain: Box::new(chain),
                record: a.record.clone(),
                excite_rad_s: a.excite,
                interface,
            })
        }
        None => None,
    };
    if let Some(p) = &a.px4 {
        if !p.is_file() {
            anyhow::bail!("--px4 {}: no such file", p.display());
        }
        hil.px4 = Some(Px4Launch {
            binary: p.clone(),
            airframe: a.airframe,
        });
    }
    if a.sih {
        let (Some(binary), Some(cfg)) = (&a.px4, &hil.offboard) else {
            anyhow::bail!("--sih needs --px4 and --offboard");
        };
        let workdir = a.px4_workdir.clone().unwrap_or_else(|| {
            std::env::temp_dir().join(format!("quadstack-px4-sih-{}", std::process::id()))
        });
        let out = crate::sim::sih::fly_sih(&sc, binary, cfg, laws.as_ref(), &workdir)?;
        if a.result.is_some() && out.on_estimate.is_none() {
            anyhow::bail!("no judged flight (PX4 never armed in offboard, or the flight ended before its judged part; see above): no result to write");
        }
        crate::sim::write_result(a.result.as_deref(), out.on_estimate.as_ref())?;
        if a.truth_result.is_some() && out.on_truth.is_none() {
            anyhow::bail!(
                "PX4 sent no ground truth (HIL_STATE_QUATERNION): no --truth-result to write (the flight scored on PX4's estimate is written)"
            );
        }
        return crate::sim::write_result(a.truth_result.as_deref(), out.on_truth.as_ref());
    }
    let out = crate::sim::simulate(
        &sc,
        &hil,
        !a.realtime,
        None,
        a.px4_workdir.as_deref(),
        laws.as_ref(),
    )?;
    if a.result.is_some() && out.outcome.is_none() {
        anyhow::bail!("no flight was flown (PX4 never armed in offboard): no result to write");
    }
    crate::sim::write_result(a.result.as_deref(), out.outcome.as_ref())
}
