//! Application glue: the control loop's I/O sides implemented over the real adapters
//! (iceoryx2 for observations and outputs). The loop itself knows only its traits.
//!
//! Publishing goes through a thread of its own: iceoryx2 0.10 allocates a small
//! reference-counted state on every loan, which the loop's rules forbid inside a cycle,
//! so the cycle only pushes into a lock-free fixed-capacity queue ([`QueuedOutputs`])
//! that the [`OutputThread`] drains and publishes (as PX4's logger runs beside the
//! controllers). Receiving observations in place does not allocate.

use crate::io::transport::{Transport, TransportError, topic};
use crate::msg::{FusedEstimate, Observation, StageTimings};
use crate::rt::control_loop::{ObservationIo, OutputIo};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use iceoryx2::sample::Sample;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// What the [`PublisherMonitor`] saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PublisherStatus {
    /// Observation publishers alive at the last check.
    pub publishers: u64,
    /// Times the last observation publisher went away (exited or died).
    pub losses: u64,
    /// Dead nodes (crashed processes) whose resources were cleaned up.
    pub dead_nodes_cleaned: u64,
}

/// Watches, beside the loop, whether anyone publishes observations: every `interval` it
/// removes the resources of dead nodes (so a crashed camera process stops counting as a
/// publisher) and counts the observation publishers. A publisher that goes away is
/// reported once (`tracing` warning) and counted; its return is reported too. The loop
/// itself sees the same event as stale observations and holds.
pub struct PublisherMonitor {
    stop: Arc<AtomicBool>,
    status: Arc<[AtomicU64; 3]>,
    thread: Option<JoinHandle<()>>,
    /// Disconnected when the thread ends, so stopping can wait for it with a timeout.
    ended: std::sync::mpsc::Receiver<()>,
}

/// How long stopping waits for the monitor thread before leaving it behind.
const MONITOR_STOP_TIMEOUT: Duration = Duration::from_secs(2);

impl PublisherMonitor {
    /// Starts watching `<prefix>/observation` with a node of its own.
    pub fn start(prefix: &str, interval: Duration) -> Result<Self, TransportError> {
        let stop = Arc::new(AtomicBool::new(false));
        let status: Arc<[AtomicU64; 3]> = Arc::new(std::array::from_fn(|_| AtomicU64::new(0)));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (ended_tx, ended) = std::sync::mpsc::channel::<()>();
        let prefix = prefix.to_string();
        let thread = {
            let (stop, status) = (stop.clone(), status.clone());
            std::thread::Builder::new()
                .name("publisher-monitor".into())
                .spawn(move || {
                    let _ended = ended_tx;
                    // iceoryx2 nodes are not Send: create it on this thread.
                    let transport = match Transport::new(&prefix, "publisher-monitor")
                        .and_then(|t| t.publishers::<Observation>(topic::OBSERVATION).map(|_| t))
                    {
                        Ok(t) => {
                            let _ = ready_tx.send(Ok(()));
                            t
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    let mut seen = false;
                    while !stop.load(Ordering::Acquire) {
                        let cleaned = transport.cleanup_dead_nodes();
                        status[2].fetch_add(cleaned, Ordering::AcqRel);
                        if cleaned > 0 {
                            tracing::warn!("removed {cleaned} dead iceoryx2 node(s)");
                        }
                        let n = transport
                            .publishers::<Observation>(topic::OBSERVATION)
                            .unwrap_or(0) as u64;
                        if seen && n == 0 {
                            status[1].fetch_add(1, Ordering::AcqRel);
                            tracing::warn!(
                                "the observation publisher on `{}/{}` is gone (exited or died)",
                                transport.prefix(),
                                topic::OBSERVATION
                            );
                        } else if !seen && n > 0 && status[1].load(Ordering::Acquire) > 0 {
                            tracing::info!("an observation publisher is back");
                        }
                        status[0].store(n, Ordering::Release);
                        seen = n > 0;
                        std::thread::park_timeout(interval);
                    }
                })
                .map_err(|e| TransportError::Node {
                    name: "publisher-monitor thread".into(),
                    message: e.to_string(),
                })?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(TransportError::Node {
                    name: "publisher-monitor thread".into(),
                    message: "exited during start-up".into(),
                });
            }
        }
        Ok(Self {
            stop,
            status,
            thread: Some(thread),
            ended,
        })
    }

    /// The status so far.
    pub fn status(&self) -> PublisherStatus {
        PublisherStatus {
            publishers: self.status[0].load(Ordering::Acquire),
            losses: self.status[1].load(Ordering::Acquire),
            dead_nodes_cleaned: self.status[2].load(Ordering::Acquire),
        }
    }

    /// Stops the thread and returns the final status.
    pub fn stop(mut self) -> PublisherStatus {
        self.halt();
        self.status()
    }

    /// Stops the thread; one stuck in iceoryx2 for [`MONITOR_STOP_TIMEOUT`] is left
    /// behind (and reported) so that the controller can still exit.
    fn halt(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            match self.ended.recv_timeout(MONITOR_STOP_TIMEOUT) {
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => tracing::warn!(
                    "the publisher monitor did not stop within {MONITOR_STOP_TIMEOUT:?}; left behind"
                ),
                _ => {
                    let _ = t.join();
                }
            }
        }
    }
}

impl Drop for PublisherMonitor {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Observations from iceoryx2, read in place: the newest sample is held (borrowed from
/// shared memory) until a newer one arrives, and one lent to a pending decision until
/// it is back.
pub struct IceoryxObservations {
    subscriber: Subscriber<ipc::Service, Observation, ()>,
    current: Option<Sample<ipc::Service, Observation, ()>>,
    lent: Option<Sample<ipc::Service, Observation, ()>>,
    receive_errors: u64,
    superseded: u64,
}

impl IceoryxObservations {
    /// Subscribes to `<prefix>/observation`.
    pub fn new(transport: &Transport) -> Result<Self, TransportError> {
        Ok(Self {
            subscriber: transport.subscriber::<Observation>(topic::OBSERVATION)?,
            current: None,
            lent: None,
            receive_errors: 0,
            superseded: 0,
        })
    }

    /// Receive calls that failed (the connection was broken).
    pub fn receive_errors(&self) -> u64 {
        self.receive_errors
    }

    /// Observations that arrived but were replaced by a newer one before the loop used
    /// them (frames the loop skipped).
    pub fn superseded(&self) -> u64 {
        self.superseded
    }
}

impl ObservationIo for IceoryxObservations {
    fn receive(&mut self) -> bool {
        let mut fresh = false;
        // Bounded: the subscriber buffers at most SUBSCRIBER_BUFFER samples.
        for _ in 0..=crate::io::transport::SUBSCRIBER_BUFFER {
            if self.lent.is_some() {
                // Two may be borrowed (`subscriber_max_borrowed_samples`): with one lent,
                // the current one goes before the next is taken (if there is one).
                match self.subscriber.has_samples() {
                    Ok(true) => self.current = None,
                    Ok(false) => break,
                    Err(_) => {
                        self.receive_errors += 1;
                        break;
                    }
                }
            }
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    if fresh {
                        self.superseded += 1;
                    }
                    // Release the old sample before holding the new one.
                    self.current = None;
                    self.current = Some(sample);
                    fresh = true;
                }
                Ok(None) => break,
                Err(_) => {
                    self.receive_errors += 1;
                    break;
                }
            }
        }
        // A newer one taken back by the publisher (safe overflow) after `has_samples`
        // leaves none: lost, as its sequence number will show.
        fresh && self.current.is_some()
    }

    fn current(&self) -> Option<&Observation> {
        self.current.as_ref().map(|s| s.payload())
    }

    fn superseded(&self) -> u64 {
        self.superseded
    }

    /// A sample's payload stays where it is in shared memory, unused by the publisher,
    /// while the sample is held.
    const LENDS: bool = true;

    fn lend_current(&mut self) {
        self.lent = self.current.take();
    }

    fn release_lent(&mut self) {
        self.lent = None;
    }
}

/// Fused estimates and stage timings published over iceoryx2.
pub struct IceoryxOutputs {
    fused: Publisher<ipc::Service, FusedEstimate, ()>,
    timings: Publisher<ipc::Service, StageTimings, ()>,
    send_errors: u64,
}

impl IceoryxOutputs {
    /// Publishers on `<prefix>/fused_estimate` and `<prefix>/stage_timings`.
    pub fn new(transport: &Transport) -> Result<Self, TransportError> {
        Ok(Self {
            fused: transport.publisher::<FusedEstimate>(topic::FUSED_ESTIMATE)?,
            timings: transport.publisher::<StageTimings>(topic::STAGE_TIMINGS)?,
            send_errors: 0,
        })
    }

    /// Publishes that failed (no loan available or a broken connection).
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }
}

impl OutputIo for IceoryxOutputs {
    fn fused(&mut self, estimate: &FusedEstimate) {
        let ok = self
            .fused
            .loan_uninit()
            .map(|s| s.write_payload(*estimate).send().is_ok());
        if !matches!(ok, Ok(true)) {
            self.send_errors += 1;
        }
    }

    fn timings(&mut self, timings: &StageTimings) {
        let ok = self
            .timings
            .loan_uninit()
            .map(|s| s.write_payload(*timings).send().is_ok());
        if !matches!(ok, Ok(true)) {
            self.send_errors += 1;
        }
    }
}

/// Capacity of the queue between the loop and the output thread (1 s of cycles at
/// 100 Hz plus estimates).
pub const OUTPUT_QUEUE: usize = 256;

/// One message for the output thread.
#[derive(Clone, Copy, Debug)]
#[allow(clippy::large_enum_variant)] // both are small, fixed-size, copied by value on purpose
pub enum OutputMessage {
    /// A fused estimate.
    Fused(FusedEstimate),
    /// One cycle's timings.
    Timings(StageTimings),
}

type OutputQueue = heapless::spsc::Queue<OutputMessage, OUTPUT_QUEUE>;

/// The loop's output side: pushes into the lock-free queue, never blocks or allocates;
/// a full queue drops the message and counts it.
pub struct QueuedOutputs {
    producer: heapless::spsc::Producer<'static, OutputMessage>,
    dropped: Arc<AtomicU64>,
}

impl QueuedOutputs {
    /// Messages dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl OutputIo for QueuedOutputs {
    fn fused(&mut self, estimate: &FusedEstimate) {
        if self
            .producer
            .enqueue(OutputMessage::Fused(*estimate))
            .is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn timings(&mut self, timings: &StageTimings) {
        if self
            .producer
            .enqueue(OutputMessage::Timings(*timings))
            .is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The thread that publishes what the loop queued. Stops (after draining) when dropped.
pub struct OutputThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<u64, TransportError>>>,
}

impl OutputThread {
    /// Starts the output thread on `<prefix>` and returns it with the loop's side of
    /// the queue. The queue is allocated here, once, and lives for the process.
    pub fn start(prefix: &str) -> Result<(Self, QueuedOutputs), TransportError> {
        let queue: &'static mut OutputQueue = Box::leak(Box::new(OutputQueue::new()));
        let (producer, mut consumer) = queue.split();
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let prefix = prefix.to_string();
        let stop_flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("outputs".into())
            .spawn(move || {
                // iceoryx2 ports are not Send: create them on this thread.
                let made = Transport::new(&prefix, "controller-outputs")
                    .and_then(|t| IceoryxOutputs::new(&t).map(|o| (t, o)));
                let (_transport, mut outputs) = match made {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return Ok(0);
                    }
                };
                loop {
                    let stopping = stop_flag.load(Ordering::Acquire);
                    while let Some(m) = consumer.dequeue() {
                        match m {
                            OutputMessage::Fused(e) => outputs.fused(&e),
                            OutputMessage::Timings(t) => outputs.timings(&t),
                        }
                    }
                    if stopping {
                        return Ok(outputs.send_errors());
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            })
            .map_err(|e| TransportError::Node {
                name: "outputs thread".into(),
                message: e.to_string(),
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(TransportError::Node {
                    name: "outputs thread".into(),
                    message: "exited during start-up".into(),
                });
            }
        }
        let outputs = QueuedOutputs {
            producer,
            dropped: Arc::new(AtomicU64::new(0)),
        };
        Ok((
            Self {
                stop,
                handle: Some(handle),
            },
            outputs,
        ))
    }

    /// Drains the queue, stops the thread and returns the publish errors it counted.
    pub fn stop(mut self) -> u64 {
        self.join()
    }

    fn join(&mut self) -> u64 {
        self.stop.store(true, Ordering::Release);
        self.handle
            .take()
            .and_then(|h| h.join().ok())
            .and_then(Result::ok)
            .unwrap_or(0)
    }
}

impl Drop for OutputThread {
    fn drop(&mut self) {
        self.join();
    }
}

/// The gimbal (orbital rig) over MAVLink gimbal protocol v2: telemetry from
/// GIMBAL_DEVICE_ATTITUDE_STATUS, setpoints as GIMBAL_MANAGER_SET_PITCHYAW angles,
/// our HEARTBEAT at 1 Hz. Azimuth is the yaw axis, elevation the pitch axis.
pub struct MavlinkGimbal {
    link: crate::io::mavlink::MavlinkLink,
    state: crate::io::mavlink::VehicleState,
    heartbeat_timeout_ns: u64,
    next_heartbeat_ns: u64,
    refused: u64,
    send_errors: u64,
    keep_control: bool,
    next_take_ns: u64,
    control_retakes: u64,
}

impl MavlinkGimbal {
    /// Wraps an open link.
    pub fn new(link: crate::io::mavlink::MavlinkLink) -> Self {
        let state = crate::io::mavlink::VehicleState::new(link.ids());
        let heartbeat_timeout_ns = link.config().heartbeat_timeout_ns();
        Self {
            link,
            state,
            heartbeat_timeout_ns,
            next_heartbeat_ns: 0,
            refused: 0,
            send_errors: 0,
            keep_control: false,
            next_take_ns: 0,
            control_retakes: 0,
        }
    }

    /// While on, gimbal control is taken again when the vehicle is alive and reports
    /// nobody in control (it rebooted, or dropped us), at most once a second. Control
    /// another client holds is left alone. Turn it off before releasing control.
    pub fn keep_control(&mut self, on: bool) {
        self.keep_control = on;
    }

    /// How many times control was taken again ([`Self::keep_control`]).
    pub fn control_retakes(&self) -> u64 {
        self.control_retakes
    }

    /// The vehicle state as last polled.
    pub fn state(&self) -> &crate::io::mavlink::VehicleState {
        &self.state
    }

    /// The link (for start-up and shutdown commands outside the loop).
    pub fn link_mut(&mut self) -> &mut crate::io::mavlink::MavlinkLink {
        &mut self.link
    }

    /// Setpoints refused before sending (outside the gimbal manager's limits or NaN).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Setpoints the socket did not take.
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }

    /// Whether the vehicle's heartbeat is fresh and it reports us in gimbal control.
    fn alive(&self, now_ns: u64) -> bool {
        self.state.vehicle_alive(now_ns, self.heartbeat_timeout_ns)
            && self.state.in_gimbal_control()
    }

    /// Polls the link and sends the heartbeat when due (also usable outside the loop).
    pub fn service(&mut self, now_ns: u64) {
        self.link.poll(now_ns, &mut self.state);
        if now_ns >= self.next_heartbeat_ns {
            if self.link.send_heartbeat().is_err() {
                self.send_errors += 1;
            }
            self.next_heartbeat_ns = now_ns + 1_000_000_000;
        }
        if self.keep_control
            && now_ns >= self.next_take_ns
            && self.state.gimbal_control_free()
            && self.state.vehicle_alive(now_ns, self.heartbeat_timeout_ns)
        {
            if self.link.take_gimbal_control().is_err() {
                self.send_errors += 1;
            }
            self.control_retakes += 1;
            self.next_take_ns = now_ns + 1_000_000_000;
            tracing::warn!("the gimbal reports nobody in control: taking control again");
        }
    }
}

impl crate::rt::control_loop::VehicleIo for MavlinkGimbal {
    fn sent_sequence(&self) -> Option<u8> {
        self.link.last_sequence()
    }

    fn poll(&mut self, now_ns: u64) -> crate::rt::control_loop::Telemetry {
        self.service(now_ns);
        let att = self.state.gimbal_attitude;
        crate::rt::control_loop::Telemetry {
            angles: att.map(|a| crate::algo::motion::angles_from_gimbal(a.yaw_rad, a.pitch_rad)),
            rates: att.map_or([0.0; 2], |a| [a.yaw_rate_rad_s, a.pitch_rate_rad_s]),
            alive: self.alive(now_ns),
            following: self.alive(now_ns),
        }
    }

    fn send(&mut self, _now_ns: u64, sp: &crate::rt::control_loop::OrbitSetpoint) -> bool {
        let (yaw, pitch) = crate::algo::motion::gimbal_angles(sp.angles);
        let within = self.state.gimbal_manager.is_some_and(|g| {
            (g.pitch_min_rad..=g.pitch_max_rad).contains(&pitch)
                && (g.yaw_min_rad..=g.yaw_max_rad).contains(&yaw)
        });
        if !within {
            self.refused += 1;
            if self.refused <= 3 {
                tracing::warn!(yaw, pitch, limits = ?self.state.gimbal_manager, "setpoint outside the gimbal manager's limits: not sent");
            }
            return false;
        }
        if self.link.send_gimbal_pitch_yaw(pitch, yaw).is_err() {
            self.send_errors += 1;
            return false;
        }
        true
    }
}

/// The drone over MAVLink: it flies the orbit around the subject centre in offboard
/// mode. Telemetry is LOCAL_POSITION_NED turned into orbit angles. Setpoints are
/// SET_POSITION_TARGET_LOCAL_NED (position, velocity, yaw facing the subject) and a
/// gimbal pitch that keeps the subject centred. Every setpoint passes the geofence and
/// the speed limit first, or is refused and counted.
pub struct MavlinkDrone {
    gimbal: MavlinkGimbal,
    orbit: crate::algo::motion::Orbit,
    fence: crate::algo::motion::Geofence,
    max_speed_m_s: f64,
    reenter_offboard: bool,
    offboard: OffboardCounters,
    /// Offboard in the last heartbeat seen.
    was_offboard: bool,
    /// Requests left for the current loss; `None` while in offboard.
    requests_left: Option<u32>,
    next_request_ns: u64,
}

/// What the drone's offboard watch saw in flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct OffboardCounters {
    /// Times a heartbeat showed the drone out of offboard after one showed it in.
    pub losses: u64,
    /// Requests to enter offboard again (`[motion] reenter_offboard`).
    pub reentry_requests: u64,
    /// Times the drone was back in offboard after a loss.
    pub reentries: u64,
}

/// Requests to enter offboard again per loss of it.
const REENTRY_REQUESTS: u32 = 3;
/// Setpoint stream before the first request (PX4 needs more than 1 s of it), ns.
const REENTRY_STREAM_NS: u64 = 1_500_000_000;
/// Between requests, ns.
const REENTRY_RETRY_NS: u64 = 2_000_000_000;

/// Whether a PX4 `custom_mode` is AUTO LOITER (Hold), the mode the offboard-loss
/// failsafe of a multicopter switches to. A pilot's own modes (MANUAL, POSCTL, ...)
/// are not.
fn is_failsafe_hold(custom_mode: u32) -> bool {
    use crate::io::mavlink::px4;
    px4::main_mode(custom_mode) == px4::MAIN_MODE_AUTO
        && px4::sub_mode(custom_mode) == px4::SUB_MODE_AUTO_LOITER
}

impl MavlinkDrone {
    /// The drone on a link already wrapped (and handshaken) as a [`MavlinkGimbal`].
    pub fn new(
        gimbal: MavlinkGimbal,
        orbit: crate::algo::motion::Orbit,
        fence: crate::algo::motion::Geofence,
        max_speed_m_s: f64,
    ) -> Self {
        Self {
            gimbal,
            orbit,
            fence,
            max_speed_m_s,
            reenter_offboard: false,
            offboard: OffboardCounters::default(),
            was_offboard: false,
            requests_left: None,
            next_request_ns: 0,
        }
    }

    /// While on, a drone the offboard-loss failsafe put in Hold (armed, AUTO LOITER)
    /// is asked to enter offboard again: after 1.5 s of setpoint stream, then every
    /// 2 s, at most 3 times per loss. Only with the config's `reenter_offboard`.
    pub fn reenter_offboard(&mut self, on: bool) {
        self.reenter_offboard = on;
    }

    /// Offboard losses and re-entries seen so far.
    pub fn offboard_counters(&self) -> OffboardCounters {
        self.offboard
    }

    /// Follows the mode in the fresh heartbeat `hb`: counts losses and re-entries of
    /// offboard and asks for it again when allowed.
    fn watch_offboard(&mut self, now_ns: u64, hb: crate::io::mavlink::Heartbeat) {
        let offboard = hb.is_px4_offboard();
        match (self.was_offboard, offboard) {
            (true, false) => {
                self.offboard.losses += 1;
                self.requests_left = Some(REENTRY_REQUESTS);
                self.next_request_ns = now_ns + REENTRY_STREAM_NS;
                tracing::warn!(
                    main_mode = crate::io::mavlink::px4::main_mode(hb.custom_mode),
                    sub_mode = crate::io::mavlink::px4::sub_mode(hb.custom_mode),
                    armed = hb.armed(),
                    reenter = self.reenter_offboard,
                    "the drone left offboard mode; setpoints keep streaming from where it is"
                );
            }
            (false, true) if self.requests_left.is_some() => {
                self.offboard.reentries += 1;
                self.requests_left = None;
                tracing::info!("the drone is in offboard mode again");
            }
            _ => {}
        }
        self.was_offboard = offboard;
        if let Some(left) = self.requests_left.as_mut().filter(|n| **n > 0)
            && self.reenter_offboard
            && hb.armed()
            && is_failsafe_hold(hb.custom_mode)
            && now_ns >= self.next_request_ns
        {
            *left -= 1;
            self.offboard.reentry_requests += 1;
            self.next_request_ns = now_ns + REENTRY_RETRY_NS;
            if self.gimbal.link.set_offboard_mode().is_err() {
                self.gimbal.send_errors += 1;
            }
            if *left == 0 {
                tracing::error!(
                    "asked {REENTRY_REQUESTS} times to enter offboard again; asking no more until it does"
                );
            }
        }
    }

    /// The shared MAVLink side (state, link, counters).
    pub fn mavlink(&mut self) -> &mut MavlinkGimbal {
        &mut self.gimbal
    }

    /// The orbit flown.
    pub fn orbit(&self) -> &crate::algo::motion::Orbit {
        &self.orbit
    }

    /// Checks and sends the setpoint for orbit angles `a` with angle rates `rates`;
    /// false if refused or not sent.
    pub fn send_orbit(
        &mut self,
        now_ns: u64,
        a: crate::algo::rig::ViewAngles,
        rates: [f64; 2],
    ) -> bool {
        let sp = self.orbit.setpoint(a, rates);
        let ok = self.fence.check(&sp, self.orbit.centre_ned).is_ok()
            && crate::algo::motion::check_speed(&sp, self.max_speed_m_s).is_ok();
        if !ok {
            self.gimbal.refused += 1;
            if self.gimbal.refused <= 3 {
                tracing::warn!(
                    ?sp,
                    "drone setpoint outside the geofence or speed limit: not sent"
                );
            }
            return false;
        }
        let pos = nalgebra::Vector3::from(sp.position_ned);
        let vel = nalgebra::Vector3::from(sp.velocity_ned);
        let sent = self
            .gimbal
            .link
            .send_position_target(now_ns, &pos, &vel, sp.yaw)
            .is_ok();
        // The gimbal pitch keeps the subject centred; yaw is the vehicle's.
        let pitched = self
            .gimbal
            .link
            .send_gimbal_pitch_yaw(sp.gimbal_pitch, 0.0)
            .is_ok();
        if !(sent && pitched) {
            self.gimbal.send_errors += 1;
        }
        sent
    }
}

impl crate::rt::control_loop::VehicleIo for MavlinkDrone {
    fn poll(&mut self, now_ns: u64) -> crate::rt::control_loop::Telemetry {
        self.gimbal.service(now_ns);
        let fresh = self
            .gimbal
            .state
            .vehicle_alive(now_ns, self.gimbal.heartbeat_timeout_ns);
        let hb = self.gimbal.state.autopilot_heartbeat.filter(|_| fresh);
        if let Some(hb) = hb {
            self.watch_offboard(now_ns, hb);
        }
        // Armed and out of offboard (a failsafe, or a pilot's takeover), the drone still
        // gets the stream: PX4 ignores it there, and needs it to enter offboard again.
        let alive = hb.is_some_and(|h| h.armed());
        let following = hb.is_some_and(|h| h.is_px4_offboard());
        let st = &self.gimbal.state;
        let Some(lp) = st.local_position else {
            return crate::rt::control_loop::Telemetry {
                angles: None,
                rates: [0.0; 2],
                alive,
                following,
            };
        };
        let p = lp.position_ned_m;
        let (a, _) = self.orbit.angles_of([p.x, p.y, p.z]);
        // Angle rates by a 10 ms look-ahead along the measured velocity.
        let v = lp.velocity_ned_m_s;
        let h = 0.01;
        let (b, _) = self
            .orbit
            .angles_of([p.x + v.x * h, p.y + v.y * h, p.z + v.z * h]);
        let d_az = (b.azimuth - a.azimuth + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        crate::rt::control_loop::Telemetry {
            angles: Some(a),
            rates: [d_az / h, (b.elevation - a.elevation) / h],
            alive,
            following,
        }
    }

    fn send(&mut self, now_ns: u64, sp: &crate::rt::control_loop::OrbitSetpoint) -> bool {
        self.send_orbit(now_ns, sp.angles, sp.rates)
    }

    fn sent_sequence(&self) -> Option<u8> {
        self.gimbal.link.last_sequence()
    }
}
