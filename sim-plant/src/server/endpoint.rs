//! Builds one async-opcua server instance in front of a [`PlantCore`]: endpoints and users from
//! the config, the plant namespace with one variable per tag, and read/write callbacks.
//!
//! Reads never touch the address space's stored values: every tag has a read callback that
//! locks the plant and converts its [`TagValue`] (value, status, plant-time source timestamp).
//! The write callbacks of the setpoint, the heartbeat and the controller's status strings lock
//! only the plant (never the address space: they already run under its lock), so lockstep
//! advances finish before the Write response is sent. The stack applies the values of one
//! Write in request order (one node manager, one loop), so (setpoint, heartbeat, status…)
//! sets the setpoint before the heartbeat advances the plant, and the status after it. Read-only tags lack `CurrentWrite` and are refused by the stack with
//! `BadNotWritable` before any callback runs.

use std::sync::{Arc, Mutex, MutexGuard};

use opcua::crypto::SecurityPolicy;
use opcua::nodes::AccessLevel;
use opcua::server::diagnostics::NamespaceMetadata;
use opcua::server::node_manager::memory::{simple_node_manager, SimpleNodeManager};
use opcua::server::{
    Server, ServerBuilder, ServerEndpoint, ServerHandle, ServerUserToken, ANONYMOUS_USER_TOKEN_ID,
};
use opcua::types::{
    DataTypeId, DataValue, DateTime, MessageSecurityMode, NodeId, NumericRange, StatusCode, Variant,
};

use super::config::{EndpointSecurity, ServeConfig};
use super::plant::{PlantCore, TagData, TagValue};
use super::tags::{Tag, TagType};

/// Locks the plant; a panic while it was held leaves the plant usable (its state is plain data
/// updated step by step), so a poisoned lock is taken over rather than propagated.
pub(crate) fn lock(plant: &Mutex<PlantCore>) -> MutexGuard<'_, PlantCore> {
    plant
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn data_value(value: TagValue, plc_types: bool) -> DataValue {
    let variant = match value.data {
        TagData::Double(v) if plc_types => Variant::Float(v as f32),
        TagData::Double(v) => Variant::Double(v),
        // An INT counter: the last 15 bits of the heartbeat, as the PLC's own register holds it.
        TagData::UInt64(v) if plc_types => Variant::Int16((v % 32_768) as i16),
        TagData::UInt64(v) => Variant::UInt64(v),
        TagData::Boolean(v) => Variant::Boolean(v),
        TagData::DateTime(t) => Variant::DateTime(Box::new(DateTime::from(t))),
        TagData::String(s) => Variant::String(s.into()),
    };
    let status = if value.good {
        StatusCode::Good
    } else {
        StatusCode::BadSensorFailure
    };
    let source = DateTime::from(value.source_time);
    DataValue {
        value: Some(variant),
        status: Some(status),
        source_timestamp: Some(source),
        source_picoseconds: None,
        server_timestamp: Some(DateTime::now()),
        server_picoseconds: None,
    }
}

fn initial_variant(tag: Tag, plc_types: bool) -> (Variant, DataTypeId) {
    match tag.data_type(plc_types) {
        TagType::Double => (Variant::Double(0.0), DataTypeId::Double),
        TagType::Float => (Variant::Float(0.0), DataTypeId::Float),
        TagType::Int16 => (Variant::Int16(0), DataTypeId::Int16),
        TagType::Boolean => (Variant::Boolean(false), DataTypeId::Boolean),
        TagType::UInt64 => (Variant::UInt64(0), DataTypeId::UInt64),
        TagType::DateTime => (
            Variant::DateTime(Box::new(DateTime::null())),
            DataTypeId::DateTime,
        ),
        TagType::String => (Variant::String("".into()), DataTypeId::String),
    }
}

fn security(e: EndpointSecurity) -> (SecurityPolicy, MessageSecurityMode, &'static str) {
    match e {
        EndpointSecurity::None => (SecurityPolicy::None, MessageSecurityMode::None, "none"),
        EndpointSecurity::Basic256Sha256SignAndEncrypt => (
            SecurityPolicy::Basic256Sha256,
            MessageSecurityMode::SignAndEncrypt,
            "basic256sha256-sign-and-encrypt",
        ),
    }
}

/// Builds the server for `config` on `port` (the port the caller bound), serving `plant`.
/// Returns the server (run it with `run_with`), its handle and the plant namespace index.
pub(crate) fn build(
    config: &ServeConfig,
    port: u16,
    plant: Arc<Mutex<PlantCore>>,
) -> Result<(Server, ServerHandle, u16), String> {
    let mut builder = ServerBuilder::new()
        .application_name(config.application_name.clone())
        .application_uri(config.application_uri.clone())
        .product_uri("urn:phagent:sim-plant")
        .host(config.host_name.clone())
        .port(port)
        .pki_dir(config.pki_dir.clone())
        .create_sample_keypair(true)
        .certificate_path("own/cert.der")
        .private_key_path("private/private.pem")
        .trust_client_certs(config.trust_client_certs)
        .diagnostics_enabled(false)
        .discovery_urls(vec!["/".to_string()])
        .with_node_manager(simple_node_manager(
            NamespaceMetadata {
                namespace_uri: config.namespace_uri.clone(),
                ..Default::default()
            },
            "sim-plant",
        ));
    for (name, password) in &config.users {
        builder = builder.add_user_token(
            format!("user-{name}"),
            ServerUserToken::user_pass(name.as_str(), password.as_str()),
        );
    }
    let mut default_endpoint = None;
    for endpoint in &config.endpoints {
        let (policy, mode, id) = security(endpoint.security);
        let mut token_ids: Vec<String> = endpoint
            .users
            .iter()
            .map(|name| format!("user-{name}"))
            .collect();
        if endpoint.anonymous {
            token_ids.push(ANONYMOUS_USER_TOKEN_ID.to_string());
        }
        builder = builder.add_endpoint(id, ServerEndpoint::new("/", policy, mode, &token_ids));
        default_endpoint.get_or_insert(id);
    }
    if let Some(id) = default_endpoint {
        builder = builder.default_endpoint(id);
    }
    let (server, handle) = builder.build()?;
    let manager = handle
        .node_managers()
        .get_of_type::<SimpleNodeManager>()
        .ok_or_else(|| "the plant node manager is missing".to_string())?;
    let ns = handle
        .get_namespace_index(&config.namespace_uri)
        .ok_or_else(|| format!("namespace {} was not registered", config.namespace_uri))?;
    add_tags(config, ns, &manager, plant);
    Ok((server, handle, ns))
}

fn add_tags(
    config: &ServeConfig,
    ns: u16,
    manager: &SimpleNodeManager,
    plant: Arc<Mutex<PlantCore>>,
) {
    let folder = NodeId::new(ns, "Raceway");
    let mut variables = Vec::new();
    {
        let mut space = manager.address_space().write();
        space.add_folder(&folder, "Raceway", "Raceway", &NodeId::objects_folder_id());
        for tag in Tag::ALL {
            let id = NodeId::new(ns, config.tags.get(tag));
            let (initial, data_type) = initial_variant(tag, config.plc_types);
            let mut v = opcua::nodes::Variable::new(&id, tag.key(), tag.display_name(), initial);
            v.set_data_type(data_type);
            let level = if tag.writable() {
                AccessLevel::CURRENT_READ | AccessLevel::CURRENT_WRITE
            } else {
                AccessLevel::CURRENT_READ
            };
            v.set_access_level(level);
            v.set_user_access_level(level);
            variables.push(v);
        }
        space.add_variables(variables, &folder);
    }
    let inner = manager.inner();
    let plc_types = config.plc_types;
    for tag in Tag::ALL {
        let id = NodeId::new(ns, config.tags.get(tag));
        let p = plant.clone();
        inner.add_read_callback(id.clone(), move |_, _, _| {
            Ok(data_value(lock(&p).read(tag), plc_types))
        });
        match tag {
            Tag::Co2SetpointLMin => {
                let p = plant.clone();
                inner.add_write_callback(id, move |value, range| {
                    if range.has_range() {
                        return StatusCode::BadIndexRangeInvalid;
                    }
                    if lock(&p).writes_refused() {
                        return StatusCode::BadUserAccessDenied;
                    }
                    let v = match (value.value, plc_types) {
                        (Some(Variant::Double(v)), false) => v,
                        (Some(Variant::Float(v)), true) => f64::from(v),
                        _ => return StatusCode::BadTypeMismatch,
                    };
                    match lock(&p).write_co2_setpoint(v) {
                        Ok(()) => StatusCode::Good,
                        Err(_) => StatusCode::BadOutOfRange,
                    }
                });
            }
            Tag::Heartbeat => {
                let p = plant.clone();
                inner.add_write_callback(id, move |value, range: &NumericRange| {
                    if range.has_range() {
                        return StatusCode::BadIndexRangeInvalid;
                    }
                    if lock(&p).writes_refused() {
                        return StatusCode::BadUserAccessDenied;
                    }
                    let v = match (value.value, plc_types) {
                        (Some(Variant::UInt64(v)), false) => v,
                        // The PLC watches the register change; a wrapped counter still changes.
                        (Some(Variant::Int16(v)), true) => u64::from(v as u16),
                        _ => return StatusCode::BadTypeMismatch,
                    };
                    lock(&p).write_heartbeat(v);
                    StatusCode::Good
                });
            }
            Tag::ControllerMode | Tag::PolicyVersion | Tag::LastFallbackReason => {
                let p = plant.clone();
                inner.add_write_callback(id, move |value, range| {
                    if range.has_range() {
                        return StatusCode::BadIndexRangeInvalid;
                    }
                    if lock(&p).writes_refused() {
                        return StatusCode::BadUserAccessDenied;
                    }
                    match value.value {
                        Some(Variant::String(text)) => {
                            match lock(&p).write_status(tag, text.as_ref()) {
                                Ok(()) => StatusCode::Good,
                                Err(_) => StatusCode::BadOutOfRange,
                            }
                        }
                        _ => StatusCode::BadTypeMismatch,
                    }
                });
            }
            _ => {}
        }
    }
}
