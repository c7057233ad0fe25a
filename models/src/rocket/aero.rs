//! Aerodynamics: axial drag from the `C_D(M)` table, Barrowman normal force and centre of
//! pressure (nose + fins with body interference), and pitch/yaw damping.
//!
//! Forces are built component by component in body axes (x forward, y right, z down):
//!
//! - **axial**: `F_x = −½ ρ S C_D(M) |v| v_x` (i.e. `C_A = C_D cos α`), `S = π r²`;
//! - **normal**, per component `i` (nose, fins) at station `x_i`:
//!   `F_i = −½ ρ S C_Nα,i |v_i| [0, v_i,y, v_i,z]` with `v_i = v + ω × (x_i − x_cg) x̂` the
//!   local air velocity, i.e. `C_N = C_Nα sin α_i` — linear Barrowman at small α, bounded at
//!   large α. Because each component sees its own local velocity, the same term gives the
//!   restoring moment about the CG *and* the classic lift damping of nose and fins
//!   `−½ ρ V S Σ C_Nα,i (x_i − x_cg)² ω` (Barrowman/Mandell's aerodynamic damping);
//! - **body damping**: cross-flow drag of the body tube, `C_dc = 1.1`, on the local
//!   transverse velocity `ω ξ` fore and aft of the CG: `M = −½ ρ · 0.55 r (l_f⁴ + l_a⁴) |ω⊥| ω⊥`
//!   (the body term of Niskanen's pitch-damping model). The body tube has no linear normal
//!   force in Barrowman's theory (`C_Nα = 0`), so this is its only contribution.
//!
//! The Barrowman coefficients are incompressible (no Prandtl–Glauert factor): RD-08 stays
//! subsonic and the normal-force slope matters mostly at low speed near apogee.

use super::vehicle::{interp_clamped, nose_cp_fraction, Airframe, VehicleError};
use nalgebra::Vector3;
use std::f64::consts::PI;

/// Barrowman's normal-force slopes (per radian, reference area `π r²`) and their stations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Barrowman {
    /// Nose `C_Nα` (= 2 for any nose ending in the body diameter).
    pub cn_alpha_nose: f64,
    /// Station (m from the aft end) of the nose CP.
    pub x_nose: f64,
    /// Fin-set `C_Nα` including the body-interference factor `1 + r/(s + r)`.
    pub cn_alpha_fins: f64,
    /// Station (m from the aft end) of the fin CP.
    pub x_fins: f64,
    /// Reference area `π r²` (m²).
    pub ref_area: f64,
    /// Reference length `2 r` (m).
    pub ref_length: f64,
}

impl Barrowman {
    /// From the airframe geometry.
    pub fn from_airframe(a: &Airframe) -> Result<Self, VehicleError> {
        let r = a.radius_m;
        let d = 2.0 * r;
        let x_nose = a.length_m - nose_cp_fraction(&a.nose_kind)? * a.nose_length_m;
        let (cr, ct, s, xr) = (
            a.fin_root_chord_m,
            a.fin_tip_chord_m,
            a.fin_span_m,
            a.fin_sweep_m,
        );
        let n = f64::from(a.fin_count);
        // Mid-chord line length.
        let lf = (s * s + (xr + 0.5 * ct - 0.5 * cr).powi(2)).sqrt();
        let cn_fins_alone =
            4.0 * n * (s / d).powi(2) / (1.0 + (1.0 + (2.0 * lf / (cr + ct)).powi(2)).sqrt());
        let interference = 1.0 + r / (s + r);
        // Fin CP aft of the root leading edge.
        let xf = xr * (cr + 2.0 * ct) / (3.0 * (cr + ct)) + (cr + ct - cr * ct / (cr + ct)) / 6.0;
        Ok(Barrowman {
            cn_alpha_nose: 2.0,
            x_nose,
            cn_alpha_fins: cn_fins_alone * interference,
            x_fins: a.fin_root_le_m - xf,
            ref_area: PI * r * r,
            ref_length: d,
        })
    }

    /// Total `C_Nα` (per radian).
    pub fn cn_alpha(&self) -> f64 {
        self.cn_alpha_nose + self.cn_alpha_fins
    }

    /// Centre-of-pressure station (m from the aft end).
    pub fn x_cp(&self) -> f64 {
        (self.cn_alpha_nose * self.x_nose + self.cn_alpha_fins * self.x_fins) / self.cn_alpha()
    }
}

/// Aerodynamic force and moment about the CG, body axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AeroLoads {
    /// Force (N).
    pub force: Vector3<f64>,
    /// Moment about the CG (N m).
    pub moment: Vector3<f64>,
    /// Mach number at the CG.
    pub mach: f64,
    /// Total angle of attack at the CG (rad, in [0, π]).
    pub alpha: f64,
}

/// The vehicle's aerodynamic model.
#[derive(Debug, Clone)]
pub struct AeroModel {
    /// Normal-force build-up.
    pub barrowman: Barrowman,
    drag: Vec<[f64; 2]>,
    body_radius: f64,
    body_length: f64,
}

impl AeroModel {
    /// From the airframe and the validated drag table.
    pub fn new(a: &Airframe, drag_vs_mach: &[[f64; 2]]) -> Result<Self, VehicleError> {
        Ok(AeroModel {
            barrowman: Barrowman::from_airframe(a)?,
            drag: drag_vs_mach.to_vec(),
            body_radius: a.radius_m,
            body_length: a.length_m,
        })
    }

    /// Drag coefficient at Mach `m` (linear, clamped outside the table).
    pub fn cd(&self, mach: f64) -> f64 {
        interp_clamped(&self.drag, mach)
    }

    /// Loads for air velocity `v` (body axes, m/s; the air moves with the earth, no wind),
    /// body rate relative to the air `w` (rad/s), air density `rho`, speed of sound `a`,
    /// CG station `x_cg`.
    pub fn loads(
        &self,
        v: &Vector3<f64>,
        w: &Vector3<f64>,
        rho: f64,
        a: f64,
        x_cg: f64,
    ) -> AeroLoads {
        let b = &self.barrowman;
        let qs = 0.5 * rho * b.ref_area;
        let speed = v.norm();
        let mach = speed / a;
        let alpha = if speed > 0.0 {
            v[1].hypot(v[2]).atan2(v[0])
        } else {
            0.0
        };
        let mut force = Vector3::new(-qs * self.cd(mach) * speed * v[0], 0.0, 0.0);
        let mut moment = Vector3::zeros();
        for (cn, x) in [(b.cn_alpha_nose, b.x_nose), (b.cn_alpha_fins, b.x_fins)] {
            let arm = Vector3::new(x - x_cg, 0.0, 0.0);
            let vl = v + w.cross(&arm);
            let f = Vector3::new(0.0, vl[1], vl[2]) * (-qs * cn * vl.norm());
            force += f;
            moment += arm.cross(&f);
        }
        // Body-tube cross-flow damping (pitch and yaw only).
        let (lf, la) = ((self.body_length - x_cg).max(0.0), x_cg.max(0.0));
        let kd = 0.5 * rho * 0.55 * self.body_radius * (lf.powi(4) + la.powi(4));
        let wt = w[1].hypot(w[2]);
        moment[1] -= kd * wt * w[1];
        moment[2] -= kd * wt * w[2];
        AeroLoads {
            force,
            moment,
            mach,
            alpha,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rocket::vehicle::{MassModel, Vehicle};

    #[test]
    fn barrowman_rd08_by_hand() {
        let v = Vehicle::rd08().unwrap();
        let b = Barrowman::from_airframe(&v.airframe).unwrap();
        // Hand computation: s/d = 0.738, L_F = 0.0901 m, fins alone 3.80, interference 1.404.
        assert!(
            (b.cn_alpha_fins - 5.336).abs() < 0.01,
            "{}",
            b.cn_alpha_fins
        );
        assert!((b.x_nose - 2.225).abs() < 1e-12);
        assert!((b.x_fins - 0.1082).abs() < 1e-3, "{}", b.x_fins);
        // Stable: CP behind the CG by > 1 calibre, loaded and empty.
        let m = MassModel::new(&v);
        for mp in [3.595, 0.0] {
            let margin = (m.at(mp, 0.0).cg - b.x_cp()) / b.ref_length;
            assert!(margin > 2.0 && margin < 6.0, "static margin {margin}");
        }
    }

    #[test]
    fn loads_restore_and_damp() {
        let v = Vehicle::rd08().unwrap();
        let aero = AeroModel::new(&v.airframe, &v.aero.drag_vs_mach).unwrap();
        let cg = 1.0;
        // Nose-up attitude relative to the flow: velocity has +z body component (α > 0).
        let l = aero.loads(
            &Vector3::new(100.0, 0.0, 5.0),
            &Vector3::zeros(),
            1.2,
            340.0,
            cg,
        );
        assert!(
            l.force[0] < 0.0 && l.force[2] < 0.0,
            "drag aft, normal force opposes w"
        );
        assert!(l.moment[1] < 0.0, "restoring (nose-down) pitch moment");
        assert!((l.alpha - (0.05f64).atan()).abs() < 1e-12);
        // Pure pitch rate: the moment opposes it, and it equals the lift damping term.
        let w = Vector3::new(0.0, 0.3, 0.0);
        let l = aero.loads(&Vector3::new(100.0, 0.0, 0.0), &w, 1.2, 340.0, cg);
        assert!(l.moment[1] < 0.0 && l.moment[2].abs() < 1e-12);
        let b = aero.barrowman;
        let lin = 0.5
            * 1.2
            * 100.0
            * b.ref_area
            * (b.cn_alpha_nose * (b.x_nose - cg).powi(2)
                + b.cn_alpha_fins * (b.x_fins - cg).powi(2))
            * 0.3;
        assert!(
            (l.moment[1] + lin).abs() / lin < 0.02,
            "{} vs {}",
            l.moment[1],
            -lin
        );
        // No flow, no rate: no load.
        let l = aero.loads(&Vector3::zeros(), &Vector3::zeros(), 1.2, 340.0, cg);
        assert_eq!(l.force, Vector3::zeros());
        assert_eq!(l.moment, Vector3::zeros());
    }
}
