//! How long to poll for a wake-up before blocking, learned from how the polls went.
//!
//! On a quiet 2-vCPU VM a short poll that yields between looks (`services::spin_then_wait`)
//! saves the sleep/wake-up cycle, whose cross-CPU part costs tens of µs: `bench lockstep`
//! at N = 5 ran 2.6–3.5× faster with 20–50 µs of spin than without. On a loaded machine the
//! same poll loses: every `sched_yield` hands the CPU to a CPU-bound neighbour for its whole
//! slice (N = 5 ran 3.8× *slower* with 50 µs beside a `cargo build`). A quiet machine misses
//! now and then (a tick that took longer), a loaded one almost always, so the poll stays on
//! until [`MISSES_OFF`] polls in a row missed, and then stays off. Once off, every process
//! polls again at the same probe ticks (the flock is in lockstep, so they all probe together,
//! as they must for a probe to succeed): a few lost slices per process every [`PROBE_EVERY`]
//! ticks while the load lasts, and the full speed back at the first probe after it.

use std::time::Duration;

/// With the poll off, ticks between two probes.
pub const PROBE_EVERY: u64 = 1024;

/// Polls in a row that must miss to turn polling off.
pub const MISSES_OFF: u32 = 8;

/// The poll budget of one process's waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AdaptiveSpin {
    max: Duration,
    on: bool,
    misses_in_a_row: u32,
}

impl AdaptiveSpin {
    /// Starts polling up to `max` (zero: never poll).
    #[must_use]
    pub fn new(max: Duration) -> Self {
        Self {
            max,
            on: true,
            misses_in_a_row: 0,
        }
    }

    /// The poll before the wait for tick `tick`.
    #[must_use]
    pub fn budget(&self, tick: u64) -> Duration {
        if self.on || tick.is_multiple_of(PROBE_EVERY) {
            self.max
        } else {
            Duration::ZERO
        }
    }

    /// How a poll of `polled` went: whether it caught its event within that time.
    pub fn record(&mut self, polled: Duration, caught: bool) {
        if polled.is_zero() {
            return;
        }
        if caught {
            self.on = true;
            self.misses_in_a_row = 0;
        } else {
            self.misses_in_a_row = self.misses_in_a_row.saturating_add(1);
            if self.misses_in_a_row >= MISSES_OFF {
                self.on = false;
            }
        }
    }
}

/// A gang member's two poll budgets: the usual one before every wait, and the tail poll
/// after its group's last answer of a tick (`[transport] tail_spin_us`), each learning from
/// its own polls: a tail poll that keeps missing (a loaded machine, a slow world) turns off
/// only itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaitPolls {
    usual: AdaptiveSpin,
    tail: AdaptiveSpin,
}

impl WaitPolls {
    /// Polls of up to `usual` before every wait, `tail` after a group's last answer.
    #[must_use]
    pub fn new(usual: Duration, tail: Duration) -> Self {
        Self {
            usual: AdaptiveSpin::new(usual),
            tail: AdaptiveSpin::new(tail),
        }
    }

    /// The poll before the wait for tick `tick`, after the group's last answer or not.
    #[must_use]
    pub fn budget(&self, tick: u64, after_last: bool) -> Duration {
        match after_last {
            true => self.tail.budget(tick),
            false => self.usual.budget(tick),
        }
    }

    /// How that poll went ([`AdaptiveSpin::record`]).
    pub fn record(&mut self, after_last: bool, polled: Duration, caught: bool) {
        match after_last {
            true => self.tail.record(polled, caught),
            false => self.usual.record(polled, caught),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAX: Duration = Duration::from_micros(50);

    #[test]
    fn a_caught_event_keeps_the_poll_on() {
        let mut s = AdaptiveSpin::new(MAX);
        for tick in 1..100 {
            assert_eq!(s.budget(tick), MAX);
            s.record(s.budget(tick), true);
        }
    }

    #[test]
    fn misses_now_and_then_keep_it_on() {
        let mut s = AdaptiveSpin::new(MAX);
        for tick in 1..1000 {
            assert_eq!(s.budget(tick), MAX, "tick {tick}");
            // Every third poll misses, and seven in a row once.
            let caught = tick % 3 != 0 && !(501..508).contains(&tick);
            s.record(s.budget(tick), caught);
        }
    }

    #[test]
    fn a_run_of_misses_turns_it_off_until_a_probe_catches() {
        let mut s = AdaptiveSpin::new(MAX);
        for tick in 1..=u64::from(MISSES_OFF) {
            assert_eq!(s.budget(tick), MAX);
            s.record(MAX, false);
        }
        assert_eq!(s.budget(20), Duration::ZERO);
        assert_eq!(s.budget(PROBE_EVERY - 1), Duration::ZERO);
        assert_eq!(
            s.budget(PROBE_EVERY),
            MAX,
            "every process probes at this tick"
        );
        // A failed probe keeps it off; a blocking wait (no poll) tells nothing.
        s.record(MAX, false);
        s.record(Duration::ZERO, true);
        assert_eq!(s.budget(PROBE_EVERY + 1), Duration::ZERO);
        // A probe that caught its event turns it back on.
        s.record(s.budget(2 * PROBE_EVERY), true);
        assert_eq!(s.budget(2 * PROBE_EVERY + 1), MAX);
    }

    #[test]
    fn the_tail_poll_serves_only_after_a_last_answer_and_learns_apart() {
        let tail = Duration::from_micros(1000);
        let mut p = WaitPolls::new(Duration::ZERO, tail);
        assert_eq!(
            (p.budget(1, false), p.budget(1, true)),
            (Duration::ZERO, tail)
        );
        // Tail polls that keep missing turn off the tail poll only.
        let mut q = WaitPolls::new(MAX, tail);
        for tick in 1..=u64::from(MISSES_OFF) {
            q.record(true, q.budget(tick, true), false);
        }
        assert_eq!(q.budget(20, true), Duration::ZERO);
        assert_eq!(q.budget(20, false), MAX);
        p.record(false, Duration::ZERO, false);
        assert_eq!(p.budget(20, true), tail);
    }

    #[test]
    fn no_budget_never_polls() {
        let mut s = AdaptiveSpin::new(Duration::ZERO);
        for tick in [0, 1, PROBE_EVERY, 5 * PROBE_EVERY] {
            assert_eq!(s.budget(tick), Duration::ZERO);
            s.record(Duration::ZERO, false);
        }
    }
}
