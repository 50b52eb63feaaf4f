//! The in-process reference simulator: the same agent and world libraries, no IPC.
//! A lockstep multi-process run must end bit-identical to this, scripted faults included:
//! every fault here lands where the world process makes it land (see `world::membership`).
//! Restart policies are not simulated: when a process restarts after an unscripted failure
//! depends on wall time.

use std::collections::VecDeque;
use vtolflock_agent::control::ErrorTerms;
use vtolflock_agent::core::{AgentCore, AgentCoreError};
use vtolflock_common::map::Pose2;
use vtolflock_common::messages::is_removed;
use vtolflock_common::reference::Reference;
use vtolflock_common::scenario::{FaultKind, FaultTarget, Mission, Scenario};
use vtolflock_common::vehicle::Inputs;
use vtolflock_planner::mission::MissionPlanner;
use vtolflock_planner::process::mission_planner;
use vtolflock_world::engine::WorldEngine;
use vtolflock_world::membership::Membership;
use vtolflock_world::mission::{MissionMonitor, centroid, laser_heading};
use vtolflock_world::report::{
    AgentCounters, FaultCause, FaultEvent, Outcome, PlannerEvent, RunReport,
};

/// Runs the scenario to the end (or to divergence) in this process.
///
/// `progress` is called now and then with the tick reached.
///
/// # Errors
/// Protocol errors that cannot happen in-process (kept for symmetry with IPC), and a
/// scripted fault on the world, which ends a run without a report.
pub fn simulate(s: &Scenario, mut progress: impl FnMut(u64)) -> anyhow::Result<RunReport> {
    let mut world = WorldEngine::new(s, s.reference_tracker());
    let mut agents: Vec<AgentCore> = s
        .agents
        .iter()
        .map(|a| AgentCore::new(s, a.id))
        .collect::<Result<_, _>>()?;
    let n = agents.len();
    let mut inputs = vec![Inputs::default(); n];
    // Indexed by agent; `None` for an agent that did not run this tick.
    let mut published: Vec<Option<ErrorTerms>> = vec![None; n];
    // Per agent and graph neighbour: a message of a newcomer's first tick, held for the
    // next tick as the agent process holds it.
    let mut early: Vec<Vec<Option<(u64, ErrorTerms)>>> = agents
        .iter()
        .map(|a| vec![None; a.graph_neighbour_ids().len()])
        .collect();
    let mut members = Membership::new(n, vec![0; n]);
    let mut faults: Vec<FaultEvent> = Vec::new();
    let mut mission = match (&s.mission, &s.reference) {
        (Some(m), Reference::Planner { start }) => Some(SimMission {
            monitor: MissionMonitor::new(m, n)?,
            planner: PlannerSim::new(mission_planner(s, m, *start)?, m),
            period: m.scan_period_ticks(s.rate_hz),
            goal: m.goal,
            stop_at_goal: m.stop_at_goal,
        }),
        _ => None,
    };
    let ticks = s.ticks();
    let started = std::time::Instant::now();
    let done = |world: WorldEngine,
                outcome,
                mission: Option<SimMission>,
                faults: Vec<FaultEvent>,
                agents: &[AgentCore]| {
        let mut r = world.finish(outcome);
        r.tick_loop_wall_s = started.elapsed().as_secs_f64();
        if let Some(m) = mission {
            r.planner_faults = m.planner.events;
            r.mission = Some(m.monitor.summary());
        }
        r.faults = faults;
        let mut c = AgentCounters::default();
        for a in agents {
            c.link_dropped += a.link_counters().dropped;
            c.link_delayed += a.link_counters().delayed;
            c.stale_neighbour_ticks += a.stale_ticks();
        }
        r.counters = Some(c);
        r
    };
    for k in 0..ticks {
        // Faults the world process learns of at once (restarts, continues), as it does.
        let mut lost_now = Vec::new();
        for f in s.process_faults_at(k) {
            let index = match f.target {
                FaultTarget::Agent(id) => s.index_of(id),
                FaultTarget::World => {
                    anyhow::bail!(
                        "the scripted {} fault on the world at tick {} ends the run without a report",
                        f.kind.as_str(),
                        f.tick
                    )
                }
                FaultTarget::Planner => {
                    if let Some(m) = &mut mission {
                        m.planner
                            .fault(f.kind, k, f.duration_ticks.unwrap_or(1), s.rate_hz);
                    }
                    continue;
                }
            };
            let Some(i) = index else { continue };
            match f.kind {
                // The new process asks at once: its Ready is in before tick k's samples.
                FaultKind::Restart if world.alive()[i] => {
                    faults.push(members.remove(i, k, FaultCause::Restarted, 0.0, s, &mut world));
                    members.expect(i, k + f.duration_ticks.unwrap_or(1), true);
                    let new_pid = members.pids[i] + 1;
                    members.request_join(i, new_pid, false, k);
                }
                FaultKind::Cont if !world.alive()[i] && members.is_frozen_out(i) => {
                    members.expect(i, k, false);
                    let same_pid = members.pids[i];
                    members.request_join(i, same_pid, false, k);
                }
                // Found by the world's watchdog during this tick: its neighbours learn of it
                // from the next tick's mask.
                FaultKind::Kill if world.alive()[i] => lost_now.push((i, FaultCause::Died)),
                FaultKind::Stop if world.alive()[i] => lost_now.push((i, FaultCause::Frozen)),
                _ => {}
            }
        }
        for (i, event) in members.admit(k, s, &mut world) {
            let mask = members.removed;
            let present = |id: u32| s.index_of(id).is_some_and(|j| !is_removed(&mask, j));
            agents[i] = AgentCore::new(s, s.agents[i].id)?;
            agents[i].rejoin(k, present, world.tracker_state());
            early[i].iter_mut().for_each(|e| *e = None);
            // What the newcomer's subscribers hold at its first tick: its neighbours'
            // messages of tick k−1 (`published` still holds them here).
            for j in s.graph.neighbours(i) {
                let nid = s.agents[j].id;
                if let Some(terms) = published[j]
                    && agents[i].neighbour_ids().binary_search(&nid).is_ok()
                {
                    agents[i].accept(nid, k.saturating_sub(1), terms)?;
                }
            }
            faults.push(event);
        }
        // As over IPC: the frame of tick k is planned before any agent runs tick k.
        if let Some(m) = &mut mission
            && k % m.period == 0
        {
            let r = world.reference_point();
            let c = centroid(world.states(), world.offsets());
            let heading = laser_heading([r.velocity.x, r.velocity.y], c, m.goal);
            let (pose, ranges) = m.monitor.scan(world.states(), world.offsets(), heading);
            let t = world.tracker_state();
            if let Some((target, refused)) = m.planner.frame(k, ranges, pose, [t[4], t[5]], s)? {
                m.monitor.set_refused_steps(refused);
                world.set_waypoint(target);
                for (i, agent) in agents.iter_mut().enumerate() {
                    if world.alive()[i] {
                        agent.set_waypoint(target);
                    }
                }
            }
        }
        // The mask of tick k's sense samples: what each agent's membership follows.
        let mask = members.removed;
        members.welcomed();
        for (i, event_cause) in lost_now {
            faults.push(members.remove(i, k, event_cause, 0.0, s, &mut world));
        }
        published.iter_mut().for_each(|p| *p = None);
        for (i, agent) in agents.iter_mut().enumerate() {
            if !world.alive()[i] {
                continue;
            }
            for (slot, held) in early[i].iter_mut().enumerate() {
                let nid = agent.graph_neighbour_ids()[slot];
                let present = s.index_of(nid).is_some_and(|j| !is_removed(&mask, j));
                if present {
                    if agent.add_neighbour(nid)
                        && let Some((t, terms)) = held.take()
                    {
                        agent.accept(nid, t, terms)?;
                    }
                } else {
                    agent.remove_neighbour(nid);
                    *held = None;
                }
            }
            match agent.tick(k, &world.states()[i]) {
                Ok(out) => {
                    inputs[i] = out.inputs;
                    published[i] = Some(out.published);
                }
                Err(AgentCoreError::NonFinite { .. }) => {
                    let d = world.agent_diverged(i);
                    return Ok(done(world, Outcome::Diverged(d), mission, faults, &agents));
                }
                Err(e) => return Err(e.into()),
            }
        }
        // Delivered after every agent has run tick k, exactly as over IPC, where they are
        // read at tick k+1; a newcomer's first message waits until it counts.
        for (i, agent) in agents.iter_mut().enumerate() {
            if !world.alive()[i] {
                continue;
            }
            for (slot, held) in early[i].iter_mut().enumerate() {
                let from = agent.graph_neighbour_ids()[slot];
                let Some(terms) = s.index_of(from).and_then(|j| published[j]) else {
                    continue;
                };
                if agent.neighbour_ids().binary_search(&from).is_ok() {
                    agent.accept(from, k, terms)?;
                } else {
                    *held = Some((k, terms));
                }
            }
        }
        if let Err(d) = world.step(&inputs) {
            return Ok(done(world, Outcome::Diverged(d), mission, faults, &agents));
        }
        if let Some(m) = &mut mission
            && m.monitor
                .observe(world.time(), world.states(), world.offsets())
            && m.stop_at_goal
        {
            break;
        }
        if k % 1000 == 0 {
            progress(k);
        }
    }
    Ok(done(world, Outcome::Completed, mission, faults, &agents))
}

struct SimMission {
    monitor: MissionMonitor,
    planner: PlannerSim,
    period: u64,
    goal: [f64; 2],
    stop_at_goal: bool,
}

/// The planner process's state as the world sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PlannerProc {
    Running,
    Dead,
    Frozen,
}

/// The planner process, with its faults, as the world process experiences it.
struct PlannerSim {
    /// `None`: a replacement that plans from its first frame.
    planner: Option<MissionPlanner>,
    mission: Mission,
    proc: PlannerProc,
    lost: bool,
    expected_at: Option<u64>,
    /// Frames a frozen planner has queued (its subscriber keeps the last two).
    backlog: VecDeque<(Vec<f32>, Pose2)>,
    events: Vec<PlannerEvent>,
}

impl PlannerSim {
    fn new(planner: MissionPlanner, m: &Mission) -> Self {
        Self {
            planner: Some(planner),
            mission: m.clone(),
            proc: PlannerProc::Running,
            lost: false,
            expected_at: None,
            backlog: VecDeque::new(),
            events: Vec::new(),
        }
    }

    fn event(&mut self, cause: FaultCause, tick: u64, rate_hz: f64) {
        self.events.push(PlannerEvent {
            cause,
            tick,
            at_s: vtolflock_common::math::tick_time(tick, rate_hz),
            detection_ms: 0.0,
        });
    }

    fn fault(&mut self, kind: FaultKind, tick: u64, duration: u64, rate_hz: f64) {
        match kind {
            FaultKind::Kill => self.proc = PlannerProc::Dead,
            FaultKind::Stop => self.proc = PlannerProc::Frozen,
            FaultKind::Cont if self.proc == PlannerProc::Frozen => {
                self.proc = PlannerProc::Running;
                if self.lost {
                    self.expected_at = Some(tick);
                }
            }
            FaultKind::Restart => {
                if !self.lost {
                    self.lost = true;
                    self.event(FaultCause::Restarted, tick, rate_hz);
                }
                self.proc = PlannerProc::Running;
                self.planner = None;
                self.backlog.clear();
                self.expected_at = Some(tick + duration);
            }
            _ => {}
        }
    }

    /// The frame of tick `k`; returns the waypoint and refused-step count if answered.
    fn frame(
        &mut self,
        k: u64,
        ranges: &[f32],
        pose: Pose2,
        waypoint: [f64; 2],
        s: &Scenario,
    ) -> anyhow::Result<Option<([f64; 2], u64)>> {
        if self.lost
            && self.proc == PlannerProc::Running
            && self.expected_at.is_some_and(|t| t <= k)
        {
            self.lost = false;
            self.expected_at = None;
            self.event(FaultCause::Rejoined, k, s.rate_hz);
            // A continued planner first works through the frames it had queued.
            while let Some((r, p)) = self.backlog.pop_front() {
                if let Some(pl) = &mut self.planner {
                    pl.step(&r, p);
                }
            }
        }
        if self.proc != PlannerProc::Running {
            if !self.lost {
                let cause = if self.proc == PlannerProc::Dead {
                    FaultCause::Died
                } else {
                    FaultCause::Frozen
                };
                self.lost = true;
                self.event(cause, k, s.rate_hz);
            }
            if self.proc == PlannerProc::Frozen {
                if self.backlog.len() == 2 {
                    self.backlog.pop_front();
                }
                self.backlog.push_back((ranges.to_vec(), pose));
            }
            return Ok(None);
        }
        if self.lost {
            return Ok(None);
        }
        let planner = match &mut self.planner {
            Some(p) => p,
            None => self
                .planner
                .insert(mission_planner(s, &self.mission, waypoint)?),
        };
        let w = planner.step(ranges, pose);
        Ok(Some(([w.target.x, w.target.y], planner.refused_steps())))
    }
}
