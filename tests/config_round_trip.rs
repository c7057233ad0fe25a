//! Every variant of every config enum, and the configs that hold them, survive a round trip
//! through JSON (checkpoints) and TOML (scenario files) unchanged.

use fusekit::{
    CholeskyRepair, CovarianceUpdate, InputNoiseScaling, Integrator, KalmanConfig, Normalization,
    SigmaPoints, Transition, UkfConfig,
};
use fusekit_models::rd08::{QVariant, Scenario};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::fmt::Debug;

/// TOML needs a table at the top: the value under one key.
#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct Wrapped<T> {
    value: T,
}

fn round_trip<T: Serialize + DeserializeOwned + PartialEq + Debug>(value: T) {
    let json = serde_json::to_string(&value).unwrap();
    let back: T = serde_json::from_str(&json).unwrap_or_else(|e| panic!("{json}: {e}"));
    assert_eq!(back, value, "JSON {json}");
    let wrapped = Wrapped { value };
    let text = toml::to_string(&wrapped).unwrap();
    let back: Wrapped<T> = toml::from_str(&text).unwrap_or_else(|e| panic!("{text}: {e}"));
    assert_eq!(back, wrapped, "TOML\n{text}");
}

fn sigma_points() -> [SigmaPoints; 3] {
    [
        SigmaPoints::Merwe {
            alpha: 0.5,
            beta: 2.0,
            kappa: -1.0,
        },
        SigmaPoints::Julier { kappa: -12.0 },
        SigmaPoints::Cubature,
    ]
}

fn repairs() -> [CholeskyRepair; 2] {
    [
        CholeskyRepair::Error,
        CholeskyRepair::Jitter { max_tries: 7 },
    ]
}

#[test]
fn every_enum_variant_round_trips() {
    for v in sigma_points() {
        round_trip(v);
    }
    for v in repairs() {
        round_trip(v);
    }
    for v in [CovarianceUpdate::Joseph, CovarianceUpdate::Standard] {
        round_trip(v);
    }
    for v in [
        Normalization::Never,
        Normalization::AfterUpdate,
        Normalization::Always,
    ] {
        round_trip(v);
    }
    for v in [
        Transition::FirstOrder,
        Transition::SecondOrder,
        Transition::Exponential,
        Transition::ExactStep,
    ] {
        round_trip(v);
    }
    for v in [Integrator::Rk4, Integrator::Euler] {
        round_trip(v);
    }
    for v in [InputNoiseScaling::DtSquared, InputNoiseScaling::Dt] {
        round_trip(v);
    }
}

#[test]
fn every_config_combination_round_trips() {
    for sigma in sigma_points() {
        for repair in repairs() {
            for update in [CovarianceUpdate::Joseph, CovarianceUpdate::Standard] {
                let kalman = KalmanConfig::default()
                    .with_update(update)
                    .with_gate_probability(Some(0.999))
                    .with_normalization(Normalization::Always);
                round_trip(kalman);
                round_trip(
                    UkfConfig::default()
                        .with_sigma_points(sigma)
                        .with_repair(repair)
                        .with_kalman(kalman),
                );
            }
        }
    }
}

/// A scenario written by `toml::to_string` is read back by `Scenario::from_toml_str` (the
/// path every command's `--config` takes), with each Q variant and sigma-point rule, with
/// and without the iterated smoother, with the particle filter and its settings.
#[test]
fn scenarios_round_trip_through_their_reader() {
    let iterated = [
        None,
        Some(fusekit::run::IteratedSmoothing::default().with_tolerance(0.25)),
    ];
    for (q_variant, iterated) in [QVariant::Consistent, QVariant::Literal]
        .into_iter()
        .zip(iterated)
    {
        for sigma in sigma_points() {
            let mut scenario = Scenario::default()
                .with_q_variant(q_variant)
                .with_sigma_points(sigma)
                .with_iterated_smoother(iterated)
                .with_fixed_lag_s(iterated.map(|_| 1.5))
                .with_imm(iterated.map(|_| {
                    fusekit_models::rd08::imm::ImmModes::default()
                        .with_boost_scale(12.0)
                        .with_boost_exit_rate(0.5)
                }));
            if iterated.is_some() {
                scenario = scenario
                    .with_engine(fusekit::EngineKind::Particle)
                    .with_particle(
                        fusekit::engine::ParticleConfig::default()
                            .with_particles(200)
                            .with_seed(7)
                            .with_regularization(Some(0.8))
                            .with_gate_probability(Some(0.999)),
                    );
            }
            let text = toml::to_string(&scenario).unwrap();
            assert_eq!(Scenario::from_toml_str(&text).unwrap(), scenario, "{text}");
        }
    }
}
