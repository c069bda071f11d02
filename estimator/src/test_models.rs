//! What the models' unit tests share (`vehicle`, `augmented`, `bias`): the
//! single-track variants every model is checked on, and the central finite
//! differences their analytic Jacobians (SPEC §1.3) are checked against.

use nalgebra::{SMatrix, SVector};

use crate::tyre::TyreModel;
use crate::vehicle::{SingleTrack, VehicleParams};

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
