//! `vtolflock plan`: run planners on every problem of a Moving AI `.scen` file.
//!
//! Output: one JSON array of rows `{index, planner, start, goal, success, length, optimal,
//! time_us, turning_max, turning_total, peak_bytes, error}`, to `--json OUT` or else to stdout.
//! `start`/`goal` are `[x, y]` cells (x column, y row from the top); `length` and `optimal` are
//! in cells for the default `--resolution-m 1`; `turning_max` is rad per cell (rad/m),
//! `turning_total` rad; `peak_bytes` is the heap peak of the planner call. A start or goal off the
//! map or in an obstacle gives `success: false` and an `error` text for that row; the command
//! goes on. A per-planner summary goes to stderr.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_common::map::{Cell, load_map, load_scen};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::harness::{median, run};
use vtolflock_planner::{PlannerKind, Problem};

/// Arguments of `vtolflock plan`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Moving AI (or vtolflock) map file.
    #[arg(long)]
    pub map: PathBuf,
    /// Moving AI `.scen` file for that map.
    #[arg(long)]
    pub scen: PathBuf,
    /// Planner: astar, apf, rrt, rrtstar, prm, fce, or all.
    #[arg(long, default_value = "astar")]
    pub planner: String,
    /// Write the JSON array here instead of stdout.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Metres per cell for a Moving AI map (a vtolflock map carries its own).
    #[arg(long, default_value_t = 1.0)]
    pub resolution_m: f64,
    /// Robot radius for the shared collision checker, m (0 = Moving AI rules).
    #[arg(long, default_value_t = 0.0)]
    pub robot_radius_m: f64,
    /// Seed of the sampling planners.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Solve only the first N problems.
    #[arg(long)]
    pub limit: Option<usize>,
}

/// One JSON row.
#[derive(Debug, Serialize)]
struct Row {
    index: usize,
    planner: &'static str,
    start: [usize; 2],
    goal: [usize; 2],
    success: bool,
    length: f64,
    optimal: f64,
    time_us: f64,
    turning_max: f64,
    turning_total: f64,
    peak_bytes: Option<u64>,
    error: Option<String>,
}

pub fn execute(args: Args) -> Result<()> {
    let kinds: Vec<PlannerKind> = if args.planner == "all" {
        PlannerKind::ALL.to_vec()
    } else {
        vec![PlannerKind::from_name(&args.planner).with_context(|| {
            format!(
                "--planner: unknown planner `{}` (astar, apf, rrt, rrtstar, prm, fce, all)",
                args.planner
            )
        })?]
    };
    let (grid, _) = load_map(&args.map, args.resolution_m).context("loading --map")?;
    let scen = load_scen(&args.scen).context("loading --scen")?;
    let params = CheckerParams {
        robot_radius_m: args.robot_radius_m,
        ..CheckerParams::default()
    };
    let checker = CollisionChecker::new(grid, params).context("building the collision checker")?;
    let grid = checker.grid();
    let planners: Vec<_> = kinds.iter().map(|k| k.build_default()).collect();
    let n = args.limit.unwrap_or(scen.len()).min(scen.len());
    let mut rows = Vec::with_capacity(n * planners.len());
    for (index, s) in scen.iter().take(n).enumerate() {
        let off = |c: Cell, what: &str| {
            (!grid.contains(c)).then(|| {
                format!(
                    "{what} cell ({}, {}) is off the {}×{} map",
                    c.x,
                    c.y,
                    grid.width(),
                    grid.height()
                )
            })
        };
        let off_map = off(s.start, "start").or_else(|| off(s.goal, "goal"));
        for p in &planners {
            let mut row = Row {
                index,
                planner: p.name(),
                start: [s.start.x, s.start.y],
                goal: [s.goal.x, s.goal.y],
                success: false,
                length: 0.0,
                optimal: s.optimal_length,
                time_us: 0.0,
                turning_max: 0.0,
                turning_total: 0.0,
                peak_bytes: None,
                error: off_map.clone(),
            };
            if off_map.is_none() {
                let problem = Problem {
                    start: grid.cell_center(s.start),
                    goal: grid.cell_center(s.goal),
                };
                let r = run(p.as_ref(), &checker, &problem, args.seed);
                row.success = r.success;
                row.length = r.metrics.length_m / grid.resolution_m();
                row.time_us = r.time_us;
                row.turning_max = r.metrics.turning_max_rad_per_m;
                row.turning_total = r.metrics.turning_total_rad;
                row.peak_bytes = r.peak_bytes;
                row.error = r.error;
            }
            rows.push(row);
        }
    }
    let json = serde_json::to_string_pretty(&rows)?;
    match &args.json {
        Some(path) => {
            std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
        }
        None => println!("{json}"),
    }
    eprintln!("| planner | solved | median time µs | median length / optimal |");
    eprintln!("|---|---|---|---|");
    for p in &planners {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.planner == p.name()).collect();
        let ok: Vec<&&Row> = mine.iter().filter(|r| r.success).collect();
        let t: Vec<f64> = ok.iter().map(|r| r.time_us).collect();
        let ratio: Vec<f64> = ok
            .iter()
            .filter(|r| r.optimal > 0.0)
            .map(|r| r.length / r.optimal)
            .collect();
        eprintln!(
            "| {} | {}/{} | {:.1} | {:.4} |",
            p.name(),
            ok.len(),
            mine.len(),
            median(&t).unwrap_or(f64::NAN),
            median(&ratio).unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
