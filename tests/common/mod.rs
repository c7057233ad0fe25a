//! Fixtures shared by the integration tests' modules: the linear models several of them
//! filter ([`linear`]), the RD-08 flights and sensor logs, simulated once per test binary
//! whichever module asks first ([`rd08`]), a spinning body with a quaternion state
//! ([`spin`]), and small helpers (element-wise closeness, the fuzzers' fixed-seed
//! configuration, a scratch folder that removes itself).
//!
//! Only what is really the same in two or more modules lives here; a fixture that differs
//! between modules on purpose (another noise, another size) is parameterised or stays in
//! its module, with the reason beside it.

pub mod linear;
pub mod rd08;
pub mod spin;

use std::path::{Path, PathBuf};

use nalgebra::SMatrix;
use proptest::test_runner::{Config, RngSeed};

/// `|a − b| ≤ tol·(1 + |b|)` element-wise — relative to the wanted value where it is large,
/// absolute where it is near zero — with a message naming `what` and the worst element.
pub fn assert_close<const R: usize, const C: usize>(
    what: impl std::fmt::Display,
    got: &SMatrix<f64, R, C>,
    want: &SMatrix<f64, R, C>,
    tol: f64,
) {
    for r in 0..R {
        for c in 0..C {
            let (a, b) = (got[(r, c)], want[(r, c)]);
            assert!(
                (a - b).abs() <= tol * (1.0 + b.abs()),
                "{what}[{r},{c}]: got {a:e}, want {b:e} (diff {:e})",
                (a - b).abs()
            );
        }
    }
}

/// A proptest configuration of `cases` cases drawn from the fixed `seed`, with no failure
/// file: the campaign is the same on every machine and run, and a failure reproduces (and
/// can be kept as an explicit test). Each fuzzing module passes its own seed: the seed
/// decides which cases are drawn, and each module's explicit regression tests came from
/// its own.
pub fn seeded(seed: u64, cases: u32) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        ..Config::default()
    }
}

/// A test's own empty folder in the temp dir, `fusekit-{name}-{pid}`, removed with its
/// files when the guard drops — when the test ends, passed or panicked — so that no run
/// leaves `fusekit-*` folders behind. (The models crate's unit tests have their own,
/// private to that crate.)
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("fusekit-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
