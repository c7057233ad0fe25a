//! Estimation engines behind one interface, [`Filter`].
//!
//! - [`Ekf`]: the extended Kalman filter on the raw ambient state (the reference paper's
//!   additive EKF), covariance `N×N`.
//! - [`Eskf`]: the error-state (multiplicative) EKF: nominal state propagated by the model,
//!   covariance `D×D` in the tangent space, corrections injected with `⊞`, covariance reset.
//! - [`Ukf`]: the unscented filter on the manifold (sigma points mapped with `⊞`).
//! - [`Srukf`]: the square-root UKF, the same filter carrying the Cholesky factor of its
//!   covariance (QR and rank-1 updates, never a factorisation after `P₀`).
//! - The iterated EKF and error-state EKF: the first two with [`KalmanConfig::iterated`],
//!   whose update runs Gauss–Newton to the MAP estimate ([`IteratedUpdate`]).
//!
//! - [`Engine`]: any of them, chosen at run time by an [`EngineKind`] (`"ekf"`, `"eskf"`,
//!   `"ukf"`, `"iekf"`, `"ieskf"`, `"srukf"`, `"pf"`), built by a [`FilterBuilder`] from one
//!   tangent-space `P₀`.
//! - [`Smoother`]: each engine's fixed-interval smoother (RTS, unscented RTS), and
//!   [`FixedLag`], any of them smoothed with a fixed lag while it runs
//!   ([`FixedLagRecorder`] keeps every lagged estimate).
//!
//! The Kalman engines are [`Kalman`] with a different *chart* (the coordinates the covariance
//! lives in), so they share every line of the predict and update. All Jacobians — `Φ`, `G`,
//! `H`, the reset — come from autodiff through the model and the chart's `⊞`/`⊟`.

mod by_name;
mod fixed_lag;
mod imm;
mod kalman;
mod lagged;
mod linearize;
mod nominal;
mod particle;
pub(crate) mod smoother;
mod srukf;
mod ukf;

pub use by_name::{Engine, EngineKind, FilterBuilder, InitialCovariance};
pub use fixed_lag::FixedLag;
pub use imm::{Imm, ModeProbabilities, SetEstimate};
pub use kalman::{Ekf, Eskf, Kalman};
pub use lagged::FixedLagRecorder;
pub use nominal::{Nominal, NominalCost, NominalPass};
pub use particle::{ParticleConfig, ParticleFilter};
pub use smoother::{PredictRecord, SmoothedEstimate, Smoother};
pub use srukf::Srukf;
pub use ukf::{CholeskyRepair, SigmaPoints, SigmaWeights, Ukf, UkfConfig};

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{FilterError, Result};
use crate::model::MeasurementModel;

/// The interface every engine shares: predict with an input over a step, update with a
/// measurement model and a measurement, read the estimate and its covariance.
///
/// `N` is the ambient state size, `D` the tangent size of the model's state space (the
/// size of [`Filter::covariance`], whatever the engine's internal coordinates), `U` the
/// input size.
pub trait Filter<const N: usize, const D: usize, const U: usize> {
    /// The filter's current time (s).
    fn time(&self) -> f64;

    /// Propagates over `dt` seconds with input `u` held constant.
    ///
    /// Errors: [`FilterError::InvalidStep`] for a negative or non-finite `dt`,
    /// [`FilterError::NonFinite`] for a non-finite input or a diverged result. On error the
    /// filter is unchanged.
    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()>;

    /// Propagates to time `t` (an asynchronous measurement's stamp) with input `u`.
    fn predict_to(&mut self, u: &SVector<f64, U>, t: f64) -> Result<()> {
        let now = self.time();
        if t < now {
            return Err(FilterError::TimeWentBackwards { now, at: t });
        }
        self.predict(u, t - now)
    }

    /// Fuses measurement `z` of `model` at the current time, gated by the filter's own
    /// policy ([`KalmanConfig::gate_probability`]).
    ///
    /// A measurement rejected by the gate returns `Ok` with `accepted = false` and leaves the
    /// filter unchanged; so does any error.
    fn update<H, const M: usize>(&mut self, model: &H, z: &SVector<f64, M>) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>,
    {
        self.update_gated(model, z, Gate::Filter)
    }

    /// [`Filter::update`] with the gate given for this measurement (a sensor with its own
    /// gate probability, a pseudo-measurement never gated).
    fn update_gated<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        gate: Gate,
    ) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>;

    /// The state estimate (ambient coordinates).
    fn estimate(&self) -> SVector<f64, N>;

    /// The estimate's covariance in the tangent space of the model's state space, so that
    /// every engine reports in the same coordinates.
    fn covariance(&self) -> SMatrix<f64, D, D>;
}

/// Which χ² gate a measurement update applies.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Gate {
    /// The filter's own policy ([`KalmanConfig::gate_probability`]).
    #[default]
    Filter,
    /// None: every measurement is fused.
    Off,
    /// Reject when the NIS exceeds this threshold (e.g. [`Gate::probability`]'s).
    Nis(f64),
}

impl Gate {
    /// The gate at the χ²(`m`) quantile of `probability` (e.g. 0.9999 for a 4-σ-like gate
    /// on a 3-vector).
    ///
    /// Errors: [`FilterError::InvalidConfig`] unless `0 < probability < 1` and `m > 0`.
    pub fn probability(probability: f64, m: usize) -> Result<Gate> {
        if !(probability > 0.0 && probability < 1.0) || m == 0 {
            return Err(FilterError::InvalidConfig {
                what: format!(
                    "gate probability {probability} must be in (0, 1) for a measurement of size {m} > 0"
                ),
            });
        }
        Ok(Gate::Nis(crate::stats::chi2_quantile(probability, m)))
    }
}

/// The checks every engine makes before a predict: an error for a negative or non-finite
/// `dt` ([`FilterError::InvalidStep`]), a non-finite input, or one outside the model's
/// domain ([`FilterError::InputOutOfDomain`]); `false` for `dt = 0` (nothing to do).
pub(crate) fn step_moves<P, const N: usize, const U: usize>(
    propagator: &P,
    u: &SVector<f64, U>,
    dt: f64,
) -> Result<bool>
where
    P: crate::model::Propagator<N, U>,
{
    if !(dt.is_finite() && dt >= 0.0) {
        return Err(FilterError::InvalidStep { dt });
    }
    crate::error::check_finite("input u", u.as_slice())?;
    if dt == 0.0 {
        return Ok(false);
    }
    propagator
        .check_input(u, dt)
        .map_err(|what| FilterError::InputOutOfDomain { what })?;
    Ok(true)
}

/// Checks an engine's start: `x0`, `p0` and `t0` finite.
pub(crate) fn check_finite_start<const N: usize, const K: usize>(
    x0: &SVector<f64, N>,
    p0: &SMatrix<f64, K, K>,
    t0: f64,
) -> Result<()> {
    crate::error::check_finite("initial state", x0.as_slice())?;
    crate::error::check_finite("initial covariance", p0.as_slice())?;
    if !t0.is_finite() {
        return Err(FilterError::InvalidConfig {
            what: format!("initial time {t0} is not finite"),
        });
    }
    Ok(())
}

/// [`check_finite_start`], and `p0` positive semi-definite to round-off (it factors with a
/// jitter of 1e-12 of its largest variance, or of 1): the Kalman engines' start.
pub(crate) fn check_start<const N: usize, const K: usize>(
    x0: &SVector<f64, N>,
    p0: &SMatrix<f64, K, K>,
    t0: f64,
) -> Result<()> {
    check_finite_start(x0, p0, t0)?;
    let scale = p0.diagonal().amax().max(1.0);
    let jitter = SMatrix::<f64, K, K>::identity() * (1e-12 * scale);
    if (p0 + jitter).cholesky().is_none() {
        return Err(FilterError::NotPositiveDefinite {
            which: "initial covariance",
        });
    }
    Ok(())
}

/// The record of one measurement update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Innovation<const M: usize> {
    /// Time of the update (s).
    pub t: f64,
    /// The innovation `ν = z ⊟ h(x̄)`.
    pub residual: SVector<f64, M>,
    /// Its covariance `S = H P̄ Hᵀ + R`.
    pub covariance: SMatrix<f64, M, M>,
    /// The normalised innovation squared `νᵀ S⁻¹ ν` (χ² with `M` degrees of freedom when
    /// the filter is consistent).
    pub nis: f64,
    /// False when the gate rejected the measurement (the filter was left unchanged).
    pub accepted: bool,
    /// How many linearisations of the measurement model the update used: 1, or up to
    /// [`IteratedUpdate::max_iterations`] for an accepted iterated update.
    #[serde(default = "one")]
    pub iterations: u32,
}

/// [`Innovation::iterations`] of a record written without it.
fn one() -> u32 {
    1
}

/// The covariance measurement-update form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum CovarianceUpdate {
    /// `P = (I − KH) P̄ (I − KH)ᵀ + K R Kᵀ`: keeps P symmetric positive semi-definite even
    /// with round-off (the paper's eq. 36). The UKF uses its statistically linearised `H`
    /// and an effective `R` that keep it exactly `P̄ − K S Kᵀ` in exact arithmetic.
    #[default]
    Joseph,
    /// `P = P̄ − K H P̄`, then symmetrised `(P + Pᵀ)/2`: cheaper, less robust.
    Standard,
}

/// When the state is projected back onto its manifold ([`crate::StateSpace::normalize`],
/// e.g. quaternion renormalisation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Normalization {
    /// Never: the raw state drifts off the manifold.
    Never,
    /// After each measurement update.
    AfterUpdate,
    /// After every predict and every update.
    #[default]
    Always,
}

/// How input noise becomes process noise: `Q = G W Gᵀ · s(ΔT)`, with `G = ∂x⁺/∂u` of the
/// step (≈ `C ΔT`, `C = ∂f/∂u`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum InputNoiseScaling {
    /// `Q = C W Cᵀ ΔT²`: consistent when `W` holds per-sample variances (erratum 3 of the
    /// reference paper) and each predict spans one sample interval. A predict split at a
    /// measurement stamp between two input samples gives `W(ΔT₁² + ΔT₂²) < W ΔT²` (the
    /// one sample's error is counted as two independent ones); where streams split the
    /// input's intervals, give `W` as a density (σ² · interval) with [`InputNoiseScaling::Dt`].
    #[default]
    DtSquared,
    /// `Q = C W Cᵀ ΔT`: the paper's eq. 29 as printed (1/ΔT times larger than
    /// [`InputNoiseScaling::DtSquared`] with per-sample variances); consistent when `W` is
    /// the noise's density (an angle random walk squared), split predicts included.
    Dt,
}

/// Process noise: from input (sensor) noise through `∂f/∂u`, plus an optional additive
/// white-noise density and an optional fixed per-step `Q`, both in the model's tangent
/// space (engines map them into their own coordinates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessNoise<const U: usize, const D: usize> {
    /// Variances of the input noise per sample (`W_u`), or `None`.
    pub input: Option<SMatrix<f64, U, U>>,
    /// How `W_u` is scaled with the step.
    pub scaling: InputNoiseScaling,
    /// Continuous-time noise density in the model's tangent space (`Q += Q_c ΔT`), or `None`.
    pub additive_density: Option<SMatrix<f64, D, D>>,
    /// A user-supplied `Q` added as is at every predict, whatever its `ΔT`, or `None`.
    #[serde(default)]
    pub per_step: Option<SMatrix<f64, D, D>>,
}

impl<const U: usize, const D: usize> ProcessNoise<U, D> {
    /// Process noise from input variances `W_u` only, consistently scaled.
    pub fn from_inputs(input_variance: SMatrix<f64, U, U>) -> Self {
        Self {
            input: Some(input_variance),
            scaling: InputNoiseScaling::DtSquared,
            additive_density: None,
            per_step: None,
        }
    }

    /// Additive noise only: density `Q_c` in the tangent space.
    pub fn additive(density: SMatrix<f64, D, D>) -> Self {
        Self {
            input: None,
            scaling: InputNoiseScaling::DtSquared,
            additive_density: Some(density),
            per_step: None,
        }
    }

    /// A fixed user-supplied `Q` per predict, in the tangent space.
    pub fn per_step(q: SMatrix<f64, D, D>) -> Self {
        Self {
            input: None,
            scaling: InputNoiseScaling::DtSquared,
            additive_density: None,
            per_step: Some(q),
        }
    }

    /// The same noise plus a continuous-time density `Q_c` in the tangent space
    /// (`Q += Q_c ΔT`): e.g. input noise from the gyro plus a gyro-bias random walk.
    pub fn with_additive_density(mut self, density: SMatrix<f64, D, D>) -> Self {
        self.additive_density = Some(density);
        self
    }

    /// The same noise plus a fixed `Q` added at every predict, in the tangent space.
    pub fn with_per_step(mut self, q: SMatrix<f64, D, D>) -> Self {
        self.per_step = Some(q);
        self
    }

    /// The same noise with another input scaling.
    pub fn with_scaling(mut self, scaling: InputNoiseScaling) -> Self {
        self.scaling = scaling;
        self
    }
}

/// The numerical policy of the Kalman engines.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct KalmanConfig {
    /// Covariance update form.
    pub update: CovarianceUpdate,
    /// χ² gate: reject a measurement whose NIS exceeds the χ²(M) quantile of this
    /// probability (e.g. 0.9999). `None` accepts everything.
    pub gate_probability: Option<f64>,
    /// When to project the state onto its manifold.
    pub normalization: Normalization,
    /// Apply the reset Jacobian to the covariance after injecting an error-state correction
    /// (error-state engines only).
    pub reset_covariance: bool,
    /// Iterate the measurement update to the maximum a posteriori estimate (the iterated
    /// EKF); `None` is the single linearisation of the EKF.
    pub iterated: Option<IteratedUpdate>,
}

/// The iterated measurement update: Gauss–Newton on the update's cost
/// `‖z ⊟ h(x̂ ⊞ δ)‖²_R⁻¹ + ‖δ‖²_P⁻¹`, relinearising `h` at each iterate (Bell & Cathey 1993;
/// Särkkä, *Bayesian Filtering and Smoothing*, 2013, §5.3). A step that raises the cost is
/// halved until it lowers it (at most [`IteratedUpdate::MAX_HALVINGS`] times), so that an
/// iteration never leaves the estimate worse than the one before. The covariance is
/// updated with the gain and Jacobian at the final iterate.
///
/// In a config file: `iterated = { max_iterations = 10, tolerance = 1e-6 }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct IteratedUpdate {
    /// The most linearisations an update uses (≥ 1; 1 is the EKF's update).
    pub max_iterations: u32,
    /// Converged when no component of a step exceeds this many prior standard deviations
    /// of its coordinate.
    pub tolerance: f64,
}

impl IteratedUpdate {
    /// The most times a step is halved before it is taken as it stands.
    pub const MAX_HALVINGS: u32 = 20;
}

impl Default for IteratedUpdate {
    /// Ten iterations, converged at a millionth of a σ.
    fn default() -> Self {
        Self {
            max_iterations: 10,
            tolerance: 1e-6,
        }
    }
}

with_setters!(IteratedUpdate {
    /// The same settings with [`IteratedUpdate::max_iterations`] set.
    with_max_iterations => max_iterations: u32,
    /// The same settings with [`IteratedUpdate::tolerance`] set.
    with_tolerance => tolerance: f64,
});

with_setters!(KalmanConfig {
    /// The same policy with [`KalmanConfig::update`] set.
    with_update => update: CovarianceUpdate,
    /// The same policy with [`KalmanConfig::gate_probability`] set.
    with_gate_probability => gate_probability: Option<f64>,
    /// The same policy with [`KalmanConfig::normalization`] set.
    with_normalization => normalization: Normalization,
    /// The same policy with [`KalmanConfig::reset_covariance`] set.
    with_reset_covariance => reset_covariance: bool,
    /// The same policy with [`KalmanConfig::iterated`] set.
    with_iterated => iterated: Option<IteratedUpdate>,
});

impl KalmanConfig {
    /// An error unless the gate probability lies in (0, 1) and an iterated update asks for
    /// at least one iteration with a finite, non-negative tolerance.
    pub fn validate(&self) -> Result<()> {
        if let Some(p) = self.gate_probability {
            if !(p > 0.0 && p < 1.0) {
                return Err(FilterError::InvalidConfig {
                    what: format!("gate probability {p} is not in (0, 1)"),
                });
            }
        }
        if let Some(it) = self.iterated {
            if it.max_iterations == 0 || !(it.tolerance >= 0.0 && it.tolerance.is_finite()) {
                return Err(FilterError::InvalidConfig {
                    what: format!(
                        "iterated update: max_iterations = {} must be ≥ 1 and tolerance = {} finite and ≥ 0",
                        it.max_iterations, it.tolerance
                    ),
                });
            }
        }
        Ok(())
    }
}

impl Default for KalmanConfig {
    fn default() -> Self {
        Self {
            update: CovarianceUpdate::Joseph,
            gate_probability: None,
            normalization: Normalization::Always,
            reset_covariance: true,
            iterated: None,
        }
    }
}
