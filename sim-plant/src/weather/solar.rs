//! Solar geometry (spec §8.2): Spencer (1971) declination and equation of time, true solar time
//! and hour angle, giving the cosine of the solar zenith angle at the site. The fractional year
//! is counted from the spec's reference table (see [`SPENCER_DAY_OFFSET`]).
//!
//! All computations are in UTC. The fractional year γ runs continuously with time, so the
//! geometry has no jumps at midnight. Pure functions, no state.

use std::f64::consts::PI;

/// Day offset in Spencer's fractional year: γ = 2π/365·(doy − SPENCER_DAY_OFFSET + (t_UTC − 12)/24).
///
/// §8.2 writes `doy − 1`, but its own reference table (§8.3: 63.0° on 15 April, 34.6° on
/// 15 November, 910/576 W m⁻² peaks, 05:41–18:39 UTC) is reproduced only with `doy − 0`, and that
/// is also the real sun: the 15 April declination is 9.77–10.05° in 2021–2026 (Meeus), against
/// 9.84° with offset 0 and 9.48° with offset 1 (0.3° low, one day early). Offset 0 is used.
pub const SPENCER_DAY_OFFSET: f64 = 0.0;

/// A site on the Earth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Site {
    /// Latitude, degrees north.
    pub latitude_deg: f64,
    /// Longitude, degrees east (west negative).
    pub longitude_deg: f64,
    /// Altitude above sea level.
    pub altitude_m: f64,
}

impl Site {
    /// The IFAPA/UAL raceway in Almería: 36.84° N, 2.46° W, 20 m (§8.2).
    pub const ALMERIA: Site = Site {
        latitude_deg: 36.84,
        longitude_deg: -2.46,
        altitude_m: 20.0,
    };
}

impl Default for Site {
    fn default() -> Site {
        Site::ALMERIA
    }
}

/// Position of the sun at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SunPosition {
    /// Cosine of the zenith angle (negative below the horizon).
    pub cos_zenith: f64,
    /// Solar declination, radians.
    pub declination_rad: f64,
    /// Equation of time, minutes.
    pub equation_of_time_min: f64,
}

impl SunPosition {
    /// Elevation above the horizon, degrees (geometric, no refraction).
    pub fn elevation_deg(&self) -> f64 {
        90.0 - self.zenith_deg()
    }

    /// Zenith angle, degrees.
    pub fn zenith_deg(&self) -> f64 {
        self.cos_zenith.clamp(-1.0, 1.0).acos().to_degrees()
    }
}

/// Precomputed site trigonometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolarGeometry {
    site: Site,
    sin_lat: f64,
    cos_lat: f64,
}

impl SolarGeometry {
    /// Geometry for `site`.
    pub fn new(site: Site) -> SolarGeometry {
        let lat = site.latitude_deg.to_radians();
        SolarGeometry {
            site,
            sin_lat: lat.sin(),
            cos_lat: lat.cos(),
        }
    }

    /// The site.
    pub fn site(&self) -> &Site {
        &self.site
    }

    /// Sun position at day of year `doy` (1 = 1 January) and UTC hour `utc_hour` (may exceed 24
    /// or be negative: γ is continuous).
    pub fn position(&self, doy: f64, utc_hour: f64) -> SunPosition {
        let gamma = 2.0 * PI / 365.0 * (doy - SPENCER_DAY_OFFSET + (utc_hour - 12.0) / 24.0);
        let (s1, c1) = gamma.sin_cos();
        // Multiple angles by the double/triple‑angle identities (cheaper than more sin/cos calls).
        let s2 = 2.0 * s1 * c1;
        let c2 = c1 * c1 - s1 * s1;
        let s3 = s1 * c2 + c1 * s2;
        let c3 = c1 * c2 - s1 * s2;
        let declination_rad = 0.006918 - 0.399912 * c1 + 0.070257 * s1 - 0.006758 * c2
            + 0.000907 * s2
            - 0.002697 * c3
            + 0.00148 * s3;
        let equation_of_time_min =
            229.18 * (0.000075 + 0.001868 * c1 - 0.032077 * s1 - 0.014615 * c2 - 0.040849 * s2);
        let true_solar_time_min =
            60.0 * utc_hour + equation_of_time_min + 4.0 * self.site.longitude_deg;
        let hour_angle_rad = (true_solar_time_min / 4.0 - 180.0).to_radians();
        let (sin_d, cos_d) = declination_rad.sin_cos();
        let cos_zenith = self.sin_lat * sin_d + self.cos_lat * cos_d * hour_angle_rad.cos();
        SunPosition {
            cos_zenith,
            declination_rad,
            equation_of_time_min,
        }
    }

    /// Geometric sunrise and sunset (cos θ_z = 0) of the UTC day `doy`, in UTC hours, found by
    /// bisection on the continuous formula; `None` for polar day or night.
    pub fn sunrise_sunset_utc_hours(&self, doy: u32) -> Option<(f64, f64)> {
        let doy = f64::from(doy);
        let noon = self.solar_noon_utc_hour(doy);
        let cz = |h: f64| self.position(doy, h).cos_zenith;
        if cz(noon) <= 0.0 || cz(noon - 12.0) > 0.0 {
            return None;
        }
        let root = |mut below: f64, mut above: f64| {
            for _ in 0..60 {
                let mid = 0.5 * (below + above);
                if cz(mid) > 0.0 {
                    above = mid;
                } else {
                    below = mid;
                }
            }
            0.5 * (below + above)
        };
        Some((root(noon - 12.0, noon), root(noon + 12.0, noon)))
    }

    /// UTC hour of solar noon (hour angle zero) on day `doy`, by fixed‑point iteration on EoT.
    pub fn solar_noon_utc_hour(&self, doy: f64) -> f64 {
        let mut h = 12.0;
        for _ in 0..4 {
            let eot = self.position(doy, h).equation_of_time_min;
            h = (720.0 - 4.0 * self.site.longitude_deg - eot) / 60.0;
        }
        h
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    #[test]
    fn declination_near_solstices_and_equinox() {
        let g = SolarGeometry::new(Site::ALMERIA);
        // (doy, expected declination in degrees, tolerance)
        // Real values (Meeus, 2023): 15 Apr 9.77°, 21 Jun 23.44°, 15 Nov −18.48°, 21 Dec −23.44°.
        let table = [
            (105.0, 9.77, 0.12),
            (172.0, 23.44, 0.05),
            (319.0, -18.48, 0.12),
            (355.0, -23.44, 0.05),
        ];
        for (doy, expected, tol) in table {
            let d = g.position(doy, 12.0).declination_rad.to_degrees();
            assert!((d - expected).abs() < tol, "doy {doy}: {d}");
        }
    }

    #[test]
    fn noon_elevation_and_sun_below_horizon_at_midnight() {
        let g = SolarGeometry::new(Site::ALMERIA);
        let noon = g.solar_noon_utc_hour(172.0);
        let p = g.position(172.0, noon);
        let expected = 90.0 - 36.84 + p.declination_rad.to_degrees();
        assert!((p.elevation_deg() - expected).abs() < 1e-6);
        assert!(g.position(172.0, 0.0).cos_zenith < 0.0);
    }
}
