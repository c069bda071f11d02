//! One vehicle as the service holds it: its [`Tracker`] (which carries its
//! configuration) and its [`Books`] (counters, latest estimate, and the
//! service's per-sample checks). Pure computation, no Zenoh and no
//! database: a worker steps its vehicles' filters in its lanes and runs
//! every sample through the books; the store saves a [`Vehicle`] whole
//! (postcard) and restores it bit for bit.

use std::collections::VecDeque;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sideslip_estimator::{flags, Estimate, Sample, SampleError, Tracker, TrackerConfig};
use sideslip_proto::{EventKind, FilterHealth, RejectReason, VehicleState, PROTOCOL_VERSION};

use sideslip_convert::{sample_from_wire, wire_estimate};

use sideslip_convert::vehicle_config::kind_to_wire;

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

/// The clock policy applied to a batch (`docs/PROTOCOL.md` §4.1): what a
/// sample's time may be, against the service's clock and the vehicle's
/// last accepted time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockPolicy {
    /// The latest `t_us` accepted: the service's clock (µs since the Unix
    /// epoch) plus `max_clock_skew`.
    pub latest_us: i64,
    /// A sample more than this many µs older than the vehicle's last
    /// accepted one restarts its track (a clock reset) instead of being
    /// rejected as out of order.
    pub reset_after_us: i64,
}

impl ClockPolicy {
    /// The policy at the service's clock now.
    pub fn now(max_clock_skew: Duration, clock_reset_after: Duration) -> Self {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_micros()).unwrap_or(i64::MAX));
        let micros = |d: Duration| i64::try_from(d.as_micros()).unwrap_or(i64::MAX);
        Self {
            latest_us: now.saturating_add(micros(max_clock_skew)),
            reset_after_us: micros(clock_reset_after),
        }
    }

    /// A policy that accepts any time and never restarts a track: the
    /// tracker's own rules alone (for offline tests of a vehicle).
    pub fn unbounded() -> Self {
        Self {
            latest_us: i64::MAX,
            reset_after_us: i64::MAX,
        }
    }
}

/// One vehicle's filter, counters and latest estimate: what the store
/// saves (postcard: the tracker, then the books' fields, in this order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vehicle {
    /// The filter with its configuration, boxed (docs/PERFORMANCE.md,
    /// "Memory per vehicle"). Serialised as the tracker itself. A worker
    /// keeps it in its lanes instead ([`super::worker`]).
    pub tracker: Box<Tracker>,
    /// The service's books on it: counters and latest estimate.
    pub books: Books,
}

/// What the service keeps on a vehicle beside its filter: the counters
/// and the latest estimate (kept across config changes, which restart the
/// filter). Its per-sample checks ([`Books::screen`]) and accounting
/// ([`Books::record`]) are the same whichever filter steps the sample: a
/// worker's lanes, or the vehicle's own tracker ([`Vehicle::process`]).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Books {
    /// Counters since the filter was created.
    pub counters: VehicleCounters,
    /// The latest estimate.
    pub last: Option<Estimate>,
}

/// What the service's checks make of a sample before its filter sees it
/// (`docs/PROTOCOL.md` §4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Screened {
    /// Rejected by the service (counted, and reported in the outcome).
    Rejected,
    /// The filter steps it.
    Step,
    /// The vehicle's clock went back beyond `clock_reset_after` from this
    /// estimate: the filter restarts its track and steps it; if it rejects
    /// the sample anyway, the filter is left as it was before the restart
    /// ([`step_restarted`]).
    ClockReset(Estimate),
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

/// Steps `tracker` with `sample` after a clock reset: its track restarted
/// first, and `tracker` unchanged if the sample is rejected anyway.
pub fn step_restarted(tracker: &mut Tracker, sample: &Sample) -> Result<Estimate, SampleError> {
    let mut restarted = tracker.clone();
    restarted.restart_track();
    let result = restarted.step(sample);
    if result.is_ok() {
        *tracker = restarted;
    }
    result
}

impl Vehicle {
    /// A vehicle that has seen no sample, with a validated config.
    pub fn new(config: TrackerConfig) -> Result<Self, sideslip_estimator::ConfigError> {
        Ok(Self {
            tracker: Box::new(Tracker::new(config)?),
            books: Books::default(),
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
        *self.tracker = Tracker::new(config)?;
        Ok(())
    }

    /// Runs one batch through the vehicle's own tracker, in order, under
    /// `clock` (a worker steps its vehicles' samples in its lanes, with the
    /// same [`Books`] checks).
    pub fn process(&mut self, samples: &[sideslip_proto::Sample], clock: &ClockPolicy) -> BatchOutcome {
        let mut out = BatchOutcome {
            estimates: Vec::with_capacity(samples.len()),
            ..BatchOutcome::default()
        };
        for wire in samples {
            let sample = sample_from_wire(wire);
            let started = self.tracker.last_estimate().is_some();
            let result = match self.books.screen(&mut out, &sample, clock, started) {
                Screened::Rejected => continue,
                Screened::Step => (self.tracker.step(&sample), None),
                Screened::ClockReset(last) => (step_restarted(&mut self.tracker, &sample), Some(last)),
            };
            self.books.record(&mut out, &sample, result.0, result.1);
        }
        out
    }

    /// The reply to a state query.
    pub fn state(&self, vehicle_id: &str) -> VehicleState {
        self.books.state(vehicle_id, self.config())
    }
}

impl Books {
    /// Whether no sample was ever accepted or rejected.
    pub fn is_fresh(&self) -> bool {
        self.counters.samples_accepted == 0 && self.counters.samples_rejected == 0
    }

    /// The service's checks of `sample` under `clock`, before the filter:
    /// its time against the service's clock, a clock reset, and — while
    /// the filter has not started a track since a config change
    /// (`track_started` false) — the vehicle's time order, which the
    /// service keeps strictly increasing but for a clock reset. A rejection
    /// is counted and reported in `out`.
    pub fn screen(
        &mut self,
        out: &mut BatchOutcome,
        sample: &Sample,
        clock: &ClockPolicy,
        track_started: bool,
    ) -> Screened {
        if sample.t_us > clock.latest_us {
            self.reject(
                out,
                sample.t_us,
                RejectReason::FutureTime,
                format!(
                    "sample at t_us = {} is more than max_clock_skew ahead of the service's clock; \
                 send times in µs since the Unix epoch from a synchronised clock, or from the unit's boot",
                    sample.t_us
                ),
            );
            return Screened::Rejected;
        }
        if let Some(last) = self
            .last
            .filter(|last| i128::from(last.t_us) - i128::from(sample.t_us) > i128::from(clock.reset_after_us))
        {
            return Screened::ClockReset(last);
        }
        let order = match self.last {
            Some(last) if !track_started && sample.t_us == last.t_us => {
                Err(SampleError::Duplicate { t_us: sample.t_us })
            }
            Some(last) if !track_started && sample.t_us < last.t_us => Err(SampleError::OutOfOrder {
                t_us: sample.t_us,
                last_t_us: last.t_us,
            }),
            _ => Ok(()),
        };
        match order {
            Ok(()) => Screened::Step,
            Err(error) => {
                self.reject(out, sample.t_us, reason_of(&error), error.to_string());
                Screened::Rejected
            }
        }
    }

    /// Accounts for the filter's `result` for `sample`: an estimate is
    /// counted, its reset flags reported and it is kept as the latest (after
    /// a clock reset from `clock_reset`, reported too); an error is counted
    /// and reported as a rejection.
    pub fn record(
        &mut self,
        out: &mut BatchOutcome,
        sample: &Sample,
        result: Result<Estimate, SampleError>,
        clock_reset: Option<Estimate>,
    ) {
        let estimate = match result {
            Ok(estimate) => estimate,
            Err(error) => return self.reject(out, sample.t_us, reason_of(&error), error.to_string()),
        };
        if let Some(last) = clock_reset {
            out.events.push((
                Some(sample.t_us),
                EventKind::ClockReset,
                format!(
                    "clock went back from t_us = {} to {} (more than clock_reset_after): \
                     track restarted from this sample",
                    last.t_us, sample.t_us
                ),
            ));
        }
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

    /// Counts a rejected sample and reports it.
    fn reject(&mut self, out: &mut BatchOutcome, t_us: i64, reason: RejectReason, message: String) {
        self.counters.samples_rejected += 1;
        out.events
            .push((Some(t_us), EventKind::SampleRejected { reason }, message.clone()));
        out.rejected.push((reason, message));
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

    /// The reply to a state query, for a vehicle whose filter runs with
    /// `config`.
    pub fn state(&self, vehicle_id: &str, config: &TrackerConfig) -> VehicleState {
        let c = &self.counters;
        let mean_nis =
            (!c.recent_nis.is_empty()).then(|| c.recent_nis.iter().sum::<f64>() / c.recent_nis.len() as f64);
        VehicleState {
            version: PROTOCOL_VERSION,
            vehicle_id: vehicle_id.to_owned(),
            last: self.last.as_ref().map(wire_estimate),
            samples_accepted: c.samples_accepted,
            samples_rejected: c.samples_rejected,
            filter: kind_to_wire(config.filter.kind),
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

    /// The service's clock at 1000 s, 5 s of skew allowed, resets beyond 2 s back.
    const CLOCK: ClockPolicy = ClockPolicy {
        latest_us: 1_005_000_000,
        reset_after_us: 2_000_000,
    };

    #[test]
    fn a_far_future_time_is_rejected_and_does_not_move_the_vehicles_time() {
        let mut v = Vehicle::new(TrackerConfig::default()).unwrap();
        let out = v.process(&[sample(0), sample(1 << 62), sample(10_000)], &CLOCK);
        assert_eq!(
            out.estimates.iter().map(|e| e.t_us).collect::<Vec<_>>(),
            [0, 10_000]
        );
        assert_eq!(out.rejected.len(), 1);
        assert_eq!(out.rejected[0].0, RejectReason::FutureTime);
        assert!(
            out.rejected[0].1.contains("max_clock_skew"),
            "{}",
            out.rejected[0].1
        );
        // Just inside the allowed skew is accepted.
        let out = v.process(&[sample(CLOCK.latest_us)], &CLOCK);
        assert_eq!(out.estimates.len(), 1);
    }

    #[test]
    fn a_large_step_back_restarts_the_track_and_a_small_one_is_out_of_order() {
        let mut v = Vehicle::new(TrackerConfig::default()).unwrap();
        v.process(&[sample(500_000_000), sample(500_010_000)], &CLOCK);
        let out = v.process(&[sample(499_000_000)], &CLOCK);
        assert_eq!(out.rejected[0].0, RejectReason::OutOfOrder);
        // A reboot: the clock starts again at 0.
        let out = v.process(&[sample(0), sample(10_000), sample(5_000)], &CLOCK);
        assert_eq!(
            out.estimates.iter().map(|e| e.t_us).collect::<Vec<_>>(),
            [0, 10_000]
        );
        assert_ne!(out.estimates[0].flags & flags::INITIALISED, 0);
        assert_eq!(out.estimates[1].flags & flags::INITIALISED, 0);
        assert!(out
            .events
            .iter()
            .any(|(t, kind, _)| *t == Some(0) && *kind == EventKind::ClockReset));
        assert_eq!(
            out.rejected.len(),
            1,
            "a small step back after the reset is out_of_order"
        );
        assert_eq!(
            (
                v.books.counters.samples_accepted,
                v.books.counters.samples_rejected
            ),
            (4, 2)
        );
    }

    #[test]
    fn a_batch_gives_one_estimate_per_accepted_sample_and_events_for_the_rest() {
        let mut v = Vehicle::new(TrackerConfig::default()).unwrap();
        let mut nan = sample(20_000);
        nan.steer = f64::NAN;
        let out = v.process(
            &[
                sample(0),
                sample(10_000),
                sample(10_000),
                nan,
                sample(5_000),
                sample(30_000),
            ],
            &CLOCK,
        );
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
        assert_eq!(
            (
                v.books.counters.samples_accepted,
                v.books.counters.samples_rejected
            ),
            (3, 3)
        );
        assert_eq!(v.state("car").last.map(|e| e.t_us), Some(30_000));
    }

    #[test]
    fn a_config_change_restarts_the_filter_but_keeps_time_increasing() {
        let mut v = Vehicle::new(TrackerConfig::default()).unwrap();
        v.process(&[sample(0), sample(10_000)], &CLOCK);
        v.set_config(TrackerConfig::with_kind(sideslip_estimator::FilterKind::Ckf))
            .unwrap();
        let out = v.process(&[sample(10_000), sample(5_000), sample(20_000)], &CLOCK);
        assert_eq!(out.rejected.len(), 2);
        assert_eq!(out.estimates.len(), 1);
        assert_ne!(out.estimates[0].flags & flags::INITIALISED, 0);
        assert_eq!(v.state("car").filter, sideslip_proto::FilterKind::Ckf);
    }
}
