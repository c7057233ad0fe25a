//! What a sampling filter costs on RD-08: the bootstrap particle filter
//! ([`fusekit::engine::ParticleFilter`]) beside the UKF on the same flight, the same
//! initial estimate and `P₀` (the paper's cold start) and the same noise, for a few
//! particle counts: position, velocity and attitude RMS, mean NEES and wall time.
//!
//! The particle filter needs no linearisation, but its particles must cover the 15-dim
//! tangent space of the INS: from Table 3's `P₀` (σ_λ = 0.04 rad is 255 km) most of them
//! are far off, and the first GPS fix leaves few with weight. Regularisation spreads the
//! survivors again.
//!
//! ```text
//! cargo run --release --example particle -- --duration 10 --particles 1000,10000
//! ```

use std::time::Instant;

use clap::Parser;
use fusekit::engine::ParticleConfig;
use fusekit::run::Recording;
use fusekit::Filter;
use fusekit_models::ins::{Gps, NE, NU, NX};
use fusekit_models::rd08::metrics::run_metrics;
use fusekit_models::rd08::{run_flight, FilterRun, Rd08Case, Scenario};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;
use fusekit_models::rocket::Rocket;

/// The particle filter against the UKF on the RD-08 flight.
#[derive(Parser, Debug)]
#[command(about)]
struct Args {
    /// Flight duration analysed, from ignition (s).
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Particle counts, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1000,10000")]
    particles: Vec<usize>,
    /// Seed of the sensors and of the particles.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Regularisation: the multiple of the optimal kernel bandwidth (0: none).
    #[arg(long, default_value_t = 1.0)]
    regularization: f64,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("particle: {e}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let scenario = Scenario::default()
        .with_seed(args.seed)
        .with_duration_s(args.duration);
    scenario.validate()?;
    if !(args.regularization >= 0.0 && args.regularization.is_finite()) {
        return Err(format!(
            "--regularization {}: must be finite and ≥ 0 (0: none)",
            args.regularization
        )
        .into());
    }
    let case = scenario.sense(scenario.fly(&Rocket::rd08()?)?)?;
    let gps = scenario.gps_model();
    let (imu, fixes) = (&case.log.imu, &case.log.gps);
    let t0 = imu[0].t;
    let t_end = imu.last().map_or(t0, |s| s.t);
    let x0 = scenario.initial_estimate(&case.truth[0]);
    println!(
        "RD-08, {:.0} s, {} IMU steps, {} GPS fixes, the paper's cold start (seed {})\n",
        t_end - t0,
        imu.len() - 1,
        fixes.len(),
        args.seed
    );
    println!("| engine | position RMS (m) | velocity RMS (m/s) | attitude RMS (deg) | mean NEES (15 dof) | resamples | wall time (s) |");
    println!("|---|---|---|---|---|---|---|");
    let row = |name: String, f: &mut dyn FnMut() -> Result<(FilterRun, u64)>| -> Result<()> {
        let started = Instant::now();
        let (run, resamples) = f()?;
        let wall = started.elapsed().as_secs_f64();
        let m = run_metrics(&run, &case.truth, case.bias_sizes());
        println!(
            "| {name} | {:.2} | {:.3} | {:.2} | {:.1} | {resamples} | {wall:.2} |",
            m.position.rms_norm(),
            m.velocity.rms_norm(),
            m.attitude_deg.rms_norm(),
            m.mean_nees
        );
        Ok(())
    };
    row("UKF".into(), &mut || {
        let mut f = scenario
            .clone()
            .with_engine(fusekit::EngineKind::Ukf)
            .build_filter_at(x0, t0)?;
        let run = fly(&mut f, &case, &gps)?;
        Ok((run, 0))
    })?;
    for &n in &args.particles {
        let regularization = (args.regularization > 0.0).then_some(args.regularization);
        let config = ParticleConfig::default()
            .with_particles(n)
            .with_seed(args.seed)
            .with_regularization(regularization);
        row(format!("PF, {n} particles"), &mut || {
            let mut f = scenario
                .builder(x0, t0)
                .particle_config(config)
                .particle()?;
            let run = fly(&mut f, &case, &gps)?;
            Ok((run, f.resamples()))
        })?;
    }
    Ok(())
}

/// `f` through the whole case with GPS, every estimate recorded.
fn fly<F: Filter<NX, NE, NU>>(f: &mut F, case: &Rd08Case, gps: &Gps) -> Result<FilterRun> {
    let (imu, fixes) = (&case.log.imu, &case.log.gps);
    let t_end = imu.last().map_or(f64::NAN, |s| s.t);
    Ok(run_flight(
        f,
        imu,
        fixes,
        gps,
        t_end,
        Recording::Every(1),
        &mut (),
    )?)
}
