//! A season's drift: what changes over a long scenario as it does at a real plant, day by day,
//! as data of the scenario ([`SeasonDrift`]), and the spring season's own (`spring-season`: its
//! generated skies, [`spring_day_plan`], and its drift, [`SPRING_DRIFT`]).
//!
//! Days are counted from the scenario's first evaluated day (day 0, 00:00 local); a day before
//! it (the simulation's warm-up) has day 0's activity, water and harvest and no probe offset yet,
//! and a day after the last has the last day's. [`SeasonDrift::at`] is a pure function of the day
//! and the local hour; `Simulation` applies it (activity, water and harvest at each local
//! midnight, the probe's offset every step), so a caller that builds a `Simulation` from the
//! scenario gets the drift without doing anything.
//!
//! Invariants: nothing here draws a random number (the season's skies come from a fixed hash of
//! the day index, not from the run's seed); a scenario without drift is simulated exactly as it
//! was before drifts existed.

use super::{DayPlan, HarvestPreset, APRIL_DAY, BROKEN_DAY, CLEAR_DAY, OVERCAST_THEN_BROKEN_DAY};

/// Photosynthetic activity: a factor on the culture's maximum specific photosynthesis rate
/// `bio.mu_max_s` (§4.3), linear in the day from `first_factor` on day 0 to `last_factor` on
/// `last_day`, constant over each local day.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActivityRamp {
    /// Factor on day 0 (and before).
    pub first_factor: f64,
    /// Factor on `last_day` (and after).
    pub last_factor: f64,
    /// The day the ramp ends on.
    pub last_day: u32,
}

impl ActivityRamp {
    /// The factor on `day`.
    pub fn factor(&self, day: i64) -> f64 {
        if day <= 0 {
            self.first_factor
        } else if day >= i64::from(self.last_day) {
            self.last_factor
        } else {
            let fraction = day as f64 / f64::from(self.last_day);
            self.first_factor + (self.last_factor - self.first_factor) * fraction
        }
    }
}

/// A make-up/dilution water (§4.7's C_T,in and A_in; its temperature and biomass stay the plant's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Medium {
    /// Alkalinity A_in, eq m⁻³.
    pub alkalinity_eq_m3: f64,
    /// DIC C_T,in, mol m⁻³.
    pub dic_mol_m3: f64,
}

/// The plant's make-up water is replaced by `medium` from `from_day` on (a new water source).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MediumSwitch {
    /// First day on the new water.
    pub from_day: u32,
    /// The new water.
    pub medium: Medium,
}

/// A recalibration of the pH probe: its offset steps back to 0 at `local_hour` of `day`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeRecalibration {
    /// The day.
    pub day: u32,
    /// Local hour, in [0, 24).
    pub local_hour: f64,
}

/// The offset of the pH probe at S2 (the controlled point, the one the PLC's PI and the daemon
/// read): what it shows minus the true pH. It grows at `rate_ph_per_day` from 00:00 of day 0
/// and from each recalibration (listed in time order). It is the instrument's offset of
/// `sensors::Sensor` (`set_offset`), added after the lag and before quantisation, on top of any
/// other offset (a recalibration fault of `sim-plant serve`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeDrift {
    /// Growth of the offset, pH per day.
    pub rate_ph_per_day: f64,
    /// The recalibrations, in time order.
    pub recalibrations: &'static [ProbeRecalibration],
}

impl ProbeDrift {
    /// The offset at `local_hour` of `day`, pH.
    pub fn offset_ph(&self, day: i64, local_hour: f64) -> f64 {
        let now = day as f64 + local_hour / 24.0;
        if now <= 0.0 {
            return 0.0;
        }
        let since = self
            .recalibrations
            .iter()
            .map(|r| f64::from(r.day) + r.local_hour / 24.0)
            .filter(|&t| t <= now)
            .fold(0.0, f64::max);
        self.rate_ph_per_day * (now - since)
    }
}

/// Days `first_day..=last_day` run `preset` instead of the scenario's harvest preset; the PLC
/// takes it from the first scan of each day.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HarvestSpell {
    /// First day of the spell.
    pub first_day: u32,
    /// Last day of the spell (inclusive).
    pub last_day: u32,
    /// The preset of those days.
    pub preset: HarvestPreset,
}

/// How a scenario's culture, water, probe and harvests change over its days.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeasonDrift {
    /// The culture's photosynthetic activity.
    pub activity: ActivityRamp,
    /// A new make-up water from some day on (`None`: the plant's own throughout).
    pub medium_switch: Option<MediumSwitch>,
    /// The pH probe's offset.
    pub probe: ProbeDrift,
    /// Spells of another harvest preset (the first that holds a day wins).
    pub harvest_spells: &'static [HarvestSpell],
}

/// The drift at one instant, as a report prints it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriftState {
    /// Day index (0 = the scenario's first day).
    pub day: i64,
    /// Factor on the parameters' `bio.mu_max_s`.
    pub activity_factor: f64,
    /// The make-up water in use: `None` is the plant's own (`PlantParams::dilution`).
    pub medium: Option<Medium>,
    /// What the S2 pH probe shows minus the true pH, from the drift alone.
    pub probe_offset_ph: f64,
    /// The harvest preset of the day.
    pub harvest: HarvestPreset,
}

impl SeasonDrift {
    /// The drift at `local_hour` of `day`, for a scenario whose normal harvest preset is
    /// `normal_harvest`.
    pub fn at(&self, day: i64, local_hour: f64, normal_harvest: HarvestPreset) -> DriftState {
        let reached = |first: u32| day >= i64::from(first);
        DriftState {
            day,
            activity_factor: self.activity.factor(day),
            medium: self
                .medium_switch
                .filter(|s| reached(s.from_day))
                .map(|s| s.medium),
            probe_offset_ph: self.probe.offset_ph(day, local_hour),
            harvest: self
                .harvest_spells
                .iter()
                .find(|s| reached(s.first_day) && day <= i64::from(s.last_day))
                .map_or(normal_harvest, |s| s.preset),
        }
    }

    /// The drift at 00:00 local of `day` (the probe's offset grows through the day).
    pub fn on_day(&self, day: i64, normal_harvest: HarvestPreset) -> DriftState {
        self.at(day, 0.0, normal_harvest)
    }
}

/// `h` as `HH:MM`.
fn hour_minute(h: f64) -> String {
    let minutes = (h * 60.0).round() as i64;
    format!("{:02}:{:02}", minutes / 60, minutes % 60)
}

impl std::fmt::Display for SeasonDrift {
    /// One line, e.g. "activity x1.00 on day 0 to x0.80 on day 64; make-up water from day 20:
    /// …; pH probe (S2) +0.003 pH/day from day 0, recalibrated day 35 10:00; harvest benchmark
    /// days 42-48".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let a = &self.activity;
        write!(
            f,
            "activity x{:.2} on day 0 to x{:.2} on day {}",
            a.first_factor, a.last_factor, a.last_day
        )?;
        if let Some(s) = &self.medium_switch {
            write!(
                f,
                "; make-up water from day {}: alkalinity {} eq/m3, DIC {} mol/m3",
                s.from_day, s.medium.alkalinity_eq_m3, s.medium.dic_mol_m3
            )?;
        }
        write!(
            f,
            "; pH probe (S2) {:+} pH/day from day 0",
            self.probe.rate_ph_per_day
        )?;
        for r in self.probe.recalibrations {
            write!(
                f,
                ", recalibrated day {} {}",
                r.day,
                hour_minute(r.local_hour)
            )?;
        }
        for s in self.harvest_spells {
            write!(
                f,
                "; harvest {} days {}-{}",
                s.preset.name(),
                s.first_day,
                s.last_day
            )?;
        }
        Ok(())
    }
}

impl std::fmt::Display for DriftState {
    /// E.g. "day 36: activity x0.888, make-up water 3.5 eq/m3 / 3.57 mol/m3, probe +0.0018 pH,
    /// harvest data-like".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "day {}: activity x{:.3}, ",
            self.day, self.activity_factor
        )?;
        match &self.medium {
            Some(m) => write!(
                f,
                "make-up water {} eq/m3 / {} mol/m3",
                m.alkalinity_eq_m3, m.dic_mol_m3
            )?,
            None => write!(f, "the plant's make-up water")?,
        }
        write!(
            f,
            ", probe {:+.4} pH, harvest {}",
            self.probe_offset_ph,
            self.harvest.name()
        )
    }
}

/// Days of `spring-season`: 20 April to 23 June 2023.
pub(super) const SPRING_DAYS: u32 = 65;

/// The drift of `spring-season`. Why each number:
/// - **Activity 1.0 → 0.8 over days 0–64** [A]: a semi-continuous culture kept for two months
///   without re-inoculation loses photosynthetic capacity (ageing cells, grazers and bacteria,
///   photodamage in the brighter weeks); −20 % in nine weeks is a moderate decline, one prior
///   standard deviation of the twin's activity state (`assimilate`, σ 0.2). The factor is on
///   μ_max, the one rate behind both the CO₂ uptake and the O₂ production.
/// - **Make-up water 3.5 eq/m³, DIC 3.57 mol/m³ from day 20** [A]: the plant's supply switches
///   from the calibrated water (A_in 5.0, C_T,in 5.3: a CO₂-rich groundwater, pH ≈ 7.6 at 20 °C) to
///   a softer water with less CO₂, as a blend of reservoir and desalinated water would be
///   (3.5 meq/L, pH 8.0 at the medium's 20 °C: `chem::dic_from_ph` gives 3.57 mol/m³; tested).
///   Dilution then lowers the culture's buffer: with 10 %/day harvests refilled and ≈ 5 mm/day of
///   evaporation made up, the culture's alkalinity tends to A_in·(15 + 5)/15 ≈ 1.33·A_in, ≈ 6.7
///   eq/m³ on the old water and ≈ 4.7 on the new (e-folding ≈ two weeks), so the PI's process
///   gain grows by about the ratio, towards §13b's low-buffer plant that limit-cycles at 3 (with
///   seed 101 the PLC's PI limit-cycles on days 45–53, at 4.4–4.9 eq/m³: `sim-plant/README.md`).
/// - **pH probe +0.003 pH/day, recalibrated on day 35 at 10:00**: a glass electrode's
///   calibration drifts by a few mpH a day (§9's drift is ±0.02/day as a random walk; this one is
///   its deterministic, one-signed part); +0.003/day reaches +0.106 after five weeks, the error a
///   monthly buffer check finds and corrects. The PI holds the *reading* at 8, so the true pH
///   sinks with the offset; the recalibration is done in the working morning, inside the active
///   period, so the reading steps by −0.106 while the loop runs.
/// - **Benchmark harvests on days 42–48**: a week of larger harvests (a biomass order): the
///   benchmark preset takes 20 % of the depth in one pulse (09:00 on odd days of the year, 12:00
///   on even ones) against the data-like 10 % in 4 mm pulses at 11:00, so the week's refills bring
///   in twice the new water and its alkalinity falls faster.
pub(super) const SPRING_DRIFT: SeasonDrift = SeasonDrift {
    activity: ActivityRamp {
        first_factor: 1.0,
        last_factor: 0.8,
        last_day: SPRING_DAYS - 1,
    },
    medium_switch: Some(MediumSwitch {
        from_day: 20,
        medium: Medium {
            alkalinity_eq_m3: 3.5,
            dic_mol_m3: 3.57,
        },
    }),
    probe: ProbeDrift {
        rate_ph_per_day: 0.003,
        recalibrations: &[ProbeRecalibration {
            day: 35,
            local_hour: 10.0,
        }],
    },
    harvest_spells: &[HarvestSpell {
        first_day: 42,
        last_day: 48,
        preset: HarvestPreset::Benchmark,
    }],
};

/// SplitMix64's finaliser: a fixed, well-mixed function of `x`.
fn mix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The key of `spring-season`'s sky sequence (any fixed number picks one sequence; this is
/// "SPRING" in ASCII).
const SPRING_SKY_KEY: u64 = 0x5350_5249_4e47;

/// The sky of `spring-season`'s day `index` of `count`: clear with a probability rising from
/// 0.35 (late April) to 0.75 (late June) [A: Almería has ≈ 6–7 h of sunshine a day in April and
/// ≈ 11 in June], else a clear morning and broken afternoon (40 % of the rest), broken all day
/// (35 %) or overcast until noon then broken (25 %). The draw is a fixed hash of the index, so
/// the sequence is the scenario's, whatever the run's seed.
pub(super) fn spring_day_plan(index: u32, count: u32) -> DayPlan {
    let u = (mix64(SPRING_SKY_KEY ^ u64::from(index)) >> 11) as f64 / (1u64 << 53) as f64;
    let progress = f64::from(index) / f64::from(count.saturating_sub(1).max(1));
    let p_clear = 0.35 + 0.40 * progress;
    if u < p_clear {
        return CLEAR_DAY;
    }
    let rest = (u - p_clear) / (1.0 - p_clear);
    if rest < 0.40 {
        APRIL_DAY
    } else if rest < 0.75 {
        BROKEN_DAY
    } else {
        OVERCAST_THEN_BROKEN_DAY
    }
}

#[cfg(test)]
#[path = "season_tests.rs"]
mod tests;
