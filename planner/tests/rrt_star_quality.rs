//! RRT* must improve on RRT: over seeds 0..5 on both rooms, the median RRT* path is shorter
//! than the median RRT path (RRT stops at its first solution; RRT* keeps rewiring).

use std::path::Path;

use vtolflock_common::map::{Cell, load_map};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::harness::median;
use vtolflock_planner::metrics::path_metrics;
use vtolflock_planner::rrt::{Rrt, RrtStar};
use vtolflock_planner::{Planner, Problem};

const MAPS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/maps/");

#[test]
fn rrt_star_is_shorter_than_rrt_in_the_median() {
    for (name, (sy, sx), (gy, gx)) in [
        ("room1.map", (70, 70), (400, 400)),
        ("room2.map", (140, 260), (260, 140)),
    ] {
        let (grid, _) = load_map(&Path::new(MAPS).join(name), 1.0).unwrap();
        let problem = Problem {
            start: grid.cell_center(Cell::new(sx, sy)),
            goal: grid.cell_center(Cell::new(gx, gy)),
        };
        let params = CheckerParams {
            robot_radius_m: 0.25,
        };
        let checker = CollisionChecker::new(grid, params).unwrap();
        let len = |p: &dyn Planner| -> f64 {
            let v: Vec<f64> = (0..5)
                .map(|s| path_metrics(&p.plan(&checker, &problem, s).unwrap().path).length_m)
                .collect();
            median(&v).unwrap()
        };
        let (a, b) = (len(&Rrt::default()), len(&RrtStar::default()));
        eprintln!("{name}: RRT {a:.3} m, RRT* {b:.3} m");
        assert!(b < a, "{name}: RRT* {b} not shorter than RRT {a}");
    }
}
