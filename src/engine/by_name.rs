//! Engines chosen by name at run time, for any model: [`EngineKind`] (what a CLI flag or a
//! TOML value names), [`Engine`] (one type that is any engine, implementing [`Filter`] and
//! [`Smoother`]) and [`FilterBuilder`] (one initial state, covariance and noise for every
//! engine, so that swapping the engine is one value).

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::particle::{ParticleConfig, ParticleFilter};
use super::smoother::{SmoothedEstimate, Smoother};
use super::srukf::Srukf;
use super::ukf::{CholeskyRepair, SigmaPoints, Ukf, UkfConfig};
use super::{
    Ekf, Eskf, Filter, Gate, Innovation, IteratedUpdate, KalmanConfig, NominalPass, ProcessNoise,
    SetEstimate,
};
use crate::backend::{Backend, NalgebraFixed};
use crate::error::{FilterError, Result};
use crate::manifold::{chart_jacobian, Euclidean, StateSpace};
use crate::model::{MeasurementModel, Propagator};

/// The engines [`Engine`] can be: the value a configuration names.
///
/// Parses from (and serialises to) its lower-case name: `"ekf"`, `"eskf"`, `"ukf"`,
/// `"iekf"`, `"ieskf"`, `"srukf"`, `"pf"`. The iterated engines are the Kalman engines with
/// [`KalmanConfig::iterated`] on ([`IteratedUpdate::default`] unless the policy sets it).
/// The particle filter takes [`FilterBuilder::particle_config`]; it has no smoother
/// ([`EngineKind::has_smoother`]).
///
/// ```
/// use fusekit::EngineKind;
/// let kind: EngineKind = "eskf".parse().unwrap();
/// assert_eq!(kind, EngineKind::Eskf);
/// assert_eq!(kind.name(), "eskf");
/// assert!("kalman".parse::<EngineKind>().unwrap_err().contains("ekf, eskf, ukf, iekf, ieskf, srukf, pf"));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum EngineKind {
    /// The extended Kalman filter on the ambient state ([`Ekf`]).
    #[default]
    Ekf,
    /// The error-state EKF in the tangent space ([`Eskf`]).
    Eskf,
    /// The unscented Kalman filter on the manifold ([`Ukf`]).
    Ukf,
    /// The iterated EKF: [`Ekf`] with its measurement update iterated to the MAP estimate.
    Iekf,
    /// The iterated error-state EKF: [`Eskf`] with its update iterated in the tangent space.
    Ieskf,
    /// The square-root UKF ([`Srukf`]): the UKF carrying the Cholesky factor of its
    /// covariance.
    Srukf,
    /// The bootstrap particle filter ([`ParticleFilter`]).
    #[serde(rename = "pf")]
    Particle,
}

impl EngineKind {
    /// Every engine, in the order of their names in [`EngineKind::NAMES`]: the Gaussian
    /// ones, then the particle filter.
    pub const ALL: [EngineKind; 7] = {
        let g = Self::GAUSSIAN;
        [g[0], g[1], g[2], g[3], g[4], g[5], EngineKind::Particle]
    };

    /// The Gaussian engines: those that carry a mean and a covariance (every engine but the
    /// particle filter), each with a fixed-interval smoother.
    pub const GAUSSIAN: [EngineKind; 6] = [
        EngineKind::Ekf,
        EngineKind::Eskf,
        EngineKind::Ukf,
        EngineKind::Iekf,
        EngineKind::Ieskf,
        EngineKind::Srukf,
    ];

    /// The names a configuration may use, comma-separated (for error messages and help).
    pub const NAMES: &'static str = "ekf, eskf, ukf, iekf, ieskf, srukf, pf";

    /// The engine's name, as parsed.
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Ekf => "ekf",
            EngineKind::Eskf => "eskf",
            EngineKind::Ukf => "ukf",
            EngineKind::Iekf => "iekf",
            EngineKind::Ieskf => "ieskf",
            EngineKind::Srukf => "srukf",
            EngineKind::Particle => "pf",
        }
    }

    /// Whether the engine has a fixed-interval smoother (every engine but the particle
    /// filter, whose [`Smoother::smooth`] is an error).
    pub fn has_smoother(self) -> bool {
        self.smoother_name().is_some()
    }

    /// The name of its fixed-interval smoother: "URTS" (unscented RTS) for the UKF and the
    /// square-root UKF, "RTS" for the Kalman engines, none for the particle filter.
    pub fn smoother_name(self) -> Option<&'static str> {
        match self {
            EngineKind::Ukf | EngineKind::Srukf => Some("URTS"),
            EngineKind::Particle => None,
            _ => Some("RTS"),
        }
    }
}

impl std::fmt::Display for EngineKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for EngineKind {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        EngineKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| {
                format!(
                    "unknown engine {s:?}: expected one of {}",
                    EngineKind::NAMES
                )
            })
    }
}

/// Any engine on one model, chosen at run time: the enum of the engines, forwarding
/// [`Filter`] and [`Smoother`] to the one it holds. Build it with [`FilterBuilder`].
///
/// A `match` per call is negligible beside the matrix work of a step; every Gaussian
/// variant holds its matrices inline, so no call chases a pointer. The model and its space
/// must be `Sync`, because the particle filter propagates its particles on several threads
/// (every model of plain data is).
// Every variant holds a few kB of fixed-size matrices; boxing would only add a pointer
// chase to each step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(bound(
    serialize = "P: Serialize, Sp: Serialize",
    deserialize = "P: Deserialize<'de>, Sp: Deserialize<'de>, B: Default"
))]
pub enum Engine<P, Sp, const N: usize, const D: usize, const U: usize, B = NalgebraFixed> {
    /// Additive EKF.
    Ekf(Ekf<P, Sp, N, D, U, B>),
    /// Error-state EKF.
    Eskf(Eskf<P, Sp, N, D, U, B>),
    /// Unscented Kalman filter.
    Ukf(Ukf<P, Sp, N, D, U, B>),
    /// Square-root unscented Kalman filter.
    Srukf(Srukf<P, Sp, N, D, U, B>),
    /// Bootstrap particle filter (it has no covariance algebra, so no backend).
    Particle(ParticleFilter<P, Sp, N, D, U>),
}

/// Calls `$body` with `$f` bound to the engine inside an [`Engine`].
macro_rules! each_engine {
    ($engine:expr, $f:ident => $body:expr) => {
        match $engine {
            Engine::Ekf($f) => $body,
            Engine::Eskf($f) => $body,
            Engine::Ukf($f) => $body,
            Engine::Srukf($f) => $body,
            Engine::Particle($f) => $body,
        }
    };
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Engine<P, Sp, N, D, U, B>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
    B: Backend,
{
    /// Which engine this is (a Kalman engine with an iterated update is the iterated one).
    pub fn kind(&self) -> EngineKind {
        match self {
            Engine::Ekf(f) if f.config().iterated.is_some() => EngineKind::Iekf,
            Engine::Ekf(_) => EngineKind::Ekf,
            Engine::Eskf(f) if f.config().iterated.is_some() => EngineKind::Ieskf,
            Engine::Eskf(_) => EngineKind::Eskf,
            Engine::Ukf(_) => EngineKind::Ukf,
            Engine::Srukf(_) => EngineKind::Srukf,
            Engine::Particle(_) => EngineKind::Particle,
        }
    }

    /// The same engine with its covariance algebra on another [`Backend`].
    pub fn with_backend<B2: Backend>(self, backend: B2) -> Engine<P, Sp, N, D, U, B2> {
        match self {
            Engine::Ekf(f) => Engine::Ekf(f.with_backend(backend)),
            Engine::Eskf(f) => Engine::Eskf(f.with_backend(backend)),
            Engine::Ukf(f) => Engine::Ukf(f.with_backend(backend)),
            Engine::Srukf(f) => Engine::Srukf(f.with_backend(backend)),
            Engine::Particle(f) => Engine::Particle(f),
        }
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Filter<N, D, U>
    for Engine<P, Sp, N, D, U, B>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
    B: Backend,
{
    #[inline]
    fn time(&self) -> f64 {
        each_engine!(self, f => f.time())
    }

    #[inline]
    fn predict(&mut self, u: &SVector<f64, U>, dt: f64) -> Result<()> {
        each_engine!(self, f => f.predict(u, dt))
    }

    #[inline]
    fn update_gated<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
        gate: Gate,
    ) -> Result<Innovation<M>>
    where
        H: MeasurementModel<N, M>,
    {
        each_engine!(self, f => f.update_gated(model, z, gate))
    }

    #[inline]
    fn estimate(&self) -> SVector<f64, N> {
        each_engine!(self, f => f.estimate())
    }

    #[inline]
    fn covariance(&self) -> SMatrix<f64, D, D> {
        each_engine!(self, f => f.covariance())
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> SetEstimate<N, D, U>
    for Engine<P, Sp, N, D, U, B>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
    B: Backend,
{
    fn set_estimate(&mut self, x: SVector<f64, N>, p: SMatrix<f64, D, D>) -> Result<()> {
        each_engine!(self, f => f.set_estimate(x, p))
    }
}

impl<P, Sp, const N: usize, const D: usize, const U: usize, B> Smoother<N, D>
    for Engine<P, Sp, N, D, U, B>
where
    P: Propagator<N, U> + Sync,
    Sp: StateSpace<N, D> + Sync,
    B: Backend,
{
    fn record_history(&mut self, on: bool) {
        each_engine!(self, f => f.record_history(on))
    }

    fn smooth(&self) -> Result<Vec<SmoothedEstimate<N, D>>> {
        each_engine!(self, f => f.smooth())
    }

    fn forget_before(&mut self, t: f64) {
        each_engine!(self, f => f.forget_before(t))
    }
}

/// The initial covariance a [`FilterBuilder`] hands every engine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum InitialCovariance<const N: usize, const D: usize> {
    /// In the model's tangent space (`D×D`): what every engine takes. The additive EKF
    /// carries it in ambient coordinates by [`crate::manifold::ambient_covariance`].
    Tangent(SMatrix<f64, D, D>),
    /// In the ambient coordinates (`N×N`), as a reference states it per ambient component:
    /// the additive EKF takes it as is, the tangent engines read it as `J P Jᵀ` with
    /// `J = ∂(x ⊟ x̂₀)/∂x` at the initial estimate.
    Ambient(SMatrix<f64, N, N>),
}

/// Builds any engine from one description (the model and its space must be `Clone`: each
/// engine built gets its own copy): the model, its state space, the initial
/// estimate and covariance, the process noise, the start time and the numerical policy.
/// Every engine built from one builder starts from the same `P₀`, so comparing engines is
/// changing one value.
///
/// ```
/// use fusekit::{Continuous, EngineKind, Euclidean, Filter, FilterBuilder, ProcessModel, ProcessNoise, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// #[derive(Clone)]
/// struct Decay;
/// impl ProcessModel<1, 1> for Decay {
///     fn derivative<S: Scalar>(&self, x: &SVector<S, 1>, u: &SVector<S, 1>, _t: f64) -> SVector<S, 1> {
///         SVector::<S, 1>::new(-x[0] + u[0])
///     }
/// }
///
/// let builder = FilterBuilder::new(Continuous::new(Decay), Euclidean)
///     .initial(SVector::<f64, 1>::new(1.0), SMatrix::<f64, 1, 1>::new(0.5))
///     .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(0.01)));
/// for name in ["ekf", "eskf", "ukf"] {
///     let kind: EngineKind = name.parse().unwrap();
///     let mut filter = builder.build(kind).unwrap();
///     filter.predict(&SVector::<f64, 1>::new(0.0), 0.1).unwrap();
///     assert!((filter.estimate()[0] - (-0.1f64).exp()).abs() < 1e-5);
/// }
/// ```
#[derive(Debug, Clone)]
pub struct FilterBuilder<P, Sp, const N: usize, const D: usize, const U: usize> {
    propagator: P,
    space: Sp,
    x0: Option<SVector<f64, N>>,
    p0: Option<InitialCovariance<N, D>>,
    noise: Option<ProcessNoise<U, D>>,
    t0: f64,
    kalman: KalmanConfig,
    sigma_points: SigmaPoints,
    repair: CholeskyRepair,
    particles: ParticleConfig,
    record_history: bool,
}

impl<P, Sp, const N: usize, const D: usize, const U: usize> FilterBuilder<P, Sp, N, D, U> {
    /// A builder for `propagator` on `space`, starting at `t = 0` with the default policy
    /// ([`KalmanConfig::default`], Merwe sigma points, jitter repair), no smoothing record.
    /// The initial estimate and the process noise must be set before building.
    pub fn new(propagator: P, space: Sp) -> Self {
        Self {
            propagator,
            space,
            x0: None,
            p0: None,
            noise: None,
            t0: 0.0,
            kalman: KalmanConfig::default(),
            sigma_points: SigmaPoints::default(),
            repair: CholeskyRepair::default(),
            particles: ParticleConfig::default(),
            record_history: false,
        }
    }

    /// The initial estimate `x̂₀` and its covariance in the tangent space (`D×D`).
    pub fn initial(mut self, x0: SVector<f64, N>, p0: SMatrix<f64, D, D>) -> Self {
        self.x0 = Some(x0);
        self.p0 = Some(InitialCovariance::Tangent(p0));
        self
    }

    /// The initial estimate and an ambient covariance (`N×N`; see
    /// [`InitialCovariance::Ambient`]).
    pub fn initial_ambient(mut self, x0: SVector<f64, N>, p0: SMatrix<f64, N, N>) -> Self {
        self.x0 = Some(x0);
        self.p0 = Some(InitialCovariance::Ambient(p0));
        self
    }

    /// The process noise.
    pub fn noise(mut self, noise: ProcessNoise<U, D>) -> Self {
        self.noise = Some(noise);
        self
    }

    /// The start time (s).
    pub fn at(mut self, t0: f64) -> Self {
        self.t0 = t0;
        self
    }

    /// The numerical policy (gate, update form, normalisation, reset, the iterated
    /// engines' settings) of the Kalman engines and the unscented ones; the particle filter
    /// has its own, gate included ([`FilterBuilder::particle_config`]).
    pub fn config(mut self, config: KalmanConfig) -> Self {
        self.kalman = config;
        self
    }

    /// The sigma-point rule of the UKF and the square-root UKF.
    pub fn sigma_points(mut self, rule: SigmaPoints) -> Self {
        self.sigma_points = rule;
        self
    }

    /// The UKF's Cholesky repair policy (the square-root UKF factors no covariance after
    /// `P₀` and needs none).
    pub fn repair(mut self, repair: CholeskyRepair) -> Self {
        self.repair = repair;
        self
    }

    /// The particle filter's settings.
    pub fn particle_config(mut self, config: ParticleConfig) -> Self {
        self.particles = config;
        self
    }

    /// Whether the engine records what its smoother needs ([`Smoother::record_history`]).
    pub fn smoothing(mut self, on: bool) -> Self {
        self.record_history = on;
        self
    }

    /// The initial time of the filters it builds.
    pub fn start_time(&self) -> f64 {
        self.t0
    }
}

/// Building clones the model and its space into each engine, so one builder serves many.
impl<P, Sp, const N: usize, const D: usize, const U: usize> FilterBuilder<P, Sp, N, D, U>
where
    P: Propagator<N, U> + Clone,
    Sp: StateSpace<N, D> + Clone,
{
    fn parts(
        &self,
    ) -> Result<(
        SVector<f64, N>,
        &InitialCovariance<N, D>,
        ProcessNoise<U, D>,
    )> {
        let missing = |what: &str| FilterError::InvalidConfig {
            what: format!("FilterBuilder: no {what} was given"),
        };
        let x0 = self.x0.ok_or_else(|| missing("initial estimate"))?;
        let p0 = self
            .p0
            .as_ref()
            .ok_or_else(|| missing("initial covariance"))?;
        let noise = self.noise.clone().ok_or_else(|| missing("process noise"))?;
        Ok((x0, p0, noise))
    }

    fn tangent_p0(
        &self,
        x0: &SVector<f64, N>,
        p0: &InitialCovariance<N, D>,
    ) -> Result<SMatrix<f64, D, D>> {
        Ok(match p0 {
            InitialCovariance::Tangent(p) => *p,
            InitialCovariance::Ambient(p) => {
                crate::error::check_finite("initial covariance", p.as_slice())?;
                crate::error::check_finite("initial state", x0.as_slice())?;
                let j: SMatrix<f64, D, N> = chart_jacobian(&Euclidean, &self.space, x0);
                j * p * j.transpose()
            }
        })
    }

    /// The additive EKF (its update not iterated, whatever the policy's
    /// [`KalmanConfig::iterated`]).
    pub fn ekf(&self) -> Result<Ekf<P, Sp, N, D, U>> {
        self.additive(None)
    }

    /// The iterated EKF: the policy's [`KalmanConfig::iterated`], or
    /// [`IteratedUpdate::default`].
    pub fn iekf(&self) -> Result<Ekf<P, Sp, N, D, U>> {
        self.additive(Some(self.kalman.iterated.unwrap_or_default()))
    }

    /// The error-state EKF (not iterated).
    pub fn eskf(&self) -> Result<Eskf<P, Sp, N, D, U>> {
        self.error_state(None)
    }

    /// The iterated error-state EKF: the policy's [`KalmanConfig::iterated`], or
    /// [`IteratedUpdate::default`].
    pub fn ieskf(&self) -> Result<Eskf<P, Sp, N, D, U>> {
        self.error_state(Some(self.kalman.iterated.unwrap_or_default()))
    }

    fn additive(&self, iterated: Option<IteratedUpdate>) -> Result<Ekf<P, Sp, N, D, U>> {
        let (x0, p0, noise) = self.parts()?;
        let (prop, space) = (self.propagator.clone(), self.space.clone());
        let mut f = match p0 {
            InitialCovariance::Tangent(p) => Ekf::ekf(prop, space, x0, *p, noise, self.t0)?,
            InitialCovariance::Ambient(p) => Ekf::ekf_ambient(prop, space, x0, *p, noise, self.t0)?,
        }
        .with_config(self.kalman.with_iterated(iterated))?;
        f.record_history(self.record_history);
        Ok(f)
    }

    fn error_state(&self, iterated: Option<IteratedUpdate>) -> Result<Eskf<P, Sp, N, D, U>> {
        let (x0, p0, noise) = self.parts()?;
        let p0 = self.tangent_p0(&x0, p0)?;
        let (prop, space) = (self.propagator.clone(), self.space.clone());
        let config = self.kalman.with_iterated(iterated);
        let mut f = Eskf::eskf(prop, space, x0, p0, noise, self.t0)?.with_config(config)?;
        f.record_history(self.record_history);
        Ok(f)
    }

    /// The Kalman filter about a nominal trajectory that
    /// [`crate::run::iterated_smooth`] runs once per Gauss–Newton step, from the builder's
    /// prior, noise and policy (gate, covariance update).
    pub fn nominal_pass(&self) -> Result<NominalPass<P, Sp, N, D, U>> {
        let (x0, p0, noise) = self.parts()?;
        let p0 = self.tangent_p0(&x0, p0)?;
        NominalPass::new(
            self.propagator.clone(),
            self.space.clone(),
            x0,
            p0,
            noise,
            self.t0,
            self.kalman.with_iterated(None),
        )
    }

    /// The policy of the unscented engines: the builder's sigma points, repair and Kalman
    /// policy, never iterated.
    fn unscented_config(&self) -> UkfConfig {
        UkfConfig {
            sigma_points: self.sigma_points,
            repair: self.repair,
            kalman: self.kalman.with_iterated(None),
        }
    }

    /// The unscented Kalman filter.
    pub fn ukf(&self) -> Result<Ukf<P, Sp, N, D, U>> {
        let (x0, p0, noise) = self.parts()?;
        let p0 = self.tangent_p0(&x0, p0)?;
        let (prop, space) = (self.propagator.clone(), self.space.clone());
        let mut f =
            Ukf::new(prop, space, x0, p0, noise, self.t0)?.with_config(self.unscented_config())?;
        f.record_history(self.record_history);
        Ok(f)
    }

    /// The square-root unscented Kalman filter, with the UKF's sigma points and policy.
    /// Its smoother is the UKF's unscented RTS, on covariances formed from its factors.
    ///
    /// Errors: [`FilterError::NotPositiveDefinite`] for a `P₀` that is not positive
    /// semi-definite (which the UKF would repair), beside the UKF's.
    pub fn srukf(&self) -> Result<Srukf<P, Sp, N, D, U>> {
        let (x0, p0, noise) = self.parts()?;
        let p0 = self.tangent_p0(&x0, p0)?;
        let (prop, space) = (self.propagator.clone(), self.space.clone());
        let mut f = Srukf::new(prop, space, x0, p0, noise, self.t0)?
            .with_config(self.unscented_config())?;
        f.record_history(self.record_history);
        Ok(f)
    }

    /// The bootstrap particle filter, its particles drawn from `N(x̂₀, P₀)` with the
    /// settings' seed.
    pub fn particle(&self) -> Result<ParticleFilter<P, Sp, N, D, U>>
    where
        P: Sync,
        Sp: Sync,
    {
        let (x0, p0, noise) = self.parts()?;
        let p0 = self.tangent_p0(&x0, p0)?;
        let (prop, space) = (self.propagator.clone(), self.space.clone());
        ParticleFilter::new(prop, space, x0, p0, noise, self.t0, self.particles)
    }

    /// The engine named by `kind`. The iterated engines take the policy's
    /// [`KalmanConfig::iterated`], or [`IteratedUpdate::default`] if it sets none; the
    /// others do not iterate whatever it says.
    ///
    /// ```
    /// # use fusekit::{Continuous, EngineKind, Euclidean, FilterBuilder, IteratedUpdate, KalmanConfig, ProcessModel, ProcessNoise, Scalar};
    /// # use nalgebra::{SMatrix, SVector};
    /// # #[derive(Clone)]
    /// # struct Still;
    /// # impl ProcessModel<1, 1> for Still {
    /// #     fn derivative<S: Scalar>(&self, _x: &SVector<S, 1>, _u: &SVector<S, 1>, _t: f64) -> SVector<S, 1> { SVector::zeros() }
    /// # }
    /// let config = KalmanConfig::default().with_iterated(Some(IteratedUpdate::default()));
    /// let builder = FilterBuilder::new(Continuous::new(Still), Euclidean)
    ///     .initial(SVector::<f64, 1>::zeros(), SMatrix::<f64, 1, 1>::identity())
    ///     .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(0.1)))
    ///     .config(config);
    /// for kind in EngineKind::ALL {
    ///     assert_eq!(builder.build(kind).unwrap().kind(), kind);
    /// }
    /// ```
    pub fn build(&self, kind: EngineKind) -> Result<Engine<P, Sp, N, D, U>>
    where
        P: Sync,
        Sp: Sync,
    {
        Ok(match kind {
            EngineKind::Ekf => Engine::Ekf(self.ekf()?),
            EngineKind::Eskf => Engine::Eskf(self.eskf()?),
            EngineKind::Ukf => Engine::Ukf(self.ukf()?),
            EngineKind::Iekf => Engine::Ekf(self.iekf()?),
            EngineKind::Ieskf => Engine::Eskf(self.ieskf()?),
            EngineKind::Srukf => Engine::Srukf(self.srukf()?),
            EngineKind::Particle => Engine::Particle(self.particle()?),
        })
    }

    /// [`FilterBuilder::build`] from an engine's name (`"ekf"`, `"eskf"`, `"ukf"`, `"iekf"`,
    /// `"ieskf"`, `"srukf"`, `"pf"`).
    pub fn build_named(&self, name: &str) -> Result<Engine<P, Sp, N, D, U>>
    where
        P: Sync,
        Sp: Sync,
    {
        let kind = name
            .parse()
            .map_err(|what| FilterError::InvalidConfig { what })?;
        self.build(kind)
    }
}
