//! [`FleetSubscriber`]: the `FleetEstimateBatch`es of some or all shards,
//! handed out by vehicle id, each vehicle's estimates in order.

use std::collections::{HashSet, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use sideslip_proto::keys::{KeyTarget, ShardChannel};
use sideslip_proto::shards::{shard_of, ShardSet, DEFAULT_SHARD_COUNT};
use sideslip_proto::{Estimate, FleetEstimateBatch, Keys, VehicleId};
use zenoh::handlers::{Callback, FifoChannel, FifoChannelHandler, IntoHandler};
use zenoh::sample::{Sample as ZenohSample, SampleKind};

use super::check_shard_count;
use crate::client::Client;
use crate::error::{Error, Result};
use crate::subscription::RECEIVE_LIMITS;

/// What a [`FleetSubscriber`] follows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FleetSubscriberOptions {
    /// The deployment's number of shards (`None`: 256).
    pub shard_count: Option<u32>,
    /// The shards to subscribe to. `None`: the shards of
    /// [`FleetSubscriberOptions::vehicles`] if given, else all of them (one
    /// wildcard subscriber on `{prefix}/v1/shards/*/estimates`).
    pub shards: Option<ShardSet>,
    /// Hand out only these vehicles' estimates (`None`: every vehicle's).
    pub vehicles: Option<Vec<VehicleId>>,
}

/// Receives the `FleetEstimateBatch`es on `{prefix}/v1/shards/{s}/estimates`
/// and hands them out as `(vehicle, estimates)`, each vehicle's in order.
///
/// One advanced subscriber (with recovery) per shard followed, or one
/// wildcard subscriber for all. Messages are queued by Zenoh (up to
/// [`FleetSubscriber::CAPACITY`] fleet batches) until [`FleetSubscriber::recv`]
/// takes them; a consumer that falls behind slows the delivery rather than
/// losing estimates. Read from one task at a time to keep each vehicle's
/// order. Dropping it undeclares the subscribers.
///
/// ```no_run
/// use sideslip_client::{Client, ClientConfig, FleetSubscriber, FleetSubscriberOptions};
///
/// # #[tokio::main(flavor = "multi_thread")]
/// # async fn main() -> Result<(), sideslip_client::Error> {
/// let client = Client::connect(ClientConfig::default()).await?;
/// let estimates = FleetSubscriber::new(&client, FleetSubscriberOptions::default()).await?;
/// while let Some(received) = estimates.recv().await {
///     let (vehicle, batch) = received?;
///     for e in &batch {
///         println!("{vehicle} t={} µs: sideslip {:.4} rad", e.t_us, e.beta);
///     }
/// }
/// # Ok(())
/// # }
/// ```
pub struct FleetSubscriber {
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    handler: FifoChannelHandler<ZenohSample>,
    keys: Keys,
    key_exprs: Vec<String>,
    vehicles: Option<HashSet<VehicleId>>,
    pending: Mutex<VecDeque<(VehicleId, Vec<Estimate>)>>,
    missed: Arc<AtomicU64>,
    invalid_entries: AtomicU64,
}

impl FleetSubscriber {
    /// Fleet estimate batches queued before [`FleetSubscriber::recv`] takes them.
    pub const CAPACITY: usize = 4096;

    /// Subscribes as `options` say on `client`'s session and prefix.
    pub async fn new(client: &Client, options: FleetSubscriberOptions) -> Result<FleetSubscriber> {
        let count = options.shard_count.unwrap_or(DEFAULT_SHARD_COUNT);
        check_shard_count(count)?;
        let keys = client.keys().clone();
        let shards: Option<Vec<u32>> = match (&options.shards, &options.vehicles) {
            (Some(set), _) => {
                if set.count() != count {
                    return Err(Error::InvalidInput(format!(
                        "the shard set {set} is out of {} shards but the shard count is {count}",
                        set.count()
                    )));
                }
                Some(set.iter().collect())
            }
            (None, Some(vehicles)) => {
                let mut shards: Vec<u32> = vehicles.iter().map(|v| shard_of(v.as_str(), count)).collect();
                shards.sort_unstable();
                shards.dedup();
                Some(shards)
            }
            (None, None) => None,
        };
        let key_exprs = match shards {
            Some(shards) if shards.len() < count as usize => shards
                .into_iter()
                .map(|s| keys.shard(s, ShardChannel::Estimates))
                .collect(),
            _ => vec![keys.all_shards(ShardChannel::Estimates)],
        };
        let (callback, handler): (Callback<ZenohSample>, _) = FifoChannel::new(Self::CAPACITY).into_handler();
        let missed = Arc::new(AtomicU64::new(0));
        // Plain subscribers: the service's fleet estimate batches carry no
        // sequence numbers, and a zenoh-ext advanced subscriber orders
        // unsequenced samples by their router timestamps and drops those
        // older than the last delivered one from the same router — which
        // batches put by different service workers often are.
        let mut subscribers = Vec::with_capacity(key_exprs.len());
        for key in &key_exprs {
            let subscriber = client
                .session()
                .declare_subscriber(key.clone())
                .with((callback.clone(), ()))
                .await
                .map_err(|e| Error::zenoh(format!("subscribing to {key}"), e))?;
            subscribers.push(subscriber);
        }
        Ok(FleetSubscriber {
            _subscribers: subscribers,
            handler,
            keys,
            key_exprs,
            vehicles: options.vehicles.map(|v| v.into_iter().collect()),
            pending: Mutex::new(VecDeque::new()),
            missed,
            invalid_entries: AtomicU64::new(0),
        })
    }

    /// The next vehicle's estimates (in sample order; a vehicle may come
    /// several times per fleet batch and across batches); `None` once the
    /// session is closed.
    ///
    /// A fleet batch that cannot be decoded, or that arrives on a key that
    /// is not a shard's `estimates` key, is returned as an `Err`; the
    /// subscriber stays usable (skip it and call `recv` again).
    pub async fn recv(&self) -> Option<Result<(VehicleId, Vec<Estimate>)>> {
        loop {
            if let Some(entry) = self.lock_pending().pop_front() {
                return Some(Ok(entry));
            }
            let sample = self.handler.recv_async().await.ok()?;
            if sample.kind() != SampleKind::Put {
                continue;
            }
            match self.decode(&sample) {
                Ok(entries) => self.lock_pending().extend(entries),
                Err(e) => return Some(Err(e)),
            }
        }
    }

    /// The key expressions subscribed to.
    pub fn key_exprs(&self) -> &[String] {
        &self.key_exprs
    }

    /// Fleet batches of the service lost on the way and not recoverable, since subscribing.
    pub fn missed(&self) -> u64 {
        self.missed.load(Ordering::Relaxed)
    }

    /// Entries skipped because their vehicle id is not a valid id.
    pub fn invalid_entries(&self) -> u64 {
        self.invalid_entries.load(Ordering::Relaxed)
    }

    fn lock_pending(&self) -> MutexGuard<'_, VecDeque<(VehicleId, Vec<Estimate>)>> {
        // Push and pop complete under the lock: no broken state to see.
        self.pending.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The wanted entries of one fleet batch.
    fn decode(&self, sample: &ZenohSample) -> Result<Vec<(VehicleId, Vec<Estimate>)>> {
        let key = sample.key_expr().as_str();
        match self.keys.parse(key) {
            Ok(KeyTarget::Shard {
                channel: ShardChannel::Estimates,
                ..
            }) => {}
            other => {
                return Err(Error::UnexpectedKey {
                    key: key.to_owned(),
                    detail: match other {
                        Err(e) => e.to_string(),
                        Ok(_) => "expected a shard's `estimates` key".to_owned(),
                    },
                })
            }
        }
        let batch = RECEIVE_LIMITS
            .decode::<FleetEstimateBatch>(&sample.payload().to_bytes(), &sample.encoding().to_string())
            .map_err(|source| Error::Decode {
                key: key.to_owned(),
                source,
            })?;
        let mut out = Vec::with_capacity(batch.vehicles.len());
        for entry in batch.vehicles {
            let vehicle = match VehicleId::new(entry.vehicle_id) {
                Ok(v) => v,
                Err(e) => {
                    self.invalid_entries.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!("skipping an entry of a fleet batch on {key}: {e}");
                    continue;
                }
            };
            if self
                .vehicles
                .as_ref()
                .is_none_or(|wanted| wanted.contains(&vehicle))
            {
                out.push((vehicle, entry.estimates));
            }
        }
        Ok(out)
    }
}
