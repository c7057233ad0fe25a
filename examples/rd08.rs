//! The main job: the RD-08 sounding-rocket case of the reference paper.
//!
//! Simulates the 6-DOF flight, the IMU and GPS, runs the chosen engines (EKF by default)
//! with GPS fusion — and their smoothers with `--smooth` — and the unaided INS on the same
//! data, prints the comparison table, and writes CSV logs and the paper's figures (plus
//! engine-comparison figures) into an output folder. With `--runs N` it then repeats the
//! comparison over N seeded sensor realisations and initial-estimate draws in parallel and
//! prints the Monte Carlo table (RMS, bias settling, ANEES / ANIS with χ² bounds, cost).
//!
//! ```text
//! cargo run --release --example rd08 -- --help
//! cargo run --release --example rd08 -- --engines ekf,eskf,ukf --smooth --runs 100
//! ```

use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use fusekit::montecarlo::{MonteCarlo, ProgressObserver};
use fusekit_models::campaign::{campaign_table, run_campaign};
use fusekit_models::io;
use fusekit_models::rd08::options::{BiasChoice, CompareOptions};
use fusekit_models::rd08::Scenario;
use fusekit_models::report::{comparison_table, write_comparison};
use fusekit_models::rocket::Rocket;

/// Compare estimation engines (and the unaided INS) on the RD-08 flight.
///
/// One run by default; `--runs N` adds a seeded Monte Carlo campaign of N runs. Options
/// not given keep the scenario's values (`--config`, else the paper's).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Seed of the sensor noise, biases, initial-estimate draw and survey errors.
    #[arg(long)]
    seed: Option<u64>,
    /// Flight duration analysed, from ignition (s) [scenario default: 52].
    #[arg(long)]
    duration: Option<f64>,
    /// Output folder for CSV logs and PNG plots.
    #[arg(long, default_value = "rd08-out")]
    out: PathBuf,
    #[command(flatten)]
    compare: CompareOptions,
    /// True sensor biases [default: paper for one run, random for a campaign, whose runs
    /// must differ in every random quantity].
    #[arg(long, value_enum)]
    biases: Option<BiasChoice>,
    /// Monte Carlo runs (seeds seed, seed + 1, …); 1 is the single comparison only.
    #[arg(long, default_value_t = 1)]
    runs: usize,
    /// Threads for the campaign (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// A scenario TOML file (missing keys take the paper's values); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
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
    if let Some(v) = args.seed {
        scenario.seed = v;
    }
    if let Some(v) = args.duration {
        scenario.duration_s = v;
    }
    let biases = args
        .biases
        .or((args.runs > 1).then_some(BiasChoice::Random));
    if let Some(v) = biases {
        scenario.sensors.bias = v.model();
    }
    args.compare.apply(&mut scenario)?;
    let engines = args.compare.engines()?;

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
    let case = scenario.sense(flight.clone())?;
    let runs = scenario.compare(&case, engines, &mut ())?;
    let table = comparison_table(&runs);
    println!(
        "\nseed {}, {:.0} s, Q variant {:?}, {} IMU samples, {} GPS fixes, initial error {:?}, {}\n",
        scenario.seed,
        case.flight.duration(),
        scenario.q_variant,
        case.log.imu.len(),
        case.log.gps.len(),
        scenario.initial_error,
        pad_words(&scenario, Some(&runs[0].run.pad))
    );
    println!("{table}");

    // 4. Logs and figures.
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let (imu, gps) = (&case.log.imu, &case.log.gps);
    io::write_logs(&args.out, Some(&case.flight.samples), imu, gps)?;
    let files = write_comparison(&args.out, &case, &runs, !args.compare.no_plots)?;
    io::write_text(
        &args.out.join("scenario.toml"),
        &toml::to_string(&scenario)?,
    )?;
    let plots = files
        .iter()
        .filter(|f| f.extension() == Some("png".as_ref()));
    println!("{} plots written", plots.count());

    // 5. The Monte Carlo campaign.
    if args.runs > 1 {
        let mut mc = MonteCarlo::new(args.runs).with_seed(scenario.seed);
        if let Some(n) = args.threads {
            mc = mc.with_threads(n);
        }
        println!(
            "\nMonte Carlo: {} runs (seeds {}…{}), engines {}, initial error {:?}",
            args.runs,
            scenario.seed,
            scenario.seed + args.runs as u64 - 1,
            engines
                .iter()
                .map(|e| e.name())
                .collect::<Vec<_>>()
                .join(","),
            scenario.initial_error
        );
        let report = run_campaign(&scenario, &flight, engines, &mc, &ProgressObserver::new())?;
        let table = campaign_table(&report);
        println!(
            "{} runs ({} failed) on {} threads in {:.1} s\n\n{table}",
            report.runs, report.failed, report.threads, report.wall_time_s
        );
        for (seed, why) in &report.failures {
            println!("  failed: seed {seed}: {why}");
        }
        io::write_text(&args.out.join("montecarlo.md"), &table)?;
    }
    println!(
        "outputs in {} (total wall time {:.2} s)",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn pad_words(scenario: &Scenario, report: Option<&fusekit_models::rd08::pad::PadReport>) -> String {
    let pad = &scenario.pad;
    if pad.duration_s > 0.0 {
        let epochs = report.map_or(String::new(), |r| {
            format!(", {} epochs, {} gated", r.updates, r.rejected)
        });
        format!(
            "{:.0} s pad alignment (zero velocity{}, survey σ {} m / {}°{epochs})",
            pad.duration_s,
            if pad.zero_rate { " and rate" } else { "" },
            pad.position_sigma_m,
            pad.attitude_sigma_deg
        )
    } else {
        "cold start at ignition".to_string()
    }
}
