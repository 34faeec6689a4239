//! Unit tests of the season drift and of `spring-season` (included from `season.rs`).

use chrono::NaiveDate;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::super::{Scenario, SkyClass};
use super::*;
use crate::chem::{dic_from_ph, Constants};
use crate::params::PlantParams;

fn spring() -> Scenario {
    Scenario::by_name("spring-season").expect("built-in scenario")
}

fn date(m: u32, d: u32) -> NaiveDate {
    NaiveDate::from_ymd_opt(2023, m, d).expect("valid date")
}

fn drift_on(day: i64) -> DriftState {
    spring().drift_on_day(day).expect("spring-season drifts")
}

#[test]
fn spring_season_has_65_days_from_20_april_to_23_june() {
    let s = spring();
    assert_eq!(s.days, 65);
    assert_eq!(s.schedules.len(), 65);
    assert_eq!(s.start_date, date(4, 20));
    assert_eq!(s.date_of_day(64), date(6, 23));
    assert_eq!(s.end_time().local_date(), date(6, 24));
    assert_eq!(s.start_time().local_hour(), 0.0);
    assert_eq!(s.day_index(date(6, 23)), 64);
    assert_eq!(s.day_index(date(4, 19)), -1);
    assert_eq!(s.harvest, HarvestPreset::DataLike);
    assert_eq!(s.drift, Some(SPRING_DRIFT));
    // The ramp ends on the last day.
    assert_eq!(SPRING_DRIFT.activity.last_day + 1, s.days);
}

#[test]
fn spring_skies_are_a_fixed_mix_that_clears_towards_june() {
    let s = spring();
    assert_eq!(s.schedules, spring().schedules, "data of the scenario");
    let kinds: Vec<String> = s.schedules.iter().map(ToString::to_string).collect();
    let count = |kind: &str| kinds.iter().filter(|k| *k == kind).count();
    // (day type, days of it in the sequence)
    let table = [
        ("clear", 40),
        ("clear until 12:00, then broken", 7),
        ("broken", 10),
        ("overcast until 12:00, then broken", 8),
    ];
    for (kind, days) in table {
        assert_eq!(count(kind), days, "{kind}");
    }
    assert_eq!(table.iter().map(|(_, n)| n).sum::<usize>(), 65);
    let clear_in = |days: &[String]| days.iter().filter(|k| *k == "clear").count();
    let (first, last) = (clear_in(&kinds[..22]), clear_in(&kinds[43..]));
    assert!(
        first < last,
        "clear days: {first} in late April, {last} in June"
    );
    assert_eq!(kinds[0], "clear until 12:00, then broken");
    assert_eq!(kinds[64], "clear");
    assert_eq!(
        s.schedule_for_day(4).map(|d| d.class_at(10.0)),
        Some(SkyClass::Overcast)
    );
}

#[test]
fn temperature_and_irradiance_follow_the_date() {
    // The first and the last day of the season are both clear in the morning: the June day has
    // the longer, brighter morning and the warmer culture (solar geometry and monthly normals).
    let s = spring();
    let morning = |day: i64| {
        let mut weather = s.weather_source(ChaCha8Rng::seed_from_u64(5));
        let mut t = s.start_time().plus_seconds(day as f64 * 86_400.0);
        let (mut energy_j_m2, mut culture_c, mut air_max_c) = (0.0, 0.0, f64::MIN);
        for _ in 0..12 * 3600 {
            let w = weather.sample(&t);
            energy_j_m2 += w.global_irradiance_w_m2;
            culture_c += w.culture_temperature_c / (12.0 * 3600.0);
            air_max_c = air_max_c.max(w.air_temperature_c);
            t.advance(1.0);
        }
        (energy_j_m2 / 3.6e6, culture_c, air_max_c)
    };
    let (april, june) = (morning(0), morning(64));
    assert!(june.0 > 1.1 * april.0, "kWh/m2 to noon: {april:?} {june:?}");
    assert!(june.1 > april.1 + 2.0, "culture °C: {april:?} {june:?}");
    assert!(june.2 > april.2 + 2.0, "air max °C: {april:?} {june:?}");
}

#[test]
fn the_probe_is_recalibrated_on_day_35_at_ten() {
    let (day34, day36) = (drift_on(34), drift_on(36));
    assert!((day34.probe_offset_ph - 0.102).abs() < 1e-12, "{day34}");
    // 14 h after the recalibration.
    assert!(
        (day36.probe_offset_ph - 0.003 * 14.0 / 24.0).abs() < 1e-12,
        "{day36}"
    );
    let probe = SPRING_DRIFT.probe;
    let before = probe.offset_ph(35, 10.0 - 1.0 / 3600.0);
    let after = probe.offset_ph(35, 10.0 + 1.0 / 3600.0);
    assert!(
        (before - 0.10625).abs() < 1e-6 && after.abs() < 1e-6,
        "{before} {after}"
    );
    // Grows from day 0; nothing during the warm-up.
    assert_eq!(drift_on(0).probe_offset_ph, 0.0);
    assert_eq!(probe.offset_ph(-1, 12.0), 0.0);
    assert!((probe.offset_ph(0, 12.0) - 0.0015).abs() < 1e-12);
    assert!((drift_on(64).probe_offset_ph - 0.003 * (64.0 - 35.0 - 10.0 / 24.0)).abs() < 1e-12);
}

#[test]
fn the_culture_ages_from_full_activity_to_four_fifths() {
    // (day, factor)
    let table = [(-1, 1.0), (0, 1.0), (32, 0.9), (64, 0.8), (70, 0.8)];
    for (day, factor) in table {
        let got = drift_on(day).activity_factor;
        assert!((got - factor).abs() < 1e-12, "day {day}: {got}");
    }
    assert!(drift_on(1).activity_factor < 1.0);
}

#[test]
fn the_make_up_water_changes_on_day_20() {
    let new_water = Medium {
        alkalinity_eq_m3: 3.5,
        dic_mol_m3: 3.57,
    };
    assert_eq!(drift_on(19).medium, None, "the plant's own water first");
    assert_eq!(drift_on(20).medium, Some(new_water));
    assert_eq!(drift_on(64).medium, Some(new_water));
    let own = PlantParams::default().dilution;
    assert!(own.alkalinity_eq_m3 - new_water.alkalinity_eq_m3 >= 1.0);
    // The new water's DIC is the one of pH 8.0 at its alkalinity and the medium's temperature.
    let p = PlantParams::default();
    let c = Constants::at(
        p.dilution.temperature_c,
        p.chem.constants,
        &p.chem.benchmark,
        p.chem.pressure_atm,
        p.chem.ionic_strength_mol_l,
    );
    let dic = dic_from_ph(8.0, new_water.alkalinity_eq_m3, &c);
    assert!((dic - new_water.dic_mol_m3).abs() < 0.005, "{dic}");
    // The plant's own water is the CO₂-richer one: pH ≈ 7.6 at the same temperature.
    let own_dic = dic_from_ph(7.6, own.alkalinity_eq_m3, &c);
    assert!((own_dic - own.dic_mol_m3).abs() < 0.05, "{own_dic}");
}

#[test]
fn one_week_of_benchmark_harvests() {
    // (day, preset)
    let table = [
        (40, HarvestPreset::DataLike),
        (41, HarvestPreset::DataLike),
        (42, HarvestPreset::Benchmark),
        (45, HarvestPreset::Benchmark),
        (48, HarvestPreset::Benchmark),
        (49, HarvestPreset::DataLike),
        (-1, HarvestPreset::DataLike),
    ];
    for (day, preset) in table {
        assert_eq!(drift_on(day).harvest, preset, "day {day}");
    }
}

#[test]
fn drift_reads_as_one_line() {
    assert_eq!(
        SPRING_DRIFT.to_string(),
        "activity x1.00 on day 0 to x0.80 on day 64; make-up water from day 20: alkalinity 3.5 \
         eq/m3, DIC 3.57 mol/m3; pH probe (S2) +0.003 pH/day from day 0, recalibrated day 35 \
         10:00; harvest benchmark days 42-48"
    );
    assert_eq!(
        drift_on(45).to_string(),
        "day 45: activity x0.859, make-up water 3.5 eq/m3 / 3.57 mol/m3, probe +0.0288 pH, \
         harvest benchmark"
    );
    assert_eq!(
        drift_on(3).to_string(),
        "day 3: activity x0.991, the plant's make-up water, probe +0.0090 pH, harvest data-like"
    );
}

#[test]
fn other_scenarios_do_not_drift() {
    for s in Scenario::all().expect("built-in scenarios") {
        assert_eq!(s.drift.is_some(), s.name == "spring-season", "{}", s.name);
        assert_eq!(s.drift_on_day(0).is_some(), s.drift.is_some());
    }
}
