//! iceoryx2 service settings, identical in every process (iceoryx2 refuses mismatched ones).

/// Health has one publisher per process (five with ground_link), requests two (the supervisor
/// and ground_link).
pub const MAX_PUBLISHERS: usize = 8;
pub const MAX_SUBSCRIBERS: usize = 16;
pub const MAX_NODES: usize = 24;
pub const BUFFER: usize = 64;
/// Queued topics keep their last samples for a subscriber that joins late (a restarted
/// position_control gets the scripted changes again).
pub const HISTORY: usize = 16;
pub const MAX_NOTIFIERS: usize = 8;
pub const MAX_LISTENERS: usize = 16;
