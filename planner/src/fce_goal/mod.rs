//! The one FCE goal-seeking planner (SPEC §3, "No goal"): the algorithm behind `vtolflock plan`,
//! `vtolflock plan-bench` and the planner process, one scan at a time, pure (no IPC, no clock,
//! no randomness). [`crate::fce_planner::FcePlanner`] drives it in closed loop with the
//! simulated laser on the shared collision checker; [`crate::mission::MissionPlanner`] drives
//! it with the world's scans on the flock's clearance map.
//!
//! # One step
//! With `f` the FCE direction (world frame, [`FceStepper`], uncentred by default; the goal
//! direction until the window holds `window_len` scans) and `g = unit(goal − p)`, the **seek
//! direction** is `d = unit((1 − goal_bias) f + goal_bias g)` (our addition: FCE has no goal).
//! The candidate step is `p + dir · min(step_m, |goal − p|)`, so it never overshoots the goal,
//! and every candidate is checked by the caller's [`SegmentCheck`]. A step whose seek direction
//! `d` is blocked is **refused** (counted); what happens then is the [`Escape`]. Once `p` is
//! within `goal_radius_m` of the goal, the planner stays there.
//!
//! # Escapes
//! FCE is reactive and has no memory, so a goal behind an obstacle's concave side traps it.
//! [`Escape::WallFollow`] (the default, chosen from the measurements in docs/planners.md) follows
//! the obstacle's boundary from the refused step until it is closer to the goal than where it was
//! refused and the way to the goal is free; it remembers the hit distance (as Bug2 does,
//! Lumelsky & Stepanov 1987). [`Escape::VisitPenalty`] and [`Escape::Backtrack`] remember where
//! the planner has been; [`Escape::Slide`] remembers nothing (it was the planner process's rule
//! before: `d` rotated ±30°, ±60°, ±90°). See [`escape`].

mod escape;
mod visits;

use nalgebra::{Point2, UnitComplex, Vector2};

use vtolflock_common::map::LaserParams;

use crate::checker::CollisionChecker;
use crate::fce::{FceParams, FceStepper};

pub use escape::Escape;
use escape::Follow;
use visits::VisitGrid;

/// The free-space test the planner's candidate steps must pass.
pub trait SegmentCheck {
    /// True when the straight segment `a → b` keeps clear of every obstacle.
    fn segment_free(&self, a: Point2<f64>, b: Point2<f64>) -> bool;
}

impl SegmentCheck for CollisionChecker {
    fn segment_free(&self, a: Point2<f64>, b: Point2<f64>) -> bool {
        CollisionChecker::segment_free(self, a, b)
    }
}

/// Parameters of the FCE goal planner: the same defaults for every caller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FceGoalParams {
    /// FCE window and centring. Default [`FceParams::default`] (n = 10, uncentred).
    pub fce: FceParams,
    /// Weight of the goal direction in [0, 1]; 0 is FCE alone. Default 0.5.
    pub goal_bias: f64,
    /// Radius of the goal region, m. Default 0.25.
    pub goal_radius_m: f64,
    /// Step per scan, m (speed · scan period). Default 0.05 (1 m/s at 20 Hz).
    pub step_m: f64,
    /// What to do after a refused step. Default [`Escape::default`] (wall following).
    pub escape: Escape,
    /// Angle between neighbouring directions an escape tries, degrees. Default 15.
    pub turn_step_deg: f64,
}

impl Default for FceGoalParams {
    fn default() -> Self {
        Self {
            fce: FceParams::default(),
            goal_bias: 0.5,
            goal_radius_m: 0.25,
            step_m: 0.05,
            escape: Escape::default(),
            turn_step_deg: 15.0,
        }
    }
}

/// Why an FCE goal planner could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FceGoalError {
    /// A parameter is out of range.
    #[error("FCE goal parameter `{field}` must be {rule}, got {value}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// The rule.
        rule: &'static str,
        /// Value received.
        value: f64,
    },
}

impl FceGoalParams {
    /// Checks every field.
    ///
    /// # Errors
    /// [`FceGoalError::BadParameter`] naming the first field out of range.
    pub fn validate(&self) -> Result<(), FceGoalError> {
        let bad = |field, rule, value| Err(FceGoalError::BadParameter { field, rule, value });
        if !(self.step_m > 0.0 && self.step_m.is_finite()) {
            return bad("step_m", "inside (0, ∞)", self.step_m);
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return bad("goal_bias", "inside [0, 1]", self.goal_bias);
        }
        if !(self.goal_radius_m > 0.0 && self.goal_radius_m.is_finite()) {
            return bad("goal_radius_m", "inside (0, ∞)", self.goal_radius_m);
        }
        if !(self.turn_step_deg > 0.0 && self.turn_step_deg <= 90.0) {
            return bad("turn_step_deg", "inside (0, 90]", self.turn_step_deg);
        }
        if self.fce.window_len == 0 {
            return bad("fce.window_len", "at least 1", 0.0);
        }
        self.escape.validate()
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalStep {
    /// The planner's position after the step, world frame, m.
    pub position: Point2<f64>,
    /// True when the seek direction `d` was blocked this step (see the module docs).
    pub refused: bool,
    /// True when no direction was free and the planner stayed.
    pub held: bool,
    /// True once the position is within `goal_radius_m` of the goal.
    pub goal_reached: bool,
}

/// The planner's mode.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Heading for the goal along `d`.
    Seek,
    /// Following an obstacle's boundary ([`Escape::WallFollow`]).
    Follow(Follow),
}

/// The FCE goal planner's state: one per run; see the module docs.
#[derive(Debug, Clone)]
pub struct FceGoal {
    params: FceGoalParams,
    fce: FceStepper,
    /// The laser's maximum range, m.
    max_range_m: f64,
    goal: Point2<f64>,
    position: Point2<f64>,
    /// Direction of the last move (initially at the goal), rad.
    heading_rad: f64,
    /// Scans pushed into the FCE window (saturating at the window length).
    scans: usize,
    mode: Mode,
    /// Visit counts ([`Escape::VisitPenalty`]) or visited/abandoned marks
    /// ([`Escape::Backtrack`]); empty otherwise.
    visits: VisitGrid,
    /// [`Escape::Backtrack`]: the positions before each forward move, newest last.
    trail: std::collections::VecDeque<Point2<f64>>,
    goal_reached: bool,
    steps: u64,
    refused_steps: u64,
}

/// `v / |v|`, or `fallback` for a zero or non-finite `v`.
#[must_use]
pub fn unit_or(v: Vector2<f64>, fallback: Vector2<f64>) -> Vector2<f64> {
    let n = v.norm();
    if n > 1e-12 && n.is_finite() {
        v / n
    } else {
        fallback
    }
}

impl FceGoal {
    /// A planner at `start`, heading at `goal`, fed by `laser`'s scans. `bounds` (world origin
    /// and size, m) is the map's extent, where the memory of [`Escape::VisitPenalty`] and
    /// [`Escape::Backtrack`] lives.
    ///
    /// # Errors
    /// [`FceGoalError`] for a parameter out of range.
    pub fn new(
        start: Point2<f64>,
        goal: Point2<f64>,
        bounds: (Point2<f64>, Vector2<f64>),
        laser: &LaserParams,
        params: FceGoalParams,
    ) -> Result<Self, FceGoalError> {
        params.validate()?;
        for (field, q) in [
            ("start.x", start.x),
            ("start.y", start.y),
            ("goal.x", goal.x),
            ("goal.y", goal.y),
        ] {
            if !q.is_finite() {
                return Err(FceGoalError::BadParameter {
                    field,
                    rule: "finite",
                    value: q,
                });
            }
        }
        let visits = match params.escape {
            Escape::VisitPenalty { cell_steps, .. } | Escape::Backtrack { cell_steps, .. } => {
                VisitGrid::new(bounds.0, bounds.1, cell_steps * params.step_m)
            }
            Escape::Slide | Escape::WallFollow => VisitGrid::empty(),
        };
        let to_goal = goal - start;
        let beam_angles: Vec<f64> = (0..laser.beam_count)
            .map(|k| laser.beam_angle_rad(k))
            .collect();
        Ok(Self {
            fce: FceStepper::new(params.fce, &beam_angles),
            max_range_m: laser.max_range_m,
            goal,
            position: start,
            heading_rad: to_goal.y.atan2(to_goal.x),
            scans: 0,
            mode: Mode::Seek,
            visits,
            trail: std::collections::VecDeque::new(),
            goal_reached: to_goal.norm() <= params.goal_radius_m,
            steps: 0,
            refused_steps: 0,
            params,
        })
    }

    /// One scan, taken at heading `scan_heading_rad` (rad, world frame): the next position.
    /// A scan with a non-finite range or heading is not pushed into the window, and the goal
    /// direction stands in for `f`.
    pub fn step(
        &mut self,
        ranges: &[f32],
        scan_heading_rad: f64,
        check: &impl SegmentCheck,
    ) -> GoalStep {
        self.steps += 1;
        if self.goal_reached {
            return self.answer(false, false);
        }
        let to_goal = self.goal - self.position;
        let dist = to_goal.norm();
        let g = unit_or(to_goal, Vector2::x());
        let valid = ranges.iter().all(|r| r.is_finite()) && scan_heading_rad.is_finite();
        let f = if valid {
            let f = self
                .fce
                .step(ranges, scan_heading_rad)
                .map(|s| s.direction_world);
            self.scans = (self.scans + 1).min(self.params.fce.window_len);
            f.filter(|_| self.scans >= self.params.fce.window_len)
        } else {
            None
        };
        let f = f.unwrap_or(g);
        let b = self.params.goal_bias;
        let d = unit_or((1.0 - b) * f + b * g, g);
        let len = self.params.step_m.min(dist);
        let ctx = StepContext { d, f, g, dist, len };
        let (chosen, refused) = match self.params.escape {
            Escape::Slide => self.slide(&ctx, check),
            Escape::WallFollow => self.wall_follow(&ctx, check),
            Escape::VisitPenalty { weight, .. } => self.visit_penalty(&ctx, weight, check),
            Escape::Backtrack { depth, .. } => self.backtrack(&ctx, depth, check),
        };
        if refused {
            self.refused_steps += 1;
        }
        let Some((to, dir)) = chosen else {
            return self.answer(refused, true);
        };
        self.position = to;
        self.heading_rad = dir.y.atan2(dir.x);
        if (self.goal - to).norm() <= self.params.goal_radius_m {
            self.goal_reached = true;
        }
        self.answer(refused, false)
    }

    /// The candidate `p + dir · len`, when it is free.
    fn try_dir(
        &self,
        dir: Vector2<f64>,
        len: f64,
        check: &impl SegmentCheck,
    ) -> Option<(Point2<f64>, Vector2<f64>)> {
        escape::free_step(self.position, dir, len, check)
    }

    fn answer(&self, refused: bool, held: bool) -> GoalStep {
        GoalStep {
            position: self.position,
            refused,
            held,
            goal_reached: self.goal_reached,
        }
    }

    /// The current position, world frame, m.
    #[must_use]
    pub fn position(&self) -> Point2<f64> {
        self.position
    }

    /// The goal, world frame, m.
    #[must_use]
    pub fn goal(&self) -> Point2<f64> {
        self.goal
    }

    /// Direction of the last move (initially at the goal), rad.
    #[must_use]
    pub fn heading_rad(&self) -> f64 {
        self.heading_rad
    }

    /// Steps in which the seek direction was blocked.
    #[must_use]
    pub fn refused_steps(&self) -> u64 {
        self.refused_steps
    }

    /// Steps taken (scans processed).
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// True once the position is within `goal_radius_m` of the goal.
    #[must_use]
    pub fn goal_reached(&self) -> bool {
        self.goal_reached
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> &FceGoalParams {
        &self.params
    }

    /// True while following an obstacle's boundary.
    #[must_use]
    pub fn following_wall(&self) -> bool {
        matches!(self.mode, Mode::Follow(_))
    }
}

/// The directions and lengths of one step.
struct StepContext {
    /// Seek direction.
    d: Vector2<f64>,
    /// FCE direction (or the goal's while the window fills).
    f: Vector2<f64>,
    /// Goal direction.
    g: Vector2<f64>,
    /// Distance to the goal, m.
    dist: f64,
    /// Step length, m.
    len: f64,
}

/// `v` rotated by `deg` degrees counter-clockwise.
fn rotated(v: Vector2<f64>, deg: f64) -> Vector2<f64> {
    UnitComplex::new(deg.to_radians()) * v
}

/// `+1` when `b` lies counter-clockwise of `a` (left), `-1` when clockwise, `0` when parallel.
fn side_of(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    let cross = a.x * b.y - a.y * b.x;
    if cross > 0.0 {
        1.0
    } else if cross < 0.0 {
        -1.0
    } else {
        0.0
    }
}
