//! The occupancy grid, its coordinates and an exact ray cast.

use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// A cell index. `x` is the column (0 = left), `y` is the row with **0 at the top** (Moving AI
/// and image convention). See the module docs of [`crate::map`] for the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cell {
    /// Column, 0 = left.
    pub x: usize,
    /// Row, 0 = top.
    pub y: usize,
}

impl Cell {
    /// The cell at column `x`, row `y` (row 0 at the top).
    #[must_use]
    pub const fn new(x: usize, y: usize) -> Self {
        Self { x, y }
    }
}

/// Why a grid could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// Width or height is zero.
    #[error("grid size {width}×{height} has a zero side")]
    EmptySize {
        /// Requested width in cells.
        width: usize,
        /// Requested height in cells.
        height: usize,
    },
    /// The cell vector does not hold `width · height` entries.
    #[error("grid {width}×{height} needs {expected} cells, got {found}")]
    CellCount {
        /// Width in cells.
        width: usize,
        /// Height in cells.
        height: usize,
        /// `width · height`.
        expected: usize,
        /// Length of the vector given.
        found: usize,
    },
    /// The resolution is not a finite positive number.
    #[error("resolution_m must be inside (0, ∞), got {resolution_m}")]
    Resolution {
        /// The value received.
        resolution_m: f64,
    },
}

/// A 2-D occupancy grid: each cell is free or blocked, row 0 at the top, placed in the world
/// (x right, y up, metres) by a resolution and the world position of its bottom-left corner.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    width: usize,
    height: usize,
    resolution_m: f64,
    origin_m: Point2<f64>,
    blocked: Vec<bool>,
}

impl OccupancyGrid {
    /// A grid from row-major `blocked` flags (index `y · width + x`, row 0 at the top), with its
    /// bottom-left corner at the world origin.
    ///
    /// # Errors
    /// [`GridError`] if a side is zero, the vector has the wrong length or the resolution is not
    /// finite and positive.
    pub fn new(
        width: usize,
        height: usize,
        resolution_m: f64,
        blocked: Vec<bool>,
    ) -> Result<Self, GridError> {
        if width == 0 || height == 0 {
            return Err(GridError::EmptySize { width, height });
        }
        let expected = width * height;
        if blocked.len() != expected {
            return Err(GridError::CellCount {
                width,
                height,
                expected,
                found: blocked.len(),
            });
        }
        // Written as "inside" so NaN fails.
        if !(resolution_m > 0.0 && resolution_m.is_finite()) {
            return Err(GridError::Resolution { resolution_m });
        }
        Ok(Self {
            width,
            height,
            resolution_m,
            origin_m: Point2::origin(),
            blocked,
        })
    }

    /// A grid whose cell `c` is blocked when `is_blocked(c)` is true.
    ///
    /// # Errors
    /// As [`OccupancyGrid::new`].
    pub fn from_fn(
        width: usize,
        height: usize,
        resolution_m: f64,
        mut is_blocked: impl FnMut(Cell) -> bool,
    ) -> Result<Self, GridError> {
        let mut blocked = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                blocked.push(is_blocked(Cell::new(x, y)));
            }
        }
        Self::new(width, height, resolution_m, blocked)
    }

    /// The same grid with its bottom-left corner moved to `origin_m` (world, metres).
    #[must_use]
    pub fn with_origin(mut self, origin_m: Point2<f64>) -> Self {
        self.origin_m = origin_m;
        self
    }

    /// Width in cells (number of columns).
    #[must_use]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in cells (number of rows).
    #[must_use]
    pub fn height(&self) -> usize {
        self.height
    }

    /// Side of one square cell, metres.
    #[must_use]
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }

    /// World position of the map's bottom-left corner, metres.
    #[must_use]
    pub fn origin_m(&self) -> Point2<f64> {
        self.origin_m
    }

    /// World size of the map, metres (width, height).
    #[must_use]
    pub fn size_m(&self) -> Vector2<f64> {
        Vector2::new(
            self.width as f64 * self.resolution_m,
            self.height as f64 * self.resolution_m,
        )
    }

    /// Number of cells.
    #[must_use]
    pub fn len(&self) -> usize {
        self.blocked.len()
    }

    /// Always false: a grid has at least one cell.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.blocked.is_empty()
    }

    /// Row-major index `y · width + x` of an on-map cell.
    #[must_use]
    pub fn index(&self, cell: Cell) -> usize {
        cell.y * self.width + cell.x
    }

    /// The cell at a row-major index.
    #[must_use]
    pub fn cell_of_index(&self, index: usize) -> Cell {
        Cell::new(index % self.width, index / self.width)
    }

    /// True when the cell lies on the map.
    #[must_use]
    pub fn contains(&self, cell: Cell) -> bool {
        cell.x < self.width && cell.y < self.height
    }

    /// True when the cell is blocked or off the map.
    #[must_use]
    pub fn is_blocked(&self, cell: Cell) -> bool {
        !self.contains(cell) || self.blocked[self.index(cell)]
    }

    /// True when the cell is on the map and free.
    #[must_use]
    pub fn is_free(&self, cell: Cell) -> bool {
        !self.is_blocked(cell)
    }

    /// The row-major blocked flags (index `y · width + x`, row 0 at the top).
    #[must_use]
    pub fn blocked_flags(&self) -> &[bool] {
        &self.blocked
    }

    /// World position of a cell's centre, metres (row index flipped: row 0 is the top).
    #[must_use]
    pub fn cell_center(&self, cell: Cell) -> Point2<f64> {
        let r = self.resolution_m;
        Point2::new(
            self.origin_m.x + (cell.x as f64 + 0.5) * r,
            self.origin_m.y + ((self.height - 1 - cell.y) as f64 + 0.5) * r,
        )
    }

    /// The cell holding a world point, or `None` off the map. A point on a shared edge belongs to
    /// the cell on its right (x) and above it (y).
    #[must_use]
    pub fn cell_at(&self, p: Point2<f64>) -> Option<Cell> {
        let (col, row_up) = self.column_and_row_up(p)?;
        let (col, row_up) = (usize::try_from(col).ok()?, usize::try_from(row_up).ok()?);
        if col >= self.width || row_up >= self.height {
            return None;
        }
        Some(Cell::new(col, self.height - 1 - row_up))
    }

    /// True when the world point is off the map or inside a blocked cell.
    #[must_use]
    pub fn is_blocked_at(&self, p: Point2<f64>) -> bool {
        self.cell_at(p).is_none_or(|c| self.is_blocked(c))
    }

    /// Integer column and row counted from the bottom, possibly off the map; `None` for NaN.
    fn column_and_row_up(&self, p: Point2<f64>) -> Option<(i64, i64)> {
        let u = (p.x - self.origin_m.x) / self.resolution_m;
        let v = (p.y - self.origin_m.y) / self.resolution_m;
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        // Saturating; anything this far out is off the map either way.
        Some((floor_i64(u), floor_i64(v)))
    }

    /// Blocked test on (column, row counted from the bottom), off-map = blocked.
    fn blocked_up(&self, col: i64, row_up: i64) -> bool {
        if col < 0 || row_up < 0 || col >= self.width as i64 || row_up >= self.height as i64 {
            return true;
        }
        let y = self.height - 1 - row_up as usize;
        self.blocked[y * self.width + col as usize]
    }

    /// Casts the ray `origin + dir·t`, `t ≥ 0`, and returns the smallest `t ≤ max_toi` at which it
    /// enters a blocked cell or leaves the map, or `None` for a miss. `t` is in units of `|dir|`:
    /// pass a unit `dir` to get metres. An origin inside a blocked cell or off the map gives
    /// `Some(0.0)`.
    ///
    /// This is an exact grid traversal (Amanatides & Woo 1987): every cell the ray passes through
    /// is visited in order, and each crossing `t` is computed from the cell boundary directly, so
    /// the result equals the analytic distance to rounding.
    ///
    /// ```
    /// use nalgebra::{Point2, Vector2};
    /// use vtolflock_common::map::{Cell, OccupancyGrid};
    /// // 10×1 corridor of 1 m cells, the last column blocked (it starts at x = 9 m).
    /// let g = OccupancyGrid::from_fn(10, 1, 1.0, |c: Cell| c.x == 9).unwrap();
    /// let t = g.cast_ray(Point2::new(2.5, 0.5), Vector2::new(1.0, 0.0), 100.0);
    /// assert_eq!(t, Some(6.5));
    /// assert_eq!(g.cast_ray(Point2::new(2.5, 0.5), Vector2::new(1.0, 0.0), 6.0), None);
    /// ```
    #[must_use]
    pub fn cast_ray(&self, origin: Point2<f64>, dir: Vector2<f64>, max_toi: f64) -> Option<f64> {
        self.cast_ray_after(origin, dir, max_toi, 0.0)
    }

    /// [`OccupancyGrid::cast_ray`] with the traversal started at `t_start` instead of 0, for a
    /// caller that already knows the ray meets no blocked cell before `t_start` (the skipping
    /// laser, [`super::laser::scan_skipping`]). The traversal is resumed in exactly the state
    /// the full one reaches at `t_start` (every boundary crossing before `t_start` taken, each
    /// crossing computed by the same formula), so, when that promise holds, the answer is the
    /// same as `cast_ray`'s, bit for bit. An origin inside a blocked cell or off the map still
    /// gives `Some(0.0)`.
    #[must_use]
    pub fn cast_ray_after(
        &self,
        origin: Point2<f64>,
        dir: Vector2<f64>,
        max_toi: f64,
        t_start: f64,
    ) -> Option<f64> {
        let Some((col0, row0)) = self.column_and_row_up(origin) else {
            return Some(0.0);
        };
        if self.blocked_up(col0, row0) {
            return Some(0.0);
        }
        let r = self.resolution_m;
        let (ox, oy) = (self.origin_m.x, self.origin_m.y);
        // Parameter t at which the ray crosses the next vertical (x) / horizontal (y) boundary.
        let next_x = |col: i64| -> f64 {
            if dir.x > 0.0 {
                (ox + (col + 1) as f64 * r - origin.x) / dir.x
            } else if dir.x < 0.0 {
                (ox + col as f64 * r - origin.x) / dir.x
            } else {
                f64::INFINITY
            }
        };
        let next_y = |row_up: i64| -> f64 {
            if dir.y > 0.0 {
                (oy + (row_up + 1) as f64 * r - origin.y) / dir.y
            } else if dir.y < 0.0 {
                (oy + row_up as f64 * r - origin.y) / dir.y
            } else {
                f64::INFINITY
            }
        };
        let step_x: i64 = if dir.x > 0.0 { 1 } else { -1 };
        let step_y: i64 = if dir.y > 0.0 { 1 } else { -1 };
        let (mut col, mut row_up) = (col0, row0);
        if t_start > 0.0 && t_start.is_finite() {
            // Crossings come in non-decreasing t (each formula is monotone in its index), so the
            // crossings before t_start are a prefix of the full traversal: count them per axis.
            let at = origin + dir * t_start;
            if let Some((c, r_up)) = self.column_and_row_up(at) {
                col = resume_index(c, col0, step_x, dir.x != 0.0, &next_x, t_start);
                row_up = resume_index(r_up, row0, step_y, dir.y != 0.0, &next_y, t_start);
            }
        }
        let mut t_x = next_x(col);
        let mut t_y = next_y(row_up);
        loop {
            let t = if t_x < t_y {
                col += step_x;
                let t = t_x;
                t_x = next_x(col);
                t
            } else {
                if !t_y.is_finite() {
                    // dir is zero (or NaN): the ray never leaves its cell.
                    return None;
                }
                row_up += step_y;
                let t = t_y;
                t_y = next_y(row_up);
                t
            };
            // A NaN t or max_toi ends the cast as a miss.
            if t.partial_cmp(&max_toi)
                .is_none_or(std::cmp::Ordering::is_gt)
            {
                return None;
            }
            if self.blocked_up(col, row_up) {
                return Some(t.max(0.0));
            }
        }
    }
}

/// `⌊x⌋` for a finite `x`, saturating at the `i64` range: the same as `x.floor() as i64`,
/// without the library call that `floor` is on the baseline x86-64 target (no SSE4.1).
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// The index (column, or row from the bottom) a traversal along one axis has reached once it has
/// taken every crossing `next(i) < t`, starting at `start` and stepping by `step`; `guess` is the
/// index of the point at `t`, which rounding may put one off.
fn resume_index(
    guess: i64,
    start: i64,
    step: i64,
    moves: bool,
    next: &impl Fn(i64) -> f64,
    t: f64,
) -> i64 {
    if !moves {
        return start;
    }
    let mut i = if (guess - start) * step < 0 {
        start
    } else {
        guess
    };
    while next(i) < t {
        i += step;
    }
    while i != start && next(i - step) >= t {
        i -= step;
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    fn room() -> OccupancyGrid {
        // 8×6 cells of 0.5 m; a one-cell border wall.
        OccupancyGrid::from_fn(8, 6, 0.5, |c| c.x == 0 || c.y == 0 || c.x == 7 || c.y == 5).unwrap()
    }

    #[test]
    fn row_zero_is_the_top() {
        let g = room();
        assert_eq!(g.cell_center(Cell::new(0, 0)), Point2::new(0.25, 2.75));
        assert_eq!(g.cell_center(Cell::new(7, 5)), Point2::new(3.75, 0.25));
        assert_eq!(g.cell_at(Point2::new(0.1, 2.9)), Some(Cell::new(0, 0)));
        assert_eq!(g.cell_at(Point2::new(3.9, 0.1)), Some(Cell::new(7, 5)));
        assert_eq!(g.cell_at(Point2::new(-0.1, 1.0)), None);
        assert_eq!(g.cell_at(Point2::new(1.0, 3.0)), None);
        assert_eq!(g.cell_at(Point2::new(f64::NAN, 1.0)), None);
    }

    #[test]
    fn floor_matches_the_library_floor() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999,
            -2.999_999,
            1e300,
            -1e300,
            9.3e18,
            -9.3e18,
            4503599627370497.0,
            -4503599627370497.5,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn centre_round_trips_for_every_cell() {
        let g = room().with_origin(Point2::new(-3.0, 7.0));
        for i in 0..g.len() {
            let c = g.cell_of_index(i);
            assert_eq!(g.cell_at(g.cell_center(c)), Some(c));
        }
    }

    #[test]
    fn rejects_bad_sizes_and_resolution() {
        assert!(matches!(
            OccupancyGrid::new(0, 3, 1.0, vec![]),
            Err(GridError::EmptySize { .. })
        ));
        assert!(matches!(
            OccupancyGrid::new(2, 2, 1.0, vec![false; 3]),
            Err(GridError::CellCount {
                expected: 4,
                found: 3,
                ..
            })
        ));
        assert!(matches!(
            OccupancyGrid::new(2, 2, f64::NAN, vec![false; 4]),
            Err(GridError::Resolution { .. })
        ));
    }

    #[test]
    fn ray_hits_walls_at_hand_computed_distances() {
        let g = room();
        let o = Point2::new(1.25, 1.25);
        // Inner faces: x = 0.5 and x = 3.5, y = 0.5 and y = 2.5.
        assert_eq!(g.cast_ray(o, Vector2::new(1.0, 0.0), 10.0), Some(2.25));
        assert_eq!(g.cast_ray(o, Vector2::new(-1.0, 0.0), 10.0), Some(0.75));
        assert_eq!(g.cast_ray(o, Vector2::new(0.0, 1.0), 10.0), Some(1.25));
        assert_eq!(g.cast_ray(o, Vector2::new(0.0, -1.0), 10.0), Some(0.75));
        // 30° up: hits x = 3.5 at y = 1.25 + 2.25·tan 30° = 2.549 > 2.5, so the top face first:
        // t = 1.25 / sin 30° = 2.5.
        let (s, c) = 30f64.to_radians().sin_cos();
        let t = g.cast_ray(o, Vector2::new(c, s), 10.0).unwrap();
        assert!((t - 2.5).abs() < 1e-12, "{t}");
        // 20° up: x = 3.5 at t = 2.25 / cos 20°.
        let (s, c) = 20f64.to_radians().sin_cos();
        let t = g.cast_ray(o, Vector2::new(c, s), 10.0).unwrap();
        assert!((t - 2.25 / c).abs() < 1e-12, "{t}");
    }

    #[test]
    fn ray_misses_beyond_max_and_starts_blocked() {
        let g = room();
        let o = Point2::new(1.25, 1.25);
        assert_eq!(g.cast_ray(o, Vector2::new(1.0, 0.0), 2.0), None);
        assert_eq!(g.cast_ray(o, Vector2::new(1.0, 0.0), 2.25), Some(2.25));
        assert_eq!(
            g.cast_ray(Point2::new(0.1, 0.1), Vector2::new(1.0, 0.0), 2.0),
            Some(0.0)
        );
        assert_eq!(
            g.cast_ray(Point2::new(-1.0, 0.1), Vector2::new(1.0, 0.0), 2.0),
            Some(0.0)
        );
        assert_eq!(g.cast_ray(o, Vector2::zeros(), 2.0), None);
    }

    #[test]
    fn ray_leaving_an_open_map_hits_its_edge() {
        let g = OccupancyGrid::new(4, 4, 1.0, vec![false; 16]).unwrap();
        assert_eq!(
            g.cast_ray(Point2::new(1.5, 2.0), Vector2::new(0.0, -1.0), 9.0),
            Some(2.0)
        );
    }
}
