//! `vtolflock run SCENARIO --host NAME` on a host without the world (issue 11): this host's
//! agents and a bridge that stands in for the world. The launcher hands the scenario to both
//! over the usual bootstrap, starts the agents once the bridge has heard every far host, and
//! supervises them until the bridge ends: the world's host said the run is over (the agents
//! have had their STOP samples), or the world's host went silent past the liveness deadline
//! (the bridge exits, and the agents, which watch it as their world, stop fail-safe as when
//! the world dies on one host). Every child is reaped and the namespace removed either way.

use crate::launcher::{
    AGENT_EXIT_GRACE, LaunchOptions, RunGuard, ScenarioServer, describe_exit, raise_fd_limit,
};
use anyhow::{Context, Result, anyhow, bail};
use std::time::{Duration, Instant};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::transport::{Ipc, IpcFutex, TransportKind, TransportService};

/// This host's part of a multi-host run.
#[derive(Debug, Clone)]
pub struct HostLaunch {
    pub name: String,
    pub index: usize,
    /// The run's Zenoh scope, from the scenario as given (before per-host resolution).
    pub scope: String,
    /// How long the bridge waits for the far hosts at start-up, s.
    pub connect_timeout_s: u64,
}

impl HostLaunch {
    /// The host `name` of `s`.
    ///
    /// # Errors
    /// No `[[hosts]]` table, or a name not in it (the message lists the names there are).
    pub fn new(s: &Scenario, name: &str) -> Result<Self> {
        let hosts = s.hosts.as_ref().ok_or_else(|| {
            vtolflock_common::scenario::hosts::HostProblem::NoTable {
                name: name.to_string(),
            }
        })?;
        let index = hosts.index_of(name)?;
        let scope =
            vtolflock_common::remote::run_scope(&s.to_bytes().context("encoding the scenario")?);
        Ok(Self {
            name: name.to_string(),
            index,
            scope,
            // Tests shorten the wait for a far host that will never answer.
            connect_timeout_s: std::env::var("VTOLFLOCK_CONNECT_TIMEOUT_S")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(30),
        })
    }

    /// Whether agent index `i` runs here.
    #[must_use]
    pub fn runs_agent(&self, s: &Scenario, i: usize) -> bool {
        s.hosts
            .as_ref()
            .is_some_and(|h| h.host_of.get(i) == Some(&self.index))
    }

    /// Whether the world runs here.
    #[must_use]
    pub fn has_world(&self, s: &Scenario) -> bool {
        s.hosts.as_ref().is_some_and(|h| h.world == self.index)
    }

    /// The bridge's command line.
    #[must_use]
    pub fn bridge_args(&self, run: &RunId) -> Vec<String> {
        vec![
            "bridge".into(),
            "--run-id".into(),
            run.to_string(),
            "--host".into(),
            self.name.clone(),
            "--scope".into(),
            self.scope.clone(),
            "--connect-timeout-s".into(),
            self.connect_timeout_s.to_string(),
        ]
    }
}

/// How an agent host's share of the run went.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FarSummary {
    pub host: String,
    /// `completed` (the world's host ended the run) or `failed`.
    pub outcome: &'static str,
    /// Why it failed (the bridge's exit, a lost world's host); null otherwise.
    pub failure: Option<String>,
    pub agents: Vec<u32>,
    pub agent_pids: Vec<u32>,
    pub bridge_pid: u32,
    pub run_id: String,
    pub wall_time_s: f64,
    /// What the bridge reported (traffic, network hop, CPU, RSS).
    pub bridge: Option<vtolflock_bridge::process::BridgeReport>,
}

impl FarSummary {
    #[must_use]
    pub fn to_text(&self) -> String {
        let mut o = format!(
            "host           {} (agents {:?}, pids {:?}; bridge pid {})\noutcome        {}{}\nwall time      {:.3} s\n",
            self.host,
            self.agents,
            self.agent_pids,
            self.bridge_pid,
            self.outcome,
            self.failure
                .as_ref()
                .map_or(String::new(), |f| format!(": {f}")),
            self.wall_time_s
        );
        if let Some(b) = &self.bridge {
            o.push_str(&format!(
                "bridge         {} batches out, {} in, CPU {} ms, max RSS {} KiB\n",
                b.batches_out, b.batches_in, b.cpu_ms, b.max_rss_kib
            ));
        }
        o
    }
}

/// Runs this (agent) host's part of `s`.
///
/// # Errors
/// Start-up failures; a failed share of the run is a [`FarSummary`] with outcome `failed`.
pub fn launch_agent_host(
    s: &Scenario,
    opts: &LaunchOptions,
    host: &HostLaunch,
) -> Result<FarSummary> {
    crate::launcher::clean_stale_runs();
    raise_fd_limit(s.agents.len())?;
    let run = RunId::fresh();
    let out = match s.transport.kind {
        TransportKind::Ipc => launch_in::<Ipc>(s, opts, host, &run),
        TransportKind::IpcFutex => launch_in::<IpcFutex>(s, opts, host, &run),
    };
    let left = run.leftovers();
    if !left.is_empty() {
        tracing::warn!("files of run {run} remain after clean-up: {left:?}");
    }
    out
}

fn launch_in<S: TransportService>(
    s: &Scenario,
    opts: &LaunchOptions,
    host: &HostLaunch,
    run: &RunId,
) -> Result<FarSummary> {
    let started = Instant::now();
    run.create_dir()?;
    let mut guard = RunGuard::new::<S>(run, opts);
    let node = crate::launcher::launcher_node::<S>(run)?;
    let local: Vec<usize> = (0..s.agents.len())
        .filter(|&i| host.runs_agent(s, i))
        .collect();
    let server = ScenarioServer::new(&node, s, local.len() + 1)?;
    let interrupted = || node.wait(Duration::ZERO).is_err();

    let bridge_pid = guard.spawn(Role::Bridge, &host.bridge_args(run))?;
    // The bridge is ready once every far host has answered (or it gives up and exits).
    let deadline = Instant::now() + Duration::from_secs(host.connect_timeout_s + 30);
    while !server.serve(Duration::from_millis(50))? {
        if let Some(e) = guard.reap().into_iter().next() {
            bail!(
                "host {:?}: the bridge (pid {}) {} before every far host answered (its error is above)",
                host.name,
                e.pid,
                describe_exit(e.status)
            );
        }
        if interrupted() {
            bail!("interrupted during start-up");
        }
        if Instant::now() > deadline {
            bail!("host {:?}: the bridge did not come up", host.name);
        }
    }
    let mut agent_pids = Vec::with_capacity(local.len());
    for &i in &local {
        let id = s.agents[i].id;
        let mut args = vec![
            "agent".into(),
            "--run-id".into(),
            run.to_string(),
            "--id".into(),
            id.to_string(),
        ];
        args.extend(opts.agent_args.iter().cloned());
        agent_pids.push(guard.spawn(Role::Agent(id), &args)?);
    }
    let mut bridge_status = None;
    let mut sent_term = false;
    loop {
        server.serve(Duration::from_millis(5))?;
        let ended = guard.reap();
        if ended.iter().any(|e| e.role != Role::Bridge) {
            // Releases a dead agent's ports; the bridge forwards the NotifierDead signal.
            let _ = node.try_cleanup_dead_nodes();
        }
        for e in ended {
            if e.role == Role::Bridge {
                bridge_status = Some(e.status);
            } else if !e.status.success() {
                tracing::warn!("{} (pid {}) ended with {}", e.role, e.pid, e.status);
            }
        }
        if bridge_status.is_some() {
            break;
        }
        if interrupted() && !sent_term {
            tracing::warn!("interrupted: stopping the bridge (the agents follow)");
            guard.continue_all();
            guard.signal(Role::Bridge, libc::SIGTERM);
            sent_term = true;
        }
    }
    let grace = Instant::now() + AGENT_EXIT_GRACE;
    let mut agents_failed = Vec::new();
    while !guard.children.is_empty() && Instant::now() < grace {
        for e in guard.reap() {
            if !e.status.success() {
                agents_failed.push(format!("{} {}", e.role, describe_exit(e.status)));
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = bridge_status.ok_or_else(|| anyhow!("bridge status lost"))?;
    let failure = (!status.success()).then(|| {
        format!(
            "the bridge {}{}; this host's agents stopped fail-safe{}",
            describe_exit(status),
            // A signal leaves no error of its own to point at.
            if std::os::unix::process::ExitStatusExt::signal(&status).is_some() {
                ""
            } else {
                " (its error is above)"
            },
            if agents_failed.is_empty() {
                String::new()
            } else {
                format!(": {}", agents_failed.join(", "))
            }
        )
    });
    let bridge = std::fs::read(vtolflock_bridge::process::report_path(run))
        .ok()
        .and_then(|b| postcard::from_bytes(&b).ok());
    Ok(FarSummary {
        host: host.name.clone(),
        outcome: if failure.is_none() {
            "completed"
        } else {
            "failed"
        },
        failure,
        agents: local.iter().map(|&i| s.agents[i].id).collect(),
        agent_pids,
        bridge_pid,
        run_id: run.to_string(),
        wall_time_s: started.elapsed().as_secs_f64(),
        bridge,
    })
}
