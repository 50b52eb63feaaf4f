//! The planner process's FCE waypoint generator (SPEC §3): one call per laser scan frame, taken
//! from the flock's centroid, answered by the one FCE goal planner ([`crate::fce_goal`]) that
//! `plan` and `plan-bench` measure, with the same parameters; only the free-space test differs,
//! as it must keep a flock, not a robot, clear of the walls. Pure and deterministic: no IPC, no
//! time, no randomness.
//!
//! The waypoint is the planner's position: it advances by `speed · frame period` per frame (never
//! past the goal) along the direction [`FceGoal::step`] chooses, and stays once it is within
//! `goal_radius_m` of the goal.
//!
//! # Clearance
//! Segments are checked against the exact clearance field ([`ClearanceMap`], distance to the
//! nearest blocked square, off-map = blocked): a segment is free when its samples, at most
//! `r/4` apart (`r` the resolution) and both ends included, all have clearance ≥
//! `clearance_m + r/8`. The distance is 1-Lipschitz, so every point of an accepted segment keeps
//! `clearance_m`. The exact field is smooth round convex corners, where the checker's inflation
//! between cell centres leaves a staircase, so a flock slides along an obstacle.

use nalgebra::Point2;
use vtolflock_common::map::laser::{LaserParams, Pose2};
use vtolflock_common::map::{ClearanceMap, OccupancyGrid};

use crate::fce_goal::{FceGoal, FceGoalError, FceGoalParams, SegmentCheck};

/// Parameters of the mission planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionParams {
    /// The FCE goal planner's parameters: [`FceGoalParams::default`] except what the scenario
    /// sets (goal bias, goal radius, centring); its `step_m` is replaced by
    /// [`MissionParams::step_m`].
    pub planner: FceGoalParams,
    /// The laser the scans come from. Default [`LaserParams::default`] (180°, 361 beams, 5 m).
    pub laser: LaserParams,
    /// Goal, world frame, m. Default (0, 0).
    pub goal: Point2<f64>,
    /// Reference speed along the path, m/s. Default 0.5.
    pub speed_m_s: f64,
    /// Time between scans, s (step = speed·period). Default 0.05.
    pub scan_period_s: f64,
    /// Clearance kept from obstacles by every waypoint segment, m (the flock's radius + margin).
    /// Default 0.5.
    pub clearance_m: f64,
}

impl Default for MissionParams {
    fn default() -> Self {
        Self {
            planner: FceGoalParams::default(),
            laser: LaserParams::default(),
            goal: Point2::origin(),
            speed_m_s: 0.5,
            scan_period_s: 0.05,
            clearance_m: 0.5,
        }
    }
}

impl MissionParams {
    /// Step length `speed · period`, m.
    #[must_use]
    pub fn step_m(&self) -> f64 {
        self.speed_m_s * self.scan_period_s
    }
}

/// One frame's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// The waypoint to fly to, world frame, m.
    pub target: Point2<f64>,
    /// True when the seek direction was blocked this frame (see [`crate::fce_goal`]).
    pub refused: bool,
    /// True once the waypoint is within `goal_radius_m` of the goal.
    pub goal_reached: bool,
}

/// Why a mission planner could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    /// The start is off the map.
    #[error("start ({x}, {y}) m is off the map")]
    StartOffMap {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// The start is closer than the clearance to an obstacle.
    #[error("start ({x}, {y}) m is inside an obstacle (clearance included)")]
    StartBlocked {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// The goal is off the map.
    #[error("goal ({x}, {y}) m is off the map")]
    GoalOffMap {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// The goal is closer than the clearance to an obstacle.
    #[error("goal ({x}, {y}) m is inside an obstacle (clearance included)")]
    GoalBlocked {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// A parameter is out of range.
    #[error("mission parameter `{field}` must be {rule}, got {value}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// The rule.
        rule: &'static str,
        /// Value received.
        value: f64,
    },
}

/// The flock's free-space test: every sample of a segment keeps `clearance_m` (plus half the
/// sample spacing) from every obstacle; see the module docs.
#[derive(Debug, Clone)]
pub struct ClearanceCheck {
    map: ClearanceMap,
    clearance_m: f64,
    /// Largest gap between segment samples, m (r/4).
    sample_m: f64,
}

impl ClearanceCheck {
    /// The test on `grid` for a flock that keeps `clearance_m`.
    #[must_use]
    pub fn new(grid: &OccupancyGrid, clearance_m: f64) -> Self {
        Self {
            map: ClearanceMap::new(grid),
            clearance_m,
            sample_m: 0.25 * grid.resolution_m(),
        }
    }

    /// True when the point keeps the clearance (plus half the sample spacing).
    #[must_use]
    pub fn point_free(&self, p: Point2<f64>) -> bool {
        self.map.clearance_m(p) >= self.clearance_m + 0.5 * self.sample_m
    }

    /// The exact clearance field.
    #[must_use]
    pub fn map(&self) -> &ClearanceMap {
        &self.map
    }
}

impl SegmentCheck for ClearanceCheck {
    fn segment_free(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        let n = ((b - a).norm() / self.sample_m).ceil().max(1.0) as usize;
        (0..=n).all(|i| self.point_free(a + (b - a) * (i as f64 / n as f64)))
    }
}

/// The planner process's waypoint generator; see the module docs.
#[derive(Debug, Clone)]
pub struct MissionPlanner {
    params: MissionParams,
    check: ClearanceCheck,
    planner: FceGoal,
}

impl MissionPlanner {
    /// A planner starting at `start`, heading at the goal.
    ///
    /// # Errors
    /// [`MissionError`] if a parameter is out of range, or the start or the goal is off the map
    /// or within the clearance of an obstacle.
    pub fn new(
        grid: OccupancyGrid,
        start: Point2<f64>,
        params: MissionParams,
    ) -> Result<Self, MissionError> {
        let bad = |field, rule, value| Err(MissionError::BadParameter { field, rule, value });
        let p = &params;
        if !(p.speed_m_s > 0.0 && p.speed_m_s.is_finite()) {
            return bad("speed_m_s", "inside (0, ∞)", p.speed_m_s);
        }
        if !(p.scan_period_s > 0.0 && p.scan_period_s.is_finite()) {
            return bad("scan_period_s", "inside (0, ∞)", p.scan_period_s);
        }
        if !(p.clearance_m >= 0.0 && p.clearance_m.is_finite()) {
            return bad("clearance_m", "inside [0, ∞)", p.clearance_m);
        }
        if p.laser.beam_count == 0 {
            return bad("laser.beam_count", "at least 1", 0.0);
        }
        let (s, g) = (start, p.goal);
        for (field, q) in [("goal.x", g.x), ("goal.y", g.y)] {
            if !q.is_finite() {
                return bad(field, "finite", q);
            }
        }
        let planner_params = FceGoalParams {
            step_m: p.step_m(),
            ..p.planner
        };
        planner_params.validate().map_err(
            |FceGoalError::BadParameter { field, rule, value }| MissionError::BadParameter {
                field,
                rule,
                value,
            },
        )?;
        let check = ClearanceCheck::new(&grid, p.clearance_m);
        if grid.cell_at(s).is_none() {
            return Err(MissionError::StartOffMap { x: s.x, y: s.y });
        }
        if !check.point_free(s) {
            return Err(MissionError::StartBlocked { x: s.x, y: s.y });
        }
        if grid.cell_at(g).is_none() {
            return Err(MissionError::GoalOffMap { x: g.x, y: g.y });
        }
        if !check.point_free(g) {
            return Err(MissionError::GoalBlocked { x: g.x, y: g.y });
        }
        let planner = FceGoal::new(
            s,
            g,
            (grid.origin_m(), grid.size_m()),
            &p.laser,
            planner_params,
        )
        .map_err(|FceGoalError::BadParameter { field, rule, value }| {
            MissionError::BadParameter { field, rule, value }
        })?;
        Ok(Self {
            params,
            check,
            planner,
        })
    }

    /// One scan frame, taken from `pose` (the flock centroid, heading along the reference
    /// velocity): returns the next waypoint. A scan of the wrong length, with a NaN/∞ range, or a
    /// non-finite pose is not pushed into the window; the goal direction stands in for `f`.
    pub fn step(&mut self, ranges: &[f32], pose: Pose2) -> Waypoint {
        let valid = ranges.len() == self.params.laser.beam_count
            && pose.position.x.is_finite()
            && pose.position.y.is_finite();
        let heading = if valid { pose.heading_rad } else { f64::NAN };
        let s = self.planner.step(ranges, heading, &self.check);
        Waypoint {
            target: s.position,
            refused: s.refused,
            goal_reached: s.goal_reached,
        }
    }

    /// The current waypoint, world frame, m.
    #[must_use]
    pub fn waypoint(&self) -> Point2<f64> {
        self.planner.position()
    }

    /// Frames in which the seek direction was blocked (see [`crate::fce_goal`]).
    #[must_use]
    pub fn refused_steps(&self) -> u64 {
        self.planner.refused_steps()
    }

    /// Direction of the last accepted move (initially at the goal), rad.
    #[must_use]
    pub fn heading_rad(&self) -> f64 {
        self.planner.heading_rad()
    }

    /// Frames processed by [`MissionPlanner::step`].
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.planner.steps()
    }

    /// True once the waypoint is within `goal_radius_m` of the goal.
    #[must_use]
    pub fn goal_reached(&self) -> bool {
        self.planner.goal_reached()
    }

    /// The FCE goal planner's parameters (its step is `speed · period`).
    #[must_use]
    pub fn planner_params(&self) -> &FceGoalParams {
        self.planner.params()
    }

    /// The flock's free-space test.
    #[must_use]
    pub fn clearance(&self) -> &ClearanceCheck {
        &self.check
    }
}
