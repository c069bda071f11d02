//! The shard keys (`docs/PROTOCOL.md` §15): fleet batches of several
//! vehicles in, `FleetEstimateBatch`es out that equal the per-vehicle
//! path's estimates bit for bit; per-entry validation (a wrong-shard entry
//! and an invalid id counted per sample while the batch's other entries are
//! estimated); shards the instance does not serve ignored; the shard map
//! and the shard liveliness token; the gateways' own shard keys
//! (`…/samples/{gateway}`) and, with the fleet file, the ownership check.

use std::collections::BTreeMap;

use sideslip_estimator::{flags, FilterKind, Tracker, TrackerConfig};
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

/// The filter kinds of [`lanes_carry_mixed_kinds_rare_branches_config_sets_and_restarts_bit_for_bit`]'s
/// vehicles: kinds the lanes kernel covers and kinds it does not, mixed in
/// the blocks.
const MIXED_KINDS: [FilterKind; 12] = [
    FilterKind::ImccAickf,
    FilterKind::Ckf,
    FilterKind::Srckf,
    FilterKind::Ekf,
    FilterKind::Aickf,
    FilterKind::ImccAickf,
    FilterKind::Ckf,
    FilterKind::Ukf,
    FilterKind::ImccAickfSqrt,
    FilterKind::ImccAickf,
    FilterKind::MccCkf,
    FilterKind::ImccAickf,
];

/// Vehicle `v`'s samples with the rare branches: a gap beyond `max_gap`, a
/// low-speed stretch, a NaN steering angle, a duplicate time, and for
/// vehicle 2 a clock that goes back 30 s (a clock reset).
fn with_hazards(v: usize, mut samples: Vec<Sample>) -> Vec<Sample> {
    for (k, s) in samples.iter_mut().enumerate() {
        if k >= 150 {
            s.t_us += 1_000_000;
        }
        if (200..215).contains(&k) {
            s.speed = Some(1.0);
        }
        if v == 2 && k < 400 {
            s.t_us += 30_000_000;
        }
    }
    samples[250].steer = f64::NAN;
    samples[260].t_us = samples[259].t_us;
    samples
}

/// Sets vehicle `id`'s filter kind (JSON config set) and waits for the reply.
async fn set_kind(client: &Client, id: &str, kind: FilterKind) {
    let body = format!(r#"{{"version": 1, "filter": {{"kind": "{}"}}}}"#, kind.name());
    client
        .query_one::<sideslip_proto::VehicleConfig>(
            &format!("sideslip/v1/vehicles/{id}/config"),
            Some((body.into_bytes(), "application/json".to_owned())),
        )
        .await
        .unwrap_or_else(|e| panic!("config set of {id}: {e:?}"));
}

/// The workers step their vehicles in lanes (issue 11): a fleet of one
/// shard's vehicles of mixed filter kinds, on the shard key and (under
/// other ids, so in other shards' lanes, one lane stepped at a time) on the
/// per-vehicle keys, with gaps, low speed, rejections and a clock reset, a
/// config change to another kind mid-stream, and a checkpoint and restart
/// mid-stream: every estimate equals an in-process `Tracker`'s bit for bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lanes_carry_mixed_kinds_rare_branches_config_sets_and_restarts_bit_for_bit() {
    let dir = TempDir::new("fleet-lanes");
    let db = dir.path("state.redb");
    let (shard, fleet) = one_shard_fleet(MIXED_KINDS.len());
    let fleet: Vec<(String, Vec<Sample>)> = fleet
        .into_iter()
        .enumerate()
        .map(|(v, (id, samples))| (id, with_hazards(v, samples)))
        .collect();
    let len = fleet[0].1.len();
    // Phases: [0, 200) and [200, 420) before the restart, the rest after;
    // vehicles 0 and 3 change kind between the first two.
    let phases = [0..200, 200..420, 420..len];
    let changes = [(0, FilterKind::Ckf), (3, FilterKind::Srckf)];
    let mut trackers: Vec<Tracker> = MIXED_KINDS
        .iter()
        .map(|k| Tracker::new(TrackerConfig::with_kind(*k)).expect("config"))
        .collect();
    let mut by_fleet: BTreeMap<String, Vec<Estimate>> = BTreeMap::new();
    let mut by_vehicle: BTreeMap<String, Vec<Estimate>> = BTreeMap::new();
    let mut want: Vec<Vec<Estimate>> = vec![Vec::new(); fleet.len()];
    let mut server = None;
    let mut client = None;
    for (phase, range) in phases.iter().enumerate() {
        if phase != 1 {
            // The start, and the restart from the checkpoints.
            if let Some(old) = server.take() {
                let old: Server = old;
                old.shutdown().await.expect("shutdown");
            }
            let port = free_port();
            let mut config = server_config(port, &db);
            config.shard_count = SHARDS;
            server = Some(Server::start(config).await.expect("start"));
            client = Some(Client::connect(port, "test-1").await);
        }
        let client = client.as_ref().expect("a client");
        if phase == 0 {
            for ((id, _), kind) in fleet.iter().zip(MIXED_KINDS) {
                set_kind(client, id, kind).await;
                set_kind(client, &format!("{id}-pv"), kind).await;
            }
        }
        if phase == 1 {
            for (v, kind) in changes {
                set_kind(client, &fleet[v].0, kind).await;
                set_kind(client, &format!("{}-pv", fleet[v].0), kind).await;
                trackers[v] = Tracker::new(TrackerConfig::with_kind(kind)).expect("config");
            }
        }
        let mut fleet_sub = client.subscribe("sideslip/v1/shards/*/estimates").await;
        let mut vehicle_sub = client.subscribe("sideslip/v1/vehicles/*/estimates").await;
        let mut expected = 0;
        for (v, (_, samples)) in fleet.iter().enumerate() {
            for (k, wire) in samples[range.clone()].iter().enumerate() {
                let sample = sideslip_convert::sample_from_wire(wire);
                if v == 2 && range.start + k == 400 {
                    trackers[v].restart_track();
                }
                if let Ok(e) = trackers[v].step(&sample) {
                    want[v].push(sideslip_convert::wire_estimate(&e));
                    expected += 1;
                }
            }
        }
        for start in range.clone().step_by(40) {
            let end = (start + 40).min(range.end);
            let entries = fleet
                .iter()
                .map(|(id, samples)| (id.clone(), samples[start..end].to_vec()))
                .collect();
            put_fleet(client, shard, entries, Codec::Postcard).await;
        }
        for (id, samples) in &fleet {
            client
                .put_all(&format!("{id}-pv"), &samples[range.clone()], 40, Codec::Postcard)
                .await;
        }
        for (id, got) in fleet_estimates(&mut fleet_sub, expected).await {
            by_fleet.entry(id).or_default().extend(got);
        }
        for (key, got) in vehicle_sub.estimates(expected).await {
            by_vehicle.entry(key).or_default().extend(got);
        }
        if phase == 1 {
            // Each vehicle's duplicate and NaN, on both keys.
            let status = client.status().await;
            let n = 2 * fleet.len() as u64;
            assert_eq!(
                status.counters.get(&RejectReason::Duplicate),
                Some(&n),
                "{:?}",
                status.counters
            );
            assert_eq!(
                status.counters.get(&RejectReason::NonFiniteInput),
                Some(&n),
                "{:?}",
                status.counters
            );
        }
    }
    for (v, (id, _)) in fleet.iter().enumerate() {
        let what = format!("{id} ({})", MIXED_KINDS[v].name());
        assert_bit_identical(&by_fleet[id], &want[v], &what);
        let key = format!("sideslip/v1/vehicles/{id}-pv/estimates");
        assert_bit_identical(&by_vehicle[&key], &want[v], &format!("{what}, per-vehicle key"));
    }
    let flagged = |bit: u32| want.iter().flatten().filter(|e| e.flags & bit != 0).count();
    assert!(
        flagged(flags::GAP_RESET) >= fleet.len() && flagged(flags::LOW_SPEED) >= fleet.len(),
        "the rare branches were taken"
    );
    server.expect("a server").shutdown().await.expect("shutdown");
}
