//! Bad inputs are errors, never panics, and a failed (or gated) step leaves the filter
//! exactly as it was: estimate, covariance and time compared bit for bit.

use fusekit::{
    Discrete, DiscreteProcessModel, Euclidean, Filter, FilterError, Kalman, KalmanConfig,
    MeasurementModel, ProcessNoise, QuaternionBlock, Scalar, Ukf, UkfConfig,
};
use nalgebra::{Matrix2, Matrix4, SMatrix, SVector, Vector2, Vector4};

use crate::common::linear::{CvPlane, PlanePosition};
use crate::common::spin::Spin;

// ---------------------------------------------------------------------------------------
// Models
// ---------------------------------------------------------------------------------------

// The 2-D constant-velocity target (`CvPlane`), observed in position (`PlanePosition`)
// with an R each test sets: this one, or a NaN or an indefinite one to be refused.

fn good_sensor() -> PlanePosition {
    PlanePosition {
        r: Matrix2::from_diagonal(&Vector2::new(1.0, 1.0)),
    }
}

/// A model that overflows: x⁺ = exp(x)·1e300.
struct Explodes;

impl DiscreteProcessModel<4, 2> for Explodes {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 4>,
        _u: &SVector<S, 2>,
        _t: f64,
        _dt: f64,
    ) -> SVector<S, 4> {
        x.map(|v| v.exp() * 1e300)
    }
}

/// A measurement model that is undefined at the estimate (ln of a negative number).
struct LogOfNegative;

impl MeasurementModel<4, 1> for LogOfNegative {
    fn measure<S: Scalar>(&self, x: &SVector<S, 4>) -> SVector<S, 1> {
        SVector::<S, 1>::new((-x[0]).ln())
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(1.0)
    }
}

// ---------------------------------------------------------------------------------------
// Filters and bit-for-bit snapshots
// ---------------------------------------------------------------------------------------

fn x0() -> Vector4<f64> {
    Vector4::new(10.0, -5.0, 1.0, 0.5)
}

fn p0() -> Matrix4<f64> {
    Matrix4::from_diagonal(&Vector4::new(4.0, 4.0, 1.0, 1.0))
}

fn noise() -> ProcessNoise<2, 4> {
    ProcessNoise::from_inputs(Matrix2::identity() * 0.1)
}

/// An EKF that has already done some work (so the covariance is not diagonal).
fn ekf() -> impl Filter<4, 4, 2> + Clone {
    let mut f = Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 2.0).unwrap();
    warm_up(&mut f);
    f
}

/// The error-state EKF on the same model.
fn eskf() -> impl Filter<4, 4, 2> + Clone {
    let mut f = Kalman::eskf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 2.0).unwrap();
    warm_up(&mut f);
    f
}

/// The UKF on the same model.
fn ukf() -> impl Filter<4, 4, 2> + Clone {
    let mut f = Ukf::new(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 2.0).unwrap();
    warm_up(&mut f);
    f
}

fn warm_up<F: Filter<4, 4, 2>>(f: &mut F) {
    f.predict(&Vector2::new(0.2, -0.1), 0.1).unwrap();
    f.update(&good_sensor(), &Vector2::new(10.3, -4.8)).unwrap();
    f.predict(&Vector2::new(0.0, 0.3), 0.25).unwrap();
}

/// Everything observable about a filter, as raw bits: estimate, covariance, time.
type Snapshot = (Vec<u64>, Vec<u64>, u64);

/// Takes a [`Snapshot`].
fn snapshot<F, const N: usize, const D: usize, const U: usize>(f: &F) -> Snapshot
where
    F: Filter<N, D, U>,
{
    (
        f.estimate().iter().map(|v| v.to_bits()).collect(),
        f.covariance().iter().map(|v| v.to_bits()).collect(),
        f.time().to_bits(),
    )
}

macro_rules! unchanged_after {
    ($filter:expr, |$f:ident| $op:expr) => {{
        let mut $f = $filter;
        let before = snapshot(&$f);
        let result = $op;
        assert_eq!(snapshot(&$f), before, "filter changed by a failed step");
        result
    }};
}

/// Runs the same failing operation on the EKF, the ESKF and the UKF, checks each is
/// unchanged (bit for bit), and returns the three results.
macro_rules! on_every_engine {
    (|$f:ident| $op:expr) => {{
        let a = unchanged_after!(ekf(), |$f| $op);
        let b = unchanged_after!(eskf(), |$f| $op);
        let c = unchanged_after!(ukf(), |$f| $op);
        [a, b, c]
    }};
}

// ---------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------

#[test]
fn non_finite_input_is_rejected() {
    for r in on_every_engine!(|f| f.predict(&Vector2::new(f64::NAN, 0.0), 0.1)) {
        assert_eq!(
            r,
            Err(FilterError::NonFinite {
                what: "input u",
                index: 0
            })
        );
    }
    for r in on_every_engine!(|f| f.predict(&Vector2::new(0.0, f64::INFINITY), 0.1)) {
        assert_eq!(
            r,
            Err(FilterError::NonFinite {
                what: "input u",
                index: 1
            })
        );
    }
    // Through predict_to as well.
    for r in on_every_engine!(|f| f.predict_to(&Vector2::new(f64::NEG_INFINITY, 0.0), 3.0)) {
        assert!(matches!(
            r,
            Err(FilterError::NonFinite {
                what: "input u",
                ..
            })
        ));
    }
}

#[test]
fn non_finite_measurement_is_rejected() {
    for z in [
        Vector2::new(f64::NAN, 0.0),
        Vector2::new(1.0, f64::INFINITY),
        Vector2::new(f64::NEG_INFINITY, f64::NAN),
    ] {
        let index = z.iter().position(|v| !v.is_finite()).unwrap();
        for r in on_every_engine!(|f| f.update(&good_sensor(), &z)) {
            assert_eq!(
                r,
                Err(FilterError::NonFinite {
                    what: "measurement z",
                    index
                })
            );
        }
    }
}

#[test]
fn non_finite_noise_or_prediction_is_rejected() {
    let nan_r = PlanePosition {
        r: Matrix2::new(1.0, f64::NAN, f64::NAN, 1.0),
    };
    for r in on_every_engine!(|f| f.update(&nan_r, &Vector2::new(10.0, -5.0))) {
        assert!(matches!(
            r,
            Err(FilterError::NonFinite {
                what: "measurement noise R",
                ..
            })
        ));
    }
    for r in on_every_engine!(|f| f.update(&LogOfNegative, &SVector::<f64, 1>::new(0.0))) {
        assert!(matches!(r, Err(FilterError::NonFinite { .. })), "{r:?}");
    }
    // A model whose prediction is finite (≈ 1e300) but unusable: its squared norm overflows.
    let mut f = Kalman::ekf(Discrete(Explodes), Euclidean, x0(), p0(), noise(), 0.0).unwrap();
    let before = snapshot(&f);
    let r = f.predict(&Vector2::zeros(), 0.1);
    assert!(
        matches!(
            r,
            Err(FilterError::Overflow {
                what: "predicted state"
            })
        ),
        "{r:?}"
    );
    assert_eq!(snapshot(&f), before);
}

#[test]
fn indefinite_innovation_covariance_is_rejected() {
    // R = diag(−10, −10): finite, but S = H P Hᵀ + R is negative definite.
    let bad = PlanePosition {
        r: Matrix2::from_diagonal(&Vector2::new(-10.0, -10.0)),
    };
    for r in on_every_engine!(|f| f.update(&bad, &Vector2::new(10.0, -5.0))) {
        assert_eq!(
            r,
            Err(FilterError::NotPositiveDefinite {
                which: "innovation covariance S"
            })
        );
    }
    // Indefinite (one negative eigenvalue) is caught too.
    let bad = PlanePosition {
        r: Matrix2::new(1.0, 0.0, 0.0, -100.0),
    };
    for r in on_every_engine!(|f| f.update(&bad, &Vector2::new(10.0, -5.0))) {
        assert!(matches!(r, Err(FilterError::NotPositiveDefinite { .. })));
    }
}

#[test]
fn invalid_steps_are_rejected() {
    let u = Vector2::new(0.1, 0.1);
    for dt in [-0.1, -1e-300, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for r in on_every_engine!(|f| f.predict(&u, dt)) {
            match r {
                Err(FilterError::InvalidStep { dt: got }) => {
                    assert_eq!(got.to_bits(), dt.to_bits())
                }
                other => panic!("dt = {dt}: expected InvalidStep, got {other:?}"),
            }
        }
    }
    // predict_to a non-finite time: also an invalid step.
    for t in [f64::NAN, f64::INFINITY] {
        for r in on_every_engine!(|f| f.predict_to(&u, t)) {
            assert!(matches!(r, Err(FilterError::InvalidStep { .. })), "{r:?}");
        }
    }
}

#[test]
fn predict_to_the_past_is_rejected() {
    let u = Vector2::new(0.1, 0.1);
    for r in on_every_engine!(|f| {
        let now = f.time();
        (now, f.predict_to(&u, now - 0.05))
    }) {
        let (now, result) = r;
        assert_eq!(
            result,
            Err(FilterError::TimeWentBackwards {
                now,
                at: now - 0.05
            })
        );
    }
    // Just one ulp into the past.
    for r in on_every_engine!(|f| f.predict_to(&u, f.time().next_down())) {
        assert!(matches!(r, Err(FilterError::TimeWentBackwards { .. })));
    }
}

#[test]
fn gated_outlier_is_reported_and_ignored() {
    let gate = KalmanConfig::default().with_gate_probability(Some(0.99));
    let threshold = fusekit::stats::chi2_quantile(0.99, 2);
    let gated = |f: &mut dyn FnMut(&PlanePosition, &Vector2<f64>) -> fusekit::Innovation<2>| {
        let inn = f(&good_sensor(), &Vector2::new(1e4, -1e4));
        assert!(!inn.accepted);
        assert!(inn.nis > threshold, "NIS {} vs gate {threshold}", inn.nis);
        assert!(inn.nis.is_finite());
    };
    let mut ekf = Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 2.0)
        .unwrap()
        .with_config(gate)
        .unwrap();
    warm_up(&mut ekf);
    let mut eskf = Kalman::eskf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 2.0)
        .unwrap()
        .with_config(gate)
        .unwrap();
    warm_up(&mut eskf);
    let before = snapshot(&ekf);
    gated(&mut |h, z| ekf.update(h, z).unwrap());
    assert_eq!(snapshot(&ekf), before);
    let before = snapshot(&eskf);
    gated(&mut |h, z| eskf.update(h, z).unwrap());
    assert_eq!(snapshot(&eskf), before);
    let mut ukf = Ukf::new(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 2.0)
        .unwrap()
        .with_config(UkfConfig::default().with_kalman(gate))
        .unwrap();
    warm_up(&mut ukf);
    let before = snapshot(&ukf);
    gated(&mut |h, z| ukf.update(h, z).unwrap());
    assert_eq!(snapshot(&ukf), before);

    // An inlier passes the same gate and does change the estimate.
    let z = Vector2::new(ekf.estimate()[0] + 0.5, ekf.estimate()[1] - 0.3);
    let inn = ekf.update(&good_sensor(), &z).unwrap();
    assert!(inn.accepted && inn.nis <= threshold);
    assert_ne!(snapshot(&ekf), before);
}

#[test]
fn invalid_gate_probability_is_rejected() {
    for p in [0.0, 1.0, -0.5, 1.5, f64::NAN, f64::INFINITY] {
        let config = KalmanConfig::default().with_gate_probability(Some(p));
        let f = Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 0.0).unwrap();
        assert!(
            matches!(
                f.with_config(config),
                Err(FilterError::InvalidConfig { .. })
            ),
            "gate probability {p} accepted"
        );
        let f = Kalman::eskf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), 0.0).unwrap();
        assert!(matches!(
            f.with_config(config),
            Err(FilterError::InvalidConfig { .. })
        ));
    }
}

#[test]
fn invalid_initial_conditions_are_rejected() {
    let mut x = x0();
    x[2] = f64::NAN;
    assert!(matches!(
        Kalman::ekf(Discrete(CvPlane), Euclidean, x, p0(), noise(), 0.0),
        Err(FilterError::NonFinite {
            what: "initial state",
            index: 2
        })
    ));
    let mut p = p0();
    p[(1, 1)] = f64::INFINITY;
    assert!(matches!(
        Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), p, noise(), 0.0),
        Err(FilterError::NonFinite {
            what: "initial covariance",
            ..
        })
    ));
    assert!(matches!(
        Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), -p0(), noise(), 0.0),
        Err(FilterError::NotPositiveDefinite { .. })
    ));
    assert!(matches!(
        Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), p0(), noise(), f64::NAN),
        Err(FilterError::InvalidConfig { .. })
    ));
}

/// Observes the rates.
struct Gyro;

impl MeasurementModel<7, 3> for Gyro {
    fn measure<S: Scalar>(&self, x: &SVector<S, 7>) -> SVector<S, 3> {
        nalgebra::Vector3::new(x[4], x[5], x[6])
    }
    fn noise(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::identity() * 0.01
    }
}

#[test]
fn manifold_eskf_is_unchanged_by_failed_steps() {
    let x = SVector::<f64, 7>::from_column_slice(&[1.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3]);
    let p = SMatrix::<f64, 6, 6>::identity() * 0.1;
    let noise = ProcessNoise::additive(SMatrix::<f64, 6, 6>::identity() * 1e-3);
    let mut f = Kalman::eskf(Discrete(Spin), QuaternionBlock::<0, 7, 6>, x, p, noise, 0.0).unwrap();
    f.predict(&SVector::<f64, 1>::zeros(), 0.1).unwrap();
    f.update(&Gyro, &nalgebra::Vector3::new(0.1, -0.2, 0.3))
        .unwrap();
    let before = snapshot(&f);
    assert!(f.predict(&SVector::<f64, 1>::new(f64::NAN), 0.1).is_err());
    assert!(f.predict(&SVector::<f64, 1>::zeros(), -0.1).is_err());
    assert!(f.predict_to(&SVector::<f64, 1>::zeros(), -1.0).is_err());
    assert!(f
        .update(&Gyro, &nalgebra::Vector3::new(f64::NAN, 0.0, 0.0))
        .is_err());
    assert_eq!(snapshot(&f), before);
}

/// A covariance that fails its factorisation: the UKF's `Jitter` policy repairs it, counts
/// the repair and updates from the repaired prior in both covariance forms alike; the
/// `Error` policy rejects the step and leaves the filter as it was.
#[test]
fn ukf_repairs_or_rejects_a_covariance_that_fails_its_factor() {
    use fusekit::engine::{CholeskyRepair, CovarianceUpdate};
    // Zero velocity variances: positive semi-definite, not definite.
    let singular = Matrix4::from_diagonal(&Vector4::new(4.0, 4.0, 0.0, 0.0));
    let ukf = |repair, update| {
        let config = UkfConfig::default()
            .with_repair(repair)
            .with_kalman(KalmanConfig::default().with_update(update));
        Ukf::new(Discrete(CvPlane), Euclidean, x0(), singular, noise(), 0.0)
            .unwrap()
            .with_config(config)
            .unwrap()
    };
    let z = Vector2::new(10.5, -5.5);
    let jitter = CholeskyRepair::Jitter { max_tries: 4 };
    let (mut joseph, mut standard) = (
        ukf(jitter, CovarianceUpdate::Joseph),
        ukf(jitter, CovarianceUpdate::Standard),
    );
    joseph.update(&good_sensor(), &z).unwrap();
    standard.update(&good_sensor(), &z).unwrap();
    assert_eq!((joseph.repairs(), standard.repairs()), (1, 1));
    let (a, b) = (joseph.covariance(), standard.covariance());
    assert!((a - b).amax() < 1e-12 * a.amax(), "{a} vs {b}");
    assert!((joseph.estimate() - standard.estimate()).amax() < 1e-12);
    // Position variances 4 → 4·1/(4 + 1) = 0.8.
    assert!(
        (a[(0, 0)] - 0.8).abs() < 1e-9 && (a[(1, 1)] - 0.8).abs() < 1e-9,
        "{a}"
    );

    let mut strict = ukf(CholeskyRepair::Error, CovarianceUpdate::Joseph);
    let before = snapshot(&strict);
    for r in [
        strict.predict(&Vector2::zeros(), 0.1).map(|_| ()),
        strict.update(&good_sensor(), &z).map(|_| ()),
    ] {
        assert_eq!(
            r,
            Err(FilterError::NotPositiveDefinite {
                which: "state covariance P"
            })
        );
        assert_eq!(snapshot(&strict), before);
    }
    assert_eq!(strict.repairs(), 0);
}

/// A covariance beyond the jitter's reach: pairwise correlations that no joint
/// distribution has (ρ(pₓ, p_y) = ρ(pₓ, vₓ) = 0.9, ρ(p_y, vₓ) = −0.9: an eigenvalue of
/// −0.85). The UKF's repair clamps its eigenvalues: the update is the Kalman update from
/// the clamped prior, counted once, and the filter runs on from a posterior that needs no
/// further repair.
#[test]
fn ukf_clamps_an_indefinite_covariance_and_runs_on() {
    let sd = Vector4::new(2.0, 2.0, 1.0, 1.0);
    let mut rho = Matrix4::identity();
    for (i, j, r) in [(0, 1, 0.9), (0, 2, 0.9), (1, 2, -0.9)] {
        rho[(i, j)] = r;
        rho[(j, i)] = r;
    }
    let p0 = Matrix4::from_diagonal(&sd) * rho * Matrix4::from_diagonal(&sd);
    let eig = p0.symmetric_eigen();
    assert!(eig.eigenvalues.min() < -0.5, "{}", eig.eigenvalues);
    let mut f = Ukf::new(Discrete(CvPlane), Euclidean, x0(), p0, noise(), 2.0).unwrap();
    assert_eq!(f.repairs(), 0, "building the filter counts no repair");

    // The clamp the repair documents, done here by hand: eigenvalues at least
    // 1e-12·mean(diag), eigenvectors kept.
    let floor = 1e-12 * p0.trace() / 4.0;
    let clamped = {
        let mut e = eig;
        e.eigenvalues.apply(|v| *v = v.max(floor));
        e.recompose()
    };
    let sensor = good_sensor();
    let z = Vector2::new(10.5, -5.5);
    let h = SMatrix::<f64, 2, 4>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
    let s = h * clamped * h.transpose() + sensor.r;
    let k = clamped * h.transpose() * s.try_inverse().unwrap();
    let x_kf = x0() + k * (z - h * x0());
    let p_kf = clamped - k * s * k.transpose();

    let innovation = f.update(&sensor, &z).unwrap();
    assert!(innovation.accepted);
    assert_eq!(f.repairs(), 1);
    let p = f.covariance();
    // The UKF is the Kalman filter on a linear model: they differ by round-off alone,
    // a few ulps of the prior's 4 m² at each of a dozen products (S ≥ R = I keeps the
    // inverse well conditioned).
    let tol = 100.0 * f64::EPSILON * 4.0;
    assert!((p - p_kf).amax() <= tol, "{}", (p - p_kf).amax());
    // The estimate moves by K ν with |ν| < 1 m: the gain's round-off, not amplified.
    assert!(
        (f.estimate() - x_kf).amax() <= tol,
        "{}",
        (f.estimate() - x_kf).amax()
    );
    for step in 0..5 {
        f.predict(&Vector2::new(0.1, 0.0), 0.1).unwrap();
        f.update(&sensor, &(z + Vector2::new(0.01, 0.0) * step as f64))
            .unwrap();
        let p = f.covariance();
        assert_eq!(p, p.transpose(), "step {step}: symmetric");
        assert!(p.cholesky().is_some(), "step {step}: positive definite");
        assert!(f.estimate().iter().all(|v| v.is_finite()));
    }
    assert_eq!(
        f.repairs(),
        1,
        "the posterior of the clamped prior needs no repair"
    );
}
