//! Robustness of the filters: an outlier barely moves the robust filter, and
//! a million hostile samples never produce a NaN, a broken covariance or a
//! panic, for any filter (SPEC §4.6).

mod common;

use common::{steering_manoeuvre, Rng, SENSOR_STD};
use nalgebra::Matrix3;
use sideslip_estimator::linalg::cholesky;
use sideslip_estimator::{
    flags, Augmentation, Estimate, FilterKind, Sample, SampleError, Tracker, TrackerConfig, TrackerFilter,
    TyreModel,
};

/// The estimates at the outlier step of a clean run, of the same run with
/// one 100σ a_y outlier there, and of a predict-only step there (no channel),
/// for the default configuration of `kind` told the simulated sensors' noise
/// (the default a_y noise is the model error of a real car, SPEC §5 and
/// results/defaults.md, which this model-generated data does not have).
fn with_and_without_outlier(kind: FilterKind, at: usize) -> (Estimate, Estimate, Estimate) {
    let (samples, _) = steering_manoeuvre(at + 1, 21);
    let mut config = TrackerConfig::with_kind(kind);
    config.filter.measurement_noise = SENSOR_STD.map(|s| s * s);
    config.filter.adaptation.r_ceiling = SENSOR_STD.map(|s| 2.0 * s * s);
    let mut clean = Tracker::new(config).unwrap();
    for s in &samples[..at] {
        clean.step(s).unwrap();
    }
    let mut dirty = clean.clone();
    let mut blind = clean.clone();
    let mut outlier = samples[at];
    outlier.ay = outlier.ay.map(|ay| ay + 100.0 * SENSOR_STD[1]);
    let nothing = Sample {
        yaw_rate: None,
        ay: None,
        speed: None,
        ..samples[at]
    };
    (
        clean.step(&samples[at]).unwrap(),
        dirty.step(&outlier).unwrap(),
        blind.step(&nothing).unwrap(),
    )
}

/// One 100σ outlier on a_y moves the IMCC-AICKF's sideslip estimate by less
/// than 5 % of what it moves the CKF's.
///
/// Sideslip is the measure: it is what the outlier drags the CKF with, and
/// what the service exists to estimate. The paper's joint kernel answers the
/// outlier by setting the whole sample aside, so the yaw rate and speed of
/// the robust filter lose that sample's (clean) gyro and wheel-speed
/// correction instead: they may differ from the clean run by at most about
/// that correction (the clean estimate's distance from the prediction), and
/// are not dragged beyond it by the outlier.
#[test]
fn an_outlier_barely_moves_the_robust_filter() {
    for at in [150, 400, 777] {
        let (ckf_clean, ckf_dirty, _) = with_and_without_outlier(FilterKind::Ckf, at);
        let ckf_moved = (ckf_dirty.beta - ckf_clean.beta).abs();
        assert!(
            ckf_moved > 10.0 * ckf_clean.covariance[3].sqrt(),
            "the outlier must drag the CKF visibly"
        );
        for kind in [FilterKind::ImccAickf, FilterKind::ImccAickfSqrt] {
            let (clean, dirty, prediction) = with_and_without_outlier(kind, at);
            let moved = (dirty.beta - clean.beta).abs();
            assert!(
                moved < 0.05 * ckf_moved,
                "{kind} at {at}: β moved {moved:e}, CKF {ckf_moved:e}"
            );
            assert!(dirty.flags & flags::OUTLIER != 0);
            for (name, moved, correction) in [
                (
                    "yaw rate",
                    dirty.yaw_rate - clean.yaw_rate,
                    prediction.yaw_rate - clean.yaw_rate,
                ),
                ("speed", dirty.speed - clean.speed, prediction.speed - clean.speed),
            ] {
                assert!(
                    moved.abs() <= 1.5 * correction.abs() + 1e-9,
                    "{kind} at {at}: {name} moved {moved:e}, the clean update's correction is {correction:e}"
                );
            }
        }
    }
}

/// A hostile sample stream: plausible driving most of the time, with
/// standstill, reversing, sign-flipping steering, absent channels, NaN and
/// ±∞, huge values, huge and zero gaps, and time going backwards.
struct Hostile {
    rng: Rng,
    t_us: i64,
    speed: f64,
}

impl Hostile {
    fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed),
            t_us: 0,
            speed: 20.0,
        }
    }

    fn channel(&mut self, nominal: f64) -> Option<f64> {
        let rng = &mut self.rng;
        match rng.uniform() {
            p if p < 0.05 => None,
            p if p < 0.07 => Some(f64::NAN),
            p if p < 0.08 => Some(f64::INFINITY),
            p if p < 0.09 => Some(f64::NEG_INFINITY),
            p if p < 0.095 => Some(rng.range(-1e12, 1e12)),
            p if p < 0.10 => Some(f64::MAX * rng.range(-1.0, 1.0)),
            _ => Some(nominal * (1.0 + 0.05 * rng.normal()) + 0.05 * rng.normal()),
        }
    }

    fn next(&mut self) -> Sample {
        let rng = &mut self.rng;
        // The clock only moves forward; a few samples go back in time or
        // repeat the last time, and must be rejected.
        let t_us = match rng.uniform() {
            p if p < 0.003 => self.t_us,
            p if p < 0.006 => self.t_us - rng.range(1.0, 1e5) as i64,
            p => {
                self.t_us += match p {
                    p if p < 0.01 => rng.range(5e5, 1e7) as i64,
                    p if p < 0.0105 => rng.range(1e9, 1e12) as i64,
                    _ => rng.range(1_000.0, 60_000.0) as i64,
                };
                self.t_us
            }
        };
        self.speed = match rng.uniform() {
            p if p < 0.001 => 0.0,
            p if p < 0.002 => -rng.range(0.5, 5.0),
            p if p < 0.01 => rng.range(0.0, 60.0),
            _ => (self.speed + 0.01 * (20.0 - self.speed) + 0.2 * rng.normal()).clamp(-5.0, 70.0),
        };
        let steer = match rng.uniform() {
            p if p < 0.002 => f64::NAN,
            p if p < 0.05 => rng.range(-10.0, 10.0),
            _ => rng.range(-0.3, 0.3) * if rng.chance(0.5) { 1.0 } else { -1.0 },
        };
        let ax = if rng.chance(0.002) {
            f64::INFINITY
        } else {
            rng.range(-8.0, 8.0)
        };
        let (speed, yaw_rate, ay) = (
            self.speed,
            steer * self.speed / 40.0,
            steer * self.speed * self.speed / 40.0,
        );
        Sample {
            t_us,
            steer,
            ax,
            yaw_rate: self.channel(yaw_rate),
            ay: self.channel(ay),
            speed: self.channel(speed),
        }
    }
}

fn hostile_run(config: TrackerConfig, steps: usize, seed: u64) {
    let kind = config.filter.kind;
    let mut tracker = Tracker::new(config).unwrap();
    let mut stream = Hostile::new(seed);
    let (mut accepted, mut resets) = (0usize, 0usize);
    let mut flag_counts = [0usize; 11];
    for step in 0..steps {
        let sample = stream.next();
        let before = tracker.clone();
        match tracker.step(&sample) {
            Ok(estimate) => {
                accepted += 1;
                let state = estimate.state();
                assert!(
                    state.iter().all(|v| v.is_finite()),
                    "{kind} step {step}: state {state}"
                );
                let p: Matrix3<f64> = tracker_covariance(&tracker);
                assert!(
                    p.iter().all(|v| v.is_finite()),
                    "{kind} step {step}: covariance {p}"
                );
                assert!(
                    (p - p.transpose()).abs().max() <= 1e-12 * p.abs().max(),
                    "{kind} step {step}: asymmetric {p}"
                );
                assert!(
                    cholesky(&p).is_some(),
                    "{kind} step {step}: not positive definite {p}"
                );
                assert!(estimate.nis.is_none_or(|v| v.is_finite() && v >= 0.0));
                for (bit, count) in flag_counts.iter_mut().enumerate() {
                    *count += usize::from(estimate.flags & (1 << bit) != 0);
                }
                if estimate.flags & (flags::COV_RESET | flags::NONFINITE_RESET) != 0 {
                    resets += 1;
                }
            }
            Err(error) => {
                assert!(matches!(
                    error,
                    SampleError::NonFiniteInput { .. }
                        | SampleError::ImplausibleInput { .. }
                        | SampleError::OutOfOrder { .. }
                        | SampleError::Duplicate { .. }
                ));
                assert!(
                    tracker == before,
                    "{kind} step {step}: a rejected sample changed the tracker"
                );
            }
        }
    }
    eprintln!("{kind}: accepted {accepted}, flag counts (bits 0..10) {flag_counts:?}");
    assert!(
        accepted > steps * 9 / 10,
        "{kind}: only {accepted} of {steps} accepted"
    );
    // Resets are allowed under this abuse, but must stay the exception.
    assert!(resets < steps / 20, "{kind}: {resets} resets in {steps} steps");
}

/// The covariance of `[r, β, u]`, after checking the whole covariance and
/// state of an augmented filter (SPEC §1.6, §1.7) too.
fn tracker_covariance(tracker: &Tracker) -> Matrix3<f64> {
    let whole = match tracker.filter() {
        TrackerFilter::Augmented(augmented) => {
            Some((augmented.augmented_covariance(), augmented.augmented_state()))
        }
        TrackerFilter::AyBias(biased) => Some((biased.augmented_covariance(), biased.augmented_state())),
        TrackerFilter::Plain(_) => None,
    };
    if let Some((p, x)) = whole {
        assert!(p.iter().all(|v| v.is_finite()), "augmented covariance {p}");
        assert!(
            (p - p.transpose()).abs().max() <= 1e-12 * p.abs().max(),
            "asymmetric {p}"
        );
        assert!(
            cholesky(&p).is_some(),
            "augmented covariance not positive definite {p}"
        );
        assert!(x.iter().all(|v| v.is_finite()), "augmented state {x}");
    }
    tracker.filter().covariance()
}

const HOSTILE_STEPS: usize = 1_000_000;

/// The Fiala tyre on a wet road with a roll term (SPEC §1.4–1.5): the
/// saturating model, whose Jacobian rows vanish when an axle slides.
fn saturating(kind: FilterKind) -> TrackerConfig {
    let mut config = TrackerConfig::with_kind(kind);
    config.vehicle.tyre = TyreModel::Fiala;
    config.vehicle.friction = 0.5;
    config.vehicle.roll_gradient = 0.01;
    config
}

/// The saturating model with the online stiffness scale (SPEC §1.6).
fn augmented(kind: FilterKind) -> TrackerConfig {
    let mut config = saturating(kind);
    config.vehicle.augment = Augmentation::StiffnessScale;
    config
}

/// The saturating model with the a_y bias state (SPEC §1.7).
fn biased(kind: FilterKind) -> TrackerConfig {
    let mut config = saturating(kind);
    config.vehicle.augment = Augmentation::AyBias;
    config
}

macro_rules! hostile_tests {
    ($($name:ident, $saturating:ident, $augmented:ident, $biased:ident => $kind:expr),* $(,)?) => {
        $(
            /// 10⁶ hostile samples keep every covariance finite, symmetric and
            /// positive definite and every estimate finite.
            #[test]
            fn $name() {
                hostile_run(TrackerConfig::with_kind($kind), HOSTILE_STEPS, 0x5eed ^ $kind as u64);
            }

            /// The same with the saturating tyre and the roll term.
            #[test]
            fn $saturating() {
                hostile_run(saturating($kind), HOSTILE_STEPS, 0xf1a1a ^ $kind as u64);
            }

            /// The same with the stiffness-scale state: the whole 4×4
            /// covariance stays SPD.
            #[test]
            fn $augmented() {
                hostile_run(augmented($kind), HOSTILE_STEPS, 0x5ca1e ^ $kind as u64);
            }

            /// The same with the a_y bias state: the whole 4×4 covariance
            /// stays SPD.
            #[test]
            fn $biased() {
                hostile_run(biased($kind), HOSTILE_STEPS, 0xb1a5 ^ $kind as u64);
            }
        )*
    };
}

hostile_tests! {
    hostile_ckf, hostile_fiala_ckf, hostile_scaled_ckf, hostile_biased_ckf => FilterKind::Ckf,
    hostile_srckf, hostile_fiala_srckf, hostile_scaled_srckf, hostile_biased_srckf => FilterKind::Srckf,
    hostile_mcc_ckf, hostile_fiala_mcc_ckf, hostile_scaled_mcc_ckf, hostile_biased_mcc_ckf => FilterKind::MccCkf,
    hostile_imcc_ckf, hostile_fiala_imcc_ckf, hostile_scaled_imcc_ckf, hostile_biased_imcc_ckf => FilterKind::ImccCkf,
    hostile_aickf, hostile_fiala_aickf, hostile_scaled_aickf, hostile_biased_aickf => FilterKind::Aickf,
    hostile_imcc_aickf, hostile_fiala_imcc_aickf, hostile_scaled_imcc_aickf, hostile_biased_imcc_aickf => FilterKind::ImccAickf,
    hostile_imcc_aickf_sqrt, hostile_fiala_imcc_aickf_sqrt, hostile_scaled_imcc_aickf_sqrt, hostile_biased_imcc_aickf_sqrt => FilterKind::ImccAickfSqrt,
    hostile_ekf, hostile_fiala_ekf, hostile_scaled_ekf, hostile_biased_ekf => FilterKind::Ekf,
    hostile_ukf, hostile_fiala_ukf, hostile_scaled_ukf, hostile_biased_ukf => FilterKind::Ukf,
}
