//! The mission planner in closed loop with the simulated laser, without IPC: pose = the current
//! waypoint, heading = direction of the last move, one scan per step.

use std::path::Path;

use nalgebra::Point2;
use vtolflock_common::map::{ClearanceMap, OccupancyGrid, Pose2, load_map, scan};
use vtolflock_planner::mission::{MissionError, MissionParams, MissionPlanner};

/// Runs the loop; returns every waypoint (start first) and the step at which the goal was reached.
fn fly(
    grid: &OccupancyGrid,
    start: Point2<f64>,
    params: MissionParams,
    budget: usize,
) -> (Vec<Point2<f64>>, Option<usize>, u64) {
    let mut planner = MissionPlanner::new(grid.clone(), start, params).unwrap();
    let mut ranges = vec![0.0f32; params.laser.beam_count];
    let mut path = vec![start];
    for k in 0..budget {
        let p = planner.waypoint();
        let pose = Pose2 {
            position: p,
            heading_rad: planner.heading_rad(),
        };
        scan(grid, pose, &params.laser, &mut ranges).unwrap();
        let w = planner.step(&ranges, pose);
        if !w.refused && w.target != p {
            path.push(w.target);
        }
        if w.goal_reached {
            return (path, Some(k + 1), planner.refused_steps());
        }
    }
    (path, None, planner.refused_steps())
}

/// Every accepted segment keeps `clearance` (exact distance, sampled every 1 mm).
fn assert_clear(grid: &OccupancyGrid, path: &[Point2<f64>], clearance: f64) {
    let map = ClearanceMap::new(grid);
    let mut worst = f64::INFINITY;
    for w in path.windows(2) {
        let n = (((w[1] - w[0]).norm() / 1e-3).ceil() as usize).max(1);
        for i in 0..=n {
            let p = w[0] + (w[1] - w[0]) * (i as f64 / n as f64);
            worst = worst.min(map.clearance_m(p));
        }
    }
    assert!(worst >= clearance, "min clearance {worst} < {clearance}");
    eprintln!("min clearance along the path: {worst:.3} m");
}

fn run_case(grid: &OccupancyGrid, start: Point2<f64>, goal: Point2<f64>, budget: usize) {
    let params = MissionParams {
        goal,
        clearance_m: 0.6,
        ..MissionParams::default()
    };
    let (path, reached, refused) = fly(grid, start, params, budget);
    eprintln!(
        "{start} → {goal}: reached at step {reached:?}, {} moves, {refused} refused",
        path.len() - 1
    );
    let steps = reached.expect("goal not reached within the budget");
    assert!(steps <= budget);
    assert_clear(grid, &path, 0.6);
    let (again, reached_again, _) = fly(grid, start, params, budget);
    assert_eq!(reached_again, reached);
    assert_eq!(again.len(), path.len());
    for (a, b) in path.iter().zip(&again) {
        assert_eq!(a.x.to_bits(), b.x.to_bits());
        assert_eq!(a.y.to_bits(), b.y.to_bits());
    }
}

fn data(rel: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

#[test]
fn room2_paper_start_to_goal() {
    let (grid, _) = load_map(&data("data/maps/room2.map"), 0.05).unwrap();
    // The paper's pixels (row 140, col 260) → (row 260, col 140), in world metres.
    run_case(&grid, Point2::new(13.0, 13.0), Point2::new(7.0, 7.0), 2000);
}

#[test]
fn arena2_across() {
    let (grid, _) = load_map(&data("data/movingai/arena2.map"), 0.25).unwrap();
    run_case(&grid, ARENA2_START, ARENA2_GOAL, 6000);
}

const ARENA2_START: Point2<f64> = Point2::new(17.6, 29.1);
const ARENA2_GOAL: Point2<f64> = Point2::new(22.0, 26.0);

#[test]
fn arena2_long_crossing_that_was_a_dead_end() {
    // Before the escape remembered anything, FCE with a goal pull ran into a dead end on this
    // crossing and stayed there (thousands of refused frames).
    let (grid, _) = load_map(&data("data/movingai/arena2.map"), 0.25).unwrap();
    run_case(&grid, ARENA2_START, Point2::new(48.9, 30.1), 8000);
}

#[test]
fn the_process_plans_with_the_planners_default_parameters() {
    use vtolflock_common::reference::Reference;
    use vtolflock_common::scenario::Scenario;
    use vtolflock_planner::fce_goal::FceGoalParams;
    let s = Scenario::from_path(&data("deploy/scenarios/room-mission.toml")).unwrap();
    let m = s.mission.clone().unwrap();
    let Reference::Planner { start } = s.reference else {
        panic!("room-mission has a planner reference");
    };
    let planner = vtolflock_planner::process::mission_planner(&s, &m, start).unwrap();
    // What the scenario sets (goal bias, goal radius, the step from speed and scan rate)
    // differs; the rest is plan-bench's planner.
    let expected = FceGoalParams {
        goal_bias: m.goal_bias,
        goal_radius_m: m.goal_radius_m,
        step_m: m.speed_m_s / m.scan_rate_hz,
        ..FceGoalParams::default()
    };
    assert_eq!(*planner.planner_params(), expected);
}

#[test]
fn wall_with_a_door() {
    // 8 m × 6 m of 0.05 m cells; a wall at x ∈ [4.0, 4.2] with a 2 m door at y ∈ [2, 4].
    let grid = OccupancyGrid::from_fn(160, 120, 0.05, |c| {
        let y_up = 119 - c.y;
        (80..84).contains(&c.x) && !(40..80).contains(&y_up)
    })
    .unwrap();
    run_case(&grid, Point2::new(1.5, 1.2), Point2::new(6.5, 4.8), 2000);
}

#[test]
fn rejects_blocked_start_and_bad_parameters() {
    let grid = OccupancyGrid::from_fn(40, 40, 0.1, |c| c.x == 20).unwrap();
    let params = MissionParams {
        goal: Point2::new(3.0, 2.0),
        ..MissionParams::default()
    };
    assert!(matches!(
        MissionPlanner::new(grid.clone(), Point2::new(2.05, 2.0), params),
        Err(MissionError::StartBlocked { .. })
    ));
    assert!(matches!(
        MissionPlanner::new(grid.clone(), Point2::new(-1.0, 2.0), params),
        Err(MissionError::StartOffMap { .. })
    ));
    let mut bad = params;
    bad.planner.goal_bias = f64::NAN;
    assert!(matches!(
        MissionPlanner::new(grid.clone(), Point2::new(1.0, 2.0), bad),
        Err(MissionError::BadParameter {
            field: "goal_bias",
            ..
        })
    ));
    let far = MissionParams {
        goal: Point2::new(9.0, 9.0),
        ..params
    };
    assert!(matches!(
        MissionPlanner::new(grid, Point2::new(1.0, 2.0), far),
        Err(MissionError::GoalOffMap { .. })
    ));
}
