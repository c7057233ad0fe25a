//! The default backend: nalgebra fixed-size matrices on the stack.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::{check_outer_lengths, symmetrize, Backend};

/// nalgebra's fixed-size (`SMatrix`) algebra: no heap, no scratch. The default backend
/// and the fastest for small states (see BENCHMARKS.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct NalgebraFixed;

impl Backend for NalgebraFixed {
    const NAME: &'static str = "nalgebra-fixed";

    #[inline]
    fn propagate<const K: usize>(
        &mut self,
        phi: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
        q: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K> {
        let a = phi * p * phi.transpose() + q;
        symmetrize(&a)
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
        ikh * p * ikh.transpose() + gain * r * gain.transpose()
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
        j * p * j.transpose()
    }

    #[inline]
    fn cholesky_lower<const K: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
    ) -> Option<SMatrix<f64, K, K>> {
        p.cholesky().map(|c| c.l())
    }

    #[inline]
    fn weighted_outer<const K: usize, const L: usize>(
        &mut self,
        a: &[SVector<f64, K>],
        b: &[SVector<f64, L>],
        w: &[f64],
    ) -> SMatrix<f64, K, L> {
        // In-place rank-1 updates (`ger`): one pass over the K×L entries per point, where
        // `out += a bᵀ · w` made two temporaries and three passes (measured: a third of a
        // UKF predict on the INS).
        check_outer_lengths(a.len(), b.len(), w.len());
        let mut out = SMatrix::<f64, K, L>::zeros();
        for ((ai, bi), wi) in a.iter().zip(b).zip(w) {
            out.ger(*wi, ai, bi, 1.0);
        }
        out
    }
}
