//! # One filter step, repeated: a harness for instruction-count profiles
//!
//! Warms a filter on the first 10 s of the default RD-08 flight, then runs `steps` IMU
//! predicts (each on a fresh clone of the warmed filter) in batches of 500 and prints the
//! median and the fastest batch's wall time per predict. A third argument `update` runs
//! GPS updates (the next fix) instead.
//! Wall time on a shared machine is noisy; instruction counts are not. The difference of
//! two callgrind runs is the cost of `steps` predicts alone (BENCHMARKS.md):
//!
//! ```text
//! cargo build --release --example step_profile
//! valgrind --tool=callgrind --callgrind-out-file=cg.0 target/release/examples/step_profile 0 ekf
//! valgrind --tool=callgrind --callgrind-out-file=cg.1 target/release/examples/step_profile 2000 ekf
//! callgrind_annotate cg.0 | head; callgrind_annotate cg.1 | head   # (total₁ − total₀) / 2000
//! ```

use fusekit::run::Recording;
use fusekit::{EngineKind, Filter};
use fusekit_models::rd08::imu::imu_input;
use fusekit_models::rd08::{run_flight, Scenario};
use fusekit_models::rocket::Rocket;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let steps: usize = args
        .next()
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(20_000);
    let engine: EngineKind = args
        .next()
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or_default();
    let scenario = Scenario::default().with_engine(engine);
    let case = scenario.sense(scenario.fly(&Rocket::rd08()?)?)?;
    let imu = &case.log.imu;
    let k = 1000;
    let mut filter =
        scenario.build_filter_at(scenario.initial_estimate(&case.truth[0]), imu[0].t)?;
    // The runner refuses fixes outside its span: those of the warm-up only.
    let gps = &case.log.gps;
    let warm_up = &gps[..gps.partition_point(|f| f.t <= imu[k].t + 1e-9)];
    run_flight(
        &mut filter,
        imu,
        warm_up,
        &scenario.gps_model(),
        imu[k].t,
        Recording::Final,
        &mut (),
    )?;
    let update = args.next().is_some_and(|a| a == "update");
    let u = imu_input(&imu[k], &imu[k + 1]);
    let z = match gps.iter().find(|f| f.t > imu[k].t) {
        Some(fix) => nalgebra::Vector3::new(fix.lat, fix.lon, fix.h),
        None if update => return Err("no GPS fix after the warm-up".into()),
        None => nalgebra::Vector3::zeros(),
    };
    let gps = scenario.gps_model();
    // Batches of 500 predicts: the median and the fastest batch (the machine is shared;
    // the fastest batch is the least disturbed one, for A/B comparisons).
    let mut checksum = 0.0;
    let mut batches = Vec::new();
    let mut done = 0;
    while done < steps {
        let n = (steps - done).min(500);
        let start = std::time::Instant::now();
        for _ in 0..n {
            let mut f = filter.clone();
            if update {
                f.update(&gps, std::hint::black_box(&z))?;
            } else {
                f.predict(std::hint::black_box(&u), 0.01)?;
            }
            checksum += f.estimate()[0];
        }
        batches.push(start.elapsed().as_secs_f64() / n as f64 * 1e6);
        done += n;
    }
    batches.sort_by(f64::total_cmp);
    let (median, fastest) = match batches.as_slice() {
        [] => (0.0, 0.0),
        b => (b[b.len() / 2], b[0]),
    };
    println!(
        "{engine:?}: {steps} {}, {median:.3} µs each (median batch; fastest {fastest:.3}; \
         clone included; checksum {checksum:.6})",
        if update { "updates" } else { "predicts" }
    );
    Ok(())
}
