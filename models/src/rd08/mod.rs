//! The paper's RD-08 case, built on the framework's pipeline: its configuration
//! ([`config`]), the simulated or logged case ([`case`]), the IMU as held input ([`imu`]),
//! the pre-launch pad alignment ([`pad`]), the engine glue that flies a filter through the
//! runner ([`flight`]), what a run produced ([`record`]) and its scores ([`metrics`]);
//! with the `cli` feature, the command-line options of a comparison (`options`).
//!
//! The modules depend on each other in one direction: `imu` ← `pad` ← `config` ← `case`,
//! `record` ← `metrics`, `flight` on all of them, and `options` on `config`.

pub mod case;
pub mod config;
pub mod flight;
pub mod imm;
pub mod imu;
pub mod metrics;
#[cfg(feature = "cli")]
pub mod options;
pub mod pad;
pub mod record;

pub use case::{truth_states, CaseError, Rd08Case};
pub use config::{InitialEstimate, InitialSigma, InsEngine, QVariant, Scenario, ScenarioError};
pub use flight::{
    fixed_lag_flight, fly_filter, iterated_flight, iterated_flight_from, run_flight, smooth_flight,
    FlightData, FlightObserver, NamedRun, ITERATED_LABEL,
};
pub use record::{Estimate, FilterRun, IteratedReport, UNAIDED_LABEL};
