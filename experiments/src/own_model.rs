//! The own-model experiment (SPEC §6.2, "Own model as truth"): the truth is
//! the filter's own model, so that the robust filters are judged on the
//! measurement noise alone, without the model error of the simulator's
//! nonlinear car. This is the setting in which the paper's claim (IMCC-AICKF's
//! β RMSE about 0.44 × the CKF's under non-Gaussian noise) can be checked.
//!
//! For each manoeuvre the inputs (δ, a_x) of the simulator's truth run are
//! replayed open loop through the estimator's `SingleTrack` (default
//! `VehicleParams`: linear tyres, no roll) with the tracker's own
//! discretisation, plus Gaussian process noise of the filter's own
//! `Q_k = Q_rate·dt` (SPEC §3.5); the clean measurements are the model's
//! `h(x, w)` (SPEC §2.1). The simulator's noise generator
//! (`sideslip_sim::synthesize`, SPEC §5.5) then adds each noise model's
//! measurement noise with the same seeds as the other tables, with the
//! inputs exact and without the a_y bias, since the filter's model has
//! neither. The process noise is scaled by each of [`Q_SCALES`], truth and
//! filters alike; one truth per (Q scale, manoeuvre, seed) serves every
//! noise model and every filter (common random numbers). Every filter kind
//! runs with its defaults, `aickf` and `imcc-aickf` also with R adaptation
//! on ([`Filter::all`]), each with the default R and with the sensors' R
//! ([`Tuning`]).

use std::fmt::Write as _;

use nalgebra::Vector3;
use rayon::prelude::*;
use sideslip_estimator::vehicle::{LATERAL_ACCELERATION, SIDESLIP, SPEED, YAW_RATE};
use sideslip_estimator::{
    flags, Controls, Estimate, FilterKind, Model, Rmse, SampleError, SingleTrack, Tracker, TrackerConfig,
};
use sideslip_sim::rng::{derive_seed, Rng};
use sideslip_sim::vehicle::VehicleState;
use sideslip_sim::{
    fleet_vehicle, vehicle_seed, AccelBias, ChannelStd, NoiseModel, Road, Run, SensorConfig, Truth,
    TruthSample,
};

use super::{Case, Stat, Track, Truths, BASE_SEED};
use sideslip_convert::sample_from_sim;

/// The random stream of the process noise, after the sensor channels'
/// streams 0–4 and the a_y bias's 5 (SPEC §5.6), of the seed's vehicle seed.
pub const PROCESS_NOISE_STREAM: u64 = 6;

/// The filters' measurement noise R in the experiment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Tuning {
    /// `TrackerConfig::with_kind` unchanged (SPEC §3.5): R's a_y entry is
    /// (1 m/s²)², sized for a real car's model error, 400 × the
    /// accelerometer's own noise.
    Defaults,
    /// The defaults with R = the sensors' nominal variances (SPEC §5.5):
    /// with Gaussian noise the CKF then knows the truth's f, h, Q and R
    /// exactly (the paper's "CKF given the true R").
    SensorR,
}

impl Tuning {
    /// Both tunings.
    pub const ALL: [Tuning; 2] = [Tuning::SensorR, Tuning::Defaults];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Tuning::Defaults => "defaults",
            Tuning::SensorR => "R = sensor σ²",
        }
    }

    /// `filter`'s default configuration under this tuning, with the
    /// process noise rate scaled by `q_scale` (as the truth's).
    pub fn config(self, filter: Filter, q_scale: f64) -> TrackerConfig {
        let mut config = crate::paper_config(filter.kind);
        config.filter.adaptation.adapt_r |= filter.adapt_r;
        config.filter.process_noise = config.filter.process_noise.map(|q| q * q_scale);
        if self == Tuning::SensorR {
            let std = ChannelStd::default();
            config.filter.measurement_noise = [std.yaw_rate, std.ay, std.speed].map(|s| s * s);
        }
        config
    }
}

/// The scales of the process noise, of the truth and the filters alike:
/// 1 is the filters' own Q (SPEC §3.5, sized for a real car's model error);
/// 0.01 a quieter truth, in which an outlier stands out of the prior as it
/// does for a model with little process noise, like the paper's.
pub const Q_SCALES: [f64; 2] = [1.0, 0.01];

/// One filter of the experiment: a kind with its defaults, or with R
/// adaptation switched on (SPEC §4.4; off by default, so that `aickf` with
/// its defaults is the CKF).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Filter {
    /// The filter kind.
    pub kind: FilterKind,
    /// R adaptation on whatever the default.
    pub adapt_r: bool,
}

impl Filter {
    /// Every kind with its defaults, then `aickf` and `imcc-aickf` adapting R.
    pub fn all() -> Vec<Filter> {
        let defaults = FilterKind::ALL.map(|kind| Filter { kind, adapt_r: false });
        let adapting = [FilterKind::Aickf, FilterKind::ImccAickf].map(|kind| Filter { kind, adapt_r: true });
        defaults.into_iter().chain(adapting).collect()
    }

    /// The kind's name, with ` + adapt R` when R adaptation is forced on.
    pub fn name(self) -> String {
        if self.adapt_r {
            format!("{} + adapt R", self.kind)
        } else {
            self.kind.name().to_string()
        }
    }

    const CKF: Filter = Filter {
        kind: FilterKind::Ckf,
        adapt_r: false,
    };
}

/// One (Q scale, manoeuvre, noise, tuning, filter) row over all seeds.
#[derive(Clone, Debug)]
pub struct Row {
    /// The scale of the process noise (one of [`Q_SCALES`]).
    pub q_scale: f64,
    /// The manoeuvre whose inputs drive the truth.
    pub track: Track,
    /// The noise model's name.
    pub noise: &'static str,
    /// The filter's R.
    pub tuning: Tuning,
    /// The filter.
    pub filter: Filter,
    /// RMSE of the yaw rate, rad/s.
    pub yaw_rate: Stat,
    /// RMSE of β, rad.
    pub beta: Stat,
    /// RMSE of the speed, m/s.
    pub speed: Stat,
    /// The filter's own predicted β error, `√(mean P_ββ)` over the run after
    /// its initialisation, rad: what the β RMSE is for a consistent filter.
    pub predicted_beta: Stat,
    /// This row's mean β RMSE over the CKF's of the same manoeuvre, noise and
    /// tuning (the paper's ratio).
    pub ratio: f64,
    /// Standard deviation over the seeds of the per-seed ratio.
    pub ratio_std: f64,
}

/// The tracker's model: the estimator's `SingleTrack` with `config`'s
/// vehicle and discretisation (SPEC §1.3).
fn own_model(config: &TrackerConfig) -> SingleTrack {
    SingleTrack::new(config.vehicle).with_discretisation(
        config.max_substep,
        config.min_speed,
        config.integrator,
    )
}

/// The road-wheel inputs the tracker derives from a clean sample (SPEC §3.1).
fn controls(sample: &TruthSample, config: &TrackerConfig) -> Controls {
    Controls {
        steer: sample.hand_wheel_angle / config.vehicle.steering_ratio,
        ax: sample.ax,
    }
}

/// Seed `seed`'s own-model truth for the inputs of `sim`: `x_k = F(x_{k−1},
/// w_{k−1}, dt) + q_k` with `q_k ~ N(0, Q_rate·dt)` (the filter's own
/// prediction, SPEC §1.3, §3.5) from the simulator's initial state, and the
/// clean a_y reading `h(x_k, w_k)` (SPEC §2.1). The samples keep the
/// simulator's times and inputs; there is no tyre or path behind the own
/// model, so its slip, force and deviation fields are zero.
pub fn own_truth(sim: &Truth, config: &TrackerConfig, seed: u64) -> Result<Truth, String> {
    let model = own_model(config);
    let process_std = config.filter.process_noise.map(f64::sqrt);
    let mut rng = Rng::seed_from_u64(derive_seed(vehicle_seed(BASE_SEED, seed), PROCESS_NOISE_STREAM));
    let first = sim.samples.first().ok_or("the simulator's truth run is empty")?;
    let mut state = Vector3::new(first.state.yaw_rate, first.sideslip, first.state.speed);
    let mut previous: Option<&TruthSample> = None;
    let mut samples = Vec::with_capacity(sim.samples.len());
    for clean in &sim.samples {
        if let Some(last) = previous {
            let dt = (clean.t_us - last.t_us) as f64 * 1e-6;
            state = model.transition(&state, &controls(last, config), dt);
            for (value, std) in state.iter_mut().zip(process_std) {
                *value += std * dt.sqrt() * rng.normal();
            }
        }
        if !state.iter().all(|v| v.is_finite()) {
            return Err(format!("the own-model truth diverged at t = {} µs", clean.t_us));
        }
        let (yaw_rate, beta, speed) = (state[YAW_RATE], state[SIDESLIP], state[SPEED]);
        let ay = model.measure(&state, &controls(clean, config))[LATERAL_ACCELERATION];
        samples.push(TruthSample {
            state: VehicleState {
                speed,
                lateral_speed: speed * beta.tan(),
                yaw_rate,
                ..VehicleState::default()
            },
            sideslip: beta,
            ay,
            measured_ay: ay,
            front_slip: 0.0,
            rear_slip: 0.0,
            front_lateral_force: 0.0,
            rear_lateral_force: 0.0,
            lateral_deviation: 0.0,
            ..*clean
        });
        previous = Some(clean);
    }
    Ok(Truth {
        scenario: sim.scenario.clone(),
        samples,
    })
}

/// The sensors of the experiment: `noise` on the measurements at the
/// nominal σ of SPEC §5.5, exact inputs, no a_y bias.
pub fn own_sensors(noise: &str) -> Result<SensorConfig, String> {
    let model: NoiseModel = noise.parse().map_err(|e| format!("{e}"))?;
    Ok(SensorConfig {
        std: ChannelStd {
            steer: 0.0,
            ax: 0.0,
            ..ChannelStd::default()
        },
        ay_bias: AccelBias::none(),
        ..SensorConfig::new(model)
    })
}

/// Seed `seed`'s sensor run of `truth` under `noise`: the simulator's noise
/// generator with the other tables' seeds (vehicle prefix `own`).
pub fn own_run(truth: &Truth, noise: &str, seed: u64) -> Result<Run, String> {
    fleet_vehicle(truth, &own_sensors(noise)?, "own", BASE_SEED, seed).map_err(|e| e.to_string())
}

/// RMSE of (r, β, u) of `config`'s tracker over `run` (SPEC §6.1), and its
/// predicted β error `√(mean P_ββ)` over the estimates that are not an
/// initialisation (whose P₀ says nothing about the filter's error).
pub fn score(config: TrackerConfig, run: &Run) -> Result<[f64; 4], String> {
    let mut tracker = Tracker::new(config).map_err(|e| e.to_string())?;
    let estimates: Vec<Result<Estimate, SampleError>> = run
        .samples
        .iter()
        .map(|s| tracker.step(&sample_from_sim(s)))
        .collect();
    let mut rmse = [Rmse::default(); 3];
    let (mut variance, mut count) = (0.0, 0.0);
    for (estimate, truth) in estimates.iter().zip(&run.samples) {
        if let Ok(e) = estimate {
            rmse[0].add(e.yaw_rate, truth.true_yaw_rate);
            rmse[1].add(e.beta, truth.true_beta);
            rmse[2].add(e.speed, truth.true_speed);
            if e.flags & flags::INITIALISED == 0 {
                variance += e.covariance_matrix()[(SIDESLIP, SIDESLIP)];
                count += 1.0;
            }
        }
    }
    let [r, beta, u] = rmse.map(|r| r.value().unwrap_or(f64::NAN));
    Ok([r, beta, u, (variance / count).sqrt()])
}

/// What one row is, before the manoeuvre: (Q scale, noise, tuning, filter).
type Key = (f64, &'static str, Tuning, Filter);

/// The scores of every [`Key`] of one manoeuvre and seed, in the order of
/// [`keys`].
fn one_seed(sim: &Truth, noises: &[&'static str], seed: u64) -> Result<Vec<[f64; 4]>, String> {
    let mut scores = Vec::new();
    for q_scale in Q_SCALES {
        let mut truth_config = crate::paper_config(sideslip_estimator::FilterKind::default());
        truth_config.filter.process_noise = truth_config.filter.process_noise.map(|q| q * q_scale);
        let truth = own_truth(sim, &truth_config, seed)?;
        for &noise in noises {
            let run = own_run(&truth, noise, seed)?;
            for tuning in Tuning::ALL {
                for filter in Filter::all() {
                    scores.push(score(tuning.config(filter, q_scale), &run)?);
                }
            }
        }
    }
    Ok(scores)
}

/// Every [`Key`] of one manoeuvre, in [`one_seed`]'s order.
fn keys(noises: &[&'static str]) -> Vec<Key> {
    let mut keys = Vec::new();
    for q_scale in Q_SCALES {
        for &noise in noises {
            for tuning in Tuning::ALL {
                for filter in Filter::all() {
                    keys.push((q_scale, noise, tuning, filter));
                }
            }
        }
    }
    keys
}

/// Runs the experiment: every filter of [`Filter::all`] under both tunings,
/// on the own model driven by each of `tracks`' inputs (dry road), at every
/// scale of [`Q_SCALES`], for `noises`, `seeds` seeds each.
pub fn run(tracks: &[Track], noises: &[&'static str], seeds: u64) -> Result<Vec<Row>, String> {
    let cases: Vec<Case> = tracks
        .iter()
        .map(|&t| {
            Case::new(
                t,
                Road::Dry,
                "gaussian",
                crate::paper_config(sideslip_estimator::FilterKind::default()),
            )
        })
        .collect();
    let truths = Truths::for_cases(&cases)?;
    let per_seed: Vec<(usize, Vec<[f64; 4]>)> = (0..tracks.len())
        .into_par_iter()
        .flat_map(|t| (0..seeds).into_par_iter().map(move |s| (t, s)))
        .map(|(t, seed)| Ok((t, one_seed(truths.get(tracks[t], Road::Dry), noises, seed)?)))
        .collect::<Result<_, String>>()?;
    let keys = keys(noises);
    let mut rows = Vec::new();
    for (t, &track) in tracks.iter().enumerate() {
        let mine: Vec<&Vec<[f64; 4]>> = per_seed.iter().filter(|p| p.0 == t).map(|p| &p.1).collect();
        let column = |k: usize, i: usize| mine.iter().map(|s| s[k][i]).collect::<Vec<f64>>();
        for (k, &(q_scale, noise, tuning, filter)) in keys.iter().enumerate() {
            let ckf = keys
                .iter()
                .position(|&key| key == (q_scale, noise, tuning, Filter::CKF))
                .ok_or("no CKF row")?;
            let (beta, ckf_beta) = (column(k, 1), column(ckf, 1));
            let per_seed_ratio: Vec<f64> = beta.iter().zip(&ckf_beta).map(|(f, c)| f / c).collect();
            let beta = Stat::of(&beta);
            rows.push(Row {
                q_scale,
                track,
                noise,
                tuning,
                filter,
                yaw_rate: Stat::of(&column(k, 0)),
                speed: Stat::of(&column(k, 2)),
                predicted_beta: Stat::of(&column(k, 3)),
                ratio: beta.mean / Stat::of(&ckf_beta).mean,
                ratio_std: Stat::of(&per_seed_ratio).std,
                beta,
            });
        }
    }
    Ok(rows)
}

/// The robust filters, whose ratio to the CKF the summary shows: all but
/// the CKF, the SRCKF, the EKF and the UKF.
fn summary_filters() -> Vec<Filter> {
    let baselines = [
        FilterKind::Ckf,
        FilterKind::Srckf,
        FilterKind::Ekf,
        FilterKind::Ukf,
    ];
    Filter::all()
        .into_iter()
        .filter(|f| !baselines.contains(&f.kind))
        .collect()
}

/// `own_model.md`: the ratios to the CKF by Q scale × tuning × manoeuvre ×
/// noise, then every row.
pub fn table(rows: &[Row], seeds: u64) -> String {
    let stat = super::tables::stat;
    let defaults = TrackerConfig::default().filter;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# The filter's own model as truth\n\n\
         Truth: the estimator's single track (default `VehicleParams`, linear tyres, no roll, Euler sub-steps \
         ≤ 0.02 s) driven open loop by the inputs (δ, a_x) of the simulator's dry-road run of each manoeuvre, \
         with Gaussian process noise Q_k = Q_rate·dt, Q_rate = `Q scale` × the filters' own diag({q:?}), the \
         filters given the same scaled Q; measurements h(x) = (r, a_y, u) plus each noise model of `sim` at the \
         nominal σ (0.005 rad/s, 0.05 m/s², 0.05 m/s), exact inputs, no a_y bias. No model error: only the \
         measurement noise separates the filters. {seeds} seeds, common random numbers (one truth per Q scale, \
         manoeuvre and seed, one noise draw per noise model and seed, seen by every filter). RMSE mean ± std over \
         the seeds. Tunings: `R = sensor σ²` gives every filter the sensors' nominal R (the CKF then knows f, h, \
         Q and, with Gaussian noise, R exactly); `defaults` is `TrackerConfig::with_kind` as shipped, whose R is \
         diag({r:?}). Filters `… + adapt R` are the kind with R adaptation on (off by default, so `aickf` is \
         the CKF and `imcc-aickf` the `imcc-ckf` with their defaults). Paper: IMCC-AICKF / CKF = 0.44 (its \
         Table 1, contaminated noise). Made by `cargo run --release -p sideslip -- experiments --only own-model \
         --seeds {seeds} --out results` (all noise models; `--quick`: 5 seeds, Gaussian and contaminated).\n",
        q = defaults.process_noise,
        r = defaults.measurement_noise,
    );
    let summary = summary_filters();
    let _ = writeln!(md, "## β RMSE ratio to the CKF\n");
    let _ = write!(
        md,
        "| Q scale | tuning | manoeuvre | noise | CKF β | CKF predicted β |"
    );
    for filter in &summary {
        let _ = write!(md, " {} |", filter.name());
    }
    let _ = writeln!(md, "\n|---|---|---|---|---|---|{}", "---|".repeat(summary.len()));
    for ckf in rows.iter().filter(|r| r.filter == Filter::CKF) {
        let _ = write!(
            md,
            "{} {} | {} |",
            case_cells(ckf),
            stat(&ckf.beta, 5),
            stat(&ckf.predicted_beta, 5)
        );
        for &filter in &summary {
            let same = |r: &&Row| {
                r.q_scale == ckf.q_scale
                    && r.track == ckf.track
                    && r.noise == ckf.noise
                    && r.tuning == ckf.tuning
                    && r.filter == filter
            };
            match rows.iter().find(same) {
                Some(r) => {
                    let _ = write!(md, " {:.2} ± {:.2} |", r.ratio, r.ratio_std);
                }
                None => md.push_str(" – |"),
            }
        }
        md.push('\n');
    }
    let _ = writeln!(
        md,
        "\nRatio: mean β RMSE over the CKF's mean β RMSE; ± the std of the per-seed ratio. `predicted β`: \
         the filter's own √(mean P_ββ) after initialisation, which a consistent filter's β RMSE matches.\n\n\
         ## Every filter\n"
    );
    let _ = writeln!(
        md,
        "| Q scale | tuning | manoeuvre | noise | filter | r (rad/s) | β (rad) | u (m/s) | predicted β | β / CKF |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let _ = writeln!(
            md,
            "{} {} | {} | {} | {} | {} | {:.2} |",
            case_cells(r),
            r.filter.name(),
            stat(&r.yaw_rate, 4),
            stat(&r.beta, 5),
            stat(&r.speed, 4),
            stat(&r.predicted_beta, 5),
            r.ratio
        );
    }
    md
}

/// The first cells of a table row: Q scale, tuning, manoeuvre and noise.
fn case_cells(r: &Row) -> String {
    format!(
        "| {} | {} | {} | {} |",
        r.q_scale,
        r.tuning.name(),
        r.track.name(),
        r.noise
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_sim::{simulate_truth, Scenario};

    fn dlc_truth() -> Truth {
        simulate_truth(&Scenario::new(Track::DoubleLaneChange.manoeuvre(), Road::Dry)).unwrap()
    }

    #[test]
    fn the_truth_is_the_filters_prediction_plus_its_process_noise() {
        let sim = dlc_truth();
        let config = crate::paper_config(sideslip_estimator::FilterKind::default());
        let model = own_model(&config);
        let truth = own_truth(&sim, &config, 3).unwrap();
        let state = |s: &TruthSample| Vector3::new(s.state.yaw_rate, s.sideslip, s.state.speed);
        let mut squares = [0.0; 3];
        for pair in truth.samples.windows(2) {
            let dt = (pair[1].t_us - pair[0].t_us) as f64 * 1e-6;
            let predicted = model.transition(&state(&pair[0]), &controls(&pair[0], &config), dt);
            let step = state(&pair[1]) - predicted;
            for i in 0..3 {
                squares[i] += step[i] * step[i] / (config.filter.process_noise[i] * dt);
            }
        }
        // 1999 steps: each normalised variance within ±10 % of 1.
        for (i, square) in squares.iter().enumerate() {
            let variance = square / (truth.samples.len() - 1) as f64;
            assert!((variance - 1.0).abs() < 0.1, "state {i}: {variance}");
        }
        // The clean a_y is the model's h, and the noise-free inputs reach the
        // tracker exactly.
        let run = own_run(&truth, "gaussian", 3).unwrap();
        for (clean, sample) in truth.samples.iter().zip(&run.samples).step_by(97) {
            let ay = model.measure(&state(clean), &controls(clean, &config))[LATERAL_ACCELERATION];
            assert_eq!(clean.measured_ay, ay);
            assert_eq!(sample.steer, clean.hand_wheel_angle);
            assert_eq!(sample.ax, clean.ax);
            assert_eq!(sample.true_beta, clean.sideslip);
        }
    }

    #[test]
    fn the_ckf_is_consistent_on_its_own_model() {
        // With f, h, Q and R all the truth's, the CKF's β RMSE is what its
        // covariance predicts; on the simulator's car (model error) it is not.
        let sim = dlc_truth();
        let config = Tuning::SensorR.config(Filter::CKF, 1.0);
        let (mut actual, mut predicted) = (Vec::new(), Vec::new());
        for seed in 0..4 {
            let truth = own_truth(
                &sim,
                &crate::paper_config(sideslip_estimator::FilterKind::default()),
                seed,
            )
            .unwrap();
            let [_, beta, _, sigma] = score(config, &own_run(&truth, "gaussian", seed).unwrap()).unwrap();
            actual.push(beta);
            predicted.push(sigma);
        }
        let ratio = Stat::of(&actual).mean / Stat::of(&predicted).mean;
        assert!((ratio - 1.0).abs() < 0.1, "β RMSE / predicted = {ratio}");
        let sensors = own_sensors("gaussian").unwrap();
        let car = fleet_vehicle(&sim, &sensors, "own", BASE_SEED, 0).unwrap();
        let [_, beta, _, sigma] = score(config, &car).unwrap();
        assert!(beta > 3.0 * sigma, "model error: {beta} vs {sigma}");
    }

    #[test]
    fn seeds_are_reproducible_and_the_truth_is_shared() {
        let sim = dlc_truth();
        let config = crate::paper_config(sideslip_estimator::FilterKind::default());
        let first = own_truth(&sim, &config, 7).unwrap();
        assert_eq!(first, own_truth(&sim, &config, 7).unwrap());
        let other = own_truth(&sim, &config, 8).unwrap();
        assert_ne!(first.samples[500].sideslip, other.samples[500].sideslip);
        let imcc = Filter {
            kind: FilterKind::ImccAickf,
            adapt_r: true,
        };
        let kind = Tuning::Defaults.config(imcc, 1.0);
        let scores = |seed| score(kind, &own_run(&first, "contaminated", seed).unwrap()).unwrap();
        assert_eq!(scores(7).map(f64::to_bits), scores(7).map(f64::to_bits));
        assert_ne!(scores(7), scores(8));
        // The same measurement-noise draws as the simulator's tables: the
        // yaw-rate noise of seed 7 is the `mc` fleet's.
        let sensors = SensorConfig::new(NoiseModel::contaminated());
        let mc = fleet_vehicle(&sim, &sensors, "mc", BASE_SEED, 7).unwrap();
        let own = own_run(&first, "contaminated", 7).unwrap();
        for (a, b) in mc.samples.iter().zip(&own.samples).take(50) {
            let (noise_mc, noise_own) = (a.yaw_rate - a.true_yaw_rate, b.yaw_rate - b.true_yaw_rate);
            assert!((noise_mc - noise_own).abs() < 1e-12, "{noise_mc} vs {noise_own}");
        }
    }
}
