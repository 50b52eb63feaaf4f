//! The only place that names services and sets their QoS. Every process opens every port
//! through these functions: iceoryx2 keeps the creator's settings, so one definition keeps
//! all sides in agreement. Each service carries the protocol version and the transport kind
//! as attributes, so a binary of another protocol, or a process of the other
//! [`TransportKind`], fails at open instead of misreading payloads or event segments.
//!
//! Every function is generic over the service type `S` ([`Ipc`] or [`IpcFutex`], see
//! [`crate::transport`]); ports and factories carry it in their types.

use crate::events::Signal;
use crate::messages::{
    CommandMsg, FaultRequestMsg, NeighbourMsg, ScanMsg, SenseMsg, SkeletonMsg, SnapshotMsg,
    StatusMsg, WaypointMsg,
};
use crate::role::Role;
use crate::run::{NamespaceError, RunId};
use crate::scenario::Scenario;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::service::service_name::ServiceNameError;

pub use crate::transport::{Ipc, IpcFutex, TransportKind, TransportService};

/// A publish-subscribe service of service type `S` with payload `T`.
pub type PubSub<S, T> = publish_subscribe::PortFactory<S, T, ()>;
/// An event service of service type `S`.
pub type Event<S> = event::PortFactory<S>;

/// Bumped whenever a payload layout or the tick protocol changes.
pub const PROTOCOL_VERSION: &str = "1";
const PROTOCOL_KEY: &str = "vtolflock.protocol";
/// The attribute naming the service type ([`TransportKind::as_str`]).
const TRANSPORT_KEY: &str = "vtolflock.transport";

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
    #[error("{text:?} is not a valid iceoryx2 service name")]
    ServiceName {
        text: String,
        #[source]
        source: ServiceNameError,
    },
    #[error("{text:?} is not a valid iceoryx2 node name")]
    NodeName {
        text: String,
        #[source]
        source: SemanticStringError,
    },
    #[error("cannot create iceoryx2 node {node:?}")]
    Node {
        node: String,
        #[source]
        source: NodeCreationFailure,
    },
    #[error("cannot open service {service:?}{}", if source.is_incompatible() {
        " (a process of another vtolflock build, protocol version or transport kind opened this run's services)"
    } else { "" })]
    Open {
        service: String,
        #[source]
        source: OpenFailure,
    },
    #[error("iceoryx2 port on {service:?} failed")]
    Port {
        service: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

impl ServiceError {
    /// The open failure, when this is one (for callers that branch on iceoryx2's variant).
    #[must_use]
    pub fn open_failure(&self) -> Option<&OpenFailure> {
        match self {
            Self::Open { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Why iceoryx2 refused to open or create a service: its own error, unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum OpenFailure {
    #[error(transparent)]
    PubSub(#[from] PublishSubscribeOpenOrCreateError),
    #[error(transparent)]
    PubSubCreate(#[from] PublishSubscribeCreateError),
    #[error(transparent)]
    PubSubOpen(#[from] PublishSubscribeOpenError),
    #[error(transparent)]
    Event(#[from] EventOpenOrCreateError),
    #[error(transparent)]
    EventCreate(#[from] EventCreateError),
    #[error(transparent)]
    EventOpen(#[from] EventOpenError),
}

impl OpenFailure {
    /// Whether the failure only means that another process is creating or removing the same
    /// service right now, so that trying again shortly succeeds (seen with 256 agents
    /// starting at once: `DoesNotExist` from an `open_or_create`, when the service was removed
    /// between the attempt to open and the attempt to create).
    #[must_use]
    pub fn is_transient(&self) -> bool {
        use EventCreateError as Ec;
        use EventOpenError as Eo;
        use PublishSubscribeCreateError as Pc;
        use PublishSubscribeOpenError as Po;
        let pubsub_open = |e: &Po| {
            matches!(
                e,
                Po::DoesNotExist
                    | Po::ServiceInCorruptedState
                    | Po::HangsInCreation
                    | Po::IsMarkedForDestruction
            )
        };
        let pubsub_create = |e: &Pc| {
            matches!(
                e,
                Pc::ServiceInCorruptedState
                    | Pc::IsBeingCreatedByAnotherInstance
                    | Pc::HangsInCreation
            )
        };
        let event_open = |e: &Eo| {
            matches!(
                e,
                Eo::DoesNotExist
                    | Eo::ServiceInCorruptedState
                    | Eo::HangsInCreation
                    | Eo::IsMarkedForDestruction
            )
        };
        let event_create = |e: &Ec| {
            matches!(
                e,
                Ec::ServiceInCorruptedState | Ec::IsBeingCreatedByAnotherInstance
            )
        };
        match self {
            Self::PubSub(PublishSubscribeOpenOrCreateError::SystemInFlux)
            | Self::Event(EventOpenOrCreateError::SystemInFlux) => true,
            Self::PubSub(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(e))
            | Self::PubSubOpen(e) => pubsub_open(e),
            Self::PubSub(PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(e))
            | Self::PubSubCreate(e) => pubsub_create(e),
            Self::Event(EventOpenOrCreateError::EventOpenError(e)) | Self::EventOpen(e) => {
                event_open(e)
            }
            Self::Event(EventOpenOrCreateError::EventCreateError(e)) | Self::EventCreate(e) => {
                event_create(e)
            }
        }
    }

    /// Whether the service exists with settings this process does not accept: another
    /// payload type, other attributes (protocol version, transport kind) or other event
    /// options, which means another build or a misconfigured run.
    #[must_use]
    pub fn is_incompatible(&self) -> bool {
        use EventOpenError as Eo;
        use PublishSubscribeOpenError as Po;
        let pubsub = |e: &Po| {
            matches!(
                e,
                Po::IncompatibleTypes
                    | Po::IncompatibleMessagingPattern
                    | Po::IncompatibleAttributes
                    | Po::IncompatibleOverflowBehavior
            )
        };
        let event = |e: &Eo| {
            matches!(
                e,
                Eo::IncompatibleMessagingPattern
                    | Eo::IncompatibleAttributes
                    | Eo::IncompatibleDeadline
                    | Eo::IncompatibleNotifierCreatedEvent
                    | Eo::IncompatibleNotifierDroppedEvent
                    | Eo::IncompatibleNotifierDeadEvent
            )
        };
        match self {
            Self::PubSub(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(e))
            | Self::PubSubOpen(e) => pubsub(e),
            Self::Event(EventOpenOrCreateError::EventOpenError(e)) | Self::EventOpen(e) => event(e),
            _ => false,
        }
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
    text.try_into().map_err(|source| ServiceError::ServiceName {
        text: text.to_string(),
        source,
    })
}

/// The attribute pairs of every service of this build and service type: the protocol
/// version and the transport kind. Keys and values are short literals, well inside
/// iceoryx2's limits, so the conversions cannot fail.
fn attribute_pairs<S: TransportService>() -> Option<[(AttributeKey, AttributeValue); 2]> {
    let pair = |k: &str, v: &str| {
        AttributeKey::new(k.as_bytes())
            .ok()
            .zip(AttributeValue::new(v.as_bytes()).ok())
    };
    Some([
        pair(PROTOCOL_KEY, PROTOCOL_VERSION)?,
        pair(TRANSPORT_KEY, S::KIND.as_str())?,
    ])
}

/// What an opener requires; an `open_or_create` that creates the service defines these.
fn attributes<S: TransportService>() -> AttributeVerifier {
    attribute_pairs::<S>()
        .and_then(|[(pk, pv), (tk, tv)]| {
            AttributeVerifier::new()
                .require(&pk, &pv)
                .and_then(|v| v.require(&tk, &tv))
                .ok()
        })
        .unwrap_or_default()
}

/// What a creator defines: the same pairs as [`attributes`].
fn specifier<S: TransportService>() -> AttributeSpecifier {
    attribute_pairs::<S>()
        .and_then(|[(pk, pv), (tk, tv)]| {
            AttributeSpecifier::new()
                .define(&pk, &pv)
                .and_then(|s| s.define(&tk, &tv))
                .ok()
        })
        .unwrap_or_default()
}

/// A node of this run for `role`, named [`Role::node_name`].
///
/// # Errors
/// [`ServiceError::Node`], [`ServiceError::NodeName`] or [`ServiceError::Namespace`].
pub fn node<S: TransportService>(run: &RunId, role: Role) -> Result<Node<S>, ServiceError> {
    let mut cfg = run.iceoryx_config()?;
    if let Some(slots) = expired_connection_slots(role) {
        cfg.defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = slots;
    }
    let text = role.node_name();
    let node_name: NodeName =
        text.as_str()
            .try_into()
            .map_err(|source| ServiceError::NodeName {
                text: text.clone(),
                source,
            })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        .create::<S>()
        .map_err(|source| ServiceError::Node { node: text, source })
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
fn expired_connection_slots(role: Role) -> Option<usize> {
    matches!(role, Role::Agent(_) | Role::Planner).then_some(1 + SPARE)
}

fn pubsub<S: TransportService, T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<S>,
    service: &str,
    publishers: usize,
    subscribers: usize,
    buffer: usize,
    history: usize,
) -> Result<PubSub<S, T>, ServiceError> {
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
            .open_or_create_with_attributes(&attributes::<S>())
    })
}

/// Runs an `open_or_create` until it succeeds, retrying while iceoryx2's error is one that
/// [`OpenFailure::is_transient`] calls transient, for up to 10 s.
fn with_retry<T, E: Into<OpenFailure>>(
    service: &str,
    mut attempt: impl FnMut() -> Result<T, E>,
) -> Result<T, ServiceError> {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut backoff = std::time::Duration::from_micros(200);
    loop {
        match attempt() {
            Ok(v) => return Ok(v),
            Err(e) => {
                let source: OpenFailure = e.into();
                if !source.is_transient() || std::time::Instant::now() > deadline {
                    return Err(ServiceError::Open {
                        service: service.to_string(),
                        source,
                    });
                }
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(std::time::Duration::from_millis(50));
            }
        }
    }
}

fn event_service<S: TransportService>(
    node: &Node<S>,
    service: &str,
    notifiers: usize,
    listeners: usize,
    dead: bool,
) -> Result<Event<S>, ServiceError> {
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
            .open_or_create_with_attributes(&attributes::<S>())
    })
}

/// World → agent `id`: its sensed state each tick.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn sense<S: TransportService>(
    node: &Node<S>,
    _s: Sizing,
    id: u32,
) -> Result<PubSub<S, SenseMsg>, ServiceError> {
    pubsub(node, &format!("vtolflock/sense/{id}"), 1, 1, 2, 0)
}

/// Agent `id` → its neighbours. Buffer 4: at tick k at most ticks k−1 and k are unread.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn neighbour<S: TransportService>(
    node: &Node<S>,
    s: Sizing,
    id: u32,
) -> Result<PubSub<S, NeighbourMsg>, ServiceError> {
    pubsub(
        node,
        &format!("vtolflock/neighbour/{id}"),
        1,
        s.max_degree,
        4,
        0,
    )
}

/// Agent `id` → the world: a service per agent, so that the world's drain after a wake-up
/// is one short look per agent. (One service shared by all agents cost O(N²) a tick:
/// iceoryx2 0.10's `Subscriber::receive` scans the connections from the first for every
/// sample, and at N = 256 the scans were a quarter of the world's CPU time.)
///
/// # Errors
/// [`ServiceError::Open`].
pub fn command<S: TransportService>(
    node: &Node<S>,
    _s: Sizing,
    id: u32,
) -> Result<PubSub<S, CommandMsg>, ServiceError> {
    pubsub(node, &format!("vtolflock/command/{id}"), 1, 1, 4, 0)
}

/// World → launcher: progress.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn status<S: TransportService>(node: &Node<S>) -> Result<PubSub<S, StatusMsg>, ServiceError> {
    pubsub(node, "vtolflock/status", 1, 1, 2, 1)
}

/// Wakes agent `id` (world: Tick).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn agent_wake<S: TransportService>(
    node: &Node<S>,
    _s: Sizing,
    id: u32,
) -> Result<Event<S>, ServiceError> {
    event_service(node, &format!("vtolflock/agent/{id}/wake"), 2, 1, false)
}

/// Wakes the world (agents: Ready, Command; iceoryx2: NotifierDead).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn world_wake<S: TransportService>(
    node: &Node<S>,
    s: Sizing,
) -> Result<Event<S>, ServiceError> {
    event_service(node, "vtolflock/world/wake", s.agents + 2, 1, true)
}

/// World → planner: laser frames.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn scan<S: TransportService>(node: &Node<S>) -> Result<PubSub<S, ScanMsg>, ServiceError> {
    pubsub(node, "vtolflock/scan", 1, 1, 2, 0)
}

/// Planner → every agent and the world: waypoints. History 1, so a late subscriber still
/// gets the current one.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn waypoint<S: TransportService>(
    node: &Node<S>,
    s: Sizing,
) -> Result<PubSub<S, WaypointMsg>, ServiceError> {
    pubsub(node, "vtolflock/waypoint", 1, s.agents + 1, 4, 1)
}

/// Wakes the planner (world: Scan).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn planner_wake<S: TransportService>(node: &Node<S>) -> Result<Event<S>, ServiceError> {
    event_service(node, "vtolflock/planner/wake", 1, 1, false)
}

/// World → launcher: process faults to carry out (one outstanding at a time).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn fault_request<S: TransportService>(
    node: &Node<S>,
) -> Result<PubSub<S, FaultRequestMsg>, ServiceError> {
    pubsub(node, "vtolflock/fault", 1, 1, 4, 0)
}

/// World → tools (`view`, `ps`, `echo`, `hz`): a snapshot of the run a few times a second.
/// History 1 (a tool that connects gets the newest at once), buffer 1 (a slow reader gets
/// the newest, never a queue), safe overflow: it never holds the world up.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn snapshot<S: TransportService>(
    node: &Node<S>,
) -> Result<PubSub<S, SnapshotMsg>, ServiceError> {
    pubsub(node, "vtolflock/snapshot", 1, SNAPSHOT_READERS, 1, 1)
}

/// The publish-subscribe topics a run has, by the names `echo` and `hz` take: `status`,
/// `snapshot`, `command` (every agent's), `fault`, `sense/{id}`, `neighbour/{id}`,
/// `command/{id}`, `scan`, `waypoint`.
#[must_use]
pub fn topic_names(s: &Scenario) -> Vec<String> {
    let mut t: Vec<String> = ["status", "snapshot", "command", "fault"]
        .iter()
        .map(|s| (*s).to_string())
        .collect();
    for a in &s.agents {
        t.push(format!("sense/{}", a.id));
        t.push(format!("neighbour/{}", a.id));
        t.push(format!("command/{}", a.id));
    }
    if s.mission.is_some() {
        t.push("scan".into());
        t.push("waypoint".into());
    }
    t
}

/// `bench lockstep`'s bare skeleton (not the flock's protocol): world → agent `id`, one
/// sample per tick.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn skeleton_sense<S: TransportService>(
    node: &Node<S>,
    id: u32,
) -> Result<PubSub<S, SkeletonMsg>, ServiceError> {
    pubsub(node, &format!("vtolflock/skeleton/sense/{id}"), 1, 1, 2, 0)
}

/// The skeleton's `agents` agents → the world: one answer each per tick, one shared service.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn skeleton_answer<S: TransportService>(
    node: &Node<S>,
    agents: usize,
) -> Result<PubSub<S, SkeletonMsg>, ServiceError> {
    pubsub(node, "vtolflock/skeleton/answer", agents, 1, 2, 0)
}

/// Wakes skeleton agent `id` (world: Tick).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn skeleton_agent_wake<S: TransportService>(
    node: &Node<S>,
    id: u32,
) -> Result<Event<S>, ServiceError> {
    event_service(
        node,
        &format!("vtolflock/skeleton/agent/{id}/wake"),
        1,
        1,
        false,
    )
}

/// Wakes the skeleton's world (agents: Ready, Command; iceoryx2: NotifierDead; one more
/// notifier for the bench's watchdog).
///
/// # Errors
/// [`ServiceError::Open`].
pub fn skeleton_world_wake<S: TransportService>(
    node: &Node<S>,
    agents: usize,
) -> Result<Event<S>, ServiceError> {
    event_service(node, "vtolflock/skeleton/world/wake", agents + 1, 1, true)
}

/// `bench exchange`'s ring over pub/sub: skeleton agent `id`'s terms → its two neighbours.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn skeleton_terms<S: TransportService>(
    node: &Node<S>,
    id: u32,
) -> Result<PubSub<S, SkeletonMsg>, ServiceError> {
    pubsub(node, &format!("vtolflock/skeleton/terms/{id}"), 1, 2, 4, 0)
}

/// `bench exchange`'s ring over a blackboard: skeleton agent `id`'s terms, one entry per
/// tick parity ([`SKELETON_BOARD_KEYS`]), written by the agent, read by its two neighbours.
pub type SkeletonBoard<S> = iceoryx2::service::port_factory::blackboard::PortFactory<S, u32>;

/// The entries of a [`SkeletonBoard`]: tick k's terms go to key k mod 2.
pub const SKELETON_BOARD_KEYS: [u32; 2] = [0, 1];

fn skeleton_board_name(id: u32) -> String {
    format!("vtolflock/skeleton/board/{id}")
}

/// Creates skeleton agent `id`'s board, both entries holding `empty` (a blackboard's
/// entries are fixed at creation, so its creator must come before its users).
///
/// # Errors
/// [`ServiceError::Port`] with iceoryx2's error.
pub fn create_skeleton_board<S: TransportService>(
    node: &Node<S>,
    id: u32,
    empty: SkeletonMsg,
) -> Result<SkeletonBoard<S>, ServiceError> {
    let service = skeleton_board_name(id);
    let readers = 2 + SPARE;
    let [even, odd] = SKELETON_BOARD_KEYS;
    node.service_builder(&name(&service)?)
        .blackboard_creator::<u32>()
        .max_readers(readers)
        // This node, the writer's and the readers'.
        .max_nodes(readers + 2 + SPARE)
        .add::<SkeletonMsg>(even, empty)
        .add::<SkeletonMsg>(odd, empty)
        .create()
        .map_err(|e| port_err(&service)(&e))
}

/// Opens skeleton agent `id`'s board, made by [`create_skeleton_board`].
///
/// # Errors
/// [`ServiceError::Port`] with iceoryx2's error.
pub fn open_skeleton_board<S: TransportService>(
    node: &Node<S>,
    id: u32,
) -> Result<SkeletonBoard<S>, ServiceError> {
    let service = skeleton_board_name(id);
    node.service_builder(&name(&service)?)
        .blackboard_opener::<u32>()
        .open()
        .map_err(|e| port_err(&service)(&e))
}

/// The bootstrap's services: the config bytes, the children's hello, the config-ready event.
pub type BootstrapServices<S> = (PubSub<S, [u8]>, Event<S>, Event<S>);

const CONFIG: &str = "vtolflock/bootstrap/config";
const HELLO: &str = "vtolflock/bootstrap/hello";
const CONFIG_READY: &str = "vtolflock/bootstrap/config-ready";

/// The launcher's side of the bootstrap: the config bytes (history 1) and the two events.
/// Sized for `children` processes.
///
/// A child learns the run's [`TransportKind`] only from these bytes, so a child opens the
/// bootstrap with a kind it knows beforehand (the launcher's, [`Ipc`], unless it is told
/// otherwise): in a run of another kind the bootstrap is the one exchange on a second node.
///
/// # Errors
/// [`ServiceError::Open`].
pub fn bootstrap_create<S: TransportService>(
    node: &Node<S>,
    children: usize,
) -> Result<BootstrapServices<S>, ServiceError> {
    let open_err = |service: &'static str| {
        move |e: OpenFailure| ServiceError::Open {
            service: service.to_string(),
            source: e,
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
        .create_with_attributes(&specifier::<S>())
        .map_err(|e| open_err(CONFIG)(e.into()))?;
    let hello = node
        .service_builder(&name(HELLO)?)
        .event()
        .max_notifiers(children + SPARE)
        .max_listeners(1)
        .max_nodes(children + 1 + SPARE)
        .event_id_max_value(Signal::MAX_ID)
        .create_with_attributes(&specifier::<S>())
        .map_err(|e| open_err(HELLO)(e.into()))?;
    let ready = node
        .service_builder(&name(CONFIG_READY)?)
        .event()
        .max_notifiers(1)
        .max_listeners(children + SPARE)
        .max_nodes(children + 1 + SPARE)
        .event_id_max_value(Signal::MAX_ID)
        .create_with_attributes(&specifier::<S>())
        .map_err(|e| open_err(CONFIG_READY)(e.into()))?;
    Ok((config, hello, ready))
}

/// A child's side of the bootstrap; the sizes are the launcher's (the child does not know
/// the scenario yet).
///
/// # Errors
/// [`ServiceError::Open`], typically because no launcher created this run
/// ([`PublishSubscribeOpenError::DoesNotExist`] in its source).
pub fn bootstrap_open<S: TransportService>(
    node: &Node<S>,
) -> Result<BootstrapServices<S>, ServiceError> {
    let open_err = |service: &str, source: OpenFailure| ServiceError::Open {
        service: service.to_string(),
        source,
    };
    let config = node
        .service_builder(&name(CONFIG)?)
        .publish_subscribe::<[u8]>()
        .open_with_attributes(&attributes::<S>())
        .map_err(|e| open_err(CONFIG, e.into()))?;
    let hello = node
        .service_builder(&name(HELLO)?)
        .event()
        .open_with_attributes(&attributes::<S>())
        .map_err(|e| open_err(HELLO, e.into()))?;
    let ready = node
        .service_builder(&name(CONFIG_READY)?)
        .event()
        .open_with_attributes(&attributes::<S>())
        .map_err(|e| open_err(CONFIG_READY, e.into()))?;
    Ok((config, hello, ready))
}

/// The two ports of a publish-subscribe service, made with the service's own settings. A
/// failure is a [`ServiceError::Port`] that names the service.
pub trait PubSubPorts<S: iceoryx2::service::Service, T: std::fmt::Debug + ZeroCopySend> {
    /// # Errors
    /// [`ServiceError::Port`] when iceoryx2 cannot make the publisher.
    fn publisher(&self) -> Result<iceoryx2::port::publisher::Publisher<S, T, ()>, ServiceError>;
    /// # Errors
    /// [`ServiceError::Port`] when iceoryx2 cannot make the subscriber.
    fn subscriber(&self) -> Result<iceoryx2::port::subscriber::Subscriber<S, T, ()>, ServiceError>;
}

impl<S: iceoryx2::service::Service, T: std::fmt::Debug + ZeroCopySend> PubSubPorts<S, T>
    for PubSub<S, T>
{
    fn publisher(&self) -> Result<iceoryx2::port::publisher::Publisher<S, T, ()>, ServiceError> {
        self.publisher_builder()
            .create()
            .map_err(|e| port_err(self.name().as_str())(&e))
    }

    fn subscriber(&self) -> Result<iceoryx2::port::subscriber::Subscriber<S, T, ()>, ServiceError> {
        self.subscriber_builder()
            .create()
            .map_err(|e| port_err(self.name().as_str())(&e))
    }
}

/// The two ports of an event service, as [`PubSubPorts`] for publish-subscribe.
pub trait EventPorts<S: iceoryx2::service::Service> {
    /// # Errors
    /// [`ServiceError::Port`] when iceoryx2 cannot make the listener.
    fn listener(&self) -> Result<iceoryx2::port::listener::Listener<S>, ServiceError>;
    /// # Errors
    /// [`ServiceError::Port`] when iceoryx2 cannot make the notifier.
    fn notifier(&self) -> Result<iceoryx2::port::notifier::Notifier<S>, ServiceError>;
}

impl<S: iceoryx2::service::Service> EventPorts<S> for Event<S> {
    fn listener(&self) -> Result<iceoryx2::port::listener::Listener<S>, ServiceError> {
        self.listener_builder()
            .create()
            .map_err(|e| port_err(self.name().as_str())(&e))
    }

    fn notifier(&self) -> Result<iceoryx2::port::notifier::Notifier<S>, ServiceError> {
        self.notifier_builder()
            .create()
            .map_err(|e| port_err(self.name().as_str())(&e))
    }
}

/// Maps an iceoryx2 port error (creating a port, loaning, sending, receiving, notifying,
/// waiting) into [`ServiceError::Port`], keeping the error itself as the source.
pub fn port_err<E>(service: &str) -> impl Fn(&E) -> ServiceError + '_
where
    E: std::error::Error + Clone + Send + Sync + 'static,
{
    move |e| ServiceError::Port {
        service: service.to_string(),
        source: Box::new(e.clone()),
    }
}

/// `listener.timed_wait`, except that a signal interrupting the wait is not an error (the
/// caller's loop then sees the termination request on its next check) and that a zero
/// timeout polls once: the kernel reads a zero socket timeout as "block forever", so the
/// datagram kind would never return from one.
///
/// On both kinds the wait sleeps in the kernel (a socket `recv` with a timeout, or
/// `FUTEX_WAIT`: see [`crate::transport`]); use [`block_events`] where no deadline is needed.
///
/// # Errors
/// [`ServiceError::Port`] for real listener failures.
pub fn wait_events<S: iceoryx2::service::Service, F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<S>,
    callback: F,
    timeout: std::time::Duration,
    service: &str,
) -> Result<(), ServiceError> {
    use iceoryx2::port::listener::ListenerWaitError;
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

/// How a blocking wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum Woken {
    /// Notifications arrived: this many (at least one: a wait that drains none goes on).
    Events(u64),
    /// A signal interrupted the wait; ask the node (`node.wait(Duration::ZERO)`) whether it
    /// was a termination request.
    Signal,
}

/// How long [`block_events`] sleeps before it looks again: iceoryx2's datagram event can
/// lose a wake-up (see [`crate::transport`], "Lost wake-ups"), and a timed wait that ends
/// resets the state that lost it. The same 20 ms as the processes' watchdog.
pub const BLOCK_SLICE: std::time::Duration = std::time::Duration::from_millis(20);

/// Sleeps until a notification or a signal: timed waits of [`BLOCK_SLICE`] until one brings
/// events (the same syscalls as `blocking_wait`: a `recv` on [`Ipc`], a `FUTEX_WAIT` on
/// [`IpcFutex`]), so that a lost wake-up costs one slice instead of the process. A signal
/// ends the wait only once iceoryx2's handler is installed (the node's first `wait`) and
/// only in the thread it is delivered to: wait on the main thread, or block SIGINT/SIGTERM
/// in the others.
///
/// # Errors
/// [`ServiceError::Port`] for real listener failures.
pub fn block_events<S: iceoryx2::service::Service, F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<S>,
    mut callback: F,
    service: &str,
) -> Result<Woken, ServiceError> {
    use iceoryx2::port::listener::ListenerWaitError;
    loop {
        match listener.timed_wait(&mut callback, BLOCK_SLICE) {
            Ok(0) => {}
            Ok(n) => return Ok(Woken::Events(n)),
            Err(ListenerWaitError::InterruptSignal) => return Ok(Woken::Signal),
            Err(e) => return Err(port_err(service)(&e)),
        }
    }
}

/// What [`spin_then_wait`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpinWait {
    /// Events seen.
    pub seen: u64,
    /// The poll caught them within its budget (a yield that came back late does not count:
    /// on a loaded machine that is what the poll costs).
    pub caught: bool,
}

/// Like [`wait_events`], but first polls the listener for up to `spin`, yielding the CPU
/// between polls: on one CPU the process being waited for then runs without a full
/// sleep/wake-up cycle. How long to poll is [`crate::spin::AdaptiveSpin`]'s to say.
///
/// # Errors
/// [`ServiceError::Port`] for real listener failures.
pub fn spin_then_wait<S: iceoryx2::service::Service, F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<S>,
    mut callback: F,
    spin: std::time::Duration,
    timeout: std::time::Duration,
    service: &str,
) -> Result<SpinWait, ServiceError> {
    let polled = poll_events(listener, &mut callback, spin, service)?;
    if polled.seen > 0 {
        return Ok(polled);
    }
    let mut seen = 0;
    wait_events(
        listener,
        |e| {
            seen += 1;
            callback(e);
        },
        timeout,
        service,
    )?;
    Ok(SpinWait {
        seen,
        caught: false,
    })
}

/// [`block_events`] after a poll of up to `spin` as in [`spin_then_wait`]: how the wait ended,
/// and whether the poll caught it.
///
/// # Errors
/// [`ServiceError::Port`] for real listener failures.
pub fn spin_then_block<S: iceoryx2::service::Service, F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<S>,
    mut callback: F,
    spin: std::time::Duration,
    service: &str,
) -> Result<(Woken, bool), ServiceError> {
    let polled = poll_events(listener, &mut callback, spin, service)?;
    if polled.seen > 0 {
        return Ok((Woken::Events(polled.seen), polled.caught));
    }
    Ok((block_events(listener, callback, service)?, false))
}

/// Looks at `listener` until an event comes or `budget` is over, yielding between looks.
fn poll_events<S: iceoryx2::service::Service, F: FnMut(EventActivation)>(
    listener: &iceoryx2::port::listener::Listener<S>,
    callback: &mut F,
    budget: std::time::Duration,
    service: &str,
) -> Result<SpinWait, ServiceError> {
    let mut seen = 0;
    if budget.is_zero() {
        return Ok(SpinWait {
            seen,
            caught: false,
        });
    }
    let until = std::time::Instant::now() + budget;
    loop {
        listener
            .try_wait(|e| {
                seen += 1;
                callback(e);
            })
            .map_err(|e| port_err(service)(&e))?;
        let now = std::time::Instant::now();
        if seen > 0 || now >= until {
            return Ok(SpinWait {
                seen,
                caught: seen > 0 && now <= until,
            });
        }
        // SAFETY: sched_yield has no preconditions.
        unsafe { libc::sched_yield() };
    }
}

/// The pid of the live node of `role` in this run (waits up to 5 s for it to appear).
#[must_use]
pub fn node_pid<S: iceoryx2::service::Service>(node: &Node<S>, role: Role) -> Option<i32> {
    use iceoryx2::node::NodeView;
    let wanted = role.node_name();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    loop {
        let mut pid = None;
        let _ = Node::<S>::list(node.config(), |state| {
            if let NodeState::Alive(view) = &state
                && let Some(d) = view.details()
                && d.name().as_str() == wanted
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
    fn zero_timeout_waits_return_at_once<S: TransportService>() {
        let run = RunId::fresh();
        run.create_dir().expect("run dir");
        let result = (|| -> Result<(), ServiceError> {
            let node = node::<S>(&run, Role::Tool("test"))?;
            let listener = planner_wake(&node)?.listener()?;
            let started = std::time::Instant::now();
            wait_events(&listener, |_| {}, std::time::Duration::ZERO, "planner wake")?;
            let seen = spin_then_wait(
                &listener,
                |_| {},
                std::time::Duration::from_micros(200),
                std::time::Duration::ZERO,
                "planner wake",
            )?;
            assert_eq!(
                seen,
                SpinWait {
                    seen: 0,
                    caught: false
                }
            );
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

    #[test]
    fn zero_timeout_waits_return_at_once_on_datagrams() {
        zero_timeout_waits_return_at_once::<Ipc>();
    }

    #[test]
    fn zero_timeout_waits_return_at_once_on_futexes() {
        zero_timeout_waits_return_at_once::<IpcFutex>();
    }

    /// Makes ports with `make`, keeping them open, until iceoryx2 refuses one.
    fn first_refusal<P>(mut make: impl FnMut() -> Result<P, ServiceError>) -> ServiceError {
        let mut open = Vec::new();
        loop {
            match make() {
                Ok(p) if open.len() < 16 => open.push(p),
                Ok(_) => panic!("more than 16 ports on a service sized for a few"),
                Err(e) => return e,
            }
        }
    }

    /// A port iceoryx2 refuses (here: one more than the service allows) is an error that
    /// names its service and keeps iceoryx2's own as the source.
    #[test]
    fn a_refused_port_names_its_service() {
        let run = RunId::fresh();
        run.create_dir().expect("run dir");
        let result = (|| -> Result<(), ServiceError> {
            let node = node::<IpcFutex>(&run, Role::Tool("test"))?;
            let scenario = Scenario::paper().expect("the paper scenario");
            let sense = sense(&node, Sizing::of(&scenario), 3)?;
            match first_refusal(|| sense.publisher()) {
                ServiceError::Port { service, source } => {
                    assert_eq!(service, "vtolflock/sense/3");
                    assert!(
                        source
                            .downcast_ref::<iceoryx2::port::publisher::PublisherCreateError>()
                            .is_some(),
                        "{source:?}"
                    );
                }
                other => panic!("not a port error: {other:?}"),
            }
            let wake = planner_wake(&node)?;
            let refused = first_refusal(|| wake.listener());
            assert!(
                matches!(&refused, ServiceError::Port { service, .. } if service == "vtolflock/planner/wake"),
                "{refused:?}"
            );
            Ok(())
        })();
        let _ = run.remove_all();
        result.expect("iceoryx2 set-up");
        assert!(run.leftovers().is_empty());
    }

    /// Retries follow iceoryx2's variants, not the text of their `Debug` output.
    #[test]
    fn transient_and_incompatible_failures_are_told_apart_by_variant() {
        use PublishSubscribeOpenOrCreateError as P;
        let transient = [
            OpenFailure::PubSub(P::SystemInFlux),
            OpenFailure::PubSub(P::PublishSubscribeOpenError(
                PublishSubscribeOpenError::DoesNotExist,
            )),
            OpenFailure::PubSub(P::PublishSubscribeCreateError(
                PublishSubscribeCreateError::IsBeingCreatedByAnotherInstance,
            )),
            OpenFailure::Event(EventOpenOrCreateError::EventOpenError(
                EventOpenError::IsMarkedForDestruction,
            )),
            OpenFailure::EventCreate(EventCreateError::ServiceInCorruptedState),
        ];
        for f in transient {
            assert!(f.is_transient(), "{f:?}");
            assert!(!f.is_incompatible(), "{f:?}");
        }
        let incompatible = [
            OpenFailure::PubSub(P::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleTypes,
            )),
            OpenFailure::EventOpen(EventOpenError::IncompatibleAttributes),
        ];
        for f in incompatible {
            assert!(!f.is_transient(), "{f:?}");
            assert!(f.is_incompatible(), "{f:?}");
        }
        let neither =
            OpenFailure::PubSubCreate(PublishSubscribeCreateError::InsufficientPermissions);
        assert!(!neither.is_transient() && !neither.is_incompatible());
    }

    /// A process of the other transport kind is refused at open, with the hint, and the
    /// error keeps iceoryx2's variant as its source.
    #[test]
    fn the_other_transport_kind_is_refused_at_open() {
        let run = RunId::fresh();
        run.create_dir().expect("run dir");
        let result = (|| -> Result<ServiceError, ServiceError> {
            let datagram = node::<Ipc>(&run, Role::Tool("datagram"))?;
            let futex = node::<IpcFutex>(&run, Role::Tool("futex"))?;
            let sizing = Sizing {
                agents: 2,
                max_degree: 1,
            };
            let _event = world_wake(&datagram, sizing)?;
            let _pubsub = command(&datagram, sizing, 0)?;
            let Err(e) = world_wake(&futex, sizing) else {
                panic!("a futex node opened a datagram event service");
            };
            assert!(matches!(
                e.open_failure(),
                Some(OpenFailure::Event(EventOpenOrCreateError::EventOpenError(
                    EventOpenError::IncompatibleAttributes
                )))
            ));
            let Err(e) = command(&futex, sizing, 0) else {
                panic!("a futex node opened a datagram pub/sub service");
            };
            Ok(e)
        })();
        let _ = run.remove_all();
        let e = result.expect("iceoryx2 set-up");
        let text = e.to_string();
        assert!(
            text.contains("vtolflock/command") && text.contains("transport kind"),
            "{text}"
        );
        let source = std::error::Error::source(&e).expect("source");
        assert!(
            source.to_string().contains("IncompatibleAttributes"),
            "{source}"
        );
        assert!(run.leftovers().is_empty());
    }
}
