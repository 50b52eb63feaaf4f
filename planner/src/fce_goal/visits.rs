//! Where the planner has been: a dense grid of visit counts over the map, for the escapes that
//! remember places ([`super::Escape::VisitPenalty`], [`super::Escape::Backtrack`]). Allocated
//! once per run; points off the grid have no count and take none.

use nalgebra::{Point2, Vector2};

/// Visit counts on square cells of a fixed side; see the module docs.
#[derive(Debug, Clone, Default)]
pub(super) struct VisitGrid {
    origin: Point2<f64>,
    inv_cell_m: f64,
    width: usize,
    height: usize,
    counts: Vec<u16>,
}

impl VisitGrid {
    /// No grid: every count is 0 and nothing is kept.
    pub(super) fn empty() -> Self {
        Self::default()
    }

    /// A grid of `cell_m` squares over `[origin, origin + size]` (world, m), all counts 0.
    pub(super) fn new(origin: Point2<f64>, size: Vector2<f64>, cell_m: f64) -> Self {
        let cells = |side: f64| {
            let n = (side / cell_m).ceil();
            if n.is_finite() && n >= 1.0 {
                n as usize
            } else {
                0
            }
        };
        let (width, height) = (cells(size.x), cells(size.y));
        Self {
            origin,
            inv_cell_m: 1.0 / cell_m,
            width,
            height,
            counts: vec![0; width * height],
        }
    }

    /// Index of the cell holding `p`, or `None` off the grid (or NaN).
    pub(super) fn cell(&self, p: Point2<f64>) -> Option<usize> {
        let u = (p.x - self.origin.x) * self.inv_cell_m;
        let v = (p.y - self.origin.y) * self.inv_cell_m;
        // Written as "inside" so NaN fails; truncation is the floor for u, v ≥ 0.
        if u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64 {
            Some(v as usize * self.width + u as usize)
        } else {
            None
        }
    }

    /// Visits of the cell holding `p` (0 off the grid).
    pub(super) fn count(&self, p: Point2<f64>) -> u16 {
        self.cell(p).map_or(0, |i| self.counts[i])
    }

    /// Adds one visit to the cell holding `p` (saturating).
    pub(super) fn visit(&mut self, p: Point2<f64>) {
        if let Some(i) = self.cell(p) {
            self.counts[i] = self.counts[i].saturating_add(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_per_cell_and_nothing_off_the_grid() {
        let mut g = VisitGrid::new(Point2::new(-1.0, 0.0), Vector2::new(2.0, 1.0), 0.5);
        g.visit(Point2::new(-0.9, 0.1));
        g.visit(Point2::new(-0.6, 0.4));
        g.visit(Point2::new(0.9, 0.9));
        g.visit(Point2::new(5.0, 0.5));
        assert_eq!(g.count(Point2::new(-0.75, 0.25)), 2);
        assert_eq!(g.count(Point2::new(0.75, 0.75)), 1);
        assert_eq!(g.count(Point2::new(0.25, 0.25)), 0);
        assert_eq!(g.count(Point2::new(f64::NAN, 0.25)), 0);
        let e = VisitGrid::empty();
        assert_eq!(e.count(Point2::new(0.0, 0.0)), 0);
    }
}
