//! `bench latency`: the framework's per-hop latency beside raw two-process ping-pongs on the
//! same machine, in the same run.
//!
//! Framework: lockstep runs of a hovering flock on a ring (as `bench scale`), the hops from the
//! run's HDR histograms (send stamps on every payload, CLOCK_MONOTONIC). Each N runs twice,
//! once per wait strategy: blocking waits (`spin_us = 0`), and spinning up to 50 µs (yielding)
//! before blocking, the default up to 64 agents. Each is compared with the baseline that waits
//! the same way: blocking with the blocking ones, spinning with the busy-poll one.
//!
//! Baselines: this process and a hidden peer (`vtolflock bench latency-peer`, the same
//! executable) bounce a 24-byte `#[repr(C)]` [`Ping`] back and forth:
//! - `iceoryx2-event`: publish + notify; the other side blocks on its listener;
//! - `iceoryx2-poll`: publish only; the other side spins on `receive()`, calling `sched_yield`
//!   between polls as the framework's own spin does (two spinners that never yield would
//!   trade whole scheduler slices, milliseconds, when they share a CPU);
//! - `unix-datagram`: `send` on a connected `UnixDatagram`; the other side blocks in `recv`.
//!
//! One-way latency is timestamp-based, like the framework's: each message carries its send
//! stamp and the receiver records `now − send`; the peer returns its measurement of the ping
//! in the pong, so every round trip gives two one-way samples. RTT/2 is recorded beside it as
//! a cross-check. Each baseline runs unpinned (as the framework does for N ≤ 16), with both
//! processes on one CPU, and across two CPUs.
//!
//! Every baseline gets its own run namespace (`RunId::fresh`); a guard kills the peer (by pid)
//! if it is still there, reaps it and removes the namespace, on success and on error alike.

use super::bench::TransportInfo;
use crate::Format;
use crate::launcher::{LaunchOptions, launch};
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use vtolflock_common::latency::{HopRecorder, HopStats};
use vtolflock_common::messages::monotonic_ns;
use vtolflock_common::role::Role;
use vtolflock_common::rt;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{self, Ipc, port_err};

/// Arguments of `bench latency`.
#[derive(Debug, clap::Args)]
pub struct LatencyArgs {
    /// Flock sizes of the framework's lockstep runs (1 kHz, ring graph, hovering).
    #[arg(long, value_delimiter = ',', default_values_t = [1, 5, 20])]
    pub agents: Vec<usize>,
    /// Ticks of each framework run.
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    /// Round trips recorded per baseline and placement (two one-way samples each).
    #[arg(long, default_value_t = 20_000)]
    pub samples: u64,
    /// Round trips before recording starts (page faults, caches, wake-up paths).
    #[arg(long, default_value_t = 2_000)]
    pub warmup: u64,
    /// Also write the figures as JSON to this file (the shape in the command's help).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
}

/// The hidden peer of a baseline: answers every ping until told to stop.
#[derive(Debug, clap::Args)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// The baseline's namespace (iceoryx2 prefix and root; the sockets' directory).
    #[arg(long)]
    pub run_id: String,
    /// Pin the peer to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
}

/// How a side of a measurement waits for the next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Wait {
    /// Blocks in the kernel at once (listener wait, `recv`).
    Blocking,
    /// Polls (yielding between polls), for up to the framework's spin budget or for ever.
    Spinning,
}

impl Wait {
    fn label(self) -> &'static str {
        match self {
            Self::Blocking => "blocking",
            Self::Spinning => "spinning",
        }
    }
}

/// The framework's spin budget in the spinning runs, µs (the default up to 64 agents).
const FRAMEWORK_SPIN_US: u64 = 50;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// Publish + notify; blocking listener.
    Iceoryx2Event,
    /// Publish; the other side spins on `receive()` (yielding between polls).
    Iceoryx2Poll,
    /// A connected Unix datagram socket; blocking `recv`.
    UnixDatagram,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Self::Iceoryx2Event => "iceoryx2 publish + event, blocking",
            Self::Iceoryx2Poll => "iceoryx2 publish, busy-poll",
            Self::UnixDatagram => "Unix datagram socket",
        }
    }

    fn arg(self) -> &'static str {
        match self {
            Self::Iceoryx2Event => "iceoryx2-event",
            Self::Iceoryx2Poll => "iceoryx2-poll",
            Self::UnixDatagram => "unix-datagram",
        }
    }

    fn wait(self) -> Wait {
        match self {
            Self::Iceoryx2Poll => Wait::Spinning,
            Self::Iceoryx2Event | Self::UnixDatagram => Wait::Blocking,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Placement {
    /// Both processes wherever the scheduler puts them.
    Unpinned,
    /// Both on one CPU.
    SameCpu,
    /// One on each of two CPUs.
    AcrossCpus,
}

impl Placement {
    fn label(self) -> &'static str {
        match self {
            Self::Unpinned => "unpinned",
            Self::SameCpu => "same CPU",
            Self::AcrossCpus => "across CPUs",
        }
    }
}

/// The baselines' message. `echo_ns` is the answering side's one-way measurement of the
/// ping it answers, ns (0 in a ping).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::bench::Ping")]
#[repr(C)]
pub struct Ping {
    pub seq: u64,
    /// CLOCK_MONOTONIC at send, ns.
    pub send_ns: u64,
    pub echo_ns: u64,
}

/// `seq` of the peer's first message: its ports are up.
const READY: u64 = u64::MAX - 1;
/// `seq` that ends the peer.
const STOP: u64 = u64::MAX;
const PING_BYTES: usize = std::mem::size_of::<Ping>();

impl Ping {
    fn to_bytes(self) -> [u8; PING_BYTES] {
        let mut b = [0; PING_BYTES];
        b[..8].copy_from_slice(&self.seq.to_ne_bytes());
        b[8..16].copy_from_slice(&self.send_ns.to_ne_bytes());
        b[16..].copy_from_slice(&self.echo_ns.to_ne_bytes());
        b
    }

    fn from_bytes(b: &[u8]) -> Option<Self> {
        let word = |i: usize| {
            b.get(i * 8..i * 8 + 8)
                .and_then(|w| w.try_into().ok())
                .map(u64::from_ne_bytes)
        };
        Some(Self {
            seq: word(0)?,
            send_ns: word(1)?,
            echo_ns: word(2)?,
        })
    }
}

// The baselines are outside the vtolflock protocol (no tick, no agent), so their services
// are named here rather than in `common::services`; each lives only in its own namespace.
const PING_SERVICE: &str = "vtolflock/bench/ping";
const PONG_SERVICE: &str = "vtolflock/bench/pong";
const PING_WAKE: &str = "vtolflock/bench/ping/wake";
const PONG_WAKE: &str = "vtolflock/bench/pong/wake";
/// How long either side waits for the other before giving up.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Debug, Serialize)]
struct Hops {
    sense: Option<HopStats>,
    neighbour: Option<HopStats>,
    command: Option<HopStats>,
    tick: Option<HopStats>,
}

#[derive(Debug, Serialize)]
struct FrameworkRow {
    agents: usize,
    /// `blocking` (spin_us = 0) or `spinning` (spin_us = 50, then block).
    wait: Wait,
    #[serde(flatten)]
    transport: TransportInfo,
    ticks: u64,
    hops: Hops,
}

#[derive(Debug, Serialize)]
struct BaselineRow {
    transport: Transport,
    /// `blocking` (event, socket) or `spinning` (busy-poll).
    wait: Wait,
    placement: Placement,
    /// (this process, the peer), when pinned.
    cpus: Option<[usize; 2]>,
    one_way: HopStats,
    rtt_half: HopStats,
    /// The neighbour-hop p50 of the framework run that waits as this baseline does, over this
    /// baseline's one-way p50, by N.
    neighbour_ratio: BTreeMap<String, f64>,
}

#[derive(Debug, Serialize)]
pub(crate) struct Machine {
    pub(crate) cpus: usize,
    pub(crate) cpu_model: String,
    pub(crate) kernel: String,
    /// How an idle CPU waits ([`cpu_idle`]): it sets what a wake-up across CPUs costs.
    pub(crate) cpu_idle: String,
}

#[derive(Debug, Serialize)]
struct LatencyDoc {
    machine: Machine,
    ticks: u64,
    samples: u64,
    warmup: u64,
    /// How the baselines' one-way figure is obtained.
    one_way: &'static str,
    framework: Vec<FrameworkRow>,
    baselines: Vec<BaselineRow>,
}

pub(crate) fn machine() -> Machine {
    let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
        .unwrap_or_default()
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .map(|r| r.trim_start_matches([' ', '\t', ':']))
        })
        .unwrap_or("unknown")
        .to_string();
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|k| k.trim().to_string())
        .unwrap_or_else(|_| "unknown".into());
    let read = |path: &str| std::fs::read_to_string(path).ok();
    Machine {
        cpus: vtolflock_common::wake::available_cpus(),
        cpu_model,
        kernel,
        cpu_idle: cpu_idle(
            read("/sys/devices/system/cpu/cpuidle/current_driver").as_deref(),
            read("/sys/module/haltpoll/parameters/guest_halt_poll_ns").as_deref(),
        ),
    }
}

/// How an idle CPU waits, from the cpuidle driver's name and, for a KVM guest's `haltpoll`,
/// how long it polls before it halts: with 0 every idle CPU halts (an exit to the host), and
/// a wake-up that reaches it waits for the host to run it again. On the 2-vCPU guest of
/// docs/benchmarks.md a hand-off across CPUs took 31 µs at 0 ns and 5 µs at 200 000.
fn cpu_idle(driver: Option<&str>, halt_poll_ns: Option<&str>) -> String {
    let driver = driver
        .map(str::trim)
        .filter(|d| !d.is_empty() && *d != "none");
    match (driver, halt_poll_ns.map(str::trim)) {
        (None, _) => "no cpuidle driver".to_string(),
        (Some("haltpoll"), Some(ns)) if !ns.is_empty() => {
            format!("cpuidle haltpoll, guest_halt_poll_ns {ns}")
        }
        (Some(d), _) => format!("cpuidle {d}"),
    }
}

#[cfg(test)]
mod machine_tests {
    use super::cpu_idle;

    #[test]
    fn the_idle_line_names_the_driver_and_a_guests_halt_polling() {
        assert_eq!(
            cpu_idle(Some("haltpoll\n"), Some("0\n")),
            "cpuidle haltpoll, guest_halt_poll_ns 0"
        );
        assert_eq!(cpu_idle(Some("haltpoll"), None), "cpuidle haltpoll");
        assert_eq!(
            cpu_idle(Some("intel_idle\n"), Some("200000")),
            "cpuidle intel_idle"
        );
        assert_eq!(cpu_idle(Some("none\n"), None), "no cpuidle driver");
        assert_eq!(cpu_idle(None, Some("0")), "no cpuidle driver");
    }
}

/// Progress on stderr, drawn only on a terminal. Redrawn only between steps, from this
/// thread: a ticker thread would compete for the CPUs being measured.
fn progress(steps: u64) -> indicatif::ProgressBar {
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(steps);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed_precise} {msg}")
    {
        bar.set_style(style);
    }
    bar
}

/// Runs the whole benchmark and prints one markdown table (or JSON).
///
/// # Errors
/// Writing the JSON file; a failed measurement is logged and makes the exit status 1.
pub fn execute(args: LatencyArgs, format: Format) -> Result<u8> {
    let allowed = rt::allowed_cpus().context("reading this process's CPUs")?;
    let mut placements = vec![
        (Placement::Unpinned, None),
        (Placement::SameCpu, Some([allowed[0], allowed[0]])),
    ];
    if let Some(&second) = allowed.get(1) {
        placements.push((Placement::AcrossCpus, Some([allowed[0], second])));
    } else {
        tracing::warn!("only one CPU available: no across-CPUs baselines");
    }
    let transports = [
        Transport::Iceoryx2Event,
        Transport::Iceoryx2Poll,
        Transport::UnixDatagram,
    ];
    let bar = progress((2 * args.agents.len() + transports.len() * placements.len()) as u64);
    let mut failures = 0u8;

    let mut framework = Vec::new();
    for &n in &args.agents {
        for wait in [Wait::Blocking, Wait::Spinning] {
            bar.set_message(format!("framework N = {n}, {}", wait.label()));
            match framework_run(n, args.ticks, wait) {
                Ok(row) => framework.push(row),
                Err(e) => {
                    tracing::error!("framework N = {n}, {}: {e:#}", wait.label());
                    failures += 1;
                }
            }
            bar.inc(1);
        }
    }

    let mut baselines = Vec::new();
    for transport in transports {
        for &(placement, cpus) in &placements {
            bar.set_message(format!("{}, {}", transport.arg(), placement.label()));
            match baseline(transport, cpus, args.warmup, args.samples) {
                Ok((one_way, rtt_half)) => {
                    // Like with like: the framework run that waits as this baseline does.
                    let neighbour_ratio = framework
                        .iter()
                        .filter(|f: &&FrameworkRow| f.wait == transport.wait())
                        .filter_map(|f| {
                            let nb = f.hops.neighbour?;
                            Some((f.agents.to_string(), nb.p50_us / one_way.p50_us.max(1e-9)))
                        })
                        .collect();
                    baselines.push(BaselineRow {
                        transport,
                        wait: transport.wait(),
                        placement,
                        cpus,
                        one_way,
                        rtt_half,
                        neighbour_ratio,
                    });
                }
                Err(e) => {
                    tracing::error!("{} {}: {e:#}", transport.arg(), placement.label());
                    failures += 1;
                }
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();

    let doc = LatencyDoc {
        machine: machine(),
        ticks: args.ticks,
        samples: args.samples,
        warmup: args.warmup,
        one_way: "timestamp: receiver's CLOCK_MONOTONIC minus the sender's stamp in the message",
        framework,
        baselines,
    };
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&doc)?),
        Format::Text => print!("{}", table(&doc)),
    }
    Ok(u8::from(failures > 0))
}

fn framework_run(n: usize, ticks: u64, wait: Wait) -> Result<FrameworkRow> {
    let mut s = super::bench::flock(n, "lockstep", 1000.0, ticks as f64 / 1000.0)?;
    s.transport.spin_us = Some(match wait {
        Wait::Blocking => 0,
        Wait::Spinning => FRAMEWORK_SPIN_US,
    });
    let t = s.transport.resolved(n);
    let run = launch(
        &s,
        &LaunchOptions {
            progress: false,
            agent_args: Vec::new(),
            child_args: Vec::new(),
            ..LaunchOptions::default()
        },
    )?;
    let l = run
        .report
        .latency
        .ok_or_else(|| anyhow!("the run reported no latency"))?;
    Ok(FrameworkRow {
        agents: n,
        wait,
        transport: TransportInfo::of(&t, n),
        ticks: run.report.ticks,
        hops: Hops {
            sense: l.sense,
            neighbour: l.neighbour,
            command: l.command,
            tick: l.tick,
        },
    })
}

/// Owns one baseline's namespace and peer: on drop (success or error) kills the peer by pid
/// if it is still running, reaps it and removes the namespace.
struct BaselineGuard {
    run: RunId,
    peer: Option<Child>,
    /// This process's affinity before pinning, restored on drop.
    affinity: Vec<usize>,
}

impl BaselineGuard {
    fn new() -> Result<Self> {
        let run = RunId::fresh();
        run.create_dir()?;
        Ok(Self {
            run,
            peer: None,
            affinity: rt::allowed_cpus().context("reading this process's CPUs")?,
        })
    }

    fn spawn_peer(&mut self, transport: Transport, cpu: Option<usize>) -> Result<()> {
        let exe = std::env::current_exe().context("locating the vtolflock executable")?;
        let mut cmd = Command::new(exe);
        cmd.args(["bench", "latency-peer", "--transport", transport.arg()])
            .args(["--run-id", self.run.as_str()])
            .args(
                cpu.map(|c| ["--cpu".to_string(), c.to_string()])
                    .into_iter()
                    .flatten(),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        // SAFETY: prctl is async-signal-safe and touches only the child's own state.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        self.peer = Some(cmd.spawn().context("spawning the latency peer")?);
        Ok(())
    }

    /// Fails if the peer has already exited.
    fn check_peer(&mut self) -> Result<()> {
        if let Some(st) = self.peer.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
            bail!("the latency peer exited early: {st}");
        }
        Ok(())
    }

    /// Waits for the peer to exit on its own (after STOP).
    fn wait_peer(&mut self) -> Result<()> {
        let Some(child) = self.peer.as_mut() else {
            return Ok(());
        };
        let deadline = Instant::now() + PEER_TIMEOUT;
        loop {
            if let Some(st) = child.try_wait()? {
                self.peer = None;
                if !st.success() {
                    bail!("the latency peer ended with {st}");
                }
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!("the latency peer did not stop within {PEER_TIMEOUT:?}");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for BaselineGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.peer.take() {
            if matches!(child.try_wait(), Ok(None)) {
                // Child::kill signals this child's own pid, which cannot have been reused
                // before it is reaped.
                let _ = child.kill();
            }
            let _ = child.wait();
        }
        if let Err(e) = rt::set_affinity(&self.affinity) {
            tracing::warn!("cannot restore this process's CPUs: {e}");
        }
        let _ = self.run.remove_all();
        let left = self.run.leftovers();
        if !left.is_empty() {
            tracing::warn!("files of baseline {} remain: {left:?}", self.run);
        }
    }
}

/// One baseline at one placement: (one-way, RTT/2) histograms' stats.
fn baseline(
    transport: Transport,
    cpus: Option<[usize; 2]>,
    warmup: u64,
    samples: u64,
) -> Result<(HopStats, HopStats)> {
    let mut guard = BaselineGuard::new()?;
    let mut one_way = HopRecorder::new()?;
    let mut rtt_half = HopRecorder::new()?;
    let mut record = |seq: u64, t0: u64, pong: &Ping, t1: u64| {
        if seq >= warmup {
            one_way.record_since(0, pong.echo_ns);
            one_way.record_since(pong.send_ns, t1);
            rtt_half.record_since(0, t1.saturating_sub(t0) / 2);
        }
    };
    let rounds = warmup + samples;
    match transport {
        Transport::Iceoryx2Event | Transport::Iceoryx2Poll => {
            iceoryx_initiator(&mut guard, transport, cpus, rounds, &mut record)?;
        }
        Transport::UnixDatagram => uds_initiator(&mut guard, cpus, rounds, &mut record)?,
    }
    guard.wait_peer()?;
    Ok((one_way.stats(), rtt_half.stats()))
}

fn pin_self(cpus: Option<[usize; 2]>) -> Result<()> {
    if let Some([mine, _]) = cpus {
        rt::set_affinity(&[mine]).with_context(|| format!("pinning to CPU {mine}"))?;
    }
    Ok(())
}

struct IoxPorts {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, Ping, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, Ping, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    listener: iceoryx2::port::listener::Listener<Ipc>,
}

/// Opens (or creates) the four services with the same settings on both sides; `tx`/`rx` are
/// the services this side publishes/subscribes on.
fn iox_ports(node: &Node<Ipc>, tx: (&str, &str), rx: (&str, &str)) -> Result<IoxPorts> {
    let pubsub = |name: &str| -> Result<_> {
        let sn: ServiceName = name.try_into().map_err(|e| anyhow!("{name}: {e:?}"))?;
        node.service_builder(&sn)
            .publish_subscribe::<Ping>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .subscriber_max_buffer_size(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow!("opening {name}: {e:?}"))
    };
    let event = |name: &str| -> Result<_> {
        let sn: ServiceName = name.try_into().map_err(|e| anyhow!("{name}: {e:?}"))?;
        node.service_builder(&sn)
            .event()
            .max_notifiers(1)
            .max_listeners(1)
            .max_nodes(2)
            .open_or_create()
            .map_err(|e| anyhow!("opening {name}: {e:?}"))
    };
    Ok(IoxPorts {
        publisher: pubsub(tx.0)?
            .publisher_builder()
            .create()
            .map_err(|e| port_err(tx.0)(&e))?,
        subscriber: pubsub(rx.0)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(rx.0)(&e))?,
        notifier: event(tx.1)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(tx.1)(&e))?,
        listener: event(rx.1)?
            .listener_builder()
            .create()
            .map_err(|e| port_err(rx.1)(&e))?,
    })
}

impl IoxPorts {
    fn send(&self, msg: Ping, notify: bool) -> Result<()> {
        self.publisher
            .loan_uninit()
            .map_err(|e| port_err("bench publisher")(&e))?
            .write_payload(msg)
            .send()
            .map_err(|e| port_err("bench publisher")(&e))?;
        if notify {
            self.notifier
                .notify()
                .map_err(|e| port_err("bench notifier")(&e))?;
        }
        Ok(())
    }

    /// The next message: blocking on the listener (`event`) or spinning on `receive()`.
    /// `alive` is asked now and then whether waiting still makes sense.
    fn receive(&self, event: bool, mut alive: impl FnMut() -> Result<()>) -> Result<Ping> {
        let started = Instant::now();
        let mut polls: u32 = 0;
        loop {
            if let Some(s) = self
                .subscriber
                .receive()
                .map_err(|e| port_err("bench subscriber")(&e))?
            {
                return Ok(*s.payload());
            }
            if event {
                services::wait_events(
                    &self.listener,
                    |_| {},
                    Duration::from_millis(200),
                    "bench listener",
                )?;
            } else {
                // SAFETY: sched_yield has no preconditions.
                unsafe { libc::sched_yield() };
            }
            polls = polls.wrapping_add(1);
            if event || polls.is_multiple_of(4096) {
                alive()?;
                if started.elapsed() > PEER_TIMEOUT {
                    bail!("no answer within {PEER_TIMEOUT:?}");
                }
            }
        }
    }
}

fn iceoryx_initiator(
    guard: &mut BaselineGuard,
    transport: Transport,
    cpus: Option<[usize; 2]>,
    rounds: u64,
    record: &mut impl FnMut(u64, u64, &Ping, u64),
) -> Result<()> {
    let event = transport == Transport::Iceoryx2Event;
    let node = services::node::<Ipc>(&guard.run, Role::Tool("bench-initiator"))?;
    let ports = iox_ports(&node, (PING_SERVICE, PING_WAKE), (PONG_SERVICE, PONG_WAKE))?;
    guard.spawn_peer(transport, cpus.map(|c| c[1]))?;
    let ready = ports.receive(true, || guard.check_peer())?;
    if ready.seq != READY {
        bail!("the peer's first message was {ready:?}, not READY");
    }
    ports
        .publisher
        .update_connections()
        .map_err(|e| anyhow!("connecting to the peer: {e:?}"))?;
    pin_self(cpus)?;
    for seq in 0..rounds {
        let t0 = monotonic_ns();
        ports.send(
            Ping {
                seq,
                send_ns: t0,
                echo_ns: 0,
            },
            event,
        )?;
        let pong = ports.receive(event, || Ok(()))?;
        let t1 = monotonic_ns();
        if pong.seq != seq {
            bail!("answer {} to ping {seq}", pong.seq);
        }
        record(seq, t0, &pong, t1);
    }
    ports.send(
        Ping {
            seq: STOP,
            send_ns: monotonic_ns(),
            echo_ns: 0,
        },
        true,
    )?;
    Ok(())
}

fn socket_paths(run: &RunId) -> (PathBuf, PathBuf) {
    (run.dir().join("ping.sock"), run.dir().join("pong.sock"))
}

fn uds_initiator(
    guard: &mut BaselineGuard,
    cpus: Option<[usize; 2]>,
    rounds: u64,
    record: &mut impl FnMut(u64, u64, &Ping, u64),
) -> Result<()> {
    let (mine, peer) = socket_paths(&guard.run);
    let sock = UnixDatagram::bind(&mine).with_context(|| format!("binding {}", mine.display()))?;
    sock.set_read_timeout(Some(Duration::from_millis(200)))?;
    guard.spawn_peer(Transport::UnixDatagram, cpus.map(|c| c[1]))?;
    let mut buf = [0u8; PING_BYTES];
    let started = Instant::now();
    let ready = loop {
        match sock.recv(&mut buf) {
            Ok(n) => break Ping::from_bytes(&buf[..n]),
            Err(e) if is_timeout(&e) => {
                guard.check_peer()?;
                if started.elapsed() > PEER_TIMEOUT {
                    bail!("the peer did not come up within {PEER_TIMEOUT:?}");
                }
            }
            Err(e) => return Err(e).context("receiving the peer's READY"),
        }
    };
    if ready.map(|p| p.seq) != Some(READY) {
        bail!("the peer's first message was {ready:?}, not READY");
    }
    sock.connect(&peer)
        .with_context(|| format!("connecting to {}", peer.display()))?;
    sock.set_read_timeout(Some(PEER_TIMEOUT))?;
    pin_self(cpus)?;
    for seq in 0..rounds {
        let t0 = monotonic_ns();
        let ping = Ping {
            seq,
            send_ns: t0,
            echo_ns: 0,
        };
        sock.send(&ping.to_bytes()).context("sending a ping")?;
        let n = sock.recv(&mut buf).context("waiting for the pong")?;
        let t1 = monotonic_ns();
        let pong = Ping::from_bytes(&buf[..n]).ok_or_else(|| anyhow!("short pong ({n} bytes)"))?;
        if pong.seq != seq {
            bail!("answer {} to ping {seq}", pong.seq);
        }
        record(seq, t0, &pong, t1);
    }
    let stop = Ping {
        seq: STOP,
        send_ns: monotonic_ns(),
        echo_ns: 0,
    };
    sock.send(&stop.to_bytes()).context("stopping the peer")?;
    Ok(())
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

/// The answer to `ping`, stamped now, carrying the ping's measured one-way latency.
fn pong_for(ping: &Ping) -> Ping {
    let now = monotonic_ns();
    Ping {
        seq: ping.seq,
        send_ns: now,
        echo_ns: now.saturating_sub(ping.send_ns).max(1),
    }
}

/// `vtolflock bench latency-peer`: answers pings until STOP; exits with an error when the
/// initiator goes quiet for [`PEER_TIMEOUT`].
///
/// # Errors
/// Set-up failures, or a silent initiator.
pub fn peer(args: PeerArgs) -> Result<u8> {
    let run = RunId::parse(&args.run_id)?;
    if let Some(cpu) = args.cpu {
        rt::set_affinity(&[cpu]).with_context(|| format!("pinning the peer to CPU {cpu}"))?;
    }
    match args.transport {
        Transport::Iceoryx2Event | Transport::Iceoryx2Poll => {
            let event = args.transport == Transport::Iceoryx2Event;
            let node = services::node::<Ipc>(&run, Role::Tool("bench-peer"))?;
            let ports = iox_ports(&node, (PONG_SERVICE, PONG_WAKE), (PING_SERVICE, PING_WAKE))?;
            ports.send(
                Ping {
                    seq: READY,
                    send_ns: monotonic_ns(),
                    echo_ns: 0,
                },
                true,
            )?;
            loop {
                // The STOP ping always comes with an event, so a polling peer that misses
                // nothing still ends.
                let ping = ports.receive(event, || Ok(()))?;
                if ping.seq == STOP {
                    return Ok(0);
                }
                ports.send(pong_for(&ping), event)?;
            }
        }
        Transport::UnixDatagram => {
            let (initiator, mine) = socket_paths(&run);
            let sock =
                UnixDatagram::bind(&mine).with_context(|| format!("binding {}", mine.display()))?;
            sock.connect(&initiator)
                .with_context(|| format!("connecting to {}", initiator.display()))?;
            sock.set_read_timeout(Some(PEER_TIMEOUT))?;
            let ready = Ping {
                seq: READY,
                send_ns: monotonic_ns(),
                echo_ns: 0,
            };
            sock.send(&ready.to_bytes())?;
            let mut buf = [0u8; PING_BYTES];
            loop {
                let n = sock.recv(&mut buf).context("waiting for a ping")?;
                let ping =
                    Ping::from_bytes(&buf[..n]).ok_or_else(|| anyhow!("short ping ({n} bytes)"))?;
                if ping.seq == STOP {
                    return Ok(0);
                }
                sock.send(&pong_for(&ping).to_bytes())?;
            }
        }
    }
}

fn us(v: f64) -> String {
    if v >= 100.0 {
        format!("{v:.0}")
    } else if v >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn stats_cells(s: &HopStats) -> String {
    format!(
        "{} | {} | {} | {} | {} | {}",
        s.count,
        us(s.p50_us),
        us(s.p90_us),
        us(s.p99_us),
        us(s.p999_us),
        us(s.max_us)
    )
}

/// The markdown table (and the lines around it).
fn table(doc: &LatencyDoc) -> String {
    use std::fmt::Write;
    let mut ratio_ns: Vec<usize> = doc
        .framework
        .iter()
        .filter(|f| f.hops.neighbour.is_some())
        .map(|f| f.agents)
        .collect();
    ratio_ns.dedup();
    let mut out = String::new();
    let _ = writeln!(
        out,
        "machine: {} CPUs, {}, kernel {}, {}; framework: {} lockstep ticks per N; baselines: {} round trips after {} warm-up\n",
        doc.machine.cpus,
        doc.machine.cpu_model,
        doc.machine.kernel,
        doc.machine.cpu_idle,
        doc.ticks,
        doc.samples,
        doc.warmup
    );
    let mut header =
        "| source | wait | hop | placement | samples | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | RTT/2 p50 µs |"
            .to_string();
    let mut rule = "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|".to_string();
    for n in &ratio_ns {
        let _ = write!(header, " N={n} neighbour p50, same wait, ÷ this |");
        rule.push_str("---:|");
    }
    let _ = writeln!(out, "{header}\n{rule}");
    let none = |k: usize| vec!["—".to_string(); k];
    for f in &doc.framework {
        let t = &f.transport;
        let placement = if t.wake == "chain" {
            format!(
                "{} chain(s), {}",
                t.chains,
                if t.pinned { "pinned" } else { "unpinned" }
            )
        } else {
            "broadcast, unpinned".to_string()
        };
        for (hop, stats) in [
            ("sense (world → agent)", f.hops.sense),
            ("neighbour (agent → agent, next tick)", f.hops.neighbour),
            ("command (agent → world)", f.hops.command),
            ("tick (first publish → last command)", f.hops.tick),
        ] {
            let Some(s) = stats else { continue };
            let wait = match f.wait {
                Wait::Blocking => "blocking".to_string(),
                Wait::Spinning => format!("spin {} µs, then block", t.spin_us),
            };
            let mut cells = vec![
                format!("framework N={}", f.agents),
                wait,
                hop.to_string(),
                placement.clone(),
                stats_cells(&s),
            ];
            cells.extend(none(1 + ratio_ns.len()));
            let _ = writeln!(out, "| {} |", cells.join(" | "));
        }
    }
    for b in &doc.baselines {
        let placement = match b.cpus {
            Some([a, p]) => format!("{} ({a}, {p})", b.placement.label()),
            None => b.placement.label().to_string(),
        };
        let wait = match b.wait {
            Wait::Blocking => "blocking",
            Wait::Spinning => "busy-poll (yield)",
        };
        let mut cells = vec![
            b.transport.label().to_string(),
            wait.to_string(),
            "one-way".to_string(),
            placement,
            stats_cells(&b.one_way),
            us(b.rtt_half.p50_us),
        ];
        cells.extend(ratio_ns.iter().map(|n| {
            b.neighbour_ratio
                .get(&n.to_string())
                .map_or("—".to_string(), |r| format!("{r:.2}×"))
        }));
        let _ = writeln!(out, "| {} |", cells.join(" | "));
    }
    let _ = writeln!(
        out,
        "\nRatios compare like with like: a blocking baseline with the framework run on blocking \
         waits, the busy-poll baseline with the run that spins. The neighbour hop is read at the \
         next tick, so it also spans the rest of tick k (commands in, RK4 step, sense k+1 out): \
         it is no single transport hop."
    );
    if doc.framework.iter().any(|f| f.hops.neighbour.is_none()) {
        let _ = writeln!(out, "N = 1 has no neighbour hop (one agent, no edges).");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn help_explains_and_states_the_json_shape() {
        use clap::{CommandFactory, Parser};
        #[derive(Debug, Parser)]
        struct Cli {
            #[command(subcommand)]
            bench: super::super::bench::BenchCommand,
        }
        let mut cmd = Cli::command();
        cmd.build();
        let help = cmd
            .find_subcommand_mut("latency")
            .expect("latency")
            .render_long_help()
            .to_string();
        for text in [
            "JSON: {\"machine\"",
            "--samples",
            "--agents",
            "--ticks",
            "--json",
        ] {
            assert!(help.contains(text), "{text}: {help}");
        }
        assert!(
            Cli::try_parse_from(["t", "latency", "--agents", "1,5", "--samples", "10"]).is_ok()
        );
        assert!(Cli::try_parse_from(["t", "latency", "--samples", "many"]).is_err());
    }

    #[test]
    fn pings_survive_the_socket_encoding() {
        let p = Ping {
            seq: 7,
            send_ns: 123_456_789,
            echo_ns: 42,
        };
        assert_eq!(Ping::from_bytes(&p.to_bytes()), Some(p));
        assert_eq!(Ping::from_bytes(&[0; 8]), None);
    }

    #[test]
    fn the_table_has_a_row_per_hop_and_baseline() {
        let s = HopStats {
            count: 10,
            p50_us: 5.0,
            p90_us: 6.0,
            p99_us: 7.0,
            p999_us: 8.0,
            max_us: 9.0,
        };
        let doc = LatencyDoc {
            machine: machine(),
            ticks: 1,
            samples: 1,
            warmup: 0,
            one_way: "timestamp",
            framework: vec![FrameworkRow {
                agents: 5,
                wait: Wait::Blocking,
                transport: TransportInfo {
                    wake: "broadcast".into(),
                    chains: 5,
                    groups: Vec::new(),
                    pinned: false,
                    spin_us: 50,
                    samples: vtolflock_common::mailbox::SamplePath::Ports,
                },
                ticks: 1,
                hops: Hops {
                    sense: Some(s),
                    neighbour: Some(s),
                    command: Some(s),
                    tick: Some(s),
                },
            }],
            baselines: vec![BaselineRow {
                transport: Transport::UnixDatagram,
                wait: Wait::Blocking,
                placement: Placement::SameCpu,
                cpus: Some([0, 0]),
                one_way: s,
                rtt_half: s,
                neighbour_ratio: [("5".to_string(), 1.0)].into_iter().collect(),
            }],
        };
        let t = table(&doc);
        let rows: Vec<&str> = t.lines().filter(|l| l.starts_with("| ")).collect();
        // Header + 4 hops + 1 baseline, each with the same number of cells.
        assert_eq!(rows.len(), 6, "{t}");
        let cells = rows[0].matches('|').count();
        assert!(rows.iter().all(|r| r.matches('|').count() == cells), "{t}");
        assert!(t.contains("| 1.00× |"), "{t}");
        assert!(
            t.contains("| framework N=5 | blocking | sense")
                && t.contains("| Unix datagram socket | blocking | one-way"),
            "{t}"
        );
    }
}
