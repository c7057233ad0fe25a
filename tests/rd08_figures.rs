//! The RD-08 figures docs/rd08.md quotes, each behind a test that fails if the figure or
//! the claim drawn from it stops being true:
//! - an absolute accuracy pin of the paper's scenario (seed 1, 52 s, EKF / ESKF / UKF + GPS)
//!   against the spread of its sensor-noise realisations;
//! - the pad-ablation table (seed 1, 60 s pad, 52 s flight), read from docs/rd08.md itself
//!   and compared with the flights figure by figure, and the claims of the text below it;
//! - the `--init drawn` claims of the 100-run campaign, on a smaller campaign derived from it.
//!
//! Each flight is flown once per test binary (`tests/common`), each campaign once for the
//! whole file (`OnceLock` fixtures); the measured figures are printed (`-- --nocapture`).

use std::sync::OnceLock;

use fusekit::montecarlo::MonteCarlo;
use fusekit::EngineKind;
use fusekit_models::campaign::{reduce_row, RowSample};
use fusekit_models::rd08::metrics::RunMetrics;
use fusekit_models::rd08::{CaseError, InitialEstimate, Scenario};
use fusekit_models::rocket::Trajectory;
use fusekit_models::sensors::BiasModel;

const ENGINES: [EngineKind; 3] = [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf];

/// The paper's 52 s flight (the truth does not depend on the seed or the pad).
fn flight() -> &'static Trajectory {
    crate::common::rd08::flight(Scenario::default().duration_s)
}

/// The columns of docs/rd08.md's pad-ablation table, in its order.
const COLUMNS: [&str; 5] = [
    "cold start",
    "pad 60 s",
    "without rail attitude",
    "without zero rate",
    "zero velocity + position only",
];

/// The scenario of column `c`: seed 1, the paper's initial estimate, the 52 s flight; the
/// pad's pieces as `--pad 60`, `--pad-attitude-sigma 0` and `--no-zero-rate` set them.
fn column_scenario(c: usize) -> Scenario {
    let mut s = Scenario::default();
    if c > 0 {
        s.pad.duration_s = 60.0;
    }
    if c == 2 || c == 4 {
        s.pad.attitude_sigma_deg = 0.0;
    }
    if c >= 3 {
        s.pad.zero_rate = false;
    }
    s
}

/// The EKF, ESKF and UKF with GPS on column `c`'s scenario, flown once.
fn column(c: usize) -> &'static [RunMetrics; 3] {
    static COLUMN: [OnceLock<[RunMetrics; 3]>; 5] = [const { OnceLock::new() }; 5];
    COLUMN[c].get_or_init(|| {
        let s = column_scenario(c);
        let case = s.sense(flight().clone()).unwrap();
        let metrics = ENGINES.map(|e| s.clone().with_engine(e).run(&case, true).unwrap().1);
        for (e, m) in ENGINES.iter().zip(&metrics) {
            println!(
                "{}, {e}: position {:.3?} m, attitude {:.3?}°, NEES {:.2}, NIS {:.3?}",
                COLUMNS[c],
                m.position.rms.as_slice(),
                m.attitude_deg.rms.as_slice(),
                m.mean_nees,
                m.mean_nis
            );
        }
        metrics
    })
}

// ---------------------------------------------------------------- accuracy pin

/// Bounds on the RMS of the error norms of the paper's scenario, per engine (EKF, ESKF,
/// UKF): position (m), velocity (m/s), attitude (°).
///
/// Derived from the spread of the scenario's sensor-noise realisations: seeds 1–100 of the
/// same scenario (only the noise varies with the seed; the biases are the paper's fixed
/// +5σ), each bound the 5th or the 95th percentile of the 100 RMS values, rounded outward
/// to two significant figures (`rd08_accuracy_bounds_are_the_seed_quantiles` measures them
/// again). Seed 1 lies between its 12th and 74th percentile for every entry; a run twice
/// (or half) as wrong is outside the range of 90 % of the realisations — the closest
/// call is the UKF's attitude: twice its 12.5° is 24.9°, above the bound of 23°.
///
/// For scale: one GPS fix has σ 11 m north and east and 20 m down (25 m in 3-D), and the
/// filter's 5.4 m is worth only ≈ 20 of its 516 fixes: the attitude error the filter
/// cannot see well (observable only through the specific force, weak after burnout)
/// tilts the specific force into velocity and position errors, which is also why the
/// velocity and attitude spreads are wider than the position's.
const ACCURACY_BOUNDS: [[(f64, f64); 3]; 3] = [
    [(4.5, 6.4), (2.3, 4.3), (10.0, 23.0)],
    [(4.5, 6.4), (2.3, 4.3), (10.0, 23.0)],
    [(4.7, 7.1), (2.6, 4.1), (11.0, 23.0)],
];

fn rms_norms(m: &RunMetrics) -> [f64; 3] {
    [
        m.position.rms_norm(),
        m.velocity.rms_norm(),
        m.attitude_deg.rms_norm(),
    ]
}

#[test]
fn rd08_accuracy_is_within_the_spread_of_its_noise_realisations() {
    for (e, (m, bounds)) in ENGINES.iter().zip(column(0).iter().zip(ACCURACY_BOUNDS)) {
        for ((what, value), (lo, hi)) in ["position", "velocity", "attitude"]
            .iter()
            .zip(rms_norms(m))
            .zip(bounds)
        {
            println!("{e}: {what} RMS {value:.3} in [{lo}, {hi}]");
            assert!(
                (lo..=hi).contains(&value),
                "{e}: {what} RMS {value} outside [{lo}, {hi}]"
            );
            // The pin must reject a run twice as wrong, and one twice as good.
            assert!(
                2.0 * value > hi && 0.5 * value < lo,
                "{e}: {what} bounds too wide"
            );
        }
    }
}

/// Measures [`ACCURACY_BOUNDS`] again over seeds 1–100 (≈ 5 min of CPU in the test
/// profile): run with `-- --ignored` after a change that moves them.
#[test]
#[ignore = "100 flights of each engine: regenerates ACCURACY_BOUNDS"]
fn rd08_accuracy_bounds_are_the_seed_quantiles() {
    let campaign = MonteCarlo::new(100).with_seed(1).run(|run| {
        let s = Scenario::default().with_seed(run.seed);
        let case = s.sense(flight().clone())?;
        ENGINES
            .iter()
            .map(|&e| Ok(rms_norms(&s.clone().with_engine(e).run(&case, true)?.1)))
            .collect::<Result<Vec<_>, fusekit_models::rd08::CaseError>>()
    });
    let runs: Vec<&Vec<[f64; 3]>> = campaign.successes().map(|(_, r)| r).collect();
    assert_eq!(runs.len(), 100);
    // Linear interpolation between order statistics; outward to two significant figures.
    let quantile = |v: &[f64], p: f64| {
        let k = (v.len() - 1) as f64 * p;
        let (i, f) = (k.floor() as usize, k.fract());
        v[i] + (v[(i + 1).min(v.len() - 1)] - v[i]) * f
    };
    let outward = |x: f64, up: bool| {
        let step = 10f64.powi(x.log10().floor() as i32 - 1);
        let n = x / step;
        (if up { n.ceil() } else { n.floor() }) * step
    };
    for (j, e) in ENGINES.iter().enumerate() {
        for k in 0..3 {
            let mut v: Vec<f64> = runs.iter().map(|r| r[j][k]).collect();
            v.sort_by(f64::total_cmp);
            let (lo, hi) = (
                outward(quantile(&v, 0.05), false),
                outward(quantile(&v, 0.95), true),
            );
            println!("{e} [{k}]: [{lo}, {hi}]");
            let (plo, phi) = ACCURACY_BOUNDS[j][k];
            assert!(
                (lo - plo).abs() < 1e-9 * plo && (hi - phi).abs() < 1e-9 * phi,
                "{e} [{k}]: measured [{lo}, {hi}], pinned [{plo}, {phi}]"
            );
        }
    }
}

// ---------------------------------------------------------------- the pad-ablation table

/// The table of docs/rd08.md's "Beyond the paper: pad alignment", row by row: its label and
/// the five cells, each cell's `a / b / c` as printed.
fn doc_table() -> Vec<(String, Vec<Vec<String>>)> {
    let doc = include_str!("../docs/rd08.md");
    let header = format!("| | {} (the paper) |", COLUMNS[0]);
    let start = doc
        .find(&header)
        .expect("docs/rd08.md: the pad-ablation table");
    doc[start..]
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            let values = cells[1..]
                .iter()
                .map(|c| c.split(" / ").map(str::to_string).collect())
                .collect();
            (cells[0].to_string(), values)
        })
        .collect()
}

/// A printed figure and half a unit of its last printed digit: `1.42` ± 0.005, `82` ± 0.5,
/// `12 500` ± 50 (integers of four digits or more are printed to three significant
/// figures, thousands separated by spaces).
fn printed(text: &str) -> (f64, f64) {
    let digits: String = text.chars().filter(|c| !c.is_whitespace()).collect();
    let value: f64 = digits.parse().unwrap_or_else(|e| panic!("{text:?}: {e}"));
    let half_unit = match digits.split_once('.') {
        Some((_, decimals)) => 0.5 * 10f64.powi(-(decimals.len() as i32)),
        None => 0.5 * 10f64.powi(digits.len().saturating_sub(3) as i32),
    };
    (value, half_unit)
}

/// The figures of one table row, per column, from the flights.
fn computed_row(label: &str, c: usize) -> [f64; 3] {
    let [ekf, eskf, ukf] = column(c);
    let v = |x: &nalgebra::Vector3<f64>| [x[0], x[1], x[2]];
    match label {
        "position N/E/D (m)" => v(&ekf.position.rms),
        "attitude x/y/z (°)" => v(&ekf.attitude_deg.rms),
        "attitude x/y/z (°), UKF" => v(&ukf.attitude_deg.rms),
        "gyro bias x/y/z (°/s)" => v(&ekf.gyro_bias.rms.map(f64::to_degrees)),
        "accel bias x/y/z (m/s²)" => v(&ekf.accel_bias.rms),
        "NEES (15 dof), EKF / ESKF / UKF" => [ekf.mean_nees, eskf.mean_nees, ukf.mean_nees],
        "NIS (3 dof), EKF / ESKF / UKF" => [ekf, eskf, ukf].map(|m| m.mean_nis.unwrap()),
        other => panic!("docs/rd08.md: no test for the row {other:?}"),
    }
}

#[test]
fn the_pad_ablation_table_is_what_the_flights_give() {
    let table = doc_table();
    assert_eq!(table.len(), 7, "rows of the table");
    let mut wrong = Vec::new();
    for (label, cells) in &table {
        assert_eq!(cells.len(), COLUMNS.len(), "{label}");
        for (c, cell) in cells.iter().enumerate() {
            assert_eq!(cell.len(), 3, "{label}, {}", COLUMNS[c]);
            for (text, value) in cell.iter().zip(computed_row(label, c)) {
                let (figure, half_unit) = printed(text);
                if (value - figure).abs() > half_unit * (1.0 + 1e-9) {
                    wrong.push(format!(
                        "{label}, {}: printed {text}, the flight gives {value}",
                        COLUMNS[c]
                    ));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "docs/rd08.md:\n{}", wrong.join("\n"));
}

/// "Zero rate is what matters most": without it the EKF and the error-state EKF believe a
/// heading they no longer have (NEES above 10 000, NIS 7–9) and fly worse than from the
/// cold start; the UKF has 35–65 % of their attitude error and a sixth to a tenth of their
/// NEES. Without the rail attitude instead, the NEES stays within 55–310 (printed rounded:
/// 50–320 here).
#[test]
fn zero_rate_matters_most_and_the_ukf_copes_best_without_it() {
    let (cold, no_rail) = (column(0), column(2));
    for c in [3, 4] {
        let [ekf, eskf, ukf] = column(c);
        for (k, (m, cold)) in [ekf, eskf].into_iter().zip(cold).enumerate() {
            let e = ENGINES[k];
            assert!(
                m.mean_nees > 1e4,
                "{}, {e}: NEES {}",
                COLUMNS[c],
                m.mean_nees
            );
            assert!(
                m.position.rms_norm() > cold.position.rms_norm()
                    && m.attitude_deg.rms_norm() > cold.attitude_deg.rms_norm(),
                "{}, {e}: not worse than the cold start",
                COLUMNS[c]
            );
            assert!(m.mean_nees > 10.0 * no_rail[k].mean_nees);
            let attitude = ukf.attitude_deg.rms_norm() / m.attitude_deg.rms_norm();
            let nees = ukf.mean_nees / m.mean_nees;
            println!(
                "{}: the UKF has {:.0} % of the {e}'s attitude error, 1/{:.1} of its NEES",
                COLUMNS[c],
                100.0 * attitude,
                1.0 / nees
            );
            assert!((0.35..=0.65).contains(&attitude), "{}, {e}", COLUMNS[c]);
            assert!((0.1..=1.0 / 6.0).contains(&nees), "{}, {e}", COLUMNS[c]);
        }
    }
    for m in &column(3)[..2] {
        let nis = m.mean_nis.unwrap();
        assert!((7.0..=9.0).contains(&nis), "without zero rate: NIS {nis}");
    }
    for m in no_rail {
        assert!(
            (50.0..=320.0).contains(&m.mean_nees),
            "NEES {}",
            m.mean_nees
        );
    }
}

/// With every piece of the pad the flight starts calibrated: attitude errors of
/// 0.1–0.5° per axis for every engine, biases 20–280× smaller than from the cold start,
/// and the engines' position errors within 6 % of each other. Without the rail attitude
/// the gyro biases are calibrated all the same: 20× and more below the cold start's.
#[test]
fn the_full_pad_starts_the_flight_calibrated() {
    let (cold, pad, no_rail) = (column(0), column(1), column(2));
    for (e, m) in ENGINES.iter().zip(pad) {
        for (k, a) in m.attitude_deg.rms.iter().enumerate() {
            assert!((0.1..=0.5).contains(a), "{e}: attitude axis {k}: {a}°");
        }
    }
    let (ekf, ekf_cold) = (&pad[0], &cold[0]);
    for (what, now, before) in [
        ("gyro", ekf.gyro_bias.rms, ekf_cold.gyro_bias.rms),
        ("accel", ekf.accel_bias.rms, ekf_cold.accel_bias.rms),
    ] {
        for k in 0..3 {
            let ratio = before[k] / now[k];
            assert!(
                (20.0..=280.0).contains(&ratio),
                "{what} bias axis {k}: {ratio}×"
            );
        }
    }
    let positions = pad.each_ref().map(|m| m.position.rms_norm());
    let (lo, hi) = positions
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &p| {
            (lo.min(p), hi.max(p))
        });
    assert!(hi / lo < 1.06, "position RMS {positions:?}");
    for (e, (a, b)) in ENGINES.iter().zip(no_rail.iter().zip(cold)) {
        for k in 0..3 {
            let ratio = b.gyro_bias.rms[k] / a.gyro_bias.rms[k];
            assert!(
                ratio >= 20.0,
                "{e}: gyro bias axis {k}: {ratio}× below the cold start"
            );
        }
    }
}

// ---------------------------------------------------------------- the `--init drawn` campaign

/// Runs of the smaller `--pad 60 --init drawn` campaign: seeds 1–4, as the first four of
/// the 100-run campaign (biases drawn per run), with a 20 s pad and 5 s of flight. The
/// claims are about the start and the pad (the additive EKF's failure is set by its first
/// updates from tens of degrees of attitude error; the others converge on the pad), so a
/// third of the wait and the start of the flight show them at a twentieth of the cost.
const DRAWN_RUNS: usize = 4;

/// The drawn-start campaign and its twin from the paper's start on the same data:
/// `[start][engine]` (start 0 the paper's, 1 drawn from `P₀`; engines EKF, ESKF, UKF),
/// one sample per run.
fn drawn() -> &'static [[Vec<RowSample>; 3]; 2] {
    static RUNS: OnceLock<[[Vec<RowSample>; 3]; 2]> = OnceLock::new();
    RUNS.get_or_init(|| {
        let mut base = Scenario::default().with_duration_s(5.0);
        base.sensors.bias = BiasModel::Random;
        base.pad.duration_s = 20.0;
        let flight = crate::common::rd08::flight(base.duration_s);
        let campaign = MonteCarlo::new(DRAWN_RUNS).with_seed(1).run(|run| {
            let s = base.clone().with_seed(run.seed);
            let case = s.sense(flight.clone())?;
            let mut samples = Vec::new();
            for start in [InitialEstimate::Paper, InitialEstimate::DrawnFromP0] {
                for e in ENGINES {
                    let s = s.clone().with_initial_error(start).with_engine(e);
                    let (run, metrics) = s.run(&case, true)?;
                    samples.push(RowSample {
                        label: format!("{start:?} {e}"),
                        nis: run.accepted_nis(),
                        metrics,
                    });
                }
            }
            Ok::<_, CaseError>(samples)
        });
        let runs: Vec<_> = campaign.successes().map(|(_, r)| r.clone()).collect();
        assert_eq!(runs.len(), DRAWN_RUNS, "failed runs");
        std::array::from_fn(|start| {
            std::array::from_fn(|e| runs.iter().map(|r| r[3 * start + e].clone()).collect())
        })
    })
}

/// "From a `P₀`-drawn start the additive EKF fails in part of the runs (ANEES 32 700,
/// ANIS 5.5, 30 m position RMS over 100 runs); the error-state EKF and the UKF converge on
/// the pad as if they had started from the truth."
///
/// Tolerances from the run-to-run spread of 20 runs of this configuration: drawn over
/// paper-start position RMS per run has σ 0.16 (both engines), so the campaign ratio of 4
/// runs lies within 1 ± 0.16 (2σ of a mean of 4); the per-run NEES ratio has mean 1.14
/// and σ 0.25, so the ANEES ratio stays below 1.5 (its mean + 2σ/√4 = 1.39, rounded up).
/// A failed EKF run is one with a time-averaged NEES above 1000: tens of degrees of
/// attitude error it does not know of (a consistent run averages 15; the others, from
/// either start, stay below 100 here).
#[test]
fn from_a_drawn_start_only_the_additive_ekf_fails() {
    let [paper, drawn] = drawn();
    let row = |samples: &[RowSample]| reduce_row(&samples.iter().collect::<Vec<_>>()).unwrap();
    let failed = |samples: &[RowSample]| {
        samples
            .iter()
            .filter(|s| s.metrics.mean_nees > 1000.0)
            .count()
    };
    for (e, (p, d)) in ENGINES.iter().zip(paper.iter().zip(drawn)) {
        let (rp, rd) = (row(p), row(d));
        println!(
            "{e}: position RMS {:.2} m drawn / {:.2} m paper start, ANEES {:.1} / {:.1}, ANIS {:.2} / {:.2} {:.2?}; NEES per run {:.0?}",
            rd.position_rms,
            rp.position_rms,
            rd.anees,
            rp.anees,
            rd.anis.unwrap(),
            rp.anis.unwrap(),
            rd.anis_bounds.unwrap(),
            d.iter().map(|s| s.metrics.mean_nees).collect::<Vec<_>>()
        );
        assert_eq!(failed(p), 0, "{e} from the paper's start");
    }
    let (ekf, eskf) = (row(&drawn[0]), row(&drawn[1]));
    // In part of the runs: the first two of these four.
    assert_eq!(failed(&drawn[0]), 2, "the EKF's failed runs");
    // Its failed runs dominate the campaign: ANEES and position far above the others',
    // ANIS outside its bounds.
    assert!(
        ekf.anees > 100.0 * eskf.anees,
        "ANEES {} vs {}",
        ekf.anees,
        eskf.anees
    );
    assert!(ekf.position_rms > 3.0 * eskf.position_rms);
    assert!(ekf.anis.unwrap() > ekf.anis_bounds.unwrap().1);
    for k in 1..3 {
        let e = ENGINES[k];
        let (rp, rd) = (row(&paper[k]), row(&drawn[k]));
        assert_eq!(failed(&drawn[k]), 0, "{e}");
        let ratio = rd.position_rms / rp.position_rms;
        assert!(
            (ratio - 1.0).abs() < 0.16,
            "{e}: position RMS ratio {ratio}"
        );
        assert!(
            rd.anees < 1.5 * rp.anees,
            "{e}: ANEES {} vs {}",
            rd.anees,
            rp.anees
        );
        // Their innovations stay consistent: the pooled NIS within its 95 % bounds.
        let ((lo, hi), anis) = (rd.anis_bounds.unwrap(), rd.anis.unwrap());
        assert!((lo..=hi).contains(&anis), "{e}: ANIS {anis} [{lo}, {hi}]");
    }
}
