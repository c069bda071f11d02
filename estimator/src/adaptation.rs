//! Noise adaptation of SPEC §4.4 (paper P34–P37): the windowed or
//! fading-memory, correntropy-weighted covariances of the innovations and of
//! the post-fit residuals, and the bounds that keep the adapted R and Q
//! positive definite. Also the window of kernel distances behind the
//! adaptive kernel width of SPEC §4.3.
//!
//! All buffers are allocated when the filter is built; a step only
//! overwrites them. A window keeps only what its adaptation reads (one
//! vehicle's memory in the service, issue 11): the innovations when Q is
//! adapted, the residuals when R is, the weights in the weighted form.

use std::cell::RefCell;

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
///
/// A window keeps only what [`NoiseAdaptation::estimates`]' caller reads:
/// the innovations only when Q is adapted (`adapt_q`, SPEC §4.4 P36), the
/// residuals only when R is (`adapt_r`, P37), the weights only in the
/// weighted form of an adapting window (each is 1 otherwise); a part not
/// kept is empty and its estimate zero. The sums over the kept parts are the same operations in
/// the same order as over a full window, so the adapted R and Q are bit for
/// bit those of a window that keeps everything. A record of one that kept
/// everything (checkpoints written before) is read and trimmed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "WindowRecord<N, M>")]
pub struct NoiseAdaptation<const N: usize, const M: usize> {
    /// The configuration (window, memory, switches).
    pub config: AdaptationConfig,
    /// Bounds of the adapted R.
    pub r_bounds: DiagonalBounds<M>,
    /// Bounds of the adapted Q rate.
    pub q_bounds: DiagonalBounds<N>,
    /// The window's innovations by slot; empty unless `adapt_q`.
    pub(crate) innovations: Vec<SVector<f64, M>>,
    /// The window's post-fit residuals by slot; empty unless `adapt_r`.
    pub(crate) residuals: Vec<SVector<f64, M>>,
    /// The window's weights by slot; empty unless `weighted`.
    pub(crate) weights: Vec<f64>,
    pub(crate) next: usize,
    pub(crate) seen: u64,
    fading_innovation: SMatrix<f64, M, M>,
    fading_residual: SMatrix<f64, M, M>,
    fading_weight: f64,
    paused: bool,
}

/// The serialised form of a [`NoiseAdaptation`], field for field; decoded
/// records are trimmed to what the configuration needs.
#[derive(Deserialize)]
struct WindowRecord<const N: usize, const M: usize> {
    config: AdaptationConfig,
    r_bounds: DiagonalBounds<M>,
    q_bounds: DiagonalBounds<N>,
    innovations: Vec<SVector<f64, M>>,
    residuals: Vec<SVector<f64, M>>,
    weights: Vec<f64>,
    next: usize,
    seen: u64,
    fading_innovation: SMatrix<f64, M, M>,
    fading_residual: SMatrix<f64, M, M>,
    fading_weight: f64,
    paused: bool,
}

/// What a window keeps: `(innovations, residuals, weights)` slots.
fn kept_slots(config: &AdaptationConfig) -> (usize, usize, usize) {
    let slots = match config.memory {
        Memory::Window => config.window as usize,
        Memory::SageHusa { .. } => 0,
    };
    // Without R or Q adapted nothing reads the window.
    let adapting = config.adapt_r || config.adapt_q;
    let keep = |wanted: bool| if wanted && adapting { slots } else { 0 };
    (keep(config.adapt_q), keep(config.adapt_r), keep(config.weighted))
}

/// `buffer` with exactly `slots` entries (a record's own, zeros past them).
fn trimmed<T: Clone>(mut buffer: Vec<T>, slots: usize, zero: T) -> Vec<T> {
    buffer.resize(slots, zero);
    buffer.shrink_to_fit();
    buffer
}

impl<const N: usize, const M: usize> From<WindowRecord<N, M>> for NoiseAdaptation<N, M> {
    fn from(r: WindowRecord<N, M>) -> Self {
        let (innovations, residuals, weights) = kept_slots(&r.config);
        Self {
            config: r.config,
            r_bounds: r.r_bounds,
            q_bounds: r.q_bounds,
            innovations: trimmed(r.innovations, innovations, SVector::zeros()),
            residuals: trimmed(r.residuals, residuals, SVector::zeros()),
            weights: trimmed(r.weights, weights, 0.0),
            next: r.next % (r.config.window.max(1) as usize),
            seen: r.seen,
            fading_innovation: r.fading_innovation,
            fading_residual: r.fading_residual,
            fading_weight: r.fading_weight,
            paused: r.paused,
        }
    }
}

impl<const N: usize, const M: usize> NoiseAdaptation<N, M> {
    /// Empty statistics with buffers for the configured window.
    pub fn new(config: AdaptationConfig, r_bounds: DiagonalBounds<M>, q_bounds: DiagonalBounds<N>) -> Self {
        let (innovations, residuals, weights) = kept_slots(&config);
        Self {
            config,
            r_bounds,
            q_bounds,
            innovations: vec![SVector::zeros(); innovations],
            residuals: vec![SVector::zeros(); residuals],
            weights: vec![0.0; weights],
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
                let slot = self.next;
                if let Some(kept) = self.innovations.get_mut(slot) {
                    *kept = innovation;
                }
                if let Some(kept) = self.residuals.get_mut(slot) {
                    *kept = residual;
                }
                if let Some(kept) = self.weights.get_mut(slot) {
                    *kept = weight;
                }
                self.next = (slot + 1) % self.slots();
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

    /// The window's length in samples.
    fn slots(&self) -> usize {
        self.config.window.max(1) as usize
    }

    /// `(E^v, E^ε)` once the window is full and some weight is non-zero;
    /// in window memory E^v is zero unless `adapt_q` and E^ε unless
    /// `adapt_r` (the parts not kept).
    pub fn estimates(&self) -> Option<(SMatrix<f64, M, M>, SMatrix<f64, M, M>)> {
        if self.seen < u64::from(self.config.window) {
            return None;
        }
        match self.config.memory {
            Memory::Window => {
                let mut innovation = SMatrix::<f64, M, M>::zeros();
                let mut residual = SMatrix::<f64, M, M>::zeros();
                let mut total = 0.0;
                for slot in 0..self.slots() {
                    // Unweighted, every ω is 1.
                    let w = self.weights.get(slot).copied().unwrap_or(1.0);
                    if w > 0.0 {
                        if let Some(v) = self.innovations.get(slot) {
                            innovation += v * v.transpose() * w;
                        }
                        if let Some(e) = self.residuals.get(slot) {
                            residual += e * e.transpose() * w;
                        }
                        total += w;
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
///
/// The median's selection works on a copy in a scratch buffer of the
/// thread's (one per worker thread, not one per vehicle).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KernelHistory {
    pub(crate) distances: Vec<f64>,
    pub(crate) next: usize,
    pub(crate) filled: usize,
}

thread_local! {
    /// The scratch buffer of [`KernelHistory::median`] on this thread: as
    /// long as the longest window it has served.
    static MEDIAN_SCRATCH: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
}

impl KernelHistory {
    /// An empty history of `window` distances.
    pub fn new(window: usize) -> Self {
        Self {
            distances: vec![0.0; window.max(1)],
            next: 0,
            filled: 0,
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
    pub fn median(&self) -> Option<f64> {
        if self.filled == 0 {
            return None;
        }
        let recorded = &self.distances[..self.filled.min(self.distances.len())];
        MEDIAN_SCRATCH.with(|scratch| {
            let mut scratch = scratch.borrow_mut();
            if scratch.len() < recorded.len() {
                scratch.resize(self.distances.len(), 0.0);
            }
            let values = &mut scratch[..recorded.len()];
            values.copy_from_slice(recorded);
            let middle = values.len() / 2;
            let (_, median, _) = values.select_nth_unstable_by(middle, f64::total_cmp);
            Some(*median)
        })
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
            adapt_r: true,
            adapt_q: true,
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

    /// A record written before windows were trimmed (every part kept, the
    /// weights 1 unweighted) decodes trimmed, with the same estimates.
    #[test]
    fn a_full_window_record_decodes_trimmed_with_the_same_estimates() {
        #[derive(Serialize)]
        struct FullRecord<'a> {
            config: AdaptationConfig,
            r_bounds: DiagonalBounds<3>,
            q_bounds: DiagonalBounds<3>,
            innovations: &'a [SVector<f64, 3>],
            residuals: &'a [SVector<f64, 3>],
            weights: Vec<f64>,
            next: usize,
            seen: u64,
            fading_innovation: SMatrix<f64, 3, 3>,
            fading_residual: SMatrix<f64, 3, 3>,
            fading_weight: f64,
            paused: bool,
        }
        let mut reference =
            NoiseAdaptation::<3, 3>::new(config(5, false, Memory::Window), bounds(), bounds());
        for k in 0..7 {
            let x = f64::from(k);
            reference.observe(
                Vector3::new(x, 1.0 / (x + 1.0), -x),
                Vector3::new(0.1 * x, x.sqrt(), 3.0),
                1.0,
            );
        }
        let only_r = AdaptationConfig {
            adapt_q: false,
            ..reference.config
        };
        let record = FullRecord {
            config: only_r,
            r_bounds: reference.r_bounds,
            q_bounds: reference.q_bounds,
            innovations: &reference.innovations,
            residuals: &reference.residuals,
            weights: vec![1.0; 5],
            next: reference.next,
            seen: reference.seen,
            fading_innovation: SMatrix::zeros(),
            fading_residual: SMatrix::zeros(),
            fading_weight: 0.0,
            paused: false,
        };
        let bytes = postcard::to_allocvec(&record).unwrap();
        let decoded: NoiseAdaptation<3, 3> = postcard::from_bytes(&bytes).unwrap();
        assert!(decoded.innovations.is_empty() && decoded.weights.is_empty());
        assert_eq!(decoded.residuals, reference.residuals);
        let (_, want) = reference.estimates().unwrap();
        let (_, got) = decoded.estimates().unwrap();
        assert_eq!(got.as_slice(), want.as_slice(), "E^ε bit for bit");
        // Written again, it is the trimmed layout and reads back equal.
        let again: NoiseAdaptation<3, 3> =
            postcard::from_bytes(&postcard::to_allocvec(&decoded).unwrap()).unwrap();
        assert_eq!(again, decoded);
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
