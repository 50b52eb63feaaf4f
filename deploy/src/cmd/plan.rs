//! `vtolflock plan`: run planners on the problems of a Moving AI `.scen` file.
//!
//! The map and problems come from `--map FILE --scen FILE`, or from a set built into the binary
//! (`--set arena2|8room_000`, [`crate::data`]). `--limit N` takes the first N problems, `--sample
//! N` N problems spread evenly over the file (problem `⌊i · len / N⌋` for `i < N`). stdout: a table per planner
//! (problems solved, median time, median and 90th percentile of length / optimal), or with
//! `--format json` one JSON array of rows (`--json OUT` writes the rows to a file as well):
//!
//! `{index, planner, start, goal, success, length_cells, optimal_cells, time_us,
//! planning_time_us, turning_max_rad_per_m, turning_total_rad, refused_steps, peak_bytes,
//! error}`, one per problem and planner. `index` is the problem's position in the `.scen` file
//! (0-based); `start`/`goal` are `[x, y]` cells (x column, y row from the top); lengths are in
//! cells; `time_us` is the wall time of the planner call and `planning_time_us` the same less
//! FCE's simulated laser; `refused_steps` counts FCE's refused steps (0 for the others);
//! `peak_bytes` is the heap peak of the call. A start or goal off the map or in an obstacle
//! gives `success: false` and an `error` text for that row; the command goes on.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_common::map::{Cell, load_map, load_scen, parse_map, parse_scen};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::harness::{median, run};
use vtolflock_planner::{PlannerKind, Problem};

use crate::{Format, data};

/// Arguments of `vtolflock plan`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("problems").required(true).args(["map", "set"])))]
pub struct Args {
    /// Moving AI (or vtolflock) map file; with --scen.
    #[arg(long, requires = "scen")]
    pub map: Option<PathBuf>,
    /// Moving AI `.scen` file for that map; with --map.
    #[arg(long, requires = "map")]
    pub scen: Option<PathBuf>,
    /// A Moving AI set built into the binary instead of --map/--scen: arena2 or 8room_000.
    #[arg(long)]
    pub set: Option<String>,
    /// Planner: astar, apf, rrt, rrtstar, prm, fce, or all.
    #[arg(long, default_value = "astar")]
    pub planner: String,
    /// Also write the JSON rows to this file.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Metres per cell of a Moving AI map (a vtolflock map carries its own). The default is the
    /// scale of our rooms, so the laser (5 m = 100 cells) and FCE's step (5 cm = 1 cell) mean
    /// what they do there; lengths are reported in cells whatever it is.
    #[arg(long, default_value_t = 0.05)]
    pub resolution_m: f64,
    /// Robot radius for the shared collision checker, m (0 = Moving AI rules).
    #[arg(long, default_value_t = 0.0)]
    pub robot_radius_m: f64,
    /// Seed of the sampling planners.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Solve only the first N problems.
    #[arg(long, conflicts_with = "sample")]
    pub limit: Option<usize>,
    /// Solve N problems spread evenly over the file.
    #[arg(long)]
    pub sample: Option<usize>,
}

/// One JSON row; see the module docs.
#[derive(Debug, Serialize)]
struct Row {
    index: usize,
    planner: &'static str,
    start: [usize; 2],
    goal: [usize; 2],
    success: bool,
    length_cells: f64,
    optimal_cells: f64,
    time_us: f64,
    planning_time_us: f64,
    turning_max_rad_per_m: f64,
    turning_total_rad: f64,
    refused_steps: usize,
    peak_bytes: Option<u64>,
    error: Option<String>,
}

/// The map and problems, from files or built in, and how to name them.
fn load(
    args: &Args,
) -> Result<(
    CollisionChecker,
    Vec<vtolflock_common::map::Scenario>,
    String,
)> {
    let (grid, scen, name) = match (&args.map, &args.scen, &args.set) {
        (Some(map), Some(scen), _) => {
            let (grid, _) = load_map(map, args.resolution_m)
                .with_context(|| format!("--map{}", data::relative_hint(map)))?;
            let problems =
                load_scen(scen).with_context(|| format!("--scen{}", data::relative_hint(scen)))?;
            (grid, problems, map.display().to_string())
        }
        (_, _, Some(set)) => {
            let s = data::moving_ai(set).with_context(|| {
                format!(
                    "--set: no built-in set `{set}` (built in: {}; --map and --scen read files)",
                    data::moving_ai_names()
                )
            })?;
            let (grid, _) = parse_map(s.map.text()?, &s.map.origin(), args.resolution_m)?;
            let problems = parse_scen(s.scen.text()?, &s.scen.origin())?;
            (grid, problems, s.map.origin())
        }
        _ => anyhow::bail!(
            "give --map and --scen, or --set ({})",
            data::moving_ai_names()
        ),
    };
    let params = CheckerParams {
        robot_radius_m: args.robot_radius_m,
    };
    let checker = CollisionChecker::new(grid, params).context("building the collision checker")?;
    Ok((checker, scen, name))
}

/// The indices of the problems to solve.
fn selection(args: &Args, total: usize) -> Result<Vec<usize>> {
    match (args.limit, args.sample) {
        (_, Some(0)) => anyhow::bail!("--sample must be at least 1, got 0"),
        (_, Some(n)) => {
            let n = n.min(total);
            Ok((0..n).map(|i| i * total / n).collect())
        }
        (Some(n), None) => Ok((0..total.min(n)).collect()),
        (None, None) => Ok((0..total).collect()),
    }
}

pub fn execute(args: Args, format: Format) -> Result<()> {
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
    let (checker, scen, name) = load(&args)?;
    let grid = checker.grid();
    let planners: Vec<_> = kinds.iter().map(|k| k.build_default()).collect();
    let picked = selection(&args, scen.len())?;
    let mut rows = Vec::with_capacity(picked.len() * planners.len());
    for &index in &picked {
        let s = &scen[index];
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
                length_cells: 0.0,
                optimal_cells: s.optimal_length,
                time_us: 0.0,
                planning_time_us: 0.0,
                turning_max_rad_per_m: 0.0,
                turning_total_rad: 0.0,
                refused_steps: 0,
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
                row.length_cells = r.metrics.length_m / grid.resolution_m();
                row.time_us = r.time_us;
                row.planning_time_us = r.planning_time_us;
                row.turning_max_rad_per_m = r.metrics.turning_max_rad_per_m;
                row.turning_total_rad = r.metrics.turning_total_rad;
                row.refused_steps = r.refused_steps;
                row.peak_bytes = r.peak_bytes;
                row.error = r.error;
            }
            rows.push(row);
        }
    }
    let json = serde_json::to_string_pretty(&rows)?;
    if let Some(path) = &args.json {
        std::fs::write(path, &json)
            .with_context(|| format!("writing --json {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    let table = summary(&rows, &planners, &name, picked.len());
    match format {
        Format::Json => {
            println!("{json}");
            eprint!("{table}");
        }
        Format::Text => print!("{table}"),
    }
    Ok(())
}

/// The per-planner table.
fn summary(
    rows: &[Row],
    planners: &[Box<dyn vtolflock_planner::Planner + Send + Sync>],
    name: &str,
    problems: usize,
) -> String {
    use std::fmt::Write;
    let mut out = format!(
        "{name}: {problems} problems\n\n| planner | solved | median time ms | median length / optimal | p90 length / optimal |\n|---|---|---|---|---|\n"
    );
    for p in planners {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.planner == p.name()).collect();
        let ok: Vec<&&Row> = mine.iter().filter(|r| r.success).collect();
        let t: Vec<f64> = ok.iter().map(|r| r.planning_time_us / 1e3).collect();
        let mut ratio: Vec<f64> = ok
            .iter()
            .filter(|r| r.optimal_cells > 0.0)
            .map(|r| r.length_cells / r.optimal_cells)
            .collect();
        ratio.sort_by(f64::total_cmp);
        let rank = ((0.9 * ratio.len() as f64).ceil() as usize).saturating_sub(1);
        let f = |v: Option<f64>, d: usize| v.map_or_else(|| "–".to_owned(), |v| format!("{v:.d$}"));
        let _ = writeln!(
            out,
            "| {} | {}/{} | {} | {} | {} |",
            p.name(),
            ok.len(),
            mine.len(),
            f(median(&t), 3),
            f(median(&ratio), 3),
            f(ratio.get(rank).copied(), 3)
        );
    }
    out
}
