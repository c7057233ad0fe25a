//! The RD-08 campaign does not depend on the number of threads it runs on
//! (`fusekit_models::campaign::run_campaign`, as docs/rd08.md states): every number of its
//! report, bit for bit, but the timings.
//!
//! Kept cheap — 4 runs of a 5 s flight after a 2 s pad wait — while still drawing every
//! random quantity per run (noise, biases, the survey) and reducing every row kind (three
//! filters, their smoothers, the unaided INS).

use fusekit::montecarlo::MonteCarlo;
use fusekit::EngineKind;
use fusekit_models::campaign::{run_campaign, CampaignReport};
use fusekit_models::rd08::Scenario;
use fusekit_models::sensors::BiasModel;

/// The report as JSON with the timings zeroed: `serde_json` writes each `f64` so that it
/// parses back to the same bits, so equal texts are equal bits.
fn without_timings(report: &CampaignReport) -> String {
    let mut r = report.clone();
    r.wall_time_s = 0.0;
    r.threads = 0;
    for row in &mut r.rows {
        row.time_per_step_s = 0.0;
        row.time_per_update_s = 0.0;
    }
    serde_json::to_string(&r).unwrap()
}

#[test]
fn the_rd08_campaign_is_the_same_on_one_and_two_threads() {
    let mut scenario = Scenario::default().with_duration_s(5.0).with_smoother(true);
    scenario.sensors.bias = BiasModel::Random;
    scenario.pad.duration_s = 2.0;
    let flight = crate::common::rd08::flight(scenario.duration_s);
    let engines = [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf];
    let report = |threads: usize| {
        let mc = MonteCarlo::new(4).with_seed(1).with_threads(threads);
        run_campaign(&scenario, flight, &engines, &mc, &()).unwrap()
    };
    let (one, two) = (report(1), report(2));
    assert_eq!((one.threads, two.threads), (1, 2));
    assert_eq!((one.failed, one.rows.len()), (0, 7), "{:?}", one.failures);
    assert!(one.rows.iter().all(|r| r.runs == 4));
    assert_eq!(without_timings(&one), without_timings(&two));
    // The runs differ from each other: a campaign of one realisation repeated would pass
    // the comparison above whatever the scheduling.
    let single = |seed: u64| {
        let s = scenario.clone().with_seed(seed);
        let case = s.sense(flight.clone()).unwrap();
        s.run(&case, true).unwrap().1.position.rms_norm()
    };
    assert_ne!(single(1).to_bits(), single(2).to_bits());
}
