//! Observers of a run: hooks with no-op defaults, and a timing observer.

use std::time::{Duration, Instant};

use super::InnovationSummary;
use crate::error::FilterError;

/// Hears a run as it goes. Every method defaults to doing nothing, so an observer writes
/// only what it needs and `&mut ()` is free (the calls inline away).
///
/// Streams are named by their position in the slice given to [`super::run`].
pub trait RunObserver {
    /// The run starts at `t_start` and will end at `t_end` (s).
    fn on_start(&mut self, _t_start: f64, _t_end: f64) {}
    /// A predict from `t` to `to` is about to run.
    fn before_predict(&mut self, _t: f64, _to: f64) {}
    /// A predict ended; the filter is at `t`.
    fn on_predict(&mut self, _t: f64) {}
    /// An update of `stream` with sample `index` at `t` is about to run.
    fn before_update(&mut self, _stream: usize, _index: usize, _t: f64) {}
    /// An update was fused.
    fn on_update(&mut self, _stream: usize, _innovation: &InnovationSummary) {}
    /// An update was rejected by the gate (the filter is unchanged).
    fn on_reject(&mut self, _stream: usize, _innovation: &InnovationSummary) {}
    /// A filter step failed at `t`: an update of `stream` with sample `index`, or (with
    /// `stream = None`) the predict over input step `index`. The run stops.
    fn on_error(&mut self, _error: &FilterError, _t: f64, _stream: Option<usize>, _index: usize) {}
    /// Input step `k` is done; the filter is at `t` (for progress).
    fn on_step(&mut self, _k: usize, _t: f64) {}
    /// The run ended at `t`.
    fn on_finish(&mut self, _t: f64) {}
}

/// The observer that hears nothing.
impl RunObserver for () {}

impl<O: RunObserver + ?Sized> RunObserver for &mut O {
    fn on_start(&mut self, t_start: f64, t_end: f64) {
        (**self).on_start(t_start, t_end)
    }
    fn before_predict(&mut self, t: f64, to: f64) {
        (**self).before_predict(t, to)
    }
    fn on_predict(&mut self, t: f64) {
        (**self).on_predict(t)
    }
    fn before_update(&mut self, stream: usize, index: usize, t: f64) {
        (**self).before_update(stream, index, t)
    }
    fn on_update(&mut self, stream: usize, innovation: &InnovationSummary) {
        (**self).on_update(stream, innovation)
    }
    fn on_reject(&mut self, stream: usize, innovation: &InnovationSummary) {
        (**self).on_reject(stream, innovation)
    }
    fn on_error(&mut self, error: &FilterError, t: f64, stream: Option<usize>, index: usize) {
        (**self).on_error(error, t, stream, index)
    }
    fn on_step(&mut self, k: usize, t: f64) {
        (**self).on_step(k, t)
    }
    fn on_finish(&mut self, t: f64) {
        (**self).on_finish(t)
    }
}

/// Both observers, the first one first.
impl<A: RunObserver, B: RunObserver> RunObserver for (A, B) {
    fn on_start(&mut self, t_start: f64, t_end: f64) {
        self.0.on_start(t_start, t_end);
        self.1.on_start(t_start, t_end);
    }
    fn before_predict(&mut self, t: f64, to: f64) {
        self.0.before_predict(t, to);
        self.1.before_predict(t, to);
    }
    fn on_predict(&mut self, t: f64) {
        self.0.on_predict(t);
        self.1.on_predict(t);
    }
    fn before_update(&mut self, stream: usize, index: usize, t: f64) {
        self.0.before_update(stream, index, t);
        self.1.before_update(stream, index, t);
    }
    fn on_update(&mut self, stream: usize, innovation: &InnovationSummary) {
        self.0.on_update(stream, innovation);
        self.1.on_update(stream, innovation);
    }
    fn on_reject(&mut self, stream: usize, innovation: &InnovationSummary) {
        self.0.on_reject(stream, innovation);
        self.1.on_reject(stream, innovation);
    }
    fn on_error(&mut self, error: &FilterError, t: f64, stream: Option<usize>, index: usize) {
        self.0.on_error(error, t, stream, index);
        self.1.on_error(error, t, stream, index);
    }
    fn on_step(&mut self, k: usize, t: f64) {
        self.0.on_step(k, t);
        self.1.on_step(k, t);
    }
    fn on_finish(&mut self, t: f64) {
        self.0.on_finish(t);
        self.1.on_finish(t);
    }
}

/// Wall time inside the filter's predicts and updates (the recording and the merge are not
/// counted). Each hook reads the clock, which is not free, so time only runs you want timed.
#[derive(Debug, Clone, Default)]
pub struct Timing {
    /// Time in predicts (input steps and the partial steps to measurement stamps).
    pub predict: Duration,
    /// Time in updates.
    pub update: Duration,
    /// Updates timed.
    pub updates: usize,
    started: Option<Instant>,
}

impl Timing {
    /// Predict plus update time (s).
    pub fn total_s(&self) -> f64 {
        (self.predict + self.update).as_secs_f64()
    }
}

impl RunObserver for Timing {
    fn before_predict(&mut self, _t: f64, _to: f64) {
        self.started = Some(Instant::now());
    }
    fn on_predict(&mut self, _t: f64) {
        if let Some(s) = self.started.take() {
            self.predict += s.elapsed();
        }
    }
    fn before_update(&mut self, _stream: usize, _index: usize, _t: f64) {
        self.started = Some(Instant::now());
    }
    fn on_update(&mut self, _stream: usize, _innovation: &InnovationSummary) {
        if let Some(s) = self.started.take() {
            self.update += s.elapsed();
            self.updates += 1;
        }
    }
    fn on_reject(&mut self, stream: usize, innovation: &InnovationSummary) {
        self.on_update(stream, innovation);
    }
}
