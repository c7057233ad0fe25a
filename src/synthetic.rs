//! A scalable synthetic model for benchmarks: a chain of `N/2` coupled nonlinear
//! oscillators, so that engines and backends can be timed at any state size `N`.
//!
//! State `x = [θ₀, ω₀, θ₁, ω₁, …]` (`N` even), one input (a common forcing torque `u`):
//!
//! `θ̇ᵢ = ωᵢ`, `ω̇ᵢ = −aᵢ sin θᵢ − c ωᵢ + k [sin(θᵢ₊₁ − θᵢ) + sin(θᵢ₋₁ − θᵢ)] + u`,
//!
//! with `aᵢ = 1 + i/(N/2)` (distinct frequencies), damping `c`, coupling `k` (free ends).
//! Every Jacobian column is dense in its band, and the model is as cheap per state as a
//! real one, so the cost grows with `N` as in a large filter. [`AnglesOf3`] measures three
//! angles spread along the chain.
//!
//! ```
//! use fusekit::synthetic::CoupledOscillators;
//! use fusekit::testing::{check_process_model, Tolerance};
//! use nalgebra::SVector;
//!
//! let model = CoupledOscillators::<8>::default();
//! let x = CoupledOscillators::<8>::initial_state();
//! // Autodiff agrees with finite differences, outputs are finite.
//! check_process_model(&model, &[(x, SVector::<f64, 1>::new(0.1), 0.0)], Tolerance::default())
//!     .unwrap();
//! ```

use nalgebra::{SMatrix, SVector};

use crate::model::{MeasurementModel, ProcessModel};
use crate::scalar::Scalar;

/// `N/2` coupled pendulum-like oscillators (`N` even, at least 6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoupledOscillators<const N: usize> {
    /// Damping `c` (1/s).
    pub damping: f64,
    /// Coupling `k` (1/s²).
    pub coupling: f64,
}

impl<const N: usize> Default for CoupledOscillators<N> {
    fn default() -> Self {
        Self {
            damping: 0.05,
            coupling: 0.5,
        }
    }
}

impl<const N: usize> CoupledOscillators<N> {
    /// A displaced, moving initial state: `θᵢ = 0.3 sin(i)`, `ωᵢ = 0.1 cos(i)`.
    pub fn initial_state() -> SVector<f64, N> {
        SVector::from_fn(|j, _| {
            let i = (j / 2) as f64;
            if j % 2 == 0 {
                0.3 * i.sin()
            } else {
                0.1 * i.cos()
            }
        })
    }

    /// A diagonal initial covariance: 0.1² on angles, 0.05² on rates.
    pub fn initial_covariance() -> SMatrix<f64, N, N> {
        SMatrix::from_fn(|r, c| match (r == c, r % 2) {
            (true, 0) => 0.01,
            (true, _) => 0.0025,
            _ => 0.0,
        })
    }
}

impl<const N: usize> ProcessModel<N, 1> for CoupledOscillators<N> {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, N> {
        const {
            assert!(
                N >= 6 && N.is_multiple_of(2),
                "CoupledOscillators needs an even N ≥ 6"
            )
        };
        let m = N / 2;
        let mut out = SVector::<S, N>::zeros();
        for i in 0..m {
            let theta = x[2 * i];
            let omega = x[2 * i + 1];
            let a = 1.0 + i as f64 / m as f64;
            let mut coupling = S::zero();
            if i + 1 < m {
                coupling += (x[2 * i + 2] - theta).sin();
            }
            if i > 0 {
                coupling += (x[2 * i - 2] - theta).sin();
            }
            out[2 * i] = omega;
            out[2 * i + 1] =
                -theta.sin() * a - omega * self.damping + coupling * self.coupling + u[0];
        }
        out
    }
}

/// Three angles along the chain (first, middle, last oscillator), each with noise σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnglesOf3 {
    /// Standard deviation per angle (rad).
    pub sigma: f64,
}

impl AnglesOf3 {
    /// The state indices measured for a state of size `n`.
    pub fn indices(n: usize) -> [usize; 3] {
        let m = n / 2;
        [0, 2 * (m / 2), 2 * (m - 1)]
    }
}

impl<const N: usize> MeasurementModel<N, 3> for AnglesOf3 {
    fn measure<S: Scalar>(&self, x: &SVector<S, N>) -> SVector<S, 3> {
        const {
            assert!(
                N >= 6 && N.is_multiple_of(2),
                "AnglesOf3 needs an even N ≥ 6"
            )
        };
        let [a, b, c] = Self::indices(N);
        SVector::<S, 3>::new(x[a], x[b], x[c])
    }

    fn noise(&self) -> SMatrix<f64, 3, 3> {
        SMatrix::<f64, 3, 3>::identity() * self.sigma.powi(2)
    }
}
