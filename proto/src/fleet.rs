//! The multi-vehicle messages of the shard keys (`docs/PROTOCOL.md` §15):
//! a gateway puts the samples of many vehicles of one shard in one
//! [`FleetSampleBatch`] on `{prefix}/v1/shards/{s}/samples`, the service
//! answers with [`FleetEstimateBatch`]es on `…/shards/{s}/estimates`, and an
//! instance tells which shards it serves in a [`ShardMap`].
//!
//! Vehicle ids are plain strings on the wire (as in [`crate::Event`]), so a
//! batch with one bad id still decodes: the service rejects that entry and
//! estimates the others.

use serde::{Deserialize, Serialize};

use crate::messages::{Estimate, Message, Sample, PROTOCOL_VERSION};
use crate::shards::{ShardRange, ShardSet};

/// The samples of one vehicle in a [`FleetSampleBatch`], oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleSamples {
    /// The vehicle (the rules of a [`crate::VehicleId`]; checked by the
    /// service per entry).
    pub vehicle_id: String,
    /// Its samples, oldest first.
    pub samples: Vec<Sample>,
}

/// Samples of several vehicles of one shard: the payload of
/// `{prefix}/v1/shards/{s}/samples`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetSampleBatch {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// One entry per vehicle (a vehicle may appear more than once; its
    /// entries are taken in order).
    pub vehicles: Vec<VehicleSamples>,
}

impl FleetSampleBatch {
    /// A version-1 batch of these vehicles' samples.
    pub fn new(vehicles: Vec<VehicleSamples>) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            vehicles,
        }
    }

    /// The number of samples over all vehicles.
    pub fn sample_count(&self) -> usize {
        self.vehicles.iter().map(|v| v.samples.len()).sum()
    }
}

impl Message for FleetSampleBatch {
    const TYPE_NAME: &'static str = "FleetSampleBatch";
    fn version(&self) -> u16 {
        self.version
    }
    /// The samples over all vehicles: the batch limit applies to the total.
    fn batch_len(&self) -> Option<usize> {
        Some(self.sample_count())
    }
}

/// The estimates of one vehicle in a [`FleetEstimateBatch`], oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleEstimates {
    /// The vehicle.
    pub vehicle_id: String,
    /// Its estimates, oldest first (rejected samples have none).
    pub estimates: Vec<Estimate>,
}

/// Estimates of several vehicles of one shard: the payload of
/// `{prefix}/v1/shards/{s}/estimates`. The estimates of one
/// [`FleetSampleBatch`] may come in several of these; each vehicle's are in
/// order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetEstimateBatch {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// One entry per vehicle.
    pub vehicles: Vec<VehicleEstimates>,
}

impl FleetEstimateBatch {
    /// A version-1 batch of these vehicles' estimates.
    pub fn new(vehicles: Vec<VehicleEstimates>) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            vehicles,
        }
    }

    /// The number of estimates over all vehicles.
    pub fn estimate_count(&self) -> usize {
        self.vehicles.iter().map(|v| v.estimates.len()).sum()
    }
}

impl Message for FleetEstimateBatch {
    const TYPE_NAME: &'static str = "FleetEstimateBatch";
    fn version(&self) -> u16 {
        self.version
    }
    fn batch_len(&self) -> Option<usize> {
        Some(self.estimate_count())
    }
}

/// Which shards an instance serves: the reply to a query on
/// `{prefix}/v1/service/{instance}/shards`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardMap {
    /// Protocol version, [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The instance name.
    pub instance: String,
    /// The deployment's shard count S.
    pub count: u32,
    /// The shards this instance serves: sorted, merged, inclusive ranges.
    pub served: Vec<ShardRange>,
}

impl ShardMap {
    /// The map of `instance` serving `set`.
    pub fn new(instance: impl Into<String>, set: &ShardSet) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            instance: instance.into(),
            count: set.count(),
            served: set.ranges().to_vec(),
        }
    }
}

impl Message for ShardMap {
    const TYPE_NAME: &'static str = "ShardMap";
    fn version(&self) -> u16 {
        self.version
    }
}
