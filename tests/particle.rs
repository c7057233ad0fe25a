//! The bootstrap particle filter: on a linear-Gaussian model its mean and covariance
//! converge to the Kalman filter's as the particles grow, at the Monte Carlo rate; it is
//! reproducible from its seed and the same on 1 or 2 threads; a gated measurement leaves it
//! as it was; it resamples when the effective sample size falls below its threshold.

use fusekit::engine::{ParticleConfig, ParticleFilter};
use fusekit::{
    Discrete, DiscreteProcessModel, Euclidean, Filter, FilterBuilder, Gate, MeasurementModel,
    ProcessNoise, Scalar,
};
use nalgebra::{SMatrix, SVector, Vector1, Vector2};

use crate::common::linear::LinePosition;

/// A constant-velocity body on a line, x = [p, v], the acceleration input held over the
/// step (the exact discretisation, so the Kalman filter is exact too; the shared `CvLine`
/// is the continuous model, left to the filter's integrator).
#[derive(Clone, Debug, serde::Serialize)]
struct Line;

impl DiscreteProcessModel<2, 1> for Line {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
        dt: f64,
    ) -> SVector<S, 2> {
        Vector2::new(x[0] + x[1] * dt + u[0] * (0.5 * dt * dt), x[1] + u[0] * dt)
    }
}

/// Its position, σ = 0.5 m.
const POSITION: LinePosition = LinePosition { variance: 0.25 };

const DT: f64 = 0.1;

fn builder() -> FilterBuilder<Discrete<Line>, Euclidean, 2, 2, 1> {
    FilterBuilder::new(Discrete(Line), Euclidean)
        .initial(
            Vector2::new(0.0, 1.0),
            SMatrix::from_diagonal(&Vector2::new(1.0, 0.5)),
        )
        // Acceleration noise 0.3 m/s² per step.
        .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(0.09)))
}

/// Twenty steps with a fix at each: the same data for every filter.
fn data() -> Vec<(Vector1<f64>, Vector1<f64>)> {
    (1..=20)
        .map(|k| {
            let t = k as f64 * DT;
            let u = Vector1::new(0.2 * (3.0 * t).sin());
            let z = Vector1::new(t + 0.4 * (7.0 * t).cos());
            (u, z)
        })
        .collect()
}

fn fly<F: Filter<2, 2, 1>>(f: &mut F) {
    for (u, z) in data() {
        f.predict(&u, DT).unwrap();
        f.update(&POSITION, &z).unwrap();
    }
}

fn particle(config: ParticleConfig) -> ParticleFilter<Discrete<Line>, Euclidean, 2, 2, 1> {
    builder().particle_config(config).particle().unwrap()
}

fn bits<F: Filter<2, 2, 1>>(f: &F) -> Vec<u64> {
    f.estimate()
        .iter()
        .chain(f.covariance().iter())
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn on_a_linear_gaussian_model_it_converges_to_the_kalman_filter() {
    let mut kf = builder().ekf().unwrap();
    fly(&mut kf);
    let (mean, cov) = (kf.estimate(), kf.covariance());
    let sd = cov.diagonal().map(f64::sqrt);
    let mut errors = Vec::new();
    for n in [300, 3_000, 30_000] {
        let mut pf = particle(ParticleConfig::default().with_particles(n).with_seed(11));
        fly(&mut pf);
        let mean_error = (pf.estimate() - mean).component_div(&sd).amax();
        let var_error = (pf.covariance().diagonal() - cov.diagonal())
            .component_div(&cov.diagonal())
            .amax();
        // The Monte Carlo error of a mean over an effective sample of at least n/2 is
        // σ/√(n/2) and of a variance √2·σ²/√(n/2); resampling over twenty steps and the
        // maximum over two coordinates leave a margin: 6 of those standard errors.
        let se = 1.0 / (n as f64 / 2.0).sqrt();
        assert!(
            mean_error < 6.0 * se,
            "{n} particles: mean off by {mean_error:.4} σ"
        );
        assert!(
            var_error < 6.0 * 2f64.sqrt() * se,
            "{n} particles: variance off by {var_error:.4}"
        );
        errors.push(mean_error.max(var_error));
    }
    println!(
        "largest error (σ or relative variance) at 300, 3 000, 30 000 particles: {errors:.4?}"
    );
    // A hundred times the particles: a tenth of the error expected; a third leaves each
    // of the two estimates a factor √3 of Monte Carlo luck.
    assert!(errors[2] < errors[0] / 3.0, "{errors:?}");
}

#[test]
fn it_is_reproducible_from_its_seed_and_the_same_on_one_or_two_threads() {
    let config = ParticleConfig::default().with_particles(2_000).with_seed(5);
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut pf = particle(config);
                fly(&mut pf);
                (bits(&pf), pf.resamples())
            })
    };
    let (one, resamples) = on(1);
    assert!(resamples > 0, "the run must resample to test its draws");
    assert_eq!(on(2), (one.clone(), resamples));
    let mut other = particle(config.with_seed(6));
    fly(&mut other);
    assert_ne!(bits(&other), one, "another seed draws other particles");
}

#[test]
fn a_gated_measurement_leaves_the_filter_as_it_was() {
    let mut pf = particle(
        ParticleConfig::default()
            .with_particles(500)
            .with_gate_probability(Some(0.999)),
    );
    pf.predict(&Vector1::new(0.0), DT).unwrap();
    let before = serde_json::to_string(&pf).unwrap();
    let record = pf.update(&POSITION, &Vector1::new(100.0)).unwrap();
    assert!(!record.accepted, "NIS {}", record.nis);
    assert_eq!(serde_json::to_string(&pf).unwrap(), before);
    // Ungated, the same fix is fused.
    let record = pf.update_gated(&POSITION, &Vector1::new(100.0), Gate::Off);
    assert!(record.is_ok_and(|r| r.accepted));
}

#[test]
fn it_resamples_below_its_effective_sample_size_threshold() {
    let n = 1_000;
    let mut never = particle(
        ParticleConfig::default()
            .with_particles(n)
            .with_resample_threshold(0.0),
    );
    let mut always = particle(
        ParticleConfig::default()
            .with_particles(n)
            .with_resample_threshold(1.0),
    );
    let mut regularised = particle(
        ParticleConfig::default()
            .with_particles(n)
            .with_resample_threshold(1.0)
            .with_regularization(Some(1.0)),
    );
    fly(&mut never);
    fly(&mut always);
    fly(&mut regularised);
    assert_eq!(never.resamples(), 0);
    assert!(
        never.effective_sample_size() < n as f64 / 2.0,
        "{}",
        never.effective_sample_size()
    );
    assert_eq!(always.resamples(), 20);
    // Equal weights after the last resampling: 1/Σ(1/n)² = n, to the sum's round-off.
    assert!((always.effective_sample_size() / n as f64 - 1.0).abs() < 1e-12);
    // Resampling duplicates particles; the kernel spreads the copies again.
    let distinct = |pf: &ParticleFilter<Discrete<Line>, Euclidean, 2, 2, 1>| {
        let mut xs: Vec<u64> = pf.particles().0.iter().map(|x| x[0].to_bits()).collect();
        xs.sort_unstable();
        xs.dedup();
        xs.len()
    };
    assert!(distinct(&always) < n, "resampling copies particles");
    assert_eq!(distinct(&regularised), n);
}

#[test]
fn invalid_settings_are_refused() {
    for (config, what) in [
        (
            ParticleConfig::default().with_particles(0),
            "at least one particle",
        ),
        (
            ParticleConfig::default().with_resample_threshold(1.5),
            "resample threshold",
        ),
        (
            ParticleConfig::default().with_regularization(Some(0.0)),
            "bandwidth",
        ),
        (
            ParticleConfig::default().with_gate_probability(Some(1.0)),
            "gate probability",
        ),
    ] {
        let e = builder().particle_config(config).particle().unwrap_err();
        assert!(e.to_string().contains(what), "{e}");
    }
}

/// A fix a thousand times more precise than the cloud leaves one particle with the weight:
/// the regularisation kernel is then flat along the directions the survivors share, and
/// the filter runs on.
#[test]
fn regularisation_survives_a_degenerate_cloud() {
    struct Sharp;
    impl MeasurementModel<2, 1> for Sharp {
        fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
            Vector1::new(x[0])
        }
        fn noise(&self) -> SMatrix<f64, 1, 1> {
            SMatrix::<f64, 1, 1>::new(1e-6)
        }
    }
    let mut pf = particle(
        ParticleConfig::default()
            .with_particles(200)
            .with_regularization(Some(1.0)),
    );
    pf.predict(&Vector1::new(0.0), DT).unwrap();
    pf.update(&Sharp, &Vector1::new(0.3)).unwrap();
    assert_eq!(pf.resamples(), 1);
    assert!(pf.covariance().iter().all(|v| v.is_finite()));
    fly(&mut pf);
}

/// The piecewise-constant-acceleration `Q = σ² g gᵀ` (g = [Δt²/2, Δt]) is rank one: the
/// particles take it through its eigen square root, and their spread after one step from
/// a point is that `Q`, to the Monte Carlo error of 20 000 particles.
#[test]
fn a_rank_one_process_noise_is_drawn_as_it_is() {
    let g = Vector2::new(0.5 * DT * DT, DT);
    let q = g * g.transpose() * 0.09;
    let mut pf = FilterBuilder::new(Discrete(Line), Euclidean)
        .initial(Vector2::new(0.0, 1.0), SMatrix::zeros())
        .noise(ProcessNoise::per_step(q))
        .particle_config(
            ParticleConfig::default()
                .with_particles(20_000)
                .with_seed(2),
        )
        .particle()
        .unwrap();
    pf.predict(&Vector1::new(0.0), DT).unwrap();
    let cov = pf.covariance();
    // Each entry of a sample covariance of n Gaussian draws has a standard error of at most
    // √(2/n) of the variances' scale: 6 of those.
    let bound = 6.0 * (2.0 / 20_000f64).sqrt() * q.amax();
    assert!((cov - q).amax() < bound, "{cov} vs {q}");
    // Rank one: the spread has no second direction.
    assert!(cov.determinant().abs() < 1e-9 * q.amax().powi(2));
}
