//! Noise adaptation of SPEC §4.4 (paper P34–P37): the windowed or
//! fading-memory, correntropy-weighted covariances of the innovations and of
//! the post-fit residuals, and the bounds that keep the adapted R and Q
//! positive definite. Also the window of kernel distances behind the
//! adaptive kernel width of SPEC §4.3.
//!
//! All buffers are allocated when the filter is built; a step only
//! overwrites them.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::config::{AdaptationConfig, Memory};
use crate::linalg::{cholesky, symmetrised};

/// Per-axis bounds of a diagonal: `floor ≤ diagonal ≤ ceiling`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiagonalBounds<const D: usize> {
    /// Absolute floor of each diagonal entry.
    pub floor: SVector<f64, D>,
    /// Absolute ceiling of each diagonal entry.
    pub ceiling: SVector<f64, D>,
}

impl<const D: usize> DiagonalBounds<D> {
    /// Symmetrises `m` and brings its diagonal within the bounds: a diagonal
    /// above its ceiling is scaled down with its row and column (a congruence,
    /// which keeps definiteness), one below its floor is raised. Returns
    /// `None` when the result is not finite; when the off-diagonal part
    /// makes it indefinite, the diagonal alone is kept.
    pub fn apply(&self, m: &SMatrix<f64, D, D>) -> Option<SMatrix<f64, D, D>> {
        let mut m = symmetrised(m);
        if !m.iter().all(|v| v.is_finite()) {
            return None;
        }
        for i in 0..D {
            let diagonal = m[(i, i)];
            if diagonal > self.ceiling[i] {
                let scale = (self.ceiling[i] / diagonal).sqrt();
                for j in 0..D {
                    m[(i, j)] *= scale;
                    m[(j, i)] *= scale;
                }
            }
        }
        for i in 0..D {
            // Also replaces a NaN diagonal (already excluded above).
            if m[(i, i)].is_nan() || m[(i, i)] < self.floor[i] {
                m[(i, i)] = self.floor[i];
            }
        }
        if cholesky(&m).is_some() {
            Some(m)
        } else {
            Some(SMatrix::from_diagonal(&m.diagonal()))
        }
    }
}

/// The residual statistics of SPEC §4.4 for one vehicle: the last `window`
/// innovations `v_j`, post-fit residuals `ε_j` and weights `ω_j`, or their
/// fading-memory averages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseAdaptation<const N: usize, const M: usize> {
    /// The configuration (window, memory, switches).
    pub config: AdaptationConfig,
    /// Bounds of the adapted R.
    pub r_bounds: DiagonalBounds<M>,
    /// Bounds of the adapted Q rate.
    pub q_bounds: DiagonalBounds<N>,
    pub(crate) innovations: Vec<SVector<f64, M>>,
    pub(crate) residuals: Vec<SVector<f64, M>>,
    pub(crate) weights: Vec<f64>,
    pub(crate) next: usize,
    pub(crate) seen: u64,
    fading_innovation: SMatrix<f64, M, M>,
    fading_residual: SMatrix<f64, M, M>,
    fading_weight: f64,
    paused: bool,
}

impl<const N: usize, const M: usize> NoiseAdaptation<N, M> {
    /// Empty statistics with buffers for the configured window.
    pub fn new(config: AdaptationConfig, r_bounds: DiagonalBounds<M>, q_bounds: DiagonalBounds<N>) -> Self {
        let capacity = match config.memory {
            Memory::Window => config.window as usize,
            Memory::SageHusa { .. } => 0,
        };
        Self {
            config,
            r_bounds,
            q_bounds,
            innovations: vec![SVector::zeros(); capacity],
            residuals: vec![SVector::zeros(); capacity],
            weights: vec![0.0; capacity],
            next: 0,
            seen: 0,
            fading_innovation: SMatrix::zeros(),
            fading_residual: SMatrix::zeros(),
            fading_weight: 0.0,
            paused: false,
        }
    }

    /// Forgets every sample seen.
    pub fn clear(&mut self) {
        self.next = 0;
        self.seen = 0;
        self.fading_innovation = SMatrix::zeros();
        self.fading_residual = SMatrix::zeros();
        self.fading_weight = 0.0;
    }

    /// Whether adaptation is paused (low-speed mode).
    pub fn paused(&self) -> bool {
        self.paused
    }

    /// Pauses or resumes adaptation.
    pub fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    /// Records one sample's innovation `v_k`, residual `ε_k` and kernel
    /// weight (ignored in the unweighted form).
    pub fn observe(&mut self, innovation: SVector<f64, M>, residual: SVector<f64, M>, weight: f64) {
        let weight = if self.config.weighted { weight } else { 1.0 };
        self.seen += 1;
        match self.config.memory {
            Memory::Window => {
                self.innovations[self.next] = innovation;
                self.residuals[self.next] = residual;
                self.weights[self.next] = weight;
                self.next = (self.next + 1) % self.weights.len();
            }
            Memory::SageHusa { fading } => {
                self.fading_weight = fading * self.fading_weight + weight;
                if self.fading_weight > 0.0 {
                    let share = weight / self.fading_weight;
                    self.fading_innovation +=
                        (innovation * innovation.transpose() - self.fading_innovation) * share;
                    self.fading_residual += (residual * residual.transpose() - self.fading_residual) * share;
                }
            }
        }
    }

    /// `(E^v, E^ε)` once the window is full and some weight is non-zero.
    pub fn estimates(&self) -> Option<(SMatrix<f64, M, M>, SMatrix<f64, M, M>)> {
        if self.seen < u64::from(self.config.window) {
            return None;
        }
        match self.config.memory {
            Memory::Window => {
                let mut innovation = SMatrix::<f64, M, M>::zeros();
                let mut residual = SMatrix::<f64, M, M>::zeros();
                let mut total = 0.0;
                for ((v, e), w) in self.innovations.iter().zip(&self.residuals).zip(&self.weights) {
                    if *w > 0.0 {
                        innovation += v * v.transpose() * *w;
                        residual += e * e.transpose() * *w;
                        total += *w;
                    }
                }
                (total > 0.0).then(|| (innovation / total, residual / total))
            }
            Memory::SageHusa { .. } => {
                (self.fading_weight > 0.0).then_some((self.fading_innovation, self.fading_residual))
            }
        }
    }
}

/// The last kernel distances `d_r²` (first iteration) of one vehicle, for the
/// adaptive kernel width `σ_k = max(σ_min, c·√median(d_r²))` (SPEC §4.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KernelHistory {
    pub(crate) distances: Vec<f64>,
    pub(crate) next: usize,
    pub(crate) filled: usize,
    /// Scratch space for the median; rebuilt after a restore.
    #[serde(skip)]
    scratch: Vec<f64>,
}

impl KernelHistory {
    /// An empty history of `window` distances.
    pub fn new(window: usize) -> Self {
        Self {
            distances: vec![0.0; window.max(1)],
            next: 0,
            filled: 0,
            scratch: vec![0.0; window.max(1)],
        }
    }

    /// Records one distance.
    pub fn push(&mut self, distance_squared: f64) {
        if !distance_squared.is_finite() {
            return;
        }
        self.distances[self.next] = distance_squared;
        self.next = (self.next + 1) % self.distances.len();
        self.filled = (self.filled + 1).min(self.distances.len());
    }

    /// Forgets every distance.
    pub fn clear(&mut self) {
        self.next = 0;
        self.filled = 0;
    }

    /// The median of the recorded distances (the upper middle one for an
    /// even count), or `None` when there are none.
    pub fn median(&mut self) -> Option<f64> {
        if self.filled == 0 {
            return None;
        }
        if self.scratch.len() < self.filled {
            self.scratch.resize(self.distances.len(), 0.0);
        }
        let values = &mut self.scratch[..self.filled];
        values.copy_from_slice(&self.distances[..self.filled]);
        let middle = self.filled / 2;
        let (_, median, _) = values.select_nth_unstable_by(middle, f64::total_cmp);
        Some(*median)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    fn bounds() -> DiagonalBounds<3> {
        DiagonalBounds {
            floor: Vector3::repeat(0.1),
            ceiling: Vector3::repeat(10.0),
        }
    }

    #[test]
    fn bounds_clamp_the_diagonal_and_keep_definiteness() {
        let m = Matrix3::new(100.0, 5.0, 0.0, 5.0, 1.0, 0.0, 0.0, 0.0, 0.0);
        let b = bounds().apply(&m).unwrap();
        assert!((b[(0, 0)] - 10.0).abs() < 1e-12);
        assert_eq!(b[(2, 2)], 0.1);
        assert!(cholesky(&b).is_some());
        assert!(bounds().apply(&Matrix3::from_element(f64::NAN)).is_none());
    }

    fn config(window: u32, weighted: bool, memory: Memory) -> AdaptationConfig {
        AdaptationConfig {
            window,
            weighted,
            memory,
            ..AdaptationConfig::default()
        }
    }

    #[test]
    fn window_estimates_are_weighted_means_of_the_last_samples() {
        let mut a = NoiseAdaptation::<3, 3>::new(config(2, true, Memory::Window), bounds(), bounds());
        a.observe(Vector3::new(1.0, 0.0, 0.0), Vector3::zeros(), 1.0);
        assert!(a.estimates().is_none(), "window not yet full");
        a.observe(Vector3::new(3.0, 0.0, 0.0), Vector3::zeros(), 1.0);
        assert_eq!(a.estimates().unwrap().0[(0, 0)], 5.0);
        // The outlier's zero weight keeps it out; the oldest sample leaves.
        a.observe(Vector3::new(1000.0, 0.0, 0.0), Vector3::zeros(), 0.0);
        assert_eq!(a.estimates().unwrap().0[(0, 0)], 9.0);
        let mut unweighted =
            NoiseAdaptation::<3, 3>::new(config(2, false, Memory::Window), bounds(), bounds());
        unweighted.observe(Vector3::new(1.0, 0.0, 0.0), Vector3::zeros(), 0.0);
        unweighted.observe(Vector3::new(3.0, 0.0, 0.0), Vector3::zeros(), 0.0);
        assert_eq!(unweighted.estimates().unwrap().0[(0, 0)], 5.0);
    }

    #[test]
    fn sage_husa_is_an_exponentially_weighted_mean() {
        let mut a = NoiseAdaptation::<3, 3>::new(
            config(2, true, Memory::SageHusa { fading: 0.5 }),
            bounds(),
            bounds(),
        );
        a.observe(Vector3::new(2.0, 0.0, 0.0), Vector3::zeros(), 1.0);
        a.observe(Vector3::new(4.0, 0.0, 0.0), Vector3::zeros(), 1.0);
        // weights 0.5 and 1: (0.5·4 + 16)/1.5 = 12
        assert!((a.estimates().unwrap().0[(0, 0)] - 12.0).abs() < 1e-12);
    }

    #[test]
    fn kernel_history_median() {
        let mut h = KernelHistory::new(3);
        assert_eq!(h.median(), None);
        for d in [5.0, 1.0, 100.0, 3.0] {
            h.push(d);
        }
        // The window keeps 1, 100, 3.
        assert_eq!(h.median(), Some(3.0));
    }
}
