//! Commands to PX4 and their answers, and the bridge's clock ([`Bridge::tick`]): the stream,
//! the link's loss, offboard and arming, the flight's start and end, the hand-over.

use super::*;

impl Bridge {
    pub(super) fn on_ack(
        &mut self,
        now: Duration,
        command: MavCmd,
        result: MavResult,
        result_param2: i32,
        out: &mut Vec<Event>,
    ) {
        let Some(f) = self.inflight.as_ref() else {
            return;
        };
        if f.command != command {
            return;
        }
        let request = f.request;
        let ground = f.ground;
        match result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.inflight = None;
                // What PX4 accepted is its state from now on, not a heartbeat (≤ 1 s) later:
                // an offboard accepted while PX4 flies must get the chain's setpoints at once.
                // Both kept while the grace of the other runs (offboard, then arming 4 ms on).
                if let Some(px4) = self.px4.as_mut() {
                    let mut a = self
                        .acked
                        .filter(|a| now.saturating_sub(a.at) <= ACK_GRACE)
                        .unwrap_or(Acked {
                            at: now,
                            armed: None,
                            mode: None,
                        });
                    match request {
                        Request::Offboard => {
                            px4.custom_mode = (PX4_MAIN_OFFBOARD as u32) << 16;
                            a.mode = Some(px4.custom_mode);
                        }
                        Request::Arm => {
                            px4.armed = true;
                            a.armed = Some(true);
                        }
                        _ => {}
                    }
                    if matches!(request, Request::Offboard | Request::Arm) {
                        a.at = now;
                        self.acked = Some(a);
                    }
                }
                if request == Request::Offboard && self.cfg.auto_arm && !self.arm_asked {
                    self.arm_asked = true;
                    self.own(Request::Arm);
                }
                out.push(Event::Accepted(request));
            }
            MavResult::MAV_RESULT_IN_PROGRESS => {
                if let Some(f) = self.inflight.as_mut() {
                    f.sent_at = now;
                }
            }
            other => {
                self.inflight = None;
                let mut reason = format!("PX4 refused {request}: {other:?}");
                if result_param2 != 0 {
                    reason.push_str(&format!(" (result_param2 {result_param2})"));
                }
                if let Some((t, text)) = &self.status_text {
                    if now.saturating_sub(*t) < Duration::from_secs(2) {
                        reason.push_str(&format!(" — \"{text}\""));
                    }
                }
                self.refuse(request, reason, ground, out);
            }
        }
    }

    pub(super) fn refuse(
        &mut self,
        request: Request,
        reason: String,
        ground: bool,
        out: &mut Vec<Event>,
    ) {
        // The deployment's own offboard is asked for again after a pause (PX4 refuses it for
        // a while after boot, until its estimate is valid), a bounded number of times; its own
        // arming never (a refusal is PX4's or the pilot's no — a kill switch — and a retry
        // would arm the vehicle when the switch is released, with nobody asking).
        match request {
            Request::Offboard if self.cfg.auto_offboard && !ground => {
                self.offboard_refusals += 1;
                if self.offboard_refusals < AUTO_OFFBOARD_TRIES {
                    self.offboard_asked = false;
                    self.retry_at = Some(self.now + AUTO_RETRY);
                } else {
                    out.push(Event::Warn(format!(
                        "automatic offboard given up after {AUTO_OFFBOARD_TRIES} refusals ({reason}); `gcs offboard` asks anew"
                    )));
                }
            }
            Request::Arm if self.cfg.auto_arm && !ground => {
                out.push(Event::Warn(format!(
                    "{reason}: the bridge does not ask again by itself; arm from the RC, QGroundControl or `gcs arm`"
                )));
            }
            _ => {}
        }
        self.counters.commands_refused += 1;
        self.last_refusal = reason.clone();
        out.push(Event::Refused { request, reason });
    }

    pub(super) fn request_streams(&mut self) {
        let hz = self.cfg.estimate_hz;
        match self.cfg.estimate {
            EstimateSource::Odometry => self.own(Request::Interval { id: 331, hz }),
            EstimateSource::LocalPosition => {
                self.own(Request::Interval { id: 32, hz });
                self.own(Request::Interval { id: 31, hz });
            }
        }
        // HIGHRES_IMU: the acceleration the laws' derivative terms use, and the hover-thrust
        // estimate.
        self.own(Request::Interval { id: 105, hz });
        // EXTENDED_SYS_STATE: whether PX4 is on the ground (thrust 0 is never sent otherwise).
        self.own(Request::Interval {
            id: 245,
            hz: LANDED_STATE_HZ,
        });
    }

    pub(super) fn command_message(&self, f: &InFlight) -> MavMessage {
        let (ts, tc) = self.header_ids();
        let p = f.params;
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: f.command,
            target_system: ts,
            target_component: tc,
            confirmation: (f.tries - 1).min(255) as u8,
        })
    }

    /// The heartbeat of an onboard controller.
    pub fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    /// Time passes: heartbeat, link timeout, the idle stream, commands and their retries,
    /// offboard and arming, the flight's start and end.
    pub fn tick(&mut self, now: Duration, out: &mut Vec<Event>) {
        self.now = now;
        if self
            .last_heartbeat
            .is_none_or(|t| now.saturating_sub(t) >= Duration::from_secs(1))
        {
            self.last_heartbeat = Some(now);
            out.push(Event::Send(Self::heartbeat()));
        }
        let Some(px4) = self.px4 else {
            return;
        };
        if self.link_up
            && self
                .last_rx
                .is_some_and(|t| now.saturating_sub(t).as_secs_f64() > self.cfg.link_timeout_s)
        {
            self.link_up = false;
            self.stream_since = None;
            out.push(Event::Warn(format!(
                "link lost: no frame from PX4 for {:.0} ms; the setpoint stream stops so that PX4's offboard-loss failsafe acts",
                self.cfg.link_timeout_s * 1e3
            )));
        }
        // A stream that paused (link, or the chain) starts its 1 s again.
        if self
            .last_sp
            .is_some_and(|t| now.saturating_sub(t) > Duration::from_millis(500))
        {
            self.stream_since = None;
        }
        if !self.link_up {
            self.estimates_since = None;
            return;
        }
        self.watch_chain(now, out);
        self.idle_stream(now, &px4, out);
        let streamed = self.tick_commands(now, out);
        self.advance_phase(now, &px4, streamed, out);
    }

    /// Flying on the chain's rates: a silent chain, or PX4's estimate stopping, hands the
    /// vehicle over.
    fn watch_chain(&mut self, now: Duration, out: &mut Vec<Event>) {
        if self.phase == Phase::Flying && self.stream == Stream::Attitude {
            let silent = |t: Option<Duration>| {
                t.is_none_or(|t| now.saturating_sub(t).as_secs_f64() > CHAIN_TIMEOUT_S)
            };
            if silent(self.last_chain_sp.max(self.flight_start)) {
                self.hand_over(
                    &format!(
                        "no rate_thrust_sp from the chain for {:.0} ms (a process of it dead or stopped)",
                        CHAIN_TIMEOUT_S * 1e3
                    ),
                    true,
                    out,
                );
            } else if self.estimate_stopped(now) {
                self.hand_over(
                    &format!(
                        "PX4's estimate stream stopped (none for {:.0} ms while PX4's other frames come)",
                        CHAIN_TIMEOUT_S * 1e3
                    ),
                    true,
                    out,
                );
            }
        }
    }

    /// The bridge's own stream while idle.
    fn idle_stream(&mut self, now: Duration, px4: &Px4, out: &mut Vec<Event>) {
        // The bridge's own stream while not flying: zero rates, and zero thrust on the ground
        // — but the hover thrust once PX4 is armed: were offboard engaged in the air (from
        // position mode, say) before the chain's first setpoint, PX4 must not be told to cut
        // its thrust.
        if self.phase == Phase::Idle && self.due(now) {
            let thrust = if px4.armed { self.hover as f32 } else { 0.0 };
            let m = match self.stream {
                Stream::Attitude => self.attitude_target(now, [0.0; 3], thrust),
                Stream::Position => {
                    self.position_target(now, &self.hold, &Vector3::zeros(), &Vector3::zeros())
                }
            };
            self.count_sent(now);
            out.push(Event::Send(m));
        }
    }

    /// The commands: the outstanding one retried or given up on, expired ground requests
    /// dropped, the next one sent. Whether the stream has run long enough for offboard.
    fn tick_commands(&mut self, now: Duration, out: &mut Vec<Event>) -> bool {
        // Commands: one outstanding, retried, given up on.
        if let Some(f) = self.inflight.as_mut() {
            if now.saturating_sub(f.sent_at) >= COMMAND_TIMEOUT {
                if f.tries < COMMAND_TRIES {
                    f.tries += 1;
                    f.sent_at = now;
                    let m = self
                        .command_message(self.inflight.as_ref().unwrap_or_else(|| unreachable!()));
                    out.push(Event::Send(m));
                } else {
                    let (request, ground) = (f.request, f.ground);
                    self.inflight = None;
                    self.refuse(
                        request,
                        format!(
                            "no COMMAND_ACK from PX4 for {request} after {COMMAND_TRIES} tries"
                        ),
                        ground,
                        out,
                    );
                }
            }
        }
        // A ground station's command that waited too long is dropped, not sent late.
        while let (Some((at, expires)), Some(r)) = (self.queued_at.front(), self.queue.front()) {
            if !(*expires && now.saturating_sub(*at) > REQUEST_EXPIRY) {
                break;
            }
            let r = *r;
            self.queue.pop_front();
            self.queued_at.pop_front();
            self.refuse(
                r,
                format!(
                    "{r}: not sent to PX4 within {REQUEST_EXPIRY:?} (others before it); dropped"
                ),
                true,
                out,
            );
        }
        // Offboard only with the stream running > 1 s (it may have paused since it was
        // queued, with the link).
        let streamed = self
            .stream_since
            .is_some_and(|t| now.saturating_sub(t).as_secs_f64() > STREAM_BEFORE_OFFBOARD_S);
        let held = self.queue.front() == Some(&Request::Offboard) && !streamed;
        if self.inflight.is_none() && !held {
            if let Some(request) = self.queue.pop_front() {
                let ground = self.queued_at.pop_front().is_some_and(|(_, g)| g);
                let (command, params) = request.command();
                let f = InFlight {
                    request,
                    command,
                    params,
                    sent_at: now,
                    tries: 1,
                    ground,
                };
                out.push(Event::Send(self.command_message(&f)));
                self.inflight = Some(f);
            }
        }
        streamed
    }

    /// The phase: offboard and arming asked for (when automatic), the flight's start, its end
    /// (PX4 disarmed, or the duration flown), the end of a handed-over flight.
    fn advance_phase(&mut self, now: Duration, px4: &Px4, streamed: bool, out: &mut Vec<Event>) {
        let offboard = main_mode(px4.custom_mode) == PX4_MAIN_OFFBOARD;
        match self.phase {
            Phase::Idle => {
                let retry_ok = self.retry_at.is_none_or(|t| now >= t);
                if self.cfg.auto_offboard
                    && !self.offboard_asked
                    && streamed
                    && retry_ok
                    && !offboard
                {
                    self.offboard_asked = true;
                    self.own(Request::Offboard);
                }
                if self.cfg.auto_arm && offboard && !px4.armed && !self.arm_asked && retry_ok {
                    self.arm_asked = true;
                    self.own(Request::Arm);
                }
                if px4.armed && offboard {
                    self.phase = Phase::Flying;
                    // A flight again after a hand-over keeps the first one's clock (the
                    // chain's steps and the deployment's duration run on).
                    self.flight_start.get_or_insert(now);
                    if self.start_z.is_none() {
                        self.start_z = self.last_z;
                    }
                    self.asked_out = None;
                    out.push(Event::FlightStarted);
                }
            }
            Phase::Flying => {
                let t = now.saturating_sub(self.flight_start.unwrap_or(now));
                if !px4.armed {
                    self.phase = Phase::Ended;
                    let why = format!(
                        "PX4 disarmed the vehicle {:.1} s into the flight",
                        t.as_secs_f64()
                    );
                    out.push(Event::Warn(format!("{why}: the flight ends")));
                    out.push(Event::FlightEnded { early: Some(why) });
                } else if t >= self.duration {
                    self.phase = Phase::Ended;
                    match self.cfg.at_end {
                        AtEnd::Land => self.own(Request::Land),
                        AtEnd::Hold => self.own(Request::Hold),
                        AtEnd::Nothing => {}
                    }
                    out.push(Event::FlightEnded { early: None });
                }
            }
            Phase::HandedOver => {
                let t = now.saturating_sub(self.flight_start.unwrap_or(now));
                if !px4.armed || t >= self.duration {
                    self.phase = Phase::Ended;
                    out.push(Event::FlightEnded {
                        early: Some(
                            self.handed_over
                                .clone()
                                .unwrap_or_else(|| "handed over to PX4".to_string()),
                        ),
                    });
                }
            }
            Phase::WaitPx4 | Phase::Ended => {}
        }
    }
}
