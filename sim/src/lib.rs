//! Ground truth for sideslip: a vehicle simulator richer than the filter's
//! model, standard manoeuvres and sensor noise models (SPEC §5), with the
//! sample-log CSV writer of SPEC §7.
//!
//! - [`vehicle`]: nonlinear single-track truth model with Pacejka tyres
//!   ([`tyre`]), load transfer and RK4 integration.
//! - [`driver`] and [`path`]: pure-pursuit steering and PI speed control.
//! - [`manoeuvre`]: double lane change, slalom, constant radius, step steer;
//!   roads; the [`Scenario`].
//! - [`truth`]: the clean run at 100 Hz.
//! - [`noise`]: sensor synthesis with Gaussian and non-Gaussian noise models.
//! - [`output`]: [`Run`], [`SimSample`], vehicle ids and the CSV writer.
//! - [`rng`]: the seeded PRNG (no external dependencies).
//!
//! ```
//! use sideslip_sim::{simulate, Scenario, SensorConfig, Road};
//! let scenario = Scenario::new("double-lane-change".parse()?, Road::Wet);
//! let sensors = SensorConfig::new("contaminated".parse()?);
//! let run = simulate(&scenario, &sensors, "car-1", 7)?;
//! assert_eq!(run.samples.len(), 2000);
//! # Ok::<(), sideslip_sim::SimError>(())
//! ```

#![warn(missing_docs)]

pub mod driver;
pub mod error;
pub mod manoeuvre;
pub mod noise;
pub mod output;
pub mod path;
pub mod rng;
pub mod truth;
pub mod tyre;
pub mod vehicle;

pub use driver::DriverParams;
pub use error::SimError;
pub use manoeuvre::{ConstantRadius, DoubleLaneChange, Manoeuvre, Road, Scenario, Slalom, StepSteer};
pub use noise::{synthesize, ChannelStd, ImpulsiveParams, NoiseModel, SensorConfig, WheelSlipParams};
pub use output::{validate_vehicle_id, write_csv, Run, SimSample, CSV_HEADER};
pub use truth::{simulate_truth, Truth, TruthSample};
pub use tyre::{StiffnessVsFriction, TyreShape};
pub use vehicle::VehicleParams;

/// Simulates `scenario` and synthesises its sensors with `sensors` noise
/// from `seed`: the same arguments always give bit-identical output.
pub fn simulate(
    scenario: &Scenario,
    sensors: &SensorConfig,
    vehicle_id: &str,
    seed: u64,
) -> Result<Run, SimError> {
    validate_vehicle_id(vehicle_id)?;
    sensors.validate()?;
    let truth = simulate_truth(scenario)?;
    synthesize(&truth, sensors, vehicle_id, seed)
}

/// The noise seed of fleet vehicle `index` derived from `base_seed`
/// (SplitMix64-mixed: distinct indices give distinct, unrelated seeds).
pub fn vehicle_seed(base_seed: u64, index: u64) -> u64 {
    rng::derive_seed(base_seed, index.wrapping_add(1))
}

/// The id of fleet vehicle `index`: `{prefix}-{index:04}` (validated).
pub fn fleet_vehicle_id(prefix: &str, index: u64) -> Result<String, SimError> {
    let id = format!("{prefix}-{index:04}");
    validate_vehicle_id(&id)?;
    Ok(id)
}

/// Vehicle `index` of a fleet: the shared truth of `truth` with that
/// vehicle's own noise, seeded by [`vehicle_seed`]`(base_seed, index)` and
/// named by [`fleet_vehicle_id`]`(id_prefix, index)`. Simulate the truth once
/// with [`simulate_truth`] and call this for every vehicle.
pub fn fleet_vehicle(
    truth: &Truth,
    sensors: &SensorConfig,
    id_prefix: &str,
    base_seed: u64,
    index: u64,
) -> Result<Run, SimError> {
    let id = fleet_vehicle_id(id_prefix, index)?;
    synthesize(truth, sensors, &id, vehicle_seed(base_seed, index))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn short_scenario() -> Scenario {
        Scenario {
            duration_s: 8.0,
            ..Scenario::default()
        }
    }

    fn csv_bytes(run: &Run) -> Vec<u8> {
        let mut bytes = Vec::new();
        write_csv(&mut bytes, std::slice::from_ref(run)).unwrap();
        bytes
    }

    #[test]
    fn same_scenario_and_seed_give_bit_identical_output() {
        let scenario = short_scenario();
        for model in NoiseModel::NAMES {
            let sensors = SensorConfig::new(model.parse().unwrap());
            let first = simulate(&scenario, &sensors, "car-1", 1234).unwrap();
            let second = simulate(&scenario, &sensors, "car-1", 1234).unwrap();
            let identical = first.samples.iter().zip(&second.samples).all(|(a, b)| {
                [a.steer, a.ax, a.yaw_rate, a.ay, a.speed, a.true_beta]
                    .iter()
                    .zip([b.steer, b.ax, b.yaw_rate, b.ay, b.speed, b.true_beta])
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            });
            assert!(identical, "{model}");
            assert_eq!(csv_bytes(&first), csv_bytes(&second));
        }
    }

    #[test]
    fn different_seeds_give_different_noise_but_the_same_truth() {
        let scenario = short_scenario();
        let sensors = SensorConfig::new(NoiseModel::contaminated());
        let first = simulate(&scenario, &sensors, "car-1", 1).unwrap();
        let second = simulate(&scenario, &sensors, "car-1", 2).unwrap();
        let differing = first
            .samples
            .iter()
            .zip(&second.samples)
            .filter(|(a, b)| a.yaw_rate != b.yaw_rate && a.ay != b.ay && a.speed != b.speed)
            .count();
        assert!(differing > first.samples.len() * 99 / 100);
        assert!(first
            .samples
            .iter()
            .zip(&second.samples)
            .all(|(a, b)| a.true_beta == b.true_beta && a.true_speed == b.true_speed));
    }

    #[test]
    fn fleet_vehicles_are_reproducible_and_distinct() {
        let truth = simulate_truth(&short_scenario()).unwrap();
        let sensors = SensorConfig::default();
        let runs: Vec<Run> = (0..4)
            .map(|k| fleet_vehicle(&truth, &sensors, "fleet", 99, k).unwrap())
            .collect();
        assert_eq!(runs[2].vehicle_id, "fleet-0002");
        assert_eq!(runs[2], fleet_vehicle(&truth, &sensors, "fleet", 99, 2).unwrap());
        for i in 0..runs.len() {
            for j in i + 1..runs.len() {
                assert_ne!(runs[i].samples[5].yaw_rate, runs[j].samples[5].yaw_rate);
            }
        }
        assert_ne!(vehicle_seed(99, 0), vehicle_seed(100, 0));
        assert!(fleet_vehicle_id("bad prefix", 0).is_err());
    }

    #[test]
    fn gaussian_sensor_residuals_have_nominal_std() {
        let scenario = Scenario::default();
        let sensors = SensorConfig::default();
        let run = simulate(&scenario, &sensors, "car-1", 5).unwrap();
        let truth = simulate_truth(&scenario).unwrap();
        let count = run.samples.len() as f64;
        let rms = |residual: &dyn Fn(usize) -> f64| {
            ((0..run.samples.len()).map(|i| residual(i).powi(2)).sum::<f64>() / count).sqrt()
        };
        let yaw = rms(&|i| run.samples[i].yaw_rate - run.samples[i].true_yaw_rate);
        let ay = rms(&|i| run.samples[i].ay - truth.samples[i].ay);
        let speed = rms(&|i| run.samples[i].speed - run.samples[i].true_speed);
        let steer = rms(&|i| run.samples[i].steer - truth.samples[i].hand_wheel_angle);
        // 2000 samples: the RMS is within ~5 % of σ.
        assert!((yaw / 0.005 - 1.0).abs() < 0.06, "yaw {yaw}");
        assert!((ay / 0.05 - 1.0).abs() < 0.06, "ay {ay}");
        assert!((speed / 0.05 - 1.0).abs() < 0.06, "speed {speed}");
        assert!((steer / 0.002 - 1.0).abs() < 0.06, "steer {steer}");
        // The truth columns are the clean truth; steer is the hand-wheel angle.
        let sample = &truth.samples[500];
        assert_eq!(run.samples[500].true_beta, sample.sideslip);
        assert_eq!(
            sample.hand_wheel_angle,
            sample.controls.road_wheel_angle * scenario.vehicle.steering_ratio
        );
    }

    #[test]
    fn wheel_slip_only_biases_speed_upwards() {
        let truth = simulate_truth(&Scenario::default()).unwrap();
        let sensors = SensorConfig::new("wheel-slip".parse().unwrap());
        let (mut speed_bias, mut yaw_bias) = (0.0, 0.0);
        let seeds = 10;
        for seed in 0..seeds {
            let run = synthesize(&truth, &sensors, "v", seed).unwrap();
            let count = run.samples.len() as f64;
            let bias = run.samples.iter().map(|s| s.speed - s.true_speed).sum::<f64>() / count;
            // Each run's bias is non-negative up to the Gaussian part (σ/√n ≈ 0.001).
            assert!(bias > -0.005, "seed {seed}: speed bias {bias}");
            speed_bias += bias / seeds as f64;
            yaw_bias += run
                .samples
                .iter()
                .map(|s| s.yaw_rate - s.true_yaw_rate)
                .sum::<f64>()
                / count
                / seeds as f64;
        }
        // Expected mean bias ≈ 0.15 m/s (minus the start-up from zero bias).
        assert!(speed_bias > 0.07, "speed bias {speed_bias}");
        assert!(yaw_bias.abs() < 0.0005, "yaw bias {yaw_bias}");
    }

    #[test]
    fn invalid_inputs_give_errors_not_panics() {
        let sensors = SensorConfig::default();
        assert!(simulate(&Scenario::default(), &sensors, "", 0).is_err());
        let bad = Scenario::default().with_friction(f64::NAN);
        assert!(simulate(&bad, &sensors, "car", 0).is_err());
        let mut scenario = Scenario::default();
        scenario.vehicle.yaw_inertia = 0.0;
        let error = simulate(&scenario, &sensors, "car", 0).unwrap_err();
        assert!(error.to_string().contains("vehicle.yaw_inertia"));
    }
}
