//! Forward-mode dual numbers with `N` derivative lanes.
//!
//! `Dual<N>` carries a value and `N` partial derivatives. Seeding the `N` inputs of a model
//! with unit lanes ([`Dual::variable`]) and evaluating it once yields every output's full
//! gradient: the model's Jacobian in one pass.
//!
//! Why our own type rather than `num_dual::DualSVec64`: the lanes are a plain `[f64; N]`
//! (no `Option`, no heap), which the compiler vectorises, so a Jacobian costs several times
//! less (`cargo bench --bench autodiff`; figures in BENCHMARKS.md). `num_dual` stays
//! implemented behind [`Scalar`] and cross-checks this type in the tests.

use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use num_traits::{One, Zero};

use crate::scalar::Scalar;

/// A dual number `re + Σ eps[i] εᵢ` with `εᵢ εⱼ = 0`.
///
/// Laid out lanes first and aligned to 32 bytes, so that every lane vector of a
/// `Dual<16>` is an aligned AVX load rather than one straddling two cache lines.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
pub struct Dual<const N: usize> {
    /// The derivative parts, one per seeded input.
    pub eps: [f64; N],
    /// The value part.
    pub re: f64,
}

impl<const N: usize> Dual<N> {
    /// A constant: value `re`, all derivatives zero.
    #[inline]
    pub const fn constant(re: f64) -> Self {
        Self { re, eps: [0.0; N] }
    }

    /// The `lane`-th independent variable with value `re` (derivative 1 in that lane).
    ///
    /// A `lane` at or past `N` gives a constant.
    #[inline]
    pub fn variable(re: f64, lane: usize) -> Self {
        let mut eps = [0.0; N];
        if lane < N {
            eps[lane] = 1.0;
        }
        Self { re, eps }
    }

    /// Applies the chain rule: value `f`, derivative `df` (the derivative of the outer
    /// function at `self.re`).
    #[inline]
    fn chain(self, f: f64, df: f64) -> Self {
        let mut eps = self.eps;
        for e in &mut eps {
            *e *= df;
        }
        Self { re: f, eps }
    }
}

impl<const N: usize> PartialEq for Dual<N> {
    /// Compares value parts only, consistent with `PartialOrd`.
    fn eq(&self, other: &Self) -> bool {
        self.re == other.re
    }
}

impl<const N: usize> PartialOrd for Dual<N> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        self.re.partial_cmp(&other.re)
    }
}

impl<const N: usize> Zero for Dual<N> {
    #[inline]
    fn zero() -> Self {
        Self::constant(0.0)
    }
    fn is_zero(&self) -> bool {
        self.re == 0.0 && self.eps.iter().all(|e| *e == 0.0)
    }
}

impl<const N: usize> One for Dual<N> {
    #[inline]
    fn one() -> Self {
        Self::constant(1.0)
    }
}

impl<const N: usize> Neg for Dual<N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        self.chain(-self.re, -1.0)
    }
}

impl<const N: usize> Add for Dual<N> {
    type Output = Self;
    #[inline]
    fn add(mut self, rhs: Self) -> Self {
        self += rhs;
        self
    }
}

impl<const N: usize> AddAssign for Dual<N> {
    #[inline]
    fn add_assign(&mut self, rhs: Self) {
        self.re += rhs.re;
        for (a, b) in self.eps.iter_mut().zip(rhs.eps) {
            *a += b;
        }
    }
}

impl<const N: usize> Sub for Dual<N> {
    type Output = Self;
    #[inline]
    fn sub(mut self, rhs: Self) -> Self {
        self -= rhs;
        self
    }
}

impl<const N: usize> SubAssign for Dual<N> {
    #[inline]
    fn sub_assign(&mut self, rhs: Self) {
        self.re -= rhs.re;
        for (a, b) in self.eps.iter_mut().zip(rhs.eps) {
            *a -= b;
        }
    }
}

impl<const N: usize> Mul for Dual<N> {
    type Output = Self;
    #[inline]
    #[allow(clippy::suspicious_arithmetic_impl)] // the product rule adds
    fn mul(self, rhs: Self) -> Self {
        let eps = std::array::from_fn(|i| self.eps[i] * rhs.re + self.re * rhs.eps[i]);
        Self {
            re: self.re * rhs.re,
            eps,
        }
    }
}

impl<const N: usize> MulAssign for Dual<N> {
    #[inline]
    fn mul_assign(&mut self, rhs: Self) {
        *self = *self * rhs;
    }
}

impl<const N: usize> Div for Dual<N> {
    type Output = Self;
    #[inline]
    fn div(self, rhs: Self) -> Self {
        let inv = 1.0 / rhs.re;
        let re = self.re * inv;
        let eps = std::array::from_fn(|i| (self.eps[i] - re * rhs.eps[i]) * inv);
        Self { re, eps }
    }
}

impl<const N: usize> DivAssign for Dual<N> {
    #[inline]
    fn div_assign(&mut self, rhs: Self) {
        *self = *self / rhs;
    }
}

impl<const N: usize> Add<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn add(mut self, rhs: f64) -> Self {
        self.re += rhs;
        self
    }
}

impl<const N: usize> Sub<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn sub(mut self, rhs: f64) -> Self {
        self.re -= rhs;
        self
    }
}

impl<const N: usize> Mul<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn mul(self, rhs: f64) -> Self {
        self.chain(self.re * rhs, rhs)
    }
}

impl<const N: usize> Div<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn div(self, rhs: f64) -> Self {
        let inv = 1.0 / rhs;
        self.chain(self.re * inv, inv)
    }
}

impl<const N: usize> Scalar for Dual<N> {
    #[inline]
    fn from_f64(value: f64) -> Self {
        Self::constant(value)
    }
    #[inline]
    fn re(&self) -> f64 {
        self.re
    }
    fn is_finite(&self) -> bool {
        self.re.is_finite() && self.eps.iter().all(|e| e.is_finite())
    }
    #[inline]
    fn sin(self) -> Self {
        let (s, c) = self.re.sin_cos();
        self.chain(s, c)
    }
    #[inline]
    fn cos(self) -> Self {
        let (s, c) = self.re.sin_cos();
        self.chain(c, -s)
    }
    #[inline]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = self.re.sin_cos();
        (self.chain(s, c), self.chain(c, -s))
    }
    #[inline]
    fn tan(self) -> Self {
        let t = self.re.tan();
        self.chain(t, 1.0 + t * t)
    }
    #[inline]
    fn asin(self) -> Self {
        self.chain(self.re.asin(), 1.0 / (1.0 - self.re * self.re).sqrt())
    }
    #[inline]
    fn acos(self) -> Self {
        self.chain(self.re.acos(), -1.0 / (1.0 - self.re * self.re).sqrt())
    }
    #[inline]
    fn atan(self) -> Self {
        self.chain(self.re.atan(), 1.0 / (1.0 + self.re * self.re))
    }
    #[inline]
    fn atan2(self, x: Self) -> Self {
        // d atan2(y, x) = (x dy - y dx) / (x² + y²)
        let r2 = self.re * self.re + x.re * x.re;
        let (a, b) = (x.re / r2, -self.re / r2);
        let eps = std::array::from_fn(|i| a * self.eps[i] + b * x.eps[i]);
        Self {
            re: self.re.atan2(x.re),
            eps,
        }
    }
    #[inline]
    fn sinh(self) -> Self {
        self.chain(self.re.sinh(), self.re.cosh())
    }
    #[inline]
    fn cosh(self) -> Self {
        self.chain(self.re.cosh(), self.re.sinh())
    }
    #[inline]
    fn tanh(self) -> Self {
        let t = self.re.tanh();
        self.chain(t, 1.0 - t * t)
    }
    #[inline]
    fn sqrt(self) -> Self {
        let s = self.re.sqrt();
        self.chain(s, 0.5 / s)
    }
    #[inline]
    fn cbrt(self) -> Self {
        let c = self.re.cbrt();
        self.chain(c, 1.0 / (3.0 * c * c))
    }
    #[inline]
    fn exp(self) -> Self {
        let e = self.re.exp();
        self.chain(e, e)
    }
    #[inline]
    fn ln(self) -> Self {
        self.chain(self.re.ln(), 1.0 / self.re)
    }
    #[inline]
    fn log10(self) -> Self {
        self.chain(self.re.log10(), 1.0 / (self.re * std::f64::consts::LN_10))
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        if n == 0 {
            return Self::one();
        }
        let p = self.re.powi(n - 1);
        self.chain(p * self.re, f64::from(n) * p)
    }
    #[inline]
    fn powf(self, n: f64) -> Self {
        if n == 0.0 {
            return Self::one();
        }
        let p = self.re.powf(n - 1.0);
        self.chain(p * self.re, n * p)
    }
    #[inline]
    fn abs(self) -> Self {
        if self.re < 0.0 {
            -self
        } else {
            self
        }
    }
}

/// `num_dual`'s vector dual behind the same trait: used to cross-check [`Dual`] and to
/// benchmark the two on the same model.
#[cfg(feature = "num-dual")]
impl<const N: usize> Scalar for num_dual::DualSVec64<N> {
    fn from_f64(value: f64) -> Self {
        num_dual::DualNum::from_re(value)
    }
    fn re(&self) -> f64 {
        self.re
    }
    fn is_finite(&self) -> bool {
        self.re.is_finite()
            && self
                .eps
                .0
                .as_ref()
                .is_none_or(|e| e.iter().all(|v| v.is_finite()))
    }
    fn sin(self) -> Self {
        num_dual::DualNum::sin(&self)
    }
    fn cos(self) -> Self {
        num_dual::DualNum::cos(&self)
    }
    fn sin_cos(self) -> (Self, Self) {
        num_dual::DualNum::sin_cos(&self)
    }
    fn tan(self) -> Self {
        num_dual::DualNum::tan(&self)
    }
    fn asin(self) -> Self {
        num_dual::DualNum::asin(&self)
    }
    fn acos(self) -> Self {
        num_dual::DualNum::acos(&self)
    }
    fn atan(self) -> Self {
        num_dual::DualNum::atan(&self)
    }
    fn atan2(self, x: Self) -> Self {
        num_dual::DualNum::atan2(&self, x)
    }
    fn sinh(self) -> Self {
        num_dual::DualNum::sinh(&self)
    }
    fn cosh(self) -> Self {
        num_dual::DualNum::cosh(&self)
    }
    fn tanh(self) -> Self {
        num_dual::DualNum::tanh(&self)
    }
    fn sqrt(self) -> Self {
        num_dual::DualNum::sqrt(&self)
    }
    fn cbrt(self) -> Self {
        num_dual::DualNum::cbrt(&self)
    }
    fn exp(self) -> Self {
        num_dual::DualNum::exp(&self)
    }
    fn ln(self) -> Self {
        num_dual::DualNum::ln(&self)
    }
    fn log10(self) -> Self {
        num_dual::DualNum::log10(&self)
    }
    fn powi(self, n: i32) -> Self {
        num_dual::DualNum::powi(&self, n)
    }
    fn powf(self, n: f64) -> Self {
        num_dual::DualNum::powf(&self, n)
    }
    fn abs(self) -> Self {
        if self.re < 0.0 {
            -self
        } else {
            self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + b.abs())
    }

    #[test]
    fn elementary_derivatives_match_analytic() {
        let x = 0.37;
        let d = Dual::<1>::variable(x, 0);
        let cases: [(Dual<1>, f64); 14] = [
            (d.sin(), x.cos()),
            (d.cos(), -x.sin()),
            (d.tan(), 1.0 / (x.cos() * x.cos())),
            (d.asin(), 1.0 / (1.0 - x * x).sqrt()),
            (d.acos(), -1.0 / (1.0 - x * x).sqrt()),
            (d.atan(), 1.0 / (1.0 + x * x)),
            (d.sqrt(), 0.5 / x.sqrt()),
            (d.cbrt(), x.powf(-2.0 / 3.0) / 3.0),
            (d.exp(), x.exp()),
            (d.ln(), 1.0 / x),
            (d.powi(3), 3.0 * x * x),
            (d.powf(2.5), 2.5 * x.powf(1.5)),
            (d.tanh(), 1.0 - x.tanh().powi(2)),
            (d.recip(), -1.0 / (x * x)),
        ];
        for (i, (got, want)) in cases.iter().enumerate() {
            assert!(
                close(got.eps[0], *want),
                "case {i}: {} vs {want}",
                got.eps[0]
            );
        }
    }

    #[test]
    fn atan2_gradient_in_both_arguments() {
        let (y, x) = (0.3, -1.2);
        let g = Dual::<2>::variable(y, 0).atan2(Dual::<2>::variable(x, 1));
        let r2 = x * x + y * y;
        assert!(close(g.re, y.atan2(x)));
        assert!(close(g.eps[0], x / r2));
        assert!(close(g.eps[1], -y / r2));
    }

    #[test]
    fn product_and_quotient_rules() {
        let a = Dual::<2>::variable(2.0, 0);
        let b = Dual::<2>::variable(5.0, 1);
        let p = a * b;
        assert_eq!((p.re, p.eps), (10.0, [5.0, 2.0]));
        let q = a / b;
        assert!(close(q.eps[0], 1.0 / 5.0));
        assert!(close(q.eps[1], -2.0 / 25.0));
    }
}
