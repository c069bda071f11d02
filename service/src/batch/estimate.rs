//! The estimation step of a batch run: the sorted rows of a bucket through
//! one [`Tracker`] per vehicle. [`estimate_vehicles`] is the one place that
//! runs filters, so that another engine (many vehicles per step, in lanes)
//! can take its place.

use std::io;
use std::sync::Arc;

use sideslip_estimator::{Estimate, SampleError, Tracker, TrackerConfig};

use super::spill::{Origin, RowStream};

/// Where [`estimate_vehicles`] puts what it produces.
pub trait EstimateSink {
    /// One estimate of `vehicle`, in the vehicle's time order.
    fn estimate(&mut self, vehicle: &Arc<str>, estimate: &Estimate) -> io::Result<()>;
    /// A row the tracker rejected; nothing else changes.
    fn rejected(&mut self, origin: Origin, error: SampleError);
    /// Every row of one vehicle has been processed (`rows` of them).
    fn vehicle_done(&mut self, rows: u64);
}

/// Runs a fresh tracker with `config` over each vehicle's rows. `rows` must
/// be grouped by vehicle (one contiguous run of rows per vehicle) and in
/// time order within a vehicle, as [`super::spill::sort_bucket`] gives
/// them; a sample the tracker rejects (a duplicate time, an implausible
/// input) goes to [`EstimateSink::rejected`] and the vehicle goes on.
/// Returns the number of vehicles.
pub fn estimate_vehicles(
    config: &TrackerConfig,
    rows: &mut RowStream<'_>,
    sink: &mut dyn EstimateSink,
) -> io::Result<u64> {
    let fresh = Tracker::new(*config).map_err(|e| io::Error::other(e.to_string()))?;
    let mut current: Option<(Arc<str>, Tracker, u64)> = None;
    let mut vehicles = 0;
    for row in rows {
        let row = row?;
        let same = current
            .as_ref()
            .is_some_and(|(v, _, _)| Arc::ptr_eq(v, &row.vehicle) || **v == *row.vehicle);
        if !same {
            if let Some((_, _, n)) = current.take() {
                sink.vehicle_done(n);
            }
            vehicles += 1;
        }
        let (vehicle, tracker, n) = current.get_or_insert_with(|| (row.vehicle.clone(), fresh.clone(), 0));
        *n += 1;
        match tracker.step(&row.sample) {
            Ok(estimate) => sink.estimate(vehicle, &estimate)?,
            Err(error) => sink.rejected(row.origin, error),
        }
    }
    if let Some((_, _, n)) = current {
        sink.vehicle_done(n);
    }
    Ok(vehicles)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::spill::SortedRow;
    use sideslip_estimator::Sample;

    #[derive(Default)]
    struct Collect {
        estimates: Vec<(String, Estimate)>,
        rejected: Vec<(Origin, SampleError)>,
        done: Vec<u64>,
    }

    impl EstimateSink for Collect {
        fn estimate(&mut self, vehicle: &Arc<str>, estimate: &Estimate) -> io::Result<()> {
            self.estimates.push((vehicle.to_string(), *estimate));
            Ok(())
        }
        fn rejected(&mut self, origin: Origin, error: SampleError) {
            self.rejected.push((origin, error));
        }
        fn vehicle_done(&mut self, rows: u64) {
            self.done.push(rows);
        }
    }

    #[test]
    fn each_vehicle_gets_its_own_fresh_tracker() {
        let sample = |t_us, yaw_rate| Sample {
            t_us,
            steer: 0.3,
            ax: 0.0,
            yaw_rate: Some(yaw_rate),
            ay: Some(1.0),
            speed: Some(20.0),
        };
        let a: Arc<str> = Arc::from("a");
        let b: Arc<str> = Arc::from("b");
        let rows = [
            (&a, 1, sample(0, 0.1)),
            (&a, 2, sample(10_000, 0.1)),
            (&a, 3, sample(10_000, 0.1)),
            (&b, 4, sample(0, 0.2)),
            (&b, 5, sample(10_000, 0.2)),
        ];
        let mut iter = rows.iter().map(|(v, line, s)| {
            Ok(SortedRow {
                vehicle: (*v).clone(),
                origin: Origin { file: 0, line: *line },
                sample: *s,
            })
        });
        let mut sink = Collect::default();
        let config = TrackerConfig::default();
        assert_eq!(estimate_vehicles(&config, &mut iter, &mut sink).unwrap(), 2);
        assert_eq!(sink.done, [3, 2]);
        assert_eq!(sink.rejected.len(), 1);
        assert_eq!(sink.rejected[0].0.line, 3);
        assert!(matches!(sink.rejected[0].1, SampleError::Duplicate { .. }));
        let mut reference = Tracker::new(config).unwrap();
        let first_b = reference.step(&sample(0, 0.2)).unwrap();
        assert_eq!(sink.estimates[2], ("b".to_owned(), first_b));
    }
}
