//! The cubature Rauch–Tung–Striebel backward pass over one segment: from the
//! forward filter's filtered moments, the cubature prediction of SPEC §4.1
//! (P10–P14) is recomputed with its cross-covariance, and the smoothed
//! moments follow by Cholesky solves (no explicit inverse):
//!
//! ```text
//! X_i = x̂_k + chol(P_k)·ξ_i,   X*_i = F(X_i, w_k, dt_{k+1})
//! x⁻ = mean X*_i,   P⁻ = (1/2n)Σ(X*_i − x⁻)(X*_i − x⁻)ᵀ + Q_{k+1}
//! C  = (1/2n)Σ(X_i − x̂_k)(X*_i − x⁻)ᵀ,   G = C·P⁻⁻¹ (Cholesky solve)
//! x̂ˢ_k = x̂_k + G(x̂ˢ_{k+1} − x⁻),   Pˢ_k = P_k + G(Pˢ_{k+1} − P⁻)Gᵀ
//! ```

use nalgebra::SMatrix;

use super::{Moments, SmootherError, Transition};
use crate::filter::CubaturePoints;
use crate::linalg::{right_cholesky_solve, robust_cholesky, symmetrised};
use crate::model::Model;

/// The cubature RTS smoother on one segment. `filtered[k]` are the forward
/// filter's moments after sample k (the first is the segment's prior);
/// `transitions[k]` is the step from node k to node k + 1, so
/// `transitions.len() + 1 == filtered.len()`. `offset` is the sample index
/// of node 0, for error messages. Returns the smoothed moments per node.
pub fn smooth_segment<Mo: Model<N, M>, const N: usize, const M: usize>(
    model: &Mo,
    filtered: &[Moments<N>],
    transitions: &[Transition<Mo::Input, N>],
    offset: usize,
) -> Result<Vec<Moments<N>>, SmootherError> {
    debug_assert_eq!(transitions.len() + 1, filtered.len());
    let mut smoothed = filtered.to_vec();
    for k in (0..filtered.len().saturating_sub(1)).rev() {
        let transition = &transitions[k];
        let current = &filtered[k];
        let covariance_error = || SmootherError::Covariance { index: offset + k };
        let factor = robust_cholesky(&current.covariance)
            .ok_or_else(covariance_error)?
            .lower;
        let points = CubaturePoints::new(&current.mean, &factor);
        let images = points.map(|x| model.transition(x, &transition.input, transition.dt));
        let predicted_mean = images.mean();
        let deviations = images.centred(&predicted_mean);
        let predicted_covariance = symmetrised(&(deviations.cross(&deviations) + transition.process_noise));
        let cross_covariance: SMatrix<f64, N, N> = points.deviations(&current.mean).cross(&deviations);
        let predicted_factor = robust_cholesky(&predicted_covariance).ok_or_else(covariance_error)?;
        let gain = right_cholesky_solve(&predicted_factor.lower, &cross_covariance);
        let next = smoothed[k + 1];
        let mean = current.mean + gain * (next.mean - predicted_mean);
        let covariance = symmetrised(
            &(current.covariance + gain * (next.covariance - predicted_covariance) * gain.transpose()),
        );
        smoothed[k] = Moments { mean, covariance };
    }
    Ok(smoothed)
}
