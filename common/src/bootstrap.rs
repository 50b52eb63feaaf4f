//! How a child process gets the run's scenario: it subscribes to the launcher's config
//! service (history 1), says hello, and waits until the launcher has pushed the bytes.

use crate::events::Signal;
use crate::scenario::Scenario;
use crate::services::{self, EventPorts, Ipc, ServiceError, TransportService, port_err};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum BootstrapError {
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("no scenario from the launcher within {0:?}")]
    Timeout(Duration),
    #[error("the launcher's scenario bytes do not decode: {0}")]
    Decode(postcard::Error),
    #[error("stopped by a termination signal while waiting for the scenario")]
    Terminated,
}

/// A child's link back to the launcher, kept for the run: `announce` tells it this process's
/// own ports are up.
pub struct Bootstrap<S: TransportService = Ipc> {
    hello: iceoryx2::port::notifier::Notifier<S>,
}

impl<S: TransportService> Bootstrap<S> {
    /// Tells the launcher this process's ports exist (the world sends this before the agents
    /// are spawned, so that no agent's first message can precede the world's subscriber).
    ///
    /// # Errors
    /// [`ServiceError::Port`] if the notification cannot be sent.
    pub fn announce_ready(&self) -> Result<(), ServiceError> {
        self.notify_launcher(Signal::Ready)
    }

    /// Wakes the launcher with `signal` (the world: Ready, Fault).
    ///
    /// # Errors
    /// [`ServiceError::Port`] when the notification fails.
    pub fn notify_launcher(&self, signal: Signal) -> Result<(), ServiceError> {
        self.hello
            .notify_with_custom_event_id(signal.id())
            .map(|_| ())
            .map_err(|e| port_err("bootstrap/hello")(&e))
    }
}

/// Receives the run's scenario.
///
/// # Errors
/// [`BootstrapError`]: no launcher, a timeout, undecodable bytes or a termination signal.
pub fn receive_scenario<S: TransportService>(
    node: &Node<S>,
    timeout: Duration,
) -> Result<(Scenario, Bootstrap<S>), BootstrapError> {
    let (config, hello, ready) = services::bootstrap_open(node)?;
    // The config is a byte slice, which the typed helpers do not take.
    let subscriber = config
        .subscriber_builder()
        .create()
        .map_err(|e| port_err(config.name().as_str())(&e))?;
    let listener = ready.listener()?;
    let notifier = hello.notifier()?;
    notifier
        .notify_with_custom_event_id(Signal::Hello.id())
        .map_err(|e| port_err("bootstrap/hello")(&e))?;
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(sample) = subscriber
            .receive()
            .map_err(|e| port_err("bootstrap/config")(&e))?
        {
            let scenario =
                Scenario::from_bytes(sample.payload()).map_err(BootstrapError::Decode)?;
            return Ok((scenario, Bootstrap { hello: notifier }));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(BootstrapError::Timeout(timeout));
        }
        services::wait_events(
            &listener,
            |_| {},
            left.min(Duration::from_millis(100)),
            "bootstrap/config-ready",
        )?;
        if node.wait(Duration::ZERO).is_err() {
            return Err(BootstrapError::Terminated);
        }
    }
}
