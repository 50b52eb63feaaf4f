//! The iceoryx2 service types a run can use, named in one place.
//!
//! - [`Ipc`] is iceoryx2's own `ipc::Service`: every notification is a unix datagram, a
//!   `sendto` on one side and a `recvfrom` on the other, on top of the context switch.
//! - [`IpcFutex`] is the same service type with one associated type changed: its `Event` is
//!   [`FutexShmCountingBitSet`], iceoryx2-cal's event (a bit set of event ids in the event's
//!   shared-memory segment) with a futex word in that segment as its trigger. A notify sets a
//!   bit and adds to the word: an atomic, plus a `FUTEX_WAKE` only when the listener sleeps.
//!   Everything else (payload segments, connections, monitoring, the static and dynamic
//!   configs, naming) is `ipc::Service`'s, so both kinds share one namespace layout, one
//!   cleanup path and one per-run isolation ([`crate::run::RunId::iceoryx_config`]).
//!
//! Processes must agree on the kind: a listener of one kind and a notifier of the other would
//! find each other's management segment (same name) but read it as another layout. Every
//! service carries the kind as an attribute ([`crate::services`]), so a process of the other
//! kind is refused at open. The kind is a scenario setting (`[transport] kind`).
//!
//! # Why not iceoryx2-cal's semaphore event
//!
//! iceoryx2-cal has `SemaphoreShmCountingBitSet` (an unnamed process-shared POSIX semaphore
//! in the segment), and `IpcFutex` was first built on it. Its blocking wait is a `sem_wait`,
//! a futex sleep; but its **timed wait is not**: the semaphore uses the monotonic clock,
//! POSIX has no monotonic `sem_timedwait`, and iceoryx2-bb-posix polls `sem_trywait` with an
//! adaptive wait instead: up to 10 000 `sched_yield`s, then 100 sleeps of 100 µs, then sleeps
//! of 10 ms. Measured here (the `transport_futex` test prints it): a 20 ms timed wait with
//! nothing arriving burned 4.4 ms of CPU and returned after 30 ms; a notification arriving
//! late in a wait is seen up to 10 ms late. The project's loops wait with timeouts (liveness
//! deadlines, real-time budgets), so [`FutexShmCountingBitSet`] waits on its futex word with
//! `FUTEX_WAIT`, whose relative timeout sleeps in the kernel on the monotonic clock; the rest
//! of the event (bit set, notification state, segment) is iceoryx2-cal's `EventImpl`.
//!
//! # What the futex kind does differently (checked in `common/tests/transport_futex.rs`)
//!
//! - `Listener::try_wait`, `timed_wait` and `blocking_wait` work as with datagrams; the two
//!   waits are futex sleeps. A zero timeout returns at once (the datagram kind would block
//!   forever on one; [`crate::services::wait_events`] polls instead for both).
//! - Signals: SIGINT/SIGTERM end either wait (`ListenerWaitError::InterruptSignal`, which
//!   [`crate::services::block_events`] reports as `Woken::Signal`) once iceoryx2's handler is
//!   installed (by the node's first `wait`) and when the signal reaches the waiting thread:
//!   wait on the main thread, or block those signals in the others. A signal that lands
//!   outside the wait does not shorten the next one: check `node.wait(Duration::ZERO)` now
//!   and then.
//! - No WaitSet: a WaitSet multiplexes file descriptors (epoll), and a futex has none, so
//!   `WaitSet::attach_notification` / `attach_deadline` do not accept such a listener: the
//!   listener type does not implement `SynchronousMultiplexing`, and the call does not compile:
//!
//!   ```compile_fail
//!   use iceoryx2::prelude::*;
//!   use vtolflock_common::transport::IpcFutex;
//!   fn attach(listener: &iceoryx2::port::listener::Listener<IpcFutex>) {
//!       let waitset = WaitSetBuilder::new().create::<IpcFutex>().unwrap();
//!       let _guard = waitset.attach_notification(listener);
//!   }
//!   ```
//!
//!   (The same function with [`Ipc`] compiles: see the test
//!   `a_datagram_listener_attaches_to_a_waitset`; a WaitSet of the futex type still serves
//!   intervals.) The project does not use WaitSets: each process waits on exactly one
//!   listener (the world on its wake-up event, an agent on its own), with a bounded
//!   `timed_wait` (in slices, where it has no deadline), and reads its subscribers after every wake-up. Interval and
//!   deadline timers, which a WaitSet would provide, are the wait's timeout; a peer's death
//!   wakes a blocked listener through `notifier_dead_event` when someone (the launcher, which
//!   reaps the children) runs dead-node cleanup.
//! - Lost wake-ups: both kinds share iceoryx2-cal's event state machine (`EventImpl`,
//!   `event/common.rs`), which can strand a sleeping listener. A notifier marks the event
//!   NOTIFIED only *after* its post, and every notifier that finds the mark skips its post.
//!   If the listener's drain took a post whose notifier had not yet marked (preempted between
//!   the two) and the listener then slept, the mark lands over an empty buffer and nobody
//!   posts again. A CI run's skeleton world hung so in a blocking `recv`, deaf even to its
//!   watchdog. The futex kind's waiter reads the mark itself and returns on it
//!   (`futex_event`, whose `lost_wakeup_tests` force the interleaving); the datagram kind is
//!   iceoryx2's own, so a wait there must end now and then: every timed wait that ends
//!   resets the mark and drains the bit set. The processes' waits are bounded by their 20 ms
//!   watchdog, and [`crate::services::block_events`] sleeps in slices of as long.
//! - Dead notifiers: `notifier_dead_event` reaches the listener when someone runs
//!   dead-node cleanup (`Node::try_cleanup_dead_nodes`, or opening the service), exactly as
//!   with datagrams, and the cleanup frees the dead process's ports.
//! - Files: the futex word lives in the listener's `…event_mgmt` segment in
//!   `/dev/shm/<prefix>…`, removed with the listener or by the run's prefix
//!   ([`crate::run::RunId::remove_all`]); no named semaphore (`/dev/shm/sem.*`) and no event
//!   socket in the run's root directory exist.

mod futex_event;

pub use futex_event::{FutexShmCountingBitSet, strandings_averted};

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::{
    arc_sync_policy, bag, dynamic_storage, hash, monitoring, reactor, resizable_shared_memory,
    serialize, shared_memory, static_storage, zero_copy_connection,
};
use serde::{Deserialize, Serialize};
use std::fmt::Debug;

/// iceoryx2's default inter-process service type: unix-datagram events.
pub type Ipc = iceoryx2::service::ipc::Service;

/// `ipc::Service` with futex-word events in shared memory (see the module doc).
#[derive(Debug, Clone)]
pub struct IpcFutex {}

// The associated types of iceoryx2 0.10.0's `ipc::Service` (src/service/ipc.rs), but `Event`.
impl iceoryx2::service::Service for IpcFutex {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = FutexShmCountingBitSet;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

// Hidden but public in iceoryx2 0.10: every service type needs it, with the defaults.
impl iceoryx2::service::internal::ServiceInternal<IpcFutex> for IpcFutex {}

/// A service type the project runs on, with the [`TransportKind`] that names it (services
/// carry the kind as an attribute, so processes of different kinds refuse each other).
pub trait TransportService: iceoryx2::service::Service {
    const KIND: TransportKind;
    /// A listener's timed wait ends on time to the µs. A futex sleep has a high-resolution
    /// timer; a socket's receive timeout counts in scheduler ticks (4 ms at HZ = 250), so a
    /// real-time budget of less than that is polled for on datagrams, never slept on.
    const PRECISE_TIMED_WAIT: bool;
}

impl TransportService for Ipc {
    const KIND: TransportKind = TransportKind::Ipc;
    const PRECISE_TIMED_WAIT: bool = false;
}

impl TransportService for IpcFutex {
    const KIND: TransportKind = TransportKind::IpcFutex;
    const PRECISE_TIMED_WAIT: bool = true;
}

/// Which service type a run's processes use. Changes speed, never results.
///
/// The default is [`Self::IpcFutex`]: `bench lockstep` measured it 1.2–1.4× faster than
/// datagram wake-ups at N = 5 to 100 in one run (docs/performance-log.md), and nothing the project
/// uses needs the datagram kind (no WaitSet on file descriptors).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TransportKind {
    /// [`Ipc`]: unix-datagram events.
    Ipc,
    /// [`IpcFutex`]: futex-word events in shared memory.
    #[default]
    IpcFutex,
}

impl TransportKind {
    /// Both kinds, in the order tables show them.
    pub const ALL: [Self; 2] = [Self::Ipc, Self::IpcFutex];

    /// The name in scenarios, on the command line and in JSON.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ipc => "ipc",
            Self::IpcFutex => "ipc-futex",
        }
    }

    /// What the kind's wake-ups are, for tables.
    #[must_use]
    pub fn event_mechanism(self) -> &'static str {
        match self {
            Self::Ipc => "unix datagram",
            Self::IpcFutex => "futex word in shm",
        }
    }
}

impl std::fmt::Display for TransportKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is not a [`TransportKind`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown transport {value:?}: expected \"ipc\" or \"ipc-futex\"")]
pub struct UnknownTransport {
    pub value: String,
}

impl std::str::FromStr for TransportKind {
    type Err = UnknownTransport;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownTransport {
                value: s.to_string(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_have_one_name_each_way() {
        for k in TransportKind::ALL {
            assert_eq!(k.as_str().parse::<TransportKind>(), Ok(k));
            assert_eq!(k.to_string(), k.as_str());
            let json = serde_json_like(k);
            assert_eq!(json, format!("\"{}\"", k.as_str()));
        }
        assert_eq!(TransportKind::default(), TransportKind::IpcFutex);
        let err = "futex".parse::<TransportKind>().expect_err("unknown");
        assert!(err.to_string().contains("\"futex\""), "{err}");
    }

    /// The serde name, through TOML (the crate has no JSON dependency).
    fn serde_json_like(k: TransportKind) -> String {
        #[derive(Serialize, Deserialize)]
        struct W {
            kind: TransportKind,
        }
        let text = toml::to_string(&W { kind: k }).expect("toml");
        let back: W = toml::from_str(&text).expect("back");
        assert_eq!(back.kind, k);
        text.trim().trim_start_matches("kind = ").to_string()
    }
}
