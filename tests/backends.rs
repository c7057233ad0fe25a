//! Same answers on every backend: a 20 s RD-08 flight (100 Hz IMU, GPS) filtered by the
//! EKF, the error-state EKF and the UKF on nalgebra fixed-size (the reference), nalgebra
//! dynamic and faer gives the same estimates, covariances and innovations to 1e-9
//! relative.
//!
//! "Relative": each state component against its own size; each covariance entry against
//! the scale `√(PᵢᵢPⱼⱼ)` of its row and column for the Kalman engines. The UKF rebuilds
//! `P` from sigma points of `chol(P)` at every step, so round-off in its large
//! (position) entries reaches its smallest (≈1e-12 against ≈10) entries: there `P` is
//! compared norm-wise. And the UKF misses 1e-9 on the state. Its update in the standard
//! form `P − K S Kᵀ` amplified round-off by itself: the first GPS fix takes the latitude
//! variance from 4e-4 to 6e-13 rad² as a difference of numbers ≈ 4e-4, and a 4-ulp change
//! of `P₀` moved the state by 1.6e-5 relative within 0.8 s (the EKF's standard form does
//! the same). The default Joseph form with the statistically linearised H cuts that to
//! 1.4e-8 ([`ukf_joseph_form_does_not_amplify_round_off`]; the rest is the sigma-point
//! mean, settled to 1e-8 of its spread), and the backends then agree to ≈ 2e-6 over the
//! 20 s (5.3e-4 in the standard form). Across backends the UKF is asserted to 1e-4.

use fusekit::backend::{Backend, Faer, NalgebraDynamic, NalgebraFixed};
use fusekit::engine::{CovarianceUpdate, KalmanConfig, Ukf, UkfConfig};
use fusekit::manifold::chart_jacobian;
use fusekit::{Continuous, Euclidean, Filter};
use fusekit_models::ins::{Ins, InsSpace, NE, NX};
use fusekit_models::rocket::Rocket;
use fusekit_models::scenario::{run_filter, EngineKind, FilterRun, InsFilter, Rd08Case, Scenario};
use nalgebra::SMatrix;

const TOL: f64 = 1e-9;

/// The UKF's tolerance (see the file's doc): it misses 1e-9. Measured worst over the
/// 20 s: state 1.7e-6 (dynamic) and 2.2e-6 (faer) relative, covariance 5.9e-11 norm-wise
/// (the bound leaves a margin for CPUs whose kernels round differently).
const UKF_TOL: f64 = 1e-4;

fn scenario() -> Scenario {
    Scenario {
        duration_s: 20.0,
        ..Scenario::default()
    }
}

fn case(scenario: &Scenario) -> Rd08Case {
    let flight = scenario.fly(&Rocket::rd08().unwrap()).unwrap();
    scenario.sense(flight).unwrap()
}

/// `|a − b| ≤ TOL·max(|a|, |b|, floor)`; the floor is the scale of the quantity (so that
/// entries that are round-off-small next to their neighbours compare on that scale).
fn close(a: f64, b: f64, floor: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(floor)
}

/// How covariances are compared (see the file's doc).
#[derive(Clone, Copy)]
enum CovarianceScale {
    /// Each entry on the scale of its row and column.
    Entrywise,
    /// The whole matrix on the scale of its largest entry.
    Normwise,
}

/// Every estimate, covariance and innovation of `run` agrees with `reference`.
fn assert_same(
    label: &str,
    reference: &FilterRun,
    run: &FilterRun,
    scale: CovarianceScale,
    tol: f64,
) {
    assert_eq!(reference.estimates.len(), run.estimates.len(), "{label}");
    assert_eq!(
        reference.innovations.len(),
        run.innovations.len(),
        "{label}"
    );
    let (mut worst, mut worst_p): (f64, f64) = (0.0, 0.0);
    for (a, b) in reference.estimates.iter().zip(&run.estimates) {
        assert_eq!(a.t, b.t, "{label}");
        for i in 0..NX {
            // Components of order one or smaller (quaternion, biases in SI) on a unit floor
            // would hide nothing: use each component's own size, floored at 1e-6.
            assert!(
                close(a.x[i], b.x[i], 1e-6, tol),
                "{label}: x[{i}] at t = {}: {} vs {}",
                a.t,
                a.x[i],
                b.x[i]
            );
            worst = worst.max((a.x[i] - b.x[i]).abs() / a.x[i].abs().max(1e-6));
        }
        let pmax = a.p.amax();
        for i in 0..NE {
            for j in 0..NE {
                let floor = match scale {
                    CovarianceScale::Entrywise => (a.p[(i, i)] * a.p[(j, j)]).sqrt(),
                    CovarianceScale::Normwise => pmax,
                };
                worst_p = worst_p.max((a.p[(i, j)] - b.p[(i, j)]).abs() / floor.max(1e-300));
                assert!(
                    close(a.p[(i, j)], b.p[(i, j)], floor, tol),
                    "{label}: P[{i},{j}] at t = {}: {} vs {}",
                    a.t,
                    a.p[(i, j)],
                    b.p[(i, j)]
                );
            }
        }
    }
    for (a, b) in reference.innovations.iter().zip(&run.innovations) {
        assert_eq!(a.accepted, b.accepted, "{label}");
        assert!(
            close(a.nis, b.nis, 1e-12, tol),
            "{label}: NIS {} vs {}",
            a.nis,
            b.nis
        );
        for i in 0..3 {
            let floor = a.covariance[(i, i)].sqrt();
            assert!(
                close(a.residual[i], b.residual[i], floor, tol),
                "{label}: ν"
            );
        }
    }
    println!("{label}: worst relative difference: state {worst:.2e}, covariance {worst_p:.2e}");
}

fn run_kalman<B: Backend>(scenario: &Scenario, case: &Rd08Case, backend: B) -> FilterRun {
    let x0 = scenario.initial_estimate(&case.truth[0]);
    let t0 = case.log.imu[0].t;
    let gps = scenario.gps_model();
    let t_end = case.log.imu.last().unwrap().t;
    match scenario.build_filter_at(x0, t0).unwrap() {
        InsFilter::Ekf(f) => {
            let mut f = f.with_backend(backend);
            run_filter(&mut f, &case.log.imu, Some(&case.log.gps), &gps, t_end).unwrap()
        }
        InsFilter::Eskf(f) => {
            let mut f = f.with_backend(backend);
            run_filter(&mut f, &case.log.imu, Some(&case.log.gps), &gps, t_end).unwrap()
        }
        InsFilter::Ukf(f) => {
            let mut f = f.with_backend(backend);
            run_filter(&mut f, &case.log.imu, Some(&case.log.gps), &gps, t_end).unwrap()
        }
    }
}

fn run_ukf<B: Backend>(scenario: &Scenario, case: &Rd08Case, backend: B) -> FilterRun {
    let ukf = Scenario {
        engine: EngineKind::Ukf,
        ..scenario.clone()
    };
    run_kalman(&ukf, case, backend)
}

fn kalman_agrees(engine: EngineKind) {
    let scenario = Scenario {
        engine,
        ..scenario()
    };
    let case = case(&scenario);
    let reference = run_kalman(&scenario, &case, NalgebraFixed);
    assert!(reference.innovations.len() > 100);
    let label = format!("{engine:?}");
    assert_same(
        &format!("{label} nalgebra-dynamic"),
        &reference,
        &run_kalman(&scenario, &case, NalgebraDynamic::default()),
        CovarianceScale::Entrywise,
        TOL,
    );
    assert_same(
        &format!("{label} faer"),
        &reference,
        &run_kalman(&scenario, &case, Faer::default()),
        CovarianceScale::Entrywise,
        TOL,
    );
}

#[test]
fn ekf_gives_the_same_answers_on_every_backend() {
    kalman_agrees(EngineKind::Ekf);
}

#[test]
fn eskf_gives_the_same_answers_on_every_backend() {
    kalman_agrees(EngineKind::Eskf);
}

#[test]
fn ukf_gives_the_same_answers_on_every_backend() {
    let scenario = scenario();
    let case = case(&scenario);
    let reference = run_ukf(&scenario, &case, NalgebraFixed);
    assert_same(
        "UKF nalgebra-dynamic",
        &reference,
        &run_ukf(&scenario, &case, NalgebraDynamic::default()),
        CovarianceScale::Normwise,
        UKF_TOL,
    );
    assert_same(
        "UKF faer",
        &reference,
        &run_ukf(&scenario, &case, Faer::default()),
        CovarianceScale::Normwise,
        UKF_TOL,
    );
}

/// A filter restored from a checkpoint rebuilds its backend scratch and carries on
/// exactly as before, on every backend.
#[test]
fn backend_scratch_is_not_serialised() {
    let scenario = scenario();
    let x0 = scenario.initial_estimate(&case(&scenario).truth[0]);
    let InsFilter::Ekf(f) = scenario.build_filter(x0).unwrap() else {
        unreachable!("the default engine is the EKF")
    };
    let mut f = f.with_backend(Faer::default());
    let u = nalgebra::SVector::<f64, 6>::new(0.0, 0.0, 0.0, 0.0, 0.0, -9.8);
    f.predict(&u, 0.01).unwrap();
    let json = serde_json::to_string(&f).unwrap();
    let mut g: fusekit::Ekf<Continuous<Ins>, InsSpace, NX, NE, 6, Faer> =
        serde_json::from_str(&json).unwrap();
    f.predict(&u, 0.01).unwrap();
    g.predict(&u, 0.01).unwrap();
    assert_eq!(f.estimate(), g.estimate());
    assert_eq!(f.covariance(), g.covariance());
}

/// Why the UKF updates in Joseph form: on the fixed backend alone, `P₀` scaled by
/// `1 + 4ε` changes the state after 0.8 s of flight by more than 1e-7 relative with the
/// standard form `P − K S Kᵀ` (measured 1.6e-5), and by over 100× less with the Joseph
/// form (measured 1.4e-8).
#[test]
fn ukf_joseph_form_does_not_amplify_round_off() {
    let scenario = scenario();
    let case = case(&scenario);
    let x0 = scenario.initial_estimate(&case.truth[0]);
    let j: SMatrix<f64, NE, NX> = chart_jacobian(&Euclidean, &InsSpace::default(), &x0);
    let p0 = j * scenario.p0_ambient() * j.transpose();
    let gps = scenario.gps_model();
    let t_end = case.log.imu[80].t;
    let run = |p0: SMatrix<f64, NE, NE>, update: CovarianceUpdate| {
        let config = UkfConfig {
            kalman: KalmanConfig {
                update,
                ..KalmanConfig::default()
            },
            ..UkfConfig::default()
        };
        let mut f = Ukf::new(
            Continuous::new(Ins),
            InsSpace::default(),
            x0,
            p0,
            scenario.process_noise(),
            case.log.imu[0].t,
        )
        .unwrap()
        .with_config(config)
        .unwrap();
        let run = run_filter(&mut f, &case.log.imu, Some(&case.log.gps), &gps, t_end).unwrap();
        run.estimates.last().unwrap().x
    };
    let change = |update| {
        let (a, b) = (
            run(p0, update),
            run(p0 * (1.0 + 4.0 * f64::EPSILON), update),
        );
        (0..NX)
            .map(|i| (a[i] - b[i]).abs() / a[i].abs().max(1e-6))
            .fold(0.0, f64::max)
    };
    let (standard, joseph) = (
        change(CovarianceUpdate::Standard),
        change(CovarianceUpdate::Joseph),
    );
    println!("UKF, P0 × (1 + 4ε): relative state change {standard:.2e} (standard), {joseph:.2e} (Joseph)");
    assert!(standard > 1e-7, "{standard}");
    assert!(joseph < standard / 100.0, "{joseph} vs {standard}");
}
