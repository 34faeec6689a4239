//! Tests of the tick step: modes, transfers, fallbacks and the output invariant.

use super::*;
use crate::control::activation::ActivationConfig;
use crate::control::limits::ActionLimits;
use crate::control::observation::nominal_integral_law;
use crate::control::policy::PiPolicy;
use crate::control::snapshot::{Quality, Sample};
use crate::control::validity::Fault;
use chrono::{DateTime, Duration, TimeZone, Utc};
use proptest::prelude::*;

fn t0() -> DateTime<Utc> {
    Utc.with_ymd_and_hms(2023, 11, 15, 8, 0, 0)
        .single()
        .unwrap_or_default()
}

fn at(k: i64) -> TickTime {
    TickTime::new(t0() + Duration::seconds(10 * k), 3600)
}

/// A snapshot of good values at tick `k`.
fn snap(k: i64, ph: f64, irradiance: f64, co2: f64) -> Snapshot {
    Snapshot::all_good([ph, irradiance, 15.0, 150.0, 0.0, 0.0, co2], at(k).utc)
}

fn paper_config() -> ControlConfig {
    ControlConfig {
        activation: ActivationConfig::paper(),
        ..ControlConfig::default()
    }
}

fn controller(config: ControlConfig) -> Controller {
    Controller::new(config).unwrap_or_else(|e| panic!("{e}"))
}

/// A policy returning a fixed value.
struct Constant(f64);

impl Policy for Constant {
    fn name(&self) -> &str {
        "constant"
    }
    fn act(&self, _: &Observation) -> Result<f64, PolicyError> {
        Ok(self.0)
    }
}

/// A policy that always fails.
struct Broken;

impl Policy for Broken {
    fn name(&self) -> &str {
        "broken"
    }
    fn act(&self, _: &Observation) -> Result<f64, PolicyError> {
        Err(PolicyError::Failed {
            name: "broken".into(),
            message: "backend error".into(),
        })
    }
}

/// A pH trace with an activation transient and noise-like wiggles.
fn ph_trace(k: i64) -> f64 {
    8.4 - 0.4 * (1.0 - (-(k as f64) / 60.0).exp()) + 0.02 * ((k as f64) * 0.7).sin()
}

#[test]
fn the_nominal_pi_is_a_policy_of_the_observation() {
    let mut c = controller(paper_config());
    let policy = PiPolicy {
        law: nominal_integral_law(10.0),
    };
    for k in 0..400 {
        // Measured CO2 0 at the first tick: a fresh activation, not a takeover of the PLC.
        let d = c.step(
            &snap(k, ph_trace(k), 500.0, if k == 0 { 0.0 } else { 3.0 }),
            at(k),
        );
        assert_eq!(d.mode, Mode::Pi, "tick {k}");
        let u = policy.act(&d.observation).unwrap_or(f64::NAN);
        assert!(
            (u - d.co2_setpoint_l_min).abs() < 1e-12,
            "tick {k}: policy {u} vs PI {}",
            d.co2_setpoint_l_min
        );
    }
}

#[test]
fn the_reference_is_the_filtered_pi_with_feedforward_whoever_acts() {
    use crate::control::observation::{
        OBSERVATION_FILTER_TIME_CONSTANT_S, REFERENCE_FEEDFORWARD_L_MIN_PER_W_M2,
    };
    // The PI configured with the reference's constants acts: the observation's reference is
    // its output, tick by tick, through the transient and a cloud (irradiance 500 → 150).
    let pi_ff = |primary: Primary| ControlConfig {
        primary,
        pi: crate::control::config::PiConfig {
            ph_filter_time_constant_s: OBSERVATION_FILTER_TIME_CONSTANT_S,
            feedforward_l_min_per_w_m2: REFERENCE_FEEDFORWARD_L_MIN_PER_W_M2,
            ..Default::default()
        },
        ..paper_config()
    };
    let tick = |c: &mut Controller, k: i64| {
        let irradiance = if (200..260).contains(&k) {
            150.0
        } else {
            500.0
        };
        let co2 = if k == 0 { 0.0 } else { 3.0 };
        c.step(&snap(k, ph_trace(k), irradiance, co2), at(k))
    };
    let mut c = controller(pi_ff(Primary::Pi));
    let mut reference = Vec::new();
    for k in 0..400 {
        let d = tick(&mut c, k);
        assert_eq!(d.mode, Mode::Pi, "tick {k}");
        let r = d.observation.reference_co2_l_min();
        assert!(
            (r - d.co2_setpoint_l_min).abs() < 1e-12,
            "tick {k}: reference {r} vs PI {}",
            d.co2_setpoint_l_min
        );
        reference.push(r);
    }
    // With another actor the reference runs the same (it depends on the measurements only).
    let mut c = controller(pi_ff(Primary::Agent));
    c.set_policy(Some(Arc::new(Constant(9.0))));
    for (k, want) in (0..400).zip(&reference) {
        let d = tick(&mut c, k);
        assert_eq!(d.mode, Mode::Agent, "tick {k}");
        assert_eq!(d.observation.reference_co2_l_min(), *want, "tick {k}");
    }
    // Inactive (night): the reference restarts empty at the next activation.
    let d = c.step(&snap(400, 8.2, 20.0, 9.0), at(400));
    assert!(!d.active);
    let d = c.step(&snap(401, 8.2, 500.0, 0.0), at(401));
    assert!(d.active);
    let law = crate::control::observation::reference_pi_law(10.0);
    let (e, ff) = (
        d.observation.error_filtered_ph(),
        REFERENCE_FEEDFORWARD_L_MIN_PER_W_M2 * d.observation.irradiance_filtered_w_m2(),
    );
    let one_tick = law.output(e, law.next_integral(0.0, e, ff), ff);
    assert_eq!(d.observation.reference_co2_l_min(), one_tick);
}

#[test]
fn inactive_means_idle_flow_and_empty_integrators() {
    let mut c = controller(paper_config());
    let night = c.step(&snap(0, 8.3, 20.0, 0.0), at(0));
    assert_eq!(
        (night.mode, night.active, night.co2_setpoint_l_min),
        (Mode::Idle, false, 0.0)
    );
    assert!(night.reward.is_some() && night.reason.is_none());
    let on = c.step(&snap(1, 8.3, 150.0, 0.0), at(1));
    assert_eq!((on.mode, on.switch), (Mode::Pi, Switch::Activated));
    // 0.3 pH above the setpoint: 9.6 L/min of P action plus one tick of integral.
    assert!(on.co2_setpoint_l_min > 9.6, "{}", on.co2_setpoint_l_min);
    for k in 2..50 {
        c.step(&snap(k, 8.05, 150.0, 5.0), at(k));
    }
    assert!(c.pi_integral_ph_s() < -10.0);
    let off = c.step(&snap(50, 8.05, 90.0, 5.0), at(50));
    assert_eq!(
        (off.mode, off.switch, off.co2_setpoint_l_min),
        (Mode::Idle, Switch::Deactivated, 0.0)
    );
    assert_eq!(off.observation.error_integral_ph_s(), 0.0);
    assert_eq!(c.pi_integral_ph_s(), 0.0);
}

#[test]
fn invalid_ph_falls_back_to_p_action_on_the_last_good_value_and_comes_back() {
    let mut c = controller(paper_config());
    for k in 0..30 {
        c.step(&snap(k, 8.1, 500.0, 3.0), at(k));
    }
    let integral = c.pi_integral_ph_s();
    let mut bad = snap(30, f64::NAN, 500.0, 3.0);
    bad.ph.value = f64::NAN;
    let d = c.step(&bad, at(30));
    assert_eq!(d.mode, Mode::Fallback);
    assert!(matches!(
        d.reason,
        Some(FallbackReason::Measurement(ChannelFault { channel: Channel::Ph, fault: Fault::NotFinite(v) })) if v.is_nan()
    ));
    assert_eq!(
        d.reason.as_ref().map(|r| r.to_string()).as_deref(),
        Some("tag ph: value NaN is not finite")
    );
    assert_eq!(d.reward, None);
    assert_eq!(
        c.pi_integral_ph_s(),
        integral,
        "integrator frozen while the pH is invalid"
    );
    let expected = nominal_integral_law(10.0).output(-0.1, integral, 0.0);
    assert!((d.co2_setpoint_l_min - expected).abs() < 1e-12);
    let back = c.step(&snap(31, 8.1, 500.0, 3.0), at(31));
    assert_eq!((back.mode, back.reason.is_none()), (Mode::Pi, true));
}

#[test]
fn any_invalid_channel_is_a_fallback_and_a_failed_read_too() {
    let mut c = controller(paper_config());
    c.step(&snap(0, 8.2, 500.0, 3.0), at(0));
    let mut stale = snap(1, 8.2, 500.0, 3.0);
    stale.dissolved_oxygen_percent.source_time = at(1).utc - Duration::seconds(120);
    let d = c.step(&stale, at(1));
    assert_eq!(d.mode, Mode::Fallback);
    assert!(matches!(
        d.reason,
        Some(FallbackReason::Measurement(ChannelFault {
            channel: Channel::DissolvedOxygen,
            fault: Fault::Stale { .. }
        }))
    ));
    // The observation keeps the last good DO.
    assert_eq!(d.observation.0[2], 150.0);
    let lost = c.step(&Snapshot::all_missing(at(2).utc), at(2));
    assert_eq!((lost.mode, lost.faults.len()), (Mode::Fallback, 7));
    assert!(lost.co2_setpoint_l_min.is_finite());
    // At night an invalid snapshot is reported but the mode is Idle.
    let mut night = controller(paper_config());
    let d = night.step(&Snapshot::all_missing(at(0).utc), at(0));
    assert_eq!(
        (d.mode, d.co2_setpoint_l_min, d.reason.is_some()),
        (Mode::Idle, 0.0, true)
    );
}

#[test]
fn hold_fallback_keeps_the_setpoint() {
    let mut c = controller(ControlConfig {
        fallback: FallbackAction::Hold,
        ..paper_config()
    });
    let mut last = 0.0;
    for k in 0..20 {
        last = c
            .step(&snap(k, ph_trace(k), 500.0, 3.0), at(k))
            .co2_setpoint_l_min;
    }
    let mut bad = snap(20, 8.1, 500.0, 3.0);
    bad.ph.quality = Quality::Bad;
    let d = c.step(&bad, at(20));
    assert_eq!((d.mode, d.co2_setpoint_l_min), (Mode::Fallback, last));
    // Back to the PI: bumpless from the held value.
    let back = c.step(&snap(21, 8.1, 500.0, 3.0), at(21));
    assert_eq!(back.mode, Mode::Pi);
    assert!(
        (back.co2_setpoint_l_min - last).abs() < 0.05,
        "{} vs {last}",
        back.co2_setpoint_l_min
    );
}

#[test]
fn agent_acts_and_every_policy_failure_is_a_bumpless_pi_fallback() {
    let config = ControlConfig {
        primary: Primary::Agent,
        ..paper_config()
    };
    let mut c = controller(config);
    let d = c.step(&snap(0, 8.1, 500.0, 0.0), at(0));
    assert_eq!(
        (d.mode, d.reason.clone()),
        (Mode::Fallback, Some(FallbackReason::NoPolicy))
    );
    c.set_policy(Some(Arc::new(Constant(3.0))));
    let d = c.step(&snap(1, 8.1, 500.0, 3.0), at(1));
    assert_eq!((d.mode, d.co2_setpoint_l_min), (Mode::Agent, 3.0));
    c.set_policy(Some(Arc::new(Constant(f64::NAN))));
    let d = c.step(&snap(2, 8.1, 500.0, 3.0), at(2));
    assert_eq!(d.mode, Mode::Fallback);
    assert!(matches!(d.reason, Some(FallbackReason::PolicyNonFinite { value }) if value.is_nan()));
    // Bumpless: the PI continues from the agent's 3.0 L/min, moved by one tick of integral only.
    assert!(
        (d.co2_setpoint_l_min - 3.0).abs() <= 32.0 * 0.1 * 10.0 / 1200.0 + 1e-9,
        "{}",
        d.co2_setpoint_l_min
    );
    c.set_policy(Some(Arc::new(Broken)));
    let d = c.step(&snap(3, 8.1, 500.0, 3.0), at(3));
    assert_eq!(
        d.reason.map(|r| r.to_string()).as_deref(),
        Some("policy broken: backend error")
    );
    // An out-of-range action is limited, not a fallback.
    c.set_policy(Some(Arc::new(Constant(25.0))));
    let d = c.step(&snap(4, 8.1, 500.0, 3.0), at(4));
    assert_eq!((d.mode, d.co2_setpoint_l_min), (Mode::Agent, 10.0));
}

#[test]
fn first_tick_takes_over_a_dosing_plc_without_a_bump() {
    let mut c = controller(ControlConfig::default());
    // pH below the setpoint would not activate by the rule, but the PLC is dosing 4 L/min.
    let d = c.step(&snap(0, 7.98, 600.0, 4.0), at(0));
    assert_eq!((d.mode, d.switch), (Mode::Pi, Switch::Activated));
    assert!(
        (d.co2_setpoint_l_min - 4.0).abs() < 0.01,
        "{}",
        d.co2_setpoint_l_min
    );
    // A plant that is not dosing is not taken over.
    let mut c = controller(ControlConfig::default());
    let d = c.step(&snap(0, 7.98, 600.0, 0.0), at(0));
    assert_eq!(d.mode, Mode::Idle);
}

#[test]
fn filter_and_feedforward_change_the_pi() {
    let noisy = |k: i64| 8.05 + if k % 2 == 0 { 0.01 } else { -0.01 };
    let effort = |config: ControlConfig| {
        let mut c = controller(config);
        let mut prev: Option<f64> = None;
        let mut sum = 0.0;
        for k in 0..200 {
            let u = c
                .step(&snap(k, noisy(k), 500.0, 3.0), at(k))
                .co2_setpoint_l_min;
            if let Some(p) = prev {
                sum += (u - p).abs();
            }
            prev = Some(u);
        }
        sum
    };
    let raw = effort(paper_config());
    let mut filtered = paper_config();
    filtered.pi.ph_filter_time_constant_s = 60.0;
    let filt = effort(filtered);
    assert!(filt < 0.25 * raw, "filtered effort {filt} vs raw {raw}");

    let mut ff = paper_config();
    ff.pi.feedforward_l_min_per_w_m2 = 0.004;
    let mut with_ff = controller(ff);
    let mut without = controller(paper_config());
    let a = with_ff
        .step(&snap(0, 8.1, 500.0, 0.0), at(0))
        .co2_setpoint_l_min;
    let b = without
        .step(&snap(0, 8.1, 500.0, 0.0), at(0))
        .co2_setpoint_l_min;
    assert!((a - b - 2.0).abs() < 1e-9, "{a} - {b}");
}

#[test]
fn rate_limit_applies_to_every_mode() {
    let limits = ActionLimits {
        max_rate_l_min_per_s: Some(0.01),
        ..ActionLimits::default()
    };
    let mut c = controller(ControlConfig {
        limits,
        ..paper_config()
    });
    let mut prev = 0.0;
    for k in 0..40 {
        let irr = if k < 30 { 500.0 } else { 20.0 };
        let u = c.step(&snap(k, 8.5, irr, prev), at(k)).co2_setpoint_l_min;
        assert!((u - prev).abs() <= 0.1 + 1e-12, "tick {k}: {prev} -> {u}");
        prev = u;
    }
}

fn arb_sample(k: i64) -> impl Strategy<Value = Sample> {
    let value = prop_oneof![
        4 => -50.0f64..1500.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        2 => 7.0f64..9.0,
    ];
    let quality = prop_oneof![
        6 => Just(Quality::Good),
        1 => Just(Quality::Uncertain),
        1 => Just(Quality::Bad),
        1 => Just(Quality::Missing),
    ];
    (value, quality, -20i64..60).prop_map(move |(value, quality, age)| Sample {
        value,
        quality,
        source_time: at(k).utc - Duration::seconds(age),
    })
}

fn arb_snapshot(k: i64) -> impl Strategy<Value = Snapshot> {
    proptest::array::uniform7(arb_sample(k)).prop_map(|s| Snapshot {
        ph: s[0],
        irradiance_w_m2: s[1],
        culture_temperature_c: s[2],
        dissolved_oxygen_percent: s[3],
        air_flow_l_min: s[4],
        dilution_flow_l_min: s[5],
        co2_flow_l_min: s[6],
    })
}

fn arb_run() -> impl Strategy<Value = Vec<(Snapshot, f64)>> {
    let action = prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -100.0f64..100.0];
    // Sample times are drawn relative to tick 0 and re-stamped relative to their own tick.
    proptest::collection::vec((arb_snapshot(0), action), 1..60)
}

/// A policy returning the action stored for the tick (arbitrary, NaN included).
struct Scripted(std::sync::Mutex<Vec<f64>>);

impl Policy for Scripted {
    fn name(&self) -> &str {
        "scripted"
    }
    fn act(&self, _: &Observation) -> Result<f64, PolicyError> {
        let mut v = self.0.lock().map_err(|e| PolicyError::Failed {
            name: "scripted".into(),
            message: e.to_string(),
        })?;
        Ok(v.pop().unwrap_or(f64::NAN))
    }
}

proptest! {
    #[test]
    fn setpoint_is_always_finite_and_in_range(
        run in arb_run(),
        agent in any::<bool>(),
        hold in any::<bool>(),
        rate in prop_oneof![Just(None), (0.001f64..1.0).prop_map(Some)],
        tau in 0.0f64..120.0,
    ) {
        let mut config = ControlConfig {
            primary: if agent { Primary::Agent } else { Primary::Pi },
            fallback: if hold { FallbackAction::Hold } else { FallbackAction::PiOnLastGood },
            ..ControlConfig::default()
        };
        config.limits.max_rate_l_min_per_s = rate;
        config.pi.ph_filter_time_constant_s = tau;
        let mut c = controller(config);
        let actions: Vec<f64> = run.iter().rev().map(|(_, a)| *a).collect();
        c.set_policy(Some(Arc::new(Scripted(std::sync::Mutex::new(actions)))));
        for (k, (snapshot, _)) in run.iter().enumerate() {
            // Re-stamp the sample times relative to this tick.
            let k = k as i64;
            let mut s = *snapshot;
            for ch in Channel::ALL {
                let age = seconds_between(s.get(ch).source_time, at(0).utc);
                s.get_mut(ch).source_time = at(k).utc - Duration::milliseconds((age * 1000.0) as i64);
            }
            let d = c.step(&s, at(k));
            prop_assert!(d.co2_setpoint_l_min.is_finite(), "tick {}: {}", k, d.co2_setpoint_l_min);
            prop_assert!((0.0..=10.0).contains(&d.co2_setpoint_l_min), "tick {}: {}", k, d.co2_setpoint_l_min);
            if d.mode == Mode::Agent || d.mode == Mode::Pi {
                prop_assert!(d.reason.is_none() && d.faults.is_empty());
            }
        }
    }
}

use crate::control::snapshot::seconds_between;

#[test]
fn with_a_handover_band_the_pi_owns_the_transient_then_the_agent_keeps_the_tick() {
    let run = |band: f64| -> Vec<Mode> {
        let mut c = controller(ControlConfig {
            primary: Primary::Agent,
            agent_handover_band_ph: band,
            ..paper_config()
        });
        c.set_policy(Some(Arc::new(Constant(7.0))));
        (0..300)
            .map(|k| {
                // pH 8.4 falling to 8.0, then a disturbance back out of the band at k ≥ 250.
                let ph = if k < 250 { ph_trace(k) } else { 8.3 };
                c.step(&snap(k, ph, 500.0, if k == 0 { 0.0 } else { 3.0 }), at(k))
                    .mode
            })
            .collect()
    };
    let banded = run(0.05);
    let first_agent = banded.iter().position(|m| *m == Mode::Agent);
    let first_agent = first_agent.unwrap_or_else(|| panic!("never handed over: {banded:?}"));
    assert!(first_agent > 10, "handed over at tick {first_agent}");
    assert!(banded[..first_agent].iter().all(|m| *m == Mode::Pi));
    assert!(banded[first_agent..].iter().all(|m| *m == Mode::Agent));
    assert!((ph_trace(first_agent as i64) - 8.0).abs() <= 0.05);
    assert!((ph_trace(first_agent as i64 - 1) - 8.0).abs() > 0.05);
    assert!(run(0.0).iter().all(|m| *m == Mode::Agent));
    let negative = ControlConfig {
        agent_handover_band_ph: -0.1,
        ..ControlConfig::default()
    };
    let e = Controller::new(negative)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("agent_handover_band_ph: value -0.1"), "{e}");
}

#[test]
fn switching_primary_hands_over_between_pi_and_agent_without_a_bump() {
    let mut c = controller(paper_config());
    let mut last = 0.0;
    for k in 0..50 {
        last = c
            .step(&snap(k, ph_trace(k), 500.0, 0.0), at(k))
            .co2_setpoint_l_min;
    }
    c.set_policy(Some(Arc::new(Constant(last))));
    c.set_primary(Primary::Agent);
    let d = c.step(&snap(50, ph_trace(50), 500.0, last), at(50));
    assert_eq!(d.mode, Mode::Agent);
    c.set_primary(Primary::Pi);
    let d = c.step(&snap(51, ph_trace(51), 500.0, last), at(51));
    assert_eq!(d.mode, Mode::Pi);
    // The PI starts from what the agent wrote, plus one tick of its own action.
    assert!(
        (d.co2_setpoint_l_min - last).abs() < 0.5,
        "{} vs {last}",
        d.co2_setpoint_l_min
    );
}

#[test]
fn after_the_plc_held_the_valve_the_pi_starts_from_the_measured_flow() {
    let mut c = controller(paper_config());
    for k in 0..50 {
        c.step(&snap(k, ph_trace(k), 500.0, 0.0), at(k));
    }
    // The link was down; the PLC's local PI has been dosing 7.5 L/min meanwhile.
    c.note_plc_local_control();
    let d = c.step(&snap(50, 8.05, 500.0, 7.5), at(50));
    assert_eq!(d.mode, Mode::Pi);
    assert!(
        (d.co2_setpoint_l_min - 7.5).abs() < 0.5,
        "took over at {}",
        d.co2_setpoint_l_min
    );
}
