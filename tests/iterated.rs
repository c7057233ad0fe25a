//! The iterated measurement update ([`IteratedUpdate`]): on a linear model it is the EKF's
//! update, bit for bit, in one iteration; on a nonlinear one it reaches the maximum a
//! posteriori estimate of the update — the gradient of its cost vanishes there — where the
//! EKF's single step does not; on a manifold (the AHRS quaternion) it does so in the tangent
//! space of the error-state chart.

use fusekit::autodiff::jacobian;
use fusekit::scalar::lift;
use fusekit::{
    Continuous, Euclidean, Filter, FilterBuilder, IteratedUpdate, KalmanConfig, MeasurementModel,
    ProcessModel, ProcessNoise, Scalar, StateSpace,
};
use fusekit::{Dual, EngineKind, UkfConfig};
use fusekit_models::ahrs::{self, Magnetometer};
use nalgebra::{SMatrix, SVector, Vector2};

/// A body at rest in the plane: x = [pₓ, p_y], no input.
#[derive(Clone, Debug)]
struct AtRest;

impl ProcessModel<2, 1> for AtRest {
    fn derivative<S: Scalar>(
        &self,
        _x: &SVector<S, 2>,
        _u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        SVector::zeros()
    }
}

/// A linear measurement of both coordinates' sum and difference.
struct Linear;

impl MeasurementModel<2, 2> for Linear {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> {
        Vector2::new(x[0] + x[1], x[0] - x[1] * 3.0)
    }
    fn noise(&self) -> SMatrix<f64, 2, 2> {
        SMatrix::from_diagonal_element(0.25)
    }
}

/// The range to a beacon at the origin and the squared range to one at (10, 0): a
/// measurement that is far from linear over a prior of a few metres.
struct Ranges;

impl MeasurementModel<2, 2> for Ranges {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> {
        let r0 = (x[0] * x[0] + x[1] * x[1]).sqrt();
        let dx = x[0] - 10.0;
        let r1 = dx * dx + x[1] * x[1];
        Vector2::new(r0, r1)
    }
    fn noise(&self) -> SMatrix<f64, 2, 2> {
        SMatrix::from_diagonal(&Vector2::new(0.01, 0.04))
    }
}

fn builder(p0: f64) -> FilterBuilder<Continuous<AtRest>, Euclidean, 2, 2, 1> {
    FilterBuilder::new(Continuous::new(AtRest), Euclidean)
        .initial(Vector2::new(3.0, 4.0), SMatrix::from_diagonal_element(p0))
        .noise(ProcessNoise::additive(SMatrix::from_diagonal_element(0.01)))
}

fn iterated() -> KalmanConfig {
    KalmanConfig::default().with_iterated(Some(IteratedUpdate::default().with_tolerance(1e-10)))
}

/// The update's cost `J(δ) = ‖z ⊟ h(x̂ ⊞ δ)‖²_R⁻¹ + δᵀP⁻¹δ` and its gradient in δ, in the
/// tangent space of `space` at the prior `prior` (covariance `p`).
fn cost_and_gradient<Sp, H, const N: usize, const D: usize, const M: usize>(
    space: &Sp,
    model: &H,
    z: &SVector<f64, M>,
    prior: &SVector<f64, N>,
    p: &SMatrix<f64, D, D>,
    delta: &SVector<f64, D>,
) -> (f64, SVector<f64, D>)
where
    Sp: StateSpace<N, D>,
    H: MeasurementModel<N, M>,
{
    let base = lift::<Dual<D>, N>(prior);
    let (zhat, h) = jacobian(delta, |d| model.measure(&space.plus(&base, d)));
    let nu = model.residual(z, &zhat);
    let r_inv = model.noise().try_inverse().unwrap();
    let p_inv = p.try_inverse().unwrap();
    let cost = (nu.transpose() * r_inv * nu)[0] + (delta.transpose() * p_inv * delta)[0];
    let gradient = (p_inv * delta - h.transpose() * r_inv * nu) * 2.0;
    (cost, gradient)
}

#[test]
fn on_a_linear_model_the_iterated_update_is_the_ekf_update_in_one_iteration() {
    for (kind, iterated_kind) in [
        (EngineKind::Ekf, EngineKind::Iekf),
        (EngineKind::Eskf, EngineKind::Ieskf),
    ] {
        let mut plain = builder(4.0).build(kind).unwrap();
        let mut iter = builder(4.0)
            .config(iterated())
            .build(iterated_kind)
            .unwrap();
        for k in 0..50 {
            let z = Vector2::new(7.0 + 0.1 * (k as f64).sin(), -9.0 + 0.2 * (k as f64).cos());
            for f in [&mut plain, &mut iter] {
                f.predict(&SVector::zeros(), 0.1).unwrap();
            }
            let a = plain.update(&Linear, &z).unwrap();
            let b = iter.update(&Linear, &z).unwrap();
            assert_eq!((a.iterations, b.iterations), (1, 1), "{kind} step {k}");
            // The same bits: the first Gauss–Newton step is the EKF's, and the second, zero
            // to round-off, is not taken.
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(plain.estimate().as_slice()),
                bits(iter.estimate().as_slice())
            );
            assert_eq!(
                bits(plain.covariance().as_slice()),
                bits(iter.covariance().as_slice())
            );
        }
    }
}

#[test]
fn on_a_nonlinear_model_the_iterated_update_reaches_the_maximum_a_posteriori_estimate() {
    let z = Vector2::new(2.0, 70.0);
    let p0 = 9.0;
    let prior = Vector2::new(3.0, 4.0);
    let p = SMatrix::<f64, 2, 2>::from_diagonal_element(p0);
    let mut ekf = builder(p0).ekf().unwrap();
    let mut iekf = builder(p0).config(iterated()).iekf().unwrap();
    let a = ekf.update(&Ranges, &z).unwrap();
    let b = iekf.update(&Ranges, &z).unwrap();
    // The gate sees the same innovation: the prior's.
    assert_eq!(a.nis.to_bits(), b.nis.to_bits());
    let at =
        |x: SVector<f64, 2>| cost_and_gradient(&Euclidean, &Ranges, &z, &prior, &p, &(x - prior));
    let (cost_ekf, grad_ekf) = at(ekf.estimate());
    let (cost_iekf, grad_iekf) = at(iekf.estimate());
    assert!(
        b.iterations > 1 && b.iterations < 10,
        "{} iterations",
        b.iterations
    );
    // Stationary to the tolerance: a step of 1e-10 σ leaves a gradient of that order times
    // the cost's curvature (‖HᵀR⁻¹H‖ ≈ 10³ here), far below the EKF's.
    assert!(grad_iekf.norm() < 1e-6, "IEKF gradient {grad_iekf}");
    assert!(grad_ekf.norm() > 1.0, "EKF gradient {grad_ekf}");
    assert!(cost_iekf < cost_ekf, "cost {cost_iekf} vs EKF {cost_ekf}");
    // The cost's minimum is a minimum: every nearby point costs more.
    for d in [
        Vector2::new(1e-3, 0.0),
        Vector2::new(0.0, 1e-3),
        Vector2::new(-7e-4, 7e-4),
    ] {
        assert!(at(iekf.estimate() + d).0 > cost_iekf);
    }
}

#[test]
fn the_step_halving_never_raises_the_cost() {
    // A prior 3 σ from what the ranges say: the EKF's full step overshoots (it costs more
    // than the prior), so the iterated update must halve it.
    let z = Vector2::new(2.0, 70.0);
    let p0 = 9.0;
    let prior = Vector2::new(3.0, 4.0);
    let p = SMatrix::<f64, 2, 2>::from_diagonal_element(p0);
    let cost_at =
        |x: SVector<f64, 2>| cost_and_gradient(&Euclidean, &Ranges, &z, &prior, &p, &(x - prior)).0;
    let mut ekf = builder(p0).ekf().unwrap();
    ekf.update(&Ranges, &z).unwrap();
    let (at_prior, ekf_cost) = (cost_at(prior), cost_at(ekf.estimate()));
    assert!(ekf_cost > at_prior, "EKF {ekf_cost} vs prior {at_prior}");
    let costs: Vec<f64> = (1..=8)
        .map(|n| {
            let config = KalmanConfig::default().with_iterated(Some(
                IteratedUpdate::default()
                    .with_max_iterations(n)
                    .with_tolerance(0.0),
            ));
            let mut f = builder(p0).config(config).iekf().unwrap();
            f.update(&Ranges, &z).unwrap();
            cost_at(f.estimate())
        })
        .collect();
    // One iteration is the EKF's update; from two on, every step is a halved one.
    assert_eq!(costs[0].to_bits(), ekf_cost.to_bits());
    assert!(costs[1] < at_prior, "{costs:?} vs {at_prior}");
    // Non-increasing up to round-off: at convergence two evaluations of the same cost (the
    // engine's, through Cholesky solves, and this one, through inverses) differ in the last
    // bits, a few tens of ε relative for a sum of four terms.
    for w in costs[1..].windows(2) {
        assert!(w[1] <= w[0] * (1.0 + 1e-14), "the cost rose: {costs:?}");
    }
    assert!(costs[7] < 0.5 * costs[1], "{costs:?}");
}

/// A state known exactly (a zero variance) and no process noise: the iterated update needs
/// no inverse of `P` and updates as the EKF does where the model is linear.
#[test]
fn a_singular_prior_covariance_iterates_as_the_ekf_updates() {
    let b = FilterBuilder::new(Continuous::new(AtRest), Euclidean)
        .initial(
            Vector2::new(3.0, 4.0),
            SMatrix::from_diagonal(&Vector2::new(4.0, 0.0)),
        )
        .noise(ProcessNoise::additive(SMatrix::zeros()))
        .config(iterated());
    let (mut ekf, mut iekf) = (b.ekf().unwrap(), b.iekf().unwrap());
    let z = Vector2::new(7.5, -9.0);
    let (a, c) = (
        ekf.update(&Linear, &z).unwrap(),
        iekf.update(&Linear, &z).unwrap(),
    );
    assert_eq!(c.iterations, 1);
    assert_eq!(a.nis.to_bits(), c.nis.to_bits());
    assert_eq!(ekf.estimate(), iekf.estimate());
    assert_eq!(iekf.estimate()[1], 4.0, "the known coordinate is not moved");
    // And on the ranges, nonlinear in the free coordinate, it converges.
    let record = iekf.update(&Ranges, &Vector2::new(5.2, 45.0)).unwrap();
    assert!(record.iterations >= 1);
    assert!(iekf.estimate().iter().all(|v| v.is_finite()));
}

#[test]
fn on_the_quaternion_the_iterated_error_state_update_is_stationary_in_the_tangent_space() {
    let sensors = ahrs::Sensors::default();
    let field = sensors.magnetometer.field;
    let mag = Magnetometer {
        field,
        sigma: 0.002,
    };
    // The truth turned 40° from the prior about an axis off the field: far from linear.
    let prior = SVector::<f64, 7>::from_column_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let space = ahrs::AhrsSpace::default();
    let turn = SVector::<f64, 6>::from_column_slice(&[0.4, -0.5, 0.3, 0.0, 0.0, 0.0]);
    let truth = space.plus(&prior, &(turn * (40f64.to_radians() / turn.norm())));
    let z = mag.measure(&truth);
    let p = ahrs::initial_covariance(1.0, 0.01);
    let builder = ahrs::builder(&sensors, prior, p).config(iterated());
    let (mut eskf, mut ieskf) = (builder.eskf().unwrap(), builder.ieskf().unwrap());
    eskf.update(&mag, &z).unwrap();
    let record = ieskf.update(&mag, &z).unwrap();
    let at = |x: &SVector<f64, 7>| {
        cost_and_gradient(&space, &mag, &z, &prior, &p, &space.minus(x, &prior))
    };
    let (cost_plain, grad_plain) = at(&eskf.estimate());
    let (cost_iter, grad_iter) = at(&ieskf.estimate());
    assert!(record.iterations > 1, "{} iterations", record.iterations);
    assert!(
        grad_iter.norm() < 1e-6 * grad_plain.norm(),
        "{grad_iter} vs {grad_plain}"
    );
    assert!(cost_iter < cost_plain, "{cost_iter} vs {cost_plain}");
}

#[test]
fn invalid_iteration_settings_and_an_iterated_ukf_are_refused() {
    for bad in [
        IteratedUpdate::default().with_max_iterations(0),
        IteratedUpdate::default().with_tolerance(-1.0),
        IteratedUpdate::default().with_tolerance(f64::NAN),
    ] {
        let config = KalmanConfig::default().with_iterated(Some(bad));
        let e = builder(1.0).config(config).iekf().unwrap_err();
        assert!(e.to_string().contains("iterated update"), "{e}");
    }
    // The UKF has no iterated update: asked for one directly, it refuses; the builder's
    // `ukf()` does not iterate whatever the policy says.
    let ukf = builder(1.0).config(iterated()).ukf().unwrap();
    let e = ukf
        .with_config(UkfConfig::default().with_kalman(iterated()))
        .unwrap_err();
    assert!(e.to_string().contains("no iterated update"), "{e}");
    // In a config file, with its keys checked.
    let config: KalmanConfig = toml::from_str("iterated = { max_iterations = 4 }").unwrap();
    assert_eq!(
        config.iterated,
        Some(IteratedUpdate::default().with_max_iterations(4))
    );
    let e = toml::from_str::<KalmanConfig>("iterated = { max_iteration = 4 }").unwrap_err();
    assert!(e.to_string().contains("max_iteration"), "{e}");
}

/// RD-08's GPS measures latitude, longitude and height, three of the INS's states: the
/// iterated engines fly the EKFs' flight to the bit, one iteration per fix.
#[test]
fn on_rd08_gps_the_iterated_engines_are_the_ekfs() {
    use fusekit::run::Recording;
    use fusekit_models::rd08::{run_flight, Scenario};
    let base = Scenario::default().with_duration_s(5.0);
    let case = crate::common::rd08::case(base.duration_s);
    let gps = base.gps_model();
    let t_end = case.log.imu.last().unwrap().t;
    let fly = |engine| {
        let scenario = base.clone().with_engine(engine);
        let x0 = scenario.initial_estimate(&case.truth[0]);
        let mut f = scenario.build_filter_at(x0, case.log.imu[0].t).unwrap();
        assert_eq!(f.kind(), engine);
        let gps_fixes = &case.log.gps;
        run_flight(
            &mut f,
            &case.log.imu,
            gps_fixes,
            &gps,
            t_end,
            Recording::Every(1),
            &mut (),
        )
        .unwrap()
    };
    for (plain, iterated) in [
        (EngineKind::Ekf, EngineKind::Iekf),
        (EngineKind::Eskf, EngineKind::Ieskf),
    ] {
        let (a, b) = (fly(plain), fly(iterated));
        assert!(b.innovations.len() > 40);
        assert!(b.innovations.iter().all(|i| i.iterations == 1));
        let bits = |r: &fusekit_models::rd08::FilterRun| {
            r.estimates
                .iter()
                .flat_map(|e| e.x.iter().chain(e.p.iter()))
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert!(bits(&a) == bits(&b), "{iterated} differs from {plain}");
    }
}
