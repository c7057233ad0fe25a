//! Backends side by side, in one run (`cargo bench --bench backends`):
//!
//! - `kernel_16`: the bare covariance kernels at n = 16, m = 3 — predict `ΦPΦᵀ + Q` and
//!   the Joseph update — on each backend, and faer's allocating operator API for contrast;
//! - `ins_predict_pieces`: the parts of one EKF predict on the INS, timed alone;
//! - `ins_step`: one IMU step (predict: RK4, autodiff Φ and G, Q, covariance) and one GPS
//!   update of every engine on the 16-state INS of `fusekit-models`, per backend (the
//!   particle filter, which has no covariance algebra, once);
//! - `rd08_flight`: a whole RD-08 flight (the default scenario, 100 Hz IMU, 10 Hz GPS)
//!   filtered by the EKF and by the UKF (and, unrecorded, by the ESKF, the iterated EKFs,
//!   the square-root UKF and the particle filter, whose 1 000 particles propagate on
//!   rayon's pool), and smoothed — the error-state RTS (`eskf_rts`, filter and smoother),
//!   the fixed-lag smoother's every estimate 2 s late (`eskf_fixed_lag_2s`), the
//!   boost/coast IMM over two error-state EKFs (`eskf_imm`) and the
//!   iterated smoother to convergence (`ieks`) — on one thread otherwise, through the runner
//!   (`run_flight`) with every estimate recorded (`Recording::Every(1)`) and with the final
//!   one only (`Recording::Final`: the filtering alone), beside a hand-written loop making
//!   the same filter calls (`…_hand_loop`: what the runner's bookkeeping is measured
//!   against); `cargo bench --bench backends -- rd08_flight` runs this group alone;
//! - `sweep_kernel/{predict,joseph}` and `sweep_ekf/{predict,update}`: the same at
//!   n = 6 … 512 on the coupled-oscillator model ([`fusekit::synthetic`]), per backend.
//!
//! Everything runs on a thread with a 1 GiB stack: the engines keep their matrices as
//! fixed-size `SMatrix` values, 2 MiB each at n = 512.
//! Quick run: `cargo bench --bench backends -- --warm-up-time 1 --measurement-time 3`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BatchSize, BenchmarkId, Criterion};
use fusekit::backend::{Backend, Faer, NalgebraDynamic, NalgebraFixed};
use fusekit::run::{IteratedSmoothing, Recording};
use fusekit::synthetic::{AnglesOf3, CoupledOscillators};
use fusekit::{
    Continuous, Engine, EngineKind, Euclidean, Filter, FilterError, Innovation, Kalman,
    MeasurementModel, ProcessNoise, Smoother,
};
use fusekit_models::ins::{Gps, Ins, NE, NU, NX, NZ};
use fusekit_models::rd08::flight::gps_vector;
use fusekit_models::rd08::imm::{imm_flight, ImmModes};
use fusekit_models::rd08::imu::imu_input;
use fusekit_models::rd08::{
    fixed_lag_flight, iterated_flight, run_flight, smooth_flight, InsEngine, Rd08Case, Scenario,
};
use fusekit_models::rocket::Rocket;
use fusekit_models::sensors::{GpsFix, ImuSample};
use nalgebra::{SMatrix, SVector};

/// A well-conditioned SPD matrix and a Φ close to identity, reproducible.
fn test_matrices<const K: usize>() -> (SMatrix<f64, K, K>, SMatrix<f64, K, K>, SMatrix<f64, K, K>) {
    let a = SMatrix::<f64, K, K>::from_fn(|r, c| ((r * 7 + c * 13) % 17) as f64 / 17.0 - 0.5);
    let p = a * a.transpose() / K as f64 + SMatrix::identity();
    let phi = SMatrix::<f64, K, K>::identity() + a * 0.01;
    let q = SMatrix::<f64, K, K>::identity() * 1e-4;
    (phi, p, q)
}

fn kernels<B: Backend, const K: usize>(c: &mut Criterion, group: &str, backend: B) {
    let (phi, p, q) = test_matrices::<K>();
    let h = SMatrix::<f64, 3, K>::from_fn(|r, c| if c == 2 * r { 1.0 } else { 0.0 });
    let r = SMatrix::<f64, 3, 3>::identity() * 0.1;
    let mut b = backend;
    let (ph, s) = b.innovation(&h, &p, &r);
    let nu = SVector::<f64, 3>::new(0.1, -0.2, 0.05);
    let (_, gain) = b.gain(&s, &ph, &nu).unwrap();
    let mut g = c.benchmark_group(format!("{group}/predict"));
    g.bench_function(BenchmarkId::new(B::NAME, K), |bch| {
        let mut out = SMatrix::<f64, K, K>::zeros();
        bch.iter(|| {
            b.propagate(black_box(&phi), black_box(&p), black_box(&q), &mut out);
            black_box(&out);
        })
    });
    g.finish();
    let mut g = c.benchmark_group(format!("{group}/joseph"));
    g.bench_function(BenchmarkId::new(B::NAME, K), |bch| {
        bch.iter(|| {
            b.joseph(
                black_box(&gain),
                black_box(&h),
                black_box(&p),
                black_box(&r),
            )
        })
    });
    g.finish();
}

fn kernel_16(c: &mut Criterion) {
    kernels::<_, 16>(c, "kernel_16", NalgebraFixed);
    kernels::<_, 16>(c, "kernel_16", NalgebraDynamic::default());
    kernels::<_, 16>(c, "kernel_16", Faer::default());
    // The trap: faer's convenient allocating operators for the same ΦPΦᵀ + Q.
    let (phi, p, q) = test_matrices::<16>();
    let m = |a: &SMatrix<f64, 16, 16>| faer::Mat::<f64>::from_fn(16, 16, |i, j| a[(i, j)]);
    let (phi, p, q) = (m(&phi), m(&p), m(&q));
    let mut g = c.benchmark_group("kernel_16/predict");
    g.bench_function(BenchmarkId::new("faer-allocating-operators", 16), |b| {
        b.iter(|| black_box(&phi) * black_box(&p) * phi.transpose() + black_box(&q))
    });
    g.finish();
}

/// The RD-08 case and the INS filters' inputs.
struct Ins16 {
    scenario: Scenario,
    case: Rd08Case,
}

impl Ins16 {
    fn new() -> Self {
        let scenario = Scenario::default();
        let case = scenario
            .sense(scenario.fly(&Rocket::rd08().unwrap()).unwrap())
            .unwrap();
        Self { scenario, case }
    }

    /// `kind` built from the scenario's description (the EKF with Table 3's ambient `P₀`,
    /// the tangent engines with `J P₀ Jᵀ`) at the first IMU time.
    fn filter(&self, kind: EngineKind) -> InsEngine {
        let x0 = self.scenario.initial_estimate(&self.case.truth[0]);
        self.scenario
            .builder(x0, self.case.log.imu[0].t)
            .build(kind)
            .unwrap()
    }

    /// `kind` after 10 s of flight (a realistic covariance), and the next IMU input and
    /// GPS fix.
    fn warmed(&self, kind: EngineKind) -> (InsEngine, SVector<f64, NU>, SVector<f64, NZ>) {
        let imu = &self.case.log.imu;
        let gps = &self.case.log.gps;
        let mut f = self.filter(kind);
        let k = 1000;
        // The runner refuses fixes outside its span: those up to the warm-up's end only.
        let fixes = &gps[..gps.partition_point(|g| g.t <= imu[k].t + 1e-9)];
        let model = self.scenario.gps_model();
        run_flight(
            &mut f,
            imu,
            fixes,
            &model,
            imu[k].t,
            Recording::Final,
            &mut (),
        )
        .unwrap();
        let u = imu_input(&imu[k], &imu[k + 1]);
        let fix = gps.iter().find(|g| g.t > imu[k].t).unwrap();
        (f, u, gps_vector(fix))
    }
}

/// Times one predict and one update of `filter` (a fresh clone each iteration, made just
/// before it: `PerIteration`, so the step runs on a filter in cache, as in a filter loop;
/// batches of clones made ahead, `SmallInput`, are megabytes and timed cold filters).
/// Criterion's per-iteration timer adds its own few tens of nanoseconds.
fn step<F: Filter<NX, NE, 6> + Clone>(
    c: &mut Criterion,
    engine: &str,
    backend: &str,
    filter: &F,
    u: &SVector<f64, 6>,
    z: &SVector<f64, 3>,
    gps: &fusekit_models::ins::Gps,
) {
    let mut g = c.benchmark_group(format!("ins_step/{engine}"));
    g.bench_function(BenchmarkId::new("predict", backend), |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.predict(black_box(u), 0.01).unwrap(),
            BatchSize::PerIteration,
        )
    });
    g.bench_function(BenchmarkId::new("update", backend), |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.update(gps, black_box(z)).unwrap(),
            BatchSize::PerIteration,
        )
    });
    g.finish();
}

fn ins_engines<B: Backend>(c: &mut Criterion, ins: &Ins16, backend: B) {
    let gps = ins.scenario.gps_model();
    for kind in EngineKind::ALL {
        let (f, u, z) = ins.warmed(kind);
        // Each engine stepped as its own type, without the enum's dispatch, under its
        // own name (the iterated EKFs are the EKF types with another policy).
        match f.with_backend(backend.clone()) {
            Engine::Ekf(f) => step(c, kind.name(), B::NAME, &f, &u, &z, &gps),
            Engine::Eskf(f) => step(c, kind.name(), B::NAME, &f, &u, &z, &gps),
            Engine::Ukf(f) => step(c, kind.name(), B::NAME, &f, &u, &z, &gps),
            Engine::Srukf(f) => step(c, kind.name(), B::NAME, &f, &u, &z, &gps),
            // No covariance algebra, so no backend: timed once, under its particle count.
            Engine::Particle(f) if B::NAME == NalgebraFixed::NAME => {
                let particles = format!("{}_particles", f.config().particles);
                step(c, kind.name(), &particles, &f, &u, &z, &gps)
            }
            Engine::Particle(_) => {}
        }
    }
}

/// The pieces of one EKF predict on the INS, timed alone (criterion stands in for a
/// profiler): the model in f64 and in `Dual<16>`, the two autodiff Jacobians of the model
/// (F, forming Φ = I + FΔT, and the input Jacobian G), the RK4 step, `Q = G W Gᵀ` and the
/// covariance kernel.
fn ins_predict_pieces(c: &mut Criterion, ins: &Ins16) {
    use fusekit::autodiff::{jacobian, seed};
    use fusekit::backend::sparse_sandwich;
    use fusekit::model::rk4_step;
    use fusekit::scalar::lift;
    use fusekit::{Dual, ProcessModel};
    let (f, u, _) = ins.warmed(EngineKind::Ekf);
    let x = f.estimate();
    let Engine::Ekf(ekf) = &f else {
        unreachable!("built as the EKF")
    };
    let p = *ekf.chart_covariance();
    let w = ins.scenario.process_noise().input.unwrap();
    let (t, dt) = (f.time(), 0.01);
    let mut g = c.benchmark_group("ins_predict_pieces");
    g.bench_function("derivative_f64", |b| {
        b.iter(|| Ins.derivative(black_box(&x), black_box(&u), t))
    });
    let xd = seed(&x);
    let ud = lift::<Dual<16>, 6>(&u);
    g.bench_function("derivative_dual16", |b| {
        b.iter(|| Ins.derivative(black_box(&xd), black_box(&ud), t))
    });
    g.bench_function("rk4_f64", |b| {
        b.iter(|| rk4_step(&Ins, black_box(&x), black_box(&u), t, dt))
    });
    // What the EKF does for Φ = I + FΔT and G = (∂f/∂u)ΔT: the Jacobians of f alone
    // (`Propagator::linearization_rate`), then Φ formed in f64.
    g.bench_function("phi_jacobian_dual16", |b| {
        b.iter(|| {
            let (_, f) = jacobian(black_box(&x), |xd| Ins.derivative(xd, &lift(&u), t));
            SMatrix::<f64, NX, NX>::identity() + f * dt
        })
    });
    g.bench_function("g_jacobian_dual6", |b| {
        b.iter(|| jacobian(black_box(&u), |ud| Ins.derivative(&lift(&x), ud, t)).1 * dt)
    });
    let gm = jacobian(&u, |ud| Ins.derivative(&lift(&x), ud, t)).1 * dt;
    g.bench_function("q_gwgt", |b| {
        b.iter(|| sparse_sandwich(black_box(&gm), black_box(&w)))
    });
    let phi = SMatrix::<f64, NX, NX>::identity()
        + jacobian(&x, |xd| Ins.derivative(xd, &lift(&u), t)).1 * dt;
    let q = sparse_sandwich(&gm, &w);
    g.bench_function("propagate_fixed", |b| {
        let mut be = NalgebraFixed;
        let mut out = SMatrix::<f64, NX, NX>::zeros();
        b.iter(|| {
            be.propagate(black_box(&phi), black_box(&p), black_box(&q), &mut out);
            black_box(&out);
        })
    });
    g.bench_function("propagate_faer", |b| {
        let mut be = Faer::default();
        let mut out = SMatrix::<f64, NX, NX>::zeros();
        b.iter(|| {
            be.propagate(black_box(&phi), black_box(&p), black_box(&q), &mut out);
            black_box(&out);
        })
    });
    g.finish();
}

/// The flight loop without the runner: for each IMU interval `(a, b)` the fixes stamped
/// in it are fused (the filter propagated to each stamp with the interval's input), then
/// the filter is propagated to `b`; only the innovations and the final estimate are kept.
/// A fix at the filter's start time is fused before the first step, as the runner does,
/// so both make the same updates and the same predicts.
fn hand_loop<F: Filter<NX, NE, NU>>(
    filter: &mut F,
    imu: &[ImuSample],
    gps: &[GpsFix],
    model: &Gps,
    t_end: f64,
) -> Result<(Vec<Innovation<NZ>>, SVector<f64, NX>), FilterError> {
    const TOL: f64 = 1e-9;
    let mut innovations = Vec::with_capacity(gps.len());
    let start = filter.time();
    let mut next = gps.partition_point(|f| f.t < start - TOL);
    while next < gps.len() && gps[next].t <= start + TOL {
        innovations.push(filter.update(model, &gps_vector(&gps[next]))?);
        next += 1;
    }
    let intervals = imu
        .windows(2)
        .skip_while(|w| w[0].t + TOL < start)
        .take_while(|w| w[1].t <= t_end + TOL);
    for w in intervals {
        let (a, b) = (&w[0], &w[1]);
        let u = imu_input(a, b);
        while next < gps.len() && gps[next].t <= b.t + TOL {
            let fix = &gps[next];
            next += 1;
            if fix.t < a.t - TOL {
                continue;
            }
            // A stamp within the tolerance after b is fused at b.
            filter.predict_to(&u, fix.t.min(b.t).max(filter.time()))?;
            innovations.push(filter.update(model, &gps_vector(fix))?);
        }
        filter.predict_to(&u, b.t)?;
    }
    Ok((innovations, filter.estimate()))
}

fn rd08_flight(c: &mut Criterion, ins: &Ins16) {
    let imu = &ins.case.log.imu;
    let gps = &ins.case.log.gps[..];
    let gps_model = ins.scenario.gps_model();
    let t_end = imu.last().unwrap().t;
    let label = format!("{:.0}s_{}imu", t_end - imu[0].t, imu.len());
    let flight = |kind: EngineKind, recording: Recording| {
        let mut f = ins.filter(kind);
        run_flight(&mut f, imu, gps, &gps_model, t_end, recording, &mut ()).unwrap()
    };
    let by_hand = |kind: EngineKind| {
        let mut f = ins.filter(kind);
        hand_loop(&mut f, imu, gps, &gps_model, t_end).unwrap()
    };
    // The hand loop does the runner's work: the same updates, to the same estimate.
    for kind in [EngineKind::Ekf, EngineKind::Ukf] {
        let run = flight(kind, Recording::Final);
        let (innovations, x) = by_hand(kind);
        assert_eq!(run.innovations.len(), innovations.len(), "{kind}: updates");
        assert_eq!(
            run.estimates.last().map(|e| e.x),
            Some(x),
            "{kind}: final estimate"
        );
    }
    let mut g = c.benchmark_group("rd08_flight");
    g.sample_size(10);
    // Per engine: `ekf`, `ukf` record an estimate and its covariance at every IMU step and
    // time the filter calls (`Recording::Every(1)`); `…_unrecorded` keep the final estimate
    // only (`Recording::Final`); `…_hand_loop` is the same filtering without the runner.
    for kind in [EngineKind::Ekf, EngineKind::Ukf] {
        let name = kind.name();
        g.bench_function(BenchmarkId::new(name, &label), |b| {
            b.iter(|| flight(kind, Recording::Every(1)))
        });
        g.bench_function(
            BenchmarkId::new(format!("{name}_unrecorded"), &label),
            |b| b.iter(|| flight(kind, Recording::Final)),
        );
        g.bench_function(BenchmarkId::new(format!("{name}_hand_loop"), &label), |b| {
            b.iter(|| by_hand(kind))
        });
    }
    // The other engines on the same flight, the filtering alone.
    for kind in [
        EngineKind::Eskf,
        EngineKind::Iekf,
        EngineKind::Ieskf,
        EngineKind::Srukf,
        EngineKind::Particle,
    ] {
        g.bench_function(
            BenchmarkId::new(format!("{}_unrecorded", kind.name()), &label),
            |b| b.iter(|| flight(kind, Recording::Final)),
        );
    }
    // Smoothing the flight: the error-state EKF recorded with its history, then RTS
    // (`eskf_rts`); the iterated smoother from the same prior to convergence (`ieks`).
    g.bench_function(BenchmarkId::new("eskf_rts", &label), |b| {
        b.iter(|| {
            let mut f = ins.filter(EngineKind::Eskf);
            f.record_history(true);
            let mut run = run_flight(
                &mut f,
                imu,
                gps,
                &gps_model,
                t_end,
                Recording::Every(1),
                &mut (),
            )
            .unwrap();
            smooth_flight(&f, &mut run).unwrap();
            run
        })
    });
    let data = ins.scenario.flight_data(&ins.case, true).unwrap();
    // The fixed-lag smoother's estimate at every step, 2 s late (one window smoothing per
    // fix).
    let eskf = ins.scenario.clone().with_engine(EngineKind::Eskf);
    let x0 = eskf.initial_estimate(&ins.case.truth[0]);
    g.bench_function(BenchmarkId::new("eskf_fixed_lag_2s", &label), |b| {
        b.iter(|| fixed_lag_flight(&eskf, 2.0, x0, &data, &mut ()).unwrap())
    });
    // The boost/coast IMM over two ESKFs, every step recorded.
    let modes = ImmModes::default();
    g.bench_function(BenchmarkId::new("eskf_imm", &label), |b| {
        b.iter(|| imm_flight(&eskf, &modes, x0, &data, &mut ()).unwrap())
    });
    let grid = flight(EngineKind::Eskf, Recording::Every(1)).estimates;
    let settings = IteratedSmoothing::default();
    g.bench_function(BenchmarkId::new("ieks", &label), |b| {
        b.iter(|| iterated_flight(&ins.scenario, &settings, &grid[0], &data, &grid).unwrap())
    });
    g.finish();
}

fn sweep_ekf<B: Backend, const N: usize>(c: &mut Criterion, backend: B) {
    let model = CoupledOscillators::<N>::default();
    let sensor = AnglesOf3 { sigma: 0.05 };
    let mut f = Kalman::ekf(
        Continuous::new(model),
        Euclidean,
        CoupledOscillators::<N>::initial_state(),
        CoupledOscillators::<N>::initial_covariance(),
        ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(1e-2)),
        0.0,
    )
    .unwrap()
    .with_backend(backend);
    let u = SVector::<f64, 1>::new(0.1);
    // 20 predict + update cycles first: a realistic, dense covariance.
    for _ in 0..20 {
        f.predict(&u, 0.01).unwrap();
        let z = sensor.measure(&f.estimate()) + SVector::<f64, 3>::new(0.01, -0.02, 0.015);
        f.update(&sensor, &z).unwrap();
    }
    let z = sensor.measure(&f.estimate()) + SVector::<f64, 3>::new(0.01, -0.02, 0.015);
    // Every iteration steps a fresh clone of that filter (clones are not timed; at most 16
    // held at once: 2 MiB each at n = 512), so all backends time the same step.
    let batch = BatchSize::NumIterations(16);
    let mut g = c.benchmark_group("sweep_ekf/predict");
    if N >= 256 {
        g.sample_size(10);
    }
    g.bench_function(BenchmarkId::new(B::NAME, N), |b| {
        b.iter_batched_ref(
            || f.clone(),
            |f| f.predict(black_box(&u), 0.01).unwrap(),
            batch,
        )
    });
    g.finish();
    let mut g = c.benchmark_group("sweep_ekf/update");
    if N >= 256 {
        g.sample_size(10);
    }
    g.bench_function(BenchmarkId::new(B::NAME, N), |b| {
        b.iter_batched_ref(
            || f.clone(),
            |f| f.update(&sensor, black_box(&z)).unwrap(),
            batch,
        )
    });
    g.finish();
}

fn sweep_n<const N: usize>(c: &mut Criterion) {
    kernels::<_, N>(c, "sweep_kernel", NalgebraFixed);
    kernels::<_, N>(c, "sweep_kernel", NalgebraDynamic::default());
    kernels::<_, N>(c, "sweep_kernel", Faer::default());
    sweep_ekf::<_, N>(c, NalgebraFixed);
    sweep_ekf::<_, N>(c, NalgebraDynamic::default());
    sweep_ekf::<_, N>(c, Faer::default());
}

fn sweep(c: &mut Criterion) {
    sweep_n::<6>(c);
    sweep_n::<8>(c);
    sweep_n::<12>(c);
    sweep_n::<16>(c);
    sweep_n::<32>(c);
    sweep_n::<64>(c);
    sweep_n::<128>(c);
    sweep_n::<256>(c);
    sweep_n::<512>(c);
}

fn main() {
    let run = || {
        let mut c = Criterion::default()
            .warm_up_time(Duration::from_millis(800))
            .measurement_time(Duration::from_secs(2))
            .sample_size(30)
            .configure_from_args();
        kernel_16(&mut c);
        let ins = Ins16::new();
        ins_engines(&mut c, &ins, NalgebraFixed);
        ins_engines(&mut c, &ins, NalgebraDynamic::default());
        ins_engines(&mut c, &ins, Faer::default());
        ins_predict_pieces(&mut c, &ins);
        rd08_flight(&mut c, &ins);
        sweep(&mut c);
        c.final_summary();
    };
    std::thread::Builder::new()
        .stack_size(1 << 30)
        .spawn(run)
        .unwrap()
        .join()
        .unwrap();
}
