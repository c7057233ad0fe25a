//! The default backend: nalgebra fixed-size matrices on the stack.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::{check_outer_lengths, symmetrize, symmetrize_in_place, vectorized, Backend};

/// nalgebra's fixed-size (`SMatrix`) algebra: no heap, no scratch. The default backend
/// and the fastest for small states (see BENCHMARKS.md).
///
/// Its sandwiches (`ΦPΦᵀ`, the Joseph form, `JPJᵀ`) skip the exact zeros of the outer
/// factor ([`sparse_sandwich`]): navigation filters' transition matrices are mostly zero
/// (an INS's Φ couples each state to a few others), so the product costs what its
/// non-zeros cost. Its Cholesky ([`cholesky_lower`]) and sigma-point sums are its own
/// column loops; all of these run SIMD-dispatched (AVX2 where the CPU has it, the same
/// bits on every CPU).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct NalgebraFixed;

impl Backend for NalgebraFixed {
    const NAME: &'static str = "nalgebra-fixed";

    #[inline(always)]
    fn propagate<const K: usize>(
        &mut self,
        phi: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
        q: &SMatrix<f64, K, K>,
        out: &mut SMatrix<f64, K, K>,
    ) {
        sparse_sandwich_into(phi, p, out);
        *out += q;
        symmetrize_in_place(out);
    }

    #[inline]
    fn innovation<const K: usize, const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> (SMatrix<f64, K, M>, SMatrix<f64, M, M>) {
        let ph = p * h.transpose();
        let s = h * ph + r;
        (ph, symmetrize(&s))
    }

    #[inline]
    fn gain<const K: usize, const M: usize>(
        &mut self,
        s: &SMatrix<f64, M, M>,
        cross: &SMatrix<f64, K, M>,
        nu: &SVector<f64, M>,
    ) -> Option<(f64, SMatrix<f64, K, M>)> {
        let chol = s.cholesky()?;
        let nis = nu.dot(&chol.solve(nu));
        let gain = chol.solve(&cross.transpose()).transpose();
        Some((nis, gain))
    }

    #[inline]
    fn joseph<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let ikh = SMatrix::<f64, K, K>::identity() - gain * h;
        sparse_sandwich(&ikh, p) + gain * r * gain.transpose()
    }

    #[inline]
    fn standard<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        ph: &SMatrix<f64, K, M>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        p - gain * ph.transpose()
    }

    #[inline]
    fn downdate<const K: usize, const M: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
        gain: &SMatrix<f64, K, M>,
        s: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        p - gain * s * gain.transpose()
    }

    #[inline]
    fn sandwich<const K: usize>(
        &mut self,
        j: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        sparse_sandwich(j, p)
    }

    #[inline]
    fn cholesky_lower<const K: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
    ) -> Option<SMatrix<f64, K, K>> {
        cholesky_lower(p)
    }

    #[inline]
    fn weighted_outer<const K: usize, const L: usize>(
        &mut self,
        a: &[SVector<f64, K>],
        b: &[SVector<f64, L>],
        w: &[f64],
    ) -> SMatrix<f64, K, L> {
        check_outer_lengths(a.len(), b.len(), w.len());
        // Dispatched by the work (a sum over the points), not the output's size: below the
        // dispatch threshold the fused multiply-adds run as libm calls, so only sums of
        // fewer than 64 terms do.
        vectorized(
            a.len() * K * L,
            #[inline(always)]
            || outer_sum(a, b, w),
        )
    }
}

/// `Σ wᵢ aᵢ bᵢᵀ` column by column, accumulated in registers over the points by fused
/// multiply-adds: one pass over the `K×L` entries in all, where nalgebra's `ger` makes one
/// per point (and `out += a bᵀ · w` two temporaries and three passes).
#[inline(always)]
fn outer_sum<const K: usize, const L: usize>(
    a: &[SVector<f64, K>],
    b: &[SVector<f64, L>],
    w: &[f64],
) -> SMatrix<f64, K, L> {
    let mut out = SMatrix::<f64, K, L>::zeros();
    for l in 0..L {
        let mut acc = [0.0; K];
        for ((ai, bi), wi) in a.iter().zip(b).zip(w) {
            let c = wi * bi[l];
            for (y, x) in acc.iter_mut().zip(ai.as_slice()) {
                *y = c.mul_add(*x, *y);
            }
        }
        out.as_mut_slice()[l * K..][..K].copy_from_slice(&acc);
    }
    out
}

/// `A P Aᵀ` (`R×R`) for a symmetric `P` (`C×C`), skipping the exact zeros of `A`. (For
/// a non-symmetric `P` the sparse passes return `(A P Aᵀ)ᵀ` and the dense fallback
/// `A P Aᵀ`: the symmetric part is the same.)
///
/// The non-zeros of each row of `A` are found once (as a bit set), then two passes of
/// column updates run over them: `M = P Aᵀ`, column `i` being `Σₖ A[i,k] P[:,k]` (stored
/// transposed); then, `A M` being symmetric, its column `i` is `Σₖ A[i,k] Mᵀ[:,k]`. Each
/// zero saves a length-`C` and a length-`R` update; an `A` more than half full, wider than
/// 64 columns or smaller than 64 entries goes to nalgebra's dense product instead.
/// Skipped terms are exact zeros (`0·x`), so the sums are those of the dense product up to
/// order, unless `P` holds infinities or NaNs (a skipped `0·∞` does not poison the result;
/// the engines reject such covariances anyway). The result is symmetric to round-off;
/// callers symmetrise. The passes run SIMD-dispatched (AVX2 where the CPU has it; the same bits either way).
#[inline(always)]
pub fn sparse_sandwich<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    p: &SMatrix<f64, C, C>,
) -> SMatrix<f64, R, R> {
    let mut out = SMatrix::<f64, R, R>::zeros();
    sparse_sandwich_into(a, p, &mut out);
    out
}

/// [`sparse_sandwich`] written into `out` (every entry): a result returned from the
/// dispatched pass by value would be copied out of it.
#[inline(always)]
pub(crate) fn sparse_sandwich_into<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    p: &SMatrix<f64, C, C>,
    out: &mut SMatrix<f64, R, R>,
) {
    // Small factors: nalgebra's unrolled dense product beats finding the zeros.
    if C > 64 || R * C < 64 {
        *out = a * p * a.transpose();
        return;
    }
    vectorized(
        R * C.max(R),
        #[inline(always)]
        || sandwich_passes(a, p, out),
    )
}

/// [`sparse_sandwich_into`]'s work past the size test, for the dispatched pass.
#[inline(always)]
fn sandwich_passes<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    p: &SMatrix<f64, C, C>,
    out: &mut SMatrix<f64, R, R>,
) {
    let rows = nonzero_bits(a);
    if 2 * rows.iter().map(|b| b.count_ones() as usize).sum::<usize>() > R * C {
        *out = a * p * a.transpose();
        return;
    }
    let mut mt = SMatrix::<f64, R, C>::zeros();
    for (i, bits) in rows.iter().enumerate() {
        let acc: [f64; C] = row_combination(a, i, *bits, p.as_slice());
        for (r, v) in acc.into_iter().enumerate() {
            mt[(i, r)] = v;
        }
    }
    for (i, bits) in rows.iter().enumerate() {
        let acc: [f64; R] = row_combination(a, i, *bits, mt.as_slice());
        out.as_mut_slice()[i * R..][..R].copy_from_slice(&acc);
    }
}

/// The lower Cholesky factor `L` (`P = L Lᵀ`) of a symmetric `P` (its lower triangle is
/// read), or `None` when `P` is not numerically positive definite: a pivot that is not
/// positive and finite.
///
/// Left-looking, column by column: column `j` is `P[:,j] − Σₖ<ⱼ L[j,k] L[:,k]` over whole
/// columns accumulated in registers (SIMD-dispatched; the rows above `j` are computed and
/// dropped, which costs less than loops of varying length at these sizes), then scaled
/// by its pivot's square root; cheaper than nalgebra's generic Cholesky at filter sizes.
/// The updates are not fused, so the factor is the same bits as nalgebra's: the UKF
/// carries the last bit of its factor into its estimates, and fused multiply-adds would
/// set this backend's estimates apart from the other backends'.
pub fn cholesky_lower<const K: usize>(p: &SMatrix<f64, K, K>) -> Option<SMatrix<f64, K, K>> {
    vectorized(
        K * K,
        #[inline(always)]
        || cholesky_columns(p),
    )
}

/// [`cholesky_lower`]'s work.
#[inline(always)]
fn cholesky_columns<const K: usize>(p: &SMatrix<f64, K, K>) -> Option<SMatrix<f64, K, K>> {
    let mut l = SMatrix::<f64, K, K>::zeros();
    for j in 0..K {
        let mut col = [0.0; K];
        col.copy_from_slice(&p.as_slice()[j * K..][..K]);
        for k in 0..j {
            let ljk = l[(j, k)];
            for (c, x) in col.iter_mut().zip(&l.as_slice()[k * K..][..K]) {
                *c -= ljk * x;
            }
        }
        let pivot = col[j];
        if !(pivot > 0.0 && pivot < f64::INFINITY) {
            return None;
        }
        let d = pivot.sqrt();
        let out = &mut l.as_mut_slice()[j * K..][..K];
        out[j] = d;
        for (o, c) in out.iter_mut().zip(col).skip(j + 1) {
            *o = c / d;
        }
    }
    Some(l)
}

/// `A B` (`R×L`) skipping the exact zeros of `A` (`R×C`, at most 64 columns; wider goes
/// to nalgebra's product): row `i` is `Σₖ A[i,k] B[k,:]` over the non-zeros of row `i`
/// (SIMD-dispatched, on a transposed copy of `B`). For chart Jacobians, which are mostly
/// identity.
pub fn sparse_left_product<const R: usize, const C: usize, const L: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, C, L>,
) -> SMatrix<f64, R, L> {
    if C > 64 {
        return a * b;
    }
    vectorized(
        R * C.max(L),
        #[inline(always)]
        || {
            let rows = nonzero_bits(a);
            let bt = b.transpose();
            let mut out = SMatrix::<f64, R, L>::zeros();
            for (i, bits) in rows.iter().enumerate() {
                let acc: [f64; L] = row_combination(a, i, *bits, bt.as_slice());
                for (c, v) in acc.into_iter().enumerate() {
                    out[(i, c)] = v;
                }
            }
            out
        },
    )
}

/// `A B` (`R×L`) skipping the exact zeros of `B` (`C×L`, at most 64 rows; more goes to
/// nalgebra's product): column `j` is `Σₖ B[k,j] A[:,k]` over the non-zeros of column `j`
/// (SIMD-dispatched).
pub fn sparse_right_product<const R: usize, const C: usize, const L: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, C, L>,
) -> SMatrix<f64, R, L> {
    if C > 64 {
        return a * b;
    }
    vectorized(
        R.max(L) * C,
        #[inline(always)]
        || {
            let bt = b.transpose();
            let cols = nonzero_bits(&bt);
            let mut out = SMatrix::<f64, R, L>::zeros();
            for (j, bits) in cols.iter().enumerate() {
                let acc: [f64; R] = row_combination(&bt, j, *bits, a.as_slice());
                out.as_mut_slice()[j * R..][..R].copy_from_slice(&acc);
            }
            out
        },
    )
}

/// Bit `k` of entry `i`: `A[i,k] ≠ 0` (`A` at most 64 columns). Built column by column
/// without branches (a branch per entry mispredicts on a pattern like Φ's).
#[inline(always)]
fn nonzero_bits<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>) -> [u64; R] {
    let mut rows = [0u64; R];
    if R == 0 {
        return rows;
    }
    for (k, col) in a.as_slice().chunks_exact(R).enumerate() {
        for (bits, v) in rows.iter_mut().zip(col) {
            *bits |= u64::from(*v != 0.0) << k;
        }
    }
    rows
}

/// `Σₖ A[i,k] B[:,k]` over the columns `k` set in `bits`, for `B` column-major with
/// columns of length `L`, accumulated in registers by fused multiply-adds: `mul_add`
/// rounds once on every path (the FMA instruction where the dispatch picked AVX2, libm's
/// correctly rounded `fma` on the baseline), so the bits are the same on every CPU.
#[inline(always)]
fn row_combination<const R: usize, const C: usize, const L: usize>(
    a: &SMatrix<f64, R, C>,
    i: usize,
    mut bits: u64,
    b: &[f64],
) -> [f64; L] {
    let mut acc = [0.0; L];
    let a = a.as_slice();
    while bits != 0 {
        let k = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        // One bounds check on the flat slice (nalgebra's `(i, k)` index checks both).
        let aik = a[i + k * R];
        for (y, x) in acc.iter_mut().zip(&b[k * L..][..L]) {
            *y = aik.mul_add(*x, *y);
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both sparse products against nalgebra's, with zeros in the sparse factor.
    #[test]
    fn sparse_products_equal_the_dense_product() {
        let a = SMatrix::<f64, 5, 7>::from_fn(|r, c| ((r * 7 + c * 13) % 17) as f64 - 8.0);
        let a = a.map(|v| if v.abs() < 5.0 { 0.0 } else { v });
        let b = SMatrix::<f64, 7, 4>::from_fn(|r, c| ((r * 5 + c * 3) % 11) as f64 / 11.0 - 0.4);
        let left = sparse_left_product(&a, &b);
        assert!((left - a * b).amax() < 1e-14, "{}", (left - a * b).amax());
        let m = SMatrix::<f64, 3, 5>::from_fn(|r, c| (r + 2 * c) as f64 - 3.5);
        let right = sparse_right_product(&m, &a);
        assert!((right - m * a).amax() < 1e-13, "{}", (right - m * a).amax());
    }

    /// Against nalgebra's Cholesky; `None` for matrices that are not positive definite.
    #[test]
    fn cholesky_lower_factors_and_rejects() {
        let b = SMatrix::<f64, 15, 15>::from_fn(|r, c| ((r * 7 + c * 3) % 13) as f64 / 13.0 - 0.5);
        let p = b * b.transpose() + SMatrix::identity() * 0.1;
        let l = cholesky_lower(&p).expect("positive definite");
        let want = p.cholesky().expect("positive definite").l();
        assert!((l - want).amax() < 1e-13, "{}", (l - want).amax());
        assert!((l * l.transpose() - p).amax() < 1e-13);
        assert!(
            (0..15).all(|c| (0..c).all(|r| l[(r, c)] == 0.0)),
            "upper triangle not zero"
        );
        let mut indefinite = p;
        indefinite[(7, 7)] = -1.0;
        assert!(cholesky_lower(&indefinite).is_none());
        let mut nan = p;
        nan[(3, 2)] = f64::NAN;
        assert!(cholesky_lower(&nan).is_none());
        assert!(cholesky_lower(&(p * f64::INFINITY)).is_none());
    }

    /// `sparse_sandwich` against the dense product for a factor `R×C` that keeps the
    /// entries with `keep(r, c)`.
    fn check_sandwich<const R: usize, const C: usize>(keep: impl Fn(usize, usize) -> bool) {
        let b = SMatrix::<f64, C, C>::from_fn(|r, c| ((r * 5 + c * 3) % 11) as f64 / 11.0 - 0.4);
        let p = b * b.transpose() + SMatrix::identity();
        let a = SMatrix::<f64, R, C>::from_fn(|r, c| {
            if keep(r, c) {
                ((r * 7 + c * 13) % 17) as f64 - 8.5
            } else {
                0.0
            }
        });
        let want = a * p * a.transpose();
        let got = sparse_sandwich(&a, &p);
        let err = (got - want).amax() / want.amax();
        assert!(err < 1e-14, "{R}×{C}: relative error {err:e}");
    }

    /// The sandwich's passes, the weighted outer sum and the Cholesky factor give the same
    /// bits on pulp's scalar path (`mul_add` by libm) as on the widest this CPU has (FMA
    /// instructions under AVX2).
    #[test]
    fn kernels_are_the_same_bits_on_every_path() {
        let b = SMatrix::<f64, 16, 16>::from_fn(|r, c| ((r * 5 + c * 3) % 11) as f64 / 11.0 - 0.4);
        let p = b * b.transpose() + SMatrix::identity();
        let a = SMatrix::<f64, 16, 16>::from_fn(|r, c| {
            if r == c || (r * 3 + c) % 7 == 0 {
                ((r * 7 + c * 13) % 17) as f64 / 17.0 - 0.45
            } else {
                0.0
            }
        });
        let points: Vec<SVector<f64, 16>> = (0..33)
            .map(|i| b.column(i % 16) * (i as f64 - 16.0))
            .collect();
        let weights: Vec<f64> = (0..33).map(|i| 1.0 / (i as f64 + 2.0)).collect();
        let run = |arch: pulp::Arch| {
            let mut out = SMatrix::<f64, 16, 16>::zeros();
            arch.dispatch(
                #[inline(always)]
                || sandwich_passes(&a, &p, &mut out),
            );
            let outer = arch.dispatch(
                #[inline(always)]
                || outer_sum(&points, &points, &weights),
            );
            let factor = arch.dispatch(
                #[inline(always)]
                || cholesky_columns(&p),
            );
            (out, outer, factor.expect("positive definite"))
        };
        // Without AVX2 the dispatched path is the scalar one: nothing would be compared.
        #[cfg(target_arch = "x86_64")]
        assert!(
            std::arch::is_x86_feature_detected!("avx2"),
            "this CPU has no AVX2: there is no second path to compare with the scalar one"
        );
        let (scalar, wide) = (run(pulp::Arch::Scalar), run(pulp::Arch::new()));
        let outer: SMatrix<f64, 16, 16> = points
            .iter()
            .zip(&weights)
            .map(|(x, w)| x * x.transpose() * *w)
            .sum();
        assert!((scalar.0 - a * p * a.transpose()).amax() < 1e-13);
        assert!((scalar.1 - outer).amax() < 1e-12 * outer.amax());
        assert!((scalar.2 * scalar.2.transpose() - p).amax() < 1e-13);
        let same = |x: &SMatrix<f64, 16, 16>, y: &SMatrix<f64, 16, 16>| {
            x.iter()
                .zip(y.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        assert!(same(&scalar.0, &wide.0), "sandwich");
        assert!(same(&scalar.1, &wide.1), "weighted outer sum");
        assert!(same(&scalar.2, &wide.2), "Cholesky factor");
    }

    /// Sparse factors (the bit-set passes, up to bit 63 of a 64-column factor), a factor
    /// more than half full and a small one (both nalgebra's dense product).
    #[test]
    fn sparse_sandwich_equals_the_dense_product() {
        check_sandwich::<6, 15>(|r, c| (r + 2 * c) % 5 == 0);
        check_sandwich::<16, 16>(|r, c| r == c || (r * 3 + c) % 7 == 0);
        check_sandwich::<4, 64>(|r, c| c == 63 || (r + c) % 9 == 0);
        check_sandwich::<16, 16>(|r, c| (r + c) % 4 != 0);
        check_sandwich::<5, 7>(|_, _| true);
    }
}
