//! A rigid body spinning at a constant rate, the smallest model with a quaternion in its
//! state: what the manifold engines are checked on away from the INS.

use fusekit::manifold::{quat_exp, quat_mul};
use fusekit::{DiscreteProcessModel, Scalar};
use nalgebra::{SVector, Vector3, Vector4};

/// x = [q (body→reference), ω (body axes)], `q⁺ = q ⊗ exp(ω ΔT)`, ω constant. The input,
/// of any size `U`, is ignored: a module that feeds the filter bad inputs needs one, a
/// module that only flies it needs none.
pub struct Spin;

impl<const U: usize> DiscreteProcessModel<7, U> for Spin {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 7>,
        _u: &SVector<S, U>,
        _t: f64,
        dt: f64,
    ) -> SVector<S, 7> {
        let q = Vector4::new(x[0], x[1], x[2], x[3]);
        let w = Vector3::new(x[4], x[5], x[6]) * S::from_f64(dt);
        let q = quat_mul(&q, &quat_exp(&w));
        SVector::<S, 7>::from_column_slice(&[q[0], q[1], q[2], q[3], x[4], x[5], x[6]])
    }
}
