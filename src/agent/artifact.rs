//! The policy artifact: a directory with the weights (`weights.safetensors`: actor and
//! critics) and a manifest (`manifest.json`) describing and fingerprinting them.
//!
//! Invariants:
//! - A [`PolicyArtifact`] in memory is consistent: its manifest's weights checksum is the
//!   SHA-256 of the encoded weights, the weights fit the architecture, the observation names
//!   and normalisation statistics have the observation size, every weight is finite.
//! - [`PolicyArtifact::load`] re-establishes all of that from disk and refuses anything else
//!   with an error naming the file and the values; a manifest of a newer schema is refused
//!   before its other fields are read.
//! - [`PolicyArtifact::save`] never overwrites an artifact: it refuses a directory that already
//!   has a manifest, writes the weights first and the manifest last (each through a temporary
//!   file renamed into place), so a manifest is only ever seen next to its complete weights.

use std::fs;
use std::path::{Path, PathBuf};

use chrono::{DateTime, SubsecRound, Utc};
use sha2::{Digest, Sha256};

use crate::agent::config::TrainConfig;
use crate::agent::dataset::{hex, DatasetWindow};
use crate::agent::networks::{ActionBounds, Architecture};
use crate::agent::normalise::ObservationNormaliser;
use crate::agent::trainer::EpochLog;
use crate::agent::weights::{NamedWeights, WeightsError};

/// The manifest schema this build writes and the newest it reads.
pub const SCHEMA_VERSION: u32 = 1;
/// File name of the manifest inside an artifact directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// File name of the weights inside an artifact directory.
pub const WEIGHTS_FILE: &str = "weights.safetensors";

/// Observation names and the normalisation frozen with them.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationRecord {
    /// Component names, in order.
    pub names: Vec<String>,
    /// Statistics applied before the actor.
    pub normalisation: ObservationNormaliser,
}

/// What the policy was trained on.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetRecord {
    /// The window of the (recent) data.
    pub window: DatasetWindow,
    /// Transitions of the window.
    pub transitions: usize,
    /// Historical transitions added before them (fine-tuning; 0 offline).
    pub historical_transitions: usize,
    /// SHA-256 fingerprint of names, historical and recent transitions.
    pub sha256: String,
}

/// How the run went.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingMetrics {
    /// Training epochs run.
    pub epochs: usize,
    /// Gradient steps run, critic pre-training included.
    pub gradient_steps: usize,
    /// Wall time of the steps, s.
    pub wall_time_s: f64,
    /// The last epoch's log entry.
    pub last_epoch: Option<EpochLog>,
}

/// The weights file and its checksum.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightsRecord {
    /// File name inside the artifact directory.
    pub file: String,
    /// SHA-256 of the file, lowercase hex.
    pub sha256: String,
}

/// The manifest, as `manifest.json` holds it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Schema of this manifest.
    pub schema_version: u32,
    /// This version's id: creation time and the start of the weights checksum.
    pub version_id: String,
    /// The version this one was fine-tuned from.
    pub parent: Option<String>,
    /// Creation time, UTC.
    #[serde(with = "crate::agent::dataset::rfc3339")]
    pub created: DateTime<Utc>,
    /// Algorithm and every hyperparameter of the run.
    pub hyperparameters: TrainConfig,
    /// Network sizes.
    pub architecture: Architecture,
    /// Observation names and normalisation.
    pub observation: ObservationRecord,
    /// Action range, L/min.
    pub action_bounds: ActionBounds,
    /// The training data.
    pub dataset: DatasetRecord,
    /// The run's metrics.
    pub training: TrainingMetrics,
    /// The weights file.
    pub weights: WeightsRecord,
}

impl Manifest {
    /// A manifest without version id and checksum (filled in by [`PolicyArtifact::new`]).
    #[allow(clippy::too_many_arguments)]
    pub fn draft(
        parent: Option<String>,
        created: DateTime<Utc>,
        hyperparameters: TrainConfig,
        architecture: Architecture,
        observation: ObservationRecord,
        action_bounds: ActionBounds,
        dataset: DatasetRecord,
        training: TrainingMetrics,
    ) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            version_id: String::new(),
            parent,
            created,
            hyperparameters,
            architecture,
            observation,
            action_bounds,
            dataset,
            training,
            weights: WeightsRecord {
                file: WEIGHTS_FILE.to_owned(),
                sha256: String::new(),
            },
        }
    }
}

/// Why an artifact was refused; each names the file concerned.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    /// Reading or writing a file failed.
    #[error("policy artifact {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON of the schema.
    #[error("policy manifest {path}: {message}")]
    ManifestFormat {
        /// The manifest file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// The manifest comes from a newer schema than this build knows.
    #[error(
        "policy manifest {path}: schema version {found} is newer than the newest known ({known})"
    )]
    SchemaTooNew {
        /// The manifest file.
        path: PathBuf,
        /// Its schema version.
        found: u64,
        /// [`SCHEMA_VERSION`].
        known: u32,
    },
    /// The weights file's SHA-256 differs from the manifest's.
    #[error("policy manifest {path}: weights checksum {expected} does not match file {weights_path} ({actual})")]
    Checksum {
        /// The manifest file.
        path: PathBuf,
        /// The weights file.
        weights_path: PathBuf,
        /// Checksum in the manifest.
        expected: String,
        /// Checksum of the file.
        actual: String,
    },
    /// The weights file cannot be decoded or does not fit the architecture.
    #[error("policy weights {path}: {source}")]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// What is wrong.
        source: WeightsError,
    },
    /// A weight is NaN or infinite.
    #[error("policy weights {path}: tensor {tensor} holds a non-finite value ({value}) at index {index}")]
    NonFiniteWeight {
        /// The weights file.
        path: PathBuf,
        /// Tensor name.
        tensor: String,
        /// Flat index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// Observation names, normalisation and networks disagree on the observation size.
    #[error("policy manifest {path}: {what} has {got} values, the networks take {expected}")]
    ObservationSize {
        /// The manifest file.
        path: PathBuf,
        /// Which part of the manifest.
        what: &'static str,
        /// Its size.
        got: usize,
        /// The networks' observation size.
        expected: usize,
    },
    /// A value of the manifest is unusable (bounds, statistics, file name).
    #[error("policy manifest {path}: {what}")]
    Invalid {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong, with the value.
        what: String,
    },
    /// The target directory already holds an artifact.
    #[error("policy artifact {path}: already exists, artifacts are never overwritten")]
    AlreadyExists {
        /// The existing manifest.
        path: PathBuf,
    },
}

/// A policy version: manifest and weights.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyArtifact {
    /// The manifest.
    pub manifest: Manifest,
    /// Actor (`actor.*`) and critic (`critic0.*`, `critic1.*`) weights.
    pub weights: NamedWeights,
}

fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ArtifactError + '_ {
    move |source| ArtifactError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Checks everything but the checksum; `manifest_path` and `weights_path` name the files in
/// errors (for an artifact in memory: the paths it would be saved under).
fn verify(
    manifest: &Manifest,
    weights: &NamedWeights,
    manifest_path: &Path,
    weights_path: &Path,
) -> Result<(), ArtifactError> {
    let path = manifest_path.to_owned();
    let architecture = manifest.architecture;
    let expected = architecture.observation_size;
    let observation = &manifest.observation;
    for (what, got) in [
        ("observation names", observation.names.len()),
        ("normalisation mean", observation.normalisation.mean.len()),
        ("normalisation std", observation.normalisation.std.len()),
    ] {
        if got != expected {
            return Err(ArtifactError::ObservationSize {
                path,
                what,
                got,
                expected,
            });
        }
    }
    if !observation.normalisation.is_valid() {
        return Err(ArtifactError::Invalid {
            path,
            what: format!(
                "normalisation statistics mean {:?} std {:?} are not finite with std >= {}",
                observation.normalisation.mean,
                observation.normalisation.std,
                crate::agent::normalise::MIN_STD
            ),
        });
    }
    let bounds = manifest.action_bounds;
    if !bounds.is_valid() {
        return Err(ArtifactError::Invalid {
            path,
            what: format!(
                "action bounds [{}, {}] L/min are not a finite range",
                bounds.min_l_min, bounds.max_l_min
            ),
        });
    }
    architecture
        .check(weights)
        .map_err(|source| ArtifactError::Weights {
            path: weights_path.to_owned(),
            source,
        })?;
    if let Some((tensor, index, value)) = weights.first_non_finite() {
        return Err(ArtifactError::NonFiniteWeight {
            path: weights_path.to_owned(),
            tensor: tensor.to_owned(),
            index,
            value,
        });
    }
    Ok(())
}

impl PolicyArtifact {
    /// Completes a draft manifest (checksum, version id, schema version) and checks the whole.
    pub fn new(mut manifest: Manifest, weights: NamedWeights) -> Result<Self, ArtifactError> {
        let weights_path = PathBuf::from(WEIGHTS_FILE);
        verify(&manifest, &weights, Path::new(MANIFEST_FILE), &weights_path)?;
        let bytes = weights
            .to_safetensors()
            .map_err(|source| ArtifactError::Weights {
                path: weights_path,
                source,
            })?;
        let sha256 = sha256_hex(&bytes);
        manifest.schema_version = SCHEMA_VERSION;
        // The manifest stores milliseconds: keep the in-memory value equal to the saved one.
        manifest.created = manifest.created.trunc_subsecs(3);
        manifest.version_id = format!(
            "{}-{}",
            manifest.created.format("%Y%m%dT%H%M%S%.3fZ"),
            &sha256[..12]
        );
        manifest.weights = WeightsRecord {
            file: WEIGHTS_FILE.to_owned(),
            sha256,
        };
        Ok(Self { manifest, weights })
    }

    /// Writes the artifact into `dir` (created if absent); refuses a directory that already
    /// holds a manifest.
    pub fn save(&self, dir: &Path) -> Result<(), ArtifactError> {
        let manifest_path = dir.join(MANIFEST_FILE);
        if manifest_path.exists() {
            return Err(ArtifactError::AlreadyExists {
                path: manifest_path,
            });
        }
        fs::create_dir_all(dir).map_err(io_error(dir))?;
        let weights_path = dir.join(&self.manifest.weights.file);
        let bytes = self
            .weights
            .to_safetensors()
            .map_err(|source| ArtifactError::Weights {
                path: weights_path.clone(),
                source,
            })?;
        let actual = sha256_hex(&bytes);
        if actual != self.manifest.weights.sha256 {
            return Err(ArtifactError::Checksum {
                path: manifest_path,
                weights_path,
                expected: self.manifest.weights.sha256.clone(),
                actual,
            });
        }
        let json = serde_json::to_vec_pretty(&self.manifest).map_err(|e| {
            ArtifactError::ManifestFormat {
                path: manifest_path.clone(),
                message: e.to_string(),
            }
        })?;
        write_atomically(&weights_path, &bytes)?;
        write_atomically(&manifest_path, &json)
    }

    /// Reads and verifies the artifact in `dir`.
    pub fn load(dir: &Path) -> Result<Self, ArtifactError> {
        let manifest_path = dir.join(MANIFEST_FILE);
        let text = fs::read(&manifest_path).map_err(io_error(&manifest_path))?;
        let format_error = |message: String| ArtifactError::ManifestFormat {
            path: manifest_path.clone(),
            message,
        };
        let value: serde_json::Value =
            serde_json::from_slice(&text).map_err(|e| format_error(e.to_string()))?;
        let found = value
            .get("schema_version")
            .and_then(serde_json::Value::as_u64)
            .ok_or_else(|| format_error("schema_version is missing or not an integer".into()))?;
        if found > u64::from(SCHEMA_VERSION) {
            return Err(ArtifactError::SchemaTooNew {
                path: manifest_path,
                found,
                known: SCHEMA_VERSION,
            });
        }
        let manifest: Manifest =
            serde_json::from_value(value).map_err(|e| format_error(e.to_string()))?;
        let file = &manifest.weights.file;
        if file.is_empty() || file.contains(['/', '\\']) || file == ".." {
            return Err(ArtifactError::Invalid {
                path: manifest_path,
                what: format!("weights file {file:?} is not a plain file name"),
            });
        }
        let weights_path = dir.join(file);
        let bytes = fs::read(&weights_path).map_err(io_error(&weights_path))?;
        let actual = sha256_hex(&bytes);
        if actual != manifest.weights.sha256 {
            return Err(ArtifactError::Checksum {
                path: manifest_path,
                weights_path,
                expected: manifest.weights.sha256.clone(),
                actual,
            });
        }
        let weights =
            NamedWeights::from_safetensors(&bytes).map_err(|source| ArtifactError::Weights {
                path: weights_path.clone(),
                source,
            })?;
        verify(&manifest, &weights, &manifest_path, &weights_path)?;
        Ok(Self { manifest, weights })
    }
}

/// Writes `bytes` to `path` through a temporary sibling, synced, then renamed into place.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ArtifactError> {
    use std::io::Write;
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(format!(".partial.{}", std::process::id()));
    let temporary = PathBuf::from(temporary);
    let mut file = fs::File::create(&temporary).map_err(io_error(&temporary))?;
    file.write_all(bytes).map_err(io_error(&temporary))?;
    file.sync_all().map_err(io_error(&temporary))?;
    fs::rename(&temporary, path).map_err(io_error(path))
}
