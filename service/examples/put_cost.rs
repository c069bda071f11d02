//! The service's CPU time per sample batch on the per-vehicle keys, against
//! the number of vehicles in memory (issue 11, item 5; `docs/PERFORMANCE.md`,
//! "Per-vehicle keys: service CPU per batch").
//!
//! The service runs in a child process (this program re-run with
//! `--serve`), so its CPU time (`/proc/{pid}/stat`, user + system) is its
//! own. The parent is the outside client of the issue: one Zenoh client
//! session that puts one 1-sample `SampleBatch` per message with plain
//! `session.put` on undeclared keys, and a backend subscriber on
//! `…/vehicles/*/estimates` in a second session. For each fleet size it
//! admits every vehicle (one batch each, untimed), then times `--batches`
//! batches sent round robin (each to a different vehicle than the one
//! before) and the same number to a single vehicle, each case ending when
//! the backend has every estimate.
//!
//! With `--burst N` it instead puts one batch for each of N new vehicles
//! as fast as the client can, while an existing vehicle keeps putting one
//! sample every 10 ms and a status query is sent every 100 ms (1 s
//! timeout): admission time, status queries answered within 1 s, the
//! existing vehicle's estimates received against samples sent.
//!
//! ```sh
//! cargo run --release -p sideslip-service --example put_cost -- --vehicles 200,2000 --batches 20000
//! cargo run --release -p sideslip-service --example put_cost -- --burst 20000
//! ```

use std::io::{BufRead, Write};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use sideslip_convert::wire_sample_from_sim;
use sideslip_proto::{codec, Codec, Sample, SampleBatch, ServiceStatus};
use sideslip_service::serve::{ServeConfig, Server};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Session;

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--serve") {
        return serve(&args[1..]);
    }
    let mut vehicles = vec![200_usize, 2000];
    let mut batches = 20_000_usize;
    let mut burst = None;
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let value = it.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--vehicles" => {
                vehicles = value
                    .split(',')
                    .map(|v| v.parse().map_err(|e| format!("--vehicles {value}: {e}")))
                    .collect::<Result<_, _>>()?
            }
            "--batches" => batches = value.parse().map_err(|e| format!("--batches {value}: {e}"))?,
            "--burst" => burst = Some(value.parse().map_err(|e| format!("--burst {value}: {e}"))?),
            _ => {
                return Err(format!(
                    "unknown flag {flag}; use --vehicles N,M --batches B or --burst N"
                ))
            }
        }
    }
    let samples = simulated_samples();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    if let Some(n) = burst {
        return runtime.block_on(burst_case(n, &samples));
    }
    println!("| vehicles | batches | to | service CPU µs/batch | wall s |");
    println!("|---|---|---|---|---|");
    for n in vehicles {
        runtime.block_on(case(n, batches, &samples))?;
    }
    Ok(())
}

/// One fleet size: a fresh service, admission, then the two timed rounds.
async fn case(vehicles: usize, batches: usize, samples: &[Sample]) -> Result<(), String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| e.to_string())?
        .port();
    let child = Service::spawn(port)?;
    let client = session(port).await?;
    let backend = session(port).await?;
    let received = Arc::new(AtomicU64::new(0));
    let counter = received.clone();
    let _subscriber = backend
        .declare_subscriber("sideslip/v1/vehicles/*/estimates")
        .callback(move |sample| {
            let n = codec::decode::<sideslip_proto::EstimateBatch>(
                &sample.payload().to_bytes(),
                &sample.encoding().to_string(),
            )
            .map_or(0, |b| b.estimates.len());
            counter.fetch_add(n as u64, Ordering::Relaxed);
        })
        .await
        .map_err(|e| e.to_string())?;
    status(&backend).await?;
    let mut next = vec![0_usize; vehicles];
    // A vehicle that runs through the simulated samples starts them again
    // one period later, so its clock only moves forward.
    let period = samples.last().map_or(0, |s| s.t_us) + 10_000;
    let mut put = |v: usize| {
        let mut sample = samples[next[v] % samples.len()];
        sample.t_us += period * (next[v] / samples.len()) as i64;
        next[v] += 1;
        (v, SampleBatch::new(vec![sample]))
    };
    let mut expected = 0;
    let admit: Vec<_> = (0..vehicles).map(&mut put).collect();
    send(&client, &admit).await?;
    expected += vehicles as u64;
    wait_for(&received, expected).await?;
    let spread: Vec<_> = (0..batches).map(|k| put(k % vehicles)).collect();
    let same: Vec<_> = (0..batches).map(|_| put(0)).collect();
    for (label, round) in [("a different vehicle each", spread), ("one vehicle", same)] {
        let cpu = child.cpu()?;
        let started = Instant::now();
        send(&client, &round).await?;
        expected += round.len() as u64;
        wait_for(&received, expected).await?;
        let wall = started.elapsed().as_secs_f64();
        let used = child.cpu()? - cpu;
        println!(
            "| {vehicles} | {batches} | {label} | {:.1} | {wall:.2} |",
            used * 1e6 / batches as f64
        );
    }
    let status = status(&client).await?;
    if status.vehicles != vehicles as u64 {
        return Err(format!(
            "{} vehicles in memory, {vehicles} expected",
            status.vehicles
        ));
    }
    drop(_subscriber);
    let _ = client.close().await;
    let _ = backend.close().await;
    child.stop()
}

/// A burst of `vehicles` new vehicles beside an existing one and status
/// queries.
async fn burst_case(vehicles: usize, samples: &[Sample]) -> Result<(), String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| e.to_string())?
        .port();
    let child = Service::spawn(port)?;
    let client = session(port).await?;
    let backend = session(port).await?;
    let existing = session(port).await?;
    let received = Arc::new(AtomicU64::new(0));
    let counter = received.clone();
    let _subscriber = backend
        .declare_subscriber("sideslip/v1/vehicles/existing/estimates")
        .callback(move |_| {
            counter.fetch_add(1, Ordering::Relaxed);
        })
        .await
        .map_err(|e| e.to_string())?;
    status(&backend).await?;
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    // The existing vehicle: one sample every 10 ms.
    let sender = {
        let (stop, samples) = (stop.clone(), samples.to_vec());
        tokio::spawn(async move {
            let mut sent = 0_u64;
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            let period = samples.last().map_or(0, |s| s.t_us) + 10_000;
            while !stop.load(Ordering::Relaxed) {
                tick.tick().await;
                let k = sent as usize;
                let mut sample = samples[k % samples.len()];
                sample.t_us += period * (k / samples.len()) as i64;
                let batch = SampleBatch::new(vec![sample]);
                let Ok((bytes, encoding)) = codec::encode_with(&batch, Codec::Postcard) else {
                    break;
                };
                if existing
                    .put("sideslip/v1/vehicles/existing/samples", bytes)
                    .encoding(Encoding::from(encoding))
                    .await
                    .is_err()
                {
                    break;
                }
                sent += 1;
            }
            sent
        })
    };
    // Status every 100 ms, 1 s timeout.
    let prober = {
        let (stop, backend) = (stop.clone(), backend.clone());
        tokio::spawn(async move {
            let (mut asked, mut answered, mut worst) = (0_u64, 0_u64, 0.0_f64);
            while !stop.load(Ordering::Relaxed) {
                let started = Instant::now();
                asked += 1;
                let within = tokio::time::timeout(Duration::from_secs(1), status(&backend)).await;
                let took = started.elapsed().as_secs_f64();
                if matches!(within, Ok(Ok(_))) {
                    answered += 1;
                    worst = worst.max(took);
                }
                tokio::time::sleep(Duration::from_millis(100).saturating_sub(started.elapsed())).await;
            }
            (asked, answered, worst)
        })
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = received.load(Ordering::Relaxed);
    let cpu = child.cpu()?;
    let started = Instant::now();
    let round: Vec<_> = (0..vehicles)
        .map(|v| (v, SampleBatch::new(vec![samples[0]])))
        .collect();
    send(&client, &round).await?;
    let put_s = started.elapsed().as_secs_f64();
    let deadline = started + Duration::from_secs(120);
    let admitted = loop {
        let now = status(&client).await?;
        if now.vehicles > vehicles as u64 || Instant::now() > deadline {
            break now.vehicles.saturating_sub(1);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let admit_s = started.elapsed().as_secs_f64();
    let got = received.load(Ordering::Relaxed) - before;
    stop.store(true, Ordering::Relaxed);
    let sent = sender.await.map_err(|e| e.to_string())?;
    let (asked, answered, worst) = prober.await.map_err(|e| e.to_string())?;
    let used = child.cpu()? - cpu;
    let expected = (admit_s / 0.01).floor();
    println!(
        "burst of {vehicles} new vehicles: puts {put_s:.2} s, {admitted} admitted after {admit_s:.2} s \
         (service CPU {used:.2} s); status: {answered} of {asked} queries answered within 1 s, slowest {worst:.3} s; \
         existing vehicle: {got} estimates in the burst against ≈ {expected:.0} samples due at 100 Hz ({sent} sent in all)"
    );
    let _ = client.close().await;
    let _ = backend.close().await;
    child.stop()
}

/// Puts each (vehicle, batch) on the vehicle's samples key.
async fn send(session: &Session, round: &[(usize, SampleBatch)]) -> Result<(), String> {
    for (v, batch) in round {
        let (bytes, encoding) = codec::encode_with(batch, Codec::Postcard).map_err(|e| e.to_string())?;
        session
            .put(format!("sideslip/v1/vehicles/car-{v:05}/samples"), bytes)
            .encoding(Encoding::from(encoding))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Waits until `n` estimates have arrived (at most 600 s).
async fn wait_for(received: &AtomicU64, n: u64) -> Result<(), String> {
    let deadline = Instant::now() + Duration::from_secs(600);
    while received.load(Ordering::Relaxed) < n {
        if Instant::now() > deadline {
            return Err(format!(
                "{} of {n} estimates after 600 s",
                received.load(Ordering::Relaxed)
            ));
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    Ok(())
}

/// The service's status (a round trip through its router).
async fn status(session: &Session) -> Result<ServiceStatus, String> {
    let replies = session
        .get("sideslip/v1/service/put-cost/status")
        .timeout(Duration::from_secs(60))
        .await
        .map_err(|e| e.to_string())?;
    let reply = replies.recv_async().await.map_err(|e| e.to_string())?;
    let sample = reply.result().map_err(|e| format!("{e:?}"))?;
    codec::decode(&sample.payload().to_bytes(), &sample.encoding().to_string()).map_err(|e| e.to_string())
}

/// A client session on the service's port.
async fn session(port: u16) -> Result<Session, String> {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"client\"".to_owned()),
        ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        config.insert_json5(key, &value).map_err(|e| e.to_string())?;
    }
    let session = zenoh::open(config).await.map_err(|e| e.to_string())?;
    status(&session).await?;
    Ok(session)
}

/// 6 s of one simulated car at 100 Hz.
fn simulated_samples() -> Vec<Sample> {
    let mut scenario = sideslip_sim::Scenario::new(
        "double-lane-change".parse().expect("manoeuvre"),
        "dry".parse().expect("road"),
    );
    scenario.duration_s = 6.0;
    let sensors = sideslip_sim::SensorConfig::new("gaussian".parse().expect("noise"));
    let truth = sideslip_sim::simulate_truth(&scenario).expect("truth");
    let run = sideslip_sim::fleet_vehicle(&truth, &sensors, "sim", 7, 0).expect("vehicle");
    run.samples.iter().map(wire_sample_from_sim).collect()
}

/// The service child process.
struct Service {
    child: Child,
    ticks_per_s: f64,
}

impl Service {
    fn spawn(port: u16) -> Result<Service, String> {
        let exe = std::env::current_exe().map_err(|e| e.to_string())?;
        let mut child = Command::new(exe)
            .args(["--serve", &port.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| e.to_string())?;
        let stdout = child.stdout.take().ok_or("no stdout")?;
        let mut line = String::new();
        std::io::BufReader::new(stdout)
            .read_line(&mut line)
            .map_err(|e| e.to_string())?;
        if !line.starts_with("sideslip: serving") {
            return Err(format!("the service did not start: {line}"));
        }
        Ok(Service {
            child,
            ticks_per_s: 100.0,
        })
    }

    /// User + system CPU seconds of the child so far.
    fn cpu(&self) -> Result<f64, String> {
        let stat =
            std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).map_err(|e| e.to_string())?;
        let after = stat.rsplit_once(") ").ok_or("bad /proc stat")?.1;
        let fields: Vec<&str> = after.split(' ').collect();
        let tick = |i: usize| {
            fields
                .get(i)
                .and_then(|f| f.parse::<f64>().ok())
                .ok_or("bad /proc stat")
        };
        // Fields 14 and 15 of stat(5), counted from the state (field 3).
        Ok((tick(11)? + tick(12)?) / self.ticks_per_s)
    }

    fn stop(mut self) -> Result<(), String> {
        drop(self.child.stdin.take());
        self.child.wait().map_err(|e| e.to_string())?;
        Ok(())
    }
}

/// The child: a service on `args[0]`'s port until its stdin closes.
fn serve(args: &[String]) -> Result<(), String> {
    let port = args.first().ok_or("--serve PORT")?;
    let dir = std::env::temp_dir().join(format!("sideslip-put-cost-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let config = ServeConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        db: dir.join("state.redb"),
        instance: Some("put-cost".to_owned()),
        workers: 2,
        checkpoint_period: 3600.0,
        idle_timeout: 0.0,
        ..ServeConfig::default()
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let result = runtime.block_on(async {
        let server = Server::start(config).await.map_err(|e| e.to_string())?;
        println!("{}", server.readiness_line());
        std::io::stdout().flush().map_err(|e| e.to_string())?;
        tokio::task::spawn_blocking(|| {
            let mut sink = String::new();
            while std::io::stdin().read_line(&mut sink).is_ok_and(|n| n > 0) {}
        })
        .await
        .map_err(|e| e.to_string())?;
        server.shutdown().await.map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_dir_all(&dir);
    result
}
