//! Artificial potential field (Khatib 1986), as in PythonRobotics' `potential_field_planning`,
//! on the shared grid: greedy descent over the 8 neighbours (no corner cutting, inflated cells
//! excluded) of
//!
//! `U(c) = attractive_gain · |c − goal| + ½ · repulsive_gain · (1/ρ − 1/ρ₀)²` for `ρ ≤ ρ₀`,
//!
//! with `ρ` the clearance of cell `c` (cells, clamped at 0.1) and `ρ₀ = influence_cells`. The
//! attractive term is conic (linear in distance), as in PythonRobotics. The descent stops at the
//! goal cell, fails with [`PlanError::LocalMinimum`] when the best neighbour was visited within
//! the last `oscillation_window` steps, and gives up after `max_steps`.

use std::collections::VecDeque;

use vtolflock_common::map::Cell;

use crate::checker::CollisionChecker;
use crate::problem::{Plan, PlanError, Planner, Problem};

/// APF parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Apf {
    /// Attractive gain KP, per cell. Default 5.0 (PythonRobotics).
    pub attractive_gain: f64,
    /// Repulsive gain ETA, cells². Default 100.0 (PythonRobotics).
    pub repulsive_gain: f64,
    /// Repulsion influence distance ρ₀, cells. Default 10.
    pub influence_cells: f64,
    /// Oscillation detection window, steps. Default 3 (PythonRobotics).
    pub oscillation_window: usize,
    /// Step budget. Default 100 000.
    pub max_steps: usize,
}

impl Default for Apf {
    fn default() -> Self {
        Self {
            attractive_gain: 5.0,
            repulsive_gain: 100.0,
            influence_cells: 10.0,
            oscillation_window: 3,
            max_steps: 100_000,
        }
    }
}

impl Apf {
    fn potential(&self, checker: &CollisionChecker, c: Cell, goal: Cell) -> f64 {
        let dx = c.x as f64 - goal.x as f64;
        let dy = c.y as f64 - goal.y as f64;
        let att = self.attractive_gain * dx.hypot(dy);
        let rho = checker.clearance_cells(c).max(0.1);
        let rep = if rho <= self.influence_cells {
            0.5 * self.repulsive_gain * (1.0 / rho - 1.0 / self.influence_cells).powi(2)
        } else {
            0.0
        };
        att + rep
    }
}

impl Planner for Apf {
    fn name(&self) -> &'static str {
        "apf"
    }

    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        _seed: u64,
    ) -> Result<Plan, PlanError> {
        checker.validate(problem)?;
        let grid = checker.grid();
        let (Some(start), Some(goal)) = (grid.cell_at(problem.start), grid.cell_at(problem.goal))
        else {
            return Err(PlanError::NoPath { expanded: 0 });
        };
        let mut path = vec![problem.start];
        let mut cur = start;
        let mut recent: VecDeque<Cell> = VecDeque::with_capacity(self.oscillation_window + 1);
        for step in 0..self.max_steps {
            if cur == goal {
                path.push(problem.goal);
                return Ok(Plan {
                    path,
                    iterations: step,
                    ..Plan::default()
                });
            }
            let (x, y) = (cur.x as i64, cur.y as i64);
            let free = |dx: i64, dy: i64| {
                let (xx, yy) = (x + dx, y + dy);
                xx >= 0 && yy >= 0 && checker.cell_free(Cell::new(xx as usize, yy as usize))
            };
            let mut best: Option<(f64, Cell)> = None;
            for (dx, dy) in [
                (-1, 0),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (1, -1),
                (-1, 1),
                (1, 1),
            ] {
                if !free(dx, dy) || (dx != 0 && dy != 0 && !(free(dx, 0) && free(0, dy))) {
                    continue;
                }
                let c = Cell::new((x + dx) as usize, (y + dy) as usize);
                let u = self.potential(checker, c, goal);
                if best.is_none_or(|(bu, _)| u < bu) {
                    best = Some((u, c));
                }
            }
            let Some((_, next)) = best else {
                break;
            };
            if next == cur || recent.contains(&next) {
                let p = grid.cell_center(cur);
                return Err(PlanError::LocalMinimum {
                    x: p.x,
                    y: p.y,
                    steps: step,
                });
            }
            recent.push_back(cur);
            if recent.len() > self.oscillation_window {
                recent.pop_front();
            }
            cur = next;
            path.push(grid.cell_center(cur));
        }
        let p = grid.cell_center(cur);
        Err(PlanError::LocalMinimum {
            x: p.x,
            y: p.y,
            steps: self.max_steps,
        })
    }
}
