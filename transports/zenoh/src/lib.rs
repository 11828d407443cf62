//! `zenoh_transport`: the quadstack control chain carried by Zenoh 1.x instead of iceoryx2,
//! to be measured against it (`transport = "zenoh"` in a deployment, `quadstack bench ipc`).
//! Kept in a crate of its own so zenoh (hundreds of crates) stays out of the control
//! processes and out of the root package that `compare` builds.
//!
//! - [`link::ZenohLink`] and the `zenoh_node` binary: the stack's processes with their
//!   control chain over Zenoh, the same process code (`runtime`) around the same laws and plant;
//! - the Zenoh side of `quadstack bench ipc`'s one-hop and ring measurements is the
//!   `zenoh_bench` package beside this one (`transports/zenoh_bench`).
//!
//! The ground station gateway (`services/ground_link`) is a different thing: it bridges the
//! stack to remote ground stations and comes with its own issue.

pub mod link;
