//! The server: opens the Zenoh session (an embedded router by default, or a
//! peer or client of `--connect` endpoints; multicast scouting always off),
//! opens the checkpoint store, starts the workers, declares the intake
//! subscriber (a zenoh-ext advanced subscriber that recovers lost batches
//! from the publishers' caches), the queryables (with the one that answers
//! recovery queries for estimates), the fleet intake on the served shards'
//! keys (plain and per gateway, checked against the fleet file when one is
//! given) with the shard-map queryable, the two liveliness tokens (the
//! instance's and the one naming its shards), and on shutdown
//! takes it all down in the order that loses nothing. With
//! `metrics_listen` set, the metrics and probes endpoint is bound first, so
//! `/livez` answers and `/readyz` says 503 while the rest starts.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::sync::mpsc::sync_channel;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{
    Codec, InstanceId, Keys, Limits, Prefix, SampleBatch, ServiceStatus, ShardMap, ShardSet, VehicleConfig,
    VehicleId, PROTOCOL_VERSION,
};
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::Queryable;
use zenoh::Session;
use zenoh_ext::{AdvancedSubscriber, AdvancedSubscriberBuilderExt, RecoveryConfig};

use super::config::{default_instance, Mode, ServeConfig, ServeConfigError};
use super::error::ServeError;
use super::http::{HttpServer, Readiness, Site};
use super::intake::{Intake, Sources};
use super::metrics::Metrics;
use super::publish::Outbox;
use super::queries::Queries;
use super::recovery::{owner, Request};
use super::routing::{worker_of, WorkerQueues};
use super::stats::Stats;
use super::store::PendingBatch;
use super::store::Store;
use super::worker::{Command, Context, Drain, Worker};
use crate::acl::Fleet;
use sideslip_convert::vehicle_config::resolve;

/// A running service instance. Dropping it without [`Server::shutdown`]
/// stops nothing gracefully: call `shutdown`.
pub struct Server {
    session: Session,
    stats: Arc<Stats>,
    queues: WorkerQueues,
    workers: Vec<JoinHandle<()>>,
    subscribers: Vec<AdvancedSubscriber<()>>,
    queryables: Vec<Queryable<()>>,
    tokens: Vec<LivelinessToken>,
    instance: InstanceId,
    keys: Keys,
    endpoints: String,
    readiness: Arc<Readiness>,
    http: Option<HttpServer>,
    drain: Arc<Drain>,
    drain_timeout: Duration,
}

/// The checked, derived form of a [`ServeConfig`].
struct Plan {
    keys: Keys,
    instance: InstanceId,
    default_config: TrackerConfig,
    intake: String,
    state: String,
    config: String,
    /// The vehicles' estimates keys (`{base}/estimates`).
    estimates: String,
    /// The shards served on the shard keys.
    served: ShardSet,
    /// The fleet file's owners, if one was given.
    fleet: Option<Arc<Fleet>>,
}

fn plan(config: &ServeConfig) -> Result<Plan, ServeError> {
    config.validate()?;
    let served = config.shard_set()?;
    let prefix = Prefix::new(config.prefix.clone()).map_err(|e| {
        ServeConfigError::caused_by("prefix", format!("`{}` cannot be a key prefix", config.prefix), e)
    })?;
    let keys = Keys::new(prefix);
    let fleet = match &config.fleet {
        Some(path) => Some(Arc::new(Fleet::from_file("fleet", path)?)),
        None => None,
    };
    let instance = config.instance.clone().unwrap_or_else(default_instance);
    let instance = InstanceId::new(instance.clone()).map_err(|e| {
        ServeConfigError::caused_by("instance", format!("`{instance}` cannot be an instance name"), e)
    })?;
    let defaults = VehicleConfig {
        version: PROTOCOL_VERSION,
        vehicle: config.vehicle,
        filter: config.filter,
    };
    let default_config = resolve(&defaults, &TrackerConfig::default()).map_err(|e| {
        ServeConfigError::new(
            e.field,
            format!("{}; fix the default in the config file", e.message),
        )
    })?;
    let intake = config
        .intake
        .clone()
        .unwrap_or_else(|| keys.all_vehicles(sideslip_proto::Channel::Samples));
    let vehicles = format!("{}/v1/vehicles/", keys.prefix());
    let base = intake
        .strip_suffix("/samples")
        .filter(|b| b.starts_with(&vehicles) && KeyExpr::try_from(intake.as_str()).is_ok())
        .ok_or_else(|| {
            ServeConfigError::new(
                "intake",
                format!(
                    "`{intake}` is not a samples key expression under the prefix; write {vehicles}<ids>/samples, e.g. {vehicles}eu-$*/samples"
                ),
            )
        })?
        .to_owned();
    Ok(Plan {
        keys,
        instance,
        default_config,
        state: format!("{base}/state"),
        config: format!("{base}/config"),
        estimates: format!("{base}/estimates"),
        intake,
        served,
        fleet,
    })
}

fn zenoh_config(config: &ServeConfig) -> Result<zenoh::Config, ServeError> {
    let mut zenoh = crate::zenoh_config::session(config.mode.as_str(), &config.listen, &config.connect)?;
    crate::zenoh_config::set_batching(&mut zenoh, config.batching)?;
    let credentials = config.credentials()?;
    crate::zenoh_config::secure(
        &mut zenoh,
        &config.tls,
        credentials.as_ref(),
        config.auth.users_file.as_deref(),
        config.mode != Mode::Client,
    )?;
    if let Some(path) = &config.access_control {
        crate::acl::load(&mut zenoh, path)?;
    }
    Ok(zenoh)
}

/// Queues the batches a previous shutdown stored, in their order, ahead of
/// any new input (the intake is not declared yet).
fn replay(queues: &WorkerQueues, pending: Vec<PendingBatch>) {
    if pending.is_empty() {
        return;
    }
    let n = pending.len();
    for batch in pending {
        let Ok(id) = VehicleId::new(batch.vehicle_id.clone()) else {
            tracing::error!(
                "dropping a stored pending batch of invalid vehicle `{}`",
                batch.vehicle_id
            );
            continue;
        };
        let codec = if batch.json { Codec::Json } else { Codec::Postcard };
        let command = match batch.shard {
            None => Command::Samples {
                id: id.clone(),
                batch: SampleBatch::new(batch.samples),
                codec,
            },
            Some(shard) => Command::Fleet {
                shard,
                vehicles: vec![(id.clone(), batch.samples)],
                codec,
            },
        };
        if queues.send(&id, command).is_err() {
            return tracing::error!("cannot queue the stored pending batches: a worker is gone");
        }
    }
    tracing::info!("{n} sample batch(es) left queued at the last shutdown queued again");
}

/// The fleet intake's key expressions: one wildcard for every shard when
/// all are served, else one key per served shard, each
/// `…/shards/{s|*}/samples/**` so that it takes the plain shard key and
/// every gateway's `…/samples/{gateway}` alike. A key per shard keeps
/// other instances' traffic off this instance's link (the router forwards
/// only what is subscribed), at one advanced subscriber per shard: with
/// S = 256 at most 256, a fixed cost at start, not one per vehicle or
/// gateway.
fn fleet_intake_keys(keys: &Keys, served: &ShardSet) -> Vec<String> {
    if served.is_all() {
        vec![keys.shard_intake(None)]
    } else {
        served.iter().map(|s| keys.shard_intake(Some(s))).collect()
    }
}

impl Server {
    /// Starts the service and returns once it is ready: every subscriber and
    /// queryable and the liveliness token are declared.
    pub async fn start(config: ServeConfig) -> Result<Server, ServeError> {
        let plan = plan(&config)?;
        let stats = Arc::new(Stats::new(
            plan.instance.to_string(),
            config.workers as u32,
            Duration::from_secs_f64(config.log_interval),
        ));
        let readiness = Arc::new(Readiness::default());
        let (http, batch_seconds) = match config.metrics_listen {
            Some(addr) => {
                let metrics = Arc::new(Metrics::new(stats.clone()));
                let batch_seconds = metrics.batch_seconds();
                let site = Site {
                    metrics,
                    readiness: readiness.clone(),
                };
                (Some(HttpServer::start(addr, site).await?), Some(batch_seconds))
            }
            None => (None, None),
        };
        let store = Store::open(&config.db)?;
        let pending = store.take_pending()?;
        let drain = Arc::new(Drain::default());
        let workers = config.workers;
        let mut stored: Vec<BTreeSet<VehicleId>> = vec![BTreeSet::new(); workers];
        let ids = store.vehicle_ids()?;
        let n_stored = ids.len();
        for id in ids {
            match VehicleId::new(id.clone()) {
                Ok(id) => {
                    stored[worker_of(id.as_str(), workers)].insert(id);
                }
                Err(e) => tracing::warn!("ignoring stored record `{id}`: {e}"),
            }
        }
        let session = zenoh::open(zenoh_config(&config)?)
            .await
            .map_err(|source| ServeError::Session {
                mode: config.mode,
                listen: config.listen.clone(),
                connect: config.connect.clone(),
                source,
            })?;

        Stats::add(&stats.vehicles_checkpointed, n_stored as u64);
        let outbox = Outbox::new(session.clone(), plan.keys.clone(), stats.clone());
        let context = Arc::new(Context {
            outbox: outbox.clone(),
            workers,
            stats: stats.clone(),
            store: Arc::new(store),
            default_config: plan.default_config,
            max_vehicles: config.max_vehicles as u64,
            idle_timeout: config.idle_duration(),
            displace_after: Duration::from_secs_f64(config.displace_after),
            checkpoint_period: config.checkpoint_interval(),
            max_clock_skew: Duration::from_secs_f64(config.max_clock_skew),
            clock_reset_after: Duration::from_secs_f64(config.clock_reset_after),
            shard_count: plan.served.count(),
            batch_seconds,
            drain: drain.clone(),
        });
        let mut senders = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for (index, checkpointed) in stored.into_iter().enumerate() {
            let (tx, rx) = sync_channel(config.queue_capacity);
            let worker = Worker::new(index, context.clone(), checkpointed)
                .map_err(|source| ServeError::WorkerThread { index, source })?;
            let handle = std::thread::Builder::new()
                .name(format!("sideslip-worker-{index}"))
                .spawn(move || worker.run(rx))
                .map_err(|source| ServeError::WorkerThread { index, source })?;
            senders.push(tx);
            handles.push(handle);
        }
        drop(context);
        let queues = WorkerQueues::new(senders, stats.clone());
        replay(&queues, pending);
        let limits = Limits {
            max_payload: config.max_payload,
            max_batch: config.max_batch,
        };
        let declared = Self::declare(&session, &plan, &queues, limits, &config, &stats, &outbox).await;
        let (subscribers, queryables, tokens) = match declared {
            Ok(d) => d,
            Err(e) => {
                let _ = queues.broadcast(|| Command::Shutdown);
                for h in handles {
                    let _ = h.join();
                }
                let _ = session.close().await;
                return Err(e);
            }
        };
        let endpoints = if config.mode != Mode::Client && !config.listen.is_empty() {
            config.listen.join(", ")
        } else {
            format!("{} connected to {}", config.mode, config.connect.join(", "))
        };
        readiness.set(true);
        tracing::info!(
            instance = %plan.instance,
            workers,
            stored = n_stored,
            intake = %plan.intake,
            shards = %plan.served,
            shard_count = plan.served.count(),
            fleet = %plan.fleet.as_ref().map_or_else(|| "none".to_owned(), |f| format!("{} vehicles", f.vehicles())),
            db = %config.db.display(),
            metrics = %http.as_ref().map_or_else(|| "off".to_owned(), |h| h.addr().to_string()),
            "serving"
        );
        Ok(Server {
            session,
            stats,
            queues,
            workers: handles,
            subscribers,
            queryables,
            tokens,
            instance: plan.instance,
            keys: plan.keys,
            endpoints,
            readiness,
            http,
            drain,
            drain_timeout: Duration::from_secs_f64(config.drain_timeout),
        })
    }

    async fn declare(
        session: &Session,
        plan: &Plan,
        queues: &WorkerQueues,
        limits: Limits,
        config: &ServeConfig,
        stats: &Arc<Stats>,
        outbox: &Outbox,
    ) -> Result<
        (
            Vec<AdvancedSubscriber<()>>,
            Vec<Queryable<()>>,
            Vec<LivelinessToken>,
        ),
        ServeError,
    > {
        let zerr = |what: &'static str, key: &str| {
            let key = key.to_owned();
            move |source: zenoh::Error| ServeError::Declare { what, key, source }
        };
        let intake = Intake {
            queues: queues.clone(),
            limits,
            overload: config.overload,
            stats: stats.clone(),
            outbox: outbox.clone(),
            sources: Arc::new(Sources::default()),
            served: plan.served.clone(),
            fleet: plan.fleet.clone(),
        };
        let intake = Arc::new(intake);
        let on_sample = intake.clone();
        // Heartbeats let it notice lost last batches of a publisher that
        // went quiet; gaps are noticed at the next batch anyway.
        let subscriber = session
            .declare_subscriber(plan.intake.clone())
            .callback(move |sample| on_sample.on_sample(&sample))
            .recovery(RecoveryConfig::default().heartbeat())
            .await
            .map_err(zerr("intake subscriber", &plan.intake))?;
        let on_miss = intake.clone();
        subscriber
            .sample_miss_listener()
            .callback(move |miss| on_miss.on_miss(&miss))
            .background()
            .await
            .map_err(zerr("intake miss listener", &plan.intake))?;
        let mut subscribers = vec![subscriber];
        for key in fleet_intake_keys(&plan.keys, &plan.served) {
            let on_sample = intake.clone();
            let subscriber = session
                .declare_subscriber(key.clone())
                .callback(move |sample| on_sample.on_fleet_sample(&sample))
                .recovery(RecoveryConfig::default().heartbeat())
                .await
                .map_err(zerr("fleet intake subscriber", &key))?;
            let on_miss = intake.clone();
            subscriber
                .sample_miss_listener()
                .callback(move |miss| on_miss.on_miss(&miss))
                .background()
                .await
                .map_err(zerr("fleet intake miss listener", &key))?;
            subscribers.push(subscriber);
        }
        let queries = Arc::new(Queries {
            queues: queues.clone(),
            limits,
            stats: stats.clone(),
            outbox: outbox.clone(),
            status_key: plan.keys.status(&plan.instance),
            served: plan.served.clone(),
        });
        // Complete for its keys only if no other instance shares them.
        let complete = plan.served.is_all();
        let mut queryables = Vec::new();
        let q = queries.clone();
        queryables.push(
            session
                .declare_queryable(plan.state.clone())
                .complete(complete)
                .callback(move |query| q.on_state(query))
                .await
                .map_err(zerr("state queryable", &plan.state))?,
        );
        let q = queries.clone();
        queryables.push(
            session
                .declare_queryable(plan.config.clone())
                .complete(complete)
                .callback(move |query| q.on_config(query))
                .await
                .map_err(zerr("config queryable", &plan.config))?,
        );
        let recovery_key = format!("{}/@adv/pub/{}/*/_", plan.estimates, session.zid().into_keyexpr());
        let recovery_queues = queues.clone();
        let workers = queues.len();
        queryables.push(
            session
                .declare_queryable(recovery_key.clone())
                .callback(move |query| {
                    let parameters = query.parameters();
                    let request = Request::parse(
                        query.key_expr().as_str(),
                        parameters.get("_sn"),
                        parameters.get("_max"),
                    );
                    // A query that names no source of ours (a history
                    // query) ends unanswered.
                    if let Some(request) = request {
                        if let Some(worker) = owner(request.eid, workers) {
                            let _ = recovery_queues.send_to(worker, Command::Recover { request, query });
                        }
                    }
                })
                .await
                .map_err(zerr("estimates recovery queryable", &recovery_key))?,
        );
        let status_key = queries.status_key.clone();
        let q = queries.clone();
        queryables.push(
            session
                .declare_queryable(status_key.clone())
                .complete(true)
                .callback(move |query| q.on_status(query))
                .await
                .map_err(zerr("status queryable", &status_key))?,
        );
        let map_key = plan.keys.shard_map(&plan.instance);
        let map = ShardMap::new(plan.instance.to_string(), &plan.served);
        let q = queries.clone();
        let reply_key = map_key.clone();
        queryables.push(
            session
                .declare_queryable(map_key.clone())
                .complete(true)
                .callback(move |query| q.on_shard_map(query, &reply_key, &map))
                .await
                .map_err(zerr("shard map queryable", &map_key))?,
        );
        let mut tokens = Vec::new();
        for token_key in [
            plan.keys.liveliness(&plan.instance),
            plan.keys.shard_token(&plan.instance, &plan.served),
        ] {
            tokens.push(
                session
                    .liveliness()
                    .declare_token(token_key.clone())
                    .await
                    .map_err(zerr("liveliness token", &token_key))?,
            );
        }
        Ok((subscribers, queryables, tokens))
    }

    /// The current status, as the status queryable would answer.
    pub fn status(&self) -> ServiceStatus {
        self.stats.snapshot()
    }

    /// The address of the metrics and probes endpoint (the real port when
    /// `metrics_listen` asked for port 0); `None` without `metrics_listen`.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.http.as_ref().map(HttpServer::addr)
    }

    /// The instance name.
    pub fn instance(&self) -> &InstanceId {
        &self.instance
    }

    /// The key builder of this instance's prefix.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// The readiness line of SPEC §8.2, e.g. `sideslip: serving instance
    /// host-1234 on tcp/127.0.0.1:7447, prefix sideslip`.
    pub fn readiness_line(&self) -> String {
        format!(
            "sideslip: serving instance {} on {}, prefix {}",
            self.instance,
            self.endpoints,
            self.keys.prefix()
        )
    }

    /// Graceful shutdown: withdraw the liveliness tokens, stop intake and
    /// the queryables, let every worker work through its queue for up to
    /// `drain_timeout` (publishing the estimates), store the sample batches
    /// still queued then ([`PendingBatch`], processed first at the next
    /// start), checkpoint every tracker, close the database and the
    /// session. `/readyz` says 503 from the start; the endpoint stops
    /// last.
    pub async fn shutdown(self) -> Result<(), ServeError> {
        let Server {
            session,
            queues,
            workers,
            subscribers,
            queryables,
            tokens,
            readiness,
            http,
            drain,
            drain_timeout,
            ..
        } = self;
        readiness.set(false);
        drain.start(drain_timeout);
        for token in tokens {
            if let Err(e) = token.undeclare().await {
                tracing::warn!("cannot withdraw a liveliness token: {e}");
            }
        }
        for subscriber in subscribers {
            if let Err(e) = subscriber.undeclare().await {
                tracing::warn!("cannot undeclare an intake subscriber: {e}");
            }
        }
        for q in queryables {
            if let Err(e) = q.undeclare().await {
                tracing::warn!("cannot undeclare a queryable: {e}");
            }
        }
        let joined = tokio::task::spawn_blocking(move || {
            let _ = queues.broadcast(|| Command::Shutdown);
            // Join every worker, even after one failed.
            let joined: Vec<bool> = workers.into_iter().map(|h| h.join().is_ok()).collect();
            joined.into_iter().all(|ok| ok)
        })
        .await
        .unwrap_or(false);
        let closed = session.close().await.map_err(ServeError::Close);
        if let Some(http) = http {
            http.stop().await;
        }
        closed?;
        if joined {
            tracing::info!("stopped; every vehicle checkpointed");
            Ok(())
        } else {
            Err(ServeError::WorkerPanicked)
        }
    }
}
