//! The iterated smoother: Gauss–Newton on the whole run's MAP cost, each step a Kalman
//! filter and RTS pass linearised about the previous iterate ([`NominalPass`]).
//!
//! The RTS smoother linearises once, about the filter's own trajectory, which can be far
//! from the truth early in a run (an INS from a cold start is tens of degrees off); the
//! iterated smoother relinearises about its own estimate until the Gauss–Newton step
//! vanishes, which reaches the batch (factor-graph) solution: the iterated extended
//! Kalman smoother is Gauss–Newton on the MAP cost (Bell 1994; Särkkä 2013, §13.4). A step
//! that does not lower the cost is halved (a backtracking line search, Särkkä & Svensson
//! 2020), so the cost decreases at every accepted iterate.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::{run, InputStream, MeasurementSource, Recording, RunConfig, RunError};
use crate::engine::smoother::{check_conditioning, PredictRecord};
use crate::engine::{Nominal, NominalPass, SmoothedEstimate};
use crate::error::FilterError;
use crate::manifold::{Euclidean, StateSpace};
use crate::model::Propagator;

/// The iterated smoother's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct IteratedSmoothing {
    /// The most Gauss–Newton steps taken.
    pub max_iterations: u32,
    /// Converged when the next step is below `tolerance` filtered σ (of the pass that
    /// computes it) in every coordinate at every time.
    pub tolerance: f64,
    /// The most times a step that raises the cost is halved before the iteration stops.
    pub max_halvings: u32,
}

impl Default for IteratedSmoothing {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            tolerance: 1e-3,
            max_halvings: 20,
        }
    }
}

crate::with_setters!(IteratedSmoothing {
    /// The same settings with [`IteratedSmoothing::max_iterations`] set.
    with_max_iterations => max_iterations: u32,
    /// The same settings with [`IteratedSmoothing::tolerance`] set.
    with_tolerance => tolerance: f64,
    /// The same settings with [`IteratedSmoothing::max_halvings`] set.
    with_max_halvings => max_halvings: u32,
});

impl IteratedSmoothing {
    /// Checks the settings: at least one iteration, a finite positive tolerance.
    pub fn validate(&self) -> Result<(), FilterError> {
        if self.max_iterations == 0 || !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(FilterError::InvalidConfig {
                what: format!(
                    "iterated smoothing needs max_iterations ≥ 1 (got {}) and a finite tolerance > 0 (got {})",
                    self.max_iterations, self.tolerance
                ),
            });
        }
        Ok(())
    }
}

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Stop {
    /// The next step was below the tolerance.
    Converged,
    /// [`IteratedSmoothing::max_iterations`] steps were taken.
    MaxIterations,
    /// No halving of the next step lowered the cost (at the round-off floor, or a cost
    /// the Gauss–Newton model describes badly there).
    NoDescent,
}

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stop::Converged => "converged",
            Stop::MaxIterations => "stopped at the iteration limit",
            Stop::NoDescent => "stopped: no step lowered the cost",
        })
    }
}

/// The iterated smoother's result.
#[derive(Debug, Clone, PartialEq)]
pub struct IteratedSmoothed<const N: usize, const D: usize> {
    /// The smoothed estimates at the start of every predict step and at the end, oldest
    /// first: the final iterate's trajectory and its covariance (the linear smoother's about
    /// it), as [`crate::Smoother::smooth`] reports them (use [`super::on_grid`] for a run's grid).
    pub estimates: Vec<SmoothedEstimate<N, D>>,
    /// The MAP cost of each iterate, from dead reckoning (index 0) on: strictly decreasing.
    pub costs: Vec<f64>,
    /// The largest change of the state (in the pass's filtered σ) of each Gauss–Newton
    /// step computed.
    pub steps: Vec<f64>,
    /// Filter passes run, the rejected trial steps included.
    pub passes: u32,
    /// Why it stopped.
    pub stop: Stop,
}

/// Smooths a run by Gauss–Newton from dead reckoning from the prior mean: the pass's
/// prior and model, `inputs` and `streams` as [`run`] takes them (each pass appends its
/// innovations to the streams), `config`'s span and tolerance (its recording is not
/// used), `settings` for the iteration.
///
/// The first pass gates the measurements (the pass's policy or each stream's gate); every
/// later one fuses the same ones, so all minimise one cost.
///
/// Errors: the first pass's ([`RunError`]); a later pass that fails (a trial step leaving
/// the model's domain, say) counts as a step that raises the cost. The smoother's own
/// ([`FilterError::IllConditioned`]) as [`RunError::Filter`] at the time it names.
pub fn iterated_smooth<P, Sp, const N: usize, const D: usize, const U: usize>(
    pass: &mut NominalPass<P, Sp, N, D, U>,
    inputs: &InputStream<U>,
    streams: &mut [&mut dyn MeasurementSource<NominalPass<P, Sp, N, D, U>, N, D, U>],
    config: &RunConfig,
    settings: &IteratedSmoothing,
) -> Result<IteratedSmoothed<N, D>, RunError<N, D>>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    settings
        .validate()
        .map_err(|source| smoother_error(pass, source))?;
    let config = (*config).with_recording(Recording::Final);
    let start = pass.nominal().clone();
    pass.restart(start)
        .map_err(|source| smoother_error(pass, source))?;
    run(pass, inputs, streams, &config, &mut ())?;
    let mut cost = pass.cost().total();
    let mut out = IteratedSmoothed {
        estimates: Vec::new(),
        costs: vec![cost],
        steps: Vec::new(),
        passes: 1,
        stop: Stop::MaxIterations,
    };
    let mut residuals = Vec::new();
    loop {
        let (records, nominal_steps) = pass.history();
        let (d_start, step) = mean_smoother(records, pass.last(), &mut residuals)
            .map_err(|source| smoother_error(pass, source))?;
        out.steps.push(step);
        if step <= settings.tolerance {
            out.stop = Stop::Converged;
            break;
        }
        // One cost per iterate: the steps taken are all but the first.
        if out.costs.len() - 1 == settings.max_iterations as usize {
            break;
        }
        // The Gauss–Newton step in the unknowns: δ₀, and the disturbance smoother's
        // `E[δw | z] = −w̄ + W Gᵀ r` (`E[δs | z] = −s + r` for `ē = Qₑ s`).
        let nominal = pass.nominal().clone();
        let additive = pass.has_additive_noise();
        let zero_w = SVector::<f64, U>::zeros();
        let zero_s = SVector::<f64, D>::zeros();
        let inputs_now = |j: usize| *nominal.inputs.get(j).unwrap_or(&zero_w);
        let additive_now = |j: usize| *nominal.additive.get(j).unwrap_or(&zero_s);
        let d_inputs: Vec<SVector<f64, U>> = nominal_steps
            .iter()
            .zip(&residuals)
            .enumerate()
            .map(|(j, (s, r))| s.w * (s.g.transpose() * r) - inputs_now(j))
            .collect();
        let mut alpha = 1.0;
        let mut accepted = false;
        for _ in 0..=settings.max_halvings {
            let trial = Nominal {
                start: pass.space().plus(&nominal.start, &(d_start * alpha)),
                inputs: (d_inputs.iter().enumerate())
                    .map(|(j, dw)| inputs_now(j) + dw * alpha)
                    .collect(),
                additive: if additive {
                    (residuals.iter().enumerate())
                        .map(|(j, r)| additive_now(j) + (r - additive_now(j)) * alpha)
                        .collect()
                } else {
                    Vec::new()
                },
            };
            out.passes += 1;
            let trial_cost = match pass.restart(trial) {
                Ok(()) => run(pass, inputs, streams, &config, &mut ())
                    .map(|_| pass.cost().total())
                    .unwrap_or(f64::INFINITY),
                Err(_) => f64::INFINITY,
            };
            if trial_cost < cost {
                cost = trial_cost;
                accepted = true;
                break;
            }
            alpha *= 0.5;
        }
        if !accepted {
            // Back to the last iterate, for its covariance.
            pass.restart(nominal)
                .map_err(|source| smoother_error(pass, source))?;
            run(pass, inputs, streams, &config, &mut ())?;
            out.passes += 1;
            out.stop = Stop::NoDescent;
            break;
        }
        out.costs.push(cost);
    }
    // The final iterate's trajectory, with the covariance of the linear smoother about it.
    let (records, nominal_steps) = pass.history();
    let smoothed = crate::engine::smoother::rts(&Euclidean, records, pass.last())
        .map_err(|source| smoother_error(pass, source))?;
    out.estimates = smoothed
        .iter()
        .zip(
            nominal_steps
                .iter()
                .map(|s| s.x)
                .chain([*pass.nominal_state()]),
        )
        .map(|((t, _, p), x)| SmoothedEstimate { t: *t, x, p: *p })
        .collect();
    Ok(out)
}

/// The backward pass of the RTS smoother for the means alone (the Gauss–Newton step needs
/// no covariance): `rₖ = P_p⁻¹ (δ_s(t₁) − δ_p)` of every step into `residuals`, and
/// `δ_s(t₀) = δ_f + C rₖ`. Returns `δ_s` at the start and the step's size: the largest
/// `|δ_s|` in filtered σ over the run.
fn mean_smoother<const D: usize>(
    history: &[PredictRecord<D, D>],
    last: (f64, SVector<f64, D>, SMatrix<f64, D, D>),
    residuals: &mut Vec<SVector<f64, D>>,
) -> Result<(SVector<f64, D>, f64), FilterError> {
    let in_sigma = |d: &SVector<f64, D>, p: &SMatrix<f64, D, D>| {
        (0..D)
            .map(|i| d[i].abs() / p[(i, i)].sqrt().max(f64::MIN_POSITIVE))
            .fold(0.0, f64::max)
    };
    residuals.clear();
    residuals.resize(history.len(), SVector::zeros());
    let mut next = last.1;
    let mut step = in_sigma(&next, &last.2);
    for (k, rec) in history.iter().enumerate().rev() {
        let pp = (rec.p_predicted + rec.p_predicted.transpose()) * 0.5;
        let chol = pp.cholesky().ok_or(FilterError::NotPositiveDefinite {
            which: "predicted covariance (smoother)",
        })?;
        check_conditioning(&pp, chol.l_dirty(), rec.t1)?;
        let r = chol.solve(&(next - rec.x_predicted));
        next = rec.x_filtered + rec.cross * r;
        step = step.max(in_sigma(&next, &rec.p_filtered));
        residuals[k] = r;
    }
    Ok((next, step))
}

/// A smoother error as a run error at the pass's time, with nothing recorded.
fn smoother_error<P, Sp, const N: usize, const D: usize, const U: usize>(
    pass: &NominalPass<P, Sp, N, D, U>,
    source: FilterError,
) -> RunError<N, D>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    RunError::Filter {
        t: crate::engine::Filter::time(pass),
        stream: None,
        index: 0,
        source,
        partial: Box::new(super::RunRecord {
            estimates: Vec::new(),
            streams: Vec::new(),
            steps: 0,
        }),
    }
}
