//! The fleet publisher and subscriber against a stand-in for the service's
//! fleet intake, written with raw Zenoh: a router session on a free loopback
//! port that subscribes to `sideslip/v1/shards/*/samples`, records every
//! `FleetSampleBatch` (so the tests can check the grouping) and, if asked,
//! answers each with two `FleetEstimateBatch`es on the shard's `estimates`
//! key, as two service workers would (with congestion control `Block`, as
//! the service's own publishers: Zenoh's default `Drop` may lose messages
//! under load). The end-to-end test against the real
//! service is `tests/fleet_e2e.rs` of the workspace (after the service's
//! fleet intake is merged).

mod fake;

use std::collections::{BTreeMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fake::{free_endpoint, open_router};
use sideslip_client::proto::codec::{encode_with, Encoding as WireEncoding};
use sideslip_client::proto::keys::{KeyTarget, ShardChannel};
use sideslip_client::{
    shard_of, Client, ClientConfig, Codec, Error, Estimate, FleetEstimateBatch, FleetOptions, FleetPublisher,
    FleetSampleBatch, FleetSubscriber, FleetSubscriberOptions, Sample, ShardSet, VehicleEstimates, VehicleId,
};
use sideslip_proto::{Keys, Limits};
use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::CongestionControl;
use zenoh::Session;

/// How long a test waits for something that should arrive.
const PATIENCE: Duration = Duration::from_secs(10);
/// A tick that does not fire during a test: flushes are explicit.
const NEVER: Duration = Duration::from_secs(3600);

/// One put the stand-in received.
#[derive(Debug, Clone)]
struct Put {
    shard: u32,
    /// The gateway of the key (`…/samples/{gateway}`), if it names one.
    gateway: Option<String>,
    encoding: String,
    batch: FleetSampleBatch,
}

/// The stand-in for the service's fleet intake.
struct FleetStandIn {
    endpoint: String,
    session: Session,
    puts: Arc<Mutex<Vec<Put>>>,
    _token: LivelinessToken,
}

impl FleetStandIn {
    async fn start(echo: bool) -> FleetStandIn {
        let endpoint = free_endpoint();
        let session = open_router(&endpoint).await;
        let keys = Keys::default();
        let subscriber = session
            .declare_subscriber("sideslip/v1/shards/*/samples/**")
            .await
            .expect("declare the fleet intake");
        let puts: Arc<Mutex<Vec<Put>>> = Arc::default();
        let (s, k, p) = (session.clone(), keys.clone(), Arc::clone(&puts));
        tokio::spawn(async move {
            while let Ok(sample) = subscriber.recv_async().await {
                let key = sample.key_expr().as_str().to_owned();
                let (shard, gateway) = match k.parse(&key) {
                    Ok(KeyTarget::Shard { shard, .. }) => (shard, None),
                    Ok(KeyTarget::GatewaySamples { shard, gateway }) => (shard, Some(gateway.into_string())),
                    _ => panic!("the intake got a put on {key}"),
                };
                let encoding = sample.encoding().to_string();
                let batch: FleetSampleBatch = Limits::default()
                    .decode(&sample.payload().to_bytes(), &encoding)
                    .expect("a decodable fleet batch");
                if echo {
                    answer(&s, &k, shard, &encoding, &batch).await;
                }
                p.lock().expect("lock").push(Put {
                    shard,
                    gateway,
                    encoding,
                    batch,
                });
            }
        });
        let token = session
            .liveliness()
            .declare_token("sideslip/v1/service/standin")
            .await
            .expect("declare the liveliness token");
        FleetStandIn {
            endpoint,
            session,
            puts,
            _token: token,
        }
    }

    fn puts(&self) -> Vec<Put> {
        self.puts.lock().expect("lock").clone()
    }

    fn samples_received(&self) -> usize {
        self.puts().iter().map(|p| p.batch.sample_count()).sum()
    }

    /// Waits until `n` samples arrived; fails after the patience.
    async fn wait_samples(&self, n: usize) -> Vec<Put> {
        let deadline = tokio::time::Instant::now() + PATIENCE;
        while self.samples_received() < n {
            assert!(
                tokio::time::Instant::now() < deadline,
                "only {} of {n} samples arrived within {PATIENCE:?}",
                self.samples_received()
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        self.puts()
    }

    /// Puts a fleet estimate batch on `shard`'s estimates key.
    async fn put_estimates(&self, shard: u32, entries: &[(&str, &[i64])], codec: Codec) {
        let batch = FleetEstimateBatch::new(
            entries
                .iter()
                .map(|(v, times)| VehicleEstimates {
                    vehicle_id: (*v).to_owned(),
                    estimates: times.iter().map(|&t| estimate(t)).collect(),
                })
                .collect(),
        );
        let (payload, encoding) = encode_with(&batch, codec).expect("encodes");
        self.session
            .put(Keys::default().shard(shard, ShardChannel::Estimates), payload)
            .encoding(Encoding::from(encoding))
            .congestion_control(CongestionControl::Block)
            .await
            .expect("put estimates");
    }
}

/// Answers a fleet sample batch as two workers would: two estimate batches.
async fn answer(session: &Session, keys: &Keys, shard: u32, encoding: &str, batch: &FleetSampleBatch) {
    let codec = WireEncoding::parse(encoding).expect("a protocol encoding").codec;
    let entries: Vec<VehicleEstimates> = batch
        .vehicles
        .iter()
        .map(|v| VehicleEstimates {
            vehicle_id: v.vehicle_id.clone(),
            estimates: v.samples.iter().map(|s| estimate(s.t_us)).collect(),
        })
        .collect();
    let half = entries.len() / 2;
    for part in [&entries[..half], &entries[half..]] {
        let out = FleetEstimateBatch::new(part.to_vec());
        let (payload, enc) = encode_with(&out, codec).expect("encodes");
        session
            .put(keys.shard(shard, ShardChannel::Estimates), payload)
            .encoding(Encoding::from(enc))
            .congestion_control(CongestionControl::Block)
            .await
            .expect("put estimates");
    }
}

fn estimate(t_us: i64) -> Estimate {
    Estimate {
        t_us,
        yaw_rate: 0.0,
        beta: 0.001,
        speed: 20.0,
        covariance: [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
        nis: None,
        iterations: 1,
        flags: 1,
    }
}

async fn connect(standin: &FleetStandIn, codec: Codec) -> Client {
    let client = Client::connect(ClientConfig {
        endpoints: vec![standin.endpoint.clone()],
        codec,
        query_timeout: Duration::from_secs(3),
        ..ClientConfig::default()
    })
    .await
    .expect("connect to the stand-in");
    // A round trip to the router: declarations made before it are in place.
    assert_eq!(client.instances().await.expect("liveliness").len(), 1);
    client
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("valid id")
}

fn sample(t_us: i64) -> Sample {
    Sample {
        t_us,
        steer: 0.01,
        ax: 0.0,
        yaw_rate: Some(0.0),
        ay: None,
        speed: Some(20.0),
    }
}

/// `vehicles` vehicles with `per_vehicle` samples each, by id.
fn fleet(vehicles: usize, per_vehicle: usize) -> BTreeMap<String, Vec<Sample>> {
    (0..vehicles)
        .map(|v| {
            let samples = (0..per_vehicle)
                .map(|k| sample(10_000 * k as i64 + v as i64))
                .collect();
            (format!("car-{v}"), samples)
        })
        .collect()
}

/// The samples of each vehicle over all puts, in arrival order.
fn regroup(puts: &[Put]) -> BTreeMap<String, Vec<Sample>> {
    let mut out: BTreeMap<String, Vec<Sample>> = BTreeMap::new();
    for put in puts {
        for entry in &put.batch.vehicles {
            out.entry(entry.vehicle_id.clone())
                .or_default()
                .extend(entry.samples.iter().cloned());
        }
    }
    out
}

fn options(shard_count: u32, period: Duration, max_samples: usize) -> FleetOptions {
    FleetOptions {
        shard_count,
        period,
        max_samples,
        ..FleetOptions::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_put_per_shard_with_each_vehicle_in_its_shard_and_in_order() {
    for codec in [Codec::Postcard, Codec::Json] {
        let standin = FleetStandIn::start(false).await;
        let client = connect(&standin, codec).await;
        let sent = fleet(300, 3);
        let publisher = FleetPublisher::new(&client, options(16, NEVER, 10_000))
            .await
            .expect("publisher");
        for k in 0..3 {
            // Interleaved, as a gateway receives them.
            for (vehicle, samples) in &sent {
                publisher.add(&id(vehicle), &samples[k..=k]).await.expect("add");
            }
        }
        assert_eq!(publisher.stats().pending, 900);
        let puts = publisher.flush().await.expect("flush");
        let used: HashSet<u32> = sent.keys().map(|v| shard_of(v, 16)).collect();
        assert_eq!(puts, used.len());
        let stats = publisher.stats();
        assert_eq!(
            (stats.pending, stats.samples_put, stats.shards_used),
            (0, 900, used.len())
        );
        let got = standin.wait_samples(900).await;
        let shards: HashSet<u32> = got.iter().map(|p| p.shard).collect();
        assert_eq!(shards, used, "one put per shard used");
        assert_eq!(got.len(), used.len());
        for put in &got {
            assert_eq!(put.encoding, codec.encoding_for::<FleetSampleBatch>());
            let ids: Vec<&str> = put.batch.vehicles.iter().map(|v| v.vehicle_id.as_str()).collect();
            let distinct: HashSet<&str> = ids.iter().copied().collect();
            assert_eq!(ids.len(), distinct.len(), "a vehicle once per batch");
            for vehicle in ids {
                assert_eq!(
                    shard_of(vehicle, 16),
                    put.shard,
                    "{vehicle} in the batch of shard {}",
                    put.shard
                );
            }
        }
        assert_eq!(regroup(&got), sent);
        publisher.close().await.expect("close");
        client.close().await.expect("close the client");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_gateway_id_every_batch_goes_to_the_gateway_s_own_shard_key() {
    let standin = FleetStandIn::start(false).await;
    let client = connect(&standin, Codec::Postcard).await;
    let sent = fleet(40, 2);
    let own_keys = FleetOptions {
        gateway: Some("gw-north".parse().expect("a gateway id")),
        ..options(8, NEVER, 10_000)
    };
    let publisher = FleetPublisher::new(&client, own_keys).await.expect("publisher");
    for (vehicle, samples) in &sent {
        publisher.add(&id(vehicle), samples).await.expect("add");
    }
    publisher.flush().await.expect("flush");
    let got = standin.wait_samples(80).await;
    assert!(!got.is_empty());
    for put in &got {
        assert_eq!(put.gateway.as_deref(), Some("gw-north"), "shard {}", put.shard);
        assert!(put
            .batch
            .vehicles
            .iter()
            .all(|v| shard_of(&v.vehicle_id, 8) == put.shard));
    }
    assert_eq!(regroup(&got), sent);
    publisher.close().await.expect("close");
    // Without one, the plain shard keys.
    let publisher = FleetPublisher::new(&client, options(8, NEVER, 10_000))
        .await
        .expect("publisher");
    publisher
        .add(&id("car-plain"), &sent["car-0"])
        .await
        .expect("add");
    publisher.flush().await.expect("flush");
    let got = standin.wait_samples(82).await;
    let plain: Vec<&Put> = got.iter().filter(|p| p.gateway.is_none()).collect();
    assert_eq!(plain.len(), 1);
    assert_eq!(plain[0].shard, shard_of("car-plain", 8));
    publisher.close().await.expect("close");
    client.close().await.expect("close the client");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_shard_goes_out_at_once_and_no_batch_exceeds_max_samples() {
    let standin = FleetStandIn::start(false).await;
    let client = connect(&standin, Codec::Postcard).await;
    let sent = fleet(2, 12);
    let (a, b) = (&sent["car-0"], &sent["car-1"]);
    let publisher = FleetPublisher::new(&client, options(1, NEVER, 5))
        .await
        .expect("publisher");
    publisher.add(&id("car-0"), &a[..3]).await.expect("add");
    assert_eq!((publisher.stats().batches_put, publisher.stats().pending), (0, 3));
    publisher.add(&id("car-1"), b).await.expect("add"); // 15 pending: three full batches at once
    assert_eq!((publisher.stats().batches_put, publisher.stats().pending), (3, 0));
    publisher.add(&id("car-0"), &a[3..]).await.expect("add"); // 9: one full batch, 4 left
    assert_eq!((publisher.stats().batches_put, publisher.stats().pending), (4, 4));
    publisher.close().await.expect("close puts the rest");
    let got = standin.wait_samples(24).await;
    let sizes: Vec<usize> = got.iter().map(|p| p.batch.sample_count()).collect();
    assert_eq!(sizes, [5, 5, 5, 5, 4]);
    assert_eq!(regroup(&got), sent);
    client.close().await.expect("close the client");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_tick_sends_without_a_flush() {
    let standin = FleetStandIn::start(false).await;
    let client = connect(&standin, Codec::Postcard).await;
    let publisher = FleetPublisher::new(&client, options(256, Duration::from_millis(20), 1000))
        .await
        .expect("publisher");
    publisher.add(&id("car-1"), &[sample(0)]).await.expect("add");
    let got = standin.wait_samples(1).await;
    assert_eq!(got[0].shard, shard_of("car-1", 256));
    assert_eq!(publisher.stats().pending, 0);
    publisher.close().await.expect("close");
    client.close().await.expect("close the client");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_options_are_refused_with_what_to_do() {
    let standin = FleetStandIn::start(false).await;
    let client = connect(&standin, Codec::Postcard).await;
    for (bad, expected) in [
        (
            options(256, NEVER, 0),
            "max_samples = 0 is out of range: give 1 to 10000",
        ),
        (options(256, NEVER, 10_001), "max_samples = 10001"),
        (options(256, Duration::ZERO, 10), "period must be positive"),
        (
            options(0, NEVER, 10),
            "shard count 0 is out of range: give 1 to 65536",
        ),
    ] {
        match FleetPublisher::new(&client, bad).await {
            Err(Error::InvalidInput(message)) => assert!(message.contains(expected), "{message}"),
            Err(other) => panic!("expected InvalidInput, got {other}"),
            Ok(_) => panic!("accepted {expected}"),
        }
    }
    let shards = ShardSet::parse("0-3", 16).expect("valid");
    let wrong_count = FleetSubscriberOptions {
        shards: Some(shards),
        ..FleetSubscriberOptions::default()
    };
    let Err(Error::InvalidInput(message)) = FleetSubscriber::new(&client, wrong_count).await else {
        panic!("a 16-shard set with the default 256 shards was accepted");
    };
    assert!(message.contains("shard count is 256"), "{message}");
    client.close().await.expect("close the client");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_sample_comes_back_as_its_vehicles_estimate_in_order() {
    for codec in [Codec::Postcard, Codec::Json] {
        let standin = FleetStandIn::start(true).await;
        let client = connect(&standin, codec).await;
        let subscriber = FleetSubscriber::new(&client, FleetSubscriberOptions::default())
            .await
            .expect("subscribe");
        assert_eq!(subscriber.key_exprs(), ["sideslip/v1/shards/*/estimates"]);
        client.instances().await.expect("a round trip after subscribing");
        let sent = fleet(200, 20);
        let publisher = FleetPublisher::new(&client, options(256, Duration::from_millis(5), 300))
            .await
            .expect("publisher");
        for k in 0..20 {
            for (vehicle, samples) in &sent {
                publisher.add(&id(vehicle), &samples[k..=k]).await.expect("add");
            }
        }
        publisher.close().await.expect("close");
        let mut got: BTreeMap<String, Vec<i64>> = BTreeMap::new();
        let mut received = 0;
        while received < 200 * 20 {
            let next = tokio::time::timeout(PATIENCE, subscriber.recv())
                .await
                .unwrap_or_else(|_| {
                    panic!(
                        "{received} of 4000 estimates within {PATIENCE:?} ({} samples reached the stand-in)",
                        standin.samples_received()
                    )
                })
                .expect("open")
                .expect("decodable");
            received += next.1.len();
            got.entry(next.0.as_str().to_owned())
                .or_default()
                .extend(next.1.iter().map(|e| e.t_us));
        }
        let expected: BTreeMap<String, Vec<i64>> = sent
            .iter()
            .map(|(v, s)| (v.clone(), s.iter().map(|s| s.t_us).collect()))
            .collect();
        assert_eq!(got, expected);
        assert!(standin.puts().iter().all(|p| p.batch.sample_count() <= 300));
        client.close().await.expect("close the client");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_subscriber_follows_only_its_vehicles_shards_and_skips_bad_batches() {
    let standin = FleetStandIn::start(false).await;
    let client = connect(&standin, Codec::Postcard).await;
    let wanted = "car-7";
    let home = shard_of(wanted, 256);
    let other = (home + 1) % 256;
    let subscriber = FleetSubscriber::new(
        &client,
        FleetSubscriberOptions {
            vehicles: Some(vec![id(wanted)]),
            ..FleetSubscriberOptions::default()
        },
    )
    .await
    .expect("subscribe");
    assert_eq!(
        subscriber.key_exprs(),
        [format!("sideslip/v1/shards/{home}/estimates")]
    );
    let sentinel = FleetSubscriber::new(
        &client,
        FleetSubscriberOptions {
            shards: Some(ShardSet::parse(&other.to_string(), 256).expect("valid")),
            ..FleetSubscriberOptions::default()
        },
    )
    .await
    .expect("subscribe");
    client.instances().await.expect("a round trip after subscribing");

    // Everything below goes over one link in order: what is put before the
    // sentinel arrives before it, if it arrives at all.
    standin
        .put_estimates(other, &[(wanted, &[99])], Codec::Postcard)
        .await;
    standin
        .put_estimates(home, &[("car-8", &[0]), (wanted, &[1, 2])], Codec::Json)
        .await;
    standin
        .session
        .put(
            Keys::default().shard(home, ShardChannel::Estimates),
            b"garbage".to_vec(),
        )
        .encoding(Encoding::from("application/json"))
        .congestion_control(CongestionControl::Block)
        .await
        .expect("put garbage");
    standin
        .put_estimates(home, &[("bad/id", &[5]), (wanted, &[3])], Codec::Postcard)
        .await;
    standin
        .put_estimates(other, &[("sentinel", &[0])], Codec::Postcard)
        .await;

    let recv = || async {
        tokio::time::timeout(PATIENCE, subscriber.recv())
            .await
            .expect("within the patience")
            .expect("open")
    };
    let (vehicle, estimates) = recv().await.expect("decodable");
    assert_eq!(
        (
            vehicle.as_str(),
            estimates.iter().map(|e| e.t_us).collect::<Vec<_>>()
        ),
        (wanted, vec![1, 2])
    );
    assert!(
        matches!(recv().await, Err(Error::Decode { .. })),
        "garbage is an error"
    );
    let (vehicle, estimates) = recv().await.expect("the stream goes on");
    assert_eq!((vehicle.as_str(), estimates[0].t_us), (wanted, 3));
    assert_eq!(subscriber.invalid_entries(), 1);
    // The sentinel subscriber saw both of its shard's batches; by then the
    // first subscriber had everything of its own shard.
    let first = tokio::time::timeout(PATIENCE, sentinel.recv())
        .await
        .expect("in time")
        .expect("open");
    assert_eq!(first.expect("decodable").0.as_str(), wanted);
    let last = tokio::time::timeout(PATIENCE, sentinel.recv())
        .await
        .expect("in time")
        .expect("open");
    assert_eq!(last.expect("decodable").0.as_str(), "sentinel");
    assert!(
        tokio::time::timeout(Duration::from_millis(200), subscriber.recv())
            .await
            .is_err(),
        "nothing else for car-7's subscriber"
    );
    client.close().await.expect("close the client");
}
