//! nalgebra dynamic matrices (`DMatrix`): `gemm` through matrixmultiply for large states.

use nalgebra::{Cholesky, DMatrix, Dyn, SMatrix, SVector};

use super::{symmetrize, Backend};

/// Slots of the workspace (each kernel uses fixed slots, so shapes rarely change and the
/// buffers are reused from step to step).
const SLOTS: usize = 8;

/// nalgebra's dynamic algebra on backend-owned `DMatrix` workspaces: the engine's
/// matrices are copied in, multiplied with `gemm` (which dispatches to matrixmultiply's
/// blocked kernels above 5×5) and copied out.
///
/// The workspaces are allocated on first use and kept; a clone copies them.
#[derive(Debug, Clone, Default)]
pub struct NalgebraDynamic {
    slots: Vec<DMatrix<f64>>,
}

impl NalgebraDynamic {
    /// Takes slot `i` out of the workspace, shaped `r×c` (contents unspecified).
    fn take(&mut self, i: usize, r: usize, c: usize) -> DMatrix<f64> {
        if self.slots.len() < SLOTS {
            self.slots.resize_with(SLOTS, || DMatrix::zeros(0, 0));
        }
        let m = std::mem::replace(&mut self.slots[i], DMatrix::zeros(0, 0));
        if m.shape() == (r, c) {
            m
        } else {
            DMatrix::zeros(r, c)
        }
    }

    /// Takes slot `i` filled with `src`.
    fn load<const R: usize, const C: usize>(
        &mut self,
        i: usize,
        src: &SMatrix<f64, R, C>,
    ) -> DMatrix<f64> {
        let mut m = self.take(i, R, C);
        m.copy_from_slice(src.as_slice());
        m
    }

    /// Takes slot `i` filled with `srcᵀ`.
    fn load_transposed<const R: usize, const C: usize>(
        &mut self,
        i: usize,
        src: &SMatrix<f64, R, C>,
    ) -> DMatrix<f64> {
        let mut m = self.take(i, C, R);
        src.transpose_to(&mut m);
        m
    }

    fn put(&mut self, i: usize, m: DMatrix<f64>) {
        self.slots[i] = m;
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
    ) -> SMatrix<f64, K, K> {
        let a = self.load(0, phi);
        let at = self.load_transposed(1, phi);
        let b = self.load(2, p);
        let mut t = self.take(3, K, K);
        let mut out = self.load(4, q);
        t.gemm(1.0, &a, &b, 0.0);
        out.gemm(1.0, &t, &at, 1.0);
        let res = symmetrize(&store::<K, K>(&out));
        for (i, m) in [a, at, b, t, out].into_iter().enumerate() {
            self.put(i, m);
        }
        res
    }

    fn innovation<const K: usize, const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> (SMatrix<f64, K, M>, SMatrix<f64, M, M>) {
        let hm = self.load(0, h);
        let ht = self.load_transposed(1, h);
        let pm = self.load(2, p);
        let mut ph = self.take(3, K, M);
        let mut s = self.load(4, r);
        ph.gemm(1.0, &pm, &ht, 0.0);
        s.gemm(1.0, &hm, &ph, 1.0);
        let res = (store::<K, M>(&ph), symmetrize(&store::<M, M>(&s)));
        for (i, m) in [hm, ht, pm, ph, s].into_iter().enumerate() {
            self.put(i, m);
        }
        res
    }

    fn gain<const K: usize, const M: usize>(
        &mut self,
        s: &SMatrix<f64, M, M>,
        cross: &SMatrix<f64, K, M>,
        nu: &SVector<f64, M>,
    ) -> Option<(f64, SMatrix<f64, K, M>)> {
        let sm = self.load(5, s);
        // On failure the slot is simply rebuilt on the next call.
        let chol = Cholesky::<f64, Dyn>::new(sm)?;
        let mut rhs = self.load_transposed(6, cross);
        chol.solve_mut(&mut rhs);
        let mut v = self.load(7, &SMatrix::<f64, M, 1>::from_column_slice(nu.as_slice()));
        chol.solve_mut(&mut v);
        let nis = nu.dot(&SVector::<f64, M>::from_column_slice(v.as_slice()));
        let gain = store::<M, K>(&rhs).transpose();
        self.put(5, chol.unpack_dirty());
        self.put(6, rhs);
        self.put(7, v);
        Some((nis, gain))
    }

    fn joseph<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let w = self.load(0, gain);
        let hm = self.load(1, h);
        let pm = self.load(2, p);
        let mut ikh = self.take(3, K, K);
        ikh.fill_with_identity();
        ikh.gemm(-1.0, &w, &hm, 1.0);
        let mut t = self.take(4, K, K);
        t.gemm(1.0, &ikh, &pm, 0.0);
        let mut ikh_t = self.take(5, K, K);
        ikh.transpose_to(&mut ikh_t);
        let mut out = self.take(6, K, K);
        out.gemm(1.0, &t, &ikh_t, 0.0);
        // + W R Wᵀ (K×M products: cheap).
        let wr = gain * r;
        let mut wr_d = self.take(7, K, M);
        wr_d.copy_from_slice(wr.as_slice());
        let wt = gain.transpose();
        let mut wt_d = self.take(1, M, K);
        wt_d.copy_from_slice(wt.as_slice());
        out.gemm(1.0, &wr_d, &wt_d, 1.0);
        let res = store::<K, K>(&out);
        for (i, m) in [w, wt_d, pm, ikh, t, ikh_t, out, wr_d]
            .into_iter()
            .enumerate()
        {
            self.put(i, m);
        }
        res
    }

    fn standard<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        ph: &SMatrix<f64, K, M>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let w = self.load(0, gain);
        let pht = self.load_transposed(1, ph);
        let mut out = self.load(2, p);
        out.gemm(-1.0, &w, &pht, 1.0);
        let res = store::<K, K>(&out);
        for (i, m) in [w, pht, out].into_iter().enumerate() {
            self.put(i, m);
        }
        res
    }

    fn downdate<const K: usize, const M: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
        gain: &SMatrix<f64, K, M>,
        s: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K> {
        let ws = self.load(0, &(gain * s));
        let wt = self.load_transposed(1, gain);
        let mut out = self.load(2, p);
        out.gemm(-1.0, &ws, &wt, 1.0);
        let res = store::<K, K>(&out);
        for (i, m) in [ws, wt, out].into_iter().enumerate() {
            self.put(i, m);
        }
        res
    }

    fn sandwich<const K: usize>(
        &mut self,
        j: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let a = self.load(0, j);
        let at = self.load_transposed(1, j);
        let b = self.load(2, p);
        let mut t = self.take(3, K, K);
        let mut out = self.take(4, K, K);
        t.gemm(1.0, &a, &b, 0.0);
        out.gemm(1.0, &t, &at, 0.0);
        let res = store::<K, K>(&out);
        for (i, m) in [a, at, b, t, out].into_iter().enumerate() {
            self.put(i, m);
        }
        res
    }

    fn cholesky_lower<const K: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
    ) -> Option<SMatrix<f64, K, K>> {
        let m = self.load(0, p);
        let l = Cholesky::<f64, Dyn>::new(m)?.unpack();
        let res = store::<K, K>(&l);
        self.put(0, l);
        Some(res)
    }

    fn weighted_outer<const K: usize, const L: usize>(
        &mut self,
        a: &[SVector<f64, K>],
        b: &[SVector<f64, L>],
        w: &[f64],
    ) -> SMatrix<f64, K, L> {
        // An engine invariant (one weight per sigma point), not data: a mismatch would
        // leave stale scratch columns in the sum.
        assert!(
            a.len() == b.len() && a.len() == w.len(),
            "weighted_outer: lengths differ"
        );
        let n = a.len();
        let mut aw = self.take(0, K, n);
        let mut bt = self.take(1, n, L);
        for (i, ((ai, bi), wi)) in a.iter().zip(b).zip(w).enumerate() {
            aw.column_mut(i).copy_from(&(ai * *wi));
            for (j, v) in bi.iter().enumerate() {
                bt[(i, j)] = *v;
            }
        }
        let mut out = self.take(2, K, L);
        out.gemm(1.0, &aw, &bt, 0.0);
        let res = store::<K, L>(&out);
        for (i, m) in [aw, bt, out].into_iter().enumerate() {
            self.put(i, m);
        }
        res
    }
}
