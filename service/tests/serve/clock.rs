//! The clock policy over Zenoh (`docs/PROTOCOL.md` §4.1): no time a vehicle
//! sends can lock it out. One spoofed sample at t_us = 2⁶² is rejected as
//! `future_time` and the genuine samples after it are all estimated; a unit
//! whose clock restarts at 0 after a reboot gets a `clock_reset` event and
//! every sample after the reboot estimated, from a re-initialised track.

use sideslip_proto::{flags, Codec, EventKind, RejectReason, Sample, SampleBatch, VehicleState};
use sideslip_service::serve::Server;

use crate::common::*;

fn sample(t_us: i64) -> Sample {
    Sample {
        t_us,
        steer: 0.3,
        ax: 0.0,
        yaw_rate: Some(0.05),
        ay: Some(1.0),
        speed: Some(20.0),
    }
}

/// `n` samples 10 ms apart from `start_us`.
fn run(start_us: i64, n: i64) -> Vec<Sample> {
    (0..n).map(|k| sample(start_us + k * 10_000)).collect()
}

async fn state(client: &Client, id: &str) -> VehicleState {
    client
        .query_one::<VehicleState>(&format!("sideslip/v1/vehicles/{id}/state"), None)
        .await
        .expect("state")
        .1
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_spoofed_far_future_sample_is_rejected_and_does_not_lock_the_vehicle_out() {
    let dir = TempDir::new("clock-future");
    let port = free_port();
    let server = Server::start(server_config(port, &dir.path("state.redb")))
        .await
        .expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/car-s/estimates").await;
    let mut events = client.subscribe("sideslip/v1/vehicles/car-s/events").await;

    client.put_all("car-s", &run(0, 20), 10, Codec::Postcard).await;
    let spoofed = SampleBatch::new(vec![sample(1 << 62)]);
    client.put_batch("car-s", &spoofed, Codec::Json).await;
    client
        .put_all("car-s", &run(200_000, 20), 10, Codec::Postcard)
        .await;

    let got: Vec<i64> = estimates.estimates(40).await[0]
        .1
        .iter()
        .map(|e| e.t_us)
        .collect();
    assert_eq!(got, run(0, 40).iter().map(|s| s.t_us).collect::<Vec<_>>());
    let rejected = events
        .event_where("the future_time rejection", |e| {
            matches!(e.kind, EventKind::SampleRejected { .. })
        })
        .await;
    assert_eq!(
        rejected.kind,
        EventKind::SampleRejected {
            reason: RejectReason::FutureTime
        }
    );
    assert_eq!(rejected.t_us, Some(1 << 62));
    let status = client.status().await;
    assert_eq!(status.counters.get(&RejectReason::FutureTime), Some(&1));
    assert_eq!(status.counters.get(&RejectReason::OutOfOrder), None);
    let state = state(&client, "car-s").await;
    assert_eq!((state.samples_accepted, state.samples_rejected), (40, 1));
    assert_eq!(state.last.map(|e| e.t_us), Some(390_000));
    server.shutdown().await.expect("shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_unit_whose_clock_restarts_at_zero_gets_a_new_track_not_a_lockout() {
    let dir = TempDir::new("clock-reboot");
    let port = free_port();
    let server = Server::start(server_config(port, &dir.path("state.redb")))
        .await
        .expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/car-r/estimates").await;
    let mut events = client.subscribe("sideslip/v1/vehicles/car-r/events").await;

    // An hour of uptime, then a reboot: the clock starts again at 0.
    let before = run(3_600_000_000, 100);
    let after = run(0, 100);
    client.put_all("car-r", &before, 25, Codec::Postcard).await;
    assert_eq!(estimates.estimates(100).await[0].1.len(), 100);
    client.put_all("car-r", &after, 25, Codec::Postcard).await;
    let got = estimates.estimates(100).await.remove(0).1;
    assert_eq!(
        got.iter().map(|e| e.t_us).collect::<Vec<_>>(),
        after.iter().map(|s| s.t_us).collect::<Vec<_>>(),
        "all 100 samples after the reboot are estimated"
    );
    assert_ne!(got[0].flags & flags::INITIALISED, 0, "the track restarts");
    assert!(got[1..].iter().all(|e| e.flags & flags::INITIALISED == 0));
    let reset = events
        .event_where("clock_reset", |e| e.kind == EventKind::ClockReset)
        .await;
    assert_eq!(reset.t_us, Some(0));
    assert!(reset.message.contains("3600990000"), "{}", reset.message);

    // A small step back is still out of order.
    client
        .put_batch("car-r", &SampleBatch::new(vec![sample(500_000)]), Codec::Postcard)
        .await;
    let status = client
        .status_until("the out_of_order count", |s| {
            s.counters.contains_key(&RejectReason::OutOfOrder)
        })
        .await;
    assert_eq!(status.counters.get(&RejectReason::OutOfOrder), Some(&1));
    let state = state(&client, "car-r").await;
    assert_eq!((state.samples_accepted, state.samples_rejected), (200, 1));
    server.shutdown().await.expect("shutdown");
}
