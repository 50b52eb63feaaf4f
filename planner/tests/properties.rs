//! Property tests on random maps, problems, poses and scan windows (strategies in
//! `strategies/mod.rs`):
//! - A* is optimal: its cost equals an independent Dijkstra's on the same rules;
//! - every path of every planner is collision-free at the robot radius, by a brute-force
//!   inflation that shares no code with the checker, and joins start to goal;
//! - the shared checker's segment test is exact: a segment is free exactly when it meets no
//!   inflated cell, by a brute-force clip against every cell;
//! - the distance field equals a brute force, and the skipping laser reads the same bits as the
//!   plain one;
//! - FCE's fast (Gram + Jacobi) and streaming (incremental Gram + power iteration) eigenvectors
//!   agree with the naive 361 × 361 decomposition;
//! - shortcut smoothing keeps a path free, its ends fixed and never makes it longer.

mod strategies;

use nalgebra::{DMatrix, Point2, SymmetricEigen};
use proptest::prelude::*;
use strategies::{GridSpec, fractions, grid_spec, point, pose, snap, window};
use vtolflock_common::map::{
    Cell, DistanceField, LaserBeams, LaserParams, OccupancyGrid, scan, scan_skipping,
};
use vtolflock_planner::apf::Apf;
use vtolflock_planner::astar::AStar;
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::fce::{Centring, FceParams, FceSolver, FceStepper, naive_top_eigenvector};
use vtolflock_planner::fce_planner::FcePlanner;
use vtolflock_planner::metrics::path_metrics;
use vtolflock_planner::prm::Prm;
use vtolflock_planner::rrt::{Rrt, RrtStar};
use vtolflock_planner::{Planner, Problem};

/// Inflated flags by brute force: a cell is blocked when its centre is within `radius_cells` of
/// the centre of a blocked cell or of the ring of cells around the map.
fn brute_inflated(g: &OccupancyGrid, radius_cells: f64) -> Vec<bool> {
    let (w, h) = (g.width() as i64, g.height() as i64);
    let blocked: Vec<(i64, i64)> = (-1..=h)
        .flat_map(|y| (-1..=w).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            x < 0 || y < 0 || x >= w || y >= h || g.is_blocked(Cell::new(x as usize, y as usize))
        })
        .collect();
    (0..g.len())
        .map(|i| {
            let c = g.cell_of_index(i);
            let (x, y) = (c.x as i64, c.y as i64);
            blocked.iter().any(|&(bx, by)| {
                (((bx - x).pow(2) + (by - y).pow(2)) as f64).sqrt() <= radius_cells
            })
        })
        .collect()
}

/// Distance from a cell's centre to the nearest blocked cell's centre (or the ring around the
/// map), cells, by brute force.
fn brute_distance_cells(g: &OccupancyGrid, c: Cell) -> f64 {
    let (w, h) = (g.width() as i64, g.height() as i64);
    let (x, y) = (c.x as i64, c.y as i64);
    (-1..=h)
        .flat_map(|by| (-1..=w).map(move |bx| (bx, by)))
        .filter(|&(bx, by)| {
            bx < 0
                || by < 0
                || bx >= w
                || by >= h
                || g.is_blocked(Cell::new(bx as usize, by as usize))
        })
        .map(|(bx, by)| (((bx - x).pow(2) + (by - y).pow(2)) as f64).sqrt())
        .fold(f64::INFINITY, f64::min)
}

/// True when every point of the path, sampled every 0.1 cell, lies on the map in a cell that the
/// brute-force inflation leaves free.
fn brute_path_free(g: &OccupancyGrid, inflated: &[bool], path: &[Point2<f64>]) -> bool {
    let step = 0.1 * g.resolution_m();
    let free = |p: Point2<f64>| g.cell_at(p).is_some_and(|c| !inflated[g.index(c)]);
    path.iter().all(|&p| free(p))
        && path.windows(2).all(|w| {
            let n = ((w[1] - w[0]).norm() / step).ceil().max(1.0) as usize;
            (0..=n).all(|i| free(w[0] + (w[1] - w[0]) * (i as f64 / n as f64)))
        })
}

/// True when the segment meets no inflated cell's square (each shrunk by 1e-9 cells, so that a
/// segment along a shared edge does not count) and both ends lie on the map in free cells.
fn brute_segment_free(
    g: &OccupancyGrid,
    inflated: &[bool],
    a: Point2<f64>,
    b: Point2<f64>,
) -> bool {
    let on_free = |p: Point2<f64>| g.cell_at(p).is_some_and(|c| !inflated[g.index(c)]);
    if !(on_free(a) && on_free(b)) {
        return false;
    }
    let r = g.resolution_m();
    let e = 1e-9 * r;
    (0..g.len()).filter(|&i| inflated[i]).all(|i| {
        let centre = g.cell_center(g.cell_of_index(i));
        let (lo, hi) = (centre.x - r / 2.0 + e, centre.x + r / 2.0 - e);
        let (blo, bhi) = (centre.y - r / 2.0 + e, centre.y + r / 2.0 - e);
        // Liang–Barsky: the parameter interval of the segment inside the square.
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for (p, q) in [
            (-(b.x - a.x), a.x - lo),
            (b.x - a.x, hi - a.x),
            (-(b.y - a.y), a.y - blo),
            (b.y - a.y, bhi - a.y),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    return true;
                }
            } else {
                let t = q / p;
                if p < 0.0 {
                    t0 = t0.max(t);
                } else {
                    t1 = t1.min(t);
                }
            }
        }
        t0 > t1
    })
}

/// Dijkstra on the inflated grid, written apart from A*: 8-connected, √2 diagonals, a diagonal
/// only when both orthogonal neighbours are free. O(V²) with a plain scan for the minimum.
fn dijkstra(g: &OccupancyGrid, inflated: &[bool], s: Cell, t: Cell) -> Option<f64> {
    let (w, h) = (g.width() as i64, g.height() as i64);
    let free =
        |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && !inflated[(y * w + x) as usize];
    let mut dist = vec![f64::INFINITY; g.len()];
    let mut done = vec![false; g.len()];
    dist[g.index(s)] = 0.0;
    loop {
        let u = (0..g.len())
            .filter(|&i| !done[i] && dist[i].is_finite())
            .min_by(|&a, &b| dist[a].total_cmp(&dist[b]))?;
        if u == g.index(t) {
            return Some(dist[u]);
        }
        done[u] = true;
        let (x, y) = ((u % g.width()) as i64, (u / g.width()) as i64);
        for (dx, dy) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (nx, ny) = (x + dx, y + dy);
            if !free(nx, ny) || (dx != 0 && dy != 0 && !(free(x + dx, y) && free(x, y + dy))) {
                continue;
            }
            let cost = if dx != 0 && dy != 0 {
                std::f64::consts::SQRT_2
            } else {
                1.0
            };
            let v = (ny * w + nx) as usize;
            dist[v] = dist[v].min(dist[u] + cost);
        }
    }
}

/// Cost of a cell path under the same rules, in cells.
fn cell_path_cost(cells: &[Cell]) -> f64 {
    cells
        .windows(2)
        .map(|w| {
            if w[0].x != w[1].x && w[0].y != w[1].y {
                std::f64::consts::SQRT_2
            } else {
                1.0
            }
        })
        .sum()
}

fn checker(spec: &GridSpec, radius_cells: f64) -> CollisionChecker {
    let grid = spec.grid();
    let params = CheckerParams {
        robot_radius_m: radius_cells * grid.resolution_m(),
    };
    CollisionChecker::new(grid, params).expect("valid checker")
}

/// The planners with budgets cut for small maps; the code is the planners' own.
fn planners() -> Vec<Box<dyn Planner>> {
    vec![
        Box::new(AStar),
        Box::new(Apf::default()),
        Box::new(Rrt {
            max_iterations: 3_000,
            ..Rrt::default()
        }),
        Box::new(RrtStar {
            iterations: 300,
            ..RrtStar::default()
        }),
        Box::new(Prm {
            samples: 150,
            ..Prm::default()
        }),
        Box::new(FcePlanner {
            max_steps: 1_500,
            ..FcePlanner::default()
        }),
    ]
}

proptest! {
    // Failures are kept in tests/properties.proptest-regressions (relative to the package, where
    // cargo runs the test) and replayed first. A fixed seed: the same cases on every run, so a
    // red CI is a change's doing (a random seed once found the asymmetric segment test on a
    // clean clone); change the seed to search elsewhere.
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_f1c5),
        failure_persistence: Some(Box::new(
            proptest::test_runner::FileFailurePersistence::Direct(
                "tests/properties.proptest-regressions",
            ),
        )),
        ..ProptestConfig::default()
    })]

    #[test]
    fn astar_is_as_short_as_an_independent_dijkstra(
        spec in grid_spec(),
        (s, t) in fractions(),
        radius_cells in prop_oneof![Just(0.0), Just(1.0), Just(2.5)],
    ) {
        let c = checker(&spec, radius_cells);
        let g = c.grid();
        let inflated = brute_inflated(g, radius_cells);
        prop_assert_eq!(c.inflated(), inflated.as_slice());
        let (Some(s), Some(t)) = (snap(g, s, |c| !inflated[g.index(c)]), snap(g, t, |c| !inflated[g.index(c)])) else {
            return Ok(());
        };
        let truth = dijkstra(g, &inflated, s, t);
        match (AStar::search_cells(&c, s, t), truth) {
            (Ok((cells, _)), Some(d)) => {
                prop_assert!((cell_path_cost(&cells) - d).abs() < 1e-9, "A* {} vs Dijkstra {d}", cell_path_cost(&cells));
                prop_assert_eq!((cells[0], cells[cells.len() - 1]), (s, t));
            }
            (Err(_), None) => {}
            (a, d) => prop_assert!(false, "A* {:?} vs Dijkstra {:?}", a.map(|(c, _)| cell_path_cost(&c)), d),
        }
    }

    #[test]
    fn every_planners_path_is_free_at_the_robot_radius(
        spec in grid_spec(),
        (s, t) in fractions(),
        radius_cells in prop_oneof![Just(0.0), Just(1.5), Just(3.0)],
        seed in 0u64..4,
    ) {
        let c = checker(&spec, radius_cells);
        let g = c.grid();
        let inflated = brute_inflated(g, radius_cells);
        let free = |c: Cell| !inflated[g.index(c)];
        let (Some(s), Some(t)) = (snap(g, s, free), snap(g, t, free)) else {
            return Ok(());
        };
        let problem = Problem { start: g.cell_center(s), goal: g.cell_center(t) };
        for p in planners() {
            let Ok(plan) = p.plan(&c, &problem, seed) else { continue };
            prop_assert!(brute_path_free(g, &inflated, &plan.path), "{}: {:?}", p.name(), plan.path);
            prop_assert_eq!(plan.path.first(), Some(&problem.start), "{}", p.name());
            let end = plan.path[plan.path.len() - 1];
            prop_assert!((end - problem.goal).norm() <= 0.25 + 1e-12, "{} ends at {end}", p.name());
        }
    }

    #[test]
    fn the_checkers_segment_test_is_exact(
        spec in grid_spec(),
        radius_cells in prop_oneof![Just(0.0), Just(1.0), Just(2.0)],
        ends in proptest::collection::vec((point(2.0, 2.0), point(2.0, 2.0)), 20),
    ) {
        let c = checker(&spec, radius_cells);
        let g = c.grid();
        let inflated = brute_inflated(g, radius_cells);
        let scale = g.size_m().x.min(g.size_m().y) / 2.0;
        for (a, b) in ends {
            let (a, b) = (Point2::from(a.coords * scale), Point2::from(b.coords * scale));
            prop_assert_eq!(c.segment_free(a, b), brute_segment_free(g, &inflated, a, b), "{} → {}", a, b);
        }
    }

    #[test]
    fn the_segment_test_is_the_same_either_way_round(
        spec in grid_spec(),
        radius_cells in prop_oneof![Just(0.0), Just(1.0), Just(2.0)],
    ) {
        // Between cell centres on the diagonals, where a segment runs through cell corners.
        let c = checker(&spec, radius_cells);
        let g = c.grid();
        for i in 0..g.len() {
            let from = g.cell_of_index(i);
            for (dx, dy) in [(1, 1), (1, -1), (2, 2), (2, -2), (3, 1), (1, 3)] {
                let (Some(x), Some(y)) = (from.x.checked_add_signed(dx), from.y.checked_add_signed(dy)) else {
                    continue;
                };
                if x >= g.width() || y >= g.height() {
                    continue;
                }
                let (a, b) = (g.cell_center(from), g.cell_center(Cell { x, y }));
                prop_assert_eq!(c.segment_free(a, b), c.segment_free(b, a), "{} ↔ {}", a, b);
            }
        }
    }

    #[test]
    fn the_distance_field_is_exact_and_the_skipping_laser_reads_the_same_bits(
        spec in grid_spec(),
        poses in proptest::collection::vec(pose(4.0, 4.0), 8),
        range in prop_oneof![Just(5.0), Just(0.7)],
    ) {
        let g = spec.grid();
        let field = DistanceField::new(&g);
        for i in 0..g.len() {
            let c = g.cell_of_index(i);
            let brute = brute_distance_cells(&g, c);
            prop_assert!((field.cells_at(c) - brute).abs() < 1e-12, "{:?}: {} vs {brute}", c, field.cells_at(c));
        }
        let params = LaserParams { max_range_m: range, beam_count: 91, ..LaserParams::default() };
        let beams = LaserBeams::new(&params);
        let (mut a, mut b) = (vec![0.0f32; 91], vec![0.0f32; 91]);
        let size = g.size_m();
        for p in poses {
            let p = vtolflock_common::map::Pose2::new(p.position.x * size.x / 4.0, p.position.y * size.y / 4.0, p.heading_rad);
            scan(&g, p, &params, &mut a).expect("scan");
            scan_skipping(&g, &field, p, &beams, &mut b).expect("skipping scan");
            let bits = |v: &[f32]| v.iter().map(|r| r.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&a), bits(&b), "{:?}", p);
        }
    }

    #[test]
    fn fast_and_streaming_fce_agree_with_the_naive_eigenvectors(
        w in window(12),
        centring in prop_oneof![Just(Centring::Uncentred), Just(Centring::MeanCentred)],
    ) {
        let angles: Vec<f64> = (0..w.beams)
            .map(|k| -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * k as f64 / (w.beams - 1) as f64)
            .collect();
        let n = w.rows.len();
        let mut stepper = FceStepper::new(FceParams { window_len: n.min(8), centring }, &angles);
        let mut solver = FceSolver::new(n, &angles);
        for (i, row) in w.rows.iter().enumerate() {
            let streamed = stepper.step(row, 0.3 * i as f64);
            let window: Vec<f32> = stepper.rows().to_vec();
            let naive = naive_top_eigenvector(&window, &angles, centring);
            let fast = solver.top_eigenvector(&window, centring).map(|t| (t.eigenvalue, t.direction));
            // Only where the top eigenvalue stands clear is its eigenvector well defined.
            if !top_stands_clear(&window, w.beams, centring) {
                continue;
            }
            let Some((lambda, _, d)) = naive else {
                prop_assert!(fast.is_none() && streamed.is_none(), "naive gave none");
                continue;
            };
            let (fl, fd) = fast.expect("fast");
            prop_assert!((fl - lambda).abs() <= 1e-9 * lambda, "fast λ {fl} vs {lambda}");
            prop_assert!((fd - d).norm() <= 1e-7 * d.norm().max(1.0), "fast d {fd:?} vs {d:?}");
            let s = streamed.expect("streamed");
            prop_assert!((s.eigenvalue - lambda).abs() <= 1e-9 * lambda, "stream λ {} vs {lambda}", s.eigenvalue);
            prop_assert!((s.direction_robot - d).norm() <= 1e-7 * d.norm().max(1.0), "stream d {:?} vs {d:?}", s.direction_robot);
        }
    }

    #[test]
    fn smoothing_keeps_a_prm_path_free_its_ends_fixed_and_never_longer(
        spec in grid_spec(),
        (s, t) in fractions(),
        seed in 0u64..8,
    ) {
        let c = checker(&spec, 1.0);
        let g = c.grid();
        let free = |cell: Cell| c.cell_free(cell);
        let (Some(s), Some(t)) = (snap(g, s, free), snap(g, t, free)) else {
            return Ok(());
        };
        let problem = Problem { start: g.cell_center(s), goal: g.cell_center(t) };
        let raw = Prm { samples: 150, smoothing: false, ..Prm::default() };
        let Ok(plan) = raw.plan(&c, &problem, seed) else { return Ok(()) };
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let smooth = vtolflock_planner::smooth::shortcut(&plan.path, &c, &mut rng);
        prop_assert_eq!(c.first_collision(&smooth), None);
        prop_assert_eq!((smooth[0], smooth[smooth.len() - 1]), (plan.path[0], plan.path[plan.path.len() - 1]));
        prop_assert!(path_metrics(&smooth).length_m <= path_metrics(&plan.path).length_m + 1e-12);
    }
}

/// True when the window's top two eigenvalues differ by more than 1 % of the top.
fn top_stands_clear(rows: &[f32], beams: usize, centring: Centring) -> bool {
    let n = rows.len() / beams;
    if n == 0 || (centring == Centring::MeanCentred && n < 2) {
        return false;
    }
    let mut x = DMatrix::from_row_iterator(n, beams, rows.iter().map(|&r| f64::from(r)));
    if centring == Centring::MeanCentred {
        for k in 0..beams {
            let mean = x.column(k).mean();
            x.column_mut(k).add_scalar_mut(-mean);
        }
    }
    let mut e: Vec<f64> = SymmetricEigen::new(&x * x.transpose())
        .eigenvalues
        .iter()
        .copied()
        .collect();
    e.sort_by(|a, b| b.total_cmp(a));
    let second = e.get(1).copied().unwrap_or(0.0).max(0.0);
    e[0] > 1e-9 && e[0] - second > 0.01 * e[0]
}
