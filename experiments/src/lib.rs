//! The Monte Carlo protocol of SPEC §6: cases (scenario × noise × filter
//! configuration), each run over the same noise seeds, with the RMSE of r,
//! β and u per seed, reduced to mean ± standard deviation.
//!
//! Truth runs are simulated once per scenario and shared; every filter sees
//! the same noise realisations (common random numbers), so differences
//! between filters are not differences between noise draws. Work is spread
//! over all cores with rayon, one (case, seed) pair per task.

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod dry_limit;
pub mod figures;
pub mod own_model;
pub mod reidentify;
pub mod tables;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use sideslip_estimator::smoother::{Smoother, SmootherMethod};
use sideslip_estimator::{Rmse, Tracker, TrackerConfig};
use sideslip_sim::{
    fleet_vehicle, simulate_truth, Manoeuvre, NoiseModel, Road, Run, Scenario, SensorConfig, Truth,
};

use sideslip_convert::sample_from_sim;

/// The configuration of filter `kind` on the paper's model, the linear
/// single track on three states (SPEC §1.1–1.3): the experiments reproduce
/// the paper, whatever the service's default model (since 2026-12-20 the
/// Fiala tyre with the stiffness scale, SPEC §1.6).
pub fn paper_config(kind: sideslip_estimator::FilterKind) -> TrackerConfig {
    TrackerConfig::linear(kind)
}

/// The base seed of every experiment: results are reproducible.
pub const BASE_SEED: u64 = 20_261_213;

/// Entry speed of the slalom in the experiments, m/s. SPEC §5 names 60 km/h,
/// but following ±1.5 m cones every 18 m at 60 km/h takes about 12.7 m/s² of
/// lateral acceleration, more than μ·g on a dry road: the car leaves the
/// path at the friction limit. 40 km/h (about 5.6 m/s²) keeps the slalom a
/// test of the estimator rather than of the tyres' saturation.
pub const SLALOM_SPEED: f64 = 40.0 / 3.6;

/// The two manoeuvres of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Track {
    /// ISO 3888-1 double lane change at 80 km/h.
    DoubleLaneChange,
    /// Slalom (the paper's serpentine) at [`SLALOM_SPEED`].
    Slalom,
}

impl Track {
    /// Both tracks.
    pub const ALL: [Track; 2] = [Track::DoubleLaneChange, Track::Slalom];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Track::DoubleLaneChange => "double lane change",
            Track::Slalom => "slalom",
        }
    }

    fn manoeuvre(self) -> Manoeuvre {
        match self {
            Track::DoubleLaneChange => "double-lane-change".parse().unwrap_or_default(),
            Track::Slalom => "slalom"
                .parse::<Manoeuvre>()
                .unwrap_or_default()
                .with_entry_speed(SLALOM_SPEED),
        }
    }
}

/// The noise models of SPEC §5 by their command-line names.
pub const NOISES: [&str; 5] = ["gaussian", "contaminated", "student-t", "impulsive", "wheel-slip"];

/// One experiment case: a scenario, a noise model and a tracker
/// configuration, with a label for the tables.
#[derive(Clone, Debug)]
pub struct Case {
    /// The manoeuvre.
    pub track: Track,
    /// The road.
    pub road: Road,
    /// The noise model's name (one of [`NOISES`]).
    pub noise: &'static str,
    /// The tracker's configuration.
    pub config: TrackerConfig,
    /// What the tables call this configuration (e.g. `imcc-aickf`).
    pub label: String,
    /// `Some`: the offline smoother of the whole run instead of the causal
    /// tracker.
    pub smoother: Option<SmootherMethod>,
}

impl Case {
    /// A case with `config`, labelled by its filter kind.
    pub fn new(track: Track, road: Road, noise: &'static str, config: TrackerConfig) -> Self {
        Self {
            track,
            road,
            noise,
            label: config.filter.kind.name().to_string(),
            config,
            smoother: None,
        }
    }

    /// The same case smoothed offline with `method`, labelled by its name.
    pub fn smoothed(mut self, method: SmootherMethod) -> Self {
        self.label = method.name().to_string();
        self.smoother = Some(method);
        self
    }

    /// The same case with another label.
    pub fn labelled(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
}

/// Mean and sample standard deviation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stat {
    /// Mean over the seeds.
    pub mean: f64,
    /// Standard deviation over the seeds.
    pub std: f64,
}

impl Stat {
    /// The mean and sample standard deviation of `values`.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        Self {
            mean,
            std: var.sqrt(),
        }
    }
}

/// The outcome of one case over all seeds.
#[derive(Clone, Debug)]
pub struct CaseResult {
    /// The case.
    pub case: Case,
    /// RMSE of the yaw rate, rad/s.
    pub yaw_rate: Stat,
    /// RMSE of the sideslip angle, rad.
    pub beta: Stat,
    /// RMSE of the speed, m/s.
    pub speed: Stat,
    /// Seeds run.
    pub seeds: usize,
    /// Mean time per tracker step, ns (wall clock inside the worker).
    pub ns_per_step: f64,
}

/// Simulated truths, one per (track, road), computed once.
pub struct Truths {
    runs: HashMap<(Track, Road), Truth>,
}

impl Truths {
    /// Simulates every (track, road) pair the cases need, in parallel.
    pub fn for_cases(cases: &[Case]) -> Result<Self, String> {
        let mut keys: Vec<(Track, Road)> = cases.iter().map(|c| (c.track, c.road)).collect();
        keys.sort_by_key(|(t, r)| (*t, r.friction().to_bits()));
        keys.dedup();
        let runs = keys
            .par_iter()
            .map(|&(track, road)| {
                simulate_truth(&Scenario::new(track.manoeuvre(), road))
                    .map(|truth| ((track, road), truth))
                    .map_err(|e| format!("{} on {road}: {e}", track.name()))
            })
            .collect::<Result<HashMap<_, _>, _>>()?;
        Ok(Self { runs })
    }

    fn get(&self, track: Track, road: Road) -> &Truth {
        &self.runs[&(track, road)]
    }

    /// Seed `seed`'s sensor run of `case`'s scenario.
    pub fn sensor_run(&self, case: &Case, seed: u64) -> Result<Run, String> {
        let model: NoiseModel = case.noise.parse().map_err(|e| format!("{e}"))?;
        let sensors = SensorConfig::new(model);
        fleet_vehicle(self.get(case.track, case.road), &sensors, "mc", BASE_SEED, seed)
            .map_err(|e| e.to_string())
    }
}

/// RMSE of (r, β, u) of one tracker (or, with `smoother`, one offline
/// smoothing) over one run, and the time it took.
pub fn run_one(
    config: TrackerConfig,
    smoother: Option<SmootherMethod>,
    run: &Run,
) -> Result<([f64; 3], f64), String> {
    let samples: Vec<_> = run.samples.iter().map(sample_from_sim).collect();
    let start = Instant::now();
    let estimates: Vec<_> = match smoother {
        None => {
            let mut tracker = Tracker::new(config).map_err(|e| e.to_string())?;
            samples.iter().map(|s| tracker.step(s)).collect()
        }
        Some(method) => {
            Smoother::new(config, method)
                .and_then(|mut s| s.smooth(&samples))
                .map_err(|e| e.to_string())?
                .estimates
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let mut rmse = [Rmse::default(); 3];
    for (estimate, truth) in estimates.iter().zip(&run.samples) {
        if let Ok(e) = estimate {
            rmse[0].add(e.yaw_rate, truth.true_yaw_rate);
            rmse[1].add(e.beta, truth.true_beta);
            rmse[2].add(e.speed, truth.true_speed);
        }
    }
    Ok((rmse.map(|r| r.value().unwrap_or(f64::NAN)), seconds))
}

/// Runs every case over `seeds` seeds on all cores, with a progress bar
/// labelled `stage`.
pub fn run_cases(cases: &[Case], seeds: u64, stage: &str) -> Result<Vec<CaseResult>, String> {
    let truths = Truths::for_cases(cases)?;
    let total = cases.len() as u64 * seeds;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template(
            "{prefix:>10} [{bar:40}] {pos}/{len} runs, {elapsed} elapsed, ETA {eta}",
        )
        .map_err(|e| e.to_string())?
        .progress_chars("=> "),
    );
    bar.set_prefix(stage.to_string());
    let steps = AtomicU64::new(0);
    let outcomes: Vec<(usize, [f64; 3], f64)> = (0..cases.len())
        .into_par_iter()
        .flat_map(|c| (0..seeds).into_par_iter().map(move |s| (c, s)))
        .map(|(c, seed)| {
            let run = truths.sensor_run(&cases[c], seed)?;
            let (rmse, seconds) = run_one(cases[c].config, cases[c].smoother, &run)?;
            steps.fetch_add(run.samples.len() as u64, Ordering::Relaxed);
            bar.inc(1);
            Ok((c, rmse, seconds / run.samples.len() as f64))
        })
        .collect::<Result<_, String>>()?;
    bar.finish_and_clear();
    let mut grouped: Vec<Vec<([f64; 3], f64)>> = vec![Vec::new(); cases.len()];
    for (c, rmse, per_step) in outcomes {
        grouped[c].push((rmse, per_step));
    }
    Ok(cases
        .iter()
        .zip(grouped)
        .map(|(case, runs)| {
            let column = |i: usize| runs.iter().map(|(r, _)| r[i]).collect::<Vec<_>>();
            CaseResult {
                case: case.clone(),
                yaw_rate: Stat::of(&column(0)),
                beta: Stat::of(&column(1)),
                speed: Stat::of(&column(2)),
                seeds: runs.len(),
                ns_per_step: runs.iter().map(|(_, t)| t).sum::<f64>() / runs.len() as f64 * 1e9,
            }
        })
        .collect())
}
