//! Occupancy maps: the grid, its file formats, grid ↔ world coordinates, ray casts and the
//! simulated laser.
//!
//! # Frames
//! - **Grid.** A [`Cell`] is `(x, y)` with `x` the column (0 = left) and `y` the row, **row 0 at
//!   the top**, exactly as in Moving AI files and images.
//! - **World.** `x` right, `y` **up**, in metres. The map's bottom-left corner sits at
//!   [`OccupancyGrid::origin_m`] (default `(0, 0)`); one cell is
//!   [`OccupancyGrid::resolution_m`] metres square. So cell `(x, y)` covers
//!   `[ox + x·r, ox + (x+1)·r] × [oy + (H−1−y)·r, oy + (H−y)·r]`: the row index is flipped.
//!
//! Everything off the map counts as blocked: the map's edge is a wall.

pub mod clearance;
mod distance;
mod format;
mod grid;
pub mod laser;
mod scen;

pub use clearance::ClearanceMap;
pub use distance::DistanceField;
pub use format::{MapFileError, MapKind, load_map, parse_map};
pub use grid::{Cell, GridError, OccupancyGrid};
pub use laser::{LaserBeams, LaserParams, Pose2, ScanError, scan, scan_skipping};
pub use scen::{ScenFileError, Scenario, load_scen, parse_scen};
