//! The paper's RD-08 case as one serde configuration (Tables 1–3, R of eq. 28, Q of eq. 29
//! in both variants, H of eq. 31, Joseph update), the engines that run it, and the loop that
//! feeds them IMU and GPS data.
//!
//! Decisions the paper leaves open, made here and configurable:
//! - **Initial estimate**: the paper's Table 1 for velocity, position and attitude, and zero
//!   for the sensor biases, which the filter does not know ([`InitialError::Paper`]);
//!   [`InitialError::DrawnFromP0`] draws every state from `N(x₀, P₀)` instead.
//! - **Flight analysed**: 52 s from ignition (the paper's plots), IMU 100 Hz, GPS 10 Hz.
//! - **Quaternion norm**: renormalised after every predict and update
//!   ([`fusekit::Normalization::Always`]); the INS model also uses `q/|q|` in its DCM.
//! - **Without GPS**: the same engine and initial estimate, predict only (unaided INS).
//! - **Inputs over a step**: the mean of the IMU samples at both ends of the interval, held
//!   over the step (what an IMU that integrates over its sample interval reports).
//! - **Before ignition**: nothing, as in the paper (a cold start at ignition), unless
//!   [`Scenario::pad`] asks for a static wait on the pad with zero-velocity and
//!   known-position pseudo-measurements ([`crate::pad`]).

use fusekit::engine::{
    CholeskyRepair, Ekf, Eskf, SigmaPoints, SmoothedEstimate, Smoother, Ukf, UkfConfig,
};
use fusekit::manifold::{chart_jacobian, Euclidean};
use fusekit::{
    Continuous, Filter, FilterError, Innovation, InputNoiseScaling, KalmanConfig, MeasurementModel,
    ProcessNoise, StateSpace,
};
use nalgebra::{SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::ins::{Gps, Ins, InsSpace, GYRO_BIAS, NE, NU, NX, NZ};
use crate::metrics::{run_metrics, RunMetrics};
use crate::pad::{align, pad_truth, PadAlignment, PadReport, Survey};
use crate::rocket::{Rocket, SimConfig, SimError, Trajectory, TruthSample};
use crate::sensors::{simulate_sensors, GpsFix, ImuSample, SensorConfig, SensorError, SensorLog};

/// Which estimation engine runs the INS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EngineKind {
    /// The paper's additive 16-state EKF.
    #[default]
    Ekf,
    /// The error-state (multiplicative quaternion) EKF, 15 error states.
    Eskf,
    /// The unscented Kalman filter on the 15-dim tangent space (sigma points mapped by ⊞,
    /// means by the quaternion Karcher mean).
    Ukf,
}

impl EngineKind {
    /// Every engine, in display order.
    pub const ALL: [EngineKind; 3] = [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf];

    /// Short name, as accepted on command lines.
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Ekf => "ekf",
            EngineKind::Eskf => "eskf",
            EngineKind::Ukf => "ukf",
        }
    }
}

impl std::str::FromStr for EngineKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s.trim().to_ascii_lowercase())
            .ok_or_else(|| format!("unknown engine '{s}' (expected one of: ekf, eskf, ukf)"))
    }
}

/// Which process-noise scaling of eq. 29 to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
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
pub enum InitialError {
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
#[serde(default)]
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
#[serde(default)]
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
    pub initial_error: InitialError,
    /// Sensor models (Table 2).
    pub sensors: SensorConfig,
    /// The UKF's sigma-point rule (used when `engine = "ukf"`).
    pub sigma_points: SigmaPoints,
    /// The UKF's policy for a covariance that loses positive definiteness.
    pub cholesky_repair: CholeskyRepair,
    /// Also run the fixed-interval smoother (RTS; unscented RTS for the UKF) over the run.
    /// It keeps every predict step in memory: ≈ 6.4 kB a step for the 16-state EKF, so an
    /// hour at 100 Hz holds ≈ 2.3 GB.
    pub smoother: bool,
    /// The pre-launch wait on the pad (off by default: the paper's cold start).
    pub pad: PadAlignment,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_s: 52.0,
            engine: EngineKind::Ekf,
            q_variant: QVariant::Consistent,
            filter: KalmanConfig::default(),
            initial_sigma: InitialSigma::default(),
            initial_error: InitialError::Paper,
            sensors: SensorConfig::default(),
            sigma_points: SigmaPoints::default(),
            cholesky_repair: CholeskyRepair::default(),
            smoother: false,
            pad: PadAlignment::default(),
        }
    }
}

/// A scenario file that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The TOML text does not parse or does not fit the schema.
    #[error("scenario TOML: {0}")]
    Toml(#[from] toml::de::Error),
    /// A value outside its domain.
    #[error("scenario: {0}")]
    Invalid(String),
}

impl Scenario {
    /// Parses a scenario from TOML; missing keys take the paper's values.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text)?;
        if !(s.duration_s.is_finite() && s.duration_s > 0.0) {
            return Err(ScenarioError::Invalid(format!(
                "duration_s = {} must be positive",
                s.duration_s
            )));
        }
        s.pad.validate().map_err(ScenarioError::Invalid)?;
        Ok(s)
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

    /// The initial estimate for true initial state `x0` (see [`InitialError`]).
    pub fn initial_estimate(&self, x0: &SVector<f64, NX>) -> SVector<f64, NX> {
        match self.initial_error {
            InitialError::Truth => *x0,
            InitialError::Paper => {
                let mut x = *x0;
                x.fixed_rows_mut::<6>(GYRO_BIAS).fill(0.0);
                x
            }
            InitialError::DrawnFromP0 => {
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

    /// Builds the configured engine at `x̂₀` with `P₀` (tangent `P₀` for the error-state
    /// and unscented engines, `J P₀ Jᵀ` with `J = ∂(x ⊟ x̂₀)/∂x`), at time 0.
    pub fn build_filter(&self, x0_hat: SVector<f64, NX>) -> Result<InsFilter, FilterError> {
        self.build_filter_at(x0_hat, 0.0)
    }

    /// [`Scenario::build_filter`] at time `t0` (the first IMU time of a log).
    pub fn build_filter_at(
        &self,
        x0_hat: SVector<f64, NX>,
        t0: f64,
    ) -> Result<InsFilter, FilterError> {
        let propagator = Continuous::new(Ins);
        let p0 = self.p0_ambient();
        let space = InsSpace::default();
        let j: SMatrix<f64, NE, NX> = chart_jacobian(&Euclidean, &space, &x0_hat);
        let p0_tangent = j * p0 * j.transpose();
        let noise = self.process_noise();
        let mut filter = match self.engine {
            EngineKind::Ekf => InsFilter::Ekf(
                Ekf::ekf(propagator, space, x0_hat, p0, noise, t0)?.with_config(self.filter)?,
            ),
            EngineKind::Eskf => InsFilter::Eskf(
                Eskf::eskf(propagator, space, x0_hat, p0_tangent, noise, t0)?
                    .with_config(self.filter)?,
            ),
            EngineKind::Ukf => InsFilter::Ukf(
                Ukf::new(propagator, space, x0_hat, p0_tangent, noise, t0)?.with_config(
                    UkfConfig {
                        sigma_points: self.sigma_points,
                        repair: self.cholesky_repair,
                        kalman: self.filter,
                    },
                )?,
            ),
        };
        filter.record_history(self.smoother);
        Ok(filter)
    }
}

/// A simulated RD-08 case: the flight, its sensor log, and the true 16-states on the
/// truth grid.
#[derive(Debug, Clone)]
pub struct Rd08Case {
    /// The 6-DOF truth.
    pub flight: Trajectory,
    /// IMU and GPS data, with the sensors' true biases.
    pub log: SensorLog,
    /// The true 16-state at each truth sample (biases: the sensors' constants).
    pub truth: Vec<SVector<f64, NX>>,
}

impl Rd08Case {
    /// A case from logs: a truth trajectory, IMU and GPS data, and the sensors' true
    /// constant biases (`gyro`, `accel`). The case covers the IMU samples inside the truth's
    /// span; the truth is kept at those IMU times only, so each estimate has its true
    /// state ([`CaseError::TruthGrid`] if one is missing). IMU samples before the truth
    /// starts are kept for a pad alignment ([`Scenario::pad`]).
    pub fn from_logs(
        truth: &[TruthSample],
        imu: &[ImuSample],
        gps: Vec<GpsFix>,
        (gyro_bias, accel_bias): (Vector3<f64>, Vector3<f64>),
    ) -> Result<Self, CaseError> {
        const TOL: f64 = 1e-6;
        let (Some(first), Some(last)) = (truth.first(), truth.last()) else {
            return Err(CaseError::Sensors(SensorError::EmptyTruth));
        };
        let kept: Vec<ImuSample> = imu
            .iter()
            .filter(|s| s.t <= last.t + TOL)
            .copied()
            .collect();
        let mut samples = Vec::with_capacity(kept.len());
        let mut k = 0;
        for s in kept.iter().filter(|s| s.t >= first.t - TOL) {
            while k < truth.len() && truth[k].t < s.t - TOL {
                k += 1;
            }
            match truth.get(k) {
                // Snapped to the IMU time: estimates and truth then share one grid.
                Some(x) if (x.t - s.t).abs() <= TOL => samples.push(TruthSample { t: s.t, ..*x }),
                _ => return Err(CaseError::TruthGrid { t: s.t }),
            }
        }
        let states = truth_states(&samples, &gyro_bias, &accel_bias);
        Ok(Rd08Case {
            flight: Trajectory { samples },
            log: SensorLog {
                imu: kept,
                gps,
                true_gyro_bias: gyro_bias,
                true_accel_bias: accel_bias,
            },
            truth: states,
        })
    }

    /// The true biases `[gx, gy, gz, ax, ay, az]`.
    pub fn bias_sizes(&self) -> [f64; 6] {
        let (g, a) = (self.log.true_gyro_bias, self.log.true_accel_bias);
        [g[0], g[1], g[2], a[0], a[1], a[2]]
    }
}

/// Why a case could not be simulated or run.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// The flight simulation failed.
    #[error("flight simulation: {0}")]
    Sim(#[from] SimError),
    /// The sensor simulation failed.
    #[error("sensor simulation: {0}")]
    Sensors(#[from] SensorError),
    /// A filter step failed.
    #[error("filter: {0}")]
    Filter(#[from] FilterError),
    /// A pad alignment was asked for, but the vehicle is not at rest at the first truth
    /// sample (ignition).
    #[error("pad alignment needs the vehicle at rest at ignition, but at t = {t} s it moves at {speed} m/s")]
    NotAtRest {
        /// The first truth time (s).
        t: f64,
        /// Its speed (m/s).
        speed: f64,
    },
    /// The smoother returned estimates that do not fall on the filter's grid.
    #[error("{smoothed} smoothed estimates on the grid of {estimates} filtered ones")]
    SmoothedOffGrid {
        /// Smoothed estimates found on the grid.
        smoothed: usize,
        /// Filtered estimates.
        estimates: usize,
    },
    /// A pad alignment was asked for, but the IMU log does not reach back far enough.
    #[error("pad alignment of {wait} s needs IMU data from t = {needed} s, but the log starts at t = {first} s")]
    NoPadData {
        /// The configured wait (s).
        wait: f64,
        /// When the data would have to start (s).
        needed: f64,
        /// When the IMU log starts (s).
        first: f64,
    },
    /// An IMU time inside the truth's span with no truth sample at it (within 1 µs).
    #[error("the truth has no sample at IMU time t = {t} s: the truth must be sampled on the IMU grid (or a finer one containing it)")]
    TruthGrid {
        /// The IMU time.
        t: f64,
    },
    /// The estimates do not line up with the truth grid.
    #[error("{estimates} estimates for {truth} truth samples")]
    Misaligned {
        /// Estimates recorded.
        estimates: usize,
        /// Truth samples.
        truth: usize,
    },
}

/// True 16-states of truth samples, with constant biases `bg`, `ba`.
pub fn truth_states(
    truth: &[TruthSample],
    bg: &Vector3<f64>,
    ba: &Vector3<f64>,
) -> Vec<SVector<f64, NX>> {
    truth
        .iter()
        .map(|s| {
            let mut x = SVector::<f64, NX>::zeros();
            x.fixed_rows_mut::<3>(0).copy_from(&s.v_ned);
            x[3] = s.lat;
            x[4] = s.lon;
            x[5] = s.h;
            x.fixed_rows_mut::<4>(6).copy_from(&s.q_nb);
            x.fixed_rows_mut::<3>(10).copy_from(bg);
            x.fixed_rows_mut::<3>(13).copy_from(ba);
            x
        })
        .collect()
}

impl Scenario {
    /// Flies `rocket` for the scenario's duration (1 ms RK4, 100 Hz truth).
    pub fn fly(&self, rocket: &Rocket) -> Result<Trajectory, SimError> {
        rocket.simulate(&SimConfig {
            duration: self.duration_s,
            ..SimConfig::default()
        })
    }

    /// Simulates the sensors on `flight` with the scenario's seed — and, with a pad wait
    /// ([`Scenario::pad`]), on the static truth before ignition too (the case's truth and
    /// estimates still start at ignition).
    pub fn sense(&self, flight: Trajectory) -> Result<Rd08Case, CaseError> {
        let first = flight
            .samples
            .first()
            .ok_or(CaseError::Sensors(SensorError::EmptyTruth))?;
        let log = if self.pad.duration_s > 0.0 {
            let mut truth = pad_truth(first, self.pad.duration_s, self.sensors.imu_rate_hz);
            truth.extend_from_slice(&flight.samples);
            simulate_sensors(&truth, &self.sensor_config())?
        } else {
            simulate_sensors(&flight.samples, &self.sensor_config())?
        };
        let truth = truth_states(&flight.samples, &log.true_gyro_bias, &log.true_accel_bias);
        Ok(Rd08Case { flight, log, truth })
    }

    /// Runs the configured engine on `case`, with GPS or unaided, from the scenario's
    /// initial estimate (at the first truth time, or `pad.duration_s` earlier for a pad
    /// alignment), and scores it against the truth. With [`Scenario::smoother`] the run
    /// also carries the smoothed estimates ([`FilterRun::smoothed`]).
    pub fn run(
        &self,
        case: &Rd08Case,
        with_gps: bool,
    ) -> Result<(FilterRun, RunMetrics), CaseError> {
        self.run_observed(case, with_gps, &mut ())
    }

    /// [`Scenario::run`], reporting progress to `observer`.
    pub fn run_observed(
        &self,
        case: &Rd08Case,
        with_gps: bool,
        observer: &mut dyn RunObserver,
    ) -> Result<(FilterRun, RunMetrics), CaseError> {
        let (Some(first), Some(last), Some(x0)) = (
            case.flight.samples.first(),
            case.flight.samples.last(),
            case.truth.first(),
        ) else {
            return Err(CaseError::Sensors(SensorError::EmptyTruth));
        };
        let x0_hat = self.initial_estimate(x0);
        let (mut filter, pad) = if self.pad.duration_s > 0.0 {
            if first.v_ned.norm() > 0.01 {
                return Err(CaseError::NotAtRest {
                    t: first.t,
                    speed: first.v_ned.norm(),
                });
            }
            // The wait must be in the log, to within one IMU interval.
            let needed = first.t - self.pad.duration_s;
            let interval = 1.0 / self.sensors.imu_rate_hz;
            let start = case.log.imu.iter().find(|s| s.t >= needed - 1e-9);
            let Some(start) = start.filter(|s| s.t <= needed + interval + 1e-9) else {
                return Err(CaseError::NoPadData {
                    wait: self.pad.duration_s,
                    needed,
                    first: case.log.imu.first().map_or(f64::NAN, |s| s.t),
                });
            };
            let mut filter = self.build_filter_at(x0_hat, start.t)?;
            let survey = Survey::draw(x0, &self.pad, self.seed);
            let gyro_sigma = self.sensors.gyro_noise_std;
            let report = align(
                &mut filter,
                &case.log.imu,
                &self.pad,
                &survey,
                gyro_sigma,
                first.t,
            )?;
            (filter, report)
        } else {
            (self.build_filter_at(x0_hat, first.t)?, PadReport::default())
        };
        let gps = with_gps.then_some(&case.log.gps[..]);
        let mut run = run_filter_observed(
            &mut filter,
            &case.log.imu,
            gps,
            &self.gps_model(),
            last.t,
            observer,
        )?;
        run.pad = pad;
        if self.smoother {
            smooth_run(&filter, &mut run)?;
        }
        let off_grid = run
            .estimates
            .iter()
            .zip(&case.flight.samples)
            .find(|(e, s)| (e.t - s.t).abs() > 1e-6);
        if run.estimates.len() != case.truth.len() || off_grid.is_some() {
            return Err(CaseError::Misaligned {
                estimates: run.estimates.len(),
                truth: case.truth.len(),
            });
        }
        let metrics = run_metrics(&run, &case.truth, case.bias_sizes());
        Ok((run, metrics))
    }

    /// The comparison the RD-08 example and the `fusekit compare` command print: each of
    /// `engines` with GPS (labelled e.g. "EKF + GPS"), followed by its smoothed pass
    /// ("EKF + GPS + RTS", "UKF + GPS + URTS") when [`Scenario::smoother`] is on, then the
    /// first engine unaided ("INS only"), all from the same initial estimate on the same
    /// data.
    pub fn compare(
        &self,
        case: &Rd08Case,
        engines: &[EngineKind],
        observer: &mut dyn RunObserver,
    ) -> Result<Vec<NamedRun>, CaseError> {
        let mut plan: Vec<(String, EngineKind, bool)> = engines
            .iter()
            .map(|&e| (format!("{} + GPS", e.name().to_uppercase()), e, true))
            .collect();
        if let Some(&first) = engines.first() {
            plan.push((UNAIDED_LABEL.to_string(), first, false));
        }
        let span = |s: Option<&TruthSample>| s.map_or(f64::NAN, |s| s.t);
        let (t0, t1) = (
            span(case.flight.samples.first()),
            span(case.flight.samples.last()),
        );
        let mut out = Vec::with_capacity(2 * plan.len());
        for (label, engine, with_gps) in plan {
            observer.started(&label, t0, t1);
            let scenario = Scenario {
                engine,
                smoother: self.smoother && with_gps,
                ..self.clone()
            };
            let (run, metrics) = scenario.run_observed(case, with_gps, observer)?;
            let smoothed = run.smoothed_run().map(|s| {
                let name = if engine == EngineKind::Ukf {
                    "URTS"
                } else {
                    "RTS"
                };
                let metrics = run_metrics(&s, &case.truth, case.bias_sizes());
                NamedRun {
                    label: format!("{label} + {name}"),
                    run: s,
                    metrics,
                }
            });
            out.push(NamedRun {
                label,
                run,
                metrics,
            });
            out.extend(smoothed);
        }
        Ok(out)
    }
}

/// The label of the unaided run of a comparison.
pub const UNAIDED_LABEL: &str = "INS only";

/// One labelled run of a comparison.
#[derive(Debug, Clone)]
pub struct NamedRun {
    /// Its label (a table column, a legend entry, a file-name stem).
    pub label: String,
    /// What the filter produced.
    pub run: FilterRun,
    /// Its scores against the truth.
    pub metrics: RunMetrics,
}

impl NamedRun {
    /// The label as a file-name stem: "EKF + GPS" → "ekf_gps".
    pub fn stem(&self) -> String {
        self.label
            .to_lowercase()
            .replace(" + ", "_")
            .replace(' ', "_")
    }
}

/// Watches a filter run (for progress bars); every method defaults to doing nothing.
pub trait RunObserver {
    /// A run labelled `label` starts; it will cover `t_start..t_end` (s).
    fn started(&mut self, _label: &str, _t_start: f64, _t_end: f64) {}
    /// The filter reached time `t` (called after every IMU step).
    fn step(&mut self, _t: f64) {}
}

/// The observer that watches nothing.
impl RunObserver for () {}

/// The INS with any engine, chosen at run time ([`Scenario::engine`]).
// Every variant holds a few kB of fixed-size matrices; boxing would only add a pointer
// chase to each step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum InsFilter {
    /// Additive EKF.
    Ekf(Ekf<Continuous<Ins>, InsSpace, NX, NE, NU>),
    /// Error-state EKF.
    Eskf(Eskf<Continuous<Ins>, InsSpace, NX, NE, NU>),
    /// Unscented Kalman filter.
    Ukf(Ukf<Continuous<Ins>, InsSpace, NX, NE, NU>),
}

/// Calls `$body` with `$f` bound to the engine inside an [`InsFilter`].
macro_rules! each_engine {
    ($filter:expr, $f:ident => $body:expr) => {
        match $filter {
            InsFilter::Ekf($f) => $body,
            InsFilter::Eskf($f) => $body,
            InsFilter::Ukf($f) => $body,
        }
    };
}

impl Filter<NX, NE, NU> for InsFilter {
    fn time(&self) -> f64 {
        each_engine!(self, f => f.time())
    }
    fn predict(&mut self, u: &SVector<f64, NU>, dt: f64) -> fusekit::error::Result<()> {
        each_engine!(self, f => f.predict(u, dt))
    }
    fn update<H, const M: usize>(
        &mut self,
        model: &H,
        z: &SVector<f64, M>,
    ) -> fusekit::error::Result<Innovation<M>>
    where
        H: MeasurementModel<NX, M>,
    {
        each_engine!(self, f => f.update(model, z))
    }
    fn estimate(&self) -> SVector<f64, NX> {
        each_engine!(self, f => f.estimate())
    }
    fn covariance(&self) -> SMatrix<f64, NE, NE> {
        each_engine!(self, f => f.covariance())
    }
}

impl Smoother<NX, NE> for InsFilter {
    fn record_history(&mut self, on: bool) {
        each_engine!(self, f => f.record_history(on))
    }
    fn smooth(&self) -> fusekit::error::Result<Vec<SmoothedEstimate<NX, NE>>> {
        each_engine!(self, f => f.smooth())
    }
}

/// One recorded estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Time (s).
    pub t: f64,
    /// The state estimate.
    pub x: SVector<f64, NX>,
    /// Its tangent covariance (15×15).
    pub p: SMatrix<f64, NE, NE>,
}

impl Estimate {
    /// `filter`'s estimate and tangent covariance at its time.
    pub fn now<F: Filter<NX, NE, NU>>(filter: &F) -> Self {
        Estimate {
            t: filter.time(),
            x: filter.estimate(),
            p: filter.covariance(),
        }
    }
}

/// What a filter run produced.
#[derive(Debug, Clone, Default)]
pub struct FilterRun {
    /// The estimate after each IMU step (and the initial one), on the IMU time grid.
    pub estimates: Vec<Estimate>,
    /// Every GPS innovation, accepted or gated.
    pub innovations: Vec<Innovation<NZ>>,
    /// Wall time spent inside the filter's predict and update calls (s); recording the
    /// estimates is not counted.
    pub wall_time_s: f64,
    /// Of it, in predicts (IMU steps, and the partial steps to a GPS fix's stamp).
    pub predict_time_s: f64,
    /// Of it, in GPS updates.
    pub update_time_s: f64,
    /// IMU steps taken.
    pub steps: usize,
    /// What the pad alignment did before ignition (zeros without one).
    pub pad: PadReport,
    /// The smoothed estimates on the same grid as `estimates`, if the smoother ran.
    pub smoothed: Option<Vec<Estimate>>,
    /// Wall time of the smoothing pass (s).
    pub smooth_time_s: f64,
}

impl FilterRun {
    /// The smoothed pass as a run of its own, for scoring and plotting like any run: no
    /// innovations of its own (its NIS would be the filter's), its wall time the
    /// smoother's.
    pub fn smoothed_run(&self) -> Option<FilterRun> {
        let estimates = self.smoothed.clone()?;
        Some(FilterRun {
            estimates,
            innovations: Vec::new(),
            wall_time_s: self.smooth_time_s,
            predict_time_s: 0.0,
            update_time_s: 0.0,
            steps: self.steps,
            pad: self.pad,
            smoothed: None,
            smooth_time_s: 0.0,
        })
    }

    /// GPS fixes rejected by the gate.
    pub fn rejected(&self) -> usize {
        self.innovations.iter().filter(|i| !i.accepted).count()
    }

    /// The NIS of every accepted GPS update, in order.
    pub fn accepted_nis(&self) -> Vec<f64> {
        self.innovations
            .iter()
            .filter(|i| i.accepted)
            .map(|i| i.nis)
            .collect()
    }
}

/// Feeds IMU samples (and, if given, GPS fixes) to `filter` up to time `t_end`, recording
/// the estimate after every IMU step. GPS fixes stamped between IMU samples are fused at
/// their own time (the filter is propagated to the stamp with the interval's input).
pub fn run_filter<F: Filter<NX, NE, NU>>(
    filter: &mut F,
    imu: &[ImuSample],
    gps: Option<&[GpsFix]>,
    gps_model: &Gps,
    t_end: f64,
) -> Result<FilterRun, FilterError> {
    run_filter_observed(filter, imu, gps, gps_model, t_end, &mut ())
}

/// [`run_filter`], telling `observer` the time after every IMU step.
pub fn run_filter_observed<F: Filter<NX, NE, NU>>(
    filter: &mut F,
    imu: &[ImuSample],
    gps: Option<&[GpsFix]>,
    gps_model: &Gps,
    t_end: f64,
    observer: &mut dyn RunObserver,
) -> Result<FilterRun, FilterError> {
    drive::<F, true>(filter, imu, gps, gps_model, t_end, observer)
}

/// [`run_filter`] without its recording: the same filter calls, but only the innovations
/// and the final estimate are kept, and no clock is read (the times and `steps` stay zero)
/// — the filtering's own cost, for benchmarks. The final estimate and the innovations are
/// those of [`run_filter`], to the bit.
pub fn run_filter_unrecorded<F: Filter<NX, NE, NU>>(
    filter: &mut F,
    imu: &[ImuSample],
    gps: Option<&[GpsFix]>,
    gps_model: &Gps,
    t_end: f64,
) -> Result<FilterRun, FilterError> {
    let mut run = drive::<F, false>(filter, imu, gps, gps_model, t_end, &mut ())?;
    run.estimates.push(Estimate::now(filter));
    Ok(run)
}

/// The flight loop of [`run_filter_observed`] (`RECORD`: every estimate, the timings) and
/// [`run_filter_unrecorded`] (neither).
fn drive<F: Filter<NX, NE, NU>, const RECORD: bool>(
    filter: &mut F,
    imu: &[ImuSample],
    gps: Option<&[GpsFix]>,
    gps_model: &Gps,
    t_end: f64,
    observer: &mut dyn RunObserver,
) -> Result<FilterRun, FilterError> {
    let mut run = FilterRun::default();
    let now = || RECORD.then(std::time::Instant::now);
    let (mut predicting, mut updating) = (std::time::Duration::ZERO, std::time::Duration::ZERO);
    if RECORD {
        // One estimate per IMU interval and the start: reserved, not regrown (each is
        // ≈ 2 kB).
        run.estimates
            .reserve(imu_intervals(imu, filter.time(), t_end).count() + 1);
        run.estimates.push(Estimate::now(filter));
    }
    let gps = gps.unwrap_or(&[]);
    let mut next_fix = gps.partition_point(|f| f.t <= filter.time());
    for (a, b) in imu_intervals(imu, filter.time(), t_end) {
        let u = imu_input(a, b);
        while next_fix < gps.len() && gps[next_fix].t <= b.t + 1e-9 {
            let fix = &gps[next_fix];
            next_fix += 1;
            if fix.t < a.t - 1e-9 {
                continue;
            }
            let z = SVector::<f64, NZ>::new(fix.lat, fix.lon, fix.h);
            let started = now();
            // A stamp within the tolerance after b is fused at b.
            filter.predict_to(&u, fix.t.min(b.t).max(filter.time()))?;
            let predicted = now();
            let innovation = filter.update(gps_model, &z)?;
            if let (Some(started), Some(predicted)) = (started, predicted) {
                predicting += predicted - started;
                updating += predicted.elapsed();
            }
            run.innovations.push(innovation);
        }
        let started = now();
        filter.predict_to(&u, b.t)?;
        if let Some(started) = started {
            predicting += started.elapsed();
        }
        if RECORD {
            run.steps += 1;
            run.estimates.push(Estimate::now(filter));
            observer.step(filter.time());
        }
    }
    run.predict_time_s = predicting.as_secs_f64();
    run.update_time_s = updating.as_secs_f64();
    run.wall_time_s = run.predict_time_s + run.update_time_s;
    Ok(run)
}

/// Smooths the run `filter` recorded (it must have been built with
/// [`Scenario::smoother`] on, or told [`Smoother::record_history`]) and stores the
/// smoothed estimates, on the run's estimate grid, in [`FilterRun::smoothed`].
pub fn smooth_run(filter: &InsFilter, run: &mut FilterRun) -> Result<(), CaseError> {
    let started = std::time::Instant::now();
    let smoothed = filter.smooth()?;
    run.smooth_time_s = started.elapsed().as_secs_f64();
    let on_grid = on_grid(&smoothed, &run.estimates);
    if on_grid.len() != run.estimates.len() {
        return Err(CaseError::SmoothedOffGrid {
            smoothed: on_grid.len(),
            estimates: run.estimates.len(),
        });
    }
    run.smoothed = Some(on_grid);
    Ok(())
}

/// The smoothed estimates at the times of `grid` (the smoother also reports the starts of
/// the partial steps to GPS stamps between IMU samples; those are dropped).
fn on_grid(smoothed: &[SmoothedEstimate<NX, NE>], grid: &[Estimate]) -> Vec<Estimate> {
    let mut out = Vec::with_capacity(grid.len());
    let mut k = 0;
    for g in grid {
        while k < smoothed.len() && smoothed[k].t < g.t - 1e-9 {
            k += 1;
        }
        if let Some(s) = smoothed.get(k).filter(|s| (s.t - g.t).abs() <= 1e-9) {
            // The RTS correction of the additive EKF leaves |q| ≠ 1.
            let mut x = s.x;
            InsSpace::default().normalize(&mut x);
            out.push(Estimate { t: s.t, x, p: s.p });
        }
    }
    out
}

/// The consecutive IMU sample pairs `(a, b)` with `a.t ≥ from` and `b.t ≤ to` (1 ns
/// tolerance): the steps a filter standing at `from` takes to reach `to`.
pub fn imu_intervals(
    imu: &[ImuSample],
    from: f64,
    to: f64,
) -> impl Iterator<Item = (&ImuSample, &ImuSample)> {
    imu.windows(2)
        .map(|w| (&w[0], &w[1]))
        .skip_while(move |(a, _)| a.t + 1e-9 < from)
        .take_while(move |(_, b)| b.t <= to + 1e-9)
}

/// The input held over the interval between two IMU samples: their mean.
pub fn imu_input(a: &ImuSample, b: &ImuSample) -> SVector<f64, NU> {
    let g = (a.gyro + b.gyro) * 0.5;
    let f = (a.accel + b.accel) * 0.5;
    SVector::<f64, NU>::from_column_slice(&[g[0], g[1], g[2], f[0], f[1], f[2]])
}
