//! The lanes fast path: one common step (predict and a complete
//! measurement update, SPEC §4.1, §4.3, §4.4) of the covariance-form cubature
//! filters for `WIDTH` vehicles at once.
//!
//! Each line mirrors the scalar code in `cubature.rs`, `filter.rs`,
//! `linalg.rs`, `vehicle.rs` and `adaptation.rs`, with the same IEEE
//! operations in the same order as nalgebra performs them there (a product
//! `C = A·B` sums `A[i][0]·B[0][j] + A[i][1]·B[1][j] + A[i][2]·B[2][j]` left
//! to right; a norm adds the squares in index order), so a lane's result is
//! the scalar result for its vehicle, to the last bit in practice. Wherever
//! the scalar code would branch into its rare paths (a Cholesky that needs
//! jitter, a non-finite result, a failed factor of the posterior), the lane
//! is left out of the commit mask and the caller runs the scalar code for it.
//!
//! The transcendental functions (`tan` of the model, `exp` of the kernel)
//! are the scalar `f64` functions, called lane by lane.

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::pack::{Mask, Pack, WIDTH};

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

/// What the kernel does, the same for every lane of a block: the structural
/// part of a lane's configuration. Two lanes share a block's kernel when
/// their plans are equal; the numbers may differ lane by lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Plan {
    /// The IMCC update (SPEC §4.3) with these options, or the cubature
    /// Kalman update (SPEC §4.1) when `None`.
    pub(crate) correntropy: Option<CorrentropyPlan>,
    /// Windowed noise adaptation (SPEC §4.4), if any.
    pub(crate) adaptation: Option<AdaptationPlan>,
}

/// The structural options of the IMCC update.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct CorrentropyPlan {
    /// Most Gauss–Newton iterations J (1 for `mcc-ckf`).
    pub(crate) max_iterations: u32,
    /// One kernel per whitened channel instead of the joint kernel.
    pub(crate) per_channel: bool,
    /// The adaptive kernel width: the window of kernel distances, or `None`
    /// for a fixed σ.
    pub(crate) history_window: Option<usize>,
}

/// The structural options of the windowed noise adaptation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct AdaptationPlan {
    /// The window M.
    pub(crate) window: usize,
    /// Adapt R by SPEC §4.4 (P37).
    pub(crate) adapt_r: bool,
    /// Adapt Q by SPEC §4.4 (P36).
    pub(crate) adapt_q: bool,
    /// Weight each sample by its kernel value.
    pub(crate) weighted: bool,
}

/// The vehicle model's numbers per lane (SPEC §1), as `SingleTrack` holds
/// them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct VehicleLanes {
    /// a, CG to front axle, m.
    pub(crate) cg_to_front: Pack,
    /// b, CG to rear axle, m.
    pub(crate) cg_to_rear: Pack,
    /// −c_f, the paper's k₁.
    pub(crate) negative_cornering_front: Pack,
    /// −c_r, the paper's k₂.
    pub(crate) negative_cornering_rear: Pack,
    /// 1/m, as `SingleTrack` computes it.
    pub(crate) inverse_mass: Pack,
    /// 1/I_z, as `SingleTrack` computes it.
    pub(crate) inverse_yaw_inertia: Pack,
    /// The speed guard u_min.
    pub(crate) min_speed: Pack,
}

/// The numeric options of each lane's filter.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ParamLanes {
    /// The vehicle model.
    pub(crate) vehicle: VehicleLanes,
    /// The IMCC stopping tolerance ε (SPEC §4.3 step 6).
    pub(crate) tolerance: Pack,
    /// λ_min (SPEC §4.3 step 3).
    pub(crate) lambda_min: Pack,
    /// λ_max (SPEC §4.3 step 3).
    pub(crate) lambda_max: Pack,
    /// `ln λ_max`, as the scalar update computes it.
    pub(crate) log_lambda_max: Pack,
    /// Floors of the adapted R's diagonal (SPEC §4.4).
    pub(crate) r_floor: Vector,
    /// Ceilings of the adapted R's diagonal.
    pub(crate) r_ceiling: Vector,
    /// Floors of the adapted Q rate's diagonal.
    pub(crate) q_floor: Vector,
    /// Ceilings of the adapted Q rate's diagonal.
    pub(crate) q_ceiling: Vector,
}

/// The filter state of each lane that the fast path reads and writes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FilterLanes {
    /// x̂ = [r, β, u].
    pub(crate) state: Vector,
    /// P.
    pub(crate) covariance: Symmetric,
    /// The current (adapted or nominal) Q rate.
    pub(crate) process_noise_rate: Symmetric,
    /// The current (adapted or nominal) R.
    pub(crate) measurement_noise: Symmetric,
}

/// The adaptation window of SPEC §4.4 for each lane: slot `s` of entry `e`
/// is one pack over the block's vehicles.
#[derive(Clone, Debug)]
pub(crate) struct WindowLanes {
    /// The innovations v_j, SPEC §4.4 (P34).
    pub(crate) innovations: Vec<Vector>,
    /// The post-fit residuals ε_j.
    pub(crate) residuals: Vec<Vector>,
    /// The weights ω_j (1 in the unweighted form).
    pub(crate) weights: Vec<Pack>,
    /// Next slot to write, per lane.
    pub(crate) next: [usize; WIDTH],
    /// Samples seen since the last reset, per lane.
    pub(crate) seen: [u64; WIDTH],
}

impl WindowLanes {
    /// An empty window of `window` slots.
    pub(crate) fn new(window: usize) -> Self {
        Self {
            innovations: vec![[Pack::zero(); 3]; window],
            residuals: vec![[Pack::zero(); 3]; window],
            weights: vec![Pack::zero(); window],
            next: [0; WIDTH],
            seen: [0; WIDTH],
        }
    }

    /// `NoiseAdaptation::observe` of each `lanes` lane's sample; returns
    /// the lanes whose window is then full.
    #[inline(always)]
    fn record(&mut self, lanes: Mask, innovation: &Vector, residual: &Vector, weight: Pack) -> Mask {
        let slots = self.weights.len();
        for l in 0..WIDTH {
            if !lanes.get(l) {
                continue;
            }
            let slot = self.next[l];
            for e in 0..3 {
                self.innovations[slot][e].0[l] = innovation[e].0[l];
                self.residuals[slot][e].0[l] = residual[e].0[l];
            }
            self.weights[slot].0[l] = weight.0[l];
        }
        // The counters lane by lane without a branch, so that the full mask
        // is computed in registers (a mask stored lane by lane and read
        // back whole stalls the load).
        let mut full = Mask::splat(false);
        for l in 0..WIDTH {
            let recorded = lanes.get(l);
            let next = self.next[l] + 1;
            self.next[l] = if recorded {
                if next == slots {
                    0
                } else {
                    next
                }
            } else {
                self.next[l]
            };
            self.seen[l] += u64::from(recorded);
            full.set(l, recorded & (self.seen[l] >= slots as u64));
        }
        full
    }

    /// E^v and E^ε of SPEC §4.4 before the division, as
    /// `NoiseAdaptation::estimates` forms them: the sums over the window, in
    /// slot order, of `v·vᵀ·ω` (zero unless `adapt_q`), of `ε·εᵀ·ω` and of
    /// `ω`, over the slots with ω > 0.
    ///
    /// Unless `weighted`, every ω of a full window is 1 (`observe` records
    /// 1, and a window is full only once every slot has been written since
    /// the last reset): every slot counts, `a·aᵀ·1` is `a·aᵀ` exactly and
    /// the weights add up to the slot count, so neither the weights nor a
    /// multiplication by them are read. The sums are only used for full
    /// windows.
    #[inline(always)]
    fn sums(&self, weighted: bool, adapt_q: bool) -> (Symmetric, Symmetric, Pack) {
        let mut innovation_sum: Symmetric = [Pack::zero(); 6];
        let mut residual_sum: Symmetric = [Pack::zero(); 6];
        if !weighted {
            for e in &self.residuals {
                residual_sum = by_pair!(i, k => residual_sum[sym_index(i, k)] + e[i] * e[k]);
            }
            if adapt_q {
                for v in &self.innovations {
                    innovation_sum = by_pair!(i, k => innovation_sum[sym_index(i, k)] + v[i] * v[k]);
                }
            }
            let mut total = Pack::zero();
            for _ in 0..self.weights.len() {
                total = total + Pack::splat(1.0);
            }
            return (innovation_sum, residual_sum, total);
        }
        let mut total = Pack::zero();
        for s in 0..self.weights.len() {
            let w = self.weights[s];
            let counted = w.gt(Pack::zero());
            let e = &self.residuals[s];
            residual_sum = by_pair!(i, k => {
                let index = sym_index(i, k);
                Pack::select(counted, residual_sum[index] + e[i] * e[k] * w, residual_sum[index])
            });
            if adapt_q {
                let v = &self.innovations[s];
                innovation_sum = by_pair!(i, k => {
                    let index = sym_index(i, k);
                    Pack::select(counted, innovation_sum[index] + v[i] * v[k] * w, innovation_sum[index])
                });
            }
            total = Pack::select(counted, total + w, total);
        }
        (innovation_sum, residual_sum, total)
    }
}

/// The window of first-iteration kernel distances d_r² behind the adaptive
/// kernel width of SPEC §4.3, for each lane: the ring as `KernelHistory`
/// keeps it, and each lane's recorded distances in ascending order, so
/// that the median is one read instead of the tracker's selection per step.
///
/// The sorted values are kept as one pack per rank (`sorted[i]` holds each
/// lane's i-th smallest distance, +∞ past the recorded ones), so that a
/// step updates all lanes at once without a branch (see
/// [`HistoryLanes::push`]). The distances are finite and ≥ +0 (sums of
/// squares), so the ordinary order is the tracker's `total_cmp` order.
#[derive(Clone, Debug)]
pub(crate) struct HistoryLanes {
    /// The ring of distances, slot by slot.
    pub(crate) distances: Vec<Pack>,
    /// Next slot to write, per lane.
    pub(crate) next: [usize; WIDTH],
    /// Recorded distances, per lane.
    pub(crate) filled: [usize; WIDTH],
    /// Rank by rank, each lane's recorded distances in ascending order,
    /// then +∞.
    sorted: Vec<Pack>,
    /// Room to sort one lane in [`HistoryLanes::rebuild`] (as long as the
    /// ring, so that a clone has it too).
    scratch: Vec<f64>,
}

impl HistoryLanes {
    /// An empty window of `len` distances.
    pub(crate) fn new(len: usize) -> Self {
        Self {
            distances: vec![Pack::zero(); len],
            next: [0; WIDTH],
            filled: [0; WIDTH],
            sorted: vec![Pack::splat(f64::INFINITY); len],
            scratch: vec![0.0; len],
        }
    }

    /// `KernelHistory::median`: the order statistic `filled/2` of lane
    /// `lane`.
    pub(crate) fn median(&self, lane: usize) -> Option<f64> {
        let filled = self.filled[lane];
        (filled > 0).then(|| self.sorted[filled / 2].0[lane])
    }

    /// `KernelHistory::push` of each `lanes` lane's finite distance in
    /// `value`.
    ///
    /// In each lane the distance the ring overwrites (+∞, one of the
    /// padding values, while the ring fills) leaves the sorted values and
    /// the new one enters, in one pass over the ranks: with `s` the sorted
    /// values, dropping `old` gives `t[i] = s[i] < old ? s[i] : s[i+1]`, and
    /// inserting `value` gives `min(t[i], max(t[i−1], value))`.
    #[inline(always)]
    fn push(&mut self, lanes: Mask, value: Pack) {
        let len = self.distances.len();
        let mut old = Pack::splat(f64::INFINITY);
        let mut ranks = 0;
        for l in 0..WIDTH {
            if !lanes.get(l) {
                continue;
            }
            if self.filled[l] == len {
                old.0[l] = self.distances[self.next[l]].0[l];
            }
            self.distances[self.next[l]].0[l] = value.0[l];
            self.next[l] = if self.next[l] + 1 == len {
                0
            } else {
                self.next[l] + 1
            };
            self.filled[l] = (self.filled[l] + 1).min(len);
            ranks = ranks.max(self.filled[l]);
        }
        // Ranks at and past the largest count stay +∞.
        let mut kept_before = Pack::splat(f64::NEG_INFINITY);
        for i in 0..ranks {
            let here = self.sorted[i];
            let above = if i + 1 < len {
                self.sorted[i + 1]
            } else {
                Pack::splat(f64::INFINITY)
            };
            let kept = Pack::select(here.lt(old), here, above);
            let entered = kept.min_ordered(kept_before.max_ordered(value));
            kept_before = kept;
            self.sorted[i] = Pack::select(lanes, entered, here);
        }
    }

    /// Re-sorts lane `lane` after its ring was written.
    pub(crate) fn rebuild(&mut self, lane: usize) {
        let filled = self.filled[lane];
        let values = &mut self.scratch[..filled];
        for (value, distance) in values.iter_mut().zip(&self.distances) {
            *value = distance.0[lane];
        }
        values.sort_unstable_by(f64::total_cmp);
        for (i, rank) in self.sorted.iter_mut().enumerate() {
            rank.0[lane] = values.get(i).copied().unwrap_or(f64::INFINITY);
        }
    }
}

/// One step's inputs per lane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepLanes {
    /// Lanes that take the fast path; the others are computed on harmless
    /// inputs and never committed.
    pub(crate) fast: Mask,
    /// dt, s.
    pub(crate) dt: Pack,
    /// The Euler sub-step dt / ⌈dt/max_substep⌉.
    pub(crate) substep: Pack,
    /// Sub-steps per lane.
    pub(crate) substeps: [u32; WIDTH],
    /// The most sub-steps of any lane.
    pub(crate) most_substeps: u32,
    /// The previous sample's δ (the zero-order hold of SPEC §1).
    pub(crate) previous_steer: Pack,
    /// The previous sample's a_x.
    pub(crate) previous_ax: Pack,
    /// This sample's δ.
    pub(crate) steer: Pack,
    /// z = [r_m, a_y,m, u_m], all present.
    pub(crate) measured: Vector,
    /// 2σ² of this step's kernel width (IMCC only).
    pub(crate) two_sigma_squared: Pack,
}

/// What the fast path did, per lane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Outcome {
    /// Lanes whose step was committed to [`FilterLanes`] (and the window);
    /// a fast lane missing here needs the scalar code.
    pub(crate) committed: Mask,
    /// NIS of the update.
    pub(crate) nis: Pack,
    /// Gauss–Newton iterations.
    pub(crate) iterations: [u8; WIDTH],
    /// The largest kernel inflation λ.
    pub(crate) inflation: Pack,
    /// Whether the adaptation changed R or Q (flag ADAPTING).
    pub(crate) adapting: Mask,
}

const ONE: f64 = 1.0;
/// `1/(2n)`, the cubature weight, as the scalar code computes it.
const SIXTH: f64 = 1.0 / 6.0;

/// The full matrix of a [`Symmetric`].
#[inline(always)]
fn full(a: &Symmetric) -> Matrix {
    let mut m = [[Pack::zero(); 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, entry) in row.iter_mut().enumerate() {
            *entry = a[sym_index(i, j)];
        }
    }
    m
}

/// A lower Cholesky factor and the reciprocals of its diagonal.
///
/// `linalg::cholesky` forms `1/L_jj` to scale column j, and the scalar
/// solves form `1/L_ii` again from the factor: the same division of the
/// same numbers, so the solves here reuse the factor's instead of dividing
/// again (the divider is the busiest unit of the kernel).
#[derive(Clone, Copy)]
struct Factor {
    /// L.
    lower: Matrix,
    /// 1/L_ii.
    inverse: Vector,
}

/// `linalg::cholesky`: the lower factor and the lanes where it exists.
#[inline(always)]
fn cholesky(a: &Symmetric) -> (Factor, Mask) {
    let m = full(a);
    let mut lower = [[Pack::zero(); 3]; 3];
    let mut inverses = [Pack::zero(); 3];
    let mut ok = Mask::splat(true);
    for j in 0..3 {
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
        for i in (j + 1)..3 {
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
fn solve_lower(factor: &Factor, rhs: &Vector) -> Vector {
    let (lower, inverse) = (&factor.lower, &factor.inverse);
    let mut y = *rhs;
    for i in 0..3 {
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
fn solve_lower_transpose(factor: &Factor, rhs: &Vector) -> Vector {
    let (lower, inverse) = (&factor.lower, &factor.inverse);
    let mut y = *rhs;
    for i in (0..3).rev() {
        let mut sum = y[i];
        for k in (i + 1)..3 {
            sum = sum - lower[k][i] * y[k];
        }
        y[i] = sum * inverse[i];
    }
    y
}

/// `linalg::cholesky_solve` for one column.
#[inline(always)]
fn cholesky_solve(factor: &Factor, rhs: &Vector) -> Vector {
    solve_lower_transpose(factor, &solve_lower(factor, rhs))
}

/// nalgebra's `norm_squared` of a 3-vector.
#[inline(always)]
fn norm_squared(v: &Vector) -> Pack {
    v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
}

/// `linalg::mahalanobis_squared`.
#[inline(always)]
fn mahalanobis_squared(factor: &Factor, v: &Vector) -> Pack {
    norm_squared(&solve_lower(factor, v))
}

/// `a·b` in nalgebra's order.
#[inline(always)]
fn product(a: &Matrix, b: &Matrix) -> Matrix {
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
fn product_transposed(a: &Matrix, b: &Matrix) -> Matrix {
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
fn apply(a: &Matrix, v: &Vector) -> Vector {
    by_index!(i => a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

/// `a + b`.
#[inline(always)]
fn add(a: &Vector, b: &Vector) -> Vector {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
#[inline(always)]
fn subtract(a: &Vector, b: &Vector) -> Vector {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `if mask { yes } else { no }` per lane, for a vector.
#[inline(always)]
fn select_vector(mask: Mask, yes: &Vector, no: &Vector) -> Vector {
    by_index!(i => Pack::select(mask, yes[i], no[i]))
}

/// `if mask { yes } else { no }` per lane, for a matrix.
#[inline(always)]
fn select_matrix(mask: Mask, yes: &Matrix, no: &Matrix) -> Matrix {
    by_index!(i => select_vector(mask, &yes[i], &no[i]))
}

/// `if mask { yes } else { no }` per lane, for a symmetric matrix.
#[inline(always)]
fn select_symmetric(mask: Mask, yes: &Symmetric, no: &Symmetric) -> Symmetric {
    by_pair!(i, k => Pack::select(mask, yes[sym_index(i, k)], no[sym_index(i, k)]))
}

/// The 2n cubature points, SPEC §4 (P10–P11), or their images: `plus[j]` and
/// `minus[j]` are the points `x ± √n·S·e_j`.
#[derive(Clone, Copy)]
struct Points {
    plus: [Vector; 3],
    minus: [Vector; 3],
}

impl Points {
    /// `filter::CubaturePoints::new`.
    #[inline(always)]
    fn new(mean: &Vector, factor: &Matrix) -> Self {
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
    fn mean(&self) -> Vector {
        let (p, m) = (&self.plus, &self.minus);
        by_index!(i => (p[0][i] + m[0][i] + p[1][i] + m[1][i] + p[2][i] + m[2][i]) * Pack::splat(SIXTH))
    }

    /// Deviations from `centre`.
    #[inline(always)]
    fn centred(&self, centre: &Vector) -> Self {
        map_points!(self, x => subtract(x, centre))
    }

    /// `PointImages::cross`: `(1/2n)·Σ a_i·b_iᵀ`.
    #[inline(always)]
    fn cross(&self, other: &Self) -> Matrix {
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
    fn spread(&self) -> Symmetric {
        by_pair!(i, k => self.cross_entry(self, i, k))
    }

    /// Entry `(i, k)` of [`Points::cross`].
    #[inline(always)]
    fn cross_entry(&self, other: &Self, i: usize, k: usize) -> Pack {
        let (a, b) = (self, other);
        let plus = a.plus[0][i] * b.plus[0][k] + a.plus[1][i] * b.plus[1][k] + a.plus[2][i] * b.plus[2][k];
        let minus =
            a.minus[0][i] * b.minus[0][k] + a.minus[1][i] * b.minus[1][k] + a.minus[2][i] * b.minus[2][k];
        (plus + minus) * Pack::splat(SIXTH)
    }
}

/// `SingleTrack::derivative`, SPEC §1.2 (P1)–(P3), given `tan β` of `x`.
#[inline(always)]
fn derivative(vehicle: &VehicleLanes, x: &Vector, tan_beta: Pack, steer: Pack, ax: Pack) -> Vector {
    let u = x[2].max(vehicle.min_speed);
    let inverse_speed = Pack::splat(ONE) / u;
    let (r, beta) = (x[0], x[1]);
    let slip_front = beta + vehicle.cg_to_front * r * inverse_speed - steer;
    let slip_rear = beta - vehicle.cg_to_rear * r * inverse_speed;
    let front = vehicle.negative_cornering_front * slip_front;
    let rear = vehicle.negative_cornering_rear * slip_rear;
    let lateral_speed = u * tan_beta;
    [
        (vehicle.cg_to_front * front - vehicle.cg_to_rear * rear) * vehicle.inverse_yaw_inertia,
        (front + rear) * inverse_speed * vehicle.inverse_mass - r,
        ax + lateral_speed * r,
    ]
}

/// `SingleTrack::transition` of every cubature point, with Euler sub-steps
/// (SPEC §1).
///
/// The factor is lower triangular, so the third pair of points keeps the
/// mean's β exactly: on the first sub-step their `tan β` is one call.
#[inline(always)]
fn transition(vehicle: &VehicleLanes, points: &Points, input: &StepLanes) -> Points {
    let shared = points.plus[2][1].tan();
    let mut images = *points;
    for s in 0..input.most_substeps {
        let (third_plus, third_minus) = if s == 0 {
            (shared, shared)
        } else {
            (images.plus[2][1].tan(), images.minus[2][1].tan())
        };
        let (p, m) = (&images.plus, &images.minus);
        images = Points {
            plus: [
                substep(vehicle, &p[0], p[0][1].tan(), input, s),
                substep(vehicle, &p[1], p[1][1].tan(), input, s),
                substep(vehicle, &p[2], third_plus, input, s),
            ],
            minus: [
                substep(vehicle, &m[0], m[0][1].tan(), input, s),
                substep(vehicle, &m[1], m[1][1].tan(), input, s),
                substep(vehicle, &m[2], third_minus, input, s),
            ],
        };
    }
    images
}

/// Euler sub-step `s` of one point, `x + dt_s·f(x, w)`, for the lanes that
/// have that many sub-steps.
#[inline(always)]
fn substep(vehicle: &VehicleLanes, x: &Vector, tan_beta: Pack, input: &StepLanes, s: u32) -> Vector {
    let d = derivative(vehicle, x, tan_beta, input.previous_steer, input.previous_ax);
    let next = by_index!(i => x[i] + d[i] * input.substep);
    if input.most_substeps == 1 {
        next
    } else {
        let mut running = Mask::splat(false);
        for (lane, n) in input.substeps.iter().enumerate() {
            running.set(lane, s < *n);
        }
        select_vector(running, &next, x)
    }
}

/// `SingleTrack::measure`: `h(x, w) = [r, a_y, u]` (SPEC §2, P4).
#[inline(always)]
fn measure(vehicle: &VehicleLanes, x: &Vector, steer: Pack) -> Vector {
    let inverse_speed = Pack::splat(ONE) / x[2].max(vehicle.min_speed);
    let (r, beta) = (x[0], x[1]);
    let front = vehicle.negative_cornering_front * (beta + vehicle.cg_to_front * r * inverse_speed - steer);
    let rear = vehicle.negative_cornering_rear * (beta - vehicle.cg_to_rear * r * inverse_speed);
    [r, (front + rear) * vehicle.inverse_mass, x[2]]
}

/// The rows of `K = P_xz·(L·Lᵀ)⁻¹` (`linalg::right_cholesky_solve`).
#[inline(always)]
fn right_solve(factor: &Factor, cross: &Matrix) -> Matrix {
    by_index!(r => cholesky_solve(factor, &cross[r]))
}

/// The kernel inflation λ of SPEC §4.3 step 3, lane by lane, from the
/// exponent and clamped. For an exponent ≤ 0, exp ≤ 1 ≤ λ_min, so the clamp
/// gives λ_min without calling `exp`.
#[inline(always)]
fn inflation(exponent: Pack, params: &ParamLanes) -> Pack {
    let mut out = [0.0; WIDTH];
    for (l, lambda) in out.iter_mut().enumerate() {
        let e = exponent.0[l];
        *lambda = if e >= params.log_lambda_max.0[l] {
            params.lambda_max.0[l]
        } else if e <= 0.0 {
            params.lambda_min.0[l]
        } else {
            e.exp().clamp(params.lambda_min.0[l], params.lambda_max.0[l])
        };
    }
    Pack(out)
}

/// The updated state and covariance of an update, with the quantities the
/// adaptation needs.
struct Posterior {
    /// x̂⁺.
    state: Vector,
    /// P⁺.
    covariance: Symmetric,
    /// The final gain K̄ (for SPEC §4.4, P36).
    gain: Matrix,
    /// The first-iteration innovation v_k, SPEC §4.4 (P34).
    innovation: Vector,
    /// The final kernel value L_r (the adaptation weight ω).
    weight: Pack,
    /// NIS of the prediction.
    nis: Pack,
    /// Gauss–Newton iterations per lane.
    iterations: [u8; WIDTH],
    /// The largest inflation λ.
    inflation: Pack,
    /// d_r² of the first iteration (for the kernel history).
    first_distance_squared: Pack,
    /// Lanes whose update stayed on the fast path.
    ok: Mask,
}

/// `CubatureFilter::kalman_covariance` (SPEC §4.1, P15–P19).
#[inline(always)]
fn kalman_update(
    vehicle: &VehicleLanes,
    prior: &Vector,
    prior_covariance: &Symmetric,
    noise: &Symmetric,
    input: &StepLanes,
) -> Posterior {
    let (factor, mut ok) = cholesky(prior_covariance);
    let points = Points::new(prior, &factor.lower);
    let images = map_points!(points, x => measure(vehicle, x, input.steer));
    let predicted = images.mean();
    let z_dev = images.centred(&predicted);
    let x_dev = points.centred(prior);
    let z_spread = z_dev.spread();
    let innovation_covariance: Symmetric =
        by_pair!(i, k => z_spread[sym_index(i, k)] + noise[sym_index(i, k)]);
    let cross_covariance = x_dev.cross(&z_dev);
    let innovation = subtract(&input.measured, &predicted);
    let (innovation_factor, factor_ok) = cholesky(&innovation_covariance);
    ok = ok & factor_ok;
    let gain = right_solve(&innovation_factor, &cross_covariance);
    let shrink = product_transposed(&product(&gain, &full(&innovation_covariance)), &gain);
    let prior_full = full(prior_covariance);
    let covariance = by_pair!(i, k => {
        let upper = prior_full[i][k] - shrink[i][k];
        let lower = prior_full[k][i] - shrink[k][i];
        (upper + lower) * Pack::splat(0.5)
    });
    Posterior {
        state: add(prior, &apply(&gain, &innovation)),
        covariance,
        gain,
        innovation,
        weight: Pack::splat(1.0),
        nis: mahalanobis_squared(&innovation_factor, &innovation),
        iterations: [1; WIDTH],
        inflation: Pack::splat(1.0),
        first_distance_squared: Pack::zero(),
        ok,
    }
}

/// `CubatureFilter::correntropy` in covariance form (SPEC §4.3, P20–P33):
/// every lane iterates until its own convergence or J; a converged lane's
/// results are frozen while the others go on.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn correntropy_update(
    plan: &CorrentropyPlan,
    weighted: bool,
    params: &ParamLanes,
    prior: &Vector,
    prior_covariance: &Symmetric,
    nominal_noise: &Symmetric,
    input: &StepLanes,
) -> Posterior {
    let vehicle = &params.vehicle;
    let (factor, mut ok) = cholesky(prior_covariance);
    let (noise_factor, noise_ok) = cholesky(nominal_noise);
    ok = ok & noise_ok;
    let two_sigma_squared = input.two_sigma_squared;

    let zero_matrix = [[Pack::zero(); 3]; 3];
    let mut iterate = *prior;
    let mut running = input.fast;
    let mut first_innovation = [Pack::zero(); 3];
    let mut first_distance_squared = Pack::zero();
    let mut nis = Pack::zero();
    let mut iterations = [0u8; WIDTH];
    let mut gain = zero_matrix;
    let mut cross_covariance = zero_matrix;
    let mut spread_measurement: Symmetric = [Pack::zero(); 6];
    let mut last_distance_squared = Pack::zero();
    let mut largest_inflation = Pack::splat(1.0);
    for it in 1..=plan.max_iterations {
        // Step 1: points around the iterate, P⁰_zz (no R), P_xz, H.
        let points = Points::new(&iterate, &factor.lower);
        let images = map_points!(points, x => measure(vehicle, x, input.steer));
        let predicted = images.mean();
        let z_dev = images.centred(&predicted);
        let x_dev = points.centred(&iterate);
        let spread = z_dev.spread();
        let cross = x_dev.cross(&z_dev);
        // H = (P⁻⁻¹·P_xz)ᵀ: row c of H solves column c of P_xz.
        let pseudo_observation: Matrix =
            by_index!(c => cholesky_solve(&factor, &[cross[0][c], cross[1][c], cross[2][c]]));
        let innovation = subtract(&input.measured, &predicted);

        // Step 2: kernel distances at the iterate.
        let whitened = solve_lower(&noise_factor, &innovation);
        let distance_squared = norm_squared(&whitened);
        let prior_distance_squared = mahalanobis_squared(&factor, &subtract(&iterate, prior));

        // Step 3: the inflation λ, joint or per channel.
        let mut scale = [Pack::splat(1.0); 3];
        let mut largest = Pack::splat(1.0);
        if plan.per_channel {
            for j in 0..3 {
                let own = whitened[j] * whitened[j];
                scale[j] = inflation((own - prior_distance_squared) / two_sigma_squared, params);
                largest = largest.max(scale[j]);
            }
        } else {
            let lambda = inflation(
                (distance_squared - prior_distance_squared) / two_sigma_squared,
                params,
            );
            scale = [lambda; 3];
            largest = largest.max(lambda);
        }
        let root_scale = by_index!(j => scale[j].sqrt());
        let mut inflated: Matrix = zero_matrix;
        for i in 0..3 {
            for j in 0..=i {
                inflated[i][j] = noise_factor.lower[i][j] * root_scale[j];
            }
        }

        if it == 1 {
            first_innovation = innovation;
            first_distance_squared = distance_squared;
            let nominal: Symmetric =
                by_pair!(i, k => spread[sym_index(i, k)] + nominal_noise[sym_index(i, k)]);
            let (nominal_factor, nominal_ok) = cholesky(&nominal);
            ok = ok & nominal_ok;
            nis = mahalanobis_squared(&nominal_factor, &innovation);
        }

        // Step 4: K̄ = P_xz·(P⁰_zz + λR)⁻¹.
        let noise_part = product_transposed(&inflated, &inflated);
        let total: Symmetric = by_pair!(i, k => spread[sym_index(i, k)] + noise_part[i][k]);
        let (total_factor, total_ok) = cholesky(&total);
        ok = ok & (total_ok | !running);
        let step_gain = right_solve(&total_factor, &cross);

        // SPEC §4.3 step 5: the Gauss–Newton state (P25).
        let correction = apply(&pseudo_observation, &subtract(prior, &iterate));
        let next = add(prior, &apply(&step_gain, &subtract(&innovation, &correction)));
        // Step 6: stop on a small relative step.
        let step = norm_squared(&subtract(&next, &iterate)).sqrt();
        let threshold = params.tolerance * norm_squared(&iterate).sqrt().max(Pack::splat(1.0));
        let converged = step.le(threshold);

        gain = select_matrix(running, &step_gain, &gain);
        cross_covariance = select_matrix(running, &cross, &cross_covariance);
        spread_measurement = select_symmetric(running, &spread, &spread_measurement);
        last_distance_squared = Pack::select(running, distance_squared, last_distance_squared);
        largest_inflation = Pack::select(running, largest, largest_inflation);
        for (count, run) in iterations.iter_mut().zip(running.flags()) {
            if run {
                *count = it as u8;
            }
        }
        iterate = select_vector(running, &next, &iterate);
        running = running & !converged;
        if !running.any() {
            break;
        }
    }

    // SPEC §4.3 (P31) with the final K̄ and the nominal R.
    let prior_full = full(prior_covariance);
    let gain_cross = product_transposed(&gain, &cross_covariance);
    let measurement_total =
        full(&by_pair!(i, k => spread_measurement[sym_index(i, k)] + nominal_noise[sym_index(i, k)]));
    let noise_term = product_transposed(&product(&gain, &measurement_total), &gain);
    let covariance = by_pair!(i, k => {
        let upper = prior_full[i][k] - gain_cross[i][k] - gain_cross[k][i] + noise_term[i][k];
        let lower = prior_full[k][i] - gain_cross[k][i] - gain_cross[i][k] + noise_term[k][i];
        (upper + lower) * Pack::splat(0.5)
    });
    let weight = if weighted {
        (-last_distance_squared / two_sigma_squared).exp()
    } else {
        Pack::splat(1.0)
    };
    Posterior {
        state: iterate,
        covariance,
        gain,
        innovation: first_innovation,
        weight,
        nis,
        iterations,
        inflation: largest_inflation,
        first_distance_squared,
        ok: ok & first_distance_squared.finite(),
    }
}

/// `DiagonalBounds::apply` on an exactly symmetric matrix: the new value
/// per lane, and the lanes where there is one (all entries finite).
#[inline(always)]
fn bounded(m: &Symmetric, floor: &Vector, ceiling: &Vector) -> (Symmetric, Mask) {
    let mut finite = Mask::splat(true);
    for entry in m {
        finite = finite & entry.finite();
    }
    let mut m = *m;
    for i in 0..3 {
        let diagonal = m[sym_index(i, i)];
        let over = diagonal.gt(ceiling[i]);
        let scale = Pack::select(over, (ceiling[i] / diagonal).sqrt(), Pack::splat(1.0));
        for j in 0..3 {
            // The scalar loop scales (i, j) and (j, i), two entries that are
            // one here, and so (i, i) twice.
            let index = sym_index(i, j);
            m[index] = if i == j {
                m[index] * scale * scale
            } else {
                m[index] * scale
            };
        }
    }
    for i in 0..3 {
        let d = m[sym_index(i, i)];
        let raise = d.test(floor[i], |v, f| v.is_nan() | (v < f));
        m[sym_index(i, i)] = Pack::select(raise, floor[i], d);
    }
    let (_, definite) = cholesky(&m);
    let diagonal_only = [m[0], Pack::zero(), Pack::zero(), m[3], Pack::zero(), m[5]];
    (select_symmetric(definite, &m, &diagonal_only), finite)
}

/// One fast step for every lane of a block (SPEC §4.1/4.3 predict and
/// update, §4.4 adaptation, §4.6 checks); commits the lanes that stayed on
/// the fast path.
#[inline(always)]
fn step_lanes<I: Isa>(
    plan: &Plan,
    params: &ParamLanes,
    lanes: &mut FilterLanes,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    let vehicle = &params.vehicle;
    // Predict, SPEC §4.1 (P10–P14), centred covariance.
    let (factor, predict_ok) = cholesky(&lanes.covariance);
    let points = Points::new(&lanes.state, &factor.lower);
    let images = transition(vehicle, &points, input);
    let prior = images.mean();
    let spread = images.centred(&prior).spread();
    let prior_covariance: Symmetric =
        by_pair!(i, k => spread[sym_index(i, k)] + lanes.process_noise_rate[sym_index(i, k)] * input.dt);

    let weighted = plan.adaptation.is_some_and(|a| a.weighted);
    let posterior = match &plan.correntropy {
        None => I::kalman_update(
            vehicle,
            &prior,
            &prior_covariance,
            &lanes.measurement_noise,
            input,
        ),
        Some(c) => I::correntropy_update(
            c,
            weighted,
            params,
            &prior,
            &prior_covariance,
            &lanes.measurement_noise,
            input,
        ),
    };

    // The tracker's checks (SPEC §4.6): finite state and covariance, and a
    // covariance that factorises (its factor also serves the adaptation).
    let mut ok = input.fast & predict_ok & posterior.ok;
    for v in posterior.state.iter().chain(&posterior.covariance) {
        ok = ok & v.finite();
    }
    let (posterior_factor, posterior_ok) = cholesky(&posterior.covariance);
    ok = ok & posterior_ok;

    let mut adapting = Mask::splat(false);
    if let (Some(adaptation), Some(window)) = (&plan.adaptation, window) {
        // SPEC §4.4 (P34–P37): post-fit residual from points of the posterior.
        let points = Points::new(&posterior.state, &posterior_factor.lower);
        let images = map_points!(points, x => measure(vehicle, x, input.steer));
        let fitted = images.mean();
        let fitted_spread = images.centred(&fitted).spread();
        let residual = subtract(&input.measured, &fitted);
        for v in residual.iter().chain(&posterior.innovation) {
            ok = ok & v.finite();
        }
        // Record this sample in the window of each committed lane.
        let weight = if adaptation.weighted {
            posterior.weight
        } else {
            Pack::splat(1.0)
        };
        let full_window = window.record(ok, &posterior.innovation, &residual, weight);
        if full_window.any() {
            let (innovation_sum, residual_sum, total) = window.sums(adaptation.weighted, adaptation.adapt_q);
            let estimated = full_window & total.gt(Pack::zero());
            if adaptation.adapt_r || adaptation.adapt_q {
                adapting = estimated;
            }
            if adaptation.adapt_r {
                // SPEC §4.4 (P37): R = E^ε + P⁺_zz.
                let candidate: Symmetric = by_pair!(i, k => {
                    let index = sym_index(i, k);
                    residual_sum[index] / total + fitted_spread[index]
                });
                let (r, valid) = bounded(&candidate, &params.r_floor, &params.r_ceiling);
                lanes.measurement_noise = select_symmetric(estimated & valid, &r, &lanes.measurement_noise);
            }
            if adaptation.adapt_q {
                // SPEC §4.4 (P36): Q = K̄·E^v·K̄ᵀ, as a rate.
                let spread = full(&by_pair!(i, k => innovation_sum[sym_index(i, k)] / total));
                let q = product_transposed(&product(&posterior.gain, &spread), &posterior.gain);
                let candidate: Symmetric =
                    by_pair!(i, k => (q[i][k] / input.dt + q[k][i] / input.dt) * Pack::splat(0.5));
                let (q, valid) = bounded(&candidate, &params.q_floor, &params.q_ceiling);
                lanes.process_noise_rate = select_symmetric(estimated & valid, &q, &lanes.process_noise_rate);
            }
        }
    }

    lanes.state = select_vector(ok, &posterior.state, &lanes.state);
    lanes.covariance = select_symmetric(ok, &posterior.covariance, &lanes.covariance);
    if let Some(history) = history {
        history.push(ok, posterior.first_distance_squared);
    }
    Outcome {
        committed: ok,
        nis: posterior.nis,
        iterations: posterior.iterations,
        inflation: posterior.inflation,
        adapting,
    }
}

/// The instruction set a build of [`step_lanes`] is for, and how it calls
/// the two measurement updates.
///
/// The updates are kept out of line in the AVX2 build: inlined into the one
/// large step function, where both are present, the register allocation of
/// the CKF path suffers (it measured 8 % slower per step than with the
/// Kalman update on its own).
trait Isa {
    /// [`kalman_update`].
    fn kalman_update(
        vehicle: &VehicleLanes,
        prior: &Vector,
        prior_covariance: &Symmetric,
        noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior;

    /// [`correntropy_update`].
    #[allow(clippy::too_many_arguments)]
    fn correntropy_update(
        plan: &CorrentropyPlan,
        weighted: bool,
        params: &ParamLanes,
        prior: &Vector,
        prior_covariance: &Symmetric,
        nominal_noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior;
}

/// The baseline target: everything inlined into [`step_portable`].
struct Portable;

impl Isa for Portable {
    #[inline(always)]
    fn kalman_update(
        vehicle: &VehicleLanes,
        prior: &Vector,
        prior_covariance: &Symmetric,
        noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior {
        kalman_update(vehicle, prior, prior_covariance, noise, input)
    }

    #[inline(always)]
    fn correntropy_update(
        plan: &CorrentropyPlan,
        weighted: bool,
        params: &ParamLanes,
        prior: &Vector,
        prior_covariance: &Symmetric,
        nominal_noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior {
        correntropy_update(
            plan,
            weighted,
            params,
            prior,
            prior_covariance,
            nominal_noise,
            input,
        )
    }
}

/// AVX2 and FMA: the updates in their own functions built for them, called
/// only from [`step_avx2`].
#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Isa for Avx2 {
    #[inline(always)]
    fn kalman_update(
        vehicle: &VehicleLanes,
        prior: &Vector,
        prior_covariance: &Symmetric,
        noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior {
        // SAFETY: only `step_avx2` uses `Avx2`, and it runs only where AVX2
        // and FMA were detected.
        unsafe { kalman_update_avx2(vehicle, prior, prior_covariance, noise, input) }
    }

    #[inline(always)]
    fn correntropy_update(
        plan: &CorrentropyPlan,
        weighted: bool,
        params: &ParamLanes,
        prior: &Vector,
        prior_covariance: &Symmetric,
        nominal_noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior {
        // SAFETY: as above.
        unsafe {
            correntropy_update_avx2(
                plan,
                weighted,
                params,
                prior,
                prior_covariance,
                nominal_noise,
                input,
            )
        }
    }
}

/// [`kalman_update`] compiled with AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn kalman_update_avx2(
    vehicle: &VehicleLanes,
    prior: &Vector,
    prior_covariance: &Symmetric,
    noise: &Symmetric,
    input: &StepLanes,
) -> Posterior {
    kalman_update(vehicle, prior, prior_covariance, noise, input)
}

/// [`correntropy_update`] compiled with AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn correntropy_update_avx2(
    plan: &CorrentropyPlan,
    weighted: bool,
    params: &ParamLanes,
    prior: &Vector,
    prior_covariance: &Symmetric,
    nominal_noise: &Symmetric,
    input: &StepLanes,
) -> Posterior {
    correntropy_update(
        plan,
        weighted,
        params,
        prior,
        prior_covariance,
        nominal_noise,
        input,
    )
}

/// [`step_lanes`] compiled for the baseline target.
fn step_portable(
    plan: &Plan,
    params: &ParamLanes,
    lanes: &mut FilterLanes,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    step_lanes::<Portable>(plan, params, lanes, window, history, input)
}

/// [`step_lanes`] compiled with AVX2 and FMA enabled (wider registers; Rust
/// never fuses a multiply and an add on its own, so the results are the
/// same as [`step_portable`]'s).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn step_avx2(
    plan: &Plan,
    params: &ParamLanes,
    lanes: &mut FilterLanes,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    step_lanes::<Avx2>(plan, params, lanes, window, history, input)
}

/// One fast step of a block, with AVX2/FMA when this CPU has them. (An
/// AVX-512 build of the same kernel measured slower here, up to 1.5× for
/// IMCC-AICKF, and is not offered.)
pub(crate) fn step(
    plan: &Plan,
    params: &ParamLanes,
    lanes: &mut FilterLanes,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    #[cfg(target_arch = "x86_64")]
    if !portable_forced()
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
    {
        // SAFETY: `step_avx2` only needs the CPU to support AVX2 and FMA,
        // which was just detected at run time.
        return unsafe { step_avx2(plan, params, lanes, window, history, input) };
    }
    step_portable(plan, params, lanes, window, history, input)
}

#[cfg(test)]
thread_local! {
    /// Set by tests to run [`step_portable`] on a CPU with AVX2.
    pub(crate) static FORCE_PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether a test asked for the baseline build on this thread.
#[inline(always)]
fn portable_forced() -> bool {
    #[cfg(test)]
    return FORCE_PORTABLE.with(std::cell::Cell::get);
    #[cfg(not(test))]
    false
}
