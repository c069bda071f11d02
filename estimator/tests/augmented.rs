//! The tracker with the online stiffness scale (SPEC §1.6): it learns a
//! car's true stiffness from the measured channels, estimates β better
//! than the three-state model on a car stiffer than its parameters, and
//! runs in the `Lanes` kernel with the tracker's results bit for bit (the
//! randomised fleets are in `tests/batch.rs`); the smoothers refuse it.

mod common;

use common::{Rng, SENSOR_STD};
use nalgebra::Vector3;
use sideslip_estimator::augmented::LOG_STIFFNESS_SCALE;
use sideslip_estimator::batch::{Lanes, Mode};
use sideslip_estimator::{
    Augmentation, Controls, Model, Sample, SingleTrack, Tracker, TrackerConfig, TrackerFilter, VehicleParams,
};

/// A weaving drive at 20 m/s of a car whose tyres are `stiffer` times
/// stiffer than [`VehicleParams::linear`] (a linear-tyre car): the samples
/// and true β.
fn weaving_drive(stiffer: f64, steps: usize, seed: u64) -> (Vec<Sample>, Vec<f64>) {
    let nominal = VehicleParams::linear();
    let params = VehicleParams {
        cornering_front: nominal.cornering_front * stiffer,
        cornering_rear: nominal.cornering_rear * stiffer,
        ..nominal
    };
    let model = SingleTrack::new(params);
    let mut rng = Rng::new(seed);
    let mut truth = Vector3::new(0.0, 0.0, 20.0);
    let (mut samples, mut betas) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for k in 0..steps {
        let t = k as f64 * 0.01;
        let road_wheel = 0.03 * (2.0 * std::f64::consts::PI * 0.3 * t).sin() + 0.01 * (0.7 * t).cos();
        let controls = Controls {
            steer: road_wheel,
            ax: 0.0,
        };
        if k > 0 {
            for _ in 0..10 {
                truth = model.transition(&truth, &controls, 0.001);
            }
        }
        let z = model.measure(&truth, &controls);
        samples.push(Sample {
            t_us: k as i64 * 10_000,
            steer: road_wheel * params.steering_ratio,
            ax: 0.0,
            yaw_rate: Some(z[0] + SENSOR_STD[0] * rng.normal()),
            ay: Some(z[1] + SENSOR_STD[1] * rng.normal()),
            speed: Some(z[2] + SENSOR_STD[2] * rng.normal()),
        });
        betas.push(truth[1]);
    }
    (samples, betas)
}

/// The linear model with the stiffness scale; [`plain_config`] without.
fn augmented_config() -> TrackerConfig {
    let mut config = plain_config();
    config.vehicle.augment = Augmentation::StiffnessScale;
    config
}

/// The filter on the linear three-state model the drives are simulated
/// with (set explicitly: the default model has the Fiala tyre and the
/// scale).
fn plain_config() -> TrackerConfig {
    TrackerConfig {
        vehicle: VehicleParams::linear(),
        ..TrackerConfig::default()
    }
}

/// RMS of β's error over the second half of the drive.
fn late_beta_rmse(tracker: &mut Tracker, samples: &[Sample], betas: &[f64]) -> f64 {
    let half = samples.len() / 2;
    let mut sum = 0.0;
    for (k, (sample, beta)) in samples.iter().zip(betas).enumerate() {
        let estimate = tracker.step(sample).unwrap();
        if k >= half {
            sum += (estimate.beta - beta).powi(2);
        }
    }
    (sum / (samples.len() - half) as f64).sqrt()
}

#[test]
fn the_scale_converges_to_the_cars_and_beta_improves() {
    let (samples, betas) = weaving_drive(1.5, 6_000, 7);
    let mut plain = Tracker::new(plain_config()).unwrap();
    let mut augmented = Tracker::new(augmented_config()).unwrap();
    let plain_rmse = late_beta_rmse(&mut plain, &samples, &betas);
    let augmented_rmse = late_beta_rmse(&mut augmented, &samples, &betas);
    let TrackerFilter::Augmented(filter) = augmented.filter() else {
        panic!("an augmented config builds an augmented filter");
    };
    let scale = filter.augmented_state()[LOG_STIFFNESS_SCALE].exp();
    assert!((scale - 1.5).abs() < 0.1, "learned scale {scale}, true 1.5");
    assert!(
        augmented_rmse < 0.5 * plain_rmse,
        "β RMSE {augmented_rmse} with the scale vs {plain_rmse} without"
    );
}

/// On a car exactly at its parameters the scale stays at 1. The fourth
/// state is not free there: β's error is a few times the three-state
/// model's (which is exact here), below a fifth of β's RMS.
#[test]
fn a_car_at_its_parameters_keeps_a_unit_scale() {
    let (samples, betas) = weaving_drive(1.0, 6_000, 11);
    let mut augmented = Tracker::new(augmented_config()).unwrap();
    let augmented_rmse = late_beta_rmse(&mut augmented, &samples, &betas);
    let TrackerFilter::Augmented(filter) = augmented.filter() else {
        panic!("an augmented config builds an augmented filter");
    };
    let scale = filter.augmented_state()[LOG_STIFFNESS_SCALE].exp();
    assert!((scale - 1.0).abs() < 0.05, "learned scale {scale}, true 1");
    let half = betas.len() / 2;
    let beta_rms = (betas[half..].iter().map(|b| b * b).sum::<f64>() / (betas.len() - half) as f64).sqrt();
    assert!(
        augmented_rmse < 0.2 * beta_rms,
        "β RMSE {augmented_rmse} with the scale, β itself RMS {beta_rms}"
    );
}

/// An augmented vehicle runs in the lanes kernel and gives its tracker's
/// estimates bit for bit, on a car stiffer than its parameters (the scale
/// moves away from 1). A block holds one state count: a three-state lane
/// in a block whose kernel is augmented is a scalar lane, and agrees too.
#[test]
fn lanes_run_an_augmented_vehicle_as_its_tracker() {
    let (samples, _) = weaving_drive(1.3, 500, 3);
    let configs = [augmented_config(), plain_config(), augmented_config()];
    let mut lanes = Lanes::new(&configs).unwrap();
    assert_eq!(lanes.mode(0), Mode::Lanes);
    assert_eq!(lanes.mode(1), Mode::Scalar, "three states in a four-state block");
    assert_eq!(lanes.mode(2), Mode::Lanes);
    let mut references: Vec<Tracker> = configs.iter().map(|c| Tracker::new(*c).unwrap()).collect();
    let mut out = vec![None; 3];
    for sample in &samples {
        lanes.step(&[Some(*sample); 3], &mut out);
        for (l, reference) in references.iter_mut().enumerate() {
            assert_eq!(out[l], Some(reference.step(sample)), "lane {l}");
        }
    }
    let TrackerFilter::Augmented(filter) = references[0].filter() else {
        panic!("an augmented config builds an augmented filter");
    };
    let scale = filter.augmented_state()[LOG_STIFFNESS_SCALE].exp();
    assert!(scale > 1.1, "the scale has moved: {scale}");
    // Lanes 0 and 2 in the kernel after their first sample; lane 1 scalar.
    let counts = lanes.counts();
    assert_eq!(counts.lanes, 2 * (samples.len() as u64 - 1), "{counts:?}");
}

#[test]
fn the_smoothers_refuse_an_augmented_vehicle() {
    use sideslip_estimator::smoother::{Smoother, SmootherMethod};
    for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
        let error = Smoother::new(augmented_config(), method).unwrap_err().to_string();
        assert!(error.contains("vehicle.augment"), "{error}");
    }
}
