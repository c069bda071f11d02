//! The memory of one vehicle's tracker (issue 11: ≤ 8 KiB per vehicle in
//! the service): a counting global allocator measures the heap bytes a
//! tracker holds once its adaptation window is full, for the default
//! filter and for every kind and adaptation option, beside the inline size
//! of each part. Run with `--nocapture` for the breakdown.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use nalgebra::Vector3;
use sideslip_estimator::adaptation::{DiagonalBounds, KernelHistory, NoiseAdaptation};
use sideslip_estimator::{
    AdaptationConfig, AnyFilter, CubatureFilter, FilterKind, Memory, Sample, SingleTrack, Tracker,
    TrackerConfig, TrackerFilter,
};

struct Counting;

thread_local! {
    /// Bytes allocated and not yet freed by this thread.
    static LIVE: Cell<i64> = const { Cell::new(0) };
}

fn add(bytes: i64) {
    // `try_with`: the allocator also runs while thread locals are torn down.
    let _ = LIVE.try_with(|live| live.set(live.get() + bytes));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as i64);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        add(-(layout.size() as i64));
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        add(new_size as i64 - layout.size() as i64);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The heap bytes `make` leaves allocated on this thread (in what it returns).
fn heap_of<T>(make: impl FnOnce() -> T) -> (T, i64) {
    let before = LIVE.with(Cell::get);
    let value = make();
    (value, LIVE.with(Cell::get) - before)
}

/// 200 samples at 100 Hz of a steady turn at 20 m/s: the window (30) fills
/// many times over.
fn samples() -> Vec<Sample> {
    (0..200)
        .map(|k| Sample {
            t_us: k * 10_000,
            steer: 0.3 + 0.001 * k as f64,
            ax: 0.1,
            yaw_rate: Some(0.05),
            ay: Some(1.0 + 0.01 * (k % 7) as f64),
            speed: Some(20.0),
        })
        .collect()
}

/// A tracker of `config` that has run every sample, and the heap bytes it
/// holds. The median's scratch buffer, one per thread, is allocated first
/// (by a tracker dropped before measuring): it is not the vehicle's.
fn tracker_heap(config: TrackerConfig) -> (Tracker, i64) {
    let mut warm_up = Tracker::new(TrackerConfig::default()).expect("default config");
    for s in samples() {
        warm_up.step(&s).expect("sample accepted");
    }
    drop(warm_up);
    heap_of(|| {
        let mut tracker = Tracker::new(config).expect("valid config");
        for s in samples() {
            tracker.step(&s).expect("sample accepted");
        }
        tracker
    })
}

/// The budget of one tracker, inline and heap, in the default config: the
/// service's 8 KiB per vehicle leaves the rest for its counters, map entry
/// and Zenoh state (service/tests/memory.rs).
const DEFAULT_TRACKER_BUDGET: i64 = 2_048;

/// The budget of the default tracker since its model has four states (the
/// stiffness scale, SPEC §1.6, 2026-12-20): the boxed `AnyFilter<4>` adds its
/// heap to the three-state tracker's. Measured 1,800 B inline + 1,616 B heap
/// = 3,416 B (debug build, this test with `--nocapture`); the bound is that
/// plus 5 %. The three-state tracker keeps [`DEFAULT_TRACKER_BUDGET`]
/// (`a_linear_tracker_with_a_full_window_fits_its_budget`).
const AUGMENTED_TRACKER_BUDGET: i64 = 3_584;

#[test]
fn a_default_tracker_with_a_full_window_fits_its_budget() {
    let (_, heap) = tracker_heap(TrackerConfig::default());
    let inline = std::mem::size_of::<Tracker>() as i64;
    println!("default (4-state) imcc-aickf tracker: {inline} B inline + {heap} B heap");
    assert!(
        inline + heap <= AUGMENTED_TRACKER_BUDGET,
        "default tracker: {inline} B inline + {heap} B heap > {AUGMENTED_TRACKER_BUDGET} B"
    );
}

#[test]
fn a_linear_tracker_with_a_full_window_fits_its_budget() {
    let mut linear = TrackerConfig::default();
    linear.vehicle = sideslip_estimator::VehicleParams::linear();
    let (tracker, heap) = tracker_heap(linear);
    let inline = std::mem::size_of::<Tracker>() as i64;
    println!("default imcc-aickf tracker: {inline} B inline + {heap} B heap");
    for (what, size) in [
        ("Tracker", std::mem::size_of::<Tracker>()),
        ("TrackerConfig", std::mem::size_of::<TrackerConfig>()),
        ("SingleTrack", std::mem::size_of::<SingleTrack>()),
        ("TrackerFilter", std::mem::size_of::<TrackerFilter>()),
        ("AnyFilter", std::mem::size_of::<AnyFilter>()),
        (
            "CubatureFilter<3, 3>",
            std::mem::size_of::<CubatureFilter<3, 3>>(),
        ),
        (
            "NoiseAdaptation<3, 3>",
            std::mem::size_of::<NoiseAdaptation<3, 3>>(),
        ),
        ("KernelHistory", std::mem::size_of::<KernelHistory>()),
    ] {
        println!("  size_of {what}: {size} B");
    }
    assert!(
        inline + heap <= DEFAULT_TRACKER_BUDGET,
        "linear tracker: {inline} B inline + {heap} B heap > {DEFAULT_TRACKER_BUDGET} B"
    );
    // A full window does not grow: more samples allocate nothing more.
    let (_, more) = heap_of(|| {
        let mut tracker = tracker;
        for mut s in samples() {
            s.t_us += 2_000_000 + 5_000;
            tracker.step(&s).expect("sample accepted");
        }
        std::mem::forget(tracker);
    });
    assert_eq!(more, 0, "a tracker whose window is full allocates nothing more");
}

/// The heap of the adaptation's window, by what it needs to keep.
#[test]
fn the_adaptation_window_keeps_only_what_the_adaptation_reads() {
    let bounds3 = || DiagonalBounds {
        floor: Vector3::repeat(1e-9),
        ceiling: Vector3::repeat(1e9),
    };
    let window = |adapt_r, adapt_q, weighted| {
        let config = AdaptationConfig {
            adapt_r,
            adapt_q,
            weighted,
            ..AdaptationConfig::default()
        };
        heap_of(|| NoiseAdaptation::<3, 3>::new(config, bounds3(), bounds3())).1
    };
    let vector = 3 * 8 * 30;
    let weights = 8 * 30;
    for (adapt_r, adapt_q, weighted, want) in [
        (false, false, false, 0),
        (true, false, false, vector),
        (false, true, false, vector),
        (true, true, false, 2 * vector),
        (true, true, true, 2 * vector + weights),
        (false, false, true, 0),
        (false, true, true, vector + weights),
    ] {
        let got = window(adapt_r, adapt_q, weighted);
        println!("window of 30, adapt_r {adapt_r}, adapt_q {adapt_q}, weighted {weighted}: {got} B heap");
        assert_eq!(
            got, want,
            "adapt_r {adapt_r}, adapt_q {adapt_q}, weighted {weighted}"
        );
    }
    let (_, history) = heap_of(|| KernelHistory::new(30));
    println!("kernel history of 30: {history} B heap");
    assert_eq!(history, 8 * 30, "the distances alone, no scratch per vehicle");
}

/// Every kind, and the adaptation with everything on: the inline size is
/// the enum's, the heap what the options need.
#[test]
fn every_kind_reports_its_memory() {
    // On the linear three-state model, whose trackers fit half the
    // service's budget; the 4-state default is bounded above.
    let linear = TrackerConfig {
        vehicle: sideslip_estimator::VehicleParams::linear(),
        ..TrackerConfig::default()
    };
    let everything_adapted = {
        let mut c = linear;
        c.filter.adaptation.adapt_r = true;
        c.filter.adaptation.adapt_q = true;
        c.filter.adaptation.weighted = true;
        c
    };
    let sage_husa = {
        let mut c = linear;
        c.filter.adaptation.adapt_r = true;
        c.filter.adaptation.memory = Memory::SageHusa { fading: 0.97 };
        c
    };
    let mut configs: Vec<(String, TrackerConfig)> = FilterKind::ALL
        .iter()
        .map(|kind| {
            let mut c = linear;
            c.filter.kind = *kind;
            (kind.to_string(), c)
        })
        .collect();
    configs.push((
        "imcc-aickf, adapt_r + adapt_q + weighted".into(),
        everything_adapted,
    ));
    configs.push(("imcc-aickf, sage-husa adapt_r".into(), sage_husa));
    let inline = std::mem::size_of::<Tracker>() as i64;
    for (label, config) in configs {
        let (_, heap) = tracker_heap(config);
        println!("{label}: {inline} B inline + {heap} B heap = {} B", inline + heap);
        assert!(
            inline + heap <= 4_096,
            "{label}: {} B, half the service's 8 KiB budget",
            inline + heap
        );
    }
}
