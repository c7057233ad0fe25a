//! nalgebra dynamic matrices (`DMatrix`): `gemm` through matrixmultiply for large states.

use nalgebra::{Cholesky, DMatrix, Dyn, SMatrix, SVector};

use super::{check_outer_lengths, symmetrize, symmetrize_in_place, Backend, Pool};

/// nalgebra's dynamic algebra on backend-owned `DMatrix` workspaces: the engine's
/// matrices are copied in, multiplied with `gemm` (which dispatches to matrixmultiply's
/// blocked kernels above 5×5) and copied out.
///
/// The workspaces are a pool of buffers keyed by shape: each kernel takes what it needs
/// and returns it, so the workspaces themselves are allocated once. `gemm` itself
/// (matrixmultiply) still allocates its packing buffers inside every product, so a step
/// on this backend is not allocation-free. A clone copies the pool.
#[derive(Debug, Clone, Default)]
pub struct NalgebraDynamic {
    pool: Pool<DMatrix<f64>>,
}

impl NalgebraDynamic {
    /// Takes a buffer shaped `r×c` out of the pool (contents unspecified), allocating
    /// only when the pool holds none of that shape.
    fn take(&mut self, r: usize, c: usize) -> DMatrix<f64> {
        self.pool
            .take((r, c), |m| m.shape(), || DMatrix::zeros(r, c))
    }

    /// Takes a buffer filled with `src`.
    fn load<const R: usize, const C: usize>(&mut self, src: &SMatrix<f64, R, C>) -> DMatrix<f64> {
        let mut m = self.take(R, C);
        m.copy_from_slice(src.as_slice());
        m
    }

    /// Takes a buffer filled with `srcᵀ`.
    fn load_transposed<const R: usize, const C: usize>(
        &mut self,
        src: &SMatrix<f64, R, C>,
    ) -> DMatrix<f64> {
        let mut m = self.take(C, R);
        src.transpose_to(&mut m);
        m
    }

    fn put(&mut self, m: DMatrix<f64>) {
        self.pool.put(m);
    }
}

fn store<const R: usize, const C: usize>(m: &DMatrix<f64>) -> SMatrix<f64, R, C> {
    SMatrix::from_column_slice(m.as_slice())
}

impl Backend for NalgebraDynamic {
    const NAME: &'static str = "nalgebra-dynamic";

    fn propagate<const K: usize>(
        &mut self,
        phi: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
        q: &SMatrix<f64, K, K>,
        out: &mut SMatrix<f64, K, K>,
    ) {
        let a = self.load(phi);
        let at = self.load_transposed(phi);
        let b = self.load(p);
        let mut t = self.take(K, K);
        let mut sum = self.load(q);
        t.gemm(1.0, &a, &b, 0.0);
        sum.gemm(1.0, &t, &at, 1.0);
        out.copy_from_slice(sum.as_slice());
        symmetrize_in_place(out);
        for m in [a, at, b, t, sum] {
            self.put(m);
        }
    }

    fn innovation<const K: usize, const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> (SMatrix<f64, K, M>, SMatrix<f64, M, M>) {
        let hm = self.load(h);
        let ht = self.load_transposed(h);
        let pm = self.load(p);
        let mut ph = self.take(K, M);
        let mut s = self.load(r);
        ph.gemm(1.0, &pm, &ht, 0.0);
        s.gemm(1.0, &hm, &ph, 1.0);
        let res = (store::<K, M>(&ph), symmetrize(&store::<M, M>(&s)));
        for m in [hm, ht, pm, ph, s] {
            self.put(m);
        }
        res
    }

    fn gain<const K: usize, const M: usize>(
        &mut self,
        s: &SMatrix<f64, M, M>,
        cross: &SMatrix<f64, K, M>,
        nu: &SVector<f64, M>,
    ) -> Option<(f64, SMatrix<f64, K, M>)> {
        let sm = self.load(s);
        // On failure the slot is simply rebuilt on the next call.
        let chol = Cholesky::<f64, Dyn>::new(sm)?;
        let mut rhs = self.load_transposed(cross);
        chol.solve_mut(&mut rhs);
        let mut v = self.load(&SMatrix::<f64, M, 1>::from_column_slice(nu.as_slice()));
        chol.solve_mut(&mut v);
        let nis = nu.dot(&SVector::<f64, M>::from_column_slice(v.as_slice()));
        let gain = store::<M, K>(&rhs).transpose();
        self.put(chol.unpack_dirty());
        self.put(rhs);
        self.put(v);
        Some((nis, gain))
    }

    fn joseph<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let w = self.load(gain);
        let hm = self.load(h);
        let pm = self.load(p);
        let mut ikh = self.take(K, K);
        ikh.fill_with_identity();
        ikh.gemm(-1.0, &w, &hm, 1.0);
        let mut t = self.take(K, K);
        t.gemm(1.0, &ikh, &pm, 0.0);
        let mut ikh_t = self.take(K, K);
        ikh.transpose_to(&mut ikh_t);
        let mut out = self.take(K, K);
        out.gemm(1.0, &t, &ikh_t, 0.0);
        // + W R Wᵀ (K×M products: cheap).
        let wr = gain * r;
        let mut wr_d = self.take(K, M);
        wr_d.copy_from_slice(wr.as_slice());
        let wt = gain.transpose();
        let mut wt_d = self.take(M, K);
        wt_d.copy_from_slice(wt.as_slice());
        out.gemm(1.0, &wr_d, &wt_d, 1.0);
        let res = store::<K, K>(&out);
        for m in [w, hm, wt_d, pm, ikh, t, ikh_t, out, wr_d] {
            self.put(m);
        }
        res
    }

    fn standard<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        ph: &SMatrix<f64, K, M>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let w = self.load(gain);
        let pht = self.load_transposed(ph);
        let mut out = self.load(p);
        out.gemm(-1.0, &w, &pht, 1.0);
        let res = store::<K, K>(&out);
        for m in [w, pht, out] {
            self.put(m);
        }
        res
    }

    fn downdate<const K: usize, const M: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
        gain: &SMatrix<f64, K, M>,
        s: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let ws = self.load(&(gain * s));
        let wt = self.load_transposed(gain);
        let mut out = self.load(p);
        out.gemm(-1.0, &ws, &wt, 1.0);
        let res = store::<K, K>(&out);
        for m in [ws, wt, out] {
            self.put(m);
        }
        res
    }

    fn sandwich<const K: usize>(
        &mut self,
        j: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let a = self.load(j);
        let at = self.load_transposed(j);
        let b = self.load(p);
        let mut t = self.take(K, K);
        let mut out = self.take(K, K);
        t.gemm(1.0, &a, &b, 0.0);
        out.gemm(1.0, &t, &at, 0.0);
        let res = store::<K, K>(&out);
        for m in [a, at, b, t, out] {
            self.put(m);
        }
        res
    }

    fn cholesky_lower<const K: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
    ) -> Option<SMatrix<f64, K, K>> {
        let m = self.load(p);
        let l = Cholesky::<f64, Dyn>::new(m)?.unpack();
        let res = store::<K, K>(&l);
        self.put(l);
        Some(res)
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
        let mut bt = self.take(n, L);
        for (i, ((ai, bi), wi)) in a.iter().zip(b).zip(w).enumerate() {
            aw.column_mut(i).copy_from(&(ai * *wi));
            for (j, v) in bi.iter().enumerate() {
                bt[(i, j)] = *v;
            }
        }
        let mut out = self.take(K, L);
        out.gemm(1.0, &aw, &bt, 0.0);
        let res = store::<K, L>(&out);
        for m in [aw, bt, out] {
            self.put(m);
        }
        res
    }
}
