//! The simulation loop: one thread, absolute deadlines on the injected clock, a fixed
//! physics step and bounded work per wake-up.
//!
//! Each wake-up, in order: read at most [`MAX_DATAGRAMS_PER_WAKE`] datagrams from the
//! non-blocking socket and handle their messages; run the physics steps that are due
//! (at most [`MAX_STEPS_PER_WAKE`]; if the loop fell further behind, the missed steps
//! are skipped and counted, so it never spirals); hand the pose to the camera after
//! every step, and capture the camera's frame when its own frame clock says one is due
//! (frames keep their times, whatever the setpoints do); send the telemetry that is
//! due; sleep until the next step or frame or until a datagram arrives, whichever is
//! first.
//!
//! One thread with a non-blocking socket rather than a receive thread and a queue:
//! everything the firmware touches lives in this thread, so there are no locks and the
//! order "messages, then physics, then telemetry" is the same on every run; the
//! kernel's socket buffer already is the queue, and a datagram wakes the loop, so a
//! message waits only for the work of the wake-up in progress.

use crate::config::SimConfig;
use crate::firmware::Firmware;
use crate::io::transport::UdpTransport;
use crate::vehicle::pose::CameraSink;
use active_pose::platform::clock::{Clock, LoopNs, ScaledClock};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Datagrams read per wake-up at most (a 10,000 frames/s flood needs 50 at 200 Hz).
pub const MAX_DATAGRAMS_PER_WAKE: usize = 256;

/// Physics steps run per wake-up at most.
pub const MAX_STEPS_PER_WAKE: u64 = 50;

/// What the loop counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LoopStats {
    /// Simulated time run, s.
    pub sim_time_s: f64,
    /// Physics steps run.
    pub physics_steps: u64,
    /// Physics steps skipped because the loop fell behind.
    pub skipped_steps: u64,
    /// Wake-ups.
    pub wakeups: u64,
}

/// Sleeps until `deadline_ns`, waking early when a datagram arrives, so that a setpoint
/// is read (and stamped in the record) as it arrives, as an autopilot's MAVLink task
/// does, rather than at the next physics step.
fn sleep_or_read(clock: &ScaledClock, transport: &UdpTransport, deadline_ns: u64) {
    let now = clock.now().get();
    if now >= deadline_ns {
        return;
    }
    let real_ns = ((deadline_ns - now) as f64 / clock.scale()).max(1.0) as u64;
    if !transport.wait_readable(Duration::from_nanos(real_ns)) {
        // Timed out (or could not wait on the socket): sleep out the rest.
        clock.sleep_until(LoopNs::new(deadline_ns));
    }
}

/// Captures the camera's frame if one is due before `before_ns` (one at most: the
/// camera's clock skips the frames a late wake missed rather than bunching them up).
fn capture_due<C: CameraSink>(camera: &mut C, before_ns: u64) {
    if let Some(at) = camera.next_frame_ns().filter(|&at| at < before_ns) {
        camera.on_frame(at);
    }
}

/// Runs the vehicle until `stop` is set; returns the firmware (with its record) and the
/// loop's counters.
pub fn run<C: CameraSink>(
    cfg: &SimConfig,
    clock: &ScaledClock,
    transport: &mut UdpTransport,
    camera: &mut C,
    stop: &AtomicBool,
) -> (Firmware, LoopStats) {
    let boot_ns = clock.now().get();
    let mut firmware = Firmware::new(cfg, boot_ns);
    let step_ns = ((cfg.vehicle.physics_step_s * 1e9).round() as u64).max(1);
    let dt = step_ns as f64 * 1e-9;
    let mut next_step_ns = boot_ns + step_ns;
    let mut stats = LoopStats::default();
    while !stop.load(Ordering::Relaxed) {
        stats.wakeups += 1;
        let now = clock.now().get();
        let mut budget = MAX_DATAGRAMS_PER_WAKE;
        while let Some((header, msg)) = transport.next_message(&mut budget) {
            firmware.handle(now, &header, &msg, transport);
        }
        let now = clock.now().get();
        let mut steps = 0;
        while next_step_ns <= now && steps < MAX_STEPS_PER_WAKE {
            // A frame due before this step sees the pose of the steps before it.
            capture_due(camera, next_step_ns);
            firmware.step(dt, next_step_ns, transport);
            // CAMERA HOOK: the virtual camera sees the pose after every physics step.
            camera.on_tick(next_step_ns, &firmware.pose(next_step_ns));
            next_step_ns += step_ns;
            steps += 1;
        }
        stats.physics_steps += steps;
        if next_step_ns <= now {
            let behind = (now - next_step_ns) / step_ns + 1;
            stats.skipped_steps += behind;
            next_step_ns += behind * step_ns;
        }
        capture_due(camera, now.saturating_add(1));
        firmware.telemetry(now, transport);
        let wake_ns = camera
            .next_frame_ns()
            .map_or(next_step_ns, |f| f.min(next_step_ns));
        sleep_or_read(clock, transport, wake_ns);
    }
    stats.sim_time_s = clock.now().get().saturating_sub(boot_ns) as f64 * 1e-9;
    (firmware, stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::pose::VehiclePose;
    use std::path::Path;

    /// A camera on a 30 fps grid from the first physics step, recording each capture's
    /// frame time and when it was called.
    struct Grid {
        period_ns: u64,
        next: Option<u64>,
        captures: Vec<(u64, u64)>,
        clock: ScaledClock,
    }

    impl CameraSink for Grid {
        fn on_tick(&mut self, now_ns: u64, _: &VehiclePose) {
            self.next.get_or_insert(now_ns);
        }
        fn next_frame_ns(&self) -> Option<u64> {
            self.next
        }
        fn on_frame(&mut self, at_ns: u64) {
            self.captures.push((at_ns, self.clock.now().get()));
            let now = self.clock.now().get();
            let behind = now.saturating_sub(at_ns) / self.period_ns;
            self.next = Some(at_ns + (behind + 1) * self.period_ns);
        }
    }

    #[test]
    fn frames_are_captured_on_the_cameras_own_clock_not_the_physics_steps() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim-gimbal.toml");
        let cfg = SimConfig::load(&path).unwrap();
        let clock = ScaledClock::new(10.0).unwrap();
        let mut transport = UdpTransport::open("udpin:127.0.0.1:0", 1, 4).unwrap();
        let mut camera = Grid {
            period_ns: 33_333_333,
            next: None,
            captures: Vec::new(),
            clock,
        };
        let stop = AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| {
                // 0.5 s of simulated time at time scale 10.
                std::thread::sleep(Duration::from_millis(50));
                stop.store(true, Ordering::Relaxed);
            });
            run(&cfg, &clock, &mut transport, &mut camera, &stop);
        });
        let c = &camera.captures;
        assert!(c.len() >= 3, "{c:?}");
        let first = c[0].0;
        for &(at, called) in c {
            // On the grid (a late wake may skip frames), and never before its time.
            assert!((at - first).is_multiple_of(33_333_333), "{c:?}");
            assert!(called >= at);
        }
        // Not at a physics step: 33.3 ms is no multiple of the 5 ms step.
        assert!(
            c.iter()
                .any(|&(at, _)| !(at - first).is_multiple_of(5_000_000)),
            "{c:?}"
        );
    }
}
