//! The 200 Hz tick allocates nothing of its own: everything is set up when the generator is built.
//!
//! A counting global allocator wraps the system one for this test binary only. With the
//! active-set solver (the default) a tick allocates nothing; Clarabel 0.11, the reference, would
//! rebuild one nested map of its solve timers on every `solve()`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use capstep_common::Axis;
use capstep_common::lipm::LipmPlant;
use capstep_common::pattern::{ComEstimate, PatternGenerator};
use capstep_tests::load_scenario;

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_tick_allocates_nothing() {
    let scenario = load_scenario("paper-push-lipm.toml");
    let p = scenario.params;
    let mut pg = PatternGenerator::new(&p, &scenario.walk).expect("generator");
    let omega = p.model.omega();
    let mut plant =
        Axis::BOTH.map(|a| LipmPlant::new(pg.footsteps().zmp_ref(0.0, a), omega, p.model.mass_kg));
    let period = p.timing.control_period_s;
    let mut counted_ticks = 0;
    // 12 s: standing, weight shift, steps, and the first push with footstep adjustment.
    for k in 0..2400 {
        let t = k as f64 * period;
        let est = ComEstimate {
            pos: [plant[0].pos, plant[1].pos],
            vel: [plant[0].vel, plant[1].vel],
        };
        // The first ticks may warm up lazily initialised state; count from 0.5 s on.
        COUNTING.store(k >= 100, Ordering::Relaxed);
        let out = pg.tick(t, &est, [0.0; 2]);
        COUNTING.store(false, Ordering::Relaxed);
        let out = out.expect("tick");
        counted_ticks += usize::from(k >= 100);
        let force = scenario.push_force(t);
        for axis in Axis::BOTH {
            let a = axis.index();
            plant[a].step(period, |tau| out.plan.sample(axis, t + tau).zmp, force[a]);
        }
    }
    assert_eq!(counted_ticks, 2300);
    // The push made the MPC move a foothold: the adjusting path was exercised.
    assert!(pg.footsteps().footholds().iter().any(|f| {
        f.fixed
            .is_some_and(|x| (x[0] - f.reference[0]).abs() > 0.01)
    }));
    // The active-set solver (the default) allocates nothing at all.
    assert_eq!(
        p.mpc.solver,
        capstep_common::params::QpSolverKind::ActiveSet
    );
    let n = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(n, 0, "{n} allocations in {counted_ticks} ticks");
}
