//! The re-identification experiment: the filter's model given cornering
//! stiffnesses wrong by ±30 % (c_f and c_r scaled by 0.7 or 1.3, while the
//! simulated truth keeps the true ones), its β RMSE before and after
//! re-identifying c_f and c_r from each run's own log
//! (`sideslip_estimator::identify`), beside the filter with the true values.
//!
//! Every seed is one vehicle: its log is identified on its own, and the
//! IMCC-AICKF is rerun causally with the identified parameters; the RTS
//! smoother with them is reported too. Same truths and noise seeds as the
//! other tables (common random numbers).

use std::fmt::Write as _;

use rayon::prelude::*;
use sideslip_estimator::identify::{identify, IdentifyConfig};
use sideslip_estimator::smoother::{Smoother, SmootherMethod};
use sideslip_estimator::{Estimate, FilterKind, Rmse, SampleError, Tracker, TrackerConfig};
use sideslip_sim::{Road, Run};

use super::{Case, Stat, Track, Truths};
use sideslip_convert::sample_from_sim;

/// The stiffness scales of the wrong starting model.
pub const SCALES: [f64; 2] = [0.7, 1.3];

/// One (track, noise, scale) row over all seeds.
#[derive(Clone, Debug)]
pub struct Row {
    /// The manoeuvre.
    pub track: Track,
    /// The noise model's name.
    pub noise: &'static str,
    /// The scale of c_f and c_r in the starting model.
    pub scale: f64,
    /// β RMSE of the causal filter with the true parameters.
    pub true_params: Stat,
    /// β RMSE with the wrong parameters.
    pub before: Stat,
    /// β RMSE of the causal filter with the identified parameters.
    pub after: Stat,
    /// β RMSE of the RTS smoother with the identified parameters.
    pub after_smoothed: Stat,
    /// Identified c_f / true c_f.
    pub front_ratio: Stat,
    /// Identified c_r / true c_r.
    pub rear_ratio: Stat,
    /// Share of seeds whose 95 % interval of c_f holds the true value.
    pub front_coverage: f64,
    /// Seeds that failed to identify (counted, the filter keeps its
    /// starting parameters for them).
    pub failures: usize,
}

fn beta_rmse(estimates: &[Result<Estimate, SampleError>], run: &Run) -> f64 {
    let mut rmse = Rmse::default();
    for (e, truth) in estimates.iter().zip(&run.samples) {
        if let Ok(e) = e {
            rmse.add(e.beta, truth.true_beta);
        }
    }
    rmse.value().unwrap_or(f64::NAN)
}

fn causal(config: TrackerConfig, run: &Run) -> Result<f64, String> {
    let mut tracker = Tracker::new(config).map_err(|e| e.to_string())?;
    let estimates: Vec<_> = run
        .samples
        .iter()
        .map(|s| tracker.step(&sample_from_sim(s)))
        .collect();
    Ok(beta_rmse(&estimates, run))
}

/// One seed: `[true, before, after, after smoothed, c_f ratio, c_r ratio,
/// c_f covered]`, and whether identification failed.
fn one_seed(run: &Run, scale: f64) -> Result<([f64; 7], bool), String> {
    let truth = crate::paper_config(FilterKind::ImccAickf);
    let mut wrong = truth;
    wrong.vehicle.cornering_front *= scale;
    wrong.vehicle.cornering_rear *= scale;
    let samples: Vec<_> = run.samples.iter().map(sample_from_sim).collect();
    let (identified, covered, failed) = match identify(&wrong, &IdentifyConfig::default(), &samples) {
        Ok(fit) => {
            let mut c = wrong;
            c.vehicle = fit.params;
            let covered = fit.cornering_front.contains(truth.vehicle.cornering_front);
            (c, if covered { 1.0 } else { 0.0 }, false)
        }
        Err(_) => (wrong, 0.0, true),
    };
    let smoothed = Smoother::new(identified, SmootherMethod::Rts)
        .and_then(|mut s| s.smooth(&samples))
        .map_err(|e| e.to_string())?
        .estimates;
    Ok((
        [
            causal(truth, run)?,
            causal(wrong, run)?,
            causal(identified, run)?,
            beta_rmse(&smoothed, run),
            identified.vehicle.cornering_front / truth.vehicle.cornering_front,
            identified.vehicle.cornering_rear / truth.vehicle.cornering_rear,
            covered,
        ],
        failed,
    ))
}

/// Runs the experiment on the dry road for `noises`, `seeds` seeds each.
pub fn run(noises: &[&'static str], seeds: u64) -> Result<Vec<Row>, String> {
    let mut keys = Vec::new();
    for track in Track::ALL {
        for &noise in noises {
            for scale in SCALES {
                keys.push((track, noise, scale));
            }
        }
    }
    let cases: Vec<Case> = keys
        .iter()
        .map(|&(track, noise, _)| {
            Case::new(
                track,
                Road::Dry,
                noise,
                crate::paper_config(sideslip_estimator::FilterKind::default()),
            )
        })
        .collect();
    let truths = Truths::for_cases(&cases)?;
    let outcomes: Vec<(usize, [f64; 7], bool)> = (0..keys.len())
        .into_par_iter()
        .flat_map(|c| (0..seeds).into_par_iter().map(move |s| (c, s)))
        .map(|(c, seed)| {
            let run = truths.sensor_run(&cases[c], seed)?;
            let (values, failed) = one_seed(&run, keys[c].2)?;
            Ok((c, values, failed))
        })
        .collect::<Result<_, String>>()?;
    Ok(keys
        .iter()
        .enumerate()
        .map(|(c, &(track, noise, scale))| {
            let mine: Vec<&(usize, [f64; 7], bool)> = outcomes.iter().filter(|o| o.0 == c).collect();
            let column = |i: usize| Stat::of(&mine.iter().map(|o| o.1[i]).collect::<Vec<_>>());
            Row {
                track,
                noise,
                scale,
                true_params: column(0),
                before: column(1),
                after: column(2),
                after_smoothed: column(3),
                front_ratio: column(4),
                rear_ratio: column(5),
                front_coverage: column(6).mean,
                failures: mine.iter().filter(|o| o.2).count(),
            }
        })
        .collect())
}

/// `reidentification.md`.
pub fn table(rows: &[Row], seeds: u64) -> String {
    let stat = super::tables::stat;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Re-identification of the cornering stiffnesses\n\n\
         The filter's model starts with c_f and c_r scaled by 0.7 or 1.3 (the simulated truth keeps the \
         true 100 000 and 120 000 N/rad at static load); each seed's log is re-identified on its own \
         (`sideslip_estimator::identify`: robust output-error Gauss–Newton, Huber weights, 95 % intervals, \
         smooth ↔ fit rounds) and the IMCC-AICKF is rerun with the identified values. β RMSE in rad, mean ± \
         std over {seeds} seeds, dry road. `c_f`, `c_r`: identified / true. The truth's Pacejka tyres are \
         not linear, so the identified values are the stiffnesses that fit the log's linear range \
         (|a_y| ≤ 4 m/s²), not the static small-slip values; `c_f in 95 %` is the share of seeds whose \
         interval holds the static value, which model error (not noise) decides.\n"
    );
    let _ = writeln!(
        md,
        "| manoeuvre | noise | start scale | true params | wrong params | re-identified | re-identified, RTS | c_f | c_r | c_f in 95 % | failed |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {} |",
            r.track.name(),
            r.noise,
            r.scale,
            stat(&r.true_params, 5),
            stat(&r.before, 5),
            stat(&r.after, 5),
            stat(&r.after_smoothed, 5),
            stat(&r.front_ratio, 3),
            stat(&r.rear_ratio, 3),
            r.front_coverage,
            r.failures
        );
    }
    md
}
