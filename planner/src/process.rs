//! The planner process: moves laser frames from iceoryx2 into the [`PlannerMachine`] and its
//! waypoints back out.

use crate::protocol::{PlannerMachine, PlannerMachineError, PlannerStep};
use std::time::Duration;
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::events::Signal;
use vtolflock_common::messages::{WaypointMsg, monotonic_ns};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{self, EventPorts, PubSubPorts, ServiceError, Sizing, port_err};
use vtolflock_common::transport::TransportService;

pub use crate::protocol::mission_planner;

#[derive(Debug, Clone)]
pub struct PlannerOptions {
    pub bootstrap_timeout: Duration,
    /// Between frames, how often to check that the world is still alive.
    pub watchdog: Duration,
    /// A replacement for a planner that was lost mid-run: it starts planning from the
    /// waypoint the flock flies to in its first frame, not from the mission's start.
    pub restarted: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum PlannerProcessError {
    #[error(transparent)]
    Bootstrap(#[from] BootstrapError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Machine(#[from] PlannerMachineError),
    #[error("no world node in this run")]
    NoWorld,
}

/// Frames planned and how the process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlannerExit {
    pub frames: u64,
    pub refused_steps: u64,
    /// True if the world vanished instead of ending the run.
    pub world_gone: bool,
}

/// Runs the planner of run `run` until the world ends the run.
///
/// # Errors
/// [`PlannerProcessError`] for set-up failures.
pub fn run<S: TransportService>(
    run: &RunId,
    opts: &PlannerOptions,
) -> Result<PlannerExit, PlannerProcessError> {
    let node = services::node::<S>(run, Role::Planner)?;
    let _ = node.wait(Duration::ZERO);
    let (scenario, _bootstrap) = receive_scenario(&node, opts.bootstrap_timeout)?;
    let mut machine = PlannerMachine::new(&scenario, std::process::id(), opts.restarted)?;
    let sizing = Sizing::of(&scenario);
    let world_pid = services::node_pid(&node, Role::World).ok_or(PlannerProcessError::NoWorld)?;

    let scans = services::scan(&node)?.subscriber()?;
    let wake = services::planner_wake(&node)?.listener()?;
    let waypoints = services::waypoint(&node, sizing)?.publisher()?;
    let world = services::world_wake(&node, sizing)?.notifier()?;
    let publish = |msg: WaypointMsg| -> Result<(), ServiceError> {
        waypoints
            .loan_uninit()
            .map_err(|e| port_err("waypoint")(&e))?
            .write_payload(WaypointMsg {
                send_ns: monotonic_ns(),
                ..msg
            })
            .send()
            .map_err(|e| port_err("waypoint")(&e))?;
        world
            .notify_with_custom_event_id(Signal::Waypoint.id())
            .map(|_| ())
            .map_err(|e| port_err("world wake")(&e))
    };
    publish(machine.ready())?;
    let exit = |machine: &PlannerMachine, world_gone| PlannerExit {
        frames: machine.frames(),
        refused_steps: machine.refused_steps(),
        world_gone,
    };
    loop {
        services::wait_events(&wake, |_| {}, opts.watchdog, "planner wake")?;
        let mut worked = false;
        while let Some(sample) = scans.receive().map_err(|e| port_err("scan")(&e))? {
            worked = true;
            match machine.frame(sample.payload())? {
                PlannerStep::Answer(w) => publish(w)?,
                PlannerStep::Stop => return Ok(exit(&machine, false)),
                PlannerStep::Ignore => {}
            }
        }
        if !worked && (node.wait(Duration::ZERO).is_err() || !services::pid_alive(world_pid)) {
            return Ok(exit(&machine, !services::pid_alive(world_pid)));
        }
    }
}
