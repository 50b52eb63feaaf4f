//! The one collision model every planner shares: one grid, one robot-radius inflation, one
//! segment test.
//!
//! A point is in collision when it is off the map or in an **inflated** cell: a cell whose centre
//! is within `robot_radius_m` of the centre of a blocked cell (or of the ring of cells just
//! outside the map). With radius 0 the inflated grid is the grid itself, as Moving AI assumes. A
//! segment is free when every cell it passes through is free: an exact traversal of the inflated
//! grid ([`OccupancyGrid::cast_ray`]), not samples. (Samples every 0.25 cell, as before issue 12,
//! let a segment clip the corner of an inflated cell between two of them; the property tests
//! found one.)

use nalgebra::Point2;
use vtolflock_common::map::{Cell, DistanceField, OccupancyGrid};

use crate::problem::{PlanError, Problem};

/// Parameters of the collision model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckerParams {
    /// Robot radius, m: obstacles are inflated by it. Default 0.0 (point robot, Moving AI rules).
    pub robot_radius_m: f64,
}

impl Default for CheckerParams {
    fn default() -> Self {
        Self {
            robot_radius_m: 0.0,
        }
    }
}

/// Why a checker could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckerError {
    /// The inflated grid could not be built (it has the grid's own size: not in practice).
    #[error("inflated grid: {0}")]
    Grid(String),
    /// A parameter is out of range.
    #[error("checker parameter `{field}` must be {rule}, got {value}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// The rule.
        rule: &'static str,
        /// Value received.
        value: f64,
    },
}

/// The shared collision model: the grid, its inflation and a clearance field.
#[derive(Debug, Clone)]
pub struct CollisionChecker {
    grid: OccupancyGrid,
    params: CheckerParams,
    /// The inflated grid: the grid's geometry, the inflated cells blocked.
    inflated: OccupancyGrid,
    /// Distance from each cell centre to the nearest blocked cell centre (or off-map ring), cells.
    field: DistanceField,
    /// `robot_radius_m` in cells.
    radius_cells: f64,
}

impl CollisionChecker {
    /// Builds the inflation and the clearance field (an exact Euclidean distance transform).
    ///
    /// # Errors
    /// [`CheckerError`] if the radius is negative or the step is not in (0, 1].
    pub fn new(grid: OccupancyGrid, params: CheckerParams) -> Result<Self, CheckerError> {
        let r = params.robot_radius_m;
        if !(r >= 0.0 && r.is_finite()) {
            return Err(CheckerError::BadParameter {
                field: "robot_radius_m",
                rule: "inside [0, ∞)",
                value: r,
            });
        }
        let field = DistanceField::new(&grid);
        let radius_cells = r / grid.resolution_m();
        let flags = field
            .as_slice()
            .iter()
            .map(|&d| d <= radius_cells)
            .collect();
        let inflated = OccupancyGrid::new(grid.width(), grid.height(), grid.resolution_m(), flags)
            .map_err(|e| CheckerError::Grid(e.to_string()))?
            .with_origin(grid.origin_m());
        Ok(Self {
            grid,
            params,
            inflated,
            field,
            radius_cells,
        })
    }

    /// The grid (not inflated).
    #[must_use]
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> &CheckerParams {
        &self.params
    }

    /// Inflated blocked flags, row-major (index `y · width + x`, row 0 at the top).
    #[must_use]
    pub fn inflated(&self) -> &[bool] {
        self.inflated.blocked_flags()
    }

    /// True when the cell is on the map and not inflated.
    #[must_use]
    pub fn cell_free(&self, cell: Cell) -> bool {
        self.inflated.is_free(cell)
    }

    /// True when the world point is on the map and in a cell that is not inflated.
    #[must_use]
    pub fn point_free(&self, p: Point2<f64>) -> bool {
        self.grid.cell_at(p).is_some_and(|c| self.cell_free(c))
    }

    /// The grid's distance field (the inflation's, and the skipping laser's).
    #[must_use]
    pub fn distance_field(&self) -> &DistanceField {
        &self.field
    }

    /// True when the segment `a → b` passes through free cells only (see the module docs).
    ///
    /// Short segments far from obstacles are answered from `a`'s cell alone, with the same
    /// answer: every cell the segment passes through has its centre within `|b − a| / r + √2`
    /// cells of that of `a`'s cell, and the distance field is 1-Lipschitz over cell centres, so
    /// when `D(a) − |b − a| / r − √2` exceeds the radius (in cells) none can be inflated or off
    /// the map.
    ///
    /// The same answer either way round: the ray is always cast from the endpoint that sorts
    /// first by (x, y), since a ray through a cell corner picks its next cell by direction (a
    /// 45° segment between two cell centres was free one way and blocked the other, and PRM
    /// kept an edge its own path check then refused).
    #[must_use]
    pub fn segment_free(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        let (a, b) = if (a.x, a.y) <= (b.x, b.y) {
            (a, b)
        } else {
            (b, a)
        };
        let r = self.grid.resolution_m();
        let len = (b - a).norm();
        if !len.is_finite() {
            return false;
        }
        if let Some(c) = self.grid.cell_at(a) {
            let margin = self.field.cells_at(c) - len / r - std::f64::consts::SQRT_2;
            if margin > self.radius_cells + 1e-9 {
                return true;
            }
        }
        if !(self.point_free(a) && self.point_free(b)) {
            return false;
        }
        len == 0.0 || self.inflated.cast_ray(a, (b - a) / len, len).is_none()
    }

    /// Index of the first segment of `path` that is not free, or `None` if the whole path is.
    /// A single point is checked as a point.
    #[must_use]
    pub fn first_collision(&self, path: &[Point2<f64>]) -> Option<usize> {
        if let [p] = path {
            return (!self.point_free(*p)).then_some(0);
        }
        path.windows(2).position(|w| !self.segment_free(w[0], w[1]))
    }

    /// Distance from the point's cell centre to the nearest obstacle cell centre, m (0 off-map).
    #[must_use]
    pub fn clearance_m(&self, p: Point2<f64>) -> f64 {
        self.grid
            .cell_at(p)
            .map_or(0.0, |c| self.field.cells_at(c) * self.grid.resolution_m())
    }

    /// Clearance of an on-map cell, in cells.
    #[must_use]
    pub fn clearance_cells(&self, cell: Cell) -> f64 {
        self.field.cells_at(cell)
    }

    /// Checks a query: start and goal on the map and free.
    ///
    /// # Errors
    /// [`PlanError::StartOffMap`], [`PlanError::StartBlocked`], [`PlanError::GoalOffMap`] or
    /// [`PlanError::GoalBlocked`].
    pub fn validate(&self, problem: &Problem) -> Result<(), PlanError> {
        let (s, g) = (problem.start, problem.goal);
        if self.grid.cell_at(s).is_none() {
            return Err(PlanError::StartOffMap { x: s.x, y: s.y });
        }
        if !self.point_free(s) {
            return Err(PlanError::StartBlocked { x: s.x, y: s.y });
        }
        if self.grid.cell_at(g).is_none() {
            return Err(PlanError::GoalOffMap { x: g.x, y: g.y });
        }
        if !self.point_free(g) {
            return Err(PlanError::GoalBlocked { x: g.x, y: g.y });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inflation_and_segments() {
        // 20×20 of 0.1 m; one blocked cell at (10, 10).
        let g = OccupancyGrid::from_fn(20, 20, 0.1, |c| c == Cell::new(10, 10)).unwrap();
        let p0 = CollisionChecker::new(g.clone(), CheckerParams::default()).unwrap();
        assert!(p0.cell_free(Cell::new(11, 10)));
        assert!(!p0.cell_free(Cell::new(10, 10)));
        let p = CheckerParams {
            robot_radius_m: 0.2,
        };
        let c = CollisionChecker::new(g.clone(), p).unwrap();
        assert!(
            !c.cell_free(Cell::new(12, 10)),
            "2 cells away = 0.2 m: inflated"
        );
        assert!(c.cell_free(Cell::new(12, 12)), "2√2 cells away: free");
        assert!(
            !c.cell_free(Cell::new(0, 5)),
            "next to the map edge: inflated"
        );
        let centre = g.cell_center(Cell::new(10, 10));
        let left = centre + nalgebra::Vector2::new(-0.5, 0.0);
        let right = centre + nalgebra::Vector2::new(0.5, 0.0);
        assert!(!p0.segment_free(left, right));
        let above = nalgebra::Vector2::new(0.0, 0.1);
        assert!(p0.segment_free(left + above, right + above));
        assert_eq!(
            p0.first_collision(&[left + above, right + above, right, left]),
            Some(2)
        );
        assert!(!p0.point_free(Point2::new(-0.01, 0.5)));
    }

    #[test]
    fn a_segment_that_clips_a_corner_between_samples_is_not_free() {
        // 5 × 5 cells of 1 m, one blocked: the square [2, 3] × [2, 3]. The segment cuts 7 cm deep
        // across its lower-right corner; samples 0.25 m apart all missed it.
        let g = OccupancyGrid::from_fn(5, 5, 1.0, |c| c == Cell::new(2, 2)).unwrap();
        let c = CollisionChecker::new(g, CheckerParams::default()).unwrap();
        let (a, b) = (Point2::new(2.04, 1.05), Point2::new(3.82, 3.09));
        assert!(!c.segment_free(a, b));
        assert!(!c.segment_free(b, a));
        let n = ((b - a).norm() / 0.25).ceil() as usize;
        assert!((0..=n).all(|i| c.point_free(a + (b - a) * (i as f64 / n as f64))));
        // Shifted 0.2 m right, it passes the corner.
        let right = nalgebra::Vector2::new(0.2, 0.0);
        assert!(c.segment_free(a + right, b + right));
    }

    #[test]
    fn rejects_bad_parameters() {
        let g = OccupancyGrid::new(2, 2, 1.0, vec![false; 4]).unwrap();
        for p in [
            CheckerParams {
                robot_radius_m: -1.0,
            },
            CheckerParams {
                robot_radius_m: f64::NAN,
            },
        ] {
            assert!(CollisionChecker::new(g.clone(), p).is_err());
        }
    }
}
