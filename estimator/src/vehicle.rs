//! The 3-DOF single-track vehicle model of SPEC §1–2 (paper P1–P7): its
//! parameters, the continuous dynamics `f`, the measurement function `h`,
//! their discretisation with sub-steps, and analytic Jacobians for the EKF.
//!
//! State `x = [r, β, u]` (yaw rate, sideslip angle at the centre of mass,
//! longitudinal speed); inputs `w = [δ, a_x]` (road-wheel steering angle,
//! longitudinal acceleration); measurements `z = [r, a_y, u]`.
//!
//! The axles' lateral forces follow the vehicle's tyre law
//! ([`TyreModel`]: the paper's linear tyre or the saturating Fiala tyre,
//! SPEC §1.4), and the accelerometer may feel gravity through the body's
//! steady-state roll (SPEC §1.5).

use std::fmt;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::augmented::Augmentation;
use crate::model::Model;
use crate::tyre::{static_axle_loads, AxleTyre, TyreModel, GRAVITY};

/// Number of states: yaw rate, sideslip, longitudinal speed.
pub const STATES: usize = 3;
/// Number of measurement channels: yaw rate, lateral acceleration, speed.
pub const CHANNELS: usize = 3;

/// Index of the yaw rate r in the state and measurement vectors.
pub const YAW_RATE: usize = 0;
/// Index of the sideslip angle β in the state vector.
pub const SIDESLIP: usize = 1;
/// Index of the lateral acceleration a_y in the measurement vector.
pub const LATERAL_ACCELERATION: usize = 1;
/// Index of the longitudinal speed u in the state and measurement vectors.
pub const SPEED: usize = 2;

/// The physical parameters of one vehicle (SPEC §1). Cornering stiffnesses
/// are positive per-axle values (the paper's k₁ = −c_f, k₂ = −c_r).
///
/// The defaults describe a mid-size passenger car.
///
/// ```
/// use sideslip_estimator::VehicleParams;
/// let car = VehicleParams::default();
/// assert!(car.validate().is_ok());
/// let bad = VehicleParams { mass: -1.0, ..car };
/// assert!(bad.validate().unwrap_err().to_string().contains("mass"));
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    /// Mass m, kg. Default 1500.
    pub mass: f64,
    /// Yaw moment of inertia I_z, kg·m². Default 2500.
    pub yaw_inertia: f64,
    /// Distance a from the centre of mass to the front axle, m. Default 1.2.
    pub cg_to_front: f64,
    /// Distance b from the centre of mass to the rear axle, m. Default 1.6.
    pub cg_to_rear: f64,
    /// Front axle cornering stiffness c_f, N/rad. Default 100 000.
    pub cornering_front: f64,
    /// Rear axle cornering stiffness c_r, N/rad. Default 120 000.
    pub cornering_rear: f64,
    /// Hand-wheel angle per road-wheel angle: a sample's `steer` is divided
    /// by it to get δ. Default 15; set 1 when samples carry the road-wheel
    /// angle.
    pub steering_ratio: f64,
    /// The axles' lateral force law, `linear` or `fiala` (default; SPEC
    /// §1.4): with the stiffness scale it beats the linear law on both real
    /// data sets (results/defaults.md, addendum on the stiffness scale).
    pub tyre: TyreModel,
    /// Road friction μ of the Fiala tyre: each axle's force saturates at
    /// μ·F_z of its static load. Default 1.5, above what road tyres reach
    /// on dry asphalt, so that the model does not saturate before the car
    /// does (a μ below the car's is the dangerous side: results/defaults.md);
    /// unused by the linear tyre.
    pub friction: f64,
    /// Steady-state roll gradient k_φ, rad of body roll per m/s² of lateral
    /// acceleration: the accelerometer reads `a_y·cos φ + g·sin φ` with
    /// `φ = k_φ·a_y` (SPEC §1.5). Default 0 (a levelled or roll-free
    /// sensor); passenger cars roll about 0.005–0.01 rad per m/s².
    pub roll_gradient: f64,
    /// States the model adds to `[r, β, u]`: `none` or `stiffness-scale`
    /// (default), a factor on both axles' cornering stiffness estimated
    /// online (SPEC §1.6).
    pub augment: Augmentation,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass: 1500.0,
            yaw_inertia: 2500.0,
            cg_to_front: 1.2,
            cg_to_rear: 1.6,
            cornering_front: 100_000.0,
            cornering_rear: 120_000.0,
            steering_ratio: 15.0,
            tyre: TyreModel::Fiala,
            friction: 1.5,
            roll_gradient: 0.0,
            augment: Augmentation::StiffnessScale,
        }
    }
}

impl VehicleParams {
    /// The default parameters on the paper's model (SPEC §1.1–1.3): the
    /// linear tyre and the three states `[r, β, u]`, without the stiffness
    /// scale of the default. For the paper's filter, and for tests of what
    /// holds on that model only (the linear reductions, the lanes kernel).
    ///
    /// ```
    /// use sideslip_estimator::{Augmentation, TyreModel, VehicleParams};
    /// let paper = VehicleParams::linear();
    /// assert_eq!((paper.tyre, paper.augment), (TyreModel::Linear, Augmentation::None));
    /// assert_eq!(paper.mass, VehicleParams::default().mass);
    /// ```
    pub fn linear() -> Self {
        Self {
            tyre: TyreModel::Linear,
            augment: Augmentation::None,
            ..Self::default()
        }
    }
}

/// A vehicle parameter that is not physical.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamError {
    /// The parameter's name as in configs (`mass`, `yaw_inertia`, …).
    pub name: &'static str,
    /// The rejected value.
    pub value: f64,
    /// What the parameter must be.
    pub expected: &'static str,
}

/// What most parameters must be.
const POSITIVE: &str = "a finite number greater than zero";

/// The largest roll gradient accepted, rad per m/s² (about 28° of roll at
/// 1 g: beyond any road vehicle).
pub const MAX_ROLL_GRADIENT: f64 = 0.05;

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "vehicle parameter `{}` = {} is not physical: it must be {}",
            self.name, self.value, self.expected
        )
    }
}

impl std::error::Error for ParamError {}

impl VehicleParams {
    /// Checks that every parameter is finite and strictly positive, and the
    /// roll gradient between 0 and [`MAX_ROLL_GRADIENT`].
    pub fn validate(&self) -> Result<(), ParamError> {
        let named = [
            ("mass", self.mass),
            ("yaw_inertia", self.yaw_inertia),
            ("cg_to_front", self.cg_to_front),
            ("cg_to_rear", self.cg_to_rear),
            ("cornering_front", self.cornering_front),
            ("cornering_rear", self.cornering_rear),
            ("steering_ratio", self.steering_ratio),
            ("friction", self.friction),
        ];
        for (name, value) in named {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamError {
                    name,
                    value,
                    expected: POSITIVE,
                });
            }
        }
        if !(0.0..=MAX_ROLL_GRADIENT).contains(&self.roll_gradient) {
            return Err(ParamError {
                name: "roll_gradient",
                value: self.roll_gradient,
                expected: "between 0 and 0.05 rad per m/s² (passenger cars: about 0.005–0.01; 0 for a levelled sensor)",
            });
        }
        Ok(())
    }
}

/// The inputs of one sample: road-wheel steering angle δ (rad) and
/// longitudinal acceleration a_x from the IMU (m/s²).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Controls {
    /// Road-wheel steering angle δ, rad.
    pub steer: f64,
    /// Longitudinal acceleration a_x, m/s².
    pub ax: f64,
}

/// How the continuous dynamics are discretised (SPEC §1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// Explicit Euler, the reference.
    #[default]
    Euler,
    /// Classical fourth-order Runge–Kutta.
    Rk4,
}

/// The single-track model with its discretisation settings: the [`Model`]
/// the tracker's filters run on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SingleTrack {
    params: VehicleParams,
    max_substep: f64,
    min_speed: f64,
    integrator: Integrator,
    /// 1/m and 1/I_z, so a step multiplies instead of dividing.
    inverse_mass: f64,
    inverse_yaw_inertia: f64,
    /// The axles' tyre laws with their static loads (SPEC §1.4).
    front: AxleTyre,
    rear: AxleTyre,
}

/// ⌈dt/max_substep⌉ equal sub-steps for an interval of `dt` seconds, at
/// least one (SPEC §1).
pub(crate) fn substep_count(dt: f64, max_substep: f64) -> usize {
    if dt <= max_substep {
        1
    } else {
        // Bounded by max_gap / max_substep in the tracker.
        (dt / max_substep).ceil() as usize
    }
}

impl SingleTrack {
    /// The model with SPEC's default discretisation: Euler, sub-steps of at
    /// most 0.02 s, speed guard u_min = 1 m/s.
    pub fn new(params: VehicleParams) -> Self {
        let (front_load, rear_load) = static_axle_loads(params.mass, params.cg_to_front, params.cg_to_rear);
        Self {
            params,
            max_substep: 0.02,
            min_speed: 1.0,
            integrator: Integrator::Euler,
            inverse_mass: 1.0 / params.mass,
            inverse_yaw_inertia: 1.0 / params.yaw_inertia,
            front: AxleTyre::new(params.tyre, params.cornering_front, front_load, params.friction),
            rear: AxleTyre::new(params.tyre, params.cornering_rear, rear_load, params.friction),
        }
    }

    /// The same model with another discretisation: the longest sub-step
    /// (s), the speed guard u_min (m/s) and the integrator.
    pub fn with_discretisation(self, max_substep: f64, min_speed: f64, integrator: Integrator) -> Self {
        Self {
            max_substep,
            min_speed,
            integrator,
            ..self
        }
    }

    /// The physical parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The front and rear axles' tyre laws (SPEC §1.4).
    pub(crate) fn tyres(&self) -> (&AxleTyre, &AxleTyre) {
        (&self.front, &self.rear)
    }

    /// Axle slip angles `(α_f, α_r)` (SPEC §1), given `1/u_eff`.
    #[inline]
    fn slip_angles(&self, state: &Vector3<f64>, steer: f64, inverse_speed: f64) -> (f64, f64) {
        let p = &self.params;
        let (r, beta) = (state[YAW_RATE], state[SIDESLIP]);
        let slip_front = beta + p.cg_to_front * r * inverse_speed - steer;
        let slip_rear = beta - p.cg_to_rear * r * inverse_speed;
        (slip_front, slip_rear)
    }

    /// Axle lateral forces `(F_yf, F_yr)` (SPEC §1, §1.4), given `1/u_eff`.
    #[inline]
    fn lateral_forces(&self, state: &Vector3<f64>, steer: f64, inverse_speed: f64) -> (f64, f64) {
        let (slip_front, slip_rear) = self.slip_angles(state, steer, inverse_speed);
        (self.front.force(slip_front), self.rear.force(slip_rear))
    }

    /// The axle forces and `∂F_y/∂[r, β, u]` of each (SPEC §1.4), at the
    /// guarded speed `u` (`du` = 0 when the guard holds, else 1).
    #[inline]
    fn lateral_force_gradients(
        &self,
        state: &Vector3<f64>,
        steer: f64,
        u: f64,
        du: f64,
    ) -> ((f64, Vector3<f64>), (f64, Vector3<f64>)) {
        let (a, b) = (self.params.cg_to_front, self.params.cg_to_rear);
        let r = state[YAW_RATE];
        let (slip_front, slip_rear) = self.slip_angles(state, steer, 1.0 / u);
        let (front, slope_front) = self.front.force_and_slope(slip_front);
        let (rear, slope_rear) = self.rear.force_and_slope(slip_rear);
        let d_front = Vector3::new(a / u, 1.0, -a * r / (u * u) * du) * slope_front;
        let d_rear = Vector3::new(-b / u, 1.0, b * r / (u * u) * du) * slope_rear;
        ((front, d_front), (rear, d_rear))
    }

    /// The continuous dynamics `ẋ = f(x, w)`, SPEC §1.2 (P1)–(P3).
    #[inline]
    pub fn derivative(&self, state: &Vector3<f64>, controls: &Controls) -> Vector3<f64> {
        let p = &self.params;
        let u = state[SPEED].max(self.min_speed);
        let inverse_speed = 1.0 / u;
        let (r, beta) = (state[YAW_RATE], state[SIDESLIP]);
        let (front, rear) = self.lateral_forces(state, controls.steer, inverse_speed);
        let lateral_speed = u * beta.tan();
        Vector3::new(
            (p.cg_to_front * front - p.cg_to_rear * rear) * self.inverse_yaw_inertia,
            (front + rear) * inverse_speed * self.inverse_mass - r,
            controls.ax + lateral_speed * r,
        )
    }

    /// `∂f/∂x` of [`Self::derivative`].
    pub fn derivative_jacobian(&self, state: &Vector3<f64>, controls: &Controls) -> Matrix3<f64> {
        let p = &self.params;
        let guarded = state[SPEED] <= self.min_speed;
        let u = state[SPEED].max(self.min_speed);
        let du = if guarded { 0.0 } else { 1.0 };
        let (r, beta) = (state[YAW_RATE], state[SIDESLIP]);
        let (a, b) = (p.cg_to_front, p.cg_to_rear);
        // Forces and their rows ∂F_y/∂[r, β, u].
        let ((front, d_front), (rear, d_rear)) = self.lateral_force_gradients(state, controls.steer, u, du);
        let d_yaw = (d_front * a - d_rear * b) / p.yaw_inertia;
        let mut d_sideslip = (d_front + d_rear) / (p.mass * u);
        d_sideslip[0] -= 1.0;
        d_sideslip[2] -= (front + rear) / (p.mass * u * u) * du;
        let (tan, sec2) = (beta.tan(), 1.0 + beta.tan().powi(2));
        let d_speed = Vector3::new(u * tan, u * r * sec2, du * tan * r);
        Matrix3::from_rows(&[d_yaw.transpose(), d_sideslip.transpose(), d_speed.transpose()])
    }

    /// Number of equal sub-steps for an interval of `dt` seconds.
    pub fn substeps(&self, dt: f64) -> usize {
        substep_count(dt, self.max_substep)
    }

    /// The longest Euler (or RK4) sub-step, s.
    pub(crate) fn max_substep(&self) -> f64 {
        self.max_substep
    }

    /// The speed guard u_min, m/s.
    pub(crate) fn min_speed(&self) -> f64 {
        self.min_speed
    }

    /// The integrator.
    pub(crate) fn integrator(&self) -> Integrator {
        self.integrator
    }

    fn rk4_step(&self, x: &Vector3<f64>, w: &Controls, h: f64) -> Vector3<f64> {
        let k1 = self.derivative(x, w);
        let k2 = self.derivative(&(x + k1 * (h / 2.0)), w);
        let k3 = self.derivative(&(x + k2 * (h / 2.0)), w);
        let k4 = self.derivative(&(x + k3 * h), w);
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
    }

    fn rk4_jacobian(&self, x: &Vector3<f64>, w: &Controls, h: f64) -> Matrix3<f64> {
        let eye = Matrix3::identity();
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

    /// The lateral acceleration of SPEC §2.1 (P4) at `state` with steering `steer`:
    /// the centre of mass's, in the road plane.
    pub fn lateral_acceleration(&self, state: &Vector3<f64>, steer: f64) -> f64 {
        let (front, rear) = self.lateral_forces(state, steer, 1.0 / state[SPEED].max(self.min_speed));
        (front + rear) * self.inverse_mass
    }

    /// What the body-fixed accelerometer reads for the lateral acceleration
    /// `lateral`: `a_y·cos φ + g·sin φ` with the steady-state roll
    /// `φ = k_φ·a_y` (SPEC §1.5); `a_y` itself when k_φ = 0.
    #[inline]
    pub fn accelerometer_reading(&self, lateral: f64) -> f64 {
        let gradient = self.params.roll_gradient;
        if gradient == 0.0 {
            return lateral;
        }
        let (sin, cos) = (gradient * lateral).sin_cos();
        lateral * cos + GRAVITY * sin
    }

    /// `∂(reading)/∂a_y` of [`Self::accelerometer_reading`]:
    /// `cos φ + k_φ·(g·cos φ − a_y·sin φ)`.
    #[inline]
    pub(crate) fn accelerometer_slope(&self, lateral: f64) -> f64 {
        let gradient = self.params.roll_gradient;
        if gradient == 0.0 {
            return 1.0;
        }
        let (sin, cos) = (gradient * lateral).sin_cos();
        cos + gradient * (GRAVITY * cos - lateral * sin)
    }
}

impl Model<STATES, CHANNELS> for SingleTrack {
    type Input = Controls;

    /// Euler (or RK4) over ⌈dt/max_substep⌉ equal sub-steps with the inputs
    /// held (SPEC §1, zero-order hold of w_{k−1}).
    #[inline]
    fn transition(&self, state: &Vector3<f64>, input: &Controls, dt: f64) -> Vector3<f64> {
        let steps = self.substeps(dt);
        if steps == 1 && self.integrator == Integrator::Euler {
            return state + self.derivative(state, input) * dt;
        }
        let h = dt / steps as f64;
        let mut x = *state;
        for _ in 0..steps {
            x = match self.integrator {
                Integrator::Euler => x + self.derivative(&x, input) * h,
                Integrator::Rk4 => self.rk4_step(&x, input, h),
            };
        }
        x
    }

    /// `h(x, w) = [r, a_y(x, δ), u]` (SPEC §2), the accelerometer's
    /// reading of a_y with the roll term of SPEC §1.5.
    fn measure(&self, state: &Vector3<f64>, input: &Controls) -> Vector3<f64> {
        Vector3::new(
            state[YAW_RATE],
            self.accelerometer_reading(self.lateral_acceleration(state, input.steer)),
            state[SPEED],
        )
    }

    fn transition_jacobian(&self, state: &Vector3<f64>, input: &Controls, dt: f64) -> Matrix3<f64> {
        let steps = self.substeps(dt);
        let h = dt / steps as f64;
        let mut x = *state;
        let mut jacobian = Matrix3::identity();
        for _ in 0..steps {
            let step = match self.integrator {
                Integrator::Euler => Matrix3::identity() + self.derivative_jacobian(&x, input) * h,
                Integrator::Rk4 => self.rk4_jacobian(&x, input, h),
            };
            jacobian = step * jacobian;
            x = match self.integrator {
                Integrator::Euler => x + self.derivative(&x, input) * h,
                Integrator::Rk4 => self.rk4_step(&x, input, h),
            };
        }
        jacobian
    }

    /// `∂h/∂x`; the a_y row is `∂(F_yf + F_yr)/∂x / m` times the roll
    /// term's slope (SPEC §1.4, §1.5).
    fn measurement_jacobian(&self, state: &Vector3<f64>, input: &Controls) -> Matrix3<f64> {
        let p = &self.params;
        let guarded = state[SPEED] <= self.min_speed;
        let u = state[SPEED].max(self.min_speed);
        let du = if guarded { 0.0 } else { 1.0 };
        let ((front, d_front), (rear, d_rear)) = self.lateral_force_gradients(state, input.steer, u, du);
        let mut d_lateral = (d_front + d_rear) / p.mass;
        if p.roll_gradient != 0.0 {
            d_lateral *= self.accelerometer_slope((front + rear) * self.inverse_mass);
        }
        Matrix3::from_rows(&[
            Vector3::new(1.0, 0.0, 0.0).transpose(),
            d_lateral.transpose(),
            Vector3::new(0.0, 0.0, 1.0).transpose(),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_models::{check_jacobians_at, model_variants};

    fn model() -> SingleTrack {
        SingleTrack::new(VehicleParams::linear())
    }

    #[test]
    fn lateral_acceleration_matches_the_printed_p4() {
        let m = model();
        let p = m.params;
        let (k1, k2) = (-p.cornering_front, -p.cornering_rear);
        let (a, b) = (p.cg_to_front, p.cg_to_rear);
        let x = Vector3::new(0.2, 0.01, 20.0);
        let steer = 0.03;
        let u = x[2];
        let printed =
            (a * k1 - b * k2) / (p.mass * u) * x[0] + (k1 + k2) / p.mass * x[1] - k1 / p.mass * steer;
        assert!((m.lateral_acceleration(&x, steer) - printed).abs() < 1e-12);
        // SPEC §1.2 (P1) and (P2) as printed.
        let d = m.derivative(&x, &Controls { steer, ax: 0.0 });
        let p1 = (a * a * k1 + b * b * k2) / p.yaw_inertia * x[0] / u
            + (a * k1 - b * k2) / p.yaw_inertia * x[1]
            - a * k1 / p.yaw_inertia * steer;
        let p2 = (a * k1 - b * k2 - p.mass * u * u) / p.mass * x[0] / (u * u) + (k1 + k2) / p.mass * x[1] / u
            - k1 * steer / (p.mass * u);
        assert!((d[0] - p1).abs() < 1e-12);
        assert!((d[1] - p2).abs() < 1e-12);
    }

    #[test]
    fn analytic_jacobians_match_finite_differences() {
        for (variant, integrator) in model_variants()
            .into_iter()
            .flat_map(|m| [Integrator::Euler, Integrator::Rk4].map(|i| (m, i)))
        {
            let m = variant.with_discretisation(0.02, 1.0, integrator);
            // Small slip, both axles part-saturated, both sliding (Fiala),
            // and near the speed guard.
            check_jacobians_at(
                &m,
                &[
                    Vector3::new(0.3, 0.02, 15.0),
                    Vector3::new(0.3, 0.11, 15.0),
                    Vector3::new(0.6, 0.25, 12.0),
                    Vector3::new(-0.1, -0.05, 3.0),
                ],
            );
        }
    }

    #[test]
    fn fiala_saturates_where_the_linear_tyre_does_not() {
        let [linear, fiala, _] = model_variants();
        // Small slip (front only): the same a_y to within the cubic's first
        // correction.
        let straight = Vector3::new(0.0, 0.0, 20.0);
        let small = 0.004;
        let (l, f) = (
            linear.lateral_acceleration(&straight, small),
            fiala.lateral_acceleration(&straight, small),
        );
        assert!((f - l).abs() < 0.05 * l.abs(), "{f} vs {l}");
        // Both axles far beyond sliding: the linear tyre's a_y grows without
        // bound, the Fiala tyre's is μ·g (the whole weight on the static loads).
        let sliding = Vector3::new(0.0, -0.3, 20.0);
        let limit = 0.6 * GRAVITY;
        assert!(linear.lateral_acceleration(&sliding, 0.1) > 3.0 * limit);
        let saturated = fiala.lateral_acceleration(&sliding, 0.1);
        assert!((saturated - limit).abs() < 1e-9 * limit, "{saturated} vs {limit}");
    }

    #[test]
    fn roll_adds_gravity_to_the_accelerometer() {
        let [_, fiala, rolling] = model_variants();
        let x = Vector3::new(0.2, 0.01, 20.0);
        let w = Controls { steer: 0.02, ax: 0.0 };
        let lateral = fiala.lateral_acceleration(&x, w.steer);
        assert_eq!(fiala.measure(&x, &w)[LATERAL_ACCELERATION], lateral);
        let roll: f64 = 0.009 * lateral;
        let expected = lateral * roll.cos() + GRAVITY * roll.sin();
        let read = rolling.measure(&x, &w)[LATERAL_ACCELERATION];
        assert!((read - expected).abs() < 1e-12);
        assert!(
            read > lateral * 1.08,
            "a left turn reads about 9 % more: {read} vs {lateral}"
        );
        // The dynamics do not see the sensor's roll.
        assert_eq!(rolling.derivative(&x, &w), fiala.derivative(&x, &w));
    }

    #[test]
    fn sub_steps_split_long_intervals() {
        let m = model();
        assert_eq!(m.substeps(0.01), 1);
        assert_eq!(m.substeps(0.02), 1);
        assert_eq!(m.substeps(0.05), 3);
        // Two explicit half steps equal one call over the whole interval.
        let w = Controls { steer: 0.05, ax: 1.0 };
        let x = Vector3::new(0.1, 0.01, 20.0);
        let h = 0.04 / 2.0;
        let half = x + m.derivative(&x, &w) * h;
        let twice = half + m.derivative(&half, &w) * h;
        assert_eq!(m.transition(&x, &w, 0.04), twice);
    }

    #[test]
    fn speed_guard_keeps_standstill_finite() {
        let m = model();
        let w = Controls { steer: 0.3, ax: 0.0 };
        for u in [0.0, -3.0, 1e-300] {
            let x = Vector3::new(0.5, 0.1, u);
            assert!(m.transition(&x, &w, 0.01).iter().all(|v| v.is_finite()));
            assert!(m.measure(&x, &w).iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn validation_names_the_bad_parameter() {
        let good = VehicleParams::default();
        for (params, name) in [
            (VehicleParams { mass: 0.0, ..good }, "mass"),
            (
                VehicleParams {
                    yaw_inertia: f64::NAN,
                    ..good
                },
                "yaw_inertia",
            ),
            (
                VehicleParams {
                    cg_to_rear: -1.2,
                    ..good
                },
                "cg_to_rear",
            ),
            (
                VehicleParams {
                    cornering_front: f64::INFINITY,
                    ..good
                },
                "cornering_front",
            ),
        ] {
            let err = params.validate().unwrap_err();
            assert_eq!(err.name, name);
            assert!(err.to_string().contains("greater than zero"));
        }
        let err = VehicleParams {
            friction: 0.0,
            ..good
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.name, "friction");
        for roll_gradient in [-0.01, 0.5, f64::NAN] {
            let err = VehicleParams {
                roll_gradient,
                ..good
            }
            .validate()
            .unwrap_err();
            assert_eq!(err.name, "roll_gradient");
            assert!(err.to_string().contains("0.005"), "{err}");
        }
    }
}
