//! Scoring a filter's estimates against a log's ground truth (SPEC §6.3):
//! the RMSE (P38) of yaw rate r, sideslip β and speed u over the samples
//! whose true speed is at least a threshold, beside the β = 0 baseline on
//! the same samples, the largest errors, and whether the filter diverged.
//!
//! Pure computation: the caller runs the filter and pairs each sample's
//! estimate (or `None` where the tracker rejected the sample) with the
//! sample's [`Reference`].
//!
//! ```
//! use sideslip_estimator::evaluate::{Reference, Score};
//! use sideslip_estimator::{Sample, Tracker, TrackerConfig};
//!
//! let mut tracker = Tracker::new(TrackerConfig::default())?;
//! let mut score = Score::default();
//! for k in 0..200 {
//!     let sample = Sample { t_us: k * 10_000, steer: 0.0, ax: 0.0,
//!                           yaw_rate: Some(0.0), ay: Some(0.0), speed: Some(20.0) };
//!     let truth = Reference { yaw_rate: Some(0.0), beta: Some(0.01), speed: Some(20.0) };
//!     score.add(tracker.step(&sample).ok().as_ref(), &truth, 5.0);
//! }
//! assert_eq!(score.scored, 200);
//! assert!((score.zero_beta.value().unwrap() - 0.01).abs() < 1e-12);
//! assert!(!score.diverged());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::metrics::Rmse;
use crate::tracker::Estimate;

/// The speed threshold of SPEC §6.3 below which samples are not scored, m/s.
pub const DEFAULT_MIN_SPEED: f64 = 5.0;

/// Errors beyond which, at any scored sample, a run counts as diverged
/// (SPEC §6.3): yaw rate 0.5 rad/s, sideslip 0.3 rad, speed 5 m/s. Far
/// beyond the error of a working filter on a car (and beyond the whole
/// range of β on the logs we know), so only a filter that has left the
/// vehicle's state crosses them.
pub const DIVERGENCE: [f64; 3] = [0.5, 0.3, 5.0];

/// The ground truth of one sample; each channel `None` when the log lacks
/// it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reference {
    /// True yaw rate, rad/s.
    pub yaw_rate: Option<f64>,
    /// True sideslip angle, rad.
    pub beta: Option<f64>,
    /// True longitudinal speed, m/s: decides whether the sample is scored.
    pub speed: Option<f64>,
}

/// The scores of one filter over one track, or pooled over several
/// ([`Score::merge`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Score {
    /// RMSE of the yaw rate over the scored samples with a true yaw rate.
    pub yaw_rate: Rmse,
    /// RMSE of β over the scored samples with a true β.
    pub beta: Rmse,
    /// RMSE of the speed over the scored samples.
    pub speed: Rmse,
    /// The β = 0 baseline: RMSE of answering β = 0 on the same samples as
    /// [`Score::beta`], that is the RMS of the true β.
    pub zero_beta: Rmse,
    /// Largest absolute error of r, β and u over the scored samples (NaN
    /// if an estimate was not finite).
    pub max_error: [f64; 3],
    /// Samples at or above the speed threshold that have an estimate.
    pub scored: u64,
    /// Samples at or above the speed threshold whose sample the tracker
    /// rejected (no estimate): not in the RMSEs.
    pub rejected: u64,
    /// Samples below the threshold or without a true speed: not scored.
    pub unscored: u64,
}

impl Score {
    /// Adds one sample: its estimate (`None` if the tracker rejected the
    /// sample) and its truth. Scored only if the true speed is at least
    /// `min_speed`.
    pub fn add(&mut self, estimate: Option<&Estimate>, reference: &Reference, min_speed: f64) {
        let Some(true_speed) = reference.speed.filter(|u| *u >= min_speed) else {
            self.unscored += 1;
            return;
        };
        let Some(estimate) = estimate else {
            self.rejected += 1;
            return;
        };
        self.scored += 1;
        self.record(2, estimate.speed, true_speed);
        if let Some(r) = reference.yaw_rate {
            self.record(0, estimate.yaw_rate, r);
        }
        if let Some(beta) = reference.beta {
            self.record(1, estimate.beta, beta);
            self.zero_beta.add(0.0, beta);
        }
    }

    fn record(&mut self, channel: usize, estimate: f64, truth: f64) {
        let accumulator = match channel {
            0 => &mut self.yaw_rate,
            1 => &mut self.beta,
            _ => &mut self.speed,
        };
        accumulator.add(estimate, truth);
        // `f64::max` would drop a NaN; keep it, so that a non-finite
        // estimate marks the run as diverged.
        let error = (estimate - truth).abs();
        let largest = &mut self.max_error[channel];
        if error.is_nan() || *largest < error {
            *largest = error;
        }
    }

    /// Pools `other` into `self`: the RMSEs become those over both sets of
    /// samples (not a mean of the two RMSEs).
    pub fn merge(&mut self, other: &Score) {
        self.yaw_rate.merge(&other.yaw_rate);
        self.beta.merge(&other.beta);
        self.speed.merge(&other.speed);
        self.zero_beta.merge(&other.zero_beta);
        for (mine, theirs) in self.max_error.iter_mut().zip(other.max_error) {
            if mine.is_nan() || theirs.is_nan() {
                *mine = f64::NAN;
            } else {
                *mine = mine.max(theirs);
            }
        }
        self.scored += other.scored;
        self.rejected += other.rejected;
        self.unscored += other.unscored;
    }

    /// Whether some scored error reached [`DIVERGENCE`] (or was not finite).
    pub fn diverged(&self) -> bool {
        self.max_error
            .iter()
            .zip(DIVERGENCE)
            .any(|(error, limit)| error.is_nan() || *error >= limit)
    }

    /// This filter's β RMSE over `reference`'s (e.g. the CKF's); `None`
    /// when either has none or the reference's is zero.
    pub fn beta_ratio(&self, reference: &Score) -> Option<f64> {
        match (self.beta.value(), reference.beta.value()) {
            (Some(mine), Some(theirs)) if theirs > 0.0 => Some(mine / theirs),
            _ => None,
        }
    }
}

/// The score of one track: `estimates[k]` is the estimate of the sample
/// whose truth is `references[k]` (pairs beyond the shorter are ignored).
pub fn score_track<'a>(
    estimates: impl IntoIterator<Item = Option<&'a Estimate>>,
    references: &[Reference],
    min_speed: f64,
) -> Score {
    let mut score = Score::default();
    for (estimate, reference) in estimates.into_iter().zip(references) {
        score.add(estimate, reference, min_speed);
    }
    score
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(yaw_rate: f64, beta: f64, speed: f64) -> Estimate {
        Estimate {
            t_us: 0,
            yaw_rate,
            beta,
            speed,
            covariance: [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
            nis: None,
            iterations: 0,
            flags: 0,
        }
    }

    fn truth(yaw_rate: f64, beta: f64, speed: f64) -> Reference {
        Reference {
            yaw_rate: Some(yaw_rate),
            beta: Some(beta),
            speed: Some(speed),
        }
    }

    #[test]
    fn only_samples_at_or_above_the_threshold_are_scored() {
        let estimates = [
            estimate(0.1, 0.0, 4.0),
            estimate(0.1, 0.02, 6.0),
            estimate(0.0, 0.0, 10.0),
        ];
        let references = [
            truth(0.0, 0.5, 4.9),
            truth(0.1, 0.01, 5.0),
            truth(0.1, -0.01, 10.0),
        ];
        let score = score_track(estimates.iter().map(Some), &references, 5.0);
        assert_eq!((score.scored, score.unscored, score.rejected), (2, 1, 0));
        // β errors 0.01 and 0.01; r errors 0 and 0.1; u errors 1 and 0.
        assert!((score.beta.value().unwrap() - 0.01).abs() < 1e-12);
        assert!((score.yaw_rate.value().unwrap() - (0.01f64 / 2.0).sqrt()).abs() < 1e-12);
        assert!((score.speed.value().unwrap() - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((score.zero_beta.value().unwrap() - 0.01).abs() < 1e-12);
        assert!((score.max_error[1] - 0.01).abs() < 1e-12);
        assert!((score.max_error[2] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejected_samples_and_missing_truth_channels_are_counted_not_scored() {
        let references = [
            truth(0.0, 0.1, 20.0),
            Reference {
                yaw_rate: None,
                beta: Some(0.1),
                speed: Some(20.0),
            },
            Reference {
                speed: None,
                ..truth(0.0, 0.1, 20.0)
            },
        ];
        let e = estimate(0.2, 0.1, 20.0);
        let score = score_track([None, Some(&e), Some(&e)], &references, 5.0);
        assert_eq!((score.scored, score.rejected, score.unscored), (1, 1, 1));
        assert_eq!(score.yaw_rate.count(), 0);
        assert_eq!(score.beta.count(), 1);
        assert_eq!(score.zero_beta.count(), 1);
    }

    #[test]
    fn merging_pools_the_samples() {
        let a = score_track([Some(&estimate(0.0, 0.03, 20.0))], &[truth(0.0, 0.0, 20.0)], 5.0);
        let b_estimates = [estimate(0.0, 0.0, 20.0); 3];
        let b = score_track(b_estimates.iter().map(Some), &[truth(0.0, 0.0, 20.0); 3], 5.0);
        let mut pooled = a;
        pooled.merge(&b);
        // √(0.03²/4) = 0.015, not the mean of the RMSEs (0.03 and 0).
        assert!((pooled.beta.value().unwrap() - 0.015).abs() < 1e-12);
        assert_eq!(pooled.scored, 4);
        assert_eq!(pooled.max_error[1], 0.03);
    }

    #[test]
    fn divergence_is_a_large_or_non_finite_error() {
        let fine = score_track([Some(&estimate(0.0, 0.1, 24.0))], &[truth(0.0, 0.0, 20.0)], 5.0);
        assert!(!fine.diverged());
        for bad in [
            estimate(0.6, 0.0, 20.0),
            estimate(0.0, 0.31, 20.0),
            estimate(0.0, 0.0, 26.0),
        ] {
            assert!(
                score_track([Some(&bad)], &[truth(0.0, 0.0, 20.0)], 5.0).diverged(),
                "{bad:?}"
            );
        }
        let nan = score_track(
            [Some(&estimate(0.0, f64::NAN, 20.0))],
            &[truth(0.0, 0.0, 20.0)],
            5.0,
        );
        assert!(nan.diverged());
        let mut pooled = fine;
        pooled.merge(&nan);
        assert!(pooled.diverged(), "a NaN survives pooling");
    }

    #[test]
    fn beta_ratio_against_a_reference() {
        let half = score_track([Some(&estimate(0.0, 0.01, 20.0))], &[truth(0.0, 0.0, 20.0)], 5.0);
        let full = score_track([Some(&estimate(0.0, 0.02, 20.0))], &[truth(0.0, 0.0, 20.0)], 5.0);
        assert!((half.beta_ratio(&full).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(half.beta_ratio(&Score::default()), None);
    }
}
