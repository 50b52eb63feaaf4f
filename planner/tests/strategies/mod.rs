//! Shared proptest strategies for the planner property tests: random occupancy grids (rectangles
//! and scattered cells), problems on them, laser poses and FCE scan windows.

#![allow(dead_code)]

use nalgebra::Point2;
use proptest::prelude::*;
use vtolflock_common::map::{Cell, OccupancyGrid, Pose2};

/// What a random grid is made of; `grid()` turns it into an [`OccupancyGrid`].
#[derive(Debug, Clone)]
pub struct GridSpec {
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    /// Blocked rectangles: column, row, width, height (clipped to the map).
    pub rects: Vec<(usize, usize, usize, usize)>,
    /// Scattered blocked cells: probability per cell, in 1/256.
    pub noise: u8,
    pub noise_seed: u64,
}

impl GridSpec {
    pub fn grid(&self) -> OccupancyGrid {
        OccupancyGrid::from_fn(self.width, self.height, self.resolution_m, |c| {
            let in_rect = self
                .rects
                .iter()
                .any(|&(x, y, w, h)| (x..x + w).contains(&c.x) && (y..y + h).contains(&c.y));
            // A hash of the cell and the seed decides the scattered cells.
            let mut z = (c.x as u64) << 32 ^ c.y as u64 ^ self.noise_seed;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            in_rect || ((z >> 56) as u8) < self.noise
        })
        .expect("sizes and resolution are valid")
    }
}

/// Grids of 8–40 cells a side, 0.05 m or 0.1 m cells, up to 5 rectangles and up to ~12 %
/// scattered cells.
pub fn grid_spec() -> impl Strategy<Value = GridSpec> {
    (8usize..=40, 8usize..=40, prop_oneof![Just(0.05), Just(0.1)]).prop_flat_map(|(w, h, r)| {
        let rect = (0..w, 0..h, 1..=w / 2, 1..=h / 2);
        (
            Just(w),
            Just(h),
            Just(r),
            proptest::collection::vec(rect, 0..=5),
            0u8..=32,
            any::<u64>(),
        )
            .prop_map(
                |(width, height, resolution_m, rects, noise, noise_seed)| GridSpec {
                    width,
                    height,
                    resolution_m,
                    rects,
                    noise,
                    noise_seed,
                },
            )
    })
}

/// A start and a goal as fractions of the map, to be snapped to free cells by [`snap`].
pub fn fractions() -> impl Strategy<Value = ((f64, f64), (f64, f64))> {
    ((0.0..1.0, 0.0..1.0), (0.0..1.0, 0.0..1.0))
}

/// The free cell (by `free`) nearest the cell at fractions `f` of the map, scanning outwards;
/// `None` when no cell is free.
pub fn snap(g: &OccupancyGrid, f: (f64, f64), free: impl Fn(Cell) -> bool) -> Option<Cell> {
    let x0 = ((f.0 * g.width() as f64) as usize).min(g.width() - 1);
    let y0 = ((f.1 * g.height() as f64) as usize).min(g.height() - 1);
    (0..g.len())
        .map(|i| g.cell_of_index(i))
        .filter(|&c| free(c))
        .min_by_key(|c| (c.x.abs_diff(x0).pow(2) + c.y.abs_diff(y0).pow(2), c.y, c.x))
}

/// A pose anywhere on (or a little off) a `w × h` m map, any heading.
pub fn pose(w_m: f64, h_m: f64) -> impl Strategy<Value = Pose2> {
    (-0.2..w_m + 0.2, -0.2..h_m + 0.2, -7.0..7.0).prop_map(|(x, y, a)| Pose2::new(x, y, a))
}

/// A point in a `w × h` m map.
pub fn point(w_m: f64, h_m: f64) -> impl Strategy<Value = Point2<f64>> {
    (0.0..w_m, 0.0..h_m).prop_map(|(x, y)| Point2::new(x, y))
}

/// A window of `rows` scans of `beams` ranges: a common profile plus per-scan noise (so the
/// uncentred top eigenvalue stands clear) and a per-scan multiple of one direction of change
/// (so the centred one does too).
#[derive(Debug, Clone)]
pub struct WindowSpec {
    pub beams: usize,
    pub rows: Vec<Vec<f32>>,
}

pub fn window(max_rows: usize) -> impl Strategy<Value = WindowSpec> {
    (3usize..=64, 1usize..=max_rows).prop_flat_map(|(beams, n)| {
        (
            proptest::collection::vec(0.2f32..5.0, beams),
            proptest::collection::vec(-0.5f32..0.5, beams),
            proptest::collection::vec(-1.0f32..1.0, n),
            proptest::collection::vec(proptest::collection::vec(-0.01f32..0.01, beams), n),
        )
            .prop_map(move |(profile, change, amount, noise)| WindowSpec {
                beams,
                rows: (0..n)
                    .map(|i| {
                        (0..beams)
                            .map(|k| {
                                (profile[k] + amount[i] * change[k] + noise[i][k]).clamp(0.0, 5.0)
                            })
                            .collect()
                    })
                    .collect(),
            })
    })
}
