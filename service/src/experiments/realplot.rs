//! The figure of `sideslip evaluate --plot` (SPEC §6.3): one vehicle of a
//! log with truth, β of each filter against the reference over time, and
//! each filter's β error. Drawn like the paper's figures ([`super::figures`]).

use std::path::Path;

use plotters::prelude::*;
use sideslip_estimator::Estimate;

use super::figures::{panel, register_font, Series};

/// Line colours of the filters, in order (the reference is black).
const PALETTE: [RGBColor; 10] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Draws β against the reference and the β error into the PNG `path`.
/// `times` are the samples' times (s), `truth` their true β, and each
/// series a filter's name with its estimates of the same samples (`None`
/// where it has none). Time is drawn from the first sample.
pub fn draw_beta(
    path: &Path,
    title: &str,
    times: &[f64],
    truth: &[Option<f64>],
    filters: &[(&'static str, Vec<Option<Estimate>>)],
) -> Result<(), String> {
    register_font()?;
    let start = times.first().copied().unwrap_or(0.0);
    let reference: Vec<(f64, f64)> = times
        .iter()
        .zip(truth)
        .filter_map(|(t, b)| b.map(|b| (t - start, b)))
        .collect();
    if reference.is_empty() {
        return Err("the plotted vehicle has no true β".into());
    }
    let mut estimates = vec![Series {
        name: "reference",
        colour: BLACK,
        points: reference,
    }];
    let mut errors = Vec::new();
    for (index, (name, list)) in filters.iter().enumerate() {
        let colour = PALETTE[index % PALETTE.len()];
        let beta = |with_error: bool| -> Vec<(f64, f64)> {
            times
                .iter()
                .zip(list)
                .zip(truth)
                .filter_map(|((t, e), b)| {
                    let e = e.as_ref()?;
                    if with_error {
                        b.map(|b| (t - start, e.beta - b))
                    } else {
                        Some((t - start, e.beta))
                    }
                })
                .collect()
        };
        estimates.push(Series {
            name,
            colour,
            points: beta(false),
        });
        errors.push(Series {
            name,
            colour,
            points: beta(true),
        });
    }
    let root = BitMapBackend::new(path, (1500, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(&format!("{title} (t from {start:.2} s)"), ("sans-serif", 24))
        .map_err(|e| e.to_string())?;
    let cells = root.split_evenly((2, 1));
    panel(&cells[0], "a) sideslip angle", "β (rad)", &estimates)?;
    panel(&cells[1], "b) error of sideslip angle", "β error (rad)", &errors)?;
    root.present()
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(())
}
