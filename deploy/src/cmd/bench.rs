//! `bench lockstep`: real-time factor and tick rate of multi-process lockstep runs by N;
//! `bench scale`: the scaling curves; `bench latency` lives in `bench_latency`.

use super::bench_floor::{Handoff, SkeletonShape, SkeletonWake};
use crate::Format;
use crate::launcher::{LaunchOptions, launch};
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::path::PathBuf;
use vtolflock_common::latency::HopStats;
use vtolflock_common::mailbox::SamplePath;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::transport::TransportKind;
use vtolflock_common::wake::WakeStrategy;
use vtolflock_world::report::Outcome;

#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// Lockstep ticks/s of the framework beside its floors, measured in one run.
    ///
    /// The floors: a raw hand-off (two processes passing a turn back and forth through one
    /// futex word, and through a pipe each way as `perf bench sched pipe`; one-way µs, both
    /// pinned to one CPU, and across two CPUs for reference), and five bare
    /// lockstep skeletons with the same N agent processes on raw iceoryx2: each tick the world
    /// publishes one sample to every agent and wakes it, every agent answers with one sample
    /// and wakes the world; one on `ipc` (unix-datagram events), one on `ipc-futex` (futex
    /// events), and two more on `ipc-futex` woken as the framework wakes its agents, which is
    /// what each pattern costs with none of the framework's work: in chains (pinned: the world
    /// wakes the heads, each agent its successor, the tails the world; the default on `ipc`)
    /// and in gangs (pinned: one futex word per CPU's group, bumped once a tick, the last
    /// answer waking the world; the default on `ipc-futex`); the fifth is woken in gangs
    /// too, but passes its samples and answers through one shared-memory table of a row per
    /// agent, written in place, instead of iceoryx2 ports (the floor of a table transport).
    /// Chains and gangs are cut as the framework cuts them, the world's CPU's longer by
    /// `[transport] world_group_extra` (the rows' labels show the agents per group).
    /// The skeletons wait as the framework rows they are compared with: blocking, or with the
    /// same adaptive poll first (five skeletons per poll budget among the rows; at the defaults, 50 µs up to 64
    /// agents, blocking above), and with the same tail poll (`--tail-spin-us`: a tick's last
    /// answer of each group, a gang's group or the whole broadcast, polls before its next
    /// wait, as the framework's gangs do in lockstep; chains have none). The framework: a flock on a ring graph at 1 kHz, every agent
    /// its own process, tick loop only (start-up excluded). Each figure is the
    /// median of `--repeat` runs, framework and skeletons taking turns: a round runs each
    /// configuration once, back to back. A ratio to a skeleton is the median of the rounds'
    /// ratios (the framework's run ÷ the skeleton's of the same round; a failed run drops its
    /// round), so that the machine's drift between rounds cancels. The per-agent tick
    /// cost is the framework's tick wall time ÷ N, in same-CPU hand-offs (p50; futex and
    /// pipe). Beside it, where the tick goes: each process's CPU time per tick (the
    /// scheduler's account, from the end of the first timed tick on), the world's and an
    /// agent's, framework and skeletons alike. Prints the hand-off floors and two markdown
    /// tables, and with `--repeat` above 1 a third: each run's ticks/s in the order run, so
    /// that a run the machine slowed shows beside the medians.
    ///
    /// JSON: {"machine": {"cpus", "cpu_model", "kernel", "cpu_idle"}, "load_1min": [at start, at end],
    /// "repeat", "tail_spin_us", "handoff": [{"mechanism", "placement", "cpus", "one_way"}], "skeletons": [{"agents",
    /// "transport", "wake", "spin_us", "ticks", "loop_wall_s", "ticks_per_s", "ticks_per_s_runs",
    /// "world_cpu_us", "agent_cpu_us", "cpu_busy"}],
    /// "rows": [{"agents", "transport",
    /// "transport_used", "wake", "chains", "groups", "pinned", "spin_us", "samples", "ticks", "loop_wall_s",
    /// "real_time_factor", "ticks_per_s", "ticks_per_s_runs", "tick_wall_us", "vs_datagram_skeleton",
    /// "vs_futex_skeleton", "vs_chain_skeleton", "vs_gang_skeleton", "tick_cost_per_agent_handoffs",
    /// "tick_cost_per_agent_pipe_handoffs", "world_cpu_us", "agent_cpu_us",
    /// "agent_max_cpu_us", "cpu_busy"}]},
    /// where "mechanism" is "futex" | "pipe", "placement" is "same-cpu" | "across-cpus", a
    /// skeleton's "wake" is "broadcast" | "chain" | "gang" | "gang_table",
    /// "cpus" is [this process, peer], "one_way" is {"count",
    /// "p50_us", "p90_us", "p99_us", "p999_us", "max_us"}, "transport" is "ipc" | "ipc-futex"
    /// ("transport_used": what the framework's processes ran on), "samples" is "ports" |
    /// "table", and the ratios are null when their floor failed.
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
    /// JSON: {"machine": {"cpus", "cpu_model", "kernel", "cpu_idle"}, "ticks", "samples", "warmup",
    /// "one_way", "framework": [{"agents", "wait", "wake", "chains", "groups", "pinned", "spin_us",
    /// "ticks", "hops": {"sense", "neighbour", "command", "tick"}}], "baselines":
    /// [{"transport", "wait", "placement", "cpus", "one_way", "rtt_half", "neighbour_ratio":
    /// {"<N>": x}}]}, "wait" being "blocking" | "spinning", where each
    /// hop, "one_way" and "rtt_half" is {"count", "p50_us", "p90_us", "p99_us", "p999_us",
    /// "max_us"} (a hop is null where it has no samples, e.g. N = 1 has no neighbours),
    /// "transport" is "iceoryx2-event" | "iceoryx2-poll" | "unix-datagram", "placement" is
    /// "unpinned" | "same-cpu" | "across-cpus" and "cpus" is [this process, peer] or null.
    #[command(mut_args = super::negative_numbers, mut_arg("agents", |a| a.num_args(1..)))]
    Latency(super::bench_latency::LatencyArgs),
    /// What passing the neighbour terms costs a lockstep tick, on the bare chain skeleton.
    ///
    /// The chain skeleton of `bench lockstep` (futex wake-ups, the framework's chains, pinned,
    /// no law) three times per N, taking turns: without terms, with every agent passing its
    /// terms to its two ring neighbours over iceoryx2 pub/sub (a publisher per agent, a
    /// subscriber per neighbour, drained each turn, as the framework's neighbour services),
    /// and over an iceoryx2 blackboard (an entry per tick parity per agent, written in
    /// place). Both check at tick k that every neighbour's tick k−1 terms are there. Beside
    /// them the same-CPU futex hand-off floor, and each skeleton's CPU time per tick.
    ///
    /// JSON: {"machine": {"cpus", "cpu_model", "kernel", "cpu_idle"}, "load_1min": [at start, at end],
    /// "repeat", "handoff": {"count", "p50_us", "p90_us", "p99_us", "p999_us", "max_us"} or
    /// null, "rows": [{"agents", "exchange", "ticks", "loop_wall_s", "ticks_per_s",
    /// "vs_no_terms", "tick_cost_per_agent_handoffs", "world_cpu_us", "agent_cpu_us"}]},
    /// "exchange" being "none" | "pubsub" | "blackboard".
    #[command(mut_args = super::negative_numbers)]
    Exchange(super::bench_exchange::ExchangeArgs),
    /// [internal] The peer process of a `bench latency` baseline.
    #[command(hide = true)]
    LatencyPeer(super::bench_latency::PeerArgs),
    /// [internal] The peer process of `bench lockstep`'s hand-off floor.
    #[command(hide = true)]
    HandoffPeer(super::bench_floor::HandoffPeerArgs),
    /// [internal] An agent process of `bench lockstep`'s bare skeletons.
    #[command(hide = true)]
    SkeletonAgent(super::bench_floor::SkeletonAgentArgs),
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

/// `auto` (`None`) or a number of agents, for `--world-group-extra`.
fn parse_group_extra(text: &str) -> Result<Option<usize>, String> {
    match text {
        "auto" => Ok(None),
        n => n
            .parse()
            .map(Some)
            .map_err(|_| format!("`{n}` is neither `auto` nor a number of agents")),
    }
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
    /// Flock sizes to run, framework rows and skeletons alike (`5 20` or `5,20`).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [5, 20, 100])]
    pub agents: Vec<usize>,
    /// Wake-up strategies of the framework rows, side by side in this one run.
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [String::from("auto")])]
    pub wake: Vec<String>,
    /// Ticks per run at the smallest N; larger N run proportionally fewer (at least 500).
    /// The skeletons run the same ticks as the framework at each N.
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    /// Spin-before-block budgets to compare, µs (0: block at once); default: the automatic one.
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    pub spin_us: Vec<u64>,
    /// Runs per configuration and per skeleton; every figure is the median.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// The poll of a tick's last answer of each gang group before its next wait, µs
    /// (`[transport] tail_spin_us`; 0: it blocks as the others), for the framework rows and
    /// the skeletons alike (a skeleton's groups: its gangs, or the whole broadcast; chains
    /// have none, in the framework or the skeleton).
    #[arg(long, default_value_t = vtolflock_common::wake::LOCKSTEP_TAIL_SPIN_US)]
    pub tail_spin_us: u64,
    /// Service type of the framework rows (`both`: a row of each, side by side).
    #[arg(long, value_enum, default_value_t = TransportChoice::Both)]
    pub transport: TransportChoice,
    /// Where the framework rows' sense records, terms and commands go, side by side:
    /// `ports` (iceoryx2 services), `table` (the run's sample table; what `auto` picks on
    /// one host), or both (`ports,table`).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [SamplePath::Auto])]
    pub samples: Vec<SamplePath>,
    /// Agents the world's CPU's chain or group takes beyond each other one, side by side
    /// (`[transport] world_group_extra`): a number, or `auto` (from this machine's measured
    /// cross-CPU wake-up), e.g. `0,auto`. The skeletons keep `auto`.
    #[arg(long, num_args = 1.., value_delimiter = ',', value_parser = parse_group_extra,
          default_values = ["auto"])]
    pub world_group_extra: Vec<Option<usize>>,
    /// Round trips of the hand-off floor per placement (two one-way samples each).
    #[arg(long, default_value_t = 20_000)]
    pub handoff_samples: u64,
    /// Round trips before the hand-off floor records.
    #[arg(long, default_value_t = 2_000)]
    pub handoff_warmup: u64,
    /// Only the floors (hand-off and skeletons): no framework rows.
    #[arg(long)]
    pub floors_only: bool,
    /// Also write the document as JSON here (the shape in the command's help).
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
}

/// `--transport` of `bench lockstep`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportChoice {
    Ipc,
    IpcFutex,
    Both,
}

impl TransportChoice {
    fn kinds(self) -> Vec<TransportKind> {
        match self {
            Self::Ipc => vec![TransportKind::Ipc],
            Self::IpcFutex => vec![TransportKind::IpcFutex],
            Self::Both => TransportKind::ALL.to_vec(),
        }
    }
}

/// The five skeletons of every N and poll budget, in the tables' order: datagram and futex
/// broadcast, futex woken in chains and in gangs, and the gangs with a shared table in place
/// of the sample ports.
const SKELETONS: [(TransportKind, SkeletonWake); 5] = [
    (TransportKind::Ipc, SkeletonWake::Broadcast),
    (TransportKind::IpcFutex, SkeletonWake::Broadcast),
    (TransportKind::IpcFutex, SkeletonWake::Chain),
    (TransportKind::IpcFutex, SkeletonWake::Gang),
    (TransportKind::IpcFutex, SkeletonWake::GangTable),
];

/// How a benchmark run's processes were woken, as the tables and the JSON report it.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct TransportInfo {
    pub wake: String,
    pub chains: usize,
    /// Agents per chain or group, the world's CPU's first (empty for a broadcast).
    pub groups: Vec<usize>,
    pub pinned: bool,
    pub spin_us: u64,
    /// Where the sense records, terms and commands went (`[transport] samples`).
    pub samples: SamplePath,
}

impl TransportInfo {
    /// The resolved transport `t` of a flock of `n`.
    pub(crate) fn of(t: &vtolflock_common::wake::TransportParams, n: usize) -> Self {
        // Chains and gangs both come in a number, pinned or not; a broadcast is n of one.
        let grouped = matches!(t.wake, WakeStrategy::Chain | WakeStrategy::Gang);
        Self {
            wake: t.wake.as_str().to_string(),
            chains: if grouped { t.chains.min(n) } else { n },
            groups: match grouped {
                true => vtolflock_common::wake::WakePlan::new(n, t).block_sizes(),
                false => Vec::new(),
            },
            pinned: grouped && t.pin_cpus,
            spin_us: t.spin_us.unwrap_or(0),
            samples: t.samples,
        }
    }

    /// "broadcast, spin 50 µs", "2 chains, pinned, spin 0 µs" or "2 gangs (54 + 46), pinned,
    /// …" (the agents per group where they differ), and ", table" after a run whose samples
    /// went through the sample table.
    fn label(&self) -> String {
        let wake = self.wake_label();
        if self.samples.uses_table() {
            format!("{wake}, table")
        } else {
            wake
        }
    }

    fn wake_label(&self) -> String {
        if self.wake == "chain" || self.wake == "gang" {
            let sizes = match self.groups.windows(2).any(|w| w[0] != w[1]) {
                true => {
                    let each: Vec<String> = self.groups.iter().map(usize::to_string).collect();
                    format!(" ({})", each.join(" + "))
                }
                false => String::new(),
            };
            format!(
                "{} {}{}{sizes}, {}, spin {} µs",
                self.chains,
                self.wake,
                if self.chains == 1 { "" } else { "s" },
                if self.pinned { "pinned" } else { "unpinned" },
                self.spin_us
            )
        } else {
            format!("{}, spin {} µs", self.wake, self.spin_us)
        }
    }
}

#[derive(Debug, Serialize)]
struct HandoffRow {
    mechanism: Handoff,
    placement: &'static str,
    cpus: [usize; 2],
    one_way: HopStats,
}

#[derive(Debug, Serialize)]
struct SkeletonRow {
    agents: usize,
    transport: TransportKind,
    wake: SkeletonWake,
    /// The poll before each wait, µs (adaptive; 0: blocking), as the rows it is compared with.
    spin_us: u64,
    ticks: u64,
    /// Median over the repeats.
    loop_wall_s: f64,
    ticks_per_s: f64,
    /// Each run's figure, in the order run: the median hides a run the guest slowed.
    ticks_per_s_runs: Vec<f64>,
    /// CPU time per tick, µs (medians over the repeats): the world's, and an agent's (mean
    /// over the agents).
    world_cpu_us: Option<f64>,
    agent_cpu_us: Option<f64>,
    /// [`cpu_busy`], median over the repeats.
    cpu_busy: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Row {
    agents: usize,
    /// Asked for.
    transport: TransportKind,
    /// What the processes ran on.
    transport_used: TransportKind,
    #[serde(flatten)]
    info: TransportInfo,
    ticks: u64,
    loop_wall_s: f64,
    real_time_factor: f64,
    ticks_per_s: f64,
    /// Each run's figure, in the order run.
    ticks_per_s_runs: Vec<f64>,
    /// Wall time of one tick, µs.
    tick_wall_us: f64,
    vs_datagram_skeleton: Option<f64>,
    vs_futex_skeleton: Option<f64>,
    /// ÷ the futex skeleton woken in the framework's chains.
    vs_chain_skeleton: Option<f64>,
    /// ÷ the futex skeleton woken in the framework's gangs.
    vs_gang_skeleton: Option<f64>,
    /// Tick wall time ÷ N ÷ the same-CPU futex hand-off's p50.
    tick_cost_per_agent_handoffs: Option<f64>,
    /// The same in same-CPU pipe hand-offs (`perf bench sched pipe`'s unit).
    tick_cost_per_agent_pipe_handoffs: Option<f64>,
    /// CPU time per tick, µs (medians over the repeats): the world's, an agent's (mean over
    /// the agents) and the busiest agent's.
    world_cpu_us: Option<f64>,
    agent_cpu_us: Option<f64>,
    agent_max_cpu_us: Option<f64>,
    /// [`cpu_busy`], median over the repeats.
    cpu_busy: Option<f64>,
}

#[derive(Debug, Serialize)]
struct LockstepDoc {
    machine: super::bench_latency::Machine,
    load_1min: [f64; 2],
    repeat: usize,
    /// The tail poll of the framework rows and the skeletons, µs (`--tail-spin-us`).
    tail_spin_us: u64,
    handoff: Vec<HandoffRow>,
    skeletons: Vec<SkeletonRow>,
    rows: Vec<Row>,
}

fn swarm(
    n: usize,
    wake: &str,
    spin_us: Option<u64>,
    kind: TransportKind,
    ticks: u64,
) -> Result<Scenario> {
    let spin = spin_us.map_or(String::new(), |s| format!("spin_us = {s}\n"));
    let duration = ticks as f64 / 1000.0;
    let text = format!(
        "name = \"bench-{n}\"\nrate_hz = 1000.0\nduration_s = {duration}\nseed = 1\nmax_agents = {n}\n\
         [reference]\nkind = \"hover\"\nposition = [0.0, 10.0]\n[graph]\nkind = \"ring\"\n\
         [swarm]\ncount = {n}\nformation = \"circle\"\nstart_center = [0.0, 10.0]\n\
         [transport]\nkind = \"{kind}\"\nwake = \"{wake}\"\n{spin}"
    );
    Ok(Scenario::from_toml_str(&text, "<bench>")?)
}

/// The 1-minute load average, as the report states the load it ran under.
pub(super) fn load_1min() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(f64::NAN)
}

/// The median over the rounds in which both ran of `a`'s figure ÷ `b`'s (`None`: no such
/// round). Runs of one round are seconds apart, the rounds minutes: the ratio within a round
/// is the one the machine's drift disturbs least.
fn paired_ratio(a: &[Option<f64>], b: &[Option<f64>]) -> Option<f64> {
    median(
        a.iter()
            .zip(b)
            .filter_map(|(a, b)| Some(a.as_ref()? / b.as_ref()?))
            .collect(),
    )
}

/// How busy one tick keeps the machine's `cpus` CPUs: the CPU time all the run's processes
/// spent on it (the world's, and `n` agents' at their mean) ÷ the CPUs' time in its wall time
/// (1: never idle). The guest's drift slows work and wall alike and divides out, so this
/// shows what the wake plan leaves idle when ticks/s cannot (docs/performance-log.md).
fn cpu_busy(world_us: f64, agent_us: f64, n: usize, tick_wall_us: f64, cpus: usize) -> f64 {
    (world_us + n as f64 * agent_us) / (cpus.max(1) as f64 * tick_wall_us.max(1e-9))
}

pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// One framework configuration of the table, and its walls so far.
struct FrameworkConfig {
    kind: TransportKind,
    wake: String,
    spin_us: Option<u64>,
    scenario: Scenario,
    /// Per round: the run's tick-loop wall, `None` where it failed.
    walls: Vec<Option<f64>>,
    /// Per run: world, agent mean and agent max CPU µs per tick.
    cpus: [Vec<f64>; 3],
    /// Per run: [`cpu_busy`].
    busy: Vec<f64>,
    last: Option<crate::launcher::Launched>,
}

pub fn execute(cmd: BenchCommand, format: Format) -> Result<u8> {
    let args = match cmd {
        BenchCommand::Lockstep(a) => a,
        BenchCommand::Scale(a) => return scale(a, format),
        BenchCommand::Latency(a) => return super::bench_latency::execute(a, format),
        BenchCommand::LatencyPeer(a) => return super::bench_latency::peer(a),
        BenchCommand::HandoffPeer(a) => return super::bench_floor::handoff_peer(a),
        BenchCommand::SkeletonAgent(a) => return super::bench_floor::skeleton_agent(a),
        BenchCommand::Exchange(a) => return super::bench_exchange::execute(&a, format),
    };
    lockstep(&args, format)
}

fn lockstep(args: &LockstepArgs, format: Format) -> Result<u8> {
    let load_start = load_1min();
    let mut failures = 0u8;
    let repeat = args.repeat.max(1);

    // The hand-off floors first, on a machine not yet busy with this benchmark.
    let allowed = vtolflock_common::rt::allowed_cpus().context("reading this process's CPUs")?;
    // The runs' processes inherit this set.
    let cpus = allowed.len();
    let mut placements = vec![("same-cpu", [allowed[0], allowed[0]])];
    if let Some(&second) = allowed.get(1) {
        placements.push(("across-cpus", [allowed[0], second]));
    } else {
        tracing::warn!("only one CPU available: no across-CPUs hand-off");
    }
    let mut handoff = Vec::new();
    for mechanism in Handoff::ALL {
        for &(placement, cpus) in &placements {
            tracing::info!("hand-off floor: {}, {placement}", mechanism.as_str());
            match super::bench_floor::handoff(
                mechanism,
                cpus,
                args.handoff_warmup,
                args.handoff_samples,
            ) {
                Ok(one_way) => handoff.push(HandoffRow {
                    mechanism,
                    placement,
                    cpus,
                    one_way,
                }),
                Err(e) => {
                    tracing::error!("{} hand-off, {placement}: {e:#}", mechanism.as_str());
                    failures += 1;
                }
            }
        }
    }
    let same_cpu = |m: Handoff| {
        handoff
            .iter()
            .find(|h| h.mechanism == m && h.placement == "same-cpu")
            .map(|h| h.one_way.p50_us)
    };
    let (futex_us, pipe_us) = (same_cpu(Handoff::Futex), same_cpu(Handoff::Pipe));

    let smallest = args.agents.iter().copied().min().unwrap_or(1).max(1);
    let spins: Vec<Option<u64>> = if args.spin_us.is_empty() {
        vec![None]
    } else {
        args.spin_us.iter().copied().map(Some).collect()
    };
    let mut extras = args.world_group_extra.clone();
    extras.sort_unstable();
    extras.dedup();
    let mut rows = Vec::new();
    let mut skeletons = Vec::new();
    for &n in &args.agents {
        let ticks = (args.ticks * smallest as u64 / n.max(1) as u64).max(500);
        let mut configs = Vec::new();
        if !args.floors_only {
            for kind in args.transport.kinds() {
                for wake in &args.wake {
                    // A gang sleeps on a futex word: there is no gang row on datagrams.
                    if wake == "gang" && kind != TransportKind::IpcFutex {
                        if n == smallest {
                            tracing::warn!(
                                "--wake gang runs on ipc-futex only: no {kind} row for it"
                            );
                        }
                        continue;
                    }
                    // `auto` is `table` on one host: asked for both, one row.
                    let mut paths: Vec<SamplePath> =
                        args.samples.iter().map(|p| p.resolved(false)).collect();
                    paths.sort_unstable_by_key(|p| p.as_str());
                    paths.dedup();
                    let shapes = spins.iter().flat_map(|s| {
                        let extras = &extras;
                        paths
                            .iter()
                            .flat_map(move |p| extras.iter().map(move |x| (s, p, x)))
                    });
                    for (&spin_us, &samples, &extra) in shapes {
                        let mut scenario =
                            swarm(n, wake, spin_us, kind, ticks).with_context(|| {
                                format!("bench scenario N = {n}, wake = {wake}, transport = {kind}")
                            })?;
                        scenario.transport.samples = samples;
                        scenario.transport.world_group_extra = extra;
                        scenario.transport.tail_spin_us = Some(args.tail_spin_us);
                        configs.push(FrameworkConfig {
                            kind,
                            wake: wake.clone(),
                            spin_us,
                            scenario,
                            walls: Vec::new(),
                            cpus: Default::default(),
                            busy: Vec::new(),
                            last: None,
                        });
                    }
                }
            }
        }
        // The skeletons wait as the framework rows do: three per poll budget among them
        // (blocking against blocking, polling against polling).
        let mut skeleton_spins: Vec<u64> = configs
            .iter()
            .map(|c| c.scenario.transport.resolved(n).spin_us.unwrap_or(0))
            .collect();
        if skeleton_spins.is_empty() {
            skeleton_spins.extend(
                vtolflock_common::wake::TransportParams::default()
                    .resolved(n)
                    .spin_us,
            );
        }
        skeleton_spins.sort_unstable();
        skeleton_spins.dedup();
        // Per shape, per round: the run, `None` where it failed.
        type Rounds = Vec<Option<super::bench_floor::SkeletonRun>>;
        let mut skeleton_runs: Vec<(SkeletonShape, Rounds)> = skeleton_spins
            .iter()
            .flat_map(|&spin| {
                let spin = std::time::Duration::from_micros(spin);
                SKELETONS.map(|(kind, wake)| {
                    let exchange = super::bench_floor::Exchange::None;
                    (
                        SkeletonShape {
                            kind,
                            wake,
                            exchange,
                            spin,
                            tail_spin: std::time::Duration::from_micros(args.tail_spin_us),
                        },
                        Vec::new(),
                    )
                })
            })
            .collect();
        let warmup = (ticks / 10).min(100);
        for r in 0..repeat {
            for c in &mut configs {
                let quiet = LaunchOptions {
                    progress: false,
                    agent_args: Vec::new(),
                    child_args: Vec::new(),
                    ..LaunchOptions::default()
                };
                tracing::info!(
                    "framework N = {n}, {}, wake = {}: run {} of {repeat}",
                    c.kind,
                    c.wake,
                    r + 1
                );
                match launch(&c.scenario, &quiet) {
                    Ok(run) if run.report.outcome == Outcome::Interrupted => {
                        bail!(super::bench_floor::Interrupted);
                    }
                    // A run the launcher had to give up on (a process died during start-up,
                    // the world died) measured nothing: counted as a failure with its cause,
                    // not as a row of 0 ticks/s.
                    Ok(crate::launcher::Launched {
                        report:
                            vtolflock_world::report::RunReport {
                                outcome: Outcome::Failed(cause),
                                ..
                            },
                        ..
                    }) => {
                        tracing::error!(
                            "N = {n}, wake = {}, transport = {}: the run failed: {cause}",
                            c.wake,
                            c.kind
                        );
                        c.walls.push(None);
                        failures += 1;
                    }
                    Ok(run) => {
                        c.walls.push(Some(run.report.tick_loop_wall_s.max(1e-9)));
                        if let Some(cpu) = run.report.cpu {
                            let figures = [
                                cpu.world_us_per_tick,
                                cpu.agent_us_per_tick,
                                cpu.agent_max_us_per_tick,
                            ];
                            for (v, f) in c.cpus.iter_mut().zip(figures) {
                                v.extend(f);
                            }
                            if let (Some(w), Some(a)) =
                                (cpu.world_us_per_tick, cpu.agent_us_per_tick)
                            {
                                let wall_us = run.report.tick_loop_wall_s * 1e6
                                    / run.report.ticks.max(1) as f64;
                                c.busy.push(cpu_busy(w, a, n, wall_us, cpus));
                            }
                        }
                        c.last = Some(run);
                    }
                    Err(e) => {
                        // One failed size must not cost the whole table.
                        tracing::error!(
                            "N = {n}, wake = {}, transport = {}: {e:#}",
                            c.wake,
                            c.kind
                        );
                        c.walls.push(None);
                        failures += 1;
                    }
                }
            }
            // The skeletons take turns in which goes first, so that a drifting load
            // favours neither.
            let mut order: Vec<usize> = (0..skeleton_runs.len()).collect();
            if r % 2 == 1 {
                order.reverse();
            }
            for i in order {
                let shape = skeleton_runs[i].0;
                let (kind, wake, spin) = (shape.kind, shape.wake, shape.spin.as_micros());
                tracing::info!(
                    "skeleton N = {n}, {kind}, {wake:?}, spin {spin} µs: run {} of {repeat}",
                    r + 1
                );
                match super::bench_floor::skeleton(shape, n, ticks, warmup) {
                    Ok(run) => skeleton_runs[i].1.push(Some(run)),
                    Err(e)
                        if e.downcast_ref::<super::bench_floor::Interrupted>()
                            .is_some() =>
                    {
                        return Err(e);
                    }
                    Err(e) => {
                        tracing::error!(
                            "skeleton N = {n}, {kind}, {wake:?}, spin {spin} µs: {e:#}"
                        );
                        skeleton_runs[i].1.push(None);
                        failures += 1;
                    }
                }
            }
        }
        let mut skeleton_rate = std::collections::HashMap::new();
        for (shape, rounds) in skeleton_runs {
            let spin = u64::try_from(shape.spin.as_micros()).unwrap_or(u64::MAX);
            let rate =
                |r: &super::bench_floor::SkeletonRun| ticks as f64 / r.wall.as_secs_f64().max(1e-9);
            let by_round: Vec<Option<f64>> = rounds.iter().map(|r| r.as_ref().map(rate)).collect();
            let runs: Vec<_> = rounds.into_iter().flatten().collect();
            let Some(wall) = median(
                runs.iter()
                    .map(|r| r.wall.as_secs_f64().max(1e-9))
                    .collect(),
            ) else {
                continue;
            };
            let row = SkeletonRow {
                agents: n,
                transport: shape.kind,
                wake: shape.wake,
                spin_us: spin,
                ticks,
                loop_wall_s: wall,
                ticks_per_s: ticks as f64 / wall,
                ticks_per_s_runs: runs.iter().map(rate).collect(),
                world_cpu_us: median(runs.iter().map(|r| r.world_cpu_us_per_tick).collect()),
                cpu_busy: median(
                    runs.iter()
                        .filter_map(|r| {
                            let wall_us = r.wall.as_secs_f64() * 1e6 / ticks.max(1) as f64;
                            Some(cpu_busy(
                                r.world_cpu_us_per_tick,
                                r.agent_cpu_us_per_tick?,
                                n,
                                wall_us,
                                cpus,
                            ))
                        })
                        .collect(),
                ),
                agent_cpu_us: median(
                    runs.iter()
                        .filter_map(|r| r.agent_cpu_us_per_tick)
                        .collect(),
                ),
            };
            skeleton_rate.insert((shape.kind, shape.wake, spin), by_round);
            skeletons.push(row);
        }
        for c in configs {
            let (Some(wall), Some(run)) =
                (median(c.walls.iter().flatten().copied().collect()), c.last)
            else {
                continue;
            };
            let [world_cpu, agent_cpu, agent_max_cpu] = c.cpus.map(median);
            let r = &run.report;
            let by_round: Vec<Option<f64>> = c
                .walls
                .iter()
                .map(|w| w.map(|w| r.ticks as f64 / w))
                .collect();
            let ticks_per_s_runs = by_round.iter().flatten().copied().collect();
            let ticks_per_s = r.ticks as f64 / wall;
            let tick_wall_us = 1e6 / ticks_per_s;
            let t = c.scenario.transport.resolved(n);
            let spin = t.spin_us.unwrap_or(0);
            let vs = |kind, wake| {
                skeleton_rate
                    .get(&(kind, wake, spin))
                    .and_then(|s| paired_ratio(&by_round, s))
            };
            let row = Row {
                agents: n,
                transport: c.kind,
                transport_used: run.transport,
                info: TransportInfo::of(&t, n),
                ticks: r.ticks,
                loop_wall_s: wall,
                real_time_factor: r.sim_time_s / wall,
                ticks_per_s,
                ticks_per_s_runs,
                tick_wall_us,
                vs_datagram_skeleton: vs(TransportKind::Ipc, SkeletonWake::Broadcast),
                vs_futex_skeleton: vs(TransportKind::IpcFutex, SkeletonWake::Broadcast),
                vs_chain_skeleton: vs(TransportKind::IpcFutex, SkeletonWake::Chain),
                vs_gang_skeleton: vs(TransportKind::IpcFutex, SkeletonWake::Gang),
                tick_cost_per_agent_handoffs: futex_us
                    .map(|h| tick_wall_us / n.max(1) as f64 / h.max(1e-9)),
                tick_cost_per_agent_pipe_handoffs: pipe_us
                    .map(|h| tick_wall_us / n.max(1) as f64 / h.max(1e-9)),
                world_cpu_us: world_cpu,
                agent_cpu_us: agent_cpu,
                agent_max_cpu_us: agent_max_cpu,
                cpu_busy: median(c.busy),
            };
            tracing::info!(n, wake = %c.wake, spin = ?c.spin_us, rtf = row.real_time_factor, "bench run done");
            rows.push(row);
        }
        tracing::info!(n, "bench size done");
    }
    let doc = LockstepDoc {
        machine: super::bench_latency::machine(),
        load_1min: [load_start, load_1min()],
        repeat,
        tail_spin_us: args.tail_spin_us,
        handoff,
        skeletons,
        rows,
    };
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&doc)?),
        Format::Text => print!("{}", lockstep_table(&doc)),
    }
    Ok(u8::from(failures > 0))
}

pub(super) fn fmt_opt(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or_else(|| "—".to_string(), f)
}

/// The first line of a bench table: the machine, the load it ran under, the repeats.
pub(super) fn machine_line(
    machine: &super::bench_latency::Machine,
    load_1min: [f64; 2],
    repeat: usize,
) -> String {
    format!(
        "machine: {} CPUs, {}, kernel {}, {}; 1-minute load {:.2} at the start, {:.2} at the end; medians of {} runs",
        machine.cpus,
        machine.cpu_model,
        machine.kernel,
        machine.cpu_idle,
        load_1min[0],
        load_1min[1],
        repeat
    )
}

/// The hand-off lines and the markdown table.
fn lockstep_table(doc: &LockstepDoc) -> String {
    use std::fmt::Write;
    let mut out = machine_line(&doc.machine, doc.load_1min, doc.repeat);
    out.push('\n');
    let _ = writeln!(
        out,
        "tail poll: {} µs, framework gangs and the gang and broadcast skeletons alike (a tick's last answer of each group polls this long before its next wait; chains have none)",
        doc.tail_spin_us
    );
    for h in &doc.handoff {
        let _ = writeln!(
            out,
            "hand-off floor ({} ping-pong between two processes, one-way), {} (CPUs {}, {}): p50 {:.2} µs, p99 {:.2} µs ({} samples)",
            h.mechanism.as_str(),
            h.placement.replace('-', " "),
            h.cpus[0],
            h.cpus[1],
            h.one_way.p50_us,
            h.one_way.p99_us,
            h.one_way.count
        );
    }
    let _ = writeln!(out);
    // The skeletons of N (datagram, futex, futex in chains) that wait as a row with poll
    // `spin` does (any, without).
    let skeletons = |n: usize, spin: Option<u64>| {
        SKELETONS.map(|(kind, wake)| {
            doc.skeletons
                .iter()
                .find(|s| {
                    s.agents == n
                        && s.transport == kind
                        && s.wake == wake
                        && spin.is_none_or(|v| v == s.spin_us)
                })
                .map(|s| s.ticks_per_s)
        })
    };
    let _ = writeln!(
        out,
        "| N | transport | wake | framework ticks/s | datagram skeleton ticks/s | futex skeleton ticks/s | futex chain skeleton ticks/s | futex gang skeleton ticks/s | futex gang table skeleton ticks/s | framework ÷ datagram | framework ÷ futex | framework ÷ chain | framework ÷ gang | futex ÷ datagram | chain ÷ datagram | gang ÷ datagram | gang table ÷ datagram | per-agent tick cost (futex / pipe hand-offs) |"
    );
    let _ = writeln!(
        out,
        "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    let mut sizes: Vec<usize> = doc.skeletons.iter().map(|s| s.agents).collect();
    sizes.extend(doc.rows.iter().map(|r| r.agents));
    sizes.sort_unstable();
    sizes.dedup();
    let rate = |v: f64| format!("{v:.0}");
    let ratio = |v: f64| format!("{v:.2}×");
    let mut not_wired = false;
    for n in sizes {
        let floors = |out: &mut String, lead: String| {
            let [d, f, c, g, t] = skeletons(n, None);
            let _ = writeln!(
                out,
                "{lead} {} | {} | {} | {} | {} | — | — | — | — | {} | {} | {} | {} | — |",
                fmt_opt(d, rate),
                fmt_opt(f, rate),
                fmt_opt(c, rate),
                fmt_opt(g, rate),
                fmt_opt(t, rate),
                fmt_opt(d.zip(f).map(|(d, f)| f / d), ratio),
                fmt_opt(d.zip(c).map(|(d, c)| c / d), ratio),
                fmt_opt(d.zip(g).map(|(d, g)| g / d), ratio),
                fmt_opt(d.zip(t).map(|(d, t)| t / d), ratio)
            );
        };
        let rows: Vec<&Row> = doc.rows.iter().filter(|r| r.agents == n).collect();
        if rows.is_empty() {
            floors(&mut out, format!("| {n} | — | — | — |"));
        }
        for r in rows {
            let [d, f, c, g, t] = skeletons(n, Some(r.info.spin_us));
            let transport = if r.transport == r.transport_used {
                r.transport.to_string()
            } else {
                not_wired = true;
                format!("{} (ran {})*", r.transport, r.transport_used)
            };
            let _ = writeln!(
                out,
                "| {n} | {transport} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.info.label(),
                r.ticks_per_s,
                fmt_opt(d, rate),
                fmt_opt(f, rate),
                fmt_opt(c, rate),
                fmt_opt(g, rate),
                fmt_opt(t, rate),
                fmt_opt(r.vs_datagram_skeleton, ratio),
                fmt_opt(r.vs_futex_skeleton, ratio),
                fmt_opt(r.vs_chain_skeleton, ratio),
                fmt_opt(r.vs_gang_skeleton, ratio),
                fmt_opt(d.zip(f).map(|(d, f)| f / d), ratio),
                fmt_opt(d.zip(c).map(|(d, c)| c / d), ratio),
                fmt_opt(d.zip(g).map(|(d, g)| g / d), ratio),
                fmt_opt(d.zip(t).map(|(d, t)| t / d), ratio),
                match (
                    r.tick_cost_per_agent_handoffs,
                    r.tick_cost_per_agent_pipe_handoffs
                ) {
                    (None, None) => "—".to_string(),
                    (f, p) => format!(
                        "{} / {}",
                        fmt_opt(f, |v| format!("{v:.1}")),
                        fmt_opt(p, |v| format!("{v:.1}"))
                    ),
                },
            );
        }
    }
    if not_wired {
        let _ = writeln!(
            out,
            "\n* the process drivers do not take `[transport] kind` yet: these rows ran on ipc."
        );
    }
    cpu_table(doc, &mut out);
    if doc.repeat > 1 {
        runs_table(doc, &mut out);
    }
    out
}

/// Each run's ticks/s in the order run, under the medians: a run the guest slowed shows.
fn runs_table(doc: &LockstepDoc, out: &mut String) {
    use std::fmt::Write;
    let list = |v: &[f64]| {
        v.iter()
            .map(|t| format!("{t:.0}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let _ = writeln!(
        out,
        "\nEach run's ticks/s, in the order run (framework and skeletons take turns):\n"
    );
    let _ = writeln!(out, "| N | run | ticks/s |");
    let _ = writeln!(out, "|---:|---|---|");
    for r in &doc.rows {
        let _ = writeln!(
            out,
            "| {} | framework, {}, {} | {} |",
            r.agents,
            r.transport_used,
            r.info.label(),
            list(&r.ticks_per_s_runs)
        );
    }
    for s in &doc.skeletons {
        let _ = writeln!(
            out,
            "| {} | {}, spin {} µs | {} |",
            s.agents,
            skeleton_name(s.transport, s.wake),
            s.spin_us,
            list(&s.ticks_per_s_runs)
        );
    }
}

/// A skeleton as the tables name it.
fn skeleton_name(kind: TransportKind, wake: SkeletonWake) -> &'static str {
    match (kind, wake) {
        (TransportKind::Ipc, _) => "datagram skeleton",
        (TransportKind::IpcFutex, SkeletonWake::Broadcast) => "futex skeleton",
        (TransportKind::IpcFutex, SkeletonWake::Chain) => "futex chain skeleton",
        (TransportKind::IpcFutex, SkeletonWake::Gang) => "futex gang skeleton",
        (TransportKind::IpcFutex, SkeletonWake::GangTable) => "futex gang table skeleton",
    }
}

/// Where the tick goes: CPU µs per tick of the world and of an agent, framework beside the
/// skeletons of the same N.
fn cpu_table(doc: &LockstepDoc, out: &mut String) {
    use std::fmt::Write;
    let us = |v: Option<f64>| fmt_opt(v, |v| format!("{v:.1}"));
    let busy = |v: Option<f64>| v.map_or(String::new(), |v| format!(", busy {v:.2}"));
    // The datagram, futex, futex chain, futex gang and gang table skeletons of N that poll
    // `spin` µs, as five cells.
    let skeleton_cells = |n: usize, spin: u64| {
        SKELETONS
            .map(|(kind, wake)| {
                doc.skeletons
                    .iter()
                    .find(|s| {
                        s.agents == n && s.transport == kind && s.wake == wake && s.spin_us == spin
                    })
                    .map_or_else(
                        || "—".to_string(),
                        |s| {
                            format!(
                                "{} / {}{}",
                                us(s.world_cpu_us),
                                us(s.agent_cpu_us),
                                busy(s.cpu_busy)
                            )
                        },
                    )
            })
            .join(" | ")
    };
    let _ = writeln!(
        out,
        "\nCPU time per tick, µs (world / agent: the agents' mean; framework also the busiest agent; busy: the CPU time of all the processes ÷ the CPUs' time in the tick's wall, 1 = never idle):\n"
    );
    let _ = writeln!(
        out,
        "| N | transport | framework world / agent (max) | datagram skeleton world / agent | futex skeleton world / agent | futex chain skeleton world / agent | futex gang skeleton world / agent | futex gang table skeleton world / agent |"
    );
    let _ = writeln!(out, "|---:|---|---:|---:|---:|---:|---:|---:|");
    for r in &doc.rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} / {} ({}){} | {} |",
            r.agents,
            r.transport,
            us(r.world_cpu_us),
            us(r.agent_cpu_us),
            us(r.agent_max_cpu_us),
            busy(r.cpu_busy),
            skeleton_cells(r.agents, r.info.spin_us),
        );
    }
    // `--floors-only`, or an N whose framework rows all failed: the skeletons alone.
    let mut alone: Vec<(usize, u64)> = doc
        .skeletons
        .iter()
        .filter(|s| !doc.rows.iter().any(|r| r.agents == s.agents))
        .map(|s| (s.agents, s.spin_us))
        .collect();
    alone.sort_unstable();
    alone.dedup();
    for (n, spin) in alone {
        let _ = writeln!(out, "| {n} | — | — | {} |", skeleton_cells(n, spin));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(subcommand)]
        bench: BenchCommand,
    }

    #[test]
    fn busy_is_the_processes_cpu_time_over_the_cpus_time_in_the_tick() {
        // A world of 100 µs and 20 agents of 10 µs in a 250 µs tick on 2 CPUs: 300 of 500.
        assert!((cpu_busy(100.0, 10.0, 20, 250.0, 2) - 0.6).abs() < 1e-12);
        // Work that fills both CPUs for the whole tick.
        assert!((cpu_busy(0.0, 50.0, 4, 100.0, 2) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_ratio_pairs_the_runs_of_one_round_and_drops_a_round_with_a_failure() {
        // The framework ran 100, 50 (a slow phase), –, 90; the skeleton 50, 25, 40, –.
        let framework = [Some(100.0), Some(50.0), None, Some(90.0)];
        let skeleton = [Some(50.0), Some(25.0), Some(40.0), None];
        // Rounds 1 and 2 count: 2.0 and 2.0. The medians' ratio (90 ÷ 40) would say 2.25.
        assert_eq!(paired_ratio(&framework, &skeleton), Some(2.0));
        assert_eq!(paired_ratio(&framework[2..], &skeleton[2..]), None);
        assert_eq!(paired_ratio(&[Some(3.0)], &[Some(2.0)]), Some(1.5));
    }

    #[test]
    fn lockstep_help_states_the_json_shape_and_flags_parse() {
        let mut cmd = Cli::command();
        cmd.build();
        let help = cmd
            .find_subcommand_mut("lockstep")
            .expect("lockstep")
            .render_long_help()
            .to_string();
        for text in [
            "JSON: {\"machine\"",
            "\"skeletons\"",
            "\"tick_cost_per_agent_handoffs\"",
            "--transport",
            "--floors-only",
            "--handoff-samples",
        ] {
            assert!(help.contains(text), "{text}: {help}");
        }
        for ok in [
            &["t", "lockstep"][..],
            &["t", "lockstep", "--transport", "both", "--agents", "2,5"],
            &["t", "lockstep", "--transport", "ipc-futex", "--floors-only"],
        ] {
            assert!(Cli::try_parse_from(ok).is_ok(), "{ok:?}");
        }
        for bad in [
            &["t", "lockstep", "--transport", "futex"][..],
            &["t", "lockstep", "--handoff-samples", "many"],
        ] {
            assert!(Cli::try_parse_from(bad).is_err(), "{bad:?}");
        }
        // The hidden peers parse what the floors pass them.
        assert!(
            Cli::try_parse_from([
                "t",
                "skeleton-agent",
                "--run-id",
                "p1t2",
                "--transport",
                "ipc-futex",
                "--id",
                "3",
                "--agents",
                "5",
                "--next",
                "4",
                "--cpu",
                "1"
            ])
            .is_ok()
        );
        assert!(
            Cli::try_parse_from([
                "t",
                "handoff-peer",
                "--run-id",
                "p1t2",
                "--mechanism",
                "pipe"
            ])
            .is_ok()
        );
    }

    #[test]
    fn the_table_marks_rows_that_ran_on_another_transport() {
        let stats = HopStats {
            count: 2,
            p50_us: 2.0,
            p90_us: 3.0,
            p99_us: 4.0,
            p999_us: 5.0,
            max_us: 6.0,
        };
        let row = |kind| Row {
            agents: 5,
            transport: kind,
            transport_used: TransportKind::Ipc,
            info: TransportInfo {
                wake: "broadcast".into(),
                chains: 5,
                groups: Vec::new(),
                pinned: false,
                spin_us: 50,
                samples: SamplePath::Ports,
            },
            ticks: 10,
            loop_wall_s: 0.001,
            real_time_factor: 10.0,
            ticks_per_s: 10_000.0,
            ticks_per_s_runs: vec![10_000.0],
            tick_wall_us: 100.0,
            vs_datagram_skeleton: Some(0.5),
            vs_futex_skeleton: Some(0.25),
            vs_chain_skeleton: Some(0.2),
            vs_gang_skeleton: Some(0.1),
            tick_cost_per_agent_handoffs: Some(10.0),
            tick_cost_per_agent_pipe_handoffs: None,
            world_cpu_us: Some(40.0),
            agent_cpu_us: Some(12.5),
            agent_max_cpu_us: Some(30.0),
            cpu_busy: Some(0.9),
        };
        let doc = LockstepDoc {
            machine: super::super::bench_latency::machine(),
            load_1min: [1.0, 2.0],
            repeat: 1,
            tail_spin_us: 1000,
            handoff: vec![HandoffRow {
                mechanism: Handoff::Futex,
                placement: "same-cpu",
                cpus: [0, 0],
                one_way: stats,
            }],
            skeletons: vec![
                // Blocking skeletons: not the rows' (which poll 50 µs), so never shown.
                SkeletonRow {
                    agents: 5,
                    transport: TransportKind::Ipc,
                    wake: SkeletonWake::Broadcast,
                    spin_us: 0,
                    ticks: 10,
                    loop_wall_s: 0.01,
                    ticks_per_s: 1_000.0,
                    ticks_per_s_runs: vec![1_000.0],
                    world_cpu_us: Some(99.0),
                    agent_cpu_us: Some(99.0),
                    cpu_busy: Some(0.5),
                },
                SkeletonRow {
                    agents: 5,
                    transport: TransportKind::Ipc,
                    wake: SkeletonWake::Broadcast,
                    spin_us: 50,
                    ticks: 10,
                    loop_wall_s: 0.0005,
                    ticks_per_s: 20_000.0,
                    ticks_per_s_runs: vec![20_000.0],
                    world_cpu_us: Some(20.0),
                    agent_cpu_us: Some(8.0),
                    cpu_busy: None,
                },
                SkeletonRow {
                    agents: 5,
                    transport: TransportKind::IpcFutex,
                    wake: SkeletonWake::Broadcast,
                    spin_us: 50,
                    ticks: 10,
                    loop_wall_s: 0.00025,
                    ticks_per_s: 40_000.0,
                    ticks_per_s_runs: vec![40_000.0],
                    world_cpu_us: Some(10.0),
                    agent_cpu_us: None,
                    cpu_busy: None,
                },
                SkeletonRow {
                    agents: 5,
                    transport: TransportKind::IpcFutex,
                    wake: SkeletonWake::Chain,
                    spin_us: 50,
                    ticks: 10,
                    loop_wall_s: 0.0002,
                    ticks_per_s: 50_000.0,
                    ticks_per_s_runs: vec![50_000.0],
                    world_cpu_us: Some(5.0),
                    agent_cpu_us: Some(4.0),
                    cpu_busy: Some(0.95),
                },
                SkeletonRow {
                    agents: 5,
                    transport: TransportKind::IpcFutex,
                    wake: SkeletonWake::Gang,
                    spin_us: 50,
                    ticks: 10,
                    loop_wall_s: 0.000125,
                    ticks_per_s: 80_000.0,
                    ticks_per_s_runs: vec![80_000.0],
                    world_cpu_us: Some(6.0),
                    agent_cpu_us: Some(2.0),
                    cpu_busy: None,
                },
                SkeletonRow {
                    agents: 5,
                    transport: TransportKind::IpcFutex,
                    wake: SkeletonWake::GangTable,
                    spin_us: 50,
                    ticks: 10,
                    loop_wall_s: 0.0000625,
                    ticks_per_s: 160_000.0,
                    ticks_per_s_runs: vec![160_000.0],
                    world_cpu_us: Some(3.0),
                    agent_cpu_us: Some(1.0),
                    cpu_busy: None,
                },
            ],
            rows: vec![row(TransportKind::Ipc), row(TransportKind::IpcFutex)],
        };
        let t = lockstep_table(&doc);
        let (speed, cpu) = t.split_once("CPU time per tick").expect("two tables");
        assert!(
            cpu.contains(
                "| 5 | ipc | 40.0 / 12.5 (30.0), busy 0.90 | 20.0 / 8.0 | 10.0 / — | 5.0 / 4.0, busy 0.95 | 6.0 / 2.0 | 3.0 / 1.0 |"
            ),
            "{t}"
        );
        let rows: Vec<&str> = speed.lines().filter(|l| l.starts_with("| ")).collect();
        assert_eq!(rows.len(), 3, "{t}");
        let cells = rows[0].matches('|').count();
        assert!(rows.iter().all(|r| r.matches('|').count() == cells), "{t}");
        assert!(t.contains("| 5 | ipc | broadcast, spin 50 µs | 10000 | 20000 | 40000 | 50000 | 80000 | 160000 | 0.50× | 0.25× | 0.20× | 0.10× | 2.00× | 2.50× | 4.00× | 8.00× | 10.0 / — |"), "{t}");
        assert!(
            t.contains("ipc-futex (ran ipc)*") && t.contains("\n* the process drivers"),
            "{t}"
        );
        assert!(t.contains("hand-off floor (futex ping-pong"), "{t}");
    }

    #[test]
    fn a_row_on_the_sample_table_says_so() {
        let info = |samples, groups: &[usize]| TransportInfo {
            wake: "gang".into(),
            chains: 2,
            groups: groups.to_vec(),
            pinned: true,
            spin_us: 0,
            samples,
        };
        assert_eq!(
            info(SamplePath::Ports, &[50, 50]).label(),
            "2 gangs, pinned, spin 0 µs"
        );
        assert_eq!(
            info(SamplePath::Table, &[54, 46]).label(),
            "2 gangs (54 + 46), pinned, spin 0 µs, table"
        );
    }

    #[test]
    fn the_cpu_table_shows_skeletons_that_ran_without_a_framework_row() {
        let skeleton = |kind, wake, world: f64, agent: f64| SkeletonRow {
            agents: 100,
            transport: kind,
            wake,
            spin_us: 0,
            ticks: 500,
            loop_wall_s: 1.0,
            ticks_per_s: 500.0,
            ticks_per_s_runs: vec![500.0],
            world_cpu_us: Some(world),
            agent_cpu_us: Some(agent),
            cpu_busy: Some(0.8),
        };
        let doc = LockstepDoc {
            machine: super::super::bench_latency::machine(),
            load_1min: [1.0, 1.0],
            repeat: 1,
            tail_spin_us: 0,
            handoff: Vec::new(),
            skeletons: vec![
                skeleton(TransportKind::Ipc, SkeletonWake::Broadcast, 700.0, 18.0),
                skeleton(TransportKind::IpcFutex, SkeletonWake::Chain, 178.0, 14.6),
                skeleton(TransportKind::IpcFutex, SkeletonWake::Gang, 190.0, 9.1),
            ],
            rows: Vec::new(),
        };
        let t = lockstep_table(&doc);
        let (_, cpu) = t.split_once("CPU time per tick").expect("two tables");
        assert!(
            cpu.contains(
                "| 100 | — | — | 700.0 / 18.0, busy 0.80 | — | 178.0 / 14.6, busy 0.80 | 190.0 / 9.1, busy 0.80 |"
            ),
            "{t}"
        );
        assert_eq!(
            cpu.lines().filter(|l| l.starts_with("| 100 ")).count(),
            1,
            "{t}"
        );
    }
}
