//! The lane types of the lanes kernel (a 3-vector, a 3×3 matrix and a
//! symmetric 3×3 matrix of [`Pack`]s) and their element-wise algebra:
//! sums, products, selections, each in nalgebra's order of operations so
//! that a lane computes what the scalar code computes for its vehicle.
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

/// `points` with each point `x` mapped to `e`, expanded in place.
macro_rules! map_points {
    ($points:expr, $x:ident => $e:expr) => {{
        let points = &$points;
        Points {
            plus: by_index!(j => {
                let $x = &points.plus[j];
                $e
            }),
            minus: by_index!(j => {
                let $x = &points.minus[j];
                $e
            }),
        }
    }};
}

pub(super) use {by_index, by_pair, map_points};

/// A 3-vector of lanes.
pub(crate) type Vector = [Pack; 3];
/// A 3×3 matrix of lanes, `[row][column]`.
pub(crate) type Matrix = [[Pack; 3]; 3];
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

/// nalgebra's `norm_squared` of a 3-vector.
#[inline(always)]
pub(super) fn norm_squared(v: &Vector) -> Pack {
    v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
}

/// `a·b` in nalgebra's order.
#[inline(always)]
pub(super) fn product(a: &Matrix, b: &Matrix) -> Matrix {
    let mut c = [[Pack::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

/// `a·bᵀ` in nalgebra's order.
#[inline(always)]
pub(super) fn product_transposed(a: &Matrix, b: &Matrix) -> Matrix {
    let mut c = [[Pack::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[j][0] + a[i][1] * b[j][1] + a[i][2] * b[j][2];
        }
    }
    c
}

/// `a·v` in nalgebra's order.
#[inline(always)]
pub(super) fn apply(a: &Matrix, v: &Vector) -> Vector {
    by_index!(i => a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

/// `a + b`.
#[inline(always)]
pub(super) fn add(a: &Vector, b: &Vector) -> Vector {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
#[inline(always)]
pub(super) fn subtract(a: &Vector, b: &Vector) -> Vector {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `if mask { yes } else { no }` per lane, for a vector.
#[inline(always)]
pub(super) fn select_vector(mask: Mask, yes: &Vector, no: &Vector) -> Vector {
    by_index!(i => Pack::select(mask, yes[i], no[i]))
}

/// `if mask { yes } else { no }` per lane, for a matrix.
#[inline(always)]
pub(super) fn select_matrix(mask: Mask, yes: &Matrix, no: &Matrix) -> Matrix {
    by_index!(i => select_vector(mask, &yes[i], &no[i]))
}

/// `if mask { yes } else { no }` per lane, for a symmetric matrix.
#[inline(always)]
pub(super) fn select_symmetric(mask: Mask, yes: &Symmetric, no: &Symmetric) -> Symmetric {
    by_pair!(i, k => Pack::select(mask, yes[sym_index(i, k)], no[sym_index(i, k)]))
}
