//! The Kalman filter about a nominal trajectory ([`NominalPass`]): one Gauss–Newton
//! step of the iterated smoother.

use nalgebra::{SMatrix, SVector};

use super::linearize::{measurement_at, step_jacobians};
use super::smoother::PredictRecord;
use super::ProcessNoise;
use super::{CovarianceUpdate, Filter, Gate, Innovation, InputNoiseScaling, KalmanConfig};
use crate::autodiff::jacobian;
use crate::backend::{sparse_sandwich, symmetrize, Backend, NalgebraFixed};
use crate::dual::Dual;
use crate::error::{check_finite, check_no_overflow, FilterError, Result};
use crate::manifold::StateSpace;
use crate::model::{MeasurementModel, Propagator};
use crate::scalar::lift;
use crate::stats::chi2_quantile;

/// One value of the iterated smoother's unknowns: the initial state and each step's
/// process noise, in the order the run predicts.
#[derive(Debug, Clone, PartialEq)]
pub struct Nominal<const N: usize, const D: usize, const U: usize> {
    /// The initial state `x̄₀`.
    pub start: SVector<f64, N>,
    /// The input noise `w̄ⱼ` of every step (the model is driven by `u + w̄ⱼ`); a step past
    /// the end has none.
    pub inputs: Vec<SVector<f64, U>>,
    /// The additive noise of every step as `sⱼ`, `ēⱼ = Qₑⱼ sⱼ` (its range is `Qₑ`'s, and its
    /// cost `sⱼᵀ Qₑⱼ sⱼ` needs no inverse); empty without additive noise.
    pub additive: Vec<SVector<f64, D>>,
}

impl<const N: usize, const D: usize, const U: usize> Nominal<N, D, U> {
    /// No noise from `start`: dead reckoning.
    pub fn dead_reckoning(start: SVector<f64, N>) -> Self {
        Self {
            start,
            inputs: Vec::new(),
            additive: Vec::new(),
        }
    }
}

/// The parts of the nominal cost `J` (see [`NominalPass`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NominalCost {
    /// `‖x̄₀ ⊟ x̂₀‖²_{P₀⁻¹}`.
    pub prior: f64,
    /// `Σ ‖w̄ⱼ‖²_{W⁻¹} + Σ ‖ēⱼ‖²_{Qₑ⁻¹}`.
    pub process: f64,
    /// `Σ ‖zᵢ ⊟ h(x̄ᵢ)‖²_{R⁻¹}` over the fused measurements.
    pub measurements: f64,
}

impl NominalCost {
    /// The whole cost.
    pub fn total(&self) -> f64 {
        self.prior + self.process + self.measurements
    }
}

/// What a pass keeps of one step besides the smoother's [`PredictRecord`] (in `δ`): the
/// nominal state at its start and what maps the smoothed `δ` back to the noise.
#[derive(Debug, Clone)]
pub(crate) struct NominalStep<const N: usize, const D: usize, const U: usize> {
    /// `x̄` at the step's start.
    pub x: SVector<f64, N>,
    /// `G = ∂x⁺/∂u`.
    pub g: SMatrix<f64, D, U>,
    /// The input noise's covariance over the step (`W`, or `W/ΔT` for a density).
    pub w: SMatrix<f64, U, U>,
}

/// The Kalman filter of one Gauss–Newton step of the iterated smoother
/// ([`crate::run::iterated_smooth`]): the run linearised about a *nominal* trajectory.
///
/// The smoother's unknowns are the initial state `x₀` and the process noise of every step
/// — the input noise `w` (`u + w` drives the model) and the additive tangent noise `e`
/// (`x⁺ = f(x, u + w) ⊞ e`). A nominal is one value of them; simulating it gives the
/// nominal trajectory `x̄`, feasible by construction, and its MAP cost
///
/// `J = ‖x̄₀ ⊟ x̂₀‖²_{P₀⁻¹} + Σ ‖w̄ⱼ‖²_{Wⱼ⁻¹} + Σ ‖ēⱼ‖²_{Qₑⱼ⁻¹} + Σ ‖zᵢ ⊟ h(x̄ᵢ)‖²_{Rᵢ⁻¹}`.
///
/// Linearised about `x̄` (`x = x̄ ⊞ δ`), the problem in `δ` is linear-Gaussian,
/// `δⱼ₊₁ = Φⱼ δⱼ + Gⱼ δw + δe`, `zᵢ ⊟ h(x̄ᵢ) = Hᵢ δᵢ + v`, with the noise about the
/// nominal's, `δw ~ N(−w̄ⱼ, Wⱼ)`, `δe ~ N(−ēⱼ, Qₑⱼ)`, and the prior of `δ₀` from `x̂₀`, `P₀`: a Kalman filter in `δ` followed by the RTS smoother and the disturbance
/// smoother solves it exactly — the Gauss–Newton step (Bell 1994, "The iterated Kalman
/// smoother as a Gauss–Newton method"). Parametrising by the noise rather than by the
/// states keeps every iterate on the dynamics (single shooting), so a process noise that
/// reaches only part of the state (an INS's input noise, constant biases) needs no
/// inverse of a singular `Q`.
///
/// As a [`Filter`] it reports `x̄ ⊞ δ` and the covariance of `δ`;
/// [`crate::run::iterated_smooth`] drives it through a run once per Gauss–Newton step.
///
/// Measurements are gated (the policy's or the stream's gate, on the filter's innovation)
/// in the first pass only; every later pass fuses exactly the measurements the first one
/// did, so that all passes minimise one cost.
#[derive(Debug, Clone)]
pub struct NominalPass<P, Sp, const N: usize, const D: usize, const U: usize> {
    propagator: P,
    space: Sp,
    noise: ProcessNoise<U, D>,
    config: KalmanConfig,
    prior: (SVector<f64, N>, SMatrix<f64, D, D>, f64),
    nominal: Nominal<N, D, U>,
    x: SVector<f64, N>,
    delta: SVector<f64, D>,
    p: SMatrix<f64, D, D>,
    t: f64,
    step: usize,
    update: usize,
    decisions: Vec<bool>,
    replay: bool,
    cost: NominalCost,
    records: Vec<PredictRecord<D, D>>,
    steps: Vec<NominalStep<N, D, U>>,
    backend: NalgebraFixed,
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> NominalPass<P, Sp, N, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    /// The pass for prior `x̂₀`, `P₀` (tangent) at `t0`, linearised about dead reckoning
    /// from `x̂₀` until [`NominalPass::restart`] gives another nominal. `config` gives the
    /// gate and the covariance update form.
    ///
    /// Errors: a non-finite `x̂₀`, `P₀` or `t0`, a `P₀` that is not positive semi-definite.
    pub fn new(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, D, D>,
        noise: ProcessNoise<U, D>,
        t0: f64,
        config: KalmanConfig,
    ) -> Result<Self> {
        super::check_start(&x0, &p0, t0)?;
        config.validate()?;
        let mut pass = Self {
            propagator,
            space,
            noise,
            config,
            prior: (x0, p0, t0),
            nominal: Nominal::dead_reckoning(x0),
            x: x0,
            delta: SVector::zeros(),
            p: p0,
            t: t0,
            step: 0,
            update: 0,
            decisions: Vec::new(),
            replay: false,
            cost: NominalCost::default(),
            records: Vec::new(),
            steps: Vec::new(),
            backend: NalgebraFixed,
        };
        pass.restart(Nominal::dead_reckoning(x0))?;
        Ok(pass)
    }

    /// Starts a new pass about `nominal` from the prior's time. After the first pass the
    /// measurements fused are the ones it fused (its gate decisions are replayed).
    ///
    /// Errors: a non-finite start, or one whose difference from the prior has a singular
    /// chart Jacobian (far outside the chart).
    pub fn restart(&mut self, mut nominal: Nominal<N, D, U>) -> Result<()> {
        check_finite("nominal start", nominal.start.as_slice())?;
        self.space.normalize(&mut nominal.start);
        let (x0, p0, t0) = &self.prior;
        // The prior term `r = (x̄₀ ⊞ δ) ⊟ x̂₀ ≈ r̄ + A δ` gives `δ₀ ~ N(−A⁻¹ r̄, A⁻¹ P₀ A⁻ᵀ)`.
        let (r, a) = jacobian(&SVector::<f64, D>::zeros(), |d| {
            let moved = self.space.plus(&lift::<Dual<D>, N>(&nominal.start), d);
            self.space.minus(&moved, &lift::<Dual<D>, N>(x0))
        });
        let a_inv = a.try_inverse().ok_or(FilterError::NotPositiveDefinite {
            which: "chart Jacobian at the nominal start",
        })?;
        self.cost = NominalCost {
            prior: quadratic_form(p0, &r),
            ..NominalCost::default()
        };
        self.delta = -(a_inv * r);
        self.p = symmetrize(&(a_inv * p0 * a_inv.transpose()));
        self.x = nominal.start;
        self.t = *t0;
        self.step = 0;
        self.update = 0;
        self.replay = self.replay || !self.decisions.is_empty();
        self.records.clear();
        self.steps.clear();
        self.nominal = nominal;
        Ok(())
    }

    /// The cost of the nominal the pass has simulated so far (all of it after a run).
    pub fn cost(&self) -> NominalCost {
        self.cost
    }

    /// The nominal the pass runs about.
    pub fn nominal(&self) -> &Nominal<N, D, U> {
        &self.nominal
    }

    /// The nominal state at the pass's time.
    pub fn nominal_state(&self) -> &SVector<f64, N> {
        &self.x
    }

    /// The filter's `δ` and its covariance now (the RTS smoother's last estimate).
    pub(crate) fn last(&self) -> (f64, SVector<f64, D>, SMatrix<f64, D, D>) {
        (self.t, self.delta, self.p)
    }

    /// The recorded steps: the smoother's records in `δ` and the nominal's.
    pub(crate) fn history(&self) -> (&[PredictRecord<D, D>], &[NominalStep<N, D, U>]) {
        (&self.records, &self.steps)
    }

    /// The state space.
    pub fn space(&self) -> &Sp {
        &self.space
    }

    /// Whether the process noise has an additive part (then [`Nominal::additive`] is used).
    pub(crate) fn has_additive_noise(&self) -> bool {
        self.noise.additive_density.is_some() || self.noise.per_step.is_some()
    }

    /// The additive noise covariance of a step of `dt` (`Q_c ΔT + Q_step`), or `None`.
    fn additive_covariance(&self, dt: f64) -> Option<SMatrix<f64, D, D>> {
        let density = self.noise.additive_density.map(|q| q * dt);
        match (density, self.noise.per_step) {
            (None, None) => None,
            (a, b) => Some(a.unwrap_or_else(SMatrix::zeros) + b.unwrap_or_else(SMatrix::zeros)),
        }
    }

    fn predict_step(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        if !super::step_moves::<_, N, U>(&self.propagator, u, dt)? {
            return Ok(());
        }
        let w_bar = self
            .nominal
            .inputs
            .get(self.step)
            .copied()
            .unwrap_or_else(SVector::zeros);
        let driven = u + w_bar;
        check_finite("nominal input", driven.as_slice())?;
        self.propagator
            .check_input(&driven, dt)
            .map_err(|what| FilterError::InputOutOfDomain { what })?;
        let mut x = self.propagator.propagate(&self.x, &driven, self.t, dt);
        let (mut phi, mut g) = (SMatrix::<f64, D, D>::zeros(), SMatrix::<f64, D, U>::zeros());
        step_jacobians(
            &self.propagator,
            &self.space,
            &self.x,
            &driven,
            self.t,
            dt,
            &mut phi,
            &mut g,
        );
        let mut w = match self.propagator.input_noise_at(&self.x, self.t) {
            Some(w) => {
                check_finite("input noise W(x, t)", w.as_slice())?;
                w
            }
            None => self.noise.input.unwrap_or_else(SMatrix::zeros),
        };
        if self.noise.scaling == InputNoiseScaling::Dt {
            w /= dt;
        }
        let mut q = sparse_sandwich(&g, &w);
        let mut process = quadratic_form(&w, &w_bar);
        // The noise about the nominal, `w = w̄ + δw`, has mean `−w̄` in `δw`.
        let mut delta = phi * self.delta - g * w_bar;
        if let Some(qe) = self.additive_covariance(dt) {
            let s = self
                .nominal
                .additive
                .get(self.step)
                .copied()
                .unwrap_or_else(SVector::zeros);
            let e = qe * s;
            x = self.space.plus(&x, &e);
            process += s.dot(&e);
            delta -= e;
            q += qe;
        }
        self.space.normalize(&mut x);
        check_no_overflow("nominal state", x.as_slice())?;
        let mut p = SMatrix::<f64, D, D>::zeros();
        self.backend.propagate(&phi, &self.p, &q, &mut p);
        check_no_overflow("predicted covariance", p.as_slice())?;
        self.records.push(PredictRecord {
            t0: self.t,
            x_filtered: self.delta,
            p_filtered: self.p,
            cross: self.p * phi.transpose(),
            t1: self.t + dt,
            x_predicted: delta,
            p_predicted: p,
        });
        self.steps.push(NominalStep { x: self.x, g, w });
        self.cost.process += process;
        self.x = x;
        self.delta = delta;
        self.p = p;
        self.t += dt;
        self.step += 1;
        Ok(())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> Filter<N, D, U>
    for NominalPass<P, Sp, N, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    fn time(&self) -> f64 {
        self.t
    }

    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        crate::backend::vectorized(
            D * D,
            #[inline(always)]
            || self.predict_step(u, dt),
        )
    }

    fn update_gated<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        gate: Gate,
    ) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>,
    {
        // The residual at the nominal, `y = z ⊟ h(x̄)`, and the filter's innovation in δ.
        let (r, h, y) = measurement_at(model, &self.space, &self.x, self.t, z)?;
        let nu = y - h * self.delta;
        let (ph, s) = self.backend.innovation(&h, &self.p, &r);
        let (nis, gain) =
            self.backend
                .gain(&s, &ph, &nu)
                .ok_or(FilterError::NotPositiveDefinite {
                    which: "innovation covariance S",
                })?;
        let accepted = if self.replay {
            *self
                .decisions
                .get(self.update)
                .ok_or(FilterError::InvalidConfig {
                    what: format!(
                        "a pass fused more measurements than the first ({}); the runs differ",
                        self.decisions.len()
                    ),
                })?
        } else {
            let threshold = match gate {
                Gate::Filter => self.config.gate_probability.map(|p| chi2_quantile(p, M)),
                Gate::Off => None,
                Gate::Nis(threshold) => Some(threshold),
            };
            let accepted = threshold.is_none_or(|th| nis <= th);
            self.decisions.push(accepted);
            accepted
        };
        self.update += 1;
        let record = Innovation {
            t: self.t,
            residual: nu,
            covariance: s,
            nis,
            accepted,
            iterations: 1,
        };
        if !accepted {
            return Ok(record);
        }
        let p = match self.config.update {
            CovarianceUpdate::Joseph => self.backend.joseph(&gain, &h, &self.p, &r),
            CovarianceUpdate::Standard => self.backend.standard(&gain, &ph, &self.p),
        };
        self.cost.measurements += quadratic_form(&r, &y);
        self.delta += gain * nu;
        self.p = symmetrize(&p);
        Ok(record)
    }

    fn estimate(&self) -> SVector<f64, N> {
        let mut x = self.space.plus(&self.x, &self.delta);
        self.space.normalize(&mut x);
        x
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        self.p
    }
}

/// `vᵀ M⁺ v` for a symmetric positive semi-definite `M`: by Cholesky, or, when `M` is
/// singular, through its pseudo-inverse (a noise that reaches only part of its space;
/// the iterated smoother's noise estimates lie in `M`'s range).
pub(crate) fn quadratic_form<const K: usize>(m: &SMatrix<f64, K, K>, v: &SVector<f64, K>) -> f64 {
    if v.iter().all(|x| *x == 0.0) {
        return 0.0;
    }
    match m.cholesky() {
        Some(c) => v.dot(&c.solve(v)),
        None => {
            let eig = nalgebra::DMatrix::from_column_slice(K, K, m.as_slice()).symmetric_eigen();
            let floor = eig.eigenvalues.amax() * K as f64 * f64::EPSILON;
            let proj =
                eig.eigenvectors.transpose() * nalgebra::DVector::from_column_slice(v.as_slice());
            proj.iter()
                .zip(eig.eigenvalues.iter())
                .filter(|(_, l)| **l > floor)
                .map(|(c, l)| c * c / l)
                .sum()
        }
    }
}
