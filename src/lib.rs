//! # fusekit
//!
//! A state-estimation framework. Models are written once, generic over a [`Scalar`];
//! forward-mode dual numbers ([`Dual`]) give their exact Jacobians, so nobody writes a
//! Jacobian by hand. Engines — the [`Ekf`], the error-state [`Eskf`] — share one
//! interface, [`Filter`], and run the same models.
//!
//! The layers, in the direction data flows:
//! - [`scalar`], [`dual`], [`autodiff`]: the generic scalar, dual numbers, Jacobian helpers;
//! - [`model`], [`manifold`]: process / measurement models and state spaces with `⊞`/`⊟`;
//! - [`engine`]: the filters and their numerical policy; [`backend`]: the covariance algebra
//!   they run on (nalgebra fixed-size by default, nalgebra dynamic, faer), one type parameter;
//! - [`eval`]: truth ⊟ estimate, NEES per named block, RMS; [`sim`]: noisy measurements,
//!   sensor stamps and truth for any model;
//! - [`stats`]: NEES/NIS and χ² bounds; [`testing`]: the conformance suite for user models;
//! - [`synthetic`]: a model of any size `N` (coupled oscillators) for benchmarks;
//! - [`run`]: the pipeline above one predict/update — inputs and measurement streams merged
//!   in time order, observers, recording, smoothing on the run's grid;
//! - [`montecarlo`]: the parallel Monte Carlo harness and its ANEES / ANIS / RMS reducers.
#![deny(missing_docs)]

/// `with_<field>(self, value) -> Self` for fields of a `#[non_exhaustive]` config struct,
/// which other crates cannot build with a literal: `RunConfig::default().with_until(..)`.
///
/// Each entry is `with_name => field: Type`, with its doc comment:
///
/// ```
/// #[derive(Default)]
/// #[non_exhaustive]
/// pub struct Limits {
///     /// Largest step (s).
///     pub max_step: f64,
/// }
/// fusekit::with_setters!(Limits {
///     /// Sets [`Limits::max_step`].
///     with_max_step => max_step: f64,
/// });
/// assert_eq!(Limits::default().with_max_step(0.5).max_step, 0.5);
/// ```
#[macro_export]
macro_rules! with_setters {
    ($ty:ty { $($(#[$doc:meta])* $name:ident => $field:ident: $t:ty),* $(,)? }) => {
        impl $ty {
            $(
                $(#[$doc])*
                #[must_use]
                pub fn $name(mut self, $field: $t) -> Self {
                    self.$field = $field;
                    self
                }
            )*
        }
    };
}

pub mod autodiff;
pub mod backend;
pub mod dual;
pub mod engine;
pub mod error;
pub mod eval;
pub mod manifold;
pub mod model;
pub mod montecarlo;
pub mod run;
pub mod scalar;
pub mod sim;
pub mod stats;
pub mod synthetic;
pub mod testing;

pub use dual::Dual;
pub use engine::{
    CholeskyRepair, CovarianceUpdate, Ekf, Engine, EngineKind, Eskf, Filter, FilterBuilder, Gate,
    Innovation, InputNoiseScaling, IteratedUpdate, Kalman, KalmanConfig, Normalization,
    ProcessNoise, SigmaPoints, SmoothedEstimate, Smoother, Srukf, Ukf, UkfConfig,
};
pub use error::FilterError;
pub use manifold::{Euclidean, QuaternionBlock, StateSpace};
pub use model::{
    Continuous, Discrete, DiscreteProcessModel, Integrator, MeasurementModel, ProcessModel,
    Propagator, Transition,
};
pub use montecarlo::{Campaign, CampaignObserver, MonteCarlo, RunIndex};
pub use scalar::Scalar;

/// The README's code blocks, run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
