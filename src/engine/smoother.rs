//! Fixed-interval smoothing: RTS for the Kalman engines, the unscented RTS for the UKF.
//!
//! Both are the same backward recursion once the filter has recorded, for every predict
//! step from `(x_f, P_f)` at `t₀` to `(x_p, P_p)` at `t₁`, the cross-covariance
//! `C = cov(x_f, x_p)` — `P_f Φᵀ` for the Kalman engines, `Σ wᵢ (χᵢ ⊟ x_f)(χᵢ⁺ ⊟ x_p)ᵀ` for the
//! UKF:
//!
//! `G = C P_p⁻¹`, `x_s(t₀) = x_f ⊞ G (x_s(t₁) ⊟ x_p)`, `P_s(t₀) = P_f + G (P_s(t₁) − P_p) Gᵀ`.
//!
//! In a manifold chart the differences and corrections use `⊟`/`⊞`; covariances are
//! carried in the chart at each point to first order (the tangent-space change between
//! `x_p` and `x_s` is not applied).

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{FilterError, Result};
use crate::manifold::StateSpace;

/// What a filter records about one predict step for the smoother.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictRecord<const N: usize, const K: usize> {
    /// Start of the step (s).
    pub t0: f64,
    /// Filtered state at `t0` (after any updates there).
    pub x_filtered: SVector<f64, N>,
    /// Its covariance (engine chart).
    pub p_filtered: SMatrix<f64, K, K>,
    /// `cov(x(t0), x(t1))` before the measurement at `t1`.
    pub cross: SMatrix<f64, K, K>,
    /// End of the step (s).
    pub t1: f64,
    /// Predicted state at `t1`.
    pub x_predicted: SVector<f64, N>,
    /// Its covariance.
    pub p_predicted: SMatrix<f64, K, K>,
}

/// One smoothed estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SmoothedEstimate<const N: usize, const D: usize> {
    /// Time (s).
    pub t: f64,
    /// Smoothed state.
    pub x: SVector<f64, N>,
    /// Its covariance in the model's tangent space.
    pub p: SMatrix<f64, D, D>,
}

/// Engines that can smooth the run they recorded.
pub trait Smoother<const N: usize, const D: usize> {
    /// Starts (or stops) recording what the smoother needs; starting clears the record.
    fn record_history(&mut self, on: bool);

    /// The fixed-interval smoothed estimates at the start of every recorded predict step
    /// and at the current time, oldest first.
    ///
    /// The estimates are projected onto the manifold as the filter's are (unless its
    /// normalisation is `Never`). A filter that predicts to measurement stamps between its
    /// input samples also reports those split points; [`crate::run::smooth`] returns the
    /// estimates on a run's own grid.
    ///
    /// Errors: [`FilterError::NotPositiveDefinite`] when a predicted covariance cannot be
    /// factored, [`FilterError::IllConditioned`] when it can but is numerically singular
    /// (an ambient `P₀` singular along a quaternion's norm, say: its gains would be
    /// garbage); [`FilterError::InvalidConfig`] when nothing was recorded.
    fn smooth(&self) -> Result<Vec<SmoothedEstimate<N, D>>>;

    /// Drops the recorded predict steps that end at or before `t`, so that
    /// [`Smoother::smooth`] covers the rest only, from the start of the step that holds `t`
    /// (a fixed-lag smoother's window, [`super::FixedLag`]). The estimates it then returns
    /// are the fixed-interval ones at those times: the backward recursion at a step uses
    /// only the steps after it.
    fn forget_before(&mut self, t: f64);
}

/// [`Smoother::forget_before`] on a recorded history.
pub(crate) fn forget_before<const N: usize, const K: usize>(
    history: &mut Option<Vec<PredictRecord<N, K>>>,
    t: f64,
) {
    if let Some(h) = history {
        let k = h.partition_point(|r| r.t1 <= t);
        h.drain(..k);
    }
}

/// The backward recursion in chart `C`; `last` is the filter's final `(t, x, P)`.
/// Returns `(t, x_s, P_s)` oldest first, in the chart's coordinates.
#[allow(clippy::type_complexity)]
pub(crate) fn rts<C, const N: usize, const K: usize>(
    chart: &C,
    history: &[PredictRecord<N, K>],
    last: (f64, SVector<f64, N>, SMatrix<f64, K, K>),
) -> Result<Vec<(f64, SVector<f64, N>, SMatrix<f64, K, K>)>>
where
    C: StateSpace<N, K>,
{
    if history.is_empty() {
        return Err(FilterError::InvalidConfig {
            what: "smoothing needs a recorded run: call record_history(true) before filtering"
                .into(),
        });
    }
    let mut out = Vec::with_capacity(history.len() + 1);
    out.push(last);
    for rec in history.iter().rev() {
        let (_, xs_next, ps_next) = out.last().expect("seeded with the final estimate");
        let pp = (rec.p_predicted + rec.p_predicted.transpose()) * 0.5;
        let chol = pp.cholesky().ok_or(FilterError::NotPositiveDefinite {
            which: "predicted covariance (smoother)",
        })?;
        check_conditioning(&pp, chol.l_dirty(), rec.t1)?;
        let gain: SMatrix<f64, K, K> = chol.solve(&rec.cross.transpose()).transpose();
        let dx = gain * chart.minus(xs_next, &rec.x_predicted);
        let x = chart.plus(&rec.x_filtered, &dx);
        let p = rec.p_filtered + gain * (ps_next - rec.p_predicted) * gain.transpose();
        out.push((rec.t0, x, (p + p.transpose()) * 0.5));
    }
    out.reverse();
    Ok(out)
}

/// The smallest ratio [`check_conditioning`] accepts: a predicted covariance one of whose
/// variables is fixed by the others to within `1e-10` of its variance (a correlation of
/// `1 − 5e-11`) has a condition number beyond ~`1e10` in its own units, where the gain's
/// `P_p⁻¹` turns the covariance's round-off (`~1e-16` relative) into `~1e-6` relative
/// errors, and along a direction round-off alone keeps alive into arbitrary ones.
pub(crate) const MIN_CONDITIONAL_VARIANCE_RATIO: f64 = 1e-10;

/// Refuses a predicted covariance that is numerically singular in the scale-free sense:
/// with `P = L Lᵀ`, `L_ii² / P_ii` is the fraction of variable `i`'s variance left given
/// the variables before it (`1 − R²` of their regression), so its minimum is the
/// correlation matrix's smallest pivot — independent of the variables' units (metres
/// beside radians), unlike the condition number of `P` itself.
pub(crate) fn check_conditioning<const K: usize>(
    p: &SMatrix<f64, K, K>,
    l: &SMatrix<f64, K, K>,
    t: f64,
) -> Result<()> {
    let ratio = (0..K)
        .map(|i| l[(i, i)] * l[(i, i)] / p[(i, i)])
        .fold(f64::INFINITY, f64::min);
    if ratio < MIN_CONDITIONAL_VARIANCE_RATIO || ratio.is_nan() {
        return Err(FilterError::IllConditioned {
            which: "predicted covariance (smoother)",
            t,
            ratio,
            threshold: MIN_CONDITIONAL_VARIANCE_RATIO,
        });
    }
    Ok(())
}
