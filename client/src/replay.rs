//! Replaying a sample log (SPEC §7) as the vehicles sent it: records are
//! grouped by vehicle (file order kept within each vehicle), cut into
//! batches, and scheduled by sample time across all vehicles, so that a
//! real-time replay sends each batch when its last sample "happened".
//!
//! ```
//! use std::num::NonZeroUsize;
//! use sideslip_client::replay::{group_by_vehicle, plan};
//! use sideslip_proto::csvlog::SampleLogReader;
//! let log = "vehicle_id,t,steer,ax,yaw_rate,ay,speed\n\
//!            car-a,0.00,0,0,,,20\n\
//!            car-b,0.00,0,0,,,20\n\
//!            car-a,0.01,0,0,,,20\n\
//!            car-b,0.01,0,0,,,20\n";
//! let records = SampleLogReader::new(log.as_bytes()).unwrap().map(|r| r.unwrap());
//! let grouped = group_by_vehicle(records, None);
//! assert_eq!(grouped.vehicles.len(), 2);
//! let plan = plan(grouped.vehicles, NonZeroUsize::new(2).unwrap());
//! assert_eq!(plan.batches.len(), 2);
//! assert_eq!(plan.batches[0].due_us, 10_000); // sent when its last sample is due
//! ```

use std::collections::HashMap;
use std::num::NonZeroUsize;
use std::time::Duration;

use sideslip_proto::csvlog::SampleRecord;
use sideslip_proto::{Sample, VehicleId};

/// The samples of one vehicle, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleLog {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// Its samples, in the order of the log.
    pub samples: Vec<Sample>,
}

/// A log grouped by vehicle.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Grouped {
    /// The vehicles in the order of their first record.
    pub vehicles: Vec<VehicleLog>,
    /// Samples left out because their vehicle was over the vehicle limit.
    pub samples_over_limit: usize,
}

/// Groups `records` by vehicle. With `vehicles_limit`, only the first that
/// many vehicles (in order of their first record) are kept; the samples of
/// the others are counted in [`Grouped::samples_over_limit`].
pub fn group_by_vehicle(
    records: impl IntoIterator<Item = SampleRecord>,
    vehicles_limit: Option<usize>,
) -> Grouped {
    let mut grouped = Grouped::default();
    let mut index: HashMap<VehicleId, usize> = HashMap::new();
    for record in records {
        let slot = match index.get(&record.vehicle_id) {
            Some(&i) => i,
            None if vehicles_limit.is_some_and(|limit| grouped.vehicles.len() >= limit) => {
                grouped.samples_over_limit += 1;
                continue;
            }
            None => {
                index.insert(record.vehicle_id.clone(), grouped.vehicles.len());
                grouped.vehicles.push(VehicleLog {
                    vehicle: record.vehicle_id,
                    samples: Vec::new(),
                });
                grouped.vehicles.len() - 1
            }
        };
        grouped.vehicles[slot].samples.push(record.sample);
    }
    grouped
}

/// One batch of one vehicle and when it is due.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedBatch {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// The samples, in log order.
    pub samples: Vec<Sample>,
    /// Log time at which the batch is complete, µs: the latest sample time
    /// of the vehicle up to the batch's last sample.
    pub due_us: i64,
}

/// The batches of a replay in sending order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplayPlan {
    /// Batches ordered by [`PlannedBatch::due_us`]; the batches of one
    /// vehicle stay in log order.
    pub batches: Vec<PlannedBatch>,
    /// The earliest sample time of the log, µs: log time zero of a
    /// real-time replay.
    pub start_us: i64,
    /// Number of vehicles.
    pub vehicles: usize,
    /// Number of samples.
    pub samples: usize,
}

/// Cuts each vehicle's samples into batches of at most `batch` samples and
/// orders all batches by due time (ties keep vehicle order).
pub fn plan(vehicles: Vec<VehicleLog>, batch: NonZeroUsize) -> ReplayPlan {
    let mut plan = ReplayPlan {
        vehicles: vehicles.len(),
        start_us: vehicles
            .iter()
            .flat_map(|v| v.samples.iter().map(|s| s.t_us))
            .min()
            .unwrap_or(0),
        ..ReplayPlan::default()
    };
    for log in vehicles {
        plan.samples += log.samples.len();
        let mut latest = i64::MIN;
        for chunk in log.samples.chunks(batch.get()) {
            // The running maximum keeps a vehicle's batches in order even if
            // its log goes back in time (the service rejects those samples).
            latest = chunk.iter().map(|s| s.t_us).fold(latest, i64::max);
            plan.batches.push(PlannedBatch {
                vehicle: log.vehicle.clone(),
                samples: chunk.to_vec(),
                due_us: latest,
            });
        }
    }
    // Stable: equal due times keep vehicle order, and a vehicle's own
    // batches have non-decreasing due times, so they keep log order.
    plan.batches.sort_by_key(|b| b.due_us);
    plan
}

/// How long a real-time replay waits before sending a batch due at
/// `due_us`, when the log starts at `start_us` and `elapsed` has passed
/// since the replay started. Zero when the batch is late.
///
/// ```
/// use std::time::Duration;
/// use sideslip_client::replay::wait_before;
/// assert_eq!(wait_before(1_500_000, 1_000_000, Duration::from_millis(200)), Duration::from_millis(300));
/// assert_eq!(wait_before(1_500_000, 1_000_000, Duration::from_secs(1)), Duration::ZERO);
/// ```
pub fn wait_before(due_us: i64, start_us: i64, elapsed: Duration) -> Duration {
    let offset_us = u64::try_from(due_us.saturating_sub(start_us)).unwrap_or(0);
    Duration::from_micros(offset_us).saturating_sub(elapsed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_proto::csvlog::Truth;

    fn record(vehicle: &str, t_us: i64) -> SampleRecord {
        SampleRecord {
            vehicle_id: VehicleId::new(vehicle).expect("valid id"),
            sample: Sample {
                t_us,
                steer: 0.0,
                ax: 0.0,
                yaw_rate: None,
                ay: None,
                speed: Some(20.0),
            },
            truth: Truth::default(),
        }
    }

    fn times(samples: &[Sample]) -> Vec<i64> {
        samples.iter().map(|s| s.t_us).collect()
    }

    #[test]
    fn grouping_keeps_first_appearance_and_file_order_per_vehicle() {
        let records = [
            record("b", 0),
            record("a", 5),
            record("b", 10),
            record("a", 15),
            record("b", 7),
        ];
        let grouped = group_by_vehicle(records, None);
        let names: Vec<&str> = grouped.vehicles.iter().map(|v| v.vehicle.as_str()).collect();
        assert_eq!(names, ["b", "a"]);
        assert_eq!(times(&grouped.vehicles[0].samples), [0, 10, 7]);
        assert_eq!(times(&grouped.vehicles[1].samples), [5, 15]);
        assert_eq!(grouped.samples_over_limit, 0);
    }

    #[test]
    fn vehicle_limit_keeps_the_first_vehicles_and_counts_the_rest() {
        let records = [
            record("a", 0),
            record("b", 0),
            record("c", 0),
            record("a", 1),
            record("c", 1),
        ];
        let grouped = group_by_vehicle(records, Some(2));
        let names: Vec<&str> = grouped.vehicles.iter().map(|v| v.vehicle.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        assert_eq!(times(&grouped.vehicles[0].samples), [0, 1]);
        assert_eq!(grouped.samples_over_limit, 2);
    }

    #[test]
    fn plan_cuts_batches_and_orders_them_by_last_sample_time() {
        let records = [
            record("a", 0),
            record("b", 1),
            record("a", 10),
            record("b", 11),
            record("a", 20),
            record("b", 21),
        ];
        let grouped = group_by_vehicle(records, None);
        let plan = plan(grouped.vehicles, NonZeroUsize::new(2).expect("nonzero"));
        assert_eq!((plan.vehicles, plan.samples, plan.start_us), (2, 6, 0));
        let order: Vec<(&str, i64, Vec<i64>)> = plan
            .batches
            .iter()
            .map(|b| (b.vehicle.as_str(), b.due_us, times(&b.samples)))
            .collect();
        assert_eq!(
            order,
            [
                ("a", 10, vec![0, 10]),
                ("b", 11, vec![1, 11]),
                ("a", 20, vec![20]),
                ("b", 21, vec![21]),
            ]
        );
    }

    #[test]
    fn plan_keeps_a_vehicles_batches_in_log_order_when_time_goes_back() {
        let records = [
            record("a", 100),
            record("a", 50),
            record("b", 60),
            record("a", 70),
        ];
        let grouped = group_by_vehicle(records, None);
        let plan = plan(grouped.vehicles, NonZeroUsize::new(1).expect("nonzero"));
        let a: Vec<(i64, i64)> = plan
            .batches
            .iter()
            .filter(|b| b.vehicle.as_str() == "a")
            .map(|b| (b.samples[0].t_us, b.due_us))
            .collect();
        assert_eq!(a, [(100, 100), (50, 100), (70, 100)]);
        assert_eq!(plan.batches[0].vehicle.as_str(), "b");
        assert_eq!(plan.start_us, 50);
    }

    #[test]
    fn plan_of_an_empty_log_is_empty() {
        let plan = plan(Vec::new(), NonZeroUsize::new(10).expect("nonzero"));
        assert!(plan.batches.is_empty());
        assert_eq!((plan.vehicles, plan.samples), (0, 0));
    }

    #[test]
    fn wait_before_paces_relative_to_the_log_start() {
        let start = -2_000_000;
        assert_eq!(wait_before(start, start, Duration::ZERO), Duration::ZERO);
        assert_eq!(
            wait_before(-1_000_000, start, Duration::ZERO),
            Duration::from_secs(1)
        );
        assert_eq!(
            wait_before(-1_000_000, start, Duration::from_millis(400)),
            Duration::from_millis(600)
        );
        assert_eq!(
            wait_before(-1_000_000, start, Duration::from_secs(3)),
            Duration::ZERO
        );
        // A due time before the start (cannot happen in a plan) never waits.
        assert_eq!(wait_before(start - 5, start, Duration::ZERO), Duration::ZERO);
    }
}
