//! `ground_link`: the Zenoh gateway between the on-board stack and ground stations
//! (design.md §5): telemetry out (`quadstack/<id>/telemetry/*`), trajectory setpoints, gains
//! and law switches in, each validated and applied atomically or refused with a reason.
//!
//! It is the only crate allowed to depend on zenoh, so the control processes stay small and
//! quick to build. The gateway itself is not built yet; today the crate holds
//! - [`link::ZenohLink`] and the `zenoh_node` binary: the stack's processes with their control
//!   chain carried by Zenoh instead of iceoryx2 (`transport = "zenoh"` in a deployment; for
//!   comparison), the same process code (`nodes`) around the same laws and plant;
//! - `zenoh_bench`: the Zenoh side of `quadstack bench ipc`'s one-hop and ring measurements.

pub mod link;
