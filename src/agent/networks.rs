//! The actor and critic networks as the paper describes them, in tch, with their initial
//! weights and their conversion to and from [`NamedWeights`].
//!
//! - Actor: `n → h` ReLU, `h → h` ReLU, `h → 1` tanh; the tanh output is the normalised action
//!   in [−1, 1], scaled to L/min by [`ActionBounds`] outside the network.
//! - Critic: an observation branch (`n → h`, ReLU) and an action branch (`1 → h`, ReLU),
//!   concatenated (`2h`), then `2h → h` ReLU and `h → 1`: a scalar Q.
//!
//! Invariants: weight names and shapes are exactly [`Architecture::shapes`]; initial weights
//! come from the training RNG (PyTorch's default uniform ±1/√fan_in, output layers ±3e−3 as in
//! the DDPG paper); tch ops on these networks cannot fail on shape once the inputs have
//! `observation_size` columns, which the trainer checks at its boundary.

use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::agent::rng::{Stream, TrainingRng};
use crate::agent::weights::{NamedWeights, WeightsError};

/// Sizes that fix every weight shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    /// Values in an observation.
    pub observation_size: usize,
    /// Units per hidden layer.
    pub hidden_units: usize,
    /// Critics (1, or 2 for twin critics).
    pub critic_count: usize,
}

/// Range of the action, L/min.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionBounds {
    /// Lowest CO2 flow, L/min.
    pub min_l_min: f32,
    /// Highest CO2 flow, L/min.
    pub max_l_min: f32,
}

impl ActionBounds {
    /// The plant's CO2 valve range, 0–10 L/min.
    pub const CO2_VALVE: ActionBounds = ActionBounds {
        min_l_min: 0.0,
        max_l_min: 10.0,
    };

    /// Finite and `min < max`.
    pub fn is_valid(&self) -> bool {
        self.min_l_min.is_finite() && self.max_l_min.is_finite() && self.min_l_min < self.max_l_min
    }

    /// Centre of the range, L/min.
    pub fn centre_l_min(&self) -> f32 {
        0.5 * (self.min_l_min + self.max_l_min)
    }

    /// Half the width of the range, L/min.
    pub fn half_range_l_min(&self) -> f32 {
        0.5 * (self.max_l_min - self.min_l_min)
    }

    /// L/min to [−1, 1] (not clamped).
    pub fn to_normalised(&self, action_l_min: f32) -> f32 {
        (action_l_min - self.centre_l_min()) / self.half_range_l_min()
    }

    /// [−1, 1] to L/min, clamped into the bounds.
    pub fn to_l_min(&self, normalised: f32) -> f32 {
        (self.centre_l_min() + self.half_range_l_min() * normalised)
            .clamp(self.min_l_min, self.max_l_min)
    }
}

/// Why networks could not be built or evaluated.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// The weights do not fit the architecture.
    #[error("networks: {0}")]
    Weights(#[from] WeightsError),
    /// libtorch refused an operation.
    #[error("networks: libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// The actor's head does not fit the observation.
    #[error("networks: {0}")]
    Head(#[from] crate::agent::head::HeadError),
    /// A group of tensors could not be put into one buffer.
    #[error("networks: {what}: {detail}")]
    FlatBuffer {
        /// The group (actor, critics, targets).
        what: String,
        /// What went wrong, naming the tensor by its index in the group.
        detail: String,
    },
    /// Observations whose length is not a multiple of the observation size.
    #[error("networks: {values} observation values are not a whole number of {observation_size}-value observations")]
    ObservationValues {
        /// Values given.
        values: usize,
        /// Values per observation.
        observation_size: usize,
    },
}

/// One layer's names: `(prefix, inputs, outputs)`.
type LayerSpec = (String, usize, usize);

impl Architecture {
    fn actor_layers(&self) -> Vec<LayerSpec> {
        let (n, h) = (self.observation_size, self.hidden_units);
        vec![
            ("actor.l1".into(), n, h),
            ("actor.l2".into(), h, h),
            ("actor.l3".into(), h, 1),
        ]
    }

    fn critic_layers(&self, critic: usize) -> Vec<LayerSpec> {
        let (n, h) = (self.observation_size, self.hidden_units);
        vec![
            (format!("critic{critic}.observation"), n, h),
            (format!("critic{critic}.action"), 1, h),
            (format!("critic{critic}.joint"), 2 * h, h),
            (format!("critic{critic}.output"), h, 1),
        ]
    }

    fn layers(&self) -> Vec<LayerSpec> {
        let mut layers = self.actor_layers();
        for critic in 0..self.critic_count {
            layers.extend(self.critic_layers(critic));
        }
        layers
    }

    /// Every weight name with its shape: actor first, then each critic.
    pub fn shapes(&self) -> Vec<(String, Vec<usize>)> {
        self.layers()
            .into_iter()
            .flat_map(|(prefix, inputs, outputs)| {
                [
                    (format!("{prefix}.weight"), vec![outputs, inputs]),
                    (format!("{prefix}.bias"), vec![outputs]),
                ]
            })
            .collect()
    }

    /// Checks that `weights` hold exactly the tensors of this architecture.
    pub fn check(&self, weights: &NamedWeights) -> Result<(), WeightsError> {
        let shapes = self.shapes();
        for (name, shape) in &shapes {
            weights.get(name, shape)?;
        }
        if let Some(extra) = weights
            .tensors
            .keys()
            .find(|name| !shapes.iter().any(|(n, _)| n == *name))
        {
            return Err(WeightsError::Shape {
                name: extra.clone(),
                got: weights.tensors[extra].shape.clone(),
                expected: Vec::new(),
            });
        }
        Ok(())
    }

    /// Fresh weights drawn from the initialisation stream of `seed`.
    pub fn initial_weights(&self, seed: u64) -> NamedWeights {
        let mut rng = TrainingRng::new(seed, Stream::Initialisation);
        let mut weights = NamedWeights::default();
        for (prefix, inputs, outputs) in self.layers() {
            let is_output = prefix.ends_with(".l3") || prefix.ends_with(".output");
            let bound = if is_output {
                3e-3
            } else {
                1.0 / (inputs as f32).sqrt()
            };
            let mut draw = |count: usize| -> Vec<f32> {
                (0..count).map(|_| rng.uniform(-bound, bound)).collect()
            };
            let weight = draw(outputs * inputs);
            let bias = draw(outputs);
            weights.insert(format!("{prefix}.weight"), vec![outputs, inputs], weight);
            weights.insert(format!("{prefix}.bias"), vec![outputs], bias);
        }
        weights
    }
}

/// A fully connected layer over tch tensors.
pub(crate) struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, Some(&self.bias))
    }
}

/// Where a network's tensors come from.
pub(crate) enum Source<'a> {
    /// Trainable variables of a var store, initialised from the weights.
    Trainable(&'a VarStore),
    /// Plain tensors without gradients (target networks, evaluation).
    Constant,
}

fn tensor_of(weights: &NamedWeights, name: &str, shape: &[usize]) -> Result<Tensor, NetworkError> {
    let tensor = weights.get(name, shape)?;
    let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
    Ok(Tensor::f_from_slice(&tensor.values)?.f_reshape(dims.as_slice())?)
}

fn layer(
    weights: &NamedWeights,
    source: &Source<'_>,
    (prefix, inputs, outputs): &LayerSpec,
) -> Result<Linear, NetworkError> {
    let weight = tensor_of(weights, &format!("{prefix}.weight"), &[*outputs, *inputs])?;
    let bias = tensor_of(weights, &format!("{prefix}.bias"), &[*outputs])?;
    Ok(match source {
        Source::Trainable(store) => {
            let mut path = store.root();
            for part in prefix.split('.') {
                path = path / part;
            }
            Linear {
                weight: path.f_var_copy("weight", &weight)?,
                bias: path.f_var_copy("bias", &bias)?,
            }
        }
        Source::Constant => Linear { weight, bias },
    })
}

fn export_layer(
    out: &mut NamedWeights,
    (prefix, inputs, outputs): &LayerSpec,
    layer: &Linear,
) -> Result<(), NetworkError> {
    for (suffix, tensor, shape) in [
        ("weight", &layer.weight, vec![*outputs, *inputs]),
        ("bias", &layer.bias, vec![*outputs]),
    ] {
        let flat = tensor.detach().f_flatten(0, -1)?;
        let values = Vec::<f32>::try_from(&flat)?;
        out.insert(format!("{prefix}.{suffix}"), shape, values);
    }
    Ok(())
}

/// The actor: observation (normalised) to normalised action.
pub(crate) struct ActorNet {
    specs: Vec<LayerSpec>,
    layers: Vec<Linear>,
}

impl ActorNet {
    pub(crate) fn new(
        architecture: &Architecture,
        weights: &NamedWeights,
        source: &Source<'_>,
    ) -> Result<Self, NetworkError> {
        let specs = architecture.actor_layers();
        let layers = specs
            .iter()
            .map(|spec| layer(weights, source, spec))
            .collect::<Result<_, _>>()?;
        Ok(Self { specs, layers })
    }

    /// `[B, n]` → `[B, 1]` in [−1, 1].
    pub(crate) fn forward(&self, observations: &Tensor) -> Tensor {
        let h1 = self.layers[0].forward(observations).relu();
        let h2 = self.layers[1].forward(&h1).relu();
        self.layers[2].forward(&h2).tanh()
    }

    pub(crate) fn export(&self, out: &mut NamedWeights) -> Result<(), NetworkError> {
        for (spec, layer) in self.specs.iter().zip(&self.layers) {
            export_layer(out, spec, layer)?;
        }
        Ok(())
    }

    pub(crate) fn tensors(&self) -> Vec<&Tensor> {
        self.layers
            .iter()
            .flat_map(|l| [&l.weight, &l.bias])
            .collect()
    }
}

/// A critic: (normalised observation, normalised action) to Q.
pub(crate) struct CriticNet {
    specs: Vec<LayerSpec>,
    layers: Vec<Linear>,
}

impl CriticNet {
    pub(crate) fn new(
        architecture: &Architecture,
        critic: usize,
        weights: &NamedWeights,
        source: &Source<'_>,
    ) -> Result<Self, NetworkError> {
        let specs = architecture.critic_layers(critic);
        let layers = specs
            .iter()
            .map(|spec| layer(weights, source, spec))
            .collect::<Result<_, _>>()?;
        Ok(Self { specs, layers })
    }

    /// `[B, n]`, `[B, 1]` → `[B, 1]`.
    pub(crate) fn forward(&self, observations: &Tensor, actions: &Tensor) -> Tensor {
        let observation_branch = self.layers[0].forward(observations).relu();
        let action_branch = self.layers[1].forward(actions).relu();
        let joint = Tensor::cat(&[observation_branch, action_branch], 1);
        let hidden = self.layers[2].forward(&joint).relu();
        self.layers[3].forward(&hidden)
    }

    pub(crate) fn export(&self, out: &mut NamedWeights) -> Result<(), NetworkError> {
        for (spec, layer) in self.specs.iter().zip(&self.layers) {
            export_layer(out, spec, layer)?;
        }
        Ok(())
    }

    pub(crate) fn tensors(&self) -> Vec<&Tensor> {
        self.layers
            .iter()
            .flat_map(|l| [&l.weight, &l.bias])
            .collect()
    }
}

/// Observations (row-major, `B × n`) as a `[B, n]` float tensor.
pub(crate) fn observation_tensor(
    values: &[f32],
    observation_size: usize,
) -> Result<Tensor, NetworkError> {
    if observation_size == 0 || values.len() % observation_size != 0 {
        return Err(NetworkError::ObservationValues {
            values: values.len(),
            observation_size,
        });
    }
    let rows = (values.len() / observation_size) as i64;
    Ok(Tensor::f_from_slice(values)?.f_reshape([rows, observation_size as i64])?)
}

/// `(x − mean) / std` on a `[B, n]` tensor, with `[n]` statistics as tensors.
pub(crate) struct TensorNormaliser {
    mean: Tensor,
    std: Tensor,
}

impl TensorNormaliser {
    pub(crate) fn new(
        normaliser: &crate::agent::ObservationNormaliser,
    ) -> Result<Self, NetworkError> {
        Ok(Self {
            mean: Tensor::f_from_slice(&normaliser.mean)?,
            std: Tensor::f_from_slice(&normaliser.std)?,
        })
    }

    pub(crate) fn apply(&self, observations: &Tensor) -> Tensor {
        (observations - &self.mean) / &self.std
    }
}

/// The tch actor of an artifact evaluated on a batch of raw observations (row-major, `B × n`),
/// in L/min: the reference the inference policy is parity-tested against, and a batched
/// evaluator for offline studies.
pub fn reference_actions_l_min(
    artifact: &crate::agent::PolicyArtifact,
    observations: &[f32],
) -> Result<Vec<f32>, NetworkError> {
    let manifest = &artifact.manifest;
    let architecture = manifest.architecture;
    let actor = ActorNet::new(&architecture, &artifact.weights, &Source::Constant)?;
    let normaliser = TensorNormaliser::new(&manifest.observation.normalisation)?;
    let head = crate::agent::head::ActionHead::new(
        manifest.action_bounds,
        &manifest.hyperparameters.actor_base,
        &manifest.observation.names,
    )?;
    let input = observation_tensor(observations, architecture.observation_size)?;
    let normalised =
        tch::no_grad(|| head.normalised_tensor(&input, &actor.forward(&normaliser.apply(&input))));
    let flat = normalised
        .to_kind(Kind::Float)
        .to_device(Device::Cpu)
        .flatten(0, -1);
    let values = Vec::<f32>::try_from(&flat)?;
    let bounds = manifest.action_bounds;
    Ok(values.into_iter().map(|a| bounds.to_l_min(a)).collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panicking unwrap is how a test reports failure
mod tests {
    use super::*;

    #[test]
    fn initial_weights_fit_the_architecture_and_are_seeded() {
        let architecture = Architecture {
            observation_size: 3,
            hidden_units: 4,
            critic_count: 2,
        };
        let weights = architecture.initial_weights(1);
        architecture.check(&weights).unwrap();
        assert_eq!(weights.tensors.len(), 6 + 2 * 8);
        assert_eq!(weights.tensors["critic1.joint.weight"].shape, vec![4, 8]);
        assert_eq!(architecture.initial_weights(1), weights);
        assert_ne!(architecture.initial_weights(2), weights);
        let single = Architecture {
            critic_count: 1,
            ..architecture
        };
        assert!(
            single.check(&weights).is_err(),
            "an extra critic is refused"
        );
    }

    #[test]
    fn trainable_networks_export_the_weights_they_were_built_from() {
        let architecture = Architecture {
            observation_size: 2,
            hidden_units: 3,
            critic_count: 1,
        };
        let weights = architecture.initial_weights(4);
        let store = VarStore::new(Device::Cpu);
        let actor = ActorNet::new(&architecture, &weights, &Source::Trainable(&store)).unwrap();
        let critic =
            CriticNet::new(&architecture, 0, &weights, &Source::Trainable(&store)).unwrap();
        let mut exported = NamedWeights::default();
        actor.export(&mut exported).unwrap();
        critic.export(&mut exported).unwrap();
        assert_eq!(exported, weights);
        assert_eq!(store.trainable_variables().len(), 6 + 8);
        let observations = observation_tensor(&[0.5, -1.0, 2.0, 0.0], 2).unwrap();
        let actions = actor.forward(&observations);
        assert_eq!(actions.size(), vec![2, 1]);
        assert_eq!(critic.forward(&observations, &actions).size(), vec![2, 1]);
        assert!(observation_tensor(&[1.0, 2.0, 3.0], 2).is_err());
    }

    #[test]
    fn action_bounds_map_both_ways() {
        let bounds = ActionBounds::CO2_VALVE;
        assert_eq!(bounds.to_normalised(7.5), 0.5);
        assert_eq!(bounds.to_l_min(-1.0), 0.0);
        assert_eq!(bounds.to_l_min(1.5), 10.0);
        assert!(!ActionBounds {
            min_l_min: 1.0,
            max_l_min: 1.0
        }
        .is_valid());
    }
}
