//! Figures 2 and 3 of the paper, recomputed from our runs (SPEC §6): for one
//! manoeuvre, yaw rate, sideslip and speed against the reference for the CKF
//! and IMCC-AICKF, the β error, and the running mean absolute β error. The
//! figure is data ([`sideslip_plot::Figure`]); the `sideslip` binary draws it.

use sideslip_estimator::{Estimate, FilterKind, Tracker};
use sideslip_plot::{Colour, Figure, Panel, Series};
use sideslip_sim::Run;

use sideslip_convert::sample_from_sim;

/// The estimates of `kind` (default configuration) over `run`.
fn estimates(kind: FilterKind, run: &Run) -> Result<Vec<Option<Estimate>>, String> {
    let mut tracker = Tracker::new(crate::paper_config(kind)).map_err(|e| e.to_string())?;
    Ok(run
        .samples
        .iter()
        .map(|s| tracker.step(&sample_from_sim(s)).ok())
        .collect())
}

/// The five panels of the paper's figure for `run`.
pub fn figure(title: &str, run: &Run) -> Result<Figure, String> {
    let ckf = estimates(FilterKind::Ckf, run)?;
    let robust = estimates(FilterKind::ImccAickf, run)?;
    let time = |i: usize| run.samples[i].t_us as f64 * 1e-6;
    let truth = |f: fn(&sideslip_sim::SimSample) -> f64| -> Vec<(f64, f64)> {
        run.samples
            .iter()
            .enumerate()
            .map(|(i, s)| (time(i), f(s)))
            .collect()
    };
    let estimated = |list: &[Option<Estimate>], f: fn(&Estimate) -> f64| -> Vec<(f64, f64)> {
        list.iter()
            .enumerate()
            .filter_map(|(i, e)| e.as_ref().map(|e| (time(i), f(e))))
            .collect()
    };
    let beta_error = |list: &[Option<Estimate>]| -> Vec<(f64, f64)> {
        list.iter()
            .zip(&run.samples)
            .enumerate()
            .filter_map(|(i, (e, s))| e.as_ref().map(|e| (time(i), e.beta - s.true_beta)))
            .collect()
    };
    let running_mean_abs = |errors: &[(f64, f64)]| -> Vec<(f64, f64)> {
        let mut sum = 0.0;
        errors
            .iter()
            .enumerate()
            .map(|(k, (t, e))| {
                sum += e.abs();
                (*t, sum / (k + 1) as f64)
            })
            .collect()
    };
    let (truth_colour, ckf_colour, robust_colour) = (Colour::BLACK, Colour::nth(0), Colour::nth(1));
    let three = |reference: Vec<(f64, f64)>, a: Vec<(f64, f64)>, b: Vec<(f64, f64)>| {
        vec![
            Series::new("reference", truth_colour, reference),
            Series::new("CKF", ckf_colour, a),
            Series::new("IMCC-AICKF", robust_colour, b),
        ]
    };
    let ckf_error = beta_error(&ckf);
    let robust_error = beta_error(&robust);
    let panel = |title: &str, y_label: &str, series: Vec<Series>| Panel {
        title: title.into(),
        y_label: y_label.into(),
        series,
    };
    type Channel = (
        &'static str,
        &'static str,
        fn(&sideslip_sim::SimSample) -> f64,
        fn(&Estimate) -> f64,
    );
    let channels: [Channel; 3] = [
        ("a) yaw rate", "r (rad/s)", |s| s.true_yaw_rate, |e| e.yaw_rate),
        ("b) sideslip angle", "β (rad)", |s| s.true_beta, |e| e.beta),
        ("c) longitudinal speed", "u (m/s)", |s| s.true_speed, |e| e.speed),
    ];
    let mut panels: Vec<Panel> = channels
        .into_iter()
        .map(|(title, y_label, true_value, estimated_value)| {
            panel(
                title,
                y_label,
                three(
                    truth(true_value),
                    estimated(&ckf, estimated_value),
                    estimated(&robust, estimated_value),
                ),
            )
        })
        .collect();
    let two = |a: Vec<(f64, f64)>, b: Vec<(f64, f64)>| {
        vec![
            Series::new("CKF", ckf_colour, a),
            Series::new("IMCC-AICKF", robust_colour, b),
        ]
    };
    panels.push(panel(
        "d) error of sideslip angle",
        "β error (rad)",
        two(ckf_error.clone(), robust_error.clone()),
    ));
    panels.push(panel(
        "e) mean absolute error of sideslip angle",
        "mean |β error| (rad)",
        two(running_mean_abs(&ckf_error), running_mean_abs(&robust_error)),
    ));
    Ok(Figure {
        title: title.into(),
        size: (1500, 1300),
        grid: (3, 2),
        panels,
    })
}
