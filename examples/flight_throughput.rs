//! # Filter throughput on the RD-08 flight with the Monte Carlo harness
//!
//! Simulates the default RD-08 flight once, then filters it `runs` times with the EKF
//! (each run a fresh filter, as a Monte Carlo campaign over filter settings would) on one
//! and on two threads, per covariance backend, and prints runs/s and flights' filter time.
//!
//! ```text
//! cargo run --release --example flight_throughput -- [runs]
//! ```

use fusekit::backend::{Backend, Faer, NalgebraFixed};
use fusekit::run::Recording;
use fusekit::{Engine, MonteCarlo};
use fusekit_models::rd08::{run_flight, CaseError, Rd08Case, Scenario};
use fusekit_models::rocket::Rocket;

fn flight<B: Backend>(scenario: &Scenario, case: &Rd08Case, backend: B) -> Result<f64, CaseError> {
    let imu = &case.log.imu;
    let x0 = scenario.initial_estimate(&case.truth[0]);
    let gps = scenario.gps_model();
    let t_end = imu.last().map_or(0.0, |s| s.t);
    let Engine::Ekf(f) = scenario.build_filter_at(x0, imu[0].t)? else {
        unreachable!("the default scenario runs the EKF")
    };
    let mut f = f.with_backend(backend);
    let run = run_flight(
        &mut f,
        imu,
        &case.log.gps,
        &gps,
        t_end,
        Recording::Every(1),
        &mut (),
    )?;
    Ok(run.wall_time_s)
}

fn campaign<B: Backend>(scenario: &Scenario, case: &Rd08Case, runs: usize) {
    for threads in [1, 2] {
        let mc = MonteCarlo::new(runs).with_seed(1).with_threads(threads);
        let c = mc.run(|_| flight(scenario, case, B::default()));
        let rate = c.runs_per_second;
        let busy: Vec<f64> = c.into_outputs().expect("every flight filters");
        let mean_busy = busy.iter().sum::<f64>() / busy.len() as f64;
        println!(
            "{:<16} {threads} thread(s): {rate:6.1} flights/s; filter calls {:.1} ms per flight",
            B::NAME,
            mean_busy * 1e3
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(100);
    let scenario = Scenario::default();
    let case = scenario.sense(scenario.fly(&Rocket::rd08()?)?)?;
    println!(
        "RD-08: {} IMU samples, {} GPS fixes, {:.1} s",
        case.log.imu.len(),
        case.log.gps.len(),
        case.log.imu.last().map_or(0.0, |s| s.t) - case.log.imu[0].t
    );
    campaign::<NalgebraFixed>(&scenario, &case, runs);
    campaign::<Faer>(&scenario, &case, runs);
    Ok(())
}
