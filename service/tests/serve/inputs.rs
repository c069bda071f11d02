//! Every kind of bad input is counted by reason in the status (and reported
//! on the vehicle's events where the id is valid) while another vehicle
//! keeps being served, bit for bit.

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{codec, Codec, EventKind, RejectReason, Sample, SampleBatch, VehicleState};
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

/// Puts the good vehicle's next batch, if any.
async fn feed_good(client: &Client, batches: &mut std::slice::Chunks<'_, Sample>) {
    if let Some(chunk) = batches.next() {
        client
            .put_batch("good-1", &SampleBatch::new(chunk.to_vec()), Codec::Postcard)
            .await;
    }
}

fn key(id: &str) -> String {
    format!("sideslip/v1/vehicles/{id}/samples")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_input_is_counted_by_reason_while_another_vehicle_is_served() {
    let dir = TempDir::new("inputs");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.max_payload = 4096;
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/vehicles/good-1/estimates").await;
    let mut events = client.subscribe("sideslip/v1/vehicles/bad-1/events").await;

    let good = &simulated_fleet(1)[0].1[..300];
    let mut good_batches = good.chunks(30);
    let (valid, postcard) =
        codec::encode(&SampleBatch::new(vec![sample(0), sample(10_000)])).expect("encode");

    // Whole-payload rejections, one each.
    let mut trailing = valid.clone();
    trailing.push(0);
    client.put_raw(&key("bad-1"), trailing, Some(&postcard)).await;
    feed_good(&client, &mut good_batches).await;
    client
        .put_raw(&key("bad-1"), valid[..valid.len() - 3].to_vec(), Some(&postcard))
        .await;
    feed_good(&client, &mut good_batches).await;
    client
        .put_raw(&key("bad-1"), vec![1; 5000], Some(&postcard))
        .await;
    feed_good(&client, &mut good_batches).await;
    client
        .put_raw(&key("bad-1"), valid.clone(), Some("text/plain"))
        .await;
    client.put_raw(&key("bad-1"), valid.clone(), None).await;
    feed_good(&client, &mut good_batches).await;
    client
        .put_raw(&key("bad@1"), valid.clone(), Some(&postcard))
        .await;
    feed_good(&client, &mut good_batches).await;
    let mut v2 = valid.clone();
    v2[0] = 2;
    client.put_raw(&key("bad-1"), v2, Some(&postcard)).await;
    feed_good(&client, &mut good_batches).await;

    // Per-sample rejections inside valid batches.
    let mut nan = sample(20_000);
    nan.steer = f64::NAN;
    let mut implausible = sample(30_000);
    implausible.ax = 80.0;
    let batch = SampleBatch::new(vec![
        sample(0),
        sample(10_000),
        nan,
        implausible,
        sample(5_000),
        sample(10_000),
    ]);
    client.put_batch("bad-1", &batch, Codec::Postcard).await;
    // NaN in a JSON batch is `null`: a malformed required field.
    client
        .put_raw(
            &key("bad-1"),
            br#"{"version":1,"samples":[{"t_us":50000,"steer":null,"ax":0.0}]}"#.to_vec(),
            Some("application/json"),
        )
        .await;
    client
        .put_batch("bad-1", &SampleBatch::new(vec![sample(40_000)]), Codec::Postcard)
        .await;
    client
        .put_batch("bad-1", &SampleBatch::new(vec![sample(40_000)]), Codec::Postcard)
        .await;
    while good_batches.len() > 0 {
        feed_good(&client, &mut good_batches).await;
    }

    // The good vehicle was served throughout, bit for bit.
    let got = estimates.estimates(good.len()).await;
    assert_bit_identical(&got[0].1, &reference(good, TrackerConfig::default()), "good-1");

    // A state query goes through bad-1's worker queue: every batch before it is done.
    let (_, state) = client
        .query_one::<VehicleState>("sideslip/v1/vehicles/bad-1/state", None)
        .await
        .expect("bad-1 is known");
    assert_eq!(state.samples_accepted, 3, "t = 0, 10 000 and 40 000 µs");
    assert_eq!(state.samples_rejected, 5);

    let want = [
        (RejectReason::MalformedPayload, 2),
        (RejectReason::Truncated, 1),
        (RejectReason::Oversized, 1),
        (RejectReason::WrongEncoding, 2),
        (RejectReason::InvalidVehicleId, 1),
        (RejectReason::UnsupportedVersion, 1),
        (RejectReason::NonFiniteInput, 1),
        (RejectReason::ImplausibleInput, 1),
        (RejectReason::OutOfOrder, 1),
        (RejectReason::Duplicate, 2),
    ];
    let status = client
        .status_until("every rejection counted", |s| {
            want.iter().all(|(r, n)| s.counters.get(r) == Some(n))
        })
        .await;
    assert_eq!(status.counters.len(), want.len(), "{:?}", status.counters);
    assert_eq!(status.vehicles, 2, "bad@1 never became a vehicle");

    // bad-1's events name each reason (first the decode failures, in order).
    for reason in [
        RejectReason::MalformedPayload,
        RejectReason::Truncated,
        RejectReason::Oversized,
        RejectReason::WrongEncoding,
    ] {
        let event = events
            .event_where(reason.as_str(), |e| {
                matches!(e.kind, EventKind::SampleRejected { .. })
            })
            .await;
        assert_eq!(
            event.kind,
            EventKind::SampleRejected { reason },
            "{}",
            event.message
        );
    }
    server.shutdown().await.expect("shutdown");
}

/// docs/PROTOCOL.md §2, where a bad vehicle id is rejected: ids that Zenoh
/// reads as several chunks or a verbatim chunk reach nobody and are never
/// counted; ids that break Zenoh's key rules are refused by the sender's
/// own library; any other bad id, the wildcard `*` included, reaches the
/// service and is counted once per put as `invalid_vehicle_id`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn where_a_bad_vehicle_id_is_rejected() {
    let dir = TempDir::new("bad-ids");
    let port = free_port();
    let server = Server::start(server_config(port, &dir.path("state.redb")))
        .await
        .expect("start");
    let client = Client::connect(port, "test-1").await;
    let (valid, postcard) = codec::encode(&SampleBatch::new(vec![sample(0)])).expect("encode");

    for refused in ["a?b", "a#b", "a$b", "$*", ""] {
        let put = client.session.put(key(refused), valid.clone()).await;
        assert!(put.is_err(), "Zenoh accepted a put on {:?}", key(refused));
    }
    for never_delivered in ["a/b", "@verbatim"] {
        client
            .put_raw(&key(never_delivered), valid.clone(), Some(&postcard))
            .await;
    }
    // Puts from one session arrive in order: once the last is counted, the
    // ones before it have been seen (or not) too.
    client.put_raw(&key("*"), valid.clone(), Some(&postcard)).await;
    client
        .put_raw(&key("with space"), valid.clone(), Some(&postcard))
        .await;
    let status = client
        .status_until("the wildcard and the id with a space counted", |s| {
            s.counters.get(&RejectReason::InvalidVehicleId) == Some(&2)
        })
        .await;
    assert_eq!(status.counters.len(), 1, "{:?}", status.counters);
    assert_eq!(status.samples_in, 0);
    assert_eq!(status.vehicles, 0);
    server.shutdown().await.expect("shutdown");
}
