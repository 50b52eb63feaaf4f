//! `run` and `sim`: the same flags, the same summary; processes or one process.

use crate::cmd::roles::RtArgs;
use crate::launcher::{LaunchOptions, launch};
use crate::summary::{self, RunContext, Summary};
use crate::{Format, plot, sim};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use vtolflock_common::mailbox::SamplePath;
use vtolflock_common::scenario::{Mode, Overrides, Scenario};
use vtolflock_common::transport::TransportKind;
use vtolflock_common::wake::WakeStrategy;
use vtolflock_world::report::{Outcome, RunReport};

/// The scenario fields a command line may override (`run`, `sim`, `plot`); re-checked by the
/// scenario's rules, so `--duration-s -1` is read as a value and then refused by name.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct OverrideArgs {
    /// Override `duration_s`, s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Override `rate_hz`, Hz.
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Override `seed` (it places a [swarm]).
    #[arg(long)]
    pub seed: Option<u64>,
}

impl OverrideArgs {
    /// `s` with these overrides (and `mode`), re-checked.
    ///
    /// # Errors
    /// The scenario rule an override breaks, naming its flag.
    pub fn apply(&self, s: Scenario, mode: Option<Mode>) -> Result<Scenario> {
        let o = Overrides {
            duration_s: self.duration_s,
            rate_hz: self.rate_hz,
            seed: self.seed,
            mode,
        };
        Ok(s.with_overrides(&o)?)
    }
}

#[derive(Debug, clap::Args)]
pub struct FlockArgs {
    /// Scenario file (TOML). Without one, the embedded paper scenario runs.
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub overrides: OverrideArgs,
    /// Override `mode`: `lockstep` (every tick waits for every command; bit-reproducible) or
    /// `realtime` (ticks on the wall clock after a two-tick lockstep warm-up; a command late
    /// for its tick's budget, 0.8·dt, is counted as a miss and the previous one held).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Override `[transport] kind`: `ipc` (unix-datagram wake-ups) or `ipc-futex` (a futex
    /// word in shared memory). Results are bit-identical either way; `sim` has no IPC.
    #[arg(long, value_name = "ipc|ipc-futex")]
    pub transport: Option<TransportKind>,
    /// Override `[transport] samples`: `ports` (an iceoryx2 service per agent for the sense
    /// records, neighbour terms and commands), `table` (rings in one shared-memory file of
    /// the run, written in place; one host only) or `auto` (the default: the table on one
    /// host, ports with `[[hosts]]`). Results are bit-identical either way.
    #[arg(long, value_name = "auto|ports|table")]
    pub samples: Option<SamplePath>,
    /// Write the summary as JSON to this file (the same document `--format json` prints).
    #[arg(long, value_name = "PATH")]
    pub summary_json: Option<PathBuf>,
    /// Draw the paper's Figs 3-7 as PNGs into this directory.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// A validated scenario as postcard bytes (how `chaos` hands its trials over).
    #[arg(long, hide = true, value_name = "PATH", conflicts_with = "scenario")]
    pub resolved: Option<PathBuf>,
    /// Extra argument for every agent process (repeatable; test hooks).
    #[arg(long = "agent-arg", hide = true, allow_hyphen_values = true)]
    pub agent_args: Vec<String>,
    /// Extra argument for the world process (repeatable; test hooks).
    #[arg(long = "world-arg", hide = true, allow_hyphen_values = true)]
    pub world_args: Vec<String>,
    /// Test hook: how long the world may send no status before it is killed as hung, ms.
    #[arg(long, hide = true)]
    pub world_silence_ms: Option<u64>,
    /// Real-time scheduling of the spawned processes (`run` only; `sim` ignores it).
    #[command(flatten)]
    pub rt: RtArgs,
    #[command(flatten)]
    pub record: RecordArgs,
    #[command(flatten)]
    pub view: ViewArgs,
    /// `run` only: afterwards run the same scenario in this process (`vtolflock sim`) and
    /// compare the final states bit for bit; exit status 4 if they differ. Lockstep only.
    #[arg(long)]
    pub verify: bool,
    /// `run` only, a scenario with [[hosts]]: start this host's processes and its bridge
    /// (issue 11). The world's host prints the run's summary; the others a line per host.
    #[arg(long, value_name = "NAME")]
    pub host: Option<String>,
}

/// `--record` and its options (`run` and `sim`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RecordArgs {
    /// Record the run to this MCAP file (Foxglove and Lichtblick open it as it is;
    /// `vtolflock replay FILE info|--verify|--plots DIR` reads it back).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// View channels (scene, poses, states, errors, latency) per simulated second, or `full`
    /// for every tick; state hashes, events, laser frames and waypoints are always all there.
    #[arg(long, value_name = "HZ|full", default_value = "50", value_parser = crate::cmd::roles::parse_record_rate, requires = "record")]
    pub record_rate: Option<vtolflock_world::record::RecordRate>,
    /// Start a new file (FILE-001.mcap, ...) once one holds this many MB.
    #[arg(long, value_name = "MB", requires = "record")]
    pub record_split_mb: Option<f64>,
}

impl RecordArgs {
    /// The recording asked for, for runner `runner`.
    ///
    /// # Errors
    /// A split size out of range.
    pub fn options(&self, runner: &str) -> Result<Option<vtolflock_world::record::RecordOptions>> {
        let Some(path) = &self.record else {
            return Ok(None);
        };
        let path =
            std::path::absolute(path).with_context(|| format!("`--record`: {}", path.display()))?;
        Ok(Some(vtolflock_world::record::RecordOptions {
            path,
            rate: self
                .record_rate
                .unwrap_or(vtolflock_world::record::RecordRate::Hz(
                    vtolflock_world::record::DEFAULT_VIEW_HZ,
                )),
            split_bytes: crate::cmd::roles::split_bytes(self.record_split_mb)?,
            runner: runner.into(),
        }))
    }
}

/// `--view` (`run` only).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ViewArgs {
    /// Serve the live view in the browser while the run lasts (the URL is logged).
    #[arg(long)]
    pub view: bool,
    /// Address of `--view`'s page (port 0: any free port).
    #[arg(
        long,
        value_name = "ADDR",
        default_value = "127.0.0.1:0",
        requires = "view"
    )]
    pub view_addr: Option<std::net::SocketAddr>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModeArg {
    Lockstep,
    Realtime,
}

/// Loads the scenario named on the command line (or the embedded one) with overrides.
pub fn load(args: &FlockArgs) -> Result<Scenario> {
    let s = match (&args.scenario, &args.resolved) {
        (_, Some(p)) => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            Scenario::from_bytes(&bytes)
                .with_context(|| format!("{}: not a scenario of this build", p.display()))?
        }
        (Some(p), None) => Scenario::from_path(p)?,
        (None, None) => Scenario::paper()?,
    };
    let mode = args.mode.map(|m| match m {
        ModeArg::Lockstep => Mode::Lockstep,
        ModeArg::Realtime => Mode::Realtime,
    });
    let mut s = args.overrides.apply(s, mode)?;
    if let Some(kind) = args.transport {
        if kind != TransportKind::IpcFutex && s.transport.wake == WakeStrategy::Gang {
            anyhow::bail!(
                "--transport {kind}: the scenario's [transport] wake = \"gang\" sleeps on a futex word and needs ipc-futex"
            );
        }
        s.transport.kind = kind;
    }
    if let Some(samples) = args.samples {
        if samples == SamplePath::Table && s.hosts.is_some() {
            anyhow::bail!(
                "--samples table: the scenario's [[hosts]] put agents on other hosts, and the table is one host's shared memory (use --samples ports)"
            );
        }
        s.transport.samples = samples.resolved(s.hosts.is_some());
    }
    Ok(s)
}

fn log_recording(path: &std::path::Path) {
    match std::fs::metadata(path) {
        Ok(m) => tracing::info!(
            "recorded to {} ({:.1} MB); `vtolflock replay {} info` shows it",
            path.display(),
            m.len() as f64 / 1e6,
            path.display()
        ),
        Err(e) => tracing::warn!("no recording at {}: {e}", path.display()),
    }
}

/// Exit status of `run --verify` when the processes and the simulator disagree.
pub const VERIFY_MISMATCH: u8 = 4;

/// Exit status of a finished run: 0 completed, 1 failed, 3 diverged, 130 interrupted (and 1
/// for a completed run whose `--record` failed: `recording_failed_code`).
pub fn exit_code(r: &RunReport) -> u8 {
    match r.outcome {
        Outcome::Completed => 0,
        Outcome::Diverged(_) => 3,
        Outcome::Interrupted => 130,
        Outcome::Failed(_) => 1,
    }
}

/// The exit status of a run whose recording failed: a completed run's 0 becomes 1 (a
/// script that goes on to use the file must not take a cut one for whole); another
/// outcome's status stays, it says more.
fn recording_failed_code(code: u8) -> u8 {
    if code == 0 { 1 } else { code }
}

fn finish(
    s: &Scenario,
    args: &FlockArgs,
    report: &RunReport,
    summary: &Summary,
    format: Format,
) -> Result<u8> {
    let json = serde_json::to_string_pretty(summary)?;
    if let Some(p) = &args.summary_json {
        std::fs::write(p, &json).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(dir) = &args.plots {
        let files = plot::flock_figures(s, &report.series, &report.faults, dir)?;
        tracing::info!("wrote {} figures to {}", files.len(), dir.display());
    }
    match format {
        Format::Json => println!("{json}"),
        Format::Text => print!("{}", summary.to_text()),
    }
    match &report.outcome {
        Outcome::Diverged(d) => match &report.realtime {
            Some(rt) if rt.misses.iter().sum::<u64>() > 0 => {
                let missed: u64 = rt.misses.iter().sum();
                let of = rt.ticks.max(1) * rt.misses.len().max(1) as u64;
                eprintln!(
                    "error: {d}; before it, {missed} of {of} commands ({:.2} %) missed their deadline and the world held the previous one: this scenario's transient needs fresher commands than the machine gave (docs/architecture.md, \"Real-time mode\")",
                    100.0 * missed as f64 / of as f64
                );
            }
            _ => eprintln!("error: {d}"),
        },
        Outcome::Failed(cause) => eprintln!("error: {cause}"),
        _ => {}
    }
    Ok(exit_code(report))
}

/// The child arguments for `--rt`/`--rt-cpus`, after probing once here what the system
/// allows. A refused SCHED_FIFO gets one warning and is left out, so the children neither
/// fail nor each warn again: whether it is allowed depends on the machine's rights, not on
/// what the user wrote. A CPU list the process cannot have (a CPU it is not allowed, or
/// that does not exist) is an error before anything starts. With a CPU set, the wake plan is
/// made for that many CPUs.
///
/// # Errors
/// `--rt-cpus` naming a CPU outside this process's allowed set, or an affinity the kernel
/// refuses.
fn rt_child_args(rt: &RtArgs, s: &mut Scenario) -> Result<Vec<String>> {
    let Some(mut req) = rt.request() else {
        return Ok(Vec::new());
    };
    for problem in vtolflock_common::rt::probe(&req) {
        match problem {
            vtolflock_common::rt::RtError::PriorityRange { .. }
            | vtolflock_common::rt::RtError::Scheduler { .. } => {
                tracing::warn!("--rt: {problem}; running on the normal scheduler");
                req.fifo_priority = None;
            }
            vtolflock_common::rt::RtError::CpuUnavailable { .. }
            | vtolflock_common::rt::RtError::Affinity { .. } => {
                let list = req
                    .cpus
                    .as_deref()
                    .map_or(String::new(), vtolflock_common::rt::format_cpu_list);
                anyhow::bail!("--rt-cpus {list}: {problem}");
            }
        }
    }
    if let Some(cpus) = &req.cpus
        && s.transport.cpus == 0
    {
        s.transport.cpus = cpus.len();
    }
    if req.fifo_priority.is_some() || req.cpus.is_some() {
        tracing::info!(
            "world, agents and planner on {}, CPUs {}",
            req.fifo_priority
                .map_or("the normal scheduler".to_string(), |p| format!(
                    "SCHED_FIFO priority {p}"
                )),
            req.cpus
                .as_deref()
                .map_or("all".to_string(), vtolflock_common::rt::format_cpu_list)
        );
    }
    Ok(RtArgs::to_child_args(&req))
}

/// Beyond this initial formation error (m), a real-time run gets a warning: the paper's
/// start (12.3 m) makes agents loop with thrust peaks of thousands of m/s², and a command held
/// for a tick or two under load can tip that over, while a flock that starts near its shape
/// rides out held commands (deploy/scenarios/paper-realtime.toml holds at 20 Hz sampling).
const REALTIME_TRANSIENT_WARN_M: f64 = 1.0;

pub fn run(args: FlockArgs, format: Format) -> Result<u8> {
    let mut s = load(&args)?;
    if args.verify && s.mode == Mode::Realtime {
        anyhow::bail!(
            "--verify compares a lockstep run with `vtolflock sim`; real-time runs are not reproducible"
        );
    }
    let start_error = s.initial_formation_error();
    if s.mode == Mode::Realtime && start_error > REALTIME_TRANSIENT_WARN_M {
        tracing::warn!(
            "real time: the flock starts {start_error:.1} m from its formation; the transient to come needs every command on time, and on a loaded machine held commands can make it diverge (deploy/scenarios/paper-realtime.toml starts in formation)"
        );
    }
    // From the scenario as given: every host derives the same Zenoh scope.
    let host = match &args.host {
        Some(name) => Some(crate::far::HostLaunch::new(&s, name)?),
        None => None,
    };
    let child_args = rt_child_args(&args.rt, &mut s)?;
    let record = args.record.options("processes")?;
    let opts = LaunchOptions {
        progress: format == Format::Text && host.is_none(),
        agent_args: args.agent_args.clone(),
        child_args,
        world_args: record
            .as_ref()
            .map(|r| r.to_args())
            .unwrap_or_default()
            .into_iter()
            .chain(args.world_args.iter().cloned())
            .collect(),
        world_silence: args.world_silence_ms.map(Duration::from_millis),
        view: args.view.view.then(|| {
            args.view
                .view_addr
                .unwrap_or_else(|| std::net::SocketAddr::from(([127, 0, 0, 1], 0)))
        }),
        record: record.as_ref().map(|r| r.path.clone()),
        scenario_path: args.scenario.clone(),
    };
    let launched = match &host {
        None => launch(&s, &opts)?,
        Some(h) if h.has_world(&s) => crate::launcher::launch_world_host(&s, &opts, h)?,
        Some(h) => {
            if record.is_some() || opts.view.is_some() {
                anyhow::bail!(
                    "host {:?} has no world: `--record` and `--view` belong on the world's host",
                    h.name
                );
            }
            let far = crate::far::launch_agent_host(&s, &opts, h)?;
            let json = serde_json::to_string_pretty(&far)?;
            if let Some(p) = &args.summary_json {
                std::fs::write(p, &json).with_context(|| format!("writing {}", p.display()))?;
            }
            match format {
                Format::Json => println!("{json}"),
                Format::Text => print!("{}", far.to_text()),
            }
            if let Some(f) = &far.failure {
                eprintln!("error: host {:?}: {f}", far.host);
            }
            return Ok(u8::from(far.failure.is_some()));
        }
    };
    let recording_failed = record.is_some() && launched.world_failed_after_report;
    if let Some(r) = &record
        && !recording_failed
    {
        log_recording(&r.path);
    }
    let mut summary = summary::build(
        &s,
        &launched.report,
        RunContext {
            runner: "processes",
            agent_pids: launched.agent_pids.clone(),
            world_pid: launched.world_pid,
            planner_pid: launched.planner_pid,
            run_id: Some(launched.run_id.to_string()),
            wall_time_s: launched.wall_time.as_secs_f64(),
            restarts: launched.restarts.clone(),
            injected: launched.injected.clone(),
            wake: Some(launched.wake),
        },
    );
    if let Some(hosts) = &s.hosts
        && host.is_some()
    {
        summary.hosts = Some(
            s.agents
                .iter()
                .zip(&hosts.host_of)
                .map(|(a, &h)| summary::AgentHost {
                    id: a.id,
                    host: hosts.hosts[h].name.clone(),
                })
                .collect(),
        );
        summary.bridge = launched.bridge.clone();
        // The network is a hop of its own beside the world's.
        if let (Some(l), Some(b)) = (summary.latency.as_mut(), &launched.bridge) {
            l.network = b.network;
        }
    }
    let recorded = |code: u8| match record.as_ref().filter(|_| recording_failed) {
        Some(r) => {
            eprintln!(
                "error: the recording {} is incomplete: the world could not write it (its error above)",
                r.path.display()
            );
            recording_failed_code(code)
        }
        None => code,
    };
    if !args.verify {
        let code = finish(&s, &args, &launched.report, &summary, format)?;
        return Ok(recorded(code));
    }
    let reference = sim::simulate(&s, |_| {}).context("--verify: the in-process run")?;
    let matches = reference.final_state_hash() == launched.report.final_state_hash()
        && reference.final_states.len() == launched.report.final_states.len()
        && reference
            .final_states
            .iter()
            .zip(&launched.report.final_states)
            .all(|((a, x), (b, y))| {
                a == b && x.to_array().map(f64::to_bits) == y.to_array().map(f64::to_bits)
            });
    summary.verify = Some(summary::VerifySummary {
        sim_final_state_hash: reference.final_state_hash(),
        matches,
    });
    let code = finish(&s, &args, &launched.report, &summary, format)?;
    if matches {
        return Ok(recorded(code));
    }
    let unscripted = launched.restarts.iter().any(|r| r.reason == "policy")
        || launched.report.faults.iter().any(|f| {
            !s.faults
                .iter()
                .any(|sf| sf.target == vtolflock_common::scenario::FaultTarget::Agent(f.agent_id))
        });
    eprintln!(
        "error: --verify: the processes ended with final-state hash {}, `vtolflock sim` with {}{}",
        launched.report.final_state_hash(),
        reference.final_state_hash(),
        if unscripted {
            " (the run had faults the scenario does not script — a kill from outside, a restart by the policy — which land on wall-time ticks the simulator cannot reproduce)"
        } else {
            ""
        }
    );
    Ok(VERIFY_MISMATCH)
}

pub fn sim(args: FlockArgs, format: Format) -> Result<u8> {
    let s = load(&args)?;
    if args.rt.request().is_some() {
        tracing::warn!("`sim` runs in this one process; --rt and --rt-cpus apply to `run` only");
    }
    if args.verify {
        tracing::warn!(
            "`sim` is what `run --verify` compares with; --verify applies to `run` only"
        );
    }
    if s.mode == Mode::Realtime {
        anyhow::bail!("`sim` runs in lockstep only; use `run` for mode = \"realtime\"");
    }
    if args.view.view {
        anyhow::bail!(
            "`--view` watches processes; use `run --view` (a `sim` is over before a page loads)"
        );
    }
    let started = Instant::now();
    let mut recorder = match args.record.options("in-process")? {
        Some(o) => Some(vtolflock_world::record::Recorder::create(&s, o)?),
        None => None,
    };
    let report = sim::simulate_recorded(&s, recorder.as_mut(), |_| {})?;
    let recorded = recorder.map(|r| r.finish(Some(&report)));
    if let Some(Ok(files)) = &recorded
        && let Some(p) = files.first()
    {
        log_recording(p);
    }
    let pid = std::process::id();
    let summary = summary::build(
        &s,
        &report,
        RunContext {
            runner: "in-process",
            agent_pids: vec![pid; s.agents.len()],
            world_pid: pid,
            planner_pid: None,
            run_id: None,
            wall_time_s: started.elapsed().as_secs_f64(),
            restarts: Vec::new(),
            injected: crate::launcher::Injected::scripted(&s),
            wake: None,
        },
    );
    let code = finish(&s, &args, &report, &summary, format)?;
    if let Some(Err(e)) = recorded {
        eprintln!("error: {e}");
        return Ok(recording_failed_code(code));
    }
    Ok(code)
}
