//! The checks a sample passes at its consumer: finite, moving forward, and for a state
//! plausible ([`StateCheck`]).

use super::*;

/// Why a sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    NotFinite,
    SeqNotForward,
    TimeNotForward,
    Jump,
    Stuck,
}

impl Refusal {
    pub fn reason(self) -> &'static str {
        match self {
            Refusal::NotFinite => "a field is not finite",
            Refusal::SeqNotForward => "its seq does not move forward",
            Refusal::TimeNotForward => "its timestamp does not move forward",
            Refusal::Jump => "it jumps further than a vehicle can move",
            Refusal::Stuck => "the estimate is stuck (bit-for-bit the same while airborne)",
        }
    }
}

/// The ordering check of any periodic input: seq and timestamp strictly forward.
#[derive(Debug, Clone, Copy, Default)]
pub struct SampleCheck {
    last: Option<(u64, u64)>,
    pub refused: u64,
}

impl SampleCheck {
    pub fn check(&mut self, seq: u64, timestamp_ns: u64, finite: bool) -> Result<(), Refusal> {
        let r = if !finite {
            Err(Refusal::NotFinite)
        } else {
            match self.last {
                Some((s, _)) if seq <= s => Err(Refusal::SeqNotForward),
                Some((_, t)) if timestamp_ns <= t => Err(Refusal::TimeNotForward),
                _ => Ok(()),
            }
        };
        match r {
            Ok(()) => self.last = Some((seq, timestamp_ns)),
            Err(_) => self.refused += 1,
        }
        r
    }
}

/// The plausibility check of a state estimate: ordering, finiteness, no jump a vehicle cannot
/// make, not stuck while airborne.
#[derive(Debug, Clone, Copy, Default)]
pub struct StateCheck {
    order: SampleCheck,
    good: Option<(u64, State)>,
    prev_raw: Option<State>,
    same: u32,
    /// The timestamp of the previous sample checked.
    prev_ts_ns: u64,
    pub refused: u64,
}

/// Every field of a state is finite.
pub fn finite_state(x: &State) -> bool {
    x.p.iter()
        .chain(x.v.iter())
        .chain(x.a.iter())
        .chain(x.w.iter())
        .chain(x.q.coords.iter())
        .all(|v| v.is_finite())
}

/// Every field of a sensor sample is finite.
pub fn finite_sensors(s: &vehicle::SensorSample) -> bool {
    s.accel.iter().chain(s.gyro.iter()).all(|v| v.is_finite())
        && s.fix
            .is_none_or(|f| f.p.iter().chain(f.q.coords.iter()).all(|v| v.is_finite()))
}

/// Every field of a thrust-vector setpoint is finite.
pub fn finite_sp(sp: &ThrustVectorSp) -> bool {
    sp.td.is_finite()
        && sp
            .r3d
            .iter()
            .chain(sp.r3d_dot.iter())
            .chain(sp.coupling.iter())
            .chain(sp.u.iter())
            .all(|v| v.is_finite())
        && sp.yaw.is_finite()
        && sp.yaw_rate.is_finite()
}

fn bits_equal(a: &State, b: &State) -> bool {
    a.p == b.p && a.v == b.v && a.q.coords == b.q.coords && a.w == b.w
}

impl StateCheck {
    pub fn check(&mut self, seq: u64, timestamp_ns: u64, x: &State) -> Result<(), Refusal> {
        let r = self.check_inner(seq, timestamp_ns, x);
        if r.is_err() {
            self.refused += 1;
        }
        r
    }

    fn check_inner(&mut self, seq: u64, timestamp_ns: u64, x: &State) -> Result<(), Refusal> {
        let finite = finite_state(x);
        if finite {
            let same = self.prev_raw.is_some_and(|p| bits_equal(&p, x));
            self.same = if same { self.same + 1 } else { 0 };
            self.prev_raw = Some(*x);
        }
        let prev_ts_ns = std::mem::replace(&mut self.prev_ts_ns, timestamp_ns);
        self.order.check(seq, timestamp_ns, finite)?;
        // Stuck: the same bits while the estimate's own velocity or rate says the position or
        // the attitude should have moved. Per sample, an increment under half a unit in the
        // last place of p (or of q's unit components) is rounded away: a vehicle at an exact
        // equilibrium (a perfect simulation's hover: v and ω zero, or too small to move p in
        // f64) is consistent with itself and is not refused; a frozen estimator of a vehicle
        // in motion, however slow, is.
        let step_s = timestamp_ns.saturating_sub(prev_ts_ns) as f64 * 1e-9;
        let moves = (x.v.norm() + x.w.norm()) * step_s > 2.0 * f64::EPSILON * x.p.norm().max(1.0);
        if self.same + 1 >= STUCK_SAMPLES && -x.p.z > 0.05 && moves {
            return Err(Refusal::Stuck);
        }
        if let Some((t0, g)) = self.good {
            let dt = (timestamp_ns.saturating_sub(t0)) as f64 * 1e-9;
            let predicted = g.p + g.v * dt;
            let reach = 0.5 * MAX_ACCEL_M_S2 * dt * dt + JUMP_MARGIN_M;
            if (x.p - predicted).norm() > reach
                || (x.v - g.v).norm() > MAX_ACCEL_M_S2 * dt + JUMP_MARGIN_M_S
            {
                return Err(Refusal::Jump);
            }
        }
        self.good = Some((timestamp_ns, *x));
        Ok(())
    }
}
