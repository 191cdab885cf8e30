//! The simulator's camera: publishes an [`Observation`] per frame for the vehicle's
//! camera pose, on its own frame clock (frames at `start + k / fps` of the scaled
//! clock, the first at the first physics step; a real camera free-runs the same way,
//! whatever its controller does), and the
//! scene's [`GroundTruth`] for the evaluator, over iceoryx2, and notifies the event
//! service beside the observations after each frame, so the controller takes it in at
//! once rather than at its next cycle. In time-freeze mode it
//! listens to the controller's fused estimates and moves the scene to its next instant
//! after each finished active-view.

use crate::config::VehicleKind;
use crate::vehicle::pose::{CameraSink, VehiclePose};
use active_pose::algo::motion::NedFrame;
use active_pose::algo::rig::ViewAngles;
use active_pose::io::transport::{Transport, TransportError, topic};
use active_pose::msg::{FusedEstimate, GroundTruth, Observation};
use active_pose::platform::clock::{Clock, ScaledClock};
use active_pose::sim::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;

/// Counters of the camera.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct CameraCounters {
    /// Frames published.
    pub frames: u64,
    /// Frames that could not be published (no free sample).
    pub dropped: u64,
    /// Frames whose notification failed (the controller then reads them at its cycle).
    pub notify_errors: u64,
    /// Time-freezes advanced to (none in real time).
    pub advances: u64,
}

/// The virtual camera publishing over iceoryx2.
pub struct CameraPublisher {
    camera: VirtualCamera,
    observations: Publisher<ipc::Service, Observation, ()>,
    frame_sent: Notifier<ipc::Service>,
    truth: Publisher<ipc::Service, GroundTruth, ()>,
    fused: Subscriber<ipc::Service, FusedEstimate, ()>,
    period_ns: u64,
    next_frame_ns: Option<u64>,
    /// The pose of the last physics step, which the next frame shows.
    pose: Option<CameraPose>,
    last_truth_frame: Option<u64>,
    counters: CameraCounters,
    clock: ScaledClock,
    ned: NedFrame,
    _transport: Transport,
}

impl CameraPublisher {
    /// Opens the services under `prefix` for `camera` (the synthetic world or a replay).
    pub fn new(
        prefix: &str,
        camera: VirtualCamera,
        cfg: &CameraConfig,
        clock: ScaledClock,
    ) -> Result<Self, TransportError> {
        let transport = Transport::new(prefix, "firmware-sim")?;
        let observations = transport.publisher::<Observation>(topic::OBSERVATION)?;
        let frame_sent = transport.notifier(topic::OBSERVATION)?;
        let truth = transport.publisher::<GroundTruth>(topic::GROUND_TRUTH)?;
        let fused = transport.subscriber::<FusedEstimate>(topic::FUSED_ESTIMATE)?;
        let c = camera.rig().sphere().centre_mm;
        // Local NED origin: the floor (y = 0) under the rig's sphere centre.
        let ned = NedFrame {
            origin_mm: nalgebra::Vector3::new(c.x, 0.0, c.z),
        };
        Ok(Self {
            camera,
            observations,
            frame_sent,
            truth,
            fused,
            period_ns: (1e9 / cfg.fps) as u64,
            next_frame_ns: None,
            pose: None,
            last_truth_frame: None,
            counters: CameraCounters::default(),
            clock,
            ned,
            _transport: transport,
        })
    }

    /// The counters so far.
    pub fn counters(&self) -> CameraCounters {
        self.counters
    }

    /// Captures the frame due at `at_ns` from the last pose and moves the frame clock
    /// on: frames stay on their grid, and a late capture skips the frames it missed
    /// rather than bunching them up.
    fn capture(&mut self, at_ns: u64) {
        while let Ok(Some(_)) = self.fused.receive() {
            if self.camera.advance() {
                self.counters.advances += 1;
            }
        }
        let Some(pose) = self.pose else {
            return;
        };
        let due = self.next_frame_ns.unwrap_or(at_ns);
        let now = self.clock.now().get().max(at_ns);
        let behind = now.saturating_sub(due) / self.period_ns;
        self.next_frame_ns = Some(due + (behind + 1) * self.period_ns);
        self.publish_truth(at_ns);
        match self.observations.loan_uninit() {
            Ok(mut sample) => {
                // Each map written once, into the sample.
                let obs = self
                    .camera
                    .render_in_place(&pose, at_ns, sample.payload_mut());
                obs.publish_ns = self.clock.now().get().max(obs.capture_ns);
                // SAFETY: render_in_place initialised the whole payload.
                let sample = unsafe { sample.assume_init() };
                if sample.send().is_ok() {
                    self.counters.frames += 1;
                    if self.frame_sent.notify().is_err() {
                        self.counters.notify_errors += 1;
                    }
                } else {
                    self.counters.dropped += 1;
                }
            }
            Err(_) => self.counters.dropped += 1,
        }
    }

    fn publish_truth(&mut self, now_ns: u64) {
        let (frame, _) = self.camera.scene_time(now_ns);
        if self.last_truth_frame == Some(frame) {
            return;
        }
        if let Ok(mut sample) = self.truth.loan_uninit() {
            let gt = sample.payload_mut().write(GroundTruth::empty());
            self.camera.ground_truth(now_ns, gt);
            // SAFETY: the payload was written just above.
            if unsafe { sample.assume_init() }.send().is_ok() {
                self.last_truth_frame = Some(frame);
            }
        }
    }
}

impl CameraSink for CameraPublisher {
    fn on_tick(&mut self, now_ns: u64, pose: &VehiclePose) {
        self.pose = Some(self.camera_pose(pose));
        self.next_frame_ns.get_or_insert(now_ns);
    }

    fn next_frame_ns(&self) -> Option<u64> {
        self.pose.and(self.next_frame_ns)
    }

    fn on_frame(&mut self, at_ns: u64) {
        self.capture(at_ns);
    }
}

impl CameraPublisher {
    /// Where the vehicle's pose puts the camera.
    fn camera_pose(&self, pose: &VehiclePose) -> CameraPose {
        match pose.kind {
            // The orbital rig: yaw is the azimuth, pitch the elevation.
            VehicleKind::Gimbal => CameraPose::Orbit(ViewAngles {
                azimuth: pose.gimbal_yaw_rad,
                elevation: pose.gimbal_pitch_rad,
            }),
            // The drone: a free camera at the vehicle's position, looking along its
            // heading plus gimbal yaw, tilted by the gimbal pitch (positive up).
            VehicleKind::Drone => {
                let p = pose.position_ned_m;
                let centre_mm = self.ned.ned_to_world([p.x, p.y, p.z]);
                let (yaw, pitch) = (pose.yaw_rad + pose.gimbal_yaw_rad, pose.gimbal_pitch_rad);
                let d_ned = [
                    pitch.cos() * yaw.cos(),
                    pitch.cos() * yaw.sin(),
                    -pitch.sin(),
                ];
                let ahead = self
                    .ned
                    .ned_to_world([p.x + d_ned[0], p.y + d_ned[1], p.z + d_ned[2]]);
                CameraPose::Free {
                    centre_mm,
                    target_mm: ahead,
                }
            }
        }
    }
}
