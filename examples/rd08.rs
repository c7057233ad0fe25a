//! The main job: the RD-08 sounding-rocket case of the reference paper.
//!
//! Simulates the 6-DOF flight, the IMU and GPS, runs the EKF with GPS fusion and the
//! unaided INS on the same data, prints the comparison table, and writes CSV logs and the
//! paper's figures into an output folder.
//!
//! ```text
//! cargo run --release --example rd08 -- --help
//! ```

use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use fusekit_models::io;
use fusekit_models::report::{comparison_table, write_comparison};
use fusekit_models::rocket::Rocket;
use fusekit_models::scenario::{EngineKind, QVariant, Scenario};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum QArg {
    /// Q = C W Cᵀ ΔT² (consistent with per-sample IMU variances; erratum 3).
    Consistent,
    /// Q = C W Cᵀ ΔT (the paper's eq. 29 as printed).
    Literal,
}

/// Compare the GPS-aided EKF with the unaided INS on the RD-08 flight.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Seed of the sensor noise and of the initial-estimate draw.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Flight duration analysed, from ignition (s).
    #[arg(long, default_value_t = 52.0)]
    duration: f64,
    /// Output folder for CSV logs and PNG plots.
    #[arg(long, default_value = "rd08-out")]
    out: PathBuf,
    /// Which process-noise variant of eq. 29 the filter uses.
    #[arg(long, value_enum, default_value = "consistent")]
    q: QArg,
    /// Engine: ekf (the paper's additive 16-state EKF) or eskf (error-state EKF).
    #[arg(long, default_value = "ekf")]
    engine: EngineKind,
    /// A scenario TOML file (missing keys take the paper's values); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("rd08: {e}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<(), Box<dyn std::error::Error>> {
    let started = Instant::now();
    let mut scenario = match &args.config {
        Some(path) => Scenario::from_toml_str(
            &std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?,
        )?,
        None => Scenario::default(),
    };
    scenario.seed = args.seed;
    scenario.duration_s = args.duration;
    scenario.engine = args.engine;
    scenario.q_variant = match args.q {
        QArg::Consistent => QVariant::Consistent,
        QArg::Literal => QVariant::Literal,
    };

    // 1. Truth: the 6-DOF flight.
    let t0 = Instant::now();
    let flight = scenario.fly(&Rocket::rd08()?)?;
    let sim_time = t0.elapsed().as_secs_f64();
    println!(
        "RD-08 flight (6-DOF, {:.2} s simulated in {:.0} ms):",
        flight.duration(),
        sim_time * 1e3
    );
    if let Some(a) = flight.apogee() {
        println!(
            "  apogee {:.0} m above the pad at t = {:.2} s",
            a.height_above_pad, a.t
        );
    }
    println!(
        "  max |p| = {:.2e} rad/s (no roll), max |q| = {:.3} rad/s",
        flight.max_abs_roll_rate(),
        flight.max_abs_pitch_rate()
    );

    // 2. Sensors, then 3. the same engine and initial estimate with and without GPS.
    let case = scenario.sense(flight)?;
    let runs = scenario.compare(&case, &[scenario.engine], &mut ())?;
    let table = comparison_table(&runs);
    println!(
        "\nseed {}, {:.0} s, Q variant {:?}, {} IMU samples, {} GPS fixes, initial error {:?}\n",
        scenario.seed,
        case.flight.duration(),
        scenario.q_variant,
        case.log.imu.len(),
        case.log.gps.len(),
        scenario.initial_error
    );
    println!("{table}");

    // 4. Logs and figures.
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let (imu, gps) = (&case.log.imu, &case.log.gps);
    io::write_logs(&args.out, Some(&case.flight.samples), imu, gps)?;
    let files = write_comparison(&args.out, &case, &runs, !args.no_plots)?;
    io::write_text(
        &args.out.join("scenario.toml"),
        &toml::to_string(&scenario)?,
    )?;
    let plots = files
        .iter()
        .filter(|f| f.extension() == Some("png".as_ref()));
    println!("{} plots written", plots.count());
    println!(
        "outputs in {} (total wall time {:.2} s)",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
