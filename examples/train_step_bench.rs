//! Measures one gradient step (sampling included) of the TD3+BC preset (actor + twin critics,
//! 256 units, batch 64), of the paper's DDPG (one critic) and of the residual preset (twin
//! critics, 64 units, the study's and the daemon's default), on one libtorch thread, and the
//! inference policy's time per decision (normalisation included) for the paper's network.
//!
//! `cargo run --example train_step_bench [gradient steps, default 1000] [decisions, default 20000]`

use std::time::Instant;

use chrono::{TimeZone, Utc};
use phagent::agent::{
    train, Dataset, DatasetWindow, InferencePolicy, Preset, TrainConfig, Transition,
};
use phagent::control::observation::{OBSERVATION_DIM, OBSERVATION_FIELDS};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBSERVATION_SIZE: usize = OBSERVATION_DIM;

fn dataset(count: usize) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let observation = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..OBSERVATION_SIZE)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect()
    };
    let transitions = (0..count)
        .map(|_| {
            let o = observation(&mut rng);
            let action_l_min = (5.0 - 32.0 * 0.1 * o[8]).clamp(0.0, 10.0);
            Transition {
                reward: -(0.01 * o[8] * o[8] + 1e-6).ln(),
                next_observation: observation(&mut rng),
                observation: o,
                action_l_min,
                terminal: false,
            }
        })
        .collect();
    let start = Utc.with_ymd_and_hms(2023, 4, 10, 7, 0, 0).single();
    let start = start.unwrap_or_else(Utc::now);
    Dataset {
        observation_names: OBSERVATION_FIELDS.iter().map(|s| (*s).to_owned()).collect(),
        transitions,
        window: DatasetWindow { start, end: start },
    }
}

/// On-CPU time of the calling thread, ns (Linux `/proc/thread-self/schedstat`): unlike wall
/// time it does not count the time other processes hold the cores.
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Wall and on-CPU seconds of `f`.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, Option<f64>) {
    let cpu_before = thread_cpu_ns();
    let started = Instant::now();
    let value = f();
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_s = cpu_before
        .zip(thread_cpu_ns())
        .map(|(before, after)| (after - before) as f64 / 1e9);
    (value, wall_s, cpu_s)
}

/// Repetitions of each measurement; the minimum is reported (the machine is shared: slower
/// repetitions measure other processes).
const REPEATS: usize = 3;

fn format_ms(value: Option<f64>) -> String {
    value.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3}"))
}

fn main() -> anyhow::Result<()> {
    // The allocator as `phagent study`, `train` and `finetune` set it.
    phagent::daemon::memory::favour_reuse();
    tch::set_num_threads(1);
    let mut args = std::env::args().skip(1);
    let steps: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1000);
    let decisions: usize = args
        .next()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(20_000);
    let short_steps = 50;
    anyhow::ensure!(
        steps > short_steps,
        "gradient steps must exceed {short_steps}"
    );
    let data = dataset(20_000);
    let mut last = None;
    for (preset, what) in [
        (Preset::Residual, "residual: actor + twin critics"),
        (Preset::Td3Bc, "td3_bc: actor + twin critics"),
        (Preset::Paper, "paper ddpg: actor + one critic"),
    ] {
        let config = |steps| TrainConfig {
            gradient_steps_per_epoch: steps,
            epochs: 1,
            critic_pretraining_steps: 0,
            progress_bar: false,
            ..TrainConfig::preset(preset)
        };
        let units = config(1).hidden_units;
        train(&data, &config(short_steps))?; // warm-up: allocator, libtorch kernels
        let (mut best_wall_ms, mut best_cpu_ms) = (f64::INFINITY, None::<f64>);
        for _ in 0..REPEATS {
            // The difference of a long and a short run removes the set-up (buffer,
            // normalisation, initial weights, artifact) from the per-step figure.
            let (short, short_wall_s, short_cpu_s) = timed(|| train(&data, &config(short_steps)));
            short?;
            let (outcome, wall_s, cpu_s) = timed(|| train(&data, &config(steps)));
            last = Some(outcome?.artifact);
            let per_step_ms =
                |long: f64, short: f64| 1e3 * (long - short) / (steps - short_steps) as f64;
            best_wall_ms = best_wall_ms.min(per_step_ms(wall_s, short_wall_s));
            if let Some(cpu_ms) = cpu_s.zip(short_cpu_s).map(|(l, s)| per_step_ms(l, s)) {
                best_cpu_ms = Some(best_cpu_ms.map_or(cpu_ms, |b| b.min(cpu_ms)));
            }
        }
        println!(
            "{what}, {units} units, batch 64, 1 thread: {best_wall_ms:.3} ms wall, {} ms on-CPU per gradient step (sampling included; best of {REPEATS}, {steps} − {short_steps} steps)",
            format_ms(best_cpu_ms)
        );
    }
    let artifact = last.ok_or_else(|| anyhow::anyhow!("no artifact trained"))?;
    let policy = InferencePolicy::from_artifact(&artifact)?;
    let observations: Vec<Vec<f32>> = data
        .transitions
        .iter()
        .map(|t| t.observation.clone())
        .collect();
    let mut durations_ns: Vec<u128> = Vec::with_capacity(decisions * REPEATS);
    let mut checksum = 0.0_f64;
    let mut best_cpu_us = None::<f64>;
    for _ in 0..REPEATS {
        let cpu_before = thread_cpu_ns();
        for i in 0..decisions {
            let observation = &observations[i % observations.len()];
            let started = Instant::now();
            let action = policy.decide(observation)?;
            durations_ns.push(started.elapsed().as_nanos());
            checksum += f64::from(action);
        }
        if let Some((before, after)) = cpu_before.zip(thread_cpu_ns()) {
            let cpu_us = (after - before) as f64 / 1e3 / decisions as f64;
            best_cpu_us = Some(best_cpu_us.map_or(cpu_us, |b| b.min(cpu_us)));
        }
    }
    durations_ns.sort_unstable();
    let count = durations_ns.len();
    let percentile = |p: f64| durations_ns[((count - 1) as f64 * p) as usize] as f64 / 1e3;
    println!(
        "inference policy, 256 units, one decision (normalisation included): on-CPU {} µs (best of {REPEATS}); wall median {:.1} µs, p99 {:.1} µs, max {:.1} µs ({count} decisions, mean action {:.3} L/min)",
        format_ms(best_cpu_us),
        percentile(0.5),
        percentile(0.99),
        percentile(1.0),
        checksum / count as f64
    );
    Ok(())
}
