//! Checkpoint → restore → continue gives bit-identical estimates to never
//! stopping, for every filter and for the adaptive options (SPEC §4.6,
//! issue: durable filter state).

mod common;

use common::steering_manoeuvre;
use sideslip_estimator::{Augmentation, Estimate, FilterKind, Memory, Tracker, TrackerConfig, TyreModel};

fn bits(e: &Estimate) -> Vec<u64> {
    let mut v = vec![
        e.t_us as u64,
        e.yaw_rate.to_bits(),
        e.beta.to_bits(),
        e.speed.to_bits(),
    ];
    v.extend(e.covariance.iter().map(|c| c.to_bits()));
    v.push(e.nis.map_or(u64::MAX, f64::to_bits));
    v.push(u64::from(e.iterations));
    v.push(u64::from(e.flags));
    v
}

fn round_trip(config: TrackerConfig, label: &str) {
    let (mut samples, _) = steering_manoeuvre(1_200, 31);
    // Include a gap, an absent channel and an outlier before the checkpoint.
    samples[200].ay = None;
    samples[300].ay = samples[300].ay.map(|v| v + 5.0);
    for s in &mut samples[400..] {
        s.t_us += 1_000_000;
    }
    let mut uninterrupted = Tracker::new(config).unwrap();
    let mut first_half = Tracker::new(config).unwrap();
    for s in &samples[..600] {
        uninterrupted.step(s).unwrap();
        first_half.step(s).unwrap();
    }
    let bytes = postcard::to_allocvec(&first_half).unwrap();
    drop(first_half);
    let mut restored: Tracker = postcard::from_bytes(&bytes).unwrap();
    for (k, s) in samples[600..].iter().enumerate() {
        let a = uninterrupted.step(s).unwrap();
        let b = restored.step(s).unwrap();
        assert_eq!(
            bits(&a),
            bits(&b),
            "{label}: estimate {k} after the restore differs"
        );
    }
}

#[test]
fn checkpoint_round_trip_continues_bit_identically() {
    for kind in FilterKind::ALL {
        round_trip(TrackerConfig::with_kind(kind), kind.name());
    }
}

#[test]
fn checkpoint_round_trip_with_the_saturating_tyre_and_roll() {
    for kind in FilterKind::ALL {
        let mut config = TrackerConfig::with_kind(kind);
        config.vehicle.tyre = TyreModel::Fiala;
        config.vehicle.friction = 0.5;
        config.vehicle.roll_gradient = 0.01;
        round_trip(config, &format!("{kind}, Fiala tyre, roll term"));
    }
}

#[test]
fn checkpoint_round_trip_with_the_stiffness_scale() {
    for kind in FilterKind::ALL {
        let mut config = TrackerConfig::with_kind(kind);
        config.vehicle.tyre = TyreModel::Fiala;
        config.vehicle.augment = Augmentation::StiffnessScale;
        round_trip(config, &format!("{kind}, stiffness scale (SPEC §1.6)"));
    }
}

#[test]
fn checkpoint_round_trip_with_the_ay_bias() {
    for kind in FilterKind::ALL {
        let mut config = TrackerConfig::with_kind(kind);
        config.vehicle.roll_gradient = 0.008;
        config.vehicle.augment = Augmentation::AyBias;
        round_trip(config, &format!("{kind}, a_y bias (SPEC §1.7)"));
    }
}

#[test]
fn checkpoint_round_trip_with_adaptive_options() {
    let mut config = common::all_options_config();
    round_trip(config, "adaptive kernel, per channel, Q adaptation");
    config.filter.adaptation.memory = Memory::SageHusa { fading: 0.97 };
    config.filter.kind = FilterKind::ImccAickfSqrt;
    round_trip(config, "Sage–Husa, square root");
}
