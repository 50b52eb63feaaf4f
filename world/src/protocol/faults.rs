//! Scripted process faults, the world's side: the request it hands the launcher at the start
//! of the fault's tick, and what it does itself once the launcher has carried it out.

use super::planner::PlannerLink;
use crate::engine::WorldEngine;
use crate::membership::Membership;
use crate::report::{FaultCause, FaultEvent};
use vtolflock_common::messages::{FaultRequestMsg, FaultTargetCode};
use vtolflock_common::scenario::{Fault, FaultKind, FaultTarget, Scenario};

/// The launcher's order for fault `f`, number `seq` of the run.
#[must_use]
pub fn request(f: &Fault, seq: u64) -> FaultRequestMsg {
    FaultRequestMsg {
        seq,
        tick: f.tick,
        kind: f.kind as u32,
        target: match f.target {
            FaultTarget::Agent(_) => FaultTargetCode::Agent,
            FaultTarget::World => FaultTargetCode::World,
            FaultTarget::Planner | FaultTarget::Host(_) => FaultTargetCode::Planner,
        } as u32,
        agent_id: match f.target {
            FaultTarget::Agent(id) => id,
            _ => 0,
        },
        _reserved: 0,
        wall_ms: f.wall_ms.unwrap_or(0),
    }
}

/// What the world itself does about a fault the launcher has just carried out. Kills and
/// stops it leaves to its watchdog, which is what it measures; a restart it knows of, and a
/// continue brings a frozen process back.
pub fn apply(
    f: &Fault,
    s: &Scenario,
    engine: &mut WorldEngine,
    members: &mut Membership,
    planner: Option<&mut PlannerLink>,
) -> Option<FaultEvent> {
    match (f.kind, f.target) {
        (FaultKind::Restart, FaultTarget::Agent(id)) => {
            let i = s.index_of(id)?;
            let event = engine.alive()[i]
                .then(|| members.remove(i, f.tick, FaultCause::Restarted, 0.0, s, engine));
            members.expect(i, f.tick + f.duration_ticks.unwrap_or(1), true);
            event
        }
        (FaultKind::Cont, FaultTarget::Agent(id)) => {
            let i = s.index_of(id)?;
            if !engine.alive()[i] && members.is_frozen_out(i) {
                members.expect(i, f.tick, false);
            }
            None
        }
        (FaultKind::Restart, FaultTarget::Planner) => {
            if let Some(p) = planner {
                p.lose(f.tick, FaultCause::Restarted, 0.0);
                p.expected_at = Some(f.tick + f.duration_ticks.unwrap_or(1));
            }
            None
        }
        (FaultKind::Cont, FaultTarget::Planner) => {
            if let Some(p) = planner.filter(|p| p.lost) {
                p.expected_at = Some(f.tick);
            }
            None
        }
        _ => None,
    }
}
