//! The lanes' counterpart of the measurement updates of `cubature.rs`: the
//! cubature Kalman update (SPEC §4.1) and the iterated maximum-correntropy
//! update (SPEC §4.3) in covariance form, for every lane of a block, on N =
//! 3 or 4 states and the three channels.
//!
//! `exp` of the kernel is the scalar `f64` function, called lane by lane.

// The loops index by row and column, in the scalar code's order, on purpose.
#![allow(clippy::needless_range_loop)]

use super::filter::Points;
use super::lane::{
    add, apply, by_index, by_pair, by_upper, full, norm_squared, product, product_transposed, select_matrix,
    select_symmetric, select_vector, subtract, sym_index, Matrix, Rows, Square, Symmetric, Vector,
};
use super::linalg::{cholesky, cholesky_solve, mahalanobis_squared, right_solve, solve_lower};
use super::pack::{Mask, Pack, WIDTH};
use super::step::{ParamLanes, StepLanes};
use super::vehicle::{measure_points, VehicleLanes};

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

/// The kernel inflation λ of SPEC §4.3 step 3, lane by lane, from the
/// exponent and clamped. For an exponent ≤ 0, exp ≤ 1 ≤ λ_min, so the clamp
/// gives λ_min without calling `exp`.
#[inline(always)]
pub(super) fn inflation<const N: usize>(exponent: Pack, params: &ParamLanes<N>) -> Pack {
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
pub(super) struct Posterior<const N: usize> {
    /// x̂⁺.
    pub(super) state: [Pack; N],
    /// P⁺.
    pub(super) covariance: Square<N>,
    /// The final gain K̄ (for SPEC §4.4, P36).
    pub(super) gain: Rows<N, 3>,
    /// The first-iteration innovation v_k, SPEC §4.4 (P34).
    pub(super) innovation: Vector,
    /// The final kernel value L_r (the adaptation weight ω).
    pub(super) weight: Pack,
    /// NIS of the prediction.
    pub(super) nis: Pack,
    /// Gauss–Newton iterations per lane.
    pub(super) iterations: [u8; WIDTH],
    /// The largest inflation λ.
    pub(super) inflation: Pack,
    /// Each channel's inflation λ_j of the last iteration (SPEC §4.7).
    pub(super) inflations: Vector,
    /// d_r² of the first iteration (for the kernel history).
    pub(super) first_distance_squared: Pack,
    /// Lanes whose update stayed on the fast path.
    pub(super) ok: Mask,
}

/// `CubatureFilter::kalman_covariance` (SPEC §4.1, P15–P19).
#[inline(always)]
pub(super) fn kalman_update<const N: usize>(
    vehicle: &VehicleLanes,
    prior: &[Pack; N],
    prior_covariance: &Square<N>,
    noise: &Symmetric,
    input: &StepLanes,
) -> Posterior<N> {
    let (factor, mut ok) = cholesky(prior_covariance);
    let points = Points::new(prior, &factor.lower);
    let images = measure_points(vehicle, &points, input.steer);
    let predicted = images.mean();
    let z_dev = images.centred(&predicted);
    let x_dev = points.centred(prior);
    let z_spread = z_dev.measurement_spread();
    let innovation_covariance: Symmetric =
        by_pair!(i, k => z_spread[sym_index(i, k)] + noise[sym_index(i, k)]);
    let cross_covariance = x_dev.cross(&z_dev);
    let innovation = subtract(&input.measured, &predicted);
    let (innovation_factor, factor_ok) = cholesky(&full(&innovation_covariance));
    ok = ok & factor_ok;
    let gain = right_solve(&innovation_factor, &cross_covariance);
    let shrink = product_transposed(&product(&gain, &full(&innovation_covariance)), &gain);
    let covariance = by_upper!(N, i, k => {
        let upper = prior_covariance[i][k] - shrink[i][k];
        let lower = prior_covariance[k][i] - shrink[k][i];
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
        inflations: [Pack::splat(1.0); 3],
        first_distance_squared: Pack::zero(),
        ok,
    }
}

/// `CubatureFilter::correntropy` in covariance form (SPEC §4.3, P20–P33):
/// every lane iterates until its own convergence or J; a converged lane's
/// results are frozen while the others go on.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn correntropy_update<const N: usize>(
    plan: &CorrentropyPlan,
    weighted: bool,
    params: &ParamLanes<N>,
    prior: &[Pack; N],
    prior_covariance: &Square<N>,
    nominal_noise: &Symmetric,
    input: &StepLanes,
) -> Posterior<N> {
    let vehicle = &params.vehicle;
    let (factor, mut ok) = cholesky(prior_covariance);
    let (noise_factor, noise_ok) = cholesky(&full(nominal_noise));
    ok = ok & noise_ok;
    let two_sigma_squared = input.two_sigma_squared;

    let zero_matrix: Matrix = [[Pack::zero(); 3]; 3];
    let zero_gain: Rows<N, 3> = [[Pack::zero(); 3]; N];
    let mut iterate = *prior;
    let mut running = input.fast;
    let mut first_innovation = [Pack::zero(); 3];
    let mut first_distance_squared = Pack::zero();
    let mut nis = Pack::zero();
    let mut iterations = [0u8; WIDTH];
    let mut gain = zero_gain;
    let mut cross_covariance = zero_gain;
    let mut spread_measurement: Symmetric = [Pack::zero(); 6];
    let mut last_distance_squared = Pack::zero();
    let mut largest_inflation = Pack::splat(1.0);
    let mut inflations = [Pack::splat(1.0); 3];
    for it in 1..=plan.max_iterations {
        // Step 1: points around the iterate, P⁰_zz (no R), P_xz, H.
        let points = Points::new(&iterate, &factor.lower);
        let images = measure_points(vehicle, &points, input.steer);
        let predicted = images.mean();
        let z_dev = images.centred(&predicted);
        let x_dev = points.centred(&iterate);
        let spread = z_dev.measurement_spread();
        let cross = x_dev.cross(&z_dev);
        // H = (P⁻⁻¹·P_xz)ᵀ: row c of H solves column c of P_xz.
        let pseudo_observation: Rows<3, N> = by_index!(c => {
            let mut column = [Pack::zero(); N];
            for (i, entry) in column.iter_mut().enumerate() {
                *entry = cross[i][c];
            }
            cholesky_solve(&factor, &column)
        });
        let innovation = subtract(&input.measured, &predicted);

        // Step 2: kernel distances at the iterate.
        let whitened = solve_lower(&noise_factor, &innovation);
        let distance_squared = norm_squared(&whitened);
        let prior_distance_squared = mahalanobis_squared(&factor, &subtract(&iterate, prior));

        // Step 3: the inflation λ, joint or per channel, capped by the
        // channel's own agreement with the model, and λ_min for a channel
        // that agrees (SPEC §4.7).
        let mut scale = if plan.per_channel {
            by_index!(j => {
                let own = whitened[j] * whitened[j];
                inflation((own - prior_distance_squared) / two_sigma_squared, params)
            })
        } else {
            let lambda = inflation(
                (distance_squared - prior_distance_squared) / two_sigma_squared,
                params,
            );
            [lambda; 3]
        };
        let mut largest = Pack::splat(1.0);
        for j in 0..3 {
            let predicted_variance = spread[sym_index(j, j)] + params.configured_noise[j];
            let agreement = innovation[j] * innovation[j] / predicted_variance;
            let disagrees = agreement.gt(params.agreement_gate);
            let own = inflation((agreement - prior_distance_squared) / two_sigma_squared, params);
            scale[j] = Pack::select(disagrees, scale[j].min(own), params.lambda_min);
            largest = largest.max(scale[j]);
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
            let (nominal_factor, nominal_ok) = cholesky(&full(&nominal));
            ok = ok & nominal_ok;
            nis = mahalanobis_squared(&nominal_factor, &innovation);
        }

        // Step 4: K̄ = P_xz·(P⁰_zz + λR)⁻¹.
        let noise_part = product_transposed(&inflated, &inflated);
        let total: Symmetric = by_pair!(i, k => spread[sym_index(i, k)] + noise_part[i][k]);
        let (total_factor, total_ok) = cholesky(&full(&total));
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
        inflations = select_vector(running, &scale, &inflations);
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
    let gain_cross = product_transposed(&gain, &cross_covariance);
    let measurement_total =
        full(&by_pair!(i, k => spread_measurement[sym_index(i, k)] + nominal_noise[sym_index(i, k)]));
    let noise_term = product_transposed(&product(&gain, &measurement_total), &gain);
    let covariance = by_upper!(N, i, k => {
        let upper = prior_covariance[i][k] - gain_cross[i][k] - gain_cross[k][i] + noise_term[i][k];
        let lower = prior_covariance[k][i] - gain_cross[k][i] - gain_cross[i][k] + noise_term[k][i];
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
        inflations,
        first_distance_squared,
        ok: ok & first_distance_squared.finite(),
    }
}
