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
use sideslip_estimator::{FilterKind, Sample, Tracker, TrackerConfig};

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

fn filters(c: &mut Criterion) {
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
