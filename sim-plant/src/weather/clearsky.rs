//! Clear‑sky global horizontal irradiance (spec §8.3): Ineichen–Perez (2002) with Kasten–Young
//! (1989) air mass and the monthly Linke turbidity of the site, interpolated linearly between
//! mid‑months (the values apply at the middle of each month, wrapping December → January).
//!
//! Pure functions. G_cs = 0 when the sun is at or below the horizon.

use std::f64::consts::PI;

use super::solar::{Site, SolarGeometry};

/// Monthly Linke turbidity at (36.84 N, −2.46 E), January first (Remund climatology via pvlib).
pub const LINKE_TURBIDITY_ALMERIA: [f64; 12] = [
    2.40, 2.60, 2.50, 3.25, 3.25, 3.65, 3.60, 3.85, 3.65, 2.81, 2.65, 2.26,
];

/// Middle of each month of a 365‑day year, in days since 1 January 00:00 (month start + half
/// its length).
const MID_MONTH_DAY: [f64; 12] = [
    15.5, 45.0, 74.5, 105.0, 135.5, 166.0, 196.5, 227.5, 258.0, 288.5, 319.0, 349.5,
];

/// Interpolate a monthly table (January first) between mid‑months at `year_day`, the time in days
/// since 1 January 00:00 (0 ≤ year_day < 365; values outside wrap). Month m's value applies at
/// the middle of month m of a 365‑day year.
pub fn interpolate_monthly(table: &[f64; 12], year_day: f64) -> f64 {
    let x = year_day.rem_euclid(365.0);
    // Pair of mid‑months around x, wrapping across the year end.
    let (i, j, x0, x1) = if x < MID_MONTH_DAY[0] {
        (11, 0, MID_MONTH_DAY[11] - 365.0, MID_MONTH_DAY[0])
    } else if x >= MID_MONTH_DAY[11] {
        (11, 0, MID_MONTH_DAY[11], MID_MONTH_DAY[0] + 365.0)
    } else {
        let i = MID_MONTH_DAY
            .iter()
            .rposition(|&m| m <= x)
            .unwrap_or(0)
            .min(10);
        (i, i + 1, MID_MONTH_DAY[i], MID_MONTH_DAY[i + 1])
    };
    let w = (x - x0) / (x1 - x0);
    table[i] + w * (table[j] - table[i])
}

/// Extraterrestrial normal irradiance on day `doy` (§8.3).
pub fn extraterrestrial_w_m2(doy: f64) -> f64 {
    1366.1 * (1.0 + 0.033 * (2.0 * PI * doy / 365.0).cos())
}

/// Ineichen–Perez clear‑sky model for one site.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClearSkyModel {
    geometry: SolarGeometry,
    linke_monthly: [f64; 12],
    cg1: f64,
    cg2: f64,
    fh1: f64,
    fh2: f64,
    pressure_factor: f64,
}

impl ClearSkyModel {
    /// Model for `site` with a monthly Linke turbidity table (January first).
    pub fn new(site: Site, linke_monthly: [f64; 12]) -> ClearSkyModel {
        let z = site.altitude_m;
        ClearSkyModel {
            geometry: SolarGeometry::new(site),
            linke_monthly,
            cg1: 5.09e-5 * z + 0.868,
            cg2: 3.92e-5 * z + 0.0387,
            fh1: (-z / 8000.0).exp(),
            fh2: (-z / 1250.0).exp(),
            pressure_factor: (-z / 8434.5).exp(),
        }
    }

    /// The Almería raceway with its Linke climatology.
    pub fn almeria() -> ClearSkyModel {
        ClearSkyModel::new(Site::ALMERIA, LINKE_TURBIDITY_ALMERIA)
    }

    /// The solar geometry used.
    pub fn geometry(&self) -> &SolarGeometry {
        &self.geometry
    }

    /// Linke turbidity at day of year `doy` (1‑based) and UTC hour.
    pub fn linke_turbidity(&self, doy: f64, utc_hour: f64) -> f64 {
        interpolate_monthly(&self.linke_monthly, doy - 1.0 + utc_hour / 24.0)
    }

    /// Clear‑sky global horizontal irradiance for a given cos θ_z, day and Linke turbidity.
    pub fn global_from(&self, cos_zenith: f64, doy: f64, linke: f64) -> f64 {
        if cos_zenith <= 0.0 {
            return 0.0;
        }
        let zenith_deg = cos_zenith.min(1.0).acos().to_degrees();
        let air_mass = 1.0 / (cos_zenith + 0.50572 * (96.07995 - zenith_deg).powf(-1.6364));
        let air_mass_abs = air_mass * self.pressure_factor;
        let attenuation = (-self.cg2 * air_mass_abs * (self.fh1 + self.fh2 * (linke - 1.0))).exp();
        self.cg1 * extraterrestrial_w_m2(doy) * cos_zenith * attenuation
    }

    /// Clear‑sky global horizontal irradiance at day of year `doy` (1‑based) and UTC hour.
    pub fn global_w_m2(&self, doy: f64, utc_hour: f64) -> f64 {
        let cz = self.geometry.position(doy, utc_hour).cos_zenith;
        if cz <= 0.0 {
            return 0.0;
        }
        self.global_from(cz, doy, self.linke_turbidity(doy, utc_hour))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    struct Reference {
        name: &'static str,
        doy: u32,
        sunrise_utc: (u32, u32),
        sunset_utc: (u32, u32),
        max_elevation_deg: f64,
        peak_w_m2: f64,
        daily_kwh_m2: f64,
    }

    /// The §8.3 reference table.
    const REFERENCES: [Reference; 3] = [
        Reference {
            name: "15 April",
            doy: 105,
            sunrise_utc: (5, 41),
            sunset_utc: (18, 39),
            max_elevation_deg: 63.0,
            peak_w_m2: 910.0,
            daily_kwh_m2: 7.0,
        },
        Reference {
            name: "21 June",
            doy: 172,
            sunrise_utc: (4, 56),
            sunset_utc: (19, 27),
            max_elevation_deg: 76.6,
            peak_w_m2: 966.0,
            daily_kwh_m2: 8.1,
        },
        Reference {
            name: "15 November",
            doy: 319,
            sunrise_utc: (6, 53),
            sunset_utc: (16, 56),
            max_elevation_deg: 34.6,
            peak_w_m2: 576.0,
            daily_kwh_m2: 3.47,
        },
    ];

    /// (sunrise h, sunset h, max elevation, peak G, daily kWh) measured on a 10‑s grid.
    fn measure(model: &ClearSkyModel, doy: u32) -> (f64, f64, f64, f64, f64) {
        let (rise, set) = model.geometry().sunrise_sunset_utc_hours(doy).unwrap();
        let d = f64::from(doy);
        let mut peak: f64 = 0.0;
        let mut max_elev: f64 = -90.0;
        let mut energy_wh = 0.0;
        for i in 0..8640 {
            let h = f64::from(i) * 10.0 / 3600.0;
            let g = model.global_w_m2(d, h);
            peak = peak.max(g);
            max_elev = max_elev.max(model.geometry().position(d, h).elevation_deg());
            energy_wh += g * 10.0 / 3600.0;
        }
        (rise, set, max_elev, peak, energy_wh / 1000.0)
    }

    #[test]
    fn reference_table_of_section_8_3() {
        let model = ClearSkyModel::almeria();
        for r in &REFERENCES {
            let (rise, set, elev, peak, daily) = measure(&model, r.doy);
            let hm_of = |h: f64| format!("{:02}:{:04.1}", h.floor(), (h - h.floor()) * 60.0);
            eprintln!(
                "{}: sun {}-{} UTC, max elevation {elev:.2}, peak {peak:.1} W/m2, daily {daily:.3} kWh/m2",
                r.name,
                hm_of(rise),
                hm_of(set)
            );
            let hm = |(h, m): (u32, u32)| f64::from(h) + f64::from(m) / 60.0;
            // Rounded to the minute in the table: 1.5 min tolerance.
            assert!(
                (rise - hm(r.sunrise_utc)).abs() < 1.5 / 60.0,
                "{} sunrise {rise}",
                r.name
            );
            assert!(
                (set - hm(r.sunset_utc)).abs() < 1.5 / 60.0,
                "{} sunset {set}",
                r.name
            );
            assert!(
                (elev - r.max_elevation_deg).abs() < 0.1,
                "{} elevation {elev}",
                r.name
            );
            assert!((peak - r.peak_w_m2).abs() < 5.0, "{} peak {peak}", r.name);
            let tol = if r.daily_kwh_m2 < 4.0 { 0.01 } else { 0.05 };
            assert!(
                (daily - r.daily_kwh_m2).abs() < tol,
                "{} daily {daily}",
                r.name
            );
        }
    }

    #[test]
    fn linke_interpolation_hits_mid_month_values_and_wraps() {
        // (year_day, expected)
        let table = [
            (15.5, 2.40),        // mid‑January
            (31.0 + 14.0, 2.60), // mid‑February
            (105.0, 3.25),       // mid‑April (1 Jan + 105 days = 16 April 00:00)
            (0.0, 2.33),         // halfway between mid‑December and mid‑January
        ];
        for (x, expected) in table {
            let v = interpolate_monthly(&LINKE_TURBIDITY_ALMERIA, x);
            assert!((v - expected).abs() < 0.01, "day {x}: {v} vs {expected}");
        }
        // Continuity across the year end.
        let a = interpolate_monthly(&LINKE_TURBIDITY_ALMERIA, 364.999);
        let b = interpolate_monthly(&LINKE_TURBIDITY_ALMERIA, 0.0);
        assert!((a - b).abs() < 1e-3);
    }

    #[test]
    fn zero_below_horizon() {
        let model = ClearSkyModel::almeria();
        assert_eq!(model.global_w_m2(172.0, 0.0), 0.0);
        assert_eq!(model.global_from(-0.1, 172.0, 3.0), 0.0);
    }
}
