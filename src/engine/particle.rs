//! The bootstrap particle filter (sequential importance resampling; Gordon, Salmond &
//! Smith 1993; Doucet & Johansen's tutorial, 2009): the posterior as weighted samples, each
//! propagated through the model itself with its own draw of the process noise and weighted
//! by the measurement's likelihood. It needs no Jacobian and no Gaussian posterior — the
//! reference a linearising filter is compared with on a strongly nonlinear model — at the
//! cost of many model evaluations per step.
//!
//! - Resampling: systematic (one uniform draw, Kitagawa 1996), when the effective sample
//!   size `1 / Σ wᵢ²` falls below [`ParticleConfig::resample_threshold`] of the particles.
//! - Regularisation (optional): after resampling each particle moves by a Gaussian kernel
//!   scaled to the particles' covariance, with Silverman's bandwidth for a Gaussian density
//!   (Musso, Oudjane & Le Gland 2001), so that copies of one particle spread again.
//! - Process noise: the model's input noise drawn per particle and fed through the
//!   propagator (per-sample variances `W`, or a density `W` read as `W/Δt` for the step,
//!   as [`InputNoiseScaling`] says), plus any additive noise in the tangent space.
//! - Randomness: every draw comes from a ChaCha8 stream keyed by the seed, the step and the
//!   particle, so the filter is reproducible and its result is the same on 1 or N threads
//!   (with the `parallel` feature the particles are propagated on rayon; weighting runs on
//!   the calling thread).

use nalgebra::{SMatrix, SVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::smoother::{SmoothedEstimate, Smoother};
use super::{Filter, Gate, Innovation, InputNoiseScaling, ProcessNoise};
use crate::error::{check_finite, FilterError, Result};
use crate::manifold::{weighted_mean, StateSpace};
use crate::model::{MeasurementModel, Propagator};
use crate::sim::standard_normal;
use crate::stats::chi2_quantile;

/// The particle filter's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct ParticleConfig {
    /// Number of particles (≥ 1).
    pub particles: usize,
    /// Seed of every draw: initial particles, process noise, resampling, regularisation.
    pub seed: u64,
    /// Resample when the effective sample size falls below this fraction of the
    /// particles (0 never, 1 after every update).
    pub resample_threshold: f64,
    /// Regularise after resampling with this multiple of the optimal kernel bandwidth
    /// (`None`: no regularisation).
    pub regularization: Option<f64>,
    /// χ² gate on the NIS of the particles' predicted measurement, as
    /// [`super::KalmanConfig::gate_probability`]; `None` accepts everything.
    pub gate_probability: Option<f64>,
}

impl Default for ParticleConfig {
    /// A thousand particles, seed 0, resampling below half the particles, no
    /// regularisation, no gate.
    fn default() -> Self {
        Self {
            particles: 1000,
            seed: 0,
            resample_threshold: 0.5,
            regularization: None,
            gate_probability: None,
        }
    }
}

with_setters!(ParticleConfig {
    /// The same settings with [`ParticleConfig::particles`] set.
    with_particles => particles: usize,
    /// The same settings with [`ParticleConfig::seed`] set.
    with_seed => seed: u64,
    /// The same settings with [`ParticleConfig::resample_threshold`] set.
    with_resample_threshold => resample_threshold: f64,
    /// The same settings with [`ParticleConfig::regularization`] set.
    with_regularization => regularization: Option<f64>,
    /// The same settings with [`ParticleConfig::gate_probability`] set.
    with_gate_probability => gate_probability: Option<f64>,
});

impl ParticleConfig {
    /// An error unless there is a particle, the threshold lies in [0, 1], the bandwidth
    /// multiple is positive and finite and the gate probability in (0, 1).
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(FilterError::InvalidConfig { what });
        if self.particles == 0 {
            return bad("a particle filter needs at least one particle".into());
        }
        if !(0.0..=1.0).contains(&self.resample_threshold) {
            return bad(format!(
                "resample threshold {} is not in [0, 1]",
                self.resample_threshold
            ));
        }
        if let Some(h) = self.regularization {
            if !(h > 0.0 && h.is_finite()) {
                return bad(format!(
                    "regularisation bandwidth multiple {h} must be positive and finite"
                ));
            }
        }
        if let Some(p) = self.gate_probability {
            if !(p > 0.0 && p < 1.0) {
                return bad(format!("gate probability {p} is not in (0, 1)"));
            }
        }
        Ok(())
    }
}

/// The square roots of a step's noise shared by every particle.
struct NoiseRoots<const U: usize, const D: usize> {
    input: Option<SMatrix<f64, U, U>>,
    additive: Option<SMatrix<f64, D, D>>,
}

/// Which draw a random stream serves.
#[derive(Clone, Copy)]
enum Draw {
    Initial = 1,
    Process = 2,
    Resample = 3,
    Kernel = 4,
}

/// The bootstrap particle filter on model `P` over state space `Sp`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ParticleFilter<P, Sp, const N: usize, const D: usize, const U: usize> {
    propagator: P,
    space: Sp,
    noise: ProcessNoise<U, D>,
    config: ParticleConfig,
    particles: Vec<SVector<f64, N>>,
    /// Normalised weights (sum 1).
    weights: Vec<f64>,
    t: f64,
    /// Steps taken (predicts and resamplings): the random streams' counter.
    draws: u64,
    resamples: u64,
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> ParticleFilter<P, Sp, N, D, U>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
{
    /// A particle filter whose particles are drawn from `N(x0, P0)` in the tangent space
    /// (`x0 ⊞ L n`, `P0 = L Lᵀ`), equally weighted, at time `t0`.
    ///
    /// Errors: [`FilterError::InvalidConfig`] for invalid settings or a non-finite `t0`,
    /// [`FilterError::NonFinite`] for a non-finite `x0` or `P0`,
    /// [`FilterError::NotPositiveDefinite`] for a `P0` that is not positive semi-definite.
    pub fn new(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, D, D>,
        noise: ProcessNoise<U, D>,
        t0: f64,
        config: ParticleConfig,
    ) -> Result<Self> {
        config.validate()?;
        super::check_finite_start(&x0, &p0, t0)?;
        let l = root(&p0, "initial covariance")?;
        let n = config.particles;
        let particles = (0..n)
            .map(|i| {
                let mut rng = stream(config.seed, Draw::Initial, 0, i);
                let mut x = space.plus(&x0, &(l * standard_normal::<_, D>(&mut rng)));
                space.normalize(&mut x);
                x
            })
            .collect();
        Ok(Self {
            propagator,
            space,
            noise,
            config,
            particles,
            weights: vec![1.0 / n as f64; n],
            t: t0,
            draws: 0,
            resamples: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &ParticleConfig {
        &self.config
    }

    /// The particles and their normalised weights.
    pub fn particles(&self) -> (&[SVector<f64, N>], &[f64]) {
        (&self.particles, &self.weights)
    }

    /// The effective sample size `1 / Σ wᵢ²` (between 1 and the number of particles).
    pub fn effective_sample_size(&self) -> f64 {
        1.0 / self.weights.iter().map(|w| w * w).sum::<f64>()
    }

    /// How many times the particles were resampled.
    pub fn resamples(&self) -> u64 {
        self.resamples
    }

    /// The weighted mean on the manifold, from the heaviest particle.
    fn mean(&self) -> SVector<f64, N> {
        weighted_mean(&self.space, &self.particles, &self.weights)
    }

    /// The weighted mean and the deviations' covariance about it.
    fn moments(&self) -> (SVector<f64, N>, SMatrix<f64, D, D>) {
        let mean = self.mean();
        let mut cov = SMatrix::<f64, D, D>::zeros();
        for (x, &w) in self.particles.iter().zip(&self.weights) {
            let d = self.space.minus(x, &mean);
            cov += d * d.transpose() * w;
        }
        (mean, (cov + cov.transpose()) * 0.5)
    }

    /// The square roots of the step's input noise (`W`, or `W/Δt` for a density) and of
    /// its additive noise in the tangent space, when they do not depend on the particle.
    fn noise_roots(&self, dt: f64) -> Result<NoiseRoots<U, D>> {
        let input = match &self.noise.input {
            Some(w) => Some(root(&self.per_step_input(w, dt), "input noise W")?),
            None => None,
        };
        let mut q = SMatrix::<f64, D, D>::zeros();
        if let Some(density) = &self.noise.additive_density {
            q += density * dt;
        }
        if let Some(per_step) = &self.noise.per_step {
            q += per_step;
        }
        let additive = if q.iter().any(|&v| v != 0.0) {
            Some(root(&q, "process noise Q")?)
        } else {
            None
        };
        Ok(NoiseRoots { input, additive })
    }

    /// The variance of the input held over a step of `dt` ([`InputNoiseScaling`]).
    fn per_step_input(&self, w: &SMatrix<f64, U, U>, dt: f64) -> SMatrix<f64, U, U> {
        match self.noise.scaling {
            InputNoiseScaling::Dt => w / dt,
            _ => *w,
        }
    }

    /// One particle's step with its own draw of the process noise.
    fn step_particle(
        &self,
        i: usize,
        x: &SVector<f64, N>,
        u: &SVector<f64, U>,
        dt: f64,
        roots: &NoiseRoots<U, D>,
    ) -> Result<SVector<f64, N>> {
        let mut rng = stream(self.config.seed, Draw::Process, self.draws, i);
        let mut u = *u;
        let own = match self.propagator.input_noise_at(x, self.t) {
            Some(w) => Some(root(&self.per_step_input(&w, dt), "input noise W(x, t)")?),
            None => None,
        };
        if let Some(l) = own.as_ref().or(roots.input.as_ref()) {
            u += l * standard_normal::<_, U>(&mut rng);
        }
        let mut next = self.propagator.propagate(x, &u, self.t, dt);
        if let Some(l) = &roots.additive {
            next = self
                .space
                .plus(&next, &(l * standard_normal::<_, D>(&mut rng)));
        }
        self.space.normalize(&mut next);
        check_finite("propagated particle", next.as_slice())?;
        Ok(next)
    }

    /// Systematic resampling, then the regularisation kernel if asked for.
    fn resample(&mut self) -> Result<()> {
        let n = self.particles.len();
        let kernel = match self.config.regularization {
            Some(scale) => {
                let (_, cov) = self.moments();
                // Silverman's rule for a Gaussian kernel in D dimensions.
                let h = scale * (4.0 / (n as f64 * (D as f64 + 2.0))).powf(1.0 / (D as f64 + 4.0));
                Some(root(
                    &(cov * (h * h)),
                    "particle covariance (regularisation)",
                )?)
            }
            None => None,
        };
        let mut rng = stream(self.config.seed, Draw::Resample, self.draws, 0);
        let offset: f64 = rng.random::<f64>() / n as f64;
        let mut resampled = Vec::with_capacity(n);
        let (mut cumulative, mut j) = (self.weights[0], 0);
        for k in 0..n {
            let point = offset + k as f64 / n as f64;
            while point > cumulative && j + 1 < n {
                j += 1;
                cumulative += self.weights[j];
            }
            resampled.push(self.particles[j]);
        }
        if let Some(l) = kernel {
            for (i, x) in resampled.iter_mut().enumerate() {
                let mut rng = stream(self.config.seed, Draw::Kernel, self.draws, i);
                *x = self.space.plus(x, &(l * standard_normal::<_, D>(&mut rng)));
                self.space.normalize(x);
            }
        }
        self.particles = resampled;
        self.weights.fill(1.0 / n as f64);
        self.draws += 1;
        self.resamples += 1;
        Ok(())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> Filter<N, D, U>
    for ParticleFilter<P, Sp, N, D, U>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
{
    fn time(&self) -> f64 {
        self.t
    }

    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        if !super::step_moves::<_, N, U>(&self.propagator, u, dt)? {
            return Ok(());
        }
        let roots = self.noise_roots(dt)?;
        let next = map_particles(&self.particles, |i, x| {
            self.step_particle(i, x, u, dt, &roots)
        })?;
        self.particles = next;
        self.t += dt;
        self.draws += 1;
        Ok(())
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
        check_finite("measurement z", z.as_slice())?;
        // Each particle's innovation, its noise and its log-likelihood.
        let t = self.t;
        // In order, on this thread: a measurement is cheap beside a propagation, and the
        // model need not be `Sync`.
        let scored = self
            .particles
            .iter()
            .map(|x| {
                let zhat = model.measure(x);
                check_finite("predicted measurement", zhat.as_slice())?;
                let nu = model.residual(z, &zhat);
                check_finite("innovation", nu.as_slice())?;
                let r = model.noise_at(x, t);
                check_finite("measurement noise R", r.as_slice())?;
                let chol = r.cholesky().ok_or(FilterError::NotPositiveDefinite {
                    which: "measurement noise R",
                })?;
                let half_log_det: f64 = chol.l_dirty().diagonal().iter().map(|v| v.ln()).sum();
                let log_likelihood = -0.5 * nu.dot(&chol.solve(&nu)) - half_log_det;
                Ok((nu, r, log_likelihood))
            })
            .collect::<Result<Vec<_>>>()?;
        // The innovation's moments under the predicted particles: ν̄ = Σ wᵢ νᵢ,
        // S = Σ wᵢ (νᵢ − ν̄)(νᵢ − ν̄)ᵀ + Σ wᵢ Rᵢ.
        let mut mean = SVector::<f64, M>::zeros();
        for ((nu, _, _), &w) in scored.iter().zip(&self.weights) {
            mean += nu * w;
        }
        let mut s = SMatrix::<f64, M, M>::zeros();
        for ((nu, r, _), &w) in scored.iter().zip(&self.weights) {
            let d = nu - mean;
            s += (d * d.transpose() + r) * w;
        }
        let nis = s.cholesky().map_or(f64::NAN, |c| mean.dot(&c.solve(&mean)));
        let mut record = Innovation {
            t,
            residual: mean,
            covariance: s,
            nis,
            accepted: true,
            iterations: 1,
        };
        let threshold = match gate {
            Gate::Filter => self.config.gate_probability.map(|p| chi2_quantile(p, M)),
            Gate::Off => None,
            Gate::Nis(threshold) => Some(threshold),
        };
        if let Some(threshold) = threshold {
            if nis.is_nan() || nis > threshold {
                record.accepted = false;
                return Ok(record);
            }
        }
        // The new weights, through the largest log-weight so that none underflows alone.
        let log_w: Vec<f64> = scored
            .iter()
            .zip(&self.weights)
            .map(|((_, _, ll), &w)| w.ln() + ll)
            .collect();
        let top = log_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !top.is_finite() {
            return Err(FilterError::NonFinite {
                what: "particle weights (no particle explains the measurement)",
                index: 0,
            });
        }
        let mut weights: Vec<f64> = log_w.iter().map(|l| (l - top).exp()).collect();
        let total: f64 = weights.iter().sum();
        weights.iter_mut().for_each(|w| *w /= total);
        let before = std::mem::replace(&mut self.weights, weights);
        let n = self.particles.len() as f64;
        let threshold = self.config.resample_threshold;
        if self.effective_sample_size() < threshold * n || threshold >= 1.0 {
            if let Err(e) = self.resample() {
                self.weights = before;
                return Err(e);
            }
        }
        Ok(record)
    }

    fn estimate(&self) -> SVector<f64, N> {
        self.mean()
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        self.moments().1
    }
}

/// The IMM's mixing (and any user who resets the estimate) hands the particle filter a
/// Gaussian: its particles are drawn afresh from `N(x, P)` and equally weighted.
impl<P, Sp, const N: usize, const D: usize, const U: usize> super::SetEstimate<N, D, U>
    for ParticleFilter<P, Sp, N, D, U>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
{
    fn set_estimate(&mut self, x: SVector<f64, N>, p: SMatrix<f64, D, D>) -> Result<()> {
        check_finite("estimate", x.as_slice())?;
        let l = root(&p, "covariance")?;
        let space = &self.space;
        let (seed, step) = (self.config.seed, self.draws);
        for (i, particle) in self.particles.iter_mut().enumerate() {
            let mut rng = stream(seed, Draw::Initial, step, i);
            *particle = space.plus(&x, &(l * standard_normal::<_, D>(&mut rng)));
            space.normalize(particle);
        }
        self.weights.fill(1.0 / self.particles.len() as f64);
        self.draws += 1;
        Ok(())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> Smoother<N, D>
    for ParticleFilter<P, Sp, N, D, U>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
{
    /// The particle filter keeps no smoothing record: nothing to start.
    fn record_history(&mut self, _on: bool) {}

    /// Errors: [`FilterError::InvalidConfig`] always — a particle smoother (forward
    /// filtering, backward simulation) is not implemented.
    fn smooth(&self) -> Result<Vec<SmoothedEstimate<N, D>>> {
        Err(FilterError::InvalidConfig {
            what: "the particle filter has no smoother".into(),
        })
    }

    fn forget_before(&mut self, _t: f64) {}
}

/// A square root `L` (`L Lᵀ = cov`) of a positive semi-definite covariance: the diagonal's
/// square roots for a diagonal one, else `V √max(Λ, 0)` from its eigendecomposition, which
/// exists for a singular one too (a rank-one piecewise-constant-acceleration `Q`, a cloud
/// whose weight is on a few particles).
///
/// Errors: [`FilterError::NonFinite`] before any decomposition; a negative variance on the
/// diagonal or an eigenvalue below `−1e-9` of the largest is
/// [`FilterError::NotPositiveDefinite`].
fn root<const K: usize>(
    cov: &SMatrix<f64, K, K>,
    which: &'static str,
) -> Result<SMatrix<f64, K, K>> {
    check_finite(which, cov.as_slice())?;
    let diagonal = (0..K).all(|i| (0..K).all(|j| i == j || cov[(i, j)] == 0.0));
    if diagonal {
        if cov.diagonal().iter().any(|&v| v < 0.0) {
            return Err(FilterError::NotPositiveDefinite { which });
        }
        return Ok(SMatrix::from_diagonal(&cov.diagonal().map(f64::sqrt)));
    }
    let symmetric = (cov + cov.transpose()) * 0.5;
    let eigen = nalgebra::DMatrix::from_column_slice(K, K, symmetric.as_slice()).symmetric_eigen();
    let largest = eigen.eigenvalues.amax();
    if eigen.eigenvalues.iter().any(|&v| v < -1e-9 * largest) {
        return Err(FilterError::NotPositiveDefinite { which });
    }
    let l = eigen.eigenvectors
        * nalgebra::DMatrix::from_diagonal(&eigen.eigenvalues.map(|v| v.max(0.0).sqrt()));
    Ok(SMatrix::from_column_slice(l.as_slice()))
}

/// The random stream of draw `what` at `step` for particle `i`: independent of the order
/// in which particles are processed, so the result does not depend on the thread count.
fn stream(seed: u64, what: Draw, step: u64, i: usize) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&step.to_le_bytes());
    key[16..24].copy_from_slice(&(i as u64).to_le_bytes());
    key[24] = what as u8;
    ChaCha8Rng::from_seed(key)
}

/// `f` on every particle, in parallel with the `parallel` feature; an error if `f` fails
/// on any particle.
fn map_particles<const N: usize, T: Send>(
    particles: &[SVector<f64, N>],
    f: impl Fn(usize, &SVector<f64, N>) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        // Below a few hundred particles the fork/join costs more than the work.
        if particles.len() >= 256 {
            return particles
                .par_iter()
                .enumerate()
                .map(|(i, x)| f(i, x))
                .collect();
        }
    }
    particles.iter().enumerate().map(|(i, x)| f(i, x)).collect()
}
