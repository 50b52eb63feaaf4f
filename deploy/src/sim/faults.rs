//! The launcher's part of scripted process faults, carried out on the simulated process table
//! as `vtolflock run`'s launcher carries them out on real processes (kill, stop, continue,
//! restart). What a fault means to the protocol is the machines' business, not this one's.

use super::{Proc, Sim};
use vtolflock_agent::protocol::AgentMachine;
use vtolflock_common::messages::FaultRequestMsg;
use vtolflock_common::scenario::{FaultKind, FaultTarget};
use vtolflock_planner::protocol::PlannerMachine;

impl Sim<'_> {
    /// The launcher's part of a scripted process fault, on the simulated processes.
    pub(super) fn carry_out(&mut self, req: &FaultRequestMsg) -> anyhow::Result<()> {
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
            // Link faults act between hosts; in one process there is no link.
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
}
