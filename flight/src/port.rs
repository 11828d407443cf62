//! The gate at every input port: a sample passes the topic's fault injector
//! ([`TopicFault`]), then its consumer's check ([`StateCheck`], or [`Ordered`]: order and
//! finiteness), and the answer ([`Passed`]) is what the consumer's failsafe is told. The
//! processes put one [`Gate`] at each port (after decoding the message) and the in-process
//! faulted flight ([`crate::sim`]) puts the same gates at the same ports, so the two cannot
//! drift.

use shared_types::Topic;
use vehicle::{SensorSample, State, ThrustVectorSp};

use crate::failsafe::{finite_sensors, finite_sp, finite_state, Refusal, SampleCheck, StateCheck};
use crate::faults::{Fault, Poison, Stamped, TopicFault};

/// A consumer's check of the samples of one input.
pub trait Check<T> {
    /// Whether the sample is taken; a refused one counts in [`Check::refused`].
    fn check(&mut self, s: &Stamped<T>) -> Result<(), Refusal>;
    /// The samples refused so far.
    fn refused(&self) -> u64;
}

impl Check<State> for StateCheck {
    fn check(&mut self, s: &Stamped<State>) -> Result<(), Refusal> {
        StateCheck::check(self, s.seq, s.timestamp_ns, &s.value)
    }
    fn refused(&self) -> u64 {
        self.refused
    }
}

/// The check of any periodic input that is not a state estimate: seq and timestamp strictly
/// forward ([`SampleCheck`]) and every field finite.
#[derive(Debug, Clone, Copy)]
pub struct Ordered<T> {
    order: SampleCheck,
    finite: fn(&T) -> bool,
}

impl<T> Ordered<T> {
    pub fn new(finite: fn(&T) -> bool) -> Self {
        Self {
            order: SampleCheck::default(),
            finite,
        }
    }
}

impl<T> Check<T> for Ordered<T> {
    fn check(&mut self, s: &Stamped<T>) -> Result<(), Refusal> {
        self.order
            .check(s.seq, s.timestamp_ns, (self.finite)(&s.value))
    }
    fn refused(&self) -> u64 {
        self.order.refused
    }
}

/// What became of a sample at a gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Passed<T> {
    /// Taken: the consumer uses it.
    Taken(Stamped<T>),
    /// The fault injector took it (a drop, a delay line holding it): nothing arrived.
    Lost,
    /// It arrived and the check refused it.
    Refused(Stamped<T>, Refusal),
}

impl<T> Passed<T> {
    /// The sample, if taken.
    pub fn taken(self) -> Option<Stamped<T>> {
        match self {
            Passed::Taken(s) => Some(s),
            _ => None,
        }
    }
}

/// One input port's gate: the topic's fault injector, then the consumer's check.
#[derive(Debug, Clone)]
pub struct Gate<T, C> {
    topic: Topic,
    fault: TopicFault<T>,
    check: C,
}

/// The gate of a state input (position and attitude control): [`StateCheck`].
pub type StateGate = Gate<State, StateCheck>;

impl StateGate {
    /// The `[[faults]]` of `topic` (a state topic) and the state check.
    pub fn state(faults: &[Fault], topic: Topic, dt: f64) -> Self {
        Gate::new(faults, topic, dt, StateCheck::default())
    }
}

impl Gate<State, Ordered<State>> {
    /// The estimator's input in truth mode: the plant's state, ordered and finite.
    pub fn truth(faults: &[Fault], dt: f64) -> Self {
        Gate::new(faults, Topic::Truth, dt, Ordered::new(finite_state))
    }
}

impl Gate<SensorSample, Ordered<SensorSample>> {
    /// The estimator's input when it fuses the sensors.
    pub fn sensors(faults: &[Fault], dt: f64) -> Self {
        Gate::new(faults, Topic::Sensors, dt, Ordered::new(finite_sensors))
    }
}

impl Gate<ThrustVectorSp, Ordered<ThrustVectorSp>> {
    /// Attitude control's setpoint input.
    pub fn setpoint(faults: &[Fault], dt: f64) -> Self {
        Gate::new(faults, Topic::ThrustVectorSp, dt, Ordered::new(finite_sp))
    }
}

/// Every field of an actuator command is finite.
pub fn finite_command(c: &hil_bridge::Command) -> bool {
    c.thrust.is_finite() && c.torque.iter().all(|v| v.is_finite())
}

impl Gate<hil_bridge::Command, Ordered<hil_bridge::Command>> {
    /// The plant's actuator input.
    pub fn actuator(faults: &[Fault], dt: f64) -> Self {
        Gate::new(faults, Topic::Actuator, dt, Ordered::new(finite_command))
    }
}

impl Gate<(hil_bridge::Command, u32), Ordered<(hil_bridge::Command, u32)>> {
    /// The plant process's actuator input: the command with the attitude loop's failsafe mode
    /// it travels with.
    pub fn actuator_with_mode(faults: &[Fault], dt: f64) -> Self {
        Gate::new(
            faults,
            Topic::Actuator,
            dt,
            Ordered::new(|c| finite_command(&c.0)),
        )
    }
}

impl<T: Copy + Poison, C: Check<T>> Gate<T, C> {
    /// The faults of `faults` on `topic` (a flight with plant step `dt` [s]) and `check`.
    pub fn new(faults: &[Fault], topic: Topic, dt: f64, check: C) -> Self {
        Self {
            topic,
            fault: TopicFault::new(faults, topic, dt),
            check,
        }
    }

    /// The sample through the injector and the check.
    #[inline]
    pub fn pass(&mut self, s: Stamped<T>) -> Passed<T> {
        match self.fault.apply(s) {
            Some(s) => self.check(s),
            None => Passed::Lost,
        }
    }

    /// The injector alone: what arrives of `s` (a sample that carries no value to check, such
    /// as position control's lockstep "no setpoint" answer, still passes the faults).
    #[inline]
    pub fn inject(&mut self, s: Stamped<T>) -> Option<Stamped<T>> {
        self.fault.apply(s)
    }

    /// The check alone, of a sample that arrived.
    #[inline]
    pub fn check(&mut self, s: Stamped<T>) -> Passed<T> {
        match self.check.check(&s) {
            Ok(()) => Passed::Taken(s),
            Err(r) => Passed::Refused(s, r),
        }
    }

    /// The samples the check refused so far.
    pub fn refused(&self) -> u64 {
        self.check.refused()
    }

    /// The port's topic.
    pub fn topic(&self) -> Topic {
        self.topic
    }

    /// A refusal as health's `last_refusal` says it: `state 120: its seq does not move
    /// forward`.
    pub fn describe(&self, seq: u64, r: Refusal) -> String {
        format!("{} {seq}: {}", self.topic.name(), r.reason())
    }
}

/// The failsafe is told what the gate answered (here, so that the failsafe needs nothing of
/// the gate).
impl crate::failsafe::AttitudeFailsafe {
    /// The setpoint input's answer at step `k`: a taken setpoint is good; one lost to a fault
    /// or refused breaks the run of good ones.
    pub fn setpoint(&mut self, k: u64, passed: &Passed<ThrustVectorSp>) {
        match passed {
            Passed::Taken(s) => self.good_setpoint(k, &s.value),
            _ => self.bad_setpoint(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn at(seq: u64, x: State) -> Stamped<State> {
        Stamped {
            seq,
            timestamp_ns: seq * 1_000_000,
            value: x,
        }
    }

    #[test]
    fn a_gate_takes_in_order_refuses_a_repeat_and_names_it() {
        let mut g = StateGate::state(&[], Topic::State, 0.001);
        let x = State::at_rest(Vector3::zeros());
        assert!(matches!(g.pass(at(1, x)), Passed::Taken(_)));
        let r = g.pass(at(1, x));
        let Passed::Refused(s, why) = r else {
            panic!("a repeated seq is refused, got {r:?}");
        };
        assert_eq!(why, Refusal::SeqNotForward);
        assert_eq!(g.refused(), 1);
        assert_eq!(
            g.describe(s.seq, why),
            "state 1: its seq does not move forward"
        );
    }

    #[test]
    fn a_setpoint_that_is_not_finite_is_refused() {
        let mut g = Gate::setpoint(&[], 0.001);
        let mut sp = ThrustVectorSp::level(10.0);
        sp.td = f64::NAN;
        let r = g.pass(Stamped {
            seq: 1,
            timestamp_ns: 1,
            value: sp,
        });
        assert!(matches!(r, Passed::Refused(_, Refusal::NotFinite)), "{r:?}");
    }
}
