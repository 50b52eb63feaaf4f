//! The closed-loop FCE waypoint generator of the planner process (SPEC §3): one call per laser
//! scan frame, taken from the flock's centroid. Pure and deterministic: no IPC, no time, no
//! randomness.
//!
//! Each [`MissionPlanner::step`]: the FCE direction `f` (world frame, [`FceStepper`]; the goal
//! direction until the window holds `window_len` scans), the goal direction
//! `g = unit(goal − waypoint)`, and `d = unit((1 − goal_bias) f + goal_bias g)`, as in
//! [`crate::fce_planner`]. The candidate is `waypoint + dir · min(speed · period, |goal −
//! waypoint|)`, so it never overshoots the goal. Directions are tried in the order `d`, `g`, `f`,
//! `d` rotated +30°, −30°, +60°, −60°, +90°, −90°; the first whose segment is free is taken. If
//! none is, the waypoint stays and the step is counted as refused. Once the waypoint is within
//! `goal_radius_m` of the goal it stays there.
//!
//! # Clearance
//! Segments are checked against the exact clearance field ([`ClearanceMap`], distance to the
//! nearest blocked square, off-map = blocked): a segment is free when its samples, at most
//! `r/4` apart (`r` the resolution) and both ends included, all have clearance ≥
//! `clearance_m + r/8`. The distance is 1-Lipschitz, so every point of an accepted segment keeps
//! `clearance_m`. The shared [`crate::CollisionChecker`] inflates between cell centres, which
//! leaves a staircase around convex corners in which every direction of the fan can be blocked
//! (seen in room2: the waypoint stuck at the central block's corner); the exact field is smooth
//! there, so sliding along an obstacle works.
//!
//! `fce_planner`'s `unit_or` is private; [`unit_or`] here is the same three lines.

use nalgebra::{Point2, UnitComplex, Vector2};
use vtolflock_common::map::laser::{LaserParams, Pose2};
use vtolflock_common::map::{ClearanceMap, OccupancyGrid};

use crate::fce::{FceParams, FceStepper};

/// Parameters of the mission planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionParams {
    /// FCE window and centring. Default [`FceParams::default`] (n = 10, uncentred).
    pub fce: FceParams,
    /// The laser the scans come from. Default [`LaserParams::default`] (180°, 361 beams, 5 m).
    pub laser: LaserParams,
    /// Goal, world frame, m. Default (0, 0).
    pub goal: Point2<f64>,
    /// Radius of the goal region, m. Default 0.5.
    pub goal_radius_m: f64,
    /// Reference speed along the path, m/s. Default 0.5.
    pub speed_m_s: f64,
    /// Time between scans, s (step = speed·period). Default 0.05.
    pub scan_period_s: f64,
    /// Weight of the goal direction in [0, 1]; 0 is pure FCE. Default 0.5.
    pub goal_bias: f64,
    /// Clearance kept from obstacles by every waypoint segment, m (the flock's radius + margin).
    /// Default 0.5.
    pub clearance_m: f64,
}

impl Default for MissionParams {
    fn default() -> Self {
        Self {
            fce: FceParams::default(),
            laser: LaserParams::default(),
            goal: Point2::origin(),
            goal_radius_m: 0.5,
            speed_m_s: 0.5,
            scan_period_s: 0.05,
            goal_bias: 0.5,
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
    /// True when every direction was blocked this frame and the waypoint stayed.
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

/// The closed-loop FCE waypoint generator; see the module docs.
#[derive(Debug, Clone)]
pub struct MissionPlanner {
    params: MissionParams,
    clearance: ClearanceMap,
    /// Largest gap between segment samples, m (r/4).
    sample_m: f64,
    fce: FceStepper,
    /// Scans pushed into the FCE window (saturating at the window length).
    scans: usize,
    waypoint: Point2<f64>,
    /// Direction of the last accepted move, rad.
    heading_rad: f64,
    goal_reached: bool,
    steps: u64,
    refused_steps: u64,
}

/// `v / |v|`, or `fallback` for a zero or non-finite `v`.
fn unit_or(v: Vector2<f64>, fallback: Vector2<f64>) -> Vector2<f64> {
    let n = v.norm();
    if n > 1e-12 && n.is_finite() {
        v / n
    } else {
        fallback
    }
}

impl MissionPlanner {
    /// A planner starting at `start`, heading at the goal.
    ///
    /// # Errors
    /// [`MissionError`] if a parameter is out of range, or the start or the goal is off the map
    /// or within the (checker's) clearance of an obstacle.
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
        if !(p.goal_radius_m > 0.0 && p.goal_radius_m.is_finite()) {
            return bad("goal_radius_m", "inside (0, ∞)", p.goal_radius_m);
        }
        if !(0.0..=1.0).contains(&p.goal_bias) {
            return bad("goal_bias", "inside [0, 1]", p.goal_bias);
        }
        if !(p.clearance_m >= 0.0 && p.clearance_m.is_finite()) {
            return bad("clearance_m", "inside [0, ∞)", p.clearance_m);
        }
        if p.fce.window_len == 0 {
            return bad("fce.window_len", "at least 1", 0.0);
        }
        if p.laser.beam_count == 0 {
            return bad("laser.beam_count", "at least 1", 0.0);
        }
        for (field, q) in [("goal.x", p.goal.x), ("goal.y", p.goal.y)] {
            if !q.is_finite() {
                return bad(field, "finite", q);
            }
        }
        let (s, g) = (start, p.goal);
        let clearance = ClearanceMap::new(&grid);
        let sample_m = 0.25 * grid.resolution_m();
        let need = p.clearance_m + 0.5 * sample_m;
        if grid.cell_at(s).is_none() {
            return Err(MissionError::StartOffMap { x: s.x, y: s.y });
        }
        if clearance.clearance_m(s) < need {
            return Err(MissionError::StartBlocked { x: s.x, y: s.y });
        }
        if grid.cell_at(g).is_none() {
            return Err(MissionError::GoalOffMap { x: g.x, y: g.y });
        }
        if clearance.clearance_m(g) < need {
            return Err(MissionError::GoalBlocked { x: g.x, y: g.y });
        }
        let angles: Vec<f64> = (0..p.laser.beam_count)
            .map(|k| p.laser.beam_angle_rad(k))
            .collect();
        let to_goal = g - s;
        Ok(Self {
            fce: FceStepper::new(p.fce, &angles),
            clearance,
            sample_m,
            scans: 0,
            waypoint: s,
            heading_rad: to_goal.y.atan2(to_goal.x),
            goal_reached: to_goal.norm() <= p.goal_radius_m,
            steps: 0,
            refused_steps: 0,
            params,
        })
    }

    /// One scan frame, taken from `pose` (the flock centroid, heading along the reference
    /// velocity): returns the next waypoint. A scan of the wrong length, with a NaN/∞ range, or a
    /// non-finite pose is not pushed into the window; the goal direction stands in for `f`.
    pub fn step(&mut self, ranges: &[f32], pose: Pose2) -> Waypoint {
        self.steps += 1;
        if self.goal_reached {
            return self.answer(false);
        }
        let goal = self.params.goal;
        let to_goal = goal - self.waypoint;
        let dist = to_goal.norm();
        let g = unit_or(to_goal, Vector2::x());
        let valid = ranges.len() == self.params.laser.beam_count
            && ranges.iter().all(|r| r.is_finite())
            && pose.position.x.is_finite()
            && pose.position.y.is_finite()
            && pose.heading_rad.is_finite();
        let f = if valid {
            let f = self
                .fce
                .step(ranges, pose.heading_rad)
                .map(|s| s.direction_world);
            self.scans = (self.scans + 1).min(self.params.fce.window_len);
            f.filter(|_| self.scans >= self.params.fce.window_len)
        } else {
            None
        };
        let f = f.unwrap_or(g);
        let b = self.params.goal_bias;
        let d = unit_or((1.0 - b) * f + b * g, g);
        let len = self.params.step_m().min(dist);
        let rot = |deg: f64| UnitComplex::new(deg.to_radians()) * d;
        let candidates = [
            d,
            g,
            f,
            rot(30.0),
            rot(-30.0),
            rot(60.0),
            rot(-60.0),
            rot(90.0),
            rot(-90.0),
        ];
        let from = self.waypoint;
        let chosen = candidates.into_iter().find_map(|dir| {
            let to = from + dir * len;
            (to.x.is_finite() && to.y.is_finite() && self.segment_free(from, to))
                .then_some((to, dir))
        });
        let Some((to, dir)) = chosen else {
            self.refused_steps += 1;
            return self.answer(true);
        };
        self.waypoint = to;
        self.heading_rad = dir.y.atan2(dir.x);
        if (goal - to).norm() <= self.params.goal_radius_m {
            self.goal_reached = true;
        }
        self.answer(false)
    }

    fn answer(&self, refused: bool) -> Waypoint {
        Waypoint {
            target: self.waypoint,
            refused,
            goal_reached: self.goal_reached,
        }
    }

    /// The current waypoint, world frame, m.
    #[must_use]
    pub fn waypoint(&self) -> Point2<f64> {
        self.waypoint
    }

    /// Frames in which every direction was blocked.
    #[must_use]
    pub fn refused_steps(&self) -> u64 {
        self.refused_steps
    }

    /// Direction of the last accepted move (initially at the goal), rad.
    #[must_use]
    pub fn heading_rad(&self) -> f64 {
        self.heading_rad
    }

    /// Frames processed by [`MissionPlanner::step`].
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// True once the waypoint is within `goal_radius_m` of the goal.
    #[must_use]
    pub fn goal_reached(&self) -> bool {
        self.goal_reached
    }

    /// The exact clearance field the segments are checked against.
    #[must_use]
    pub fn clearance(&self) -> &ClearanceMap {
        &self.clearance
    }

    /// True when every sample of `a → b` (at most `sample_m` apart) keeps
    /// `clearance_m + sample_m / 2`; see the module docs.
    fn segment_free(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        let need = self.params.clearance_m + 0.5 * self.sample_m;
        let n = ((b - a).norm() / self.sample_m).ceil().max(1.0) as usize;
        (0..=n).all(|i| {
            self.clearance
                .clearance_m(a + (b - a) * (i as f64 / n as f64))
                >= need
        })
    }
}
