//! The square-root UKF (`fusekit::Srukf`): the UKF to round-off on a linear model, on a
//! quaternion model with every sigma-point rule (negative centre weights included), on the
//! AHRS and on RD-08 GPS; no repair and a positive semi-definite covariance where the UKF's
//! Cholesky fails; its choice by name and its smoother.

use fusekit::engine::{CholeskyRepair, CovarianceUpdate};
use fusekit::manifold::quat_exp;
use fusekit::run::Recording;
use fusekit::{
    Discrete, EngineKind, Euclidean, Filter, FilterBuilder, FilterError, KalmanConfig,
    MeasurementModel, ProcessNoise, Propagator, QuaternionBlock, Scalar, SigmaPoints, Smoother,
    Srukf, StateSpace, Ukf, UkfConfig,
};
use fusekit_models::ahrs::{body_of, Ahrs, AhrsSpace};
use fusekit_models::ins::{InsSpace, NE, NU, NX};
use fusekit_models::rd08::{run_flight, Scenario};
use nalgebra::{Matrix2, Matrix4, SMatrix, SVector, Vector2, Vector3, Vector4};

use crate::common::linear::{CvPlane, PlanePosition};
use crate::common::spin::Spin;

// ---------------------------------------------------------------------------------------
// How far apart two estimates are
// ---------------------------------------------------------------------------------------

/// The largest gaps between two estimates `(x, P)` in the reference's own scale: of the
/// means, `|(x ⊟ x_ref)ᵢ| / σᵢ`; of the covariances, `|ΔPᵢⱼ| / √(PᵢᵢPⱼⱼ)` (a correlation's
/// worth). Both are free of the states' units and meaningful for entries near zero, where
/// a gap relative to the entry itself is not.
#[derive(Debug, Clone, Copy, Default)]
struct Gap {
    mean: f64,
    cov: f64,
}

impl Gap {
    fn of<Sp: StateSpace<N, D>, const N: usize, const D: usize>(
        space: &Sp,
        (x, p): (&SVector<f64, N>, &SMatrix<f64, D, D>),
        (x_ref, p_ref): (&SVector<f64, N>, &SMatrix<f64, D, D>),
    ) -> Gap {
        let d = space.minus(x, x_ref);
        let sd = |i: usize| p_ref[(i, i)].sqrt();
        let mean = (0..D).map(|i| d[i].abs() / sd(i)).fold(0.0, f64::max);
        let cov = (0..D)
            .flat_map(|i| (0..D).map(move |j| (i, j)))
            .map(|(i, j)| (p[(i, j)] - p_ref[(i, j)]).abs() / (sd(i) * sd(j)))
            .fold(0.0, f64::max);
        Gap { mean, cov }
    }

    fn max(self, other: Gap) -> Gap {
        Gap {
            mean: self.mean.max(other.mean),
            cov: self.cov.max(other.cov),
        }
    }

    fn of_filters<Sp, F, G, const N: usize, const D: usize, const U: usize>(
        space: &Sp,
        f: &F,
        reference: &G,
    ) -> Gap
    where
        Sp: StateSpace<N, D>,
        F: Filter<N, D, U>,
        G: Filter<N, D, U>,
    {
        Gap::of(
            space,
            (&f.estimate(), &f.covariance()),
            (&reference.estimate(), &reference.covariance()),
        )
    }
}

/// The bound of the agreement tests: the two filters are one filter computed two ways, so
/// they differ by round-off amplified by the problem's conditioning, far below it.
const AGREEMENT: f64 = 1e-9;

/// A covariance is positive semi-definite to round-off: its smallest eigenvalue is above
/// `−64 ε` of its largest, and the factor it came from is lower triangular with a
/// non-negative diagonal.
fn assert_psd<const D: usize>(what: &str, s: &SMatrix<f64, D, D>, p: &SMatrix<f64, D, D>) {
    for c in 0..D {
        assert!(s[(c, c)] >= 0.0, "{what}: diagonal {c} is {}", s[(c, c)]);
        assert!((0..c).all(|r| s[(r, c)] == 0.0), "{what}: not lower");
    }
    let eig = nalgebra::DMatrix::from_column_slice(D, D, p.as_slice()).symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    assert!(
        lo >= -64.0 * f64::EPSILON * hi,
        "{what}: eigenvalue {lo:e} of {hi:e}"
    );
}

/// A repeatable pseudo-random sequence in [−1, 1] (a test's own noise, independent of any
/// library's generator).
fn wobble(k: usize, salt: f64) -> f64 {
    ((k as f64 + 1.0) * (12.9898 + salt)).sin() * 0.9 + ((k as f64) * 0.37 + salt).cos() * 0.1
}

// ---------------------------------------------------------------------------------------
// A linear model: the plane target observed in position
// ---------------------------------------------------------------------------------------

fn plane_x0() -> Vector4<f64> {
    Vector4::new(10.0, -5.0, 1.0, 0.5)
}

fn plane_p0() -> Matrix4<f64> {
    let mut p = Matrix4::from_diagonal(&Vector4::new(4.0, 4.0, 1.0, 1.0));
    p[(0, 2)] = 0.8;
    p[(2, 0)] = 0.8;
    p
}

fn plane_noise() -> ProcessNoise<2, 4> {
    ProcessNoise::from_inputs(Matrix2::identity() * 0.1)
}

fn plane_sensor() -> PlanePosition {
    PlanePosition {
        r: Matrix2::new(1.0, 0.3, 0.3, 0.5),
    }
}

/// The UKF and the square-root UKF on the same model with the same policy.
fn plane_pair(
    config: UkfConfig,
) -> (
    Ukf<Discrete<CvPlane>, Euclidean, 4, 4, 2>,
    Srukf<Discrete<CvPlane>, Euclidean, 4, 4, 2>,
) {
    let ukf = Ukf::new(
        Discrete(CvPlane),
        Euclidean,
        plane_x0(),
        plane_p0(),
        plane_noise(),
        0.0,
    )
    .unwrap()
    .with_config(config)
    .unwrap();
    let sr = Srukf::new(
        Discrete(CvPlane),
        Euclidean,
        plane_x0(),
        plane_p0(),
        plane_noise(),
        0.0,
    )
    .unwrap()
    .with_config(config)
    .unwrap();
    (ukf, sr)
}

/// The sigma-point rules the agreement tests run: the default Merwe set (centre weight 2
/// for the covariance), Merwe with a small α (a centre weight of about −1/α², the rank-1
/// downdate), Julier with `κ = 3 − D` (negative for `D > 3`), and the cubature rule
/// (no centre point).
fn rules(alpha: f64) -> [(&'static str, SigmaPoints); 4] {
    [
        ("merwe", SigmaPoints::default()),
        (
            "merwe small α",
            SigmaPoints::Merwe {
                alpha,
                beta: 2.0,
                kappa: 0.0,
            },
        ),
        ("julier", SigmaPoints::Julier { kappa: -3.0 }),
        ("cubature", SigmaPoints::Cubature),
    ]
}

/// 100 predicts and updates of the plane target, both covariance forms and every rule
/// (α = 0.1: a centre weight of −96 on the four states). On a linear model the centre
/// point's deviation is round-off, so the downdate removes almost nothing, but it runs at
/// every step. Measured: means within 2e-13 σ, covariances within 3e-13 of a correlation
/// (the small-α rule; 5e-14 for the others); bound 1e-9.
#[test]
fn agrees_with_the_ukf_on_a_linear_model() {
    let sensor = plane_sensor();
    for update in [CovarianceUpdate::Joseph, CovarianceUpdate::Standard] {
        for (name, rule) in rules(0.1) {
            let config = UkfConfig::default()
                .with_sigma_points(rule)
                .with_kalman(KalmanConfig::default().with_update(update));
            let (mut ukf, mut sr) = plane_pair(config);
            let mut gap = Gap::default();
            for k in 0..100 {
                let u = Vector2::new(wobble(k, 0.1), wobble(k, 0.2)) * 0.5;
                ukf.predict(&u, 0.1).unwrap();
                sr.predict(&u, 0.1).unwrap();
                gap = gap.max(Gap::of_filters(&Euclidean, &sr, &ukf));
                let x = ukf.estimate();
                let z = Vector2::new(x[0] + wobble(k, 0.3), x[1] + wobble(k, 0.4));
                let (a, b) = (
                    ukf.update(&sensor, &z).unwrap(),
                    sr.update(&sensor, &z).unwrap(),
                );
                assert!(a.accepted && b.accepted);
                assert!(
                    (a.nis - b.nis).abs() <= AGREEMENT * (1.0 + a.nis),
                    "{name} step {k}: NIS {} vs {}, S {} vs {}, gap so far {gap:?}",
                    a.nis,
                    b.nis,
                    a.covariance,
                    b.covariance
                );
                crate::common::assert_close(name, &b.covariance, &a.covariance, AGREEMENT);
                gap = gap.max(Gap::of_filters(&Euclidean, &sr, &ukf));
            }
            println!("linear, {update:?}, {name}: {gap:?}");
            assert!(
                gap.mean < AGREEMENT && gap.cov < AGREEMENT,
                "{update:?} {name}: {gap:?}"
            );
            assert_eq!(ukf.repairs(), 0, "{name}: a case without repairs");
        }
    }
}

/// Merwe's points with α = 1e-3 (the paper's choice; a centre weight of −1e6 beside pair
/// weights of 1.25e5): each filter's mean sums deviations of `√c σ = 2e-3 σ` with those
/// weights, so the round-off of a state of 10 m comes back amplified ~1e5 times, and
/// the two filters, which round differently, part by that much (measured: up to 2.4e-8 σ
/// over 100 steps). Neither is the better for it: held to the exact Kalman filter, the
/// square-root UKF's error is within twice the UKF's (measured: means 1.4e-8 σ off in
/// both forms, against the UKF's 1.5e-8 in Joseph form and 1.1e-8 in the standard one).
#[test]
fn a_tiny_alpha_costs_it_no_more_than_the_ukf() {
    let sensor = plane_sensor();
    let h = SMatrix::<f64, 2, 4>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
    let w = Matrix2::identity() * 0.1;
    let rule = SigmaPoints::Merwe {
        alpha: 1e-3,
        beta: 2.0,
        kappa: 0.0,
    };
    assert!(rule.weights(4).unwrap().cov[0] < -9e5);
    for update in [CovarianceUpdate::Joseph, CovarianceUpdate::Standard] {
        let config = UkfConfig::default()
            .with_sigma_points(rule)
            .with_kalman(KalmanConfig::default().with_update(update));
        let (mut ukf, mut sr) = plane_pair(config);
        let mut kf = TextbookKf {
            x: plane_x0(),
            p: plane_p0(),
        };
        let (mut gap_ukf, mut gap_sr, mut between) =
            (Gap::default(), Gap::default(), Gap::default());
        for k in 0..100 {
            let u = Vector2::new(wobble(k, 0.1), wobble(k, 0.2)) * 0.5;
            ukf.predict(&u, 0.1).unwrap();
            sr.predict(&u, 0.1).unwrap();
            kf.predict(&u, 0.1, &w);
            let z = Vector2::new(kf.x[0] + wobble(k, 0.3), kf.x[1] + wobble(k, 0.4));
            ukf.update(&sensor, &z).unwrap();
            sr.update(&sensor, &z).unwrap();
            kf.update(&h, &sensor.r, &z);
            gap_ukf = gap_ukf.max(Gap::of_filters_kf(&ukf, &kf));
            gap_sr = gap_sr.max(Gap::of_filters_kf(&sr, &kf));
            between = between.max(Gap::of_filters(&Euclidean, &sr, &ukf));
        }
        println!(
            "α = 1e-3, {update:?}: SR-UKF vs KF {gap_sr:?}, UKF vs KF {gap_ukf:?}, \
             between {between:?}"
        );
        assert!(gap_sr.mean <= 2.0 * gap_ukf.mean && gap_sr.cov <= 2.0 * gap_ukf.cov.max(1e-14));
        assert!(gap_sr.mean < 1e-7 && gap_sr.cov < 1e-7, "{gap_sr:?}");
    }
}

// ---------------------------------------------------------------------------------------
// A manifold model: the spinning body observed through two directions and its rate
// ---------------------------------------------------------------------------------------

type SpinSpace = QuaternionBlock<0, 7, 6>;

/// Two reference directions (down and north-ish) seen in body axes: nonlinear in the
/// attitude.
struct Directions;

impl MeasurementModel<7, 6> for Directions {
    fn measure<S: Scalar>(&self, x: &SVector<S, 7>) -> SVector<S, 6> {
        let a = body_of(x, &Vector3::new(0.0, 0.0, 1.0));
        let b = body_of(x, &Vector3::new(0.6, 0.1, 0.8));
        SVector::<S, 6>::from_column_slice(&[a[0], a[1], a[2], b[0], b[1], b[2]])
    }
    fn noise(&self) -> SMatrix<f64, 6, 6> {
        SMatrix::identity() * 0.05f64.powi(2)
    }
}

/// The body rate.
struct Rate;

impl MeasurementModel<7, 3> for Rate {
    fn measure<S: Scalar>(&self, x: &SVector<S, 7>) -> SVector<S, 3> {
        Vector3::new(x[4], x[5], x[6])
    }
    fn noise(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::identity() * 0.02f64.powi(2)
    }
}

fn spin_state(rotation: [f64; 3], rate: [f64; 3]) -> SVector<f64, 7> {
    let q = quat_exp(&Vector3::from(rotation));
    SVector::from_column_slice(&[q[0], q[1], q[2], q[3], rate[0], rate[1], rate[2]])
}

/// The UKF and the square-root UKF of the spinning body with `config`, started 0.4 rad
/// and 0.2 rad/s off with σ = 0.5 rad and 0.3 rad/s (sigma points a radian apart: far from
/// linear), the rate's noise a density. (`Spin` is not `Clone`, as a builder would need.)
#[allow(clippy::type_complexity)]
fn spin_pair(
    config: UkfConfig,
) -> (
    Ukf<Discrete<Spin>, SpinSpace, 7, 6, 0>,
    Srukf<Discrete<Spin>, SpinSpace, 7, 6, 0>,
) {
    let mut p0 = SMatrix::<f64, 6, 6>::zeros();
    for i in 0..3 {
        p0[(i, i)] = 0.25;
        p0[(i + 3, i + 3)] = 0.09;
    }
    p0[(0, 3)] = 0.05;
    p0[(3, 0)] = 0.05;
    let mut qc = SMatrix::<f64, 6, 6>::zeros();
    for i in 0..3 {
        qc[(i, i)] = 1e-5;
        qc[(i + 3, i + 3)] = 1e-3;
    }
    let x0 = spin_state([0.3, -0.2, 0.2], [0.5, 0.1, -0.4]);
    let noise = ProcessNoise::additive(qc);
    let ukf = Ukf::new(
        Discrete(Spin),
        SpinSpace::default(),
        x0,
        p0,
        noise.clone(),
        0.0,
    )
    .unwrap()
    .with_config(config)
    .unwrap();
    let sr = Srukf::new(Discrete(Spin), SpinSpace::default(), x0, p0, noise, 0.0)
        .unwrap()
        .with_config(config)
        .unwrap();
    (ukf, sr)
}

/// 40 steps of 0.1 s of the spinning body, each rule (α = 0.1: centre weight −96), both
/// covariance forms, the reset Jacobian on. Measured worst over rules and forms: means
/// within 5e-12 σ (the small-α rule, its weights amplifying round-off ~100 times; 6e-14
/// for the others), covariances within 4e-13 of a correlation; bound 1e-9.
#[test]
fn agrees_with_the_ukf_on_a_quaternion_model() {
    let space = SpinSpace::default();
    let truth0 = spin_state([0.0, 0.0, 0.0], [0.8, -0.3, 0.2]);
    for update in [CovarianceUpdate::Joseph, CovarianceUpdate::Standard] {
        for (name, rule) in rules(0.1) {
            let (mut ukf, mut sr) = spin_pair(
                UkfConfig::default()
                    .with_sigma_points(rule)
                    .with_kalman(KalmanConfig::default().with_update(update)),
            );
            let mut truth = truth0;
            let mut gap = Gap::default();
            for k in 0..40 {
                let u = SVector::<f64, 0>::zeros();
                // The truth spins by the same model, without noise.
                truth = Propagator::<7, 0>::propagate(&Discrete(Spin), &truth, &u, 0.0, 0.1);
                space.normalize(&mut truth);
                ukf.predict(&u, 0.1).unwrap();
                sr.predict(&u, 0.1).unwrap();
                gap = gap.max(Gap::of_filters(&space, &sr, &ukf));
                let mut z = Directions.measure(&truth);
                for (i, v) in z.iter_mut().enumerate() {
                    *v += 0.05 * wobble(k, i as f64);
                }
                let (a, b) = (
                    ukf.update(&Directions, &z).unwrap(),
                    sr.update(&Directions, &z).unwrap(),
                );
                assert!((a.nis - b.nis).abs() <= AGREEMENT * (1.0 + a.nis), "{name}");
                gap = gap.max(Gap::of_filters(&space, &sr, &ukf));
                if k % 4 == 0 {
                    let w = Rate.measure(&truth) + Vector3::new(0.01, -0.02, 0.005);
                    ukf.update(&Rate, &w).unwrap();
                    sr.update(&Rate, &w).unwrap();
                    gap = gap.max(Gap::of_filters(&space, &sr, &ukf));
                }
                assert_psd(name, sr.sqrt_covariance(), &sr.covariance());
            }
            println!("spin, {update:?}, {name}: {gap:?}");
            assert!(
                gap.mean < AGREEMENT && gap.cov < AGREEMENT,
                "{update:?} {name}: {gap:?}"
            );
            assert_eq!(ukf.repairs(), 0, "{name}");
        }
    }
}

/// The AHRS (gyro-driven quaternion and gyro bias, accelerometer and magnetometer) on the
/// framework's runner for 5 s, every recorded estimate compared: the default rule and
/// Merwe with α = 0.1. Measured over the 1001 estimates: means within 1.2e-11 σ,
/// covariances within 3e-12 of a correlation with the default rule; 4.3e-10 σ and 2e-11
/// with α = 0.1, whose centre weight of −96 amplifies each filter's own round-off;
/// bound 1e-9.
#[test]
fn agrees_with_the_ukf_on_the_ahrs() {
    let mut case = Ahrs {
        duration_s: 5.0,
        ..Ahrs::default()
    }
    .case(3)
    .unwrap();
    let space = AhrsSpace::default();
    for (name, rule) in &rules(0.1)[..2] {
        let builder = case.builder().sigma_points(*rule);
        let config = fusekit::run::RunConfig::default();
        let mut ukf = builder.ukf().unwrap();
        let a = case.fly(&mut ukf, &config).unwrap();
        let mut sr = builder.srukf().unwrap();
        let b = case.fly(&mut sr, &config).unwrap();
        assert_eq!(a.estimates.len(), b.estimates.len());
        let gap = a
            .estimates
            .iter()
            .zip(&b.estimates)
            .map(|(a, b)| Gap::of(&space, (&b.x, &b.p), (&a.x, &a.p)))
            .fold(Gap::default(), Gap::max);
        println!("ahrs, {name}: {gap:?} over {} estimates", a.estimates.len());
        assert!(
            gap.mean < AGREEMENT && gap.cov < AGREEMENT,
            "{name}: {gap:?}"
        );
        assert_eq!(ukf.repairs(), 0);
    }
}

/// RD-08 (the 16-state INS with GPS) for the first 2 s of flight (200 IMU steps, their
/// fixes), the default scenario's UKF and its square-root twin, built by name from one
/// builder. Measured over the 201 estimates and 21 fixes: means within 7e-14 σ,
/// covariances within 4e-14 of a correlation; bound 1e-9.
#[test]
fn agrees_with_the_ukf_on_rd08_gps() {
    let scenario = Scenario::default().with_duration_s(2.0);
    let case = crate::common::rd08::case(scenario.duration_s);
    let builder = scenario.builder(scenario.initial_estimate(&case.truth[0]), case.log.imu[0].t);
    let imu = &case.log.imu;
    let t_end = imu[imu.len() - 1].t;
    let model = scenario.gps_model();
    let fly = |f: &mut fusekit::Engine<_, _, NX, NE, NU>| {
        run_flight(
            f,
            imu,
            &case.log.gps,
            &model,
            t_end,
            Recording::Every(1),
            &mut (),
        )
        .unwrap()
    };
    let mut ukf = builder.build(EngineKind::Ukf).unwrap();
    let a = fly(&mut ukf);
    let mut sr = builder.build(EngineKind::Srukf).unwrap();
    let b = fly(&mut sr);
    assert_eq!(a.estimates.len(), b.estimates.len());
    assert!(!a.innovations.is_empty());
    assert_eq!(a.innovations.len(), b.innovations.len());
    let space = InsSpace::default();
    let gap = a
        .estimates
        .iter()
        .zip(&b.estimates)
        .map(|(a, b)| Gap::of(&space, (&b.x, &b.p), (&a.x, &a.p)))
        .fold(Gap::default(), Gap::max);
    println!(
        "rd08: {gap:?} over {} estimates and {} fixes",
        a.estimates.len(),
        a.innovations.len()
    );
    assert!(gap.mean < AGREEMENT && gap.cov < AGREEMENT, "{gap:?}");
    for (x, y) in a.innovations.iter().zip(&b.innovations) {
        assert!((x.nis - y.nis).abs() <= AGREEMENT * (1.0 + x.nis));
    }
}

// ---------------------------------------------------------------------------------------
// Where the UKF needs its repair
// ---------------------------------------------------------------------------------------

/// The textbook Kalman filter of the plane target, `P` in full: the reference the
/// singular-prior test is held to (its `S = H P Hᵀ + R ⪰ R` is well conditioned, so it
/// needs no factor of `P`).
struct TextbookKf {
    x: Vector4<f64>,
    p: Matrix4<f64>,
}

impl TextbookKf {
    fn predict(&mut self, u: &Vector2<f64>, dt: f64, w: &Matrix2<f64>) {
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let h = 0.5 * dt * dt;
        let g = SMatrix::<f64, 4, 2>::new(h, 0.0, 0.0, h, dt, 0.0, 0.0, dt);
        self.x = f * self.x + g * u;
        self.p = f * self.p * f.transpose() + g * w * g.transpose();
    }

    fn update(&mut self, h: &SMatrix<f64, 2, 4>, r: &Matrix2<f64>, z: &Vector2<f64>) {
        let s = h * self.p * h.transpose() + r;
        let k = self.p * h.transpose() * s.try_inverse().unwrap();
        self.x += k * (z - h * self.x);
        let ikh = Matrix4::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
    }
}

/// A prior with no velocity uncertainty at all (`P₀ = diag(4, 4, 0, 0)`, positive
/// semi-definite, not definite): the UKF's Cholesky fails at its first draws and its jitter
/// repairs them (counted), or its `Error` policy refuses the step. The square-root UKF
/// carries the singular factor (zero columns: sigma points that coincide with the centre)
/// and runs through without a repair, its covariance positive semi-definite at every step
/// and equal to the textbook Kalman filter's: measured within 1e-14 σ and 8e-15 of a
/// correlation (the UKF, after its one repair, 2e-10 σ and 2e-9); bound 1e-12.
#[test]
fn needs_no_repair_for_a_singular_prior() {
    let singular = Matrix4::from_diagonal(&Vector4::new(4.0, 4.0, 0.0, 0.0));
    let sensor = plane_sensor();
    let h = SMatrix::<f64, 2, 4>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
    let w = Matrix2::identity() * 0.1;
    let mut ukf = Ukf::new(
        Discrete(CvPlane),
        Euclidean,
        plane_x0(),
        singular,
        plane_noise(),
        0.0,
    )
    .unwrap();
    let mut strict = ukf
        .clone()
        .with_config(UkfConfig::default().with_repair(CholeskyRepair::Error))
        .unwrap();
    let mut sr = Srukf::new(
        Discrete(CvPlane),
        Euclidean,
        plane_x0(),
        singular,
        plane_noise(),
        0.0,
    )
    .unwrap();
    assert_eq!(
        strict.update(&sensor, &Vector2::new(10.5, -5.5)),
        Err(FilterError::NotPositiveDefinite {
            which: "state covariance P"
        })
    );
    let mut kf = TextbookKf {
        x: plane_x0(),
        p: singular,
    };
    let (mut gap_sr, mut gap_ukf) = (Gap::default(), Gap::default());
    for k in 0..30 {
        let z = Vector2::new(10.5 + 0.1 * k as f64, -5.5 + wobble(k, 0.5));
        ukf.update(&sensor, &z).unwrap();
        sr.update(&sensor, &z).unwrap();
        kf.update(&h, &sensor.r, &z);
        assert_psd("after an update", sr.sqrt_covariance(), &sr.covariance());
        // The textbook filter's velocity variances are exactly zero until the first
        // predict: compared where they are not.
        if k > 0 {
            gap_sr = gap_sr.max(Gap::of_filters_kf(&sr, &kf));
            gap_ukf = gap_ukf.max(Gap::of_filters_kf(&ukf, &kf));
        }
        let u = Vector2::new(wobble(k, 0.6), wobble(k, 0.7));
        ukf.predict(&u, 0.1).unwrap();
        sr.predict(&u, 0.1).unwrap();
        kf.predict(&u, 0.1, &w);
        assert_psd("after a predict", sr.sqrt_covariance(), &sr.covariance());
        gap_sr = gap_sr.max(Gap::of_filters_kf(&sr, &kf));
        gap_ukf = gap_ukf.max(Gap::of_filters_kf(&ukf, &kf));
    }
    println!(
        "singular prior: UKF repairs {}, SR-UKF vs KF {gap_sr:?}, UKF vs KF {gap_ukf:?}",
        ukf.repairs()
    );
    assert!(ukf.repairs() > 0);
    assert!(gap_sr.mean < 1e-12 && gap_sr.cov < 1e-12, "{gap_sr:?}");
}

impl Gap {
    fn of_filters_kf<F: Filter<4, 4, 2>>(f: &F, kf: &TextbookKf) -> Gap {
        Gap::of(&Euclidean, (&f.estimate(), &f.covariance()), (&kf.x, &kf.p))
    }
}

/// The difference of the two positions, `z = pₓ − p_y`, measured to σ = 1e-10 m beside
/// metres of spread: the posterior knows `pₓ − p_y` to 1e-20 m² and each position to
/// 0.5 m², a correlation of 1 − 1e-20, which no covariance in `f64` holds (`P` is singular
/// to round-off, and its Cholesky succeeds or fails by the rounding of one pivot).
fn difference() -> impl MeasurementModel<4, 1> {
    struct Difference;
    impl MeasurementModel<4, 1> for Difference {
        fn measure<S: Scalar>(&self, x: &SVector<S, 4>) -> SVector<S, 1> {
            SVector::<S, 1>::new(x[0] - x[1])
        }
        fn noise(&self) -> SMatrix<f64, 1, 1> {
            SMatrix::<f64, 1, 1>::new(1e-20)
        }
    }
    Difference
}

/// A strongly correlated update (see [`difference`]) repeated between predicts: the UKF's
/// posteriors fail their Cholesky at the next draw and its jitter repairs them (measured:
/// 13 repairs in 20 rounds), or its `Error` policy refuses the step (13 times). The
/// square-root UKF runs through with no repair, a positive semi-definite covariance at
/// every step, and its factor keeps the variance of `pₓ − p_y` that `P` cannot hold: after
/// the first update `|Sᵀv|²` (v = [1, −1, 0, 0]) equals the exact `2R/(2 + R)` to 1e-6
/// (measured 8e-12), where the UKF's `vᵀPv` is exactly 0.
#[test]
fn needs_no_repair_for_a_strongly_correlated_update() {
    let diff = difference();
    let p0 = Matrix4::identity();
    let builder = FilterBuilder::new(Discrete(CvPlane), Euclidean)
        .initial(plane_x0(), p0)
        .noise(plane_noise());
    let mut ukf = builder.ukf().unwrap();
    let mut sr = builder.srukf().unwrap();
    let mut strict = builder.clone().repair(CholeskyRepair::Error).ukf().unwrap();
    let r = 1e-20;
    let v = Vector4::new(1.0, -1.0, 0.0, 0.0);
    let z = SVector::<f64, 1>::new(15.2);
    ukf.update(&diff, &z).unwrap();
    sr.update(&diff, &z).unwrap();
    strict.update(&diff, &z).unwrap();
    let exact = 2.0 * r / (2.0 + r);
    let kept = (sr.sqrt_covariance().transpose() * v).norm_squared();
    let ukf_var = (v.transpose() * ukf.covariance() * v)[0];
    println!(
        "difference variance: exact {exact:e}, SR-UKF factor {kept:e} ({:e} relative), UKF P {ukf_var:e}",
        (kept - exact).abs() / exact
    );
    assert!(
        (kept - exact).abs() <= 1e-6 * exact,
        "{kept:e} vs {exact:e}"
    );
    let (mut refused, mut gap) = (0, Gap::default());
    for k in 0..20 {
        let u = Vector2::new(wobble(k, 0.8), wobble(k, 0.9));
        ukf.predict(&u, 0.1).unwrap();
        sr.predict(&u, 0.1).unwrap();
        if strict.predict(&u, 0.1).is_err() {
            refused += 1;
            strict = ukf
                .clone()
                .with_config(UkfConfig::default().with_repair(CholeskyRepair::Error))
                .unwrap();
        }
        assert_psd("after a predict", sr.sqrt_covariance(), &sr.covariance());
        let x = sr.estimate();
        let z = SVector::<f64, 1>::new(x[0] - x[1] + 1e-10 * wobble(k, 1.0));
        ukf.update(&diff, &z).unwrap();
        sr.update(&diff, &z).unwrap();
        strict.update(&diff, &z).unwrap();
        assert_psd("after an update", sr.sqrt_covariance(), &sr.covariance());
        gap = gap.max(Gap::of_filters(&Euclidean, &sr, &ukf));
    }
    println!(
        "strongly correlated update: UKF repairs {}, the strict UKF refused {refused} \
         predicts, SR-UKF vs UKF {gap:?}",
        ukf.repairs()
    );
    // Beside the direction P cannot hold, the two are one filter: they part by the
    // UKF's jitter, 1e-12 of the mean variance added at each repair (measured: means
    // 7e-14 σ apart, covariances 2.1e-9 of a correlation, in the velocities' small
    // variances).
    assert!(gap.mean < 1e-12 && gap.cov < 1e-8, "{gap:?}");
    assert!(ukf.repairs() > 0);
    assert!(refused > 0);
}

// ---------------------------------------------------------------------------------------
// By name, and its smoother
// ---------------------------------------------------------------------------------------

/// `"srukf"` names it everywhere engines are chosen by name, and its smoother is the
/// unscented RTS on its record: on the linear model the same smoothed estimates as the
/// UKF's (measured: means within 1e-14 σ, covariances within 5e-14 of a correlation;
/// bound 1e-9).
#[test]
fn is_chosen_by_name_and_smooths_as_the_ukf() {
    let kind: EngineKind = "srukf".parse().unwrap();
    assert_eq!(kind, EngineKind::Srukf);
    assert_eq!(kind.name(), "srukf");
    assert_eq!(kind.smoother_name(), Some("URTS"));
    assert!(EngineKind::ALL.contains(&kind));
    assert!(EngineKind::NAMES.contains("srukf"));
    let builder = FilterBuilder::new(Discrete(CvPlane), Euclidean)
        .initial(plane_x0(), plane_p0())
        .noise(plane_noise())
        .smoothing(true);
    let mut sr = builder.build_named("srukf").unwrap();
    let mut ukf = builder.build(EngineKind::Ukf).unwrap();
    assert_eq!(sr.kind(), EngineKind::Srukf);
    let sensor = plane_sensor();
    for k in 0..30 {
        let u = Vector2::new(wobble(k, 1.1), wobble(k, 1.2));
        sr.predict(&u, 0.1).unwrap();
        ukf.predict(&u, 0.1).unwrap();
        let x = ukf.estimate();
        let z = Vector2::new(x[0] + wobble(k, 1.3), x[1] + wobble(k, 1.4));
        sr.update(&sensor, &z).unwrap();
        ukf.update(&sensor, &z).unwrap();
    }
    let (a, b) = (ukf.smooth().unwrap(), sr.smooth().unwrap());
    assert_eq!(a.len(), b.len());
    assert_eq!(a.len(), 31);
    let gap = a
        .iter()
        .zip(&b)
        .map(|(a, b)| {
            assert_eq!(a.t, b.t);
            Gap::of(&Euclidean, (&b.x, &b.p), (&a.x, &a.p))
        })
        .fold(Gap::default(), Gap::max);
    println!("smoothed: {gap:?}");
    assert!(gap.mean < AGREEMENT && gap.cov < AGREEMENT, "{gap:?}");
    // A checkpoint carries the factor and the record: the restored filter smooths alike.
    let text = serde_json::to_string(&sr).unwrap();
    let back: fusekit::Engine<Discrete<CvPlane>, Euclidean, 4, 4, 2> =
        serde_json::from_str(&text).unwrap();
    assert_eq!(back.kind(), EngineKind::Srukf);
    assert_eq!(back.smooth().unwrap(), b);
}

/// A prior that no distribution has (pairwise correlations 0.9, 0.9 and −0.9: an
/// eigenvalue of −0.85), which the UKF would clamp at its first draw, is refused when the
/// square-root UKF is built: it carries a factor from the start and repairs nothing.
#[test]
fn refuses_an_indefinite_prior() {
    let sd = Vector4::new(2.0, 2.0, 1.0, 1.0);
    let mut rho = Matrix4::identity();
    for (i, j, r) in [(0, 1, 0.9), (0, 2, 0.9), (1, 2, -0.9)] {
        rho[(i, j)] = r;
        rho[(j, i)] = r;
    }
    let p0 = Matrix4::from_diagonal(&sd) * rho * Matrix4::from_diagonal(&sd);
    let built = Srukf::new(
        Discrete(CvPlane),
        Euclidean,
        plane_x0(),
        p0,
        plane_noise(),
        0.0,
    );
    assert_eq!(
        built.err(),
        Some(FilterError::NotPositiveDefinite {
            which: "initial covariance P₀"
        })
    );
}
