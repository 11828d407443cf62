//! `ground_link`: the Zenoh gateway between the on-board stack and ground stations
//! (design.md §5): telemetry out (`quadstack/<id>/telemetry/*`), trajectory setpoints, gains
//! and law switches in, each validated and applied atomically or refused with a reason.
//!
//! It is the only crate allowed to depend on zenoh, so the control processes stay small and
//! quick to build. The gateway itself is not built yet; today the crate holds `zenoh_bench`
//! (src/bin), the Zenoh side of `quadstack bench ipc`.
