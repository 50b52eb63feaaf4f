//! The services as in-memory queues: each machine's actions delivered to the machines that
//! would receive them over iceoryx2 (a sense sample to its agent, an agent's terms to every
//! graph neighbour that listens, a command to the world, a wake-up as a token).

use super::{SCAN_DEPTH, Sim};
use vtolflock_agent::protocol::AgentAction;
use vtolflock_agent::protocol::AgentInput;
use vtolflock_world::protocol::WorldAction;

impl Sim<'_> {
    pub(super) fn route_world_actions(
        &mut self,
        progress: &mut impl FnMut(u64),
    ) -> anyhow::Result<()> {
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

    pub(super) fn route_agent_actions(&mut self, from: usize) {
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
}
