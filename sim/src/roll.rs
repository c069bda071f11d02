//! Body roll of the truth vehicle and what it does to a body-fixed lateral
//! accelerometer (SPEC §5.7).
//!
//! The sprung mass m_s rolls about the roll axis, its centre of mass a
//! height h' (the roll arm) above the axis. Lateral acceleration a_y (the
//! centre of mass's, left positive) drives a second-order roll model
//!
//! ```text
//! I_φ·φ̈ = m_s·h'·a_y + m_s·g·h'·φ − k_φ·φ − c_φ·φ̇
//! ```
//!
//! with roll stiffness k_φ and damping c_φ. φ is the roll angle about the
//! forward body axis, right-handed: positive φ lifts the left side, which is
//! how the body leans (outwards) in a left turn (a_y > 0). The steady-state
//! roll gradient is `φ/a_y = m_s·h' / (k_φ − m_s·g·h')`. The roll does not
//! feed back into the planar dynamics (no lateral load transfer).
//!
//! A lateral accelerometer fixed to the body has its axis tilted by φ, so it
//! reads the specific force `a_y·cos φ + g·sin φ`.

use crate::error::{check_non_negative, check_positive, check_range, SimError};
use crate::vehicle::GRAVITY;

/// Largest accepted steady-state roll gradient (rad per m/s²): about 28° of
/// roll at 1 g, beyond any road vehicle (the estimator's limit, SPEC §1.5).
pub const MAX_ROLL_GRADIENT: f64 = 0.05;

/// Roll parameters of the sprung mass (SPEC §5.7). The defaults are a
/// mid-size passenger car with a steady-state roll gradient of about 4.9°
/// per g and a roll mode at about 1.7 Hz with damping ratio about 0.39.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollParams {
    /// Sprung mass m_s (kg, at most the vehicle's mass). Default 1350.
    pub sprung_mass: f64,
    /// Height h' of the sprung mass's centre of mass above the roll axis
    /// (m). 0 makes the body rigid: no roll at all. Default 0.45.
    pub roll_arm: f64,
    /// Roll stiffness k_φ of both axles together (N·m/rad). Default 75 000.
    pub roll_stiffness: f64,
    /// Roll damping c_φ (N·m·s/rad). Default 5 000.
    pub roll_damping: f64,
    /// Roll inertia I_φ of the sprung mass about the roll axis (kg·m²).
    /// Default 600.
    pub roll_inertia: f64,
}

impl Default for RollParams {
    fn default() -> Self {
        Self {
            sprung_mass: 1350.0,
            roll_arm: 0.45,
            roll_stiffness: 75_000.0,
            roll_damping: 5_000.0,
            roll_inertia: 600.0,
        }
    }
}

impl RollParams {
    /// The defaults with a zero roll arm: the body never rolls and the
    /// accelerometer reads the planar a_y (the simulator before SPEC §5.7).
    pub fn rigid() -> Self {
        Self {
            roll_arm: 0.0,
            ..Self::default()
        }
    }

    /// `true` if the roll arm is zero (no roll moment, no roll).
    pub fn is_rigid(&self) -> bool {
        self.roll_arm == 0.0
    }

    /// Checks each value and that the roll is stable (k_φ > m_s·g·h') with
    /// a gradient of at most [`MAX_ROLL_GRADIENT`]. `vehicle_mass` bounds
    /// the sprung mass.
    pub fn validate(&self, vehicle_mass: f64) -> Result<(), SimError> {
        check_range(
            "vehicle.roll.sprung_mass",
            self.sprung_mass,
            f64::MIN_POSITIVE,
            vehicle_mass,
            "a finite mass > 0 and <= vehicle.mass (kg)",
        )?;
        check_range(
            "vehicle.roll.roll_arm",
            self.roll_arm,
            0.0,
            2.0,
            "a height of the sprung mass above the roll axis in [0, 2] (m; 0 = no roll)",
        )?;
        check_positive(
            "vehicle.roll.roll_stiffness",
            self.roll_stiffness,
            "a finite roll stiffness > 0 (N·m/rad)",
        )?;
        check_non_negative(
            "vehicle.roll.roll_damping",
            self.roll_damping,
            "a finite roll damping >= 0 (N·m·s/rad)",
        )?;
        check_positive(
            "vehicle.roll.roll_inertia",
            self.roll_inertia,
            "a finite roll inertia > 0 (kg·m²)",
        )?;
        let gradient = self.roll_gradient();
        if self.effective_stiffness() <= 0.0 || !(0.0..=MAX_ROLL_GRADIENT).contains(&gradient) {
            return Err(SimError::InvalidParameter {
                name: "vehicle.roll.roll_stiffness",
                value: self.roll_stiffness,
                expected: "a roll stiffness well above sprung_mass·g·roll_arm, so that the roll \
                           gradient m_s·h'/(k_φ − m_s·g·h') is at most 0.05 rad per m/s²",
            });
        }
        Ok(())
    }

    /// Roll stiffness less the gravity moment of the tilted sprung mass,
    /// `k_φ − m_s·g·h'` (N·m/rad).
    pub fn effective_stiffness(&self) -> f64 {
        self.roll_stiffness - self.sprung_mass * GRAVITY * self.roll_arm
    }

    /// Steady-state roll gradient `φ/a_y = m_s·h' / (k_φ − m_s·g·h')` (rad
    /// per m/s²; multiply by g for rad per g).
    pub fn roll_gradient(&self) -> f64 {
        self.sprung_mass * self.roll_arm / self.effective_stiffness()
    }

    /// Undamped natural frequency of the roll mode, `√((k_φ − m_s·g·h')/I_φ)`
    /// (rad/s).
    pub fn natural_frequency(&self) -> f64 {
        (self.effective_stiffness() / self.roll_inertia).sqrt()
    }

    /// Damping ratio of the roll mode, `c_φ / (2·√((k_φ − m_s·g·h')·I_φ))`.
    pub fn damping_ratio(&self) -> f64 {
        self.roll_damping / (2.0 * (self.effective_stiffness() * self.roll_inertia).sqrt())
    }

    /// A bound on the magnitude of the roll mode's eigenvalues,
    /// `c_φ/I_φ + √((k_φ − m_s·g·h')/I_φ)` (1/s), for the step-size check.
    pub fn fastest_rate(&self) -> f64 {
        self.roll_damping / self.roll_inertia + self.natural_frequency()
    }

    /// Roll acceleration φ̈ (rad/s²) at roll angle `roll_angle`, roll rate
    /// `roll_rate` and lateral acceleration `lateral_accel` (m/s²).
    pub fn roll_acceleration(&self, roll_angle: f64, roll_rate: f64, lateral_accel: f64) -> f64 {
        let arm = self.sprung_mass * self.roll_arm;
        (arm * lateral_accel + arm * GRAVITY * roll_angle
            - self.roll_stiffness * roll_angle
            - self.roll_damping * roll_rate)
            / self.roll_inertia
    }
}

/// What a lateral accelerometer fixed to a body rolled by `roll_angle`
/// reads when the centre of mass accelerates at `lateral_accel`:
/// `a_y·cos φ + g·sin φ` (m/s², SPEC §5.7). Exactly `lateral_accel` at
/// zero roll.
pub fn body_fixed_lateral_accel(lateral_accel: f64, roll_angle: f64) -> f64 {
    let (sin_roll, cos_roll) = roll_angle.sin_cos();
    lateral_accel * cos_roll + GRAVITY * sin_roll
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates the roll model under a constant a_y from rest with RK4.
    fn roll_response(params: &RollParams, lateral_accel: f64, duration_s: f64) -> Vec<f64> {
        let dt = 1e-3;
        let steps = (duration_s / dt).round() as usize;
        let derivative =
            |[angle, rate]: [f64; 2]| [rate, params.roll_acceleration(angle, rate, lateral_accel)];
        let mut state = [0.0, 0.0];
        let mut angles = Vec::with_capacity(steps);
        for _ in 0..steps {
            let k1 = derivative(state);
            let k2 = derivative([state[0] + 0.5 * dt * k1[0], state[1] + 0.5 * dt * k1[1]]);
            let k3 = derivative([state[0] + 0.5 * dt * k2[0], state[1] + 0.5 * dt * k2[1]]);
            let k4 = derivative([state[0] + dt * k3[0], state[1] + dt * k3[1]]);
            for i in 0..2 {
                state[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            angles.push(state[0]);
        }
        angles
    }

    #[test]
    fn defaults_are_a_passenger_car() {
        let params = RollParams::default();
        let degrees_per_g = params.roll_gradient() * GRAVITY * 180.0 / std::f64::consts::PI;
        assert!((4.0..6.0).contains(&degrees_per_g), "{degrees_per_g} deg/g");
        let hertz = params.natural_frequency() / (2.0 * std::f64::consts::PI);
        assert!((1.2..2.5).contains(&hertz), "{hertz} Hz");
        assert!((0.2..0.7).contains(&params.damping_ratio()));
        assert!(params.validate(1500.0).is_ok());
    }

    #[test]
    fn step_response_settles_at_the_gradient_with_second_order_overshoot() {
        let params = RollParams::default();
        let lateral_accel = 4.0;
        let angles = roll_response(&params, lateral_accel, 3.0);
        let steady = params.roll_gradient() * lateral_accel;
        let last = *angles.last().unwrap();
        assert!((last / steady - 1.0).abs() < 1e-4, "settled {last} vs {steady}");
        // Outwards in a left turn: positive a_y gives positive roll.
        assert!(steady > 0.0);
        // Overshoot of a second-order system: exp(−πζ/√(1−ζ²)).
        let zeta = params.damping_ratio();
        let expected = (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        let peak = angles.iter().copied().fold(f64::MIN, f64::max);
        let overshoot = peak / steady - 1.0;
        assert!(
            (overshoot - expected).abs() < 0.01,
            "overshoot {overshoot} vs {expected}"
        );
        // The peak comes at half the damped period π/(ω_n·√(1−ζ²)).
        let peak_index = angles.iter().position(|a| *a == peak).unwrap();
        let expected_time = std::f64::consts::PI / (params.natural_frequency() * (1.0 - zeta * zeta).sqrt());
        assert!(((peak_index + 1) as f64 * 1e-3 - expected_time).abs() < 0.005);
    }

    #[test]
    fn rigid_body_never_rolls_and_reads_the_planar_accel() {
        let params = RollParams::rigid();
        assert!(params.is_rigid() && params.validate(1500.0).is_ok());
        assert!(roll_response(&params, 8.0, 1.0).iter().all(|a| *a == 0.0));
        for accel in [-7.5, 0.0, 0.3, 9.0] {
            assert_eq!(body_fixed_lateral_accel(accel, 0.0), accel);
        }
        // A rolled sensor reads the gravity component.
        let roll: f64 = 0.05;
        let reading = body_fixed_lateral_accel(5.0, roll);
        assert!((reading - (5.0 * roll.cos() + GRAVITY * roll.sin())).abs() < 1e-12);
    }

    #[test]
    fn bad_roll_parameters_are_rejected_by_name() {
        let cases = [
            (
                RollParams {
                    sprung_mass: 2000.0,
                    ..RollParams::default()
                },
                "sprung_mass",
            ),
            (
                RollParams {
                    roll_arm: -0.1,
                    ..RollParams::default()
                },
                "roll_arm",
            ),
            (
                RollParams {
                    roll_damping: f64::NAN,
                    ..RollParams::default()
                },
                "roll_damping",
            ),
            (
                RollParams {
                    roll_inertia: 0.0,
                    ..RollParams::default()
                },
                "roll_inertia",
            ),
            // Below the gravity moment m_s·g·h' ≈ 5960 N·m/rad: unstable.
            (
                RollParams {
                    roll_stiffness: 5000.0,
                    ..RollParams::default()
                },
                "roll_stiffness",
            ),
            // Stable but absurdly soft (≈ 0.07 rad per m/s²).
            (
                RollParams {
                    roll_stiffness: 15_000.0,
                    ..RollParams::default()
                },
                "roll_stiffness",
            ),
        ];
        for (params, name) in cases {
            let error = params.validate(1500.0).unwrap_err().to_string();
            assert!(error.contains(name), "{name}: {error}");
        }
    }
}
