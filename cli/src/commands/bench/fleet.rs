//! `sideslip bench --fleet N`: a fleet on the shard keys (docs/PROTOCOL.md
//! §15), end to end in this process, in one run:
//!
//! - **admission**: N new vehicles, one sample each, put through the Rust
//!   client's [`FleetPublisher`] (grouped by shard per tick); the time from
//!   the first sample to the N-th estimate received by a backend's
//!   [`FleetSubscriber`], and the service's resident memory per vehicle (the
//!   growth of this process's `VmRSS` over the admission, over N: it also
//!   holds the gateway and the backend, so it is an upper bound);
//! - **paced**: every vehicle at `--rate-hz` for `--seconds`, with the
//!   gateway's `--tick-ms` tick: whether the service kept up (every estimate
//!   back, the gateway never behind its schedule by more than a period) and
//!   the put → estimate latency p50, p99, p99.9 (from the gateway's `add` of a
//!   vehicle's sample to the backend's receipt of its estimate, the tick
//!   included);
//! - **flat out**: the same number of rounds put as fast as the gateway
//!   goes: the service's samples/s from the first put to the last estimate;
//! - two **references** for the same fleet: the in-process streaming lanes
//!   ([`Lanes::step`] one round at a time, the same filter) and the raw Zenoh
//!   put → subscriber rate of messages of the same size as the fleet batches.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sideslip_client::{
    Client, ClientConfig, FleetOptions, FleetPublisher, FleetSubscriber, FleetSubscriberOptions, VehicleId,
};
use sideslip_estimator::batch::Lanes;
use sideslip_estimator::TrackerConfig;
use sideslip_proto::{encode_with, shard_of, Codec, FleetSampleBatch, VehicleSamples};
use sideslip_service::serve::{ServeConfig, Server};

use super::{free_port, raw_rate_of, sample, tempdir, Runs};
use sideslip_convert::wire_sample;

/// What `--fleet` runs.
pub struct FleetCase {
    /// Vehicles.
    pub vehicles: u64,
    /// Samples per second per vehicle of the paced phase.
    pub rate_hz: f64,
    /// Seconds of the paced phase.
    pub seconds: f64,
    /// The gateway's tick, ms.
    pub tick_ms: u64,
    /// The deployment's shard count.
    pub shard_count: u32,
    /// Service worker threads (None: the cores).
    pub workers: Option<usize>,
}

/// Vehicles whose `add` calls share one recorded instant (the latency's
/// start): small enough that a group's adds take well under a millisecond.
const ADD_GROUP: u64 = 256;

/// How long the service may take to answer everything put in a phase.
const PHASE_TIMEOUT: Duration = Duration::from_secs(60);

/// The fleet bench's rig: the embedded service, a gateway client with a
/// fleet publisher and a backend client with a fleet subscriber.
struct FleetRig {
    server: Server,
    gateway: Client,
    publisher: FleetPublisher,
    backend: Client,
    received: Arc<Received>,
    listener: tokio::task::JoinHandle<()>,
    _db: tempdir::TempDb,
}

/// What the backend has received: estimates, and the latencies of the
/// phase being timed.
#[derive(Default)]
struct Received {
    estimates: AtomicU64,
    /// Fleet batches the subscriber could not hand out (decode errors).
    errors: AtomicU64,
    /// The instant of each add group of each round, while a phase is timed.
    sent: Mutex<HashMap<(u64, u64), Instant>>,
    latencies: Mutex<Vec<f64>>,
}

/// Runs the fleet bench and returns its report (markdown lines).
pub async fn run(runs: &Runs, case: &FleetCase) -> Result<String, String> {
    let mut report = String::new();
    let period = Duration::from_secs_f64(1.0 / case.rate_hz);
    let rounds = ((case.rate_hz * case.seconds).round() as u64).max(1);
    let _ = writeln!(
        report,
        "\nfleet on shard keys: {} vehicles, {} shards, gateway tick {} ms",
        case.vehicles, case.shard_count, case.tick_ms
    );
    eprintln!("{}", report.trim());

    let rig = FleetRig::start(case).await?;
    let ids: Vec<VehicleId> = (0..case.vehicles)
        .map(|v| VehicleId::new(format!("f{v}")).map_err(|e| e.to_string()))
        .collect::<Result<_, _>>()?;

    // Admission.
    let rss_before = resident_bytes();
    let start = Instant::now();
    rig.put_round(runs, &ids, 0, false).await?;
    rig.wait_for(case.vehicles, PHASE_TIMEOUT).await?;
    let admission = start.elapsed().as_secs_f64();
    let rss_after = resident_bytes();
    let in_memory = rig.vehicles_in_memory().await?;
    let per_vehicle = match (rss_before, rss_after) {
        (Some(b), Some(a)) => format!("{:.0} B", a.saturating_sub(b) as f64 / case.vehicles as f64),
        _ => "— (no /proc/self/status)".to_owned(),
    };
    let line = format!(
        "| admission of {} new vehicles | {admission:.2} s ({:.0} vehicles/s); {in_memory} in memory; resident memory growth {per_vehicle} per vehicle |",
        case.vehicles,
        case.vehicles as f64 / admission
    );
    eprintln!("{line}");
    let _ = writeln!(report, "\n| phase | result |\n|---|---|\n{line}");

    // Paced.
    let cpu_before = thread_cpu();
    let (lag, delivered, seconds) = rig.paced(runs, &ids, rounds, period).await?;
    let cpu = cpu_report(&cpu_before, &thread_cpu(), rounds * case.vehicles);
    let sent = rounds * case.vehicles;
    let mut latencies = std::mem::take(&mut *lock(&rig.received.latencies));
    let [p50, p99, p999] = quantiles(&mut latencies, [0.5, 0.99, 0.999]).map(|q| q * 1e3);
    let kept_up = delivered == sent && lag <= period;
    let line = format!(
        "| paced, {} Hz × {} vehicles = {:.0} samples/s for {:.1} s | {}: {delivered} of {sent} estimates in {seconds:.1} s, gateway at most {:.1} ms behind schedule; put → estimate p50 {p50:.1} ms, p99 {p99:.1} ms, p99.9 {p999:.1} ms |",
        case.rate_hz,
        case.vehicles,
        case.rate_hz * case.vehicles as f64,
        rounds as f64 / case.rate_hz,
        if kept_up { "sustained" } else { "not sustained" },
        lag.as_secs_f64() * 1e3
    );
    eprintln!("{line}");
    let _ = writeln!(report, "{line}");
    let line = format!(
        "| paced: CPU time of this process's threads (service, gateway and backend together) | {cpu} |"
    );
    eprintln!("{line}");
    let _ = writeln!(report, "{line}");

    // Flat out.
    let before = rig.received.estimates.load(Ordering::Relaxed);
    let start = Instant::now();
    for round in rounds + 1..=2 * rounds {
        rig.put_round(runs, &ids, round, false).await?;
    }
    rig.wait_for(before + sent, PHASE_TIMEOUT).await?;
    let flat_out = sent as f64 / start.elapsed().as_secs_f64();
    let lanes = lanes_rate(runs, case.vehicles, rounds)?;
    let line = format!(
        "| flat out, {rounds} rounds | service {flat_out:.0} samples/s; in-process lanes {lanes:.0} samples/s; service / lanes {:.2} |",
        flat_out / lanes
    );
    eprintln!("{line}");
    let _ = writeln!(report, "{line}");
    rig.stop().await?;

    let (message_bytes, per_message) = fleet_batch_size(runs, case)?;
    let raw = raw_rate_of(message_bytes, 200_000).await?;
    let line = format!(
        "| raw Zenoh put → subscriber, {message_bytes}-byte messages (a shard's batch of {per_message:.1} samples) | {raw:.0} messages/s = {:.0} samples/s |",
        raw * per_message
    );
    eprintln!("{line}");
    let _ = writeln!(report, "{line}");
    Ok(report)
}

impl FleetRig {
    async fn start(case: &FleetCase) -> Result<FleetRig, String> {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        let db = tempdir::TempDb::new("bench-fleet")?;
        let mut config = ServeConfig {
            listen: vec![endpoint.clone()],
            db: db.path.clone(),
            shard_count: case.shard_count,
            max_vehicles: (case.vehicles as usize).max(ServeConfig::default().max_vehicles),
            ..ServeConfig::default()
        };
        if let Some(workers) = case.workers {
            config.workers = workers;
        }
        let server = Server::start(config)
            .await
            .map_err(|e| format!("cannot start the service: {e}"))?;
        let client_config = ClientConfig {
            endpoints: vec![endpoint],
            ..ClientConfig::default()
        };
        let connect_client = |what: &'static str| {
            let config = client_config.clone();
            async move {
                Client::connect(config)
                    .await
                    .map_err(|e| format!("the {what} cannot connect: {e}"))
            }
        };
        let gateway = connect_client("gateway").await?;
        let backend = connect_client("backend").await?;
        let publisher = FleetPublisher::new(
            &gateway,
            FleetOptions {
                shard_count: case.shard_count,
                period: Duration::from_millis(case.tick_ms),
                // A small recovery cache: 256 shards × a shard's batch each.
                publisher_cache: 16,
                ..FleetOptions::default()
            },
        )
        .await
        .map_err(|e| e.to_string())?;
        let subscriber = FleetSubscriber::new(
            &backend,
            FleetSubscriberOptions {
                shard_count: Some(case.shard_count),
                ..FleetSubscriberOptions::default()
            },
        )
        .await
        .map_err(|e| e.to_string())?;
        let received = Arc::new(Received::default());
        let listener = tokio::spawn(listen(subscriber, Arc::clone(&received)));
        // A status round trip: the subscriber's declaration has reached the
        // service's router once it returns.
        backend.status().await.map_err(|e| e.to_string())?;
        Ok(FleetRig {
            server,
            gateway,
            publisher,
            backend,
            received,
            listener,
            _db: db,
        })
    }

    /// Adds sample `round` of every vehicle; with `timed`, records the
    /// instant of each add group for the latencies.
    async fn put_round(&self, runs: &Runs, ids: &[VehicleId], round: u64, timed: bool) -> Result<(), String> {
        for (v, id) in ids.iter().enumerate() {
            let v = v as u64;
            if timed && v.is_multiple_of(ADD_GROUP) {
                lock(&self.received.sent).insert((round, v / ADD_GROUP), Instant::now());
            }
            let sample = wire_sample(&sample(runs, v, round));
            self.publisher
                .add(id, &[sample])
                .await
                .map_err(|e| format!("the gateway cannot put: {e}"))?;
        }
        Ok(())
    }

    /// The paced phase: rounds 1..=`rounds` every `period`; returns the
    /// gateway's worst lag behind its schedule, the estimates received and
    /// the phase's seconds.
    async fn paced(
        &self,
        runs: &Runs,
        ids: &[VehicleId],
        rounds: u64,
        period: Duration,
    ) -> Result<(Duration, u64, f64), String> {
        let before = self.received.estimates.load(Ordering::Relaxed);
        let start = Instant::now();
        let mut lag = Duration::ZERO;
        for round in 1..=rounds {
            let due = start + period.mul_f64((round - 1) as f64);
            let now = Instant::now();
            if now < due {
                tokio::time::sleep(due - now).await;
            } else {
                lag = lag.max(now - due);
            }
            self.put_round(runs, ids, round, true).await?;
        }
        let want = before + rounds * ids.len() as u64;
        let _ = self.wait_for(want, PHASE_TIMEOUT).await;
        let delivered = self.received.estimates.load(Ordering::Relaxed) - before;
        lock(&self.received.sent).clear();
        Ok((lag, delivered, start.elapsed().as_secs_f64()))
    }

    /// Waits until `count` estimates in all have arrived.
    async fn wait_for(&self, count: u64, timeout: Duration) -> Result<(), String> {
        let deadline = Instant::now() + timeout;
        loop {
            let got = self.received.estimates.load(Ordering::Relaxed);
            if got >= count {
                return Ok(());
            }
            if Instant::now() > deadline {
                let status = match self.backend.status().await {
                    Ok(status) => status
                        .iter()
                        .map(|s| {
                            format!(
                                "{} samples in, {} estimates out, {} vehicles, rejections {:?}",
                                s.samples_in, s.estimates_out, s.vehicles, s.counters
                            )
                        })
                        .collect::<Vec<_>>()
                        .join("; "),
                    Err(e) => format!("no status: {e}"),
                };
                return Err(format!(
                    "only {got} of {count} estimates arrived within {} s (the service: {status}; the gateway: {:?}; the backend: {} undecodable batches)",
                    timeout.as_secs(),
                    self.publisher.stats(),
                    self.received.errors.load(Ordering::Relaxed)
                ));
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }

    async fn vehicles_in_memory(&self) -> Result<u64, String> {
        let status = self.backend.status().await.map_err(|e| e.to_string())?;
        Ok(status.iter().map(|s| s.vehicles).sum())
    }

    async fn stop(self) -> Result<(), String> {
        let _ = self.publisher.close().await;
        self.listener.abort();
        let _ = self.gateway.close().await;
        let _ = self.backend.close().await;
        self.server
            .shutdown()
            .await
            .map_err(|e| format!("service shutdown failed: {e}"))
    }
}

/// The backend: counts estimates and, for the rounds being timed, records
/// each one's latency from its vehicle's add group.
async fn listen(subscriber: FleetSubscriber, received: Arc<Received>) {
    while let Some(next) = subscriber.recv().await {
        let Ok((vehicle, estimates)) = next else {
            received.errors.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let now = Instant::now();
        received
            .estimates
            .fetch_add(estimates.len() as u64, Ordering::Relaxed);
        let Some(v) = vehicle
            .as_str()
            .strip_prefix('f')
            .and_then(|v| v.parse::<u64>().ok())
        else {
            continue;
        };
        let sent = lock(&received.sent);
        if sent.is_empty() {
            continue;
        }
        let latencies: Vec<f64> = estimates
            .iter()
            .filter_map(|e| {
                let round = (e.t_us / 10_000) as u64;
                sent.get(&(round, v / ADD_GROUP))
            })
            .map(|at| now.duration_since(*at).as_secs_f64())
            .collect();
        drop(sent);
        lock(&received.latencies).extend(latencies);
    }
}

/// At most this many samples are built up front for the in-process
/// reference (about 64 bytes each), so that 100,000 vehicles time a few
/// rounds instead of holding every round in memory.
const REFERENCE_SAMPLES: u64 = 1_000_000;

/// The in-process reference: [`Lanes::step`] one round at a time over the
/// fleet, the default filter, after an untimed first round; samples/s over
/// `rounds` rounds, or fewer when they would exceed [`REFERENCE_SAMPLES`].
fn lanes_rate(runs: &Runs, vehicles: u64, rounds: u64) -> Result<f64, String> {
    let rounds = rounds.min((REFERENCE_SAMPLES / vehicles.max(1)).max(1));
    let configs = vec![TrackerConfig::default(); vehicles as usize];
    let mut lanes = Lanes::new(&configs).map_err(|e| e.to_string())?;
    let mut out = vec![None; lanes.len()];
    let round_of = |k: u64| -> Vec<Option<sideslip_estimator::Sample>> {
        (0..vehicles).map(|v| Some(sample(runs, v, k))).collect()
    };
    lanes.step(&round_of(0), &mut out);
    let inputs: Vec<_> = (1..=rounds).map(round_of).collect();
    let start = Instant::now();
    for samples in &inputs {
        lanes.step(samples, &mut out);
    }
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(&out);
    Ok((rounds * vehicles) as f64 / seconds)
}

/// The postcard size of shard 0's batch of one round (one sample per
/// vehicle), and the samples in it.
fn fleet_batch_size(runs: &Runs, case: &FleetCase) -> Result<(usize, f64), String> {
    let vehicles: Vec<VehicleSamples> = (0..case.vehicles)
        .filter(|v| shard_of(&format!("f{v}"), case.shard_count) == 0)
        .map(|v| VehicleSamples {
            vehicle_id: format!("f{v}"),
            samples: vec![wire_sample(&sample(runs, v, 1))],
        })
        .collect();
    let count = vehicles.len().max(1) as f64;
    let (bytes, _) =
        encode_with(&FleetSampleBatch::new(vehicles), Codec::Postcard).map_err(|e| e.to_string())?;
    Ok((bytes.len(), count))
}

/// The CPU seconds (user + system) of each thread of this process so far,
/// by thread name (Linux `/proc/self/task/*/stat`; empty elsewhere).
fn thread_cpu() -> HashMap<u64, (String, f64)> {
    // The kernel's clock tick: 100 Hz on every Linux this runs on.
    const TICKS_PER_SECOND: f64 = 100.0;
    let mut threads = HashMap::new();
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return threads;
    };
    for task in tasks.flatten() {
        let Ok(tid) = task.file_name().to_string_lossy().parse::<u64>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else {
            continue;
        };
        // `pid (comm) state ...`: comm may hold spaces, so split at the last ')'.
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let name = stat[open + 1..close].to_owned();
        let fields: Vec<&str> = stat[close + 1..].split_whitespace().collect();
        // Fields 14 and 15 of stat (utime, stime) are the 12th and 13th after comm.
        let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(0.0);
        threads.insert(tid, (name, (ticks(11) + ticks(12)) / TICKS_PER_SECOND));
    }
    threads
}

/// The CPU seconds between two [`thread_cpu`] snapshots, in total and by
/// kind of thread (the service's workers and checkpoint writers, Zenoh's
/// runtimes, the Tokio threads of the gateway and the backend), and per
/// sample.
fn cpu_report(
    before: &HashMap<u64, (String, f64)>,
    after: &HashMap<u64, (String, f64)>,
    samples: u64,
) -> String {
    let mut groups: std::collections::BTreeMap<String, f64> = std::collections::BTreeMap::new();
    let mut total = 0.0;
    for (tid, (name, seconds)) in after {
        let spent = seconds - before.get(tid).map_or(0.0, |(_, s)| *s);
        if spent <= 0.0 {
            continue;
        }
        total += spent;
        // `sideslip-worker-0` → `sideslip-worker`, `rx-1` → `rx`.
        let group = name
            .trim_end_matches(|c: char| c.is_ascii_digit())
            .trim_end_matches('-');
        *groups.entry(group.to_owned()).or_default() += spent;
    }
    if total == 0.0 {
        return "— (no /proc/self/task)".to_owned();
    }
    let mut groups: Vec<(String, f64)> = groups.into_iter().collect();
    groups.sort_by(|a, b| b.1.total_cmp(&a.1));
    let parts: Vec<String> = groups.iter().map(|(g, s)| format!("{g} {s:.2} s")).collect();
    format!(
        "{total:.2} s, {:.1} µs per sample: {}",
        total * 1e6 / samples.max(1) as f64,
        parts.join(", ")
    )
}

/// This process's resident memory, bytes (Linux `/proc/self/status`).
fn resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The `qs` quantiles of `values` (sorted in place); NaN when empty.
fn quantiles<const N: usize>(values: &mut [f64], qs: [f64; N]) -> [f64; N] {
    values.sort_by(f64::total_cmp);
    qs.map(|q| {
        if values.is_empty() {
            f64::NAN
        } else {
            values[((values.len() - 1) as f64 * q).round() as usize]
        }
    })
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
