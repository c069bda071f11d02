//! Two instances that split a fleet by shard (`docs/DEPLOY.md`, "A fleet
//! over several instances, by shard"; issue 11): a `sideslip router`
//! process, two `sideslip serve --mode client` processes serving
//! `--shards 0/2` and `--shards 1/2` with their own checkpoint databases, a
//! gateway publishing a fleet spread over both halves through the client's
//! `FleetPublisher`, and a backend following every estimate through a
//! `FleetSubscriber`.
//!
//! Mid-stream the second instance gets SIGTERM — what a rolling update or
//! a rescheduled pod does — while the first one serves on; the gateway
//! holds the second half's vehicles until the instance is back. It is
//! restarted on the same database, and its vehicles resume from their
//! checkpoints: each vehicle's estimates, over all three phases, are bit
//! for bit the in-process tracker's (every sample estimated exactly once,
//! in order, from the restored filter state), its state query after the
//! restart reports the checkpointed sample count and last estimate, and it
//! reports a `vehicle_restored` event. A `kill -9` of an instance loses what
//! was not yet checkpointed; that path is `serve_process.rs`'s, the same
//! code whether or not the instance serves part of the shards.
//!
//! Propagation is never assumed: before the gateway streams to an
//! instance, a probe vehicle in the instance's last-declared shard is fed
//! until its estimates come back to the backend (the intake subscribers are
//! declared in shard order on one session, so once the last one routes, all
//! do).

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sideslip_client::{
    shard_of, Client, ClientConfig, Estimate, EventKind, FleetEvents, FleetOptions, FleetPublisher,
    FleetSubscriber, FleetSubscriberOptions, Sample, ShardSet, VehicleId, DEFAULT_SHARD_COUNT,
};
use sideslip_estimator::TrackerConfig;

// The service's loopback test helpers, shared with its own tests.
#[allow(dead_code)]
#[path = "../../service/tests/serve/common.rs"]
mod common;

// The sideslip child processes, shared with the other multi-process tests
// (each uses part of it).
#[allow(dead_code)]
mod process;

use common::{assert_bit_identical, free_port, reference, simulated_fleet, TempDir, TIMEOUT};
use process::Process;

/// Vehicles of the fleet (both halves get some: checked).
const VEHICLES: u64 = 8;
/// Samples per vehicle per round.
const BATCH: usize = 10;
/// Rounds before the second instance is stopped.
const STOP_AT_ROUND: usize = 20;
/// Rounds the first half streams while the second instance is down.
const OUTAGE_ROUNDS: usize = 20;
/// Time between two rounds.
const PERIOD: Duration = Duration::from_millis(5);

impl Process {
    /// Instance `shards-{half}` serving `--shards {half}/2`, a client of the router.
    fn instance(port: u16, half: u32, db: &Path) -> Process {
        let name = format!("shards-{half}");
        let args = [
            "serve",
            "--mode",
            "client",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--instance",
            &name,
            "--shards",
            &format!("{half}/2"),
            "--db",
            &db.display().to_string(),
            "--workers",
            "1",
            "--checkpoint-period",
            "1",
        ]
        .map(str::to_owned);
        Self::start(&name, &args, &format!("sideslip: serving instance {name}"))
    }
}

/// Every vehicle's estimates as the backend received them, in arrival order.
type Received = Arc<Mutex<HashMap<VehicleId, Vec<Estimate>>>>;

fn count(received: &Received, id: &VehicleId) -> usize {
    received.lock().expect("lock").get(id).map_or(0, Vec::len)
}

/// Waits until `done` holds, polling every 20 ms; panics after [`TIMEOUT`].
async fn until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + TIMEOUT;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A vehicle id in shard `shard` of the default count.
fn probe_in(shard: u32) -> VehicleId {
    (0..)
        .map(|k| format!("probe-{k}"))
        .find(|id| shard_of(id, DEFAULT_SHARD_COUNT) == shard)
        .and_then(|id| id.parse().ok())
        .expect("some probe id hashes to every shard")
}

/// Feeds `probe` one sample at a time (from `next`) until an estimate of it
/// comes back: the whole path gateway → router → instance → router →
/// backend routes for its shard.
async fn probe(
    fleet: &FleetPublisher,
    received: &Received,
    probe: &VehicleId,
    samples: &[Sample],
    next: &mut usize,
) {
    let before = count(received, probe);
    let deadline = Instant::now() + TIMEOUT;
    while count(received, probe) == before {
        assert!(
            Instant::now() < deadline,
            "probe {probe} never got an estimate back"
        );
        fleet.add(probe, &samples[*next..*next + 1]).await.expect("add");
        fleet.flush().await.expect("flush");
        *next += 1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Publishes rounds `rounds` of `vehicles`, one batch each per round.
async fn stream(
    fleet: &FleetPublisher,
    vehicles: &[&(VehicleId, Vec<Sample>)],
    rounds: std::ops::Range<usize>,
) {
    for round in rounds {
        for (id, samples) in vehicles {
            fleet
                .add(id, &samples[round * BATCH..(round + 1) * BATCH])
                .await
                .expect("add");
        }
        tokio::time::sleep(PERIOD).await;
    }
    fleet.flush().await.expect("flush");
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

#[test]
fn two_instances_split_a_fleet_and_a_restarted_one_resumes_from_its_checkpoints() {
    let started = Instant::now();
    let runtime = runtime();
    let dir = TempDir::new(&format!("shard-instances-{}", free_port()));
    let port = free_port();
    let _router = Process::router(port, None);
    let first = Process::instance(port, 0, &dir.path("shards-0.redb"));
    let second = Process::instance(port, 1, &dir.path("shards-1.redb"));
    let halves = [
        ShardSet::parse("0/2", DEFAULT_SHARD_COUNT).expect("half"),
        ShardSet::parse("1/2", DEFAULT_SHARD_COUNT).expect("half"),
    ];
    let half_of =
        |id: &VehicleId| usize::from(!halves[0].contains(shard_of(id.as_str(), DEFAULT_SHARD_COUNT)));
    let fleet: Vec<(VehicleId, Vec<Sample>)> = simulated_fleet(VEHICLES)
        .into_iter()
        .map(|(id, s)| (id.parse().expect("a valid id"), s))
        .collect();
    let by_half: [Vec<&(VehicleId, Vec<Sample>)>; 2] =
        [0, 1].map(|h| fleet.iter().filter(|(id, _)| half_of(id) == h).collect());
    assert!(
        by_half.iter().all(|v| !v.is_empty()),
        "the fleet spreads over both halves: {:?}",
        by_half.each_ref().map(Vec::len)
    );
    let rounds = fleet[0].1.len() / BATCH;
    // The probes sit in the last shard each instance declares.
    let probes = [
        probe_in(halves[0].iter().last().expect("a shard")),
        probe_in(DEFAULT_SHARD_COUNT - 1),
    ];
    let probe_samples = &fleet[0].1;

    let second = runtime.block_on(async {
        let config = ClientConfig {
            endpoints: vec![format!("tcp/127.0.0.1:{port}")],
            query_timeout: Duration::from_secs(2),
            ..ClientConfig::default()
        };
        let gateway = Client::connect(config.clone())
            .await
            .expect("the gateway connects");
        let backend = Client::connect(config).await.expect("the backend connects");
        let estimates = FleetSubscriber::new(&backend, FleetSubscriberOptions::default())
            .await
            .expect("subscribed to the fleet's estimates");
        let events = FleetEvents::new(&backend)
            .await
            .expect("subscribed to the fleet's events");
        let received: Received = Arc::default();
        let sink = received.clone();
        tokio::spawn(async move {
            while let Some(Ok((id, batch))) = estimates.recv().await {
                sink.lock().expect("lock").entry(id).or_default().extend(batch);
            }
        });
        let restored: Arc<Mutex<Vec<VehicleId>>> = Arc::default();
        let sink = restored.clone();
        tokio::spawn(async move {
            while let Some(Ok((id, event))) = events.recv().await {
                if event.kind == EventKind::VehicleRestored {
                    sink.lock().expect("lock").push(id);
                }
            }
        });

        // Both instances answer their shard maps, with their halves.
        let deadline = Instant::now() + TIMEOUT;
        let maps = loop {
            match backend.shard_maps().await {
                Ok(maps) if maps.len() == 2 => break maps,
                other => assert!(
                    Instant::now() < deadline,
                    "the two shard maps never both answered: {other:?}, status {:?}, instances {:?}",
                    backend
                        .status()
                        .await
                        .map(|s| s.into_iter().map(|s| s.instance).collect::<Vec<_>>()),
                    backend.instances().await
                ),
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let served: Vec<(String, String)> = maps
            .iter()
            .map(|m| {
                let ranges: Vec<String> = m.served.iter().map(ToString::to_string).collect();
                (m.instance.clone(), format!("{}:{}", m.count, ranges.join(",")))
            })
            .collect();
        assert_eq!(
            served,
            [
                ("shards-0".to_owned(), "256:0-127".to_owned()),
                ("shards-1".to_owned(), "256:128-255".to_owned())
            ]
        );

        let publisher = FleetPublisher::new(&gateway, FleetOptions::default())
            .await
            .expect("the fleet publisher");
        let mut next = [0usize; 2];
        for h in 0..2 {
            probe(&publisher, &received, &probes[h], probe_samples, &mut next[h]).await;
        }
        let warm_up = started.elapsed();

        // Phase 1: the whole fleet, through both instances.
        let everyone: Vec<&(VehicleId, Vec<Sample>)> = fleet.iter().collect();
        stream(&publisher, &everyone, 0..STOP_AT_ROUND).await;
        until("every estimate of phase 1", || {
            fleet
                .iter()
                .all(|(id, _)| count(&received, id) == STOP_AT_ROUND * BATCH)
        })
        .await;

        // Phase 2: SIGTERM to the second instance; the first half streams on.
        let stopped = Instant::now();
        assert_eq!(second.terminate(), Some(0), "a graceful shutdown exits with 0");
        let stop_took = stopped.elapsed();
        stream(
            &publisher,
            &by_half[0],
            STOP_AT_ROUND..STOP_AT_ROUND + OUTAGE_ROUNDS,
        )
        .await;
        until("the first half's estimates during the outage", || {
            by_half[0]
                .iter()
                .all(|(id, _)| count(&received, id) == (STOP_AT_ROUND + OUTAGE_ROUNDS) * BATCH)
        })
        .await;
        assert!(
            by_half[1]
                .iter()
                .all(|(id, _)| count(&received, id) == STOP_AT_ROUND * BATCH),
            "nothing of the second half was estimated while its instance was down"
        );

        // Phase 3: the instance is back on its database.
        let restarting = Instant::now();
        let second = Process::instance(port, 1, &dir.path("shards-1.redb"));
        probe(&publisher, &received, &probes[1], probe_samples, &mut next[1]).await;
        let back_after = restarting.elapsed();
        for (id, samples) in &by_half[1] {
            let state = backend.state(id).await.expect("the restored vehicle's state");
            assert_eq!(state.samples_accepted, (STOP_AT_ROUND * BATCH) as u64, "{id}");
            assert_eq!(
                state.last.map(|e| e.t_us),
                Some(samples[STOP_AT_ROUND * BATCH - 1].t_us),
                "{id}: the checkpointed last estimate"
            );
        }
        stream(&publisher, &by_half[1], STOP_AT_ROUND..rounds).await;
        stream(&publisher, &by_half[0], STOP_AT_ROUND + OUTAGE_ROUNDS..rounds).await;
        until("every estimate", || {
            fleet.iter().all(|(id, s)| count(&received, id) >= s.len())
        })
        .await;
        // Late duplicates, if any, would arrive now.
        tokio::time::sleep(Duration::from_millis(300)).await;

        let got = received.lock().expect("lock").clone();
        for (id, samples) in &fleet {
            assert_bit_identical(
                &got[id],
                &reference(samples, TrackerConfig::default()),
                id.as_str(),
            );
        }
        let mut restored = restored.lock().expect("lock").clone();
        restored.sort();
        restored.dedup();
        let mut want: Vec<VehicleId> = by_half[1].iter().map(|(id, _)| id.clone()).collect();
        want.push(probes[1].clone());
        want.sort();
        assert_eq!(
            restored, want,
            "each of the restarted instance's vehicles was restored"
        );

        let status = backend.status().await.expect("status");
        let names: Vec<&str> = status.iter().map(|s| s.instance.as_str()).collect();
        assert_eq!(names, ["shards-0", "shards-1"]);
        let after_restart = &status[1];
        let resumed: u64 = by_half[1]
            .iter()
            .map(|(_, s)| (s.len() - STOP_AT_ROUND * BATCH) as u64)
            .sum();
        eprintln!(
            "two instances: {} + {} vehicles, warm-up {warm_up:?}, SIGTERM to exit {stop_took:?}, \
             restart to the first estimate {back_after:?}, restarted instance: samples_in {}, \
             estimates_out {}, rejected {:?}, total {:?}",
            by_half[0].len(),
            by_half[1].len(),
            after_restart.samples_in,
            after_restart.estimates_out,
            after_restart.counters,
            started.elapsed()
        );
        assert!(after_restart.estimates_out >= resumed);
        publisher.close().await.expect("the publisher closes");
        gateway.close().await.expect("the gateway closes");
        backend.close().await.expect("the backend closes");
        second
    });
    assert_eq!(second.terminate(), Some(0));
    assert_eq!(first.terminate(), Some(0));
}
