//! Cost of the offline smoothers and of re-identification per vehicle log
//! (issue 6). Run with `cargo bench -p sideslip-estimator --bench smoother`.
//!
//! - `smoother/rts/36000`, `smoother/gauss-newton/36000`,
//!   `identify/36000`: one vehicle's 6-minute log at 100 Hz (the steering
//!   manoeuvre of the tests, Gaussian noise), end to end through the public
//!   API. Multiply by 10 for a vehicle-hour; the work is linear in the log
//!   length (one segment, O(T) recursions, a banded sparse Cholesky).
//!   The Gauss–Newton smoother reuses the symbolic analysis across
//!   iterations (the cache is warmed before timing, as for the second and
//!   later vehicles of a fleet).
//! - `faer/symbolic/360000` and `faer/numeric+solve/360000`: the sparse
//!   Cholesky of one vehicle-hour's block-tridiagonal Gauss–Newton system
//!   (360,000 blocks of 3×3): the symbolic analysis done once per pattern
//!   against the numeric factorisation and solve done per iteration and
//!   vehicle.
//!
//! faer runs sequentially here (`Par::Seq`), as in a fleet where rayon
//! already spreads vehicles over the cores.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Vector3};
use sideslip_estimator::identify::{identify, IdentifyConfig};
use sideslip_estimator::smoother::blocks::{BlockTridiagonal, Pattern};
use sideslip_estimator::smoother::{use_sequential_linear_algebra, Smoother, SmootherMethod};
use sideslip_estimator::TrackerConfig;

const SHORT_LOG: usize = 36_000;
const HOUR: usize = 360_000;

fn smoothers(c: &mut Criterion) {
    use_sequential_linear_algebra();
    let (samples, _) = common::steering_manoeuvre(SHORT_LOG, 3);
    let config = TrackerConfig::default();
    let mut group = c.benchmark_group("smoother");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
        let mut smoother = Smoother::new(config, method).expect("valid");
        smoother.prepare(SHORT_LOG).expect("analysed");
        group.bench_function(format!("{}/{SHORT_LOG}", method.name()), |b| {
            b.iter(|| black_box(smoother.smooth(black_box(&samples)).expect("smoothed")))
        });
    }
    group.finish();

    let mut wrong = config;
    wrong.vehicle.cornering_front *= 0.7;
    wrong.vehicle.cornering_rear *= 0.7;
    let mut group = c.benchmark_group("identify");
    group.sample_size(10).measurement_time(Duration::from_secs(30));
    group.bench_function(format!("{SHORT_LOG}"), |b| {
        b.iter(|| black_box(identify(&wrong, &IdentifyConfig::default(), black_box(&samples)).expect("fit")))
    });
    group.finish();
}

/// A Gauss–Newton-like SPD block-tridiagonal system of `blocks` blocks.
fn hour_system(blocks: usize) -> (BlockTridiagonal<3>, Vec<Vector3<f64>>) {
    let mut system = BlockTridiagonal::<3>::zeros(blocks);
    let q_information = Matrix3::from_diagonal(&Vector3::new(4e4, 1e8, 1e6));
    let jacobian = Matrix3::new(0.95, -0.9, 0.0, -0.01, 0.97, 0.0, 0.0, 0.02, 1.0);
    for k in 0..blocks {
        system.diagonal[k] = q_information
            + jacobian.transpose() * q_information * jacobian
            + Matrix3::from_diagonal(&Vector3::new(4e4, 1e3, 4e2));
        if k + 1 < blocks {
            system.lower[k] = -q_information * jacobian;
        }
    }
    let rhs = (0..blocks)
        .map(|k| Vector3::new((k as f64).sin(), 1.0, 0.5))
        .collect();
    (system, rhs)
}

fn sparse_cholesky(c: &mut Criterion) {
    use_sequential_linear_algebra();
    let (system, rhs) = hour_system(HOUR);
    let mut group = c.benchmark_group("faer");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    group.bench_function(format!("symbolic/{HOUR}"), |b| {
        b.iter(|| black_box(Pattern::analyse(HOUR, 3).expect("analysed")))
    });
    let pattern = Pattern::analyse(HOUR, 3).expect("analysed");
    let mut values = Vec::new();
    group.bench_function(format!("numeric+solve/{HOUR}"), |b| {
        b.iter(|| {
            let mut x = rhs.clone();
            pattern.solve(&system, &mut x, &mut values).expect("solved");
            black_box(x)
        })
    });
    group.finish();
}

criterion_group!(benches, smoothers, sparse_cholesky);
criterion_main!(benches);
