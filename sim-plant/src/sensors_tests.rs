//! Unit tests of the instrument models (included from `sensors.rs`).

use super::*;

fn sensor(spec: SensorSpec, seed: u64) -> Sensor {
    let streams = RngStreams::new(seed);
    Sensor::new(
        spec,
        streams.stream(Stream::Sensor(0)),
        streams.stream(Stream::SensorDrift(0)),
    )
}

fn noiseless(lag_s: f64, quantum: f64) -> SensorSpec {
    SensorSpec::new(lag_s, 0.0, quantum, -1e9, 1e9)
}

fn mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[test]
fn quantise_rounds_to_nearest_step() {
    let cases = [
        (8.004, 0.01, 8.0),
        (8.006, 0.01, 8.01),
        (7.995_1, 0.01, 8.0),
        (123.4, 10.0, 120.0),
        (125.1, 10.0, 130.0),
        (0.123_456, 0.0, 0.123_456),
        (-0.26, 0.1, -0.3),
    ];
    for (value, quantum, expected) in cases {
        let got = quantise(value, quantum);
        assert!(
            (got - expected).abs() < 1e-9,
            "quantise({value}, {quantum}) = {got}, want {expected}"
        );
    }
    assert!(quantise(f64::NAN, 0.01).is_nan());
}

#[test]
fn readings_are_multiples_of_the_quantum() {
    let mut ph = sensor(SensorConfig::default().ph_s2, 7);
    for k in 0..500 {
        let shown = ph.sample(8.0 + 0.001 * f64::from(k), 1.0).value;
        let steps = shown / 0.01;
        assert!(
            (steps - steps.round()).abs() < 1e-6,
            "{shown} is not a multiple of 0.01"
        );
    }
}

#[test]
fn first_order_lag_step_response() {
    // τ = 15 s: 1 − e^{−t/τ} of the step after t seconds; the first sample has no transient.
    let mut ph = sensor(noiseless(15.0, 0.0), 1);
    assert_eq!(ph.sample(7.0, 1.0).value, 7.0);
    let mut shown = 0.0;
    for t in 1..=45 {
        shown = ph.sample(8.0, 1.0).value;
        if t == 15 {
            let expected = 7.0 + (1.0 - (-1.0f64).exp());
            assert!(
                (shown - expected).abs() < 1e-9,
                "after τ: {shown}, want {expected}"
            );
        }
    }
    let expected = 7.0 + (1.0 - (-3.0f64).exp());
    assert!(
        (shown - expected).abs() < 1e-9,
        "after 3τ: {shown}, want {expected}"
    );
}

#[test]
fn zero_lag_follows_immediately() {
    let mut level = sensor(noiseless(0.0, 0.0), 1);
    level.sample(0.15, 1.0);
    assert_eq!(level.sample(0.12, 1.0).value, 0.12);
}

#[test]
fn noise_statistics_match_spec() {
    for (sd, true_value) in [(0.003, 8.0), (0.3, 150.0), (3.0, 500.0)] {
        let mut spec = SensorSpec::new(0.0, sd, 0.0, -1e9, 1e9);
        spec.lag_s = 0.0;
        let mut s = sensor(spec, 11);
        let values: Vec<f64> = (0..20_000)
            .map(|_| s.sample(true_value, 1.0).value)
            .collect();
        let (mean, got_sd) = mean_sd(&values);
        let n = values.len() as f64;
        assert!(
            (mean - true_value).abs() < 4.0 * sd / n.sqrt(),
            "mean {mean} for sd {sd}"
        );
        assert!((got_sd / sd - 1.0).abs() < 0.03, "sd {got_sd}, want {sd}");
    }
}

#[test]
fn default_ph_sensor_is_quantised_noise_around_truth() {
    // σ 0.003 with a 0.01 step: readings 7.99/8.00/8.01, mean near the truth.
    let mut ph = sensor(SensorConfig::default().ph_s2, 3);
    let values: Vec<f64> = (0..20_000).map(|_| ph.sample(8.003, 1.0).value).collect();
    let (mean, _) = mean_sd(&values);
    assert!((mean - 8.003).abs() < 0.001, "mean {mean}");
    assert!(values.iter().all(|v| (7.98..=8.03).contains(v)));
}

#[test]
fn dead_band_and_range() {
    let config = SensorConfig::default();
    let cases = [
        (config.co2_flow, 0.4, 0.0),
        (config.co2_flow, 0.5, 0.5),
        (config.co2_flow, 6.04, 6.0),
        (config.co2_flow, 30.0, 25.0),
        (config.air_flow, 4.0, 0.0),
        (config.air_flow, 200.2, 200.0),
        (config.air_flow, 900.0, 500.0),
        (config.dilution_flow, 35.0, 35.0),
    ];
    for (spec, true_value, expected) in cases {
        let mut s = sensor(spec, 5);
        let got = s.sample(true_value, 1.0).value;
        assert!(
            (got - expected).abs() < 1e-9,
            "{true_value} shows {got}, want {expected}"
        );
    }
}

#[test]
fn gain_scales_the_reading() {
    let mut spec = noiseless(0.0, 0.0);
    spec.gain = 0.9;
    let mut pyranometer = sensor(spec, 1);
    assert!((pyranometer.sample(800.0, 1.0).value - 720.0).abs() < 1e-9);
}

#[test]
fn drift_is_a_random_walk_with_the_spec_rate() {
    // Variance after one day = sd²; 1000 independent sensors sampled hourly.
    let mut spec = noiseless(0.0, 0.0);
    spec.drift_sd_per_sqrt_day = 0.02;
    let finals: Vec<f64> = (0..1000)
        .map(|seed| {
            let mut s = sensor(spec, seed);
            for _ in 0..24 {
                s.sample(8.0, 3600.0);
            }
            s.drift()
        })
        .collect();
    let (mean, sd) = mean_sd(&finals);
    assert!(mean.abs() < 0.003, "mean drift {mean}");
    assert!((sd / 0.02 - 1.0).abs() < 0.1, "drift sd {sd}");
}

#[test]
fn faults_offset_freeze_quality_forced() {
    let mut s = sensor(noiseless(0.0, 0.0), 1);
    assert_eq!(s.sample(8.0, 1.0), Measurement::good(8.0));
    s.set_offset(0.2);
    assert!((s.sample(8.0, 1.0).value - 8.2).abs() < 1e-12);
    s.freeze();
    assert!(
        (s.sample(7.0, 1.0).value - 8.2).abs() < 1e-12,
        "frozen at the last value"
    );
    s.unfreeze();
    s.set_offset(0.0);
    assert_eq!(s.sample(7.0, 1.0).value, 7.0);
    s.set_bad_quality(true);
    let bad = s.sample(7.0, 1.0);
    assert!(!bad.good);
    assert_eq!(bad.usable(), None);
    s.set_bad_quality(false);
    s.force_value(Some(f64::NAN));
    let nan = s.sample(7.0, 1.0);
    assert!(nan.value.is_nan() && nan.good);
    assert_eq!(nan.usable(), None);
    s.force_value(Some(99.0));
    assert_eq!(
        s.sample(7.0, 1.0).value,
        99.0,
        "forced values are not clamped"
    );
    s.clear_faults();
    assert_eq!(s.sample(7.0, 1.0), Measurement::good(7.0));
}

#[test]
fn faults_and_config_do_not_shift_the_noise_sequence() {
    let spec = SensorSpec::new(0.0, 1.0, 0.0, -1e9, 1e9);
    let mut plain = sensor(spec, 9);
    let mut faulted = sensor(spec, 9);
    let mut louder = sensor(
        SensorSpec {
            noise_sd: 2.0,
            ..spec
        },
        9,
    );
    for k in 0..200 {
        if k == 50 {
            faulted.freeze();
            faulted.set_bad_quality(true);
        }
        if k == 120 {
            faulted.clear_faults();
        }
        let a = plain.sample(0.0, 1.0).value;
        let b = faulted.sample(0.0, 1.0).value;
        let c = louder.sample(0.0, 1.0).value;
        assert!((c - 2.0 * a).abs() < 1e-12, "noise draws differ at {k}");
        if !(50..120).contains(&k) {
            assert_eq!(a, b, "sample {k}");
        }
    }
}

#[test]
fn enabling_drift_keeps_the_noise_sequence() {
    let spec = SensorSpec::new(0.0, 1.0, 0.0, -1e9, 1e9);
    let mut plain = sensor(spec, 4);
    let mut drifting = sensor(
        SensorSpec {
            drift_sd_per_sqrt_day: 0.5,
            ..spec
        },
        4,
    );
    for _ in 0..100 {
        let a = plain.sample(0.0, 1.0).value;
        let b = drifting.sample(0.0, 1.0).value;
        assert!((b - drifting.drift() - a).abs() < 1e-12);
    }
    assert!(drifting.drift() != 0.0);
}

#[test]
fn bank_channels_have_independent_reproducible_noise() {
    let config = SensorConfig {
        do_s1: SensorSpec::new(0.0, 1.0, 0.0, -1e9, 1e9),
        do_s2: SensorSpec::new(0.0, 1.0, 0.0, -1e9, 1e9),
        ..SensorConfig::default()
    };
    let streams = RngStreams::new(21);
    let mut a = SensorBank::new(&config, &streams).expect("default config is valid");
    let mut b = SensorBank::new(&config, &streams).expect("default config is valid");
    let truth = TrueSignals {
        ph_s1: 8.0,
        ph_s2: 8.0,
        do_s1_percent: 150.0,
        do_s2_percent: 150.0,
        ..TrueSignals::default()
    };
    let mut same_channel_diffs = 0;
    for _ in 0..100 {
        let ra = a.sample(&truth, 1.0);
        let rb = b.sample(&truth, 1.0);
        assert_eq!(ra, rb);
        if ra.do_s1_percent.value != ra.do_s2_percent.value {
            same_channel_diffs += 1;
        }
    }
    assert_eq!(same_channel_diffs, 100, "S1 and S2 must not share noise");
}

#[test]
fn validation_names_field_and_value() {
    let mut config = SensorConfig::default();
    config.ph_s2.lag_s = -3.0;
    config.depth.range_max = -1.0;
    let errors = config.validate().expect_err("invalid config");
    let messages: Vec<String> = errors.iter().map(|e| e.to_string()).collect();
    assert_eq!(messages.len(), 2, "{messages:?}");
    assert_eq!(
        messages[0],
        "parameter sensors.ph_s2.lag_s: value -3 must be >= 0"
    );
    assert!(messages[1].starts_with("parameter sensors.depth.range_max: value -1"));
    assert!(SensorConfig::default().validate().is_ok());
}

#[test]
fn config_loads_partial_toml() {
    let config: SensorConfig = toml::from_str(
        "[ph_s2]\nlag_s = 5.0\nnoise_sd = 0.0\nquantum = 0.001\nrange_min = 0.0\nrange_max = 14.0\n\
         dead_band = 0.0\ngain = 1.0\ndrift_sd_per_sqrt_day = 0.0\nripple_amplitude = 0.0\nripple_period_s = 1.6\n",
    )
    .expect("valid toml");
    assert_eq!(config.ph_s2.lag_s, 5.0);
    assert_eq!(config.ph_s1, SensorConfig::default().ph_s1);
    assert!(toml::from_str::<SensorConfig>("[ph_s9]\nlag_s = 1.0\n").is_err());
}

#[test]
fn channel_indices_are_a_permutation() {
    for (k, channel) in Channel::ALL.iter().enumerate() {
        assert_eq!(channel.index(), k);
    }
}

#[test]
fn round_half_away_matches_f64_round() {
    let table = [
        0.0,
        -0.0,
        0.3,
        -0.3,
        0.5,
        -0.5,
        1.5,
        2.5,
        -2.5,
        802.5,
        802.4999999999999,
        1e15 + 0.5,
        2f64.powi(51) + 0.5,
        2f64.powi(52) - 0.5,
        2f64.powi(52),
        3e300,
        -7.5e-310,
    ];
    for v in table {
        let (got, want) = (round_half_away(v), v.round());
        assert!(got.to_bits() == want.to_bits(), "{v}: {got} vs {want}");
    }
    // A pseudo-random sweep over the magnitudes the instruments see (value / quantum).
    let mut x = 0.123_456_789_f64;
    for _ in 0..100_000 {
        x = (x * 3.999_9 * (1.0 - x)).clamp(1e-9, 1.0 - 1e-9);
        for scale in [1.0, 10.0, 1e3, 1e5, -1e4] {
            let v = x * scale;
            assert_eq!(round_half_away(v).to_bits(), v.round().to_bits(), "{v}");
        }
    }
}
