//! The Zenoh link under the same inbox/outbox code the processes use: samples arrive intact,
//! consumers are counted, and the inbox's boundary check refuses bad payloads (non-finite,
//! going backwards) and counts them. Two peers in one test process, each with its own iceoryx2
//! node under a unique instance.

use std::sync::Arc;
use std::time::{Duration, Instant};

use ipc::{Bus, Link, Received};
use shared_types::{Topic, VehicleState};
use zenoh_transport::link::ZenohLink;

fn state(ts: u64) -> VehicleState {
    VehicleState {
        timestamp_ns: ts,
        seq: ts,
        ..Default::default()
    }
}

#[test]
fn samples_cross_zenoh_and_bad_ones_are_refused_and_counted() {
    let inst = format!("zl{}", std::process::id());
    let ports = ipc::free_loopback_ports(2).unwrap();
    let (pa, pb) = (ports[0], ports[1]);
    let a: Arc<dyn Link> = Arc::new(ZenohLink::open(&inst, pa, &[]).unwrap());
    let b: Arc<dyn Link> = Arc::new(ZenohLink::open(&inst, pb, &[pa]).unwrap());
    assert_eq!(a.name(), "zenoh");
    let bus_a = Bus::open(&inst, "a").unwrap().with_link(Some(a));
    let bus_b = Bus::open(&inst, "b").unwrap().with_link(Some(b));
    let mut out = bus_a.outbox::<VehicleState>(Topic::State).unwrap();
    assert_eq!(out.consumers(), 0);
    let mut inbox = bus_b.inbox::<VehicleState>(Topic::State).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while out.consumers() != 1 {
        assert!(Instant::now() < deadline, "the subscriber never showed up");
    }

    let mut good = state(10);
    good.p_ned_m = [1.0, -2.0, -3.0];
    out.send(good).unwrap();
    match inbox.wait_next(Duration::from_secs(5)).unwrap() {
        Received::Message(m) => assert_eq!(m.p_ned_m, [1.0, -2.0, -3.0]),
        other => panic!("expected the sample, got {other:?}"),
    }

    let mut nan = state(20);
    nan.v_ned_m_s[1] = f64::NAN;
    out.send(nan).unwrap();
    out.send(state(5)).unwrap(); // older than the last accepted one
    out.send(state(30)).unwrap();
    match inbox.wait_next(Duration::from_secs(5)).unwrap() {
        Received::Message(m) => assert_eq!(m.timestamp_ns, 30),
        other => panic!("expected the sample at 30, got {other:?}"),
    }
    assert_eq!(inbox.rejected(), 2);
    drop((out, inbox, bus_a, bus_b));
    let _ = Bus::purge(&inst);
}
