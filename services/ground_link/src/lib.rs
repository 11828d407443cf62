//! `ground_link`: the Zenoh gateway between the on-board stack and ground stations
//! (design.md §5): telemetry out (`quadstack/<id>/telemetry/*`), trajectory setpoints, gains
//! and law switches in, each validated and applied atomically or refused with a reason.
//!
//! It is the only crate allowed to depend on zenoh, so the control processes stay small and
//! quick to build. Not built yet: it starts once the multi-process stack exists.
