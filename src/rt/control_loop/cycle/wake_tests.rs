//! The loop's wakes between deadlines, driven on a manual clock by a scripted
//! [`LoopWake`]: frames and decisions served when they come, setpoints on the period.

use super::*;
use crate::algo::motion::StepStatus;
use crate::algo::policy::Decision;
use crate::msg::Observation;
use crate::platform::clock::ManualClock;
use crate::rt::decisions::{DecisionDone, LentView};
use std::mem::MaybeUninit;
use std::rc::Rc;

const T0: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

/// A vehicle still at `at`, recording the setpoints (and when they were sent).
struct Still {
    at: ViewAngles,
    sent: Vec<(LoopNs, OrbitSetpoint)>,
}

impl VehicleIo for Still {
    fn poll(&mut self, _now: LoopNs) -> Telemetry {
        Telemetry {
            angles: Some(self.at),
            rates: [0.0; 2],
            alive: true,
            following: true,
        }
    }
    fn send(&mut self, now: LoopNs, sp: &OrbitSetpoint) -> bool {
        self.sent.push((now, *sp));
        true
    }
}

/// Frames of rig camera 0 published at the given loop times, each readable from then.
struct Published {
    slot: Box<MaybeUninit<Observation>>,
    at: Vec<u64>,
    next: usize,
    has: bool,
    clock: Rc<ManualClock>,
}

impl ObservationIo for Published {
    fn receive(&mut self) -> bool {
        let now = self.clock.now().get();
        let mut fresh = false;
        while self.at.get(self.next).is_some_and(|&t| t <= now) {
            // SAFETY: initialised in `wake_loop`.
            let obs = unsafe { self.slot.assume_init_mut() };
            obs.sequence = self.next as u64;
            obs.frame = self.next as u64;
            obs.publish_ns = self.at[self.next];
            obs.capture_ns = obs.publish_ns - MS;
            obs.camera_index = 0;
            self.next += 1;
            (self.has, fresh) = (true, true);
        }
        fresh
    }
    fn current(&self) -> Option<&Observation> {
        // SAFETY: initialised in `wake_loop` before `has` was set.
        self.has.then(|| unsafe { self.slot.assume_init_ref() })
    }
}

/// The published timings.
#[derive(Default)]
struct Recorded(Vec<StageTimings>);

impl OutputIo for Recorded {
    fn fused(&mut self, _: &FusedEstimate) {}
    fn timings(&mut self, t: &StageTimings) {
        self.0.push(*t);
    }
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

/// A policy on "another thread": a request's decision (fly to `to`) is ready
/// `after_ns` of the loop's clock after it was made.
struct Later {
    clock: Rc<ManualClock>,
    after_ns: u64,
    to: ViewAngles,
    ready_at: Option<LoopNs>,
    /// When the loop said a view is coming (loop ns).
    prepared: Vec<u64>,
}

impl Decisions for Later {
    fn name(&self) -> &'static str {
        "later"
    }
    fn needs(&self) -> EvidenceNeed {
        EvidenceNeed::Nothing
    }
    fn request(&mut self, _: Option<usize>, _: LentView) -> bool {
        let free = self.ready_at.is_none();
        self.ready_at
            .get_or_insert(self.clock.now() + self.after_ns);
        free
    }
    fn poll(&mut self) -> Option<DecisionDone> {
        let ready = self.ready_at.filter(|&t| self.clock.now() >= t)?;
        self.ready_at = None;
        Some(DecisionDone {
            decision: Some(Decision::Next(self.to)),
            compute_ns: ready.get().min(1),
        })
    }
    fn prepare(&mut self) {
        self.prepared.push(self.clock.now().get());
    }
}

/// Events at the scripted loop times (the camera's notifications, the worker's
/// rings); with `flood`, an event at every wait.
struct Script {
    clock: Rc<ManualClock>,
    events: Vec<u64>,
    next: usize,
    flood: bool,
}

impl LoopWake for Script {
    fn wait(&mut self, clock: &dyn Clock, deadline: LoopNs) -> Woken {
        if self.flood {
            return Woken::Event;
        }
        match self.events.get(self.next) {
            Some(&t) if LoopNs::new(t) < deadline => {
                self.next += 1;
                self.clock.sleep_until(LoopNs::new(t));
                Woken::Event
            }
            _ => {
                clock.sleep_until(deadline);
                Woken::Deadline
            }
        }
    }
}

type WakeLoop = ControlLoop<Still, Published, Recorded, Later, Jump>;

/// The loop at rig camera 0 (settled there) with frames published at `frames` and a
/// policy that decides `decide_after_ns` after a request to fly to camera 5.
fn wake_loop(frames: Vec<u64>, decide_after_ns: u64) -> (WakeLoop, Rc<ManualClock>) {
    let rig = Rig::panoptic_hd();
    let at = rig.angles(0);
    let clock = Rc::new(ManualClock::new(LoopNs::new(T0)));
    let mut slot = Box::new_uninit();
    Observation::init_in_place(&mut slot);
    let io = LoopIo {
        vehicle: Still {
            at,
            sent: Vec::new(),
        },
        observations: Published {
            slot,
            at: frames,
            next: 0,
            has: false,
            clock: clock.clone(),
        },
        outputs: Recorded::default(),
    };
    let decisions = Later {
        clock: clock.clone(),
        after_ns: decide_after_ns,
        to: rig.angles(5),
        ready_at: None,
        prepared: Vec::new(),
    };
    // Budgets of 10 s: a cycle preempted on a loaded machine must not hold one.
    let cfg = LoopConfig {
        stage_budget_us: [10_000_000; STAGES],
        cycle_budget_us: 10_000_000,
        ..LoopConfig::default()
    };
    let lp = ControlLoop::new(cfg, rig, io, decisions, Jump, at, 0);
    (lp, clock)
}

fn script(clock: &Rc<ManualClock>, events: &[u64]) -> Script {
    Script {
        clock: clock.clone(),
        events: events.to_vec(),
        next: 0,
        flood: false,
    }
}

#[test]
fn a_notified_frame_is_taken_when_it_comes_and_a_silent_one_at_the_next_cycle() {
    // Deadlines every 10 ms from T0. Frames at 13 ms and 47 ms notify; the one at
    // 75 ms comes from a publisher that does not.
    let frames = vec![T0 + 13 * MS, T0 + 47 * MS, T0 + 75 * MS];
    let (mut lp, clock) = wake_loop(frames, 1_000 * MS);
    let mut wake = script(&clock, &[T0 + 13 * MS, T0 + 47 * MS]);
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 10);
    let t = &lp.outputs().0;
    assert_eq!(t.len(), 10);
    let with_frame: Vec<(u64, u64, u64)> = t
        .iter()
        .filter(|t| t.observation_receive_ns > 0)
        .map(|t| {
            (
                t.deadline_ns - T0,
                t.observation_publish_ns - T0,
                t.observation_receive_ns - T0,
            )
        })
        .collect();
    assert_eq!(
        with_frame,
        [
            (20 * MS, 13 * MS, 13 * MS),
            (50 * MS, 47 * MS, 47 * MS),
            (80 * MS, 75 * MS, 80 * MS)
        ],
        "(reporting cycle, published, taken in)"
    );
    assert_eq!(lp.counters().event_wakes, 2);
    assert_eq!(lp.counters().observations, 3);
    // The setpoints keep the period: one per cycle, at its deadline.
    let sent: Vec<u64> = lp.vehicle().sent.iter().map(|(t, _)| t.get()).collect();
    let deadlines: Vec<u64> = t.iter().map(|t| t.deadline_ns).collect();
    assert_eq!(sent, deadlines);
    assert!(deadlines.windows(2).all(|w| w[1] - w[0] == 10 * MS));
}

#[test]
fn a_decision_ready_mid_period_is_taken_by_its_wake_not_the_next_cycle() {
    // The frame at 13 ms is the first view (the camera is settled there); its
    // decision is ready 2 ms later and rings then.
    let (mut lp, clock) = wake_loop(vec![T0 + 13 * MS], 2 * MS);
    let mut wake = script(&clock, &[T0 + 13 * MS, T0 + 15 * MS]);
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 4);
    let c = *lp.counters();
    assert_eq!((c.views, c.event_wakes), (1, 2), "{c:?}");
    assert_eq!(
        c.decision_wait_cycles, 0,
        "no cycle waited for the decision"
    );
    // The cycle at 20 ms reports the decision and flies to its target.
    let to = lp.rig.angles(5);
    let t = &lp.outputs().0;
    let decided: Vec<u64> = t
        .iter()
        .filter(|t| t.decision_wait_ns > 0)
        .map(|t| t.deadline_ns - T0)
        .collect();
    assert_eq!(decided, [20 * MS]);
    let first_to_target = lp.vehicle().sent.iter().find(|(_, sp)| sp.angles == to);
    assert_eq!(first_to_target.map(|(t, _)| t.get() - T0), Some(20 * MS));
}

#[test]
fn the_decider_is_told_once_when_the_camera_settles_at_the_next_view() {
    // The first view at camera 0 (13 ms) decides in 2 ms to fly to camera 5.
    let (mut lp, clock) = wake_loop(vec![T0 + 13 * MS], 2 * MS);
    let mut wake = script(&clock, &[T0 + 13 * MS, T0 + 15 * MS]);
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 4);
    assert_eq!(lp.counters().views, 1);
    assert!(
        lp.decisions.prepared.is_empty(),
        "the camera is still at camera 0"
    );
    // It arrives: the next cycle sees it settled and says a view is coming, once.
    let arrived = clock.now().get();
    lp.vehicle_mut().at = lp.rig.angles(5);
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 9);
    let prepared = &lp.decisions.prepared;
    assert_eq!(prepared.len(), 1, "{prepared:?}");
    assert!(
        (arrived..=arrived + 10 * MS).contains(&prepared[0]),
        "{prepared:?}"
    );
}

#[test]
fn a_flood_of_events_is_served_a_bounded_number_of_times_per_period() {
    let (mut lp, clock) = wake_loop(vec![T0 + 3 * MS], 1_000 * MS);
    let mut wake = Script {
        flood: true,
        ..script(&clock, &[])
    };
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 5);
    let c = *lp.counters();
    // The first deadline is now: its cycle runs at once; then the most wakes in each
    // of the four periods before the next cycles.
    assert_eq!(c.event_wakes, 4 * u64::from(MAX_WAKES_PER_PERIOD), "{c:?}");
    let deadlines: Vec<u64> = lp.outputs().0.iter().map(|t| t.deadline_ns).collect();
    assert_eq!(
        deadlines,
        (0..5).map(|k| T0 + k * 10 * MS).collect::<Vec<_>>()
    );
}

/// The deadlines of the cycles run and the publish times of the frames they reported.
fn deadlines_and_frames(lp: &WakeLoop) -> (Vec<u64>, Vec<(u64, u64)>) {
    let t = &lp.outputs().0;
    let deadlines = t.iter().map(|t| t.deadline_ns).collect();
    let frames = t
        .iter()
        .filter(|t| t.observation_receive_ns > 0)
        .map(|t| (t.observation_publish_ns, t.deadline_ns))
        .collect();
    (deadlines, frames)
}

#[test]
fn deadlines_lock_to_a_camera_at_a_whole_number_of_periods_by_a_bounded_slew() {
    // A 25 fps camera (40 ms, four periods) whose frames are published 6 ms past the
    // loop's initial deadline grid (captured 1 ms before): the setpoint after each
    // frame would wait 4 ms for its deadline.
    let frames: Vec<u64> = (0..60).map(|k| T0 + 6 * MS + k * 40 * MS).collect();
    let (mut lp, clock) = wake_loop(frames.clone(), 1_000_000 * MS);
    let mut wake = script(&clock, &frames);
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 230);
    let (deadlines, taken) = deadlines_and_frames(&lp);
    let periods: Vec<i64> = deadlines
        .windows(2)
        .map(|w| w[1] as i64 - w[0] as i64)
        .collect();
    // Every period within 2% (the default slew) of 10 ms.
    assert!(
        periods
            .iter()
            .all(|p| (p - 10 * MS as i64).abs() <= 200_000),
        "{periods:?}"
    );
    // Locked: each frame's deadline falls the margin (0.25 ms) after its publication
    // (the lead is the 1 ms capture -> publish), and the period is exactly 10 ms.
    let waits: Vec<u64> = taken.iter().map(|(p, d)| d - p).collect();
    assert!(
        waits[waits.len() - 20..].iter().all(|&w| w == 250_000),
        "{waits:?}"
    );
    assert!(
        periods[periods.len() - 80..]
            .iter()
            .all(|&p| p == 10 * MS as i64)
    );
    assert!(waits[0] > 3 * MS, "{waits:?}");
    // The slew went the short way round: the deadlines moved 4.25 ms earlier in all.
    let c = lp.counters();
    assert_eq!(c.frame_lock_slew_ns, 4 * MS - 250_000);
    assert!(c.frame_locked_cycles > 200, "{c:?}");
    assert_eq!(c.missed_deadlines, 0);
    assert_eq!(
        c.event_wakes,
        taken.len() as u64,
        "each frame served by its wake"
    );
    // The setpoints follow the moved deadlines, one per cycle.
    let sent: Vec<u64> = lp.vehicle().sent.iter().map(|(t, _)| t.get()).collect();
    assert_eq!(sent, deadlines);
}

#[test]
fn deadlines_keep_the_period_for_a_camera_the_loop_cannot_lock_to() {
    // 30 fps: frames at 33.3 ms, not a whole number of 10 ms periods.
    let frames: Vec<u64> = (0..30).map(|k| T0 + 6 * MS + k * 33_333_333).collect();
    let (mut lp, clock) = wake_loop(frames.clone(), 1_000_000 * MS);
    let mut wake = script(&clock, &frames);
    lp.run_woken(&*clock, &mut wake, |c| c.cycles >= 100);
    let (deadlines, _) = deadlines_and_frames(&lp);
    assert_eq!(
        deadlines,
        (0..100).map(|k| T0 + k * 10 * MS).collect::<Vec<_>>()
    );
    let c = lp.counters();
    assert_eq!((c.frame_locked_cycles, c.frame_lock_slew_ns), (0, 0));
    assert!(!lp.frame_phase().locked());
}
