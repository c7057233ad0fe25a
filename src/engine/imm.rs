//! The interacting multiple model (IMM) estimator ([`Imm`]).

use nalgebra::{DMatrix, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::{Filter, Gate, Innovation};
use crate::error::{check_finite, FilterError, Result};
use crate::manifold::{weighted_mean, StateSpace};
use crate::model::MeasurementModel;

/// An engine whose estimate the IMM can replace when it mixes the modes.
pub trait SetEstimate<const N: usize, const D: usize, const U: usize>: Filter<N, D, U> {
    /// Replaces the estimate and its covariance (tangent, `D×D`, as
    /// [`Filter::covariance`] reports it) at the filter's current time.
    ///
    /// Errors: a non-finite `x` or `p`; the filter is then unchanged. A smoother's record
    /// does not see the jump: do not smooth a filter whose estimate was set.
    fn set_estimate(&mut self, x: SVector<f64, N>, p: SMatrix<f64, D, D>) -> Result<()>;
}

/// One entry of the IMM's mode record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeProbabilities {
    /// Time (s).
    pub t: f64,
    /// The probability of each mode, summing to one.
    pub probabilities: Vec<f64>,
}

/// The interacting multiple model (IMM) estimator over any set of engines: one filter per
/// mode (a model, a noise level, an engine), a Markov chain over the modes, and the
/// estimate of the mixture (Blom & Bar-Shalom 1988; Bar-Shalom, Li & Kirubarajan 2001,
/// §11.6).
///
/// Each predict over `Δt` first *mixes*: with the mode transition probabilities
/// `Π = exp(Λ Δt)` of the switching rates `Λ`, the predicted mode probabilities are
/// `c_j = Σᵢ π_ij μᵢ` and mode `j` restarts from the mixture of every mode's estimate with
/// weights `μ_{i|j} = π_ij μᵢ / c_j` (a manifold mean, the spread of the means added to
/// the covariance); then every mode predicts. Each update runs every mode's update and
/// weighs the modes by their innovations' likelihoods `N(ν_j; 0, S_j)`. Mixing at every
/// predict from rates makes the result independent of how a run splits its steps.
///
/// `F` is the modes' engine type, `Sp` the state space.
#[derive(Debug, Clone)]
pub struct Imm<F, Sp> {
    modes: Vec<F>,
    space: Sp,
    rates: DMatrix<f64>,
    probabilities: Vec<f64>,
    record: Option<Vec<ModeProbabilities>>,
}

impl<F, Sp> Imm<F, Sp> {
    /// The IMM over `modes` (filters at the same time, each its own model or noise), with
    /// initial mode `probabilities` and switching `rates`: `rates[i][j]` (i ≠ j) is the rate
    /// (1/s) of switching from mode `i` to mode `j`; the diagonal must be 0 (it is implied).
    ///
    /// Errors ([`FilterError::InvalidConfig`]): fewer than two modes, modes at different
    /// times, probabilities that are not finite, non-negative and summing to one (within
    /// 1e-9), rates that are not an `r×r` matrix of finite non-negative values with a zero
    /// diagonal.
    pub fn new<const N: usize, const D: usize, const U: usize>(
        modes: Vec<F>,
        space: Sp,
        probabilities: Vec<f64>,
        rates: Vec<Vec<f64>>,
    ) -> Result<Self>
    where
        F: Filter<N, D, U>,
        Sp: StateSpace<N, D>,
    {
        let r = modes.len();
        let invalid = |what: String| Err(FilterError::InvalidConfig { what });
        if r < 2 {
            return invalid(format!("an IMM needs at least two modes, got {r}"));
        }
        let t0 = modes[0].time();
        if let Some(k) = modes.iter().position(|m| m.time() != t0) {
            return invalid(format!(
                "IMM mode {k} is at t = {} s, mode 0 at {t0} s",
                modes[k].time()
            ));
        }
        let sum: f64 = probabilities.iter().sum();
        if probabilities.len() != r
            || probabilities.iter().any(|p| !(p.is_finite() && *p >= 0.0))
            || (sum - 1.0).abs() > 1e-9
        {
            return invalid(format!(
                "IMM mode probabilities {probabilities:?}: {r} finite values ≥ 0 summing to 1"
            ));
        }
        let square = rates.len() == r && rates.iter().all(|row| row.len() == r);
        let valid = square
            && rates.iter().enumerate().all(|(i, row)| {
                row.iter()
                    .enumerate()
                    .all(|(j, v)| v.is_finite() && *v >= 0.0 && (i != j || *v == 0.0))
            });
        if !valid {
            return invalid(format!(
                "IMM switching rates {rates:?}: a {r}×{r} matrix of finite rates ≥ 0 (1/s) with a zero diagonal"
            ));
        }
        let mut generator = DMatrix::from_fn(r, r, |i, j| rates[i][j]);
        for i in 0..r {
            generator[(i, i)] = -rates[i].iter().sum::<f64>();
        }
        Ok(Self {
            modes,
            space,
            rates: generator,
            probabilities: probabilities.iter().map(|p| p / sum).collect(),
            record: None,
        })
    }

    /// The mode probabilities now.
    pub fn probabilities(&self) -> &[f64] {
        &self.probabilities
    }

    /// The mode filters.
    pub fn modes(&self) -> &[F] {
        &self.modes
    }

    /// Starts (or stops) recording the mode probabilities after every predict and update;
    /// starting clears the record.
    pub fn record_probabilities(&mut self, on: bool) {
        self.record = on.then(Vec::new);
    }

    /// The recorded mode probabilities, oldest first (empty when not recording).
    pub fn recorded_probabilities(&self) -> &[ModeProbabilities] {
        self.record.as_deref().unwrap_or(&[])
    }

    /// The mode transition probabilities over `dt`: `Π = exp(Λ dt)`, rows summing to one.
    pub fn transition(&self, dt: f64) -> DMatrix<f64> {
        let mut pi = (&self.rates * dt).exp();
        // exp of a generator is stochastic up to round-off; keep it exactly so.
        for mut row in pi.row_iter_mut() {
            row.iter_mut().for_each(|v| *v = v.max(0.0));
            let s = row.sum();
            row /= s;
        }
        pi
    }

    fn push_record(&mut self, t: f64) {
        if let Some(record) = &mut self.record {
            record.push(ModeProbabilities {
                t,
                probabilities: self.probabilities.clone(),
            });
        }
    }
}

impl<F, Sp, const N: usize, const D: usize, const U: usize> Filter<N, D, U> for Imm<F, Sp>
where
    F: SetEstimate<N, D, U> + Clone,
    Sp: StateSpace<N, D>,
{
    fn time(&self) -> f64 {
        self.modes[0].time()
    }

    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        if !(dt.is_finite() && dt >= 0.0) {
            return Err(FilterError::InvalidStep { dt });
        }
        check_finite("input u", u.as_slice())?;
        if dt == 0.0 {
            return Ok(());
        }
        let r = self.modes.len();
        let pi = self.transition(dt);
        let predicted: Vec<f64> = (0..r)
            .map(|j| (0..r).map(|i| pi[(i, j)] * self.probabilities[i]).sum())
            .collect();
        let estimates: Vec<SVector<f64, N>> = self.modes.iter().map(|m| m.estimate()).collect();
        let covariances: Vec<SMatrix<f64, D, D>> =
            self.modes.iter().map(|m| m.covariance()).collect();
        // Work on copies: a failing mode leaves the IMM as it was.
        let mut modes = self.modes.clone();
        for (j, mode) in modes.iter_mut().enumerate() {
            if predicted[j] > 0.0 {
                let weights: Vec<f64> = (0..r)
                    .map(|i| pi[(i, j)] * self.probabilities[i] / predicted[j])
                    .collect();
                let (x, p) = mixture(&self.space, &estimates, &covariances, &weights);
                mode.set_estimate(x, p)?;
            }
            mode.predict(u, dt)?;
        }
        self.modes = modes;
        self.probabilities = predicted;
        let t = self.time();
        self.push_record(t);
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
        let mut modes = self.modes.clone();
        let mut records = Vec::with_capacity(modes.len());
        for mode in modes.iter_mut() {
            records.push(mode.update_gated(model, z, gate)?);
        }
        // The modes' log-likelihoods, then the posterior mode probabilities (log-sum-exp).
        let log_likelihood: Vec<f64> = records.iter().map(log_likelihood).collect();
        let log_posterior: Vec<f64> = (log_likelihood.iter().zip(&self.probabilities))
            .map(|(l, p)| l + p.ln())
            .collect();
        let top = log_posterior
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        if !top.is_finite() {
            return Err(FilterError::NonFinite {
                what: "IMM mode likelihoods",
                index: 0,
            });
        }
        let weights: Vec<f64> = log_posterior.iter().map(|l| (l - top).exp()).collect();
        let total: f64 = weights.iter().sum();
        // The innovation of the mixture (prior mode probabilities): what the IMM predicted.
        let mut nu = SVector::<f64, M>::zeros();
        for (rec, p) in records.iter().zip(&self.probabilities) {
            nu += rec.residual * *p;
        }
        let mut s = SMatrix::<f64, M, M>::zeros();
        for (rec, p) in records.iter().zip(&self.probabilities) {
            let d = rec.residual - nu;
            s += (rec.covariance + d * d.transpose()) * *p;
        }
        let nis = s.cholesky().map_or(f64::NAN, |c| nu.dot(&c.solve(&nu)));
        let accepted = records.iter().any(|r| r.accepted);
        let record = Innovation {
            t: records[0].t,
            residual: nu,
            covariance: s,
            nis,
            accepted,
            iterations: records.iter().map(|r| r.iterations).max().unwrap_or(1),
        };
        if !accepted {
            return Ok(record);
        }
        self.modes = modes;
        self.probabilities = weights.iter().map(|w| w / total).collect();
        let t = self.time();
        self.push_record(t);
        Ok(record)
    }

    fn estimate(&self) -> SVector<f64, N> {
        let estimates: Vec<SVector<f64, N>> = self.modes.iter().map(|m| m.estimate()).collect();
        weighted_mean(&self.space, &estimates, &self.probabilities)
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        let estimates: Vec<SVector<f64, N>> = self.modes.iter().map(|m| m.estimate()).collect();
        let covariances: Vec<SMatrix<f64, D, D>> =
            self.modes.iter().map(|m| m.covariance()).collect();
        mixture(&self.space, &estimates, &covariances, &self.probabilities).1
    }
}

/// The mean and covariance of a Gaussian mixture on the manifold: the weighted manifold
/// mean, and `Σ wᵢ (Pᵢ + dᵢ dᵢᵀ)` with `dᵢ = xᵢ ⊟ x̄` (each `Pᵢ` read in the chart at the
/// mean, to first order, as the smoothers do).
fn mixture<Sp, const N: usize, const D: usize>(
    space: &Sp,
    estimates: &[SVector<f64, N>],
    covariances: &[SMatrix<f64, D, D>],
    weights: &[f64],
) -> (SVector<f64, N>, SMatrix<f64, D, D>)
where
    Sp: StateSpace<N, D>,
{
    let mean = weighted_mean(space, estimates, weights);
    let mut p = SMatrix::<f64, D, D>::zeros();
    for ((x, c), w) in estimates.iter().zip(covariances).zip(weights) {
        if *w > 0.0 {
            let d = space.minus(x, &mean);
            p += (c + d * d.transpose()) * *w;
        }
    }
    (mean, (p + p.transpose()) * 0.5)
}

/// `ln N(ν; 0, S)` of an innovation record; `−∞` when `S` is not positive definite.
fn log_likelihood<const M: usize>(record: &Innovation<M>) -> f64 {
    match record.covariance.cholesky() {
        Some(c) => {
            let log_det: f64 = c.l_dirty().diagonal().iter().map(|v| 2.0 * v.ln()).sum();
            -0.5 * (record.nis + log_det + M as f64 * (2.0 * std::f64::consts::PI).ln())
        }
        None => f64::NEG_INFINITY,
    }
}
