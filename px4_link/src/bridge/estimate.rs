//! PX4's estimate: its stream watched, EKF resets re-anchored, the acceleration and the hover
//! thrust estimated; ODOMETRY to a [`State`].

use super::*;

impl Bridge {
    /// The estimate stream stopped while the link carries on: none for [`CHAIN_TIMEOUT_S`]
    /// (since the last one, the link's return or the flight's start), and frames from PX4
    /// came more than the estimate timeout after it — so it is the estimate that stopped, not
    /// the link (a silent link is the link-loss rule's: the stream stops and resumes).
    pub(super) fn estimate_stopped(&self, now: Duration) -> bool {
        let since = self
            .last_estimate
            .max(self.link_back_at)
            .max(self.flight_start);
        let Some(since) = since else { return false };
        let gap = now.saturating_sub(since).as_secs_f64();
        let frames_after = self
            .last_rx
            .is_some_and(|r| r.saturating_sub(since).as_secs_f64() > self.cfg.estimate_timeout_s);
        gap > CHAIN_TIMEOUT_S && frames_after
    }

    /// An estimate arrives: its time, and since when they flow.
    pub(super) fn estimate_came(&mut self, now: Duration) {
        if self.estimate_stale(now) {
            self.estimates_since = Some(now);
        }
        self.last_estimate = Some(now);
    }

    /// ODOMETRY's `reset_counter` changed: PX4's estimator reset its position (a GPS switch,
    /// a fusion restart). The chain's frame is kept: the offset moves so that this estimate
    /// continues the last one given to the chain (its position advanced by its velocity over
    /// the gap), and the jump check sees no jump. A velocity reset is passed on as it is
    /// (a velocity offset would stay wrong for ever): a large one is refused by the chain,
    /// which then flies blind and the vehicle is handed over.
    pub(super) fn reanchor(
        &mut self,
        now: Duration,
        counter: u8,
        state: &mut State,
        out: &mut Vec<Event>,
    ) {
        let reset = self.reset_counter.is_some_and(|c| c != counter);
        self.reset_counter = Some(counter);
        if reset {
            if let Some((t, p, v)) = self.last_out {
                let dt = now.saturating_sub(t).as_secs_f64();
                let before = self.p_offset;
                self.p_offset = p + v * dt - state.p;
                self.resets += 1;
                out.push(Event::Info(format!(
                    "PX4's estimator reset (reset_counter {counter}): re-anchored, the offset moves by {:.2} m",
                    (self.p_offset - before).norm()
                )));
            }
        }
        state.p += self.p_offset;
        self.last_out = Some((now, state.p, state.v));
    }

    /// The acceleration p̈ = R f + g e3 (NED) from HIGHRES_IMU's specific force, if asked for
    /// (`imu_acceleration`) and fresh (as the stack's own IMU estimator does); zero otherwise,
    /// as PX4's estimate carries none.
    pub(super) fn acceleration(&self, now: Duration, q: &UnitQuaternion<f64>) -> Vector3<f64> {
        match self.imu {
            Some((t, f))
                if self.cfg.imu_acceleration
                    && now.saturating_sub(t).as_secs_f64() <= self.cfg.estimate_timeout_s =>
            {
                q * f + Vector3::new(0.0, 0.0, vehicle::G)
            }
            _ => Vector3::zeros(),
        }
    }

    pub(super) fn refuse_estimate(&mut self, reason: String, out: &mut Vec<Event>) {
        self.counters.undecodable += 1;
        if !self.warned_frame {
            self.warned_frame = true;
            out.push(Event::Warn(format!(
                "estimate refused: {reason} (further ones only counted)"
            )));
        }
    }

    /// LOCAL_POSITION_NED + ATTITUDE_QUATERNION: one state once both are fresh, stamped with the
    /// newer one's time.
    pub(super) fn combine(&mut self, now: Duration, out: &mut Vec<Event>) {
        let (Some((tl, pl, p, v)), Some((ta, pa, q, w))) = (self.lpn, self.att) else {
            return;
        };
        let fresh =
            |t: Duration| now.saturating_sub(t).as_secs_f64() <= self.cfg.estimate_timeout_s;
        if !(fresh(tl) && fresh(ta)) {
            return;
        }
        self.estimate_came(now);
        self.last_z = Some(p.z);
        out.push(Event::Estimate {
            state: State {
                p,
                v,
                a: self.acceleration(now, &q),
                q,
                w,
            },
            px4_time_ns: pl.max(pa),
        });
    }

    /// HIGHRES_IMU's specific force along body z: f_z = −T/m, and with PX4's linear thrust model
    /// T = (u/h) m g, the hover thrust h = u g / (−f_z) (on the rotor-speed curve,
    /// h = (r + u) √(g/(−f_z)) − r, [`Bridge::normalise`]); low-passed with τ = 2 s while flying
    /// with the thrust well inside (0, 1) and the vehicle carried by it (f_z < −0.3 g).
    pub(super) fn on_imu(&mut self, now: Duration, f_z: f64) {
        let last = self.last_imu.replace(now);
        if !self.cfg.estimate_hover_thrust || self.phase != Phase::Flying || !f_z.is_finite() {
            return;
        }
        let u = self.last_thrust_norm;
        let airborne =
            matches!((self.last_z, self.start_z), (Some(z), Some(z0)) if z0 - z > AIRBORNE_M);
        if !airborne || !(0.05..=0.95).contains(&u) || f_z > -0.3 * vehicle::G {
            return;
        }
        let Some(last) = last else { return };
        let dt = now.saturating_sub(last).as_secs_f64().min(0.1);
        // The ratio of the low-passed thrust command and specific force (not the low-passed
        // ratio: with the vehicle moving, u and f_z vary and lag each other, and the mean of a
        // ratio is biased where the ratio of means is not).
        let a = dt / HOVER_TAU_S;
        let (mu, mf) = self.hover_means.get_or_insert((u, -f_z));
        *mu += a * (u - *mu);
        *mf += a * (-f_z - *mf);
        let (mu, mf) = (*mu, *mf);
        // The thrust that u gives over the one that holds hover is −f_z/g: linear, u/h;
        // on the rotor-speed curve ((r + u)/(r + h))² ([`Bridge::normalise`]).
        self.hover = match self.idle_ratio() {
            None => mu * vehicle::G / mf,
            Some(r) => (r + mu) * (vehicle::G / mf).sqrt() - r,
        }
        .clamp(0.05, 0.95);
    }
}

/// A unit quaternion from MAVLink's [w, x, y, z], if it is one (norm within 10%; normalised).
pub fn quaternion(q: &[f32; 4]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
    let n = q.norm();
    (n.is_finite() && (0.9..=1.1).contains(&n)).then(|| UnitQuaternion::from_quaternion(q))
}

/// Why an ODOMETRY message is not taken as PX4's estimate.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EstimateRefused {
    #[error("ODOMETRY in frame {0:?} (LOCAL_NED expected)")]
    Frame(MavFrame),
    #[error("ODOMETRY with a quaternion that is not a unit one")]
    NotUnitQuaternion,
    #[error("ODOMETRY velocity in frame {0:?} (BODY_FRD or LOCAL_NED expected)")]
    VelocityFrame(MavFrame),
    #[error("ODOMETRY with non-finite fields")]
    NotFinite,
}

/// ODOMETRY as a state in NED/FRD: pose in MAV_FRAME_LOCAL_NED (PX4's), velocity in the child
/// frame (MAVLink: "in child_frame_id"): BODY_FRD is rotated to NED, LOCAL_NED taken as it is.
pub fn odometry_state(
    o: &mavlink::dialects::common::ODOMETRY_DATA,
) -> Result<State, EstimateRefused> {
    if o.frame_id != MavFrame::MAV_FRAME_LOCAL_NED {
        return Err(EstimateRefused::Frame(o.frame_id));
    }
    let q = quaternion(&o.q).ok_or(EstimateRefused::NotUnitQuaternion)?;
    let p = Vector3::new(o.x as f64, o.y as f64, o.z as f64);
    let vc = Vector3::new(o.vx as f64, o.vy as f64, o.vz as f64);
    let v = match o.child_frame_id {
        MavFrame::MAV_FRAME_BODY_FRD => q * vc,
        MavFrame::MAV_FRAME_LOCAL_NED => vc,
        other => return Err(EstimateRefused::VelocityFrame(other)),
    };
    let w = Vector3::new(o.rollspeed as f64, o.pitchspeed as f64, o.yawspeed as f64);
    if !p
        .iter()
        .chain(v.iter())
        .chain(w.iter())
        .all(|x| x.is_finite())
    {
        return Err(EstimateRefused::NotFinite);
    }
    Ok(State {
        p,
        v,
        a: Vector3::zeros(),
        q,
        w,
    })
}
