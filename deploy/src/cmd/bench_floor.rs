//! The floors `bench lockstep` prints beside the framework: what a lockstep tick costs with
//! nothing of vtolflock in it.
//!
//! - **Hand-off**: two processes pass a turn back and forth through one futex word in a
//!   shared-memory file; each pass is a store, a `FUTEX_WAKE` and the other side's return
//!   from `FUTEX_WAIT`, i.e. one context switch. Pinned to one CPU, that is the cheapest
//!   possible wake-up of another process; across two CPUs, for reference. One-way figures are
//!   timestamp-based (the receiver's CLOCK_MONOTONIC minus the sender's stamp in the cell).
//! - **Skeletons**: the bench process plays the world and spawns N agent processes (hidden
//!   `bench skeleton-agent`, the same executable). Each tick the world publishes one
//!   [`SkeletonMsg`] to every agent and wakes it; every agent answers with one sample and wakes
//!   the world; the world blocks until all N answers are in. No law, no metrics, no
//!   membership: the naive design on raw iceoryx2, once per [`TransportKind`], waiting as the
//!   framework rows they stand beside: blocking ([`services::block_events`]: a socket
//!   `recv` for datagrams, a futex sleep for futexes, in 20 ms slices against iceoryx2's
//!   lost wake-up, as the framework's waits are bounded by their watchdog), or after the
//!   same adaptive poll
//!   ([`AdaptiveSpin`]). Two more are woken as the framework wakes its agents: in its chains
//!   ([`SkeletonWake::Chain`]), and in its gangs ([`SkeletonWake::Gang`]); a fifth is woken
//!   in gangs but passes the samples and answers through a shared-memory table in place of
//!   the ports ([`SkeletonWake::GangTable`], [`super::skeleton_table`]); `bench exchange`
//!   adds a ring of terms to the chain one ([`Exchange`]).
//!
//! Every run gets its own namespace (`RunId::fresh`); a guard kills its peers by pid if they
//! are still there, reaps them, restores this process's CPU affinity and removes the
//! namespace, on success, error and Ctrl-C alike. The world blocks without a timeout, so a
//! watchdog thread stands in for a timeout: when a peer exits early (checked with
//! `waitid(WNOWAIT)`, which leaves it to the guard to reap) it runs iceoryx2's dead-node
//! cleanup, whose `NotifierDead` event wakes the world; past the run's deadline it kills the
//! peers first. This is how a process with a futex listener routes around the missing
//! WaitSet: one blocking listener, and someone else's cleanup to wake it.

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::*;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use vtolflock_common::events::Signal;
use vtolflock_common::futex;
use vtolflock_common::gang::Gang;
use vtolflock_common::latency::{HopRecorder, HopStats};
use vtolflock_common::messages::{SKELETON_FLAG_STOP, SKELETON_READY, SkeletonMsg, monotonic_ns};
use vtolflock_common::role::Role;
use vtolflock_common::rt;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{
    self, EventPorts, Ipc, IpcFutex, PubSubPorts, TransportKind, TransportService, Woken, port_err,
};
use vtolflock_common::shm_map::{self, Creation, ShmMap};
use vtolflock_common::spin::{AdaptiveSpin, WaitPolls};
use vtolflock_common::wake::{Next, TransportParams, WakePlan, WakeStrategy, pin_to_cpu};

use super::skeleton_table::{Record, Table};

/// A floor stopped by SIGINT/SIGTERM: the whole benchmark stops, not just this row.
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a termination signal")
    }
}

impl std::error::Error for Interrupted {}

/// How long a peer may stay silent (or a skeleton take to start) before the bench gives up.
const PEER_TIMEOUT: Duration = Duration::from_secs(30);

/// The hidden peer of the hand-off floor.
#[derive(Debug, clap::Args)]
pub struct HandoffPeerArgs {
    #[arg(long)]
    pub run_id: String,
    #[arg(long, value_enum)]
    pub mechanism: Handoff,
    /// Pin the peer to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
}

/// How the hand-off floor passes the turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Handoff {
    /// A futex word in shared memory: a store and `FUTEX_WAKE`, the other side in
    /// `FUTEX_WAIT`. The cheapest wake-up of another process; what a semaphore event costs
    /// at the bottom.
    Futex,
    /// A pipe each way, 8 and 16 bytes: `write` and the other side's blocking `read`, as
    /// `perf bench sched pipe` measures.
    Pipe,
}

impl Handoff {
    pub const ALL: [Self; 2] = [Self::Futex, Self::Pipe];

    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Futex => "futex",
            Self::Pipe => "pipe",
        }
    }
}

/// A hidden agent of a skeleton.
#[derive(Debug, clap::Args)]
pub struct SkeletonAgentArgs {
    #[arg(long)]
    pub run_id: String,
    #[arg(long, value_name = "ipc|ipc-futex")]
    pub transport: TransportKind,
    #[arg(long)]
    pub id: u32,
    /// Agents in the skeleton (sizes the shared services).
    #[arg(long)]
    pub agents: usize,
    /// Poll up to this long before blocking, adaptively, as the framework does (µs).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Hand the tick on to this agent after answering (a chain member); without it, wake
    /// the world.
    #[arg(long)]
    pub next: Option<u32>,
    /// Pin to this CPU of the wake plan (as `wake::pin_to_cpu` counts them).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Sleep on this group's word of the run's gang segment, and count the answer in there
    /// (a gang member); without it, wait on the agent's listener.
    #[arg(long, conflicts_with = "next")]
    pub gang: Option<usize>,
    /// The group whose last answer of a tick polls for its next wake-up (`--tail-spin-us`):
    /// a gang's group, or 0 for a broadcast, counted in the run's gang segment.
    #[arg(long)]
    pub tail_group: Option<usize>,
    /// The last answer of its tail group polls up to this long before its next wait,
    /// adaptively, as a framework gang member does (`[transport] tail_spin_us`), µs.
    #[arg(long, default_value_t = 0, requires = "tail_group")]
    pub tail_spin_us: u64,
    /// Read the samples from, and write the answers into, the run's skeleton table instead
    /// of iceoryx2 ports (a gang member of a table skeleton; no terms).
    #[arg(long, requires = "gang")]
    pub table: bool,
    /// Also pass terms to and from the two ring neighbours each tick (`bench exchange`).
    #[arg(long, value_enum, default_value_t = Exchange::None)]
    pub exchange: Exchange,
}

/// How a skeleton's agents pass their terms round a ring, beside the world's sample and the
/// answer (`bench exchange`): each tick every agent reads its two ring neighbours' tick k−1
/// terms (a missing one fails the run, as in the framework) and leaves its own of tick k.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Exchange {
    /// No terms: the bare pattern.
    None,
    /// A publisher per agent and a subscriber per neighbour, drained each turn, as the
    /// framework's neighbour services.
    #[value(name = "pubsub")]
    #[serde(rename = "pubsub")]
    PubSub,
    /// A blackboard per agent with an entry per tick parity, written in place and read with
    /// iceoryx2's seqlock.
    Blackboard,
}

impl Exchange {
    pub const ALL: [Self; 3] = [Self::None, Self::PubSub, Self::Blackboard];

    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::PubSub => "pubsub",
            Self::Blackboard => "blackboard",
        }
    }
}

/// Agent `id`'s neighbours on a ring of `n` (none on its own, one on a ring of two).
#[must_use]
pub fn ring_neighbours(id: u32, n: usize) -> Vec<u32> {
    let n = u32::try_from(n).unwrap_or(u32::MAX);
    if n < 2 {
        return Vec::new();
    }
    let mut v = vec![(id + n - 1) % n, (id + 1) % n];
    v.dedup();
    v
}

/// Whom the skeleton's world wakes each tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SkeletonWake {
    /// Every agent, and every agent wakes the world: the naive design.
    Broadcast,
    /// The heads of the framework's wake-up chains (`WakePlan`, pinned as the framework
    /// pins them); each agent wakes its successor, the tails wake the world. The same
    /// pattern as the framework's, with none of its work.
    Chain,
    /// The framework's gangs (`vtolflock_common::gang`, pinned per group as it pins them):
    /// one futex word per CPU's group, bumped once per tick; every answer counts itself in,
    /// and only the last one wakes the world. The default on `ipc-futex`, with none of its
    /// work.
    Gang,
    /// The gangs, with the samples and answers in one shared-memory table instead of
    /// iceoryx2 ports ([`super::skeleton_table`]): a row per agent, written in place. The
    /// floor of a table transport.
    GangTable,
}

impl SkeletonWake {
    /// Whether the agents sleep on gang words.
    #[must_use]
    pub fn is_gang(self) -> bool {
        matches!(self, Self::Gang | Self::GangTable)
    }
}

/// Owns one floor's namespace, peers and this process's affinity (see the module doc).
struct FloorGuard {
    run: RunId,
    peers: Vec<Child>,
    affinity: Vec<usize>,
}

impl FloorGuard {
    fn new() -> Result<Self> {
        let run = RunId::fresh();
        run.create_dir()?;
        Ok(Self {
            run,
            peers: Vec::new(),
            affinity: rt::allowed_cpus().context("reading this process's CPUs")?,
        })
    }

    /// Starts `vtolflock bench <args>` as a peer: own process group (a terminal's Ctrl-C
    /// reaches only this process, which then stops the peers), killed if this process dies.
    fn spawn(&mut self, args: &[String]) -> Result<u32> {
        self.spawn_with(args, Stdio::null(), Stdio::null())
    }

    fn spawn_with(&mut self, args: &[String], stdin: Stdio, stdout: Stdio) -> Result<u32> {
        let exe = std::env::current_exe().context("locating the vtolflock executable")?;
        let mut cmd = Command::new(exe);
        cmd.arg("bench")
            .args(args)
            .stdin(stdin)
            .stdout(stdout)
            .process_group(0);
        // SAFETY: prctl is async-signal-safe and touches only the child's own state.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("spawning bench peer {args:?}"))?;
        let pid = child.id();
        self.peers.push(child);
        Ok(pid)
    }

    /// Fails if a peer has exited.
    fn check_peers(&mut self) -> Result<()> {
        for p in &mut self.peers {
            if let Some(st) = p.try_wait().ok().flatten() {
                bail!("bench peer (pid {}) exited early: {st}", p.id());
            }
        }
        Ok(())
    }

    /// Waits up to `limit` for every peer to exit on its own; fails on a failed one.
    fn wait_peers(&mut self, limit: Duration) -> Result<()> {
        let deadline = Instant::now() + limit;
        while let Some(p) = self.peers.last_mut() {
            match p.try_wait()? {
                Some(st) if st.success() => {
                    self.peers.pop();
                }
                Some(st) => bail!("bench peer (pid {}) ended with {st}", p.id()),
                None if Instant::now() > deadline => {
                    bail!("bench peer (pid {}) did not stop within {limit:?}", p.id())
                }
                None => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        Ok(())
    }
}

impl Drop for FloorGuard {
    fn drop(&mut self) {
        for p in &mut self.peers {
            if matches!(p.try_wait(), Ok(None)) {
                // Child::kill signals this child's own pid, not reusable before the reap.
                let _ = p.kill();
            }
            let _ = p.wait();
        }
        if let Err(e) = rt::set_affinity(&self.affinity) {
            tracing::warn!("cannot restore this process's CPUs: {e}");
        }
        let _ = self.run.remove_all();
        let left = self.run.leftovers();
        if !left.is_empty() {
            tracing::warn!("files of bench run {} remain: {left:?}", self.run);
        }
    }
}

// ---------------------------------------------------------------------------------------
// Hand-off floor
// ---------------------------------------------------------------------------------------

/// The shared cell of the hand-off: `turn` is the futex word. 1: the peer is up; then even
/// values are pings (the initiator's hand-off), odd ones pongs; [`STOP`] ends the peer.
#[repr(C)]
struct HandoffCell {
    turn: AtomicU32,
    _pad: u32,
    /// CLOCK_MONOTONIC of the last hand-off, ns.
    sent_ns: AtomicU64,
    /// The peer's one-way measurement of the last ping, ns.
    echo_ns: AtomicU64,
}

const STOP: u32 = u32::MAX;
const CELL_BYTES: usize = std::mem::size_of::<HandoffCell>();

/// A mapping of the cell, whose file is the run's (`/dev/shm/<prefix>handoff`), so the
/// namespace's removal takes it.
struct CellMap {
    map: ShmMap,
}

impl CellMap {
    /// Maps the cell file, creating it (0600, zeroed) when `create`.
    fn open(run: &RunId, create: bool) -> Result<Self> {
        let how = if create {
            Creation::New
        } else {
            Creation::Existing
        };
        let map = ShmMap::open(&shm_map::path(run, "handoff"), CELL_BYTES, how)
            .context("the hand-off cell")?;
        Ok(Self { map })
    }

    fn cell(&self) -> &HandoffCell {
        // SAFETY: the mapping is page-aligned, CELL_BYTES long, zero-initialised by the
        // file (a valid HandoffCell: all atomics), and lives as long as `self`.
        unsafe { &*self.map.as_ptr().cast::<HandoffCell>() }
    }
}

/// Waits until `word` is no longer `value`; `alive` is asked between sleeps.
fn wait_change(word: &AtomicU32, value: u32, mut alive: impl FnMut() -> Result<()>) -> Result<u32> {
    let started = Instant::now();
    loop {
        let now = word.load(Ordering::Acquire);
        if now != value {
            return Ok(now);
        }
        futex::wait(word, value, Duration::from_millis(100));
        if word.load(Ordering::Acquire) == value {
            alive()?;
            if started.elapsed() > PEER_TIMEOUT {
                bail!("no hand-off within {PEER_TIMEOUT:?}");
            }
        }
    }
}

/// Kills `pid` if `progress` stands still for `limit` before `done`; polled every 50 ms.
fn kill_if_stalled(pid: u32, progress: &AtomicU64, done: &AtomicBool, limit: Duration) {
    let (mut seen, mut since) = (progress.load(Ordering::Relaxed), Instant::now());
    while !done.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(50));
        let now = progress.load(Ordering::Relaxed);
        if now != seen {
            (seen, since) = (now, Instant::now());
        } else if since.elapsed() > limit {
            tracing::error!("the hand-off peer (pid {pid}) is silent for {limit:?}: killed");
            // SAFETY: the pid of this process's unreaped child (the guard reaps it).
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            return;
        }
    }
}

/// The hand-off floor by `mechanism` with this process on `cpus[0]` and the peer on
/// `cpus[1]`: one-way stats over `samples` round trips (two one-way samples each) after
/// `warmup`.
///
/// # Errors
/// Set-up failures, pinning, or a peer that exits or goes silent.
pub fn handoff(
    mechanism: Handoff,
    cpus: [usize; 2],
    warmup: u64,
    samples: u64,
) -> Result<HopStats> {
    let mut guard = FloorGuard::new()?;
    // Only for its signal handling: with iceoryx2's SIGINT/SIGTERM handler installed, Ctrl-C
    // ends the loop below through `interrupted` (and the guard cleans up) instead of killing
    // this process past its guard.
    let node = services::node::<Ipc>(&guard.run, Role::Tool("bench-handoff"))?;
    let interrupted = || -> Result<()> {
        if node.wait(Duration::ZERO).is_err() {
            return Err(anyhow::Error::new(Interrupted).context("hand-off floor"));
        }
        Ok(())
    };
    interrupted()?;
    let mut one_way = HopRecorder::new()?;
    let mut record = |round: u64, echo_ns: u64, sent_ns: u64, t1: u64| {
        if round >= warmup {
            one_way.record_since(0, echo_ns.max(1));
            one_way.record_since(sent_ns, t1);
        }
    };
    let peer_args = |run: &RunId| -> Vec<String> {
        vec![
            "handoff-peer".into(),
            "--run-id".into(),
            run.to_string(),
            "--mechanism".into(),
            mechanism.as_str().into(),
            "--cpu".into(),
            cpus[1].to_string(),
        ]
    };
    match mechanism {
        Handoff::Futex => {
            let map = CellMap::open(&guard.run, true)?;
            let cell = map.cell();
            let args = peer_args(&guard.run);
            guard.spawn(&args)?;
            wait_change(&cell.turn, 0, || {
                interrupted()?;
                guard.check_peers()
            })?;
            rt::set_affinity(&[cpus[0]]).with_context(|| format!("pinning to CPU {}", cpus[0]))?;
            let mut turn = 1;
            for round in 0..warmup + samples {
                if round % 1024 == 0 {
                    interrupted()?;
                }
                cell.sent_ns.store(monotonic_ns(), Ordering::Relaxed);
                cell.turn.store(turn + 1, Ordering::Release);
                futex::wake_one(&cell.turn);
                turn = wait_change(&cell.turn, turn + 1, || {
                    interrupted()?;
                    guard.check_peers()
                })?;
                let t1 = monotonic_ns();
                record(
                    round,
                    cell.echo_ns.load(Ordering::Relaxed),
                    cell.sent_ns.load(Ordering::Relaxed),
                    t1,
                );
            }
            cell.turn.store(STOP, Ordering::Release);
            futex::wake_one(&cell.turn);
        }
        Handoff::Pipe => {
            use std::io::{Read, Write};
            let (to_peer_r, mut to_peer) = std::io::pipe().context("creating a pipe")?;
            let (mut from_peer, from_peer_w) = std::io::pipe().context("creating a pipe")?;
            let args = peer_args(&guard.run);
            let peer = guard.spawn_with(&args, to_peer_r.into(), from_peer_w.into())?;
            // A pipe read has no timeout: a peer silent for PEER_TIMEOUT is killed, which
            // ends the read (EOF) instead of leaving the bench blocked.
            let progress = AtomicU64::new(0);
            let done = AtomicBool::new(false);
            std::thread::scope(|scope| -> Result<()> {
                scope.spawn(|| kill_if_stalled(peer, &progress, &done, PEER_TIMEOUT));
                let result = (|| -> Result<()> {
                    let mut pong = [0u8; 16];
                    // The peer's first answer: it is up (and pinned).
                    from_peer
                        .read_exact(&mut pong)
                        .context("waiting for the pipe peer")?;
                    rt::set_affinity(&[cpus[0]])
                        .with_context(|| format!("pinning to CPU {}", cpus[0]))?;
                    for round in 0..warmup + samples {
                        if round % 1024 == 0 {
                            interrupted()?;
                        }
                        progress.store(round + 1, Ordering::Relaxed);
                        to_peer
                            .write_all(&monotonic_ns().to_ne_bytes())
                            .context("writing a ping")?;
                        from_peer
                            .read_exact(&mut pong)
                            .context("reading a pong (did the peer die, or go silent?)")?;
                        let t1 = monotonic_ns();
                        let word = |i: usize| {
                            let mut w = [0u8; 8];
                            w.copy_from_slice(&pong[i * 8..i * 8 + 8]);
                            u64::from_ne_bytes(w)
                        };
                        record(round, word(0), word(1), t1);
                    }
                    Ok(())
                })();
                done.store(true, Ordering::Release);
                result
            })?;
            // EOF ends the peer.
            drop(to_peer);
        }
    }
    guard.wait_peers(Duration::from_secs(5))?;
    Ok(one_way.stats())
}

/// `vtolflock bench handoff-peer`: answers every hand-off until STOP (futex) or EOF (pipe).
///
/// # Errors
/// Set-up failures, or a silent initiator.
pub fn handoff_peer(args: HandoffPeerArgs) -> Result<u8> {
    let run = RunId::parse(&args.run_id)?;
    if let Some(cpu) = args.cpu {
        rt::set_affinity(&[cpu]).with_context(|| format!("pinning the peer to CPU {cpu}"))?;
    }
    if args.mechanism == Handoff::Pipe {
        use std::io::{Read, Write};
        let (mut input, mut output) = (std::io::stdin().lock(), std::io::stdout().lock());
        let mut ping = [0u8; 8];
        let mut pong = [0u8; 16];
        output
            .write_all(&pong)
            .context("announcing the pipe peer")?;
        output.flush()?;
        loop {
            match input.read_exact(&mut ping) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(0),
                Err(e) => return Err(e).context("reading a ping"),
            }
            let now = monotonic_ns();
            let echo = now.saturating_sub(u64::from_ne_bytes(ping));
            pong[..8].copy_from_slice(&echo.to_ne_bytes());
            pong[8..].copy_from_slice(&now.to_ne_bytes());
            output.write_all(&pong).context("writing a pong")?;
            output.flush()?;
        }
    }
    let map = CellMap::open(&run, false)?;
    let cell = map.cell();
    cell.turn.store(1, Ordering::Release);
    futex::wake_one(&cell.turn);
    let mut seen = 1;
    loop {
        let turn = wait_change(&cell.turn, seen, || Ok(()))?;
        if turn == STOP {
            return Ok(0);
        }
        let now = monotonic_ns();
        let sent = cell.sent_ns.load(Ordering::Relaxed);
        cell.echo_ns
            .store(now.saturating_sub(sent), Ordering::Relaxed);
        cell.sent_ns.store(now, Ordering::Relaxed);
        seen = turn + 1;
        cell.turn.store(seen, Ordering::Release);
        futex::wake_one(&cell.turn);
    }
}

// ---------------------------------------------------------------------------------------
// Bare lockstep skeletons
// ---------------------------------------------------------------------------------------

/// One skeleton run's timed part.
#[derive(Debug, Clone, Copy)]
pub struct SkeletonRun {
    pub wall: Duration,
    /// CPU time per tick of the world (this thread), µs.
    pub world_cpu_us_per_tick: f64,
    /// Mean over the agents (their `/proc/PID/schedstat`), µs; `None` if one vanished.
    pub agent_cpu_us_per_tick: Option<f64>,
}

/// One skeleton's set-up: its service type's wake-ups, who is woken, how waits poll.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SkeletonShape {
    pub kind: TransportKind,
    pub wake: SkeletonWake,
    pub exchange: Exchange,
    /// Every wait polls up to this long first (adaptively, [`AdaptiveSpin`]) as the
    /// framework's do; zero: blocking waits.
    pub spin: Duration,
    /// A tick's last answer of each group (a gang's group, or the whole broadcast) polls
    /// up to this long before its next wait, as the framework's gangs do
    /// (`[transport] tail_spin_us`); zero: it waits as the others. Not in chains, as not in
    /// the framework's: a chain's last answer is its tail, whose next wake-up comes last in
    /// the next tick, so its poll would stand in the way of its whole chain (at N = 100
    /// the chain skeleton ran 1 350 ticks/s with it against 1 552 without).
    pub tail_spin: Duration,
}

/// Each agent's tail group (its gang's group, or 0 in a broadcast) and each group's agents.
fn tail_groups(plan: Option<&WakePlan>, n: usize) -> (Vec<usize>, Vec<u32>) {
    let group_of: Vec<usize> = (0..n)
        .map(|i| plan.and_then(|p| p.gang_of(i)).unwrap_or(0))
        .collect();
    let groups = group_of.iter().max().map_or(0, |&g| g + 1);
    let mut members = vec![0; groups];
    for &g in &group_of {
        members[g] += 1;
    }
    (group_of, members)
}

/// Runs the skeleton `shape` once with `n` agents: the wall time of `ticks` ticks after
/// `warmup` untimed ones (start-up excluded).
///
/// # Errors
/// Set-up failures, a peer that dies, an answer out of order, or an interruption.
pub fn skeleton(shape: SkeletonShape, n: usize, ticks: u64, warmup: u64) -> Result<SkeletonRun> {
    match shape.kind {
        TransportKind::Ipc => skeleton_world::<Ipc>(shape, n, ticks, warmup),
        TransportKind::IpcFutex => skeleton_world::<IpcFutex>(shape, n, ticks, warmup),
    }
}

/// The framework's wake plan for `n` agents in chains or gangs, as `shape` waits; `None`
/// for a broadcast.
fn wake_plan(shape: SkeletonShape, n: usize) -> Option<WakePlan> {
    let wake = match shape.wake {
        SkeletonWake::Broadcast => return None,
        SkeletonWake::Chain => WakeStrategy::Chain,
        SkeletonWake::Gang | SkeletonWake::GangTable => WakeStrategy::Gang,
    };
    let params = TransportParams {
        kind: shape.kind,
        wake,
        spin_us: Some(u64::try_from(shape.spin.as_micros()).unwrap_or(u64::MAX)),
        ..TransportParams::default()
    };
    Some(WakePlan::new(n, &params.resolved(n)))
}

fn skeleton_world<S: TransportService>(
    shape: SkeletonShape,
    n: usize,
    ticks: u64,
    warmup: u64,
) -> Result<SkeletonRun> {
    let spin = shape.spin;
    let n32 = u32::try_from(n).map_err(|_| anyhow!("{n} skeleton agents are too many"))?;
    let mut guard = FloorGuard::new()?;
    if shape.wake.is_gang() && S::KIND != TransportKind::IpcFutex {
        bail!(
            "a gang skeleton sleeps on futex words: it runs on ipc-futex, not {}",
            S::KIND
        );
    }
    let plan = wake_plan(shape, n);
    let node = services::node::<S>(&guard.run, Role::World)?;
    // Made before the agents start, inside the run's namespace (the guard removes it). A
    // skeleton that is no gang uses it only to count each group's answers for the tail poll.
    let tail = !shape.tail_spin.is_zero() && shape.wake != SkeletonWake::Chain;
    let segment = match shape.wake.is_gang() || tail {
        true => Some(Gang::open(&guard.run).context("opening the gang segment")?),
        false => None,
    };
    let gang = segment.as_ref().filter(|_| shape.wake.is_gang());
    let (tail_group_of, tail_members) = tail_groups(plan.as_ref(), n);
    let table = match shape.wake {
        SkeletonWake::GangTable => {
            if shape.exchange != Exchange::None {
                bail!(
                    "a table skeleton passes no terms (--exchange none), not {}",
                    shape.exchange.as_str()
                );
            }
            Some(Table::open(&guard.run, n).context("opening the skeleton's table")?)
        }
        _ => None,
    };
    // Installs iceoryx2's SIGINT/SIGTERM handler, so that Ctrl-C ends the blocking waits. The
    // call also consumes a termination request already pending (iceoryx2 resets it when
    // asked), so it must not be ignored.
    if node.wait(Duration::ZERO).is_err() {
        return Err(anyhow::Error::new(Interrupted).context("skeleton set-up"));
    }
    // A blackboard's entries are fixed by its creator: made here, before any agent opens it,
    // and kept until the agents are gone.
    let mut boards = Vec::new();
    if shape.exchange == Exchange::Blackboard {
        for id in 0..n32 {
            boards.push(services::create_skeleton_board(
                &node,
                id,
                SkeletonMsg {
                    tick: SKELETON_READY,
                    agent_id: id,
                    flags: 0,
                    state: [0.0; 6],
                },
            )?);
        }
    }
    let answers = services::skeleton_answer(&node, n)?.subscriber()?;
    let listener = services::skeleton_world_wake(&node, n)?.listener()?;
    for id in 0..n32 {
        let mut args: Vec<String> = vec![
            "skeleton-agent".into(),
            "--run-id".into(),
            guard.run.to_string(),
            "--transport".into(),
            S::KIND.to_string(),
            "--id".into(),
            id.to_string(),
            "--agents".into(),
            n.to_string(),
            "--spin-us".into(),
            spin.as_micros().to_string(),
            "--exchange".into(),
            shape.exchange.as_str().into(),
        ];
        if tail {
            args.extend([
                "--tail-group".into(),
                tail_group_of[id as usize].to_string(),
                "--tail-spin-us".into(),
                shape.tail_spin.as_micros().to_string(),
            ]);
        }
        if let Some(plan) = &plan {
            if let Some(g) = plan.gang_of(id as usize) {
                args.extend(["--gang".into(), g.to_string()]);
                if table.is_some() {
                    args.push("--table".into());
                }
            } else if let Next::Agent(j) = plan.next(id as usize) {
                args.extend(["--next".into(), j.to_string()]);
            }
            if let Some(cpu) = plan.cpu_of_agent(id as usize) {
                args.extend(["--cpu".into(), cpu.to_string()]);
            }
        }
        guard.spawn(&args)?;
    }
    // After the spawns: children inherit this process's CPU set, and each chain member pins
    // itself inside it.
    if let Some(cpu) = plan.as_ref().and_then(WakePlan::world_cpu) {
        pin_to_cpu(cpu).with_context(|| format!("pinning the skeleton's world to CPU {cpu}"))?;
    }
    // Start-up: every agent's READY answer (timed waits: start-up is not measured).
    let mut ready = vec![false; n];
    let started = Instant::now();
    while ready.iter().any(|r| !r) {
        services::wait_events(
            &listener,
            |_| {},
            Duration::from_millis(20),
            "skeleton world wake",
        )?;
        while let Some(a) = answers
            .receive()
            .map_err(|e| port_err("skeleton answer")(&e))?
        {
            let m = a.payload();
            match ready.get_mut(m.agent_id as usize) {
                Some(r) if m.tick == SKELETON_READY => *r = true,
                _ => bail!("skeleton start-up: unexpected answer {m:?}"),
            }
        }
        guard.check_peers()?;
        if node.wait(Duration::ZERO).is_err() {
            return Err(anyhow::Error::new(Interrupted).context("skeleton start-up"));
        }
        if started.elapsed() > PEER_TIMEOUT {
            bail!(
                "{} of {n} skeleton agents not up within {PEER_TIMEOUT:?}",
                ready.iter().filter(|r| !**r).count()
            );
        }
    }
    let mut senses = Vec::with_capacity(n);
    let mut wakes = Vec::with_capacity(n);
    for id in 0..n32 {
        senses.push(services::skeleton_sense(&node, id)?.publisher()?);
        wakes.push(services::skeleton_agent_wake(&node, id)?.notifier()?);
    }
    for p in &senses {
        use iceoryx2::port::update_connections::UpdateConnections;
        p.update_connections()
            .map_err(|e| anyhow!("connecting a skeleton sense publisher: {e:?}"))?;
    }

    let pids: Vec<i32> = guard.peers.iter().map(|c| c.id() as i32).collect();
    // Only against a hang: a tick of N agents takes well under N ms even on a loaded machine.
    let deadline =
        Duration::from_secs(60) + Duration::from_millis(ticks + warmup).saturating_mul(10 + n32);
    let watchdog = Watchdog::start::<S>(guard.run.clone(), n, pids.clone(), deadline)?;
    // CPU time of every process at the start of the timed part (all waiting then, so
    // their accounts are exact) and at its end.
    let agent_cpu_ns = || -> Option<u64> {
        pids.iter()
            .map(|&p| vtolflock_common::cpu::main_thread_cpu_ns(p as u32))
            .sum()
    };
    let mut at_start = (0, None);
    // Gang: every group, other CPUs' first as the framework's world goes; no listener.
    let mut groups: Vec<(usize, bool)> = match &plan {
        Some(p) if gang.is_some() => (0..n)
            .filter_map(|i| p.gang_of(i))
            .map(|g| (g, p.gang_relays(g)))
            .collect(),
        _ => Vec::new(),
    };
    groups.sort_unstable_by(|a, b| b.cmp(a));
    groups.dedup();
    let relaying: Vec<bool> = match &plan {
        Some(p) if gang.is_some() => (0..n)
            .map(|i| p.gang_of(i).is_some_and(|g| p.gang_relays(g)))
            .collect(),
        _ => Vec::new(),
    };
    let woken_first: Vec<usize> = match &plan {
        _ if gang.is_some() => Vec::new(),
        Some(p) => p.heads(),
        None => (0..n).collect(),
    };
    let ports = WorldPorts {
        node: &node,
        listener: &listener,
        answers: &answers,
        senses: &senses,
        wakes: &wakes,
        woken_first: &woken_first,
        tails: segment
            .as_ref()
            .filter(|_| tail)
            .map(|s| (s, tail_members.as_slice())),
        gang: gang.map(|segment| SkeletonGang {
            segment,
            groups: &groups,
            relaying: &relaying,
        }),
        table: table.as_ref(),
    };
    let averted_before = vtolflock_common::transport::strandings_averted();
    let result = tick_loop(&ports, ticks, warmup, spin, &mut || {
        at_start = (vtolflock_common::cpu::thread_cpu_ns(), agent_cpu_ns());
    });
    let world_cpu_ns = vtolflock_common::cpu::thread_cpu_ns().saturating_sub(at_start.0);
    let agents_cpu_ns = at_start
        .1
        .zip(agent_cpu_ns())
        .map(|(from, to)| to.saturating_sub(from));
    let averted = vtolflock_common::transport::strandings_averted() - averted_before;
    if averted > 0 {
        tracing::info!(
            averted,
            "skeleton N = {n}: waits that found iceoryx2's lost wake-up and did not sleep through it"
        );
    }
    let peer_died = watchdog.stop();
    let wall = match (result, peer_died) {
        (Ok(wall), None) => wall,
        (Ok(_), Some(why)) | (Err(_), Some(why)) => bail!("skeleton: {why}"),
        (Err(e), None) => return Err(e),
    };
    let stop = SkeletonMsg {
        tick: warmup + ticks,
        agent_id: 0,
        flags: SKELETON_FLAG_STOP,
        state: [0.0; 6],
    };
    for (i, (p, w)) in senses.iter().zip(&wakes).enumerate() {
        if let Some(t) = &table {
            t.put_sense(i, &table_record(&stop));
            continue;
        }
        p.send_copy(stop)
            .map_err(|e| port_err("skeleton sense")(&e))?;
        w.notify_with_custom_event_id(Signal::Tick.id())
            .map_err(|e| port_err("skeleton agent wake")(&e))?;
    }
    if let Some(sg) = ports.gang {
        sg.groups
            .iter()
            .for_each(|&(group, _)| sg.segment.wake(group));
    }
    // The measurement is done; exiting is not part of it. Hundreds of agents leaving at once
    // each clean up after the others (iceoryx2 removes dead nodes on node drop), which takes
    // seconds on a loaded machine: wait generously, then let the guard kill the rest.
    let limit = Duration::from_secs(10) + Duration::from_millis(200) * n32;
    if let Err(e) = guard.wait_peers(limit) {
        tracing::warn!("skeleton N = {n}, {}: {e:#}; the rest are killed", S::KIND);
    }
    let per_tick_us = |ns: u64| ns as f64 / ticks.max(1) as f64 / 1e3;
    Ok(SkeletonRun {
        wall,
        world_cpu_us_per_tick: per_tick_us(world_cpu_ns),
        agent_cpu_us_per_tick: agents_cpu_ns.map(|ns| per_tick_us(ns) / n.max(1) as f64),
    })
}

type Publisher<S> = iceoryx2::port::publisher::Publisher<S, SkeletonMsg, ()>;
type Subscriber<S> = iceoryx2::port::subscriber::Subscriber<S, SkeletonMsg, ()>;

/// The skeleton world's ports.
struct WorldPorts<'a, S: TransportService> {
    node: &'a Node<S>,
    listener: &'a iceoryx2::port::listener::Listener<S>,
    answers: &'a Subscriber<S>,
    senses: &'a [Publisher<S>],
    wakes: &'a [iceoryx2::port::notifier::Notifier<S>],
    /// The agents the world wakes each tick: all of them, or the chains' heads (none for
    /// gangs).
    woken_first: &'a [usize],
    gang: Option<SkeletonGang<'a>>,
    /// With a tail poll: the segment that counts the answers, and each tail group's agents.
    tails: Option<(&'a Gang, &'a [u32])>,
    /// A table skeleton's table: the samples and answers go through it, not the ports.
    table: Option<&'a Table>,
}

/// A skeleton message as a table line holds it.
fn table_record(m: &SkeletonMsg) -> Record {
    Record {
        tick: m.tick,
        flags: u64::from(m.flags),
        values: m.state,
    }
}

/// A gang skeleton's world side.
#[derive(Clone, Copy)]
struct SkeletonGang<'a> {
    segment: &'a Gang,
    /// The groups to bump each tick, in order, with whether a member passes the wake-up on
    /// ([`vtolflock_common::wake::WakePlan::gang_relays`]).
    groups: &'a [(usize, bool)],
    /// Per agent: whether its group's wake-up is passed on.
    relaying: &'a [bool],
}

/// The timed part: per tick one sample to each agent and a wake-up to each of
/// `woken_first`, then block until all answers are in. Returns the wall time of the `ticks`
/// ticks after `warmup`; `at_start` runs just before they start.
fn tick_loop<S: TransportService>(
    ports: &WorldPorts<'_, S>,
    ticks: u64,
    warmup: u64,
    spin: Duration,
    at_start: &mut dyn FnMut(),
) -> Result<Duration> {
    let mut adaptive = AdaptiveSpin::new(spin);
    let WorldPorts {
        node,
        listener,
        answers,
        senses,
        wakes,
        woken_first,
        gang,
        tails,
        table,
    } = *ports;
    let n = senses.len();
    // Gang: the count of answers before the answers were last read ([`Gang::expect`]).
    let mut arrivals_before_read = gang.map_or(0, |sg| sg.segment.arrivals());
    let mut t0 = Instant::now();
    for k in 0..warmup + ticks {
        if k == warmup {
            at_start();
            t0 = Instant::now();
        }
        // A signal that lands outside the blocking wait does not interrupt it: look now and
        // then (one syscall per 1024 ticks).
        if k % 1024 == 0 && node.wait(Duration::ZERO).is_err() {
            return Err(anyhow::Error::new(Interrupted).context(format!("skeleton tick {k}")));
        }
        let publish = |i: usize| -> Result<()> {
            let mut state = [0.0; 6];
            state[0] = k as f64;
            if let Some(t) = table {
                t.put_sense(
                    i,
                    &Record {
                        tick: k,
                        flags: 0,
                        values: state,
                    },
                );
                return Ok(());
            }
            senses[i]
                .loan_uninit()
                .map_err(|e| port_err("skeleton sense")(&e))?
                .write_payload(SkeletonMsg {
                    tick: k,
                    agent_id: i as u32,
                    flags: 0,
                    state,
                })
                .send()
                .map_err(|e| port_err("skeleton sense")(&e))?;
            Ok(())
        };
        // Before any wake-up: which answer will be each group's last.
        if let Some((segment, members)) = tails {
            for (g, &m) in members.iter().enumerate() {
                segment.due(g, m);
            }
        }
        match gang {
            // As the framework's world goes (`vtolflock_world::wake_order`): the samples of
            // the groups on other CPUs and their wake-ups first, then the world's own CPU's.
            Some(SkeletonGang {
                segment: g,
                groups,
                relaying,
            }) => {
                for first in [true, false] {
                    for i in (0..n).filter(|&i| relaying[i] == first) {
                        publish(i)?;
                    }
                    for &(group, relays) in groups.iter().filter(|(_, r)| *r == first) {
                        if relays {
                            g.wake_one_to_relay(group);
                        } else {
                            g.wake(group);
                        }
                    }
                }
            }
            // All samples first, as the framework's world does: a chain member must find
            // its sample when its predecessor wakes it.
            None => {
                for i in 0..n {
                    publish(i)?;
                }
            }
        }
        for &i in woken_first {
            let woken = wakes[i]
                .notify_with_custom_event_id(Signal::Tick.id())
                .map_err(|e| port_err("skeleton agent wake")(&e))?;
            if woken == 0 {
                bail!("tick {k}: agent {i}'s wake-up reached no listener (file descriptors out?)");
            }
        }
        let mut got = 0;
        while got < n {
            // Gang: the last answer wakes the world; if all are in already, nobody will.
            let all_in = gang.is_some_and(|sg| sg.segment.expect(arrivals_before_read, n - got));
            if !all_in {
                let mut dead = false;
                let budget = adaptive.budget(k);
                let (woken, caught) = services::spin_then_block(
                    listener,
                    |e| dead |= Signal::from(e.id) == Signal::NotifierDead,
                    budget,
                    "skeleton world wake",
                )?;
                adaptive.record(budget, caught);
                if dead {
                    bail!("tick {k}: an agent died");
                }
                if woken == Woken::Signal && node.wait(Duration::ZERO).is_err() {
                    return Err(
                        anyhow::Error::new(Interrupted).context(format!("skeleton tick {k}"))
                    );
                }
            }
            if let Some(sg) = gang {
                arrivals_before_read = sg.segment.arrivals();
            }
            if let Some(t) = table {
                // Every row is read again until all are in: the count says how many, not who.
                got = 0;
                for i in 0..n {
                    match t.answer_tick(i) {
                        Some(a) if a == k => got += 1,
                        Some(a) if a + 1 == k => {}
                        None if k == 0 => {}
                        other => bail!("tick {k}: table answer of tick {other:?} from agent {i}"),
                    }
                }
                continue;
            }
            while let Some(a) = answers
                .receive()
                .map_err(|e| port_err("skeleton answer")(&e))?
            {
                if a.payload().tick != k {
                    bail!(
                        "tick {k}: answer of tick {} from agent {}",
                        a.payload().tick,
                        a.payload().agent_id
                    );
                }
                got += 1;
            }
        }
    }
    Ok(t0.elapsed())
}

/// The skeleton world's stand-in for a timeout (see the module doc).
struct Watchdog {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Option<String>>>,
}

impl Watchdog {
    fn start<S: TransportService>(
        run: RunId,
        n: usize,
        pids: Vec<i32>,
        deadline: Duration,
    ) -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let (up_tx, up_rx) = std::sync::mpsc::channel::<Result<()>>();
        let thread = std::thread::spawn(move || {
            // SIGINT/SIGTERM must reach the main thread, whose blocking wait they end.
            // SAFETY: a set built with sigemptyset/sigaddset, applied to this thread only.
            unsafe {
                let mut set = std::mem::zeroed::<libc::sigset_t>();
                libc::sigemptyset(&mut set);
                libc::sigaddset(&mut set, libc::SIGINT);
                libc::sigaddset(&mut set, libc::SIGTERM);
                libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            }
            let ports = services::node::<S>(&run, Role::Tool("bench-watchdog"))
                .map_err(anyhow::Error::from)
                .and_then(|node| {
                    let wake = services::skeleton_world_wake(&node, n)?.notifier()?;
                    Ok((node, wake))
                });
            // Without its ports the watchdog could not end a hung tick: the run must not start.
            let (node, wake) = match ports {
                Ok(p) => {
                    let _ = up_tx.send(Ok(()));
                    p
                }
                Err(e) => {
                    let _ = up_tx.send(Err(e));
                    return None;
                }
            };
            let started = Instant::now();
            let mut why = None;
            let mut exited = false;
            let mut told = 0u32;
            while !flag.load(Ordering::Acquire) {
                if why.is_none() && started.elapsed() > deadline {
                    why = Some(format!("no progress within {deadline:?}; peers killed"));
                    for &p in &pids {
                        // SAFETY: pids of this process's unreaped children.
                        unsafe { libc::kill(p, libc::SIGKILL) };
                    }
                }
                if !exited && let Some(pid) = exited_child() {
                    exited = true;
                    why.get_or_insert_with(|| format!("agent process {pid} exited during the run"));
                    let _ = node.try_cleanup_dead_nodes();
                }
                // Told again every 200 ms until the world stops the watchdog: a world that
                // missed the notice would block for good (a bench once hung so, its agents
                // gone, the notice sent once and never seen).
                if exited && told.is_multiple_of(10) {
                    let _ = wake.notify_with_custom_event_id(Signal::NotifierDead.id());
                }
                told += u32::from(exited);
                std::thread::sleep(Duration::from_millis(20));
            }
            why
        });
        let watchdog = Self {
            stop,
            thread: Some(thread),
        };
        match up_rx.recv() {
            Ok(Ok(())) => Ok(watchdog),
            Ok(Err(e)) => Err(e.context("starting the skeleton's watchdog")),
            Err(_) => bail!("the skeleton's watchdog thread ended during its set-up"),
        }
    }

    /// Stops the watchdog; what it saw go wrong, if anything.
    fn stop(mut self) -> Option<String> {
        self.stop.store(true, Ordering::Release);
        self.thread.take().and_then(|t| t.join().ok().flatten())
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The pid of a child of this process that has exited, left unreaped (`WNOWAIT`).
fn exited_child() -> Option<i32> {
    // SAFETY: a zeroed siginfo_t is valid output space for waitid.
    let mut info = unsafe { std::mem::zeroed::<libc::siginfo_t>() };
    // SAFETY: waitid with a valid out-pointer; WNOWAIT leaves the child waitable.
    let r = unsafe {
        libc::waitid(
            libc::P_ALL,
            0,
            &mut info,
            libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
        )
    };
    // SAFETY: si_pid is valid to read after a successful waitid on Linux (0: no child).
    let pid = unsafe { info.si_pid() };
    (r == 0 && pid != 0).then_some(pid)
}

/// `vtolflock bench skeleton-agent`: answers every tick until STOP.
///
/// # Errors
/// Set-up failures or port errors.
pub fn skeleton_agent(args: SkeletonAgentArgs) -> Result<u8> {
    let run = RunId::parse(&args.run_id)?;
    match args.transport {
        TransportKind::Ipc => agent_loop::<Ipc>(&run, &args),
        TransportKind::IpcFutex => agent_loop::<IpcFutex>(&run, &args),
    }
}

/// A skeleton agent's side of `bench exchange`'s ring (see [`Exchange`]).
enum Terms<S: TransportService> {
    None,
    PubSub {
        own: Publisher<S>,
        neighbours: Vec<Subscriber<S>>,
        /// The last tick seen from each neighbour per tick parity.
        seen: Vec<[u64; 2]>,
    },
    Blackboard {
        // The ports the entry handles came from, held for the whole run.
        _writer: iceoryx2::port::writer::Writer<S, u32>,
        _readers: Vec<iceoryx2::port::reader::Reader<S, u32>>,
        own: [iceoryx2::port::writer::EntryHandleMut<S, u32, SkeletonMsg>; 2],
        neighbours: Vec<[iceoryx2::port::reader::EntryHandle<S, u32, SkeletonMsg>; 2]>,
    },
}

impl<S: TransportService> Terms<S> {
    fn open(node: &Node<S>, id: u32, agents: usize, exchange: Exchange) -> Result<Self> {
        let ring = ring_neighbours(id, agents);
        Ok(match exchange {
            Exchange::None => Self::None,
            Exchange::PubSub => Self::PubSub {
                own: services::skeleton_terms(node, id)?.publisher()?,
                neighbours: ring
                    .iter()
                    .map(|&j| services::skeleton_terms(node, j)?.subscriber())
                    .collect::<Result<_, _>>()?,
                seen: vec![[SKELETON_READY; 2]; ring.len()],
            },
            Exchange::Blackboard => {
                let writer = services::open_skeleton_board(node, id)?
                    .writer_builder()
                    .create()
                    .map_err(|e| port_err("skeleton board")(&e))?;
                let [even, odd] = services::SKELETON_BOARD_KEYS.map(|k| {
                    writer
                        .entry::<SkeletonMsg>(&k)
                        .map_err(|e| port_err("skeleton board")(&e))
                });
                let own = [even?, odd?];
                let mut readers = Vec::with_capacity(ring.len());
                let mut neighbours = Vec::with_capacity(ring.len());
                for &j in &ring {
                    let reader = services::open_skeleton_board(node, j)?
                        .reader_builder()
                        .create()
                        .map_err(|e| port_err("skeleton board")(&e))?;
                    let [even, odd] = services::SKELETON_BOARD_KEYS.map(|k| {
                        reader
                            .entry::<SkeletonMsg>(&k)
                            .map_err(|e| port_err("skeleton board")(&e))
                    });
                    neighbours.push([even?, odd?]);
                    readers.push(reader);
                }
                Self::Blackboard {
                    _writer: writer,
                    _readers: readers,
                    own,
                    neighbours,
                }
            }
        })
    }

    /// Tick `m.tick`'s turn: the neighbours' terms of the tick before (an error if one is
    /// missing), then this agent's own.
    fn exchange(&mut self, m: &SkeletonMsg) -> Result<()> {
        let k = m.tick;
        let parity = |t: u64| (t % 2) as usize;
        let missing = |slot: usize, got: u64| {
            anyhow!(
                "skeleton agent {}, tick {k}: terms of tick {} from neighbour slot {slot}, not of tick {}",
                m.agent_id,
                got,
                k.wrapping_sub(1)
            )
        };
        match self {
            Self::None => {}
            Self::PubSub {
                own,
                neighbours,
                seen,
            } => {
                for (slot, sub) in neighbours.iter().enumerate() {
                    while let Some(s) = sub.receive().map_err(|e| port_err("skeleton terms")(&e))? {
                        let t = s.payload().tick;
                        seen[slot][parity(t)] = t;
                    }
                    if k > 0 && seen[slot][parity(k - 1)] != k - 1 {
                        return Err(missing(slot, seen[slot][parity(k - 1)]));
                    }
                }
                own.loan_uninit()
                    .map_err(|e| port_err("skeleton terms")(&e))?
                    .write_payload(*m)
                    .send()
                    .map_err(|e| port_err("skeleton terms")(&e))?;
            }
            Self::Blackboard {
                own, neighbours, ..
            } => {
                if k > 0 {
                    for (slot, entries) in neighbours.iter().enumerate() {
                        let t = entries[parity(k - 1)].get().tick;
                        if t != k - 1 {
                            return Err(missing(slot, t));
                        }
                    }
                }
                own[parity(k)].update_with_copy(*m);
            }
        }
        Ok(())
    }
}

/// A gang member's longest sleep between looks for a termination request.
const GANG_WAIT: Duration = Duration::from_secs(1);

/// A skeleton agent's answer counted in its tail group, if it has one (in the counting-only
/// segment, or in its gang's): whether it was the group's last of the tick.
fn tail_answer(
    counting: Option<&Gang>,
    gang: Option<&(Gang, usize, u32)>,
    group: Option<usize>,
) -> bool {
    let segment = counting.or(gang.map(|(g, _, _)| g));
    matches!((segment, group), (Some(s), Some(g)) if s.answer(g))
}

fn agent_loop<S: TransportService>(run: &RunId, args: &SkeletonAgentArgs) -> Result<u8> {
    let (id, agents) = (args.id, args.agents);
    if let Some(cpu) = args.cpu {
        pin_to_cpu(cpu).with_context(|| format!("pinning skeleton agent {id} to CPU {cpu}"))?;
    }
    let mut polls = WaitPolls::new(
        Duration::from_micros(args.spin_us),
        Duration::from_micros(args.tail_spin_us),
    );
    let mut next_tick = 0;
    let node = services::node::<S>(run, Role::Agent(id))?;
    // Installs the signal handler; a termination request already pending ends the agent.
    if node.wait(Duration::ZERO).is_err() {
        return Ok(0);
    }
    let sense = services::skeleton_sense(&node, id)?.subscriber()?;
    let listener = services::skeleton_agent_wake(&node, id)?.listener()?;
    let answer = services::skeleton_answer(&node, agents)?.publisher()?;
    let world = services::skeleton_world_wake(&node, agents)?.notifier()?;
    if args.table && args.exchange != Exchange::None {
        bail!(
            "agent {id}: a table skeleton passes no terms (--exchange none), not {}",
            args.exchange.as_str()
        );
    }
    let table = if args.table {
        Some(Table::open(run, agents).with_context(|| format!("agent {id}: the skeleton table"))?)
    } else {
        None
    };
    let mut terms = Terms::open(&node, id, agents, args.exchange)?;
    let successor = match args.next {
        Some(j) => Some(services::skeleton_agent_wake(&node, j)?.notifier()?),
        None => None,
    };
    // Gang: the segment, the group, and its word as last seen (read before READY, so that
    // no bump of the world's is missed).
    let mut gang = match args.gang {
        Some(group) => {
            let g = Gang::open(run).with_context(|| format!("agent {id}: the gang segment"))?;
            let word = g.seq(group);
            Some((g, group, word))
        }
        None => None,
    };
    answer
        .send_copy(SkeletonMsg {
            tick: SKELETON_READY,
            agent_id: id,
            flags: 0,
            state: [0.0; 6],
        })
        .map_err(|e| port_err("skeleton answer")(&e))?;
    world
        .notify_with_custom_event_id(Signal::Ready.id())
        .map_err(|e| port_err("skeleton world wake")(&e))?;
    // With a tail poll: the segment that counts answers (a gang member's own mapping, so
    // that the count touches no page the framework's agent does not), and whether this
    // agent's last answer was its group's last of the tick.
    let counting = match args.tail_group {
        Some(_) if args.tail_spin_us > 0 && gang.is_none() => {
            Some(Gang::open(run).with_context(|| format!("agent {id}: the gang segment"))?)
        }
        _ => None,
    };
    let tail_group = args.tail_group.filter(|_| args.tail_spin_us > 0);
    let mut last_of_group = false;
    // A tick is run only for a wake-up given for it, as the framework's agents do: a chain
    // member may find its next sample before its predecessor has handed that tick on, and
    // answering it early would wake the world with a tick still running.
    let mut tokens = 0;
    loop {
        let tail = std::mem::take(&mut last_of_group);
        let budget = polls.budget(next_tick, tail);
        let (woken, caught) = match &mut gang {
            // Each bump of the group's word is a turn; the timeout only lets a termination
            // request be seen (a signal also ends the sleep).
            Some((g, group, word)) => {
                let (now, caught) = g.await_change(*group, *word, budget, GANG_WAIT);
                if now != *word {
                    g.relay(*group, now);
                }
                tokens += u64::from(now.wrapping_sub(*word));
                let woken = if now == *word {
                    Woken::Signal
                } else {
                    Woken::Events(1)
                };
                *word = now;
                (woken, caught)
            }
            None => services::spin_then_block(
                &listener,
                |e| {
                    if Signal::from(e.id) == Signal::Tick {
                        tokens += e.count;
                    }
                },
                budget,
                "skeleton agent wake",
            )?,
        };
        polls.record(tail, budget, caught);
        if woken == Woken::Signal && node.wait(Duration::ZERO).is_err() {
            return Ok(0);
        }
        if let (Some(t), Some((g, _, _))) = (&table, &gang) {
            tokens = 0;
            // A bump with no new sample in the row is a turn dropped, as with the ports.
            let Some(m) = t.sense(id as usize).filter(|m| m.tick >= next_tick) else {
                continue;
            };
            if m.flags & u64::from(SKELETON_FLAG_STOP) != 0 {
                return Ok(0);
            }
            next_tick = m.tick + 1;
            t.put_answer(id as usize, &m);
            last_of_group = tail_answer(counting.as_ref(), gang.as_ref(), tail_group);
            // Counted in; only the answer the world waits for wakes it.
            if g.arrive()
                && world
                    .notify_with_custom_event_id(Signal::Command.id())
                    .map_err(|e| port_err("skeleton world wake")(&e))?
                    == 0
            {
                bail!(
                    "agent {id}, tick {}: its wake-up reached no listener",
                    m.tick
                );
            }
            continue;
        }
        while tokens > 0
            && let Some(s) = sense
                .receive()
                .map_err(|e| port_err("skeleton sense")(&e))?
        {
            tokens -= 1;
            let m = *s.payload();
            if m.flags & SKELETON_FLAG_STOP != 0 {
                return Ok(0);
            }
            next_tick = m.tick + 1;
            terms.exchange(&SkeletonMsg { agent_id: id, ..m })?;
            answer
                .loan_uninit()
                .map_err(|e| port_err("skeleton answer")(&e))?
                .write_payload(SkeletonMsg { agent_id: id, ..m })
                .send()
                .map_err(|e| port_err("skeleton answer")(&e))?;
            last_of_group = tail_answer(counting.as_ref(), gang.as_ref(), tail_group);
            let woken = match (&successor, &gang) {
                (Some(s), _) => s
                    .notify_with_custom_event_id(Signal::Tick.id())
                    .map_err(|e| port_err("skeleton agent wake")(&e))?,
                // Counted in; only the answer the world waits for wakes it.
                (None, Some((g, _, _))) if !g.arrive() => 1,
                (None, _) => world
                    .notify_with_custom_event_id(Signal::Command.id())
                    .map_err(|e| port_err("skeleton world wake")(&e))?,
            };
            if woken == 0 {
                bail!(
                    "agent {id}, tick {}: its wake-up reached no listener",
                    m.tick
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_neighbours_are_the_two_beside_and_none_twice() {
        assert!(ring_neighbours(0, 1).is_empty());
        assert_eq!(ring_neighbours(0, 2), vec![1]);
        assert_eq!(ring_neighbours(1, 2), vec![0]);
        assert_eq!(ring_neighbours(0, 5), vec![4, 1]);
        assert_eq!(ring_neighbours(4, 5), vec![3, 0]);
    }

    /// On a ring of two, agent 1 leaves out its terms of tick 2: agent 0's tick 3 fails on
    /// both exchanges, and every turn before it passes.
    #[test]
    fn a_missing_tick_of_terms_fails_the_turn_on_both_exchanges() {
        let run = RunId::fresh();
        run.create_dir().expect("run dir");
        let result = (|| -> Result<Vec<String>> {
            let node = services::node::<IpcFutex>(&run, Role::Tool("exchange-test"))?;
            let mut errors = Vec::new();
            for exchange in [Exchange::PubSub, Exchange::Blackboard] {
                let sample = |tick: u64, agent_id: u32| SkeletonMsg {
                    tick,
                    agent_id,
                    flags: 0,
                    state: [tick as f64; 6],
                };
                let _boards: Vec<_> = if exchange == Exchange::Blackboard {
                    (0..2)
                        .map(|id| {
                            services::create_skeleton_board(&node, id, sample(SKELETON_READY, id))
                        })
                        .collect::<Result<_, _>>()?
                } else {
                    Vec::new()
                };
                let mut a = Terms::open(&node, 0, 2, exchange)?;
                let mut b = Terms::open(&node, 1, 2, exchange)?;
                for k in 0..2 {
                    a.exchange(&sample(k, 0))?;
                    b.exchange(&sample(k, 1))?;
                }
                a.exchange(&sample(2, 0))?;
                let Err(e) = a.exchange(&sample(3, 0)) else {
                    bail!("{exchange:?}: tick 3 ran without its neighbour's tick 2");
                };
                errors.push(e.to_string());
            }
            Ok(errors)
        })();
        let _ = run.remove_all();
        let errors = result.expect("iceoryx2 set-up");
        assert_eq!(errors.len(), 2);
        for e in errors {
            assert!(e.contains("tick 3") && e.contains("not of tick 2"), "{e}");
        }
        assert!(run.leftovers().is_empty());
    }
}
