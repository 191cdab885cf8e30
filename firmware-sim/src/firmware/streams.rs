//! The periodic telemetry streams: each one's schedule at its `[telemetry]` rate, and
//! what is sent when it is due.

use super::messages::gimbal_heartbeat;
use super::{Firmware, Outbox};
use crate::config::{TelemetryConfig, VehicleKind};

/// One periodic stream.
#[derive(Clone, Copy, Debug)]
struct Stream {
    period_ns: u64,
    next_ns: u64,
}

impl Stream {
    fn new(hz: f64, start_ns: u64) -> Self {
        Self {
            period_ns: (1e9 / hz) as u64,
            next_ns: start_ns,
        }
    }

    /// Whether the stream is due at `now_ns`; if so, schedules the next one (without
    /// bursting to catch up after a stall).
    fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        self.next_ns += self.period_ns;
        if self.next_ns <= now_ns {
            self.next_ns = now_ns + self.period_ns;
        }
        true
    }
}

/// The schedules of the firmware's streams.
#[derive(Clone, Copy, Debug)]
pub(super) struct Streams {
    heartbeat: Stream,
    gimbal_status: Stream,
    gimbal_attitude: Stream,
    local_position: Stream,
    attitude: Stream,
}

impl Streams {
    /// Each stream at its rate in `t`, all first due at `boot_ns`.
    pub(super) fn new(t: &TelemetryConfig, boot_ns: u64) -> Self {
        Self {
            heartbeat: Stream::new(t.heartbeat_hz, boot_ns),
            gimbal_status: Stream::new(t.gimbal_manager_status_hz, boot_ns),
            gimbal_attitude: Stream::new(t.gimbal_attitude_hz, boot_ns),
            local_position: Stream::new(t.local_position_hz, boot_ns),
            attitude: Stream::new(t.attitude_hz, boot_ns),
        }
    }
}

impl Firmware {
    /// Sends every telemetry stream that is due at simulated time `now_ns`.
    pub fn telemetry(&mut self, now_ns: u64, out: &mut impl Outbox) {
        let (_, ap, gc) = self.ids();
        let pose = self.pose(now_ns);
        if self.streams.heartbeat.due(now_ns) {
            out.send(ap, &self.autopilot_heartbeat());
            out.send(gc, &gimbal_heartbeat());
        }
        if self.streams.gimbal_status.due(now_ns) {
            let manager = self.cfg.mavlink.manager_component();
            out.send(manager, &self.gimbal_manager_status(now_ns));
        }
        if self.streams.gimbal_attitude.due(now_ns) {
            out.send(gc, &self.gimbal_attitude_status(&pose));
        }
        if pose.kind == VehicleKind::Drone {
            if self.streams.local_position.due(now_ns) {
                out.send(ap, &self.local_position_ned(&pose));
            }
            if self.streams.attitude.due(now_ns) {
                out.send(ap, &self.attitude_message(&pose));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_fixtures::*;

    #[test]
    fn telemetry_streams_at_the_configured_rates() {
        let mut fw = firmware("sim-drone.toml");
        let mut out = Sent::default();
        for i in 0..=200 {
            fw.telemetry(i * 5_000_000, &mut out); // 1 s at 200 Hz
        }
        let count = |name: &str, comp: u8| {
            out.0
                .iter()
                .filter(|(c, m)| *c == comp && mavlink::Message::message_name(m) == name)
                .count()
        };
        assert_eq!(count("HEARTBEAT", 1), 2); // at t = 0 and t = 1 s
        assert_eq!(count("HEARTBEAT", 154), 2);
        assert_eq!(count("GIMBAL_DEVICE_ATTITUDE_STATUS", 154), 11);
        assert_eq!(count("GIMBAL_MANAGER_STATUS", 154), 3);
        assert_eq!(count("LOCAL_POSITION_NED", 1), 51);
        assert_eq!(count("ATTITUDE", 1), 51);
    }
}
