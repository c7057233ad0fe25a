//! The RD-08 flights and their sensor logs, each simulated once per test binary: the first
//! module to ask for a duration simulates it, every later one (in any thread) gets the same
//! data. The simulation is deterministic, so a cached flight is bit for bit the one a test
//! would have flown itself.

use std::sync::{Mutex, OnceLock, PoisonError};

use fusekit_models::rd08::{Estimate, Rd08Case, Scenario};
use fusekit_models::rocket::{Rocket, Trajectory};
use fusekit_models::sensors::GpsFix;

/// The RD-08 rocket's flight of `duration_s` seconds from ignition:
/// `Scenario::fly` of any scenario with that duration (it reads nothing else of the
/// scenario).
pub fn flight(duration_s: f64) -> &'static Trajectory {
    static FLIGHTS: Cells<Trajectory> = Mutex::new(Vec::new());
    cell(&FLIGHTS, duration_s).get_or_init(|| {
        Scenario::default()
            .with_duration_s(duration_s)
            .fly(&Rocket::rd08().unwrap())
            .unwrap()
    })
}

/// The default scenario's case of `duration_s` seconds: [`flight`] sensed with the default
/// sensors, seed and (no) pad wait — what `Scenario::default().with_duration_s(duration_s)`
/// flies and senses. A test that changes the sensing (seed, sensors, pad) senses
/// [`flight`] itself.
pub fn case(duration_s: f64) -> &'static Rd08Case {
    static CASES: Cells<Rd08Case> = Mutex::new(Vec::new());
    cell(&CASES, duration_s).get_or_init(|| {
        Scenario::default()
            .with_duration_s(duration_s)
            .sense(flight(duration_s).clone())
            .unwrap()
    })
}

/// The paper's case: the default scenario, 52 s.
pub fn default_case() -> &'static Rd08Case {
    case(Scenario::default().duration_s)
}

/// The fixes a run from `from` to `to` fuses, for a flight flown in segments (checkpointed,
/// or checked chunk by chunk): stamped after `from` — at it too for the first segment (a
/// later segment's start fix was fused by the segment before) — up to `to`, within the
/// runner's 1 ns tolerance.
pub fn fixes_in(gps: &[GpsFix], from: f64, first: bool, to: f64) -> &[GpsFix] {
    let a = if first {
        gps.partition_point(|f| f.t < from - 1e-9)
    } else {
        gps.partition_point(|f| f.t <= from + 1e-9)
    };
    let b = gps.partition_point(|f| f.t <= to + 1e-9);
    &gps[a..b.max(a)]
}

/// The bits of an estimate's time, state and covariance: equal bits, the same estimate
/// (where `==` would also take `-0.0` for `0.0`).
pub fn estimate_bits(e: &Estimate) -> Vec<u64> {
    [e.t]
        .iter()
        .chain(&e.x)
        .chain(&e.p)
        .map(|v| v.to_bits())
        .collect()
}

/// One lazily filled value per duration (its bits), leaked so that it lives as long as the
/// binary. The lock is held only to find or add the cell, not while the value is computed:
/// two durations are simulated side by side, one duration once.
type Cells<T> = Mutex<Vec<(u64, &'static OnceLock<T>)>>;

fn cell<T: Send + Sync + 'static>(cells: &Cells<T>, duration_s: f64) -> &'static OnceLock<T> {
    let key = duration_s.to_bits();
    let mut cells = cells.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some((_, found)) = cells.iter().find(|(k, _)| *k == key) {
        return found;
    }
    let new: &'static OnceLock<T> = Box::leak(Box::new(OnceLock::new()));
    cells.push((key, new));
    new
}
