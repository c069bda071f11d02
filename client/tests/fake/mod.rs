//! A minimal stand-in for `sideslip serve`, written with raw Zenoh, for
//! testing the client: a router session on a free loopback port (multicast
//! off) that
//!
//! - answers every `FleetSampleBatch` on `…/shards/{s}/samples` with one
//!   `FleetEstimateBatch` on `…/shards/{s}/estimates` (the same fixed
//!   estimates, per vehicle) and a `filter_created` event on
//!   `…/shards/{s}/events` for each new vehicle;
//! - answers every `SampleBatch` with an `EstimateBatch` holding one fixed
//!   estimate per sample (its `t_us`, the measured yaw rate and speed), in
//!   the batch's codec, and puts a `filter_created` event on a vehicle's
//!   first batch; a batch for the vehicle `garbage` is answered with bytes
//!   that do not decode;
//! - answers state queries for `car-1` and `car-2` (others: an
//!   `unknown_vehicle` error reply), config get/set (a `max_gap` ≤ 0 is an
//!   `invalid_config` error reply), and status of instance `fake-1`;
//! - answers the shard map query of `fake-1` (all of [`SHARD_COUNT`] shards);
//! - holds the liveliness token of `fake-1`.
//!
//! It records the codec of everything it received.

#![allow(dead_code)] // each test binary uses part of it

use std::collections::{BTreeMap, HashMap, HashSet};
use std::net::TcpListener;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use sideslip_proto::codec::{encode_with, Encoding as WireEncoding};
use sideslip_proto::keys::{Channel, KeyTarget, Keys, ShardChannel};
use sideslip_proto::{
    Codec, ErrorCode, ErrorReply, Estimate, EstimateBatch, Event, EventKind, FilterHealth, FilterKind,
    FleetEstimateBatch, FleetSampleBatch, InstanceId, Message, RejectReason, SampleBatch, ServiceStatus,
    ShardMap, ShardSet, VehicleConfig, VehicleEstimates, VehicleId, VehicleState,
};
use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::Query;
use zenoh::Session;

/// The instance name of the fake.
pub const INSTANCE: &str = "fake-1";
/// The shard count the fake's shard map reports.
pub const SHARD_COUNT: u32 = 8;
/// The vehicles the fake has a state for.
pub const KNOWN: [&str; 2] = ["car-1", "car-2"];

/// A free loopback TCP endpoint.
pub fn free_endpoint() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    let port = listener.local_addr().expect("local address").port();
    format!("tcp/127.0.0.1:{port}")
}

/// Opens a router session listening on `endpoint`, multicast off.
pub async fn open_router(endpoint: &str) -> Session {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"router\"".to_owned()),
        ("listen/endpoints", format!("[\"{endpoint}\"]")),
        ("connect/endpoints", "[]".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        config.insert_json5(key, &value).expect("valid zenoh setting");
    }
    zenoh::open(config).await.expect("open the router session")
}

/// The fixed state of a known vehicle.
pub fn state_of(id: &str) -> VehicleState {
    VehicleState {
        version: 1,
        vehicle_id: id.to_owned(),
        last: Some(estimate(1_000_000, 0.1, 20.0)),
        samples_accepted: 100,
        samples_rejected: 2,
        filter: FilterKind::ImccAickf,
        health: FilterHealth {
            outliers: 3,
            mean_nis: Some(2.5),
            ..FilterHealth::default()
        },
    }
}

/// The fixed estimate the fake gives for a sample.
pub fn estimate(t_us: i64, yaw_rate: f64, speed: f64) -> Estimate {
    Estimate {
        t_us,
        yaw_rate,
        beta: -0.01,
        speed,
        covariance: [1e-4, 0.0, 0.0, 1e-6, 0.0, 0.01],
        nis: Some(1.5),
        iterations: 2,
        flags: 32,
    }
}

/// The configuration every vehicle starts with (every field set that the
/// tests look at).
pub fn default_config() -> VehicleConfig {
    let mut config = VehicleConfig::default();
    config.vehicle.mass = Some(1500.0);
    config.filter.kind = Some(FilterKind::ImccAickf);
    config.filter.max_gap = Some(0.5);
    config.filter.window = Some(30);
    config
}

/// The fixed status of the fake.
pub fn status() -> ServiceStatus {
    ServiceStatus {
        version: 1,
        instance: INSTANCE.to_owned(),
        version_string: "fake 0.0.0".to_owned(),
        uptime_s: 12.5,
        vehicles: 2,
        vehicles_checkpointed: 0,
        workers: 1,
        samples_in: 100,
        estimates_out: 98,
        events_out: 2,
        counters: BTreeMap::from([(RejectReason::OutOfOrder, 2)]),
    }
}

/// What the fake has seen.
#[derive(Default)]
pub struct Seen {
    /// Samples received, over all batches.
    pub samples: AtomicU64,
    /// The codec of each batch and query payload or reply received.
    pub codecs: Mutex<Vec<Codec>>,
}

/// A running fake service.
pub struct FakeService {
    /// The endpoint the router listens on.
    pub endpoint: String,
    /// What it has seen.
    pub seen: Arc<Seen>,
    session: Session,
    _token: LivelinessToken,
}

impl FakeService {
    /// Starts the router and declares everything; returns once declared.
    pub async fn start() -> FakeService {
        let endpoint = free_endpoint();
        let session = open_router(&endpoint).await;
        let keys = Keys::default();
        let seen = Arc::new(Seen::default());
        let configs: Arc<Mutex<HashMap<String, VehicleConfig>>> = Arc::default();

        let samples = session
            .declare_subscriber(keys.all_vehicles(Channel::Samples))
            .await
            .expect("declare the samples subscriber");
        let (s, k, sn) = (session.clone(), keys.clone(), Arc::clone(&seen));
        tokio::spawn(async move {
            let mut created = HashSet::new();
            while let Ok(sample) = samples.recv_async().await {
                answer_batch(&s, &k, &sn, &mut created, &sample).await;
            }
        });

        let fleet = session
            .declare_subscriber(keys.all_shards(ShardChannel::Samples))
            .await
            .expect("declare the fleet samples subscriber");
        let (s, k, sn) = (session.clone(), keys.clone(), Arc::clone(&seen));
        tokio::spawn(async move {
            let mut created = HashSet::new();
            while let Ok(sample) = fleet.recv_async().await {
                answer_fleet_batch(&s, &k, &sn, &mut created, &sample).await;
            }
        });

        let state = session
            .declare_queryable(keys.all_vehicles(Channel::State))
            .complete(true)
            .await
            .expect("declare the state queryable");
        let (k, sn) = (keys.clone(), Arc::clone(&seen));
        tokio::spawn(async move {
            while let Ok(query) = state.recv_async().await {
                answer_state(&k, &sn, &query).await;
            }
        });

        let config = session
            .declare_queryable(keys.all_vehicles(Channel::Config))
            .complete(true)
            .await
            .expect("declare the config queryable");
        let (k, sn) = (keys.clone(), Arc::clone(&seen));
        tokio::spawn(async move {
            while let Ok(query) = config.recv_async().await {
                answer_config(&k, &sn, &configs, &query).await;
            }
        });

        let instance = InstanceId::new(INSTANCE).expect("valid instance name");
        let status_q = session
            .declare_queryable(keys.status(&instance))
            .complete(true)
            .await
            .expect("declare the status queryable");
        let sn = Arc::clone(&seen);
        tokio::spawn(async move {
            while let Ok(query) = status_q.recv_async().await {
                let codec = reply_codec(&sn, &query);
                reply(&query, query.key_expr().as_str(), &status(), codec).await;
            }
        });

        let shards_q = session
            .declare_queryable(keys.shard_map(&instance))
            .complete(true)
            .await
            .expect("declare the shard map queryable");
        let sn = Arc::clone(&seen);
        tokio::spawn(async move {
            let all = ShardSet::all(SHARD_COUNT).expect("a valid count");
            while let Ok(query) = shards_q.recv_async().await {
                let codec = reply_codec(&sn, &query);
                reply(
                    &query,
                    query.key_expr().as_str(),
                    &ShardMap::new(INSTANCE, &all),
                    codec,
                )
                .await;
            }
        });

        let token = session
            .liveliness()
            .declare_token(keys.liveliness(&instance))
            .await
            .expect("declare the liveliness token");
        FakeService {
            endpoint,
            seen,
            session,
            _token: token,
        }
    }

    /// The codecs seen so far.
    pub fn codecs(&self) -> Vec<Codec> {
        self.seen.codecs.lock().map(|c| c.clone()).unwrap_or_default()
    }

    /// Closes the router.
    pub async fn stop(self) {
        let _ = self.session.close().await;
    }
}

fn record(seen: &Seen, codec: Codec) {
    if let Ok(mut codecs) = seen.codecs.lock() {
        codecs.push(codec);
    }
}

/// Puts with congestion control `Block`: Zenoh's default `Drop` may lose
/// messages when the test machine is busy.
async fn put<T: Message>(session: &Session, key: String, message: &T, codec: Codec) {
    let (bytes, encoding) = encode_with(message, codec).expect("encodable");
    session
        .put(key, bytes)
        .encoding(Encoding::from(encoding))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("put");
}

async fn answer_batch(
    session: &Session,
    keys: &Keys,
    seen: &Seen,
    created: &mut HashSet<VehicleId>,
    sample: &zenoh::sample::Sample,
) {
    let Ok(KeyTarget::Vehicle { id, .. }) = keys.parse(sample.key_expr().as_str()) else {
        return;
    };
    let encoding = sample.encoding().to_string();
    let Ok(batch) = sideslip_proto::decode::<SampleBatch>(&sample.payload().to_bytes(), &encoding) else {
        return;
    };
    let codec = WireEncoding::parse(&encoding)
        .map(|e| e.codec)
        .unwrap_or_default();
    record(seen, codec);
    seen.samples
        .fetch_add(batch.samples.len() as u64, Ordering::SeqCst);
    if id.as_str() == "garbage" {
        session
            .put(keys.estimates(&id), vec![0xff, 0xff, 0xff])
            .encoding(Encoding::from(codec.encoding_for::<EstimateBatch>()))
            .await
            .expect("put garbage");
        return;
    }
    if created.insert(id.clone()) {
        let event = Event {
            version: 1,
            vehicle_id: id.to_string(),
            t_us: batch.samples.first().map(|s| s.t_us),
            kind: EventKind::FilterCreated,
            message: format!("filter created for {id}"),
        };
        put(session, keys.events(&id), &event, codec).await;
    }
    let estimates = batch
        .samples
        .iter()
        .map(|s| estimate(s.t_us, s.yaw_rate.unwrap_or(0.0), s.speed.unwrap_or(0.0)))
        .collect();
    put(
        session,
        keys.estimates(&id),
        &EstimateBatch::new(estimates),
        codec,
    )
    .await;
}

async fn answer_fleet_batch(
    session: &Session,
    keys: &Keys,
    seen: &Seen,
    created: &mut HashSet<String>,
    sample: &zenoh::sample::Sample,
) {
    let Ok(KeyTarget::Shard { shard, .. }) = keys.parse(sample.key_expr().as_str()) else {
        return;
    };
    let encoding = sample.encoding().to_string();
    let Ok(batch) = sideslip_proto::decode::<FleetSampleBatch>(&sample.payload().to_bytes(), &encoding)
    else {
        return;
    };
    let codec = WireEncoding::parse(&encoding)
        .map(|e| e.codec)
        .unwrap_or_default();
    record(seen, codec);
    seen.samples
        .fetch_add(batch.sample_count() as u64, Ordering::SeqCst);
    let mut answer = Vec::with_capacity(batch.vehicles.len());
    for entry in batch.vehicles {
        if created.insert(entry.vehicle_id.clone()) {
            let event = Event {
                version: 1,
                vehicle_id: entry.vehicle_id.clone(),
                t_us: entry.samples.first().map(|s| s.t_us),
                kind: EventKind::FilterCreated,
                message: format!("filter created for {}", entry.vehicle_id),
            };
            put(session, keys.shard(shard, ShardChannel::Events), &event, codec).await;
        }
        let estimates = entry
            .samples
            .iter()
            .map(|s| estimate(s.t_us, s.yaw_rate.unwrap_or(0.0), s.speed.unwrap_or(0.0)))
            .collect();
        answer.push(VehicleEstimates {
            vehicle_id: entry.vehicle_id,
            estimates,
        });
    }
    let out = FleetEstimateBatch::new(answer);
    put(session, keys.shard(shard, ShardChannel::Estimates), &out, codec).await;
}

/// The codec to answer `query` in (PROTOCOL.md §3), recorded in `seen`.
fn reply_codec(seen: &Seen, query: &Query) -> Codec {
    let codec = match (query.payload(), query.encoding()) {
        (Some(_), Some(encoding)) => WireEncoding::parse(&encoding.to_string())
            .map(|e| e.codec)
            .unwrap_or_default(),
        _ => query
            .parameters()
            .get("encoding")
            .and_then(Codec::from_parameter)
            .unwrap_or_default(),
    };
    record(seen, codec);
    codec
}

async fn reply<T: Message>(query: &Query, key: &str, message: &T, codec: Codec) {
    let (bytes, encoding) = encode_with(message, codec).expect("encodable");
    query
        .reply(key.to_owned(), bytes)
        .encoding(Encoding::from(encoding))
        .await
        .expect("reply");
}

async fn reply_err(query: &Query, error: ErrorReply, codec: Codec) {
    let (bytes, encoding) = encode_with(&error, codec).expect("encodable");
    query
        .reply_err(bytes)
        .encoding(Encoding::from(encoding))
        .await
        .expect("reply_err");
}

/// The vehicle a query is about, or `None` for a wildcard.
fn queried_vehicle(query: &Query) -> Option<String> {
    let chunks: Vec<&str> = query.key_expr().as_str().split('/').collect();
    let id = chunks.get(chunks.len().checked_sub(2)?)?;
    (!id.contains('*')).then(|| (*id).to_owned())
}

async fn answer_state(keys: &Keys, seen: &Seen, query: &Query) {
    let codec = reply_codec(seen, query);
    match queried_vehicle(query) {
        None => {
            for id in KNOWN {
                let vid = VehicleId::new(id).expect("valid id");
                reply(query, &keys.state(&vid), &state_of(id), codec).await;
            }
        }
        Some(id) if KNOWN.contains(&id.as_str()) => {
            reply(query, query.key_expr().as_str(), &state_of(&id), codec).await;
        }
        Some(id) => {
            let error = ErrorReply::new(
                ErrorCode::UnknownVehicle,
                format!("no vehicle `{id}` on instance {INSTANCE}; it has sent no samples"),
            );
            reply_err(query, error, codec).await;
        }
    }
}

async fn answer_config(
    _keys: &Keys,
    seen: &Seen,
    configs: &Mutex<HashMap<String, VehicleConfig>>,
    query: &Query,
) {
    let codec = reply_codec(seen, query);
    let Some(id) = queried_vehicle(query) else {
        let error = ErrorReply::new(ErrorCode::InvalidKey, "config queries name one vehicle");
        return reply_err(query, error, codec).await;
    };
    let current = configs
        .lock()
        .ok()
        .and_then(|c| c.get(&id).copied())
        .unwrap_or_else(default_config);
    let Some(payload) = query.payload() else {
        return reply(query, query.key_expr().as_str(), &current, codec).await;
    };
    let encoding = query.encoding().map(|e| e.to_string()).unwrap_or_default();
    let change = match sideslip_proto::decode::<VehicleConfig>(&payload.to_bytes(), &encoding) {
        Ok(change) => change,
        Err(e) => return reply_err(query, e.to_error_reply(), codec).await,
    };
    let applied = change.merged_onto(&current);
    if applied.filter.max_gap.is_some_and(|g| g <= 0.0) {
        let error = ErrorReply::new(
            ErrorCode::InvalidConfig,
            "filter.max_gap must be > 0 s; nothing was changed",
        );
        return reply_err(query, error, codec).await;
    }
    if let Ok(mut c) = configs.lock() {
        c.insert(id, applied);
    }
    reply(query, query.key_expr().as_str(), &applied, codec).await;
}
