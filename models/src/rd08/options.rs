//! The command-line options of an RD-08 engine comparison, one type for both front ends:
//! the `rd08` example (which simulates the flight first) and `fusekit compare` (which reads
//! logs), so that a flag means the same in each and both run [`Scenario::compare`].
//!
//! Each option left out keeps the scenario's value (its config file, else the paper's).

use clap::{Args, ValueEnum};
use fusekit::engine::SigmaPoints;
use fusekit::EngineKind;

use crate::ins::NE;
use crate::rd08::{Scenario, ScenarioError};
use crate::sensors::BiasModel;

/// The engines and the scenario overrides of a comparison.
#[derive(Args, Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct CompareOptions {
    /// Engines, comma-separated, each once: ekf (the paper's additive 16-state EKF), eskf
    /// (error-state EKF, multiplicative quaternion), ukf (unscented, on the 15-dim tangent
    /// space), iekf and ieskf (the two EKFs with iterated updates), srukf (square-root
    /// UKF), pf (bootstrap particle filter, `[particle]` in the scenario; no smoother). The
    /// first is the scenario's engine and also runs unaided.
    #[arg(
        long,
        alias = "engine",
        value_delimiter = ',',
        default_value = "ekf,eskf,ukf"
    )]
    pub engines: Vec<EngineKind>,
    /// Also run each engine's fixed-interval smoother (RTS for the EKFs, unscented RTS for
    /// the UKF).
    #[arg(long)]
    pub smooth: bool,
    /// Also smooth the flight by Gauss–Newton (the iterated smoother: the batch MAP
    /// trajectory), from the first engine's estimate at the flight's start; its row is
    /// "GPS + IEKS" [scenario default: `[iterated_smoother]` if the file has one].
    #[arg(long)]
    pub iterated: bool,
    /// Also run each engine (but pf) smoothed with this fixed lag (s): at every step the
    /// estimate given the fixes up to a lag later, the real-time smoother's; its rows are
    /// "EKF + GPS + FL 2 s" [scenario default: `fixed_lag_s`].
    #[arg(long, value_name = "SECONDS")]
    pub fixed_lag: Option<f64>,
    /// Also fly each engine as the two modes of a boost/coast IMM (the accelerometer's σ
    /// and 30× it, leaving the boost at 0.3/s); its rows are "EKF + GPS + IMM", the boost
    /// mode's probability beneath the table [scenario default: `[imm]` if the file has one].
    #[arg(long)]
    pub imm: bool,
    /// Which process-noise variant of eq. 29 the filters use [scenario default: consistent].
    #[arg(long, value_enum)]
    pub q: Option<QChoice>,
    /// The initial estimate [scenario default: paper]. `drawn` is what a consistency
    /// (ANEES) study assumes, but Table 3's P₀ is harsh (σ_λ = 0.04 rad is 255 km): use it
    /// with `--pad`.
    #[arg(long, value_enum)]
    pub init: Option<InitChoice>,
    /// The UKF's sigma-point rule [scenario default: merwe].
    #[arg(long, value_enum)]
    pub sigma_points: Option<SigmaChoice>,
    /// Seconds on the pad before ignition, with zero-velocity, zero-rate and survey
    /// pseudo-measurements (0: the paper's cold start at ignition) [scenario default: 0].
    /// On logs, the IMU must be at rest that long before the truth starts.
    #[arg(long)]
    pub pad: Option<f64>,
    /// 1σ of the rail-attitude survey fused on the pad (deg; 0: none) [scenario default: 1].
    #[arg(long)]
    pub pad_attitude_sigma: Option<f64>,
    /// Fuse no zero-rate pseudo-measurement on the pad.
    #[arg(long)]
    pub no_zero_rate: bool,
    /// Skip the PNG figures.
    #[arg(long)]
    pub no_plots: bool,
}

/// Options that cannot run: an engine list that is empty or names one twice, or a scenario
/// the options made invalid.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OptionsError {
    /// The engine list.
    #[error("--engines: {0}")]
    Engines(String),
    /// The scenario after the options.
    #[error("after the command-line options: {0}")]
    Scenario(#[from] ScenarioError),
}

impl CompareOptions {
    /// The engines to compare: an error if none is given or one is given twice.
    pub fn engines(&self) -> Result<&[EngineKind], OptionsError> {
        let engines = &self.engines;
        if engines.is_empty() {
            return Err(OptionsError::Engines("give at least one engine".into()));
        }
        for (k, e) in engines.iter().enumerate() {
            if let Some(first) = engines[..k].iter().position(|x| x == e) {
                return Err(OptionsError::Engines(format!(
                    "{e} is given twice (entries {} and {})",
                    first + 1,
                    k + 1
                )));
            }
        }
        Ok(engines)
    }

    /// Applies the options to `scenario` (the first engine becomes its engine) and checks
    /// the result as a whole.
    pub fn apply(&self, scenario: &mut Scenario) -> Result<(), OptionsError> {
        scenario.engine = self.engines()?[0];
        scenario.smoother |= self.smooth;
        if self.iterated && scenario.iterated_smoother.is_none() {
            scenario.iterated_smoother = Some(fusekit::run::IteratedSmoothing::default());
        }
        scenario.pad.zero_rate &= !self.no_zero_rate;
        if let Some(q) = self.q {
            scenario.q_variant = q.variant();
        }
        if let Some(init) = self.init {
            scenario.initial_error = init.estimate();
        }
        if let Some(rule) = self.sigma_points {
            scenario.sigma_points = rule.points();
        }
        if self.imm && scenario.imm.is_none() {
            scenario.imm = Some(crate::rd08::imm::ImmModes::default());
        }
        if let Some(lag) = self.fixed_lag {
            scenario.fixed_lag_s = Some(lag);
        }
        if let Some(s) = self.pad {
            scenario.pad.duration_s = s;
        }
        if let Some(deg) = self.pad_attitude_sigma {
            scenario.pad.attitude_sigma_deg = deg;
        }
        Ok(scenario.validate()?)
    }
}

/// `--q`: the process-noise scaling of eq. 29.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum QChoice {
    /// Q = C W Cᵀ ΔT² (consistent with per-sample IMU variances; erratum 3).
    Consistent,
    /// Q = C W Cᵀ ΔT (the paper's eq. 29 as printed).
    Literal,
}

impl QChoice {
    /// The scenario's variant.
    pub fn variant(self) -> crate::rd08::QVariant {
        match self {
            QChoice::Consistent => crate::rd08::QVariant::Consistent,
            QChoice::Literal => crate::rd08::QVariant::Literal,
        }
    }
}

/// `--init`: how the initial estimate is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum InitChoice {
    /// Navigation states from the truth, biases zero (the paper's start).
    Paper,
    /// Every state drawn from N(x₀, P₀) with the run's seed (what a consistency test needs).
    Drawn,
    /// The true state.
    Truth,
}

impl InitChoice {
    /// The scenario's strategy.
    pub fn estimate(self) -> crate::rd08::InitialEstimate {
        use crate::rd08::InitialEstimate;
        match self {
            InitChoice::Paper => InitialEstimate::Paper,
            InitChoice::Drawn => InitialEstimate::DrawnFromP0,
            InitChoice::Truth => InitialEstimate::Truth,
        }
    }
}

/// `--sigma-points`: the UKF's rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SigmaChoice {
    /// Van der Merwe's scaled points (α = 1, β = 2, κ = 0).
    Merwe,
    /// Julier's points with κ = 3 − D (D = 15, the INS tangent dimension).
    Julier,
    /// The spherical cubature rule.
    Cubature,
}

impl SigmaChoice {
    /// The rule on the INS's tangent space.
    pub fn points(self) -> SigmaPoints {
        match self {
            SigmaChoice::Merwe => SigmaPoints::default(),
            SigmaChoice::Julier => SigmaPoints::Julier {
                kappa: 3.0 - NE as f64,
            },
            SigmaChoice::Cubature => SigmaPoints::Cubature,
        }
    }
}

/// `--biases`: how a simulation draws the true sensor biases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BiasChoice {
    /// +5σ on every axis (the paper).
    Paper,
    /// Drawn per run from N(0, (5σ)²) with the run's seed.
    Random,
}

impl BiasChoice {
    /// The sensors' bias model.
    pub fn model(self) -> BiasModel {
        match self {
            BiasChoice::Paper => BiasModel::PlusSigmaMultiple,
            BiasChoice::Random => BiasModel::Random,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        options: CompareOptions,
    }

    fn parse(args: &[&str]) -> Result<CompareOptions, String> {
        Cli::try_parse_from(std::iter::once("test").chain(args.iter().copied()))
            .map(|c| c.options)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn every_option_reaches_the_scenario() {
        let options = parse(&[
            "--engines",
            "ukf,ekf",
            "--smooth",
            "--iterated",
            "--q",
            "literal",
            "--init",
            "drawn",
            "--sigma-points",
            "julier",
            "--pad",
            "30",
            "--pad-attitude-sigma",
            "0.5",
            "--no-zero-rate",
            "--fixed-lag",
            "1.5",
            "--imm",
        ])
        .unwrap();
        let mut s = Scenario::default();
        options.apply(&mut s).unwrap();
        assert_eq!(s.engine, EngineKind::Ukf);
        assert!(s.smoother);
        assert_eq!(
            s.iterated_smoother,
            Some(fusekit::run::IteratedSmoothing::default())
        );
        assert_eq!(s.q_variant, crate::rd08::QVariant::Literal);
        assert_eq!(s.initial_error, crate::rd08::InitialEstimate::DrawnFromP0);
        assert_eq!(s.sigma_points, SigmaPoints::Julier { kappa: -12.0 });
        assert_eq!((s.pad.duration_s, s.pad.attitude_sigma_deg), (30.0, 0.5));
        assert!(!s.pad.zero_rate);
        assert_eq!(s.fixed_lag_s, Some(1.5));
        assert_eq!(s.imm, Some(crate::rd08::imm::ImmModes::default()));
    }

    #[test]
    fn options_left_out_keep_the_scenario() {
        let base = Scenario::default()
            .with_q_variant(crate::rd08::QVariant::Literal)
            .with_smoother(true)
            .with_iterated_smoother(Some(
                fusekit::run::IteratedSmoothing::default().with_tolerance(0.5),
            ))
            .with_imm(Some(
                crate::rd08::imm::ImmModes::default().with_boost_scale(10.0),
            ));
        let mut s = base.clone();
        parse(&[]).unwrap().apply(&mut s).unwrap();
        assert_eq!(s, base);
        // `--iterated` and `--imm` keep the file's settings.
        let mut s = base.clone();
        parse(&["--iterated", "--imm"])
            .unwrap()
            .apply(&mut s)
            .unwrap();
        assert_eq!(s, base);
    }

    #[test]
    fn bad_engine_lists_and_values_are_errors() {
        let names: Vec<&str> = EngineKind::ALL.iter().map(|e| e.name()).collect();
        let unknown = format!("unknown engine \"\": expected one of {}", names.join(", "));
        for (args, message) in [
            (
                &["--engines", "ekf,ekf"][..],
                "ekf is given twice (entries 1 and 2)",
            ),
            (&["--engines", ""][..], unknown.as_str()),
            (
                &["--pad=-1"][..],
                "after the command-line options: scenario: pad.duration_s",
            ),
        ] {
            let e = parse(args)
                .and_then(|o| o.apply(&mut Scenario::default()).map_err(|e| e.to_string()))
                .unwrap_err();
            assert!(e.contains(message), "{args:?}: {e}");
        }
        let none = CompareOptions {
            engines: vec![],
            ..parse(&[]).unwrap()
        };
        let e = none.apply(&mut Scenario::default()).unwrap_err();
        assert_eq!(e.to_string(), "--engines: give at least one engine");
    }
}
