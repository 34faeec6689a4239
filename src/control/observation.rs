//! The agent's observation: the paper's inputs, in a fixed layout.
//!
//! | index | name | unit |
//! |---|---|---|
//! | 0 | `culture_temperature_c` | °C |
//! | 1 | `irradiance_w_m2` | W/m² |
//! | 2 | `dissolved_oxygen_percent` | % sat |
//! | 3 | `dilution_flow_l_min` | L/min |
//! | 4 | `air_flow_l_min` | L/min |
//! | 5 | `co2_flow_l_min` (measured, current actuator) | L/min |
//! | 6 | `time_of_day_sin` = sin(2π·s/86400), s = local seconds since midnight | – |
//! | 7 | `time_of_day_cos` = cos(2π·s/86400) | – |
//! | 8 | `error_ph` = pH_SP − pH (measured, unfiltered) | pH |
//! | 9 | `error_integral_ph_s`, clipped (anti-windup) | pH·s |
//! | 10 | `error_filtered_ph` = pH_SP − pH through a 90 s first-order filter | pH |
//! | 11 | `irradiance_filtered_w_m2`, through the same filter | W/m² |
//! | 12 | `reference_co2_l_min`: what the reference PI would request (below) | L/min |
//!
//! Time of day is encoded as a point on the unit circle, so 23:59:59 and 00:00:00 are
//! neighbours (no jump at midnight). The error integral is the one the nominal PI would hold:
//! advanced by `e·Ts` each active tick with conditional integration against the nominal PI's
//! saturation and clipping (`control::pid::PiLaw::next_integral`), emptied when the controller
//! is inactive. Starting empty at each activation and never bumpless-initialised, it stays in
//! `[−375, 0]` pH·s (where `Kp·I/Ti` lies inside 0–10 L/min). With it, the nominal PI is a pure
//! function of the observation (`control::policy::PiPolicy`), which is what behaviour cloning
//! learns from. The filtered entries see through the pH sensor's noise and quantisation (the
//! raw PI's control effort is mostly that noise, amplified by its gain): the filter's time
//! constant, [`OBSERVATION_FILTER_TIME_CONSTANT_S`], is part of the observation's definition
//! (the one `pi-filt` and `pi-ff` are tuned to in the study), not a setting; the filters are
//! fed every valid sample, active or not, and start at the first one.
//!
//! The reference PI runs in the shadow of whoever acts, like the error integral: the nominal
//! gains on the filtered error, feedforward [`REFERENCE_FEEDFORWARD_L_MIN_PER_W_M2`] × filtered
//! irradiance, output 0–10 L/min, its own integrator (conditional integration against its own
//! saturation, feedforward included), emptied when the controller is inactive and at each
//! activation, advanced on each active tick with a valid pH. It is the filtered PI with
//! feedforward that `pi-ff` is in the study, with constants fixed by the observation's
//! definition (the full study's tuned ones), and what a residual actor of the learned
//! controller adds its correction to. Values are raw (not normalised: normalisation travels
//! with the policy).

use super::filter::FirstOrderFilter;
use super::pid::{PiController, PiGains, PiLaw};
use super::snapshot::{Channel, PerChannel, TickTime};

/// Number of observation entries.
pub const OBSERVATION_DIM: usize = 13;

/// Time constant of the filter behind the filtered entries, s.
pub const OBSERVATION_FILTER_TIME_CONSTANT_S: f64 = 90.0;

/// Feedforward gain of the reference PI, L/min per W/m² of filtered irradiance.
pub const REFERENCE_FEEDFORWARD_L_MIN_PER_W_M2: f64 = 0.004;

/// Names of the entries, in index order (CSV headers use them).
pub const OBSERVATION_FIELDS: [&str; OBSERVATION_DIM] = [
    "culture_temperature_c",
    "irradiance_w_m2",
    "dissolved_oxygen_percent",
    "dilution_flow_l_min",
    "air_flow_l_min",
    "co2_flow_l_min",
    "time_of_day_sin",
    "time_of_day_cos",
    "error_ph",
    "error_integral_ph_s",
    "error_filtered_ph",
    "irradiance_filtered_w_m2",
    "reference_co2_l_min",
];

/// Index of the control error in the observation.
pub const ERROR_INDEX: usize = 8;
/// Index of the clipped error integral in the observation.
pub const ERROR_INTEGRAL_INDEX: usize = 9;
/// Index of the irradiance in the observation.
pub const IRRADIANCE_INDEX: usize = 1;
/// Index of the filtered control error in the observation.
pub const ERROR_FILTERED_INDEX: usize = 10;
/// Index of the filtered irradiance in the observation.
pub const IRRADIANCE_FILTERED_INDEX: usize = 11;
/// Index of the reference PI's request in the observation.
pub const REFERENCE_INDEX: usize = 12;

/// The law of the observation's error integral: the nominal PI (paper gains, 0–10 L/min) at
/// sampling period `tick_period_s`. Fixed, not taken from the config: it is part of the
/// observation's definition, which trained policies and datasets depend on.
pub fn nominal_integral_law(tick_period_s: f64) -> PiLaw {
    PiLaw {
        gains: PiGains::default(),
        tick_period_s,
        output_min_l_min: 0.0,
        output_max_l_min: 10.0,
    }
}

/// The law of the reference PI (module docs) at sampling period `tick_period_s`: the nominal
/// gains, 0–10 L/min. Fixed, like [`nominal_integral_law`].
pub fn reference_pi_law(tick_period_s: f64) -> PiLaw {
    nominal_integral_law(tick_period_s)
}

/// One observation vector (layout in the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation(pub [f64; OBSERVATION_DIM]);

impl Observation {
    /// The control error, pH.
    pub fn error_ph(&self) -> f64 {
        self.0[ERROR_INDEX]
    }

    /// The clipped error integral, pH·s.
    pub fn error_integral_ph_s(&self) -> f64 {
        self.0[ERROR_INTEGRAL_INDEX]
    }

    /// The irradiance, W/m².
    pub fn irradiance_w_m2(&self) -> f64 {
        self.0[IRRADIANCE_INDEX]
    }

    /// The filtered control error, pH.
    pub fn error_filtered_ph(&self) -> f64 {
        self.0[ERROR_FILTERED_INDEX]
    }

    /// The filtered irradiance, W/m².
    pub fn irradiance_filtered_w_m2(&self) -> f64 {
        self.0[IRRADIANCE_FILTERED_INDEX]
    }

    /// What the reference PI requests, L/min.
    pub fn reference_co2_l_min(&self) -> f64 {
        self.0[REFERENCE_INDEX]
    }

    /// The last good value of a measured channel the observation carries (its field is named
    /// as the channel; NaN where none was ever seen); `None` for the pH, which it carries as
    /// the error only.
    pub fn channel(&self, channel: Channel) -> Option<f64> {
        let index = OBSERVATION_FIELDS
            .iter()
            .position(|f| *f == channel.name())?;
        Some(self.0[index])
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }
}

/// The measured inputs of an observation, in their units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObservationInputs {
    /// Culture temperature, °C.
    pub culture_temperature_c: f64,
    /// Irradiance, W/m².
    pub irradiance_w_m2: f64,
    /// Dissolved oxygen, % sat.
    pub dissolved_oxygen_percent: f64,
    /// Dilution flow, L/min.
    pub dilution_flow_l_min: f64,
    /// Air flow, L/min.
    pub air_flow_l_min: f64,
    /// Measured CO2 flow, L/min.
    pub co2_flow_l_min: f64,
    /// Local time, seconds since midnight.
    pub local_seconds_of_day: f64,
    /// pH_SP − pH, pH.
    pub error_ph: f64,
    /// Clipped error integral, pH·s.
    pub error_integral_ph_s: f64,
    /// pH_SP − filtered pH, pH.
    pub error_filtered_ph: f64,
    /// Filtered irradiance, W/m².
    pub irradiance_filtered_w_m2: f64,
    /// The reference PI's request, L/min.
    pub reference_co2_l_min: f64,
}

/// Time of day as (sin, cos) of its angle on a 24-hour circle.
pub fn time_of_day_features(local_seconds_of_day: f64) -> (f64, f64) {
    let angle = std::f64::consts::TAU * local_seconds_of_day / 86_400.0;
    (angle.sin(), angle.cos())
}

/// Lays the inputs out as an observation (pure).
pub fn build_observation(inputs: &ObservationInputs) -> Observation {
    let (sin, cos) = time_of_day_features(inputs.local_seconds_of_day);
    Observation([
        inputs.culture_temperature_c,
        inputs.irradiance_w_m2,
        inputs.dissolved_oxygen_percent,
        inputs.dilution_flow_l_min,
        inputs.air_flow_l_min,
        inputs.co2_flow_l_min,
        sin,
        cos,
        inputs.error_ph,
        inputs.error_integral_ph_s,
        inputs.error_filtered_ph,
        inputs.irradiance_filtered_w_m2,
        inputs.reference_co2_l_min,
    ])
}

/// The observation's error integral: the nominal PI's integrator, kept whoever acts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorIntegral {
    law: PiLaw,
    integral_ph_s: f64,
}

impl ErrorIntegral {
    /// An empty integral clipped by the anti-windup of `law` (the nominal PI's).
    pub fn new(law: PiLaw) -> ErrorIntegral {
        let (lo, hi) = law.integral_bounds_ph_s();
        ErrorIntegral {
            law,
            integral_ph_s: 0.0_f64.clamp(lo, hi),
        }
    }

    /// The integral, pH·s.
    pub fn value_ph_s(&self) -> f64 {
        self.integral_ph_s
    }

    /// Advances by one tick with `error_ph` (non-finite errors leave it unchanged).
    pub fn update(&mut self, error_ph: f64) -> f64 {
        self.integral_ph_s = self.law.next_integral(self.integral_ph_s, error_ph, 0.0);
        self.integral_ph_s
    }

    /// Empties it (controller inactive).
    pub fn reset(&mut self) {
        let (lo, hi) = self.law.integral_bounds_ph_s();
        self.integral_ph_s = 0.0_f64.clamp(lo, hi);
    }
}

/// The observation's state, kept tick by tick whoever acts: the last good value of every
/// channel, the fixed filters of pH and irradiance, the error integral and the reference PI
/// (module docs). [`crate::control::Controller::step`] feeds it every tick.
#[derive(Clone, Debug)]
pub struct Tracker {
    setpoint_ph: f64,
    tick_period_s: f64,
    last_good: PerChannel<Option<f64>>,
    ph_filter: FirstOrderFilter,
    irradiance_filter: FirstOrderFilter,
    error_integral: ErrorIntegral,
    reference_pi: PiController,
}

impl Tracker {
    /// The state before the first tick, for a setpoint and a sampling period.
    pub fn new(setpoint_ph: f64, tick_period_s: f64) -> Tracker {
        Tracker {
            setpoint_ph,
            tick_period_s,
            last_good: PerChannel::from_fn(|_| None),
            ph_filter: FirstOrderFilter::new(OBSERVATION_FILTER_TIME_CONSTANT_S),
            irradiance_filter: FirstOrderFilter::new(OBSERVATION_FILTER_TIME_CONSTANT_S),
            error_integral: ErrorIntegral::new(nominal_integral_law(tick_period_s)),
            reference_pi: PiController::new(reference_pi_law(tick_period_s)),
        }
    }

    /// This tick's valid values (`None`: the channel failed its check): remembered as the last
    /// good ones; a valid pH and irradiance go through the filters, active or not.
    pub fn feed(&mut self, current: impl Fn(Channel) -> Option<f64>) {
        for c in Channel::ALL {
            if let Some(v) = current(c) {
                self.last_good[c] = Some(v);
            }
        }
        if let Some(ph) = current(Channel::Ph) {
            self.ph_filter.update(ph, self.tick_period_s);
        }
        if let Some(irradiance) = current(Channel::Irradiance) {
            self.irradiance_filter
                .update(irradiance, self.tick_period_s);
        }
    }

    /// The controller is inactive: the error integral and the reference PI are emptied.
    pub fn deactivate(&mut self) {
        self.error_integral.reset();
        self.reference_pi.reset();
    }

    /// The controller activated: the reference PI starts empty, and the error integral too
    /// unless `keep_integral` (the first tick took over a PLC that was dosing).
    pub fn activate(&mut self, keep_integral: bool) {
        self.reference_pi.reset();
        if !keep_integral {
            self.error_integral.reset();
        }
    }

    /// The observation of the tick at `now`, whose measured control error is `error_ph`
    /// (`None`: the pH is invalid). Active with a valid pH, the error integral and the
    /// reference PI advance first; entries of channels never valid are NaN.
    pub fn observe(&mut self, active: bool, error_ph: Option<f64>, now: TickTime) -> Observation {
        let error_filtered = self
            .ph_filter
            .value()
            .map_or(f64::NAN, |ph| self.setpoint_ph - ph);
        let irradiance_filtered = self.irradiance_filter.value().unwrap_or(f64::NAN);
        let feedforward = REFERENCE_FEEDFORWARD_L_MIN_PER_W_M2 * irradiance_filtered;
        let reference_ready = error_filtered.is_finite() && feedforward.is_finite();
        if let (true, Some(e)) = (active, error_ph) {
            self.error_integral.update(e);
            if reference_ready {
                self.reference_pi.update(error_filtered, feedforward);
            }
        }
        let reference_co2_l_min = if reference_ready {
            self.reference_pi.law().output(
                error_filtered,
                self.reference_pi.integral_ph_s(),
                feedforward,
            )
        } else {
            f64::NAN
        };
        let last = |c: Channel| self.last_good[c].unwrap_or(f64::NAN);
        build_observation(&ObservationInputs {
            culture_temperature_c: last(Channel::CultureTemperature),
            irradiance_w_m2: last(Channel::Irradiance),
            dissolved_oxygen_percent: last(Channel::DissolvedOxygen),
            dilution_flow_l_min: last(Channel::DilutionFlow),
            air_flow_l_min: last(Channel::AirFlow),
            co2_flow_l_min: last(Channel::Co2Flow),
            local_seconds_of_day: now.local_seconds_of_day(),
            error_ph: self.setpoint_ph - last(Channel::Ph),
            error_integral_ph_s: self.error_integral.value_ph_s(),
            error_filtered_ph: error_filtered,
            irradiance_filtered_w_m2: irradiance_filtered,
            reference_co2_l_min,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inputs() -> ObservationInputs {
        ObservationInputs {
            culture_temperature_c: 18.5,
            irradiance_w_m2: 420.0,
            dissolved_oxygen_percent: 150.0,
            dilution_flow_l_min: 35.0,
            air_flow_l_min: 200.0,
            co2_flow_l_min: 3.1,
            local_seconds_of_day: 6.0 * 3600.0,
            error_ph: -0.04,
            error_integral_ph_s: -120.0,
            error_filtered_ph: -0.03,
            irradiance_filtered_w_m2: 410.0,
            reference_co2_l_min: 4.2,
        }
    }

    #[test]
    fn each_measured_channel_is_read_back_by_name_and_the_ph_is_not_carried() {
        let o = build_observation(&inputs());
        let got = PerChannel::from_fn(|c| o.channel(c));
        assert_eq!(
            got,
            PerChannel::from([
                None,
                Some(420.0),
                Some(18.5),
                Some(150.0),
                Some(200.0),
                Some(35.0),
                Some(3.1)
            ])
        );
    }

    #[test]
    fn layout_follows_the_documented_indices() {
        let o = build_observation(&inputs());
        let expected = [
            18.5, 420.0, 150.0, 35.0, 200.0, 3.1, 1.0, 0.0, -0.04, -120.0, -0.03, 410.0, 4.2,
        ];
        for (i, (got, want)) in o.0.iter().zip(expected).enumerate() {
            assert!(
                (got - want).abs() < 1e-12,
                "index {i} ({}): {got} != {want}",
                OBSERVATION_FIELDS[i]
            );
        }
        assert_eq!(o.error_ph(), -0.04);
        assert_eq!(o.error_integral_ph_s(), -120.0);
        assert_eq!(o.irradiance_w_m2(), 420.0);
        assert_eq!(o.error_filtered_ph(), -0.03);
        assert_eq!(o.irradiance_filtered_w_m2(), 410.0);
        assert_eq!(o.reference_co2_l_min(), 4.2);
    }

    #[test]
    fn time_of_day_has_no_jump_at_midnight() {
        let (s0, c0) = time_of_day_features(0.0);
        let (s1, c1) = time_of_day_features(86_399.0);
        let gap = ((s0 - s1).powi(2) + (c0 - c1).powi(2)).sqrt();
        // One second is 2π/86400 of the circle.
        assert!(gap < 1e-4, "gap {gap}");
        let (s_noon, c_noon) = time_of_day_features(43_200.0);
        assert!(s_noon.abs() < 1e-12 && (c_noon + 1.0).abs() < 1e-12);
    }

    #[test]
    fn error_integral_is_clipped_and_reset() {
        let mut i = ErrorIntegral::new(nominal_integral_law(10.0));
        // pH 0.01 above the setpoint for a long time: the integral stops where the nominal PI
        // saturates at 10 L/min (32·(0.01 + |I|/1200) = 10 at I = −363), not below.
        let law = nominal_integral_law(10.0);
        for _ in 0..10_000 {
            i.update(-0.01);
        }
        assert!(
            i.value_ph_s() > -363.0 && i.value_ph_s() < -362.8,
            "{}",
            i.value_ph_s()
        );
        assert!(law.unclamped_output(-0.01, i.value_ph_s(), 0.0) <= 10.0);
        assert!(law.unclamped_output(-0.01, i.value_ph_s() - 0.1, 0.0) > 10.0);
        // pH 0.2 below the setpoint: it recovers upwards until the PI's output reaches 0
        // (32·0.2 = 6.4 L/min of P action: I = −240 pH·s), and stops there.
        for _ in 0..10_000 {
            i.update(0.2);
        }
        assert!(
            i.value_ph_s() > -242.0 && i.value_ph_s() <= -240.0,
            "{}",
            i.value_ph_s()
        );
        // A small error in between integrates normally.
        let before = i.value_ph_s();
        i.update(-0.1);
        assert!((i.value_ph_s() - (before - 1.0)).abs() < 1e-9);
        i.reset();
        assert_eq!(i.value_ph_s(), 0.0);
    }
}
