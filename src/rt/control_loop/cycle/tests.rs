//! The loop's cycles driven on a manual clock: views, holds, and how slow cycles are
//! counted.

use super::*;
use crate::algo::motion::StepStatus;
use crate::algo::policy::{Decision, RandomPolicy, ViewState};
use crate::msg::Observation;
use crate::platform::clock::ManualClock;
use crate::rt::decisions::InlineDecisions;
use std::mem::MaybeUninit;

const PERIOD_NS: u64 = 10_000_000;

/// A slow telemetry read, once: `real_ns` of the thread's own CPU work (`busy`) or
/// of the thread blocked as if the host stalled it (not `busy`), and the loop's
/// clock moved on by `clock_ns` meanwhile.
#[derive(Clone, Copy)]
struct Slow {
    busy: bool,
    real_ns: u64,
    clock_ns: u64,
}

impl Slow {
    /// `ns` of CPU work, the loop's clock moving with it.
    fn busy(ns: u64) -> Self {
        Self {
            busy: true,
            real_ns: ns,
            clock_ns: ns,
        }
    }
}

/// A vehicle at rest at `at`; its first poll is `slow` if given. It flies the
/// setpoints only while `following`.
struct AtRest {
    at: ViewAngles,
    slow: Option<Slow>,
    clock: std::rc::Rc<ManualClock>,
    sent: Vec<OrbitSetpoint>,
    following: bool,
    /// Polls that are `slow` (the first ones).
    slow_polls: u32,
    /// Stolen (ten ticks on every CPU) during the slow poll, if given.
    steal: Option<crate::platform::steal::StealProbe>,
    /// Polls so far, and those in which the vehicle is lost (not alive).
    polls: u64,
    lost: std::ops::Range<u64>,
    /// The failsafe notices reported, with the poll count when they came.
    notices: Vec<(u64, crate::rt::control_loop::FailsafeNotice)>,
}

impl VehicleIo for AtRest {
    fn poll(&mut self, _now: LoopNs) -> Telemetry {
        if let (Some(slow), 1..) = (self.slow, self.slow_polls) {
            self.slow_polls -= 1;
            if slow.busy {
                let t0 = crate::platform::clock::thread_cpu_ns();
                while crate::platform::clock::thread_cpu_ns().saturating_sub(t0) < slow.real_ns {
                    std::hint::spin_loop();
                }
            } else {
                std::thread::sleep(std::time::Duration::from_nanos(slow.real_ns));
            }
            self.clock.advance(slow.clock_ns);
            if let Some(p) = &self.steal {
                p.steal_everywhere(10);
            }
        }
        let alive = !self.lost.contains(&self.polls);
        self.polls += 1;
        Telemetry {
            angles: Some(self.at),
            rates: [0.0; 2],
            alive,
            following: self.following,
        }
    }
    fn send(&mut self, _now: LoopNs, sp: &OrbitSetpoint) -> bool {
        self.sent.push(*sp);
        true
    }
    fn failsafe(&mut self, _now: LoopNs, notice: crate::rt::control_loop::FailsafeNotice) {
        self.notices.push((self.polls, notice));
    }
}

/// A frame from rig camera 0 in the cycles `fresh` says, a new scene frame each.
struct Frames {
    slot: Box<MaybeUninit<Observation>>,
    cycle: u64,
    has: bool,
    fresh: fn(u64) -> bool,
    clock: std::rc::Rc<ManualClock>,
}

impl ObservationIo for Frames {
    fn receive(&mut self) -> bool {
        let k = self.cycle;
        self.cycle += 1;
        if !(self.fresh)(k) {
            return false;
        }
        // SAFETY: initialised in `test_loop` (once: zeroing 3.6 MB each cycle would
        // overrun the observation stage's budget by itself).
        let obs = unsafe { self.slot.assume_init_mut() };
        obs.sequence = k;
        obs.frame = k;
        obs.capture_ns = self.clock.now().get();
        obs.publish_ns = obs.capture_ns;
        obs.camera_index = 0;
        self.has = true;
        true
    }
    fn current(&self) -> Option<&Observation> {
        // SAFETY: init_in_place initialised the slot before `has` was set.
        self.has.then(|| unsafe { self.slot.assume_init_ref() })
    }
}

struct Nowhere;
impl OutputIo for Nowhere {
    fn fused(&mut self, _: &FusedEstimate) {}
    fn timings(&mut self, _: &StageTimings) {}
}

/// Goes straight to the target.
struct Jump;
impl Trajectory for Jump {
    fn reset(&mut self, _: ViewAngles) {}
    fn step(&mut self, target: ViewAngles, _: f64) -> (OrbitSetpoint, StepStatus) {
        let sp = OrbitSetpoint::at_rest(target);
        (sp, StepStatus::Finished)
    }
}

type TestLoop = ControlLoop<AtRest, Frames, Nowhere, InlineDecisions<RandomPolicy>, Jump>;

/// The loop's I/O: a vehicle at rest at `at` (its first poll `slow`, following the
/// setpoints if `following`) and frames from `slot` in the cycles `fresh` says.
fn at_rest_io(
    at: ViewAngles,
    clock: &std::rc::Rc<ManualClock>,
    slot: Box<MaybeUninit<Observation>>,
    slow: Option<Slow>,
    fresh: fn(u64) -> bool,
    following: bool,
) -> LoopIo<AtRest, Frames, Nowhere> {
    LoopIo {
        vehicle: AtRest {
            at,
            slow,
            clock: clock.clone(),
            sent: Vec::new(),
            following,
            slow_polls: 1,
            steal: None,
            polls: 0,
            lost: 0..0,
            notices: Vec::new(),
        },
        observations: Frames {
            slot,
            cycle: 0,
            has: false,
            fresh,
            clock: clock.clone(),
        },
        outputs: Nowhere,
    }
}

fn test_loop(fresh: fn(u64) -> bool, slow: Option<Slow>) -> (TestLoop, std::rc::Rc<ManualClock>) {
    let rig = Rig::panoptic_hd();
    let at = rig.angles(0);
    let clock = std::rc::Rc::new(ManualClock::new(LoopNs::new(1_000_000_000)));
    let mut slot = Box::new_uninit();
    Observation::init_in_place(&mut slot);
    let io = at_rest_io(at, &clock, slot, slow, fresh, true);
    let decisions = InlineDecisions::new(RandomPolicy::new(4, 1));
    let lp = ControlLoop::new(LoopConfig::default(), rig, io, decisions, Jump, at, 0);
    (lp, clock)
}

fn step(lp: &mut TestLoop, clock: &ManualClock) {
    lp.cycle(clock, clock.now());
    clock.advance(PERIOD_NS);
}

#[test]
fn a_vehicle_that_stops_following_restarts_the_trajectory_from_where_it_is() {
    let rig = Rig::panoptic_hd();
    let start = rig.angles(0);
    let clock = std::rc::Rc::new(ManualClock::new(LoopNs::new(1_000_000_000)));
    let mut slot = Box::new_uninit();
    Observation::init_in_place(&mut slot);
    let axis = crate::algo::motion::AxisLimits {
        max_velocity: 1.0,
        max_acceleration: 2.0,
        max_jerk: 10.0,
    };
    let limits = crate::algo::motion::OrbitLimits {
        azimuth: axis,
        elevation: axis,
        elevation_min: -0.5,
        elevation_max: 1.5,
    };
    let planner = crate::algo::motion::OrbitPlanner::new(limits, start).unwrap();
    let io = at_rest_io(start, &clock, slot, None, |_| true, false);
    let decisions = InlineDecisions::new(RandomPolicy::new(4, 1));
    let mut lp = ControlLoop::new(LoopConfig::default(), rig, io, decisions, planner, start, 0);
    // Out of offboard, at the target: settled, but no view is taken. The vehicle
    // is then moved 0.6 rad away (a pilot, or the hold drifted).
    let away = ViewAngles {
        azimuth: start.azimuth + 0.6,
        elevation: start.elevation,
    };
    for k in 0..50 {
        if k == 20 {
            lp.vehicle_mut().at = away;
        }
        lp.cycle(&*clock, clock.now());
        clock.advance(PERIOD_NS);
    }
    assert_eq!(
        lp.counters().views,
        0,
        "a view was taken while not following"
    );
    assert_eq!(lp.counters().not_following_cycles, 50);
    // Azimuth differences, wrapped to (-pi, pi].
    let d_az = |a: f64, b: f64| {
        (a - b + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
    };
    let last = *lp.vehicle_mut().sent.last().unwrap();
    assert!(
        d_az(last.angles.azimuth, away.azimuth).abs() < 1e-3,
        "streamed {last:?}, the vehicle is at {away:?}"
    );
    // Following again: the stream leads from where the vehicle is back to the
    // target within the velocity limit (no jump), and the first view is taken
    // there.
    lp.vehicle_mut().following = true;
    let n0 = lp.vehicle_mut().sent.len();
    for _ in 0..400 {
        let sp = lp.vehicle_mut().sent.last().unwrap().angles;
        lp.vehicle_mut().at = sp;
        lp.cycle(&*clock, clock.now());
        clock.advance(PERIOD_NS);
    }
    let sent = &lp.vehicle_mut().sent[n0 - 1..];
    let worst = sent
        .windows(2)
        .map(|w| d_az(w[1].angles.azimuth, w[0].angles.azimuth).abs())
        .fold(0.0, f64::max);
    assert!(worst <= 1.0 * 0.01 + 1e-9, "a step of {worst} rad in 10 ms");
    // The first view is at `start`: the stream went back there.
    assert!(lp.counters().views >= 1, "no view after following again");
}

/// Reads the feature map a view hands over, insists it is finite, and stops.
struct MapReader(EvidenceNeed);

impl crate::algo::policy::Policy for MapReader {
    fn name(&self) -> &'static str {
        "map-reader"
    }
    fn needs(&self) -> EvidenceNeed {
        self.0
    }
    fn decide(&mut self, s: &ViewState) -> Decision {
        let e = s.evidence.expect("the evidence it needs");
        assert!(e.features.iter().all(|v| v.is_finite()), "a bad map got in");
        Decision::Stop
    }
}

#[test]
fn a_view_whose_feature_map_is_not_finite_is_not_taken_and_is_counted() {
    for need in [EvidenceNeed::MultiTarget, EvidenceNeed::SingleTarget] {
        let rig = Rig::panoptic_hd();
        let at = rig.angles(0);
        let clock = std::rc::Rc::new(ManualClock::new(LoopNs::new(1_000_000_000)));
        let mut slot = Box::new_uninit();
        let obs = Observation::init_in_place(&mut slot);
        obs.people = 1;
        obs.detections[0].feature[0] = 1.0;
        let io = at_rest_io(at, &clock, slot, None, |_| true, true);
        let decisions = InlineDecisions::new(MapReader(need));
        // Budgets of 10 s: an overrun (a cycle preempted on a loaded machine) would
        // hold a cycle and skip a frame this test counts.
        let cfg = LoopConfig {
            stage_budget_us: [10_000_000; STAGES],
            cycle_budget_us: 10_000_000,
            ..LoopConfig::default()
        };
        let mut lp = ControlLoop::new(cfg, rig, io, decisions, Jump, at, 0);
        // Every frame is due (a new scene frame at the settled camera); the odd
        // ones carry a NaN or an infinity in both kinds of map.
        for k in 0..40u64 {
            let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][k as usize % 3];
            let v = if k % 2 == 1 { bad } else { 0.0 };
            // SAFETY: initialised above.
            let obs = unsafe { lp.observations.slot.assume_init_mut() };
            obs.image_map[777] = v;
            obs.crop_maps[0][crate::msg::MAP_LEN - 1] = v;
            lp.cycle(&*clock, clock.now());
            clock.advance(PERIOD_NS);
        }
        let c = *lp.counters();
        assert_eq!(
            (c.invalid_feature_maps, c.active_views),
            (20, 20),
            "{need:?}: {c:?}"
        );
        assert_eq!(
            (c.views, c.invalid_observations),
            (20, 0),
            "{need:?}: {c:?}"
        );
        assert!(
            lp.vehicle().sent.iter().all(|s| s.angles == at),
            "the camera never moved on a bad map"
        );
    }
}

#[test]
fn an_overrun_holds_the_next_cycle_instead_of_deciding() {
    // Cycle 0 overruns (3 ms of telemetry against the 2 ms budget) and has no frame;
    // cycle 1's frame is due (settled, first of an active-view) but held; cycle 2's
    // is taken.
    let (mut lp, clock) = test_loop(|k| k >= 1, Some(Slow::busy(3_000_000)));
    step(&mut lp, &clock);
    assert_eq!(lp.counters().cycle_overruns, 1);
    step(&mut lp, &clock);
    assert_eq!(lp.counters().views, 0, "the cycle after an overrun holds");
    step(&mut lp, &clock);
    assert_eq!(lp.counters().views, 1, "{:?}", lp.counters());
    assert_eq!(lp.counters().cycle_overruns, 1);
}

#[test]
fn an_overrun_of_the_cycles_own_work_is_not_a_host_stall() {
    let (mut lp, clock) = test_loop(|_| false, Some(Slow::busy(3_000_000)));
    step(&mut lp, &clock);
    assert_eq!(lp.counters().cycle_overruns, 1);
    assert_eq!(lp.counters().host_stall_overruns, 0);
}

#[test]
fn a_cycle_stalled_by_the_host_is_held_and_counted_as_a_host_stall() {
    let stall = Slow {
        busy: false,
        real_ns: 3_000_000,
        clock_ns: 3_000_000,
    };
    let (mut lp, clock) = test_loop(|k| k >= 1, Some(stall));
    step(&mut lp, &clock);
    assert_eq!(lp.counters().cycle_overruns, 1);
    assert_eq!(lp.counters().host_stall_overruns, 1);
    step(&mut lp, &clock);
    assert_eq!(lp.counters().views, 0, "the cycle after a stall holds too");
}

/// Runs `run` for 3 cycles with a long first cycle, checking steal with a probe that
/// moves during that cycle if `stolen`; returns the counters. A `busy` first cycle is
/// 3 ms of CPU time over 100 periods of the loop's clock (100 misses): the loop's own
/// unless a loaded host stretches the 3 ms over 100x, to 300 ms of real time. A sleeping
/// one is 30 ms of real time over 10 periods (10 misses): a host stall unless the
/// cycle's own CPU time (tens of us) grows over 3 ms, 60x.
fn run_with_a_long_first_cycle_stolen(busy: bool, stolen: bool) -> LoopCounters {
    let slow = if busy {
        Slow {
            busy,
            real_ns: 3_000_000,
            clock_ns: 1_000_000_000,
        }
    } else {
        Slow {
            busy,
            real_ns: 30_000_000,
            clock_ns: 100_000_000,
        }
    };
    let (mut lp, clock) = test_loop(|_| false, Some(slow));
    let probe = crate::platform::steal::StealProbe::manual();
    lp.check_steal(probe.clone());
    if stolen {
        lp.vehicle_mut().steal = Some(probe);
    }
    lp.run(&*clock, |c| c.cycles >= 3);
    *lp.counters()
}

fn run_with_a_long_first_cycle(busy: bool) -> LoopCounters {
    run_with_a_long_first_cycle_stolen(busy, false)
}

#[test]
fn a_deadline_missed_while_the_hypervisor_stole_the_cpu_is_a_steal_miss() {
    // CPU time cannot tell (the stolen time was charged to the thread), the
    // steal count can.
    let c = run_with_a_long_first_cycle_stolen(true, true);
    assert_eq!(c.missed_deadlines, 100, "{c:?}");
    assert_eq!((c.host_stall_misses, c.steal_misses), (0, 100), "{c:?}");
    assert_eq!(c.own_missed_deadlines(), 0);
}

#[test]
fn a_deadline_missed_by_the_cycles_own_work_is_the_loops_own_miss() {
    let c = run_with_a_long_first_cycle(true);
    assert_eq!(c.missed_deadlines, 100, "{c:?}");
    assert_eq!((c.late_start_misses, c.host_stall_misses), (0, 0), "{c:?}");
    assert_eq!(
        (c.steal_misses, c.own_missed_deadlines()),
        (0, 100),
        "{c:?}"
    );
}

#[test]
fn a_deadline_missed_while_the_host_stalled_the_cycle_is_a_host_stall_miss() {
    let c = run_with_a_long_first_cycle(false);
    assert_eq!(c.missed_deadlines, 10, "{c:?}");
    assert_eq!((c.late_start_misses, c.host_stall_misses), (0, 10), "{c:?}");
}

/// Runs `run` for 3 cycles, the first poll `slow`, with a witness on every CPU
/// that was not run at all if `vm_stopped`, else ran whenever due.
fn run_witnessed(slow: Slow, vm_stopped: bool) -> LoopCounters {
    run_witnessed_times(slow, 1, vm_stopped)
}

/// As [`run_witnessed`], with the first `times` cycles slow.
fn run_witnessed_times(slow: Slow, times: u32, vm_stopped: bool) -> LoopCounters {
    let (mut lp, clock) = test_loop(|_| false, Some(slow));
    lp.vehicle.slow_polls = times;
    // Whichever CPU the loop runs on.
    let cpus: Vec<usize> = (0..crate::platform::steal::MAX_CPUS).collect();
    let probe = crate::platform::stall_witness::WitnessProbe::manual(&cpus);
    for &cpu in &cpus {
        let end = if vm_stopped { u64::MAX / 2 } else { 1 };
        probe.record(cpu, RealNs::new(0), RealNs::new(end), RealNs::new(u64::MAX));
    }
    lp.check_witness(probe);
    lp.run(&*clock, |c| c.cycles >= 3);
    *lp.counters()
}

/// 3 ms of CPU time while the loop's clock moves 100 periods: 100 missed deadlines,
/// the loop's own unless a loaded host stretches the 3 ms over 100x.
const LONG_BUSY: Slow = Slow {
    busy: true,
    real_ns: 3_000_000,
    clock_ns: 1_000_000_000,
};

#[test]
fn a_deadline_missed_while_its_cpus_witness_was_not_run_either_is_a_vm_stall_miss() {
    let c = run_witnessed(LONG_BUSY, true);
    assert_eq!(c.missed_deadlines, 100, "{c:?}");
    assert_eq!(
        (c.vm_stall_misses, c.own_missed_deadlines()),
        (100, 0),
        "{c:?}"
    );
    let c = run_witnessed(LONG_BUSY, false);
    assert_eq!(
        (c.vm_stall_misses, c.own_missed_deadlines()),
        (0, 100),
        "{c:?}"
    );
}

#[test]
fn an_overrun_while_its_cpus_witness_was_not_run_either_is_a_vm_stall_overrun() {
    // 3 ms of CPU time against the 2 ms budget, within the period.
    let c = run_witnessed(Slow::busy(3_000_000), true);
    assert_eq!((c.cycle_overruns, c.missed_deadlines), (1, 0), "{c:?}");
    assert_eq!(
        (c.vm_stall_overruns, c.own_cycle_overruns()),
        (1, 0),
        "{c:?}"
    );
    let logged: Vec<_> = c.overrun_log.records().collect();
    assert_eq!(logged.len(), 1, "{c:?}");
    assert_eq!(logged[0].cause, OverrunCause::VmStall);
    // CPU time is read just outside the wall-time marks, on another clock: compare
    // the two with a margin.
    assert!(logged[0].cpu_ns >= 3_000_000, "{logged:?}");
    let stages: u64 = logged[0].stage_ns.iter().map(|&ns| u64::from(ns)).sum();
    assert!(
        stages <= logged[0].wall_ns && stages >= 2_900_000,
        "{logged:?}"
    );
    let c = run_witnessed(Slow::busy(3_000_000), false);
    assert_eq!(
        (c.vm_stall_overruns, c.own_cycle_overruns()),
        (0, 1),
        "{c:?}"
    );
    assert_eq!(c.host_stall_overruns, 0, "{c:?}");
    let causes: Vec<_> = c.overrun_log.records().map(|r| r.cause).collect();
    assert_eq!(causes, [OverrunCause::Own]);
}

#[test]
fn a_host_stall_overrun_records_whether_its_cpus_witness_was_run() {
    // 3 ms asleep in the cycle: CPU time within budget, a host stall either way.
    let asleep = Slow {
        busy: false,
        real_ns: 3_000_000,
        clock_ns: 3_000_000,
    };
    for vm_stopped in [true, false] {
        let c = run_witnessed(asleep, vm_stopped);
        assert_eq!(
            (c.cycle_overruns, c.host_stall_overruns, c.vm_stall_overruns),
            (1, 1, 0),
            "{c:?}"
        );
        let r: Vec<_> = c.overrun_log.records().collect();
        assert_eq!(r[0].cause, OverrunCause::HostStall);
        let not_run = r[0].witness_not_run_ns.expect("the witness's figure");
        if vm_stopped {
            assert!(not_run >= 3_000_000, "{r:?}");
        } else {
            assert_eq!(not_run, 0, "{r:?}");
        }
    }
}

#[test]
fn back_to_back_overruns_are_each_judged_on_their_own_evidence() {
    // Before, a second overrun settled the first one, still waiting, as own.
    let c = run_witnessed_times(Slow::busy(3_000_000), 2, true);
    assert_eq!(c.cycle_overruns, 2, "{c:?}");
    assert_eq!(
        (c.vm_stall_overruns, c.own_cycle_overruns()),
        (2, 0),
        "{c:?}"
    );
    let causes: Vec<_> = c.overrun_log.records().map(|r| r.cause).collect();
    assert_eq!(causes, [OverrunCause::VmStall; 2]);
    let c = run_witnessed_times(Slow::busy(3_000_000), 2, false);
    assert_eq!(
        (c.vm_stall_overruns, c.own_cycle_overruns()),
        (0, 2),
        "{c:?}"
    );
}

#[test]
fn stale_observations_hold_the_target_and_are_counted_until_frames_return() {
    // Frames in cycles 0..5, none in 5..300 (2.95 s), then again.
    let (mut lp, clock) = test_loop(|k| !(5..300).contains(&k), None);
    let mut target_at_stale = None;
    for k in 0..320u64 {
        step(&mut lp, &clock);
        let stale = lp.counters().stale_hold_cycles;
        if k < 104 {
            // The 1 s timeout after the last frame (cycle 4) has not passed.
            assert_eq!(stale, 0, "cycle {k}");
        }
        if k == 110 {
            target_at_stale = Some(lp.target);
        }
        if (110..300).contains(&k) {
            assert_eq!(Some(lp.target), target_at_stale, "held at cycle {k}");
        }
    }
    let c = *lp.counters();
    // Stale from 1 s after the last frame until the frames came back.
    assert!((190..=200).contains(&c.stale_hold_cycles), "{c:?}");
    let stale_then = c.stale_hold_cycles;
    step(&mut lp, &clock);
    assert_eq!(lp.counters().stale_hold_cycles, stale_then, "fresh again");
    let sent = &lp.vehicle().sent;
    assert_eq!(
        sent.len() as u64,
        lp.counters().cycles,
        "setpoints streamed while holding"
    );
    assert!(sent.iter().all(|s| s.angles.azimuth.is_finite()));
}

#[test]
fn each_failsafe_is_reported_to_the_vehicle_once_when_entered_and_once_when_cleared() {
    use crate::rt::control_loop::{Failsafe, FailsafeNotice};
    // Frames in cycles 0..5 and from 300 on; the vehicle lost in cycles 150..160.
    let (mut lp, clock) = test_loop(|k| !(5..300).contains(&k), None);
    lp.vehicle.lost = 150..160;
    for _ in 0..320u64 {
        step(&mut lp, &clock);
    }
    let notices = &lp.vehicle().notices;
    let at = |n: FailsafeNotice| {
        let polls: Vec<u64> = notices
            .iter()
            .filter(|(_, m)| *m == n)
            .map(|(k, _)| *k)
            .collect();
        polls
    };
    // Stale 1 s after the last frame (cycle 4), fresh again at cycle 300.
    let stale = at(FailsafeNotice::Entered(Failsafe::NoObservations));
    assert!(
        matches!(stale.as_slice(), [k] if (104..=106).contains(k)),
        "{notices:?}"
    );
    assert_eq!(at(FailsafeNotice::Cleared(Failsafe::NoObservations)), [301]);
    assert_eq!(at(FailsafeNotice::Entered(Failsafe::VehicleLost)), [151]);
    assert_eq!(at(FailsafeNotice::Cleared(Failsafe::VehicleLost)), [161]);
    let lasting = notices
        .iter()
        .filter(|(_, n)| *n != FailsafeNotice::Overrun)
        .count();
    assert_eq!(lasting, 4, "{notices:?}");
}

#[test]
fn an_overrun_is_reported_to_the_vehicle() {
    let (mut lp, clock) = test_loop(|_| true, Some(Slow::busy(3_000_000)));
    for _ in 0..3 {
        step(&mut lp, &clock);
    }
    assert_eq!(lp.counters().cycle_overruns, 1, "{:?}", lp.counters());
    assert_eq!(
        lp.vehicle().notices,
        [(2, crate::rt::control_loop::FailsafeNotice::Overrun)]
    );
}
