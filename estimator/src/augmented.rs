//! The single track with an online cornering-stiffness scale (SPEC §1.6):
//! the state `x = [r, β, u, ζ]` adds the logarithm ζ of a factor `s = e^ζ`
//! that scales both axles' cornering stiffness, a random walk the filter
//! estimates with the other states. Measurements and inputs are those of
//! [`SingleTrack`].
//!
//! The tyre law's force at slip α with stiffness `s·C` is the law's force
//! at `s·α` with stiffness `C` (for the linear tyre trivially, for the Fiala
//! tyre because it depends on α only through `C·α/(μ·F_z)`), so the axles
//! are [`SingleTrack`]'s own, fed scaled slips.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;
use crate::model::Model;
use crate::vehicle::{Controls, Integrator, SingleTrack, SIDESLIP, SPEED, YAW_RATE};

/// Number of states of an augmented model: r, β, u and ζ (or b_y, SPEC
/// §1.7).
pub const AUGMENTED_STATES: usize = 4;
/// Index of the log stiffness scale ζ in the augmented state.
pub const LOG_STIFFNESS_SCALE: usize = 3;
/// The largest |ζ| the model uses: the scale is held between 1/5 and 5
/// (SPEC §1.6), so that a filter's wayward cubature point cannot make the
/// tyres rigid or free.
pub const MAX_LOG_SCALE: f64 = 1.609_437_912_434_100_3; // ln 5

/// The augmented state's 4-vector (`[r, β, u, ζ]` or `[r, β, u, b_y]`).
pub type AugmentedVector = SVector<f64, AUGMENTED_STATES>;
/// A 4×4 matrix over the augmented state.
pub type AugmentedMatrix = SMatrix<f64, AUGMENTED_STATES, AUGMENTED_STATES>;

/// Which state the model adds to `[r, β, u]` (SPEC §1.6, §1.7), named as
/// in configs and on every command line: one or none, never both (each
/// absorbs a steady a_y error of the model, the scale in proportion to the
/// slip, the bias as an offset; together they would trade one for the
/// other).
///
/// ```
/// use sideslip_estimator::Augmentation;
/// assert_eq!("stiffness-scale".parse::<Augmentation>().unwrap(), Augmentation::StiffnessScale);
/// assert_eq!("ay-bias".parse::<Augmentation>().unwrap(), Augmentation::AyBias);
/// assert!("mu".parse::<Augmentation>().unwrap_err().to_string().contains("none, stiffness-scale, ay-bias"));
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Augmentation {
    /// The three states of the paper's model.
    #[default]
    None,
    /// A fourth state, the log of a factor on both axles' cornering
    /// stiffness, estimated online (SPEC §1.6).
    StiffnessScale,
    /// A fourth state, an offset of the lateral accelerometer, estimated
    /// online (SPEC §1.7).
    AyBias,
}

impl Augmentation {
    /// Every augmentation, in wire order.
    pub const ALL: [Augmentation; 3] = [
        Augmentation::None,
        Augmentation::StiffnessScale,
        Augmentation::AyBias,
    ];

    /// The augmentation's name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Augmentation::None => "none",
            Augmentation::StiffnessScale => "stiffness-scale",
            Augmentation::AyBias => "ay-bias",
        }
    }
}

impl fmt::Display for Augmentation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Augmentation {
    type Err = ConfigError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Augmentation::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Augmentation::ALL.iter().map(|a| a.name()).collect();
                ConfigError::new(
                    "vehicle.augment",
                    format!("unknown augmentation `{s}`; use one of: {}", names.join(", ")),
                )
            })
    }
}

/// The single track with the stiffness-scale state (SPEC §1.6): the
/// [`Model`] of the augmented trackers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AugmentedSingleTrack {
    base: SingleTrack,
}

/// One axle's force and its gradient over `[r, β, u, ζ]`.
type AxleForce = (f64, AugmentedVector);

impl AugmentedSingleTrack {
    /// The augmented model of `base` (its parameters, tyres, discretisation).
    pub fn new(base: SingleTrack) -> Self {
        Self { base }
    }

    /// The three-state model it augments.
    pub fn base(&self) -> &SingleTrack {
        &self.base
    }

    /// The scale `s = e^ζ` with ζ held to ±[`MAX_LOG_SCALE`], and `∂s/∂ζ`.
    #[inline]
    fn scale(state: &AugmentedVector) -> (f64, f64) {
        let log_scale = state[LOG_STIFFNESS_SCALE];
        let held = log_scale.clamp(-MAX_LOG_SCALE, MAX_LOG_SCALE);
        let scale = held.exp();
        (scale, if held == log_scale { scale } else { 0.0 })
    }

    /// The guarded speed and `∂u_eff/∂u` (0 when the guard holds).
    #[inline]
    fn guarded_speed(&self, state: &AugmentedVector) -> (f64, f64) {
        let min_speed = self.base.min_speed();
        if state[SPEED] <= min_speed {
            (min_speed, 0.0)
        } else {
            (state[SPEED], 1.0)
        }
    }

    /// Both axles' forces and their gradients (SPEC §1.4, §1.6), in
    /// [`SingleTrack`]'s arithmetic (at s = 1 the same numbers bit for bit).
    #[inline]
    fn axle_forces(&self, state: &AugmentedVector, steer: f64) -> (AxleForce, AxleForce) {
        let p = self.base.params();
        let (a, b) = (p.cg_to_front, p.cg_to_rear);
        let (u, du) = self.guarded_speed(state);
        let inverse_speed = 1.0 / u;
        let (r, beta) = (state[YAW_RATE], state[SIDESLIP]);
        let (scale, d_scale) = Self::scale(state);
        let slip_front = beta + a * r * inverse_speed - steer;
        let slip_rear = beta - b * r * inverse_speed;
        let (front_tyre, rear_tyre) = self.base.tyres();
        let (front, slope_front) = front_tyre.force_and_slope(scale * slip_front);
        let (rear, slope_rear) = rear_tyre.force_and_slope(scale * slip_rear);
        let (d_front, d_rear) = (scale * slope_front, scale * slope_rear);
        let d_speed = r * inverse_speed * inverse_speed * du;
        let front_gradient = AugmentedVector::new(
            d_front * a * inverse_speed,
            d_front,
            -d_front * a * d_speed,
            slope_front * slip_front * d_scale,
        );
        let rear_gradient = AugmentedVector::new(
            -d_rear * b * inverse_speed,
            d_rear,
            d_rear * b * d_speed,
            slope_rear * slip_rear * d_scale,
        );
        ((front, front_gradient), (rear, rear_gradient))
    }

    /// The continuous dynamics: SPEC §1.2 (P1)–(P3) with the scaled axles,
    /// and `ζ̇ = 0` (its random walk is the filter's process noise).
    #[inline]
    pub fn derivative(&self, state: &AugmentedVector, controls: &Controls) -> AugmentedVector {
        let p = self.base.params();
        let (u, _) = self.guarded_speed(state);
        let (r, beta) = (state[YAW_RATE], state[SIDESLIP]);
        let ((front, _), (rear, _)) = self.axle_forces(state, controls.steer);
        let lateral_speed = u * beta.tan();
        AugmentedVector::new(
            (p.cg_to_front * front - p.cg_to_rear * rear) * (1.0 / p.yaw_inertia),
            (front + rear) * (1.0 / u) * (1.0 / p.mass) - r,
            controls.ax + lateral_speed * r,
            0.0,
        )
    }

    /// `∂f/∂x` of [`Self::derivative`].
    pub fn derivative_jacobian(&self, state: &AugmentedVector, controls: &Controls) -> AugmentedMatrix {
        let p = self.base.params();
        let (u, du) = self.guarded_speed(state);
        let (r, beta) = (state[YAW_RATE], state[SIDESLIP]);
        let ((front, d_front), (rear, d_rear)) = self.axle_forces(state, controls.steer);
        let d_yaw = (d_front * p.cg_to_front - d_rear * p.cg_to_rear) / p.yaw_inertia;
        let mut d_sideslip = (d_front + d_rear) / (p.mass * u);
        d_sideslip[YAW_RATE] -= 1.0;
        d_sideslip[SPEED] -= (front + rear) / (p.mass * u * u) * du;
        let (tan, sec2) = (beta.tan(), 1.0 + beta.tan().powi(2));
        let d_speed = AugmentedVector::new(u * tan, u * r * sec2, du * tan * r, 0.0);
        AugmentedMatrix::from_rows(&[
            d_yaw.transpose(),
            d_sideslip.transpose(),
            d_speed.transpose(),
            AugmentedVector::zeros().transpose(),
        ])
    }

    fn rk4_step(&self, x: &AugmentedVector, w: &Controls, h: f64) -> AugmentedVector {
        let k1 = self.derivative(x, w);
        let k2 = self.derivative(&(x + k1 * (h / 2.0)), w);
        let k3 = self.derivative(&(x + k2 * (h / 2.0)), w);
        let k4 = self.derivative(&(x + k3 * h), w);
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
    }

    fn rk4_jacobian(&self, x: &AugmentedVector, w: &Controls, h: f64) -> AugmentedMatrix {
        let eye = AugmentedMatrix::identity();
        let k1 = self.derivative(x, w);
        let j1 = self.derivative_jacobian(x, w);
        let x2 = x + k1 * (h / 2.0);
        let k2 = self.derivative(&x2, w);
        let j2 = self.derivative_jacobian(&x2, w) * (eye + j1 * (h / 2.0));
        let x3 = x + k2 * (h / 2.0);
        let k3 = self.derivative(&x3, w);
        let j3 = self.derivative_jacobian(&x3, w) * (eye + j2 * (h / 2.0));
        let x4 = x + k3 * h;
        let j4 = self.derivative_jacobian(&x4, w) * (eye + j3 * h);
        eye + (j1 + j2 * 2.0 + j3 * 2.0 + j4) * (h / 6.0)
    }

    fn sub_step(&self, x: &AugmentedVector, w: &Controls, h: f64) -> AugmentedVector {
        match self.base.integrator() {
            Integrator::Euler => x + self.derivative(x, w) * h,
            Integrator::Rk4 => self.rk4_step(x, w, h),
        }
    }
}

impl Model<AUGMENTED_STATES, 3> for AugmentedSingleTrack {
    type Input = Controls;

    /// Euler (or RK4) over ⌈dt/max_substep⌉ equal sub-steps, as
    /// [`SingleTrack`] (SPEC §1).
    #[inline]
    fn transition(&self, state: &AugmentedVector, input: &Controls, dt: f64) -> AugmentedVector {
        let steps = self.base.substeps(dt);
        let h = dt / steps as f64;
        let mut x = *state;
        for _ in 0..steps {
            x = self.sub_step(&x, input, h);
        }
        x
    }

    /// `h(x, w) = [r, a_y, u]` with the scaled axles and the roll term of
    /// SPEC §1.5.
    fn measure(&self, state: &AugmentedVector, input: &Controls) -> Vector3<f64> {
        let ((front, _), (rear, _)) = self.axle_forces(state, input.steer);
        let lateral = (front + rear) * (1.0 / self.base.params().mass);
        Vector3::new(
            state[YAW_RATE],
            self.base.accelerometer_reading(lateral),
            state[SPEED],
        )
    }

    fn transition_jacobian(&self, state: &AugmentedVector, input: &Controls, dt: f64) -> AugmentedMatrix {
        let steps = self.base.substeps(dt);
        let h = dt / steps as f64;
        let mut x = *state;
        let mut jacobian = AugmentedMatrix::identity();
        for _ in 0..steps {
            let step = match self.base.integrator() {
                Integrator::Euler => AugmentedMatrix::identity() + self.derivative_jacobian(&x, input) * h,
                Integrator::Rk4 => self.rk4_jacobian(&x, input, h),
            };
            jacobian = step * jacobian;
            x = self.sub_step(&x, input, h);
        }
        jacobian
    }

    /// `∂h/∂x`; the a_y row is `∂(F_yf + F_yr)/∂x / m` times the roll
    /// term's slope (SPEC §1.5), with the ζ column of SPEC §1.6.
    fn measurement_jacobian(
        &self,
        state: &AugmentedVector,
        input: &Controls,
    ) -> SMatrix<f64, 3, AUGMENTED_STATES> {
        let mass = self.base.params().mass;
        let ((front, d_front), (rear, d_rear)) = self.axle_forces(state, input.steer);
        let d_lateral = (d_front + d_rear) / mass * self.base.accelerometer_slope((front + rear) / mass);
        let mut jacobian = SMatrix::<f64, 3, AUGMENTED_STATES>::zeros();
        jacobian[(0, YAW_RATE)] = 1.0;
        jacobian.set_row(1, &d_lateral.transpose());
        jacobian[(2, SPEED)] = 1.0;
        jacobian
    }
}

/// `[r, β, u]` of an augmented state.
#[inline]
pub fn vehicle_state(state: &AugmentedVector) -> Vector3<f64> {
    Vector3::new(state[YAW_RATE], state[SIDESLIP], state[SPEED])
}

/// The `[r, β, u]` block of an augmented covariance.
#[inline]
pub fn vehicle_block(covariance: &AugmentedMatrix) -> Matrix3<f64> {
    covariance.fixed_view::<3, 3>(0, 0).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_models::{check_augmented_jacobians, model_variants};

    #[test]
    fn unit_scale_is_the_single_track() {
        let w = Controls { steer: 0.03, ax: 0.4 };
        for base in model_variants() {
            let model = AugmentedSingleTrack::new(base);
            for x in [Vector3::new(0.3, 0.02, 15.0), Vector3::new(0.6, 0.2, 12.0)] {
                let augmented = AugmentedVector::new(x[0], x[1], x[2], 0.0);
                let next = model.transition(&augmented, &w, 0.07);
                assert_eq!(vehicle_state(&next), base.transition(&x, &w, 0.07));
                assert_eq!(next[LOG_STIFFNESS_SCALE], 0.0);
                assert_eq!(model.measure(&augmented, &w), base.measure(&x, &w));
            }
        }
    }

    #[test]
    fn a_scale_scales_the_linear_forces() {
        let [linear, ..] = model_variants();
        let model = AugmentedSingleTrack::new(linear);
        let x = AugmentedVector::new(0.2, 0.01, 20.0, 1.5f64.ln());
        let w = Controls { steer: 0.02, ax: 0.0 };
        let unscaled = linear.lateral_acceleration(&vehicle_state(&x), w.steer);
        let scaled = model.measure(&x, &w)[1];
        assert!(
            (scaled - 1.5 * unscaled).abs() < 1e-9 * unscaled.abs(),
            "{scaled} vs {unscaled}"
        );
    }

    #[test]
    fn analytic_jacobians_match_finite_differences() {
        check_augmented_jacobians(AugmentedSingleTrack::new);
    }

    #[test]
    fn the_scale_is_held_within_its_range() {
        let [linear, ..] = model_variants();
        let model = AugmentedSingleTrack::new(linear);
        let w = Controls { steer: 0.02, ax: 0.0 };
        let at = |log_scale: f64| model.measure(&AugmentedVector::new(0.2, 0.01, 20.0, log_scale), &w)[1];
        assert_eq!(at(40.0), at(MAX_LOG_SCALE));
        assert_eq!(at(-40.0), at(-MAX_LOG_SCALE));
        assert!(at(f64::MAX).is_finite());
        let jacobian = model.measurement_jacobian(&AugmentedVector::new(0.2, 0.01, 20.0, 3.0), &w);
        assert_eq!(
            jacobian[(1, LOG_STIFFNESS_SCALE)],
            0.0,
            "no gradient beyond the hold"
        );
    }
}
