//! Headless simulation of the whole control loop in one process (copper-style sim mode):
//! the same `ControlLoop` the product runs, with an in-process vehicle, the virtual
//! camera over the synthetic world and a manual clock, so it runs as fast as the CPU.

use active_pose::clock::{Clock, ManualClock};
use active_pose::control_loop::{
    ControlLoop, LoopConfig, LoopIo, ObservationIo, OrbitSetpoint, OutputIo, Telemetry, VehicleIo,
};
use active_pose::evaluation::score;
use active_pose::messages::{FusedEstimate, GroundTruth, Observation, StageTimings};
use active_pose::motion::{AxisLimits, OrbitLimits, OrbitPlanner};
use active_pose::policy::RandomPolicy;
use active_pose::rig::{Rig, ViewAngles};
use active_pose::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
use active_pose::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};
use std::cell::RefCell;
use std::mem::MaybeUninit;
use std::rc::Rc;

/// The vehicle: follows the setpoint exactly (an ideal axis).
struct Axis {
    angles: ViewAngles,
    rates: [f64; 2],
    setpoints: usize,
}

struct FakeVehicle(Rc<RefCell<Axis>>);

impl VehicleIo for FakeVehicle {
    fn poll(&mut self, _now: u64) -> Telemetry {
        let a = self.0.borrow();
        Telemetry {
            angles: Some(a.angles),
            rates: a.rates,
            alive: true,
        }
    }
    fn send(&mut self, _now: u64, sp: &OrbitSetpoint) -> bool {
        let mut a = self.0.borrow_mut();
        a.angles = sp.angles;
        a.rates = sp.rates;
        a.setpoints += 1;
        true
    }
}

/// The camera: renders a frame every 1/30 s of clock time at the vehicle's pose.
struct FakeCamera {
    vc: Rc<RefCell<VirtualCamera>>,
    axis: Rc<RefCell<Axis>>,
    clock: Rc<ManualClock>,
    next_frame_ns: u64,
    slot: Box<MaybeUninit<Observation>>,
    has: bool,
}

impl ObservationIo for FakeCamera {
    fn receive(&mut self) -> bool {
        let now = self.clock.now_ns();
        if now < self.next_frame_ns {
            return false;
        }
        self.next_frame_ns = now + 33_333_333;
        let pose = CameraPose::Orbit(self.axis.borrow().angles);
        let obs = Observation::init_in_place(&mut self.slot);
        self.vc.borrow_mut().render(&pose, now, obs);
        self.has = true;
        true
    }
    fn current(&self) -> Option<&Observation> {
        // SAFETY-free: init_in_place initialised the slot before `has` was set.
        self.has.then(|| unsafe { self.slot.assume_init_ref() })
    }
}

/// Records the estimates; advances the time-freeze when an active-view is done.
struct Recorder {
    vc: Rc<RefCell<VirtualCamera>>,
    clock: Rc<ManualClock>,
    fused: Vec<(FusedEstimate, GroundTruth)>,
    timings: u64,
}

impl OutputIo for Recorder {
    fn fused(&mut self, e: &FusedEstimate) {
        let mut gt = GroundTruth::empty();
        let mut vc = self.vc.borrow_mut();
        vc.ground_truth(self.clock.now_ns(), &mut gt);
        self.fused.push((*e, gt));
        vc.advance();
    }
    fn timings(&mut self, _t: &StageTimings) {
        self.timings += 1;
    }
}

fn planner(rig: &Rig, start: ViewAngles) -> OrbitPlanner {
    let axis = AxisLimits {
        max_velocity: 1.0,
        max_acceleration: 2.0,
        max_jerk: 10.0,
    };
    let (lo, hi) = rig.elevation_range();
    let limits = OrbitLimits {
        azimuth: axis,
        elevation: axis,
        elevation_min: lo - 0.05,
        elevation_max: hi + 0.05,
    };
    OrbitPlanner::new(limits, start).unwrap()
}

#[test]
fn loop_takes_only_settled_views_and_fuses_every_active_view() {
    let rig = Rig::panoptic_hd();
    let scene = Scene::generate(SceneKind::Ultimatum, Split::Test, 1, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let vc = Rc::new(RefCell::new(VirtualCamera::new(
        rig.clone(),
        scene,
        est,
        &CameraConfig::default(),
    )));
    let clock = Rc::new(ManualClock::new(1_000_000_000));
    let start = rig.angles(0);
    let axis = Rc::new(RefCell::new(Axis {
        angles: start,
        rates: [0.0; 2],
        setpoints: 0,
    }));
    let camera = FakeCamera {
        vc: vc.clone(),
        axis: axis.clone(),
        clock: clock.clone(),
        next_frame_ns: 0,
        slot: Box::new_uninit(),
        has: false,
    };
    let recorder = Recorder {
        vc: vc.clone(),
        clock: clock.clone(),
        fused: Vec::new(),
        timings: 0,
    };
    let io = LoopIo {
        vehicle: FakeVehicle(axis.clone()),
        observations: camera,
        outputs: recorder,
    };
    let mut lp = ControlLoop::new(
        LoopConfig::default(),
        rig.clone(),
        io,
        RandomPolicy::new(4, 3),
        planner(&rig, start),
        start,
        0,
    );
    lp.run(clock.as_ref() as &dyn Clock, |c| {
        c.active_views >= 10 || c.cycles > 200_000
    });
    let c = *lp.counters();
    assert_eq!(c.active_views, 10, "{c:?}");
    assert_eq!(c.missed_deadlines + c.invalid_observations, 0, "{c:?}");
    assert!(
        c.frames_in_motion > 0,
        "frames captured in motion must be seen and ignored: {c:?}"
    );
    let rec = lp.outputs();
    assert_eq!(rec.timings, c.cycles);
    let mut total = 0.0;
    for (k, (e, gt)) in rec.fused.iter().enumerate() {
        assert_eq!(e.views, 4, "active-view {k}");
        assert_eq!(e.frame, k as u64, "one time-freeze per active-view");
        assert!(e.people >= 1);
        total += score(e, gt).expect("people in the scene").error_mm;
    }
    let mean = total / rec.fused.len() as f64;
    assert!(mean < 200.0, "mean fused error {mean:.1} mm");
}
