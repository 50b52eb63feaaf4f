//! RRT (LaValle 1998) and RRT* (Karaman & Frazzoli 2011) in the map's continuous plane, as in
//! PythonRobotics' `rrt.py` / `rrt_star.py`: uniform samples over the map with a goal sample rate,
//! steering by a fixed step, every edge checked by the shared checker, seeded ChaCha8.
//! Lengths are in cells, so the defaults scale with any map resolution.

use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::checker::CollisionChecker;
use crate::problem::{Plan, PlanError, Planner, Problem};

/// RRT parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rrt {
    /// Steering step (PythonRobotics `expand_dis`), cells. Default 10.
    pub step_cells: f64,
    /// Probability of sampling the goal. Default 0.05 (PythonRobotics: 5 %).
    pub goal_sample_rate: f64,
    /// Iteration budget. Default 50 000.
    pub max_iterations: usize,
}

impl Default for Rrt {
    fn default() -> Self {
        Self {
            step_cells: 10.0,
            goal_sample_rate: 0.05,
            max_iterations: 50_000,
        }
    }
}

/// RRT* parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RrtStar {
    /// Steering step, cells; also the cap of the near radius. Default 10.
    pub step_cells: f64,
    /// Probability of sampling the goal. Default 0.05.
    pub goal_sample_rate: f64,
    /// Iterations run (RRT* keeps improving; it does not stop at the first solution).
    /// Default 5 000.
    pub iterations: usize,
    /// Near radius `r = γ √(ln n / n)`, capped at `step_cells` (Karaman & Frazzoli 2011, eq. for
    /// RRT*), with `γ = gamma_factor · γ*` and `γ* = 2 √(1.5 · A_free / π)` their lower bound for
    /// asymptotic optimality in 2-D (`A_free`: free area of the inflated grid). Default 1.1.
    pub gamma_factor: f64,
}

impl Default for RrtStar {
    fn default() -> Self {
        Self {
            step_cells: 10.0,
            goal_sample_rate: 0.05,
            iterations: 5_000,
            gamma_factor: 1.1,
        }
    }
}

fn check_params(step_cells: f64, goal_rate: f64) -> Result<(), PlanError> {
    if !(step_cells > 0.0 && step_cells.is_finite()) {
        return Err(PlanError::BadParameter {
            field: "step_cells",
            rule: "inside (0, ∞)",
            value: step_cells,
        });
    }
    if !(0.0..=1.0).contains(&goal_rate) {
        return Err(PlanError::BadParameter {
            field: "goal_sample_rate",
            rule: "inside [0, 1]",
            value: goal_rate,
        });
    }
    Ok(())
}

/// A uniform sample over the map, or the goal with probability `goal_rate`.
pub(crate) fn sample(
    rng: &mut ChaCha8Rng,
    checker: &CollisionChecker,
    goal: Point2<f64>,
    goal_rate: f64,
) -> Point2<f64> {
    if goal_rate > 0.0 && rng.random_bool(goal_rate) {
        return goal;
    }
    let g = checker.grid();
    let (o, s) = (g.origin_m(), g.size_m());
    Point2::new(
        o.x + rng.random::<f64>() * s.x,
        o.y + rng.random::<f64>() * s.y,
    )
}

fn nearest(points: &[Point2<f64>], q: Point2<f64>) -> usize {
    let mut best = (f64::INFINITY, 0);
    for (i, p) in points.iter().enumerate() {
        let d = (p - q).norm_squared();
        if d < best.0 {
            best = (d, i);
        }
    }
    best.1
}

fn steer(from: Point2<f64>, to: Point2<f64>, step_m: f64) -> Point2<f64> {
    let v = to - from;
    let d = v.norm();
    if d <= step_m {
        to
    } else {
        from + v * (step_m / d)
    }
}

fn backtrack(points: &[Point2<f64>], parent: &[usize], mut i: usize) -> Vec<Point2<f64>> {
    let mut path = vec![points[i]];
    while parent[i] != i {
        i = parent[i];
        path.push(points[i]);
    }
    path.reverse();
    path
}

impl Planner for Rrt {
    fn name(&self) -> &'static str {
        "rrt"
    }

    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        seed: u64,
    ) -> Result<Plan, PlanError> {
        checker.validate(problem)?;
        check_params(self.step_cells, self.goal_sample_rate)?;
        let step = self.step_cells * checker.grid().resolution_m();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut points = vec![problem.start];
        let mut parent = vec![0usize];
        if checker.segment_free(problem.start, problem.goal)
            && (problem.goal - problem.start).norm() <= step
        {
            return Ok(Plan {
                path: vec![problem.start, problem.goal],
                iterations: 0,
                ..Plan::default()
            });
        }
        for it in 1..=self.max_iterations {
            let q = sample(&mut rng, checker, problem.goal, self.goal_sample_rate);
            let near = nearest(&points, q);
            let new = steer(points[near], q, step);
            if new == points[near] || !checker.segment_free(points[near], new) {
                continue;
            }
            points.push(new);
            parent.push(near);
            let last = points.len() - 1;
            if (problem.goal - new).norm() <= step && checker.segment_free(new, problem.goal) {
                let mut path = backtrack(&points, &parent, last);
                if new != problem.goal {
                    path.push(problem.goal);
                }
                return Ok(Plan {
                    path,
                    iterations: it,
                    ..Plan::default()
                });
            }
        }
        Err(PlanError::IterationLimit {
            iterations: self.max_iterations,
        })
    }
}

impl Planner for RrtStar {
    fn name(&self) -> &'static str {
        "rrtstar"
    }

    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        seed: u64,
    ) -> Result<Plan, PlanError> {
        checker.validate(problem)?;
        check_params(self.step_cells, self.goal_sample_rate)?;
        let res = checker.grid().resolution_m();
        let step = self.step_cells * res;
        let free_cells = checker.inflated().iter().filter(|&&b| !b).count() as f64;
        let free_area = free_cells * res * res;
        let gamma = self.gamma_factor * 2.0 * (1.5 * free_area / std::f64::consts::PI).sqrt();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut points = vec![problem.start];
        let mut parent = vec![0usize];
        let mut cost = vec![0.0f64];
        let mut children: Vec<Vec<usize>> = vec![Vec::new()];
        let mut near = Vec::new();
        let mut stack = Vec::new();
        for _ in 0..self.iterations {
            let q = sample(&mut rng, checker, problem.goal, self.goal_sample_rate);
            let nn = nearest(&points, q);
            let new = steer(points[nn], q, step);
            if new == points[nn] || !checker.segment_free(points[nn], new) {
                continue;
            }
            let n = points.len() as f64 + 1.0;
            let r = (gamma * (n.ln() / n).sqrt()).min(step);
            near.clear();
            near.extend(
                points
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| (*p - new).norm() <= r)
                    .map(|(i, _)| i),
            );
            // Choose the parent of least cost among the near nodes (the nearest is always valid).
            let mut best = (cost[nn] + (new - points[nn]).norm(), nn);
            for &i in &near {
                let c = cost[i] + (new - points[i]).norm();
                if c < best.0 && checker.segment_free(points[i], new) {
                    best = (c, i);
                }
            }
            let id = points.len();
            points.push(new);
            parent.push(best.1);
            cost.push(best.0);
            children.push(Vec::new());
            children[best.1].push(id);
            // Rewire the near nodes through the new one, propagating cost changes down.
            for &i in &near {
                if i == best.1 {
                    continue;
                }
                let c = best.0 + (points[i] - new).norm();
                if c < cost[i] && checker.segment_free(new, points[i]) {
                    let old = parent[i];
                    children[old].retain(|&k| k != i);
                    parent[i] = id;
                    children[id].push(i);
                    let delta = cost[i] - c;
                    stack.clear();
                    stack.push(i);
                    while let Some(k) = stack.pop() {
                        cost[k] -= delta;
                        stack.extend_from_slice(&children[k]);
                    }
                }
            }
        }
        // Best connection to the goal.
        let mut best: Option<(f64, usize)> = None;
        for (i, p) in points.iter().enumerate() {
            let d = (problem.goal - p).norm();
            if d <= step
                && best.is_none_or(|(c, _)| cost[i] + d < c)
                && checker.segment_free(*p, problem.goal)
            {
                best = Some((cost[i] + d, i));
            }
        }
        let Some((_, i)) = best else {
            return Err(PlanError::IterationLimit {
                iterations: self.iterations,
            });
        };
        let mut path = backtrack(&points, &parent, i);
        if points[i] != problem.goal {
            path.push(problem.goal);
        }
        Ok(Plan {
            path,
            iterations: self.iterations,
            ..Plan::default()
        })
    }
}
