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
