//! Simulation helpers for any model: noisy measurements `h(x) + v` from a
//! [`MeasurementModel`], sensor stamps at a rate and an offset, truth propagated through a
//! [`Propagator`] (with a random walk in the tangent space if asked), inputs corrupted by
//! sensor noise. Every draw comes from the caller's seeded generator.
//!
//! ```
//! use fusekit::sim::{measurement_stream, stamps};
//! use fusekit::{MeasurementModel, Scalar};
//! use nalgebra::{SMatrix, SVector};
//! use rand::SeedableRng;
//!
//! struct Range;
//! impl MeasurementModel<2, 1> for Range {
//!     fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
//!         SVector::<S, 1>::new((x[0] * x[0] + x[1] * x[1]).sqrt())
//!     }
//!     fn noise(&self) -> SMatrix<f64, 1, 1> { SMatrix::<f64, 1, 1>::new(0.25) }
//! }
//!
//! let times = stamps(10.0, 0.05, 0.0, 1.0).unwrap(); // 0.05, 0.15, …, 0.95
//! assert_eq!(times.len(), 10);
//! let mut rng = rand::rngs::StdRng::seed_from_u64(7);
//! let truth = |_t: f64| SVector::<f64, 2>::new(3.0, 4.0);
//! let stream = measurement_stream("range", Range, times, truth, &mut rng).unwrap();
//! assert!(stream.values().iter().all(|z| (z[0] - 5.0).abs() < 3.0));
//! ```

use nalgebra::{SMatrix, SVector};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::error::{FilterError, Result};
use crate::manifold::StateSpace;
use crate::model::{MeasurementModel, Propagator};
use crate::run::{InputStream, Stream};

/// A standard normal vector.
pub fn standard_normal<R: Rng + ?Sized, const K: usize>(rng: &mut R) -> SVector<f64, K> {
    SVector::from_fn(|_, _| rng.sample(StandardNormal))
}

/// A draw from `N(0, cov)`: `cov` diagonal with non-negative entries (a zero variance
/// gives zero), or positive definite (drawn through its Cholesky factor).
///
/// Errors: [`FilterError::NotPositiveDefinite`] for a negative variance or a non-diagonal
/// `cov` without a Cholesky factor; [`FilterError::NonFinite`] for a non-finite `cov`.
pub fn gaussian<R: Rng + ?Sized, const K: usize>(
    cov: &SMatrix<f64, K, K>,
    rng: &mut R,
    which: &'static str,
) -> Result<SVector<f64, K>> {
    crate::error::check_finite(which, cov.as_slice())?;
    let n = standard_normal::<R, K>(rng);
    if cov.iter().all(|&v| v == 0.0) {
        return Ok(SVector::zeros());
    }
    // A diagonal covariance (the common case, with zeros allowed) needs no factor.
    let diagonal = (0..K).all(|i| (0..K).all(|j| i == j || cov[(i, j)] == 0.0));
    if diagonal {
        if cov.diagonal().iter().any(|&v| v < 0.0) {
            return Err(FilterError::NotPositiveDefinite { which });
        }
        return Ok(SVector::from_fn(|i, _| cov[(i, i)].sqrt() * n[i]));
    }
    let chol = cov
        .cholesky()
        .ok_or(FilterError::NotPositiveDefinite { which })?;
    Ok(chol.l() * n)
}

/// One measurement `h(x) + v`, `v ~ N(0, R(x, t))`, added plainly: a measurement on a
/// circle (a bearing) is returned unwrapped, which [`MeasurementModel::residual`] handles
/// when the filter reads it.
pub fn sample<H, R, const N: usize, const M: usize>(
    model: &H,
    x: &SVector<f64, N>,
    t: f64,
    rng: &mut R,
) -> Result<SVector<f64, M>>
where
    H: MeasurementModel<N, M> + ?Sized,
    R: Rng + ?Sized,
{
    let v = gaussian(&model.noise_at(x, t), rng, "measurement noise R")?;
    Ok(model.measure(x) + v)
}

/// Sensor stamps at `rate_hz` from `from + offset_s` to `to` (inclusive, within 1 ns):
/// `tₖ = from + offset_s + k / rate_hz`, each computed from `k`, so no rounding accumulates.
///
/// Errors: [`FilterError::InvalidConfig`] for a rate that is not finite and positive, an
/// offset that is negative or not finite, or a span that is not finite.
pub fn stamps(rate_hz: f64, offset_s: f64, from: f64, to: f64) -> Result<Vec<f64>> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(FilterError::InvalidConfig {
            what: format!("sensor rate {rate_hz} Hz must be finite and positive"),
        });
    }
    if !(offset_s.is_finite() && offset_s >= 0.0 && from.is_finite() && to.is_finite()) {
        return Err(FilterError::InvalidConfig {
            what: format!(
                "sensor offset {offset_s} s and span [{from}, {to}] s must be finite, the offset ≥ 0"
            ),
        });
    }
    let count = ((to - from - offset_s) * rate_hz + 1e-9 * rate_hz).floor();
    if count < 0.0 {
        return Ok(Vec::new());
    }
    Ok((0..=count as usize)
        .map(|k| from + offset_s + k as f64 / rate_hz)
        .collect())
}

/// A [`Stream`] named `name` of `model`'s measurements at `times`, sampled from the true
/// state `truth(t)` with [`sample`].
pub fn measurement_stream<H, R, T, const N: usize, const M: usize>(
    name: &str,
    model: H,
    times: Vec<f64>,
    mut truth: T,
    rng: &mut R,
) -> Result<Stream<H, M>>
where
    H: MeasurementModel<N, M>,
    R: Rng + ?Sized,
    T: FnMut(f64) -> SVector<f64, N>,
{
    let values = times
        .iter()
        .map(|&t| sample(&model, &truth(t), t, rng))
        .collect::<Result<Vec<_>>>()?;
    Stream::new(name, model, times, values).map_err(|e| FilterError::InvalidConfig {
        what: e.to_string(),
    })
}

/// The true state on `inputs`' grid: `x₀`, then `xₖ₊₁ = φ(xₖ, uₖ, tₖ, Δtₖ) ⊞ wₖ` with
/// `wₖ ~ N(0, Q_c Δtₖ)` in the tangent space of `space` (a bias random walk, say; `None`
/// for a deterministic truth), projected back onto the manifold.
///
/// The propagator should integrate finer than the filter's own where the truth matters
/// (sub-step it inside [`Propagator::propagate`]); the inputs are the true ones.
pub fn propagate_truth<P, Sp, R, const N: usize, const D: usize, const U: usize>(
    propagator: &P,
    space: &Sp,
    x0: SVector<f64, N>,
    inputs: &InputStream<U>,
    density: Option<&SMatrix<f64, D, D>>,
    rng: &mut R,
) -> Result<Vec<SVector<f64, N>>>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    R: Rng + ?Sized,
{
    let grid = inputs.grid();
    let mut out = Vec::with_capacity(grid.len());
    let mut x = x0;
    out.push(x);
    for (k, u) in inputs.inputs().iter().enumerate() {
        let dt = grid[k + 1] - grid[k];
        x = propagator.propagate(&x, u, grid[k], dt);
        if let Some(qc) = density {
            let w = gaussian(&(qc * dt), rng, "process-noise density")?;
            x = space.plus(&x, &w);
        }
        space.normalize(&mut x);
        crate::error::check_finite("true state", x.as_slice())?;
        out.push(x);
    }
    Ok(out)
}

/// The inputs a sensor reports: each true input plus `N(0, W)` (per-sample variances, as
/// [`crate::ProcessNoise::from_inputs`] takes them).
pub fn noisy_inputs<R: Rng + ?Sized, const U: usize>(
    inputs: &InputStream<U>,
    variance: &SMatrix<f64, U, U>,
    rng: &mut R,
) -> Result<InputStream<U>> {
    let noisy = inputs
        .inputs()
        .iter()
        .map(|u| Ok(u + gaussian(variance, rng, "input noise W")?))
        .collect::<Result<Vec<_>>>()?;
    InputStream::new(inputs.grid().to_vec(), noisy).map_err(|e| FilterError::InvalidConfig {
        what: e.to_string(),
    })
}
