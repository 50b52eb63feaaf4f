//! Clearance: the Euclidean distance from a world point to the nearest blocked cell.
//!
//! # What is computed
//! Blocked cells are closed squares of side `r` (the resolution); the ring of cells just outside
//! the map counts as blocked, as in [`OccupancyGrid::is_blocked`], so the map's edge is a wall.
//!
//! 1. **Build** ([`ClearanceMap::new`], once): an exact Euclidean *feature* transform over cell
//!    centres (Felzenszwalb & Huttenlocher's separable lower envelope, O(width · height), on the
//!    grid padded by that ring): for every cell `c`, the blocked cell `b(c)` whose centre is
//!    nearest to the centre of `c` (ties: the lowest row, then the lowest column, of the padded
//!    grid, so the result is deterministic).
//! 2. **Query** ([`ClearanceMap::clearance_m`]): for `p` in cell `c`, an upper bound `U` = the
//!    exact distance from `p` to the nearest of the squares `b(c')`, `c'` in the 3 × 3 block
//!    around `c`. Every blocked centre is at least `D_c = |centre(c) − centre(b(c))|` from
//!    `centre(c)`, hence at least `D_c − |p − centre(c)|` from `p`; and a square nearer than `U`
//!    has its centre within `U + r/√2` of `p`. So the blocked cells whose centres lie in that
//!    annulus are searched, and the answer is the exact distance from `p` to the nearest blocked
//!    square. Off the map or inside a blocked cell the answer is 0.
//!
//! # Error bound
//! Exact up to floating-point rounding (the annulus bounds are widened by 1e-9 cells); the test
//! `matches_brute_force_on_random_maps` checks it against a brute force to 1e-12 m. Cost per
//! query: the annulus, whose width is at most `(3/√2 − 1/2) r ≈ 1.6 r`, so O(clearance / r)
//! cells; a few hundred lookups at 5 m clearance on a 0.05 m grid.

use nalgebra::Point2;

use super::grid::{Cell, OccupancyGrid};

/// Distances from world points to the nearest blocked cell of one grid; see the module docs.
#[derive(Debug, Clone)]
pub struct ClearanceMap {
    grid: OccupancyGrid,
    /// Padded width (`grid.width() + 2`).
    padded_width: usize,
    /// For each on-map cell (row-major, row 0 at the top): the padded index `py · padded_width +
    /// px` of the blocked cell whose centre is nearest to the cell's centre.
    feature: Vec<u32>,
}

impl ClearanceMap {
    /// Builds the feature transform of `grid` (copied). O(width · height); a 512 × 512 map takes a
    /// few milliseconds in release.
    #[must_use]
    pub fn new(grid: &OccupancyGrid) -> Self {
        let (w, h) = (grid.width() + 2, grid.height() + 2);
        const FAR: f64 = 1e20;
        // Column pass: for each padded cell, the row of the nearest blocked cell in its column
        // and the squared vertical distance.
        let mut col_sq = vec![FAR; w * h];
        let mut col_row = vec![0u32; w * h];
        let n = w.max(h);
        let mut f = vec![0.0; n];
        let mut out = vec![0.0; n];
        let mut arg = vec![0usize; n];
        let mut v = vec![0usize; n];
        let mut z = vec![0.0; n + 1];
        let blocked = |x: usize, y: usize| {
            x == 0 || y == 0 || x == w - 1 || y == h - 1 || grid.is_blocked(Cell::new(x - 1, y - 1))
        };
        for x in 0..w {
            for (y, fy) in f[..h].iter_mut().enumerate() {
                *fy = if blocked(x, y) { 0.0 } else { FAR };
            }
            edt_1d(&f[..h], &mut out[..h], &mut arg[..h], &mut v, &mut z);
            for y in 0..h {
                col_sq[y * w + x] = out[y];
                col_row[y * w + x] = arg[y] as u32;
            }
        }
        // Row pass: choose the column.
        let mut feature = Vec::with_capacity(grid.len());
        for y in 1..h - 1 {
            edt_1d(
                &col_sq[y * w..(y + 1) * w],
                &mut out[..w],
                &mut arg[..w],
                &mut v,
                &mut z,
            );
            for &px in &arg[1..w - 1] {
                let py = col_row[y * w + px] as usize;
                feature.push((py * w + px) as u32);
            }
        }
        Self {
            grid: grid.clone(),
            padded_width: w,
            feature,
        }
    }

    /// The grid this map was built from.
    #[must_use]
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// Distance from the world point `p` to the nearest blocked cell (a closed square; off the map
    /// counts as blocked), m. 0 inside an obstacle, off the map and for NaN. Exact up to
    /// floating-point rounding; see the module docs.
    #[must_use]
    pub fn clearance_m(&self, p: Point2<f64>) -> f64 {
        let Some(c) = self.grid.cell_at(p) else {
            return 0.0;
        };
        if self.grid.is_blocked(c) {
            return 0.0;
        }
        let r = self.grid.resolution_m();
        let (width, height) = (self.grid.width(), self.grid.height());
        // Upper bound: the squares of the 3 × 3 block's features.
        let mut best = f64::INFINITY;
        let (cx, cy) = (c.x as i64, c.y as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (x, y) = (cx + dx, cy + dy);
                if x < 0 || y < 0 || x >= width as i64 || y >= height as i64 {
                    continue;
                }
                let f = self.feature[y as usize * width + x as usize] as usize;
                best = best.min(self.distance_to_padded_square(p, f));
            }
        }
        // Every blocked centre is at least D_c from c's centre, so at least r_in from p; a square
        // closer than `best` has its centre within best + r/√2 of p. Search that annulus.
        let centre = self.grid.cell_center(c);
        let own = self.feature[self.grid.index(c)] as usize;
        let d_c = (self.padded_center(own) - centre).norm();
        let r_in = ((d_c - (p - centre).norm()) / r - 1e-9).max(0.0);
        let r_out = (best + r * std::f64::consts::FRAC_1_SQRT_2) / r + 1e-9;
        // Padded cell coordinates: cell (px, py) covers [px, px + 1) × [py, py + 1), rows down.
        let o = self.grid.origin_m();
        let q = (p.x - o.x) / r + 1.0;
        let s = height as f64 + 1.0 - (p.y - o.y) / r;
        let (w, h) = (self.padded_width as i64, height as i64 + 2);
        let py_lo = ((s - r_out - 0.5).ceil() as i64).max(0);
        let py_hi = ((s + r_out - 0.5).floor() as i64).min(h - 1);
        for py in py_lo..=py_hi {
            let dy = py as f64 + 0.5 - s;
            let wo2 = r_out * r_out - dy * dy;
            if wo2 < 0.0 {
                continue;
            }
            let wo = wo2.sqrt();
            let lo = ((q - 0.5 - wo).ceil() as i64).max(0);
            let hi = ((q - 0.5 + wo).floor() as i64).min(w - 1);
            // Columns strictly inside the inner disc hold no blocked centre: skip them.
            let (skip_lo, skip_hi) = if r_in * r_in > dy * dy {
                let wi = (r_in * r_in - dy * dy).sqrt();
                (
                    (q - 0.5 - wi).ceil() as i64 + 1,
                    (q - 0.5 + wi).floor() as i64 - 1,
                )
            } else {
                (1, 0)
            };
            let mut px = lo;
            while px <= hi {
                if px == skip_lo && skip_lo <= skip_hi {
                    px = skip_hi + 1;
                    continue;
                }
                if self.padded_blocked(px as usize, py as usize) {
                    let index = py as usize * self.padded_width + px as usize;
                    best = best.min(self.distance_to_padded_square(p, index));
                }
                px += 1;
            }
        }
        best
    }

    /// True for the ring around the map and for blocked grid cells (padded coordinates).
    fn padded_blocked(&self, px: usize, py: usize) -> bool {
        px == 0
            || py == 0
            || px == self.padded_width - 1
            || py == self.grid.height() + 1
            || self.grid.is_blocked(Cell::new(px - 1, py - 1))
    }

    /// World centre of padded cell `index`, m.
    fn padded_center(&self, index: usize) -> Point2<f64> {
        let r = self.grid.resolution_m();
        let o = self.grid.origin_m();
        let (px, py) = (index % self.padded_width, index / self.padded_width);
        Point2::new(
            o.x + (px as f64 - 0.5) * r,
            o.y + (self.grid.height() as f64 - py as f64 + 0.5) * r,
        )
    }

    /// Exact distance from `p` to the square of padded cell `index`, m.
    fn distance_to_padded_square(&self, p: Point2<f64>, index: usize) -> f64 {
        let r = self.grid.resolution_m();
        let o = self.grid.origin_m();
        let (px, py) = (index % self.padded_width, index / self.padded_width);
        // Padded (px, py) is grid cell (px − 1, py − 1); rows counted from the bottom:
        // padded row py has row_up = height − py (the top ring row is py = 0).
        let x0 = o.x + (px as f64 - 1.0) * r;
        let y0 = o.y + (self.grid.height() as f64 - py as f64) * r;
        let gap = |q: f64, lo: f64| (lo - q).max(q - (lo + r)).max(0.0);
        gap(p.x, x0).hypot(gap(p.y, y0))
    }
}

/// 1-D squared distance transform of the sampled function `f` (Felzenszwalb & Huttenlocher 2012):
/// `d[q] = min_p (q − p)² + f[p]`, and `arg[q]` the minimising `p`. `d` and `arg` hold at least
/// `f.len()` entries; `v` and `z` are scratch of at least `f.len()` and `f.len() + 1`. Shared by
/// the clearance map and the planners' collision checker.
pub fn edt_1d(f: &[f64], d: &mut [f64], arg: &mut [usize], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let sq = |q: usize| (q * q) as f64;
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let mut s;
        loop {
            let p = v[k];
            s = ((f[q] + sq(q)) - (f[p] + sq(p))) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
            } else {
                break;
            }
        }
        if s <= z[k] {
            v[0] = q;
            z[0] = f64::NEG_INFINITY;
            z[1] = f64::INFINITY;
            continue;
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    k = 0;
    for q in 0..n {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let dx = q as f64 - p as f64;
        d[q] = dx * dx + f[p];
        arg[q] = p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact distance to the union of blocked squares (and the off-map ring), by brute force.
    fn brute(grid: &OccupancyGrid, p: Point2<f64>) -> f64 {
        if grid.is_blocked_at(p) {
            return 0.0;
        }
        let r = grid.resolution_m();
        let (w, h) = (grid.width() as i64, grid.height() as i64);
        let mut best = f64::INFINITY;
        for y in -1..=h {
            for x in -1..=w {
                let off = x < 0 || y < 0 || x >= w || y >= h;
                if off || grid.is_blocked(Cell::new(x as usize, y as usize)) {
                    let x0 = grid.origin_m().x + x as f64 * r;
                    let y0 = grid.origin_m().y + (h - 1 - y) as f64 * r;
                    let gx = (x0 - p.x).max(p.x - (x0 + r)).max(0.0);
                    let gy = (y0 - p.y).max(p.y - (y0 + r)).max(0.0);
                    best = best.min(gx.hypot(gy));
                }
            }
        }
        best
    }

    #[test]
    fn single_wall_at_known_distance() {
        // 20 × 10 cells of 0.1 m; a wall in column 15 (x ∈ [1.5, 1.6]).
        let g = OccupancyGrid::from_fn(20, 10, 0.1, |c| c.x == 15).unwrap();
        let m = ClearanceMap::new(&g);
        // (1.0, 0.5): 0.5 m to the wall, 0.5 m to the top and bottom edges, 1.0 m to the left.
        assert!((m.clearance_m(Point2::new(1.0, 0.5)) - 0.5).abs() < 1e-12);
        // (1.2, 0.5): wall 0.3 m away is nearest.
        assert!((m.clearance_m(Point2::new(1.2, 0.5)) - 0.3).abs() < 1e-12);
        // (1.45, 0.47): 0.05 m to the wall.
        assert!((m.clearance_m(Point2::new(1.45, 0.47)) - 0.05).abs() < 1e-12);
        // Inside the wall: 0.
        assert_eq!(m.clearance_m(Point2::new(1.55, 0.5)), 0.0);
    }

    #[test]
    fn map_edge_and_off_map() {
        let g = OccupancyGrid::new(10, 10, 0.5, vec![false; 100])
            .unwrap()
            .with_origin(Point2::new(-1.0, 2.0));
        let m = ClearanceMap::new(&g);
        // Map covers x ∈ [−1, 4], y ∈ [2, 7]; (−0.7, 4.0) is 0.3 m from the left edge.
        assert!((m.clearance_m(Point2::new(-0.7, 4.0)) - 0.3).abs() < 1e-12);
        // Centre (1.5, 4.5): 2.5 m from every edge.
        assert!((m.clearance_m(Point2::new(1.5, 4.5)) - 2.5).abs() < 1e-12);
        // Near the corner the distance is to the (nearest) edge, not to the corner point.
        assert!((m.clearance_m(Point2::new(3.9, 6.8)) - 0.1).abs() < 1e-12);
        assert_eq!(m.clearance_m(Point2::new(-1.1, 4.0)), 0.0);
        assert_eq!(m.clearance_m(Point2::new(f64::NAN, 4.0)), 0.0);
    }

    #[test]
    fn corner_of_a_block_is_a_diagonal_distance() {
        // 10 × 10 of 1 m; blocked cell (2, 7) covers x ∈ [2, 3], y ∈ [2, 3].
        let g = OccupancyGrid::from_fn(10, 10, 1.0, |c| c == Cell::new(2, 7)).unwrap();
        let m = ClearanceMap::new(&g);
        // (4, 4) is (1, 1) from the corner (3, 3): √2; every edge is 4 m away or more.
        assert!((m.clearance_m(Point2::new(4.0, 4.0)) - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(m.clearance_m(Point2::new(2.5, 2.5)), 0.0);
    }

    #[test]
    fn matches_brute_force_on_random_maps() {
        // Deterministic LCG; maps of 30 % blocked cells, plus points spread inside cells.
        let mut s: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut worst = 0.0f64;
        for density in [0.02, 0.1, 0.3] {
            let g = OccupancyGrid::from_fn(37, 23, 0.2, |_| next() < density).unwrap();
            let m = ClearanceMap::new(&g);
            for _ in 0..1500 {
                let p = Point2::new(next() * 37.0 * 0.2, next() * 23.0 * 0.2);
                let (got, want) = (m.clearance_m(p), brute(&g, p));
                worst = worst.max((got - want).abs());
            }
        }
        assert!(worst <= 1e-12, "error {worst} m");
    }

    #[test]
    fn large_map_builds() {
        let g =
            OccupancyGrid::from_fn(512, 512, 0.05, |c| (c.x * 31 + c.y * 17) % 97 == 0).unwrap();
        let t = std::time::Instant::now();
        let m = ClearanceMap::new(&g);
        let dt = t.elapsed();
        assert!(m.clearance_m(Point2::new(12.8, 12.8)) >= 0.0);
        // Generous for debug builds; release is a few ms.
        assert!(dt.as_secs_f64() < 5.0, "{dt:?}");
    }
}
