//! The fixed-period control loop (DESIGN.md, "The control loop"): the application layer
//! that wires vehicle I/O, observations, the policy and the trajectory.
//!
//! Each cycle, in order and with bounded work: read telemetry; take the newest
//! observation; if a view is due (a frame captured after the camera settled at the
//! target), match -> fuse -> hand the state to the policy ([`Decisions`]: in the cycle
//! or on a worker thread, whose decision a later cycle takes; the camera holds at the
//! settled viewpoint meanwhile); advance the jerk-limited trajectory and send
//! the setpoint; record stage timings. Deadlines are absolute (`start + k * period`); a
//! late cycle never tries to catch up: missed deadlines are skipped and counted, and the
//! next cycle holds the current target instead of deciding. No allocation after
//! [`ControlLoop::new`].

use crate::algo::fusion::fuse;
use crate::algo::matching::{COST_THRESHOLD, assign, cost};
use crate::algo::motion::StepStatus;
use crate::algo::policy::{
    Decision, EvidenceNeed, POSE_HISTORY, PoseEvidence, ViewEvidence, ViewState,
};
use crate::algo::rig::{Rig, ViewAngles};
use crate::algo::skeleton::{JOINTS, MAX_PEOPLE, Pose};
use crate::msg::FEATURE_DIM;
use crate::msg::{FusedEstimate, MAX_VIEWS, Observation, STAGES, StageTimings};
use crate::platform::clock::Clock;
use crate::rt::decisions::Decisions;
use nalgebra::Vector3;

/// Loop settings (from the `[loop]` table of the controller config).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Cycle rate, Hz (1..=1000).
    pub rate_hz: f64,
    /// Budget of each stage, us, in `messages::STAGE_NAMES` order.
    pub stage_budget_us: [u32; STAGES],
    /// Budget of a whole cycle's work, us.
    pub cycle_budget_us: u32,
    /// Budget of one policy decision's compute, us (the wait for it: this plus a period).
    pub policy_budget_us: u32,
    /// Budget from a frame's capture to the cycle's setpoint read by the vehicle, us.
    pub end_to_end_budget_us: u32,
    /// The camera counts as settled within this angle of the target, rad.
    pub settle_angle_rad: f64,
    /// ... and with both axis rates below this, rad/s.
    pub settle_rate_rad_s: f64,
    /// No fresh observation for this long -> hold position and report, s.
    pub observation_timeout_s: f64,
    /// Most views per active-view (Pose-DRL: 8 single-target, 10 multi-target).
    pub max_views: usize,
    /// Fly to the rig camera nearest to the policy's chosen viewpoint (Pose-DRL's
    /// action, and the only view a Panoptic replay has) rather than to the point itself.
    pub snap_to_cameras: bool,
    /// SCHED_FIFO priority of the loop thread, 1..=99, or 0 for the normal scheduler. A
    /// refusal (no CAP_SYS_NICE / rtprio limit) is reported, not fatal.
    pub realtime_priority: u8,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            stage_budget_us: [200, 300, 1000, 200, 200, 100],
            cycle_budget_us: 2000,
            policy_budget_us: 5000,
            end_to_end_budget_us: 20_000,
            settle_angle_rad: 0.01,
            settle_rate_rad_s: 0.02,
            observation_timeout_s: 1.0,
            max_views: 10,
            snap_to_cameras: true,
            realtime_priority: 40,
        }
    }
}

/// A loop setting out of range.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("[loop] {field} = {value}: expected {expected}")]
pub struct LoopConfigError {
    /// Key name.
    pub field: &'static str,
    /// Value found.
    pub value: f64,
    /// Allowed range.
    pub expected: &'static str,
}

impl LoopConfig {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), LoopConfigError> {
        let err = |field, value: f64, expected| {
            Err(LoopConfigError {
                field,
                value,
                expected,
            })
        };
        if !(1.0..=1000.0).contains(&self.rate_hz) {
            return err("rate_hz", self.rate_hz, "1..=1000");
        }
        if !(self.settle_angle_rad > 0.0 && self.settle_angle_rad < 0.5) {
            return err("settle_angle_rad", self.settle_angle_rad, "(0, 0.5)");
        }
        if !(self.settle_rate_rad_s > 0.0 && self.settle_rate_rad_s < 5.0) {
            return err("settle_rate_rad_s", self.settle_rate_rad_s, "(0, 5)");
        }
        if !(self.observation_timeout_s > 0.0 && self.observation_timeout_s <= 60.0) {
            return err(
                "observation_timeout_s",
                self.observation_timeout_s,
                "(0, 60]",
            );
        }
        if self.realtime_priority > 99 {
            return err(
                "realtime_priority",
                f64::from(self.realtime_priority),
                "0 (off) or 1..=99",
            );
        }
        if !(1..=MAX_VIEWS).contains(&self.max_views) {
            return err("max_views", self.max_views as f64, "1..=16");
        }
        let period_us = 1e6 / self.rate_hz;
        if f64::from(self.cycle_budget_us) > period_us || self.cycle_budget_us == 0 {
            return err(
                "cycle_budget_us",
                f64::from(self.cycle_budget_us),
                "1..=the period",
            );
        }
        const STAGE_FIELDS: [&str; STAGES] = [
            "stage_budget_us[0] (telemetry)",
            "stage_budget_us[1] (observation)",
            "stage_budget_us[2] (decision)",
            "stage_budget_us[3] (trajectory)",
            "stage_budget_us[4] (setpoint)",
            "stage_budget_us[5] (publish)",
        ];
        for (field, &v) in STAGE_FIELDS.into_iter().zip(&self.stage_budget_us) {
            if v == 0 || v > self.cycle_budget_us {
                return err(field, f64::from(v), "1..=cycle_budget_us");
            }
        }
        if self.observation_timeout_s * self.rate_hz < 2.0 {
            return err(
                "observation_timeout_s",
                self.observation_timeout_s,
                "at least two cycle periods (2 / rate_hz), or every cycle holds",
            );
        }
        for (field, v) in [
            ("policy_budget_us", self.policy_budget_us),
            ("end_to_end_budget_us", self.end_to_end_budget_us),
        ] {
            if !(1..=10_000_000).contains(&v) {
                return err(field, f64::from(v), "1..=10000000");
            }
        }
        Ok(())
    }
}

/// What the vehicle reports, as the loop needs it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Current camera viewpoint about the rig centre, if known.
    pub angles: Option<ViewAngles>,
    /// Current (azimuth, elevation) rates, rad/s.
    pub rates: [f64; 2],
    /// Whether setpoints may be streamed: the vehicle's heartbeat is fresh (within
    /// T_hb) and it takes them (the gimbal: we hold control; the drone: armed).
    pub alive: bool,
    /// Whether the vehicle flies the setpoints streamed (the gimbal: as `alive`; the
    /// drone: in offboard mode). While it does not, the trajectory restarts at rest from
    /// the vehicle's position every cycle and no view is taken, so the stream picks up
    /// from where the vehicle is, without a jump, when it follows again.
    pub following: bool,
}

/// The setpoint the loop commands: a viewpoint and its rates (from the trajectory).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitSetpoint {
    /// Viewpoint angles, rad.
    pub angles: ViewAngles,
    /// (azimuth, elevation) rates, rad/s.
    pub rates: [f64; 2],
}

/// The vehicle side: MAVLink in the product, an in-process model in tests.
pub trait VehicleIo {
    /// Reads telemetry without blocking.
    fn poll(&mut self, now_ns: u64) -> Telemetry;
    /// Sends a setpoint without blocking; the implementation enforces limits and the
    /// geofence and returns false (sending nothing) for a setpoint it must refuse.
    fn send(&mut self, now_ns: u64, sp: &OrbitSetpoint) -> bool;
    /// The MAVLink sequence number of the last frame sent (to match a setpoint with its
    /// receipt at the vehicle), if the transport numbers frames.
    fn sent_sequence(&self) -> Option<u8> {
        None
    }
}

/// The observation side: iceoryx2 in the product.
pub trait ObservationIo {
    /// Takes in everything pending and keeps only the newest; true if a new one
    /// arrived since the last call. Never blocks.
    fn receive(&mut self) -> bool;
    /// The newest observation received so far, read in place.
    fn current(&self) -> Option<&Observation>;
    /// Observations received but replaced by a newer one inside [`Self::receive`]
    /// (never shown to the loop), since the start. The loop does not count them as
    /// lost frames. Default: none.
    fn superseded(&self) -> u64 {
        0
    }
    /// Whether [`Self::lend_current`] keeps an observation in place: its memory neither
    /// reused nor moved while newer ones arrive, so the decision worker can read its
    /// feature map there. A source that reuses one buffer does not; the loop then
    /// copies the map a decision reads. Default: false.
    const LENDS: bool = false;
    /// Keeps the current observation as it is (see [`Self::LENDS`]) until
    /// [`Self::release_lent`]; [`Self::current`] is then `None` until the next one
    /// arrives. At most one is lent at a time. Default: nothing.
    fn lend_current(&mut self) {}
    /// Ends the lending of [`Self::lend_current`]. Default: nothing.
    fn release_lent(&mut self) {}
}

/// The output side: iceoryx2 publishers in the product.
pub trait OutputIo {
    /// A finished active-view.
    fn fused(&mut self, estimate: &FusedEstimate);
    /// One cycle's timings.
    fn timings(&mut self, timings: &StageTimings);
}

/// The jerk-limited trajectory toward the target viewpoint.
pub trait Trajectory {
    /// Starts at rest at `at`.
    fn reset(&mut self, at: ViewAngles);
    /// Advances by `dt_s` toward `target` and returns the new setpoint with the planner's
    /// status; on [`StepStatus::Error`] the setpoint holds where the trajectory is, at rest.
    fn step(&mut self, target: ViewAngles, dt_s: f64) -> (OrbitSetpoint, StepStatus);
}

/// A slow cycle (a missed deadline, or a cycle over its budget) that neither a late
/// start nor its CPU time explains, waiting for the host's evidence: the steal count of
/// its CPU ([`crate::platform::steal`]) and that CPU's stall witness ([`crate::platform::stall_witness`]).
#[derive(Clone, Copy, Debug)]
struct PendingSlow {
    cpu: usize,
    /// Steal ticks of `cpu` when the cycle woke (misses only: the 10 ms tick is too
    /// coarse for an overrun of the 2 ms budget).
    ticks: Option<u64>,
    /// Deadlines missed (1 for an overrun).
    count: u64,
    /// The (last) slow cycle's number.
    cycle: u64,
    /// The slow window (monotonic ns).
    from_ns: u64,
    to_ns: u64,
    /// How much of the window a VM stall must cover for the rest to have fitted (in
    /// the period for a miss, in the budget for an overrun), ns.
    excess_ns: u64,
    /// An overrun already put down to a host stall by its CPU time: it waits only for
    /// the witness's figure in its record.
    host_stall: bool,
}

/// Overruns waiting for the host's evidence at once, each on its own window.
const PENDING_OVERRUNS: usize = 4;

/// What the host's evidence makes of a [`PendingSlow`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SlowCause {
    /// The steal count of its CPU moved.
    Steal,
    /// Its CPU's witness was not run over the excess: the CPU did not run the guest.
    VmStall,
    /// Nothing from the host explains it: the loop's own.
    Own,
}

/// How long after a miss a steal sample must be taken to clear the host: the kernel
/// folds steal into `/proc/stat` at its next tick on that CPU (10 ms at HZ = 100).
const STEAL_SETTLE_NS: u64 = 12_000_000;

/// Cycle overruns an [`OverrunLog`] keeps.
pub const OVERRUN_LOG: usize = 8;

/// What a cycle overrun was put down to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OverrunCause {
    /// Waiting for its CPU's stall witness.
    #[default]
    Pending,
    /// Its thread CPU time fit in the budget: the host preempted or stalled it.
    HostStall,
    /// Its CPU's stall witness was not run over the excess either.
    VmStall,
    /// Nothing from the host explains it: the loop's own work.
    Own,
}

/// One cycle overrun, as measured in the cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct OverrunRecord {
    /// The cycle's number (0-based).
    pub cycle: u64,
    /// The CPU it ran on.
    pub cpu: u32,
    /// Its wall time, ns.
    pub wall_ns: u64,
    /// Its thread CPU time, ns.
    pub cpu_ns: u64,
    /// Wall time per stage, ns, in `messages::STAGE_NAMES` order.
    pub stage_ns: [u32; STAGES],
    /// Page faults taken in it.
    pub page_faults: u32,
    /// Times the thread blocked in it (voluntary context switches).
    pub voluntary_switches: u32,
    /// Times the thread was preempted in it (involuntary context switches).
    pub involuntary_switches: u32,
    /// What it was put down to.
    pub cause: OverrunCause,
    /// How long within it its CPU's stall witness was not run although due, ns, all
    /// gaps together (`None`: no witness, or none settled). A host stall whose CPU
    /// was stopped shows it here; 0 says the guest ran something else instead.
    pub witness_not_run_ns: Option<u64>,
}

/// The newest [`OVERRUN_LOG`] cycle overruns (a fixed ring: no allocation in a cycle).
/// Serialised as a list, oldest first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OverrunLog {
    ring: [OverrunRecord; OVERRUN_LOG],
    /// Overruns ever recorded.
    recorded: u64,
}

impl OverrunLog {
    /// The kept records, oldest first.
    pub fn records(&self) -> impl Iterator<Item = &OverrunRecord> {
        let kept = self.recorded.min(OVERRUN_LOG as u64);
        (self.recorded - kept..self.recorded).map(|k| &self.ring[(k % OVERRUN_LOG as u64) as usize])
    }

    fn push(&mut self, record: OverrunRecord) {
        self.ring[(self.recorded % OVERRUN_LOG as u64) as usize] = record;
        self.recorded += 1;
    }

    /// Sets the cause of cycle `cycle`'s record, if still kept, and the witness's
    /// figure if there is one.
    fn settle(&mut self, cycle: u64, cause: OverrunCause, witness_not_run_ns: Option<u64>) {
        if let Some(r) = self.ring.iter_mut().find(|r| r.cycle == cycle) {
            r.cause = cause;
            r.witness_not_run_ns = witness_not_run_ns.or(r.witness_not_run_ns);
        }
    }
}

impl serde::Serialize for OverrunLog {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.records())
    }
}

/// Counters the loop keeps (all visible in status and reports).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LoopCounters {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles whose wall time exceeded the cycle budget.
    pub cycle_overruns: u64,
    /// Of those, the ones whose thread CPU time stayed within the budget: the host
    /// stalled the cycle (preempted it, or the hypervisor stole its CPU), its own work
    /// did not overrun.
    pub host_stall_overruns: u64,
    /// Of those, the ones over whose excess the top-priority witness on the loop's CPU
    /// was not run either ([`crate::platform::stall_witness`]): the host stopped that virtual CPU
    /// (or the whole VM), charging the lost time to the cycle as CPU time. The rest
    /// (see [`Self::own_cycle_overruns`]) are the loop's own.
    pub vm_stall_overruns: u64,
    /// The largest thread CPU time of one cycle, ns, and that cycle's number.
    pub max_cycle_cpu_ns: u64,
    /// The cycle of `max_cycle_cpu_ns`.
    pub max_cycle_cpu_at: u64,
    /// Page faults taken inside cycles (a fault costs the cycle microseconds).
    pub cycle_page_faults: u64,
    /// Cycles that took at least one page fault.
    pub cycles_with_page_faults: u64,
    /// Stage budget overruns, per stage.
    pub stage_overruns: [u64; STAGES],
    /// The newest cycle overruns, each with what it spent where, for diagnosis.
    pub overrun_log: OverrunLog,
    /// Deadlines skipped because a cycle ended after the next deadline.
    pub missed_deadlines: u64,
    /// Of those, the ones whose cycle took less than a period of wall time: the thread
    /// was woken (or scheduled) late, by the OS or a hypervisor, not overrun by its work.
    pub late_start_misses: u64,
    /// Of those, the ones whose cycle took more than a period of wall time but less than
    /// a period of its thread's CPU time: the host stalled the cycle. The rest
    /// (see [`Self::own_missed_deadlines`]) are the loop's own.
    pub host_stall_misses: u64,
    /// Of those, the ones during which the hypervisor stole the loop's CPU (its
    /// `/proc/stat` steal count moved; see [`crate::platform::steal`]), which CPU time cannot
    /// show on a kernel without paravirt steal accounting.
    pub steal_misses: u64,
    /// Of those, the ones over whose excess the top-priority witness on the loop's CPU
    /// was not run either ([`crate::platform::stall_witness`]): the host stopped that virtual CPU
    /// (or the whole VM).
    pub vm_stall_misses: u64,
    /// Observations taken in.
    pub observations: u64,
    /// Observations dropped as invalid ([`Observation::validate`]: counts, map shape,
    /// camera index, pose, non-finite or out-of-range values).
    pub invalid_observations: u64,
    /// Observations dropped because they repeat the sequence number of the last
    /// accepted one.
    pub duplicate_observations: u64,
    /// Observations dropped because they were captured before the last accepted one
    /// (time going backwards).
    pub out_of_order_observations: u64,
    /// Observations dropped because they claim a capture time more than
    /// `observation_timeout_s` after the loop's clock (a stamp from the future would
    /// make every later, honest frame look out of order).
    pub future_observations: u64,
    /// Frames the publisher numbered but the controller never saw: sequence numbers
    /// skipped between two accepted observations, less the frames in between that
    /// were seen and dropped or superseded in the transport. The later frame is
    /// accepted.
    pub lost_frames: u64,
    /// Accepted observations whose sequence number went backwards while their capture
    /// time moved forwards: the publisher restarted and numbers from scratch.
    pub sequence_restarts: u64,
    /// Frames ignored because the camera had not settled when they were captured.
    pub frames_in_motion: u64,
    /// Views not taken because the feature map the policy would read (the whole image,
    /// or the target's crop) holds a NaN or an infinity; the next frame is tried.
    pub invalid_feature_maps: u64,
    /// Views taken (fused).
    pub views: u64,
    /// Views whose frame came from a free camera rather than a rig camera (for an
    /// orbital rig replay this means the camera was not at a target).
    pub free_camera_views: u64,
    /// Active-views finished.
    pub active_views: u64,
    /// Cycles in which the vehicle did not fly our setpoints (not in offboard, control
    /// lost): the trajectory restarted from the vehicle's position.
    pub not_following_cycles: u64,
    /// Cycles spent holding because observations were stale.
    pub stale_hold_cycles: u64,
    /// Cycles in which no setpoint was sent (vehicle lost or setpoint refused).
    pub setpoints_withheld: u64,
    /// Cycles spent waiting for the policy's decision (on a worker thread).
    pub decision_wait_cycles: u64,
    /// Decision requests the policy side refused (a stopped worker); each ended its
    /// active-view there.
    pub decisions_refused: u64,
}

impl LoopCounters {
    /// The missed deadlines that no late start, host stall, steal or VM stall
    /// explains: the loop's own.
    pub fn own_missed_deadlines(&self) -> u64 {
        self.missed_deadlines.saturating_sub(
            self.late_start_misses
                + self.host_stall_misses
                + self.steal_misses
                + self.vm_stall_misses,
        )
    }

    /// The cycle overruns that no host stall or VM stall explains: the loop's own.
    pub fn own_cycle_overruns(&self) -> u64 {
        self.cycle_overruns
            .saturating_sub(self.host_stall_overruns + self.vm_stall_overruns)
    }
}

/// What [`ObservationOrder::check`] makes of a valid observation's sequence number and
/// capture time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrderVerdict {
    /// In order: take it. `lost` frames were numbered between the last accepted one
    /// and this one but never seen; `restart` is set when the sequence number went
    /// backwards while time went forwards (the publisher restarted).
    Accept {
        /// Sequence numbers skipped and not accounted for.
        lost: u64,
        /// The publisher restarted its numbering.
        restart: bool,
    },
    /// The same sequence number as the last accepted observation: drop it.
    Duplicate,
    /// Captured before the last accepted observation: drop it.
    Backwards,
    /// Captured more than the horizon after the loop's clock: drop it.
    Future,
}

/// The order of accepted observations: the sequence number and capture time of the
/// last one, and how many frames were seen (and dropped) since. Pure, `Copy`, no
/// allocation; the loop keeps one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ObservationOrder {
    last: Option<(u64, u64)>,
    seen_since: u64,
}

impl ObservationOrder {
    /// Records `n` frames that reached the loop (or the transport) after the last
    /// accepted one but were dropped or superseded: their sequence numbers are not lost.
    pub fn seen_dropped(&mut self, n: u64) {
        self.seen_since = self.seen_since.saturating_add(n);
    }

    /// Checks a valid observation with `sequence` captured at `capture_ns` against the
    /// last accepted one, at `now_ns` of the loop's clock; a capture later than
    /// `now_ns + horizon_ns` is from the future. Accepting makes it the last one; a
    /// drop counts as seen.
    pub fn check(
        &mut self,
        sequence: u64,
        capture_ns: u64,
        now_ns: u64,
        horizon_ns: u64,
    ) -> OrderVerdict {
        let verdict = if capture_ns > now_ns.saturating_add(horizon_ns) {
            OrderVerdict::Future
        } else {
            match self.last {
                None => OrderVerdict::Accept {
                    lost: 0,
                    restart: false,
                },
                Some((_, last_capture)) if capture_ns < last_capture => OrderVerdict::Backwards,
                Some((last_sequence, _)) if sequence == last_sequence => OrderVerdict::Duplicate,
                Some((last_sequence, _)) if sequence < last_sequence => OrderVerdict::Accept {
                    lost: 0,
                    restart: true,
                },
                Some((last_sequence, _)) => OrderVerdict::Accept {
                    lost: (sequence - last_sequence - 1).saturating_sub(self.seen_since),
                    restart: false,
                },
            }
        };
        if matches!(verdict, OrderVerdict::Accept { .. }) {
            self.last = Some((sequence, capture_ns));
            self.seen_since = 0;
        } else {
            self.seen_dropped(1);
        }
        verdict
    }
}

/// One tracked person: appearance model and views of the current active-view.
#[derive(Clone, Copy, Debug)]
struct Track {
    active: bool,
    model: [f32; FEATURE_DIM],
    model_samples: u32,
    fused: Pose,
    views: [Pose; MAX_VIEWS],
    n_views: usize,
}

impl Track {
    fn empty() -> Self {
        Self {
            active: false,
            model: [0.0; FEATURE_DIM],
            model_samples: 0,
            fused: Pose::missing(),
            views: [Pose::missing(); MAX_VIEWS],
            n_views: 0,
        }
    }
}

/// The loop's state before a view was taken: a view whose feature map turns out not
/// finite is not taken (the next frame at that viewpoint is).
#[derive(Clone)]
struct ViewUndo {
    phase: Phase,
    tracks: [Track; MAX_PEOPLE],
    visited: heapless::Vec<usize, MAX_VIEWS>,
    frame: u64,
    active_view_start_ns: u64,
    travel_ns: u64,
    views: u64,
    free_camera_views: u64,
}

/// Appearance samples averaged into a track's model (POSE_DRL.md: L = 10).
const MODEL_SAMPLES: u32 = 10;

/// Where the active-view is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Waiting for the first frame of a new scene frame at the current camera.
    AwaitFirst {
        /// Frame number the new active-view must be later than.
        after_frame: Option<u64>,
    },
    /// A view was taken and the policy is deciding (the camera holds).
    Deciding {
        /// When the request was handed over, ns of the monotonic clock.
        requested_ns: u64,
    },
    /// Flying to (or settled at) the next view's target.
    Moving {
        /// Time the camera settled at the target, if it has.
        settled_ns: Option<u64>,
    },
}

/// The loop's three I/O sides.
#[derive(Debug)]
pub struct LoopIo<V, O, S> {
    /// Telemetry in, setpoints out.
    pub vehicle: V,
    /// Observations in.
    pub observations: O,
    /// Fused estimates and timings out.
    pub outputs: S,
}

/// The loop's state. Generic over its I/O so the product and the tests run the same code.
pub struct ControlLoop<V, O, S, P, T> {
    /// First, so it is dropped (its worker joined) before the maps it may be reading:
    /// the lent observation and `view_map` (fields drop in declaration order).
    decisions: P,
    cfg: LoopConfig,
    rig: Rig,
    vehicle: V,
    observations: O,
    outputs: S,
    needs: EvidenceNeed,
    trajectory: T,
    counters: LoopCounters,
    target: ViewAngles,
    phase: Phase,
    tracks: [Track; MAX_PEOPLE],
    /// The single-target agent's previous fused estimates of the target (track 0).
    history: [Pose; POSE_HISTORY],
    /// An all-zero feature map for a view where the target was not matched.
    zero_map: Box<[f32]>,
    /// The map a pending decision reads, copied for a source that does not lend
    /// ([`ObservationIo::LENDS`]; empty for one that does).
    view_map: Box<[f32]>,
    /// What the pending decision's view changed, put back if its map is not finite.
    view_undo: Box<Option<ViewUndo>>,
    visited: heapless::Vec<usize, MAX_VIEWS>,
    frame: u64,
    active_view_start_ns: u64,
    travel_ns: u64,
    last_observation_ns: Option<u64>,
    order: ObservationOrder,
    superseded: u64,
    hold_next: bool,
    /// The last cycle's thread CPU time (real ns).
    last_cycle_cpu_ns: u64,
    /// Steal time of the loop's CPU (see [`crate::platform::steal`]), when checked.
    steal: Option<crate::platform::steal::StealProbe>,
    /// The CPUs' stall witnesses (see [`crate::platform::stall_witness`]), when checked.
    witness: Option<crate::platform::stall_witness::WitnessProbe>,
    /// A miss waiting for the host's evidence.
    pending_miss: Option<PendingSlow>,
    /// An overrun waiting for the host's evidence.
    pending_overruns: [Option<PendingSlow>; PENDING_OVERRUNS],
    fused: FusedEstimate,
    timings: StageTimings,
}

impl<V: VehicleIo, O: ObservationIo, S: OutputIo, P: Decisions, T: Trajectory>
    ControlLoop<V, O, S, P, T>
{
    /// Builds the loop; every buffer is allocated here. `start` is the viewpoint the
    /// camera is at; the first view is taken at rig camera `first_camera` (Pose-DRL:
    /// the very first view of a sequence is random, so callers draw it).
    pub fn new(
        cfg: LoopConfig,
        rig: Rig,
        io: LoopIo<V, O, S>,
        decisions: P,
        mut trajectory: T,
        start: ViewAngles,
        first_camera: usize,
    ) -> Self {
        trajectory.reset(start);
        let target = rig.angles(first_camera.min(rig.len().saturating_sub(1)));
        Self {
            cfg,
            rig,
            vehicle: io.vehicle,
            observations: io.observations,
            outputs: io.outputs,
            needs: decisions.needs(),
            decisions,
            trajectory,
            counters: LoopCounters::default(),
            target,
            phase: Phase::AwaitFirst { after_frame: None },
            tracks: [Track::empty(); MAX_PEOPLE],
            history: [Pose::missing(); POSE_HISTORY],
            zero_map: crate::msg::resident_map(),
            view_map: if O::LENDS {
                Box::new([])
            } else {
                crate::msg::resident_map()
            },
            view_undo: Box::new(None),
            visited: heapless::Vec::new(),
            frame: 0,
            active_view_start_ns: 0,
            travel_ns: 0,
            last_observation_ns: None,
            order: ObservationOrder::default(),
            superseded: 0,
            hold_next: false,
            last_cycle_cpu_ns: 0,
            steal: None,
            witness: None,
            pending_miss: None,
            pending_overruns: [None; PENDING_OVERRUNS],
            fused: FusedEstimate {
                active_view: 0,
                frame: 0,
                start_ns: 0,
                done_ns: 0,
                travel_ns: 0,
                views: 0,
                people: 0,
                view_cameras: [0; MAX_VIEWS],
                view_angles: [[0.0; 2]; MAX_VIEWS],
                poses: [[[f32::NAN; 3]; JOINTS]; MAX_PEOPLE],
            },
            timings: StageTimings {
                cycle: 0,
                deadline_ns: 0,
                start_ns: 0,
                stage_ns: [0; STAGES],
                overruns: 0,
                observation_capture_ns: 0,
                observation_publish_ns: 0,
                observation_receive_ns: 0,
                setpoint_sent_ns: 0,
                setpoint_sequence: -1,
                decision_compute_ns: 0,
                decision_wait_ns: 0,
            },
        }
    }

    /// The counters so far.
    pub fn counters(&self) -> &LoopCounters {
        &self.counters
    }

    /// The outputs (e.g. to read what a test recorder collected).
    pub fn outputs(&self) -> &S {
        &self.outputs
    }

    /// The vehicle I/O.
    pub fn vehicle(&self) -> &V {
        &self.vehicle
    }

    /// The vehicle I/O, for commands outside the cycle (e.g. releasing control).
    pub fn vehicle_mut(&mut self) -> &mut V {
        &mut self.vehicle
    }

    /// The observation side.
    pub fn observations(&self) -> &O {
        &self.observations
    }

    /// Checks the loop's own missed deadlines against the hypervisor's steal count of
    /// its CPU ([`crate::platform::steal`]): a miss during which the count moved is counted in
    /// [`LoopCounters::steal_misses`].
    pub fn check_steal(&mut self, probe: crate::platform::steal::StealProbe) {
        self.steal = Some(probe);
    }

    /// Checks the loop's own missed deadlines and overruns against the stall witness of
    /// the loop's CPU ([`crate::platform::stall_witness`]): one over whose excess that witness
    /// was not run either is counted in [`LoopCounters::vm_stall_misses`] or
    /// [`LoopCounters::vm_stall_overruns`].
    pub fn check_witness(&mut self, probe: crate::platform::stall_witness::WitnessProbe) {
        self.witness = Some(probe);
    }

    /// Runs cycles on absolute deadlines until `stop` returns true (checked between
    /// cycles). The only blocking call is the sleep between cycles (and, after the
    /// last, a wait of at most a second for the host's evidence on a slow cycle).
    pub fn run(&mut self, clock: &dyn Clock, mut stop: impl FnMut(&LoopCounters) -> bool) {
        let period = (1e9 / self.cfg.rate_hz) as u64;
        let mut deadline = clock.now_ns();
        while !stop(&self.counters) {
            clock.sleep_until(deadline);
            let woke = clock.now_ns();
            let woke_real = crate::platform::clock::monotonic_ns();
            self.resolve_pending(woke_real);
            let cpu = crate::platform::steal::current_cpu();
            let steal_at_wake = self.steal.as_ref().and_then(|p| p.ticks(cpu));
            self.cycle(clock, deadline);
            deadline += period;
            let now = clock.now_ns();
            if now > deadline {
                // Never catch up: skip to the next deadline in the future.
                let missed = (now - deadline) / period + 1;
                self.counters.missed_deadlines += missed;
                let wall = now - woke;
                let ended_real = crate::platform::clock::monotonic_ns();
                let real = ended_real.saturating_sub(woke_real);
                if wall <= period {
                    // The cycle's work fit in a period: it started too late.
                    self.counters.late_start_misses += missed;
                } else if own_share(wall, self.last_cycle_cpu_ns, real) <= period {
                    // Its CPU time fit in a period: the host stalled it.
                    self.counters.host_stall_misses += missed;
                } else if steal_at_wake.is_some() || self.witness.is_some() {
                    // The loop's own, unless the host's evidence says otherwise. The
                    // period in real time (the clock may be scaled): period * real / wall.
                    let period_real = (period as f64 * real as f64 / wall as f64) as u64;
                    let slow = PendingSlow {
                        cpu,
                        ticks: steal_at_wake,
                        count: missed,
                        cycle: self.counters.cycles.saturating_sub(1),
                        from_ns: woke_real,
                        to_ns: ended_real,
                        excess_ns: real.saturating_sub(period_real),
                        host_stall: false,
                    };
                    match &mut self.pending_miss {
                        // Back to back with the last one: one slow stretch.
                        Some(p) if p.cpu == cpu => {
                            p.count += missed;
                            p.cycle = slow.cycle;
                            p.to_ns = ended_real;
                            p.excess_ns = p.excess_ns.max(slow.excess_ns);
                        }
                        p => *p = Some(slow),
                    }
                }
                deadline += missed * period;
                self.hold_next = true;
            }
        }
        // Settle a slow stretch of the last cycles (bounded by `judge`'s second).
        while self.pending_miss.is_some() || self.pending_overruns.iter().any(Option::is_some) {
            std::thread::sleep(std::time::Duration::from_millis(1));
            self.resolve_pending(crate::platform::clock::monotonic_ns());
        }
    }

    /// Settles the pending miss and overrun whose evidence is in (see [`Self::judge`]).
    fn resolve_pending(&mut self, now_real_ns: u64) {
        if let Some(p) = self.pending_miss
            && let Some(cause) = self.judge(&p, now_real_ns)
        {
            match cause {
                SlowCause::Steal => self.counters.steal_misses += p.count,
                SlowCause::VmStall => self.counters.vm_stall_misses += p.count,
                SlowCause::Own => {}
            }
            self.pending_miss = None;
        }
        for k in 0..PENDING_OVERRUNS {
            if let Some(p) = self.pending_overruns[k]
                && let Some(cause) = self.judge(&p, now_real_ns)
            {
                if cause == SlowCause::VmStall && !p.host_stall {
                    self.counters.vm_stall_overruns += p.count;
                }
                let logged = match cause {
                    _ if p.host_stall => OverrunCause::HostStall,
                    SlowCause::VmStall => OverrunCause::VmStall,
                    SlowCause::Steal | SlowCause::Own => OverrunCause::Own,
                };
                let not_run = match self
                    .witness
                    .as_ref()
                    .map(|w| w.not_run(p.cpu, p.from_ns, p.to_ns))
                {
                    Some(crate::platform::stall_witness::Verdict::NotRun(ns)) => Some(ns),
                    _ => None,
                };
                self.counters.overrun_log.settle(p.cycle, logged, not_run);
                self.pending_overruns[k] = None;
            }
        }
    }

    /// The cause of a slow stretch, once the evidence is in (`None`: not yet): steal
    /// if its CPU's count moved; a VM stall if its CPU's witness was not run over its
    /// excess; else the loop's own, once a steal sample taken
    /// [`STEAL_SETTLE_NS`] after it and every witness's wake-up after it are in (or a
    /// second later, whatever arrived).
    fn judge(&self, p: &PendingSlow, now_real_ns: u64) -> Option<SlowCause> {
        use crate::platform::stall_witness::Verdict;
        let steal = p.ticks.and_then(|t| self.steal.as_ref().map(|s| (t, s)));
        if steal.is_some_and(|(t, s)| s.ticks(p.cpu).is_some_and(|now| now > t)) {
            return Some(SlowCause::Steal);
        }
        let witness = self
            .witness
            .as_ref()
            .map_or(Verdict::NoWitness, |w| w.not_run(p.cpu, p.from_ns, p.to_ns));
        if matches!(witness, Verdict::NotRun(ns) if ns >= p.excess_ns) {
            return Some(SlowCause::VmStall);
        }
        let steal_in = steal.is_none_or(|(_, s)| s.sampled_ns() >= p.to_ns + STEAL_SETTLE_NS);
        let witness_in = witness != Verdict::Unsettled;
        (steal_in && witness_in || now_real_ns >= p.to_ns + 1_000_000_000).then_some(SlowCause::Own)
    }

    /// One cycle at `deadline_ns` (public for tests that drive time themselves).
    /// Decisions use `clock`'s time; stage durations are measured on the real
    /// monotonic clock (work time, whatever the time scale).
    pub fn cycle(&mut self, clock: &dyn Clock, deadline_ns: u64) {
        let work = crate::platform::clock::monotonic_ns;
        let start = clock.now_ns();
        let dt = 1.0 / self.cfg.rate_hz;
        let mut marks = [0u64; STAGES + 1];
        let cpu_start = crate::platform::clock::thread_cpu_ns();
        let usage_start = crate::platform::clock::thread_usage();
        let cpu_id = crate::platform::steal::current_cpu();
        marks[0] = work();
        // 1. Telemetry.
        let tel = self.vehicle.poll(start);
        marks[1] = work();
        // 2. Newest observation; 3. decision when a view is due.
        let holding = std::mem::take(&mut self.hold_next);
        let (mut capture_ns, mut publish_ns, mut receive_ns) = (0, 0, 0);
        let now = clock.now_ns();
        let settled = self.update_settled(&tel, now);
        let rig_len = self.rig.len();
        let fresh = self.observations.receive();
        let superseded = self.observations.superseded();
        self.order
            .seen_dropped(superseded.saturating_sub(self.superseded));
        self.superseded = superseded;
        let horizon_ns = (self.cfg.observation_timeout_s * 1e9) as u64;
        let seen = self.observations.current().filter(|_| fresh).map(|obs| {
            let verdict = match obs.validate(rig_len) {
                Ok(()) => Some(
                    self.order
                        .check(obs.sequence, obs.capture_ns, now, horizon_ns),
                ),
                Err(_) => None,
            };
            (verdict, obs.capture_ns, obs.publish_ns, obs.frame)
        });
        let mut take_view = false;
        self.timings.decision_compute_ns = 0;
        self.timings.decision_wait_ns = 0;
        if let Some((verdict, cap, published, frame)) = seen {
            self.counters.observations += 1;
            let c = &mut self.counters;
            let accepted = match verdict {
                None => {
                    c.invalid_observations += 1;
                    self.order.seen_dropped(1);
                    false
                }
                Some(OrderVerdict::Duplicate) => {
                    c.duplicate_observations += 1;
                    false
                }
                Some(OrderVerdict::Backwards) => {
                    c.out_of_order_observations += 1;
                    false
                }
                Some(OrderVerdict::Future) => {
                    c.future_observations += 1;
                    false
                }
                Some(OrderVerdict::Accept { lost, restart }) => {
                    c.lost_frames += lost;
                    c.sequence_restarts += u64::from(restart);
                    true
                }
            };
            if accepted {
                (capture_ns, publish_ns, receive_ns) = (cap, published, now);
                self.last_observation_ns = Some(now);
                take_view = match self.phase {
                    Phase::AwaitFirst { after_frame } => {
                        settled.is_some() && after_frame.is_none_or(|f| frame > f)
                    }
                    Phase::Moving {
                        settled_ns: Some(s),
                    } => cap >= s,
                    Phase::Moving { settled_ns: None } => {
                        self.counters.frames_in_motion += 1;
                        false
                    }
                    Phase::Deciding { .. } => false,
                };
            }
        }
        marks[2] = work();
        let stale = self
            .last_observation_ns
            .is_none_or(|t| now.saturating_sub(t) as f64 > self.cfg.observation_timeout_s * 1e9);
        if stale {
            self.counters.stale_hold_cycles += 1;
        }
        if take_view && !holding && !stale && tel.following {
            self.take_view(now);
        }
        if let (Phase::Deciding { requested_ns }, false) = (self.phase, holding) {
            match self.decisions.poll() {
                Some(done) => {
                    self.observations.release_lent();
                    let clamp = |ns: u64| ns.min(u64::from(u32::MAX)) as u32;
                    self.timings.decision_compute_ns = clamp(done.compute_ns.max(1));
                    self.timings.decision_wait_ns =
                        clamp(work().saturating_sub(requested_ns).max(1));
                    match done.decision {
                        Some(decision) => self.apply(decision, now),
                        None => self.untake_view(),
                    }
                }
                None => self.counters.decision_wait_cycles += 1,
            }
        }
        marks[3] = work();
        // 4. Trajectory (hold = keep the current target; a vehicle that does not
        // follow sets where the trajectory starts).
        if let (false, Some(at)) = (tel.following, tel.angles) {
            self.trajectory.reset(at);
            self.counters.not_following_cycles += 1;
        }
        // A refused step's setpoint already holds (`Trajectory::step`): it is sent as is.
        let (sp, _status) = self.trajectory.step(self.target, dt);
        if !matches!(
            self.phase,
            Phase::Moving {
                settled_ns: Some(_)
            }
        ) && matches!(self.phase, Phase::Moving { .. })
        {
            self.travel_ns += (dt * 1e9) as u64;
        }
        marks[4] = work();
        // 5. Setpoint out (never while the vehicle is lost).
        let sent = tel.alive && self.vehicle.send(clock.now_ns(), &sp);
        if sent {
            self.timings.setpoint_sent_ns = clock.now_ns();
            self.timings.setpoint_sequence = self.vehicle.sent_sequence().map_or(-1, i32::from);
        } else {
            self.counters.setpoints_withheld += 1;
            self.timings.setpoint_sent_ns = 0;
            self.timings.setpoint_sequence = -1;
        }
        marks[5] = work();
        // 6. Timings.
        self.counters.cycles += 1;
        self.timings.cycle = self.counters.cycles - 1;
        self.timings.deadline_ns = deadline_ns;
        self.timings.start_ns = start;
        self.timings.observation_capture_ns = capture_ns;
        self.timings.observation_publish_ns = publish_ns;
        self.timings.observation_receive_ns = receive_ns;
        let mut overruns = 0u32;
        for s in 0..STAGES - 1 {
            let d = marks[s + 1].saturating_sub(marks[s]);
            self.timings.stage_ns[s] = d.min(u64::from(u32::MAX)) as u32;
            if d > u64::from(self.cfg.stage_budget_us[s]) * 1000 {
                overruns |= 1 << s;
                self.counters.stage_overruns[s] += 1;
            }
        }
        let before_publish = work();
        self.timings.overruns = overruns;
        self.outputs.timings(&self.timings);
        let end = work();
        let publish = end.saturating_sub(before_publish);
        self.timings.stage_ns[STAGES - 1] = publish.min(u64::from(u32::MAX)) as u32;
        if publish > u64::from(self.cfg.stage_budget_us[STAGES - 1]) * 1000 {
            self.counters.stage_overruns[STAGES - 1] += 1;
        }
        let cpu = crate::platform::clock::thread_cpu_ns().saturating_sub(cpu_start);
        let usage = crate::platform::clock::thread_usage().since(&usage_start);
        let faults = usage.page_faults;
        if faults > 0 {
            self.counters.cycle_page_faults += faults;
            self.counters.cycles_with_page_faults += 1;
        }
        let wall = end.saturating_sub(marks[0]);
        self.last_cycle_cpu_ns = cpu;
        if cpu > self.counters.max_cycle_cpu_ns {
            self.counters.max_cycle_cpu_ns = cpu;
            self.counters.max_cycle_cpu_at = self.counters.cycles - 1;
        }
        let budget = u64::from(self.cfg.cycle_budget_us) * 1000;
        if wall > budget {
            // Held either way: the cycle's data is late, whoever stretched it.
            self.counters.cycle_overruns += 1;
            let cycle = self.counters.cycles - 1;
            let host_stall = cpu <= budget;
            if host_stall {
                self.counters.host_stall_overruns += 1;
            }
            let cause = if self.witness.is_some() {
                // The loop's own unless its CPU's witness saw the CPU stop (a host stall
                // waits only for the witness's figure).
                self.queue_overrun(PendingSlow {
                    cpu: cpu_id,
                    ticks: None,
                    count: 1,
                    cycle,
                    from_ns: marks[0],
                    to_ns: end,
                    excess_ns: wall - budget,
                    host_stall,
                });
                if host_stall {
                    OverrunCause::HostStall
                } else {
                    OverrunCause::Pending
                }
            } else if host_stall {
                OverrunCause::HostStall
            } else {
                OverrunCause::Own
            };
            let narrow = |v: u64| v.min(u64::from(u32::MAX)) as u32;
            self.counters.overrun_log.push(OverrunRecord {
                cycle,
                cpu: cpu_id as u32,
                wall_ns: wall,
                cpu_ns: cpu,
                stage_ns: self.timings.stage_ns,
                page_faults: narrow(usage.page_faults),
                voluntary_switches: narrow(usage.voluntary_switches),
                involuntary_switches: narrow(usage.involuntary_switches),
                cause,
                witness_not_run_ns: None,
            });
            self.hold_next = true;
        }
    }

    /// Queues an overrun for the host's evidence. Each waits for its own; with every
    /// slot taken (overruns back to back faster than the witnesses wake), the oldest
    /// is settled without it (own, or a host stall by its CPU time).
    fn queue_overrun(&mut self, p: PendingSlow) {
        let slot = match self.pending_overruns.iter().position(Option::is_none) {
            Some(k) => k,
            None => {
                let k = (0..PENDING_OVERRUNS)
                    .min_by_key(|&k| self.pending_overruns[k].map_or(0, |p| p.cycle))
                    .unwrap_or(0);
                if let Some(old) = self.pending_overruns[k] {
                    let cause = if old.host_stall {
                        OverrunCause::HostStall
                    } else {
                        OverrunCause::Own
                    };
                    self.counters.overrun_log.settle(old.cycle, cause, None);
                }
                k
            }
        };
        self.pending_overruns[slot] = Some(p);
    }

    /// Updates the settled state from telemetry; returns when the camera settled.
    fn update_settled(&mut self, tel: &Telemetry, now: u64) -> Option<u64> {
        let at_target = tel.angles.is_some_and(|a| {
            let d_az = (a.azimuth - self.target.azimuth + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            d_az.abs() < self.cfg.settle_angle_rad
                && (a.elevation - self.target.elevation).abs() < self.cfg.settle_angle_rad
                && tel
                    .rates
                    .iter()
                    .all(|r| r.abs() < self.cfg.settle_rate_rad_s)
        });
        match &mut self.phase {
            Phase::Moving { settled_ns } => {
                if at_target {
                    settled_ns.get_or_insert(now);
                } else {
                    *settled_ns = None;
                }
                *settled_ns
            }
            Phase::AwaitFirst { .. } => at_target.then_some(now),
            Phase::Deciding { .. } => None,
        }
    }

    /// Fuses the newest observation into the active-view and asks the policy (or ends
    /// the active-view at its most views).
    fn take_view(&mut self, now: u64) {
        let Some(obs) = self.observations.current() else {
            return;
        };
        let rig = &self.rig;
        // Match this view's detections to the tracked people by appearance (pure: the
        // tracks change only once the view is taken, below).
        let rows = (obs.people as usize).min(MAX_PEOPLE);
        let cols = self.tracks.iter().take_while(|t| t.active).count();
        let mut c = [[f32::INFINITY; MAX_PEOPLE]; MAX_PEOPLE];
        for (r, d) in obs.detections[..rows].iter().enumerate() {
            for (j, t) in self.tracks[..cols].iter().enumerate() {
                c[r][j] = cost(&d.feature, &t.model);
            }
        }
        let assigned = assign(&c, rows, cols, COST_THRESHOLD);
        // The single-target agent's target is the first tracked person.
        let target_det = if cols > 0 { assigned[0] } else { None };
        let need = self.needs;
        // Neither validation nor the loop reads the 3.6 MB of maps: the decision reads
        // the one its policy needs and checks it first; if it is not finite, this view
        // is put back as it was (`untake_view`).
        *self.view_undo = Some(ViewUndo {
            phase: self.phase,
            tracks: self.tracks,
            visited: self.visited.clone(),
            frame: self.frame,
            active_view_start_ns: self.active_view_start_ns,
            travel_ns: self.travel_ns,
            views: self.counters.views,
            free_camera_views: self.counters.free_camera_views,
        });
        let cam = if obs.camera_index >= 0 {
            obs.camera_index as usize
        } else {
            self.counters.free_camera_views += 1;
            let p = obs.camera_position_mm;
            rig.nearest_camera_to_point(&Vector3::new(p[0], p[1], p[2]))
        };
        let starts = matches!(self.phase, Phase::AwaitFirst { .. }).then_some(cam);
        if starts.is_some() {
            self.visited.clear();
            for t in self.tracks.iter_mut() {
                t.n_views = 0;
            }
            self.frame = obs.frame;
            self.active_view_start_ns = now;
            self.travel_ns = 0;
        }
        let full = self.visited.push(cam).is_err();
        self.counters.views += 1;
        let mut used = [false; MAX_PEOPLE];
        for (j, a) in assigned[..cols].iter().enumerate() {
            if let Some(r) = *a {
                used[r] = true;
                add_view(&mut self.tracks[j], &obs.detections[r]);
            }
        }
        // Detections like nobody tracked start new tracks while slots last.
        let mut n_active = cols;
        for r in 0..rows {
            let new = !used[r] && c[r][..cols].iter().all(|&v| v > COST_THRESHOLD);
            if new && n_active < MAX_PEOPLE {
                let t = &mut self.tracks[n_active];
                *t = Track::empty();
                t.active = true;
                add_view(t, &obs.detections[r]);
                n_active += 1;
            }
        }
        let target = &self.tracks[0];
        // Only the single-target agent reads the target's poses.
        let single = need == EvidenceNeed::SingleTarget;
        let current = match target_det {
            Some(r) if single => pose_of_detection(&obs.detections[r]),
            _ => Pose::missing(),
        };
        let partial = if single && target.active {
            let prev = (target.fused.present() > 0).then_some(target.fused);
            fuse(prev.as_ref(), &target.views[..target.n_views])
        } else {
            Pose::missing()
        };
        let mut features: &[f32] = match (need, target_det) {
            (EvidenceNeed::MultiTarget, _) => &obs.image_map,
            (EvidenceNeed::SingleTarget, Some(r)) => &obs.crop_maps[r],
            _ => &self.zero_map,
        };
        if !O::LENDS && need != EvidenceNeed::Nothing {
            // The source reuses its buffer: the decision reads a copy.
            self.view_map.copy_from_slice(features);
            features = &self.view_map;
        }
        let evidence = ViewEvidence {
            features,
            people_detected: rows,
            first_of_sequence: self.counters.active_views == 0,
            pose: (need == EvidenceNeed::SingleTarget).then_some(PoseEvidence {
                current: &current,
                partial: &partial,
                history: &self.history,
            }),
        };
        if full || self.visited.len() >= self.cfg.max_views {
            self.finish(now);
            return;
        }
        let state = ViewState {
            rig,
            current: cam,
            visited: &self.visited,
            evidence: (need != EvidenceNeed::Nothing).then_some(&evidence),
            oracle: None,
        };
        // SAFETY: the map is the lent observation's (kept in place until the decision
        // is polled: `lend_current` below, `release_lent` on the decision), `view_map`
        // or `zero_map` (not written while a decision is pending); all of them outlive
        // the worker (see the field order of `ControlLoop`).
        if unsafe { self.decisions.request(starts, &state) } {
            if O::LENDS {
                self.observations.lend_current();
            }
            self.phase = Phase::Deciding {
                requested_ns: crate::platform::clock::monotonic_ns(),
            };
        } else {
            self.counters.decisions_refused += 1;
            self.finish(now);
        }
    }

    /// Puts back what taking the pending view changed: its feature map was not finite.
    fn untake_view(&mut self) {
        self.counters.invalid_feature_maps += 1;
        if let Some(u) = self.view_undo.take() {
            self.phase = u.phase;
            self.tracks = u.tracks;
            self.visited = u.visited;
            self.frame = u.frame;
            self.active_view_start_ns = u.active_view_start_ns;
            self.travel_ns = u.travel_ns;
            self.counters.views = u.views;
            self.counters.free_camera_views = u.free_camera_views;
        }
    }

    /// Acts on the policy's decision: fly to the next view or end the active-view.
    fn apply(&mut self, decision: Decision, now: u64) {
        match decision {
            Decision::Next(a) => {
                self.target = if self.cfg.snap_to_cameras {
                    self.rig.angles(self.rig.nearest_camera(a))
                } else {
                    a
                };
                self.phase = Phase::Moving { settled_ns: None };
            }
            Decision::Stop => self.finish(now),
        }
    }

    /// Closes the active-view: fuses every track and publishes the estimate.
    fn finish(&mut self, now: u64) {
        let f = &mut self.fused;
        f.active_view = self.counters.active_views;
        f.frame = self.frame;
        f.start_ns = self.active_view_start_ns;
        f.done_ns = now;
        f.travel_ns = self.travel_ns;
        f.views = self.visited.len() as u32;
        for (k, &cam) in self.visited.iter().enumerate() {
            let a = self.rig.angles(cam);
            f.view_cameras[k] = cam as i32;
            f.view_angles[k] = [a.azimuth as f32, a.elevation as f32];
        }
        let mut people = 0;
        for (j, t) in self.tracks.iter_mut().enumerate() {
            if !t.active {
                f.poses[j] = [[f32::NAN; 3]; JOINTS];
                continue;
            }
            let prev = (t.fused.present() > 0).then_some(t.fused);
            t.fused = fuse(prev.as_ref(), &t.views[..t.n_views]);
            for (d, s) in f.poses[j].iter_mut().zip(t.fused.joints.iter()) {
                *d = [s.x, s.y, s.z];
            }
            people = j + 1;
        }
        f.people = people as u32;
        self.history.rotate_right(1);
        self.history[0] = self.tracks[0].fused;
        self.outputs.fused(&self.fused);
        self.counters.active_views += 1;
        self.phase = Phase::AwaitFirst {
            after_frame: Some(self.frame),
        };
    }
}

/// A detection's pose estimate.
fn pose_of_detection(d: &crate::msg::Detection) -> Pose {
    let mut p = Pose::missing();
    for (dst, src) in p.joints.iter_mut().zip(d.pose_mm.iter()) {
        *dst = Vector3::new(src[0], src[1], src[2]);
    }
    p
}

/// Adds a detection's pose to a track's views and its feature to the track's model.
fn add_view(t: &mut Track, d: &crate::msg::Detection) {
    if t.n_views < MAX_VIEWS {
        t.views[t.n_views] = pose_of_detection(d);
        t.n_views += 1;
    }
    if t.model_samples < MODEL_SAMPLES {
        let n = t.model_samples as f32;
        for (m, u) in t.model.iter_mut().zip(d.feature.iter()) {
            *m = (*m * n + u) / (n + 1.0);
        }
        t.model_samples += 1;
    }
}

impl Trajectory for crate::algo::motion::OrbitPlanner {
    fn reset(&mut self, at: ViewAngles) {
        // A non-finite start is refused by the planner, which keeps its state.
        let _ = crate::algo::motion::OrbitPlanner::reset(self, at);
    }

    fn step(&mut self, target: ViewAngles, dt_s: f64) -> (OrbitSetpoint, StepStatus) {
        let (angles, rates, status) = self.step_toward(target, dt_s);
        (OrbitSetpoint { angles, rates }, status)
    }
}

/// The part of a cycle's `wall` time (the loop clock's units, wake-up to end) that was
/// the cycle's own work: `wall` scaled by its CPU share (`cpu_ns / wall_ns`, both real
/// time over the same span, so a stall before the cycle's body counts as the host's).
fn own_share(wall: u64, cpu_ns: u64, wall_ns: u64) -> u64 {
    if wall_ns == 0 {
        return wall;
    }
    (wall as f64 * (cpu_ns.min(wall_ns) as f64 / wall_ns as f64)) as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::policy::RandomPolicy;
    use crate::platform::clock::ManualClock;
    use crate::rt::decisions::InlineDecisions;
    use std::mem::MaybeUninit;

    const PERIOD_NS: u64 = 10_000_000;

    /// A slow telemetry read, once: `real_ns` of the thread's own CPU work (`busy`) or
    /// of the thread blocked as if the host stalled it (not `busy`), and the loop's
    /// clock moved on by `clock_ns` meanwhile.
    #[derive(Clone, Copy)]
    struct Slow {
        busy: bool,
        real_ns: u64,
        clock_ns: u64,
    }

    impl Slow {
        /// `ns` of CPU work, the loop's clock moving with it.
        fn busy(ns: u64) -> Self {
            Self {
                busy: true,
                real_ns: ns,
                clock_ns: ns,
            }
        }
    }

    /// A vehicle at rest at `at`; its first poll is `slow` if given. It flies the
    /// setpoints only while `following`.
    struct AtRest {
        at: ViewAngles,
        slow: Option<Slow>,
        clock: std::rc::Rc<ManualClock>,
        sent: Vec<OrbitSetpoint>,
        following: bool,
        /// Polls that are `slow` (the first ones).
        slow_polls: u32,
        /// Stolen (ten ticks on every CPU) during the slow poll, if given.
        steal: Option<crate::platform::steal::StealProbe>,
    }

    impl VehicleIo for AtRest {
        fn poll(&mut self, _now: u64) -> Telemetry {
            if let (Some(slow), 1..) = (self.slow, self.slow_polls) {
                self.slow_polls -= 1;
                if slow.busy {
                    let t0 = crate::platform::clock::thread_cpu_ns();
                    while crate::platform::clock::thread_cpu_ns() - t0 < slow.real_ns {
                        std::hint::spin_loop();
                    }
                } else {
                    std::thread::sleep(std::time::Duration::from_nanos(slow.real_ns));
                }
                self.clock.advance(slow.clock_ns);
                if let Some(p) = &self.steal {
                    p.steal_everywhere(10);
                }
            }
            Telemetry {
                angles: Some(self.at),
                rates: [0.0; 2],
                alive: true,
                following: self.following,
            }
        }
        fn send(&mut self, _now: u64, sp: &OrbitSetpoint) -> bool {
            self.sent.push(*sp);
            true
        }
    }

    /// A frame from rig camera 0 in the cycles `fresh` says, a new scene frame each.
    struct Frames {
        slot: Box<MaybeUninit<Observation>>,
        cycle: u64,
        has: bool,
        fresh: fn(u64) -> bool,
        clock: std::rc::Rc<ManualClock>,
    }

    impl ObservationIo for Frames {
        fn receive(&mut self) -> bool {
            let k = self.cycle;
            self.cycle += 1;
            if !(self.fresh)(k) {
                return false;
            }
            // SAFETY: initialised in `test_loop` (once: zeroing 3.6 MB each cycle would
            // overrun the observation stage's budget by itself).
            let obs = unsafe { self.slot.assume_init_mut() };
            obs.sequence = k;
            obs.frame = k;
            obs.capture_ns = self.clock.now_ns();
            obs.publish_ns = obs.capture_ns;
            obs.camera_index = 0;
            self.has = true;
            true
        }
        fn current(&self) -> Option<&Observation> {
            // SAFETY: init_in_place initialised the slot before `has` was set.
            self.has.then(|| unsafe { self.slot.assume_init_ref() })
        }
    }

    struct Nowhere;
    impl OutputIo for Nowhere {
        fn fused(&mut self, _: &FusedEstimate) {}
        fn timings(&mut self, _: &StageTimings) {}
    }

    /// Goes straight to the target.
    struct Jump;
    impl Trajectory for Jump {
        fn reset(&mut self, _: ViewAngles) {}
        fn step(&mut self, target: ViewAngles, _: f64) -> (OrbitSetpoint, StepStatus) {
            let sp = OrbitSetpoint {
                angles: target,
                rates: [0.0; 2],
            };
            (sp, StepStatus::Finished)
        }
    }

    type TestLoop = ControlLoop<AtRest, Frames, Nowhere, InlineDecisions<RandomPolicy>, Jump>;

    /// The loop's I/O: a vehicle at rest at `at` (its first poll `slow`, following the
    /// setpoints if `following`) and frames from `slot` in the cycles `fresh` says.
    fn at_rest_io(
        at: ViewAngles,
        clock: &std::rc::Rc<ManualClock>,
        slot: Box<MaybeUninit<Observation>>,
        slow: Option<Slow>,
        fresh: fn(u64) -> bool,
        following: bool,
    ) -> LoopIo<AtRest, Frames, Nowhere> {
        LoopIo {
            vehicle: AtRest {
                at,
                slow,
                clock: clock.clone(),
                sent: Vec::new(),
                following,
                slow_polls: 1,
                steal: None,
            },
            observations: Frames {
                slot,
                cycle: 0,
                has: false,
                fresh,
                clock: clock.clone(),
            },
            outputs: Nowhere,
        }
    }

    fn test_loop(
        fresh: fn(u64) -> bool,
        slow: Option<Slow>,
    ) -> (TestLoop, std::rc::Rc<ManualClock>) {
        let rig = Rig::panoptic_hd();
        let at = rig.angles(0);
        let clock = std::rc::Rc::new(ManualClock::new(1_000_000_000));
        let mut slot = Box::new_uninit();
        Observation::init_in_place(&mut slot);
        let io = at_rest_io(at, &clock, slot, slow, fresh, true);
        let decisions = InlineDecisions::new(RandomPolicy::new(4, 1));
        let lp = ControlLoop::new(LoopConfig::default(), rig, io, decisions, Jump, at, 0);
        (lp, clock)
    }

    fn step(lp: &mut TestLoop, clock: &ManualClock) {
        lp.cycle(clock, clock.now_ns());
        clock.advance(PERIOD_NS);
    }

    #[test]
    fn a_vehicle_that_stops_following_restarts_the_trajectory_from_where_it_is() {
        let rig = Rig::panoptic_hd();
        let start = rig.angles(0);
        let clock = std::rc::Rc::new(ManualClock::new(1_000_000_000));
        let mut slot = Box::new_uninit();
        Observation::init_in_place(&mut slot);
        let axis = crate::algo::motion::AxisLimits {
            max_velocity: 1.0,
            max_acceleration: 2.0,
            max_jerk: 10.0,
        };
        let limits = crate::algo::motion::OrbitLimits {
            azimuth: axis,
            elevation: axis,
            elevation_min: -0.5,
            elevation_max: 1.5,
        };
        let planner = crate::algo::motion::OrbitPlanner::new(limits, start).unwrap();
        let io = at_rest_io(start, &clock, slot, None, |_| true, false);
        let decisions = InlineDecisions::new(RandomPolicy::new(4, 1));
        let mut lp = ControlLoop::new(LoopConfig::default(), rig, io, decisions, planner, start, 0);
        // Out of offboard, at the target: settled, but no view is taken. The vehicle
        // is then moved 0.6 rad away (a pilot, or the hold drifted).
        let away = ViewAngles {
            azimuth: start.azimuth + 0.6,
            elevation: start.elevation,
        };
        for k in 0..50 {
            if k == 20 {
                lp.vehicle_mut().at = away;
            }
            lp.cycle(&*clock, clock.now_ns());
            clock.advance(PERIOD_NS);
        }
        assert_eq!(
            lp.counters().views,
            0,
            "a view was taken while not following"
        );
        assert_eq!(lp.counters().not_following_cycles, 50);
        // Azimuth differences, wrapped to (-pi, pi].
        let d_az = |a: f64, b: f64| {
            (a - b + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        };
        let last = *lp.vehicle_mut().sent.last().unwrap();
        assert!(
            d_az(last.angles.azimuth, away.azimuth).abs() < 1e-3,
            "streamed {last:?}, the vehicle is at {away:?}"
        );
        // Following again: the stream leads from where the vehicle is back to the
        // target within the velocity limit (no jump), and the first view is taken
        // there.
        lp.vehicle_mut().following = true;
        let n0 = lp.vehicle_mut().sent.len();
        for _ in 0..400 {
            let sp = lp.vehicle_mut().sent.last().unwrap().angles;
            lp.vehicle_mut().at = sp;
            lp.cycle(&*clock, clock.now_ns());
            clock.advance(PERIOD_NS);
        }
        let sent = &lp.vehicle_mut().sent[n0 - 1..];
        let worst = sent
            .windows(2)
            .map(|w| d_az(w[1].angles.azimuth, w[0].angles.azimuth).abs())
            .fold(0.0, f64::max);
        assert!(worst <= 1.0 * 0.01 + 1e-9, "a step of {worst} rad in 10 ms");
        // The first view is at `start`: the stream went back there.
        assert!(lp.counters().views >= 1, "no view after following again");
    }

    /// Reads the feature map a view hands over, insists it is finite, and stops.
    struct MapReader(EvidenceNeed);

    impl crate::algo::policy::Policy for MapReader {
        fn name(&self) -> &'static str {
            "map-reader"
        }
        fn needs(&self) -> EvidenceNeed {
            self.0
        }
        fn decide(&mut self, s: &ViewState) -> Decision {
            let e = s.evidence.expect("the evidence it needs");
            assert!(e.features.iter().all(|v| v.is_finite()), "a bad map got in");
            Decision::Stop
        }
    }

    #[test]
    fn a_view_whose_feature_map_is_not_finite_is_not_taken_and_is_counted() {
        for need in [EvidenceNeed::MultiTarget, EvidenceNeed::SingleTarget] {
            let rig = Rig::panoptic_hd();
            let at = rig.angles(0);
            let clock = std::rc::Rc::new(ManualClock::new(1_000_000_000));
            let mut slot = Box::new_uninit();
            let obs = Observation::init_in_place(&mut slot);
            obs.people = 1;
            obs.detections[0].feature[0] = 1.0;
            let io = at_rest_io(at, &clock, slot, None, |_| true, true);
            let decisions = InlineDecisions::new(MapReader(need));
            // Budgets of a whole period: an overrun (a cold first cycle on a loaded
            // machine) would hold a cycle and skip a frame this test counts.
            let cfg = LoopConfig {
                stage_budget_us: [10_000; STAGES],
                cycle_budget_us: 10_000,
                ..LoopConfig::default()
            };
            let mut lp = ControlLoop::new(cfg, rig, io, decisions, Jump, at, 0);
            // Every frame is due (a new scene frame at the settled camera); the odd
            // ones carry a NaN or an infinity in both kinds of map.
            for k in 0..40u64 {
                let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][k as usize % 3];
                let v = if k % 2 == 1 { bad } else { 0.0 };
                // SAFETY: initialised above.
                let obs = unsafe { lp.observations.slot.assume_init_mut() };
                obs.image_map[777] = v;
                obs.crop_maps[0][crate::msg::MAP_LEN - 1] = v;
                lp.cycle(&*clock, clock.now_ns());
                clock.advance(PERIOD_NS);
            }
            let c = *lp.counters();
            assert_eq!(
                (c.invalid_feature_maps, c.active_views),
                (20, 20),
                "{need:?}: {c:?}"
            );
            assert_eq!(
                (c.views, c.invalid_observations),
                (20, 0),
                "{need:?}: {c:?}"
            );
            assert!(
                lp.vehicle().sent.iter().all(|s| s.angles == at),
                "the camera never moved on a bad map"
            );
        }
    }

    #[test]
    fn observation_order_drops_repeats_the_past_and_the_future_and_counts_real_gaps() {
        use OrderVerdict::{Accept, Backwards, Duplicate, Future};
        let ok = |lost| Accept {
            lost,
            restart: false,
        };
        let mut o = ObservationOrder::default();
        let h = 1_000;
        assert_eq!(
            o.check(10, 100, 100, h),
            ok(0),
            "the first one sets the order"
        );
        assert_eq!(o.check(10, 200, 200, h), Duplicate);
        assert_eq!(o.check(11, 99, 200, h), Backwards);
        assert_eq!(o.check(12, 1_201, 200, h), Future);
        // 11 was seen (backwards), so nothing was lost.
        assert_eq!(o.check(12, 1_200, 200, h), ok(0), "at the horizon: in time");
        // 13..=15 numbered; 14 seen and dropped (invalid), 13 and 15 never seen.
        o.seen_dropped(1);
        assert_eq!(o.check(16, 1_300, 1_300, h), ok(2));
        assert_eq!(
            o.check(17, 1_300, 1_300, h),
            ok(0),
            "same capture time: in order"
        );
        // Two superseded in the transport: not lost.
        o.seen_dropped(2);
        assert_eq!(o.check(20, 1_400, 1_400, h), ok(0));
        assert_eq!(
            o.check(3, 1_500, 1_500, h),
            Accept {
                lost: 0,
                restart: true
            },
            "numbered from scratch, time moving on: a restarted publisher"
        );
        assert_eq!(o.check(4, 1_500, 1_500, h), ok(0));
        assert_eq!(o.check(u64::MAX, u64::MAX, 0, u64::MAX), ok(u64::MAX - 5));
    }

    #[test]
    fn an_overrun_holds_the_next_cycle_instead_of_deciding() {
        // Cycle 0 overruns (3 ms of telemetry against the 2 ms budget) and has no frame;
        // cycle 1's frame is due (settled, first of an active-view) but held; cycle 2's
        // is taken.
        let (mut lp, clock) = test_loop(|k| k >= 1, Some(Slow::busy(3_000_000)));
        step(&mut lp, &clock);
        assert_eq!(lp.counters().cycle_overruns, 1);
        step(&mut lp, &clock);
        assert_eq!(lp.counters().views, 0, "the cycle after an overrun holds");
        step(&mut lp, &clock);
        assert_eq!(lp.counters().views, 1, "{:?}", lp.counters());
        assert_eq!(lp.counters().cycle_overruns, 1);
    }

    #[test]
    fn an_overrun_of_the_cycles_own_work_is_not_a_host_stall() {
        let (mut lp, clock) = test_loop(|_| false, Some(Slow::busy(3_000_000)));
        step(&mut lp, &clock);
        assert_eq!(lp.counters().cycle_overruns, 1);
        assert_eq!(lp.counters().host_stall_overruns, 0);
    }

    #[test]
    fn a_cycle_stalled_by_the_host_is_held_and_counted_as_a_host_stall() {
        let stall = Slow {
            busy: false,
            real_ns: 3_000_000,
            clock_ns: 3_000_000,
        };
        let (mut lp, clock) = test_loop(|k| k >= 1, Some(stall));
        step(&mut lp, &clock);
        assert_eq!(lp.counters().cycle_overruns, 1);
        assert_eq!(lp.counters().host_stall_overruns, 1);
        step(&mut lp, &clock);
        assert_eq!(lp.counters().views, 0, "the cycle after a stall holds too");
    }

    /// Runs `run` for 3 cycles with a first cycle that takes 10 periods of the loop's
    /// clock (3 ms of real time: so long that a busy cycle stays the loop's own even
    /// if a loaded host stretches its 3 ms of CPU time to 25 ms of real time), checking
    /// steal with a probe that moves during that cycle if `stolen`; returns the
    /// counters. The first cycle misses 10 deadlines.
    fn run_with_a_long_first_cycle_stolen(busy: bool, stolen: bool) -> LoopCounters {
        let slow = Slow {
            busy,
            real_ns: 3_000_000,
            clock_ns: 100_000_000,
        };
        let (mut lp, clock) = test_loop(|_| false, Some(slow));
        let probe = crate::platform::steal::StealProbe::manual();
        lp.check_steal(probe.clone());
        if stolen {
            lp.vehicle_mut().steal = Some(probe);
        }
        lp.run(&*clock, |c| c.cycles >= 3);
        *lp.counters()
    }

    fn run_with_a_long_first_cycle(busy: bool) -> LoopCounters {
        run_with_a_long_first_cycle_stolen(busy, false)
    }

    #[test]
    fn a_deadline_missed_while_the_hypervisor_stole_the_cpu_is_a_steal_miss() {
        // CPU time cannot tell (the stolen time was charged to the thread), the
        // steal count can.
        let c = run_with_a_long_first_cycle_stolen(true, true);
        assert_eq!(c.missed_deadlines, 10, "{c:?}");
        assert_eq!((c.host_stall_misses, c.steal_misses), (0, 10), "{c:?}");
        assert_eq!(c.own_missed_deadlines(), 0);
    }

    #[test]
    fn a_deadline_missed_by_the_cycles_own_work_is_the_loops_own_miss() {
        let c = run_with_a_long_first_cycle(true);
        assert_eq!(c.missed_deadlines, 10, "{c:?}");
        assert_eq!((c.late_start_misses, c.host_stall_misses), (0, 0), "{c:?}");
        assert_eq!((c.steal_misses, c.own_missed_deadlines()), (0, 10), "{c:?}");
    }

    #[test]
    fn a_deadline_missed_while_the_host_stalled_the_cycle_is_a_host_stall_miss() {
        let c = run_with_a_long_first_cycle(false);
        assert_eq!(c.missed_deadlines, 10, "{c:?}");
        assert_eq!((c.late_start_misses, c.host_stall_misses), (0, 10), "{c:?}");
    }

    /// Runs `run` for 3 cycles, the first poll `slow`, with a witness on every CPU
    /// that was not run at all if `vm_stopped`, else ran whenever due.
    fn run_witnessed(slow: Slow, vm_stopped: bool) -> LoopCounters {
        run_witnessed_times(slow, 1, vm_stopped)
    }

    /// As [`run_witnessed`], with the first `times` cycles slow.
    fn run_witnessed_times(slow: Slow, times: u32, vm_stopped: bool) -> LoopCounters {
        let (mut lp, clock) = test_loop(|_| false, Some(slow));
        lp.vehicle.slow_polls = times;
        // Whichever CPU the loop runs on.
        let cpus: Vec<usize> = (0..crate::platform::steal::MAX_CPUS).collect();
        let probe = crate::platform::stall_witness::WitnessProbe::manual(&cpus);
        for &cpu in &cpus {
            let end = if vm_stopped { u64::MAX / 2 } else { 1 };
            probe.record(cpu, 0, end, u64::MAX);
        }
        lp.check_witness(probe);
        lp.run(&*clock, |c| c.cycles >= 3);
        *lp.counters()
    }

    /// 3 ms of CPU time while the loop's clock moves 10 periods: 10 missed deadlines.
    const LONG_BUSY: Slow = Slow {
        busy: true,
        real_ns: 3_000_000,
        clock_ns: 100_000_000,
    };

    #[test]
    fn a_deadline_missed_while_its_cpus_witness_was_not_run_either_is_a_vm_stall_miss() {
        let c = run_witnessed(LONG_BUSY, true);
        assert_eq!(c.missed_deadlines, 10, "{c:?}");
        assert_eq!(
            (c.vm_stall_misses, c.own_missed_deadlines()),
            (10, 0),
            "{c:?}"
        );
        let c = run_witnessed(LONG_BUSY, false);
        assert_eq!(
            (c.vm_stall_misses, c.own_missed_deadlines()),
            (0, 10),
            "{c:?}"
        );
    }

    #[test]
    fn an_overrun_while_its_cpus_witness_was_not_run_either_is_a_vm_stall_overrun() {
        // 3 ms of CPU time against the 2 ms budget, within the period.
        let c = run_witnessed(Slow::busy(3_000_000), true);
        assert_eq!((c.cycle_overruns, c.missed_deadlines), (1, 0), "{c:?}");
        assert_eq!(
            (c.vm_stall_overruns, c.own_cycle_overruns()),
            (1, 0),
            "{c:?}"
        );
        let logged: Vec<_> = c.overrun_log.records().collect();
        assert_eq!(logged.len(), 1, "{c:?}");
        assert_eq!(logged[0].cause, OverrunCause::VmStall);
        // CPU time is read just outside the wall-time marks, on another clock: compare
        // the two with a margin.
        assert!(logged[0].cpu_ns >= 3_000_000, "{logged:?}");
        let stages: u64 = logged[0].stage_ns.iter().map(|&ns| u64::from(ns)).sum();
        assert!(
            stages <= logged[0].wall_ns && stages >= 2_900_000,
            "{logged:?}"
        );
        let c = run_witnessed(Slow::busy(3_000_000), false);
        assert_eq!(
            (c.vm_stall_overruns, c.own_cycle_overruns()),
            (0, 1),
            "{c:?}"
        );
        assert_eq!(c.host_stall_overruns, 0, "{c:?}");
        let causes: Vec<_> = c.overrun_log.records().map(|r| r.cause).collect();
        assert_eq!(causes, [OverrunCause::Own]);
    }

    #[test]
    fn a_host_stall_overrun_records_whether_its_cpus_witness_was_run() {
        // 3 ms asleep in the cycle: CPU time within budget, a host stall either way.
        let asleep = Slow {
            busy: false,
            real_ns: 3_000_000,
            clock_ns: 3_000_000,
        };
        for vm_stopped in [true, false] {
            let c = run_witnessed(asleep, vm_stopped);
            assert_eq!(
                (c.cycle_overruns, c.host_stall_overruns, c.vm_stall_overruns),
                (1, 1, 0),
                "{c:?}"
            );
            let r: Vec<_> = c.overrun_log.records().collect();
            assert_eq!(r[0].cause, OverrunCause::HostStall);
            let not_run = r[0].witness_not_run_ns.expect("the witness's figure");
            if vm_stopped {
                assert!(not_run >= 3_000_000, "{r:?}");
            } else {
                assert_eq!(not_run, 0, "{r:?}");
            }
        }
    }

    #[test]
    fn back_to_back_overruns_are_each_judged_on_their_own_evidence() {
        // Before, a second overrun settled the first one, still waiting, as own.
        let c = run_witnessed_times(Slow::busy(3_000_000), 2, true);
        assert_eq!(c.cycle_overruns, 2, "{c:?}");
        assert_eq!(
            (c.vm_stall_overruns, c.own_cycle_overruns()),
            (2, 0),
            "{c:?}"
        );
        let causes: Vec<_> = c.overrun_log.records().map(|r| r.cause).collect();
        assert_eq!(causes, [OverrunCause::VmStall; 2]);
        let c = run_witnessed_times(Slow::busy(3_000_000), 2, false);
        assert_eq!(
            (c.vm_stall_overruns, c.own_cycle_overruns()),
            (0, 2),
            "{c:?}"
        );
    }

    #[test]
    fn the_overrun_log_keeps_the_newest_records_oldest_first() {
        let mut log = OverrunLog::default();
        assert_eq!(log.records().count(), 0);
        for cycle in 0..OVERRUN_LOG as u64 + 3 {
            log.push(OverrunRecord {
                cycle,
                ..OverrunRecord::default()
            });
        }
        let kept: Vec<u64> = log.records().map(|r| r.cycle).collect();
        assert_eq!(kept, (3..OVERRUN_LOG as u64 + 3).collect::<Vec<_>>());
        log.settle(5, OverrunCause::HostStall, Some(7));
        log.settle(1, OverrunCause::Own, None); // no longer kept: nothing changes
        let causes: Vec<_> = log.records().map(|r| r.cause).collect();
        assert_eq!(causes[2], OverrunCause::HostStall);
        assert_eq!(
            causes
                .iter()
                .filter(|&&c| c == OverrunCause::Pending)
                .count(),
            7
        );
        let json = serde_json::to_value(log).unwrap();
        assert_eq!(json.as_array().unwrap().len(), OVERRUN_LOG);
        assert_eq!(json[0]["cycle"], 3);
        assert_eq!(json[2]["cause"], "host_stall");
        assert_eq!(json[2]["witness_not_run_ns"], 7);
        assert!(json[3]["witness_not_run_ns"].is_null());
    }

    #[test]
    fn stale_observations_hold_the_target_and_are_counted_until_frames_return() {
        // Frames in cycles 0..5, none in 5..300 (2.95 s), then again.
        let (mut lp, clock) = test_loop(|k| !(5..300).contains(&k), None);
        let mut target_at_stale = None;
        for k in 0..320u64 {
            step(&mut lp, &clock);
            let stale = lp.counters().stale_hold_cycles;
            if k < 104 {
                // The 1 s timeout after the last frame (cycle 4) has not passed.
                assert_eq!(stale, 0, "cycle {k}");
            }
            if k == 110 {
                target_at_stale = Some(lp.target);
            }
            if (110..300).contains(&k) {
                assert_eq!(Some(lp.target), target_at_stale, "held at cycle {k}");
            }
        }
        let c = *lp.counters();
        // Stale from 1 s after the last frame until the frames came back.
        assert!((190..=200).contains(&c.stale_hold_cycles), "{c:?}");
        let stale_then = c.stale_hold_cycles;
        step(&mut lp, &clock);
        assert_eq!(lp.counters().stale_hold_cycles, stale_then, "fresh again");
        let sent = &lp.vehicle().sent;
        assert_eq!(
            sent.len() as u64,
            lp.counters().cycles,
            "setpoints streamed while holding"
        );
        assert!(sent.iter().all(|s| s.angles.azimuth.is_finite()));
    }
}
