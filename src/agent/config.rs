//! Training configuration: the algorithm, its hyperparameters and the fine-tuning schedule,
//! with documented defaults and named presets.
//!
//! Invariants: a config that passes [`TrainConfig::validate`] can be trained with: learning
//! rates positive, γ in [0, 1), τ in (0, 1], batch, epoch length and delay positive, fractions
//! in [0, 1]. The config is serialised into every artifact's manifest as trained.
//!
//! Defaults are the `td3_bc` preset: TD3+BC (twin critics, target smoothing, policy delay 2,
//! α = 2.5, observation normalisation) with the paper's learning rates, γ, τ and batch. They
//! are provisional until the simulation study measures the alternatives; the `paper` preset
//! reproduces the paper's plain DDPG as closely as the paper states it.

use std::fmt;
use std::str::FromStr;

/// The floor of the action variance that divides the BC MSE (normalised units; a standard
/// deviation of 0.05 L/min on the 0–10 L/min range).
pub const MIN_BC_ACTION_VARIANCE: f64 = 1e-4;

/// The actor objective.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// Deterministic policy gradient: the actor maximises Q, plus `bc_weight` × BC MSE.
    Ddpg,
    /// TD3+BC: the actor minimises −λ·Q + `bc_weight` × BC MSE with λ = α / mean|Q|.
    Td3Bc,
}

/// Named presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// The paper: plain DDPG, one critic, no smoothing, no delay, no normalisation.
    Paper,
    /// TD3+BC with the paper's learning rates (the default).
    Td3Bc,
    /// Pure behaviour cloning: TD3+BC with α = 0 (the critic is trained but never used).
    BehaviourCloning,
    /// The study's measured best: TD3+BC as a ±2 L/min residual on the observation's
    /// reference PI, α = 10, 1 000 critic-only steps first, the raw error and the measured CO2
    /// flow masked, 64 units, learning rates 3e−4, 12 epochs of 500 steps; fine-tuning with
    /// half of each batch from the historical data and the BC weight decaying by 0.95 per
    /// epoch to a floor of 0.3.
    Residual,
}

impl Preset {
    /// Every preset, for help texts.
    pub const ALL: [Preset; 4] = [
        Preset::Paper,
        Preset::Td3Bc,
        Preset::BehaviourCloning,
        Preset::Residual,
    ];

    /// The preset's name as the command line and config files spell it.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Td3Bc => "td3_bc",
            Preset::BehaviourCloning => "behaviour_cloning",
            Preset::Residual => "residual",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = ConfigError;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| ConfigError::UnknownPreset(name.to_owned()))
    }
}

/// The nightly fine-tuning schedule (Step 3 of the paper).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FineTuneConfig {
    /// Epochs per fine-tuning run (paper: 50).
    pub epochs: usize,
    /// FIFO capacity of the replay buffer, transitions: historical data first, then the recent
    /// data replaces the oldest (paper: "progressively replaced"). Default 100 000 (≈ 11.5 days
    /// of 10 s ticks at 24 h activity, more than the four to eight days a run sees).
    pub replay_capacity: usize,
    /// Share of each batch drawn from a protected copy of the historical data, [0, 1]
    /// (0 = off, as in the paper).
    pub protected_historical_fraction: f64,
    /// Factor applied to the BC weight after each fine-tuning epoch (1 = constant).
    pub bc_weight_decay_per_epoch: f64,
    /// The BC weight never decays below this value.
    pub bc_weight_floor: f64,
}

impl Default for FineTuneConfig {
    fn default() -> Self {
        Self {
            epochs: 50,
            replay_capacity: 100_000,
            protected_historical_fraction: 0.0,
            bc_weight_decay_per_epoch: 1.0,
            bc_weight_floor: 0.0,
        }
    }
}

/// A residual actor's settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Residual {
    /// The actor's output moves the action at most this far from the reference, L/min.
    pub residual_range_l_min: f64,
}

/// What the actor's output is.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ActorBase {
    /// The action itself (the paper): the tanh output scaled to the action bounds.
    #[default]
    Absolute,
    /// A residual on the observation's reference PI (`reference_co2_l_min`):
    /// `clamp(u_ref + range·tanh(·), bounds)`. The BC term then pulls the actor towards the
    /// reference (a residual of 0), not towards the logged action; the critics still learn
    /// from the logged actions.
    Residual(Residual),
}

/// Everything a training or fine-tuning run needs besides data.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The actor objective (default TD3+BC).
    pub algorithm: Algorithm,
    /// Units per hidden layer of actor and critics (paper: 256).
    pub hidden_units: usize,
    /// Adam learning rate of the actor (paper: 1e−5).
    pub actor_learning_rate: f64,
    /// Adam learning rate of the critics (paper: 1e−4).
    pub critic_learning_rate: f64,
    /// Discount factor γ (paper: 0.9).
    pub discount_gamma: f64,
    /// Soft target update rate τ (paper: 0.01).
    pub target_update_tau: f64,
    /// Mini-batch size (paper: 64).
    pub batch_size: usize,
    /// Gradient steps per epoch (MATLAB's NumStepsPerEpoch default: 500).
    pub gradient_steps_per_epoch: usize,
    /// Epochs of offline training (paper: 4000).
    pub epochs: usize,
    /// Critic-only gradient steps before the first actor update (they evaluate the initial
    /// actor: for fine-tuning, the parent policy). Default 0.
    pub critic_pretraining_steps: usize,
    /// Two critics and a min target (TD3); one critic otherwise.
    pub twin_critics: bool,
    /// Standard deviation of the target policy smoothing noise, normalised action units
    /// (0 = off; TD3: 0.2).
    pub target_noise_sigma: f64,
    /// Clip of the smoothing noise, normalised action units (TD3: 0.5).
    pub target_noise_clip: f64,
    /// Critic updates per actor and target update (TD3: 2; DDPG: 1).
    pub policy_delay: usize,
    /// Normalise observations by the dataset's mean and standard deviation.
    pub normalise_observations: bool,
    /// TD3+BC's α in λ = α / mean|Q| (2.5 in the TD3+BC paper; 0 = pure BC).
    pub td3_bc_alpha: f64,
    /// Weight of the BC term, MSE between actor and dataset action in [−1, 1] units.
    pub bc_weight: f64,
    /// Divide the BC MSE by the variance of the data's actions (normalised units, floored at
    /// [`MIN_BC_ACTION_VARIANCE`]), so that `bc_weight` and α mean the same whatever the spread
    /// of the logged actions: a PI that holds the valve in a narrow band otherwise gives a BC
    /// term too weak to hold the actor near the data.
    pub bc_relative_to_action_variance: bool,
    /// Observation entries (by name) that actor and critics never see: their normalisation
    /// maps them to 0 ([`crate::agent::normalise::ObservationNormaliser::mask`]). Empty: all
    /// are seen (the paper).
    pub masked_observations: Vec<String>,
    /// What the actor's output is (default: the action itself).
    pub actor_base: ActorBase,
    /// The fine-tuning schedule.
    pub fine_tune: FineTuneConfig,
    /// Seed of every random draw of a run.
    pub seed: u64,
    /// Print one line per epoch to stderr.
    pub print_epochs: bool,
    /// Show a progress bar on stderr when it is a terminal and the run has at least
    /// 10 000 gradient steps.
    pub progress_bar: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self::preset(Preset::Td3Bc)
    }
}

/// A config value that cannot be trained with.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// A key holds a value outside its range.
    #[error("train config {key}: {value} is outside {range}")]
    OutOfRange {
        /// The key path, e.g. `fine_tune.bc_weight_floor`.
        key: &'static str,
        /// The value found.
        value: f64,
        /// The allowed range, in words.
        range: &'static str,
    },
    /// No preset has this name.
    #[error(
        "train config: unknown preset {0:?} (known: paper, td3_bc, behaviour_cloning, residual)"
    )]
    UnknownPreset(String),
    /// A training config file that cannot be read or does not parse (an unknown key, a value
    /// of the wrong type), with the key's path.
    #[error("train config file {file}: {message}")]
    File {
        /// The file.
        file: String,
        /// What is wrong, with the key's path.
        message: String,
    },
}

impl TrainConfig {
    /// The config of a named preset.
    pub fn preset(preset: Preset) -> Self {
        let td3_bc = Self {
            algorithm: Algorithm::Td3Bc,
            hidden_units: 256,
            actor_learning_rate: 1e-5,
            critic_learning_rate: 1e-4,
            discount_gamma: 0.9,
            target_update_tau: 0.01,
            batch_size: 64,
            gradient_steps_per_epoch: 500,
            epochs: 4000,
            critic_pretraining_steps: 0,
            twin_critics: true,
            target_noise_sigma: 0.2,
            target_noise_clip: 0.5,
            policy_delay: 2,
            normalise_observations: true,
            td3_bc_alpha: 2.5,
            bc_weight: 1.0,
            bc_relative_to_action_variance: true,
            masked_observations: Vec::new(),
            actor_base: ActorBase::Absolute,
            fine_tune: FineTuneConfig::default(),
            seed: 0,
            print_epochs: false,
            progress_bar: true,
        };
        match preset {
            Preset::Td3Bc => td3_bc,
            Preset::Paper => Self {
                algorithm: Algorithm::Ddpg,
                twin_critics: false,
                target_noise_sigma: 0.0,
                target_noise_clip: 0.0,
                policy_delay: 1,
                normalise_observations: false,
                td3_bc_alpha: 0.0,
                bc_weight: 0.0,
                bc_relative_to_action_variance: false,
                ..td3_bc
            },
            Preset::BehaviourCloning => Self {
                td3_bc_alpha: 0.0,
                ..td3_bc
            },
            Preset::Residual => Self {
                hidden_units: 64,
                actor_learning_rate: 3e-4,
                critic_learning_rate: 3e-4,
                epochs: 12,
                td3_bc_alpha: 10.0,
                critic_pretraining_steps: 1000,
                masked_observations: vec!["co2_flow_l_min".into(), "error_ph".into()],
                actor_base: ActorBase::Residual(Residual {
                    residual_range_l_min: 2.0,
                }),
                fine_tune: FineTuneConfig {
                    protected_historical_fraction: 0.5,
                    bc_weight_decay_per_epoch: 0.95,
                    bc_weight_floor: 0.3,
                    ..FineTuneConfig::default()
                },
                ..td3_bc
            },
        }
    }

    /// A training config file (`--train-config FILE`, `nightly.train_config`): TOML with an
    /// optional `preset = "<name>"` and any key of this type as an override (`[fine_tune]` and
    /// `[actor_base.residual]` as tables); an unknown key or a value of the wrong type is refused
    /// with its path, the result is validated. The base is the preset when the file names one,
    /// else `base`; `fine_tune` is true for a fine-tune, whose base is always its parent's
    /// hyperparameters (`base`): the file's keys apply, its preset does not (a preset is where
    /// a new training starts).
    pub fn from_toml(
        text: &str,
        file: &str,
        base: &TrainConfig,
        fine_tune: bool,
    ) -> Result<TrainConfig, ConfigError> {
        let bad = |message: String| ConfigError::File {
            file: file.to_owned(),
            message,
        };
        let mut overrides: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| bad(e.message().to_owned()))?;
        let preset = match overrides.remove("preset") {
            None => None,
            Some(toml::Value::String(name)) => Some(
                name.replace('-', "_")
                    .parse::<Preset>()
                    .map_err(|e| bad(format!("preset: {e}")))?,
            ),
            Some(other) => return Err(bad(format!("preset: value {other} is not a preset name"))),
        };
        let start = match preset {
            Some(p) if !fine_tune => TrainConfig::preset(p),
            _ => base.clone(),
        };
        let mut merged = toml::Value::try_from(&start)
            .map_err(|e| bad(format!("the base config does not serialise: {e}")))?;
        merge(&mut merged, toml::Value::Table(overrides));
        let config: TrainConfig = serde_path_to_error::deserialize(merged)
            .map_err(|e| bad(format!("{}: {}", e.path(), e.inner().message())))?;
        match config.validate() {
            Err(ConfigError::OutOfRange { key, value, range }) => {
                Err(bad(format!("{key}: {value} is outside {range}")))
            }
            other => other.map(|()| config),
        }
    }

    /// [`TrainConfig::from_toml`] of the file at `path`.
    pub fn from_file(
        path: &std::path::Path,
        base: &TrainConfig,
        fine_tune: bool,
    ) -> Result<TrainConfig, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::File {
            file: file.clone(),
            message: e.to_string(),
        })?;
        TrainConfig::from_toml(&text, &file, base, fine_tune)
    }

    /// Checks every range; the first problem found is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let checks: [(&'static str, f64, bool, &'static str); 14] = [
            (
                "hidden_units",
                self.hidden_units as f64,
                self.hidden_units > 0,
                "[1, ∞)",
            ),
            (
                "actor_learning_rate",
                self.actor_learning_rate,
                self.actor_learning_rate > 0.0 && self.actor_learning_rate.is_finite(),
                "(0, ∞)",
            ),
            (
                "critic_learning_rate",
                self.critic_learning_rate,
                self.critic_learning_rate > 0.0 && self.critic_learning_rate.is_finite(),
                "(0, ∞)",
            ),
            (
                "discount_gamma",
                self.discount_gamma,
                (0.0..1.0).contains(&self.discount_gamma),
                "[0, 1)",
            ),
            (
                "target_update_tau",
                self.target_update_tau,
                self.target_update_tau > 0.0 && self.target_update_tau <= 1.0,
                "(0, 1]",
            ),
            (
                "batch_size",
                self.batch_size as f64,
                self.batch_size > 0,
                "[1, ∞)",
            ),
            (
                "gradient_steps_per_epoch",
                self.gradient_steps_per_epoch as f64,
                self.gradient_steps_per_epoch > 0,
                "[1, ∞)",
            ),
            (
                "policy_delay",
                self.policy_delay as f64,
                self.policy_delay > 0,
                "[1, ∞)",
            ),
            (
                "target_noise_sigma",
                self.target_noise_sigma,
                (0.0..=1.0).contains(&self.target_noise_sigma),
                "[0, 1]",
            ),
            (
                "target_noise_clip",
                self.target_noise_clip,
                (0.0..=1.0).contains(&self.target_noise_clip),
                "[0, 1]",
            ),
            (
                "td3_bc_alpha",
                self.td3_bc_alpha,
                self.td3_bc_alpha >= 0.0 && self.td3_bc_alpha.is_finite(),
                "[0, ∞)",
            ),
            (
                "bc_weight",
                self.bc_weight,
                self.bc_weight >= 0.0 && self.bc_weight.is_finite(),
                "[0, ∞)",
            ),
            (
                "fine_tune.protected_historical_fraction",
                self.fine_tune.protected_historical_fraction,
                (0.0..=1.0).contains(&self.fine_tune.protected_historical_fraction),
                "[0, 1]",
            ),
            (
                "fine_tune.bc_weight_decay_per_epoch",
                self.fine_tune.bc_weight_decay_per_epoch,
                self.fine_tune.bc_weight_decay_per_epoch > 0.0
                    && self.fine_tune.bc_weight_decay_per_epoch <= 1.0,
                "(0, 1]",
            ),
        ];
        for (key, value, ok, range) in checks {
            if !ok {
                return Err(ConfigError::OutOfRange { key, value, range });
            }
        }
        let floor = self.fine_tune.bc_weight_floor;
        if !(floor >= 0.0 && floor <= self.bc_weight) {
            return Err(ConfigError::OutOfRange {
                key: "fine_tune.bc_weight_floor",
                value: floor,
                range: "[0, bc_weight]",
            });
        }
        if self.fine_tune.replay_capacity == 0 {
            return Err(ConfigError::OutOfRange {
                key: "fine_tune.replay_capacity",
                value: 0.0,
                range: "[1, ∞)",
            });
        }
        if let ActorBase::Residual(r) = self.actor_base {
            let range = r.residual_range_l_min;
            if !(range > 0.0 && range.is_finite()) {
                return Err(ConfigError::OutOfRange {
                    key: "actor_base.residual.residual_range_l_min",
                    value: range,
                    range: "(0, ∞)",
                });
            }
        }
        Ok(())
    }

    /// Number of critics the config trains.
    pub fn critic_count(&self) -> usize {
        if self.twin_critics {
            2
        } else {
            1
        }
    }
}

/// `overrides` written over `base`: tables key by key, anything else replaced.
fn merge(base: &mut toml::Value, overrides: toml::Value) {
    match (base, overrides) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (key, value) in o {
                match b.get_mut(&key) {
                    Some(existing) if existing.is_table() && value.is_table() => {
                        merge(existing, value)
                    }
                    _ => {
                        b.insert(key, value);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip_by_name() {
        for preset in Preset::ALL {
            let config = TrainConfig::preset(preset);
            config.validate().unwrap();
            assert_eq!(preset.name().parse::<Preset>().unwrap(), preset);
            let json = serde_json::to_string(&config).unwrap();
            assert_eq!(serde_json::from_str::<TrainConfig>(&json).unwrap(), config);
        }
        assert_eq!(TrainConfig::default(), TrainConfig::preset(Preset::Td3Bc));
        let paper = TrainConfig::preset(Preset::Paper);
        assert_eq!(
            (paper.actor_learning_rate, paper.critic_learning_rate),
            (1e-5, 1e-4)
        );
        assert_eq!((paper.discount_gamma, paper.target_update_tau), (0.9, 0.01));
        assert_eq!(
            (paper.batch_size, paper.epochs, paper.fine_tune.epochs),
            (64, 4000, 50)
        );
        assert_eq!(paper.algorithm, Algorithm::Ddpg);
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        let check = |edit: fn(&mut TrainConfig), expected: &str| {
            let mut config = TrainConfig::default();
            edit(&mut config);
            assert_eq!(config.validate().unwrap_err().to_string(), expected);
        };
        check(
            |c| c.discount_gamma = 1.0,
            "train config discount_gamma: 1 is outside [0, 1)",
        );
        check(
            |c| c.fine_tune.bc_weight_floor = 2.0,
            "train config fine_tune.bc_weight_floor: 2 is outside [0, bc_weight]",
        );
        check(
            |c| c.batch_size = 0,
            "train config batch_size: 0 is outside [1, ∞)",
        );
        assert_eq!(
            "ppo".parse::<Preset>().unwrap_err().to_string(),
            "train config: unknown preset \"ppo\" (known: paper, td3_bc, behaviour_cloning, residual)"
        );
        check(
            |c| {
                c.actor_base = ActorBase::Residual(Residual {
                    residual_range_l_min: 0.0,
                })
            },
            "train config actor_base.residual.residual_range_l_min: 0 is outside (0, ∞)",
        );
    }

    #[test]
    fn partial_config_files_take_defaults_and_unknown_keys_are_refused() {
        let config: TrainConfig = serde_json::from_str(r#"{"seed": 9}"#).unwrap();
        assert_eq!(config.seed, 9);
        assert_eq!(config.batch_size, 64);
        assert!(serde_json::from_str::<TrainConfig>(r#"{"sed": 9}"#).is_err());
    }

    #[test]
    fn a_config_file_is_a_preset_plus_overrides_and_refuses_unknown_keys_by_path() {
        let base = TrainConfig::default();
        let c = TrainConfig::from_toml(
            "preset = \"residual\"\nseed = 7\n[fine_tune]\nepochs = 5\n",
            "t.toml",
            &base,
            false,
        )
        .unwrap();
        let residual = TrainConfig::preset(Preset::Residual);
        assert_eq!(c.seed, 7);
        assert_eq!(c.fine_tune.epochs, 5);
        assert_eq!(
            c.fine_tune.bc_weight_floor,
            residual.fine_tune.bc_weight_floor
        );
        assert_eq!(c.actor_base, residual.actor_base);
        // No preset: the base; a fine-tune keeps its parent whatever the preset says.
        let parent = TrainConfig::preset(Preset::Paper);
        let ft = TrainConfig::from_toml("preset = \"residual\"\nepochs = 3\n", "t", &parent, true)
            .unwrap();
        assert_eq!((ft.algorithm, ft.epochs), (Algorithm::Ddpg, 3));
        let err = |text: &str| {
            TrainConfig::from_toml(text, "t.toml", &base, false)
                .unwrap_err()
                .to_string()
        };
        assert!(
            err("[fine_tune]\nepoch = 5\n").contains("fine_tune"),
            "{}",
            err("[fine_tune]\nepoch = 5\n")
        );
        assert!(err("[fine_tune]\nepoch = 5\n").contains("epoch"));
        assert!(
            err("batch_size = \"64\"\n").contains("batch_size"),
            "{}",
            err("batch_size = \"64\"\n")
        );
        assert!(err("discount_gamma = 1.5\n").contains("discount_gamma: 1.5 is outside"));
        assert!(err("preset = \"ppo\"\n").contains("unknown preset"));
    }

    #[test]
    fn the_shipped_training_config_is_the_residual_preset_as_written() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/train.toml");
        let c = TrainConfig::from_file(&path, &TrainConfig::default(), false).unwrap();
        assert_eq!(c, TrainConfig::preset(Preset::Residual));
    }
}
