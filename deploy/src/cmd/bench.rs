//! `bench lockstep`: real-time factor and tick rate of multi-process lockstep runs by N;
//! `bench scale`: the scaling curves; `bench latency` lives in `bench_latency`.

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
    #[command(mut_args = super::negative_numbers)]
    Lockstep(LockstepArgs),
    /// Scaling curves by N: the lockstep real-time factor at 1 kHz, the real-time miss rate at
    /// 100 Hz and 1 kHz, and the largest agent resident set; prints a markdown table and draws
    /// PNGs into --out. JSON: [{"agents", "lockstep_real_time_factor", "lockstep_ticks_per_s",
    /// "realtime_miss_rate_100hz", "realtime_miss_rate_1khz", "agent_rss_mib"}].
    #[command(mut_args = super::negative_numbers)]
    Scale(ScaleArgs),
    /// Per-hop latency of the framework beside raw two-process baselines, measured in one run.
    ///
    /// The framework: two lockstep runs (1 kHz, hovering ring flock) for each N of --agents,
    /// one with blocking waits (spin_us = 0) and one spinning up to 50 µs before blocking; their
    /// sense, neighbour and command hops and the whole tick. The baselines, between this
    /// process and a peer of the same executable:
    /// iceoryx2 publish + event (blocking listener), iceoryx2 busy-poll (spin on receive(),
    /// yielding), and a Unix datagram socket (blocking recv); each unpinned, both on one CPU,
    /// and across two CPUs. One-way figures are timestamp-based (receiver's CLOCK_MONOTONIC
    /// minus the sender's stamp), as the framework's hops; RTT/2 is shown beside them. The
    /// ratio columns compare like with like: the neighbour-hop p50 of the framework run that
    /// waits as the baseline does (blocking or spinning) over the baseline's one-way p50.
    /// Every row says how it waits. Prints one markdown table; a progress bar on stderr when it
    /// is a terminal.
    ///
    /// JSON: {"machine": {"cpus", "cpu_model", "kernel"}, "ticks", "samples", "warmup",
    /// "one_way", "framework": [{"agents", "wait", "wake", "chains", "pinned", "spin_us",
    /// "ticks", "hops": {"sense", "neighbour", "command", "tick"}}], "baselines":
    /// [{"transport", "wait", "placement", "cpus", "one_way", "rtt_half", "neighbour_ratio":
    /// {"<N>": x}}]}, "wait" being "blocking" | "spinning", where each
    /// hop, "one_way" and "rtt_half" is {"count", "p50_us", "p90_us", "p99_us", "p999_us",
    /// "max_us"} (a hop is null where it has no samples, e.g. N = 1 has no neighbours),
    /// "transport" is "iceoryx2-event" | "iceoryx2-poll" | "unix-datagram", "placement" is
    /// "unpinned" | "same-cpu" | "across-cpus" and "cpus" is [this process, peer] or null.
    #[command(mut_args = super::negative_numbers, mut_arg("agents", |a| a.num_args(1..)))]
    Latency(super::bench_latency::LatencyArgs),
    /// [internal] The peer process of a `bench latency` baseline.
    #[command(hide = true)]
    LatencyPeer(super::bench_latency::PeerArgs),
}

#[derive(Debug, clap::Args)]
pub struct ScaleArgs {
    /// Flock sizes, each one point of every curve (`5 20` or `5,20`).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [1, 5, 20, 50, 100, 256])]
    pub agents: Vec<usize>,
    /// Simulated seconds of each real-time run (also its wall time).
    #[arg(long, default_value_t = 5.0, value_parser = super::positive_seconds)]
    pub realtime_s: f64,
    /// Lockstep ticks at N = 1; larger N run proportionally fewer (at least 500).
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    /// Directory for the PNG curves (created if missing).
    #[arg(long, value_name = "DIR", default_value = "bench-scale")]
    pub out: PathBuf,
    /// Also write the rows as JSON to this file (the shape in the command's help).
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct ScaleRow {
    agents: usize,
    lockstep_real_time_factor: f64,
    lockstep_ticks_per_s: f64,
    realtime_miss_rate_100hz: Option<f64>,
    realtime_miss_rate_1khz: Option<f64>,
    agent_rss_mib: f64,
}

/// A generated flock of `n` on a circle and a ring graph, hovering at (0, 10) m.
pub(crate) fn flock(n: usize, mode: &str, rate_hz: f64, duration_s: f64) -> Result<Scenario> {
    let text = format!(
        "name = \"scale-{n}\"\nmode = \"{mode}\"\nrate_hz = {rate_hz}\nduration_s = {duration_s}\nseed = 1\nmax_agents = {n}\n\
         [reference]\nkind = \"hover\"\nposition = [0.0, 10.0]\n[graph]\nkind = \"ring\"\n\
         [swarm]\ncount = {n}\nformation = \"circle\"\nstart_center = [0.0, 10.0]\n"
    );
    Ok(Scenario::from_toml_str(&text, "<bench scale>")?)
}

fn miss_rate(run: &crate::launcher::Launched) -> Option<f64> {
    let rt = run.report.realtime.as_ref()?;
    let total: u64 = rt.misses.iter().sum();
    Some(total as f64 / (rt.ticks.max(1) as f64 * rt.misses.len().max(1) as f64))
}

fn scale(args: ScaleArgs, format: Format) -> Result<u8> {
    let quiet = LaunchOptions {
        progress: false,
        agent_args: Vec::new(),
        child_args: Vec::new(),
        ..LaunchOptions::default()
    };
    let mut rows = Vec::new();
    // Three runs per N: lockstep, real time at 100 Hz and at 1 kHz.
    let bar = crate::progress::Bar::new(
        3 * args.agents.len() as u64,
        "runs",
        crate::progress::enabled(format),
    );
    bar.start();
    for &n in &args.agents {
        bar.message(&format!("N = {n}"));
        let ticks = (args.ticks / n.max(1) as u64).max(500);
        let lock = launch(
            &flock(n, "lockstep", 1000.0, ticks as f64 / 1000.0)?,
            &quiet,
        )
        .with_context(|| format!("lockstep N = {n}"))?;
        bar.inc();
        let wall = lock.report.tick_loop_wall_s.max(1e-9);
        let mut rss = lock.max_agent_rss_kib;
        let mut rt = |rate: f64| -> Option<f64> {
            bar.inc();
            match launch(&flock(n, "realtime", rate, args.realtime_s).ok()?, &quiet) {
                Ok(run) => {
                    rss = rss.max(run.max_agent_rss_kib);
                    miss_rate(&run)
                }
                Err(e) => {
                    tracing::error!("real time N = {n} at {rate} Hz: {e:#}");
                    None
                }
            }
        };
        let (m100, m1k) = (rt(100.0), rt(1000.0));
        rows.push(ScaleRow {
            agents: n,
            lockstep_real_time_factor: lock.report.sim_time_s / wall,
            lockstep_ticks_per_s: lock.report.ticks as f64 / wall,
            realtime_miss_rate_100hz: m100,
            realtime_miss_rate_1khz: m1k,
            agent_rss_mib: rss as f64 / 1024.0,
        });
        tracing::info!(n, "scale point done");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let pts = |f: &dyn Fn(&ScaleRow) -> Option<f64>| {
        rows.iter()
            .filter_map(|r| f(r).map(|v| (r.agents as f64, v)))
            .collect::<Vec<_>>()
    };
    crate::plot::xy_log_plot(
        &args.out.join("lockstep_rtf.png"),
        "Lockstep real-time factor at 1 kHz",
        ["agents N", "simulated s per wall s"],
        &[(
            "lockstep, auto transport".into(),
            pts(&|r| Some(r.lockstep_real_time_factor)),
        )],
    )?;
    crate::plot::xy_log_plot(
        &args.out.join("realtime_miss_rate.png"),
        "Real-time missed commands",
        ["agents N", "share of agent-ticks"],
        &[
            ("100 Hz".into(), pts(&|r| r.realtime_miss_rate_100hz)),
            ("1 kHz".into(), pts(&|r| r.realtime_miss_rate_1khz)),
        ],
    )?;
    crate::plot::xy_log_plot(
        &args.out.join("agent_rss.png"),
        "Largest agent resident set",
        ["agents N", "MiB"],
        &[("agent RSS".into(), pts(&|r| Some(r.agent_rss_mib)))],
    )?;
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let pct = |v: Option<f64>| v.map_or("failed".to_string(), |v| format!("{:.3} %", 100.0 * v));
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&rows)?),
        Format::Text => {
            println!(
                "| N | lockstep real-time factor | lockstep ticks/s | real-time misses at 100 Hz | real-time misses at 1 kHz | agent RSS (MiB) |"
            );
            println!("|---:|---:|---:|---:|---:|---:|");
            for r in &rows {
                println!(
                    "| {} | {:.2} | {:.0} | {} | {} | {:.1} |",
                    r.agents,
                    r.lockstep_real_time_factor,
                    r.lockstep_ticks_per_s,
                    pct(r.realtime_miss_rate_100hz),
                    pct(r.realtime_miss_rate_1khz),
                    r.agent_rss_mib
                );
            }
            println!("\nfigures: {}", args.out.display());
        }
    }
    Ok(0)
}

#[derive(Debug, clap::Args)]
pub struct LockstepArgs {
    /// Flock sizes to run (`5 20` or `5,20`).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [5, 20, 100, 256])]
    pub agents: Vec<usize>,
    /// Wake-up strategies to compare, side by side in this one run: auto, chain, broadcast.
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [String::from("auto")])]
    pub wake: Vec<String>,
    /// Ticks per run at the smallest N; larger N run proportionally fewer (at least 500).
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    /// Spin-before-block budgets to compare, µs (0: block at once); default: the automatic one.
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    pub spin_us: Vec<u64>,
    /// Runs per configuration; the row reports the median loop time.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Also write the rows as JSON here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
}

/// How a benchmark run's processes were woken, as the tables and the JSON report it.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct TransportInfo {
    pub wake: String,
    pub chains: usize,
    pub pinned: bool,
    pub spin_us: u64,
}

impl TransportInfo {
    /// The resolved transport `t` of a flock of `n`.
    pub(crate) fn of(t: &vtolflock_common::wake::TransportParams, n: usize) -> Self {
        let chain = t.wake == WakeStrategy::Chain;
        Self {
            wake: format!("{:?}", t.wake).to_lowercase(),
            chains: if chain { t.chains.min(n) } else { n },
            pinned: chain && t.pin_cpus,
            spin_us: t.spin_us.unwrap_or(0),
        }
    }
}

#[derive(Debug, Serialize)]
struct Row {
    agents: usize,
    #[serde(flatten)]
    transport: TransportInfo,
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
    let args = match cmd {
        BenchCommand::Lockstep(a) => a,
        BenchCommand::Scale(a) => return scale(a, format),
        BenchCommand::Latency(a) => return super::bench_latency::execute(a, format),
        BenchCommand::LatencyPeer(a) => return super::bench_latency::peer(a),
    };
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
                        child_args: Vec::new(),
                        ..LaunchOptions::default()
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
                transport: TransportInfo::of(&t, n),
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
                    r.transport.wake,
                    r.transport.chains,
                    r.transport.pinned,
                    r.transport.spin_us,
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
