//! Drawing a [`Figure`] into a PNG file with plotters.
//!
//! Text is drawn with the DejaVu Sans font that Debian's `fonts-dejavu-core`
//! installs; drawing fails with a clear message when no such font exists.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::{Colour, Figure, Panel};

/// Where the font may be; the first that exists is used.
const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Draws `figure` into the PNG file `path`.
pub fn draw(path: &Path, figure: &Figure) -> Result<(), String> {
    register_font()?;
    let root = BitMapBackend::new(path, figure.size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(&figure.title, ("sans-serif", 24))
        .map_err(|e| e.to_string())?;
    let cells = root.split_evenly(figure.grid);
    if figure.panels.len() > cells.len() {
        return Err(format!(
            "figure {}: {} panels do not fit a {}×{} grid",
            figure.title,
            figure.panels.len(),
            figure.grid.0,
            figure.grid.1
        ));
    }
    for (cell, panel) in cells.iter().zip(&figure.panels) {
        draw_panel(cell, panel)?;
    }
    root.present()
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Registers DejaVu Sans as plotters' `sans-serif` font (once per process).
fn register_font() -> Result<(), String> {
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

/// Draws `panel` into `area` with a title, a time axis from 0 and a legend.
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &panel.series {
        for (_, y) in &s.points {
            lo = lo.min(*y);
            hi = hi.max(*y);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return Err(format!("panel {}: no finite values", panel.title));
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    let t_end = panel
        .series
        .iter()
        .flat_map(|s| s.points.last())
        .map(|p| p.0)
        .fold(0.0, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(&panel.y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    for s in &panel.series {
        let Colour(r, g, b) = s.colour;
        let colour = RGBColor(r, g, b);
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), colour.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(s.name.as_str())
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
