//! Full worker queues (`overload`, `docs/PROTOCOL.md` §8 and §15.1): one
//! worker with a queue of one batch, flooded on a vehicle's own key and on
//! a shard key at once.
//!
//! - `overload = "drop"`: every batch that found the queue full is dropped
//!   as a whole, counted as `queue_full` per sample and reported by a
//!   `sample_rejected` event naming its vehicle and sample count (on the
//!   vehicle's events key, or the shard's); every batch that was accepted
//!   is estimated completely, once, in order; nothing else is rejected; the
//!   service answers status queries throughout and afterwards.
//! - `overload = "block"` (the default): nothing is dropped, every sample is
//!   estimated bit for bit as by the in-process tracker, and another
//!   session's status queries are answered while the intake callbacks wait
//!   for room.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{
    codec, shard_of, Codec, Estimate, EstimateBatch, Event, EventKind, FleetEstimateBatch, FleetSampleBatch,
    RejectReason, Sample, SampleBatch, VehicleSamples, DEFAULT_SHARD_COUNT,
};
use sideslip_service::serve::config::Overload;
use sideslip_service::serve::Server;

use crate::common::*;

/// Batches put per path.
const BATCHES: usize = 60;
/// Samples per batch: enough work per batch that one worker falls behind.
const PER_BATCH: usize = 200;
/// Sample period, µs.
const DT_US: i64 = 10_000;

/// The vehicle flooded on its own key.
const OWN_KEY: &str = "flood-own";
/// The vehicle flooded on its shard key.
const SHARD_KEY: &str = "flood-shard";

fn sample(t_us: i64) -> Sample {
    Sample {
        t_us,
        steer: 0.02 * ((t_us / DT_US) as f64 * 0.01).sin(),
        ax: 0.1,
        yaw_rate: Some(0.01),
        ay: Some(0.3),
        speed: Some(15.0),
    }
}

/// Batch `k` of a vehicle: samples `k·PER_BATCH …` at `DT_US`.
fn batch(k: usize) -> Vec<Sample> {
    (0..PER_BATCH)
        .map(|j| sample(((k * PER_BATCH + j) as i64) * DT_US))
        .collect()
}

/// The index of the batch a sample (or its estimate) at `t_us` belongs to.
fn batch_of(t_us: i64) -> usize {
    (t_us / DT_US) as usize / PER_BATCH
}

/// Puts every batch of both vehicles at once: one vehicle's on its own key
/// from `own`, the other's on its shard key from `shard` (two sessions: two
/// links whose intake callbacks wait at the same time).
async fn flood(own: &Client, shard: &Client) {
    let on_own_key = async {
        for k in 0..BATCHES {
            own.put_batch(OWN_KEY, &SampleBatch::new(batch(k)), Codec::Postcard)
                .await;
        }
    };
    let key = format!(
        "sideslip/v1/shards/{}/samples",
        shard_of(SHARD_KEY, DEFAULT_SHARD_COUNT)
    );
    let on_shard_key = async {
        for k in 0..BATCHES {
            let fleet = FleetSampleBatch::new(vec![VehicleSamples {
                vehicle_id: SHARD_KEY.to_owned(),
                samples: batch(k),
            }]);
            let (bytes, encoding) = codec::encode_with(&fleet, Codec::Postcard).expect("encode");
            shard.put_raw(&key, bytes, Some(&encoding)).await;
        }
    };
    tokio::join!(on_own_key, on_shard_key);
}

/// Every estimate of both vehicles, until `want` of each have come and
/// nothing more arrives for 300 ms.
async fn estimates_of_both(
    own: &mut Subscription,
    shards: &mut Subscription,
    want: [usize; 2],
) -> [Vec<Estimate>; 2] {
    let mut got: [Vec<Estimate>; 2] = [Vec::new(), Vec::new()];
    while got[0].len() < want[0] {
        got[0].extend(
            own.next("estimates on the vehicle's key")
                .await
                .decode::<EstimateBatch>()
                .estimates,
        );
    }
    while got[1].len() < want[1] {
        let batch: FleetEstimateBatch = shards.next("estimates on the shard key").await.decode();
        for v in batch.vehicles {
            assert_eq!(v.vehicle_id, SHARD_KEY);
            got[1].extend(v.estimates);
        }
    }
    let quiet = Duration::from_millis(300);
    assert!(
        tokio::time::timeout(quiet, own.next("late")).await.is_err(),
        "more estimates than accepted samples on the vehicle's key"
    );
    assert!(
        tokio::time::timeout(quiet, shards.next("late")).await.is_err(),
        "more estimates than accepted samples on the shard key"
    );
    got
}

/// The `queue_full` events until none comes for 300 ms: per vehicle, the
/// sample counts they report.
async fn queue_full_events(events: &mut Subscription) -> BTreeMap<String, Vec<u64>> {
    let mut out: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    while let Ok(message) = tokio::time::timeout(Duration::from_millis(300), events.next("events")).await {
        let event: Event = message.decode();
        if event.kind
            != (EventKind::SampleRejected {
                reason: RejectReason::QueueFull,
            })
        {
            continue;
        }
        let n = event
            .message
            .split_whitespace()
            .find_map(|word| word.parse::<u64>().ok())
            .unwrap_or_else(|| panic!("no sample count in `{}`", event.message));
        out.entry(event.vehicle_id).or_default().push(n);
    }
    out
}

/// A service of one worker with a queue of one batch under `overload`.
async fn tiny_queue(dir: &TempDir, overload: Overload) -> (Server, u16) {
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.workers = 1;
    config.queue_capacity = 1;
    config.overload = overload;
    (Server::start(config).await.expect("start"), port)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_drop_a_full_queue_drops_whole_batches_counted_and_reported_and_loses_no_accepted_sample() {
    let dir = TempDir::new("overload-drop");
    let (server, port) = tiny_queue(&dir, Overload::Drop).await;
    let client = Client::connect(port, "test-1").await;
    let gateway = Client::connect(port, "test-1").await;
    let mut own = client
        .subscribe(&format!("sideslip/v1/vehicles/{OWN_KEY}/estimates"))
        .await;
    let mut shards = client.subscribe("sideslip/v1/shards/*/estimates").await;
    let mut events = client.subscribe("sideslip/v1/*/*/events").await;

    flood(&client, &gateway).await;
    let total = (2 * BATCHES * PER_BATCH) as u64;
    let status = client
        .status_until("every batch taken in or dropped", |s| {
            let dropped = s.counters.get(&RejectReason::QueueFull).copied().unwrap_or(0);
            s.samples_in == total && s.estimates_out + dropped == total
        })
        .await;
    let dropped = status.counters[&RejectReason::QueueFull];
    assert!(
        dropped > 0,
        "one worker with a 1-batch queue fell behind the flood"
    );
    assert_eq!(
        status.rejected_total(),
        dropped,
        "nothing but queue_full rejected: {:?}",
        status.counters
    );
    assert_eq!(dropped % PER_BATCH as u64, 0, "whole batches are dropped");

    let reported = queue_full_events(&mut events).await;
    let per_vehicle = |id: &str| reported.get(id).map_or(0, |n| n.iter().sum::<u64>());
    assert!(
        reported.values().flatten().all(|&n| n == PER_BATCH as u64),
        "each event reports one whole batch: {reported:?}"
    );
    assert_eq!(
        per_vehicle(OWN_KEY) + per_vehicle(SHARD_KEY),
        dropped,
        "the events report every dropped sample"
    );
    let want = [OWN_KEY, SHARD_KEY].map(|id| BATCHES * PER_BATCH - per_vehicle(id) as usize);
    let got = estimates_of_both(&mut own, &mut shards, want).await;
    for (id, estimates) in [OWN_KEY, SHARD_KEY].iter().zip(&got) {
        assert!(
            estimates.windows(2).all(|w| w[0].t_us < w[1].t_us),
            "{id}: estimates in order, none twice"
        );
        let mut per_batch = vec![0usize; BATCHES];
        for e in estimates {
            per_batch[batch_of(e.t_us)] += 1;
        }
        assert!(
            per_batch.iter().all(|&n| n == 0 || n == PER_BATCH),
            "{id}: every accepted batch estimated completely: {per_batch:?}"
        );
        let lost = per_batch.iter().filter(|&&n| n == 0).count();
        assert_eq!(
            lost,
            reported.get(*id).map_or(0, Vec::len),
            "{id}: one event per dropped batch"
        );
    }
    let asked = Instant::now();
    let after = client.status().await;
    eprintln!(
        "overload drop: {dropped} of {total} samples dropped as queue_full ({} batches on the vehicle's key, \
         {} on the shard key), {} estimates out; a status query afterwards took {:?}",
        reported.get(OWN_KEY).map_or(0, Vec::len),
        reported.get(SHARD_KEY).map_or(0, Vec::len),
        after.estimates_out,
        asked.elapsed()
    );
    server.shutdown().await.expect("shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_block_a_full_queue_loses_nothing_and_status_is_answered_meanwhile() {
    let dir = TempDir::new("overload-block");
    let (server, port) = tiny_queue(&dir, Overload::Block).await;
    let client = Client::connect(port, "test-1").await;
    let gateway = Client::connect(port, "test-1").await;
    let watcher = Client::connect(port, "test-1").await;
    let mut own = client
        .subscribe(&format!("sideslip/v1/vehicles/{OWN_KEY}/estimates"))
        .await;
    let mut shards = client.subscribe("sideslip/v1/shards/*/estimates").await;

    // Another session asks for the status every 20 ms while the flood waits.
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    let watching = tokio::spawn(async move {
        let mut slowest = Duration::ZERO;
        let mut answered = 0;
        while !*stopped.borrow() {
            let asked = Instant::now();
            let status = watcher.status().await;
            slowest = slowest.max(asked.elapsed());
            answered += 1;
            assert_eq!(status.counters.get(&RejectReason::QueueFull), None);
            let _ = tokio::time::timeout(Duration::from_millis(20), stopped.changed()).await;
        }
        (answered, slowest)
    });
    let flooding = Instant::now();
    flood(&client, &gateway).await;
    let put_took = flooding.elapsed();
    let n = BATCHES * PER_BATCH;
    let got = estimates_of_both(&mut own, &mut shards, [n, n]).await;
    let _ = stop.send(true);
    let (answered, slowest) = watching.await.expect("the status watcher");

    let samples: Vec<Sample> = (0..BATCHES).flat_map(batch).collect();
    let want = reference(&samples, TrackerConfig::default());
    assert_bit_identical(&got[0], &want, OWN_KEY);
    assert_bit_identical(&got[1], &want, SHARD_KEY);
    let status = client.status().await;
    assert_eq!(status.samples_in, 2 * n as u64);
    assert_eq!(status.rejected_total(), 0, "{:?}", status.counters);
    eprintln!(
        "overload block: {} samples put in {put_took:?} and all estimated; {answered} status queries \
         from another session answered meanwhile, the slowest in {slowest:?}",
        2 * n
    );
    server.shutdown().await.expect("shutdown");
}
