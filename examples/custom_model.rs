//! # Define your own model
//!
//! A complete, runnable guide: a new nonlinear process model and a new measurement model
//! in a few dozen lines, checked by the conformance suite, filtered through the framework's
//! runner by an engine chosen by name, and judged against the simulated truth.
//!
//! The target flies at constant speed and constant turn rate (the "CTRV" model of tracking)
//! with a slowly wandering speed and turn rate. A radar at the origin measures range and
//! bearing. The target circles the radar, so the bearing crosses ±π: the measurement model
//! overrides [`MeasurementModel::residual`] to wrap the bearing innovation, and the run
//! shows what happens without that override. Every engine then sees an innovation of
//! about 360° at the crossing. The EKF and the error-state EKF take it at face value and
//! lose the track (an RMS position error twenty times larger, a mean NIS hundreds of
//! times its bound). The UKF's sigma points happen to straddle the cut there: the spread of
//! their predicted bearings inflates the predicted σ to over 100°, and the return is all
//! but ignored — one lost update, which its averages do not show.
//!
//! The claims the run prints are checked by the tests at the end of this file (run with
//! the integration tests, `tests/examples.rs`).
//!
//! ```text
//! cargo run --example custom_model            # the EKF
//! cargo run --example custom_model -- ukf     # or eskf: the same run, another engine
//! ```
//!
//! What you write is only the two `impl` blocks below — `derivative` and `measure` are
//! generic over [`Scalar`], so the same code gives values (with `f64`) and exact Jacobians
//! (with dual numbers). No Jacobian is written by hand anywhere in this file. The rest is
//! the pipeline: a [`FilterBuilder`] describes the filter once, `build_named` makes the
//! engine a configuration names, and [`run`] drives it over an [`InputStream`] (here an
//! empty input on the filter's time grid) fusing a [`Stream`] of radar returns in time
//! order.
use std::f64::consts::PI;
#[cfg(test)]
use std::f64::consts::TAU;

use fusekit::model::rk4_step;
use fusekit::run::{run, InputStream, RunConfig, Stream};
use fusekit::stats::chi2_mean_bounds;
use fusekit::testing::{check_measurement_model, check_process_model, Report, Tolerance};
use fusekit::{
    Continuous, Euclidean, FilterBuilder, MeasurementModel, ProcessModel, ProcessNoise, Scalar,
};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

// ---------------------------------------------------------------------------------------
// 1. The process model: ẋ = f(x, u, t), written once for any scalar `S`.
// ---------------------------------------------------------------------------------------

/// Constant turn rate and velocity. State x = [pₓ, p_y, v, ψ, ω]: position (m), speed
/// (m/s), heading (rad, unwrapped), turn rate (rad/s). No control input (U = 0): speed and
/// turn rate wander as random walks, which the process noise accounts for.
#[derive(Debug, Clone)]
struct ConstantTurn;

impl ProcessModel<5, 0> for ConstantTurn {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 5>,
        _u: &SVector<S, 0>,
        _t: f64,
    ) -> SVector<S, 5> {
        let (sin, cos) = x[3].sin_cos();
        SVector::<S, 5>::from_column_slice(&[
            x[2] * cos, // ṗₓ = v cos ψ
            x[2] * sin, // ṗ_y = v sin ψ
            S::zero(),  // v̇ = 0 (+ noise)
            x[4],       // ψ̇ = ω
            S::zero(),  // ω̇ = 0 (+ noise)
        ])
    }
}

// ---------------------------------------------------------------------------------------
// 2. The measurement model: z = h(x) + v, with a residual that knows angles wrap.
// ---------------------------------------------------------------------------------------

/// Range (m) and bearing (rad, in (−π, π]) from a radar at `origin`.
#[derive(Debug, Clone)]
struct RangeBearing {
    origin: Vector2<f64>,
    sigma_range: f64,
    sigma_bearing: f64,
}

impl MeasurementModel<5, 2> for RangeBearing {
    fn measure<S: Scalar>(&self, x: &SVector<S, 5>) -> SVector<S, 2> {
        let dx = x[0] - self.origin.x;
        let dy = x[1] - self.origin.y;
        Vector2::new((dx * dx + dy * dy).sqrt(), dy.atan2(dx))
    }

    fn noise(&self) -> Matrix2<f64> {
        Matrix2::from_diagonal(&Vector2::new(
            self.sigma_range.powi(2),
            self.sigma_bearing.powi(2),
        ))
    }

    /// z ⊟ ẑ: a bearing of +179° against a prediction of −179° is a −2° innovation, not
    /// 358°.
    fn residual(&self, z: &Vector2<f64>, predicted: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(z[0] - predicted[0], wrap(z[1] - predicted[1]))
    }
}

/// An angle in (−π, π].
fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

/// The same sensor with the default residual `z − ẑ`: what you get if you forget the wrap.
struct UnwrappedRangeBearing<'a>(&'a RangeBearing);

impl MeasurementModel<5, 2> for UnwrappedRangeBearing<'_> {
    fn measure<S: Scalar>(&self, x: &SVector<S, 5>) -> SVector<S, 2> {
        self.0.measure(x)
    }
    fn noise(&self) -> Matrix2<f64> {
        self.0.noise()
    }
}

// ---------------------------------------------------------------------------------------
// 3. The scenario: truth simulation with seeded noise.
// ---------------------------------------------------------------------------------------

/// Filter step (s), measurement interval (in steps) and duration (steps).
const DT: f64 = 0.1;
const MEASURE_EVERY: usize = 5;
const STEPS: usize = 1500;
/// Random-walk densities of speed ((m/s)²/s) and turn rate ((rad/s)²/s).
const Q_SPEED: f64 = 0.05;
const Q_TURN: f64 = 1e-6;

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// One truth sample and the measurement taken there (if any).
struct Sample {
    t: f64,
    truth: SVector<f64, 5>,
    z: Option<Vector2<f64>>,
}

/// Simulates the target (RK4 of the same model, plus random walks in v and ω) and noisy
/// radar returns with wrapped bearings.
fn simulate(radar: &RangeBearing, x0: SVector<f64, 5>, rng: &mut ChaCha8Rng) -> Vec<Sample> {
    let mut x = x0;
    let mut out = Vec::with_capacity(STEPS);
    for k in 1..=STEPS {
        x = rk4_step(&ConstantTurn, &x, &SVector::<f64, 0>::zeros(), 0.0, DT);
        x[2] += (Q_SPEED * DT).sqrt() * gaussian(rng);
        x[4] += (Q_TURN * DT).sqrt() * gaussian(rng);
        let z = (k % MEASURE_EVERY == 0).then(|| {
            let clean = radar.measure(&x);
            Vector2::new(
                clean[0] + radar.sigma_range * gaussian(rng),
                wrap(clean[1] + radar.sigma_bearing * gaussian(rng)),
            )
        });
        out.push(Sample {
            t: k as f64 * DT,
            truth: x,
            z,
        });
    }
    out
}

// ---------------------------------------------------------------------------------------
// 4. Filtering through the runner, and scoring.
// ---------------------------------------------------------------------------------------

/// What one filter run measured.
#[derive(Debug, Clone, Copy)]
struct Score {
    rms_position: f64,
    rms_speed: f64,
    rms_heading: f64,
    mean_nis: f64,
    updates: usize,
    /// The bearing innovation of largest magnitude (rad) and its predicted σ, `√S` (rad).
    worst_bearing: (f64, f64),
}

type Builder = FilterBuilder<Continuous<ConstantTurn>, Euclidean, 5, 5, 0>;

/// Filters the radar returns of `samples`, seen through `sensor`, with the engine named
/// `engine`, and scores every estimate against the truth.
fn track<H: MeasurementModel<5, 2>>(
    builder: &Builder,
    engine: &str,
    sensor: H,
    samples: &[Sample],
) -> Result<Score, Box<dyn std::error::Error>> {
    // The filter's grid: the start and every truth time, with no input (U = 0) to hold.
    let grid: Vec<f64> = std::iter::once(0.0)
        .chain(samples.iter().map(|s| s.t))
        .collect();
    let inputs = InputStream::new(grid, vec![SVector::<f64, 0>::zeros(); samples.len()])?;
    let (stamps, returns) = samples.iter().filter_map(|s| s.z.map(|z| (s.t, z))).unzip();
    let mut radar = Stream::new("radar", sensor, stamps, returns)?;

    let mut filter = builder.build_named(engine)?;
    let record = run(
        &mut filter,
        &inputs,
        &mut [&mut radar],
        &RunConfig::default(),
        &mut (),
    )?;

    // One estimate at the start, then one per truth sample (after its update, if any).
    let (mut se_pos, mut se_speed, mut se_heading) = (0.0, 0.0, 0.0);
    for (estimate, s) in record.estimates[1..].iter().zip(samples) {
        let e = estimate.x - s.truth;
        se_pos += e[0] * e[0] + e[1] * e[1];
        se_speed += e[2] * e[2];
        se_heading += wrap(e[3]).powi(2);
    }
    let n = samples.len() as f64;
    let nis = record.streams[0].accepted_nis();
    let worst_bearing = radar
        .innovations()
        .iter()
        .map(|i| (i.residual[1], i.covariance[(1, 1)].sqrt()))
        .max_by(|a, b| a.0.abs().total_cmp(&b.0.abs()))
        .unwrap_or((0.0, 0.0));
    Ok(Score {
        rms_position: (se_pos / n).sqrt(),
        rms_speed: (se_speed / n).sqrt(),
        rms_heading: (se_heading / n).sqrt(),
        mean_nis: nis.iter().sum::<f64>() / nis.len() as f64,
        updates: record.streams[0].innovations.len(),
        worst_bearing,
    })
}

/// Everything the example prints for one engine.
struct Demo {
    /// The conformance suite's reports: the process model's, the measurement model's.
    conformance: (Report, Report),
    /// Consecutive radar returns on either side of the ±π bearing cut.
    crossings: usize,
    /// The run with the bearing wrap.
    score: Score,
    /// The χ²(2) 95 % bounds of the mean NIS over its updates.
    nis_bounds: (f64, f64),
    /// The same run with the default residual `z − ẑ`, or why it failed.
    unwrapped: Result<Score, String>,
}

/// The whole example for the engine named `engine`: the conformance suite, the truth, the
/// filter with and without the bearing wrap.
fn demo(engine: &str) -> Result<Demo, Box<dyn std::error::Error>> {
    let radar = RangeBearing {
        origin: Vector2::zeros(),
        sigma_range: 2.0,
        sigma_bearing: 0.5_f64.to_radians(),
    };

    // The conformance suite: autodiff Jacobians against finite differences, dual values
    // against f64 values, finite outputs — at a few states, including ones near the ±π
    // bearing cut. Run it on every model you write.
    let states = [
        SVector::<f64, 5>::from_column_slice(&[300.0, 0.0, 15.0, PI / 2.0, 0.05]),
        SVector::<f64, 5>::from_column_slice(&[-250.0, 1.0, 12.0, -2.0, -0.02]),
        SVector::<f64, 5>::from_column_slice(&[40.0, -120.0, 3.0, 7.0, 0.3]),
    ];
    let process_samples: Vec<_> = states
        .iter()
        .map(|x| (*x, SVector::<f64, 0>::zeros(), 0.0))
        .collect();
    let process = check_process_model(&ConstantTurn, &process_samples, Tolerance::default())?;
    let measurement = check_measurement_model(&radar, &states, Tolerance::default())?;

    // Truth: a circle of radius 300 m around the radar, 15 m/s, one lap every ~126 s.
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let truth0 = SVector::<f64, 5>::from_column_slice(&[300.0, 0.0, 15.0, PI / 2.0, 0.05]);
    let samples = simulate(&radar, truth0, &mut rng);

    // The filter, described once for every engine: RK4 propagation, process noise
    // Q = Q_c ΔT on v and ω; the initial estimate is drawn from the initial covariance.
    let sigma0 = [20.0, 20.0, 2.0, 0.1, 0.01];
    let p0 = SMatrix::<f64, 5, 5>::from_diagonal(&SVector::from_fn(|i, _| sigma0[i].powi(2)));
    let x0 = truth0 + SVector::<f64, 5>::from_fn(|i, _| sigma0[i] * gaussian(&mut rng));
    let qc = SMatrix::<f64, 5, 5>::from_diagonal(&SVector::from_column_slice(&[
        0.0, 0.0, Q_SPEED, 0.0, Q_TURN,
    ]));
    let builder = FilterBuilder::new(Continuous::new(ConstantTurn), Euclidean)
        .initial(x0, p0)
        .noise(ProcessNoise::additive(qc));

    let score = track(&builder, engine, radar.clone(), &samples)?;
    let crossings = samples
        .iter()
        .filter_map(|s| s.z)
        .collect::<Vec<_>>()
        .windows(2)
        .filter(|w| (w[1][1] - w[0][1]).abs() > PI)
        .count();
    // The same run with the default residual z − ẑ.
    let unwrapped =
        track(&builder, engine, UnwrappedRangeBearing(&radar), &samples).map_err(|e| e.to_string());
    Ok(Demo {
        conformance: (process, measurement),
        crossings,
        score,
        nis_bounds: chi2_mean_bounds(0.95, 2, score.updates),
        unwrapped,
    })
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The engine is a name, as a configuration file or a command-line flag gives it.
    let engine = std::env::args().nth(1).unwrap_or_else(|| "ekf".into());
    let demo = demo(&engine)?;
    let (process, measurement) = &demo.conformance;
    println!(
        "conformance: passed — process model at {} states (worst |autodiff − finite diff| \
         {:.1e}), measurement model at {} states ({:.1e})",
        process.samples,
        process.worst_state_jacobian_error,
        measurement.samples,
        measurement.worst_state_jacobian_error,
    );
    let score = &demo.score;
    let consistent = |s: &Score| {
        if (demo.nis_bounds.0..=demo.nis_bounds.1).contains(&s.mean_nis) {
            "consistent"
        } else {
            "NOT consistent"
        }
    };
    let bearing = |s: &Score| {
        format!(
            "largest bearing innovation {:.1}° (predicted σ {:.1}°)",
            s.worst_bearing.0.to_degrees(),
            s.worst_bearing.1.to_degrees()
        )
    };
    println!(
        "{}, {:.0} s, {} range/bearing updates ({} across the ±π bearing cut):",
        engine.to_uppercase(),
        STEPS as f64 * DT,
        score.updates,
        demo.crossings,
    );
    println!(
        "  RMS error: position {:.2} m, speed {:.3} m/s, heading {:.3}°",
        score.rms_position,
        score.rms_speed,
        score.rms_heading.to_degrees()
    );
    println!(
        "  average NIS {:.3} (χ²(2) 95% bounds for the mean of {} values: [{:.3}, {:.3}]) — {}",
        score.mean_nis,
        score.updates,
        demo.nis_bounds.0,
        demo.nis_bounds.1,
        consistent(score)
    );
    println!("  {}", bearing(score));
    match &demo.unwrapped {
        Ok(s) => println!(
            "without the bearing wrap: {}, RMS position {:.1} m, average NIS {:.3e} — {}",
            bearing(s),
            s.rms_position,
            s.mean_nis,
            consistent(s)
        ),
        Err(e) => println!("without the bearing wrap the filter fails: {e}"),
    }
    Ok(())
}

/// The claims [`main`] prints, for every engine (this file is compiled into the
/// integration tests as a module, `tests/examples.rs`).
#[cfg(test)]
mod tests {
    use super::*;

    /// The runs are seeded: what they print is fixed, and these are its claims.
    #[test]
    fn the_printed_claims_hold_for_every_engine() {
        for engine in ["ekf", "eskf", "ukf"] {
            // The conformance suite passed (`demo` fails otherwise), at every state.
            let demo = demo(engine).unwrap();
            assert_eq!(
                (demo.conformance.0.samples, demo.conformance.1.samples),
                (3, 3)
            );
            // The bearing crosses the cut, so the wrap is exercised at all.
            assert!(demo.crossings >= 1, "{engine}");
            // With the wrap: "consistent", and no innovation the long way round (the
            // largest within 5 of its σ: a Gaussian innovation beyond that has odds of
            // 6e-7 per update).
            let (lo, hi) = demo.nis_bounds;
            let score = demo.score;
            assert!(
                (lo..=hi).contains(&score.mean_nis),
                "{engine}: {}",
                score.mean_nis
            );
            let (nu, sigma) = score.worst_bearing;
            assert!(nu.abs() < 5.0 * sigma, "{engine}: {nu} (σ {sigma})");
            // Without it every engine sees the crossing's innovation the long way round.
            let unwrapped = demo.unwrapped.unwrap();
            let (nu, sigma) = unwrapped.worst_bearing;
            assert!(nu.abs() > PI, "{engine}: {nu}");
            if engine == "ukf" {
                // Its sigma points straddled the cut: σ over 100°, the return all but
                // ignored, the track kept (within 10 % of the wrapped run's error).
                assert!(sigma > 100f64.to_radians(), "{sigma}");
                assert!(
                    (unwrapped.rms_position / score.rms_position - 1.0).abs() < 0.1,
                    "{} vs {}",
                    unwrapped.rms_position,
                    score.rms_position
                );
            } else {
                // Taken at face value: the track lost ("twenty times", "hundreds of
                // times its bound", "NOT consistent").
                assert!(sigma < 1f64.to_radians(), "{engine}: {sigma}");
                assert!(
                    unwrapped.rms_position > 20.0 * score.rms_position,
                    "{engine}"
                );
                assert!(unwrapped.mean_nis > 100.0 * hi, "{engine}");
            }
        }
    }

    /// The residual's documented example and the wrap's interval, at exactly ±π.
    #[test]
    fn the_bearing_residual_takes_the_short_way() {
        let radar = RangeBearing {
            origin: Vector2::zeros(),
            sigma_range: 2.0,
            sigma_bearing: 0.01,
        };
        let r = radar.residual(
            &Vector2::new(10.0, 179f64.to_radians()),
            &Vector2::new(9.0, (-179f64).to_radians()),
        );
        assert_eq!(r[0], 1.0);
        // 358° less a turn: −2°, to the rounding of the degree conversions, of their
        // sum and of the wrap (each half an ulp of 2π or less).
        assert!(
            (r[1] - (-2f64).to_radians()).abs() < 4.0 * f64::EPSILON * TAU,
            "{r}"
        );
        assert_eq!(wrap(PI).to_bits(), PI.to_bits());
        assert_eq!(wrap(-PI).to_bits(), PI.to_bits());
        assert_eq!(
            radar.residual(&Vector2::new(0.0, -PI), &Vector2::new(0.0, PI))[1],
            0.0
        );
    }
}
