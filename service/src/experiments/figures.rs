//! Figures 2 and 3 of the paper, redrawn from our runs (SPEC §6): for one
//! manoeuvre, yaw rate, sideslip and speed against the reference for the CKF
//! and IMCC-AICKF, the β error, and the running mean absolute β error.
//!
//! Text is drawn with the DejaVu Sans font that Debian's `fonts-dejavu-core`
//! installs; the figure fails with a clear message when no such font exists.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;
use sideslip_estimator::{Estimate, FilterKind, Tracker, TrackerConfig};
use sideslip_sim::Run;

use crate::convert::sample_from_sim;

/// Where the font may be; the first that exists is used.
const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers DejaVu Sans as plotters' `sans-serif` font (once per process).
pub(crate) fn register_font() -> Result<(), String> {
    static REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let bytes = FONT_PATHS
                .iter()
                .find_map(|p| std::fs::read(p).ok())
                .ok_or_else(|| {
                    format!(
                        "no DejaVu Sans font found (looked in {}); install Debian's fonts-dejavu-core",
                        FONT_PATHS.join(", ")
                    )
                })?;
            let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, leaked)
                .map_err(|_| "the DejaVu Sans font file could not be parsed".to_string())
        })
        .clone()
}

/// The estimates of `kind` (default configuration) over `run`.
fn estimates(kind: FilterKind, run: &Run) -> Result<Vec<Option<Estimate>>, String> {
    let mut tracker = Tracker::new(TrackerConfig::with_kind(kind)).map_err(|e| e.to_string())?;
    Ok(run
        .samples
        .iter()
        .map(|s| tracker.step(&sample_from_sim(s)).ok())
        .collect())
}

/// One line of a panel.
pub(crate) struct Series {
    /// Legend text.
    pub name: &'static str,
    /// Line colour.
    pub colour: RGBColor,
    /// (t, value) points, t from 0.
    pub points: Vec<(f64, f64)>,
}

/// Draws `series` into `area` with a title, a time axis from 0 and a legend.
pub(crate) fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for (_, y) in &s.points {
            lo = lo.min(*y);
            hi = hi.max(*y);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return Err(format!("panel {title}: no finite values"));
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    let t_end = series
        .iter()
        .flat_map(|s| s.points.last())
        .map(|p| p.0)
        .fold(0.0, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    for s in series {
        let colour = s.colour;
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), colour.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    Ok(())
}

/// Draws the five panels for `run` into the PNG file `path`.
pub fn draw(path: &Path, title: &str, run: &Run) -> Result<(), String> {
    register_font()?;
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
    let (truth_colour, ckf_colour, robust_colour) = (BLACK, RGBColor(214, 39, 40), RGBColor(31, 119, 180));
    let three = |reference: Vec<(f64, f64)>, a: Vec<(f64, f64)>, b: Vec<(f64, f64)>| {
        vec![
            Series {
                name: "reference",
                colour: truth_colour,
                points: reference,
            },
            Series {
                name: "CKF",
                colour: ckf_colour,
                points: a,
            },
            Series {
                name: "IMCC-AICKF",
                colour: robust_colour,
                points: b,
            },
        ]
    };
    let ckf_error = beta_error(&ckf);
    let robust_error = beta_error(&robust);
    let root = BitMapBackend::new(path, (1500, 1300)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(title, ("sans-serif", 24))
        .map_err(|e| e.to_string())?;
    let cells = root.split_evenly((3, 2));
    panel(
        &cells[0],
        "a) yaw rate",
        "r (rad/s)",
        &three(
            truth(|s| s.true_yaw_rate),
            estimated(&ckf, |e| e.yaw_rate),
            estimated(&robust, |e| e.yaw_rate),
        ),
    )?;
    panel(
        &cells[1],
        "b) sideslip angle",
        "β (rad)",
        &three(
            truth(|s| s.true_beta),
            estimated(&ckf, |e| e.beta),
            estimated(&robust, |e| e.beta),
        ),
    )?;
    panel(
        &cells[2],
        "c) longitudinal speed",
        "u (m/s)",
        &three(
            truth(|s| s.true_speed),
            estimated(&ckf, |e| e.speed),
            estimated(&robust, |e| e.speed),
        ),
    )?;
    panel(
        &cells[3],
        "d) error of sideslip angle",
        "β error (rad)",
        &[
            Series {
                name: "CKF",
                colour: ckf_colour,
                points: ckf_error.clone(),
            },
            Series {
                name: "IMCC-AICKF",
                colour: robust_colour,
                points: robust_error.clone(),
            },
        ],
    )?;
    panel(
        &cells[4],
        "e) mean absolute error of sideslip angle",
        "mean |β error| (rad)",
        &[
            Series {
                name: "CKF",
                colour: ckf_colour,
                points: running_mean_abs(&ckf_error),
            },
            Series {
                name: "IMCC-AICKF",
                colour: robust_colour,
                points: running_mean_abs(&robust_error),
            },
        ],
    )?;
    root.present()
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(())
}
