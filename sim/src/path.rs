//! Reference paths for the driver model (SPEC §5): a polyline with
//! arc-length parameterisation, projection of a point onto it and look-up of
//! a point a given arc length ahead. Beyond its last point the path
//! continues straight along its last segment, so a manoeuvre that is done
//! early simply drives on straight ahead.

/// A polyline path in the global frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    points: Vec<[f64; 2]>,
    arc_length: Vec<f64>,
}

/// The projection of a point onto a [`Path`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Index of the segment (its first point) the projection lies on.
    pub segment: usize,
    /// Arc length of the projected point along the path (m).
    pub arc_length: f64,
    /// Signed lateral distance of the point from the path (m, left of the
    /// direction of travel positive).
    pub lateral_offset: f64,
}

impl Path {
    /// A path through `points`; consecutive duplicates are dropped. Returns
    /// `None` if fewer than two distinct points remain or one is not finite.
    pub fn from_points(points: Vec<[f64; 2]>) -> Option<Self> {
        let mut kept: Vec<[f64; 2]> = Vec::with_capacity(points.len());
        for point in points {
            if !(point[0].is_finite() && point[1].is_finite()) {
                return None;
            }
            if kept
                .last()
                .is_none_or(|last| (point[0] - last[0]).hypot(point[1] - last[1]) > 1e-9)
            {
                kept.push(point);
            }
        }
        if kept.len() < 2 {
            return None;
        }
        let mut arc_length = Vec::with_capacity(kept.len());
        let mut total = 0.0;
        arc_length.push(0.0);
        for pair in kept.windows(2) {
            total += (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1]);
            arc_length.push(total);
        }
        Some(Self {
            points: kept,
            arc_length,
        })
    }

    /// The graph `y = lateral(x)` sampled every `step` metres for x in
    /// `[0, length]`.
    pub fn from_graph(length: f64, step: f64, lateral: impl Fn(f64) -> f64) -> Option<Self> {
        if !(length.is_finite() && step.is_finite() && length > 0.0 && step > 0.0) {
            return None;
        }
        let count = (length / step).ceil() as usize;
        let points = (0..=count)
            .map(|i| {
                let x = (i as f64 * step).min(length);
                [x, lateral(x)]
            })
            .collect();
        Self::from_points(points)
    }

    /// The points of the polyline.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Total arc length of the polyline (m).
    pub fn length(&self) -> f64 {
        *self.arc_length.last().unwrap_or(&0.0)
    }

    /// The point at arc length `arc_length`, extrapolated straight beyond
    /// either end.
    pub fn point_at(&self, arc_length: f64) -> [f64; 2] {
        let last = self.points.len() - 1;
        let segment = match self
            .arc_length
            .binary_search_by(|probe| probe.total_cmp(&arc_length))
        {
            Ok(index) => index.min(last - 1),
            Err(index) => index.saturating_sub(1).min(last - 1),
        };
        let (start, end) = (self.points[segment], self.points[segment + 1]);
        let segment_length = self.arc_length[segment + 1] - self.arc_length[segment];
        let fraction = (arc_length - self.arc_length[segment]) / segment_length;
        [
            start[0] + fraction * (end[0] - start[0]),
            start[1] + fraction * (end[1] - start[1]),
        ]
    }

    /// Projects `point` onto the path, searching segments from `hint`
    /// (a previous projection's segment) up to `window` metres ahead and a
    /// few metres behind; the search is local so that a path that crosses
    /// itself (several laps of a circle) is followed in order.
    pub fn project(&self, point: [f64; 2], hint: usize, window: f64) -> Projection {
        let last_segment = self.points.len() - 2;
        let hint = hint.min(last_segment);
        let mut first = hint;
        while first > 0 && self.arc_length[hint] - self.arc_length[first] < 5.0 {
            first -= 1;
        }
        let mut best: Option<(f64, Projection)> = None;
        let mut segment = first;
        loop {
            let (start, end) = (self.points[segment], self.points[segment + 1]);
            let (dx, dy) = (end[0] - start[0], end[1] - start[1]);
            let segment_length = self.arc_length[segment + 1] - self.arc_length[segment];
            let (px, py) = (point[0] - start[0], point[1] - start[1]);
            let mut along = (px * dx + py * dy) / segment_length;
            if segment > 0 {
                along = along.max(0.0);
            }
            if segment < last_segment {
                along = along.min(segment_length);
            }
            let foot = [
                start[0] + along / segment_length * dx,
                start[1] + along / segment_length * dy,
            ];
            let distance = (point[0] - foot[0]).hypot(point[1] - foot[1]);
            let lateral_offset = (dx * py - dy * px) / segment_length;
            if best.as_ref().is_none_or(|(d, _)| distance < *d) {
                best = Some((
                    distance,
                    Projection {
                        segment,
                        arc_length: self.arc_length[segment] + along,
                        lateral_offset,
                    },
                ));
            }
            if segment == last_segment || self.arc_length[segment] - self.arc_length[hint] > window {
                break;
            }
            segment += 1;
        }
        // The loop runs at least once, so `best` is set.
        best.map(|(_, projection)| projection).unwrap_or(Projection {
            segment: hint,
            arc_length: self.arc_length[hint],
            lateral_offset: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_path_projection_and_extrapolation() {
        let path = Path::from_points(vec![[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]).unwrap();
        assert_eq!(path.length(), 20.0);
        let projection = path.project([5.0, 1.5], 0, 50.0);
        assert!((projection.arc_length - 5.0).abs() < 1e-12);
        assert!((projection.lateral_offset - 1.5).abs() < 1e-12);
        let beyond = path.project([30.0, -2.0], 0, 50.0);
        assert!((beyond.arc_length - 30.0).abs() < 1e-12);
        assert!((beyond.lateral_offset + 2.0).abs() < 1e-12);
        assert_eq!(path.point_at(35.0), [35.0, 0.0]);
        assert_eq!(path.point_at(-5.0), [-5.0, 0.0]);
    }

    #[test]
    fn degenerate_paths_are_rejected() {
        assert!(Path::from_points(vec![[1.0, 1.0], [1.0, 1.0]]).is_none());
        assert!(Path::from_points(vec![[0.0, 0.0], [f64::NAN, 1.0]]).is_none());
        assert!(Path::from_graph(-1.0, 0.5, |_| 0.0).is_none());
    }

    #[test]
    fn graph_path_follows_function() {
        let path = Path::from_graph(100.0, 0.5, |x| 0.01 * x).unwrap();
        let point = path.point_at(50.0);
        assert!((point[1] - 0.01 * point[0]).abs() < 1e-9);
    }
}
