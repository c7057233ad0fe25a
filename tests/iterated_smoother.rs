//! The iterated (Gauss–Newton) smoother: the RTS smoother on a linear model after one step,
//! a dense Gauss–Newton's minimum on a short nonlinear window, a cost that decreases at
//! every iterate on the AHRS's quaternion, and its settings checked.

use fusekit::autodiff::jacobian;
use fusekit::run::{iterated_smooth, run, IteratedSmoothing, RunConfig, Stop, Stream};
use fusekit::{
    Discrete, DiscreteProcessModel, Euclidean, Filter, FilterBuilder, MeasurementModel,
    ProcessNoise, Scalar, Smoother,
};
use nalgebra::{DMatrix, DVector, Matrix2, SMatrix, SVector, Vector1, Vector2};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::common::linear::{CvPlane, PlanePosition};

/// Standard normal draws from a seeded stream.
fn normals(seed: u64) -> impl FnMut() -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move || StandardNormal.sample(&mut rng)
}

/// The iteration converged (with its costs and steps in the message if not).
fn assert_converged<const N: usize, const D: usize>(out: &fusekit::run::IteratedSmoothed<N, D>) {
    assert_eq!(
        out.stop,
        Stop::Converged,
        "costs {:?}, steps {:?}",
        out.costs,
        out.steps
    );
}

/// On a linear-Gaussian model the first Gauss–Newton step from dead reckoning is the exact
/// MAP trajectory: the iteration stops at the second step (below the tolerance), and the
/// result is the Kalman RTS smoother's — the same linear algebra in other coordinates, so
/// equal to round-off. The process noise (an acceleration input) reaches two of the four
/// states: no inverse of `Q` is needed.
#[test]
fn a_linear_model_is_the_rts_smoother_after_one_step() {
    let mut normal = normals(7);
    let dt = 0.1;
    let steps = 120;
    let times: Vec<f64> = (0..=steps).map(|k| k as f64 * dt).collect();
    let accel: Vec<SVector<f64, 2>> = (0..=steps)
        .map(|k| Vector2::new((k as f64 * 0.05).sin(), 0.3))
        .collect();
    let inputs = fusekit::run::InputStream::zero_order_hold(&times, &accel).unwrap();
    let r = Matrix2::new(0.04, 0.01, 0.01, 0.09);
    let stamps: Vec<f64> = (1..=40).map(|k| k as f64 * 0.3).collect();
    let z: Vec<SVector<f64, 2>> = stamps
        .iter()
        .map(|t| Vector2::new(t * 1.5 + normal() * 0.2, -t + normal() * 0.3))
        .collect();
    let model = || PlanePosition { r };
    let builder = FilterBuilder::new(Discrete(CvPlane), Euclidean)
        .initial(
            SVector::<f64, 4>::new(0.5, -0.5, 1.0, -0.8),
            SMatrix::<f64, 4, 4>::from_diagonal(&SVector::<f64, 4>::new(4.0, 4.0, 1.0, 1.0)),
        )
        .noise(ProcessNoise::from_inputs(Matrix2::identity() * 0.04))
        .smoothing(true);

    let mut ekf = builder.ekf().unwrap();
    let mut stream = Stream::new("position", model(), stamps.clone(), z.clone()).unwrap();
    run(
        &mut ekf,
        &inputs,
        &mut [&mut stream],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap();
    let rts = ekf.smooth().unwrap();

    let mut pass = builder.nominal_pass().unwrap();
    let mut stream = Stream::new("position", model(), stamps, z).unwrap();
    let settings = IteratedSmoothing::default().with_tolerance(1e-9);
    let out = iterated_smooth(
        &mut pass,
        &inputs,
        &mut [&mut stream],
        &RunConfig::default(),
        &settings,
    )
    .unwrap();
    assert_converged(&out);
    assert_eq!(out.costs.len(), 2, "one step: {:?}", out.costs);
    assert!(out.costs[1] < out.costs[0]);
    assert_eq!(out.estimates.len(), rts.len());
    let mut worst = (0.0f64, 0.0f64);
    for (a, b) in out.estimates.iter().zip(&rts) {
        assert_eq!(a.t, b.t);
        worst.0 = worst
            .0
            .max((a.x - b.x).amax() / b.p.diagonal().amax().sqrt());
        worst.1 = worst.1.max((a.p - b.p).amax() / b.p.amax());
    }
    // Round-off through 120 steps of a filter in other coordinates: a few ulps of the
    // condition of `P_p` (≈ 1e4 here) per step.
    assert!(worst.0 < 1e-9 && worst.1 < 1e-9, "worst {worst:?}");
}

/// A pendulum with a torque input, x = [θ, ω], integrated by symplectic Euler (the step is
/// the model, so the engines' Jacobians are exact).
#[derive(Clone, Copy)]
struct Pendulum;

impl DiscreteProcessModel<2, 1> for Pendulum {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
        dt: f64,
    ) -> SVector<S, 2> {
        let w = x[1] + (u[0] - x[0].sin() * 9.81) * dt;
        Vector2::new(x[0] + w * dt, w)
    }
}

/// A nonlinear scalar of the pendulum: the bob's height plus a term in ω².
struct Height;

impl MeasurementModel<2, 1> for Height {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        Vector1::new(-x[0].cos() + x[1] * x[1] * 0.05)
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(SIGMA_Z * SIGMA_Z)
    }
}

const SIGMA_Z: f64 = 0.02;
const SIGMA_W: f64 = 0.5;
const STEPS: usize = 30;
const EVERY: usize = 3;
const DT: f64 = 0.05;
/// Unknowns of the dense problem: x₀ and one torque noise per step.
const UNKNOWNS: usize = 2 + STEPS;
/// Whitened residuals: the prior, the noise, the measurements.
const RESIDUALS: usize = 2 + STEPS + STEPS / EVERY;

/// The whitened residuals of the whole window at `v = [x₀, w₁..]` — the batch problem
/// written directly: the trajectory simulated from the unknowns.
fn residuals<S: Scalar>(
    v: &SVector<S, UNKNOWNS>,
    prior: (&SVector<f64, 2>, f64),
    u: &[f64],
    z: &[f64],
) -> SVector<S, RESIDUALS> {
    let mut out = SVector::<S, RESIDUALS>::zeros();
    let mut x = Vector2::new(v[0], v[1]);
    out[0] = (x[0] - S::from_f64(prior.0[0])) / S::from_f64(prior.1);
    out[1] = (x[1] - S::from_f64(prior.0[1])) / S::from_f64(prior.1);
    for j in 0..STEPS {
        let w = v[2 + j];
        out[2 + j] = w / S::from_f64(SIGMA_W);
        x = Pendulum.step(&x, &Vector1::new(w + S::from_f64(u[j])), 0.0, DT);
        if (j + 1) % EVERY == 0 {
            let i = (j + 1) / EVERY - 1;
            out[2 + STEPS + i] = (S::from_f64(z[i]) - Height.measure(&x)[0]) / S::from_f64(SIGMA_Z);
        }
    }
    out
}

/// Dense Gauss–Newton with step halving, to the round-off floor.
fn dense_gauss_newton(
    start: SVector<f64, UNKNOWNS>,
    cost: impl Fn(&SVector<f64, UNKNOWNS>) -> f64,
    linearise: impl Fn(
        &SVector<f64, UNKNOWNS>,
    ) -> (SVector<f64, RESIDUALS>, SMatrix<f64, RESIDUALS, UNKNOWNS>),
) -> SVector<f64, UNKNOWNS> {
    let mut v = start;
    for _ in 0..200 {
        let (r, j) = linearise(&v);
        let jd = DMatrix::from_column_slice(RESIDUALS, UNKNOWNS, j.as_slice());
        let rd = DVector::from_column_slice(r.as_slice());
        let step = (jd.transpose() * &jd)
            .cholesky()
            .unwrap()
            .solve(&(-(jd.transpose() * rd)));
        let step = SVector::<f64, UNKNOWNS>::from_column_slice(step.as_slice());
        let mut alpha = 1.0;
        while cost(&(v + step * alpha)) > cost(&v) && alpha > 1e-6 {
            alpha *= 0.5;
        }
        v += step * alpha;
        if step.amax() < 1e-13 {
            break;
        }
    }
    v
}

/// The window's torques, its measurements and the prior (mean, σ).
fn window() -> (Vec<f64>, Vec<f64>, (SVector<f64, 2>, f64)) {
    let mut normal = normals(11);
    let u: Vec<f64> = (0..STEPS).map(|k| (k as f64 * 0.4).cos() * 2.0).collect();
    let mut truth = Vector2::new(1.2, -0.5);
    let mut z = Vec::new();
    for (j, &uj) in u.iter().enumerate() {
        let w = normal() * SIGMA_W;
        truth = Pendulum.step(&truth, &Vector1::new(uj + w), 0.0, DT);
        if (j + 1) % EVERY == 0 {
            z.push(Height.measure(&truth)[0] + normal() * SIGMA_Z);
        }
    }
    (u, z, (Vector2::new(0.4, 0.0), 0.7))
}

type PendulumPass = fusekit::engine::NominalPass<Discrete<Pendulum>, Euclidean, 2, 2, 1>;

/// What the iterated smoother takes for the window: inputs, the measurement stream, the
/// pass from the prior.
fn smoother_inputs(
    u: &[f64],
    z: &[f64],
    prior: (SVector<f64, 2>, f64),
) -> (
    fusekit::run::InputStream<1>,
    Stream<Height, 1>,
    PendulumPass,
) {
    let times: Vec<f64> = (0..=STEPS).map(|k| k as f64 * DT).collect();
    let mut held: Vec<SVector<f64, 1>> = u.iter().map(|&v| Vector1::new(v)).collect();
    held.push(Vector1::new(0.0));
    let inputs = fusekit::run::InputStream::zero_order_hold(&times, &held).unwrap();
    let stamps: Vec<f64> = (1..=STEPS / EVERY)
        .map(|i| (i * EVERY) as f64 * DT)
        .collect();
    let values = z.iter().map(|&v| Vector1::new(v)).collect();
    let stream = Stream::new("height", Height, stamps, values).unwrap();
    let pass = FilterBuilder::new(Discrete(Pendulum), Euclidean)
        .initial(
            prior.0,
            SMatrix::<f64, 2, 2>::identity() * (prior.1 * prior.1),
        )
        .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(
            SIGMA_W * SIGMA_W,
        )))
        .nominal_pass()
        .unwrap();
    (inputs, stream, pass)
}

/// The iteration's other stops on the same window: at the iteration limit it returns its
/// last iterate, having taken exactly that many steps; below the round-off floor (a
/// tolerance of 1e-14 σ, where no halving of the step can lower the cost in its last
/// bits) it stops for want of descent at the converged cost.
#[test]
fn the_iteration_stops_at_its_limit_and_at_the_round_off_floor() {
    let (u, z, prior) = window();
    let config = RunConfig::default().with_time_tolerance(1e-9);
    let smooth = |settings: IteratedSmoothing| {
        let (inputs, mut stream, mut pass) = smoother_inputs(&u, &z, prior);
        iterated_smooth(&mut pass, &inputs, &mut [&mut stream], &config, &settings).unwrap()
    };
    let limited = smooth(IteratedSmoothing::default().with_max_iterations(2));
    assert_eq!(limited.stop, Stop::MaxIterations);
    assert_eq!(limited.costs.len(), 3, "{:?}", limited.costs);
    assert_eq!(limited.estimates.len(), STEPS + 1);
    let converged = smooth(IteratedSmoothing::default().with_tolerance(1e-8));
    let floor = smooth(IteratedSmoothing::default().with_tolerance(1e-14));
    assert_eq!(floor.stop, Stop::NoDescent, "steps {:?}", floor.steps);
    assert!(floor.costs.windows(2).all(|c| c[1] < c[0]));
    let (a, b) = (
        *floor.costs.last().unwrap(),
        *converged.costs.last().unwrap(),
    );
    assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
    assert!(limited.costs[2] > b, "two steps are not yet at the minimum");
}

/// On a 30-step nonlinear window (a pendulum 0.8 rad from its prior mean, measured by a
/// nonlinear scalar), the iterated smoother reaches the minimum a dense Gauss–Newton over
/// all 32 unknowns finds: the same cost and the same trajectory, to round-off. Its costs
/// decrease at every iterate.
#[test]
fn a_short_window_reaches_the_dense_gauss_newton_minimum() {
    let (u, z, prior) = window();

    let cost =
        |v: &SVector<f64, UNKNOWNS>| residuals(v, (&prior.0, prior.1), &u, &z).norm_squared();
    let linearise =
        |v: &SVector<f64, UNKNOWNS>| jacobian(v, |d| residuals(d, (&prior.0, prior.1), &u, &z));
    let mut start = SVector::<f64, UNKNOWNS>::zeros();
    start[0] = prior.0[0];
    start[1] = prior.0[1];
    let dense = dense_gauss_newton(start, cost, linearise);

    let (inputs, mut stream, mut pass) = smoother_inputs(&u, &z, prior);
    let settings = IteratedSmoothing::default().with_tolerance(1e-8);
    let out = iterated_smooth(
        &mut pass,
        &inputs,
        &mut [&mut stream],
        &RunConfig::default().with_time_tolerance(1e-9),
        &settings,
    )
    .unwrap();
    assert_converged(&out);
    assert!(
        out.costs.len() > 3,
        "a nonlinear problem takes several steps: {:?}",
        out.costs
    );
    assert!(out.costs.windows(2).all(|c| c[1] < c[0]), "{:?}", out.costs);

    let dense_cost = cost(&dense);
    let cost_found = *out.costs.last().unwrap();
    assert!(
        (cost_found - dense_cost).abs() < 1e-9 * dense_cost,
        "iterated {cost_found} vs dense {dense_cost}"
    );
    // The dense minimum's trajectory, simulated, against the smoother's estimates.
    let mut x = Vector2::new(dense[0], dense[1]);
    let mut worst = (out.estimates[0].x - x).amax();
    for j in 0..STEPS {
        x = Pendulum.step(&x, &Vector1::new(u[j] + dense[2 + j]), 0.0, DT);
        worst = worst.max((out.estimates[j + 1].x - x).amax());
    }
    assert!(worst < 1e-7, "largest state difference {worst}");
    // And not the RTS smoother's answer: the window is nonlinear enough to matter.
    let mut ekf = FilterBuilder::new(Discrete(Pendulum), Euclidean)
        .initial(
            prior.0,
            SMatrix::<f64, 2, 2>::identity() * (prior.1 * prior.1),
        )
        .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(
            SIGMA_W * SIGMA_W,
        )))
        .smoothing(true)
        .ekf()
        .unwrap();
    let mut stream = Stream::new(
        "height",
        Height,
        stream.times().to_vec(),
        stream.values().to_vec(),
    )
    .unwrap();
    run(
        &mut ekf,
        &inputs,
        &mut [&mut stream],
        &RunConfig::default().with_time_tolerance(1e-9),
        &mut (),
    )
    .unwrap();
    let rts = ekf.smooth().unwrap();
    let rts_gap = rts
        .iter()
        .zip(&out.estimates)
        .map(|(a, b)| (a.x - b.x).amax())
        .fold(0.0, f64::max);
    assert!(rts_gap > 1e3 * worst, "RTS {rts_gap} vs iterated {worst}");
}

/// On the AHRS (quaternion attitude, gyro bias walking by an additive density) from 40°
/// off, the cost decreases at every iterate to convergence, and the smoothed attitude is
/// closer to the truth than the error-state RTS smoother's.
#[test]
fn the_ahrs_cost_decreases_to_convergence_on_the_quaternion() {
    use fusekit_models::ahrs::{attitude_error_deg, Ahrs};
    let config = Ahrs {
        attitude_sigma: 40f64.to_radians(),
        duration_s: 20.0,
        ..Ahrs::default()
    };
    let mut case = config.case(3).unwrap();
    let truth = case.truth.clone();

    let mut eskf = case.builder().smoothing(true).eskf().unwrap();
    let grid = case
        .fly(&mut eskf, &RunConfig::default())
        .unwrap()
        .estimates;
    let rts = fusekit::run::smooth(&eskf, &grid, 1e-9).unwrap();

    let mut pass = case.builder().nominal_pass().unwrap();
    let out = iterated_smooth(
        &mut pass,
        &case.inputs,
        &mut [&mut case.accelerometer, &mut case.magnetometer],
        &RunConfig::default(),
        &IteratedSmoothing::default().with_tolerance(1e-6),
    )
    .unwrap();
    assert_converged(&out);
    assert!(out.costs.windows(2).all(|c| c[1] < c[0]), "{:?}", out.costs);
    let iterated = fusekit::run::on_grid(&out.estimates, &grid, 1e-9).unwrap();
    let rms = |est: &[fusekit::run::Estimate<7, 6>]| {
        let sum: f64 = est
            .iter()
            .zip(&truth)
            .map(|(e, x)| attitude_error_deg(x, &e.x).powi(2))
            .sum();
        (sum / est.len() as f64).sqrt()
    };
    let (iterated, rts) = (rms(&iterated), rms(&rts));
    assert!(
        iterated < rts,
        "attitude RMS: iterated {iterated}°, RTS {rts}°"
    );
}

/// RD-08 from the paper's cold start (the default case): the iterated smoother converges
/// from dead reckoning, its cost falling at every iterate, and it is consistent where the
/// filter and the RTS smoother are not. A consistent estimator's NEES lies inside the
/// per-step 95 % χ²(15) band at 95 % of the steps in expectation; one run's errors are
/// correlated over the flight, so its fraction is not binomial — 90 % separates the
/// iterated smoother (measured 100 %) from the RTS (0 %) and the filter (15 %) with room.
#[test]
fn rd08_the_iterated_smoother_converges_and_is_consistent() {
    use fusekit::EngineKind;
    use fusekit_models::rd08::{Scenario, ITERATED_LABEL};
    let scenario = Scenario::default()
        .with_smoother(true)
        .with_iterated_smoother(Some(IteratedSmoothing::default()));
    let case = crate::common::rd08::default_case();
    let runs = scenario
        .compare(case, &[EngineKind::Eskf], &mut ())
        .unwrap();
    let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        ["ESKF + GPS", "ESKF + GPS + RTS", ITERATED_LABEL, "INS only"]
    );
    let (filter, rts, iterated) = (&runs[0], &runs[1], &runs[2]);
    let report = iterated
        .run
        .iterated
        .expect("the iterated smoother's report");
    assert_eq!(report.stop, Stop::Converged, "{report:?}");
    assert!(
        report.cost.1 < report.cost.0 && report.iterations >= 2,
        "{report:?}"
    );
    assert_eq!(iterated.run.estimates.len(), filter.run.estimates.len());
    let inside = |r: &fusekit_models::rd08::NamedRun| r.metrics.nees_in_bounds;
    assert!(
        inside(iterated) >= 0.9,
        "IEKS NEES in band {}",
        inside(iterated)
    );
    assert!(
        inside(rts) < 0.5 && inside(filter) < 0.5,
        "RTS {}, filter {}",
        inside(rts),
        inside(filter)
    );
}

/// No iteration, a tolerance that is not positive and finite: refused before any pass.
#[test]
fn invalid_settings_are_refused() {
    for settings in [
        IteratedSmoothing::default().with_max_iterations(0),
        IteratedSmoothing::default().with_tolerance(0.0),
        IteratedSmoothing::default().with_tolerance(f64::NAN),
    ] {
        assert!(settings.validate().is_err(), "{settings:?}");
    }
    let times = [0.0, 0.1];
    let held = [SVector::<f64, 1>::zeros(); 2];
    let inputs = fusekit::run::InputStream::zero_order_hold(&times, &held).unwrap();
    let mut pass = FilterBuilder::new(Discrete(Pendulum), Euclidean)
        .initial(Vector2::zeros(), SMatrix::<f64, 2, 2>::identity())
        .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(1.0)))
        .nominal_pass()
        .unwrap();
    let bad = IteratedSmoothing::default().with_max_iterations(0);
    let err =
        iterated_smooth(&mut pass, &inputs, &mut [], &RunConfig::default(), &bad).unwrap_err();
    assert!(err.to_string().contains("max_iterations"), "{err}");
    assert_eq!(pass.time(), 0.0, "no pass ran");
}
