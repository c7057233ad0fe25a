//! `fusekit compare`: engines side by side against a truth file.

use std::path::{Path, PathBuf};

use clap::Args;
use fusekit::EngineKind;
use fusekit_models::io::{self, ReadOptions};
use fusekit_models::rd08::flight::{aided_label, label_stem, smoothed_label};
use fusekit_models::rd08::imm::imm_label;
use fusekit_models::rd08::options::CompareOptions;
use fusekit_models::rd08::{Rd08Case, ITERATED_LABEL, UNAIDED_LABEL};
use fusekit_models::report::{
    comparison_table, run_files, write_comparison, FIGURE_FILES, TABLE_FILE,
};

use crate::console::Console;
use crate::logs::{located, LogArgs};
use crate::progress::Progress;
use crate::{positive, stage_scenario, Common, Result, SCENARIO_FILE};

/// Every file a comparison may write: a new comparison into the same folder replaces or
/// removes them all, so no figure or run of an earlier one is left to look current. The
/// fixed-lag runs' names carry their lag, so those of `out` are found by their pattern.
fn comparison_outputs(out: &Path) -> Vec<String> {
    let labels = EngineKind::ALL
        .iter()
        .flat_map(|&e| {
            [aided_label(e), imm_label(e)]
                .into_iter()
                .chain(smoothed_label(e))
        })
        .chain([UNAIDED_LABEL.to_string(), ITERATED_LABEL.to_string()]);
    let mut names: Vec<String> = labels.flat_map(|l| run_files(&label_stem(&l))).collect();
    let fixed_lag = |name: &str| {
        let [estimates, innovations] = run_files("");
        (name.starts_with(estimates.trim_end_matches(".csv"))
            || name.starts_with(innovations.trim_end_matches(".csv")))
            && name.contains("_gps_fl_")
            && name.ends_with(".csv")
    };
    if let Ok(entries) = std::fs::read_dir(out) {
        names.extend(
            entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|name| fixed_lag(name)),
        );
    }
    names.extend(FIGURE_FILES.iter().map(|f| f.to_string()));
    names.extend([TABLE_FILE.to_string(), SCENARIO_FILE.to_string()]);
    names
}

/// `fusekit compare`'s options.
#[derive(Args, Debug)]
pub struct CompareArgs {
    #[command(flatten)]
    logs: LogArgs,
    /// The truth trajectory (CSV).
    #[arg(long)]
    truth: PathBuf,
    #[command(flatten)]
    options: CompareOptions,
    /// Largest gap allowed between truth samples (s).
    #[arg(long, default_value_t = ReadOptions::TRUTH.max_gap_s, value_parser = positive)]
    max_truth_gap: f64,
    #[command(flatten)]
    common: Common,
}

/// `fusekit compare`.
pub fn compare(args: &CompareArgs, console: &mut Console) -> Result<Vec<PathBuf>> {
    let common = &args.common;
    let mut scenario = common.scenario(|_| {})?;
    let options = &args.options;
    options.apply(&mut scenario)?;
    let engines = options.engines()?;
    let mut inputs = args.logs.inputs();
    inputs.push(args.truth.as_path());
    let names = comparison_outputs(&common.out);
    let out = common.out_dir(&inputs, &names)?;
    if args.logs.no_gps {
        return Err("--no-gps: compare always runs the engines with GPS and the first unaided; give the GPS log".into());
    }
    let logs = args.logs.read(&scenario)?;
    let samples = io::read_truth(&args.truth, ReadOptions::new(args.max_truth_gap))?;
    let biases = scenario.sensor_config().biases();
    let gps = logs
        .gps
        .as_ref()
        .map_or_else(Vec::new, |g| g.samples.clone());
    let case = Rd08Case::from_logs(&samples, &logs.imu.samples, gps, biases)?;
    let runs = scenario
        .compare(&case, engines, &mut Progress::new())
        .map_err(|e| located(&e, &logs))?;
    let steps = runs.first().map_or(0, |r| r.run.steps);
    // The IMU samples the runs flew: the truth's span, and the pad wait before it.
    let from = case.flight.samples.first().map_or(f64::NAN, |s| s.t) - scenario.pad.duration_s;
    let to = case.flight.samples.last().map_or(f64::NAN, |s| s.t);
    let unused = logs
        .imu
        .samples
        .iter()
        .filter(|s| s.t < from - 1e-9 || s.t > to + 1e-9)
        .count();
    console.line(format_args!(
        "\nseed {}, {:.2} s, {steps} IMU steps ({} IMU samples of the log outside the truth's span and pad wait not used), {} GPS fixes, initial error {:?}\n",
        scenario.seed,
        case.flight.duration(),
        unused,
        case.log.gps.len(),
        scenario.initial_error
    ));
    console.line(comparison_table(&runs));
    let staging = out.stage()?;
    let mut files = write_comparison(staging.dir(), &case, &runs, !options.no_plots)?;
    files.push(stage_scenario(&staging, &scenario)?);
    staging.commit(&files, &names)
}
