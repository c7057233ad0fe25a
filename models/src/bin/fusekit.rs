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
//! its outputs are.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::{Args, Parser, Subcommand};
use fusekit::run::RunObserver;
use fusekit::EngineKind;
use fusekit::Filter;
use fusekit_models::ins::NX;
use fusekit_models::io::{self, ReadOptions};
use fusekit_models::rd08::pad::{pad_truth, Survey};
use fusekit_models::rd08::{fly_filter, FlightData, FlightObserver, Rd08Case, Scenario};
use fusekit_models::report::{comparison_table, write_comparison, write_run};
use fusekit_models::rocket::Rocket;
use fusekit_models::sensors::simulate_sensors;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::SVector;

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
        #[arg(long, default_value_t = ReadOptions::TRUTH.max_gap_s)]
        max_truth_gap: f64,
        #[command(flatten)]
        common: Common,
    },
    /// Run one engine on IMU + GPS logs: writes estimates_<engine>.csv (time, 16 states,
    /// 1σ of the 15 tangent states) and innovations_<engine>.csv (ν, NIS, accepted); with
    /// --smooth also estimates_<engine>_smoothed.csv.
    Run {
        #[command(flatten)]
        logs: Logs,
        /// Engine (overrides the config's `engine`): ekf, eskf or ukf.
        #[arg(long)]
        engine: Option<EngineKind>,
        /// Also run the fixed-interval smoother (RTS; unscented RTS for the UKF).
        #[arg(long)]
        smooth: bool,
        /// A truth file whose sample at the first IMU time gives the initial state (the
        /// config's `initial_error` then applies). Without it the filter starts at rest on
        /// the RD-08 launch rail (site and rail attitude of the vehicle data).
        #[arg(long)]
        initial: Option<PathBuf>,
        /// Ignore the GPS log (unaided INS).
        #[arg(long)]
        no_gps: bool,
        #[command(flatten)]
        common: Common,
    },
    /// Compare engines on IMU + GPS logs against a truth file: prints the RD-08 table
    /// (each engine with GPS, then the first unaided) and writes estimates, innovations,
    /// table.md and the figures. The truth must hold a sample at every IMU time; the true
    /// biases are those of the config's seed and [sensors] (as `simulate`/`sense` wrote).
    Compare {
        #[command(flatten)]
        logs: Logs,
        /// The truth trajectory (CSV).
        #[arg(long)]
        truth: PathBuf,
        /// Engines to compare, comma-separated: ekf, eskf, ukf.
        #[arg(long, value_delimiter = ',', default_value = "ekf,eskf,ukf")]
        engines: Vec<EngineKind>,
        /// Add each engine's smoothed pass to the comparison.
        #[arg(long)]
        smooth: bool,
        /// Largest gap allowed between truth samples (s).
        #[arg(long, default_value_t = ReadOptions::TRUTH.max_gap_s)]
        max_truth_gap: f64,
        /// Skip the PNG figures.
        #[arg(long)]
        no_plots: bool,
        #[command(flatten)]
        common: Common,
    },
}

/// Options every command takes.
#[derive(Args, Debug)]
struct Common {
    /// Scenario TOML (engine, filter policy, initial σ, sensors; missing keys take the
    /// paper's values).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed (overrides the config's `seed`): sensor noise and initial-estimate draw.
    #[arg(long)]
    seed: Option<u64>,
    /// Flight duration from ignition (s) (`simulate` only; overrides `duration_s`).
    #[arg(long)]
    duration: Option<f64>,
    /// Output folder (created if missing).
    #[arg(long, default_value = "fusekit-out")]
    out: PathBuf,
}

/// The IMU and GPS logs a filter reads.
#[derive(Args, Debug)]
struct Logs {
    /// IMU log (CSV).
    #[arg(long)]
    imu: PathBuf,
    /// GPS log (CSV).
    #[arg(long)]
    gps: PathBuf,
    /// Largest gap allowed between IMU samples (s).
    #[arg(long, default_value_t = ReadOptions::IMU.max_gap_s)]
    max_imu_gap: f64,
    /// Largest gap allowed between GPS fixes (s); shorter outages are coasted through.
    #[arg(long, default_value_t = ReadOptions::GPS.max_gap_s)]
    max_gps_gap: f64,
}

impl Logs {
    fn read(
        &self,
    ) -> Result<(
        Vec<fusekit_models::sensors::ImuSample>,
        Vec<fusekit_models::sensors::GpsFix>,
    )> {
        let imu = (
            self.imu.as_path(),
            ReadOptions {
                max_gap_s: self.max_imu_gap,
            },
        );
        let gps = (
            self.gps.as_path(),
            ReadOptions {
                max_gap_s: self.max_gps_gap,
            },
        );
        Ok(io::read_sensor_logs(imu, gps)?)
    }
}

impl Common {
    /// The scenario: the config file (or the paper's), with the flags applied.
    fn scenario(&self) -> Result<Scenario> {
        let mut scenario = match &self.config {
            Some(path) => Scenario::from_toml_str(
                &std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?,
            )
            .map_err(|e| format!("{}: {e}", path.display()))?,
            None => Scenario::default(),
        };
        if let Some(seed) = self.seed {
            scenario.seed = seed;
        }
        if let Some(d) = self.duration {
            scenario.duration_s = d;
        }
        Ok(scenario)
    }

    fn out_dir(&self) -> Result<&Path> {
        std::fs::create_dir_all(&self.out).map_err(|e| format!("{}: {e}", self.out.display()))?;
        Ok(&self.out)
    }

    fn write_scenario(&self, scenario: &Scenario) -> Result<PathBuf> {
        let path = self.out_dir()?.join("scenario.toml");
        io::write_text(&path, &toml::to_string(scenario)?)?;
        Ok(path)
    }
}

/// A progress bar over the filter's time (drawn only on a terminal).
struct Progress {
    bar: ProgressBar,
    t0: f64,
}

impl Progress {
    fn new() -> Self {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} s of flight ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        Progress { bar, t0: 0.0 }
    }

    fn spinner(message: &str) -> ProgressBar {
        let bar = ProgressBar::new_spinner().with_message(message.to_string());
        bar.enable_steady_tick(Duration::from_millis(100));
        bar
    }
}

impl FlightObserver for Progress {
    fn started(&mut self, label: &str, t_start: f64, t_end: f64) {
        self.t0 = t_start;
        self.bar.reset();
        self.bar
            .set_length((t_end - t_start).max(0.0).ceil() as u64);
        self.bar.set_message(label.to_string());
    }
}

impl RunObserver for Progress {
    fn on_step(&mut self, _k: usize, t: f64) {
        self.bar.set_position((t - self.t0).max(0.0) as u64);
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

fn main() {
    let started = Instant::now();
    let result = match Cli::parse().command {
        Command::Simulate { common } => simulate(&common),
        Command::Sense {
            truth,
            max_truth_gap,
            common,
        } => sense(&truth, max_truth_gap, &common),
        Command::Run {
            logs,
            engine,
            smooth,
            initial,
            no_gps,
            common,
        } => run(&logs, (engine, smooth), initial.as_deref(), no_gps, &common),
        Command::Compare {
            logs,
            truth,
            engines,
            smooth,
            max_truth_gap,
            no_plots,
            common,
        } => compare(
            &logs,
            &truth,
            (&engines, smooth),
            max_truth_gap,
            no_plots,
            &common,
        ),
    };
    match result {
        Ok(files) => {
            println!("done in {:.2} s; outputs:", started.elapsed().as_secs_f64());
            for f in files {
                println!("  {}", f.display());
            }
        }
        Err(e) => {
            eprintln!("fusekit: {e}");
            std::process::exit(1);
        }
    }
}

fn simulate(common: &Common) -> Result<Vec<PathBuf>> {
    let scenario = common.scenario()?;
    let spinner = Progress::spinner("simulating the RD-08 flight (6-DOF, 1 ms RK4)");
    let flight = scenario.fly(&Rocket::rd08()?)?;
    spinner.finish_and_clear();
    let case = scenario.sense(flight)?;
    // With a pad wait the IMU starts before ignition: so does the truth written.
    let first = &case.flight.samples[0];
    let mut truth = pad_truth(first, scenario.pad.duration_s, scenario.sensors.imu_rate_hz);
    truth.extend_from_slice(&case.flight.samples);
    println!(
        "RD-08 flight: {:.2} s, {} truth samples, {} IMU samples, {} GPS fixes",
        case.flight.duration(),
        truth.len(),
        case.log.imu.len(),
        case.log.gps.len()
    );
    let (imu, gps) = (&case.log.imu, &case.log.gps);
    let mut files = io::write_logs(common.out_dir()?, Some(&truth), imu, gps)?;
    files.push(common.write_scenario(&scenario)?);
    Ok(files)
}

fn sense(truth: &Path, max_gap: f64, common: &Common) -> Result<Vec<PathBuf>> {
    let scenario = common.scenario()?;
    let samples = io::read_truth(truth, ReadOptions { max_gap_s: max_gap })?;
    let log = simulate_sensors(&samples, &scenario.sensor_config())?;
    println!(
        "{}: {} truth samples → {} IMU samples, {} GPS fixes (seed {}, gyro bias {} rad/s, accel bias {} m/s²)",
        truth.display(),
        samples.len(),
        log.imu.len(),
        log.gps.len(),
        scenario.seed,
        vec3(&log.true_gyro_bias),
        vec3(&log.true_accel_bias)
    );
    let mut files = io::write_logs(common.out_dir()?, None, &log.imu, &log.gps)?;
    files.push(common.write_scenario(&scenario)?);
    Ok(files)
}

fn vec3(v: &nalgebra::Vector3<f64>) -> String {
    format!("[{:.3e}, {:.3e}, {:.3e}]", v[0], v[1], v[2])
}

/// The true state at the first IMU time `t0`: from a truth file, or at rest on the RD-08
/// launch rail.
fn initial_state(initial: Option<&Path>, t0: f64) -> Result<SVector<f64, NX>> {
    let mut x = SVector::<f64, NX>::zeros();
    match initial {
        Some(path) => {
            let truth = io::read_truth(path, ReadOptions::TRUTH)?;
            let s = truth
                .iter()
                .find(|s| (s.t - t0).abs() <= 1e-3)
                .ok_or_else(|| {
                    format!(
                        "{}: no sample at the first IMU time t = {t0} s",
                        path.display()
                    )
                })?;
            x.fixed_rows_mut::<3>(0).copy_from(&s.v_ned);
            x.fixed_rows_mut::<3>(3)
                .copy_from(&SVector::<f64, 3>::new(s.lat, s.lon, s.h));
            x.fixed_rows_mut::<4>(6).copy_from(&s.q_nb);
        }
        None => {
            let rocket = Rocket::rd08()?;
            let site = &rocket.vehicle().site;
            x[3] = site.latitude_deg.to_radians();
            x[4] = site.longitude_deg.to_radians();
            x[5] = site.height_m;
            x.fixed_rows_mut::<4>(6)
                .copy_from(&rocket.initial_attitude());
        }
    }
    Ok(x)
}

fn run(
    logs: &Logs,
    (engine, smooth): (Option<EngineKind>, bool),
    initial: Option<&Path>,
    no_gps: bool,
    common: &Common,
) -> Result<Vec<PathBuf>> {
    let mut scenario = common.scenario()?;
    if let Some(e) = engine {
        scenario.engine = e;
    }
    scenario.smoother |= smooth;
    let (imu, gps) = logs.read()?;
    let (t0, t1) = (imu[0].t, imu[imu.len() - 1].t);
    let x0 = initial_state(initial, t0)?;
    let name = scenario.engine.name();
    let pad = &scenario.pad;
    // The log's first `duration_s` are the wait on the pad, at the initial state.
    let data = FlightData {
        imu: &imu,
        gps: (!no_gps).then_some(&gps[..]),
        start: t0,
        ignition: t0 + pad.duration_s,
        end: t1,
        survey: Survey::of(&x0),
    };
    let mut progress = Progress::new();
    progress.started(name, t0 + pad.duration_s, t1);
    let (filter, run) = fly_filter(
        &scenario,
        scenario.initial_estimate(&x0),
        &data,
        &mut progress,
    )?;
    drop(progress);
    if pad.duration_s > 0.0 {
        println!(
            "pad alignment: {:.1} s, {} epochs, {} pseudo-measurements gated, {} GPS fixes of the wait not fused",
            pad.duration_s, run.pad.updates, run.pad.rejected, run.gps_unused
        );
    }
    let p = filter.covariance();
    println!(
        "{}: {} IMU steps over {:.2} s, {} GPS fixes fused, {} gated; final 1σ position N/E/D {:.2e} rad / {:.2e} rad / {:.2} m; filter time {:.2} s",
        name.to_uppercase(),
        run.steps,
        t1 - t0,
        run.innovations.len() - run.rejected(),
        run.rejected(),
        p[(3, 3)].sqrt(),
        p[(4, 4)].sqrt(),
        p[(5, 5)].sqrt(),
        run.wall_time_s
    );
    let mut files = write_run(common.out_dir()?, name, &run)?;
    if scenario.smoother {
        if let Some(smoothed) = run.smoothed_run() {
            println!("smoothed in {:.2} s", run.smooth_time_s);
            files.extend(write_run(
                common.out_dir()?,
                &format!("{name}_smoothed"),
                &smoothed,
            )?);
        }
    }
    files.push(common.write_scenario(&scenario)?);
    Ok(files)
}

fn compare(
    logs: &Logs,
    truth: &Path,
    (engines, smooth): (&[EngineKind], bool),
    max_truth_gap: f64,
    no_plots: bool,
    common: &Common,
) -> Result<Vec<PathBuf>> {
    if engines.is_empty() {
        return Err("--engines: give at least one engine".into());
    }
    let mut scenario = common.scenario()?;
    scenario.smoother |= smooth;
    let (imu, gps) = logs.read()?;
    let samples = io::read_truth(
        truth,
        ReadOptions {
            max_gap_s: max_truth_gap,
        },
    )?;
    let biases = scenario.sensor_config().biases();
    let case = Rd08Case::from_logs(&samples, &imu, gps, biases)?;
    let runs = scenario.compare(&case, engines, &mut Progress::new())?;
    println!(
        "\nseed {}, {:.2} s, {} IMU samples, {} GPS fixes, initial error {:?}\n",
        scenario.seed,
        case.flight.duration(),
        case.log.imu.len(),
        case.log.gps.len(),
        scenario.initial_error
    );
    println!("{}", comparison_table(&runs));
    let files = write_comparison(common.out_dir()?, &case, &runs, !no_plots)?;
    Ok(files)
}
