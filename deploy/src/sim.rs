//! The in-process reference simulator: the same agent and world libraries, no IPC.
//! A lockstep multi-process run must end bit-identical to this.

use vtolflock_agent::control::ErrorTerms;
use vtolflock_agent::core::{AgentCore, AgentCoreError};
use vtolflock_common::reference::Reference;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::vehicle::Inputs;
use vtolflock_planner::process::mission_planner;
use vtolflock_world::engine::WorldEngine;
use vtolflock_world::mission::{MissionMonitor, centroid, laser_heading};
use vtolflock_world::report::{FaultEvent, Outcome, RunReport};

/// Runs the scenario to the end (or to divergence) in this process.
///
/// `progress` is called now and then with the tick reached.
///
/// # Errors
/// Only for protocol errors that cannot happen in-process (kept for symmetry with IPC).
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
    let mut published: Vec<Option<(u32, ErrorTerms)>> = vec![None; n];
    let mut faults: Vec<FaultEvent> = Vec::new();
    let mut mission = match (&s.mission, &s.reference) {
        (Some(m), Reference::Planner { start }) => Some((
            MissionMonitor::new(m, n)?,
            mission_planner(s, m, *start)?,
            m.scan_period_ticks(s.rate_hz),
            m.goal,
            m.stop_at_goal,
        )),
        _ => None,
    };
    let ticks = s.ticks();
    let started = std::time::Instant::now();
    let done =
        |world: WorldEngine, outcome, mission: Option<&MissionMonitor>, faults: &[FaultEvent]| {
            let mut r = world.finish(outcome);
            r.tick_loop_wall_s = started.elapsed().as_secs_f64();
            r.mission = mission.map(MissionMonitor::summary);
            r.faults = faults.to_vec();
            r
        };
    for k in 0..ticks {
        // As over IPC: the frame of tick k is planned before any agent runs tick k.
        if let Some((monitor, planner, period, goal, _)) = &mut mission
            && k % *period == 0
        {
            let r = world.reference_point();
            let c = centroid(world.states(), world.offsets());
            let heading = laser_heading([r.velocity.x, r.velocity.y], c, *goal);
            let (pose, ranges) = monitor.scan(world.states(), world.offsets(), heading);
            let w = planner.step(ranges, pose);
            monitor.set_refused_steps(planner.refused_steps());
            world.set_waypoint([w.target.x, w.target.y]);
            for agent in &mut agents {
                agent.set_waypoint([w.target.x, w.target.y]);
            }
        }
        // As over IPC: an agent the world removed at tick k−1 is dropped by its neighbours now;
        // a scripted kill at tick k removes the agent before it runs tick k.
        for i in 0..n {
            if !world.alive()[i] {
                for agent in &mut agents {
                    agent.remove_neighbour(s.agents[i].id);
                }
            }
        }
        for i in 0..n {
            if world.alive()[i] && s.kill_tick(s.agents[i].id) == Some(k) {
                world.remove(i);
                faults.push(FaultEvent::new(s, world.alive(), i, k, 0.0));
            }
        }
        published.iter_mut().for_each(|p| *p = None);
        for (i, agent) in agents.iter_mut().enumerate() {
            if !world.alive()[i] {
                continue;
            }
            match agent.tick(k, &world.states()[i]) {
                Ok(out) => {
                    inputs[i] = out.inputs;
                    published[i] = Some((agent.id(), out.published));
                }
                Err(AgentCoreError::NonFinite { .. }) => {
                    let d = world.agent_diverged(i);
                    return Ok(done(
                        world,
                        Outcome::Diverged(d),
                        mission.as_ref().map(|m| &m.0),
                        &faults,
                    ));
                }
                Err(e) => return Err(e.into()),
            }
        }
        // Delivered after every agent has run tick k, exactly as over IPC, where they are
        // read at tick k+1.
        for agent in &mut agents {
            for n in 0..agent.neighbour_ids().len() {
                let from = agent.neighbour_ids()[n];
                // `published` is in agent order, and agents are sorted by id.
                if let Some((id, terms)) = s.index_of(from).and_then(|j| published[j]) {
                    agent.accept(id, k, terms)?;
                }
            }
        }
        if let Err(d) = world.step(&inputs) {
            return Ok(done(
                world,
                Outcome::Diverged(d),
                mission.as_ref().map(|m| &m.0),
                &faults,
            ));
        }
        if let Some((monitor, _, _, _, stop_at_goal)) = &mut mission
            && monitor.observe(world.time(), world.states(), world.offsets())
            && *stop_at_goal
        {
            break;
        }
        if k % 1000 == 0 {
            progress(k);
        }
    }
    Ok(done(
        world,
        Outcome::Completed,
        mission.as_ref().map(|m| &m.0),
        &faults,
    ))
}
