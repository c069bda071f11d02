//! The lanes' counterpart of `vehicle.rs`, `augmented.rs` and `tyre.rs`:
//! the single-track model's numbers per lane and its transition (with Euler
//! sub-steps) and measurement functions (SPEC §1–2, P1–P4), with each lane's
//! tyre law — linear, or the Fiala tyre saturating at μ·F_z (SPEC §1.4) —
//! and roll term (SPEC §1.5), on the three states `[r, β, u]` or on the four
//! of the stiffness-scale model `[r, β, u, ζ]` (SPEC §1.6: both axles fed
//! the slips scaled by `e^ζ`, ζ held to ±`MAX_LOG_SCALE`, `ζ̇ = 0`).
//!
//! `tan`, `exp`, `sin` and `cos` are the scalar `f64` functions, called
//! lane by lane.

use super::filter::Points;
use super::lane::{select_vector, Vector, ONE};
use super::pack::{Mask, Pack, WIDTH};
use super::step::StepLanes;
use crate::augmented::{AUGMENTED_STATES, LOG_STIFFNESS_SCALE, MAX_LOG_SCALE};
use crate::tyre::{AxleTyre, TyreModel, GRAVITY};
use crate::vehicle::SingleTrack;

/// The vehicle model's numbers per lane (SPEC §1), as `SingleTrack` holds
/// them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct VehicleLanes {
    /// a, CG to front axle, m.
    pub(crate) cg_to_front: Pack,
    /// b, CG to rear axle, m.
    pub(crate) cg_to_rear: Pack,
    /// 1/m, as `SingleTrack` computes it.
    pub(crate) inverse_mass: Pack,
    /// 1/I_z, as `SingleTrack` computes it.
    pub(crate) inverse_yaw_inertia: Pack,
    /// The speed guard u_min.
    pub(crate) min_speed: Pack,
    /// The front axle's tyre law.
    pub(crate) front: AxleLanes,
    /// The rear axle's tyre law.
    pub(crate) rear: AxleLanes,
    /// Lanes with the Fiala tyre (the others are linear).
    pub(crate) fiala: Mask,
    /// Whether any lane has the Fiala tyre: without, the force law is the
    /// linear one alone.
    pub(crate) any_fiala: bool,
    /// The roll gradient k_φ, rad per m/s² (0: no roll term).
    pub(crate) roll_gradient: Pack,
    /// Whether any lane has a roll term.
    pub(crate) any_roll: bool,
}

/// One axle's `AxleTyre` per lane (SPEC §1.4).
#[derive(Clone, Copy, Debug)]
pub(crate) struct AxleLanes {
    /// −C, the paper's k₁ or k₂, N/rad.
    pub(crate) negative_stiffness: Pack,
    /// `1/α_sl = C/(3·μ·F_z)`, as `AxleTyre` computes it.
    pub(crate) inverse_sliding_slip: Pack,
    /// −μ·F_z, N.
    pub(crate) negative_peak_force: Pack,
}

impl AxleLanes {
    /// Sets lane `lane` to `tyre`.
    fn set(&mut self, lane: usize, tyre: &AxleTyre) {
        self.negative_stiffness.0[lane] = -tyre.stiffness();
        self.inverse_sliding_slip.0[lane] = tyre.inverse_sliding_slip();
        self.negative_peak_force.0[lane] = -tyre.peak_force();
    }

    /// `AxleTyre::force` of each lane's slip angle α: `−C·α` for a linear
    /// lane; for a Fiala lane `−C·α·(1 − ρ + ρ²/3)` with `ρ = |α|/α_sl`
    /// while ρ < 1, else `−μ·F_z·sign(α)` (SPEC §1.4).
    #[inline(always)]
    fn force(&self, slip: Pack, fiala: Mask, any_fiala: bool) -> Pack {
        // `-C * α` of the scalar code is `(−C)·α`.
        let linear = self.negative_stiffness * slip;
        if !any_fiala {
            return linear;
        }
        let ratio = slip.abs() * self.inverse_sliding_slip;
        let unsaturated = linear * (Pack::splat(1.0) - ratio + ratio * ratio / Pack::splat(3.0));
        let saturated = self.negative_peak_force * slip.signum();
        let brush = Pack::select(ratio.lt(Pack::splat(1.0)), unsaturated, saturated);
        Pack::select(fiala, brush, linear)
    }
}

impl VehicleLanes {
    /// Every lane set to `model` with the speed guard `min_speed`.
    pub(crate) fn splat(model: &SingleTrack, min_speed: f64) -> Self {
        let axle = AxleLanes {
            negative_stiffness: Pack::zero(),
            inverse_sliding_slip: Pack::zero(),
            negative_peak_force: Pack::zero(),
        };
        let mut lanes = Self {
            cg_to_front: Pack::zero(),
            cg_to_rear: Pack::zero(),
            inverse_mass: Pack::zero(),
            inverse_yaw_inertia: Pack::zero(),
            min_speed: Pack::zero(),
            front: axle,
            rear: axle,
            fiala: Mask::splat(false),
            any_fiala: false,
            roll_gradient: Pack::zero(),
            any_roll: false,
        };
        for lane in 0..WIDTH {
            lanes.set(lane, model, min_speed);
        }
        lanes
    }

    /// Sets lane `lane` to `model` with the speed guard `min_speed`.
    pub(crate) fn set(&mut self, lane: usize, model: &SingleTrack, min_speed: f64) {
        let p = model.params();
        self.cg_to_front.0[lane] = p.cg_to_front;
        self.cg_to_rear.0[lane] = p.cg_to_rear;
        self.inverse_mass.0[lane] = 1.0 / p.mass;
        self.inverse_yaw_inertia.0[lane] = 1.0 / p.yaw_inertia;
        self.min_speed.0[lane] = min_speed;
        let (front, rear) = model.tyres();
        self.front.set(lane, front);
        self.rear.set(lane, rear);
        self.fiala.set(lane, p.tyre == TyreModel::Fiala);
        self.roll_gradient.0[lane] = p.roll_gradient;
        // A lane out of the kernel may keep these set: that costs time only.
        self.any_fiala = self.fiala.any();
        self.any_roll = self.roll_gradient.0.iter().any(|k| *k != 0.0);
    }

    /// The guarded speed u_eff: `SingleTrack`'s `max(u, u_min)` on three
    /// states, `AugmentedSingleTrack::guarded_speed` (u_min where
    /// `u ≤ u_min`) on four.
    #[inline(always)]
    fn guarded_speed<const N: usize>(&self, speed: Pack) -> Pack {
        if N == AUGMENTED_STATES {
            Pack::select(speed.le(self.min_speed), self.min_speed, speed)
        } else {
            speed.max(self.min_speed)
        }
    }

    /// The axle forces `(F_yf, F_yr)` at the state `x`, `1/u_eff` and
    /// steering `steer` (SPEC §1, §1.4), as `SingleTrack::lateral_forces`;
    /// on four states with the slips scaled by `s = e^ζ` (SPEC §1.6), as
    /// `AugmentedSingleTrack::axle_forces`.
    #[inline(always)]
    fn lateral_forces<const N: usize>(
        &self,
        x: &[Pack; N],
        inverse_speed: Pack,
        steer: Pack,
    ) -> (Pack, Pack) {
        let (r, beta) = (x[0], x[1]);
        let mut slip_front = beta + self.cg_to_front * r * inverse_speed - steer;
        let mut slip_rear = beta - self.cg_to_rear * r * inverse_speed;
        if N == AUGMENTED_STATES {
            let held = x[LOG_STIFFNESS_SCALE.min(N - 1)].map(|z| z.clamp(-MAX_LOG_SCALE, MAX_LOG_SCALE));
            let scale = held.exp();
            slip_front = scale * slip_front;
            slip_rear = scale * slip_rear;
        }
        (
            self.front.force(slip_front, self.fiala, self.any_fiala),
            self.rear.force(slip_rear, self.fiala, self.any_fiala),
        )
    }

    /// `SingleTrack::accelerometer_reading`: `a_y·cos φ + g·sin φ` with
    /// `φ = k_φ·a_y` in the lanes with a roll term, `a_y` in the others
    /// (SPEC §1.5).
    #[inline(always)]
    fn accelerometer_reading(&self, lateral: Pack) -> Pack {
        if !self.any_roll {
            return lateral;
        }
        let mut out = lateral.0;
        for (value, gradient) in out.iter_mut().zip(self.roll_gradient.0) {
            if gradient != 0.0 {
                let (sin, cos) = (gradient * *value).sin_cos();
                *value = *value * cos + GRAVITY * sin;
            }
        }
        Pack(out)
    }
}

/// `SingleTrack::derivative` (`AugmentedSingleTrack::derivative` on four
/// states, whose ζ̇ is 0), SPEC §1.2 (P1)–(P3), given `tan β` of `x`.
#[inline(always)]
pub(super) fn derivative<const N: usize>(
    vehicle: &VehicleLanes,
    x: &[Pack; N],
    tan_beta: Pack,
    steer: Pack,
    ax: Pack,
) -> [Pack; N] {
    let u = vehicle.guarded_speed::<N>(x[2]);
    let inverse_speed = Pack::splat(ONE) / u;
    let r = x[0];
    let (front, rear) = vehicle.lateral_forces(x, inverse_speed, steer);
    let lateral_speed = u * tan_beta;
    let mut d = [Pack::zero(); N];
    d[0] = (vehicle.cg_to_front * front - vehicle.cg_to_rear * rear) * vehicle.inverse_yaw_inertia;
    d[1] = (front + rear) * inverse_speed * vehicle.inverse_mass - r;
    d[2] = ax + lateral_speed * r;
    d
}

/// The model's transition of every cubature point, with Euler sub-steps
/// (SPEC §1).
///
/// The factor is lower triangular, so the points of the third and later
/// pairs keep the mean's β exactly: on the first sub-step their `tan β` is
/// one call.
#[inline(always)]
pub(super) fn transition<const N: usize>(
    vehicle: &VehicleLanes,
    points: &Points<N, N>,
    input: &StepLanes,
) -> Points<N, N> {
    let shared = points.plus[2][1].tan();
    let mut images = *points;
    for s in 0..input.most_substeps {
        let current = images;
        for j in 0..N {
            let (p, m) = (&current.plus[j], &current.minus[j]);
            let (tan_plus, tan_minus) = if s == 0 && j >= 2 {
                (shared, shared)
            } else {
                (p[1].tan(), m[1].tan())
            };
            images.plus[j] = substep(vehicle, p, tan_plus, input, s);
            images.minus[j] = substep(vehicle, m, tan_minus, input, s);
        }
    }
    images
}

/// Euler sub-step `s` of one point, `x + dt_s·f(x, w)`, for the lanes that
/// have that many sub-steps.
#[inline(always)]
pub(super) fn substep<const N: usize>(
    vehicle: &VehicleLanes,
    x: &[Pack; N],
    tan_beta: Pack,
    input: &StepLanes,
    s: u32,
) -> [Pack; N] {
    let d = derivative(vehicle, x, tan_beta, input.previous_steer, input.previous_ax);
    let mut next = *x;
    for i in 0..N {
        // On four states ζ + 0·dt_s, as nalgebra adds the whole vector.
        next[i] = x[i] + d[i] * input.substep;
    }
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

/// `SingleTrack::measure` (`AugmentedSingleTrack::measure` on four
/// states): `h(x, w) = [r, a_y, u]` (SPEC §2, P4), a_y as the accelerometer
/// reads it (SPEC §1.5).
#[inline(always)]
pub(super) fn measure<const N: usize>(vehicle: &VehicleLanes, x: &[Pack; N], steer: Pack) -> Vector {
    let inverse_speed = Pack::splat(ONE) / vehicle.guarded_speed::<N>(x[2]);
    let (front, rear) = vehicle.lateral_forces(x, inverse_speed, steer);
    let lateral = (front + rear) * vehicle.inverse_mass;
    [x[0], vehicle.accelerometer_reading(lateral), x[2]]
}

/// [`measure`] of every cubature point.
#[inline(always)]
pub(super) fn measure_points<const N: usize>(
    vehicle: &VehicleLanes,
    points: &Points<N, N>,
    steer: Pack,
) -> Points<3, N> {
    let mut images = Points {
        plus: [[Pack::zero(); 3]; N],
        minus: [[Pack::zero(); 3]; N],
    };
    for j in 0..N {
        images.plus[j] = measure(vehicle, &points.plus[j], steer);
        images.minus[j] = measure(vehicle, &points.minus[j], steer);
    }
    images
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::model::Model;
    use crate::vehicle::{Controls, VehicleParams};

    /// Four lanes: linear, Fiala on a wet road, Fiala on a dry road with a
    /// roll term, linear with a roll term.
    fn models() -> [SingleTrack; WIDTH] {
        let linear = VehicleParams::default();
        let wet = VehicleParams {
            tyre: TyreModel::Fiala,
            friction: 0.4,
            mass: 1300.0,
            ..linear
        };
        let dry = VehicleParams {
            tyre: TyreModel::Fiala,
            friction: 1.0,
            roll_gradient: 0.008,
            cornering_front: 80_000.0,
            ..linear
        };
        let rolling = VehicleParams {
            roll_gradient: 0.01,
            ..linear
        };
        [linear, wet, dry, rolling].map(SingleTrack::new)
    }

    /// The lanes' dynamics and measurement equal `SingleTrack`'s bit for
    /// bit, lane by lane, from small slip to beyond the sliding slip of
    /// both axles, at either sign.
    #[test]
    fn lanes_equal_the_single_track_bit_for_bit() {
        let models = models();
        let mut vehicle = VehicleLanes::splat(&models[0], 1.0);
        for (lane, model) in models.iter().enumerate() {
            vehicle.set(lane, model, 1.0);
        }
        assert!(vehicle.any_fiala && vehicle.any_roll);
        let (mut unsaturated, mut saturated) = (0, 0);
        for (r, beta, u) in [
            (0.05, 0.002, 20.0),
            (0.3, 0.02, 15.0),
            (0.3, 0.11, 15.0),
            (-0.6, -0.25, 12.0),
            (0.9, 0.4, 25.0),
            (0.1, -0.05, 0.5),
        ] {
            for steer in [-0.3, -0.05, 0.0, 0.01, 0.12, 0.4] {
                let x = Vector3::new(r, beta, u);
                let controls = Controls { steer, ax: 0.4 };
                let lanes_x = [Pack::splat(r), Pack::splat(beta), Pack::splat(u)];
                let derivative = derivative(
                    &vehicle,
                    &lanes_x,
                    Pack::splat(beta.tan()),
                    Pack::splat(steer),
                    Pack::splat(controls.ax),
                );
                let measured = measure(&vehicle, &lanes_x, Pack::splat(steer));
                for (lane, model) in models.iter().enumerate() {
                    let expected = model.derivative(&x, &controls);
                    let got = Vector3::from_fn(|i, _| derivative[i].0[lane]);
                    assert_eq!(got, expected, "lane {lane}, x = {x:?}, δ = {steer}");
                    let expected = model.measure(&x, &controls);
                    let got = Vector3::from_fn(|i, _| measured[i].0[lane]);
                    assert_eq!(got, expected, "lane {lane}, x = {x:?}, δ = {steer}");
                }
                // Count the Fiala branches the front axle of the wet lane took.
                let slip = beta + 1.2 * r / u.max(1.0) - steer;
                if slip.abs() * vehicle.front.inverse_sliding_slip.0[1] < 1.0 {
                    unsaturated += 1;
                } else {
                    saturated += 1;
                }
            }
        }
        assert!(unsaturated > 5 && saturated > 5, "{unsaturated}, {saturated}");
    }

    /// On four states the lanes' dynamics and measurement equal
    /// `AugmentedSingleTrack`'s bit for bit (SPEC §1.6): scales below, at
    /// and above 1, ζ beyond the hold at either sign, −0, slips on both
    /// sides of the sliding slip, and speeds at and below the guard.
    #[test]
    fn augmented_lanes_equal_the_augmented_single_track_bit_for_bit() {
        use crate::augmented::{AugmentedSingleTrack, AugmentedVector};
        let models = models();
        let mut vehicle = VehicleLanes::splat(&models[0], 1.0);
        for (lane, model) in models.iter().enumerate() {
            vehicle.set(lane, model, 1.0);
        }
        let augmented = models.map(AugmentedSingleTrack::new);
        let mut compared = 0;
        for (r, beta, u) in [
            (0.05, 0.002, 20.0),
            (0.3, 0.11, 15.0),
            (-0.6, -0.25, 12.0),
            (0.1, -0.05, 1.0),
            (0.1, -0.05, 0.5),
        ] {
            for log_scale in [-0.0, 0.0, 0.3, -0.7, MAX_LOG_SCALE, 2.5, -9.0] {
                for steer in [-0.3, 0.0, 0.12] {
                    let x = AugmentedVector::new(r, beta, u, log_scale);
                    let controls = Controls { steer, ax: 0.4 };
                    let lanes_x = [r, beta, u, log_scale].map(Pack::splat);
                    let derivative = derivative(
                        &vehicle,
                        &lanes_x,
                        Pack::splat(beta.tan()),
                        Pack::splat(steer),
                        Pack::splat(controls.ax),
                    );
                    let measured = measure(&vehicle, &lanes_x, Pack::splat(steer));
                    for (lane, model) in augmented.iter().enumerate() {
                        let expected = model.derivative(&x, &controls);
                        let got = AugmentedVector::from_fn(|i, _| derivative[i].0[lane]);
                        let bits = |v: &AugmentedVector| v.map(f64::to_bits);
                        assert_eq!(bits(&got), bits(&expected), "lane {lane}, x = {x:?}, δ = {steer}");
                        let expected = model.measure(&x, &controls);
                        let got = Vector3::from_fn(|i, _| measured[i].0[lane]);
                        assert_eq!(got, expected, "lane {lane}, x = {x:?}, δ = {steer}");
                        compared += 1;
                    }
                }
            }
        }
        assert_eq!(compared, 5 * 7 * 3 * WIDTH);
    }

    /// A lane's force law is its `AxleTyre`'s, bit for bit, on either
    /// side of the sliding slip and exactly at it.
    #[test]
    fn axle_forces_equal_the_tyre_law() {
        let tyres = [
            AxleTyre::new(TyreModel::Linear, 100_000.0, 8_000.0, 0.5),
            AxleTyre::new(TyreModel::Fiala, 100_000.0, 8_000.0, 0.5),
            AxleTyre::new(TyreModel::Fiala, 90_000.0, 6_000.0, 1.2),
            AxleTyre::new(TyreModel::Fiala, 120_000.0, 7_000.0, 0.2),
        ];
        let mut axle = AxleLanes {
            negative_stiffness: Pack::zero(),
            inverse_sliding_slip: Pack::zero(),
            negative_peak_force: Pack::zero(),
        };
        let mut fiala = Mask::splat(false);
        for (lane, tyre) in tyres.iter().enumerate() {
            axle.set(lane, tyre);
            fiala.set(lane, lane > 0);
        }
        let sliding = 1.0 / tyres[1].inverse_sliding_slip();
        for slip in [
            -1.0, -0.3, -sliding, -0.05, -0.0, 0.0, 1e-5, 0.02, sliding, 0.2, 2.0,
        ] {
            let forces = axle.force(Pack::splat(slip), fiala, true);
            let linear_only = axle.force(Pack::splat(slip), fiala, false);
            assert_eq!(linear_only.0[0], tyres[0].force(slip));
            for (lane, tyre) in tyres.iter().enumerate() {
                assert_eq!(
                    forces.0[lane].to_bits(),
                    tyre.force(slip).to_bits(),
                    "lane {lane}, α = {slip}"
                );
            }
        }
    }
}
