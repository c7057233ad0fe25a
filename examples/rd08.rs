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
use fusekit_models::report::{format_table, write_figures, PlotRun};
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
    let engine = scenario.engine.name().to_uppercase();
    let mut runs = Vec::new();
    for (label, with_gps) in [
        (format!("{engine} + GPS"), true),
        ("INS only".to_string(), false),
    ] {
        let (run, metrics) = scenario.run(&case, with_gps)?;
        runs.push((label, run, metrics));
    }
    let (flight, log, truth) = (&case.flight, &case.log, &case.truth);
    let t_end = flight.duration();

    let table = format_table(
        &runs
            .iter()
            .map(|(l, _, m)| (l.clone(), m.clone()))
            .collect::<Vec<_>>(),
    );
    println!(
        "\nseed {}, {:.0} s, Q variant {:?}, {} IMU samples, {} GPS fixes, initial error {:?}\n",
        scenario.seed,
        t_end,
        scenario.q_variant,
        log.imu.len(),
        log.gps.len(),
        scenario.initial_error
    );
    println!("{table}");

    // 4. Logs and figures.
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    io::write_truth(&args.out.join("truth.csv"), &flight.samples)?;
    io::write_imu(&args.out.join("imu.csv"), &log.imu)?;
    io::write_gps(&args.out.join("gps.csv"), &log.gps)?;
    for (label, run, _) in &runs {
        let stem = label.to_lowercase().replace(" + ", "_").replace(' ', "_");
        io::write_estimates(
            &args.out.join(format!("estimates_{stem}.csv")),
            &run.estimates,
        )?;
        if !run.innovations.is_empty() {
            io::write_innovations(
                &args.out.join(format!("innovations_{stem}.csv")),
                &run.innovations,
            )?;
        }
    }
    io::write_text(&args.out.join("table.md"), &table)?;
    io::write_text(
        &args.out.join("scenario.toml"),
        &toml::to_string(&scenario)?,
    )?;
    if !args.no_plots {
        let plot_runs: Vec<PlotRun> = runs
            .iter()
            .map(|(label, run, _)| PlotRun {
                label,
                estimates: &run.estimates,
                truth,
            })
            .collect();
        let files = write_figures(&args.out, &flight.samples, &plot_runs)?;
        println!("{} plots written", files.len());
    }
    println!(
        "outputs in {} (total wall time {:.2} s)",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
