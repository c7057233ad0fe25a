//! Every backend kernel against the fixed-size nalgebra backend, at round-off, on seeded
//! random inputs with K ≠ M ≠ L, the calls interleaved in engine order (predict, then an
//! update, then the sigma-point sums) and repeated with another measurement size, so that
//! scratch reused between kernels of different shapes would show.

use fusekit::backend::{Backend, Faer, NalgebraDynamic, NalgebraFixed};
use nalgebra::{DMatrix, SMatrix, SVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const K: usize = 15;

/// Two correct implementations of a kernel differ only in the order of their floating-point
/// operations. A length-K sum is exact to K·ε of the magnitudes it adds; each result here is
/// at most three such sums deep (the Joseph form (I − KH) P̄ (I − KH)ᵀ + K R Kᵀ) or a
/// factorisation or solve of backward error K·ε, on well-conditioned inputs (κ < 100,
/// asserted in `round`), so two implementations agree to 2·3·K·ε ≈ 2e-14 of a
/// result's largest entry. An f32 step is off by 1e-7, a dropped term or the wrong triangle
/// by O(1).
const TOLERANCE: f64 = 6.0 * K as f64 * f64::EPSILON;

/// The ratio of the largest to the smallest eigenvalue of a symmetric positive definite `m`.
fn condition<const R: usize>(m: &SMatrix<f64, R, R>) -> f64 {
    let e = DMatrix::from_column_slice(R, R, m.as_slice()).symmetric_eigenvalues();
    e.max() / e.min()
}

fn random<const R: usize, const C: usize>(rng: &mut ChaCha8Rng) -> SMatrix<f64, R, C> {
    SMatrix::from_fn(|_, _| rng.random_range(-1.0..1.0))
}

fn spd<const R: usize>(rng: &mut ChaCha8Rng) -> SMatrix<f64, R, R> {
    let a: SMatrix<f64, R, R> = random(rng);
    a * a.transpose() + SMatrix::identity() * 0.5
}

/// One predict and one update of measurement size `M` on backend `B`, and the UKF's sums
/// with `L`-dim second vectors; returns every result, flattened.
fn round<B: Backend, const M: usize, const L: usize>(b: &mut B, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (phi, p, q): (SMatrix<f64, K, K>, _, _) = (random(&mut rng), spd(&mut rng), spd(&mut rng));
    let h: SMatrix<f64, M, K> = random(&mut rng);
    let r: SMatrix<f64, M, M> = spd(&mut rng);
    let nu: SVector<f64, M> = random(&mut rng);
    let n = 2 * K + 1;
    let a: Vec<SVector<f64, K>> = (0..n).map(|_| random(&mut rng)).collect();
    let c: Vec<SVector<f64, L>> = (0..n).map(|_| random(&mut rng)).collect();
    let w: Vec<f64> = (0..n).map(|i| if i == 0 { -0.3 } else { 0.04 }).collect();

    let mut pp = SMatrix::<f64, K, K>::zeros();
    b.propagate(&phi, &p, &q, &mut pp);
    let (ph, s) = b.innovation(&h, &pp, &r);
    assert!(condition(&pp) < 100.0 && condition(&s) < 100.0);
    let (nis, gain) = b.gain(&s, &ph, &nu).expect("S is positive definite");
    let joseph = b.joseph(&gain, &h, &pp, &r);
    let standard = b.standard(&gain, &ph, &pp);
    let down = b.downdate(&pp, &gain, &s);
    let sandwich = b.sandwich(&phi, &p);
    let chol = b.cholesky_lower(&pp).expect("P is positive definite");
    let paa = b.weighted_outer(&a, &a, &w);
    let pac = b.weighted_outer(&a, &c, &w);
    let flat = |m: &[f64]| m.to_vec();
    vec![
        flat(pp.as_slice()),
        flat(ph.as_slice()),
        flat(s.as_slice()),
        vec![nis],
        flat(gain.as_slice()),
        flat(joseph.as_slice()),
        flat(standard.as_slice()),
        flat(down.as_slice()),
        flat(sandwich.as_slice()),
        flat(chol.as_slice()),
        flat(paa.as_slice()),
        flat(pac.as_slice()),
    ]
}

const NAMES: [&str; 12] = [
    "propagate",
    "PHᵀ",
    "S",
    "NIS",
    "gain",
    "joseph",
    "standard",
    "downdate",
    "sandwich",
    "cholesky_lower",
    "weighted_outer (K×K)",
    "weighted_outer (K×L)",
];

fn agree<B: Backend>(mut b: B) {
    let mut fixed = NalgebraFixed;
    let mut worst = 0.0f64;
    // Alternate measurement sizes on one backend instance: 3 (GPS), 1, 3 again.
    for seed in 0..3 {
        let (want, got) = match seed % 2 {
            0 => (
                round::<_, 3, 6>(&mut fixed, seed),
                round::<_, 3, 6>(&mut b, seed),
            ),
            _ => (
                round::<_, 1, 2>(&mut fixed, seed),
                round::<_, 1, 2>(&mut b, seed),
            ),
        };
        for ((name, w), g) in NAMES.iter().zip(&want).zip(&got) {
            assert_eq!(w.len(), g.len(), "{}: {name}", B::NAME);
            let scale = w.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let d = w
                .iter()
                .zip(g)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
                / scale;
            worst = worst.max(d);
            assert!(
                d < TOLERANCE,
                "{} {name} (seed {seed}): relative difference {d:.2e}",
                B::NAME
            );
        }
    }
    println!(
        "{}: worst relative difference {worst:.1e} ({:.1} ε; tolerance {TOLERANCE:.1e})",
        B::NAME,
        worst / f64::EPSILON
    );
}

#[test]
fn nalgebra_dynamic_kernels_equal_the_fixed_ones() {
    agree(NalgebraDynamic::default());
}

#[test]
fn faer_kernels_equal_the_fixed_ones() {
    agree(Faer::default());
}

#[test]
#[should_panic(expected = "lengths differ")]
fn weighted_outer_refuses_slices_of_unequal_length() {
    let a = vec![SVector::<f64, 2>::zeros(); 3];
    NalgebraDynamic::default().weighted_outer(&a, &a[..2], &[1.0; 3]);
}

/// The UKF factors its (symmetric) covariance without symmetrising it first: every
/// backend's factor must read the lower triangle only.
#[test]
fn cholesky_reads_the_lower_triangle_only() {
    fn check<B: Backend>(mut b: B) {
        let p: SMatrix<f64, K, K> = spd(&mut ChaCha8Rng::seed_from_u64(7));
        let garbled = SMatrix::<f64, K, K>::from_fn(|r, c| if r < c { 1e3 } else { p[(r, c)] });
        let (l, m) = (
            b.cholesky_lower(&p).unwrap(),
            b.cholesky_lower(&garbled).unwrap(),
        );
        assert_eq!(l, m, "{}", B::NAME);
    }
    check(NalgebraFixed);
    check(NalgebraDynamic::default());
    check(Faer::default());
}
