//! CPU time spent on the tick path, as the scheduler accounts it: what a tick costs each
//! process, beside the wall time it takes (`bench lockstep`, the run summary).
//!
//! On the 2-vCPU VM the wall time of a lockstep tick is the sum of the per-CPU chains'
//! CPU time plus the hand-offs between them, so the per-process figure says where a tick
//! goes: the world's serial part, and each agent's turn (its wake-up, reads, law, writes).

/// CPU time this thread has used so far, ns (`CLOCK_THREAD_CPUTIME_ID`: user and system
/// time; a syscall, not the vDSO: read it at the ends of a loop, not in every tick).
#[must_use]
pub fn thread_cpu_ns() -> u64 {
    crate::messages::clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time of a process's main thread (or of any thread, given its id), ns: the first
/// field of `/proc/ID/schedstat`, the same account as [`thread_cpu_ns`] read from outside;
/// exact for a thread off the CPU (a running one's lags by up to a scheduler tick). `None`
/// once it is gone.
#[must_use]
pub fn main_thread_cpu_ns(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/schedstat")).ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// A tick loop's CPU time per tick, counted from the end of its first tick: start-up and
/// the first tick's cold caches and page faults are left out, as the wall time leaves
/// them out.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickCpu {
    /// (CPU ns, ticks done) at the mark.
    mark: Option<(u64, u64)>,
}

impl TickCpu {
    #[must_use]
    pub const fn new() -> Self {
        Self { mark: None }
    }

    /// Marks the start at the first call with at least one tick done; later calls only
    /// compare.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn start_after_first(&mut self, ticks_done: u64) {
        if self.mark.is_none() && ticks_done >= 1 {
            self.mark = Some((thread_cpu_ns(), ticks_done));
        }
    }

    /// CPU ns per tick since the mark; `None` without a mark or a tick since.
    #[must_use]
    pub fn per_tick_ns(&self, ticks_done: u64) -> Option<f64> {
        let (cpu, ticks) = self.mark?;
        let n = ticks_done.checked_sub(ticks).filter(|&n| n > 0)?;
        Some(thread_cpu_ns().saturating_sub(cpu) as f64 / n as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Spins until this thread has used `ns` of CPU.
    fn burn(ns: u64) {
        let from = thread_cpu_ns();
        while thread_cpu_ns() - from < ns {
            std::hint::spin_loop();
        }
    }

    #[test]
    fn the_cost_per_tick_counts_cpu_from_the_first_tick_on() {
        let mut cpu = TickCpu::new();
        assert_eq!(cpu.per_tick_ns(5), None, "no mark yet");
        cpu.start_after_first(0);
        assert_eq!(cpu.per_tick_ns(5), None, "tick 0 not done: still no mark");
        burn(50_000_000); // the first tick's cost: before the mark
        cpu.start_after_first(1);
        assert_eq!(cpu.per_tick_ns(1), None, "no tick since the mark");
        burn(40_000_000);
        cpu.start_after_first(3); // ignored: the mark stays at tick 1
        let per_tick = cpu.per_tick_ns(5).expect("4 ticks since the mark");
        // 40 ms over 4 ticks, plus the few µs the clock reads themselves cost.
        assert!((10e6..11e6).contains(&per_tick), "{per_tick}");
    }

    #[test]
    fn sleeping_costs_no_cpu_and_schedstat_agrees_with_the_thread_clock() {
        // SAFETY: gettid has no preconditions.
        let tid = u32::try_from(unsafe { libc::gettid() }).expect("a thread id is positive");
        let before = main_thread_cpu_ns(tid).expect("this thread's schedstat");
        let t0 = thread_cpu_ns();
        std::thread::sleep(std::time::Duration::from_millis(30));
        assert!(thread_cpu_ns() - t0 < 10_000_000, "a sleep is not CPU time");
        burn(20_000_000);
        // Off the CPU, its account is brought up to date (a running thread's lags a tick).
        std::thread::sleep(std::time::Duration::from_millis(5));
        let used = main_thread_cpu_ns(tid).expect("this thread's schedstat") - before;
        let clock = thread_cpu_ns() - t0;
        assert!(
            used >= 20_000_000 && used <= clock + 1_000_000,
            "{used} against {clock}"
        );
        assert_eq!(main_thread_cpu_ns(u32::MAX), None, "no such process");
    }
}
