//! The FCE goal planner in closed loop with the simulated laser, on maps built for one behaviour
//! each: an open room, a trap that a memoryless escape cannot leave, and the rehearsal that picks
//! the short way round a wall.

use nalgebra::Point2;
use vtolflock_common::map::OccupancyGrid;
use vtolflock_planner::astar::AStar;
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::fce_goal::Escape;
use vtolflock_planner::fce_planner::FcePlanner;
use vtolflock_planner::metrics::path_metrics;
use vtolflock_planner::{Planner, Problem};

/// A `w × h` m map of 0.05 m cells with a one-cell border and the cells `blocked(x_m, y_m)`
/// (cell centres, world frame) blocked.
fn map(w: f64, h: f64, blocked: impl Fn(f64, f64) -> bool) -> CollisionChecker {
    let (cw, ch) = ((w / 0.05) as usize, (h / 0.05) as usize);
    let grid = OccupancyGrid::from_fn(cw, ch, 0.05, |c| {
        let (x, y) = (
            (c.x as f64 + 0.5) * 0.05,
            ((ch - 1 - c.y) as f64 + 0.5) * 0.05,
        );
        c.x == 0 || c.y == 0 || c.x == cw - 1 || c.y == ch - 1 || blocked(x, y)
    })
    .unwrap();
    let params = CheckerParams {
        robot_radius_m: 0.2,
    };
    CollisionChecker::new(grid, params).unwrap()
}

#[test]
fn in_an_open_room_it_goes_straight_and_refuses_nothing() {
    let checker = map(6.0, 4.0, |_, _| false);
    let problem = Problem {
        start: Point2::new(1.0, 1.0),
        goal: Point2::new(5.0, 3.0),
    };
    let plan = FcePlanner::default().plan(&checker, &problem, 0).unwrap();
    let straight = (problem.goal - problem.start).norm();
    let length = path_metrics(&plan.path).length_m;
    assert_eq!(plan.refused_steps, 0);
    assert!(length < 1.05 * straight, "{length} m for {straight} m");
    assert_eq!(checker.first_collision(&plan.path), None);
    assert_eq!(plan.path.last(), Some(&problem.goal));
}

/// A cup open to the left, the start inside it, the goal beyond its bottom on the right.
fn cup() -> (CollisionChecker, Problem) {
    let checker = map(10.0, 6.0, |x, y| {
        let bottom = (6.0..6.2).contains(&x) && (1.5..4.5).contains(&y);
        let sides = (3.0..6.2).contains(&x) && ((1.3..1.5).contains(&y) || (4.5..4.7).contains(&y));
        bottom || sides
    });
    let problem = Problem {
        start: Point2::new(4.5, 3.0),
        goal: Point2::new(8.5, 3.0),
    };
    (checker, problem)
}

/// The default planner, or another escape, with a budget of 3 000 steps (150 m).
fn planner(escape: Escape) -> FcePlanner {
    FcePlanner {
        max_steps: 3_000,
        ..FcePlanner::with_escape(escape)
    }
}

#[test]
fn wall_following_leaves_a_cup() {
    let (checker, problem) = cup();
    let plan = planner(Escape::WallFollow)
        .plan(&checker, &problem, 0)
        .unwrap();
    assert_eq!(checker.first_collision(&plan.path), None);
    // To the cup's bottom (1.3 m, where d is refused), along it and the inner side to the mouth
    // and round the outside: a reactive planner has to find the bottom before it goes round, so
    // it pays about twice that first 1.3 m over A*'s 9.35 m.
    let length = path_metrics(&plan.path).length_m;
    let shortest = path_metrics(&AStar.plan(&checker, &problem, 0).unwrap().path).length_m;
    assert!(length < shortest + 4.0, "{length} m, A* {shortest} m");
    assert!(plan.refused_steps >= 1);
}

#[test]
fn a_block_on_the_goal_line_stalls_the_memoryless_escape_but_not_wall_following() {
    // A 3 m square block whose corners lie on the straight line from start to goal, as the
    // central block of room 2 does.
    let checker = map(10.0, 10.0, |x, y| {
        (3.5..6.5).contains(&x) && (3.5..6.5).contains(&y)
    });
    let problem = Problem {
        start: Point2::new(8.0, 8.0),
        goal: Point2::new(2.0, 2.0),
    };
    let plan = planner(Escape::WallFollow)
        .plan(&checker, &problem, 0)
        .unwrap();
    let length = path_metrics(&plan.path).length_m;
    // Round one corner: 2 · √(1.75² + 4.75²) ≈ 10.1 m.
    assert!(length < 11.0, "{length} m");
    let slide = planner(Escape::Slide).plan(&checker, &problem, 0);
    assert!(slide.is_err(), "{slide:?}");
}

#[test]
fn rehearsal_takes_the_short_way_round_a_wall() {
    // A long wall across the room, x = 3, from y = 0.5 up to y = 8.5; its near end is at the top.
    let checker = map(6.0, 9.0, |x, y| {
        (3.0..3.2).contains(&x) && (0.5..8.5).contains(&y)
    });
    for (start, goal) in [
        (Point2::new(1.0, 5.5), Point2::new(5.0, 5.5)),
        (Point2::new(5.0, 6.0), Point2::new(1.0, 6.5)),
    ] {
        let problem = Problem { start, goal };
        let plan = planner(Escape::WallFollow)
            .plan(&checker, &problem, 0)
            .unwrap();
        let top = plan.path.iter().map(|p| p.y).fold(f64::MIN, f64::max);
        assert!(top > 8.5, "went over the top: highest y {top}");
        let length = path_metrics(&plan.path).length_m;
        assert!(length < 12.0, "{start} → {goal}: {length} m");
    }
}

#[test]
fn every_escape_is_deterministic() {
    let (checker, problem) = cup();
    for escape in Escape::ALL {
        let p = planner(escape);
        let (a, b) = (p.plan(&checker, &problem, 0), p.plan(&checker, &problem, 7));
        match (a, b) {
            (Ok(a), Ok(b)) => {
                let bits = |v: &[Point2<f64>]| {
                    v.iter()
                        .map(|q| (q.x.to_bits(), q.y.to_bits()))
                        .collect::<Vec<_>>()
                };
                assert_eq!(bits(&a.path), bits(&b.path), "{}", escape.name());
                assert_eq!(a.refused_steps, b.refused_steps);
            }
            (Err(a), Err(b)) => assert_eq!(a, b, "{}", escape.name()),
            (a, b) => panic!("{}: {a:?} vs {b:?}", escape.name()),
        }
    }
}
