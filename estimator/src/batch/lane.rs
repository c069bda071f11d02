//! The lane types of the lanes kernel (vectors and matrices of [`Pack`]s:
//! the measurement's 3-vector and packed symmetric 3×3 matrix, and the
//! state's N-vector and N×N matrices for N = 3 or 4 states) and their
//! element-wise algebra: sums, products, selections, each in nalgebra's
//! order of operations so that a lane computes what the scalar code
//! computes for its vehicle.
//!
//! The macros expand index loops in place (closures handed to `array::map`
//! are not reliably inlined into the AVX2 kernel).

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::pack::{Mask, Pack};

/// `[e(0), e(1), e(2)]`, expanded in place: closures handed to
/// `array::map` are not reliably inlined into the AVX2 kernel.
macro_rules! by_index {
    ($i:ident => $e:expr) => {
        [
            {
                let $i = 0;
                $e
            },
            {
                let $i = 1;
                $e
            },
            {
                let $i = 2;
                $e
            },
        ]
    };
}

/// The six entries of a [`Symmetric`], `e(i, k)` for its `(i, k)` in order,
/// expanded in place.
macro_rules! by_pair {
    ($i:ident, $k:ident => $e:expr) => {
        [
            {
                let ($i, $k) = (0, 0);
                $e
            },
            {
                let ($i, $k) = (0, 1);
                $e
            },
            {
                let ($i, $k) = (0, 2);
                $e
            },
            {
                let ($i, $k) = (1, 1);
                $e
            },
            {
                let ($i, $k) = (1, 2);
                $e
            },
            {
                let ($i, $k) = (2, 2);
                $e
            },
        ]
    };
}

/// The symmetric `N×N` matrix with `e(i, k)` at `(i, k)` and `(k, i)` for
/// `i ≤ k`: the upper triangle computed, the lower one its copy.
macro_rules! by_upper {
    ($n:expr, $i:ident, $k:ident => $e:expr) => {{
        let mut m = [[$crate::batch::pack::Pack::zero(); $n]; $n];
        for $i in 0..$n {
            for $k in $i..$n {
                let value = $e;
                m[$i][$k] = value;
                m[$k][$i] = value;
            }
        }
        m
    }};
}

pub(super) use {by_index, by_pair, by_upper};

/// A 3-vector of lanes (measurement space).
pub(crate) type Vector = [Pack; 3];
/// An `R×C` matrix of lanes, `[row][column]`.
pub(crate) type Rows<const R: usize, const C: usize> = [[Pack; C]; R];
/// A 3×3 matrix of lanes.
pub(crate) type Matrix = Rows<3, 3>;
/// A symmetric `N×N` matrix of lanes over the state, stored whole (both
/// triangles hold the same values).
pub(crate) type Square<const N: usize> = Rows<N, N>;
/// A symmetric 3×3 matrix of lanes, its upper triangle in the order
/// 00, 01, 02, 11, 12, 22 (the order of an estimate's covariance).
pub(crate) type Symmetric = [Pack; 6];

/// Position of `(i, j)` in a [`Symmetric`].
#[inline(always)]
pub(crate) const fn sym_index(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    match (i, j) {
        (0, 0) => 0,
        (0, 1) => 1,
        (0, 2) => 2,
        (1, 1) => 3,
        (1, 2) => 4,
        _ => 5,
    }
}

/// One, the numerator of the kernel's reciprocals (`Pack::splat(ONE) / x`).
pub(super) const ONE: f64 = 1.0;

/// The full matrix of a [`Symmetric`].
#[inline(always)]
pub(super) fn full(a: &Symmetric) -> Matrix {
    let mut m = [[Pack::zero(); 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, entry) in row.iter_mut().enumerate() {
            *entry = a[sym_index(i, j)];
        }
    }
    m
}

/// nalgebra's `norm_squared` of an N-vector, N ≤ 4: its `dot` adds the
/// squares left to right up to three entries, and as `(a + c) + (b + d)`
/// for four.
#[inline(always)]
pub(super) fn norm_squared<const N: usize>(v: &[Pack; N]) -> Pack {
    const { assert!(N >= 1 && N <= 4, "nalgebra sums longer vectors in another order") };
    if N == 4 {
        let squares = [v[0] * v[0], v[1] * v[1], v[2] * v[2], v[N - 1] * v[N - 1]];
        (squares[0] + squares[2]) + (squares[1] + squares[3])
    } else {
        let mut sum = v[0] * v[0];
        for i in 1..N {
            sum = sum + v[i] * v[i];
        }
        sum
    }
}

/// `a·b` in nalgebra's order (a column-by-column `gemv`: the sum over the
/// inner index left to right).
#[inline(always)]
pub(super) fn product<const R: usize, const K: usize, const C: usize>(
    a: &Rows<R, K>,
    b: &Rows<K, C>,
) -> Rows<R, C> {
    let mut c = [[Pack::zero(); C]; R];
    for i in 0..R {
        for j in 0..C {
            let mut sum = a[i][0] * b[0][j];
            for k in 1..K {
                sum = sum + a[i][k] * b[k][j];
            }
            c[i][j] = sum;
        }
    }
    c
}

/// `a·bᵀ` in nalgebra's order.
#[inline(always)]
pub(super) fn product_transposed<const R: usize, const K: usize, const C: usize>(
    a: &Rows<R, K>,
    b: &Rows<C, K>,
) -> Rows<R, C> {
    let mut c = [[Pack::zero(); C]; R];
    for i in 0..R {
        for j in 0..C {
            let mut sum = a[i][0] * b[j][0];
            for k in 1..K {
                sum = sum + a[i][k] * b[j][k];
            }
            c[i][j] = sum;
        }
    }
    c
}

/// `a·v` in nalgebra's order.
#[inline(always)]
pub(super) fn apply<const R: usize, const C: usize>(a: &Rows<R, C>, v: &[Pack; C]) -> [Pack; R] {
    let mut out = [Pack::zero(); R];
    for i in 0..R {
        let mut sum = a[i][0] * v[0];
        for k in 1..C {
            sum = sum + a[i][k] * v[k];
        }
        out[i] = sum;
    }
    out
}

/// `a + b`.
#[inline(always)]
pub(super) fn add<const N: usize>(a: &[Pack; N], b: &[Pack; N]) -> [Pack; N] {
    let mut out = *a;
    for i in 0..N {
        out[i] = a[i] + b[i];
    }
    out
}

/// `a − b`.
#[inline(always)]
pub(super) fn subtract<const N: usize>(a: &[Pack; N], b: &[Pack; N]) -> [Pack; N] {
    let mut out = *a;
    for i in 0..N {
        out[i] = a[i] - b[i];
    }
    out
}

/// `if mask { yes } else { no }` per lane, for a vector.
#[inline(always)]
pub(super) fn select_vector<const N: usize>(mask: Mask, yes: &[Pack; N], no: &[Pack; N]) -> [Pack; N] {
    let mut out = *no;
    for i in 0..N {
        out[i] = Pack::select(mask, yes[i], no[i]);
    }
    out
}

/// `if mask { yes } else { no }` per lane, for a matrix.
#[inline(always)]
pub(super) fn select_matrix<const R: usize, const C: usize>(
    mask: Mask,
    yes: &Rows<R, C>,
    no: &Rows<R, C>,
) -> Rows<R, C> {
    let mut out = *no;
    for i in 0..R {
        out[i] = select_vector(mask, &yes[i], &no[i]);
    }
    out
}

/// `if mask { yes } else { no }` per lane, for a symmetric matrix.
#[inline(always)]
pub(super) fn select_symmetric(mask: Mask, yes: &Symmetric, no: &Symmetric) -> Symmetric {
    by_pair!(i, k => Pack::select(mask, yes[sym_index(i, k)], no[sym_index(i, k)]))
}

/// The packed upper triangle of a symmetric 3×3 matrix stored whole.
#[inline(always)]
pub(super) fn upper(m: &Matrix) -> Symmetric {
    by_pair!(i, k => m[i][k])
}
