//! The linearised Kalman engine: EKF (additive chart) and error-state EKF (manifold chart).

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::linearize::{measurement_at, process_noise, step_jacobians};
use super::smoother::{
    rts, PredictRecord, SmoothedEstimate, Smoother, MIN_CONDITIONAL_VARIANCE_RATIO,
};
use super::{
    CovarianceUpdate, Filter, Gate, Innovation, IteratedUpdate, KalmanConfig, Normalization,
    ProcessNoise, SetEstimate,
};
use crate::autodiff::jacobian;
use crate::backend::{sparse_sandwich, symmetrize, vectorized, Backend, NalgebraFixed};
use crate::dual::Dual;
use crate::error::{check_finite, check_no_overflow, FilterError, Result};
use crate::manifold::{
    ambient_covariance, chart_jacobian, missing_direction_variance, Euclidean, StateSpace,
};
use crate::model::{MeasurementModel, Propagator};
use crate::scalar::lift;
use crate::stats::chi2_quantile;

/// `(P Hᵀ, S, gain)` of an iterated update at an iterate.
type IterateGain<const K: usize, const M: usize> =
    (SMatrix<f64, K, M>, SMatrix<f64, M, M>, SMatrix<f64, K, M>);

/// A linearised Kalman filter whose covariance lives in chart `C` (`K` coordinates).
///
/// - `P`: the propagator (model + discretisation), `Sp`: the model's state space
///   (`N` ambient, `D` tangent), `U`: the input size.
/// - With `C = Euclidean`, `K = N` this is the classic EKF ([`Ekf`]); with `C = Sp`,
///   `K = D` it is the error-state EKF ([`Eskf`]).
/// - `B`: the covariance-algebra [`Backend`], nalgebra fixed-size by default; pick another
///   with [`Kalman::with_backend`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Kalman<
    P,
    Sp,
    C,
    const N: usize,
    const K: usize,
    const D: usize,
    const U: usize,
    B = NalgebraFixed,
> {
    propagator: P,
    space: Sp,
    chart: C,
    x: SVector<f64, N>,
    p: SMatrix<f64, K, K>,
    t: f64,
    noise: ProcessNoise<U, D>,
    config: KalmanConfig,
    /// χ² gate thresholds by measurement size (0 = not yet computed).
    gate_cache: [f64; 16],
    /// What the smoother needs, when recording.
    history: Option<Vec<PredictRecord<N, K>>>,
    /// The backend's scratch: not serialised, rebuilt on first use.
    #[serde(skip)]
    backend: B,
}

/// The extended Kalman filter on the ambient state (covariance `N×N`).
pub type Ekf<P, Sp, const N: usize, const D: usize, const U: usize, B = NalgebraFixed> =
    Kalman<P, Sp, Euclidean, N, N, D, U, B>;

/// The error-state EKF (covariance `D×D` in the model's tangent space).
pub type Eskf<P, Sp, const N: usize, const D: usize, const U: usize, B = NalgebraFixed> =
    Kalman<P, Sp, Sp, N, D, D, U, B>;

impl<P, Sp, const N: usize, const D: usize, const U: usize> Kalman<P, Sp, Euclidean, N, N, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    /// An EKF starting at `x0` with *tangent* covariance `p0` (`D×D`, like every engine's)
    /// at time `t0`; the filter carries it in the ambient coordinates as
    /// [`ambient_covariance`] writes it (non-singular along the directions the tangent
    /// space does not have, such as a quaternion's norm). For a Euclidean model the two are
    /// the same matrix.
    pub fn ekf(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, D, D>,
        noise: ProcessNoise<U, D>,
        t0: f64,
    ) -> Result<Self> {
        // A non-finite x₀ or P₀ makes the ambient P₀ non-finite: refused by `with_chart`.
        let ambient = ambient_covariance(&space, &x0, &p0);
        Self::with_chart(propagator, space, Euclidean, x0, ambient, noise, t0)
    }

    /// An EKF starting at `x0` with an *ambient* covariance `p0` (`N×N`) given as is: a
    /// reference that states its `P₀` per ambient component (σ per quaternion component,
    /// say).
    ///
    /// A `P₀` with (almost) no variance along a direction the tangent space lacks (a
    /// quaternion's norm; `E P Eᵀ` written from a tangent `P`) is refused with
    /// [`FilterError::IllConditioned`]: no process noise or measurement ever reaches that
    /// direction, so the filter would run, but its RTS smoother would invert a predicted
    /// covariance along it and turn round-off into a large correction.
    /// [`Kalman::ekf`] writes a tangent `P₀` with a variance there.
    pub fn ekf_ambient(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, N, N>,
        noise: ProcessNoise<U, D>,
        t0: f64,
    ) -> Result<Self> {
        check_finite("initial state", x0.as_slice())?;
        check_finite("initial covariance", p0.as_slice())?;
        let ratio = missing_direction_variance(&space, &x0, &p0);
        if ratio < MIN_CONDITIONAL_VARIANCE_RATIO || ratio.is_nan() {
            return Err(FilterError::IllConditioned {
                which: "initial covariance along a direction the state space lacks (give Kalman::ekf a tangent P₀)",
                t: t0,
                ratio,
                threshold: MIN_CONDITIONAL_VARIANCE_RATIO,
            });
        }
        Self::with_chart(propagator, space, Euclidean, x0, p0, noise, t0)
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> Kalman<P, Sp, Sp, N, D, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D> + Clone,
{
    /// An error-state EKF starting at `x0` with tangent covariance `p0` (`D×D`) at `t0`.
    pub fn eskf(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, D, D>,
        noise: ProcessNoise<U, D>,
        t0: f64,
    ) -> Result<Self> {
        let chart = space.clone();
        Self::with_chart(propagator, space, chart, x0, p0, noise, t0)
    }
}

impl<P, Sp, C, const N: usize, const K: usize, const D: usize, const U: usize>
    Kalman<P, Sp, C, N, K, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    C: StateSpace<N, K>,
{
    /// A filter in an explicit chart. Checks that `x0`, `p0` are finite, `p0` is positive
    /// semi-definite enough to factor (`p0 + εI`), and `t0` is finite.
    pub fn with_chart(
        propagator: P,
        space: Sp,
        chart: C,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, K, K>,
        noise: ProcessNoise<U, D>,
        t0: f64,
    ) -> Result<Self> {
        super::check_start(&x0, &p0, t0)?;
        Ok(Self {
            propagator,
            space,
            chart,
            x: x0,
            p: p0,
            t: t0,
            noise,
            config: KalmanConfig::default(),
            gate_cache: [0.0; 16],
            history: None,
            backend: NalgebraFixed,
        })
    }
}

impl<P, Sp, C, const N: usize, const K: usize, const D: usize, const U: usize, B>
    Kalman<P, Sp, C, N, K, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    C: StateSpace<N, K>,
    B: Backend,
{
    /// The same filter (state, covariance, policy, recorded history) with its covariance
    /// algebra on another [`Backend`].
    pub fn with_backend<B2: Backend>(self, backend: B2) -> Kalman<P, Sp, C, N, K, D, U, B2> {
        Kalman {
            propagator: self.propagator,
            space: self.space,
            chart: self.chart,
            x: self.x,
            p: self.p,
            t: self.t,
            noise: self.noise,
            config: self.config,
            gate_cache: self.gate_cache,
            history: self.history,
            backend,
        }
    }

    /// The same filter with another numerical policy.
    pub fn with_config(mut self, config: KalmanConfig) -> Result<Self> {
        config.validate()?;
        self.config = config;
        self.gate_cache = [0.0; 16];
        Ok(self)
    }

    /// The numerical policy in force.
    pub fn config(&self) -> &KalmanConfig {
        &self.config
    }

    /// The covariance in the engine's own chart (`N×N` for the EKF, `D×D` for the ESKF).
    pub fn chart_covariance(&self) -> &SMatrix<f64, K, K> {
        &self.p
    }

    /// The propagator (model) the filter runs.
    pub fn propagator(&self) -> &P {
        &self.propagator
    }

    /// The process noise.
    pub fn noise(&self) -> &ProcessNoise<U, D> {
        &self.noise
    }

    /// [`Filter::predict`]'s work, run inside one SIMD dispatch.
    #[inline(always)]
    fn predict_step(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        if !super::step_moves::<_, N, U>(&self.propagator, u, dt)? {
            return Ok(());
        }
        // Inside `predict`'s dispatch already: no second one for the RK4 step.
        let mut x = self.propagator.propagate(&self.x, u, self.t, dt);
        let (mut phi, mut g) = (SMatrix::<f64, K, K>::zeros(), SMatrix::<f64, K, U>::zeros());
        let (propagator, chart) = (&self.propagator, &self.chart);
        step_jacobians(propagator, chart, &self.x, u, self.t, dt, &mut phi, &mut g);
        let mut q = SMatrix::<f64, K, K>::zeros();
        let w_now = self.propagator.input_noise_at(&self.x, self.t);
        if let Some(w) = &w_now {
            check_finite("input noise W(x, t)", w.as_slice())?;
        }
        let noise = &self.noise;
        process_noise(
            noise,
            w_now.as_ref(),
            &self.space,
            chart,
            &self.x,
            &g,
            dt,
            &mut q,
        );
        let mut p = SMatrix::<f64, K, K>::zeros();
        self.backend.propagate(&phi, &self.p, &q, &mut p);
        check_no_overflow("predicted state", x.as_slice())?;
        check_no_overflow("predicted covariance", p.as_slice())?;
        if self.config.normalization == Normalization::Always {
            self.space.normalize(&mut x);
        }
        if let Some(history) = &mut self.history {
            history.push(PredictRecord {
                t0: self.t,
                x_filtered: self.x,
                p_filtered: self.p,
                cross: self.p * phi.transpose(),
                t1: self.t + dt,
                x_predicted: x,
                p_predicted: p,
            });
        }
        self.x = x;
        self.p = p;
        self.t += dt;
        Ok(())
    }

    /// [`Filter::update`]'s work, run inside one SIMD dispatch.
    #[inline(always)]
    fn update_step<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        gate: Gate,
    ) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>,
    {
        let (r, h, nu) = measurement_at(model, &self.chart, &self.x, self.t, z)?;
        let (ph, s) = self.backend.innovation(&h, &self.p, &r);
        let (nis, gain) =
            self.backend
                .gain(&s, &ph, &nu)
                .ok_or(FilterError::NotPositiveDefinite {
                    which: "innovation covariance S",
                })?;
        let mut record = Innovation {
            t: self.t,
            residual: nu,
            covariance: s,
            nis,
            accepted: true,
            iterations: 1,
        };
        let threshold = match gate {
            Gate::Filter => self.gate_threshold(M),
            Gate::Off => None,
            Gate::Nis(threshold) => Some(threshold),
        };
        if let Some(threshold) = threshold {
            if nis.is_nan() || nis > threshold {
                record.accepted = false;
                return Ok(record);
            }
        }
        let (dx, h, gain, ph) = match self.config.iterated {
            Some(it) if it.max_iterations > 1 => {
                let (dx, h, iterations, formed) =
                    self.iterate(model, z, &r, it, (h, nu, s), gain * nu)?;
                record.iterations = iterations;
                let (ph, gain) = match formed {
                    Some((ph, _, gain)) => (ph, gain),
                    None => {
                        let (ph, s) = self.backend.innovation(&h, &self.p, &r);
                        let (_, gain) = self.backend.gain(&s, &ph, &nu).ok_or(
                            FilterError::NotPositiveDefinite {
                                which: "innovation covariance S at the final iterate",
                            },
                        )?;
                        (ph, gain)
                    }
                };
                (dx, h, gain, ph)
            }
            _ => (gain * nu, h, gain, ph),
        };
        let mut x = self.chart.plus(&self.x, &dx);
        let mut p = match self.config.update {
            CovarianceUpdate::Joseph => self.backend.joseph(&gain, &h, &self.p, &r),
            CovarianceUpdate::Standard => self.backend.standard(&gain, &ph, &self.p),
        };
        if !C::EUCLIDEAN && self.config.reset_covariance {
            // The error is now measured from x⁺ = x̂ ⊞ δ̂: J = ∂[(x̂ ⊞ (δ̂ + ε)) ⊟ x⁺]/∂ε.
            let (_, reset) = jacobian(&SVector::<f64, K>::zeros(), |e| {
                let base = lift::<Dual<K>, N>(&self.x);
                let moved = self.chart.plus(&base, &(lift::<Dual<K>, K>(&dx) + e));
                self.chart.minus(&moved, &lift::<Dual<K>, N>(&x))
            });
            p = self.backend.sandwich(&reset, &p);
        }
        p = symmetrize(&p);
        check_no_overflow("updated state", x.as_slice())?;
        check_no_overflow("updated covariance", p.as_slice())?;
        if self.config.normalization != Normalization::Never {
            self.space.normalize(&mut x);
        }
        self.x = x;
        self.p = p;
        Ok(record)
    }

    /// The iterated update's Gauss–Newton loop ([`IteratedUpdate`]) in the chart at the
    /// prior `x̂`, from the linearisation at `x̂` (`H`, `ν`, `S`) and the EKF's step
    /// `first`: the final correction `δ`, the Jacobian of `h(x̂ ⊞ δ)` at it, the steps
    /// taken, and `(P Hᵀ, S, gain)` at it when the loop formed them (stopping below the
    /// tolerance), which the update then need not form again.
    ///
    /// Every iterate is `δ = P a` (each Gauss–Newton target is `P Hᵀ S⁻¹ y`, and a halved
    /// step stays on the segment), so the prior term of the cost, `δᵀ P⁻¹ δ = aᵀ δ`, needs
    /// no inverse of `P`: a singular `P` (a state known exactly) iterates as the EKF
    /// updates. Without a Cholesky factor of `R` (a constraint) the cost is not defined and
    /// the steps are taken whole.
    #[inline(always)]
    #[allow(clippy::type_complexity)]
    fn iterate<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        it: IteratedUpdate,
        (h, nu, s): (SMatrix<f64, M, K>, SVector<f64, M>, SMatrix<f64, M, M>),
        first: SVector<f64, K>,
    ) -> Result<(
        SVector<f64, K>,
        SMatrix<f64, M, K>,
        u32,
        Option<IterateGain<K, M>>,
    )>
    where
        H: MeasurementModel<N, M>,
    {
        let r_chol = r.cholesky();
        // The cost at `δ = P a` with innovation `ν` there; +∞ where `h` is not finite.
        let cost = |a: &SVector<f64, K>, delta: &SVector<f64, K>, nu: &SVector<f64, M>| {
            r_chol.as_ref().map(|c| nu.dot(&c.solve(nu)) + a.dot(delta))
        };
        // `h(x̂ ⊞ δ)`'s Jacobian in δ and the innovation there, if finite.
        let linearise = |delta: &SVector<f64, K>| {
            let (zhat, h) = jacobian(delta, |d| {
                model.measure(&self.chart.plus(&lift::<Dual<K>, N>(&self.x), d))
            });
            let nu = model.residual(z, &zhat);
            let finite = nu.iter().chain(h.iter()).all(|v| v.is_finite());
            finite.then_some((h, nu))
        };
        // `a` of a Gauss–Newton target `P Hᵀ S⁻¹ y`.
        let weights = |h: &SMatrix<f64, M, K>, s: &SMatrix<f64, M, M>, y: &SVector<f64, M>| {
            s.cholesky().map(|c| h.transpose() * c.solve(y)).ok_or(
                FilterError::NotPositiveDefinite {
                    which: "innovation covariance S (iterated update)",
                },
            )
        };
        let sd = self.p.diagonal().map(|v| v.max(0.0).sqrt());
        let (mut delta, mut a) = (SVector::<f64, K>::zeros(), SVector::<f64, K>::zeros());
        let mut h_at = h;
        let mut cost_at = cost(&a, &delta, &nu);
        let (mut target, mut a_target) = (first, weights(&h, &s, &nu)?);
        let mut iterations = 0;
        // `(P Hᵀ, S, gain)` at the current δ, once formed there (below, after each step).
        let mut gain_at = None;
        loop {
            // A Gauss–Newton step, halved while it raises the cost (or leaves `h`'s
            // domain); one that cannot be made to lower it is not taken.
            let (step, a_step) = (target - delta, a_target - a);
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..=IteratedUpdate::MAX_HALVINGS {
                let (next, a_next) = (delta + step * alpha, a + a_step * alpha);
                if let Some((h_next, nu_next)) = linearise(&next) {
                    let c = cost(&a_next, &next, &nu_next);
                    let lower = match (c, cost_at) {
                        (Some(c), Some(at)) => c <= at,
                        _ => true,
                    };
                    if lower {
                        accepted = Some((next, a_next, h_next, nu_next, c));
                        break;
                    }
                }
                alpha *= 0.5;
            }
            let Some((next, a_next, h_next, nu_next, c)) = accepted else {
                return Ok((delta, h_at, iterations.max(1), gain_at));
            };
            (delta, a, h_at, cost_at) = (next, a_next, h_next, c);
            iterations += 1;
            if iterations >= it.max_iterations {
                return Ok((delta, h_at, iterations, None));
            }
            // The next target: the gain at δ applied to the innovation linearised there. One
            // below the tolerance is not taken (for a linear model, the first step is the
            // EKF's and the second is zero).
            let (ph, s) = self.backend.innovation(&h_at, &self.p, r);
            let y = nu_next + h_at * delta;
            let (_, gain) =
                self.backend
                    .gain(&s, &ph, &y)
                    .ok_or(FilterError::NotPositiveDefinite {
                        which: "innovation covariance S (iterated update)",
                    })?;
            target = gain * y;
            a_target = weights(&h_at, &s, &y)?;
            gain_at = Some((ph, s, gain));
            let moved = (target - delta)
                .iter()
                .zip(sd.iter())
                .map(|(d, s)| if *s > 0.0 { (d / s).abs() } else { 0.0 })
                .fold(0.0, f64::max);
            if moved <= it.tolerance {
                return Ok((delta, h_at, iterations, gain_at));
            }
        }
    }

    fn gate_threshold(&mut self, m: usize) -> Option<f64> {
        let prob = self.config.gate_probability?;
        if m >= self.gate_cache.len() {
            return Some(chi2_quantile(prob, m));
        }
        if self.gate_cache[m] == 0.0 {
            self.gate_cache[m] = chi2_quantile(prob, m);
        }
        Some(self.gate_cache[m])
    }
}

impl<P, Sp, C, const N: usize, const K: usize, const D: usize, const U: usize, B> Filter<N, D, U>
    for Kalman<P, Sp, C, N, K, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    C: StateSpace<N, K>,
    B: Backend,
{
    fn time(&self) -> f64 {
        self.t
    }

    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        vectorized(
            K * K,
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
        vectorized(
            K * K,
            #[inline(always)]
            || self.update_step(model, z, gate),
        )
    }

    fn estimate(&self) -> SVector<f64, N> {
        self.x
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        // Dispatched: `run_filter` asks for it at every step.
        vectorized(
            D * D,
            #[inline(always)]
            || tangent_covariance(&self.chart, &self.space, &self.x, &self.p),
        )
    }
}

impl<P, Sp, C, const N: usize, const K: usize, const D: usize, const U: usize, B>
    SetEstimate<N, D, U> for Kalman<P, Sp, C, N, K, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    C: StateSpace<N, K>,
    B: Backend,
{
    /// The tangent covariance written in the engine's chart: for the additive EKF as
    /// [`ambient_covariance`] writes it (as [`Kalman::ekf`] takes `P₀`), for a manifold
    /// chart through its Jacobian from the tangent space.
    fn set_estimate(&mut self, x: SVector<f64, N>, p: SMatrix<f64, D, D>) -> Result<()> {
        check_finite("estimate", x.as_slice())?;
        check_finite("covariance", p.as_slice())?;
        self.p = if C::EUCLIDEAN && K == N {
            SMatrix::from_column_slice(ambient_covariance(&self.space, &x, &p).as_slice())
        } else {
            let l: SMatrix<f64, K, D> = chart_jacobian(&self.space, &self.chart, &x);
            symmetrize(&(l * p * l.transpose()))
        };
        self.x = x;
        Ok(())
    }
}

impl<P, Sp, C, const N: usize, const K: usize, const D: usize, const U: usize, B> Smoother<N, D>
    for Kalman<P, Sp, C, N, K, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    C: StateSpace<N, K>,
    B: Backend,
{
    fn record_history(&mut self, on: bool) {
        self.history = on.then(Vec::new);
    }

    fn forget_before(&mut self, t: f64) {
        super::smoother::forget_before(&mut self.history, t);
    }

    /// The RTS smoother (in the engine's chart: ambient for the EKF, tangent for the ESKF).
    fn smooth(&self) -> Result<Vec<SmoothedEstimate<N, D>>> {
        let history = self.history.as_deref().unwrap_or(&[]);
        let smoothed = rts(&self.chart, history, (self.t, self.x, self.p))?;
        Ok(smoothed
            .into_iter()
            .map(|(t, mut x, p)| {
                let p = tangent_covariance(&self.chart, &self.space, &x, &p);
                // The additive correction leaves the manifold (|q| ≠ 1), as an update does.
                if self.config.normalization != Normalization::Never {
                    self.space.normalize(&mut x);
                }
                SmoothedEstimate { t, x, p }
            })
            .collect())
    }
}

/// The covariance `J P Jᵀ` in the model's tangent space, `J = ∂(x ⊞_chart δ ⊟ x)/∂δ`.
#[inline(always)]
fn tangent_covariance<C, Sp, const N: usize, const K: usize, const D: usize>(
    chart: &C,
    space: &Sp,
    x: &SVector<f64, N>,
    p: &SMatrix<f64, K, K>,
) -> SMatrix<f64, D, D>
where
    C: StateSpace<N, K>,
    Sp: StateSpace<N, D>,
{
    if C::EUCLIDEAN && K == N {
        // The same matrix (K = N), re-typed.
        return space.tangent_covariance(x, &SMatrix::from_column_slice(p.as_slice()));
    }
    let j: SMatrix<f64, D, K> = chart_jacobian(chart, space, x);
    symmetrize(&sparse_sandwich(&j, p))
}
