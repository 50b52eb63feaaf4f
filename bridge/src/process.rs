//! The bridge process (`vtolflock bridge`): one per host of a multi-host run. It joins the
//! host's iceoryx2 namespace as an ordinary node and a Zenoh session over TCP to the other
//! hosts' bridges, and moves what its [`RoutePlan`] names between the two.
//!
//! Two threads, each with its own iceoryx2 node (ports are not shared between threads):
//! - out (this thread): waits on the local listeners, drains the local subscribers whose
//!   samples cross, and publishes one [`Batch`] per far host;
//! - in: receives batches and republishes their frames into the local services, in order.
//!
//! On an agent host the out node is named `world`: the agents there look up the world's pid
//! by that name and watch it, so the bridge stands in for the world (it exits when it loses
//! the world's host, and they stop fail-safe). On the world's host the bridge puts its own
//! pid in the commands it republishes, so that the world watches the link for liveness: a
//! killed bridge is every far agent dead at once, a silent link is each of them frozen
//! after `liveness_deadline_ms`.

use crate::plan::{PlanError, RoutePlan};
use iceoryx2::prelude::EventActivation;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::events::Signal;
use vtolflock_common::latency::{HopRecorder, HopStats};
use vtolflock_common::messages::{
    CommandMsg, NeighbourMsg, SenseMsg, StatusMsg, WaypointMsg, monotonic_ns,
};
use vtolflock_common::remote::{self, Batch, Frame, WIRE_VERSION};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::{FaultKind, FaultTarget, Scenario};
use vtolflock_common::services::{self, EventPorts, PubSubPorts, ServiceError, Sizing, port_err};
use vtolflock_common::transport::TransportService;
use zenoh::Wait;

/// Heartbeats on every link this often when nothing else goes out.
const HEARTBEAT: Duration = Duration::from_millis(50);

#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// This host's name in the scenario's `[[hosts]]`.
    pub host: String,
    /// The run's Zenoh scope (the launcher's [`remote::run_scope`]).
    pub scope: String,
    pub bootstrap_timeout: Duration,
    /// How long to wait for every far bridge at start-up.
    pub connect_timeout: Duration,
}

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Bootstrap(#[from] BootstrapError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error("host {host:?}: cannot open the Zenoh session listening on {endpoint}: {detail}")]
    Session {
        host: String,
        endpoint: String,
        detail: String,
    },
    #[error("host {host:?}: Zenoh: {detail}")]
    Zenoh { host: String, detail: String },
    #[error(
        "host {host:?} at {endpoint} did not answer within {waited_s:.0} s: unreachable, not started, or started with another scenario or other flags"
    )]
    Unreachable {
        host: String,
        endpoint: String,
        waited_s: f64,
    },
    #[error(
        "lost the world's host {host:?} at {endpoint}: nothing heard for {silent_ms} ms (link_deadline_ms); stopping this host's agents"
    )]
    WorldLost {
        host: String,
        endpoint: String,
        silent_ms: u64,
    },
    #[error("the inbound thread failed: {0}")]
    Inbound(String),
}

/// What the bridge leaves in the run directory for its launcher.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct BridgeReport {
    pub host: String,
    pub batches_out: u64,
    pub batches_in: u64,
    pub frames_out: u64,
    pub frames_in: u64,
    pub bytes_out: u64,
    pub bytes_in: u64,
    /// One way, far bridge's publish → this bridge's receive, from CLOCK_MONOTONIC stamps:
    /// meaningful only where both hosts share a clock (namespaces of one machine).
    pub network: Option<HopStats>,
    /// World's host: a far agent's sense sample out → its command of that tick back in.
    pub round_trip: Option<HopStats>,
    /// CPU time of the bridge process, user + system, ms.
    pub cpu_ms: u64,
    /// Peak resident set, KiB.
    pub max_rss_kib: u64,
    /// Far hosts that fell silent past the liveness deadline (names).
    pub lost: Vec<String>,
}

/// Where the bridge of `run` leaves its [`BridgeReport`].
#[must_use]
pub fn report_path(run: &RunId) -> std::path::PathBuf {
    run.dir().join("bridge.postcard")
}

/// State the two threads share.
struct Shared {
    /// Per host index: CLOCK_MONOTONIC of the last batch heard, ns (0: never).
    last_heard: Vec<AtomicU64>,
    world_ended: AtomicBool,
    stop: AtomicBool,
    /// Hosts cut off by a partition fault: their batches are dropped (bitmask).
    partitioned: AtomicU64,
    /// Per host index: a delay fault on its link, µs each way (0: none).
    delay_us: Vec<AtomicU64>,
}

struct Inbound {
    batches: u64,
    frames: u64,
    bytes: u64,
    network: HopRecorder,
    round_trip: HopRecorder,
}

/// Runs the bridge until the world ends (or is lost).
///
/// # Errors
/// [`BridgeError`] for set-up failures, an unreachable far host or a lost world.
pub fn run<S: TransportService>(
    run: &RunId,
    opts: &BridgeOptions,
) -> Result<BridgeReport, BridgeError> {
    // The scenario first, from a node whose name does not matter yet.
    let boot = services::node::<S>(run, Role::Tool("bridge-boot"))?;
    let _ = boot.wait(Duration::ZERO);
    let (scenario, bootstrap) = receive_scenario(&boot, opts.bootstrap_timeout)?;
    let plan = RoutePlan::new(&scenario, &opts.host)?;
    let hosts = scenario.hosts.clone().ok_or(PlanError::NoHosts)?;
    let me = &hosts.hosts[plan.me];
    let node = services::node::<S>(
        run,
        if plan.world_here {
            Role::Bridge
        } else {
            Role::World
        },
    )?;
    let sizing = Sizing::of(&scenario);
    let zerr = |detail: String| BridgeError::Zenoh {
        host: opts.host.clone(),
        detail,
    };

    let mut config = zenoh::Config::default();
    // One TCP link per pair of hosts: each host dials only the peers listed before it. Were
    // both to dial, Zenoh would keep one of the two links and drop what was sent on the other
    // (seen: the first batches of a 100-agent start-up lost).
    let peers_json: Vec<String> = plan
        .peers
        .iter()
        .filter(|&&h| h < plan.me)
        .map(|&h| format!("\"{}\"", hosts.hosts[h].endpoint))
        .collect();
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", format!("[\"{}\"]", me.endpoint)),
        ("connect/endpoints", format!("[{}]", peers_json.join(","))),
        ("scouting/multicast/enabled", "false".to_string()),
        ("scouting/gossip/enabled", "false".to_string()),
    ] {
        config
            .insert_json5(key, &value)
            .map_err(|e| zerr(format!("config {key} = {value}: {e}")))?;
    }
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| BridgeError::Session {
            host: opts.host.clone(),
            endpoint: me.endpoint.clone(),
            detail: e.to_string(),
        })?;
    let subscriber = session
        .declare_subscriber(remote::inbox_key(&opts.scope, &me.name))
        .wait()
        .map_err(|e| zerr(e.to_string()))?;
    let mut publishers = Vec::with_capacity(plan.peers.len());
    for &h in &plan.peers {
        let key = remote::link_key(&opts.scope, &hosts.hosts[h].name, &me.name);
        let p = session
            .declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| zerr(e.to_string()))?;
        publishers.push((h, p));
    }

    let shared = Arc::new(Shared {
        last_heard: (0..hosts.hosts.len()).map(|_| AtomicU64::new(0)).collect(),
        world_ended: AtomicBool::new(false),
        stop: AtomicBool::new(false),
        partitioned: AtomicU64::new(0),
        delay_us: (0..hosts.hosts.len()).map(|_| AtomicU64::new(0)).collect(),
    });
    // Sense samples sent to far agents, for the round trip: (agent id, tick, sent ns).
    let sent_sense = Arc::new(std::sync::Mutex::new(Vec::<(u32, u64, u64)>::new()));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let inbound = {
        let shared = Arc::clone(&shared);
        let run = run.clone();
        let scenario = scenario.clone();
        let plan = plan.clone();
        let sent_sense = Arc::clone(&sent_sense);
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || {
                inbound_loop::<S>(
                    &run,
                    &scenario,
                    &plan,
                    &subscriber,
                    &shared,
                    &sent_sense,
                    &ready_tx,
                )
                .map_err(|e| e.to_string())
            })
            .map_err(|e| BridgeError::Inbound(e.to_string()))?
    };
    let stop_inbound = |shared: &Shared| shared.stop.store(true, Ordering::Relaxed);
    match ready_rx.recv_timeout(Duration::from_secs(30)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(BridgeError::Inbound(e)),
        Err(e) => {
            stop_inbound(&shared);
            return Err(BridgeError::Inbound(format!("no ports after 30 s: {e}")));
        }
    }

    // Local ports of the out direction.
    let out = Outbound::new(&node, sizing, &scenario, &plan)?;
    let mut seq = vec![0u64; publishers.len()];
    let mut batches_out = 0u64;
    let mut frames_out = 0u64;
    let mut bytes_out = 0u64;
    // Batches held by a delay fault: (due, publisher index, bytes), in order.
    let mut held: std::collections::VecDeque<(Instant, usize, Vec<u8>)> =
        std::collections::VecDeque::new();
    // What a partition's cut kept for each far host, sent first once the link is back.
    let mut cut_hold: Vec<crate::resync::Held> = vec![Default::default(); hosts.hosts.len()];
    let mut send =
        |frames: &mut Vec<(usize, Frame)>, shared: &Shared| -> Result<bool, BridgeError> {
            let now = Instant::now();
            while held.front().is_some_and(|(due, _, _)| *due <= now) {
                if let Some((_, k, bytes)) = held.pop_front() {
                    publishers[k]
                        .1
                        .put(bytes)
                        .wait()
                        .map_err(|e| zerr(e.to_string()))?;
                }
            }
            let mut any = false;
            for (k, (h, p)) in publishers.iter().enumerate() {
                let cut = shared.partitioned.load(Ordering::Relaxed) & (1 << *h) != 0;
                let fresh = frames.iter().filter(|(to, _)| to == h).map(|(_, f)| f);
                if cut {
                    fresh.for_each(|f| cut_hold[*h].hold(f));
                    continue;
                }
                let mut mine = cut_hold[*h].take();
                if !mine.is_empty() {
                    tracing::info!(
                        host = %hosts.hosts[*h].name,
                        frames = mine.len(),
                        "bridge: link back; sending what the cut held first"
                    );
                }
                mine.extend(fresh.cloned());
                if mine.is_empty() {
                    continue;
                }
                let batch = Batch {
                    version: WIRE_VERSION,
                    from: plan.me as u32,
                    seq: seq[k],
                    sent_ns: monotonic_ns(),
                    frames: mine,
                };
                seq[k] += 1;
                let bytes = batch.to_bytes().map_err(|e| zerr(e.to_string()))?;
                batches_out += 1;
                frames_out += batch.frames.len() as u64;
                bytes_out += bytes.len() as u64;
                let delay = shared.delay_us[*h].load(Ordering::Relaxed);
                if delay > 0 || held.iter().any(|(_, hk, _)| *hk == k) {
                    held.push_back((now + Duration::from_micros(delay), k, bytes));
                } else {
                    p.put(bytes).wait().map_err(|e| zerr(e.to_string()))?;
                }
                any = true;
            }
            frames.clear();
            Ok(any)
        };

    // Handshake: heartbeats until every peer has been heard and matches our publisher.
    let started = Instant::now();
    let mut frames: Vec<(usize, Frame)> = Vec::with_capacity(64);
    loop {
        for &h in &plan.peers {
            frames.push((h, Frame::Heartbeat));
        }
        send(&mut frames, &shared)?;
        let missing = plan.peers.iter().copied().find(|&h| {
            shared.last_heard[h].load(Ordering::Relaxed) == 0
                || !publishers
                    .iter()
                    .find(|(p, _)| *p == h)
                    .is_some_and(|(_, p)| p.matching_status().wait().is_ok_and(|m| m.matching()))
        });
        let Some(h) = missing else { break };
        if started.elapsed() > opts.connect_timeout || node.wait(Duration::ZERO).is_err() {
            stop_inbound(&shared);
            let _ = inbound.join();
            return Err(BridgeError::Unreachable {
                host: hosts.hosts[h].name.clone(),
                endpoint: hosts.hosts[h].endpoint.clone(),
                waited_s: started.elapsed().as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    tracing::info!(
        host = %opts.host,
        peers = plan.peers.len(),
        waited_ms = started.elapsed().as_millis() as u64,
        "bridge: every far host answered"
    );
    // On an agent host the launcher spawns the agents only now.
    bootstrap.announce_ready()?;
    let world_pid = if plan.world_here {
        services::node_pid(&node, Role::World)
    } else {
        None
    };

    let deadline_ns = scenario.liveness_deadline_ms.max(1) * 1_000_000;
    // An agent host waits longer for the world's host than the world waits for its agents,
    // so that a link back in time finds them there to rejoin.
    let world_deadline_ns = scenario.link_deadline_ms.max(1) * 1_000_000;
    let mut lost: Vec<String> = Vec::new();
    let mut last_beat = Instant::now();
    let mut partition = LinkFaults::new(&scenario, &plan);
    let mut scratch = Scratch::default();
    let mut sleeper = Sleeper::default();
    let result = loop {
        // A delay fault holds batches, a partition waits for its end tick: wake often.
        let nap = if shared
            .delay_us
            .iter()
            .any(|d| d.load(Ordering::Relaxed) > 0)
            || shared.partitioned.load(Ordering::Relaxed) != 0
        {
            Duration::from_micros(200)
        } else {
            Duration::from_millis(10)
        };
        out.sleep(&mut sleeper, nap)?;
        let tick = out.collect(&plan, &mut frames, &sent_sense, &mut scratch, &mut sleeper)?;
        if let Some(t) = tick {
            partition.at_tick(t, &shared);
        }
        if last_beat.elapsed() >= HEARTBEAT {
            last_beat = Instant::now();
            for &h in &plan.peers {
                frames.push((h, Frame::Heartbeat));
            }
        }
        send(&mut frames, &shared)?;
        let now = monotonic_ns();
        let mut world_lost = None;
        for &h in &plan.peers {
            let heard = shared.last_heard[h].load(Ordering::Relaxed);
            let silent = now.saturating_sub(heard);
            let cut = shared.partitioned.load(Ordering::Relaxed) & (1 << h) != 0;
            let limit = if h == plan.world_host {
                world_deadline_ns
            } else {
                deadline_ns
            };
            if (silent > limit || cut) && !lost.contains(&hosts.hosts[h].name) {
                if cut && silent <= limit {
                    continue;
                }
                lost.push(hosts.hosts[h].name.clone());
                if h == plan.world_host {
                    world_lost = Some(BridgeError::WorldLost {
                        host: hosts.hosts[h].name.clone(),
                        endpoint: hosts.hosts[h].endpoint.clone(),
                        silent_ms: silent / 1_000_000,
                    });
                } else {
                    tracing::warn!(
                        "bridge: host {:?} at {} silent for {} ms; the world removes its agents",
                        hosts.hosts[h].name,
                        hosts.hosts[h].endpoint,
                        silent / 1_000_000
                    );
                }
            }
        }
        if let Some(e) = world_lost {
            break Err(e);
        }
        if plan.world_here {
            let world_gone = world_pid.is_none_or(|p| !services::pid_alive(p));
            if world_gone || node.wait(Duration::ZERO).is_err() {
                // Everything the world published before it ended is out; tell the far hosts.
                out.collect(&plan, &mut frames, &sent_sense, &mut scratch, &mut sleeper)?;
                for &h in &plan.peers {
                    frames.push((h, Frame::WorldEnded));
                }
                send(&mut frames, &shared)?;
                break Ok(());
            }
        } else if shared.world_ended.load(Ordering::Relaxed) {
            // Let the agents read their STOP samples before the "world" they watch goes.
            std::thread::sleep(Duration::from_millis(200));
            break Ok(());
        } else if node.wait(Duration::ZERO).is_err() {
            break Ok(());
        }
    };
    stop_inbound(&shared);
    let inbound = inbound
        .join()
        .map_err(|_| BridgeError::Inbound("panicked".into()))?
        .map_err(BridgeError::Inbound)?;
    // Give Zenoh a moment to flush the last batch before the session closes.
    std::thread::sleep(Duration::from_millis(50));
    drop(publishers);
    let _ = session.close().wait();
    let report = BridgeReport {
        host: opts.host.clone(),
        batches_out,
        batches_in: inbound.batches,
        frames_out,
        frames_in: inbound.frames,
        bytes_out,
        bytes_in: inbound.bytes,
        network: Some(inbound.network.stats()).filter(|h| h.count > 0),
        round_trip: Some(inbound.round_trip.stats()).filter(|h| h.count > 0),
        cpu_ms: cpu_ms(),
        max_rss_kib: max_rss_kib(),
        lost,
    };
    if let Ok(bytes) = postcard::to_allocvec(&report) {
        let _ = vtolflock_common::run::write_private(&report_path(run), &bytes);
    }
    result.map(|()| report)
}

/// The link faults of this bridge (world's host only), by tick.
struct LinkFaults {
    /// (host, from tick, until tick or None).
    partitions: Vec<(usize, u64, Option<u64>)>,
    /// (host, from tick, until tick or None, delay µs).
    delays: Vec<(usize, u64, Option<u64>, u64)>,
}

impl LinkFaults {
    fn new(s: &Scenario, plan: &RoutePlan) -> Self {
        let partitions = if plan.world_here {
            s.faults
                .iter()
                .filter_map(|f| match (f.kind, f.target) {
                    (FaultKind::Partition, FaultTarget::Host(h)) => {
                        Some((h as usize, f.tick, f.duration_ticks.map(|d| f.tick + d)))
                    }
                    _ => None,
                })
                .collect()
        } else {
            Vec::new()
        };
        let delays = if plan.world_here {
            s.faults
                .iter()
                .filter_map(|f| match (f.kind, f.target) {
                    (FaultKind::Delay, FaultTarget::Host(h)) => Some((
                        h as usize,
                        f.tick,
                        f.duration_ticks.map(|d| f.tick + d),
                        f.wall_ms.unwrap_or(0) * 1000,
                    )),
                    _ => None,
                })
                .collect()
        } else {
            Vec::new()
        };
        Self { partitions, delays }
    }

    /// Cuts (or mends) the links whose partitions are in force at `tick`: from the first
    /// sample of the fault's tick on, nothing crosses either way, heartbeats included.
    fn at_tick(&mut self, tick: u64, shared: &Shared) {
        let mut mask = 0u64;
        for &(h, from, until) in &self.partitions {
            if tick >= from && until.is_none_or(|u| tick < u) {
                mask |= 1 << h;
            }
        }
        for (h, d) in shared.delay_us.iter().enumerate() {
            let us = self
                .delays
                .iter()
                .filter(|&&(dh, from, until, _)| {
                    dh == h && tick >= from && until.is_none_or(|u| tick < u)
                })
                .map(|&(_, _, _, us)| us)
                .max()
                .unwrap_or(0);
            d.store(us, Ordering::Relaxed);
        }
        let before = shared.partitioned.swap(mask, Ordering::Relaxed);
        if before != mask {
            tracing::warn!(tick, cut = mask, was = before, "bridge: partition fault");
        }
    }
}

/// The out direction's local ports.
struct Outbound<S: TransportService> {
    /// World's host: far agents' sense subscribers and wake listeners, by `remote_agents`.
    sense: Vec<(
        u32,
        usize,
        iceoryx2::port::subscriber::Subscriber<S, SenseMsg, ()>,
    )>,
    agent_wake: Vec<iceoryx2::port::listener::Listener<S>>,
    /// Both: world/wake (agent host: the agents' signals; world's host: a local agent has
    /// published, so its neighbour terms may be waiting).
    world_wake: iceoryx2::port::listener::Listener<S>,
    neighbours: Vec<(
        u32,
        iceoryx2::port::subscriber::Subscriber<S, NeighbourMsg, ()>,
    )>,
    waypoint: Option<iceoryx2::port::subscriber::Subscriber<S, WaypointMsg, ()>>,
    /// Agent host: this host's agents' commands, one subscriber each.
    command: Vec<iceoryx2::port::subscriber::Subscriber<S, CommandMsg, ()>>,
    /// World's host: the world's progress (the tick, for partitions once no far agent is
    /// sent anything).
    status: Option<iceoryx2::port::subscriber::Subscriber<S, StatusMsg, ()>>,
}

/// How the out thread sleeps between local wake-ups, and what its sleeps received.
///
/// A futex-word listener has no file descriptor, so no WaitSet can watch several of them
/// (see `vtolflock_common::transport`); the bridge sleeps on one listener, the one whose
/// wake-up comes last in a tick, and reads the others after every wake-up. On an agent host
/// that is `world/wake` (the only one). On the world's host it is a far agent's wake-up:
/// the world wakes agents from the highest index down, so the lowest-indexed far agent that
/// is still woken is the last; when a removal stops its wake-ups, the next sleep times out
/// once and the lowest far agent woken since takes its place. The same code serves both
/// transports.
#[derive(Default)]
struct Sleeper {
    /// World's host: index into `Outbound::agent_wake` of the listener slept on.
    primary: usize,
    /// Tick wake-ups received but not yet forwarded, by `Outbound::agent_wake` index.
    ticks: Vec<u64>,
    /// `world/wake` signals received but not yet forwarded: (event id, count).
    signals: Vec<(u32, u64)>,
}

impl Sleeper {
    fn tick(&mut self, k: usize, e: EventActivation) {
        if Signal::from(e.id) == Signal::Tick {
            if self.ticks.len() <= k {
                self.ticks.resize(k + 1, 0);
            }
            self.ticks[k] += e.count;
        }
    }

    fn signal(&mut self, e: EventActivation) {
        let id = e.id.as_value() as u32;
        match self.signals.iter_mut().find(|(s, _)| *s == id) {
            Some((_, c)) => *c += e.count,
            None => self.signals.push((id, e.count)),
        }
    }
}

/// Scratch of [`Outbound::collect`], reused.
#[derive(Default)]
struct Scratch {
    held: Vec<(usize, Frame)>,
    ticks: Vec<(usize, Frame)>,
}

impl<S: TransportService> Outbound<S> {
    fn new(
        node: &iceoryx2::node::Node<S>,
        sizing: Sizing,
        s: &Scenario,
        plan: &RoutePlan,
    ) -> Result<Self, BridgeError> {
        let mut sense = Vec::new();
        let mut agent_wake = Vec::new();
        for &(id, h) in &plan.remote_agents {
            sense.push((id, h, services::sense(node, sizing, id)?.subscriber()?));
            agent_wake.push(services::agent_wake(node, sizing, id)?.listener()?);
        }
        let world_wake = services::world_wake(node, sizing)?.listener()?;
        let mut neighbours = Vec::new();
        for (id, _) in &plan.neighbours_out {
            neighbours.push((*id, services::neighbour(node, sizing, *id)?.subscriber()?));
        }
        let waypoint = if plan.world_here && s.mission.is_some() {
            Some(services::waypoint(node, sizing)?.subscriber()?)
        } else {
            None
        };
        let mut command = Vec::new();
        if !plan.world_here {
            for &id in &plan.local_agents {
                command.push(services::command(node, sizing, id)?.subscriber()?);
            }
        }
        let status = if plan.world_here {
            Some(services::status(node)?.subscriber()?)
        } else {
            None
        };
        Ok(Self {
            status,
            sense,
            agent_wake,
            world_wake,
            neighbours,
            waypoint,
            command,
        })
    }

    /// Sleeps until the next local wake-up or `nap`, keeping what it received in `sleeper`.
    fn sleep(&self, sleeper: &mut Sleeper, nap: Duration) -> Result<(), BridgeError> {
        if self.agent_wake.is_empty() {
            self.world_wake
                .timed_wait(|e| sleeper.signal(e), nap)
                .map_err(|e| port_err("world wake")(&e))?;
        } else {
            let k = sleeper.primary.min(self.agent_wake.len() - 1);
            self.agent_wake[k]
                .timed_wait(|e| sleeper.tick(k, e), nap)
                .map_err(|e| port_err("agent wake")(&e))?;
        }
        Ok(())
    }

    /// Reads everything waiting and appends the frames to send, in the order the tick
    /// protocol needs: what was published first goes first. Returns the newest tick
    /// seen (world's host).
    ///
    /// A sample visible now was published before anything published later, so reading the
    /// later kind first (sense, commands) and the earlier kind after (neighbour terms,
    /// waypoints) and sending the earlier kind first never lets a tick-k sense sample
    /// overtake the tick k−1 terms it runs on.
    fn collect(
        &self,
        plan: &RoutePlan,
        frames: &mut Vec<(usize, Frame)>,
        sent_sense: &std::sync::Mutex<Vec<(u32, u64, u64)>>,
        scratch: &mut Scratch,
        sleeper: &mut Sleeper,
    ) -> Result<Option<u64>, BridgeError> {
        let mut newest = None;
        // 1. Wake-ups and signals (they follow the samples they announce).
        for (k, l) in self.agent_wake.iter().enumerate() {
            l.try_wait(|e| sleeper.tick(k, e))
                .map_err(|e| port_err("agent wake")(&e))?;
        }
        self.world_wake
            .try_wait(|e| sleeper.signal(e))
            .map_err(|e| port_err("world wake")(&e))?;
        let woken = |k: usize| sleeper.ticks.get(k).copied().unwrap_or(0) > 0;
        if !woken(sleeper.primary)
            && let Some(k) = (0..self.agent_wake.len()).find(|&k| woken(k))
        {
            // The primary is no longer woken (removed): sleep on the last one that is.
            sleeper.primary = k;
        }
        for (k, count) in sleeper.ticks.iter_mut().enumerate() {
            if *count > 0 {
                let (id, h, _) = &self.sense[k];
                scratch.ticks.push((
                    *h,
                    Frame::Tick {
                        agent_id: *id,
                        count: *count,
                    },
                ));
                *count = 0;
            }
        }
        let signals = std::mem::take(&mut sleeper.signals);
        // 2. The later kind: sense samples (world's host) or commands (agent host).
        for (id, h, sub) in &self.sense {
            while let Some(s) = sub.receive().map_err(|e| port_err("sense")(&e))? {
                let m = s.payload();
                newest = Some(newest.unwrap_or(0).max(m.tick));
                if let Ok(mut sent) = sent_sense.lock() {
                    sent.retain(|(a, _, _)| a != id);
                    sent.push((*id, m.tick, monotonic_ns()));
                }
                scratch.held.push((*h, Frame::Sense(m.into())));
            }
        }
        for sub in &self.command {
            while let Some(c) = sub.receive().map_err(|e| port_err("command")(&e))? {
                scratch
                    .held
                    .push((plan.world_host, Frame::Command(c.payload().into())));
            }
        }
        if let Some(sub) = &self.status {
            while let Some(m) = sub.receive().map_err(|e| port_err("status")(&e))? {
                if m.payload().tick > 0 {
                    newest = Some(newest.unwrap_or(0).max(m.payload().tick));
                }
            }
        }
        // 3. The earlier kind, straight out.
        if let Some(sub) = &self.waypoint {
            let to = plan.waypoint_targets();
            while let Some(w) = sub.receive().map_err(|e| port_err("waypoint")(&e))? {
                for &h in &to {
                    frames.push((h, Frame::Waypoint(w.payload().into())));
                }
            }
        }
        for (id, sub) in &self.neighbours {
            while let Some(n) = sub.receive().map_err(|e| port_err("neighbour")(&e))? {
                // A local agent's terms of tick k: the world is at k at least. While a cut
                // keeps every far agent out, this (every tick) and the world's status (every
                // 256 ticks, at most 10 Hz) are how the bridge follows the ticks.
                if plan.world_here {
                    newest = Some(newest.unwrap_or(0).max(n.payload().tick));
                }
                for &h in plan.neighbour_targets(*id) {
                    frames.push((h, Frame::Neighbour(n.payload().into())));
                }
            }
        }
        frames.append(&mut scratch.held);
        frames.append(&mut scratch.ticks);
        if !plan.world_here {
            for (id, count) in signals {
                frames.push((plan.world_host, Frame::WorldSignal { id, count }));
            }
        }
        Ok(newest)
    }
}

/// The in direction: batches from Zenoh, republished locally in order.
fn inbound_loop<S: TransportService>(
    run: &RunId,
    s: &Scenario,
    plan: &RoutePlan,
    subscriber: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    shared: &Shared,
    sent_sense: &std::sync::Mutex<Vec<(u32, u64, u64)>>,
    ready: &std::sync::mpsc::Sender<Result<(), String>>,
) -> Result<Inbound, BridgeError> {
    let made = (|| -> Result<_, BridgeError> {
        let node = services::node::<S>(run, Role::Tool("bridge-in"))?;
        let sizing = Sizing::of(s);
        let mut sense = Vec::new();
        let mut wake = Vec::new();
        for &id in &plan.local_agents {
            sense.push((id, services::sense(&node, sizing, id)?.publisher()?));
            wake.push(services::agent_wake(&node, sizing, id)?.notifier()?);
        }
        let mut neighbours = Vec::new();
        for &id in &plan.neighbours_in {
            neighbours.push((id, services::neighbour(&node, sizing, id)?.publisher()?));
        }
        // One command publisher per far agent, on that agent's service, as if it were here.
        let mut command = Vec::new();
        for &(id, _) in &plan.remote_agents {
            command.push((id, services::command(&node, sizing, id)?.publisher()?));
        }
        let world_wake = if plan.world_here {
            Some(services::world_wake(&node, sizing)?.notifier()?)
        } else {
            None
        };
        let waypoint = if !plan.world_here && s.mission.is_some() {
            Some(services::waypoint(&node, sizing)?.publisher()?)
        } else {
            None
        };
        Ok((node, sense, wake, neighbours, command, world_wake, waypoint))
    })();
    let (_node, sense, wake, neighbours, command, world_wake, waypoint) = match made {
        Ok(v) => {
            let _ = ready.send(Ok(()));
            v
        }
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return Err(e);
        }
    };
    let pid = std::process::id();
    let mut stats = Inbound {
        batches: 0,
        frames: 0,
        bytes: 0,
        network: HopRecorder::new().map_err(|e| BridgeError::Inbound(e.to_string()))?,
        round_trip: HopRecorder::new().map_err(|e| BridgeError::Inbound(e.to_string()))?,
    };
    let mut next_seq: Vec<u64> = vec![0; shared.last_heard.len()];
    while !shared.stop.load(Ordering::Relaxed) {
        let sample = match subscriber.recv_timeout(Duration::from_millis(20)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(e) => return Err(BridgeError::Inbound(e.to_string())),
        };
        let now = monotonic_ns();
        let bytes = sample.payload().to_bytes();
        let batch = match Batch::from_bytes(&bytes) {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!("bridge: refused a batch on {}: {e}", sample.key_expr());
                continue;
            }
        };
        let from = batch.from as usize;
        if from >= shared.last_heard.len()
            || shared.partitioned.load(Ordering::Relaxed) & (1 << from) != 0
        {
            continue;
        }
        // A delay fault on this link holds the batch here too (the other way).
        let delay = shared.delay_us[from].load(Ordering::Relaxed);
        let now = if delay > 0 {
            let due = now + delay * 1000;
            while monotonic_ns() < due {
                std::thread::sleep(Duration::from_nanos(due.saturating_sub(monotonic_ns())));
            }
            monotonic_ns()
        } else {
            now
        };
        shared.last_heard[from].store(now, Ordering::Relaxed);
        if batch.seq != next_seq[from] && next_seq[from] != 0 {
            tracing::warn!(
                "bridge: batches {}..{} from host {from} lost",
                next_seq[from],
                batch.seq
            );
        }
        next_seq[from] = batch.seq + 1;
        stats.batches += 1;
        stats.bytes += bytes.len() as u64;
        stats.frames += batch.frames.len() as u64;
        stats.network.record_since(batch.sent_ns, now);
        for frame in &batch.frames {
            match frame {
                Frame::Sense(m) => {
                    if let Some((_, p)) = sense.iter().find(|(id, _)| *id == m.agent_id) {
                        p.loan_uninit()
                            .map_err(|e| port_err("sense")(&e))?
                            .write_payload(SenseMsg::from(m))
                            .send()
                            .map_err(|e| port_err("sense")(&e))?;
                    }
                }
                Frame::Tick { agent_id, count } => {
                    if let Some(at) = sense.iter().position(|(id, _)| id == agent_id) {
                        for _ in 0..*count {
                            wake[at]
                                .notify_with_custom_event_id(Signal::Tick.id())
                                .map_err(|e| port_err("agent wake")(&e))?;
                        }
                    }
                }
                Frame::Neighbour(m) => {
                    if let Some((_, p)) = neighbours.iter().find(|(id, _)| *id == m.sender_id) {
                        p.loan_uninit()
                            .map_err(|e| port_err("neighbour")(&e))?
                            .write_payload(NeighbourMsg::from(m))
                            .send()
                            .map_err(|e| port_err("neighbour")(&e))?;
                    }
                }
                Frame::Command(c) => {
                    if let Some((_, p)) = command.iter().find(|(id, _)| *id == c.agent_id) {
                        if let Ok(sent) = sent_sense.lock()
                            && let Some(&(_, _, at)) = sent
                                .iter()
                                .find(|(a, t, _)| *a == c.agent_id && *t == c.tick)
                        {
                            stats.round_trip.record_since(at, now);
                        }
                        p.loan_uninit()
                            .map_err(|e| port_err("command")(&e))?
                            .write_payload(c.to_msg(pid))
                            .send()
                            .map_err(|e| port_err("command")(&e))?;
                    }
                }
                Frame::WorldSignal { id, count } => {
                    if let Some(n) = &world_wake {
                        for _ in 0..*count {
                            n.notify_with_custom_event_id(iceoryx2::prelude::EventId::new(
                                *id as usize,
                            ))
                            .map_err(|e| port_err("world wake")(&e))?;
                        }
                    }
                }
                Frame::Waypoint(w) => {
                    if let Some(p) = &waypoint {
                        p.loan_uninit()
                            .map_err(|e| port_err("waypoint")(&e))?
                            .write_payload(WaypointMsg::from(w))
                            .send()
                            .map_err(|e| port_err("waypoint")(&e))?;
                    }
                }
                Frame::Heartbeat => {}
                Frame::WorldEnded => shared.world_ended.store(true, Ordering::Relaxed),
            }
        }
    }
    Ok(stats)
}

fn cpu_ms() -> u64 {
    // SAFETY: getrusage fills the struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let ms = |t: libc::timeval| t.tv_sec as u64 * 1000 + t.tv_usec as u64 / 1000;
    ms(u.ru_utime) + ms(u.ru_stime)
}

fn max_rss_kib() -> u64 {
    // SAFETY: as above.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    u.ru_maxrss.max(0) as u64
}
