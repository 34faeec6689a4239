//! Benchmark of the plant over OPC UA in lockstep: wall time of one simulated day driven tick
//! by tick through the server (one Read of the 9 measurement/status tags, one Write of
//! setpoint + heartbeat + the controller's 3 status strings per 10 s tick, as the daemon
//! writes them), the same day stepped in process for comparison, and the Read and Write
//! round-trip latencies (p50, p99). Every request crosses the server's TCP front (the relay
//! where connection faults act) as in `sim-plant serve`.
//!
//! `cargo run --release -p sim-plant --example bench_opcua [-- SCENARIO SEED]`
//!
//! The setpoint law here is a clamped proportional law on the pH error: the benchmark measures
//! the transport and the plant, not a controller.

use std::path::Path;
use std::time::{Duration, Instant};

use opcua::client::{ClientBuilder, IdentityToken};
use opcua::crypto::SecurityPolicy;
use opcua::types::{
    AttributeId, DataValue, MessageSecurityMode, NodeId, NumericRange, QualifiedName, ReadValueId,
    TimestampsToReturn, Variant, WriteValue,
};
use sim_plant::server::{PlantServer, ServeConfig, Tag};
use sim_plant::sim::Simulation;

fn percentile(sorted: &[Duration], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i].as_secs_f64() * 1e6
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let scenario = args.get(1).map_or("november-15", String::as_str);
    let seed: u64 = args.get(2).map_or(Ok(7), |s| s.parse())?;
    let pki = std::env::temp_dir().join("sim-plant-bench-pki");
    let text = format!(
        "[plant]\nscenario = \"{scenario}\"\nseed = {seed}\n[time]\nmode = \"lockstep\"\n\
         [server]\nport = 0\npki_dir = {pki:?}\n[[endpoints]]\nsecurity = \"none\"\nanonymous = true\n"
    );
    let config = ServeConfig::from_toml_str(&text, "bench", Path::new("."))?;

    let started = Instant::now();
    let mut sim = Simulation::new(config.sim.clone())?;
    let warm_up_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    while !sim.is_finished() {
        sim.advance(10);
    }
    let in_process_s = started.elapsed().as_secs_f64();

    let server = PlantServer::start(config).await?;
    let mut client = ClientBuilder::new()
        .application_name("sim-plant-bench")
        .application_uri("urn:phagent:sim-plant-bench")
        .pki_dir(pki.join("client"))
        .session_retry_limit(0)
        .client()
        .map_err(|e| anyhow::anyhow!("client config: {}", e.join("; ")))?;
    let (session, event_loop) = client
        .connect_to_matching_endpoint(
            (
                server.endpoint_url().as_str(),
                SecurityPolicy::None.to_uri(),
                MessageSecurityMode::None,
            ),
            IdentityToken::new_anonymous(),
        )
        .await?;
    let events = event_loop.spawn();
    if !session.wait_for_connection().await {
        anyhow::bail!("no session with {}", server.endpoint_url());
    }
    let node = |tag: Tag| -> anyhow::Result<NodeId> {
        server
            .node_id(tag)
            .parse()
            .map_err(|_| anyhow::anyhow!("node id of {tag}"))
    };
    let read_tags = [
        Tag::PhS2,
        Tag::IrradianceWM2,
        Tag::CultureTemperatureC,
        Tag::DissolvedOxygenS2Percent,
        Tag::AirFlowLMin,
        Tag::DilutionFlowLMin,
        Tag::Co2FlowLMin,
        Tag::PlantClock,
        Tag::PlcLocalControl,
    ];
    let mut to_read = Vec::new();
    for tag in read_tags {
        to_read.push(ReadValueId {
            node_id: node(tag)?,
            attribute_id: AttributeId::Value as u32,
            index_range: NumericRange::None,
            data_encoding: QualifiedName::null(),
        });
    }
    let setpoint_id = node(Tag::Co2SetpointLMin)?;
    let heartbeat_id = node(Tag::Heartbeat)?;
    let status_ids = [
        node(Tag::ControllerMode)?,
        node(Tag::PolicyVersion)?,
        node(Tag::LastFallbackReason)?,
    ];
    let write = |id: &NodeId, value: Variant| WriteValue {
        node_id: id.clone(),
        attribute_id: AttributeId::Value as u32,
        index_range: NumericRange::None,
        value: DataValue {
            value: Some(value),
            ..DataValue::default()
        },
    };

    let mut read_times = Vec::new();
    let mut write_times = Vec::new();
    let mut heartbeat: u64 = 0;
    let started = Instant::now();
    while !server.with_plant(|p| p.simulation().is_finished()) {
        let t = Instant::now();
        let values = session
            .read(&to_read, TimestampsToReturn::Source, 0.0)
            .await?;
        read_times.push(t.elapsed());
        let ph = values
            .first()
            .and_then(|v| v.value.as_ref())
            .and_then(Variant::as_f64)
            .unwrap_or(8.0);
        let setpoint = (32.0 * (ph - 8.0)).clamp(0.0, 10.0);
        heartbeat += 1;
        let t = Instant::now();
        let mode = if setpoint > 0.0 { "pid" } else { "idle" };
        let results = session
            .write(&[
                write(&setpoint_id, Variant::Double(setpoint)),
                write(&heartbeat_id, Variant::UInt64(heartbeat)),
                write(&status_ids[0], Variant::String(mode.into())),
                write(&status_ids[1], Variant::String("bench-proportional".into())),
                write(&status_ids[2], Variant::String("".into())),
            ])
            .await?;
        write_times.push(t.elapsed());
        if let Some(bad) = results.iter().find(|s| !s.is_good()) {
            anyhow::bail!("write refused: {bad}");
        }
    }
    let over_opcua_s = started.elapsed().as_secs_f64();
    read_times.sort();
    write_times.sort();
    println!("scenario {scenario}, seed {seed}, {heartbeat} ticks of 10 s (one simulated day)");
    println!("warm-up day in process:            {warm_up_s:8.2} s");
    println!("evaluated day in process:          {in_process_s:8.2} s");
    println!("evaluated day over OPC UA lockstep: {over_opcua_s:8.2} s (goal <= 20 s)");
    println!(
        "read  (9 tags) round trip: p50 {:7.0} us  p99 {:7.0} us",
        percentile(&read_times, 0.5),
        percentile(&read_times, 0.99)
    );
    println!(
        "write (5 tags, incl. the 10 s lockstep advance) round trip: p50 {:7.0} us  p99 {:7.0} us",
        percentile(&write_times, 0.5),
        percentile(&write_times, 0.99)
    );
    session.disconnect().await?;
    events.abort();
    server.shutdown().await?;
    Ok(())
}
