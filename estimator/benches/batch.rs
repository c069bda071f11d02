//! Vehicle-steps per second of the batch lanes against the online
//! per-vehicle loop, for CKF and IMCC-AICKF on the linear tyre, and
//! IMCC-AICKF on the Fiala tyre (μ 1.5) with the online stiffness scale
//! (SPEC §1.6, four states), at 1, 100, 1 000 and 10 000 vehicles
//! (issue 6). Run with `cargo bench -p sideslip-estimator --bench batch`.
//!
//! Every vehicle has its own parameters (mass, inertia, cornering
//! stiffness varied by up to ±20 %) and runs 1 000 samples (10 s at 100 Hz)
//! of a sinusoidal steering manoeuvre integrated with the model plus
//! Gaussian sensor noise, one of 64 recorded tracks. Three contenders, all
//! on rayon's pool (both cores here), all consuming every estimate:
//!
//! - `online`: one `Tracker` per vehicle stepping its own samples, vehicles
//!   across rayon — what a per-vehicle batch loop does;
//! - `lanes-chunked`: chunks of 64 vehicles across rayon, each chunk one
//!   `Lanes` stepped through all its samples (what `run_fleet` does, without
//!   collecting the results);
//! - `lanes-step`: one `Lanes` of the whole fleet, one `Lanes::step` per
//!   time step (blocks across rayon inside each call, from 64 blocks up),
//!   as a streaming consumer calls it.
//!
//! Building the trackers and lanes is outside the timed part.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, Throughput};
use rayon::prelude::*;
use sideslip_estimator::batch::Lanes;
use sideslip_estimator::{
    Augmentation, Estimate, FilterKind, Sample, SampleError, Tracker, TrackerConfig, TyreModel,
};

/// Samples per vehicle.
const STEPS: usize = 1_000;
/// Distinct recorded tracks; vehicle v drives track v mod TRACKS.
const TRACKS: usize = 64;
/// Vehicles per rayon task in `lanes-chunked`.
const CHUNK: usize = 64;

struct Fleet {
    configs: Vec<TrackerConfig>,
    tracks: Vec<Vec<Sample>>,
}

impl Fleet {
    fn new(base: TrackerConfig, vehicles: usize) -> Self {
        let mut rng = common::Rng::new(7);
        let configs = (0..vehicles)
            .map(|_| {
                let mut config = base;
                let v = &mut config.vehicle;
                v.mass *= rng.range(0.8, 1.2);
                v.yaw_inertia *= rng.range(0.8, 1.2);
                v.cornering_front *= rng.range(0.8, 1.2);
                v.cornering_rear *= rng.range(0.8, 1.2);
                config
            })
            .collect();
        let tracks = (0..TRACKS.min(vehicles))
            .map(|t| common::steering_manoeuvre(STEPS, 1_000 + t as u64).0)
            .collect();
        Self { configs, tracks }
    }

    fn track(&self, vehicle: usize) -> &[Sample] {
        &self.tracks[vehicle % self.tracks.len()]
    }
}

/// Folds an estimate into a checksum, so that no result is optimised away.
fn consume(result: &Result<Estimate, SampleError>) -> f64 {
    result.as_ref().map_or(0.0, |e| e.beta)
}

fn online(fleet: &Fleet, trackers: &mut [Tracker]) -> f64 {
    trackers
        .par_iter_mut()
        .enumerate()
        .map(|(v, tracker)| {
            fleet
                .track(v)
                .iter()
                .map(|s| consume(&tracker.step(s)))
                .sum::<f64>()
        })
        .sum()
}

fn lanes_chunked(fleet: &Fleet, chunks: &mut [Lanes]) -> f64 {
    chunks
        .par_iter_mut()
        .enumerate()
        .map(|(c, lanes)| {
            let first = c * CHUNK;
            let mut samples = vec![None; lanes.len()];
            let mut out = vec![None; lanes.len()];
            let mut sum = 0.0;
            for k in 0..STEPS {
                for (l, slot) in samples.iter_mut().enumerate() {
                    *slot = Some(fleet.track(first + l)[k]);
                }
                lanes.step_sequential(&samples, &mut out);
                sum += out.iter().flatten().map(consume).sum::<f64>();
            }
            sum
        })
        .sum()
}

fn lanes_step(fleet: &Fleet, lanes: &mut Lanes) -> f64 {
    let mut samples = vec![None; lanes.len()];
    let mut out = vec![None; lanes.len()];
    let mut sum = 0.0;
    for k in 0..STEPS {
        for (v, slot) in samples.iter_mut().enumerate() {
            *slot = Some(fleet.track(v)[k]);
        }
        lanes.step(&samples, &mut out);
        sum += out.iter().flatten().map(consume).sum::<f64>();
    }
    sum
}

/// The benchmarked filters: a name and the configuration every vehicle's
/// is varied from.
fn cases() -> [(&'static str, TrackerConfig); 3] {
    let mut scaled = TrackerConfig::with_kind(FilterKind::ImccAickf);
    scaled.vehicle.tyre = TyreModel::Fiala;
    scaled.vehicle.friction = 1.5;
    scaled.vehicle.augment = Augmentation::StiffnessScale;
    [
        ("ckf", TrackerConfig::with_kind(FilterKind::Ckf)),
        ("imcc-aickf", TrackerConfig::with_kind(FilterKind::ImccAickf)),
        ("imcc-aickf-fiala-scale", scaled),
    ]
}

fn batch(c: &mut Criterion) {
    for (name, base) in cases() {
        let mut group = c.benchmark_group(format!("batch/{name}"));
        for vehicles in [1, 100, 1_000, 10_000] {
            let fleet = Fleet::new(base, vehicles);
            group.throughput(Throughput::Elements((vehicles * STEPS) as u64));
            if vehicles >= 1_000 {
                group.sample_size(10).measurement_time(Duration::from_secs(10));
            } else {
                group.sample_size(20).measurement_time(Duration::from_secs(3));
            }
            group.bench_function(BenchmarkId::new("online", vehicles), |b| {
                b.iter_batched_ref(
                    || {
                        fleet
                            .configs
                            .iter()
                            .map(|c| Tracker::new(*c).expect("valid"))
                            .collect::<Vec<_>>()
                    },
                    |trackers| black_box(online(&fleet, trackers)),
                    BatchSize::PerIteration,
                )
            });
            group.bench_function(BenchmarkId::new("lanes-chunked", vehicles), |b| {
                b.iter_batched_ref(
                    || {
                        fleet
                            .configs
                            .chunks(CHUNK)
                            .map(|c| Lanes::new(c).expect("valid"))
                            .collect::<Vec<_>>()
                    },
                    |chunks| black_box(lanes_chunked(&fleet, chunks)),
                    BatchSize::PerIteration,
                )
            });
            group.bench_function(BenchmarkId::new("lanes-step", vehicles), |b| {
                b.iter_batched_ref(
                    || Lanes::new(&fleet.configs).expect("valid"),
                    |lanes| black_box(lanes_step(&fleet, lanes)),
                    BatchSize::PerIteration,
                )
            });
        }
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(Duration::from_millis(500));
    targets = batch
}
criterion_main!(benches);
