//! The lanes' counterpart of the cubature points of `filter.rs`, SPEC §4 (P10–P11):
//! the 2n points around a mean, their images, means and cross-covariances.

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::lane::{by_index, by_pair, map_points, subtract, Matrix, Symmetric, Vector};
use super::pack::Pack;

/// `1/(2n)`, the cubature weight, as the scalar code computes it.
pub(super) const SIXTH: f64 = 1.0 / 6.0;

/// The 2n cubature points, SPEC §4 (P10–P11), or their images: `plus[j]` and
/// `minus[j]` are the points `x ± √n·S·e_j`.
#[derive(Clone, Copy)]
pub(super) struct Points {
    pub(super) plus: [Vector; 3],
    pub(super) minus: [Vector; 3],
}

impl Points {
    /// `filter::CubaturePoints::new`.
    #[inline(always)]
    pub(super) fn new(mean: &Vector, factor: &Matrix) -> Self {
        let root = Pack::splat(3.0_f64.sqrt());
        let mut plus = [*mean; 3];
        let mut minus = [*mean; 3];
        for j in 0..3 {
            // The factor is lower triangular: rows above j keep the mean.
            for i in j..3 {
                let spread = factor[i][j] * root;
                plus[j][i] = spread + mean[i];
                minus[j][i] = -spread + mean[i];
            }
        }
        Self { plus, minus }
    }

    /// `PointImages::mean`, SPEC §4.1 (P13, P17).
    #[inline(always)]
    pub(super) fn mean(&self) -> Vector {
        let (p, m) = (&self.plus, &self.minus);
        by_index!(i => (p[0][i] + m[0][i] + p[1][i] + m[1][i] + p[2][i] + m[2][i]) * Pack::splat(SIXTH))
    }

    /// Deviations from `centre`.
    #[inline(always)]
    pub(super) fn centred(&self, centre: &Vector) -> Self {
        map_points!(self, x => subtract(x, centre))
    }

    /// `PointImages::cross`: `(1/2n)·Σ a_i·b_iᵀ`.
    #[inline(always)]
    pub(super) fn cross(&self, other: &Self) -> Matrix {
        let mut c = [[Pack::zero(); 3]; 3];
        for (i, row) in c.iter_mut().enumerate() {
            for (k, entry) in row.iter_mut().enumerate() {
                *entry = self.cross_entry(other, i, k);
            }
        }
        c
    }

    /// `self.cross(self)`, which is exactly symmetric.
    #[inline(always)]
    pub(super) fn spread(&self) -> Symmetric {
        by_pair!(i, k => self.cross_entry(self, i, k))
    }

    /// Entry `(i, k)` of [`Points::cross`].
    #[inline(always)]
    pub(super) fn cross_entry(&self, other: &Self, i: usize, k: usize) -> Pack {
        let (a, b) = (self, other);
        let plus = a.plus[0][i] * b.plus[0][k] + a.plus[1][i] * b.plus[1][k] + a.plus[2][i] * b.plus[2][k];
        let minus =
            a.minus[0][i] * b.minus[0][k] + a.minus[1][i] * b.minus[1][k] + a.minus[2][i] * b.minus[2][k];
        (plus + minus) * Pack::splat(SIXTH)
    }
}
