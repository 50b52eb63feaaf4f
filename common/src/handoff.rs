//! What a wake-up costs on this machine, across CPUs against on one CPU: measured once per
//! process, for the wake plan's choice between one chain and one per CPU, and for how much
//! longer the world's CPU's chain or group is than the others
//! ([`crate::wake::WakePlan::world_group_extra_for`]).
//!
//! On one 2-vCPU VM a hand-off across CPUs cost 35 µs against 1.1 µs on one CPU; on another,
//! 7.5 against 3.8 µs (docs/performance-log.md); on the one of docs/benchmarks.md, 32
//! against 3.7 µs. Which wake plan is fastest for a small flock
//! turns on that difference, so it is measured rather than assumed: two threads pass a turn
//! through a futex word, first both on the first CPU, then on the first and the second.
//! Threads, not processes, so no address-space switch is counted; the difference between
//! the two placements, which is what the plan needs, is the cross-CPU wake-up's own.

use crate::futex;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Round trips timed per placement, after as many again to warm up.
const ROUND_TRIPS: usize = 200;

/// A placement whose measurement takes longer than this (a machine too busy to say) gives
/// up: every launch of a flock in pinned chains or groups pays the measurement,
/// [`WANTED`] times or more, each 5–25 ms on a quiet VM (about 22 ms on the 2-vCPU guest of
/// docs/performance-log.md, whose cross-CPU hand-off costs 20–29 µs).
const GIVE_UP: Duration = Duration::from_millis(250);

/// Measurements of the difference kept, of which the median is used. A single one decided
/// the groups of a whole run, and of every round of a bench: on a noisy guest two bench
/// runs of ten came out cut equal, and 4 of 88 measurements there gave a hand-off across of
/// 0.2 µs, the two threads passing the turn without either going to sleep
/// (docs/performance-log.md).
const WANTED: usize = 3;

/// Attempts at most, for the [`WANTED`] measurements.
const MAX_ATTEMPTS: usize = 6;

/// The one-way hand-off across the first two allowed CPUs minus the one on the first CPU
/// alone: the median of up to [`WANTED`] measurements in which the peer slept, taken at the
/// first call, then remembered. `None` with fewer than two allowed CPUs, where pinning
/// fails, or where no attempt of [`MAX_ATTEMPTS`] measured a wake-up (the machine too busy
/// to measure within a quarter of a second per placement, or the peer never asleep; said
/// once, as a warning).
pub fn cross_cpu_extra() -> Option<Duration> {
    static EXTRA: OnceLock<Option<Duration>> = OnceLock::new();
    *EXTRA.get_or_init(|| {
        let allowed = crate::rt::allowed_cpus().ok()?;
        let (&a, &b) = (allowed.first()?, allowed.get(1)?);
        let attempt = || {
            let same = one_way(a, a, GIVE_UP)?;
            let across = one_way(a, b, GIVE_UP)?;
            tracing::debug!(?same, ?across, "hand-off measured");
            wake_up_extra(same, across)
        };
        let extra = median((0..MAX_ATTEMPTS).filter_map(|_| attempt()).take(WANTED));
        match extra {
            Some(extra) => tracing::debug!(?extra, "cross-CPU wake-up's extra cost"),
            None => tracing::warn!(
                "the cross-CPU wake-up could not be measured on CPUs {a} and {b} \
                 (too busy, pinning failed, or the turn never found its thread asleep): \
                 wake plans take it as unknown"
            ),
        }
        extra
    })
}

/// What a wake-up across CPUs costs beyond one on the same CPU, or `None` if the measured
/// hand-off across was the cheaper: a hand-off on one CPU is a context switch, and one
/// across can only be cheaper when the sleeper never slept (the turn came back before its
/// wait began, both CPUs awake), which is not the wake-up the plans need.
fn wake_up_extra(same: Duration, across: Duration) -> Option<Duration> {
    across.checked_sub(same)
}

/// The median (the upper of the middle two for an even count); `None` for none.
fn median<T: Ord + Copy>(values: impl Iterator<Item = T>) -> Option<T> {
    let mut values: Vec<T> = values.collect();
    values.sort_unstable();
    values.get(values.len() / 2).copied()
}

/// The median one-way hand-off between a thread on `cpu_a` and one on `cpu_b`; `None` if
/// either cannot be pinned or the whole takes longer than `give_up`.
fn one_way(cpu_a: usize, cpu_b: usize, give_up: Duration) -> Option<Duration> {
    // Even: thread a's turn; odd: thread b's. Each side waits for its parity, then adds one.
    let turn = AtomicU32::new(0);
    let started = Instant::now();
    let pass = |parity: u32| -> bool {
        loop {
            let now = turn.load(Ordering::Acquire);
            if now == u32::MAX {
                return false;
            }
            if now % 2 == parity {
                turn.store(now + 1, Ordering::Release);
                futex::wake_one(&turn);
                return true;
            }
            if started.elapsed() > give_up {
                return false;
            }
            futex::wait(&turn, now, Duration::from_millis(50));
        }
    };
    std::thread::scope(|scope| {
        let b = scope.spawn(|| {
            if crate::rt::set_affinity(&[cpu_b]).is_err() {
                // Unblocks thread a, which then sees the measurement fail.
                turn.store(u32::MAX, Ordering::Release);
                futex::wake_one(&turn);
                return false;
            }
            (0..2 * ROUND_TRIPS).all(|_| pass(1))
        });
        let a = scope.spawn(|| {
            crate::rt::set_affinity(&[cpu_a]).ok()?;
            let mut samples = Vec::with_capacity(ROUND_TRIPS);
            for i in 0..2 * ROUND_TRIPS {
                let t = Instant::now();
                // A round trip: this side's pass, then the wait for the other's.
                if !pass(0) {
                    return None;
                }
                if i >= ROUND_TRIPS {
                    samples.push(t.elapsed());
                }
            }
            median(samples.into_iter()).map(|round_trip| round_trip / 2)
        });
        let a = a.join().ok().flatten();
        let b_ok = b.join().unwrap_or(false);
        a.filter(|_| b_ok)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Generous: the tests check the measurement, not how busy the machine is.
    const PATIENT: Duration = Duration::from_secs(60);

    #[test]
    fn the_hand_off_is_measured_on_one_cpu_and_across_two() {
        let allowed = crate::rt::allowed_cpus().expect("affinity");
        let same = one_way(allowed[0], allowed[0], PATIENT).expect("one CPU");
        assert!(same > Duration::ZERO, "{same:?}");
        if let Some(&other) = allowed.get(1) {
            let across = one_way(allowed[0], other, PATIENT).expect("two CPUs");
            assert!(across > Duration::ZERO, "{across:?}");
        }
    }

    #[test]
    fn the_kept_extra_is_the_median_of_the_measurements() {
        let us = Duration::from_micros;
        let median_us = |xs: &[u64]| median(xs.iter().copied().map(us));
        assert_eq!(median_us(&[20, 2, 25]), Some(us(20)));
        assert_eq!(median_us(&[25, 19]), Some(us(25)));
        assert_eq!(median_us(&[22]), Some(us(22)));
        assert_eq!(median_us(&[]), None);
    }

    #[test]
    fn a_hand_off_across_cheaper_than_on_one_cpu_is_no_wake_up() {
        let us = Duration::from_micros;
        assert_eq!(wake_up_extra(us(3), us(25)), Some(us(22)));
        assert_eq!(wake_up_extra(us(3), us(3)), Some(Duration::ZERO));
        // Both threads awake: the turn passed through the cache, no one slept.
        assert_eq!(wake_up_extra(us(3), Duration::from_nanos(200)), None);
    }

    #[test]
    fn a_cpu_that_cannot_be_used_fails_the_measurement() {
        let allowed = crate::rt::allowed_cpus().expect("affinity");
        assert_eq!(one_way(allowed[0], 1 << 20, PATIENT), None);
    }

    #[test]
    fn a_measurement_that_cannot_finish_in_time_gives_up() {
        let allowed = crate::rt::allowed_cpus().expect("affinity");
        assert_eq!(one_way(allowed[0], allowed[0], Duration::ZERO), None);
    }
}
