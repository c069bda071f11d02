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

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::free_port;
use clap::Args as ClapArgs;
use sideslip::serve::{ServeConfig, Server};
use sideslip::zenoh_config;
use sideslip_proto::{encode_with, Codec, EstimateBatch, Keys, Prefix, SampleBatch, VehicleId};
use sideslip_sim::{fleet_vehicle, simulate_truth, Manoeuvre, NoiseModel, Road, Run, Scenario, SensorConfig};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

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

/// The four manoeuvres the fleet drives, car `i` driving `MANOEUVRES[i % 4]`.
const MANOEUVRES: [&str; 4] = ["double-lane-change", "slalom", "constant-radius", "step-steer"];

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

/// The simulated fleet: per car its id, manoeuvre and samples with truth.
struct Fleet {
    runs: Vec<Run>,
    manoeuvre_of: Vec<usize>,
    period_us: i64,
}

impl Fleet {
    fn simulate(args: &Args) -> Result<Self, String> {
        let noise: NoiseModel = args.noise.parse().map_err(|e| format!("--noise: {e}"))?;
        let sensors = SensorConfig::new(noise);
        let mut truths = Vec::new();
        for name in MANOEUVRES {
            let mut manoeuvre: Manoeuvre = name.parse().map_err(|e| format!("{e}"))?;
            if name == "slalom" {
                // Within the tyres' grip, as in the experiments.
                manoeuvre = manoeuvre.with_entry_speed(crate::experiments::SLALOM_SPEED);
            }
            let mut scenario = Scenario::new(manoeuvre, Road::Dry);
            scenario.duration_s = args.duration;
            scenario.sample_rate_hz = args.rate;
            scenario.validate().map_err(|e| e.to_string())?;
            truths.push(simulate_truth(&scenario).map_err(|e| e.to_string())?);
        }
        let mut runs = Vec::with_capacity(args.vehicles);
        let mut manoeuvre_of = Vec::with_capacity(args.vehicles);
        for index in 0..args.vehicles {
            let which = index % MANOEUVRES.len();
            let run = fleet_vehicle(&truths[which], &sensors, "demo", args.seed, index as u64)
                .map_err(|e| e.to_string())?;
            runs.push(run);
            manoeuvre_of.push(which);
        }
        Ok(Self {
            runs,
            manoeuvre_of,
            period_us: 1_000_000 / i64::from(args.rate),
        })
    }

    fn steps(&self) -> usize {
        self.runs.iter().map(|r| r.samples.len()).max().unwrap_or(0)
    }
}

/// What the estimates subscriber accumulates, shared with the reporter.
struct Tally {
    /// Per car, per sample index: nanoseconds since the start when it was put
    /// (0 = not yet put).
    sent_ns: Vec<Vec<AtomicU64>>,
    /// Estimates received in total.
    received: AtomicU64,
    /// Estimates that named a sample the demo never sent (must stay 0).
    unexpected: AtomicU64,
    /// Estimates that arrived out of order for their car (must stay 0).
    reordered: AtomicU64,
    inner: Mutex<TallyInner>,
}

#[derive(Default)]
struct TallyInner {
    /// Latencies, put → estimate received, µs, since the last report.
    window_latency_us: Vec<f64>,
    /// Every latency, µs.
    latency_us: Vec<f64>,
    /// Per manoeuvre: Σ (β̂ − β)², Σ (r̂ − r)², Σ (û − u)², count.
    errors: [[f64; 4]; 4],
    /// Per car: the last estimate's sample index.
    last_index: HashMap<usize, i64>,
}

async fn drive(args: &Args, fleet: Fleet) -> Result<(), String> {
    let listen = match &args.listen {
        Some(endpoint) => endpoint.clone(),
        None => format!("tcp/127.0.0.1:{}", free_port()?),
    };
    let db = std::env::temp_dir().join(format!("sideslip-demo-{}.redb", std::process::id()));
    let _cleanup = RemoveOnDrop(db.clone());
    let mut config = ServeConfig {
        listen: vec![listen.clone()],
        db: db.clone(),
        ..ServeConfig::default()
    };
    if let Some(workers) = args.workers {
        config.workers = workers;
    }
    if let Some(kind) = &args.filter {
        config.filter.kind = Some(kind.parse().map_err(|e| format!("--filter: {e}"))?);
    }
    eprintln!(
        "sideslip demo: {} vehicles at {} Hz for {:.0} s, service on {listen}",
        args.vehicles, args.rate, args.duration
    );
    let server = Server::start(config)
        .await
        .map_err(|e| format!("cannot start the service: {e}"))?;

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
    let index_of: HashMap<String, usize> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| (keys.estimates(id), i))
        .collect();

    let fleet = Arc::new(fleet);
    let tally = Arc::new(Tally {
        sent_ns: fleet
            .runs
            .iter()
            .map(|r| (0..r.samples.len()).map(|_| AtomicU64::new(0)).collect())
            .collect(),
        received: AtomicU64::new(0),
        unexpected: AtomicU64::new(0),
        reordered: AtomicU64::new(0),
        inner: Mutex::new(TallyInner::default()),
    });
    let start = Instant::now();
    let subscriber = {
        let fleet = Arc::clone(&fleet);
        let tally = Arc::clone(&tally);
        session
            .declare_subscriber(keys.all_vehicles(sideslip_proto::Channel::Estimates))
            .callback(move |sample| {
                let now_ns = start.elapsed().as_nanos() as u64;
                let Some(&car) = index_of.get(sample.key_expr().as_str()) else {
                    return;
                };
                let encoding = sample.encoding().to_string();
                let Ok(batch) =
                    sideslip_proto::decode::<EstimateBatch>(&sample.payload().to_bytes(), &encoding)
                else {
                    tally.unexpected.fetch_add(1, Ordering::Relaxed);
                    return;
                };
                record(&fleet, &tally, car, &batch, now_ns);
            })
            .await
            .map_err(|e| format!("cannot subscribe to estimates: {e}"))?
    };

    let mut publishers = Vec::with_capacity(ids.len());
    for id in &ids {
        publishers.push(
            session
                .declare_publisher(keys.samples(id))
                .congestion_control(CongestionControl::Block)
                .encoding(Encoding::from(Codec::Postcard.encoding_for::<SampleBatch>()))
                .await
                .map_err(|e| format!("cannot declare a publisher: {e}"))?,
        );
    }

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        tokio::spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                stop.store(true, Ordering::Relaxed);
            }
        });
    }

    let steps = fleet.steps();
    let period = Duration::from_micros(fleet.period_us as u64);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut sent = 0u64;
    let mut last_report = Instant::now();
    let mut sent_at_report = 0u64;
    let mut received_at_report = 0u64;
    println!(
        "{:>6}  {:>10}  {:>10}  {:>9}  {:>9}  {:>12}",
        "time", "samples/s", "estim./s", "p50 ms", "p99 ms", "fleet β RMSE"
    );
    for step in 0..steps {
        if stop.load(Ordering::Relaxed) {
            eprintln!("interrupted: stopping the fleet");
            break;
        }
        ticker.tick().await;
        for (car, publisher) in publishers.iter().enumerate() {
            let Some(sim) = fleet.runs[car].samples.get(step) else {
                continue;
            };
            let batch = SampleBatch::new(vec![sample_to_wire(sim)]);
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
            let (p50, p99, rmse) = {
                let mut inner = tally
                    .inner
                    .lock()
                    .map_err(|_| "tally lock poisoned".to_string())?;
                let mut window = std::mem::take(&mut inner.window_latency_us);
                let p50 = percentile(&mut window, 0.50) / 1000.0;
                let p99 = percentile(&mut window, 0.99) / 1000.0;
                (p50, p99, fleet_rmse(&inner.errors, 0))
            };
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

    let received = tally.received.load(Ordering::Relaxed);
    let inner = tally
        .inner
        .lock()
        .map_err(|_| "tally lock poisoned".to_string())?;
    let mut latency = inner.latency_us.clone();
    println!();
    println!("| | |");
    println!("|---|---|");
    println!("| vehicles | {} |", args.vehicles);
    println!(
        "| samples published | {sent} in {drive_seconds:.1} s ({:.0}/s) |",
        sent as f64 / drive_seconds
    );
    println!(
        "| estimates received | {received} ({} missing) |",
        sent.saturating_sub(received)
    );
    println!(
        "| out of order / unexpected | {} / {} |",
        tally.reordered.load(Ordering::Relaxed),
        tally.unexpected.load(Ordering::Relaxed)
    );
    println!(
        "| latency put → estimate | p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms |",
        percentile(&mut latency, 0.50) / 1000.0,
        percentile(&mut latency, 0.99) / 1000.0,
        percentile(&mut latency, 1.0) / 1000.0
    );
    println!("| service rejects | {} |", status.counters.values().sum::<u64>());
    println!();
    println!("| manoeuvre | β RMSE (mrad) | yaw rate RMSE (mrad/s) | speed RMSE (m/s) | estimates |");
    println!("|---|---|---|---|---|");
    for (which, name) in MANOEUVRES.iter().enumerate() {
        let [beta, yaw, speed, count] = inner.errors[which];
        if count > 0.0 {
            println!(
                "| {name} | {:.3} | {:.3} | {:.4} | {count} |",
                (beta / count).sqrt() * 1e3,
                (yaw / count).sqrt() * 1e3,
                (speed / count).sqrt()
            );
        }
    }
    println!(
        "| fleet | {:.3} | | | {received} |",
        fleet_rmse(&inner.errors, 0) * 1e3
    );
    if sent.saturating_sub(received) > 0 {
        return Err(format!("{} estimates did not arrive", sent - received));
    }
    Ok(())
}

/// Books one estimate batch of `car` into the tally.
fn record(fleet: &Fleet, tally: &Tally, car: usize, batch: &EstimateBatch, now_ns: u64) {
    let Ok(mut inner) = tally.inner.lock() else {
        return;
    };
    let run = &fleet.runs[car];
    let which = fleet.manoeuvre_of[car];
    for estimate in &batch.estimates {
        let index = estimate.t_us / fleet.period_us;
        let Some(truth) = usize::try_from(index).ok().and_then(|i| run.samples.get(i)) else {
            tally.unexpected.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        tally.received.fetch_add(1, Ordering::Relaxed);
        let previous = inner.last_index.insert(car, index);
        if previous.is_some_and(|p| p >= index) {
            tally.reordered.fetch_add(1, Ordering::Relaxed);
        }
        let sent_ns = tally.sent_ns[car][index as usize].load(Ordering::Relaxed);
        if sent_ns > 0 {
            let latency_us = now_ns.saturating_sub(sent_ns) as f64 / 1000.0;
            inner.window_latency_us.push(latency_us);
            inner.latency_us.push(latency_us);
        }
        let errors = &mut inner.errors[which];
        errors[0] += (estimate.beta - truth.true_beta).powi(2);
        errors[1] += (estimate.yaw_rate - truth.true_yaw_rate).powi(2);
        errors[2] += (estimate.speed - truth.true_speed).powi(2);
        errors[3] += 1.0;
    }
}

/// The RMSE of error column `column` over every manoeuvre.
fn fleet_rmse(errors: &[[f64; 4]; 4], column: usize) -> f64 {
    let (sum, count) = errors
        .iter()
        .fold((0.0, 0.0), |(s, n), e| (s + e[column], n + e[3]));
    if count > 0.0 {
        (sum / count).sqrt()
    } else {
        f64::NAN
    }
}

/// The `q` quantile (0–1) of `values` (sorted in place); NaN when empty.
fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((values.len() - 1) as f64 * q).round() as usize;
    values[rank.min(values.len() - 1)]
}

/// The wire sample for a simulated one (non-finite channels absent).
fn sample_to_wire(s: &sideslip_sim::SimSample) -> sideslip_proto::Sample {
    let present = |v: f64| v.is_finite().then_some(v);
    sideslip_proto::Sample {
        t_us: s.t_us,
        steer: s.steer,
        ax: s.ax,
        yaw_rate: present(s.yaw_rate),
        ay: present(s.ay),
        speed: present(s.speed),
    }
}

/// Removes the demo's database file when the demo ends.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
