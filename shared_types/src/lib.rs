//! `shared_types`: the messages exchanged between quadstack processes (iceoryx2 payloads:
//! `#[repr(C)]`, fixed size, unit and frame on every field, `timestamp_ns` and `seq`), every
//! service name and Zenoh key expression, defined once. No logic and no zenoh here.
//!
//! The message set of `design.md` §3 lands with the multi-process stack; until then this
//! crate holds only the names that are already fixed.

/// Root of every Zenoh key: `quadstack/<vehicle_id>/...` (design.md §5).
pub const ZENOH_ROOT: &str = "quadstack";
