//! `sideslip demo`: the embedded service, a simulated fleet that publishes
//! over Zenoh in real time, a live summary and a closing table.
//!
//! The fleet is `--vehicles` cars, each driving one of four manoeuvres (double
//! lane change, slalom at 40 km/h, constant radius, step steer) on a dry road with its own
//! contaminated sensor noise (SPEC §5). Every car publishes one sample per
//! period on `{prefix}/v1/vehicles/{id}/samples` from a Zenoh client session,
//! exactly as a vehicle or a gateway would; the service estimates; the demo
//! subscribes to `{prefix}/v1/vehicles/*/estimates`, measures the latency from
//! put to estimate received and compares every β against the simulator's
//! truth. Ctrl-C stops the fleet early and still prints the table.
//!
//! | module | role |
//! |---|---|
//! | [`fleet`] | the simulated cars and their truth |
//! | [`tally`] | estimates received, latency and errors; the tables |
//! | this file | the options, the service, the session and the publishing loop |

mod fleet;
mod tally;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args as ClapArgs;
use sideslip_convert::wire_sample_from_sim;
use sideslip_proto::{encode_with, Channel, Codec, EstimateBatch, Keys, Prefix, SampleBatch, VehicleId};
use sideslip_service::serve::{ServeConfig, Server};
use sideslip_service::zenoh_config;
use zenoh::bytes::Encoding;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::Session;

use super::free_port;
use fleet::Fleet;
use tally::Tally;

/// Options of `sideslip demo`.
#[derive(ClapArgs, Debug)]
pub struct Args {
    /// Number of simulated vehicles.
    #[arg(long, default_value_t = 100)]
    pub vehicles: usize,
    /// Samples per second per vehicle (must divide 1,000,000).
    #[arg(long, default_value_t = 100)]
    pub rate: u32,
    /// Length of the drive in seconds.
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Endpoint of the embedded router (a free loopback port is chosen when
    /// omitted, so the demo never collides with a running service).
    #[arg(long)]
    pub listen: Option<String>,
    /// Filter kind for every vehicle (default: the service default, imcc-aickf).
    #[arg(long)]
    pub filter: Option<String>,
    /// Sensor noise: gaussian, contaminated, student-t, impulsive or wheel-slip.
    #[arg(long, default_value = "contaminated")]
    pub noise: String,
    /// Base seed of the fleet's sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads of the service (default: the cores).
    #[arg(long)]
    pub workers: Option<usize>,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    if args.vehicles == 0 {
        return Err("--vehicles must be at least 1".into());
    }
    if args.rate == 0 || 1_000_000 % args.rate != 0 {
        return Err(format!(
            "--rate {} must divide 1,000,000 (e.g. 50, 100, 200)",
            args.rate
        ));
    }
    if !(args.duration > 0.0 && args.duration <= 3600.0) {
        return Err("--duration must be between 0 and 3600 s".into());
    }
    let fleet = Fleet::simulate(args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    runtime.block_on(drive(args, fleet))
}

/// Starts the service, drives the fleet through it and prints the tables.
async fn drive(args: &Args, fleet: Fleet) -> Result<(), String> {
    let listen = match &args.listen {
        Some(endpoint) => endpoint.clone(),
        None => format!("tcp/127.0.0.1:{}", free_port()?),
    };
    let db = std::env::temp_dir().join(format!("sideslip-demo-{}.redb", std::process::id()));
    let _cleanup = RemoveOnDrop(db.clone());
    eprintln!(
        "sideslip demo: {} vehicles at {} Hz for {:.0} s, service on {listen}",
        args.vehicles, args.rate, args.duration
    );
    let server = start_service(args, &listen, db).await?;
    let session =
        zenoh::open(zenoh_config::client(std::slice::from_ref(&listen)).map_err(|e| e.to_string())?)
            .await
            .map_err(|e| format!("cannot connect to the embedded service on {listen}: {e}"))?;
    let keys = Keys::new(Prefix::default());
    let ids: Vec<VehicleId> = fleet
        .runs
        .iter()
        .map(|r| VehicleId::new(r.vehicle_id.clone()).map_err(|e| e.to_string()))
        .collect::<Result<_, _>>()?;
    let fleet = Arc::new(fleet);
    let tally = Arc::new(Tally::new(&fleet));
    let start = Instant::now();
    let subscriber = subscribe(&session, &keys, &ids, &fleet, &tally, start).await?;
    let publishers = declare_publishers(&session, &keys, &ids).await?;
    let sent = publish(&fleet, &tally, &publishers, start).await?;
    let drive_seconds = start.elapsed().as_secs_f64();

    // Let the last estimates arrive: wait until every sample is answered,
    // or two seconds pass.
    let deadline = Instant::now() + Duration::from_secs(2);
    while tally.received.load(Ordering::Relaxed) < sent && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    drop(subscriber);
    let status = server.status();
    server
        .shutdown()
        .await
        .map_err(|e| format!("service shutdown failed: {e}"))?;
    let _ = session.close().await;

    let rejects = status.counters.values().sum::<u64>();
    print!("{}", tally.summary(args.vehicles, sent, drive_seconds, rejects)?);
    let missing = sent.saturating_sub(tally.received.load(Ordering::Relaxed));
    if missing > 0 {
        return Err(format!("{missing} estimates did not arrive"));
    }
    Ok(())
}

/// The embedded service on `listen` with its checkpoints in `db`.
async fn start_service(args: &Args, listen: &str, db: PathBuf) -> Result<Server, String> {
    let mut config = ServeConfig {
        listen: vec![listen.to_owned()],
        db,
        ..ServeConfig::default()
    };
    if let Some(workers) = args.workers {
        config.workers = workers;
    }
    if let Some(kind) = &args.filter {
        config.filter.kind = Some(kind.parse().map_err(|e| format!("--filter: {e}"))?);
    }
    Server::start(config)
        .await
        .map_err(|e| format!("cannot start the service: {e}"))
}

/// Subscribes to every vehicle's estimates and books them into `tally`.
async fn subscribe(
    session: &Session,
    keys: &Keys,
    ids: &[VehicleId],
    fleet: &Arc<Fleet>,
    tally: &Arc<Tally>,
    start: Instant,
) -> Result<Subscriber<()>, String> {
    let index_of: HashMap<String, usize> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| (keys.estimates(id), i))
        .collect();
    let fleet = Arc::clone(fleet);
    let tally = Arc::clone(tally);
    session
        .declare_subscriber(keys.all_vehicles(Channel::Estimates))
        .callback(move |sample| {
            let now_ns = start.elapsed().as_nanos() as u64;
            let Some(&car) = index_of.get(sample.key_expr().as_str()) else {
                return;
            };
            let encoding = sample.encoding().to_string();
            match sideslip_proto::decode::<EstimateBatch>(&sample.payload().to_bytes(), &encoding) {
                Ok(batch) => tally.record(&fleet, car, &batch, now_ns),
                Err(_) => {
                    tally.unexpected.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .await
        .map_err(|e| format!("cannot subscribe to estimates: {e}"))
}

/// One samples publisher per vehicle, as each car would declare its own.
async fn declare_publishers(
    session: &Session,
    keys: &Keys,
    ids: &[VehicleId],
) -> Result<Vec<Publisher<'static>>, String> {
    let mut publishers = Vec::with_capacity(ids.len());
    for id in ids {
        publishers.push(
            session
                .declare_publisher(keys.samples(id))
                .congestion_control(CongestionControl::Block)
                .encoding(Encoding::from(Codec::Postcard.encoding_for::<SampleBatch>()))
                .await
                .map_err(|e| format!("cannot declare a publisher: {e}"))?,
        );
    }
    Ok(publishers)
}

/// Publishes every car's samples in real time, one per car per period,
/// printing a live line each second; stops early on Ctrl-C. Returns the
/// samples published.
async fn publish(
    fleet: &Fleet,
    tally: &Tally,
    publishers: &[Publisher<'static>],
    start: Instant,
) -> Result<u64, String> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        tokio::spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                stop.store(true, Ordering::Relaxed);
            }
        });
    }
    let mut ticker = tokio::time::interval(Duration::from_micros(fleet.period_us as u64));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let (mut sent, mut sent_at_report, mut received_at_report) = (0u64, 0u64, 0u64);
    let mut last_report = Instant::now();
    println!(
        "{:>6}  {:>10}  {:>10}  {:>9}  {:>9}  {:>12}",
        "time", "samples/s", "estim./s", "p50 ms", "p99 ms", "fleet β RMSE"
    );
    for step in 0..fleet.steps() {
        if stop.load(Ordering::Relaxed) {
            eprintln!("interrupted: stopping the fleet");
            break;
        }
        ticker.tick().await;
        for (car, publisher) in publishers.iter().enumerate() {
            let Some(sim) = fleet.runs[car].samples.get(step) else {
                continue;
            };
            let batch = SampleBatch::new(vec![wire_sample_from_sim(sim)]);
            let (payload, _) = encode_with(&batch, Codec::Postcard).map_err(|e| e.to_string())?;
            tally.sent_ns[car][step].store(start.elapsed().as_nanos().max(1) as u64, Ordering::Relaxed);
            publisher
                .put(payload)
                .await
                .map_err(|e| format!("cannot publish: {e}"))?;
            sent += 1;
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            let seconds = last_report.elapsed().as_secs_f64();
            let received = tally.received.load(Ordering::Relaxed);
            let (p50, p99, rmse) = tally.window()?;
            println!(
                "{:>5.0}s  {:>10.0}  {:>10.0}  {:>9.3}  {:>9.3}  {:>9.3} mrad",
                start.elapsed().as_secs_f64(),
                (sent - sent_at_report) as f64 / seconds,
                (received - received_at_report) as f64 / seconds,
                p50,
                p99,
                rmse * 1e3
            );
            last_report = Instant::now();
            sent_at_report = sent;
            received_at_report = received;
        }
    }
    Ok(sent)
}

/// Removes the demo's database file when the demo ends.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
