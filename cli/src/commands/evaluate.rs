//! `sideslip evaluate`: scores filters on a sample log with truth columns
//! (a real vehicle's GNSS/INS reference, or a simulator's): RMSE of r, β and
//! u per vehicle and pooled, beside β = 0 and the CKF with the same
//! parameters (SPEC §6.3), as a markdown table or JSON, with an optional
//! PNG of β against the truth.
//!
//! The whole log is held in memory (about 100 bytes a row): it is a tool for
//! evaluation logs, not for fleets; `sideslip batch` is that.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::Args as ClapArgs;
use rayon::prelude::*;
use serde_json::{json, Value};
use sideslip_estimator::evaluate::{Reference, Score, DEFAULT_MIN_SPEED, DIVERGENCE};
use sideslip_estimator::{Augmentation, Estimate, FilterKind, Sample, Tracker, TrackerConfig};

use sideslip_batch::input::{discover, Rows};
use sideslip_convert::config_file as config;
use sideslip_convert::sample_from_wire;

/// Options of `sideslip evaluate`.
#[derive(ClapArgs, Debug)]
#[command(after_help = "\
Inputs are sample logs with the truth columns true_yaw_rate, true_beta and true_speed (SPEC §7): \
CSV, gzip'd CSV or Parquet files, or directories searched for them. Rows are grouped by vehicle and \
sorted by time; each vehicle is run from a fresh tracker by each filter.

Only rows whose true speed is at least --min-speed are scored (SPEC §6.3). The RMSEs of a vehicle are \
over its scored rows; the pooled ones over the scored rows of every vehicle together. β = 0 is the \
baseline of answering no sideslip at all; every filter runs with the same configuration as the others \
(--config, or the defaults), only the kind differs, and the CKF is always among them as the reference \
for the ratio β / CKF. A run diverged when, at some scored row, |r error| ≥ 0.5 rad/s, |β error| ≥ \
0.3 rad or |u error| ≥ 5 m/s.")]
pub struct Args {
    /// Sample logs with truth columns, or directories of them (repeatable).
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Vehicle config (TOML or JSON VehicleConfig; every field optional,
    /// merged onto the defaults), the same for every filter.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Filter kinds to score (default: the config's kind and ckf): ckf,
    /// srckf, mcc-ckf, imcc-ckf, aickf, imcc-aickf, imcc-aickf-sqrt, ekf,
    /// ukf. The CKF is added if not named.
    #[arg(long, num_args = 1..)]
    pub filter: Vec<String>,
    /// The state the filters' model adds: none, stiffness-scale (SPEC
    /// §1.6) or ay-bias (an a_y offset, SPEC §1.7); default: the config's.
    #[arg(long)]
    pub augment: Option<String>,
    /// Rows whose true speed is below this are not scored, m/s.
    #[arg(long, default_value_t = DEFAULT_MIN_SPEED)]
    pub min_speed: f64,
    /// Output: markdown (tables) or json.
    #[arg(long, default_value = "markdown")]
    pub format: String,
    /// Draw β of every filter against the truth over time into this PNG.
    #[arg(long, value_name = "OUT.png")]
    pub plot: Option<PathBuf>,
    /// The vehicle to plot (default: the first, in id order).
    #[arg(long, requires = "plot")]
    pub vehicle: Option<String>,
}

/// One vehicle's rows, in time order.
struct Track {
    id: String,
    samples: Vec<Sample>,
    references: Vec<Reference>,
}

/// What was read.
struct Log {
    tracks: Vec<Track>,
    rows: u64,
    unreadable: u64,
}

/// One filter's scores: per track (in the order of [`Log::tracks`]) and
/// pooled.
struct Outcome {
    kind: FilterKind,
    per_track: Vec<Score>,
    pooled: Score,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<(), String> {
    if !(args.min_speed.is_finite() && args.min_speed >= 0.0) {
        return Err(format!(
            "--min-speed {} must be a finite speed ≥ 0",
            args.min_speed
        ));
    }
    let json_out = match args.format.as_str() {
        "markdown" => false,
        "json" => true,
        other => return Err(format!("--format {other}: use markdown or json")),
    };
    let mut base = match &args.config {
        Some(path) => config::load(path)?,
        None => TrackerConfig::default(),
    };
    if let Some(augment) = &args.augment {
        base.vehicle.augment = augment
            .parse::<Augmentation>()
            .map_err(|e| format!("--augment: {}", e.message))?;
    }
    let kinds = kinds(&args.filter, base.filter.kind)?;
    let log = read(&args.input)?;
    let plotted = match &args.vehicle {
        Some(id) => log
            .tracks
            .iter()
            .position(|t| &t.id == id)
            .ok_or_else(|| format!("--vehicle {id}: no such vehicle in the input"))?,
        None => 0,
    };
    let outcomes = kinds
        .iter()
        .map(|&kind| score(&base, kind, &log, args.min_speed))
        .collect::<Result<Vec<_>, String>>()?;
    if json_out {
        let text =
            serde_json::to_string_pretty(&to_json(args, &log, &outcomes)).map_err(|e| e.to_string())?;
        println!("{text}");
    } else {
        print!("{}", markdown(args, &log, &outcomes));
    }
    if let Some(path) = &args.plot {
        let track = &log.tracks[plotted];
        let series = kinds
            .iter()
            .map(|&kind| Ok((kind.name(), estimates(&with_kind(&base, kind), track)?)))
            .collect::<Result<Vec<_>, String>>()?;
        let times: Vec<f64> = track.samples.iter().map(|s| s.t_us as f64 * 1e-6).collect();
        let truth: Vec<Option<f64>> = track.references.iter().map(|r| r.beta).collect();
        let title = format!("{}: sideslip angle against the reference", track.id);
        crate::figures::draw(
            path,
            &crate::figures::beta_figure(&title, &times, &truth, &series)?,
        )?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The kinds to run: those named (or the config's), with the CKF added.
fn kinds(named: &[String], configured: FilterKind) -> Result<Vec<FilterKind>, String> {
    let mut kinds: Vec<FilterKind> = if named.is_empty() {
        vec![configured]
    } else {
        named
            .iter()
            .map(|k| k.parse().map_err(|e| format!("--filter: {e}")))
            .collect::<Result<_, String>>()?
    };
    if !kinds.contains(&FilterKind::Ckf) {
        kinds.insert(0, FilterKind::Ckf);
    }
    let mut seen = Vec::new();
    kinds.retain(|k| {
        let first = !seen.contains(k);
        seen.push(*k);
        first
    });
    Ok(kinds)
}

/// Reads every input into per-vehicle tracks sorted by time. Unreadable
/// rows are counted and the first few reported on stderr; a log without
/// any truth is an error.
fn read(inputs: &[PathBuf]) -> Result<Log, String> {
    let mut by_vehicle: BTreeMap<String, Vec<(Sample, Reference)>> = BTreeMap::new();
    let (mut rows, mut unreadable) = (0u64, 0u64);
    for file in discover(inputs)? {
        for record in Rows::open(&file)? {
            rows += 1;
            match record {
                Ok(record) => {
                    let truth = Reference {
                        yaw_rate: record.truth.yaw_rate,
                        beta: record.truth.beta,
                        speed: record.truth.speed,
                    };
                    by_vehicle
                        .entry(record.vehicle_id.as_str().to_owned())
                        .or_default()
                        .push((sample_from_wire(&record.sample), truth));
                }
                Err(e) => {
                    unreadable += 1;
                    if unreadable <= 5 {
                        eprintln!("{}: {e} (row skipped)", file.path.display());
                    }
                }
            }
        }
    }
    if by_vehicle.is_empty() {
        return Err("the input has no readable rows".into());
    }
    let has_truth = by_vehicle
        .values()
        .flatten()
        .any(|(_, r)| r.beta.is_some() && r.speed.is_some());
    if !has_truth {
        return Err(
            "the input has no truth: evaluate needs the columns true_beta and true_speed (and true_yaw_rate)"
                .into(),
        );
    }
    let tracks = by_vehicle
        .into_iter()
        .map(|(id, mut rows)| {
            rows.sort_by_key(|(s, _)| s.t_us);
            let (samples, references) = rows.into_iter().unzip();
            Track {
                id,
                samples,
                references,
            }
        })
        .collect();
    Ok(Log {
        tracks,
        rows,
        unreadable,
    })
}

fn with_kind(base: &TrackerConfig, kind: FilterKind) -> TrackerConfig {
    let mut config = *base;
    config.filter.kind = kind;
    config
}

/// One track's estimates from a fresh tracker (`None` where the tracker
/// rejected the sample).
fn estimates(config: &TrackerConfig, track: &Track) -> Result<Vec<Option<Estimate>>, String> {
    let mut tracker = Tracker::new(*config).map_err(|e| e.to_string())?;
    Ok(track.samples.iter().map(|s| tracker.step(s).ok()).collect())
}

/// Runs `kind` on every track (in parallel) and scores it.
fn score(base: &TrackerConfig, kind: FilterKind, log: &Log, min_speed: f64) -> Result<Outcome, String> {
    let config = with_kind(base, kind);
    let per_track = log
        .tracks
        .par_iter()
        .map(|track| {
            let estimates = estimates(&config, track)?;
            Ok(sideslip_estimator::evaluate::score_track(
                estimates.iter().map(Option::as_ref),
                &track.references,
                min_speed,
            ))
        })
        .collect::<Result<Vec<Score>, String>>()?;
    let mut pooled = Score::default();
    for score in &per_track {
        pooled.merge(score);
    }
    Ok(Outcome {
        kind,
        per_track,
        pooled,
    })
}

fn ckf(outcomes: &[Outcome]) -> &Outcome {
    // `kinds` always adds the CKF.
    outcomes
        .iter()
        .find(|o| o.kind == FilterKind::Ckf)
        .unwrap_or(&outcomes[0])
}

fn cell(value: Option<f64>, decimals: usize) -> String {
    value.map_or_else(|| "—".to_owned(), |v| format!("{v:.decimals$}"))
}

/// The markdown report: the pooled table, and per-vehicle tables when there
/// is more than one vehicle.
fn markdown(args: &Args, log: &Log, outcomes: &[Outcome]) -> String {
    let reference = ckf(outcomes);
    let zero = reference.pooled;
    let scored_tracks = |o: &Outcome| o.per_track.iter().filter(|s| s.beta.count() > 0).count();
    let mut out =
        format!(
        "Input: {}; config: {}. {} vehicle(s), {} rows ({} unreadable), {} scored with true speed ≥ {} m/s. \
         RMSE over the scored rows, pooled over the vehicles (SPEC §6.3).\n\n",
        args.input.iter().map(|p| format!("`{}`", p.display())).collect::<Vec<_>>().join(", "),
        args.config
            .as_ref()
            .map_or_else(|| "defaults".to_owned(), |p| format!("`{}`", p.display())),
        log.tracks.len(),
        log.rows,
        log.unreadable,
        zero.scored,
        args.min_speed,
    );
    out.push_str("| filter | r (rad/s) | β (rad) | u (m/s) | β / β=0 | β / CKF | vehicles with β ≤ 0.9 × CKF | diverged | rejected rows |\n");
    out.push_str("|---|---|---|---|---|---|---|---|---|\n");
    out.push_str(&format!(
        "| β = 0 | — | {} | — | 1.00 | {} | — | — | — |\n",
        cell(zero.zero_beta.value(), 5),
        cell(
            zero.zero_beta.value().zip(zero.beta.value()).map(|(z, c)| z / c),
            2
        ),
    ));
    for o in outcomes {
        let better = o
            .per_track
            .iter()
            .zip(&reference.per_track)
            .filter(|(mine, theirs)| mine.beta_ratio(theirs).is_some_and(|r| r <= 0.9))
            .count();
        let diverged = o.per_track.iter().filter(|s| s.diverged()).count();
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {better} of {} | {diverged} | {} |\n",
            o.kind,
            cell(o.pooled.yaw_rate.value(), 5),
            cell(o.pooled.beta.value(), 5),
            cell(o.pooled.speed.value(), 3),
            cell(
                o.pooled
                    .beta
                    .value()
                    .zip(o.pooled.zero_beta.value())
                    .map(|(b, z)| b / z),
                2
            ),
            cell(o.pooled.beta_ratio(&reference.pooled), 2),
            scored_tracks(o),
            o.pooled.rejected,
        ));
    }
    if log.tracks.len() > 1 {
        out.push_str(&per_vehicle_tables(log, outcomes));
    }
    out.push_str(&format!(
        "\nDiverged (†): at some scored row |r error| ≥ {} rad/s, |β error| ≥ {} rad or |u error| ≥ {} m/s.\n",
        DIVERGENCE[0], DIVERGENCE[1], DIVERGENCE[2]
    ));
    out
}

/// β, r and u RMSE per vehicle, one column per filter.
fn per_vehicle_tables(log: &Log, outcomes: &[Outcome]) -> String {
    let names: Vec<&str> = outcomes.iter().map(|o| o.kind.name()).collect();
    let mut out = String::new();
    type Pick = fn(&Score) -> Option<f64>;
    let tables: [(&str, Pick, usize); 3] = [
        ("β RMSE per vehicle (rad)", |s| s.beta.value(), 5),
        ("Yaw-rate RMSE per vehicle (rad/s)", |s| s.yaw_rate.value(), 5),
        ("Speed RMSE per vehicle (m/s)", |s| s.speed.value(), 3),
    ];
    for (index, (title, pick, decimals)) in tables.into_iter().enumerate() {
        let beta = index == 0;
        out.push_str(&format!("\n{title}:\n\n| vehicle | scored rows |"));
        if beta {
            out.push_str(" β = 0 |");
        }
        out.push_str(&format!(" {} |\n|---|---|", names.join(" | ")));
        out.push_str(&"---|".repeat(names.len() + usize::from(beta)));
        out.push('\n');
        for (t, track) in log.tracks.iter().enumerate() {
            let first = &outcomes[0].per_track[t];
            out.push_str(&format!("| {} | {} |", track.id, first.scored));
            if beta {
                out.push_str(&format!(" {} |", cell(first.zero_beta.value(), 5)));
            }
            for o in outcomes {
                let s = &o.per_track[t];
                let mark = if s.diverged() { " †" } else { "" };
                out.push_str(&format!(" {}{mark} |", cell(pick(s), decimals)));
            }
            out.push('\n');
        }
    }
    out
}

fn score_json(score: &Score, reference: &Score) -> Value {
    json!({
        "yaw_rate": score.yaw_rate.value(),
        "beta": score.beta.value(),
        "speed": score.speed.value(),
        "zero_beta": score.zero_beta.value(),
        "beta_over_ckf": score.beta_ratio(reference),
        "max_error": score.max_error,
        "scored_rows": score.scored,
        "rejected_rows": score.rejected,
        "diverged": score.diverged(),
    })
}

/// The JSON report: the same numbers as the markdown one.
fn to_json(args: &Args, log: &Log, outcomes: &[Outcome]) -> Value {
    let reference = ckf(outcomes);
    let overall: serde_json::Map<String, Value> = outcomes
        .iter()
        .map(|o| (o.kind.to_string(), score_json(&o.pooled, &reference.pooled)))
        .collect();
    let vehicles: Vec<Value> = log
        .tracks
        .iter()
        .enumerate()
        .map(|(t, track)| {
            let filters: serde_json::Map<String, Value> = outcomes
                .iter()
                .map(|o| {
                    (
                        o.kind.to_string(),
                        score_json(&o.per_track[t], &reference.per_track[t]),
                    )
                })
                .collect();
            json!({
                "id": track.id,
                "rows": track.samples.len(),
                "scored_rows": reference.per_track[t].scored,
                "zero_beta": reference.per_track[t].zero_beta.value(),
                "filters": filters,
            })
        })
        .collect();
    json!({
        "inputs": args.input.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "config": args.config.as_ref().map(|p| p.display().to_string()),
        "min_speed": args.min_speed,
        "rows": log.rows,
        "unreadable_rows": log.unreadable,
        "divergence": {"yaw_rate": DIVERGENCE[0], "beta": DIVERGENCE[1], "speed": DIVERGENCE[2]},
        "filters": outcomes.iter().map(|o| o.kind.name()).collect::<Vec<_>>(),
        "overall": overall,
        "vehicles": vehicles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ckf_is_always_scored_once() {
        assert_eq!(
            kinds(&[], FilterKind::ImccAickf).unwrap(),
            [FilterKind::Ckf, FilterKind::ImccAickf]
        );
        assert_eq!(kinds(&[], FilterKind::Ckf).unwrap(), [FilterKind::Ckf]);
        let named = ["ekf".to_owned(), "ckf".to_owned(), "ekf".to_owned()];
        assert_eq!(
            kinds(&named, FilterKind::ImccAickf).unwrap(),
            [FilterKind::Ekf, FilterKind::Ckf]
        );
        assert!(kinds(&["kalman".to_owned()], FilterKind::Ckf)
            .unwrap_err()
            .contains("kalman"));
    }
}
