//! One vehicle as the service holds it: its [`Tracker`] (which carries its
//! configuration), its counters and latest estimate. Pure computation, no
//! Zenoh and no database: a worker feeds it sample batches and publishes
//! what comes out; the store saves it whole (postcard) and restores it
//! bit for bit.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};
use sideslip_estimator::{flags, Estimate, SampleError, Tracker, TrackerConfig};
use sideslip_proto::{EventKind, FilterHealth, RejectReason, VehicleState, PROTOCOL_VERSION};

use crate::convert::{sample_from_wire, wire_estimate};

use super::vehicle_config::kind_to_wire;

/// How many recent NIS values `FilterHealth::mean_nis` averages.
pub const NIS_WINDOW: usize = 32;

/// Counters of one vehicle since its filter was created (they survive
/// checkpoints, restarts and config changes).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct VehicleCounters {
    /// Samples accepted.
    pub samples_accepted: u64,
    /// Samples rejected (out of order, duplicate, non-finite, implausible).
    pub samples_rejected: u64,
    /// Estimates flagged GAP_RESET.
    pub gap_resets: u64,
    /// Estimates flagged COV_RESET.
    pub covariance_resets: u64,
    /// Estimates flagged NONFINITE_RESET.
    pub non_finite_resets: u64,
    /// Estimates flagged LOW_SPEED.
    pub low_speed_samples: u64,
    /// Estimates flagged OUTLIER.
    pub outliers: u64,
    /// Estimates flagged JITTER.
    pub jitter_events: u64,
    /// The latest NIS values, oldest first (at most [`NIS_WINDOW`]).
    pub recent_nis: VecDeque<f64>,
}

/// What became of one sample batch: the estimates to publish (one per
/// accepted sample, in order), the events and the rejections.
#[derive(Debug, Default)]
pub struct BatchOutcome {
    /// One estimate per accepted sample, in order.
    pub estimates: Vec<sideslip_proto::Estimate>,
    /// Events for `…/events`: the sample's time, the kind and a message.
    pub events: Vec<(Option<i64>, EventKind, String)>,
    /// Rejected samples: reason and message (each also has an event).
    pub rejected: Vec<(RejectReason, String)>,
}

/// One vehicle's filter, counters and latest estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vehicle {
    /// The filter with its configuration.
    pub tracker: Tracker,
    /// Counters since the filter was created.
    pub counters: VehicleCounters,
    /// The latest estimate (kept across config changes, which restart the
    /// tracker).
    pub last: Option<Estimate>,
}

/// The reject reason of a tracker error.
pub fn reason_of(error: &SampleError) -> RejectReason {
    match error {
        SampleError::NonFiniteInput { .. } => RejectReason::NonFiniteInput,
        SampleError::ImplausibleInput { .. } => RejectReason::ImplausibleInput,
        SampleError::OutOfOrder { .. } => RejectReason::OutOfOrder,
        SampleError::Duplicate { .. } => RejectReason::Duplicate,
    }
}

impl Vehicle {
    /// A vehicle that has seen no sample, with a validated config.
    pub fn new(config: TrackerConfig) -> Result<Self, sideslip_estimator::ConfigError> {
        Ok(Self {
            tracker: Tracker::new(config)?,
            counters: VehicleCounters::default(),
            last: None,
        })
    }

    /// The configuration in force.
    pub fn config(&self) -> &TrackerConfig {
        self.tracker.config()
    }

    /// Replaces the configuration (already validated): the filter restarts
    /// from the next sample (flag INITIALISED), counters are kept, and
    /// samples not newer than the last accepted one are still rejected.
    pub fn set_config(&mut self, config: TrackerConfig) -> Result<(), sideslip_estimator::ConfigError> {
        self.tracker = Tracker::new(config)?;
        Ok(())
    }

    /// Whether no sample was ever accepted.
    pub fn is_fresh(&self) -> bool {
        self.counters.samples_accepted == 0 && self.counters.samples_rejected == 0
    }

    /// Runs one batch through the tracker, in order.
    pub fn process(&mut self, samples: &[sideslip_proto::Sample]) -> BatchOutcome {
        let mut out = BatchOutcome {
            estimates: Vec::with_capacity(samples.len()),
            ..BatchOutcome::default()
        };
        for wire in samples {
            let sample = sample_from_wire(wire);
            // The tracker restarts on a config change; the service still
            // keeps each vehicle's time strictly increasing.
            let order = match self.last {
                Some(last) if self.tracker.last_estimate().is_none() && sample.t_us == last.t_us => {
                    Err(SampleError::Duplicate { t_us: sample.t_us })
                }
                Some(last) if self.tracker.last_estimate().is_none() && sample.t_us < last.t_us => {
                    Err(SampleError::OutOfOrder {
                        t_us: sample.t_us,
                        last_t_us: last.t_us,
                    })
                }
                _ => Ok(()),
            };
            match order.and_then(|()| self.tracker.step(&sample)) {
                Ok(estimate) => {
                    self.count(&estimate);
                    for (bit, kind, what) in [
                        (
                            flags::GAP_RESET,
                            EventKind::GapReset,
                            "gap longer than max_gap: filter re-initialised",
                        ),
                        (
                            flags::COV_RESET,
                            EventKind::CovarianceReset,
                            "covariance reset to P0",
                        ),
                        (
                            flags::NONFINITE_RESET,
                            EventKind::NonFiniteReset,
                            "non-finite result: filter reset",
                        ),
                    ] {
                        if estimate.flags & bit != 0 {
                            out.events.push((Some(estimate.t_us), kind, what.to_owned()));
                        }
                    }
                    self.last = Some(estimate);
                    out.estimates.push(wire_estimate(&estimate));
                }
                Err(error) => {
                    self.counters.samples_rejected += 1;
                    let reason = reason_of(&error);
                    let message = error.to_string();
                    out.events.push((
                        Some(sample.t_us),
                        EventKind::SampleRejected { reason },
                        message.clone(),
                    ));
                    out.rejected.push((reason, message));
                }
            }
        }
        out
    }

    fn count(&mut self, estimate: &Estimate) {
        let c = &mut self.counters;
        c.samples_accepted += 1;
        for (bit, counter) in [
            (flags::GAP_RESET, &mut c.gap_resets),
            (flags::COV_RESET, &mut c.covariance_resets),
            (flags::NONFINITE_RESET, &mut c.non_finite_resets),
            (flags::LOW_SPEED, &mut c.low_speed_samples),
            (flags::OUTLIER, &mut c.outliers),
            (flags::JITTER, &mut c.jitter_events),
        ] {
            if estimate.flags & bit != 0 {
                *counter += 1;
            }
        }
        if let Some(nis) = estimate.nis {
            if c.recent_nis.len() == NIS_WINDOW {
                c.recent_nis.pop_front();
            }
            c.recent_nis.push_back(nis);
        }
    }

    /// The reply to a state query.
    pub fn state(&self, vehicle_id: &str) -> VehicleState {
        let c = &self.counters;
        let mean_nis =
            (!c.recent_nis.is_empty()).then(|| c.recent_nis.iter().sum::<f64>() / c.recent_nis.len() as f64);
        VehicleState {
            version: PROTOCOL_VERSION,
            vehicle_id: vehicle_id.to_owned(),
            last: self.last.as_ref().map(wire_estimate),
            samples_accepted: c.samples_accepted,
            samples_rejected: c.samples_rejected,
            filter: kind_to_wire(self.config().filter.kind),
            health: FilterHealth {
                gap_resets: c.gap_resets,
                covariance_resets: c.covariance_resets,
                non_finite_resets: c.non_finite_resets,
                low_speed_samples: c.low_speed_samples,
                outliers: c.outliers,
                jitter_events: c.jitter_events,
                adapting: self.last.is_some_and(|e| e.flags & flags::ADAPTING != 0),
                mean_nis,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_us: i64) -> sideslip_proto::Sample {
        sideslip_proto::Sample {
            t_us,
            steer: 0.3,
            ax: 0.0,
            yaw_rate: Some(0.05),
            ay: Some(1.0),
            speed: Some(20.0),
        }
    }

    #[test]
    fn a_batch_gives_one_estimate_per_accepted_sample_and_events_for_the_rest() {
        let mut v = Vehicle::new(TrackerConfig::default()).unwrap();
        let mut nan = sample(20_000);
        nan.steer = f64::NAN;
        let out = v.process(&[
            sample(0),
            sample(10_000),
            sample(10_000),
            nan,
            sample(5_000),
            sample(30_000),
        ]);
        assert_eq!(
            out.estimates.iter().map(|e| e.t_us).collect::<Vec<_>>(),
            [0, 10_000, 30_000]
        );
        let reasons: Vec<_> = out.rejected.iter().map(|(r, _)| *r).collect();
        assert_eq!(
            reasons,
            [
                RejectReason::Duplicate,
                RejectReason::NonFiniteInput,
                RejectReason::OutOfOrder
            ]
        );
        assert_eq!((v.counters.samples_accepted, v.counters.samples_rejected), (3, 3));
        assert_eq!(v.state("car").last.map(|e| e.t_us), Some(30_000));
    }

    #[test]
    fn a_config_change_restarts_the_filter_but_keeps_time_increasing() {
        let mut v = Vehicle::new(TrackerConfig::default()).unwrap();
        v.process(&[sample(0), sample(10_000)]);
        v.set_config(TrackerConfig::with_kind(sideslip_estimator::FilterKind::Ckf))
            .unwrap();
        let out = v.process(&[sample(10_000), sample(5_000), sample(20_000)]);
        assert_eq!(out.rejected.len(), 2);
        assert_eq!(out.estimates.len(), 1);
        assert_ne!(out.estimates[0].flags & flags::INITIALISED, 0);
        assert_eq!(v.state("car").filter, sideslip_proto::FilterKind::Ckf);
    }
}
