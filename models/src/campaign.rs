//! The engines compared over a seeded Monte Carlo campaign on the RD-08 case.
//!
//! One flight (the truth does not change), `N` sensor realisations and initial-estimate
//! draws (run `i` uses seed `base_seed + i` for both), every engine and smoother of
//! [`Scenario::compare`] on each. Each run's rows are added to running sums ([`RowSums`]) in
//! run order as the runs complete ([`MonteCarlo::fold_observed`]) and then dropped, so the
//! campaign's memory holds one chunk of runs and the sums — per-step NEES sums on the common
//! grid, pooled NIS sums, and a few scalars per run for the medians — whatever the number
//! of runs. Adding in run order keeps the result independent of the number of threads.
//!
//! Reductions per row (engine, smoother, unaided INS):
//! - RMS errors over runs and time: `sqrt(mean over runs of RMS²)` (every run has the same
//!   time grid, so this is the RMS over all samples);
//! - ANEES: [`fusekit::montecarlo::Anees`] of the 15-dof NEES, its time average and the
//!   fraction of steps inside the per-step two-sided 95 % χ² bounds for `N` runs;
//! - ANIS: [`fusekit::montecarlo::PooledAnis`] of every accepted 3-dof NIS;
//! - bias convergence: the median over runs of each component's settling time (runs that
//!   never settle count as later than any that do);
//! - cost: the median over runs of the time per IMU step and per GPS update.

use fusekit::montecarlo::{
    CampaignObserver, MonteCarlo, PooledSums, ReduceError, RunIndex, StepSums, DEFAULT_CONFIDENCE,
};
use serde::Serialize;

use crate::ins::{NE, NZ};
use crate::rd08::metrics::RunMetrics;
use crate::rd08::{CaseError, Scenario};
use crate::report::markdown_table;
use crate::rocket::Trajectory;
use fusekit::EngineKind;

/// What one run of the campaign keeps of one row.
#[derive(Debug, Clone)]
pub struct RowSample {
    /// The row's label ("EKF + GPS", "EKF + GPS + RTS", "INS only", …).
    pub label: String,
    /// Its scores, with the NEES series ([`RunMetrics::nees`]).
    pub metrics: RunMetrics,
    /// NIS (3 dof) of every accepted GPS update.
    pub nis: Vec<f64>,
}

/// One row of the campaign table.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignRow {
    /// The row's label.
    pub label: String,
    /// Successful runs reduced.
    pub runs: usize,
    /// RMS of the velocity error norm over runs and time (m/s).
    pub velocity_rms: f64,
    /// RMS of the position error norm (m).
    pub position_rms: f64,
    /// RMS of the attitude error angle (deg).
    pub attitude_rms_deg: f64,
    /// Per bias component (gx … az): the median settling time over runs (s); `None` when
    /// at least half of the runs never settle.
    pub bias_settled_median_s: [Option<f64>; 6],
    /// Time average of the ANEES (the mean over runs at each step, averaged over steps).
    pub anees: f64,
    /// The two-sided 95 % bounds of one step's ANEES for the number of runs. (The time
    /// average has none of its own: NEES is correlated in time.)
    pub anees_bounds: (f64, f64),
    /// Fraction of the steps whose ANEES lies inside those bounds.
    pub anees_inside: f64,
    /// NEES values skipped as non-finite (a singular covariance), over all runs and steps.
    pub nees_non_finite: usize,
    /// Per 3-state block (velocity, position, attitude, gyro bias, accelerometer bias):
    /// the mean over runs of its time-averaged NEES (3 for a consistent filter).
    pub block_anees: [f64; 5],
    /// Pooled ANIS over accepted updates (`None` for the unaided INS).
    pub anis: Option<f64>,
    /// Its bounds.
    pub anis_bounds: Option<(f64, f64)>,
    /// GPS fixes gated, over all runs.
    pub rejected: usize,
    /// Median time per IMU step (s).
    pub time_per_step_s: f64,
    /// Median time per GPS update (s).
    pub time_per_update_s: f64,
}

/// A reduced campaign.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    /// Runs asked for.
    pub runs: usize,
    /// Runs that failed (their errors are in [`CampaignReport::failures`]).
    pub failed: usize,
    /// `(seed, error)` of each failed run.
    pub failures: Vec<(u64, String)>,
    /// Threads the campaign ran on.
    pub threads: usize,
    /// Wall time of the whole campaign (s).
    pub wall_time_s: f64,
    /// One row per engine, smoother and the unaided INS, in [`Scenario::compare`]'s order.
    pub rows: Vec<CampaignRow>,
}

/// Why a campaign could not be reduced.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// Every run failed; the first error is given.
    #[error("all {runs} runs failed; the first (seed {seed}): {error}")]
    AllFailed {
        /// Runs asked for.
        runs: usize,
        /// The first failed run's seed.
        seed: u64,
        /// Its error.
        error: String,
    },
    /// A run's rows are not the first successful run's.
    #[error("the run of seed {seed} has the rows [{found}], the first run [{expected}]")]
    Rows {
        /// The run's seed.
        seed: u64,
        /// The first successful run's row labels.
        expected: String,
        /// This run's.
        found: String,
    },
    /// A reducer refused its input.
    #[error("reducing row `{label}`: {source}")]
    Reduce {
        /// The row.
        label: String,
        /// Why.
        source: ReduceError,
    },
}

/// Runs the campaign: `mc.runs` realisations of `scenario` on `flight`, each compared
/// over `engines` (with the smoothers if [`Scenario::smoother`] is on), seeds from
/// `mc.base_seed`. The campaign's outcome depends only on its configuration, not on the
/// number of threads (timings aside).
pub fn run_campaign<O: CampaignObserver + ?Sized>(
    scenario: &Scenario,
    flight: &Trajectory,
    engines: &[EngineKind],
    mc: &MonteCarlo,
    observer: &O,
) -> Result<CampaignReport, CampaignError> {
    let folded = mc.fold_observed(
        observer,
        Sums::default(),
        |run: RunIndex| -> Result<_, CaseError> {
            let s = Scenario {
                seed: run.seed,
                ..scenario.clone()
            };
            let case = s.sense(flight.clone())?;
            let rows = s.compare(&case, engines, &mut ())?;
            Ok(rows
                .into_iter()
                .map(|r| RowSample {
                    nis: r.run.accepted_nis(),
                    label: r.label,
                    metrics: r.metrics,
                })
                .collect::<Vec<_>>())
        },
        |sums, run| match &run.result {
            Err(e) => sums.failures.push((run.run.seed, e.to_string())),
            Ok(rows) => sums.add(run.run.seed, rows),
        },
    );
    let Sums {
        rows,
        failures,
        error,
    } = folded.value;
    if let Some(error) = error {
        return Err(error);
    }
    if rows.is_empty() {
        let (seed, error) = failures.first().cloned().unwrap_or_default();
        return Err(CampaignError::AllFailed {
            runs: mc.runs,
            seed,
            error,
        });
    }
    let rows = rows
        .iter()
        .map(RowSums::reduce)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(CampaignReport {
        runs: mc.runs,
        failed: failures.len(),
        failures,
        threads: folded.threads,
        wall_time_s: folded.wall_time.as_secs_f64(),
        rows,
    })
}

/// The campaign's running state: one [`RowSums`] per row, the failed runs, and the first
/// error that stops the reduction.
#[derive(Debug, Default)]
struct Sums {
    rows: Vec<RowSums>,
    failures: Vec<(u64, String)>,
    error: Option<CampaignError>,
}

impl Sums {
    /// Adds run `seed`'s rows; the first successful run sets the rows' labels and order.
    fn add(&mut self, seed: u64, rows: &[RowSample]) {
        if self.error.is_some() {
            return;
        }
        if self.rows.is_empty() {
            self.rows = rows.iter().map(|r| RowSums::new(&r.label)).collect();
        }
        let labels = |rows: &mut dyn Iterator<Item = &str>| rows.collect::<Vec<_>>().join(", ");
        if rows.len() != self.rows.len()
            || rows.iter().zip(&self.rows).any(|(r, s)| r.label != s.label)
        {
            self.error = Some(CampaignError::Rows {
                seed,
                expected: labels(&mut self.rows.iter().map(|s| s.label.as_str())),
                found: labels(&mut rows.iter().map(|r| r.label.as_str())),
            });
            return;
        }
        for (sums, sample) in self.rows.iter_mut().zip(rows) {
            if let Err(e) = sums.add(sample) {
                self.error = Some(e);
                return;
            }
        }
    }
}

/// One row's sums over the runs added so far, in run order: what its [`CampaignRow`] is
/// reduced from. Its memory is the per-step NEES sums of the common grid and, for the
/// medians, a few values per run.
#[derive(Debug, Clone)]
pub struct RowSums {
    label: String,
    runs: usize,
    /// Σ RMS² of the velocity, position and attitude error norms.
    squares: [f64; 3],
    settled: [Vec<f64>; 6],
    nees: StepSums,
    nis: PooledSums,
    block_nees: [f64; 5],
    rejected: usize,
    step_s: Vec<f64>,
    update_s: Vec<f64>,
}

impl RowSums {
    /// No runs yet of the row `label`.
    pub fn new(label: &str) -> Self {
        Self {
            label: label.to_string(),
            runs: 0,
            squares: [0.0; 3],
            settled: Default::default(),
            nees: StepSums::new(),
            nis: PooledSums::new(),
            block_nees: [0.0; 5],
            rejected: 0,
            step_s: Vec::new(),
            update_s: Vec::new(),
        }
    }

    /// Adds one run's sample of the row.
    ///
    /// Errors: [`CampaignError::Reduce`] for a NEES series on another grid (nothing is
    /// added).
    pub fn add(&mut self, sample: &RowSample) -> Result<(), CampaignError> {
        let m = &sample.metrics;
        self.nees
            .add(&m.nees)
            .map_err(|source| CampaignError::Reduce {
                label: self.label.clone(),
                source,
            })?;
        self.nis.add(&sample.nis);
        let norms = [
            m.velocity.rms_norm(),
            m.position.rms_norm(),
            m.attitude_deg.rms_norm(),
        ];
        for (square, norm) in self.squares.iter_mut().zip(norms) {
            *square += norm.powi(2);
        }
        for (times, t) in self.settled.iter_mut().zip(m.bias_convergence_s) {
            // Never settling sorts last.
            times.push(t.unwrap_or(f64::INFINITY));
        }
        for (sum, b) in self.block_nees.iter_mut().zip(m.block_nees) {
            *sum += b;
        }
        self.rejected += m.rejected;
        self.step_s.push(m.time_per_step_s);
        self.update_s.push(m.time_per_update_s);
        self.runs += 1;
        Ok(())
    }

    /// The row reduced over the runs added.
    ///
    /// Errors: [`CampaignError::Reduce`] when the NEES has no finite value (or no run was
    /// added).
    pub fn reduce(&self) -> Result<CampaignRow, CampaignError> {
        let wrap = |source| CampaignError::Reduce {
            label: self.label.clone(),
            source,
        };
        let n = self.runs.max(1) as f64;
        let anees = self.nees.average(NE, DEFAULT_CONFIDENCE).map_err(wrap)?;
        let anis = match self.nis.average(NZ, DEFAULT_CONFIDENCE) {
            Ok(a) => Some(a),
            // The unaided INS and the smoothers have no innovations of their own.
            Err(ReduceError::NoFiniteSamples { .. }) => None,
            Err(e) => return Err(wrap(e)),
        };
        let bias_settled_median_s = std::array::from_fn(|k| {
            let m = median(&mut self.settled[k].clone());
            m.is_finite().then_some(m)
        });
        Ok(CampaignRow {
            label: self.label.clone(),
            runs: self.runs,
            velocity_rms: (self.squares[0] / n).sqrt(),
            position_rms: (self.squares[1] / n).sqrt(),
            attitude_rms_deg: (self.squares[2] / n).sqrt(),
            bias_settled_median_s,
            anees: anees.time_average,
            anees_bounds: anees.nominal_bounds,
            anees_inside: anees.fraction_inside,
            nees_non_finite: anees.non_finite,
            block_anees: self.block_nees.map(|b| b / n),
            anis: anis.as_ref().map(|a| a.mean),
            anis_bounds: anis.as_ref().map(|a| a.bounds),
            rejected: self.rejected,
            time_per_step_s: median(&mut self.step_s.clone()),
            time_per_update_s: median(&mut self.update_s.clone()),
        })
    }
}

/// Reduces one row over the runs (all samples of the same label), added in order.
pub fn reduce_row(samples: &[&RowSample]) -> Result<CampaignRow, CampaignError> {
    let mut sums = RowSums::new(samples.first().map_or("", |s| s.label.as_str()));
    for sample in samples {
        sums.add(sample)?;
    }
    sums.reduce()
}

/// The median (NaN for no values; NaNs sort last).
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    match values.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// Microseconds with one decimal; "—" for no time (a smoother's row: it neither steps nor
/// updates).
fn micros(seconds: f64) -> String {
    if seconds > 0.0 {
        format!("{:.1}", seconds * 1e6)
    } else {
        "—".into()
    }
}

/// The campaign as a Markdown table: one row per engine / smoother.
pub fn campaign_table(report: &CampaignReport) -> String {
    let header = [
        "run",
        "pos RMS (m)",
        "vel RMS (m/s)",
        "att RMS (°)",
        "bias settled g x/y/z (s)",
        "bias settled a x/y/z (s)",
        "ANEES: time avg [per-step 95% bounds] (% steps in)",
        "block ANEES v/p/θ/bg/ba",
        "ANIS [95% bounds]",
        "gated",
        "µs / IMU step",
        "µs / GPS update",
    ];
    let settled = |c: &[Option<f64>]| {
        c.iter()
            .map(|t| t.map_or("—".to_string(), |t| format!("{t:.0}")))
            .collect::<Vec<_>>()
            .join("/")
    };
    let rows: Vec<Vec<String>> = report
        .rows
        .iter()
        .map(|r| {
            vec![
                r.label.clone(),
                format!("{:.2}", r.position_rms),
                format!("{:.3}", r.velocity_rms),
                format!("{:.2}", r.attitude_rms_deg),
                settled(&r.bias_settled_median_s[..3]),
                settled(&r.bias_settled_median_s[3..]),
                format!(
                    "{:.2} [{:.2}, {:.2}] ({:.0}%)",
                    r.anees,
                    r.anees_bounds.0,
                    r.anees_bounds.1,
                    100.0 * r.anees_inside
                ),
                r.block_anees
                    .iter()
                    .map(|b| format!("{b:.1}"))
                    .collect::<Vec<_>>()
                    .join("/"),
                match (r.anis, r.anis_bounds) {
                    (Some(a), Some((lo, hi))) => format!("{a:.2} [{lo:.2}, {hi:.2}]"),
                    _ => "—".into(),
                },
                r.rejected.to_string(),
                micros(r.time_per_step_s),
                micros(r.time_per_update_s),
            ]
        })
        .collect();
    let mut out = markdown_table(&header, &rows);
    for r in report.rows.iter().filter(|r| r.nees_non_finite > 0) {
        out += &format!(
            "\n{}: {} NEES values skipped (singular covariance)",
            r.label, r.nees_non_finite
        );
    }
    out
}

/// [`reduce_row`] against values worked out by hand for three made-up runs.
#[cfg(test)]
mod tests {
    use super::*;
    use crate::rd08::metrics::BlockSummary;
    use nalgebra::Vector3;

    fn block(rms_norm: f64) -> BlockSummary {
        BlockSummary {
            rms: Vector3::new(rms_norm, 0.0, 0.0),
            last: Vector3::zeros(),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn sample(
        velocity: f64,
        position: f64,
        settled: [Option<f64>; 3],
        nees: [f64; 2],
        block_nees: f64,
        nis: &[f64],
        rejected: usize,
        step_s: f64,
    ) -> RowSample {
        let metrics = RunMetrics {
            velocity: block(velocity),
            position: block(position),
            attitude_deg: block(0.0),
            gyro_bias: block(0.0),
            accel_bias: block(0.0),
            bias_convergence_s: [settled[0], settled[1], settled[2], None, None, None],
            mean_nees: 0.0,
            nees_singular: 0,
            nees: nees.to_vec(),
            block_nees: [block_nees; 5],
            nees_in_bounds: 0.0,
            mean_nis: None,
            nis_bounds: None,
            rejected,
            wall_time_s: 0.0,
            time_per_step_s: step_s,
            time_per_update_s: 0.0,
        };
        RowSample {
            label: "EKF + GPS".into(),
            metrics,
            nis: nis.to_vec(),
        }
    }

    #[test]
    fn a_row_reduced_by_hand() {
        let samples = [
            sample(
                1.0,
                3.0,
                [Some(10.0), None, Some(5.0)],
                [10.0, 20.0],
                3.0,
                &[2.0, 4.0],
                1,
                1e-6,
            ),
            sample(
                2.0,
                4.0,
                [None, None, Some(7.0)],
                [20.0, 20.0],
                6.0,
                &[3.0],
                2,
                3e-6,
            ),
            sample(
                2.0,
                0.0,
                [Some(30.0), Some(1.0), Some(9.0)],
                [30.0, 20.0],
                9.0,
                &[],
                0,
                2e-6,
            ),
        ];
        let row = reduce_row(&samples.iter().collect::<Vec<_>>()).unwrap();
        assert_eq!((row.label.as_str(), row.runs), ("EKF + GPS", 3));
        // RMS over runs of each run's RMS norm: √((1 + 4 + 4) / 3), √((9 + 16 + 0) / 3).
        assert!((row.velocity_rms - 3f64.sqrt()).abs() < 1e-12);
        assert!((row.position_rms - (25.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(row.attitude_rms_deg, 0.0);
        // Medians with "never" sorting last: {10, 30, ∞} → 30; {1, ∞, ∞} → never; {5, 7, 9} → 7.
        assert_eq!(
            row.bias_settled_median_s[..3],
            [Some(30.0), None, Some(7.0)]
        );
        assert_eq!(row.bias_settled_median_s[3..], [None; 3]);
        // ANEES per step: (10 + 20 + 30) / 3 = 20 and 20; time average 20.
        assert!((row.anees - 20.0).abs() < 1e-12);
        assert_eq!(
            row.anees_inside, 1.0,
            "20 lies in one step's bounds for 3 runs"
        );
        assert_eq!(row.nees_non_finite, 0);
        assert!(row.block_anees.iter().all(|&b| (b - 6.0).abs() < 1e-12));
        // Pooled over every accepted update: (2 + 4 + 3) / 3.
        assert!((row.anis.unwrap() - 3.0).abs() < 1e-12);
        assert_eq!(row.rejected, 3);
        assert_eq!(row.time_per_step_s, 2e-6);
    }

    #[test]
    fn the_median_of_even_odd_and_no_values() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }
}
