//! The lanes' counterpart of the cubature points of `filter.rs`, SPEC §4 (P10–P11):
//! the 2n points around a mean of n = 3 or 4 states, their images, means and
//! cross-covariances.

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::lane::{by_pair, by_upper, subtract, Rows, Square, Symmetric};
use super::pack::Pack;

/// The 2n cubature points of n states, SPEC §4 (P10–P11), or their images
/// in `D` dimensions: `plus[j]` and `minus[j]` are the points
/// `x ± √n·S·e_j`.
#[derive(Clone, Copy)]
pub(super) struct Points<const D: usize, const N: usize> {
    pub(super) plus: [[Pack; D]; N],
    pub(super) minus: [[Pack; D]; N],
}

impl<const N: usize> Points<N, N> {
    /// `filter::CubaturePoints::new`.
    #[inline(always)]
    pub(super) fn new(mean: &[Pack; N], factor: &Square<N>) -> Self {
        let root = Pack::splat((N as f64).sqrt());
        let mut plus = [*mean; N];
        let mut minus = [*mean; N];
        for j in 0..N {
            // The factor is lower triangular: rows above j keep the mean.
            for i in j..N {
                let spread = factor[i][j] * root;
                plus[j][i] = spread + mean[i];
                minus[j][i] = -spread + mean[i];
            }
        }
        Self { plus, minus }
    }

    /// `self.cross(self)`, which is exactly symmetric.
    #[inline(always)]
    pub(super) fn spread(&self) -> Square<N> {
        by_upper!(N, i, k => self.cross_entry(self, i, k))
    }
}

impl<const N: usize> Points<3, N> {
    /// `self.cross(self)` of measurement images, packed.
    #[inline(always)]
    pub(super) fn measurement_spread(&self) -> Symmetric {
        by_pair!(i, k => self.cross_entry(self, i, k))
    }
}

impl<const D: usize, const N: usize> Points<D, N> {
    /// `PointImages::mean`, SPEC §4.1 (P13, P17).
    #[inline(always)]
    pub(super) fn mean(&self) -> [Pack; D] {
        let weight = Pack::splat(1.0 / (2 * N) as f64);
        let mut mean = [Pack::zero(); D];
        for i in 0..D {
            let mut sum = self.plus[0][i] + self.minus[0][i];
            for j in 1..N {
                sum = sum + self.plus[j][i] + self.minus[j][i];
            }
            mean[i] = sum * weight;
        }
        mean
    }

    /// Deviations from `centre`.
    #[inline(always)]
    pub(super) fn centred(&self, centre: &[Pack; D]) -> Self {
        let mut out = *self;
        for j in 0..N {
            out.plus[j] = subtract(&self.plus[j], centre);
            out.minus[j] = subtract(&self.minus[j], centre);
        }
        out
    }

    /// `PointImages::cross`: `(1/2n)·Σ a_i·b_iᵀ`.
    #[inline(always)]
    pub(super) fn cross<const E: usize>(&self, other: &Points<E, N>) -> Rows<D, E> {
        let mut c = [[Pack::zero(); E]; D];
        for (i, row) in c.iter_mut().enumerate() {
            for (k, entry) in row.iter_mut().enumerate() {
                *entry = self.cross_entry(other, i, k);
            }
        }
        c
    }

    /// Entry `(i, k)` of [`Points::cross`].
    #[inline(always)]
    pub(super) fn cross_entry<const E: usize>(&self, other: &Points<E, N>, i: usize, k: usize) -> Pack {
        let (a, b) = (self, other);
        let mut plus = a.plus[0][i] * b.plus[0][k];
        let mut minus = a.minus[0][i] * b.minus[0][k];
        for j in 1..N {
            plus = plus + a.plus[j][i] * b.plus[j][k];
            minus = minus + a.minus[j][i] * b.minus[j][k];
        }
        (plus + minus) * Pack::splat(1.0 / (2 * N) as f64)
    }
}
