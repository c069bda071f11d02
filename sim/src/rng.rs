//! A small, dependency-free, seeded pseudo-random number generator for the
//! sensor noise of SPEC §5: xoshiro256++ seeded through SplitMix64, with
//! uniform, normal (Box–Muller), gamma (Marsaglia–Tsang), chi-squared,
//! Student-t and exponential variates. The same seed always gives the same
//! stream on every platform Rust's `f64` maths library is deterministic on.

/// SplitMix64: used to expand a 64-bit seed into xoshiro state and to derive
/// independent seeds (per vehicle, per channel) from a base seed.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A SplitMix64 generator starting from `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64-bit output.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

/// Derives the seed of sub-stream `stream` (a vehicle index, a sensor
/// channel) from `base`. Distinct streams of one base give distinct seeds
/// (SplitMix64's output function is a bijection of its input).
pub fn derive_seed(base: u64, stream: u64) -> u64 {
    let mixed = base ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    SplitMix64::new(mixed).next_u64()
}

/// xoshiro256++ (Blackman & Vigna), plus a cached second Box–Muller normal.
#[derive(Debug, Clone)]
pub struct Rng {
    state: [u64; 4],
    spare_normal: Option<f64>,
}

impl Rng {
    /// A generator whose state is filled from `seed` with SplitMix64 (the
    /// seeding its authors recommend; never the all-zero state).
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut seeder = SplitMix64::new(seed);
        let state = [
            seeder.next_u64(),
            seeder.next_u64(),
            seeder.next_u64(),
            seeder.next_u64(),
        ];
        Self {
            state,
            spare_normal: None,
        }
    }

    /// The next 64-bit output of xoshiro256++.
    pub fn next_u64(&mut self) -> u64 {
        let [s0, s1, s2, s3] = self.state;
        let result = s0.wrapping_add(s3).rotate_left(23).wrapping_add(s0);
        let shifted = s1 << 17;
        let mut s = [s0, s1, s2 ^ s0, s3 ^ s1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= shifted;
        s[3] = s[3].rotate_left(45);
        self.state = s;
        result
    }

    /// Uniform on `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform on the open interval `(0, 1)`: safe to take a logarithm of.
    pub fn uniform_open(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform on `[low, high)`.
    pub fn uniform_range(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.uniform()
    }

    /// Uniform integer on `low..=high` (requires `low <= high`).
    pub fn uniform_int(&mut self, low: u32, high: u32) -> u32 {
        let span = u64::from(high - low) + 1;
        // Multiply-shift: bias is below 2^-32 for spans this small.
        low + ((u128::from(self.next_u64()) * u128::from(span)) >> 64) as u32
    }

    /// `true` with probability `probability`.
    pub fn bernoulli(&mut self, probability: f64) -> bool {
        self.uniform() < probability
    }

    /// Standard normal N(0, 1) by the Box–Muller transform (both outputs
    /// used: the second is cached for the next call).
    pub fn normal(&mut self) -> f64 {
        if let Some(spare) = self.spare_normal.take() {
            return spare;
        }
        let radius = (-2.0 * self.uniform_open().ln()).sqrt();
        let angle = std::f64::consts::TAU * self.uniform();
        let (sin, cos) = angle.sin_cos();
        self.spare_normal = Some(radius * sin);
        radius * cos
    }

    /// Exponential variate with the given mean.
    pub fn exponential(&mut self, mean: f64) -> f64 {
        -mean * self.uniform_open().ln()
    }

    /// Gamma(shape, scale 1) by Marsaglia & Tsang (2000); shapes below 1
    /// use the boost `Gamma(a) = Gamma(a + 1)·U^(1/a)`. Requires `shape > 0`.
    pub fn gamma(&mut self, shape: f64) -> f64 {
        if shape < 1.0 {
            let boost = self.uniform_open().powf(1.0 / shape);
            return self.gamma(shape + 1.0) * boost;
        }
        let d = shape - 1.0 / 3.0;
        let c = 1.0 / (9.0 * d).sqrt();
        loop {
            let normal = self.normal();
            let v = 1.0 + c * normal;
            if v <= 0.0 {
                continue;
            }
            let v = v * v * v;
            let u = self.uniform_open();
            let normal_sq = normal * normal;
            if u < 1.0 - 0.0331 * normal_sq * normal_sq || u.ln() < 0.5 * normal_sq + d * (1.0 - v + v.ln()) {
                return d * v;
            }
        }
    }

    /// Chi-squared variate with `dof` degrees of freedom (`dof > 0`).
    pub fn chi_squared(&mut self, dof: f64) -> f64 {
        2.0 * self.gamma(0.5 * dof)
    }

    /// Student-t variate with `dof` degrees of freedom (unit scale; its
    /// variance is `dof/(dof − 2)` for `dof > 2`).
    pub fn student_t(&mut self, dof: f64) -> f64 {
        let normal = self.normal();
        normal / (self.chi_squared(dof) / dof).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_reference_vector() {
        // Reference outputs of SplitMix64 seeded with 1234567 (Vigna's C code).
        let mut sm = SplitMix64::new(1_234_567);
        assert_eq!(sm.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(sm.next_u64(), 3_203_168_211_198_807_973);
    }

    #[test]
    fn same_seed_same_stream_and_different_seeds_differ() {
        let mut first = Rng::seed_from_u64(42);
        let mut second = Rng::seed_from_u64(42);
        let mut other = Rng::seed_from_u64(43);
        let a: Vec<u64> = (0..100).map(|_| first.next_u64()).collect();
        let b: Vec<u64> = (0..100).map(|_| second.next_u64()).collect();
        let c: Vec<u64> = (0..100).map(|_| other.next_u64()).collect();
        assert_eq!(a, b);
        assert!(a.iter().zip(&c).all(|(x, y)| x != y));
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut rng = Rng::seed_from_u64(7);
        let count = 200_000;
        let draws: Vec<f64> = (0..count).map(|_| rng.normal()).collect();
        let mean = draws.iter().sum::<f64>() / count as f64;
        let variance = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / count as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((variance - 1.0).abs() < 0.015, "variance {variance}");
    }

    #[test]
    fn gamma_and_chi_squared_have_right_mean() {
        let mut rng = Rng::seed_from_u64(9);
        let count = 100_000;
        for shape in [0.5, 1.5, 4.0] {
            let mean = (0..count).map(|_| rng.gamma(shape)).sum::<f64>() / count as f64;
            assert!((mean / shape - 1.0).abs() < 0.02, "shape {shape}: mean {mean}");
        }
        let mean = (0..count).map(|_| rng.chi_squared(3.0)).sum::<f64>() / count as f64;
        assert!((mean - 3.0).abs() < 0.05, "chi2 mean {mean}");
    }

    #[test]
    fn uniform_int_covers_inclusive_range() {
        let mut rng = Rng::seed_from_u64(1);
        let mut seen = [false; 4];
        for _ in 0..1000 {
            let value = rng.uniform_int(3, 6);
            assert!((3..=6).contains(&value));
            seen[(value - 3) as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn derived_seeds_are_distinct() {
        let seeds: std::collections::HashSet<u64> = (0..10_000).map(|k| derive_seed(5, k)).collect();
        assert_eq!(seeds.len(), 10_000);
    }
}
