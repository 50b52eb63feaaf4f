//! Shared by the process tests: run the real binary in a private run base, with a timeout,
//! and check that nothing of the run is left behind.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_vtolflock");

/// A private `VTOLFLOCK_RUN_BASE`, named by pid and counter; removed on drop.
pub struct Sandbox {
    root: PathBuf,
    /// The run base the launcher uses.
    pub base: PathBuf,
    /// Scratch files of the test (scenarios, summaries).
    pub files: PathBuf,
}

impl Sandbox {
    pub fn new(tag: &str) -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        // Short: iceoryx2's unix socket paths inside the run base are limited to 107 bytes.
        let _ = tag;
        let root = PathBuf::from(format!(
            "/tmp/vt{:x}.{:x}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let (base, files) = (root.join("r"), root.join("f"));
        std::fs::create_dir_all(&base).expect("sandbox dir");
        std::fs::create_dir_all(&files).expect("sandbox dir");
        Self { root, base, files }
    }

    pub fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(BIN);
        c.args(args)
            .env("VTOLFLOCK_RUN_BASE", &self.base)
            // What a child keeps in a temporary directory goes with the sandbox, even when
            // the test kills it before it can clean up (`chaos`'s trial files).
            .env("TMPDIR", &self.files)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        c
    }

    /// Runs to completion or kills the process after `timeout` (and fails the test).
    pub fn run(&self, args: &[&str], timeout: Duration) -> Output {
        let child = self.command(args).spawn().expect("spawn vtolflock");
        wait_with_timeout(child, timeout)
    }

    /// Nothing of any run may remain in the base directory.
    pub fn assert_empty(&self) {
        let left: Vec<_> = std::fs::read_dir(&self.base)
            .map(|d| d.flatten().map(|e| e.path()).collect())
            .unwrap_or_default();
        assert!(left.is_empty(), "run directories left behind: {left:?}");
    }
}

impl Drop for Sandbox {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

/// Runs `child` to its end, reading its stdout and stderr as they come (a child that writes
/// more than a pipe holds must not stall on it); after `timeout` it is killed and the test
/// fails with its stderr and what each of its processes was doing (see [`process_tree`]).
pub fn wait_with_timeout(mut child: Child, timeout: Duration) -> Output {
    let drain = |pipe: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut buf);
            }
            buf
        })
    };
    let stdout = drain(child.stdout.take().map(|p| Box::new(p) as _));
    let stderr = drain(child.stderr.take().map(|p| Box::new(p) as _));
    let deadline = Instant::now() + timeout;
    let (status, tree) = loop {
        if let Some(st) = child.try_wait().expect("try_wait") {
            break (st, None);
        }
        if Instant::now() > deadline {
            let tree = process_tree(child.id());
            let pids = descendants(child.id());
            let _ = child.kill();
            let status = child.wait().expect("wait");
            remove_runs_of(&pids);
            break (status, Some(tree));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = Output {
        status,
        stdout: stdout.join().unwrap_or_default(),
        stderr: stderr.join().unwrap_or_default(),
    };
    if let Some(tree) = tree {
        panic!(
            "vtolflock did not finish within {timeout:?}; its processes then:\n{tree}stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

/// `pid` and its live descendants.
pub fn descendants(pid: u32) -> Vec<u32> {
    let mut all = vec![pid];
    let mut i = 0;
    while i < all.len() {
        all.extend(children_of(all[i]));
        i += 1;
    }
    all
}

/// A run killed at its test's timeout cannot clean up after itself, and the stale-run sweep
/// of a later launcher may never come on this machine: once `pids` (a killed process and its
/// descendants, which die with it) are gone, removes what runs they launched left in
/// `/dev/shm`. Their run directories go with the test's sandbox.
pub fn remove_runs_of(pids: &[u32]) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while pids.iter().any(|&p| is_our_process(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    for &pid in pids {
        for run in vtolflock_common::run::runs_launched_by(pid) {
            let _ = run.remove_all();
        }
    }
}

/// `pid` and its descendants, a line each, with every thread's state, kernel wait channel and
/// system call (`/proc/<pid>/task/<tid>/{stat,wchan,syscall}`): where a hung run waits.
pub fn process_tree(pid: u32) -> String {
    let mut out = String::new();
    let mut todo = vec![(pid, 0usize)];
    while let Some((p, depth)) = todo.pop() {
        let mut args = cmdline(p).join(" ");
        args.truncate(160);
        out.push_str(&format!("{:indent$}{p} {args}\n", "", indent = 2 * depth));
        let tasks = std::fs::read_dir(format!("/proc/{p}/task"))
            .map(|d| d.flatten().map(|e| e.file_name()).collect::<Vec<_>>())
            .unwrap_or_default();
        for tid in tasks {
            let tid = tid.to_string_lossy();
            let read = |f: &str| {
                std::fs::read_to_string(format!("/proc/{p}/task/{tid}/{f}")).unwrap_or_default()
            };
            let stat = read("stat");
            let state = stat
                .rsplit(')')
                .next()
                .and_then(|r| r.split_whitespace().next())
                .unwrap_or("?")
                .to_string();
            let syscall = read("syscall");
            let syscall = syscall.split_whitespace().next().unwrap_or("?");
            out.push_str(&format!(
                "{:indent$}  thread {tid}: state {state}, wchan {}, syscall {syscall}\n",
                "",
                read("wchan").trim(),
                indent = 2 * depth
            ));
        }
        todo.extend(children_of(p).into_iter().map(|c| (c, depth + 1)));
    }
    out
}

/// `/dev/shm` files of a run id.
pub fn shm_leftovers(run_id: &str) -> Vec<PathBuf> {
    shm_files_starting(&format!("vtf_{run_id}_"))
}

/// `/dev/shm` files whose names start with `prefix` (`vtf_p<pid>t`: every run a process
/// launched).
pub fn shm_files_starting(prefix: &str) -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// True while `pid` names a live (non-zombie) process running our binary.
pub fn is_our_process(pid: u32) -> bool {
    let exe = std::fs::read_link(format!("/proc/{pid}/exe"));
    let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let zombie = state
        .rsplit(')')
        .next()
        .is_some_and(|rest| rest.trim_start().starts_with('Z'));
    exe.is_ok_and(|p| p == Path::new(BIN) || p.file_name() == Path::new(BIN).file_name()) && !zombie
}

/// The summary of a child that must have succeeded (its stderr shown if it did not).
pub fn success_json(out: Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}; stderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    json(&out)
}

/// The causes of a summary's `faults` (or `planner_faults`), in order.
pub fn causes(events: &serde_json::Value) -> Vec<String> {
    events
        .as_array()
        .expect("an array of events")
        .iter()
        .map(|e| e["cause"].as_str().expect("cause").to_string())
        .collect()
}

/// A summary's `faults` as (agent id, cause, tick), in order.
pub fn fault_events(summary: &serde_json::Value) -> Vec<(u64, String, u64)> {
    summary["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .map(|f| {
            (
                f["agent_id"].as_u64().expect("id"),
                f["cause"].as_str().expect("cause").to_string(),
                f["tick"].as_u64().expect("tick"),
            )
        })
        .collect()
}

pub fn json(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not JSON ({e}); stdout:\n{}\nstderr:\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// Asserts that a finished process run left nothing: no shm, no run dir, no processes.
pub fn assert_clean(sandbox: &Sandbox, summary: &serde_json::Value) {
    let run_id = summary["run_id"].as_str().expect("run_id");
    assert!(
        shm_leftovers(run_id).is_empty(),
        "shm left: {:?}",
        shm_leftovers(run_id)
    );
    sandbox.assert_empty();
    let mut pids: Vec<u32> = summary["agent_pids"]
        .as_array()
        .expect("pids")
        .iter()
        .map(|p| p.as_u64().expect("pid") as u32)
        .collect();
    pids.push(summary["world_pid"].as_u64().expect("world pid") as u32);
    for pid in pids {
        assert!(!is_our_process(pid), "process {pid} is still running");
    }
}

/// The embedded paper scenario with one text substitution, written into the sandbox.
pub fn paper_variant(sandbox: &Sandbox, name: &str, from: &str, to: &str) -> PathBuf {
    let text = Command::new(BIN)
        .args(["scenario", "show"])
        .output()
        .expect("scenario show")
        .stdout;
    let text = String::from_utf8(text).expect("utf8");
    assert!(text.contains(from), "{from:?} not in the paper scenario");
    let path = sandbox.files.join(format!("{name}.toml"));
    std::fs::write(&path, text.replacen(from, to, 1)).expect("write scenario");
    path
}

/// Live children of `parent` (from /proc).
pub fn children_of(parent: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let Some(rest) = stat.rsplit(')').next() else {
            continue;
        };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        if fields.get(1).and_then(|p| p.parse::<u32>().ok()) == Some(parent)
            && fields.first() != Some(&"Z")
        {
            out.push(pid);
        }
    }
    out
}

pub fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .unwrap_or_default()
        .split(|b| *b == 0)
        .map(|s| String::from_utf8_lossy(s).into_owned())
        .collect()
}

/// The children of `launcher` for which `pick` holds on their arguments, once there are
/// `count` of them (fails the test after 20 s).
pub fn wait_for_children(
    launcher: u32,
    count: usize,
    pick: impl Fn(&[String]) -> bool,
) -> Vec<u32> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let found: Vec<u32> = children_of(launcher)
            .into_iter()
            .filter(|&p| pick(&cmdline(p)))
            .collect();
        if found.len() >= count {
            return found;
        }
        assert!(
            Instant::now() < deadline,
            "only {} of {count} expected processes appeared",
            found.len()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether the arguments are those of the given role (`world`, `agent`, `planner`).
pub fn is_role(args: &[String], role: &str) -> bool {
    args.get(1).is_some_and(|a| a == role)
}

/// Whether the arguments are those of agent `id`.
pub fn is_agent(args: &[String], id: u32) -> bool {
    is_role(args, "agent")
        && args
            .windows(2)
            .any(|w| w[0] == "--id" && w[1] == id.to_string())
}

/// Waits until process `pid` has been scheduled `slices` times (the third field of
/// `/proc/<pid>/schedstat`): an agent runs at least once per tick, so this means the run is
/// ticking (start-up alone takes far fewer).
pub fn wait_until_ticking(pid: u32, slices: u64) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let n = std::fs::read_to_string(format!("/proc/{pid}/schedstat"))
            .ok()
            .and_then(|t| {
                t.split_whitespace()
                    .nth(2)
                    .and_then(|v| v.parse::<u64>().ok())
            })
            .unwrap_or(0);
        if n >= slices {
            return;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "process {pid} did not start ticking ({n} time slices)"
        );
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

/// A run in progress whose stderr is read as it comes, so that a test can act at a point of
/// the run the launcher logs ("start-up done ... ticking") instead of after a guessed sleep.
pub struct LiveRun {
    pub child: Child,
    stderr: std::sync::Arc<std::sync::Mutex<String>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Sandbox {
    /// Starts `vtolflock args` with info logs (the launcher's progress lines) on stderr.
    pub fn start(&self, args: &[&str]) -> LiveRun {
        let mut child = self
            .command(args)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .spawn()
            .expect("spawn vtolflock");
        let pipe = child.stderr.take().expect("stderr piped");
        let stderr = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let sink = stderr.clone();
        let reader = std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(pipe).lines().map_while(Result::ok) {
                let mut s = sink
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                s.push_str(&line);
                s.push('\n');
            }
        });
        LiveRun {
            child,
            stderr,
            reader: Some(reader),
        }
    }
}

/// What the launcher logs once every process is ready and tick 0 has begun.
pub const TICKING: &str = "ticking";

impl LiveRun {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn stderr(&self) -> String {
        self.stderr
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    /// Waits until stderr contains `text` (fails the test after `timeout`, or if the run ends
    /// first).
    pub fn wait_for(&mut self, text: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            if self.stderr().contains(text) {
                return;
            }
            let ended = self.child.try_wait().expect("try_wait").is_some();
            assert!(
                !ended && Instant::now() < deadline,
                "{text:?} never appeared on stderr (run ended: {ended}); stderr:\n{}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits for the end (killing the run after `timeout` and failing the test); stdout and
    /// the whole stderr.
    pub fn finish(mut self, timeout: Duration) -> Output {
        let deadline = Instant::now() + timeout;
        let timed_out = loop {
            if self.child.try_wait().expect("try_wait").is_some() {
                break false;
            }
            if Instant::now() > deadline {
                eprintln!(
                    "its processes at the timeout:\n{}",
                    process_tree(self.child.id())
                );
                let _ = self.child.kill();
                break true;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut out = self.child.wait_with_output().expect("output");
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        out.stderr = self
            .stderr
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
            .into_bytes();
        assert!(
            !timed_out,
            "vtolflock did not finish within {timeout:?}; stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }
}

/// One process, named by pid and start time (field 22 of `/proc/<pid>/stat`, clock ticks
/// since boot), so a pid the kernel hands to a new process later is not taken for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcessId {
    pub pid: u32,
    pub start: u64,
}

/// The identity of live process `pid` (`None` if there is no such process).
pub fn process_id(pid: u32) -> Option<ProcessId> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit(')').next()?;
    // Fields after the command: state is field 3, start time field 22.
    let start = rest.split_whitespace().nth(19)?.parse().ok()?;
    Some(ProcessId { pid, start })
}

/// The identities of `pids`, taken now, while they run (fails the test if one is gone).
pub fn process_ids(pids: &[u32]) -> Vec<ProcessId> {
    pids.iter()
        .map(|&p| process_id(p).unwrap_or_else(|| panic!("process {p} is not running")))
        .collect()
}

/// Asserts that every one of `procs` is gone from `/proc` (not running, not a zombie): a
/// reaped process has no entry, and a reused pid has another start time. Allows 2 s for
/// an orphan's zombie to be reaped by init.
pub fn assert_gone(procs: &[ProcessId]) {
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        let left: Vec<ProcessId> = procs
            .iter()
            .copied()
            .filter(|p| process_id(p.pid) == Some(*p))
            .collect();
        if left.is_empty() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "processes still in /proc: {:?}",
            left.iter()
                .map(|p| (p.pid, cmdline(p.pid)))
                .collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The paper scenario with every agent starting on its formation slot, r_d(0) + p_i, with
/// `from` replaced by `to`. For tests that take an agent out and let it back in at a wall
/// time they do not control: from the paper's start a rejoin inside the violent first 2.5 s
/// can diverge (13 of 539 scripted restarts of agent 2 at 0.2–4 s did, docs/reliability.md).
pub fn paper_in_formation(sandbox: &Sandbox, name: &str, from: &str, to: &str) -> PathBuf {
    let path = paper_variant(sandbox, name, from, to);
    let mut text = std::fs::read_to_string(&path).expect("read scenario");
    for (start, slot) in [
        ("[2.0, 4.0]", "[3.8244, 8.382]"),
        ("[4.0, 0.0]", "[3.098, 10.618]"),
        ("[-2.0, 2.0]", "[6.1756, 8.382]"),
        ("[0.0, 4.0]", "[5.0, 12.0]"),
        ("[-4.0, -2.0]", "[6.9021, 10.618]"),
    ] {
        let line = format!("position = {start}");
        assert!(text.contains(&line), "{line:?} not in the paper scenario");
        text = text.replacen(&line, &format!("position = {slot}"), 1);
    }
    std::fs::write(&path, text).expect("write scenario");
    path
}

/// Asserts `got` is within `rel` (relative) of `want`.
pub fn assert_near(what: &str, got: f64, want: f64, rel: f64) {
    assert!(
        (got - want).abs() <= rel * want.abs(),
        "{what}: {got:e}, want {want:e} ± {:.0} %",
        rel * 100.0
    );
}

/// The paper scenario at 1 kHz as the law gives it (tick-average filter sampling; lockstep
/// processes and `vtolflock sim` are bit-identical): formation error at 20 s, m.
pub const PAPER_FORMATION_AT_20_S: f64 = 9.267e-8;
/// … and centroid error at 20 s, m (the zero-order hold's first-order error).
pub const PAPER_CENTROID_AT_20_S: f64 = 5.345e-4;
/// Lockstep is deterministic: the margin only has to absorb a change of summation order,
/// while a dropped term of the law moves these figures by orders of magnitude.
pub const LOCKSTEP_MARGIN: f64 = 0.05;

/// Every counter of a lockstep run without faults is zero; in particular no tick ran on a
/// neighbour's older values.
pub fn assert_no_counters(summary: &serde_json::Value) {
    let c = &summary["counters"];
    for k in [
        "dropped_non_finite",
        "ignored_strangers",
        "link_dropped",
        "link_delayed",
        "rejoin_requests",
        "stale_neighbour_ticks",
        "clamped_commands",
    ] {
        assert_eq!(c[k], 0, "counters.{k}: {c}");
    }
}

/// Records, while it runs, every process below `root` (children, grandchildren, …), by
/// identity: a check after the run cannot find them any more, because an exited parent's
/// children are reparented (to init) and no longer below it.
pub struct DescendantWatch {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<ProcessId>>>,
}

impl DescendantWatch {
    pub fn start(root: u32) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut seen: Vec<ProcessId> = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                let mut frontier = vec![root];
                while let Some(p) = frontier.pop() {
                    for c in children_of(p) {
                        if let Some(id) = process_id(c)
                            && !seen.contains(&id)
                        {
                            seen.push(id);
                        }
                        frontier.push(c);
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            seen
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops watching; every process seen below the root.
    pub fn finish(mut self) -> Vec<ProcessId> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .map(|t| t.join().expect("watch thread"))
            .unwrap_or_default()
    }
}

/// For a test process that made itself a child subreaper (PR_SET_CHILD_SUBREAPER) and has
/// reaped its own children: reaps the orphans that have exited, and asserts none is left
/// running (after a 2 s grace for processes on their way out).
pub fn assert_no_orphans() {
    let me = std::process::id();
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        // SAFETY: waitpid on any child without blocking; only reparented orphans are left.
        while unsafe { libc::waitpid(-1, std::ptr::null_mut(), libc::WNOHANG) } > 0 {}
        let left = children_of(me);
        if left.is_empty() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "orphans left running: {:?}",
            left.iter().map(|&p| (p, cmdline(p))).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
