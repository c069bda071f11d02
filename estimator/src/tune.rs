//! Fitting a vehicle's noise from its own log, without truth (SPEC §4.8):
//! the diagonals of the process noise rate Q_rate (r, β, u) and of the
//! measurement noise R (r, a_y, u) that maximise a robust likelihood of the
//! filter's innovations over the log.
//!
//! **The objective.** The log is run through the [`Tracker`] with the
//! candidate noise and the CKF (the Kalman core every cubature kind shares),
//! so the sample semantics are the tracker's (SPEC §3, §4.6). For each
//! scored sample the filter's prior is recomputed from the previous
//! estimate by the cubature prediction (SPEC §4.1, P10–P14, as the smoother does), and
//! with it the predicted measurement ẑ and the innovation covariance
//! `S = P_zz + R` over the present channels (SPEC §4.1, P15–P17). With `S = L·Lᵀ`
//! (Cholesky) and the whitened innovation `e = L⁻¹(z − ẑ)`, the sample adds
//!
//! ```text
//! ℓ_k = Σ_i [ ln L_ii + ρ(e_i) / b ],   ρ(e) = e²/2 (|e| ≤ c),  c·|e| − c²/2 (|e| > c)
//! ```
//!
//! the negative log-likelihood with Huber's ρ in place of the Gaussian's
//! `e²/2`. `b = 2Φ(c) − 1 = E[min(e², c·|e|)]` under N(0, 1) makes the
//! objective's minimum sit at the true scale when the innovations are
//! Gaussian (Fisher consistency), while an innovation beyond c standard
//! deviations pulls on the noise linearly rather than quadratically, so a
//! few spikes cannot inflate R. The objective is the mean of ℓ_k over the
//! scored samples: those with a measured speed of at least `min_speed`,
//! at least `settle` seconds after the last reset (first sample, gap, low
//! speed, covariance or non-finite reset), and with a channel present.
//! Truth columns are not part of a [`Sample`], so they cannot enter.
//!
//! **The optimiser.** Nelder–Mead on the six natural logarithms of the
//! diagonals, with the dimension-adapted coefficients of Gao & Han (2012)
//! (reflection 1, expansion 1 + 2/n, contraction 0.75 − 1/2n, shrink
//! 1 − 1/n), each coordinate clamped to `bound_decades` decades either side
//! of its starting value, from a simplex of `initial_step_decades` steps.
//! It stops when the objective's spread over the simplex falls below
//! `tolerance` or after `max_passes` passes of the filter over the log. It
//! is deterministic: the same log and options give the same fit.
//!
//! ```
//! use sideslip_estimator::tune::{tune, TuneConfig, TuneError};
//! use sideslip_estimator::{Sample, TrackerConfig};
//!
//! // A log at walking pace has nothing to score: a clear error.
//! let slow: Vec<Sample> = (0..500)
//!     .map(|k| Sample { t_us: k * 10_000, steer: 0.0, ax: 0.0,
//!                       yaw_rate: Some(0.0), ay: Some(0.0), speed: Some(1.5) })
//!     .collect();
//! let error = tune(&TrackerConfig::default(), &TuneConfig::default(), &slow).unwrap_err();
//! assert!(matches!(error, TuneError::NoExcitation { .. }));
//! assert!(error.to_string().contains("m/s"));
//! ```

use std::fmt;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{positive, ConfigError, FilterKind};
use crate::filter::{CubaturePoints, Measurement};
use crate::linalg::{robust_cholesky, solve_lower, symmetrised};
use crate::model::Model;
use crate::tracker::measurement_of;
use crate::tracker::{flags, Estimate, Sample, Tracker, TrackerConfig};
use crate::vehicle::{Controls, SingleTrack, CHANNELS, SPEED};

/// Options of [`tune`] (SPEC §4.8).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TuneConfig {
    /// Huber threshold c on the whitened innovations (default 1.345: 95 %
    /// efficiency on Gaussian innovations).
    pub huber_threshold: f64,
    /// Samples below this measured speed are not scored, m/s (default 5:
    /// below it the single-track model is poor).
    pub min_speed: f64,
    /// Samples within this time after a reset are not scored, s (default
    /// 1: the filter is still forgetting P₀).
    pub settle: f64,
    /// Fewest scored samples for a fit (default 1000, 10 s at 100 Hz).
    pub min_scored_samples: usize,
    /// Most passes of the filter over the log, the start's 7 included
    /// (default 250).
    pub max_passes: u32,
    /// Each diagonal entry stays within this many decades of its starting
    /// value (default 4: on the real logs 3 decades held R_ay of most ME227
    /// logs at its bound).
    pub bound_decades: f64,
    /// The starting simplex's step per entry, decades (default 0.5).
    pub initial_step_decades: f64,
    /// The fit ends when the objective's spread over the simplex is below
    /// this (default 1e-4 per scored sample: a log-likelihood ratio of 0.1
    /// over 1000 samples).
    pub tolerance: f64,
}

impl Default for TuneConfig {
    fn default() -> Self {
        Self {
            huber_threshold: 1.345,
            min_speed: 5.0,
            settle: 1.0,
            min_scored_samples: 1000,
            max_passes: 250,
            bound_decades: 4.0,
            initial_step_decades: 0.5,
            tolerance: 1e-4,
        }
    }
}

impl TuneConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("huber_threshold", self.huber_threshold)?;
        if !(self.min_speed.is_finite() && self.min_speed >= 0.0) {
            return Err(ConfigError::new(
                "min_speed",
                format!("{} must be a finite speed ≥ 0 m/s", self.min_speed),
            ));
        }
        if !(self.settle.is_finite() && self.settle >= 0.0) {
            return Err(ConfigError::new(
                "settle",
                format!("{} must be a finite time ≥ 0 s", self.settle),
            ));
        }
        if self.min_scored_samples == 0 {
            return Err(ConfigError::new("min_scored_samples", "must be at least 1"));
        }
        if !(8..=100_000).contains(&self.max_passes) {
            return Err(ConfigError::new(
                "max_passes",
                format!("{} must be between 8 and 100000", self.max_passes),
            ));
        }
        positive("bound_decades", self.bound_decades)?;
        positive("initial_step_decades", self.initial_step_decades)?;
        positive("tolerance", self.tolerance)?;
        Ok(())
    }
}

/// The fitted noise and how the fit went.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tuning {
    /// The fitted diagonal of Q_rate for [r, β, u], unit²/s.
    pub process_noise: [f64; 3],
    /// The fitted diagonal of R for [r, a_y, u], unit².
    pub measurement_noise: [f64; 3],
    /// The objective (mean ℓ_k) at the starting noise.
    pub objective_start: f64,
    /// The objective at the fitted noise (never above `objective_start`).
    pub objective: f64,
    /// Samples scored.
    pub scored_samples: usize,
    /// Passes of the filter over the log.
    pub passes: u32,
    /// Nelder–Mead iterations.
    pub iterations: u32,
    /// True when the simplex met the tolerance; false when the pass budget
    /// ran out first.
    pub converged: bool,
    /// Which entries ended within 0.01 decade of a bound: Q_rate r, β, u,
    /// then R r, a_y, u.
    pub at_bound: [bool; 6],
}

impl Tuning {
    /// `config` with the fitted noise, from which every kind starts. The
    /// adaptation's bounds follow: each R ceiling is scaled by the factor
    /// its R moved (the default ceilings, twice the nominal R, stay twice
    /// the fitted R), and floors and Q ceilings are widened to contain the
    /// fitted values, so an adaptive filter starts from the fit rather than
    /// being clamped away from it.
    pub fn apply(&self, config: &TrackerConfig) -> TrackerConfig {
        let mut tuned = *config;
        let filter = &mut tuned.filter;
        let adaptation = &mut filter.adaptation;
        for i in 0..3 {
            let r = self.measurement_noise[i];
            let scale = r / filter.measurement_noise[i];
            adaptation.r_ceiling[i] = (adaptation.r_ceiling[i] * scale).max(r);
            adaptation.r_floor[i] = adaptation.r_floor[i].min(r);
            let q = self.process_noise[i];
            adaptation.q_ceiling[i] = adaptation.q_ceiling[i].max(q);
            adaptation.q_floor[i] = adaptation.q_floor[i].min(q);
        }
        filter.process_noise = self.process_noise;
        filter.measurement_noise = self.measurement_noise;
        tuned
    }
}

/// Why a log could not be tuned.
#[derive(Clone, Debug, PartialEq)]
pub enum TuneError {
    /// An option or the tracker configuration is invalid.
    Config(ConfigError),
    /// Too few samples to score.
    NoExcitation {
        /// Samples the objective could score.
        scored: usize,
        /// How many are needed.
        required: usize,
        /// The speed threshold, m/s.
        min_speed: f64,
    },
    /// The objective is not finite at the starting noise.
    NotFinite,
}

impl fmt::Display for TuneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TuneError::Config(e) => write!(f, "tuning options: {e}"),
            TuneError::NoExcitation { scored, required, min_speed } => write!(
                f,
                "the log has too little driving to fit its noise: {scored} samples at {min_speed} m/s or faster with a sensor reading, at least {required} needed; use a longer log at speed"
            ),
            TuneError::NotFinite => f.write_str(
                "the innovation likelihood is not finite at the configured noise; check process_noise and measurement_noise",
            ),
        }
    }
}

impl std::error::Error for TuneError {}

impl From<ConfigError> for TuneError {
    fn from(e: ConfigError) -> Self {
        TuneError::Config(e)
    }
}

/// The robust innovation objective of one noise setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Objective {
    /// Mean ℓ_k over the scored samples (+∞ when none is finite).
    pub value: f64,
    /// Samples scored.
    pub scored: usize,
}

/// Huber's ρ with threshold `c`.
fn huber(e: f64, c: f64) -> f64 {
    if e.abs() <= c {
        0.5 * e * e
    } else {
        c * e.abs() - 0.5 * c * c
    }
}

/// The error function, Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-x * x).exp();
    if x < 0.0 {
        -y
    } else {
        y
    }
}

/// `b = E[min(e², c|e|)] = 2Φ(c) − 1 = erf(c/√2)` for e ~ N(0, 1).
fn consistency(c: f64) -> f64 {
    erf(c / std::f64::consts::SQRT_2)
}

/// One scored sample: ℓ_k and the normalised innovation squared `eᵀe`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Score {
    value: f64,
    nis: f64,
}

/// The sample's score from the previous estimate (the filter's posterior),
/// the previous controls and this sample's measurement; `None` when a
/// covariance cannot be factorised or the score is not finite.
#[allow(clippy::too_many_arguments)]
fn score_step(
    model: &SingleTrack,
    previous: &Estimate,
    held: &Controls,
    controls: &Controls,
    measurement: &Measurement<CHANNELS>,
    dt: f64,
    process_noise_rate: &Matrix3<f64>,
    measurement_noise: &Matrix3<f64>,
    c: f64,
    b: f64,
) -> Option<Score> {
    // The prior: the cubature prediction, SPEC §4.1 (P10–P14).
    let factor = robust_cholesky(&previous.covariance_matrix())?.lower;
    let mean = previous.state();
    let points = CubaturePoints::new(&mean, &factor);
    let images = points.map(|x| model.transition(x, held, dt));
    let prior = images.mean();
    let deviations = images.centred(&prior);
    let prior_covariance = symmetrised(&(deviations.cross(&deviations) + process_noise_rate * dt));
    // The predicted measurement and S, SPEC §4.1 (P15–P17).
    let prior_factor = robust_cholesky(&prior_covariance)?.lower;
    let outputs = CubaturePoints::new(&prior, &prior_factor).map(|x| model.measure(x, controls));
    let predicted = outputs.mean();
    let output_deviations = outputs.centred(&predicted);
    let innovation_covariance =
        measurement.mask_square(output_deviations.cross(&output_deviations) + measurement_noise);
    let innovation = measurement.mask_vector(measurement.values - predicted);
    let lower = robust_cholesky(&innovation_covariance)?.lower;
    let whitened: Vector3<f64> = solve_lower(&lower, &innovation);
    let mut total = 0.0;
    for i in 0..CHANNELS {
        if measurement.present[i] {
            total += lower[(i, i)].ln() + huber(whitened[i], c) / b;
        }
    }
    let nis = whitened.norm_squared();
    (total.is_finite() && nis.is_finite()).then_some(Score { value: total, nis })
}

/// The tracker's model of `config`'s vehicle.
fn model_of(config: &TrackerConfig) -> SingleTrack {
    SingleTrack::new(config.vehicle).with_discretisation(
        config.max_substep,
        config.min_speed,
        config.integrator,
    )
}

/// The robust innovation objective of `config`'s noise over `samples`
/// (module docs), with the CKF whatever `config.filter.kind`.
pub fn objective(
    config: &TrackerConfig,
    options: &TuneConfig,
    samples: &[Sample],
) -> Result<Objective, TuneError> {
    options.validate()?;
    let mut config = *config;
    config.filter.kind = FilterKind::Ckf;
    let mut tracker = Tracker::new(config)?;
    let model = model_of(&config);
    let process_noise_rate = Matrix3::from_diagonal(&Vector3::from(config.filter.process_noise));
    let measurement_noise = Matrix3::from_diagonal(&Vector3::from(config.filter.measurement_noise));
    let c = options.huber_threshold;
    let b = consistency(c);
    let settle_us = (options.settle * 1e6) as i64;
    let mut previous: Option<(Estimate, Controls)> = None;
    let mut reset_at = i64::MIN;
    let (mut sum, mut scored) = (0.0, 0usize);
    for sample in samples {
        let Ok(estimate) = tracker.step(sample) else {
            continue;
        };
        let controls = Controls {
            steer: sample.steer / config.vehicle.steering_ratio,
            ax: sample.ax,
        };
        let resets = flags::INITIALISED | flags::LOW_SPEED | flags::COV_RESET | flags::NONFINITE_RESET;
        if estimate.flags & resets != 0 {
            reset_at = estimate.t_us;
        }
        let measurement = measurement_of(&config, sample);
        let scored_sample = estimate.flags & resets == 0
            && estimate.t_us.saturating_sub(reset_at) >= settle_us
            && measurement.present[SPEED]
            && measurement.values[SPEED] >= options.min_speed
            && measurement.count() > 0;
        if let (true, Some((before, held))) = (scored_sample, &previous) {
            let dt = (estimate.t_us - before.t_us) as f64 / 1e6;
            let step = score_step(
                &model,
                before,
                held,
                &controls,
                &measurement,
                dt,
                &process_noise_rate,
                &measurement_noise,
                c,
                b,
            );
            if let Some(score) = step {
                sum += score.value;
                scored += 1;
            }
        }
        previous = Some((estimate, controls));
    }
    let value = if scored > 0 {
        sum / scored as f64
    } else {
        f64::INFINITY
    };
    Ok(Objective { value, scored })
}

/// The six log-parameters: ln of Q_rate's diagonal, then of R's.
fn parameters_of(config: &TrackerConfig) -> [f64; 6] {
    let f = &config.filter;
    let mut theta = [0.0; 6];
    for i in 0..3 {
        theta[i] = f.process_noise[i].ln();
        theta[3 + i] = f.measurement_noise[i].ln();
    }
    theta
}

fn with_parameters(config: &TrackerConfig, theta: &[f64; 6]) -> TrackerConfig {
    let mut candidate = *config;
    for i in 0..3 {
        candidate.filter.process_noise[i] = theta[i].exp();
        candidate.filter.measurement_noise[i] = theta[3 + i].exp();
    }
    candidate
}

/// Fits Q_rate's and R's diagonals of `config`'s vehicle to its log
/// `samples` by Nelder–Mead on the robust innovation objective, starting
/// from `config`'s noise (module docs, SPEC §4.8). Use [`Tuning::apply`]
/// for the tuned configuration.
pub fn tune(config: &TrackerConfig, options: &TuneConfig, samples: &[Sample]) -> Result<Tuning, TuneError> {
    options.validate()?;
    config.validate()?;
    let start = objective(config, options, samples)?;
    if start.scored < options.min_scored_samples {
        return Err(TuneError::NoExcitation {
            scored: start.scored,
            required: options.min_scored_samples,
            min_speed: options.min_speed,
        });
    }
    if !start.value.is_finite() {
        return Err(TuneError::NotFinite);
    }
    let origin = parameters_of(config);
    let half_width = options.bound_decades * std::f64::consts::LN_10;
    let clamp = |theta: &mut [f64; 6]| {
        for (value, centre) in theta.iter_mut().zip(&origin) {
            *value = value.clamp(centre - half_width, centre + half_width);
        }
    };
    let mut passes = 1;
    let evaluate = |theta: &[f64; 6], passes: &mut u32| -> f64 {
        *passes += 1;
        objective(&with_parameters(config, theta), options, samples).map_or(f64::INFINITY, |o| {
            if o.value.is_finite() {
                o.value
            } else {
                f64::INFINITY
            }
        })
    };
    let step = options.initial_step_decades * std::f64::consts::LN_10;
    let mut simplex: Vec<([f64; 6], f64)> = vec![(origin, start.value)];
    for axis in 0..6 {
        let mut vertex: [f64; 6] =
            std::array::from_fn(|j| if j == axis { origin[j] + step } else { origin[j] });
        clamp(&mut vertex);
        let value = evaluate(&vertex, &mut passes);
        simplex.push((vertex, value));
    }
    let n = 6.0;
    let (reflection, expansion, contraction, shrink) = (1.0, 1.0 + 2.0 / n, 0.75 - 0.5 / n, 1.0 - 1.0 / n);
    let mut iterations = 0;
    let mut converged = false;
    // An iteration costs at most 8 passes (reflect, contract, shrink 6).
    while passes + 8 <= options.max_passes {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (best, worst) = (simplex[0].1, simplex[6].1);
        if (worst - best).abs() <= options.tolerance {
            converged = true;
            break;
        }
        iterations += 1;
        let mut centroid = [0.0; 6];
        for (vertex, _) in &simplex[..6] {
            for j in 0..6 {
                centroid[j] += vertex[j] / n;
            }
        }
        let towards = |coefficient: f64, clamp: &dyn Fn(&mut [f64; 6])| {
            let mut point = [0.0; 6];
            for j in 0..6 {
                point[j] = centroid[j] + coefficient * (centroid[j] - simplex[6].0[j]);
            }
            clamp(&mut point);
            point
        };
        let reflected = towards(reflection, &clamp);
        let reflected_value = evaluate(&reflected, &mut passes);
        if reflected_value < best {
            let expanded = towards(reflection * expansion, &clamp);
            let expanded_value = evaluate(&expanded, &mut passes);
            simplex[6] = if expanded_value < reflected_value {
                (expanded, expanded_value)
            } else {
                (reflected, reflected_value)
            };
            continue;
        }
        if reflected_value < simplex[5].1 {
            simplex[6] = (reflected, reflected_value);
            continue;
        }
        let (contracted, bar) = if reflected_value < worst {
            (towards(reflection * contraction, &clamp), reflected_value)
        } else {
            (towards(-contraction, &clamp), worst)
        };
        let contracted_value = evaluate(&contracted, &mut passes);
        if contracted_value < bar {
            simplex[6] = (contracted, contracted_value);
            continue;
        }
        let best_vertex = simplex[0].0;
        for vertex in simplex.iter_mut().skip(1) {
            for (coordinate, best) in vertex.0.iter_mut().zip(&best_vertex) {
                *coordinate = best + shrink * (*coordinate - best);
            }
            vertex.1 = evaluate(&vertex.0, &mut passes);
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (theta, value) = simplex[0];
    let fitted = with_parameters(config, &theta);
    let mut at_bound = [false; 6];
    for j in 0..6 {
        // Within 0.01 decade of the bound: the bound, not the data, set it.
        at_bound[j] = (theta[j] - origin[j]).abs() >= half_width - 0.01 * std::f64::consts::LN_10;
    }
    Ok(Tuning {
        process_noise: fitted.filter.process_noise,
        measurement_noise: fitted.filter.measurement_noise,
        objective_start: start.value,
        objective: value,
        scored_samples: start.scored,
        passes,
        iterations,
        converged,
        at_bound,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::VehicleParams;

    /// splitmix64 and Box–Muller: a deterministic standard normal stream.
    struct Normal(u64);

    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        fn sample(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    const TRUE_PROCESS_NOISE: [f64; 3] = [4e-3, 1e-5, 2e-2];
    const TRUE_MEASUREMENT_NOISE: [f64; 3] = [1e-4, 4e-2, 1e-2];

    /// A log of the filter's own model (the linear vehicle) with Gaussian
    /// process noise `TRUE_PROCESS_NOISE`·dt and measurement noise
    /// `TRUE_MEASUREMENT_NOISE`, 100 Hz, around 20 m/s with steering sweeps.
    fn simulated_log(seconds: f64, seed: u64) -> Vec<Sample> {
        let config = TrackerConfig::linear(FilterKind::default());
        let model = model_of(&config);
        let ratio = config.vehicle.steering_ratio;
        let mut noise = Normal(seed);
        let dt = 0.01;
        let controls_at = |t: f64| Controls {
            steer: 0.03 * (std::f64::consts::TAU * 0.3 * t).sin()
                + 0.02 * (std::f64::consts::TAU * 0.7 * t + 1.0).sin(),
            ax: 0.3 * (0.1 * t).sin(),
        };
        let mut state = Vector3::new(0.0, 0.0, 20.0);
        let mut log = Vec::new();
        for k in 0..(seconds / dt) as i64 {
            let t = k as f64 * dt;
            let controls = controls_at(t);
            if k > 0 {
                state = model.transition(&state, &controls_at(t - dt), dt);
                for i in 0..3 {
                    state[i] += (TRUE_PROCESS_NOISE[i] * dt).sqrt() * noise.sample();
                }
            }
            let z = model.measure(&state, &controls);
            let mut reading = [0.0; 3];
            for i in 0..3 {
                reading[i] = z[i] + TRUE_MEASUREMENT_NOISE[i].sqrt() * noise.sample();
            }
            log.push(Sample {
                t_us: k * 10_000,
                steer: controls.steer * ratio,
                ax: controls.ax,
                yaw_rate: Some(reading[0]),
                ay: Some(reading[1]),
                speed: Some(reading[2]),
            });
        }
        log
    }

    #[test]
    fn the_consistency_factor_is_the_gaussian_expectation() {
        // E[min(e², c|e|)] by a fine midpoint sum over N(0, 1).
        for c in [0.5, 1.345, 3.0] {
            let h = 1e-4;
            let sum: f64 = (0..100_000)
                .map(|i| {
                    let e = (i as f64 + 0.5) * h;
                    2.0 * (e * e).min(c * e) * (-0.5 * e * e).exp() / (std::f64::consts::TAU).sqrt() * h
                })
                .sum();
            assert!(
                (consistency(c) - sum).abs() < 1e-6,
                "c = {c}: {} vs {sum}",
                consistency(c)
            );
        }
    }

    #[test]
    fn the_rescored_prior_is_the_filter_s_own() {
        // The NIS of the recomputed prior equals the NIS the CKF reported.
        let log = simulated_log(5.0, 7);
        let config = TrackerConfig::linear(FilterKind::Ckf);
        let model = model_of(&config);
        let mut tracker = Tracker::new(config).unwrap();
        let q = Matrix3::from_diagonal(&Vector3::from(config.filter.process_noise));
        let r = Matrix3::from_diagonal(&Vector3::from(config.filter.measurement_noise));
        let mut previous: Option<(Estimate, Controls)> = None;
        let mut compared = 0;
        for sample in &log {
            let estimate = tracker.step(sample).unwrap();
            let controls = Controls {
                steer: sample.steer / config.vehicle.steering_ratio,
                ax: sample.ax,
            };
            if let Some((before, held)) = &previous {
                let measurement = measurement_of(&config, sample);
                let dt = (estimate.t_us - before.t_us) as f64 / 1e6;
                let score = score_step(
                    &model,
                    before,
                    held,
                    &controls,
                    &measurement,
                    dt,
                    &q,
                    &r,
                    1.345,
                    0.8,
                )
                .unwrap();
                let reported = estimate.nis.unwrap();
                assert!(
                    (score.nis - reported).abs() <= 1e-9 * reported.max(1.0),
                    "{} vs {reported}",
                    score.nis
                );
                compared += 1;
            }
            previous = Some((estimate, controls));
        }
        assert_eq!(compared, log.len() - 1);
    }

    #[test]
    fn the_fit_recovers_the_sensor_noise_of_a_simulated_log() {
        let log = simulated_log(60.0, 11);
        let start = TrackerConfig::linear(FilterKind::default());
        let options = TuneConfig {
            max_passes: 400,
            ..TuneConfig::default()
        };
        let tuning = tune(&start, &options, &log).unwrap();
        assert!(tuning.objective < tuning.objective_start, "{tuning:?}");
        let ratio = |i: usize| tuning.measurement_noise[i] / TRUE_MEASUREMENT_NOISE[i];
        eprintln!("{tuning:?}\nR ratios {:?}", [ratio(0), ratio(1), ratio(2)]);
        // Measured with these options: R 1.13, 1.15 and 0.98 of the truth
        // from 5900 scored samples, converged after 181 passes (Q_β is not
        // recovered: 3e-8 for 1e-5; β is seen only through a_y). A variance
        // from N samples has a relative standard error of √(2/N) ≈ 2 %, R_r
        // trades off against Q_r·dt (of the same size here), and Nelder–Mead
        // stops on the simplex spread, not at the exact optimum (tolerance
        // 1e-5 and 400 passes reached 1.02 and 0.97); a factor 1.5 allows
        // that and still fails a fit that stays at the start (4×, 16× off).
        for i in 0..2 {
            assert!(
                (1.0 / 1.5..=1.5).contains(&ratio(i)),
                "R[{i}] ratio {}: {tuning:?}",
                ratio(i)
            );
        }
        // The start was 4× and 16× off; the fit is deterministic.
        assert_eq!(tune(&start, &options, &log).unwrap(), tuning);
    }

    #[test]
    fn the_tuned_config_starts_every_kind_from_the_fit() {
        let tuning = Tuning {
            process_noise: [1e-2, 1e-5, 1e-1],
            measurement_noise: [1e-4, 0.5, 1e-2],
            objective_start: 1.0,
            objective: 0.5,
            scored_samples: 5000,
            passes: 100,
            iterations: 60,
            converged: true,
            at_bound: [false; 6],
        };
        let base = TrackerConfig::linear(FilterKind::default());
        let tuned = tuning.apply(&base);
        tuned.validate().unwrap();
        assert_eq!(tuned.filter.measurement_noise, tuning.measurement_noise);
        assert_eq!(tuned.filter.process_noise, tuning.process_noise);
        let a = &tuned.filter.adaptation;
        for i in 0..3 {
            // The default ceiling is twice the nominal R; it stays twice the fitted R.
            assert!((a.r_ceiling[i] / tuning.measurement_noise[i] - 2.0).abs() < 1e-9);
            assert!(a.r_floor[i] <= tuning.measurement_noise[i]);
            assert!(a.q_floor[i] <= tuning.process_noise[i] && tuning.process_noise[i] <= a.q_ceiling[i]);
        }
        assert_eq!(tuned.vehicle, base.vehicle);
    }

    #[test]
    fn bad_logs_give_a_clear_status() {
        let config = TrackerConfig::linear(FilterKind::default());
        let options = TuneConfig::default();
        let no_excitation =
            |log: &[Sample]| matches!(tune(&config, &options, log), Err(TuneError::NoExcitation { .. }));
        assert!(no_excitation(&[]));
        let mut log = simulated_log(20.0, 3);
        for sample in &mut log {
            sample.speed = Some(3.0);
        }
        assert!(no_excitation(&log), "all below min_speed");
        let mut log = simulated_log(20.0, 3);
        for sample in &mut log {
            (sample.yaw_rate, sample.ay, sample.speed) = (Some(f64::NAN), Some(f64::NAN), Some(f64::NAN));
        }
        assert!(no_excitation(&log), "every channel NaN");
        let mut log = simulated_log(20.0, 3);
        for sample in &mut log {
            sample.steer = f64::NAN;
        }
        assert!(no_excitation(&log), "every input NaN: every sample rejected");
        // NaN on one channel now and then, and infinite inputs, are survived.
        let mut log = simulated_log(20.0, 3);
        for (k, sample) in log.iter_mut().enumerate() {
            if k % 7 == 0 {
                sample.ay = Some(f64::NAN);
            }
            if k % 101 == 0 {
                sample.ax = f64::INFINITY;
            }
        }
        let short = TuneConfig {
            max_passes: 30,
            ..options
        };
        let tuning = tune(&config, &short, &log).unwrap();
        assert!(tuning.objective.is_finite() && tuning.objective <= tuning.objective_start);
        assert!(tuning.passes <= 30);
        let bad = TuneConfig {
            huber_threshold: f64::NAN,
            ..options
        };
        let error = tune(&config, &bad, &log).unwrap_err();
        assert!(error.to_string().contains("huber_threshold"), "{error}");
        let mut broken = config;
        broken.vehicle = VehicleParams {
            mass: -1.0,
            ..broken.vehicle
        };
        assert!(matches!(tune(&broken, &options, &log), Err(TuneError::Config(_))));
    }
}
