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
use vtolflock_common::run::{RunId, stale_runs};
use vtolflock_common::scenario::Scenario;
use vtolflock_common::services::{self, port_err};
use vtolflock_world::report::RunReport;

/// How long each start-up phase may take before the run is abandoned.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(30);
/// After the world ends, how long agents get to exit on their own.
const AGENT_EXIT_GRACE: Duration = Duration::from_secs(3);

pub struct LaunchOptions {
    /// Progress line on stderr (only drawn on a terminal).
    pub progress: bool,
    /// Extra arguments for every agent process (test hooks).
    pub agent_args: Vec<String>,
    /// Extra arguments for every child process, whatever its role (scheduling options).
    pub child_args: Vec<String>,
}

pub struct Launched {
    pub report: RunReport,
    /// Largest resident set of any agent process seen during the run, KiB (sampled).
    pub max_agent_rss_kib: u64,
    pub agent_pids: Vec<u32>,
    pub world_pid: u32,
    pub wall_time: Duration,
    pub run_id: RunId,
}

struct RunGuard {
    run: RunId,
    children: Vec<(String, Child)>,
    child_args: Vec<String>,
}

impl RunGuard {
    fn spawn(&mut self, role: &str, args: &[String]) -> Result<u32> {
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
        self.children.push((role.to_string(), child));
        Ok(pid)
    }

    fn signal(&self, role: &str, sig: i32) {
        for (r, c) in &self.children {
            if r == role {
                // SAFETY: a pid of our own unreaped child, so it cannot have been reused.
                unsafe { libc::kill(c.id() as i32, sig) };
            }
        }
    }

    /// Reaps exited children; returns (role, status) of those that ended now.
    fn reap(&mut self) -> Vec<(String, u32, ExitStatus)> {
        let mut ended = Vec::new();
        self.children
            .retain_mut(|(role, child)| match child.try_wait() {
                Ok(Some(status)) => {
                    ended.push((role.clone(), child.id(), status));
                    false
                }
                _ => true,
            });
        ended
    }
}

impl Drop for RunGuard {
    fn drop(&mut self) {
        for (_, child) in &mut self.children {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
            }
            let _ = child.wait();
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
fn raise_fd_limit(agents: usize) -> Result<()> {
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

/// Runs the scenario as separate processes.
///
/// # Errors
/// Start-up failures, a child that fails, or a world that ends without a report.
pub fn launch(s: &Scenario, opts: &LaunchOptions) -> Result<Launched> {
    clean_stale_runs();
    raise_fd_limit(s.agents.len())?;
    let run = RunId::fresh();
    let launched = launch_in(s, opts, &run);
    // Everything of the run is dropped by now, the guard last.
    let left = run.leftovers();
    if !left.is_empty() {
        tracing::warn!("files of run {run} remain after clean-up: {left:?}");
    }
    launched
}

fn launch_in(s: &Scenario, opts: &LaunchOptions, run: &RunId) -> Result<Launched> {
    let started = Instant::now();
    run.create_dir()?;
    let run = run.clone();
    let mut guard = RunGuard {
        run: run.clone(),
        children: Vec::new(),
        child_args: opts.child_args.clone(),
    };
    let node = services::node(&run, "launcher")?;
    let _ = node.wait(Duration::ZERO);
    let children = s.agents.len() + 2;
    let (config, hello, ready) = services::bootstrap_create(&node, children)?;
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
    let hello = hello
        .listener_builder()
        .create()
        .map_err(|e| port_err("bootstrap/hello")(&e))?;
    let ready = ready
        .notifier_builder()
        .create()
        .map_err(|e| port_err("bootstrap/config-ready")(&e))?;
    let status = services::status(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("status")(&e))?;

    // One step of the launcher's loop: serve hellos, note the world's Ready.
    let serve = |timeout: Duration| -> Result<bool> {
        let mut world_ready = false;
        let mut hellos = 0;
        services::wait_events(
            &hello,
            |e| match Signal::from(e.id) {
                Signal::Hello => hellos += 1,
                Signal::Ready => world_ready = true,
                _ => {}
            },
            timeout,
            "bootstrap/hello",
        )?;
        if hellos > 0 {
            publisher
                .update_connections()
                .map_err(|e| anyhow!("delivering the scenario: {e:?}"))?;
            ready
                .notify_with_custom_event_id(Signal::ConfigReady.id())
                .map_err(|e| port_err("bootstrap/config-ready")(&e))?;
        }
        Ok(world_ready)
    };
    let interrupted = || node.wait(Duration::ZERO).is_err();
    let fail_on_exit = |guard: &mut RunGuard| -> Result<()> {
        if let Some((role, pid, status)) = guard.reap().into_iter().next() {
            bail!("{role} (pid {pid}) exited during start-up: {status}");
        }
        Ok(())
    };

    let world_pid = guard.spawn(
        "world",
        &["world".into(), "--run-id".into(), run.to_string()],
    )?;
    let deadline = Instant::now() + STARTUP_TIMEOUT;
    while !serve(Duration::from_millis(50))? {
        fail_on_exit(&mut guard)?;
        if interrupted() {
            bail!("interrupted during start-up");
        }
        if Instant::now() > deadline {
            bail!("the world did not come up within {STARTUP_TIMEOUT:?}");
        }
    }
    if s.mission.is_some() {
        guard.spawn(
            "planner",
            &["planner".into(), "--run-id".into(), run.to_string()],
        )?;
    }
    let mut agent_pids = Vec::with_capacity(s.agents.len());
    for a in &s.agents {
        let mut args = vec![
            "agent".into(),
            "--run-id".into(),
            run.to_string(),
            "--id".into(),
            a.id.to_string(),
        ];
        args.extend(opts.agent_args.iter().cloned());
        agent_pids.push(guard.spawn(&format!("agent {}", a.id), &args)?);
    }

    let draw = opts.progress && std::io::stderr().is_terminal();
    let mut max_agent_rss_kib = 0;
    let mut last_rss_sample = Instant::now();
    let mut world_status = None;
    let mut sent_term = false;
    loop {
        serve(Duration::from_millis(50))?;
        while let Ok(Some(m)) = status.receive() {
            if draw {
                let p = m.payload();
                eprint!(
                    "\r  t = {:8.3} s of {:.1} s  ({:3.0} %)  ",
                    p.sim_time_s,
                    s.duration_s,
                    100.0 * p.tick as f64 / p.ticks_total.max(1) as f64
                );
            }
        }
        for (role, pid, st) in guard.reap() {
            if role == "world" {
                world_status = Some(st);
            } else if role == "planner" && !st.success() && world_status.is_none() {
                // Without its planner a mission cannot go on; the world would only wait.
                tracing::error!("{role} (pid {pid}) failed: {st}; stopping the run");
                guard.signal("world", libc::SIGTERM);
            } else if !st.success() {
                // A lost agent is the world's to handle: it removes the vehicle and the
                // neighbours drop the edge (reported as a fault in the summary).
                tracing::warn!("{role} (pid {pid}) ended with {st}");
            }
        }
        if world_status.is_some() {
            break;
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
            guard.signal("world", libc::SIGTERM);
            sent_term = true;
        }
    }
    if draw {
        eprintln!();
    }
    let grace = Instant::now() + AGENT_EXIT_GRACE;
    while !guard.children.is_empty() && Instant::now() < grace {
        for (role, pid, st) in guard.reap() {
            if !st.success() {
                tracing::warn!("{role} (pid {pid}) ended with {st}");
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let report_path = run.report_path();
    let world_status = world_status.ok_or_else(|| anyhow!("world status lost"))?;
    let mut report: RunReport = match std::fs::read(&report_path) {
        Ok(bytes) => postcard::from_bytes(&bytes)
            .with_context(|| format!("decoding {}", report_path.display()))?,
        Err(_) => bail!("the world (pid {world_pid}) ended with {world_status} and left no report"),
    };
    merge_agent_latency(&run, s, &mut report);
    let wall_time = started.elapsed();
    Ok(Launched {
        report,
        max_agent_rss_kib,
        agent_pids,
        world_pid,
        wall_time,
        run_id: run,
    })
}

/// Adds the agents' sense and neighbour histograms (left in the run directory as they
/// exited) to the world's report. An agent that died left none; its hops are simply missing.
fn merge_agent_latency(run: &RunId, s: &Scenario, report: &mut RunReport) {
    use vtolflock_common::latency::{AgentLatencyFile, HopRecorder};
    let (Ok(mut sense), Ok(mut neighbour)) = (HopRecorder::new(), HopRecorder::new()) else {
        return;
    };
    for a in &s.agents {
        let Ok(bytes) = std::fs::read(run.agent_latency_path(a.id)) else {
            continue;
        };
        let Ok(file) = postcard::from_bytes::<AgentLatencyFile>(&bytes) else {
            continue;
        };
        if let (Ok(s1), Ok(n1)) = (
            HopRecorder::from_bytes(&file.sense),
            HopRecorder::from_bytes(&file.neighbour),
        ) {
            sense.merge(&s1);
            neighbour.merge(&n1);
        }
    }
    if let Some(l) = &mut report.latency {
        l.sense = Some(sense.stats()).filter(|h| h.count > 0);
        l.neighbour = Some(neighbour.stats()).filter(|h| h.count > 0);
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
