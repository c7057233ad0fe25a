//! A model-agnostic Monte Carlo harness and the reducers that judge a campaign.
//!
//! - [`MonteCarlo`] runs a user closure once per run, in parallel on rayon, and collects
//!   the outcomes *in run order* into a [`Campaign`]. Run `i` gets the seed
//!   `base_seed + i`, so a campaign's results depend only on its configuration, never on
//!   the number of threads or on scheduling.
//! - An [`CampaignObserver`] hears about the campaign as it runs; every method defaults to doing
//!   nothing (the argmin shape), so an observer implements only what it needs.
//!   `ProgressObserver` (feature `progress`: an indicatif bar on stderr) is one implementation.
//! - The reducers take plain numbers — per-run series of `f64`, not engine types — so they
//!   serve any filter: [`Anees`] (ANEES over a common time grid, with χ² bounds),
//!   [`AnisPerUpdate`] and [`PooledAnis`] (ANIS two ways), [`Rms`] (RMS error over runs and
//!   time).
//!
//! The harness does not know what a run computes: it hands the closure a [`RunIndex`] and
//! keeps what comes back, successes and failures alike.

use std::time::{Duration, Instant};

#[cfg(feature = "parallel")]
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::stats::chi2_mean_bounds;

#[cfg(feature = "progress")]
mod progress;
mod sums;
#[cfg(feature = "progress")]
pub use progress::ProgressObserver;
pub use sums::{PooledSums, StepSums};

// ---------------------------------------------------------------------------------------
// The harness
// ---------------------------------------------------------------------------------------

/// The configuration of a Monte Carlo campaign.
///
/// Deserialises with defaults for missing fields (`runs = 100`, `base_seed = 0`,
/// `threads = None`, `progress = false`).
///
/// ```
/// use fusekit::montecarlo::{MonteCarlo, RunIndex};
///
/// // Eight runs on two threads; each run "estimates" the mean of a few numbers drawn from
/// // its own seed, and run 3 fails.
/// let mc = MonteCarlo::new(8).with_seed(100).with_threads(2);
/// let campaign = mc.run(|run: RunIndex| {
///     if run.index == 3 {
///         return Err(format!("diverged (seed {})", run.seed));
///     }
///     Ok(run.seed as f64 * 0.5)
/// });
///
/// assert_eq!(campaign.runs.len(), 8);
/// assert_eq!(campaign.runs[5].run, RunIndex { index: 5, seed: 105 }); // in run order
/// assert_eq!(campaign.runs[5].result, Ok(52.5));
/// assert_eq!(campaign.failed(), 1);
/// let (failed, why) = campaign.failures().next().unwrap();
/// assert_eq!((failed.index, why.as_str()), (3, "diverged (seed 103)"));
/// assert_eq!(campaign.threads, 2);
/// assert!(campaign.runs_per_second > 0.0);
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct MonteCarlo {
    /// Number of runs.
    pub runs: usize,
    /// Seed of run 0; run `i` gets `base_seed + i` (wrapping).
    pub base_seed: u64,
    /// Worker threads: `None` (or `Some(0)`) uses rayon's global pool (one thread per core
    /// unless `RAYON_NUM_THREADS` says otherwise); `Some(n)` builds a local pool of `n`
    /// threads for this campaign. Without the `parallel` feature every campaign runs on
    /// the calling thread.
    pub threads: Option<usize>,
    /// Show a progress bar on stderr in [`MonteCarlo::run`]. The bar hides itself when
    /// stderr is not a terminal; off by default so that libraries and tests stay silent.
    /// Needs the `progress` feature (without it no bar is drawn).
    pub progress: bool,
}

impl Default for MonteCarlo {
    fn default() -> Self {
        Self {
            runs: 100,
            base_seed: 0,
            threads: None,
            progress: false,
        }
    }
}

/// Which run a closure is asked to perform: its position in the campaign and its seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct RunIndex {
    /// Position of the run in the campaign, `0..runs`.
    pub index: usize,
    /// The run's seed, `base_seed + index`: seed the run's random generator with it.
    pub seed: u64,
}

/// The outcome of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Run<R, E> {
    /// Which run this was.
    pub run: RunIndex,
    /// How long the closure took.
    pub elapsed: Duration,
    /// What the closure returned.
    pub result: Result<R, E>,
}

/// The outcomes of a campaign, in run order, with its timing.
#[derive(Debug, Clone, PartialEq)]
pub struct Campaign<R, E> {
    /// One entry per run; `runs[i].run.index == i`.
    pub runs: Vec<Run<R, E>>,
    /// Threads the campaign actually ran on.
    pub threads: usize,
    /// Wall time of the whole campaign (thread-pool construction excluded).
    pub wall_time: Duration,
    /// Runs completed per second of wall time (0 for an empty campaign).
    pub runs_per_second: f64,
}

/// A failed run, as [`Campaign::into_outputs`] reports it.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("Monte Carlo run {} (seed {}) failed: {error}", run.index, run.seed)]
pub struct RunFailure<E> {
    /// Which run failed.
    pub run: RunIndex,
    /// Its error.
    pub error: E,
}

impl MonteCarlo {
    /// `runs` runs from seed 0 on rayon's global pool, without a progress bar.
    pub fn new(runs: usize) -> Self {
        Self {
            runs,
            ..Self::default()
        }
    }

    /// The same campaign from another base seed.
    pub fn with_seed(mut self, base_seed: u64) -> Self {
        self.base_seed = base_seed;
        self
    }

    /// The same campaign on a local pool of `threads` threads (0: rayon's global pool).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = Some(threads);
        self
    }

    /// The same campaign with or without a progress bar.
    pub fn with_progress(mut self, progress: bool) -> Self {
        self.progress = progress;
        self
    }

    /// The index and seed of run `index`.
    pub fn run_index(&self, index: usize) -> RunIndex {
        RunIndex {
            index,
            seed: self.base_seed.wrapping_add(index as u64),
        }
    }

    /// Runs `f` once per run, in parallel, and collects the outcomes in run order.
    ///
    /// Shows a `ProgressObserver` bar (feature `progress`) when [`MonteCarlo::progress`] is set; use
    /// [`MonteCarlo::run_observed`] for other observers. See the type's docs for an example.
    ///
    /// A run that returns `Err` is kept in the campaign with its index and seed. A run that
    /// *panics* is not caught: rayon lets the other runs in flight finish, then resumes the
    /// panic on the calling thread, so the campaign is lost. Return errors instead.
    pub fn run<R, E, F>(&self, f: F) -> Campaign<R, E>
    where
        F: Fn(RunIndex) -> Result<R, E> + Sync,
        R: Send,
        E: Send,
    {
        #[cfg(feature = "progress")]
        if self.progress {
            return self.run_observed(&ProgressObserver::new(), f);
        }
        self.run_observed(&(), f)
    }

    /// [`MonteCarlo::run`] reporting to `observer` (and ignoring [`MonteCarlo::progress`];
    /// pass `(ProgressObserver::new(), my_observer)` for both).
    ///
    /// [`CampaignObserver::on_run_done`] is called from the worker threads, in completion order.
    ///
    /// If a local pool of [`MonteCarlo::threads`] threads cannot be built (the OS refused
    /// the threads), the runs execute one after another on the calling thread and
    /// [`Campaign::threads`] says 1: the results are the same, only slower.
    pub fn run_observed<R, E, F, O>(&self, observer: &O, f: F) -> Campaign<R, E>
    where
        F: Fn(RunIndex) -> Result<R, E> + Sync,
        R: Send,
        E: Send,
        O: CampaignObserver + ?Sized,
    {
        let one = |index: usize| self.one_run(observer, &f, index);
        let (runs, threads, wall_time) = self.on_pool(observer, |parallel| {
            #[cfg(feature = "parallel")]
            if parallel {
                return (0..self.runs).into_par_iter().map(one).collect::<Vec<_>>();
            }
            let _ = parallel;
            (0..self.runs).map(one).collect::<Vec<_>>()
        });
        let campaign = Campaign {
            runs_per_second: rate(runs.len(), wall_time),
            runs,
            threads,
            wall_time,
        };
        observer.on_finish(wall_time, campaign.failed());
        campaign
    }

    /// Runs `f` once per run, in parallel, and folds each outcome into `init` with `fold`
    /// in run order: the runs go in chunks of [`FOLD_CHUNK`], each chunk's outcomes are
    /// folded before the next starts, so a campaign holds one chunk of outcomes at a time
    /// whatever its number of runs. `fold` sees the runs in order, so the result does not
    /// depend on the number of threads.
    pub fn fold_observed<R, E, A, F, G, O>(
        &self,
        observer: &O,
        init: A,
        f: F,
        mut fold: G,
    ) -> Folded<A>
    where
        F: Fn(RunIndex) -> Result<R, E> + Sync,
        R: Send,
        E: Send,
        A: Send,
        G: FnMut(&mut A, &Run<R, E>) + Send,
        O: CampaignObserver + ?Sized,
    {
        let one = |index: usize| self.one_run(observer, &f, index);
        let mut value = init;
        let mut failed = 0;
        let ((), threads, wall_time) = self.on_pool(observer, |parallel| {
            let mut start = 0;
            while start < self.runs {
                let end = (start + FOLD_CHUNK).min(self.runs);
                #[cfg(feature = "parallel")]
                let chunk: Vec<_> = if parallel {
                    (start..end).into_par_iter().map(one).collect()
                } else {
                    (start..end).map(one).collect()
                };
                #[cfg(not(feature = "parallel"))]
                let chunk: Vec<_> = {
                    let _ = parallel;
                    (start..end).map(one).collect()
                };
                for run in &chunk {
                    failed += usize::from(run.result.is_err());
                    fold(&mut value, run);
                }
                start = end;
            }
        });
        observer.on_finish(wall_time, failed);
        Folded {
            value,
            runs: self.runs,
            failed,
            threads,
            wall_time,
            runs_per_second: rate(self.runs, wall_time),
        }
    }

    /// Run `index`: `f` timed, reported to `observer`.
    fn one_run<R, E, F, O>(&self, observer: &O, f: &F, index: usize) -> Run<R, E>
    where
        F: Fn(RunIndex) -> Result<R, E> + Sync,
        O: CampaignObserver + ?Sized,
    {
        let run = self.run_index(index);
        let start = Instant::now();
        let result = f(run);
        let elapsed = start.elapsed();
        observer.on_run_done(run, elapsed, result.is_ok());
        Run {
            run,
            elapsed,
            result,
        }
    }

    /// Runs `work` on the campaign's pool — a local one of [`MonteCarlo::threads`], else
    /// rayon's global pool — telling it whether it may run in parallel (not when the local
    /// pool could not be built: then it runs on the calling thread, with the same results,
    /// and the threads reported are 1). Returns its value, the threads and the wall time.
    fn on_pool<T, W, O>(&self, observer: &O, work: W) -> (T, usize, Duration)
    where
        W: FnOnce(bool) -> T + Send,
        T: Send,
        O: CampaignObserver + ?Sized,
    {
        #[cfg(feature = "parallel")]
        {
            let pool = match self.threads {
                Some(n) if n > 0 => Some(rayon::ThreadPoolBuilder::new().num_threads(n).build()),
                _ => None,
            };
            let threads = match &pool {
                None => rayon::current_num_threads(),
                Some(Ok(pool)) => pool.current_num_threads(),
                Some(Err(_)) => 1,
            };
            observer.on_start(self.runs, threads);
            let start = Instant::now();
            let value = match &pool {
                None => work(true),
                Some(Ok(pool)) => pool.install(|| work(true)),
                Some(Err(_)) => work(false),
            };
            (value, threads, start.elapsed())
        }
        // Without rayon every campaign runs on the calling thread, with the same results.
        #[cfg(not(feature = "parallel"))]
        {
            observer.on_start(self.runs, 1);
            let start = Instant::now();
            let value = work(false);
            (value, 1, start.elapsed())
        }
    }
}

/// Runs per chunk of [`MonteCarlo::fold_observed`]: enough that the chunk's last run
/// leaves the other threads idle for a small share of it, few enough that the outcomes
/// held are small.
pub const FOLD_CHUNK: usize = 64;

/// A campaign folded run by run ([`MonteCarlo::fold_observed`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Folded<A> {
    /// The fold's value after the last run.
    pub value: A,
    /// Runs made.
    pub runs: usize,
    /// Runs whose closure returned an error.
    pub failed: usize,
    /// Threads the campaign actually ran on.
    pub threads: usize,
    /// Wall time of the whole campaign.
    pub wall_time: Duration,
    /// Runs completed per second of wall time (0 for an empty campaign).
    pub runs_per_second: f64,
}

fn rate(runs: usize, wall_time: Duration) -> f64 {
    let secs = wall_time.as_secs_f64();
    match (runs, secs > 0.0) {
        (0, _) => 0.0,
        (_, true) => runs as f64 / secs,
        (_, false) => f64::INFINITY,
    }
}

impl<R, E> Campaign<R, E> {
    /// Number of runs.
    pub fn len(&self) -> usize {
        self.runs.len()
    }

    /// True for a campaign of zero runs.
    pub fn is_empty(&self) -> bool {
        self.runs.is_empty()
    }

    /// Number of failed runs.
    pub fn failed(&self) -> usize {
        self.runs.iter().filter(|r| r.result.is_err()).count()
    }

    /// The successful runs' outputs, in run order.
    pub fn successes(&self) -> impl Iterator<Item = (RunIndex, &R)> {
        self.runs
            .iter()
            .filter_map(|r| r.result.as_ref().ok().map(|out| (r.run, out)))
    }

    /// The failed runs' errors, in run order.
    pub fn failures(&self) -> impl Iterator<Item = (RunIndex, &E)> {
        self.runs
            .iter()
            .filter_map(|r| r.result.as_ref().err().map(|err| (r.run, err)))
    }

    /// All outputs in run order, or the first failure.
    pub fn into_outputs(self) -> Result<Vec<R>, RunFailure<E>> {
        self.runs
            .into_iter()
            .map(|r| r.result.map_err(|error| RunFailure { run: r.run, error }))
            .collect()
    }
}

// ---------------------------------------------------------------------------------------
// Observers
// ---------------------------------------------------------------------------------------

/// Hears about a campaign as it runs. Every method defaults to doing nothing.
///
/// Methods take `&self` and may be called from several worker threads at once (hence
/// `Sync`): keep state in atomics or behind a lock.
pub trait CampaignObserver: Sync {
    /// Before the first run: how many runs, on how many threads.
    fn on_start(&self, runs: usize, threads: usize) {
        let _ = (runs, threads);
    }

    /// After each run, from the thread that ran it, in completion order (not run order):
    /// which run, how long it took, and whether it succeeded.
    fn on_run_done(&self, run: RunIndex, elapsed: Duration, succeeded: bool) {
        let _ = (run, elapsed, succeeded);
    }

    /// After the last run: the campaign's wall time and how many runs failed.
    fn on_finish(&self, wall_time: Duration, failed: usize) {
        let _ = (wall_time, failed);
    }
}

/// The silent observer.
impl CampaignObserver for () {}

impl<T: CampaignObserver + ?Sized> CampaignObserver for &T {
    fn on_start(&self, runs: usize, threads: usize) {
        (**self).on_start(runs, threads);
    }
    fn on_run_done(&self, run: RunIndex, elapsed: Duration, succeeded: bool) {
        (**self).on_run_done(run, elapsed, succeeded);
    }
    fn on_finish(&self, wall_time: Duration, failed: usize) {
        (**self).on_finish(wall_time, failed);
    }
}

/// Two observers, both told everything (first `.0`, then `.1`).
impl<A: CampaignObserver, B: CampaignObserver> CampaignObserver for (A, B) {
    fn on_start(&self, runs: usize, threads: usize) {
        self.0.on_start(runs, threads);
        self.1.on_start(runs, threads);
    }
    fn on_run_done(&self, run: RunIndex, elapsed: Duration, succeeded: bool) {
        self.0.on_run_done(run, elapsed, succeeded);
        self.1.on_run_done(run, elapsed, succeeded);
    }
    fn on_finish(&self, wall_time: Duration, failed: usize) {
        self.0.on_finish(wall_time, failed);
        self.1.on_finish(wall_time, failed);
    }
}

// ---------------------------------------------------------------------------------------
// Reducers
// ---------------------------------------------------------------------------------------

/// The confidence of the χ² bounds unless told otherwise: two-sided 95 %.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;

/// Why a reducer could not reduce its input.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ReduceError {
    /// No runs were given.
    #[error("no runs to reduce")]
    NoRuns,
    /// The runs' series are not on a common grid.
    #[error("run {run} has {len} samples, but run 0 has {expected}")]
    LengthMismatch {
        /// The first run whose length differs from run 0's.
        run: usize,
        /// Its length.
        len: usize,
        /// Run 0's length.
        expected: usize,
    },
    /// A sample has another number of components than the first sample.
    #[error("run {run}, step {step} has {len} components, but the first sample has {expected}")]
    ComponentMismatch {
        /// The run of the offending sample.
        run: usize,
        /// Its step.
        step: usize,
        /// Its number of components.
        len: usize,
        /// The first sample's number of components.
        expected: usize,
    },
    /// Nothing finite to average (empty series, or every entry NaN / ±∞).
    #[error("no finite samples to reduce ({non_finite} non-finite entries skipped)")]
    NoFiniteSamples {
        /// How many entries were skipped as non-finite.
        non_finite: usize,
    },
    /// A confidence level outside `(0, 1)`.
    #[error("confidence {0} is not in (0, 1)")]
    InvalidConfidence(f64),
    /// Zero degrees of freedom.
    #[error("the χ² statistic must have at least one degree of freedom")]
    ZeroDof,
}

fn check_chi2_args(dof: usize, confidence: f64) -> Result<(), ReduceError> {
    if dof == 0 {
        return Err(ReduceError::ZeroDof);
    }
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(ReduceError::InvalidConfidence(confidence));
    }
    Ok(())
}

/// A χ² statistic averaged across runs at each step of a common grid: ANEES over time
/// ([`Anees`]) or ANIS per update index ([`AnisPerUpdate`]).
///
/// At step `k`, with `n_k` runs holding a finite value there, the average
/// `ā_k = (1/n_k) Σᵢ aᵢ,ₖ` of a consistent filter is `χ²(n_k·d)/n_k`; its two-sided
/// `confidence` bounds come from [`chi2_mean_bounds`]. Non-finite entries (a run whose
/// covariance was not positive definite, say) are skipped and counted, never silently
/// folded in: [`StepAverage::count`] and [`StepAverage::bounds`] say what each step's
/// average rests on.
///
/// The time average carries no bounds on purpose: a NEES sequence is correlated in time,
/// so `N·K` samples are not `N·K` independent χ² values. (Innovations *are* white in a
/// consistent filter — for NIS, [`PooledAnis`] gives pooled bounds.)
///
/// ```
/// use fusekit::montecarlo::Anees;
///
/// // Two runs, three steps, a 1-dof statistic; run 1 lost its covariance at step 2.
/// let nees = [vec![0.5, 1.0, 2.0], vec![1.5, 3.0, f64::NAN]];
/// let anees = Anees::new(&nees, 1, 0.95).unwrap();
/// assert_eq!(anees.mean, [1.0, 2.0, 2.0]);
/// assert_eq!(anees.count, [2, 2, 1]);
/// assert_eq!(anees.non_finite, 1);
/// assert!((anees.time_average - 5.0 / 3.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepAverage {
    /// Degrees of freedom of the statistic (state size for NEES, measurement size for NIS).
    pub dof: usize,
    /// Confidence of the two-sided bounds.
    pub confidence: f64,
    /// Number of runs.
    pub runs: usize,
    /// Per step: the mean over the runs' finite values (NaN where there is none).
    pub mean: Vec<f64>,
    /// Per step: how many runs had a finite value.
    pub count: Vec<usize>,
    /// Per step: the bounds for that step's count (NaN where the count is 0).
    pub bounds: Vec<(f64, f64)>,
    /// The bounds for all runs (equal to every step's when nothing was skipped).
    pub nominal_bounds: (f64, f64),
    /// The mean of the per-step means over the steps that have one.
    pub time_average: f64,
    /// Fraction of the steps that have a mean whose mean lies inside (or on) its bounds.
    pub fraction_inside: f64,
    /// Steps that have a mean (at least one finite value).
    pub steps_used: usize,
    /// Non-finite entries skipped over all runs and steps.
    pub non_finite: usize,
}

/// ANEES over a common time grid: [`StepAverage`] of per-run NEES series.
pub type Anees = StepAverage;

/// ANIS per update index: [`StepAverage`] of per-run NIS series, the `k`-th entry of every
/// run being the same update (same time, same sensor). Compare [`PooledAnis`].
pub type AnisPerUpdate = StepAverage;

impl StepAverage {
    /// Averages `series` (one series per run, all of the same length) of a χ²(`dof`)
    /// statistic with two-sided `confidence` bounds (e.g. [`DEFAULT_CONFIDENCE`]).
    ///
    /// Errors: [`ReduceError::NoRuns`], [`ReduceError::LengthMismatch`],
    /// [`ReduceError::ZeroDof`], [`ReduceError::InvalidConfidence`], and
    /// [`ReduceError::NoFiniteSamples`] when no step has a finite value.
    pub fn new<S: AsRef<[f64]>>(
        series: &[S],
        dof: usize,
        confidence: f64,
    ) -> Result<Self, ReduceError> {
        // The arguments first: they are wrong whatever the series.
        check_chi2_args(dof, confidence)?;
        let mut sums = StepSums::new();
        for run in series {
            sums.add(run.as_ref())?;
        }
        Self::from_sums(&sums, dof, confidence)
    }

    /// The average of the runs summed in `sums` ([`StepSums`]: the reducer whose memory
    /// does not grow with the runs); the same bits as [`StepAverage::new`] on the same runs
    /// added in the same order.
    ///
    /// Errors: [`ReduceError::NoRuns`], [`ReduceError::ZeroDof`],
    /// [`ReduceError::InvalidConfidence`], and [`ReduceError::NoFiniteSamples`] when no step
    /// has a finite value.
    pub fn from_sums(sums: &StepSums, dof: usize, confidence: f64) -> Result<Self, ReduceError> {
        check_chi2_args(dof, confidence)?;
        if sums.runs == 0 {
            return Err(ReduceError::NoRuns);
        }
        let (sum, count, non_finite) = (&sums.sum, &sums.count, sums.non_finite);
        let steps = sum.len();
        let mean: Vec<f64> = sum
            .iter()
            .zip(count)
            .map(|(&s, &n)| if n > 0 { s / n as f64 } else { f64::NAN })
            .collect();
        // The bounds depend on the step's count alone, which is the same at nearly every
        // step: one quantile pair per distinct count (each costs an inverse gamma CDF).
        let mut by_count: Vec<(usize, (f64, f64))> = Vec::new();
        let bounds: Vec<(f64, f64)> = count
            .iter()
            .map(|&n| {
                if n == 0 {
                    return (f64::NAN, f64::NAN);
                }
                if let Some(&(_, b)) = by_count.iter().find(|(m, _)| *m == n) {
                    return b;
                }
                let b = chi2_mean_bounds(confidence, dof, n);
                by_count.push((n, b));
                b
            })
            .collect();

        let used: Vec<usize> = (0..steps).filter(|&k| count[k] > 0).collect();
        if used.is_empty() {
            return Err(ReduceError::NoFiniteSamples { non_finite });
        }
        let time_average = used.iter().map(|&k| mean[k]).sum::<f64>() / used.len() as f64;
        let inside = used
            .iter()
            .filter(|&&k| bounds[k].0 <= mean[k] && mean[k] <= bounds[k].1)
            .count();

        Ok(Self {
            dof,
            confidence,
            runs: sums.runs,
            nominal_bounds: chi2_mean_bounds(confidence, dof, sums.runs),
            time_average,
            fraction_inside: inside as f64 / used.len() as f64,
            steps_used: used.len(),
            non_finite,
            mean,
            count: count.clone(),
            bounds,
        })
    }

    /// Number of steps of the grid.
    pub fn len(&self) -> usize {
        self.mean.len()
    }

    /// True for an empty grid (never, for a value [`StepAverage::new`] returned).
    pub fn is_empty(&self) -> bool {
        self.mean.is_empty()
    }

    /// Whether step `k`'s mean lies inside its bounds (`None` if it has no mean or `k` is
    /// out of range).
    pub fn inside(&self, k: usize) -> Option<bool> {
        let (mean, (lo, hi)) = (*self.mean.get(k)?, *self.bounds.get(k)?);
        (self.count[k] > 0).then_some(lo <= mean && mean <= hi)
    }
}

/// A χ² statistic pooled over every run's every sample: one mean, with bounds for the
/// total count of finite samples.
///
/// For NIS this is sound — a consistent filter's innovations are white, so the `n` pooled
/// NIS values are `n` independent χ²(d) — and runs may hold different numbers of updates
/// (gated or dropped measurements). Per-update averaging across runs is
/// [`AnisPerUpdate`]. (Pooling NEES over time would overstate the evidence, since
/// estimation errors are correlated in time.)
///
/// ```
/// use fusekit::montecarlo::PooledAnis;
///
/// let nis = [vec![0.2, 1.4], vec![1.1], vec![f64::INFINITY, 0.9, 0.4]];
/// let anis = PooledAnis::new(&nis, 1, 0.95).unwrap();
/// assert_eq!((anis.count, anis.non_finite), (5, 1));
/// assert!((anis.mean - 0.8).abs() < 1e-12);
/// assert!(anis.inside);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PooledAverage {
    /// Degrees of freedom of the statistic.
    pub dof: usize,
    /// Confidence of the two-sided bounds.
    pub confidence: f64,
    /// Number of runs.
    pub runs: usize,
    /// Finite samples pooled.
    pub count: usize,
    /// Non-finite samples skipped.
    pub non_finite: usize,
    /// Mean of the finite samples.
    pub mean: f64,
    /// Bounds of the mean of `count` independent χ²(`dof`) values.
    pub bounds: (f64, f64),
    /// Whether the mean lies inside (or on) the bounds.
    pub inside: bool,
}

/// Pooled ANIS over all runs' updates: [`PooledAverage`] of per-run NIS series.
pub type PooledAnis = PooledAverage;

impl PooledAverage {
    /// Pools `series` (one per run, lengths may differ) of a χ²(`dof`) statistic.
    ///
    /// Errors: [`ReduceError::NoRuns`], [`ReduceError::ZeroDof`],
    /// [`ReduceError::InvalidConfidence`], [`ReduceError::NoFiniteSamples`].
    pub fn new<S: AsRef<[f64]>>(
        series: &[S],
        dof: usize,
        confidence: f64,
    ) -> Result<Self, ReduceError> {
        let mut sums = PooledSums::new();
        for run in series {
            sums.add(run.as_ref());
        }
        Self::from_sums(&sums, dof, confidence)
    }

    /// The pooled average of the runs summed in `sums` ([`PooledSums`]); the same bits as
    /// [`PooledAverage::new`] on the same runs added in the same order.
    ///
    /// Errors: [`ReduceError::NoRuns`], [`ReduceError::ZeroDof`],
    /// [`ReduceError::InvalidConfidence`], [`ReduceError::NoFiniteSamples`].
    pub fn from_sums(sums: &PooledSums, dof: usize, confidence: f64) -> Result<Self, ReduceError> {
        check_chi2_args(dof, confidence)?;
        if sums.runs == 0 {
            return Err(ReduceError::NoRuns);
        }
        let (sum, count, non_finite) = (sums.sum, sums.count, sums.non_finite);
        if count == 0 {
            return Err(ReduceError::NoFiniteSamples { non_finite });
        }
        let mean = sum / count as f64;
        let bounds = chi2_mean_bounds(confidence, dof, count);
        Ok(Self {
            dof,
            confidence,
            runs: sums.runs,
            count,
            non_finite,
            mean,
            bounds,
            inside: bounds.0 <= mean && mean <= bounds.1,
        })
    }
}

/// Root-mean-square error across runs and time, per component.
///
/// Input: one error series per run, all of the same length; each sample a slice of
/// components (a `[f64; 3]` position error, a `Vec<f64>`, …), all of the same size.
/// Non-finite components are skipped and counted; each mean square rests on the finite
/// values it had.
///
/// ```
/// use fusekit::montecarlo::Rms;
///
/// // Two runs, two steps, two components.
/// let errors = [vec![[1.0, 0.0], [3.0, 2.0]], vec![[-1.0, 2.0], [4.0, -2.0]]];
/// let rms = Rms::new(&errors).unwrap();
/// assert_eq!(rms.per_step[0], [1.0, 2.0_f64.sqrt()]);
/// assert_eq!(rms.per_step[1], [12.5_f64.sqrt(), 2.0]);
/// assert!((rms.per_step_norm[1] - 16.5_f64.sqrt()).abs() < 1e-12);
/// assert!((rms.overall[0] - 6.75_f64.sqrt()).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rms {
    /// Number of runs.
    pub runs: usize,
    /// Components per sample.
    pub components: usize,
    /// `[step][component]`: `√(mean over runs of e²)` (NaN where no run was finite).
    pub per_step: Vec<Vec<f64>>,
    /// Per step: `√(Σ_c mean e_c²)`, the RMS of the error vector's norm.
    pub per_step_norm: Vec<f64>,
    /// Per component: `√(mean of e² over every run and step)`.
    pub overall: Vec<f64>,
    /// `√(Σ_c overall_c²)`: the overall RMS of the error vector's norm.
    pub overall_norm: f64,
    /// Non-finite components skipped.
    pub non_finite: usize,
}

impl Rms {
    /// Reduces per-run error series (`series[run][step][component]`).
    ///
    /// Errors: [`ReduceError::NoRuns`], [`ReduceError::LengthMismatch`],
    /// [`ReduceError::ComponentMismatch`], [`ReduceError::NoFiniteSamples`] (no steps, no
    /// components, or nothing finite).
    pub fn new<S, T>(series: &[S]) -> Result<Self, ReduceError>
    where
        S: AsRef<[T]>,
        T: AsRef<[f64]>,
    {
        let expected = series.first().ok_or(ReduceError::NoRuns)?.as_ref().len();
        if let Some(run) = series.iter().position(|s| s.as_ref().len() != expected) {
            return Err(ReduceError::LengthMismatch {
                run,
                len: series[run].as_ref().len(),
                expected,
            });
        }
        let steps = expected;
        let components = match series[0].as_ref().first() {
            Some(sample) => sample.as_ref().len(),
            None => 0,
        };

        let mut sum = vec![vec![0.0; components]; steps];
        let mut count = vec![vec![0usize; components]; steps];
        let mut non_finite = 0;
        for (run, s) in series.iter().enumerate() {
            for (step, sample) in s.as_ref().iter().enumerate() {
                let sample = sample.as_ref();
                if sample.len() != components {
                    return Err(ReduceError::ComponentMismatch {
                        run,
                        step,
                        len: sample.len(),
                        expected: components,
                    });
                }
                for (c, &e) in sample.iter().enumerate() {
                    if e.is_finite() {
                        sum[step][c] += e * e;
                        count[step][c] += 1;
                    } else {
                        non_finite += 1;
                    }
                }
            }
        }

        let total: usize = count.iter().flatten().sum();
        if total == 0 {
            return Err(ReduceError::NoFiniteSamples { non_finite });
        }
        let mean_square = |s: f64, n: usize| if n > 0 { s / n as f64 } else { f64::NAN };
        let per_step_ms: Vec<Vec<f64>> = sum
            .iter()
            .zip(&count)
            .map(|(s, n)| s.iter().zip(n).map(|(&s, &n)| mean_square(s, n)).collect())
            .collect();
        let overall_ms: Vec<f64> = (0..components)
            .map(|c| {
                let s: f64 = sum.iter().map(|row| row[c]).sum();
                let n: usize = count.iter().map(|row| row[c]).sum();
                mean_square(s, n)
            })
            .collect();

        Ok(Self {
            runs: series.len(),
            components,
            per_step_norm: per_step_ms
                .iter()
                .map(|ms| ms.iter().sum::<f64>().sqrt())
                .collect(),
            per_step: per_step_ms
                .iter()
                .map(|ms| ms.iter().map(|m| m.sqrt()).collect())
                .collect(),
            overall_norm: overall_ms.iter().sum::<f64>().sqrt(),
            overall: overall_ms.iter().map(|m| m.sqrt()).collect(),
            non_finite,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn quiet(runs: usize) -> MonteCarlo {
        MonteCarlo::new(runs).with_progress(false)
    }

    /// A run whose output depends on its seed only, with uneven work so that runs finish
    /// out of order on several threads.
    fn seeded_work(run: RunIndex) -> Result<Vec<f64>, String> {
        let mut rng = ChaCha8Rng::seed_from_u64(run.seed);
        let n = 200 + (run.index * 7919) % 2000;
        let draws: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
        Ok(draws[..3].to_vec())
    }

    #[test]
    fn results_are_in_run_order_with_their_seeds() {
        let campaign = quiet(64).with_seed(1000).with_threads(2).run(|run| {
            seeded_work(run)?;
            Ok::<_, String>(run)
        });
        assert_eq!(campaign.len(), 64);
        assert_eq!(campaign.threads, 2);
        for (i, r) in campaign.runs.iter().enumerate() {
            let expected = RunIndex {
                index: i,
                seed: 1000 + i as u64,
            };
            assert_eq!(r.run, expected);
            assert_eq!(r.result, Ok(expected));
        }
    }

    /// The fold sees every run once, in run order, over several chunks, on any number of
    /// threads: a running sum of floating-point values is the same to the bit as the
    /// sequential one; failures are counted and folded too.
    #[test]
    fn a_fold_sees_the_runs_in_order_on_any_number_of_threads() {
        let runs = 2 * FOLD_CHUNK + 5;
        let work = |run: RunIndex| {
            if run.index % 17 == 3 {
                return Err(format!("run {}", run.index));
            }
            seeded_work(run)
        };
        let fold = |threads: usize| {
            let mc = quiet(runs).with_seed(3).with_threads(threads);
            mc.fold_observed(&(), (Vec::new(), 0.0), work, |(order, sum), run| {
                order.push(run.run.index);
                if let Ok(draws) = &run.result {
                    *sum += draws.iter().sum::<f64>();
                }
            })
        };
        let sequential: f64 = (0..runs)
            .filter_map(|i| work(quiet(runs).with_seed(3).run_index(i)).ok())
            .map(|d| d.iter().sum::<f64>())
            .sum();
        for threads in [1, 2] {
            let folded = fold(threads);
            assert_eq!(folded.threads, threads);
            assert_eq!(folded.value.0, (0..runs).collect::<Vec<_>>());
            assert_eq!(
                folded.value.1.to_bits(),
                sequential.to_bits(),
                "{threads} threads"
            );
            assert_eq!(
                (folded.runs, folded.failed),
                (runs, (0..runs).filter(|i| i % 17 == 3).count())
            );
        }
    }

    /// Sums over two halves of the runs merge into the sums over all (integer-valued here,
    /// so every order gives the same floats); the averages from sums are the reducers' own.
    #[test]
    fn sums_merge_and_average_as_the_reducers_do() {
        let nan = f64::NAN;
        let series = [
            vec![1.0, 2.0, nan],
            vec![3.0, nan, 4.0],
            vec![5.0, 6.0, 7.0],
            vec![nan, 8.0, 9.0],
        ];
        let (mut all, mut first, mut second) = (StepSums::new(), StepSums::new(), StepSums::new());
        let (mut pooled, mut pooled_first, mut pooled_second) =
            (PooledSums::new(), PooledSums::new(), PooledSums::new());
        for (i, s) in series.iter().enumerate() {
            all.add(s).unwrap();
            pooled.add(s);
            if i < 2 {
                first.add(s).unwrap();
                pooled_first.add(s);
            } else {
                second.add(s).unwrap();
                pooled_second.add(s);
            }
        }
        first.merge(&second).unwrap();
        pooled_first.merge(&pooled_second);
        assert_eq!(first, all);
        assert_eq!(pooled_first, pooled);
        assert_eq!(
            (all.count.as_slice(), all.non_finite, all.runs),
            (&[3, 3, 3][..], 3, 4)
        );
        assert_eq!(
            all.average(2, 0.95).unwrap(),
            Anees::new(&series, 2, 0.95).unwrap()
        );
        assert_eq!(
            pooled.average(2, 0.95).unwrap(),
            PooledAnis::new(&series, 2, 0.95).unwrap()
        );
        assert!(matches!(
            all.add(&[1.0]),
            Err(ReduceError::LengthMismatch {
                run: 4,
                len: 1,
                expected: 3
            })
        ));
        assert_eq!(all.runs, 4, "a refused series adds nothing");
    }

    #[test]
    fn same_seed_same_results_on_one_and_two_threads() {
        let one = quiet(40).with_seed(7).with_threads(1).run(seeded_work);
        let two = quiet(40).with_seed(7).with_threads(2).run(seeded_work);
        let global = quiet(40).with_seed(7).run(seeded_work);
        assert_eq!((one.threads, two.threads), (1, 2));
        let outputs = |c: Campaign<Vec<f64>, String>| c.into_outputs().unwrap();
        let (one, two, global) = (outputs(one), outputs(two), outputs(global));
        assert_eq!(one, two); // bit for bit
        assert_eq!(one, global);
        let other = outputs(quiet(40).with_seed(8).with_threads(2).run(seeded_work));
        assert_ne!(one, other);
        assert_eq!(one[1..], other[..39]); // seed 8 + i is seed 7 + (i + 1)
    }

    #[test]
    fn failed_runs_are_kept_with_index_and_seed() {
        let campaign = quiet(10).with_seed(50).with_threads(2).run(|run| {
            if run.index % 3 == 0 {
                Err(format!("run {} blew up", run.index))
            } else {
                Ok(run.index * 10)
            }
        });
        assert_eq!(campaign.len(), 10);
        assert_eq!(campaign.failed(), 4);
        let failures: Vec<(usize, u64, String)> = campaign
            .failures()
            .map(|(r, e)| (r.index, r.seed, e.clone()))
            .collect();
        assert_eq!(failures[1], (3, 53, "run 3 blew up".to_string()));
        assert_eq!(
            failures.iter().map(|f| f.0).collect::<Vec<_>>(),
            [0, 3, 6, 9]
        );
        let ok: Vec<usize> = campaign.successes().map(|(_, &v)| v).collect();
        assert_eq!(ok, [10, 20, 40, 50, 70, 80]);
        let first = campaign.clone().into_outputs().unwrap_err();
        assert_eq!(first.run, RunIndex { index: 0, seed: 50 });
        assert_eq!(
            first.to_string(),
            "Monte Carlo run 0 (seed 50) failed: run 0 blew up"
        );
    }

    #[test]
    fn observer_hears_every_run_and_defaults_do_nothing() {
        #[derive(Default)]
        struct Counting {
            started: AtomicUsize,
            done: AtomicUsize,
            failed: AtomicUsize,
            seeds: AtomicUsize,
            finished: AtomicUsize,
        }
        impl CampaignObserver for Counting {
            fn on_start(&self, runs: usize, threads: usize) {
                assert_eq!((runs, threads), (12, 2));
                self.started.fetch_add(1, Ordering::Relaxed);
            }
            fn on_run_done(&self, run: RunIndex, _elapsed: Duration, succeeded: bool) {
                self.done.fetch_add(1, Ordering::Relaxed);
                self.seeds.fetch_add(run.seed as usize, Ordering::Relaxed);
                if !succeeded {
                    self.failed.fetch_add(1, Ordering::Relaxed);
                }
            }
            fn on_finish(&self, _wall_time: Duration, failed: usize) {
                assert_eq!(failed, 6);
                self.finished.fetch_add(1, Ordering::Relaxed);
            }
        }
        /// Implements nothing: every method is the default no-op.
        struct Nothing;
        impl CampaignObserver for Nothing {}

        let counting = Counting::default();
        let observers = (Nothing, (&counting, ProgressObserver::hidden()));
        let mc = quiet(12).with_seed(1).with_threads(2);
        let campaign = mc.run_observed(&observers, |run| {
            if run.index % 2 == 0 {
                Ok(run.index)
            } else {
                Err(())
            }
        });
        assert_eq!(campaign.failed(), 6);
        assert_eq!(counting.started.load(Ordering::Relaxed), 1);
        assert_eq!(counting.done.load(Ordering::Relaxed), 12);
        assert_eq!(counting.failed.load(Ordering::Relaxed), 6);
        assert_eq!(
            counting.seeds.load(Ordering::Relaxed),
            (1..=12).sum::<usize>()
        );
        assert_eq!(counting.finished.load(Ordering::Relaxed), 1);
        let bar = observers.1 .1.bar();
        assert_eq!((bar.position(), bar.length()), (12, Some(12)));
        assert!(bar.is_finished());
        assert_eq!(bar.message(), "6 failed");
    }

    #[test]
    fn empty_campaign_and_timing() {
        let campaign = quiet(0).run(|_| Ok::<(), ()>(()));
        assert!(campaign.is_empty());
        assert_eq!(campaign.runs_per_second, 0.0);
        let campaign = quiet(4).with_threads(1).run(|run| {
            std::thread::sleep(Duration::from_millis(2));
            Ok::<_, ()>(run.index)
        });
        assert!(campaign.wall_time >= Duration::from_millis(8));
        assert!(campaign
            .runs
            .iter()
            .all(|r| r.elapsed >= Duration::from_millis(2)));
        let expected = 4.0 / campaign.wall_time.as_secs_f64();
        assert!((campaign.runs_per_second - expected).abs() <= 1e-9 * expected);
    }

    #[test]
    fn config_serde_defaults() {
        let mc: MonteCarlo = toml::from_str("runs = 5").unwrap();
        assert_eq!(mc, MonteCarlo::new(5));
        assert_eq!(mc.run_index(3), RunIndex { index: 3, seed: 3 });
        let wrap = MonteCarlo::new(2).with_seed(u64::MAX);
        assert_eq!(wrap.run_index(1).seed, 0);
    }

    // --- reducers against hand-computed values -----------------------------------------

    #[test]
    fn anees_by_hand() {
        // Three runs, two steps, dof 2.
        let nees = [[1.0, 4.0], [2.0, 5.0], [3.0, 9.0]];
        let a = Anees::new(&nees, 2, 0.95).unwrap();
        assert_eq!(a.mean, [2.0, 6.0]);
        assert_eq!(a.count, [3, 3]);
        assert_eq!((a.runs, a.len(), a.steps_used, a.non_finite), (3, 2, 2, 0));
        assert_eq!(a.time_average, 4.0);
        // χ²(6) quantiles: 0.025 → 1.2373, 0.975 → 14.449; divided by 3 runs.
        let (lo, hi) = a.nominal_bounds;
        assert!((lo - 1.2373 / 3.0).abs() < 1e-4 && (hi - 14.449 / 3.0).abs() < 1e-3);
        assert_eq!(a.bounds, [a.nominal_bounds; 2]);
        // 2.0 inside [0.412, 4.816]; 6.0 above.
        assert_eq!(
            (a.inside(0), a.inside(1), a.inside(2)),
            (Some(true), Some(false), None)
        );
        assert_eq!(a.fraction_inside, 0.5);
    }

    #[test]
    fn anees_skips_non_finite_and_adjusts_bounds() {
        let nees = [vec![1.0, f64::NAN, f64::NAN], vec![3.0, 2.0, f64::INFINITY]];
        let a = Anees::new(&nees, 1, 0.9).unwrap();
        assert_eq!(a.count, [2, 1, 0]);
        assert_eq!(a.non_finite, 3);
        assert_eq!(a.mean[..2], [2.0, 2.0]);
        assert!(a.mean[2].is_nan() && a.bounds[2].0.is_nan());
        assert_eq!(a.bounds[0], chi2_mean_bounds(0.9, 1, 2));
        assert_eq!(a.bounds[1], chi2_mean_bounds(0.9, 1, 1));
        assert_eq!(a.steps_used, 2);
        assert_eq!(a.time_average, 2.0);
        assert_eq!(a.fraction_inside, 1.0);
        assert_eq!(a.inside(2), None);
    }

    /// The per-step bounds are those of each step's own count, also when counts alternate
    /// (each distinct count's pair is computed once and reused).
    #[test]
    fn per_step_bounds_follow_each_steps_count() {
        let nan = f64::NAN;
        let nees = [
            vec![1.0, 2.0, 1.0, nan, 1.0],
            vec![3.0, nan, 2.0, nan, 4.0],
            vec![2.0, nan, 5.0, 1.0, nan],
        ];
        let a = Anees::new(&nees, 3, 0.95).unwrap();
        assert_eq!(a.count, [3, 1, 3, 1, 2]);
        for (k, &n) in a.count.iter().enumerate() {
            assert_eq!(a.bounds[k], chi2_mean_bounds(0.95, 3, n), "step {k}");
        }
    }

    #[test]
    fn reducer_errors() {
        let none: [Vec<f64>; 0] = [];
        assert_eq!(Anees::new(&none, 2, 0.95), Err(ReduceError::NoRuns));
        assert_eq!(PooledAnis::new(&none, 2, 0.95), Err(ReduceError::NoRuns));
        let ragged = [vec![1.0, 2.0], vec![1.0, 2.0], vec![1.0]];
        assert_eq!(
            Anees::new(&ragged, 2, 0.95),
            Err(ReduceError::LengthMismatch {
                run: 2,
                len: 1,
                expected: 2
            })
        );
        // Pooling accepts runs with different numbers of updates.
        assert_eq!(PooledAnis::new(&ragged, 2, 0.95).unwrap().count, 5);
        assert_eq!(Anees::new(&ragged, 0, 0.95), Err(ReduceError::ZeroDof));
        assert_eq!(
            Anees::new(&ragged[..2], 1, 1.0),
            Err(ReduceError::InvalidConfidence(1.0))
        );
        assert!(matches!(
            PooledAnis::new(&ragged, 1, f64::NAN),
            Err(ReduceError::InvalidConfidence(c)) if c.is_nan()
        ));
        assert_eq!(
            Anees::new(&[[f64::NAN], [f64::NAN]], 1, 0.95),
            Err(ReduceError::NoFiniteSamples { non_finite: 2 })
        );
        assert_eq!(
            Anees::new(&[Vec::<f64>::new()], 1, 0.95),
            Err(ReduceError::NoFiniteSamples { non_finite: 0 })
        );

        let rms_ragged = [vec![[1.0]], vec![]];
        assert_eq!(
            Rms::new(&rms_ragged),
            Err(ReduceError::LengthMismatch {
                run: 1,
                len: 0,
                expected: 1
            })
        );
        let rms_components = [vec![vec![1.0, 2.0]], vec![vec![1.0]]];
        assert_eq!(
            Rms::new(&rms_components),
            Err(ReduceError::ComponentMismatch {
                run: 1,
                step: 0,
                len: 1,
                expected: 2
            })
        );
        let none: [Vec<[f64; 1]>; 0] = [];
        assert_eq!(Rms::new(&none), Err(ReduceError::NoRuns));
        assert_eq!(
            ReduceError::LengthMismatch {
                run: 2,
                len: 1,
                expected: 2
            }
            .to_string(),
            "run 2 has 1 samples, but run 0 has 2"
        );
    }

    #[test]
    fn pooled_anis_by_hand() {
        let nis = [vec![1.0, 2.0, 3.0], vec![6.0], vec![f64::NAN, 3.0]];
        let p = PooledAnis::new(&nis, 1, 0.95).unwrap();
        assert_eq!((p.runs, p.count, p.non_finite), (3, 5, 1));
        assert_eq!(p.mean, 3.0);
        assert_eq!(p.bounds, chi2_mean_bounds(0.95, 1, 5));
        // χ²(5) 97.5 % quantile 12.833 → upper bound 2.567 < 3.
        assert!((p.bounds.1 - 12.8325 / 5.0).abs() < 1e-3);
        assert!(!p.inside);
    }

    #[test]
    fn rms_by_hand_with_a_non_finite_component() {
        // Two runs, three steps, two components.
        let errors = [
            vec![[3.0, 0.0], [1.0, 1.0], [0.0, f64::NAN]],
            vec![[-4.0, 0.0], [-1.0, 1.0], [2.0, f64::NAN]],
        ];
        let r = Rms::new(&errors).unwrap();
        assert_eq!((r.runs, r.components, r.non_finite), (2, 2, 2));
        assert_eq!(r.per_step[0], [12.5f64.sqrt(), 0.0]);
        assert_eq!(r.per_step[1], [1.0, 1.0]);
        assert_eq!(r.per_step[2][0], 2.0f64.sqrt());
        assert!(r.per_step[2][1].is_nan());
        assert_eq!(r.per_step_norm[1], 2.0f64.sqrt());
        assert!(r.per_step_norm[2].is_nan());
        // Component 0: (9 + 16 + 1 + 1 + 0 + 4) / 6; component 1: (0 + 0 + 1 + 1) / 4.
        assert!((r.overall[0] - (31.0f64 / 6.0).sqrt()).abs() < 1e-12);
        assert!((r.overall[1] - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((r.overall_norm - (31.0 / 6.0 + 0.5f64).sqrt()).abs() < 1e-12);
        // Scalar errors as one-component samples.
        let scalar = Rms::new(&[vec![[2.0]], vec![[-2.0]]]).unwrap();
        assert_eq!((scalar.per_step[0][0], scalar.overall_norm), (2.0, 2.0));
    }

    /// χ² samples straight from the definition: the reducers' bounds hold for them at
    /// about the nominal rate, and a statistic scaled by 1.5 (overconfidence) fails them.
    #[test]
    fn chi2_samples_sit_inside_their_bounds() {
        let dof = 3;
        let campaign = quiet(50).with_seed(2024).run(|run| {
            let mut rng = ChaCha8Rng::seed_from_u64(run.seed);
            let series: Vec<f64> = (0..200)
                .map(|_| {
                    (0..dof)
                        .map(|_| StandardNormal.sample(&mut rng))
                        .map(|n: f64| n * n)
                        .sum()
                })
                .collect();
            Ok::<_, ()>(series)
        });
        let series = campaign.into_outputs().unwrap();
        let a = Anees::new(&series, dof, 0.95).unwrap();
        assert!(a.fraction_inside > 0.9, "{}", a.fraction_inside);
        // The time average is the mean of 50 × 200 χ²₃ samples: σ = √(2·3 / 10 000) ≈ 0.0245,
        // so 0.1 is 4σ (one seed in ≈ 16 000 would fail), and an error of 1.5× (4.5) fails.
        assert!((a.time_average - 3.0).abs() < 0.1, "{}", a.time_average);
        let pooled = PooledAnis::new(&series, dof, 0.95).unwrap();
        assert!(pooled.inside, "{pooled:?}");

        let inflated: Vec<Vec<f64>> = series
            .iter()
            .map(|s| s.iter().map(|v| 1.5 * v).collect())
            .collect();
        let a = Anees::new(&inflated, dof, 0.95).unwrap();
        assert!(a.fraction_inside < 0.2, "{}", a.fraction_inside);
        assert!(!PooledAnis::new(&inflated, dof, 0.95).unwrap().inside);
    }
}
