//! Sensor synthesis (SPEC §5): the clean truth signals plus noise.
//!
//! Channels and their nominal standard deviations σ ([`ChannelStd`]):
//! steer (hand-wheel angle) 0.002 rad, ax 0.02 m/s², yaw rate 0.005 rad/s,
//! ay 0.05 m/s², speed 0.05 m/s. Each channel draws from its own random
//! stream (seeded from the run's seed and the channel index), so the channels
//! are independent of each other.
//!
//! Noise models ([`NoiseModel`], command-line names in brackets):
//!
//! - `gaussian`: N(0, σ²) on every channel.
//! - `contaminated`: (1−ε)·N(0, σ²) + ε·N(0, (κσ)²), ε = 0.1, κ = 10.
//! - `student-t`: Student-t with ν = 3, scaled by √((ν−2)/ν) so that its
//!   standard deviation is σ.
//! - `impulsive`: N(0, σ²) background plus bursts ([`ImpulsiveParams`]):
//!   bursts start as a Poisson process of rate 0.5 Hz, last 3–10 samples
//!   (uniform), and each sample of a burst carries, with probability 0.5, a
//!   spike of random sign and magnitude uniform in [10σ, 30σ].
//! - `wheel-slip`: Gaussian on every channel, plus on speed a positive,
//!   time-correlated bias ([`WheelSlipParams`]): slip events arrive as a
//!   Poisson process of rate 0.3 Hz, each adds an exponentially distributed
//!   jump (mean 0.5 m/s), and the bias decays exponentially with time
//!   constant 1 s (mean bias ≈ 0.15 m/s).
//!
//! The heavy-tailed models (`contaminated`, `student-t`, `impulsive`) apply
//! to the measurement channels (yaw rate, ay, speed); the inputs (steer, ax)
//! stay Gaussian unless [`SensorConfig::model_on_inputs`] is set.
//!
//! The lateral accelerometer is body-fixed: its clean value is the truth's
//! `measured_ay = a_y·cos φ + g·sin φ` (SPEC §5.7), and every model adds
//! the accelerometer's bias ([`AccelBias`], SPEC §5.9: 0.1 m/s² plus a slow
//! random walk by default) from a sixth stream of its own.

use crate::bias::{AccelBias, BiasSource};
use crate::error::{check_non_negative, check_positive, check_range, SimError};
use crate::output::{validate_vehicle_id, Run, SimSample};
use crate::rng::{derive_seed, Rng};
use crate::truth::Truth;
use std::fmt;
use std::str::FromStr;

/// Parameters of the impulsive-burst model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpulsiveParams {
    /// Mean rate at which bursts start (Hz). Default 0.5.
    pub burst_rate_hz: f64,
    /// Shortest burst (samples). Default 3.
    pub min_burst_samples: u32,
    /// Longest burst (samples). Default 10.
    pub max_burst_samples: u32,
    /// Probability that a sample inside a burst carries a spike. Default 0.5.
    pub spike_probability: f64,
    /// Smallest spike magnitude, in σ. Default 10.
    pub min_spike_sigmas: f64,
    /// Largest spike magnitude, in σ. Default 30.
    pub max_spike_sigmas: f64,
}

impl Default for ImpulsiveParams {
    fn default() -> Self {
        Self {
            burst_rate_hz: 0.5,
            min_burst_samples: 3,
            max_burst_samples: 10,
            spike_probability: 0.5,
            min_spike_sigmas: 10.0,
            max_spike_sigmas: 30.0,
        }
    }
}

/// Parameters of the wheel-slip speed bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelSlipParams {
    /// Mean rate of slip events (Hz). Default 0.3.
    pub event_rate_hz: f64,
    /// Mean jump of the bias at an event (m/s, exponential). Default 0.5.
    pub mean_jump_mps: f64,
    /// Decay time constant of the bias (s). Default 1.
    pub decay_time_s: f64,
}

impl Default for WheelSlipParams {
    fn default() -> Self {
        Self {
            event_rate_hz: 0.3,
            mean_jump_mps: 0.5,
            decay_time_s: 1.0,
        }
    }
}

/// A sensor noise model. [`FromStr`] gives each model with its defaults.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum NoiseModel {
    /// Gaussian N(0, σ²) (`gaussian`, the default).
    #[default]
    Gaussian,
    /// (1−ε)N(0,σ²) + εN(0,(κσ)²) (`contaminated`; ε = 0.1, κ = 10).
    Contaminated {
        /// Outlier probability ε.
        epsilon: f64,
        /// Outlier std-dev multiple κ.
        kappa: f64,
    },
    /// Student-t scaled to std σ (`student-t`; ν = 3).
    StudentT {
        /// Degrees of freedom ν (> 2 for a finite variance).
        dof: f64,
    },
    /// Gaussian plus impulsive bursts (`impulsive`).
    Impulsive(ImpulsiveParams),
    /// Gaussian plus a positive correlated bias on speed (`wheel-slip`).
    WheelSlip(WheelSlipParams),
}

impl NoiseModel {
    /// The names accepted by [`FromStr`], also printed by [`fmt::Display`].
    pub const NAMES: &'static [&'static str] =
        &["gaussian", "contaminated", "student-t", "impulsive", "wheel-slip"];

    /// The contaminated Gaussian with ε = 0.1, κ = 10 (the default
    /// non-Gaussian case of SPEC §5).
    pub fn contaminated() -> Self {
        NoiseModel::Contaminated {
            epsilon: 0.1,
            kappa: 10.0,
        }
    }

    /// Student-t with ν = 3.
    pub fn student_t() -> Self {
        NoiseModel::StudentT { dof: 3.0 }
    }

    /// The command-line name of this model.
    pub fn name(&self) -> &'static str {
        match self {
            NoiseModel::Gaussian => "gaussian",
            NoiseModel::Contaminated { .. } => "contaminated",
            NoiseModel::StudentT { .. } => "student-t",
            NoiseModel::Impulsive(_) => "impulsive",
            NoiseModel::WheelSlip(_) => "wheel-slip",
        }
    }

    /// Checks the model's parameters.
    pub fn validate(&self) -> Result<(), SimError> {
        match self {
            NoiseModel::Gaussian => Ok(()),
            NoiseModel::Contaminated { epsilon, kappa } => {
                check_range(
                    "noise.epsilon",
                    *epsilon,
                    0.0,
                    1.0,
                    "an outlier probability in [0, 1] (default 0.1)",
                )?;
                check_positive(
                    "noise.kappa",
                    *kappa,
                    "a finite std-dev multiple > 0 (default 10)",
                )
            }
            NoiseModel::StudentT { dof } => check_range(
                "noise.dof",
                *dof,
                2.0 + 1e-9,
                1e6,
                "degrees of freedom > 2 so that the variance is finite (default 3)",
            ),
            NoiseModel::Impulsive(params) => {
                check_non_negative(
                    "noise.burst_rate_hz",
                    params.burst_rate_hz,
                    "a finite rate >= 0 (Hz)",
                )?;
                if params.min_burst_samples == 0 || params.min_burst_samples > params.max_burst_samples {
                    return Err(SimError::InvalidParameter {
                        name: "noise.min_burst_samples",
                        value: f64::from(params.min_burst_samples),
                        expected: "a burst length >= 1 and <= max_burst_samples",
                    });
                }
                check_range(
                    "noise.spike_probability",
                    params.spike_probability,
                    0.0,
                    1.0,
                    "a probability in [0, 1]",
                )?;
                check_non_negative(
                    "noise.min_spike_sigmas",
                    params.min_spike_sigmas,
                    "a finite multiple of sigma >= 0",
                )?;
                check_range(
                    "noise.max_spike_sigmas",
                    params.max_spike_sigmas,
                    params.min_spike_sigmas,
                    1e6,
                    "a finite multiple of sigma >= min_spike_sigmas",
                )
            }
            NoiseModel::WheelSlip(params) => {
                check_non_negative(
                    "noise.event_rate_hz",
                    params.event_rate_hz,
                    "a finite rate >= 0 (Hz)",
                )?;
                check_non_negative(
                    "noise.mean_jump_mps",
                    params.mean_jump_mps,
                    "a finite speed >= 0 (m/s)",
                )?;
                check_positive(
                    "noise.decay_time_s",
                    params.decay_time_s,
                    "a finite time constant > 0 (s)",
                )
            }
        }
    }
}

impl fmt::Display for NoiseModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for NoiseModel {
    type Err = SimError;
    fn from_str(text: &str) -> Result<Self, SimError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "gaussian" => Ok(NoiseModel::Gaussian),
            "contaminated" => Ok(NoiseModel::contaminated()),
            "student-t" => Ok(NoiseModel::student_t()),
            "impulsive" => Ok(NoiseModel::Impulsive(ImpulsiveParams::default())),
            "wheel-slip" => Ok(NoiseModel::WheelSlip(WheelSlipParams::default())),
            _ => Err(SimError::UnknownName {
                kind: "noise model",
                given: text.to_string(),
                valid: Self::NAMES,
            }),
        }
    }
}

/// Nominal noise standard deviations per channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelStd {
    /// Hand-wheel angle (rad). Default 0.002.
    pub steer: f64,
    /// Longitudinal acceleration (m/s²). Default 0.02.
    pub ax: f64,
    /// Yaw rate (rad/s). Default 0.005.
    pub yaw_rate: f64,
    /// Lateral acceleration (m/s²). Default 0.05.
    pub ay: f64,
    /// Speed (m/s). Default 0.05.
    pub speed: f64,
}

impl Default for ChannelStd {
    fn default() -> Self {
        Self {
            steer: 0.002,
            ax: 0.02,
            yaw_rate: 0.005,
            ay: 0.05,
            speed: 0.05,
        }
    }
}

/// The sensor synthesis configuration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorConfig {
    /// The noise model.
    pub model: NoiseModel,
    /// Nominal standard deviations.
    pub std: ChannelStd,
    /// Apply a heavy-tailed model to the inputs (steer, ax) too. Default false.
    pub model_on_inputs: bool,
    /// Bias of the lateral accelerometer (SPEC §5.9). Default
    /// [`AccelBias::default`] (0.1 m/s², walk 0.001 m/s²/√s);
    /// [`AccelBias::none`] switches it off.
    pub ay_bias: AccelBias,
}

impl SensorConfig {
    /// `model` with the nominal standard deviations.
    pub fn new(model: NoiseModel) -> Self {
        Self {
            model,
            ..Self::default()
        }
    }

    /// The same configuration without the a_y bias (SPEC §5.10).
    pub fn ideal(mut self) -> Self {
        self.ay_bias = AccelBias::none();
        self
    }

    /// Checks the model, the bias and that every σ is finite and non-negative.
    pub fn validate(&self) -> Result<(), SimError> {
        self.model.validate()?;
        self.ay_bias.validate()?;
        let expected = "a finite standard deviation >= 0";
        check_non_negative("noise.std.steer", self.std.steer, expected)?;
        check_non_negative("noise.std.ax", self.std.ax, expected)?;
        check_non_negative("noise.std.yaw_rate", self.std.yaw_rate, expected)?;
        check_non_negative("noise.std.ay", self.std.ay, expected)?;
        check_non_negative("noise.std.speed", self.std.speed, expected)
    }
}

/// The sensor channels, in the order of their random streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Hand-wheel angle (input).
    Steer,
    /// Longitudinal acceleration (input).
    Ax,
    /// Yaw-rate gyro (measurement).
    YawRate,
    /// Lateral accelerometer (measurement).
    Ay,
    /// Wheel-speed-derived longitudinal speed (measurement).
    Speed,
}

impl Channel {
    /// All channels in stream order.
    pub const ALL: [Channel; 5] = [
        Channel::Steer,
        Channel::Ax,
        Channel::YawRate,
        Channel::Ay,
        Channel::Speed,
    ];

    fn is_input(self) -> bool {
        matches!(self, Channel::Steer | Channel::Ax)
    }
}

/// A stateful noise generator for one channel.
#[derive(Debug, Clone)]
pub struct NoiseSource {
    rng: Rng,
    model: NoiseModel,
    sigma: f64,
    sample_period_s: f64,
    burst_remaining: u32,
    bias: f64,
}

impl NoiseSource {
    /// A generator of `model` noise with nominal std `sigma`, sampled every
    /// `sample_period_s` seconds, seeded with `seed`. For
    /// [`NoiseModel::WheelSlip`] the bias is included (use it on speed only).
    pub fn new(model: NoiseModel, sigma: f64, sample_period_s: f64, seed: u64) -> Self {
        Self {
            rng: Rng::seed_from_u64(seed),
            model,
            sigma,
            sample_period_s,
            burst_remaining: 0,
            bias: 0.0,
        }
    }

    /// The current wheel-slip bias (m/s; 0 for other models).
    pub fn bias(&self) -> f64 {
        self.bias
    }

    /// The noise of the next sample.
    pub fn sample(&mut self) -> f64 {
        let sigma = self.sigma;
        match self.model {
            NoiseModel::Gaussian => sigma * self.rng.normal(),
            NoiseModel::Contaminated { epsilon, kappa } => {
                let outlier = self.rng.bernoulli(epsilon);
                let scale = if outlier { kappa * sigma } else { sigma };
                scale * self.rng.normal()
            }
            NoiseModel::StudentT { dof } => sigma * ((dof - 2.0) / dof).sqrt() * self.rng.student_t(dof),
            NoiseModel::Impulsive(params) => {
                let background = sigma * self.rng.normal();
                if self.burst_remaining == 0 {
                    let start_probability = 1.0 - (-params.burst_rate_hz * self.sample_period_s).exp();
                    if self.rng.bernoulli(start_probability) {
                        self.burst_remaining = self
                            .rng
                            .uniform_int(params.min_burst_samples, params.max_burst_samples);
                    }
                }
                let mut spike = 0.0;
                if self.burst_remaining > 0 {
                    self.burst_remaining -= 1;
                    if self.rng.bernoulli(params.spike_probability) {
                        let magnitude = self
                            .rng
                            .uniform_range(params.min_spike_sigmas, params.max_spike_sigmas);
                        let sign = if self.rng.bernoulli(0.5) { 1.0 } else { -1.0 };
                        spike = sign * magnitude * sigma;
                    }
                }
                background + spike
            }
            NoiseModel::WheelSlip(params) => {
                let period = self.sample_period_s;
                self.bias *= (-period / params.decay_time_s).exp();
                let event_probability = 1.0 - (-params.event_rate_hz * period).exp();
                if self.rng.bernoulli(event_probability) {
                    self.bias += self.rng.exponential(params.mean_jump_mps);
                }
                self.bias + sigma * self.rng.normal()
            }
        }
    }
}

/// The model a channel actually gets under `config` (see the module docs).
fn channel_model(config: &SensorConfig, channel: Channel) -> NoiseModel {
    match config.model {
        NoiseModel::Gaussian => NoiseModel::Gaussian,
        NoiseModel::WheelSlip(params) => {
            if channel == Channel::Speed {
                NoiseModel::WheelSlip(params)
            } else {
                NoiseModel::Gaussian
            }
        }
        heavy => {
            if channel.is_input() && !config.model_on_inputs {
                NoiseModel::Gaussian
            } else {
                heavy
            }
        }
    }
}

/// Random stream of the a_y bias: the one after the channels' streams.
const BIAS_STREAM: u64 = Channel::ALL.len() as u64;

/// Adds sensor noise to a truth run: the same (truth, config, seed) always
/// gives bit-identical samples. The sensor values are
/// `steer = δ·ratio`, `ax = u̇ − v·r`, `yaw_rate = r`,
/// `ay = a_y·cos φ + g·sin φ + bias` (body-fixed, SPEC §5.7, §5.9),
/// `speed = u`, each plus its channel's noise; the truth columns are the
/// clean r, β and u. The yaw-rate gyro reads r unaffected by the roll.
pub fn synthesize(
    truth: &Truth,
    config: &SensorConfig,
    vehicle_id: &str,
    seed: u64,
) -> Result<Run, SimError> {
    validate_vehicle_id(vehicle_id)?;
    config.validate()?;
    let period_s = 1.0 / f64::from(truth.scenario.sample_rate_hz.max(1));
    let std = &config.std;
    let mut sources = Channel::ALL.map(|channel| {
        let sigma = match channel {
            Channel::Steer => std.steer,
            Channel::Ax => std.ax,
            Channel::YawRate => std.yaw_rate,
            Channel::Ay => std.ay,
            Channel::Speed => std.speed,
        };
        NoiseSource::new(
            channel_model(config, channel),
            sigma,
            period_s,
            derive_seed(seed, channel as u64),
        )
    });
    let mut ay_bias = BiasSource::new(&config.ay_bias, period_s, derive_seed(seed, BIAS_STREAM));
    let samples = truth
        .samples
        .iter()
        .map(|clean| {
            let [steer, ax, yaw_rate, ay, speed] = &mut sources;
            SimSample {
                t_us: clean.t_us,
                steer: clean.hand_wheel_angle + steer.sample(),
                ax: clean.ax + ax.sample(),
                yaw_rate: clean.state.yaw_rate + yaw_rate.sample(),
                ay: clean.measured_ay + ay.sample() + ay_bias.sample(),
                speed: clean.state.speed + speed.sample(),
                true_yaw_rate: clean.state.yaw_rate,
                true_beta: clean.sideslip,
                true_speed: clean.state.speed,
            }
        })
        .collect();
    Run::new(vehicle_id, samples)
}

#[cfg(test)]
mod tests {
    use super::*;

    const COUNT: usize = 200_000;
    const PERIOD: f64 = 0.01;

    fn draws(model: NoiseModel, sigma: f64, seed: u64) -> Vec<f64> {
        let mut source = NoiseSource::new(model, sigma, PERIOD, seed);
        (0..COUNT).map(|_| source.sample()).collect()
    }

    fn std_dev(values: &[f64]) -> f64 {
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt()
    }

    fn median_abs(values: &[f64]) -> f64 {
        let mut magnitudes: Vec<f64> = values.iter().map(|v| v.abs()).collect();
        magnitudes.sort_by(f64::total_cmp);
        magnitudes[magnitudes.len() / 2]
    }

    #[test]
    fn gaussian_std_matches_sigma() {
        let values = draws(NoiseModel::Gaussian, 0.05, 1);
        let ratio = std_dev(&values) / 0.05;
        assert!((ratio - 1.0).abs() < 0.01, "ratio {ratio}");
        // Gaussian: P(|n| > 4σ) ≈ 6.3e-5.
        let tail = values.iter().filter(|v| v.abs() > 0.2).count() as f64 / COUNT as f64;
        assert!(tail < 3e-4, "tail {tail}");
    }

    #[test]
    fn contaminated_has_the_right_heavy_tail_fraction() {
        let sigma = 0.005;
        let values = draws(NoiseModel::contaminated(), sigma, 2);
        // P(|n| > 4σ) = 0.9·P(|z| > 4) + 0.1·P(|z| > 0.4) ≈ 0.0689.
        let tail = values.iter().filter(|v| v.abs() > 4.0 * sigma).count() as f64 / COUNT as f64;
        assert!((tail - 0.0689).abs() < 0.004, "tail fraction {tail}");
        // Total std: σ·√(0.9 + 0.1·100) = 3.30σ.
        let ratio = std_dev(&values) / sigma;
        assert!((ratio - 10.9f64.sqrt()).abs() < 0.1, "std ratio {ratio}");
    }

    #[test]
    fn student_t_std_equals_sigma() {
        let sigma = 0.05;
        let values = draws(NoiseModel::student_t(), sigma, 3);
        let ratio = std_dev(&values) / sigma;
        assert!((ratio - 1.0).abs() < 0.1, "std ratio {ratio}");
        // Median |t₃| = 0.7649, scaled by √(1/3): 0.4416σ (vs 0.6745σ Gaussian).
        let median = median_abs(&values) / sigma;
        assert!((median - 0.4416).abs() < 0.01, "median ratio {median}");
    }

    #[test]
    fn impulsive_bursts_are_rare_large_and_clustered() {
        let sigma = 0.05;
        let values = draws(NoiseModel::Impulsive(ImpulsiveParams::default()), sigma, 4);
        let spikes: Vec<usize> = values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.abs() > 8.0 * sigma)
            .map(|(i, _)| i)
            .collect();
        // Expected spike fraction: rate·period·mean length·p ≈ 0.005·6.5·0.5
        // / (1 + 0.005·6.5) ≈ 1.6 %.
        let fraction = spikes.len() as f64 / COUNT as f64;
        assert!((0.01..0.022).contains(&fraction), "spike fraction {fraction}");
        // Clustered: most spikes have another within 10 samples.
        let clustered = spikes.windows(2).filter(|w| w[1] - w[0] <= 10).count();
        assert!(clustered as f64 > 0.6 * spikes.len() as f64);
        assert!(values.iter().all(|v| v.abs() < 31.0 * sigma + 6.0 * sigma));
    }

    #[test]
    fn wheel_slip_bias_is_positive_and_correlated() {
        let sigma = 0.05;
        let mut source = NoiseSource::new(
            NoiseModel::WheelSlip(WheelSlipParams::default()),
            sigma,
            PERIOD,
            5,
        );
        let mut noise = Vec::with_capacity(COUNT);
        let mut bias = Vec::with_capacity(COUNT);
        for _ in 0..COUNT {
            noise.push(source.sample());
            bias.push(source.bias());
        }
        assert!(bias.iter().all(|b| *b >= 0.0));
        // Mean bias = rate·mean jump·τ ≈ 0.15 m/s.
        let mean = noise.iter().sum::<f64>() / COUNT as f64;
        assert!((0.1..0.2).contains(&mean), "mean {mean}");
        // Lag-10 (0.1 s) autocorrelation of the bias ≈ exp(−0.1) ≈ 0.90.
        let bias_mean = bias.iter().sum::<f64>() / COUNT as f64;
        let variance: f64 = bias.iter().map(|b| (b - bias_mean).powi(2)).sum();
        let covariance: f64 = bias
            .windows(11)
            .map(|w| (w[0] - bias_mean) * (w[10] - bias_mean))
            .sum();
        let correlation = covariance / variance;
        assert!(correlation > 0.8, "autocorrelation {correlation}");
    }

    #[test]
    fn names_round_trip_and_bad_names_are_explained() {
        for name in NoiseModel::NAMES {
            let model: NoiseModel = name.parse().unwrap();
            assert_eq!(model.to_string(), *name);
            assert!(model.validate().is_ok());
        }
        let error = "laplace".parse::<NoiseModel>().unwrap_err().to_string();
        assert!(
            error.contains("gaussian, contaminated, student-t, impulsive, wheel-slip"),
            "{error}"
        );
    }

    #[test]
    fn invalid_noise_configs_are_rejected() {
        assert!(NoiseModel::StudentT { dof: 2.0 }.validate().is_err());
        assert!(NoiseModel::Contaminated {
            epsilon: 1.5,
            kappa: 10.0
        }
        .validate()
        .is_err());
        let config = SensorConfig {
            std: ChannelStd {
                ay: -0.1,
                ..ChannelStd::default()
            },
            ..SensorConfig::default()
        };
        assert!(config
            .validate()
            .unwrap_err()
            .to_string()
            .contains("noise.std.ay"));
        let config = SensorConfig {
            ay_bias: AccelBias {
                offset: f64::INFINITY,
                random_walk: 0.0,
            },
            ..SensorConfig::default()
        };
        assert!(config.validate().unwrap_err().to_string().contains("ay_bias"));
    }
}
