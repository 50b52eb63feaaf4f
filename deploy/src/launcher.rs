//! `vtolflock run`: spawns the world and N agents as copies of this executable in a fresh
//! iceoryx2 namespace, hands them the scenario, supervises them and cleans up whatever
//! happens. A [`RunGuard`] owns the children and the namespace: its `Drop` kills what is
//! still running (by pid), reaps it and removes the run's shared memory and directory.

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::update_connections::UpdateConnections;
use std::io::IsTerminal;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use vtolflock_common::events::Signal;
use vtolflock_common::messages::{RunPhase, StatusMsg};
use vtolflock_common::role::Role;
use vtolflock_common::run::{RunId, stale_runs};
use vtolflock_common::scenario::Scenario;
use vtolflock_common::scenario::{FaultKind, FaultTarget};
use vtolflock_common::services::{self, EventPorts, PubSubPorts, port_err};
use vtolflock_common::transport::{Ipc, IpcFutex, TransportKind, TransportService};
use vtolflock_common::wake::WakeStrategy;
use vtolflock_world::event_log::{LoggedEvent, read_events};
use vtolflock_world::report::{Outcome, RunReport};

/// How long each start-up phase may take before the run is abandoned.
pub(crate) const STARTUP_TIMEOUT: Duration = Duration::from_secs(30);
/// A run's progress bar appears once it has been ticking this long.
const BAR_AFTER: Duration = Duration::from_secs(2);
/// After the world ends, how long agents get to exit on their own.
pub(crate) const AGENT_EXIT_GRACE: Duration = Duration::from_secs(3);
/// A running world that sends no status for this long is taken as hung and killed. It sends
/// one at least every second while it ticks (every 250 ms while it starts), and fails a tick
/// itself after 10 s without commands, so only a world stuck outside its loop stays silent.
pub(crate) const WORLD_SILENCE: Duration = Duration::from_secs(60);
/// Before its first status the world opens its ports, a few per agent: measured 11 s at
/// N = 256 on a 2-vCPU VM (43 ms an agent). The silence allowed then grows by this per agent.
const WORLD_PORTS_PER_AGENT: Duration = Duration::from_secs(1);

#[derive(Default)]
pub struct LaunchOptions {
    /// Progress line on stderr (only drawn on a terminal).
    pub progress: bool,
    /// Extra arguments for every agent process (test hooks).
    pub agent_args: Vec<String>,
    /// Extra arguments for every child process, whatever its role (scheduling options).
    pub child_args: Vec<String>,
    /// Extra arguments for the world process (`--record ...`).
    pub world_args: Vec<String>,
    /// Serve the live view on this address while the run lasts (`run --view`).
    pub view: Option<std::net::SocketAddr>,
    /// Where the run's MCAP goes (for `run.json` and `ps`).
    pub record: Option<std::path::PathBuf>,
    /// The scenario file, for `run.json` (`ps`).
    pub scenario_path: Option<std::path::PathBuf>,
    /// How long the world may send no status before it is killed as hung (default
    /// [`WORLD_SILENCE`]; tests shorten it).
    pub world_silence: Option<Duration>,
}

pub struct Launched {
    pub report: RunReport,
    /// Largest resident set of any agent process seen during the run, KiB (sampled).
    pub max_agent_rss_kib: u64,
    pub agent_pids: Vec<u32>,
    pub world_pid: u32,
    /// The first planner process (missions only); replacements are in `restarts`.
    pub planner_pid: Option<u32>,
    pub wall_time: Duration,
    pub run_id: RunId,
    /// Processes the launcher started again, in order.
    pub restarts: Vec<Restart>,
    /// Process faults the launcher carried out, in order: what happened, not what was planned
    /// (a fault planned after the world's death never happens).
    pub injected: Vec<Injected>,
    /// The service type the processes ran on.
    pub transport: TransportKind,
    /// How they woke each other: the plan the launcher resolved and handed every child.
    pub wake: WakeStrategy,
    /// `run --host` on the world's host: what the bridge reported.
    pub bridge: Option<vtolflock_bridge::process::BridgeReport>,
    /// The world left its report yet exited with an error: it could not finish what it
    /// records (`--record`; the error is in its log). The run itself is the report's.
    pub world_failed_after_report: bool,
}

/// A scripted process fault as the launcher carried it out.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Injected {
    pub tick: u64,
    pub at_s: f64,
    /// kill, stop, cont or restart.
    pub kind: &'static str,
    /// agent:N, world or planner.
    pub target: String,
    /// The process signalled (for a restart: the one replaced).
    pub pid: Option<u32>,
}

/// A child started again, by the restart policy or a scripted fault.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Restart {
    pub role: String,
    pub old_pid: u32,
    pub new_pid: u32,
    /// "policy" or "scripted".
    pub reason: &'static str,
    /// Wall time into the run, s.
    pub at_wall_s: f64,
}

/// One child process and what it takes to start it again.
pub(crate) struct ChildProc {
    role: Role,
    args: Vec<String>,
    child: Child,
    /// Starts after the first, by the restart policy or a scripted restart.
    restarts: u32,
    /// SIGSTOPped by a scripted fault and not continued yet.
    stopped: bool,
}

pub(crate) struct RunGuard {
    pub(crate) run: RunId,
    pub(crate) children: Vec<ChildProc>,
    pub(crate) child_args: Vec<String>,
}

impl RunGuard {
    /// No children yet; each will be started with `opts.child_args` and transport `S`.
    pub(crate) fn new<S: TransportService>(run: &RunId, opts: &LaunchOptions) -> Self {
        Self {
            run: run.clone(),
            children: Vec::new(),
            child_args: [
                opts.child_args.clone(),
                vec!["--transport".into(), S::KIND.to_string()],
            ]
            .concat(),
        }
    }

    pub(crate) fn spawn(&mut self, role: Role, args: &[String]) -> Result<u32> {
        self.spawn_again(role, args, 0)
    }

    fn spawn_again(&mut self, role: Role, args: &[String], restarts: u32) -> Result<u32> {
        let exe = std::env::current_exe().context("locating the vtolflock executable")?;
        let mut cmd = Command::new(&exe);
        cmd.args(args).args(&self.child_args).stdin(Stdio::null());
        // Own process group: a terminal's Ctrl-C reaches only the launcher, which then stops
        // the children in order. PDEATHSIG: if the launcher itself is killed, so are they.
        cmd.process_group(0);
        // SAFETY: prctl is async-signal-safe and touches only the child's own state.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("spawning {role} ({})", exe.display()))?;
        let pid = child.id();
        self.children.push(ChildProc {
            role,
            args: args.to_vec(),
            child,
            restarts,
            stopped: false,
        });
        Ok(pid)
    }

    fn find(&mut self, role: Role) -> Option<&mut ChildProc> {
        self.children.iter_mut().find(|c| c.role == role)
    }

    pub(crate) fn signal(&mut self, role: Role, sig: i32) -> Option<u32> {
        let c = self.find(role)?;
        // SAFETY: a pid of our own unreaped child, so it cannot have been reused.
        unsafe { libc::kill(c.child.id() as i32, sig) };
        match sig {
            libc::SIGSTOP => c.stopped = true,
            libc::SIGCONT | libc::SIGKILL => c.stopped = false,
            _ => {}
        }
        Some(c.child.id())
    }

    /// Continues every stopped child, so that it can see the end of the run and exit.
    pub(crate) fn continue_all(&mut self) {
        for c in self.children.iter_mut().filter(|c| c.stopped) {
            // SAFETY: as in `signal`.
            unsafe { libc::kill(c.child.id() as i32, libc::SIGCONT) };
            c.stopped = false;
        }
    }

    /// Kills `role` and waits for it, then starts it again with the same arguments (and
    /// `extra`). Returns (old pid, new pid).
    fn restart(&mut self, role: Role, extra: &[&str]) -> Result<Option<(u32, u32)>> {
        let Some(at) = self.children.iter().position(|c| c.role == role) else {
            return Ok(None);
        };
        let mut old = self.children.remove(at);
        let _ = old.child.kill();
        let _ = old.child.wait();
        let mut args = old.args.clone();
        for e in extra {
            if !args.iter().any(|a| a == e) {
                args.push((*e).to_string());
            }
        }
        let new = self.spawn_again(role, &args, old.restarts + 1)?;
        Ok(Some((old.child.id(), new)))
    }

    /// Reaps exited children; returns those that ended now.
    pub(crate) fn reap(&mut self) -> Vec<Ended> {
        let mut ended = Vec::new();
        self.children.retain_mut(|c| match c.child.try_wait() {
            Ok(Some(status)) => {
                ended.push(Ended {
                    role: c.role,
                    pid: c.child.id(),
                    status,
                    args: std::mem::take(&mut c.args),
                    restarts: c.restarts,
                });
                false
            }
            _ => true,
        });
        ended
    }
}

/// What `<run dir>/run.json` tells tools (`vtolflock ps`, `view`, `echo`, `hz`) about a run.
/// Beside it the launcher leaves `scenario.postcard` (the resolved scenario, so tools open
/// the services with the run's sizes) and `config/iceoryx2.toml` (for `iox2`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RunInfo {
    pub run_id: String,
    pub scenario: String,
    pub scenario_path: Option<String>,
    pub mode: String,
    pub agents: usize,
    pub rate_hz: f64,
    pub duration_s: f64,
    pub ticks: u64,
    pub launcher_pid: u32,
    pub world_pid: u32,
    pub agent_pids: Vec<u32>,
    pub planner_pid: Option<u32>,
    pub started_unix_s: f64,
    pub record: Option<String>,
    pub view: Option<String>,
}

impl RunInfo {
    /// Writes `run.json`, the scenario and the iceoryx2 config; a failure costs the tools
    /// their view of the run, never the run (warned).
    fn write(&self, run: &RunId, s: &Scenario) {
        let result = (|| -> Result<()> {
            let json = serde_json::to_vec_pretty(self)?;
            vtolflock_common::run::write_private(&run.info_path(), &json)?;
            vtolflock_common::run::write_private(&run.scenario_path(), &s.to_bytes()?)?;
            let cfg = toml::to_string_pretty(&run.iceoryx_config()?)?;
            let path = run.iceoryx_config_file();
            if let Some(dir) = path.parent() {
                // Private like every other file of the run (0700, not the umask's 0755).
                use std::os::unix::fs::DirBuilderExt;
                std::fs::DirBuilder::new()
                    .recursive(true)
                    .mode(0o700)
                    .create(dir)?;
            }
            vtolflock_common::run::write_private(&path, cfg.as_bytes())?;
            Ok(())
        })();
        if let Err(e) = result {
            tracing::warn!("cannot describe run {run} for the tools (run.json): {e:#}");
        }
    }

    /// Reads `run.json` of `run`.
    ///
    /// # Errors
    /// The file is missing (not a run of this version, or still starting) or unreadable.
    pub fn read(run: &RunId) -> Result<Self> {
        let path = run.info_path();
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a run.json", path.display()))
    }
}

/// A child that has ended.
pub(crate) struct Ended {
    pub(crate) role: Role,
    pub(crate) pid: u32,
    pub(crate) status: ExitStatus,
    args: Vec<String>,
    restarts: u32,
}

impl Drop for RunGuard {
    fn drop(&mut self) {
        for c in &mut self.children {
            if matches!(c.child.try_wait(), Ok(None)) {
                let _ = c.child.kill();
            }
            let _ = c.child.wait();
        }
        let removed = self.run.remove_all();
        tracing::debug!(run = %self.run, files = removed.len(), "namespace removed");
    }
}

/// Removes what crashed earlier runs left behind (their launcher's pid is gone).
pub fn clean_stale_runs() {
    for stale in stale_runs() {
        let removed = stale.remove_all();
        tracing::warn!(run = %stale, files = removed.len(), "removed the leftovers of a crashed earlier run");
    }
}

/// Raises the soft file-descriptor limit to the hard one: the world holds about 15 per
/// agent, and iceoryx2 fails silently when they run out.
pub(crate) fn raise_fd_limit(agents: usize) -> Result<()> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit on our own process with a valid struct.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) == 0 && lim.rlim_cur < lim.rlim_max {
            lim.rlim_cur = lim.rlim_max;
            libc::setrlimit(libc::RLIMIT_NOFILE, &lim);
        }
    }
    let need = 20 * agents as u64 + 64;
    if lim.rlim_cur < need {
        bail!(
            "{agents} agents need about {need} file descriptors but the limit is {}; raise `ulimit -n`",
            lim.rlim_cur
        );
    }
    Ok(())
}

/// The launcher's node of run `run` (a host's, over several hosts), its signal handler
/// installed, and the run's shared memory made private to this user: the run's first node
/// has just made iceoryx2's world-writable node counter.
pub(crate) fn launcher_node<S: TransportService>(run: &RunId) -> Result<iceoryx2::node::Node<S>> {
    let node = services::node::<S>(run, Role::Launcher)?;
    let _ = node.wait(Duration::ZERO);
    run.restrict_shm_permissions().map_err(|(file, e)| {
        anyhow!(
            "cannot make {} private to this user (chmod 0600): {e}",
            file.display()
        )
    })?;
    Ok(node)
}

/// The launcher's side of the bootstrap: hands the resolved scenario to every child that
/// says hello, and reports the Ready of the one child whose Ready ends start-up (the world
/// on the world's host, the bridge on a far host).
pub(crate) struct ScenarioServer<S: TransportService> {
    /// The scenario as the children get it.
    resolved: Scenario,
    publisher: iceoryx2::port::publisher::Publisher<S, [u8], ()>,
    hello: iceoryx2::port::listener::Listener<S>,
    config_ready: iceoryx2::port::notifier::Notifier<S>,
}

impl<S: TransportService> ScenarioServer<S> {
    /// Creates the bootstrap's services for `children` processes and publishes `s`, resolved.
    ///
    /// # Errors
    /// The services or ports cannot be created, or the scenario cannot be encoded or sent.
    pub(crate) fn new(
        node: &iceoryx2::node::Node<S>,
        s: &Scenario,
        children: usize,
    ) -> Result<Self> {
        let (config, hello, ready) = services::bootstrap_create(node, children)?;
        // Resolved here once, so every child computes the same wake plan.
        let mut resolved = s.clone();
        resolved.transport = s.transport.resolved(s.agents.len());
        let bytes = resolved.to_bytes().context("encoding the scenario")?;
        let publisher = config
            .publisher_builder()
            .initial_max_slice_len(bytes.len())
            .create()
            .map_err(|e| port_err("bootstrap/config")(&e))?;
        publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| port_err("bootstrap/config")(&e))?
            .write_from_slice(&bytes)
            .send()
            .map_err(|e| port_err("bootstrap/config")(&e))?;
        let hello = hello.listener()?;
        let config_ready = ready.notifier()?;
        Ok(Self {
            resolved,
            publisher,
            hello,
            config_ready,
        })
    }

    /// The scenario as the children get it (transport resolved).
    pub(crate) fn resolved(&self) -> &Scenario {
        &self.resolved
    }

    /// One step of a launcher's loop: waits up to `timeout` for hellos and delivers the
    /// scenario to whoever said one; true when a Ready came. Other signals (the world's
    /// Fault) only wake the wait: their requests sit in their own queue.
    ///
    /// # Errors
    /// The wait, the delivery or the config-ready notification fails.
    pub(crate) fn serve(&self, timeout: Duration) -> Result<bool> {
        let mut ready = false;
        let mut hellos = 0;
        services::wait_events(
            &self.hello,
            |e| match Signal::from(e.id) {
                Signal::Hello => hellos += 1,
                Signal::Ready => ready = true,
                _ => {}
            },
            timeout,
            "bootstrap/hello",
        )?;
        if hellos > 0 {
            self.publisher
                .update_connections()
                .map_err(|e| anyhow!("delivering the scenario: {e:?}"))?;
            self.config_ready
                .notify_with_custom_event_id(Signal::ConfigReady.id())
                .map_err(|e| port_err("bootstrap/config-ready")(&e))?;
        }
        Ok(ready)
    }
}

/// Runs the scenario as separate processes.
///
/// # Errors
/// Start-up failures, a child that fails, or a world that ends without a report.
pub fn launch(s: &Scenario, opts: &LaunchOptions) -> Result<Launched> {
    clean_stale_runs();
    raise_fd_limit(s.agents.len())?;
    let run = RunId::fresh();
    let launched = launch_on_transport(s, opts, &run, None);
    // Everything of the run is dropped by now, the guard last.
    let left = run.leftovers();
    if !left.is_empty() {
        tracing::warn!("files of run {run} remain after clean-up: {left:?}");
    }
    launched
}

/// [`launch`] on the world's host of a multi-host run: this host's agents and a bridge.
///
/// # Errors
/// As [`launch`].
pub fn launch_world_host(
    s: &Scenario,
    opts: &LaunchOptions,
    host: &crate::far::HostLaunch,
) -> Result<Launched> {
    clean_stale_runs();
    raise_fd_limit(s.agents.len())?;
    let run = RunId::fresh();
    let launched = launch_on_transport(s, opts, &run, Some(host));
    let left = run.leftovers();
    if !left.is_empty() {
        tracing::warn!("files of run {run} remain after clean-up: {left:?}");
    }
    launched
}

fn launch_on_transport(
    s: &Scenario,
    opts: &LaunchOptions,
    run: &RunId,
    host: Option<&crate::far::HostLaunch>,
) -> Result<Launched> {
    match s.transport.kind {
        TransportKind::Ipc => launch_in::<Ipc>(s, opts, run, host),
        TransportKind::IpcFutex => launch_in::<IpcFutex>(s, opts, run, host),
    }
}

fn launch_in<S: TransportService>(
    s: &Scenario,
    opts: &LaunchOptions,
    run: &RunId,
    host: Option<&crate::far::HostLaunch>,
) -> Result<Launched> {
    let started = Instant::now();
    run.create_dir()?;
    let run = run.clone();
    let mut guard = RunGuard::new::<S>(&run, opts);
    let node = launcher_node::<S>(&run)?;
    let children = s.agents.len() + 3;
    let server = ScenarioServer::new(&node, s, children)?;
    let resolved = server.resolved();
    let wake = resolved.transport.wake;
    let status = services::status(&node)?.subscriber()?;
    let fault_requests = services::fault_request(&node)?.subscriber()?;
    let world_wake = services::world_wake(&node, services::Sizing::of(s))?.notifier()?;

    let interrupted = || node.wait(Duration::ZERO).is_err();
    let fail_on_exit = |guard: &mut RunGuard| -> Result<()> {
        if let Some(e) = guard.reap().into_iter().next() {
            bail!(
                "{} (pid {}) exited during start-up: {}",
                e.role,
                e.pid,
                e.status
            );
        }
        Ok(())
    };

    let mut world_args: Vec<String> = vec!["world".into(), "--run-id".into(), run.to_string()];
    world_args.extend(opts.world_args.iter().cloned());
    let world_pid = guard.spawn(Role::World, &world_args)?;
    let deadline = Instant::now() + STARTUP_TIMEOUT;
    while !server.serve(Duration::from_millis(50))? {
        fail_on_exit(&mut guard)?;
        if interrupted() {
            bail!("interrupted during start-up");
        }
        if Instant::now() > deadline {
            bail!("the world did not come up within {STARTUP_TIMEOUT:?}");
        }
    }
    let planner_pid = if s.mission.is_some() {
        Some(guard.spawn(
            Role::Planner,
            &["planner".into(), "--run-id".into(), run.to_string()],
        )?)
    } else {
        None
    };
    if let Some(h) = host {
        guard.spawn(Role::Bridge, &h.bridge_args(&run))?;
    }
    let mut agent_pids: Vec<u32> = Vec::with_capacity(s.agents.len());
    for (i, a) in s.agents.iter().enumerate() {
        if host.is_some_and(|h| !h.runs_agent(s, i)) {
            // Runs on another host; its launcher knows the pid.
            agent_pids.push(0);
            continue;
        }
        let mut args = vec![
            "agent".into(),
            "--run-id".into(),
            run.to_string(),
            "--id".into(),
            a.id.to_string(),
        ];
        args.extend(opts.agent_args.iter().cloned());
        agent_pids.push(guard.spawn(Role::Agent(a.id), &args)?);
    }

    let info = RunInfo {
        run_id: run.to_string(),
        scenario: s.name.clone(),
        scenario_path: opts.scenario_path.as_ref().map(|p| p.display().to_string()),
        mode: s.mode.as_str().to_string(),
        agents: s.agents.len(),
        rate_hz: s.rate_hz,
        duration_s: s.duration_s,
        ticks: s.ticks(),
        launcher_pid: std::process::id(),
        world_pid,
        agent_pids: agent_pids.clone(),
        planner_pid,
        started_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64()),
        record: opts.record.as_ref().map(|p| p.display().to_string()),
        view: None,
    };
    let _view = match opts.view {
        Some(addr) => {
            let v = crate::view::ViewServer::start(&run, resolved, addr)?;
            tracing::info!("live view at {}", v.url());
            Some(v)
        }
        None => None,
    };
    let mut info = RunInfo {
        view: _view.as_ref().map(crate::view::ViewServer::url),
        ..info
    };
    info.write(&run, resolved);
    let mut restarts_written = 0;
    let draw = opts.progress && std::io::stderr().is_terminal();
    let mut progress = StartupProgress::new(started, draw);
    let bar = crate::progress::Bar::new(
        s.ticks(),
        "ticks",
        opts.progress && crate::progress::enabled(crate::Format::Text),
    );
    let (mut ticking_since, mut bar_started): (Option<Instant>, bool) = (None, false);
    let mut phase = RunPhase::StartingUp;
    let mut last_status: Option<StatusMsg> = None;
    let mut injected: Vec<Injected> = Vec::new();
    // Why the run cannot go on, as the launcher saw it (the world is then stopped).
    let mut failure: Option<String> = None;
    let mut max_agent_rss_kib = 0;
    let mut last_rss_sample = Instant::now();
    let mut world_status = None;
    let mut sent_term = false;
    let mut restarts: Vec<Restart> = Vec::new();
    // Policy restarts waiting out their backoff: (when, ended child).
    let mut backoff: Vec<(Instant, Ended)> = Vec::new();
    // A stopped world to continue: (when).
    let mut continue_world: Option<Instant> = None;
    let mut world_killed_at: Option<u64> = None;
    let mut world_heard = Instant::now();
    let world_silence = opts.world_silence.unwrap_or(WORLD_SILENCE);
    loop {
        // 5 ms: how soon a dead child is reaped and its node cleaned up (see below).
        server.serve(Duration::from_millis(5))?;
        while let Ok(Some(m)) = status.receive() {
            if last_status.is_none() {
                tracing::debug!(
                    "the world's first status after {:.2} s",
                    started.elapsed().as_secs_f64()
                );
            }
            world_heard = Instant::now();
            let p = *m.payload();
            let now = RunPhase::try_from(p.phase).unwrap_or(RunPhase::Finished);
            if now >= RunPhase::Ticking && phase == RunPhase::StartingUp {
                let took = started.elapsed().as_secs_f64();
                progress.done();
                tracing::info!(
                    "start-up done in {took:.2} s: {} processes ready; ticking",
                    p.expected
                );
            }
            phase = phase.max(now);
            if phase == RunPhase::StartingUp {
                progress.waiting(p.ready, p.expected);
            } else {
                // A bar once the run has gone on for a few seconds (crate::progress).
                if ticking_since.is_none() {
                    ticking_since = Some(Instant::now());
                }
                if !bar_started && ticking_since.is_some_and(|t| t.elapsed() >= BAR_AFTER) {
                    bar.start();
                    bar_started = true;
                }
                bar.set(p.tick);
                bar.message(&format!(
                    "t = {:.2} s of {:.1} s",
                    p.sim_time_s, s.duration_s
                ));
            }
            last_status = Some(p);
        }
        while let Some(req) = fault_requests
            .receive()
            .map_err(|e| port_err("fault")(&e))?
        {
            let req = *req.payload();
            let Ok((kind, target)) = req.decode() else {
                bail!(
                    "the world asked for a fault this launcher does not know (kind {}, target {})",
                    req.kind,
                    req.target
                );
            };
            let before = restarts.len();
            injected.push(Injected {
                tick: req.tick,
                at_s: vtolflock_common::math::tick_time(req.tick, s.rate_hz),
                kind: kind.as_str(),
                target: target.to_string(),
                pid: guard.find(target_role(target)).map(|c| c.child.id()),
            });
            let done = carry_out(
                &mut guard,
                &node,
                kind,
                target,
                req.tick,
                started,
                &mut restarts,
            )?;
            for r in &restarts[before..] {
                if let Some(at) = s
                    .agents
                    .iter()
                    .position(|a| r.role == Role::Agent(a.id).to_string())
                {
                    agent_pids[at] = r.new_pid;
                }
            }
            if target == FaultTarget::World && kind == FaultKind::Kill {
                world_killed_at = Some(req.tick);
            }
            if target == FaultTarget::World && kind == FaultKind::Stop && req.wall_ms > 0 {
                continue_world = Some(Instant::now() + Duration::from_millis(req.wall_ms));
            }
            if done {
                world_wake
                    .notify_with_custom_event_id(Signal::FaultDone.id())
                    .map_err(|e| port_err("world wake")(&e))?;
            }
        }
        if continue_world.is_some_and(|t| Instant::now() >= t) {
            continue_world = None;
            guard.signal(Role::World, libc::SIGCONT);
        }
        if restarts.len() != restarts_written {
            restarts_written = restarts.len();
            info.agent_pids.clone_from(&agent_pids);
            info.write(&run, resolved);
        }
        let ended = guard.reap();
        if ended.iter().any(|e| e.role != Role::World) {
            // iceoryx2's dead-node cleanup: it releases the dead process's ports and sends the
            // world a NotifierDead event, so that it looks at once.
            let cleaned = node.try_cleanup_dead_nodes();
            tracing::debug!(
                cleanups = cleaned.cleanups,
                failed = cleaned.failed_cleanups,
                "launcher: dead nodes cleaned"
            );
        }
        for e in ended {
            if e.role == Role::World {
                world_status = Some(e.status);
                continue;
            }
            let failed = !e.status.success();
            let restart = world_status.is_none()
                && e.role != Role::Bridge
                && s.supervisor.restarts(failed, e.restarts);
            if phase == RunPhase::StartingUp && !restart && failure.is_none() {
                // The world waits for every agent's Ready; one that is gone will never send
                // it. Without a restart the run cannot start: say so now, not at the world's
                // ready timeout.
                let cause = format!(
                    "{} (pid {}) {} during start-up, before it reported ready; the run cannot start without it",
                    e.role,
                    e.pid,
                    describe_exit(e.status)
                );
                tracing::error!("{cause}");
                failure = Some(cause);
                guard.continue_all();
                guard.signal(Role::World, libc::SIGTERM);
                continue;
            }
            if restart {
                let wait = s.supervisor.backoff(e.restarts);
                tracing::warn!(
                    "{} (pid {}) {}; restarting it in {} ms",
                    e.role,
                    e.pid,
                    describe_exit(e.status),
                    wait.as_millis()
                );
                backoff.push((Instant::now() + wait, e));
            } else if failed {
                // A lost agent is the world's to handle: it removes the vehicle and the
                // neighbours drop the edge; a lost planner leaves the flock on its last
                // reference. Both are reported in the summary.
                tracing::warn!("{} (pid {}) ended with {}", e.role, e.pid, e.status);
            }
        }
        if world_status.is_some() {
            break;
        }
        let allowed = if last_status.is_some() {
            world_silence
        } else {
            world_silence + WORLD_PORTS_PER_AGENT * s.agents.len() as u32
        };
        if world_heard.elapsed() > allowed && failure.is_none() {
            if vtolflock_common::procfs::is_stopped(world_pid) {
                // A stop fault: its silence is the point.
                world_heard = Instant::now();
            } else {
                let tick = last_status.map_or(0, |p| p.tick);
                let cause = format!(
                    "the world (pid {world_pid}) sent no status for {:.1} s (last at tick {tick}): killed as hung",
                    allowed.as_secs_f64()
                );
                tracing::error!("{cause}");
                failure = Some(cause);
                guard.continue_all();
                guard.signal(Role::World, libc::SIGKILL);
            }
        }
        let now = Instant::now();
        let mut i = 0;
        while i < backoff.len() {
            if backoff[i].0 > now {
                i += 1;
                continue;
            }
            let (_, e) = backoff.remove(i);
            let _ = node.try_cleanup_dead_nodes();
            let mut args = e.args.clone();
            if e.role == Role::Planner && !args.iter().any(|a| a == "--restarted") {
                args.push("--restarted".into());
            }
            let new_pid = guard.spawn_again(e.role, &args, e.restarts + 1)?;
            if let Some(at) = s.agents.iter().position(|a| e.role == Role::Agent(a.id)) {
                agent_pids[at] = new_pid;
            }
            restarts.push(Restart {
                role: e.role.to_string(),
                old_pid: e.pid,
                new_pid,
                reason: "policy",
                at_wall_s: started.elapsed().as_secs_f64(),
            });
        }
        if last_rss_sample.elapsed() >= Duration::from_millis(200) {
            last_rss_sample = Instant::now();
            max_agent_rss_kib = agent_pids
                .iter()
                .map(|&p| rss_kib(p))
                .fold(max_agent_rss_kib, u64::max);
        }
        if interrupted() && !sent_term {
            tracing::warn!("interrupted: stopping the world and the agents");
            guard.continue_all();
            guard.signal(Role::World, libc::SIGTERM);
            sent_term = true;
        }
    }
    if draw {
        eprintln!();
    }
    // A stopped child would never see the end of the run.
    guard.continue_all();
    let grace = Instant::now() + AGENT_EXIT_GRACE;
    while !guard.children.is_empty() && Instant::now() < grace {
        for e in guard.reap() {
            if !e.status.success() {
                tracing::warn!("{} (pid {}) ended with {}", e.role, e.pid, e.status);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let report_path = run.report_path();
    let world_status = world_status.ok_or_else(|| anyhow!("world status lost"))?;
    let report_file = std::fs::read(&report_path);
    let world_failed_after_report =
        report_file.is_ok() && failure.is_none() && !world_status.success();
    let mut report: RunReport = match (report_file, failure) {
        (Ok(bytes), None) => postcard::from_bytes(&bytes)
            .with_context(|| format!("decoding {}", report_path.display()))?,
        (_, failure) => {
            // No report: say what is known. The world's last status gives how far it got,
            // its event file what it had seen happen.
            // A scripted kill lands at its tick exactly; otherwise the last status is the best
            // the launcher knows (at most ~100 ms of wall time behind).
            let reached = world_killed_at.unwrap_or_else(|| last_status.map_or(0, |p| p.tick));
            let cause = failure.unwrap_or_else(|| match world_killed_at {
                Some(tick) => format!(
                    "the world (pid {world_pid}) was killed by the scripted fault at t = {:.3} s (tick {tick}); every agent stopped",
                    vtolflock_common::math::tick_time(tick, s.rate_hz)
                ),
                None => format!(
                    "the world (pid {world_pid}) {} at about t = {:.3} s (tick {reached}) and left no report; every agent stopped",
                    describe_exit(world_status),
                    vtolflock_common::math::tick_time(reached, s.rate_hz)
                ),
            });
            let (mut faults, mut planner_faults) = (Vec::new(), Vec::new());
            for e in read_events(&run.events_path()) {
                match e {
                    LoggedEvent::Agent(f) => faults.push(f),
                    LoggedEvent::Planner(p) => planner_faults.push(p),
                }
            }
            let error = last_status.map_or(f64::NAN, |p| p.formation_error_m);
            RunReport::lost(s, cause, reached, error, faults, planner_faults)
        }
    };
    if !matches!(report.outcome, Outcome::Failed(_)) {
        merge_agent_files(&run, s, &mut report);
    }
    let wall_time = started.elapsed();
    Ok(Launched {
        report,
        max_agent_rss_kib,
        agent_pids,
        world_pid,
        planner_pid,
        wall_time,
        bridge: host.and_then(|_| {
            let bytes = std::fs::read(vtolflock_bridge::process::report_path(&run)).ok()?;
            postcard::from_bytes(&bytes).ok()
        }),
        run_id: run,
        restarts,
        injected,
        transport: s.transport.kind,
        wake,
        world_failed_after_report,
    })
}

impl Injected {
    /// The scenario's process faults, as the in-process simulator carries them out (at
    /// their ticks exactly; no pids).
    #[must_use]
    pub fn scripted(s: &Scenario) -> Vec<Self> {
        s.faults
            .iter()
            .filter(|f| {
                matches!(
                    f.kind,
                    FaultKind::Kill | FaultKind::Stop | FaultKind::Cont | FaultKind::Restart
                )
            })
            .map(|f| Self {
                tick: f.tick,
                at_s: vtolflock_common::math::tick_time(f.tick, s.rate_hz),
                kind: f.kind.as_str(),
                target: f.target.to_string(),
                pid: None,
            })
            .collect()
    }
}

/// "was killed by SIGKILL (signal 9)", "exited with status 2", ...
pub(crate) fn describe_exit(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    if let Some(sig) = status.signal() {
        format!("was killed by {} (signal {sig})", signal_name(sig))
    } else {
        match status.code() {
            Some(0) => "exited (status 0)".to_string(),
            Some(c) => format!("exited with status {c}"),
            None => format!("ended ({status})"),
        }
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGHUP => "SIGHUP",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGILL => "SIGILL",
        libc::SIGFPE => "SIGFPE",
        _ => "a signal",
    }
}

/// Start-up progress: a line on a terminal, otherwise a log line every few seconds, so that
/// a large flock's start-up (tens of seconds on a loaded machine) never looks hung.
struct StartupProgress {
    started: Instant,
    draw: bool,
    last_log: Instant,
    drawn: bool,
}

impl StartupProgress {
    const LOG_EVERY: Duration = Duration::from_secs(5);

    fn new(started: Instant, draw: bool) -> Self {
        Self {
            started,
            draw,
            last_log: started,
            drawn: false,
        }
    }

    fn waiting(&mut self, ready: u32, expected: u32) {
        let waited = self.started.elapsed().as_secs_f64();
        if self.draw {
            eprint!("\r  starting: {ready} of {expected} processes ready ({waited:.1} s)  ");
            self.drawn = true;
        } else if self.last_log.elapsed() >= Self::LOG_EVERY {
            self.last_log = Instant::now();
            tracing::info!(
                "start-up: {ready} of {expected} processes ready after {waited:.1} s; waiting for the rest"
            );
        }
    }

    fn done(&mut self) {
        if self.drawn {
            eprintln!();
            self.drawn = false;
        }
    }
}

/// Adds what the agents left in the run directory as they exited (their sense and
/// neighbour histograms, their counters and CPU time per tick) to the world's report. An agent that died left
/// nothing; its hops and counts are simply missing.
fn merge_agent_files(run: &RunId, s: &Scenario, report: &mut RunReport) {
    use vtolflock_common::latency::{AgentExitFile, HopRecorder};
    // The world's own (its command readers' losses) to start from.
    let mut counters = report.counters.unwrap_or_default();
    let (Ok(mut sense), Ok(mut neighbour)) = (HopRecorder::new(), HopRecorder::new()) else {
        return;
    };
    let mut agent_cpu: Vec<f64> = Vec::with_capacity(s.agents.len());
    for a in &s.agents {
        let Ok(bytes) = std::fs::read(run.agent_latency_path(a.id)) else {
            continue;
        };
        let Ok(file) = postcard::from_bytes::<AgentExitFile>(&bytes) else {
            continue;
        };
        counters.dropped_non_finite += file.dropped_non_finite;
        counters.ignored_strangers += file.ignored_strangers;
        counters.link_dropped += file.link_dropped;
        counters.link_delayed += file.link_delayed;
        counters.rejoin_requests += file.rejoins;
        counters.stale_neighbour_ticks += file.stale_ticks;
        counters.samples_lost += file.samples_lost;
        agent_cpu.extend(file.cpu_ns_per_tick);
        if let (Ok(s1), Ok(n1)) = (
            HopRecorder::from_bytes(&file.sense),
            HopRecorder::from_bytes(&file.neighbour),
        ) {
            sense.merge(&s1);
            neighbour.merge(&n1);
        }
    }
    report.counters = Some(counters);
    if let Some(c) = &mut report.cpu
        && !agent_cpu.is_empty()
    {
        c.agent_us_per_tick = Some(agent_cpu.iter().sum::<f64>() / agent_cpu.len() as f64 / 1e3);
        c.agent_max_us_per_tick = agent_cpu
            .iter()
            .copied()
            .reduce(f64::max)
            .map(|ns| ns / 1e3);
    }
    if let Some(l) = &mut report.latency {
        l.sense = Some(sense.stats()).filter(|h| h.count > 0);
        l.neighbour = Some(neighbour.stats()).filter(|h| h.count > 0);
    }
}

/// Carries out fault `code` on `role`; returns whether the world should be told it is done
/// (not for a killed or stopped world: it is not there to read it; a stopped one gets it when continued).
fn carry_out<S: TransportService>(
    guard: &mut RunGuard,
    node: &iceoryx2::node::Node<S>,
    kind: FaultKind,
    target: FaultTarget,
    tick: u64,
    started: Instant,
    restarts: &mut Vec<Restart>,
) -> Result<bool> {
    let role = target_role(target);
    tracing::info!(
        tick,
        kind = %kind.as_str(),
        role = %role,
        "carrying out a scripted fault"
    );
    match kind {
        FaultKind::Kill => {
            guard.signal(role, libc::SIGKILL);
        }
        FaultKind::Stop => {
            guard.signal(role, libc::SIGSTOP);
        }
        FaultKind::Cont => {
            guard.signal(role, libc::SIGCONT);
        }
        FaultKind::Restart => {
            // The old process is reaped here, so the policy never sees it end.
            let extra: &[&str] = if role == Role::Planner {
                &["--restarted"]
            } else {
                &[]
            };
            if let Some(c) = guard.find(role) {
                let _ = c.child.kill();
                let _ = c.child.wait();
                let _ = node.try_cleanup_dead_nodes();
            }
            if let Some((old_pid, new_pid)) = guard.restart(role, extra)? {
                restarts.push(Restart {
                    role: role.to_string(),
                    old_pid,
                    new_pid,
                    reason: "scripted",
                    at_wall_s: started.elapsed().as_secs_f64(),
                });
            }
        }
        FaultKind::Drop | FaultKind::Delay | FaultKind::Partition => {
            tracing::warn!(
                kind = %kind.as_str(),
                "a link fault is no process fault; ignored"
            );
        }
    }
    Ok(!(target == FaultTarget::World && kind == FaultKind::Kill))
}

/// The launcher's name of the process a fault targets.
fn target_role(target: FaultTarget) -> Role {
    match target {
        FaultTarget::Agent(id) => Role::Agent(id),
        FaultTarget::World => Role::World,
        FaultTarget::Planner => Role::Planner,
        // Link faults are the world host's bridge's to carry out.
        FaultTarget::Host(_) => Role::Bridge,
    }
}

/// Resident set of process `pid`, KiB (0 if it is gone).
fn rss_kib(pid: u32) -> u64 {
    let statm = std::fs::read_to_string(format!("/proc/{pid}/statm")).unwrap_or_default();
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) }.max(1) as u64;
    statm
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse::<u64>().ok())
        .map_or(0, |pages| pages * page / 1024)
}
