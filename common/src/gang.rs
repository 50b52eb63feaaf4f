//! Gang wake-ups ([`crate::wake::WakeStrategy::Gang`]): one futex word per CPU's group of
//! agents, and a count of answers that wakes the world once, when the last one is in.
//!
//! A wake-up chain costs every agent a `FUTEX_WAKE` of its successor, and a broadcast costs
//! the world one per agent (and an iceoryx2 notify each). Here the agents of a group all
//! sleep on their group's word: the world publishes their sense samples, then bumps the
//! group's word and wakes the whole group with one `FUTEX_WAKE`. Each bump an agent sees is
//! a turn handed to it, as a chain's token is: one with no new sample in its port is
//! dropped, as a chain's is. Each agent answers by counting itself in ([`Gang::arrive`]);
//! only the arrival that reaches the world's target ([`Gang::expect`]) notifies the world.
//!
//! The count is a hint, as the chains' tails are: the world still reads every command port
//! and decides by what it finds. An arrival the world did not expect (a late agent of an
//! earlier tick) can only wake it early; it then finds a command missing and sets a new
//! target. A missing one (a dead agent) leaves it asleep until its watchdog, as a broken
//! chain does.
//!
//! The segment is `/dev/shm/<run prefix>gang` ([`crate::shm_map`]), so the run's clean-up by
//! prefix removes it with iceoryx2's files.

use crate::run::RunId;
use crate::shm_map::{self, Creation, ShmMap};
use std::io;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

/// Groups a segment holds: one per CPU a run plans for, at most.
pub const MAX_GANGS: usize = 64;

/// The groups of a mask (bit g for group g), highest first: the order the world wakes them.
pub fn groups_in(mut mask: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        if mask == 0 {
            return None;
        }
        let group = 63 - mask.leading_zeros() as usize;
        mask &= !(1 << group);
        Some(group)
    })
}

/// One cache-line pair per slot, so that no two groups' words (nor the count) share a line.
const SLOT_BYTES: usize = 128;
const SEGMENT_BYTES: usize = (MAX_GANGS + 1) * SLOT_BYTES;

#[repr(C)]
struct GroupSlot {
    /// Bumped once per wake-up of the group: the futex word.
    seq: AtomicU32,
    /// Agents of the group inside `FUTEX_WAIT`: a bump without sleepers makes no syscall.
    sleepers: AtomicU32,
    /// The last word whose wake-up was passed on to the whole group ([`Gang::relay`]).
    relayed: AtomicU32,
    /// Until when (`monotonic_ns`) a member looks at the word without sleeping
    /// ([`Gang::await_change`]'s poll), 0 when none does: while one does, a
    /// [`Gang::wake_one_to_relay`] makes no syscall, since that one relays. A time, not a
    /// flag, so that a member killed while it looked blocks no wake-up past its poll.
    watch_until_ns: AtomicU64,
    /// Answers of the group's members since the run began (wrapping).
    answered: AtomicU32,
    /// The answer that completes the group's turns of its latest wake-up ([`Gang::due`]).
    done_at: AtomicU32,
}

#[repr(C)]
struct CountSlot {
    /// Answers counted in since the run began (wrapping).
    arrived: AtomicU32,
    /// The arrival that should wake the world.
    target: AtomicU32,
}

/// A run's gang segment, mapped.
#[derive(Debug)]
pub struct Gang {
    map: ShmMap,
}

impl Gang {
    /// Opens the run's segment, creating it if this process is the first (the world and the
    /// agents start in any order; a new segment is all zeros, which is a valid state).
    ///
    /// # Errors
    /// The OS error of opening, sizing or mapping it, with its path.
    pub fn open(run: &RunId) -> io::Result<Self> {
        let map = ShmMap::open(&shm_map::path(run, "gang"), SEGMENT_BYTES, Creation::Either)?;
        Ok(Self { map })
    }

    fn group(&self, g: usize) -> &GroupSlot {
        assert!(g < MAX_GANGS, "gang group {g} out of range");
        // SAFETY: slot g lies inside the mapping (checked above), is 128-byte aligned in a
        // page-aligned mapping, and holds only atomics, for which any bytes are valid.
        unsafe { &*self.map.as_ptr().add(g * SLOT_BYTES).cast::<GroupSlot>() }
    }

    fn count(&self) -> &CountSlot {
        // SAFETY: the last slot, inside the mapping, aligned, atomics only (as in `group`).
        unsafe {
            &*self
                .map
                .as_ptr()
                .add(MAX_GANGS * SLOT_BYTES)
                .cast::<CountSlot>()
        }
    }

    /// Group `g`'s word now: read it before looking for work, then [`Self::wait`] on it.
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn seq(&self, g: usize) -> u32 {
        self.group(g).seq.load(Ordering::SeqCst)
    }

    /// Group `g`'s next wake-up hands out `turns` turns: the member whose answer is the
    /// last of them learns so from [`Self::answer`]. Call it before the wake-up. A hint, as
    /// the count is: a late answer of an earlier turn only moves who is told.
    pub fn due(&self, g: usize, turns: u32) {
        let slot = self.group(g);
        let now = slot.answered.load(Ordering::SeqCst);
        slot.done_at
            .store(now.wrapping_add(turns), Ordering::SeqCst);
    }

    /// A member of group `g` has answered: whether it is the last answer of its group's
    /// latest wake-up ([`Self::due`]), and so its CPU has no other member left to run.
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn answer(&self, g: usize) -> bool {
        let slot = self.group(g);
        let now = slot.answered.fetch_add(1, Ordering::SeqCst).wrapping_add(1);
        now == slot.done_at.load(Ordering::SeqCst)
    }

    /// Wakes every agent of group `g` that sleeps, and makes the next [`Self::wait`] of one
    /// that does not yet return at once.
    pub fn wake(&self, g: usize) {
        let slot = self.group(g);
        let word = slot.seq.fetch_add(1, Ordering::SeqCst).wrapping_add(1);
        // Woken here: no member need pass it on.
        slot.relayed.store(word, Ordering::SeqCst);
        if slot.sleepers.load(Ordering::SeqCst) > 0 {
            crate::futex::wake_all(&slot.seq);
        }
    }

    /// As [`Self::wake`], but wakes one sleeper only, and the first member to see the new
    /// word wakes the rest ([`Self::relay`]). For a group on another CPU than the caller:
    /// every wake-up of a task on another CPU costs the waker an interrupt to that CPU
    /// (a VM exit on a VM), and from a member the group's wake-ups are all local.
    pub fn wake_one_to_relay(&self, g: usize) {
        let slot = self.group(g);
        slot.seq.fetch_add(1, Ordering::SeqCst);
        // A watcher sees the bump and relays it: no syscall, and no interrupt to its CPU.
        // (It clears its mark before it counts itself a sleeper and looks at the word again,
        // and the bump comes before this read: if this read saw the mark, that look sees the
        // bump.) A mark past its time is a watcher that died looking.
        let until = slot.watch_until_ns.load(Ordering::SeqCst);
        let watched = until != 0 && crate::messages::monotonic_ns() < until;
        if !watched && slot.sleepers.load(Ordering::SeqCst) > 0 {
            crate::futex::wake_one(&slot.seq);
        }
    }

    /// A member of group `g` has seen its word at `word`: if neither that word's wake-up
    /// nor a later one has been passed on yet (a [`Self::wake_one_to_relay`]), this member
    /// wakes the group's other sleepers. Every member calls it on every change it sees; all
    /// but one only read.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn relay(&self, g: usize, word: u32) {
        let slot = self.group(g);
        let mut passed = slot.relayed.load(Ordering::SeqCst);
        loop {
            // Words wrap: `word` is newer when it is less than half the range ahead.
            if word.wrapping_sub(passed) as i32 <= 0 {
                return;
            }
            match slot.relayed.compare_exchange_weak(
                passed,
                word,
                Ordering::SeqCst,
                Ordering::SeqCst,
            ) {
                Ok(_) => break,
                Err(now) => passed = now,
            }
        }
        if slot.sleepers.load(Ordering::SeqCst) > 0 {
            crate::futex::wake_all(&slot.seq);
        }
    }

    /// Looks at group `g`'s word until it is not `seen` or `spin` is over, yielding the CPU
    /// between looks, then sleeps for the rest of `timeout` if it still is: the word when it
    /// returns, and whether the look caught the change. A signal returns early, as a
    /// wake-up does.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn await_change(
        &self,
        g: usize,
        seen: u32,
        spin: Duration,
        timeout: Duration,
    ) -> (u32, bool) {
        if !spin.is_zero() {
            let mark = &self.group(g).watch_until_ns;
            let spin_ns = u64::try_from(spin.as_nanos()).unwrap_or(u64::MAX);
            mark.store(
                crate::messages::monotonic_ns().saturating_add(spin_ns),
                Ordering::SeqCst,
            );
            let until = std::time::Instant::now() + spin;
            let seen_change = loop {
                let now = self.seq(g);
                if now != seen {
                    break Some((now, std::time::Instant::now() <= until));
                }
                if std::time::Instant::now() >= until {
                    break None;
                }
                // SAFETY: sched_yield has no preconditions.
                unsafe { libc::sched_yield() };
            };
            mark.store(0, Ordering::SeqCst);
            if let Some(found) = seen_change {
                return found;
            }
        }
        (self.wait(g, seen, timeout), false)
    }

    /// Sleeps while group `g`'s word is still `seen`, at most `timeout`; the word when it
    /// returns. A signal returns early, as a wake-up does.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn wait(&self, g: usize, seen: u32, timeout: Duration) -> u32 {
        let slot = self.group(g);
        // The sleeper count goes up before the kernel compares the word, and the waker bumps
        // the word before it reads the count (both SeqCst): one of them sees the other.
        slot.sleepers.fetch_add(1, Ordering::SeqCst);
        if slot.seq.load(Ordering::SeqCst) == seen {
            crate::futex::wait(&slot.seq, seen, timeout);
        }
        slot.sleepers.fetch_sub(1, Ordering::SeqCst);
        slot.seq.load(Ordering::SeqCst)
    }

    /// An agent has answered: whether it is the arrival the world waits for, and so must
    /// wake it.
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn arrive(&self) -> bool {
        let c = self.count();
        let now = c.arrived.fetch_add(1, Ordering::SeqCst).wrapping_add(1);
        now == c.target.load(Ordering::SeqCst)
    }

    /// The count of answers now. The world reads it before it reads the command ports, and
    /// hands it to [`Self::expect`] after: an answer it did not find there comes after this.
    #[must_use]
    pub fn arrivals(&self) -> u32 {
        self.count().arrived.load(Ordering::SeqCst)
    }

    /// The world still lacks `owed` answers, none of them counted by `since` (an
    /// [`Self::arrivals`] from before it last read the ports): the arrival `owed` after
    /// `since` wakes it. Returns whether that many are in already; then it must not sleep,
    /// since nobody will wake it.
    #[must_use]
    pub fn expect(&self, since: u32, owed: usize) -> bool {
        let c = self.count();
        let owed = owed as u32;
        c.target.store(since.wrapping_add(owed), Ordering::SeqCst);
        // An arrival before the store read the old target and woke nobody: count it here.
        c.arrived.load(Ordering::SeqCst).wrapping_sub(since) >= owed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::time::Instant;

    struct Segment(RunId, Gang);

    impl Segment {
        fn new() -> Self {
            let run = RunId::fresh();
            let gang = Gang::open(&run).expect("open");
            Self(run, gang)
        }
    }

    impl Drop for Segment {
        fn drop(&mut self) {
            let _ = self.0.remove_all();
        }
    }

    #[test]
    fn the_groups_of_a_mask_come_highest_first_each_once() {
        assert_eq!(groups_in(0).count(), 0);
        assert_eq!(groups_in(0b1011).collect::<Vec<_>>(), vec![3, 1, 0]);
        assert_eq!(
            groups_in(1 << 63 | 1).collect::<Vec<_>>(),
            vec![MAX_GANGS - 1, 0]
        );
    }

    #[test]
    fn two_openers_share_one_segment_and_the_run_cleanup_removes_it() {
        let s = Segment::new();
        let other = Gang::open(&s.0).expect("second open");
        s.1.wake(3);
        assert_eq!(other.seq(3), 1);
        assert_eq!(other.seq(2), 0);
        drop(other);
        assert_eq!(s.0.leftovers().len(), 1, "{:?}", s.0.leftovers());
        let removed = s.0.remove_all();
        assert_eq!(removed.len(), 1);
        assert!(s.0.leftovers().is_empty());
    }

    #[test]
    fn a_wake_before_the_wait_is_not_lost() {
        let s = Segment::new();
        let seen = s.1.seq(0);
        s.1.wake(0);
        let t = Instant::now();
        assert_eq!(s.1.wait(0, seen, Duration::from_secs(5)), seen + 1);
        assert!(t.elapsed() < Duration::from_secs(1));
    }

    #[test]
    fn a_look_catches_a_change_within_its_spin_and_a_sleep_one_after() {
        let s = Arc::new(Segment::new());
        s.1.wake(2);
        assert_eq!(
            s.1.await_change(2, 0, Duration::from_millis(50), Duration::from_secs(5)),
            (1, true)
        );
        let waker = {
            let s = Arc::clone(&s);
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(40));
                s.1.wake(2);
            })
        };
        let (word, caught) =
            s.1.await_change(2, 1, Duration::from_millis(1), Duration::from_secs(5));
        waker.join().expect("waker");
        assert_eq!((word, caught), (2, false));
    }

    #[test]
    fn a_wait_without_a_wake_ends_at_its_timeout() {
        let s = Segment::new();
        let t = Instant::now();
        assert_eq!(s.1.wait(1, 0, Duration::from_millis(30)), 0);
        assert!(t.elapsed() >= Duration::from_millis(25));
    }

    #[test]
    fn one_wake_rouses_every_sleeper_of_its_group_and_none_of_another() {
        let s = Arc::new(Segment::new());
        let sleeper = |g: usize| {
            let s = Arc::clone(&s);
            std::thread::spawn(move || s.1.wait(g, 0, Duration::from_secs(2)))
        };
        let woken: Vec<_> = (0..4).map(|_| sleeper(0)).collect();
        let other = sleeper(1);
        // Until all five sleep (or a generous while), then one wake of group 0.
        let t = Instant::now();
        while s.1.group(0).sleepers.load(Ordering::SeqCst) < 4
            && t.elapsed() < Duration::from_secs(1)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        s.1.wake(0);
        for h in woken {
            assert_eq!(h.join().expect("sleeper"), 1);
        }
        let t = Instant::now();
        assert_eq!(other.join().expect("other group"), 0);
        assert!(
            t.elapsed() > Duration::from_millis(500),
            "group 1 woke with group 0"
        );
    }

    impl Gang {
        fn answered_wraps_at(&self, g: usize, at: u32) {
            self.group(g).answered.store(at, Ordering::SeqCst);
        }
    }

    fn sleepers_of(s: &Segment, g: usize) -> u32 {
        s.1.group(g).sleepers.load(Ordering::SeqCst)
    }

    /// Until group `g` has `n` sleepers, or a generous while.
    fn until_sleepers(s: &Segment, g: usize, n: u32) {
        let t = Instant::now();
        while sleepers_of(s, g) != n && t.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Until every thread of `tids` sleeps in the kernel (state S in its stat), or a
    /// generous while: counted in as a sleeper is not yet inside FUTEX_WAIT, and on a busy
    /// machine a thread may be preempted between the two.
    fn until_asleep(tids: &[i32]) {
        let asleep = |tid: i32| {
            std::fs::read_to_string(format!("/proc/self/task/{tid}/stat"))
                .ok()
                .and_then(|st| {
                    st.rsplit(')')
                        .next()
                        .map(|rest| rest.trim_start().starts_with('S'))
                })
                .unwrap_or(false)
        };
        let t = Instant::now();
        while !tids.iter().all(|&tid| asleep(tid)) && t.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn a_wake_to_relay_rouses_one_sleeper_and_the_first_relay_the_rest() {
        let s = Arc::new(Segment::new());
        let (tid_tx, tid_rx) = std::sync::mpsc::channel();
        let sleepers: Vec<_> = (0..3)
            .map(|_| {
                let s = Arc::clone(&s);
                let tid_tx = tid_tx.clone();
                std::thread::spawn(move || {
                    // SAFETY: gettid has no preconditions.
                    let _ = tid_tx.send(unsafe { libc::gettid() });
                    s.1.wait(0, 0, Duration::from_secs(5))
                })
            })
            .collect();
        let tids: Vec<i32> = tid_rx.iter().take(3).collect();
        until_sleepers(&s, 0, 3);
        until_asleep(&tids);
        s.1.wake_one_to_relay(0);
        until_sleepers(&s, 0, 2);
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(sleepers_of(&s, 0), 2, "the world's wake-up is for one");
        // The first member to see word 1 (here the test) passes it on.
        s.1.relay(0, 1);
        for h in sleepers {
            assert_eq!(h.join().expect("sleeper"), 1);
        }
        assert_eq!(sleepers_of(&s, 0), 0);

        // A word already passed on, or woken whole by the world, is not passed on again,
        // nor is an older one seen late: a sleeper on the newer word sleeps on to its
        // timeout.
        s.1.wake(0);
        let late = {
            let s = Arc::clone(&s);
            std::thread::spawn(move || {
                let t = Instant::now();
                (s.1.wait(0, 2, Duration::from_millis(300)), t.elapsed())
            })
        };
        until_sleepers(&s, 0, 1);
        s.1.relay(0, 1);
        s.1.relay(0, 2);
        let (word, slept) = late.join().expect("late sleeper");
        assert_eq!(word, 2);
        assert!(slept >= Duration::from_millis(250), "woken after {slept:?}");
    }

    #[test]
    fn only_the_last_answer_of_a_groups_turns_is_told_so() {
        let s = Segment::new();
        s.1.answered_wraps_at(1, u32::MAX - 1);
        s.1.due(1, 3);
        assert!(!s.1.answer(0), "another group's answer counts there");
        assert_eq!(
            [s.1.answer(1), s.1.answer(1), s.1.answer(1)],
            [false, false, true]
        );
        // A straggler past the last is not told; the next wake-up's last is.
        assert!(!s.1.answer(1));
        s.1.due(1, 1);
        assert!(s.1.answer(1));
    }

    #[test]
    fn a_watcher_takes_the_relay_and_the_world_wakes_nobody() {
        let s = Arc::new(Segment::new());
        let (tid_tx, tid_rx) = std::sync::mpsc::channel();
        let sleeper = {
            let s = Arc::clone(&s);
            std::thread::spawn(move || {
                // SAFETY: gettid has no preconditions.
                let _ = tid_tx.send(unsafe { libc::gettid() });
                s.1.wait(0, 0, Duration::from_secs(30))
            })
        };
        let tid = tid_rx.recv().expect("sleeper's tid");
        until_sleepers(&s, 0, 1);
        // Inside FUTEX_WAIT, not between its count and its look at the word: only a
        // wake-up can end that sleep now.
        until_asleep(&[tid]);
        let watcher = {
            let s = Arc::clone(&s);
            std::thread::spawn(move || {
                s.1.await_change(0, 0, Duration::from_secs(30), Duration::from_secs(30))
            })
        };
        let t = Instant::now();
        while s.1.group(0).watch_until_ns.load(Ordering::SeqCst) == 0
            && t.elapsed() < Duration::from_secs(20)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        s.1.wake_one_to_relay(0);
        assert_eq!(watcher.join().expect("watcher"), (1, true));
        assert_eq!(s.1.group(0).watch_until_ns.load(Ordering::SeqCst), 0);
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(sleepers_of(&s, 0), 1, "the world woke the sleeper itself");
        // The watcher, as a member, passes the word on.
        s.1.relay(0, 1);
        assert_eq!(sleeper.join().expect("sleeper"), 1);
    }

    #[test]
    fn a_watchers_mark_past_its_time_does_not_stop_the_wake_up() {
        let s = Arc::new(Segment::new());
        // A watcher that died looking: its mark stays, its time passes.
        s.1.group(0)
            .watch_until_ns
            .store(crate::messages::monotonic_ns(), Ordering::SeqCst);
        let sleeper = {
            let s = Arc::clone(&s);
            std::thread::spawn(move || s.1.wait(0, 0, Duration::from_secs(5)))
        };
        until_sleepers(&s, 0, 1);
        let t = Instant::now();
        s.1.wake_one_to_relay(0);
        assert_eq!(sleeper.join().expect("sleeper"), 1);
        assert!(t.elapsed() < Duration::from_secs(4), "{:?}", t.elapsed());
    }

    #[test]
    fn only_the_arrival_that_completes_the_owed_answers_wakes_the_world() {
        let s = Segment::new();
        let since = s.1.arrivals();
        assert!(!s.1.expect(since, 3));
        assert!(!s.1.arrive());
        assert!(!s.1.arrive());
        assert!(s.1.arrive());
        // Nothing more owed: one more does not wake the world again.
        assert!(!s.1.arrive());
    }

    #[test]
    fn answers_in_before_the_world_expects_them_tell_it_not_to_sleep() {
        let s = Segment::new();
        // The world reads the count, then the ports (both answers not there yet)...
        let since = s.1.arrivals();
        // ...the two publish and count themselves in, seeing no target of theirs...
        assert!(!s.1.arrive());
        assert!(!s.1.arrive());
        // ...and the world, owing two, must not sleep: nobody would wake it.
        assert!(s.1.expect(since, 2));
    }

    #[test]
    fn an_answer_read_before_it_was_counted_wakes_the_world_early_not_late() {
        let s = Segment::new();
        let since = s.1.arrivals();
        // The world read agent a's command, but a counts itself in only now; b is owed.
        assert!(!s.1.expect(since, 1));
        assert!(s.1.arrive(), "a's count wakes the world early");
        // It reads again, finds b missing, expects b from a fresh count.
        let since = s.1.arrivals();
        assert!(!s.1.expect(since, 1));
        assert!(s.1.arrive(), "b wakes it");
    }

    #[test]
    fn a_straggler_of_an_earlier_tick_only_wakes_the_world_early() {
        let s = Segment::new();
        // Tick k: three owed, one never answers in time; the world gives up on it.
        let since = s.1.arrivals();
        assert!(!s.1.expect(since, 3));
        assert!(!s.1.arrive());
        assert!(!s.1.arrive());
        // Tick k+1: two owed. The straggler of tick k counts itself in first.
        let since = s.1.arrivals();
        assert!(!s.1.expect(since, 2));
        assert!(!s.1.arrive());
        assert!(s.1.arrive(), "woken one answer early");
        let since = s.1.arrivals();
        assert!(!s.1.expect(since, 1));
        assert!(s.1.arrive(), "and again by the last");
    }

    #[test]
    fn counts_wrap_around() {
        let s = Segment::new();
        s.1.count().arrived.store(u32::MAX - 1, Ordering::SeqCst);
        let since = s.1.arrivals();
        assert!(!s.1.expect(since, 3));
        assert!(!s.1.arrive());
        assert!(!s.1.arrive());
        assert!(s.1.arrive());
        assert_eq!(s.1.arrivals(), 1);
    }

    #[test]
    #[should_panic(expected = "out of range")]
    fn a_group_beyond_the_segment_is_refused() {
        let s = Segment::new();
        s.1.wake(MAX_GANGS);
    }
}
