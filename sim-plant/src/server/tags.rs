//! The plant's tags: what each one is, its data type, whether clients may write it, and its
//! string identifier in the plant namespace (configurable, defaults below).
//!
//! Node ids are `ns=<index of the plant namespace URI>;s=<identifier>`; with the default
//! server set-up the plant namespace is index 2 (0 is OPC UA's, 1 the server's own), so the
//! default pH tag is `ns=2;s=Raceway.pH_S2`. The list is in `config/sim-plant.toml`.

use serde::Deserialize;

/// Namespace URI of the plant tags unless the config names another.
pub const DEFAULT_NAMESPACE_URI: &str = "urn:phagent:sim-plant:raceway";

/// Data type of a tag's value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TagType {
    /// IEEE double.
    Double,
    /// IEEE single (a PLC's REAL).
    Float,
    /// Signed 16-bit integer (a PLC's INT).
    Int16,
    /// Boolean.
    Boolean,
    /// Unsigned 64-bit integer.
    UInt64,
    /// OPC UA DateTime (UTC).
    DateTime,
    /// String.
    String,
}

/// Every tag the server serves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Tag {
    /// pH at the controlled point (end of the channel, S2).
    PhS2,
    /// pH after the sump (S1).
    PhS1,
    /// Dissolved oxygen at S2, % of air saturation.
    DissolvedOxygenS2Percent,
    /// Culture temperature, °C.
    CultureTemperatureC,
    /// Global irradiance, W/m².
    IrradianceWM2,
    /// Air flow into the sump, L/min.
    AirFlowLMin,
    /// Dilution flow, L/min.
    DilutionFlowLMin,
    /// Measured CO2 flow, L/min.
    Co2FlowLMin,
    /// Culture level (depth), m.
    LevelM,
    /// Remote CO2 flow setpoint, L/min (writable).
    Co2SetpointLMin,
    /// Controller heartbeat (writable).
    Heartbeat,
    /// Whether the PLC's local PI drives the CO2 valve.
    PlcLocalControl,
    /// Plant clock (UTC).
    PlantClock,
    /// The controller's mode, written by the daemon: `idle`, `agent`, `pid` or `fallback`.
    ControllerMode,
    /// Version of the policy the controller runs, written by the daemon.
    PolicyVersion,
    /// The controller's last reason to fall back, written by the daemon.
    LastFallbackReason,
}

impl Tag {
    /// Every tag, in the order of the config and of the address space.
    pub const ALL: [Tag; 16] = [
        Tag::PhS2,
        Tag::PhS1,
        Tag::DissolvedOxygenS2Percent,
        Tag::CultureTemperatureC,
        Tag::IrradianceWM2,
        Tag::AirFlowLMin,
        Tag::DilutionFlowLMin,
        Tag::Co2FlowLMin,
        Tag::LevelM,
        Tag::Co2SetpointLMin,
        Tag::Heartbeat,
        Tag::PlcLocalControl,
        Tag::PlantClock,
        Tag::ControllerMode,
        Tag::PolicyVersion,
        Tag::LastFallbackReason,
    ];

    /// The measurement tags (an instrument reading each): the tags faults act on.
    pub const MEASUREMENTS: [Tag; 9] = [
        Tag::PhS2,
        Tag::PhS1,
        Tag::DissolvedOxygenS2Percent,
        Tag::CultureTemperatureC,
        Tag::IrradianceWM2,
        Tag::AirFlowLMin,
        Tag::DilutionFlowLMin,
        Tag::Co2FlowLMin,
        Tag::LevelM,
    ];

    /// The tag whose config key is `key`.
    pub fn from_key(key: &str) -> Option<Tag> {
        Tag::ALL.into_iter().find(|t| t.key() == key)
    }

    /// The instrument behind a measurement tag.
    pub fn channel(self) -> Option<crate::sensors::Channel> {
        use crate::sensors::Channel;
        match self {
            Tag::PhS2 => Some(Channel::PhS2),
            Tag::PhS1 => Some(Channel::PhS1),
            Tag::DissolvedOxygenS2Percent => Some(Channel::DoS2),
            Tag::CultureTemperatureC => Some(Channel::CultureTemperature),
            Tag::IrradianceWM2 => Some(Channel::Irradiance),
            Tag::AirFlowLMin => Some(Channel::AirFlow),
            Tag::DilutionFlowLMin => Some(Channel::DilutionFlow),
            Tag::Co2FlowLMin => Some(Channel::Co2Flow),
            Tag::LevelM => Some(Channel::Depth),
            _ => None,
        }
    }

    /// The config key of the tag (`[tags]`).
    pub fn key(self) -> &'static str {
        match self {
            Tag::PhS2 => "ph_s2",
            Tag::PhS1 => "ph_s1",
            Tag::DissolvedOxygenS2Percent => "dissolved_oxygen_s2_percent",
            Tag::CultureTemperatureC => "culture_temperature_c",
            Tag::IrradianceWM2 => "irradiance_w_m2",
            Tag::AirFlowLMin => "air_flow_l_min",
            Tag::DilutionFlowLMin => "dilution_flow_l_min",
            Tag::Co2FlowLMin => "co2_flow_l_min",
            Tag::LevelM => "level_m",
            Tag::Co2SetpointLMin => "co2_setpoint_l_min",
            Tag::Heartbeat => "heartbeat",
            Tag::PlcLocalControl => "plc_local_control",
            Tag::PlantClock => "plant_clock",
            Tag::ControllerMode => "controller_mode",
            Tag::PolicyVersion => "policy_version",
            Tag::LastFallbackReason => "last_fallback_reason",
        }
    }

    /// The data type of its value; with `plc_types`, the numbers a PLC serves (REAL, INT).
    pub fn data_type(self, plc_types: bool) -> TagType {
        match (self, plc_types) {
            (Tag::Heartbeat, false) => TagType::UInt64,
            (Tag::Heartbeat, true) => TagType::Int16,
            (Tag::PlcLocalControl, _) => TagType::Boolean,
            (Tag::PlantClock, _) => TagType::DateTime,
            (Tag::ControllerMode | Tag::PolicyVersion | Tag::LastFallbackReason, _) => {
                TagType::String
            }
            (_, false) => TagType::Double,
            (_, true) => TagType::Float,
        }
    }

    /// Whether clients may write it.
    pub fn writable(self) -> bool {
        matches!(
            self,
            Tag::Co2SetpointLMin
                | Tag::Heartbeat
                | Tag::ControllerMode
                | Tag::PolicyVersion
                | Tag::LastFallbackReason
        )
    }

    /// A display name with the unit.
    pub fn display_name(self) -> &'static str {
        match self {
            Tag::PhS2 => "pH at S2 (controlled point)",
            Tag::PhS1 => "pH at S1 (after the sump)",
            Tag::DissolvedOxygenS2Percent => "Dissolved oxygen at S2, % sat",
            Tag::CultureTemperatureC => "Culture temperature, degC",
            Tag::IrradianceWM2 => "Global irradiance, W/m2",
            Tag::AirFlowLMin => "Air flow, L/min",
            Tag::DilutionFlowLMin => "Dilution flow, L/min",
            Tag::Co2FlowLMin => "Measured CO2 flow, L/min",
            Tag::LevelM => "Culture level, m",
            Tag::Co2SetpointLMin => "CO2 flow setpoint, L/min",
            Tag::Heartbeat => "Controller heartbeat",
            Tag::PlcLocalControl => "PLC local control active",
            Tag::PlantClock => "Plant clock (UTC)",
            Tag::ControllerMode => "Controller mode (idle/agent/pid/fallback)",
            Tag::PolicyVersion => "Controller policy version",
            Tag::LastFallbackReason => "Controller's last fallback reason",
        }
    }
}

impl std::fmt::Display for Tag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}

/// `[tags]`: the string identifier of every tag in the plant namespace.
#[derive(Clone, Debug, PartialEq, Eq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TagIds {
    /// [`Tag::PhS2`].
    pub ph_s2: String,
    /// [`Tag::PhS1`].
    pub ph_s1: String,
    /// [`Tag::DissolvedOxygenS2Percent`].
    pub dissolved_oxygen_s2_percent: String,
    /// [`Tag::CultureTemperatureC`].
    pub culture_temperature_c: String,
    /// [`Tag::IrradianceWM2`].
    pub irradiance_w_m2: String,
    /// [`Tag::AirFlowLMin`].
    pub air_flow_l_min: String,
    /// [`Tag::DilutionFlowLMin`].
    pub dilution_flow_l_min: String,
    /// [`Tag::Co2FlowLMin`].
    pub co2_flow_l_min: String,
    /// [`Tag::LevelM`].
    pub level_m: String,
    /// [`Tag::Co2SetpointLMin`].
    pub co2_setpoint_l_min: String,
    /// [`Tag::Heartbeat`].
    pub heartbeat: String,
    /// [`Tag::PlcLocalControl`].
    pub plc_local_control: String,
    /// [`Tag::PlantClock`].
    pub plant_clock: String,
    /// [`Tag::ControllerMode`].
    pub controller_mode: String,
    /// [`Tag::PolicyVersion`].
    pub policy_version: String,
    /// [`Tag::LastFallbackReason`].
    pub last_fallback_reason: String,
}

impl Default for TagIds {
    fn default() -> Self {
        TagIds {
            ph_s2: "Raceway.pH_S2".into(),
            ph_s1: "Raceway.pH_S1".into(),
            dissolved_oxygen_s2_percent: "Raceway.DO_S2_percent".into(),
            culture_temperature_c: "Raceway.CultureTemperature_C".into(),
            irradiance_w_m2: "Raceway.Irradiance_W_m2".into(),
            air_flow_l_min: "Raceway.AirFlow_L_min".into(),
            dilution_flow_l_min: "Raceway.DilutionFlow_L_min".into(),
            co2_flow_l_min: "Raceway.CO2Flow_L_min".into(),
            level_m: "Raceway.Level_m".into(),
            co2_setpoint_l_min: "Raceway.CO2Setpoint_L_min".into(),
            heartbeat: "Raceway.Heartbeat".into(),
            plc_local_control: "Raceway.PlcLocalControl".into(),
            plant_clock: "Raceway.PlantClock".into(),
            controller_mode: "Raceway.ControllerMode".into(),
            policy_version: "Raceway.PolicyVersion".into(),
            last_fallback_reason: "Raceway.LastFallbackReason".into(),
        }
    }
}

impl TagIds {
    /// The identifier of `tag`.
    pub fn get(&self, tag: Tag) -> &str {
        match tag {
            Tag::PhS2 => &self.ph_s2,
            Tag::PhS1 => &self.ph_s1,
            Tag::DissolvedOxygenS2Percent => &self.dissolved_oxygen_s2_percent,
            Tag::CultureTemperatureC => &self.culture_temperature_c,
            Tag::IrradianceWM2 => &self.irradiance_w_m2,
            Tag::AirFlowLMin => &self.air_flow_l_min,
            Tag::DilutionFlowLMin => &self.dilution_flow_l_min,
            Tag::Co2FlowLMin => &self.co2_flow_l_min,
            Tag::LevelM => &self.level_m,
            Tag::Co2SetpointLMin => &self.co2_setpoint_l_min,
            Tag::Heartbeat => &self.heartbeat,
            Tag::PlcLocalControl => &self.plc_local_control,
            Tag::PlantClock => &self.plant_clock,
            Tag::ControllerMode => &self.controller_mode,
            Tag::PolicyVersion => &self.policy_version,
            Tag::LastFallbackReason => &self.last_fallback_reason,
        }
    }

    /// Problems: empty or duplicated identifiers, with their keys.
    pub fn validate(&self) -> Vec<String> {
        let mut problems = Vec::new();
        let mut seen = std::collections::BTreeMap::new();
        for tag in Tag::ALL {
            let id = self.get(tag);
            if id.trim().is_empty() {
                problems.push(format!("tags.{}: must not be empty", tag.key()));
            } else if let Some(other) = seen.insert(id.to_string(), tag) {
                problems.push(format!(
                    "tags.{}: value {id:?} is duplicated (also tags.{})",
                    tag.key(),
                    other.key()
                ));
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_setpoint_the_heartbeat_and_the_controller_status_are_writable() {
        let writable: Vec<Tag> = Tag::ALL.into_iter().filter(|t| t.writable()).collect();
        assert_eq!(
            writable,
            vec![
                Tag::Co2SetpointLMin,
                Tag::Heartbeat,
                Tag::ControllerMode,
                Tag::PolicyVersion,
                Tag::LastFallbackReason
            ]
        );
        for tag in Tag::ALL {
            assert_eq!(Tag::from_key(tag.key()), Some(tag));
            assert_eq!(
                tag.channel().is_some(),
                Tag::MEASUREMENTS.contains(&tag),
                "{tag}"
            );
        }
        assert_eq!(Tag::from_key("ph"), None);
    }

    #[test]
    fn default_identifiers_are_distinct() {
        assert!(TagIds::default().validate().is_empty());
    }
}
