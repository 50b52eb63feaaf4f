//! The roles `run` spawns: `world` and `agent`. Users rarely start these by hand.

use anyhow::Result;
use std::time::Duration;
use vtolflock_common::rt::{self, RtRequest};
use vtolflock_common::run::RunId;
use vtolflock_common::transport::{Ipc, IpcFutex, TransportKind};

/// Real-time scheduling of the processes `run` spawns (SCHED_FIFO, CPU set). `run` takes
/// these and hands them to every child; each role applies them before it starts.
#[derive(Debug, Clone, PartialEq, Eq, clap::Args)]
pub struct RtArgs {
    /// Put the world, the agents and the planner on SCHED_FIFO (real-time scheduling), all at
    /// the same priority (see common/src/rt.rs for why). Where the system does not allow it
    /// (no CAP_SYS_NICE, RLIMIT_RTPRIO too low), one warning, and the run goes on normally.
    #[arg(long)]
    pub rt: bool,
    /// SCHED_FIFO priority of every role, 1-99 (with --rt).
    #[arg(long, value_name = "P", default_value_t = rt::DEFAULT_PRIORITY, requires = "rt",
          value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: i32,
    /// Keep the world, agents and planner on these CPUs, e.g. `1` or `0-1` (as `taskset -c`).
    /// The wake plan's per-chain pinning then counts inside this set: chain c on its c-th CPU.
    /// Also allowed without --rt (pinning only). A CPU this process may not use is an error.
    /// Default: all CPUs.
    #[arg(long, value_name = "LIST", value_parser = parse_cpus)]
    pub rt_cpus: Option<CpuList>,
}

/// A parsed `--rt-cpus` list (a newtype, so that clap takes it as one value).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuList(pub Vec<usize>);

fn parse_cpus(text: &str) -> Result<CpuList, rt::CpuListError> {
    rt::parse_cpu_list(text).map(CpuList)
}

impl Default for RtArgs {
    fn default() -> Self {
        Self {
            rt: false,
            rt_priority: rt::DEFAULT_PRIORITY,
            rt_cpus: None,
        }
    }
}

impl RtArgs {
    /// What the flags ask for; `None` when they ask for nothing.
    #[must_use]
    pub fn request(&self) -> Option<RtRequest> {
        let req = RtRequest {
            fifo_priority: self.rt.then_some(self.rt_priority),
            cpus: self.rt_cpus.as_ref().map(|c| c.0.clone()),
        };
        (req.fifo_priority.is_some() || req.cpus.is_some()).then_some(req)
    }

    /// The same request as flags for a child's command line.
    #[must_use]
    pub fn to_child_args(req: &RtRequest) -> Vec<String> {
        let mut args = Vec::new();
        if let Some(p) = req.fifo_priority {
            args.extend(["--rt".to_string(), "--rt-priority".into(), p.to_string()]);
        }
        if let Some(cpus) = &req.cpus {
            args.extend(["--rt-cpus".to_string(), rt::format_cpu_list(cpus)]);
        }
        args
    }

    /// Applies the request to this role's process before it starts; what the system refuses
    /// is a warning (the launcher has already warned once, so this is rare), never an error.
    pub(crate) fn apply(&self, role: &str) {
        let Some(req) = self.request() else {
            return;
        };
        let problems = rt::apply(&req);
        for p in &problems {
            tracing::warn!("{role}: {p}; going on without it");
        }
        if problems.is_empty() {
            tracing::debug!(
                "{role}: SCHED_FIFO {:?}, CPUs {:?}",
                req.fifo_priority,
                req.cpus.as_deref().map(rt::format_cpu_list)
            );
        }
    }
}

/// Arguments every role takes: which run it belongs to.
#[derive(Debug, clap::Args)]
pub struct RoleArgs {
    /// Run id chosen by the launcher (names the iceoryx2 namespace: shm prefix and root).
    #[arg(long)]
    pub run_id: String,
    /// The run's iceoryx2 service type (`[transport] kind`); every process of a run must use
    /// the same one.
    #[arg(long, value_name = "ipc|ipc-futex", default_value = "ipc-futex")]
    pub transport: TransportKind,
}

impl RoleArgs {
    pub(crate) fn run(&self) -> Result<RunId> {
        Ok(RunId::parse(&self.run_id)?)
    }
}

#[derive(Debug, clap::Args)]
pub struct WorldArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Fail the run if one tick's commands take longer than this, ms of wall time.
    #[arg(long, default_value_t = 10_000)]
    pub tick_timeout_ms: u64,
    /// Record the run to this MCAP file (`run --record`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<std::path::PathBuf>,
    /// View channels per simulated second, or `full` (every tick).
    #[arg(long, default_value = "50", value_parser = parse_record_rate)]
    pub record_rate: vtolflock_world::record::RecordRate,
    /// Start a new recording file past this size, MB.
    #[arg(long, value_name = "MB")]
    pub record_split_mb: Option<f64>,
    /// Test hook: hang at this tick (no status, no waits, deaf to SIGTERM).
    #[arg(long, hide = true)]
    pub test_hang_at_tick: Option<u64>,
}

/// `--record-rate`: `full` or Hz.
///
/// # Errors
/// The rule and the value.
pub fn parse_record_rate(s: &str) -> Result<vtolflock_world::record::RecordRate, String> {
    s.parse()
}

/// `--record-split-mb` as bytes.
///
/// # Errors
/// A size outside (0, 1e6] MB.
pub fn split_bytes(mb: Option<f64>) -> Result<Option<u64>> {
    match mb {
        None => Ok(None),
        Some(mb) if mb > 0.0 && mb <= 1e6 => Ok(Some((mb * 1e6) as u64)),
        Some(mb) => anyhow::bail!("`--record-split-mb`: must be inside (0, 1000000] MB, got {mb}"),
    }
}

#[derive(Debug, clap::Args)]
pub struct AgentArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// This agent's id in the scenario.
    #[arg(long)]
    pub id: u32,
    /// Between ticks, check this often that the world is still alive, ms.
    #[arg(long, default_value_t = 20)]
    pub watchdog_ms: u64,
    /// Test hook: sleep this long in every tick (provokes real-time deadline misses), µs.
    #[arg(long, default_value_t = 0, hide = true)]
    pub test_delay_us: u64,
    /// Test hook: publish a NaN to the neighbours at this tick (a hostile sender).
    #[arg(long, hide = true)]
    pub test_nan_at_tick: Option<u64>,
    /// Test hook: wait this long before reporting ready (a slow start-up), ms.
    #[arg(long, default_value_t = 0, hide = true)]
    pub test_startup_delay_ms: u64,
    /// Test hook: publish nothing to the neighbours at this tick (a lost message).
    #[arg(long, hide = true)]
    pub test_silent_at_tick: Option<u64>,
}

#[derive(Debug, clap::Args)]
pub struct PlannerArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Between frames, check this often that the world is still alive, ms.
    #[arg(long, default_value_t = 50)]
    pub watchdog_ms: u64,
    /// Replaces a planner lost mid-run: plan on from the waypoint the flock flies to.
    #[arg(long)]
    pub restarted: bool,
}

pub fn planner(args: PlannerArgs) -> Result<()> {
    args.rt.apply("planner");
    let run = args.role.run()?;
    let opts = vtolflock_planner::process::PlannerOptions {
        bootstrap_timeout: Duration::from_secs(30),
        watchdog: Duration::from_millis(args.watchdog_ms),
        restarted: args.restarted,
    };
    let exit = match args.role.transport {
        TransportKind::Ipc => vtolflock_planner::process::run::<Ipc>(&run, &opts)?,
        TransportKind::IpcFutex => vtolflock_planner::process::run::<IpcFutex>(&run, &opts)?,
    };
    tracing::debug!(
        frames = exit.frames,
        refused_steps = exit.refused_steps,
        world_gone = exit.world_gone,
        "planner done"
    );
    if exit.world_gone {
        anyhow::bail!("the world vanished after {} frames", exit.frames);
    }
    Ok(())
}

pub fn world(args: WorldArgs) -> Result<()> {
    args.rt.apply("world");
    let run = args.role.run()?;
    let opts = vtolflock_world::process::WorldOptions {
        bootstrap_timeout: Duration::from_secs(30),
        ready_timeout: Duration::from_secs(60),
        tick_timeout: Duration::from_millis(args.tick_timeout_ms),
        record: match &args.record {
            Some(path) => Some(vtolflock_world::record::RecordOptions {
                path: path.clone(),
                rate: args.record_rate,
                split_bytes: split_bytes(args.record_split_mb)?,
                runner: "processes".into(),
            }),
            None => None,
        },
        test_hang_at_tick: args.test_hang_at_tick,
    };
    let report = match args.role.transport {
        TransportKind::Ipc => vtolflock_world::process::run::<Ipc>(&run, &opts)?,
        TransportKind::IpcFutex => vtolflock_world::process::run::<IpcFutex>(&run, &opts)?,
    };
    tracing::debug!(ticks = report.ticks, "world done");
    Ok(())
}

pub fn agent(args: AgentArgs) -> Result<()> {
    args.rt.apply(&format!("agent {}", args.id));
    let run = args.role.run()?;
    let opts = vtolflock_agent::process::AgentOptions {
        id: args.id,
        bootstrap_timeout: Duration::from_secs(30),
        watchdog: Duration::from_millis(args.watchdog_ms),
        test_delay: Duration::from_micros(args.test_delay_us),
        test_nan_tick: args.test_nan_at_tick,
        test_startup_delay: Duration::from_millis(args.test_startup_delay_ms),
        test_silent_tick: args.test_silent_at_tick,
    };
    let (exit, counters) = match args.role.transport {
        TransportKind::Ipc => vtolflock_agent::process::run::<Ipc>(&run, &opts)?,
        TransportKind::IpcFutex => vtolflock_agent::process::run::<IpcFutex>(&run, &opts)?,
    };
    let (how, ticks) = match exit {
        vtolflock_agent::process::AgentExit::Stopped { ticks } => ("stopped by the world", ticks),
        vtolflock_agent::process::AgentExit::Terminated { ticks } => {
            ("terminated by a signal", ticks)
        }
    };
    tracing::debug!(
        ticks,
        dropped_non_finite = counters.dropped_non_finite,
        ignored_strangers = counters.ignored_strangers,
        skipped_ticks = counters.skipped_ticks,
        rejoins = counters.rejoins,
        "agent {} done: {how}",
        args.id
    );
    if counters.dropped_non_finite + counters.ignored_strangers > 0 {
        tracing::warn!(
            dropped = counters.dropped_non_finite,
            ignored = counters.ignored_strangers,
            "agent {} refused bad messages",
            args.id
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        rt: RtArgs,
    }

    fn parse(args: &[&str]) -> Result<RtArgs, clap::Error> {
        Cli::try_parse_from(std::iter::once("t").chain(args.iter().copied())).map(|c| c.rt)
    }

    #[test]
    fn rt_flags_parse_and_reach_the_children_unchanged() {
        assert_eq!(parse(&[]).expect("none").request(), None);
        let full = parse(&["--rt", "--rt-priority", "20", "--rt-cpus", "1,0"]).expect("full");
        let req = full.request().expect("a request");
        assert_eq!(req.fifo_priority, Some(20));
        assert_eq!(req.cpus, Some(vec![0, 1]));
        let child = RtArgs::to_child_args(&req);
        assert_eq!(child, ["--rt", "--rt-priority", "20", "--rt-cpus", "0-1"]);
        let refs: Vec<&str> = child.iter().map(String::as_str).collect();
        assert_eq!(parse(&refs).expect("child side").request(), Some(req));
        // Pinning alone is allowed; the default priority applies with --rt alone.
        let pin = parse(&["--rt-cpus", "1"]).expect("pin only").request();
        assert_eq!(
            pin.map(|r| (r.fifo_priority, r.cpus)),
            Some((None, Some(vec![1])))
        );
        let plain = parse(&["--rt"]).expect("rt").request().expect("request");
        assert_eq!(plain.fifo_priority, Some(rt::DEFAULT_PRIORITY));
        assert_eq!(RtArgs::default(), parse(&[]).expect("defaults"));
    }

    #[test]
    fn bad_rt_flags_are_refused() {
        for bad in [
            &["--rt-priority", "20"][..],
            &["--rt", "--rt-priority", "0"],
            &["--rt", "--rt-priority", "100"],
            &["--rt", "--rt-cpus", "2-1"],
            &["--rt", "--rt-cpus", "a"],
            &["--rt", "--rt-cpus", ""],
        ] {
            assert!(parse(bad).is_err(), "{bad:?}");
        }
    }
}
