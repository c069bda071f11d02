//! `sideslip compare`: every filter of the family on one simulated
//! manoeuvre over several noise seeds, with RMSE against the truth (SPEC §6)
//! and the time per step.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args as ClapArgs;
use sideslip_estimator::{
    Augmentation, FilterKind, KernelShape, KernelWidth, Rmse, Tracker, TrackerConfig, TyreModel,
};
use sideslip_sim::{fleet_vehicle, simulate_truth};

use super::ScenarioArgs;
use sideslip_convert::config_file as vehicle_config;
use sideslip_convert::sample_from_sim;
use sideslip_experiments::{tables, Stat};

/// Options of `sideslip compare`.
#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Monte Carlo noise seeds per filter.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Filters to run, comma separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub filters: Vec<String>,
    /// A fixed correntropy kernel width σ instead of the default.
    #[arg(long)]
    pub sigma: Option<f64>,
    /// Use the per-channel kernel instead of the paper's joint kernel.
    #[arg(long)]
    pub per_channel: bool,
    /// Use the adaptive kernel width with this scale c (σ_min = 1).
    #[arg(long)]
    pub adaptive_sigma: Option<f64>,
    /// The filters' vehicle and filter config (TOML or JSON VehicleConfig,
    /// as `sideslip batch --config`); each row replaces its kind.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The filters' tyre law: linear or fiala (SPEC §1.4; default: the
    /// config's).
    #[arg(long)]
    pub tyre: Option<String>,
    /// The road friction μ the filters' Fiala tyre assumes (default: the
    /// config's, not the simulated road's).
    #[arg(long)]
    pub friction: Option<f64>,
    /// The filters' roll gradient k_φ, rad per m/s² (SPEC §1.5).
    #[arg(long)]
    pub roll_gradient: Option<f64>,
    /// The state the filters' model adds: none, stiffness-scale (SPEC
    /// §1.6) or ay-bias (an a_y offset, SPEC §1.7); default: the config's.
    #[arg(long)]
    pub augment: Option<String>,
}

impl Args {
    /// The filters' configuration before the kind: `--config` (or the
    /// defaults) with the vehicle-model options applied.
    fn base_config(&self) -> Result<TrackerConfig, String> {
        let mut config = match &self.config {
            Some(path) => vehicle_config::load(path)?,
            None => TrackerConfig::default(),
        };
        let vehicle = &mut config.vehicle;
        if let Some(tyre) = &self.tyre {
            vehicle.tyre = tyre
                .parse::<TyreModel>()
                .map_err(|e| format!("--tyre: {}", e.message))?;
        }
        if let Some(friction) = self.friction {
            vehicle.friction = friction;
        }
        if let Some(roll_gradient) = self.roll_gradient {
            vehicle.roll_gradient = roll_gradient;
        }
        if let Some(augment) = &self.augment {
            vehicle.augment = augment
                .parse::<Augmentation>()
                .map_err(|e| format!("--augment: {}", e.message))?;
        }
        config.validate().map_err(|e| e.to_string())?;
        Ok(config)
    }

    /// The tracker configuration for `kind` with the kernel options applied.
    fn config(&self, base: &TrackerConfig, kind: FilterKind) -> TrackerConfig {
        let mut config = *base;
        config.filter.kind = kind;
        let correntropy = &mut config.filter.correntropy;
        if let Some(sigma) = self.sigma {
            correntropy.kernel_width = KernelWidth::Fixed { sigma };
        }
        if let Some(scale) = self.adaptive_sigma {
            correntropy.kernel_width = KernelWidth::Adaptive {
                scale,
                min_sigma: 1.0,
            };
        }
        if self.per_channel {
            correntropy.kernel = KernelShape::PerChannel;
        }
        config
    }
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    if args.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    let kinds: Vec<FilterKind> = if args.filters.is_empty() {
        FilterKind::ALL.to_vec()
    } else {
        args.filters
            .iter()
            .map(|f| f.parse().map_err(|e| format!("--filters: {e}")))
            .collect::<Result<_, String>>()?
    };
    let base = args.base_config()?;
    let (scenario, sensors) = args.scenario.build()?;
    let truth = simulate_truth(&scenario).map_err(|e| e.to_string())?;
    let runs = (0..args.seeds)
        .map(|k| fleet_vehicle(&truth, &sensors, "compare", args.scenario.seed, k))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    println!(
        "{} at {:.0} km/h, μ = {}, {} noise, {} seeds × {} samples",
        scenario.manoeuvre.name(),
        scenario.manoeuvre.entry_speed() * 3.6,
        scenario.friction,
        sensors.model,
        args.seeds,
        runs[0].samples.len()
    );
    let v = &base.vehicle;
    println!(
        "filters: {} tyre{}, roll gradient {}, augment {}",
        v.tyre,
        if v.tyre == TyreModel::Fiala {
            format!(" (μ = {})", v.friction)
        } else {
            String::new()
        },
        v.roll_gradient,
        v.augment
    );
    println!("RMSE mean ± std over the seeds; time per tracker step on this machine\n");
    println!("| filter | r (rad/s) | β (rad) | u (m/s) | ns/step |\n|---|---|---|---|---|");
    for kind in kinds {
        let (mut yaw, mut beta, mut speed) = (Vec::new(), Vec::new(), Vec::new());
        let mut steps = 0u64;
        let mut elapsed = 0.0;
        for run in &runs {
            let mut tracker = Tracker::new(args.config(&base, kind)).map_err(|e| e.to_string())?;
            let samples: Vec<_> = run.samples.iter().map(sample_from_sim).collect();
            let start = Instant::now();
            let estimates: Vec<_> = samples.iter().map(|s| tracker.step(s)).collect();
            elapsed += start.elapsed().as_secs_f64();
            steps += samples.len() as u64;
            let (mut r, mut b, mut u) = (Rmse::default(), Rmse::default(), Rmse::default());
            for (estimate, sim) in estimates.iter().zip(&run.samples) {
                let Ok(e) = estimate else { continue };
                r.add(e.yaw_rate, sim.true_yaw_rate);
                b.add(e.beta, sim.true_beta);
                u.add(e.speed, sim.true_speed);
            }
            yaw.push(r.value().unwrap_or(f64::NAN));
            beta.push(b.value().unwrap_or(f64::NAN));
            speed.push(u.value().unwrap_or(f64::NAN));
        }
        let cell = |v: &[f64]| tables::stat(&Stat::of(v), 5);
        println!(
            "| {kind} | {} | {} | {} | {:.0} |",
            cell(&yaw),
            cell(&beta),
            cell(&speed),
            elapsed * 1e9 / steps as f64
        );
    }
    Ok(())
}
