//! FCE with an explicit goal bias, in closed loop with the simulated laser (SPEC §3, "No goal"
//! and "Safety").
//!
//! Each step: scan from the current pose ([`vtolflock_common::map::laser::scan`], the world's
//! laser), push the scan into the FCE window, take the FCE direction `f` (world frame, unit) and
//! the unit goal direction `g`, and move a fixed `speed · dt` along
//! `normalise((1 − goal_bias) · f + goal_bias · g)`; the heading becomes that direction. FCE
//! alone has no goal; `goal_bias` is our addition, documented as such.
//!
//! Every step is checked against the shared collision model. A step that would enter an
//! (inflated) obstacle is **refused and counted** as a collision: the robot stays, and for the
//! next `escape_steps` steps follows FCE alone (the free direction, no goal pull); if FCE is
//! refused too, it turns its heading 90° left so the next scan sees something new. Nothing in FCE
//! guarantees freedom from collision; the count says how often it would have hit.
//!
//! Success = reaching the goal region (`goal_radius_m` around the goal) within `max_steps`; the
//! path then ends with the goal itself when the last segment to it is free.

use nalgebra::{Point2, Vector2};
use vtolflock_common::map::laser::{LaserParams, Pose2, scan};

use crate::checker::CollisionChecker;
use crate::fce::{FceParams, FceStepper};
use crate::problem::{Plan, PlanError, Planner, Problem};

/// Parameters of the goal-biased FCE planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FceGoal {
    /// FCE window and centring. Default [`FceParams::default`] (n = 10, uncentred).
    pub fce: FceParams,
    /// The laser. Default [`LaserParams::default`] (180°, 361 beams, 5 m).
    pub laser: LaserParams,
    /// Speed v, m/s. Default 1.0.
    pub speed: f64,
    /// Step period dt, s; the step length is `speed · dt`. Default 0.05 (5 cm steps).
    pub dt: f64,
    /// Weight of the goal direction in [0, 1]; 0 is pure FCE. Default 0.5.
    pub goal_bias: f64,
    /// Radius of the goal region, m. Default 0.25.
    pub goal_radius_m: f64,
    /// Steps of pure FCE after a refused step. Default 20.
    pub escape_steps: usize,
    /// Step budget. Default 20 000.
    pub max_steps: usize,
}

impl Default for FceGoal {
    fn default() -> Self {
        Self {
            fce: FceParams::default(),
            laser: LaserParams::default(),
            speed: 1.0,
            dt: 0.05,
            goal_bias: 0.5,
            goal_radius_m: 0.25,
            escape_steps: 20,
            max_steps: 20_000,
        }
    }
}

impl FceGoal {
    fn check(&self) -> Result<f64, PlanError> {
        let step = self.speed * self.dt;
        if !(step > 0.0 && step.is_finite()) {
            return Err(PlanError::BadParameter {
                field: "speed·dt",
                rule: "inside (0, ∞)",
                value: step,
            });
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return Err(PlanError::BadParameter {
                field: "goal_bias",
                rule: "inside [0, 1]",
                value: self.goal_bias,
            });
        }
        if self.goal_radius_m.is_nan() || self.goal_radius_m <= 0.0 {
            return Err(PlanError::BadParameter {
                field: "goal_radius_m",
                rule: "inside (0, ∞)",
                value: self.goal_radius_m,
            });
        }
        Ok(step)
    }
}

fn unit_or(v: Vector2<f64>, fallback: Vector2<f64>) -> Vector2<f64> {
    let n = v.norm();
    if n > 1e-12 && n.is_finite() {
        v / n
    } else {
        fallback
    }
}

impl Planner for FceGoal {
    /// `fce` (uncentred, the default) or `fce-centred`.
    fn name(&self) -> &'static str {
        match self.fce.centring {
            crate::fce::Centring::Uncentred => "fce",
            crate::fce::Centring::MeanCentred => "fce-centred",
        }
    }

    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        _seed: u64,
    ) -> Result<Plan, PlanError> {
        checker.validate(problem)?;
        let step_m = self.check()?;
        let angles: Vec<f64> = (0..self.laser.beam_count)
            .map(|k| self.laser.beam_angle_rad(k))
            .collect();
        let mut fce = FceStepper::new(self.fce, &angles);
        let mut ranges = vec![0.0f32; self.laser.beam_count];
        let mut pos = problem.start;
        let to_goal = problem.goal - pos;
        let mut heading = to_goal.y.atan2(to_goal.x);
        let mut path = vec![pos];
        let mut collisions = 0usize;
        let mut escape = 0usize;
        for step in 0..self.max_steps {
            let to_goal = problem.goal - pos;
            let dist = to_goal.norm();
            if dist <= self.goal_radius_m {
                if dist > 0.0 && checker.segment_free(pos, problem.goal) {
                    path.push(problem.goal);
                }
                return Ok(Plan {
                    path,
                    iterations: step,
                    collisions,
                });
            }
            let g = to_goal / dist;
            let pose = Pose2 {
                position: pos,
                heading_rad: heading,
            };
            if scan(checker.grid(), pose, &self.laser, &mut ranges).is_err() {
                break;
            }
            let f = fce.step(&ranges, heading).map(|s| s.direction_world);
            let dir = match (f, escape > 0) {
                (Some(f), true) => f,
                (Some(f), false) => unit_or((1.0 - self.goal_bias) * f + self.goal_bias * g, g),
                (None, _) => g,
            };
            let next: Point2<f64> = pos + dir * step_m.min(dist);
            if checker.segment_free(pos, next) {
                pos = next;
                path.push(pos);
                heading = dir.y.atan2(dir.x);
                escape = escape.saturating_sub(1);
            } else {
                collisions += 1;
                if escape > 0 {
                    heading += std::f64::consts::FRAC_PI_2;
                } else if let Some(f) = f {
                    heading = f.y.atan2(f.x);
                }
                escape = self.escape_steps;
            }
        }
        Err(PlanError::StepLimit {
            steps: self.max_steps,
            collisions,
            distance_m: (problem.goal - pos).norm(),
        })
    }
}
