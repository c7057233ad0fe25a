//! The scalar that model code is generic over.
//!
//! A model written once as `fn f<S: Scalar>(x: &SVector<S, N>) -> SVector<S, M>` evaluates
//! values with `S = f64` and exact Jacobians with `S = Dual<N>` (see [`crate::dual`]).
//! The trait is ours, not a re-export of `nalgebra::RealField` or `num_dual::DualNum`, so the
//! bounds model code relies on stay stable when those crates change theirs.
//!
//! It covers what nalgebra needs for `SVector`/`SMatrix` arithmetic (`+`, `-`, `*`,
//! products, transposes, `dot`, `cross`), mixed arithmetic with `f64` constants
//! (`x * 2.0`), comparisons (by the value part) and the usual elementary functions.

use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use nalgebra::SVector;
use num_traits::{One, Zero};

/// A real number type that models are generic over: `f64`, or a dual number carrying
/// derivatives.
///
/// Comparisons (`PartialOrd`, `PartialEq`) look at the value part only, so branches in model
/// code take the same path for `f64` and for duals.
pub trait Scalar:
    nalgebra::Scalar
    + Copy
    + PartialOrd
    + Zero
    + One
    + Neg<Output = Self>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + Send
    + Sync
    + 'static
{
    /// A constant (all derivative parts zero).
    fn from_f64(value: f64) -> Self;
    /// The value part.
    fn re(&self) -> f64;
    /// True when the value and every derivative part are finite.
    fn is_finite(&self) -> bool;

    /// Sine.
    fn sin(self) -> Self;
    /// Cosine.
    fn cos(self) -> Self;
    /// Sine and cosine together (cheaper than two calls for duals).
    fn sin_cos(self) -> (Self, Self) {
        (self.sin(), self.cos())
    }
    /// Tangent.
    fn tan(self) -> Self;
    /// Arc sine.
    fn asin(self) -> Self;
    /// Arc cosine.
    fn acos(self) -> Self;
    /// Arc tangent.
    fn atan(self) -> Self;
    /// Four-quadrant arc tangent of `self / x`.
    fn atan2(self, x: Self) -> Self;
    /// Hyperbolic sine.
    fn sinh(self) -> Self;
    /// Hyperbolic cosine.
    fn cosh(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Cube root.
    fn cbrt(self) -> Self;
    /// Exponential.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Base-10 logarithm.
    fn log10(self) -> Self;
    /// Integer power.
    fn powi(self, n: i32) -> Self;
    /// Real power with a constant exponent.
    fn powf(self, n: f64) -> Self;
    /// Absolute value (derivative sign taken from the value part).
    fn abs(self) -> Self;
    /// Reciprocal `1 / self`.
    fn recip(self) -> Self {
        Self::one() / self
    }
    /// `sqrt(self² + other²)` without needless overflow.
    fn hypot(self, other: Self) -> Self {
        let (a, b) = (self.abs(), other.abs());
        let (big, small) = if a >= b { (a, b) } else { (b, a) };
        if big.re() == 0.0 {
            return big;
        }
        let r = small / big;
        big * (r * r + 1.0).sqrt()
    }
    /// The larger of two values (by value part).
    fn max(self, other: Self) -> Self {
        if self >= other {
            self
        } else {
            other
        }
    }
    /// The smaller of two values (by value part).
    fn min(self, other: Self) -> Self {
        if self <= other {
            self
        } else {
            other
        }
    }
}

impl Scalar for f64 {
    #[inline]
    fn from_f64(value: f64) -> Self {
        value
    }
    #[inline]
    fn re(&self) -> f64 {
        *self
    }
    #[inline]
    fn is_finite(&self) -> bool {
        f64::is_finite(*self)
    }
    #[inline]
    fn sin(self) -> Self {
        f64::sin(self)
    }
    #[inline]
    fn cos(self) -> Self {
        f64::cos(self)
    }
    #[inline]
    fn sin_cos(self) -> (Self, Self) {
        f64::sin_cos(self)
    }
    #[inline]
    fn tan(self) -> Self {
        f64::tan(self)
    }
    #[inline]
    fn asin(self) -> Self {
        f64::asin(self)
    }
    #[inline]
    fn acos(self) -> Self {
        f64::acos(self)
    }
    #[inline]
    fn atan(self) -> Self {
        f64::atan(self)
    }
    #[inline]
    fn atan2(self, x: Self) -> Self {
        f64::atan2(self, x)
    }
    #[inline]
    fn sinh(self) -> Self {
        f64::sinh(self)
    }
    #[inline]
    fn cosh(self) -> Self {
        f64::cosh(self)
    }
    #[inline]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn cbrt(self) -> Self {
        f64::cbrt(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline]
    fn log10(self) -> Self {
        f64::log10(self)
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        f64::powi(self, n)
    }
    #[inline]
    fn powf(self, n: f64) -> Self {
        f64::powf(self, n)
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline]
    fn recip(self) -> Self {
        f64::recip(self)
    }
    #[inline]
    fn hypot(self, other: Self) -> Self {
        f64::hypot(self, other)
    }
}

/// Lifts an `f64` vector to constants of scalar `S`.
#[inline(always)]
pub fn lift<S: Scalar, const N: usize>(v: &SVector<f64, N>) -> SVector<S, N> {
    v.map(S::from_f64)
}

/// The value parts of a vector of scalars.
pub fn values<S: Scalar, const N: usize>(v: &SVector<S, N>) -> SVector<f64, N> {
    v.map(|s| s.re())
}

/// Euclidean norm of a vector of scalars (nalgebra's `norm` needs `RealField`).
pub fn norm<S: Scalar, const N: usize>(v: &SVector<S, N>) -> S {
    v.dot(v).sqrt()
}
