//! Covariance-algebra backends: the matrix kernels of the engines, chosen by one type
//! parameter.
//!
//! The engines keep their state and covariance as fixed-size nalgebra matrices
//! (`SMatrix`, the public API) and hand every O(K³) or O(K²M) piece of matrix work —
//! covariance propagation `ΦPΦᵀ + Q`, the innovation covariance `HPHᵀ + R` and `PHᵀ`,
//! the Cholesky factor and solve for the gain and the NIS, the Joseph update, the
//! error-state reset `JPJᵀ`, the sigma-point square root and the sigma-point
//! covariance sums — to a [`Backend`]:
//!
//! - [`NalgebraFixed`] (the default): fixed-size `SMatrix` algebra on the stack — its own
//!   sparse sandwiches, products and Cholesky, SIMD-dispatched at run time (AVX2 where
//!   the CPU has it, the same bits either way), nalgebra's products for small or dense
//!   factors. No heap, no scratch; the fastest for the small states of navigation filters.
//! - [`NalgebraDynamic`]: the same algebra on `DMatrix` workspaces owned by the backend
//!   (copied in and out), i.e. nalgebra's `gemm` (matrixmultiply) for large states.
//! - `Faer` (cargo feature `faer`, off by default; the crate's own tests and benches turn
//!   it on through a dev-dependency on themselves): faer's `matmul` and in-place Cholesky,
//!   always `Par::Seq`, reading the engine's matrices in place through `MatRef` views and
//!   writing into a pool of scratch buffers keyed by shape: after the first predict and
//!   update, a step allocates nothing (`tests/no_alloc.rs`, every engine).
//!
//! A backend owns only scratch: it is not serialised (a restored filter rebuilds it on
//! first use), and cloning a filter clones the workspace. Results agree
//! across backends to round-off (`tests/backends.rs`).
//!
//! ```
//! use fusekit::backend::NalgebraDynamic;
//! use fusekit::{Continuous, Euclidean, Filter, Kalman, ProcessModel, ProcessNoise, Scalar};
//! use nalgebra::{SMatrix, SVector};
//!
//! struct Drift;
//! impl ProcessModel<2, 1> for Drift {
//!     fn derivative<S: Scalar>(&self, x: &SVector<S, 2>, u: &SVector<S, 1>, _t: f64) -> SVector<S, 2> {
//!         SVector::<S, 2>::new(x[1], u[0])
//!     }
//! }
//! let ekf = Kalman::ekf(
//!     Continuous::new(Drift),
//!     Euclidean,
//!     SVector::<f64, 2>::zeros(),
//!     SMatrix::<f64, 2, 2>::identity(),
//!     ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(0.1)),
//!     0.0,
//! )
//! .unwrap();
//! // The same filter, its covariance algebra on DMatrix workspaces.
//! let mut ekf = ekf.with_backend(NalgebraDynamic::default());
//! ekf.predict(&SVector::<f64, 1>::new(1.0), 0.1).unwrap();
//! assert!(ekf.covariance()[(0, 0)] > 1.0);
//! ```

mod dense;
#[cfg(feature = "faer")]
mod faer;
mod nalgebra_fixed;

pub use dense::NalgebraDynamic;
#[cfg(feature = "faer")]
pub use faer::Faer;
pub(crate) use nalgebra_fixed::sparse_sandwich_into;
pub use nalgebra_fixed::{
    cholesky_lower, sparse_left_product, sparse_right_product, sparse_sandwich, NalgebraFixed,
};

use nalgebra::{SMatrix, SVector};

/// The covariance kernels the engines need. `K` is the size of the engine's covariance,
/// `M` a measurement size, `L` a second dimension of sigma-point sums.
///
/// Every method takes `&mut self` so that a backend can keep preallocated workspaces;
/// none may fail except the two factorisations, which return `None` when the matrix is
/// not (numerically) positive definite.
pub trait Backend: Clone + std::fmt::Debug + Default + Send + Sync + 'static {
    /// A short name for tables and messages.
    const NAME: &'static str;

    /// `Φ P Φᵀ + Q`, symmetrised as `(A + Aᵀ)/2`, written into `out` (every entry): the
    /// hot kernel of every predict, so its kilobyte result is not returned by value (it
    /// would be copied out at each level).
    fn propagate<const K: usize>(
        &mut self,
        phi: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
        q: &SMatrix<f64, K, K>,
        out: &mut SMatrix<f64, K, K>,
    );

    /// `(P Hᵀ, S)` with `S = H P Hᵀ + R` symmetrised.
    fn innovation<const K: usize, const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> (SMatrix<f64, K, M>, SMatrix<f64, M, M>);

    /// Factors `S` (Cholesky) and returns `(νᵀ S⁻¹ ν, C S⁻¹)` for the cross-covariance
    /// `C` (`PHᵀ` for the Kalman engines, `P_xz` for the UKF): the NIS and the gain.
    /// `None` when `S` is not positive definite.
    fn gain<const K: usize, const M: usize>(
        &mut self,
        s: &SMatrix<f64, M, M>,
        cross: &SMatrix<f64, K, M>,
        nu: &SVector<f64, M>,
    ) -> Option<(f64, SMatrix<f64, K, M>)>;

    /// The Joseph form `(I − WH) P (I − WH)ᵀ + W R Wᵀ` for gain `W` (not symmetrised).
    fn joseph<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        h: &SMatrix<f64, M, K>,
        p: &SMatrix<f64, K, K>,
        r: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K>;

    /// The standard form `P − W (P Hᵀ)ᵀ` (not symmetrised).
    fn standard<const K: usize, const M: usize>(
        &mut self,
        gain: &SMatrix<f64, K, M>,
        ph: &SMatrix<f64, K, M>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K>;

    /// `P − W S Wᵀ` (the UKF's covariance update, not symmetrised).
    fn downdate<const K: usize, const M: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
        gain: &SMatrix<f64, K, M>,
        s: &SMatrix<f64, M, M>,
    ) -> SMatrix<f64, K, K>;

    /// `J P Jᵀ` (the error-state reset).
    fn sandwich<const K: usize>(
        &mut self,
        j: &SMatrix<f64, K, K>,
        p: &SMatrix<f64, K, K>,
    ) -> SMatrix<f64, K, K>;

    /// The lower Cholesky factor `L` (`LLᵀ = P`) of a symmetric `P` (the sigma-point square
    /// root), or `None` when `P` is not positive definite. Reads `P`'s lower triangle only.
    fn cholesky_lower<const K: usize>(
        &mut self,
        p: &SMatrix<f64, K, K>,
    ) -> Option<SMatrix<f64, K, K>>;

    /// `Σᵢ wᵢ aᵢ bᵢᵀ` (sigma-point covariances and cross-covariances). The three slices
    /// have the same length.
    fn weighted_outer<const K: usize, const L: usize>(
        &mut self,
        a: &[SVector<f64, K>],
        b: &[SVector<f64, L>],
        w: &[f64],
    ) -> SMatrix<f64, K, L>;
}

/// `(A + Aᵀ)/2`.
#[inline]
pub(crate) fn symmetrize<const K: usize>(a: &SMatrix<f64, K, K>) -> SMatrix<f64, K, K> {
    let mut s = *a;
    symmetrize_in_place(&mut s);
    s
}

/// [`symmetrize`] in place, over the pairs below the diagonal: the same bits as
/// `(A + Aᵀ)/2` (each pair's sum is the same either way; a diagonal entry is itself),
/// without the transposed temporary and its sum.
#[inline(always)]
pub(crate) fn symmetrize_in_place<const K: usize>(a: &mut SMatrix<f64, K, K>) {
    for j in 0..K {
        for i in j + 1..K {
            let v = (a[(i, j)] + a[(j, i)]) * 0.5;
            a[(i, j)] = v;
            a[(j, i)] = v;
        }
    }
}

/// The scratch buffers of a heap backend, reused by shape: a kernel takes what it needs and
/// puts it back, so after a filter's first steps no kernel allocates a buffer.
#[derive(Clone)]
pub(crate) struct Pool<M> {
    bufs: Vec<M>,
}

impl<M> Default for Pool<M> {
    fn default() -> Self {
        Self { bufs: Vec::new() }
    }
}

impl<M> Pool<M> {
    /// The most buffers kept, so a caller that returns more than it took cannot grow the
    /// pool without limit.
    const MAX: usize = 64;

    /// A buffer of `shape` (`shape_of` reads a buffer's), or a new one from `make`.
    pub(crate) fn take(
        &mut self,
        shape: (usize, usize),
        shape_of: impl Fn(&M) -> (usize, usize),
        make: impl FnOnce() -> M,
    ) -> M {
        match self.bufs.iter().position(|m| shape_of(m) == shape) {
            Some(k) => self.bufs.swap_remove(k),
            None => make(),
        }
    }

    /// Returns a buffer.
    pub(crate) fn put(&mut self, m: M) {
        if self.bufs.len() < Self::MAX {
            self.bufs.push(m);
        }
    }
}

/// The number of buffers, not their contents.
impl<M> std::fmt::Debug for Pool<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("buffers", &self.bufs.len())
            .finish()
    }
}

/// Runs `f` compiled for the widest vector instructions of this CPU (pulp's run-time
/// dispatch, detected once: AVX2 where the CPU has it, else the x86-64 baseline's SSE2).
/// `f`'s loops over fixed-length columns then run 4 lanes wide instead of 2. The
/// arithmetic is the same operations in the same order on every path, and no product and
/// sum is fused implicitly; the sparse kernels' fused multiply-adds are explicit
/// `f64::mul_add`, one rounding on every path (the FMA instruction under AVX2, libm's
/// `fma` on the baseline). So the results are the same bits on every CPU.
///
/// `entries` is the size of the work's largest matrix: below 64 (8×8) the dispatch (a
/// call into a function compiled apart, the result moved back) costs more than wider
/// vectors save, and `f` runs inline.
#[inline(always)]
pub(crate) fn vectorized<R>(entries: usize, f: impl FnOnce() -> R) -> R {
    static ARCH: std::sync::LazyLock<pulp::Arch> = std::sync::LazyLock::new(pulp::Arch::new);
    if entries < 64 {
        f()
    } else {
        ARCH.dispatch(f)
    }
}

/// `weighted_outer`'s precondition, an engine invariant (one weight per sigma point), not
/// data: a mismatch would sum stale or missing columns.
pub(crate) fn check_outer_lengths(a: usize, b: usize, w: usize) {
    assert!(
        a == b && a == w,
        "weighted_outer: lengths differ ({a}, {b}, {w})"
    );
}
