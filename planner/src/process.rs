//! The planner process: laser frames in, FCE waypoints out, one per frame. The numbers come
//! from [`crate::mission::MissionPlanner`]; this module only moves them.

use crate::fce::{Centring, FceParams};
use crate::mission::{MissionError, MissionParams, MissionPlanner};
use nalgebra::Point2;
use std::time::Duration;
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::events::Signal;
use vtolflock_common::map::{MapFileError, Pose2};
use vtolflock_common::messages::{SCAN_FLAG_RESYNC, WaypointMsg, monotonic_ns};
use vtolflock_common::reference::Reference;
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::{Mission, Scenario};
use vtolflock_common::services::{self, ServiceError, Sizing, port_err};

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
    #[error("the scenario has no [mission]; the planner has nothing to plan")]
    NoMission,
    #[error("mission map: {0}")]
    Map(#[from] MapFileError),
    #[error(transparent)]
    Mission(#[from] MissionError),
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

/// The planner a mission scenario runs, built the same way in the process and in-process.
///
/// # Errors
/// The map file's or the planner's error.
pub fn mission_planner(
    s: &Scenario,
    m: &Mission,
    start: [f64; 2],
) -> Result<MissionPlanner, PlannerProcessError> {
    let params = MissionParams {
        fce: FceParams {
            centring: if m.centred {
                Centring::MeanCentred
            } else {
                Centring::Uncentred
            },
            ..FceParams::default()
        },
        laser: m.laser(),
        goal: Point2::new(m.goal[0], m.goal[1]),
        goal_radius_m: m.goal_radius_m,
        speed_m_s: m.speed_m_s,
        scan_period_s: m.scan_period_ticks(s.rate_hz) as f64 / s.rate_hz,
        goal_bias: m.goal_bias,
        clearance_m: m.clearance_m,
    };
    Ok(MissionPlanner::new(
        m.load_map()?,
        Point2::new(start[0], start[1]),
        params,
    )?)
}

/// Runs the planner of run `run` until the world ends the run.
///
/// # Errors
/// [`PlannerProcessError`] for set-up failures.
pub fn run(run: &RunId, opts: &PlannerOptions) -> Result<PlannerExit, PlannerProcessError> {
    let node = services::node::<services::Ipc>(run, Role::Planner)?;
    let _ = node.wait(Duration::ZERO);
    let (scenario, _bootstrap) = receive_scenario(&node, opts.bootstrap_timeout)?;
    let m = scenario
        .mission
        .clone()
        .ok_or(PlannerProcessError::NoMission)?;
    let Reference::Planner { start } = scenario.reference else {
        return Err(PlannerProcessError::NoMission);
    };
    let mut planner = if opts.restarted {
        None
    } else {
        Some(mission_planner(&scenario, &m, start)?)
    };
    let sizing = Sizing::of(&scenario);
    let world_pid = services::node_pid(&node, Role::World).ok_or(PlannerProcessError::NoWorld)?;

    let scans = services::scan(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("scan")(&e))?;
    let wake = services::planner_wake(&node)?
        .listener_builder()
        .create()
        .map_err(|e| port_err("planner wake")(&e))?;
    let waypoints = services::waypoint(&node, sizing)?
        .publisher_builder()
        .create()
        .map_err(|e| port_err("waypoint")(&e))?;
    let world = services::world_wake(&node, sizing)?
        .notifier_builder()
        .create()
        .map_err(|e| port_err("world wake")(&e))?;
    let publish = |msg: WaypointMsg| -> Result<(), ServiceError> {
        waypoints
            .loan_uninit()
            .map_err(|e| port_err("waypoint")(&e))?
            .write_payload(msg)
            .send()
            .map_err(|e| port_err("waypoint")(&e))?;
        world
            .notify_with_custom_event_id(Signal::Waypoint.id())
            .map(|_| ())
            .map_err(|e| port_err("world wake")(&e))
    };
    let pid = std::process::id();
    // Ready sentinel: the world starts tick 0 only once it has this.
    publish(WaypointMsg {
        tick: u64::MAX,
        send_ns: monotonic_ns(),
        target: start,
        goal_reached: 0,
        refused_steps: 0,
        pid,
        _reserved: 0,
    })?;
    let refused = |p: &Option<MissionPlanner>| p.as_ref().map_or(0, MissionPlanner::refused_steps);

    let mut frames = 0;
    let mut synced = !opts.restarted;
    loop {
        services::wait_events(&wake, |_| {}, opts.watchdog, "planner wake")?;
        let mut worked = false;
        while let Some(sample) = scans.receive().map_err(|e| port_err("scan")(&e))? {
            worked = true;
            let f = sample.payload();
            if f.tick == u64::MAX {
                return Ok(PlannerExit {
                    frames,
                    refused_steps: refused(&planner),
                    world_gone: false,
                });
            }
            let n = (f.beam_count as usize).min(f.ranges.len());
            let ranges = &f.ranges[..n];
            let pose = Pose2::new(f.pose[0], f.pose[1], f.pose[2]);
            if !synced && f.flags & SCAN_FLAG_RESYNC == 0 {
                // Sent before the world knew of this replacement: not ours to answer.
                continue;
            }
            synced = true;
            let sane = ranges.iter().all(|r| r.is_finite()) && f.pose.iter().all(|v| v.is_finite());
            if planner.is_none() && sane {
                planner = Some(mission_planner(&scenario, &m, f.waypoint)?);
            }
            let Some(p) = planner.as_mut() else {
                continue;
            };
            let w = if sane {
                p.step(ranges, pose)
            } else {
                // A corrupt frame moves nothing: hold the last waypoint.
                crate::mission::Waypoint {
                    target: p.waypoint(),
                    refused: true,
                    goal_reached: false,
                }
            };
            let refused_steps = p.refused_steps().min(u64::from(u32::MAX)) as u32;
            frames += 1;
            publish(WaypointMsg {
                tick: f.tick,
                send_ns: monotonic_ns(),
                target: [w.target.x, w.target.y],
                goal_reached: u32::from(w.goal_reached),
                refused_steps,
                pid,
                _reserved: 0,
            })?;
        }
        if !worked && (node.wait(Duration::ZERO).is_err() || !services::pid_alive(world_pid)) {
            return Ok(PlannerExit {
                frames,
                refused_steps: refused(&planner),
                world_gone: !services::pid_alive(world_pid),
            });
        }
    }
}
