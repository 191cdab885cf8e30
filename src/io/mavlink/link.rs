//! [`MavlinkLink`], one MAVLink 2 connection to one vehicle, and its receive and send
//! threads.
//!
//! Threads and real-time rules:
//! - [`MavlinkLink::open`] spawns one receive thread. It owns the socket or the serial
//!   port and blocks in a read with a timeout (100 ms, so it notices shutdown), and
//!   frames the bytes itself: on UDP each datagram on its own
//!   ([`DatagramFrames`](super::DatagramFrames)), on serial the byte stream, where a
//!   frame may be split across reads ([`StreamFrames`], a fixed buffer). Both use the
//!   same candidate checks, so on every endpoint bad CRCs, truncated frames, unknown
//!   message ids, unsupported flags, MAVLink 1 frames and garbage are counted by reason,
//!   and MAVLink 2 signing ([`crate::io::mavlink::signing`]) is checked the same way. It
//!   keeps only messages from the configured vehicle (see
//!   [`classify`](super::classify)) and pushes them into a fixed-capacity lock-free SPSC
//!   queue ([`RX_QUEUE_CAPACITY`](super::RX_QUEUE_CAPACITY) messages). When the queue is
//!   full the message is dropped and counted, the thread never waits for the control
//!   loop.
//! - The control loop calls [`MavlinkLink::poll`] once per cycle: it drains the queue
//!   without blocking or allocating and updates a plain [`VehicleState`] (`Copy`, no
//!   heap) through the pure [`VehicleState::apply`].
//! - Senders encode on the stack (and sign) in the caller's thread, number the frame
//!   and hand it to a send thread through a second lock-free SPSC queue
//!   ([`TX_QUEUE_CAPACITY`](super::TX_QUEUE_CAPACITY) frames). The send thread polls the
//!   queue every [`TX_POLL`] and writes one datagram (UDP, to a peer address behind a
//!   mutex the receive thread takes only when a `udpin` link learns a new vehicle
//!   address) or frame (serial). So the control loop makes no system call and takes no
//!   lock to send: a write the kernel or the host stalls (a CI run saw one UDP send take
//!   29 ms) stalls the send thread, not the cycle. The loop does not wake the send
//!   thread either: a wake-up takes the other CPU's run-queue lock, and on a VM whose
//!   other vCPU the host has descheduled the waker can spin for the host's time slice
//!   (a 100,000-cycle `bench` saw the setpoint stage, whose only system call was
//!   then that wake-up, take 36 ms once). A full queue drops the frame and counts it.
//! - No clock is read here: every function that needs the time takes `now_ns` (the
//!   loop's injected clock, see [`crate::platform::clock`]).

use super::builders::{
    PositionTarget, command_long, gimbal_configure_command, gimbal_pitch_yaw_message,
    heartbeat_message, position_target_message, request_message_command,
};
use super::config::{LinkConfig, LinkIds};
use super::counters::{LinkCounters, RxCounters, TxCounters};
use super::error::{LinkError, SendError};
use super::framing::StreamFrames;
use super::px4;
use super::queues::{QueueAllocation, RX_QUEUE_SLOTS, TX_QUEUE_SLOTS};
use super::receive::{receive_datagram, receive_item};
use super::routing::RxEvent;
use super::signing::{Signer, SigningSettings, Verifier};
use super::status_text::{fits_one_status_text, status_text_messages};
use super::transport::Transport;
use super::vehicle_state::VehicleState;
use mavlink::dialects::common::{MavCmd, MavMessage, MavModeFlag, MavSeverity};
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

/// How often the send thread looks for queued frames: the most a setpoint waits before
/// its write (polled, so the control loop never has to wake the thread).
pub const TX_POLL: Duration = Duration::from_micros(200);

/// Pause after an unexpected transport error, so a broken port cannot spin a core.
const RX_ERROR_BACKOFF: Duration = Duration::from_millis(10);

/// Largest UDP datagram the receive thread reads whole (the UDP maximum payload).
const MAX_DATAGRAM: usize = 65_536;

/// Bytes of the serial receive thread's stream buffer ([`StreamFrames`]).
const SERIAL_BUFFER: usize = 2048;

/// Most bytes the serial receive thread reads from the port at once.
const SERIAL_READ: usize = 512;

/// One received message.
struct Received {
    header: MavHeader,
    msg: MavMessage,
}

/// One MAVLink 2 connection to one vehicle: a receive thread filling a lock-free queue,
/// and a send thread emptying another. Closing: drop it (the send thread writes what
/// is queued; both threads stop within 100 ms).
pub struct MavlinkLink {
    config: LinkConfig,
    ids: LinkIds,
    stop: Arc<AtomicBool>,
    rx_thread: Option<JoinHandle<()>>,
    tx_thread: Option<JoinHandle<()>>,
    rx: Arc<RxCounters>,
    tx: Arc<TxCounters>,
    /// The loop-side counts (applied, invalid, unhandled, sent, send errors).
    counts: LinkCounters,
    /// Signs every frame we send (signing on).
    signer: Option<Signer>,
    /// The sequence number of our next frame (we number every frame we write, from 0),
    /// so a setpoint can be matched at the far end.
    next_sequence: u8,
    last_sequence: Option<u8>,
    /// The `id` of the last chunked STATUSTEXT (0 before the first).
    last_text_id: u16,
    // Drop order matters: the queue ends before the allocations they point into.
    consumer: heapless::spsc::Consumer<'static, Received>,
    producer: heapless::spsc::Producer<'static, MAVLinkV2MessageRaw>,
    _rx_queue: QueueAllocation<Received, RX_QUEUE_SLOTS>,
    _tx_queue: QueueAllocation<MAVLinkV2MessageRaw, TX_QUEUE_SLOTS>,
}

impl MavlinkLink {
    /// Validates the config, opens the endpoint (MAVLink 2 only, both ways) and starts
    /// the receive thread.
    pub fn open(config: &LinkConfig) -> Result<Self, LinkError> {
        config.validate()?;
        let signing = config
            .signing_settings()
            .map_err(|source| LinkError::Signing {
                mode: config.signing.as_str(),
                source,
            })?;
        let (signer, verifier) = match signing.as_ref().map(SigningSettings::split) {
            Some((signer, verifier)) => (Some(signer), Some(verifier)),
            None => (None, None),
        };
        let endpoint_error = |source| LinkError::Endpoint {
            endpoint: config.endpoint.clone(),
            source,
        };
        let transport = Transport::open(&config.endpoint).map_err(endpoint_error)?;
        let tx_transport = transport.try_clone().map_err(endpoint_error)?;

        let (rx_queue, producer, consumer) = QueueAllocation::new();
        let (tx_queue, tx_producer, tx_consumer) = QueueAllocation::new();
        let stop = Arc::new(AtomicBool::new(false));
        let rx = Arc::new(RxCounters::default());
        let tx = Arc::new(TxCounters::default());
        let ids = config.ids();
        let tx_thread = {
            let (stop, tx) = (stop.clone(), tx.clone());
            std::thread::Builder::new()
                .name("mavlink-tx".to_string())
                .spawn(move || send_loop(tx_transport, tx_consumer, &stop, &tx))
                .map_err(LinkError::Spawn)?
        };
        let rx_thread = {
            let (stop, rx) = (stop.clone(), rx.clone());
            std::thread::Builder::new()
                .name("mavlink-rx".to_string())
                .spawn(move || {
                    receive_loop(transport, ids, verifier.as_ref(), producer, &stop, &rx)
                })
                .map_err(LinkError::Spawn)
        };
        let rx_thread = match rx_thread {
            Ok(t) => t,
            Err(e) => {
                // Stop the send thread before its queue is freed.
                stop.store(true, Ordering::Release);
                tx_thread.thread().unpark();
                let _ = tx_thread.join();
                return Err(e);
            }
        };
        Ok(Self {
            config: config.clone(),
            ids,
            stop,
            rx_thread: Some(rx_thread),
            tx_thread: Some(tx_thread),
            rx,
            tx,
            counts: LinkCounters::default(),
            signer,
            next_sequence: 0,
            last_sequence: None,
            last_text_id: 0,
            consumer,
            producer: tx_producer,
            _rx_queue: rx_queue,
            _tx_queue: tx_queue,
        })
    }

    /// The configuration the link was opened with.
    pub fn config(&self) -> &LinkConfig {
        &self.config
    }

    /// Our ids and the vehicle's.
    pub fn ids(&self) -> LinkIds {
        self.ids
    }

    /// Sends gimbal commands and setpoints to the manager at `component` from now on.
    /// Its acknowledgements are received when it is the autopilot, the gimbal device or
    /// the configured `gimbal_component`.
    pub fn use_gimbal_manager(&mut self, component: u8) {
        self.ids.gimbal_manager_component = component;
    }

    /// Applies the queued messages to `state`, oldest first, at most
    /// `max_messages_per_poll` of them, without blocking or allocating; messages still
    /// queued at the budget are left for the next poll and counted as
    /// [`LinkCounters::deferred`]. Returns how many messages were applied.
    pub fn poll(&mut self, now_ns: u64, state: &mut VehicleState) -> usize {
        let budget = self.config.max_messages_per_poll;
        let mut drained = 0;
        while drained < budget {
            let Some(received) = self.consumer.dequeue() else {
                return drained;
            };
            drained += 1;
            self.counts
                .count_applied(state.apply(&received.header, &received.msg, now_ns));
        }
        self.counts.deferred += self.consumer.len() as u64;
        drained
    }

    /// A snapshot of every counter.
    pub fn counters(&self) -> LinkCounters {
        let mut counters = self.counts;
        self.rx.snapshot_into(&mut counters);
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        counters.sent = load(&self.tx.sent);
        counters.no_peer = load(&self.tx.no_peer);
        counters.send_errors += counters.no_peer + load(&self.tx.write_errors);
        counters
    }

    /// Puts the send thread under SCHED_FIFO at `priority` (give it the control loop's:
    /// it writes the loop's setpoints). Returns whether it runs real-time.
    pub fn set_send_priority(&self, priority: u8) -> bool {
        use std::os::unix::thread::JoinHandleExt;
        self.tx_thread.as_ref().is_some_and(|t| {
            crate::platform::clock::set_thread_realtime_priority(t.as_pthread_t(), priority)
        })
    }

    /// The MAVLink sequence number of the last frame handed to the send thread (None
    /// before the first), to match a setpoint with its receipt at the vehicle.
    pub fn last_sequence(&self) -> Option<u8> {
        self.last_sequence
    }

    /// Our HEARTBEAT (`MAV_TYPE_ONBOARD_CONTROLLER`, `MAV_AUTOPILOT_INVALID`, active).
    /// Send it at 1 Hz.
    pub fn send_heartbeat(&mut self) -> Result<(), SendError> {
        self.send(&heartbeat_message())
    }

    /// Tells a ground station `text` at `severity` (STATUSTEXT, broadcast): one message
    /// if it fits the 50-byte field, or else its chunks under a fresh non-zero `id`
    /// ([`status_text_messages`]). Never blocks or allocates; stops at the first chunk
    /// the send queue does not take.
    pub fn send_status_text(&mut self, severity: MavSeverity, text: &str) -> Result<(), SendError> {
        let id = if fits_one_status_text(text) {
            0
        } else {
            self.last_text_id = self.last_text_id.checked_add(1).unwrap_or(1);
            self.last_text_id
        };
        for msg in status_text_messages(severity, text, id) {
            self.send(&msg)?;
        }
        Ok(())
    }

    /// Asks `component` of the vehicle for one `message_id` (MAV_CMD_REQUEST_MESSAGE).
    /// The answer arrives as that message, after a COMMAND_ACK.
    pub fn request_message(&mut self, component: u8, message_id: u32) -> Result<(), SendError> {
        let msg = request_message_command(&self.ids, component, message_id);
        self.send(&msg)
    }

    /// Takes primary control of the gimbal (MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE to the
    /// gimbal manager, primary = our system and component, secondary unchanged, all
    /// devices). The GIMBAL_MANAGER_STATUS that follows shows whether it worked.
    pub fn take_gimbal_control(&mut self) -> Result<(), SendError> {
        let (sys, comp) = (
            f32::from(self.ids.own_system),
            f32::from(self.ids.own_component),
        );
        let msg = gimbal_configure_command(&self.ids, sys, comp);
        self.send(&msg)
    }

    /// Releases primary control of the gimbal if we have it (DO_GIMBAL_MANAGER_CONFIGURE
    /// with -3, "remove control if currently in control"; secondary unchanged).
    pub fn release_gimbal_control(&mut self) -> Result<(), SendError> {
        let msg = gimbal_configure_command(&self.ids, -3.0, -3.0);
        self.send(&msg)
    }

    /// Streams one gimbal angle setpoint (GIMBAL_MANAGER_SET_PITCHYAW to the manager,
    /// all devices): angles set, rates NaN (not controlled). Flags: roll and pitch
    /// locked to the horizon, yaw in the vehicle frame (relative to the rig base or the
    /// drone's heading). Limits are the caller's to enforce; non-finite angles are
    /// refused here.
    pub fn send_gimbal_pitch_yaw(&mut self, pitch_rad: f64, yaw_rad: f64) -> Result<(), SendError> {
        let msg = gimbal_pitch_yaw_message(&self.ids, pitch_rad, yaw_rad);
        match msg {
            Ok(msg) => self.send(&msg),
            Err(e) => self.count_error(e),
        }
    }

    /// Streams one offboard setpoint (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED)
    /// with position (m), velocity and acceleration feed-forward (m/s, m/s²) and yaw (rad)
    /// controlled and yaw rate ignored
    /// ([`POSITION_TARGET_TYPE_MASK`](super::POSITION_TARGET_TYPE_MASK)), its field NaN
    /// ("not controlled"). `now_ns` fills `time_boot_ms`. Non-finite values are refused.
    /// PX4 needs this stream at more than 2 Hz (DESIGN: 10 Hz or more) to enter and stay
    /// in offboard.
    pub fn send_position_target(
        &mut self,
        now_ns: u64,
        target: &PositionTarget,
    ) -> Result<(), SendError> {
        let msg = position_target_message(&self.ids, now_ns, target);
        match msg {
            Ok(msg) => self.send(&msg),
            Err(e) => self.count_error(e),
        }
    }

    /// Asks the autopilot to switch to PX4 OFFBOARD (MAV_CMD_DO_SET_MODE, custom main
    /// mode 6). Call only when the controller's config allows mode switches, and only
    /// after the setpoint stream has run for more than 1 s (PX4 refuses otherwise).
    pub fn set_offboard_mode(&mut self) -> Result<(), SendError> {
        let msg = command_long(
            &self.ids,
            self.ids.autopilot_component,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
                f32::from(px4::MAIN_MODE_OFFBOARD),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
        self.send(&msg)
    }

    /// Asks the autopilot to arm (MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1, no force).
    /// Call only when the controller's config allows arming.
    pub fn arm(&mut self) -> Result<(), SendError> {
        let msg = command_long(
            &self.ids,
            self.ids.autopilot_component,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        self.send(&msg)
    }

    /// Encodes on the stack (signed when signing is on), numbers the frame and hands
    /// it to the send thread, which writes it as one datagram or serial frame. Never
    /// blocks or allocates; a full send queue drops the frame
    /// ([`SendError::QueueFull`]).
    fn send(&mut self, msg: &MavMessage) -> Result<(), SendError> {
        let header = MavHeader {
            system_id: u32::from(self.ids.own_system),
            component_id: self.ids.own_component,
            sequence: self.next_sequence,
        };
        let mut frame = MAVLinkV2MessageRaw::new();
        match &self.signer {
            Some(signer) => signer.sign(&mut frame, header, msg),
            None => frame.serialize_message(header, msg),
        }
        if self.producer.enqueue(frame).is_err() {
            self.counts.send_queue_full += 1;
            return self.count_error(SendError::QueueFull);
        }
        self.last_sequence = Some(self.next_sequence);
        self.next_sequence = self.next_sequence.wrapping_add(1);
        Ok(())
    }

    fn count_error(&mut self, error: SendError) -> Result<(), SendError> {
        self.counts.send_errors += 1;
        Err(error)
    }
}

impl Drop for MavlinkLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(thread) = self.tx_thread.take() {
            // It writes what is queued (a release of gimbal control, say), then stops.
            let _ = thread.join();
        }
        if let Some(thread) = self.rx_thread.take() {
            // A panic in the receive thread has already been reported by the panic
            // hook; all that matters here is that the thread (and its producer) is gone.
            let _ = thread.join();
        }
    }
}

/// The receive thread: read, route, queue, count; return when `stop` is set (a read waits
/// at most [`RX_WAKE`](super::transport::RX_WAKE)). UDP reads whole datagrams from the
/// link's own socket and frames each on its own ([`receive_datagram`]); a `udpin` link
/// learns its peer from a datagram only when it held a message accepted from the vehicle.
/// Serial reads what the port has (up to [`SERIAL_READ`] bytes) from the link's own port
/// and feeds it to one [`StreamFrames`] for the life of the link, so a frame split across
/// reads is put together. Both route every item with [`receive_item`]: every broken frame
/// is counted by reason, and the signature checks count what they reject. The buffers are
/// allocated once, before the first read.
fn receive_loop(
    transport: Transport,
    ids: LinkIds,
    verifier: Option<&Verifier>,
    mut producer: heapless::spsc::Producer<'static, Received>,
    stop: &AtomicBool,
    counters: &RxCounters,
) {
    let mut enqueue = |header, msg| match producer.enqueue(Received { header, msg }) {
        Ok(()) => RxCounters::bump(&counters.accepted),
        Err(_) => RxCounters::bump(&counters.queue_overflow),
    };
    let idle = |e: &io::Error| {
        matches!(
            e.kind(),
            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
        )
    };
    let io_error = || {
        counters.record(&RxEvent::IoError);
        std::thread::sleep(RX_ERROR_BACKOFF);
    };
    match transport {
        Transport::Udp(udp) => {
            let mut datagram = vec![0u8; MAX_DATAGRAM];
            let mut learned = None;
            while !stop.load(Ordering::Relaxed) {
                match udp.socket.recv_from(&mut datagram) {
                    Ok((n, from)) => {
                        let accepted = receive_datagram(
                            &ids,
                            verifier,
                            &datagram[..n],
                            counters,
                            &mut enqueue,
                        );
                        if accepted && udp.learns_peer && learned != Some(from) {
                            learned = Some(from);
                            *udp.peer.lock().unwrap_or_else(PoisonError::into_inner) = learned;
                        }
                    }
                    Err(e) if idle(&e) => {}
                    Err(_) => io_error(),
                }
            }
        }
        Transport::Serial(mut port) => {
            let mut stream = StreamFrames::<SERIAL_BUFFER>::new();
            let mut chunk = [0u8; SERIAL_READ];
            while !stop.load(Ordering::Relaxed) {
                match port.read(&mut chunk) {
                    // The far end hung up (a closed pseudo-terminal, say).
                    Ok(0) => io_error(),
                    Ok(n) => stream.feed(&chunk[..n], |item| {
                        receive_item(&ids, verifier, item, counters, &mut enqueue);
                    }),
                    Err(e) if idle(&e) => {}
                    Err(_) => io_error(),
                }
            }
        }
    }
}

/// The send thread: writes every queued frame (one datagram, or the frame's bytes to
/// the serial port), then sleeps for [`TX_POLL`]; returns once `stop` is set and the
/// queue is empty.
fn send_loop(
    mut transport: Transport,
    mut consumer: heapless::spsc::Consumer<'static, MAVLinkV2MessageRaw>,
    stop: &AtomicBool,
    counters: &TxCounters,
) {
    loop {
        let stopping = stop.load(Ordering::Acquire);
        while let Some(frame) = consumer.dequeue() {
            let written = match &mut transport {
                Transport::Udp(udp) => udp.send(frame.raw_bytes()),
                Transport::Serial(port) => port.write_all(frame.raw_bytes()).map(|()| true),
            };
            let counter = match written {
                // A `udpin` endpoint with no peer yet wrote nothing.
                Ok(false) => &counters.no_peer,
                Ok(true) => &counters.sent,
                Err(_) => &counters.write_errors,
            };
            counter.fetch_add(1, Ordering::Relaxed);
        }
        if stopping {
            return;
        }
        std::thread::sleep(TX_POLL);
    }
}

#[cfg(test)]
mod tests;
