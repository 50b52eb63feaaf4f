//! Looking at running runs, in the manner of `ros2 topic` and `dora`: `ps` lists them,
//! `echo` prints a topic's messages as JSON lines, `hz` its rate, `view` serves the live view.
//!
//! A tool finds a run through the files its launcher leaves in the run directory
//! (`run.json`, `scenario.postcard`) and opens the run's services with the run's sizes
//! through `common::services`, as one more subscriber: every service has
//! [`services::INTROSPECTION`] subscriber slots for tools (and the snapshot service
//! [`services::SNAPSHOT_READERS`]), and safe overflow, so a tool that reads slowly loses
//! samples and never holds the run up.

use crate::Format;
use crate::launcher::RunInfo;
use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};
use vtolflock_common::mailbox::SampleTable;
use vtolflock_common::messages::{
    CommandMsg, FaultRequestMsg, NeighbourMsg, ScanMsg, SenseMsg, SnapshotMsg, StatusMsg,
    WaypointMsg,
};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::services::{self, PubSubPorts, Sizing};
use vtolflock_common::table::{Ring, TableRecord};
use vtolflock_common::transport::{Ipc, IpcFutex, TransportKind, TransportService};

#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// Run id (as `vtolflock ps` shows it); the newest running run if omitted.
    pub run: Option<String>,
    /// Address to serve the page on (port 0: any free port; the URL is printed).
    #[arg(long, default_value = "127.0.0.1:0")]
    pub addr: std::net::SocketAddr,
}

#[derive(Debug, clap::Args)]
pub struct PsArgs {}

#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// Run id, or `latest`.
    pub run: String,
    /// status, snapshot, command, fault, sense/ID, neighbour/ID, scan, waypoint.
    pub topic: String,
    /// Stop after this many messages (default: until the run ends or Ctrl-C).
    #[arg(long)]
    pub count: Option<u64>,
}

#[derive(Debug, clap::Args)]
pub struct HzArgs {
    /// Run id, or `latest`.
    pub run: String,
    /// As for `echo`.
    pub topic: String,
    /// Report every this many seconds of wall time.
    #[arg(long, default_value_t = 1.0, value_parser = crate::cmd::positive_seconds)]
    pub window_s: f64,
    /// Stop after this many reports (default: until the run ends or Ctrl-C).
    #[arg(long)]
    pub count: Option<u64>,
}

/// The run named `name` (`latest` or none: the newest running one).
///
/// # Errors
/// No run running, a malformed id, or a run that is not running.
pub fn resolve(name: Option<&str>) -> Result<RunId> {
    match name {
        None | Some("latest") => vtolflock_common::run::live_runs()
            .into_iter()
            .find(|r| r.info_path().exists())
            .context("no run is running (`vtolflock run` starts one; runs live under $VTOLFLOCK_RUN_BASE or /tmp/vtolflock)"),
        Some(id) => {
            let run = RunId::parse(id)?;
            if !run.info_path().exists() {
                bail!("run {id} is not running (no {})", run.info_path().display());
            }
            Ok(run)
        }
    }
}

fn scenario_of(run: &RunId) -> Result<Scenario> {
    let path = run.scenario_path();
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    Scenario::from_bytes(&bytes)
        .with_context(|| format!("{}: not a scenario of this build", path.display()))
}

pub fn view(args: ViewArgs) -> Result<u8> {
    let run = resolve(args.run.as_deref())?;
    let s = scenario_of(&run)?;
    let v = crate::view::ViewServer::start(&run, &s, args.addr)?;
    println!("{}", v.url());
    tracing::info!("live view of run {run} ({}) at {}", s.name, v.url());
    // A node of the run's own service type, for iceoryx2's termination signal handling.
    match s.transport.kind {
        TransportKind::Ipc => {
            let node = services::node::<Ipc>(&run, Role::Tool("view-main"))?;
            v.wait_for_end(&|| node.wait(Duration::ZERO).is_err());
        }
        TransportKind::IpcFutex => {
            let node = services::node::<IpcFutex>(&run, Role::Tool("view-main"))?;
            v.wait_for_end(&|| node.wait(Duration::ZERO).is_err());
        }
    }
    tracing::info!("run {run} is over");
    Ok(0)
}

/// The newest snapshot of `run`, if its world publishes one within `timeout`.
fn latest_snapshot(run: &RunId, timeout: Duration) -> Result<Option<SnapshotMsg>> {
    match scenario_of(run)?.transport.kind {
        TransportKind::Ipc => latest_snapshot_on::<Ipc>(run, timeout),
        TransportKind::IpcFutex => latest_snapshot_on::<IpcFutex>(run, timeout),
    }
}

fn latest_snapshot_on<S: TransportService>(
    run: &RunId,
    timeout: Duration,
) -> Result<Option<SnapshotMsg>> {
    let node = services::node::<S>(run, Role::Tool("ps"))?;
    let sub = services::snapshot(&node)?.subscriber()?;
    let until = Instant::now() + timeout;
    loop {
        let mut newest = None;
        while let Ok(Some(s)) = sub.receive() {
            newest = Some(*s.payload());
        }
        if newest.is_some() || Instant::now() > until {
            return Ok(newest);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn ps(_args: PsArgs, format: Format) -> Result<u8> {
    let mut rows = Vec::new();
    for run in vtolflock_common::run::live_runs() {
        let Ok(info) = RunInfo::read(&run) else {
            continue;
        };
        let snap = latest_snapshot(&run, Duration::from_millis(300)).unwrap_or(None);
        let j = snap.as_ref().map(crate::view::snapshot_json);
        rows.push(serde_json::json!({
            "run_id": info.run_id,
            "scenario": info.scenario,
            "scenario_path": info.scenario_path,
            "mode": info.mode,
            "launcher_pid": info.launcher_pid,
            "world_pid": info.world_pid,
            "agent_pids": info.agent_pids,
            "planner_pid": info.planner_pid,
            "agents": info.agents,
            "agents_alive": j.as_ref().map(|j| j["agents_alive"].clone()),
            "phase": j.as_ref().map(|j| j["phase"].clone()),
            "tick": snap.map(|m| m.tick),
            "ticks_total": info.ticks,
            "sim_time_s": snap.map(|m| m.sim_time_s),
            "real_time_factor": j.as_ref().map(|j| j["real_time_factor"].clone()),
            "record": info.record,
            "view": info.view,
            "run_dir": run.dir().display().to_string(),
        }));
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&rows)?),
        Format::Text => {
            if rows.is_empty() {
                println!("no run is running");
            } else {
                println!(
                    "{:<20} {:<16} {:>8} {:>8} {:>14} {:>7} {:>7} {:>10}",
                    "RUN", "SCENARIO", "LAUNCHER", "WORLD", "TICK", "RTF", "ALIVE", "AGENT PIDS"
                );
            }
            for r in &rows {
                let s = |v: &serde_json::Value| match v {
                    serde_json::Value::Null => "-".to_string(),
                    serde_json::Value::String(s) => s.clone(),
                    other => other.to_string(),
                };
                let pids: Vec<String> = r["agent_pids"]
                    .as_array()
                    .map(|a| a.iter().map(s).collect())
                    .unwrap_or_default();
                println!(
                    "{:<20} {:<16} {:>8} {:>8} {:>14} {:>7} {:>7} {}",
                    s(&r["run_id"]),
                    s(&r["scenario"]),
                    s(&r["launcher_pid"]),
                    s(&r["world_pid"]),
                    format!("{}/{}", s(&r["tick"]), s(&r["ticks_total"])),
                    r["real_time_factor"]
                        .as_f64()
                        .map_or("-".into(), |v| format!("{v:.2}x")),
                    format!("{}/{}", s(&r["agents_alive"]), s(&r["agents"])),
                    pids.join(",")
                );
            }
        }
    }
    Ok(0)
}

/// A message as JSON (one line of `echo`).
trait ToJson {
    fn to_json(&self) -> serde_json::Value;
}

impl ToJson for SenseMsg {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"tick": self.tick, "send_ns": self.send_ns, "agent_id": self.agent_id,
            "flags": self.flags, "state": self.state, "reference": self.reference})
    }
}
impl ToJson for NeighbourMsg {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"tick": self.tick, "send_ns": self.send_ns, "sender_id": self.sender_id,
            "position_error": self.position_error, "velocity_error": self.velocity_error,
            "virtual_velocity_error": self.virtual_velocity_error})
    }
}
impl ToJson for CommandMsg {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"tick": (self.tick != u64::MAX).then_some(self.tick), "send_ns": self.send_ns,
            "agent_id": self.agent_id, "status": self.status, "pid": self.pid,
            "thrust": self.thrust, "moment": self.moment})
    }
}
impl ToJson for StatusMsg {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"tick": self.tick, "ticks_total": self.ticks_total, "sim_time_s": self.sim_time_s,
            "phase": self.phase, "ready": self.ready, "expected": self.expected,
            "formation_error_m": self.formation_error_m.is_finite().then_some(self.formation_error_m)})
    }
}
impl ToJson for ScanMsg {
    fn to_json(&self) -> serde_json::Value {
        let n = (self.beam_count as usize).min(self.ranges.len());
        serde_json::json!({"tick": self.tick, "send_ns": self.send_ns, "time_s": self.time_s,
            "pose": self.pose, "waypoint": self.waypoint, "flags": self.flags,
            "ranges": &self.ranges[..n]})
    }
}
impl ToJson for WaypointMsg {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"tick": (self.tick != u64::MAX).then_some(self.tick), "send_ns": self.send_ns,
            "target": self.target, "goal_reached": self.goal_reached != 0,
            "refused_steps": self.refused_steps, "pid": self.pid})
    }
}
impl ToJson for FaultRequestMsg {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"seq": self.seq, "tick": self.tick, "kind": self.kind,
            "target": self.target, "agent_id": self.agent_id, "wall_ms": self.wall_ms})
    }
}
impl ToJson for SnapshotMsg {
    fn to_json(&self) -> serde_json::Value {
        crate::view::snapshot_json(self)
    }
}

/// Reads `topic` of `run` until `each` says stop, the run ends or a termination signal.
fn subscribe(
    run: &RunId,
    topic: &str,
    role: &'static str,
    each: &mut dyn FnMut(Option<serde_json::Value>) -> Result<bool>,
) -> Result<()> {
    let s = scenario_of(run)?;
    match s.transport.kind {
        TransportKind::Ipc => subscribe_on::<Ipc>(run, &s, topic, role, each),
        TransportKind::IpcFutex => subscribe_on::<IpcFutex>(run, &s, topic, role, each),
    }
}

fn subscribe_on<S: TransportService>(
    run: &RunId,
    s: &Scenario,
    topic: &str,
    role: &'static str,
    each: &mut dyn FnMut(Option<serde_json::Value>) -> Result<bool>,
) -> Result<()> {
    let sizing = Sizing::of(s);
    let node = services::node::<S>(run, Role::Tool(role))?;
    let known = services::topic_names(s);
    if !known.iter().any(|t| t == topic) {
        bail!(
            "topic {topic:?}: run {run} has {}",
            known
                .iter()
                .take(12)
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
                + if known.len() > 12 { ", ..." } else { "" }
        );
    }
    /// Every sample of `ports` (one topic, or one per agent for `command`) as it comes.
    fn pump<S: TransportService, T: std::fmt::Debug + ZeroCopySend + ToJson + 'static>(
        node: &Node<S>,
        ports: Vec<services::PubSub<S, T>>,
        run: &RunId,
        each: &mut dyn FnMut(Option<serde_json::Value>) -> Result<bool>,
    ) -> Result<()> {
        let subs = ports
            .iter()
            .map(PubSubPorts::subscriber)
            .collect::<Result<Vec<_>, _>>()?;
        let mut readers: Vec<_> = subs
            .iter()
            .map(|sub| {
                move || -> Option<serde_json::Value> {
                    sub.receive().ok().flatten().map(|s| s.payload().to_json())
                }
            })
            .collect();
        pump_readers(node, &mut readers, run, each)
    }
    /// The same for rings of the run's sample table, each with a reader of the tool's own.
    fn pump_rings<S: TransportService, T: ToJson + TableRecord>(
        node: &Node<S>,
        rings: Vec<Ring<'_, T>>,
        run: &RunId,
        each: &mut dyn FnMut(Option<serde_json::Value>) -> Result<bool>,
    ) -> Result<()> {
        let mut readers: Vec<_> = rings
            .into_iter()
            .map(|ring| {
                let mut cursor = ring.reader();
                move || cursor.take(&ring).map(|r| r.to_json())
            })
            .collect();
        pump_readers(node, &mut readers, run, each)
    }
    /// Everything each reader has, as it comes, until `each` says stop or the run is gone.
    fn pump_readers<S: TransportService>(
        node: &Node<S>,
        readers: &mut [impl FnMut() -> Option<serde_json::Value>],
        run: &RunId,
        each: &mut dyn FnMut(Option<serde_json::Value>) -> Result<bool>,
    ) -> Result<()> {
        let launcher = run.launcher_pid().unwrap_or(0);
        loop {
            let mut got = false;
            for read in readers.iter_mut() {
                while let Some(m) = read() {
                    got = true;
                    if !each(Some(m))? {
                        return Ok(());
                    }
                }
            }
            if !got {
                if !each(None)? {
                    return Ok(());
                }
                if node.wait(Duration::from_micros(200)).is_err()
                    || !services::pid_alive(launcher)
                    || !run.dir().exists()
                {
                    return Ok(());
                }
            }
        }
    }
    let id = |prefix: &str| -> Result<u32> {
        topic
            .strip_prefix(prefix)
            .and_then(|i| i.parse().ok())
            .with_context(|| format!("topic {topic:?}: no agent id"))
    };
    // On a table run the sense records, terms and commands are in the run's sample table:
    // read there with a reader of the tool's own, as a subscriber would.
    let in_table = ["command", "command/", "sense/", "neighbour/"]
        .iter()
        .any(|p| topic == *p || (p.ends_with('/') && topic.starts_with(p)));
    let table = if in_table && s.transport.samples.uses_table() {
        Some(
            SampleTable::open_existing(run, s.agents.len()).with_context(|| {
                format!("run {run}: its sample table (not made yet, if the run is starting up)")
            })?,
        )
    } else {
        None
    };
    let index = |id: u32| -> Result<usize> {
        s.index_of(id)
            .with_context(|| format!("topic {topic:?}: run {run} has no agent {id}"))
    };
    if let Some(t) = &table {
        match topic {
            "command" => {
                let all = (0..s.agents.len()).map(|i| t.command(i)).collect();
                return pump_rings(&node, all, run, each);
            }
            t2 if t2.starts_with("command/") => {
                let ring = t.command(index(id("command/")?)?);
                return pump_rings(&node, vec![ring], run, each);
            }
            t2 if t2.starts_with("sense/") => {
                let ring = t.sense(index(id("sense/")?)?);
                return pump_rings(&node, vec![ring], run, each);
            }
            t2 if t2.starts_with("neighbour/") => {
                let ring = t.neighbour(index(id("neighbour/")?)?);
                return pump_rings(&node, vec![ring], run, each);
            }
            _ => {}
        }
    }
    match topic {
        "status" => pump(&node, vec![services::status(&node)?], run, each),
        "snapshot" => pump(&node, vec![services::snapshot(&node)?], run, each),
        "command" => {
            let all = s
                .agents
                .iter()
                .map(|a| services::command(&node, sizing, a.id))
                .collect::<Result<Vec<_>, _>>()?;
            pump(&node, all, run, each)
        }
        "fault" => pump(&node, vec![services::fault_request(&node)?], run, each),
        "scan" => pump(&node, vec![services::scan(&node)?], run, each),
        "waypoint" => pump(&node, vec![services::waypoint(&node, sizing)?], run, each),
        t if t.starts_with("sense/") => pump(
            &node,
            vec![services::sense(&node, sizing, id("sense/")?)?],
            run,
            each,
        ),
        t if t.starts_with("command/") => pump(
            &node,
            vec![services::command(&node, sizing, id("command/")?)?],
            run,
            each,
        ),
        t if t.starts_with("neighbour/") => pump(
            &node,
            vec![services::neighbour(&node, sizing, id("neighbour/")?)?],
            run,
            each,
        ),
        _ => bail!("topic {topic:?} is not a topic of a run"),
    }
}

pub fn echo(args: EchoArgs) -> Result<u8> {
    let run = resolve(Some(&args.run))?;
    let mut n = 0;
    let mut out = std::io::stdout().lock();
    subscribe(&run, &args.topic, "echo", &mut |m| {
        use std::io::Write;
        if let Some(m) = m {
            writeln!(out, "{m}")?;
            n += 1;
        }
        Ok(args.count.is_none_or(|c| n < c))
    })?;
    Ok(0)
}

pub fn hz(args: HzArgs, format: Format) -> Result<u8> {
    let run = resolve(Some(&args.run))?;
    let window = Duration::from_secs_f64(args.window_s);
    let mut started = Instant::now();
    let (mut n, mut reports) = (0u64, 0u64);
    let topic = args.topic.clone();
    subscribe(&run, &args.topic, "hz", &mut |m| {
        if m.is_some() {
            n += 1;
        }
        let took = started.elapsed();
        if took >= window {
            let hz = n as f64 / took.as_secs_f64();
            match format {
                Format::Json => println!(
                    "{}",
                    serde_json::json!({"topic": topic, "window_s": took.as_secs_f64(), "messages": n, "hz": hz})
                ),
                Format::Text => println!(
                    "{topic}: {hz:10.1} Hz  ({n} messages in {:.2} s)",
                    took.as_secs_f64()
                ),
            }
            n = 0;
            started = Instant::now();
            reports += 1;
        }
        Ok(args.count.is_none_or(|c| reports < c))
    })?;
    Ok(0)
}
