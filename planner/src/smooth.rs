//! Shortcut smoothing of a polyline path on the shared collision checker, as a user of OMPL's
//! `PathSimplifier` expects of a roadmap's path (the paper's Fig 8 shows PRM "smoothed" too).
//!
//! 1. **Random shortcuts** (OMPL's `reduceVertices`, re-implemented from its documentation):
//!    pick a vertex `i` and another `j` at most a third of the path away, both uniformly with the
//!    planner's seeded RNG; when the straight segment `i → j` is free, drop every vertex between
//!    them. Stop after `vertices` attempts, or after `vertices / 2` attempts in a row without a
//!    change.
//! 2. **A greedy pass**: from each kept vertex, jump to the farthest later vertex that a free
//!    segment reaches.
//!
//! Both only ever replace a stretch of the path by a free segment between two of its vertices:
//! the result is collision-free, no longer, and keeps the start and the goal.

use nalgebra::Point2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::checker::CollisionChecker;

/// The smoothed path; see the module docs.
#[must_use]
pub fn shortcut(
    path: &[Point2<f64>],
    checker: &CollisionChecker,
    rng: &mut ChaCha8Rng,
) -> Vec<Point2<f64>> {
    let mut p = path.to_vec();
    let attempts = p.len();
    let patience = (p.len() / 2).max(1);
    let mut idle = 0;
    for _ in 0..attempts {
        if p.len() < 3 || idle >= patience {
            break;
        }
        let last = p.len() - 1;
        let reach = 1 + p.len() / 3;
        let i = rng.random_range(0..=last);
        let j = rng.random_range(i.saturating_sub(reach)..=(i + reach).min(last));
        let (a, b) = (i.min(j), i.max(j));
        if b - a < 2 || !checker.segment_free(p[a], p[b]) {
            idle += 1;
            continue;
        }
        p.drain(a + 1..b);
        idle = 0;
    }
    greedy(&p, checker)
}

/// From each kept vertex, the farthest later vertex a free segment reaches.
fn greedy(path: &[Point2<f64>], checker: &CollisionChecker) -> Vec<Point2<f64>> {
    let Some(&first) = path.first() else {
        return Vec::new();
    };
    let mut out = vec![first];
    let mut i = 0;
    while i + 1 < path.len() {
        // The next vertex is always reachable: it was joined to this one before.
        let j = (i + 2..path.len())
            .rev()
            .find(|&j| checker.segment_free(path[i], path[j]))
            .unwrap_or(i + 1);
        out.push(path[j]);
        i = j;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checker::CheckerParams;
    use crate::metrics::path_metrics;
    use rand::SeedableRng;
    use vtolflock_common::map::OccupancyGrid;

    #[test]
    fn a_detour_in_open_space_becomes_one_segment_and_a_wall_is_kept_round() {
        // 20 × 20 cells of 1 m, a wall at x = 10 for y_up 0..15 (rows 5..20).
        let g = OccupancyGrid::from_fn(20, 20, 1.0, |c| c.x == 10 && c.y >= 5).unwrap();
        let checker = CollisionChecker::new(g, CheckerParams::default()).unwrap();
        let zigzag: Vec<Point2<f64>> = [(2.5, 2.5), (4.5, 8.5), (6.5, 3.5), (8.5, 9.5)]
            .map(|(x, y)| Point2::new(x, y))
            .to_vec();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = shortcut(&zigzag, &checker, &mut rng);
        assert_eq!(s, vec![zigzag[0], zigzag[3]]);
        // Round the wall's top end (y_up 15..20 is free): start and goal on either side.
        let round: Vec<Point2<f64>> = [
            (5.5, 2.5),
            (6.5, 8.5),
            (8.5, 17.5),
            (10.5, 17.5),
            (12.5, 17.5),
            (13.5, 8.5),
            (15.5, 2.5),
        ]
        .map(|(x, y)| Point2::new(x, y))
        .to_vec();
        let s = shortcut(&round, &checker, &mut rng);
        assert_eq!(checker.first_collision(&s), None);
        assert_eq!((s[0], s[s.len() - 1]), (round[0], round[6]));
        assert!(s.len() >= 3, "the wall needs a corner: {s:?}");
        assert!(path_metrics(&s).length_m < path_metrics(&round).length_m);
    }
}
