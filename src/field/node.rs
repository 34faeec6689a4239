//! What the client knows of a plant node before it reads or writes it, free of OPC UA types:
//! the configured address (namespace by index or by URI), the node's own value type and
//! access as the server reports them, and the linear scaling between the node's units and the
//! control core's (pH, L/min, W/m², …).
//!
//! - [`NodeAddress`]: `ns=<index>;<id>` or `nsu=<uri>;<id>` (`<id>` is `i=`, `s=`, `g=` or
//!   `b=`), or `<id>` alone for namespace 0. A URI is resolved through the server's
//!   NamespaceArray at every connection, since a server may renumber its namespaces.
//! - [`WireType`] and [`check_role`]: what each role needs of a node (a measurement: a readable
//!   number; the setpoint: a writable number that is not a Boolean; the heartbeat: a writable
//!   integer, number or Boolean; …), so that a node that cannot serve is refused at connect with
//!   the tag and the reason, not found by a refused Write.
//! - [`encode_setpoint`], [`encode_heartbeat`]: the value to write in the node's own type (an
//!   integer rounded and clamped to its range; a heartbeat counter wrapped within the range, or a
//!   Boolean toggled).

use serde::Deserialize;

/// The namespace of a configured node id.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Namespace {
    /// `ns=<index>`: the server's namespace index as configured.
    Index(u16),
    /// `nsu=<uri>`: resolved through the server's NamespaceArray.
    Uri(String),
}

/// A configured node id, parsed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeAddress {
    /// Its namespace.
    pub namespace: Namespace,
    /// The identifier part: `i=…`, `s=…`, `g=…` or `b=…`.
    pub identifier: String,
}

/// Undoes the escapes a URI may carry in the text form (`%3b` for `;`, `%25` for `%`).
fn unescape_uri(text: &str) -> String {
    text.replace("%3b", ";")
        .replace("%3B", ";")
        .replace("%25", "%")
}

impl NodeAddress {
    /// Parses the text form; the error says what was expected.
    pub fn parse(text: &str) -> Result<NodeAddress, String> {
        let bad = |why: &str| {
            format!("value {text:?} is not a node id ({why}; e.g. nsu=urn:plant;s=Raceway.pH or ns=2;s=Raceway.pH)")
        };
        let (namespace, identifier) = if let Some(rest) = text.strip_prefix("nsu=") {
            let (uri, id) = rest
                .split_once(';')
                .ok_or_else(|| bad("no identifier after the namespace URI"))?;
            if uri.is_empty() {
                return Err(bad("empty namespace URI"));
            }
            (Namespace::Uri(unescape_uri(uri)), id)
        } else if let Some(rest) = text.strip_prefix("ns=") {
            let (index, id) = rest
                .split_once(';')
                .ok_or_else(|| bad("no identifier after the namespace index"))?;
            let index = index
                .parse::<u16>()
                .map_err(|_| bad("the namespace index is not a number of 0-65535"))?;
            (Namespace::Index(index), id)
        } else {
            (Namespace::Index(0), text)
        };
        let kind_ok = ["i=", "s=", "g=", "b="]
            .iter()
            .any(|k| identifier.starts_with(k) && identifier.len() > 2);
        if !kind_ok {
            return Err(bad("the identifier must start with i=, s=, g= or b="));
        }
        if identifier.starts_with("i=") && identifier[2..].parse::<u32>().is_err() {
            return Err(bad("a numeric identifier i= takes a number"));
        }
        Ok(NodeAddress {
            namespace,
            identifier: identifier.to_owned(),
        })
    }

    /// The node id with a namespace index: a URI looked up in the server's `namespaces`.
    pub fn resolve(&self, namespaces: &[String]) -> Result<(u16, String), String> {
        let index = match &self.namespace {
            Namespace::Index(i) => *i,
            Namespace::Uri(uri) => {
                let found = namespaces.iter().position(|n| n == uri).ok_or_else(|| {
                    format!(
                        "namespace URI {uri:?} is not in the server's NamespaceArray ({})",
                        namespaces
                            .iter()
                            .enumerate()
                            .map(|(i, n)| format!("{i}: {n}"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })?;
                u16::try_from(found)
                    .map_err(|_| format!("namespace URI {uri:?} has index {found}, beyond 65535"))?
            }
        };
        Ok((index, format!("ns={index};{}", self.identifier)))
    }
}

/// A `[field.nodes]` entry: a node id, or a table with the node id and its scaling.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeSpec {
    /// The node id text.
    pub id: String,
    /// The node's units to the control core's: `core = raw × scale + offset`.
    pub scaling: Scaling,
}

impl NodeSpec {
    /// A node id without scaling.
    pub fn new(id: impl Into<String>) -> NodeSpec {
        NodeSpec {
            id: id.into(),
            scaling: Scaling::IDENTITY,
        }
    }

    /// The TOML value of this entry (a string, or an inline table when scaled).
    pub fn to_toml_value(&self) -> String {
        if self.scaling == Scaling::IDENTITY {
            format!("{:?}", self.id)
        } else {
            format!(
                "{{ id = {:?}, scale = {:?}, offset = {:?} }}",
                self.id, self.scaling.scale, self.scaling.offset
            )
        }
    }
}

impl<'de> Deserialize<'de> for NodeSpec {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Table {
            id: String,
            #[serde(default = "one")]
            scale: f64,
            #[serde(default)]
            offset: f64,
        }
        fn one() -> f64 {
            1.0
        }
        #[derive(Deserialize)]
        #[serde(
            untagged,
            expecting = "a node id string, or a table { id, scale, offset }"
        )]
        enum Raw {
            Id(String),
            Table(Table),
        }
        Ok(match Raw::deserialize(deserializer)? {
            Raw::Id(id) => NodeSpec::new(id),
            Raw::Table(t) => NodeSpec {
                id: t.id,
                scaling: Scaling {
                    scale: t.scale,
                    offset: t.offset,
                },
            },
        })
    }
}

/// Linear scaling at the field boundary: `core = raw × scale + offset` on reads, the inverse on
/// writes (e.g. a CO2 flow logged in m³/h: scale 1000/60; a setpoint in % of a 10 L/min
/// controller: scale 0.1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scaling {
    /// Core units per node unit.
    pub scale: f64,
    /// Core units at a node value of 0.
    pub offset: f64,
}

impl Scaling {
    /// No change.
    pub const IDENTITY: Scaling = Scaling {
        scale: 1.0,
        offset: 0.0,
    };

    /// A value read from the node, in core units.
    pub fn to_core(self, raw: f64) -> f64 {
        raw * self.scale + self.offset
    }

    /// A core value, in the node's units.
    pub fn to_raw(self, core: f64) -> f64 {
        (core - self.offset) / self.scale
    }

    /// Why this scaling is unusable, if it is.
    pub fn problem(self) -> Option<String> {
        if !(self.scale.is_finite() && self.scale != 0.0) {
            Some(format!(
                "scale {:?} must be finite and non-zero",
                self.scale
            ))
        } else if !self.offset.is_finite() {
            Some(format!("offset {:?} must be finite", self.offset))
        } else {
            None
        }
    }
}

/// The built-in data types a node's value may have (namespace-0 DataType ids), and any other.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WireType {
    /// Boolean (i=1).
    Boolean,
    /// SByte (i=2).
    SByte,
    /// Byte (i=3).
    Byte,
    /// Int16 (i=4), a PLC's INT.
    Int16,
    /// UInt16 (i=5).
    UInt16,
    /// Int32 (i=6), a PLC's DINT.
    Int32,
    /// UInt32 (i=7).
    UInt32,
    /// Int64 (i=8).
    Int64,
    /// UInt64 (i=9).
    UInt64,
    /// Float (i=10), a PLC's REAL.
    Float,
    /// Double (i=11), a PLC's LREAL.
    Double,
    /// String (i=12).
    String,
    /// DateTime (i=13) or UtcTime (i=294).
    DateTime,
    /// Another type (a structure, an enumeration, an abstract type): its node id text.
    Other(String),
}

impl WireType {
    /// The type of a namespace-0 DataType id `id` (a few common subtypes included: Duration is
    /// a Double, UtcTime a DateTime); `text` names any other.
    pub fn from_data_type(ns0_id: Option<u32>, text: &str) -> WireType {
        match ns0_id {
            Some(1) => WireType::Boolean,
            Some(2) => WireType::SByte,
            Some(3) => WireType::Byte,
            Some(4) => WireType::Int16,
            Some(5) => WireType::UInt16,
            Some(6) => WireType::Int32,
            Some(7) => WireType::UInt32,
            Some(8) => WireType::Int64,
            Some(9) => WireType::UInt64,
            Some(10) => WireType::Float,
            Some(11) | Some(290) => WireType::Double,
            Some(12) => WireType::String,
            Some(13) | Some(294) => WireType::DateTime,
            _ => WireType::Other(text.to_owned()),
        }
    }

    /// The inclusive range of an integer type.
    pub fn integer_range(&self) -> Option<(i128, i128)> {
        Some(match self {
            WireType::SByte => (i8::MIN.into(), i8::MAX.into()),
            WireType::Byte => (0, u8::MAX.into()),
            WireType::Int16 => (i16::MIN.into(), i16::MAX.into()),
            WireType::UInt16 => (0, u16::MAX.into()),
            WireType::Int32 => (i32::MIN.into(), i32::MAX.into()),
            WireType::UInt32 => (0, u32::MAX.into()),
            WireType::Int64 => (i64::MIN.into(), i64::MAX.into()),
            WireType::UInt64 => (0, u64::MAX.into()),
            _ => return None,
        })
    }

    /// Whether values of this type read as numbers.
    pub fn is_numeric(&self) -> bool {
        self.integer_range().is_some() || matches!(self, WireType::Float | WireType::Double)
    }
}

impl std::fmt::Display for WireType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WireType::Other(id) => write!(f, "DataType {id}"),
            other => write!(f, "{other:?}"),
        }
    }
}

/// What a configured tag is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// One of the seven measurements: read, a number.
    Measurement,
    /// The CO2 flow setpoint: written, a number.
    Setpoint,
    /// The heartbeat: written, an integer counter, a number or a Boolean toggle.
    Heartbeat,
    /// The plant clock: read, a DateTime.
    PlantClock,
    /// The PLC's local-control flag: read, a Boolean or an integer (non-zero: local).
    PlcFlag,
    /// A controller status string: written, a String.
    StatusString,
}

impl Role {
    /// Whether the daemon writes the node.
    pub fn is_written(self) -> bool {
        matches!(self, Role::Setpoint | Role::Heartbeat | Role::StatusString)
    }
}

/// The node's access as the server reports it (the user's access level where it has one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Access {
    /// CurrentRead.
    pub read: bool,
    /// CurrentWrite.
    pub write: bool,
}

impl Access {
    /// From an AccessLevel byte (bit 0 CurrentRead, bit 1 CurrentWrite).
    pub fn from_level(level: u8) -> Access {
        Access {
            read: level & 1 != 0,
            write: level & 2 != 0,
        }
    }
}

impl std::fmt::Display for Access {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match (self.read, self.write) {
            (true, true) => "read/write",
            (true, false) => "read-only",
            (false, true) => "write-only",
            (false, false) => "no access",
        })
    }
}

/// Whether a node of type `ty`, access `access` and value rank `value_rank` can serve `role`;
/// the error says why not.
pub fn check_role(
    role: Role,
    ty: &WireType,
    access: Access,
    value_rank: i32,
) -> Result<(), String> {
    // -1 Scalar, -2 Any, -3 ScalarOrOneDimension, 0 OneOrMoreDimensions.
    if !(-3..=-1).contains(&value_rank) {
        return Err(format!(
            "value rank {value_rank}: an array, phagent needs a scalar"
        ));
    }
    let type_ok = match role {
        Role::Measurement => ty.is_numeric(),
        Role::Setpoint => ty.is_numeric(),
        Role::Heartbeat => ty.is_numeric() || *ty == WireType::Boolean,
        Role::PlantClock => *ty == WireType::DateTime,
        Role::PlcFlag => *ty == WireType::Boolean || ty.integer_range().is_some(),
        Role::StatusString => *ty == WireType::String,
    };
    if !type_ok {
        let needs = match role {
            Role::Measurement | Role::Setpoint => "a number (Double, Float or an integer)",
            Role::Heartbeat => "an integer, a number or a Boolean",
            Role::PlantClock => "a DateTime",
            Role::PlcFlag => "a Boolean or an integer",
            Role::StatusString => "a String",
        };
        return Err(format!("its value is a {ty}, this tag needs {needs}"));
    }
    if role.is_written() && !access.write {
        return Err(format!(
            "the server allows it {access}: this tag is written"
        ));
    }
    if !role.is_written() && !access.read {
        return Err(format!("the server allows it {access}: this tag is read"));
    }
    Ok(())
}

/// A value to write, in a node's own type.
#[derive(Clone, Debug, PartialEq)]
pub enum WireValue {
    /// A Boolean.
    Boolean(bool),
    /// A signed integer of the node's type.
    Signed(WireType, i64),
    /// An unsigned integer of the node's type.
    Unsigned(WireType, u64),
    /// A Float.
    Float(f32),
    /// A Double.
    Double(f64),
}

fn integer_value(ty: &WireType, v: i128) -> Option<WireValue> {
    match ty {
        WireType::Byte | WireType::UInt16 | WireType::UInt32 | WireType::UInt64 => u64::try_from(v)
            .ok()
            .map(|v| WireValue::Unsigned(ty.clone(), v)),
        WireType::SByte | WireType::Int16 | WireType::Int32 | WireType::Int64 => i64::try_from(v)
            .ok()
            .map(|v| WireValue::Signed(ty.clone(), v)),
        _ => None,
    }
}

/// The setpoint `raw` (already scaled to the node's units) in the node's type: an integer
/// rounded and clamped to its range.
pub fn encode_setpoint(ty: &WireType, raw: f64) -> Result<WireValue, String> {
    if !raw.is_finite() {
        return Err(format!("setpoint {raw} is not finite"));
    }
    match ty {
        WireType::Double => Ok(WireValue::Double(raw)),
        WireType::Float => Ok(WireValue::Float(raw as f32)),
        _ => {
            let (min, max) = ty
                .integer_range()
                .ok_or_else(|| format!("a setpoint cannot be written as a {ty}"))?;
            // Rounded, then clamped in f64 (every integer range bound is within f64's).
            let v = raw.round().clamp(min as f64, max as f64) as i128;
            integer_value(ty, v.clamp(min, max)).ok_or_else(|| format!("{v} as a {ty}"))
        }
    }
}

/// The heartbeat `counter` in the node's type: wrapped within an integer type's non-negative
/// range (so it changes at every tick, also past the wrap), within 2^24 for a Float, or a
/// Boolean that toggles.
pub fn encode_heartbeat(ty: &WireType, counter: u64) -> Result<WireValue, String> {
    match ty {
        WireType::Boolean => Ok(WireValue::Boolean(counter % 2 == 1)),
        WireType::Double => Ok(WireValue::Double((counter % (1 << 52)) as f64)),
        WireType::Float => Ok(WireValue::Float((counter % (1 << 24)) as f32)),
        _ => {
            let (_, max) = ty
                .integer_range()
                .ok_or_else(|| format!("a heartbeat cannot be written as a {ty}"))?;
            let modulus = (max as u128) + 1;
            let v = (u128::from(counter) % modulus) as i128;
            integer_value(ty, v).ok_or_else(|| format!("{v} as a {ty}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_ids_parse_by_index_or_uri_and_resolve_through_the_namespace_array() {
        let namespaces: Vec<String> = [
            "http://opcfoundation.org/UA/",
            "urn:server",
            "urn:other",
            "urn:plc;line 2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let check = |text: &str, resolved: &str| {
            let a = NodeAddress::parse(text).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                a.resolve(&namespaces).map(|r| r.1).as_deref(),
                Ok(resolved),
                "{text}"
            );
        };
        check("ns=2;s=Raceway.pH", "ns=2;s=Raceway.pH");
        check("nsu=urn:other;s=Raceway.pH", "ns=2;s=Raceway.pH");
        check("nsu=urn:plc%3bline 2;i=1001", "ns=3;i=1001");
        check("i=2255", "ns=0;i=2255");
        let missing = NodeAddress::parse("nsu=urn:absent;s=X").unwrap();
        let e = missing.resolve(&namespaces).unwrap_err();
        assert!(e.contains("\"urn:absent\" is not in the server's NamespaceArray (0: http://opcfoundation.org/UA/, 1: urn:server"), "{e}");
        for bad in [
            "Raceway.pH",
            "ns=x;s=a",
            "nsu=;s=a",
            "nsu=urn:a",
            "ns=2;q=a",
            "i=abc",
            "ns=70000;i=1",
        ] {
            let e = NodeAddress::parse(bad).unwrap_err();
            assert!(
                e.starts_with(&format!("value {bad:?} is not a node id")),
                "{e}"
            );
        }
    }

    #[test]
    fn each_role_takes_the_types_that_can_carry_it() {
        let rw = Access {
            read: true,
            write: true,
        };
        let ro = Access::from_level(1);
        assert_eq!(
            ro,
            Access {
                read: true,
                write: false
            }
        );
        let ok = |role, ty: WireType| check_role(role, &ty, rw, -1).is_ok();
        assert!(ok(Role::Measurement, WireType::Float));
        assert!(ok(Role::Measurement, WireType::Int16));
        assert!(!ok(Role::Measurement, WireType::Boolean));
        assert!(ok(Role::Setpoint, WireType::Float));
        assert!(!ok(Role::Setpoint, WireType::String));
        assert!(ok(Role::Heartbeat, WireType::Int16));
        assert!(ok(Role::Heartbeat, WireType::Boolean));
        assert!(!ok(Role::Heartbeat, WireType::DateTime));
        assert!(ok(Role::PlantClock, WireType::DateTime));
        assert!(ok(Role::PlcFlag, WireType::Int16));
        assert!(ok(Role::StatusString, WireType::String));
        let e = check_role(Role::Setpoint, &WireType::Double, ro, -1).unwrap_err();
        assert_eq!(e, "the server allows it read-only: this tag is written");
        let e = check_role(Role::Measurement, &WireType::Boolean, rw, -1).unwrap_err();
        assert_eq!(
            e,
            "its value is a Boolean, this tag needs a number (Double, Float or an integer)"
        );
        let e = check_role(Role::Measurement, &WireType::Double, rw, 1).unwrap_err();
        assert!(e.contains("array"), "{e}");
        let other = WireType::from_data_type(None, "ns=3;i=3002");
        let e = check_role(Role::Setpoint, &other, rw, -1).unwrap_err();
        assert!(e.contains("DataType ns=3;i=3002"), "{e}");
    }

    #[test]
    fn setpoints_and_heartbeats_are_written_in_the_nodes_own_type() {
        assert_eq!(
            encode_setpoint(&WireType::Float, 2.5),
            Ok(WireValue::Float(2.5))
        );
        assert_eq!(
            encode_setpoint(&WireType::Int16, 41.6),
            Ok(WireValue::Signed(WireType::Int16, 42))
        );
        assert_eq!(
            encode_setpoint(&WireType::Byte, 300.0),
            Ok(WireValue::Unsigned(WireType::Byte, 255))
        );
        assert_eq!(
            encode_setpoint(&WireType::UInt16, -3.0),
            Ok(WireValue::Unsigned(WireType::UInt16, 0))
        );
        assert!(encode_setpoint(&WireType::Boolean, 1.0).is_err());
        assert!(encode_setpoint(&WireType::Double, f64::NAN).is_err());
        assert_eq!(
            encode_heartbeat(&WireType::Int16, 32_767),
            Ok(WireValue::Signed(WireType::Int16, 32_767))
        );
        // Past the range it wraps to 0 and keeps changing.
        assert_eq!(
            encode_heartbeat(&WireType::Int16, 32_768),
            Ok(WireValue::Signed(WireType::Int16, 0))
        );
        assert_eq!(
            encode_heartbeat(&WireType::Byte, 513),
            Ok(WireValue::Unsigned(WireType::Byte, 1))
        );
        assert_eq!(
            encode_heartbeat(&WireType::UInt64, u64::MAX),
            Ok(WireValue::Unsigned(WireType::UInt64, u64::MAX))
        );
        assert_eq!(
            encode_heartbeat(&WireType::Boolean, 7),
            Ok(WireValue::Boolean(true))
        );
        assert_eq!(
            encode_heartbeat(&WireType::Boolean, 8),
            Ok(WireValue::Boolean(false))
        );
        assert!(encode_heartbeat(&WireType::String, 1).is_err());
    }

    #[test]
    fn scaling_round_trips_and_refuses_a_zero_scale() {
        let percent_of_10_l_min = Scaling {
            scale: 0.1,
            offset: 0.0,
        };
        assert!((percent_of_10_l_min.to_raw(2.5) - 25.0).abs() < 1e-12);
        let m3_h = Scaling {
            scale: 1000.0 / 60.0,
            offset: 0.0,
        };
        assert!((m3_h.to_core(0.3) - 5.0).abs() < 1e-12);
        let offset = Scaling {
            scale: 2.0,
            offset: -1.0,
        };
        assert!((offset.to_raw(offset.to_core(3.7)) - 3.7).abs() < 1e-12);
        assert!(Scaling {
            scale: 0.0,
            offset: 0.0
        }
        .problem()
        .is_some());
        assert!(Scaling {
            scale: 1.0,
            offset: f64::NAN
        }
        .problem()
        .is_some());
        assert_eq!(Scaling::IDENTITY.problem(), None);
    }

    #[test]
    fn an_entry_is_a_string_or_a_table_with_its_scaling() {
        #[derive(Deserialize)]
        struct T {
            a: NodeSpec,
            b: NodeSpec,
        }
        let t: T =
            toml::from_str("a = \"ns=2;s=A\"\nb = { id = \"nsu=urn:x;s=B\", scale = 0.1 }\n")
                .unwrap();
        assert_eq!(t.a, NodeSpec::new("ns=2;s=A"));
        assert_eq!(
            t.b.scaling,
            Scaling {
                scale: 0.1,
                offset: 0.0
            }
        );
        assert_eq!(
            t.b.to_toml_value(),
            "{ id = \"nsu=urn:x;s=B\", scale = 0.1, offset = 0.0 }"
        );
        let e = toml::from_str::<T>("a = 3\nb = \"x\"\n")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("a node id string, or a table { id, scale, offset }"),
            "{e}"
        );
    }
}
