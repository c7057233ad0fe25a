//! The paper's 16-state quaternion INS (eqs. 1–16, with errata 1 and 2 fixed) and its GPS
//! measurement model (eq. 31).
//!
//! State `x = [v_N, v_E, v_D, φ, λ, h, q0, q1, q2, q3, b_gx, b_gy, b_gz, b_ax, b_ay, b_az]`
//! (m/s, rad, rad, m, body→NED Hamilton quaternion scalar first, rad/s, m/s²);
//! input `u = [p̃, q̃, r̃, f̃x, f̃y, f̃z]`: gyro rates ω_ib (rad/s) and specific force
//! (m/s²) in body axes (x toward the nose, y right, z down).
//!
//! The model is generic over the scalar: its Jacobians F = ∂f/∂x and C = ∂f/∂u come from
//! autodiff. Its state space is [`InsSpace`]: Euclidean but for the quaternion, whose
//! tangent is a body-frame rotation vector (15 tangent coordinates).

use fusekit::manifold::{cross, quat_mul_pure, rotate, rotate_transposed, QuaternionBlock};
use fusekit::{MeasurementModel, ProcessModel, Scalar};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use crate::earth::{radii, Latitude};

/// Ambient state size.
pub const NX: usize = 16;
/// Tangent (error-state) size.
pub const NE: usize = 15;
/// Input size (gyro + accelerometer).
pub const NU: usize = 6;
/// GPS measurement size.
pub const NZ: usize = 3;

/// Index of `v_N` (velocity block `0..3`).
pub const VEL: usize = 0;
/// Index of `φ` (position block `3..6`: φ, λ, h).
pub const POS: usize = 3;
/// Index of `q0` (quaternion block `6..10`).
pub const QUAT: usize = 6;
/// Index of `b_gx` (gyro bias block `10..13`).
pub const GYRO_BIAS: usize = 10;
/// Index of `b_ax` (accelerometer bias block `13..16`).
pub const ACCEL_BIAS: usize = 13;

/// The INS state space: Euclidean with a unit quaternion at index 6.
pub type InsSpace = QuaternionBlock<QUAT, NX, NE>;

/// The 16-state strapdown INS mechanization in NED (the paper's process model).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Ins;

impl Ins {
    /// The body→NED rotation of state `x`, from its quaternion scaled to unit norm (so that
    /// a quaternion slightly off the unit sphere does not scale the specific force, and the
    /// norm direction stays decoupled from velocity in F).
    #[inline(always)]
    pub fn dcm<S: Scalar>(x: &SVector<S, NX>) -> Matrix3<S> {
        let q = quaternion(x);
        let inv_norm2 = S::one() / q.dot(&q);
        let c = fusekit::manifold::quat_to_dcm(&q);
        // Written out: nalgebra's `map` (and `from_fn`) stay out of line in the autodiff pass.
        let s = inv_norm2;
        Matrix3::new(
            c[(0, 0)] * s,
            c[(0, 1)] * s,
            c[(0, 2)] * s,
            c[(1, 0)] * s,
            c[(1, 1)] * s,
            c[(1, 2)] * s,
            c[(2, 0)] * s,
            c[(2, 1)] * s,
            c[(2, 2)] * s,
        )
    }
}

/// The quaternion block of a state.
#[inline(always)]
pub fn quaternion<S: Scalar>(x: &SVector<S, NX>) -> Vector4<S> {
    Vector4::new(x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3])
}

/// The largest rotation in one step the attitude integration is trusted with (rad): RK4 on
/// the quaternion kinematics errs by ≈ θ⁵/2880 a step, 3.5e-4 at 1 rad, and beyond a few
/// radians a step no longer tells a turn from its alias. (A 2000 °/s full scale at 100 Hz
/// is 0.35 rad a step.)
pub const MAX_ROTATION_PER_STEP: f64 = 1.0;

/// The largest specific force accepted (m/s², ≈ 10 000 g): beyond what any vehicle's IMU
/// measures, so a larger input is a corrupt sample, not a manoeuvre.
pub const MAX_SPECIFIC_FORCE: f64 = 1.0e5;

impl ProcessModel<NX, NU> for Ins {
    /// Refuses an input the integration cannot resolve: a rotation of more than
    /// [`MAX_ROTATION_PER_STEP`] in the step, or a specific force above
    /// [`MAX_SPECIFIC_FORCE`].
    fn check_input(&self, u: &SVector<f64, NU>, dt: f64) -> Result<(), String> {
        let rate = Vector3::new(u[0], u[1], u[2]).norm();
        if rate * dt > MAX_ROTATION_PER_STEP {
            return Err(format!(
                "|ω| = {rate:e} rad/s turns {:e} rad in one step of {dt} s, more than the attitude integration resolves ({MAX_ROTATION_PER_STEP} rad)",
                rate * dt
            ));
        }
        let force = Vector3::new(u[3], u[4], u[5]).norm();
        if force > MAX_SPECIFIC_FORCE {
            return Err(format!(
                "|f| = {force:e} m/s² exceeds the {MAX_SPECIFIC_FORCE:e} m/s² any vehicle's IMU measures"
            ));
        }
        Ok(())
    }

    // Inlined into the engines' SIMD-dispatched passes (see `ProcessModel`'s docs).
    #[inline(always)]
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, NX>,
        u: &SVector<S, NU>,
        _t: f64,
    ) -> SVector<S, NX> {
        let v = Vector3::new(x[VEL], x[VEL + 1], x[VEL + 2]);
        let (lat, h) = (x[POS], x[POS + 2]);
        let w_ib = Vector3::new(
            u[0] - x[GYRO_BIAS],
            u[1] - x[GYRO_BIAS + 1],
            u[2] - x[GYRO_BIAS + 2],
        );
        let f_b = Vector3::new(
            u[3] - x[ACCEL_BIAS],
            u[4] - x[ACCEL_BIAS + 1],
            u[5] - x[ACCEL_BIAS + 2],
        );

        let c_bn = Ins::dcm(x);
        let geo = Latitude::new(lat);
        let w_ie = geo.earth_rate();
        let w_en = geo.transport_rate(h, &v);

        // Erratum 1: gravity added, rotation term −(2ω_ie + ω_en) × v.
        let mut v_dot = rotate(&c_bn, &f_b) - cross(&(w_ie + w_ie + w_en), &v);
        v_dot[2] += geo.gravity(h);

        // φ̇ = v_N/(R_M+h) = −ω_en,E;  λ̇ = v_E/((R_N+h) cos φ) = ω_en,N / cos φ.
        let lat_dot = -w_en[1];
        let lon_dot = w_en[0] / geo.cos;
        let h_dot = -v[2];

        // q̇ = ½ q ⊗ [0, ω_nb], ω_nb = ω_ib − C_n2b (ω_ie + ω_en)  (eqs. 12–13)
        let w_nb = w_ib - rotate_transposed(&c_bn, &(w_ie + w_en));
        let q_dot = quat_mul_pure(&quaternion(x), &w_nb);

        let mut dx = SVector::<S, NX>::zeros();
        dx[VEL] = v_dot[0];
        dx[VEL + 1] = v_dot[1];
        dx[VEL + 2] = v_dot[2];
        dx[POS] = lat_dot;
        dx[POS + 1] = lon_dot;
        dx[POS + 2] = h_dot;
        for k in 0..4 {
            // Halved here, not by `map` (which stays out of line in the autodiff pass).
            dx[QUAT + k] = q_dot[k] * 0.5;
        }
        // Biases are random constants (eqs. 15–16): their rows stay zero.
        dx
    }
}

/// GPS position fix `z = [φ, λ, h]` (rad, rad, m) with independent noise (eqs. 28, 31).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gps {
    /// 1σ noise of `[φ, λ, h]` in rad, rad, m.
    pub sigma: [f64; 3],
}

impl Gps {
    /// A GPS with noise given in degrees (lat, lon) and metres (height), as Table 2 does.
    pub fn from_degrees(sigma_lat_deg: f64, sigma_lon_deg: f64, sigma_h_m: f64) -> Self {
        Self {
            sigma: [
                sigma_lat_deg.to_radians(),
                sigma_lon_deg.to_radians(),
                sigma_h_m,
            ],
        }
    }
}

impl MeasurementModel<NX, NZ> for Gps {
    fn measure<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, NZ> {
        SVector::<S, NZ>::new(x[POS], x[POS + 1], x[POS + 2])
    }

    fn noise(&self) -> SMatrix<f64, NZ, NZ> {
        SMatrix::from_diagonal(&Vector3::from(self.sigma).map(|s| s * s))
    }

    /// Longitude residual wrapped to (−π, π].
    fn residual(&self, z: &SVector<f64, NZ>, predicted: &SVector<f64, NZ>) -> SVector<f64, NZ> {
        let mut r = z - predicted;
        r[1] = wrap_pi(r[1]);
        r
    }
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

/// Position error in metres (north, east, down) of `(φ, λ, h)` relative to a reference
/// `(φ₀, λ₀, h₀)`, to first order.
pub fn position_error_ned(est: &Vector3<f64>, reference: &Vector3<f64>) -> Vector3<f64> {
    let (rn, rm) = radii(reference[0]);
    let h = reference[2];
    Vector3::new(
        (est[0] - reference[0]) * (rm + h),
        wrap_pi(est[1] - reference[1]) * (rn + h) * reference[0].cos(),
        -(est[2] - reference[2]),
    )
}
