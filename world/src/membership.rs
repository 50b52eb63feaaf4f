//! Who is in the flock: removals, join requests and the tick each newcomer is let in at.
//!
//! A newcomer (a restarted process, or a frozen one that was continued) asks with a Ready
//! sentinel. It is let in at a tick boundary r: at r it gets a welcome sense sample and
//! starts its law afresh, while its neighbours still leave it out; from r + 1 on the
//! removed-agents mask no longer names it, and they read its first message.
//!
//! Its first tick runs, like every lockstep tick, on its neighbours' messages of r − 1, so
//! that its command filter restarts from a θ̄ built with their real terms (SPEC §2). They
//! must reach it: a continued process has had its subscribers all along, but a new process
//! has them only from its start, so it is let in only once its request was in before the
//! sense samples of r − 1 went out (its Ready follows its ports). A scripted rejoin has a
//! fixed tick and the world waits for the newcomer there (a restart: at r − 1), so lockstep
//! runs with scripted restarts repeat exactly; a rejoin after an unscripted failure lands on
//! the first tick the rule allows.

use crate::engine::WorldEngine;
use crate::report::{FaultCause, FaultEvent};
use vtolflock_common::messages::REMOVED_WORDS;
use vtolflock_common::scenario::Scenario;

/// A Ready sentinel from a process that wants its agent back in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct JoinRequest {
    pid: i32,
    /// The first tick whose sense samples had not gone out when the request was seen.
    seen_before: u64,
}

/// A scripted rejoin: agent `index` comes back at `tick`; the world waits for its request
/// at `wait_at` (the tick before for a new process, see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Expected {
    tick: u64,
    index: usize,
    wait_at: u64,
}

#[derive(Debug, Clone)]
pub struct Membership {
    /// Agents (by index) out of the flock, as the sense samples carry it.
    pub removed: [u64; REMOVED_WORDS],
    /// The process each agent runs in, from its Ready sentinel.
    pub pids: Vec<i32>,
    /// Join requests in, per agent.
    joins: Vec<Option<JoinRequest>>,
    /// Scripted rejoins.
    expected: Vec<Expected>,
    /// Let in at this tick: welcomed now, named in the mask until the tick is out.
    welcome: Vec<usize>,
    /// Removed as frozen (so a continue brings it back), per agent.
    frozen: Vec<bool>,
}

impl Membership {
    #[must_use]
    pub fn new(n: usize, pids: Vec<i32>) -> Self {
        Self {
            removed: [0; REMOVED_WORDS],
            pids,
            joins: vec![None; n],
            expected: Vec::new(),
            welcome: Vec::new(),
            frozen: vec![false; n],
        }
    }

    /// Takes agent `i` out at tick `tick`; returns the event for the report.
    pub fn remove(
        &mut self,
        i: usize,
        tick: u64,
        cause: FaultCause,
        detection_ms: f64,
        s: &Scenario,
        engine: &mut WorldEngine,
    ) -> FaultEvent {
        engine.remove(i);
        self.removed[i / 64] |= 1 << (i % 64);
        self.frozen[i] = cause == FaultCause::Frozen;
        self.joins[i] = None;
        let mut event = FaultEvent::new(s, engine.alive(), i, tick, detection_ms);
        event.cause = cause;
        event
    }

    /// Whether agent `i` was taken out as frozen (and so can be continued back in).
    #[must_use]
    pub fn is_frozen_out(&self, i: usize) -> bool {
        self.frozen[i]
    }

    /// Agent `i` is to rejoin at tick `tick`: in a new process (a restart) or in the one it
    /// was lost in (a continue). The world waits for its request before tick `tick − 1`
    /// (a new process) or `tick`.
    pub fn expect(&mut self, i: usize, tick: u64, new_process: bool) {
        let wait_at = if new_process {
            tick.saturating_sub(1)
        } else {
            tick
        };
        self.expected.push(Expected {
            tick,
            index: i,
            wait_at,
        });
    }

    /// The agents whose scripted rejoin the world must wait for before tick `tick`'s sense
    /// samples go out.
    #[must_use]
    pub fn expected_due(&self, tick: u64) -> Vec<usize> {
        self.expected
            .iter()
            .filter(|e| e.wait_at == tick)
            .map(|e| e.index)
            .collect()
    }

    /// A Ready sentinel from process `pid` for agent `i`, seen before the sense samples of
    /// tick `seen_before` went out. The agent's own live process repeating it is no request.
    pub fn request_join(&mut self, i: usize, pid: i32, alive: bool, seen_before: u64) {
        if alive && self.pids[i] == pid {
            return;
        }
        self.joins[i] = Some(JoinRequest { pid, seen_before });
    }

    #[must_use]
    pub fn has_join(&self, i: usize) -> bool {
        self.joins[i].is_some()
    }

    /// Lets in, at tick `tick`, every agent whose request is in, whose neighbours' messages
    /// of `tick − 1` reached it (see the module doc) and whose scripted rejoin (if any) is
    /// not still ahead; returns the events.
    pub fn admit(
        &mut self,
        tick: u64,
        s: &Scenario,
        engine: &mut WorldEngine,
    ) -> Vec<(usize, FaultEvent)> {
        let mut out = Vec::new();
        for i in 0..self.joins.len() {
            let Some(JoinRequest { pid, seen_before }) = self.joins[i] else {
                continue;
            };
            let same_process = pid == self.pids[i];
            if !same_process && tick <= seen_before {
                continue;
            }
            if self.expected.iter().any(|e| e.index == i && e.tick > tick) {
                continue;
            }
            self.joins[i] = None;
            self.expected.retain(|e| e.index != i);
            self.pids[i] = pid;
            self.frozen[i] = false;
            engine.readmit(i);
            self.welcome.push(i);
            let mut event = FaultEvent::new(s, engine.alive(), i, tick, 0.0);
            event.cause = FaultCause::Rejoined;
            out.push((i, event));
        }
        out
    }

    #[must_use]
    pub fn is_welcome(&self, i: usize) -> bool {
        self.welcome.contains(&i)
    }

    /// After the tick's sense samples are out: the newcomers count for their neighbours
    /// from the next tick.
    pub fn welcomed(&mut self) {
        for i in self.welcome.drain(..) {
            self.removed[i / 64] &= !(1 << (i % 64));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::messages::is_removed;

    fn setup() -> (Scenario, WorldEngine, Membership) {
        let s = Scenario::paper().expect("paper");
        let engine = WorldEngine::new(&s, None);
        let m = Membership::new(s.agents.len(), vec![100, 101, 102, 103, 104]);
        (s, engine, m)
    }

    #[test]
    fn a_newcomer_is_welcomed_then_counted_from_the_next_tick() {
        let (s, mut engine, mut m) = setup();
        let out = m.remove(4, 10, FaultCause::Died, 5.0, &s, &mut engine);
        assert_eq!(out.survivors, [1, 2, 3, 4]);
        assert!(is_removed(&m.removed, 4) && !engine.alive()[4]);
        m.request_join(4, 200, false, 11);
        assert!(
            m.admit(11, &s, &mut engine).is_empty(),
            "a new process seen during tick 10 missed some of tick 10's messages"
        );
        let events = m.admit(12, &s, &mut engine);
        assert_eq!(events.len(), 1);
        assert_eq!(events[0].1.cause, FaultCause::Rejoined);
        assert_eq!(events[0].1.survivors, [1, 2, 3, 4, 5]);
        assert!(engine.alive()[4] && m.is_welcome(4));
        assert!(
            is_removed(&m.removed, 4),
            "still out for its neighbours during its first tick"
        );
        m.welcomed();
        assert!(!is_removed(&m.removed, 4) && !m.is_welcome(4));
        assert_eq!(m.pids[4], 200);
    }

    #[test]
    fn a_scripted_rejoin_waits_for_its_tick_and_a_live_repeat_is_no_request() {
        let (s, mut engine, mut m) = setup();
        m.request_join(0, 100, true, 5);
        assert!(!m.has_join(0), "agent 1's own process repeating Ready");
        m.remove(0, 10, FaultCause::Restarted, 0.0, &s, &mut engine);
        m.expect(0, 15, true);
        m.request_join(0, 300, false, 11);
        assert!(m.admit(12, &s, &mut engine).is_empty(), "too early");
        assert_eq!(
            m.expected_due(14),
            [0],
            "a new process is waited for a tick early"
        );
        assert_eq!(m.admit(15, &s, &mut engine).len(), 1);
        assert!(m.expected_due(14).is_empty());
    }

    #[test]
    fn a_continued_process_rejoins_at_once_and_is_waited_for_at_its_tick() {
        let (s, mut engine, mut m) = setup();
        m.remove(2, 10, FaultCause::Frozen, 300.0, &s, &mut engine);
        m.expect(2, 20, false);
        assert_eq!(m.expected_due(20), [2]);
        // Its subscribers were there all along: seen just before tick 20 is soon enough.
        m.request_join(2, 102, false, 20);
        assert_eq!(m.admit(20, &s, &mut engine).len(), 1);
    }
}
