//! The loop's settings (the `[loop]` table of the controller config) and their checks.

use crate::msg::{MAX_VIEWS, STAGES};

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
    /// Lock the deadlines' phase to the camera's frame clock when its frame interval is
    /// a whole number of periods (or the period a whole number of intervals): a
    /// deadline lands `frame_lock_margin_us` after a frame's expected publication, so
    /// the setpoint that follows a frame does not wait for the period.
    pub frame_lock: bool,
    /// Where the locked deadline falls after a frame's expected publication (the
    /// recent frames' 99th percentile of capture -> publish), us, 0..=the period.
    pub frame_lock_margin_us: u32,
    /// The most a deadline moves per cycle while locking, as a fraction of the period,
    /// (0, 0.1]: every period stays within this of the configured one.
    pub frame_lock_max_slew: f64,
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
            frame_lock: true,
            frame_lock_margin_us: 250,
            frame_lock_max_slew: 0.02,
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
    /// The settle tolerance of `settle_angle_rad` and `settle_rate_rad_s`.
    pub fn settle(&self) -> crate::algo::motion::Settle {
        crate::algo::motion::Settle {
            angle_rad: self.settle_angle_rad,
            rate_rad_s: self.settle_rate_rad_s,
        }
    }

    /// The frame lock's settings.
    pub fn phase(&self) -> crate::rt::control_loop::phase::PhaseSettings {
        crate::rt::control_loop::phase::PhaseSettings {
            enabled: self.frame_lock,
            period_ns: (1e9 / self.rate_hz) as u64,
            margin_ns: u64::from(self.frame_lock_margin_us) * 1000,
            max_slew_ns: ((1e9 / self.rate_hz) * self.frame_lock_max_slew) as u64,
        }
    }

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
        if f64::from(self.frame_lock_margin_us) > period_us {
            return err(
                "frame_lock_margin_us",
                f64::from(self.frame_lock_margin_us),
                "0..=the period",
            );
        }
        if !(self.frame_lock_max_slew > 0.0 && self.frame_lock_max_slew <= 0.1) {
            return err(
                "frame_lock_max_slew",
                self.frame_lock_max_slew,
                "(0, 0.1] of the period",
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
