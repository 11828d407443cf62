//! The in-process step loop does not allocate: a 60 s flight and a 6 s flight of the same
//! scenario make the same number of heap allocations (all of them in setup and teardown).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;
static N: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        N.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        N.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[test]
fn the_step_loop_does_not_allocate() {
    let v = quadstack::config::load_vehicle("iris").unwrap();
    let g = position_control::gains::GainSet::defaults();
    // One flight first: the process's one-time lazy initialisations are not the loop's.
    let warm = quadstack::scenario::Scenario::for_matrix(
        &v,
        &g,
        position_control::LawKind::Pid,
        "circular",
        quadstack::scenario::Condition::Wind,
    )
    .unwrap();
    std::hint::black_box(quadstack::sim::run(&warm, None));
    for law in position_control::LawKind::ALL {
        for (traj, cond) in [
            ("circular", quadstack::scenario::Condition::Wind),
            ("hover", quadstack::scenario::Condition::MassStep),
        ] {
            let mut counts = Vec::new();
            for duration in [6.0, 60.0] {
                let mut s =
                    quadstack::scenario::Scenario::for_matrix(&v, &g, law, traj, cond).unwrap();
                s.duration_s = duration;
                if let Some(m) = s.disturbances.mass_step.as_mut() {
                    m.at_s = 3.0;
                }
                let before = N.load(Ordering::Relaxed);
                let (r, _) = quadstack::sim::run(&s, None);
                counts.push(N.load(Ordering::Relaxed) - before);
                assert!(!r.diverged);
            }
            assert_eq!(
                counts[0], counts[1],
                "{law} {traj}: allocations grow with the flight's length"
            );
        }
    }
}
