//! Process and measurement models, written once over a generic [`Scalar`].
//!
//! Users implement [`ProcessModel`] (continuous time, `ẋ = f(x, u, t)`) or
//! [`DiscreteProcessModel`] (`x⁺ = φ(x, u, t, Δt)`), and [`MeasurementModel`] (`z = h(x) + v`).
//! Engines consume a [`Propagator`]: [`Continuous`] discretises a continuous model (RK4 by
//! default, Euler as an option) and says which map the transition matrix is the Jacobian
//! of; [`Discrete`] wraps a model that is already discrete.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::scalar::Scalar;

/// A continuous-time process model `ẋ = f(x, u, t)` with state size `N` and input size `U`.
///
/// ```
/// use fusekit::{ProcessModel, Scalar};
/// use nalgebra::SVector;
///
/// /// A pendulum: x = [angle, rate], u = [torque].
/// struct Pendulum { g_over_l: f64 }
///
/// impl ProcessModel<2, 1> for Pendulum {
///     fn derivative<S: Scalar>(&self, x: &SVector<S, 2>, u: &SVector<S, 1>, _t: f64) -> SVector<S, 2> {
///         SVector::<S, 2>::new(x[1], -x[0].sin() * self.g_over_l + u[0])
///     }
/// }
/// # let f = Pendulum { g_over_l: 9.81 }.derivative(&SVector::<f64, 2>::new(0.1, 0.0), &SVector::<f64, 1>::zeros(), 0.0);
/// # assert!((f[1] + 9.81 * 0.1f64.sin()).abs() < 1e-15);
/// ```
///
/// Speed: the engines run the model's `Dual<N>` Jacobian pass and its f64 RK4 steps
/// inside a SIMD-dispatched region (AVX2 where the CPU has it, the same bits either way).
/// A `derivative` (and the helpers it calls) that the compiler inlines there runs its dual
/// lanes four wide: mark it `#[inline(always)]` when it is the hot path, since a call
/// the compiler keeps out of line runs at the baseline width.
pub trait ProcessModel<const N: usize, const U: usize> {
    /// The time derivative of the state.
    fn derivative<S: Scalar>(&self, x: &SVector<S, N>, u: &SVector<S, U>, t: f64) -> SVector<S, N>;

    /// Per-sample variances `W_u(x, t)` of the input noise at state `x` and time `t`, to
    /// use instead of [`crate::ProcessNoise::input`] for the step from `t` (an IMU noisier
    /// under thrust vibration, say); `None` (the default) keeps the fixed `W_u`.
    fn input_noise_at(&self, _x: &SVector<f64, N>, _t: f64) -> Option<SMatrix<f64, U, U>> {
        None
    }

    /// Checks that input `u` held over a step of `dt` lies in the model's domain, where
    /// its discretisation means something; the default accepts every finite input.
    /// Engines call it before every predict and refuse the step with
    /// [`crate::FilterError::InputOutOfDomain`], the filter unchanged.
    fn check_input(&self, _u: &SVector<f64, U>, _dt: f64) -> Result<(), String> {
        Ok(())
    }
}

/// A discrete-time process model `x⁺ = φ(x, u, t, Δt)`.
pub trait DiscreteProcessModel<const N: usize, const U: usize> {
    /// The state after a step `dt` from `t` with input `u`.
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N>;

    /// State- and time-dependent input-noise variances: see
    /// [`ProcessModel::input_noise_at`].
    fn input_noise_at(&self, _x: &SVector<f64, N>, _t: f64) -> Option<SMatrix<f64, U, U>> {
        None
    }

    /// Checks that input `u` held over a step of `dt` lies in the model's domain, where
    /// its discretisation means something; the default accepts every finite input.
    /// Engines call it before every predict and refuse the step with
    /// [`crate::FilterError::InputOutOfDomain`], the filter unchanged.
    fn check_input(&self, _u: &SVector<f64, U>, _dt: f64) -> Result<(), String> {
        Ok(())
    }
}

/// A measurement model `z = h(x) + v`, `v ~ N(0, R)`, with measurement size `M`.
pub trait MeasurementModel<const N: usize, const M: usize> {
    /// The predicted measurement.
    fn measure<S: Scalar>(&self, x: &SVector<S, N>) -> SVector<S, M>;

    /// The measurement noise covariance `R` (the nominal one, when it depends on the
    /// state or the time: see [`MeasurementModel::noise_at`]).
    fn noise(&self) -> SMatrix<f64, M, M>;

    /// The noise covariance `R(x, t)` at state `x` and time `t`: what every engine and
    /// [`crate::sim`] use. The default is [`MeasurementModel::noise`]; override it for
    /// noise that depends on the state or the time (a radar whose range noise grows with
    /// range, a GPS that reports its accuracy per fix, a barometer noisier at high Mach).
    /// Engines evaluate it at the prior estimate `x̄` of the update.
    fn noise_at(&self, _x: &SVector<f64, N>, _t: f64) -> SMatrix<f64, M, M> {
        self.noise()
    }

    /// The innovation `z ⊟ ẑ`. Override it to wrap angles or handle other manifolds.
    fn residual(&self, z: &SVector<f64, M>, predicted: &SVector<f64, M>) -> SVector<f64, M> {
        z - predicted
    }
}

/// How a continuous model is integrated over one step. The input is held constant over
/// the step (zero-order hold, as IMU samples are).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Integrator {
    /// Classical fourth-order Runge–Kutta (the paper's eq. 32).
    #[default]
    Rk4,
    /// Explicit Euler.
    Euler,
}

/// How the state transition matrix Φ of a step is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Transition {
    /// `Φ = I + FΔT`, `F = ∂f/∂x` at the estimate (the paper's eq. 33).
    #[default]
    FirstOrder,
    /// `Φ = I + FΔT + (FΔT)²/2`.
    SecondOrder,
    /// `Φ = exp(FΔT)`.
    Exponential,
    /// The exact Jacobian of the integrator's step (autodiff through RK4).
    ExactStep,
}

/// What engines propagate: a discretised model, plus the map whose Jacobian is the
/// transition matrix.
pub trait Propagator<const N: usize, const U: usize> {
    /// The state at `t + dt`.
    fn propagate<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N>;

    /// The map differentiated for Φ (and for the input Jacobian `G`): `x + f(x, u)Δt` for
    /// the series transitions, the step itself for [`Transition::ExactStep`].
    fn linearization_map<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N>;

    /// How Φ is formed from the Jacobian of [`Propagator::linearization_map`].
    fn transition(&self) -> Transition;

    /// The model's state- and time-dependent input-noise variances, if it has them
    /// ([`ProcessModel::input_noise_at`]).
    fn input_noise_at(&self, _x: &SVector<f64, N>, _t: f64) -> Option<SMatrix<f64, U, U>> {
        None
    }

    /// Checks that input `u` held over a step of `dt` lies in the model's domain, where
    /// its discretisation means something; the default accepts every finite input.
    /// Engines call it before every predict and refuse the step with
    /// [`crate::FilterError::InputOutOfDomain`], the filter unchanged.
    fn check_input(&self, _u: &SVector<f64, U>, _dt: f64) -> Result<(), String> {
        Ok(())
    }

    /// The continuous rate `f(x, u, t)` when the linearisation map is the Euler step
    /// `x + f(x, u, t)Δt` (the series transitions), else `None` (the default).
    ///
    /// Engines in the ambient chart then differentiate `f` alone and form `FΔT` and
    /// `Φ₁ = I + FΔT` in f64: the same bits as differentiating the Euler map, without
    /// carrying the `x +` and `·Δt` through every derivative lane. Engines in a manifold
    /// chart (the error-state EKF, the UKF's input Jacobian) use the same ambient
    /// Jacobians through the chain rule with the chart's own small Jacobians.
    fn linearization_rate<S: Scalar>(
        &self,
        _x: &SVector<S, N>,
        _u: &SVector<S, U>,
        _t: f64,
    ) -> Option<SVector<S, N>> {
        None
    }
}

/// A continuous model discretised by an [`Integrator`], with a [`Transition`] policy.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Continuous<M> {
    /// The continuous-time model.
    pub model: M,
    /// How the state is integrated over a step.
    pub integrator: Integrator,
    /// How Φ is formed.
    pub transition: Transition,
}

impl<M> Continuous<M> {
    /// RK4 state propagation with `Φ = I + FΔT`: the paper's choices.
    pub fn new(model: M) -> Self {
        Self {
            model,
            integrator: Integrator::Rk4,
            transition: Transition::FirstOrder,
        }
    }

    /// The same model with another integrator.
    pub fn with_integrator(mut self, integrator: Integrator) -> Self {
        self.integrator = integrator;
        self
    }

    /// The same model with another transition policy.
    pub fn with_transition(mut self, transition: Transition) -> Self {
        self.transition = transition;
        self
    }
}

/// One RK4 step of `model` with the input held over the step.
#[inline(always)]
pub fn rk4_step<M, S, const N: usize, const U: usize>(
    model: &M,
    x: &SVector<S, N>,
    u: &SVector<S, U>,
    t: f64,
    dt: f64,
) -> SVector<S, N>
where
    M: ProcessModel<N, U> + ?Sized,
    S: Scalar,
{
    let h = S::from_f64(dt);
    let half = S::from_f64(0.5 * dt);
    let k1 = model.derivative(x, u, t);
    let k2 = model.derivative(&(x + k1 * half), u, t + 0.5 * dt);
    let k3 = model.derivative(&(x + k2 * half), u, t + 0.5 * dt);
    let k4 = model.derivative(&(x + k3 * h), u, t + dt);
    x + (k1 + (k2 + k3) * S::from_f64(2.0) + k4) * S::from_f64(dt / 6.0)
}

/// One explicit Euler step `x + f(x, u, t) Δt`.
pub fn euler_step<M, S, const N: usize, const U: usize>(
    model: &M,
    x: &SVector<S, N>,
    u: &SVector<S, U>,
    t: f64,
    dt: f64,
) -> SVector<S, N>
where
    M: ProcessModel<N, U> + ?Sized,
    S: Scalar,
{
    x + model.derivative(x, u, t) * S::from_f64(dt)
}

impl<M: ProcessModel<N, U>, const N: usize, const U: usize> Propagator<N, U> for Continuous<M> {
    #[inline(always)]
    fn propagate<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N> {
        match self.integrator {
            Integrator::Rk4 => rk4_step(&self.model, x, u, t, dt),
            Integrator::Euler => euler_step(&self.model, x, u, t, dt),
        }
    }

    fn linearization_map<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N> {
        match self.transition {
            Transition::ExactStep => self.propagate(x, u, t, dt),
            _ => euler_step(&self.model, x, u, t, dt),
        }
    }

    fn transition(&self) -> Transition {
        self.transition
    }

    fn input_noise_at(&self, x: &SVector<f64, N>, t: f64) -> Option<SMatrix<f64, U, U>> {
        self.model.input_noise_at(x, t)
    }

    fn check_input(&self, u: &SVector<f64, U>, dt: f64) -> Result<(), String> {
        self.model.check_input(u, dt)
    }

    #[inline(always)]
    fn linearization_rate<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
    ) -> Option<SVector<S, N>> {
        match self.transition {
            Transition::ExactStep => None,
            _ => Some(self.model.derivative(x, u, t)),
        }
    }
}

/// A model that is already discrete; Φ is the exact Jacobian of its step.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Discrete<M>(pub M);

impl<M: DiscreteProcessModel<N, U>, const N: usize, const U: usize> Propagator<N, U>
    for Discrete<M>
{
    fn propagate<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N> {
        self.0.step(x, u, t, dt)
    }

    fn linearization_map<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N> {
        self.0.step(x, u, t, dt)
    }

    fn transition(&self) -> Transition {
        Transition::ExactStep
    }

    fn input_noise_at(&self, x: &SVector<f64, N>, t: f64) -> Option<SMatrix<f64, U, U>> {
        self.0.input_noise_at(x, t)
    }

    fn check_input(&self, u: &SVector<f64, U>, dt: f64) -> Result<(), String> {
        self.0.check_input(u, dt)
    }
}
