//! `sideslip-client replay LOG.csv`: sends a sample log (SPEC §7, many
//! vehicles) to the service, in real time or as fast as possible, with
//! progress and a summary; optionally waits for the estimates and writes
//! them as an estimate log. With `--fleet` the samples go through the
//! [`FleetPublisher`]: grouped by shard per tick on the shard keys, as a
//! gateway for many vehicles sends them (`docs/PROTOCOL.md`, shard keys).

use std::collections::{BTreeMap, HashSet};
use std::fs::File;
use std::io::{BufReader, BufWriter, IsTerminal, Write};
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Args;
use serde::Serialize;
use sideslip_client::proto::csvlog::{EstimateLogWriter, SampleLogReader};
use sideslip_client::proto::RejectReason;
use sideslip_client::replay::{group_by_vehicle, plan, wait_before, ReplayPlan};
use sideslip_client::{
    Client, Estimate, EstimateBatch, Event, EventKind, FleetEvents, FleetOptions, FleetPublisher,
    FleetSubscriber, FleetSubscriberOptions, GatewayId, Subscription, VehicleId,
};
use tokio::sync::watch;

use crate::failure::Failure;

/// CSV errors printed before the rest are only counted.
const ERRORS_SHOWN: usize = 10;
/// The largest batch the service accepts by default.
const MAX_BATCH: usize = 10_000;

/// Arguments of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The sample log (CSV: vehicle_id,t,steer,ax,yaw_rate,ay,speed[,true_…]).
    #[arg(value_name = "LOG.csv")]
    pub log: PathBuf,
    /// Send each batch when its last sample is due, by the sample times
    /// across all vehicles (the default).
    #[arg(long, conflicts_with = "fast")]
    pub realtime: bool,
    /// Send as fast as the service takes the samples.
    #[arg(long)]
    pub fast: bool,
    /// Samples per batch (per vehicle), 1 to 10000.
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = parse_batch)]
    pub batch: usize,
    /// Replay only the first N vehicles of the log (by first appearance).
    #[arg(long, value_name = "N")]
    pub vehicles_limit: Option<usize>,
    /// Subscribe to the estimates first and report how many came back; waits
    /// until every sample is answered or --timeout passes without news.
    #[arg(long)]
    pub wait_estimates: bool,
    /// Write the estimates that came back as an estimate log (implies
    /// --wait-estimates).
    #[arg(long, value_name = "EST.csv")]
    pub output: Option<PathBuf>,
    /// Send as a fleet gateway: every vehicle's batches grouped by shard
    /// into one fleet batch per shard per tick, on the shard keys (and
    /// estimates, with --wait-estimates, from the shard keys).
    #[arg(long)]
    pub fleet: bool,
    /// With --fleet: the tick, milliseconds; every shard's buffer goes out at least this often.
    #[arg(long, value_name = "MS", default_value_t = 10, requires = "fleet", value_parser = parse_period_ms)]
    pub period_ms: u64,
    /// With --fleet: a shard's buffer goes out as soon as it holds N samples (1 to 10000).
    #[arg(long, value_name = "N", default_value_t = 1000, requires = "fleet", value_parser = parse_batch)]
    pub max_samples: usize,
    /// With --fleet: the deployment's number of shards (the service's).
    #[arg(long, value_name = "S", default_value_t = sideslip_client::DEFAULT_SHARD_COUNT, requires = "fleet",
          value_parser = clap::value_parser!(u32).range(1..))]
    pub shard_count: u32,
    /// With --fleet: the gateway's id (its identity in the fleet file and the
    /// access-control rules): put on its own shard keys
    /// PREFIX/v1/shards/{s}/samples/ID instead of PREFIX/v1/shards/{s}/samples;
    /// a deployment with access control and a service given the fleet file
    /// take a gateway's batches only there.
    #[arg(long, value_name = "ID", requires = "fleet", value_parser = parse_gateway)]
    pub gateway: Option<GatewayId>,
}

fn parse_gateway(text: &str) -> Result<GatewayId, String> {
    GatewayId::new(text).map_err(|e| e.to_string())
}

fn parse_period_ms(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(ms) if (1..=60_000).contains(&ms) => Ok(ms),
        _ => Err(format!("`{text}`: give a tick from 1 to 60000 ms")),
    }
}

fn parse_batch(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(n) if (1..=MAX_BATCH).contains(&n) => Ok(n),
        _ => Err(format!("`{text}`: give a batch size from 1 to {MAX_BATCH}")),
    }
}

/// What a replay did, printed at the end.
#[derive(Debug, Default, Serialize)]
struct Summary {
    samples_sent: u64,
    batches_sent: u64,
    vehicles: usize,
    seconds: f64,
    samples_per_second: f64,
    rows_skipped: u64,
    samples_over_vehicle_limit: usize,
    interrupted: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    returned: Option<Returned>,
}

/// What came back, with --wait-estimates.
#[derive(Debug, Default, Serialize)]
struct Returned {
    estimates: u64,
    samples_rejected: u64,
    rejected_by_reason: BTreeMap<String, u64>,
    batches_rejected: u64,
    decode_errors: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    output: Option<PathBuf>,
}

/// Runs `replay`.
pub async fn run(client: &Client, args: ReplayArgs, json: bool) -> Result<(), Failure> {
    let (plan, rows_skipped, over_limit) = load(&args.log, args.batch, args.vehicles_limit)?;
    if plan.samples == 0 {
        return Err(Failure::Input(format!(
            "{}: no valid sample to replay",
            args.log.display()
        )));
    }
    let realtime = !args.fast;
    let wait = args.wait_estimates || args.output.is_some();
    if args.fleet {
        check_shard_count(client, args.shard_count).await?;
    }
    let fleet = match args.fleet {
        true => Some(FleetOptions {
            shard_count: args.shard_count,
            period: Duration::from_millis(args.period_ms),
            max_samples: args.max_samples,
            gateway: args.gateway.clone(),
            ..FleetOptions::default()
        }),
        false => None,
    };
    eprintln!(
        "sideslip-client: replaying {} samples of {} vehicles from {} ({}, batches of {}{})",
        plan.samples,
        plan.vehicles,
        args.log.display(),
        if realtime { "real time" } else { "fast" },
        args.batch,
        match &fleet {
            Some(f) => format!(
                " per vehicle, grouped into {} shards every {} ms, at most {} samples a put",
                f.shard_count, args.period_ms, f.max_samples
            ),
            None => String::new(),
        }
    );

    let collector = match wait {
        true => Some(Collector::start(client, &plan, args.output.as_deref(), fleet.as_ref()).await?),
        false => None,
    };

    let mut summary = Summary {
        vehicles: plan.vehicles,
        rows_skipped,
        samples_over_vehicle_limit: over_limit,
        ..Summary::default()
    };
    let started = Instant::now();
    let interrupted = tokio::signal::ctrl_c();
    tokio::pin!(interrupted);
    let sending = send(client, &plan, realtime, fleet, started, &mut summary);
    tokio::select! {
        sent = sending => sent?,
        _ = &mut interrupted => summary.interrupted = true,
    }
    summary.seconds = started.elapsed().as_secs_f64();
    summary.samples_per_second = summary.samples_sent as f64 / summary.seconds.max(1e-9);
    if let Some(collector) = collector {
        let timeout = client.client_config().query_timeout;
        let returned = tokio::select! {
            r = collector.finish(summary.samples_sent, timeout) => r?,
            _ = &mut interrupted => { summary.interrupted = true; Returned::default() }
        };
        summary.returned = Some(Returned {
            output: args.output.clone(),
            ..returned
        });
    }
    print_summary(&summary, json);
    if summary.interrupted {
        return Err(Failure::Interrupted);
    }
    Ok(())
}

/// Refuses a `--shard-count` other than the service's (every vehicle would
/// be rejected as `wrong_shard`); with no shard map answered (a service
/// without shard keys, or none running) it warns and goes on.
async fn check_shard_count(client: &Client, count: u32) -> Result<(), Failure> {
    match client.shard_maps().await {
        Ok(maps) => match maps.iter().find(|m| m.count != count) {
            Some(other) => Err(Failure::Input(format!(
                "instance {} divides the fleet into {} shards but --shard-count is {count}: \
                 give --shard-count {} (every vehicle would be rejected as wrong_shard)",
                other.instance, other.count, other.count
            ))),
            None => Ok(()),
        },
        Err(e) if e.is_unreachable() => {
            eprintln!("sideslip-client: no shard map answered ({e}); going on with --shard-count {count}");
            Ok(())
        }
        Err(e) => Err(e.into()),
    }
}

/// Reads and plans the log; returns the plan, the rows skipped as invalid
/// and the samples over the vehicle limit.
fn load(
    path: &Path,
    batch: usize,
    vehicles_limit: Option<usize>,
) -> Result<(ReplayPlan, u64, usize), Failure> {
    let file =
        File::open(path).map_err(|e| Failure::Input(format!("cannot open {}: {e}", path.display())))?;
    let reader = SampleLogReader::new(BufReader::new(file))
        .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))?;
    let mut skipped = 0u64;
    let records = reader.filter_map(|row| match row {
        Ok(record) => Some(record),
        Err(e) => {
            skipped += 1;
            if skipped as usize <= ERRORS_SHOWN {
                eprintln!("sideslip-client: {}: skipping {e}", path.display());
            }
            None
        }
    });
    let grouped = group_by_vehicle(records, vehicles_limit);
    if skipped as usize > ERRORS_SHOWN {
        eprintln!(
            "sideslip-client: {}: {} more invalid rows skipped",
            path.display(),
            skipped as usize - ERRORS_SHOWN
        );
    }
    let batch = NonZeroUsize::new(batch).unwrap_or(NonZeroUsize::MIN);
    Ok((plan(grouped.vehicles, batch), skipped, grouped.samples_over_limit))
}

/// Publishes every batch of the plan, pacing in real time if asked, and
/// shows progress on stderr: one put per batch, or with `fleet` through a
/// [`FleetPublisher`] (closed at the end, so that nothing stays buffered;
/// `batches_sent` then counts its fleet batches).
async fn send(
    client: &Client,
    plan: &ReplayPlan,
    realtime: bool,
    fleet: Option<FleetOptions>,
    started: Instant,
    summary: &mut Summary,
) -> Result<(), Failure> {
    let fleet = match fleet {
        Some(options) => Some(FleetPublisher::new(client, options).await?),
        None => None,
    };
    let mut progress = Progress::new(plan.samples as u64);
    for batch in &plan.batches {
        if realtime {
            let delay = wait_before(batch.due_us, plan.start_us, started.elapsed());
            if !delay.is_zero() {
                tokio::time::sleep(delay).await;
            }
        }
        match &fleet {
            Some(publisher) => publisher.add(&batch.vehicle, &batch.samples).await?,
            None => {
                client.publish(&batch.vehicle, &batch.samples).await?;
                summary.batches_sent += 1;
            }
        }
        summary.samples_sent += batch.samples.len() as u64;
        progress.update(summary.samples_sent, started);
    }
    if let Some(publisher) = fleet {
        summary.batches_sent = publisher.close().await?.batches_put;
    }
    progress.done();
    Ok(())
}

/// Progress on stderr, at most once a second.
struct Progress {
    total: u64,
    last: Instant,
    terminal: bool,
    shown: bool,
}

impl Progress {
    fn new(total: u64) -> Self {
        Self {
            total,
            last: Instant::now(),
            terminal: std::io::stderr().is_terminal(),
            shown: false,
        }
    }

    fn update(&mut self, sent: u64, started: Instant) {
        if self.last.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last = Instant::now();
        let secs = started.elapsed().as_secs_f64().max(1e-9);
        let line = format!(
            "sent {sent}/{} samples ({:.0}%), {:.0} samples/s",
            self.total,
            100.0 * sent as f64 / self.total.max(1) as f64,
            sent as f64 / secs
        );
        let mut err = std::io::stderr().lock();
        let _ = if self.terminal {
            write!(err, "\r{line}   ")
        } else {
            writeln!(err, "{line}")
        };
        let _ = err.flush();
        self.shown = true;
    }

    fn done(&mut self) {
        if self.terminal && self.shown {
            eprintln!();
        }
    }
}

/// Counts (and writes) what comes back for the replayed vehicles, in a
/// task of its own so that estimates are drained while samples are sent.
struct Collector {
    /// The number of samples sent, once sending is over.
    sent: watch::Sender<Option<(u64, Duration)>>,
    task: tokio::task::JoinHandle<Result<Returned, Failure>>,
}

impl Collector {
    async fn start(
        client: &Client,
        plan: &ReplayPlan,
        output: Option<&Path>,
        fleet: Option<&FleetOptions>,
    ) -> Result<Collector, Failure> {
        let streams = match fleet {
            None => Streams::Vehicles {
                estimates: client.subscribe_estimates(None).await?,
                events: client.subscribe_events(None).await?,
            },
            Some(options) => {
                let follow = FleetSubscriberOptions {
                    shard_count: Some(options.shard_count),
                    ..FleetSubscriberOptions::default()
                };
                Streams::Fleet {
                    estimates: FleetSubscriber::new(client, follow).await?,
                    events: FleetEvents::new(client).await?,
                }
            }
        };
        let writer = match output {
            Some(path) => {
                let file = File::create(path)
                    .map_err(|e| Failure::Input(format!("cannot create {}: {e}", path.display())))?;
                let writer = EstimateLogWriter::new(BufWriter::new(file))
                    .map_err(|e| Failure::Input(format!("cannot write {}: {e}", path.display())))?;
                Some((path.to_owned(), writer))
            }
            None => None,
        };
        let vehicles: Arc<HashSet<VehicleId>> =
            Arc::new(plan.batches.iter().map(|b| b.vehicle.clone()).collect());
        let (sent, sent_rx) = watch::channel(None);
        let task = tokio::spawn(collect(streams, vehicles, writer, sent_rx));
        Ok(Collector { sent, task })
    }

    /// Tells the collector that `sent` samples went out and waits until all
    /// are answered or `idle` passes without an estimate or event.
    async fn finish(self, sent: u64, idle: Duration) -> Result<Returned, Failure> {
        let _ = self.sent.send(Some((sent, idle)));
        match self.task.await {
            Ok(result) => result,
            Err(e) => Err(Failure::Input(format!("the estimate collector failed: {e}"))),
        }
    }
}

/// Where the estimates and events come from: the per-vehicle keys, or the
/// shard keys with --fleet.
enum Streams {
    Vehicles {
        estimates: Subscription<EstimateBatch>,
        events: Subscription<Event>,
    },
    Fleet {
        estimates: FleetSubscriber,
        events: FleetEvents,
    },
}

impl Streams {
    async fn estimates(&self) -> Option<sideslip_client::Result<(VehicleId, Vec<Estimate>)>> {
        match self {
            Streams::Vehicles { estimates, .. } => {
                Some(estimates.recv().await?.map(|(id, batch)| (id, batch.estimates)))
            }
            Streams::Fleet { estimates, .. } => estimates.recv().await,
        }
    }

    async fn events(&self) -> Option<sideslip_client::Result<(VehicleId, Event)>> {
        match self {
            Streams::Vehicles { events, .. } => events.recv().await,
            Streams::Fleet { events, .. } => events.recv().await,
        }
    }
}

async fn collect(
    streams: Streams,
    vehicles: Arc<HashSet<VehicleId>>,
    mut writer: Option<(PathBuf, EstimateLogWriter<BufWriter<File>>)>,
    mut sent_rx: watch::Receiver<Option<(u64, Duration)>>,
) -> Result<Returned, Failure> {
    let mut returned = Returned::default();
    let write_failed =
        |path: &Path, e: std::io::Error| Failure::Input(format!("cannot write {}: {e}", path.display()));
    loop {
        let target = *sent_rx.borrow();
        if let Some((sent, _)) = target {
            if returned.estimates + returned.samples_rejected >= sent {
                break;
            }
        }
        // Idle timeout only once sending is over; restarts with each message.
        let idle = target.map_or(Duration::MAX, |(_, idle)| idle);
        tokio::select! {
            received = streams.estimates() => match received {
                None => break,
                Some(Err(e)) => {
                    returned.decode_errors += 1;
                    tracing::warn!("skipping an estimate batch: {e}");
                }
                Some(Ok((id, estimates))) if vehicles.contains(&id) => {
                    returned.estimates += estimates.len() as u64;
                    if let Some((path, w)) = writer.as_mut() {
                        for e in &estimates {
                            w.write(&id, e).map_err(|err| write_failed(path, err))?;
                        }
                    }
                }
                Some(Ok(_)) => {}
            },
            received = streams.events() => match received {
                None => break,
                Some(Err(e)) => {
                    returned.decode_errors += 1;
                    tracing::warn!("skipping an event: {e}");
                }
                Some(Ok((id, event))) if vehicles.contains(&id) => {
                    if let EventKind::SampleRejected { reason } = event.kind {
                        count_rejection(&mut returned, reason, event.t_us);
                    }
                }
                Some(Ok(_)) => {}
            },
            changed = sent_rx.changed() => {
                if changed.is_err() {
                    break;
                }
            }
            _ = tokio::time::sleep(idle), if target.is_some() => break,
        }
    }
    if let Some((path, w)) = writer {
        w.into_inner().map_err(|e| write_failed(&path, e))?;
    }
    Ok(returned)
}

/// Counts a rejection: one tied to a sample (`t_us` set) is one sample; a
/// whole-batch rejection (decode failure) has no sample time.
fn count_rejection(returned: &mut Returned, reason: RejectReason, t_us: Option<i64>) {
    match t_us {
        Some(_) => {
            returned.samples_rejected += 1;
            *returned.rejected_by_reason.entry(reason.to_string()).or_default() += 1;
        }
        None => returned.batches_rejected += 1,
    }
}

fn print_summary(summary: &Summary, json: bool) {
    if json {
        crate::output::print_json_line(summary);
        return;
    }
    println!(
        "{} {} samples in {} batches of {} vehicles in {:.2} s ({:.0} samples/s)",
        if summary.interrupted {
            "interrupted after"
        } else {
            "sent"
        },
        summary.samples_sent,
        summary.batches_sent,
        summary.vehicles,
        summary.seconds,
        summary.samples_per_second
    );
    if summary.rows_skipped > 0 {
        println!("skipped {} invalid rows of the log", summary.rows_skipped);
    }
    if summary.samples_over_vehicle_limit > 0 {
        println!(
            "left out {} samples of vehicles over --vehicles-limit",
            summary.samples_over_vehicle_limit
        );
    }
    if let Some(r) = &summary.returned {
        let reasons: Vec<String> = r
            .rejected_by_reason
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        println!(
            "estimates received: {} of {} samples sent; {} samples rejected{}",
            r.estimates,
            summary.samples_sent,
            r.samples_rejected,
            if reasons.is_empty() {
                String::new()
            } else {
                format!(" ({})", reasons.join(", "))
            }
        );
        if r.batches_rejected > 0 {
            println!(
                "{} whole batches rejected (see `watch --events`)",
                r.batches_rejected
            );
        }
        if r.decode_errors > 0 {
            println!("{} messages could not be decoded", r.decode_errors);
        }
        if let Some(path) = &r.output {
            println!("estimates written to {}", path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_size_is_bounded() {
        assert_eq!(parse_batch("1"), Ok(1));
        assert_eq!(parse_batch("10000"), Ok(10_000));
        assert!(parse_batch("0").is_err());
        assert!(parse_batch("10001").is_err());
        assert!(parse_batch("ten").is_err());
    }

    #[test]
    fn rejections_count_samples_and_whole_batches_apart() {
        let mut returned = Returned::default();
        count_rejection(&mut returned, RejectReason::OutOfOrder, Some(10));
        count_rejection(&mut returned, RejectReason::OutOfOrder, Some(20));
        count_rejection(&mut returned, RejectReason::MalformedPayload, None);
        assert_eq!(returned.samples_rejected, 2);
        assert_eq!(returned.batches_rejected, 1);
        assert_eq!(returned.rejected_by_reason.get("out_of_order"), Some(&2));
    }

    #[test]
    fn load_groups_the_log_and_skips_bad_rows() {
        let dir = std::env::temp_dir().join(format!("sideslip-client-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("log.csv");
        std::fs::write(
            &path,
            "vehicle_id,t,steer,ax,yaw_rate,ay,speed\n\
             car-a,0.0,0,0,,,20\n\
             car-b,0.0,0,0,,,20\n\
             car-a,0.01,abc,0,,,20\n\
             car-a,0.02,0,0,,,20\n\
             car-c,0.0,0,0,,,20\n",
        )
        .expect("write log");
        let (plan, skipped, over) = load(&path, 10, Some(2)).expect("loads");
        assert_eq!(skipped, 1);
        assert_eq!(over, 1);
        assert_eq!((plan.vehicles, plan.samples), (2, 3));
        let missing = load(&dir.join("missing.csv"), 10, None).unwrap_err();
        assert!(missing.to_string().contains("cannot open"), "{missing}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
