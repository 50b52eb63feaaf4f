//! The agent process: sense in, neighbour errors out and in, command out, once per tick.
//! All numbers come from [`crate::core::AgentCore`]; this module only moves them.

use crate::control::ErrorTerms;
use crate::core::{AgentCore, AgentCoreError};
use std::time::Duration;
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::events::Signal;
use vtolflock_common::latency::{AgentExitFile, HopRecorder, LatencyError};
use vtolflock_common::messages::{
    CommandMsg, CommandStatus, NeighbourMsg, REMOVED_WORDS, SENSE_FLAG_REMOVED, SENSE_FLAG_STOP,
    SENSE_FLAG_WELCOME, WaypointMsg, is_removed, monotonic_ns,
};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{self, ServiceError, Sizing, port_err};
use vtolflock_common::vehicle::VehicleState;
use vtolflock_common::wake::{Next, WakePlan, pin_to_cpu};

#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub id: u32,
    /// How long to wait for the launcher's scenario.
    pub bootstrap_timeout: Duration,
    /// Between ticks, how often to check that the world is still alive.
    pub watchdog: Duration,
    /// Test hook: sleep this long in every tick, to provoke deadline misses.
    pub test_delay: Duration,
    /// Test hook: publish NaN error terms to the neighbours at this tick (a hostile sender).
    pub test_nan_tick: Option<u64>,
    /// Test hook: wait this long before reporting ready (a slow start-up).
    pub test_startup_delay: Duration,
}

/// How an agent process ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// The world ended the run.
    Stopped { ticks: u64 },
    /// SIGINT or SIGTERM.
    Terminated { ticks: u64 },
}

#[derive(Debug, thiserror::Error)]
pub enum AgentProcessError {
    #[error(transparent)]
    Bootstrap(#[from] BootstrapError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Core(#[from] AgentCoreError),
    #[error("agent {id}: the world process (pid {pid}) is gone; stopping at tick {tick}")]
    WorldGone { id: u32, pid: i32, tick: u64 },
    #[error(transparent)]
    Latency(#[from] LatencyError),
    #[error("agent {id}: no world node in this run")]
    NoWorld { id: u32 },
}

/// Counters reported at exit, never logged per tick.
#[derive(Debug, Default, Clone, Copy)]
pub struct AgentCounters {
    pub ticks: u64,
    pub dropped_non_finite: u64,
    pub ignored_strangers: u64,
    /// Real time: sense samples passed over because a newer one was waiting.
    pub skipped_ticks: u64,
    /// Times the world took this agent out and it asked to rejoin.
    pub rejoins: u64,
}

/// Runs agent `opts.id` of run `run` until the world stops it.
///
/// # Errors
/// [`AgentProcessError`] for set-up failures, protocol errors and a vanished world.
pub fn run(
    run: &RunId,
    opts: &AgentOptions,
) -> Result<(AgentExit, AgentCounters), AgentProcessError> {
    let id = opts.id;
    let node = services::node::<services::Ipc>(run, Role::Agent(id))?;
    // Installs iceoryx2's SIGINT/SIGTERM handler before anything can block.
    let _ = node.wait(Duration::ZERO);
    let (scenario, _bootstrap) = receive_scenario(&node, opts.bootstrap_timeout)?;
    let mut core = AgentCore::new(&scenario, id)?;
    let sizing = Sizing::of(&scenario);
    let world_pid =
        services::node_pid(&node, Role::World).ok_or(AgentProcessError::NoWorld { id })?;
    let index = scenario
        .index_of(id)
        .ok_or(AgentCoreError::UnknownId { id })?;
    let plan = WakePlan::new(scenario.agents.len(), &scenario.transport);
    if let Some(cpu) = plan.cpu_of_agent(index)
        && let Err(e) = pin_to_cpu(cpu)
    {
        tracing::warn!("agent {id}: cannot pin to CPU {cpu} ({e}); running unpinned");
    }

    let sense = services::sense(&node, sizing, id)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("sense")(&e))?;
    let wake = services::agent_wake(&node, sizing, id)?
        .listener_builder()
        .create()
        .map_err(|e| port_err("agent wake")(&e))?;
    let own_out = services::neighbour(&node, sizing, id)?
        .publisher_builder()
        .create()
        .map_err(|e| port_err("neighbour")(&e))?;
    // One subscriber per graph neighbour for the whole run: a neighbour that leaves and
    // rejoins (a new process, a new publisher) reaches the same subscriber again.
    let mut inbox = Vec::with_capacity(core.graph_neighbour_ids().len());
    for &j in core.graph_neighbour_ids() {
        inbox.push((
            j,
            services::neighbour(&node, sizing, j)?
                .subscriber_builder()
                .create()
                .map_err(|e| port_err("neighbour")(&e))?,
        ));
    }
    let waypoints = match scenario.mission {
        Some(_) => Some(
            services::waypoint(&node, sizing)?
                .subscriber_builder()
                .create()
                .map_err(|e| port_err("waypoint")(&e))?,
        ),
        None => None,
    };
    let mut early: Vec<Option<(u64, ErrorTerms)>> = vec![None; inbox.len()];
    let mut lookahead: Option<vtolflock_common::messages::SenseMsg> = None;
    let mut pending_waypoint: Option<WaypointMsg> = None;
    let command = services::command(&node, sizing)?
        .publisher_builder()
        .create()
        .map_err(|e| port_err("command")(&e))?;
    let world = services::world_wake(&node, sizing)?
        .notifier_builder()
        .create()
        .map_err(|e| port_err("world wake")(&e))?;
    // Notifiers of the chain members after this one, made when first needed: normally only
    // the next; a later one once the members between are out of the flock.
    let mut successors: Vec<(usize, iceoryx2::port::notifier::Notifier<services::Ipc>)> =
        Vec::with_capacity(1);
    if let Next::Agent(j) = plan.next(index) {
        successors.push((
            j,
            services::agent_wake(&node, sizing, scenario.agents[j].id)?
                .notifier_builder()
                .create()
                .map_err(|e| port_err("agent wake")(&e))?,
        ));
    }
    // Hands the tick on: to the next agent of this chain still in the flock, or back to the
    // world. A newcomer's first tick goes straight to the world: the chain went round it.
    let mut pass_on = |mask: &[u64; REMOVED_WORDS], welcome: bool| -> Result<(), ServiceError> {
        let next = if welcome {
            Next::World
        } else {
            plan.next_present(index, |j| !is_removed(mask, j))
        };
        let Next::Agent(j) = next else {
            return world
                .notify_with_custom_event_id(Signal::Command.id())
                .map(|_| ())
                .map_err(|e| port_err("world wake")(&e));
        };
        let at = match successors.iter().position(|(a, _)| *a == j) {
            Some(at) => at,
            None => {
                let n = services::agent_wake(&node, sizing, scenario.agents[j].id)?
                    .notifier_builder()
                    .create()
                    .map_err(|e| port_err("agent wake")(&e))?;
                successors.push((j, n));
                successors.len() - 1
            }
        };
        successors[at]
            .1
            .notify_with_custom_event_id(Signal::Tick.id())
            .map(|_| ())
            .map_err(|e| port_err("agent wake")(&e))
    };

    let send_command =
        |tick: u64, status: CommandStatus, thrust: f64, moment: f64| -> Result<(), ServiceError> {
            let msg = CommandMsg {
                tick,
                send_ns: monotonic_ns(),
                agent_id: id,
                status: status as u32,
                pid: std::process::id(),
                _reserved: 0,
                thrust,
                moment,
            };
            let sample = command.loan_uninit().map_err(|e| port_err("command")(&e))?;
            sample
                .write_payload(msg)
                .send()
                .map_err(|e| port_err("command")(&e))?;
            Ok(())
        };
    // Anything but a normal command goes straight to the world, whatever the chain.
    let alert_world = |signal: Signal| {
        world
            .notify_with_custom_event_id(signal.id())
            .map(|_| ())
            .map_err(|e| port_err("world wake")(&e))
    };
    std::thread::sleep(opts.test_startup_delay);
    // Ready: all ports exist, so every neighbour's tick-0 message will reach us.
    send_command(u64::MAX, CommandStatus::Ok, 0.0, 0.0)?;
    alert_world(Signal::Ready)?;

    let mut counters = AgentCounters::default();
    let mut last_tick = 0;
    let mut tokens: u64 = 0;
    let spin = scenario.transport.spin();
    let realtime = scenario.mode == vtolflock_common::scenario::Mode::Realtime;
    let mut sense_hop = HopRecorder::new()?;
    let mut neighbour_hop = HopRecorder::new()?;
    loop {
        // One Tick token per tick: in a chain a sense sample may already be waiting before
        // the predecessor has finished that tick, and using it early would hand the tick on
        // twice. The token, not the sample's presence, says when it is this agent's turn.
        services::spin_then_wait(
            &wake,
            |e| {
                if Signal::from(e.id) == Signal::Tick {
                    tokens += e.count;
                }
            },
            spin,
            opts.watchdog,
            "agent wake",
        )?;
        let mut worked = false;
        while tokens > 0 {
            let next = match lookahead.take() {
                Some(m) => Some(m),
                None => sense
                    .receive()
                    .map_err(|e| port_err("sense")(&e))?
                    .map(|s| *s.payload()),
            };
            let Some(mut msg) = next else {
                tokens = 0;
                break;
            };
            tokens -= 1;
            // One sample of lookahead: behind a tick this process was frozen in may wait the
            // world's notice that it was taken out; the stale tick is then not run. A
            // sample of the next tick waits for its own token.
            if let Some(peek) = sense
                .receive()
                .map_err(|e| port_err("sense")(&e))?
                .map(|s| *s.payload())
            {
                if peek.flags & (SENSE_FLAG_REMOVED | SENSE_FLAG_STOP) != 0 {
                    msg = peek;
                    tokens = tokens.saturating_sub(1);
                } else {
                    lookahead = Some(peek);
                }
            }
            if realtime {
                // Behind the wall clock: only the newest tick matters.
                if let Some(newer) = lookahead.take() {
                    msg = newer;
                    tokens = tokens.saturating_sub(1);
                    counters.skipped_ticks += 1;
                }
                while let Some(newer) = sense.receive().map_err(|e| port_err("sense")(&e))? {
                    msg = *newer.payload();
                    tokens = tokens.saturating_sub(1);
                    counters.skipped_ticks += 1;
                }
            }
            worked = true;
            sense_hop.record_since(msg.send_ns, monotonic_ns());
            if msg.flags & SENSE_FLAG_STOP != 0 {
                let link = core.link_counters();
                let file = AgentExitFile {
                    dropped_non_finite: counters.dropped_non_finite,
                    ignored_strangers: counters.ignored_strangers,
                    link_dropped: link.dropped,
                    link_delayed: link.delayed,
                    rejoins: counters.rejoins,
                    stale_ticks: core.stale_ticks(),
                    ..AgentExitFile::default()
                };
                write_exit_file(run, id, file, &sense_hop, &neighbour_hop);
                return Ok((
                    AgentExit::Stopped {
                        ticks: counters.ticks,
                    },
                    counters,
                ));
            }
            if msg.flags & SENSE_FLAG_REMOVED != 0 {
                // Taken out while frozen: ask to rejoin, and wait for the welcome.
                counters.rejoins += 1;
                tracing::warn!(
                    id,
                    tick = msg.tick,
                    "taken out of the flock; asking to rejoin"
                );
                send_command(u64::MAX, CommandStatus::Ok, 0.0, 0.0)?;
                alert_world(Signal::Ready)?;
                continue;
            }
            let present = |nid: u32| {
                scenario
                    .index_of(nid)
                    .is_some_and(|j| !is_removed(&msg.removed, j))
            };
            if msg.flags & SENSE_FLAG_WELCOME != 0 {
                core.rejoin(msg.tick, present, msg.reference);
                tracing::info!(id, tick = msg.tick, "joined the flock");
            }
            // Neighbours the world removed drop out, and those it took back come in again,
            // with whatever they already sent for their first tick back.
            for (slot, &(nid, _)) in inbox.iter().enumerate() {
                if present(nid) {
                    if core.add_neighbour(nid)
                        && let Some((t, terms)) = early[slot].take()
                    {
                        core.accept(nid, t, terms)?;
                    }
                } else {
                    core.remove_neighbour(nid);
                    early[slot] = None;
                }
            }
            let state = VehicleState::from_array(msg.state);
            if !state.is_finite() {
                counters.dropped_non_finite += 1;
                continue;
            }
            for (slot, (nid, sub)) in inbox.iter().enumerate() {
                while let Some(s) = sub.receive().map_err(|e| port_err("neighbour")(&e))? {
                    let m = *s.payload();
                    if !m.is_finite() {
                        counters.dropped_non_finite += 1;
                        continue;
                    }
                    if m.sender_id != *nid {
                        counters.ignored_strangers += 1;
                        continue;
                    }
                    let terms = ErrorTerms {
                        position_error: m.position_error,
                        velocity_error: m.velocity_error,
                        virtual_velocity_error: m.virtual_velocity_error,
                    };
                    neighbour_hop.record_since(m.send_ns, monotonic_ns());
                    if core.neighbour_ids().binary_search(nid).is_err() {
                        // From a neighbour not (yet) back: one of its first tick back counts
                        // once it is; anything older is from before it left.
                        if m.tick >= msg.tick && m.tick != u64::MAX {
                            early[slot] = Some((m.tick, terms));
                        }
                        continue;
                    }
                    core.accept(m.sender_id, m.tick, terms)?;
                }
            }
            let tick = msg.tick;
            if let Some(sub) = &waypoints {
                // The world waits for the planner's waypoint of tick k before it publishes
                // sense k, so it is here now; one of a later tick waits for its tick.
                while let Some(w) = sub.receive().map_err(|e| port_err("waypoint")(&e))? {
                    let w = *w.payload();
                    if w.tick != u64::MAX && w.target.iter().all(|v| v.is_finite()) {
                        pending_waypoint = Some(w);
                    }
                }
                if let Some(w) = pending_waypoint.filter(|w| w.tick <= tick) {
                    core.set_waypoint(w.target);
                    pending_waypoint = None;
                }
            }
            last_tick = tick;
            let result = core.tick(tick, &state);
            if !opts.test_delay.is_zero() {
                std::thread::sleep(opts.test_delay);
            }
            match result {
                Ok(out) => {
                    let mut p = out.published;
                    if opts.test_nan_tick == Some(tick) {
                        p.position_error[0] = f64::NAN;
                    }
                    let n = NeighbourMsg {
                        tick,
                        send_ns: monotonic_ns(),
                        sender_id: id,
                        _reserved: 0,
                        position_error: p.position_error,
                        velocity_error: p.velocity_error,
                        virtual_velocity_error: p.virtual_velocity_error,
                    };
                    own_out
                        .loan_uninit()
                        .map_err(|e| port_err("neighbour")(&e))?
                        .write_payload(n)
                        .send()
                        .map_err(|e| port_err("neighbour")(&e))?;
                    send_command(
                        tick,
                        CommandStatus::Ok,
                        out.inputs.thrust,
                        out.inputs.moment,
                    )?;
                    pass_on(&msg.removed, msg.flags & SENSE_FLAG_WELCOME != 0)?;
                    counters.ticks += 1;
                }
                Err(AgentCoreError::NonFinite { .. }) => {
                    send_command(tick, CommandStatus::Diverged, f64::NAN, f64::NAN)?;
                    alert_world(Signal::Command)?;
                }
                Err(e) => {
                    send_command(tick, CommandStatus::Failed, f64::NAN, f64::NAN)?;
                    alert_world(Signal::Command)?;
                    return Err(e.into());
                }
            }
        }
        if !worked {
            tracing::debug!(id, last_tick, "agent idle");
            if node.wait(Duration::ZERO).is_err() {
                return Ok((
                    AgentExit::Terminated {
                        ticks: counters.ticks,
                    },
                    counters,
                ));
            }
            if !services::pid_alive(world_pid) {
                return Err(AgentProcessError::WorldGone {
                    id,
                    pid: world_pid,
                    tick: last_tick,
                });
            }
        }
    }
}

/// Leaves this agent's counters and histograms for the launcher; a failure only costs the
/// figures.
fn write_exit_file(
    run: &RunId,
    id: u32,
    mut file: AgentExitFile,
    sense: &HopRecorder,
    neighbour: &HopRecorder,
) {
    if let (Ok(s), Ok(n)) = (sense.to_bytes(), neighbour.to_bytes()) {
        file.sense = s;
        file.neighbour = n;
    }
    if let Ok(bytes) = postcard::to_allocvec(&file) {
        let _ = vtolflock_common::run::write_private(&run.agent_latency_path(id), &bytes);
    }
}
