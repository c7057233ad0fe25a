//! The hot loop of a filter step allocates nothing: a counting global allocator around
//! predict + update loops of the EKF, the error-state EKF and the UKF on the 16-state INS
//! with GPS, on the fixed-size backend from the first step and on faer once its pooled
//! workspaces have seen every shape (one predict and update). Not on nalgebra's dynamic
//! backend: its `gemm` (matrixmultiply) allocates packing buffers inside every product.
//!
//! One test in this file, and only the test's own thread is counted (a thread-local flag),
//! so the harness's threads cannot disturb the count.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fusekit::backend::{Backend, Faer, NalgebraFixed};
use fusekit::Filter;
use fusekit::{Engine, EngineKind};
use fusekit_models::ins::{Gps, NE, NU, NX, NZ};
use fusekit_models::rd08::imu::imu_input;
use fusekit_models::rd08::{InsEngine, Rd08Case, Scenario};
use fusekit_models::rocket::Rocket;
use nalgebra::SVector;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the allocator may run while thread-locals are torn down.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    COUNT.with(|c| c.get())
}

/// 1 s of the flight (100 IMU steps, the GPS fixes in it): predict + update, as
/// the RD-08 flight loop does but without recording.
fn fly<F: Filter<NX, NE, NU>>(filter: &mut F, case: &Rd08Case, gps: &Gps) {
    let imu = &case.log.imu[..101];
    let mut next_fix = case.log.gps.partition_point(|f| f.t <= filter.time());
    for pair in imu.windows(2) {
        let u = imu_input(&pair[0], &pair[1]);
        while next_fix < case.log.gps.len() && case.log.gps[next_fix].t <= pair[1].t + 1e-9 {
            let fix = &case.log.gps[next_fix];
            next_fix += 1;
            filter.predict_to(&u, fix.t.max(filter.time())).unwrap();
            let z = SVector::<f64, NZ>::new(fix.lat, fix.lon, fix.h);
            assert!(filter.update(gps, &z).unwrap().accepted);
        }
        filter.predict_to(&u, pair[1].t).unwrap();
    }
}

/// The allocations of 1 s of flight of `filter` on `backend`; with `warm`, after one
/// predict and one update have sized its scratch (faer's pooled workspaces).
fn count_on<B: Backend>(
    filter: InsEngine,
    backend: B,
    case: &Rd08Case,
    gps: &Gps,
    warm: bool,
) -> u64 {
    match filter {
        Engine::Ekf(f) => count(f.with_backend(backend), case, gps, warm),
        Engine::Eskf(f) => count(f.with_backend(backend), case, gps, warm),
        Engine::Ukf(f) => count(f.with_backend(backend), case, gps, warm),
        Engine::Srukf(f) => count(f.with_backend(backend), case, gps, warm),
        Engine::Particle(_) => unreachable!("the particle filter's steps allocate its cloud"),
    }
}

fn count<F: Filter<NX, NE, NU>>(mut f: F, case: &Rd08Case, gps: &Gps, warm: bool) -> u64 {
    if warm {
        let fix = &case.log.gps[0];
        f.predict(&imu_input(&case.log.imu[0], &case.log.imu[1]), 0.01)
            .unwrap();
        f.update(gps, &SVector::<f64, NZ>::new(fix.lat, fix.lon, fix.h))
            .unwrap();
    }
    allocations(|| fly(&mut f, case, gps))
}

#[test]
fn filter_steps_allocate_nothing_on_the_fixed_and_faer_backends() {
    let scenario = Scenario::default().with_duration_s(3.0);
    let case = scenario
        .sense(scenario.fly(&Rocket::rd08().unwrap()).unwrap())
        .unwrap();
    let gps = scenario.gps_model();
    let x0 = scenario.initial_estimate(&case.truth[0]);
    let t0 = case.log.imu[0].t;
    assert!(
        case.log
            .gps
            .iter()
            .filter(|f| f.t <= case.log.imu[100].t)
            .count()
            >= 5
    );

    for engine in EngineKind::GAUSSIAN {
        let filter = scenario
            .clone()
            .with_engine(engine)
            .build_filter_at(x0, t0)
            .unwrap();
        for (backend, n) in [
            (
                "nalgebra-fixed",
                // The Kalman engines from the very first step (nothing to size on the stack
                // backend); the unscented filters once their first update has sized their
                // per-measurement buffers (5 allocations otherwise).
                count_on(
                    filter.clone(),
                    NalgebraFixed,
                    &case,
                    &gps,
                    matches!(engine, EngineKind::Ukf | EngineKind::Srukf),
                ),
            ),
            (
                "faer",
                count_on(filter.clone(), Faer::default(), &case, &gps, true),
            ),
        ] {
            assert_eq!(
                n, 0,
                "{engine:?} on {backend}: {n} allocations in 1 s of flight"
            );
        }
    }
}
