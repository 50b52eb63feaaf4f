//! The in-process simulator: the world's, every agent's and the planner's protocol machines,
//! driven over in-memory queues in one thread. It keeps no protocol logic of its own: it
//! routes each machine's actions to the others as the services would (a sense sample to
//! its agent, an agent's terms to every graph neighbour, ...), carries out the launcher's
//! part of scripted faults on its own process table (kill, stop, continue, restart), and
//! runs on virtual time: when nothing can move, the clock jumps to the world's next
//! deadline, so watchdogs and liveness deadlines fire as they would, in no wall time.
//!
//! A lockstep multi-process run ends bit-identical to this, scripted faults included.
//! Restart policies are not simulated: when a process restarts after an unscripted failure
//! depends on wall time.

use std::collections::VecDeque;
use vtolflock_agent::protocol::{AgentAction, AgentInput, AgentMachine};
use vtolflock_common::messages::{CommandMsg, FaultRequestMsg, ScanMsg, WaypointMsg};
use vtolflock_common::scenario::{FaultKind, FaultTarget, Scenario};
use vtolflock_planner::protocol::{PlannerMachine, PlannerStep};
use vtolflock_world::protocol::{Wait, WorldAction, WorldInput, WorldMachine, WorldTimeouts};
use vtolflock_world::report::{AgentCounters, RunReport};

/// Depth of the planner's scan subscriber (`common::services::scan`).
const SCAN_DEPTH: usize = 2;
/// Pids of the simulated processes start here (any number the world can tell apart).
const FIRST_PID: i32 = 1000;

/// A simulated process: its machine, whether it runs, and the wake-ups waiting for it.
struct Proc<M> {
    machine: Option<M>,
    pid: i32,
    frozen: bool,
    /// Tick notifications not yet seen.
    tokens: u64,
}

impl<M> Proc<M> {
    fn runnable(&self) -> bool {
        self.machine.is_some() && !self.frozen && self.tokens > 0
    }
}

struct Planner {
    proc: Proc<PlannerMachine>,
    frames: VecDeque<ScanMsg>,
}

struct Sim<'a> {
    s: &'a Scenario,
    world: WorldMachine,
    agents: Vec<Proc<AgentMachine>>,
    planner: Option<Planner>,
    /// For each agent: (listening agent, its slot for this one), from the graph.
    listeners: Vec<Vec<(usize, usize)>>,
    commands: VecDeque<CommandMsg>,
    waypoints: VecDeque<WaypointMsg>,
    fault_done: bool,
    next_pid: i32,
    now_ns: u64,
    counters: AgentCounters,
    world_out: Vec<WorldAction>,
    agent_out: Vec<AgentAction>,
}

/// Runs the scenario to the end (or to divergence) in this process.
///
/// `progress` is called now and then with the tick reached.
///
/// # Errors
/// A protocol error (which would be a bug here), and a scripted fault on the world, which
/// ends a run without a report.
pub fn simulate(s: &Scenario, progress: impl FnMut(u64)) -> anyhow::Result<RunReport> {
    simulate_observed(s, progress, |_, _| {})
}

/// [`simulate`], calling `observe(agent index, machine)` after every tick an agent runs (how
/// tests check the protocol's invariants from outside).
///
/// # Errors
/// As [`simulate`].
pub fn simulate_observed(
    s: &Scenario,
    mut progress: impl FnMut(u64),
    mut observe: impl FnMut(usize, &AgentMachine),
) -> anyhow::Result<RunReport> {
    let started = std::time::Instant::now();
    let mut report = Sim::new(s)?.run(&mut progress, &mut observe)?;
    report.tick_loop_wall_s = started.elapsed().as_secs_f64();
    // In-process there are no hops to time.
    report.latency = None;
    Ok(report)
}

impl<'a> Sim<'a> {
    fn new(s: &'a Scenario) -> anyhow::Result<Self> {
        let world = WorldMachine::new(s, WorldTimeouts::default(), 0)?;
        let mut next_pid = FIRST_PID;
        let mut agents = Vec::with_capacity(s.agents.len());
        for a in &s.agents {
            agents.push(Proc {
                machine: Some(AgentMachine::new(s, a.id, next_pid as u32)?),
                pid: next_pid,
                frozen: false,
                tokens: 0,
            });
            next_pid += 1;
        }
        let mut listeners = vec![Vec::new(); s.agents.len()];
        for (i, a) in agents.iter().enumerate() {
            if let Some(m) = &a.machine {
                for (slot, &nid) in m.graph_neighbour_ids().iter().enumerate() {
                    if let Some(j) = s.index_of(nid) {
                        listeners[j].push((i, slot));
                    }
                }
            }
        }
        let planner = match &s.mission {
            Some(_) => {
                let pid = next_pid;
                next_pid += 1;
                Some(Planner {
                    proc: Proc {
                        machine: Some(PlannerMachine::new(s, pid as u32, false)?),
                        pid,
                        frozen: false,
                        tokens: 0,
                    },
                    frames: VecDeque::with_capacity(SCAN_DEPTH + 1),
                })
            }
            None => None,
        };
        let n = s.agents.len();
        Ok(Self {
            s,
            world,
            agents,
            planner,
            listeners,
            commands: VecDeque::with_capacity(4 * n),
            waypoints: VecDeque::new(),
            fault_done: false,
            next_pid,
            now_ns: 0,
            counters: AgentCounters::default(),
            world_out: Vec::with_capacity(4 * n + 16),
            agent_out: Vec::with_capacity(8),
        })
    }

    fn run(
        mut self,
        progress: &mut impl FnMut(u64),
        observe: &mut impl FnMut(usize, &AgentMachine),
    ) -> anyhow::Result<RunReport> {
        // Every process reports ready, as at start-up.
        for i in 0..self.agents.len() {
            self.agent_ready(i);
        }
        if let Some(p) = &self.planner
            && let Some(m) = &p.proc.machine
        {
            self.waypoints.push_back(m.ready());
        }
        self.world.start(self.now_ns, &mut self.world_out);
        loop {
            self.route_world_actions(progress)?;
            let moved = self.run_processes(observe)?;
            let fed = self.feed_world()?;
            if moved || fed || !self.world_out.is_empty() {
                continue;
            }
            // Nothing can move: the world's next deadline.
            match self.world.wait(self.now_ns) {
                Wait::Finished => break,
                Wait::Events { until_ns, .. }
                | Wait::Poll { until_ns }
                | Wait::Sleep { until_ns } => {
                    self.now_ns = self.now_ns.max(until_ns);
                    let gone: Vec<i32> = self
                        .world
                        .watched_pids()
                        .filter(|&p| !self.is_alive(p))
                        .collect();
                    self.world.handle(
                        WorldInput::Timeout { gone: &gone },
                        self.now_ns,
                        &mut self.world_out,
                    )?;
                }
            }
        }
        let looped = self.now_ns.saturating_sub(self.world.loop_started_ns());
        let mut report = self.world.into_report(looped);
        report.counters = Some(self.counters);
        Ok(report)
    }

    fn is_alive(&self, pid: i32) -> bool {
        self.agents
            .iter()
            .any(|a| a.pid == pid && a.machine.is_some())
            || self
                .planner
                .as_ref()
                .is_some_and(|p| p.proc.pid == pid && p.proc.machine.is_some())
    }

    fn agent_ready(&mut self, i: usize) {
        let Some(m) = &self.agents[i].machine else {
            return;
        };
        m.ready(&mut self.agent_out);
        self.route_agent_actions(i);
    }

    fn route_world_actions(&mut self, progress: &mut impl FnMut(u64)) -> anyhow::Result<()> {
        let mut actions = std::mem::take(&mut self.world_out);
        for action in actions.drain(..) {
            match action {
                WorldAction::Sense { index, msg } => {
                    if let Some(m) = &mut self.agents[index].machine {
                        m.handle(AgentInput::Sense(&msg), &mut self.agent_out)?;
                    }
                }
                WorldAction::WakeAgent { index } => {
                    if self.agents[index].machine.is_some() {
                        self.agents[index].tokens += 1;
                    }
                }
                WorldAction::Scan => {
                    let frame = *self.world.scan();
                    if let Some(p) = self.planner.as_mut().filter(|p| p.proc.machine.is_some()) {
                        if p.frames.len() >= SCAN_DEPTH {
                            p.frames.pop_front();
                        }
                        p.frames.push_back(frame);
                    }
                }
                WorldAction::WakePlanner => {
                    if let Some(p) = self.planner.as_mut().filter(|p| p.proc.machine.is_some()) {
                        p.proc.tokens += 1;
                    }
                }
                WorldAction::FaultRequest(req) => {
                    self.carry_out(&req)?;
                    self.fault_done = true;
                }
                WorldAction::Status(m) => progress(m.tick),
                WorldAction::CleanupDeadNodes | WorldAction::Log(_) => {}
            }
        }
        // Nothing above makes world actions; keep the buffer's capacity.
        self.world_out = actions;
        Ok(())
    }

    /// The launcher's part of a scripted process fault, on the simulated processes.
    fn carry_out(&mut self, req: &FaultRequestMsg) -> anyhow::Result<()> {
        let (kind, target) = req.decode().map_err(|code| {
            anyhow::anyhow!("the world asked for a fault this build does not know (code {code})")
        })?;
        match target {
            FaultTarget::World => anyhow::bail!(
                "the scripted {} fault on the world at tick {} ends the run without a report",
                kind.as_str(),
                req.tick
            ),
            FaultTarget::Agent(id) => {
                let Some(i) = self.s.index_of(id) else {
                    return Ok(());
                };
                match kind {
                    FaultKind::Kill => self.agents[i].machine = None,
                    FaultKind::Stop => self.agents[i].frozen = true,
                    FaultKind::Cont => self.agents[i].frozen = false,
                    FaultKind::Restart => {
                        let pid = self.fresh_pid();
                        self.agents[i] = Proc {
                            machine: Some(AgentMachine::new(self.s, id, pid as u32)?),
                            pid,
                            frozen: false,
                            tokens: 0,
                        };
                        self.agent_ready(i);
                    }
                    FaultKind::Drop | FaultKind::Delay | FaultKind::Partition => {}
                }
            }
            FaultTarget::Host(_) => {}
            FaultTarget::Planner => {
                let fresh = (kind == FaultKind::Restart).then(|| self.fresh_pid());
                let Some(p) = &mut self.planner else {
                    return Ok(());
                };
                match kind {
                    FaultKind::Kill => p.proc.machine = None,
                    FaultKind::Stop => p.proc.frozen = true,
                    FaultKind::Cont => {
                        p.proc.frozen = false;
                        // Its wake-ups arrived while it was stopped.
                        if !p.frames.is_empty() {
                            p.proc.tokens += 1;
                        }
                    }
                    FaultKind::Restart => {
                        let pid = fresh.unwrap_or(0);
                        let m = PlannerMachine::new(self.s, pid as u32, true)?;
                        self.waypoints.push_back(m.ready());
                        p.proc = Proc {
                            machine: Some(m),
                            pid,
                            frozen: false,
                            tokens: 0,
                        };
                        p.frames.clear();
                    }
                    FaultKind::Drop | FaultKind::Delay | FaultKind::Partition => {}
                }
            }
        }
        Ok(())
    }

    fn fresh_pid(&mut self) -> i32 {
        self.next_pid += 1;
        self.next_pid - 1
    }

    /// Runs every process that has been woken, in index order, until none is; returns
    /// whether any ran.
    fn run_processes(
        &mut self,
        observe: &mut impl FnMut(usize, &AgentMachine),
    ) -> anyhow::Result<bool> {
        let mut moved = false;
        loop {
            let mut ran = false;
            for i in 0..self.agents.len() {
                if !self.agents[i].runnable() {
                    continue;
                }
                let count = std::mem::take(&mut self.agents[i].tokens);
                if let Some(m) = &mut self.agents[i].machine {
                    m.handle(AgentInput::Tick { count }, &mut self.agent_out)?;
                    observe(i, m);
                }
                self.route_agent_actions(i);
                ran = true;
            }
            if let Some(p) = &mut self.planner
                && p.proc.runnable()
            {
                p.proc.tokens = 0;
                while let Some(frame) = p.frames.pop_front() {
                    let Some(m) = &mut p.proc.machine else { break };
                    match m.frame(&frame)? {
                        PlannerStep::Answer(w) => {
                            self.waypoints.push_back(w);
                            for a in &mut self.agents {
                                if let Some(am) = &mut a.machine {
                                    am.handle(AgentInput::Waypoint(&w), &mut self.agent_out)?;
                                }
                            }
                        }
                        PlannerStep::Stop => p.proc.machine = None,
                        PlannerStep::Ignore => {}
                    }
                }
                ran = true;
            }
            if !ran {
                return Ok(moved);
            }
            moved = true;
        }
    }

    fn route_agent_actions(&mut self, from: usize) {
        let mut actions = std::mem::take(&mut self.agent_out);
        for action in actions.drain(..) {
            match action {
                AgentAction::Neighbour(msg) => {
                    for &(to, slot) in &self.listeners[from] {
                        if let Some(m) = &mut self.agents[to].machine {
                            // A neighbour message is only queued: it causes no action.
                            let _ = m.handle(
                                AgentInput::Neighbour { slot, msg: &msg },
                                &mut self.agent_out,
                            );
                        }
                    }
                }
                AgentAction::Command(c) => self.commands.push_back(c),
                AgentAction::WakeAgent { index } => {
                    if self.agents[index].machine.is_some() {
                        self.agents[index].tokens += 1;
                    }
                }
                AgentAction::WakeWorld(_) => {}
                AgentAction::Stop => {
                    if let Some(m) = self.agents[from].machine.take() {
                        let c = m.counters();
                        let link = m.core().link_counters();
                        self.counters.dropped_non_finite += c.dropped_non_finite;
                        self.counters.ignored_strangers += c.ignored_strangers;
                        self.counters.rejoin_requests += c.rejoins;
                        self.counters.link_dropped += link.dropped;
                        self.counters.link_delayed += link.delayed;
                        self.counters.stale_neighbour_ticks += m.core().stale_ticks();
                    }
                }
            }
        }
        self.agent_out = actions;
    }

    /// Hands the world what arrived for it; returns whether there was anything.
    fn feed_world(&mut self) -> anyhow::Result<bool> {
        let mut fed = false;
        if std::mem::take(&mut self.fault_done) {
            self.world
                .handle(WorldInput::FaultDone, self.now_ns, &mut self.world_out)?;
            fed = true;
        }
        while let Some(c) = self.commands.pop_front() {
            self.world
                .handle(WorldInput::Command(&c), self.now_ns, &mut self.world_out)?;
            fed = true;
        }
        while let Some(w) = self.waypoints.pop_front() {
            self.world
                .handle(WorldInput::Waypoint(&w), self.now_ns, &mut self.world_out)?;
            fed = true;
        }
        Ok(fed)
    }
}
