//! The truth run (SPEC §5): drives the [`TruthModel`] with the
//! [`Driver`] through a [`Scenario`], integrating with RK4 at
//! `sample_rate_hz · substeps` (default 1 kHz) and recording the clean
//! signals at the sample rate (default 100 Hz, first sample at t = 0):
//! the state (with roll and relaxed tyre forces, SPEC §5.7–§5.8), the
//! planar a_y and what a body-fixed accelerometer reads of it.
//! The driver is evaluated at every integration step (zero-order hold over
//! the step). Sensor noise is added separately ([`crate::noise`]), so one
//! truth run can serve many noise seeds.

use crate::driver::Driver;
use crate::error::SimError;
use crate::manoeuvre::Scenario;
use crate::vehicle::{Controls, TruthModel, VehicleState};

/// Extra path length generated beyond what the run can cover (m).
const PATH_MARGIN_M: f64 = 100.0;

/// One clean (noise-free) sample of the truth run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Time since the start of the run (µs).
    pub t_us: i64,
    /// The vehicle state at this instant.
    pub state: VehicleState,
    /// Sideslip at the centre of mass β = atan2(v, u) (rad).
    pub sideslip: f64,
    /// The controls applied from this instant.
    pub controls: Controls,
    /// Hand-wheel angle δ·steering_ratio (rad).
    pub hand_wheel_angle: f64,
    /// Longitudinal specific force `u̇ − v·r` (m/s²).
    pub ax: f64,
    /// Lateral specific force at the centre of mass in the road plane,
    /// `v̇ + u·r` (m/s²): the true a_y.
    pub ay: f64,
    /// The clean reading of the body-fixed lateral accelerometer,
    /// `a_y·cos φ + g·sin φ` (m/s², SPEC §5.7; equal to `ay` without roll).
    /// The sensor channel `ay` is this plus bias and noise.
    pub measured_ay: f64,
    /// Front slip angle (rad).
    pub front_slip: f64,
    /// Rear slip angle (rad).
    pub rear_slip: f64,
    /// Front axle lateral force acting on the vehicle (N, relaxed; SPEC §5.8).
    pub front_lateral_force: f64,
    /// Rear axle lateral force acting on the vehicle (N, relaxed).
    pub rear_lateral_force: f64,
    /// Signed lateral deviation of the centre of mass from the reference
    /// path (m, left positive; 0 for open-loop manoeuvres).
    pub lateral_deviation: f64,
}

/// The clean result of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// The scenario that produced it.
    pub scenario: Scenario,
    /// One sample per output period.
    pub samples: Vec<TruthSample>,
}

impl Truth {
    /// Largest |β| over the run (rad).
    pub fn max_abs_sideslip(&self) -> f64 {
        self.samples.iter().map(|s| s.sideslip.abs()).fold(0.0, f64::max)
    }

    /// Largest |a_y| over the run (m/s²).
    pub fn max_abs_ay(&self) -> f64 {
        self.samples.iter().map(|s| s.ay.abs()).fold(0.0, f64::max)
    }

    /// Largest |roll angle| over the run (rad).
    pub fn max_abs_roll_angle(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.state.roll_angle.abs())
            .fold(0.0, f64::max)
    }

    /// Largest |lateral deviation| from the reference path (m).
    pub fn max_abs_lateral_deviation(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.lateral_deviation.abs())
            .fold(0.0, f64::max)
    }
}

/// Runs the scenario without sensor noise.
pub fn simulate_truth(scenario: &Scenario) -> Result<Truth, SimError> {
    scenario.validate()?;
    let model = TruthModel::new(scenario.vehicle, &scenario.tyre, scenario.friction)?;
    let speed = scenario.manoeuvre.entry_speed();
    let path_length = speed * scenario.duration_s * 1.2 + PATH_MARGIN_M;
    let steering = scenario.manoeuvre.steering(path_length)?;
    let mut driver = Driver::new(
        scenario.driver,
        steering,
        scenario.vehicle,
        scenario.friction,
        speed,
    );

    let sample_count = scenario.sample_count();
    let substeps = scenario.substeps as usize;
    let period_us = scenario.sample_period_us();
    let dt = scenario.integration_step_s();
    let mut state = VehicleState {
        speed,
        ..VehicleState::default()
    };
    let mut samples = Vec::with_capacity(sample_count);

    for sample_index in 0..sample_count {
        for substep in 0..substeps {
            let step = sample_index * substeps + substep;
            let time_s = step as f64 * dt;
            let controls = driver.update(time_s, &state, dt);
            if substep == 0 {
                let evaluation = model.evaluate(&state, &controls);
                samples.push(TruthSample {
                    t_us: sample_index as i64 * period_us,
                    state,
                    sideslip: state.sideslip(),
                    controls,
                    hand_wheel_angle: controls.road_wheel_angle * scenario.vehicle.steering_ratio,
                    ax: evaluation.ax,
                    ay: evaluation.ay,
                    measured_ay: evaluation.measured_ay,
                    front_slip: evaluation.front_slip,
                    rear_slip: evaluation.rear_slip,
                    front_lateral_force: evaluation.front_lateral_force,
                    rear_lateral_force: evaluation.rear_lateral_force,
                    lateral_deviation: driver.lateral_deviation(),
                });
            }
            state = model.step_rk4(&state, &controls, dt);
            if !state.is_finite() {
                return Err(SimError::NonFiniteState { time_s: time_s + dt });
            }
        }
    }
    Ok(Truth {
        scenario: scenario.clone(),
        samples,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manoeuvre::{DoubleLaneChange, Manoeuvre, Road, StepSteer};

    #[test]
    fn sample_times_are_exactly_100_hz_from_zero() {
        let truth = simulate_truth(&Scenario::default()).unwrap();
        assert_eq!(truth.samples.len(), 2000);
        assert_eq!(truth.samples[0].t_us, 0);
        for pair in truth.samples.windows(2) {
            assert_eq!(pair[1].t_us - pair[0].t_us, 10_000);
        }
    }

    #[test]
    fn steady_state_yaw_rate_gain_matches_linear_single_track() {
        // Small step (0.5° road wheel) at 20 m/s: a_y ≈ 0.85 m/s².
        let speed = 20.0;
        let delta = 0.5f64.to_radians();
        let scenario = Scenario {
            manoeuvre: Manoeuvre::StepSteer(StepSteer {
                entry_speed_mps: speed,
                road_wheel_angle_rad: delta,
                step_time_s: 0.5,
            }),
            duration_s: 6.0,
            ..Scenario::default()
        };
        let truth = simulate_truth(&scenario).unwrap();
        let last = truth.samples.last().unwrap();
        assert!(last.ay.abs() < 1.5, "not a low-a_y test: {}", last.ay);
        let measured_gain = last.state.yaw_rate / delta;
        let linear_gain = scenario.vehicle.linear_yaw_rate_gain(last.state.speed);
        let relative = measured_gain / linear_gain - 1.0;
        assert!(
            relative.abs() < 0.02,
            "gain {measured_gain} vs linear {linear_gain}"
        );
        // Settled: the yaw rate no longer changes.
        let before = truth.samples[truth.samples.len() - 50].state.yaw_rate;
        assert!((last.state.yaw_rate - before).abs() < 1e-4 * last.state.yaw_rate.abs());
        // And the speed controller holds the entry speed.
        assert!((last.state.speed - speed).abs() < 0.05);

        // At a_y ≈ 3.4 m/s² (2° step) the tyres are visibly nonlinear: the
        // truth's gain falls below the linear one (the filter faces model error).
        let scenario = Scenario {
            manoeuvre: Manoeuvre::StepSteer(StepSteer {
                entry_speed_mps: speed,
                road_wheel_angle_rad: 4.0 * delta,
                step_time_s: 0.5,
            }),
            ..scenario
        };
        let last = *simulate_truth(&scenario).unwrap().samples.last().unwrap();
        let relative =
            last.state.yaw_rate / (4.0 * delta) / scenario.vehicle.linear_yaw_rate_gain(last.state.speed)
                - 1.0;
        assert!(
            (-0.05..-0.005).contains(&relative),
            "relative gain error {relative}"
        );
    }

    #[test]
    fn double_lane_change_at_80_kmh_dry_tracks_and_is_stable() {
        let scenario = Scenario::default();
        let dlc = DoubleLaneChange::default();
        let truth = simulate_truth(&scenario).unwrap();
        assert!(
            truth.max_abs_sideslip() < 0.1,
            "beta {}",
            truth.max_abs_sideslip()
        );
        assert!(
            truth.max_abs_lateral_deviation() < 0.75,
            "deviation {}",
            truth.max_abs_lateral_deviation()
        );
        // It actually changed lanes: the centre of mass is inside lane 3
        // over section 3, and back in lane 5 at the end of section 5.
        let starts = dlc.section_starts();
        let [_, third, fifth] = dlc.lane_widths();
        let offset = dlc.centre_offset();
        let in_section = |low: f64, high: f64| {
            truth
                .samples
                .iter()
                .filter(move |s| s.state.x >= low && s.state.x <= high)
        };
        for sample in in_section(starts[2], starts[3]) {
            assert!(
                (sample.state.y - offset).abs() < 0.5 * third,
                "outside lane 3 at x {}: y {}",
                sample.state.x,
                sample.state.y
            );
        }
        for sample in in_section(starts[5] - 1.0, starts[5]) {
            assert!(sample.state.y.abs() < 0.5 * fifth);
        }
        assert!(truth.max_abs_ay() > 3.0, "too gentle: {}", truth.max_abs_ay());
        let last = truth.samples.last().unwrap();
        assert!(last.state.y.abs() < 0.2 && last.sideslip.abs() < 0.005);
    }

    #[test]
    fn every_manoeuvre_on_every_road_stays_finite() {
        for name in Manoeuvre::NAMES {
            for road in [Road::Dry, Road::Wet, Road::Snow] {
                let scenario = Scenario::new(name.parse().unwrap(), road);
                let truth = simulate_truth(&scenario).unwrap();
                assert!(truth.samples.iter().all(|s| s.state.is_finite()
                    && s.sideslip.is_finite()
                    && s.ax.is_finite()
                    && s.ay.is_finite()));
            }
        }
    }

    #[test]
    fn steady_turn_rolls_by_the_configured_gradient() {
        let scenario = Scenario::new("constant-radius".parse().unwrap(), Road::Dry);
        let truth = simulate_truth(&scenario).unwrap();
        let roll = scenario.vehicle.roll;
        let degrees_per_g = roll.roll_gradient() * crate::vehicle::GRAVITY * 180.0 / std::f64::consts::PI;
        assert!((4.0..6.0).contains(&degrees_per_g), "{degrees_per_g} deg/g");
        for sample in &truth.samples[truth.samples.len() - 500..] {
            // Left-hand circle: a_y > 0 and the body leans outwards, φ > 0.
            let steady = roll.roll_gradient() * sample.ay;
            assert!(sample.ay > 4.0 && steady > 0.0);
            assert!(
                (sample.state.roll_angle / steady - 1.0).abs() < 0.02,
                "φ {} vs φ_ss {steady}",
                sample.state.roll_angle
            );
            let gravity_term = crate::vehicle::GRAVITY * sample.state.roll_angle.sin();
            let cosine_loss = sample.ay * (1.0 - sample.state.roll_angle.cos());
            assert!((sample.measured_ay - sample.ay - (gravity_term - cosine_loss)).abs() < 1e-12);
            assert!(sample.measured_ay > sample.ay + 0.4);
        }
    }

    #[test]
    fn ideal_scenario_has_no_roll_and_instantaneous_forces() {
        let scenario = Scenario::new("slalom".parse().unwrap(), Road::Dry).ideal();
        let truth = simulate_truth(&scenario).unwrap();
        let model = TruthModel::new(scenario.vehicle, &scenario.tyre, scenario.friction).unwrap();
        for sample in &truth.samples {
            assert_eq!((sample.state.roll_angle, sample.state.roll_rate), (0.0, 0.0));
            assert_eq!(sample.measured_ay.to_bits(), sample.ay.to_bits());
            let evaluation = model.evaluate(&sample.state, &sample.controls);
            assert_eq!(sample.front_lateral_force, evaluation.steady_front_lateral_force);
            assert_eq!(sample.rear_lateral_force, evaluation.steady_rear_lateral_force);
        }
        // The realistic default lags: somewhere in the slalom the applied
        // force differs from the steady one by more than 100 N.
        let scenario = Scenario::new("slalom".parse().unwrap(), Road::Dry);
        let truth = simulate_truth(&scenario).unwrap();
        let model = TruthModel::new(scenario.vehicle, &scenario.tyre, scenario.friction).unwrap();
        let largest_lag = truth
            .samples
            .iter()
            .map(|s| {
                let steady = model.evaluate(&s.state, &s.controls).steady_front_lateral_force;
                (s.front_lateral_force - steady).abs()
            })
            .fold(0.0, f64::max);
        assert!(largest_lag > 100.0, "largest lag {largest_lag} N");
        assert!(truth.max_abs_roll_angle() > 0.05);
    }

    #[test]
    fn constant_radius_settles_on_the_circle() {
        let scenario = Scenario::new("constant-radius".parse().unwrap(), Road::Dry);
        let truth = simulate_truth(&scenario).unwrap();
        let last = truth.samples.last().unwrap();
        let speed = last.state.speed;
        let expected_yaw_rate = speed / 40.0;
        assert!((last.state.yaw_rate / expected_yaw_rate - 1.0).abs() < 0.03);
        assert!(last.lateral_deviation.abs() < 0.5);
    }
}
