//! The grouping behind [`super::FleetPublisher`]: samples buffered per shard,
//! per vehicle in first-seen order, and cut into fleet batches of at most
//! `max_samples` samples without reordering any vehicle's samples. Pure
//! data, no Zenoh: the publisher owns the timing and the puts.

use std::collections::HashMap;

use sideslip_proto::shards::shard_of;
use sideslip_proto::{FleetSampleBatch, Sample, VehicleId, VehicleSamples};

/// One shard's pending samples.
#[derive(Debug, Default)]
struct ShardBuffer {
    /// Vehicles in the order their first pending sample arrived.
    vehicles: Vec<(VehicleId, Vec<Sample>)>,
    /// Position of each vehicle in `vehicles`.
    index: HashMap<VehicleId, usize>,
    /// Samples over all vehicles.
    samples: usize,
}

impl ShardBuffer {
    fn push(&mut self, vehicle: &VehicleId, samples: &[Sample]) {
        let slot = match self.index.get(vehicle) {
            Some(&i) => i,
            None => {
                self.index.insert(vehicle.clone(), self.vehicles.len());
                self.vehicles.push((vehicle.clone(), Vec::new()));
                self.vehicles.len() - 1
            }
        };
        self.vehicles[slot].1.extend_from_slice(samples);
        self.samples += samples.len();
    }

    /// Removes at most `limit` samples, vehicles in order; a vehicle cut at
    /// the limit keeps its newer samples, first in line for the next batch.
    fn take(&mut self, limit: usize) -> FleetSampleBatch {
        let mut out = Vec::new();
        let mut room = limit;
        let mut whole = 0;
        for (vehicle, samples) in &mut self.vehicles {
            if room == 0 {
                break;
            }
            if samples.len() <= room {
                room -= samples.len();
                out.push(VehicleSamples {
                    vehicle_id: vehicle.as_str().to_owned(),
                    samples: std::mem::take(samples),
                });
                whole += 1;
            } else {
                let rest = samples.split_off(room);
                out.push(VehicleSamples {
                    vehicle_id: vehicle.as_str().to_owned(),
                    samples: std::mem::replace(samples, rest),
                });
                room = 0;
            }
        }
        self.vehicles.drain(..whole);
        self.index = self
            .vehicles
            .iter()
            .enumerate()
            .map(|(i, (v, _))| (v.clone(), i))
            .collect();
        self.samples -= limit - room;
        FleetSampleBatch::new(out)
    }
}

/// Pending samples of every shard of a deployment of `shard_count` shards.
#[derive(Debug)]
pub(crate) struct ShardBuffers {
    shard_count: u32,
    max_samples: usize,
    shards: HashMap<u32, ShardBuffer>,
}

impl ShardBuffers {
    /// Empty buffers; `shard_count` ≥ 1 and `max_samples` ≥ 1 (checked by the caller).
    pub(crate) fn new(shard_count: u32, max_samples: usize) -> Self {
        Self {
            shard_count,
            max_samples,
            shards: HashMap::new(),
        }
    }

    /// Buffers `samples` of `vehicle` in its shard; returns the shard and
    /// whether its buffer now holds at least `max_samples`.
    pub(crate) fn push(&mut self, vehicle: &VehicleId, samples: &[Sample]) -> (u32, bool) {
        let shard = shard_of(vehicle.as_str(), self.shard_count);
        let buffer = self.shards.entry(shard).or_default();
        buffer.push(vehicle, samples);
        (shard, buffer.samples >= self.max_samples)
    }

    /// The next batch of `shard`: at most `max_samples`, and only a full one
    /// if `only_full`. `None` if there is nothing (or not enough) to send.
    pub(crate) fn take(&mut self, shard: u32, only_full: bool) -> Option<FleetSampleBatch> {
        let buffer = self.shards.get_mut(&shard)?;
        if buffer.samples == 0 || (only_full && buffer.samples < self.max_samples) {
            return None;
        }
        Some(buffer.take(self.max_samples))
    }

    /// The shards with pending samples, ascending.
    pub(crate) fn pending_shards(&self) -> Vec<u32> {
        let mut shards: Vec<u32> = self
            .shards
            .iter()
            .filter(|(_, b)| b.samples > 0)
            .map(|(&s, _)| s)
            .collect();
        shards.sort_unstable();
        shards
    }

    /// Samples pending over all shards.
    pub(crate) fn pending(&self) -> usize {
        self.shards.values().map(|b| b.samples).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> VehicleId {
        VehicleId::new(s).expect("valid id")
    }

    fn samples(t0: i64, n: usize) -> Vec<Sample> {
        (0..n as i64)
            .map(|k| Sample {
                t_us: t0 + k,
                steer: 0.0,
                ax: 0.0,
                yaw_rate: None,
                ay: None,
                speed: Some(20.0),
            })
            .collect()
    }

    fn times(batch: &FleetSampleBatch) -> Vec<(String, Vec<i64>)> {
        batch
            .vehicles
            .iter()
            .map(|v| (v.vehicle_id.clone(), v.samples.iter().map(|s| s.t_us).collect()))
            .collect()
    }

    #[test]
    fn one_shard_batches_keep_vehicle_order_and_cut_at_the_limit() {
        let mut buffers = ShardBuffers::new(1, 4);
        assert_eq!(buffers.push(&id("a"), &samples(0, 3)), (0, false));
        assert_eq!(buffers.push(&id("b"), &samples(100, 2)), (0, true));
        assert_eq!(buffers.push(&id("a"), &samples(3, 1)), (0, true));
        assert_eq!(buffers.pending(), 6);
        let first = buffers.take(0, true).expect("a full batch");
        assert_eq!(
            times(&first),
            [("a".to_owned(), vec![0, 1, 2, 3])],
            "a vehicle's samples merge into one entry"
        );
        assert!(buffers.take(0, true).is_none(), "2 left: not full");
        let rest = buffers.take(0, false).expect("the rest");
        assert_eq!(times(&rest), [("b".to_owned(), vec![100, 101])]);
        assert_eq!(buffers.pending(), 0);
        assert!(buffers.take(0, false).is_none());
    }

    #[test]
    fn a_vehicle_cut_at_the_limit_goes_first_in_the_next_batch() {
        let mut buffers = ShardBuffers::new(1, 3);
        buffers.push(&id("a"), &samples(0, 2));
        buffers.push(&id("b"), &samples(10, 4));
        buffers.push(&id("c"), &samples(20, 1));
        let first = buffers.take(0, true).expect("full");
        assert_eq!(times(&first), [("a".into(), vec![0, 1]), ("b".into(), vec![10])]);
        buffers.push(&id("a"), &samples(2, 1));
        let second = buffers.take(0, true).expect("full");
        assert_eq!(times(&second), [("b".into(), vec![11, 12, 13])]);
        let third = buffers.take(0, false).expect("rest");
        assert_eq!(times(&third), [("c".into(), vec![20]), ("a".into(), vec![2])]);
    }

    #[test]
    fn vehicles_go_to_their_own_shard() {
        let mut buffers = ShardBuffers::new(16, 1000);
        for k in 0..200 {
            buffers.push(&id(&format!("car-{k}")), &samples(0, 1));
        }
        let shards = buffers.pending_shards();
        assert!(shards.len() > 1 && shards.iter().all(|&s| s < 16), "{shards:?}");
        let mut seen = 0;
        for shard in shards {
            let batch = buffers.take(shard, false).expect("pending");
            for entry in &batch.vehicles {
                assert_eq!(
                    shard_of(&entry.vehicle_id, 16),
                    shard,
                    "{} in shard {shard}",
                    entry.vehicle_id
                );
                seen += entry.samples.len();
            }
        }
        assert_eq!(seen, 200);
        assert_eq!(buffers.pending(), 0);
    }
}
