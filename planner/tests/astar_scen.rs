//! A* against the Moving AI `.scen` optimal lengths (Sturtevant 2012), to 1e-6.
//!
//! The normal suite runs a fixed seeded sample of 200 problems per file; the ignored test runs
//! every problem: `cargo test -p vtolflock-planner --release --test astar_scen -- --ignored`.

use std::path::Path;

use nalgebra::Point2;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use vtolflock_common::map::{Scenario, load_map, load_scen};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::metrics::path_metrics;
use vtolflock_planner::{Planner, Problem, astar::AStar};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/movingai/");

fn load(map: &str) -> (CollisionChecker, Vec<Scenario>) {
    let (grid, _) = load_map(&Path::new(DATA).join(map), 1.0).unwrap();
    let scen = load_scen(&Path::new(DATA).join(format!("{map}.scen"))).unwrap();
    (
        CollisionChecker::new(grid, CheckerParams::default()).unwrap(),
        scen,
    )
}

fn check(map: &str, sample_size: Option<usize>) {
    let (checker, scen) = load(map);
    let indices: Vec<usize> = match sample_size {
        Some(k) => {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let mut v = sample(&mut rng, scen.len(), k).into_vec();
            v.sort_unstable();
            v
        }
        None => (0..scen.len()).collect(),
    };
    let grid = checker.grid();
    for i in indices {
        let s = &scen[i];
        assert_eq!((s.width, s.height), (grid.width(), grid.height()));
        let problem = Problem {
            start: grid.cell_center(s.start),
            goal: grid.cell_center(s.goal),
        };
        let plan = AStar.plan(&checker, &problem, 0).unwrap();
        let len = path_metrics(&plan.path).length_m;
        assert!(
            (len - s.optimal_length).abs() < 1e-6,
            "{map} problem {i}: A* {len} vs optimal {}",
            s.optimal_length
        );
        assert_eq!(
            checker.first_collision(&plan.path),
            None,
            "{map} problem {i}"
        );
        assert_eq!(plan.path.first(), Some(&problem.start));
        assert_eq!(plan.path.last(), Some(&problem.goal));
        let _: &Point2<f64> = &plan.path[0];
    }
}

#[test]
fn astar_matches_scen_sample_8room() {
    check("8room_000.map", Some(200));
}

#[test]
fn astar_matches_scen_sample_arena2() {
    check("arena2.map", Some(200));
}

#[test]
#[ignore = "all 3,050 problems; run with --release -- --ignored"]
fn astar_matches_scen_all() {
    check("8room_000.map", None);
    check("arena2.map", None);
}
