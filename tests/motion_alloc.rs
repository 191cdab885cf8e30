//! The orbit planner's update does not allocate: a counting global allocator counts the
//! allocations of this test's thread while it plans, re-plans and steps trajectories.

use active_pose::algo::motion::{
    Angles, AxisLimits, OrbitInput, OrbitLimits, OrbitOutput, OrbitPlanner,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting allocations per thread.
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a const-initialised
// thread-local Cell, which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn orbit_planner_update_does_not_allocate() {
    let axis = AxisLimits {
        max_velocity: 1.5,
        max_acceleration: 3.0,
        max_jerk: 20.0,
    };
    let limits = OrbitLimits {
        azimuth: axis,
        elevation: axis,
        elevation_min: -0.3,
        elevation_max: 1.2,
    };
    let start = Angles {
        azimuth: 3.0,
        elevation: 0.0,
    };
    let mut planner = OrbitPlanner::new(limits, start).unwrap();
    let mut output = OrbitOutput::at_rest(start);
    let targets = [
        (-3.0, 1.0),
        (0.5, 2.0), // clamped
        (2.9, -0.3),
        (-1.0, 0.4),
    ];
    let before = allocations();
    let mut steps = 0;
    let mut replans = 0;
    for round in 0..3 {
        for (azimuth, elevation) in targets {
            let input = OrbitInput {
                target: Angles { azimuth, elevation },
            };
            // Re-target mid-flight in the first rounds, run to the end in the last.
            let n = if round < 2 { 150 } else { 5000 };
            for _ in 0..n {
                let status = planner.update(&input, 0.004, &mut output).unwrap();
                steps += 1;
                replans += usize::from(output.new_calculation);
                if status.finished {
                    break;
                }
            }
        }
        planner.reset(output.position).unwrap();
    }
    let counted = allocations() - before;
    assert!(
        steps > 1000 && replans >= 12,
        "{steps} steps, {replans} re-plans"
    );
    assert_eq!(counted, 0, "{counted} allocations in {steps} updates");
}
