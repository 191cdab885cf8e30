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
use std::mem::MaybeUninit;
use std::rc::Rc;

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

/// Renders a frame at the camera's frame rate from the vehicle's pose.
struct InProcessCamera {
    camera: Rc<RefCell<VirtualCamera>>,
    axis: Rc<RefCell<Axis>>,
    clock: Rc<ManualClock>,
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
        self.next_frame_ns = now + self.period_ns;
        let pose = CameraPose::Orbit(self.axis.borrow().angles);
        let obs = Observation::init_in_place(&mut self.slot);
        self.camera.borrow_mut().render(&pose, now, obs);
        self.has = true;
        true
    }

    fn current(&self) -> Option<&Observation> {
        // SAFETY: init_in_place initialised the slot before `has` was set.
        self.has.then(|| unsafe { self.slot.assume_init_ref() })
    }
}

/// Keeps every fused estimate with the ground truth of its instant, and moves a
/// time-freeze replay on after each active-view (as firmware-sim's camera does).
struct Recorder {
    camera: Rc<RefCell<VirtualCamera>>,
    clock: Rc<ManualClock>,
    estimates: Vec<(FusedEstimate, GroundTruth)>,
}

impl OutputIo for Recorder {
    fn fused(&mut self, e: &FusedEstimate) {
        let mut gt = GroundTruth::empty();
        let mut camera = self.camera.borrow_mut();
        camera.ground_truth(self.clock.now().get(), &mut gt);
        self.estimates.push((*e, gt));
        camera.advance();
    }

    fn timings(&mut self, _t: &StageTimings) {}
}

/// What a headless run produced.
#[derive(Debug)]
pub struct HeadlessRun {
    /// The loop's counters at the end.
    pub counters: LoopCounters,
    /// Every finished active-view's estimate with the ground truth of its instant.
    pub estimates: Vec<(FusedEstimate, GroundTruth)>,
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
    let io = LoopIo {
        vehicle: IdealVehicle(axis.clone()),
        observations: InProcessCamera {
            camera: camera.clone(),
            axis,
            clock: clock.clone(),
            period_ns: (1e9 / fps.clamp(1.0, 1000.0)) as u64,
            next_frame_ns: 0,
            slot: Box::new_uninit(),
            has: false,
        },
        outputs: Recorder {
            camera,
            clock: clock.clone(),
            estimates: Vec::new(),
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
    }
}
