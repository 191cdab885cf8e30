//! Gimbal manager discovery: GIMBAL_MANAGER_INFORMATION is asked of the autopilot and
//! of the gimbal component and accepted from any component of the vehicle (as MAVSDK
//! takes it); [`choose_gimbal_manager`] picks the manager of the configured device.

use super::vehicle_state::GimbalManagerInfo;

/// Most gimbal managers remembered while discovering (further ones are ignored).
pub const MAX_GIMBAL_MANAGERS: usize = 4;

/// The gimbal managers heard from, one entry per component (the latest information).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GimbalManagers {
    heard: [Option<GimbalManagerInfo>; MAX_GIMBAL_MANAGERS],
}

impl GimbalManagers {
    /// Remembers `info`, replacing an earlier one of the same component.
    pub fn record(&mut self, info: GimbalManagerInfo) {
        let slot = self
            .heard
            .iter()
            .position(|h| h.is_some_and(|h| h.component == info.component))
            .or_else(|| self.heard.iter().position(Option::is_none));
        if let Some(i) = slot {
            self.heard[i] = Some(info);
        }
    }

    /// The information of the manager at `component`, if it was heard from.
    pub fn get(&self, component: u8) -> Option<GimbalManagerInfo> {
        self.iter().find(|h| h.component == component).copied()
    }

    /// The managers heard from, in the order first heard.
    pub fn iter(&self) -> impl Iterator<Item = &GimbalManagerInfo> {
        self.heard.iter().flatten()
    }

    /// How many managers were heard from.
    pub fn len(&self) -> usize {
        self.iter().count()
    }

    /// Whether none was.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// "component 1 (gimbal device 154), component 154 (gimbal device 154)".
    fn describe<'a>(found: impl Iterator<Item = &'a GimbalManagerInfo>) -> String {
        found
            .map(|h| {
                format!(
                    "component {} (gimbal device {})",
                    h.component, h.gimbal_device_id
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Why no gimbal manager could be chosen.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ManagerChoiceError {
    /// Nobody sent GIMBAL_MANAGER_INFORMATION.
    #[error("no gimbal manager answered")]
    NoManager,
    /// Several managers, none for the configured device.
    #[error(
        "gimbal managers {found} answered, none for gimbal device {device} ([mavlink] gimbal_device_component): set [mavlink] gimbal_component to the one to use"
    )]
    NoneForDevice {
        /// The configured gimbal device id.
        device: u8,
        /// The managers heard from.
        found: String,
    },
    /// Several managers for the configured device, none of them the autopilot.
    #[error(
        "gimbal managers {found} all drive gimbal device {device}: set [mavlink] gimbal_component to the one to use"
    )]
    Ambiguous {
        /// The configured gimbal device id.
        device: u8,
        /// The matching managers.
        found: String,
    },
}

/// Picks the gimbal manager to command: the only one heard from; else the one whose
/// `gimbal_device_id` is `device`; of several such, the autopilot's (at `autopilot`:
/// PX4 and ArduPilot manage the device themselves). Anything else is an error naming
/// the managers.
pub fn choose_gimbal_manager(
    heard: &GimbalManagers,
    device: u8,
    autopilot: u8,
) -> Result<GimbalManagerInfo, ManagerChoiceError> {
    let mut all = heard.iter();
    match (all.next(), all.next()) {
        (None, _) => return Err(ManagerChoiceError::NoManager),
        (Some(only), None) => return Ok(*only),
        _ => {}
    }
    let matching = || heard.iter().filter(|h| h.gimbal_device_id == device);
    match matching().count() {
        0 => Err(ManagerChoiceError::NoneForDevice {
            device,
            found: GimbalManagers::describe(heard.iter()),
        }),
        1 => Ok(*matching().next().expect("one match")),
        _ => matching()
            .find(|h| h.component == autopilot)
            .copied()
            .ok_or_else(|| ManagerChoiceError::Ambiguous {
                device,
                found: GimbalManagers::describe(matching()),
            }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::GimbalManagerCapFlags;

    fn manager(component: u8, gimbal_device_id: u8) -> GimbalManagerInfo {
        GimbalManagerInfo {
            received_ns: 0,
            component,
            cap_flags: GimbalManagerCapFlags::empty(),
            pitch_min_rad: -1.0,
            pitch_max_rad: 1.0,
            yaw_min_rad: -3.0,
            yaw_max_rad: 3.0,
            gimbal_device_id,
        }
    }

    fn heard(managers: &[GimbalManagerInfo]) -> GimbalManagers {
        let mut h = GimbalManagers::default();
        for m in managers {
            h.record(*m);
        }
        h
    }

    #[test]
    fn the_only_manager_is_chosen_whatever_device_it_names() {
        // ArduPilot names its mount instance (1) rather than the device's component.
        let h = heard(&[manager(1, 1)]);
        assert_eq!(choose_gimbal_manager(&h, 154, 1).unwrap().component, 1);
        let h = heard(&[manager(154, 154)]);
        assert_eq!(choose_gimbal_manager(&h, 154, 1).unwrap().component, 154);
        assert_eq!(
            choose_gimbal_manager(&GimbalManagers::default(), 154, 1),
            Err(ManagerChoiceError::NoManager)
        );
    }

    #[test]
    fn of_several_the_manager_of_the_configured_device_then_the_autopilot_wins() {
        let h = heard(&[manager(1, 1), manager(154, 154)]);
        assert_eq!(choose_gimbal_manager(&h, 154, 1).unwrap().component, 154);
        assert_eq!(choose_gimbal_manager(&h, 1, 1).unwrap().component, 1);
        let h = heard(&[manager(154, 154), manager(1, 154)]);
        assert_eq!(choose_gimbal_manager(&h, 154, 1).unwrap().component, 1);
    }

    #[test]
    fn no_or_several_matches_name_the_managers() {
        let h = heard(&[manager(1, 1), manager(154, 154)]);
        let e = choose_gimbal_manager(&h, 155, 1).unwrap_err().to_string();
        assert!(
            e.contains("component 1 (gimbal device 1), component 154 (gimbal device 154)")
                && e.contains("none for gimbal device 155")
                && e.contains("gimbal_component"),
            "{e}"
        );
        let h = heard(&[manager(154, 154), manager(200, 154)]);
        let e = choose_gimbal_manager(&h, 154, 1).unwrap_err();
        assert!(matches!(e, ManagerChoiceError::Ambiguous { .. }), "{e}");
        assert!(e.to_string().contains("component 154") && e.to_string().contains("component 200"));
    }

    #[test]
    fn managers_are_remembered_once_each_up_to_the_capacity() {
        let mut h = heard(&[manager(1, 1), manager(154, 154)]);
        let mut again = manager(1, 1);
        again.yaw_max_rad = 2.0;
        h.record(again);
        assert_eq!(h.len(), 2);
        assert_eq!(h.get(1).unwrap().yaw_max_rad, 2.0);
        for c in 10..20 {
            h.record(manager(c, c));
        }
        assert_eq!(h.len(), MAX_GIMBAL_MANAGERS);
        assert!(h.get(154).is_some() && h.get(19).is_none());
    }
}
