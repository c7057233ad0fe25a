//! The framework's error type: every failure is a value, never a panic.

use thiserror::Error;

/// What can go wrong inside an engine step. A step that fails leaves the filter as it was.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum FilterError {
    /// An input, measurement or computed quantity holds NaN or ±∞.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which quantity (e.g. "input u", "measurement z", "predicted state").
        what: &'static str,
        /// The first offending element (row-major for matrices).
        index: usize,
    },
    /// A computed quantity is finite but so large that its squared norm overflows
    /// (entries ≳ 1e154): a diverged step, e.g. after an absurd input. Any further product
    /// with it (a normalisation, `J P Jᵀ`) would overflow, so the step is refused.
    #[error("{what} diverged: its squared norm overflows")]
    Overflow {
        /// Which quantity (e.g. "predicted covariance").
        what: &'static str,
    },
    /// A matrix that must be symmetric positive definite is not (its Cholesky failed).
    #[error("{which} is not positive definite")]
    NotPositiveDefinite {
        /// Which matrix (e.g. "innovation covariance S").
        which: &'static str,
    },
    /// A matrix to be inverted is positive definite only in name: some direction of it is
    /// determined by the others to within round-off, so its inverse amplifies round-off
    /// into the result (an RTS gain along a quaternion's norm, say).
    #[error("{which} at t = {t} s is numerically singular: a direction keeps only {ratio:.1e} of its variance given the others (below {threshold:.0e})")]
    IllConditioned {
        /// Which matrix (e.g. "predicted covariance (smoother)").
        which: &'static str,
        /// The time it belongs to (s).
        t: f64,
        /// The smallest ratio of a variable's variance given the others to its own
        /// variance (1 for uncorrelated variables, 0 for a singular matrix).
        ratio: f64,
        /// The smallest ratio accepted.
        threshold: f64,
    },
    /// A time step that is negative or not finite.
    #[error("invalid time step dt = {dt} s: it must be finite and non-negative")]
    InvalidStep {
        /// The offending step.
        dt: f64,
    },
    /// A measurement or step stamped before the filter's current time.
    #[error("time went backwards: filter is at t = {now} s, got t = {at} s")]
    TimeWentBackwards {
        /// The filter's time.
        now: f64,
        /// The requested time.
        at: f64,
    },
    /// An input outside the process model's domain
    /// ([`crate::Propagator::check_input`]): one its discretisation cannot resolve, e.g. a
    /// rotation of many radians in one step.
    #[error("input outside the model's domain: {what}")]
    InputOutOfDomain {
        /// What is wrong, in words (from the model).
        what: String,
    },
    /// A configuration value outside its domain.
    #[error("invalid configuration: {what}")]
    InvalidConfig {
        /// What is wrong, in words.
        what: String,
    },
}

/// Shorthand for results of engine operations.
pub type Result<T> = std::result::Result<T, FilterError>;

/// Returns `NonFinite { what, index }` for the first non-finite element of `values`.
pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(FilterError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Returns `Overflow { what }` when the squared norm of `values` is not finite (and
/// `NonFinite` first if an entry is): finite values can still be unusable.
///
/// One pass in the common case: a finite sum of squares means every entry is finite.
#[inline(always)]
pub(crate) fn check_no_overflow(what: &'static str, values: &[f64]) -> Result<()> {
    // Four partial sums let the compiler vectorise (a float sum is not reassociated).
    let mut partial = [0.0f64; 4];
    let chunks = values.chunks_exact(4);
    let tail: f64 = chunks.remainder().iter().map(|v| v * v).sum();
    for c in chunks {
        for (s, v) in partial.iter_mut().zip(c) {
            *s += v * v;
        }
    }
    if (partial.iter().sum::<f64>() + tail).is_finite() {
        return Ok(());
    }
    check_finite(what, values)?;
    Err(FilterError::Overflow { what })
}
