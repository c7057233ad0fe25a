//! The AHRS reference model (`fusekit_models::ahrs`) on the framework's pipeline: the
//! conformance suite, the engines by name, a small Monte Carlo against χ² bounds, the
//! smoothers, and the additive EKF's smoother from a singular ambient `P₀`.

use fusekit::eval::{evaluate, Evaluation};
use fusekit::manifold::{quat_exp, StateSpace};
use fusekit::montecarlo::{Anees, MonteCarlo, PooledAnis, Rms};
use fusekit::run::{self, Recording, RunConfig};
use fusekit::stats::chi2_mean_bounds;
use fusekit::testing::{
    check_measurement_model, check_process_model, check_state_space, Tolerance,
};
use fusekit::{Continuous, EngineKind, Filter, FilterError, Kalman, MeasurementModel};
use fusekit_models::ahrs::{
    attitude_error_deg, blocks, Accelerometer, Ahrs, AhrsSpace, Attitude, Case, Magnetometer,
    Motion, Sensors, D, N,
};
use nalgebra::{SMatrix, SVector, Vector3};

fn state(rotation: [f64; 3], bias: [f64; 3], norm: f64) -> SVector<f64, N> {
    let q = quat_exp(&Vector3::from(rotation)) * norm;
    SVector::from_column_slice(&[q[0], q[1], q[2], q[3], bias[0], bias[1], bias[2]])
}

/// States the checks run at: near the identity, a large rotation, one near 180°, and a
/// quaternion off the unit sphere (the additive EKF's state between normalisations).
fn states() -> Vec<SVector<f64, N>> {
    vec![
        state([0.01, -0.02, 0.03], [0.0, 0.0, 0.0], 1.0),
        state([0.4, -1.1, 2.0], [0.01, -0.02, 0.005], 1.0),
        state([0.0, 3.1, 0.05], [-0.003, 0.0, 0.02], 1.0),
        state([-0.7, 0.2, 0.9], [0.002, 0.004, -0.001], 1.3),
    ]
}

fn case(duration_s: f64, seed: u64) -> Case {
    Ahrs {
        duration_s,
        ..Ahrs::default()
    }
    .case(seed)
    .expect("the default AHRS simulates")
}

#[test]
fn conformance_suite_passes_on_the_ahrs_models() {
    let u = [
        SVector::<f64, 3>::new(0.5, -0.3, 0.9),
        SVector::<f64, 3>::new(0.0, 0.0, 0.0),
    ];
    let samples: Vec<_> = states()
        .into_iter()
        .flat_map(|x| u.iter().map(move |u| (x, *u, 0.0)))
        .collect();
    check_process_model(&Attitude, &samples, Tolerance::default()).unwrap();
    let truth: Vec<_> = states()
        .into_iter()
        .map(|x| (x, SVector::<f64, 0>::zeros(), 3.7))
        .collect();
    check_process_model(&Motion::default(), &truth, Tolerance::default()).unwrap();

    let sensors = Sensors::default();
    check_measurement_model(&sensors.accelerometer, &states(), Tolerance::default()).unwrap();
    check_measurement_model(&sensors.magnetometer, &states(), Tolerance::default()).unwrap();

    let deltas = [
        SVector::<f64, D>::from_column_slice(&[0.1, -0.2, 0.05, 1e-3, 0.0, -2e-3]),
        SVector::<f64, D>::from_column_slice(&[-0.3, 0.0, 0.2, 0.0, 5e-3, 1e-3]),
    ];
    let unit: Vec<_> = states()
        .into_iter()
        .take(3)
        .flat_map(|x| deltas.iter().map(move |d| (x, *d)))
        .collect();
    check_state_space(
        &AhrsSpace::default(),
        &unit,
        Tolerance {
            abs: 1e-12,
            rel: 0.0,
        },
    )
    .unwrap();
}

#[test]
fn measurements_see_the_attitude_not_the_quaternion_norm() {
    let sensors = Sensors::default();
    let x = state([-0.7, 0.2, 0.9], [0.0; 3], 1.0);
    let scaled = state([-0.7, 0.2, 0.9], [0.0; 3], 1.3);
    let acc: &Accelerometer = &sensors.accelerometer;
    let mag: &Magnetometer = &sensors.magnetometer;
    assert!((acc.measure(&x) - acc.measure(&scaled)).amax() < 1e-14);
    assert!((mag.measure(&x) - mag.measure(&scaled)).amax() < 1e-14);
    // A rotation keeps the vectors' lengths: |f_b| = g, |m_b| = |m_n|.
    assert!((acc.measure(&x).norm() - acc.gravity).abs() < 1e-12);
    let field = Vector3::from(mag.field).norm();
    assert!((mag.measure(&x).norm() - field).abs() < 1e-14);
}

/// The engines are three linearisations of one model: on a case that starts 5° off and
/// converges to σ ≈ 0.02–0.05° in attitude, they differ only through the second-order terms
/// each neglects differently, which are largest in the first updates (relative size ~ the
/// start's error, 0.1 rad) and fade with the filter's memory of them. Measured after 5 s:
/// estimates within 0.02 σ of each other, variances within 0.3 %. Bounds: 0.1 σ and 2 %,
/// beyond which they would no longer be the same filter.
#[test]
fn engines_by_name_agree_on_one_case() {
    let mut case = case(5.0, 3);
    let builder = case.builder();
    let mut finals = Vec::new();
    for kind in EngineKind::GAUSSIAN {
        let mut filter = builder.build_named(kind.name()).unwrap();
        assert_eq!(filter.kind(), kind);
        let record = case.fly(&mut filter, &RunConfig::default()).unwrap();
        assert_eq!(record.estimates.len(), case.inputs.grid().len());
        assert_eq!(
            record.streams[0].innovations.len(),
            case.accelerometer.len()
        );
        assert_eq!(record.streams[1].innovations.len(), case.magnetometer.len());
        assert_eq!(
            record.streams[0].rejected() + record.streams[1].rejected(),
            0
        );
        let truth = case.truth_at(filter.time());
        assert!(
            attitude_error_deg(&truth, &filter.estimate()) < 0.5,
            "{kind}"
        );
        finals.push((kind, filter.estimate(), filter.covariance()));
    }
    let space = AhrsSpace::default();
    let (_, x_ekf, p_ekf) = finals[0];
    for (kind, x, p) in &finals[1..] {
        let d: SVector<f64, D> = space.minus(x, &x_ekf);
        for i in 0..D {
            let sigma = p_ekf[(i, i)].sqrt();
            assert!(
                d[i].abs() < 0.1 * sigma,
                "{kind} vs ekf, coordinate {i}: {:.2e} against σ {sigma:.2e}",
                d[i]
            );
            let ratio = p[(i, i)] / p_ekf[(i, i)];
            assert!(
                (ratio - 1.0).abs() < 0.02,
                "{kind} vs ekf, variance {i}: ratio {ratio}"
            );
        }
    }
}

/// What one Monte Carlo run keeps per engine: the filter's and the smoother's evaluation,
/// and the filter's accepted NIS per stream.
struct EngineRun {
    filtered: Evaluation<D>,
    smoothed: Evaluation<D>,
    nis: [Vec<f64>; 2],
}

fn fly_engines(case: &mut Case) -> Result<Vec<EngineRun>, String> {
    let config = RunConfig::default().with_recording(Recording::Every(10));
    let space = AhrsSpace::default();
    let builder = case.builder().smoothing(true);
    EngineKind::GAUSSIAN
        .iter()
        .map(|&kind| {
            let mut filter = builder.build(kind).map_err(|e| e.to_string())?;
            let record = case.fly(&mut filter, &config).map_err(|e| e.to_string())?;
            let smoothed = run::smooth(&filter, &record.estimates, config.time_tolerance)
                .map_err(|e| e.to_string())?;
            let truth = case.truth_on(&record.estimates);
            let score = |estimates| {
                evaluate(&space, &truth, estimates, &blocks()).map_err(|e| e.to_string())
            };
            Ok(EngineRun {
                filtered: score(&record.estimates)?,
                smoothed: score(&smoothed)?,
                nis: [
                    record.streams[0].accepted_nis(),
                    record.streams[1].accepted_nis(),
                ],
            })
        })
        .collect()
}

/// A 20-run campaign of 6 s cases judged against bounds derived, not tuned:
///
/// - NEES: at each step, the mean of the 20 runs' NEES of a consistent filter is
///   χ²(20·d)/20 (Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking
///   and Navigation*, §5.4). The time average `T` of those step means is a mean of
///   identically distributed variables, so it is below each of them in the convex order
///   (`E φ(T) ≤ E φ(X)` for convex φ): `P(T ≥ u) ≤ E(X − a)₊ / (u − a)` for any `a < u`,
///   and likewise below. For the two-sided 99.9 % interval `[l, u]` of one step, that
///   bounds `P(T ≥ u)` by 0.22 % (`a` at the 99.5 % quantile) and `P(T ≤ l)` by 0.14 %,
///   for 3 and 6 dof alike. The test asserts `T` inside that interval, for the full state
///   (6 dof) and each block (3 dof), for every engine.
/// - NIS: a consistent filter's innovations are white, so the pooled mean of all accepted
///   NIS of a stream is exactly χ²(3n)/n; the test asserts its two-sided 99.9 % interval.
/// - The smoothers (RTS, URTS) use every measurement for every estimate: their RMS attitude
///   and bias errors must be below their filters'.
#[test]
fn small_monte_carlo_is_consistent_and_smoothing_improves_every_engine() {
    const RUNS: usize = 20;
    const CONFIDENCE: f64 = 0.999;
    let ahrs = Ahrs {
        duration_s: 6.0,
        ..Ahrs::default()
    };
    let campaign = MonteCarlo::new(RUNS).with_seed(1000).run(|run| {
        let mut case = ahrs.case(run.seed).map_err(|e| e.to_string())?;
        fly_engines(&mut case)
    });
    let runs = campaign.into_outputs().expect("every run succeeds");
    for (e, kind) in EngineKind::GAUSSIAN.iter().enumerate() {
        let filtered: Vec<&Evaluation<D>> = runs.iter().map(|r| &r[e].filtered).collect();
        let smoothed: Vec<&Evaluation<D>> = runs.iter().map(|r| &r[e].smoothed).collect();
        let nees: Vec<&[f64]> = filtered.iter().map(|v| v.nees.as_slice()).collect();
        let anees = Anees::new(&nees, D, CONFIDENCE).unwrap();
        let (lo, hi) = chi2_mean_bounds(CONFIDENCE, D, RUNS);
        assert_eq!(anees.non_finite, 0);
        assert!(
            lo < anees.time_average && anees.time_average < hi,
            "{kind}: ANEES {:.3} outside [{lo:.3}, {hi:.3}]",
            anees.time_average
        );
        for (b, block) in blocks().iter().enumerate() {
            let series: Vec<&[f64]> = filtered
                .iter()
                .map(|v| v.block_nees[b].as_slice())
                .collect();
            let a = Anees::new(&series, block.len(), CONFIDENCE).unwrap();
            let (lo, hi) = chi2_mean_bounds(CONFIDENCE, block.len(), RUNS);
            assert!(
                lo < a.time_average && a.time_average < hi,
                "{kind}: {} ANEES {:.3} outside [{lo:.3}, {hi:.3}]",
                block.name,
                a.time_average
            );
        }
        for (s, name) in ["accelerometer", "magnetometer"].iter().enumerate() {
            let series: Vec<&[f64]> = runs.iter().map(|r| r[e].nis[s].as_slice()).collect();
            let anis = PooledAnis::new(&series, 3, CONFIDENCE).unwrap();
            assert!(
                anis.inside,
                "{kind}: {name} ANIS {:.4} outside {:?}",
                anis.mean, anis.bounds
            );
        }
        for (b, block) in blocks().iter().enumerate() {
            let rms = |evals: &[&Evaluation<D>]| {
                let series: Vec<Vec<Vec<f64>>> = evals.iter().map(|v| v.block_errors(b)).collect();
                Rms::new(&series).unwrap().overall_norm
            };
            let (f, s) = (rms(&filtered), rms(&smoothed));
            assert!(
                s < f,
                "{kind} {}: smoothed RMS {s:.3e} not below the filter's {f:.3e}",
                block.name
            );
        }
    }
}

/// `E P Eᵀ` (`E = ∂(x ⊞ δ)/∂δ` at `x`): the tangent `P` written in the ambient
/// coordinates, singular along the quaternion's norm.
fn singular_ambient(x: &SVector<f64, N>, p: &SMatrix<f64, D, D>) -> SMatrix<f64, N, N> {
    let e: SMatrix<f64, N, D> = AhrsSpace::default().ambient_of_tangent(x);
    e * p * e.transpose()
}

/// The worst attitude error of `estimates` against the case's truth (degrees).
fn worst_attitude_error(case: &Case, estimates: &[run::Estimate<N, D>]) -> f64 {
    estimates
        .iter()
        .map(|s| attitude_error_deg(&case.truth_at(s.t), &s.x))
        .fold(0.0, f64::max)
}

/// The additive EKF from the singular `E P₀ Eᵀ`: the same uncertainty as the tangent `P₀`,
/// but none along the quaternion's norm, which no process noise or measurement ever
/// reaches. The filter would run, but its RTS smoother would invert the predicted
/// covariance along that direction and return garbage without a word (a large attitude
/// error at t = 0, or a small one after an update at the start, which passes any test of
/// the predicted covariance alone). Such a `P₀` is refused when the filter is built, and
/// the builder's EKF (the tangent `P₀` written with a variance along the norm) smooths
/// close to the truth, with the first accelerometer sample one gyro interval after the
/// start and at it.
#[test]
fn a_singular_ambient_p0_is_refused_and_the_builders_ekf_smooths() {
    for late_start in [true, false] {
        let mut ahrs = Ahrs {
            duration_s: 4.0,
            ..Ahrs::default()
        };
        if late_start {
            ahrs.clocks.accelerometer.1 = 1.0 / ahrs.clocks.gyro_hz;
        }
        let mut case = ahrs.case(11).unwrap();
        let (x0, noise) = (case.x0_hat, case.config.sensors.process_noise());
        let singular = Kalman::ekf_ambient(
            Continuous::new(Attitude),
            AhrsSpace::default(),
            x0,
            singular_ambient(&x0, &case.p0),
            noise,
            0.0,
        );
        match singular {
            Err(FilterError::IllConditioned {
                ratio, threshold, ..
            }) => assert!(ratio < 1e-12 && ratio < threshold, "{ratio}"),
            Err(other) => panic!("expected IllConditioned, got {other}"),
            Ok(_) => panic!("a P₀ singular along the quaternion's norm was accepted"),
        }

        let mut ekf = case.builder().smoothing(true).ekf().unwrap();
        let record = case.fly(&mut ekf, &RunConfig::default()).unwrap();
        let smoothed = run::smooth(&ekf, &record.estimates, 1e-9).unwrap();
        assert_eq!(smoothed.len(), record.estimates.len());
        // The smoothed attitude σ is 0.02–0.05° here; the filter started ~5° off.
        let worst = worst_attitude_error(&case, &smoothed);
        assert!(
            worst < 0.5,
            "late start {late_start}: worst smoothed attitude error {worst:.3}°"
        );
    }
}

/// The smoothers on the quaternion manifold keep the fixed-interval smoother's invariants:
/// the last smoothed estimate is the last filtered one (nothing comes after it; equal to
/// the renormalisation's ulp), and smoothing never loses information,
/// `P_f − P_s = G (P_p − P_s⁺) Gᵀ ⪰ 0`, at every recorded step — exactly in one chart, and
/// here, in the tangent coordinates the filter reports at two different points, to the first
/// order of the correction between them.
#[test]
fn manifold_smoothers_end_at_the_filter_and_never_lose_information() {
    let mut case = case(4.0, 11);
    let builder = case.builder().smoothing(true);
    let config = RunConfig::default();
    for kind in EngineKind::GAUSSIAN {
        let mut filter = builder.build(kind).unwrap();
        let record = case.fly(&mut filter, &config).unwrap();
        let smoothed = run::smooth(&filter, &record.estimates, config.time_tolerance).unwrap();
        assert_eq!(smoothed.len(), record.estimates.len(), "{kind}");
        let (last_s, last_f) = (smoothed.last().unwrap(), record.estimates.last().unwrap());
        // The same estimate; the smoother projects its states onto the unit sphere as the
        // filter does, and renormalising a unit quaternion may move it by an ulp: 4 ε.
        let x_off = (last_s.x - last_f.x).amax();
        assert!(x_off <= 4.0 * f64::EPSILON, "{kind}: x off by {x_off:e}");
        let p_off = (last_s.p - last_f.p).amax() / last_f.p.amax();
        assert!(p_off <= 1e-12, "{kind}: P off by {p_off:e} relative");
        for (s, f) in smoothed.iter().zip(&record.estimates) {
            assert_eq!(s.t, f.t);
            let gain = (f.p - s.p).symmetric_eigen().eigenvalues.min();
            let scale = f.p.symmetric_eigen().eigenvalues.max();
            // The two covariances are written in the tangent spaces at x_f and x_s, whose
            // coordinates differ by a rotation of the smoothing correction δ = x_s ⊟ x_f:
            // J P Jᵀ with J = I + O(|δ|) moves P by 2|δ| of its size. Beyond that, round-off.
            let delta = AhrsSpace::default().minus(&s.x, &f.x).norm();
            let allowed = (1e-9 + 2.0 * delta) * scale;
            assert!(
                gain >= -allowed,
                "{kind} at t = {}: {gain:e} below −{allowed:e}",
                s.t
            );
        }
    }
}
