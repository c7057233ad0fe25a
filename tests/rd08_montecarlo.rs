//! The engines over a seeded Monte Carlo campaign on RD-08 (20 runs of the 52 s flight,
//! biases drawn per run), every engine with its smoother. Two starts, their ANEES recorded
//! rather than hidden (`cargo test --test integration rd08_montecarlo -- --nocapture` prints them):
//! - the paper's cold start at ignition (navigation states from the truth, biases zero):
//!   every engine is overconfident — time-averaged ANEES ≈ 138–162 here (205–224 over 100
//!   runs) against 15, while each 3-state block alone is within 3.0–5.5 of its 3: the excess
//!   sits in the attitude/bias cross-covariances, learnt while the attitude error is several
//!   degrees, far outside the linearisation's small-angle regime;
//! - a 30 s pad alignment (zero velocity and rate, a survey with drawn errors): ANEES
//!   ≈ 31–54, the excess in the velocity and accelerometer-bias blocks — the IMU sampled
//!   instantaneously and held over each step, whose error during the thrust transients Q
//!   does not model (see docs/rd08.md).
//!
//! What the tests assert (each can fail): no run fails; the error-state and unscented
//! smoothers never increase an RMS, and the additive EKF's RTS not after the pad (from the
//! cold start it can: docs/rd08.md says why);
//! the pad lowers every engine's ANEES and at least halves its velocity and attitude
//! errors; the cold start's blocks are near consistent while the whole state is not and
//! most of its steps are outside their bounds; the ANIS stays within 3.29 σ of 3 (99.9 %).

use std::sync::OnceLock;

use fusekit::montecarlo::MonteCarlo;
use fusekit::EngineKind;
use fusekit_models::campaign::{campaign_table, run_campaign, CampaignReport, CampaignRow};
use fusekit_models::ins::NE;
use fusekit_models::rd08::Scenario;
use fusekit_models::rocket::Trajectory;
use fusekit_models::sensors::BiasModel;

const RUNS: usize = 20;

/// Every run differs in every random quantity: noise, biases (drawn, not the paper's
/// fixed +5σ) and, with a pad, the survey errors. Both starts begin from the paper's
/// initial estimate, so the pad is the only difference between them.
fn base() -> Scenario {
    let mut s = Scenario::default().with_smoother(true);
    s.sensors.bias = BiasModel::Random;
    s
}

fn flight() -> &'static Trajectory {
    crate::common::rd08::flight(base().duration_s)
}

fn campaign(scenario: &Scenario) -> CampaignReport {
    let mc = MonteCarlo::new(RUNS).with_seed(1);
    let engines = [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf];
    let report = run_campaign(scenario, flight(), &engines, &mc, &()).unwrap();
    println!("{}", campaign_table(&report));
    assert_eq!(report.failed, 0, "failed runs: {:?}", report.failures);
    assert_eq!(
        report.rows.len(),
        7,
        "3 filters, 3 smoothers, the unaided INS"
    );
    report
}

fn cold() -> &'static CampaignReport {
    static REPORT: OnceLock<CampaignReport> = OnceLock::new();
    REPORT.get_or_init(|| campaign(&base()))
}

fn aligned() -> &'static CampaignReport {
    static REPORT: OnceLock<CampaignReport> = OnceLock::new();
    REPORT.get_or_init(|| {
        let mut s = base();
        s.pad.duration_s = 30.0;
        campaign(&s)
    })
}

fn row<'a>(report: &'a CampaignReport, label: &str) -> &'a CampaignRow {
    report
        .rows
        .iter()
        .find(|r| r.label == label)
        .unwrap_or_else(|| panic!("no row {label}"))
}

/// (filter, smoother) row labels per engine.
fn pairs() -> [(&'static str, &'static str); 3] {
    [
        ("EKF + GPS", "EKF + GPS + RTS"),
        ("ESKF + GPS", "ESKF + GPS + RTS"),
        ("UKF + GPS", "UKF + GPS + URTS"),
    ]
}

/// The error-state and unscented smoothers never increase an RMS, from either start; the
/// additive EKF's RTS only after the pad: from the cold start its first-order correction
/// in the ambient chart can walk off in runs with tens of degrees of attitude error
/// (docs/rd08.md), so a pass over these 20 seeds would claim what other seeds refute.
#[test]
fn smoothed_rms_is_at_most_the_filtered_rms() {
    for (start, report) in [("cold", cold()), ("pad", aligned())] {
        for (f, s) in pairs() {
            if start == "cold" && f == "EKF + GPS" {
                continue;
            }
            let (f, s) = (row(report, f), row(report, s));
            for (what, fv, sv) in [
                ("position", f.position_rms, s.position_rms),
                ("velocity", f.velocity_rms, s.velocity_rms),
                ("attitude", f.attitude_rms_deg, s.attitude_rms_deg),
            ] {
                assert!(
                    sv <= fv,
                    "{}: {what} RMS smoothed {sv} > filtered {fv}",
                    s.label
                );
            }
        }
    }
}

#[test]
fn alignment_lowers_the_anees_and_the_errors() {
    for (f, _) in pairs() {
        let (c, a) = (row(cold(), f), row(aligned(), f));
        println!(
            "{f}: ANEES cold start {:.1} (blocks {:.1?}), after the pad {:.1} (blocks {:.1?}); per-step bounds for {RUNS} runs [{:.1}, {:.1}]; ANIS {:.3} / {:.3} [{:.3}, {:.3}]",
            c.anees,
            c.block_anees,
            a.anees,
            a.block_anees,
            a.anees_bounds.0,
            a.anees_bounds.1,
            c.anis.unwrap(),
            a.anis.unwrap(),
            a.anis_bounds.unwrap().0,
            a.anis_bounds.unwrap().1,
        );
        assert!(
            a.anees < c.anees,
            "{f}: aligned ANEES {} ≥ cold {}",
            a.anees,
            c.anees
        );
        // The cold start's overconfidence sits in the cross-covariances. Were P too small by
        // a factor c throughout, every 3-state block's ANEES would be 3c and the whole
        // state's 15c: the blocks' excesses over 3 would add up to the whole state's excess
        // over 15. Were only the cross-covariances wrong, they would add up to nothing.
        // The claim is that at least nine tenths of the excess is in the cross terms (the
        // blocks carry 1–3 % of it here, 2–5 % over 100 runs).
        let block_excess: f64 = c.block_anees.iter().map(|b| (b - 3.0).max(0.0)).sum();
        assert!(
            block_excess < 0.1 * (c.anees - NE as f64),
            "{f}: block ANEES {:?} vs {}",
            c.block_anees,
            c.anees
        );
        // ... and it is overconfident: most steps above their bounds.
        assert!(
            c.anees_inside < 0.2,
            "{f}: {} of the steps inside",
            c.anees_inside
        );
        // The innovations stay consistent either way: NIS is what the filter sees. Six
        // such checks at 95 % would fail one seed in four; at 99.9 % (3.29 σ of the mean,
        // σ read off the report's two-sided 95 % bounds, 1.96 σ each side) one in 170.
        for r in [c, a] {
            let anis = r.anis.unwrap();
            let (lo, hi) = r.anis_bounds.unwrap();
            let sigma = (hi - lo) / (2.0 * 1.96);
            assert!(
                (anis - 3.0).abs() < 3.29 * sigma,
                "{f}: ANIS {anis} (95 % bounds [{lo:.3}, {hi:.3}])"
            );
        }
        // Alignment is worth it: velocity and attitude errors at least halved.
        assert!(a.position_rms < c.position_rms, "{f}: position");
        assert!(a.velocity_rms < 0.5 * c.velocity_rms, "{f}: velocity");
        assert!(
            a.attitude_rms_deg < 0.5 * c.attitude_rms_deg,
            "{f}: attitude"
        );
    }
}

/// docs/rd08.md's ranking after a 60 s pad over 100 runs, on these 20 runs of a 30 s pad
/// (no flight of its own: the fixtures above): the UKF the most accurate and the most
/// consistent, then the error-state EKF, then the EKF, in position RMS and in ANEES; and
/// the pad cuts each filter's errors at least 1.8× in position, 5× in velocity and 19× in
/// attitude (the 100-run campaign: 1.9–2.2×, 5.1–5.6× and 19–28×; these 20 runs:
/// 1.9–2.3×, 6.0–6.6× and 25–30×).
#[test]
fn after_the_pad_the_ukf_ranks_first_and_the_errors_fall() {
    let [ekf, eskf, ukf] = pairs().map(|(f, _)| row(aligned(), f));
    for (what, [u, s, e]) in [
        ("position RMS", [ukf, eskf, ekf].map(|r| r.position_rms)),
        ("ANEES", [ukf, eskf, ekf].map(|r| r.anees)),
    ] {
        assert!(u < s && s < e, "{what}: UKF {u}, ESKF {s}, EKF {e}");
    }
    for (f, _) in pairs() {
        let (c, a) = (row(cold(), f), row(aligned(), f));
        for (what, cut, at_least) in [
            ("position", c.position_rms / a.position_rms, 1.8),
            ("velocity", c.velocity_rms / a.velocity_rms, 5.0),
            ("attitude", c.attitude_rms_deg / a.attitude_rms_deg, 19.0),
        ] {
            println!("{f}: the pad cuts the {what} RMS {cut:.2}×");
            assert!(cut >= at_least, "{f}: {what} cut {cut}× < {at_least}×");
        }
    }
}
