//! Bounded memory: at `max_vehicles` a new vehicle is rejected as
//! `vehicle_limit` while nobody is idle; an idle vehicle is checkpointed and
//! evicted, and restored warm on its next sample, continuing bit for bit.

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{Codec, EventKind, RejectReason, SampleBatch};
use sideslip_service::serve::Server;

use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_vehicles_are_evicted_and_restored_warm_and_the_limit_rejects_new_ones() {
    let dir = TempDir::new("eviction");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.workers = 1;
    config.max_vehicles = 1;
    config.idle_timeout = 1.0;
    config.checkpoint_period = 0.1;
    config.displace_after = 3600.0;
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
    let mut events_a = client.subscribe("sideslip/v1/vehicles/sim-0000/events").await;
    let mut events_b = client.subscribe("sideslip/v1/vehicles/late-1/events").await;
    let (id, samples) = simulated_fleet(1).remove(0);
    let half = samples.len() / 2;

    client.put_all(&id, &samples[..half], 50, Codec::Postcard).await;
    let mut got = estimates.estimates(half).await.remove(0).1;

    // The limit is reached and the only vehicle is not idle: refused.
    client
        .put_batch(
            "late-1",
            &SampleBatch::new(samples[..5].to_vec()),
            Codec::Postcard,
        )
        .await;
    let refused = events_b
        .event_where("vehicle_limit", |e| {
            matches!(e.kind, EventKind::SampleRejected { .. })
        })
        .await;
    assert_eq!(
        refused.kind,
        EventKind::SampleRejected {
            reason: RejectReason::VehicleLimit
        }
    );

    // Idle for idle_timeout: checkpointed and dropped from memory.
    events_a
        .event_where("vehicle_evicted", |e| e.kind == EventKind::VehicleEvicted)
        .await;
    let status = client.status().await;
    assert_eq!((status.vehicles, status.vehicles_checkpointed), (0, 1));
    assert_eq!(status.counters.get(&RejectReason::VehicleLimit), Some(&5));

    // It returns: restored warm, the estimates continue bit for bit.
    client.put_all(&id, &samples[half..], 50, Codec::Postcard).await;
    events_a
        .event_where("vehicle_restored", |e| e.kind == EventKind::VehicleRestored)
        .await;
    got.extend(estimates.estimates(samples.len() - half).await.remove(0).1);
    assert_bit_identical(&got, &reference(&samples, TrackerConfig::default()), &id);
    server.shutdown().await.expect("shutdown");
}

/// PROTOCOL §8: at `max_vehicles`, a burst of new vehicles displaces
/// resident vehicles idle longer than `displace_after`; none is rejected as
/// `vehicle_limit`, with two workers admitting. Each worker gets at most
/// as many new vehicles as it holds idle ones (displacement is within the
/// new vehicle's worker). This run does not reproduce the race between
/// workers that `Worker::reserve` now closes (it passed with the old code
/// too): it guards the behaviour of §8.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_the_limit_a_burst_displaces_idle_vehicles_and_none_is_rejected() {
    use sideslip_service::serve::routing::worker_of;
    let dir = TempDir::new("displacement");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    let resident = 40;
    config.workers = 2;
    config.max_vehicles = resident;
    config.idle_timeout = 0.0;
    config.displace_after = 0.3;
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let (_, samples) = simulated_fleet(1).remove(0);
    let batch = SampleBatch::new(samples[..5].to_vec());
    let old: Vec<String> = (0..resident).map(|k| format!("old-{k}")).collect();
    for id in &old {
        client.put_batch(id, &batch, Codec::Postcard).await;
    }
    client
        .status_until("every resident vehicle estimated", |s| {
            s.vehicles == resident as u64 && s.estimates_out == 5 * resident as u64
        })
        .await;
    // New vehicles, no more per worker than it holds.
    let mut room = [0usize; 2];
    for id in &old {
        room[worker_of(id, 2)] += 1;
    }
    let new: Vec<String> = (0..)
        .map(|k| format!("new-{k}"))
        .filter(|id| {
            let w = worker_of(id, 2);
            let fits = room[w] > 0;
            room[w] = room[w].saturating_sub(1);
            fits
        })
        .take(resident)
        .collect();
    // Idle longer than displace_after.
    tokio::time::sleep(std::time::Duration::from_millis(400)).await;
    for id in &new {
        client.put_batch(id, &batch, Codec::Postcard).await;
    }
    let status = client
        .status_until("every new vehicle's batch handled", |s| {
            s.estimates_out + s.rejected_total() >= 10 * resident as u64
        })
        .await;
    assert_eq!(
        status.counters.get(&RejectReason::VehicleLimit),
        None,
        "{status:#?}"
    );
    assert_eq!(status.estimates_out, 10 * resident as u64);
    assert_eq!(
        (status.vehicles, status.vehicles_checkpointed),
        (resident as u64, resident as u64)
    );
    server.shutdown().await.expect("shutdown");
}
