//! A* on the inflated grid with Moving AI's rules: 8-connected, diagonal cost √2, and a diagonal
//! move only when both orthogonal neighbours are free (no corner cutting). With these rules the
//! `.scen` optimal lengths are exact ground truth.
//!
//! The heuristic is the octile distance (consistent, so the first expansion of the goal is
//! optimal). Ties on f go to the larger g. The per-search arrays are zero-initialised (`calloc`),
//! so only the pages the search touches are ever written.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::Point2;
use vtolflock_common::map::Cell;

use crate::checker::CollisionChecker;
use crate::problem::{Plan, PlanError, Planner, Problem};

/// A* has no parameters; the collision model is the checker's.
#[derive(Debug, Clone, Copy, Default)]
pub struct AStar;

#[derive(Debug, Clone, Copy)]
struct Open {
    f: f64,
    g: f64,
    index: u32,
}

impl PartialEq for Open {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Open {}
impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Open {
    /// Max-heap order: smaller f first, then larger g.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| self.g.total_cmp(&other.g))
    }
}

/// Octile distance in cells.
#[inline]
fn octile(ax: usize, ay: usize, bx: usize, by: usize) -> f64 {
    let dx = ax.abs_diff(bx) as f64;
    let dy = ay.abs_diff(by) as f64;
    let (lo, hi) = if dx < dy { (dx, dy) } else { (dy, dx) };
    hi + (std::f64::consts::SQRT_2 - 1.0) * lo
}

impl AStar {
    /// The optimal cell path (start and goal included) and the number of expansions, on the
    /// checker's inflated grid.
    ///
    /// # Errors
    /// [`PlanError::NoPath`] when the goal is unreachable.
    pub fn search_cells(
        checker: &CollisionChecker,
        start: Cell,
        goal: Cell,
    ) -> Result<(Vec<Cell>, usize), PlanError> {
        let grid = checker.grid();
        let (w, h) = (grid.width(), grid.height());
        let blocked = checker.inflated();
        let n = w * h;
        // parent[i] = predecessor index + 1; 0 = never reached. All zeroed, hence calloc'd.
        let mut parent = vec![0u32; n];
        let mut g = vec![0.0f64; n];
        let mut closed = vec![false; n];
        let mut open = BinaryHeap::new();
        let s = grid.index(start);
        let t = grid.index(goal);
        parent[s] = s as u32 + 1;
        open.push(Open {
            f: octile(start.x, start.y, goal.x, goal.y),
            g: 0.0,
            index: s as u32,
        });
        let mut expanded = 0usize;
        const D: f64 = std::f64::consts::SQRT_2;
        while let Some(Open { g: gc, index, .. }) = open.pop() {
            let i = index as usize;
            if closed[i] {
                continue;
            }
            closed[i] = true;
            expanded += 1;
            if i == t {
                let mut cells = vec![goal];
                let mut j = i;
                while j != s {
                    j = parent[j] as usize - 1;
                    cells.push(grid.cell_of_index(j));
                }
                cells.reverse();
                return Ok((cells, expanded));
            }
            let (x, y) = (i % w, i / w);
            let free = |xx: usize, yy: usize| !blocked[yy * w + xx];
            let l = x > 0 && free(x - 1, y);
            let r = x + 1 < w && free(x + 1, y);
            let u = y > 0 && free(x, y - 1);
            let d = y + 1 < h && free(x, y + 1);
            let mut relax = |xx: usize, yy: usize, cost: f64| {
                let j = yy * w + xx;
                if closed[j] {
                    return;
                }
                let ng = gc + cost;
                if parent[j] == 0 || ng < g[j] {
                    g[j] = ng;
                    parent[j] = i as u32 + 1;
                    open.push(Open {
                        f: ng + octile(xx, yy, goal.x, goal.y),
                        g: ng,
                        index: j as u32,
                    });
                }
            };
            if l {
                relax(x - 1, y, 1.0);
            }
            if r {
                relax(x + 1, y, 1.0);
            }
            if u {
                relax(x, y - 1, 1.0);
            }
            if d {
                relax(x, y + 1, 1.0);
            }
            if l && u && free(x - 1, y - 1) {
                relax(x - 1, y - 1, D);
            }
            if r && u && free(x + 1, y - 1) {
                relax(x + 1, y - 1, D);
            }
            if l && d && free(x - 1, y + 1) {
                relax(x - 1, y + 1, D);
            }
            if r && d && free(x + 1, y + 1) {
                relax(x + 1, y + 1, D);
            }
        }
        Err(PlanError::NoPath { expanded })
    }
}

impl Planner for AStar {
    fn name(&self) -> &'static str {
        "astar"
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
            // validate() has already refused off-map points.
            return Err(PlanError::NoPath { expanded: 0 });
        };
        let (cells, expanded) = Self::search_cells(checker, start, goal)?;
        let mut path: Vec<Point2<f64>> = Vec::with_capacity(cells.len() + 2);
        if grid.cell_center(start) != problem.start {
            path.push(problem.start);
        }
        path.extend(cells.iter().map(|&c| grid.cell_center(c)));
        if grid.cell_center(goal) != problem.goal {
            path.push(problem.goal);
        }
        Ok(Plan {
            path,
            iterations: expanded,
            ..Plan::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checker::CheckerParams;
    use vtolflock_common::map::OccupancyGrid;

    #[test]
    fn no_corner_cutting() {
        // . @
        // @ .   The diagonal between the two free cells is forbidden: no path.
        let g = OccupancyGrid::from_fn(2, 2, 1.0, |c| c.x != c.y).unwrap();
        let c = CollisionChecker::new(g, CheckerParams::default()).unwrap();
        assert!(matches!(
            AStar::search_cells(&c, Cell::new(0, 0), Cell::new(1, 1)),
            Err(PlanError::NoPath { .. })
        ));
    }

    #[test]
    fn hand_computed_detour() {
        // 5×3, wall at x = 2 for rows 0..2; go around below: (0,0) → (4,0).
        // Cells: (0,0) (1,1)? (1,1) is diagonal from (0,0) — allowed ((1,0),(0,1) free).
        // Optimal: (0,0)→(1,1)→(2,2)? (2,2) diagonal from (1,1) needs (2,1) free: it is blocked.
        // So (0,0)→(1,1)→(1,2)→(2,2)→(3,2)? then (3,2)→(4,1) needs (3,1),(4,2): free → √2,
        // (4,1)→(4,0): 1. Length √2 + 1 + 1 + 1 + √2 + 1 = 4 + 2√2.
        let g = OccupancyGrid::from_fn(5, 3, 1.0, |c| c.x == 2 && c.y < 2).unwrap();
        let c = CollisionChecker::new(g, CheckerParams::default()).unwrap();
        let (cells, _) = AStar::search_cells(&c, Cell::new(0, 0), Cell::new(4, 0)).unwrap();
        let len: f64 = cells
            .windows(2)
            .map(|w| {
                if w[0].x != w[1].x && w[0].y != w[1].y {
                    2f64.sqrt()
                } else {
                    1.0
                }
            })
            .sum();
        assert!((len - (4.0 + 2.0 * 2f64.sqrt())).abs() < 1e-12, "{len}");
    }
}
