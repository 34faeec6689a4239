//! One actor–critic learner: online and target networks, their Adam optimisers and the
//! gradient step of DDPG / TD3+BC.
//!
//! The step, in normalised units (observations standardised, actions in [−1, 1]):
//! - target: y = r + γ (1 − terminal) · min_k Q'_k(s', clip(π'(s') + clip(σ·N, −c, c), −1, 1))
//!   (one critic: no min; σ = 0: no smoothing);
//! - critics: Σ_k MSE(Q_k(s, a), y);
//! - every `policy_delay` critic steps (after pre-training): actor loss
//!   −λ·mean Q_1(s, π(s)) + w_bc · MSE(π(s), a), with λ = 1 (DDPG) or α / mean|Q_1(s, π(s))|
//!   (TD3+BC, λ treated as a constant), then a soft update of every target with τ. π is the
//!   actor through its head (`agent::head`); for a residual actor the BC target `a` is the
//!   reference's action instead of the dataset's.
//!
//! Invariants: targets start as copies of the online networks; optimisers start fresh; the
//! only random draw (smoothing noise) comes from the seeded smoothing stream. The actor's
//! tensors live in one buffer, all critics' in another, each target group in a buffer of the
//! same layout (`agent::optimiser`): an Adam step and a soft update are a few ops per group,
//! with libtorch's per-tensor arithmetic.

use tch::nn::VarStore;
use tch::{Device, Kind, Reduction, Tensor};

use crate::agent::config::{Algorithm, TrainConfig};
use crate::agent::head::ActionHead;
use crate::agent::networks::{
    observation_tensor, ActorNet, Architecture, CriticNet, NetworkError, Source, TensorNormaliser,
};
use crate::agent::normalise::ObservationNormaliser;
use crate::agent::optimiser::{bind_in_buffer, soft_update, FlatAdam};
use crate::agent::replay::Batch;
use crate::agent::rng::{Stream, TrainingRng};
use crate::agent::weights::NamedWeights;

/// What one gradient step measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct StepStats {
    /// Critic MSE, averaged over the critics.
    pub(crate) critic_loss: f64,
    /// Mean Q_1(s, a) over the batch's dataset actions.
    pub(crate) mean_q: f64,
    /// Actor loss and BC MSE, when the actor was updated.
    pub(crate) actor: Option<(f64, f64)>,
}

pub(crate) struct Learner {
    config: TrainConfig,
    architecture: Architecture,
    head: ActionHead,
    normaliser: TensorNormaliser,
    _actor_store: VarStore,
    _critic_store: VarStore,
    actor: ActorNet,
    critics: Vec<CriticNet>,
    target_actor: ActorNet,
    target_critics: Vec<CriticNet>,
    actor_optimiser: FlatAdam,
    critic_optimiser: FlatAdam,
    /// The target actor's and the target critics' buffers (the layouts of the optimisers').
    target_actor_buffer: Tensor,
    target_critics_buffer: Tensor,
    noise: TrainingRng,
    critic_steps: usize,
    /// Factor on the BC MSE (1 / action variance, or 1).
    bc_scale: f64,
}

fn column(values: &[f32]) -> Result<Tensor, NetworkError> {
    Ok(Tensor::f_from_slice(values)?.f_reshape([-1, 1])?)
}

fn scalar(tensor: &Tensor) -> Result<f64, NetworkError> {
    Ok(tensor.f_double_value(&[])?)
}

impl Learner {
    /// A learner starting from `weights` (which must fit `architecture`), its actor's output
    /// turned into actions by `head` (whose bounds are the learner's).
    pub(crate) fn new(
        config: &TrainConfig,
        architecture: Architecture,
        head: ActionHead,
        normaliser: &ObservationNormaliser,
        weights: &NamedWeights,
    ) -> Result<Self, NetworkError> {
        architecture.check(weights)?;
        let actor_store = VarStore::new(Device::Cpu);
        let critic_store = VarStore::new(Device::Cpu);
        let actor = ActorNet::new(&architecture, weights, &Source::Trainable(&actor_store))?;
        let target_actor = ActorNet::new(&architecture, weights, &Source::Constant)?;
        let mut critics = Vec::new();
        let mut target_critics = Vec::new();
        for k in 0..architecture.critic_count {
            critics.push(CriticNet::new(
                &architecture,
                k,
                weights,
                &Source::Trainable(&critic_store),
            )?);
            target_critics.push(CriticNet::new(
                &architecture,
                k,
                weights,
                &Source::Constant,
            )?);
        }
        let actor_optimiser = FlatAdam::new("actor", &actor.tensors(), config.actor_learning_rate)?;
        let critic_tensors: Vec<&Tensor> = critics.iter().flat_map(|c| c.tensors()).collect();
        let critic_optimiser =
            FlatAdam::new("critics", &critic_tensors, config.critic_learning_rate)?;
        let target_actor_tensors = target_actor.tensors();
        let target_actor_buffer = bind_in_buffer("target actor", &target_actor_tensors)?;
        let target_critic_tensors: Vec<&Tensor> =
            target_critics.iter().flat_map(|c| c.tensors()).collect();
        let target_critics_buffer = bind_in_buffer("target critics", &target_critic_tensors)?;
        Ok(Self {
            config: config.clone(),
            architecture,
            head,
            normaliser: TensorNormaliser::new(normaliser)?,
            _actor_store: actor_store,
            _critic_store: critic_store,
            actor,
            critics,
            target_actor,
            target_critics,
            actor_optimiser,
            critic_optimiser,
            target_actor_buffer,
            target_critics_buffer,
            noise: TrainingRng::new(config.seed, Stream::SmoothingNoise),
            critic_steps: 0,
            bc_scale: 1.0,
        })
    }

    fn smoothing_noise(&mut self, rows: usize) -> Result<Option<Tensor>, NetworkError> {
        let sigma = self.config.target_noise_sigma as f32;
        if sigma == 0.0 {
            return Ok(None);
        }
        let clip = self.config.target_noise_clip as f32;
        let values: Vec<f32> = (0..rows)
            .map(|_| (sigma * self.noise.standard_normal()).clamp(-clip, clip))
            .collect();
        Ok(Some(column(&values)?))
    }

    /// One gradient step on `batch`; the actor (and targets) are updated only when
    /// `actor_allowed` and the policy delay says so.
    pub(crate) fn step(
        &mut self,
        batch: &Batch,
        actor_allowed: bool,
    ) -> Result<StepStats, NetworkError> {
        let n = self.architecture.observation_size;
        let raw_observations = observation_tensor(&batch.observations, n)?;
        let raw_next_observations = observation_tensor(&batch.next_observations, n)?;
        let observations = self.normaliser.apply(&raw_observations);
        let next_observations = self.normaliser.apply(&raw_next_observations);
        let actions_normalised: Vec<f32> = batch
            .actions_l_min
            .iter()
            .map(|&a| self.head.bounds().to_normalised(a))
            .collect();
        let actions = column(&actions_normalised)?;
        let rewards = column(&batch.rewards)?;
        let not_terminal = 1.0 - column(&batch.terminal)?;
        let noise = self.smoothing_noise(batch.len())?;

        let gamma = self.config.discount_gamma;
        let target = tch::no_grad(|| {
            let mut next_actions = self.head.normalised_tensor(
                &raw_next_observations,
                &self.target_actor.forward(&next_observations),
            );
            if let Some(noise) = &noise {
                next_actions = (next_actions + noise).clamp(-1.0, 1.0);
            }
            let mut next_q = self.target_critics[0].forward(&next_observations, &next_actions);
            for critic in &self.target_critics[1..] {
                next_q = next_q.minimum(&critic.forward(&next_observations, &next_actions));
            }
            &rewards + gamma * &not_terminal * next_q
        });

        let q_values: Vec<Tensor> = self
            .critics
            .iter()
            .map(|critic| critic.forward(&observations, &actions))
            .collect();
        let mut critic_loss = q_values[0].mse_loss(&target, Reduction::Mean);
        for q in &q_values[1..] {
            critic_loss += q.mse_loss(&target, Reduction::Mean);
        }
        self.critic_optimiser.backward_step(&critic_loss)?;
        self.critic_steps += 1;
        let stats_critic = scalar(&critic_loss)? / self.critics.len() as f64;
        let mean_q = scalar(&q_values[0].detach().mean(Kind::Float))?;

        let actor = if actor_allowed && self.critic_steps % self.config.policy_delay == 0 {
            Some(self.actor_step(&raw_observations, &observations, &actions)?)
        } else {
            None
        };
        Ok(StepStats {
            critic_loss: stats_critic,
            mean_q,
            actor,
        })
    }

    /// The actor's update; the BC term compares with the dataset's `actions`, or for a
    /// residual actor with its reference's action.
    fn actor_step(
        &mut self,
        raw_observations: &Tensor,
        observations: &Tensor,
        actions: &Tensor,
    ) -> Result<(f64, f64), NetworkError> {
        // The actor loss needs gradients through the critic, not for its weights: freezing them
        // for this backward saves that work (the critic's own step zeroes its grads anyway).
        for tensor in self.critics[0].tensors() {
            let _ = tensor.set_requires_grad(false);
        }
        let policy_actions = self
            .head
            .normalised_tensor(raw_observations, &self.actor.forward(observations));
        let q = self.critics[0].forward(observations, &policy_actions);
        let bc_target = self
            .head
            .reference_normalised_tensor(raw_observations)
            .unwrap_or_else(|| actions.shallow_clone());
        let bc = policy_actions.mse_loss(&bc_target, Reduction::Mean);
        let q_term = match self.config.algorithm {
            Algorithm::Ddpg => -q.mean(Kind::Float),
            Algorithm::Td3Bc => {
                let mean_abs_q = scalar(&q.detach().abs().mean(Kind::Float))?;
                let lambda = self.config.td3_bc_alpha / mean_abs_q.max(1e-6);
                -lambda * q.mean(Kind::Float)
            }
        };
        let actor_loss = q_term + (self.config.bc_weight * self.bc_scale) * &bc;
        self.actor_optimiser.backward_step(&actor_loss)?;
        for tensor in self.critics[0].tensors() {
            let _ = tensor.set_requires_grad(true);
        }
        self.soft_update_targets()?;
        Ok((scalar(&actor_loss)?, scalar(&bc)?))
    }

    fn soft_update_targets(&mut self) -> Result<(), NetworkError> {
        let tau = self.config.target_update_tau;
        soft_update(
            &self.target_actor_buffer,
            self.actor_optimiser.parameters(),
            tau,
        )?;
        soft_update(
            &self.target_critics_buffer,
            self.critic_optimiser.parameters(),
            tau,
        )
    }

    /// With `bc_relative_to_action_variance`, divides the BC MSE by the variance of
    /// `actions_l_min` in normalised units (floored); otherwise leaves it unscaled.
    pub(crate) fn scale_bc_by_actions(&mut self, actions_l_min: impl Iterator<Item = f32>) {
        if !self.config.bc_relative_to_action_variance {
            self.bc_scale = 1.0;
            return;
        }
        let (mut count, mut sum, mut squares) = (0.0_f64, 0.0_f64, 0.0_f64);
        for a in actions_l_min {
            let x = f64::from(self.head.bounds().to_normalised(a));
            count += 1.0;
            sum += x;
            squares += x * x;
        }
        let variance = if count > 0.0 {
            (squares / count - (sum / count).powi(2)).max(0.0)
        } else {
            1.0
        };
        self.bc_scale = 1.0 / variance.max(crate::agent::config::MIN_BC_ACTION_VARIANCE);
    }

    /// Sets the BC weight for the following steps.
    pub(crate) fn set_bc_weight(&mut self, bc_weight: f64) {
        self.config.bc_weight = bc_weight;
    }

    /// The online actor and critic weights.
    pub(crate) fn export(&self) -> Result<NamedWeights, NetworkError> {
        let mut weights = NamedWeights::default();
        self.actor.export(&mut weights)?;
        for critic in &self.critics {
            critic.export(&mut weights)?;
        }
        Ok(weights)
    }
}
