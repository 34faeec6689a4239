//! Training and fine-tuning: behaviour cloning learns a PI-like law, TD3+BC stays finite and
//! learns values with the terminal mask, runs repeat bit for bit, fine-tuning only reads its
//! parent.

use phagent::agent::{
    fine_tune, train, ActorBase, Dataset, InferencePolicy, Phase, PolicyArtifact, Preset, Residual,
    TrainError, Transition,
};

use super::support::{
    assert_same_artifact, hash_files, pi_like_dataset, tiny_config, window, CENTRE_L_MIN,
    GAIN_L_MIN_PER_PH,
};

fn setup() {
    tch::set_num_threads(1);
}

/// Variance of the dataset actions in normalised units ([−1, 1] for 0–10 L/min).
fn normalised_action_variance(dataset: &Dataset) -> f64 {
    let values: Vec<f64> = dataset
        .transitions
        .iter()
        .map(|t| f64::from((t.action_l_min - CENTRE_L_MIN) / 5.0))
        .collect();
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64
}

#[test]
fn behaviour_cloning_learns_a_pi_like_law() {
    setup();
    let dataset = pi_like_dataset(4000, 1, GAIN_L_MIN_PER_PH);
    let config = tiny_config(Preset::BehaviourCloning, 16, 250, 8);
    let outcome = train(&dataset, &config).unwrap();

    // Bound: the targets have variance Var(a) = 6.4² · 0.2²/12 + 0.4² · 1/12 + (0.1/5)² ≈ 0.150
    // in normalised units (computed from the data below); predicting the mean gives an MSE of
    // Var(a), the exact law gives the noise floor 0.0004. Explaining 95 % of the variance
    // (MSE < 0.05 · Var(a) ≈ 0.0075, 19 × the floor) means the net has learned the law.
    let variance = normalised_action_variance(&dataset);
    assert!((0.13..0.17).contains(&variance), "variance {variance}");
    let first = outcome.log.epochs.first().unwrap().bc_mse.unwrap();
    let last = outcome.log.epochs.last().unwrap().bc_mse.unwrap();
    assert!(
        first > 2.0 * last,
        "bc mse fell only from {first} to {last}"
    );
    assert!(
        last < 0.05 * variance,
        "bc mse {last} is not below {}",
        0.05 * variance
    );

    // The learned gain: du/de at the operating point, finite difference over ±0.05 pH.
    let policy = InferencePolicy::from_artifact(&outcome.artifact).unwrap();
    let at = |error: f32| policy.act(&[error, 0.0, 25.0, 500.0]);
    let gain = (at(0.05) - at(-0.05)) / 0.1;
    assert!(
        (-38.4..=-25.6).contains(&gain),
        "learned gain {gain} L/min per pH, the law has {GAIN_L_MIN_PER_PH}"
    );
    let integral_gain =
        (policy.act(&[0.0, 0.25, 25.0, 500.0]) - policy.act(&[0.0, -0.25, 25.0, 500.0])) / 0.5;
    eprintln!(
        "bc: mse first {first:.5} last {last:.5} (bound {:.5}), gain {gain:.2} L/min per pH, integral gain {integral_gain:.2}",
        0.05 * variance
    );
    assert!(
        (-3.0..=-1.0).contains(&integral_gain),
        "integral gain {integral_gain}"
    );
}

/// A dataset of constant reward 1 where every transition is (or none is) terminal: the
/// values are then Q = 1 (no bootstrap) or Q = 1 / (1 − γ).
fn constant_reward_dataset(terminal: bool) -> Dataset {
    let mut dataset = pi_like_dataset(512, 2, GAIN_L_MIN_PER_PH);
    for transition in &mut dataset.transitions {
        transition.reward = 1.0;
        transition.terminal = terminal;
    }
    dataset
}

#[test]
fn td3_bc_stays_finite_and_respects_the_terminal_mask() {
    setup();
    for (terminal, expected_q) in [(false, 2.0), (true, 1.0)] {
        let dataset = constant_reward_dataset(terminal);
        let config = phagent::agent::TrainConfig {
            discount_gamma: 0.5,
            target_update_tau: 0.05,
            critic_pretraining_steps: 100,
            ..tiny_config(Preset::Td3Bc, 16, 300, 4)
        };
        let outcome = train(&dataset, &config).unwrap();
        let log = &outcome.log.epochs;
        assert_eq!(log.len(), 5);
        assert_eq!(log[0].phase, Phase::CriticPretraining);
        assert!(log[0].actor_loss.is_none());
        for entry in &log[1..] {
            assert!(entry.critic_loss.is_finite() && entry.mean_q.is_finite());
            assert!(entry.actor_loss.unwrap().is_finite());
            assert!(entry.bc_mse.unwrap().is_finite());
        }
        let mean_q = log.last().unwrap().mean_q;
        eprintln!("td3+bc: terminal {terminal}: mean q {mean_q:.4}, expected {expected_q}");
        assert!(
            (mean_q - expected_q).abs() < 0.15 * expected_q,
            "terminal {terminal}: mean q {mean_q}, expected {expected_q}"
        );
        assert_eq!(
            outcome.artifact.manifest.training.gradient_steps,
            100 + 1200
        );
        assert_eq!(outcome.artifact.weights.tensors.len(), 6 + 2 * 8);
    }
}

#[test]
fn the_paper_preset_trains_one_critic() {
    setup();
    let dataset = pi_like_dataset(256, 3, GAIN_L_MIN_PER_PH);
    let config = tiny_config(Preset::Paper, 8, 50, 2);
    let outcome = train(&dataset, &config).unwrap();
    let manifest = &outcome.artifact.manifest;
    assert_eq!(manifest.architecture.critic_count, 1);
    assert_eq!(manifest.observation.normalisation.std, vec![1.0; 4]);
    assert_eq!(outcome.artifact.weights.tensors.len(), 6 + 8);
    assert!(outcome
        .log
        .epochs
        .iter()
        .all(|e| e.actor_loss.unwrap().is_finite()));
}

#[test]
fn the_same_seed_gives_the_same_weights() {
    setup();
    let dataset = pi_like_dataset(512, 4, GAIN_L_MIN_PER_PH);
    let config = tiny_config(Preset::Td3Bc, 8, 100, 2);
    let first = train(&dataset, &config).unwrap();
    let second = train(&dataset, &config).unwrap();
    assert_eq!(first.artifact.weights, second.artifact.weights);
    assert_eq!(first.log, second.log);
    assert_eq!(
        first.artifact.manifest.weights.sha256,
        second.artifact.manifest.weights.sha256
    );
    let other_seed = phagent::agent::TrainConfig { seed: 8, ..config };
    let third = train(&dataset, &other_seed).unwrap();
    assert_ne!(first.artifact.weights, third.artifact.weights);
}

#[test]
fn bad_data_is_refused_before_training() {
    setup();
    let mut dataset = pi_like_dataset(64, 5, GAIN_L_MIN_PER_PH);
    dataset.transitions[3].observation.push(0.0);
    let error = train(&dataset, &tiny_config(Preset::Td3Bc, 8, 10, 1)).unwrap_err();
    assert_eq!(
        error.to_string(),
        "dataset recent: transition 3: observation has 5 values, the buffer expects 4"
    );
    let mut config = tiny_config(Preset::Td3Bc, 8, 10, 1);
    config.target_update_tau = 0.0;
    let dataset = pi_like_dataset(64, 5, GAIN_L_MIN_PER_PH);
    assert!(matches!(
        train(&dataset, &config),
        Err(TrainError::Config(_))
    ));
}

#[test]
fn fine_tuning_reads_the_parent_and_names_it() {
    setup();
    let historical = pi_like_dataset(1000, 6, GAIN_L_MIN_PER_PH);
    let parent = train(&historical, &tiny_config(Preset::Td3Bc, 16, 200, 2))
        .unwrap()
        .artifact;
    let root = tempfile::tempdir().unwrap();
    let parent_dir = root.path().join("parent");
    parent.save(&parent_dir).unwrap();
    let before = hash_files(&parent_dir);
    let parent_on_disk = PolicyArtifact::load(&parent_dir).unwrap();

    // Recent data from a gentler law (−20 L/min per pH), later than the historical window.
    let mut recent = pi_like_dataset(300, 7, -20.0);
    recent.window.start = window().end;
    recent.window.end = window().end + chrono::Duration::hours(12);
    let mut config = tiny_config(Preset::Td3Bc, 16, 100, 5);
    config.fine_tune.epochs = 5;
    config.fine_tune.replay_capacity = 800;
    config.fine_tune.protected_historical_fraction = 0.25;
    config.fine_tune.bc_weight_decay_per_epoch = 0.5;
    config.fine_tune.bc_weight_floor = 0.2;
    let outcome = fine_tune(&parent_on_disk, &recent, &historical.transitions, &config).unwrap();
    let candidate = &outcome.artifact;

    assert_eq!(
        hash_files(&parent_dir),
        before,
        "the parent's files changed"
    );
    assert_same_artifact(&PolicyArtifact::load(&parent_dir).unwrap(), &parent);
    let manifest = &candidate.manifest;
    assert_eq!(
        manifest.parent.as_deref(),
        Some(parent.manifest.version_id.as_str())
    );
    assert_ne!(manifest.version_id, parent.manifest.version_id);
    assert_ne!(candidate.weights, parent.weights);
    assert_eq!(manifest.observation, parent.manifest.observation);
    assert_eq!(manifest.dataset.transitions, 300);
    assert_eq!(manifest.dataset.historical_transitions, 1000);
    assert_eq!(manifest.dataset.window, recent.window);
    let bc_weights: Vec<f64> = outcome.log.epochs.iter().map(|e| e.bc_weight).collect();
    assert_eq!(bc_weights, vec![1.0, 0.5, 0.25, 0.2, 0.2]);

    // The candidate is a new directory; the parent's directory refuses it.
    let candidate_dir = root.path().join("candidate");
    candidate.save(&candidate_dir).unwrap();
    assert_same_artifact(&PolicyArtifact::load(&candidate_dir).unwrap(), candidate);
    let error = candidate.save(&parent_dir).unwrap_err();
    assert!(
        error
            .to_string()
            .ends_with("already exists, artifacts are never overwritten"),
        "{error}"
    );
    assert_eq!(hash_files(&parent_dir), before);

    // Data with other observation names does not fit the parent.
    let mut renamed = recent.clone();
    renamed.observation_names[0] = "ph_error".into();
    let error = fine_tune(&parent, &renamed, &[], &config).unwrap_err();
    assert!(error.to_string().contains("observation names"), "{error}");
    let bad_historical = vec![Transition {
        observation: vec![0.0; 3],
        ..historical.transitions[0].clone()
    }];
    let error = fine_tune(&parent, &recent, &bad_historical, &config).unwrap_err();
    assert_eq!(
        error.to_string(),
        "dataset historical: transition 0: observation has 3 values, the buffer expects 4"
    );
}

#[test]
fn a_masked_observation_never_moves_the_action_and_an_unknown_one_is_refused() {
    setup();
    let dataset = pi_like_dataset(600, 4, GAIN_L_MIN_PER_PH);
    let mut config = tiny_config(Preset::BehaviourCloning, 8, 40, 1);
    config.masked_observations = vec!["irradiance_w_m2".into()];
    let outcome = train(&dataset, &config).unwrap();
    let policy = InferencePolicy::from_artifact(&outcome.artifact).unwrap();
    let low = policy.act(&[0.02, 0.1, 25.0, 0.0]);
    let high = policy.act(&[0.02, 0.1, 25.0, 1000.0]);
    assert_eq!(low, high, "a masked irradiance changed the action");
    assert_ne!(
        policy.act(&[0.02, 0.1, 25.0, 500.0]),
        policy.act(&[-0.08, 0.1, 25.0, 500.0]),
        "the error must still move the action"
    );
    config.masked_observations = vec!["co2".into()];
    let refused = train(&dataset, &config).unwrap_err();
    assert!(
        matches!(refused, TrainError::UnknownObservation { ref name, .. } if name == "co2"),
        "{refused}"
    );
}

/// [`pi_like_dataset`] whose last entry is a reference controller: the law's noise-free action.
fn dataset_with_reference(count: usize, seed: u64) -> Dataset {
    let mut dataset = pi_like_dataset(count, seed, GAIN_L_MIN_PER_PH);
    dataset.observation_names[3] = "reference_co2_l_min".into();
    let law = |o: &[f32]| (CENTRE_L_MIN + GAIN_L_MIN_PER_PH * o[0] - 2.0 * o[1]).clamp(0.0, 10.0);
    for t in &mut dataset.transitions {
        t.observation[3] = law(&t.observation);
        t.next_observation[3] = law(&t.next_observation);
    }
    dataset
}

#[test]
fn a_residual_actor_starts_at_its_reference_and_is_regularised_towards_it() {
    setup();
    let dataset = dataset_with_reference(2000, 8);
    let residual = ActorBase::Residual(Residual {
        residual_range_l_min: 2.0,
    });
    let deviation = |artifact: &PolicyArtifact| -> (f32, f32) {
        let policy = InferencePolicy::from_artifact(artifact).unwrap();
        let deviations: Vec<f32> = dataset
            .transitions
            .iter()
            .map(|t| (policy.act(&t.observation) - t.observation[3]).abs())
            .collect();
        let mean = deviations.iter().sum::<f32>() / deviations.len() as f32;
        (mean, deviations.iter().copied().fold(0.0, f32::max))
    };
    // Before any actor update (critic pre-training only) the actor is the reference: its
    // output layer starts within ±3e−3, a residual of a few hundredths of a L/min at most.
    let mut config = tiny_config(Preset::Td3Bc, 16, 100, 0);
    config.actor_base = residual;
    config.critic_pretraining_steps = 100;
    let (mean, max) = deviation(&train(&dataset, &config).unwrap().artifact);
    assert!(
        max < 0.05,
        "untrained residual: mean {mean}, max {max} L/min"
    );

    // TD3+BC with a critic term: the BC term pulls towards the reference, not towards the
    // noisy logged action, and the action never leaves the residual's range.
    let mut config = tiny_config(Preset::Td3Bc, 16, 200, 3);
    config.actor_base = residual;
    config.td3_bc_alpha = 10.0;
    let trained = train(&dataset, &config).unwrap().artifact;
    let (mean, max) = deviation(&trained);
    eprintln!("residual td3+bc: mean |a − ref| {mean:.3}, max {max:.3} L/min");
    assert!(max <= 2.0 + 1e-5, "the residual left its range: {max}");
    assert_eq!(trained.manifest.hyperparameters.actor_base, residual);
    // Without the critic term (pure BC) the same training holds the reference.
    config.td3_bc_alpha = 0.0;
    let (bc_mean, bc_max) = deviation(&train(&dataset, &config).unwrap().artifact);
    eprintln!("residual bc: mean |a − ref| {bc_mean:.3}, max {bc_max:.3} L/min");
    assert!(
        bc_mean < 0.1 && bc_mean < mean / 3.0,
        "pure BC residual: mean {bc_mean} (with the critic {mean})"
    );
    config.td3_bc_alpha = 10.0;

    // Fine-tuning keeps the parent's base: a config asking for another one is refused.
    let mut absolute = tiny_config(Preset::Td3Bc, 16, 10, 1);
    absolute.fine_tune.epochs = 1;
    let error = fine_tune(&trained, &dataset, &[], &absolute).unwrap_err();
    assert!(error.to_string().contains("actor base"), "{error}");
    // A residual actor needs the reference entry in the data.
    let plain = pi_like_dataset(200, 9, GAIN_L_MIN_PER_PH);
    let error = train(&plain, &config).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("no entry \"reference_co2_l_min\""),
        "{error}"
    );
}
