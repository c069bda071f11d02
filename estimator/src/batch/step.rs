//! One fast step of a block (SPEC §4.1/4.3 predict and update, §4.4
//! adaptation, §4.6 checks), the lanes' counterpart of
//! `Tracker::filter_step` with `CubatureFilter::predict`, `update` and
//! `adapt`: the block's plan, each lane's parameters, state, inputs and
//! outcome, and the step that commits the lanes that stayed on the fast
//! path. The step is generic over the state count N: 3 for the single
//! track, 4 with the stiffness scale of SPEC §1.6; the measurement side
//! (three channels) is the same for both.
//!
//! Each line mirrors the scalar code with the same IEEE operations in the
//! same order as nalgebra performs them there (a product `C = A·B` sums
//! `A[i][0]·B[0][j] + A[i][1]·B[1][j] + …` left to right; a norm adds the
//! squares in index order for three entries, as `(a + c) + (b + d)` for
//! four), so a lane's result is the scalar
//! result for its vehicle, to the last bit in practice. Wherever the scalar
//! code would branch into its rare paths (a Cholesky that needs jitter, a
//! non-finite result, a failed factor of the posterior), the lane is left
//! out of the commit mask and the caller runs the scalar code for it.
//!
//! The files of the kernel mirror the scalar filter's: `lane.rs` (types and
//! element-wise algebra), `linalg.rs`, `filter.rs` (cubature points),
//! `vehicle.rs` (the model), `cubature.rs` (the two updates),
//! `adaptation.rs` (windows and bounds) and `dispatch.rs` (the AVX2 and
//! baseline builds of this step).

use super::adaptation::{bounded, AdaptationPlan, HistoryLanes, WindowLanes};
use super::cubature::CorrentropyPlan;
use super::dispatch::Isa;
use super::filter::Points;
use super::lane::{
    by_index, by_pair, by_upper, full, product, product_transposed, select_matrix, select_symmetric,
    select_vector, subtract, sym_index, upper, Square, Symmetric, Vector,
};
use super::linalg::cholesky;
use super::pack::{Mask, Pack, WIDTH};
use super::vehicle::{measure_points, transition, VehicleLanes};
use crate::cubature::SET_ASIDE_INFLATION;

/// What the kernel does, the same for every lane of a block: the structural
/// part of a lane's configuration. Two lanes share a block's kernel when
/// their plans are equal; the numbers may differ lane by lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Plan {
    /// The state count: 3 for `[r, β, u]`, 4 with the stiffness scale
    /// (SPEC §1.6). A block's arrays hold one state count.
    pub(crate) states: usize,
    /// The IMCC update (SPEC §4.3) with these options, or the cubature
    /// Kalman update (SPEC §4.1) when `None`.
    pub(crate) correntropy: Option<CorrentropyPlan>,
    /// Windowed noise adaptation (SPEC §4.4), if any.
    pub(crate) adaptation: Option<AdaptationPlan>,
}

/// The numeric options of each lane's filter on N states.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ParamLanes<const N: usize> {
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
    /// The agreement gate γ (SPEC §4.7).
    pub(crate) agreement_gate: Pack,
    /// The diagonal of the configured (not adapted) R, which the agreement
    /// of SPEC §4.7 is judged against.
    pub(crate) configured_noise: Vector,
    /// Floors of the adapted R's diagonal (SPEC §4.4).
    pub(crate) r_floor: Vector,
    /// Ceilings of the adapted R's diagonal.
    pub(crate) r_ceiling: Vector,
    /// Floors of the adapted Q rate's diagonal (ζ's: its fixed rate).
    pub(crate) q_floor: [Pack; N],
    /// Ceilings of the adapted Q rate's diagonal (ζ's: its fixed rate).
    pub(crate) q_ceiling: [Pack; N],
}

/// The filter state of each lane on N states that the fast path reads and
/// writes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FilterLanes<const N: usize> {
    /// x̂ = [r, β, u], or [r, β, u, ζ].
    pub(crate) state: [Pack; N],
    /// P.
    pub(crate) covariance: Square<N>,
    /// The current (adapted or nominal) Q rate.
    pub(crate) process_noise_rate: Square<N>,
    /// The current (adapted or nominal) R.
    pub(crate) measurement_noise: Symmetric,
    /// How long each channel has been set aside, s (SPEC §4.7).
    pub(crate) set_aside: Vector,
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

/// One fast step for every lane of a block (SPEC §4.1/4.3 predict and
/// update, §4.4 adaptation, §4.6 checks); commits the lanes that stayed on
/// the fast path.
#[inline(always)]
pub(super) fn step_lanes<I: Isa, const N: usize>(
    plan: &Plan,
    params: &ParamLanes<N>,
    lanes: &mut FilterLanes<N>,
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
    let prior_covariance: Square<N> =
        by_upper!(N, i, k => spread[i][k] + lanes.process_noise_rate[i][k] * input.dt);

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
    for v in posterior
        .state
        .iter()
        .chain(posterior.covariance.iter().flatten())
    {
        ok = ok & v.finite();
    }
    let (posterior_factor, posterior_ok) = cholesky(&posterior.covariance);
    ok = ok & posterior_ok;

    let mut adapting = Mask::splat(false);
    if let (Some(adaptation), Some(window)) = (&plan.adaptation, window) {
        // SPEC §4.4 (P34–P37): post-fit residual from points of the posterior.
        let points = Points::new(&posterior.state, &posterior_factor.lower);
        let images = measure_points(vehicle, &points, input.steer);
        let fitted = images.mean();
        let fitted_spread = images.centred(&fitted).measurement_spread();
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
                // SPEC §4.4 (P37): R = E^ε + P⁺_zz, its diagonal only if `diagonal_r`.
                let candidate: Symmetric = by_pair!(i, k => {
                    let index = sym_index(i, k);
                    if adaptation.diagonal_r && i != k {
                        Pack::zero()
                    } else {
                        residual_sum[index] / total + fitted_spread[index]
                    }
                });
                let (r, valid) = bounded(&full(&candidate), &params.r_floor, &params.r_ceiling);
                lanes.measurement_noise =
                    select_symmetric(estimated & valid, &upper(&r), &lanes.measurement_noise);
            }
            if adaptation.adapt_q {
                // SPEC §4.4 (P36): Q = K̄·E^v·K̄ᵀ, as a rate.
                let spread = full(&by_pair!(i, k => innovation_sum[sym_index(i, k)] / total));
                let q = product_transposed(&product(&posterior.gain, &spread), &posterior.gain);
                let candidate: Square<N> =
                    by_upper!(N, i, k => (q[i][k] / input.dt + q[k][i] / input.dt) * Pack::splat(0.5));
                let (q, valid) = bounded(&candidate, &params.q_floor, &params.q_ceiling);
                lanes.process_noise_rate = select_matrix(estimated & valid, &q, &lanes.process_noise_rate);
            }
        }
    }

    if plan.correntropy.is_some() {
        // `CubatureFilter::set_aside_after` (SPEC §4.7); every channel is
        // present on the fast path.
        let threshold = Pack::splat(SET_ASIDE_INFLATION);
        let counted = by_index!(j => {
            let set_aside = posterior.inflations[j].ge(threshold);
            Pack::select(set_aside, lanes.set_aside[j] + input.dt, Pack::zero())
        });
        lanes.set_aside = select_vector(ok, &counted, &lanes.set_aside);
    }
    lanes.state = select_vector(ok, &posterior.state, &lanes.state);
    lanes.covariance = select_matrix(ok, &posterior.covariance, &lanes.covariance);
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
