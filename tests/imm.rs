//! The IMM estimator: a target on a line that cruises, manoeuvres for 5 s, and cruises
//! again, tracked by two Kalman modes (quiet and manoeuvring process noise). Its mode
//! probabilities sum to one and follow the manoeuvre, and over seeded runs it tracks
//! better than either mode alone.

use fusekit::engine::Imm;
use fusekit::run::{run, InputStream, RunConfig, Stream};
use fusekit::{Continuous, Euclidean, Filter, FilterBuilder, ProcessNoise};
use nalgebra::{Matrix1, Matrix2, SVector, Vector1, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::common::linear::{CvLine, LinePosition};

const DT: f64 = 0.1;
const STEPS: usize = 450;
/// The manoeuvre: 2 m/s² from 20 s to 25 s.
const MANOEUVRE: (f64, f64, f64) = (20.0, 25.0, 2.0);
const SIGMA_Z: f64 = 0.5;
/// The modes' acceleration noise (m/s², per step): quiet and manoeuvring.
const QUIET: f64 = 0.05;
const MANOEUVRING: f64 = 2.0;

/// One seeded run: the true positions on the grid, the input stream (no known input) and
/// the position fixes every 0.2 s.
fn scenario(seed: u64) -> (Vec<f64>, InputStream<1>, Vec<f64>, Vec<SVector<f64, 1>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let times: Vec<f64> = (0..=STEPS).map(|k| k as f64 * DT).collect();
    let mut x = Vector2::new(0.0, 10.0);
    let mut truth = vec![x[0]];
    for &t in &times[..STEPS] {
        let a = if t >= MANOEUVRE.0 - 1e-9 && t < MANOEUVRE.1 - 1e-9 {
            MANOEUVRE.2
        } else {
            0.0
        };
        x = Vector2::new(x[0] + x[1] * DT + 0.5 * a * DT * DT, x[1] + a * DT);
        truth.push(x[0]);
    }
    let inputs =
        InputStream::zero_order_hold(&times, &vec![SVector::<f64, 1>::zeros(); STEPS + 1]).unwrap();
    let stamps: Vec<f64> = (1..=STEPS / 2).map(|k| times[2 * k]).collect();
    let z = (1..=STEPS / 2)
        .map(|k| {
            let n: f64 = StandardNormal.sample(&mut rng);
            Vector1::new(truth[2 * k] + n * SIGMA_Z)
        })
        .collect();
    (truth, inputs, stamps, z)
}

type Mode = fusekit::Ekf<Continuous<CvLine>, Euclidean, 2, 2, 1>;

fn mode(accel_sigma: f64) -> Mode {
    FilterBuilder::new(Continuous::new(CvLine), Euclidean)
        .initial(Vector2::new(0.0, 10.0), Matrix2::new(1.0, 0.0, 0.0, 1.0))
        .noise(ProcessNoise::from_inputs(Matrix1::new(
            accel_sigma * accel_sigma,
        )))
        .ekf()
        .unwrap()
}

fn imm() -> Imm<Mode, Euclidean> {
    // Quiet → manoeuvring at 0.05/s (a manoeuvre every 20 s or so), back at 0.5/s.
    Imm::new(
        vec![mode(QUIET), mode(MANOEUVRING)],
        Euclidean,
        vec![0.9, 0.1],
        vec![vec![0.0, 0.05], vec![0.5, 0.0]],
    )
    .unwrap()
}

/// Position RMS of `filter` over one run, and the run's recorded estimates.
fn position_rms<F: Filter<2, 2, 1>>(filter: &mut F, seed: u64) -> f64 {
    let (truth, inputs, stamps, z) = scenario(seed);
    let mut stream = Stream::new(
        "position",
        LinePosition {
            variance: SIGMA_Z * SIGMA_Z,
        },
        stamps,
        z,
    )
    .unwrap();
    let record = run(
        filter,
        &inputs,
        &mut [&mut stream],
        &RunConfig::default().with_time_tolerance(1e-9),
        &mut (),
    )
    .unwrap();
    let sum: f64 = record
        .estimates
        .iter()
        .zip(&truth)
        .map(|(e, p)| (e.x[0] - p).powi(2))
        .sum();
    (sum / truth.len() as f64).sqrt()
}

/// The mode probabilities sum to one at every record, and the manoeuvring mode takes over
/// at the manoeuvre and hands back after it.
#[test]
fn mode_probabilities_sum_to_one_and_follow_the_manoeuvre() {
    let mut filter = imm();
    filter.record_probabilities(true);
    position_rms(&mut filter, 1);
    let record = filter.recorded_probabilities();
    assert!(record.len() > STEPS, "{} records", record.len());
    for r in record {
        let sum: f64 = r.probabilities.iter().sum();
        assert!(
            (sum - 1.0).abs() < 1e-12,
            "t = {}: {:?}",
            r.t,
            r.probabilities
        );
        assert!(r.probabilities.iter().all(|p| (0.0..=1.0).contains(p)));
    }
    let mean_in = |from: f64, to: f64, mode: usize| {
        let inside: Vec<f64> = record
            .iter()
            .filter(|r| r.t > from && r.t <= to)
            .map(|r| r.probabilities[mode])
            .collect();
        inside.iter().sum::<f64>() / inside.len() as f64
    };
    let peak = record
        .iter()
        .filter(|r| r.t > MANOEUVRE.0 && r.t <= MANOEUVRE.0 + 3.0)
        .map(|r| r.probabilities[1])
        .fold(0.0, f64::max);
    let (before, during, after) = (
        mean_in(5.0, 20.0, 0),
        mean_in(22.0, 25.0, 1),
        mean_in(32.0, 45.0, 0),
    );
    // A 2 m/s² manoeuvre moves the target 1 m (2σ of a fix) from the quiet prediction in
    // 1 s: the manoeuvring mode must take over within 3 s. Once it has corrected the
    // velocity, the quiet mode, restarted from the mixture, predicts nearly as well, so
    // during the manoeuvre the two share the weight (it holds the larger part).
    assert!(
        before > 0.8 && peak > 0.8 && during > 0.5 && after > 0.8,
        "quiet before {before}, manoeuvring peak {peak} and mean {during}, quiet after {after}"
    );
}

/// Over 20 seeded runs the IMM's position RMS is below both single-mode filters': the
/// quiet mode lags through the manoeuvre, the manoeuvring one follows the noise in the
/// cruise.
#[test]
fn the_imm_tracks_better_than_either_mode_alone() {
    let (mut imm_sum, mut quiet_sum, mut loud_sum) = (0.0, 0.0, 0.0);
    for seed in 1..=20 {
        imm_sum += position_rms(&mut imm(), seed);
        quiet_sum += position_rms(&mut mode(QUIET), seed);
        loud_sum += position_rms(&mut mode(MANOEUVRING), seed);
    }
    assert!(
        imm_sum < quiet_sum && imm_sum < loud_sum,
        "mean position RMS: IMM {}, quiet {}, manoeuvring {}",
        imm_sum / 20.0,
        quiet_sum / 20.0,
        loud_sum / 20.0
    );
}

/// Modes of different engines (`Engine` values: the quiet mode an EKF, the manoeuvring
/// one a square-root UKF) mix as well: the manoeuvre is seen, the probabilities sum to one.
#[test]
fn modes_of_different_engines_mix() {
    let builder = |accel_sigma: f64| {
        FilterBuilder::new(Continuous::new(CvLine), Euclidean)
            .initial(Vector2::new(0.0, 10.0), Matrix2::new(1.0, 0.0, 0.0, 1.0))
            .noise(ProcessNoise::from_inputs(Matrix1::new(
                accel_sigma * accel_sigma,
            )))
    };
    let mut filter = Imm::new(
        vec![
            builder(QUIET).build(fusekit::EngineKind::Ekf).unwrap(),
            builder(MANOEUVRING)
                .build(fusekit::EngineKind::Srukf)
                .unwrap(),
        ],
        Euclidean,
        vec![0.9, 0.1],
        vec![vec![0.0, 0.05], vec![0.5, 0.0]],
    )
    .unwrap();
    filter.record_probabilities(true);
    let rms = position_rms(&mut filter, 1);
    let record = filter.recorded_probabilities();
    assert!(record
        .iter()
        .all(|r| (r.probabilities.iter().sum::<f64>() - 1.0).abs() < 1e-12));
    let peak = record
        .iter()
        .filter(|r| r.t > MANOEUVRE.0 && r.t <= MANOEUVRE.0 + 3.0)
        .map(|r| r.probabilities[1])
        .fold(0.0, f64::max);
    let same_type = position_rms(&mut imm(), 1);
    assert!(peak > 0.8, "manoeuvring peak {peak}");
    // The UKF is the Kalman filter on this linear model, so the mixture tracks as the
    // two-EKF IMM does.
    assert!(
        (rms - same_type).abs() < 1e-6 * same_type,
        "{rms} vs {same_type}"
    );
}

/// A gated measurement (every mode rejects it) leaves the IMM as it was; bad settings are
/// refused.
#[test]
fn a_rejected_fix_changes_nothing_and_bad_settings_are_refused() {
    let mut filter = imm();
    filter.predict(&SVector::<f64, 1>::zeros(), 0.1).unwrap();
    let before = (
        filter.estimate(),
        filter.covariance(),
        filter.probabilities().to_vec(),
    );
    let far = Vector1::new(1e6);
    let innovation = filter
        .update_gated(
            &LinePosition { variance: 0.25 },
            &far,
            fusekit::Gate::Nis(9.0),
        )
        .unwrap();
    assert!(!innovation.accepted);
    assert_eq!(
        (
            filter.estimate(),
            filter.covariance(),
            filter.probabilities().to_vec()
        ),
        before
    );
    let two = || vec![mode(QUIET), mode(MANOEUVRING)];
    for (probabilities, rates) in [
        (vec![0.5, 0.4], vec![vec![0.0, 0.1], vec![0.1, 0.0]]),
        (vec![0.5, 0.5], vec![vec![0.1, 0.1], vec![0.1, 0.0]]),
        (vec![0.5, 0.5], vec![vec![0.0, -0.1], vec![0.1, 0.0]]),
        (vec![0.5, 0.5], vec![vec![0.0, 0.1]]),
    ] {
        assert!(
            Imm::new(two(), Euclidean, probabilities.clone(), rates.clone()).is_err(),
            "{probabilities:?} {rates:?}"
        );
    }
    assert!(Imm::new(vec![mode(QUIET)], Euclidean, vec![1.0], vec![vec![0.0]]).is_err());
}
