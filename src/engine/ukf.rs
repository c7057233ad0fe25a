//! The unscented Kalman filter on a manifold.
//!
//! Sigma points are drawn in the tangent space of the model's state space and mapped with
//! `⊞`; means are taken on the manifold by iterating `μ ← μ ⊞ Σ wᵢ (χᵢ ⊟ μ)` (so a
//! quaternion mean is a proper rotation mean, not an average of components), covariances
//! from the `⊟` deviations about that mean (the update's cross-covariance from the tangent
//! offsets the points were drawn at). The covariance is `D×D` in the tangent space.
//!
//! Cholesky failures — the top complaint of FilterPy's UKF users — are handled by a
//! documented policy ([`CholeskyRepair`]) and counted, never a panic.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::linearize::{input_jacobian_in_chart, process_noise};
use super::smoother::{rts, PredictRecord, SmoothedEstimate, Smoother};
use super::{
    CovarianceUpdate, Filter, Gate, Innovation, KalmanConfig, Normalization, ProcessNoise,
};
use crate::autodiff::jacobian;
use crate::backend::{symmetrize, vectorized, Backend, NalgebraFixed};
use crate::dual::Dual;
use crate::error::{check_finite, check_no_overflow, FilterError, Result};
use crate::manifold::StateSpace;
use crate::model::{MeasurementModel, Propagator};
use crate::scalar::lift;
use crate::stats::chi2_quantile;

/// How sigma points are placed.
///
/// In a config file: `{ kind = "merwe", alpha = .., beta = .., kappa = .. }`,
/// `{ kind = "julier", kappa = .. }` or `{ kind = "cubature" }`; any other key is an error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", from = "SigmaPointsFile")]
#[non_exhaustive]
pub enum SigmaPoints {
    /// Van der Merwe's scaled points: `λ = α²(D + κ) − D`, `2D + 1` points.
    Merwe {
        /// Spread (small, e.g. 1e-3 … 1).
        alpha: f64,
        /// Prior knowledge of the distribution (2 is optimal for Gaussians).
        beta: f64,
        /// Secondary scaling (usually 0 or 3 − D).
        kappa: f64,
    },
    /// Julier's original points with parameter `κ`, `2D + 1` points.
    Julier {
        /// `κ` (often 3 − D, which may be negative).
        kappa: f64,
    },
    /// The spherical cubature rule: `2D` equally weighted points at `±√D` (always
    /// positive weights).
    Cubature,
}

/// [`SigmaPoints`] as read from a file: serde ignores extra keys beside the tag of a unit
/// variant even with `deny_unknown_fields`; as an (empty) struct variant it refuses them.
#[derive(Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
enum SigmaPointsFile {
    Merwe { alpha: f64, beta: f64, kappa: f64 },
    Julier { kappa: f64 },
    Cubature {},
}

impl From<SigmaPointsFile> for SigmaPoints {
    fn from(file: SigmaPointsFile) -> Self {
        match file {
            SigmaPointsFile::Merwe { alpha, beta, kappa } => {
                SigmaPoints::Merwe { alpha, beta, kappa }
            }
            SigmaPointsFile::Julier { kappa } => SigmaPoints::Julier { kappa },
            SigmaPointsFile::Cubature {} => SigmaPoints::Cubature,
        }
    }
}

impl Default for SigmaPoints {
    /// Merwe with `α = 1`, `β = 2`, `κ = 0`: sigma points at `±√D σ`, a centre weight of 0
    /// for the mean (positive weights; stable for large D).
    fn default() -> Self {
        SigmaPoints::Merwe {
            alpha: 1.0,
            beta: 2.0,
            kappa: 0.0,
        }
    }
}

/// The weights and scale of a sigma-point set of dimension `d`.
#[derive(Debug, Clone, PartialEq)]
pub struct SigmaWeights {
    /// Scale `c`: points at `x ⊞ (±√c Lᵢ)`.
    pub scale: f64,
    /// Mean weights (centre first if present).
    pub mean: Vec<f64>,
    /// Covariance weights.
    pub cov: Vec<f64>,
    /// Whether the set includes the centre point.
    pub has_center: bool,
}

impl SigmaWeights {
    /// The index of the first point of the `±` pairs (after the centre, if the set has
    /// one): point `first + i` is drawn at `+√c Lᵢ`, point `first + D + i` at `−√c Lᵢ`.
    pub fn first_pair(&self) -> usize {
        usize::from(self.has_center)
    }
}

impl SigmaPoints {
    /// The weights for tangent dimension `d`; errors when they are degenerate (`D + λ ≤ 0`).
    pub fn weights(&self, d: usize) -> Result<SigmaWeights> {
        let n = d as f64;
        let (lambda, extra) = match *self {
            SigmaPoints::Merwe { alpha, beta, kappa } => {
                (alpha * alpha * (n + kappa) - n, 1.0 - alpha * alpha + beta)
            }
            SigmaPoints::Julier { kappa } => (kappa, 0.0),
            SigmaPoints::Cubature => {
                let w = 1.0 / (2.0 * n);
                return Ok(SigmaWeights {
                    scale: n,
                    mean: vec![w; 2 * d],
                    cov: vec![w; 2 * d],
                    has_center: false,
                });
            }
        };
        let c = n + lambda;
        if !(c > 0.0 && c.is_finite()) {
            return Err(FilterError::InvalidConfig {
                what: format!("sigma points: D + λ = {c} must be positive"),
            });
        }
        let w = 1.0 / (2.0 * c);
        let mut mean = vec![w; 2 * d + 1];
        let mut cov = mean.clone();
        mean[0] = lambda / c;
        cov[0] = lambda / c + extra;
        Ok(SigmaWeights {
            scale: c,
            mean,
            cov,
            has_center: true,
        })
    }
}

/// What to do when a covariance fails its Cholesky factorisation.
///
/// In a config file: `{ kind = "error" }` or `{ kind = "jitter", max_tries = .. }`; any
/// other key is an error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", from = "CholeskyRepairFile")]
#[non_exhaustive]
pub enum CholeskyRepair {
    /// Report [`FilterError::NotPositiveDefinite`]; the filter is unchanged.
    Error,
    /// Symmetrise, then add `ε·mean(diag)·I` with ε = 1e-12, 1e-10, … up to `max_tries`
    /// times; if that fails, clamp the eigenvalues at `1e-12·mean(diag)`.
    Jitter {
        /// How many jitter levels to try before clamping eigenvalues.
        max_tries: u32,
    },
}

/// [`CholeskyRepair`] as read from a file (see [`SigmaPointsFile`]).
#[derive(Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
enum CholeskyRepairFile {
    Error {},
    Jitter { max_tries: u32 },
}

impl From<CholeskyRepairFile> for CholeskyRepair {
    fn from(file: CholeskyRepairFile) -> Self {
        match file {
            CholeskyRepairFile::Error {} => CholeskyRepair::Error,
            CholeskyRepairFile::Jitter { max_tries } => CholeskyRepair::Jitter { max_tries },
        }
    }
}

impl Default for CholeskyRepair {
    fn default() -> Self {
        CholeskyRepair::Jitter { max_tries: 4 }
    }
}

/// The UKF's numerical policy.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct UkfConfig {
    /// Sigma-point rule.
    pub sigma_points: SigmaPoints,
    /// Cholesky repair policy.
    pub repair: CholeskyRepair,
    /// Gate, normalisation and the covariance-update form: [`CovarianceUpdate::Joseph`]
    /// (the default) updates in Joseph form with the statistically linearised `H` (the
    /// same covariance in exact arithmetic, without the cancellation), and
    /// [`CovarianceUpdate::Standard`] as `P̄ − K S Kᵀ`.
    pub kalman: KalmanConfig,
}

with_setters!(UkfConfig {
    /// The same policy with [`UkfConfig::sigma_points`] set.
    with_sigma_points => sigma_points: SigmaPoints,
    /// The same policy with [`UkfConfig::repair`] set.
    with_repair => repair: CholeskyRepair,
    /// The same policy with [`UkfConfig::kalman`] set.
    with_kalman => kalman: KalmanConfig,
});

/// The unscented Kalman filter on the model's state space `Sp` (`N` ambient, `D` tangent).
///
/// `B` is the covariance-algebra [`Backend`] (sigma-point square root, covariance sums,
/// gain), nalgebra fixed-size by default; pick another with [`Ukf::with_backend`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Ukf<P, Sp, const N: usize, const D: usize, const U: usize, B = NalgebraFixed> {
    propagator: P,
    space: Sp,
    x: SVector<f64, N>,
    p: SMatrix<f64, D, D>,
    t: f64,
    noise: ProcessNoise<U, D>,
    config: UkfConfig,
    #[serde(skip)]
    weights: Option<SigmaWeights>,
    /// Sigma points (scratch, reused every step: no allocation in the loop).
    #[serde(skip)]
    points: Vec<SVector<f64, N>>,
    #[serde(skip)]
    deviations: Vec<SVector<f64, D>>,
    /// The tangent offsets the sigma points were drawn at (scratch).
    #[serde(skip)]
    offsets: Vec<SVector<f64, D>>,
    /// Predicted measurements and their deviations, one buffer per measurement size
    /// (scratch).
    #[serde(skip)]
    measurements: MeasurementScratch,
    repairs: u64,
    /// What the smoother needs, when recording.
    history: Option<Vec<PredictRecord<N, D>>>,
    /// The backend's scratch: not serialised, rebuilt on first use.
    #[serde(skip)]
    backend: B,
}

/// Per-measurement-size scratch of the UKF update: `(ẑᵢ, ẑᵢ ⊟ z̄, eᵢ)` buffers for each `M`
/// seen, kept so that the update allocates nothing after the first one of each size.
/// Cloning gives an empty scratch.
#[derive(Default)]
pub(crate) struct MeasurementScratch(Vec<Box<dyn std::any::Any + Send + Sync>>);

/// The buffers for one measurement size.
pub(crate) type MeasurementBuffers<const M: usize> = (
    Vec<SVector<f64, M>>,
    Vec<SVector<f64, M>>,
    Vec<SVector<f64, M>>,
);

impl MeasurementScratch {
    /// The buffers for size `M`, each of length `n`.
    pub(crate) fn get<const M: usize>(&mut self, n: usize) -> &mut MeasurementBuffers<M> {
        let pos = self
            .0
            .iter()
            .position(|b| b.is::<MeasurementBuffers<M>>())
            .unwrap_or_else(|| {
                let fresh: MeasurementBuffers<M> = (Vec::new(), Vec::new(), Vec::new());
                self.0.push(Box::new(fresh));
                self.0.len() - 1
            });
        let bufs = self.0[pos]
            .downcast_mut::<MeasurementBuffers<M>>()
            .expect("found by type");
        bufs.0.resize(n, SVector::zeros());
        bufs.1.resize(n, SVector::zeros());
        bufs.2.resize(n, SVector::zeros());
        bufs
    }
}

impl Clone for MeasurementScratch {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for MeasurementScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "MeasurementScratch({} sizes)", self.0.len())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> Ukf<P, Sp, N, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    /// A UKF at `x0` with tangent covariance `p0` (`D×D`) at time `t0`.
    pub fn new(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, D, D>,
        noise: ProcessNoise<U, D>,
        t0: f64,
    ) -> Result<Self> {
        super::check_finite_start(&x0, &p0, t0)?;
        let mut ukf = Self {
            propagator,
            space,
            x: x0,
            p: p0,
            t: t0,
            noise,
            config: UkfConfig::default(),
            weights: None,
            points: Vec::new(),
            deviations: Vec::new(),
            offsets: Vec::new(),
            measurements: MeasurementScratch::default(),
            repairs: 0,
            history: None,
            backend: NalgebraFixed,
        };
        Self::factor(&mut ukf.backend, ukf.config.repair, &p0)?;
        ukf.set_weights()?;
        Ok(ukf)
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Ukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    /// The same filter (state, covariance, policy, recorded history) with its covariance
    /// algebra on another [`Backend`].
    pub fn with_backend<B2: Backend>(self, backend: B2) -> Ukf<P, Sp, N, D, U, B2> {
        Ukf {
            propagator: self.propagator,
            space: self.space,
            x: self.x,
            p: self.p,
            t: self.t,
            noise: self.noise,
            config: self.config,
            weights: self.weights,
            points: self.points,
            deviations: self.deviations,
            offsets: self.offsets,
            measurements: MeasurementScratch::default(),
            repairs: self.repairs,
            history: self.history,
            backend,
        }
    }

    /// The same filter with another policy.
    pub fn with_config(mut self, config: UkfConfig) -> Result<Self> {
        check_config(&config)?;
        self.config = config;
        self.set_weights()?;
        Ok(self)
    }

    /// How many times a covariance needed repair ([`CholeskyRepair`]).
    pub fn repairs(&self) -> u64 {
        self.repairs
    }

    /// The sigma-point weights in use.
    pub fn weights(&self) -> Result<SigmaWeights> {
        self.config.sigma_points.weights(D)
    }

    fn set_weights(&mut self) -> Result<()> {
        let w = self.config.sigma_points.weights(D)?;
        let n = w.mean.len();
        self.points = vec![SVector::zeros(); n];
        self.deviations = vec![SVector::zeros(); n];
        self.offsets = vec![SVector::zeros(); n];
        self.weights = Some(w);
        Ok(())
    }

    /// The lower Cholesky factor of `p`, repaired per policy. Returns the factor and
    /// whether a repair was needed.
    fn factor(
        backend: &mut B,
        repair: CholeskyRepair,
        p: &SMatrix<f64, D, D>,
    ) -> Result<(SMatrix<f64, D, D>, bool)> {
        let sym = symmetrize(p);
        if let Some(l) = backend.cholesky_lower(&sym) {
            return Ok((l, false));
        }
        let CholeskyRepair::Jitter { max_tries } = repair else {
            return Err(FilterError::NotPositiveDefinite {
                which: "state covariance P",
            });
        };
        check_finite("state covariance P", sym.as_slice())?;
        let level = (sym.trace() / D as f64).abs().max(f64::MIN_POSITIVE);
        let mut eps = 1e-12;
        for _ in 0..max_tries {
            let jittered = sym + SMatrix::<f64, D, D>::identity() * (eps * level);
            if let Some(l) = backend.cholesky_lower(&jittered) {
                return Ok((l, true));
            }
            eps *= 100.0;
        }
        // Rare path: a dynamic matrix, since the fixed-size eigensolver needs dimension
        // bounds that a generic `D` cannot state.
        let mut eig = nalgebra::DMatrix::from_column_slice(D, D, sym.as_slice()).symmetric_eigen();
        eig.eigenvalues.apply(|v| *v = v.max(1e-12 * level));
        let clamped = SMatrix::<f64, D, D>::from_column_slice(eig.recompose().as_slice());
        let l = backend.cholesky_lower(&symmetrize(&clamped)).ok_or(
            FilterError::NotPositiveDefinite {
                which: "state covariance P (after eigenvalue clamping)",
            },
        )?;
        Ok((l, true))
    }

    /// Fills `self.points` with sigma points of `(x, P)` and `self.offsets` with the tangent
    /// offsets they were drawn at ([`place_sigma_points`]); returns the lower Cholesky
    /// factor they were drawn from and whether P was repaired.
    fn draw(
        &mut self,
        x: &SVector<f64, N>,
        p: &SMatrix<f64, D, D>,
    ) -> Result<(SMatrix<f64, D, D>, bool)> {
        if self.weights.is_none() {
            // Scratch is not serialised: rebuild it after a checkpoint is restored.
            self.set_weights()?;
        }
        let (l, repaired) = Self::factor(&mut self.backend, self.config.repair, p)?;
        let w = self
            .weights
            .as_ref()
            .expect("weights are set at construction");
        place_sigma_points(&self.space, w, x, &l, &mut self.points, &mut self.offsets);
        Ok((l, repaired))
    }

    /// [`sigma_mean`] of `self.points`, filling `self.deviations`.
    fn mean_of_points(&mut self) -> SVector<f64, N> {
        let w = self
            .weights
            .as_ref()
            .expect("weights are set at construction");
        sigma_mean(&self.space, w, &self.points, &mut self.deviations)
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> super::SetEstimate<N, D, U>
    for Ukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    fn set_estimate(&mut self, x: SVector<f64, N>, p: SMatrix<f64, D, D>) -> Result<()> {
        check_finite("estimate", x.as_slice())?;
        check_finite("covariance", p.as_slice())?;
        self.x = x;
        self.p = symmetrize(&p);
        Ok(())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Filter<N, D, U>
    for Ukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    fn time(&self) -> f64 {
        self.t
    }

    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        if !super::step_moves::<_, N, U>(&self.propagator, u, dt)? {
            return Ok(());
        }
        let (x0, p0) = (self.x, self.p);
        let (_, repaired) = self.draw(&x0, &p0)?;
        propagate_points(&self.propagator, &mut self.points, u, self.t, dt);
        let mut x = self.mean_of_points();
        let w = self
            .weights
            .as_ref()
            .expect("weights are set at construction");
        let mut p = self
            .backend
            .weighted_outer(&self.deviations, &self.deviations, &w.cov);
        let cross = if self.history.is_some() {
            self.backend
                .weighted_outer(&self.offsets, &self.deviations, &w.cov)
        } else {
            SMatrix::zeros()
        };
        p += step_noise(
            &self.propagator,
            &self.space,
            &self.noise,
            &x0,
            u,
            self.t,
            dt,
        )?;
        p = symmetrize(&p);
        check_no_overflow("predicted state", x.as_slice())?;
        check_no_overflow("predicted covariance", p.as_slice())?;
        if self.config.kalman.normalization == Normalization::Always {
            self.space.normalize(&mut x);
        }
        if let Some(history) = &mut self.history {
            history.push(PredictRecord {
                t0: self.t,
                x_filtered: x0,
                p_filtered: p0,
                cross,
                t1: self.t + dt,
                x_predicted: x,
                p_predicted: p,
            });
        }
        self.repairs += u64::from(repaired);
        self.x = x;
        self.p = p;
        self.t += dt;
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
        let r = model.noise_at(&self.x, self.t);
        check_finite("measurement noise R", r.as_slice())?;
        let (x0, p0) = (self.x, self.p);
        let (factor, repaired) = self.draw(&x0, &p0)?;
        let w = self
            .weights
            .as_ref()
            .expect("weights are set at construction");
        // Predicted measurements, averaged through the residual (angle-safe).
        let z_ref = model.measure(&x0);
        check_finite("predicted measurement", z_ref.as_slice())?;
        let gate = gate_threshold(&self.config.kalman, gate, M);
        let (zs, zdev, linear_misfit) = self.measurements.get::<M>(self.points.len());
        let zbar_offset = measurement_deviations(model, &self.points, &w.mean, &z_ref, zs, zdev);
        // The state deviations χᵢ ⊟ x̄ are the tangent offsets the points were drawn at
        // (exactly so in exact arithmetic, for rotation offsets below π; beyond, ⊟ would
        // wrap them): taken as drawn, not recomputed through ⊟, which would round anew.
        let s = symmetrize(&(r + self.backend.weighted_outer(zdev, zdev, &w.cov)));
        let pxz: SMatrix<f64, D, M> = self.backend.weighted_outer(&self.offsets, zdev, &w.cov);
        // ν = z ⊟ ẑ with ẑ = z_ref + offset.
        let nu = model.residual(z, &z_ref) - zbar_offset;
        check_finite("innovation", nu.as_slice())?;
        let (nis, gain) =
            self.backend
                .gain(&s, &pxz, &nu)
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
        if let Some(threshold) = gate {
            if nis.is_nan() || nis > threshold {
                record.accepted = false;
                return Ok(record);
            }
        }
        let dx = gain * nu;
        let mut x = self.space.plus(&x0, &dx);
        let joseph = match self.config.kalman.update {
            CovarianceUpdate::Joseph => {
                statistical_linearization(&factor, w.scale.sqrt(), w.first_pair(), zdev)
            }
            CovarianceUpdate::Standard => None,
        };
        // The prior the points stand for: P itself, or the repaired LLᵀ they were drawn from
        // (with which S and P_xz are consistent).
        let p_bar = if repaired {
            factor * factor.transpose()
        } else {
            p0
        };
        let mut p = match joseph {
            Some(h) => {
                // The effective noise R + Σ wᵢ eᵢ eᵢᵀ with eᵢ = Δzᵢ − H oᵢ, what the sigma
                // points see beyond the linear fit: summed from the small eᵢ, not as the
                // difference P_zz − H P_xz of two large matrices.
                for ((e, dz), o) in linear_misfit.iter_mut().zip(zdev.iter()).zip(&self.offsets) {
                    *e = dz - h * o;
                }
                let misfit = self
                    .backend
                    .weighted_outer(linear_misfit, linear_misfit, &w.cov);
                let r_eff = symmetrize(&(r + misfit));
                self.backend.joseph(&gain, &h, &p_bar, &r_eff)
            }
            None => self.backend.downdate(&p_bar, &gain, &s),
        };
        if !Sp::EUCLIDEAN && self.config.kalman.reset_covariance {
            let reset = reset_jacobian(&self.space, &x0, &dx, &x);
            p = self.backend.sandwich(&reset, &p);
        }
        p = symmetrize(&p);
        check_no_overflow("updated state", x.as_slice())?;
        check_no_overflow("updated covariance", p.as_slice())?;
        if self.config.kalman.normalization != Normalization::Never {
            self.space.normalize(&mut x);
        }
        self.repairs += u64::from(repaired);
        self.x = x;
        self.p = p;
        Ok(record)
    }

    fn estimate(&self) -> SVector<f64, N> {
        self.x
    }

    fn covariance(&self) -> SMatrix<f64, D, D> {
        self.p
    }
}

/// An unscented filter's policy: the Kalman settings' own checks, and no iterated update
/// (the sigma points already linearise statistically; Gauss–Newton is the Kalman engines').
pub(crate) fn check_config(config: &UkfConfig) -> Result<()> {
    config.kalman.validate()?;
    if config.kalman.iterated.is_some() {
        return Err(FilterError::InvalidConfig {
            what: "the UKF has no iterated update (`iterated` is for ekf and eskf)".into(),
        });
    }
    Ok(())
}

/// Writes the sigma points `x ⊞ (±√c Lᵢ)` of the lower factor `l` into `points`, and the
/// tangent offsets they were drawn at into `offsets`, in [`SigmaWeights::first_pair`]'s
/// layout (the centre first when the set has one).
pub(crate) fn place_sigma_points<Sp, const N: usize, const D: usize>(
    space: &Sp,
    w: &SigmaWeights,
    x: &SVector<f64, N>,
    l: &SMatrix<f64, D, D>,
    points: &mut [SVector<f64, N>],
    offsets: &mut [SVector<f64, D>],
) where
    Sp: StateSpace<N, D>,
{
    let (s, k) = (w.scale.sqrt(), w.first_pair());
    if w.has_center {
        points[0] = *x;
        offsets[0] = SVector::zeros();
    }
    vectorized(
        D * D,
        #[inline(always)]
        || {
            for i in 0..D {
                let col: SVector<f64, D> = l.column(i) * s;
                points[k + i] = space.plus(x, &col);
                points[k + D + i] = space.plus(x, &(-col));
                offsets[k + i] = col;
                offsets[k + D + i] = -col;
            }
        },
    );
}

/// Each sigma point propagated over `dt` with input `u` held, in place.
pub(crate) fn propagate_points<P, const N: usize, const U: usize>(
    propagator: &P,
    points: &mut [SVector<f64, N>],
    u: &SVector<f64, U>,
    t: f64,
    dt: f64,
) where
    P: Propagator<N, U>,
{
    vectorized(
        N * N,
        #[inline(always)]
        || {
            for point in points.iter_mut() {
                *point = propagator.propagate(point, u, t, dt);
            }
        },
    );
}

/// The weighted manifold mean of `points` by [`StateSpace::mean_and_deviations`] from the
/// first point (the centre, when the set has one; the cubature set has none and starts
/// from its first point; the quaternion block starts its rotation from the chordal mean),
/// with `deviations` filled with `χᵢ ⊟ μ`. The mean is settled to 1e-12 of the points'
/// spread in each tangent coordinate: where the iteration stops is a discrete choice, and
/// the tolerance is tight enough that a stop one pass earlier or later (as round-off on
/// another backend may choose) does not show in the estimates.
pub(crate) fn sigma_mean<Sp, const N: usize, const D: usize>(
    space: &Sp,
    w: &SigmaWeights,
    points: &[SVector<f64, N>],
    deviations: &mut [SVector<f64, D>],
) -> SVector<f64, N>
where
    Sp: StateSpace<N, D>,
{
    const RELATIVE: f64 = 1e-12;
    let start = points.first().copied().unwrap_or_else(SVector::zeros);
    vectorized(
        N * N,
        #[inline(always)]
        || space.mean_and_deviations(points, &w.mean, &start, RELATIVE, deviations),
    )
}

/// The process noise `Q` (tangent, `D×D`) of the step from `x0` over `dt` with input `u`:
/// the input noise through `G = ∂x⁺/∂u` (the model's `W(x, t)` where it has one), plus
/// the additive and per-step parts ([`ProcessNoise`]).
///
/// Errors: [`FilterError::NonFinite`] for a non-finite `W(x, t)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn step_noise<P, Sp, const N: usize, const D: usize, const U: usize>(
    propagator: &P,
    space: &Sp,
    noise: &ProcessNoise<U, D>,
    x0: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
    dt: f64,
) -> Result<SMatrix<f64, D, D>>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    let g: SMatrix<f64, D, U> = input_jacobian_in_chart(propagator, space, x0, u, t, dt);
    let mut q = SMatrix::<f64, D, D>::zeros();
    let w_now = propagator.input_noise_at(x0, t);
    if let Some(w) = &w_now {
        check_finite("input noise W(x, t)", w.as_slice())?;
    }
    process_noise(noise, w_now.as_ref(), space, space, x0, &g, dt, &mut q);
    Ok(q)
}

/// The NIS threshold `gate` asks for on a measurement of size `m` (`None`: no gate).
pub(crate) fn gate_threshold(kalman: &KalmanConfig, gate: Gate, m: usize) -> Option<f64> {
    match gate {
        Gate::Filter => kalman.gate_probability.map(|p| chi2_quantile(p, m)),
        Gate::Off => None,
        Gate::Nis(threshold) => Some(threshold),
    }
}

/// The sigma points' predicted measurements `ẑᵢ` into `zs` and their deviations
/// `(ẑᵢ ⊟ z_ref) − o` into `zdev`, where `o = Σ wᵢ (ẑᵢ ⊟ z_ref)` is the returned offset of
/// their mean from `z_ref`: averaged through the residual, so that an angle wrapping
/// between two points is averaged as an angle.
pub(crate) fn measurement_deviations<H, const N: usize, const M: usize>(
    model: &H,
    points: &[SVector<f64, N>],
    mean_weights: &[f64],
    z_ref: &SVector<f64, M>,
    zs: &mut [SVector<f64, M>],
    zdev: &mut [SVector<f64, M>],
) -> SVector<f64, M>
where
    H: MeasurementModel<N, M>,
{
    let mut zbar_offset = SVector::<f64, M>::zeros();
    for ((pt, wm), zi) in points.iter().zip(mean_weights).zip(zs.iter_mut()) {
        *zi = model.measure(pt);
        zbar_offset += model.residual(zi, z_ref) * *wm;
    }
    for (dz, zi) in zdev.iter_mut().zip(zs.iter()) {
        *dz = model.residual(zi, z_ref) - zbar_offset;
    }
    zbar_offset
}

/// The reset Jacobian `∂[(x0 ⊞ (dx + e)) ⊟ x]/∂e` at `e = 0`: the prior's tangent
/// coordinates at `x0` carried to the posterior's at `x = x0 ⊞ dx`.
pub(crate) fn reset_jacobian<Sp, const N: usize, const D: usize>(
    space: &Sp,
    x0: &SVector<f64, N>,
    dx: &SVector<f64, D>,
    x: &SVector<f64, N>,
) -> SMatrix<f64, D, D>
where
    Sp: StateSpace<N, D>,
{
    jacobian(&SVector::<f64, D>::zeros(), |e| {
        let moved = space.plus(&lift::<Dual<D>, N>(x0), &(lift::<Dual<D>, D>(dx) + e));
        space.minus(&moved, &lift::<Dual<D>, N>(x))
    })
    .1
}

/// The statistically linearised measurement matrix `H = P_xzᵀ P̄⁻¹` of a sigma-point set
/// drawn at `x ⊞ (±√c Lᵢ)` (`LLᵀ = P̄`, the pairs from index `first`), from the
/// measurement deviations `zdev`: with the pairs' weights `1/(2c)` it is exactly
/// `H = Δ L⁻¹ / (2√c)`, `Δᵢ = Δz₊ᵢ − Δz₋ᵢ` — central differences along the factor's
/// columns. `None` when `L` is singular.
///
/// One triangular solve rather than two keeps structural zeros of `H` exactly zero (column
/// `i` of `L` moves only the states from `i` on). With `H` and the effective noise
/// `R + Σ wᵢ eᵢ eᵢᵀ` the Joseph form equals the UKF's `P̄ − K S Kᵀ` in exact arithmetic,
/// without that form's cancellation when an update shrinks a variance by orders of
/// magnitude.
fn statistical_linearization<const D: usize, const M: usize>(
    factor: &SMatrix<f64, D, D>,
    sqrt_scale: f64,
    first: usize,
    zdev: &[SVector<f64, M>],
) -> Option<SMatrix<f64, M, D>> {
    debug_assert_eq!(zdev.len(), first + 2 * D);
    let inv_2s = 0.5 / sqrt_scale;
    let delta_t = SMatrix::<f64, D, M>::from_fn(|i, r| {
        (zdev[first + i][r] - zdev[first + D + i][r]) * inv_2s
    });
    Some(factor.tr_solve_lower_triangular(&delta_t)?.transpose())
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Smoother<N, D>
    for Ukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    fn record_history(&mut self, on: bool) {
        self.history = on.then(Vec::new);
    }

    fn forget_before(&mut self, t: f64) {
        super::smoother::forget_before(&mut self.history, t);
    }

    /// The unscented RTS smoother (Särkkä 2008), with the recorded sigma-point
    /// cross-covariances.
    fn smooth(&self) -> Result<Vec<SmoothedEstimate<N, D>>> {
        unscented_smooth(
            &self.space,
            self.history.as_deref(),
            (self.t, self.x, self.p),
            self.config.kalman.normalization,
        )
    }
}

/// The unscented RTS smoother (Särkkä 2008) of the UKF and the square-root UKF: the
/// backward recursion over `history` (the sigma-point cross-covariances) from the filter's
/// `last` estimate, the states projected back onto the manifold unless `normalization` is
/// `Never`.
pub(crate) fn unscented_smooth<Sp, const N: usize, const D: usize>(
    space: &Sp,
    history: Option<&[PredictRecord<N, D>]>,
    last: (f64, SVector<f64, N>, SMatrix<f64, D, D>),
    normalization: Normalization,
) -> Result<Vec<SmoothedEstimate<N, D>>>
where
    Sp: StateSpace<N, D>,
{
    Ok(rts(space, history.unwrap_or(&[]), last)?
        .into_iter()
        .map(|(t, mut x, p)| {
            if normalization != Normalization::Never {
                space.normalize(&mut x);
            }
            SmoothedEstimate { t, x, p }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Discrete, DiscreteProcessModel};
    use crate::scalar::Scalar;
    use crate::Euclidean;

    /// A random walk of three states (any propagator will do: `factor` reads only `P`).
    struct Still;

    impl DiscreteProcessModel<3, 0> for Still {
        fn step<S: Scalar>(
            &self,
            x: &SVector<S, 3>,
            _u: &SVector<S, 0>,
            _t: f64,
            _dt: f64,
        ) -> SVector<S, 3> {
            *x
        }
    }

    type Filter3 = Ukf<Discrete<Still>, Euclidean, 3, 3, 0>;

    /// A covariance with a negative eigenvalue that no jitter level reaches (−0.5 against
    /// the largest jitter, 1e-6 of the mean diagonal): the repair clamps the eigenvalues,
    /// as [`CholeskyRepair::Jitter`] documents. The factor's `LLᵀ` is symmetric and
    /// positive definite, its positive eigenvalues are the input's and its negative one is
    /// raised to the floor `1e-12·mean(diag)`, with the input's eigenvectors.
    #[test]
    fn an_indefinite_covariance_is_repaired_by_clamping_its_eigenvalues() {
        // P = V diag(2, 1, −0.5) Vᵀ with V a rotation: mean diagonal 2.5/3.
        let v = nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::new(0.3, -0.5, 0.8))
            .into_inner();
        let lambda = [2.0, 1.0, -0.5];
        let p = v
            * SMatrix::<f64, 3, 3>::from_diagonal(&nalgebra::Vector3::from(lambda))
            * v.transpose();
        let level = p.trace() / 3.0;
        let floor = 1e-12 * level;
        let (l, repaired) = Filter3::factor(
            &mut NalgebraFixed,
            CholeskyRepair::Jitter { max_tries: 4 },
            &p,
        )
        .unwrap();
        assert!(repaired);
        let repaired_p = l * l.transpose();
        assert_eq!(repaired_p, repaired_p.transpose(), "symmetric");
        assert!(repaired_p.cholesky().is_some(), "positive definite");
        // The eigen-solve, the recomposition, the factor and LLᵀ each round by a few
        // ulps of the largest eigenvalue: 64 ε·λ_max bounds them all, far below the gaps
        // between the eigenvalues (and 3e-14 against the floor of 8.3e-13).
        let tol = 64.0 * f64::EPSILON * 2.0;
        for (k, want) in lambda.iter().map(|l| l.max(floor)).enumerate() {
            let axis = v.column(k);
            let got = (axis.transpose() * repaired_p * axis)[0];
            assert!((got - want).abs() <= tol, "λ{k}: {got} vs {want}");
            // An eigenvector of the input is one of the repaired matrix.
            let image = repaired_p * axis;
            assert!((image - axis * want).amax() <= tol, "v{k}: {image}");
        }
        // Within round-off that is the clamped matrix itself, down to the floor.
        let clamped =
            v * SMatrix::<f64, 3, 3>::from_diagonal(&nalgebra::Vector3::from(
                lambda.map(|l| l.max(floor)),
            )) * v.transpose();
        assert!((repaired_p - clamped).amax() <= tol);
        let smallest = repaired_p.symmetric_eigenvalues().min();
        assert!(
            smallest > 0.0 && (smallest - floor).abs() <= tol,
            "{smallest}"
        );

        // The policy `Error` refuses the same covariance.
        assert_eq!(
            Filter3::factor(&mut NalgebraFixed, CholeskyRepair::Error, &p),
            Err(FilterError::NotPositiveDefinite {
                which: "state covariance P"
            })
        );
    }
}
