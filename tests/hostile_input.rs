//! Hostile and broken input: every kind is dropped and counted, or
//! refused with an error naming the file, the field and the value; never a panic and
//! never an unsafe setpoint.
//!
//! - Observations: the real [`ControlLoop`] with an ideal vehicle, a manual clock and a
//!   scripted camera that slips a hostile frame between good ones. Every kind must land
//!   in its own counter, exactly, while the loop keeps finishing active-views and every
//!   setpoint it sends stays finite and within the trajectory limits (orbital rig) or
//!   the geofence and speed limit (drone).
//! - MAVLink: the exact counts of each kind on the pure receive path, then a flood of
//!   10,000 frames/s over a real UDP socket at the controller's [`MavlinkLink`] while
//!   the vehicle's telemetry keeps getting through; the same flood at firmware-sim.
//! - Config and weights files: the `active-pose` and `firmware-sim` binaries refuse
//!   them with `error: ...` naming the file, the key or tensor and the value.
//!
//! No test sleeps to synchronise: waits are on conditions with watchdogs. The flood's
//! senders pace themselves on absolute deadlines (that is their job, not a wait).

mod common;

use active_pose::algo::motion::{NedFrame, Orbit, OrbitLimits, OrbitPlanner, check_speed};
use active_pose::algo::policy::RandomPolicy;
use active_pose::algo::rig::{Rig, ViewAngles};
use active_pose::algo::skeleton::JOINTS;
use active_pose::app::config::{ControllerConfig, VehicleKind};
use active_pose::io::mavlink::{
    LinkConfig, MavlinkLink, VehicleState, quaternion_from_pitch_yaw, receive_bytes,
};
use active_pose::msg::FEATURE_DIM;
use active_pose::msg::{FEATURE_C, FEATURE_H, FEATURE_W};
use active_pose::msg::{FusedEstimate, Observation, StageTimings};
use active_pose::platform::clock::{Clock, LoopNs, ManualClock};
use active_pose::rt::control_loop::{
    ControlLoop, LoopCounters, LoopIo, ObservationIo, OrbitSetpoint, OutputIo, Telemetry, VehicleIo,
};
use active_pose::rt::decisions::InlineDecisions;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA, GimbalDeviceErrorFlags,
    GimbalDeviceFlags, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult,
    MavState, MavType,
};
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};
use rand::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::mem::MaybeUninit;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::rc::Rc;
use std::time::{Duration, Instant};

/// Longest wall-clock wait for one condition before a test fails.
const WATCHDOG: Duration = Duration::from_secs(30);

// ---------------------------------------------------------------------------------
// Observations, at the control loop
// ---------------------------------------------------------------------------------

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
/// drone config, the loop planning within `flight::orbit_limits`).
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
    let limits: OrbitLimits = active_pose::app::flight::orbit_limits(&cfg, &rig);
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
            let d = drone.orbit.setpoint(a, sp.rates);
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

// ---------------------------------------------------------------------------------
// MAVLink
// ---------------------------------------------------------------------------------

fn heartbeat(autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn attitude(yaw_rad: f64) -> MavMessage {
    MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
        time_boot_ms: 1,
        q: quaternion_from_pitch_yaw(-0.1, yaw_rad),
        angular_velocity_x: 0.0,
        angular_velocity_y: 0.0,
        angular_velocity_z: 0.0,
        failure_flags: GimbalDeviceErrorFlags::empty(),
        flags: GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
        target_system: 0,
        target_component: 0,
        delta_yaw: f32::NAN,
        delta_yaw_velocity: f32::NAN,
        gimbal_device_id: 0,
    })
}

fn ack_for(system: u8, component: u8) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        result: MavResult::MAV_RESULT_ACCEPTED,
        progress: 0,
        result_param2: 0,
        target_system: system,
        target_component: component,
    })
}

fn v2(system: u32, component: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: system,
            component_id: component,
            sequence: 0,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

fn v1(system: u8, component: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: u32::from(system),
            component_id: component,
            sequence: 0,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

/// Recomputes the CRC of a MAVLink 2 frame (no signature) after its bytes were edited,
/// with the extra CRC of `message_id`.
fn recrc(frame: &mut [u8], message_id: u32) {
    let end = frame.len() - 2;
    let crc = mavlink::calculate_crc(&frame[1..end], MavMessage::extra_crc(message_id));
    frame[end..].copy_from_slice(&crc.to_le_bytes());
}

/// The hostile MAVLink frames, by kind. Wild values ride on every frame that must not
/// reach the state (yaw 3 rad); the vehicle's own frames say yaw 0.1 rad.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Frame {
    /// Random bytes.
    Garbage,
    /// The vehicle's attitude with one payload byte flipped (CRC wrong).
    BadCrc,
    /// The first half of the vehicle's attitude frame.
    Truncated,
    /// A frame whose message id (0xABCDE) the dialect does not know.
    UnknownId,
    /// A HEARTBEAT whose MAV_TYPE is 250 (no such value), with a correct CRC.
    BadEnum,
    /// Attitude from system 7.
    ForeignSystem,
    /// Attitude from component 99 of the vehicle.
    ForeignComponent,
    /// A COMMAND_ACK from the autopilot addressed to 255:190.
    AddressedElsewhere,
    /// The autopilot's HEARTBEAT as MAVLink 1 (the link is MAVLink 2 only).
    Mavlink1,
}

const FRAMES: [Frame; 9] = [
    Frame::Garbage,
    Frame::BadCrc,
    Frame::Truncated,
    Frame::UnknownId,
    Frame::BadEnum,
    Frame::ForeignSystem,
    Frame::ForeignComponent,
    Frame::AddressedElsewhere,
    Frame::Mavlink1,
];

fn hostile_frame(kind: Frame, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let wild = attitude(3.0);
    match kind {
        Frame::Garbage => {
            let n = rng.random_range(1..280);
            (0..n).map(|_| rng.random()).collect()
        }
        Frame::BadCrc => {
            let mut f = v2(1, 154, &wild);
            f[12] ^= 0x5a;
            f
        }
        Frame::Truncated => {
            let f = v2(1, 154, &wild);
            f[..f.len() / 2].to_vec()
        }
        Frame::UnknownId => {
            let mut f = v2(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
            f[7..10].copy_from_slice(&[0xde, 0xbc, 0x0a]);
            f
        }
        Frame::BadEnum => {
            let mut f = v2(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
            // HEARTBEAT payload: custom_mode (4 bytes), then type.
            f[10 + 4] = 250;
            recrc(&mut f, 0);
            f
        }
        Frame::ForeignSystem => v2(7, 154, &wild),
        Frame::ForeignComponent => v2(1, 99, &wild),
        Frame::AddressedElsewhere => v2(1, 1, &ack_for(255, 190)),
        Frame::Mavlink1 => v1(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4)),
    }
}

#[test]
fn each_kind_of_hostile_frame_is_dropped_and_counted_on_the_receive_path() {
    // The pure receive path (what the link's thread and poll run on each datagram):
    // each hostile frame between good ones in one datagram, so each count is exact.
    let ids = LinkConfig::default().ids();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let good = v2(1, 154, &attitude(0.1));
    let yaw_of = |s: &VehicleState| s.gimbal_attitude.map(|a| a.yaw_rad);
    for kind in FRAMES {
        let mut state = VehicleState::new(ids);
        let mut bytes = good.clone();
        bytes.extend(hostile_frame(kind, &mut rng));
        bytes.extend(&good);
        // 300 bytes of garbage between frames, then a third good frame.
        bytes.extend(std::iter::repeat_n(0u8, 300));
        bytes.extend(&good);
        let c = receive_bytes(&ids, &bytes, 5, &mut state);
        let counted = [
            c.foreign_system,
            c.foreign_component,
            c.addressed_elsewhere,
            c.parse_errors,
            c.bad_crc,
            c.truncated,
            c.unknown_message_id,
            c.mavlink1,
        ];
        let want = match kind {
            Frame::ForeignSystem => Some(0),
            Frame::ForeignComponent => Some(1),
            Frame::AddressedElsewhere => Some(2),
            Frame::BadEnum => Some(3),
            Frame::BadCrc => Some(4),
            // Its CRC runs into the good frame after it, which is found: cut short.
            Frame::Truncated => Some(5),
            Frame::UnknownId => Some(6),
            Frame::Mavlink1 => Some(7),
            // Random bytes: a 0xFD in them is a frame candidate, counted as whatever
            // its header makes it; the rest is garbage.
            Frame::Garbage => None,
        };
        match want {
            Some(i) => {
                let mut exact = [0; 8];
                exact[i] = 1;
                assert_eq!(counted, exact, "{kind:?}: {c:?}");
                assert_eq!(c.garbage_bytes, 300, "{kind:?}: {c:?}");
            }
            None => {
                assert_eq!(counted[..4], [0; 4], "{c:?}");
                assert!(c.garbage_bytes >= 300, "{c:?}");
            }
        }
        assert_eq!((c.accepted, c.applied), (3, 3), "{kind:?}: {c:?}");
        assert_eq!(c.invalid, 0, "{kind:?}: {c:?}");
        let yaw = yaw_of(&state).expect("the good frames applied");
        assert!((yaw - 0.1).abs() < 1e-5, "{kind:?}: yaw {yaw}");
    }
}

/// Sends `count` frames from `socket` to `to` at `per_second`, paced on absolute
/// deadlines (1 ms batches; a late batch is sent at once, never skipped). Returns the
/// wall time it took.
fn blast(socket: &UdpSocket, to: SocketAddr, frames: &[Vec<u8>], per_second: u64) -> Duration {
    let per_ms = (per_second / 1000).max(1) as usize;
    let t0 = Instant::now();
    for (k, batch) in frames.chunks(per_ms).enumerate() {
        for f in batch {
            // A full socket buffer on our side is the flood's problem, not the test's.
            let _ = socket.send_to(f, to);
        }
        let next = t0 + Duration::from_millis(k as u64 + 1);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    t0.elapsed()
}

/// 10,000 hostile frames, every kind in turn, from a fixed seed.
fn flood_frames() -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(10_000);
    (0..10_000)
        .map(|i| hostile_frame(FRAMES[i % FRAMES.len()], &mut rng))
        .collect()
}

#[test]
fn a_flood_of_10000_frames_a_second_is_dropped_while_the_vehicles_telemetry_gets_through() {
    // The test plays the vehicle on one socket and the attacker on another, both
    // aiming at the controller's link. The vehicle streams its heartbeat (10 Hz) and
    // gimbal attitude (100 Hz, yaw 0.1 rad); the attacker sends 10,000 frames in
    // about a second. The "loop" polls the link at 100 Hz meanwhile.
    let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
    let config = LinkConfig {
        endpoint: format!("udpout:{}", vehicle.local_addr().unwrap()),
        ..LinkConfig::default()
    };
    let budget = config.max_messages_per_poll;
    let mut link = MavlinkLink::open(&config).unwrap();
    link.send_heartbeat().unwrap();
    vehicle.set_read_timeout(Some(WATCHDOG)).unwrap();
    let (_, controller) = vehicle.recv_from(&mut [0u8; 300]).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let telemetry = {
        let stop = stop.clone();
        let vehicle = vehicle.try_clone().unwrap();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut sent = 0u64;
            let mut k = 0u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if k.is_multiple_of(10) {
                    let hb = v2(1, 1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
                    let _ = vehicle.send_to(&hb, controller);
                }
                let _ = vehicle.send_to(&v2(1, 154, &attitude(0.1)), controller);
                sent += 1;
                k += 1;
                let next = t0 + Duration::from_millis(10 * k);
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            sent
        })
    };
    let frames = flood_frames();
    let flood = std::thread::spawn(move || {
        let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
        blast(&attacker, controller, &frames, 10_000)
    });
    let mut state = VehicleState::new(link.ids());
    let t0 = Instant::now();
    let mut cycle = 0u64;
    let mut most = 0;
    let mut attitudes_seen = 0u64;
    let mut last_update = None;
    let mut lost_vehicle = 0u64;
    while !flood.is_finished() || t0.elapsed() < Duration::from_millis(1200) {
        assert!(t0.elapsed() < WATCHDOG, "the flood did not end");
        let now = t0.elapsed().as_nanos() as u64;
        let n = link.poll(now, &mut state);
        most = most.max(n);
        if let Some(a) = state.gimbal_attitude {
            assert!(
                (a.yaw_rad - 0.1).abs() < 1e-4,
                "a hostile attitude got in: {a:?}"
            );
            if last_update != Some(a.received_ns) {
                attitudes_seen += 1;
                last_update = Some(a.received_ns);
            }
        }
        // After the first heartbeat the vehicle must never look lost (T_hb = 3 s).
        if state.autopilot_heartbeat.is_some()
            && !state.vehicle_alive(now, config.heartbeat_timeout_ns())
        {
            lost_vehicle += 1;
        }
        cycle += 1;
        let next = t0 + Duration::from_millis(10 * cycle);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let flood_time = flood.join().unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let attitudes_sent = telemetry.join().unwrap();
    // Drain what is left, then the counts.
    while link.poll(u64::MAX / 2, &mut state) > 0 {}
    let c = link.counters();
    let per_kind = 10_000 / FRAMES.len() as u64;
    eprintln!(
        "flood: 10,000 frames in {:.3} s ({:.0}/s); {} polls, at most {most} messages \
         in one; {attitudes_seen} of {attitudes_sent} attitudes applied; {c:?}",
        flood_time.as_secs_f64(),
        10_000.0 / flood_time.as_secs_f64(),
        cycle
    );
    assert!(most <= budget, "a poll applied {most} > {budget}");
    assert_eq!(lost_vehicle, 0, "the vehicle looked lost during the flood");
    // The kernel may drop datagrams when the receive thread is descheduled on this
    // shared machine, so the counts are bounded, not exact: nothing hostile accepted,
    // and most of each kind seen and counted.
    assert_eq!(c.invalid, 0, "{c:?}");
    for (count, what) in [
        (c.foreign_system, "foreign system"),
        (c.foreign_component, "foreign component"),
        (c.addressed_elsewhere, "addressed elsewhere"),
        (c.parse_errors, "parse errors"),
        (c.bad_crc, "bad CRC"),
        (c.mavlink1, "MAVLink 1"),
    ] {
        assert!(
            (per_kind / 2..=per_kind + 1).contains(&count),
            "{what}: {count} of {per_kind}: {c:?}"
        );
    }
    // A 0xFD in the random garbage is a frame candidate too: near the end of its
    // datagram it counts as truncated, otherwise mostly as unsupported flags or an
    // unknown id (at most one per garbage datagram here, as they are short).
    for (count, what) in [
        (c.truncated, "truncated"),
        (c.unknown_message_id, "unknown message id"),
    ] {
        assert!(
            (per_kind / 2..=2 * per_kind + 2).contains(&count),
            "{what}: {count} of {per_kind}: {c:?}"
        );
    }
    // Every accepted message is the vehicle's (heartbeats and attitudes, none hostile).
    assert!(
        c.accepted <= attitudes_sent + attitudes_sent / 10 + 1,
        "{c:?}"
    );
    assert!(
        attitudes_seen * 2 >= attitudes_sent,
        "{attitudes_seen} of {attitudes_sent} attitudes applied"
    );
    assert_eq!(c.applied + c.unhandled, c.accepted, "{c:?}");
}

/// What the man in the middle of
/// `broken_frames_slipped_into_a_flight_are_counted_exactly_in_the_run_report` did.
struct Middle {
    /// Hostile datagrams sent to the controller, by kind (in `MIDDLE_KINDS` order).
    injected: [u64; 4],
    /// Gimbal setpoints the controller sent.
    setpoints: u64,
    /// Setpoints outside the rig's limits, or not finite.
    bad_setpoints: Vec<String>,
}

/// The broken kinds the man in the middle slips in.
const MIDDLE_KINDS: [Frame; 4] = [
    Frame::BadCrc,
    Frame::Truncated,
    Frame::UnknownId,
    Frame::Mavlink1,
];

#[test]
fn broken_frames_slipped_into_a_flight_are_counted_exactly_in_the_run_report() {
    // `active-pose run` flies firmware-sim's rig through a relay of the test's own on
    // loopback, which forwards every datagram both ways, checks every gimbal setpoint
    // the controller sends, and once the loop streams setpoints slips one frame of
    // each broken kind after each of the vehicle's datagrams, 25 of each in all, from
    // the vehicle's address as seen by the controller. The run's report must count
    // exactly those, by reason, and the flight must finish within its limits.
    const PER_KIND: u64 = 25;
    let dir = scratch("middle");
    let free_port = || {
        UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let sim_port = free_port();
    let sim_addr: SocketAddr = format!("127.0.0.1:{sim_port}").parse().unwrap();
    let prefix = format!("ap-hostile-middle-{}", std::process::id());
    let root = env!("CARGO_MANIFEST_DIR");
    let mut sim = Command::new(common::sim_binary())
        .args(["--config", &format!("{root}/config/sim-gimbal.toml")])
        .args(["--time-scale", "3", "--prefix", &prefix])
        .args(["--endpoint", &format!("udpin:{sim_addr}")])
        .args(["--scene", "pose", "--seed", "4"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let relay = UdpSocket::bind("127.0.0.1:0").unwrap();
    relay
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let relay_addr = relay.local_addr().unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let middle = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let mut m = Middle {
                injected: [0; 4],
                setpoints: 0,
                bad_setpoints: Vec::new(),
            };
            let mut controller = None;
            let mut buf = [0u8; 2048];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let Ok((n, from)) = relay.recv_from(&mut buf) else {
                    continue;
                };
                if from == sim_addr {
                    let Some(to) = controller else { continue };
                    let _ = relay.send_to(&buf[..n], to);
                    if m.setpoints > 0 && m.injected[0] < PER_KIND {
                        for (k, kind) in MIDDLE_KINDS.iter().enumerate() {
                            relay.send_to(&hostile_frame(*kind, &mut rng), to).unwrap();
                            m.injected[k] += 1;
                        }
                    }
                    continue;
                }
                controller = Some(from);
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                while let Ok((_, msg)) =
                    reader.read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
                {
                    if let MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(d) = msg {
                        m.setpoints += 1;
                        // sim-gimbal.toml: pitch -0.5..=1.3 rad, yaw a full turn (pi rounded out).
                        let ok = (-0.5..=1.3).contains(&d.pitch)
                            && d.yaw.abs() <= std::f32::consts::PI + 1e-4;
                        if !ok {
                            m.bad_setpoints.push(format!("{d:?}"));
                        }
                    }
                }
                let _ = relay.send_to(&buf[..n], sim_addr);
            }
            m
        })
    };
    let text = std::fs::read_to_string(format!("{root}/config/gimbal.toml"))
        .unwrap()
        .replace(
            "endpoint = \"udpout:127.0.0.1:14580\"",
            &format!("endpoint = \"udpout:{relay_addr}\""),
        )
        .replace(
            "prefix = \"active-pose\"",
            &format!("prefix = \"{prefix}\""),
        );
    let cfg = dir.join("gimbal.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_active-pose"))
        .args(["run", "--active-views", "2", "--time-scale", "3", "--json"])
        .arg("--config")
        .arg(&cfg)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let m = middle.join().unwrap();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let mut sim_log = String::new();
    std::io::Read::read_to_string(&mut sim.stderr.take().unwrap(), &mut sim_log).unwrap();
    sim.wait().unwrap();
    assert!(
        out.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let link = &report["mavlink"];
    eprintln!(
        "relay: injected {:?}, {} setpoints; the run's mavlink counters: {link}",
        m.injected, m.setpoints
    );
    assert_eq!(
        m.injected, [PER_KIND; 4],
        "the flight ended before every broken frame was sent"
    );
    for key in ["bad_crc", "truncated", "unknown_message_id", "mavlink1"] {
        assert_eq!(link[key], PER_KIND, "{key}: {link}");
    }
    for key in [
        "unsupported_flags",
        "garbage_bytes",
        "parse_errors",
        "invalid",
        "foreign_system",
    ] {
        assert_eq!(link[key], 0, "{key}: {link}");
    }
    assert_eq!(report["counters"]["active_views"], 2, "{report}");
    assert_eq!(report["setpoints_refused"], 0, "{report}");
    assert!(m.setpoints > 0);
    assert!(m.bad_setpoints.is_empty(), "{:?}", m.bad_setpoints);
    assert!(sim_log.contains(" 0 violations"), "{sim_log}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn firmware_sim_counts_a_flood_of_10000_frames_a_second_and_keeps_serving_its_peer() {
    let dir = std::env::temp_dir().join(format!("ap-hostile-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let record = dir.join("record.json");
    let root = env!("CARGO_MANIFEST_DIR");
    let stderr = std::fs::File::create(dir.join("stderr.txt")).unwrap();
    let mut sim = Command::new(common::sim_binary())
        .args(["--config", &format!("{root}/config/sim-gimbal.toml")])
        .args(["--endpoint", &format!("udpin:127.0.0.1:{port}")])
        .arg("--record")
        .arg(&record)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let sim_addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    // A companion (our link) that the sim must keep answering through the flood.
    let config = LinkConfig {
        endpoint: format!("udpout:{sim_addr}"),
        ..LinkConfig::default()
    };
    let mut link = MavlinkLink::open(&config).unwrap();
    let mut state = VehicleState::new(link.ids());
    let wait = |link: &mut MavlinkLink,
                state: &mut VehicleState,
                what: &str,
                done: &dyn Fn(&VehicleState) -> bool| {
        let t0 = Instant::now();
        while !done(state) {
            assert!(t0.elapsed() < WATCHDOG, "waiting for {what}");
            let _ = link.send_heartbeat();
            link.poll(t0.elapsed().as_nanos() as u64, state);
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    wait(&mut link, &mut state, "the sim's attitude", &|s| {
        s.gimbal_attitude.is_some()
    });
    let frames = flood_frames();
    let flood = std::thread::spawn(move || {
        let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
        blast(&attacker, sim_addr, &frames, 10_000)
    });
    // Through the flood the sim keeps streaming its attitude to us.
    let mut updates = 0u64;
    let mut last = state.gimbal_attitude.map(|a| a.received_ns);
    let t0 = Instant::now();
    while !flood.is_finished() {
        assert!(t0.elapsed() < WATCHDOG, "the flood did not end");
        let _ = link.send_heartbeat();
        link.poll(1_000_000_000 + t0.elapsed().as_nanos() as u64, &mut state);
        let now = state.gimbal_attitude.map(|a| a.received_ns);
        if now != last {
            updates += 1;
            last = now;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    flood.join().unwrap();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(sim.id() as libc::pid_t, libc::SIGTERM) };
    let status = sim.wait().unwrap();
    let log = std::fs::read_to_string(dir.join("stderr.txt")).unwrap_or_default();
    assert!(status.success(), "firmware-sim: {status}\n{log}");
    assert!(!log.contains("panicked"), "{log}");
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
    let t = &rec["summary"]["transport"];
    eprintln!("firmware-sim after the flood: {t}; {updates} attitude updates");
    // About 10 Hz of attitude for the second of the flood (at time scale 1).
    assert!(updates >= 5, "{updates} attitude updates during the flood");
    // The flood's datagrams were read (most: the kernel may drop some) and the
    // undecodable ones counted.
    let datagrams = t["datagrams"].as_u64().unwrap();
    assert!(datagrams >= 5_000, "{t}");
    let garbage = t["garbage_datagrams"].as_u64().unwrap();
    let per_kind = 10_000 / FRAMES.len() as u64;
    // Garbage, bad CRC, truncated, unknown id and MAVLink 2-only... the sim reads
    // MAVLink 1 too, so 4 kinds are undecodable; some random garbage may hold a frame
    // start that swallows part of the next datagram, never a valid frame.
    assert!(
        (2 * per_kind..=4 * per_kind + 1).contains(&garbage),
        "garbage {garbage}: {t}"
    );
    assert!(t["parse_errors"].as_u64().unwrap() >= per_kind / 2, "{t}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------
// Config and weights files, at the binaries
// ---------------------------------------------------------------------------------

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ap-hostile-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs a command that must fail cleanly with exit status `code`, no panic, and a
/// message starting with `prefix`.
fn refused_with(cmd: &mut Command, code: i32, prefix: &str) -> String {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(code),
        "{cmd:?}: {}\n{err}",
        out.status
    );
    assert!(!err.contains("panicked"), "{cmd:?} panicked:\n{err}");
    assert!(err.starts_with(prefix), "{cmd:?}:\n{err}");
    err
}

/// `active-pose` refusing its input: status 1, `error: ...`.
fn refused(cmd: &mut Command) -> String {
    refused_with(cmd, 1, "error:")
}

#[test]
fn contradictory_controller_configs_stop_run_naming_file_key_and_value() {
    let dir = scratch("cfg");
    let shipped =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/drone.toml"))
            .unwrap();
    let cases = [
        (
            "min_altitude_m = 0.5, max_altitude_m = 4.5",
            "min_altitude_m = 4.5, max_altitude_m = 0.5",
            &["min_altitude_m = 4.5", "max_altitude_m = 0.5"][..],
        ),
        (
            "radius_m = 2.75",
            "radius_m = 1.5",
            &["radius_m = 1.5", "min_distance_m = 1.5"],
        ),
        // Loads, but the orbit about the Panoptic rig's subject centre rises above
        // the ceiling: refused before any vehicle is contacted.
        (
            "min_altitude_m = 0.5, max_altitude_m = 4.5",
            "min_altitude_m = 0.5, max_altitude_m = 2.0",
            &[
                "radius_m = 2.75",
                "elevations up to",
                "above [motion.geofence] max_altitude_m = 2",
            ],
        ),
        ("rate_hz = 100.0", "rate_hz = 0.0", &["rate_hz = 0"]),
        (
            "cycle_budget_us = 2000",
            "cycle_budget_us = 500",
            &["stage_budget_us[2] (decision) = 1000", "cycle_budget_us"],
        ),
        (
            "azimuth = { max_velocity = 1.0,",
            "azimuth = { max_velocity = -1.0,",
            &["azimuth", "max_velocity = -1"],
        ),
        (
            "max_messages_per_poll = 64",
            "max_messages_per_poll = 0",
            &["max_messages_per_poll = 0"],
        ),
    ];
    for (k, (from, to, needles)) in cases.iter().enumerate() {
        assert!(shipped.contains(from), "{from}");
        let path = dir.join(format!("drone-{k}.toml"));
        std::fs::write(&path, shipped.replacen(from, to, 1)).unwrap();
        let err = refused(
            Command::new(env!("CARGO_BIN_EXE_active-pose"))
                .args(["run", "--config"])
                .arg(&path),
        );
        assert!(err.contains(&path.display().to_string()), "{err}");
        for n in *needles {
            assert!(err.contains(n), "{n:?} not in {err}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn contradictory_simulator_configs_stop_firmware_sim_naming_file_key_and_value() {
    let dir = scratch("simcfg");
    let shipped = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim-drone.toml"),
    )
    .unwrap();
    let cases = [
        (
            "max_rad = 0.5236",
            "max_rad = -1.6",
            "vehicle.gimbal.pitch.max_rad = -1.6",
        ),
        (
            "max_altitude_m = 20.0",
            "max_altitude_m = 0.5",
            "vehicle.geofence.max_altitude_m = 0.5",
        ),
        (
            "max_accel_m_s2 = 3.0",
            "max_accel_m_s2 = 0.0",
            "vehicle.drone.max_accel_m_s2 = 0",
        ),
        (
            "physics_step_s = 0.005",
            "physics_step_s = 0.0",
            "vehicle.physics_step_s = 0",
        ),
    ];
    for (k, (from, to, needle)) in cases.iter().enumerate() {
        assert!(shipped.contains(from), "{from}");
        let path = dir.join(format!("sim-{k}.toml"));
        std::fs::write(&path, shipped.replacen(from, to, 1)).unwrap();
        // firmware-sim exits with status 2 on a bad config.
        let err = refused_with(
            Command::new(common::sim_binary())
                .arg("--config")
                .arg(&path),
            2,
            "firmware-sim: config ",
        );
        assert!(
            err.contains(&path.display().to_string()) && err.contains(needle),
            "{needle:?} not in {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A policy file's tensors: name, shape, values.
type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

/// A policy file's metadata.
type Metadata = std::collections::HashMap<String, String>;

/// The shipped single-target policy's tensors and metadata.
fn shipped_policy() -> (Tensors, Metadata) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pose-drl-s.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap_or_default();
    let mut tensors: Vec<_> = file
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, view.shape().to_vec(), data)
        })
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    (tensors, meta)
}

/// Writes tensors (as F32, or `f64_tensor` as F64) with the metadata.
fn write_policy(
    path: &Path,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    meta: &Metadata,
    f64_tensor: Option<&str>,
) {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(n, _, d)| {
            if Some(n.as_str()) == f64_tensor {
                d.iter().flat_map(|v| f64::from(*v).to_le_bytes()).collect()
            } else {
                d.iter().flat_map(|v| v.to_le_bytes()).collect()
            }
        })
        .collect();
    let views = tensors.iter().zip(&bytes).map(|((n, s, _), b)| {
        let dtype = if Some(n.as_str()) == f64_tensor {
            safetensors::Dtype::F64
        } else {
            safetensors::Dtype::F32
        };
        (
            n.clone(),
            safetensors::tensor::TensorView::new(dtype, s.clone(), b).unwrap(),
        )
    });
    let out = safetensors::serialize(views, Some(meta.clone())).unwrap();
    std::fs::write(path, out).unwrap();
}

#[test]
fn broken_weights_are_refused_naming_the_file_and_the_tensor() {
    let dir = scratch("weights");
    let (good, meta) = shipped_policy();
    let victim = good
        .iter()
        .position(|t| t.0 == "conv2.weight")
        .expect("conv2.weight");
    let name = good[victim].0.clone();
    // (file label, tensors, the tensor stored as F64, what the error must name)
    let mut cases: Vec<(&str, Tensors, Option<&str>, Vec<String>)> = Vec::new();
    let mut renamed = good.clone();
    renamed[victim].0 = "conv2.weights".into();
    cases.push((
        "renamed",
        renamed,
        None,
        vec![name.clone(), "missing".into()],
    ));
    let mut extra = good.clone();
    extra.push(("head.extra".into(), vec![2], vec![0.0, 0.0]));
    cases.push((
        "extra",
        extra,
        None,
        vec!["head.extra".into(), "unexpected".into()],
    ));
    let mut reshaped = good.clone();
    let n = reshaped[victim].2.len();
    reshaped[victim].1 = vec![n];
    cases.push((
        "reshaped",
        reshaped,
        None,
        vec![name.clone(), "shape".into()],
    ));
    let mut nan = good.clone();
    nan[victim].2[5] = f32::NAN;
    cases.push((
        "nan",
        nan,
        None,
        vec![name.clone(), "NaN".into(), "index 5".into()],
    ));
    let mut inf = good.clone();
    inf[victim].2[9] = f32::NEG_INFINITY;
    cases.push((
        "inf",
        inf,
        None,
        vec![name.clone(), "-inf".into(), "index 9".into()],
    ));
    cases.push((
        "f64",
        good.clone(),
        Some(name.as_str()),
        vec![name.clone(), "F64".into()],
    ));
    for (label, tensors, f64_tensor, needles) in &cases {
        let path = dir.join(format!("{label}.safetensors"));
        write_policy(&path, tensors, &meta, *f64_tensor);
        let err = refused(
            Command::new(env!("CARGO_BIN_EXE_active-pose"))
                .args(["eval", "--mode", "s", "--policy"])
                .arg(&path),
        );
        assert!(err.contains(&path.display().to_string()), "{label}: {err}");
        for n in needles {
            assert!(err.contains(n.as_str()), "{label}: {n:?} not in {err}");
        }
    }
    // A truncated file.
    let path = dir.join("truncated.safetensors");
    write_policy(&path, &good, &meta, None);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = refused(
        Command::new(env!("CARGO_BIN_EXE_active-pose"))
            .args(["eval", "--mode", "s", "--policy"])
            .arg(&path),
    );
    assert!(err.contains(&path.display().to_string()), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
