//! An IMM on RD-08: the rocket's boost and coast as two modes of the error-state EKF.
//!
//! During the 4.9 s burn the IMU model's own error (samples held over each 10 ms interval
//! miss the thrust curve's kinks, `docs/rd08.md`) is far above the accelerometer's noise,
//! so a filter with the sensor's `Q` is overconfident there; a filter with a `Q` inflated
//! for the burn is too loose in the coast. The IMM runs both, with a Markov chain that
//! leaves the boost at burnout, and weighs them by the GPS innovations. Printed: each
//! filter's errors and mean NEES over seeded runs, and the boost mode's probability. The
//! IMM is `fusekit_models::rd08::imm`, also a row of the rd08 comparison (`--imm`).
//!
//! ```text
//! cargo run --release --example imm -- --runs 5
//! ```

use clap::Parser;
use fusekit::run::Recording;
use fusekit::EngineKind;
use fusekit_models::rd08::imm::{imm_flight, mode_filter, ImmModes};
use fusekit_models::rd08::metrics::{run_metrics, RunMetrics};
use fusekit_models::rd08::{run_flight, Rd08Case, Scenario};
use fusekit_models::rocket::Rocket;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// The boost/coast IMM against each of its modes alone, over seeded runs.
#[derive(Parser, Debug)]
#[command(about)]
struct Args {
    /// Seeds `1 … runs`.
    #[arg(long, default_value_t = 5)]
    runs: u64,
    /// The boost mode's accelerometer noise, as a multiple of the sensor's σ.
    #[arg(long, default_value_t = ImmModes::default().boost_scale)]
    boost_scale: f64,
    /// Flight duration analysed, from ignition (s).
    #[arg(long, default_value_t = Scenario::default().duration_s)]
    duration: f64,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("imm: {e}");
        std::process::exit(1);
    }
}

/// One mode alone (the accelerometer's σ × `scale`) with GPS, scored.
fn fly_mode(scenario: &Scenario, case: &Rd08Case, scale: f64) -> Result<RunMetrics> {
    let data = scenario.flight_data(case, true)?;
    let x0 = scenario.initial_estimate(&case.truth[0]);
    let (mut filter, (_, first)) = mode_filter(scenario, scale, x0, &data)?;
    let run = run_flight(
        &mut filter,
        data.imu,
        &case.log.gps[first..],
        &scenario.gps_model(),
        data.end,
        Recording::Every(1),
        &mut (),
    )?;
    Ok(run_metrics(&run, &case.truth, case.bias_sizes()))
}

fn run(args: Args) -> Result<()> {
    if args.runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    let modes = ImmModes::default().with_boost_scale(args.boost_scale);
    let base = Scenario::default()
        .with_duration_s(args.duration)
        .with_engine(EngineKind::Eskf)
        .with_imm(Some(modes));
    base.validate()?;
    let flight = base.fly(&Rocket::rd08()?)?;
    let labels = ["ESKF (sensor Q)", "ESKF (boost Q)", "IMM boost/coast"];
    let mut sums = [[0.0f64; 4]; 3];
    let mut boost_at = Vec::new();
    for seed in 1..=args.runs {
        let scenario = base.clone().with_seed(seed);
        let case = scenario.sense(flight.clone())?;
        let data = scenario.flight_data(&case, true)?;
        let x0 = scenario.initial_estimate(&case.truth[0]);
        let (imm_run, probabilities) = imm_flight(&scenario, &modes, x0, &data, &mut ())?;
        let metrics = [
            fly_mode(&scenario, &case, 1.0)?,
            fly_mode(&scenario, &case, args.boost_scale)?,
            run_metrics(&imm_run, &case.truth, case.bias_sizes()),
        ];
        for (s, m) in sums.iter_mut().zip(&metrics) {
            s[0] += m.position.rms_norm();
            s[1] += m.velocity.rms_norm();
            s[2] += m.attitude_deg.rms_norm();
            s[3] += m.mean_nees;
        }
        let at = |t: f64| {
            probabilities
                .iter()
                .find(|r| r.t >= data.ignition + t - 1e-9)
                .map_or(f64::NAN, |r| r.probabilities[0])
        };
        boost_at.push([2.0, 4.0, 6.0, 10.0, 30.0].map(at));
    }
    let n = args.runs as f64;
    println!(
        "RD-08, {} s from the paper's cold start, seeds 1…{}; boost mode: accelerometer σ × {}\n",
        args.duration, args.runs, args.boost_scale
    );
    println!("| filter | position RMS (m) | velocity RMS (m/s) | attitude RMS (deg) | mean NEES (15 dof) |");
    println!("|---|---|---|---|---|");
    for (label, s) in labels.iter().zip(&sums) {
        println!(
            "| {label} | {:.2} | {:.3} | {:.2} | {:.1} |",
            s[0] / n,
            s[1] / n,
            s[2] / n,
            s[3] / n
        );
    }
    let mean: Vec<f64> = (0..5)
        .map(|k| boost_at.iter().map(|b| b[k]).sum::<f64>() / n)
        .collect();
    println!(
        "\nboost mode probability (mean over seeds) at t = 2, 4, 6, 10, 30 s after ignition: {:.3}, {:.3}, {:.3}, {:.3}, {:.3}",
        mean[0], mean[1], mean[2], mean[3], mean[4]
    );
    Ok(())
}
