//! The rocket's boost and coast as the two modes of an IMM ([`fusekit::engine::Imm`]): the
//! scenario's engine twice — with the accelerometer's σ (coast) and with it inflated for
//! the burn (boost), where the IMU model's own error (samples held over each interval miss
//! the thrust curve's kinks) is far above the sensor's noise — under a Markov chain that
//! leaves the boost at a given rate, weighed by the GPS innovations (Bar-Shalom, Li &
//! Kirubarajan, *Estimation with Applications to Tracking and Navigation*, §11.6).

use fusekit::engine::{Imm, ModeProbabilities};
use fusekit::{EngineKind, Filter, ProcessNoise};
use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::ins::{InsSpace, NE, NU, NX};
use crate::rd08::case::CaseError;
use crate::rd08::config::{InsEngine, Scenario};
use crate::rd08::flight::{aided_label, fly_flight_phase, on_the_pad, FlightData, FlightObserver};
use crate::rd08::pad::PadReport;
use crate::rd08::record::FilterRun;

/// The boost/coast IMM's settings (`[imm]` in a scenario file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct ImmModes {
    /// The boost mode's accelerometer σ as a multiple of the sensor's (the coast mode's).
    pub boost_scale: f64,
    /// The rate of leaving the boost for the coast (1/s): the burn's expected length is its
    /// inverse.
    pub boost_exit_rate: f64,
    /// The rate of leaving the coast for the boost (1/s).
    pub coast_exit_rate: f64,
}

impl Default for ImmModes {
    /// σ × 30 in the boost, left at 0.3/s (the 4.9 s burn is over by ≈ 3 s in
    /// expectation), re-entered at 10⁻³/s.
    fn default() -> Self {
        Self {
            boost_scale: 30.0,
            boost_exit_rate: 0.3,
            coast_exit_rate: 1e-3,
        }
    }
}

fusekit::with_setters!(ImmModes {
    /// Sets [`ImmModes::boost_scale`].
    with_boost_scale => boost_scale: f64,
    /// Sets [`ImmModes::boost_exit_rate`].
    with_boost_exit_rate => boost_exit_rate: f64,
    /// Sets [`ImmModes::coast_exit_rate`].
    with_coast_exit_rate => coast_exit_rate: f64,
});

impl ImmModes {
    /// An error, naming the key, unless the scale is finite and ≥ 1 and the rates finite
    /// and ≥ 0.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.boost_scale.is_finite() && self.boost_scale >= 1.0) {
            return Err(format!(
                "imm.boost_scale = {} must be finite and ≥ 1",
                self.boost_scale
            ));
        }
        for (key, rate) in [
            ("boost_exit_rate", self.boost_exit_rate),
            ("coast_exit_rate", self.coast_exit_rate),
        ] {
            if !(rate.is_finite() && rate >= 0.0) {
                return Err(format!("imm.{key} = {rate} must be finite and ≥ 0 (1/s)"));
            }
        }
        Ok(())
    }
}

/// The label of `engine`'s IMM run in a comparison: "ESKF + GPS + IMM".
pub fn imm_label(engine: EngineKind) -> String {
    format!("{} + IMM", aided_label(engine))
}

/// Times after ignition at which [`imm_note`] reads the boost mode's probability (s).
const NOTE_TIMES: [f64; 5] = [2.0, 4.0, 6.0, 10.0, 30.0];

/// What a comparison says beneath its table of an IMM run: the boost mode's probability a
/// few seconds after ignition.
pub fn imm_note(probabilities: &[ModeProbabilities], ignition: f64) -> String {
    let at = |t: f64| {
        probabilities
            .iter()
            .find(|r| r.t >= ignition + t - 1e-9)
            .map_or("—".to_string(), |r| format!("{:.3}", r.probabilities[0]))
    };
    let values: Vec<String> = NOTE_TIMES.iter().map(|&t| at(t)).collect();
    let times: Vec<String> = NOTE_TIMES.iter().map(|t| t.to_string()).collect();
    format!(
        "boost mode probability at t = {} s after ignition: {}",
        times.join(", "),
        values.join(", ")
    )
}

/// `scenario`'s process noise with the accelerometer's σ × `scale`.
fn scaled_noise(scenario: &Scenario, scale: f64) -> ProcessNoise<NU, NE> {
    let mut noise = scenario.process_noise();
    if let Some(w) = noise.input.as_mut() {
        for i in 3..6 {
            w[(i, i)] *= scale * scale;
        }
    }
    noise
}

/// One mode: `scenario`'s engine at `x̂₀` with the accelerometer's σ × `scale` in its
/// process noise, through the pad alignment if the scenario has one (no smoothing record);
/// with the pad's report and the index of the first GPS fix of the flight phase.
pub fn mode_filter(
    scenario: &Scenario,
    scale: f64,
    x0_hat: SVector<f64, NX>,
    data: &FlightData,
) -> Result<(InsEngine, (PadReport, usize)), CaseError> {
    let mut filter = scenario
        .builder(x0_hat, data.start)
        .noise(scaled_noise(scenario, scale))
        .smoothing(false)
        .build(scenario.engine)?;
    let pad = on_the_pad(scenario, &mut filter, data)?;
    Ok((filter, pad))
}

/// Flies the boost/coast IMM of `scenario`'s engine from `x̂₀` through `data`: the coast
/// mode through the pad alignment if the scenario has one, the boost mode from its
/// estimate at ignition, then the flight with GPS from the boost (probability 1 at
/// ignition), every IMU step recorded. Returns the run and the modes' probabilities at
/// every step.
pub fn imm_flight(
    scenario: &Scenario,
    modes: &ImmModes,
    x0_hat: SVector<f64, NX>,
    data: &FlightData,
    observer: &mut dyn FlightObserver,
) -> Result<(FilterRun, Vec<ModeProbabilities>), CaseError> {
    modes
        .validate()
        .map_err(|what| fusekit::FilterError::InvalidConfig { what })?;
    // The pad wait is the coast's (the vehicle at rest); the boost mode starts from its
    // alignment at ignition, with particles of its own if the engine samples.
    let (coast, pad) = mode_filter(scenario, 1.0, x0_hat, data)?;
    let own_draws = scenario
        .particle
        .with_seed(scenario.particle.seed.wrapping_add(1));
    let boost = scenario
        .clone()
        .with_particle(own_draws)
        .builder(coast.estimate(), coast.time())
        .initial(coast.estimate(), coast.covariance())
        .noise(scaled_noise(scenario, modes.boost_scale))
        .smoothing(false)
        .build(scenario.engine)?;
    let mut imm = Imm::new(
        vec![boost, coast],
        InsSpace::default(),
        vec![1.0, 0.0],
        vec![
            vec![0.0, modes.boost_exit_rate],
            vec![modes.coast_exit_rate, 0.0],
        ],
    )?;
    imm.record_probabilities(true);
    let run = fly_flight_phase(scenario, &mut imm, data, pad, observer)?;
    Ok((run, imm.recorded_probabilities().to_vec()))
}
