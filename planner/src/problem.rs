//! The one problem type, plan result, error and planner trait that every planner shares.

use nalgebra::Point2;
use serde::Serialize;

use crate::checker::CollisionChecker;

/// A start-to-goal query in world coordinates (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Problem {
    /// Start position, m.
    pub start: Point2<f64>,
    /// Goal position, m.
    pub goal: Point2<f64>,
}

/// A planner's answer.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plan {
    /// Waypoints from start to goal (m). Consecutive points are joined by straight segments.
    pub path: Vec<Point2<f64>>,
    /// Work done: nodes expanded (A*), steps (APF, FCE), iterations (RRT, RRT*), samples (PRM).
    pub iterations: usize,
    /// FCE only (0 elsewhere): steps whose seek direction would have entered an obstacle and was
    /// refused, so the planner turned instead. The path never collides; this counts how often
    /// FCE's own choice would have.
    pub refused_steps: usize,
    /// FCE only (0 elsewhere): wall-clock time spent inside `plan` simulating the laser (the
    /// world's work in a mission, not the planner's), µs.
    pub laser_time_us: f64,
}

/// Why a planner found no path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The start is off the map.
    #[error("start ({x}, {y}) m is off the map")]
    StartOffMap {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// The start lies in an (inflated) obstacle.
    #[error("start ({x}, {y}) m is inside an obstacle (robot radius included)")]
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
    /// The goal lies in an (inflated) obstacle.
    #[error("goal ({x}, {y}) m is inside an obstacle (robot radius included)")]
    GoalBlocked {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// A complete search ended without reaching the goal (A*, PRM's graph search).
    #[error("no path: search exhausted after {expanded} expansions")]
    NoPath {
        /// Nodes expanded.
        expanded: usize,
    },
    /// A sampling planner used up its iteration budget.
    #[error("no path within {iterations} iterations")]
    IterationLimit {
        /// The budget.
        iterations: usize,
    },
    /// APF stopped in a local minimum or an oscillation.
    #[error("stuck in a local minimum at ({x}, {y}) m after {steps} steps")]
    LocalMinimum {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
        /// Steps taken.
        steps: usize,
    },
    /// FCE did not reach the goal region within its step budget.
    #[error(
        "goal region not reached in {steps} steps ({refused_steps} refused), {distance_m} m short"
    )]
    StepLimit {
        /// The budget.
        steps: usize,
        /// Refused steps (see [`Plan::refused_steps`]).
        refused_steps: usize,
        /// Remaining distance to the goal, m.
        distance_m: f64,
    },
    /// A parameter is outside its valid range.
    #[error("parameter `{field}` must be {rule}, got {value}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// The rule.
        rule: &'static str,
        /// The value received.
        value: f64,
    },
}

/// A planner. `plan` is pure: the same checker, problem and seed give the same plan.
pub trait Planner {
    /// Short name used in tables and on the command line.
    fn name(&self) -> &'static str;

    /// Plans from `problem.start` to `problem.goal` with all randomness drawn from `seed`.
    ///
    /// # Errors
    /// [`PlanError`] when the query is invalid or no path was found.
    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        seed: u64,
    ) -> Result<Plan, PlanError>;
}

/// The planners by name, for command lines and tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub enum PlannerKind {
    /// A*: 8-connected, √2 diagonals, no corner cutting.
    AStar,
    /// Artificial potential field, greedy descent on the grid.
    Apf,
    /// Rapidly-exploring random tree.
    Rrt,
    /// RRT* (asymptotically optimal RRT).
    RrtStar,
    /// Probabilistic roadmap + Dijkstra + shortcut smoothing.
    Prm,
    /// The FCE goal planner ([`crate::fce_goal`]), closed loop with the simulated laser.
    Fce,
}

impl PlannerKind {
    /// Every planner, in table order.
    pub const ALL: [Self; 6] = [
        Self::Fce,
        Self::Apf,
        Self::Rrt,
        Self::RrtStar,
        Self::Prm,
        Self::AStar,
    ];

    /// Command-line name: `astar`, `apf`, `rrt`, `rrtstar`, `prm`, `fce`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::AStar => "astar",
            Self::Apf => "apf",
            Self::Rrt => "rrt",
            Self::RrtStar => "rrtstar",
            Self::Prm => "prm",
            Self::Fce => "fce",
        }
    }

    /// The kind with this command-line name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The planner with its default parameters.
    #[must_use]
    pub fn build_default(self) -> Box<dyn Planner + Send + Sync> {
        match self {
            Self::AStar => Box::new(crate::astar::AStar),
            Self::Apf => Box::new(crate::apf::Apf::default()),
            Self::Rrt => Box::new(crate::rrt::Rrt::default()),
            Self::RrtStar => Box::new(crate::rrt::RrtStar::default()),
            Self::Prm => Box::new(crate::prm::Prm::default()),
            Self::Fce => Box::new(crate::fce_planner::FcePlanner::default()),
        }
    }
}
