//! The paper's RD-08 case as one serde configuration: Tables 1–3, R of eq. 28, Q of eq. 29
//! in both variants, H of eq. 31, the Joseph update, and the engine that runs it.
//!
//! Decisions the paper leaves open, made here and configurable:
//! - **Initial estimate**: the paper's Table 1 for velocity, position and attitude, and zero
//!   for the sensor biases, which the filter does not know ([`InitialEstimate::Paper`]);
//!   [`InitialEstimate::DrawnFromP0`] draws every state from `N(x₀, P₀)` instead.
//! - **Initial covariance**: Table 3 states σ per ambient component (the quaternion's four
//!   included); the additive EKF takes that `P₀` as is, the tangent engines read it as
//!   `J P₀ Jᵀ` ([`Scenario::builder`]).
//! - **Flight analysed**: 52 s from ignition (the paper's plots), IMU 100 Hz, GPS 10 Hz.
//! - **Quaternion norm**: renormalised after every predict and update
//!   ([`fusekit::Normalization::Always`]); the INS model also uses `q/|q|` in its DCM.
//! - **Before ignition**: nothing, as in the paper (a cold start at ignition), unless
//!   [`Scenario::pad`] asks for a static wait on the pad with zero-velocity and
//!   known-position pseudo-measurements ([`crate::rd08::pad`]).

use fusekit::engine::{CholeskyRepair, ParticleConfig, SigmaPoints};
use fusekit::run::IteratedSmoothing;
use fusekit::{
    Continuous, EngineKind, FilterBuilder, FilterError, InputNoiseScaling, KalmanConfig,
    ProcessNoise, StateSpace,
};
use nalgebra::{SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::ins::{Gps, Ins, InsSpace, GYRO_BIAS, NE, NU, NX};
use crate::rd08::imm::ImmModes;
use crate::rd08::pad::PadAlignment;
use crate::sensors::SensorConfig;
use crate::toml_config::TomlError;

/// The INS with any engine, chosen at run time ([`Scenario::engine`]).
pub type InsEngine = fusekit::Engine<Continuous<Ins>, InsSpace, NX, NE, NU>;

/// Which process-noise scaling of eq. 29 to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum QVariant {
    /// `Q = C W Cᵀ ΔT²`: consistent with per-sample IMU variances (erratum 3).
    #[default]
    Consistent,
    /// `Q = C W Cᵀ ΔT`: eq. 29 as printed (100× larger at 100 Hz).
    Literal,
}

impl QVariant {
    fn scaling(self) -> InputNoiseScaling {
        match self {
            QVariant::Consistent => InputNoiseScaling::DtSquared,
            QVariant::Literal => InputNoiseScaling::Dt,
        }
    }
}

/// How the initial estimate is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum InitialEstimate {
    /// The paper's start: velocity, position and attitude from Table 1 (the true state at
    /// ignition), sensor biases estimated as zero (the true biases are the sensors' 5σ).
    #[default]
    Paper,
    /// `x̂₀ ~ N(x₀, P₀)` for all 16 states, drawn with the scenario's seed, quaternion
    /// renormalised: the start a consistency (NEES) study assumes. With Table 3's `P₀` this
    /// is a harsh start (σ_λ = 0.04 rad is 255 km).
    DrawnFromP0,
    /// `x̂₀ = x₀`, biases included (for tests).
    Truth,
}

/// Initial 1σ of the estimate (Table 3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct InitialSigma {
    /// `σ_vN, σ_vE, σ_vD` (m/s).
    pub velocity: [f64; 3],
    /// `σ_φ, σ_λ` (rad), `σ_h` (m).
    pub position: [f64; 3],
    /// `σ_q0 … σ_q3`.
    pub quaternion: [f64; 4],
    /// Gyro-bias σ as a multiple of the nominal bias size `5σ_g` (Table 3: 1).
    pub gyro_bias_factor: f64,
    /// Accelerometer-bias σ as a multiple of the nominal bias size `5σ_a` (Table 3: 10).
    pub accel_bias_factor: f64,
}

fusekit::with_setters!(InitialSigma {
    /// Sets [`InitialSigma::velocity`].
    with_velocity => velocity: [f64; 3],
    /// Sets [`InitialSigma::position`].
    with_position => position: [f64; 3],
    /// Sets [`InitialSigma::quaternion`].
    with_quaternion => quaternion: [f64; 4],
    /// Sets [`InitialSigma::gyro_bias_factor`].
    with_gyro_bias_factor => gyro_bias_factor: f64,
    /// Sets [`InitialSigma::accel_bias_factor`].
    with_accel_bias_factor => accel_bias_factor: f64,
});

impl Default for InitialSigma {
    fn default() -> Self {
        Self {
            velocity: [2.0, 5.0, 2.0],
            position: [0.02, 0.04, 2.0],
            quaternion: [0.2, 0.001, 0.2, 0.001],
            gyro_bias_factor: 1.0,
            accel_bias_factor: 10.0,
        }
    }
}

/// The RD-08 scenario: everything a run needs besides the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct Scenario {
    /// Seed of the sensor noise and of the initial-estimate draw.
    pub seed: u64,
    /// Flight duration analysed, from ignition (s).
    pub duration_s: f64,
    /// The engine.
    pub engine: EngineKind,
    /// Process-noise variant.
    pub q_variant: QVariant,
    /// Numerical policy of the engine.
    pub filter: KalmanConfig,
    /// Initial uncertainty.
    pub initial_sigma: InitialSigma,
    /// How the initial estimate is chosen.
    pub initial_error: InitialEstimate,
    /// Sensor models (Table 2).
    pub sensors: SensorConfig,
    /// The UKF's sigma-point rule (used when `engine = "ukf"`).
    pub sigma_points: SigmaPoints,
    /// The UKF's policy for a covariance that loses positive definiteness.
    pub cholesky_repair: CholeskyRepair,
    /// The particle filter's settings (used when `engine = "pf"`; `[particle]` in a file).
    /// Its draws are seeded by [`ParticleConfig::seed`] and [`Scenario::seed`] together
    /// ([`Scenario::particle_seed`]), so each run of a campaign draws its own particles;
    /// its gate is its own [`ParticleConfig::gate_probability`], or [`Scenario::filter`]'s
    /// when that is unset.
    pub particle: ParticleConfig,
    /// Also run the fixed-interval smoother (RTS; unscented RTS for the UKF) over the run.
    /// It keeps every predict step in memory (6.4 kB a step for the EKF's 16-state chart,
    /// 5.6 kB for the 15-state ones) besides the filtered, the smoothed and the regridded
    /// estimates (1.9 kB each): ≈ 12 kB a step, so an hour at 100 Hz holds ≈ 4.4 GB
    /// (`fusekit run --smooth` refuses a run above its `--smooth-memory-gib`).
    pub smoother: bool,
    /// Also smooth the flight by Gauss–Newton ([`fusekit::run::iterated_smooth`]) with
    /// these settings: the batch MAP trajectory, from the estimate at the flight's start
    /// (`[iterated_smoother]` in a file; `None`: not run).
    pub iterated_smoother: Option<IteratedSmoothing>,
    /// Also smooth each engine's flight with this fixed lag (s) (`None`: not run): at
    /// every step the estimate given the fixes up to a lag later ([`crate::rd08::fixed_lag_flight`]).
    pub fixed_lag_s: Option<f64>,
    /// Also fly each engine as the two modes of a boost/coast IMM with these settings
    /// (`[imm]` in a file; `None`: not run; [`crate::rd08::imm`]).
    pub imm: Option<ImmModes>,
    /// The pre-launch wait on the pad (off by default: the paper's cold start).
    pub pad: PadAlignment,
}

fusekit::with_setters!(Scenario {
    /// Sets [`Scenario::seed`].
    with_seed => seed: u64,
    /// Sets [`Scenario::duration_s`].
    with_duration_s => duration_s: f64,
    /// Sets [`Scenario::engine`].
    with_engine => engine: EngineKind,
    /// Sets [`Scenario::q_variant`].
    with_q_variant => q_variant: QVariant,
    /// Sets [`Scenario::filter`].
    with_filter => filter: KalmanConfig,
    /// Sets [`Scenario::initial_sigma`].
    with_initial_sigma => initial_sigma: InitialSigma,
    /// Sets [`Scenario::initial_error`].
    with_initial_error => initial_error: InitialEstimate,
    /// Sets [`Scenario::sensors`].
    with_sensors => sensors: SensorConfig,
    /// Sets [`Scenario::sigma_points`].
    with_sigma_points => sigma_points: SigmaPoints,
    /// Sets [`Scenario::cholesky_repair`].
    with_cholesky_repair => cholesky_repair: CholeskyRepair,
    /// Sets [`Scenario::particle`].
    with_particle => particle: ParticleConfig,
    /// Sets [`Scenario::smoother`].
    with_smoother => smoother: bool,
    /// Sets [`Scenario::iterated_smoother`].
    with_iterated_smoother => iterated_smoother: Option<IteratedSmoothing>,
    /// Sets [`Scenario::fixed_lag_s`].
    with_fixed_lag_s => fixed_lag_s: Option<f64>,
    /// Sets [`Scenario::imm`].
    with_imm => imm: Option<ImmModes>,
    /// Sets [`Scenario::pad`].
    with_pad => pad: PadAlignment,
});

impl Default for Scenario {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_s: 52.0,
            engine: EngineKind::Ekf,
            q_variant: QVariant::Consistent,
            filter: KalmanConfig::default(),
            initial_sigma: InitialSigma::default(),
            initial_error: InitialEstimate::Paper,
            sensors: SensorConfig::default(),
            sigma_points: SigmaPoints::default(),
            cholesky_repair: CholeskyRepair::default(),
            particle: ParticleConfig::default(),
            smoother: false,
            iterated_smoother: None,
            fixed_lag_s: None,
            imm: None,
            pad: PadAlignment::default(),
        }
    }
}

/// A scenario file that could not be read, or a scenario with a value outside its domain.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The TOML text does not parse or does not fit the schema (an unknown key included).
    #[error("scenario TOML: {0}")]
    Toml(#[from] TomlError),
    /// A value outside its domain: the key and why.
    #[error("scenario: {0}")]
    Invalid(String),
}

impl Scenario {
    /// Parses a scenario from TOML and [validates](Scenario::validate) it; missing keys take
    /// the paper's values, an unknown key is an error that names it (and the valid key
    /// nearest to it).
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = crate::toml_config::parse(text)?;
        s.validate()?;
        Ok(s)
    }

    /// Checks every value against its domain: the one check every command makes, on the
    /// file and again after command-line overrides, so that a written `scenario.toml` is
    /// always one [`Scenario::from_toml_str`] accepts.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let invalid = |m: String| Err(ScenarioError::Invalid(m));
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return invalid(format!(
                "duration_s = {} must be positive and finite",
                self.duration_s
            ));
        }
        if let Some(p) = self.filter.gate_probability {
            if !(p > 0.0 && p <= 1.0) {
                return invalid(format!(
                    "filter.gate_probability = {p} must be in (0, 1] (1 accepts every fix)"
                ));
            }
        }
        let s = &self.initial_sigma;
        let sigmas = s.velocity.iter().chain(&s.position).chain(&s.quaternion);
        if let Some(v) = sigmas.into_iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            return invalid(format!("initial_sigma: σ = {v} must be finite and ≥ 0"));
        }
        for (key, v) in [
            ("gyro_bias_factor", s.gyro_bias_factor),
            ("accel_bias_factor", s.accel_bias_factor),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return invalid(format!("initial_sigma.{key} = {v} must be finite and ≥ 0"));
            }
        }
        self.particle
            .validate()
            .map_err(|e| ScenarioError::Invalid(format!("particle: {e}")))?;
        if let Some(lag) = self.fixed_lag_s {
            if !(lag > 0.0 && lag.is_finite()) {
                return invalid(format!("fixed_lag_s = {lag} must be positive and finite"));
            }
        }
        if let Some(modes) = &self.imm {
            modes.validate().map_err(ScenarioError::Invalid)?;
        }
        if let Some(settings) = &self.iterated_smoother {
            settings
                .validate()
                .map_err(|e| ScenarioError::Invalid(format!("iterated_smoother: {e}")))?;
        }
        self.sensors
            .validate()
            .map_err(|e| ScenarioError::Invalid(format!("sensors: {e}")))?;
        self.pad.validate().map_err(ScenarioError::Invalid)
    }

    /// The engine's policy: [`Scenario::filter`], with a gate probability of 1 (the χ²
    /// quantile of 1 is ∞: every fix accepted) read as no gate.
    pub fn kalman_config(&self) -> KalmanConfig {
        let mut config = self.filter;
        if config.gate_probability == Some(1.0) {
            config.gate_probability = None;
        }
        config
    }

    /// The seed of the particle filter's draws: [`ParticleConfig::seed`] mixed with the
    /// run's [`Scenario::seed`] (SplitMix64's finaliser, so neighbouring seeds give
    /// unrelated streams).
    pub fn particle_seed(&self) -> u64 {
        let mut z = self.particle.seed ^ self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// The GPS measurement model of the sensor configuration (R of eq. 28).
    pub fn gps_model(&self) -> Gps {
        Gps {
            sigma: self.sensors.gps_noise_std,
        }
    }

    /// The sensor configuration with the scenario's seed (one seed drives a whole run).
    pub fn sensor_config(&self) -> SensorConfig {
        SensorConfig {
            seed: self.seed,
            ..self.sensors.clone()
        }
    }

    /// Process noise: `W_u = diag(σ_g², σ_a²)` (eq. 30) with the chosen scaling.
    pub fn process_noise(&self) -> ProcessNoise<NU, NE> {
        let g = self.sensors.gyro_noise_std;
        let a = self.sensors.accel_noise_std;
        let w = SVector::<f64, NU>::from_column_slice(&[g[0], g[1], g[2], a[0], a[1], a[2]]);
        ProcessNoise::from_inputs(SMatrix::from_diagonal(&w.map(|s| s * s)))
            .with_scaling(self.q_variant.scaling())
    }

    /// The initial 1σ of the 16 ambient states (Table 3).
    pub fn initial_sigmas(&self) -> SVector<f64, NX> {
        let s = &self.initial_sigma;
        let k = self.sensors.bias_sigma_multiple;
        let bg = Vector3::from(self.sensors.gyro_noise_std) * k * s.gyro_bias_factor;
        let ba = Vector3::from(self.sensors.accel_noise_std) * k * s.accel_bias_factor;
        let mut v = SVector::<f64, NX>::zeros();
        v.fixed_rows_mut::<3>(0).copy_from_slice(&s.velocity);
        v.fixed_rows_mut::<3>(3).copy_from_slice(&s.position);
        v.fixed_rows_mut::<4>(6).copy_from_slice(&s.quaternion);
        v.fixed_rows_mut::<3>(10).copy_from(&bg);
        v.fixed_rows_mut::<3>(13).copy_from(&ba);
        v
    }

    /// `P₀` of the ambient 16-state (diagonal).
    pub fn p0_ambient(&self) -> SMatrix<f64, NX, NX> {
        SMatrix::from_diagonal(&self.initial_sigmas().map(|s| s * s))
    }

    /// The initial estimate for true initial state `x0` (see [`InitialEstimate`]).
    pub fn initial_estimate(&self, x0: &SVector<f64, NX>) -> SVector<f64, NX> {
        match self.initial_error {
            InitialEstimate::Truth => *x0,
            InitialEstimate::Paper => {
                let mut x = *x0;
                x.fixed_rows_mut::<6>(GYRO_BIAS).fill(0.0);
                x
            }
            InitialEstimate::DrawnFromP0 => {
                // Its own stream, so the draw does not depend on how much noise the sensors used.
                let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x1D1E_57A7_E000_0000);
                let sig = self.initial_sigmas();
                let mut x = *x0;
                for i in 0..NX {
                    let n: f64 = StandardNormal.sample(&mut rng);
                    x[i] += sig[i] * n;
                }
                InsSpace::default().normalize(&mut x);
                x
            }
        }
    }

    /// The filter description every engine of the scenario is built from: the INS
    /// (RK4, `Φ = I + FΔT`), `x̂₀` with Table 3's ambient `P₀` (the additive EKF takes it
    /// as is; the tangent engines read it as `J P₀ Jᵀ`, `J = ∂(x ⊟ x̂₀)/∂x`), the process
    /// noise, the policy and the smoothing record, at time `t0`.
    pub fn builder(
        &self,
        x0_hat: SVector<f64, NX>,
        t0: f64,
    ) -> FilterBuilder<Continuous<Ins>, InsSpace, NX, NE, NU> {
        FilterBuilder::new(Continuous::new(Ins), InsSpace::default())
            .initial_ambient(x0_hat, self.p0_ambient())
            .noise(self.process_noise())
            .at(t0)
            .config(self.kalman_config())
            .sigma_points(self.sigma_points)
            .repair(self.cholesky_repair)
            .particle_config(
                self.particle
                    .with_seed(self.particle_seed())
                    .with_gate_probability(
                        self.particle
                            .gate_probability
                            .or(self.kalman_config().gate_probability),
                    ),
            )
            .smoothing(self.smoother && self.engine.has_smoother())
    }

    /// The configured engine ([`Scenario::engine`]) at `x̂₀` and time `t0`.
    pub fn build_filter_at(
        &self,
        x0_hat: SVector<f64, NX>,
        t0: f64,
    ) -> Result<InsEngine, FilterError> {
        self.builder(x0_hat, t0).build(self.engine)
    }
}
