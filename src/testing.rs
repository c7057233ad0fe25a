//! A public conformance suite for user models: autodiff against finite differences,
//! `⊞`/`⊟` laws, finite outputs.
//!
//! ```
//! use fusekit::testing::{check_process_model, Tolerance};
//! use fusekit::{ProcessModel, Scalar};
//! use nalgebra::SVector;
//!
//! struct Decay;
//! impl ProcessModel<1, 1> for Decay {
//!     fn derivative<S: Scalar>(&self, x: &SVector<S, 1>, u: &SVector<S, 1>, _t: f64) -> SVector<S, 1> {
//!         SVector::<S, 1>::new(-x[0].exp() + u[0])
//!     }
//! }
//! let samples = [(SVector::<f64, 1>::new(0.3), SVector::<f64, 1>::new(1.0), 0.0)];
//! let report = check_process_model(&Decay, &samples, Tolerance::default()).unwrap();
//! assert!(report.worst_state_jacobian_error < 1e-6);
//! ```

use nalgebra::{SMatrix, SVector};

use crate::autodiff::{finite_difference, input_jacobian, jacobian, state_jacobian};
use crate::dual::Dual;
use crate::manifold::StateSpace;
use crate::model::{MeasurementModel, ProcessModel};
use crate::scalar::lift;

/// Tolerances of the checks: an element passes when `|a − b| ≤ abs + rel·max(|a|, |b|)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Absolute tolerance.
    pub abs: f64,
    /// Relative tolerance.
    pub rel: f64,
}

impl Default for Tolerance {
    /// Loose enough for central differences (`~ε^{2/3}` relative), tight enough to catch a
    /// wrong derivative.
    fn default() -> Self {
        Self {
            abs: 1e-6,
            rel: 1e-5,
        }
    }
}

/// Why a model failed a conformance check.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConformanceError {
    /// An output was NaN or infinite at a sample.
    #[error("sample {sample}: non-finite {what} at index {index}")]
    NonFinite {
        /// The sample's index.
        sample: usize,
        /// Which output.
        what: &'static str,
        /// The element.
        index: usize,
    },
    /// Autodiff and finite differences disagree.
    #[error("sample {sample}: {what}[{row}, {col}] autodiff {autodiff} vs finite difference {finite_difference}")]
    JacobianMismatch {
        /// The sample's index.
        sample: usize,
        /// Which Jacobian.
        what: &'static str,
        /// Row of the element.
        row: usize,
        /// Column of the element.
        col: usize,
        /// Autodiff value.
        autodiff: f64,
        /// Finite-difference value.
        finite_difference: f64,
    },
    /// Autodiff's value disagrees with the f64 evaluation.
    #[error("sample {sample}: {what} value from duals {dual} differs from f64 {plain} at {index}")]
    ValueMismatch {
        /// The sample's index.
        sample: usize,
        /// Which output.
        what: &'static str,
        /// The element.
        index: usize,
        /// Value part of the dual evaluation.
        dual: f64,
        /// The f64 evaluation.
        plain: f64,
    },
    /// A `⊞`/`⊟` law fails.
    #[error("sample {sample}: {law} violated by {error:e}")]
    ManifoldLaw {
        /// The sample's index.
        sample: usize,
        /// Which law.
        law: &'static str,
        /// The size of the violation.
        error: f64,
    },
}

/// What a passing check measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Report {
    /// Samples checked.
    pub samples: usize,
    /// Largest `|autodiff − finite difference|` over ∂f/∂x (or ∂h/∂x).
    pub worst_state_jacobian_error: f64,
    /// Largest `|autodiff − finite difference|` over ∂f/∂u (process models).
    pub worst_input_jacobian_error: f64,
    /// Largest violation of a `⊞`/`⊟` law (state spaces).
    pub worst_law_error: f64,
}

fn first_non_finite<'a>(v: impl IntoIterator<Item = &'a f64>) -> Option<usize> {
    v.into_iter().position(|x| !x.is_finite())
}

/// Compares two Jacobians; returns the worst absolute difference.
fn compare<const R: usize, const C: usize>(
    sample: usize,
    what: &'static str,
    ad: &SMatrix<f64, R, C>,
    fd: &SMatrix<f64, R, C>,
    tol: Tolerance,
) -> Result<f64, ConformanceError> {
    let mut worst = 0.0_f64;
    for row in 0..R {
        for col in 0..C {
            let (a, b) = (ad[(row, col)], fd[(row, col)]);
            if !a.is_finite() {
                return Err(ConformanceError::NonFinite {
                    sample,
                    what,
                    index: row * C + col,
                });
            }
            let err = (a - b).abs();
            if err.is_nan() || err > tol.abs + tol.rel * a.abs().max(b.abs()) {
                return Err(ConformanceError::JacobianMismatch {
                    sample,
                    what,
                    row,
                    col,
                    autodiff: a,
                    finite_difference: b,
                });
            }
            worst = worst.max(err);
        }
    }
    Ok(worst)
}

/// Checks a process model at `samples` of `(x, u, t)`: finite outputs, dual values equal
/// to f64 values, and ∂f/∂x, ∂f/∂u from autodiff against central differences.
pub fn check_process_model<M, const N: usize, const U: usize>(
    model: &M,
    samples: &[(SVector<f64, N>, SVector<f64, U>, f64)],
    tol: Tolerance,
) -> Result<Report, ConformanceError>
where
    M: ProcessModel<N, U> + ?Sized,
{
    let mut report = Report::default();
    for (i, (x, u, t)) in samples.iter().enumerate() {
        let f = model.derivative(x, u, *t);
        if let Some(index) = first_non_finite(f.iter()) {
            return Err(ConformanceError::NonFinite {
                sample: i,
                what: "f(x, u, t)",
                index,
            });
        }
        let (fd_value, _) = jacobian(x, |xd| model.derivative(xd, &lift(u), *t));
        for index in 0..N {
            if (fd_value[index] - f[index]).abs() > 1e-12 * (1.0 + f[index].abs()) {
                return Err(ConformanceError::ValueMismatch {
                    sample: i,
                    what: "f(x, u, t)",
                    index,
                    dual: fd_value[index],
                    plain: f[index],
                });
            }
        }
        let fx = state_jacobian(model, x, u, *t);
        let fx_fd = finite_difference(x, |xp| model.derivative(xp, u, *t));
        report.worst_state_jacobian_error = report
            .worst_state_jacobian_error
            .max(compare(i, "df/dx", &fx, &fx_fd, tol)?);
        let fu = input_jacobian(model, x, u, *t);
        let fu_fd = finite_difference(u, |up| model.derivative(x, up, *t));
        report.worst_input_jacobian_error = report
            .worst_input_jacobian_error
            .max(compare(i, "df/du", &fu, &fu_fd, tol)?);
        report.samples += 1;
    }
    Ok(report)
}

/// Checks a measurement model at sample states: finite outputs and `R`, dual values equal
/// to f64 values, and ∂h/∂x from autodiff against central differences.
pub fn check_measurement_model<H, const N: usize, const M: usize>(
    model: &H,
    samples: &[SVector<f64, N>],
    tol: Tolerance,
) -> Result<Report, ConformanceError>
where
    H: MeasurementModel<N, M> + ?Sized,
{
    let mut report = Report::default();
    if let Some(index) = first_non_finite(model.noise().iter()) {
        return Err(ConformanceError::NonFinite {
            sample: 0,
            what: "R",
            index,
        });
    }
    for (i, x) in samples.iter().enumerate() {
        let z = model.measure(x);
        if let Some(index) = first_non_finite(z.iter()) {
            return Err(ConformanceError::NonFinite {
                sample: i,
                what: "h(x)",
                index,
            });
        }
        // Engines evaluate h with duals: its value must be what the f64 path gives.
        let (dual_value, hx) = jacobian(x, |xd| model.measure(xd));
        for index in 0..M {
            if (dual_value[index] - z[index]).abs() > 1e-12 * (1.0 + z[index].abs()) {
                return Err(ConformanceError::ValueMismatch {
                    sample: i,
                    what: "h(x)",
                    index,
                    dual: dual_value[index],
                    plain: z[index],
                });
            }
        }
        let hx_fd = finite_difference(x, |xp| model.measure(xp));
        report.worst_state_jacobian_error = report
            .worst_state_jacobian_error
            .max(compare(i, "dh/dx", &hx, &hx_fd, tol)?);
        report.samples += 1;
    }
    Ok(report)
}

/// Checks the `⊞`/`⊟` laws of a state space at `(x, δ)` samples (`x` on the manifold, `δ`
/// small enough to stay in the chart): `x ⊞ 0 = x`, `(x ⊞ δ) ⊟ x = δ`,
/// `x ⊞ ((x ⊞ δ) ⊟ x) = x ⊞ δ`, and `∂[(x ⊞ δ) ⊟ x]/∂δ = I` at `δ = 0` by autodiff. A law
/// holds when its largest violation is at most `tol.abs + tol.rel · m`, `m` the largest
/// magnitude among the vectors compared (a height of 1e3 m carries round-off of 1e-13).
pub fn check_state_space<Sp, const N: usize, const D: usize>(
    space: &Sp,
    samples: &[(SVector<f64, N>, SVector<f64, D>)],
    tol: Tolerance,
) -> Result<Report, ConformanceError>
where
    Sp: StateSpace<N, D> + ?Sized,
{
    let mut report = Report::default();
    for (i, (x, delta)) in samples.iter().enumerate() {
        let mut law = |law, error: f64, magnitude: f64| {
            if error <= tol.abs + tol.rel * magnitude {
                report.worst_law_error = report.worst_law_error.max(error);
                Ok(())
            } else {
                Err(ConformanceError::ManifoldLaw {
                    sample: i,
                    law,
                    error,
                })
            }
        };
        let zero = space.plus(x, &SVector::<f64, D>::zeros());
        law("x ⊞ 0 = x", (zero - x).amax(), x.amax())?;
        let y = space.plus(x, delta);
        if let Some(index) = first_non_finite(y.iter()) {
            return Err(ConformanceError::NonFinite {
                sample: i,
                what: "x ⊞ δ",
                index,
            });
        }
        let back = space.minus(&y, x);
        law("(x ⊞ δ) ⊟ x = δ", (back - delta).amax(), delta.amax())?;
        law(
            "x ⊞ (y ⊟ x) = y",
            (space.plus(x, &back) - y).amax(),
            y.amax(),
        )?;
        let (_, j) = jacobian(&SVector::<f64, D>::zeros(), |d| {
            let xd = lift::<Dual<D>, N>(x);
            space.minus(&space.plus(&xd, d), &xd)
        });
        law(
            "∂[(x ⊞ δ) ⊟ x]/∂δ = I",
            (j - SMatrix::<f64, D, D>::identity()).amax(),
            1.0,
        )?;
        report.samples += 1;
    }
    Ok(report)
}
