//! Shared test fixtures: a small seeded random source and a steering
//! manoeuvre generated from the filter's own model plus sensor noise.
#![allow(dead_code)]

use nalgebra::Vector3;
use sideslip_estimator::{
    Controls, KernelShape, KernelWidth, Model, Sample, SingleTrack, TrackerConfig, VehicleParams,
};

/// SplitMix64: a tiny, seedable, reproducible generator for tests.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }
}

/// Nominal sensor standard deviations of SPEC §5: yaw rate, a_y, speed.
pub const SENSOR_STD: [f64; 3] = [0.005, 0.05, 0.05];

/// A sinusoidal steering manoeuvre at about 20 m/s with light braking and
/// acceleration, integrated with the linear three-state model
/// ([`VehicleParams::linear`]) on a 1 ms grid and sampled
/// at 100 Hz with Gaussian sensor noise. Returns the samples and the true
/// states.
pub fn steering_manoeuvre(steps: usize, seed: u64) -> (Vec<Sample>, Vec<Vector3<f64>>) {
    let params = VehicleParams::linear();
    let model = SingleTrack::new(params);
    let mut rng = Rng::new(seed);
    let mut truth = Vector3::new(0.0, 0.0, 20.0);
    let mut samples = Vec::with_capacity(steps);
    let mut states = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * 0.01;
        let road_wheel = 0.04 * (2.0 * std::f64::consts::PI * 0.4 * t).sin() + 0.01 * (1.3 * t).cos();
        let controls = Controls {
            steer: road_wheel,
            ax: 0.3 * (0.2 * t).sin(),
        };
        if k > 0 {
            for _ in 0..10 {
                truth = model.transition(&truth, &controls, 0.001);
            }
        }
        let z = model.measure(&truth, &controls);
        samples.push(Sample {
            t_us: (k as i64) * 10_000,
            steer: road_wheel * params.steering_ratio,
            ax: controls.ax,
            yaw_rate: Some(z[0] + SENSOR_STD[0] * rng.normal()),
            ay: Some(z[1] + SENSOR_STD[1] * rng.normal()),
            speed: Some(z[2] + SENSOR_STD[2] * rng.normal()),
        });
        states.push(truth);
    }
    (samples, states)
}

/// The default filter on the linear three-state model with every optional
/// mechanism switched on: the per-channel kernel, the adaptive kernel width
/// and Q adaptation.
pub fn all_options_config() -> TrackerConfig {
    let mut config = TrackerConfig::linear(sideslip_estimator::FilterKind::default());
    config.filter.correntropy.kernel = KernelShape::PerChannel;
    config.filter.correntropy.kernel_width = KernelWidth::Adaptive {
        scale: 2.0,
        min_sigma: 1.0,
    };
    config.filter.adaptation.adapt_q = true;
    config
}
