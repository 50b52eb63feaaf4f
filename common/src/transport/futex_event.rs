//! An iceoryx2 event trigger on a bare futex word in the event's shared-memory segment: the
//! semaphore event of iceoryx2-cal (`SemaphoreShmCountingBitSet`) with a timed wait that
//! sleeps in the kernel.
//!
//! iceoryx2-cal's semaphore trigger waits with a timeout through `sem_trywait` polled by an
//! adaptive wait (10 000 `sched_yield`s, then sleeps of 100 µs, then of 10 ms), because its
//! semaphore uses the monotonic clock and POSIX has no monotonic `sem_timedwait`. This one
//! keeps the same layout idea (a counter in the segment that iceoryx2's `EventImpl` creates
//! beside the event bit set) and waits on it with `FUTEX_WAIT`, whose relative timeout is
//! measured on the monotonic clock.
//!
//! The word counts posts not yet consumed; `waiters` counts listeners inside `FUTEX_WAIT`, so
//! that a post costs one atomic add and a `FUTEX_WAKE` syscall only when someone sleeps.
//! Ordering: the poster adds to the word, then reads `waiters`; the waiter adds to
//! `waiters`, then the kernel compares the word (both read-modify-writes are `SeqCst`), so
//! at least one of them sees the other and no post is lost.
//!
//! The waiter also reads iceoryx2's notification state, the byte beside the word in the
//! segment's `State`, because iceoryx2-cal's event state machine (`event/common.rs`, 0.10
//! and its main branch) can otherwise strand it: a notifier marks the event NOTIFIED *after*
//! its post, and a notifier that sees the mark skips its post. If a listener's drain took the
//! post before the mark landed and the listener then slept, the mark stands over an empty
//! word and no notifier posts again (a CI run hung so; `lost_wakeup_tests` forces it). So a
//! wait returns at once on NOTIFIED with nothing posted (iceoryx2 then resets the mark and
//! drains the bit set), and while a notifier is between its claim and its mark (PENDING) it
//! sleeps in short slices, to see the mark land.

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::dynamic_storage::{DynamicStorage, posix_shared_memory};
use iceoryx2_cal::event::common::EventImpl;
use iceoryx2_cal::event::event_state::EventState;
use iceoryx2_cal::event::event_state::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_cal::event::trigger::{Configuration, HandlerInterface, State, WaiterInterface};
use iceoryx2_cal::event::{
    FileName, ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError, Path,
};
use iceoryx2_cal::named_concept::{NamedConceptPathHintRemoveError, NamedConceptRemoveError};
use std::fmt::Debug;
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU8, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The event type of [`super::IpcFutex`].
pub type FutexShmCountingBitSet = EventImpl<
    RelocatableCountingBitSet,
    FutexMgmt,
    FutexStorage,
    FutexHandle<RelocatableCountingBitSet, FutexStorage>,
    FutexWaiter<RelocatableCountingBitSet, FutexStorage>,
>;

type FutexStorage = posix_shared_memory::Storage<State<RelocatableCountingBitSet, FutexMgmt>>;

/// iceoryx2-cal's notification states (`event/common.rs`, private there): no notifier since
/// the last drain; a notifier between its claim and its mark; marked, after a post.
const NOTIFICATION_STATE_PENDING: u8 = 1;
const NOTIFICATION_STATE_NOTIFIED: u8 = 2;

/// Waits in this process that found iceoryx2's mark over an empty word (see the module doc):
/// each would have slept for good.
static STRANDINGS_AVERTED: AtomicU64 = AtomicU64::new(0);

/// How many of this process's waits on a futex event found iceoryx2's mark over an empty
/// word and returned instead of sleeping for good (see the module doc).
#[must_use]
pub fn strandings_averted() -> u64 {
    STRANDINGS_AVERTED.load(Ordering::Relaxed)
}

/// The sleep's slice while a notifier is between its claim and its mark: a few instructions,
/// unless it was preempted there.
const PENDING_SLICE: Duration = Duration::from_millis(1);

/// Posts beyond this many unconsumed ones report a full buffer (the listener drains them
/// all at its next wait; the bit set still holds every event id).
const MAX_PENDING: u32 = 1 << 30;

/// The trigger's part of the event segment.
#[derive(Debug)]
#[repr(C)]
pub struct FutexMgmt {
    /// Posts not yet consumed: the futex word.
    word: AtomicU32,
    /// Listeners inside `FUTEX_WAIT`.
    waiters: AtomicU32,
}

// SAFETY: two plain atomics, no pointers: valid in any process that maps the segment.
unsafe impl ZeroCopySend for FutexMgmt {}

impl FutexMgmt {
    fn post(&self) -> Result<(), NotifierNotifyError> {
        if self.word.load(Ordering::Relaxed) >= MAX_PENDING {
            return Err(NotifierNotifyError::BufferIsFull);
        }
        self.word.fetch_add(1, Ordering::SeqCst);
        if self.waiters.load(Ordering::SeqCst) > 0 {
            // SAFETY: FUTEX_WAKE on a valid, aligned u32 in a shared mapping (not private:
            // the waiter is another process).
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    self.word.as_ptr(),
                    libc::FUTEX_WAKE,
                    i32::MAX,
                    std::ptr::null::<libc::timespec>(),
                    std::ptr::null::<u32>(),
                    0,
                );
            }
        }
        Ok(())
    }

    /// Consumes every pending post; whether there was one.
    fn take_all(&self) -> bool {
        self.word.swap(0, Ordering::SeqCst) > 0
    }

    /// Sleeps until a post, `timeout` (`None`: forever) or a signal, or until iceoryx2's
    /// `notification` state (see the module doc) says a post was taken before its mark: then
    /// it returns `Ok(true)` with nothing posted, and the caller's drain finds the events.
    fn wait(
        &self,
        timeout: Option<Duration>,
        notification: &AtomicU8,
    ) -> Result<bool, ListenerWaitError> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            if self.take_all() {
                return Ok(true);
            }
            let state = notification.load(Ordering::SeqCst);
            if state == NOTIFICATION_STATE_NOTIFIED {
                // Still nothing posted under the mark: its post was taken before it, and
                // a sleep here would have been for good.
                if self.word.load(Ordering::SeqCst) == 0 {
                    STRANDINGS_AVERTED.fetch_add(1, Ordering::Relaxed);
                }
                return Ok(true);
            }
            let left = match deadline {
                Some(d) => match d.checked_duration_since(Instant::now()) {
                    Some(left) if !left.is_zero() => Some(left),
                    _ => return Ok(self.take_all()),
                },
                None => None,
            };
            let left = match state {
                NOTIFICATION_STATE_PENDING => {
                    Some(left.map_or(PENDING_SLICE, |l| l.min(PENDING_SLICE)))
                }
                _ => left,
            };
            let ts = left.map(|l| libc::timespec {
                tv_sec: l.as_secs().min(i64::MAX as u64) as libc::time_t,
                tv_nsec: libc::c_long::from(l.subsec_nanos() as i32),
            });
            #[cfg(test)]
            seam::run(&seam::BEFORE_SLEEP);
            self.waiters.fetch_add(1, Ordering::SeqCst);
            // SAFETY: FUTEX_WAIT on a valid, aligned u32 in a shared mapping, with a valid
            // relative timeout or none; the kernel only reads the word.
            let r = unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    self.word.as_ptr(),
                    libc::FUTEX_WAIT,
                    0u32,
                    ts.as_ref()
                        .map_or(std::ptr::null(), |t| t as *const libc::timespec),
                    std::ptr::null::<u32>(),
                    0,
                )
            };
            let errno = std::io::Error::last_os_error().raw_os_error();
            self.waiters.fetch_sub(1, Ordering::SeqCst);
            if r != 0 {
                match errno {
                    Some(libc::EINTR) => return Err(ListenerWaitError::InterruptSignal),
                    Some(libc::EAGAIN | libc::ETIMEDOUT) => {}
                    _ => return Err(ListenerWaitError::InternalFailure),
                }
            }
        }
    }
}

/// The notifier's side: a pointer into the segment its `Handle` keeps mapped.
#[derive(Debug)]
pub struct FutexHandle<E, S> {
    mgmt: *const FutexMgmt,
    _data: PhantomData<(E, S)>,
}

// SAFETY: the pointer refers to atomics in a shared mapping that the owning iceoryx2
// `Handle` keeps alive as long as this value; atomics may be used from any thread.
unsafe impl<E, S> Send for FutexHandle<E, S> {}
// SAFETY: as above.
unsafe impl<E, S> Sync for FutexHandle<E, S> {}

impl<E, S> Abandonable for FutexHandle<E, S> {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl<E: EventState, S: DynamicStorage<State<E, FutexMgmt>>> HandlerInterface<E, FutexMgmt, S>
    for FutexHandle<E, S>
{
    fn open(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &FutexMgmt,
    ) -> Result<Self, NotifierOpenError> {
        Ok(Self {
            mgmt: mgmt as *const FutexMgmt,
            _data: PhantomData,
        })
    }

    fn notify(&self) -> Result<(), NotifierNotifyError> {
        // SAFETY: see the `Send` impl: the segment outlives this handle.
        let posted = unsafe { &*self.mgmt }.post();
        #[cfg(test)]
        seam::run(&seam::AFTER_POST);
        posted
    }
}

/// The listener's side.
#[derive(Debug)]
pub struct FutexWaiter<E, S> {
    mgmt: *const FutexMgmt,
    /// iceoryx2's notification state in the same `State` (see the module doc).
    notification: *const AtomicU8,
    _data: PhantomData<(E, S)>,
}

// SAFETY: as for `FutexHandle`.
unsafe impl<E, S> Send for FutexWaiter<E, S> {}
// SAFETY: as for `FutexHandle`.
unsafe impl<E, S> Sync for FutexWaiter<E, S> {}

impl<E, S> Abandonable for FutexWaiter<E, S> {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl<E, S> FutexWaiter<E, S> {
    fn mgmt(&self) -> &FutexMgmt {
        // SAFETY: the iceoryx2 `Waiter` owning this value keeps the segment mapped.
        unsafe { &*self.mgmt }
    }

    fn notification(&self) -> &AtomicU8 {
        // SAFETY: as for `mgmt`: a field of the same mapped `State`.
        unsafe { &*self.notification }
    }
}

impl<E: EventState, S: DynamicStorage<State<E, FutexMgmt>>> WaiterInterface<E, FutexMgmt, S>
    for FutexWaiter<E, S>
{
    const IS_FILE_DESCRIPTOR_BASED: bool = false;

    unsafe fn remove(
        _name: &FileName,
        _config: &Configuration,
    ) -> Result<bool, NamedConceptRemoveError> {
        // Nothing outside the segment, which iceoryx2 removes itself.
        Ok(true)
    }

    fn remove_path_hint(_value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        Ok(())
    }

    fn create(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &mut MaybeUninit<FutexMgmt>,
    ) -> Result<Self, ListenerCreateError> {
        // iceoryx2's listener builder hands over `&mut State::handle` of the `State` it is
        // initialising in the segment (`event/common.rs`); `State` is `repr(C)`, so its
        // notification state lies at a fixed offset from it.
        let handle = std::ptr::from_mut(mgmt).cast::<u8>();
        let state = handle
            .wrapping_sub(std::mem::offset_of!(State<E, FutexMgmt>, handle))
            .cast::<State<E, FutexMgmt>>();
        // SAFETY: `state` is the `State` whose `handle` field `mgmt` is (see above), mapped
        // for as long as the `Waiter` that will own this value, and its notification state
        // is already written (iceoryx2 writes the `State` before it creates the waiter).
        // iceoryx2's atomic derefs to the platform's.
        let notification: &AtomicU8 = unsafe { &(*state).notification_state };
        let notification = std::ptr::from_ref(notification);
        let mgmt = mgmt.write(FutexMgmt {
            word: AtomicU32::new(0),
            waiters: AtomicU32::new(0),
        });
        Ok(Self {
            mgmt: mgmt as *const FutexMgmt,
            notification,
            _data: PhantomData,
        })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt().take_all();
        Ok(())
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        self.mgmt()
            .wait(Some(timeout), self.notification())
            .map(|_| ())
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt().wait(None, self.notification()).map(|_| ())
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        #[cfg(test)]
        seam::run(&seam::BEFORE_EMPTY);
        self.mgmt().take_all();
        Ok(())
    }
}

/// Test seams where iceoryx2's event state machine and this trigger interleave: after a
/// notifier's post, before a listener's drain empties the word, before a listener sleeps.
/// Per thread, so that tests running beside each other do not meet.
#[cfg(test)]
mod seam {
    use std::cell::RefCell;
    use std::thread::LocalKey;

    pub type Hook = RefCell<Option<Box<dyn FnMut()>>>;

    thread_local! {
        pub static AFTER_POST: Hook = const { RefCell::new(None) };
        pub static BEFORE_EMPTY: Hook = const { RefCell::new(None) };
        pub static BEFORE_SLEEP: Hook = const { RefCell::new(None) };
    }

    pub fn run(hook: &'static LocalKey<Hook>) {
        hook.with(|h| {
            if let Some(f) = h.borrow_mut().as_mut() {
                f();
            }
        });
    }

    /// Sets this thread's `hook`.
    pub fn set(hook: &'static LocalKey<Hook>, f: impl FnMut() + 'static) {
        hook.with(|h| *h.borrow_mut() = Some(Box::new(f)));
    }
}

#[cfg(test)]
mod lost_wakeup_tests;

#[cfg(test)]
mod tests {
    use super::*;

    fn fresh() -> FutexMgmt {
        FutexMgmt {
            word: AtomicU32::new(0),
            waiters: AtomicU32::new(0),
        }
    }

    /// iceoryx2's notification state with no notifier since the last drain.
    fn idle() -> AtomicU8 {
        AtomicU8::new(0)
    }

    /// Runs `wait(None)` on a thread from `state`; `then` runs once the waiter is about to
    /// sleep (`sleeps`) or at once. The wait's result and how long it took.
    fn forever_wait_from(
        state: u8,
        sleeps: bool,
        then: impl FnOnce(&AtomicU8),
    ) -> (bool, Duration) {
        let m = std::sync::Arc::new(fresh());
        let notification = std::sync::Arc::new(AtomicU8::new(state));
        let (tx, rx) = std::sync::mpsc::channel();
        let (waiter, seen) = (
            std::sync::Arc::clone(&m),
            std::sync::Arc::clone(&notification),
        );
        std::thread::spawn(move || {
            let started = Instant::now();
            let woke = waiter.wait(None, &seen);
            let _ = tx.send((woke, started.elapsed()));
        });
        let started = Instant::now();
        while sleeps && m.waiters.load(Ordering::SeqCst) == 0 {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "the waiter never slept"
            );
            std::thread::yield_now();
        }
        then(&notification);
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok((woke, took)) => (woke == Ok(true), took),
            Err(_) => {
                // Free the thread before failing: a post ends any sleep.
                m.post().expect("post");
                panic!("a wait from state {state} did not return");
            }
        }
    }

    #[test]
    fn a_mark_over_an_empty_word_ends_the_wait_at_once() {
        let (woke, took) = forever_wait_from(NOTIFICATION_STATE_NOTIFIED, false, |_| {});
        assert!(woke);
        assert!(took < Duration::from_secs(5), "{took:?}");
    }

    #[test]
    fn a_mark_that_lands_while_the_waiter_sleeps_wakes_it() {
        let (woke, took) = forever_wait_from(NOTIFICATION_STATE_PENDING, true, |n| {
            n.store(NOTIFICATION_STATE_NOTIFIED, Ordering::SeqCst);
        });
        assert!(woke);
        assert!(took < Duration::from_secs(5), "{took:?}");
    }

    #[test]
    fn posts_are_consumed_all_at_once() {
        let m = fresh();
        assert!(!m.take_all());
        m.post().expect("post");
        m.post().expect("post");
        assert_eq!(m.wait(Some(Duration::ZERO), &idle()), Ok(true));
        assert!(!m.take_all(), "one wait consumes every pending post");
    }

    #[test]
    fn a_timed_wait_without_a_post_times_out() {
        let m = fresh();
        let started = Instant::now();
        assert_eq!(m.wait(Some(Duration::from_millis(20)), &idle()), Ok(false));
        assert!(started.elapsed() >= Duration::from_millis(20));
        assert_eq!(m.waiters.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn a_post_wakes_a_sleeping_waiter() {
        let m = std::sync::Arc::new(fresh());
        let poster = std::sync::Arc::clone(&m);
        let t = std::thread::spawn(move || {
            // Until the waiter sleeps, then once more: the wake-up path, not the early check.
            while poster.waiters.load(Ordering::SeqCst) == 0 {
                std::thread::yield_now();
            }
            poster.post().expect("post");
        });
        let started = Instant::now();
        assert_eq!(m.wait(Some(Duration::from_secs(10)), &idle()), Ok(true));
        assert!(started.elapsed() < Duration::from_secs(5));
        t.join().expect("poster");
        assert_eq!(m.waiters.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn too_many_pending_posts_report_a_full_buffer() {
        let m = fresh();
        m.word.store(MAX_PENDING, Ordering::SeqCst);
        assert_eq!(m.post(), Err(NotifierNotifyError::BufferIsFull));
        assert!(m.take_all());
        assert_eq!(m.post(), Ok(()));
    }
}
