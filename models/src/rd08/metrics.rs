//! Errors of an INS run against truth: RMS and final errors per block, bias-convergence
//! times, NEES and NIS with their χ² bounds.

use fusekit::manifold::{quat_conj, quat_log, quat_mul};
use fusekit::stats::{chi2_mean_bounds, chi2_quantile, nees};
use fusekit::StateSpace;
use nalgebra::{SVector, Vector3};
use serde::Serialize;

use crate::ins::{
    position_error_ned, quaternion, InsSpace, ACCEL_BIAS, GYRO_BIAS, NE, NX, POS, VEL,
};
use crate::rd08::record::{Estimate, FilterRun};

/// Estimate-minus-truth errors at one time, in engineering units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StateError {
    /// Time (s).
    pub t: f64,
    /// Velocity error N, E, D (m/s).
    pub velocity: Vector3<f64>,
    /// Position error north, east, down (m).
    pub position: Vector3<f64>,
    /// Attitude error: rotation vector from truth to estimate, body axes (deg).
    pub attitude_deg: Vector3<f64>,
    /// Gyro-bias error (rad/s).
    pub gyro_bias: Vector3<f64>,
    /// Accelerometer-bias error (m/s²).
    pub accel_bias: Vector3<f64>,
}

/// The errors of estimate `e` against true state `truth`.
pub fn state_error(e: &Estimate, truth: &SVector<f64, NX>) -> StateError {
    let x = &e.x;
    let block = |v: &SVector<f64, NX>, at: usize| Vector3::new(v[at], v[at + 1], v[at + 2]);
    let dq = quat_mul(&quat_conj(&quaternion(truth)), &quaternion(x));
    StateError {
        t: e.t,
        velocity: block(x, VEL) - block(truth, VEL),
        position: position_error_ned(&block(x, POS), &block(truth, POS)),
        attitude_deg: quat_log(&dq).map(f64::to_degrees),
        gyro_bias: block(x, GYRO_BIAS) - block(truth, GYRO_BIAS),
        accel_bias: block(x, ACCEL_BIAS) - block(truth, ACCEL_BIAS),
    }
}

/// The NEES (15 dof) of every estimate of `run` against `truth` (same grid), NaN where the
/// covariance is singular; and the time average of each 3-state block's own NEES
/// (velocity, position, attitude, gyro bias, accelerometer bias; 3 dof each, over the
/// finite values): a block near 3 with a full NEES far above 15 puts the excess in the
/// cross-covariances.
pub fn nees_series(run: &FilterRun, truth: &[SVector<f64, NX>]) -> (Vec<f64>, [f64; 5]) {
    let (mut sums, mut counts) = ([0.0; 5], [0usize; 5]);
    let full = run
        .estimates
        .iter()
        .zip(truth)
        .map(|(e, x)| {
            let tangent: SVector<f64, NE> = InsSpace::default().minus(x, &e.x);
            for b in 0..5 {
                let d = tangent.fixed_rows::<3>(3 * b).into_owned();
                let p = e.p.fixed_view::<3, 3>(3 * b, 3 * b).into_owned();
                if let Some(v) = nees(&d, &p) {
                    sums[b] += v;
                    counts[b] += 1;
                }
            }
            nees(&tangent, &e.p).unwrap_or(f64::NAN)
        })
        .collect();
    let blocks = std::array::from_fn(|b| sums[b] / counts[b] as f64);
    (full, blocks)
}

/// RMS (over time) and final value of each error component.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BlockSummary {
    /// RMS of each component.
    pub rms: Vector3<f64>,
    /// Final value of each component.
    pub last: Vector3<f64>,
}

impl BlockSummary {
    fn of(values: impl Iterator<Item = Vector3<f64>>) -> Self {
        let (mut sum, mut n, mut last) = (Vector3::zeros(), 0usize, Vector3::zeros());
        for v in values {
            sum += v.component_mul(&v);
            last = v;
            n += 1;
        }
        Self {
            rms: (sum / n.max(1) as f64).map(f64::sqrt),
            last,
        }
    }

    /// RMS of the error vector's norm: `sqrt(Σ rms_i²)`.
    pub fn rms_norm(&self) -> f64 {
        self.rms.norm()
    }
}

/// Everything the RD-08 table reports for one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunMetrics {
    /// Velocity errors (m/s).
    pub velocity: BlockSummary,
    /// Position errors north, east, down (m).
    pub position: BlockSummary,
    /// Attitude errors (deg).
    pub attitude_deg: BlockSummary,
    /// Gyro-bias errors (rad/s).
    pub gyro_bias: BlockSummary,
    /// Accelerometer-bias errors (m/s²).
    pub accel_bias: BlockSummary,
    /// Per bias component (gx, gy, gz, ax, ay, az): the time after which its error stays
    /// within 25 % of the true bias magnitude, or `None` if it never settles.
    pub bias_convergence_s: [Option<f64>; 6],
    /// Time-averaged NEES (15 dof) over the steps where `P` was positive definite (NaN if
    /// none was).
    pub mean_nees: f64,
    /// Steps where `P` was singular (a particle cloud collapsed onto one point), which have
    /// no NEES: left out of [`RunMetrics::mean_nees`], counted outside the band.
    pub nees_singular: usize,
    /// NEES (15 dof) at every estimate, NaN where P was singular: [`nees_series`] (what a
    /// campaign's ANEES averages over runs; not serialised).
    #[serde(skip)]
    pub nees: Vec<f64>,
    /// Time-averaged NEES of each 3-state block (velocity, position, attitude, gyro bias,
    /// accelerometer bias; 3 dof each): [`nees_series`].
    pub block_nees: [f64; 5],
    /// Fraction of all steps whose NEES lies inside the two-sided 95 % χ²(15) interval.
    pub nees_in_bounds: f64,
    /// Mean NIS over accepted GPS updates (3 dof), if any.
    pub mean_nis: Option<f64>,
    /// Two-sided 95 % bounds of the mean NIS for that many updates.
    pub nis_bounds: Option<(f64, f64)>,
    /// GPS fixes rejected by the gate.
    pub rejected: usize,
    /// Filter wall time (s).
    pub wall_time_s: f64,
    /// Wall time per IMU step (s): predicts only.
    pub time_per_step_s: f64,
    /// Wall time per GPS update (s): the update alone, without the predict to its stamp.
    pub time_per_update_s: f64,
}

/// Computes [`RunMetrics`] of `run` against `truth` (true 16-states on the same time grid
/// as the estimates) with true biases `bias_magnitude` (gx..az) for the convergence test.
pub fn run_metrics(
    run: &FilterRun,
    truth: &[SVector<f64, NX>],
    bias_magnitude: [f64; 6],
) -> RunMetrics {
    let errors: Vec<StateError> = run
        .estimates
        .iter()
        .zip(truth)
        .map(|(e, x)| state_error(e, x))
        .collect();
    let bias_convergence_s = std::array::from_fn(|k| {
        let value = |e: &StateError| {
            if k < 3 {
                e.gyro_bias[k]
            } else {
                e.accel_bias[k - 3]
            }
        };
        let tol = 0.25 * bias_magnitude[k].abs();
        // The last time the error was outside the band; converged just after it.
        match errors.iter().rposition(|e| value(e).abs() > tol) {
            None => errors.first().map(|e| e.t),
            Some(i) if i + 1 < errors.len() => Some(errors[i + 1].t),
            Some(_) => None,
        }
    });
    let (lo, hi) = (chi2_quantile(0.025, NE), chi2_quantile(0.975, NE));
    // Computed once here: the campaign reuses the series.
    let (series, block_nees) = nees_series(run, truth);
    let nees: Vec<f64> = series.iter().copied().filter(|v| !v.is_nan()).collect();
    let accepted = run.accepted_nis();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    // No defined step: no mean (NaN), not a perfect 0.
    let mean_nees = if nees.is_empty() {
        f64::NAN
    } else {
        mean(&nees)
    };
    RunMetrics {
        velocity: BlockSummary::of(errors.iter().map(|e| e.velocity)),
        position: BlockSummary::of(errors.iter().map(|e| e.position)),
        attitude_deg: BlockSummary::of(errors.iter().map(|e| e.attitude_deg)),
        gyro_bias: BlockSummary::of(errors.iter().map(|e| e.gyro_bias)),
        accel_bias: BlockSummary::of(errors.iter().map(|e| e.accel_bias)),
        bias_convergence_s,
        mean_nees,
        nees_singular: series.len() - nees.len(),
        nees_in_bounds: nees.iter().filter(|n| (lo..=hi).contains(*n)).count() as f64
            / series.len().max(1) as f64,
        nees: series,
        block_nees,
        mean_nis: (!accepted.is_empty()).then(|| mean(&accepted)),
        nis_bounds: (!accepted.is_empty()).then(|| chi2_mean_bounds(0.95, 3, accepted.len())),
        rejected: run.rejected(),
        wall_time_s: run.wall_time_s,
        time_per_step_s: run.predict_time_s / run.steps.max(1) as f64,
        time_per_update_s: run.update_time_s / run.innovations.len().max(1) as f64,
    }
}

/// The metrics against values worked out by hand on a few made-up estimates.
#[cfg(test)]
mod tests {
    use super::*;
    use fusekit::Innovation;
    use nalgebra::{Matrix3, SMatrix};

    /// A true state at rest on the equator at 100 m, level, with the given biases.
    fn truth(gyro_bias: [f64; 3]) -> SVector<f64, NX> {
        let mut x = SVector::<f64, NX>::zeros();
        x[POS + 2] = 100.0;
        x[6] = 1.0;
        for k in 0..3 {
            x[GYRO_BIAS + k] = gyro_bias[k];
        }
        x
    }

    fn estimate(t: f64, x: SVector<f64, NX>, sigma2: f64) -> Estimate {
        Estimate {
            t,
            x,
            p: SMatrix::<f64, NE, NE>::identity() * sigma2,
        }
    }

    fn innovation(nis: f64, accepted: bool) -> Innovation<3> {
        Innovation {
            t: 0.0,
            residual: Vector3::zeros(),
            covariance: Matrix3::identity(),
            nis,
            accepted,
            iterations: 1,
        }
    }

    /// Velocity errors (3, 0, 0) then (−4, 0, 0) m/s: RMS √((9 + 16)/2) = √12.5, final −4;
    /// the height 2 m too high: down −2 m; a 10° yaw error: attitude (0, 0, 10)°.
    #[test]
    fn rms_and_final_errors_by_hand() {
        let x0 = truth([0.0; 3]);
        let mut a = x0;
        a[VEL] = 3.0;
        let mut b = x0;
        b[VEL] = -4.0;
        b[POS + 2] = 102.0;
        let half = 5f64.to_radians();
        b[6] = half.cos();
        b[9] = half.sin();
        let run = FilterRun {
            estimates: vec![estimate(0.0, a, 1.0), estimate(1.0, b, 1.0)],
            ..FilterRun::default()
        };
        let m = run_metrics(&run, &[x0, x0], [1.0; 6]);
        assert!((m.velocity.rms[0] - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(m.velocity.last, Vector3::new(-4.0, 0.0, 0.0));
        assert!(
            (m.position.last[2] + 2.0).abs() < 1e-12,
            "{}",
            m.position.last
        );
        assert!((m.position.rms[2] - 2f64.sqrt()).abs() < 1e-12);
        assert!((m.attitude_deg.last - Vector3::new(0.0, 0.0, 10.0)).norm() < 1e-9);
        assert!((m.velocity.rms_norm() - 12.5f64.sqrt()).abs() < 1e-12);
    }

    /// True gyro bias 1 rad/s on every axis, band 0.25. x: errors 1, 0.5, 0.2, 0.1 — last
    /// outside at t = 1, settled at t = 2; y: always 0.1, settled from the start (t = 0);
    /// z: outside at the last sample, never settled.
    #[test]
    fn bias_settling_times_by_hand() {
        let x0 = truth([1.0; 3]);
        let errors = [
            [1.0, 0.1, 0.1],
            [0.5, 0.1, 0.1],
            [0.2, 0.1, 0.1],
            [0.1, 0.1, 0.3],
        ];
        let estimates = errors
            .iter()
            .enumerate()
            .map(|(k, e)| {
                let mut x = x0;
                for (axis, v) in e.iter().enumerate() {
                    x[GYRO_BIAS + axis] += v;
                }
                estimate(k as f64, x, 1.0)
            })
            .collect();
        let run = FilterRun {
            estimates,
            ..FilterRun::default()
        };
        let m = run_metrics(&run, &[x0; 4], [1.0; 6]);
        assert_eq!(m.bias_convergence_s[..3], [Some(2.0), Some(0.0), None]);
        // The accelerometer biases are exact from the start.
        assert_eq!(m.bias_convergence_s[3..], [Some(0.0); 3]);
    }

    /// P = 0.4 I with a velocity error of (2, 0, 0): NEES 4/0.4 = 10, inside χ²(15)'s 95 %
    /// interval [6.26, 27.49]; then P = 0 (a collapsed particle cloud): no NEES. The mean is
    /// the one defined step's, the singular step is counted and lies outside the band.
    #[test]
    fn a_singular_covariance_is_counted_not_averaged() {
        let x0 = truth([0.0; 3]);
        let mut a = x0;
        a[VEL] = 2.0;
        let run = FilterRun {
            estimates: vec![estimate(0.0, a, 0.4), estimate(1.0, a, 0.0)],
            ..FilterRun::default()
        };
        let m = run_metrics(&run, &[x0, x0], [1.0; 6]);
        assert!(m.nees[1].is_nan(), "{:?}", m.nees);
        assert!((m.mean_nees - 10.0).abs() < 1e-9, "{}", m.mean_nees);
        assert_eq!(m.nees_singular, 1);
        assert_eq!(m.nees_in_bounds, 0.5);
        // No defined step: no mean, rather than a perfect 0.
        let run = FilterRun {
            estimates: vec![estimate(0.0, a, 0.0), estimate(1.0, a, 0.0)],
            ..FilterRun::default()
        };
        let m = run_metrics(&run, &[x0, x0], [1.0; 6]);
        assert!(
            m.mean_nees.is_nan() && m.nees_singular == 2,
            "{}",
            m.mean_nees
        );
    }

    /// P = 4 I. A velocity error of (2, 0, 0) gives NEES 4/4 = 1 in full and in the
    /// velocity block, a zero error 0: mean NEES 0.5, velocity block 0.5, the others 0, no
    /// step inside χ²(15)'s 95 % interval [6.26, 27.49]. NIS: mean of the accepted 2 and 4.
    #[test]
    fn nees_and_nis_by_hand() {
        let x0 = truth([0.0; 3]);
        let mut a = x0;
        a[VEL] = 2.0;
        let run = FilterRun {
            estimates: vec![estimate(0.0, a, 4.0), estimate(1.0, x0, 4.0)],
            innovations: vec![
                innovation(2.0, true),
                innovation(50.0, false),
                innovation(4.0, true),
            ],
            ..FilterRun::default()
        };
        let m = run_metrics(&run, &[x0, x0], [1.0; 6]);
        assert!(
            (m.nees[0] - 1.0).abs() < 1e-12 && m.nees[1] == 0.0,
            "{:?}",
            m.nees
        );
        assert!((m.mean_nees - 0.5).abs() < 1e-12);
        assert!((m.block_nees[0] - 0.5).abs() < 1e-12);
        assert!(
            m.block_nees[1..].iter().all(|&b| b.abs() < 1e-12),
            "{:?}",
            m.block_nees
        );
        assert_eq!(m.nees_in_bounds, 0.0);
        assert_eq!(m.mean_nis, Some(3.0));
        assert_eq!(m.rejected, 1);
        // The mean of two χ²₃ values is χ²₆ / 2: tables give 1.2373 / 2 and 14.4494 / 2.
        let (lo, hi) = m.nis_bounds.unwrap();
        assert!(
            (lo - 0.61867).abs() < 1e-4 && (hi - 7.2247).abs() < 1e-4,
            "({lo}, {hi})"
        );
    }
}
