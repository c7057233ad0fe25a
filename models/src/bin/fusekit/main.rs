//! `fusekit`: simulate the RD-08 flight, simulate sensors from any truth trajectory, run an
//! engine on IMU + GPS logs, and compare engines against a truth file.
//!
//! ```text
//! fusekit simulate --out flight
//! fusekit run --imu flight/imu.csv --gps flight/gps.csv --config flight/scenario.toml --out est
//! fusekit compare --imu flight/imu.csv --gps flight/gps.csv --truth flight/truth.csv \
//!     --config flight/scenario.toml --engines ekf,eskf --out cmp
//! ```
//!
//! The log formats are those of [`fusekit_models::io`]; every command ends by saying where
//! its outputs are. Exit status: 0 done, 1 an error (its message names the file, line,
//! key or time), 2 a usage error.

mod compare;
mod console;
mod logs;
mod outputs;
mod progress;
mod run;
mod simulate;
// The library's scratch-folder guard, for the tests that write output folders: a folder
// removed when its test ends, passed or panicked.
#[cfg(test)]
#[path = "../../test_files.rs"]
mod test_files;

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, Parser, Subcommand};
use fusekit_models::io::ReadOptions;
use fusekit_models::rd08::options::BiasChoice;
use fusekit_models::rd08::Scenario;

use console::{warn, Console};
use outputs::{OutDir, Staging};

/// Any error of a command, as the message printed.
type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// State estimation on flight logs: the paper's 16-state INS + GPS (RD-08 sounding rocket).
///
/// Logs are CSV with a header row, columns matched by name in any order (extra columns
/// ignored): IMU `t, gx, gy, gz, ax, ay, az` (s, rad/s, m/s², body x forward, y right,
/// z down); GPS `t, lat_deg, lon_deg, h_m`; truth `t, lat_deg, lon_deg, h_m, vn, ve, vd,
/// q0, q1, q2, q3, p, q, r, fx, fy, fz` (body→NED quaternion, scalar first; p, q, r body
/// rates relative to NED, rad/s; f the ideal specific force in body axes, m/s²).
#[derive(Parser, Debug)]
#[command(name = "fusekit", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate the RD-08 flight (6-DOF) and its sensors: writes truth.csv, imu.csv,
    /// gps.csv and the scenario.toml used.
    Simulate {
        /// Flight duration from ignition (s; overrides the config's `duration_s`). The
        /// simulation stops at impact.
        #[arg(long, value_parser = positive)]
        duration: Option<f64>,
        #[command(flatten)]
        biases: Biases,
        #[command(flatten)]
        common: Common,
    },
    /// Simulate IMU and GPS logs from any truth trajectory with the paper's sensor models
    /// (Table 2, or the config's [sensors]) and a seed: writes imu.csv, gps.csv and the
    /// scenario.toml used (whose seed and [sensors] fix the true biases).
    Sense {
        /// The truth trajectory (CSV).
        #[arg(long)]
        truth: PathBuf,
        /// Largest gap allowed between truth samples (s).
        #[arg(long, default_value_t = ReadOptions::TRUTH.max_gap_s, value_parser = positive)]
        max_truth_gap: f64,
        #[command(flatten)]
        biases: Biases,
        #[command(flatten)]
        common: Common,
    },
    /// Run one engine on IMU + GPS logs: writes estimates_<engine>.csv (time, 16 states,
    /// 1σ of the 15 tangent states) and innovations_<engine>.csv (ν, NIS, accepted); with
    /// --smooth also estimates_<engine>_smoothed.csv. After a filter error it writes
    /// estimates_<engine>_partial.csv (and innovations) up to the failed step and exits 1.
    Run(run::RunArgs),
    /// Compare engines on IMU + GPS logs against a truth file: prints the RD-08 table
    /// (each engine with GPS, then the first unaided) and writes estimates, innovations,
    /// table.md, the figures and the scenario.toml used. The run covers the truth's span;
    /// the truth must hold a sample at every IMU time in it; the true biases are those of
    /// the config's seed and [sensors] (as `simulate`/`sense` wrote).
    Compare(compare::CompareArgs),
}

/// Options every command takes.
#[derive(Args, Debug)]
struct Common {
    /// Scenario TOML (engine, filter policy, gate, initial σ, sensors, pad; missing keys
    /// take the paper's values, unknown keys are an error).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed (overrides the config's `seed`): sensor noise and initial-estimate draw.
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder (created if missing).
    #[arg(long, default_value = "fusekit-out")]
    out: PathBuf,
    /// Replace existing logs (truth.csv, imu.csv, gps.csv) in the output folder.
    #[arg(long)]
    force: bool,
    /// Fuse every GPS fix: no χ² gate (writes `gate_probability = 1.0`). Without it, a
    /// config that does not set `[filter] gate_probability` gates at 0.9999.
    #[arg(long)]
    no_gate: bool,
}

/// The sensor option of the commands that simulate sensors.
#[derive(Args, Debug)]
struct Biases {
    /// True sensor biases (overrides the config's `[sensors] bias`) [default: paper].
    #[arg(long, value_enum)]
    biases: Option<BiasChoice>,
}

impl Biases {
    /// Sets the scenario's bias model if the option is given.
    fn apply(&self, scenario: &mut Scenario) {
        if let Some(b) = self.biases {
            scenario.sensors.bias = b.model();
        }
    }
}

/// The χ² gate probability of the command line when the config sets none: a consistent
/// filter rejects one fix in 10 000, while a fix hundreds of metres off is refused
/// (the paper's own runs, [`Scenario::default`], fuse every fix).
const DEFAULT_GATE: f64 = 0.9999;

/// Whether the TOML `text` sets `[filter] gate_probability`.
fn sets_gate(text: &str) -> bool {
    text.parse::<toml::Table>().is_ok_and(|t| {
        t.get("filter")
            .and_then(|f| f.as_table())
            .is_some_and(|f| f.contains_key("gate_probability"))
    })
}

/// A gap, duration or size option: a positive number (`inf` allowed).
fn positive(text: &str) -> std::result::Result<f64, String> {
    let v: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v}: must be positive"))
    }
}

impl Common {
    /// The scenario: the config file (or the paper's), with the flags applied by `apply`,
    /// validated as a whole — so the `scenario.toml` written is one the tool accepts.
    fn scenario(&self, apply: impl FnOnce(&mut Scenario)) -> Result<Scenario> {
        let (mut scenario, gate_set) = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
                let scenario = Scenario::from_toml_str(&text)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
                (scenario, sets_gate(&text))
            }
            None => (Scenario::default(), false),
        };
        if self.no_gate {
            scenario.filter.gate_probability = Some(1.0);
        } else if !gate_set {
            scenario.filter.gate_probability = Some(DEFAULT_GATE);
        }
        if let Some(seed) = self.seed {
            scenario.seed = seed;
        }
        apply(&mut scenario);
        scenario
            .validate()
            .map_err(|e| format!("after the command-line options: {e}"))?;
        Ok(scenario)
    }

    /// The output folder, checked for `names` before any work; `inputs` are never written
    /// over.
    fn out_dir(&self, inputs: &[&Path], names: &[String]) -> Result<OutDir> {
        let mut all: Vec<&Path> = inputs.to_vec();
        all.extend(self.config.as_deref());
        let out = OutDir::prepare(&self.out, &all, self.force)?;
        out.check(names)?;
        Ok(out)
    }
}

/// Writes `scenario` as `scenario.toml` into the staging folder; returns its path there.
fn stage_scenario(staging: &Staging, scenario: &Scenario) -> Result<PathBuf> {
    let path = staging.path(SCENARIO_FILE);
    fusekit_models::io::write_text(&path, &toml::to_string(scenario)?)?;
    Ok(path)
}

/// The scenario every command writes.
const SCENARIO_FILE: &str = "scenario.toml";

fn main() {
    let started = Instant::now();
    let mut console = Console::default();
    let result = match Cli::parse().command {
        Command::Simulate {
            duration,
            biases,
            common,
        } => simulate::simulate(duration, &biases, &common, &mut console),
        Command::Sense {
            truth,
            max_truth_gap,
            biases,
            common,
        } => simulate::sense(&truth, max_truth_gap, &biases, &common, &mut console),
        Command::Run(args) => run::run(&args, &mut console),
        Command::Compare(args) => compare::compare(&args, &mut console),
    };
    match result {
        Ok(files) => {
            console.line(format_args!(
                "done in {:.2} s; outputs:",
                started.elapsed().as_secs_f64()
            ));
            for f in files {
                console.line(format_args!("  {}", f.display()));
            }
            if let Some(e) = console.error() {
                warn(format_args!("fusekit: writing to stdout: {e}"));
                std::process::exit(1);
            }
        }
        Err(e) => {
            warn(format_args!("fusekit: {e}"));
            std::process::exit(1);
        }
    }
}
