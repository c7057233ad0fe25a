//! # A Monte Carlo consistency campaign
//!
//! Runs a seeded campaign of fusekit's EKF on a linear-Gaussian constant-velocity target
//! (so the filter *is* the Kalman filter), on one thread and then on two, and prints the
//! throughput of each, that the results are identical, and the ANEES / ANIS / RMS verdict.
//!
//! ```text
//! cargo run --release --example montecarlo -- [runs] [steps]
//! ```

use fusekit::montecarlo::{Anees, MonteCarlo, PooledAnis, Rms, RunIndex};
use fusekit::stats::nees;
use fusekit::{
    Discrete, DiscreteProcessModel, Ekf, Euclidean, Filter, FilterError, MeasurementModel,
    ProcessNoise, Scalar,
};
use nalgebra::{Matrix1, Matrix2, SVector, Vector1, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const DT: f64 = 1.0;
const Q: f64 = 0.5;
const R: f64 = 4.0;

/// x = [position, velocity], exact constant-velocity step.
struct ConstantVelocity;

impl DiscreteProcessModel<2, 0> for ConstantVelocity {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        _u: &SVector<S, 0>,
        _t: f64,
        dt: f64,
    ) -> SVector<S, 2> {
        Vector2::new(x[0] + x[1] * dt, x[1])
    }
}

/// z = position + noise.
struct Position;

impl MeasurementModel<2, 1> for Position {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        Vector1::new(x[0])
    }
    fn noise(&self) -> Matrix1<f64> {
        Matrix1::new(R)
    }
}

/// Per-run output: NEES and NIS after each update, position and velocity errors.
type Trace = (Vec<f64>, Vec<f64>, Vec<[f64; 2]>);

fn one_run(run: RunIndex, steps: usize) -> Result<Trace, FilterError> {
    let mut rng = ChaCha8Rng::seed_from_u64(run.seed);
    let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
    let q = Q * Matrix2::new(DT.powi(3) / 3.0, DT.powi(2) / 2.0, DT.powi(2) / 2.0, DT);
    let lq = q.cholesky().expect("Q is positive definite").l();
    let p0 = Matrix2::new(25.0, 0.0, 0.0, 4.0);
    let x0 = Vector2::new(0.0, 1.0);
    let mut truth = x0 + Vector2::new(5.0 * normal(), 2.0 * normal());
    let noise = ProcessNoise::per_step(q);
    let mut ekf = Ekf::ekf(Discrete(ConstantVelocity), Euclidean, x0, p0, noise, 0.0)?;
    let (mut nees_k, mut nis_k, mut errors) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        truth = Vector2::new(truth[0] + truth[1] * DT, truth[1])
            + lq * Vector2::new(normal(), normal());
        ekf.predict(&SVector::<f64, 0>::zeros(), DT)?;
        let z = Vector1::new(truth[0] + R.sqrt() * normal());
        nis_k.push(ekf.update(&Position, &z)?.nis);
        let e = truth - ekf.estimate();
        nees_k.push(nees(&e, &ekf.covariance()).unwrap_or(f64::NAN));
        errors.push([e[0], e[1]]);
    }
    Ok((nees_k, nis_k, errors))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let runs: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(2000);
    let steps: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(500);

    let mut outputs = Vec::new();
    for threads in [1, 2] {
        let mc = MonteCarlo::new(runs)
            .with_seed(1)
            .with_threads(threads)
            .with_progress(true);
        let campaign = mc.run(|run| one_run(run, steps));
        println!(
            "{threads} thread(s): {runs} runs × {steps} steps in {:.3} s = {:.0} runs/s",
            campaign.wall_time.as_secs_f64(),
            campaign.runs_per_second
        );
        outputs.push((campaign.runs_per_second, campaign.into_outputs()?));
    }
    let (rate1, traces) = &outputs[0];
    println!(
        "speed-up on 2 threads: {:.2}×; results identical: {}",
        outputs[1].0 / rate1,
        outputs[1].1 == *traces
    );

    let nees_runs: Vec<_> = traces.iter().map(|t| t.0.clone()).collect();
    let nis_runs: Vec<_> = traces.iter().map(|t| t.1.clone()).collect();
    let error_runs: Vec<_> = traces.iter().map(|t| t.2.clone()).collect();
    let anees = Anees::new(&nees_runs, 2, 0.95)?;
    let anis = PooledAnis::new(&nis_runs, 1, 0.95)?;
    let rms = Rms::new(&error_runs)?;
    let (lo, hi) = anees.nominal_bounds;
    println!(
        "ANEES {:.3} (95 % bounds [{lo:.3}, {hi:.3}], {:.1} % of steps inside); \
         pooled ANIS {:.4} in [{:.4}, {:.4}]; RMS position {:.3} m, velocity {:.3} m/s",
        anees.time_average,
        100.0 * anees.fraction_inside,
        anis.mean,
        anis.bounds.0,
        anis.bounds.1,
        rms.overall[0],
        rms.overall[1]
    );
    Ok(())
}
