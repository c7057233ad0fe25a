//! The iterated (Gauss–Newton) smoother against the error-state RTS smoother on RD-08, over
//! a range of seeds from the paper's cold start: per-axis attitude RMS, velocity RMS, mean
//! NEES, the Gauss–Newton steps and the smoother's wall time.
//!
//! The RTS smoother linearises once, about the filter's trajectory, which is degrees off
//! in attitude for most of the flight; the iterated smoother relinearises about its own
//! estimate until the Gauss–Newton step vanishes: the batch MAP trajectory. `--exact`
//! adds a second iterated smoother whose Jacobians are those of the RK4 step itself
//! (`Transition::ExactStep`) rather than of the Euler map, to show what that approximation
//! changes.
//!
//! ```text
//! cargo run --release --example iterated_smoother -- --runs 20
//! ```

use std::time::Instant;

use clap::Parser;
use fusekit::run::{IteratedSmoothing, Recording};
use fusekit::{Continuous, FilterBuilder, Transition};
use fusekit_models::ins::{Ins, InsSpace, NE, NU, NX};
use fusekit_models::rd08::metrics::{run_metrics, RunMetrics};
use fusekit_models::rd08::{
    iterated_flight, iterated_flight_from, run_flight, FilterRun, Rd08Case, Scenario,
};
use fusekit_models::rocket::Rocket;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

#[derive(Parser, Debug)]
#[command(about)]
struct Args {
    /// Seeds `seed … seed + runs − 1`.
    #[arg(long, default_value_t = 20)]
    runs: u64,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Flight duration analysed, from ignition (s).
    #[arg(long, default_value_t = Scenario::default().duration_s)]
    duration: f64,
    /// Also run the iterated smoother with the RK4 step's exact Jacobians.
    #[arg(long)]
    exact: bool,
    /// Convergence threshold of the Gauss–Newton step, in filtered σ.
    #[arg(long, default_value_t = IteratedSmoothing::default().tolerance)]
    tolerance: f64,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("iterated_smoother: {e}");
        std::process::exit(1);
    }
}

/// One row's sums over the seeds: attitude RMS per axis, velocity RMS, mean NEES, time.
#[derive(Default)]
struct Sums {
    attitude: [f64; 3],
    velocity: f64,
    nees: f64,
    time_s: Vec<f64>,
    iterations: usize,
}

impl Sums {
    fn add(&mut self, m: &RunMetrics, time_s: f64) {
        for (a, v) in self.attitude.iter_mut().zip(m.attitude_deg.rms.iter()) {
            *a += v;
        }
        self.velocity += m.velocity.rms_norm();
        self.nees += m.mean_nees;
        self.time_s.push(time_s);
    }
}

fn run(args: Args) -> Result<()> {
    if args.runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    let settings = IteratedSmoothing::default().with_tolerance(args.tolerance);
    settings.validate()?;
    let rocket = Rocket::rd08()?;
    let base = Scenario::default()
        .with_smoother(true)
        .with_duration_s(args.duration);
    base.validate()?;
    let flight = base.fly(&rocket)?;
    let mut labels = vec!["ESKF + GPS", "ESKF + GPS + RTS", "GPS + IEKS"];
    if args.exact {
        labels.push("GPS + IEKS (exact RK4 Jacobians)");
    }
    let mut sums: Vec<Sums> = labels.iter().map(|_| Sums::default()).collect();
    println!(
        "RD-08, {} s, the paper's cold start, seeds {}…{}: attitude RMS x/y/z (deg), velocity RMS (m/s), mean NEES (15 dof), Gauss–Newton steps\n",
        args.duration,
        args.seed,
        args.seed + args.runs - 1
    );
    for seed in args.seed..args.seed + args.runs {
        let scenario = base.clone().with_seed(seed);
        let case = scenario.sense(flight.clone())?;
        let t0 = case.log.imu.first().ok_or("no IMU samples")?.t;
        let x0 = scenario.initial_estimate(&case.truth[0]);
        let builder = scenario.builder(x0, t0);

        let mut eskf = builder.eskf()?;
        let mut filtered = fly(&mut eskf, &scenario, &case)?;
        let started = Instant::now();
        filtered.smoothed = Some(fusekit::run::smooth(&eskf, &filtered.estimates, 1e-9)?);
        let rts_time = started.elapsed().as_secs_f64();
        let score = |run: &FilterRun| run_metrics(run, &case.truth, case.bias_sizes());
        sums[0].add(&score(&filtered), filtered.wall_time_s);
        let rts = filtered.smoothed_run().ok_or("no smoothed run")?;
        sums[1].add(&score(&rts), rts_time);

        let mut line = format!("seed {seed:3}:");
        let data = scenario.flight_data(&case, true)?;
        let grid = &filtered.estimates;
        let mut iterated = vec![iterated_flight(
            &scenario, &settings, &grid[0], &data, grid,
        )?];
        if args.exact {
            let exact = FilterBuilder::new(
                Continuous {
                    transition: Transition::ExactStep,
                    ..Continuous::new(Ins)
                },
                InsSpace::default(),
            )
            .initial_ambient(x0, scenario.p0_ambient())
            .noise(scenario.process_noise())
            .at(t0)
            .config(scenario.kalman_config())
            .nominal_pass()?;
            iterated.push(iterated_flight_from(
                &scenario, &settings, exact, &data, grid,
            )?);
        }
        for (k, run) in iterated.into_iter().enumerate() {
            let report = run.iterated.ok_or("no Gauss–Newton report")?;
            let (iterations, stop, time_s) = (report.iterations, report.stop, run.wall_time_s);
            let m = score(&run);
            sums[2 + k].add(&m, time_s);
            sums[2 + k].iterations += iterations;
            line += &format!(
                " {}: {:.2} / {:.2} / {:.2}°, NEES {:.1}, {iterations} steps ({stop}), {:.2} s;",
                labels[2 + k],
                m.attitude_deg.rms[0],
                m.attitude_deg.rms[1],
                m.attitude_deg.rms[2],
                m.mean_nees,
                time_s
            );
        }
        println!("{line}");
    }
    let n = args.runs as f64;
    println!("\n| | attitude RMS x / y / z (deg) | velocity RMS (m/s) | mean NEES | median time (s) | mean Gauss–Newton steps |");
    println!("|---|---|---|---|---|---|");
    for (label, s) in labels.iter().zip(&mut sums) {
        s.time_s.sort_by(f64::total_cmp);
        let steps = if label.contains("IEKS") {
            format!("{:.1}", s.iterations as f64 / n)
        } else {
            "—".into()
        };
        println!(
            "| {label} | {:.2} / {:.2} / {:.2} | {:.3} | {:.1} | {:.3} | {steps} |",
            s.attitude[0] / n,
            s.attitude[1] / n,
            s.attitude[2] / n,
            s.velocity / n,
            s.nees / n,
            s.time_s[s.time_s.len() / 2],
        );
    }
    Ok(())
}

/// The ESKF through the case's flight, recording every step for its smoother.
fn fly(
    eskf: &mut fusekit::Eskf<Continuous<Ins>, InsSpace, NX, NE, NU>,
    scenario: &Scenario,
    case: &Rd08Case,
) -> Result<FilterRun> {
    use fusekit::Smoother;
    eskf.record_history(true);
    let imu = &case.log.imu;
    let t_end = imu.last().map_or(f64::NAN, |s| s.t);
    let gps = scenario.gps_model();
    Ok(run_flight(
        eskf,
        imu,
        &case.log.gps,
        &gps,
        t_end,
        Recording::Every(1),
        &mut (),
    )?)
}
