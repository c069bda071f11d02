//! The single track with a lateral-accelerometer bias state (SPEC §1.7):
//! the state `x = [r, β, u, b_y]` adds an offset b_y (m/s²) of the a_y
//! channel, a random walk the filter estimates with the other states. The
//! vehicle's dynamics are [`SingleTrack`]'s; only the measured a_y changes,
//! to the model's reading plus b_y.

use nalgebra::{SMatrix, Vector3};
use serde::{Deserialize, Serialize};

use crate::augmented::{vehicle_state, AugmentedMatrix, AugmentedVector, AUGMENTED_STATES};
use crate::model::Model;
use crate::vehicle::{Controls, SingleTrack, CHANNELS, LATERAL_ACCELERATION, STATES};

/// Index of the a_y bias b_y in the state `[r, β, u, b_y]`.
pub const AY_BIAS: usize = 3;

/// Q rate of b_y, (m/s²)²/s (SPEC §1.7): a walk of 0.0032 m/s² per √s,
/// 0.1 m/s² (10 mg) in about 17 minutes, the bias drift of an automotive
/// MEMS accelerometer warming up by 20 K at 0.5 mg/K. Slow next to a
/// manoeuvre, so that the bias cannot follow what the model gets wrong in
/// a corner.
pub const AY_BIAS_PROCESS_NOISE: f64 = 1e-5;

/// Prior variance of b_y, (m/s²)² (SPEC §1.7): σ = 0.3 m/s², the gravity a
/// sensor mounted 1.75° off level leaks (and an automotive MEMS sensor's
/// zero-g offset, tens of mg, inside it), with prior mean 0.
pub const AY_BIAS_INITIAL_VARIANCE: f64 = 0.09;

/// The single track with the a_y bias state (SPEC §1.7): the [`Model`] of
/// the `augment = "ay-bias"` trackers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BiasedSingleTrack {
    base: SingleTrack,
}

impl BiasedSingleTrack {
    /// The biased model of `base` (its parameters, tyres, discretisation).
    pub fn new(base: SingleTrack) -> Self {
        Self { base }
    }

    /// The three-state model it extends.
    pub fn base(&self) -> &SingleTrack {
        &self.base
    }

    /// `[x, b_y]`.
    fn with_bias(state: Vector3<f64>, bias: f64) -> AugmentedVector {
        AugmentedVector::new(state[0], state[1], state[2], bias)
    }
}

impl Model<AUGMENTED_STATES, CHANNELS> for BiasedSingleTrack {
    type Input = Controls;

    /// [`SingleTrack`]'s transition of `[r, β, u]` (the same numbers bit
    /// for bit), with `ḃ_y = 0`: its random walk is the filter's process
    /// noise.
    #[inline]
    fn transition(&self, state: &AugmentedVector, input: &Controls, dt: f64) -> AugmentedVector {
        let next = self.base.transition(&vehicle_state(state), input, dt);
        Self::with_bias(next, state[AY_BIAS])
    }

    /// `h(x, w) = [r, a_y,meas + b_y, u]`, with the roll term of SPEC §1.5
    /// in the reading before the sensor's offset.
    #[inline]
    fn measure(&self, state: &AugmentedVector, input: &Controls) -> Vector3<f64> {
        let mut reading = self.base.measure(&vehicle_state(state), input);
        reading[LATERAL_ACCELERATION] += state[AY_BIAS];
        reading
    }

    /// `blockdiag(∂F/∂[r, β, u], 1)`.
    fn transition_jacobian(&self, state: &AugmentedVector, input: &Controls, dt: f64) -> AugmentedMatrix {
        let base = self.base.transition_jacobian(&vehicle_state(state), input, dt);
        let mut jacobian = AugmentedMatrix::identity();
        jacobian.fixed_view_mut::<STATES, STATES>(0, 0).copy_from(&base);
        jacobian
    }

    /// [`SingleTrack`]'s `∂h/∂[r, β, u]` with the b_y column `[0, 1, 0]`.
    fn measurement_jacobian(
        &self,
        state: &AugmentedVector,
        input: &Controls,
    ) -> SMatrix<f64, CHANNELS, AUGMENTED_STATES> {
        let base = self.base.measurement_jacobian(&vehicle_state(state), input);
        let mut jacobian = SMatrix::<f64, CHANNELS, AUGMENTED_STATES>::zeros();
        jacobian.fixed_view_mut::<CHANNELS, STATES>(0, 0).copy_from(&base);
        jacobian[(LATERAL_ACCELERATION, AY_BIAS)] = 1.0;
        jacobian
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_models::{check_augmented_jacobians, model_variants};

    #[test]
    fn zero_bias_is_the_single_track_and_a_bias_adds_to_a_y_only() {
        let w = Controls { steer: 0.03, ax: 0.4 };
        for base in model_variants() {
            let model = BiasedSingleTrack::new(base);
            for x in [Vector3::new(0.3, 0.02, 15.0), Vector3::new(0.6, 0.2, 12.0)] {
                for bias in [0.0, -0.4] {
                    let biased = BiasedSingleTrack::with_bias(x, bias);
                    let next = model.transition(&biased, &w, 0.07);
                    assert_eq!(vehicle_state(&next), base.transition(&x, &w, 0.07));
                    assert_eq!(next[AY_BIAS], bias, "the bias is a random walk: no drift");
                    let plain = base.measure(&x, &w);
                    let reading = model.measure(&biased, &w);
                    assert_eq!((reading[0], reading[2]), (plain[0], plain[2]));
                    assert_eq!(reading[1], plain[1] + bias);
                }
            }
        }
    }

    #[test]
    fn analytic_jacobians_match_finite_differences() {
        for jacobian in check_augmented_jacobians(BiasedSingleTrack::new) {
            assert_eq!(jacobian[(LATERAL_ACCELERATION, AY_BIAS)], 1.0);
        }
    }
}
