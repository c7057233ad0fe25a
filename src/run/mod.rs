//! The pipeline above one predict/update, written once for every model: a held input
//! stream and any number of measurement streams merged in time order, an observer, a
//! recorder, and smoothing on the recorder's grid.
//!
//! [`run`] drives any [`Filter`] from its current time to the end of the input grid (or
//! [`RunConfig::until`]):
//!
//! - **Order.** For each input interval `(tₖ, tₖ₊₁]`, the measurements stamped in it are
//!   fused in time order — the filter is propagated to each stamp with the interval's
//!   input, then updated — and the filter is propagated to `tₖ₊₁`. Equal stamps are fused
//!   in the order the streams were given (then by sample index). Measurements stamped at
//!   the filter's start time are fused before the first step. A stamp within
//!   [`RunConfig::time_tolerance`] after a grid time is fused at that grid time.
//! - **Validation, up front.** Every stream's times are finite and strictly increasing and
//!   its values finite, and every stamp lies inside the run's span — or the run refuses to
//!   start with [`RunError::InvalidSample`] / [`RunError::OutOfSpan`], naming the stream
//!   and the sample. Nothing is skipped silently: with [`OutOfSpan::Drop`] the samples
//!   outside the span are left out and counted in [`StreamRecord::dropped`].
//! - **Errors.** A filter error stops the run: [`RunError::Filter`] carries the time, the
//!   stream and sample (or the input step), the cause, and everything recorded until then.
//! - **Recording.** [`Recording`] keeps the estimate and its tangent covariance on the
//!   input grid (every step, every k-th, or the final one only); every stream's
//!   innovations are summarised per stream ([`StreamRecord`]), and kept in full by the
//!   streams themselves ([`Stream::innovations`]).
//! - **Observation.** A [`RunObserver`] hears every predict, update, rejection and error;
//!   its methods default to doing nothing (the argmin shape), so `&mut ()` costs nothing.
//!   [`Timing`] is one observer: the wall time spent in predicts and updates.
//!
//! Smoothing: build the filter recording its history ([`crate::FilterBuilder::smoothing`]),
//! run it, then [`smooth`] returns the smoothed estimates on the record's grid
//! (`smooth(&filter, &record.estimates, tolerance)`).
//!
//! ```
//! use fusekit::run::{run, InputStream, RunConfig, Stream};
//! use fusekit::{Continuous, Euclidean, FilterBuilder, MeasurementModel, ProcessModel, ProcessNoise, Scalar};
//! use nalgebra::{SMatrix, SVector};
//!
//! /// x = [position, velocity], u = [acceleration].
//! #[derive(Clone)]
//! struct Cart;
//! impl ProcessModel<2, 1> for Cart {
//!     fn derivative<S: Scalar>(&self, x: &SVector<S, 2>, u: &SVector<S, 1>, _t: f64) -> SVector<S, 2> {
//!         SVector::<S, 2>::new(x[1], u[0])
//!     }
//! }
//! struct Position;
//! impl MeasurementModel<2, 1> for Position {
//!     fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> { SVector::<S, 1>::new(x[0]) }
//!     fn noise(&self) -> SMatrix<f64, 1, 1> { SMatrix::<f64, 1, 1>::new(0.01) }
//! }
//!
//! // 1 s of a constant push sampled at 100 Hz, positions at 10 Hz.
//! let times: Vec<f64> = (0..=100).map(|k| k as f64 * 0.01).collect();
//! let inputs = InputStream::zero_order_hold(&times, &vec![SVector::<f64, 1>::new(1.0); 101]).unwrap();
//! let stamps: Vec<f64> = (1..=10).map(|k| k as f64 * 0.1).collect();
//! let z = stamps.iter().map(|t| SVector::<f64, 1>::new(0.5 * t * t)).collect();
//! let mut position = Stream::new("position", Position, stamps, z).unwrap();
//!
//! let mut filter = FilterBuilder::new(Continuous::new(Cart), Euclidean)
//!     .initial(SVector::zeros(), SMatrix::<f64, 2, 2>::identity())
//!     .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(1e-4)))
//!     .build_named("ukf")
//!     .unwrap();
//! let record = run(&mut filter, &inputs, &mut [&mut position], &RunConfig::default(), &mut ()).unwrap();
//! assert_eq!(record.estimates.len(), 101); // the start and every step
//! assert_eq!(record.streams[0].innovations.len(), 10);
//! assert!((record.estimates[100].x[0] - 0.5).abs() < 0.05);
//! ```

mod iterated;
mod observer;
mod stream;

pub use iterated::{iterated_smooth, IteratedSmoothed, IteratedSmoothing, Stop};
pub use observer::{RunObserver, Timing};
pub use stream::{InputStream, MeasurementSource, Stream};

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::engine::{Filter, SmoothedEstimate, Smoother};
use crate::error::FilterError;

/// One recorded estimate: the state and its covariance in the model's tangent space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate<const N: usize, const D: usize> {
    /// Time (s).
    pub t: f64,
    /// The state estimate (ambient coordinates).
    pub x: SVector<f64, N>,
    /// Its covariance in the tangent space (`D×D`, whatever the engine).
    pub p: SMatrix<f64, D, D>,
}

impl<const N: usize, const D: usize> Estimate<N, D> {
    /// `filter`'s estimate and tangent covariance at its time.
    pub fn now<F: Filter<N, D, U>, const U: usize>(filter: &F) -> Self {
        Estimate {
            t: filter.time(),
            x: filter.estimate(),
            p: filter.covariance(),
        }
    }
}

/// Which estimates a run keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Recording {
    /// The start, every `k`-th input step, and the last step (`Every(1)`: the whole grid).
    /// The start's estimate is the filter as the run found it, before the measurements
    /// stamped at the start; every later one includes the measurements stamped at its time.
    Every(usize),
    /// The last estimate only: the filtering's own cost, for long runs and benchmarks.
    Final,
}

impl Default for Recording {
    fn default() -> Self {
        Recording::Every(1)
    }
}

/// What to do with measurements stamped outside the run's span.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum OutOfSpan {
    /// Refuse to run ([`RunError::OutOfSpan`] names the first such sample).
    #[default]
    Refuse,
    /// Leave them out, counted in [`StreamRecord::dropped`].
    Drop,
}

/// The runner's options.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct RunConfig {
    /// Which estimates to keep.
    pub recording: Recording,
    /// Measurements outside the span.
    pub out_of_span: OutOfSpan,
    /// Stamps within this many seconds of a grid time (or of the span's ends) count as
    /// that time: logs written with decimal stamps (0.30000000000000004) stay on their grid.
    pub time_tolerance: f64,
    /// Stop at this time (a grid time, within the tolerance) instead of the grid's end.
    pub until: Option<f64>,
}

with_setters!(RunConfig {
    /// The same configuration with [`RunConfig::recording`] set.
    with_recording => recording: Recording,
    /// The same configuration with [`RunConfig::out_of_span`] set.
    with_out_of_span => out_of_span: OutOfSpan,
    /// The same configuration with [`RunConfig::time_tolerance`] set.
    with_time_tolerance => time_tolerance: f64,
    /// The same configuration with [`RunConfig::until`] set.
    with_until => until: Option<f64>,
});

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            recording: Recording::default(),
            out_of_span: OutOfSpan::default(),
            time_tolerance: 1e-9,
            until: None,
        }
    }
}

/// One measurement update, as the runner records it (the full [`crate::Innovation`] stays
/// with its [`Stream`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InnovationSummary {
    /// Time of the update (s).
    pub t: f64,
    /// The sample's index in its stream.
    pub index: usize,
    /// Its normalised innovation squared.
    pub nis: f64,
    /// False when the gate rejected it.
    pub accepted: bool,
}

/// What a run did with one stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamRecord {
    /// The stream's name.
    pub name: String,
    /// The measurement size.
    pub dof: usize,
    /// Every update, in time order.
    pub innovations: Vec<InnovationSummary>,
    /// Samples left out for lying outside the span ([`OutOfSpan::Drop`]).
    pub dropped: usize,
}

impl StreamRecord {
    /// The NIS of every accepted update, in order (what [`crate::montecarlo::PooledAnis`]
    /// pools over runs).
    pub fn accepted_nis(&self) -> Vec<f64> {
        self.innovations
            .iter()
            .filter(|i| i.accepted)
            .map(|i| i.nis)
            .collect()
    }

    /// Updates the gate rejected.
    pub fn rejected(&self) -> usize {
        self.innovations.iter().filter(|i| !i.accepted).count()
    }
}

/// What a run produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord<const N: usize, const D: usize> {
    /// The recorded estimates, oldest first (see [`Recording`]).
    pub estimates: Vec<Estimate<N, D>>,
    /// Per stream, in the order given.
    pub streams: Vec<StreamRecord>,
    /// Input steps taken.
    pub steps: usize,
}

/// Why a run did not start, or stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RunError<const N: usize, const D: usize> {
    /// A sample of a stream (or of the input, stream "input") is malformed.
    #[error("stream {stream:?}, sample {index}: {what}")]
    InvalidSample {
        /// The stream's name.
        stream: String,
        /// The sample's index.
        index: usize,
        /// What is wrong with it.
        what: String,
    },
    /// A measurement stamped outside the run's span ([`OutOfSpan::Refuse`]).
    #[error("stream {stream:?}, sample {index} at t = {t} s lies outside the run's span [{start}, {end}] s ({count} of its samples do)")]
    OutOfSpan {
        /// The stream's name.
        stream: String,
        /// The first such sample.
        index: usize,
        /// Its stamp (s).
        t: f64,
        /// The span's start: the filter's time (s).
        start: f64,
        /// The span's end (s).
        end: f64,
        /// How many of the stream's samples lie outside.
        count: usize,
    },
    /// The filter's time is outside the input grid, or the end before it.
    #[error("the run cannot start: {what}")]
    Span {
        /// What is wrong, in words.
        what: String,
    },
    /// A filter step failed; the run stopped there.
    #[error("at t = {t} s, {}: {source}", at_what(stream, *index))]
    Filter {
        /// The time the failing step started from (s).
        t: f64,
        /// The stream whose update failed, or `None` for a predict.
        stream: Option<String>,
        /// The stream's sample, or the input step of a predict.
        index: usize,
        /// The cause.
        source: FilterError,
        /// What was recorded until then; the filter itself holds its last good estimate
        /// (a failed step leaves it unchanged).
        partial: Box<RunRecord<N, D>>,
    },
}

fn at_what(stream: &Option<String>, index: usize) -> String {
    match stream {
        Some(name) => format!("update of stream {name:?} with sample {index}"),
        None => format!("predict over input step {index}"),
    }
}

impl<const N: usize, const D: usize> From<StreamError> for RunError<N, D> {
    fn from(e: StreamError) -> Self {
        RunError::InvalidSample {
            stream: e.stream,
            index: e.index,
            what: e.what,
        }
    }
}

/// A malformed stream, found when it is built ([`InputStream::new`], [`Stream::new`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("stream {stream:?}, sample {index}: {what}")]
pub struct StreamError {
    /// The stream's name ("input" for an [`InputStream`]).
    pub stream: String,
    /// The offending sample.
    pub index: usize,
    /// What is wrong with it.
    pub what: String,
}

/// A stream's samples to fuse, after validation: `first..end` of its times.
struct Cursor {
    next: usize,
    end: usize,
    /// The stamp of sample `next`, or +∞ when none is left: read once per fused sample,
    /// so the per-step test needs no call into the stream.
    next_t: f64,
}

impl Cursor {
    fn advance<F, const N: usize, const D: usize, const U: usize>(
        &mut self,
        stream: &dyn MeasurementSource<F, N, D, U>,
    ) {
        self.next += 1;
        self.next_t = Self::stamp(stream, self.next, self.end);
    }

    fn stamp<F, const N: usize, const D: usize, const U: usize>(
        stream: &dyn MeasurementSource<F, N, D, U>,
        index: usize,
        end: usize,
    ) -> f64 {
        if index < end {
            stream.times()[index]
        } else {
            f64::INFINITY
        }
    }
}

/// Drives `filter` over `inputs` from its current time, fusing `streams` in time order
/// (see the [module docs](self) for the order, the validation and the errors).
///
/// The filter must stand inside the input grid; it is advanced to the grid's end (or
/// [`RunConfig::until`]). A filter between two grid times finishes its interval with that
/// interval's input.
pub fn run<F, O, const N: usize, const D: usize, const U: usize>(
    filter: &mut F,
    inputs: &InputStream<U>,
    streams: &mut [&mut dyn MeasurementSource<F, N, D, U>],
    config: &RunConfig,
    observer: &mut O,
) -> Result<RunRecord<N, D>, RunError<N, D>>
where
    F: Filter<N, D, U>,
    O: RunObserver + ?Sized,
{
    let tol = config.time_tolerance;
    if !(tol.is_finite() && tol >= 0.0) {
        return Err(RunError::Span {
            what: format!("time tolerance {tol} s must be finite and non-negative"),
        });
    }
    let grid = inputs.grid();
    let start = filter.time();
    let (first, last) = inputs.span();
    let end = config.until.unwrap_or(last);
    if !(start >= first - tol && start <= last + tol) {
        return Err(RunError::Span {
            what: format!(
                "the filter is at t = {start} s, outside the input grid [{first}, {last}] s"
            ),
        });
    }
    let on_grid = |t: f64| {
        let i = grid.partition_point(|&g| g < t - tol);
        grid.get(i).is_some_and(|&g| (g - t).abs() <= tol)
    };
    if !(end >= start - tol && end <= last + tol && on_grid(end)) {
        return Err(RunError::Span {
            what: format!(
                "the end t = {end} s must be a grid time in [{start}, {last}] s (the filter's time to the grid's end)"
            ),
        });
    }
    // The first interval: the one holding the filter's time (a stamp within the
    // tolerance of a grid time counts as that time).
    let first_step = grid
        .partition_point(|&t| t <= start + tol)
        .saturating_sub(1);
    let last_step = grid.partition_point(|&t| t <= end + tol).saturating_sub(1);

    let mut record = RunRecord {
        estimates: Vec::new(),
        streams: Vec::with_capacity(streams.len()),
        steps: 0,
    };
    let mut cursors = Vec::with_capacity(streams.len());
    for stream in streams.iter() {
        let (cursor, dropped) = validate(&**stream, start, end, config)?;
        record.streams.push(StreamRecord {
            name: stream.name().to_string(),
            dof: stream.dof(),
            innovations: Vec::with_capacity(cursor.end - cursor.next),
            dropped,
        });
        cursors.push(cursor);
    }

    let every = match config.recording {
        Recording::Every(0) => {
            return Err(RunError::Span {
                what: "Recording::Every(0): record every k ≥ 1 steps".into(),
            })
        }
        Recording::Every(k) => {
            record
                .estimates
                .reserve(last_step.saturating_sub(first_step) / k + 2);
            record.estimates.push(Estimate::now(filter));
            Some(k)
        }
        Recording::Final => None,
    };
    observer.on_start(start, end);

    // Measurements at the start time are fused before the first step.
    let u0 = inputs
        .inputs()
        .get(first_step)
        .copied()
        .unwrap_or_else(SVector::zeros);
    if let Err(failure) = fuse_until(
        filter,
        &u0,
        (start, start, first_step),
        tol,
        streams,
        &mut cursors,
        &mut record,
        observer,
    ) {
        return Err(failure.into_error(record, streams));
    }

    for k in first_step..last_step {
        let u = &inputs.inputs()[k];
        let t_next = grid[k + 1];
        if let Err(failure) = fuse_until(
            filter,
            u,
            (t_next, t_next, k),
            tol,
            streams,
            &mut cursors,
            &mut record,
            observer,
        ) {
            return Err(failure.into_error(record, streams));
        }
        let from = filter.time();
        observer.before_predict(from, t_next);
        if let Err(source) = filter.predict_to(u, t_next.max(from)) {
            observer.on_error(&source, from, None, k);
            return Err(stopped_at(record, from, None, k, source));
        }
        observer.on_predict(filter.time());
        record.steps += 1;
        if let Some(every) = every {
            if record.steps % every == 0 || k + 1 == last_step {
                record.estimates.push(Estimate::now(filter));
            }
        }
        observer.on_step(k, filter.time());
    }
    if every.is_none() {
        record.estimates.push(Estimate::now(filter));
    }
    observer.on_finish(filter.time());
    Ok(record)
}

/// Validates a stream against the span: its values finite, its stamps inside
/// `[start, end]` (within the tolerance), or refused / dropped.
fn validate<F, const N: usize, const D: usize, const U: usize>(
    stream: &dyn MeasurementSource<F, N, D, U>,
    start: f64,
    end: f64,
    config: &RunConfig,
) -> Result<(Cursor, usize), RunError<N, D>> {
    let times = stream.times();
    let tol = config.time_tolerance;
    if let Err((index, what)) = stream::check_times(times) {
        return Err(RunError::InvalidSample {
            stream: stream.name().to_string(),
            index,
            what,
        });
    }
    let next = times.partition_point(|&t| t < start - tol);
    let stop = times.partition_point(|&t| t <= end + tol);
    let outside = next + (times.len() - stop);
    if outside > 0 && config.out_of_span == OutOfSpan::Refuse {
        let index = if next > 0 { 0 } else { stop };
        return Err(RunError::OutOfSpan {
            stream: stream.name().to_string(),
            index,
            t: times[index],
            start,
            end,
            count: outside,
        });
    }
    for index in next..stop {
        if let Err(what) = stream.check(index) {
            return Err(RunError::InvalidSample {
                stream: stream.name().to_string(),
                index,
                what,
            });
        }
    }
    let next_t = Cursor::stamp(stream, next, stop);
    Ok((
        Cursor {
            next,
            end: stop,
            next_t,
        },
        outside,
    ))
}

/// Fuses, in time order, every pending measurement stamped up to `limit` (plus the
/// tolerance), each at `min(stamp, at)`: equal stamps in stream order. `step` is the input
/// step whose input drives the predicts to the stamps (named if one of them fails).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fuse_until<F, O, const N: usize, const D: usize, const U: usize>(
    filter: &mut F,
    u: &SVector<f64, U>,
    (limit, at, step): (f64, f64, usize),
    tol: f64,
    streams: &mut [&mut dyn MeasurementSource<F, N, D, U>],
    cursors: &mut [Cursor],
    record: &mut RunRecord<N, D>,
    observer: &mut O,
) -> Result<(), Failure>
where
    F: Filter<N, D, U>,
    O: RunObserver + ?Sized,
{
    loop {
        // The earliest pending stamp; the first stream wins a tie.
        let mut best: Option<(usize, f64)> = None;
        for (s, c) in cursors.iter().enumerate() {
            let t = c.next_t;
            if t <= limit + tol && best.is_none_or(|(_, tb)| t < tb) {
                best = Some((s, t));
            }
        }
        let Some((s, stamp)) = best else {
            return Ok(());
        };
        let index = cursors[s].next;
        cursors[s].advance(&*streams[s]);
        let from = filter.time();
        let target = stamp.min(at).max(from);
        observer.before_predict(from, target);
        if let Err(source) = filter.predict_to(u, target) {
            // The predict to the stamp failed: the input step's, not the update's.
            observer.on_error(&source, from, None, step);
            return Err(Failure {
                t: from,
                stream: None,
                index: step,
                source,
            });
        }
        observer.on_predict(filter.time());
        observer.before_update(s, index, filter.time());
        match streams[s].update(filter, index) {
            Ok(summary) => {
                if summary.accepted {
                    observer.on_update(s, &summary);
                } else {
                    observer.on_reject(s, &summary);
                }
                record.streams[s].innovations.push(summary);
            }
            Err(source) => {
                let t = filter.time();
                observer.on_error(&source, t, Some(s), index);
                return Err(Failure {
                    t,
                    stream: Some(s),
                    index,
                    source,
                });
            }
        }
    }
}

/// A failed filter step inside [`fuse_until`].
struct Failure {
    t: f64,
    stream: Option<usize>,
    index: usize,
    source: FilterError,
}

impl Failure {
    fn into_error<F, const N: usize, const D: usize, const U: usize>(
        self,
        record: RunRecord<N, D>,
        streams: &[&mut dyn MeasurementSource<F, N, D, U>],
    ) -> RunError<N, D> {
        let name = self.stream.map(|s| streams[s].name().to_string());
        stopped_at(record, self.t, name, self.index, self.source)
    }
}

/// The error of a run stopped by `source`, with what was recorded until then (the failed
/// step left the filter as it was: its last good estimate is the filter's own).
fn stopped_at<const N: usize, const D: usize>(
    record: RunRecord<N, D>,
    t: f64,
    stream: Option<String>,
    index: usize,
    source: FilterError,
) -> RunError<N, D> {
    RunError::Filter {
        t,
        stream,
        index,
        source,
        partial: Box::new(record),
    }
}

/// The smoothed estimates of the run `filter` recorded, at the times of `grid` (a run's
/// recorded estimates, [`RunRecord::estimates`]): a smoother also reports the split
/// points of the predicts to measurement stamps between grid times, which are left out.
/// `filter` must have recorded its history ([`Smoother::record_history`]) from the run's
/// start.
///
/// Errors: the smoother's own ([`FilterError::IllConditioned`], …), and
/// [`FilterError::InvalidConfig`] when a grid time has no smoothed estimate (the history
/// was started after the run).
pub fn smooth<F, const N: usize, const D: usize>(
    filter: &F,
    grid: &[Estimate<N, D>],
    time_tolerance: f64,
) -> Result<Vec<Estimate<N, D>>, FilterError>
where
    F: Smoother<N, D>,
{
    on_grid(&filter.smooth()?, grid, time_tolerance)
}

/// The smoothed estimates (a [`Smoother::smooth`]'s or [`iterated_smooth`]'s) at the times
/// of `grid` (a run's recorded estimates): the split points of predicts to measurement
/// stamps between grid times are left out.
///
/// Errors: [`FilterError::InvalidConfig`] when a grid time has no smoothed estimate (the
/// history was started after the run).
pub fn on_grid<const N: usize, const D: usize>(
    smoothed: &[SmoothedEstimate<N, D>],
    grid: &[Estimate<N, D>],
    time_tolerance: f64,
) -> Result<Vec<Estimate<N, D>>, FilterError> {
    let mut out = Vec::with_capacity(grid.len());
    let mut k = 0;
    for e in grid {
        while k < smoothed.len() && smoothed[k].t < e.t - time_tolerance {
            k += 1;
        }
        match smoothed.get(k) {
            Some(s) if (s.t - e.t).abs() <= time_tolerance => out.push(Estimate {
                t: s.t,
                x: s.x,
                p: s.p,
            }),
            _ => {
                return Err(FilterError::InvalidConfig {
                    what: format!(
                        "the smoother has no estimate at t = {} s: record the filter's history from the run's start",
                        e.t
                    ),
                })
            }
        }
    }
    Ok(out)
}
