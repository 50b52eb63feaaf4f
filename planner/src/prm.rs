//! Probabilistic roadmap (Kavraki et al. 1996), as in PythonRobotics'
//! `probabilistic_road_map.py`: `samples` uniform free points plus start and goal, each joined
//! to its `neighbours` nearest within `max_edge_cells` by edges the shared checker accepts, then
//! Dijkstra from start to goal, then shortcut smoothing ([`crate::smooth`], as OMPL's
//! `PathSimplifier` does) unless turned off. Seeded ChaCha8; lengths in cells.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::Point2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checker::CollisionChecker;
use crate::problem::{Plan, PlanError, Planner, Problem};
use crate::rrt::sample;

/// PRM parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prm {
    /// Free samples in the roadmap. Default 1 000 (PythonRobotics: 500 on a smaller map).
    pub samples: usize,
    /// Neighbours tried per node (k-nearest). Default 10 (PythonRobotics `N_KNN`).
    pub neighbours: usize,
    /// Longest edge, cells. Default 60.
    pub max_edge_cells: f64,
    /// Shortcut the roadmap's path ([`crate::smooth::shortcut`]). Default true.
    pub smoothing: bool,
}

impl Default for Prm {
    fn default() -> Self {
        Self {
            samples: 1_000,
            neighbours: 10,
            max_edge_cells: 60.0,
            smoothing: true,
        }
    }
}

/// Distance key for the Dijkstra heap (non-negative finite f64, ordered by bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Key(u64);

impl Planner for Prm {
    fn name(&self) -> &'static str {
        "prm"
    }

    fn plan(
        &self,
        checker: &CollisionChecker,
        problem: &Problem,
        seed: u64,
    ) -> Result<Plan, PlanError> {
        checker.validate(problem)?;
        let max_edge = self.max_edge_cells * checker.grid().resolution_m();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut nodes: Vec<Point2<f64>> = vec![problem.start, problem.goal];
        let mut attempts = 0usize;
        while nodes.len() < self.samples + 2 && attempts < 100 * self.samples.max(1) {
            attempts += 1;
            let p = sample(&mut rng, checker, problem.goal, 0.0);
            if checker.point_free(p) {
                nodes.push(p);
            }
        }
        let n = nodes.len();
        let mut adj: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        let mut cand: Vec<(f64, usize)> = Vec::with_capacity(n);
        for i in 0..n {
            cand.clear();
            cand.extend(
                nodes
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(j, q)| ((q - nodes[i]).norm(), j))
                    .filter(|&(d, _)| d <= max_edge),
            );
            let k = self.neighbours.min(cand.len());
            if k < cand.len() && k > 0 {
                cand.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            }
            cand.truncate(k);
            cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &(d, j) in &cand {
                if adj[i].iter().any(|&(k, _)| k == j) {
                    continue;
                }
                if checker.segment_free(nodes[i], nodes[j]) {
                    adj[i].push((j, d));
                    adj[j].push((i, d));
                }
            }
        }
        // Dijkstra 0 → 1.
        let mut dist = vec![f64::INFINITY; n];
        let mut prev = vec![usize::MAX; n];
        let mut heap = BinaryHeap::new();
        dist[0] = 0.0;
        heap.push(Reverse((Key(0.0f64.to_bits()), 0usize)));
        let mut expanded = 0;
        while let Some(Reverse((Key(bits), u))) = heap.pop() {
            let du = f64::from_bits(bits);
            if du > dist[u] {
                continue;
            }
            expanded += 1;
            if u == 1 {
                break;
            }
            for &(v, w) in &adj[u] {
                let nd = du + w;
                if nd < dist[v] {
                    dist[v] = nd;
                    prev[v] = u;
                    heap.push(Reverse((Key(nd.to_bits()), v)));
                }
            }
        }
        if !dist[1].is_finite() {
            return Err(PlanError::NoPath { expanded });
        }
        let mut path = vec![nodes[1]];
        let mut i = 1;
        while i != 0 {
            i = prev[i];
            path.push(nodes[i]);
        }
        path.reverse();
        if self.smoothing {
            path = crate::smooth::shortcut(&path, checker, &mut rng);
        }
        Ok(Plan {
            path,
            iterations: n - 2,
            ..Plan::default()
        })
    }
}
