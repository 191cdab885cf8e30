//! The control loop run offline in one process (copper-style sim mode): the same
//! [`ControlLoop`] that `demo` and `run` fly, with an ideal orbital vehicle that follows
//! every setpoint exactly, the [`VirtualCamera`] in-process and a manual clock, so it is
//! deterministic and runs as fast as the CPU. `eval --scene` runs it as the offline twin
//! of `demo`, and the HIL tests compare the two.

use crate::algo::policy::Policy;
use crate::algo::rig::{Rig, ViewAngles};
use crate::msg::{FusedEstimate, GroundTruth, Observation, StageTimings};
use crate::platform::clock::{Clock, LoopNs, ManualClock};
use crate::rt::control_loop::{
    ControlLoop, LoopConfig, LoopCounters, LoopIo, ObservationIo, OrbitSetpoint, OutputIo,
    Telemetry, Trajectory, VehicleIo,
};
use crate::sim::virtual_camera::{CameraPose, VirtualCamera};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::mem::MaybeUninit;
use std::rc::Rc;

/// Ground truths kept, one per scene frame, newest last (as the demo's evaluator keeps
/// them).
const TRUTHS: usize = 256;

/// The ground truth of each scene frame the camera showed, newest last.
type Truths = Rc<RefCell<VecDeque<GroundTruth>>>;

/// Clock time at which a headless run starts.
const START: LoopNs = LoopNs::new(1_000_000_000);

/// Cycles allowed per requested active-view before the run gives up.
const CYCLES_PER_ACTIVE_VIEW: u64 = 200_000;

/// The ideal vehicle's state: the setpoint, taken exactly.
struct Axis {
    angles: ViewAngles,
    rates: [f64; 2],
}

struct IdealVehicle(Rc<RefCell<Axis>>);

impl VehicleIo for IdealVehicle {
    fn poll(&mut self, _now: LoopNs) -> Telemetry {
        let a = self.0.borrow();
        Telemetry {
            angles: Some(a.angles),
            rates: a.rates,
            alive: true,
            following: true,
        }
    }

    fn send(&mut self, _now: LoopNs, sp: &OrbitSetpoint) -> bool {
        let mut a = self.0.borrow_mut();
        a.angles = sp.angles;
        a.rates = sp.rates;
        true
    }
}

/// Renders a frame at the camera's frame rate from the vehicle's pose, and keeps the
/// ground truth of each new scene frame.
struct InProcessCamera {
    camera: Rc<RefCell<VirtualCamera>>,
    axis: Rc<RefCell<Axis>>,
    clock: Rc<ManualClock>,
    truths: Truths,
    period_ns: u64,
    next_frame_ns: u64,
    slot: Box<MaybeUninit<Observation>>,
    has: bool,
}

impl ObservationIo for InProcessCamera {
    fn receive(&mut self) -> bool {
        let now = self.clock.now().get();
        if now < self.next_frame_ns {
            return false;
        }
        // Frames on a fixed grid, as firmware-sim's camera: one due between two cycles
        // is captured at the next.
        let behind = (now - self.next_frame_ns) / self.period_ns;
        self.next_frame_ns += (behind + 1) * self.period_ns;
        let pose = CameraPose::Orbit(self.axis.borrow().angles);
        let obs = Observation::init_in_place(&mut self.slot);
        let mut camera = self.camera.borrow_mut();
        camera.render(&pose, now, obs);
        let mut truths = self.truths.borrow_mut();
        if truths.back().is_none_or(|g| g.frame != obs.frame) {
            let mut gt = GroundTruth::empty();
            camera.ground_truth(now, &mut gt);
            if truths.len() == TRUTHS {
                truths.pop_front();
            }
            truths.push_back(gt);
        }
        self.has = true;
        true
    }

    fn current(&self) -> Option<&Observation> {
        // SAFETY: init_in_place initialised the slot before `has` was set.
        self.has.then(|| unsafe { self.slot.assume_init_ref() })
    }
}

/// Keeps every fused estimate with the ground truth of its last view's scene frame (as
/// the demo scores it), and moves a time-freeze replay on after each active-view (as
/// firmware-sim's camera does).
struct Recorder {
    camera: Rc<RefCell<VirtualCamera>>,
    truths: Truths,
    estimates: Vec<(FusedEstimate, GroundTruth)>,
    unscored: u64,
}

impl OutputIo for Recorder {
    fn fused(&mut self, e: &FusedEstimate) {
        let gt = self
            .truths
            .borrow()
            .iter()
            .rev()
            .find(|g| g.frame == e.last_frame)
            .copied();
        // Frames are shown before they are fused: the truth is there unless the view
        // is older than the ring.
        if let Some(gt) = gt {
            self.estimates.push((*e, gt));
        } else {
            self.unscored += 1;
        }
        self.camera.borrow_mut().advance();
    }

    fn timings(&mut self, _t: &StageTimings) {}
}

/// What a headless run produced.
#[derive(Debug)]
pub struct HeadlessRun {
    /// The loop's counters at the end.
    pub counters: LoopCounters,
    /// Every finished active-view's estimate with the ground truth of its last view.
    pub estimates: Vec<(FusedEstimate, GroundTruth)>,
    /// Active-views whose last view's truth was no longer kept (not in `estimates`).
    pub unscored: u64,
}

/// Runs the loop until `active_views` active-views are finished (or a generous cycle
/// cap is reached: the counters tell). The camera starts at `start` and the first view
/// is taken at rig camera `first`; frames come at `fps` of the manual clock.
#[allow(clippy::too_many_arguments)] // the run's whole context, each used once
pub fn run<P: Policy, T: Trajectory>(
    rig: &Rig,
    camera: VirtualCamera,
    fps: f64,
    loop_cfg: LoopConfig,
    policy: P,
    trajectory: T,
    start: ViewAngles,
    first: usize,
    active_views: u64,
) -> HeadlessRun {
    let camera = Rc::new(RefCell::new(camera));
    let clock = Rc::new(ManualClock::new(START));
    let axis = Rc::new(RefCell::new(Axis {
        angles: start,
        rates: [0.0; 2],
    }));
    let truths = Truths::default();
    let io = LoopIo {
        vehicle: IdealVehicle(axis.clone()),
        observations: InProcessCamera {
            camera: camera.clone(),
            axis,
            clock: clock.clone(),
            truths: truths.clone(),
            period_ns: (1e9 / fps.clamp(1.0, 1000.0)) as u64,
            next_frame_ns: 0,
            slot: Box::new_uninit(),
            has: false,
        },
        outputs: Recorder {
            camera,
            truths,
            estimates: Vec::new(),
            unscored: 0,
        },
    };
    // Decisions in the cycle: on the manual clock a worker's timing would change the run.
    let decisions = crate::rt::decisions::InlineDecisions::new(policy);
    // No budget: on the manual clock a cycle's wall time says nothing about the run, and
    // an overrun's hold would make the run depend on how fast (or loaded) the machine is.
    let loop_cfg = LoopConfig {
        stage_budget_us: [u32::MAX; crate::msg::STAGES],
        cycle_budget_us: u32::MAX,
        ..loop_cfg
    };
    let mut lp = ControlLoop::new(
        loop_cfg,
        rig.clone(),
        io,
        decisions,
        trajectory,
        start,
        first,
    );
    let cap = active_views.saturating_mul(CYCLES_PER_ACTIVE_VIEW);
    lp.run(clock.as_ref() as &dyn Clock, |c| {
        c.active_views >= active_views || c.cycles >= cap
    });
    let counters = *lp.counters();
    let estimates = lp.outputs().estimates.clone();
    HeadlessRun {
        counters,
        estimates,
        unscored: lp.outputs().unscored,
    }
}
