//! The figures of sideslip: a [`Figure`] is a grid of [`Panel`]s, each a set
//! of time [`Series`] with a legend. The experiments and `sideslip evaluate`
//! build figures as plain data; [`draw`] (feature `png`, on by default)
//! draws one into a PNG file.
//!
//! ```
//! use sideslip_plot::{Colour, Figure, Panel, Series};
//! let figure = Figure {
//!     title: "step steer".into(),
//!     size: (800, 400),
//!     grid: (1, 1),
//!     panels: vec![Panel {
//!         title: "yaw rate".into(),
//!         y_label: "r (rad/s)".into(),
//!         series: vec![Series::new("reference", Colour::BLACK, vec![(0.0, 0.0), (1.0, 0.2)])],
//!     }],
//! };
//! assert_eq!(figure.panels[0].series[0].points.len(), 2);
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(feature = "png")]
mod png;

#[cfg(feature = "png")]
pub use png::draw;

/// A figure: a title over a grid of panels, filled row by row.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// The title over the whole figure.
    pub title: String,
    /// Width and height in pixels.
    pub size: (u32, u32),
    /// Rows and columns of the grid of panels.
    pub grid: (usize, usize),
    /// The panels, row by row; cells beyond them stay empty.
    pub panels: Vec<Panel>,
}

/// One panel: lines against time from 0, with a legend.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// The panel's caption.
    pub title: String,
    /// The y axis' label, with its unit.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
}

/// One line of a panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Line colour.
    pub colour: Colour,
    /// (t, value) points, t in seconds.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A line named `name`.
    pub fn new(name: impl Into<String>, colour: Colour, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            colour,
            points,
        }
    }
}

/// An RGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Colour(pub u8, pub u8, pub u8);

impl Colour {
    /// The reference (truth) line.
    pub const BLACK: Colour = Colour(0, 0, 0);

    /// Line colours for the filters, in order.
    pub const PALETTE: [Colour; 10] = [
        Colour(214, 39, 40),
        Colour(31, 119, 180),
        Colour(44, 160, 44),
        Colour(255, 127, 14),
        Colour(148, 103, 189),
        Colour(140, 86, 75),
        Colour(227, 119, 194),
        Colour(127, 127, 127),
        Colour(188, 189, 34),
        Colour(23, 190, 207),
    ];

    /// The `index`-th colour of the palette, cycling.
    pub fn nth(index: usize) -> Colour {
        Colour::PALETTE[index % Colour::PALETTE.len()]
    }
}
