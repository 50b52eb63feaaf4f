//! The agent process: moves bytes between iceoryx2 and the [`AgentMachine`], which makes
//! every decision of the agent's side of the tick protocol.

use crate::core::AgentCoreError;
use crate::protocol::{AgentAction, AgentCounters, AgentInput, AgentMachine};
use std::time::Duration;
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::cpu::TickCpu;
use vtolflock_common::events::Signal;
use vtolflock_common::gang::Gang;
use vtolflock_common::latency::{AgentExitFile, HopRecorder, LatencyError};
use vtolflock_common::mailbox::{Channels, Inbox, Outbox, SampleTable};
use vtolflock_common::messages::{CommandMsg, NeighbourMsg, SenseMsg, monotonic_ns};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{self, EventPorts, PubSubPorts, ServiceError, Sizing, port_err};
use vtolflock_common::spin::WaitPolls;
use vtolflock_common::transport::TransportService;
use vtolflock_common::wake::pin_to_cpu;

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
    /// Test hook: publish no error terms to the neighbours at this tick (a lost message).
    pub test_silent_tick: Option<u64>,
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
    #[error("agent {id}: cannot open the gang wake-up segment: {source}")]
    Gang { id: u32, source: std::io::Error },
    #[error("agent {id}: cannot open the run's sample table: {source}")]
    Table { id: u32, source: std::io::Error },
}

/// Runs agent `opts.id` of run `run` until the world stops it.
///
/// # Errors
/// [`AgentProcessError`] for set-up failures, protocol errors and a vanished world.
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn run<S: TransportService>(
    run: &RunId,
    opts: &AgentOptions,
) -> Result<(AgentExit, AgentCounters), AgentProcessError> {
    let id = opts.id;
    let node = services::node::<S>(run, Role::Agent(id))?;
    // Installs iceoryx2's SIGINT/SIGTERM handler before anything can block.
    let _ = node.wait(Duration::ZERO);
    let (scenario, _bootstrap) = receive_scenario(&node, opts.bootstrap_timeout)?;
    let mut machine = AgentMachine::new(&scenario, id, std::process::id())?;
    let sizing = Sizing::of(&scenario);
    let world_pid =
        services::node_pid(&node, Role::World).ok_or(AgentProcessError::NoWorld { id })?;
    let index = scenario
        .index_of(id)
        .ok_or(AgentCoreError::UnknownId { id })?;
    let plan = vtolflock_common::wake::WakePlan::new(scenario.agents.len(), &scenario.transport);
    if let Some(cpu) = plan.cpu_of_agent(index)
        && let Err(e) = pin_to_cpu(cpu)
    {
        tracing::warn!("agent {id}: cannot pin to CPU {cpu} ({e}); running unpinned");
    }

    // Gang: this agent sleeps on its group's word (and the last word it saw), not on its
    // own listener. Read before Ready: the world bumps it only once every agent is ready.
    let mut gang = match plan.gang_of(index) {
        Some(group) => {
            let g = Gang::open(run).map_err(|source| AgentProcessError::Gang { id, source })?;
            let word = g.seq(group);
            Some((g, group, word))
        }
        None => None,
    };
    let table = SampleTable::open_if_used(run, &scenario)
        .map_err(|source| AgentProcessError::Table { id, source })?;
    let channels = Channels {
        node: &node,
        sizing,
        table: table.as_ref(),
    };
    let mut sense: Inbox<'_, S, SenseMsg> = channels.sense_in(index, id)?;
    let wake = services::agent_wake(&node, sizing, id)?.listener()?;
    let own_out: Outbox<'_, S, NeighbourMsg> = channels.neighbour_out(index, id)?;
    // One reader per graph neighbour for the whole run: a neighbour that leaves and
    // rejoins (a new process, a new publisher or ring writer) reaches the same reader again.
    let mut inbox: Vec<Inbox<'_, S, NeighbourMsg>> =
        Vec::with_capacity(machine.graph_neighbour_ids().len());
    for &j in machine.graph_neighbour_ids() {
        let at = scenario
            .index_of(j)
            .ok_or(AgentCoreError::UnknownId { id: j })?;
        inbox.push(channels.neighbour_in(at, j)?);
    }
    let waypoints = match scenario.mission {
        Some(_) => Some(services::waypoint(&node, sizing)?.subscriber()?),
        None => None,
    };
    let command: Outbox<'_, S, CommandMsg> = channels.command_out(index, id)?;
    let world = services::world_wake(&node, sizing)?.notifier()?;
    // Notifiers of the chain members after this one, made when first needed: normally only
    // the next; a later one once the members between are out of the flock.
    let mut successors: Vec<(usize, iceoryx2::port::notifier::Notifier<S>)> = Vec::with_capacity(1);
    // The usual successor's notifier now, before Ready: opening an event service takes
    // milliseconds, and made at tick 0 it would cost every chain member that in turn, in
    // series (≈ 0.3 s of tick 0 at N = 100, more than 250 steady ticks).
    if let vtolflock_common::wake::Next::Agent(j) = plan.next(index) {
        let n = services::agent_wake(&node, sizing, scenario.agents[j].id)?.notifier()?;
        successors.push((j, n));
    }
    let publish_command =
        |msg: CommandMsg, send_ns: u64| command.send(CommandMsg { send_ns, ..msg });

    std::thread::sleep(opts.test_startup_delay);
    let mut out: Vec<AgentAction> = Vec::with_capacity(8);
    machine.ready(&mut out);
    // Gang: the tail poll after the group's last answer of a tick, and whether this turn's
    // answer was that one ([`Gang::answer`]).
    let lockstep = scenario.mode == vtolflock_common::scenario::Mode::Lockstep;
    let mut polls = WaitPolls::new(
        scenario.transport.spin(),
        scenario.transport.tail_spin(lockstep),
    );
    let mut last_of_group = false;
    let mut sense_hop = HopRecorder::new()?;
    let mut neighbour_hop = HopRecorder::new()?;
    // A protocol error ends the agent, after the Failed command the machine sent for it.
    let mut failure: Option<AgentCoreError> = None;
    let mut cpu = TickCpu::new();
    loop {
        // One send stamp for what this turn publishes: a clock read is a cold vDSO page,
        // and the samples go out within a microsecond of each other.
        let mut stamp: Option<u64> = None;
        // Read in place, then cleared: a `drain` adds its drop, a function on a page of its own.
        for &action in &out {
            match action {
                AgentAction::Neighbour(n) => {
                    let mut n = NeighbourMsg {
                        send_ns: *stamp.get_or_insert_with(monotonic_ns),
                        ..n
                    };
                    if opts.test_nan_tick == Some(n.tick) {
                        n.position_error[0] = f64::NAN;
                    }
                    if opts.test_silent_tick == Some(n.tick) {
                        continue;
                    }
                    own_out.send(n)?;
                }
                AgentAction::Command(c) => {
                    if c.tick != u64::MAX && !opts.test_delay.is_zero() {
                        std::thread::sleep(opts.test_delay);
                        stamp = None;
                    }
                    publish_command(c, *stamp.get_or_insert_with(monotonic_ns))?;
                }
                AgentAction::WakeAgent { index: j } => {
                    let at = match successors.iter().position(|(a, _)| *a == j) {
                        Some(at) => at,
                        None => {
                            let n = services::agent_wake(&node, sizing, scenario.agents[j].id)?
                                .notifier()?;
                            successors.push((j, n));
                            successors.len() - 1
                        }
                    };
                    successors[at]
                        .1
                        .notify_with_custom_event_id(Signal::Tick.id())
                        .map_err(|e| port_err("agent wake")(&e))?;
                }
                AgentAction::WakeWorld(signal) => {
                    // Gang: an answer counts itself in, in its group (for the tail poll) and
                    // for the world; only the one the world waits for wakes it.
                    let mut counted_only = false;
                    if let (Signal::Command, Some((g, group, _))) = (signal, &gang) {
                        last_of_group = g.answer(*group);
                        counted_only = !g.arrive();
                    }
                    if !counted_only {
                        world
                            .notify_with_custom_event_id(signal.id())
                            .map_err(|e| port_err("world wake")(&e))?;
                    }
                }
                AgentAction::Stop => {
                    let c = machine.counters();
                    let link = machine.core().link_counters();
                    let file = AgentExitFile {
                        dropped_non_finite: c.dropped_non_finite,
                        ignored_strangers: c.ignored_strangers,
                        link_dropped: link.dropped,
                        link_delayed: link.delayed,
                        rejoins: c.rejoins,
                        stale_ticks: machine.core().stale_ticks(),
                        samples_lost: sense.lost() + inbox.iter().map(Inbox::lost).sum::<u64>(),
                        cpu_ns_per_tick: cpu.per_tick_ns(c.ticks),
                        ..AgentExitFile::default()
                    };
                    write_exit_file(run, id, file, &sense_hop, &neighbour_hop);
                    return Ok((AgentExit::Stopped { ticks: c.ticks }, c));
                }
            }
        }
        out.clear();
        if let Some(e) = failure {
            return Err(e.into());
        }
        let mut tokens = 0;
        // The wait is for the tick after the last one run.
        let tail = std::mem::take(&mut last_of_group);
        let budget = polls.budget(machine.last_tick().wrapping_add(1), tail);
        let caught = match &mut gang {
            // Each bump of the group's word is a turn handed over (the world sends no
            // listener event to a gang member).
            Some((g, group, word)) => {
                let (now, caught) = g.await_change(*group, *word, budget, opts.watchdog);
                if now != *word {
                    g.relay(*group, now);
                }
                tokens = u64::from(now.wrapping_sub(*word));
                *word = now;
                caught
            }
            None => {
                services::spin_then_wait(
                    &wake,
                    |e| {
                        if Signal::from(e.id) == Signal::Tick {
                            tokens += e.count;
                        }
                    },
                    budget,
                    opts.watchdog,
                    "agent wake",
                )?
                .caught
            }
        };
        polls.record(tail, budget, caught);
        // The samples' arrival, as this turn sees it: one clock read for all of them.
        let woke_ns = monotonic_ns();
        while let Some(s) = sense.receive()? {
            sense_hop.record_since(s.send_ns, woke_ns);
            machine.handle(AgentInput::Sense(&s), &mut out)?;
        }
        for (slot, reader) in inbox.iter_mut().enumerate() {
            while machine.awaits_neighbour(slot)
                && let Some(n) = reader.receive()?
            {
                neighbour_hop.record_since(n.send_ns, woke_ns);
                let input = AgentInput::Neighbour { slot, msg: &n };
                if let Err(e) = machine.handle(input, &mut out) {
                    failure = Some(e);
                }
            }
        }
        if let Some(sub) = &waypoints {
            while let Some(w) = sub.receive().map_err(|e| port_err("waypoint")(&e))? {
                machine.handle(AgentInput::Waypoint(w.payload()), &mut out)?;
            }
        }
        if tokens > 0 {
            if let Err(e) = machine.handle(AgentInput::Tick { count: tokens }, &mut out) {
                failure = Some(e);
            }
            cpu.start_after_first(machine.counters().ticks);
            continue;
        }
        tracing::debug!(id, last_tick = machine.last_tick(), "agent idle");
        if node.wait(Duration::ZERO).is_err() {
            let c = machine.counters();
            return Ok((AgentExit::Terminated { ticks: c.ticks }, c));
        }
        if !services::pid_alive(world_pid) {
            return Err(AgentProcessError::WorldGone {
                id,
                pid: world_pid,
                tick: machine.last_tick(),
            });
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
