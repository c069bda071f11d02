//! The shard keys (`docs/PROTOCOL.md` §15): fleet batches of several
//! vehicles in, `FleetEstimateBatch`es out that equal the per-vehicle
//! path's estimates bit for bit; per-entry validation (a wrong-shard entry
//! and an invalid id counted per sample while the batch's other entries are
//! estimated); shards the instance does not serve ignored; the shard map
//! and the shard liveliness token; the gateways' own shard keys
//! (`…/samples/{gateway}`) and, with the fleet file, the ownership check.

use std::collections::BTreeMap;

use sideslip_estimator::TrackerConfig;
use sideslip_proto::{
    codec, shard_of, Codec, Estimate, EventKind, FleetEstimateBatch, FleetSampleBatch, RejectReason, Sample,
    SampleBatch, ShardMap, ShardRange, VehicleSamples, VehicleState,
};
use sideslip_service::serve::Server;

use crate::common::*;

/// The deployment's shard count in these tests: small, so that a handful
/// of simulated vehicles share a shard.
const SHARDS: u32 = 4;

/// Puts a fleet batch on shard `shard`'s samples key.
async fn put_fleet(client: &Client, shard: u32, entries: Vec<(String, Vec<Sample>)>, codec: Codec) {
    put_fleet_on(
        client,
        &format!("sideslip/v1/shards/{shard}/samples"),
        entries,
        codec,
    )
    .await;
}

/// Puts a fleet batch on `key`.
async fn put_fleet_on(client: &Client, key: &str, entries: Vec<(String, Vec<Sample>)>, codec: Codec) {
    let batch = FleetSampleBatch::new(
        entries
            .into_iter()
            .map(|(vehicle_id, samples)| VehicleSamples { vehicle_id, samples })
            .collect(),
    );
    let (bytes, encoding) = codec::encode_with(&batch, codec).expect("encode");
    client.put_raw(key, bytes, Some(&encoding)).await;
}

/// Fleet estimates until `n` have arrived, by vehicle in arrival order.
async fn fleet_estimates(sub: &mut Subscription, n: usize) -> BTreeMap<String, Vec<Estimate>> {
    let mut got: BTreeMap<String, Vec<Estimate>> = BTreeMap::new();
    let mut count = 0;
    while count < n {
        let msg = sub
            .next(&format!("fleet estimates ({count} of {n} so far)"))
            .await;
        let batch: FleetEstimateBatch = msg.decode();
        for v in batch.vehicles {
            count += v.estimates.len();
            got.entry(v.vehicle_id).or_default().extend(v.estimates);
        }
    }
    got
}

/// `n` simulated vehicles of the same shard, and that shard.
fn one_shard_fleet(n: usize) -> (u32, Vec<(String, Vec<Sample>)>) {
    let fleet = simulated_fleet(8 * n as u64);
    let shard = shard_of(&fleet[0].0, SHARDS);
    let same: Vec<_> = fleet
        .into_iter()
        .filter(|(id, _)| shard_of(id, SHARDS) == shard)
        .take(n)
        .collect();
    assert_eq!(same.len(), n, "enough simulated vehicles of shard {shard}");
    (shard, same)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_batches_are_estimated_like_the_per_vehicle_path_bit_for_bit() {
    let dir = TempDir::new("fleet-bits");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.shard_count = SHARDS;
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut fleet_sub = client.subscribe("sideslip/v1/shards/*/estimates").await;
    let mut vehicle_sub = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
    let (shard, fleet) = one_shard_fleet(3);
    let total: usize = fleet.iter().map(|(_, s)| s.len()).sum();

    // The same samples, once in fleet batches (each vehicle's next 50 in
    // every batch), once on each vehicle's own key under another id.
    let chunks = fleet[0].1.len().div_ceil(50);
    for k in 0..chunks {
        let entries = fleet
            .iter()
            .map(|(id, samples)| {
                let end = (50 * (k + 1)).min(samples.len());
                (id.clone(), samples[50 * k..end].to_vec())
            })
            .collect();
        put_fleet(&client, shard, entries, Codec::Postcard).await;
    }
    for (id, samples) in &fleet {
        client
            .put_all(&format!("{id}-pv"), samples, 50, Codec::Postcard)
            .await;
    }
    let by_fleet = fleet_estimates(&mut fleet_sub, total).await;
    let by_vehicle = vehicle_sub.estimates(total).await;
    for (id, samples) in &fleet {
        let pv_key = format!("sideslip/v1/vehicles/{id}-pv/estimates");
        let per_vehicle = &by_vehicle
            .iter()
            .find(|(k, _)| *k == pv_key)
            .unwrap_or_else(|| panic!("no per-vehicle estimates of {id}"))
            .1;
        assert_bit_identical(&by_fleet[id], per_vehicle, id);
        assert_bit_identical(&by_fleet[id], &reference(samples, TrackerConfig::default()), id);
    }
    // State queries work per vehicle id for a vehicle of the shard keys.
    let (key, state) = client
        .query_one::<VehicleState>(&format!("sideslip/v1/vehicles/{}/state", fleet[0].0), None)
        .await
        .expect("state of a fleet vehicle");
    assert!(key.ends_with("/state") && state.last.is_some(), "{state:?}");
    let status = client.status().await;
    assert_eq!(status.samples_in, 2 * total as u64);
    assert_eq!(status.estimates_out, 2 * total as u64);
    server.shutdown().await.expect("shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_entries_are_counted_per_sample_and_unserved_shards_ignored() {
    let dir = TempDir::new("fleet-entries");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.shard_count = SHARDS;
    let (shard, good) = one_shard_fleet(2);
    let served = if shard < 2 { "0-1" } else { "2-3" };
    config.shards = served.to_owned();
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/shards/*/estimates").await;
    let mut events = client
        .subscribe(&format!("sideslip/v1/shards/{shard}/events"))
        .await;

    // A vehicle of another shard (wrong here), and one of a shard this
    // instance does not serve (ignored there).
    let other = (0..)
        .map(|k| format!("other-{k}"))
        .find(|id| shard_of(id, SHARDS) != shard)
        .expect("an id of another shard");
    let unserved_shard = (0..SHARDS)
        .find(|s| !served_contains(served, *s))
        .expect("an unserved shard");
    let unserved = (0..)
        .map(|k| format!("away-{k}"))
        .find(|id| shard_of(id, SHARDS) == unserved_shard)
        .expect("an id of the unserved shard");
    let samples = &good[0].1[..20];
    put_fleet(
        &client,
        shard,
        vec![
            (good[0].0.clone(), samples.to_vec()),
            (other.clone(), samples[..7].to_vec()),
            ("bad*id".to_owned(), samples[..3].to_vec()),
            (good[1].0.clone(), samples.to_vec()),
        ],
        Codec::Postcard,
    )
    .await;
    put_fleet(
        &client,
        unserved_shard,
        vec![(unserved.clone(), samples.to_vec())],
        Codec::Postcard,
    )
    .await;

    let got = fleet_estimates(&mut estimates, 40).await;
    assert_eq!(got.len(), 2, "only the two good vehicles: {:?}", got.keys());
    assert_eq!(got[&good[0].0].len() + got[&good[1].0].len(), 40);
    let rejected = events
        .event_where("wrong_shard event", |e| {
            e.kind
                == EventKind::SampleRejected {
                    reason: RejectReason::WrongShard,
                }
        })
        .await;
    assert_eq!(rejected.vehicle_id, other);
    let status = client
        .status_until("the rejections counted", |s| s.rejected_total() >= 10)
        .await;
    assert_eq!(status.counters.get(&RejectReason::WrongShard), Some(&7));
    assert_eq!(status.counters.get(&RejectReason::InvalidVehicleId), Some(&3));
    assert_eq!(
        status.samples_in, 50,
        "the unserved shard's batch is not taken in"
    );
    assert_eq!(status.vehicles, 2);
    // Another instance's vehicle: this one leaves the query to it.
    let replies = client
        .query::<VehicleState>(&format!("sideslip/v1/vehicles/{unserved}/state"), None)
        .await;
    assert!(replies.is_empty(), "{replies:?}");
    server.shutdown().await.expect("shutdown");
}

/// With part of the shards, the per-vehicle keys of the other shards'
/// vehicles are another instance's: not taken in, not counted, their state
/// and config queries left unanswered, while the own shards' vehicles are
/// served on the per-vehicle keys as usual.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_part_of_the_shards_the_other_vehicles_per_vehicle_keys_are_left_alone() {
    let dir = TempDir::new("fleet-partial");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.shard_count = SHARDS;
    config.shards = "0-1".to_owned();
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let id_in = |range: std::ops::RangeInclusive<u32>| {
        (0..)
            .map(|k| format!("car-{k}"))
            .find(|id| range.contains(&shard_of(id, SHARDS)))
            .expect("an id")
    };
    let (ours, theirs) = (id_in(0..=1), id_in(2..=3));
    let mut estimates = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
    let samples = &simulated_fleet(1)[0].1[..20];
    for id in [&theirs, &ours] {
        client
            .put_batch(id, &SampleBatch::new(samples.to_vec()), Codec::Postcard)
            .await;
    }
    let got = estimates.estimates(samples.len()).await;
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].0, format!("sideslip/v1/vehicles/{ours}/estimates"));
    let status = client.status().await;
    assert_eq!(
        status.samples_in,
        samples.len() as u64,
        "the other shard's batch is not taken in"
    );
    assert!(status.counters.is_empty(), "{:?}", status.counters);
    assert_eq!(status.vehicles, 1);
    for channel in ["state", "config"] {
        let replies = client
            .query::<VehicleState>(&format!("sideslip/v1/vehicles/{theirs}/{channel}"), None)
            .await;
        assert!(
            replies.is_empty(),
            "{channel} of another instance's vehicle: {replies:?}"
        );
    }
    let (_, state) = client
        .query_one::<VehicleState>(&format!("sideslip/v1/vehicles/{ours}/state"), None)
        .await
        .expect("our vehicle's state");
    assert_eq!(state.samples_accepted, samples.len() as u64);
    server.shutdown().await.expect("shutdown");
}

fn served_contains(served: &str, s: u32) -> bool {
    let (a, b) = served.split_once('-').expect("a range");
    (a.parse::<u32>().expect("first")..=b.parse::<u32>().expect("last")).contains(&s)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_shard_map_and_the_shard_token_name_the_served_shards() {
    let dir = TempDir::new("fleet-map");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.shard_count = 16;
    config.shards = "1/2".to_owned();
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let (key, map) = client
        .query_one::<ShardMap>("sideslip/v1/service/test-1/shards", None)
        .await
        .expect("shard map");
    assert_eq!(key, "sideslip/v1/service/test-1/shards");
    assert_eq!((map.instance.as_str(), map.count), ("test-1", 16));
    assert_eq!(map.served, [ShardRange { first: 8, last: 15 }]);
    // A query on every instance's map is answered on the instance's own key:
    // on the query's wildcard key, two instances' replies would be
    // consolidated into one (cli/tests/shard_instances.rs runs two).
    let (key, _) = client
        .query_one::<ShardMap>("sideslip/v1/service/*/shards", None)
        .await
        .expect("shard map");
    assert_eq!(key, "sideslip/v1/service/test-1/shards");
    let replies = client
        .session
        .liveliness()
        .get("sideslip/v1/service/*/shards/**")
        .timeout(TIMEOUT)
        .await
        .expect("liveliness get");
    let mut tokens = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            tokens.push(sample.key_expr().as_str().to_owned());
        }
    }
    assert_eq!(tokens, ["sideslip/v1/service/test-1/shards/16/8-15"]);
    server.shutdown().await.expect("shutdown");
}

/// With the fleet file (`fleet`): on gateway `gw-a`'s key of a shard it
/// shares with `gw-b`, its entries for `gw-b`'s vehicle and for a vehicle in
/// no gateway's list are rejected as `not_owned` per sample (with an event)
/// while its own two vehicles in the same batch are estimated; every entry on
/// the plain shard key is `not_owned`; `gw-b`'s vehicle on `gw-b`'s key is
/// estimated.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_the_fleet_file_a_gateway_s_key_carries_only_its_own_vehicles() {
    let dir = TempDir::new("fleet-owned");
    let port = free_port();
    let (shard, vehicles) = one_shard_fleet(3);
    let [a1, a2, b1] = [0, 1, 2].map(|k| vehicles[k].0.clone());
    let stranger = (0..)
        .map(|k| format!("stranger-{k}"))
        .find(|id| shard_of(id, SHARDS) == shard)
        .expect("an id of the shard");
    let fleet = dir.path("fleet.csv");
    std::fs::write(
        &fleet,
        format!("vehicle_id,gateway\n{a1},gw-a\n{a2},gw-a\n{b1},gw-b\n"),
    )
    .expect("write the fleet file");
    let mut config = server_config(port, &dir.path("state.redb"));
    config.shard_count = SHARDS;
    config.fleet = Some(fleet);
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/shards/*/estimates").await;
    let mut events = client
        .subscribe(&format!("sideslip/v1/shards/{shard}/events"))
        .await;
    let samples = |k: usize| vehicles[k].1[..20].to_vec();
    let gw = |name: &str| format!("sideslip/v1/shards/{shard}/samples/{name}");

    put_fleet_on(
        &client,
        &gw("gw-a"),
        vec![
            (a1.clone(), samples(0)),
            (b1.clone(), samples(2)[..7].to_vec()),
            (stranger.clone(), samples(0)[..5].to_vec()),
            (a2.clone(), samples(1)),
        ],
        Codec::Postcard,
    )
    .await;
    // On the plain key, which names no gateway: not owned, even a1.
    let later = vehicles[0].1[20..25].to_vec();
    put_fleet(&client, shard, vec![(a1.clone(), later)], Codec::Json).await;
    put_fleet_on(
        &client,
        &gw("gw-b"),
        vec![(b1.clone(), samples(2))],
        Codec::Postcard,
    )
    .await;

    let got = fleet_estimates(&mut estimates, 60).await;
    let counts: BTreeMap<&str, usize> = got.iter().map(|(id, e)| (id.as_str(), e.len())).collect();
    assert_eq!(
        counts,
        BTreeMap::from([(a1.as_str(), 20), (a2.as_str(), 20), (b1.as_str(), 20)]),
        "gw-a's own vehicles and gw-b's vehicle from gw-b, nothing else"
    );
    assert_bit_identical(&got[&b1], &reference(&samples(2), TrackerConfig::default()), &b1);
    let rejected = events
        .event_where("not_owned event", |e| {
            e.kind
                == EventKind::SampleRejected {
                    reason: RejectReason::NotOwned,
                }
                && e.vehicle_id == b1
        })
        .await;
    assert!(
        rejected.message.contains("owned by gateway `gw-b`"),
        "{}",
        rejected.message
    );
    let status = client
        .status_until("the rejections counted", |s| {
            s.counters.get(&RejectReason::NotOwned).copied().unwrap_or(0) >= 17
        })
        .await;
    assert_eq!(
        status.counters.get(&RejectReason::NotOwned),
        Some(&17),
        "7 + 5 + 5"
    );
    assert_eq!(status.rejected_total(), 17, "{:?}", status.counters);
    assert_eq!(status.samples_in, 20 + 7 + 5 + 20 + 5 + 20);
    assert_eq!(status.estimates_out, 60);
    assert_eq!(status.vehicles, 3, "the stranger was never admitted");
    server.shutdown().await.expect("shutdown");
}

/// Without the fleet file a gateway's own shard key is taken like the
/// plain one, for any vehicle of the shard; a bad gateway chunk is counted
/// once as `not_owned`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_fleet_file_a_gateway_s_key_is_taken_like_the_plain_one() {
    let dir = TempDir::new("fleet-gateway-key");
    let port = free_port();
    let mut config = server_config(port, &dir.path("state.redb"));
    config.shard_count = SHARDS;
    let server = Server::start(config).await.expect("start");
    let client = Client::connect(port, "test-1").await;
    let mut estimates = client.subscribe("sideslip/v1/shards/*/estimates").await;
    let (shard, vehicles) = one_shard_fleet(2);
    let entries: Vec<_> = vehicles
        .iter()
        .map(|(id, s)| (id.clone(), s[..10].to_vec()))
        .collect();
    put_fleet_on(
        &client,
        &format!("sideslip/v1/shards/{shard}/samples/gw+bad"),
        entries.clone(),
        Codec::Postcard,
    )
    .await;
    put_fleet_on(
        &client,
        &format!("sideslip/v1/shards/{shard}/samples/any-gateway"),
        entries,
        Codec::Postcard,
    )
    .await;
    let got = fleet_estimates(&mut estimates, 20).await;
    assert_eq!(got.len(), 2);
    assert!(got.values().all(|e| e.len() == 10));
    let status = client
        .status_until("the bad key counted", |s| s.rejected_total() >= 1)
        .await;
    assert_eq!(
        status.counters.get(&RejectReason::NotOwned),
        Some(&1),
        "once, per batch"
    );
    assert_eq!(status.samples_in, 20, "the bad key's batch is not taken in");
    server.shutdown().await.expect("shutdown");
}
