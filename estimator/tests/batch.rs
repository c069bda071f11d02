//! The batch engine against the per-vehicle tracker: randomised fleets with
//! every hazard of SPEC §3 and §4.6 (mixed lengths, gaps beyond max_gap,
//! low-speed stretches, absent channels, NaN, implausible, out-of-order and
//! duplicate samples, outliers, sensor faults long enough for a
//! re-admission (SPEC §4.7), long intervals with sub-steps, idle lanes)
//! give, at every step and for every filter kind, the estimate or error a
//! `Tracker` with the lane's configuration gives: on three states and on
//! the four of the online stiffness scale (SPEC §1.6), in blocks of one
//! state count and in fleets that mix them. The fleets start from
//! [`TrackerConfig::linear`] (linear tyre, three states) and set the tyre
//! and the scale where a test says so.

mod common;

use common::{steering_manoeuvre, Rng, SENSOR_STD};
use nalgebra::Vector3;
use sideslip_estimator::batch::{run_fleet, Lanes, Mode, WIDTH};
use sideslip_estimator::{
    flags, Augmentation, Controls, Estimate, FilterKind, KernelShape, KernelWidth, Memory, Model, Sample,
    SampleError, SingleTrack, Tracker, TrackerConfig, TrackerFilter, TyreModel, VehicleParams,
};

/// Largest relative difference allowed between a lane and its tracker.
const RELATIVE: f64 = 1e-12;
/// Absolute difference allowed for values that are about zero.
const ABSOLUTE: f64 = 1e-18;

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= RELATIVE * a.abs().max(b.abs()) || (a - b).abs() <= ABSOLUTE
}

/// Why two results differ, or `None` when they agree.
fn difference(
    lanes: &Result<Estimate, SampleError>,
    tracker: &Result<Estimate, SampleError>,
) -> Option<String> {
    match (lanes, tracker) {
        (Ok(a), Ok(b)) => {
            let values = [a.yaw_rate, a.beta, a.speed].into_iter().chain(a.covariance);
            let expected = [b.yaw_rate, b.beta, b.speed].into_iter().chain(b.covariance);
            let nis = match (a.nis, b.nis) {
                (Some(x), Some(y)) => close(x, y),
                (x, y) => x == y,
            };
            let same = a.t_us == b.t_us
                && a.flags == b.flags
                && a.iterations == b.iterations
                && nis
                && values.zip(expected).all(|(x, y)| close(x, y));
            (!same).then(|| format!("lanes {a:?}\ntracker {b:?}"))
        }
        // Errors carry the rejected value, possibly NaN: compare their text.
        (a, b) => (format!("{a:?}") != format!("{b:?}")).then(|| format!("lanes {a:?}\ntracker {b:?}")),
    }
}

/// A vehicle's samples: a steering manoeuvre with hazards at random.
fn hazardous_track(seed: u64, len: usize) -> Vec<Sample> {
    let (mut samples, _) = steering_manoeuvre(len, seed);
    let mut rng = Rng::new(seed ^ 0xBA7C4);
    let mut shift = 0i64;
    let mut low_speed_left = 0;
    let mut previous_t = 0;
    // A sensor fault: a bias on one channel for a while.
    let mut fault_left = 0;
    let mut fault = (0, 0.0);
    for (k, s) in samples.iter_mut().enumerate() {
        // Irregular clocks: long intervals (sub-steps) and gaps > max_gap.
        if rng.chance(0.03) {
            shift += rng.range(10_000.0, 40_000.0) as i64;
        }
        if rng.chance(0.004) {
            shift += rng.range(600_000.0, 2_000_000.0) as i64;
        }
        s.t_us += shift;
        if low_speed_left == 0 && rng.chance(0.005) {
            low_speed_left = rng.range(5.0, 40.0) as usize;
        }
        if low_speed_left > 0 {
            low_speed_left -= 1;
            s.speed = Some(rng.range(0.2, 1.99));
        }
        if fault_left == 0 && rng.chance(0.006) {
            fault_left = rng.range(15.0, 80.0) as usize;
            fault = match rng.next_u64() % 3 {
                0 => (0, 30.0 * SENSOR_STD[0]),
                1 => (1, 60.0 * SENSOR_STD[1]),
                _ => (2, rng.range(1.0, 4.0)),
            };
        }
        if fault_left > 0 {
            fault_left -= 1;
            let channel = [&mut s.yaw_rate, &mut s.ay, &mut s.speed]
                .into_iter()
                .nth(fault.0)
                .expect("three channels");
            *channel = channel.map(|v| v + fault.1);
        }
        let hazard = rng.uniform();
        match hazard {
            h if h < 0.02 => s.ay = None,
            h if h < 0.03 => s.yaw_rate = Some(f64::NAN),
            h if h < 0.035 => (s.yaw_rate, s.ay, s.speed) = (None, None, None),
            h if h < 0.04 => s.speed = Some(f64::INFINITY),
            h if h < 0.045 => s.ay = Some(1e3),
            h if h < 0.06 => s.ay = s.ay.map(|ay| ay + 100.0 * SENSOR_STD[1]),
            h if h < 0.065 => s.yaw_rate = s.yaw_rate.map(|r| r - 50.0 * SENSOR_STD[0]),
            h if h < 0.07 => s.steer = f64::NAN,
            h if h < 0.073 => s.ax = f64::INFINITY,
            h if h < 0.076 => s.steer = 40.0,
            h if h < 0.08 && k > 0 => s.t_us = previous_t,
            h if h < 0.085 && k > 0 => s.t_us = previous_t - 3_000,
            _ => {}
        }
        previous_t = s.t_us.max(previous_t);
    }
    samples
}

/// `config` with the online stiffness scale (SPEC §1.6): four states.
fn augmented(mut config: TrackerConfig) -> TrackerConfig {
    config.vehicle.augment = Augmentation::StiffnessScale;
    config
}

/// `base` with this lane's vehicle and noise varied.
fn varied_config(base: TrackerConfig, rng: &mut Rng) -> TrackerConfig {
    let mut config = base;
    let v = &mut config.vehicle;
    v.mass *= rng.range(0.8, 1.3);
    v.yaw_inertia *= rng.range(0.8, 1.3);
    v.cg_to_front *= rng.range(0.9, 1.1);
    v.cornering_front *= rng.range(0.8, 1.2);
    v.cornering_rear *= rng.range(0.8, 1.2);
    config.filter.measurement_noise[1] *= rng.range(0.5, 2.0);
    config
}

/// Steps `lanes` and per-lane trackers through `tracks` with random idle
/// lanes; returns the first disagreement, how many results were compared,
/// how many of them came from the lanes kernel and how many were flagged
/// READMITTED.
fn compare(
    configs: &[TrackerConfig],
    reference: &[TrackerConfig],
    tracks: &[Vec<Sample>],
    seed: u64,
) -> (Option<String>, usize, u64, usize) {
    let mut lanes = Lanes::new(configs).expect("valid configs");
    let mut trackers: Vec<Tracker> = reference.iter().map(|c| Tracker::new(*c).unwrap()).collect();
    let mut cursors = vec![0usize; tracks.len()];
    let mut rng = Rng::new(seed);
    let mut samples = vec![None; tracks.len()];
    let mut out = vec![None; tracks.len()];
    let mut compared = 0;
    let mut readmitted = 0;
    while cursors.iter().zip(tracks).any(|(c, t)| *c < t.len()) {
        for (l, slot) in samples.iter_mut().enumerate() {
            *slot = None;
            if cursors[l] < tracks[l].len() && !rng.chance(0.1) {
                *slot = Some(tracks[l][cursors[l]]);
                cursors[l] += 1;
            }
        }
        lanes.step(&samples, &mut out);
        for (l, sample) in samples.iter().enumerate() {
            match (sample, &out[l]) {
                (None, None) => {}
                (Some(sample), Some(result)) => {
                    let expected = trackers[l].step(sample);
                    compared += 1;
                    readmitted += usize::from(expected.is_ok_and(|e| e.flags & flags::READMITTED != 0));
                    if let Some(why) = difference(result, &expected) {
                        let why = format!("lane {l}, sample {}:\n{why}", cursors[l] - 1);
                        return (Some(why), compared, lanes.counts().lanes, readmitted);
                    }
                }
                (sample, result) => {
                    let why = format!("lane {l}: sample {sample:?} gave {result:?}");
                    return (Some(why), compared, lanes.counts().lanes, readmitted);
                }
            }
        }
    }
    (None, compared, lanes.counts().lanes, readmitted)
}

/// A fleet of `lanes` vehicles with `base`'s filter, varied vehicles and
/// tracks of mixed lengths.
fn fleet(base: TrackerConfig, lanes: usize, seed: u64) -> (Vec<TrackerConfig>, Vec<Vec<Sample>>) {
    let mut rng = Rng::new(seed);
    let configs = (0..lanes).map(|_| varied_config(base, &mut rng)).collect();
    let tracks = (0..lanes)
        .map(|l| {
            let len = rng.range(50.0, 700.0) as usize;
            hazardous_track(seed * 1000 + l as u64, len)
        })
        .collect();
    (configs, tracks)
}

/// Asserts that a fleet with `base`'s filter agrees with its trackers;
/// returns how many estimates were flagged READMITTED.
fn assert_fleet_agrees(base: TrackerConfig, lanes: usize, seed: u64, label: &str) -> usize {
    let (configs, tracks) = fleet(base, lanes, seed);
    let (difference, compared, in_lanes, readmitted) = compare(&configs, &configs, &tracks, seed);
    if let Some(why) = difference {
        panic!("{label}, {lanes} lanes: {why}");
    }
    let expected: usize = tracks.iter().map(Vec::len).sum();
    assert_eq!(compared, expected, "{label}: every sample compared");
    let kernel = Lanes::new(&configs[..1]).unwrap().mode(0) == Mode::Lanes;
    if kernel {
        // The hazards send about a fifth of the samples to the scalar path;
        // the kernel must have done most of the rest.
        assert!(
            in_lanes as f64 > 0.6 * compared as f64,
            "{label}: only {in_lanes} of {compared} steps in lanes"
        );
    } else {
        assert_eq!(in_lanes, 0, "{label}");
    }
    readmitted
}

#[test]
fn every_kind_agrees_with_the_tracker_at_every_step() {
    for (i, kind) in FilterKind::ALL.into_iter().enumerate() {
        // 13 lanes: one full block and a partial one.
        assert_fleet_agrees(TrackerConfig::linear(kind), 13, 100 + i as u64, kind.name());
        let label = format!("{kind}, stiffness scale");
        assert_fleet_agrees(augmented(TrackerConfig::linear(kind)), 13, 150 + i as u64, &label);
    }
}

#[test]
fn lane_counts_that_are_not_a_multiple_of_the_width_agree() {
    for lanes in [1, WIDTH - 1, WIDTH + 1, 3 * WIDTH + 5] {
        for kind in [FilterKind::Ckf, FilterKind::ImccAickf] {
            assert_fleet_agrees(TrackerConfig::linear(kind), lanes, 7 + lanes as u64, kind.name());
        }
    }
}

#[test]
fn every_option_of_the_lanes_kernel_agrees() {
    let mut options = common::all_options_config();
    options.filter.adaptation.weighted = true;
    assert_fleet_agrees(
        options,
        11,
        31,
        "per-channel kernel, adaptive width, Q adaptation, weighted",
    );
    let mut fixed = TrackerConfig::linear(FilterKind::ImccCkf);
    fixed.filter.correntropy.kernel_width = KernelWidth::Fixed { sigma: 2.0 };
    assert_fleet_agrees(fixed, 9, 32, "imcc-ckf with a fixed kernel width");
    let mut joint_q = TrackerConfig::linear(FilterKind::Aickf);
    joint_q.filter.adaptation.adapt_q = true;
    joint_q.filter.adaptation.window = 5;
    assert_fleet_agrees(joint_q, 10, 33, "aickf with Q adaptation, window 5");
    let mut many = TrackerConfig::linear(FilterKind::ImccAickf);
    many.filter.correntropy.max_iterations = 6;
    many.filter.correntropy.tolerance = 1e-12;
    many.filter.correntropy.kernel = KernelShape::PerChannel;
    assert_fleet_agrees(many, 10, 34, "imcc-aickf, J = 6");
    let mut substeps = TrackerConfig::linear(FilterKind::ImccAickf);
    substeps.max_substep = 0.004;
    assert_fleet_agrees(substeps, 10, 35, "imcc-aickf with sub-steps on every sample");
    // The same options on four states (SPEC §1.6): Q adapted over r, β, u
    // with ζ's rate held, a fixed or adaptive width, sub-steps.
    for (seed, (config, label)) in [
        (
            options,
            "per-channel kernel, adaptive width, Q adaptation, weighted",
        ),
        (fixed, "imcc-ckf with a fixed kernel width"),
        (joint_q, "aickf with Q adaptation, window 5"),
        (many, "imcc-aickf, J = 6"),
        (substeps, "imcc-aickf with sub-steps on every sample"),
    ]
    .into_iter()
    .enumerate()
    {
        let label = format!("{label}, stiffness scale");
        assert_fleet_agrees(augmented(config), 10, 36 + seed as u64, &label);
    }
}

/// The sensor faults of the random tracks set channels aside long enough
/// for re-admissions (SPEC §4.7), a scalar step of a lanes lane: the fleets
/// still agree, and the re-admissions happen.
#[test]
fn readmissions_agree_with_the_tracker() {
    for (i, kind) in [FilterKind::MccCkf, FilterKind::ImccCkf, FilterKind::ImccAickf]
        .into_iter()
        .enumerate()
    {
        for (j, width) in [KernelWidth::Fixed { sigma: 2.0 }, KernelWidth::default()]
            .into_iter()
            .enumerate()
        {
            for (s, shape) in [KernelShape::Joint, KernelShape::PerChannel]
                .into_iter()
                .enumerate()
            {
                let mut config = TrackerConfig::linear(kind);
                config.filter.correntropy.kernel_width = width;
                config.filter.correntropy.kernel = shape;
                config.filter.correntropy.readmit_after = 0.1;
                // Every other case on four states (SPEC §1.6).
                if (j + s) % 2 == 1 {
                    config = augmented(config);
                }
                let label = format!("{kind}, {width:?}, {shape:?}, {:?}", config.vehicle.augment);
                let seed = 200 + 10 * i as u64 + 2 * j as u64 + s as u64;
                let readmitted = assert_fleet_agrees(config, 9, seed, &label);
                assert!(readmitted > 0, "{label}: no re-admission to compare");
            }
        }
    }
}

#[test]
fn scalar_lanes_agree_too() {
    let mut sage_husa = TrackerConfig::linear(FilterKind::ImccAickf);
    sage_husa.filter.adaptation.memory = Memory::SageHusa { fading: 0.97 };
    assert_fleet_agrees(sage_husa, 9, 41, "Sage–Husa");
    let mut rk4 = TrackerConfig::linear(FilterKind::Ckf);
    rk4.integrator = sideslip_estimator::Integrator::Rk4;
    assert_fleet_agrees(rk4, 9, 42, "RK4");
}

/// The kinds of the lanes kernel.
const LANES_KINDS: [FilterKind; 5] = [
    FilterKind::Ckf,
    FilterKind::MccCkf,
    FilterKind::ImccCkf,
    FilterKind::Aickf,
    FilterKind::ImccAickf,
];

/// `base` as lane `l` of a mixed group: linear vehicles and Fiala vehicles
/// at μ = 0.3, 0.6, 1.0 and 1.5, every third one with a roll term.
fn mixed_tyre_config(base: TrackerConfig, l: usize) -> TrackerConfig {
    let mut config = base;
    match l % 5 {
        0 => {}
        k => {
            config.vehicle.tyre = TyreModel::Fiala;
            config.vehicle.friction = [0.3, 0.6, 1.0, 1.5][k - 1];
        }
    }
    if l % 3 == 2 {
        config.vehicle.roll_gradient = 0.008;
    }
    config
}

/// A hard manoeuvre of `steps` samples at 100 Hz: road-wheel steering up
/// to 0.15 rad at 20 m/s, the truth integrated with a Fiala tyre at μ =
/// `friction`, so that the axles slide on low-μ lanes.
fn saturating_manoeuvre(steps: usize, seed: u64, friction: f64) -> Vec<Sample> {
    let params = VehicleParams {
        tyre: TyreModel::Fiala,
        friction,
        ..VehicleParams::default()
    };
    let model = SingleTrack::new(params);
    let mut rng = Rng::new(seed);
    let mut truth = Vector3::new(0.0, 0.0, 20.0);
    (0..steps)
        .map(|k| {
            let t = k as f64 * 0.01;
            let controls = Controls {
                steer: 0.15 * (2.0 * std::f64::consts::PI * 0.3 * t).sin(),
                ax: 0.2 * (0.2 * t).sin(),
            };
            if k > 0 {
                for _ in 0..10 {
                    truth = model.transition(&truth, &controls, 0.001);
                }
            }
            let z = model.measure(&truth, &controls);
            Sample {
                t_us: k as i64 * 10_000,
                steer: controls.steer * params.steering_ratio,
                ax: controls.ax,
                yaw_rate: Some(z[0] + SENSOR_STD[0] * rng.normal()),
                ay: Some(z[1] + SENSOR_STD[1] * rng.normal()),
                speed: Some(z[2] + SENSOR_STD[2] * rng.normal()),
            }
        })
        .collect()
}

/// Whether the front axle's slip of `estimate` is beyond the sliding slip
/// α_sl = 3·μ·F_zf/c_f of `config`'s vehicle (SPEC §1.4).
fn front_slides(config: &TrackerConfig, estimate: &Estimate, steer: f64) -> bool {
    let v = &config.vehicle;
    let front_load = v.mass * 9.81 / (v.cg_to_front + v.cg_to_rear) * v.cg_to_rear;
    let sliding = 3.0 * v.friction * front_load / v.cornering_front;
    let u = estimate.speed.max(config.min_speed);
    let slip = estimate.beta + v.cg_to_front * estimate.yaw_rate / u - steer / v.steering_ratio;
    slip.abs() >= sliding
}

/// Hazardous tracks for `count` lanes, every other one on a sliding car:
/// the hazards of the random tracks with the steering of a hard manoeuvre
/// at μ = 0.5.
fn sliding_tracks(count: usize, seed: u64) -> Vec<Vec<Sample>> {
    (0..count)
        .map(|l| {
            let seed = seed + l as u64;
            if l % 2 == 0 {
                hazardous_track(seed, 500)
            } else {
                let hard = saturating_manoeuvre(500, seed, 0.5);
                hazardous_track(seed, 500)
                    .into_iter()
                    .zip(hard)
                    .map(|(h, s)| Sample {
                        steer: if h.steer.is_finite() && h.steer.abs() < 10.0 {
                            s.steer
                        } else {
                            h.steer
                        },
                        ..h
                    })
                    .collect()
            }
        })
        .collect()
}

/// Fiala vehicles at several μ, with and without a roll term, mixed with
/// linear vehicles in one group, run in the lanes for every kind of the
/// kernel, and agree with their trackers on hazardous tracks, half of them
/// hard enough to slide (SPEC §1.4–1.5); on three states and with the
/// stiffness scale (SPEC §1.6).
#[test]
fn fiala_and_roll_vehicles_run_in_the_lanes() {
    for scale in [Augmentation::None, Augmentation::StiffnessScale] {
        for (i, kind) in LANES_KINDS.into_iter().enumerate() {
            let mut rng = Rng::new(430 + i as u64);
            let configs: Vec<TrackerConfig> = (0..13)
                .map(|l| {
                    let mut config =
                        mixed_tyre_config(varied_config(TrackerConfig::linear(kind), &mut rng), l);
                    config.vehicle.augment = scale;
                    config
                })
                .collect();
            let lanes = Lanes::new(&configs).unwrap();
            assert!(
                (0..configs.len()).all(|l| lanes.mode(l) == Mode::Lanes),
                "{kind}, {scale}"
            );
            let tracks = sliding_tracks(configs.len(), 4300 + 100 * i as u64);
            let (difference, compared, in_lanes, _) = compare(&configs, &configs, &tracks, 440 + i as u64);
            if let Some(why) = difference {
                panic!("{kind}, {scale}, mixed tyres: {why}");
            }
            assert!(
                in_lanes as f64 > 0.6 * compared as f64,
                "{kind}, {scale}: only {in_lanes} of {compared} steps in lanes"
            );
        }
    }
}

/// Whether lane `l` has the other state count than its block in
/// [`a_fleet_of_mixed_state_counts_agrees`].
fn odd_one(l: usize) -> bool {
    (l / WIDTH).is_multiple_of(3) && l % WIDTH == 2
}

/// A fleet that mixes three-state and four-state vehicles (SPEC §1.6):
/// blocks of one state count run in the kernel, a lane with the other state
/// count than its block's plan runs scalar, and every lane agrees with its
/// tracker.
#[test]
fn a_fleet_of_mixed_state_counts_agrees() {
    let mut rng = Rng::new(57);
    let count = 6 * WIDTH + 3;
    let configs: Vec<TrackerConfig> = (0..count)
        .map(|l| {
            let mut config = mixed_tyre_config(
                varied_config(TrackerConfig::linear(FilterKind::ImccAickf), &mut rng),
                l,
            );
            // Blocks alternate; the third lane of every third block has the
            // other state count than its block.
            if ((l / WIDTH) % 2 == 1) != odd_one(l) {
                config = augmented(config);
            }
            config
        })
        .collect();
    let lanes = Lanes::new(&configs).unwrap();
    for l in 0..count {
        let expected = if odd_one(l) { Mode::Scalar } else { Mode::Lanes };
        assert_eq!(lanes.mode(l), expected, "lane {l}");
    }
    let tracks = sliding_tracks(count, 5700);
    let (difference, compared, in_lanes, _) = compare(&configs, &configs, &tracks, 58);
    if let Some(why) = difference {
        panic!("mixed state counts: {why}");
    }
    assert!(
        in_lanes as f64 > 0.6 * compared as f64,
        "only {in_lanes} of {compared} steps in lanes"
    );
}

#[test]
fn a_fleet_of_mixed_kinds_agrees() {
    let mut rng = Rng::new(51);
    let configs: Vec<TrackerConfig> = (0..29)
        .map(|_| {
            let kind = FilterKind::ALL[(rng.next_u64() % 9) as usize];
            varied_config(TrackerConfig::linear(kind), &mut rng)
        })
        .collect();
    let tracks: Vec<Vec<Sample>> = (0..29).map(|l| hazardous_track(5100 + l, 400)).collect();
    let (difference, ..) = compare(&configs, &configs, &tracks, 52);
    assert_eq!(difference, None);
}

#[test]
fn the_kernel_covers_the_cubature_covariance_forms() {
    let kinds = FilterKind::ALL;
    let configs: Vec<TrackerConfig> = kinds.iter().map(|k| TrackerConfig::linear(*k)).collect();
    // One lane per block, so that each block takes its lane's plan.
    let spread: Vec<TrackerConfig> = configs
        .iter()
        .flat_map(|c| std::iter::repeat_n(*c, WIDTH))
        .collect();
    // The same kinds on four states (SPEC §1.6) cover the same.
    let scaled: Vec<TrackerConfig> = spread.iter().map(|c| augmented(*c)).collect();
    for lanes in [Lanes::new(&spread).unwrap(), Lanes::new(&scaled).unwrap()] {
        for (i, kind) in kinds.iter().enumerate() {
            let expected = match kind {
                FilterKind::Srckf | FilterKind::ImccAickfSqrt | FilterKind::Ekf | FilterKind::Ukf => {
                    Mode::Scalar
                }
                _ => Mode::Lanes,
            };
            assert_eq!(lanes.mode(i * WIDTH), expected, "{kind}");
        }
    }
    // In a block of mixed plans, the lanes with the first plan are lanes.
    let mixed = Lanes::new(&configs).unwrap();
    assert_eq!(mixed.mode(0), Mode::Lanes);
    assert_eq!(mixed.mode(1), Mode::Scalar, "srckf");
    assert_eq!(mixed.mode(2), Mode::Scalar, "mcc-ckf: another plan than ckf");
}

#[test]
fn clean_samples_stay_on_the_fast_path() {
    let (track, _) = steering_manoeuvre(500, 61);
    let configs = vec![TrackerConfig::linear(FilterKind::default()); 2 * WIDTH];
    let mut lanes = Lanes::new(&configs).unwrap();
    let samples: Vec<Option<Sample>> = vec![None; configs.len()];
    let mut out = vec![None; configs.len()];
    let mut current = samples;
    for s in &track {
        current.fill(Some(*s));
        lanes.step(&current, &mut out);
    }
    let counts = lanes.counts();
    // The first sample initialises through the scalar code; the others are
    // lanes steps.
    assert_eq!(counts.scalar, configs.len() as u64);
    assert_eq!(counts.lanes, (track.len() as u64 - 1) * configs.len() as u64);
}

/// The kernel repeats the scalar arithmetic operation by operation: on
/// clean data (every step in lanes after the first) the estimates are not
/// just close but identical, bit for bit.
#[test]
fn clean_fleets_are_bit_identical() {
    for (kind, scale) in LANES_KINDS
        .into_iter()
        .flat_map(|k| [(k, Augmentation::None), (k, Augmentation::StiffnessScale)])
    {
        let mut rng = Rng::new(65);
        let configs: Vec<TrackerConfig> = (0..WIDTH + 3)
            .map(|_| {
                let mut config = varied_config(TrackerConfig::linear(kind), &mut rng);
                config.vehicle.augment = scale;
                config
            })
            .collect();
        let tracks: Vec<Vec<Sample>> = (0..configs.len())
            .map(|l| steering_manoeuvre(400, 650 + l as u64).0)
            .collect();
        let mut lanes = Lanes::new(&configs).unwrap();
        let mut trackers: Vec<Tracker> = configs.iter().map(|c| Tracker::new(*c).unwrap()).collect();
        for k in 0..400 {
            step_both(&mut lanes, &mut trackers, &tracks, k, kind);
        }
        assert_eq!(
            lanes.counts().scalar,
            configs.len() as u64,
            "{kind}, {scale}: only the first samples"
        );
    }
}

/// A vehicle with the a_y bias state (SPEC §1.7) is four states like the
/// stiffness scale's, but its fourth state is not the kernel's ζ: in a
/// block of stiffness-scale lanes it runs on its own tracker, never in
/// the kernel, and its estimates are its tracker's bit for bit (while the
/// stiffness-scale lanes beside it stay in the kernel).
#[test]
fn ay_bias_vehicles_run_on_their_trackers() {
    for kind in LANES_KINDS {
        let mut rng = Rng::new(67);
        let configs: Vec<TrackerConfig> = (0..2 * WIDTH + 1)
            .map(|l| {
                let mut config = varied_config(TrackerConfig::linear(kind), &mut rng);
                config.vehicle.augment = match l % 2 {
                    0 => Augmentation::StiffnessScale,
                    _ => Augmentation::AyBias,
                };
                config
            })
            .collect();
        let mut lanes = Lanes::new(&configs).unwrap();
        for (l, config) in configs.iter().enumerate() {
            let expected = match config.vehicle.augment {
                Augmentation::AyBias => Mode::Scalar,
                _ => Mode::Lanes,
            };
            assert_eq!(lanes.mode(l), expected, "{kind}, lane {l}");
        }
        let tracks: Vec<Vec<Sample>> = (0..configs.len())
            .map(|l| steering_manoeuvre(300, 670 + l as u64).0)
            .collect();
        let mut trackers: Vec<Tracker> = configs.iter().map(|c| Tracker::new(*c).unwrap()).collect();
        for k in 0..300 {
            step_both(&mut lanes, &mut trackers, &tracks, k, kind);
        }
        let biased = configs
            .iter()
            .filter(|c| c.vehicle.augment == Augmentation::AyBias)
            .count();
        let counts = lanes.counts();
        assert_eq!(
            counts.scalar,
            (configs.len() + biased * 299) as u64,
            "{kind}: every ay-bias step scalar, the others' first only: {counts:?}"
        );
        assert!(
            trackers
                .iter()
                .filter(|t| t.config().vehicle.augment == Augmentation::AyBias)
                .all(|t| matches!(t.filter(), TrackerFilter::AyBias(_))),
            "{kind}"
        );
    }
}

/// Steps sample `k` of every track through the lanes and through each
/// lane's own tracker, asserts that they agree bit for bit, and returns the
/// trackers' estimates.
fn step_both(
    lanes: &mut Lanes,
    trackers: &mut [Tracker],
    tracks: &[Vec<Sample>],
    k: usize,
    kind: FilterKind,
) -> Vec<Estimate> {
    let samples: Vec<Option<Sample>> = tracks.iter().map(|t| Some(t[k])).collect();
    let mut out = vec![None; trackers.len()];
    lanes.step(&samples, &mut out);
    trackers
        .iter_mut()
        .enumerate()
        .map(|(l, tracker)| {
            let expected = tracker.step(&tracks[l][k]).unwrap();
            assert_eq!(out[l], Some(Ok(expected)), "{kind}, lane {l}, sample {k}");
            expected
        })
        .collect()
}

/// Fiala and roll lanes mixed with linear ones repeat the scalar arithmetic
/// too: on clean tracks, half of them sliding, every estimate is identical
/// bit for bit, with estimates on both sides of the sliding slip.
#[test]
fn clean_mixed_tyre_fleets_are_bit_identical() {
    for (i, (kind, scale)) in LANES_KINDS
        .into_iter()
        .flat_map(|k| [(k, Augmentation::None), (k, Augmentation::StiffnessScale)])
        .enumerate()
    {
        let mut rng = Rng::new(66 + i as u64);
        let configs: Vec<TrackerConfig> = (0..2 * WIDTH + 1)
            .map(|l| {
                let mut config = mixed_tyre_config(varied_config(TrackerConfig::linear(kind), &mut rng), l);
                config.vehicle.augment = scale;
                config
            })
            .collect();
        let tracks: Vec<Vec<Sample>> = (0..configs.len())
            .map(|l| match l % 2 {
                0 => steering_manoeuvre(400, 660 + l as u64).0,
                _ => saturating_manoeuvre(400, 660 + l as u64, 0.6),
            })
            .collect();
        let mut lanes = Lanes::new(&configs).unwrap();
        let mut trackers: Vec<Tracker> = configs.iter().map(|c| Tracker::new(*c).unwrap()).collect();
        let (mut gripping, mut sliding) = (0, 0);
        for k in 0..400 {
            for (l, expected) in step_both(&mut lanes, &mut trackers, &tracks, k, kind)
                .into_iter()
                .enumerate()
            {
                if configs[l].vehicle.tyre == TyreModel::Fiala {
                    if front_slides(&configs[l], &expected, tracks[l][k].steer) {
                        sliding += 1;
                    } else {
                        gripping += 1;
                    }
                }
            }
        }
        assert!(
            sliding > 100 && gripping > 100,
            "{kind}, {scale}: {sliding} sliding, {gripping} gripping"
        );
        let counts = lanes.counts();
        assert!(
            counts.lanes as f64 >= 0.95 * (counts.lanes + counts.scalar) as f64,
            "{kind}, {scale}: {counts:?}"
        );
    }
}

/// The comparison can fail: a lane whose reference has a 0.1 % heavier
/// vehicle, or a 1e-9 larger initial variance, is caught.
#[test]
fn a_perturbed_lane_is_caught() {
    for kind in [FilterKind::Ckf, FilterKind::ImccAickf, FilterKind::Ekf] {
        let (configs, tracks) = fleet(TrackerConfig::linear(kind), 10, 71);
        let mut heavier = configs.clone();
        heavier[6].vehicle.mass *= 1.001;
        let (difference, ..) = compare(&configs, &heavier, &tracks, 71);
        let why = difference.expect("a heavier reference vehicle must differ");
        assert!(why.starts_with("lane 6"), "{why}");
        let mut wider = configs.clone();
        wider[3].filter.initial_covariance[1] *= 1.0 + 1e-9;
        let (difference, ..) = compare(&configs, &wider, &tracks, 71);
        assert!(difference.expect("must differ").starts_with("lane 3"));
    }
}

#[test]
fn run_fleet_equals_per_vehicle_trackers() {
    let kind_configs = [FilterKind::ImccAickf, FilterKind::Ckf, FilterKind::Ukf];
    let mut rng = Rng::new(81);
    // More than one rayon chunk, mixed kinds, an empty track.
    let configs: Vec<TrackerConfig> = (0..150)
        .map(|i| varied_config(TrackerConfig::linear(kind_configs[i % 3]), &mut rng))
        .collect();
    let tracks: Vec<Vec<Sample>> = (0..150)
        .map(|l| {
            if l == 17 {
                Vec::new()
            } else {
                hazardous_track(8100 + l as u64, 30 + (l * 7) % 300)
            }
        })
        .collect();
    let views: Vec<&[Sample]> = tracks.iter().map(Vec::as_slice).collect();
    let results = run_fleet(&configs, &views).unwrap();
    assert_eq!(results.len(), configs.len());
    for (v, (config, track)) in configs.iter().zip(&tracks).enumerate() {
        let mut tracker = Tracker::new(*config).unwrap();
        assert_eq!(results[v].len(), track.len());
        for (k, (sample, result)) in track.iter().zip(&results[v]).enumerate() {
            if let Some(why) = difference(result, &tracker.step(sample)) {
                panic!("vehicle {v}, sample {k}: {why}");
            }
        }
    }
}

#[test]
fn run_fleet_reports_bad_input() {
    let mut bad = TrackerConfig::linear(FilterKind::default());
    bad.vehicle.mass = -1.0;
    let configs = vec![TrackerConfig::linear(FilterKind::default()); 70]
        .into_iter()
        .chain([bad])
        .collect::<Vec<_>>();
    let tracks: Vec<&[Sample]> = vec![&[]; 71];
    let err = run_fleet(&configs, &tracks).unwrap_err();
    assert_eq!(err.field, "lanes[70].vehicle.mass");
    let err = run_fleet(&configs, &tracks[..3]).unwrap_err();
    assert!(err.to_string().contains("71 configurations for 3 tracks"));
}

#[test]
fn a_reseated_lane_starts_a_new_vehicle() {
    let (configs, tracks) = fleet(TrackerConfig::linear(FilterKind::default()), 12, 91);
    let mut lanes = Lanes::new(&configs).unwrap();
    let mut samples = vec![None; 12];
    let mut out = vec![None; 12];
    for k in 0..40 {
        for (slot, track) in samples.iter_mut().zip(&tracks) {
            *slot = track.get(k).copied();
        }
        lanes.step(&samples, &mut out);
    }
    // Lane 5 becomes an EKF vehicle, lane 9 a lighter IMCC-AICKF vehicle.
    let mut ekf = TrackerConfig::linear(FilterKind::Ekf);
    ekf.vehicle.mass = 1200.0;
    let mut light = TrackerConfig::linear(FilterKind::default());
    light.vehicle.mass = 1100.0;
    lanes.reseat(5, ekf).unwrap();
    lanes.reseat(9, light).unwrap();
    assert_eq!(lanes.mode(5), Mode::Scalar);
    assert_eq!(lanes.mode(9), Mode::Lanes);
    let mut bad = light;
    bad.max_gap = -1.0;
    assert_eq!(lanes.reseat(9, bad).unwrap_err().field, "lanes[9].max_gap");
    let mut fresh = [Tracker::new(ekf).unwrap(), Tracker::new(light).unwrap()];
    let (new_track, _) = steering_manoeuvre(200, 92);
    for sample in &new_track {
        samples.fill(None);
        samples[5] = Some(*sample);
        samples[9] = Some(*sample);
        lanes.step(&samples, &mut out);
        for (tracker, lane) in fresh.iter_mut().zip([5, 9]) {
            let expected = tracker.step(sample);
            let got = out[lane].as_ref().expect("a result for a stepped lane");
            assert_eq!(difference(got, &expected), None, "lane {lane}");
        }
        assert!(out
            .iter()
            .enumerate()
            .all(|(l, o)| o.is_some() == (l == 5 || l == 9)));
    }
}

#[test]
fn rejections_leave_the_lane_unchanged() {
    let (track, _) = steering_manoeuvre(120, 95);
    let configs = vec![TrackerConfig::linear(FilterKind::default()); 3];
    let mut lanes = Lanes::new(&configs).unwrap();
    let mut tracker = Tracker::new(configs[0]).unwrap();
    let mut out = vec![None; 3];
    for (k, s) in track.iter().enumerate() {
        let mut bad = *s;
        bad.ax = f64::NAN;
        let mut old = *s;
        old.t_us = -1;
        lanes.step(
            &[Some(*s), Some(bad), Some(if k > 0 { old } else { *s })],
            &mut out,
        );
        let expected = tracker.step(s).unwrap();
        assert_eq!(out[0], Some(Ok(expected)));
        assert!(matches!(
            out[1],
            Some(Err(SampleError::NonFiniteInput { field: "ax", .. }))
        ));
        if k > 0 {
            assert_eq!(
                out[2],
                Some(Err(SampleError::OutOfOrder {
                    t_us: -1,
                    last_t_us: 0
                }))
            );
        }
    }
    // Lane 1 never accepted a sample: its next good one initialises it.
    lanes.step(&[None, Some(track[0]), None], &mut out);
    let first = out[1].unwrap().unwrap();
    assert!(first.flags & flags::INITIALISED != 0);
}

/// A lane exported as a tracker is the tracker that saw the lane's
/// samples (the same serialised state), and a tracker installed in a lane
/// (a free one, or one pushed at the end) continues there as it would on
/// its own, bit for bit: the checkpoint and restore of the service's lanes.
#[test]
// `k` is the sample index of every track at once.
#[allow(clippy::needless_range_loop)]
fn lanes_export_and_install_trackers_bit_for_bit() {
    let kinds = [
        FilterKind::ImccAickf,
        FilterKind::Ckf,
        FilterKind::Srckf,
        FilterKind::ImccAickf,
        FilterKind::Ekf,
        FilterKind::Aickf,
    ];
    let configs: Vec<TrackerConfig> = kinds.iter().map(|k| TrackerConfig::with_kind(*k)).collect();
    let tracks: Vec<Vec<Sample>> = (0..configs.len())
        .map(|l| hazardous_track(7100 + l as u64, 300))
        .collect();
    let bytes = |t: &Tracker| postcard::to_allocvec(t).expect("encode");
    let mut lanes = Lanes::new(&configs).unwrap();
    let mut trackers: Vec<Tracker> = configs.iter().map(|c| Tracker::new(*c).unwrap()).collect();
    let mut out = vec![None; configs.len()];
    for k in 0..150 {
        let samples: Vec<Option<Sample>> = tracks.iter().map(|t| Some(t[k])).collect();
        lanes.step(&samples, &mut out);
        for (l, tracker) in trackers.iter_mut().enumerate() {
            let expected = tracker.step(&tracks[l][k]);
            assert_eq!(
                format!("{:?}", out[l]),
                format!("{:?}", Some(expected)),
                "lane {l}, {k}"
            );
        }
    }
    // Every lane exported; lanes 0 and 1 swapped through install, lane 3
    // moved to a new lane at the end.
    let exported: Vec<Tracker> = (0..configs.len()).map(|l| lanes.export(l)).collect();
    for (l, (got, want)) in exported.iter().zip(&trackers).enumerate() {
        assert_eq!(bytes(got), bytes(want), "lane {l}");
        assert_eq!(lanes.last_estimate(l), want.last_estimate(), "lane {l}");
    }
    lanes.install(0, exported[1].clone());
    lanes.install(1, exported[0].clone());
    assert_eq!(lanes.push(exported[3].clone()), configs.len());
    let fresh = TrackerConfig::with_kind(FilterKind::Ckf);
    lanes.reseat(3, fresh).unwrap();
    // Each lane's track and reference tracker now.
    let mut lane_refs: Vec<(usize, Tracker)> = [1, 0, 2, 3, 4, 5, 3]
        .into_iter()
        .enumerate()
        .map(|(l, v)| match l {
            3 => (v, Tracker::new(fresh).unwrap()),
            _ => (v, trackers[v].clone()),
        })
        .collect();
    let mut out = vec![None; lanes.len()];
    for k in 150..300 {
        let samples: Vec<Option<Sample>> = lane_refs.iter().map(|(v, _)| Some(tracks[*v][k])).collect();
        if k % 2 == 0 {
            lanes.step_sequential(&samples, &mut out);
        } else {
            // One lane at a time.
            for (l, sample) in samples.iter().enumerate() {
                out[l] = sample.map(|s| lanes.step_lane(l, &s));
            }
        }
        for (l, (v, tracker)) in lane_refs.iter_mut().enumerate() {
            let expected = tracker.step(&tracks[*v][k]);
            assert_eq!(
                format!("{:?}", out[l]),
                format!("{:?}", Some(expected)),
                "lane {l}, {k}"
            );
        }
    }
    for (l, (_, tracker)) in lane_refs.iter().enumerate() {
        assert_eq!(bytes(&lanes.export(l)), bytes(tracker), "lane {l} at the end");
    }
    assert!(lanes.counts().lanes > 400, "{:?}", lanes.counts());
}
