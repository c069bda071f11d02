//! Config get and set over Zenoh: partial sets merge, the applied config is
//! returned and used, and an invalid config is refused with a message that
//! names the field and its range, changing nothing.

use sideslip_convert::vehicle_config::{apply, to_wire};
use sideslip_estimator::{FilterKind, TrackerConfig};
use sideslip_proto::{Codec, ErrorCode, EventKind, RejectReason, VehicleConfig};
use sideslip_service::serve::Server;

use crate::common::*;

fn json(text: &str) -> Option<(Vec<u8>, String)> {
    Some((text.as_bytes().to_vec(), "application/json".to_owned()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn config_get_set_and_an_invalid_configs_error_message() {
    let dir = TempDir::new("config");
    let port = free_port();
    let server = Server::start(server_config(port, &dir.path("state.redb")))
        .await
        .expect("start");
    let client = Client::connect(port, "test-1").await;
    let key = "sideslip/v1/vehicles/car-9/config";
    let mut events = client.subscribe("sideslip/v1/vehicles/car-9/events").await;

    // A vehicle not seen yet: the config it would get, every field set.
    let (reply_key, current) = client
        .query_one::<VehicleConfig>(key, None)
        .await
        .expect("config get");
    assert_eq!(reply_key, key);
    assert_eq!(current, to_wire(&TrackerConfig::default()));

    // A partial set merges and answers with the applied config, in JSON.
    let (_, applied) = client
        .query_one::<VehicleConfig>(
            key,
            json(r#"{"version": 1, "filter": {"kind": "ckf", "max_gap": 0.25}}"#),
        )
        .await
        .expect("config set");
    let mut want = TrackerConfig::with_kind(FilterKind::Ckf);
    want.max_gap = 0.25;
    assert_eq!(applied, to_wire(&want));
    let event = events
        .event_where("config_changed", |e| e.kind == EventKind::ConfigChanged)
        .await;
    assert_eq!(event.vehicle_id, "car-9");
    let (_, read_back) = client
        .query_one::<VehicleConfig>(&format!("{key}?encoding=json"), None)
        .await
        .expect("config get");
    assert_eq!(read_back, applied);

    // Out of range: refused, field and range named, nothing changed.
    let err = client
        .query_one::<VehicleConfig>(
            key,
            json(r#"{"version": 1, "filter": {"window": 1, "kind": "ukf"}}"#),
        )
        .await
        .expect_err("an invalid config");
    assert_eq!(err.code, ErrorCode::InvalidConfig);
    assert!(err.message.contains("filter.window"), "{}", err.message);
    assert!(err.message.contains("between 2 and 10000"), "{}", err.message);
    let err = client
        .query_one::<VehicleConfig>(key, json(r#"{"version": 1, "vehicle": {"mass": -3.0}}"#))
        .await
        .expect_err("a negative mass");
    assert!(err.message.contains("vehicle.mass"), "{}", err.message);
    let typo = client
        .query_one::<VehicleConfig>(key, json(r#"{"version": 1, "filter": {"windw": 3}}"#))
        .await
        .expect_err("an unknown field");
    assert_eq!(typo.code, ErrorCode::MalformedPayload);
    let (_, unchanged) = client
        .query_one::<VehicleConfig>(key, None)
        .await
        .expect("config get");
    assert_eq!(unchanged, applied);

    // The applied config is the one the vehicle's filter runs.
    let samples = &simulated_fleet(1)[0].1[..200];
    let mut estimates = client.subscribe("sideslip/v1/vehicles/car-9/estimates").await;
    client.put_all("car-9", samples, 40, Codec::Postcard).await;
    let got = estimates.estimates(samples.len()).await;
    assert_bit_identical(
        &got[0].1,
        &reference(samples, apply(&applied, &TrackerConfig::default())),
        "car-9",
    );

    let status = client.status().await;
    assert_eq!(status.counters.get(&RejectReason::InvalidConfig), Some(&2));
    assert_eq!(status.counters.get(&RejectReason::MalformedPayload), Some(&1));
    server.shutdown().await.expect("shutdown");
}
