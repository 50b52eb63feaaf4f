//! The simulated 2-D laser (SPEC §3): pure ray casts against an [`OccupancyGrid`].
//!
//! It lives here, beside the grid, so that both the world process (`vtolflock_world::laser`
//! re-exports it) and the planner library (FCE in closed loop) use one implementation without
//! depending on each other.

use nalgebra::{Point2, Vector2};

use super::distance::DistanceField;
use super::grid::OccupancyGrid;

/// The laser's geometry. Beam `k` points at `heading − fov/2 + k · fov/(beam_count − 1)`; with the
/// defaults that is `heading − 90° + 0.5° · k`, like the SICK LMS of the FCE paper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserParams {
    /// Field of view, rad. Default π (180°).
    pub fov_rad: f64,
    /// Number of beams, evenly spread over the field, both ends included. Default 361 (0.5°).
    pub beam_count: usize,
    /// Maximum range, m; a beam with no return reads this. Default 5.0.
    pub max_range_m: f64,
}

impl Default for LaserParams {
    fn default() -> Self {
        Self {
            fov_rad: std::f64::consts::PI,
            beam_count: 361,
            max_range_m: 5.0,
        }
    }
}

impl LaserParams {
    /// Angle between neighbouring beams, rad (0.5° by default). Zero for a single beam.
    #[must_use]
    pub fn increment_rad(&self) -> f64 {
        if self.beam_count > 1 {
            self.fov_rad / (self.beam_count - 1) as f64
        } else {
            0.0
        }
    }

    /// Angle of beam `k` relative to the heading, rad: `−fov/2 + k · increment`.
    #[must_use]
    pub fn beam_angle_rad(&self, k: usize) -> f64 {
        if self.beam_count > 1 {
            -0.5 * self.fov_rad + k as f64 * self.increment_rad()
        } else {
            0.0
        }
    }
}

/// Where the laser sits: position (world, m) and heading (rad, counter-clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// Position in the world frame, m.
    pub position: Point2<f64>,
    /// Heading, rad, counter-clockwise from the world's +x axis.
    pub heading_rad: f64,
}

impl Pose2 {
    /// A pose at `(x, y)` m with heading `heading_rad`.
    #[must_use]
    pub fn new(x: f64, y: f64, heading_rad: f64) -> Self {
        Self {
            position: Point2::new(x, y),
            heading_rad,
        }
    }
}

/// Why a scan could not be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScanError {
    /// The output buffer does not hold one entry per beam.
    #[error("scan buffer holds {found} ranges, the laser has {expected} beams")]
    BufferLength {
        /// `beam_count`.
        expected: usize,
        /// Length of the buffer given.
        found: usize,
    },
    /// The pose is not finite.
    #[error("laser pose is not finite: ({x}, {y}, {heading_rad})")]
    NonFinitePose {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
        /// Heading, rad.
        heading_rad: f64,
    },
}

/// Writes one range per beam into `out` (m): the distance to the first blocked cell (or the map's
/// edge) along the beam, or `max_range_m` where there is none. A laser inside a blocked cell reads
/// 0 on every beam. Allocates nothing.
///
/// # Errors
/// [`ScanError`] if `out.len() != beam_count` or the pose is NaN/∞.
pub fn scan(
    grid: &OccupancyGrid,
    pose: Pose2,
    params: &LaserParams,
    out: &mut [f32],
) -> Result<(), ScanError> {
    check(pose, params.beam_count, out)?;
    let heading = pose.heading_rad.sin_cos();
    for (k, r) in out.iter_mut().enumerate() {
        let dir = beam_direction(heading, beam_unit(params, k));
        let t = grid.cast_ray(pose.position, dir, params.max_range_m);
        *r = t.unwrap_or(params.max_range_m) as f32;
    }
    Ok(())
}

/// Beam `k`'s direction relative to the heading, `(cos a_k, sin a_k)`.
fn beam_unit(params: &LaserParams, k: usize) -> (f64, f64) {
    let (s, c) = params.beam_angle_rad(k).sin_cos();
    (c, s)
}

/// A beam's world direction: its relative direction rotated by the heading, given as
/// `(sin, cos)`. One formula for [`scan`] and [`scan_skipping`], so both cast the same rays.
fn beam_direction((sh, ch): (f64, f64), (c, s): (f64, f64)) -> Vector2<f64> {
    Vector2::new(ch * c - sh * s, sh * c + ch * s)
}

/// A laser with its beams' relative directions worked out once, for [`scan_skipping`] (a scan
/// then needs one `sin_cos`, not one per beam).
#[derive(Debug, Clone, PartialEq)]
pub struct LaserBeams {
    params: LaserParams,
    units: Vec<(f64, f64)>,
}

impl LaserBeams {
    /// The beams of `params`.
    #[must_use]
    pub fn new(params: &LaserParams) -> Self {
        Self {
            params: *params,
            units: (0..params.beam_count)
                .map(|k| beam_unit(params, k))
                .collect(),
        }
    }

    /// The laser.
    #[must_use]
    pub fn params(&self) -> &LaserParams {
        &self.params
    }
}

/// Skips shorter than this many cells end the jumping and walk the cells instead.
const MIN_SKIP_CELLS: f64 = 0.5;
/// Cells walked exactly before jumping is tried again.
const WALK_CELLS: f64 = 8.0;
/// Kept from every skip, m: far above the rounding of `origin + dir·t`.
const SKIP_MARGIN_M: f64 = 1e-9;

/// [`scan`], the same ranges bit for bit, several times faster in open space: one `sin_cos` per
/// scan instead of one per beam ([`LaserBeams`]), and each beam jumps
/// over empty space by the distance field's free radius ([`DistanceField::free_radius_m`], a
/// lower bound on the distance to any blocked square, less 1 nm), and walks the cells exactly
/// ([`OccupancyGrid::cast_ray_after`]) for 8 cells wherever the radius is under half a cell. The
/// exact walk resumes in the state a full traversal reaches at that point, so where the full
/// traversal would hit, this one hits at the same `t`. `field` must be built from `grid`.
///
/// # Errors
/// As [`scan`].
pub fn scan_skipping(
    grid: &OccupancyGrid,
    field: &DistanceField,
    pose: Pose2,
    beams: &LaserBeams,
    out: &mut [f32],
) -> Result<(), ScanError> {
    let params = &beams.params;
    check(pose, params.beam_count, out)?;
    let max = params.max_range_m;
    if max.is_nan() {
        // Every cast of the full traversal is a miss; no jumping to do.
        return scan(grid, pose, params, out);
    }
    let min_skip = MIN_SKIP_CELLS * grid.resolution_m();
    let walk = WALK_CELLS * grid.resolution_m();
    let p = pose.position;
    let heading = pose.heading_rad.sin_cos();
    for (r, &unit) in out.iter_mut().zip(&beams.units) {
        let dir = beam_direction(heading, unit);
        let mut t = 0.0;
        let hit = loop {
            let skip = field.free_radius_m(p + dir * t) - SKIP_MARGIN_M;
            if skip >= min_skip {
                t += skip;
                if t >= max {
                    break None;
                }
                continue;
            }
            let until = (t + walk).min(max);
            match grid.cast_ray_after(p, dir, until, t) {
                Some(hit) => break Some(hit),
                None if until >= max => break None,
                None => t = until,
            }
        };
        *r = hit.unwrap_or(max) as f32;
    }
    Ok(())
}

fn check(pose: Pose2, beam_count: usize, out: &[f32]) -> Result<(), ScanError> {
    if out.len() != beam_count {
        return Err(ScanError::BufferLength {
            expected: beam_count,
            found: out.len(),
        });
    }
    let p = pose.position;
    if !(p.x.is_finite() && p.y.is_finite() && pose.heading_rad.is_finite()) {
        return Err(ScanError::NonFinitePose {
            x: p.x,
            y: p.y,
            heading_rad: pose.heading_rad,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn skipping_reads_the_same_ranges_bit_for_bit() {
        // A room of 0.05 m cells with a border, a block and a thin diagonal wall.
        let grid = OccupancyGrid::from_fn(160, 120, 0.05, |c| {
            let border = c.x < 2 || c.y < 2 || c.x > 157 || c.y > 117;
            let block = (60..90).contains(&c.x) && (40..70).contains(&c.y);
            let diagonal = c.x == c.y + 20 && c.y > 80;
            border || block || diagonal
        })
        .unwrap();
        let field = DistanceField::new(&grid);
        let params = LaserParams::default();
        let beams = LaserBeams::new(&params);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut a, mut b) = (vec![0.0f32; 361], vec![0.0f32; 361]);
        for _ in 0..200 {
            let pose = Pose2::new(
                rng.random_range(-0.5..8.5),
                rng.random_range(-0.5..6.5),
                rng.random_range(-4.0..4.0),
            );
            scan(&grid, pose, &params, &mut a).unwrap();
            scan_skipping(&grid, &field, pose, &beams, &mut b).unwrap();
            let bits = |v: &[f32]| v.iter().map(|r| r.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{pose:?}");
        }
    }
}
