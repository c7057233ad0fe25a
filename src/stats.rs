//! Consistency statistics: NEES, NIS and χ² bounds.

use nalgebra::{SMatrix, SVector};
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// The `p`-quantile of the χ² distribution with `dof` degrees of freedom.
///
/// Returns NaN for `dof = 0` or `p` outside `(0, 1)`.
pub fn chi2_quantile(p: f64, dof: usize) -> f64 {
    match ChiSquared::new(dof as f64) {
        Ok(dist) if p > 0.0 && p < 1.0 => dist.inverse_cdf(p),
        _ => f64::NAN,
    }
}

/// Two-sided `confidence` bounds of the *average* of `runs` independent χ²(`dof`) values
/// (ANEES / ANIS over a Monte Carlo campaign; with `runs = 1`, a single NEES or NIS).
pub fn chi2_mean_bounds(confidence: f64, dof: usize, runs: usize) -> (f64, f64) {
    let tail = 0.5 * (1.0 - confidence);
    let total = dof * runs;
    let n = runs as f64;
    (
        chi2_quantile(tail, total) / n,
        chi2_quantile(1.0 - tail, total) / n,
    )
}

/// Normalised squared error `eᵀ P⁻¹ e`, or `None` when `P` is not positive definite.
pub fn nees<const D: usize>(
    error: &SVector<f64, D>,
    covariance: &SMatrix<f64, D, D>,
) -> Option<f64> {
    let chol = covariance.cholesky()?;
    Some(error.dot(&chol.solve(error)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_quantiles_match_tables() {
        // Standard table values.
        assert!((chi2_quantile(0.95, 16) - 26.296).abs() < 1e-3);
        assert!((chi2_quantile(0.95, 3) - 7.815).abs() < 1e-3);
        assert!((chi2_quantile(0.025, 3) - 0.2158).abs() < 1e-3);
    }

    #[test]
    fn mean_bounds_narrow_with_runs() {
        let (lo1, hi1) = chi2_mean_bounds(0.95, 3, 1);
        let (lo, hi) = chi2_mean_bounds(0.95, 3, 50);
        assert!(lo1 < lo && lo < 3.0 && 3.0 < hi && hi < hi1);
    }
}
