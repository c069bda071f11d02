//! The ground-truth vehicle (SPEC §5.1, §5.7, §5.8): a nonlinear
//! single-track (bicycle) model in the body frame with Pacejka lateral tyres
//! per axle, first-order tyre relaxation, static plus longitudinal load
//! transfer, road friction, aerodynamic drag, rolling resistance and body
//! roll, integrated with classic RK4.
//!
//! State `[X, Y, ψ, u, v, r, F_yf, F_yr, φ, φ̇]` (global position, heading,
//! longitudinal and lateral speed in the body frame, yaw rate, the axles'
//! relaxed lateral forces, roll angle and roll rate). With the front
//! road-wheel angle δ and the drive/brake force `F_x` (along the body x axis):
//!
//! ```text
//! α_f = δ − atan2(v + a·r, u)        α_r = −atan2(v − b·r, u)
//! F_zf = m·g·b/L − m·a_x·h/L         F_zr = m·g·a/L + m·a_x·h/L,  a_x = (F_x − F_res)/m
//! Ḟ_yi = (|u|/σ)·(F_y,ss(α_i, F_zi) − F_yi)     (σ = 0: F_yi = F_y,ss(α_i, F_zi))
//! m·(u̇ − v·r) = F_x − F_yf·sin δ − F_res      F_res = ½ρ·C_dA·u|u| + f_r·m·g
//! m·(v̇ + u·r) = F_yf·cos δ + F_yr
//! I_z·ṙ       = a·F_yf·cos δ − b·F_yr
//! Ẋ = u·cos ψ − v·sin ψ,   Ẏ = u·sin ψ + v·cos ψ,   ψ̇ = r
//! I_φ·φ̈ = m_s·h'·a_y + m_s·g·h'·φ − k_φ·φ − c_φ·φ̇      (see [`crate::roll`])
//! ```
//!
//! The sideslip at the centre of mass is `β = atan2(v, u)`. An IMU measures
//! the specific forces `a_x = u̇ − v·r` and `a_y = v̇ + u·r`; a body-fixed
//! lateral accelerometer rolled by φ reads `a_y·cos φ + g·sin φ`. The load
//! transfer uses the drive and resistance forces only (the small
//! `−F_yf·sin δ` term is left out to avoid an algebraic loop). Combined slip
//! (drive force reducing the lateral capacity) and lateral load transfer are
//! not modelled; the roll does not feed back into the planar dynamics.

use crate::error::{check_non_negative, check_positive, SimError};
use crate::roll::{body_fixed_lateral_accel, RollParams};
use crate::tyre::{PacejkaAxle, TyreShape};

/// Standard gravity (m/s²).
pub const GRAVITY: f64 = 9.81;

/// Speed below which slip angles are computed with this floor (m/s), so that
/// a stopped or spinning vehicle never divides by zero.
const MIN_SLIP_SPEED: f64 = 0.1;

/// Speed scale of the smooth sign applied to rolling resistance (m/s).
const ROLLING_SIGN_SPEED: f64 = 0.5;

/// Vehicle parameters. The first seven match the estimator's defaults and
/// SPEC §1.1's parameter names; the rest exist only in the truth model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    /// Mass m (kg). Default 1500.
    pub mass: f64,
    /// Yaw inertia I_z (kg·m²). Default 2500.
    pub yaw_inertia: f64,
    /// CG-to-front-axle distance a (m). Default 1.2.
    pub cg_to_front: f64,
    /// CG-to-rear-axle distance b (m). Default 1.6.
    pub cg_to_rear: f64,
    /// Front axle cornering stiffness c_f (N/rad, both wheels). Default 100 000.
    pub cornering_front: f64,
    /// Rear axle cornering stiffness c_r (N/rad, both wheels). Default 120 000.
    pub cornering_rear: f64,
    /// Hand-wheel angle / road-wheel angle. Default 15.
    pub steering_ratio: f64,
    /// Height of the centre of mass h (m), for load transfer. Default 0.55.
    pub cg_height: f64,
    /// Aerodynamic drag area C_d·A (m²). Default 0.65.
    pub drag_area: f64,
    /// Air density ρ (kg/m³). Default 1.2.
    pub air_density: f64,
    /// Rolling-resistance coefficient f_r. Default 0.012.
    pub rolling_resistance: f64,
    /// Body roll (SPEC §5.7). Default [`RollParams::default`], about 4.9°
    /// per g; [`RollParams::rigid`] switches it off.
    pub roll: RollParams,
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
            cg_height: 0.55,
            drag_area: 0.65,
            air_density: 1.2,
            rolling_resistance: 0.012,
            roll: RollParams::default(),
        }
    }
}

impl VehicleParams {
    /// Checks every parameter (finite; masses, lengths, stiffnesses and the
    /// steering ratio strictly positive; resistances non-negative; the roll
    /// as [`RollParams::validate`]).
    pub fn validate(&self) -> Result<(), SimError> {
        check_positive("vehicle.mass", self.mass, "a finite mass > 0 (kg)")?;
        check_positive(
            "vehicle.yaw_inertia",
            self.yaw_inertia,
            "a finite yaw inertia > 0 (kg·m²)",
        )?;
        check_positive(
            "vehicle.cg_to_front",
            self.cg_to_front,
            "a finite distance > 0 (m)",
        )?;
        check_positive("vehicle.cg_to_rear", self.cg_to_rear, "a finite distance > 0 (m)")?;
        check_positive(
            "vehicle.cornering_front",
            self.cornering_front,
            "a finite cornering stiffness > 0 (N/rad, positive convention)",
        )?;
        check_positive(
            "vehicle.cornering_rear",
            self.cornering_rear,
            "a finite cornering stiffness > 0 (N/rad, positive convention)",
        )?;
        check_positive(
            "vehicle.steering_ratio",
            self.steering_ratio,
            "a finite ratio > 0 (hand-wheel angle / road-wheel angle)",
        )?;
        check_non_negative("vehicle.cg_height", self.cg_height, "a finite height >= 0 (m)")?;
        check_non_negative("vehicle.drag_area", self.drag_area, "a finite C_d·A >= 0 (m²)")?;
        check_non_negative(
            "vehicle.air_density",
            self.air_density,
            "a finite density >= 0 (kg/m³)",
        )?;
        check_non_negative(
            "vehicle.rolling_resistance",
            self.rolling_resistance,
            "a finite coefficient >= 0",
        )?;
        self.roll.validate(self.mass)
    }

    /// Wheelbase L = a + b (m).
    pub fn wheelbase(&self) -> f64 {
        self.cg_to_front + self.cg_to_rear
    }

    /// Static front and rear axle loads (N).
    pub fn static_loads(&self) -> (f64, f64) {
        let weight = self.mass * GRAVITY;
        let wheelbase = self.wheelbase();
        (
            weight * self.cg_to_rear / wheelbase,
            weight * self.cg_to_front / wheelbase,
        )
    }

    /// Understeer gradient of the linear single-track model,
    /// `K = m·(b·c_r − a·c_f)/(L·c_f·c_r)` (rad per m/s²).
    pub fn understeer_gradient(&self) -> f64 {
        self.mass * (self.cg_to_rear * self.cornering_rear - self.cg_to_front * self.cornering_front)
            / (self.wheelbase() * self.cornering_front * self.cornering_rear)
    }

    /// Steady-state yaw-rate gain r/δ of the linear single-track model at
    /// speed `speed`: `u / (L + K·u²)` (1/s).
    pub fn linear_yaw_rate_gain(&self, speed: f64) -> f64 {
        speed / (self.wheelbase() + self.understeer_gradient() * speed * speed)
    }

    /// Resistive force (drag plus rolling resistance) at `speed` (N,
    /// positive opposes forward motion).
    pub fn resistance_force(&self, speed: f64) -> f64 {
        0.5 * self.air_density * self.drag_area * speed * speed.abs()
            + self.rolling_resistance * self.mass * GRAVITY * (speed / ROLLING_SIGN_SPEED).tanh()
    }
}

/// Number of truth state components (see [`VehicleState`]).
pub const STATE_LEN: usize = 10;

/// The truth state in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    /// Global X position of the centre of mass (m).
    pub x: f64,
    /// Global Y position of the centre of mass (m, left positive).
    pub y: f64,
    /// Heading ψ (rad, counter-clockwise from the X axis).
    pub heading: f64,
    /// Longitudinal speed u in the body frame (m/s).
    pub speed: f64,
    /// Lateral speed v in the body frame (m/s, left positive).
    pub lateral_speed: f64,
    /// Yaw rate r (rad/s, counter-clockwise positive).
    pub yaw_rate: f64,
    /// Relaxed front axle lateral force F_yf (N, wheel frame; SPEC §5.8).
    /// Unused (it stays at its initial value) when the relaxation length is 0.
    pub front_lateral_force: f64,
    /// Relaxed rear axle lateral force F_yr (N; SPEC §5.8).
    pub rear_lateral_force: f64,
    /// Body roll angle φ about the forward axis (rad; positive lifts the left
    /// side, the outward lean of a left turn; SPEC §5.7).
    pub roll_angle: f64,
    /// Roll rate φ̇ (rad/s).
    pub roll_rate: f64,
}

impl VehicleState {
    /// Sideslip angle at the centre of mass, β = atan2(v, u) (rad).
    pub fn sideslip(&self) -> f64 {
        self.lateral_speed.atan2(self.speed)
    }

    /// `true` if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|value| value.is_finite())
    }

    fn to_array(self) -> [f64; STATE_LEN] {
        [
            self.x,
            self.y,
            self.heading,
            self.speed,
            self.lateral_speed,
            self.yaw_rate,
            self.front_lateral_force,
            self.rear_lateral_force,
            self.roll_angle,
            self.roll_rate,
        ]
    }

    fn from_array(values: [f64; STATE_LEN]) -> Self {
        Self {
            x: values[0],
            y: values[1],
            heading: values[2],
            speed: values[3],
            lateral_speed: values[4],
            yaw_rate: values[5],
            front_lateral_force: values[6],
            rear_lateral_force: values[7],
            roll_angle: values[8],
            roll_rate: values[9],
        }
    }
}

/// The control inputs, held constant over one integration step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Controls {
    /// Front road-wheel angle δ (rad, left positive).
    pub road_wheel_angle: f64,
    /// Drive (positive) or brake (negative) force along the body x axis (N).
    pub drive_force: f64,
}

/// Everything the model computes at one (state, controls) point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// Time derivative of the state, in the order of [`VehicleState`]'s fields.
    pub derivative: [f64; STATE_LEN],
    /// Longitudinal specific force an IMU measures, `u̇ − v·r` (m/s²).
    pub ax: f64,
    /// Lateral specific force at the centre of mass in the road plane,
    /// `v̇ + u·r` (m/s²).
    pub ay: f64,
    /// What a body-fixed lateral accelerometer reads, `a_y·cos φ + g·sin φ`
    /// (m/s², SPEC §5.7; equal to `ay` without roll).
    pub measured_ay: f64,
    /// Front slip angle α_f (rad).
    pub front_slip: f64,
    /// Rear slip angle α_r (rad).
    pub rear_slip: f64,
    /// Front axle lateral force acting on the vehicle (N, wheel frame): the
    /// relaxed force of the state, or the steady one without relaxation.
    pub front_lateral_force: f64,
    /// Rear axle lateral force acting on the vehicle (N).
    pub rear_lateral_force: f64,
    /// Steady-state front force F_y,ss(α_f, F_zf) the relaxed force tends to (N).
    pub steady_front_lateral_force: f64,
    /// Steady-state rear force F_y,ss(α_r, F_zr) (N).
    pub steady_rear_lateral_force: f64,
    /// Front axle normal load (N).
    pub front_load: f64,
    /// Rear axle normal load (N).
    pub rear_load: f64,
}

/// The nonlinear single-track truth model on a road of given friction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthModel {
    params: VehicleParams,
    front: PacejkaAxle,
    rear: PacejkaAxle,
    relaxation_length: f64,
}

impl TruthModel {
    /// Builds the model, calibrating each axle's Magic Formula to the
    /// nominal cornering stiffness at its static load (see [`crate::tyre`])
    /// and taking the relaxation length from `shape` (SPEC §5.8).
    pub fn new(params: VehicleParams, shape: &TyreShape, friction: f64) -> Result<Self, SimError> {
        params.validate()?;
        let (front_load, rear_load) = params.static_loads();
        Ok(Self {
            params,
            front: PacejkaAxle::calibrate(params.cornering_front, front_load, friction, shape)?,
            rear: PacejkaAxle::calibrate(params.cornering_rear, rear_load, friction, shape)?,
            relaxation_length: shape.relaxation_length,
        })
    }

    /// The vehicle parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The front axle's Magic Formula.
    pub fn front_tyre(&self) -> &PacejkaAxle {
        &self.front
    }

    /// The rear axle's Magic Formula.
    pub fn rear_tyre(&self) -> &PacejkaAxle {
        &self.rear
    }

    /// The tyre relaxation length σ (m; 0 = instantaneous forces).
    pub fn relaxation_length(&self) -> f64 {
        self.relaxation_length
    }

    /// Evaluates forces, accelerations and the state derivative.
    pub fn evaluate(&self, state: &VehicleState, controls: &Controls) -> Evaluation {
        let params = &self.params;
        let (a, b) = (params.cg_to_front, params.cg_to_rear);
        let wheelbase = params.wheelbase();
        let mass = params.mass;
        let delta = controls.road_wheel_angle;
        let (speed, lateral_speed, yaw_rate) = (state.speed, state.lateral_speed, state.yaw_rate);

        let slip_speed = speed.max(MIN_SLIP_SPEED);
        let front_slip = delta - (lateral_speed + a * yaw_rate).atan2(slip_speed);
        let rear_slip = -(lateral_speed - b * yaw_rate).atan2(slip_speed);

        let resistance = params.resistance_force(speed);
        let load_transfer_accel = (controls.drive_force - resistance) / mass;
        let (static_front, static_rear) = params.static_loads();
        let transfer = mass * load_transfer_accel * params.cg_height / wheelbase;
        let front_load = (static_front - transfer).max(0.0);
        let rear_load = (static_rear + transfer).max(0.0);

        let steady_front = self.front.lateral_force(front_slip, front_load);
        let steady_rear = self.rear.lateral_force(rear_slip, rear_load);
        let (front_lateral_force, rear_lateral_force, force_rates) =
            self.relax(state, steady_front, steady_rear);
        let (sin_delta, cos_delta) = delta.sin_cos();

        let ax = (controls.drive_force - front_lateral_force * sin_delta - resistance) / mass;
        let ay = (front_lateral_force * cos_delta + rear_lateral_force) / mass;
        let yaw_accel = (a * front_lateral_force * cos_delta - b * rear_lateral_force) / params.yaw_inertia;
        let roll_accel = params
            .roll
            .roll_acceleration(state.roll_angle, state.roll_rate, ay);
        let (sin_heading, cos_heading) = state.heading.sin_cos();

        Evaluation {
            derivative: [
                speed * cos_heading - lateral_speed * sin_heading,
                speed * sin_heading + lateral_speed * cos_heading,
                yaw_rate,
                ax + lateral_speed * yaw_rate,
                ay - speed * yaw_rate,
                yaw_accel,
                force_rates[0],
                force_rates[1],
                state.roll_rate,
                roll_accel,
            ],
            ax,
            ay,
            measured_ay: body_fixed_lateral_accel(ay, state.roll_angle),
            front_slip,
            rear_slip,
            front_lateral_force,
            rear_lateral_force,
            steady_front_lateral_force: steady_front,
            steady_rear_lateral_force: steady_rear,
            front_load,
            rear_load,
        }
    }

    /// The axle forces acting on the vehicle and their rates (SPEC §5.8):
    /// with σ > 0 the state's relaxed forces and `(|u|/σ)·(F_ss − F)`
    /// (|u| floored like the slip speed); with σ = 0 the steady forces and
    /// zero rates.
    fn relax(&self, state: &VehicleState, steady_front: f64, steady_rear: f64) -> (f64, f64, [f64; 2]) {
        if self.relaxation_length == 0.0 {
            return (steady_front, steady_rear, [0.0, 0.0]);
        }
        let rate = state.speed.abs().max(MIN_SLIP_SPEED) / self.relaxation_length;
        let (front, rear) = (state.front_lateral_force, state.rear_lateral_force);
        (
            front,
            rear,
            [rate * (steady_front - front), rate * (steady_rear - rear)],
        )
    }

    /// One classic fourth-order Runge–Kutta step of length `dt` with the
    /// controls held constant.
    pub fn step_rk4(&self, state: &VehicleState, controls: &Controls, dt: f64) -> VehicleState {
        let start = state.to_array();
        let offset = |increment: &[f64; STATE_LEN], scale: f64| {
            let mut values = start;
            for (value, delta) in values.iter_mut().zip(increment) {
                *value += scale * delta;
            }
            VehicleState::from_array(values)
        };
        let k1 = self.evaluate(state, controls).derivative;
        let k2 = self.evaluate(&offset(&k1, 0.5 * dt), controls).derivative;
        let k3 = self.evaluate(&offset(&k2, 0.5 * dt), controls).derivative;
        let k4 = self.evaluate(&offset(&k3, dt), controls).derivative;
        let mut next = start;
        for i in 0..STATE_LEN {
            next[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        VehicleState::from_array(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(friction: f64) -> TruthModel {
        TruthModel::new(VehicleParams::default(), &TyreShape::default(), friction).unwrap()
    }

    fn instantaneous_tyres() -> TyreShape {
        TyreShape {
            relaxation_length: 0.0,
            ..TyreShape::default()
        }
    }

    #[test]
    fn defaults_match_the_estimator() {
        let params = VehicleParams::default();
        assert_eq!(params.mass, 1500.0);
        assert_eq!(params.yaw_inertia, 2500.0);
        assert_eq!((params.cg_to_front, params.cg_to_rear), (1.2, 1.6));
        assert_eq!(
            (params.cornering_front, params.cornering_rear),
            (100_000.0, 120_000.0)
        );
        assert_eq!((params.cg_height, params.steering_ratio), (0.55, 15.0));
        let (front, rear) = params.static_loads();
        assert!((front + rear - 1500.0 * GRAVITY).abs() < 1e-9);
    }

    #[test]
    fn small_slip_matches_linear_single_track_derivative() {
        // At tiny slips the nonlinear model's v̇ and ṙ must match SPEC §1's
        // linear model (with v = u·β) to first order.
        let truth = TruthModel::new(VehicleParams::default(), &instantaneous_tyres(), 0.9).unwrap();
        let params = truth.params();
        let speed = 20.0;
        let state = VehicleState {
            speed,
            lateral_speed: speed * 0.001,
            yaw_rate: 0.01,
            ..VehicleState::default()
        };
        let delta = 0.002;
        let resistance = params.resistance_force(speed);
        let controls = Controls {
            road_wheel_angle: delta,
            drive_force: resistance,
        };
        let evaluation = truth.evaluate(&state, &controls);
        let beta = 0.001;
        let front_force = params.cornering_front * (delta - beta - params.cg_to_front * 0.01 / speed);
        let rear_force = params.cornering_rear * (-beta + params.cg_to_rear * 0.01 / speed);
        let linear_ay = (front_force + rear_force) / params.mass;
        let linear_yaw_accel =
            (params.cg_to_front * front_force - params.cg_to_rear * rear_force) / params.yaw_inertia;
        assert!((evaluation.ay - linear_ay).abs() < 1e-3 * linear_ay.abs().max(0.1));
        assert!((evaluation.derivative[5] - linear_yaw_accel).abs() < 1e-3 * linear_yaw_accel.abs().max(0.1));
        assert!(evaluation.ax.abs() < 1e-3);
    }

    #[test]
    fn rk4_is_fourth_order_on_a_transient() {
        let truth = model(0.9);
        let start = VehicleState {
            speed: 20.0,
            ..VehicleState::default()
        };
        let controls = Controls {
            road_wheel_angle: 0.03,
            drive_force: 300.0,
        };
        let integrate = |steps: usize| {
            let dt = 0.5 / steps as f64;
            (0..steps).fold(start, |state, _| truth.step_rk4(&state, &controls, dt))
        };
        let reference = integrate(4000);
        let coarse = (integrate(50).yaw_rate - reference.yaw_rate).abs();
        let fine = (integrate(100).yaw_rate - reference.yaw_rate).abs();
        assert!(coarse > 0.0 && fine > 0.0);
        assert!(coarse / fine > 10.0, "error ratio {}", coarse / fine);
    }

    /// The front force after a slip step at `speed`, with the planar state
    /// frozen (so the slip and the steady force stay constant), every `dt`.
    fn relaxed_front_force(truth: &TruthModel, speed: f64, dt: f64, steps: usize) -> (f64, Vec<f64>) {
        let frozen = VehicleState {
            speed,
            ..VehicleState::default()
        };
        let controls = Controls {
            road_wheel_angle: 0.02,
            drive_force: truth.params().resistance_force(speed),
        };
        let steady = truth.evaluate(&frozen, &controls).steady_front_lateral_force;
        let mut state = frozen;
        let forces = (0..steps)
            .map(|_| {
                let next = truth.step_rk4(&state, &controls, dt);
                state = VehicleState {
                    front_lateral_force: next.front_lateral_force,
                    rear_lateral_force: next.rear_lateral_force,
                    ..frozen
                };
                state.front_lateral_force
            })
            .collect();
        (steady, forces)
    }

    #[test]
    fn relaxed_force_lags_a_slip_step_with_time_constant_sigma_over_u() {
        let truth = model(0.9);
        let sigma = truth.relaxation_length();
        assert_eq!(sigma, 0.45);
        let dt = 1e-4;
        for speed in [10.0, 25.0] {
            let time_constant = sigma / speed;
            let steps = (5.0 * time_constant / dt).round() as usize;
            let (steady, forces) = relaxed_front_force(&truth, speed, dt, steps);
            assert!(steady > 1000.0, "not a slip step: {steady}");
            // Time to 1 − 1/e of the step: the time constant.
            let rise = forces
                .iter()
                .position(|f| *f >= (1.0 - (-1.0f64).exp()) * steady)
                .map(|i| (i + 1) as f64 * dt)
                .unwrap_or(f64::INFINITY);
            assert!(
                (rise / time_constant - 1.0).abs() < 0.01,
                "u {speed}: rise {rise} s vs σ/u {time_constant} s"
            );
            // And the whole response is the first-order exponential.
            for (i, force) in forces.iter().enumerate() {
                let t = (i + 1) as f64 * dt;
                let expected = steady * (1.0 - (-t / time_constant).exp());
                assert!(
                    (force - expected).abs() < 2e-3 * steady,
                    "u {speed}, t {t}: {force} vs {expected}"
                );
            }
        }
    }

    #[test]
    fn without_relaxation_the_forces_are_instantaneous() {
        let truth = TruthModel::new(VehicleParams::default(), &instantaneous_tyres(), 0.9).unwrap();
        let state = VehicleState {
            speed: 20.0,
            lateral_speed: 0.3,
            yaw_rate: 0.2,
            front_lateral_force: 1234.0,
            rear_lateral_force: -99.0,
            ..VehicleState::default()
        };
        let controls = Controls {
            road_wheel_angle: 0.05,
            drive_force: 500.0,
        };
        let evaluation = truth.evaluate(&state, &controls);
        assert_eq!(
            evaluation.front_lateral_force,
            evaluation.steady_front_lateral_force
        );
        assert_eq!(
            evaluation.rear_lateral_force,
            evaluation.steady_rear_lateral_force
        );
        assert_eq!(evaluation.derivative[6..8], [0.0, 0.0]);
        // With relaxation the same state applies its own (lagging) forces.
        let relaxed = model(0.9).evaluate(&state, &controls);
        assert_eq!(relaxed.front_lateral_force, 1234.0);
        assert!(relaxed.derivative[6] * (relaxed.steady_front_lateral_force - 1234.0) > 0.0);
    }

    #[test]
    fn invalid_params_are_rejected_with_a_helpful_message() {
        let params = VehicleParams {
            mass: -1.0,
            ..VehicleParams::default()
        };
        let error = TruthModel::new(params, &TyreShape::default(), 0.9).unwrap_err();
        assert!(error.to_string().contains("vehicle.mass"), "{error}");
        let params = VehicleParams {
            cornering_rear: f64::NAN,
            ..VehicleParams::default()
        };
        assert!(params.validate().is_err());
        assert!(TruthModel::new(VehicleParams::default(), &TyreShape::default(), -0.3).is_err());
        let params = VehicleParams {
            roll: RollParams {
                sprung_mass: 1600.0,
                ..RollParams::default()
            },
            ..VehicleParams::default()
        };
        let error = TruthModel::new(params, &TyreShape::default(), 0.9).unwrap_err();
        assert!(error.to_string().contains("vehicle.roll.sprung_mass"), "{error}");
    }
}
