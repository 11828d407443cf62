//! `estimator` library: turns sensor data into the [`vehicle::State`] the controllers use.
//!
//! Today it holds the `truth` pass-through used by the in-process comparison (the plant's
//! own state, as a perfect estimator would give it). The sensor model (IMU with noise and
//! bias, a slower position/velocity fix with delay) and the fusing estimator come with the
//! multi-process stack; the `estimator` process (subscribes `sensors`, publishes `state`)
//! will be a thin shell around this library.

use vehicle::State;

/// Which estimator a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EstimatorKind {
    /// The plant's true state, unchanged.
    #[default]
    Truth,
}

/// The truth pass-through.
#[derive(Debug, Clone, Copy, Default)]
pub struct Truth;

impl Truth {
    /// Report the true state unchanged.
    #[inline]
    pub fn update(&mut self, truth: &State) -> State {
        *truth
    }
}
