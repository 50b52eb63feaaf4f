//! Start-up: who is ready, progress for the launcher, and why a start-up failed.

use super::{STARTUP_PROGRESS_NS, WorldAction, WorldError, WorldMachine};
use vtolflock_common::messages::{RunPhase, StatusMsg};

impl WorldMachine {
    pub(super) fn not_ready(&self) -> WorldError {
        let timeout_s = self.timeouts.ready_ns as f64 / 1e9;
        let missing: Vec<u32> = (0..self.ids.len())
            .filter(|&i| !self.ready[i])
            .map(|i| self.ids[i])
            .collect();
        if missing.is_empty() {
            WorldError::PlannerNotReady { timeout_s }
        } else {
            WorldError::NotReady { missing, timeout_s }
        }
    }

    pub(super) fn count_ready(&self) -> usize {
        self.ready.iter().filter(|r| **r).count()
            + usize::from(self.planner.as_ref().is_some_and(|p| p.ready))
    }

    pub(super) fn expected(&self) -> usize {
        self.ids.len() + usize::from(self.planner.is_some())
    }

    pub(super) fn status(
        &self,
        phase: RunPhase,
        tick: u64,
        ready: usize,
        error_m: f64,
    ) -> WorldAction {
        WorldAction::Status(StatusMsg {
            tick,
            ticks_total: self.ticks,
            sim_time_s: vtolflock_common::math::tick_time(tick, self.s.rate_hz),
            phase: phase as u32,
            ready: ready as u32,
            expected: self.expected() as u32,
            _reserved: 0,
            formation_error_m: error_m,
        })
    }

    /// Start-up progress for the launcher: on every change, and at least every 250 ms.
    pub(super) fn startup_progress(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        let ready = self.count_ready();
        if self.last_progress.is_none_or(|(at, count)| {
            count != ready || now_ns.saturating_sub(at) >= STARTUP_PROGRESS_NS
        }) {
            out.push(self.status(RunPhase::StartingUp, 0, ready, f64::NAN));
            self.last_progress = Some((now_ns, ready));
        }
    }
}
