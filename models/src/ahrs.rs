//! An attitude and heading reference system (AHRS): the framework's second reference
//! model, small enough to read in one sitting.
//!
//! State `x = [q0, q1, q2, q3, b_gx, b_gy, b_gz]`: the body→navigation (NED) attitude as a
//! Hamilton quaternion, scalar first, and the gyro bias (rad/s) in body axes. Its state
//! space is [`AhrsSpace`]: the quaternion's tangent is a body-frame rotation vector, so the
//! error state is `[δθ (rad), δb_g (rad/s)]`, six coordinates.
//!
//! - Process ([`Attitude`], input: the gyro at 200 Hz): `q̇ = ½ q ⊗ (ω̃ − b_g)`,
//!   `ḃ_g = 0`, driven by the gyro's white noise through the input and a bias random walk
//!   ([`Sensors::process_noise`]).
//! - Measurements: the accelerometer of a body that does not translate
//!   ([`Accelerometer`]: `f_b = Cᵀ(−g_n)`, 200 Hz) and a magnetometer in a fixed field
//!   ([`Magnetometer`]: `m_b = Cᵀ m_n`, 20 Hz on its own clock), `C` the body→NED rotation.
//!
//! The second half simulates a case: a tumbling body ([`Motion`], sinusoidal rates about all
//! three axes) integrated at 1 kHz, a gyro bias random walk, seeded sensor noise, and the
//! input and measurement streams the runner takes ([`Ahrs::case`]).
//!
//! ```
//! use fusekit::run::RunConfig;
//! use fusekit::{EngineKind, Filter};
//! use fusekit_models::ahrs::{attitude_error_deg, Ahrs};
//!
//! let ahrs = Ahrs { duration_s: 2.0, ..Ahrs::default() };
//! let mut case = ahrs.case(7).unwrap();
//! let mut filter = case.builder().build(EngineKind::Eskf).unwrap();
//! let record = case.fly(&mut filter, &RunConfig::default()).unwrap();
//! let truth = case.truth_at(filter.time());
//! assert_eq!(record.estimates.len(), 401); // the start and every 5 ms step
//! assert!(attitude_error_deg(&truth, &filter.estimate()) < 1.0);
//! ```

use fusekit::engine::ParticleConfig;
use fusekit::eval::Block;
use fusekit::manifold::{quat_mul_pure, quat_to_dcm, QuaternionBlock, StateSpace};
use fusekit::model::{euler_step, rk4_step};
use fusekit::run::{self, Estimate, InputStream, MeasurementSource, RunConfig, RunError, Stream};
use fusekit::sim::{gaussian, measurement_stream, noisy_inputs, propagate_truth, stamps};
use fusekit::{
    Continuous, Engine, Filter, FilterBuilder, FilterError, InputNoiseScaling, MeasurementModel,
    ProcessModel, ProcessNoise, Propagator, Scalar, Transition,
};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------------------
// The models and the filter's setup
// ---------------------------------------------------------------------------------------

/// Ambient state size: quaternion and gyro bias.
pub const N: usize = 7;
/// Tangent (error-state) size: attitude error and gyro-bias error.
pub const D: usize = 6;
/// Input size: the gyro.
pub const U: usize = 3;
/// Index of the gyro bias in the state (`4..7`); in the tangent it starts at 3.
pub const GYRO_BIAS: usize = 4;

/// The AHRS state space: a unit quaternion at index 0, then the Euclidean bias.
pub type AhrsSpace = QuaternionBlock<0, N, D>;
/// The builder of every engine on the AHRS.
pub type AhrsBuilder = FilterBuilder<Continuous<Attitude>, AhrsSpace, N, D, U>;
/// Any engine on the AHRS, chosen by name.
pub type AhrsEngine = Engine<Continuous<Attitude>, AhrsSpace, N, D, U>;

/// Strapdown attitude kinematics driven by a biased gyro: `q̇ = ½ q ⊗ (ω̃ − b_g)`,
/// `ḃ_g = 0` (Groves, *Principles of GNSS, Inertial and Multisensor Integrated Navigation
/// Systems*, 2nd ed., ch. 2 and 5; the bias is a random walk, its noise in the
/// process noise).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Attitude;

impl ProcessModel<N, U> for Attitude {
    #[inline(always)]
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, U>,
        _t: f64,
    ) -> SVector<S, N> {
        let w = Vector3::new(u[0] - x[4], u[1] - x[5], u[2] - x[6]);
        let q_dot = quat_mul_pure(&Vector4::new(x[0], x[1], x[2], x[3]), &w);
        let mut dx = SVector::<S, N>::zeros();
        for k in 0..4 {
            dx[k] = q_dot[k] * 0.5;
        }
        dx
    }
}

/// `Cᵀ v`: a navigation-frame vector in body axes, `C` the rotation of `x`'s quaternion
/// scaled to unit norm (so that the measurements do not see the norm, which the additive
/// EKF carries as a state of its own).
#[inline(always)]
pub fn body_of<S: Scalar>(x: &SVector<S, N>, v: &Vector3<f64>) -> Vector3<S> {
    let q = Vector4::new(x[0], x[1], x[2], x[3]);
    let c: Matrix3<S> = quat_to_dcm(&q) / q.dot(&q);
    Vector3::from_fn(|i, _| c[(0, i)] * v[0] + c[(1, i)] * v[1] + c[(2, i)] * v[2])
}

/// The accelerometer of a body that rotates about a fixed point at its sensor: the specific
/// force is `f_b = Cᵀ(−g_n)`, `g_n = [0, 0, g]` in NED, exactly (Groves ch. 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Accelerometer {
    /// Gravity (m/s²).
    pub gravity: f64,
    /// White noise per sample, 1σ (m/s²).
    pub sigma: f64,
}

impl MeasurementModel<N, 3> for Accelerometer {
    fn measure<S: Scalar>(&self, x: &SVector<S, N>) -> SVector<S, 3> {
        body_of(x, &Vector3::new(0.0, 0.0, -self.gravity))
    }
    fn noise(&self) -> SMatrix<f64, 3, 3> {
        SMatrix::from_diagonal_element(self.sigma.powi(2))
    }
}

/// A magnetometer in a fixed NED field `m_n`, calibrated (no hard or soft iron):
/// `m_b = Cᵀ m_n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Magnetometer {
    /// The field in NED (gauss).
    pub field: [f64; 3],
    /// White noise per sample, 1σ (gauss).
    pub sigma: f64,
}

impl MeasurementModel<N, 3> for Magnetometer {
    fn measure<S: Scalar>(&self, x: &SVector<S, N>) -> SVector<S, 3> {
        body_of(x, &Vector3::from(self.field))
    }
    fn noise(&self) -> SMatrix<f64, 3, 3> {
        SMatrix::from_diagonal_element(self.sigma.powi(2))
    }
}

/// The sensors' noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct Sensors {
    /// Gyro angle random walk (rad/√s): the density of its white rate noise.
    pub gyro_arw: f64,
    /// Gyro bias random walk (rad/s/√s).
    pub gyro_bias_walk: f64,
    /// The accelerometer.
    pub accelerometer: Accelerometer,
    /// The magnetometer.
    pub magnetometer: Magnetometer,
}

fusekit::with_setters!(Sensors {
    /// Sets [`Sensors::gyro_arw`].
    with_gyro_arw => gyro_arw: f64,
    /// Sets [`Sensors::gyro_bias_walk`].
    with_gyro_bias_walk => gyro_bias_walk: f64,
    /// Sets [`Sensors::accelerometer`].
    with_accelerometer => accelerometer: Accelerometer,
    /// Sets [`Sensors::magnetometer`].
    with_magnetometer => magnetometer: Magnetometer,
});

impl Default for Sensors {
    /// A MEMS-grade unit: 0.16°/s per 200 Hz gyro sample, 3 mg accelerometer noise, a
    /// 2 mG magnetometer in a mid-latitude field (dip 62°).
    fn default() -> Self {
        Self {
            gyro_arw: 2e-4,
            gyro_bias_walk: 1e-4,
            accelerometer: Accelerometer {
                gravity: 9.81,
                sigma: 0.03,
            },
            magnetometer: Magnetometer {
                field: [0.22, 0.0, 0.42],
                sigma: 0.002,
            },
        }
    }
}

impl Sensors {
    /// The process noise: the gyro's white noise through the input and the bias random
    /// walk as a density on the bias block of the tangent space (Groves ch. 14:
    /// `Q = S Δt` for each).
    ///
    /// The gyro noise enters as its density `ARW²` with `Q = C W Cᵀ Δt`
    /// ([`InputNoiseScaling::Dt`]), not as the per-sample variance with `Q = C W Cᵀ Δt²`
    /// (the same `Q` over a whole gyro interval): the runner splits an interval at every
    /// magnetometer stamp inside it, and per-sample variances would give the two parts
    /// `σ²(Δt₁² + Δt₂²)` instead of the interval's `σ²Δt²`, the density `S (Δt₁ + Δt₂)`
    /// exactly that (over the example's 100 runs: ANEES 5.98 against 5.90, the attitude
    /// block's 3.00 against 2.96).
    pub fn process_noise(&self) -> ProcessNoise<U, D> {
        ProcessNoise::from_inputs(SMatrix::from_diagonal_element(self.gyro_arw.powi(2)))
            .with_scaling(InputNoiseScaling::Dt)
            .with_additive_density(self.bias_walk())
    }

    /// The bias random walk's density in the tangent space: `(rad/s)²/s` on the bias block.
    pub fn bias_walk(&self) -> SMatrix<f64, D, D> {
        let mut density = SMatrix::<f64, D, D>::zeros();
        for i in 3..D {
            density[(i, i)] = self.gyro_bias_walk.powi(2);
        }
        density
    }
}

/// `P₀` in the tangent space: attitude σ (rad) about each body axis, gyro-bias σ (rad/s).
pub fn initial_covariance(attitude_sigma: f64, bias_sigma: f64) -> SMatrix<f64, D, D> {
    let sigma = |i: usize| if i < 3 { attitude_sigma } else { bias_sigma };
    SMatrix::from_diagonal(&SVector::from_fn(|i, _| sigma(i).powi(2)))
}

/// Every engine on the AHRS from one estimate, one tangent `P₀` and the sensors' noise.
pub fn builder(sensors: &Sensors, x0: SVector<f64, N>, p0: SMatrix<f64, D, D>) -> AhrsBuilder {
    FilterBuilder::new(Continuous::new(Attitude), AhrsSpace::default())
        .initial(x0, p0)
        .noise(sensors.process_noise())
        .particle_config(ParticleConfig::default().with_regularization(Some(1.0)))
}

// ---------------------------------------------------------------------------------------
// Evaluation, and the truth and sensor simulation
// ---------------------------------------------------------------------------------------

/// The blocks of the tangent space the evaluation reports on.
pub fn blocks() -> [Block; 2] {
    [Block::new("attitude", 0, 3), Block::new("gyro bias", 3, 3)]
}

/// The rotation angle between two states' attitudes (degrees).
pub fn attitude_error_deg(truth: &SVector<f64, N>, estimate: &SVector<f64, N>) -> f64 {
    let e: SVector<f64, D> = AhrsSpace::default().minus(truth, estimate);
    e.fixed_rows::<3>(0).norm().to_degrees()
}

/// When the sensors sample: rates (Hz) and clock offsets (s) from the start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct Clocks {
    /// Gyro (and filter) rate (Hz): the input grid starts at 0.
    pub gyro_hz: f64,
    /// Accelerometer rate (Hz) and offset (s).
    pub accelerometer: (f64, f64),
    /// Magnetometer rate (Hz) and offset (s).
    pub magnetometer: (f64, f64),
}

fusekit::with_setters!(Clocks {
    /// Sets [`Clocks::gyro_hz`].
    with_gyro_hz => gyro_hz: f64,
    /// Sets [`Clocks::accelerometer`].
    with_accelerometer => accelerometer: (f64, f64),
    /// Sets [`Clocks::magnetometer`].
    with_magnetometer => magnetometer: (f64, f64),
});

impl Default for Clocks {
    /// The gyro and the accelerometer at 200 Hz on one clock, the magnetometer at 20 Hz
    /// 13 ms off it (its samples fall between gyro samples).
    fn default() -> Self {
        Self {
            gyro_hz: 200.0,
            accelerometer: (200.0, 0.0),
            magnetometer: (20.0, 0.013),
        }
    }
}

impl Sensors {
    /// The gyro's per-sample noise variance (rad/s)² at `rate_hz`, `ARW² / Δt`: the white
    /// noise of a rate integrated over each sample interval (Groves ch. 4).
    pub fn gyro_variance(&self, rate_hz: f64) -> f64 {
        self.gyro_arw.powi(2) * rate_hz
    }
}

/// The body's angular rate, `ωᵢ(t) = Aᵢ sin(2π fᵢ t + φᵢ)` about each body axis: the body
/// tumbles through every attitude, so roll, pitch, heading and all three biases are
/// observable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    /// Amplitudes (rad/s).
    pub amplitude: [f64; 3],
    /// Frequencies (Hz).
    pub frequency_hz: [f64; 3],
    /// Phases (rad).
    pub phase: [f64; 3],
}

impl Default for Motion {
    fn default() -> Self {
        Self {
            amplitude: [0.8, 0.6, 0.7],
            frequency_hz: [0.11, 0.07, 0.05],
            phase: [0.0, 1.0, 2.0],
        }
    }
}

impl Motion {
    /// The true rate at `t` (rad/s).
    pub fn rate(&self, t: f64) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            let w = 2.0 * std::f64::consts::PI * self.frequency_hz[i];
            self.amplitude[i] * (w * t + self.phase[i]).sin()
        })
    }

    /// The mean rate over `[t0, t1]`: what an integrating gyro reports for the interval
    /// (its angle increment over the interval's length; Groves ch. 4). A rate sampled at
    /// `t0` and held would be off by `½ ω̇ Δt` all interval long, a systematic error the
    /// filter's white gyro noise does not model (over the example's 100 runs: ANEES 31
    /// against 5.9, every engine).
    pub fn mean_rate(&self, t0: f64, t1: f64) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            let w = 2.0 * std::f64::consts::PI * self.frequency_hz[i];
            let (a, p) = (self.amplitude[i], self.phase[i]);
            a * ((w * t0 + p).cos() - (w * t1 + p).cos()) / (w * (t1 - t0))
        })
    }
}

/// The truth's own dynamics: `q̇ = ½ q ⊗ ω(t)` with the continuous rate, `ḃ_g = 0` (the
/// bias walks by [`propagate_truth`]'s noise between steps).
impl ProcessModel<N, 0> for Motion {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        _u: &SVector<S, 0>,
        t: f64,
    ) -> SVector<S, N> {
        let w = self.rate(t).map(S::from_f64);
        let q_dot = quat_mul_pure(&Vector4::new(x[0], x[1], x[2], x[3]), &w);
        SVector::from_fn(|i, _| if i < 4 { q_dot[i] * 0.5 } else { S::zero() })
    }
}

/// The truth propagator: [`Motion`] integrated by RK4 on steps of at most 1 ms (five per
/// gyro interval), so that the truth follows the continuous rate, not the sampled one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth(pub Motion);

/// The truth's integration step (s).
const TRUTH_STEP: f64 = 1e-3;

impl Propagator<N, 0> for Truth {
    fn propagate<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, 0>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N> {
        let steps = (dt / TRUTH_STEP).ceil().max(1.0) as usize;
        let h = dt / steps as f64;
        (0..steps).fold(*x, |x, k| rk4_step(&self.0, &x, u, t + k as f64 * h, h))
    }
    fn linearization_map<S: Scalar>(
        &self,
        x: &SVector<S, N>,
        u: &SVector<S, 0>,
        t: f64,
        dt: f64,
    ) -> SVector<S, N> {
        euler_step(&self.0, x, u, t, dt)
    }
    fn transition(&self) -> Transition {
        Transition::FirstOrder
    }
}

/// A simulated case's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ahrs {
    /// The sensors' noise.
    pub sensors: Sensors,
    /// Their sampling.
    pub clocks: Clocks,
    /// The body's motion.
    pub motion: Motion,
    /// Duration (s).
    pub duration_s: f64,
    /// The true initial state.
    pub x0: SVector<f64, N>,
    /// The filter's initial attitude σ about each axis (rad).
    pub attitude_sigma: f64,
    /// The filter's initial gyro-bias σ (rad/s).
    pub bias_sigma: f64,
}

impl Default for Ahrs {
    /// 60 s of tumbling from a 40° heading with a 0.5°/s bias; the filter starts 5° and
    /// 0.6°/s (1σ) off.
    fn default() -> Self {
        let q = fusekit::manifold::quat_exp(&Vector3::new(0.1, -0.2, 0.7));
        Self {
            sensors: Sensors::default(),
            clocks: Clocks::default(),
            motion: Motion::default(),
            duration_s: 60.0,
            x0: SVector::from_column_slice(&[q[0], q[1], q[2], q[3], 0.008, -0.006, 0.004]),
            attitude_sigma: 5f64.to_radians(),
            bias_sigma: 0.01,
        }
    }
}

/// One simulated case: the truth, the sensor streams, and the filter's drawn start.
#[derive(Debug, Clone)]
pub struct Case {
    /// The true state on the gyro's grid.
    pub truth: Vec<SVector<f64, N>>,
    /// The gyro readings, each held over its interval.
    pub inputs: InputStream<U>,
    /// The accelerometer stream.
    pub accelerometer: Stream<Accelerometer, 3>,
    /// The magnetometer stream.
    pub magnetometer: Stream<Magnetometer, 3>,
    /// The filter's initial estimate, drawn from `N(x₀, P₀)`.
    pub x0_hat: SVector<f64, N>,
    /// `P₀` (tangent).
    pub p0: SMatrix<f64, D, D>,
    /// The configuration it was simulated from.
    pub config: Ahrs,
}

/// The independent random streams of a case's seed (one generator each, so that drawing
/// more of one quantity never shifts another).
#[derive(Clone, Copy)]
enum Draw {
    BiasWalk = 1,
    Gyro,
    Accelerometer,
    Magnetometer,
    Initial,
}

fn rng(seed: u64, draw: Draw) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(draw as u64);
    rng
}

impl Ahrs {
    /// The tangent `P₀` of the filter's start.
    pub fn initial_covariance(&self) -> SMatrix<f64, D, D> {
        initial_covariance(self.attitude_sigma, self.bias_sigma)
    }

    /// Simulates a case from `seed`: the truth on the gyro's grid (the bias walking by its
    /// density), the gyro's interval-mean rates plus bias plus white noise, the
    /// accelerometer and magnetometer sampled from the truth at their own stamps, and the
    /// initial estimate `x₀ ⊞ δ`, `δ ~ N(0, P₀)`.
    ///
    /// Errors: a configuration the simulation helpers refuse (rates, spans, covariances).
    pub fn case(&self, seed: u64) -> Result<Case, FilterError> {
        let s = &self.sensors;
        let space = AhrsSpace::default();
        let grid = stamps(self.clocks.gyro_hz, 0.0, 0.0, self.duration_s)?;
        let steps = grid.len().saturating_sub(1);
        let invalid = |e: run::StreamError| FilterError::InvalidConfig {
            what: e.to_string(),
        };
        let no_input = InputStream::new(grid.clone(), vec![SVector::<f64, 0>::zeros(); steps])
            .map_err(invalid)?;
        let mut r = rng(seed, Draw::BiasWalk);
        let truth = propagate_truth(
            &Truth(self.motion),
            &space,
            self.x0,
            &no_input,
            Some(&s.bias_walk()),
            &mut r,
        )?;
        let true_gyro: Vec<SVector<f64, U>> = (0..steps)
            .map(|k| {
                self.motion.mean_rate(grid[k], grid[k + 1]) + truth[k].fixed_rows::<3>(GYRO_BIAS)
            })
            .collect();
        let true_gyro = InputStream::new(grid.clone(), true_gyro).map_err(invalid)?;
        let w = SMatrix::<f64, U, U>::from_diagonal_element(s.gyro_variance(self.clocks.gyro_hz));
        let inputs = noisy_inputs(&true_gyro, &w, &mut rng(seed, Draw::Gyro))?;
        let at = |t: f64| truth_at(&self.motion, &grid, &truth, t);
        let (rate, offset) = self.clocks.accelerometer;
        let times = stamps(rate, offset, 0.0, self.duration_s)?;
        let mut r = rng(seed, Draw::Accelerometer);
        let accelerometer =
            measurement_stream("accelerometer", s.accelerometer, times, at, &mut r)?;
        let (rate, offset) = self.clocks.magnetometer;
        let times = stamps(rate, offset, 0.0, self.duration_s)?;
        let mut r = rng(seed, Draw::Magnetometer);
        let magnetometer = measurement_stream("magnetometer", s.magnetometer, times, at, &mut r)?;
        let p0 = self.initial_covariance();
        let delta = gaussian(&p0, &mut rng(seed, Draw::Initial), "initial covariance")?;
        Ok(Case {
            truth,
            inputs,
            accelerometer,
            magnetometer,
            x0_hat: space.plus(&self.x0, &delta),
            p0,
            config: *self,
        })
    }
}

/// The true state at any `t` of the span: the grid's state before `t`, propagated by the
/// truth's own integrator (the bias held, as the gyro saw it).
fn truth_at(motion: &Motion, grid: &[f64], truth: &[SVector<f64, N>], t: f64) -> SVector<f64, N> {
    let k = grid
        .partition_point(|&g| g <= t + 1e-12)
        .saturating_sub(1)
        .min(truth.len() - 1);
    let dt = t - grid[k];
    if dt <= 1e-12 {
        return truth[k];
    }
    let mut x = Truth(*motion).propagate(&truth[k], &SVector::<f64, 0>::zeros(), grid[k], dt);
    AhrsSpace::default().normalize(&mut x);
    x
}

impl Case {
    /// The true state at any `t` of the span: the grid's state before `t`, propagated by
    /// the truth's own integrator (the bias held, as the gyro saw it).
    pub fn truth_at(&self, t: f64) -> SVector<f64, N> {
        truth_at(&self.config.motion, self.inputs.grid(), &self.truth, t)
    }

    /// The true states at the estimates' times (what [`fusekit::eval::evaluate`] takes).
    pub fn truth_on(&self, estimates: &[Estimate<N, D>]) -> Vec<SVector<f64, N>> {
        estimates.iter().map(|e| self.truth_at(e.t)).collect()
    }

    /// The builder of every engine from this case's drawn start and `P₀`.
    pub fn builder(&self) -> AhrsBuilder {
        builder(&self.config.sensors, self.x0_hat, self.p0)
    }

    /// Runs `filter` over the gyro's grid, fusing both streams in time order (their
    /// innovations of earlier runs are cleared first).
    pub fn fly<F: Filter<N, D, U>>(
        &mut self,
        filter: &mut F,
        config: &RunConfig,
    ) -> Result<run::RunRecord<N, D>, RunError<N, D>> {
        self.accelerometer.take_innovations();
        self.magnetometer.take_innovations();
        let mut streams: [&mut dyn MeasurementSource<F, N, D, U>; 2] =
            [&mut self.accelerometer, &mut self.magnetometer];
        run::run(filter, &self.inputs, &mut streams, config, &mut ())
    }
}
