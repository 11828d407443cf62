//! The iceoryx2 path of a control-chain topic (a blackboard): each write is read once, the
//! initial value is never taken for a message, a bad payload is refused and counted, a second
//! producer is refused with a reason, and neither side allocates.

use std::time::Duration;

use ipc::{Bus, Received};
use shared_types::{Topic, VehicleState};

#[global_allocator]
static A: ipc::alloc::Counting = ipc::alloc::Counting;

/// The tests of this file run one at a time: the allocation count is process-wide.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn state(ts: u64) -> VehicleState {
    VehicleState {
        timestamp_ns: ts,
        seq: ts,
        q_wxyz: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    }
}

#[test]
fn a_board_topic_delivers_each_write_once_refuses_bad_ones_and_does_not_allocate() {
    let _serial = serial();
    let inst = format!("board-{}", std::process::id());
    let prod = Bus::open(&inst, "producer").unwrap();
    let cons = Bus::open(&inst, "consumer").unwrap();
    // No producer yet: the consumer cannot open it (try_inbox), and says so after a wait.
    assert!(cons
        .try_inbox::<VehicleState>(Topic::State)
        .unwrap()
        .is_none());
    let mut out = prod.outbox::<VehicleState>(Topic::State).unwrap();
    let mut inbox = cons.inbox::<VehicleState>(Topic::State).unwrap();
    // The initial (never written) value is not a message.
    assert_eq!(inbox.try_next().unwrap(), None);
    assert_eq!(inbox.producers(), 1);
    assert_eq!(out.consumers(), 1);

    out.send(state(1)).unwrap();
    match inbox.wait_next(Duration::from_secs(2)).unwrap() {
        Received::Message(m) => assert_eq!(m.seq, 1),
        other => panic!("expected seq 1, got {other:?}"),
    }
    // Read once: nothing new until the next write.
    assert_eq!(inbox.try_next().unwrap(), None);

    let mut nan = state(2);
    nan.v_ned_m_s[0] = f64::NAN;
    out.send(nan).unwrap();
    assert_eq!(inbox.try_next().unwrap(), None);
    out.send(state(0)).unwrap(); // older than the last accepted
    assert_eq!(inbox.try_next().unwrap(), None);
    assert_eq!(inbox.rejected(), 2);
    out.send(state(3)).unwrap();
    assert_eq!(inbox.try_next().unwrap().map(|m| m.seq), Some(3));

    // One producer per topic.
    let other = Bus::open(&inst, "intruder").unwrap();
    let e = other
        .outbox::<VehicleState>(Topic::State)
        .err()
        .expect("a second producer is refused");
    assert!(format!("{e:#}").contains("one producer per topic"), "{e:#}");

    // Steady state: publishing and receiving allocate nothing.
    for i in 4..20 {
        out.send(state(i)).unwrap();
        let _ = inbox.try_next().unwrap();
    }
    let a0 = ipc::alloc::allocations();
    for i in 20..1020 {
        out.send(state(i)).unwrap();
        assert!(matches!(
            inbox.wait_next(Duration::from_millis(100)).unwrap(),
            Received::Message(_)
        ));
    }
    let allocs = ipc::alloc::allocations() - a0;
    assert_eq!(
        allocs, 0,
        "1000 sends and receives allocated {allocs} times"
    );
    drop((inbox, out, prod, cons, other));
    let _ = Bus::purge(&inst);
}

/// A board left unreadable (its static config garbled, as by a producer that died while
/// creating it): a consumer skips it instead of failing, and a new producer moves on to the
/// next incarnation's board, which the consumer then reads.
#[test]
fn a_corrupted_board_is_skipped_and_the_next_one_used() {
    let _serial = serial();
    let inst = format!("corrupt-{}", std::process::id());
    let first = Bus::open(&inst, "first").unwrap();
    let old = first.outbox::<VehicleState>(Topic::Monitor).unwrap();
    let want = format!("service_name = \"quadstack/{inst}/monitor/b0\"");
    let prefix = shared_types::iceoryx2_prefix(&inst);
    let config = std::fs::read_dir("/tmp/iceoryx2/services")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
                && std::fs::read_to_string(p).is_ok_and(|t| t.contains(&want))
        })
        .expect("the static config of monitor/b0");
    std::fs::write(&config, "garbled").unwrap();

    let cons = Bus::open(&inst, "consumer").unwrap();
    assert!(
        cons.try_inbox::<VehicleState>(Topic::Monitor)
            .unwrap()
            .is_none(),
        "b0 is unusable and there is no b1 yet"
    );
    let prod = Bus::open(&inst, "producer").unwrap();
    let mut out = prod.outbox::<VehicleState>(Topic::Monitor).unwrap();
    let mut inbox = cons
        .try_inbox::<VehicleState>(Topic::Monitor)
        .unwrap()
        .expect("the new producer's board b1");
    out.send(state(7)).unwrap();
    match inbox.wait_next(Duration::from_secs(2)).unwrap() {
        Received::Message(m) => assert_eq!(m.seq, 7),
        other => panic!("expected seq 7, got {other:?}"),
    }
    drop((inbox, out, old));
    drop((cons, prod, first));
    let _ = Bus::purge(&inst);
}
