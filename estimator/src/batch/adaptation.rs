//! The lanes' counterpart of `adaptation.rs`: each lane's adaptation window
//! of SPEC §4.4 and its sums, the window of kernel distances behind the
//! adaptive kernel width of SPEC §4.3, and the diagonal bounds of the
//! adapted R and Q.

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::lane::{by_pair, select_matrix, sym_index, Square, Symmetric, Vector};
use super::linalg::cholesky;
use super::pack::{Mask, Pack, WIDTH};

/// The structural options of the windowed noise adaptation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct AdaptationPlan {
    /// The window M.
    pub(crate) window: usize,
    /// Adapt R by SPEC §4.4 (P37).
    pub(crate) adapt_r: bool,
    /// Keep only the diagonal of the adapted R.
    pub(crate) diagonal_r: bool,
    /// Adapt Q by SPEC §4.4 (P36).
    pub(crate) adapt_q: bool,
    /// Weight each sample by its kernel value.
    pub(crate) weighted: bool,
}

/// The adaptation window of SPEC §4.4 for each lane: slot `s` of entry `e`
/// is one pack over the block's vehicles.
///
/// As the tracker's window (`NoiseAdaptation`), it keeps only what the
/// adaptation reads: the innovations only with `adapt_q`, the residuals
/// only with `adapt_r`, the weights only in the weighted form of an
/// adapting window; a part not kept is empty (and its sum zero, never
/// read). Without R or Q adapted (the default) it keeps no slot at all,
/// only the counters.
#[derive(Clone, Debug)]
pub(crate) struct WindowLanes {
    /// The innovations v_j, SPEC §4.4 (P34); empty unless `adapt_q`.
    pub(crate) innovations: Vec<Vector>,
    /// The post-fit residuals ε_j; empty unless `adapt_r`.
    pub(crate) residuals: Vec<Vector>,
    /// The weights ω_j; empty unless weighted and adapting (1 otherwise).
    pub(crate) weights: Vec<Pack>,
    /// The window M: slots per lane, kept or not.
    slots: usize,
    /// Next slot to write, per lane.
    pub(crate) next: [usize; WIDTH],
    /// Samples seen since the last reset, per lane.
    pub(crate) seen: [u64; WIDTH],
}

impl WindowLanes {
    /// An empty window for `plan`.
    pub(crate) fn new(plan: &AdaptationPlan) -> Self {
        let adapting = plan.adapt_r || plan.adapt_q;
        let kept = |wanted: bool| if wanted && adapting { plan.window } else { 0 };
        Self {
            innovations: vec![[Pack::zero(); 3]; kept(plan.adapt_q)],
            residuals: vec![[Pack::zero(); 3]; kept(plan.adapt_r)],
            weights: vec![Pack::zero(); kept(plan.weighted)],
            slots: plan.window,
            next: [0; WIDTH],
            seen: [0; WIDTH],
        }
    }

    /// `NoiseAdaptation::observe` of each `lanes` lane's sample; returns
    /// the lanes whose window is then full.
    #[inline(always)]
    pub(super) fn record(
        &mut self,
        lanes: Mask,
        innovation: &Vector,
        residual: &Vector,
        weight: Pack,
    ) -> Mask {
        let slots = self.slots;
        for l in 0..WIDTH {
            if !lanes.get(l) {
                continue;
            }
            let slot = self.next[l];
            if let Some(kept) = self.innovations.get_mut(slot) {
                for e in 0..3 {
                    kept[e].0[l] = innovation[e].0[l];
                }
            }
            if let Some(kept) = self.residuals.get_mut(slot) {
                for e in 0..3 {
                    kept[e].0[l] = residual[e].0[l];
                }
            }
            if let Some(kept) = self.weights.get_mut(slot) {
                kept.0[l] = weight.0[l];
            }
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
    /// slot order, of `v·vᵀ·ω` (zero unless `adapt_q`), of `ε·εᵀ·ω` (zero
    /// unless `adapt_r`) and of `ω`, over the slots with ω > 0. Read only
    /// when R or Q is adapted.
    ///
    /// Unless `weighted`, every ω of a full window is 1 (`observe` records
    /// 1, and a window is full only once every slot has been written since
    /// the last reset): every slot counts, `a·aᵀ·1` is `a·aᵀ` exactly and
    /// the weights add up to the slot count, so neither the weights nor a
    /// multiplication by them are read. The sums are only used for full
    /// windows.
    #[inline(always)]
    pub(super) fn sums(&self, weighted: bool, adapt_q: bool) -> (Symmetric, Symmetric, Pack) {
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
            for _ in 0..self.slots {
                total = total + Pack::splat(1.0);
            }
            return (innovation_sum, residual_sum, total);
        }
        let mut total = Pack::zero();
        for s in 0..self.weights.len() {
            let w = self.weights[s];
            let counted = w.gt(Pack::zero());
            if let Some(e) = self.residuals.get(s) {
                residual_sum = by_pair!(i, k => {
                    let index = sym_index(i, k);
                    Pack::select(counted, residual_sum[index] + e[i] * e[k] * w, residual_sum[index])
                });
            }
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
    pub(super) fn push(&mut self, lanes: Mask, value: Pack) {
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

/// `DiagonalBounds::apply` on an exactly symmetric matrix: the new value
/// per lane, and the lanes where there is one (all entries finite).
#[inline(always)]
pub(super) fn bounded<const N: usize>(
    m: &Square<N>,
    floor: &[Pack; N],
    ceiling: &[Pack; N],
) -> (Square<N>, Mask) {
    let mut finite = Mask::splat(true);
    for i in 0..N {
        for k in i..N {
            finite = finite & m[i][k].finite();
        }
    }
    let mut m = *m;
    for i in 0..N {
        let diagonal = m[i][i];
        let over = diagonal.gt(ceiling[i]);
        let scale = Pack::select(over, (ceiling[i] / diagonal).sqrt(), Pack::splat(1.0));
        for j in 0..N {
            // The scalar loop scales (i, j) and (j, i), equal entries, and
            // so (i, i) twice.
            if i == j {
                m[i][i] = m[i][i] * scale * scale;
            } else {
                let scaled = m[i][j] * scale;
                m[i][j] = scaled;
                m[j][i] = scaled;
            }
        }
    }
    for i in 0..N {
        let d = m[i][i];
        let raise = d.test(floor[i], |v, f| v.is_nan() | (v < f));
        m[i][i] = Pack::select(raise, floor[i], d);
    }
    let (_, definite) = cholesky(&m);
    let mut diagonal_only = [[Pack::zero(); N]; N];
    for i in 0..N {
        diagonal_only[i][i] = m[i][i];
    }
    (select_matrix(definite, &m, &diagonal_only), finite)
}
