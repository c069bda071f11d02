//! No sensor locked out (SPEC §4.7): a channel that the robust update sets
//! aside for longer than `readmit_after` is re-admitted, with the READMITTED
//! flag, for every filter kind with a robust update, both kernel widths and
//! both kernel shapes; and a gyro that agrees with the model keeps tracking
//! while a_y carries a large bias.

mod common;

use common::{steering_manoeuvre, SENSOR_STD};
use sideslip_estimator::{
    flags, Estimate, FilterKind, KernelShape, KernelWidth, Sample, Tracker, TrackerConfig,
};

/// The kinds whose update is the robust (IMCC) one.
const ROBUST: [FilterKind; 4] = [
    FilterKind::MccCkf,
    FilterKind::ImccCkf,
    FilterKind::ImccAickf,
    FilterKind::ImccAickfSqrt,
];

/// The paper's fixed σ = 2 and the default adaptive width.
fn widths() -> [KernelWidth; 2] {
    [KernelWidth::Fixed { sigma: 2.0 }, KernelWidth::default()]
}

/// The samples of a clean manoeuvre with `bias` added to channel `channel`
/// (0 yaw rate, 1 a_y, 2 speed) from sample `onset` on: a sensor fault the
/// model cannot explain.
fn biased(len: usize, seed: u64, channel: usize, bias: f64, onset: usize) -> Vec<Sample> {
    let (mut samples, _) = steering_manoeuvre(len, seed);
    for s in &mut samples[onset..] {
        let value = match channel {
            0 => &mut s.yaw_rate,
            1 => &mut s.ay,
            _ => &mut s.speed,
        };
        *value = value.map(|v| v + bias);
    }
    samples
}

fn run(config: TrackerConfig, samples: &[Sample]) -> Vec<Estimate> {
    let mut tracker = Tracker::new(config).unwrap();
    samples.iter().map(|s| tracker.step(s).unwrap()).collect()
}

fn readmissions(estimates: &[Estimate]) -> Vec<usize> {
    (0..estimates.len())
        .filter(|k| estimates[*k].flags & flags::READMITTED != 0)
        .collect()
}

/// A yaw-rate or a speed bias of 100σ is set aside from its
/// onset, and re-admitted once it has been set aside for `readmit_after`
/// (0.1 s, 10 samples): never before, within three samples after. The
/// re-admitting update moves the state a good part of the way to the
/// channel (all the way only where no other trusted channel disagrees:
/// a_y pulls a re-admitted, biased gyro back).
#[test]
fn a_channel_set_aside_longer_than_the_bound_is_readmitted() {
    let onset = 300;
    for kind in ROBUST {
        for width in widths() {
            for shape in [KernelShape::Joint, KernelShape::PerChannel] {
                for (channel, bias) in [(0, 100.0 * SENSOR_STD[0]), (2, 100.0 * SENSOR_STD[2])] {
                    let mut config = TrackerConfig::with_kind(kind);
                    config.filter.correntropy.kernel_width = width;
                    config.filter.correntropy.kernel = shape;
                    config.filter.correntropy.readmit_after = 0.1;
                    let samples = biased(500, 7 + channel as u64, channel, bias, onset);
                    let estimates = run(config, &samples);
                    let label = format!("{kind}, {width:?}, {shape:?}, channel {channel}");
                    let readmitted = readmissions(&estimates);
                    let first = *readmitted
                        .first()
                        .unwrap_or_else(|| panic!("{label}: never re-admitted"));
                    assert!(
                        (onset + 10..=onset + 13).contains(&first),
                        "{label}: first re-admission at sample {first}, onset {onset}"
                    );
                    let pick = |e: &Estimate| [e.yaw_rate, e.beta, e.speed][channel];
                    let (before, after) = (pick(&estimates[first - 1]), pick(&estimates[first]));
                    let measured = [samples[first].yaw_rate, None, samples[first].speed][channel].unwrap();
                    let share = (after - before) / (measured - before);
                    assert!(
                        share > 0.3,
                        "{label}: the re-admitting update moved {share:.3} of the way from {before} to {measured}"
                    );
                }
            }
        }
    }
}

/// With the default bound (0.5 s) and the paper's fixed kernel, a 3 m/s
/// wheel-speed fault is dead-reckoned past for 0.5 s, not longer; the speed
/// then follows the sensor and no further re-admission is needed.
#[test]
fn the_default_bound_limits_dead_reckoning_to_half_a_second() {
    let onset = 200;
    for kind in ROBUST {
        let mut config = TrackerConfig::with_kind(kind);
        config.filter.correntropy.kernel_width = KernelWidth::Fixed { sigma: 2.0 };
        let samples = biased(600, 11, 2, 3.0, onset);
        let estimates = run(config, &samples);
        let readmitted = readmissions(&estimates);
        assert!(!readmitted.is_empty(), "{kind}: never re-admitted");
        let first = readmitted[0];
        assert!(
            (onset + 50..=onset + 53).contains(&first),
            "{kind}: re-admitted at {first}, onset {onset}"
        );
        for (k, e) in estimates.iter().enumerate().skip(first + 5) {
            let measured = samples[k].speed.unwrap();
            assert!(
                (e.speed - measured).abs() < 0.3,
                "{kind}, sample {k}: speed {} vs {measured}",
                e.speed
            );
        }
    }
}

/// A clean run is never re-admitted: the bound is not hit by noise.
#[test]
fn clean_data_is_never_readmitted() {
    let (samples, _) = steering_manoeuvre(2_000, 5);
    for kind in ROBUST {
        for width in widths() {
            let mut config = TrackerConfig::with_kind(kind);
            config.filter.correntropy.kernel_width = width;
            assert_eq!(
                readmissions(&run(config, &samples)),
                Vec::<usize>::new(),
                "{kind}, {width:?}"
            );
        }
    }
}

/// a_y carries a 3 m/s² bias (60σ) for 4 s, and the filter's tyres are 40 %
/// softer than the simulated ones (so that dead-reckoning on the model is
/// not exact): the gyro, which agrees with the model, keeps its weight, so
/// the yaw-rate error stays below half of what the same run gets with the
/// gyro taken away over that stretch, for both kernel widths and both
/// shapes. Re-admission is off here (`readmit_after` = 1 h): it is the
/// agreement rule alone that keeps the gyro.
#[test]
fn a_gyro_that_agrees_with_the_model_is_not_set_aside_for_a_biased_ay() {
    let (onset, len) = (300, 700);
    let (_, truth) = steering_manoeuvre(len, 3);
    let dirty = biased(len, 3, 1, 3.0, onset);
    let yaw_rate_rmse = |estimates: &[Estimate]| {
        let errors: Vec<f64> = (onset..len)
            .map(|k| estimates[k].yaw_rate - truth[k][0])
            .collect();
        (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
    };
    for width in widths() {
        for shape in [KernelShape::Joint, KernelShape::PerChannel] {
            let mut config = TrackerConfig::with_kind(FilterKind::ImccAickf);
            config.filter.correntropy.kernel_width = width;
            config.filter.correntropy.kernel = shape;
            config.filter.correntropy.readmit_after = 3600.0;
            config.vehicle.cornering_front *= 0.6;
            config.vehicle.cornering_rear *= 0.6;
            let gated = yaw_rate_rmse(&run(config, &dirty));
            // The same run without the gyro over the contamination (the
            // gyro set aside) is the reference.
            let mut blind = dirty.clone();
            for s in &mut blind[onset..] {
                s.yaw_rate = None;
            }
            let without_gyro = yaw_rate_rmse(&run(config, &blind));
            assert!(
                gated < 0.5 * without_gyro,
                "{width:?}, {shape:?}: without the gyro {without_gyro:.5}, with it {gated:.5}"
            );
        }
    }
}
