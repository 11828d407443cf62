//! The simulator's loop ([`simulate`]): a PX4 served, its actuator command taken, one sensor
//! period of plant steps, what PX4 senses sent, the offboard flight — one method per phase.

use std::collections::VecDeque;
use std::hash::{DefaultHasher, Hasher};
use std::io;
use std::net::TcpListener;
use std::os::fd::AsRawFd;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use flight::judge::Percentiles;
use flight::scenario::Scenario;
use flight::sim::PlantSide;
use hil_bridge::SensorModel;
use ipc::convert::state_to_msg;
use mavlink::MAVLinkV2MessageRaw;
use nalgebra::{Vector3, Vector4};
use px4_link::bridge::{Phase, Request};
use px4_link::frame::Counters;
use px4_link::receiver::link_status;
use runtime::hil::Hil;

use super::{
    fly_laws, heartbeat, on_offboard_event, Client, ClientEvent, Flight, Offboard, OffboardLaws,
    Ports, Px4Process, SimCounters, SimOutcome, CLIMB_MAX_S, LANDING_S,
};
use crate::hil::{Actuators, Sensors, Truth};
use flight::judge::FlightOutcome;

/// Lockstep with quadstack's laws flying PX4: how long (wall clock) the plant waits for PX4's
/// estimate that is due before it steps on without it. PX4 SITL's threads need the CPU
/// for it; 0.2 s is far beyond their scheduling on a loaded 2-core machine (the lockstep
/// period's p99 is 0.6 ms there), short enough that a PX4 that stopped streaming is found.
const PACE_WAIT: Duration = Duration::from_millis(200);

/// Run the simulator for `sc` until its flight is over (or a signal, or, without an
/// offboard link, `duration_s` of simulated time after PX4's first actuator message).
pub fn simulate(
    sc: &Scenario,
    hil: &Hil,
    lockstep: bool,
    ports: Option<Ports>,
    px4_workdir: Option<&Path>,
    laws: Option<&OffboardLaws>,
) -> Result<SimOutcome> {
    let mut server = Server::open(sc, hil, lockstep, ports, px4_workdir, laws)?;
    server.serve()?;
    Ok(server.finish())
}

/// What a pass of the loop does next.
enum Flow {
    /// On to the next phase of this pass.
    Go,
    /// To the next pass (nothing to step for now, or the client was dropped).
    Again,
    /// The run is over.
    Stop,
}

/// The simulator between its set-up and its end: the HIL port, PX4 (when started here), the
/// plant and its sensors, the offboard link, the loop's clocks and figures.
struct Server<'a> {
    sc: &'a Scenario,
    hil: &'a Hil,
    lockstep: bool,
    omega_max: f64,
    substeps: u64,
    dt_sensor: Duration,
    gps_every: u64,
    state_every: u64,
    hb_every: u64,
    monitor_every: u64,
    att_every: u64,
    imu: SensorModel,
    sensors: Sensors,
    /// PX4's boot (the vehicle at rest, nothing stepping) has noise of its own.
    boot_imu: SensorModel,
    boot_sensors: Sensors,
    boot_us: u64,
    dt_sensor_us: u64,
    counters: SimCounters,
    last_refusal: String,
    drop_after: Option<String>,
    raw: MAVLinkV2MessageRaw,
    buf: Vec<u8>,
    events: Vec<ClientEvent>,
    /// Lockstep: one sensor period per actuator message. Messages that came together (a
    /// client answering sensors queued while it booted) are flown one per step, never merged,
    /// so what is simulated does not depend on how the socket delivered them.
    queued: VecDeque<Actuators>,
    cmd: Option<Actuators>,
    /// Plant steps so far.
    k: u64,
    n_sensor: u64,
    wall0: Instant,
    next_due: Instant,
    waiting_since: Instant,
    flight: Option<Flight>,
    first_actuator_s: Option<f64>,
    stepped_wall: Duration,
    jitter: Vec<f64>,
    periods: Vec<f64>,
    last_send: Option<Instant>,
    completed: bool,
    t_dt: f64,
    /// What PX4 was sent once the plant steps (lockstep: a function of the scenario and PX4's
    /// answers alone), time stamps aside.
    digest: DefaultHasher,
    digested: u64,
    // Dropped in this order (as the locals of the one function this was): the client, the
    // offboard link (its thread joined), the plant, PX4 (killed), the port, the topics.
    client: Option<Client>,
    offboard: Option<Offboard>,
    side: PlantSide,
    _px4: Option<Px4Process>,
    listener: TcpListener,
    ports: Option<Ports>,
}

impl<'a> Server<'a> {
    /// The HIL port bound, PX4 started (when the configuration names it), the plant on the
    /// ground below the trajectory's start with its rotors still, the offboard link opened.
    fn open(
        sc: &'a Scenario,
        hil: &'a Hil,
        lockstep: bool,
        ports: Option<Ports>,
        px4_workdir: Option<&Path>,
        laws: Option<&OffboardLaws>,
    ) -> Result<Self> {
        let listener = TcpListener::bind(hil.listen).with_context(|| {
            format!(
                "binding PX4's simulator port {} (another simulator running?)",
                hil.listen
            )
        })?;
        listener.set_nonblocking(true)?;
        tracing::info!(
            "PX4's simulator: listening on tcp {} ({}, HIL_SENSOR {} Hz, HIL_GPS {} Hz)",
            listener.local_addr()?,
            if lockstep { "lockstep" } else { "real time" },
            hil.sensor_hz,
            hil.gps_hz
        );
        let px4 = match (&hil.px4, px4_workdir) {
            (Some(l), Some(w)) => Some(Px4Process::start(l, w)?),
            (Some(l), None) => Some(Px4Process::start(
                l,
                &std::env::temp_dir().join(format!("quadstack-px4-{}", std::process::id())),
            )?),
            _ => None,
        };

        let mut side = PlantSide::new(sc);
        // On the ground below the trajectory's start, rotors still.
        {
            let p = side.plant_mut();
            let mut s = *p.state();
            s.p.z = 0.0;
            s.rotor = Vector4::zeros();
            p.set_state(s);
        }
        let plant_hz = sc.rates.plant_hz;
        let boot_seed = sc.sensors.seed ^ 0xb007;
        let hover_n = sc.vehicle.mass_kg * sc.mass_estimate_ratio * vehicle::G;
        let offboard = match &hil.offboard {
            // The bridge's own end is a backstop: the flight's end is the judged part's.
            Some(cfg) => Some(Offboard::open(
                cfg,
                hover_n,
                sc.duration_s + CLIMB_MAX_S + LANDING_S,
                laws,
            )?),
            None => None,
        };
        Ok(Self {
            sc,
            hil,
            lockstep,
            omega_max: sc.vehicle.rotor_speed_max_rad_s,
            substeps: hil.sensor_substeps(plant_hz).max(1),
            dt_sensor: Duration::from_secs_f64(1.0 / hil.sensor_hz),
            gps_every: (hil.sensor_hz / hil.gps_hz).round().max(1.0) as u64,
            state_every: (hil.sensor_hz / hil.state_hz).round().max(1.0) as u64,
            hb_every: hil.sensor_hz.round().max(1.0) as u64,
            monitor_every: (plant_hz as f64 / 50.0).round().max(1.0) as u64,
            att_every: (plant_hz / sc.rates.attitude_hz).max(1) as u64,
            imu: SensorModel::new(sc.sensors),
            sensors: Sensors::new(hil, sc.sensors.seed),
            boot_imu: SensorModel::new(hil_bridge::SensorConfig {
                seed: boot_seed,
                ..sc.sensors
            }),
            boot_sensors: Sensors::new(hil, boot_seed),
            boot_us: 0,
            dt_sensor_us: (1e6 / hil.sensor_hz).round() as u64,
            counters: SimCounters::default(),
            last_refusal: String::new(),
            drop_after: None,
            raw: MAVLinkV2MessageRaw::new(),
            buf: vec![0u8; 64 * 1024],
            events: Vec::with_capacity(16),
            queued: VecDeque::with_capacity(16),
            cmd: None,
            k: 0,
            n_sensor: 0,
            wall0: Instant::now(),
            next_due: Instant::now(),
            waiting_since: Instant::now(),
            flight: None,
            first_actuator_s: None,
            stepped_wall: Duration::ZERO,
            jitter: Vec::with_capacity(1 << 16),
            periods: Vec::with_capacity(1 << 16),
            last_send: None,
            completed: false,
            t_dt: 1.0 / plant_hz as f64,
            digest: DefaultHasher::new(),
            digested: 0,
            client: None,
            offboard,
            side,
            _px4: px4,
            listener,
            ports,
        })
    }

    /// The loop: a PX4 served, its actuator command taken, one sensor period of plant steps,
    /// what PX4 senses sent, the offboard link, health — until the run is over.
    fn serve(&mut self) -> Result<()> {
        loop {
            if ipc::stop_requested() {
                tracing::info!("stopped by signal");
                return Ok(());
            }
            let now_sim = self.k as f64 * self.t_dt;
            match self.accept()? {
                Flow::Go => {}
                Flow::Again => continue,
                Flow::Stop => return Ok(()),
            }
            match self.take_actuators(now_sim) {
                Flow::Go => {}
                Flow::Again => continue,
                Flow::Stop => return Ok(()),
            }
            let step_t0 = Instant::now();
            let booting = self.step_plant();
            let t_us = self.boot_us + (self.k as f64 * self.t_dt * 1e6).round() as u64;
            let now = Duration::from_micros(t_us);
            self.send_sensors(booting, t_us, now);
            if self.first_actuator_s.is_some() {
                self.stepped_wall += step_t0.elapsed();
            }
            if let Flow::Stop = self.fly_offboard(now) {
                return Ok(());
            }
            if let Some(p) = self.ports.as_mut() {
                p.health.rejected = self.counters.actuators_refused;
                if !self.last_refusal.is_empty() {
                    p.health.last_refusal = shared_types::put_text(&self.last_refusal);
                    self.last_refusal.clear();
                }
                p.health.stats.tick();
                p.health.maybe_publish()?;
            }
        }
    }

    /// A PX4 to serve; one at a time (another is refused with a reason in the log). `Again`
    /// while none is there and there is nothing to simulate for (time stands still).
    fn accept(&mut self) -> Result<Flow> {
        let hil = self.hil;
        if self.client.is_none() {
            match self.listener.accept() {
                Ok((s, peer)) => {
                    self.counters.connections += 1;
                    tracing::info!("PX4 connected from {peer}");
                    match Client::new(s, peer) {
                        Ok(c) => {
                            self.client = Some(c);
                            self.next_due = Instant::now();
                        }
                        Err(e) => tracing::warn!("{peer}: {e}"),
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if self.waiting_since.elapsed().as_secs_f64() > hil.connect_timeout_s {
                        anyhow::bail!(
                            "no PX4 connected to tcp {} within {} s",
                            hil.listen,
                            hil.connect_timeout_s
                        );
                    }
                    if self.lockstep || self.k == 0 {
                        // Nothing to simulate for: time stands still until PX4 is there.
                        let _ =
                            ipc::poll_fds(&[self.listener.as_raw_fd()], Duration::from_millis(50));
                        return Ok(Flow::Again);
                    }
                }
                Err(e) => return Err(e).context("accepting PX4's connection"),
            }
        } else {
            match self.listener.accept() {
                Ok((s, peer)) => {
                    self.counters.second_clients_refused += 1;
                    self.last_refusal = format!(
                        "a second client from {peer} refused: PX4 from {} is being served",
                        self.client
                            .as_ref()
                            .map_or("?".into(), |c| c.peer.to_string())
                    );
                    tracing::warn!("{}", self.last_refusal);
                    let _ = s.shutdown(std::net::Shutdown::Both);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) => tracing::warn!("accept: {e}"),
            }
        }
        Ok(Flow::Go)
    }

    /// The actuator command for this step: lockstep waits for it, real time takes what came
    /// by the step's deadline. `Again` when the client was dropped, `Stop` on a signal.
    fn take_actuators(&mut self, now_sim: f64) -> Flow {
        let hil = self.hil;
        let lockstep = self.lockstep;
        let Some(c) = self.client.as_mut() else {
            // Real time without a PX4: the plant goes on (rotors stopped) on the wall clock.
            self.next_due += self.dt_sensor;
            std::thread::sleep(self.next_due.saturating_duration_since(Instant::now()));
            return Flow::Go;
        };
        let events = &mut self.events;
        events.clear();
        if lockstep && c.stepping && !self.queued.is_empty() {
            // This step's command came with an earlier one.
        } else if lockstep && c.stepping {
            let t0 = Instant::now();
            loop {
                let left =
                    Duration::from_secs_f64(hil.client_timeout_s).saturating_sub(t0.elapsed());
                if left.is_zero() {
                    events.push(ClientEvent::Gone(format!(
                        "no actuator message from {} for {} s",
                        c.peer, hil.client_timeout_s
                    )));
                    break;
                }
                if ipc::stop_requested() {
                    return Flow::Stop;
                }
                c.read(
                    left.min(Duration::from_millis(100)),
                    &mut self.buf,
                    &mut self.counters,
                    &mut self.last_refusal,
                    events,
                );
                if events.iter().any(|e| matches!(e, ClientEvent::Gone(_)))
                    || events
                        .iter()
                        .any(|e| matches!(e, ClientEvent::Actuators(_)))
                {
                    break;
                }
            }
        } else {
            self.next_due += self.dt_sensor;
            loop {
                let left = self.next_due.saturating_duration_since(Instant::now());
                c.read(
                    left,
                    &mut self.buf,
                    &mut self.counters,
                    &mut self.last_refusal,
                    events,
                );
                if left.is_zero() || events.iter().any(|e| matches!(e, ClientEvent::Gone(_))) {
                    break;
                }
            }
            if !lockstep {
                let late = Instant::now().saturating_duration_since(self.next_due);
                self.jitter.push(late.as_secs_f64() * 1e6);
                if late > 10 * self.dt_sensor {
                    // A pause (the machine, a debugger): the schedule restarts from now.
                    self.next_due = Instant::now();
                }
            }
            // Silent since connecting: not PX4, or a PX4 that is stuck.
            let silent = c
                .last_frame
                .unwrap_or(c.connected_at)
                .elapsed()
                .as_secs_f64();
            if silent > hil.client_timeout_s {
                events.push(ClientEvent::Gone(format!(
                    "{} sent nothing for {} s",
                    c.peer, hil.client_timeout_s
                )));
            }
        }
        let mut gone = None;
        let mut fresh = false;
        for e in events.drain(..) {
            match e {
                ClientEvent::Actuators(a) => {
                    if !c.stepping {
                        c.stepping = true;
                        if self.first_actuator_s.is_none() {
                            self.first_actuator_s = Some(now_sim);
                            self.wall0 = Instant::now();
                        }
                        tracing::info!(
                            "first actuator message at t = {now_sim:.3} s{}",
                            if lockstep {
                                ": lockstep from now on"
                            } else {
                                ""
                            }
                        );
                    }
                    if lockstep {
                        if self.queued.len() < self.queued.capacity() {
                            self.queued.push_back(a);
                        }
                    } else {
                        self.cmd = Some(a);
                        fresh = true;
                    }
                }
                ClientEvent::Gone(why) => gone = Some(why),
            }
        }
        if lockstep {
            if let Some(a) = self.queued.pop_front() {
                self.cmd = Some(a);
                fresh = true;
            }
        }
        // Actuator messages that came before the peer hung up are flown first (in lockstep,
        // whether the close is seen in the same read or the next must not change what is
        // simulated); the drop follows the step.
        if fresh && gone.is_some() {
            self.drop_after = gone.take();
        }
        let Some(why) = gone else {
            return Flow::Go;
        };
        self.counters.clients_dropped += 1;
        self.last_refusal = format!("PX4 link dropped at t = {now_sim:.2} s: {why}");
        tracing::warn!(
            "PX4 link dropped at t = {now_sim:.2} s: {why}; the rotors stop, the next connection is served ({} frames, {} with a bad checksum, {} bytes skipped)",
            c.parser.counters.frames_ok,
            c.parser.counters.bad_crc,
            c.parser.counters.bytes_skipped
        );
        self.drop_client();
        Flow::Again
    }

    /// The client gone: the rotors stop, the next connection is waited for.
    fn drop_client(&mut self) {
        self.client = None;
        self.last_send = None;
        self.cmd = None;
        self.queued.clear();
        self.waiting_since = Instant::now();
    }

    /// One sensor period of plant steps with the command held — except while PX4 boots: until
    /// its first actuator message the vehicle rests on the ground with its rotors stopped,
    /// where nothing changes, so the plant (and its noise and gusts) stands still and only
    /// PX4's clock advances. What follows is then the same whenever PX4 got there. Whether
    /// PX4 is booting.
    fn step_plant(&mut self) -> bool {
        let t_dt = self.t_dt;
        let booting =
            self.first_actuator_s.is_none() && self.cmd.is_none() && self.side.plant().on_ground();
        let rotor_cmd = self.cmd.map_or(Vector4::zeros(), |a| {
            a.rotor_commands(self.hil.rotor_idle_rad_s, self.omega_max)
        });
        if booting {
            self.boot_us += self.dt_sensor_us;
        }
        for _ in 0..if booting { 0 } else { self.substeps } {
            let p = self.side.step_rotors(self.k, &rotor_cmd);
            self.k += 1;
            let k = self.k;
            if let Some((f, judge)) = self
                .flight
                .as_mut()
                .filter(|f| f.ended_at_s.is_none())
                .and_then(|f| f.judge.take().map(|j| (f, j)))
            {
                let mut judge = judge;
                let kf = k - 1 - f.k0;
                let (thrust, _) = self.side.plant().rotor_wrench();
                let rates = self
                    .offboard
                    .as_ref()
                    .map_or(Vector3::zeros(), |o| o.rates_sp);
                if kf.is_multiple_of(self.att_every) {
                    judge.record_command(kf, thrust, &rates);
                }
                let alive = f.lost || judge.step(kf, &p, thrust, &rates);
                f.judge = Some(judge);
                if !alive {
                    f.lost = true;
                    tracing::warn!(
                        "the judge scores the flight lost at t = {:.2} s (error beyond {} m or a crash)",
                        kf as f64 * t_dt,
                        flight::judge::DIVERGED_M
                    );
                }
            }
            if let Some(p) = self.ports.as_mut() {
                if k.is_multiple_of(self.monitor_every) {
                    let x = self.side.truth();
                    let _ = p
                        .monitor
                        .send(state_to_msg(&x, (k as f64 * t_dt * 1e9) as u64, k));
                }
            }
        }
        self.counters.steps = self.k;
        self.n_sensor += 1;
        booting
    }

    /// What PX4 senses at the new instant (`t_us` on PX4's clock): HIL_SENSOR, and at their
    /// rates HIL_GPS, HIL_STATE_QUATERNION and a heartbeat; a client whose socket fails, or
    /// that hung up once its queued commands are flown, is dropped.
    fn send_sensors(&mut self, booting: bool, t_us: u64, now: Duration) {
        let Some(c) = self.client.as_mut() else {
            return;
        };
        let k = self.k;
        let (imu, sensors) = if booting {
            (&mut self.boot_imu, &mut self.boot_sensors)
        } else {
            (&mut self.imu, &mut self.sensors)
        };
        let s = imu.sample(k as f64 * self.t_dt, self.side.plant());
        let plant = self.side.plant();
        let st = plant.state();
        let truth = Truth {
            p: st.p,
            v: st.v,
            q: st.q,
            w: st.w,
            accel: s.accel,
            gyro: s.gyro,
            specific_force: plant.specific_force_body(),
            airspeed: (st.v - self.side.wind()).norm(),
        };
        if self.lockstep && !booting {
            let at = Instant::now();
            if let Some(l) = self.last_send.replace(at) {
                self.periods.push((at - l).as_secs_f64() * 1e6);
            }
        }
        let raw = &mut self.raw;
        let n_sensor = self.n_sensor;
        let mut d = (!booting).then_some(&mut self.digest);
        let mut r = c.send(raw, &sensors.sensor(t_us, &truth), d.as_deref_mut());
        self.counters.sensors_sent += 1;
        if !booting {
            self.digested += 1;
        }
        if r.is_ok() && n_sensor.is_multiple_of(self.gps_every) {
            r = c.send(raw, &sensors.gps(t_us, &truth), d.as_deref_mut());
            self.counters.gps_sent += 1;
        }
        if r.is_ok() && n_sensor.is_multiple_of(self.state_every) {
            r = c.send(raw, &sensors.state(t_us, &truth), d);
        }
        if r.is_ok() && n_sensor.is_multiple_of(self.hb_every) {
            r = c.send(raw, &heartbeat(), None);
        }
        // A peer that hung up with actuator messages still queued: they are flown (and their
        // sensors digested, the writes failing or not) before the drop.
        let peer_gone = self.drop_after.is_some();
        if peer_gone && !self.queued.is_empty() {
            // Not yet: the queue drains first.
        } else if let Some(why) = self.drop_after.take() {
            self.counters.clients_dropped += 1;
            self.last_refusal =
                format!("PX4 link dropped at t = {:.2} s: {why}", now.as_secs_f64());
            tracing::warn!(
                "PX4 link dropped at t = {:.2} s: {why}; the rotors stop, the next connection is served",
                now.as_secs_f64()
            );
            self.drop_client();
        } else if let (Err(e), false) = (r, peer_gone) {
            self.counters.clients_dropped += 1;
            tracing::warn!(
                "PX4 link dropped at t = {:.2} s: sending: {e}",
                now.as_secs_f64()
            );
            self.drop_client();
        }
    }

    /// The offboard link, on simulated time (PX4's clock in lockstep): PX4's messages through
    /// the bridge, the flight climbed, settled, judged and landed, link status. Without one,
    /// the run ends `duration_s` after PX4's first actuator message. `Stop` when it is over.
    fn fly_offboard(&mut self, now: Duration) -> Flow {
        let sc = self.sc;
        let Some(o) = self.offboard.as_mut() else {
            if let Some(t1) = self.first_actuator_s {
                if now.as_secs_f64() - t1 >= sc.duration_s {
                    self.completed = true;
                    return Flow::Stop;
                }
            }
            return Flow::Go;
        };
        let truth = self.side.truth();
        // In lockstep PX4's clock follows the plant, and PX4's estimate stream comes from a
        // thread of its own: on a loaded machine the plant could run ahead of it, and the
        // laws, answering each estimate, would fall silent in simulated time. So while they
        // fly, the plant waits (wall clock, up to PACE_WAIT) for the estimate that is due.
        let pace_from = Instant::now();
        let mut waited = false;
        let mut pending = None;
        loop {
            while let Some(m) = pending.take().or_else(|| o.incoming.try_recv().ok()) {
                o.take(now, &m);
            }
            if o.bridge.phase != Phase::Flying && o.bridge.phase != Phase::Ended {
                o.bridge.hold = truth.p - o.offset.unwrap_or(Vector3::zeros());
                o.bridge.hold.z = o.bridge.hold.z.min(0.0);
            }
            o.bridge.tick(now, &mut o.events);
            let mut events = std::mem::take(&mut o.events);
            for e in events.drain(..) {
                on_offboard_event(e, o, &mut self.flight, sc, self.k, now, &truth);
            }
            o.events = events;
            fly_laws(o, &mut self.flight, now);
            let behind = self.lockstep
                && o.bridge.phase == Phase::Flying
                && o.laws.as_ref().is_some_and(|c| c.estimate_overdue(now));
            if !behind {
                break;
            }
            if pace_from.elapsed() >= PACE_WAIT {
                o.pace_gave_up += 1;
                break;
            }
            if !waited {
                waited = true;
                o.pace_waits += 1;
            }
            match o.incoming.recv_timeout(Duration::from_millis(2)) {
                Ok(m) => pending = Some(m),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        if let Some(f) = self.flight.as_mut().filter(|f| f.ended_at_s.is_none()) {
            let t_now = now.as_secs_f64();
            if f.judge.is_none() {
                f.start_when_settled(sc, &truth, t_now, self.k);
                if f.judge.is_some() {
                    if let Some(c) = o.laws.as_mut() {
                        c.judged_from(now);
                    }
                }
            }
            let r = if f.judge.is_some() {
                let t = (self.k - f.k0) as f64 * self.t_dt;
                if t >= sc.duration_s {
                    f.ended_at_s = Some(t_now);
                    self.completed = !f.lost;
                    o.bridge.request(Request::Land);
                    tracing::info!(
                        "the flight's {} s are over: PX4 is asked to land",
                        sc.duration_s
                    );
                }
                f.segment.sample(t)
            } else {
                sc.trajectory.sample(0.0)
            };
            let off = o.offset.unwrap_or(Vector3::zeros());
            let (v, a) = if f.judge.is_some() {
                (r.v, r.a)
            } else {
                (Vector3::zeros(), Vector3::zeros())
            };
            if f.ended_at_s.is_none() && o.laws.is_none() {
                if let Some(m) = o.bridge.on_position(now, &(r.p - off), &v, &a) {
                    o.send(&m);
                }
            }
        }
        if let Some(p) = self.ports.as_mut() {
            if o.last_status
                .is_none_or(|t| now.saturating_sub(t) >= Duration::from_millis(100))
            {
                o.last_status = Some(now);
                o.status_seq += 1;
                let c: Counters = *o.shared.counters.lock().unwrap_or_else(|e| e.into_inner());
                let _ = p
                    .link
                    .send(link_status(&o.bridge, &c, &o.shared, now, o.status_seq));
            }
        }
        // Landed and disarmed after the end, or PX4 never landing: the run is over.
        if let Some(end) = self.flight.as_ref().and_then(|f| f.ended_at_s) {
            let disarmed = o.bridge.px4.is_some_and(|p| !p.armed);
            if disarmed || now.as_secs_f64() - end > LANDING_S {
                return Flow::Stop;
            }
        }
        if o.bridge.phase == Phase::Ended && self.flight.is_none() {
            return Flow::Stop;
        }
        Flow::Go
    }

    /// The end: the last health, the run's figures logged, PX4's flight judged.
    fn finish(mut self) -> SimOutcome {
        if let Some(o) = self.offboard.as_mut() {
            if let Some(c) = o.laws.as_mut() {
                c.finish();
                tracing::info!(
                    "the laws answered {} of PX4's estimates; the plant waited for a due estimate {} times, {} of them given up after {} ms",
                    c.steps,
                    o.pace_waits,
                    o.pace_gave_up,
                    PACE_WAIT.as_millis()
                );
            }
        }
        if let Some(p) = self.ports.as_mut() {
            let _ = p.health.publish_final();
        }
        let (k, t_dt, counters) = (self.k, self.t_dt, self.counters);
        let wall = self.wall0.elapsed().as_secs_f64();
        let speed = if wall > 0.0 && self.first_actuator_s.is_some() {
            (k as f64 * t_dt - self.first_actuator_s.unwrap_or(0.0)) / wall
        } else {
            0.0
        };
        let n_sensor = self.n_sensor;
        tracing::info!(
            "simulated {:.2} s ({} plant steps, {:.2}× real time since PX4's first actuator message; the plant's own share {:.1} µs per sensor period); HIL: {} connection(s), {} HIL_SENSOR, {} HIL_GPS, {} actuator messages flown, {} refused, {} second client(s) refused, {} dropped",
            k as f64 * t_dt,
            k,
            speed,
            if n_sensor > 0 { self.stepped_wall.as_secs_f64() * 1e6 / n_sensor as f64 } else { 0.0 },
            counters.connections,
            counters.sensors_sent,
            counters.gps_sent,
            counters.actuators_ok,
            counters.actuators_refused,
            counters.second_clients_refused,
            counters.clients_dropped
        );
        tracing::info!(
            "sensor stream digest {:016x} over {} HIL_SENSOR since the plant first stepped",
            self.digest.finish(),
            self.digested
        );
        let sensor_jitter_us = if self.lockstep {
            None
        } else {
            Percentiles::of(&mut self.jitter)
        };
        if let Some(j) = &sensor_jitter_us {
            tracing::info!(
                "HIL_SENSOR lateness against its schedule: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
                j.p50,
                j.p99,
                j.max
            );
        }
        let completed = self.completed;
        let outcome = self.flight.take().and_then(|f| f.judge.map(|j| (j, f.lost, f.early))).map(|(judge, lost, early)| {
            let flown_s = judge.judged_s();
            let (result, _) = judge.finish();
            let m = &result.metrics;
            tracing::info!(
                "PX4's flight, judged: MAE x/y/z {:.3}/{:.3}/{:.3} m, IAE {:.2}/{:.2}/{:.2} m s, max {:.3}/{:.3}/{:.3} m, rate-setpoint chatter {:.3} rad/s{}",
                m.x.mae, m.y.mae, m.z.mae, m.x.iae, m.y.iae, m.z.iae, m.x.max, m.y.max, m.z.max,
                result.effort.chatter_rad_s,
                if lost { ", LOST" } else { "" }
            );
            FlightOutcome {
                result,
                completed: completed && !lost && early.is_none(),
                flown_s,
                ended_early: early,
                wall_s: wall,
                realtime_factor: speed,
                end_to_end_us: None,
                faults: None,
            }
        });
        let lockstep_period_us = Percentiles::of(&mut self.periods);
        if let Some(p) = &lockstep_period_us {
            tracing::info!(
                "lockstep period (HIL_SENSOR to HIL_SENSOR, wall): p50 {:.0} µs, p99 {:.0} µs",
                p.p50,
                p.p99
            );
        }
        SimOutcome {
            outcome,
            speed,
            sensor_jitter_us,
            lockstep_period_us,
            counters,
        }
    }
}
