//! The batch engine: any filter of the family over many vehicles at once, in
//! structure-of-arrays lanes, with rayon across blocks of lanes.
//!
//! [`Lanes`] holds one lane per vehicle, each built from its own
//! [`TrackerConfig`] (vehicle parameters, noise and tuning may differ lane by
//! lane), and steps every lane with one sample (or none) per call.
//! [`run_fleet`] runs whole tracks of many vehicles, chunked across rayon.
//!
//! # Same results as the per-vehicle tracker
//!
//! A lane's estimates and errors are the ones a [`Tracker`](crate::Tracker) with the lane's
//! configuration returns for the same samples, with the sample semantics of
//! SPEC §3 and §4.6: initialisation, rejections (the lane is left exactly as
//! it was), gap resets, low-speed mode, partial updates and predict-only
//! steps, jitter, covariance and non-finite resets, flags, iterations and
//! NIS. The tests (`tests/batch.rs`) check every estimate of randomised
//! fleets against per-vehicle trackers.
//!
//! # Design
//!
//! Lanes come in blocks of [`WIDTH`] vehicles. In a block, each state entry,
//! covariance entry, noise entry and adaptation-window entry is one
//! contiguous array over the block's vehicles, and the common step — a
//! predict and a complete, plausible measurement update (SPEC §4.1, §4.3,
//! §4.4) — runs as one kernel over all of them, written operation by
//! operation as the scalar filter computes it (compiled for AVX2/FMA where
//! the CPU has them, detected at run time). A sample whose step takes a rare
//! branch — the first sample, a gap, low speed, a rejection, an absent or
//! implausible channel, a Cholesky that needs jitter, a non-finite result —
//! is handled by exactly the scalar code: the lane's state is gathered into
//! its own [`Tracker`](crate::Tracker), stepped, and scattered back.
//!
//! The kernel covers the covariance-form cubature filters: `ckf`, `mcc-ckf`,
//! `imcc-ckf`, `aickf` and `imcc-aickf` (windowed adaptation, joint or
//! per-channel kernel, fixed or adaptive width), for the linear and the
//! Fiala tyre (SPEC §1.4, a per-lane selection between the brush law and
//! its saturated branch) with or without the roll term (SPEC §1.5), mixed
//! freely in a block, on the three states `[r, β, u]` and on the four of
//! the online stiffness scale (SPEC §1.6, `vehicle.augment =
//! stiffness-scale`: 2·4 cubature points, ζ held to ±`MAX_LOG_SCALE`, the
//! slips scaled by `e^ζ` through the axle law, ζ's process noise from
//! `filter.augmented`, and Q adapted on four states with ζ's rate held).
//! The kernel is one code for both state counts, generic over N; a block's
//! arrays hold one state count, which is part of its plan: a block takes
//! the plan of its first covered lane, and a lane with another state count
//! (or kind, or option) than its block's runs scalar. Fleets that mix state
//! counts run fastest with each block's [`WIDTH`] consecutive lanes of one
//! state count. The square-root forms
//! (`srckf`, `imcc-aickf-sqrt`: Givens rotations with a `hypot` per entry),
//! the baselines `ekf` and `ukf`, RK4 integration and Sage–Husa memory run
//! per lane through their scalar tracker ([`Mode::Scalar`]): same results,
//! without the lanes speed-up.
//!
//! A lane in the kernel keeps no tracker: its state is the block's arrays
//! (and its configuration and latest estimate beside them). A rare step
//! gathers the lane into its block's scratch tracker (one per block, built
//! at the block's first rare step and rebuilt when a lane's configuration
//! differs from its own), steps it and scatters it back; [`Lanes::export`]
//! gathers a new tracker for a checkpoint,
//! and [`Lanes::install`] and [`Lanes::push`] put a tracker (a restored
//! checkpoint) into a lane, scattered into the arrays when the kernel covers
//! it. A kernel step allocates nothing.
//!
//! ```
//! use sideslip_estimator::batch::{run_fleet, Lanes};
//! use sideslip_estimator::{FilterKind, Sample, Tracker, TrackerConfig};
//!
//! // Three vehicles of different mass.
//! let configs: Vec<TrackerConfig> = [1400.0, 1500.0, 1900.0]
//!     .into_iter()
//!     .map(|mass| {
//!         let mut config = TrackerConfig::with_kind(FilterKind::ImccAickf);
//!         config.vehicle.mass = mass;
//!         config
//!     })
//!     .collect();
//! let sample = |k: i64| Sample {
//!     t_us: k * 10_000,
//!     steer: 0.3,
//!     ax: 0.0,
//!     yaw_rate: Some(0.05),
//!     ay: Some(1.0),
//!     speed: Some(20.0),
//! };
//!
//! // Step all lanes together, one sample (or none) per lane per call.
//! let mut lanes = Lanes::new(&configs)?;
//! let mut out = vec![None; lanes.len()];
//! for k in 0..50 {
//!     let samples = [Some(sample(k)), None, Some(sample(k))];
//!     lanes.step(&samples, &mut out);
//!     assert!(out[1].is_none(), "an idle lane has no result");
//! }
//! let mut reference = Tracker::new(configs[0])?;
//! let expected = (0..50).map(|k| reference.step(&sample(k))).last().unwrap()?;
//! assert_eq!(out[0], Some(Ok(expected)));
//!
//! // Or whole tracks, chunked across rayon.
//! let track: Vec<Sample> = (0..50).map(sample).collect();
//! let results = run_fleet(&configs, &[&track, &track[..10], &[]])?;
//! assert_eq!(results[0].last(), Some(&Ok(expected)));
//! assert_eq!((results[1].len(), results[2].len()), (10, 0));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod adaptation;
mod block;
mod cubature;
mod dispatch;
mod filter;
mod lane;
mod linalg;
mod pack;
mod step;
mod vehicle;

use rayon::prelude::*;

pub use block::{Mode, StepCounts};
pub use pack::WIDTH;

use crate::config::ConfigError;
use crate::tracker::{Estimate, Sample, SampleError, Tracker, TrackerConfig};
use block::Block;

/// Blocks per rayon task in [`Lanes::step`] (64 lanes).
const BLOCKS_PER_TASK: usize = 16;

/// Fewest blocks that [`Lanes::step`] spreads over rayon's pool. A step's
/// fork and join cost tens of µs on a loaded 2-vCPU machine: at 100 lanes
/// (25 blocks) the parallel step measured a third of the sequential one's
/// throughput, at 1 000 lanes it was ahead.
const MIN_PARALLEL_BLOCKS: usize = 64;

/// Lanes per rayon task in [`run_fleet`].
const LANES_PER_CHUNK: usize = 64;

/// One filter per lane, all stepped together (see the [module docs](self)).
#[derive(Clone, Debug, Default)]
pub struct Lanes {
    blocks: Vec<Block>,
    len: usize,
}

impl Lanes {
    /// One fresh lane per configuration. Fails with the first invalid
    /// field, named with its lane (`lanes[3].vehicle.mass`).
    pub fn new(configs: &[TrackerConfig]) -> Result<Self, ConfigError> {
        let blocks = configs
            .chunks(WIDTH)
            .enumerate()
            .map(|(b, chunk)| Block::new(chunk, b * WIDTH))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            blocks,
            len: configs.len(),
        })
    }

    /// Number of lanes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no lanes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// How lane `lane` is stepped: in the lanes kernel, or by its scalar
    /// tracker. Panics if `lane ≥ len()`.
    pub fn mode(&self, lane: usize) -> Mode {
        self.blocks[lane / WIDTH].mode(lane % WIDTH)
    }

    /// How many lane steps took the lanes kernel and how many a scalar
    /// tracker, since the lanes were built.
    pub fn counts(&self) -> StepCounts {
        let mut total = StepCounts::default();
        for block in &self.blocks {
            total += block.counts();
        }
        total
    }

    /// Re-seats lane `lane` for a new vehicle: a fresh filter with `config`,
    /// as if built by [`Lanes::new`]; its next sample initialises it. On a
    /// configuration error the lane is unchanged. Panics if `lane ≥ len()`.
    pub fn reseat(&mut self, lane: usize, config: TrackerConfig) -> Result<(), ConfigError> {
        self.check_lane(lane);
        self.blocks[lane / WIDTH].reseat(lane % WIDTH, config, lane)
    }

    /// Lane `lane`'s configuration. Panics if `lane ≥ len()`.
    pub fn config(&self, lane: usize) -> &TrackerConfig {
        self.check_lane(lane);
        self.blocks[lane / WIDTH].config(lane % WIDTH)
    }

    /// Lane `lane`'s latest estimate since its filter was created or
    /// installed, as [`Tracker::last_estimate`] has it. Panics if
    /// `lane ≥ len()`.
    pub fn last_estimate(&self, lane: usize) -> Option<&Estimate> {
        self.check_lane(lane);
        self.blocks[lane / WIDTH].last_estimate(lane % WIDTH)
    }

    /// Lane `lane` as a [`Tracker`] of its own: the tracker that has seen
    /// the lane's samples, bit for bit (what it serialises to, and the
    /// results of every later step). The checkpoint form of a lane;
    /// [`Lanes::install`] puts it back. Panics if `lane ≥ len()`.
    pub fn export(&self, lane: usize) -> Tracker {
        self.check_lane(lane);
        self.blocks[lane / WIDTH].export(lane % WIDTH)
    }

    /// Replaces lane `lane` with `tracker`, as it is: the lane continues
    /// from the tracker's state with the tracker's configuration (a kind
    /// the kernel does not cover, or a plan other than the block's, keeps
    /// the tracker and is stepped by it). Panics if `lane ≥ len()`.
    pub fn install(&mut self, lane: usize, tracker: Tracker) {
        self.check_lane(lane);
        self.blocks[lane / WIDTH].install(lane % WIDTH, tracker);
    }

    /// Adds a lane holding `tracker` (as [`Lanes::install`] would) and
    /// returns its index, `len()` before the call. Lanes are never removed:
    /// a caller done with a lane leaves it idle and installs the next
    /// vehicle's tracker in it.
    pub fn push(&mut self, tracker: Tracker) -> usize {
        let lane = self.len;
        match self.blocks.last_mut() {
            Some(block) if block.len() < WIDTH => block.push(tracker),
            _ => self.blocks.push(Block::with_tracker(tracker)),
        }
        self.len += 1;
        lane
    }

    /// Steps lane `lane` alone with `sample` (its block's other lanes
    /// idle), on the calling thread: what [`Lanes::step`] gives that lane.
    /// Panics if `lane ≥ len()`.
    pub fn step_lane(&mut self, lane: usize, sample: &Sample) -> Result<Estimate, SampleError> {
        self.check_lane(lane);
        let block = &mut self.blocks[lane / WIDTH];
        let (mut samples, mut out) = ([None; WIDTH], [None; WIDTH]);
        let n = block.len();
        samples[lane % WIDTH] = Some(*sample);
        block.step(&samples[..n], &mut out[..n]);
        out[lane % WIDTH]
            .take()
            .expect("a block gives a result for every lane with a sample")
    }

    fn check_lane(&self, lane: usize) {
        assert!(
            lane < self.len,
            "lane {lane} is out of range: there are {} lanes",
            self.len
        );
    }

    /// Steps every lane with its sample: `samples[l]` is lane `l`'s sample
    /// or `None` (an idle lane, left as it is), and `out[l]` becomes lane
    /// `l`'s estimate or error (`None` for an idle lane). A rejected sample
    /// leaves its lane exactly as it was. Blocks run in parallel on rayon's
    /// pool when there are many.
    ///
    /// Panics unless `samples` and `out` both have [`Lanes::len`] entries.
    pub fn step(&mut self, samples: &[Option<Sample>], out: &mut [Option<Result<Estimate, SampleError>>]) {
        self.check_lengths(samples, out);
        if self.blocks.len() >= MIN_PARALLEL_BLOCKS {
            self.blocks
                .par_chunks_mut(BLOCKS_PER_TASK)
                .zip(samples.par_chunks(BLOCKS_PER_TASK * WIDTH))
                .zip(out.par_chunks_mut(BLOCKS_PER_TASK * WIDTH))
                .for_each(|((blocks, samples), out)| step_blocks(blocks, samples, out));
        } else {
            step_blocks(&mut self.blocks, samples, out);
        }
    }

    /// [`Lanes::step`] on the calling thread only.
    pub fn step_sequential(
        &mut self,
        samples: &[Option<Sample>],
        out: &mut [Option<Result<Estimate, SampleError>>],
    ) {
        self.check_lengths(samples, out);
        step_blocks(&mut self.blocks, samples, out);
    }

    fn check_lengths(&self, samples: &[Option<Sample>], out: &[Option<Result<Estimate, SampleError>>]) {
        assert!(
            samples.len() == self.len && out.len() == self.len,
            "Lanes::step needs one sample slot and one output slot per lane: {} lanes, {} samples, {} outputs",
            self.len,
            samples.len(),
            out.len()
        );
    }
}

/// Steps `blocks` in order with their lanes' samples.
fn step_blocks(
    blocks: &mut [Block],
    samples: &[Option<Sample>],
    out: &mut [Option<Result<Estimate, SampleError>>],
) {
    for ((block, samples), out) in blocks
        .iter_mut()
        .zip(samples.chunks(WIDTH))
        .zip(out.chunks_mut(WIDTH))
    {
        block.step(samples, out);
    }
}

/// The estimates and errors of a whole fleet: `tracks[v]` is vehicle `v`'s
/// samples in order, run with `configs[v]`; the result's entry `v` has one
/// result per sample, as [`Tracker::step`](crate::Tracker::step) returns them. Vehicles run in
/// chunks of lanes across rayon's pool.
///
/// Fails when a configuration is invalid or when `configs` and `tracks`
/// differ in length.
pub fn run_fleet(
    configs: &[TrackerConfig],
    tracks: &[&[Sample]],
) -> Result<Vec<Vec<Result<Estimate, SampleError>>>, ConfigError> {
    if configs.len() != tracks.len() {
        return Err(ConfigError::new(
            "tracks",
            format!(
                "{} configurations for {} tracks; give one configuration per vehicle",
                configs.len(),
                tracks.len()
            ),
        ));
    }
    let chunks = configs
        .par_chunks(LANES_PER_CHUNK)
        .zip(tracks.par_chunks(LANES_PER_CHUNK))
        .enumerate()
        .map(|(c, (configs, tracks))| {
            run_chunk(configs, tracks).map_err(|e| {
                // Lane numbers in the error are the fleet's.
                let offset = c * LANES_PER_CHUNK;
                renumber(e, offset)
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

/// One chunk of [`run_fleet`] on the calling thread.
fn run_chunk(
    configs: &[TrackerConfig],
    tracks: &[&[Sample]],
) -> Result<Vec<Vec<Result<Estimate, SampleError>>>, ConfigError> {
    let mut lanes = Lanes::new(configs)?;
    let mut results: Vec<Vec<_>> = tracks.iter().map(|t| Vec::with_capacity(t.len())).collect();
    let longest = tracks.iter().map(|t| t.len()).max().unwrap_or(0);
    let mut samples = vec![None; configs.len()];
    let mut out = vec![None; configs.len()];
    for k in 0..longest {
        for (slot, track) in samples.iter_mut().zip(tracks) {
            *slot = track.get(k).copied();
        }
        lanes.step_sequential(&samples, &mut out);
        for (result, vehicle) in out.iter_mut().zip(&mut results) {
            if let Some(result) = result.take() {
                vehicle.push(result);
            }
        }
    }
    Ok(results)
}

/// `e` with a chunk-local lane number `lanes[i]` turned into `lanes[offset + i]`.
fn renumber(e: ConfigError, offset: usize) -> ConfigError {
    let Some(rest) = e.field.strip_prefix("lanes[") else {
        return e;
    };
    match rest.split_once(']') {
        Some((index, tail)) => match index.parse::<usize>() {
            Ok(i) => ConfigError::new(format!("lanes[{}]{tail}", i + offset), e.message),
            Err(_) => e,
        },
        None => e,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{FilterKind, KernelShape};

    /// A vehicle's samples: a steering manoeuvre with measurement noise,
    /// outliers, an absent channel, a gap and a duplicate now and then.
    fn track(vehicle: u64, len: usize) -> Vec<Sample> {
        let mut state = vehicle.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut noise = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut t_us = 0;
        (0..len)
            .map(|k| {
                t_us += if k % 211 == 210 { 800_000 } else { 10_000 };
                let t = t_us as f64 * 1e-6;
                let steer = 0.4 * (0.9 * t + vehicle as f64).sin();
                let mut sample = Sample {
                    t_us: if k % 173 == 172 { t_us - 10_000 } else { t_us },
                    steer,
                    ax: 0.3 * (0.2 * t).cos(),
                    yaw_rate: Some(0.02 * steer * 20.0 + 0.005 * noise()),
                    ay: Some(1.5 * steer * 20.0 / 5.0 + 0.05 * noise()),
                    speed: Some(20.0 + 0.5 * (0.1 * t).sin() + 0.05 * noise()),
                };
                if k % 37 == 36 {
                    sample.ay = sample.ay.map(|ay| ay + 5.0);
                }
                if k % 101 == 100 {
                    sample.ay = None;
                }
                sample
            })
            .collect()
    }

    /// Enough lanes for the parallel step (and a partial last block): the
    /// same results as the sequential step.
    #[test]
    fn the_parallel_step_equals_the_sequential_step() {
        let configs: Vec<TrackerConfig> = (0..MIN_PARALLEL_BLOCKS * WIDTH + 3)
            .map(|v| {
                let kind = [FilterKind::ImccAickf, FilterKind::Ckf, FilterKind::Ukf][v % 3];
                let mut config = TrackerConfig::with_kind(kind);
                config.vehicle.mass *= 1.0 + 0.001 * v as f64;
                config
            })
            .collect();
        let tracks: Vec<Vec<Sample>> = (0..configs.len() as u64).map(|v| track(v, 60)).collect();
        let mut parallel = Lanes::new(&configs).unwrap();
        let mut sequential = parallel.clone();
        let (mut a, mut b) = (vec![None; configs.len()], vec![None; configs.len()]);
        for k in 0..60 {
            // Every seventh lane idle at each step.
            let samples: Vec<Option<Sample>> = tracks
                .iter()
                .enumerate()
                .map(|(v, t)| ((v + k) % 7 != 0).then_some(t[k]))
                .collect();
            parallel.step(&samples, &mut a);
            sequential.step_sequential(&samples, &mut b);
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "sample {k}");
        }
    }

    /// The baseline build of the kernel gives what the AVX2 build gives, bit
    /// for bit (on CPUs without AVX2 both runs take the baseline build).
    #[test]
    fn the_baseline_kernel_equals_the_avx2_kernel() {
        // Three states on the linear tyre unless set otherwise below.
        let linear = TrackerConfig::linear;
        let mut options = linear(FilterKind::ImccAickf);
        options.filter.adaptation.weighted = true;
        options.filter.adaptation.adapt_q = true;
        options.filter.correntropy.kernel = KernelShape::PerChannel;
        let mut fiala = linear(FilterKind::ImccAickf);
        fiala.vehicle.tyre = crate::TyreModel::Fiala;
        fiala.vehicle.friction = 0.3;
        fiala.vehicle.roll_gradient = 0.008;
        // The stiffness scale (SPEC §1.6) on four states.
        let augmented = |mut config: TrackerConfig| {
            config.vehicle.augment = crate::Augmentation::StiffnessScale;
            config
        };
        let mut dry = fiala;
        dry.vehicle.friction = 1.5;
        let bases = [
            linear(FilterKind::ImccAickf),
            options,
            fiala,
            linear(FilterKind::Ckf),
            linear(FilterKind::Aickf),
            augmented(options),
            augmented(dry),
            augmented(linear(FilterKind::Ckf)),
            // The default model: Fiala μ 1.5 with the stiffness scale.
            TrackerConfig::with_kind(FilterKind::ImccAickf),
        ];
        for base in bases {
            let configs: Vec<TrackerConfig> = (0..2 * WIDTH + 1)
                .map(|v| {
                    let mut config = base;
                    config.vehicle.mass *= 1.0 + 0.03 * v as f64;
                    config
                })
                .collect();
            let tracks: Vec<Vec<Sample>> = (0..configs.len() as u64).map(|v| track(v, 600)).collect();
            let run = |portable: bool| {
                dispatch::FORCE_PORTABLE.with(|f| f.set(portable));
                let mut lanes = Lanes::new(&configs).unwrap();
                let mut out = vec![None; configs.len()];
                let mut log = Vec::new();
                for k in 0..600 {
                    let samples: Vec<Option<Sample>> = tracks.iter().map(|t| Some(t[k])).collect();
                    lanes.step_sequential(&samples, &mut out);
                    log.push(format!("{out:?}"));
                }
                dispatch::FORCE_PORTABLE.with(|f| f.set(false));
                (log, lanes.counts())
            };
            let (portable, counts) = run(true);
            let (detected, _) = run(false);
            assert!(counts.lanes > counts.scalar, "{:?}: {counts:?}", base.filter.kind);
            for (k, (a, b)) in portable.iter().zip(&detected).enumerate() {
                assert_eq!(a, b, "{:?}, sample {k}", base.filter.kind);
            }
        }
    }
}
