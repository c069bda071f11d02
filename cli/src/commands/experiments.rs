//! `sideslip experiments`: the paper's experiments reproduced and extended
//! (SPEC §6), written to `results/`: Table 1 and Table 2 beside the paper's
//! numbers, the extended table and its CSV, Figures 2 and 3, the sweep
//! behind the filter defaults, the re-identification, the filter's own
//! model as truth and the saturating tyre at the dry limit.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args as ClapArgs, ValueEnum};
use sideslip_estimator::smoother::{use_sequential_linear_algebra, SmootherMethod};
use sideslip_estimator::{FilterKind, KernelShape, KernelWidth, Memory, TrackerConfig};
use sideslip_sim::Road;

use sideslip_experiments::tables;
use sideslip_experiments::{
    dry_limit, figures, own_model, reidentify, run_cases, Case, CaseResult, Track, Truths, NOISES,
};

/// Options of `sideslip experiments`.
#[derive(ClapArgs, Debug)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Monte Carlo seeds per case (docs/SPEC.md §6.2: 50).
    #[arg(long, default_value_t = 50)]
    pub seeds: u64,
    /// A reduced set (5 seeds, dry road, Gaussian and contaminated noise,
    /// a short sweep) that finishes in well under a minute.
    #[arg(long)]
    pub quick: bool,
    /// Only this table (with `--quick` its reduced set); the others are
    /// not run.
    #[arg(long, value_enum)]
    pub only: Option<Only>,
}

/// A table `--only` runs by itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Only {
    /// `table1.md`, `table2.md` and `extended.md` with `cases.csv`: the
    /// paper's tables and the extended table (docs/SPEC.md §6.2).
    Tables,
    /// `sweep.md`: the sweep around the filter defaults (docs/SPEC.md §6.2).
    Sweep,
    /// `own_model.md`: the filter's own model as truth (docs/SPEC.md §6.2).
    OwnModel,
    /// `dry_limit.md`: the linear and the saturating tyre models at the dry
    /// limit, Gaussian noise (docs/SPEC.md §6.2).
    DryLimit,
    /// `reidentification.md`: the filter with stiffnesses wrong by ±30 %,
    /// before and after re-identifying them from each log (docs/SPEC.md
    /// §6.2).
    Reidentification,
    /// `fig2_dlc.png` and `fig3_slalom.png`: Figures 2 and 3 (docs/SPEC.md
    /// §6; a build with `--features plot` draws them, others skip them).
    Figures,
}

impl Args {
    /// The line each report opens with: the command that made it (without
    /// `--out`) and the build profile.
    fn made_by(&self) -> String {
        let mut command = String::from("sideslip experiments");
        if self.quick {
            command.push_str(" --quick");
        } else if self.seeds != 50 {
            command.push_str(&format!(" --seeds {}", self.seeds));
        }
        if let Some(only) = self.only {
            let name = only.to_possible_value().map(|v| v.get_name().to_string());
            command.push_str(&format!(" --only {}", name.unwrap_or_default()));
        }
        let profile = if cfg!(debug_assertions) { "dev" } else { "release" };
        format!(
            "Made by `{command}` (sideslip {}, {profile} profile{}).",
            env!("CARGO_PKG_VERSION"),
            if cfg!(feature = "plot") {
                ", `--features plot`"
            } else {
                ""
            }
        )
    }
}

/// `report` with `made_by` as a paragraph after its title line.
fn with_made_by(report: &str, made_by: &str) -> String {
    match report.split_once("\n\n") {
        Some((title, rest)) => format!("{title}\n\n{made_by}\n\n{rest}"),
        None => format!("{report}\n\n{made_by}\n"),
    }
}

/// The robust filters whose share of removed outlier damage Table 1 reports.
const ROBUST: [&str; 7] = [
    "mcc-ckf",
    "imcc-ckf",
    "aickf",
    "imcc-aickf",
    "imcc-aickf-sqrt",
    "imcc-aickf per-channel",
    "imcc-aickf fixed σ = 2 (paper)",
];

/// Filter `kind` on the paper's model (the linear three-state single track).
fn with_kind(kind: FilterKind) -> TrackerConfig {
    sideslip_experiments::paper_config(kind)
}

/// The per-channel-kernel variant of the default IMCC-AICKF.
fn per_channel() -> TrackerConfig {
    let mut c = with_kind(FilterKind::ImccAickf);
    c.filter.correntropy.kernel = KernelShape::PerChannel;
    c
}

/// The paper's kernel: a fixed width σ (SPEC §4.3), otherwise the defaults.
fn fixed_width(sigma: f64) -> TrackerConfig {
    let mut c = with_kind(FilterKind::ImccAickf);
    c.filter.correntropy.kernel_width = KernelWidth::Fixed { sigma };
    c
}

/// The IMCC-AICKF with an adaptive kernel width of scale `scale`.
fn adaptive_width(scale: f64) -> TrackerConfig {
    let mut c = with_kind(FilterKind::ImccAickf);
    c.filter.correntropy.kernel_width = KernelWidth::Adaptive {
        scale,
        min_sigma: 1.0,
    };
    c
}

/// The sweep around the defaults: one change at a time, `(group, label,
/// config)`.
fn sweep_configs(quick: bool) -> Vec<(&'static str, String, TrackerConfig)> {
    let base = || with_kind(FilterKind::ImccAickf);
    let mut rows = vec![("default", "defaults".to_string(), base())];
    let sigmas: &[f64] = if quick {
        &[2.0, 5.0]
    } else {
        &[1.5, 2.0, 3.0, 5.0, 8.0, 1e6]
    };
    for &sigma in sigmas {
        rows.push(("fixed σ (paper)", format!("σ = {sigma}"), fixed_width(sigma)));
    }
    rows.push(("kernel shape", "per-channel".into(), per_channel()));
    let scales: &[f64] = if quick { &[3.0] } else { &[1.0, 1.5, 3.0, 4.0] };
    for &scale in scales {
        rows.push((
            "adaptive σ",
            format!("c = {scale}, σ_min = 1"),
            adaptive_width(scale),
        ));
    }
    for min_sigma in if quick { vec![2.0] } else { vec![0.5, 2.0] } {
        let mut c = base();
        c.filter.correntropy.kernel_width = KernelWidth::Adaptive {
            scale: 2.0,
            min_sigma,
        };
        rows.push(("adaptive σ", format!("c = 2, σ_min = {min_sigma}"), c));
    }
    let iterations: &[u32] = if quick { &[1] } else { &[1, 2, 5] };
    for &j in iterations {
        let mut c = base();
        c.filter.correntropy.max_iterations = j;
        rows.push(("iterations J", format!("J = {j}"), c));
    }
    let windows: &[u32] = if quick { &[60] } else { &[10, 60, 120] };
    for &w in windows {
        let mut c = base();
        c.filter.adaptation.window = w;
        rows.push(("window M", format!("M = {w}"), c));
    }
    let mut c = base();
    c.filter.adaptation.weighted = false;
    rows.push(("adaptation", "unweighted (paper)".into(), c));
    let mut c = base();
    c.filter.adaptation.adapt_r = false;
    rows.push(("adaptation", "no R adaptation".into(), c));
    for k in if quick { vec![0.5] } else { vec![0.1, 0.5] } {
        let mut c = base();
        c.filter.adaptation.r_floor = c.filter.measurement_noise.map(|v| v * k);
        rows.push(("R floor", format!("R ≥ {k} × nominal"), c));
    }
    let ceilings: &[f64] = if quick {
        &[16.0]
    } else {
        &[1.0, 2.0, 16.0, 100.0, 4e4]
    };
    for &k in ceilings {
        let mut c = base();
        c.filter.adaptation.r_ceiling = c.filter.measurement_noise.map(|v| v * k);
        rows.push(("R ceiling", format!("R ≤ {k} × nominal"), c));
    }
    let mut c = base();
    c.filter.adaptation.adapt_q = true;
    rows.push(("adaptation", "with Q adaptation".into(), c));
    let mut c = base();
    c.filter.adaptation.memory = Memory::SageHusa { fading: 0.97 };
    rows.push(("adaptation", "Sage–Husa b = 0.97".into(), c));
    let q_scales: &[f64] = if quick { &[4.0] } else { &[0.25, 4.0, 16.0] };
    for &q in q_scales {
        let mut c = base();
        c.filter.process_noise = c.filter.process_noise.map(|v| v * q);
        rows.push(("Q_rate", format!("Q_rate × {q}"), c));
    }
    let state_scales: &[f64] = if quick { &[0.1] } else { &[0.01, 0.1, 10.0] };
    for (index, state) in ["r", "β", "u"].into_iter().enumerate() {
        for &q in state_scales {
            let mut c = base();
            c.filter.process_noise[index] *= q;
            rows.push(("Q_rate per state", format!("Q_rate[{state}] × {q}"), c));
        }
    }
    if !quick {
        for p in [0.1, 10.0] {
            let mut c = base();
            c.filter.initial_covariance = c.filter.initial_covariance.map(|v| v * p);
            rows.push(("P₀", format!("P₀ × {p}"), c));
        }
        let mut c = base();
        c.filter.correntropy.lambda_max = 1e4;
        rows.push(("λ clamp", "λ_max = 1e4".into(), c));
    }
    rows
}

fn write(dir: &Path, name: &str, text: &str) -> Result<(), String> {
    let path = dir.join(name);
    fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// The scenarios of the sweep: both manoeuvres on the dry road. The wet
/// double lane change of the first sweeps is left out: with the tyre
/// relaxation of SPEC §5.8 the car spins there (β RMSE about 1.5 rad for
/// every filter, `results/extended.md`), and two spinning cases would make
/// the score. (The wet slalom and everything on snow exceed the tyres' grip
/// too: no single-track estimate is meaningful there.)
const SWEEP_SCENARIOS: [(Track, Road); 2] =
    [(Track::DoubleLaneChange, Road::Dry), (Track::Slalom, Road::Dry)];

/// Fixed scales of the sweep's score: the nominal yaw-rate and speed sensor
/// standard deviations (SPEC §5) and 1 mrad of sideslip. Fixed, so that
/// scores from different rounds of the sweep compare.
const SCORE_SCALES: [f64; 3] = [0.005, 0.001, 0.05];

/// The sweep report. Each row is scored on the four sweep cases by its RMSE
/// of r, β and u divided by [`SCORE_SCALES`]: `β` averages the sideslip
/// alone over the cases, `score` averages all three states alike and
/// chooses the defaults, so that a setting cannot buy β with a worse yaw
/// rate or speed.
fn sweep_report(
    rows: &[(&'static str, String, TrackerConfig)],
    results: &[CaseResult],
    seeds: u64,
) -> String {
    use std::fmt::Write as _;
    let mut scored = Vec::new();
    for (group, label, _) in rows {
        let mine: Vec<&CaseResult> = results.iter().filter(|r| r.case.label == *label).collect();
        let n = mine.len() as f64;
        let mean = |f: &dyn Fn(&CaseResult) -> f64| mine.iter().map(|r| f(r)).sum::<f64>() / n;
        let yaw = mean(&|r| r.yaw_rate.mean / SCORE_SCALES[0]);
        let beta = mean(&|r| r.beta.mean / SCORE_SCALES[1]);
        let speed = mean(&|r| r.speed.mean / SCORE_SCALES[2]);
        scored.push((
            *group,
            label.clone(),
            (yaw + beta + speed) / 3.0,
            beta,
            yaw,
            speed,
        ));
    }
    let best = scored.iter().map(|s| s.2).fold(f64::INFINITY, f64::min);
    let best_beta = scored.iter().map(|s| s.3).fold(f64::INFINITY, f64::min);
    let cases = 2 * SWEEP_SCENARIOS.len() + 1;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Sweep behind the defaults\n\n\
         IMCC-AICKF around the defaults in code, one change at a time, on the double lane change and the slalom \
         (dry road) × {{Gaussian, contaminated}} noise, plus the dry double lane change with contaminated noise and \
         a wrong initial R = 2·I (Table 2), {seeds} seeds. (The wet double lane change of earlier sweeps is left \
         out: with the tyre relaxation of SPEC §5.8 the car spins there.) Columns `r`, `β`, `u`: RMSE averaged \
         over the {cases} cases, in units of the nominal sensor σ (0.005 rad/s, 0.05 m/s) and, for β, of 1 mrad. \
         `score` is the mean of the three and is what the defaults are chosen by (lower is better); no \
         setting may buy β with a worse yaw rate or speed. One set of defaults serves every case; the \
         defaults in code are the row `defaults`.\n"
    );
    let _ = writeln!(md, "| group | setting | score | β | r | u |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for (group, label, all, beta, yaw, speed) in &scored {
        let mark = |v: f64, b: f64| if v == b { " **best**" } else { "" };
        let _ = writeln!(
            md,
            "| {group} | {label} | {all:.3}{} | {beta:.3}{} | {yaw:.3} | {speed:.3} |",
            mark(*all, best),
            mark(*beta, best_beta)
        );
    }
    let _ = writeln!(
        md,
        "\n## Reading the rows\n\n\
         - The defaults of SPEC §3.5, §4.3 and §4.4 are no longer chosen by this score: since 2026-12-19 they \
         come from real logs and the simulator together (`results/defaults.md`); a row that scores better here \
         is better on the simulator only.\n\
         - Rows equal to `defaults` change a setting that is idle with the defaults: R adaptation is off \
         (SPEC §4.4), so the rows of its weighting, memory, floor and ceiling repeat the defaults, and the \
         per-channel kernel is the default kernel.\n\
         - Differences below about 0.01 in score are within the seed-to-seed spread."
    );
    md
}

/// The breadth of a run: seeds per case, roads and noises.
struct Scope {
    quick: bool,
    seeds: u64,
    roads: &'static [Road],
    noises: &'static [&'static str],
}

impl Scope {
    fn of(args: &Args) -> Scope {
        Scope {
            quick: args.quick,
            seeds: if args.quick { 5 } else { args.seeds.max(2) },
            roads: if args.quick {
                &[Road::Dry]
            } else {
                &[Road::Dry, Road::Wet, Road::Snow]
            },
            noises: if args.quick { &NOISES[..2] } else { &NOISES },
        }
    }
}

/// Runs the command: every table and figure into `--out` (or the one
/// `--only` names), each file written as soon as its table is done.
pub fn run(args: &Args) -> Result<(), String> {
    let started = Instant::now();
    // rayon spreads the runs over the cores; faer must not split each
    // factorisation over the same cores again.
    use_sequential_linear_algebra();
    let scope = Scope::of(args);
    let seeds = scope.seeds;
    fs::create_dir_all(&args.out).map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    let made_by = args.made_by();
    let wants = |table: Only| args.only.is_none() || args.only == Some(table);
    let mut written: Vec<&'static str> = Vec::new();
    let mut emit = |name: &'static str, text: &str| -> Result<(), String> {
        write(&args.out, name, text)?;
        eprintln!("wrote {name} after {:.1} s", started.elapsed().as_secs_f64());
        written.push(name);
        Ok(())
    };
    if wants(Only::Tables) {
        let mut extended = run_cases(&extended_cases(&scope), seeds, "extended")?;
        let table1 = with_made_by(&table1(&scope, &extended)?, &made_by);
        emit("table1.md", &table1)?;
        extended.sort_by(|a, b| {
            (a.case.track, a.case.road.friction().to_bits(), a.case.noise).cmp(&(
                b.case.track,
                b.case.road.friction().to_bits(),
                b.case.noise,
            ))
        });
        emit(
            "extended.md",
            &with_made_by(&tables::extended(&extended, seeds), &made_by),
        )?;
        emit("cases.csv", &tables::cases_csv(&extended))?;
        let table2 = tables::table2(&run_cases(&table2_cases(), seeds, "table 2")?, seeds)?;
        let table2 = with_made_by(&table2, &made_by);
        emit("table2.md", &table2)?;
        println!("{table1}\n{table2}");
    }
    if wants(Only::Sweep) {
        let rows = sweep_configs(scope.quick);
        let sweep = sweep_report(&rows, &run_cases(&sweep_cases(&rows), seeds, "sweep")?, seeds);
        emit("sweep.md", &with_made_by(&sweep, &made_by))?;
    }
    if wants(Only::DryLimit) {
        let limits = dry_limit::scenarios()?;
        let rows = dry_limit::run(&limits, seeds)?;
        let report = with_made_by(&dry_limit::table(&limits, &rows, seeds), &made_by);
        emit("dry_limit.md", &report)?;
        if args.only.is_some() {
            println!("{report}");
        }
    }
    if wants(Only::OwnModel) {
        let report = own_model::table(&own_model::run(&Track::ALL, scope.noises, seeds)?, seeds);
        emit("own_model.md", &report)?;
        if args.only.is_some() {
            println!("{report}");
        }
    }
    if wants(Only::Reidentification) {
        let reidentified = reidentify::run(&["gaussian", "contaminated"], seeds)?;
        let report = with_made_by(&reidentify::table(&reidentified, seeds), &made_by);
        emit("reidentification.md", &report)?;
        if args.only.is_some() {
            println!("{report}");
        }
    }
    if wants(Only::Figures) {
        written.extend(draw_figures(&args.out)?.iter().copied());
    }
    eprintln!(
        "wrote {} to {} in {:.1} s",
        written.join(", "),
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The extended table's cases: every filter × manoeuvre × noise × road, and
/// the offline smoothers behind the default IMCC-AICKF.
fn extended_cases(scope: &Scope) -> Vec<Case> {
    let mut cases = Vec::new();
    for track in Track::ALL {
        for &road in scope.roads {
            for &noise in scope.noises {
                for kind in FilterKind::ALL {
                    cases.push(Case::new(track, road, noise, with_kind(kind)));
                }
                for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
                    let default = with_kind(FilterKind::ImccAickf);
                    cases.push(Case::new(track, road, noise, default).smoothed(method));
                }
            }
        }
    }
    cases
}

/// Table 1: the dry-road rows of the extended table, the kernel variants,
/// and the CKF tuned by grid search (its best grid point per manoeuvre).
fn table1(scope: &Scope, extended: &[CaseResult]) -> Result<String, String> {
    let mut cases = Vec::new();
    let r_scales: &[f64] = if scope.quick {
        &[1.0, 4.0, 16.0]
    } else {
        &[0.25, 1.0, 4.0, 16.0, 64.0]
    };
    let q_scales: &[f64] = if scope.quick {
        &[1.0, 4.0]
    } else {
        &[0.25, 1.0, 4.0]
    };
    for track in Track::ALL {
        for noise in ["gaussian", "contaminated"] {
            cases.push(Case::new(track, Road::Dry, noise, per_channel()).labelled("imcc-aickf per-channel"));
            cases.push(
                Case::new(track, Road::Dry, noise, fixed_width(2.0))
                    .labelled("imcc-aickf fixed σ = 2 (paper)"),
            );
        }
        for &r in r_scales {
            for &q in q_scales {
                let mut c = with_kind(FilterKind::Ckf);
                c.filter.measurement_noise = c.filter.measurement_noise.map(|v| v * r);
                c.filter.process_noise = c.filter.process_noise.map(|v| v * q);
                cases.push(
                    Case::new(track, Road::Dry, "contaminated", c).labelled(format!("grid R×{r} Q×{q}")),
                );
            }
        }
    }
    let results = run_cases(&cases, scope.seeds, "table 1")?;
    let mut pool: Vec<CaseResult> = extended
        .iter()
        .filter(|r| r.case.road == Road::Dry)
        .cloned()
        .collect();
    for track in Track::ALL {
        let best = results
            .iter()
            .filter(|r| r.case.track == track && r.case.label.starts_with("grid"))
            .min_by(|a, b| a.beta.mean.total_cmp(&b.beta.mean))
            .ok_or("the CKF grid is empty")?;
        let mut tuned = best.clone();
        tuned.case.label = format!("ckf-tuned {}", best.case.label.trim_start_matches("grid "));
        pool.push(tuned);
    }
    pool.extend(
        results
            .iter()
            .filter(|r| !r.case.label.starts_with("grid"))
            .cloned(),
    );
    tables::table1(&pool, scope.seeds, &ROBUST)
}

/// Table 2's cases: the IMCC-AICKF and the CKF from an initial R of 0.01·I
/// and of 2·I.
fn table2_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    for track in Track::ALL {
        for kind in [FilterKind::ImccAickf, FilterKind::Ckf] {
            for scale in [0.01, 2.0] {
                let mut c = with_kind(kind);
                c.filter.measurement_noise = [scale; 3];
                cases.push(
                    Case::new(track, Road::Dry, "contaminated", c).labelled(format!("{kind} R={scale}")),
                );
            }
        }
    }
    cases
}

/// The sweep behind the defaults: each row on the sweep's scenarios with
/// Gaussian and contaminated noise, and from a wrong initial R (Table 2's
/// 2·I), which only adaptation can undo.
fn sweep_cases(rows: &[(&'static str, String, TrackerConfig)]) -> Vec<Case> {
    let mut cases = Vec::new();
    for (_, label, config) in rows {
        for (track, road) in SWEEP_SCENARIOS {
            for noise in ["gaussian", "contaminated"] {
                cases.push(Case::new(track, road, noise, *config).labelled(label.clone()));
            }
        }
        let mut wrong_r = *config;
        wrong_r.filter.measurement_noise = [2.0; 3];
        cases.push(
            Case::new(Track::DoubleLaneChange, Road::Dry, "contaminated", wrong_r).labelled(label.clone()),
        );
    }
    cases
}

/// Figures 2 and 3 (seed 0 of contaminated noise on the dry road) into
/// `dir`; returns the files written, for the closing line. A build without
/// the `plot` feature writes none and says how to get them.
fn draw_figures(dir: &Path) -> Result<&'static [&'static str], String> {
    if !cfg!(feature = "plot") {
        eprintln!(
            "figures skipped: this build draws none; rebuild with \
             `cargo build --release -p sideslip --features plot`"
        );
        return Ok(&[]);
    }
    let cases: Vec<Case> = Track::ALL
        .iter()
        .map(|&t| Case::new(t, Road::Dry, "contaminated", with_kind(FilterKind::Ckf)))
        .collect();
    let truths = Truths::for_cases(&cases)?;
    for (case, file) in cases.iter().zip(["fig2_dlc.png", "fig3_slalom.png"]) {
        let run = truths.sensor_run(case, 0)?;
        let title = format!("{} — contaminated noise, dry road (seed 0)", case.track.name());
        crate::figures::draw(&dir.join(file), &figures::figure(&title, &run)?)?;
    }
    Ok(&["fig2_dlc.png", "fig3_slalom.png"])
}
