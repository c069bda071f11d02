//! The lanes' counterpart of `linalg.rs`: the Cholesky factor of a
//! symmetric N×N matrix (the 3×3 of the measurement, the 3×3 or 4×4 of the
//! state) and the triangular solves on it (SPEC §4.1), lane by lane, with
//! the scalar code's operations in its order.

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::lane::{norm_squared, Rows, Square, ONE};
use super::pack::{Mask, Pack};

/// A lower Cholesky factor and the reciprocals of its diagonal.
///
/// `linalg::cholesky` forms `1/L_jj` to scale column j, and the scalar
/// solves form `1/L_ii` again from the factor: the same division of the
/// same numbers, so the solves here reuse the factor's instead of dividing
/// again (the divider is the busiest unit of the kernel).
#[derive(Clone, Copy)]
pub(super) struct Factor<const N: usize> {
    /// L.
    pub(super) lower: Square<N>,
    /// 1/L_ii.
    pub(super) inverse: [Pack; N],
}

/// `linalg::cholesky`: the lower factor and the lanes where it exists.
#[inline(always)]
pub(super) fn cholesky<const N: usize>(m: &Square<N>) -> (Factor<N>, Mask) {
    let mut lower = [[Pack::zero(); N]; N];
    let mut inverses = [Pack::zero(); N];
    let mut ok = Mask::splat(true);
    for j in 0..N {
        let mut pivot = m[j][j];
        for k in 0..j {
            pivot = pivot - lower[j][k] * lower[j][k];
        }
        // 0 < p < ∞; written with `p − p = 0` (false for ±∞ and NaN) as
        // the finiteness test, which stays a vector comparison where a
        // bound on p is turned into scalar bit tests.
        #[allow(clippy::eq_op)]
        let positive = pivot.test(pivot, |p, _| (p > 0.0) & (p - p == 0.0));
        ok = ok & positive;
        let diagonal = pivot.sqrt();
        let inverse = Pack::splat(ONE) / diagonal;
        lower[j][j] = diagonal;
        inverses[j] = inverse;
        for i in (j + 1)..N {
            let mut sum = m[i][j];
            for k in 0..j {
                sum = sum - lower[i][k] * lower[j][k];
            }
            lower[i][j] = sum * inverse;
        }
    }
    (
        Factor {
            lower,
            inverse: inverses,
        },
        ok,
    )
}

/// `linalg::solve_lower` for one column.
#[inline(always)]
pub(super) fn solve_lower<const N: usize>(factor: &Factor<N>, rhs: &[Pack; N]) -> [Pack; N] {
    let (lower, inverse) = (&factor.lower, &factor.inverse);
    let mut y = *rhs;
    for i in 0..N {
        let mut sum = y[i];
        for k in 0..i {
            sum = sum - lower[i][k] * y[k];
        }
        y[i] = sum * inverse[i];
    }
    y
}

/// `linalg::solve_lower_transpose` for one column.
#[inline(always)]
pub(super) fn solve_lower_transpose<const N: usize>(factor: &Factor<N>, rhs: &[Pack; N]) -> [Pack; N] {
    let (lower, inverse) = (&factor.lower, &factor.inverse);
    let mut y = *rhs;
    for i in (0..N).rev() {
        let mut sum = y[i];
        for k in (i + 1)..N {
            sum = sum - lower[k][i] * y[k];
        }
        y[i] = sum * inverse[i];
    }
    y
}

/// `linalg::cholesky_solve` for one column.
#[inline(always)]
pub(super) fn cholesky_solve<const N: usize>(factor: &Factor<N>, rhs: &[Pack; N]) -> [Pack; N] {
    solve_lower_transpose(factor, &solve_lower(factor, rhs))
}

/// `linalg::mahalanobis_squared`.
#[inline(always)]
pub(super) fn mahalanobis_squared<const N: usize>(factor: &Factor<N>, v: &[Pack; N]) -> Pack {
    norm_squared(&solve_lower(factor, v))
}

/// The rows of `K = P_xz·(L·Lᵀ)⁻¹` (`linalg::right_cholesky_solve`).
#[inline(always)]
pub(super) fn right_solve<const R: usize, const N: usize>(
    factor: &Factor<N>,
    cross: &Rows<R, N>,
) -> Rows<R, N> {
    let mut gain = *cross;
    for r in 0..R {
        gain[r] = cholesky_solve(factor, &cross[r]);
    }
    gain
}
