//! The link's two halves: [`Telemetry`] (the stack's topics out over Zenoh) and [`Requests`]
//! (an operator's queries in, sent on to the stack, answered from its replies).

use super::*;

/// The flight's own gains as position_control starts with them, over the defaults.
pub(super) fn flight_gains(d: &Deployment) -> GainSet {
    GainSet::defaults().with(d.scenario.law)
}

/// The stack's side of the requests: change requests and vehicle commands out, their answers
/// in, the ones waiting, what position_control's configuration is.
pub(super) struct Requests {
    gains_out: Outbox<GainsRequest>,
    law_out: Outbox<LawRequest>,
    traj_out: Outbox<TrajectoryRequest>,
    vehicle_out: Outbox<shared_types::VehicleCommand>,
    results: Inbox<ChangeResult>,
    pub(super) control: Control,
    pending: BTreeMap<u64, Pending>,
    next_id: u64,
    pub(super) counts: Counts,
}

impl Requests {
    pub(super) fn open(bus: &ipc::Bus, d: &Deployment) -> Result<Self> {
        Ok(Self {
            gains_out: bus.outbox(Topic::Gains)?,
            law_out: bus.outbox(Topic::Law)?,
            traj_out: bus.outbox(Topic::Trajectory)?,
            vehicle_out: bus.outbox(Topic::VehicleCommand)?,
            results: bus.inbox(Topic::ChangeResult)?,
            control: Control {
                gains: flight_gains(d),
                active: d.scenario.law.kind(),
                version: 0,
                rules: flight::rules::LoopModel::of(&d.scenario),
            },
            pending: BTreeMap::new(),
            next_id: REQUEST_ID_BASE,
            counts: Counts::default(),
        })
    }

    /// The answers (position_control's, the MAVLink bridge's): each to its query, an applied
    /// gain change also on its `gains/applied` key, the configuration republished.
    pub(super) fn take_answers(
        &mut self,
        session: &zenoh::Session,
        id: &str,
        pub_control: &zenoh::pubsub::Publisher<'_>,
        encoding: Encoding,
    ) -> Result<()> {
        while let Some(r) = self.results.try_next()? {
            // position_control's answers carry its configuration; the MAVLink bridge's do not.
            if r.what != shared_types::ChangeKind::Vehicle as u32 {
                self.control.learn(&r);
            }
            let Some(p) = self.pending.remove(&r.request_id) else {
                continue;
            };
            let reply = answer(&mut self.control, &p, &r);
            if let Kind::Gains(l) = p.what {
                if r.accepted == 1 {
                    // As the replies: reliable, express, above telemetry.
                    let _ = session
                        .put(key(id, &keys::gains_applied(l.name())), reply.clone())
                        .encoding(ZEncoding::APPLICATION_JSON)
                        .timestamp(session.new_timestamp())
                        .congestion_control(CongestionControl::Block)
                        .priority(Priority::InteractiveHigh)
                        .express(true)
                        .wait();
                }
            }
            if r.accepted == 1 {
                self.counts.answered += 1;
            } else {
                self.counts.refused += 1;
                self.counts.last_refusal = text(&r.reason);
            }
            reply_to(&p.query, reply);
            publish_control(
                pub_control,
                &self.control,
                encoding,
                session.new_timestamp(),
            );
        }
        Ok(())
    }

    /// Requests not answered in time: refused to their asker.
    pub(super) fn expire(&mut self, now: Instant) {
        let late: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now >= p.deadline)
            .map(|(k, _)| *k)
            .collect();
        for k in late {
            if let Some(p) = self.pending.remove(&k) {
                self.counts.refused += 1;
                reply_to(
                    &p.query,
                    error(match p.what {
                        Kind::Vehicle(_) => {
                            "the MAVLink bridge did not answer in time (PX4 unanswered?)"
                        }
                        _ => "position_control did not answer in time; the request expired and will not be applied",
                    }),
                );
            }
        }
    }

    /// One query: answered at once, refused, or sent on (its answer then waits in `pending`).
    pub(super) fn take_query(
        &mut self,
        query: Query,
        bus: &ipc::Bus,
        id: &str,
        fence: &Geofence,
        now: Instant,
    ) {
        let prefix = key(id, "");
        let suffix = query
            .key_expr()
            .as_str()
            .strip_prefix(&prefix)
            .unwrap_or("")
            .to_string();
        let body: Vec<u8> = query
            .payload()
            .map(|p| p.to_bytes().to_vec())
            .unwrap_or_default();
        match handle(&suffix, &body, &self.control, fence) {
            Ok(Handled::Reply(v)) => reply_to(&query, v.to_string().into_bytes()),
            // Only to a running position_control: a request sent while none is (a restart's
            // window) would stay in the topic's history and be applied by the next one, after
            // the operator was told it was not; and the flight recorder reads these topics
            // too, so a delivery alone does not say position_control heard it.
            Ok(Handled::Send(..)) if !position_control_alive(bus) => {
                self.counts.refused += 1;
                reply_to(&query, error("position_control is not running"));
            }
            Ok(Handled::Send(what, kind)) => self.send_change(query, &what, kind, now),
            Ok(Handled::Vehicle(c)) => self.send_vehicle(query, c, now),
            Err(e) => {
                self.counts.refused += 1;
                self.counts.last_refusal = e.to_string();
                reply_to(&query, error(e.to_string()));
            }
        }
    }

    /// A change to position_control, never applied after the time this link waits for its
    /// answer.
    pub(super) fn send_change(
        &mut self,
        query: Query,
        what: &ChangeWhat,
        kind: Kind,
        now: Instant,
    ) {
        self.next_id += 1;
        let deadline_ns =
            shared_types::monotonic_ns().saturating_add(ANSWER_TIMEOUT.as_nanos() as u64);
        let sent = match request_of(what, self.next_id, 0, deadline_ns) {
            Request::Gains(m) => self.gains_out.send(*m),
            Request::Law(m) => self.law_out.send(m),
            Request::Trajectory(m) => self.traj_out.send(m),
        };
        match sent {
            Ok(n) if n >= 1 => {
                // Sent first: the margins of the gains it sets are computed while
                // position_control applies them, for the answer.
                let control = &self.control;
                let margins = match (what, kind) {
                    (ChangeWhat::Gains(patch), Kind::Gains(l)) => control
                        .gains
                        .get(l)
                        .patched(patch)
                        .ok()
                        .map(|g| margins_json(&control.rules, &g)),
                    (_, Kind::Law(l)) => Some(margins_json(&control.rules, &control.gains.get(l))),
                    _ => None,
                };
                self.pending.insert(
                    self.next_id,
                    Pending {
                        query,
                        what: kind,
                        deadline: now + ANSWER_TIMEOUT + ANSWER_GRACE,
                        margins,
                    },
                );
            }
            Ok(_) => {
                self.counts.refused += 1;
                reply_to(&query, error("position_control is not listening"));
            }
            Err(e) => {
                self.counts.refused += 1;
                reply_to(&query, error(format!("sending the request: {e}")));
            }
        }
    }

    /// A command for PX4, through the MAVLink bridge.
    pub(super) fn send_vehicle(
        &mut self,
        query: Query,
        c: shared_types::VehicleCommandKind,
        now: Instant,
    ) {
        self.next_id += 1;
        let m = shared_types::VehicleCommand {
            request_id: self.next_id,
            command: c as u32,
            ..Default::default()
        };
        match self.vehicle_out.send(m) {
            Ok(n) if n >= 1 => {
                self.pending.insert(
                    self.next_id,
                    Pending {
                        query,
                        what: Kind::Vehicle(c),
                        deadline: now + VEHICLE_ANSWER_TIMEOUT,
                        margins: None,
                    },
                );
            }
            Ok(_) => {
                self.counts.refused += 1;
                reply_to(
                    &query,
                    error("no MAVLink bridge is listening: this deployment flies no PX4"),
                );
            }
            Err(e) => {
                self.counts.refused += 1;
                reply_to(&query, error(format!("sending the command: {e}")));
            }
        }
    }
}

/// Telemetry out: the state and tracking at the telemetry rate, health and the configuration
/// at 1 Hz, from what the stack's topics say.
pub(super) struct Telemetry {
    pub_state: zenoh::pubsub::Publisher<'static>,
    pub_tracking: zenoh::pubsub::Publisher<'static>,
    pub_health: zenoh::pubsub::Publisher<'static>,
    pub(super) pub_control: zenoh::pubsub::Publisher<'static>,
    pub_thrust: zenoh::pubsub::Publisher<'static>,
    pub_rates: zenoh::pubsub::Publisher<'static>,
    /// The plant's monitor topic, once the plant has created it.
    monitor: Option<Inbox<VehicleState>>,
    /// The chain's setpoints, once their producers have created the topics: position_control's
    /// thrust vector (T_d, r3d, yaw) and attitude_control's body rates and thrust.
    thrust_in: Option<Inbox<shared_types::ThrustVectorSetpoint>>,
    rates_in: Option<Inbox<shared_types::RateThrustSetpoint>>,
    last_thrust: Option<shared_types::ThrustVectorSetpoint>,
    last_rates: Option<shared_types::RateThrustSetpoint>,
    segment: flight::judge::Segment,
    healths: BTreeMap<u32, Health>,
    period: Duration,
    next_state: Instant,
    next_slow: Instant,
    last_state: Option<VehicleState>,
    /// The session: its clock stamps each sample with the time it was published.
    session: zenoh::Session,
}

impl Telemetry {
    pub(super) fn open(session: &zenoh::Session, id: &str, d: &Deployment) -> Result<Self> {
        let telemetry = |suffix: &str| {
            session
                .declare_publisher(key(id, suffix))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::DataLow)
                .wait()
                .map_err(|e| anyhow!("zenoh publisher {suffix}: {e}"))
        };
        let now = Instant::now();
        Ok(Self {
            pub_state: telemetry(keys::STATE)?,
            pub_tracking: telemetry(keys::TRACKING)?,
            pub_health: telemetry(keys::HEALTH)?,
            pub_control: telemetry(keys::CONTROL)?,
            pub_thrust: telemetry(keys::THRUST_SETPOINT)?,
            pub_rates: telemetry(keys::RATE_SETPOINT)?,
            monitor: None,
            thrust_in: None,
            rates_in: None,
            last_thrust: None,
            last_rates: None,
            segment: flight::judge::Segment::initial(&d.scenario),
            healths: BTreeMap::new(),
            period: Duration::from_secs_f64(1.0 / d.ground_link.telemetry_hz),
            next_state: now,
            next_slow: now,
            last_state: None,
            session: session.clone(),
        })
    }

    /// What the stack's topics say now: the flight's state, each process's health, the
    /// reference position_control flies.
    pub(super) fn take(
        &mut self,
        bus: &ipc::Bus,
        health_in: &mut Inbox<Health>,
        references: &mut Inbox<ReferenceSegment>,
    ) -> Result<()> {
        if self.monitor.is_none() {
            self.monitor = bus.try_inbox(Topic::Monitor)?;
        }
        if let Some(m) = self.monitor.as_mut() {
            if let Some(s) = m.latest()? {
                self.last_state = Some(s);
            }
        }
        if self.thrust_in.is_none() {
            self.thrust_in = bus.try_inbox(Topic::ThrustVectorSp)?;
        }
        if let Some(m) = self.thrust_in.as_mut() {
            if let Some(s) = m.latest()? {
                // position_control's "no setpoint on this step" answer carries none.
                if s.no_output == 0 {
                    self.last_thrust = Some(s);
                }
            }
        }
        if self.rates_in.is_none() {
            self.rates_in = bus.try_inbox(Topic::RateThrustSp)?;
        }
        if let Some(m) = self.rates_in.as_mut() {
            if let Some(s) = m.latest()? {
                self.last_rates = Some(s);
            }
        }
        while let Some(h) = health_in.try_next()? {
            self.healths.insert(h.process, h);
        }
        while let Some(m) = references.try_next()? {
            if let Some(seg) = runtime::convert::segment_of(&m) {
                self.segment = seg;
            }
        }
        Ok(())
    }

    /// What is due: the state and tracking, and each second health and the configuration.
    pub(super) fn publish(&mut self, now: Instant, control: &Control, encoding: Encoding) {
        if now < self.next_state && now < self.next_slow {
            return;
        }
        let ts = self.session.new_timestamp();
        if now >= self.next_state {
            self.next_state += self.period;
            if self.next_state < now {
                self.next_state = now + self.period;
            }
            if let Some(s) = &self.last_state {
                let tracking = runtime::convert::tracking(&self.segment, s);
                put(
                    &self.pub_tracking,
                    encoding,
                    &tracking,
                    || tracking_json(&tracking),
                    ts,
                );
                put(&self.pub_state, encoding, s, || state_json(s), ts);
            }
            if let Some(t) = &self.last_thrust {
                put(&self.pub_thrust, encoding, t, || thrust_json(t), ts);
            }
            if let Some(r) = &self.last_rates {
                put(&self.pub_rates, encoding, r, || rates_json(r), ts);
            }
        }
        if now >= self.next_slow {
            self.next_slow = now + Duration::from_secs(1);
            match encoding {
                Encoding::Json => {
                    let hs: Vec<Value> = self.healths.values().map(health_json).collect();
                    let _ = self
                        .pub_health
                        .put(Value::Array(hs).to_string())
                        .encoding(ZEncoding::APPLICATION_JSON)
                        .timestamp(ts)
                        .wait();
                }
                // One wire-codec `Health` sample per process.
                Encoding::Wire => {
                    for h in self.healths.values() {
                        put(&self.pub_health, Encoding::Wire, h, || Value::Null, ts);
                    }
                }
            }
            publish_control(&self.pub_control, control, encoding, ts);
        }
    }
}
