//! Ground truth for sideslip: a vehicle simulator richer than the filter's
//! model, standard manoeuvres and sensor noise models (SPEC §5), with the
//! sample-log CSV writer of SPEC §7.
//!
//! - [`vehicle`]: nonlinear single-track truth model with Pacejka tyres
//!   and their relaxation ([`tyre`]), load transfer, body roll ([`roll`])
//!   and RK4 integration.
//! - [`driver`] and [`path`]: pure-pursuit steering and PI speed control.
//! - [`manoeuvre`]: double lane change, slalom, constant radius, step steer;
//!   roads; the [`Scenario`].
//! - [`truth`]: the clean run at 100 Hz.
//! - [`noise`]: sensor synthesis with Gaussian and non-Gaussian noise models,
//!   the accelerometer's bias ([`bias`]).
//!
//! The defaults are no kinder than a real car: the body rolls (the lateral
//! accelerometer reads `a_y·cos φ + g·sin φ`), the tyre forces lag the slip
//! angles, and the a_y sensor has a bias. [`Scenario::ideal`] and
//! [`SensorConfig::ideal`] switch all three off (SPEC §5.10).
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

pub mod bias;
pub mod driver;
pub mod error;
pub mod manoeuvre;
pub mod noise;
pub mod output;
pub mod path;
pub mod rng;
pub mod roll;
pub mod truth;
pub mod tyre;
pub mod vehicle;

pub use bias::AccelBias;
pub use driver::DriverParams;
pub use error::SimError;
pub use manoeuvre::{ConstantRadius, DoubleLaneChange, Manoeuvre, Road, Scenario, Slalom, StepSteer};
pub use noise::{synthesize, ChannelStd, ImpulsiveParams, NoiseModel, SensorConfig, WheelSlipParams};
pub use output::{validate_vehicle_id, write_csv, Run, SimSample, CSV_HEADER};
pub use roll::RollParams;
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
        // The a_y noise is what is left after the body-fixed reading and the
        // bias's offset (its walk adds ≈ 0.003 m/s² RMS over 20 s).
        let ay = rms(&|i| run.samples[i].ay - truth.samples[i].measured_ay - sensors.ay_bias.offset);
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

    /// One sample of each channel plus truth, as the CSV writes it.
    fn row(sample: &SimSample) -> [f64; 8] {
        sample.csv_values()
    }

    #[test]
    fn ideal_settings_reproduce_the_previous_simulator() {
        // Rows of `cargo run -p sideslip-sim --example summary -- <manoeuvre> dry <noise> 42`
        // written by the simulator before roll, relaxation and bias (commit
        // d5f7fdc, x86_64 Linux). The whole 60-run CSV set (4 manoeuvres × 3
        // roads × 5 noise models) was byte-identical with `summary ideal`;
        // the tolerance only allows for another platform's libm.
        let cases: [(&str, &str, usize, [f64; 8]); 3] = [
            (
                "double-lane-change",
                "gaussian",
                250,
                [
                    0.6669448771397912,
                    0.008847498039580876,
                    0.2498095850398978,
                    5.2910560819869366,
                    22.124870795338655,
                    0.256654044940692,
                    -0.014909785968864678,
                    22.14438431404421,
                ],
            ),
            (
                "double-lane-change",
                "gaussian",
                600,
                [
                    0.5202404050770275,
                    0.13911160950386015,
                    0.22125298653688702,
                    5.392226252028053,
                    22.077019630421592,
                    0.22470754070727555,
                    -0.02102743224132231,
                    22.10321849097117,
                ],
            ),
            (
                "constant-radius",
                "contaminated",
                1500,
                [
                    1.3031627842303148,
                    -0.06741802057487971,
                    0.347419019491959,
                    4.7713928586511845,
                    13.854776307874952,
                    0.34558567921208144,
                    0.012602920673293015,
                    13.88811917036942,
                ],
            ),
        ];
        for (manoeuvre, noise, index, expected) in cases {
            let scenario = Scenario::new(manoeuvre.parse().unwrap(), Road::Dry).ideal();
            let sensors = SensorConfig::new(noise.parse().unwrap()).ideal();
            let run = simulate(&scenario, &sensors, "sim-1", 42).unwrap();
            for (value, old) in row(&run.samples[index]).iter().zip(expected) {
                assert!(
                    (value - old).abs() <= 1e-12 * old.abs().max(1.0),
                    "{manoeuvre} {noise} sample {index}: {value} vs {old}"
                );
            }
        }
        // And the realistic defaults do differ from it.
        let realistic = simulate(&Scenario::default(), &SensorConfig::default(), "sim-1", 42).unwrap();
        assert!((realistic.samples[250].ay - 5.2910560819869366).abs() > 0.1);
    }

    #[test]
    fn the_ay_bias_is_the_mean_of_the_ay_error_and_touches_nothing_else() {
        let truth = simulate_truth(&Scenario::default()).unwrap();
        let unbiased = SensorConfig::default().ideal();
        let mean_error = |run: &Run| {
            run.samples
                .iter()
                .zip(&truth.samples)
                .map(|(sample, clean)| sample.ay - clean.measured_ay)
                .sum::<f64>()
                / run.samples.len() as f64
        };
        // σ/√n ≈ 0.0011 m/s² for the noise; the default walk adds ≈ 0.003 m/s².
        let reference = synthesize(&truth, &unbiased, "v", 8).unwrap();
        assert!(mean_error(&reference).abs() < 0.004, "{}", mean_error(&reference));
        let default = synthesize(&truth, &SensorConfig::default(), "v", 8).unwrap();
        assert!(
            (mean_error(&default) - 0.1).abs() < 0.012,
            "{}",
            mean_error(&default)
        );
        let constant = SensorConfig {
            ay_bias: AccelBias {
                offset: -0.25,
                random_walk: 0.0,
            },
            ..unbiased
        };
        let biased = synthesize(&truth, &constant, "v", 8).unwrap();
        assert!(
            (mean_error(&biased) + 0.25).abs() < 0.004,
            "{}",
            mean_error(&biased)
        );
        for (with, without) in biased.samples.iter().zip(&reference.samples) {
            // The same noise draws: only the offset is added to a_y.
            assert!((with.ay - without.ay + 0.25).abs() < 1e-12);
            let (mut with_row, mut without_row) = (row(with), row(without));
            with_row[3] = 0.0;
            without_row[3] = 0.0;
            assert_eq!(with_row.map(f64::to_bits), without_row.map(f64::to_bits));
        }
    }

    #[test]
    fn the_accelerometer_reads_the_roll_s_gravity_term_in_a_steady_turn() {
        let scenario = Scenario::new("constant-radius".parse().unwrap(), Road::Dry);
        let truth = simulate_truth(&scenario).unwrap();
        let run = synthesize(&truth, &SensorConfig::default().ideal(), "v", 3).unwrap();
        let gradient = scenario.vehicle.roll.roll_gradient();
        // The last 5 s, settled on the circle.
        let settled = truth.samples.len() - 500..truth.samples.len();
        let count = settled.len() as f64;
        let (mut excess, mut expected) = (0.0, 0.0);
        for i in settled {
            let clean = &truth.samples[i];
            excess += (run.samples[i].ay - clean.ay) / count;
            expected += vehicle::GRAVITY * (gradient * clean.ay).sin() / count;
        }
        // ≈ 0.46 m/s² at a_y ≈ 5.4 m/s²; the noise mean is ≈ 0.002 m/s².
        assert!(expected > 0.4, "{expected}");
        assert!(
            (excess / expected - 1.0).abs() < 0.03,
            "excess {excess} vs g·sin φ_ss {expected}"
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
