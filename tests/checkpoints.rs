//! JSON checkpoints of every engine on every backend with the smoother's history recorded:
//! a filter serialised mid-flight, restored and flown on gives the uninterrupted flight's
//! estimates, innovations, smoothed estimates and final serialised state, bit for bit.
//!
//! `tests/robustness.rs` checkpoints each engine once, on the fixed backend, without a
//! history. Here the history — the smoother's record of every predict step, the bulk of a
//! post-flight checkpoint — travels too, through two checkpoints in a row (one just after a
//! GPS fix was fused, one between fixes: the second restores a filter that was itself
//! restored), on the fixed, the dynamic and the faer backends, whose scratch is not
//! serialised and is rebuilt on first use.

use fusekit::backend::{Backend, Faer, NalgebraDynamic, NalgebraFixed};
use fusekit::run::Recording;
use fusekit::{Continuous, EngineKind, Filter, KalmanConfig, SmoothedEstimate, Smoother};
use fusekit_models::ins::{Ins, InsSpace, NE, NU, NX};
use fusekit_models::rd08::{run_flight, FilterRun, Rd08Case, Scenario};
use fusekit_models::sensors::GpsFix;

use crate::common::rd08::{estimate_bits, fixes_in};

type InsEngine<B> = fusekit::Engine<Continuous<Ins>, InsSpace, NX, NE, NU, B>;

/// The first 2 s of the paper's flight (the burn: the steepest dynamics), smoothing on, the
/// χ² gate on so that its cached thresholds are part of the checkpoint.
fn scenario() -> Scenario {
    Scenario::default()
        .with_duration_s(2.0)
        .with_smoother(true)
        .with_filter(KalmanConfig::default().with_gate_probability(Some(0.9999)))
}

/// The default 2 s case (the smoother and the gate do not change the sensing).
fn case() -> &'static Rd08Case {
    crate::common::rd08::case(scenario().duration_s)
}

/// The fixes a segment from IMU sample `a` to `b` fuses.
fn fixes(case: &Rd08Case, a: usize, b: usize) -> &[GpsFix] {
    let imu = &case.log.imu;
    fixes_in(&case.log.gps, imu[a].t, a == 0, imu[b].t)
}

/// Flies `filter` from IMU sample `a` to `b` with GPS, recording every step.
fn fly<B: Backend>(filter: &mut InsEngine<B>, case: &Rd08Case, a: usize, b: usize) -> FilterRun {
    let imu = &case.log.imu[a..=b];
    let model = scenario().gps_model();
    let fixes = fixes(case, a, b);
    run_flight(
        filter,
        imu,
        fixes,
        &model,
        imu[imu.len() - 1].t,
        Recording::Every(1),
        &mut (),
    )
    .unwrap()
}

fn smoothed_bits(s: &[SmoothedEstimate<NX, NE>]) -> Vec<u64> {
    s.iter()
        .flat_map(|e| {
            [e.t]
                .into_iter()
                .chain(e.x.iter().copied())
                .chain(e.p.iter().copied())
        })
        .map(f64::to_bits)
        .collect()
}

/// `serde_json` writes every `f64` so that it parses back to the same bits (the
/// `float_roundtrip` feature) and `-0.0` as `-0.0`: equal texts are equal bits.
fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap()
}

fn checkpoints_are_exact_on<B: Backend>() {
    let case = case();
    let n = case.log.imu.len() - 1;
    let imu = &case.log.imu;
    // Checkpoint 1 right after the 6th fix was fused at its IMU sample; checkpoint 2 half
    // way between two fixes.
    let at_fix = imu
        .iter()
        .position(|s| (s.t - case.log.gps[5].t).abs() < 1e-9)
        .expect("the fixes fall on IMU samples");
    let cuts = [0, at_fix, at_fix + 65, n];
    assert!(cuts.windows(2).all(|w| w[0] < w[1]) && cuts[2] < n);
    assert!(
        fixes(case, cuts[0], cuts[1]).last().unwrap().t == case.log.gps[5].t
            && !fixes(case, cuts[1], cuts[2]).is_empty(),
        "checkpoint 1 follows a fix, and fixes fall after it"
    );
    for engine in EngineKind::GAUSSIAN {
        let s = scenario().with_engine(engine);
        let fresh = || -> InsEngine<B> {
            s.build_filter_at(s.initial_estimate(&case.truth[0]), imu[0].t)
                .unwrap()
                .with_backend(B::default())
        };
        let label = format!("{} on {}", engine.name(), B::NAME);

        let mut whole = fresh();
        let whole_run = fly(&mut whole, case, 0, n);

        let mut filter = fresh();
        let mut run = FilterRun::default();
        for (i, w) in cuts.windows(2).enumerate() {
            if i > 0 {
                let before = filter.smooth().unwrap();
                let text = json(&filter);
                assert!(
                    text.contains("\"history\":[{"),
                    "{label}: the checkpoint holds no history"
                );
                drop(filter);
                filter = serde_json::from_str(&text).unwrap();
                assert_eq!(filter.kind(), engine, "{label}");
                // The history travelled: the restored filter smooths as the original did.
                assert_eq!(
                    smoothed_bits(&filter.smooth().unwrap()),
                    smoothed_bits(&before),
                    "{label}: smoothed at checkpoint {i}"
                );
            }
            let segment = fly(&mut filter, case, w[0], w[1]);
            // A later segment starts with the checkpoint's estimate, already recorded.
            let skip = usize::from(i > 0);
            run.estimates
                .extend(segment.estimates.into_iter().skip(skip));
            run.innovations.extend(segment.innovations);
        }

        assert_eq!(run.estimates.len(), whole_run.estimates.len(), "{label}");
        for (a, b) in whole_run.estimates.iter().zip(&run.estimates) {
            assert_eq!(
                estimate_bits(a),
                estimate_bits(b),
                "{label}: estimate at t = {}",
                a.t
            );
        }
        assert_eq!(
            run.innovations.len(),
            fixes(case, 0, n).len(),
            "{label}: every fix"
        );
        assert_eq!(
            json(&run.innovations),
            json(&whole_run.innovations),
            "{label}: innovations"
        );
        let smoothed = whole.smooth().unwrap();
        assert!(smoothed.len() > n, "{label}: one per step at least");
        assert_eq!(
            smoothed_bits(&filter.smooth().unwrap()),
            smoothed_bits(&smoothed),
            "{label}: smoothed estimates"
        );
        assert_eq!(json(&filter), json(&whole), "{label}: final state");
        assert_eq!(filter.time(), imu[n].t, "{label}");
    }
}

#[test]
fn checkpoints_with_history_are_exact_on_the_fixed_backend() {
    checkpoints_are_exact_on::<NalgebraFixed>();
}

#[test]
fn checkpoints_with_history_are_exact_on_the_dynamic_backend() {
    checkpoints_are_exact_on::<NalgebraDynamic>();
}

#[test]
fn checkpoints_with_history_are_exact_on_the_faer_backend() {
    checkpoints_are_exact_on::<Faer>();
}
