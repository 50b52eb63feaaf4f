//! The FCE goal planner's escapes measured side by side (docs/planners.md, "Choosing the
//! escape"): on seeded random problems in our two rooms (robot radius 0.25 m) and on a sample of
//! the Moving AI problems (read at 0.05 m per cell, point robot). Prints, per escape and problem
//! set, the problems solved, the median and 90th percentile of length / A*'s length, and the
//! median planning time per problem (the simulated laser excluded; it is the same for all).
//!
//! `cargo bench -p vtolflock-planner --bench fce_escape [-- PROBLEMS [ESCAPE...]]` (default 40
//! problems per set, every escape)

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vtolflock_common::map::{Cell, load_map, load_scen};
use vtolflock_planner::astar::AStar;
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::fce_goal::Escape;
use vtolflock_planner::fce_planner::FcePlanner;
use vtolflock_planner::harness::{median, run};
use vtolflock_planner::{Planner, Problem};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/");

/// A named problem set on one checker.
struct Set {
    name: String,
    checker: CollisionChecker,
    problems: Vec<Problem>,
}

/// `count` seeded start/goal pairs in free cells, at least 3 m apart, that A* connects.
fn random_problems(checker: &CollisionChecker, count: usize, seed: u64) -> Vec<Problem> {
    let g = checker.grid();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let cell = |rng: &mut ChaCha8Rng| loop {
        let c = Cell::new(
            rng.random_range(0..g.width()),
            rng.random_range(0..g.height()),
        );
        if checker.cell_free(c) {
            return g.cell_center(c);
        }
    };
    while out.len() < count {
        let p = Problem {
            start: cell(&mut rng),
            goal: cell(&mut rng),
        };
        if (p.goal - p.start).norm() >= 3.0 && AStar.plan(checker, &p, 0).is_ok() {
            out.push(p);
        }
    }
    out
}

fn sets(count: usize) -> Result<Vec<Set>, Box<dyn std::error::Error>> {
    let mut sets = Vec::new();
    for (i, room) in ["room1", "room2"].into_iter().enumerate() {
        let (grid, _) = load_map(&Path::new(DATA).join(format!("maps/{room}.map")), 1.0)?;
        let params = CheckerParams {
            robot_radius_m: 0.25,
        };
        let checker = CollisionChecker::new(grid, params)?;
        let problems = random_problems(&checker, count, 100 + i as u64);
        sets.push(Set {
            name: format!("{room} random"),
            checker,
            problems,
        });
    }
    for map in ["arena2.map", "8room_000.map"] {
        let file = Path::new(DATA).join("movingai").join(map);
        let (grid, _) = load_map(&file, 0.05)?;
        let scen = load_scen(&file.with_extension("map.scen"))?;
        let checker = CollisionChecker::new(grid, CheckerParams::default())?;
        let g = checker.grid();
        let stride = (scen.len() / count).max(1);
        let problems = scen
            .iter()
            .step_by(stride)
            .take(count)
            .map(|s| Problem {
                start: g.cell_center(s.start),
                goal: g.cell_center(s.goal),
            })
            .collect();
        sets.push(Set {
            name: map.trim_end_matches(".map").to_owned(),
            checker,
            problems,
        });
    }
    Ok(sets)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let count: usize = match args.first() {
        Some(a) => a.parse()?,
        None => 40,
    };
    let escapes: Vec<Escape> = if args.len() > 1 {
        args[1..]
            .iter()
            .map(|n| Escape::from_name(n).ok_or(format!("unknown escape `{n}`")))
            .collect::<Result<_, _>>()?
    } else {
        Escape::ALL.to_vec()
    };
    println!(
        "| problems | escape | solved | median length / A* | p90 length / A* | median planning ms |"
    );
    println!("|---|---|---|---|---|---|");
    for set in sets(count)? {
        let optimal: Vec<f64> = set
            .problems
            .iter()
            .map(|p| run(&AStar, &set.checker, p, 0).metrics.length_m)
            .collect();
        for &escape in &escapes {
            let planner = FcePlanner::with_escape(escape);
            let mut ratios = Vec::new();
            let mut times = Vec::new();
            for (p, opt) in set.problems.iter().zip(&optimal) {
                let r = run(&planner, &set.checker, p, 0);
                if r.success {
                    ratios.push(r.metrics.length_m / opt);
                    times.push(r.planning_time_us / 1e3);
                }
            }
            ratios.sort_by(f64::total_cmp);
            let rank = ((0.9 * ratios.len() as f64).ceil() as usize).saturating_sub(1);
            let p90 = ratios.get(rank).copied().unwrap_or(f64::NAN);
            println!(
                "| {} | {} | {}/{} | {:.3} | {p90:.3} | {:.2} |",
                set.name,
                escape.name(),
                ratios.len(),
                set.problems.len(),
                median(&ratios).unwrap_or(f64::NAN),
                median(&times).unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}
