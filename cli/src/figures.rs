//! The figures the commands draw: the β figure of `sideslip evaluate
//! --plot` (SPEC §6.3), and [`draw`], which writes any figure as a PNG in a
//! build with the `plot` feature and explains how to get one otherwise.

use std::path::Path;

use sideslip_estimator::Estimate;
use sideslip_plot::{Colour, Figure, Panel, Series};

/// Draws `figure` into the PNG file `path`.
#[cfg(feature = "plot")]
pub fn draw(path: &Path, figure: &Figure) -> Result<(), String> {
    sideslip_plot::draw(path, figure)
}

/// Fails: this build draws no figures.
#[cfg(not(feature = "plot"))]
pub fn draw(path: &Path, _figure: &Figure) -> Result<(), String> {
    Err(format!(
        "cannot draw {}: this build of sideslip has no figures; rebuild with \
         `cargo build --release -p sideslip --features plot`",
        path.display()
    ))
}

/// β against the reference and the β error, one line per filter. `times`
/// are the samples' times (s), `truth` their true β, and each filter a name
/// with its estimates of the same samples (`None` where it has none). Time
/// is drawn from the first sample.
pub fn beta_figure(
    title: &str,
    times: &[f64],
    truth: &[Option<f64>],
    filters: &[(&'static str, Vec<Option<Estimate>>)],
) -> Result<Figure, String> {
    let start = times.first().copied().unwrap_or(0.0);
    let reference: Vec<(f64, f64)> = times
        .iter()
        .zip(truth)
        .filter_map(|(t, b)| b.map(|b| (t - start, b)))
        .collect();
    if reference.is_empty() {
        return Err("the plotted vehicle has no true β".into());
    }
    let mut estimates = vec![Series::new("reference", Colour::BLACK, reference)];
    let mut errors = Vec::new();
    for (index, (name, list)) in filters.iter().enumerate() {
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
        estimates.push(Series::new(*name, Colour::nth(index), beta(false)));
        errors.push(Series::new(*name, Colour::nth(index), beta(true)));
    }
    Ok(Figure {
        title: format!("{title} (t from {start:.2} s)"),
        size: (1500, 1000),
        grid: (2, 1),
        panels: vec![
            Panel {
                title: "a) sideslip angle".into(),
                y_label: "β (rad)".into(),
                series: estimates,
            },
            Panel {
                title: "b) error of sideslip angle".into(),
                y_label: "β error (rad)".into(),
                series: errors,
            },
        ],
    })
}
