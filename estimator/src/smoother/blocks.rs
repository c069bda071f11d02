//! Block-tridiagonal SPD systems, the normal equations of a trajectory
//! (SPEC §1 Markov chain): their sparsity pattern with faer's symbolic
//! Cholesky analysis cached per length, the numeric factorisation and solve
//! with faer's sparse Cholesky, and the diagonal blocks of the inverse (the
//! marginal covariances) by the block recursion of selected inversion.
//!
//! A trajectory of T states of dimension N gives an (N·T)×(N·T) matrix whose
//! only non-zero blocks are the diagonal ones `D_k` and the sub-diagonal
//! ones `B_k = A_{k+1,k}`. The pattern depends only on (T, N), so one
//! symbolic analysis serves every Gauss–Newton iteration and every vehicle
//! with a segment of the same length ([`Patterns`]).

use std::collections::HashMap;
use std::fmt;
use std::sync::Arc;

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Mat, Side};
use nalgebra::{SMatrix, SVector};

use crate::linalg::{cholesky, cholesky_solve, right_cholesky_solve, symmetrised};

/// A symmetric block-tridiagonal matrix with N×N blocks: `diagonal[k]` is
/// `A_{k,k}` and `lower[k]` is `A_{k+1,k}` (so `lower.len() + 1 ==
/// diagonal.len()`).
#[derive(Clone, Debug, PartialEq)]
pub struct BlockTridiagonal<const N: usize> {
    /// The diagonal blocks `A_{k,k}` (symmetric).
    pub diagonal: Vec<SMatrix<f64, N, N>>,
    /// The sub-diagonal blocks `A_{k+1,k}`.
    pub lower: Vec<SMatrix<f64, N, N>>,
}

impl<const N: usize> BlockTridiagonal<N> {
    /// A zero matrix of `blocks` diagonal blocks.
    pub fn zeros(blocks: usize) -> Self {
        Self {
            diagonal: vec![SMatrix::zeros(); blocks],
            lower: vec![SMatrix::zeros(); blocks.saturating_sub(1)],
        }
    }

    /// Number of diagonal blocks T.
    pub fn blocks(&self) -> usize {
        self.diagonal.len()
    }

    /// `A·x` for a block vector `x`.
    pub fn multiply(&self, x: &[SVector<f64, N>]) -> Vec<SVector<f64, N>> {
        let mut y: Vec<SVector<f64, N>> = self.diagonal.iter().zip(x).map(|(d, v)| d * v).collect();
        for (k, b) in self.lower.iter().enumerate() {
            y[k + 1] += b * x[k];
            y[k] += b.transpose() * x[k + 1];
        }
        y
    }

    /// The values of the lower triangle in the column order of
    /// [`Pattern`]'s compressed-column structure, written into `values`.
    fn write_lower_values(&self, values: &mut Vec<f64>) {
        values.clear();
        let t = self.blocks();
        for k in 0..t {
            for c in 0..N {
                for r in c..N {
                    values.push(self.diagonal[k][(r, c)]);
                }
                if k + 1 < t {
                    for r in 0..N {
                        values.push(self.lower[k][(r, c)]);
                    }
                }
            }
        }
    }
}

/// Why a block-tridiagonal system could not be solved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SystemError {
    /// faer's symbolic analysis failed (out of memory or index overflow).
    Analysis(String),
    /// The matrix is not numerically positive definite.
    NotPositiveDefinite,
}

impl fmt::Display for SystemError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SystemError::Analysis(e) => write!(f, "sparse Cholesky analysis failed: {e}"),
            SystemError::NotPositiveDefinite => {
                f.write_str("the Gauss–Newton normal equations are not positive definite")
            }
        }
    }
}

impl std::error::Error for SystemError {}

/// The compressed-column lower-triangle structure of a block-tridiagonal
/// matrix of T blocks of size N, and faer's symbolic Cholesky analysis of
/// it (fill-reducing ordering and elimination tree).
#[derive(Debug)]
pub struct Pattern {
    structure: SymbolicSparseColMat<usize>,
    analysis: SymbolicLlt<usize>,
}

impl Pattern {
    /// Builds the structure for `blocks` blocks of size `n` and runs faer's
    /// symbolic analysis on it: the expensive part done once per pattern.
    pub fn analyse(blocks: usize, n: usize) -> Result<Self, SystemError> {
        let size = blocks * n;
        let mut col_ptr = Vec::with_capacity(size + 1);
        let mut row_idx = Vec::with_capacity(blocks * n * (n + 1) / 2 + blocks.saturating_sub(1) * n * n);
        col_ptr.push(0);
        for k in 0..blocks {
            for c in 0..n {
                row_idx.extend(n * k + c..n * k + n);
                if k + 1 < blocks {
                    row_idx.extend(n * (k + 1)..n * (k + 2));
                }
                col_ptr.push(row_idx.len());
            }
        }
        let structure = SymbolicSparseColMat::new_checked(size, size, col_ptr, None, row_idx);
        let analysis = SymbolicLlt::try_new(structure.as_ref(), Side::Lower)
            .map_err(|e| SystemError::Analysis(format!("{e:?}")))?;
        Ok(Self { structure, analysis })
    }

    /// Factorises `matrix` (which must have this pattern's shape) with the
    /// cached symbolic analysis and solves `matrix·x = rhs`, overwriting
    /// `rhs` with `x`. `values` is scratch space reused between calls.
    pub fn solve<const N: usize>(
        &self,
        matrix: &BlockTridiagonal<N>,
        rhs: &mut [SVector<f64, N>],
        values: &mut Vec<f64>,
    ) -> Result<(), SystemError> {
        matrix.write_lower_values(values);
        let view = SparseColMatRef::new(self.structure.as_ref(), values);
        let factor = Llt::try_new_with_symbolic(self.analysis.clone(), view, Side::Lower)
            .map_err(|_| SystemError::NotPositiveDefinite)?;
        let size = rhs.len() * N;
        let mut column = Mat::<f64>::from_fn(size, 1, |i, _| rhs[i / N][i % N]);
        factor.solve_in_place(&mut column);
        for (i, value) in column.col_as_slice(0).iter().enumerate() {
            if !value.is_finite() {
                return Err(SystemError::NotPositiveDefinite);
            }
            rhs[i / N][i % N] = *value;
        }
        Ok(())
    }
}

/// faer symbolic analyses by (blocks, block size), shared by every
/// Gauss–Newton iteration and every vehicle whose segment has that length.
/// Cloning is cheap (the analyses are reference-counted), so one warmed
/// cache can be cloned into every rayon task.
#[derive(Clone, Debug, Default)]
pub struct Patterns {
    analysed: HashMap<(usize, usize), Arc<Pattern>>,
}

impl Patterns {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// The pattern for `blocks` blocks of size `n`, analysed on first use.
    pub fn get(&mut self, blocks: usize, n: usize) -> Result<Arc<Pattern>, SystemError> {
        if let Some(p) = self.analysed.get(&(blocks, n)) {
            return Ok(Arc::clone(p));
        }
        let pattern = Arc::new(Pattern::analyse(blocks, n)?);
        self.analysed.insert((blocks, n), Arc::clone(&pattern));
        Ok(pattern)
    }

    /// Number of distinct patterns analysed so far.
    pub fn len(&self) -> usize {
        self.analysed.len()
    }

    /// Whether no pattern has been analysed yet.
    pub fn is_empty(&self) -> bool {
        self.analysed.is_empty()
    }

    /// Blocks of all cached patterns together. A pattern's structure and
    /// analysis are linear in its blocks, so this measures the cache's
    /// memory: a long-lived smoother over logs of many different segment
    /// lengths can bound it by starting a fresh cache past a limit.
    pub fn blocks(&self) -> usize {
        self.analysed.keys().map(|(blocks, _)| blocks).sum()
    }
}

/// The diagonal blocks of `A⁻¹` for an SPD block-tridiagonal `A`, by the
/// block recursion of selected inversion (Takahashi's equations for a
/// block-bidiagonal factor):
///
/// forward, the Schur complements `S_0 = D_0`, `S_{k+1} = D_{k+1} −
/// B_k·S_k⁻¹·B_kᵀ` (each by a 3×3 Cholesky solve); backward,
/// `Σ_{T−1} = S_{T−1}⁻¹` and `Σ_k = S_k⁻¹ + G_k·Σ_{k+1}·G_kᵀ` with
/// `G_k = S_k⁻¹·B_kᵀ`. On the normal equations of a linear-Gaussian
/// trajectory these are the RTS smoothed covariances. O(T) work with N×N
/// blocks; no dense inverse of A is formed.
pub fn marginal_covariances<const N: usize>(
    matrix: &BlockTridiagonal<N>,
) -> Result<Vec<SMatrix<f64, N, N>>, SystemError> {
    let t = matrix.blocks();
    let identity = SMatrix::<f64, N, N>::identity();
    let mut factors = Vec::with_capacity(t);
    let mut schur = matrix.diagonal.first().copied().unwrap_or_else(SMatrix::zeros);
    for k in 0..t {
        let factor = cholesky(&symmetrised(&schur)).ok_or(SystemError::NotPositiveDefinite)?;
        factors.push(factor);
        if k + 1 < t {
            let b = matrix.lower[k];
            // B_k·S_k⁻¹·B_kᵀ as B_k·(S_k⁻¹·B_kᵀ).
            schur = matrix.diagonal[k + 1] - b * cholesky_solve(&factor, &b.transpose());
        }
    }
    let mut marginals = vec![SMatrix::<f64, N, N>::zeros(); t];
    for k in (0..t).rev() {
        let own = cholesky_solve(&factors[k], &identity);
        marginals[k] = if k + 1 < t {
            let gain = right_cholesky_solve(&factors[k], &matrix.lower[k]).transpose();
            symmetrised(&(own + gain * marginals[k + 1] * gain.transpose()))
        } else {
            symmetrised(&own)
        };
    }
    Ok(marginals)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, Matrix3, Vector3};

    /// A random-ish SPD block-tridiagonal matrix: diagonally dominant.
    fn example(blocks: usize) -> BlockTridiagonal<3> {
        let mut m = BlockTridiagonal::<3>::zeros(blocks);
        for k in 0..blocks {
            let s = (k as f64 * 0.37).sin();
            m.diagonal[k] = Matrix3::new(6.0 + s, 0.5, -0.2, 0.5, 5.0, 0.3 * s, -0.2, 0.3 * s, 7.0);
            if k + 1 < blocks {
                m.lower[k] = Matrix3::new(-1.0, 0.2 * s, 0.1, 0.3, -0.8, 0.0, 0.05, 0.4, -1.2);
            }
        }
        m
    }

    fn dense(m: &BlockTridiagonal<3>) -> DMatrix<f64> {
        let n = 3 * m.blocks();
        let mut a = DMatrix::zeros(n, n);
        for k in 0..m.blocks() {
            a.view_mut((3 * k, 3 * k), (3, 3)).copy_from(&m.diagonal[k]);
            if k + 1 < m.blocks() {
                a.view_mut((3 * k + 3, 3 * k), (3, 3)).copy_from(&m.lower[k]);
                a.view_mut((3 * k, 3 * k + 3), (3, 3))
                    .copy_from(&m.lower[k].transpose());
            }
        }
        a
    }

    #[test]
    fn sparse_cholesky_solves_the_block_system() {
        let m = example(40);
        let rhs: Vec<Vector3<f64>> = (0..40)
            .map(|k| Vector3::new(k as f64, 1.0, -0.5 * k as f64))
            .collect();
        let pattern = Pattern::analyse(40, 3).unwrap();
        let mut x = rhs.clone();
        pattern.solve(&m, &mut x, &mut Vec::new()).unwrap();
        let back = m.multiply(&x);
        for (a, b) in back.iter().zip(&rhs) {
            assert!((a - b).norm() < 1e-10, "{a} vs {b}");
        }
        // The same analysis serves a second matrix of the same pattern.
        let mut other = m.clone();
        other.diagonal[3] *= 2.0;
        let mut y = rhs.clone();
        pattern.solve(&other, &mut y, &mut Vec::new()).unwrap();
        for (a, b) in other.multiply(&y).iter().zip(&rhs) {
            assert!((a - b).norm() < 1e-10);
        }
    }

    #[test]
    fn an_indefinite_system_is_an_error_not_a_nan() {
        let mut m = example(5);
        m.diagonal[2] = -m.diagonal[2];
        let pattern = Pattern::analyse(5, 3).unwrap();
        let mut x = vec![Vector3::repeat(1.0); 5];
        assert_eq!(
            pattern.solve(&m, &mut x, &mut Vec::new()),
            Err(SystemError::NotPositiveDefinite)
        );
        assert_eq!(marginal_covariances(&m), Err(SystemError::NotPositiveDefinite));
    }

    #[test]
    fn block_recursion_gives_the_diagonal_blocks_of_the_inverse() {
        let m = example(25);
        let inverse = dense(&m).try_inverse().unwrap();
        let marginals = marginal_covariances(&m).unwrap();
        for (k, block) in marginals.iter().enumerate() {
            let expected = inverse.view((3 * k, 3 * k), (3, 3));
            assert!((block - expected).abs().max() < 1e-12, "block {k}");
        }
    }

    #[test]
    fn patterns_are_analysed_once_per_length() {
        let mut cache = Patterns::new();
        let a = cache.get(100, 3).unwrap();
        let b = cache.get(100, 3).unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        cache.get(50, 3).unwrap();
        assert_eq!(cache.len(), 2);
        assert_eq!(cache.blocks(), 150);
    }
}
