//! [`Client`]: one Zenoh session to the sideslip service, with typed calls
//! for every part of the protocol (`docs/PROTOCOL.md`): publishing samples,
//! following estimates and events, and the state, config and status
//! queries.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use sideslip_proto::codec::encode_with;
use sideslip_proto::keys::{Channel, KeyTarget, Keys};
use sideslip_proto::{
    Codec, ErrorReply, EstimateBatch, Event, InstanceId, Message, Sample, SampleBatch, ServiceStatus,
    ShardMap, VehicleConfig, VehicleId, VehicleState,
};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::query::{QueryTarget, ReplyError};
use zenoh::sample::Sample as ZenohSample;
use zenoh::Session;
use zenoh_ext::{
    AdvancedPublisher, AdvancedPublisherBuilderExt, AdvancedSubscriberBuilderExt, CacheConfig,
    MissDetectionConfig, RecoveryConfig,
};

use crate::config::ClientConfig;
use crate::error::{Error, Result};
use crate::subscription::{vehicle_of, Subscription, RECEIVE_LIMITS};

/// A connection to the sideslip service.
///
/// Cheap to share: every method takes `&self`, so wrap the client in an
/// [`Arc`] to use it from several tasks. Needs a multi-thread Tokio runtime
/// (Zenoh blocks in places and panics on the current-thread runtime).
pub struct Client {
    session: Session,
    config: ClientConfig,
    keys: Keys,
    /// One declared publisher per vehicle, declared on its first batch.
    publishers: Mutex<HashMap<VehicleId, Arc<AdvancedPublisher<'static>>>>,
}

/// How often a vehicle's publisher tells the service its last sequence
/// number, when it changed (so that lost last batches are noticed too).
pub(crate) const HEARTBEAT: Duration = Duration::from_secs(1);

/// The decoded replies to one query.
struct Replies<T> {
    /// Successful replies: the key each arrived on, and the message.
    ok: Vec<(String, T)>,
    /// Error replies and replies that could not be decoded.
    errors: Vec<Error>,
    /// Whether Zenoh ended the query at its timeout.
    timed_out: bool,
}

impl Client {
    /// Opens a Zenoh session as `config` says (multicast scouting off,
    /// explicit endpoints).
    ///
    /// In [`crate::Mode::Client`] this fails with [`Error::Connect`] if no
    /// endpoint is reachable. In [`crate::Mode::Peer`] it succeeds at once
    /// and keeps trying to connect in the background.
    pub async fn connect(config: ClientConfig) -> Result<Client> {
        let zenoh_config = config.zenoh_config()?;
        let session = zenoh::open(zenoh_config).await.map_err(|e| Error::Connect {
            endpoints: config.endpoints.clone(),
            detail: e.to_string(),
        })?;
        tracing::debug!(endpoints = ?config.endpoints, mode = %config.mode, "zenoh session open");
        Ok(Client {
            session,
            keys: Keys::new(config.prefix.clone()),
            config,
            publishers: Mutex::new(HashMap::new()),
        })
    }

    /// The configuration the client was opened with.
    pub fn client_config(&self) -> &ClientConfig {
        &self.config
    }

    /// The key builder for the client's prefix.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// The underlying Zenoh session, for anything this API does not cover.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Publishes `samples` (oldest first) as one [`SampleBatch`] on the
    /// vehicle's `samples` key, in the client's codec.
    ///
    /// The first batch of a vehicle declares a publisher for its key, with
    /// congestion control `Block`: when the service falls behind, this call
    /// waits instead of dropping samples. The service answers with one
    /// [`EstimateBatch`] per batch on the vehicle's `estimates` key.
    ///
    /// With [`ClientConfig::publisher_cache`] > 0 (the default) it is a
    /// zenoh-ext advanced publisher: batches carry sequence numbers, the
    /// last `publisher_cache` are kept, and a sporadic heartbeat (1 s)
    /// announces the last one, so that the service recovers batches lost in
    /// a link cut or a router restart (`docs/PROTOCOL.md` §1.1). Keep the
    /// client open until the service has them: closing it drops the cache.
    ///
    /// Keep batches to a few hundred samples: the service rejects a batch
    /// of more than 10 000 samples or 1 MiB (by default) as `oversized`.
    pub async fn publish(&self, vehicle: &VehicleId, samples: &[Sample]) -> Result<()> {
        if samples.is_empty() {
            return Err(Error::InvalidInput(format!(
                "a sample batch for {vehicle} needs at least one sample"
            )));
        }
        let batch = SampleBatch::new(samples.to_vec());
        let payload = self.config.codec.encode(&batch)?;
        let publisher = self.publisher(vehicle).await?;
        publisher
            .put(payload)
            .await
            .map_err(|e| Error::zenoh(format!("publishing samples of {vehicle}"), e))
    }

    /// The declared publisher for `vehicle`'s samples.
    async fn publisher(&self, vehicle: &VehicleId) -> Result<Arc<AdvancedPublisher<'static>>> {
        if let Some(p) = self.lock_publishers().get(vehicle) {
            return Ok(Arc::clone(p));
        }
        // Declared without holding the lock; if another task raced us, the
        // first one inserted wins and ours is undeclared on drop.
        let builder = self
            .session
            .declare_publisher(self.keys.samples(vehicle))
            .congestion_control(CongestionControl::Block)
            .encoding(Encoding::from(self.config.codec.encoding_for::<SampleBatch>()));
        let declared = match self.config.publisher_cache {
            0 => builder.advanced().await,
            cache => {
                builder
                    .cache(CacheConfig::default().max_samples(cache))
                    .sample_miss_detection(MissDetectionConfig::default().sporadic_heartbeat(HEARTBEAT))
                    .await
            }
        }
        .map_err(|e| Error::zenoh(format!("declaring the sample publisher of {vehicle}"), e))?;
        let mut publishers = self.lock_publishers();
        let entry = publishers
            .entry(vehicle.clone())
            .or_insert_with(|| Arc::new(declared));
        Ok(Arc::clone(entry))
    }

    fn lock_publishers(
        &self,
    ) -> std::sync::MutexGuard<'_, HashMap<VehicleId, Arc<AdvancedPublisher<'static>>>> {
        // The map holds no invariant a panicking holder could break.
        self.publishers.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Follows the estimate batches of one vehicle, or of every vehicle
    /// with `None`.
    pub async fn subscribe_estimates(
        &self,
        vehicle: Option<&VehicleId>,
    ) -> Result<Subscription<EstimateBatch>> {
        self.subscribe(Channel::Estimates, vehicle).await
    }

    /// Follows the events (resets, rejections, config changes, …) of one
    /// vehicle, or of every vehicle with `None`.
    pub async fn subscribe_events(&self, vehicle: Option<&VehicleId>) -> Result<Subscription<Event>> {
        self.subscribe(Channel::Events, vehicle).await
    }

    async fn subscribe<T: Message>(
        &self,
        channel: Channel,
        vehicle: Option<&VehicleId>,
    ) -> Result<Subscription<T>> {
        let key = match vehicle {
            Some(id) => self.keys.vehicle(id, channel),
            None => self.keys.all_vehicles(channel),
        };
        // The service's estimates carry sequence numbers: an advanced
        // subscriber asks for one lost on the way again from its cache
        // (`docs/PROTOCOL.md` §1.1). Events are plain puts, for a plain
        // subscriber (see `subscription`).
        let builder = self
            .session
            .declare_subscriber(key.clone())
            .with(FifoChannel::new(Subscription::<T>::CAPACITY));
        if channel != Channel::Estimates {
            let subscriber = builder
                .await
                .map_err(|e| Error::zenoh(format!("subscribing to {key}"), e))?;
            return Ok(Subscription::plain(subscriber, self.keys.clone(), channel));
        }
        let subscriber = builder
            .recovery(RecoveryConfig::default())
            .await
            .map_err(|e| Error::zenoh(format!("subscribing to {key}"), e))?;
        Subscription::sequenced(subscriber, self.keys.clone(), channel)
            .await
            .map_err(|e| Error::zenoh(format!("watching {key} for lost messages"), e))
    }

    /// The latest estimate and filter health of `vehicle`.
    ///
    /// Fails with [`Error::Service`] (`unknown_vehicle`) if no instance
    /// has the vehicle, or [`Error::Timeout`] if no service answered.
    pub async fn state(&self, vehicle: &VehicleId) -> Result<VehicleState> {
        let replies = self.query::<VehicleState>(self.keys.state(vehicle), None).await?;
        self.single(replies, &format!("state of {vehicle}"))
    }

    /// The state of every vehicle of every instance (a wildcard query),
    /// sorted by vehicle id.
    ///
    /// An empty list means that no instance that answered holds a vehicle;
    /// it is also what you get when no service runs at all (use
    /// [`Client::instances`] to tell). Replies that cannot be decoded are
    /// skipped and logged, as `docs/PROTOCOL.md` §12 asks.
    pub async fn states(&self) -> Result<Vec<VehicleState>> {
        let replies = self
            .query::<VehicleState>(self.keys.all_vehicles(Channel::State), None)
            .await?;
        let mut states = self.many(replies, "states of all vehicles", true)?;
        states.sort_by(|a, b| a.vehicle_id.cmp(&b.vehicle_id));
        Ok(states)
    }

    /// The effective configuration of `vehicle` (every field set; for a
    /// vehicle not seen yet, the configuration it would get).
    pub async fn config(&self, vehicle: &VehicleId) -> Result<VehicleConfig> {
        let replies = self
            .query::<VehicleConfig>(self.keys.config(vehicle), None)
            .await?;
        self.single(replies, &format!("config of {vehicle}"))
    }

    /// Merges `change` (a partial config: `None` fields keep their value)
    /// onto `vehicle`'s configuration and returns the configuration the
    /// service applied.
    ///
    /// An invalid result changes nothing and fails with [`Error::Service`]
    /// (`invalid_config`, the message naming the field). On
    /// [`Error::Timeout`] the change may or may not have been applied; read
    /// it back with [`Client::config`].
    pub async fn set_config(&self, vehicle: &VehicleId, change: &VehicleConfig) -> Result<VehicleConfig> {
        change
            .check_structure()
            .map_err(|e| Error::InvalidInput(format!("config for {vehicle}: {e}")))?;
        let payload = encode_with(change, self.config.codec)?;
        let replies = self
            .query::<VehicleConfig>(self.keys.config(vehicle), Some(payload))
            .await?;
        self.single(replies, &format!("config change of {vehicle}"))
    }

    /// The status of every service instance, sorted by instance name.
    ///
    /// Fails with [`Error::Timeout`] if no instance answered.
    pub async fn status(&self) -> Result<Vec<ServiceStatus>> {
        let replies = self.query::<ServiceStatus>(self.keys.all_status(), None).await?;
        let mut statuses = self.many(replies, "status of the service instances", false)?;
        statuses.sort_by(|a, b| a.instance.cmp(&b.instance));
        Ok(statuses)
    }

    /// The shard map of every instance that serves the shard keys (a query
    /// on `{prefix}/v1/service/*/shards`), sorted by instance name: the
    /// deployment's shard count and which shards each instance serves. A
    /// gateway checks its shard count against it.
    ///
    /// Fails with [`Error::Timeout`] if no instance answered (none runs, or
    /// the instances predate the shard keys).
    pub async fn shard_maps(&self) -> Result<Vec<ShardMap>> {
        let key = self.keys.all_shard_maps();
        let replies = self.query::<ShardMap>(key, None).await?;
        let mut maps = self.many(replies, "shard maps of the service instances", false)?;
        maps.sort_by(|a, b| a.instance.cmp(&b.instance));
        Ok(maps)
    }

    /// The names of the running service instances (their liveliness
    /// tokens), sorted. Empty if none runs.
    pub async fn instances(&self) -> Result<Vec<InstanceId>> {
        let key = self.keys.all_liveliness();
        let replies = self
            .session
            .liveliness()
            .get(key.clone())
            .timeout(self.config.query_timeout)
            .await
            .map_err(|e| Error::zenoh(format!("querying the liveliness tokens on {key}"), e))?;
        let mut instances = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            match self.keys.parse(sample.key_expr().as_str()) {
                Ok(KeyTarget::Liveliness { instance }) => instances.push(instance),
                other => {
                    tracing::warn!(key = %sample.key_expr(), ?other, "ignoring a foreign liveliness token")
                }
            }
        }
        instances.sort();
        instances.dedup();
        Ok(instances)
    }

    /// Closes the session: undeclares the publishers and subscriptions
    /// and flushes what is still queued for sending.
    pub async fn close(self) -> Result<()> {
        self.lock_publishers().clear();
        self.session
            .close()
            .await
            .map_err(|e| Error::zenoh("closing the session", e))
    }

    /// Sends a query on `key` (with `payload`, if any: its bytes and
    /// encoding string) to every matching queryable and decodes the replies.
    async fn query<T: Message>(&self, key: String, payload: Option<(Vec<u8>, String)>) -> Result<Replies<T>> {
        // A query without payload asks for the client's codec by parameter;
        // one with a payload is answered in the payload's codec.
        let selector = match (&payload, self.config.codec) {
            (None, Codec::Json) => format!("{key}?encoding=json"),
            _ => key.clone(),
        };
        let mut get = self
            .session
            .get(selector)
            .target(QueryTarget::All)
            .timeout(self.config.query_timeout);
        if let Some((bytes, encoding)) = payload {
            get = get.payload(bytes).encoding(Encoding::from(encoding));
        }
        let receiver = get
            .await
            .map_err(|e| Error::zenoh(format!("sending a query on {key}"), e))?;
        let mut replies = Replies {
            ok: Vec::new(),
            errors: Vec::new(),
            timed_out: false,
        };
        while let Ok(reply) = receiver.recv_async().await {
            match reply.result() {
                Ok(sample) => match decode_reply::<T>(sample) {
                    Ok(message) => replies.ok.push((sample.key_expr().as_str().to_owned(), message)),
                    Err(e) => replies.errors.push(e),
                },
                Err(err) if is_zenoh_timeout(err) => replies.timed_out = true,
                Err(err) => replies.errors.push(decode_error_reply(&key, err)),
            }
        }
        Ok(replies)
    }

    /// The answer to a query about one thing: the first successful reply,
    /// else the first error, else a timeout.
    fn single<T>(&self, replies: Replies<T>, what: &str) -> Result<T> {
        if let Some((_, message)) = replies.ok.into_iter().next() {
            return Ok(message);
        }
        match replies.errors.into_iter().next() {
            Some(e) => Err(e),
            None => Err(self.timeout(what)),
        }
    }

    /// The answers to a query about many things: every successful reply
    /// (failed ones are logged). With no successful reply: the first error,
    /// else a timeout, else (if `empty_ok`) an empty list.
    fn many<T>(&self, replies: Replies<T>, what: &str, empty_ok: bool) -> Result<Vec<T>> {
        if replies.ok.is_empty() {
            if let Some(e) = replies.errors.into_iter().next() {
                return Err(e);
            }
            if replies.timed_out || !empty_ok {
                return Err(self.timeout(what));
            }
            return Ok(Vec::new());
        }
        for e in &replies.errors {
            tracing::warn!("skipping a reply to the query for the {what}: {e}");
        }
        if replies.timed_out {
            tracing::warn!("the query for the {what} timed out; the answer may be incomplete");
        }
        Ok(replies.ok.into_iter().map(|(_, message)| message).collect())
    }

    fn timeout(&self, what: &str) -> Error {
        Error::Timeout {
            what: what.to_owned(),
            endpoints: self.config.endpoints.clone(),
            prefix: self.config.prefix.to_string(),
            timeout: self.config.query_timeout,
        }
    }
}

/// Decodes a successful reply; a reply on an unexpected key is an error.
fn decode_reply<T: Message>(sample: &ZenohSample) -> Result<T> {
    let key = sample.key_expr().as_str();
    if let Some(channel) = Channel::ALL
        .into_iter()
        .find(|c| c.message_type() == T::TYPE_NAME)
    {
        // Vehicle replies must be on a vehicle key of the channel.
        let prefix_keys = sideslip_proto::keys::parse_key(key)
            .map(|p| Keys::new(p.prefix))
            .map_err(|e| Error::UnexpectedKey {
                key: key.to_owned(),
                detail: e.to_string(),
            })?;
        vehicle_of(&prefix_keys, channel, key)?;
    }
    RECEIVE_LIMITS
        .decode::<T>(&sample.payload().to_bytes(), &sample.encoding().to_string())
        .map_err(|source| Error::Decode {
            key: key.to_owned(),
            source,
        })
}

/// Whether an error reply is the one Zenoh itself delivers when a query's
/// timeout expires.
fn is_zenoh_timeout(err: &ReplyError) -> bool {
    *err.encoding() == Encoding::ZENOH_STRING && err.payload().to_bytes().as_ref() == b"Timeout"
}

/// The [`Error`] for an error reply to a query on `key`: the service's
/// [`ErrorReply`] as [`Error::Service`], or why it could not be read.
fn decode_error_reply(key: &str, err: &ReplyError) -> Error {
    let bytes = err.payload().to_bytes();
    let encoding = err.encoding().to_string();
    match RECEIVE_LIMITS.decode::<ErrorReply>(&bytes, &encoding) {
        Ok(reply) => Error::from(reply),
        Err(_) if *err.encoding() == Encoding::ZENOH_STRING || *err.encoding() == Encoding::ZENOH_BYTES => {
            // Not a sideslip ErrorReply: Zenoh or another application answered.
            Error::Zenoh {
                context: format!("querying {key}"),
                detail: String::from_utf8_lossy(&bytes).into_owned(),
            }
        }
        Err(source) => Error::Decode {
            key: key.to_owned(),
            source,
        },
    }
}
