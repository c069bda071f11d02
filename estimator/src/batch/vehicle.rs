//! The lanes' counterpart of `vehicle.rs`: the single-track model's numbers
//! per lane and its transition (with Euler sub-steps) and measurement
//! functions (SPEC §1–2, P1–P4).
//!
//! `tan` is the scalar `f64` function, called lane by lane.

use super::filter::Points;
use super::lane::{by_index, select_vector, Vector, ONE};
use super::pack::{Mask, Pack};
use super::step::StepLanes;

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

/// `SingleTrack::derivative`, SPEC §1.2 (P1)–(P3), given `tan β` of `x`.
#[inline(always)]
pub(super) fn derivative(
    vehicle: &VehicleLanes,
    x: &Vector,
    tan_beta: Pack,
    steer: Pack,
    ax: Pack,
) -> Vector {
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
pub(super) fn transition(vehicle: &VehicleLanes, points: &Points, input: &StepLanes) -> Points {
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
pub(super) fn substep(
    vehicle: &VehicleLanes,
    x: &Vector,
    tan_beta: Pack,
    input: &StepLanes,
    s: u32,
) -> Vector {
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
pub(super) fn measure(vehicle: &VehicleLanes, x: &Vector, steer: Pack) -> Vector {
    let inverse_speed = Pack::splat(ONE) / x[2].max(vehicle.min_speed);
    let (r, beta) = (x[0], x[1]);
    let front = vehicle.negative_cornering_front * (beta + vehicle.cg_to_front * r * inverse_speed - steer);
    let rear = vehicle.negative_cornering_rear * (beta - vehicle.cg_to_rear * r * inverse_speed);
    [r, (front + rear) * vehicle.inverse_mass, x[2]]
}
