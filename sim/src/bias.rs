//! The lateral accelerometer's bias (SPEC §5.9): a constant offset plus an
//! optional slow random walk, drawn from its own seeded random stream so
//! that it never disturbs the other channels' noise.
//!
//! At sample k (period T) the bias is `b_k = offset + w_k`, with `w_0 = 0`
//! and `w_{k+1} = w_k + q·√T·n_k`, n_k ~ N(0, 1), q the random-walk density
//! (m/s²/√s): after t seconds the walk has standard deviation q·√t.

use crate::error::{check_range, SimError};
use crate::rng::Rng;

/// Configuration of the a_y bias. The default, 0.1 m/s² plus a walk of
/// 0.001 m/s²/√s, is a calibrated automotive MEMS accelerometer: the
/// offset is what a 0.6° mounting tilt leaks of gravity (g·sin 0.6° ≈
/// 0.1 m/s²), the walk drifts by about 0.005 m/s² over 20 s and 0.06 m/s²
/// over an hour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccelBias {
    /// Constant offset added to every a_y sample (m/s²). Default 0.1.
    pub offset: f64,
    /// Random-walk density q of the slowly drifting part (m/s²/√s; 0 = a
    /// constant bias). Default 0.001.
    pub random_walk: f64,
}

impl Default for AccelBias {
    fn default() -> Self {
        Self {
            offset: 0.1,
            random_walk: 0.001,
        }
    }
}

impl AccelBias {
    /// No bias at all: offset and random walk zero.
    pub fn none() -> Self {
        Self {
            offset: 0.0,
            random_walk: 0.0,
        }
    }

    /// `true` if both the offset and the random walk are zero.
    pub fn is_none(&self) -> bool {
        self.offset == 0.0 && self.random_walk == 0.0
    }

    /// Checks that the offset is within ±5 m/s² (half a g) and the walk
    /// density within [0, 1] m/s²/√s, both finite.
    pub fn validate(&self) -> Result<(), SimError> {
        check_range(
            "noise.ay_bias.offset",
            self.offset,
            -5.0,
            5.0,
            "a finite offset in [-5, 5] (m/s²; a real sensor is within about ±0.5)",
        )?;
        check_range(
            "noise.ay_bias.random_walk",
            self.random_walk,
            0.0,
            1.0,
            "a finite random-walk density in [0, 1] (m/s²/√s; 0 = constant bias)",
        )
    }
}

/// The bias of one run, sample by sample.
#[derive(Debug, Clone)]
pub struct BiasSource {
    rng: Rng,
    offset: f64,
    walk: f64,
    walk_step_std: f64,
}

impl BiasSource {
    /// The bias `config` sampled every `sample_period_s` seconds, its walk
    /// drawn from a stream seeded with `seed`.
    pub fn new(config: &AccelBias, sample_period_s: f64, seed: u64) -> Self {
        Self {
            rng: Rng::seed_from_u64(seed),
            offset: config.offset,
            walk: 0.0,
            walk_step_std: config.random_walk * sample_period_s.sqrt(),
        }
    }

    /// The bias of the next sample (m/s²). Exactly the offset while the walk
    /// density is zero.
    pub fn sample(&mut self) -> f64 {
        let bias = self.offset + self.walk;
        if self.walk_step_std > 0.0 {
            self.walk += self.walk_step_std * self.rng.normal();
        }
        bias
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_bias_is_exactly_the_offset() {
        let config = AccelBias {
            offset: -0.2,
            random_walk: 0.0,
        };
        let mut source = BiasSource::new(&config, 0.01, 3);
        assert!((0..1000).all(|_| source.sample() == -0.2));
        let mut none = BiasSource::new(&AccelBias::none(), 0.01, 3);
        assert!((0..1000).all(|_| none.sample() == 0.0));
        assert!(AccelBias::none().is_none() && !AccelBias::default().is_none());
    }

    #[test]
    fn random_walk_spreads_as_q_root_t_and_is_reproducible() {
        let config = AccelBias {
            offset: 0.0,
            random_walk: 0.01,
        };
        let (period, steps, runs) = (0.01, 2000, 400);
        let finals: Vec<f64> = (0..runs)
            .map(|seed| {
                let mut source = BiasSource::new(&config, period, seed);
                (0..=steps).map(|_| source.sample()).last().unwrap_or(0.0)
            })
            .collect();
        let variance = finals.iter().map(|b| b * b).sum::<f64>() / runs as f64;
        // Var = q²·t = 1e-4·20 s; 400 runs: the sample variance is within ~±14 % (2σ).
        let expected = 0.01 * 0.01 * period * steps as f64;
        assert!(
            (variance / expected - 1.0).abs() < 0.2,
            "variance {variance} vs {expected}"
        );
        let mut first = BiasSource::new(&config, period, 11);
        let mut second = BiasSource::new(&config, period, 11);
        assert!((0..500).all(|_| first.sample().to_bits() == second.sample().to_bits()));
    }

    #[test]
    fn bad_bias_values_are_rejected_by_name() {
        let bad = AccelBias {
            offset: f64::NAN,
            ..AccelBias::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("ay_bias.offset"));
        let bad = AccelBias {
            random_walk: -0.001,
            ..AccelBias::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("ay_bias.random_walk"));
        assert!(AccelBias::default().validate().is_ok());
    }
}
