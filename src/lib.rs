//! quadstack: a multirotor flight-control stack.
//!
//! This library is what the `quadstack` CLI is made of:
//! - [`scenario`]: one flight from a TOML file or a cell of the comparison matrix;
//! - [`sim`]: the in-process closed loop (plant, estimator, position law, inner loop) in
//!   lockstep — the same library calls the separate processes make;
//! - [`metrics`]: MAE, IAE, ST, AT, max, RMS, effort and chattering, online;
//! - [`compare`]: the thesis's comparison matrix, run across cores;
//! - [`report`]: thesis-style tables beside the thesis's own figures, and the findings check;
//! - [`plots`]: PNG figures like the thesis's Figs. 3, 4, 7, 8;
//! - [`record`]: in-process flights recorded as MCAP (the recorder process's channels);
//! - [`replay`]: the bare plant driven open-loop from a CSV of thrust and torques;
//! - [`sweep`]: Monte Carlo campaigns per law, summarised as they stream in;
//! - [`tune`]: a law's gains optimised over a campaign's draws, validated on held-out ones.

pub mod bench_ipc;
pub mod bench_loops;
pub mod chaos;
pub mod cli;
pub mod compare;
pub mod config_keys;
pub mod findings;
pub mod gains;
pub mod plots;
pub mod px4_campaign;
pub mod px4_identify;
pub mod record;
pub mod replay;
pub mod report;
pub mod report_chaos;
pub mod report_html;
pub mod sweep;
pub mod tune;
pub mod ulog;
pub mod up;

pub use flight::{config, metrics, scenario, sim};
