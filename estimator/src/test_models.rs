//! What the models' unit tests share (`vehicle`, `augmented`, `bias`): the
//! single-track variants every model is checked on, and the central finite
//! differences their analytic Jacobians (SPEC §1.3) are checked against,
//! and that check for the four-state models.

use nalgebra::{SMatrix, SVector};

use crate::augmented::{AugmentedVector, AUGMENTED_STATES};
use crate::model::Model;
use crate::tyre::TyreModel;
use crate::vehicle::{Controls, Integrator, SingleTrack, VehicleParams, CHANNELS};

/// The paper's model, the Fiala tyre on a wet road, and the Fiala tyre
/// with a roll term.
pub fn model_variants() -> [SingleTrack; 3] {
    let linear = VehicleParams::linear();
    let fiala = VehicleParams {
        tyre: TyreModel::Fiala,
        friction: 0.6,
        ..linear
    };
    let rolling = VehicleParams {
        roll_gradient: 0.009,
        ..fiala
    };
    [linear, fiala, rolling].map(SingleTrack::new)
}

/// The Jacobian of `g` at `x` by central differences, each step relative
/// to its coordinate (at least 1e-9).
pub fn numeric_jacobian<const R: usize, const C: usize>(
    g: impl Fn(&SVector<f64, C>) -> SVector<f64, R>,
    x: &SVector<f64, C>,
) -> SMatrix<f64, R, C> {
    let mut j = SMatrix::<f64, R, C>::zeros();
    for c in 0..C {
        let step = 1e-6 * x[c].abs().max(1e-3);
        let (mut up, mut down) = (*x, *x);
        up[c] += step;
        down[c] -= step;
        j.set_column(c, &((g(&up) - g(&down)) / (2.0 * step)));
    }
    j
}

/// Checks `model`'s analytic Jacobians (SPEC §1.3) against
/// [`numeric_jacobian`] at each of `states`, for steps of 0.01 s and
/// 0.07 s; returns the measurement Jacobians, in the order of `states`.
pub fn check_jacobians_at<const N: usize, M>(
    model: &M,
    states: &[SVector<f64, N>],
) -> Vec<SMatrix<f64, CHANNELS, N>>
where
    M: Model<N, CHANNELS, Input = Controls>,
{
    let w = Controls { steer: 0.02, ax: 0.5 };
    let mut measurement_jacobians = Vec::new();
    for x in states {
        for dt in [0.01, 0.07] {
            let analytic = model.transition_jacobian(x, &w, dt);
            let numeric = numeric_jacobian(|s| model.transition(s, &w, dt), x);
            assert!((analytic - numeric).abs().max() < 1e-5, "{analytic} vs {numeric}");
        }
        let analytic = model.measurement_jacobian(x, &w);
        let numeric = numeric_jacobian(|s| model.measure(s, &w), x);
        assert!(
            (analytic - numeric).abs().max() < 1e-3 * numeric.abs().max(),
            "{analytic} vs {numeric}"
        );
        measurement_jacobians.push(analytic);
    }
    measurement_jacobians
}

/// Checks a four-state model's analytic Jacobians with
/// [`check_jacobians_at`] on every variant of [`model_variants`] and both
/// integrators, at states of small and large slip with the fourth state at
/// zero and away from it; returns every measurement Jacobian checked.
pub fn check_augmented_jacobians<M>(
    make: impl Fn(SingleTrack) -> M,
) -> Vec<SMatrix<f64, CHANNELS, AUGMENTED_STATES>>
where
    M: Model<AUGMENTED_STATES, CHANNELS, Input = Controls>,
{
    let states = [
        AugmentedVector::new(0.3, 0.02, 15.0, 0.0),
        AugmentedVector::new(0.3, 0.11, 15.0, 0.3),
        AugmentedVector::new(0.6, 0.25, 12.0, -0.4),
        AugmentedVector::new(-0.1, -0.05, 3.0, 0.2),
    ];
    let mut measurement_jacobians = Vec::new();
    for base in model_variants() {
        for integrator in [Integrator::Euler, Integrator::Rk4] {
            let model = make(base.with_discretisation(0.02, 1.0, integrator));
            measurement_jacobians.extend(check_jacobians_at(&model, &states));
        }
    }
    measurement_jacobians
}
