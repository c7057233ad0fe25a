//! The fixed-lag smoother: any engine with a [`Smoother`], keeping only the last stretch of
//! its record, so that the estimate at `t − lag` given every measurement up to `t` is
//! available while the filter runs, in memory bounded by the lag — the real-time smoother
//! of an on-board or ground-station user (Särkkä, *Bayesian Filtering and Smoothing*,
//! 2013, §8.6).
//!
//! The backward recursion at a step uses only the steps after it, so smoothing the window
//! `[t − lag, t]` from the filter's current estimate gives exactly the fixed-interval
//! smoother's estimates of a run that ended at `t`.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::smoother::{SmoothedEstimate, Smoother};
use super::{Filter, Gate, Innovation};
use crate::error::{FilterError, Result};
use crate::model::MeasurementModel;

/// An engine smoothed with a fixed lag. It is a [`Filter`] (predict and update forward to
/// the engine); [`FixedLag::lagged`] is the smoothed estimate one lag back.
///
/// The record covers between one and two lags (it is trimmed to one whenever it reaches
/// two; a step longer than the lag adds that step), so its memory is bounded by the steps
/// in two lags, not by the run's length; each [`FixedLag::lagged`] costs one backward pass
/// over it.
///
/// ```
/// use fusekit::engine::FixedLag;
/// use fusekit::{Continuous, Euclidean, Filter, FilterBuilder, MeasurementModel, ProcessModel, ProcessNoise, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// #[derive(Clone)]
/// struct Drift;
/// impl ProcessModel<1, 1> for Drift {
///     fn derivative<S: Scalar>(&self, _x: &SVector<S, 1>, u: &SVector<S, 1>, _t: f64) -> SVector<S, 1> {
///         SVector::<S, 1>::new(u[0])
///     }
/// }
/// struct Position;
/// impl MeasurementModel<1, 1> for Position {
///     fn measure<S: Scalar>(&self, x: &SVector<S, 1>) -> SVector<S, 1> { *x }
///     fn noise(&self) -> SMatrix<f64, 1, 1> { SMatrix::<f64, 1, 1>::new(0.1) }
/// }
///
/// let ekf = FilterBuilder::new(Continuous::new(Drift), Euclidean)
///     .initial(SVector::<f64, 1>::new(0.0), SMatrix::<f64, 1, 1>::new(1.0))
///     .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(0.01)))
///     .ekf()
///     .unwrap();
/// let mut smoother = FixedLag::new(ekf, 0.5).unwrap();
/// for k in 0..20 {
///     smoother.predict(&SVector::<f64, 1>::new(1.0), 0.1).unwrap();
///     smoother.update(&Position, &SVector::<f64, 1>::new(0.1 * (k + 1) as f64)).unwrap();
/// }
/// let lagged = smoother.lagged().unwrap().unwrap();
/// assert!((lagged.t - 1.5).abs() < 1e-9);
/// assert!(lagged.p[(0, 0)] < smoother.covariance()[(0, 0)]);
/// ```
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(try_from = "FixedLagFile<F>")]
pub struct FixedLag<F> {
    filter: F,
    lag: f64,
    /// The filter's time when the record began.
    begun: f64,
    /// The time the record covers from (when it began, or a lag before its last trim).
    start: f64,
}

/// [`FixedLag`] as read from a file: its lag checked as [`FixedLag::new`] checks it.
#[derive(Deserialize)]
struct FixedLagFile<F> {
    filter: F,
    lag: f64,
    begun: f64,
    start: f64,
}

impl<F> TryFrom<FixedLagFile<F>> for FixedLag<F> {
    type Error = String;

    fn try_from(file: FixedLagFile<F>) -> std::result::Result<Self, String> {
        check_lag(file.lag).map_err(|e| e.to_string())?;
        if !(file.begun.is_finite() && file.start.is_finite()) {
            return Err("fixed lag: the record's start times must be finite".into());
        }
        Ok(Self {
            filter: file.filter,
            lag: file.lag,
            begun: file.begun,
            start: file.start,
        })
    }
}

/// An error unless the lag is positive and finite.
fn check_lag(lag_s: f64) -> Result<()> {
    if lag_s > 0.0 && lag_s.is_finite() {
        Ok(())
    } else {
        Err(FilterError::InvalidConfig {
            what: format!("fixed lag {lag_s} s must be positive and finite"),
        })
    }
}

/// How close to `t − lag` a recorded time counts as at it: a grid's round-off, relative to
/// the lag and to the times themselves (epoch stamps carry ~1e-7 s of it).
pub(super) fn tolerance(lag: f64, t: f64) -> f64 {
    (1e-9 * lag.max(1.0)).max(4.0 * f64::EPSILON * t.abs())
}

impl<F> FixedLag<F> {
    /// The lag (s).
    pub fn lag(&self) -> f64 {
        self.lag
    }

    /// The engine.
    pub fn filter(&self) -> &F {
        &self.filter
    }

    /// The engine, taken back.
    pub fn into_filter(self) -> F {
        self.filter
    }

    /// The filter's time when the record began.
    pub(crate) fn begun(&self) -> f64 {
        self.begun
    }

    /// Whether a predict to `next` trims the record (it drops the steps that end before
    /// `next − lag`).
    pub(crate) fn trims_at(&self, next: f64) -> bool {
        next - self.start >= 2.0 * self.lag
    }
}

impl<F> FixedLag<F> {
    /// `filter` smoothed with a lag of `lag_s` seconds; starts its record (dropping any
    /// earlier one).
    ///
    /// Errors: [`FilterError::InvalidConfig`] unless the lag is positive and finite.
    pub fn new<const N: usize, const D: usize, const U: usize>(
        mut filter: F,
        lag_s: f64,
    ) -> Result<Self>
    where
        F: Filter<N, D, U> + Smoother<N, D>,
    {
        check_lag(lag_s)?;
        filter.record_history(true);
        let begun = filter.time();
        Ok(Self {
            filter,
            lag: lag_s,
            begun,
            start: begun,
        })
    }

    /// The smoothed estimate at the last recorded time at or before `t − lag` (`t` the
    /// filter's time), given every measurement up to `t`; `None` until the run is a lag
    /// long. A time within round-off of `t − lag` (1e-9 of the lag, or a few ulps of `t`)
    /// counts as at it.
    pub fn lagged<const N: usize, const D: usize, const U: usize>(
        &self,
    ) -> Result<Option<SmoothedEstimate<N, D>>>
    where
        F: Filter<N, D, U> + Smoother<N, D>,
    {
        let t = self.filter.time();
        let target = t - self.lag;
        let tolerance = tolerance(self.lag, t);
        if self.begun > target + tolerance {
            return Ok(None);
        }
        let window = self.filter.smooth()?;
        Ok(window
            .into_iter()
            .take_while(|e| e.t <= target + tolerance)
            .last())
    }

    /// The smoothed estimates over the whole record (one to two lags, oldest first).
    pub fn window<const N: usize, const D: usize, const U: usize>(
        &self,
    ) -> Result<Vec<SmoothedEstimate<N, D>>>
    where
        F: Filter<N, D, U> + Smoother<N, D>,
    {
        self.filter.smooth()
    }
}

impl<F, const N: usize, const D: usize, const U: usize> Filter<N, D, U> for FixedLag<F>
where
    F: Filter<N, D, U> + Smoother<N, D>,
{
    fn time(&self) -> f64 {
        self.filter.time()
    }

    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        self.filter.predict(u, dt)?;
        let t = self.filter.time();
        if self.trims_at(t) {
            // Keep a lag's worth: the steps that end after `t − lag` (so that `t − lag`
            // itself stays covered, whatever the grid).
            self.start = t - self.lag;
            self.filter.forget_before(self.start);
        }
        Ok(())
    }

    fn update_gated<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        gate: Gate,
    ) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>,
    {
        self.filter.update_gated(model, z, gate)
    }

    fn estimate(&self) -> SVector<f64, N> {
        self.filter.estimate()
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        self.filter.covariance()
    }
}
