//! The vehicle as data: a serde mirror of `models/data/rd08.toml`, its validation, the motor
//! (thrust curve, impulse, propellant consumption) and the mass properties over the burn.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The RD-08-like vehicle file, embedded so that nothing is read at run time.
pub const RD08_TOML: &str = include_str!("../../data/rd08.toml");

/// Default propellant grain length (m) when the file gives none: an assumption for the
/// 6-grain Pro75 stack (a 0.757 m case, grain centre 0.397 m from the nozzle exit).
pub const DEFAULT_GRAIN_LENGTH: f64 = 0.60;
/// Default propellant grain outer radius (m) when the file gives none (75 mm case, liner).
pub const DEFAULT_GRAIN_RADIUS: f64 = 0.0345;

/// A vehicle file that does not parse or does not describe a vehicle this simulator flies.
#[derive(Debug, Error)]
pub enum VehicleError {
    /// TOML syntax error or a missing / mistyped / unknown field.
    #[error("vehicle TOML does not parse: {0}")]
    Parse(#[from] crate::toml_config::TomlError),
    /// A value that is physically or structurally wrong.
    #[error("vehicle field `{field}` is invalid: {reason}")]
    Invalid {
        /// Dotted path of the field, e.g. `motor.thrust_curve`.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A valid description this simulator does not model.
    #[error("vehicle field `{field}` = {value} is not supported: {reason}")]
    Unsupported {
        /// Dotted path of the field.
        field: &'static str,
        /// Its value.
        value: String,
        /// Why it is not supported.
        reason: &'static str,
    },
}

fn invalid(field: &'static str, reason: impl Into<String>) -> VehicleError {
    VehicleError::Invalid {
        field,
        reason: reason.into(),
    }
}

/// `[site]`: launch site and rail (paper, Table 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Site {
    /// Geodetic latitude (deg).
    pub latitude_deg: f64,
    /// Longitude (deg, east positive).
    pub longitude_deg: f64,
    /// Height of the pad above the WGS-84 ellipsoid (m).
    pub height_m: f64,
    /// Rail azimuth (deg from north, toward east): the initial 3-2-1 yaw.
    pub rail_azimuth_deg: f64,
    /// Rail elevation (deg above the horizon): the initial 3-2-1 pitch.
    pub rail_elevation_deg: f64,
    /// Distance (m) the rocket travels along the rail before it is free.
    pub rail_length_m: f64,
}

/// `[environment]`: descriptive, validated against what the simulator models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Environment {
    /// Atmosphere model name (must be an ISA model).
    pub atmosphere: String,
    /// Wind speed (m/s); the simulator models no wind, so it must be 0.
    pub wind_mps: f64,
    /// Gravity model description (informative).
    pub gravity: String,
}

/// `[airframe]`: geometry. Stations are measured from the aft end toward the nose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Airframe {
    /// Body radius (m); the reference area is `π r²`, the reference length `2 r`.
    pub radius_m: f64,
    /// Overall length (m): the nose tip is at this station.
    pub length_m: f64,
    /// Nose shape: `von Karman`, `ogive`, `cone`, `parabolic` or `elliptical`.
    pub nose_kind: String,
    /// Nose length (m).
    pub nose_length_m: f64,
    /// Number of fins (≥ 3 for an axisymmetric normal force).
    pub fin_count: u32,
    /// Fin root chord (m).
    pub fin_root_chord_m: f64,
    /// Fin tip chord (m).
    pub fin_tip_chord_m: f64,
    /// Fin semi-span (m), root to tip.
    pub fin_span_m: f64,
    /// Leading-edge sweep length (m): axial distance from the root LE to the tip LE.
    pub fin_sweep_m: f64,
    /// Station (m) of the fin root leading edge.
    pub fin_root_le_m: f64,
    /// Fin cant (deg); must be 0 (the simulator models no roll forcing).
    pub fin_cant_deg: f64,
}

/// `[mass]`: the rocket without its motor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DryMass {
    /// Mass (kg).
    pub mass_kg: f64,
    /// Centre-of-gravity station (m).
    pub cg_m: f64,
    /// Lateral (pitch/yaw) moment of inertia about its own CG (kg m²).
    pub inertia_lateral_kgm2: f64,
    /// Axial (roll) moment of inertia (kg m²).
    pub inertia_axial_kgm2: f64,
}

/// `[motor]`: the solid motor. Its stations are measured from its nozzle exit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motor {
    /// Designation.
    pub name: String,
    /// Airframe station (m) of the nozzle exit.
    pub nozzle_at_m: f64,
    /// Loaded mass (kg) = propellant + hardware.
    pub loaded_mass_kg: f64,
    /// Propellant mass (kg).
    pub propellant_kg: f64,
    /// Hardware (case, nozzle, closures) mass (kg).
    pub hardware_mass_kg: f64,
    /// Hardware CG (m from the nozzle exit).
    pub hardware_cg_m: f64,
    /// Propellant CG (m from the nozzle exit); fixed during the burn.
    pub propellant_cg_m: f64,
    /// Hardware inertia about its own CG: `[lateral, lateral, axial]` (kg m²).
    pub hardware_inertia_kgm2: [f64; 3],
    /// Burn time (s); must equal the last thrust-curve time.
    pub burn_time_s: f64,
    /// `(time s, thrust N)` points, linear in between, zero outside.
    pub thrust_curve: Vec<[f64; 2]>,
    /// Propellant grain length (m), for its own inertia; default [`DEFAULT_GRAIN_LENGTH`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub propellant_grain_length_m: Option<f64>,
    /// Propellant grain radius (m), for its own inertia; default [`DEFAULT_GRAIN_RADIUS`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub propellant_grain_radius_m: Option<f64>,
}

/// `[aero]`: the axial drag table (normal force and CP come from the geometry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aero {
    /// `(Mach, C_D)` points, linear in between, clamped outside; reference area `π r²`.
    pub drag_vs_mach: Vec<[f64; 2]>,
}

/// A whole vehicle file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    /// Launch site and rail.
    pub site: Site,
    /// Environment description.
    pub environment: Environment,
    /// Airframe geometry.
    pub airframe: Airframe,
    /// The rocket without its motor.
    pub mass: DryMass,
    /// The motor.
    pub motor: Motor,
    /// The drag table.
    pub aero: Aero,
}

impl Vehicle {
    /// The RD-08-like vehicle of `models/data/rd08.toml` (embedded at compile time).
    ///
    /// ```
    /// let v = fusekit_models::rocket::Vehicle::rd08().unwrap();
    /// assert_eq!(v.motor.name, "M1300-IM");
    /// ```
    pub fn rd08() -> Result<Vehicle, VehicleError> {
        Self::from_toml_str(RD08_TOML)
    }

    /// Parse and validate a vehicle file.
    pub fn from_toml_str(s: &str) -> Result<Vehicle, VehicleError> {
        let v: Vehicle = crate::toml_config::parse(s)?;
        v.validate()?;
        Ok(v)
    }

    /// Check that every value is physical and that the simulator models what it describes.
    pub fn validate(&self) -> Result<(), VehicleError> {
        let pos = |field: &'static str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(invalid(field, format!("must be finite and > 0, got {x}")))
            }
        };
        let s = &self.site;
        let lat_ok = s.latitude_deg.abs() < 89.0; // false for NaN
        if !lat_ok {
            return Err(invalid("site.latitude_deg", "must be within ±89°"));
        }
        if !s.longitude_deg.is_finite()
            || !s.height_m.is_finite()
            || !s.rail_azimuth_deg.is_finite()
        {
            return Err(invalid("site", "non-finite value"));
        }
        if !(s.rail_elevation_deg > 0.0 && s.rail_elevation_deg <= 90.0) {
            return Err(invalid("site.rail_elevation_deg", "must be in (0, 90]"));
        }
        pos("site.rail_length_m", s.rail_length_m)?;

        let e = &self.environment;
        if e.wind_mps != 0.0 {
            return Err(VehicleError::Unsupported {
                field: "environment.wind_mps",
                value: e.wind_mps.to_string(),
                reason: "the truth simulation models no wind",
            });
        }
        if !e.atmosphere.trim().to_ascii_uppercase().starts_with("ISA") {
            return Err(VehicleError::Unsupported {
                field: "environment.atmosphere",
                value: e.atmosphere.clone(),
                reason: "only the ISA 1976 standard atmosphere is modelled",
            });
        }

        let a = &self.airframe;
        pos("airframe.radius_m", a.radius_m)?;
        pos("airframe.length_m", a.length_m)?;
        pos("airframe.nose_length_m", a.nose_length_m)?;
        pos("airframe.fin_root_chord_m", a.fin_root_chord_m)?;
        pos("airframe.fin_span_m", a.fin_span_m)?;
        let fin_ok = a.fin_tip_chord_m >= 0.0 && a.fin_sweep_m >= 0.0; // false for NaN
        if !fin_ok {
            return Err(invalid(
                "airframe.fin_tip_chord_m/fin_sweep_m",
                "must be >= 0",
            ));
        }
        if a.nose_length_m >= a.length_m {
            return Err(invalid(
                "airframe.nose_length_m",
                "must be shorter than the rocket",
            ));
        }
        if !(a.fin_root_le_m >= a.fin_root_chord_m && a.fin_root_le_m <= a.length_m) {
            return Err(invalid(
                "airframe.fin_root_le_m",
                "the fin root must lie on the body (root LE ≥ root chord from the aft end)",
            ));
        }
        if a.fin_count < 3 {
            return Err(VehicleError::Unsupported {
                field: "airframe.fin_count",
                value: a.fin_count.to_string(),
                reason: "fewer than 3 fins gives a non-axisymmetric normal force",
            });
        }
        if a.fin_cant_deg != 0.0 {
            return Err(VehicleError::Unsupported {
                field: "airframe.fin_cant_deg",
                value: a.fin_cant_deg.to_string(),
                reason: "roll forcing is not modelled",
            });
        }
        nose_cp_fraction(&a.nose_kind)?;

        let m = &self.mass;
        pos("mass.mass_kg", m.mass_kg)?;
        pos("mass.inertia_lateral_kgm2", m.inertia_lateral_kgm2)?;
        pos("mass.inertia_axial_kgm2", m.inertia_axial_kgm2)?;
        if !m.cg_m.is_finite() {
            return Err(invalid("mass.cg_m", "not finite"));
        }

        let mo = &self.motor;
        pos("motor.propellant_kg", mo.propellant_kg)?;
        pos("motor.hardware_mass_kg", mo.hardware_mass_kg)?;
        pos("motor.burn_time_s", mo.burn_time_s)?;
        for (f, x) in [
            ("motor.nozzle_at_m", mo.nozzle_at_m),
            ("motor.hardware_cg_m", mo.hardware_cg_m),
            ("motor.propellant_cg_m", mo.propellant_cg_m),
        ] {
            if !x.is_finite() {
                return Err(invalid(f, "not finite"));
            }
        }
        if (mo.propellant_kg + mo.hardware_mass_kg - mo.loaded_mass_kg).abs() > 1e-6 {
            return Err(invalid(
                "motor.loaded_mass_kg",
                format!(
                    "{} ≠ propellant {} + hardware {}",
                    mo.loaded_mass_kg, mo.propellant_kg, mo.hardware_mass_kg
                ),
            ));
        }
        let hi = mo.hardware_inertia_kgm2;
        if !hi.iter().all(|x| x.is_finite() && *x >= 0.0) {
            return Err(invalid(
                "motor.hardware_inertia_kgm2",
                "must be finite and >= 0",
            ));
        }
        if hi[0] != hi[1] {
            return Err(VehicleError::Unsupported {
                field: "motor.hardware_inertia_kgm2",
                value: format!("{hi:?}"),
                reason: "the two lateral inertias must be equal (axisymmetric vehicle)",
            });
        }
        if let Some(l) = mo.propellant_grain_length_m {
            pos("motor.propellant_grain_length_m", l)?;
        }
        if let Some(r) = mo.propellant_grain_radius_m {
            pos("motor.propellant_grain_radius_m", r)?;
        }
        check_table("motor.thrust_curve", &mo.thrust_curve, true)?;
        let last = mo.thrust_curve[mo.thrust_curve.len() - 1];
        if (last[0] - mo.burn_time_s).abs() > 1e-9 {
            return Err(invalid(
                "motor.burn_time_s",
                format!("{} ≠ last thrust-curve time {}", mo.burn_time_s, last[0]),
            ));
        }
        if mo.thrust_curve[0][0] < 0.0 {
            return Err(invalid(
                "motor.thrust_curve",
                "times must be >= 0 (0 = ignition)",
            ));
        }
        check_table("aero.drag_vs_mach", &self.aero.drag_vs_mach, false)?;
        if self.aero.drag_vs_mach[0][0] != 0.0 {
            return Err(invalid("aero.drag_vs_mach", "must start at Mach 0"));
        }
        Ok(())
    }

    /// Station (m) of the motor hardware CG.
    pub fn hardware_station(&self) -> f64 {
        self.motor.nozzle_at_m + self.motor.hardware_cg_m
    }

    /// Station (m) of the propellant CG.
    pub fn propellant_station(&self) -> f64 {
        self.motor.nozzle_at_m + self.motor.propellant_cg_m
    }
}

/// Abscissae strictly increasing, ordinates finite and ≥ 0 (> 0 unless `allow_zero`), ≥ 2 rows.
fn check_table(field: &'static str, t: &[[f64; 2]], allow_zero: bool) -> Result<(), VehicleError> {
    if t.len() < 2 {
        return Err(invalid(field, "needs at least 2 points"));
    }
    for (i, p) in t.iter().enumerate() {
        if !p[0].is_finite() || !p[1].is_finite() || p[1] < 0.0 || (!allow_zero && p[1] == 0.0) {
            return Err(invalid(
                field,
                format!("point {i} = {p:?} is not a valid value"),
            ));
        }
        if i > 0 && p[0] <= t[i - 1][0] {
            return Err(invalid(
                field,
                format!("abscissa not increasing at point {i}"),
            ));
        }
    }
    Ok(())
}

/// Linear interpolation in a validated table, clamped at both ends.
pub(crate) fn interp_clamped(t: &[[f64; 2]], x: f64) -> f64 {
    let n = t.len();
    if x <= t[0][0] {
        return t[0][1];
    }
    if x >= t[n - 1][0] {
        return t[n - 1][1];
    }
    // First point with abscissa > x.
    let k = t.partition_point(|p| p[0] <= x);
    let (a, b) = (t[k - 1], t[k]);
    a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])
}

/// The motor's thrust, delivered impulse and propellant consumption.
///
/// Thrust is linear between the curve's points and zero outside; the propellant burnt by
/// time `t` is `m_p0 · I(t) / I_total`, so the mass flow is `m_p0 · T(t) / I_total`.
#[derive(Debug, Clone)]
pub struct ThrustCurve {
    points: Vec<[f64; 2]>,
    /// Impulse delivered up to each point (N s).
    cumulative: Vec<f64>,
}

impl ThrustCurve {
    /// From validated `(t, F)` points.
    pub fn new(points: &[[f64; 2]]) -> Result<Self, VehicleError> {
        check_table("motor.thrust_curve", points, true)?;
        let mut cumulative = vec![0.0; points.len()];
        for k in 1..points.len() {
            let (a, b) = (points[k - 1], points[k]);
            cumulative[k] = cumulative[k - 1] + 0.5 * (a[1] + b[1]) * (b[0] - a[0]);
        }
        if cumulative[points.len() - 1] <= 0.0 {
            return Err(invalid("motor.thrust_curve", "zero total impulse"));
        }
        Ok(ThrustCurve {
            points: points.to_vec(),
            cumulative,
        })
    }

    /// Thrust (N) at time `t` after ignition.
    pub fn thrust(&self, t: f64) -> f64 {
        let p = &self.points;
        if t < p[0][0] || t > p[p.len() - 1][0] {
            0.0
        } else {
            interp_clamped(p, t)
        }
    }

    /// Impulse (N s) delivered from ignition to `t` (exact integral of the linear curve).
    pub fn impulse(&self, t: f64) -> f64 {
        let p = &self.points;
        let n = p.len();
        if t <= p[0][0] {
            return 0.0;
        }
        if t >= p[n - 1][0] {
            return self.cumulative[n - 1];
        }
        let k = p.partition_point(|q| q[0] <= t);
        let (a, b) = (p[k - 1], p[k]);
        let tau = t - a[0];
        let slope = (b[1] - a[1]) / (b[0] - a[0]);
        self.cumulative[k - 1] + a[1] * tau + 0.5 * slope * tau * tau
    }

    /// Total impulse (N s).
    pub fn total_impulse(&self) -> f64 {
        self.cumulative[self.cumulative.len() - 1]
    }

    /// Time (s) of the last point: burnout.
    pub fn burnout_time(&self) -> f64 {
        self.points[self.points.len() - 1][0]
    }
}

/// Mass properties about the instantaneous CG, and their rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProperties {
    /// Total mass (kg).
    pub mass: f64,
    /// CG station (m from the aft end).
    pub cg: f64,
    /// Axial (roll) inertia about the CG (kg m²).
    pub inertia_axial: f64,
    /// Lateral (pitch/yaw) inertia about the CG (kg m²).
    pub inertia_lateral: f64,
    /// Mass rate ṁ (kg/s, ≤ 0).
    pub mass_rate: f64,
    /// Rate of the axial inertia (kg m²/s).
    pub inertia_axial_rate: f64,
    /// Rate of the lateral inertia about the (moving) CG (kg m²/s).
    pub inertia_lateral_rate: f64,
}

/// Airframe + motor hardware + remaining propellant, combined with the parallel-axis theorem.
///
/// The propellant grain is a uniform solid cylinder of fixed size and CG whose density falls
/// as it burns (so its own inertia scales with its mass) — a documented simplification.
#[derive(Debug, Clone)]
pub struct MassModel {
    dry: (f64, f64, f64, f64),      // mass, station, I_lat, I_ax
    hardware: (f64, f64, f64, f64), // mass, station, I_lat, I_ax
    propellant0: f64,
    propellant_station: f64,
    /// Squared radii of gyration of the grain: (lateral, axial).
    grain_k2: (f64, f64),
}

impl MassModel {
    /// From a validated vehicle.
    pub fn new(v: &Vehicle) -> Self {
        let l = v
            .motor
            .propellant_grain_length_m
            .unwrap_or(DEFAULT_GRAIN_LENGTH);
        let r = v
            .motor
            .propellant_grain_radius_m
            .unwrap_or(DEFAULT_GRAIN_RADIUS);
        MassModel {
            dry: (
                v.mass.mass_kg,
                v.mass.cg_m,
                v.mass.inertia_lateral_kgm2,
                v.mass.inertia_axial_kgm2,
            ),
            hardware: (
                v.motor.hardware_mass_kg,
                v.hardware_station(),
                v.motor.hardware_inertia_kgm2[0],
                v.motor.hardware_inertia_kgm2[2],
            ),
            propellant0: v.motor.propellant_kg,
            propellant_station: v.propellant_station(),
            grain_k2: (l * l / 12.0 + r * r / 4.0, r * r / 2.0),
        }
    }

    /// Initial (loaded) propellant mass (kg).
    pub fn initial_propellant(&self) -> f64 {
        self.propellant0
    }

    /// Mass properties with `mp` kg of propellant left, burning at `mp_rate` kg/s (≤ 0).
    pub fn at(&self, mp: f64, mp_rate: f64) -> MassProperties {
        let (md, xd, ild, iad) = self.dry;
        let (mh, xh, ilh, iah) = self.hardware;
        let xp = self.propellant_station;
        let (kl2, ka2) = self.grain_k2;
        let mass = md + mh + mp;
        let cg = (md * xd + mh * xh + mp * xp) / mass;
        let inertia_lateral = ild
            + md * (xd - cg).powi(2)
            + ilh
            + mh * (xh - cg).powi(2)
            + mp * (kl2 + (xp - cg).powi(2));
        let inertia_axial = iad + iah + mp * ka2;
        // d/dmp of Σ mᵢ (xᵢ − cg)² is (xp − cg)²: the CG-shift terms cancel (Σ mᵢ (xᵢ − cg) = 0).
        MassProperties {
            mass,
            cg,
            inertia_axial,
            inertia_lateral,
            mass_rate: mp_rate,
            inertia_axial_rate: mp_rate * ka2,
            inertia_lateral_rate: mp_rate * (kl2 + (xp - cg).powi(2)),
        }
    }
}

/// Nose CP position as a fraction of the nose length from the tip (Barrowman's table; the
/// von Kármán value is exact: `X = L − V/A_base = L/2` for that shape).
pub fn nose_cp_fraction(kind: &str) -> Result<f64, VehicleError> {
    let k: String = kind
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect::<String>()
        .to_ascii_lowercase();
    match k.as_str() {
        "vonkarman" | "haack" | "ldhaack" => Ok(0.5),
        "ogive" | "tangentogive" => Ok(0.466),
        "cone" | "conical" => Ok(2.0 / 3.0),
        "parabolic" => Ok(0.5),
        "elliptical" => Ok(1.0 / 3.0),
        _ => Err(VehicleError::Unsupported {
            field: "airframe.nose_kind",
            value: kind.to_string(),
            reason: "known nose shapes: von Karman, ogive, cone, parabolic, elliptical",
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rd08_parses_and_matches_the_shared_file() {
        let v = Vehicle::rd08().unwrap();
        assert_eq!(v.site.rail_azimuth_deg, 10.0);
        assert_eq!(v.site.rail_elevation_deg, 85.0);
        assert_eq!(v.airframe.fin_count, 4);
        assert_eq!(v.motor.thrust_curve.len(), 18);
        assert_eq!(v.aero.drag_vs_mach.len(), 17);
        assert!((v.mass.mass_kg + v.motor.loaded_mass_kg - 24.365).abs() < 1e-12);
    }

    #[test]
    fn bad_files_give_clear_errors() {
        assert!(matches!(
            Vehicle::from_toml_str("not toml ["),
            Err(VehicleError::Parse(_))
        ));
        let windy = RD08_TOML.replace("wind_mps   = 0.0", "wind_mps   = 3.0");
        assert!(matches!(
            Vehicle::from_toml_str(&windy),
            Err(VehicleError::Unsupported {
                field: "environment.wind_mps",
                ..
            })
        ));
        let heavy = RD08_TOML.replace("loaded_mass_kg = 5.657", "loaded_mass_kg = 6.0");
        let err = Vehicle::from_toml_str(&heavy).unwrap_err();
        assert!(err.to_string().contains("motor.loaded_mass_kg"), "{err}");
        let nose = RD08_TOML.replace("\"von Karman\"", "\"banana\"");
        assert!(Vehicle::from_toml_str(&nose).is_err());
        let typo = RD08_TOML.replace("fin_span_m", "fin_spam_m");
        assert!(matches!(
            Vehicle::from_toml_str(&typo),
            Err(VehicleError::Parse(_))
        ));
    }

    #[test]
    fn thrust_curve_impulse() {
        let v = Vehicle::rd08().unwrap();
        let c = ThrustCurve::new(&v.motor.thrust_curve).unwrap();
        // RASP data of the 6438M1300: ≈ 6421 N s (the file's comment); trapezoid integral.
        assert!(
            (c.total_impulse() - 6421.0).abs() < 5.0,
            "{}",
            c.total_impulse()
        );
        assert_eq!(c.thrust(-0.1), 0.0);
        assert_eq!(c.thrust(5.0), 0.0);
        assert!((c.thrust(0.0045) - 197.0525).abs() < 1e-9);
        // impulse() is the integral of thrust(): check by fine quadrature.
        let (mut acc, n) = (0.0, 200_000);
        let dt = 4.901 / n as f64;
        for k in 0..n {
            acc += c.thrust((k as f64 + 0.5) * dt) * dt;
            let t = (k + 1) as f64 * dt;
            if k % 40_000 == 39_999 {
                assert!((acc - c.impulse(t)).abs() < 1e-3, "t={t}");
            }
        }
    }

    #[test]
    fn mass_properties_and_their_rates() {
        let v = Vehicle::rd08().unwrap();
        let m = MassModel::new(&v);
        let full = m.at(3.595, 0.0);
        let empty = m.at(0.0, 0.0);
        assert!((full.mass - 24.365).abs() < 1e-12);
        assert!((empty.mass - 20.770).abs() < 1e-12);
        assert!(full.cg < empty.cg, "CG moves forward as the motor burns");
        // Hand check of the loaded CG.
        let cg = (18.708 * 1.2 + 2.062 * 0.317 + 3.595 * 0.397) / 24.365;
        assert!((full.cg - cg).abs() < 1e-12);
        // Rates are the derivatives with respect to the propellant mass times ṁ.
        let (mp, h) = (2.0, 1e-6);
        let r = m.at(mp, -1.0);
        let d_lat =
            (m.at(mp + h, 0.0).inertia_lateral - m.at(mp - h, 0.0).inertia_lateral) / (2.0 * h);
        let d_ax = (m.at(mp + h, 0.0).inertia_axial - m.at(mp - h, 0.0).inertia_axial) / (2.0 * h);
        assert!((r.inertia_lateral_rate + d_lat).abs() < 1e-6);
        assert!((r.inertia_axial_rate + d_ax).abs() < 1e-9);
        assert!(full.inertia_lateral > 9.744 && full.inertia_lateral < 20.0);
    }
}
