//! What the world measures on a mission: the laser frames it takes from the flock's
//! centroid, collisions with the map, clearance, path length and arrival at the goal.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use vtolflock_common::map::{ClearanceMap, LaserParams, MapFileError, OccupancyGrid, Pose2, scan};
use vtolflock_common::scenario::Mission;
use vtolflock_common::vehicle::VehicleState;

/// The summary's mission fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionSummary {
    pub goal_reached: bool,
    /// First time the centroid was inside the goal region, s.
    pub time_to_goal_s: Option<f64>,
    /// Smallest distance of any agent to any obstacle over the run, m.
    pub min_clearance_m: f64,
    /// Times an agent entered an obstacle cell.
    pub collisions: u64,
    /// Length of the centroid's path, m.
    pub path_length_m: f64,
    /// Planner frames whose seek direction was refused, so the planner turned (from the last
    /// waypoint message; see docs/planners.md).
    pub refused_steps: u64,
}

pub struct MissionMonitor {
    grid: OccupancyGrid,
    clearance: ClearanceMap,
    laser: LaserParams,
    goal: [f64; 2],
    goal_radius_m: f64,
    inside: Vec<bool>,
    ranges: Vec<f32>,
    last_centroid: Option<[f64; 2]>,
    summary: MissionSummary,
}

impl MissionMonitor {
    /// # Errors
    /// The map file's error.
    pub fn new(m: &Mission, agents: usize) -> Result<Self, MapFileError> {
        let grid = m.load_map()?;
        let clearance = ClearanceMap::new(&grid);
        let laser = m.laser();
        Ok(Self {
            ranges: vec![0.0; laser.beam_count],
            grid,
            clearance,
            laser,
            goal: m.goal,
            goal_radius_m: m.goal_radius_m,
            inside: vec![false; agents],
            last_centroid: None,
            summary: MissionSummary {
                goal_reached: false,
                time_to_goal_s: None,
                min_clearance_m: f64::INFINITY,
                collisions: 0,
                path_length_m: 0.0,
                refused_steps: 0,
            },
        })
    }

    #[must_use]
    pub fn laser(&self) -> &LaserParams {
        &self.laser
    }

    /// Records the state at time `t`; returns true once the goal is reached.
    pub fn observe(&mut self, t: f64, states: &[VehicleState], offsets: &[[f64; 2]]) -> bool {
        for (i, s) in states.iter().enumerate() {
            let p = Point2::new(s.x, s.y);
            let inside = self.grid.is_blocked_at(p);
            if inside && !self.inside[i] {
                self.summary.collisions += 1;
            }
            self.inside[i] = inside;
            self.summary.min_clearance_m = self
                .summary
                .min_clearance_m
                .min(self.clearance.clearance_m(p));
        }
        let c = centroid(states, offsets);
        if let Some(last) = self.last_centroid {
            self.summary.path_length_m += (c[0] - last[0]).hypot(c[1] - last[1]);
        }
        self.last_centroid = Some(c);
        if self.summary.time_to_goal_s.is_none()
            && (c[0] - self.goal[0]).hypot(c[1] - self.goal[1]) <= self.goal_radius_m
        {
            self.summary.time_to_goal_s = Some(t);
            self.summary.goal_reached = true;
        }
        self.summary.goal_reached
    }

    /// A laser frame from the centroid, heading `heading_rad`; the ranges stay valid until
    /// the next call.
    pub fn scan(
        &mut self,
        states: &[VehicleState],
        offsets: &[[f64; 2]],
        heading_rad: f64,
    ) -> (Pose2, &[f32]) {
        let c = centroid(states, offsets);
        let pose = Pose2::new(c[0], c[1], heading_rad);
        // The buffer is sized from the laser itself, so the scan cannot fail on length.
        let _ = scan(&self.grid, pose, &self.laser, &mut self.ranges);
        (pose, &self.ranges)
    }

    pub fn set_refused_steps(&mut self, n: u64) {
        self.summary.refused_steps = n;
    }

    #[must_use]
    pub fn summary(&self) -> MissionSummary {
        self.summary.clone()
    }
}

/// The formation's centre: mean(p_i − P_i).
#[must_use]
pub fn centroid(states: &[VehicleState], offsets: &[[f64; 2]]) -> [f64; 2] {
    let n = states.len().max(1) as f64;
    let (sx, sy) = states
        .iter()
        .zip(offsets)
        .fold((0.0, 0.0), |(a, b), (s, o)| {
            (a + s.x - o[0], b + s.y - o[1])
        });
    [sx / n, sy / n]
}

/// Where the laser looks: along the reference velocity, or at the goal while the reference
/// is at rest.
#[must_use]
pub fn laser_heading(reference_velocity: [f64; 2], centroid: [f64; 2], goal: [f64; 2]) -> f64 {
    let [vx, vy] = reference_velocity;
    if vx.hypot(vy) > 1e-6 {
        vy.atan2(vx)
    } else {
        (goal[1] - centroid[1]).atan2(goal[0] - centroid[0])
    }
}
