//! The world's side of faults: carrying out scripted process faults through the launcher,
//! telling a removed agent so, and reading join requests between ticks.

use crate::engine::WorldEngine;
use crate::membership::Membership;
use crate::planner_link::MissionLink;
use crate::process::{WATCHDOG, WorldError};
use crate::report::{FaultCause, FaultEvent};
use std::time::{Duration, Instant};
use vtolflock_common::events::Signal;
use vtolflock_common::messages::{SENSE_FLAG_REMOVED, SenseMsg, monotonic_ns};
use vtolflock_common::scenario::{Fault, FaultKind, FaultTarget, Scenario};
use vtolflock_common::services::{self, Ipc, port_err};

pub(crate) type SensePublisher = iceoryx2::port::publisher::Publisher<Ipc, SenseMsg, ()>;

/// Tells a removed agent so (a frozen one reads it when continued and asks to rejoin).
pub(crate) fn tell_removed(
    sense: &SensePublisher,
    wake: &iceoryx2::port::notifier::Notifier<Ipc>,
    id: u32,
    tick: u64,
    members: &Membership,
) {
    let msg = SenseMsg {
        tick,
        send_ns: monotonic_ns(),
        agent_id: id,
        flags: SENSE_FLAG_REMOVED,
        state: [0.0; 6],
        removed: members.removed,
        reference: [0.0; 6],
    };
    if let Ok(s) = sense.loan_uninit() {
        let _ = s.write_payload(msg).send();
    }
    let _ = wake.notify_with_custom_event_id(Signal::Tick.id());
}

/// Waits for the launcher's FaultDone.
pub(crate) fn wait_fault_done(
    listener: &iceoryx2::port::listener::Listener<Ipc>,
    node: &iceoryx2::node::Node<Ipc>,
    f: &Fault,
    timeout: Duration,
) -> Result<(), WorldError> {
    let started = Instant::now();
    loop {
        let mut done = false;
        services::wait_events(
            listener,
            |e| done |= Signal::from(e.id) == Signal::FaultDone,
            WATCHDOG,
            "world wake",
        )?;
        if done {
            return Ok(());
        }
        if started.elapsed() > timeout || node.wait(Duration::ZERO).is_err() {
            return Err(WorldError::FaultNotDone {
                tick: f.tick,
                kind: f.kind.as_str(),
                target: f.target.to_string(),
                timeout,
            });
        }
    }
}

/// What the world itself does about a fault the launcher has just carried out. Kills and
/// stops it leaves to its watchdog, which is what it measures; a restart it knows of, and a
/// continue brings a frozen process back.
pub(crate) fn apply_fault(
    f: &Fault,
    s: &Scenario,
    engine: &mut WorldEngine,
    members: &mut Membership,
    mission: &mut Option<MissionLink>,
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
            if let Some(m) = mission {
                m.lose(f.tick, FaultCause::Restarted, 0.0);
                m.expected_at = Some(f.tick + f.duration_ticks.unwrap_or(1));
            }
            None
        }
        (FaultKind::Cont, FaultTarget::Planner) => {
            if let Some(m) = mission.as_mut().filter(|m| m.lost) {
                m.expected_at = Some(f.tick);
            }
            None
        }
        _ => None,
    }
}

/// Between ticks, before the sense samples of tick `tick` go out: reads the command queue
/// for Ready sentinels (join requests).
pub(crate) fn drain_joins(
    commands: &iceoryx2::port::subscriber::Subscriber<
        Ipc,
        vtolflock_common::messages::CommandMsg,
        (),
    >,
    ids: &[u32],
    members: &mut Membership,
    engine: &WorldEngine,
    tick: u64,
) -> Result<(), WorldError> {
    while let Some(s) = commands.receive().map_err(|e| port_err("command")(&e))? {
        let c = *s.payload();
        if c.tick == u64::MAX
            && let Ok(i) = ids.binary_search(&c.agent_id)
        {
            members.request_join(i, c.pid as i32, engine.alive()[i], tick);
        }
    }
    Ok(())
}
