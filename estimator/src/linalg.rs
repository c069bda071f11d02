//! Small fixed-size linear algebra for the filters: Cholesky with recovery,
//! triangular solves, and the `tria` operation of the square-root filters.
//!
//! Everything here works on nalgebra's stack-allocated `SMatrix` types with
//! const-generic dimensions, so a filter step never touches the heap, and
//! dimension mismatches are compile errors.

use nalgebra::{SMatrix, SVector};

/// How many times [`robust_cholesky`] retries with a larger diagonal jitter
/// before it gives up (SPEC §4.6).
pub const JITTER_TRIES: usize = 4;

/// The first jitter, relative to the mean of the diagonal; each retry
/// multiplies it by 100 (1e-10, 1e-8, 1e-6, 1e-4).
pub const JITTER_START: f64 = 1e-10;

/// Lower Cholesky factor `L` with `L·Lᵀ = A`, or `None` when `A` is not
/// numerically positive definite (a non-positive or non-finite pivot).
/// Only the lower triangle of `A` is read.
#[inline(always)]
pub fn cholesky<const N: usize>(a: &SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>> {
    let mut l = SMatrix::<f64, N, N>::zeros();
    for j in 0..N {
        let mut pivot = a[(j, j)];
        for k in 0..j {
            pivot -= l[(j, k)] * l[(j, k)];
        }
        if pivot.is_nan() || pivot <= 0.0 || pivot.is_infinite() {
            return None;
        }
        let diagonal = pivot.sqrt();
        let inverse = 1.0 / diagonal;
        l[(j, j)] = diagonal;
        for i in (j + 1)..N {
            let mut sum = a[(i, j)];
            for k in 0..j {
                sum -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = sum * inverse;
        }
    }
    Some(l)
}

/// The outcome of [`robust_cholesky`]: the factor, and whether it needed a
/// diagonal jitter to exist.
#[derive(Clone, Copy, Debug)]
pub struct Factor<const N: usize> {
    /// Lower Cholesky factor.
    pub lower: SMatrix<f64, N, N>,
    /// True when symmetrisation and jitter were needed (flag JITTER).
    pub jittered: bool,
}

/// Cholesky with the recovery of SPEC §4.6: on failure, symmetrise and add a
/// growing diagonal jitter relative to the mean diagonal, for
/// [`JITTER_TRIES`] tries. `None` means the matrix is beyond repair (the
/// caller resets the covariance to P₀).
#[inline(always)]
pub fn robust_cholesky<const N: usize>(a: &SMatrix<f64, N, N>) -> Option<Factor<N>> {
    if let Some(lower) = cholesky(a) {
        return Some(Factor {
            lower,
            jittered: false,
        });
    }
    let mut repaired = symmetrised(a);
    let scale = repaired.trace() / N as f64;
    if !scale.is_finite() || scale <= 0.0 {
        return None;
    }
    let mut jitter = JITTER_START * scale;
    for _ in 0..JITTER_TRIES {
        for i in 0..N {
            repaired[(i, i)] += jitter;
        }
        if let Some(lower) = cholesky(&repaired) {
            return Some(Factor {
                lower,
                jittered: true,
            });
        }
        jitter *= 100.0;
    }
    None
}

/// `(A + Aᵀ)/2`.
#[inline(always)]
pub fn symmetrised<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (a + a.transpose()) * 0.5
}

/// Solves `L·y = b` for lower-triangular `L` by forward substitution.
#[inline(always)]
pub fn solve_lower<const N: usize, const C: usize>(
    lower: &SMatrix<f64, N, N>,
    rhs: &SMatrix<f64, N, C>,
) -> SMatrix<f64, N, C> {
    let inverse_diagonal = SVector::<f64, N>::from_fn(|i, _| 1.0 / lower[(i, i)]);
    let mut y = *rhs;
    for c in 0..C {
        for i in 0..N {
            let mut sum = y[(i, c)];
            for k in 0..i {
                sum -= lower[(i, k)] * y[(k, c)];
            }
            y[(i, c)] = sum * inverse_diagonal[i];
        }
    }
    y
}

/// Solves `Lᵀ·y = b` for lower-triangular `L` by back substitution.
#[inline(always)]
pub fn solve_lower_transpose<const N: usize, const C: usize>(
    lower: &SMatrix<f64, N, N>,
    rhs: &SMatrix<f64, N, C>,
) -> SMatrix<f64, N, C> {
    let inverse_diagonal = SVector::<f64, N>::from_fn(|i, _| 1.0 / lower[(i, i)]);
    let mut y = *rhs;
    for c in 0..C {
        for i in (0..N).rev() {
            let mut sum = y[(i, c)];
            for k in (i + 1)..N {
                sum -= lower[(k, i)] * y[(k, c)];
            }
            y[(i, c)] = sum * inverse_diagonal[i];
        }
    }
    y
}

/// Solves `(L·Lᵀ)·y = b` given the Cholesky factor `L`: the "Cholesky solve"
/// that replaces every explicit inverse in the filters.
#[inline(always)]
pub fn cholesky_solve<const N: usize, const C: usize>(
    lower: &SMatrix<f64, N, N>,
    rhs: &SMatrix<f64, N, C>,
) -> SMatrix<f64, N, C> {
    solve_lower_transpose(lower, &solve_lower(lower, rhs))
}

/// `bᵀ·(L·Lᵀ)⁻¹·b`, the squared Mahalanobis norm, as `‖L⁻¹·b‖²`.
#[inline(always)]
pub fn mahalanobis_squared<const N: usize>(lower: &SMatrix<f64, N, N>, b: &SVector<f64, N>) -> f64 {
    solve_lower(lower, b).norm_squared()
}

/// Solves `X·(L·Lᵀ) = B` for `X` (a right division, as `P_xz·P_zz⁻¹`).
#[inline(always)]
pub fn right_cholesky_solve<const R: usize, const N: usize>(
    lower: &SMatrix<f64, N, N>,
    rhs: &SMatrix<f64, R, N>,
) -> SMatrix<f64, R, N> {
    cholesky_solve(lower, &rhs.transpose()).transpose()
}

/// Absorbs the columns of `block` into the lower-triangular factor `lower`:
/// afterwards `lower·lowerᵀ` equals the old `lower·lowerᵀ + block·blockᵀ`.
///
/// Each column is rotated into `lower` by Givens rotations, the same
/// orthogonal triangularisation a QR of the stacked transpose performs, so
/// this is the building block of `tria` (SPEC §4.2). The diagonal stays
/// non-negative. Starting from a zero `lower` gives `tria(block)`.
#[inline(always)]
pub fn absorb_columns<const N: usize, const C: usize>(
    lower: &mut SMatrix<f64, N, N>,
    block: &SMatrix<f64, N, C>,
) {
    for c in 0..C {
        let mut column: SVector<f64, N> = block.column(c).into_owned();
        for k in 0..N {
            let pivot = lower[(k, k)];
            let entry = column[k];
            if entry == 0.0 {
                continue;
            }
            let radius = pivot.hypot(entry);
            let cosine = pivot / radius;
            let sine = entry / radius;
            lower[(k, k)] = radius;
            for i in (k + 1)..N {
                let l = lower[(i, k)];
                let x = column[i];
                lower[(i, k)] = cosine * l + sine * x;
                column[i] = cosine * x - sine * l;
            }
        }
    }
}

/// Whether every entry is finite.
#[inline(always)]
pub fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix3x4, Vector3};

    fn spd() -> Matrix3<f64> {
        Matrix3::new(4.0, 1.2, -0.4, 1.2, 3.0, 0.5, -0.4, 0.5, 2.0)
    }

    #[test]
    fn cholesky_reconstructs_the_matrix() {
        let a = spd();
        let l = cholesky(&a).expect("SPD");
        assert!((l * l.transpose() - a).abs().max() < 1e-14);
        assert_eq!(l[(0, 1)], 0.0);
    }

    #[test]
    fn cholesky_rejects_indefinite_and_nan() {
        let mut a = spd();
        a[(2, 2)] = -1.0;
        assert!(cholesky(&a).is_none());
        a[(2, 2)] = f64::NAN;
        assert!(cholesky(&a).is_none());
    }

    #[test]
    fn robust_cholesky_repairs_a_semidefinite_matrix() {
        let v = Vector3::new(1.0, 2.0, 3.0);
        let rank_one = v * v.transpose();
        assert!(cholesky(&rank_one).is_none());
        let f = robust_cholesky(&rank_one).expect("jitter repairs PSD");
        assert!(f.jittered);
        assert!((f.lower * f.lower.transpose() - rank_one).abs().max() < 1e-3);
    }

    #[test]
    fn solves_agree_with_the_matrix() {
        let a = spd();
        let l = cholesky(&a).unwrap();
        let b = Matrix3x4::from_fn(|i, j| (i * 4 + j) as f64 - 3.5);
        let y = cholesky_solve(&l, &Matrix3x4::from(b));
        assert!((a * y - b).abs().max() < 1e-12);
        let x = right_cholesky_solve(&l, &b.transpose());
        assert!((x * a - b.transpose()).abs().max() < 1e-12);
        let v = Vector3::new(0.3, -1.0, 2.0);
        let direct = v.dot(&cholesky_solve(&l, &v));
        assert!((mahalanobis_squared(&l, &v) - direct).abs() < 1e-12);
    }

    #[test]
    fn absorbing_columns_is_tria() {
        let block = Matrix3x4::new(1.0, -2.0, 0.5, 3.0, 0.0, 1.5, 2.0, -1.0, 4.0, 0.25, -0.75, 1.0);
        let mut lower = Matrix3::zeros();
        absorb_columns(&mut lower, &block);
        let expected = block * block.transpose();
        assert!((lower * lower.transpose() - expected).abs().max() < 1e-12);
        for i in 0..3 {
            assert!(lower[(i, i)] >= 0.0);
            for j in (i + 1)..3 {
                assert_eq!(lower[(i, j)], 0.0);
            }
        }
        // tria is unique: it equals the Cholesky factor of block·blockᵀ.
        let chol = cholesky(&expected).unwrap();
        assert!((lower - chol).abs().max() < 1e-12);
    }
}
