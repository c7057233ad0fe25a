//! faer: `matmul` on preallocated buffers and the in-place Cholesky, always `Par::Seq`.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::{factor, solve};
use faer::linalg::matmul::matmul as faer_matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use nalgebra::{SMatrix, SVector};

use super::{check_outer_lengths, symmetrize, symmetrize_in_place, Backend, Pool};

/// faer's dense kernels with `Par::Seq` (faer's default parallelism costs a fork/join of
/// tens of µs per call, more than a whole kernel at filter sizes).
///
/// The engine's `SMatrix` storage is column-major, so it is read in place through
/// `MatRef` views and results are written in place through `MatMut` views; only
/// intermediates live in backend-owned `Mat` buffers, and the Cholesky's scratch in a
/// `MemBuffer`. The buffers are a pool keyed by shape: each kernel takes what it needs and
/// returns it, so once every shape a filter uses has been seen (its first predict and
/// updates), a step allocates nothing, whatever the mix of kernels and measurement sizes.
/// A clone gets the same buffers.
#[derive(Default)]
pub struct Faer {
    pool: Pool<Mat<f64>>,
    stack: Option<(usize, MemBuffer)>,
}

impl std::fmt::Debug for Faer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Faer").field("pool", &self.pool).finish()
    }
}

impl Clone for Faer {
    fn clone(&self) -> Self {
        let mut copy = Self {
            pool: self.pool.clone(),
            stack: None,
        };
        if let Some((dim, _)) = &self.stack {
            copy.stack(*dim);
        }
        copy
    }
}

/// Clears the upper halves of the vector registers after faer's kernels.
///
/// faer's AVX-512 matrix-multiply microkernels (used from about 32×32 up) return with the
/// upper register halves dirty. Every legacy-SSE instruction after that — which is all of
/// the baseline-x86-64 code around them: the model, the dual numbers, libm's `sin` — then
/// pays a transition penalty that can make a whole step several times slower, and it
/// lasts well past the faer call. `vzeroupper` restores the clean state.
#[inline]
fn clean_upper_state() {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx")]
        fn zero_upper() {
            // A safe intrinsic inside a function that enables `avx`.
            core::arch::x86_64::_mm256_zeroupper();
        }
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX (checked just above), the only requirement of
            // calling a `#[target_feature(enable = "avx")]` function.
            unsafe { zero_upper() }
        }
    }
}

fn view<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(m.as_slice(), R, C)
}

fn view_mut<const R: usize, const C: usize>(m: &mut SMatrix<f64, R, C>) -> MatMut<'_, f64> {
    MatMut::from_column_major_slice_mut(m.as_mut_slice(), R, C)
}

/// faer's `matmul`, then [`clean_upper_state`].
#[allow(clippy::too_many_arguments)]
fn matmul(
    dst: MatMut<'_, f64>,
    beta: Accum,
    lhs: MatRef<'_, f64>,
    rhs: MatRef<'_, f64>,
    alpha: f64,
    par: Par,
) {
    faer_matmul(dst, beta, lhs, rhs, alpha, par);
    clean_upper_state();
}

impl Faer {
    /// Takes a buffer shaped `r×c` out of the pool (contents unspecified), allocating
    /// only when the pool holds none of that shape.
    fn take(&mut self, r: usize, c: usize) -> Mat<f64> {
        let shape = |m: &Mat<f64>| (m.nrows(), m.ncols());
        self.pool.take((r, c), shape, || Mat::zeros(r, c))
    }

    fn put(&mut self, m: Mat<f64>) {
        self.pool.put(m);
    }

    /// The Cholesky scratch for dimension `n` (kept; grown when a larger `n` comes).
    fn stack(&mut self, n: usize) -> &mut MemStack {
        if self.stack.as_ref().is_none_or(|(dim, _)| *dim < n) {
            let req = StackReq::any_of(&[
                factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default()),
                solve::solve_in_place_scratch::<f64>(n, n + 1, Par::Seq),
            ]);
            self.stack = Some((n, MemBuffer::new(req)));
        }
        MemStack::new(&mut self.stack.as_mut().expect("just set").1)
    }

    /// Factors `a` in place into its lower Cholesky factor (the strict upper triangle is
    /// left as it was). False when `a` is not positive definite.
    fn factor_in_place(&mut self, a: MatMut<'_, f64>) -> bool {
        let n = a.nrows();
        let ok = factor::cholesky_in_place(
            a,
            Default::default(),
            Par::Seq,
            self.stack(n),
            Default::default(),
        )
        .is_ok();
        clean_upper_state();
        ok
    }
}

impl Backend for Faer {
    const NAME: &'static str = "faer";

    fn propagate<const K: usize>(
        &mut self,
        phi: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
        q: &SMatrix<f64, K, K>,
        out: &mut SMatrix<f64, K, K>,
    ) {
        let mut t = self.take(K, K);
        matmul(
            t.as_mut(),
            Accum::Replace,
            view(phi),
            view(p),
            1.0,
            Par::Seq,
        );
        out.copy_from(q);
        matmul(
            view_mut(out),
            Accum::Add,
            t.as_ref(),
            view(phi).transpose(),
            1.0,
            Par::Seq,
        );
        self.put(t);
        symmetrize_in_place(out);
    }

    fn innovation<const K: usize, const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> (SMatrix<f64, K, M>, SMatrix<f64, M, M>) {
        let mut ph = SMatrix::<f64, K, M>::zeros();
        matmul(
            view_mut(&mut ph),
            Accum::Replace,
            view(p),
            view(h).transpose(),
            1.0,
            Par::Seq,
        );
        let mut s = *r;
        matmul(
            view_mut(&mut s),
            Accum::Add,
            view(h),
            view(&ph),
            1.0,
            Par::Seq,
        );
        (ph, symmetrize(&s))
    }

    fn gain<const K: usize, const M: usize>(
        &mut self,
        s: &SMatrix<f64, M, M>,
        cross: &SMatrix<f64, K, M>,
        nu: &SVector<f64, M>,
    ) -> Option<(f64, SMatrix<f64, K, M>)> {
        let mut l = *s;
        if !self.factor_in_place(view_mut(&mut l)) {
            return None;
        }
        // One solve for [Cᵀ | ν] (M × (K+1)).
        let mut rhs = self.take(M, K + 1);
        for i in 0..M {
            for j in 0..K {
                rhs[(i, j)] = cross[(j, i)];
            }
            rhs[(i, K)] = nu[i];
        }
        solve::solve_in_place(view(&l), rhs.as_mut(), Par::Seq, self.stack(M));
        clean_upper_state();
        let gain = SMatrix::<f64, K, M>::from_fn(|j, i| rhs[(i, j)]);
        let nis = (0..M).map(|i| nu[i] * rhs[(i, K)]).sum();
        self.put(rhs);
        Some((nis, gain))
    }

    fn joseph<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let mut ikh = self.take(K, K);
        ikh.fill(0.0);
        for i in 0..K {
            ikh[(i, i)] = 1.0;
        }
        matmul(
            ikh.as_mut(),
            Accum::Add,
            view(gain),
            view(h),
            -1.0,
            Par::Seq,
        );
        let mut t = self.take(K, K);
        matmul(
            t.as_mut(),
            Accum::Replace,
            ikh.as_ref(),
            view(p),
            1.0,
            Par::Seq,
        );
        let mut out = SMatrix::<f64, K, K>::zeros();
        matmul(
            view_mut(&mut out),
            Accum::Replace,
            t.as_ref(),
            ikh.as_ref().transpose(),
            1.0,
            Par::Seq,
        );
        let wr = gain * r;
        matmul(
            view_mut(&mut out),
            Accum::Add,
            view(&wr),
            view(gain).transpose(),
            1.0,
            Par::Seq,
        );
        self.put(ikh);
        self.put(t);
        out
    }

    fn standard<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        ph: &SMatrix<f64, K, M>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let mut out = *p;
        matmul(
            view_mut(&mut out),
            Accum::Add,
            view(gain),
            view(ph).transpose(),
            -1.0,
            Par::Seq,
        );
        out
    }

    fn downdate<const K: usize, const M: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
        gain: &SMatrix<f64, K, M>,
        s: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let ws = gain * s;
        let mut out = *p;
        matmul(
            view_mut(&mut out),
            Accum::Add,
            view(&ws),
            view(gain).transpose(),
            -1.0,
            Par::Seq,
        );
        out
    }

    fn sandwich<const K: usize>(
        &mut self,
        j: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let mut t = self.take(K, K);
        matmul(t.as_mut(), Accum::Replace, view(j), view(p), 1.0, Par::Seq);
        let mut out = SMatrix::<f64, K, K>::zeros();
        matmul(
            view_mut(&mut out),
            Accum::Replace,
            t.as_ref(),
            view(j).transpose(),
            1.0,
            Par::Seq,
        );
        self.put(t);
        out
    }

    fn cholesky_lower<const K: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
    ) -> Option<SMatrix<f64, K, K>> {
        let mut l = *p;
        if !self.factor_in_place(view_mut(&mut l)) {
            return None;
        }
        for j in 1..K {
            for i in 0..j {
                l[(i, j)] = 0.0;
            }
        }
        Some(l)
    }

    fn weighted_outer<const K: usize, const L: usize>(
        &mut self,
        a: &[SVector<f64, K>],
        b: &[SVector<f64, L>],
        w: &[f64],
    ) -> SMatrix<f64, K, L> {
        check_outer_lengths(a.len(), b.len(), w.len());
        let n = a.len();
        let mut aw = self.take(K, n);
        let mut bm = self.take(L, n);
        for (i, ((ai, bi), wi)) in a.iter().zip(b).zip(w).enumerate() {
            for k in 0..K {
                aw[(k, i)] = ai[k] * *wi;
            }
            for k in 0..L {
                bm[(k, i)] = bi[k];
            }
        }
        let mut out = SMatrix::<f64, K, L>::zeros();
        matmul(
            view_mut(&mut out),
            Accum::Replace,
            aw.as_ref(),
            bm.as_ref().transpose(),
            1.0,
            Par::Seq,
        );
        self.put(aw);
        self.put(bm);
        out
    }
}
