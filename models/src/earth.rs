//! WGS-84 earth: constants, radii of curvature, normal gravity, earth and transport rates,
//! ECEF ↔ NED ↔ geodetic conversions, and attitude helpers (Euler 3-2-1 ↔ quaternion ↔ DCM).
//!
//! The functions the INS model calls are generic over [`Scalar`] so that autodiff flows
//! through them; conversions used only by the simulator are `f64`.

use fusekit::manifold::quat_to_dcm;
use fusekit::Scalar;
use nalgebra::{Matrix3, Vector3, Vector4};

/// Semi-major axis `a` (m). (The paper prints 6.378138e6; WGS-84 is 6 378 137 m.)
pub const SEMI_MAJOR_AXIS: f64 = 6_378_137.0;
/// Flattening `f`.
pub const FLATTENING: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared `e² = f (2 − f)` (e = 0.0818191908).
pub const ECCENTRICITY_SQ: f64 = FLATTENING * (2.0 - FLATTENING);
/// Semi-minor axis `b = a (1 − f)` (m).
pub const SEMI_MINOR_AXIS: f64 = SEMI_MAJOR_AXIS * (1.0 - FLATTENING);
/// Earth rotation rate `ω_ie` (rad/s).
pub const EARTH_RATE: f64 = 7.292_115e-5;
/// Geocentric gravitational constant `GM` (m³/s²).
pub const GM: f64 = 3.986_004_418e14;
/// Normal gravity at the equator `γ_e` (m/s²).
pub const GAMMA_EQUATOR: f64 = 9.780_325_335_9;
/// Somigliana's constant `k = b γ_p / (a γ_e) − 1`.
pub const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;
/// `m = ω² a² b / GM`.
pub const GRAVITY_M: f64 = 0.003_449_786_506_84;

/// The latitude terms the INS equations share, computed once per model evaluation: one
/// `sin_cos` and one square root serve the radii, normal gravity, and the earth and
/// transport rates (with dual numbers each elementary function costs a pass over every
/// derivative lane, so sharing them is most of a Jacobian's cost saved).
#[derive(Debug, Clone, Copy)]
pub struct Latitude<S> {
    /// `sin φ`.
    pub sin: S,
    /// `cos φ`.
    pub cos: S,
    /// `W = √(1 − e² sin² φ)`.
    pub w: S,
    /// Prime-vertical radius `R_N = a / W` (m).
    pub rn: S,
    /// Meridian radius `R_M = a (1 − e²) / W³` (m).
    pub rm: S,
}

impl<S: Scalar> Latitude<S> {
    /// The terms at latitude `lat` (rad).
    #[inline(always)]
    pub fn new(lat: S) -> Self {
        let (sin, cos) = lat.sin_cos();
        let w2 = S::one() - sin * sin * ECCENTRICITY_SQ;
        let w = w2.sqrt();
        let inv_w = S::one() / w;
        let rn = inv_w * SEMI_MAJOR_AXIS;
        let rm = inv_w * inv_w * inv_w * (SEMI_MAJOR_AXIS * (1.0 - ECCENTRICITY_SQ));
        Self {
            sin,
            cos,
            w,
            rn,
            rm,
        }
    }

    /// WGS-84 normal gravity (m/s²) at ellipsoidal height `h` (m): see [`normal_gravity`].
    #[inline(always)]
    pub fn gravity(&self, h: S) -> S {
        let s2 = self.sin * self.sin;
        let g0 = (s2 * SOMIGLIANA_K + 1.0) * GAMMA_EQUATOR / self.w;
        let a = SEMI_MAJOR_AXIS;
        let lin = (s2 * (-2.0 * FLATTENING) + (1.0 + FLATTENING + GRAVITY_M)) * (2.0 / a);
        g0 * (S::one() - lin * h + h * h * (3.0 / (a * a)))
    }

    /// Earth rate in NED: see [`earth_rate_ned`].
    #[inline(always)]
    pub fn earth_rate(&self) -> Vector3<S> {
        Vector3::new(self.cos * EARTH_RATE, S::zero(), self.sin * -EARTH_RATE)
    }

    /// Transport rate of the NED frame at height `h` and NED velocity `v`: see
    /// [`transport_rate_ned`].
    #[inline(always)]
    pub fn transport_rate(&self, h: S, v_ned: &Vector3<S>) -> Vector3<S> {
        let east = v_ned[1] / (self.rn + h);
        Vector3::new(east, -v_ned[0] / (self.rm + h), -east * self.sin / self.cos)
    }
}

/// Radii of curvature `(R_N, R_M)` at latitude `lat` (rad): prime vertical (east–west)
/// and meridian (north–south), eqs. 8–9 of the paper.
pub fn radii<S: Scalar>(lat: S) -> (S, S) {
    let l = Latitude::new(lat);
    (l.rn, l.rm)
}

/// WGS-84 normal gravity magnitude (m/s²) at latitude `lat` (rad) and ellipsoidal height
/// `h` (m): Somigliana's formula with the second-order height correction. It includes the
/// centrifugal acceleration of the earth's rotation, and points along the ellipsoid normal
/// (down in NED).
pub fn normal_gravity<S: Scalar>(lat: S, h: S) -> S {
    Latitude::new(lat).gravity(h)
}

/// Earth rate in NED, `ω_ie^n = ω_ie [cos φ, 0, −sin φ]` (eqs. 5–6).
pub fn earth_rate_ned<S: Scalar>(lat: S) -> Vector3<S> {
    Latitude::new(lat).earth_rate()
}

/// Transport rate of the NED frame, `ω_en^n = [v_E/(R_N+h), −v_N/(R_M+h), −v_E tan φ/(R_N+h)]`
/// (erratum 2: the paper's eq. 4 is garbled).
pub fn transport_rate_ned<S: Scalar>(lat: S, h: S, v_ned: &Vector3<S>) -> Vector3<S> {
    Latitude::new(lat).transport_rate(h, v_ned)
}

/// Rotation matrix from ECEF to NED at geodetic `lat`, `lon` (rad), eq. 6.
#[rustfmt::skip]
pub fn dcm_ecef_to_ned(lat: f64, lon: f64) -> Matrix3<f64> {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    Matrix3::new(
        -sl * co, -sl * so, cl, //
        -so, co, 0.0, //
        -cl * co, -cl * so, -sl,
    )
}

/// ECEF position (m) of geodetic `lat`, `lon` (rad) and height `h` (m).
pub fn geodetic_to_ecef(lat: f64, lon: f64, h: f64) -> Vector3<f64> {
    let (rn, _) = radii(lat);
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    Vector3::new(
        (rn + h) * cl * co,
        (rn + h) * cl * so,
        (rn * (1.0 - ECCENTRICITY_SQ) + h) * sl,
    )
}

/// Geodetic `(lat, lon, h)` (rad, rad, m) of an ECEF position, by Newton iteration on the
/// latitude (converges to round-off in a few steps for heights from −1e5 to 1e7 m).
pub fn ecef_to_geodetic(r: &Vector3<f64>) -> (f64, f64, f64) {
    let lon = r[1].atan2(r[0]);
    let p = r[0].hypot(r[1]);
    let mut lat = r[2].atan2(p * (1.0 - ECCENTRICITY_SQ));
    let mut h = 0.0;
    for _ in 0..8 {
        let (rn, _) = radii(lat);
        let cl = lat.cos();
        h = if cl.abs() > 1e-9 {
            p / cl - rn
        } else {
            r[2].abs() - rn * (1.0 - ECCENTRICITY_SQ)
        };
        lat = r[2].atan2(p * (1.0 - ECCENTRICITY_SQ * rn / (rn + h)));
    }
    (lat, lon, h)
}

/// Body → NED quaternion (Hamilton, scalar first) of Euler 3-2-1 angles (rad):
/// yaw ψ about down, then pitch θ about the new y, then roll φ about the new x.
pub fn euler_to_quat(roll: f64, pitch: f64, yaw: f64) -> Vector4<f64> {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    Vector4::new(
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
}

/// Euler 3-2-1 angles `(roll, pitch, yaw)` (rad) of a body → NED quaternion.
pub fn quat_to_euler(q: &Vector4<f64>) -> (f64, f64, f64) {
    let c = quat_to_dcm(q);
    let pitch = (-c[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = c[(2, 1)].atan2(c[(2, 2)]);
    let yaw = c[(1, 0)].atan2(c[(0, 0)]);
    (roll, pitch, yaw)
}

/// Body → NED direction cosine matrix `T_b2n` of a quaternion (eq. 3).
pub fn dcm_body_to_ned<S: Scalar>(q: &Vector4<S>) -> Matrix3<S> {
    quat_to_dcm(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn radii_at_equator_and_pole() {
        let (rn, rm) = radii(0.0);
        assert_relative_eq!(rn, SEMI_MAJOR_AXIS, epsilon = 1e-6);
        assert_relative_eq!(rm, 6_335_439.327, epsilon = 1e-3);
        let (rn, rm) = radii(std::f64::consts::FRAC_PI_2);
        // At the pole both radii equal a²/b.
        let polar = SEMI_MAJOR_AXIS.powi(2) / SEMI_MINOR_AXIS;
        assert_relative_eq!(rn, polar, epsilon = 1e-6);
        assert_relative_eq!(rm, polar, epsilon = 1e-6);
    }

    #[test]
    fn normal_gravity_known_values() {
        // WGS-84: γ_e = 9.7803253359, γ_p = 9.8321849378 m/s².
        assert_relative_eq!(normal_gravity(0.0, 0.0), 9.780_325_335_9, epsilon = 1e-9);
        assert_relative_eq!(
            normal_gravity(std::f64::consts::FRAC_PI_2, 0.0),
            9.832_184_937_8,
            epsilon = 1e-8
        );
        // Free-air gradient ≈ −3.086e-6 s⁻² at mid latitudes.
        let grad = (normal_gravity(0.7, 1000.0) - normal_gravity(0.7, 0.0)) / 1000.0;
        assert_relative_eq!(grad, -3.086e-6, epsilon = 0.01e-6);
    }

    #[test]
    fn geodetic_ecef_round_trip() {
        for &(lat, lon, h) in &[
            (
                -23.211323f64.to_radians(),
                -45.859176f64.to_radians(),
                641.2032,
            ),
            (1.2, 3.0, 10_000.0),
            (-0.3, -2.0, -50.0),
        ] {
            let r = geodetic_to_ecef(lat, lon, h);
            let (la, lo, hh) = ecef_to_geodetic(&r);
            assert_relative_eq!(la, lat, epsilon = 1e-12);
            assert_relative_eq!(lo, lon, epsilon = 1e-12);
            assert_relative_eq!(hh, h, epsilon = 1e-6);
        }
        // A known point: equator, prime meridian, sea level.
        let r = geodetic_to_ecef(0.0, 0.0, 0.0);
        assert_relative_eq!(r, Vector3::new(SEMI_MAJOR_AXIS, 0.0, 0.0), epsilon = 1e-9);
    }

    #[test]
    fn ned_dcm_maps_down_to_minus_radial() {
        let (lat, lon) = (0.4, -1.1);
        let c = dcm_ecef_to_ned(lat, lon);
        assert_relative_eq!(c * c.transpose(), Matrix3::identity(), epsilon = 1e-15);
        let up_ecef = Vector3::new(lat.cos() * lon.cos(), lat.cos() * lon.sin(), lat.sin());
        assert_relative_eq!(c * up_ecef, Vector3::new(0.0, 0.0, -1.0), epsilon = 1e-15);
        // Earth rate: [0, 0, ω] in ECEF.
        let w = c * Vector3::new(0.0, 0.0, EARTH_RATE);
        assert_relative_eq!(w, earth_rate_ned(lat), epsilon = 1e-18);
    }

    #[test]
    fn euler_quaternion_round_trip() {
        let (r, p, y) = (0.1, 85f64.to_radians(), 10f64.to_radians());
        let q = euler_to_quat(r, p, y);
        assert_relative_eq!(q.norm(), 1.0, epsilon = 1e-15);
        let (r2, p2, y2) = quat_to_euler(&q);
        assert_relative_eq!(r2, r, epsilon = 1e-9);
        assert_relative_eq!(p2, p, epsilon = 1e-12);
        assert_relative_eq!(y2, y, epsilon = 1e-9);
        // Pitch 85° with yaw 10°: the body x axis points 85° up, toward azimuth 10°.
        let x_ned = dcm_body_to_ned(&q) * Vector3::new(1.0, 0.0, 0.0);
        let el = (-x_ned[2]).asin();
        let az = x_ned[1].atan2(x_ned[0]);
        assert_relative_eq!(el, p, epsilon = 1e-12);
        assert_relative_eq!(az, y, epsilon = 1e-12);
    }
}
