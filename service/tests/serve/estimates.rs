//! A replayed simulated log gives the in-process tracker's estimates, bit
//! for bit, in the codec of the samples; state queries answer per vehicle.

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{Codec, VehicleState};
use sideslip_service::serve::Server;

use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replayed_log_estimates_equal_the_in_process_tracker_bit_for_bit() {
    let dir = TempDir::new("estimates");
    let port = free_port();
    let server = Server::start(server_config(port, &dir.path("state.redb")))
        .await
        .expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
    let fleet = simulated_fleet(2);
    let codecs = [Codec::Postcard, Codec::Json];
    for ((id, samples), codec) in fleet.iter().zip(codecs) {
        client.put_all(id, samples, 50, codec).await;
    }
    let total: usize = fleet.iter().map(|(_, s)| s.len()).sum();
    let got = estimates.estimates(total).await;
    for ((id, samples), codec) in fleet.iter().zip(codecs) {
        let key = format!("sideslip/v1/vehicles/{id}/estimates");
        let (_, list) = got
            .iter()
            .find(|(k, _)| *k == key)
            .expect("estimates of every vehicle");
        assert_bit_identical(
            list,
            &reference(samples, TrackerConfig::default()),
            &format!("{id} ({codec})"),
        );
    }

    // The JSON vehicle's estimates came as JSON.
    client
        .put_batch(
            &fleet[1].0,
            &sideslip_proto::SampleBatch::new(vec![]),
            Codec::Json,
        )
        .await;
    let mut json_id_samples = fleet[1].1.last().copied().expect("a sample");
    json_id_samples.t_us += 10_000;
    client
        .put_batch(
            &fleet[1].0,
            &sideslip_proto::SampleBatch::new(vec![json_id_samples]),
            Codec::Json,
        )
        .await;
    let msg = estimates.next("the JSON estimate").await;
    assert_eq!(msg.encoding, "application/json");

    // One state reply per vehicle on its own key for a wildcard query.
    let states = client
        .query::<VehicleState>("sideslip/v1/vehicles/*/state", None)
        .await;
    assert_eq!(states.len(), 2, "one state reply per vehicle");
    for reply in states {
        let (key, state) = reply.expect("state");
        assert_eq!(key, format!("sideslip/v1/vehicles/{}/state", state.vehicle_id));
        assert!(state.samples_accepted >= fleet[0].1.len() as u64);
    }
    let (_, state) = client
        .query_one::<VehicleState>(
            &format!("sideslip/v1/vehicles/{}/state?encoding=json", fleet[0].0),
            None,
        )
        .await
        .expect("state of one vehicle");
    let want = reference(&fleet[0].1, TrackerConfig::default());
    assert_eq!(state.last, want.last().copied());
    assert_eq!(state.samples_accepted, fleet[0].1.len() as u64);
    let unknown = client
        .query_one::<VehicleState>("sideslip/v1/vehicles/nobody/state", None)
        .await
        .expect_err("an unknown vehicle");
    assert_eq!(unknown.code, sideslip_proto::ErrorCode::UnknownVehicle);

    let status = client.status().await;
    assert_eq!(status.vehicles, 2);
    assert_eq!(status.estimates_out, total as u64 + 1);
    assert_eq!(status.samples_in, total as u64 + 1);
    assert!(status.counters.is_empty(), "{:?}", status.counters);
    assert_eq!(server.status().samples_in, status.samples_in);
    server.shutdown().await.expect("shutdown");
}
