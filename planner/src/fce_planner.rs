//! The FCE goal planner ([`crate::fce_goal`]) as a [`Planner`]: in closed loop with the
//! simulated laser on the shared collision checker, for `vtolflock plan` and `plan-bench`.
//!
//! Each step scans from the current pose, heading along the last move, with the world's laser
//! ([`scan_skipping`]: the same ranges as `scan`, bit for bit, faster), and hands the scan to
//! [`FceGoal::step`], whose candidate steps the checker tests at the robot radius. A pose that
//! did not change (a step with no free direction) is not scanned again. Success = reaching the
//! goal region within `max_steps`; the path then ends with the goal itself when the last
//! segment to it is free. The time spent in the laser is returned as [`Plan::laser_time_us`]:
//! in a mission the world casts the scans, so plan-bench reports it apart from the planner's.

use std::time::Instant;

use vtolflock_common::map::laser::{LaserBeams, LaserParams, Pose2, scan_skipping};

use crate::checker::CollisionChecker;
use crate::fce::Centring;
use crate::fce_goal::{Escape, FceGoal, FceGoalError, FceGoalParams};
use crate::problem::{Plan, PlanError, Planner, Problem};

/// The FCE goal planner's [`Planner`]; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FcePlanner {
    /// The planner's parameters. Default [`FceGoalParams::default`].
    pub goal: FceGoalParams,
    /// The laser. Default [`LaserParams::default`] (180°, 361 beams, 5 m).
    pub laser: LaserParams,
    /// Step budget. Default 20 000.
    pub max_steps: usize,
}

impl Default for FcePlanner {
    fn default() -> Self {
        Self {
            goal: FceGoalParams::default(),
            laser: LaserParams::default(),
            max_steps: 20_000,
        }
    }
}

impl FcePlanner {
    /// The default planner with another escape.
    #[must_use]
    pub fn with_escape(escape: Escape) -> Self {
        let mut p = Self::default();
        p.goal.escape = escape;
        p
    }

    /// The default planner with mean-centred FCE.
    #[must_use]
    pub fn centred() -> Self {
        let mut p = Self::default();
        p.goal.fce.centring = Centring::MeanCentred;
        p
    }
}

impl From<FceGoalError> for PlanError {
    fn from(e: FceGoalError) -> Self {
        let FceGoalError::BadParameter { field, rule, value } = e;
        Self::BadParameter { field, rule, value }
    }
}

impl Planner for FcePlanner {
    /// `fce` (the default: uncentred, wall following); `fce-centred`; `fce-<escape>` for the
    /// other escapes (`fce-visit-penalty`, `fce-backtrack`, `fce-slide`).
    fn name(&self) -> &'static str {
        match (self.goal.fce.centring, self.goal.escape) {
            (Centring::MeanCentred, _) => "fce-centred",
            (Centring::Uncentred, Escape::WallFollow) => "fce",
            (Centring::Uncentred, Escape::VisitPenalty { .. }) => "fce-visit-penalty",
            (Centring::Uncentred, Escape::Backtrack { .. }) => "fce-backtrack",
            (Centring::Uncentred, Escape::Slide) => "fce-slide",
        }
    }

    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        _seed: u64,
    ) -> Result<Plan, PlanError> {
        checker.validate(problem)?;
        let grid = checker.grid();
        let mut planner = FceGoal::new(
            problem.start,
            problem.goal,
            (grid.origin_m(), grid.size_m()),
            &self.laser,
            self.goal,
        )?;
        let beams = LaserBeams::new(&self.laser);
        let mut ranges = vec![0.0f32; self.laser.beam_count];
        let mut path = vec![problem.start];
        let mut scanned: Option<Pose2> = None;
        let mut laser_s = 0.0;
        for step in 0..self.max_steps {
            if planner.goal_reached() {
                let end = planner.position();
                if end != problem.goal && checker.segment_free(end, problem.goal) {
                    path.push(problem.goal);
                }
                return Ok(Plan {
                    path,
                    iterations: step,
                    refused_steps: planner.refused_steps() as usize,
                    laser_time_us: laser_s * 1e6,
                });
            }
            let pose = Pose2 {
                position: planner.position(),
                heading_rad: planner.heading_rad(),
            };
            if scanned != Some(pose) {
                let t0 = Instant::now();
                let ok = scan_skipping(grid, checker.distance_field(), pose, &beams, &mut ranges);
                laser_s += t0.elapsed().as_secs_f64();
                if ok.is_err() {
                    break;
                }
                scanned = Some(pose);
            }
            let s = planner.step(&ranges, pose.heading_rad, checker);
            if !s.held {
                path.push(s.position);
            }
        }
        Err(PlanError::StepLimit {
            steps: self.max_steps,
            refused_steps: planner.refused_steps() as usize,
            distance_m: (problem.goal - planner.position()).norm(),
        })
    }
}
