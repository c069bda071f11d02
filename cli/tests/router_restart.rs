//! No lost samples across a router restart (`docs/PROTOCOL.md` §1.1): a
//! `sideslip router` process, `sideslip serve --mode client` connected to
//! it, and two Rust clients of it — a fleet publishing the samples of a few
//! vehicles through advanced publishers, and a backend following every
//! estimate through an advanced subscriber. Mid-stream the router is
//! killed (`kill -9`) and restarted on the same port while the fleet keeps
//! publishing.
//!
//! With a publisher cache that covers the outage, every sample is
//! estimated exactly once and in order: the estimates are bit for bit the
//! in-process tracker's. With a cache of a few batches, the batches that
//! fell out of it are counted (`batches_lost`) and reported as
//! `batches_lost` events, and the estimates that do arrive are still in
//! order without duplicates.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::channel;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sideslip_client::{Client, ClientConfig, Estimate, Event, EventKind, Sample, Subscription, VehicleId};
use sideslip_estimator::TrackerConfig;

// The service's loopback test helpers, shared with its own tests.
#[allow(dead_code)]
#[path = "../../service/tests/serve/common.rs"]
mod common;

use common::{assert_bit_identical, free_port, reference, simulated_fleet, TempDir, TIMEOUT};

/// The two tests each run a router, a service and two clients: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Vehicles of the fleet.
const VEHICLES: u64 = 3;
/// Samples per batch.
const BATCH: usize = 2;
/// Time between two rounds of batches (one per vehicle).
const PERIOD: Duration = Duration::from_millis(10);
/// Rounds before the router is killed.
const KILL_AT_ROUND: usize = 80;
/// How long the router stays down.
const DOWN: Duration = Duration::from_millis(400);

/// A child process killed on drop; its stderr goes to the test's
/// (`SIDESLIP_TEST_LOG` sets its `RUST_LOG`, e.g. `sideslip=debug`).
struct Process {
    child: Child,
    name: &'static str,
}

impl Process {
    /// Starts `sideslip ARGS` and waits for its readiness line starting with `ready`.
    fn start(name: &'static str, args: &[String], ready: &str) -> Process {
        let mut child = Command::new(env!("CARGO_BIN_EXE_sideslip"))
            .args(args)
            .env(
                "RUST_LOG",
                std::env::var("SIDESLIP_TEST_LOG").unwrap_or_else(|_| "sideslip=info,zenoh=warn".to_owned()),
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the sideslip binary starts");
        let (tx, rx) = channel();
        let out = child.stdout.take().expect("stdout");
        std::thread::spawn(move || {
            let mut lines = BufReader::new(out).lines();
            let _ = tx.send(lines.next().and_then(Result::ok));
            for _ in lines {}
        });
        let line = rx.recv_timeout(TIMEOUT).ok().flatten().unwrap_or_default();
        assert!(line.starts_with(ready), "{name}: readiness line `{line}`");
        Process { child, name }
    }

    /// `sideslip router` on `port`.
    fn router(port: u16) -> Process {
        let args = [
            "router".to_owned(),
            "--listen".into(),
            format!("tcp/127.0.0.1:{port}"),
        ];
        Self::start("router", &args, "sideslip: router ")
    }

    /// `sideslip serve` as a client of the router on `port`.
    fn service(port: u16, db: &Path) -> Process {
        let args = [
            "serve",
            "--mode",
            "client",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--db",
            &db.display().to_string(),
            "--workers",
            "2",
            "--instance",
            "rr-1",
            "--checkpoint-period",
            "1",
        ]
        .map(str::to_owned);
        Self::start("service", &args, "sideslip: serving instance rr-1")
    }

    /// `kill -9`, and waits for the exit.
    fn kill(mut self) {
        self.child.kill().expect("kill -9");
        let _ = self.child.wait();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            eprintln!("{} killed at the end of the test", self.name);
        }
    }
}

/// What one run saw.
struct Run {
    /// Per vehicle, the estimates in arrival order.
    estimates: Vec<(VehicleId, Vec<Estimate>)>,
    /// Per vehicle, its samples.
    samples: Vec<(VehicleId, Vec<Sample>)>,
    /// Batches put while the router was down (none of them could be routed).
    put_while_down: usize,
    /// The `batches_lost` events received.
    lost_events: Vec<Event>,
    /// The service's `batches_lost` counter at the end.
    batches_lost: u64,
    /// Estimate batches the backend's advanced subscriber could not recover.
    estimates_missed: u64,
    /// From the restart to the first estimate received after it.
    resumed_after: Duration,
}

fn client_config(port: u16, publisher_cache: usize) -> ClientConfig {
    ClientConfig {
        endpoints: vec![format!("tcp/127.0.0.1:{port}")],
        query_timeout: Duration::from_secs(5),
        publisher_cache,
        ..ClientConfig::default()
    }
}

/// Streams the fleet through the router on `port`, killing and restarting
/// the router mid-stream, until every estimate (or, with misses, nothing
/// more) arrived.
async fn stream_across_a_restart(port: u16, router: Process, publisher_cache: usize) -> Run {
    let fleet = Client::connect(client_config(port, publisher_cache))
        .await
        .expect("the fleet connects");
    let backend = Client::connect(client_config(port, 0))
        .await
        .expect("the backend connects");
    let estimates = backend
        .subscribe_estimates(None)
        .await
        .expect("subscribed to estimates");
    let events = backend
        .subscribe_events(None)
        .await
        .expect("subscribed to events");
    // Both clients' declarations have reached the service once it answers.
    let deadline = Instant::now() + TIMEOUT;
    while backend.status().await.map_or(true, |s| s.is_empty()) {
        assert!(
            Instant::now() < deadline,
            "the service never answered a status query"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let samples: Vec<(VehicleId, Vec<Sample>)> = simulated_fleet(VEHICLES)
        .into_iter()
        .map(|(id, s)| (id.parse().expect("a valid id"), s))
        .collect();
    let rounds = samples[0].1.len() / BATCH;
    let expected: usize = samples.iter().map(|(_, s)| s.len()).sum();

    let mut got: Vec<(VehicleId, Vec<Estimate>)> =
        samples.iter().map(|(id, _)| (id.clone(), Vec::new())).collect();
    let mut lost_events = Vec::new();
    let mut router = Some(router);
    let mut down_since = None;
    let mut restarted_at = None;
    let mut resumed_after = None;
    let mut put_while_down = 0;
    for round in 0..rounds {
        if round == KILL_AT_ROUND {
            router.take().expect("the router runs").kill();
            down_since = Some(Instant::now());
        }
        if down_since.is_some_and(|t| t.elapsed() >= DOWN) {
            router = Some(Process::router(port));
            down_since = None;
            restarted_at = Some(Instant::now());
        }
        for (id, s) in &samples {
            fleet
                .publish(id, &s[round * BATCH..(round + 1) * BATCH])
                .await
                .expect("a put succeeds even without a route");
            if down_since.is_some() {
                put_while_down += 1;
            }
        }
        drain(
            &estimates,
            &events,
            &mut got,
            &mut lost_events,
            restarted_at,
            &mut resumed_after,
        );
        tokio::time::sleep(PERIOD).await;
    }
    // Wait for the rest: every estimate, or no more coming for 5 s.
    let mut last_progress = Instant::now();
    let mut count = got.iter().map(|(_, e)| e.len()).sum::<usize>();
    while count < expected && last_progress.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(20)).await;
        drain(
            &estimates,
            &events,
            &mut got,
            &mut lost_events,
            restarted_at,
            &mut resumed_after,
        );
        let now = got.iter().map(|(_, e)| e.len()).sum::<usize>();
        if now > count {
            count = now;
            last_progress = Instant::now();
        }
    }
    // Let late events arrive too.
    tokio::time::sleep(Duration::from_millis(300)).await;
    drain(
        &estimates,
        &events,
        &mut got,
        &mut lost_events,
        restarted_at,
        &mut resumed_after,
    );
    let status = backend.status().await.expect("status");
    assert_eq!(status.len(), 1, "one service instance: {status:?}");
    let run = Run {
        estimates: got,
        samples,
        put_while_down,
        lost_events,
        batches_lost: status[0].batches_lost(),
        estimates_missed: estimates.missed(),
        resumed_after: resumed_after.unwrap_or(Duration::MAX),
    };
    fleet.close().await.expect("fleet closes");
    backend.close().await.expect("backend closes");
    drop(router);
    run
}

/// Takes every queued estimate batch and `batches_lost` event.
fn drain(
    estimates: &Subscription<sideslip_client::EstimateBatch>,
    events: &Subscription<Event>,
    got: &mut [(VehicleId, Vec<Estimate>)],
    lost_events: &mut Vec<Event>,
    restarted_at: Option<Instant>,
    resumed_after: &mut Option<Duration>,
) {
    while let Some(message) = estimates.try_recv() {
        let (id, batch) = message.expect("an estimate batch");
        if let (Some(t), None) = (restarted_at, *resumed_after) {
            *resumed_after = Some(t.elapsed());
        }
        let list = got.iter_mut().find(|(v, _)| *v == id).expect("a fleet vehicle");
        list.1.extend(batch.estimates);
    }
    while let Some(message) = events.try_recv() {
        let (_, event) = message.expect("an event");
        if event.kind == EventKind::BatchesLost {
            lost_events.push(event);
        }
    }
}

fn with_router_and_service(test: impl FnOnce(u16, Process) -> Run) -> Run {
    let _one = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = TempDir::new(&format!("router-restart-{}", free_port()));
    let port = free_port();
    let router = Process::router(port);
    let service = Process::service(port, &dir.path("state.redb"));
    let run = test(port, router);
    service.kill();
    run
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

#[test]
fn a_router_restart_loses_no_sample_the_publisher_still_caches() {
    let runtime = runtime();
    // 4096 batches per vehicle: far more than the outage's (about 40 each).
    let run =
        with_router_and_service(|port, router| runtime.block_on(stream_across_a_restart(port, router, 4096)));
    eprintln!(
        "router restart, cache 4096: {} batches put while the router was down, estimates resumed {:?} after the restart, \
         {} batches lost, {} estimate batches missed",
        run.put_while_down, run.resumed_after, run.batches_lost, run.estimates_missed
    );
    assert!(
        run.put_while_down >= VEHICLES as usize,
        "the fleet published while the router was down"
    );
    for ((id, samples), (got_id, estimates)) in run.samples.iter().zip(&run.estimates) {
        assert_eq!(id, got_id);
        // Exactly once and in order: the in-process tracker's estimates.
        assert_bit_identical(
            estimates,
            &reference(samples, TrackerConfig::default()),
            id.as_str(),
        );
    }
    assert_eq!(run.batches_lost, 0, "nothing was lost for good");
    assert!(run.lost_events.is_empty(), "{:?}", run.lost_events);
    assert_eq!(run.estimates_missed, 0);
}

#[test]
fn batches_that_fell_out_of_a_small_cache_are_counted_and_reported() {
    let runtime = runtime();
    let run =
        with_router_and_service(|port, router| runtime.block_on(stream_across_a_restart(port, router, 4)));
    let received: usize = run.estimates.iter().map(|(_, e)| e.len()).sum();
    let sent: usize = run.samples.iter().map(|(_, s)| s.len()).sum();
    eprintln!(
        "router restart, cache 4: {} batches put while the router was down, {} batches lost (counter), \
         {} batches_lost events, {received} of {sent} samples estimated, estimates resumed {:?} after the restart",
        run.put_while_down,
        run.batches_lost,
        run.lost_events.len(),
        run.resumed_after
    );
    assert!(run.batches_lost > 0, "a 4-batch cache cannot cover the outage");
    // Each event says how many batches it reports; together, the counter.
    let in_events: u64 = run
        .lost_events
        .iter()
        .map(|e| {
            let n = e
                .message
                .split_whitespace()
                .next()
                .and_then(|n| n.parse::<u64>().ok());
            n.unwrap_or_else(|| panic!("no count in `{}`", e.message))
        })
        .sum();
    assert_eq!(in_events, run.batches_lost, "the events report every lost batch");
    let reported: Vec<&str> = run.lost_events.iter().map(|e| e.vehicle_id.as_str()).collect();
    for (id, estimates) in &run.estimates {
        // In order, none twice, whatever was lost.
        assert!(
            estimates.windows(2).all(|w| w[0].t_us < w[1].t_us),
            "{id}: estimates out of order or repeated"
        );
        if estimates.len() < BATCH * (run.samples[0].1.len() / BATCH) {
            assert!(
                reported.contains(&id.as_str()),
                "{id} lost samples without an event"
            );
        }
    }
    assert!(received < sent);
}
