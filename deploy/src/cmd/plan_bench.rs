//! `vtolflock plan-bench`: the FCE paper's Tables 1–2, regenerated on our own room maps.
//!
//! Room 1 (`room1.map`): (Y,X) (70,70) → (400,400); Room 2 (`room2.map`): (Y,X) (140,260) →
//! (260,140), the paper's start and goal pixels (SPEC §3). The rooms are built into the binary
//! ([`crate::data`]); `--maps DIR` reads `DIR/room1.map` and `DIR/room2.map` instead. Each
//! planner runs once per seed 0..K, the planners taking turns within a seed so that a change of
//! load on the machine hits them alike. A table per room gives the successes and the medians over
//! the successful runs, with length and time also as ratios to A*'s. FCE runs as the one goal
//! planner (`fce`: uncentred, wall following) and mean-centred (`fce-centred`); `--escapes` adds
//! its other escapes. FCE's time is the planner's own work: the simulated laser, which the world
//! casts in a mission, is timed apart (`laser ms`).
//!
//! Writes `OUT/plan-bench.json` (the JSON document, every run included) and `OUT/room1.png`,
//! `OUT/room2.png` (every planner's first successful path, paper Fig 8). stdout: the tables, or
//! with `--format json` the document. docs/planners.md documents every field.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_common::map::{Cell, OccupancyGrid, load_map, parse_map};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::fce_goal::Escape;
use vtolflock_planner::fce_planner::FcePlanner;
use vtolflock_planner::harness::{RunRecord, median, run};
use vtolflock_planner::{Planner, PlannerKind, Problem};

use super::plan_plot::{Series, paths_over_map};
use crate::{Format, data};

/// Arguments of `vtolflock plan-bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Read room1.map and room2.map from this directory instead of the rooms built into the
    /// binary.
    #[arg(long, value_name = "DIR")]
    pub maps: Option<PathBuf>,
    /// Number of seeds K (runs per planner and room).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// Robot radius for the shared collision checker, m.
    #[arg(long, default_value_t = 0.25)]
    pub robot_radius_m: f64,
    /// Output directory for plan-bench.json and the PNGs (created if missing).
    #[arg(long, default_value = "plan-bench-out")]
    pub out: PathBuf,
    /// Also run FCE with its other escapes (visit penalty, backtracking, slide).
    #[arg(long)]
    pub escapes: bool,
}

/// The rooms and the paper's start and goal pixels (Y, X).
const ROOMS: [(&str, [usize; 2], [usize; 2]); 2] = [
    ("room1", [70, 70], [400, 400]),
    ("room2", [140, 260], [260, 140]),
];

/// One planner's line of a room's table: medians over its successful runs (`null` with none).
#[derive(Debug, Serialize)]
struct SummaryRow {
    planner: &'static str,
    solved: usize,
    runs: usize,
    length_m: Option<f64>,
    length_vs_astar: Option<f64>,
    time_ms: Option<f64>,
    time_vs_astar: Option<f64>,
    laser_ms: Option<f64>,
    time_with_laser_ms: Option<f64>,
    turning_max_rad_per_m: Option<f64>,
    turning_total_rad: Option<f64>,
    smoothness_per_m2: Option<f64>,
    peak_heap_kib: Option<f64>,
    refused_steps: Option<f64>,
}

#[derive(Debug, Serialize)]
struct RoomResult {
    room: &'static str,
    map: String,
    width_cells: usize,
    height_cells: usize,
    resolution_m: f64,
    start_yx: [usize; 2],
    goal_yx: [usize; 2],
    summary: Vec<SummaryRow>,
    runs: Vec<RunRecord>,
    png: String,
}

#[derive(Debug, Serialize)]
struct Machine {
    cpus: usize,
    cpu_model: Option<String>,
    load_average_1min: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Document {
    machine: Machine,
    seeds: u64,
    robot_radius_m: f64,
    rooms: Vec<RoomResult>,
    json: String,
}

fn planners(escapes: bool) -> Vec<Box<dyn Planner + Send + Sync>> {
    let mut v: Vec<Box<dyn Planner + Send + Sync>> = Vec::new();
    for k in PlannerKind::ALL {
        v.push(k.build_default());
        if k == PlannerKind::Fce {
            v.push(Box::new(FcePlanner::centred()));
            if escapes {
                for e in Escape::ALL.into_iter().filter(|e| *e != Escape::default()) {
                    v.push(Box::new(FcePlanner::with_escape(e)));
                }
            }
        }
    }
    v
}

/// The room's grid and how to name its source.
fn load_room(maps: Option<&Path>, room: &str) -> Result<(OccupancyGrid, String)> {
    match maps {
        Some(dir) => {
            let file = dir.join(format!("{room}.map"));
            let (grid, _) = load_map(&file, 1.0).with_context(|| {
                format!(
                    "--maps {}: reading {room}.map (the directory must hold room1.map and \
                     room2.map{}; without --maps the rooms built into the binary are used)",
                    dir.display(),
                    data::relative_hint(dir)
                )
            })?;
            Ok((grid, file.display().to_string()))
        }
        None => {
            let e = data::room(room).with_context(|| format!("no built-in room {room}"))?;
            let (grid, _) = parse_map(e.text()?, &e.origin(), 1.0)?;
            Ok((grid, e.origin()))
        }
    }
}

fn summarise(planners: &[Box<dyn Planner + Send + Sync>], runs: &[RunRecord]) -> Vec<SummaryRow> {
    let med = |rs: &[&RunRecord], f: &dyn Fn(&RunRecord) -> f64| {
        median(&rs.iter().map(|r| f(r)).collect::<Vec<_>>())
    };
    let mut rows: Vec<SummaryRow> = planners
        .iter()
        .map(|p| {
            let mine: Vec<&RunRecord> = runs.iter().filter(|r| r.planner == p.name()).collect();
            let ok: Vec<&RunRecord> = mine.iter().copied().filter(|r| r.success).collect();
            let fce = p.name().starts_with("fce");
            SummaryRow {
                planner: p.name(),
                solved: ok.len(),
                runs: mine.len(),
                length_m: med(&ok, &|r| r.metrics.length_m),
                length_vs_astar: None,
                time_ms: med(&ok, &|r| r.planning_time_us / 1e3),
                time_vs_astar: None,
                laser_ms: if fce {
                    med(&ok, &|r| r.laser_time_us / 1e3)
                } else {
                    None
                },
                time_with_laser_ms: med(&ok, &|r| r.time_us / 1e3),
                turning_max_rad_per_m: med(&ok, &|r| r.metrics.turning_max_rad_per_m),
                turning_total_rad: med(&ok, &|r| r.metrics.turning_total_rad),
                smoothness_per_m2: med(&ok, &|r| r.metrics.smoothness_per_m2),
                peak_heap_kib: med(&ok, &|r| {
                    r.peak_bytes.map_or(f64::NAN, |b| b as f64 / 1024.0)
                }),
                refused_steps: med(&mine, &|r| r.refused_steps as f64),
            }
        })
        .collect();
    let astar = rows.iter().find(|r| r.planner == "astar");
    let (a_len, a_time) = (
        astar.and_then(|r| r.length_m),
        astar.and_then(|r| r.time_ms),
    );
    let ratio = |x: Option<f64>, of: Option<f64>| match (x, of) {
        (Some(x), Some(of)) if of > 0.0 => Some(x / of),
        _ => None,
    };
    for r in &mut rows {
        r.length_vs_astar = ratio(r.length_m, a_len);
        r.time_vs_astar = ratio(r.time_ms, a_time);
    }
    rows
}

fn print_table(room: &RoomResult, seeds: u64, radius: f64) {
    println!(
        "\n### {}: (Y,X) {:?} → {:?}, {} × {} cells of {} m, robot radius {radius} m, {seeds} seeds\n",
        room.room,
        room.start_yx,
        room.goal_yx,
        room.height_cells,
        room.width_cells,
        room.resolution_m,
    );
    println!(
        "| planner | solved | length m | length / A* | time ms | time / A* | laser ms | turning max rad/m | turning total rad | smoothness Σk² 1/m² | peak heap KiB | refused steps |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let f = |v: Option<f64>, digits: usize| {
        v.map_or_else(|| "–".to_owned(), |v| format!("{v:.digits$}"))
    };
    for r in &room.summary {
        println!(
            "| {} | {}/{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.planner,
            r.solved,
            r.runs,
            f(r.length_m, 3),
            f(r.length_vs_astar, 3),
            f(r.time_ms, 3),
            f(r.time_vs_astar, 3),
            f(r.laser_ms, 3),
            f(r.turning_max_rad_per_m, 3),
            f(r.turning_total_rad, 3),
            f(r.smoothness_per_m2, 3),
            f(r.peak_heap_kib, 1),
            f(r.refused_steps, 0),
        );
    }
}

/// CPU count, model and 1-minute load average, so that a table says where it was measured.
fn machine() -> Machine {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cpu_model = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, m)| m.trim().to_owned())
    });
    let load_average_1min = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse().ok()));
    Machine {
        cpus,
        cpu_model,
        load_average_1min,
    }
}

pub fn execute(args: Args, format: Format) -> Result<()> {
    anyhow::ensure!(args.seeds >= 1, "--seeds must be at least 1, got 0");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating --out {}", args.out.display()))?;
    let planners = planners(args.escapes);
    let machine = machine();
    if format == Format::Text {
        println!(
            "Measured on {} CPU(s), {}, 1-minute load average {} at the start.",
            machine.cpus,
            machine.cpu_model.as_deref().unwrap_or("unknown model"),
            machine
                .load_average_1min
                .map_or_else(|| "unknown".to_owned(), |l| format!("{l:.2}"))
        );
    }
    // One step per planner run: every planner, every seed, both rooms.
    let bar = crate::progress::Bar::new(
        (ROOMS.len() * planners.len()) as u64 * args.seeds,
        "planner runs",
        crate::progress::enabled(format),
    );
    bar.start();
    let mut rooms = Vec::new();
    for (room, s_yx, g_yx) in ROOMS {
        let (grid, source) = load_room(args.maps.as_deref(), room)?;
        let params = CheckerParams {
            robot_radius_m: args.robot_radius_m,
        };
        let checker = CollisionChecker::new(grid, params)
            .with_context(|| format!("{source}: building the collision checker"))?;
        let g = checker.grid();
        for yx in [s_yx, g_yx] {
            anyhow::ensure!(
                g.contains(Cell::new(yx[1], yx[0])),
                "{source}: pixel (Y,X) {yx:?} is off the {}×{} map",
                g.width(),
                g.height()
            );
        }
        let problem = Problem {
            start: g.cell_center(Cell::new(s_yx[1], s_yx[0])),
            goal: g.cell_center(Cell::new(g_yx[1], g_yx[0])),
        };
        let mut runs = Vec::new();
        for seed in 0..args.seeds {
            for p in &planners {
                bar.message(&format!("{room}, seed {seed}, {}", p.name()));
                let r = run(p.as_ref(), &checker, &problem, seed);
                bar.inc();
                anyhow::ensure!(
                    r.first_colliding_segment.is_none(),
                    "{room}: {} seed {seed} returned a path in collision",
                    r.planner
                );
                runs.push(r);
            }
        }
        let png = args.out.join(format!("{room}.png"));
        let series: Vec<Series<'_>> = planners
            .iter()
            .filter_map(|p| runs.iter().find(|r| r.planner == p.name() && r.success))
            .map(|r| Series {
                label: format!("{} (seed {})", r.planner, r.seed),
                points: &r.path,
            })
            .collect();
        paths_over_map(
            &png,
            &format!("{room}: every planner's first successful path"),
            g,
            &series,
            problem.start,
            problem.goal,
        )?;
        crate::progress::suspend(|| eprintln!("wrote {}", png.display()));
        let result = RoomResult {
            room,
            map: source,
            width_cells: g.width(),
            height_cells: g.height(),
            resolution_m: g.resolution_m(),
            start_yx: s_yx,
            goal_yx: g_yx,
            summary: summarise(&planners, &runs),
            runs,
            png: png.display().to_string(),
        };
        if format == Format::Text {
            crate::progress::suspend(|| print_table(&result, args.seeds, args.robot_radius_m));
        }
        rooms.push(result);
    }
    let json = args.out.join("plan-bench.json");
    let doc = Document {
        machine,
        seeds: args.seeds,
        robot_radius_m: args.robot_radius_m,
        rooms,
        json: json.display().to_string(),
    };
    let text = serde_json::to_string_pretty(&doc)?;
    std::fs::write(&json, &text).with_context(|| format!("writing {}", json.display()))?;
    drop(bar);
    eprintln!("wrote {}", json.display());
    if format == Format::Json {
        println!("{text}");
    }
    Ok(())
}
