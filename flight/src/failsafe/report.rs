//! What a fault did to a flight ([`FaultReport`]) and how it is measured ([`FaultTracker`]).

use super::*;

/// What a fault did to a flight: the chaos campaign's figures.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct FaultReport {
    /// From the fault to the first consumer leaving Nominal [s] (None: never noticed).
    pub detected_after_s: Option<f64>,
    /// From the fault to control back for good: every failsafe nominal from then on, for at
    /// least [`RECOVERED_HOLD_S`] [s] (0: no failsafe acted; None: not back by the end).
    pub recovered_after_s: Option<f64>,
    /// From the fault to tracking settled again: control back and the position error under
    /// the judge's 5% band ([`RECOVERY_BAND_M`]) from then on [s] (a restarted law's
    /// integrator, say, takes a while).
    pub settled_after_s: Option<f64>,
    /// Largest position error from the fault on [m].
    pub max_deviation_m: f64,
    /// From the fault to the rotors commanded off (None: never) [s].
    pub motors_off_after_s: Option<f64>,
    /// The worst mode any failsafe reached.
    pub worst_mode: u32,
    /// The vehicle touched the ground under a failsafe landing (at a bounded rate).
    pub landed: bool,
    /// The vehicle was lost: diverged, crashed, or touched down faster than a landing.
    pub lost: bool,
    /// The vertical speed at the touchdown [m/s] (None: it never touched down).
    pub touchdown_m_s: Option<f64>,
    /// The greatest height at which the rotors were commanded off [m] (None: never): above
    /// [`MOTORS_OFF_GROUND_M`] that is motors off in the air.
    pub motors_off_height_m: Option<f64>,
}

/// Rotors commanded off at or under this height are off on the ground [m].
pub const MOTORS_OFF_GROUND_M: f64 = 0.05;

impl FaultReport {
    /// Whether the rotors were commanded off above [`MOTORS_OFF_GROUND_M`].
    pub fn motors_off_in_the_air(&self) -> bool {
        self.motors_off_height_m
            .is_some_and(|h| h > MOTORS_OFF_GROUND_M)
    }
}

/// Tracking error under which a flight counts as tracking again [m] (the judge's 5% band of
/// a 2 m trajectory).
pub const RECOVERY_BAND_M: f64 = 0.1;
/// How long it must stay under it [s].
pub const RECOVERED_HOLD_S: f64 = 0.2;
/// Fastest touchdown that counts as a landing [m/s].
pub const MAX_TOUCHDOWN_M_S: f64 = 1.0;

/// Builds a [`FaultReport`] step by step.
#[derive(Debug, Clone)]
pub struct FaultTracker {
    fault_k: u64,
    dt: f64,
    report: FaultReport,
    airborne: bool,
    /// The vertical velocity of the step before (the ground stops the vehicle at contact).
    last_vz: f64,
    /// The last step at which a failsafe was not nominal (or the vehicle on the ground), and
    /// the last at which the error was above the band.
    last_out: Option<u64>,
    last_off_band: Option<u64>,
    end_k: u64,
}

impl FaultTracker {
    pub fn new(fault_k: u64, dt: f64) -> Self {
        Self {
            fault_k,
            dt,
            report: FaultReport::default(),
            airborne: true,
            last_vz: 0.0,
            last_out: None,
            last_off_band: None,
            end_k: fault_k,
        }
    }

    /// After plant step `k`: the error, the worst mode of all failsafes now, the true vertical
    /// velocity, height and whether the vehicle is on the ground (a touchdown is judged by the
    /// velocity of the step before it: the ground stops the vehicle).
    pub fn step(
        &mut self,
        k: u64,
        error: &Vector3<f64>,
        mode: Mode,
        vz: f64,
        height: f64,
        on_ground: bool,
    ) {
        let touchdown_vz = self.last_vz;
        self.last_vz = vz;
        if k < self.fault_k {
            return;
        }
        self.step_inner(k, error, mode, height, on_ground, touchdown_vz);
    }

    /// A producer's failsafe left nominal at its own step `k` (the attitude loop's, carried
    /// in its command's seq): the detection counts from there, not from when the plant got
    /// the command (in lockstep the attitude loop's own clock serves the plant only after the
    /// chain was found broken; its failsafe acted at its step all the same).
    pub fn noticed_at(&mut self, k: u64) {
        if k >= self.fault_k && self.report.detected_after_s.is_none() {
            self.report.detected_after_s = Some((k - self.fault_k) as f64 * self.dt);
        }
    }

    fn step_inner(
        &mut self,
        k: u64,
        error: &Vector3<f64>,
        mode: Mode,
        height: f64,
        on_ground: bool,
        touchdown_vz: f64,
    ) {
        let t = (k - self.fault_k) as f64 * self.dt;
        self.end_k = k;
        let r = &mut self.report;
        r.max_deviation_m = r.max_deviation_m.max(error.norm());
        r.worst_mode = r.worst_mode.max(mode as u32);
        if mode != Mode::Nominal && r.detected_after_s.is_none() {
            r.detected_after_s = Some(t);
        }
        if mode == Mode::MotorsOff && r.motors_off_after_s.is_none() {
            r.motors_off_after_s = Some(t);
        }
        if mode == Mode::MotorsOff {
            let h = if on_ground { 0.0 } else { height.max(0.0) };
            r.motors_off_height_m = Some(r.motors_off_height_m.map_or(h, |m: f64| m.max(h)));
        }
        if on_ground && self.airborne {
            self.airborne = false;
            r.touchdown_m_s = Some(touchdown_vz);
            if r.worst_mode >= Mode::Land as u32 && touchdown_vz <= MAX_TOUCHDOWN_M_S {
                r.landed = true;
            } else {
                r.lost = true;
            }
        }
        if mode != Mode::Nominal || on_ground {
            self.last_out = Some(k);
        }
        if error.norm() > RECOVERY_BAND_M {
            self.last_off_band = Some(k);
        }
    }

    /// The vehicle was lost (the judge stopped the flight).
    pub fn lost(&mut self) {
        if !self.report.landed {
            self.report.lost = true;
        }
    }

    /// The report so far: recovered once every failsafe is nominal and has stayed so for
    /// [`RECOVERED_HOLD_S`], settled once the error is under the band too (after 0 s: the
    /// fault never took it out).
    pub fn report(&self) -> FaultReport {
        let mut r = self.report;
        let back = |last: Option<u64>| match last {
            _ if r.lost || r.landed => None,
            None => Some(0.0),
            Some(l) if (self.end_k - l) as f64 * self.dt >= RECOVERED_HOLD_S => {
                Some((l + 1 - self.fault_k) as f64 * self.dt)
            }
            Some(_) => None,
        };
        r.recovered_after_s = back(self.last_out);
        r.settled_after_s = back(self.last_out.max(self.last_off_band));
        r
    }

    /// `recovered`, `landed` or `lost`.
    pub fn outcome(&self) -> &'static str {
        outcome(&self.report())
    }
}

/// The chaos table's outcome of a report.
pub fn outcome(r: &FaultReport) -> &'static str {
    if r.lost {
        "lost"
    } else if r.landed {
        "landed"
    } else if r.recovered_after_s.is_some() {
        "recovered"
    } else {
        "lost"
    }
}
