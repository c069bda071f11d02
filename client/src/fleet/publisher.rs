//! [`FleetPublisher`]: a gateway's samples of many vehicles, grouped by shard
//! and put as one `FleetSampleBatch` per shard per tick on
//! `{prefix}/v1/shards/{s}/samples/{gateway}` (with
//! [`FleetOptions::gateway`]) or `{prefix}/v1/shards/{s}/samples`
//! (`docs/PROTOCOL.md`, shard keys).

use std::collections::hash_map::Entry;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use sideslip_proto::{Codec, FleetSampleBatch, Keys, Sample, VehicleId};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::MissedTickBehavior;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Session;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use super::buffer::ShardBuffers;
use super::{check_shard_count, FleetOptions};
use crate::client::{Client, HEARTBEAT};
use crate::error::{Error, Result};

/// Publishes samples of many vehicles as one `FleetSampleBatch` per shard
/// per tick.
///
/// [`FleetPublisher::add`] buffers a vehicle's samples in its shard's buffer
/// (shard `fnv1a64(id) mod shard_count`). A shard's buffer goes out as one
/// put on `{prefix}/v1/shards/{s}/samples/{gateway}` (the plain
/// `{prefix}/v1/shards/{s}/samples` without [`FleetOptions::gateway`]) as soon as it holds
/// [`FleetOptions::max_samples`] samples, and every shard's buffer goes out
/// every [`FleetOptions::period`] (a background task), on
/// [`FleetPublisher::flush`] and on [`FleetPublisher::close`]. A batch never
/// holds more than `max_samples` samples, and each vehicle's samples go out
/// in the order they were added.
///
/// Each shard used gets one publisher, declared on its first batch: the
/// Zenoh entities grow with the shards, not with the fleet. With
/// [`FleetOptions::publisher_cache`] > 0 (the default) they are zenoh-ext
/// advanced publishers like [`Client::publish`]'s, so that the service
/// recovers batches lost in a link cut (`docs/PROTOCOL.md` §1.1). Congestion
/// control is `Block`: when the service falls behind, the puts wait instead
/// of dropping samples.
///
/// Close it with [`FleetPublisher::close`] to send what is still buffered;
/// dropping it stops the tick and drops the buffered samples.
///
/// ```no_run
/// use std::time::Duration;
/// use sideslip_client::{Client, ClientConfig, FleetOptions, FleetPublisher, Sample, VehicleId};
///
/// # #[tokio::main(flavor = "multi_thread")]
/// # async fn main() -> Result<(), sideslip_client::Error> {
/// let client = Client::connect(ClientConfig::default()).await?;
/// let options = FleetOptions { period: Duration::from_millis(10), max_samples: 1000, ..FleetOptions::default() };
/// let fleet = FleetPublisher::new(&client, options).await?;
/// for k in 0..10_000 {
///     let car: VehicleId = format!("car-{k}").parse().expect("a valid id");
///     let sample = Sample { t_us: 0, steer: 0.0, ax: 0.0, yaw_rate: Some(0.0), ay: Some(0.0), speed: Some(20.0) };
///     fleet.add(&car, &[sample]).await?;
/// }
/// let stats = fleet.close().await?; // puts what is still buffered
/// println!("{} samples in {} fleet batches", stats.samples_put, stats.batches_put);
/// client.close().await
/// # }
/// ```
pub struct FleetPublisher {
    shared: Arc<Shared>,
    stop: watch::Sender<bool>,
    ticker: Option<JoinHandle<()>>,
}

/// What the publisher and its tick share.
struct Shared {
    session: Session,
    keys: Keys,
    codec: Codec,
    options: FleetOptions,
    buffers: Mutex<ShardBuffers>,
    /// The declared publishers by shard. Held from taking a batch out of a
    /// buffer until its put is done, so that batches go out in order.
    publishers: tokio::sync::Mutex<HashMap<u32, AdvancedPublisher<'static>>>,
    batches_put: AtomicU64,
    samples_put: AtomicU64,
    shards_used: AtomicUsize,
    /// The tick's last failure, returned by the next call.
    failure: Mutex<Option<Error>>,
}

/// Counters of a [`FleetPublisher`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FleetStats {
    /// Fleet batches put.
    pub batches_put: u64,
    /// Samples in them.
    pub samples_put: u64,
    /// Samples buffered and not yet put.
    pub pending: usize,
    /// Shards with a declared publisher.
    pub shards_used: usize,
}

impl FleetPublisher {
    /// A fleet publisher on `client`'s session, prefix and codec, with its
    /// tick running. Fails with [`Error::InvalidInput`] for options out of
    /// range (the message says which and what is allowed).
    pub async fn new(client: &Client, options: FleetOptions) -> Result<FleetPublisher> {
        options.check()?;
        let shared = Arc::new(Shared {
            session: client.session().clone(),
            keys: client.keys().clone(),
            codec: client.client_config().codec,
            buffers: Mutex::new(ShardBuffers::new(options.shard_count, options.max_samples)),
            options,
            publishers: tokio::sync::Mutex::new(HashMap::new()),
            batches_put: AtomicU64::new(0),
            samples_put: AtomicU64::new(0),
            shards_used: AtomicUsize::new(0),
            failure: Mutex::new(None),
        });
        let (stop, stopped) = watch::channel(false);
        let ticker = tokio::spawn(tick(Arc::clone(&shared), stopped));
        Ok(FleetPublisher {
            shared,
            stop,
            ticker: Some(ticker),
        })
    }

    /// Buffers `samples` of `vehicle` (oldest first) in its shard, and puts
    /// the shard's batch at once if that makes it full. Adding nothing does
    /// nothing.
    ///
    /// Returns the tick's failure if the last background put failed.
    pub async fn add(&self, vehicle: &VehicleId, samples: &[Sample]) -> Result<()> {
        self.shared.take_failure()?;
        if samples.is_empty() {
            return Ok(());
        }
        let (shard, full) = self.shared.lock_buffers().push(vehicle, samples);
        if full {
            self.shared.send(shard, true).await?;
        }
        Ok(())
    }

    /// Puts every shard's buffered samples now; returns the number of puts.
    pub async fn flush(&self) -> Result<usize> {
        self.shared.take_failure()?;
        self.shared.flush_all().await
    }

    /// The counters so far.
    pub fn stats(&self) -> FleetStats {
        FleetStats {
            batches_put: self.shared.batches_put.load(Ordering::Relaxed),
            samples_put: self.shared.samples_put.load(Ordering::Relaxed),
            pending: self.shared.lock_buffers().pending(),
            shards_used: self.shared.shards_used.load(Ordering::Relaxed),
        }
    }

    /// The options it was made with.
    pub fn options(&self) -> &FleetOptions {
        &self.shared.options
    }

    /// Stops the tick, puts what is buffered, undeclares the shard
    /// publishers and returns the final counters. Keep the [`Client`] open
    /// until the service has the samples: closing it drops the publishers'
    /// caches.
    pub async fn close(mut self) -> Result<FleetStats> {
        let _ = self.stop.send(true);
        if let Some(ticker) = self.ticker.take() {
            let _ = ticker.await;
        }
        let flushed = self.shared.flush_all().await;
        self.shared.publishers.lock().await.clear();
        self.shared.take_failure()?;
        flushed.map(|_| self.stats())
    }
}

impl Drop for FleetPublisher {
    fn drop(&mut self) {
        if let Some(ticker) = self.ticker.take() {
            ticker.abort();
        }
    }
}

/// The background tick: flushes every shard each period until stopped.
async fn tick(shared: Arc<Shared>, mut stopped: watch::Receiver<bool>) {
    let mut interval = tokio::time::interval(shared.options.period);
    interval.set_missed_tick_behavior(MissedTickBehavior::Delay);
    interval.tick().await; // the first tick is immediate
    loop {
        tokio::select! {
            _ = interval.tick() => {
                if let Err(e) = shared.flush_all().await {
                    tracing::warn!("the fleet publisher's tick failed: {e}");
                    *shared.failure.lock().unwrap_or_else(PoisonError::into_inner) = Some(e);
                }
            }
            _ = stopped.changed() => return,
        }
    }
}

impl Shared {
    fn lock_buffers(&self) -> MutexGuard<'_, ShardBuffers> {
        // Every update of the buffers completes under the lock: no broken state to see.
        self.buffers.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn take_failure(&self) -> Result<()> {
        match self.failure.lock().unwrap_or_else(PoisonError::into_inner).take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    async fn flush_all(&self) -> Result<usize> {
        let shards = self.lock_buffers().pending_shards();
        let mut puts = 0;
        for shard in shards {
            puts += self.send(shard, false).await?;
        }
        Ok(puts)
    }

    /// Puts `shard`'s buffer as batches of at most `max_samples` (only full
    /// ones if `only_full`); returns the number of puts.
    async fn send(&self, shard: u32, only_full: bool) -> Result<usize> {
        let mut publishers = self.publishers.lock().await;
        let mut puts = 0;
        loop {
            let Some(batch) = self.lock_buffers().take(shard, only_full) else {
                return Ok(puts);
            };
            let payload = self.codec.encode(&batch)?;
            let publisher = match publishers.entry(shard) {
                Entry::Occupied(declared) => declared.into_mut(),
                Entry::Vacant(slot) => {
                    let declared = slot.insert(self.declare(shard).await?);
                    self.shards_used.fetch_add(1, Ordering::Relaxed);
                    declared
                }
            };
            publisher
                .put(payload)
                .await
                .map_err(|e| Error::zenoh(format!("publishing the fleet batch of shard {shard}"), e))?;
            self.batches_put.fetch_add(1, Ordering::Relaxed);
            self.samples_put
                .fetch_add(batch.sample_count() as u64, Ordering::Relaxed);
            puts += 1;
        }
    }

    async fn declare(&self, shard: u32) -> Result<AdvancedPublisher<'static>> {
        let key = self.keys.shard_samples(shard, self.options.gateway.as_ref());
        let builder = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .encoding(Encoding::from(self.codec.encoding_for::<FleetSampleBatch>()));
        match self.options.publisher_cache {
            0 => builder.advanced().await,
            cache => {
                builder
                    .cache(CacheConfig::default().max_samples(cache))
                    .sample_miss_detection(MissDetectionConfig::default().sporadic_heartbeat(HEARTBEAT))
                    .await
            }
        }
        .map_err(|e| Error::zenoh(format!("declaring the fleet publisher on {key}"), e))
    }
}

impl FleetOptions {
    /// Checks the ranges: shard count ≥ 1, a positive period, 1 ≤
    /// `max_samples` ≤ 10 000 (the service's default batch limit).
    pub fn check(&self) -> Result<()> {
        check_shard_count(self.shard_count)?;
        if self.period.is_zero() {
            return Err(Error::InvalidInput(
                "the fleet publisher's period must be positive, e.g. 10 ms".into(),
            ));
        }
        if !(1..=super::MAX_BATCH).contains(&self.max_samples) {
            return Err(Error::InvalidInput(format!(
                "max_samples = {} is out of range: give 1 to {} (the service's batch limit)",
                self.max_samples,
                super::MAX_BATCH
            )));
        }
        Ok(())
    }
}

impl Default for FleetOptions {
    fn default() -> Self {
        Self {
            shard_count: sideslip_proto::shards::DEFAULT_SHARD_COUNT,
            period: Duration::from_millis(super::DEFAULT_PERIOD_MS),
            max_samples: super::DEFAULT_MAX_SAMPLES,
            publisher_cache: super::DEFAULT_FLEET_CACHE,
            gateway: None,
        }
    }
}
