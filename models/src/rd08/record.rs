//! What an RD-08 filter run produced: the estimates on the IMU grid, the GPS innovations,
//! the timings, the pad alignment's report, the smoothed pass.

use fusekit::run::Stop;
use fusekit::Innovation;

use crate::ins::{NE, NX, NZ};
use crate::rd08::pad::PadReport;

/// One recorded estimate of the INS: the 16-state and its 15×15 tangent covariance.
pub type Estimate = fusekit::run::Estimate<NX, NE>;

/// What a filter run produced.
#[derive(Debug, Clone, Default)]
pub struct FilterRun {
    /// The estimate after each IMU step (and the initial one), on the IMU time grid.
    pub estimates: Vec<Estimate>,
    /// Every GPS innovation, accepted or gated.
    pub innovations: Vec<Innovation<NZ>>,
    /// Wall time spent inside the filter's predict and update calls (s); recording the
    /// estimates is not counted.
    pub wall_time_s: f64,
    /// Of it, in predicts (IMU steps, and the partial steps to a GPS fix's stamp).
    pub predict_time_s: f64,
    /// Of it, in GPS updates.
    pub update_time_s: f64,
    /// IMU steps taken.
    pub steps: usize,
    /// What the pad alignment did before ignition (zeros without one).
    pub pad: PadReport,
    /// GPS fixes of the log stamped before the flight phase, during a pad wait: not fused
    /// (the pad's position comes from its survey).
    pub gps_unused: usize,
    /// The smoothed estimates on the same grid as `estimates`, if the smoother ran.
    pub smoothed: Option<Vec<Estimate>>,
    /// Wall time of the smoothing pass (s).
    pub smooth_time_s: f64,
    /// How the iterated smoother converged, for its run ([`crate::rd08::flight::iterated_flight`]).
    pub iterated: Option<IteratedReport>,
}

/// How the iterated smoother's Gauss–Newton went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IteratedReport {
    /// Gauss–Newton steps taken.
    pub iterations: usize,
    /// Filter passes run, rejected trial steps included.
    pub passes: u32,
    /// The MAP cost at dead reckoning and at the result.
    pub cost: (f64, f64),
    /// Why it stopped.
    pub stop: Stop,
}

impl FilterRun {
    /// The smoothed pass as a run of its own, for scoring and plotting like any run: no
    /// innovations of its own (its NIS would be the filter's), its wall time the
    /// smoother's.
    pub fn smoothed_run(&self) -> Option<FilterRun> {
        let estimates = self.smoothed.clone()?;
        Some(FilterRun {
            estimates,
            innovations: Vec::new(),
            wall_time_s: self.smooth_time_s,
            predict_time_s: 0.0,
            update_time_s: 0.0,
            steps: self.steps,
            pad: self.pad,
            gps_unused: self.gps_unused,
            smoothed: None,
            smooth_time_s: 0.0,
            iterated: None,
        })
    }

    /// GPS fixes rejected by the gate.
    pub fn rejected(&self) -> usize {
        self.innovations.iter().filter(|i| !i.accepted).count()
    }

    /// The NIS of every accepted GPS update, in order.
    pub fn accepted_nis(&self) -> Vec<f64> {
        self.innovations
            .iter()
            .filter(|i| i.accepted)
            .map(|i| i.nis)
            .collect()
    }
}

/// The label of the unaided run of a comparison.
pub const UNAIDED_LABEL: &str = "INS only";
