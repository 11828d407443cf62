//! `mavlink_bridge`: quadstack flies a real PX4 (or PX4 SITL). The process takes the built-in
//! plant's place in a deployment (`configs/deployments/px4-offboard.toml`): PX4 is the plant
//! and the estimator, quadstack's position law and inner loop compute body rates and thrust,
//! PX4's rate loop executes them — the thesis's own arrangement.
//!
//! - [`node`]: the process (iceoryx2 topics, the judge) around `px4_link`'s framing, links and
//!   offboard logic ([`px4_link::bridge`]).
//!
//! The other direction — the built-in plant as PX4's simulator — is the `px4_sim` process.

pub mod node;
