//! The distance field of a grid: for every cell, the Euclidean distance from its centre to the
//! centre of the nearest blocked cell, in cells, with the ring of cells just outside the map
//! counted as blocked (the map's edge is a wall).
//!
//! Built once per map by Felzenszwalb & Huttenlocher's separable lower envelope
//! ([`super::clearance::edt_1d`]), O(width · height). Two users share it:
//! - the planners' collision checker inflates obstacles by the robot radius with it;
//! - the skipping laser ([`super::laser::scan_skipping`]) jumps over empty space with
//!   [`DistanceField::free_radius_m`], a lower bound on the distance to any blocked square.

use nalgebra::Point2;

use super::clearance::edt_1d;
use super::grid::{Cell, OccupancyGrid};

/// Centre-to-centre distances to the nearest blocked cell; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceField {
    width: usize,
    height: usize,
    resolution_m: f64,
    origin_m: Point2<f64>,
    /// Row-major like the grid (row 0 at the top), cells; 0 on blocked cells.
    cells: Vec<f64>,
    /// `⌊D − √2⌋` clamped to [0, 255] per cell: the free radius in whole cells, one byte each,
    /// so that the laser's lookups stay in cache (a 512 × 512 map is 256 KiB, not 2 MiB).
    free_cells: Vec<u8>,
    /// 1 / resolution, 1/m.
    inv_resolution: f64,
}

impl DistanceField {
    /// The exact field of `grid`.
    #[must_use]
    pub fn new(grid: &OccupancyGrid) -> Self {
        // Padded by one ring of blocked cells.
        let (w, h) = (grid.width() + 2, grid.height() + 2);
        const FAR: f64 = 1e20;
        let mut f = vec![FAR; w * h];
        for y in 0..h {
            for x in 0..w {
                let border = x == 0 || y == 0 || x == w - 1 || y == h - 1;
                if border || grid.is_blocked(Cell::new(x - 1, y - 1)) {
                    f[y * w + x] = 0.0;
                }
            }
        }
        let n = w.max(h);
        let (mut line, mut out) = (vec![0.0; n], vec![0.0; n]);
        let (mut v, mut z, mut arg) = (vec![0usize; n], vec![0.0; n + 1], vec![0usize; n]);
        // Columns, then rows.
        for x in 0..w {
            for y in 0..h {
                line[y] = f[y * w + x];
            }
            edt_1d(&line[..h], &mut out[..h], &mut arg[..h], &mut v, &mut z);
            for y in 0..h {
                f[y * w + x] = out[y];
            }
        }
        for y in 0..h {
            line[..w].copy_from_slice(&f[y * w..(y + 1) * w]);
            edt_1d(&line[..w], &mut out[..w], &mut arg[..w], &mut v, &mut z);
            f[y * w..(y + 1) * w].copy_from_slice(&out[..w]);
        }
        let mut cells = Vec::with_capacity(grid.len());
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                cells.push(f[y * w + x].sqrt());
            }
        }
        let free_cells = cells
            .iter()
            .map(|&d| (d - std::f64::consts::SQRT_2).floor().clamp(0.0, 255.0) as u8)
            .collect();
        Self {
            width: grid.width(),
            height: grid.height(),
            resolution_m: grid.resolution_m(),
            origin_m: grid.origin_m(),
            cells,
            free_cells,
            inv_resolution: 1.0 / grid.resolution_m(),
        }
    }

    /// Distance from the centre of an on-map cell to the nearest blocked centre, cells; 0 off
    /// the map.
    #[must_use]
    pub fn cells_at(&self, cell: Cell) -> f64 {
        if cell.x < self.width && cell.y < self.height {
            self.cells[cell.y * self.width + cell.x]
        } else {
            0.0
        }
    }

    /// Every cell's distance, row-major (index `y · width + x`, row 0 at the top), cells.
    #[must_use]
    pub fn as_slice(&self) -> &[f64] {
        &self.cells
    }

    /// A lower bound on the distance from `p` to every blocked square and to everything off the
    /// map, m, in whole cells; 0 when there is none to give (off the map, NaN, or next to an
    /// obstacle).
    ///
    /// For `p` in cell `c` with field value `D`: `p` is within `r/√2` of the centre of `c`, and a
    /// blocked square within `r/√2` of its own centre, so every blocked square is at least
    /// `(D − √2) r` from `p`; this returns `⌊D − √2⌋ r` (at most 255 cells). Off-map points lie
    /// beyond the ring, which counts as blocked.
    #[must_use]
    #[inline]
    pub fn free_radius_m(&self, p: Point2<f64>) -> f64 {
        let u = (p.x - self.origin_m.x) * self.inv_resolution;
        let v = (p.y - self.origin_m.y) * self.inv_resolution;
        // Written as "inside" so NaN gives 0; truncation is the floor for u, v ≥ 0. A grid
        // side fits an i32 (its cells fit memory), whose saturating cast is the cheaper one.
        if !(u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64) {
            return 0.0;
        }
        let (x, y) = (u as i32 as usize, self.height - 1 - v as i32 as usize);
        f64::from(self.free_cells[y * self.width + x]) * self.resolution_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force() {
        let g = OccupancyGrid::from_fn(13, 9, 1.0, |c| {
            (c.x * 7 + c.y * 3) % 11 == 0 || (c.x == 6 && c.y > 2)
        })
        .unwrap();
        let d = DistanceField::new(&g);
        for y in 0..9i64 {
            for x in 0..13i64 {
                let mut best = f64::INFINITY;
                for yy in -1..=9i64 {
                    for xx in -1..=13i64 {
                        let off = xx < 0 || yy < 0 || xx >= 13 || yy >= 9;
                        if off || g.is_blocked(Cell::new(xx as usize, yy as usize)) {
                            let dd = (((xx - x).pow(2) + (yy - y).pow(2)) as f64).sqrt();
                            best = best.min(dd);
                        }
                    }
                }
                let got = d.cells_at(Cell::new(x as usize, y as usize));
                assert!((got - best).abs() < 1e-12, "({x},{y}): {got} vs {best}");
            }
        }
    }

    #[test]
    fn free_radius_is_a_lower_bound() {
        // 20 × 20 of 0.5 m, one blocked cell at (10, 10): its square is [5, 5.5] × [4.5, 5].
        let g = OccupancyGrid::from_fn(20, 20, 0.5, |c| c == Cell::new(10, 10)).unwrap();
        let d = DistanceField::new(&g);
        for i in 0..200 {
            let p = Point2::new(0.05 * i as f64, 2.0 + 0.03 * i as f64);
            let gap = |q: f64, lo: f64| (lo - q).max(q - (lo + 0.5)).max(0.0);
            let to_square = gap(p.x, 5.0).hypot(gap(p.y, 4.5));
            let to_edge = p.x.min(p.y).min(10.0 - p.x).min(10.0 - p.y).max(0.0);
            let exact = to_square.min(to_edge);
            assert!(d.free_radius_m(p) <= exact + 1e-12, "{p}");
        }
        assert_eq!(d.free_radius_m(Point2::new(-1.0, 1.0)), 0.0);
        assert_eq!(d.free_radius_m(Point2::new(f64::NAN, 1.0)), 0.0);
    }
}
