//! Constant-velocity models on which the engines are the Kalman filter (linear dynamics,
//! linear measurements), shared by the modules that compare engines with a textbook filter,
//! feed them bad input or exercise the runner and the smoothers.
//!
//! The process models are serialisable, as a checkpointed filter's model must be. The
//! measurement noise is a parameter: each module picks its own (a full 2×2 `R` to
//! exercise the correlated case, a σ matched to the data it simulates), and that choice is
//! part of what its test computes.

use fusekit::{DiscreteProcessModel, MeasurementModel, ProcessModel, Scalar};
use nalgebra::{Matrix1, Matrix2, SVector, Vector1, Vector2, Vector4};

/// A target in the plane, x = [pₓ, p_y, vₓ, v_y], driven by an acceleration input
/// u = [aₓ, a_y] held over the step: the exact zero-order-hold discretisation,
/// `x⁺ = F x + B u` with `F = [I ΔT·I; 0 I]`, `B = [ΔT²/2·I; ΔT·I]`.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct CvPlane;

impl DiscreteProcessModel<4, 2> for CvPlane {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 4>,
        u: &SVector<S, 2>,
        _t: f64,
        dt: f64,
    ) -> SVector<S, 4> {
        let h = 0.5 * dt * dt;
        Vector4::new(
            x[0] + x[2] * dt + u[0] * h,
            x[1] + x[3] * dt + u[1] * h,
            x[2] + u[0] * dt,
            x[3] + u[1] * dt,
        )
    }
}

/// [`CvPlane`]'s position, `z = [pₓ, p_y] + w`, `w ~ N(0, r)`.
pub struct PlanePosition {
    pub r: Matrix2<f64>,
}

impl MeasurementModel<4, 2> for PlanePosition {
    fn measure<S: Scalar>(&self, x: &SVector<S, 4>) -> SVector<S, 2> {
        Vector2::new(x[0], x[1])
    }
    fn noise(&self) -> Matrix2<f64> {
        self.r
    }
}

/// A body on a line, x = [p, v], driven by an acceleration input u = [a]: the continuous
/// `ẋ = [v, a]`, discretised by the filter's integrator.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct CvLine;

impl ProcessModel<2, 1> for CvLine {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        Vector2::new(x[1], u[0])
    }
}

/// The position of a body on a line, x = [p, v]: `z = p + w`, `w ~ N(0, variance)`.
pub struct LinePosition {
    pub variance: f64,
}

impl MeasurementModel<2, 1> for LinePosition {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        Vector1::new(x[0])
    }
    fn noise(&self) -> Matrix1<f64> {
        Matrix1::new(self.variance)
    }
}
