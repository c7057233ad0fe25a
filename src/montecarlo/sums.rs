//! Running sums of a χ² statistic over runs, for reducers whose memory does not grow with
//! the number of runs: [`StepSums`] (per step of a common grid, for [`StepAverage`]) and
//! [`PooledSums`] (pooled, for [`PooledAverage`]). Each run's series is added as it
//! arrives; two sums over disjoint runs merge. Floating-point addition is not associative,
//! so results equal to the bit need the same order: add (and merge) in run order.

use serde::{Deserialize, Serialize};

use super::{PooledAverage, ReduceError, StepAverage};

/// Per-step sums of a statistic over runs: what [`StepAverage`] rests on.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSums {
    /// Runs added.
    pub runs: usize,
    /// Sum of the finite values at each step.
    pub sum: Vec<f64>,
    /// Finite values at each step.
    pub count: Vec<usize>,
    /// Non-finite values skipped, over all runs and steps.
    pub non_finite: usize,
}

impl StepSums {
    /// No runs yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one run's series; the first run fixes the grid's length.
    ///
    /// Errors: [`ReduceError::LengthMismatch`] for a series of another length (nothing is
    /// added).
    pub fn add(&mut self, series: &[f64]) -> Result<(), ReduceError> {
        if self.runs == 0 {
            self.sum = vec![0.0; series.len()];
            self.count = vec![0; series.len()];
        } else if series.len() != self.sum.len() {
            return Err(ReduceError::LengthMismatch {
                run: self.runs,
                len: series.len(),
                expected: self.sum.len(),
            });
        }
        for (k, &value) in series.iter().enumerate() {
            if value.is_finite() {
                self.sum[k] += value;
                self.count[k] += 1;
            } else {
                self.non_finite += 1;
            }
        }
        self.runs += 1;
        Ok(())
    }

    /// Adds the runs summed in `later` (runs after this one's).
    ///
    /// Errors: [`ReduceError::LengthMismatch`] for another grid (nothing is added).
    pub fn merge(&mut self, later: &StepSums) -> Result<(), ReduceError> {
        if later.runs == 0 {
            return Ok(());
        }
        if self.runs == 0 {
            *self = later.clone();
            return Ok(());
        }
        if later.sum.len() != self.sum.len() {
            return Err(ReduceError::LengthMismatch {
                run: self.runs,
                len: later.sum.len(),
                expected: self.sum.len(),
            });
        }
        for (s, l) in self.sum.iter_mut().zip(&later.sum) {
            *s += l;
        }
        for (c, l) in self.count.iter_mut().zip(&later.count) {
            *c += l;
        }
        self.non_finite += later.non_finite;
        self.runs += later.runs;
        Ok(())
    }

    /// The average over the runs at each step ([`StepAverage::from_sums`]).
    pub fn average(&self, dof: usize, confidence: f64) -> Result<StepAverage, ReduceError> {
        StepAverage::from_sums(self, dof, confidence)
    }
}

/// Pooled sums of a statistic over runs: what [`PooledAverage`] rests on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PooledSums {
    /// Runs added.
    pub runs: usize,
    /// Sum of the finite values.
    pub sum: f64,
    /// Finite values.
    pub count: usize,
    /// Non-finite values skipped.
    pub non_finite: usize,
}

impl PooledSums {
    /// No runs yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one run's values (of any length).
    pub fn add(&mut self, values: &[f64]) {
        for &value in values {
            if value.is_finite() {
                self.sum += value;
                self.count += 1;
            } else {
                self.non_finite += 1;
            }
        }
        self.runs += 1;
    }

    /// Adds the runs summed in `later` (runs after this one's).
    pub fn merge(&mut self, later: &PooledSums) {
        self.sum += later.sum;
        self.count += later.count;
        self.non_finite += later.non_finite;
        self.runs += later.runs;
    }

    /// The pooled average ([`PooledAverage::from_sums`]).
    pub fn average(&self, dof: usize, confidence: f64) -> Result<PooledAverage, ReduceError> {
        PooledAverage::from_sums(self, dof, confidence)
    }
}
