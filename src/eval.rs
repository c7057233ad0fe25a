//! Truth evaluation for any state space: errors `truth ⊟ estimate`, NEES in full and per
//! named block of the tangent space, RMS per block — in the plain series the Monte Carlo
//! reducers ([`crate::montecarlo::Anees`], [`crate::montecarlo::Rms`]) take directly.
//! NIS per stream comes with the run: [`crate::run::StreamRecord::accepted_nis`].
//!
//! ```
//! use fusekit::eval::{evaluate, Block};
//! use fusekit::run::Estimate;
//! use fusekit::Euclidean;
//! use nalgebra::{SMatrix, SVector};
//!
//! let blocks = [Block::new("position", 0, 1), Block::new("velocity", 1, 1)];
//! let p = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::<f64, 2>::new(4.0, 1.0));
//! let estimates = [Estimate { t: 0.0, x: SVector::<f64, 2>::new(2.0, 0.5), p }];
//! let truth = [SVector::<f64, 2>::new(0.0, 0.0)];
//! let e = evaluate(&Euclidean, &truth, &estimates, &blocks).unwrap();
//! assert_eq!(e.errors[0].as_slice(), &[-2.0, -0.5]); // truth ⊟ estimate
//! assert!((e.nees[0] - (1.0 + 0.25)).abs() < 1e-12);
//! assert!((e.block_nees[0][0] - 1.0).abs() < 1e-12);
//! assert!((e.rms[1][0] - 0.5).abs() < 1e-12);
//! // A block outside the tangent space, or reversed, is an error, not a panic.
//! let reversed = Block { name: "bad".into(), range: 2..1 };
//! assert!(evaluate(&Euclidean, &truth, &estimates, &[reversed]).is_err());
//! assert!(evaluate(&Euclidean, &truth, &estimates, &[Block::new("bad", 1, 2)]).is_err());
//! ```

use std::ops::Range;

use nalgebra::{DMatrix, DVector, SVector};
use serde::{Deserialize, Serialize};

use crate::manifold::StateSpace;
use crate::run::Estimate;
use crate::stats::nees;

/// A named block of tangent coordinates (`start..start + len`): "attitude", "gyro bias".
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Block {
    /// Its name.
    pub name: String,
    /// Its tangent coordinates.
    pub range: Range<usize>,
}

impl Block {
    /// The block `name` of `len` tangent coordinates from `start`.
    pub fn new(name: impl Into<String>, start: usize, len: usize) -> Self {
        Self {
            name: name.into(),
            range: start..start + len,
        }
    }

    /// Its size (the block NEES's degrees of freedom).
    pub fn len(&self) -> usize {
        self.range.len()
    }

    /// True for an empty block.
    pub fn is_empty(&self) -> bool {
        self.range.is_empty()
    }
}

/// Why a run could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// Not one true state per estimate.
    #[error("{estimates} estimates for {truth} true states")]
    Length {
        /// Estimates given.
        estimates: usize,
        /// True states given.
        truth: usize,
    },
    /// A block reaches past the tangent space, or ends before it starts.
    #[error(
        "block {name:?} ({start}..{end}) is not a range of the {dim}-dimensional tangent space"
    )]
    Block {
        /// The block's name.
        name: String,
        /// Its first coordinate.
        start: usize,
        /// One past its last.
        end: usize,
        /// The tangent size.
        dim: usize,
    },
}

/// A run scored against its truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation<const D: usize> {
    /// The estimates' times (s).
    pub times: Vec<f64>,
    /// `truth ⊟ estimate` at each time (tangent coordinates).
    pub errors: Vec<SVector<f64, D>>,
    /// The full NEES (`D` dof) at each time; NaN where the covariance is not positive
    /// definite (counted, never folded in, by the reducers).
    pub nees: Vec<f64>,
    /// `[block][step]`: each block's own NEES (its size in dof).
    pub block_nees: Vec<Vec<f64>>,
    /// `[block][component]`: the RMS over time of each component's error.
    pub rms: Vec<Vec<f64>>,
    /// The blocks, as given.
    pub blocks: Vec<Block>,
}

impl<const D: usize> Evaluation<D> {
    /// `[step][component]` errors of block `b`: one run's series for
    /// [`crate::montecarlo::Rms`].
    pub fn block_errors(&self, b: usize) -> Vec<Vec<f64>> {
        let range = self.blocks[b].range.clone();
        self.errors
            .iter()
            .map(|e| e.as_slice()[range.clone()].to_vec())
            .collect()
    }

    /// The time average of each block's NEES over its finite values (NaN for none): a block
    /// near its size with the full NEES far above `D` puts the excess in the
    /// cross-covariances.
    pub fn block_nees_means(&self) -> Vec<f64> {
        self.block_nees.iter().map(|s| finite_mean(s)).collect()
    }

    /// The time average of the full NEES over its finite values.
    pub fn nees_mean(&self) -> f64 {
        finite_mean(&self.nees)
    }
}

fn finite_mean(values: &[f64]) -> f64 {
    let (sum, n) = values
        .iter()
        .filter(|v| v.is_finite())
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// Scores `estimates` against `truth` (one true state per estimate, same order) in
/// `space`, with the block NEES and RMS of `blocks`.
pub fn evaluate<Sp, const N: usize, const D: usize>(
    space: &Sp,
    truth: &[SVector<f64, N>],
    estimates: &[Estimate<N, D>],
    blocks: &[Block],
) -> Result<Evaluation<D>, EvalError>
where
    Sp: StateSpace<N, D> + ?Sized,
{
    if truth.len() != estimates.len() {
        return Err(EvalError::Length {
            estimates: estimates.len(),
            truth: truth.len(),
        });
    }
    if let Some(b) = blocks
        .iter()
        .find(|b| b.range.end > D || b.range.start > b.range.end)
    {
        return Err(EvalError::Block {
            name: b.name.clone(),
            start: b.range.start,
            end: b.range.end,
            dim: D,
        });
    }
    let mut out = Evaluation {
        times: Vec::with_capacity(estimates.len()),
        errors: Vec::with_capacity(estimates.len()),
        nees: Vec::with_capacity(estimates.len()),
        block_nees: vec![Vec::with_capacity(estimates.len()); blocks.len()],
        rms: Vec::with_capacity(blocks.len()),
        blocks: blocks.to_vec(),
    };
    for (x, e) in truth.iter().zip(estimates) {
        let error: SVector<f64, D> = space.minus(x, &e.x);
        for (b, series) in blocks.iter().zip(out.block_nees.iter_mut()) {
            let r = b.range.clone();
            let d = DVector::from_column_slice(&error.as_slice()[r.clone()]);
            let p = DMatrix::from_fn(r.len(), r.len(), |i, j| e.p[(r.start + i, r.start + j)]);
            let v = p
                .cholesky()
                .map(|c| d.dot(&c.solve(&d)))
                .unwrap_or(f64::NAN);
            series.push(v);
        }
        out.nees.push(nees(&error, &e.p).unwrap_or(f64::NAN));
        out.times.push(e.t);
        out.errors.push(error);
    }
    for b in blocks {
        let rms = b
            .range
            .clone()
            .map(|c| {
                let values: Vec<f64> = out.errors.iter().map(|e| e[c] * e[c]).collect();
                finite_mean(&values).sqrt()
            })
            .collect();
        out.rms.push(rms);
    }
    Ok(out)
}
