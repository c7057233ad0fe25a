//! The square-root unscented Kalman filter on a manifold.
//!
//! The unscented filter of [`super::Ukf`] — the same sigma points mapped with `⊞`, the same
//! manifold mean, the same `⊟` deviations, measurement handling, gate and process noise —
//! with the covariance carried as its lower Cholesky factor `S` (`P = S Sᵀ`) rather than as
//! `P` (R. van der Merwe and E. A. Wan, "The square-root unscented Kalman filter for state
//! and parameter-estimation", *Proc. IEEE ICASSP 2001*, vol. 6, pp. 3461–3464).
//!
//! The sigma points are drawn from `S` itself, so no state covariance is factored after
//! `P₀` (only the noises `Q` and `R`, for their square roots): each new factor is the
//! triangular factor of a QR decomposition of weighted deviations beside a square root of
//! the noise, and a negative sigma weight (the centre point of Merwe's set with a small
//! `α`, of Julier's with `κ < 0`) is a rank-1 Cholesky downdate. A factor's condition
//! number is the square root of its covariance's, so a posterior whose smallest variance
//! given the others is below round-off of the largest — where the UKF's next Cholesky fails
//! and needs its [`super::CholeskyRepair`] — is still represented, and `S Sᵀ` is positive
//! semi-definite by construction.
//!
//! The QR factorisations are Householder reflections of the compound matrix's transpose,
//! held as a list of its columns in scratch kept between steps (fixed sizes cannot declare
//! a `D × 3D` matrix); the centre point's weight is applied after them as the paper's
//! `cholupdate`, a rank-1 update or downdate by its sign.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::smoother::{PredictRecord, SmoothedEstimate, Smoother};
use super::ukf::{
    check_config, gate_threshold, measurement_deviations, place_sigma_points, propagate_points,
    reset_jacobian, sigma_mean, step_noise, unscented_smooth, MeasurementScratch,
};
use super::{
    CovarianceUpdate, Filter, Gate, Innovation, Normalization, ProcessNoise, SigmaWeights,
    UkfConfig,
};
use crate::backend::{symmetrize, vectorized, Backend, NalgebraFixed};
use crate::error::{check_finite, check_no_overflow, FilterError, Result};
use crate::manifold::StateSpace;
use crate::model::{MeasurementModel, Propagator};

/// The square-root unscented Kalman filter on the model's state space `Sp` (`N` ambient,
/// `D` tangent), carrying the lower Cholesky factor of its tangent covariance.
///
/// It takes the UKF's policy, [`UkfConfig`]: the sigma-point rule, the gate and
/// normalisation, and the update form — [`CovarianceUpdate::Joseph`] (the default) updates
/// the factor in Joseph form with the statistically linearised `H`, by rank-1 updates
/// only (apart from a negative centre weight), as the UKF's Joseph form;
/// [`CovarianceUpdate::Standard`] downdates it by the columns of `K S_z` (the paper's
/// `P̄ − K S Kᵀ`), which fails (an error, the filter unchanged) where an update leaves
/// round-off of a variance. The
/// [`UkfConfig::repair`] policy is not used: the factor is never recomputed from a
/// covariance, and a `P₀` that is not positive semi-definite is refused when the filter is
/// built.
///
/// `B` is the [`Backend`] of the sums it shares with the UKF (the sigma-point
/// cross-covariances); the factor algebra (QR by rotations, rank-1 updates, triangular
/// solves) is its own, on fixed-size matrices.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Srukf<P, Sp, const N: usize, const D: usize, const U: usize, B = NalgebraFixed> {
    propagator: P,
    space: Sp,
    x: SVector<f64, N>,
    /// Lower triangular with a non-negative diagonal, `P = S Sᵀ`.
    s: SMatrix<f64, D, D>,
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
    /// The columns of the compound matrices the factors are triangularised from (scratch).
    #[serde(skip)]
    compound: Vec<SVector<f64, D>>,
    /// Predicted measurements, their deviations and linear misfits per measurement size;
    /// the first also holds the innovation factor's compound matrix (scratch).
    #[serde(skip)]
    measurements: MeasurementScratch,
    /// What the smoother needs, when recording.
    history: Option<Vec<PredictRecord<N, D>>>,
    /// The backend's scratch: not serialised, rebuilt on first use.
    #[serde(skip)]
    backend: B,
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> Srukf<P, Sp, N, D, U>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
{
    /// A square-root UKF at `x0` with tangent covariance `p0` (`D×D`) at time `t0`.
    ///
    /// `p0` may be singular (a state known exactly): its factor then has zero columns.
    /// Errors: [`FilterError::NonFinite`] for a non-finite `x0` or `p0`,
    /// [`FilterError::InvalidConfig`] for a non-finite `t0`, and
    /// [`FilterError::NotPositiveDefinite`] for a `p0` that is not positive semi-definite.
    pub fn new(
        propagator: P,
        space: Sp,
        x0: SVector<f64, N>,
        p0: SMatrix<f64, D, D>,
        noise: ProcessNoise<U, D>,
        t0: f64,
    ) -> Result<Self> {
        super::check_finite_start(&x0, &p0, t0)?;
        let mut backend = NalgebraFixed;
        let s = lower_factor(&mut backend, &p0, "initial covariance P₀")?;
        let mut f = Self {
            propagator,
            space,
            x: x0,
            s,
            t: t0,
            noise,
            config: UkfConfig::default(),
            weights: None,
            points: Vec::new(),
            deviations: Vec::new(),
            offsets: Vec::new(),
            compound: Vec::new(),
            measurements: MeasurementScratch::default(),
            history: None,
            backend,
        };
        f.set_weights()?;
        Ok(f)
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Srukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    /// The same filter (state, factor, policy, recorded history) with its sigma-point sums
    /// on another [`Backend`].
    pub fn with_backend<B2: Backend>(self, backend: B2) -> Srukf<P, Sp, N, D, U, B2> {
        Srukf {
            propagator: self.propagator,
            space: self.space,
            x: self.x,
            s: self.s,
            t: self.t,
            noise: self.noise,
            config: self.config,
            weights: self.weights,
            points: self.points,
            deviations: self.deviations,
            offsets: self.offsets,
            compound: self.compound,
            measurements: MeasurementScratch::default(),
            history: self.history,
            backend,
        }
    }

    /// The same filter with another policy (errors as [`super::Ukf::with_config`]).
    pub fn with_config(mut self, config: UkfConfig) -> Result<Self> {
        check_config(&config)?;
        self.config = config;
        self.set_weights()?;
        Ok(self)
    }

    /// The policy in use.
    pub fn config(&self) -> &UkfConfig {
        &self.config
    }

    /// The sigma-point weights in use.
    pub fn weights(&self) -> Result<SigmaWeights> {
        self.config.sigma_points.weights(D)
    }

    /// The lower Cholesky factor `S` of the tangent covariance (`P = S Sᵀ`): lower
    /// triangular, with a non-negative diagonal (zero along a direction known exactly).
    pub fn sqrt_covariance(&self) -> &SMatrix<f64, D, D> {
        &self.s
    }

    fn set_weights(&mut self) -> Result<()> {
        let w = self.config.sigma_points.weights(D)?;
        let n = w.mean.len();
        self.points = vec![SVector::zeros(); n];
        self.deviations = vec![SVector::zeros(); n];
        self.offsets = vec![SVector::zeros(); n];
        // The predict's compound matrix: the pair points and the columns of √Q.
        self.compound = vec![SVector::zeros(); n + D];
        self.weights = Some(w);
        Ok(())
    }

    /// Rebuilds the scratch after a checkpoint is restored (it is not serialised).
    fn ensure_scratch(&mut self) -> Result<()> {
        if self.weights.is_none() {
            self.set_weights()?;
        }
        Ok(())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> super::SetEstimate<N, D, U>
    for Srukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    /// The covariance factored as `P₀` is (a semi-definite one carried as is).
    fn set_estimate(&mut self, x: SVector<f64, N>, p: SMatrix<f64, D, D>) -> Result<()> {
        check_finite("estimate", x.as_slice())?;
        check_finite("covariance", p.as_slice())?;
        self.s = lower_factor(&mut self.backend, &p, "covariance set")?;
        self.x = x;
        Ok(())
    }
}

/// A lower-triangular factor `S` of `P` (`S Sᵀ = P`): the backend's Cholesky where it
/// succeeds — the factor the UKF draws its sigma points from, bit for bit — else the
/// triangularised semi-definite square root; an indefinite `P` is refused.
fn lower_factor<B: Backend, const D: usize>(
    backend: &mut B,
    p: &SMatrix<f64, D, D>,
    which: &'static str,
) -> Result<SMatrix<f64, D, D>> {
    let sym = symmetrize(p);
    backend
        .cholesky_lower(&sym)
        .or_else(|| psd_square_root(&sym).map(|root| triangularize(&root, &mut Vec::new())))
        .ok_or(FilterError::NotPositiveDefinite { which })
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Filter<N, D, U>
    for Srukf<P, Sp, N, D, U, B>
where
    P: Propagator<N, U>,
    Sp: StateSpace<N, D>,
    B: Backend,
{
    fn time(&self) -> f64 {
        self.t
    }

    /// The UKF's predict, with the predicted factor the triangular factor of
    /// `[√wᵢ (χᵢ⁺ ⊟ x̄⁺) | √Q]` and a rank-1 downdate for a negative centre weight.
    ///
    /// Errors beside [`Filter::predict`]'s: [`FilterError::NotPositiveDefinite`] when the
    /// process noise `Q` is not positive semi-definite, or when a negative centre weight
    /// would leave a predicted covariance that is not positive definite (which the UKF
    /// would repair at its next draw).
    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        if !super::step_moves::<_, N, U>(&self.propagator, u, dt)? {
            return Ok(());
        }
        self.ensure_scratch()?;
        let (x0, s0) = (self.x, self.s);
        let w = self
            .weights
            .as_ref()
            .expect("weights are set at construction");
        place_sigma_points(
            &self.space,
            w,
            &x0,
            &s0,
            &mut self.points,
            &mut self.offsets,
        );
        propagate_points(&self.propagator, &mut self.points, u, self.t, dt);
        let mut x = sigma_mean(&self.space, w, &self.points, &mut self.deviations);
        let cross = if self.history.is_some() {
            self.backend
                .weighted_outer(&self.offsets, &self.deviations, &w.cov)
        } else {
            SMatrix::zeros()
        };
        let q = step_noise(
            &self.propagator,
            &self.space,
            &self.noise,
            &x0,
            u,
            self.t,
            dt,
        )?;
        let q_root = psd_square_root(&q).ok_or(FilterError::NotPositiveDefinite {
            which: "process noise Q",
        })?;
        let first = w.first_pair();
        let s = weighted_factor(&q_root, &self.deviations, &w.cov, first, &mut self.compound)
            .ok_or(FilterError::NotPositiveDefinite {
                which: "predicted covariance (downdate by a negative sigma weight)",
            })?;
        check_no_overflow("predicted state", x.as_slice())?;
        check_factor("predicted covariance", &s)?;
        if self.config.kalman.normalization == Normalization::Always {
            self.space.normalize(&mut x);
        }
        if let Some(history) = &mut self.history {
            history.push(PredictRecord {
                t0: self.t,
                x_filtered: x0,
                p_filtered: outer(&s0),
                cross,
                t1: self.t + dt,
                x_predicted: x,
                p_predicted: outer(&s),
            });
        }
        self.x = x;
        self.s = s;
        self.t += dt;
        Ok(())
    }

    /// The UKF's update, with the innovation covariance's factor `S_z` the triangular
    /// factor of `[√wᵢ (ẑᵢ ⊟ ẑ) | √R]` (a downdate for a negative centre weight), the gain
    /// `K = P_xz S_z⁻ᵀ S_z⁻¹` by two triangular solves, and the factor updated in the
    /// configured form.
    ///
    /// Errors beside [`Filter::update_gated`]'s: [`FilterError::NotPositiveDefinite`] when
    /// `R` is not positive semi-definite, when `S` is singular, or when a downdate (a
    /// negative centre weight, or the standard form) would leave a covariance that is not
    /// positive definite.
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
        self.ensure_scratch()?;
        let (x0, s0) = (self.x, self.s);
        let w = self
            .weights
            .as_ref()
            .expect("weights are set at construction");
        place_sigma_points(
            &self.space,
            w,
            &x0,
            &s0,
            &mut self.points,
            &mut self.offsets,
        );
        let z_ref = model.measure(&x0);
        check_finite("predicted measurement", z_ref.as_slice())?;
        let gate = gate_threshold(&self.config.kalman, gate, M);
        let (zs, zdev, linear_misfit) = self.measurements.get::<M>(self.points.len());
        let zbar_offset = measurement_deviations(model, &self.points, &w.mean, &z_ref, zs, zdev);
        let r_root = psd_square_root(&symmetrize(&r)).ok_or(FilterError::NotPositiveDefinite {
            which: "measurement noise R",
        })?;
        let not_pd = FilterError::NotPositiveDefinite {
            which: "innovation covariance S",
        };
        let first = w.first_pair();
        // The predicted measurements are spent: their buffer holds the compound matrix.
        let sz = weighted_factor(&r_root, zdev, &w.cov, first, zs).ok_or(not_pd.clone())?;
        // The state deviations are the tangent offsets the points were drawn at, as the
        // UKF takes them.
        let pxz: SMatrix<f64, D, M> = self.backend.weighted_outer(&self.offsets, zdev, &w.cov);
        let nu = model.residual(z, &z_ref) - zbar_offset;
        check_finite("innovation", nu.as_slice())?;
        let (nis, gain) = square_root_gain(&sz, &pxz, &nu).ok_or(not_pd)?;
        let mut record = Innovation {
            t: self.t,
            residual: nu,
            covariance: outer(&sz),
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
        let mut s = match self.config.kalman.update {
            CovarianceUpdate::Joseph => {
                // (I − K H) S̄ = S̄ − K (H S̄), and with the pairs drawn along S̄'s columns
                // H S̄ = Δ / (2√c), Δᵢ = Δz₊ᵢ − Δz₋ᵢ: the central differences themselves,
                // with no solve by S̄ (which may be singular here).
                let inv_2s = 0.5 / w.scale.sqrt();
                let mut shrunk = s0;
                for i in 0..D {
                    let hs = (zdev[first + i] - zdev[first + D + i]) * inv_2s;
                    shrunk.set_column(i, &(s0.column(i) - gain * hs));
                }
                // The misfits eᵢ = Δzᵢ − H oᵢ of the UKF's effective noise
                // R + Σ wᵢ eᵢ eᵢᵀ: (Δz₊ᵢ + Δz₋ᵢ)/2 for both points of pair i (their
                // offsets are ±√c S̄ᵢ), Δz₀ for the centre (offset 0).
                if w.has_center {
                    linear_misfit[0] = zdev[0];
                }
                for i in 0..D {
                    let e = (zdev[first + i] + zdev[first + D + i]) * 0.5;
                    linear_misfit[first + i] = e;
                    linear_misfit[first + D + i] = e;
                }
                let r_eff = weighted_factor(&r_root, linear_misfit, &w.cov, first, zs).ok_or(
                    FilterError::NotPositiveDefinite {
                        which: "effective measurement noise (downdate by a negative sigma weight)",
                    },
                )?;
                // [(I − K H) S̄ | K √R_eff]
                let rows = &mut self.compound;
                let mut count = 0;
                for col in shrunk.column_iter() {
                    put(rows, &mut count, col.into_owned());
                }
                for col in r_eff.column_iter() {
                    put(rows, &mut count, gain * col);
                }
                qr_factor(&mut rows[..count])
            }
            CovarianceUpdate::Standard => {
                let u = gain * sz;
                let mut s = s0;
                for j in 0..M {
                    let mut col = u.column(j).into_owned();
                    if !rank_one_downdate(&mut s, &mut col) {
                        return Err(FilterError::NotPositiveDefinite {
                            which: "updated covariance (downdate by K S_z)",
                        });
                    }
                }
                s
            }
        };
        if !Sp::EUCLIDEAN && self.config.kalman.reset_covariance {
            let reset = reset_jacobian(&self.space, &x0, &dx, &x);
            s = triangularize(&(reset * s), &mut self.compound);
        }
        check_no_overflow("updated state", x.as_slice())?;
        check_factor("updated covariance", &s)?;
        if self.config.kalman.normalization != Normalization::Never {
            self.space.normalize(&mut x);
        }
        self.x = x;
        self.s = s;
        Ok(record)
    }

    fn estimate(&self) -> SVector<f64, N> {
        self.x
    }

    /// `S Sᵀ`, symmetrised.
    fn covariance(&self) -> SMatrix<f64, D, D> {
        outer(&self.s)
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Smoother<N, D>
    for Srukf<P, Sp, N, D, U, B>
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

    /// The UKF's unscented RTS smoother (Särkkä 2008) on the same record: the sigma-point
    /// cross-covariances, and the filtered and predicted covariances formed from their
    /// factors.
    fn smooth(&self) -> Result<Vec<SmoothedEstimate<N, D>>> {
        unscented_smooth(
            &self.space,
            self.history.as_deref(),
            (self.t, self.x, self.covariance()),
            self.config.kalman.normalization,
        )
    }
}

/// `S Sᵀ`, symmetrised.
fn outer<const K: usize>(s: &SMatrix<f64, K, K>) -> SMatrix<f64, K, K> {
    symmetrize(&(s * s.transpose()))
}

/// [`FilterError::NonFinite`] for a non-finite entry of the factor `s`,
/// [`FilterError::Overflow`] when its covariance's squared norm could overflow
/// (`‖S Sᵀ‖_F ≤ tr(S Sᵀ) = ‖S‖²_F`): the covariance reported must be usable.
fn check_factor<const K: usize>(what: &'static str, s: &SMatrix<f64, K, K>) -> Result<()> {
    check_finite(what, s.as_slice())?;
    let trace = s.norm_squared();
    if (trace * trace).is_finite() {
        Ok(())
    } else {
        Err(FilterError::Overflow { what })
    }
}

/// `(νᵀ S⁻¹ ν, P_xz S⁻¹)` from the factor `S_z` of `S`: two triangular solves each, no
/// factorisation. `None` when `S_z` is singular.
fn square_root_gain<const D: usize, const M: usize>(
    sz: &SMatrix<f64, M, M>,
    pxz: &SMatrix<f64, D, M>,
    nu: &SVector<f64, M>,
) -> Option<(f64, SMatrix<f64, D, M>)> {
    let whitened = sz.solve_lower_triangular(nu)?;
    let half = sz.solve_lower_triangular(&pxz.transpose())?;
    let gain_t = sz.tr_solve_lower_triangular(&half)?;
    Some((whitened.norm_squared(), gain_t.transpose()))
}

/// Below this fraction of its variance, per dimension, a variable of a positive
/// semi-definite matrix is taken as determined by the others ([`psd_square_root`]): a few
/// times the round-off that `K` rank-1 eliminations leave in the remainder.
const PIVOT_TOLERANCE: f64 = 32.0 * f64::EPSILON;

/// A square root `B` (`B Bᵀ = A` to round-off; a permuted lower triangle) of a symmetric
/// positive semi-definite `A`, such as a rank-deficient `Q = G W Gᵀ`; `None` when `A` is
/// not positive semi-definite beyond round-off.
///
/// Cholesky, pivoted on the largest remaining fraction of a variable's own variance (the
/// scale-free pivot: metres beside radians), stopping when every remaining variable keeps
/// less than [`PIVOT_TOLERANCE`]`·K` of its variance. The pivoting bounds what is dropped
/// by that fraction of the variances themselves; unpivoted, a variable near-determined
/// early could carry correlations of `√tolerance` into the columns dropped.
pub(crate) fn psd_square_root<const K: usize>(
    a: &SMatrix<f64, K, K>,
) -> Option<SMatrix<f64, K, K>> {
    let tol = PIVOT_TOLERANCE * K as f64;
    let variance: [f64; K] = std::array::from_fn(|i| a[(i, i)]);
    if variance.iter().any(|v| !(*v >= 0.0 && v.is_finite())) {
        return None;
    }
    let mut rest = symmetrize(a);
    let mut root = SMatrix::<f64, K, K>::zeros();
    let mut done = [false; K];
    for col in 0..K {
        let mut pivot = None;
        let mut largest = tol;
        for i in 0..K {
            if !done[i] && variance[i] > 0.0 {
                let kept = rest[(i, i)] / variance[i];
                if kept > largest {
                    (pivot, largest) = (Some(i), kept);
                }
            }
        }
        let Some(k) = pivot else { break };
        let d = rest[(k, k)].sqrt();
        done[k] = true;
        root[(k, col)] = d;
        for i in 0..K {
            if !done[i] {
                root[(i, col)] = rest[(i, k)] / d;
            }
        }
        for j in 0..K {
            if done[j] {
                continue;
            }
            let bj = root[(j, col)];
            for i in 0..K {
                if !done[i] {
                    rest[(i, j)] -= root[(i, col)] * bj;
                }
            }
        }
    }
    // What is left must be zero to round-off, off the diagonal too (an indefinite
    // remainder can hide there behind small variances).
    for j in 0..K {
        for i in 0..K {
            if !done[i] && !done[j] {
                let (left, bound) = (rest[(i, j)].abs(), tol * (variance[i] * variance[j]).sqrt());
                if left.is_nan() || left > bound {
                    return None;
                }
            }
        }
    }
    Some(root)
}

/// The lower-triangular factor `L` (non-negative diagonal) with `L Lᵀ = Σᵢ aᵢ aᵢᵀ` for the
/// columns `aᵢ` of a compound matrix `A`: the `R` of the QR decomposition of `Aᵀ` (whose
/// rows are the `aᵢ`), transposed, by Householder reflections; the `aᵢ` are overwritten.
///
/// A reflection combines whole rows, `aᵢ −= τ vᵢ Σₖ vₖ aₖ`: sums of contiguous vectors, not
/// a walk down strided columns.
pub(crate) fn qr_factor<const K: usize>(rows: &mut [SVector<f64, K>]) -> SMatrix<f64, K, K> {
    vectorized(
        K * K,
        #[inline(always)]
        || householder(rows),
    )
}

/// [`qr_factor`]'s work.
#[inline(always)]
fn householder<const K: usize>(rows: &mut [SVector<f64, K>]) -> SMatrix<f64, K, K> {
    let mut l = SMatrix::<f64, K, K>::zeros();
    for j in 0..K.min(rows.len()) {
        let (head, tail) = rows[j..].split_at_mut(1);
        let head = &mut head[0];
        let x0 = head[j];
        let rest: f64 = tail.iter().map(|r| r[j] * r[j]).sum();
        if rest == 0.0 {
            // Nothing below to reflect away: the row is `R`'s already, up to its sign.
            let sign = if x0 < 0.0 { -1.0 } else { 1.0 };
            for c in j..K {
                l[(c, j)] = sign * head[c];
            }
            continue;
        }
        let norm = (x0 * x0 + rest).sqrt();
        // v = x − α e₀ with α = −sign(x₀)‖x‖: no cancellation in v₀ = x₀ − α.
        let alpha = if x0 < 0.0 { norm } else { -norm };
        let v0 = x0 - alpha;
        let tau = 2.0 / (v0 * v0 + rest);
        let mut w = *head * v0;
        for r in tail.iter() {
            w += r * r[j];
        }
        *head -= w * (tau * v0);
        for r in tail.iter_mut() {
            let t = tau * r[j];
            *r -= w * t;
            r[j] = 0.0;
        }
        // Row j of R is `head` now, `R_jj = α`: L's column j with the sign making its
        // diagonal ‖x‖.
        let sign = alpha.signum();
        l[(j, j)] = norm;
        for c in j + 1..K {
            l[(c, j)] = sign * head[c];
        }
    }
    l
}

/// [`qr_factor`] of the columns of `a` (`L Lᵀ = A Aᵀ`), with `rows` as the scratch.
pub(crate) fn triangularize<const K: usize>(
    a: &SMatrix<f64, K, K>,
    rows: &mut Vec<SVector<f64, K>>,
) -> SMatrix<f64, K, K> {
    let mut count = 0;
    for col in a.column_iter() {
        put(rows, &mut count, col.into_owned());
    }
    qr_factor(&mut rows[..count])
}

/// Writes `x` at `rows[*count]` (growing `rows` only when it is short) and counts it.
fn put<const K: usize>(rows: &mut Vec<SVector<f64, K>>, count: &mut usize, x: SVector<f64, K>) {
    if *count < rows.len() {
        rows[*count] = x;
    } else {
        rows.push(x);
    }
    *count += 1;
}

/// `L Lᵀ + x xᵀ` in place for lower-triangular `L` with a non-negative diagonal, by one
/// Givens rotation per coordinate; `x` is consumed. Never fails: a zero diagonal (a
/// direction of no variance) rotates `x` into its place.
pub(crate) fn rank_one_update<const K: usize>(l: &mut SMatrix<f64, K, K>, x: &mut SVector<f64, K>) {
    let (ls, xs) = (l.as_mut_slice(), x.as_mut_slice());
    for k in 0..K {
        let xk = xs[k];
        if xk == 0.0 {
            continue;
        }
        let lkk = ls[k * K + k];
        let mut r = (lkk * lkk + xk * xk).sqrt();
        if !(r > 1e-150 && r < 1e150) {
            // Squares that underflow or overflow: the slower scaled form.
            r = lkk.hypot(xk);
        }
        let inv = 1.0 / r;
        let (c, s) = (lkk * inv, xk * inv);
        ls[k * K + k] = r;
        let col = &mut ls[k * K + k + 1..(k + 1) * K];
        for (li, xi) in col.iter_mut().zip(&mut xs[k + 1..]) {
            let (a, b) = (*li, *xi);
            *li = c * a + s * b;
            *xi = c * b - s * a;
        }
    }
}

/// `L Lᵀ − x xᵀ` in place for lower-triangular `L` (LINPACK's hyperbolic rotations);
/// `x` is consumed. `false`, with `L` half-changed, when the result would not be positive
/// definite along a coordinate `x` touches.
pub(crate) fn rank_one_downdate<const K: usize>(
    l: &mut SMatrix<f64, K, K>,
    x: &mut SVector<f64, K>,
) -> bool {
    let (ls, xs) = (l.as_mut_slice(), x.as_mut_slice());
    for k in 0..K {
        let xk = xs[k];
        if xk == 0.0 {
            continue;
        }
        let lkk = ls[k * K + k];
        // (L − x)(L + x): no cancellation in the square of a difference.
        let r2 = (lkk - xk) * (lkk + xk);
        if r2.is_nan() || r2 <= 0.0 {
            return false;
        }
        let r = r2.sqrt();
        let inv = 1.0 / lkk;
        let (c, s) = (r * inv, xk * inv);
        let inv_c = lkk / r;
        ls[k * K + k] = r;
        let col = &mut ls[k * K + k + 1..(k + 1) * K];
        for (li, xi) in col.iter_mut().zip(&mut xs[k + 1..]) {
            let a = (*li - s * *xi) * inv_c;
            *li = a;
            *xi = c * *xi - s * a;
        }
    }
    true
}

/// The lower factor of `B Bᵀ + Σⱼ wⱼ vⱼ vⱼᵀ` as the paper forms it: the triangular factor of
/// the QR decomposition of `[B | √wⱼ vⱼ]` over the points from `first` on (the pairs, whose
/// weights are positive), then the centre point before `first` as a rank-1 update or, for
/// a negative weight, downdate (any other non-positive weight likewise, after the
/// updates). `rows` is the compound matrix's scratch. `None` when a downdate would leave
/// the factor not positive definite.
fn weighted_factor<const K: usize>(
    root: &SMatrix<f64, K, K>,
    v: &[SVector<f64, K>],
    w: &[f64],
    first: usize,
    rows: &mut Vec<SVector<f64, K>>,
) -> Option<SMatrix<f64, K, K>> {
    let mut count = 0;
    for col in root.column_iter() {
        if col.iter().any(|c| *c != 0.0) {
            put(rows, &mut count, col.into_owned());
        }
    }
    for (vj, &wj) in v.iter().zip(w).skip(first) {
        if wj > 0.0 {
            put(rows, &mut count, vj * wj.sqrt());
        }
    }
    let mut l = qr_factor(&mut rows[..count]);
    let rank_one = |j: usize, wj: f64| j < first || wj <= 0.0;
    for (j, (vj, &wj)) in v.iter().zip(w).enumerate() {
        if rank_one(j, wj) && wj > 0.0 {
            rank_one_update(&mut l, &mut (vj * wj.sqrt()));
        }
    }
    for (j, (vj, &wj)) in v.iter().zip(w).enumerate() {
        if rank_one(j, wj) && wj < 0.0 && !rank_one_downdate(&mut l, &mut (vj * (-wj).sqrt())) {
            return None;
        }
    }
    Some(l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Discrete, DiscreteProcessModel};
    use crate::scalar::Scalar;
    use crate::{Euclidean, SigmaPoints};

    /// A quadratic map of two states: the mean of the propagated points moves off the
    /// propagated centre by the points' spread, so the centre's deviation is not round-off.
    struct Bend(f64);

    impl DiscreteProcessModel<2, 0> for Bend {
        fn step<S: Scalar>(
            &self,
            x: &SVector<S, 2>,
            _u: &SVector<S, 0>,
            _t: f64,
            _dt: f64,
        ) -> SVector<S, 2> {
            let k = S::from_f64(self.0);
            SVector::<S, 2>::new(x[0] + x[1] * x[1] * k, x[1] - x[0] * x[0] * k)
        }
    }

    fn bent(curvature: f64, kappa: f64) -> Srukf<Discrete<Bend>, Euclidean, 2, 2, 0> {
        let p0 = SMatrix::<f64, 2, 2>::new(1.0, 0.3, 0.3, 0.5);
        let noise = ProcessNoise::additive(SMatrix::zeros());
        let config = UkfConfig::default().with_sigma_points(SigmaPoints::Julier { kappa });
        Srukf::new(
            Discrete(Bend(curvature)),
            Euclidean,
            SVector::<f64, 2>::new(0.2, -0.1),
            p0,
            noise,
            0.0,
        )
        .unwrap()
        .with_config(config)
        .unwrap()
    }

    /// Julier's points with `κ = −1` on two states: a centre weight of −1. The predicted
    /// factor is that of `Σ wᵢ dᵢ dᵢᵀ` with the centre's term subtracted — measured 8 % of
    /// the covariance's trace here, so the downdate is what makes the factor right — and a
    /// centre weight that would leave no covariance at all is refused, the filter
    /// unchanged.
    #[test]
    fn a_negative_centre_weight_is_a_downdate() {
        let mut f = bent(0.3, -1.0);
        let w = f.weights().unwrap();
        assert_eq!(w.cov[0], -1.0);
        f.predict(&SVector::zeros(), 1.0).unwrap();
        let mut want = SMatrix::<f64, 2, 2>::zeros();
        for (d, wi) in f.deviations.iter().zip(&w.cov) {
            want += d * d.transpose() * *wi;
        }
        let got = f.covariance();
        assert!((got - want).amax() < 1e-14 * want.amax(), "{got} vs {want}");
        let centre = f.deviations[0].norm_squared();
        assert!(centre > 0.05 * want.trace(), "{centre:e}");

        // Points far apart on a strongly bent map: Σ wᵢ dᵢ dᵢᵀ is indefinite.
        let mut g = bent(3.0, -1.9);
        let before = (g.estimate(), *g.sqrt_covariance(), g.time());
        assert_eq!(
            g.predict(&SVector::zeros(), 1.0),
            Err(FilterError::NotPositiveDefinite {
                which: "predicted covariance (downdate by a negative sigma weight)"
            })
        );
        assert_eq!((g.estimate(), *g.sqrt_covariance(), g.time()), before);
    }

    /// A fixed, well-spread lower factor (positive diagonal) of size 5.
    fn factor() -> SMatrix<f64, 5, 5> {
        let b = SMatrix::<f64, 5, 5>::from_fn(|r, c| ((r * 7 + c * 3) % 11) as f64 / 11.0 - 0.4);
        crate::backend::cholesky_lower(&(b * b.transpose() + SMatrix::identity() * 0.2))
            .expect("positive definite")
    }

    fn lower(l: &SMatrix<f64, 5, 5>) -> bool {
        (0..5).all(|c| l[(c, c)] >= 0.0 && (0..c).all(|r| l[(r, c)] == 0.0))
    }

    /// The update and the downdate change `L Lᵀ` by `± x xᵀ` to round-off, keep `L` lower
    /// triangular with a non-negative diagonal, and undo each other; a downdate past
    /// positive definiteness is refused.
    #[test]
    fn rank_one_update_and_downdate_add_and_remove_an_outer_product() {
        let l0 = factor();
        let p0 = l0 * l0.transpose();
        let x = SVector::<f64, 5>::new(0.3, -1.2, 0.0, 0.7, 2.0);
        let mut l = l0;
        rank_one_update(&mut l, &mut x.clone());
        assert!(lower(&l));
        let want = p0 + x * x.transpose();
        assert!((l * l.transpose() - want).amax() < 1e-14 * want.amax());
        assert!(rank_one_downdate(&mut l, &mut x.clone()));
        assert!(lower(&l));
        assert!((l - l0).amax() < 1e-13, "{}", (l - l0).amax());
        // Removing more than there is along some direction.
        let mut l = l0;
        assert!(!rank_one_downdate(&mut l, &mut (x * 10.0)));
    }

    /// Triangularising a full square root gives the Cholesky factor of its product.
    #[test]
    fn triangularize_is_the_cholesky_factor_of_the_product() {
        let a = SMatrix::<f64, 5, 5>::from_fn(|r, c| ((r * 5 + c * 2) % 7) as f64 - 3.0);
        let l = triangularize(&a, &mut Vec::new());
        assert!(lower(&l));
        let want = crate::backend::cholesky_lower(&(a * a.transpose())).unwrap();
        assert!((l - want).amax() < 1e-12, "{}", (l - want).amax());
    }

    /// A rank-2 `Q = G Gᵀ` in mixed units (1e-12 beside 1) has a root with that product
    /// and two non-zero columns; an indefinite matrix has none.
    #[test]
    fn psd_square_root_of_a_singular_matrix_and_refusal_of_an_indefinite_one() {
        let g = SMatrix::<f64, 4, 2>::new(1e-6, 0.0, 2e-6, 1e-6, 0.5, -1.0, 3.0, 0.25);
        let q = g * g.transpose();
        let root = psd_square_root(&q).unwrap();
        let back = root * root.transpose();
        for i in 0..4 {
            for j in 0..4 {
                let scale = (q[(i, i)] * q[(j, j)]).sqrt();
                assert!((back[(i, j)] - q[(i, j)]).abs() <= 1e-14 * scale, "{i},{j}");
            }
        }
        let columns = (0..4).filter(|&c| root.column(c).amax() > 0.0).count();
        assert_eq!(columns, 2);
        let indefinite = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 1.0);
        assert!(psd_square_root(&indefinite).is_none());
        let hidden = SMatrix::<f64, 2, 2>::new(0.0, 1.0, 1.0, 0.0);
        assert!(psd_square_root(&hidden).is_none());
        assert_eq!(
            psd_square_root(&SMatrix::<f64, 3, 3>::zeros()),
            Some(SMatrix::zeros())
        );
    }
}
