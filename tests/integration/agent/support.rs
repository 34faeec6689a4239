//! Synthetic datasets and small configs shared by the agent tests.

use std::path::{Path, PathBuf};

use chrono::{DateTime, Duration, TimeZone, Utc};
use phagent::agent::artifact::{DatasetRecord, Manifest, ObservationRecord, TrainingMetrics};
use phagent::agent::{
    ActionBounds, Architecture, Dataset, DatasetWindow, ObservationNormaliser, PolicyArtifact,
    Preset, TrainConfig, Transition,
};
use phagent::control::observation::OBSERVATION_FIELDS;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The proportional gain of the synthetic PI-like law, L/min per pH unit (the plant's Kp).
pub const GAIN_L_MIN_PER_PH: f32 = -32.0;
/// The integral-term gain of the synthetic law, L/min per unit of the clipped integral.
pub const INTEGRAL_GAIN_L_MIN: f32 = -2.0;
/// Centre of the law, L/min.
pub const CENTRE_L_MIN: f32 = 5.0;
/// Standard deviation of the noise on the logged action, L/min.
pub const ACTION_NOISE_L_MIN: f32 = 0.1;
/// Half-range of the error, pH.
pub const ERROR_HALF_RANGE_PH: f32 = 0.1;
/// Half-range of the clipped integral.
pub const INTEGRAL_HALF_RANGE: f32 = 0.5;

/// Observation names of the synthetic datasets.
pub fn observation_names() -> Vec<String> {
    ["error_ph", "integral", "temperature_c", "irradiance_w_m2"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect()
}

pub fn window() -> DatasetWindow {
    let start: DateTime<Utc> = DateTime::parse_from_rfc3339("2023-04-10T07:00:00Z")
        .unwrap()
        .with_timezone(&Utc);
    DatasetWindow {
        start,
        end: start + Duration::hours(12),
    }
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1 = 1.0 - rng.random::<f32>();
    let u2 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// `count` transitions of the PI-like law u = 5 − 32·e − 2·z + noise, with two distractor
/// inputs (temperature around 25 °C, irradiance up to 1000 W/m²) the law ignores, reward
/// −ln(e² + 1e−6), every 50th transition terminal.
pub fn pi_like_dataset(count: usize, seed: u64, gain_l_min_per_ph: f32) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let uniform = |half: f32, rng: &mut ChaCha8Rng| (rng.random::<f32>() * 2.0 - 1.0) * half;
    let transitions = (0..count)
        .map(|i| {
            let error = uniform(ERROR_HALF_RANGE_PH, &mut rng);
            let integral = uniform(INTEGRAL_HALF_RANGE, &mut rng);
            let temperature = 25.0 + uniform(3.0, &mut rng);
            let irradiance = 500.0 + uniform(500.0, &mut rng);
            let action = (CENTRE_L_MIN
                + gain_l_min_per_ph * error
                + INTEGRAL_GAIN_L_MIN * integral
                + ACTION_NOISE_L_MIN * normal(&mut rng))
            .clamp(0.0, 10.0);
            let next_error = 0.9 * error + uniform(0.01, &mut rng);
            Transition {
                observation: vec![error, integral, temperature, irradiance],
                action_l_min: action,
                reward: -(error * error + 1e-6).ln(),
                next_observation: vec![next_error, integral, temperature, irradiance],
                terminal: i % 50 == 49,
            }
        })
        .collect();
    Dataset {
        observation_names: observation_names(),
        transitions,
        window: window(),
    }
}

/// A config for tiny networks: `hidden_units`, `steps_per_epoch × epochs` steps, learning
/// rates fit for a test budget.
pub fn tiny_config(
    preset: Preset,
    hidden_units: usize,
    steps_per_epoch: usize,
    epochs: usize,
) -> TrainConfig {
    TrainConfig {
        hidden_units,
        gradient_steps_per_epoch: steps_per_epoch,
        epochs,
        actor_learning_rate: 3e-3,
        critic_learning_rate: 1e-3,
        progress_bar: false,
        seed: 7,
        ..TrainConfig::preset(preset)
    }
}

/// SHA-256 of every file in `dir`, by name.
pub fn hash_files(dir: &std::path::Path) -> Vec<(String, String)> {
    use sha2::{Digest, Sha256};
    let mut hashes: Vec<(String, String)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|entry| {
            let entry = entry.unwrap();
            let bytes = std::fs::read(entry.path()).unwrap();
            let digest = Sha256::digest(&bytes);
            (
                entry.file_name().to_string_lossy().into_owned(),
                digest.iter().map(|b| format!("{b:02x}")).collect(),
            )
        })
        .collect();
    hashes.sort();
    hashes
}

/// Asserts two artifacts are the same policy: weights and every manifest field equal, the
/// training metrics (f64 decimal text in JSON, which serde_json may read back one ulp off)
/// equal to 1e−12 relative.
pub fn assert_same_artifact(
    left: &phagent::agent::PolicyArtifact,
    right: &phagent::agent::PolicyArtifact,
) {
    assert_eq!(left.weights, right.weights, "weights differ");
    let (l, r) = (&left.manifest, &right.manifest);
    assert_eq!(l.schema_version, r.schema_version);
    assert_eq!(l.version_id, r.version_id);
    assert_eq!(l.parent, r.parent);
    assert_eq!(l.created, r.created);
    assert_eq!(l.hyperparameters, r.hyperparameters);
    assert_eq!(l.architecture, r.architecture);
    assert_eq!(l.observation, r.observation);
    assert_eq!(l.action_bounds, r.action_bounds);
    assert_eq!(l.dataset, r.dataset);
    assert_eq!(l.weights, r.weights);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    let (lt, rt) = (&l.training, &r.training);
    assert_eq!(
        (lt.epochs, lt.gradient_steps),
        (rt.epochs, rt.gradient_steps)
    );
    assert!(
        close(lt.wall_time_s, rt.wall_time_s),
        "{} vs {}",
        lt.wall_time_s,
        rt.wall_time_s
    );
    match (&lt.last_epoch, &rt.last_epoch) {
        (Some(a), Some(b)) => {
            assert_eq!(
                (a.phase, a.epoch, a.gradient_steps),
                (b.phase, b.epoch, b.gradient_steps)
            );
            for (x, y) in [
                (a.critic_loss, b.critic_loss),
                (a.mean_q, b.mean_q),
                (a.bc_weight, b.bc_weight),
                (a.actor_loss.unwrap_or(0.0), b.actor_loss.unwrap_or(0.0)),
                (a.bc_mse.unwrap_or(0.0), b.bc_mse.unwrap_or(0.0)),
            ] {
                assert!(close(x, y), "last epoch metric {x} vs {y}");
            }
            assert_eq!(a.actor_loss.is_some(), b.actor_loss.is_some());
        }
        (a, b) => assert_eq!(a, b),
    }
}

/// A tiny valid artifact of the daemon's observation layout (3 hidden units, initial weights
/// from seed `k`, no training) created `k` minutes after a fixed time, saved in `dir/artifact-k`.
pub fn tiny_artifact(dir: &Path, k: u64) -> (PathBuf, String) {
    tiny_artifact_of(dir, k, &OBSERVATION_FIELDS)
}

/// [`tiny_artifact`] with the observation entries `names`.
pub fn tiny_artifact_of(dir: &Path, k: u64, names: &[&str]) -> (PathBuf, String) {
    let architecture = Architecture {
        observation_size: names.len(),
        hidden_units: 3,
        critic_count: 2,
    };
    let created = Utc
        .with_ymd_and_hms(2023, 11, 14, 23, 59, 0)
        .single()
        .unwrap()
        + Duration::minutes(k as i64);
    let manifest = Manifest::draft(
        None,
        created,
        TrainConfig {
            hidden_units: 3,
            ..TrainConfig::preset(Preset::Td3Bc)
        },
        architecture,
        ObservationRecord {
            names: names.iter().map(|s| (*s).to_owned()).collect(),
            normalisation: ObservationNormaliser::identity(names.len()),
        },
        ActionBounds::CO2_VALVE,
        DatasetRecord {
            window: DatasetWindow {
                start: created - Duration::hours(12),
                end: created,
            },
            transitions: 100,
            historical_transitions: 0,
            sha256: "00".repeat(32),
        },
        TrainingMetrics {
            epochs: 0,
            gradient_steps: 0,
            wall_time_s: 0.0,
            last_epoch: None,
        },
    );
    let a = PolicyArtifact::new(manifest, architecture.initial_weights(k)).unwrap();
    let out = dir.join(format!("artifact-{k}"));
    a.save(&out).unwrap();
    (out, a.manifest.version_id)
}
