//! A counting global allocator proves that a tracker step allocates nothing,
//! for every filter kind and option, on every path (update, partial update,
//! predict only, gap reset, low speed, rejection); and that a batch lanes
//! step allocates nothing either, fast path and scalar fallbacks alike.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::steering_manoeuvre;
use sideslip_estimator::batch::{Lanes, WIDTH};
use sideslip_estimator::{Augmentation, FilterKind, Memory, Sample, Tracker, TrackerConfig, TyreModel};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// Samples that visit every path of the tracker.
fn varied_samples() -> Vec<Sample> {
    let (mut samples, _) = steering_manoeuvre(1_000, 41);
    for (k, s) in samples.iter_mut().enumerate() {
        match k % 50 {
            7 => s.ay = None,
            13 => (s.yaw_rate, s.ay, s.speed) = (None, None, None),
            21 => s.speed = Some(0.5),
            29 => s.ay = s.ay.map(|v| v + 10.0),
            31 => s.yaw_rate = Some(f64::NAN),
            _ => {}
        }
    }
    for s in &mut samples[600..] {
        s.t_us += 2_000_000;
    }
    samples
}

fn assert_no_allocation(config: TrackerConfig, label: &str) {
    let samples = varied_samples();
    let mut tracker = Tracker::new(config).unwrap();
    // Warm up: the first samples initialise the tracker.
    for s in &samples[..100] {
        tracker.step(s).unwrap();
    }
    let duplicate = samples[99];
    let mut nan_input = samples[100];
    nan_input.steer = f64::NAN;
    let before = allocations();
    for s in &samples[100..] {
        let _ = tracker.step(&duplicate);
        let _ = tracker.step(&nan_input);
        tracker.step(s).unwrap();
    }
    let counted = allocations() - before;
    assert_eq!(counted, 0, "{label}: {counted} allocations in 900 steps");
}

#[test]
fn a_step_allocates_nothing() {
    for kind in FilterKind::ALL {
        assert_no_allocation(TrackerConfig::with_kind(kind), kind.name());
        assert_no_allocation(
            TrackerConfig::linear(kind),
            &format!("{kind}, linear three-state"),
        );
    }
    let mut config = common::all_options_config();
    assert_no_allocation(config, "adaptive kernel with Q adaptation");
    config.filter.adaptation.memory = Memory::SageHusa { fading: 0.97 };
    assert_no_allocation(config, "Sage–Husa");
    for kind in FilterKind::ALL {
        let mut config = TrackerConfig::linear(kind);
        config.vehicle.tyre = TyreModel::Fiala;
        config.vehicle.friction = 0.5;
        config.vehicle.roll_gradient = 0.01;
        assert_no_allocation(config, &format!("{kind}, Fiala tyre, roll term"));
        config.vehicle.augment = Augmentation::StiffnessScale;
        assert_no_allocation(config, &format!("{kind}, stiffness scale (SPEC §1.6)"));
        config.vehicle.augment = Augmentation::AyBias;
        assert_no_allocation(config, &format!("{kind}, a_y bias (SPEC §1.7)"));
    }
}

/// A `Lanes::step_sequential` over a fleet of mixed kinds and state counts
/// (lanes kernel and scalar lanes) on the varied samples allocates nothing,
/// rare branches included, when the kernel lanes of a block share one
/// configuration (a fleet on one default config, as the service's): a rare
/// step gathers the lane into its block's scratch tracker, which is rebuilt
/// (allocated) only for a lane of another configuration than the last rare
/// step's in that block.
#[test]
fn a_lanes_step_allocates_nothing() {
    let samples = varied_samples();
    // On the linear three-state model, which the lanes kernel covers, plus
    // the default model (Fiala tyre, four states) in the kernel.
    let mut configs: Vec<TrackerConfig> = FilterKind::ALL
        .iter()
        .map(|k| TrackerConfig::linear(*k))
        .collect();
    configs.extend([TrackerConfig::linear(FilterKind::default()); 12]);
    configs.push(TrackerConfig::default());
    configs.push(common::all_options_config());
    let mut saturating = TrackerConfig::linear(FilterKind::default());
    saturating.vehicle.tyre = TyreModel::Fiala;
    configs.push(saturating);
    // Blocks of four-state lanes (SPEC §1.6), with Q adapted on four states.
    for mut scaled in [
        common::all_options_config(),
        TrackerConfig::with_kind(FilterKind::Ckf),
    ] {
        scaled.vehicle.tyre = TyreModel::Fiala;
        scaled.vehicle.friction = 1.5;
        scaled.vehicle.augment = Augmentation::StiffnessScale;
        configs.extend([scaled; 9]);
        // a_y-bias lanes (SPEC §1.7) beside them, on their trackers.
        scaled.vehicle.augment = Augmentation::AyBias;
        configs.extend([scaled; 3]);
    }
    // Each configuration on a whole block.
    let configs: Vec<TrackerConfig> = configs.iter().flat_map(|c| [*c; WIDTH]).collect();
    let mut lanes = Lanes::new(&configs).unwrap();
    let mut out = vec![None; configs.len()];
    let mut row = vec![None; configs.len()];
    for s in &samples[..100] {
        row.fill(Some(*s));
        lanes.step_sequential(&row, &mut out);
    }
    let mut nan_input = samples[100];
    nan_input.steer = f64::NAN;
    let before = allocations();
    for (k, s) in samples[100..].iter().enumerate() {
        for (l, slot) in row.iter_mut().enumerate() {
            *slot = match (k + l) % 13 {
                0 => None,
                1 => Some(nan_input),
                _ => Some(*s),
            };
        }
        lanes.step_sequential(&row, &mut out);
    }
    let counted = allocations() - before;
    assert_eq!(counted, 0, "{counted} allocations in 900 lanes steps");
    assert!(
        lanes.counts().lanes > 10_000,
        "the kernel ran: {:?}",
        lanes.counts()
    );
}

/// The counter works: a real allocation is seen.
#[test]
fn the_counter_sees_allocations() {
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 64]);
    assert!(allocations() > before);
    drop(v);
}
