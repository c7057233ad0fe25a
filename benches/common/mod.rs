//! A 16-state test model shared by the benches: strapdown kinematics with a latitude- and
//! height-dependent gravity, Coriolis, quadratic drag and first-order Markov sensor biases.
//! Written once over [`Scalar`]; not the project's INS model, but as heavy in the same
//! operations (trig, sqrt, powi, quaternion products, 3×3 rotations).

// Each bench file uses part of this module.
#![allow(dead_code)]

use std::time::Duration;

use criterion::Criterion;
use fusekit::manifold::{quat_mul, quat_to_dcm};
use fusekit::{MeasurementModel, ProcessModel, Scalar};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};

/// Criterion settings that keep a full `cargo bench` of both files to a couple of minutes.
pub fn criterion() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_millis(800))
        .measurement_time(Duration::from_secs(2))
        .sample_size(40)
}

/// x = [p (NED, m), v (NED, m/s), q (body→NED, scalar first), b_g (rad/s), b_a (m/s²)],
/// u = [gyro (rad/s), accelerometer (m/s²)].
#[derive(Debug, Clone)]
pub struct Kinematic16 {
    /// Latitude of the origin (rad).
    pub lat0: f64,
    /// Drag coefficient (1/m).
    pub drag: f64,
    /// Bias correlation times (s).
    pub tau_gyro: f64,
    /// Bias correlation times (s).
    pub tau_accel: f64,
}

impl Default for Kinematic16 {
    fn default() -> Self {
        Self {
            lat0: 0.6,
            drag: 1e-3,
            tau_gyro: 300.0,
            tau_accel: 600.0,
        }
    }
}

const RE: f64 = 6_378_137.0;
const OMEGA_E: f64 = 7.292_115e-5;

impl ProcessModel<16, 6> for Kinematic16 {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 16>,
        u: &SVector<S, 6>,
        _t: f64,
    ) -> SVector<S, 16> {
        let v = Vector3::new(x[3], x[4], x[5]);
        let q = Vector4::new(x[6], x[7], x[8], x[9]);
        let bg = Vector3::new(x[10], x[11], x[12]);
        let ba = Vector3::new(x[13], x[14], x[15]);
        let gyro = Vector3::new(u[0], u[1], u[2]);
        let accel = Vector3::new(u[3], u[4], u[5]);

        // Gravity from latitude and height (Somigliana-like), Earth rate in NED.
        let lat = x[0] / RE + self.lat0;
        let h = -x[2];
        let (slat, clat) = lat.sin_cos();
        let s2 = (lat * 2.0).sin();
        let g = (slat * slat * 0.005_302_4 - s2 * s2 * 5.8e-6 + 1.0)
            * (h / RE + 1.0).powi(-2)
            * 9.780_327;
        let omega = Vector3::new(clat * OMEGA_E, S::zero(), -slat * OMEGA_E);

        let c: Matrix3<S> = quat_to_dcm(&q);
        let speed = (v.dot(&v) + 1e-9).sqrt();
        let vdot = c * (accel - ba) + Vector3::new(S::zero(), S::zero(), g)
            - omega.cross(&v) * S::from_f64(2.0)
            - v * (speed * self.drag);
        let w = gyro - bg;
        let qdot = quat_mul(&q, &Vector4::new(S::zero(), w[0], w[1], w[2])) * S::from_f64(0.5);

        let mut out = SVector::<S, 16>::zeros();
        for k in 0..3 {
            out[k] = v[k];
            out[3 + k] = vdot[k];
            out[10 + k] = -bg[k] / self.tau_gyro;
            out[13 + k] = -ba[k] / self.tau_accel;
        }
        for k in 0..4 {
            out[6 + k] = qdot[k];
        }
        out
    }
}

/// GNSS antenna position with a lever arm: z = p + C(q) l (3-dim).
#[derive(Debug, Clone)]
pub struct Antenna {
    /// Lever arm in body axes (m).
    pub lever: Vector3<f64>,
    /// Standard deviation per axis (m).
    pub sigma: f64,
}

impl MeasurementModel<16, 3> for Antenna {
    fn measure<S: Scalar>(&self, x: &SVector<S, 16>) -> SVector<S, 3> {
        let c: Matrix3<S> = quat_to_dcm(&Vector4::new(x[6], x[7], x[8], x[9]));
        Vector3::new(x[0], x[1], x[2]) + c * self.lever.map(S::from_f64)
    }
    fn noise(&self) -> Matrix3<f64> {
        Matrix3::identity() * self.sigma.powi(2)
    }
}

/// A flying state: moving, rotated, with non-zero biases.
pub fn state() -> SVector<f64, 16> {
    let q = Vector4::new(0.9, 0.1, -0.2, 0.3).normalize();
    SVector::<f64, 16>::from_column_slice(&[
        120.0, -40.0, -350.0, 80.0, 5.0, -12.0, q[0], q[1], q[2], q[3], 1e-3, -2e-3, 5e-4, 0.02,
        -0.01, 0.03,
    ])
}

/// An IMU sample.
pub fn input() -> SVector<f64, 6> {
    SVector::<f64, 6>::from_column_slice(&[0.01, -0.03, 0.2, 1.5, -0.4, -11.0])
}

/// Input noise variances per sample.
pub fn input_variance() -> SMatrix<f64, 6, 6> {
    SMatrix::<f64, 6, 6>::from_diagonal(&SVector::from_column_slice(&[
        1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3,
    ]))
}

/// Initial standard deviations of the 15 tangent elements (δp, δv, δθ, δb_g, δb_a).
pub fn tangent_sigma() -> SVector<f64, 15> {
    SVector::<f64, 15>::from_column_slice(&[
        3.0, 3.0, 5.0, 0.3, 0.3, 0.5, 0.02, 0.02, 0.05, 1e-3, 1e-3, 1e-3, 0.05, 0.05, 0.05,
    ])
}
