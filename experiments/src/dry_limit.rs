//! The saturating tyre at the dry limit (SPEC §6.2, "Dry limit"; issue 15's
//! simulator target: the Gaussian-noise floor of the CKF with the nominal
//! model drops by at least 30 % with the saturating model).
//!
//! On the dry road with Gaussian sensor noise the CKF's β error is the floor
//! that model error alone sets (Table 1's reference row). This experiment
//! measures that floor near the friction limit with the paper's linear tyre
//! ([`TyreModel::Linear`], three states), with the Fiala tyre of SPEC §1.4
//! (μ 1.5, and the road's own μ 0.9 for reference) and with the default
//! model, the Fiala tyre at μ 1.5 with the online stiffness scale of SPEC
//! §1.6. The truth is the simulator with all of its effects (roll, tyre
//! relaxation, a_y bias, SPEC §5.7–5.9); the seeds are those of the other
//! tables (vehicle prefix `mc`), so the paper's double lane change with the
//! linear model repeats Table 1's Gaussian CKF row. Each filter runs with its
//! default R (SPEC §3.5) and with R = the sensors' nominal variances (the
//! R of the paper's "CKF given the true R").

use std::fmt::Write as _;

use rayon::prelude::*;
use sideslip_estimator::{Augmentation, FilterKind, TrackerConfig, TyreModel, VehicleParams};
use sideslip_sim::{
    fleet_vehicle, simulate_truth, ChannelStd, Manoeuvre, Road, Scenario, SensorConfig, Truth,
};

use super::{run_one, tables, Stat, BASE_SEED, SLALOM_SPEED};

/// A manoeuvre of the experiment at its entry speed (km/h), all on the dry
/// road: the paper's two, and three that take the car closer to μ·g while it
/// still follows the path.
pub const SCENARIOS: [(&str, f64); 5] = [
    ("double-lane-change", 80.0),
    ("double-lane-change", 100.0),
    ("slalom", SLALOM_SPEED * 3.6),
    ("slalom", 45.0),
    ("constant-radius", 65.0),
];

/// The filters' vehicle model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ModelChoice {
    /// The paper's linear tyre on three states (`VehicleParams::linear()`).
    Linear,
    /// The Fiala tyre at this μ on three states.
    Fiala(f64),
    /// The default model: the Fiala tyre at μ 1.5 with the stiffness scale
    /// (`VehicleParams::default()`).
    Default,
}

impl ModelChoice {
    /// The models compared, the paper's first.
    pub const ALL: [ModelChoice; 4] = [
        ModelChoice::Linear,
        ModelChoice::Fiala(1.5),
        ModelChoice::Default,
        ModelChoice::Fiala(0.9),
    ];

    /// Short name for tables.
    pub fn name(self) -> String {
        match self {
            ModelChoice::Linear => "linear (paper)".into(),
            ModelChoice::Fiala(mu) => format!("Fiala μ {mu}"),
            ModelChoice::Default => "Fiala μ 1.5 + scale (default)".into(),
        }
    }

    /// The vehicle parameters of this model.
    pub fn vehicle(self) -> VehicleParams {
        match self {
            ModelChoice::Linear => VehicleParams::linear(),
            ModelChoice::Fiala(friction) => VehicleParams {
                tyre: TyreModel::Fiala,
                friction,
                augment: Augmentation::None,
                ..VehicleParams::default()
            },
            ModelChoice::Default => VehicleParams::default(),
        }
    }
}

/// The filters' measurement noise R.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseR {
    /// The default R of SPEC §3.5 (a_y σ 1 m/s², sized for a real car's
    /// model error).
    Default,
    /// The sensors' nominal variances of SPEC §5.5 (a_y σ 0.05 m/s²).
    Sensor,
}

impl NoiseR {
    /// Both choices.
    pub const ALL: [NoiseR; 2] = [NoiseR::Default, NoiseR::Sensor];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            NoiseR::Default => "default R",
            NoiseR::Sensor => "R = sensor σ²",
        }
    }
}

/// The filters compared: the CKF (the target's) and the default IMCC-AICKF.
pub const KINDS: [FilterKind; 2] = [FilterKind::Ckf, FilterKind::ImccAickf];

/// The tracker configuration of `kind` on `model` with `noise_r`.
pub fn config(kind: FilterKind, model: ModelChoice, noise_r: NoiseR) -> TrackerConfig {
    let mut config = crate::paper_config(kind);
    config.vehicle = model.vehicle();
    if noise_r == NoiseR::Sensor {
        let std = ChannelStd::default();
        config.filter.measurement_noise = [std.yaw_rate, std.ay, std.speed].map(|s| s * s);
    }
    config
}

/// A simulated scenario with the measures of how near the limit it runs.
pub struct Limit {
    /// Manoeuvre name.
    pub manoeuvre: &'static str,
    /// Entry speed, km/h.
    pub speed_kmh: f64,
    /// The clean truth run.
    pub truth: Truth,
}

impl Limit {
    /// Largest |a_y| of the run over μ·g of the road.
    pub fn grip_used(&self) -> f64 {
        self.truth.max_abs_ay() / (self.truth.scenario.friction * 9.81)
    }
}

/// One (scenario, R, filter, model) over all seeds.
#[derive(Clone, Debug)]
pub struct Row {
    /// Index into [`SCENARIOS`].
    pub scenario: usize,
    /// The filters' R.
    pub noise_r: NoiseR,
    /// The filter kind.
    pub kind: FilterKind,
    /// The filters' model.
    pub model: ModelChoice,
    /// RMSE of r, rad/s.
    pub yaw_rate: Stat,
    /// RMSE of β, rad.
    pub beta: Stat,
    /// RMSE of u, m/s.
    pub speed: Stat,
    /// β RMSE per seed (for the paired change against the linear model).
    pub beta_per_seed: Vec<f64>,
}

/// Every (R, filter, model) of one scenario, in table order.
fn keys() -> Vec<(NoiseR, FilterKind, ModelChoice)> {
    let mut keys = Vec::new();
    for noise_r in NoiseR::ALL {
        for kind in KINDS {
            for model in ModelChoice::ALL {
                keys.push((noise_r, kind, model));
            }
        }
    }
    keys
}

/// Simulates every scenario of [`SCENARIOS`] on the dry road.
pub fn scenarios() -> Result<Vec<Limit>, String> {
    SCENARIOS
        .par_iter()
        .map(|&(manoeuvre, speed_kmh)| {
            let m: Manoeuvre = manoeuvre.parse().map_err(|e| format!("{manoeuvre}: {e}"))?;
            let scenario = Scenario::new(m.with_entry_speed(speed_kmh / 3.6), Road::Dry);
            let truth = simulate_truth(&scenario).map_err(|e| format!("{manoeuvre}: {e}"))?;
            Ok(Limit {
                manoeuvre,
                speed_kmh,
                truth,
            })
        })
        .collect()
}

/// Runs the experiment over `seeds` seeds of Gaussian noise.
pub fn run(limits: &[Limit], seeds: u64) -> Result<Vec<Row>, String> {
    let sensors = SensorConfig::new("gaussian".parse().map_err(|e| format!("{e}"))?);
    let keys = keys();
    let per_seed: Vec<(usize, u64, Vec<[f64; 3]>)> = (0..limits.len())
        .into_par_iter()
        .flat_map(|s| (0..seeds).into_par_iter().map(move |seed| (s, seed)))
        .map(|(s, seed)| {
            let run = fleet_vehicle(&limits[s].truth, &sensors, "mc", BASE_SEED, seed)
                .map_err(|e| e.to_string())?;
            let scores = keys
                .iter()
                .map(|&(noise_r, kind, model)| Ok(run_one(config(kind, model, noise_r), None, &run)?.0))
                .collect::<Result<Vec<_>, String>>()?;
            Ok((s, seed, scores))
        })
        .collect::<Result<_, String>>()?;
    let mut rows = Vec::new();
    for s in 0..limits.len() {
        let mut mine: Vec<&(usize, u64, Vec<[f64; 3]>)> = per_seed.iter().filter(|p| p.0 == s).collect();
        mine.sort_by_key(|p| p.1);
        for (k, &(noise_r, kind, model)) in keys.iter().enumerate() {
            let column = |i: usize| mine.iter().map(|p| p.2[k][i]).collect::<Vec<_>>();
            rows.push(Row {
                scenario: s,
                noise_r,
                kind,
                model,
                yaw_rate: Stat::of(&column(0)),
                beta: Stat::of(&column(1)),
                speed: Stat::of(&column(2)),
                beta_per_seed: column(1),
            });
        }
    }
    Ok(rows)
}

/// The change of `row`'s β RMSE against `linear`'s, mean and std over the
/// seeds of the per-seed ratio − 1 (common random numbers: seed by seed).
fn change(row: &Row, linear: &Row) -> Stat {
    let ratios: Vec<f64> = row
        .beta_per_seed
        .iter()
        .zip(&linear.beta_per_seed)
        .map(|(b, l)| b / l - 1.0)
        .collect();
    Stat::of(&ratios)
}

/// The report: the scenarios, β and r RMSE of every row, and the target.
pub fn table(limits: &[Limit], rows: &[Row], seeds: u64) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# The saturating tyre at the dry limit\n\n\
         Issue 15's simulator target: the Gaussian-noise floor (the CKF's β RMSE with the nominal model) drops by \
         at least 30 % at the dry limit with the saturating model. Truth: the simulator of SPEC §5 with roll, \
         tyre relaxation and the a_y bias (§5.7–5.9), Pacejka tyres on the dry road (μ = 0.9); Gaussian sensor \
         noise at the nominal σ; {seeds} seeds of 20 s at 100 Hz (the other tables' seeds, vehicle prefix `mc`: \
         the double lane change at 80 km/h with the linear model is Table 1's Gaussian CKF row). The filters' \
         models: the paper's linear tyre on three states (`VehicleParams::linear()`), the Fiala tyre of SPEC \
         §1.4 at μ 1.5 and at the road's μ 0.9 (three states), and the default model, Fiala μ 1.5 with the \
         online stiffness scale of §1.6 (four states). R: the default of SPEC §3.5 (a_y σ 1 m/s²) or the \
         sensors' nominal variances (a_y σ 0.05 m/s²). Everything else is the filter kind's default.\n"
    );
    let _ = writeln!(md, "## Scenarios\n");
    let _ = writeln!(
        md,
        "| manoeuvre | entry speed (km/h) | peak \\|a_y\\| (m/s²) | peak \\|a_y\\| / μg | peak \\|β\\| (rad) | max path deviation (m) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for limit in limits {
        let _ = writeln!(
            md,
            "| {} | {:.0} | {:.2} | {:.2} | {:.3} | {:.2} |",
            limit.manoeuvre,
            limit.speed_kmh,
            limit.truth.max_abs_ay(),
            limit.grip_used(),
            limit.truth.max_abs_sideslip(),
            limit.truth.max_abs_lateral_deviation()
        );
    }
    let linear_of = |row: &Row| {
        rows.iter().find(|l| {
            l.scenario == row.scenario
                && l.noise_r == row.noise_r
                && l.kind == row.kind
                && l.model == ModelChoice::Linear
        })
    };
    let _ = writeln!(
        md,
        "\n## β RMSE (rad)\n\nMean ± std over the seeds; in brackets the change against the linear model of the same \
         filter and R, the mean ± std of the per-seed ratio − 1.\n"
    );
    let header: Vec<String> = ModelChoice::ALL.iter().map(|m| m.name()).collect();
    let _ = writeln!(md, "| manoeuvre | R | filter | {} |", header.join(" | "));
    let _ = writeln!(md, "|---|---|---|{}", "---|".repeat(header.len()));
    for group in rows.chunks(ModelChoice::ALL.len()) {
        let first = &group[0];
        let limit = &limits[first.scenario];
        let mut line = format!(
            "| {} {:.0} km/h | {} | {} |",
            limit.manoeuvre,
            limit.speed_kmh,
            first.noise_r.name(),
            first.kind
        );
        for row in group {
            let cell = match linear_of(row) {
                Some(linear) if row.model != ModelChoice::Linear => {
                    let c = change(row, linear);
                    format!(
                        " {} ({:+.0} ± {:.0} %) |",
                        tables::stat(&row.beta, 5),
                        c.mean * 100.0,
                        c.std * 100.0
                    )
                }
                _ => format!(" {} |", tables::stat(&row.beta, 5)),
            };
            line.push_str(&cell);
        }
        let _ = writeln!(md, "{line}");
    }
    let _ = writeln!(md, "\n## Yaw-rate RMSE (rad/s)\n");
    let _ = writeln!(md, "| manoeuvre | R | filter | {} |", header.join(" | "));
    let _ = writeln!(md, "|---|---|---|{}", "---|".repeat(header.len()));
    for group in rows.chunks(ModelChoice::ALL.len()) {
        let first = &group[0];
        let limit = &limits[first.scenario];
        let cells: Vec<String> = group.iter().map(|r| tables::stat(&r.yaw_rate, 5)).collect();
        let _ = writeln!(
            md,
            "| {} {:.0} km/h | {} | {} | {} |",
            limit.manoeuvre,
            limit.speed_kmh,
            first.noise_r.name(),
            first.kind,
            cells.join(" | ")
        );
    }
    let _ = writeln!(
        md,
        "\n## The target\n\nCKF with the default R, β RMSE of the saturating model over the linear model's \
         (ratio of the means; the target is a drop of at least 30 %, a ratio ≤ 0.70):\n"
    );
    let _ = writeln!(
        md,
        "| manoeuvre | peak \\|a_y\\| / μg | Fiala μ 1.5 / linear | change | Fiala μ 1.5 + scale (default) / linear | change |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    let ckf = |s: usize, model: ModelChoice| {
        rows.iter().find(|r| {
            r.scenario == s && r.noise_r == NoiseR::Default && r.kind == FilterKind::Ckf && r.model == model
        })
    };
    for (s, limit) in limits.iter().enumerate() {
        let (Some(linear), Some(fiala), Some(default)) = (
            ckf(s, ModelChoice::Linear),
            ckf(s, ModelChoice::Fiala(1.5)),
            ckf(s, ModelChoice::Default),
        ) else {
            continue;
        };
        let ratio = |r: &Row| r.beta.mean / linear.beta.mean;
        let verdict = |q: f64| if q <= 0.7 { "met" } else { "not met" };
        let _ = writeln!(
            md,
            "| {} {:.0} km/h | {:.2} | {:.2} | {:+.0} % ({}) | {:.2} | {:+.0} % ({}) |",
            limit.manoeuvre,
            limit.speed_kmh,
            limit.grip_used(),
            ratio(fiala),
            (ratio(fiala) - 1.0) * 100.0,
            verdict(ratio(fiala)),
            ratio(default),
            (ratio(default) - 1.0) * 100.0,
            verdict(ratio(default))
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_models_are_the_ones_named() {
        let linear = config(FilterKind::Ckf, ModelChoice::Linear, NoiseR::Default);
        assert_eq!(linear.vehicle, VehicleParams::linear());
        let fiala = config(FilterKind::Ckf, ModelChoice::Fiala(0.9), NoiseR::Default).vehicle;
        assert_eq!(
            (fiala.tyre, fiala.friction, fiala.augment),
            (TyreModel::Fiala, 0.9, Augmentation::None)
        );
        let default = config(FilterKind::ImccAickf, ModelChoice::Default, NoiseR::Sensor);
        assert_eq!(default.vehicle, VehicleParams::default());
        assert_eq!(default.filter.kind, FilterKind::ImccAickf);
        let std = ChannelStd::default();
        assert_eq!(default.filter.measurement_noise[1], std.ay * std.ay);
        assert_eq!(
            linear.filter.measurement_noise,
            crate::paper_config(FilterKind::Ckf).filter.measurement_noise
        );
    }

    #[test]
    fn the_change_is_paired_seed_by_seed() {
        let row = |beta_per_seed: Vec<f64>| Row {
            scenario: 0,
            noise_r: NoiseR::Default,
            kind: FilterKind::Ckf,
            model: ModelChoice::Linear,
            yaw_rate: Stat::of(&[0.0, 0.0]),
            beta: Stat::of(&beta_per_seed),
            speed: Stat::of(&[0.0, 0.0]),
            beta_per_seed,
        };
        let c = change(&row(vec![1.0, 3.0]), &row(vec![2.0, 4.0]));
        assert!((c.mean - (-0.5 - 0.25) / 2.0).abs() < 1e-12, "{c:?}");
    }
}
