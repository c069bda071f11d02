//! ns per tracker step for every filter of the family, and for IMCC-AICKF
//! with J = 1, 3, 5 (issue: estimator core). Run with
//! `cargo bench -p sideslip-estimator --bench filters`.
//!
//! Each iteration is one `Tracker::step` on a steering manoeuvre at ~20 m/s
//! with Gaussian sensor noise: the same code path the service runs per
//! sample.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Vector3};
use sideslip_estimator::{
    AnyFilter, Controls, Filter, FilterKind, Measurement, Sample, SingleTrack, Tracker, TrackerConfig,
};

/// Steps `tracker` through `samples` forever, shifting time on each lap so
/// that samples stay in order.
struct Feed {
    samples: Vec<Sample>,
    index: usize,
    offset_us: i64,
}

impl Feed {
    fn new() -> Self {
        let (samples, _) = common::steering_manoeuvre(20_000, 1);
        Self {
            samples,
            index: 0,
            offset_us: 0,
        }
    }

    fn next(&mut self) -> Sample {
        if self.index == self.samples.len() {
            self.index = 0;
            self.offset_us += self.samples.len() as i64 * 10_000;
        }
        let mut s = self.samples[self.index];
        s.t_us += self.offset_us;
        self.index += 1;
        s
    }
}

fn bench_config(c: &mut Criterion, name: &str, config: TrackerConfig) {
    let mut tracker = Tracker::new(config).expect("valid config");
    let mut feed = Feed::new();
    // Warm up past the adaptation window so adaptive filters run fully.
    for _ in 0..200 {
        let _ = tracker.step(&feed.next());
    }
    c.bench_function(name, |b| {
        b.iter(|| {
            let sample = feed.next();
            black_box(tracker.step(black_box(&sample)).ok())
        })
    });
}

/// The bare filter cycle (predict + update) without the tracker around it,
/// to show what the tracker's checks cost.
fn bench_bare_ckf(c: &mut Criterion) {
    let config = TrackerConfig::with_kind(FilterKind::Ckf);
    let mut filter = AnyFilter::new(&config).expect("valid config");
    let model = SingleTrack::new(config.vehicle);
    let (samples, _) = common::steering_manoeuvre(20_000, 1);
    let ratio = config.vehicle.steering_ratio;
    let controls = |s: &Sample| Controls {
        steer: s.steer / ratio,
        ax: s.ax,
    };
    filter.reset(
        Vector3::new(0.0, 0.0, 20.0),
        Matrix3::from_diagonal(&Vector3::from(config.filter.initial_covariance)),
    );
    let mut k = 1;
    c.bench_function("bare/ckf predict+update", |b| {
        b.iter(|| {
            if k == samples.len() {
                k = 1;
            }
            let (previous, current) = (&samples[k - 1], &samples[k]);
            let z = Measurement::from_options([current.yaw_rate, current.ay, current.speed]);
            let _ = filter.predict(&model, &controls(previous), 0.01);
            k += 1;
            black_box(filter.update(&model, &controls(current), &z, 0.01).ok())
        })
    });
}

fn filters(c: &mut Criterion) {
    bench_bare_ckf(c);
    for kind in FilterKind::ALL {
        bench_config(c, &format!("step/{kind}"), TrackerConfig::with_kind(kind));
    }
    for j in [1, 3, 5] {
        let mut config = TrackerConfig::with_kind(FilterKind::ImccAickf);
        config.filter.correntropy.max_iterations = j;
        // Force every iteration to run, to measure the cost of J itself.
        config.filter.correntropy.tolerance = 1e-300;
        bench_config(c, &format!("imcc-aickf-iterations/J={j}"), config);
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(50);
    targets = filters
}
criterion_main!(benches);
