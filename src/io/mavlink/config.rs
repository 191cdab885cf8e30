//! The `[mavlink]` settings of the controller ([`LinkConfig`]), their validation, and
//! the ids the link talks with ([`LinkIds`]).
//!
//! By default the controller is an onboard companion of vehicle 1: it uses the
//! vehicle's system id (1) with component `MAV_COMP_ID_ONBOARD_COMPUTER` (191), as the
//! MAVLink microservices recommend for companion computers (255 is the usual ground
//! station system id; a second ground station should pick its own pair).

use super::queues::RX_QUEUE_CAPACITY;
use super::signing::{SigningError, SigningMode, SigningSettings};
use super::transport::serial_device;
use mavlink::dialects::common::MavComponent;
use std::path::{Path, PathBuf};

/// The `[mavlink]` settings of the controller.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Where the vehicle is. `udpout:HOST:PORT` sends to the vehicle from an ephemeral
    /// port (default `udpout:127.0.0.1:14580`, firmware-sim's default);
    /// `udpin:ADDR:PORT` listens and answers the last sender (PX4 SITL's offboard
    /// port is `udpin:0.0.0.0:14540`); `udpbcast:ADDR:PORT` broadcasts;
    /// `serial:DEVICE:BAUD`, e.g. `serial:/dev/ttyACM0:921600`.
    pub endpoint: String,
    /// Our system id, 1-255. Default 1: an onboard companion shares the vehicle's id.
    pub system_id: u8,
    /// Our component id, 1-255. Default 191 (`MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The vehicle's system id, 1-255. Default 1. Messages from other systems are
    /// dropped and counted.
    pub target_system: u8,
    /// The autopilot's component id, 1-255. Default 1 (`MAV_COMP_ID_AUTOPILOT1`).
    pub target_component: u8,
    /// The gimbal manager's component id, 1-255: where gimbal commands and setpoints
    /// go. Default unset: the manager is discovered (asked of the autopilot and of
    /// component 154; see [`choose_gimbal_manager`](super::choose_gimbal_manager)).
    /// When set, only that component is asked and used.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gimbal_component: Option<u8>,
    /// The gimbal device's component id, 1-255: the sender of
    /// GIMBAL_DEVICE_ATTITUDE_STATUS. Default 154 (`MAV_COMP_ID_GIMBAL`).
    pub gimbal_device_component: u8,
    /// T_hb, seconds, in (0, 60]: a vehicle whose autopilot HEARTBEAT is older than this
    /// is considered lost (stop streaming, report). Default 3 s.
    pub heartbeat_timeout_s: f64,
    /// Most received messages one [`MavlinkLink::poll`](super::MavlinkLink::poll) (one
    /// control cycle) applies, 1..=[`RX_QUEUE_CAPACITY`]. The rest wait in the queue for
    /// the next cycle and are counted
    /// ([`LinkCounters::deferred`](super::LinkCounters::deferred)), so a flood of frames
    /// that pass the id filter cannot stretch a cycle. Default 64 (a vehicle sends about
    /// 150 messages a second; at 100 Hz that is 2 a cycle).
    pub max_messages_per_poll: usize,
    /// MAVLink 2 signing (see [`crate::io::mavlink::signing`]): `off` (default), `sign`
    /// (sign what we send, accept unsigned frames, reject badly signed ones) or `require`
    /// (also reject unsigned frames), on UDP and serial endpoints alike.
    pub signing: SigningMode,
    /// The signing key file (64 hex digits or `passphrase:TEXT`, owner-only
    /// permissions), needed unless `signing = "off"`. A relative path is relative to the
    /// working directory.
    pub signing_key: Option<PathBuf>,
    /// Our link id in the signatures we send, 0-255. Default 0.
    pub signing_link_id: u8,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            endpoint: "udpout:127.0.0.1:14580".to_string(),
            system_id: 1,
            component_id: MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8,
            target_system: 1,
            target_component: MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8,
            gimbal_component: None,
            gimbal_device_component: MavComponent::MAV_COMP_ID_GIMBAL as u8,
            heartbeat_timeout_s: 3.0,
            max_messages_per_poll: 64,
            signing: SigningMode::Off,
            signing_key: None,
            signing_link_id: 0,
        }
    }
}

/// A [`LinkConfig`] value outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("mavlink.{key} = {value}: expected {expected}")]
pub struct LinkConfigError {
    /// The key, e.g. `component_id`.
    pub key: &'static str,
    /// The offending value as written.
    pub value: String,
    /// What would have been accepted.
    pub expected: &'static str,
}

impl LinkConfig {
    /// Checks every value; the first bad one is reported.
    pub fn validate(&self) -> Result<(), LinkConfigError> {
        let scheme = self.endpoint.split_once(':').map(|(s, _)| s);
        if !matches!(scheme, Some("udpin" | "udpout" | "udpbcast" | "serial"))
            || self.endpoint.split(':').count() < 3
        {
            return Err(LinkConfigError {
                key: "endpoint",
                value: format!("{:?}", self.endpoint),
                expected: "udpin:ADDR:PORT, udpout:HOST:PORT, udpbcast:ADDR:PORT or serial:DEVICE:BAUD",
            });
        }
        if scheme == Some("serial") && serial_device(&self.endpoint).is_none() {
            return Err(LinkConfigError {
                key: "endpoint",
                value: format!("{:?}", self.endpoint),
                expected: "serial:DEVICE:BAUD with a baud rate in 1..=4294967295",
            });
        }
        let ids = [
            ("system_id", self.system_id),
            ("component_id", self.component_id),
            ("target_system", self.target_system),
            ("target_component", self.target_component),
            ("gimbal_component", self.gimbal_component.unwrap_or(1)),
            ("gimbal_device_component", self.gimbal_device_component),
        ];
        for (key, id) in ids {
            if id == 0 {
                return Err(LinkConfigError {
                    key,
                    value: "0".to_string(),
                    expected: "an id in 1..=255 (0 is the broadcast address)",
                });
            }
        }
        if self.system_id == self.target_system
            && [
                self.target_component,
                self.gimbal_component.unwrap_or(self.target_component),
                self.gimbal_device_component,
            ]
            .contains(&self.component_id)
        {
            return Err(LinkConfigError {
                key: "component_id",
                value: self.component_id.to_string(),
                expected: "a component id not used by the vehicle's own components",
            });
        }
        if !(self.heartbeat_timeout_s.is_finite()
            && self.heartbeat_timeout_s > 0.0
            && self.heartbeat_timeout_s <= 60.0)
        {
            return Err(LinkConfigError {
                key: "heartbeat_timeout_s",
                value: self.heartbeat_timeout_s.to_string(),
                expected: "seconds in (0, 60]",
            });
        }
        if !(1..=RX_QUEUE_CAPACITY).contains(&self.max_messages_per_poll) {
            return Err(LinkConfigError {
                key: "max_messages_per_poll",
                value: self.max_messages_per_poll.to_string(),
                expected: "a count in 1..=511 (the receive queue's capacity)",
            });
        }
        if self.signing != SigningMode::Off && self.signing_key.is_none() {
            return Err(LinkConfigError {
                key: "signing_key",
                value: "(missing)".to_string(),
                expected: "a key file when signing is \"sign\" or \"require\"",
            });
        }
        Ok(())
    }

    /// Loads the signing key named by `signing_key` (None when signing is off).
    pub fn signing_settings(&self) -> Result<Option<SigningSettings>, SigningError> {
        let key = self.signing_key.as_deref().unwrap_or(Path::new(""));
        SigningSettings::load(self.signing, key, self.signing_link_id)
    }

    /// T_hb in nanoseconds.
    pub fn heartbeat_timeout_ns(&self) -> u64 {
        (self.heartbeat_timeout_s * 1e9) as u64
    }

    /// The ids this configuration talks with.
    pub fn ids(&self) -> LinkIds {
        LinkIds {
            own_system: self.system_id,
            own_component: self.component_id,
            vehicle_system: self.target_system,
            autopilot_component: self.target_component,
            gimbal_manager_component: self.gimbal_component.unwrap_or(0),
            gimbal_device_component: self.gimbal_device_component,
        }
    }
}

/// Who we are and which components of which vehicle we listen to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinkIds {
    /// Our system id.
    pub own_system: u8,
    /// Our component id.
    pub own_component: u8,
    /// The vehicle's system id.
    pub vehicle_system: u8,
    /// The autopilot's component id.
    pub autopilot_component: u8,
    /// The gimbal manager's component id; 0 until discovered.
    pub gimbal_manager_component: u8,
    /// The gimbal device's component id.
    pub gimbal_device_component: u8,
}

impl LinkIds {
    pub(super) fn is_vehicle_component(&self, component: u8) -> bool {
        component == self.autopilot_component
            || (component == self.gimbal_manager_component && component != 0)
            || component == self.gimbal_device_component
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::mavlink::MavlinkLink;

    #[test]
    fn default_config_is_a_companion_of_vehicle_1_and_valid() {
        let c = LinkConfig::default();
        assert_eq!((c.system_id, c.component_id), (1, 191));
        assert_eq!(
            (c.target_system, c.target_component, c.gimbal_component),
            (1, 1, None)
        );
        assert_eq!(c.ids().gimbal_manager_component, 0, "discovered");
        assert_eq!(c.heartbeat_timeout_ns(), 3_000_000_000);
        c.validate().unwrap();
    }

    #[test]
    fn config_rejects_each_bad_value_by_key() {
        type Mutation = fn(&mut LinkConfig);
        let cases: [(Mutation, &str); 8] = [
            (|c| c.endpoint = "tcp:1.2.3.4:5".into(), "endpoint"),
            (|c| c.endpoint = "udpout:nohostport".into(), "endpoint"),
            (
                |c| c.endpoint = "serial:/dev/ttyACM0:fast".into(),
                "endpoint",
            ),
            (|c| c.endpoint = "serial:/dev/ttyACM0:0".into(), "endpoint"),
            (|c| c.system_id = 0, "system_id"),
            (|c| c.gimbal_component = Some(0), "gimbal_component"),
            (|c| c.component_id = 154, "component_id"),
            (|c| c.heartbeat_timeout_s = f64::NAN, "heartbeat_timeout_s"),
        ];
        for (mutate, key) in cases {
            let mut c = LinkConfig::default();
            mutate(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.key, key, "{e}");
            assert!(
                e.to_string().starts_with(&format!("mavlink.{key} = ")),
                "{e}"
            );
        }
    }

    #[test]
    fn config_parses_from_toml_and_refuses_unknown_keys() {
        let c: LinkConfig = toml::from_str("endpoint = \"serial:/dev/ttyACM0:921600\"\n").unwrap();
        assert_eq!(c.endpoint, "serial:/dev/ttyACM0:921600");
        assert_eq!((c.gimbal_device_component, c.gimbal_component), (154, None));
        c.validate().unwrap();
        let c: LinkConfig = toml::from_str("gimbal_component = 1\n").unwrap();
        assert_eq!(c.ids().gimbal_manager_component, 1);
        assert!(toml::from_str::<LinkConfig>("sysid = 3\n").is_err());
    }

    #[test]
    fn signing_needs_a_key_file_on_any_endpoint() {
        let mut c = LinkConfig {
            signing: SigningMode::Require,
            ..LinkConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "signing_key");
        c.signing_key = Some("k".into());
        assert!(c.validate().is_ok());
        // Serial endpoints sign and check signatures as UDP ones do.
        c.endpoint = "serial:/dev/ttyACM0:921600".into();
        assert!(c.validate().is_ok());
        // A missing key file is reported when the link opens, naming the file.
        let c = LinkConfig {
            signing: SigningMode::Sign,
            signing_key: Some("/nonexistent/ap.key".into()),
            ..LinkConfig::default()
        };
        let msg = MavlinkLink::open(&c).err().unwrap().to_string();
        assert!(
            msg.contains("/nonexistent/ap.key") && msg.contains("signing = \"sign\""),
            "{msg}"
        );
    }
}
