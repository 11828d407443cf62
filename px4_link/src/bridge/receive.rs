//! PX4's messages in ([`Bridge::on_message`]): who PX4 is, its mode and arming, its estimate,
//! its answers.

use super::*;
use mavlink::dialects::common::{ATTITUDE_QUATERNION_DATA, HEARTBEAT_DATA, ODOMETRY_DATA};

impl Bridge {
    /// A frame from the link, decoded.
    pub fn on_message(
        &mut self,
        now: Duration,
        system_id: u8,
        component_id: u8,
        version: MavlinkVersion,
        msg: &MavMessage,
        out: &mut Vec<Event>,
    ) {
        self.now = self.now.max(now);
        let Some(px4) = self.px4.as_mut() else {
            self.find_px4(now, system_id, component_id, version, msg, out);
            return;
        };
        if system_id != px4.system_id {
            self.counters.foreign += 1;
            return;
        }
        if component_id != px4.component_id {
            // Another component of PX4's system (a camera, a router's other client): it says
            // nothing about PX4's link, and its acknowledgements are not PX4's answers.
            return;
        }
        px4.version = version;
        let mut back = false;
        self.last_rx = Some(now);
        if !self.link_up {
            self.link_up = true;
            self.link_back_at = Some(now);
            out.push(Event::Info(
                "link back: frames from PX4 again; the setpoint stream resumes".into(),
            ));
            // PX4 may have rebooted meanwhile (a serial flight controller re-plugged): its
            // streams are asked for again (harmless if they still run).
            back = true;
        }
        if back {
            self.request_streams();
        }
        match msg {
            MavMessage::HEARTBEAT(h) => self.on_heartbeat(now, h, out),
            MavMessage::EXTENDED_SYS_STATE(e) => {
                if let Some(px4) = self.px4.as_mut() {
                    px4.landed_state = Some(e.landed_state);
                }
            }
            // PX4 sends acknowledgements for every component it has heard on the link
            // (mavlink_main.cpp): only those addressed to this bridge (or to nobody) count.
            MavMessage::COMMAND_ACK(a)
                if (a.target_system == 0 || a.target_system == self.cfg.system_id)
                    && (a.target_component == 0 || a.target_component == self.cfg.component_id) =>
            {
                self.on_ack(now, a.command, a.result, a.result_param2, out)
            }
            MavMessage::STATUSTEXT(s) => {
                let text = s
                    .text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string();
                let warn = (s.severity as u32) <= MavSeverity::MAV_SEVERITY_WARNING as u32;
                out.push(if warn {
                    Event::Warn(format!("PX4: {text}"))
                } else {
                    Event::Info(format!("PX4: {text}"))
                });
                if warn {
                    self.status_text = Some((now, text));
                }
            }
            MavMessage::ODOMETRY(o) if self.cfg.estimate == EstimateSource::Odometry => {
                self.on_odometry(now, o, out)
            }
            MavMessage::LOCAL_POSITION_NED(l)
                if self.cfg.estimate == EstimateSource::LocalPosition =>
            {
                let p = Vector3::new(l.x as f64, l.y as f64, l.z as f64);
                let v = Vector3::new(l.vx as f64, l.vy as f64, l.vz as f64);
                if p.iter().chain(v.iter()).all(|x| x.is_finite()) {
                    self.lpn = Some((now, l.time_boot_ms as u64 * 1_000_000, p, v));
                    self.combine(now, out);
                } else {
                    self.refuse_estimate("LOCAL_POSITION_NED with non-finite fields".into(), out);
                }
            }
            MavMessage::ATTITUDE_QUATERNION(a)
                if self.cfg.estimate == EstimateSource::LocalPosition =>
            {
                self.on_attitude(now, a, out)
            }
            MavMessage::HIGHRES_IMU(i) => {
                let f = Vector3::new(i.xacc as f64, i.yacc as f64, i.zacc as f64);
                if f.iter().all(|x| x.is_finite()) {
                    self.imu = Some((now, f));
                    self.on_imu(now, f.z);
                }
            }
            _ => {}
        }
    }

    /// Before PX4 is found: a heartbeat from an autopilot (of the configured system, if one
    /// is) is PX4; anything else is foreign.
    fn find_px4(
        &mut self,
        now: Duration,
        system_id: u8,
        component_id: u8,
        version: MavlinkVersion,
        msg: &MavMessage,
        out: &mut Vec<Event>,
    ) {
        if let MavMessage::HEARTBEAT(h) = msg {
            let autopilot = h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                && !matches!(
                    h.mavtype,
                    MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                );
            if autopilot && self.cfg.target_system.is_none_or(|t| t == system_id) {
                self.px4 = Some(Px4 {
                    system_id,
                    component_id,
                    armed: h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    custom_mode: h.custom_mode,
                    version,
                    landed_state: None,
                });
                self.last_rx = Some(now);
                self.link_up = true;
                self.link_back_at = Some(now);
                self.phase = Phase::Idle;
                out.push(Event::Info(format!(
                    "PX4 found: system {system_id} component {component_id} ({:?}, MAVLink {}), mode {}",
                    h.autopilot,
                    if version == MavlinkVersion::V1 { 1 } else { 2 },
                    mode_name(h.custom_mode)
                )));
                self.request_streams();
                return;
            }
        }
        self.counters.foreign += 1;
    }

    /// PX4's heartbeat: arming and mode changes told; leaving offboard while flying hands the
    /// vehicle over.
    ///
    /// PX4 answers a mode or arming command before its state changes: a heartbeat built in
    /// between (seen in SITL: OFFBOARD accepted, a heartbeat still in AUTO.LOITER 8 ms later,
    /// then OFFBOARD) would read as PX4 leaving the state it just accepted. For
    /// [`ACK_GRACE`] after an acceptance, a heartbeat that contradicts it is not taken (the
    /// next one, a second later, is); one that agrees ends the grace.
    fn on_heartbeat(&mut self, now: Duration, h: &HEARTBEAT_DATA, out: &mut Vec<Event>) {
        let Some(px4) = self.px4.as_mut() else { return };
        let armed = h
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        if let Some(a) = self.acked {
            let agrees = a.armed.is_none_or(|x| x == armed)
                && a.mode
                    .is_none_or(|m| main_mode(m) == main_mode(h.custom_mode));
            if agrees || now.saturating_sub(a.at) > ACK_GRACE {
                self.acked = None;
            } else {
                self.counters.stale_heartbeats += 1;
                return;
            }
        }
        if armed != px4.armed {
            out.push(Event::Info(format!(
                "PX4 {}",
                if armed { "armed" } else { "disarmed" }
            )));
        }
        if h.custom_mode != px4.custom_mode {
            out.push(Event::Info(format!(
                "PX4 mode {} -> {}",
                mode_name(px4.custom_mode),
                mode_name(h.custom_mode)
            )));
        }
        px4.armed = armed;
        let left = main_mode(px4.custom_mode) == PX4_MAIN_OFFBOARD
            && main_mode(h.custom_mode) != PX4_MAIN_OFFBOARD;
        px4.custom_mode = h.custom_mode;
        if left && armed && self.phase == Phase::Flying {
            let sub = ((h.custom_mode >> 24) & 0xff) as u8;
            let asked = self
                .asked_out
                .take()
                .and_then(|(r, at)| (now.saturating_sub(at) <= ASKED_WITHIN).then_some(r));
            let asked = asked.filter(|r| {
                main_mode(h.custom_mode) == PX4_MAIN_AUTO
                    && match r {
                        Request::Land | Request::AutoLand => sub == PX4_SUB_AUTO_LAND,
                        Request::Hold => sub == PX4_SUB_AUTO_LOITER,
                        _ => false,
                    }
            });
            let why = match asked {
                Some(r) => format!(
                    "PX4 left offboard for {}, as asked ({r})",
                    mode_name(h.custom_mode)
                ),
                None => format!(
                    "PX4 left offboard for {} (its failsafe, or the pilot's switch)",
                    mode_name(h.custom_mode)
                ),
            };
            self.hand_over(&why, false, out);
        }
    }

    /// PX4's estimate as ODOMETRY: a state, re-anchored over EKF resets.
    fn on_odometry(&mut self, now: Duration, o: &ODOMETRY_DATA, out: &mut Vec<Event>) {
        match odometry_state(o) {
            Ok(mut state) => {
                state.a = self.acceleration(now, &state.q);
                self.reanchor(now, o.reset_counter, &mut state, out);
                self.last_z = Some(state.p.z);
                self.estimate_came(now);
                out.push(Event::Estimate {
                    state,
                    px4_time_ns: o.time_usec.saturating_mul(1000),
                });
            }
            Err(e) => self.refuse_estimate(e.to_string(), out),
        }
    }

    /// PX4's attitude (with LOCAL_POSITION_NED, the other half of the estimate).
    fn on_attitude(&mut self, now: Duration, a: &ATTITUDE_QUATERNION_DATA, out: &mut Vec<Event>) {
        match quaternion(&[a.q1, a.q2, a.q3, a.q4]) {
            Some(q) => {
                let w = Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64);
                if w.iter().all(|x| x.is_finite()) {
                    self.att = Some((now, a.time_boot_ms as u64 * 1_000_000, q, w));
                    self.combine(now, out);
                } else {
                    self.refuse_estimate("ATTITUDE_QUATERNION with non-finite rates".into(), out);
                }
            }
            None => self.refuse_estimate(
                "ATTITUDE_QUATERNION that is not a unit quaternion".into(),
                out,
            ),
        }
    }
}
