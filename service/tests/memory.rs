//! The memory of one vehicle in the service (issue 11: ≤ 8 KiB per vehicle
//! in memory, IMCC-AICKF with its 30-sample window): a counting global
//! allocator measures the heap each part holds per vehicle once the window
//! is full, and then a whole in-process service's heap per vehicle admitted
//! over Zenoh. Run with `--nocapture` for the breakdown (docs/PERFORMANCE.md,
//! "Memory per vehicle"). It asserts the service's own part (the vehicle's
//! entry in its worker's map and its share of the worker's lanes, where its
//! filter lives) within 5/8 of the 8 KiB; Zenoh's per-vehicle entities and
//! the store's cache are measured and printed.
//!
//! One test, so that nothing else allocates while a part is measured.

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::HashMap;
use std::mem::{size_of, MaybeUninit};
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{Duration, Instant};

use sideslip_estimator::batch::{Lanes, Mode};
use sideslip_estimator::{Estimate, SampleError, TrackerConfig};
use sideslip_proto::{codec, Codec, EstimateBatch, Sample, SampleBatch, ServiceStatus, VehicleId};
use sideslip_service::serve::publish::Route;
use sideslip_service::serve::recovery::{Cache, Sequence, CACHE_BATCHES};
use sideslip_service::serve::store::Store;
use sideslip_service::serve::vehicle::{Books, ClockPolicy, Vehicle};
use sideslip_service::serve::{ServeConfig, Server};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::CongestionControl;

struct Counting;

/// Bytes allocated and not yet freed, over all threads.
static LIVE: AtomicI64 = AtomicI64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size() as i64, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size() as i64, Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_add(new_size as i64 - layout.size() as i64, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn live() -> i64 {
    LIVE.load(Ordering::Relaxed)
}

/// The heap bytes `make` leaves allocated (in what it returns).
fn heap_of<T>(make: impl FnOnce() -> T) -> (T, i64) {
    let before = live();
    let value = make();
    (value, live() - before)
}

/// Samples per vehicle: the 30-sample window full, and more.
const SAMPLES: i64 = 40;

/// Vehicles in the map, store and Zenoh measurements.
const VEHICLES: usize = 2_000;

/// The target: bytes per vehicle in memory.
const BUDGET: f64 = 8_192.0;

/// `SAMPLES` samples of a steady turn at 20 m/s from `t0_us`, 100 Hz.
fn samples(t0_us: i64) -> Vec<Sample> {
    (0..SAMPLES)
        .map(|k| Sample {
            t_us: t0_us + k * 10_000,
            steer: 0.3,
            ax: 0.1,
            yaw_rate: Some(0.05),
            ay: Some(1.0 + 0.01 * (k % 7) as f64),
            speed: Some(20.0),
        })
        .collect()
}

/// A vehicle of the default config that has run `samples(0)`.
fn full_vehicle() -> Vehicle {
    let mut vehicle = Vehicle::new(TrackerConfig::default()).expect("default config");
    let out = vehicle.process(&samples(0), &ClockPolicy::unbounded());
    assert_eq!(out.estimates.len(), SAMPLES as usize);
    vehicle
}

/// What a worker holds per vehicle in its map (`worker::Slot`, private):
/// its shard and lane, its books (counters, latest estimate), the group
/// that last stepped it, its last activity, dirty flag, codec, the sequence
/// of its estimates and the path of its last batch. Its filter is in the
/// worker's lanes.
#[allow(dead_code)]
struct SlotLike {
    shard: u32,
    lane: usize,
    books: Books,
    group: u64,
    last_active: Instant,
    dirty: bool,
    codec: Codec,
    sequence: MaybeUninit<Sequence>,
    route: MaybeUninit<Route>,
}

fn id(k: usize) -> VehicleId {
    VehicleId::new(format!("veh-{k:06}")).expect("valid id")
}

/// One row of the breakdown.
fn row(what: &str, bytes: f64) {
    println!("| {what} | {bytes:.0} |");
}

#[test]
fn a_vehicle_in_the_workers_map_costs_at_most_5_kib() {
    println!("| part, per vehicle unless said | bytes |\n|---|---|");
    // The vehicle as a checkpoint holds it: its tracker (config inline),
    // counters, last estimate.
    let (vehicle, vehicle_heap) = heap_of(full_vehicle);
    let nis_capacity = vehicle.books.counters.recent_nis.capacity();
    row(
        "size_of Vehicle (boxed tracker, counters, last estimate)",
        size_of::<Vehicle>() as f64,
    );
    row(
        "Vehicle heap (tracker, its window and kernel history, recent NIS)",
        vehicle_heap as f64,
    );
    row(
        "  of which size_of Tracker",
        size_of::<sideslip_estimator::Tracker>() as f64,
    );
    row(
        &format!("  of which recent_nis ({nis_capacity} × f64)"),
        (nis_capacity * 8) as f64,
    );
    row(
        "size_of worker slot (shard, lane, books, Instant, flags, sequence, route)",
        size_of::<SlotLike>() as f64,
    );
    drop(vehicle);

    // The worker's map (id, slot, hash table slack) and its lanes (the
    // filters, one lane per vehicle, with a sample and a result slot each),
    // all vehicles of one shard: a vehicle's filter is in the lanes only.
    let (map, map_heap) = heap_of(|| {
        let mut map: HashMap<VehicleId, SlotLike> = HashMap::new();
        for k in 0..VEHICLES {
            let slot = SlotLike {
                shard: 0,
                lane: k,
                books: full_vehicle().books,
                group: 0,
                last_active: Instant::now(),
                dirty: true,
                codec: Codec::Postcard,
                sequence: MaybeUninit::uninit(),
                route: MaybeUninit::uninit(),
            };
            map.insert(id(k), slot);
        }
        map
    });
    let (lanes, lanes_heap) = heap_of(|| {
        let mut lanes = Lanes::default();
        for _ in 0..VEHICLES {
            lanes.push(*full_vehicle().tracker);
        }
        lanes
    });
    let (slots, slots_heap) = heap_of(|| {
        let samples: Vec<Option<sideslip_estimator::Sample>> = (0..VEHICLES).map(|_| None).collect();
        let results: Vec<Option<Result<Estimate, SampleError>>> = (0..VEHICLES).map(|_| None).collect();
        (samples, results)
    });
    let per_vehicle = |bytes: f64| bytes / VEHICLES as f64;
    row(
        &format!(
            "  of which the map entry ({} buckets; id, slot, books)",
            map.capacity()
        ),
        per_vehicle(map_heap as f64),
    );
    row(
        &format!(
            "  of which its lane ({} lanes, {:?} for the first)",
            lanes.len(),
            lanes.mode(0)
        ),
        per_vehicle(lanes_heap as f64),
    );
    row(
        "  of which its lane's sample and result slots",
        per_vehicle(slots_heap as f64),
    );
    // The default filter runs in the kernel: no tracker beside the lane.
    assert!((0..VEHICLES).all(|l| lanes.mode(l) == Mode::Lanes));
    let map_per_vehicle = per_vehicle((map_heap + lanes_heap + slots_heap) as f64);
    row(
        &format!("a vehicle in its worker, all in ({VEHICLES} vehicles)"),
        map_per_vehicle,
    );
    let vehicles: Vec<Vehicle> = map
        .into_values()
        .map(|s| Vehicle {
            tracker: Box::new(lanes.export(s.lane)),
            books: s.books,
        })
        .collect();
    drop((lanes, slots));

    // The checkpoint store's cache after one checkpoint of every vehicle.
    let dir = std::env::temp_dir().join(format!("sideslip-memory-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let (store, store_heap) = heap_of(|| {
        let store = Store::open(&dir.join("memory.redb")).expect("store");
        let ids: Vec<String> = (0..VEHICLES).map(|k| id(k).into_string()).collect();
        for chunk in ids.chunks(500).zip(vehicles.chunks(500)) {
            store
                .save(chunk.0.iter().map(String::as_str).zip(chunk.1))
                .expect("save");
        }
        store
    });
    let record = sideslip_service::serve::store::encode_record(&vehicles[0])
        .expect("record")
        .len();
    row("checkpoint record (postcard), on disk", record as f64);
    row(
        "redb cache after checkpointing every vehicle",
        store_heap as f64 / VEHICLES as f64,
    );
    drop(store);
    drop(vehicles);

    // The recovery cache: per worker, not per vehicle.
    let estimates: Vec<sideslip_proto::Estimate> = {
        let mut v = full_vehicle();
        v.process(&samples(1_000_000), &ClockPolicy::unbounded())
            .estimates
    };
    let payload = Codec::Postcard
        .encode(&EstimateBatch::new(estimates))
        .expect("encode");
    let payload_len = payload.len();
    let (cache, cache_heap) = heap_of(|| {
        let mut cache = Cache::new(CACHE_BATCHES);
        let encoding = Encoding::from(Codec::Postcard.encoding_for::<EstimateBatch>());
        for k in 0..CACHE_BATCHES {
            cache.keep(
                k as u32,
                0,
                &id(k),
                ZBytes::from(payload.clone()),
                encoding.clone(),
            );
        }
        cache
    });
    row(
        &format!("recovery cache, per worker, full ({CACHE_BATCHES} batches of {SAMPLES} estimates, {payload_len} B payload)"),
        cache_heap as f64,
    );
    drop(cache);

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let server_per_vehicle = runtime.block_on(whole_service(&dir));
    row(
        &format!("whole in-process service, {VEHICLES} vehicles over Zenoh, minus the recovery cache"),
        server_per_vehicle,
    );
    let _ = std::fs::remove_dir_all(&dir);

    let in_memory = map_per_vehicle;
    println!("vehicle in its worker (map entry and lane): {in_memory:.0} B; whole service {server_per_vehicle:.0} B");
    // The service's own per-vehicle state: at most 5/8 of the issue's
    // 8 KiB, the rest is Zenoh's routing state for each vehicle's keys and
    // the store's bounded cache (docs/PERFORMANCE.md, "Memory per vehicle").
    // It was half until 2026-12-20, when the default model gained its
    // fourth state (the stiffness scale, SPEC §1.6); measured then: 4,247 B
    // with the default four-state tracker (its heap 1,616 B, against 240 B
    // for the three-state one, estimator/tests/memory.rs).
    assert!(
        in_memory <= BUDGET * 5.0 / 8.0,
        "a vehicle in the worker's map: {in_memory:.0} B > {} B",
        BUDGET * 5.0 / 8.0
    );
}

/// The heap of one vehicle in a whole in-process service (the recovery
/// cache's share taken out).
async fn whole_service(dir: &std::path::Path) -> f64 {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let config = ServeConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        db: dir.join("server.redb"),
        workers: 2,
        instance: Some("memory-1".to_owned()),
        checkpoint_period: 0.5,
        log_interval: 0.0,
        ..ServeConfig::default()
    };
    let server = Server::start(config).await.expect("start");
    let mut client_config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"client\"".to_owned()),
        ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ("scouting/multicast/enabled", "false".to_owned()),
    ] {
        client_config.insert_json5(key, &value).expect("zenoh setting");
    }
    let client = zenoh::open(client_config).await.expect("client");
    let put = |k: usize, t0_us: i64| {
        let (bytes, encoding) =
            codec::encode_with(&SampleBatch::new(samples(t0_us)), Codec::Postcard).expect("encode");
        client
            .put(format!("sideslip/v1/vehicles/{}/samples", id(k)), bytes)
            .encoding(Encoding::from(encoding))
            .congestion_control(CongestionControl::Block)
    };
    // A warm-up vehicle: the session, workers and store are in place.
    put(VEHICLES, 0).await.expect("put");
    status(&client, SAMPLES as u64).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    let before = live();
    for k in 0..VEHICLES {
        put(k, 0).await.expect("put");
    }
    let s = status(&client, SAMPLES as u64 * (VEHICLES as u64 + 1)).await;
    assert_eq!(s.vehicles, VEHICLES as u64 + 1);
    // Two checkpoint periods: every vehicle written once.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let after = live();
    // The recovery cache holds each of these vehicles' one batch.
    let (cache, cached) = heap_of(|| {
        let mut cache = Cache::new(CACHE_BATCHES);
        let encoding = Encoding::from(Codec::Postcard.encoding_for::<EstimateBatch>());
        for k in 0..VEHICLES {
            let mut v = full_vehicle();
            let estimates = v.process(&samples(0), &ClockPolicy::unbounded()).estimates;
            let payload = Codec::Postcard
                .encode(&EstimateBatch::new(estimates))
                .expect("encode");
            cache.keep(k as u32, 0, &id(k), ZBytes::from(payload), encoding.clone());
        }
        cache
    });
    drop(cache);
    server.shutdown().await.expect("shutdown");
    client.close().await.expect("close");
    (after - before - cached) as f64 / VEHICLES as f64
}

/// The service's status once it has sent `want` estimates.
async fn status(client: &zenoh::Session, want: u64) -> ServiceStatus {
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let replies = client
            .get("sideslip/v1/service/memory-1/status")
            .timeout(Duration::from_secs(30))
            .await
            .expect("get");
        if let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let s: ServiceStatus =
                    codec::decode(&sample.payload().to_bytes(), &sample.encoding().to_string())
                        .expect("status");
                if s.estimates_out >= want {
                    return s;
                }
            }
        }
        assert!(
            Instant::now() < deadline,
            "the service never estimated {want} samples"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
