//! The ISA 1976 (U.S. Standard Atmosphere 1976) up to 84.852 km geopotential: temperature,
//! pressure, density and speed of sound, in `f64`.
//!
//! The standard is defined in geopotential height `H`; [`isa`] takes a geometric height
//! and converts it with the standard's own earth radius `r₀ = 6 356 766 m`,
//! `H = r₀ h / (r₀ + h)`. The simulator feeds it the ellipsoidal height (the geoid–ellipsoid
//! separation is ignored: it shifts the air density by well under 1 % at the RD-08 site).
//!
//! ```
//! use fusekit_models::atmosphere::isa;
//! let sl = isa(0.0).unwrap();
//! assert!((sl.density - 1.225).abs() < 1e-3);
//! ```

use thiserror::Error;

/// Standard gravity `g₀` (m/s²) of the geopotential definition.
pub const G0: f64 = 9.806_65;
/// Specific gas constant of dry air `R* / M₀` (J/(kg K)), with the 1976 standard's
/// `R* = 8.31432 J/(mol K)` and `M₀ = 0.0289644 kg/mol`.
pub const R_AIR: f64 = 8.314_32 / 0.028_964_4;
/// Ratio of specific heats of air.
pub const GAMMA_AIR: f64 = 1.4;
/// Earth radius (m) the standard uses to convert geometric to geopotential height.
pub const GEOPOTENTIAL_RADIUS: f64 = 6_356_766.0;
/// Sea-level pressure (Pa).
pub const P0: f64 = 101_325.0;
/// Sea-level temperature (K).
pub const T0: f64 = 288.15;
/// Lowest geopotential height (m) the standard tabulates.
pub const H_MIN: f64 = -5_000.0;
/// Highest geopotential height (m) of the layered model (86 km geometric).
pub const H_MAX: f64 = 84_852.0;

/// Layers: (base geopotential height m, base temperature K, lapse rate K/m).
const LAYERS: [(f64, f64, f64); 7] = [
    (0.0, 288.15, -0.0065),
    (11_000.0, 216.65, 0.0),
    (20_000.0, 216.65, 0.001),
    (32_000.0, 228.65, 0.0028),
    (47_000.0, 270.65, 0.0),
    (51_000.0, 270.65, -0.0028),
    (71_000.0, 214.65, -0.002),
];

/// Air properties at one height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtmosphereState {
    /// Temperature (K).
    pub temperature: f64,
    /// Pressure (Pa).
    pub pressure: f64,
    /// Density (kg/m³).
    pub density: f64,
    /// Speed of sound (m/s).
    pub speed_of_sound: f64,
}

/// The height is outside the range the standard defines.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum AtmosphereError {
    /// Geopotential height outside `[H_MIN, H_MAX]` (or not finite).
    #[error("geopotential height {h} m is outside the ISA 1976 range [{min}, {max}] m")]
    OutOfRange {
        /// The height asked for (m, geopotential).
        h: f64,
        /// Lowest height (m).
        min: f64,
        /// Highest height (m).
        max: f64,
    },
}

/// Geopotential height (m) of a geometric height `h` (m).
pub fn geopotential_height(h: f64) -> f64 {
    GEOPOTENTIAL_RADIUS * h / (GEOPOTENTIAL_RADIUS + h)
}

/// Pressure at the end of a layer (or at `hp` inside it) from its base values.
fn layer_pressure(p_base: f64, t_base: f64, lapse: f64, dh: f64) -> f64 {
    if lapse == 0.0 {
        p_base * (-G0 * dh / (R_AIR * t_base)).exp()
    } else {
        p_base * (t_base / (t_base + lapse * dh)).powf(G0 / (R_AIR * lapse))
    }
}

/// ISA 1976 at geopotential height `hp` (m).
pub fn isa_geopotential(hp: f64) -> Result<AtmosphereState, AtmosphereError> {
    if !(H_MIN..=H_MAX).contains(&hp) {
        return Err(AtmosphereError::OutOfRange {
            h: hp,
            min: H_MIN,
            max: H_MAX,
        });
    }
    // Walk up the layers, carrying the base pressure (the first layer also serves below 0).
    let mut p_base = P0;
    let mut idx = 0;
    while idx + 1 < LAYERS.len() && hp >= LAYERS[idx + 1].0 {
        let (hb, tb, l) = LAYERS[idx];
        p_base = layer_pressure(p_base, tb, l, LAYERS[idx + 1].0 - hb);
        idx += 1;
    }
    let (hb, tb, l) = LAYERS[idx];
    let dh = hp - hb;
    let temperature = tb + l * dh;
    let pressure = layer_pressure(p_base, tb, l, dh);
    Ok(AtmosphereState {
        temperature,
        pressure,
        density: pressure / (R_AIR * temperature),
        speed_of_sound: (GAMMA_AIR * R_AIR * temperature).sqrt(),
    })
}

/// ISA 1976 at geometric height `h` (m above mean sea level).
pub fn isa(h: f64) -> Result<AtmosphereState, AtmosphereError> {
    isa_geopotential(geopotential_height(h))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    #[test]
    fn sea_level() {
        let s = isa(0.0).unwrap();
        assert_eq!(s.temperature, 288.15);
        assert_eq!(s.pressure, 101_325.0);
        assert!(rel(s.density, 1.225) < 1e-4, "{}", s.density);
        assert!(
            rel(s.speed_of_sound, 340.294) < 1e-5,
            "{}",
            s.speed_of_sound
        );
    }

    #[test]
    fn layer_bases_match_the_table() {
        // U.S. Standard Atmosphere 1976, Table I (geopotential heights): T (K), p (Pa), ρ.
        let table = [
            (11_000.0, 216.65, 22_632.06, 0.363_918),
            (20_000.0, 216.65, 5_474.889, 0.088_034_6),
            (32_000.0, 228.65, 868.018_7, 0.013_225_0),
            (47_000.0, 270.65, 110.906_3, 0.001_427_53),
        ];
        for (hp, t, p, rho) in table {
            let s = isa_geopotential(hp).unwrap();
            assert!((s.temperature - t).abs() < 1e-9, "T at {hp}");
            assert!(rel(s.pressure, p) < 2e-6, "p at {hp}: {}", s.pressure);
            assert!(rel(s.density, rho) < 2e-5, "rho at {hp}: {}", s.density);
        }
        // Continuity across a layer boundary.
        let below = isa_geopotential(11_000.0 - 1e-6).unwrap();
        let above = isa_geopotential(11_000.0).unwrap();
        assert!(rel(below.pressure, above.pressure) < 1e-9);
    }

    #[test]
    fn geometric_heights() {
        // Table values at geometric 1 km and 11 km.
        let s = isa(1_000.0).unwrap();
        assert!((s.temperature - 281.651).abs() < 1e-3);
        assert!(rel(s.pressure, 89_876.3) < 1e-5, "{}", s.pressure);
        assert!(rel(s.density, 1.1117) < 5e-5, "{}", s.density); // table: 5 digits
        let s = isa(11_000.0).unwrap();
        assert!((s.temperature - 216.774).abs() < 1e-3, "{}", s.temperature);
        assert!(rel(s.pressure, 22_699.9) < 1e-5, "{}", s.pressure);
        assert!(
            rel(s.speed_of_sound, 295.154) < 1e-5,
            "{}",
            s.speed_of_sound
        );
    }

    #[test]
    fn out_of_range_is_an_error() {
        assert!(isa(90_000.0).is_err());
        assert!(isa(-6_000.0).is_err());
        assert!(isa(f64::NAN).is_err());
        assert!(isa(-4_000.0).is_ok());
    }
}
