//! The a_y bias state (SPEC §1.7) on simulated logs with an injected
//! constant accelerometer bias (the simulator's bias of SPEC §5.9, walk
//! off): the state converges to the injected bias, and β is no worse than
//! on the same model without the state. Here because this crate is the
//! one that joins the simulator and the estimator (`sample_from_sim`).

use sideslip_convert::sample_from_sim;
use sideslip_estimator::{Augmentation, Tracker, TrackerConfig};
use sideslip_sim::{simulate, AccelBias, Manoeuvre, NoiseModel, Road, Scenario, SensorConfig};

/// Injected constant bias, m/s²: a mounting tilt of about 2.9°.
const INJECTED: f64 = 0.5;

/// The estimator's default model (Fiala μ 1.5) with augmentation `augment`.
fn config(augment: Augmentation) -> TrackerConfig {
    let mut config = TrackerConfig::default();
    config.vehicle.augment = augment;
    config
}

/// A rigid-body run (no roll, no tyre lag, SPEC §5.10) of `manoeuvre` on a
/// dry road with Gaussian noise and a constant a_y bias `bias`.
fn run(manoeuvre: &str, bias: f64, seed: u64) -> sideslip_sim::Run {
    let manoeuvre: Manoeuvre = manoeuvre.parse().expect("a manoeuvre name");
    let scenario = Scenario::new(manoeuvre, Road::Dry).ideal();
    let mut sensors = SensorConfig::new(NoiseModel::Gaussian);
    sensors.ay_bias = AccelBias {
        offset: bias,
        random_walk: 0.0,
    };
    simulate(&scenario, &sensors, "car-1", seed).expect("the simulator runs")
}

/// β's RMS error over the run, and the tracker's fourth state at its end.
fn beta_rmse_and_fourth(config: TrackerConfig, run: &sideslip_sim::Run) -> (f64, Option<f64>) {
    let mut tracker = Tracker::new(config).expect("a valid config");
    let mut sum = 0.0;
    for s in &run.samples {
        let estimate = tracker
            .step(&sample_from_sim(s))
            .expect("a simulated sample is valid");
        sum += (estimate.beta - s.true_beta).powi(2);
    }
    let rmse = (sum / run.samples.len() as f64).sqrt();
    (rmse, tracker.filter().fourth_state().map(|(value, _)| value))
}

#[test]
fn the_bias_converges_to_the_injected_one_and_beta_is_no_worse() {
    for (i, manoeuvre) in ["constant-radius", "slalom", "double-lane-change"]
        .into_iter()
        .enumerate()
    {
        let run = run(manoeuvre, INJECTED, 90 + i as u64);
        let (biased_rmse, bias) = beta_rmse_and_fourth(config(Augmentation::AyBias), &run);
        let (plain_rmse, none) = beta_rmse_and_fourth(config(Augmentation::None), &run);
        let bias = bias.expect("an ay-bias tracker has a fourth state");
        assert!(none.is_none());
        eprintln!("{manoeuvre}: b_y {bias:.4} (injected {INJECTED}), β RMSE {biased_rmse:.5} with, {plain_rmse:.5} without");
        assert!(
            (bias - INJECTED).abs() < 0.1,
            "{manoeuvre}: estimated bias {bias}, injected {INJECTED}"
        );
        assert!(
            biased_rmse <= plain_rmse,
            "{manoeuvre}: β RMSE {biased_rmse} with the bias state, {plain_rmse} without"
        );
    }
}

/// Without a bias in the log, the state stays near zero: it does not
/// invent one from what the model gets wrong.
#[test]
fn an_unbiased_log_keeps_the_bias_near_zero() {
    let run = run("slalom", 0.0, 97);
    let (_, bias) = beta_rmse_and_fourth(config(Augmentation::AyBias), &run);
    let bias = bias.expect("an ay-bias tracker has a fourth state");
    assert!(bias.abs() < 0.1, "estimated bias {bias} on an unbiased log");
}
