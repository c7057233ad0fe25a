//! Every estimate of a fixed-lag smoother, as the run goes: the estimate at each recorded
//! time `τ` given the measurements up to `τ + lag` — what a real-time user has one lag late.

use nalgebra::{SMatrix, SVector};

use super::fixed_lag::{tolerance, FixedLag};
use super::smoother::{SmoothedEstimate, Smoother};
use super::{Filter, Gate, Innovation};
use crate::error::Result;
use crate::model::MeasurementModel;

/// A [`FixedLag`] smoother that keeps its lagged estimate at every recorded time. It is a
/// [`Filter`] (run it through [`crate::run::run`] like any engine); [`FixedLagRecorder::finish`]
/// returns the estimates, oldest first.
///
/// Between two measurements nothing new is learnt, so the estimate at `τ` given every
/// measurement up to `τ + lag` is the window's smoothed estimate just before the first
/// measurement after `τ + lag`: the recorder smooths the window once per measurement time
/// (and before the window is trimmed), keeping the estimates that have become final —
/// one backward pass over one to two lags per measurement, memory bounded by the lag plus
/// the estimates kept ([`FixedLagRecorder::take`] drains them). The last lag of the run has
/// no later measurements: [`FixedLagRecorder::finish`] gives it the fixed-interval
/// smoother's estimates of the whole record.
///
/// ```
/// use fusekit::engine::{FixedLag, FixedLagRecorder};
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
/// let mut recorder = FixedLagRecorder::new(FixedLag::new(ekf, 0.5).unwrap());
/// for k in 0..20 {
///     recorder.predict(&SVector::<f64, 1>::new(1.0), 0.1).unwrap();
///     recorder.update(&Position, &SVector::<f64, 1>::new(0.1 * (k + 1) as f64)).unwrap();
/// }
/// let lagged = recorder.finish().unwrap();
/// assert_eq!(lagged.len(), 21); // t = 0, 0.1, …, 2.0
/// assert!(lagged.windows(2).all(|w| w[0].t < w[1].t));
/// ```
#[derive(Debug, Clone)]
pub struct FixedLagRecorder<F, const N: usize, const D: usize> {
    smoother: FixedLag<F>,
    kept: Vec<SmoothedEstimate<N, D>>,
    /// The time of the last estimate kept.
    kept_to: f64,
    /// The last time the window was smoothed for (estimates before it are kept).
    smoothed_for: f64,
}

impl<F, const N: usize, const D: usize> FixedLagRecorder<F, N, D> {
    /// Records `smoother`'s lagged estimates from its time on.
    pub fn new(smoother: FixedLag<F>) -> Self {
        Self {
            smoother,
            kept: Vec::new(),
            kept_to: f64::NEG_INFINITY,
            smoothed_for: f64::NEG_INFINITY,
        }
    }

    /// The smoother.
    pub fn smoother(&self) -> &FixedLag<F> {
        &self.smoother
    }

    /// The estimates final so far, drained (oldest first).
    pub fn take(&mut self) -> Vec<SmoothedEstimate<N, D>> {
        std::mem::take(&mut self.kept)
    }

    /// The window's smoothed estimates before `until` not kept yet (those no later
    /// measurement can change, all measurements so far being before `until + lag`): none
    /// when the window was already smoothed for `until` or later.
    fn final_before<const U: usize>(&self, until: f64) -> Result<Vec<SmoothedEstimate<N, D>>>
    where
        F: Filter<N, D, U> + Smoother<N, D>,
    {
        let tol = tolerance(self.smoother.lag(), until);
        // Nothing new is final (a fix at the record's start has nothing before it; more
        // fixes at one time find nothing after the first).
        if until <= self.smoothed_for || until - tol <= self.smoother.begun() {
            return Ok(Vec::new());
        }
        let kept_to = self.kept_to;
        Ok(self
            .smoother
            .window()?
            .into_iter()
            .filter(|e| e.t > kept_to && e.t < until - tol)
            .collect())
    }

    /// Keeps `fresh` (from [`FixedLagRecorder::final_before`] `until`), once the step it
    /// was computed for has succeeded: a failed step leaves the recorder as it was.
    fn keep(&mut self, fresh: Vec<SmoothedEstimate<N, D>>, until: f64) {
        if let Some(last) = fresh.last() {
            self.kept_to = last.t;
        }
        self.smoothed_for = self.smoothed_for.max(until);
        self.kept.extend(fresh);
    }

    /// The estimates not yet taken, with the run's last lag smoothed by every measurement
    /// (the fixed-interval smoother's estimates there). Like [`Smoother::smooth`] they
    /// include the split points of predicts to measurement stamps between input samples
    /// ([`crate::run::on_grid`] leaves those out).
    ///
    /// Errors: the smoother's ([`crate::FilterError::IllConditioned`], …).
    pub fn finish<const U: usize>(mut self) -> Result<Vec<SmoothedEstimate<N, D>>>
    where
        F: Filter<N, D, U> + Smoother<N, D>,
    {
        let window = self.smoother.window()?;
        let kept_to = self.kept_to;
        self.kept
            .extend(window.into_iter().filter(|e| e.t > kept_to));
        Ok(self.kept)
    }
}

impl<F, const N: usize, const D: usize, const U: usize> Filter<N, D, U>
    for FixedLagRecorder<F, N, D>
where
    F: Filter<N, D, U> + Smoother<N, D>,
{
    fn time(&self) -> f64 {
        self.smoother.time()
    }

    /// Before a predict that trims the window, keeps what the trim would drop (nothing was
    /// measured since the last measurement, so those estimates are final).
    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        let next = self.time() + dt;
        if !self.smoother.trims_at(next) {
            return self.smoother.predict(u, dt);
        }
        let until = next - self.smoother.lag();
        let fresh = self.final_before(until)?;
        self.smoother.predict(u, dt)?;
        self.keep(fresh, until);
        Ok(())
    }

    /// Keeps the estimates before `t − lag` first: their measurements are all in.
    fn update_gated<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        gate: Gate,
    ) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>,
    {
        let until = self.time() - self.smoother.lag();
        let fresh = self.final_before(until)?;
        let innovation = self.smoother.update_gated(model, z, gate)?;
        self.keep(fresh, until);
        Ok(innovation)
    }

    fn estimate(&self) -> SVector<f64, N> {
        self.smoother.estimate()
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        self.smoother.covariance()
    }
}
