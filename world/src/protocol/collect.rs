//! Tick k's sense samples out and its commands in: who is woken, who is missing, and (real
//! time) which commands missed their deadline.

use super::{COMMAND_BUDGET, MS, Stage, WorldAction, WorldMachine};
use crate::report::FaultCause;
use vtolflock_common::messages::{SENSE_FLAG_REMOVED, SENSE_FLAG_WELCOME, SenseMsg, is_removed};

impl WorldMachine {
    /// Tick k's sense samples and wake-ups.
    pub(super) fn begin_collect(&mut self, start_ns: u64, now_ns: u64, out: &mut Vec<WorldAction>) {
        let k = self.k;
        if let Some(d) = &mut self.realtime {
            if now_ns > start_ns + d.period_ns {
                d.report.overruns += 1;
            }
            d.collect_until_ns = start_ns + (d.period_ns as f64 * COMMAND_BUDGET) as u64;
        }
        self.tick_started_ns = now_ns;
        let tracker = self.engine.tracker_state();
        // Chains on other CPUs first: their wake-up takes longest to land, and they can run
        // while this CPU serves its own chain. Each chain's samples precede its Tick.
        for c in (0..self.plan.chains().len()).rev() {
            let chain = &self.plan.chains()[c];
            for &i in chain.iter().filter(|&&i| self.engine.alive()[i]) {
                let welcome = self.members.is_welcome(i);
                out.push(WorldAction::Sense {
                    index: i,
                    msg: SenseMsg {
                        tick: k,
                        send_ns: 0,
                        agent_id: self.ids[i],
                        flags: if welcome { SENSE_FLAG_WELCOME } else { 0 },
                        state: self.engine.states()[i].to_array(),
                        removed: self.members.removed,
                        reference: tracker,
                    },
                });
            }
            // The chain starts at its first member in the flock; a newcomer is woken on its
            // own (the chain goes round it this tick, it answers the world directly).
            let alive = self.engine.alive();
            let removed = &self.members.removed;
            if let Some(&head) = chain.iter().find(|&&i| alive[i] && !is_removed(removed, i)) {
                out.push(WorldAction::WakeAgent { index: head });
            }
            for &i in chain.iter().filter(|&&i| self.members.is_welcome(i)) {
                out.push(WorldAction::WakeAgent { index: i });
            }
        }
        self.welcome_now.clear();
        self.welcome_now
            .extend((0..self.ids.len()).filter(|&i| self.members.is_welcome(i)));
        // Newcomers count for their neighbours from the next tick on, when their first
        // message (of this tick) is there to be read.
        self.members.welcomed();
        self.answered.iter_mut().for_each(|a| *a = false);
        self.pending = self.engine.alive().iter().filter(|a| **a).count();
        self.stage = Stage::Collect;
    }

    /// Lockstep, at the watchdog or a dead-node notice: an agent whose process is gone will
    /// never answer, and one that has not answered within the liveness deadline is taken as
    /// frozen; either is removed at this tick (the failsafe). A frozen agent is told so; if
    /// it is continued, it asks to rejoin.
    pub(super) fn check_missing(&mut self, gone: &[i32], now_ns: u64, out: &mut Vec<WorldAction>) {
        let waited = now_ns.saturating_sub(self.tick_started_ns);
        let overdue = waited > self.freeze_ns;
        if gone.is_empty() && !overdue {
            return;
        }
        let k = self.k;
        let n = self.ids.len();
        // In a chain only the first member still owing its command can be frozen; those
        // after it are waiting for its hand-over.
        let mut blockers: Vec<usize> = Vec::new();
        if overdue {
            for chain in self.plan.chains() {
                if let Some(&i) = chain.iter().find(|&&i| {
                    self.engine.alive()[i] && !self.answered[i] && !self.welcome_now.contains(&i)
                }) {
                    blockers.push(i);
                }
            }
            blockers.extend(self.welcome_now.iter().copied());
        }
        let mut removed_now = false;
        for i in 0..n {
            let dead = gone.contains(&self.members.pids[i]);
            let frozen = overdue && blockers.contains(&i);
            if !(self.engine.alive()[i] && !self.answered[i] && (dead || frozen)) {
                continue;
            }
            let cause = if dead {
                FaultCause::Died
            } else {
                FaultCause::Frozen
            };
            let ms = waited as f64 / MS;
            let event = self
                .members
                .remove(i, k, cause, ms, &self.s, &mut self.engine);
            self.tell_removed(i, out);
            self.pending -= 1;
            tracing::warn!(
                agent = self.ids[i],
                tick = k,
                detection_ms = ms,
                connected = event.connected,
                lambda2 = event.lambda2,
                cause = %cause.as_str(),
                "agent lost; removed from the flock"
            );
            self.log_agent_event(event, out);
            out.push(WorldAction::CleanupDeadNodes);
            removed_now = true;
        }
        if removed_now {
            // A chain may have stopped at the lost agent: wake whoever is next in line. A
            // second wake-up of one already running is harmless: a token without a sample
            // is dropped, and the data of tick k+1 depends only on tick k, which is complete
            // before any sample of k+1 goes out.
            for chain in self.plan.chains().iter().filter(|c| c.len() > 1) {
                if let Some(&i) = chain.iter().find(|&&i| {
                    self.engine.alive()[i] && !self.answered[i] && !self.welcome_now.contains(&i)
                }) {
                    out.push(WorldAction::WakeAgent { index: i });
                }
            }
        }
    }

    /// The removed agent gets one more sample, flagged REMOVED, and a wake-up.
    pub(super) fn tell_removed(&self, i: usize, out: &mut Vec<WorldAction>) {
        out.push(WorldAction::Sense {
            index: i,
            msg: SenseMsg {
                tick: self.k,
                send_ns: 0,
                agent_id: self.ids[i],
                flags: SENSE_FLAG_REMOVED,
                state: [0.0; 6],
                removed: self.members.removed,
                reference: [0.0; 6],
            },
        });
        out.push(WorldAction::WakeAgent { index: i });
    }

    /// The end of tick k's collection: every command in, or (real time) the budget spent.
    pub(super) fn close_collect(&mut self, gone: &[i32], now_ns: u64, out: &mut Vec<WorldAction>) {
        self.account_misses(gone, out);
        self.end_tick(now_ns, out);
    }

    /// Real time, at the end of tick k's budget: missing commands are held and counted; a
    /// dead process is removed, and so is one silent for the liveness deadline in ticks.
    pub(super) fn account_misses(&mut self, gone: &[i32], out: &mut Vec<WorldAction>) {
        let k = self.k;
        let Some(d) = &mut self.realtime else { return };
        let mut lost: Vec<(usize, FaultCause, u64)> = Vec::new();
        for i in 0..self.ids.len() {
            if !self.engine.alive()[i] || self.answered[i] {
                continue;
            }
            d.report.misses[i] += 1;
            let silent = k.saturating_sub(d.last_heard[i]);
            let dead = gone.contains(&self.members.pids[i]);
            if dead || silent >= self.s.liveness_deadline_ticks {
                let cause = if dead {
                    FaultCause::Died
                } else {
                    FaultCause::Frozen
                };
                lost.push((i, cause, silent));
            }
        }
        let period_ms = self.s.dt() * 1e3;
        for (i, cause, silent) in lost {
            let mut event = self.members.remove(
                i,
                k,
                cause,
                silent as f64 * period_ms,
                &self.s,
                &mut self.engine,
            );
            event.detection_ticks = silent;
            self.tell_removed(i, out);
            self.log_agent_event(event, out);
        }
        self.pending = 0;
    }
}
