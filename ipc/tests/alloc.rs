//! Which iceoryx2 publish-subscribe paths allocate, measured on `health` (the one topic that
//! stays publish-subscribe; the control chain uses blackboards, `tests/board.rs`, which do not
//! allocate): receiving must not. Publishing makes exactly one heap
//! allocation per sample inside iceoryx2 0.10's `send_copy` (also with `loan_uninit` +
//! `send`, and with history 0) — asserted, 1000 for 1000 sends, so a change either way (an
//! upstream fix, or a second allocation) shows; blocking on the event is reported.
//! The site (found with a breakpoint in the allocator, gdb backtrace): `Publisher::loan_uninit`
//! → `SampleMutUninit::new` → `ChunkMutSharedState::new` → `Rc::new` (iceoryx2-0.10.0
//! src/port/details/chunk_mut_shared_state.rs:102 through iceoryx2-cal's single-threaded
//! `ArcSyncPolicy`): every loaned sample carries a heap-allocated reference count. Upstream
//! tracks it as eclipse-iceoryx/iceoryx2#101 ("Introduce `Rc` with custom allocator").

use std::time::Duration;

#[global_allocator]
static A: ipc::alloc::Counting = ipc::alloc::Counting;

/// Sends counted one by one.
const SENDS: u64 = 1000;

/// Each of `SENDS` steady-state sends on `health` allocates exactly once (the loaned sample's
/// reference count; README, *`quadstack up`*) and receiving allocates nothing; the blocking
/// wait's allocations are printed, not asserted.
#[test]
fn each_send_allocates_once_and_receiving_does_not() {
    let inst = format!("alloc-{}", std::process::id());
    let bus = ipc::Bus::open(&inst, "alloc-probe").unwrap();
    let mut out = bus
        .outbox::<shared_types::Health>(shared_types::Topic::Health)
        .unwrap();
    let mut inbox = bus
        .inbox::<shared_types::Health>(shared_types::Topic::Health)
        .unwrap();
    let m = |i: u64| shared_types::Health {
        timestamp_ns: i,
        seq: i,
        ..Default::default()
    };
    // Warm up (connections, first samples).
    for i in 0..10 {
        out.send(m(i)).unwrap();
        while inbox.try_next().unwrap().is_some() {}
    }
    let mut sends = 0;
    let mut receives = 0;
    for i in 10..10 + SENDS {
        let a = ipc::alloc::allocations();
        out.send(m(i)).unwrap();
        let b = ipc::alloc::allocations();
        assert!(matches!(
            inbox.wait_next(Duration::from_millis(100)).unwrap(),
            ipc::Received::Message(_)
        ));
        let c = ipc::alloc::allocations();
        sends += b - a;
        receives += c - b;
    }
    eprintln!("allocations per {SENDS}: send {sends}, receive {receives}");
    let send_recv = sends + receives;
    let a1 = ipc::alloc::allocations();
    for _ in 0..20 {
        let _ = inbox.wait_next(Duration::from_millis(1)).unwrap();
    }
    let blocking = ipc::alloc::allocations() - a1;
    eprintln!(
        "allocations: send+receive {send_recv} per {SENDS}, blocking waits {blocking} per 20"
    );
    assert_eq!(receives, 0, "receiving allocates");
    assert_eq!(
        sends, SENDS,
        "iceoryx2 0.10 allocates one reference count per loaned sample: {SENDS} sends made \
         {sends} allocations"
    );
    drop((inbox, out, bus));
    let _ = ipc::Bus::purge(&inst);
}
