//! The planner's side of the tick protocol as a state machine without I/O (sans-IO): laser
//! frames in, one waypoint out per frame. The planner process (`crate::process`) moves the
//! bytes over iceoryx2; `vtolflock sim` hands frames over in memory. The waypoints themselves
//! come from [`MissionPlanner`].
//!
//! A replacement for a planner lost mid-run (`restarted`) answers nothing until the world's
//! first frame flagged RESYNC: earlier frames were sent before the world knew of it. It then
//! plans from the waypoint that frame says the flock is flying to.

use crate::fce::{Centring, FceParams};
use crate::fce_goal::FceGoalParams;
use crate::mission::{MissionError, MissionParams, MissionPlanner, Waypoint};
use nalgebra::Point2;
use vtolflock_common::map::{MapFileError, Pose2};
use vtolflock_common::messages::{SCAN_FLAG_RESYNC, ScanMsg, WaypointMsg};
use vtolflock_common::reference::Reference;
use vtolflock_common::scenario::{Mission, Scenario};

#[derive(Debug, thiserror::Error)]
pub enum PlannerMachineError {
    #[error("the scenario has no [mission]; the planner has nothing to plan")]
    NoMission,
    #[error("mission map")]
    Map(#[from] MapFileError),
    #[error(transparent)]
    Mission(#[from] MissionError),
}

/// The planner a mission scenario runs, built the same way in every driver.
///
/// # Errors
/// The map file's or the planner's error.
pub fn mission_planner(
    s: &Scenario,
    m: &Mission,
    start: [f64; 2],
) -> Result<MissionPlanner, PlannerMachineError> {
    let defaults = FceGoalParams::default();
    let params = MissionParams {
        planner: FceGoalParams {
            fce: FceParams {
                centring: if m.centred {
                    Centring::MeanCentred
                } else {
                    Centring::Uncentred
                },
                ..defaults.fce
            },
            goal_bias: m.goal_bias,
            goal_radius_m: m.goal_radius_m,
            ..defaults
        },
        laser: m.laser(),
        goal: Point2::new(m.goal[0], m.goal[1]),
        speed_m_s: m.speed_m_s,
        scan_period_s: m.scan_period_ticks(s.rate_hz) as f64 / s.rate_hz,
        clearance_m: m.clearance_m,
    };
    Ok(MissionPlanner::new(
        m.load_map()?,
        Point2::new(start[0], start[1]),
        params,
    )?)
}

/// What a frame leads to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlannerStep {
    /// Publish this waypoint and wake the world with Waypoint.
    Answer(WaypointMsg),
    /// The world ended the run: exit.
    Stop,
    /// Nothing to answer (a frame before a replacement's RESYNC).
    Ignore,
}

pub struct PlannerMachine {
    scenario: Scenario,
    mission: Mission,
    /// `None` for a replacement until its first RESYNC frame.
    planner: Option<MissionPlanner>,
    synced: bool,
    pid: u32,
    start: [f64; 2],
    frames: u64,
}

impl PlannerMachine {
    /// # Errors
    /// [`PlannerMachineError`]: no mission, or a map or planner that cannot be built.
    pub fn new(s: &Scenario, pid: u32, restarted: bool) -> Result<Self, PlannerMachineError> {
        let m = s.mission.clone().ok_or(PlannerMachineError::NoMission)?;
        let Reference::Planner { start } = s.reference else {
            return Err(PlannerMachineError::NoMission);
        };
        let planner = if restarted {
            None
        } else {
            Some(mission_planner(s, &m, start)?)
        };
        Ok(Self {
            scenario: s.clone(),
            mission: m,
            planner,
            synced: !restarted,
            pid,
            start,
            frames: 0,
        })
    }

    /// The Ready sentinel: the world starts tick 0 only once it has this.
    #[must_use]
    pub fn ready(&self) -> WaypointMsg {
        WaypointMsg {
            tick: u64::MAX,
            send_ns: 0,
            target: self.start,
            goal_reached: 0,
            refused_steps: 0,
            pid: self.pid,
            _reserved: 0,
        }
    }

    #[must_use]
    pub fn frames(&self) -> u64 {
        self.frames
    }

    #[must_use]
    pub fn refused_steps(&self) -> u64 {
        self.planner
            .as_ref()
            .map_or(0, MissionPlanner::refused_steps)
    }

    /// One frame in.
    ///
    /// # Errors
    /// A replacement whose planner cannot be built.
    pub fn frame(&mut self, f: &ScanMsg) -> Result<PlannerStep, PlannerMachineError> {
        if f.tick == u64::MAX {
            return Ok(PlannerStep::Stop);
        }
        let n = (f.beam_count as usize).min(f.ranges.len());
        let ranges = &f.ranges[..n];
        let pose = Pose2::new(f.pose[0], f.pose[1], f.pose[2]);
        if !self.synced && f.flags & SCAN_FLAG_RESYNC == 0 {
            // Sent before the world knew of this replacement: not ours to answer.
            return Ok(PlannerStep::Ignore);
        }
        self.synced = true;
        let sane = ranges.iter().all(|r| r.is_finite()) && f.pose.iter().all(|v| v.is_finite());
        if self.planner.is_none() && sane {
            self.planner = Some(mission_planner(&self.scenario, &self.mission, f.waypoint)?);
        }
        let Some(p) = self.planner.as_mut() else {
            return Ok(PlannerStep::Ignore);
        };
        let w = if sane {
            p.step(ranges, pose)
        } else {
            // A corrupt frame moves nothing: hold the last waypoint.
            Waypoint {
                target: p.waypoint(),
                refused: true,
                goal_reached: false,
            }
        };
        self.frames += 1;
        Ok(PlannerStep::Answer(WaypointMsg {
            tick: f.tick,
            send_ns: 0,
            target: [w.target.x, w.target.y],
            goal_reached: u32::from(w.goal_reached),
            refused_steps: p.refused_steps().min(u64::from(u32::MAX)) as u32,
            pid: self.pid,
            _reserved: 0,
        }))
    }
}
