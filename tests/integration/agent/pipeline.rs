//! The study's pipeline on a small generated transition file: file → training dataset → `train`
//! command → artifact → [`LearnedPolicy`] in `Controller::step`; the validation gate; the
//! `finetune` command never writes into its parent; the nightly cycle's one fine-tune.

use std::path::Path;
use std::sync::Arc;

use chrono::{DateTime, Duration, TimeZone, Utc};
use phagent::agent::{
    train, validate_candidate, CostEstimate, Dataset, GateConfig, GateRejection, LearnedPolicy,
    PolicyArtifact, Preset, Verdict,
};
use phagent::control::observation::{Observation, OBSERVATION_DIM};
use phagent::control::{ControlConfig, Controller, Mode, Primary, Snapshot, TickTime};
use phagent::dataset::{read_transitions, training_dataset, DatasetTick, TransitionWriter};
use phagent::nightly::{child_options, fine_tune_candidate, DayBuffer, NightlySettings};
use phagent::training::{
    finetune_command, read_transition_rows, train_command, TrainOverrides, TrainingError,
};

use super::support::{hash_files, tiny_config};

fn start() -> DateTime<Utc> {
    Utc.with_ymd_and_hms(2023, 4, 12, 8, 0, 0).single().unwrap()
}

/// `count` consecutive active PI-like ticks (u = 5 − 32·e + integral term) with a few inactive
/// ticks at the start; the error follows a slow sine so the file looks like a controlled day.
fn write_pi_like_file(path: &Path, count: i64, seed_phase: f64) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut writer = TransitionWriter::new(file).unwrap();
    for k in 0..count {
        let active = k >= 5;
        let error = 0.08 * ((k as f64) * 0.05 + seed_phase).sin();
        let integral = 0.3 * ((k as f64) * 0.011).cos();
        let hour = 8.0 + (k as f64) * 10.0 / 3600.0;
        let angle = std::f64::consts::TAU * hour / 24.0;
        let action = (5.0 - 32.0 * error - 2.0 * integral).clamp(0.0, 10.0);
        let observation = Observation([
            20.0 + 0.1 * error,
            600.0,
            150.0,
            0.0,
            0.0,
            action,
            angle.sin(),
            angle.cos(),
            error,
            integral,
            0.8 * error,
            600.0,
            action,
        ]);
        writer
            .push(DatasetTick {
                time: TickTime::new(start() + Duration::seconds(10 * k), 7200),
                mode: if active { Mode::Pi } else { Mode::Idle },
                active,
                usable: active,
                observation,
                action_co2_l_min: action,
                reward: Some(-(error * error + 1e-6).ln()),
            })
            .unwrap();
    }
    writer.finish().unwrap();
}

fn read_dataset(path: &Path) -> phagent::agent::Dataset {
    let rows = read_transitions(std::fs::File::open(path).unwrap()).unwrap();
    training_dataset(&rows).unwrap()
}

fn agent_controller(policy: LearnedPolicy) -> Controller {
    let mut controller = Controller::new(ControlConfig {
        primary: Primary::Agent,
        ..ControlConfig::default()
    })
    .unwrap();
    controller.set_policy(Some(Arc::new(policy)));
    controller
}

#[test]
fn train_command_gives_a_policy_that_acts_through_the_control_step() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("day.csv");
    write_pi_like_file(&file, 400, 0.0);
    let dataset = read_dataset(&file);
    assert_eq!(
        dataset.transitions.len(),
        394,
        "only active→active rows train"
    );
    assert_eq!(dataset.observation_size(), OBSERVATION_DIM);

    let out = dir.path().join("policy");
    let overrides = TrainOverrides {
        epochs: Some(2),
        steps_per_epoch: Some(100),
        seed: Some(3),
        learning_rate: None,
    };
    let outcome = train_command(&file, &out, Preset::Td3Bc, None, overrides).unwrap();
    assert_eq!(outcome.artifact.manifest.training.gradient_steps, 200);
    let loaded = PolicyArtifact::load(&out).unwrap();
    let mut controller = agent_controller(LearnedPolicy::from_artifact(&loaded).unwrap());
    // Good field values at midday: the default activation rule activates and the agent acts.
    let mut agent_ticks = 0;
    for k in 0..60 {
        let time = TickTime::new(
            start() + Duration::hours(3) + Duration::seconds(10 * k),
            7200,
        );
        let ph = 8.0 + 0.05 * ((k as f64) * 0.3).sin();
        let snapshot = Snapshot::all_good([ph, 700.0, 20.0, 150.0, 0.0, 0.0, 4.0], time.utc);
        let decision = controller.step(&snapshot, time);
        assert!(decision.co2_setpoint_l_min.is_finite());
        assert!((0.0..=10.0).contains(&decision.co2_setpoint_l_min));
        if decision.mode == Mode::Agent {
            agent_ticks += 1;
        }
        assert_ne!(
            decision.mode,
            Mode::Fallback,
            "tick {k}: {:?}",
            decision.reason
        );
    }
    assert!(
        agent_ticks > 40,
        "the agent acted on {agent_ticks} of 60 ticks"
    );

    // A non-finite observation is a policy failure: the step falls back instead of acting.
    let policy = LearnedPolicy::from_artifact(&loaded).unwrap();
    let mut nan = Observation([0.0; OBSERVATION_DIM]);
    nan.0[8] = f64::NAN;
    assert!(phagent::control::policy::Policy::act(&policy, &nan).is_err());
    let mut huge = Observation([0.0; OBSERVATION_DIM]);
    huge.0[1] = 1e300;
    assert!(phagent::control::policy::Policy::act(&policy, &huge).is_err());

    // Missing file and zero epochs are named.
    let missing = dir.path().join("missing.csv");
    let e = train_command(
        &missing,
        &dir.path().join("p2"),
        Preset::Td3Bc,
        None,
        overrides,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing.csv"), "{e}");
    let zero = TrainOverrides {
        epochs: Some(0),
        ..overrides
    };
    let e = train_command(&file, &dir.path().join("p3"), Preset::Td3Bc, None, zero).unwrap_err();
    assert!(
        matches!(
            e,
            TrainingError::Zero {
                what: "--epochs",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn the_gate_accepts_a_close_policy_and_rejects_nan_weights_far_actions_and_worse_costs() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("day.csv");
    write_pi_like_file(&file, 600, 0.5);
    let recent = read_dataset(&file);
    let config = tiny_config(Preset::BehaviourCloning, 32, 200, 4);
    let candidate = train(&recent, &config).unwrap().artifact;
    let gate = GateConfig {
        max_mean_deviation_l_min: 1.0,
        max_cost_increase_fraction: 0.02,
        ..GateConfig::default()
    };
    let equal = CostEstimate {
        candidate: 100.0,
        current: 100.0,
    };
    let verdict = |candidate: &PolicyArtifact, recent: &Dataset, cost, gate: &GateConfig| {
        match validate_candidate(candidate, recent, gate, || Ok::<_, ()>(cost)) {
            Verdict::Accepted(evidence) => Ok(evidence),
            Verdict::Rejected(rejection) => Err(rejection),
            Verdict::NoEstimate(()) => unreachable!("the estimate is given"),
        }
    };
    let evidence = verdict(&candidate, &recent, equal, &gate).unwrap();
    assert_eq!(evidence.observations, recent.transitions.len());
    assert!(evidence.mean_deviation_l_min < 1.0);
    assert!(evidence.outside_support_fraction <= gate.max_outside_support_fraction);

    // The estimate is asked for only once the actions passed.
    let mut asked = false;
    let far_gate = GateConfig {
        max_mean_deviation_l_min: 0.0,
        ..gate
    };
    let v = validate_candidate(&candidate, &recent, &far_gate, || {
        asked = true;
        Ok::<_, ()>(equal)
    });
    assert!(matches!(v, Verdict::Rejected(GateRejection::FarFromApplied { .. })) && !asked);

    // Applied actions all one value, no margin: the candidate's varying actions leave it.
    let mut narrow = recent.clone();
    for t in &mut narrow.transitions {
        t.action_l_min = 0.5;
    }
    let strict = GateConfig {
        max_mean_deviation_l_min: 100.0,
        support_margin_l_min: 0.0,
        max_outside_support_fraction: 0.0,
        ..gate
    };
    assert!(matches!(
        verdict(&candidate, &narrow, equal, &strict),
        Err(GateRejection::OutsideSupport { .. })
    ));

    let mut poisoned = candidate.clone();
    let name = poisoned.weights.tensors.keys().next().unwrap().clone();
    poisoned.weights.tensors.get_mut(&name).unwrap().values[0] = f32::NAN;
    assert!(matches!(
        verdict(&poisoned, &recent, equal, &gate),
        Err(GateRejection::NonFiniteWeight { .. })
    ));

    let mut far = recent.clone();
    for t in &mut far.transitions {
        t.action_l_min = if t.action_l_min < 5.0 { 10.0 } else { 0.0 };
    }
    assert!(matches!(
        verdict(&candidate, &far, equal, &gate),
        Err(GateRejection::FarFromApplied { .. })
    ));

    let worse = CostEstimate {
        candidate: 103.0,
        current: 100.0,
    };
    assert!(matches!(
        verdict(&candidate, &recent, worse, &gate),
        Err(GateRejection::WorseThanCurrent { .. })
    ));
}

#[test]
fn finetune_writes_a_new_candidate_and_never_touches_the_parent() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let (old, new) = (dir.path().join("old.csv"), dir.path().join("new.csv"));
    write_pi_like_file(&old, 300, 0.0);
    write_pi_like_file(&new, 300, 1.0);
    let parent_dir = dir.path().join("parent");
    let overrides = TrainOverrides {
        epochs: Some(1),
        steps_per_epoch: Some(50),
        seed: Some(1),
        learning_rate: None,
    };
    train_command(&old, &parent_dir, Preset::Td3Bc, None, overrides).unwrap();
    let before = hash_files(&parent_dir);

    let e =
        finetune_command(&parent_dir, &new, Some(&old), &parent_dir, None, overrides).unwrap_err();
    assert!(matches!(e, TrainingError::OutputIsParent { .. }), "{e}");
    let candidate_dir = dir.path().join("candidate");
    let outcome = finetune_command(
        &parent_dir,
        &new,
        Some(&old),
        &candidate_dir,
        None,
        overrides,
    )
    .unwrap();
    assert_eq!(
        hash_files(&parent_dir),
        before,
        "the parent's files changed"
    );
    let parent = PolicyArtifact::load(&parent_dir).unwrap();
    let candidate = PolicyArtifact::load(&candidate_dir).unwrap();
    assert_eq!(
        candidate.manifest.parent.as_deref(),
        Some(parent.manifest.version_id.as_str())
    );
    assert_eq!(
        outcome.artifact.manifest.dataset.historical_transitions,
        294
    );
    assert_ne!(candidate.weights, parent.weights);
    // A second run into the same candidate directory is refused: artifacts are never rewritten.
    let again =
        finetune_command(&parent_dir, &new, None, &candidate_dir, None, overrides).unwrap_err();
    assert!(matches!(again, TrainingError::Artifact(_)), "{again}");
}

/// The nightly cycle's one fine-tune: the daemon's child (`phagent finetune` with the night's
/// options, as `daemon::nightly` starts it) and the study's in-process night
/// (`nightly::fine_tune_candidate` on the same day buffer) train the same candidate.
#[test]
fn the_daemons_child_and_the_studys_night_train_the_same_candidate() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let (old, day) = (dir.path().join("old.csv"), dir.path().join("day.csv"));
    write_pi_like_file(&old, 300, 0.0);
    write_pi_like_file(&day, 400, 2.0);
    let parent_dir = dir.path().join("parent");
    let offline = TrainOverrides {
        epochs: Some(1),
        steps_per_epoch: Some(40),
        seed: Some(3),
        learning_rate: None,
    };
    train_command(&old, &parent_dir, Preset::Residual, None, offline).unwrap();
    let parent = PolicyArtifact::load(&parent_dir).unwrap();

    let settings = NightlySettings {
        epochs: 3,
        steps_per_epoch: 7,
        learning_rate: None,
        buffer_days: 14,
        seed: 5,
        gate: GateConfig::default(),
    };
    let night = Utc
        .with_ymd_and_hms(2023, 4, 12, 21, 59, 0)
        .single()
        .unwrap();
    let overrides = settings.overrides(night);
    assert_eq!(
        overrides.seed,
        Some(5 + night.timestamp().div_euclid(86_400) as u64)
    );

    let child_dir = dir.path().join("child");
    let status = std::process::Command::new(crate::hil::support::phagent())
        .env("OMP_NUM_THREADS", "1")
        .args(["finetune", "--policy"])
        .arg(&parent_dir)
        .arg("--recent")
        .arg(&day)
        .arg("--historical")
        .arg(&old)
        .arg("--out")
        .arg(&child_dir)
        .args(child_options(overrides))
        .status()
        .unwrap();
    assert!(status.success());
    let from_child = PolicyArtifact::load(&child_dir).unwrap();

    let buffer = DayBuffer::from_rows(read_transition_rows(&day).unwrap(), settings.buffer_days);
    let summary = buffer.summary(0);
    assert_eq!(summary.days.len(), 1);
    assert_eq!(summary.usable_transitions, 394);
    let in_process = fine_tune_candidate(
        &parent,
        parent.manifest.hyperparameters.clone(),
        &buffer.dataset().unwrap(),
        &read_dataset(&old).transitions,
        overrides,
    )
    .unwrap()
    .artifact;
    assert_eq!(
        in_process.weights, from_child.weights,
        "the two paths trained apart"
    );
    // The night's budget, after the critic-only steps of the parent's own settings.
    assert_eq!(
        in_process.manifest.training.gradient_steps,
        parent.manifest.hyperparameters.critic_pretraining_steps + settings.gradient_steps()
    );
    assert_ne!(in_process.weights, parent.weights);
}
