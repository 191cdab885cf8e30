//! Proof of the loop rule "no heap allocation inside a cycle after start-up": the real
//! control loop over real iceoryx2 shared memory (observations in, fused estimates and
//! timings out), with agent steps on the decision worker thread as in the product, runs
//! 10,000 cycles after warm-up under a counting global allocator that counts every
//! allocation, reallocation and free made by the loop's thread and by the decision
//! worker's (from its first decision in the window on, hand-over included). The virtual
//! camera publishing the frames runs on another thread and notifies each frame, and the
//! worker rings its doorbell: the loop waits on both as in the product, so frames and
//! decisions are also served by wakes between the deadlines. One run also loses the
//! vehicle twice in the window and sends the failsafe STATUSTEXTs on a real MAVLink
//! link.

use active_pose::algo::agent::config::Viewpoint;
use active_pose::algo::agent::network::{PolicyNet, Precision};
use active_pose::algo::agent::{Acting, AgentConfig, Mode, PoseDrlAgent};
use active_pose::algo::motion::{AxisLimits, OrbitLimits, OrbitPlanner};
use active_pose::algo::policy::{Decision, EvidenceNeed, Policy, RandomPolicy, ViewState};
use active_pose::algo::rig::{Rig, ViewAngles};
use active_pose::io::loop_io::{IceoryxObservations, OutputThread};
use active_pose::io::loop_wake::EventWake;
use active_pose::io::mavlink::{LinkConfig, MavlinkLink, failsafe_text};
use active_pose::io::transport::{Transport, topic};
use active_pose::msg::{FusedEstimate, Observation};
use active_pose::platform::clock::{Clock, LoopNs, ManualClock};
use active_pose::platform::doorbell::Doorbell;
use active_pose::rt::control_loop::{
    ControlLoop, FailsafeNotice, LoopConfig, LoopIo, LoopWake, OrbitSetpoint, Telemetry, VehicleIo,
    Woken,
};
use active_pose::rt::decisions::DecisionWorker;
use active_pose::sim::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
use active_pose::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

struct Counting;
static EVENTS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
fn note() {
    if COUNTING.with(|c| c.get()) {
        EVENTS.fetch_add(1, Ordering::SeqCst);
    }
}
// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        note();
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(l) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

/// The camera pose shared with the publisher thread (atomics: no lock in the cycle).
#[derive(Default)]
struct SharedPose {
    azimuth: AtomicU64,
    elevation: AtomicU64,
}

/// The vehicle at the setpoint; with a MAVLink link, it is lost for two stretches of
/// polls (`LOST`) and each failsafe notice goes out on the link as a STATUSTEXT.
struct Vehicle(
    Arc<SharedPose>,
    ViewAngles,
    [f64; 2],
    Option<(MavlinkLink, u64)>,
);

/// The polls in which a vehicle with a link is lost (inside the counted window).
const LOST: [std::ops::Range<u64>; 2] = [5_000..5_200, 9_000..9_050];

impl VehicleIo for Vehicle {
    fn poll(&mut self, _now: LoopNs) -> Telemetry {
        let alive = match &mut self.3 {
            Some((_, polls)) => {
                *polls += 1;
                !LOST.iter().any(|r| r.contains(polls))
            }
            None => true,
        };
        Telemetry {
            angles: Some(self.1),
            rates: self.2,
            alive,
            following: true,
        }
    }
    fn failsafe(&mut self, _now: LoopNs, notice: FailsafeNotice) {
        if let Some((link, _)) = &mut self.3 {
            let (severity, text) = failsafe_text(notice);
            link.send_status_text(severity, text).unwrap();
        }
    }
    fn send(&mut self, _now: LoopNs, sp: &OrbitSetpoint) -> bool {
        self.1 = sp.angles;
        self.2 = sp.rates;
        self.0
            .azimuth
            .store(sp.angles.azimuth.to_bits(), Ordering::SeqCst);
        self.0
            .elevation
            .store(sp.angles.elevation.to_bits(), Ordering::SeqCst);
        true
    }
}

/// A manual clock whose between-cycle sleep waits until the camera thread has published
/// every frame due by the deadline, so the run is deterministic and as fast as the CPU.
struct Lockstep {
    clock: Arc<ManualClock>,
    published_until: Arc<AtomicU64>,
}

impl Clock for Lockstep {
    fn now(&self) -> LoopNs {
        self.clock.now()
    }
    fn sleep_until(&self, deadline: LoopNs) {
        self.clock.sleep_until(deadline);
        let t0 = Instant::now();
        while self.published_until.load(Ordering::SeqCst) < deadline.get() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "camera thread stalled"
            );
            std::thread::yield_now();
        }
    }
}

/// The product's wait ([`EventWake`]) in lockstep with the camera: each period, the
/// clock first moves to just before the deadline (the camera publishes and notifies
/// what is due by then), the events that came are served by wakes, then the clock
/// jumps to the deadline.
struct LockstepWake {
    events: EventWake,
    primed: bool,
}

impl LoopWake for LockstepWake {
    fn wait(&mut self, clock: &dyn Clock, deadline: LoopNs) -> Woken {
        if !std::mem::replace(&mut self.primed, true) {
            clock.sleep_until(LoopNs::new(deadline.get().saturating_sub(1)));
        }
        // Due now: only the events that already came end it early.
        if self.events.wait(clock, clock.now()) == Woken::Event {
            return Woken::Event;
        }
        self.primed = false;
        clock.sleep_until(deadline);
        Woken::Deadline
    }
}

/// Turns counting on in the decision worker's thread once the window is open (the
/// worker is the library's thread: the test can only reach it through the policy).
struct CountedOnWorker<P> {
    inner: P,
    window: Arc<AtomicBool>,
}

impl<P: Policy> Policy for CountedOnWorker<P> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn needs(&self) -> EvidenceNeed {
        self.inner.needs()
    }
    fn start_active_view(&mut self, rig: &Rig, first: usize) {
        COUNTING.with(|c| c.set(self.window.load(Ordering::SeqCst)));
        self.inner.start_active_view(rig, first);
    }
    fn decide(&mut self, state: &ViewState) -> Decision {
        COUNTING.with(|c| c.set(self.window.load(Ordering::SeqCst)));
        self.inner.decide(state)
    }
    fn keep_warm(&mut self) {
        COUNTING.with(|c| c.set(self.window.load(Ordering::SeqCst)));
        self.inner.keep_warm();
    }
}

#[test]
fn ten_thousand_cycles_with_baseline_steps_allocate_nothing() {
    count_allocations(RandomPolicy::new(4, 9), "random", None);
}

#[test]
fn failsafe_status_texts_sent_on_a_mavlink_link_in_the_cycle_allocate_nothing() {
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let config = LinkConfig {
        endpoint: format!("udpout:{}", gcs.local_addr().unwrap()),
        ..LinkConfig::default()
    };
    let link = MavlinkLink::open(&config).unwrap();
    count_allocations(RandomPolicy::new(4, 9), "texts", Some(link));
    // Lost and back, twice: four STATUSTEXTs reached the ground station.
    let mut buf = [0u8; 300];
    for k in 0..4 {
        let (n, _) = gcs.recv_from(&mut buf).unwrap();
        let (_, msg) = mavlink::MavlinkReader::new(&buf[..n])
            .read_message::<mavlink::dialects::common::MavMessage>(mavlink::MavlinkVersion::V2)
            .unwrap();
        assert!(
            matches!(msg, mavlink::dialects::common::MavMessage::STATUSTEXT(_)),
            "frame {k}: {msg:?}"
        );
    }
}

/// A Pose-DRL agent with seeded random (Xavier) weights, its dense weights stored at
/// `precision`: the same code path as a trained one.
fn pose_drl(mode: Mode, rig: &Rig, precision: Precision) -> PoseDrlAgent {
    pose_drl_of(AgentConfig::paper(mode), rig, precision)
}

fn pose_drl_of(cfg: AgentConfig, rig: &Rig, precision: Precision) -> PoseDrlAgent {
    let mut net = PolicyNet::xavier(PoseDrlAgent::net_shape(&cfg, 128), 5);
    net.set_precision(precision).unwrap();
    PoseDrlAgent::new(cfg, net, rig, Acting::Greedy, 1).unwrap()
}

#[test]
fn ten_thousand_cycles_with_single_target_pose_drl_steps_allocate_nothing() {
    count_allocations(
        pose_drl(Mode::Single, &Rig::panoptic_hd(), Precision::F32),
        "drl-s",
        None,
    );
}

#[test]
fn ten_thousand_cycles_with_f16_single_target_pose_drl_steps_allocate_nothing() {
    count_allocations(
        pose_drl(Mode::Single, &Rig::panoptic_hd(), Precision::F16),
        "drl-s-f16",
        None,
    );
}

#[test]
fn ten_thousand_cycles_with_multi_target_pose_drl_steps_allocate_nothing() {
    count_allocations(
        pose_drl(Mode::Multi, &Rig::panoptic_hd(), Precision::F32),
        "drl-m",
        None,
    );
}

#[test]
fn ten_thousand_cycles_with_view_canvas_pose_drl_steps_allocate_nothing() {
    for mode in [Mode::Single, Mode::Multi] {
        let mut cfg = AgentConfig::paper(mode);
        cfg.view_canvases = true;
        count_allocations(
            pose_drl_of(cfg, &Rig::panoptic_hd(), Precision::F32),
            &format!("drl-canvases-{}", mode.letter()),
            None,
        );
    }
}

#[test]
fn ten_thousand_cycles_with_candidate_scoring_pose_drl_steps_allocate_nothing() {
    for mode in [Mode::Single, Mode::Multi] {
        let mut cfg = AgentConfig::paper(mode);
        cfg.viewpoint = Viewpoint::Candidates;
        count_allocations(
            pose_drl_of(cfg, &Rig::panoptic_hd(), Precision::F32),
            &format!("drl-candidates-{}", mode.letter()),
            None,
        );
    }
}

/// Runs 2,000 warm-up cycles, then counts the loop thread's allocations and frees over
/// 10,000 cycles with real iceoryx2 observations from a virtual camera thread (and the
/// vehicle lost and back twice, reported on `link`, if given).
fn count_allocations(policy: impl Policy + 'static, tag: &str, link: Option<MavlinkLink>) {
    // One at a time: the event counter is global, and a finished test's worker thread
    // frees its policy as it exits.
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let prefix = format!("ap-alloc-{tag}-{}", std::process::id());
    let rig = Rig::panoptic_hd();
    let start = rig.angles(0);
    let clock = Arc::new(ManualClock::new(LoopNs::new(1_000_000_000)));
    let published_until = Arc::new(AtomicU64::new(0));
    let pose = Arc::new(SharedPose::default());
    pose.azimuth
        .store(start.azimuth.to_bits(), Ordering::SeqCst);
    pose.elevation
        .store(start.elevation.to_bits(), Ordering::SeqCst);
    let done = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));

    let camera = {
        let (prefix, rig, clock, published_until, pose, done, ready) = (
            prefix.clone(),
            rig.clone(),
            clock.clone(),
            published_until.clone(),
            pose.clone(),
            done.clone(),
            ready.clone(),
        );
        std::thread::spawn(move || {
            let transport = Transport::new(&prefix, "camera").unwrap();
            let publisher = transport
                .publisher::<Observation>(topic::OBSERVATION)
                .unwrap();
            let notifier = transport.notifier(topic::OBSERVATION).unwrap();
            let fused = transport
                .subscriber::<FusedEstimate>(topic::FUSED_ESTIMATE)
                .unwrap();
            let scene = Scene::generate(SceneKind::Ultimatum, Split::Test, 2, &rig);
            let est = Estimator::new(&scene, EstimatorParams::default());
            let mut vc = VirtualCamera::new(rig, scene, est, &CameraConfig::default());
            ready.store(true, Ordering::SeqCst);
            let mut next_frame = 0u64;
            while !done.load(Ordering::SeqCst) {
                let now = clock.now().get();
                while let Ok(Some(_)) = fused.receive() {
                    vc.advance();
                }
                if now >= next_frame {
                    let a = ViewAngles {
                        azimuth: f64::from_bits(pose.azimuth.load(Ordering::SeqCst)),
                        elevation: f64::from_bits(pose.elevation.load(Ordering::SeqCst)),
                    };
                    let mut sample = publisher.loan_uninit().unwrap();
                    let obs = Observation::init_in_place(sample.payload_mut());
                    vc.render(&CameraPose::Orbit(a), now, obs);
                    // SAFETY: init_in_place initialised every byte of the payload.
                    unsafe { sample.assume_init() }.send().unwrap();
                    notifier.notify().unwrap();
                    next_frame = now + 33_333_333;
                }
                published_until.store(now, Ordering::SeqCst);
                std::thread::yield_now();
            }
        })
    };
    while !ready.load(Ordering::SeqCst) {
        std::thread::yield_now();
    }

    let transport = Transport::new(&prefix, "controller").unwrap();
    let (output_thread, queued) = OutputThread::start(&prefix).unwrap();
    let io = LoopIo {
        vehicle: Vehicle(pose.clone(), start, [0.0; 2], link.map(|l| (l, 0))),
        observations: IceoryxObservations::new(&transport).unwrap(),
        outputs: queued,
    };
    let axis = AxisLimits {
        max_velocity: 1.5,
        max_acceleration: 3.0,
        max_jerk: 20.0,
    };
    let (lo, hi) = rig.elevation_range();
    let limits = OrbitLimits {
        azimuth: axis,
        elevation: axis,
        elevation_min: lo - 0.05,
        elevation_max: hi + 0.05,
    };
    let planner = OrbitPlanner::new(limits, start).unwrap();
    let window = Arc::new(AtomicBool::new(false));
    let counted = CountedOnWorker {
        inner: policy,
        window: window.clone(),
    };
    // Kept warm as in the product: the warm-ups before decisions are counted too.
    let decided = Arc::new(Doorbell::new().unwrap());
    let decisions = DecisionWorker::spawn(
        Box::new(counted),
        rig.clone(),
        0,
        Some(Duration::from_millis(2)),
        Some(decided.clone()),
    )
    .unwrap();
    let mut wake = LockstepWake {
        events: EventWake::new(&transport, decided).unwrap(),
        primed: false,
    };
    let mut lp = ControlLoop::new(LoopConfig::default(), rig, io, decisions, planner, start, 0);
    let lockstep = Lockstep {
        clock,
        published_until,
    };

    lp.run_woken(&lockstep, &mut wake, |c| c.cycles >= 2_000);
    let before = *lp.counters();
    EVENTS.store(0, Ordering::SeqCst);
    window.store(true, Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    lp.run_woken(&lockstep, &mut wake, |c| c.cycles >= 12_000);
    COUNTING.with(|c| c.set(false));
    window.store(false, Ordering::SeqCst);
    let events = EVENTS.load(Ordering::SeqCst);
    let after = *lp.counters();
    done.store(true, Ordering::SeqCst);
    camera.join().unwrap();
    assert_eq!(output_thread.stop(), 0, "publish errors");

    assert!(
        after.views - before.views >= 20,
        "too few agent steps in the counted window: {after:?}"
    );
    assert!(after.active_views > before.active_views);
    assert!(
        after.event_wakes - before.event_wakes >= 100,
        "too few wakes between the deadlines: {after:?}"
    );
    assert_eq!(wake.events.errors(), 0, "listener errors");
    assert_eq!(after.invalid_observations, 0);
    assert_eq!(
        events, 0,
        "the loop and decision threads allocated or freed {events} times in 10,000 cycles"
    );
}
