//! The client against a minimal fake service (`tests/fake/`): publishing,
//! subscriptions, every query, the service's error replies, both codecs,
//! timeouts and connection failures. The real end-to-end tests against
//! `sideslip serve` live in the workspace's `tests/`.

mod fake;

use std::sync::atomic::Ordering;
use std::time::Duration;

use fake::FakeService;
use sideslip_client::{
    Client, ClientConfig, Codec, Error, ErrorCode, EventKind, FilterKind, Sample, Subscription,
    VehicleConfig, VehicleId,
};
use sideslip_proto::Message;

/// How long a test waits for something that should arrive.
const PATIENCE: Duration = Duration::from_secs(10);

fn config_for(endpoint: &str, codec: Codec) -> ClientConfig {
    ClientConfig {
        endpoints: vec![endpoint.to_owned()],
        codec,
        query_timeout: Duration::from_secs(3),
        ..ClientConfig::default()
    }
}

async fn connect(fake: &FakeService, codec: Codec) -> Client {
    Client::connect(config_for(&fake.endpoint, codec))
        .await
        .expect("connect to the fake service")
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("valid id")
}

fn samples(t0_us: i64, n: usize) -> Vec<Sample> {
    (0..n)
        .map(|i| Sample {
            t_us: t0_us + 10_000 * i as i64,
            steer: 0.01,
            ax: 0.1,
            yaw_rate: Some(0.001 * i as f64),
            ay: None,
            speed: Some(20.0 + i as f64),
        })
        .collect()
}

async fn next<T: Message>(sub: &Subscription<T>) -> sideslip_client::Result<(VehicleId, T)> {
    tokio::time::timeout(PATIENCE, sub.recv())
        .await
        .expect("a message within the patience")
        .expect("the subscription is open")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn published_batches_come_back_as_estimates_in_order() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;
    let car = id("car-7");
    let estimates = client.subscribe_estimates(Some(&car)).await.expect("subscribe");
    let events = client.subscribe_events(None).await.expect("subscribe events");

    let batches: Vec<Vec<Sample>> = (0..3).map(|b| samples(b * 40_000, 4)).collect();
    for batch in &batches {
        client.publish(&car, batch).await.expect("publish");
    }
    for sent in &batches {
        let (vehicle, got) = next(&estimates).await.expect("decodable");
        assert_eq!(vehicle, car);
        let times: Vec<i64> = got.estimates.iter().map(|e| e.t_us).collect();
        let expected: Vec<i64> = sent.iter().map(|s| s.t_us).collect();
        assert_eq!(times, expected);
        assert_eq!(got.estimates[1].speed, sent[1].speed.expect("set"));
    }
    let (vehicle, event) = next(&events).await.expect("decodable");
    assert_eq!(vehicle, car);
    assert_eq!(event.kind, EventKind::FilterCreated);
    assert_eq!(event.t_us, Some(0));
    client.close().await.expect("close");
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wildcard_subscription_names_each_vehicle_and_keeps_its_order() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;
    let estimates = client.subscribe_estimates(None).await.expect("subscribe");
    let (a, b) = (id("truck.a"), id("truck_b"));
    for round in 0..5 {
        client
            .publish(&a, &samples(round * 20_000, 2))
            .await
            .expect("publish a");
        client
            .publish(&b, &samples(round * 20_000 + 5, 2))
            .await
            .expect("publish b");
    }
    let mut seen_a = Vec::new();
    let mut seen_b = Vec::new();
    for _ in 0..10 {
        let (vehicle, batch) = next(&estimates).await.expect("decodable");
        let times = batch.estimates.iter().map(|e| e.t_us);
        match vehicle.as_str() {
            "truck.a" => seen_a.extend(times),
            "truck_b" => seen_b.extend(times),
            other => panic!("estimate for unexpected vehicle {other}"),
        }
    }
    let expected_a: Vec<i64> = (0..5)
        .flat_map(|r| samples(r * 20_000, 2))
        .map(|s| s.t_us)
        .collect();
    let expected_b: Vec<i64> = (0..5)
        .flat_map(|r| samples(r * 20_000 + 5, 2))
        .map(|s| s.t_us)
        .collect();
    assert_eq!(seen_a, expected_a);
    assert_eq!(seen_b, expected_b);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_config_status_and_instances_decode() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;

    assert_eq!(
        client.state(&id("car-1")).await.expect("state"),
        fake::state_of("car-1")
    );
    let states = client.states().await.expect("states");
    let names: Vec<&str> = states.iter().map(|s| s.vehicle_id.as_str()).collect();
    assert_eq!(names, fake::KNOWN);

    assert_eq!(
        client.config(&id("car-1")).await.expect("config"),
        fake::default_config()
    );
    let mut change = VehicleConfig::default();
    change.filter.kind = Some(FilterKind::Ckf);
    let applied = client
        .set_config(&id("car-1"), &change)
        .await
        .expect("set config");
    assert_eq!(applied.filter.kind, Some(FilterKind::Ckf));
    assert_eq!(
        applied.filter.window,
        Some(30),
        "untouched fields keep their value"
    );
    assert_eq!(client.config(&id("car-1")).await.expect("config"), applied);

    assert_eq!(client.status().await.expect("status"), vec![fake::status()]);
    let instances = client.instances().await.expect("instances");
    let names: Vec<&str> = instances.iter().map(|i| i.as_str()).collect();
    assert_eq!(names, [fake::INSTANCE]);
    let maps = client.shard_maps().await.expect("shard maps");
    assert_eq!(maps.len(), 1);
    assert_eq!(
        (maps[0].instance.as_str(), maps[0].count),
        (fake::INSTANCE, fake::SHARD_COUNT)
    );
    assert_eq!(
        (maps[0].served[0].first, maps[0].served[0].last),
        (0, fake::SHARD_COUNT - 1)
    );
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_error_replies_become_service_errors_with_their_message() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;

    match client.state(&id("car-404")).await {
        Err(Error::Service { code, message }) => {
            assert_eq!(code, ErrorCode::UnknownVehicle);
            assert!(message.contains("no vehicle `car-404`"), "{message}");
        }
        other => panic!("expected a service error, got {other:?}"),
    }

    let mut bad = VehicleConfig::default();
    bad.filter.max_gap = Some(-1.0);
    let err = client.set_config(&id("car-1"), &bad).await.unwrap_err();
    assert_eq!(err.service_code(), Some(ErrorCode::InvalidConfig));
    assert!(err.to_string().contains("filter.max_gap must be > 0 s"), "{err}");
    // Nothing was changed.
    assert_eq!(
        client.config(&id("car-1")).await.expect("config"),
        fake::default_config()
    );

    // A non-finite number never leaves the client.
    let mut nan = VehicleConfig::default();
    nan.filter.tolerance = Some(f64::NAN);
    let err = client.set_config(&id("car-1"), &nan).await.unwrap_err();
    assert!(matches!(err, Error::InvalidInput(_)), "{err}");
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_codec_is_used_both_ways() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Json).await;
    let car = id("car-json");
    let estimates = client.subscribe_estimates(Some(&car)).await.expect("subscribe");
    client.publish(&car, &samples(0, 3)).await.expect("publish");
    let (_, batch) = next(&estimates).await.expect("JSON estimates decode");
    assert_eq!(batch.estimates.len(), 3);
    assert_eq!(
        client.state(&id("car-2")).await.expect("state"),
        fake::state_of("car-2")
    );
    let err = client.state(&id("car-404")).await.unwrap_err();
    assert_eq!(err.service_code(), Some(ErrorCode::UnknownVehicle));
    let mut change = VehicleConfig::default();
    change.filter.max_gap = Some(0.25);
    let applied = client.set_config(&id("car-2"), &change).await.expect("set");
    assert_eq!(applied.filter.max_gap, Some(0.25));
    // The sample batch, two state queries and the config set, all JSON.
    assert_eq!(fake.codecs(), vec![Codec::Json; 4]);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undecodable_messages_are_errors_and_the_stream_goes_on() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;
    let estimates = client.subscribe_estimates(None).await.expect("subscribe");
    client
        .publish(&id("garbage"), &samples(0, 1))
        .await
        .expect("publish");
    client
        .publish(&id("car-ok"), &samples(0, 1))
        .await
        .expect("publish");
    match next(&estimates).await {
        Err(Error::Decode { key, .. }) => assert_eq!(key, "sideslip/v1/vehicles/garbage/estimates"),
        other => panic!("expected a decode error, got {other:?}"),
    }
    let (vehicle, batch) = next(&estimates).await.expect("the next one decodes");
    assert_eq!(vehicle.as_str(), "car-ok");
    assert_eq!(batch.estimates.len(), 1);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_sample_published_before_close_arrives() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;
    let car = id("car-close");
    for b in 0..50 {
        client
            .publish(&car, &samples(b * 100_000, 10))
            .await
            .expect("publish");
    }
    client.close().await.expect("close");
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while fake.seen.samples.load(Ordering::SeqCst) < 500 && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(fake.seen.samples.load(Ordering::SeqCst), 500);
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn empty_batches_are_refused_locally() {
    let fake = FakeService::start().await;
    let client = connect(&fake, Codec::Postcard).await;
    let err = client.publish(&id("car-1"), &[]).await.unwrap_err();
    assert!(matches!(err, Error::InvalidInput(_)), "{err}");
    fake.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queries_time_out_when_no_service_answers() {
    let endpoint = fake::free_endpoint();
    let router = fake::open_router(&endpoint).await;
    let client = Client::connect(ClientConfig {
        query_timeout: Duration::from_millis(300),
        ..config_for(&endpoint, Codec::Postcard)
    })
    .await
    .expect("connect to the bare router");

    let err = client.state(&id("car-1")).await.unwrap_err();
    assert!(matches!(err, Error::Timeout { .. }), "{err}");
    let text = err.to_string();
    assert!(text.contains(&format!("on {endpoint} within 300 ms")), "{text}");
    assert!(text.contains("is `sideslip serve` running"), "{text}");
    assert!(matches!(client.status().await, Err(Error::Timeout { .. })));
    assert!(matches!(
        client.config(&id("car-1")).await,
        Err(Error::Timeout { .. })
    ));
    assert_eq!(client.states().await.expect("an empty answer"), vec![]);
    assert_eq!(client.instances().await.expect("no instances"), vec![]);
    let _ = router.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connecting_to_nothing_is_a_connect_error() {
    let endpoint = fake::free_endpoint();
    let err = Client::connect(config_for(&endpoint, Codec::Postcard))
        .await
        .err()
        .expect("nothing listens there");
    assert!(matches!(err, Error::Connect { .. }), "{err}");
    assert!(err.is_unreachable());
    assert!(err.to_string().contains(&endpoint), "{err}");
}
