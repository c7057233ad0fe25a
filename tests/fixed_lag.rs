//! The fixed-lag smoother ([`FixedLag`]): at every time `t` its estimate at `t − lag` is
//! the fixed-interval smoother's of the run stopped at `t`, for every engine, while its
//! record stays within two lags.

use fusekit::engine::{FixedLag, Smoother};
use fusekit::{Continuous, EngineKind, Euclidean, Filter, FilterBuilder, ProcessNoise};
use nalgebra::{SMatrix, Vector1, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::common::linear::{CvLine, LinePosition};

/// The position of the constant-velocity body on a line ([`CvLine`]), σ = 0.3 m.
const POSITION: LinePosition = LinePosition { variance: 0.09 };

const DT: f64 = 0.05;
const LAG: f64 = 0.5;

fn builder() -> FilterBuilder<Continuous<CvLine>, Euclidean, 2, 2, 1> {
    FilterBuilder::new(Continuous::new(CvLine), Euclidean)
        .initial(
            Vector2::new(0.0, 1.0),
            SMatrix::from_diagonal(&Vector2::new(1.0, 0.25)),
        )
        .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(0.04)))
}

fn bits(e: &fusekit::SmoothedEstimate<2, 2>) -> Vec<u64> {
    e.x.iter()
        .chain(e.p.iter())
        .chain([&e.t])
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn the_lagged_estimate_is_the_fixed_interval_smoothers_of_the_run_so_far() {
    for kind in [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf] {
        let mut full = builder().smoothing(true).build(kind).unwrap();
        let mut lagged = FixedLag::new(builder().build(kind).unwrap(), LAG).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut noise = || -> f64 { StandardNormal.sample(&mut rng) };
        let steps_per_lag = (LAG / DT).round() as usize;
        let mut compared = 0;
        for k in 1..=400 {
            let u = Vector1::new(0.2 * noise());
            full.predict(&u, DT).unwrap();
            lagged.predict(&u, DT).unwrap();
            // Position fixes at every other step: some lagged times fall between them.
            if k % 2 == 0 {
                let z = Vector1::new(k as f64 * DT + 0.3 * noise());
                full.update(&POSITION, &z).unwrap();
                lagged.update(&POSITION, &z).unwrap();
            }
            let window = lagged.window().unwrap();
            // One to two lags of record (and the current estimate): memory bounded by the lag.
            assert!(
                window.len() <= 2 * steps_per_lag + 2,
                "{kind} step {k}: {}",
                window.len()
            );
            let got = lagged.lagged().unwrap();
            if k < steps_per_lag {
                assert!(got.is_none(), "{kind} step {k}: a lag has not passed");
                continue;
            }
            let got = got.expect("a lag has passed");
            assert!(
                (got.t - (k - steps_per_lag) as f64 * DT).abs() < 1e-9,
                "{kind} {}",
                got.t
            );
            // Every 23rd step: the whole run smoothed, against the lagged estimate — the
            // same backward recursion from the same final estimate over the same steps,
            // hence the same bits.
            if k % 23 == 0 {
                let smoothed = full.smooth().unwrap();
                let at = smoothed
                    .iter()
                    .find(|e| (e.t - got.t).abs() < 1e-12)
                    .expect("the lagged time is a step of the run");
                assert_eq!(bits(at), bits(&got), "{kind} at step {k}");
                compared += 1;
            }
        }
        assert!(compared >= 15, "{kind}: {compared} comparisons");
        // The lagged estimate is a smoothed one: tighter than the filter was at that time.
        let last = lagged.lagged().unwrap().unwrap();
        assert!(last.p[(0, 0)] < lagged.covariance()[(0, 0)]);
    }
}

#[test]
fn a_lag_that_is_not_positive_and_finite_is_refused() {
    for lag in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = FixedLag::new(builder().ekf().unwrap(), lag).unwrap_err();
        assert!(e.to_string().contains("fixed lag"), "{e}");
    }
}

/// A fixed-lag smoother checkpointed mid-run goes on as if uninterrupted; a file whose lag
/// is not positive is refused.
#[test]
fn a_checkpoint_resumes_to_the_bit_and_a_bad_lag_is_refused() {
    let mut a = FixedLag::new(builder().build(EngineKind::Eskf).unwrap(), LAG).unwrap();
    let step = |f: &mut FixedLag<_>, k: usize| {
        f.predict(&Vector1::new(0.1 * (k as f64).sin()), DT)
            .unwrap();
        f.update(&POSITION, &Vector1::new(k as f64 * DT)).unwrap();
    };
    for k in 1..=30 {
        step(&mut a, k);
    }
    let text = serde_json::to_string(&a).unwrap();
    let mut b: FixedLag<fusekit::Engine<Continuous<CvLine>, Euclidean, 2, 2, 1>> =
        serde_json::from_str(&text).unwrap();
    for k in 31..=60 {
        step(&mut a, k);
        step(&mut b, k);
        let (x, y) = (a.lagged().unwrap().unwrap(), b.lagged().unwrap().unwrap());
        assert_eq!(bits(&x), bits(&y), "step {k}");
    }
    let zero = text.replace(&format!("\"lag\":{LAG}"), "\"lag\":0.0");
    assert_ne!(zero, text);
    let e =
        serde_json::from_str::<FixedLag<fusekit::Engine<Continuous<CvLine>, Euclidean, 2, 2, 1>>>(
            &zero,
        )
        .unwrap_err();
    assert!(e.to_string().contains("fixed lag"), "{e}");
}

/// [`FixedLagRecorder`] keeps the lagged estimate at every step: at each `τ` the
/// fixed-interval smoother's estimate given every measurement up to `τ + lag` (a run
/// smoothed just before its first fix after `τ + lag`), bit for bit — through an outage of
/// ten lags too, where the window is trimmed with no measurement to trigger it — and over
/// the run's last lag the whole run's smoothed estimates.
#[test]
fn the_recorder_keeps_at_every_step_the_estimate_given_a_lag_of_measurements() {
    use fusekit::engine::FixedLagRecorder;
    for kind in [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf] {
        let mut full = builder().smoothing(true).build(kind).unwrap();
        let mut recorder =
            FixedLagRecorder::new(FixedLag::new(builder().build(kind).unwrap(), LAG).unwrap());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut noise = || -> f64 { StandardNormal.sample(&mut rng) };
        // The full run smoothed just before each fix: what is known before it.
        let mut before_fix: Vec<(f64, Vec<fusekit::SmoothedEstimate<2, 2>>)> = Vec::new();
        let mut taken = Vec::new();
        // A fix at the start, before any step.
        let z = Vector1::new(0.3 * noise());
        full.update(&POSITION, &z).unwrap();
        recorder.update(&POSITION, &z).unwrap();
        for k in 1..=300 {
            let u = Vector1::new(0.2 * noise());
            full.predict(&u, DT).unwrap();
            recorder.predict(&u, DT).unwrap();
            // Fixes at every other step, none from step 100 to 200 (5 s, ten lags).
            if k % 2 == 0 && !(100..200).contains(&k) {
                before_fix.push((full.time(), full.smooth().unwrap()));
                let z = Vector1::new(k as f64 * DT + 0.3 * noise());
                full.update(&POSITION, &z).unwrap();
                recorder.update(&POSITION, &z).unwrap();
            }
            if k == 150 {
                taken = recorder.take();
            }
        }
        let whole = full.smooth().unwrap();
        let mut lagged = taken;
        lagged.extend(recorder.finish().unwrap());
        // Every step once, in order, from the start.
        assert_eq!(lagged.len(), 301, "{kind}");
        for (i, e) in lagged.iter().enumerate() {
            assert!((e.t - i as f64 * DT).abs() < 1e-9, "{kind}: {} at {i}", e.t);
        }
        for e in &lagged {
            let known = before_fix
                .iter()
                .find(|(t, _)| *t > e.t + LAG + 1e-9)
                .map_or(&whole, |(_, smoothed)| smoothed);
            let reference = known.iter().find(|r| r.t == e.t).unwrap();
            assert_eq!(bits(reference), bits(e), "{kind} at t = {}", e.t);
        }
    }
}

/// A failed step leaves the recorder as it was: a run with a refused predict (a non-finite
/// input) before every step — trims included, each followed by a fix at the same time —
/// and a refused update (a non-finite fix) before every fix keeps the same estimates, bit
/// for bit, as the run without them.
#[test]
fn a_failed_step_leaves_the_recorder_as_it_was() {
    use fusekit::engine::FixedLagRecorder;
    let recorder = || {
        FixedLagRecorder::new(
            FixedLag::new(builder().build(EngineKind::Eskf).unwrap(), LAG).unwrap(),
        )
    };
    let (mut clean, mut hit) = (recorder(), recorder());
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut noise = || -> f64 { StandardNormal.sample(&mut rng) };
    for k in 0..120 {
        // The refused predict first, then a fix at the same time: what a refused trim kept
        // early would miss.
        assert!(hit.predict(&Vector1::new(f64::NAN), DT).is_err());
        if k % 2 == 0 && !(40..70).contains(&k) {
            let z = Vector1::new(k as f64 * DT + 0.3 * noise());
            assert!(hit.update(&POSITION, &Vector1::new(f64::NAN)).is_err());
            clean.update(&POSITION, &z).unwrap();
            hit.update(&POSITION, &z).unwrap();
        }
        let u = Vector1::new(0.2 * noise());
        clean.predict(&u, DT).unwrap();
        hit.predict(&u, DT).unwrap();
    }
    let (clean, hit) = (clean.finish().unwrap(), hit.finish().unwrap());
    assert_eq!(clean.len(), 121);
    assert_eq!(
        clean.iter().map(bits).collect::<Vec<_>>(),
        hit.iter().map(bits).collect::<Vec<_>>()
    );
}
