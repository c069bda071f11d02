//! The driver model (SPEC §5): pure-pursuit path following with an
//! understeer feed-forward, a steering-angle and steering-rate limit, and a
//! PI speed controller with resistance feed-forward and anti-windup. For an
//! open-loop manoeuvre (step steer) the steering follows a prescribed
//! road-wheel angle through the same rate and angle limits.
//!
//! Pure pursuit aims the rear axle at the path point `L_d = max(L_min,
//! T_p·u)` ahead of the rear axle's projection: with α the bearing of that
//! point in the body frame, the path curvature is `κ = 2·sin α / L_d` and the
//! command `δ = atan(L·κ) + K·u²·κ`, K being the linear model's understeer
//! gradient (the driver knows the car).

use crate::error::{check_non_negative, check_positive, SimError};
use crate::path::Path;
use crate::vehicle::{Controls, VehicleParams, VehicleState, GRAVITY};

/// Tuning of the driver model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverParams {
    /// Preview time T_p of the look-ahead distance (s). Default 0.5.
    pub preview_time_s: f64,
    /// Minimum look-ahead distance L_min (m). Default 5.
    pub min_preview_m: f64,
    /// Road-wheel angle limit (rad). Default 0.6 (≈ 34°).
    pub max_steer_rad: f64,
    /// Road-wheel angle rate limit (rad/s). Default 0.7 (≈ 600°/s at the
    /// hand wheel with ratio 15).
    pub max_steer_rate_rad_s: f64,
    /// Proportional gain of the speed controller (1/s: m/s² per m/s of
    /// error). Default 1.0.
    pub speed_kp: f64,
    /// Integral gain of the speed controller (1/s²). Default 0.3.
    pub speed_ki: f64,
    /// Largest commanded drive acceleration (m/s²). Default 3.
    pub max_drive_accel: f64,
    /// Largest commanded braking deceleration (m/s², positive). Default 8.
    pub max_brake_decel: f64,
    /// Whether the understeer feed-forward `K·u²·κ` is added. Default true.
    pub understeer_feedforward: bool,
}

impl Default for DriverParams {
    fn default() -> Self {
        Self {
            preview_time_s: 0.5,
            min_preview_m: 5.0,
            max_steer_rad: 0.6,
            max_steer_rate_rad_s: 0.7,
            speed_kp: 1.0,
            speed_ki: 0.3,
            max_drive_accel: 3.0,
            max_brake_decel: 8.0,
            understeer_feedforward: true,
        }
    }
}

impl DriverParams {
    /// Checks every parameter (finite, positive where a zero would disable
    /// the driver, non-negative gains).
    pub fn validate(&self) -> Result<(), SimError> {
        check_non_negative(
            "driver.preview_time_s",
            self.preview_time_s,
            "a finite preview time >= 0 (s)",
        )?;
        check_positive(
            "driver.min_preview_m",
            self.min_preview_m,
            "a finite look-ahead distance > 0 (m)",
        )?;
        check_positive(
            "driver.max_steer_rad",
            self.max_steer_rad,
            "a finite road-wheel angle limit > 0 (rad)",
        )?;
        check_positive(
            "driver.max_steer_rate_rad_s",
            self.max_steer_rate_rad_s,
            "a finite road-wheel rate limit > 0 (rad/s)",
        )?;
        check_non_negative("driver.speed_kp", self.speed_kp, "a finite gain >= 0 (1/s)")?;
        check_non_negative("driver.speed_ki", self.speed_ki, "a finite gain >= 0 (1/s²)")?;
        check_non_negative(
            "driver.max_drive_accel",
            self.max_drive_accel,
            "a finite acceleration >= 0 (m/s²)",
        )?;
        check_non_negative(
            "driver.max_brake_decel",
            self.max_brake_decel,
            "a finite deceleration >= 0 (m/s², positive)",
        )
    }
}

/// How the driver steers.
#[derive(Debug, Clone, PartialEq)]
pub enum Steering {
    /// Follow a path with pure pursuit.
    FollowPath(Path),
    /// Open loop: road-wheel angle `angle_rad` from `start_s` on, zero before.
    Step {
        /// Time of the step (s).
        start_s: f64,
        /// Road-wheel angle after the step (rad).
        angle_rad: f64,
    },
}

/// The driver's internal state: path progress, actuator positions, PI integral.
#[derive(Debug, Clone)]
pub struct Driver {
    params: DriverParams,
    steering: Steering,
    vehicle: VehicleParams,
    friction: f64,
    target_speed: f64,
    segment_hint: usize,
    road_wheel_angle: f64,
    speed_integral: f64,
    lateral_deviation: f64,
}

impl Driver {
    /// A driver that steers by `steering` and holds `target_speed` (m/s) on
    /// a road of friction `friction`.
    pub fn new(
        params: DriverParams,
        steering: Steering,
        vehicle: VehicleParams,
        friction: f64,
        target_speed: f64,
    ) -> Self {
        Self {
            params,
            steering,
            vehicle,
            friction,
            target_speed,
            segment_hint: 0,
            road_wheel_angle: 0.0,
            speed_integral: 0.0,
            lateral_deviation: 0.0,
        }
    }

    /// Signed lateral deviation of the centre of mass from the path at the
    /// last update (m, left positive; 0 for open-loop steering).
    pub fn lateral_deviation(&self) -> f64 {
        self.lateral_deviation
    }

    /// Computes the controls at time `time_s` for `state`, advancing the
    /// actuator and controller states by `dt` (the time until the next call).
    pub fn update(&mut self, time_s: f64, state: &VehicleState, dt: f64) -> Controls {
        let command = match &self.steering {
            Steering::Step { start_s, angle_rad } => {
                if time_s >= *start_s {
                    *angle_rad
                } else {
                    0.0
                }
            }
            Steering::FollowPath(path) => {
                let aim = pure_pursuit(path, state, self.segment_hint, &self.params, &self.vehicle);
                self.segment_hint = aim.segment_hint;
                self.lateral_deviation = aim.lateral_deviation;
                aim.command
            }
        };
        let limit = self.params.max_steer_rad;
        let command = command.clamp(-limit, limit);
        let max_change = self.params.max_steer_rate_rad_s * dt;
        self.road_wheel_angle += (command - self.road_wheel_angle).clamp(-max_change, max_change);

        Controls {
            road_wheel_angle: self.road_wheel_angle,
            drive_force: self.speed_control(state.speed, dt),
        }
    }

    fn speed_control(&mut self, speed: f64, dt: f64) -> f64 {
        let mass = self.vehicle.mass;
        let error = self.target_speed - speed;
        let traction_limit = self.friction * GRAVITY;
        let max_accel = self.params.max_drive_accel.min(traction_limit);
        let max_decel = self.params.max_brake_decel.min(traction_limit);
        let feedforward = self.vehicle.resistance_force(speed) / mass;
        let unclamped =
            feedforward + self.params.speed_kp * error + self.params.speed_ki * self.speed_integral;
        let accel = unclamped.clamp(-max_decel, max_accel);
        // Conditional integration (anti-windup): do not integrate further
        // into a saturated command.
        let saturated_high = unclamped > max_accel && error > 0.0;
        let saturated_low = unclamped < -max_decel && error < 0.0;
        if !(saturated_high || saturated_low) {
            self.speed_integral += error * dt;
        }
        accel * mass
    }
}

/// Result of one pure-pursuit evaluation.
struct Aim {
    command: f64,
    segment_hint: usize,
    lateral_deviation: f64,
}

/// Pure pursuit from the rear axle with the understeer feed-forward.
fn pure_pursuit(
    path: &Path,
    state: &VehicleState,
    segment_hint: usize,
    params: &DriverParams,
    vehicle: &VehicleParams,
) -> Aim {
    let (sin_heading, cos_heading) = state.heading.sin_cos();
    let b = vehicle.cg_to_rear;
    let rear_axle = [state.x - b * cos_heading, state.y - b * sin_heading];
    let speed = state.speed.max(0.0);
    let look_ahead = (params.preview_time_s * speed).max(params.min_preview_m);
    let window = 20.0 + look_ahead;

    let centre = path.project([state.x, state.y], segment_hint, window);
    let rear = path.project(rear_axle, segment_hint, window);

    let target = path.point_at(rear.arc_length + look_ahead);
    let (dx, dy) = (target[0] - rear_axle[0], target[1] - rear_axle[1]);
    let distance = dx.hypot(dy).max(1e-3);
    let bearing_sin = (cos_heading * dy - sin_heading * dx) / distance;
    let curvature = 2.0 * bearing_sin / distance;
    let mut command = (vehicle.wheelbase() * curvature).atan();
    if params.understeer_feedforward {
        command += vehicle.understeer_gradient() * speed * speed * curvature;
    }
    Aim {
        command,
        segment_hint: rear.segment,
        lateral_deviation: centre.lateral_offset,
    }
}
