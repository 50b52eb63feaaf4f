//! Every planner on our two room maps (data/maps/) with the paper's start and goal pixels:
//! every returned path is collision-free under the shared checker and joins start to goal, and
//! seeded runs repeat exactly (compared bit for bit).

use std::path::Path;

use nalgebra::Point2;
use vtolflock_common::map::{Cell, load_map};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::{PlanError, PlannerKind, Problem};

const MAPS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/maps/");

/// Room 1: (Y,X) (70,70) → (400,400); Room 2: (Y,X) (140,260) → (260,140) (paper Tables 1–2).
fn rooms() -> Vec<(&'static str, CollisionChecker, Problem)> {
    [
        ("room1.map", (70, 70), (400, 400)),
        ("room2.map", (140, 260), (260, 140)),
    ]
    .into_iter()
    .map(|(name, (sy, sx), (gy, gx))| {
        let (grid, _) = load_map(&Path::new(MAPS).join(name), 1.0).unwrap();
        let problem = Problem {
            start: grid.cell_center(Cell::new(sx, sy)),
            goal: grid.cell_center(Cell::new(gx, gy)),
        };
        let params = CheckerParams {
            robot_radius_m: 0.25,
        };
        (name, CollisionChecker::new(grid, params).unwrap(), problem)
    })
    .collect()
}

fn bits(path: &[Point2<f64>]) -> Vec<(u64, u64)> {
    path.iter()
        .map(|p| (p.x.to_bits(), p.y.to_bits()))
        .collect()
}

#[test]
fn every_path_is_collision_free_and_seeded_runs_repeat() {
    for (name, checker, problem) in rooms() {
        for kind in PlannerKind::ALL {
            let planner = kind.build_default();
            for seed in [1, 2] {
                let a = planner.plan(&checker, &problem, seed);
                let b = planner.plan(&checker, &problem, seed);
                match (&a, &b) {
                    (Ok(a), Ok(b)) => {
                        assert_eq!(bits(&a.path), bits(&b.path), "{name} {kind:?} seed {seed}");
                        assert_eq!(a.refused_steps, b.refused_steps);
                        assert_eq!(checker.first_collision(&a.path), None, "{name} {kind:?}");
                        assert_eq!(a.path.first(), Some(&problem.start));
                        if kind != PlannerKind::Fce {
                            assert_eq!(a.path.last(), Some(&problem.goal), "{name} {kind:?}");
                        } else {
                            let end = a.path.last().unwrap();
                            assert!((end - problem.goal).norm() <= 0.25, "{name} fce end");
                        }
                        eprintln!(
                            "{name} {kind:?} seed {seed}: {} points, {} refused steps",
                            a.path.len(),
                            a.refused_steps
                        );
                    }
                    (Err(a), Err(b)) => {
                        assert_eq!(a, b, "{name} {kind:?} seed {seed}");
                        eprintln!("{name} {kind:?} seed {seed}: {a}");
                    }
                    _ => panic!("{name} {kind:?} seed {seed}: runs differ: {a:?} vs {b:?}"),
                }
                // The complete and sampling baselines must solve these rooms.
                if matches!(
                    kind,
                    PlannerKind::AStar | PlannerKind::Prm | PlannerKind::Rrt | PlannerKind::RrtStar
                ) {
                    assert!(a.is_ok(), "{name} {kind:?} seed {seed}: {a:?}");
                }
            }
        }
    }
}

#[test]
fn different_seeds_give_different_sampling_paths() {
    let (_, checker, problem) = rooms().remove(0);
    for kind in [PlannerKind::Rrt, PlannerKind::Prm] {
        let p = kind.build_default();
        let a = p.plan(&checker, &problem, 1).unwrap();
        let b = p.plan(&checker, &problem, 2).unwrap();
        assert_ne!(
            bits(&a.path),
            bits(&b.path),
            "{kind:?}: the seed must matter"
        );
    }
}

#[test]
fn blocked_or_off_map_queries_are_clear_errors() {
    let (_, checker, problem) = rooms().remove(0);
    let wall = checker.grid().cell_center(Cell::new(100, 204));
    let off = Point2::new(-1.0, 3.0);
    for kind in PlannerKind::ALL {
        let p = kind.build_default();
        let e = p
            .plan(
                &checker,
                &Problem {
                    start: wall,
                    ..problem
                },
                0,
            )
            .unwrap_err();
        assert!(matches!(e, PlanError::StartBlocked { .. }), "{kind:?}: {e}");
        let e = p
            .plan(
                &checker,
                &Problem {
                    goal: off,
                    ..problem
                },
                0,
            )
            .unwrap_err();
        assert!(matches!(e, PlanError::GoalOffMap { .. }), "{kind:?}: {e}");
    }
}
