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
use std::sync::atomic::{AtomicU32, Ordering};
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

    /// Sleeps until a post, `timeout` (`None`: forever) or a signal.
    fn wait(&self, timeout: Option<Duration>) -> Result<bool, ListenerWaitError> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            if self.take_all() {
                return Ok(true);
            }
            let left = match deadline {
                Some(d) => match d.checked_duration_since(Instant::now()) {
                    Some(left) if !left.is_zero() => Some(left),
                    _ => return Ok(self.take_all()),
                },
                None => None,
            };
            let ts = left.map(|l| libc::timespec {
                tv_sec: l.as_secs().min(i64::MAX as u64) as libc::time_t,
                tv_nsec: libc::c_long::from(l.subsec_nanos() as i32),
            });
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
        unsafe { &*self.mgmt }.post()
    }
}

/// The listener's side.
#[derive(Debug)]
pub struct FutexWaiter<E, S> {
    mgmt: *const FutexMgmt,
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
        let mgmt = mgmt.write(FutexMgmt {
            word: AtomicU32::new(0),
            waiters: AtomicU32::new(0),
        });
        Ok(Self {
            mgmt: mgmt as *const FutexMgmt,
            _data: PhantomData,
        })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt().take_all();
        Ok(())
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        self.mgmt().wait(Some(timeout)).map(|_| ())
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt().wait(None).map(|_| ())
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        self.mgmt().take_all();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fresh() -> FutexMgmt {
        FutexMgmt {
            word: AtomicU32::new(0),
            waiters: AtomicU32::new(0),
        }
    }

    #[test]
    fn posts_are_consumed_all_at_once() {
        let m = fresh();
        assert!(!m.take_all());
        m.post().expect("post");
        m.post().expect("post");
        assert_eq!(m.wait(Some(Duration::ZERO)), Ok(true));
        assert!(!m.take_all(), "one wait consumes every pending post");
    }

    #[test]
    fn a_timed_wait_without_a_post_times_out() {
        let m = fresh();
        let started = Instant::now();
        assert_eq!(m.wait(Some(Duration::from_millis(20))), Ok(false));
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
        assert_eq!(m.wait(Some(Duration::from_secs(10))), Ok(true));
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
