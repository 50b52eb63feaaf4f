//! The roles `run` spawns: `world` and `agent`. Users rarely start these by hand.

use anyhow::Result;
use std::time::Duration;
use vtolflock_common::run::RunId;

/// Arguments every role takes: which run it belongs to.
#[derive(Debug, clap::Args)]
pub struct RoleArgs {
    /// Run id chosen by the launcher (names the iceoryx2 namespace: shm prefix and root).
    #[arg(long)]
    pub run_id: String,
}

impl RoleArgs {
    fn run(&self) -> Result<RunId> {
        Ok(RunId::parse(&self.run_id)?)
    }
}

#[derive(Debug, clap::Args)]
pub struct WorldArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    /// Fail the run if one tick's commands take longer than this, ms of wall time.
    #[arg(long, default_value_t = 10_000)]
    pub tick_timeout_ms: u64,
}

#[derive(Debug, clap::Args)]
pub struct AgentArgs {
    #[command(flatten)]
    pub role: RoleArgs,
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
}

#[derive(Debug, clap::Args)]
pub struct PlannerArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    /// Between frames, check this often that the world is still alive, ms.
    #[arg(long, default_value_t = 50)]
    pub watchdog_ms: u64,
    /// Replaces a planner lost mid-run: plan on from the waypoint the flock flies to.
    #[arg(long)]
    pub restarted: bool,
}

pub fn planner(args: PlannerArgs) -> Result<()> {
    let run = args.role.run()?;
    let opts = vtolflock_planner::process::PlannerOptions {
        bootstrap_timeout: Duration::from_secs(30),
        watchdog: Duration::from_millis(args.watchdog_ms),
        restarted: args.restarted,
    };
    let exit = vtolflock_planner::process::run(&run, &opts)?;
    tracing::debug!(?exit, "planner done");
    if exit.world_gone {
        anyhow::bail!("the world vanished after {} frames", exit.frames);
    }
    Ok(())
}

pub fn world(args: WorldArgs) -> Result<()> {
    let run = args.role.run()?;
    let opts = vtolflock_world::process::WorldOptions {
        bootstrap_timeout: Duration::from_secs(30),
        ready_timeout: Duration::from_secs(60),
        tick_timeout: Duration::from_millis(args.tick_timeout_ms),
    };
    let report = vtolflock_world::process::run(&run, &opts)?;
    tracing::debug!(ticks = report.ticks, "world done");
    Ok(())
}

pub fn agent(args: AgentArgs) -> Result<()> {
    let run = args.role.run()?;
    let opts = vtolflock_agent::process::AgentOptions {
        id: args.id,
        bootstrap_timeout: Duration::from_secs(30),
        watchdog: Duration::from_millis(args.watchdog_ms),
        test_delay: Duration::from_micros(args.test_delay_us),
        test_nan_tick: args.test_nan_at_tick,
    };
    let (exit, counters) = vtolflock_agent::process::run(&run, &opts)?;
    tracing::debug!(?exit, ?counters, "agent {} done", args.id);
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
