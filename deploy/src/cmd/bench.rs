//! `bench lockstep`: real-time factor and tick rate of multi-process lockstep runs by N.

use crate::Format;
use crate::launcher::{LaunchOptions, launch};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::wake::WakeStrategy;

#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// Lockstep real-time factor (simulated s per wall s) and ticks/s for several N, each
    /// flock on a ring graph at 1 kHz, every agent its own process; the median of `--repeat`
    /// runs, tick loop only (start-up excluded). Prints a markdown table.
    /// JSON: [{"agents", "wake", "chains", "pinned", "spin_us", "ticks", "loop_wall_s", "real_time_factor", "ticks_per_s"}].
    Lockstep(LockstepArgs),
}

#[derive(Debug, clap::Args)]
pub struct LockstepArgs {
    /// Flock sizes to run.
    #[arg(long, value_delimiter = ',', default_values_t = [5, 20, 100, 256])]
    pub agents: Vec<usize>,
    /// Wake-up strategies to compare, side by side in this one run.
    #[arg(long, value_delimiter = ',', default_values_t = [String::from("auto")])]
    pub wake: Vec<String>,
    /// Ticks per run at the smallest N; larger N run proportionally fewer (at least 500).
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    /// Spin-before-block budgets to compare, µs (0: block at once); default: the automatic one.
    #[arg(long, value_delimiter = ',')]
    pub spin_us: Vec<u64>,
    /// Runs per configuration; the row reports the median loop time.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Also write the rows as JSON here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct Row {
    agents: usize,
    wake: String,
    chains: usize,
    pinned: bool,
    spin_us: u64,
    ticks: u64,
    loop_wall_s: f64,
    real_time_factor: f64,
    ticks_per_s: f64,
}

fn swarm(n: usize, wake: &str, spin_us: Option<u64>, ticks: u64) -> Result<Scenario> {
    let spin = spin_us.map_or(String::new(), |s| format!("spin_us = {s}\n"));
    let duration = ticks as f64 / 1000.0;
    let text = format!(
        "name = \"bench-{n}\"\nrate_hz = 1000.0\nduration_s = {duration}\nseed = 1\nmax_agents = {n}\n\
         [reference]\nkind = \"hover\"\nposition = [0.0, 10.0]\n[graph]\nkind = \"ring\"\n\
         [swarm]\ncount = {n}\nformation = \"circle\"\nstart_center = [0.0, 10.0]\n\
         [transport]\nwake = \"{wake}\"\n{spin}"
    );
    Ok(Scenario::from_toml_str(&text, "<bench>")?)
}

pub fn execute(cmd: BenchCommand, format: Format) -> Result<u8> {
    let BenchCommand::Lockstep(args) = cmd;
    let smallest = args.agents.iter().copied().min().unwrap_or(1).max(1);
    let mut rows = Vec::new();
    let mut failures = 0u8;
    for &n in &args.agents {
        let ticks = (args.ticks * smallest as u64 / n.max(1) as u64).max(500);
        let spins: Vec<Option<u64>> = if args.spin_us.is_empty() {
            vec![None]
        } else {
            args.spin_us.iter().copied().map(Some).collect()
        };
        for (wake, spin_us) in args
            .wake
            .iter()
            .flat_map(|w| spins.iter().map(move |s| (w, *s)))
        {
            let s = swarm(n, wake, spin_us, ticks)
                .with_context(|| format!("bench scenario N = {n}, wake = {wake}"))?;
            let t = s.transport.resolved(n);
            let mut walls = Vec::with_capacity(args.repeat.max(1));
            let mut last = None;
            for _ in 0..args.repeat.max(1) {
                match launch(
                    &s,
                    &LaunchOptions {
                        progress: false,
                        agent_args: Vec::new(),
                    },
                ) {
                    Ok(run) => {
                        walls.push(run.report.tick_loop_wall_s.max(1e-9));
                        last = Some(run);
                    }
                    Err(e) => {
                        // One failed size must not cost the whole table.
                        tracing::error!("N = {n}, wake = {wake}: {e:#}");
                        failures += 1;
                    }
                }
            }
            let Some(run) = last else { continue };
            walls.sort_by(f64::total_cmp);
            let median_wall = walls[walls.len() / 2];
            let r = &run.report;
            let wall = median_wall;
            let row = Row {
                agents: n,
                wake: format!("{:?}", t.wake).to_lowercase(),
                chains: if t.wake == WakeStrategy::Chain {
                    t.chains
                } else {
                    n
                },
                pinned: t.wake == WakeStrategy::Chain && t.pin_cpus,
                spin_us: t.spin_us.unwrap_or(0),
                ticks: r.ticks,
                loop_wall_s: wall,
                real_time_factor: r.sim_time_s / wall,
                ticks_per_s: r.ticks as f64 / wall,
            };
            tracing::info!(n, wake = %wake, rtf = row.real_time_factor, "bench run done");
            rows.push(row);
        }
    }
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&rows)?),
        Format::Text => {
            println!(
                "| N | wake | chains | pinned | spin µs | ticks | loop wall (s) | real-time factor | ticks/s |"
            );
            println!("|---:|---|---:|---|---:|---:|---:|---:|---:|");
            for r in &rows {
                println!(
                    "| {} | {} | {} | {} | {} | {} | {:.3} | {:.2} | {:.0} |",
                    r.agents,
                    r.wake,
                    r.chains,
                    r.pinned,
                    r.spin_us,
                    r.ticks,
                    r.loop_wall_s,
                    r.real_time_factor,
                    r.ticks_per_s
                );
            }
        }
    }
    Ok(u8::from(failures > 0))
}
