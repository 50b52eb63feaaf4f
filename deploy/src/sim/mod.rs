//! The in-process simulator: the world's, every agent's and the planner's protocol machines,
//! driven over in-memory queues in one thread. It keeps no protocol logic of its own: it
//! routes each machine's actions to the others as the services would (a sense sample to
//! its agent, an agent's terms to every graph neighbour, ...), carries out the launcher's
//! part of scripted faults on its own process table (kill, stop, continue, restart), and
//! runs on virtual time: when nothing can move, the clock jumps to the world's next
//! deadline, so watchdogs and liveness deadlines fire as they would, in no wall time.
//!
//! [`routing`] is the in-memory transport, [`faults`] the launcher's part of scripted faults.
//!
//! A lockstep multi-process run ends bit-identical to this, scripted faults included.
//! Restart policies are not simulated: when a process restarts after an unscripted failure
//! depends on wall time.

mod faults;
mod routing;

use std::collections::VecDeque;
use vtolflock_agent::protocol::{AgentAction, AgentInput, AgentMachine};
use vtolflock_common::messages::{CommandMsg, ScanMsg, WaypointMsg};
use vtolflock_common::scenario::Scenario;
use vtolflock_planner::protocol::{PlannerMachine, PlannerStep};
use vtolflock_world::protocol::{Wait, WorldAction, WorldInput, WorldMachine, WorldTimeouts};
use vtolflock_world::record::Recorder;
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
    /// Shown every world input and what it caused (`sim --record`, `replay --verify`).
    recorder: Option<&'a mut Recorder>,
}

/// Runs the scenario to the end (or to divergence) in this process.
///
/// `progress` is called now and then with the tick reached.
///
/// # Errors
/// A protocol error (which would be a bug here), and a scripted fault on the world, which
/// ends a run without a report.
pub fn simulate(s: &Scenario, progress: impl FnMut(u64)) -> anyhow::Result<RunReport> {
    simulate_with(s, None, progress, |_, _| {})
}

/// [`simulate`], showing `recorder` every step of the world (it only reads: the run is the
/// same with or without it). The caller finishes the recording.
///
/// # Errors
/// As [`simulate`].
pub fn simulate_recorded(
    s: &Scenario,
    recorder: Option<&mut Recorder>,
    progress: impl FnMut(u64),
) -> anyhow::Result<RunReport> {
    simulate_with(s, recorder, progress, |_, _| {})
}

/// [`simulate`], calling `observe(agent index, machine)` after every tick an agent runs (how
/// tests check the protocol's invariants from outside).
///
/// # Errors
/// As [`simulate`].
#[cfg(test)]
pub fn simulate_observed(
    s: &Scenario,
    progress: impl FnMut(u64),
    observe: impl FnMut(usize, &AgentMachine),
) -> anyhow::Result<RunReport> {
    simulate_with(s, None, progress, observe)
}

fn simulate_with(
    s: &Scenario,
    recorder: Option<&mut Recorder>,
    mut progress: impl FnMut(u64),
    mut observe: impl FnMut(usize, &AgentMachine),
) -> anyhow::Result<RunReport> {
    let started = std::time::Instant::now();
    let mut sim = Sim::new(s)?;
    sim.recorder = recorder;
    let mut report = sim.run(&mut progress, &mut observe)?;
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
            recorder: None,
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
        if let Some(r) = self.recorder.as_deref_mut() {
            r.observe(&self.world, None, &self.world_out, self.now_ns);
        }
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
                    self.world_handle(WorldInput::Timeout { gone: &gone })?;
                }
            }
        }
        let looped = self.world.tick_loop_wall_ns(self.now_ns);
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

    /// One input to the world's machine, shown to the recorder.
    fn world_handle(&mut self, input: WorldInput<'_>) -> anyhow::Result<()> {
        vtolflock_world::record::handle(
            &mut self.world,
            self.recorder.as_deref_mut(),
            input,
            self.now_ns,
            &mut self.world_out,
        )?;
        Ok(())
    }

    /// Hands the world what arrived for it; returns whether there was anything.
    fn feed_world(&mut self) -> anyhow::Result<bool> {
        let mut fed = false;
        if std::mem::take(&mut self.fault_done) {
            self.world_handle(WorldInput::FaultDone)?;
            fed = true;
        }
        while let Some(c) = self.commands.pop_front() {
            self.world_handle(WorldInput::Command(&c))?;
            fed = true;
        }
        while let Some(w) = self.waypoints.pop_front() {
            self.world_handle(WorldInput::Waypoint(&w))?;
            fed = true;
        }
        Ok(fed)
    }
}
