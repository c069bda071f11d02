//! The state-space model interface that every filter is written against, and
//! a linear-Gaussian model used to check the filters against the exact
//! Kalman filter (SPEC §4.9 reductions).
//!
//! A model fixes its state dimension `N` and measurement dimension `M` at
//! compile time, so a filter for one model cannot be handed another's
//! matrices: a dimension error is a type error.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// A discrete-time state-space model `x_k = F(x_{k−1}, w, dt)`,
/// `z_k = h(x_k, w_k)` with `N` states and `M` measurement channels.
///
/// `F` is the whole discrete transition over `dt`, sub-steps included
/// (SPEC §1), so that a filter propagates cubature points with one call.
pub trait Model<const N: usize, const M: usize> {
    /// The known inputs of one sample (for the vehicle: steering and
    /// longitudinal acceleration).
    type Input: Copy;

    /// The discrete transition `F(x, w, dt)` over `dt` seconds.
    fn transition(&self, state: &SVector<f64, N>, input: &Self::Input, dt: f64) -> SVector<f64, N>;

    /// The measurement function `h(x, w)`.
    fn measure(&self, state: &SVector<f64, N>, input: &Self::Input) -> SVector<f64, M>;

    /// `∂F/∂x` at `state`, for the EKF.
    fn transition_jacobian(
        &self,
        state: &SVector<f64, N>,
        input: &Self::Input,
        dt: f64,
    ) -> SMatrix<f64, N, N>;

    /// `∂h/∂x` at `state`, for the EKF.
    fn measurement_jacobian(&self, state: &SVector<f64, N>, input: &Self::Input) -> SMatrix<f64, M, N>;
}

/// A linear model `x_k = (I + dt·A)·x_{k−1} + dt·B·w`, `z_k = H·x_k`: on it,
/// with Gaussian noise, the cubature rules are exact and the CKF must equal
/// the Kalman filter (SPEC §4.9 reductions; the tests use it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearModel<const N: usize, const M: usize> {
    /// Continuous-time system matrix `A`.
    pub system: SMatrix<f64, N, N>,
    /// Input matrix `B` for a scalar input.
    pub input: SVector<f64, N>,
    /// Measurement matrix `H`.
    pub observation: SMatrix<f64, M, N>,
}

impl<const N: usize, const M: usize> LinearModel<N, M> {
    /// The discrete transition matrix `I + dt·A`.
    pub fn transition_matrix(&self, dt: f64) -> SMatrix<f64, N, N> {
        SMatrix::<f64, N, N>::identity() + self.system * dt
    }
}

impl<const N: usize, const M: usize> Model<N, M> for LinearModel<N, M> {
    type Input = f64;

    fn transition(&self, state: &SVector<f64, N>, input: &f64, dt: f64) -> SVector<f64, N> {
        self.transition_matrix(dt) * state + self.input * (dt * input)
    }

    fn measure(&self, state: &SVector<f64, N>, _input: &f64) -> SVector<f64, M> {
        self.observation * state
    }

    fn transition_jacobian(&self, _state: &SVector<f64, N>, _input: &f64, dt: f64) -> SMatrix<f64, N, N> {
        self.transition_matrix(dt)
    }

    fn measurement_jacobian(&self, _state: &SVector<f64, N>, _input: &f64) -> SMatrix<f64, M, N> {
        self.observation
    }
}
