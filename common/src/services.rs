//! The only place that names services and sets their QoS. Every process opens every port
//! through these functions: iceoryx2 keeps the creator's settings, so one definition keeps
//! all sides in agreement. Each service carries the protocol version as an attribute, so a
//! binary of another protocol fails at open instead of misreading payloads.

use crate::events::Signal;
use crate::messages::{
    CommandMsg, FaultRequestMsg, NeighbourMsg, ScanMsg, SenseMsg, SnapshotMsg, StatusMsg,
    WaypointMsg,
};
use crate::run::{NamespaceError, RunId};
use crate::scenario::Scenario;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

pub type Ipc = ipc::Service;
pub type PubSub<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
pub type Event = event::PortFactory<Ipc>;

/// Bumped whenever a payload layout or the tick protocol changes.
pub const PROTOCOL_VERSION: &str = "1";
const PROTOCOL_KEY: &str = "vtolflock.protocol";

/// Spare ports per service beyond the steady state: room for a restarted process to
/// connect before its predecessor's dead node is cleaned up.
const SPARE: usize = 2;
/// Subscribers per publish-subscribe service beyond the run's own and [`SPARE`]: room for
/// `vtolflock echo` and `vtolflock hz` (every service has safe overflow, so a slow reader
/// loses samples and never holds a publisher up).
pub const INTROSPECTION: usize = 2;
/// Subscribers the snapshot service takes: viewers, `ps`, `echo` and `hz` at once.
pub const SNAPSHOT_READERS: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Namespace(#[from] NamespaceError),
    #[error("cannot create iceoryx2 node {node:?}: {detail}")]
    Node { node: String, detail: String },
    #[error("cannot open service {service:?}: {detail}{}", hint(detail))]
    Open { service: String, detail: String },
    #[error("cannot create a port on {service:?}: {detail}")]
    Port { service: String, detail: String },
}

fn hint(detail: &str) -> &'static str {
    if detail.contains("IncompatibleTypes")
        || detail.contains("IncompatibleAttributes")
        || detail.contains("Incompatible")
    {
        " (a process of another vtolflock build or protocol version opened this run's services)"
    } else {
        ""
    }
}

/// Service sizes, derived from the scenario so that every opener asks for the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizing {
    pub agents: usize,
    pub max_degree: usize,
}

impl Sizing {
    #[must_use]
    pub fn of(s: &Scenario) -> Self {
        let max_degree = (0..s.agents.len())
            .map(|i| s.graph.degree(i))
            .max()
            .unwrap_or(0);
        Self {
            agents: s.agents.len(),
            max_degree,
        }
    }
}

fn name(text: &str) -> Result<ServiceName, ServiceError> {
    text.try_into().map_err(|e| ServiceError::Open {
        service: text.to_string(),
        detail: format!("{e:?}"),
    })
}

fn protocol() -> AttributeVerifier {
    // Key and value are short literals well inside iceoryx2's attribute limits.
    let key = AttributeKey::new(PROTOCOL_KEY.as_bytes());
    let value = AttributeValue::new(PROTOCOL_VERSION.as_bytes());
    match (key, value) {
        (Ok(k), Ok(v)) => AttributeVerifier::new().require(&k, &v).unwrap_or_default(),
        _ => AttributeVerifier::new(),
    }
}

use iceoryx2::service::attribute::{AttributeKey, AttributeValue};

/// A node of this run, named for its role (`world`, `agent-3`, `launcher`).
///
/// # Errors
/// [`ServiceError::Node`] or [`ServiceError::Namespace`].
pub fn node(run: &RunId, role: &str) -> Result<Node<Ipc>, ServiceError> {
    let mut cfg = run.iceoryx_config()?;
    if let Some(slots) = expired_connection_slots(role) {
        cfg.defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = slots;
    }
    let node_name: NodeName = role.try_into().map_err(|e| ServiceError::Node {
        node: role.to_string(),
        detail: format!("{e:?}"),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        .create::<Ipc>()
        .map_err(|e| ServiceError::Node {
            node: role.to_string(),
            detail: format!("{e:?}"),
        })
}

/// How many connections to publishers that have gone (with samples still unread) each
/// subscriber of a node of `role` keeps; `None` keeps iceoryx2's default of 128.
///
/// Every subscriber allocates one slot per possible connection (≈ 3.6 KiB each: the
/// connection's channel and data-segment views) for its service's live publishers plus this
/// many expired ones, and writes them all at creation, so the default costs ≈ 470 KiB of
/// resident heap per subscriber: 1.9 MiB in an agent with three neighbours. An agent (sense,
/// neighbours, waypoint) and the planner (scan) subscribe only to services with one publisher
/// plus [`SPARE`] restarts, so no more than `1 + SPARE` of theirs can have gone at once; this
/// is also at least iceoryx2's floor, the service's `subscriber_max_borrowed_samples` (2).
/// The world subscribes to the command service of all N agents and the launcher does not
/// know N when it creates its node, so both keep the default.
fn expired_connection_slots(role: &str) -> Option<usize> {
    (role.starts_with("agent-") || role == "planner").then_some(1 + SPARE)
}

fn pubsub<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    service: &str,
    publishers: usize,
    subscribers: usize,
    buffer: usize,
    history: usize,
) -> Result<PubSub<T>, ServiceError> {
    let service_name = name(service)?;
    let subscribers = subscribers + INTROSPECTION;
    with_retry(service, || {
        node.service_builder(&service_name)
            .publish_subscribe::<T>()
            .max_publishers(publishers + SPARE)
            .max_subscribers(subscribers + SPARE)
            .max_nodes(publishers + subscribers + 2 * SPARE)
            .subscriber_max_buffer_size(buffer)
            .history_size(history)
            .enable_safe_overflow(true)
            .open_or_create_with_attributes(&protocol())
    })
}

/// Runs an `open_or_create` until it succeeds, retrying the failures that only mean another
/// process is creating or removing the same service right now (seen with 256 agents
/// starting at once: `DoesNotExist` from an `open_or_create`).
fn with_retry<T, E: std::fmt::Debug>(
    service: &str,
    mut attempt: impl FnMut() -> Result<T, E>,
) -> Result<T, ServiceError> {
    const TRANSIENT: [&str; 6] = [
        "DoesNotExist",
        "SystemInFlux",
        "IsMarkedForDestruction",
        "InCorruptedState",
        "IsBeingCreatedByAnotherInstance",
        "HangsInCreation",
    ];
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut backoff = std::time::Duration::from_micros(200);
    loop {
        match attempt() {
            Ok(v) => return Ok(v),
            Err(e) => {
                let detail = format!("{e:?}");
                if !TRANSIENT.iter().any(|t| detail.contains(t))
                    || std::time::Instant::now() > deadline
                {
                    return Err(ServiceError::Open {
                        service: service.to_string(),
                        detail,
                    });
                }
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(std::time::Duration::from_millis(50));
            }
        }
    }
}

fn event_service(
    node: &Node<Ipc>,
    service: &str,
    notifiers: usize,
    listeners: usize,
    dead: bool,
) -> Result<Event, ServiceError> {
    let service_name = name(service)?;
    with_retry(service, || {
        let b = node
            .service_builder(&service_name)
            .event()
            .max_notifiers(notifiers + SPARE)
            .max_listeners(listeners + SPARE)
            .max_nodes(notifiers + listeners + 2 * SPARE)
            .event_id_max_value(Signal::MAX_ID);
        let b = if dead {
            b.notifier_dead_event(Signal::NotifierDead.id())
        } else {
            b.disable_notifier_dead_event()
        };
        b.disable_notifier_created_event()
            .disable_notifier_dropped_event()
            .open_or_create_with_attributes(&protocol())
    })
}

/// World → agent `id`: its sensed state each tick.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn sense(node: &Node<Ipc>, _s: Sizing, id: u32) -> Result<PubSub<SenseMsg>, ServiceError> {
    pubsub(node, &format!("vtolflock/sense/{id}"), 1, 1, 2, 0)
}

/// Agent `id` → its neighbours. Buffer 4: at tick k at most ticks k−1 and k are unread.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn neighbour(
    node: &Node<Ipc>,
    s: Sizing,
    id: u32,
) -> Result<PubSub<NeighbourMsg>, ServiceError> {
    pubsub(
        node,
        &format!("vtolflock/neighbour/{id}"),
        1,
        s.max_degree,
        4,
        0,
    )
}

/// Every agent → the world: one shared service, the world drains it after each wake-up.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn command(node: &Node<Ipc>, s: Sizing) -> Result<PubSub<CommandMsg>, ServiceError> {
    pubsub(node, "vtolflock/command", s.agents, 1, 4, 0)
}

/// World → launcher: progress.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn status(node: &Node<Ipc>) -> Result<PubSub<StatusMsg>, ServiceError> {
    pubsub(node, "vtolflock/status", 1, 1, 2, 1)
}

/// Wakes agent `id` (world: Tick).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn agent_wake(node: &Node<Ipc>, _s: Sizing, id: u32) -> Result<Event, ServiceError> {
    event_service(node, &format!("vtolflock/agent/{id}/wake"), 2, 1, false)
}

/// Wakes the world (agents: Ready, Command; iceoryx2: NotifierDead).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn world_wake(node: &Node<Ipc>, s: Sizing) -> Result<Event, ServiceError> {
    event_service(node, "vtolflock/world/wake", s.agents + 2, 1, true)
}

/// World → planner: laser frames.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn scan(node: &Node<Ipc>) -> Result<PubSub<ScanMsg>, ServiceError> {
    pubsub(node, "vtolflock/scan", 1, 1, 2, 0)
}

/// Planner → every agent and the world: waypoints. History 1, so a late subscriber still
/// gets the current one.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn waypoint(node: &Node<Ipc>, s: Sizing) -> Result<PubSub<WaypointMsg>, ServiceError> {
    pubsub(node, "vtolflock/waypoint", 1, s.agents + 1, 4, 1)
}

/// Wakes the planner (world: Scan).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn planner_wake(node: &Node<Ipc>) -> Result<Event, ServiceError> {
    event_service(node, "vtolflock/planner/wake", 1, 1, false)
}

/// World → launcher: process faults to carry out (one outstanding at a time).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn fault_request(node: &Node<Ipc>) -> Result<PubSub<FaultRequestMsg>, ServiceError> {
    pubsub(node, "vtolflock/fault", 1, 1, 4, 0)
}

/// World → tools (`view`, `ps`, `echo`, `hz`): a snapshot of the run a few times a second.
/// History 1 (a tool that connects gets the newest at once), buffer 1 (a slow reader gets
/// the newest, never a queue), safe overflow: it never holds the world up.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn snapshot(node: &Node<Ipc>) -> Result<PubSub<SnapshotMsg>, ServiceError> {
    pubsub(node, "vtolflock/snapshot", 1, SNAPSHOT_READERS, 1, 1)
}

/// The publish-subscribe topics a run has, by the names `echo` and `hz` take: `status`,
/// `snapshot`, `command`, `sense/{id}`, `neighbour/{id}`, `scan`, `waypoint`, `fault`.
#[must_use]
pub fn topic_names(s: &Scenario) -> Vec<String> {
    let mut t: Vec<String> = ["status", "snapshot", "command", "fault"]
        .iter()
        .map(|s| (*s).to_string())
        .collect();
    for a in &s.agents {
        t.push(format!("sense/{}", a.id));
        t.push(format!("neighbour/{}", a.id));
    }
    if s.mission.is_some() {
        t.push("scan".into());
        t.push("waypoint".into());
    }
    t
}

const CONFIG: &str = "vtolflock/bootstrap/config";
const HELLO: &str = "vtolflock/bootstrap/hello";
const CONFIG_READY: &str = "vtolflock/bootstrap/config-ready";

/// The launcher's side of the bootstrap: the config bytes (history 1) and the two events.
/// Sized for `children` processes.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn bootstrap_create(
    node: &Node<Ipc>,
    children: usize,
) -> Result<(PubSub<[u8]>, Event, Event), ServiceError> {
    let open_err = |service: &'static str| {
        move |e: &dyn std::fmt::Debug| ServiceError::Open {
            service: service.to_string(),
            detail: format!("{e:?}"),
        }
    };
    let config = node
        .service_builder(&name(CONFIG)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(children + SPARE)
        .max_nodes(children + 1 + SPARE)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .create_with_attributes(&AttributeSpecifier::new())
        .map_err(|e| open_err(CONFIG)(&e))?;
    let hello = node
        .service_builder(&name(HELLO)?)
        .event()
        .max_notifiers(children + SPARE)
        .max_listeners(1)
        .max_nodes(children + 1 + SPARE)
        .event_id_max_value(Signal::MAX_ID)
        .create()
        .map_err(|e| open_err(HELLO)(&e))?;
    let ready = node
        .service_builder(&name(CONFIG_READY)?)
        .event()
        .max_notifiers(1)
        .max_listeners(children + SPARE)
        .max_nodes(children + 1 + SPARE)
        .event_id_max_value(Signal::MAX_ID)
        .create()
        .map_err(|e| open_err(CONFIG_READY)(&e))?;
    Ok((config, hello, ready))
}

/// A child's side of the bootstrap; the sizes are the launcher's (the child does not know
/// the scenario yet).
///
/// # Errors
/// [`ServiceError::Open`], typically because no launcher created this run.
pub fn bootstrap_open(node: &Node<Ipc>) -> Result<(PubSub<[u8]>, Event, Event), ServiceError> {
    let open_err = |service: &str, e: &dyn std::fmt::Debug| ServiceError::Open {
        service: service.to_string(),
        detail: format!("{e:?} (is the launcher of this run alive?)"),
    };
    let config = node
        .service_builder(&name(CONFIG)?)
        .publish_subscribe::<[u8]>()
        .open()
        .map_err(|e| open_err(CONFIG, &e))?;
    let hello = node
        .service_builder(&name(HELLO)?)
        .event()
        .open()
        .map_err(|e| open_err(HELLO, &e))?;
    let ready = node
        .service_builder(&name(CONFIG_READY)?)
        .event()
        .open()
        .map_err(|e| open_err(CONFIG_READY, &e))?;
    Ok((config, hello, ready))
}

/// Maps any port-creation error into [`ServiceError::Port`].
pub fn port_err(service: &str) -> impl Fn(&dyn std::fmt::Debug) -> ServiceError + '_ {
    move |e| ServiceError::Port {
        service: service.to_string(),
        detail: format!("{e:?}"),
    }
}

/// `listener.timed_wait`, except that a signal interrupting the wait is not an error: the
/// caller's loop then sees the termination request on its next check.
///
/// # Errors
/// [`ServiceError::Port`] for real listener failures.
pub fn wait_events<F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<Ipc>,
    callback: F,
    timeout: std::time::Duration,
    service: &str,
) -> Result<(), ServiceError> {
    use iceoryx2::port::listener::ListenerWaitError;
    // A zero socket timeout means "block forever" to the kernel: poll instead.
    let waited = if timeout.is_zero() {
        listener.try_wait(callback)
    } else {
        listener.timed_wait(callback, timeout)
    };
    match waited {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(port_err(service)(&e)),
    }
}

/// Like [`wait_events`], but first polls the listener for up to `spin`, yielding the CPU
/// between polls: on one CPU the process being waited for then runs without a full
/// sleep/wake-up cycle. Returns the number of events seen.
///
/// # Errors
/// [`ServiceError::Port`] for real listener failures.
pub fn spin_then_wait<F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<Ipc>,
    mut callback: F,
    spin: std::time::Duration,
    timeout: std::time::Duration,
    service: &str,
) -> Result<u64, ServiceError> {
    let mut seen = 0;
    if !spin.is_zero() {
        let until = std::time::Instant::now() + spin;
        loop {
            listener
                .try_wait(|e| {
                    seen += 1;
                    callback(e);
                })
                .map_err(|e| port_err(service)(&e))?;
            if seen > 0 {
                return Ok(seen);
            }
            if std::time::Instant::now() >= until {
                break;
            }
            // SAFETY: sched_yield has no preconditions.
            unsafe { libc::sched_yield() };
        }
    }
    wait_events(
        listener,
        |e| {
            seen += 1;
            callback(e);
        },
        timeout,
        service,
    )?;
    Ok(seen)
}

/// The pid of the live node named `role` in this run (waits up to 5 s for it to appear).
#[must_use]
pub fn node_pid(node: &Node<Ipc>, role: &str) -> Option<i32> {
    use iceoryx2::node::NodeView;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    loop {
        let mut pid = None;
        let _ = Node::<Ipc>::list(node.config(), |state| {
            if let NodeState::Alive(view) = &state
                && let Some(d) = view.details()
                && d.name().as_str() == role
            {
                pid = Some(d.process_id().value());
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        if pid.is_some() || std::time::Instant::now() > deadline {
            return pid;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Whether process `pid` exists.
#[must_use]
pub fn pid_alive(pid: i32) -> bool {
    // SAFETY: signal 0 checks existence only; nothing is sent.
    unsafe { libc::kill(pid, 0) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::RunId;

    /// A zero timeout must return at once: the kernel reads a zero socket timeout as
    /// "forever", which once hung a real-time world whose tick budget had just run out.
    #[test]
    fn zero_timeout_waits_return_at_once() {
        let run = RunId::fresh();
        run.create_dir().expect("run dir");
        let result = (|| -> Result<(), ServiceError> {
            let node = node(&run, "test")?;
            let listener = planner_wake(&node)?
                .listener_builder()
                .create()
                .map_err(|e| port_err("planner wake")(&e))?;
            let started = std::time::Instant::now();
            wait_events(&listener, |_| {}, std::time::Duration::ZERO, "planner wake")?;
            let seen = spin_then_wait(
                &listener,
                |_| {},
                std::time::Duration::from_micros(200),
                std::time::Duration::ZERO,
                "planner wake",
            )?;
            assert_eq!(seen, 0);
            assert!(
                started.elapsed() < std::time::Duration::from_secs(2),
                "{:?}",
                started.elapsed()
            );
            Ok(())
        })();
        let _ = run.remove_all();
        result.expect("iceoryx2 set-up");
        assert!(run.leftovers().is_empty());
    }
}
