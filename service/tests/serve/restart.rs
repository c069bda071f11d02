//! In-process restart: a server shut down and started again on the same
//! database resumes every vehicle from its checkpoint, and the estimates
//! continue bit for bit as if it had never stopped.

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{Codec, EventKind, VehicleState};
use sideslip_service::serve::Server;

use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_from_checkpoint_resumes_bit_identically() {
    let dir = TempDir::new("restart");
    let db = dir.path("state.redb");
    let fleet = simulated_fleet(3);
    let half = fleet[0].1.len() / 2;
    let mut got: Vec<Vec<sideslip_proto::Estimate>> = vec![Vec::new(); fleet.len()];

    for (round, range) in [(0, 0..half), (1, half..fleet[0].1.len())] {
        let port = free_port();
        let server = Server::start(server_config(port, &db)).await.expect("start");
        let client = Client::connect(port, "test-1").await;
        if round == 1 {
            let status = client.status().await;
            assert_eq!(
                (status.vehicles, status.vehicles_checkpointed),
                (0, 3),
                "known from the store"
            );
            let (_, state) = client
                .query_one::<VehicleState>(&format!("sideslip/v1/vehicles/{}/state", fleet[0].0), None)
                .await
                .expect("a stored vehicle answers state queries");
            assert_eq!(state.samples_accepted, half as u64);
        }
        let mut estimates = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
        let mut events = client.subscribe("sideslip/v1/vehicles/*/events").await;
        for (id, samples) in &fleet {
            client
                .put_all(id, &samples[range.clone()], 64, Codec::Postcard)
                .await;
        }
        let batches = estimates.estimates(range.len() * fleet.len()).await;
        for (k, (id, _)) in fleet.iter().enumerate() {
            let key = format!("sideslip/v1/vehicles/{id}/estimates");
            got[k].extend(
                batches
                    .iter()
                    .find(|(k, _)| *k == key)
                    .expect("estimates")
                    .1
                    .iter()
                    .copied(),
            );
        }
        let wanted = if round == 0 {
            EventKind::FilterCreated
        } else {
            EventKind::VehicleRestored
        };
        events
            .event_where("filter created / restored", |e| e.kind == wanted)
            .await;
        server.shutdown().await.expect("shutdown");
    }
    for (k, (id, samples)) in fleet.iter().enumerate() {
        assert_bit_identical(&got[k], &reference(samples, TrackerConfig::default()), id);
    }
}

/// A shutdown whose drain deadline has passed (`drain_timeout = 0`) stores
/// the sample batches still queued instead of processing them, and the
/// next start processes them first: nothing is lost, and the vehicle's
/// track ends where an uninterrupted run's ends, bit for bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batches_left_at_the_drain_deadline_are_processed_at_the_next_start() {
    let dir = TempDir::new("drain");
    let db = dir.path("state.redb");
    let (id, samples) = simulated_fleet(1).remove(0);
    let port = free_port();
    let mut config = server_config(port, &db);
    config.workers = 1;
    config.drain_timeout = 0.0;
    let server = Server::start(config.clone()).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    client.put_all(&id, &samples, 1, Codec::Postcard).await;
    client
        .status_until("every batch taken in", |s| s.samples_in == samples.len() as u64)
        .await;
    server.shutdown().await.expect("shutdown");
    drop(client);
    // Every sample is either in the checkpoint or stored pending, once.
    {
        let store = sideslip_service::serve::store::Store::open(&db).expect("store");
        let pending = store.take_pending().expect("pending");
        let stored: usize = pending.iter().map(|b| b.samples.len()).sum();
        let done = store
            .load(&id)
            .expect("load")
            .map_or(0, |v| v.state(&id).samples_accepted);
        assert_eq!(
            done + stored as u64,
            samples.len() as u64,
            "{} batches pending",
            pending.len()
        );
        store.save_pending(&pending).expect("put back");
    }

    let port = free_port();
    config.listen = vec![format!("tcp/127.0.0.1:{port}")];
    let server = Server::start(config).await.expect("restart");
    let client = Client::connect(port, "test-1").await;
    let state_key = format!("sideslip/v1/vehicles/{id}/state");
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    let want = reference(&samples, TrackerConfig::default());
    loop {
        let (_, state) = client
            .query_one::<VehicleState>(&state_key, None)
            .await
            .expect("state");
        if state.samples_accepted == samples.len() as u64 {
            let last = state.last.expect("a last estimate");
            assert_bit_identical(&[last], &want[want.len() - 1..], &id);
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{} of {} samples accepted after the restart",
            state.samples_accepted,
            samples.len()
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    server.shutdown().await.expect("shutdown");
}
