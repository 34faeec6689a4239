//! Policy artifacts: save/load round trip, refusal of corrupt artifacts with errors naming the
//! file and values, and parity of the plain-Rust inference policy with the tch actor.

use std::fs;
use std::path::Path;

use chrono::Utc;
use phagent::agent::artifact::{
    DatasetRecord, Manifest, ObservationRecord, TrainingMetrics, MANIFEST_FILE, WEIGHTS_FILE,
};
use phagent::agent::{
    reference_actions_l_min, ActionBounds, ActorBase, Architecture, ArtifactError, InferenceError,
    InferencePolicy, NamedWeights, ObservationNormaliser, PolicyArtifact, Preset, Residual,
    TrainConfig,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

use super::support::{assert_same_artifact, observation_names, window};

/// An artifact with freshly initialised weights of `hidden_units`, the actor's output layer
/// scaled up so actions spread over the whole range, and non-trivial normalisation.
fn artifact(hidden_units: usize) -> PolicyArtifact {
    artifact_with(hidden_units, ActorBase::Absolute, observation_names())
}

/// [`artifact`] with the actor's base `actor_base` and observation `names`.
fn artifact_with(hidden_units: usize, actor_base: ActorBase, names: Vec<String>) -> PolicyArtifact {
    let architecture = Architecture {
        observation_size: 4,
        hidden_units,
        critic_count: 2,
    };
    let mut weights = architecture.initial_weights(21);
    let output = weights.tensors.get_mut("actor.l3.weight").unwrap();
    for value in &mut output.values {
        *value *= 100.0;
    }
    let manifest = Manifest::draft(
        None,
        Utc::now(),
        TrainConfig {
            hidden_units,
            actor_base,
            ..TrainConfig::preset(Preset::Td3Bc)
        },
        architecture,
        ObservationRecord {
            names,
            normalisation: ObservationNormaliser {
                mean: vec![0.0, 0.1, 25.0, 500.0],
                std: vec![0.05, 0.3, 3.0, 290.0],
            },
        },
        ActionBounds::CO2_VALVE,
        DatasetRecord {
            window: window(),
            transitions: 10,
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
    PolicyArtifact::new(manifest, weights).unwrap()
}

fn random_observations(count: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |centre: f32, half: f32| centre + half * (2.0 * rng.random::<f32>() - 1.0);
    (0..count)
        .flat_map(|_| {
            [
                draw(0.0, 0.3),
                draw(0.0, 1.0),
                draw(25.0, 10.0),
                draw(500.0, 600.0),
            ]
        })
        .collect()
}

#[test]
fn inference_policy_matches_the_tch_actor() {
    tch::set_num_threads(1);
    let artifact = artifact(256);
    let policy = InferencePolicy::from_artifact(&artifact).unwrap();
    let observations = random_observations(1000, 3);
    let reference = reference_actions_l_min(&artifact, &observations).unwrap();
    let mut max_difference = 0.0_f32;
    let (mut low, mut high, mut unsaturated) = (f32::MAX, f32::MIN, 0);
    for (observation, expected) in observations.chunks(4).zip(&reference) {
        let action = policy.decide(observation).unwrap();
        assert!((0.0..=10.0).contains(&action));
        max_difference = max_difference.max((action - expected).abs());
        low = low.min(action);
        high = high.max(action);
        unsaturated += usize::from(action > 0.01 && action < 9.99);
    }
    eprintln!("parity: max |difference| {max_difference:e} L/min, actions in [{low}, {high}], {unsaturated} of 1000 off the bounds");
    assert!(
        max_difference <= 1e-5,
        "max |difference| {max_difference} L/min"
    );
    // The comparison covers a wide part of the range, mostly off the tanh's saturation.
    assert!(high - low > 4.0, "actions span only [{low}, {high}]");
    assert!(
        unsaturated > 800,
        "{unsaturated} of 1000 actions off the bounds"
    );

    assert_eq!(
        policy.decide(&[0.0; 3]),
        Err(InferenceError::ObservationSize {
            got: 3,
            expected: 4
        })
    );
    assert_eq!(
        policy
            .decide(&[0.0, f32::NAN, 25.0, 500.0])
            .unwrap_err()
            .to_string(),
        "inference policy: observation value 1 is NaN"
    );
    assert!(policy.act(&[0.0, 0.0, f32::INFINITY, 0.0]).is_nan());
}

#[test]
fn a_residual_policy_matches_the_tch_actor_and_stays_within_its_range() {
    tch::set_num_threads(1);
    // The last entry is the reference (normalised with `artifact`'s irradiance statistics for
    // the network; the residual is added to its raw value).
    let names: Vec<String> = [
        "error_ph",
        "integral",
        "temperature_c",
        "reference_co2_l_min",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let base = ActorBase::Residual(Residual {
        residual_range_l_min: 2.0,
    });
    let artifact = artifact_with(256, base, names);
    let policy = InferencePolicy::from_artifact(&artifact).unwrap();
    let mut observations = random_observations(1000, 5);
    for o in observations.chunks_mut(4) {
        // A reference from 0 to 17 L/min: inside the valve's range and beyond it.
        o[3] = (o[3] + 100.0) / 70.0;
    }
    let reference = reference_actions_l_min(&artifact, &observations).unwrap();
    let (mut max_difference, mut max_residual, mut moved) = (0.0_f32, 0.0_f32, 0);
    for (observation, expected) in observations.chunks(4).zip(&reference) {
        let action = policy.decide(observation).unwrap();
        assert!((0.0..=10.0).contains(&action));
        max_difference = max_difference.max((action - expected).abs());
        let u_ref = observation[3].clamp(0.0, 10.0);
        max_residual = max_residual.max((action - u_ref).abs());
        moved += usize::from((action - u_ref).abs() > 0.5);
    }
    eprintln!("residual parity: max |difference| {max_difference:e} L/min, max |residual| {max_residual}, {moved} of 1000 moved > 0.5 L/min");
    assert!(max_difference <= 1e-5, "max |difference| {max_difference}");
    assert!(max_residual <= 2.0 + 1e-5, "residual {max_residual}");
    assert!(
        moved > 300,
        "only {moved} of 1000 actions off the reference"
    );

    // An observation without the reference entry cannot carry a residual actor.
    let e =
        InferencePolicy::from_artifact(&artifact_with(8, base, observation_names())).unwrap_err();
    assert!(
        e.to_string().contains("no entry \"reference_co2_l_min\""),
        "{e}"
    );
}

#[test]
fn save_and_load_round_trip() {
    let artifact = artifact(8);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v1");
    artifact.save(&path).unwrap();
    let loaded = PolicyArtifact::load(&path).unwrap();
    assert_same_artifact(&loaded, &artifact);
    let mut names: Vec<String> = fs::read_dir(&path)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        vec![MANIFEST_FILE, WEIGHTS_FILE],
        "no temporary files are left"
    );
    let observation = [0.01, 0.2, 24.0, 300.0];
    assert_eq!(
        InferencePolicy::from_artifact(&loaded)
            .unwrap()
            .decide(&observation),
        InferencePolicy::from_artifact(&artifact)
            .unwrap()
            .decide(&observation)
    );
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A saved artifact in a fresh directory, with its manifest as JSON for editing.
struct Saved {
    _root: tempfile::TempDir,
    dir: std::path::PathBuf,
    manifest: serde_json::Value,
}

impl Saved {
    fn new() -> Self {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("policy");
        artifact(8).save(&dir).unwrap();
        let manifest = serde_json::from_slice(&fs::read(dir.join(MANIFEST_FILE)).unwrap()).unwrap();
        Self {
            _root: root,
            dir,
            manifest,
        }
    }

    fn write_manifest(&self) {
        fs::write(
            self.dir.join(MANIFEST_FILE),
            serde_json::to_vec_pretty(&self.manifest).unwrap(),
        )
        .unwrap();
    }

    /// Replaces the weights file and, when `fix_checksum`, the manifest's checksum with it.
    fn write_weights(&mut self, bytes: &[u8], fix_checksum: bool) {
        fs::write(self.dir.join(WEIGHTS_FILE), bytes).unwrap();
        if fix_checksum {
            self.manifest["weights"]["sha256"] = sha256_hex(bytes).into();
            self.write_manifest();
        }
    }

    fn load_error(&self) -> (ArtifactError, String) {
        let error = PolicyArtifact::load(&self.dir).unwrap_err();
        let text = error.to_string();
        (error, text)
    }

    fn manifest_path(&self) -> String {
        self.dir.join(MANIFEST_FILE).display().to_string()
    }

    fn weights_path(&self) -> String {
        self.dir.join(WEIGHTS_FILE).display().to_string()
    }
}

fn weights_bytes(dir: &Path) -> Vec<u8> {
    fs::read(dir.join(WEIGHTS_FILE)).unwrap()
}

#[test]
fn truncated_weights_are_refused() {
    let mut saved = Saved::new();
    let bytes = weights_bytes(&saved.dir);
    let truncated = &bytes[..bytes.len() / 2];
    let recorded = saved.manifest["weights"]["sha256"]
        .as_str()
        .unwrap()
        .to_owned();
    saved.write_weights(truncated, false);
    let (error, text) = saved.load_error();
    assert!(matches!(error, ArtifactError::Checksum { .. }));
    assert_eq!(
        text,
        format!(
            "policy manifest {}: weights checksum {recorded} does not match file {} ({})",
            saved.manifest_path(),
            saved.weights_path(),
            sha256_hex(truncated)
        )
    );
    // With a matching checksum the truncation is caught by the format check.
    saved.write_weights(truncated, true);
    let (error, text) = saved.load_error();
    assert!(matches!(error, ArtifactError::Weights { .. }), "{text}");
    assert!(
        text.starts_with(&format!(
            "policy weights {}: weights: not a valid safetensors file",
            saved.weights_path()
        )),
        "{text}"
    );
}

#[test]
fn a_wrong_checksum_is_refused() {
    let mut saved = Saved::new();
    saved.manifest["weights"]["sha256"] = "ab".repeat(32).into();
    saved.write_manifest();
    let (error, text) = saved.load_error();
    assert!(matches!(error, ArtifactError::Checksum { .. }));
    assert!(text.contains(&format!(
        "weights checksum {} does not match",
        "ab".repeat(32)
    )));
}

#[test]
fn a_wrong_observation_size_is_refused() {
    let mut edited = Saved::new();
    edited.manifest["observation"]["names"]
        .as_array_mut()
        .unwrap()
        .pop();
    edited.write_manifest();
    let (error, text) = edited.load_error();
    assert!(matches!(error, ArtifactError::ObservationSize { .. }));
    assert_eq!(
        text,
        format!(
            "policy manifest {}: observation names has 3 values, the networks take 4",
            edited.manifest_path()
        )
    );
    // Networks of another size than the manifest's architecture are refused too.
    let mut resized = Saved::new();
    resized.manifest["architecture"]["observation_size"] = 3.into();
    for key in ["mean", "std"] {
        resized.manifest["observation"]["normalisation"][key]
            .as_array_mut()
            .unwrap()
            .pop();
    }
    resized.manifest["observation"]["names"]
        .as_array_mut()
        .unwrap()
        .pop();
    resized.write_manifest();
    let (error, text) = resized.load_error();
    assert!(matches!(error, ArtifactError::Weights { .. }), "{text}");
    assert!(
        text.ends_with("weights: tensor actor.l1.weight has shape [8, 4], expected [8, 3]"),
        "{text}"
    );
}

#[test]
fn a_manifest_from_a_newer_schema_is_refused() {
    let mut saved = Saved::new();
    saved.manifest["schema_version"] = 2.into();
    saved.manifest["field_of_the_future"] = true.into();
    saved.write_manifest();
    let (error, text) = saved.load_error();
    assert!(matches!(
        error,
        ArtifactError::SchemaTooNew { found: 2, .. }
    ));
    assert_eq!(
        text,
        format!(
            "policy manifest {}: schema version 2 is newer than the newest known (1)",
            saved.manifest_path()
        )
    );
}

#[test]
fn non_finite_weights_are_refused() {
    let mut saved = Saved::new();
    let mut weights = NamedWeights::from_safetensors(&weights_bytes(&saved.dir)).unwrap();
    weights
        .tensors
        .get_mut("critic1.joint.weight")
        .unwrap()
        .values[5] = f32::NAN;
    let bytes = weights.to_safetensors().unwrap();
    saved.write_weights(&bytes, true);
    let (error, text) = saved.load_error();
    assert!(matches!(
        error,
        ArtifactError::NonFiniteWeight { index: 5, .. }
    ));
    assert_eq!(
        text,
        format!(
            "policy weights {}: tensor critic1.joint.weight holds a non-finite value (NaN) at index 5",
            saved.weights_path()
        )
    );
}

/// `phagent policy --store DIR add DIR` refuses each corrupted artifact with the library's
/// message (the file and the value), exit code 1, and stores nothing.
#[test]
fn the_policy_add_command_refuses_corrupted_artifacts() {
    type Corrupt = fn(&mut Saved);
    type Needles = fn(&Saved) -> Vec<String>;
    let cases: [(&str, Corrupt, Needles); 5] = [
        (
            "truncated weights",
            |s| {
                let bytes = weights_bytes(&s.dir);
                s.write_weights(&bytes[..bytes.len() / 3], true);
            },
            |s| {
                vec![format!(
                    "policy weights {}: weights: not a valid safetensors file",
                    s.weights_path()
                )]
            },
        ),
        (
            "wrong checksum",
            |s| {
                s.manifest["weights"]["sha256"] = "cd".repeat(32).into();
                s.write_manifest();
            },
            |s| {
                vec![
                    s.manifest_path(),
                    s.weights_path(),
                    format!("weights checksum {}", "cd".repeat(32)),
                ]
            },
        ),
        (
            "wrong observation size",
            |s| {
                s.manifest["observation"]["names"]
                    .as_array_mut()
                    .unwrap()
                    .push("ph_s3".into());
                s.write_manifest();
            },
            |s| {
                vec![format!(
                    "policy manifest {}: observation names has 5 values, the networks take 4",
                    s.manifest_path()
                )]
            },
        ),
        (
            "newer schema",
            |s| {
                s.manifest["schema_version"] = 7.into();
                s.write_manifest();
            },
            |s| {
                vec![format!(
                    "policy manifest {}: schema version 7 is newer than the newest known (1)",
                    s.manifest_path()
                )]
            },
        ),
        (
            "weights outside the artifact",
            |s| {
                s.manifest["weights"]["file"] = "../elsewhere.safetensors".into();
                s.write_manifest();
            },
            |s| {
                vec![
                    s.manifest_path(),
                    "\"../elsewhere.safetensors\" is not a plain file name".to_string(),
                ]
            },
        ),
    ];
    let store_root = tempfile::tempdir().unwrap();
    let store = store_root.path().join("store");
    for (name, corrupt, needles) in cases {
        let mut saved = Saved::new();
        corrupt(&mut saved);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_phagent"))
            .args(["policy", "--store"])
            .arg(&store)
            .arg("add")
            .arg(&saved.dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
        assert!(
            stderr.contains(&saved.dir.display().to_string()),
            "{name}: {stderr}"
        );
        for needle in needles(&saved) {
            assert!(
                stderr.contains(&needle),
                "{name}: {needle:?} missing in {stderr}"
            );
        }
        let stored = fs::read_dir(store.join("versions")).map_or(0, |d| d.count());
        assert_eq!(stored, 0, "{name}: nothing is stored");
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

    /// Any finite observation of plausible magnitude gets an action inside the bounds.
    #[test]
    fn decisions_stay_in_bounds(observation in proptest::collection::vec(-1e6_f32..1e6, 4)) {
        let policy = InferencePolicy::from_artifact(&artifact(8)).unwrap();
        let action = policy.decide(&observation).unwrap();
        proptest::prop_assert!((0.0..=10.0).contains(&action), "action {}", action);
    }

    /// Whatever arrives (NaN, infinities, extremes), `act` is NaN or inside the bounds.
    #[test]
    fn act_is_nan_or_in_bounds(observation in proptest::collection::vec(proptest::num::f32::ANY, 4)) {
        let policy = InferencePolicy::from_artifact(&artifact(8)).unwrap();
        let action = policy.act(&observation);
        proptest::prop_assert!(action.is_nan() || (0.0..=10.0).contains(&action), "action {}", action);
        if observation.iter().any(|v| !v.is_finite()) {
            proptest::prop_assert!(action.is_nan());
        }
    }
}
