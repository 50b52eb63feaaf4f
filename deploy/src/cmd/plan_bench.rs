//! `vtolflock plan-bench`: the FCE paper's Tables 1–2, regenerated on our own room maps.
//!
//! Room 1 (`room1.map`): (Y,X) (70,70) → (400,400); Room 2 (`room2.map`): (Y,X) (140,260) →
//! (260,140), the paper's start and goal pixels (SPEC §3). Each planner runs once per seed
//! 0..K; the table gives the successes and the medians over the successful runs. FCE runs with
//! its goal bias, uncentred (`fce`, the default) and mean-centred (`fce-centred`). Writes
//! `OUT/plan-bench.json` (every run) and `OUT/room1.png`, `OUT/room2.png` (every planner's seed-0
//! path, paper Fig 8); prints the markdown tables to stdout.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_common::map::{Cell, load_map};
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};
use vtolflock_planner::fce_planner::FcePlanner;
use vtolflock_planner::harness::{RunRecord, median, run};
use vtolflock_planner::{Planner, PlannerKind, Problem};

use super::plan_plot::{Series, paths_over_map};

/// Arguments of `vtolflock plan-bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Directory holding room1.map and room2.map.
    #[arg(long, default_value = "data/maps")]
    pub maps: PathBuf,
    /// Number of seeds K (runs per planner and room).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// Robot radius for the shared collision checker, m.
    #[arg(long, default_value_t = 0.25)]
    pub robot_radius_m: f64,
    /// Output directory for plan-bench.json and the PNGs.
    #[arg(long, default_value = "plan-bench-out")]
    pub out: PathBuf,
}

#[derive(Debug, Serialize)]
struct RoomResult {
    room: &'static str,
    start_yx: [usize; 2],
    goal_yx: [usize; 2],
    runs: Vec<RunRecord>,
}

fn planners() -> Vec<Box<dyn Planner + Send + Sync>> {
    let mut v: Vec<Box<dyn Planner + Send + Sync>> = Vec::new();
    for k in PlannerKind::ALL {
        v.push(k.build_default());
        if k == PlannerKind::Fce {
            v.push(Box::new(FcePlanner::centred()));
        }
    }
    v
}

fn med(runs: &[&RunRecord], f: impl Fn(&RunRecord) -> f64) -> String {
    let v: Vec<f64> = runs.iter().map(|r| f(r)).collect();
    median(&v).map_or_else(|| "–".to_owned(), |m| format!("{m:.3}"))
}

pub fn execute(args: Args) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let rooms: [(&'static str, [usize; 2], [usize; 2]); 2] = [
        ("room1", [70, 70], [400, 400]),
        ("room2", [140, 260], [260, 140]),
    ];
    let planners = planners();
    let mut results = Vec::new();
    for (room, s_yx, g_yx) in rooms {
        let file = args.maps.join(format!("{room}.map"));
        let (grid, _) = load_map(&file, 1.0).with_context(|| format!("loading {room}"))?;
        let params = CheckerParams {
            robot_radius_m: args.robot_radius_m,
            ..CheckerParams::default()
        };
        let checker = CollisionChecker::new(grid, params).context("building the checker")?;
        let g = checker.grid();
        for yx in [s_yx, g_yx] {
            anyhow::ensure!(
                g.contains(Cell::new(yx[1], yx[0])),
                "{}: pixel (Y,X) {yx:?} is off the {}×{} map",
                file.display(),
                g.width(),
                g.height()
            );
        }
        let problem = Problem {
            start: g.cell_center(Cell::new(s_yx[1], s_yx[0])),
            goal: g.cell_center(Cell::new(g_yx[1], g_yx[0])),
        };
        let mut runs = Vec::new();
        for p in &planners {
            for seed in 0..args.seeds {
                let r = run(p.as_ref(), &checker, &problem, seed);
                anyhow::ensure!(
                    r.first_collision.is_none(),
                    "{room}: {} seed {seed} returned a path in collision",
                    r.planner
                );
                runs.push(r);
            }
        }
        println!(
            "\n### {room}: (Y,X) {s_yx:?} → {g_yx:?}, {} × {} cells of {} m, robot radius {} m, {} seeds\n",
            g.height(),
            g.width(),
            g.resolution_m(),
            args.robot_radius_m,
            args.seeds
        );
        println!(
            "| planner | solved | length m | time ms | turning max rad/m | turning total rad | smoothness Σk² 1/m² | peak heap KiB | refused steps |"
        );
        println!("|---|---|---|---|---|---|---|---|---|");
        for p in &planners {
            let mine: Vec<&RunRecord> = runs.iter().filter(|r| r.planner == p.name()).collect();
            let ok: Vec<&RunRecord> = mine.iter().copied().filter(|r| r.success).collect();
            println!(
                "| {} | {}/{} | {} | {} | {} | {} | {} | {} | {} |",
                p.name(),
                ok.len(),
                mine.len(),
                med(&ok, |r| r.metrics.length_m),
                med(&ok, |r| r.time_us / 1e3),
                med(&ok, |r| r.metrics.turning_max_rad_per_m),
                med(&ok, |r| r.metrics.turning_total_rad),
                med(&ok, |r| r.metrics.smoothness_per_m2),
                med(&ok, |r| r
                    .peak_bytes
                    .map_or(f64::NAN, |b| b as f64 / 1024.0)),
                med(&mine, |r| r.refused_steps as f64),
            );
        }
        let mut series = Vec::new();
        for p in &planners {
            if let Some(r) = runs.iter().find(|r| r.planner == p.name() && r.success) {
                series.push(Series {
                    label: format!("{} (seed {})", r.planner, r.seed),
                    points: &r.path,
                });
            }
        }
        let png = args.out.join(format!("{room}.png"));
        paths_over_map(
            &png,
            &format!("{room}: every planner's first successful path"),
            g,
            &series,
            problem.start,
            problem.goal,
        )?;
        eprintln!("wrote {}", png.display());
        results.push(RoomResult {
            room,
            start_yx: s_yx,
            goal_yx: g_yx,
            runs,
        });
    }
    let json = args.out.join("plan-bench.json");
    std::fs::write(&json, serde_json::to_string_pretty(&results)?)
        .with_context(|| format!("writing {}", json.display()))?;
    eprintln!("wrote {}", json.display());
    Ok(())
}
