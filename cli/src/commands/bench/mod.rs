//! `sideslip bench`: the service's load benchmark (issue 4, item 7).
//!
//! Everything runs in this process, on this machine's cores: the embedded
//! service (a Zenoh router) and two Zenoh client sessions over loopback TCP,
//! a fleet gateway that publishes the samples and a backend that subscribes
//! to the estimates. It measures, in one run:
//!
//! - **service throughput**: samples/s from the first timed put to the last
//!   estimate received, with 1 and with 100 samples per message, for 1, 100,
//!   1,000 and 10,000 vehicles, after an untimed warm-up round in which every
//!   vehicle sends its first message (its filter and its publishers are
//!   created; the warm-up time is reported too, and before it the time the
//!   gateway's publisher declarations took to reach the service's router);
//!   `--advanced-fleet` makes them zenoh-ext advanced publishers with a
//!   cache and sample-miss detection, as the clients declare them;
//! - **latency** from put to estimate received, p50 and p99, with the fleet
//!   paced at 10,000 samples/s (100 vehicles at 100 Hz, one sample a
//!   message): with the vehicles' sampling phases spread over the 10 ms
//!   period, as independent cars' are, and with all 100 putting in the same
//!   instant (a burst); each with Zenoh's batching on and off
//!   (`ServeConfig::batching`), each beside the same pacing through a bare
//!   Zenoh router (the service's two hops without the service);
//! - two **references**: the raw Zenoh put → subscriber message rate from a
//!   client session to a router session (the subscriber only counts), and
//!   the in-process [`Tracker`] rate with rayon over the same vehicles on the
//!   same cores;
//! - with `--tls`, each throughput case again with every link over TLS
//!   (a throwaway CA and certificates made in a temporary directory at run
//!   time), and the TLS / plain ratio.
//!
//! `--fleet N` runs the fleet on the shard keys instead ([`fleet`]).

mod fleet;

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args as ClapArgs;
use rayon::prelude::*;
use sideslip_estimator::{Tracker, TrackerConfig};
use sideslip_proto::security::throwaway::Pki;
use sideslip_proto::security::TlsConfig;
use sideslip_proto::{encode_with, Channel, Codec, EstimateBatch, Keys, Prefix, SampleBatch, VehicleId};
use sideslip_service::serve::{ServeConfig, Server};
use sideslip_service::zenoh_config;
use sideslip_sim::{fleet_vehicle, simulate_truth, Scenario, SensorConfig};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

use super::free_port;
use sideslip_convert::{sample_from_sim, wire_sample};

/// Options of `sideslip bench`.
#[derive(ClapArgs, Debug)]
pub struct Args {
    /// Samples per throughput case with one sample per message.
    #[arg(long, default_value_t = 200_000)]
    pub samples_single: u64,
    /// Samples per throughput case with 100 samples per message.
    #[arg(long, default_value_t = 2_000_000)]
    pub samples_batched: u64,
    /// Seconds of the paced latency run.
    #[arg(long, default_value_t = 5.0)]
    pub latency_seconds: f64,
    /// A small, fast run (for tests): 20,000 samples per case, 1 s latency run.
    #[arg(long)]
    pub quick: bool,
    /// Service worker threads (default: the cores).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Fleet sizes of the throughput cases.
    #[arg(long, value_delimiter = ',', default_value = "1,100,1000,10000")]
    pub vehicles: Vec<u64>,
    /// Samples per message of the throughput cases.
    #[arg(long, value_delimiter = ',', default_value = "1,100")]
    pub per_message: Vec<u64>,
    /// Skip the paced latency run.
    #[arg(long)]
    pub no_latency: bool,
    /// The throughput cases' gateway declares zenoh-ext advanced publishers
    /// (a cache of 1024 batches, sample-miss detection with a 1 s sporadic
    /// heartbeat), as the Rust and Python clients do, instead of plain ones.
    #[arg(long)]
    pub advanced_fleet: bool,
    /// Skip the throughput cases (and the references).
    #[arg(long, conflicts_with = "no_latency")]
    pub no_throughput: bool,
    /// Also write the results table (markdown) to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run each throughput case over TLS too (a throwaway CA and
    /// certificates made at run time) and report TLS / plain.
    #[arg(long)]
    pub tls: bool,
    /// Instead of the cases above, a fleet of N vehicles on the shard keys
    /// through the client's fleet publisher and subscriber: admission time,
    /// sustained rate and latency at --rate-hz, flat-out rate, memory per
    /// vehicle, beside the in-process lanes and raw Zenoh (docs/PERFORMANCE.md).
    #[arg(long, value_name = "N")]
    pub fleet: Option<u64>,
    /// With --fleet: samples per second per vehicle of the paced phase.
    #[arg(long, default_value_t = 10.0, requires = "fleet")]
    pub rate_hz: f64,
    /// With --fleet: seconds of the paced phase.
    #[arg(long, default_value_t = 10.0, requires = "fleet")]
    pub seconds: f64,
    /// With --fleet: the gateway's tick, ms.
    #[arg(long, default_value_t = 10, requires = "fleet")]
    pub tick_ms: u64,
    /// With --fleet: the deployment's shard count.
    #[arg(long, default_value_t = sideslip_proto::DEFAULT_SHARD_COUNT, requires = "fleet")]
    pub shard_count: u32,
}

/// The simulated cars' samples that the benchmark fleets reuse.
type Runs = [Vec<sideslip_estimator::Sample>];

/// Distinct simulated cars whose samples the benchmark fleet reuses (car `v`
/// sends car `v % DISTINCT_RUNS`'s samples, on its own key).
const DISTINCT_RUNS: u64 = 16;

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    let (single, batched, latency_seconds) = if args.quick {
        (20_000, 20_000, 1.0)
    } else {
        (args.samples_single, args.samples_batched, args.latency_seconds)
    };
    if args.vehicles.contains(&0) || args.per_message.contains(&0) {
        return Err(
            "--vehicles and --per-message take positive numbers, e.g. `--vehicles 1,100 --per-message 1`"
                .into(),
        );
    }
    let runs = simulated_runs()?;
    if let Some(vehicles) = args.fleet {
        return run_fleet(args, vehicles, &runs);
    }
    let pki = if args.tls {
        Some(ThrowawayPki::new()?)
    } else {
        None
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    let mut report = String::new();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let _ = writeln!(
        report,
        "sideslip bench: {cores} cores, filter {}, {}",
        TrackerConfig::default().filter.kind,
        if args.quick { "quick run" } else { "full run" }
    );
    eprintln!("{}", report.trim_end());

    if !args.no_throughput {
        let raw = runtime.block_on(raw_zenoh_rate(single.max(10_000)))?;
        let _ = writeln!(
            report,
            "\nraw Zenoh put → subscriber: {raw:.0} messages/s (1-sample payloads)"
        );
        eprintln!("raw Zenoh put → subscriber: {raw:.0} messages/s");

        let (tls_head, tls_rule) = match pki {
            Some(_) => (" TLS samples/s | TLS / plain |", "---|---|"),
            None => ("", ""),
        };
        let _ = writeln!(
            report,
            "\n| vehicles | samples/message | declare s | warm-up s | service samples/s | Tracker samples/s | service / raw Zenoh msg | service / Tracker |{tls_head}"
        );
        let _ = writeln!(report, "|---|---|---|---|---|---|---|---|{tls_rule}");
        for &vehicles in &args.vehicles {
            for &per_message in &args.per_message {
                let total = if per_message == 1 { single } else { batched };
                // Every vehicle gets whole messages.
                let rounds = (total / (vehicles * per_message)).max(1);
                let case = Case {
                    vehicles,
                    per_message,
                    rounds,
                };
                let tracker = tracker_rate(&runs, &case);
                let (service, delivered, declare, warm_up) = runtime.block_on(service_rate(
                    &runs,
                    &case,
                    args.workers,
                    args.advanced_fleet,
                    None,
                ))?;
                let messages_per_s = service / per_message as f64;
                let note = if delivered < case.samples() {
                    format!(
                        " (incomplete: {delivered} of {} estimates in {CASE_TIMEOUT_S} s)",
                        case.samples()
                    )
                } else {
                    String::new()
                };
                // The raw Zenoh rate is of 1-sample messages: only comparable
                // at one sample a message.
                let of_raw = if per_message == 1 {
                    format!("{:.2}", messages_per_s / raw)
                } else {
                    "—".to_owned()
                };
                let over_tls = match &pki {
                    Some(pki) => {
                        let (tls, delivered, _, _) = runtime.block_on(service_rate(
                            &runs,
                            &case,
                            args.workers,
                            args.advanced_fleet,
                            Some(&pki.files),
                        ))?;
                        let note = if delivered < case.samples() {
                            " (incomplete)"
                        } else {
                            ""
                        };
                        format!(" {tls:.0}{note} | {:.2} |", tls / service)
                    }
                    None => String::new(),
                };
                let line = format!(
                    "| {vehicles} | {per_message} | {declare:.2} | {warm_up:.2} | {service:.0}{note} | {tracker:.0} | {of_raw} | {:.2} |{over_tls}",
                    service / tracker
                );
                eprintln!("{line}");
                let _ = writeln!(report, "{line}");
            }
        }
    }

    if !args.no_latency {
        let _ = writeln!(report);
        for (batching, slots, pacing) in [
            (true, 10, "sampling phases spread over the period"),
            (true, 1, "all vehicles in the same instant"),
            (false, 10, "sampling phases spread over the period"),
            (false, 1, "all vehicles in the same instant"),
        ] {
            let (quantiles, rate) =
                runtime.block_on(latency(&runs, latency_seconds, args.workers, slots, batching))?;
            let [p50, p90, p99, p999, max] = quantiles.map(|q| q * 1e3);
            let batching = if batching { "on" } else { "off" };
            let line = format!(
                "latency put → estimate at {rate:.0} samples/s (100 vehicles × 100 Hz, 1 sample/message, {pacing}, \
                 Zenoh batching {batching}): p50 {p50:.3} ms, p90 {p90:.3} ms, p99 {p99:.3} ms, p99.9 {p999:.3} ms, max {max:.3} ms"
            );
            eprintln!("{line}");
            let _ = writeln!(report, "{line}");
            let raw = runtime.block_on(raw_zenoh_latency(latency_seconds, slots, batching == "on"))?;
            let [p50, p90, p99, p999, max] = raw.map(|q| q * 1e3);
            let line = format!(
                "  reference, raw Zenoh gateway → router → backend, same pacing: \
                 p50 {p50:.3} ms, p90 {p90:.3} ms, p99 {p99:.3} ms, p99.9 {p999:.3} ms, max {max:.3} ms"
            );
            eprintln!("{line}");
            let _ = writeln!(report, "{line}");
        }
    }
    println!("{report}");
    if let Some(path) = &args.out {
        std::fs::write(path, &report).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

/// `--fleet`: the fleet bench alone.
fn run_fleet(args: &Args, vehicles: u64, runs: &Runs) -> Result<(), String> {
    if vehicles == 0
        || !(args.rate_hz > 0.0 && args.rate_hz <= 100.0)
        || args.seconds.is_nan()
        || args.seconds <= 0.0
        || args.tick_ms == 0
    {
        return Err("--fleet takes a positive number of vehicles, --rate-hz 0 to 100 (samples are 10 ms apart on the vehicles' clocks), --seconds and --tick-ms above 0".into());
    }
    let case = fleet::FleetCase {
        vehicles,
        rate_hz: args.rate_hz,
        seconds: if args.quick {
            args.seconds.min(2.0)
        } else {
            args.seconds
        },
        tick_ms: args.tick_ms,
        shard_count: args.shard_count,
        workers: args.workers,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut report = format!(
        "sideslip bench --fleet: {cores} cores, filter {}\n",
        TrackerConfig::default().filter.kind
    );
    report.push_str(&runtime.block_on(fleet::run(runs, &case))?);
    println!("{report}");
    if let Some(path) = &args.out {
        std::fs::write(path, &report).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

/// One throughput case: `vehicles` cars, `rounds` messages each of
/// `per_message` samples.
struct Case {
    vehicles: u64,
    per_message: u64,
    rounds: u64,
}

impl Case {
    fn samples(&self) -> u64 {
        self.vehicles * self.per_message * self.rounds
    }
}

/// The benchmark's distinct cars: 20 s double lane changes at 100 Hz with
/// contaminated noise.
fn simulated_runs() -> Result<Vec<Vec<sideslip_estimator::Sample>>, String> {
    let scenario = Scenario::default();
    let truth = simulate_truth(&scenario).map_err(|e| e.to_string())?;
    let sensors = SensorConfig::new(sideslip_sim::NoiseModel::contaminated());
    (0..DISTINCT_RUNS)
        .map(|k| {
            fleet_vehicle(&truth, &sensors, "bench", 7, k)
                .map(|run| run.samples.iter().map(sample_from_sim).collect())
                .map_err(|e| e.to_string())
        })
        .collect()
}

/// Sample `k` of car `vehicle`: the run's samples repeated, on a clock that
/// keeps going 10 ms a sample.
fn sample(runs: &[Vec<sideslip_estimator::Sample>], vehicle: u64, k: u64) -> sideslip_estimator::Sample {
    let run = &runs[(vehicle % DISTINCT_RUNS) as usize];
    let mut s = run[(k % run.len() as u64) as usize];
    s.t_us = k as i64 * 10_000;
    s
}

/// In-process reference: one [`Tracker`] per vehicle, rayon across vehicles,
/// the case's samples; samples/s.
fn tracker_rate(runs: &[Vec<sideslip_estimator::Sample>], case: &Case) -> f64 {
    let per_vehicle = case.per_message * case.rounds;
    let inputs: Vec<Vec<sideslip_estimator::Sample>> = (0..case.vehicles)
        .map(|v| (0..per_vehicle).map(|k| sample(runs, v, k)).collect())
        .collect();
    let start = Instant::now();
    let checksum: f64 = inputs
        .par_iter()
        .map(|samples| {
            let Ok(mut tracker) = Tracker::new(TrackerConfig::default()) else {
                return f64::NAN;
            };
            samples
                .iter()
                .filter_map(|s| tracker.step(s).ok())
                .map(|e| e.beta)
                .sum::<f64>()
        })
        .sum();
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
    case.samples() as f64 / seconds
}

/// The embedded service and two client sessions connected to it: a fleet
/// gateway that publishes the samples and a backend that subscribes to the
/// estimates, as in a deployment (one session doing both would route every
/// estimate against the gateway's thousands of publisher declarations).
struct Rig {
    server: Server,
    gateway: zenoh::Session,
    backend: zenoh::Session,
    keys: Keys,
    _db: tempdir::TempDb,
}

impl Rig {
    /// The rig over plain TCP, or over TLS with `tls`'s files.
    async fn start(workers: Option<usize>, batching: bool, tls: Option<&Pki>) -> Result<Self, String> {
        let protocol = if tls.is_some() { "tls" } else { "tcp" };
        let endpoint = format!("{protocol}/127.0.0.1:{}", free_port()?);
        let db = tempdir::TempDb::new("bench")?;
        let mut config = ServeConfig {
            listen: vec![endpoint.clone()],
            db: db.path.clone(),
            tls: tls.map(server_tls).unwrap_or_default(),
            ..ServeConfig::default()
        };
        if let Some(workers) = workers {
            config.workers = workers;
        }
        config.batching = batching;
        let server = Server::start(config)
            .await
            .map_err(|e| format!("cannot start the service: {e}"))?;
        let client_tls = tls.map(client_tls).unwrap_or_default();
        let gateway = connect_secure(&endpoint, batching, &client_tls).await?;
        let backend = connect_secure(&endpoint, batching, &client_tls).await?;
        Ok(Self {
            server,
            gateway,
            backend,
            keys: Keys::new(Prefix::default()),
            _db: db,
        })
    }

    async fn stop(self) -> Result<(), String> {
        let _ = self.gateway.close().await;
        let _ = self.backend.close().await;
        self.server
            .shutdown()
            .await
            .map_err(|e| format!("service shutdown failed: {e}"))
    }
}

/// How long one throughput case may take before it is reported incomplete.
const CASE_TIMEOUT_S: u64 = 30;

/// How long the warm-up round (every vehicle's first message) may take.
/// Zenoh 1.10 matches each new key expression against every vehicle's keys,
/// so creating N vehicles costs O(N²): about a minute for 10,000 here.
const WARM_UP_TIMEOUT_S: u64 = 300;

/// Service throughput of one case, after a warm-up round: samples/s from the
/// first timed put to the last
/// estimate received, and the number of estimates received (all of them, or
/// fewer if the case ran out of time: then the rate is of those received).
async fn service_rate(
    runs: &[Vec<sideslip_estimator::Sample>],
    case: &Case,
    workers: Option<usize>,
    advanced_fleet: bool,
    tls: Option<&Pki>,
) -> Result<(f64, u64, f64, f64), String> {
    let rig = Rig::start(workers, true, tls).await?;
    let received = Arc::new(AtomicU64::new(0));
    let subscriber = {
        let received = Arc::clone(&received);
        rig.backend
            .declare_subscriber(rig.keys.all_vehicles(Channel::Estimates))
            .callback(move |sample| {
                let encoding = sample.encoding().to_string();
                if let Ok(batch) =
                    sideslip_proto::decode::<EstimateBatch>(&sample.payload().to_bytes(), &encoding)
                {
                    received.fetch_add(batch.estimates.len() as u64, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| format!("cannot subscribe: {e}"))?
    };
    let declare_start = Instant::now();
    let publishers = declare_fleet(&rig, case.vehicles, advanced_fleet).await?;
    let declare = declare_start.elapsed().as_secs_f64();
    let put_round = |round: u64| {
        let publishers = &publishers;
        async move {
            for (v, publisher) in publishers.iter().enumerate() {
                let first = round * case.per_message;
                let batch = SampleBatch::new(
                    (first..first + case.per_message)
                        .map(|k| wire_sample(&sample(runs, v as u64, k)))
                        .collect(),
                );
                let (payload, _) = encode_with(&batch, Codec::Postcard).map_err(|e| e.to_string())?;
                publisher
                    .put(payload)
                    .await
                    .map_err(|e| format!("cannot publish: {e}"))?;
            }
            Ok::<(), String>(())
        }
    };
    // Warm-up, not timed: every vehicle's first message creates its filter
    // and its publishers in the service.
    let warm_start = Instant::now();
    put_round(0).await?;
    let warm = case.vehicles * case.per_message;
    let deadline = warm_start + Duration::from_secs(WARM_UP_TIMEOUT_S);
    while received.load(Ordering::Relaxed) < warm && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_micros(200)).await;
    }
    if received.load(Ordering::Relaxed) < warm {
        return Err(format!(
            "warm-up: only {} of {warm} estimates arrived in {WARM_UP_TIMEOUT_S} s",
            received.load(Ordering::Relaxed)
        ));
    }
    let warm_up = warm_start.elapsed().as_secs_f64();
    let total = case.samples();
    let start = Instant::now();
    for round in 1..=case.rounds {
        put_round(round).await?;
    }
    let deadline = start + Duration::from_secs(CASE_TIMEOUT_S);
    while received.load(Ordering::Relaxed) < warm + total && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_micros(200)).await;
    }
    let seconds = start.elapsed().as_secs_f64();
    let delivered = received.load(Ordering::Relaxed) - warm;
    drop(subscriber);
    drop(publishers);
    rig.stop().await?;
    Ok((delivered as f64 / seconds, delivered, declare, warm_up))
}

/// A gateway's publisher of one vehicle's samples.
enum GatewayPublisher {
    Plain(zenoh::pubsub::Publisher<'static>),
    Advanced(zenoh_ext::AdvancedPublisher<'static>),
}

impl GatewayPublisher {
    async fn put(&self, payload: Vec<u8>) -> zenoh::Result<()> {
        match self {
            GatewayPublisher::Plain(p) => p.put(payload).await,
            GatewayPublisher::Advanced(p) => p.put(payload).await,
        }
    }
}

/// Declares the gateway's publishers, plain or advanced (as the clients
/// declare them), and waits until the service's router has them.
async fn declare_fleet(rig: &Rig, vehicles: u64, advanced: bool) -> Result<Vec<GatewayPublisher>, String> {
    use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};
    if !advanced {
        let plain = declare_publishers(rig, vehicles).await?;
        return Ok(plain.into_iter().map(GatewayPublisher::Plain).collect());
    }
    let mut publishers = Vec::with_capacity(vehicles as usize);
    for v in 0..vehicles {
        let id = VehicleId::new(format!("bench-v{v}")).map_err(|e| e.to_string())?;
        publishers.push(GatewayPublisher::Advanced(
            rig.gateway
                .declare_publisher(rig.keys.samples(&id))
                .congestion_control(CongestionControl::Block)
                .encoding(Encoding::from(Codec::Postcard.encoding_for::<SampleBatch>()))
                .cache(CacheConfig::default().max_samples(1024))
                .sample_miss_detection(
                    MissDetectionConfig::default().sporadic_heartbeat(Duration::from_secs(1)),
                )
                .await
                .map_err(|e| format!("cannot declare an advanced publisher: {e}"))?,
        ));
    }
    declarations_done(rig).await?;
    Ok(publishers)
}

/// Declares one blocking publisher per vehicle `bench-v{n}`.
async fn declare_publishers(
    rig: &Rig,
    vehicles: u64,
) -> Result<Vec<zenoh::pubsub::Publisher<'static>>, String> {
    let mut publishers = Vec::with_capacity(vehicles as usize);
    for v in 0..vehicles {
        let id = VehicleId::new(format!("bench-v{v}")).map_err(|e| e.to_string())?;
        publishers.push(
            rig.gateway
                .declare_publisher(rig.keys.samples(&id))
                .congestion_control(CongestionControl::Block)
                .encoding(Encoding::from(Codec::Postcard.encoding_for::<SampleBatch>()))
                .await
                .map_err(|e| format!("cannot declare a publisher: {e}"))?,
        );
    }
    declarations_done(rig).await?;
    Ok(publishers)
}

/// Waits until the service's router has processed the gateway's
/// declarations. The router handles a link's messages in order: once it
/// answers a query sent after the declarations, it has processed them all
/// (with thousands of them that takes a while, see `WARM_UP_TIMEOUT_S`), and
/// the timed puts do not queue up behind them.
async fn declarations_done(rig: &Rig) -> Result<(), String> {
    let replies = rig
        .gateway
        .get(rig.keys.all_status())
        .timeout(Duration::from_secs(WARM_UP_TIMEOUT_S))
        .await
        .map_err(|e| format!("cannot query the service status: {e}"))?;
    if replies.recv_async().await.is_err() {
        return Err(format!(
            "the service did not answer a status query within {WARM_UP_TIMEOUT_S} s of the publisher declarations"
        ));
    }
    Ok(())
}

/// Reference: messages/s from a client session's blocking publisher to a
/// counting subscriber in the embedded router's session, 1-sample payloads.
async fn raw_zenoh_rate(messages: u64) -> Result<f64, String> {
    // A 1-sample SampleBatch's size in postcard.
    let payload = encode_with(
        &SampleBatch::new(vec![wire_sample(&sideslip_estimator::Sample {
            t_us: 123_456_789,
            steer: 0.1,
            ax: 0.2,
            yaw_rate: Some(0.3),
            ay: Some(0.4),
            speed: Some(20.0),
        })]),
        Codec::Postcard,
    )
    .map_err(|e| e.to_string())?
    .0;
    raw_rate_of_payload(payload, messages).await
}

/// [`raw_zenoh_rate`] with `bytes`-byte payloads.
async fn raw_rate_of(bytes: usize, messages: u64) -> Result<f64, String> {
    raw_rate_of_payload(vec![0x5a; bytes], messages).await
}

async fn raw_rate_of_payload(payload: Vec<u8>, messages: u64) -> Result<f64, String> {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let router =
        zenoh::open(zenoh_config::router(std::slice::from_ref(&endpoint)).map_err(|e| e.to_string())?)
            .await
            .map_err(|e| format!("cannot open a router on {endpoint}: {e}"))?;
    let received = Arc::new(AtomicU64::new(0));
    let subscriber = {
        let received = Arc::clone(&received);
        router
            .declare_subscriber("bench/raw/**")
            .callback(move |sample| {
                std::hint::black_box(sample.payload().len());
                received.fetch_add(1, Ordering::Relaxed);
            })
            .await
            .map_err(|e| format!("cannot subscribe: {e}"))?
    };
    let client =
        zenoh::open(zenoh_config::client(std::slice::from_ref(&endpoint)).map_err(|e| e.to_string())?)
            .await
            .map_err(|e| format!("cannot connect to {endpoint}: {e}"))?;
    let publisher = client
        .declare_publisher("bench/raw/v0")
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| format!("cannot declare a publisher: {e}"))?;
    // Wait until the subscriber is reachable.
    let deadline = Instant::now() + Duration::from_secs(10);
    while received.load(Ordering::Relaxed) == 0 {
        publisher.put(payload.clone()).await.map_err(|e| e.to_string())?;
        if Instant::now() > deadline {
            return Err("the raw-Zenoh subscriber never received a message".into());
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let before = received.load(Ordering::Relaxed);
    let start = Instant::now();
    for _ in 0..messages {
        publisher.put(payload.clone()).await.map_err(|e| e.to_string())?;
    }
    while received.load(Ordering::Relaxed) < before + messages {
        if start.elapsed() > Duration::from_secs(60) {
            return Err("raw-Zenoh messages went missing".into());
        }
        tokio::time::sleep(Duration::from_micros(200)).await;
    }
    let rate = messages as f64 / start.elapsed().as_secs_f64();
    drop(publisher);
    drop(subscriber);
    let _ = client.close().await;
    let _ = router.close().await;
    Ok(rate)
}

/// Latency, put → estimate received, with 100 vehicles at 100 Hz (10,000
/// samples/s); returns the p50, p90, p99, p99.9 and maximum latency in
/// seconds, and the achieved samples/s.
///
/// The 10 ms period is cut into `slots` equal slots and vehicle `v` sends
/// in slot `v % slots`: with 1 slot every vehicle sends at the same instant
/// (a burst of 100 puts), with 10 the fleet's sampling phases are spread
/// over the period at the timer's 1 ms resolution, as independent cars'
/// would be.
async fn latency(
    runs: &[Vec<sideslip_estimator::Sample>],
    seconds: f64,
    workers: Option<usize>,
    slots: u64,
    batching: bool,
) -> Result<([f64; 5], f64), String> {
    const VEHICLES: u64 = 100;
    const PERIOD: Duration = Duration::from_millis(10);
    // Step 0 is an unmeasured warm-up round that creates the vehicles.
    let steps = (seconds * 100.0).ceil() as u64 + 1;
    let rig = Rig::start(workers, batching, None).await?;
    let start = Instant::now();
    // Put instants, ns since start, per vehicle and step.
    let sent: Arc<Vec<AtomicU64>> = Arc::new((0..VEHICLES * steps).map(|_| AtomicU64::new(0)).collect());
    let latencies = Arc::new(std::sync::Mutex::new(Vec::with_capacity(
        (VEHICLES * steps) as usize,
    )));
    let received = Arc::new(AtomicU64::new(0));
    let index_of: std::collections::HashMap<String, u64> = (0..VEHICLES)
        .filter_map(|v| {
            VehicleId::new(format!("bench-v{v}"))
                .ok()
                .map(|id| (rig.keys.estimates(&id), v))
        })
        .collect();
    let subscriber = {
        let (sent, latencies, received) = (Arc::clone(&sent), Arc::clone(&latencies), Arc::clone(&received));
        rig.backend
            .declare_subscriber(rig.keys.all_vehicles(Channel::Estimates))
            .callback(move |sample| {
                let now = start.elapsed().as_nanos() as u64;
                let Some(&v) = index_of.get(sample.key_expr().as_str()) else {
                    return;
                };
                let encoding = sample.encoding().to_string();
                let Ok(batch) =
                    sideslip_proto::decode::<EstimateBatch>(&sample.payload().to_bytes(), &encoding)
                else {
                    return;
                };
                let Ok(mut latencies) = latencies.lock() else {
                    return;
                };
                for estimate in &batch.estimates {
                    let step = (estimate.t_us / 10_000) as u64;
                    if let Some(put) = sent.get((v * steps + step) as usize) {
                        let put = put.load(Ordering::Relaxed);
                        if put > 0 {
                            latencies.push(now.saturating_sub(put) as f64 * 1e-9);
                        }
                    }
                    received.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| format!("cannot subscribe: {e}"))?
    };
    let publishers = declare_publishers(&rig, VEHICLES).await?;
    for (v, publisher) in publishers.iter().enumerate() {
        put_sample(publisher, runs, v as u64, 0).await?;
    }
    let deadline = Instant::now() + Duration::from_secs(WARM_UP_TIMEOUT_S);
    while received.load(Ordering::Relaxed) < VEHICLES && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let slots = slots.clamp(1, VEHICLES);
    let mut ticker = tokio::time::interval(PERIOD / slots as u32);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let paced = Instant::now();
    for tick in slots..steps * slots {
        ticker.tick().await;
        let (step, slot) = (tick / slots, (tick % slots) as usize);
        for (v, publisher) in publishers.iter().enumerate().skip(slot).step_by(slots as usize) {
            sent[(v as u64 * steps + step) as usize]
                .store(start.elapsed().as_nanos().max(1) as u64, Ordering::Relaxed);
            put_sample(publisher, runs, v as u64, step).await?;
        }
    }
    let measured = VEHICLES * (steps - 1);
    let rate = measured as f64 / paced.elapsed().as_secs_f64();
    let deadline = Instant::now() + Duration::from_secs(10);
    while received.load(Ordering::Relaxed) < VEHICLES * steps && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    drop(subscriber);
    drop(publishers);
    rig.stop().await?;
    let mut latencies = latencies
        .lock()
        .map_err(|_| "latency lock poisoned".to_string())?
        .clone();
    if latencies.len() as u64 != measured {
        return Err(format!("{} of {measured} estimates arrived", latencies.len()));
    }
    latencies.sort_by(f64::total_cmp);
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    Ok(([at(0.50), at(0.90), at(0.99), at(0.999), at(1.0)], rate))
}

/// Reference for the latency: the same fleet pacing through a bare Zenoh
/// router, a gateway client session publishing 1-sample-sized payloads on
/// 100 keys and a backend client session subscribing to them, that is the
/// service's two hops without the service. Returns the same quantiles.
async fn raw_zenoh_latency(seconds: f64, slots: u64, batching: bool) -> Result<[f64; 5], String> {
    const VEHICLES: u64 = 100;
    const PERIOD: Duration = Duration::from_millis(10);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let mut config = zenoh_config::router(std::slice::from_ref(&endpoint)).map_err(|e| e.to_string())?;
    zenoh_config::set_batching(&mut config, batching).map_err(|e| e.to_string())?;
    let router = zenoh::open(config)
        .await
        .map_err(|e| format!("cannot open a router on {endpoint}: {e}"))?;
    let (gateway, backend) = (
        connect(&endpoint, batching).await?,
        connect(&endpoint, batching).await?,
    );
    let start = Instant::now();
    let latencies = Arc::new(std::sync::Mutex::new(Vec::new()));
    let subscriber = {
        let latencies = Arc::clone(&latencies);
        backend
            .declare_subscriber("bench/raw/*")
            .callback(move |sample| {
                let now = start.elapsed().as_nanos() as u64;
                let bytes = sample.payload().to_bytes();
                let Some(sent) = bytes.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()) else {
                    return;
                };
                let sent = u64::from_le_bytes(sent);
                if let Ok(mut latencies) = latencies.lock() {
                    latencies.push(now.saturating_sub(sent) as f64 * 1e-9);
                }
            })
            .await
            .map_err(|e| format!("cannot subscribe: {e}"))?
    };
    let mut publishers = Vec::new();
    for v in 0..VEHICLES {
        publishers.push(
            gateway
                .declare_publisher(format!("bench/raw/v{v}"))
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(|e| format!("cannot declare a publisher: {e}"))?,
        );
    }
    // The size of a 1-sample SampleBatch in postcard, the send time first.
    let size = encode_with(
        &SampleBatch::new(vec![wire_sample(&sideslip_estimator::Sample {
            t_us: 0,
            steer: 0.0,
            ax: 0.0,
            yaw_rate: Some(0.0),
            ay: Some(0.0),
            speed: Some(0.0),
        })]),
        Codec::Postcard,
    )
    .map_err(|e| e.to_string())?
    .0
    .len()
    .max(8);
    // Warm-up until the subscriber is reachable, then clear.
    let deadline = Instant::now() + Duration::from_secs(10);
    while latencies.lock().map_or(0, |l| l.len()) == 0 {
        publishers[0]
            .put(vec![0u8; size])
            .await
            .map_err(|e| e.to_string())?;
        if Instant::now() > deadline {
            return Err("the raw-Zenoh subscriber never received a message".into());
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    if let Ok(mut l) = latencies.lock() {
        l.clear();
    }
    let steps = (seconds * 100.0).ceil() as u64;
    let slots = slots.clamp(1, VEHICLES);
    let mut ticker = tokio::time::interval(PERIOD / slots as u32);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    for tick in 0..steps * slots {
        ticker.tick().await;
        let slot = (tick % slots) as usize;
        for publisher in publishers.iter().skip(slot).step_by(slots as usize) {
            let mut payload = vec![0u8; size];
            payload[..8].copy_from_slice(&(start.elapsed().as_nanos() as u64).to_le_bytes());
            publisher
                .put(payload)
                .await
                .map_err(|e| format!("cannot publish: {e}"))?;
        }
    }
    let expected = (VEHICLES * steps) as usize;
    let deadline = Instant::now() + Duration::from_secs(10);
    while latencies.lock().map_or(0, |l| l.len()) < expected && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    drop(subscriber);
    drop(publishers);
    let _ = gateway.close().await;
    let _ = backend.close().await;
    let _ = router.close().await;
    let mut latencies = latencies
        .lock()
        .map_err(|_| "latency lock poisoned".to_string())?
        .clone();
    if latencies.len() < expected {
        return Err(format!(
            "raw Zenoh: {} of {expected} messages arrived",
            latencies.len()
        ));
    }
    latencies.sort_by(f64::total_cmp);
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    Ok([at(0.50), at(0.90), at(0.99), at(0.999), at(1.0)])
}

/// A client session connected to `endpoint`, with Zenoh's batching on or off.
async fn connect(endpoint: &str, batching: bool) -> Result<zenoh::Session, String> {
    connect_secure(endpoint, batching, &TlsConfig::default()).await
}

/// A client session connected to `endpoint` with `tls`.
async fn connect_secure(endpoint: &str, batching: bool, tls: &TlsConfig) -> Result<zenoh::Session, String> {
    let mut config = zenoh_config::client(&[endpoint.to_owned()]).map_err(|e| e.to_string())?;
    zenoh_config::set_batching(&mut config, batching).map_err(|e| e.to_string())?;
    zenoh_config::secure(&mut config, tls, None, None, false).map_err(|e| e.to_string())?;
    zenoh::open(config)
        .await
        .map_err(|e| format!("cannot connect to {endpoint}: {e}"))
}

/// The service's TLS with the throwaway files.
fn server_tls(pki: &Pki) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: Some(pki.ca.clone()),
        certificate: Some(pki.server.certificate.clone()),
        private_key: Some(pki.server.private_key.clone()),
        ..TlsConfig::default()
    }
}

/// A client's TLS with the throwaway CA.
fn client_tls(pki: &Pki) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: Some(pki.ca.clone()),
        ..TlsConfig::default()
    }
}

/// A throwaway CA and certificates in a temporary directory, removed on
/// drop.
struct ThrowawayPki {
    files: Pki,
    dir: PathBuf,
}

impl ThrowawayPki {
    fn new() -> Result<Self, String> {
        let dir = std::env::temp_dir().join(format!("sideslip-bench-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let files = Pki::generate(&dir)?;
        Ok(Self { files, dir })
    }
}

impl Drop for ThrowawayPki {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Puts sample `step` of car `v` alone in one message.
async fn put_sample(
    publisher: &zenoh::pubsub::Publisher<'static>,
    runs: &[Vec<sideslip_estimator::Sample>],
    v: u64,
    step: u64,
) -> Result<(), String> {
    let batch = SampleBatch::new(vec![wire_sample(&sample(runs, v, step))]);
    let (payload, _) = encode_with(&batch, Codec::Postcard).map_err(|e| e.to_string())?;
    publisher
        .put(payload)
        .await
        .map_err(|e| format!("cannot publish: {e}"))
}

/// A database path in the temp directory, removed on drop.
mod tempdir {
    use std::path::PathBuf;

    pub struct TempDb {
        pub path: PathBuf,
    }

    impl TempDb {
        pub fn new(label: &str) -> Result<Self, String> {
            static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let path = std::env::temp_dir().join(format!("sideslip-{label}-{}-{n}.redb", std::process::id()));
            Ok(Self { path })
        }
    }

    impl Drop for TempDb {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}
