//! Hostile observations at the real [`ControlLoop`], with an ideal vehicle, a manual
//! clock and a scripted camera that slips a hostile frame between good ones. Every kind
//! must land in its own counter, exactly, while the loop keeps finishing active-views
//! and every setpoint it sends stays finite and within the trajectory limits (orbital
//! rig) or the geofence and speed limit (drone); never a panic.
//!
//! The other hostile input: MAVLink frames in `tests/hostile_mavlink.rs`, config and
//! weights files in `tests/hostile_files.rs`.

use active_pose::algo::motion::{NedFrame, Orbit, OrbitLimits, OrbitPlanner, check_speed};
use active_pose::algo::policy::RandomPolicy;
use active_pose::algo::rig::{Rig, ViewAngles};
use active_pose::algo::skeleton::JOINTS;
use active_pose::app::config::{ControllerConfig, VehicleKind};
use active_pose::msg::FEATURE_DIM;
use active_pose::msg::{FEATURE_C, FEATURE_H, FEATURE_W};
use active_pose::msg::{FusedEstimate, Observation, StageTimings};
use active_pose::platform::clock::{Clock, LoopNs, ManualClock};
use active_pose::rt::control_loop::{
    ControlLoop, LoopCounters, LoopIo, ObservationIo, OrbitSetpoint, OutputIo, Telemetry, VehicleIo,
};
use active_pose::rt::decisions::InlineDecisions;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::mem::MaybeUninit;
use std::rc::Rc;

/// What the scripted camera sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    /// A valid frame in order: one person at the rig camera the vehicle is at.
    Good,
    /// A joint at +infinity (NaN would be "not estimated" and is allowed).
    InfiniteJoint,
    /// A NaN in the appearance feature.
    NanFeature,
    /// A finite feature of norm 1e30 (the matching cost would overflow).
    HugeFeature,
    /// A NaN detector confidence.
    NanConfidence,
    /// A joint confidence of 1.5.
    JointConfidenceOutOfRange,
    /// A bounding box reaching infinity.
    InfiniteBox,
    /// A NaN in the camera orientation.
    NanOrientation,
    /// A non-unit camera quaternion.
    NonUnitOrientation,
    /// A camera 1e30 mm away.
    HugePosition,
    /// 9 people (MAX_PEOPLE is 8).
    TooManyPeople,
    /// u32::MAX people.
    AllThePeople,
    /// Camera index = the rig's camera count.
    CameraPastTheRig,
    /// Camera index -7 (only -1, a free camera, is negative).
    NegativeCamera,
    /// Feature map of 64 channels.
    MapChannels,
    /// Feature map of height 0.
    MapHeight,
    /// Feature map of width 35.
    MapWidth,
    /// Published before it was captured.
    PublishedBeforeCapture,
    /// A new sequence number, captured 1 ms before the last accepted frame.
    Backwards,
    /// The sequence number of the last accepted frame again.
    Duplicate,
    /// Five sequence numbers skipped (accepted; 5 lost frames).
    Skip,
    /// Captured 10 s after the loop's clock.
    Future,
    /// Sequence number 0 again with time moving on (accepted: the publisher restarted).
    Restart,
}

/// Every hostile kind, in the order the camera slips them in.
const HOSTILE: [Kind; 22] = [
    Kind::InfiniteJoint,
    Kind::NanFeature,
    Kind::HugeFeature,
    Kind::NanConfidence,
    Kind::JointConfidenceOutOfRange,
    Kind::InfiniteBox,
    Kind::NanOrientation,
    Kind::NonUnitOrientation,
    Kind::HugePosition,
    Kind::TooManyPeople,
    Kind::AllThePeople,
    Kind::CameraPastTheRig,
    Kind::NegativeCamera,
    Kind::MapChannels,
    Kind::MapHeight,
    Kind::MapWidth,
    Kind::PublishedBeforeCapture,
    Kind::Backwards,
    Kind::Duplicate,
    Kind::Skip,
    Kind::Future,
    Kind::Restart,
];

/// The kinds `Observation::validate` refuses (counted as `invalid_observations`).
fn is_invalid(kind: Kind) -> bool {
    !matches!(
        kind,
        Kind::Good | Kind::Backwards | Kind::Duplicate | Kind::Skip | Kind::Future | Kind::Restart
    )
}

/// The vehicle: it is wherever the last setpoint put it (at its rates) and records
/// every setpoint.
struct IdealVehicle {
    at: Rc<RefCell<(ViewAngles, [f64; 2])>>,
    sent: Vec<OrbitSetpoint>,
}

impl VehicleIo for IdealVehicle {
    fn poll(&mut self, _now: LoopNs) -> Telemetry {
        let (angles, rates) = *self.at.borrow();
        Telemetry {
            angles: Some(angles),
            rates,
            alive: true,
            following: true,
        }
    }

    fn send(&mut self, _now: LoopNs, sp: &OrbitSetpoint) -> bool {
        *self.at.borrow_mut() = (sp.angles, sp.rates);
        self.sent.push(*sp);
        true
    }
}

/// A camera at 1/3 of the loop rate: two good frames, then the next hostile kind.
struct ScriptedCamera {
    slot: Box<MaybeUninit<Observation>>,
    has: bool,
    cycle: u64,
    emitted: u64,
    rig: Rig,
    at: Rc<RefCell<(ViewAngles, [f64; 2])>>,
    clock: Rc<ManualClock>,
    next_sequence: u64,
    /// Sequence number and capture time of the last frame the loop must have accepted.
    last_good: Option<(u64, u64)>,
    sent: BTreeMap<Kind, u64>,
}

impl ScriptedCamera {
    fn obs(&mut self) -> &mut Observation {
        // SAFETY: initialised with init_in_place in `new`.
        unsafe { self.slot.assume_init_mut() }
    }

    /// Writes a valid frame captured now, with the next sequence number.
    fn good(&mut self) {
        let now = self.clock.now().get();
        let seq = self.next_sequence;
        self.next_sequence += 1;
        let camera = self.rig.nearest_camera(self.at.borrow().0) as i32;
        let frame = self.emitted;
        let o = self.obs();
        o.sequence = seq;
        o.frame = frame;
        o.capture_ns = now;
        o.publish_ns = now;
        o.camera_position_mm = [0.0, -1500.0, -2750.0];
        o.camera_orientation = [1.0, 0.0, 0.0, 0.0];
        o.camera_index = camera;
        o.people = 1;
        (o.map_channels, o.map_height, o.map_width) =
            (FEATURE_C as u32, FEATURE_H as u32, FEATURE_W as u32);
        o.image_size = [1920, 1080];
        let d = &mut o.detections[0];
        d.bbox = [800.0, 200.0, 1100.0, 1000.0];
        d.confidence = 0.9;
        d.joint_confidence = [0.8; JOINTS];
        d.occluded = 0;
        d.truncated = 0;
        d.feature = [0.0; FEATURE_DIM];
        d.feature[0] = 1.0;
        for (j, p) in d.pose_mm.iter_mut().enumerate() {
            *p = [10.0 * j as f32, -1000.0 - 40.0 * j as f32, 5.0];
        }
    }

    fn emit(&mut self, kind: Kind) {
        self.good();
        let now = self.clock.now().get();
        let rig_len = self.rig.len() as i32;
        // The script starts with good frames, so the hostile kinds have one to refer to.
        let (last_seq, last_capture) = match (kind, self.last_good) {
            (_, Some(last)) => last,
            (Kind::Good, None) => (0, 0),
            (_, None) => panic!("{kind:?} before any good frame"),
        };
        let o = self.obs();
        let d = &mut o.detections[0];
        match kind {
            Kind::Good => {}
            Kind::InfiniteJoint => d.pose_mm[4][1] = f32::INFINITY,
            Kind::NanFeature => d.feature[7] = f32::NAN,
            Kind::HugeFeature => d.feature[0] = 1e30,
            Kind::NanConfidence => d.confidence = f32::NAN,
            Kind::JointConfidenceOutOfRange => d.joint_confidence[3] = 1.5,
            Kind::InfiniteBox => d.bbox[2] = f32::INFINITY,
            Kind::NanOrientation => o.camera_orientation[2] = f64::NAN,
            Kind::NonUnitOrientation => o.camera_orientation = [0.5, 0.0, 0.0, 0.0],
            Kind::HugePosition => o.camera_position_mm[0] = 1e30,
            Kind::TooManyPeople => o.people = 9,
            Kind::AllThePeople => o.people = u32::MAX,
            Kind::CameraPastTheRig => o.camera_index = rig_len,
            Kind::NegativeCamera => o.camera_index = -7,
            Kind::MapChannels => o.map_channels = 64,
            Kind::MapHeight => o.map_height = 0,
            Kind::MapWidth => o.map_width = 35,
            Kind::PublishedBeforeCapture => o.publish_ns = o.capture_ns - 1,
            Kind::Backwards => {
                o.capture_ns = last_capture - 1_000_000;
                o.publish_ns = o.capture_ns;
            }
            Kind::Duplicate => o.sequence = last_seq,
            Kind::Skip => o.sequence += 5,
            Kind::Future => {
                o.capture_ns = now + 10_000_000_000;
                o.publish_ns = o.capture_ns;
            }
            Kind::Restart => o.sequence = 0,
        }
        let (seq, capture) = (o.sequence, o.capture_ns);
        match kind {
            Kind::Good | Kind::Skip | Kind::Restart => {
                self.last_good = Some((seq, capture));
                self.next_sequence = seq + 1;
            }
            // A duplicate reuses a number; the others used theirs up.
            _ => {}
        }
        *self.sent.entry(kind).or_default() += 1;
        self.emitted += 1;
    }
}

impl ObservationIo for ScriptedCamera {
    fn receive(&mut self) -> bool {
        let k = self.cycle;
        self.cycle += 1;
        if !k.is_multiple_of(3) {
            return false;
        }
        let n = k / 3;
        let kind = if n % 3 == 2 {
            HOSTILE[(n / 3) as usize % HOSTILE.len()]
        } else {
            Kind::Good
        };
        self.emit(kind);
        self.has = true;
        true
    }

    fn current(&self) -> Option<&Observation> {
        // SAFETY: initialised with init_in_place in `new`.
        self.has.then(|| unsafe { self.slot.assume_init_ref() })
    }
}

/// Counts the finished active-views.
#[derive(Default)]
struct Estimates(u64);

impl OutputIo for Estimates {
    fn fused(&mut self, e: &FusedEstimate) {
        assert!(e.views >= 1);
        self.0 += 1;
    }
    fn timings(&mut self, _: &StageTimings) {}
}

/// The drone's limits as `active-pose run` flies them (`[motion]` of the default
/// drone config, the loop planning within `vehicle_travel::orbit_limits`).
struct DroneLimits {
    orbit: Orbit,
    cfg: ControllerConfig,
}

fn drone_limits(rig: &Rig) -> DroneLimits {
    let mut cfg = ControllerConfig::default();
    cfg.motion.vehicle = VehicleKind::Drone;
    let c = rig.sphere().centre_mm;
    let frame = NedFrame {
        origin_mm: nalgebra::Vector3::new(c.x, 0.0, c.z),
    };
    let orbit = Orbit::from_sphere(&frame, &c, cfg.motion.radius_m * 1000.0).unwrap();
    DroneLimits { orbit, cfg }
}

/// Runs the loop for `cycles` against the scripted camera and checks every counter and
/// every setpoint.
fn hostile_observations_are_counted_and_never_steer(vehicle: VehicleKind, cycles: u64) {
    let rig = Rig::panoptic_hd();
    let mut cfg = ControllerConfig::default();
    cfg.motion.vehicle = vehicle;
    let limits: OrbitLimits = active_pose::app::vehicle_travel::orbit_limits(&cfg, &rig);
    let start = rig.angles(0);
    let at = Rc::new(RefCell::new((start, [0.0; 2])));
    let clock = Rc::new(ManualClock::new(LoopNs::new(1_000_000_000)));
    let mut slot = Box::new_uninit();
    Observation::init_in_place(&mut slot);
    let camera = ScriptedCamera {
        slot,
        has: false,
        cycle: 0,
        emitted: 0,
        rig: rig.clone(),
        at: at.clone(),
        clock: clock.clone(),
        next_sequence: 100,
        last_good: None,
        sent: BTreeMap::new(),
    };
    let io = LoopIo {
        vehicle: IdealVehicle {
            at,
            sent: Vec::new(),
        },
        observations: camera,
        outputs: Estimates::default(),
    };
    let planner = OrbitPlanner::new(limits, start).unwrap();
    let decisions = InlineDecisions::new(RandomPolicy::new(4, 11));
    let mut lp = ControlLoop::new(
        cfg.control.clone(),
        rig.clone(),
        io,
        decisions,
        planner,
        start,
        0,
    );
    let period = (1e9 / cfg.control.rate_hz) as u64;
    // The script needs a good frame first (the camera's first frame is one).
    for _ in 0..cycles {
        lp.cycle(&*clock, clock.now());
        clock.advance(period);
    }
    let c: LoopCounters = *lp.counters();
    let sent = &lp.observations().sent;
    let n = |k: Kind| sent.get(&k).copied().unwrap_or(0);
    for k in HOSTILE {
        assert!(n(k) >= 3, "{k:?} sent {} times: run longer", n(k));
    }
    let invalid: u64 = HOSTILE
        .iter()
        .filter(|k| is_invalid(**k))
        .map(|k| n(*k))
        .sum();
    let total: u64 = sent.values().sum();
    assert_eq!(c.observations, total, "{c:?}");
    assert_eq!(c.invalid_observations, invalid, "{c:?}");
    assert_eq!(c.out_of_order_observations, n(Kind::Backwards), "{c:?}");
    assert_eq!(c.duplicate_observations, n(Kind::Duplicate), "{c:?}");
    assert_eq!(c.future_observations, n(Kind::Future), "{c:?}");
    assert_eq!(c.lost_frames, 5 * n(Kind::Skip), "{c:?}");
    assert_eq!(c.sequence_restarts, n(Kind::Restart), "{c:?}");
    // The loop kept working on the good frames in between.
    assert_eq!(c.stale_hold_cycles, 0, "{c:?}");
    assert!(c.active_views >= 3, "{c:?}");
    assert_eq!(lp.outputs().0, c.active_views);
    assert_eq!(c.free_camera_views, 0, "{c:?}");
    // Every setpoint finite and within the limits the vehicle is flown with.
    let setpoints = &lp.vehicle().sent;
    assert_eq!(setpoints.len() as u64, c.cycles);
    let drone = drone_limits(&rig);
    for (k, sp) in setpoints.iter().enumerate() {
        let a = sp.angles;
        assert!(
            a.azimuth.is_finite() && sp.rates.iter().all(|r| r.is_finite()),
            "cycle {k}: {sp:?}"
        );
        assert!(
            (limits.elevation_min..=limits.elevation_max).contains(&a.elevation),
            "cycle {k}: elevation {} outside {limits:?}",
            a.elevation
        );
        let axes = [limits.azimuth, limits.elevation];
        for (r, l) in sp.rates.iter().zip(axes) {
            assert!(
                r.abs() <= l.max_velocity * (1.0 + 1e-9),
                "cycle {k}: {sp:?}"
            );
        }
        if vehicle == VehicleKind::Drone {
            let d = drone.orbit.setpoint(a, sp.rates, sp.accelerations);
            let fence = drone.cfg.motion.geofence;
            assert_eq!(
                fence.check(&d, drone.orbit.centre_ned),
                Ok(()),
                "cycle {k}: {d:?}"
            );
            assert_eq!(
                check_speed(&d, drone.cfg.motion.max_speed_m_s),
                Ok(()),
                "cycle {k}: {d:?}"
            );
            let accel = d.acceleration_ned.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(
                accel <= drone.cfg.motion.max_accel_m_s2,
                "cycle {k}: {accel} m/s² in {d:?}"
            );
        }
    }
}

#[test]
fn hostile_observations_are_dropped_by_kind_and_the_gimbal_stays_within_its_limits() {
    hostile_observations_are_counted_and_never_steer(VehicleKind::Gimbal, 6000);
}

#[test]
fn hostile_observations_are_dropped_by_kind_and_the_drone_stays_inside_the_geofence() {
    hostile_observations_are_counted_and_never_steer(VehicleKind::Drone, 6000);
}
