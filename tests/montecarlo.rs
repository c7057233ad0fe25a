//! The Monte Carlo harness judging a filter it knows nothing about.
//!
//! The filter is fusekit's own [`Ekf`] on a linear-Gaussian model — a 1-D constant-velocity
//! target, x = [position, velocity], driven by white acceleration, observed in position —
//! so it *is* the Kalman filter and must be consistent: its ANEES (d = 2) and ANIS (d = 1)
//! lie inside their χ² bounds. The same filter told a process noise 10× too small is
//! overconfident, and the same reducers must say so. Pure synthetic: no reference models.

use fusekit::montecarlo::{Anees, AnisPerUpdate, MonteCarlo, PooledAnis, Rms, RunIndex};
use fusekit::stats::nees;
use fusekit::{
    Discrete, DiscreteProcessModel, Ekf, Euclidean, Filter, FilterError, ProcessNoise, Scalar,
};
use nalgebra::{Matrix2, SVector, Vector1, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::common::linear::LinePosition;

const DT: f64 = 1.0;
/// White-acceleration spectral density (m²/s³).
const Q: f64 = 0.5;
/// Position measurement variance (m²).
const R: f64 = 4.0;
const STEPS: usize = 60;
const RUNS: usize = 100;

/// x⁺ = F x: the exact discretisation of a constant-velocity target (no input: the truth
/// is driven by sampled white acceleration the filter does not see, unlike the shared
/// input-driven models).
struct ConstantVelocity;

impl DiscreteProcessModel<2, 0> for ConstantVelocity {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        _u: &SVector<S, 0>,
        _t: f64,
        dt: f64,
    ) -> SVector<S, 2> {
        Vector2::new(x[0] + x[1] * dt, x[1])
    }
}

/// z = position + v, v ~ N(0, R).
const POSITION: LinePosition = LinePosition { variance: R };

/// The discrete process noise of white acceleration with density `q` over `dt`.
fn q_matrix(q: f64, dt: f64) -> Matrix2<f64> {
    q * Matrix2::new(dt.powi(3) / 3.0, dt.powi(2) / 2.0, dt.powi(2) / 2.0, dt)
}

fn p0() -> Matrix2<f64> {
    Matrix2::new(25.0, 0.0, 0.0, 4.0)
}

/// What one run yields: the NEES after every update, the NIS of every update, and the
/// estimation errors.
#[derive(Debug, Clone, PartialEq)]
struct Trace {
    nees: Vec<f64>,
    nis: Vec<f64>,
    errors: Vec<[f64; 2]>,
    /// The filter's claimed position variance after every update.
    variance: Vec<f64>,
}

fn gaussian(rng: &mut ChaCha8Rng, covariance: &Matrix2<f64>) -> Vector2<f64> {
    let l = covariance.cholesky().expect("positive definite").l();
    l * Vector2::new(StandardNormal.sample(rng), StandardNormal.sample(rng))
}

/// One seeded run: simulate the truth with density [`Q`], filter with `q_filter`.
fn run(index: RunIndex, q_filter: f64) -> Result<Trace, FilterError> {
    let mut rng = ChaCha8Rng::seed_from_u64(index.seed);
    let x0_hat = Vector2::new(0.0, 1.0);
    let mut truth = x0_hat + gaussian(&mut rng, &p0());
    let mut ekf = Ekf::ekf(
        Discrete(ConstantVelocity),
        Euclidean,
        x0_hat,
        p0(),
        ProcessNoise::per_step(q_matrix(q_filter, DT)),
        0.0,
    )?;
    let q_true = q_matrix(Q, DT);
    let mut trace = Trace {
        nees: Vec::with_capacity(STEPS),
        nis: Vec::with_capacity(STEPS),
        errors: Vec::with_capacity(STEPS),
        variance: Vec::with_capacity(STEPS),
    };
    for _ in 0..STEPS {
        truth = Vector2::new(truth[0] + truth[1] * DT, truth[1]) + gaussian(&mut rng, &q_true);
        ekf.predict(&SVector::<f64, 0>::zeros(), DT)?;
        let noise: f64 = StandardNormal.sample(&mut rng);
        let z = Vector1::new(truth[0] + R.sqrt() * noise);
        let innovation = ekf.update(&POSITION, &z)?;
        let error = truth - ekf.estimate();
        trace.nis.push(innovation.nis);
        trace
            .nees
            .push(nees(&error, &ekf.covariance()).unwrap_or(f64::NAN));
        trace.errors.push([error[0], error[1]]);
        trace.variance.push(ekf.covariance()[(0, 0)]);
    }
    Ok(trace)
}

fn campaign(q_filter: f64, threads: usize) -> Vec<Trace> {
    MonteCarlo::new(RUNS)
        .with_seed(20_240_601)
        .with_threads(threads)
        .run(|index| run(index, q_filter))
        .into_outputs()
        .expect("every run succeeds")
}

fn series(traces: &[Trace], pick: impl Fn(&Trace) -> &Vec<f64>) -> Vec<Vec<f64>> {
    traces.iter().map(|t| pick(t).clone()).collect()
}

#[test]
fn the_kalman_filter_is_consistent_and_an_overconfident_one_is_not() {
    let good = campaign(Q, 2);
    let anees = Anees::new(&series(&good, |t| &t.nees), 2, 0.95).unwrap();
    let anis = AnisPerUpdate::new(&series(&good, |t| &t.nis), 1, 0.95).unwrap();
    let pooled = PooledAnis::new(&series(&good, |t| &t.nis), 1, 0.95).unwrap();
    let (lo, hi) = anees.nominal_bounds;
    // Measured (seed 20240601): time-averaged ANEES 1.971 in [1.627, 2.411] with 95 % of
    // the steps inside; ANIS per update 1.002 with 98 % inside; pooled ANIS 1.0016 in
    // [0.9645, 1.0361] (6000 updates). With Q/10: ANEES 9.39, 2 % inside, pooled ANIS 1.93.
    assert_eq!((anees.non_finite, anees.steps_used), (0, STEPS));
    assert!(
        lo < anees.time_average && anees.time_average < hi,
        "{anees:?}"
    );
    assert!(anees.fraction_inside >= 0.9, "{}", anees.fraction_inside);
    assert!(anis.fraction_inside >= 0.9, "{}", anis.fraction_inside);
    assert!(pooled.inside, "{pooled:?}");
    assert_eq!(pooled.count, RUNS * STEPS);

    // Q 10× too small: the covariance shrinks below the real error.
    let bad = campaign(Q / 10.0, 2);
    let anees_bad = Anees::new(&series(&bad, |t| &t.nees), 2, 0.95).unwrap();
    let pooled_bad = PooledAnis::new(&series(&bad, |t| &t.nis), 1, 0.95).unwrap();
    assert!(anees_bad.time_average > hi, "{anees_bad:?}");
    assert!(
        anees_bad.fraction_inside < 0.2,
        "{}",
        anees_bad.fraction_inside
    );
    assert!(!pooled_bad.inside && pooled_bad.mean > pooled_bad.bounds.1);

    // And its errors are larger, as the RMS across runs and time shows.
    let errors = |traces: &[Trace]| traces.iter().map(|t| t.errors.clone()).collect::<Vec<_>>();
    let rms_good = Rms::new(&errors(&good)).unwrap();
    let rms_bad = Rms::new(&errors(&bad)).unwrap();
    assert_eq!(rms_good.per_step.len(), STEPS);
    assert!(rms_bad.overall[0] > rms_good.overall[0]);
    // The consistent filter's RMS position error is what its covariance claims (√ of the
    // mean P₀₀ over runs and steps); the overconfident one claims far less than it makes.
    let claimed = |traces: &[Trace]| {
        let all: Vec<f64> = traces.iter().flat_map(|t| t.variance.clone()).collect();
        (all.iter().sum::<f64>() / all.len() as f64).sqrt()
    };
    let (claimed_good, claimed_bad) = (claimed(&good), claimed(&bad));
    assert!(
        (rms_good.overall[0] / claimed_good - 1.0).abs() < 0.1,
        "{} vs {claimed_good}",
        rms_good.overall[0]
    );
    assert!(rms_bad.overall[0] > 1.5 * claimed_bad);

    eprintln!(
        "consistent: ANEES {:.3} in [{lo:.3}, {hi:.3}], {:.0} % inside; ANIS per update {:.3}, \
         {:.0} % inside; pooled ANIS {:.4} in [{:.4}, {:.4}]; RMS pos {:.3} m (claimed {:.3})",
        anees.time_average,
        100.0 * anees.fraction_inside,
        anis.time_average,
        100.0 * anis.fraction_inside,
        pooled.mean,
        pooled.bounds.0,
        pooled.bounds.1,
        rms_good.overall[0],
        claimed_good
    );
    eprintln!(
        "Q/10: ANEES {:.3}, {:.0} % inside; pooled ANIS {:.4}; RMS pos {:.3} m (claimed {:.3})",
        anees_bad.time_average,
        100.0 * anees_bad.fraction_inside,
        pooled_bad.mean,
        rms_bad.overall[0],
        claimed_bad
    );
}

#[test]
fn a_filter_campaign_is_the_same_on_one_and_two_threads() {
    let one = campaign(Q, 1);
    let two = campaign(Q, 2);
    assert_eq!(one.len(), RUNS);
    assert_eq!(one, two); // bit for bit, in run order
}

#[test]
fn a_failing_run_is_kept_and_the_others_are_not_lost() {
    // Run 2 gets a non-finite initial state: the filter refuses it, the campaign goes on.
    let mc = MonteCarlo::new(5).with_seed(9).with_threads(2);
    let campaign = mc.run(|index| {
        if index.index == 2 {
            Ekf::ekf(
                Discrete(ConstantVelocity),
                Euclidean,
                Vector2::new(f64::NAN, 0.0),
                p0(),
                ProcessNoise::per_step(q_matrix(Q, DT)),
                0.0,
            )?;
        }
        run(index, Q)
    });
    assert_eq!(campaign.failed(), 1);
    let (which, error) = campaign.failures().next().unwrap();
    assert_eq!(which, RunIndex { index: 2, seed: 11 });
    assert!(matches!(error, FilterError::NonFinite { index: 0, .. }));
    assert_eq!(campaign.successes().count(), 4);
    // The runs that succeeded are the same as in a campaign without the failure.
    let clean = MonteCarlo::new(5).with_seed(9).run(|index| run(index, Q));
    assert_eq!(campaign.runs[4].result, clean.runs[4].result);
}
