//! The payloads that cross process boundaries: `#[repr(C)]`, fixed size, zero-copy.
//! Every one carries the tick it belongs to and its sender.

use iceoryx2::prelude::ZeroCopySend;

/// [`SenseMsg::flags`]: the run is over; the agent exits after reading this.
pub const SENSE_FLAG_STOP: u32 = 1;
/// The world has taken this agent out of the flock (it was frozen or lost); a process that
/// reads this asks to rejoin.
pub const SENSE_FLAG_REMOVED: u32 = 2;
/// The first tick of an agent that (re)joins: it starts its law afresh from this state.
pub const SENSE_FLAG_WELCOME: u32 = 4;

/// Words of the removed-agents bitmask: one bit per agent index, up to 1024 agents.
pub const REMOVED_WORDS: usize = 16;

/// World → agent i: the vehicle's sensed state at tick k.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::SenseMsg")]
#[repr(C)]
pub struct SenseMsg {
    pub tick: u64,
    /// CLOCK_MONOTONIC at send, ns.
    pub send_ns: u64,
    pub agent_id: u32,
    pub flags: u32,
    /// `[x, y, θ, vx, vy, ω]`, SI.
    pub state: [f64; 6],
    /// Agents (by index) the world has removed; neighbours drop their edges from this tick.
    pub removed: [u64; REMOVED_WORDS],
    /// With [`SENSE_FLAG_WELCOME`] on a mission: the reference tracker's state
    /// (`ReferenceTracker::to_array`), so the newcomer runs the same reference.
    pub reference: [f64; 6],
}

/// Whether agent index `i` is set in a removed-agents bitmask.
#[must_use]
pub fn is_removed(mask: &[u64; REMOVED_WORDS], i: usize) -> bool {
    mask.get(i / 64).is_some_and(|w| w & (1 << (i % 64)) != 0)
}

/// Agent i → its neighbours: (z̃1, ż̃1, z̃2) from its own tick-k state (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::NeighbourMsg")]
#[repr(C)]
pub struct NeighbourMsg {
    pub tick: u64,
    pub send_ns: u64,
    pub sender_id: u32,
    pub _reserved: u32,
    pub position_error: [f64; 2],
    pub velocity_error: [f64; 2],
    pub virtual_velocity_error: [f64; 2],
}

impl NeighbourMsg {
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn is_finite(&self) -> bool {
        self.position_error
            .iter()
            .chain(&self.velocity_error)
            .chain(&self.virtual_velocity_error)
            .all(|v| v.is_finite())
    }
}

/// Agent's verdict on its own tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandStatus {
    Ok = 0,
    /// The law produced a non-finite value: the run must stop as diverged.
    Diverged = 1,
    /// The agent could not assemble its inputs (protocol error); see its log.
    Failed = 2,
}

impl CommandStatus {
    #[must_use]
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Ok),
            1 => Some(Self::Diverged),
            2 => Some(Self::Failed),
            _ => None,
        }
    }
}

/// Agent i → world: the inputs for tick k, held over [t_k, t_k+1).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::CommandMsg")]
#[repr(C)]
pub struct CommandMsg {
    pub tick: u64,
    pub send_ns: u64,
    pub agent_id: u32,
    /// A [`CommandStatus`] as `u32`.
    pub status: u32,
    /// The sender's process id (the world watches it for liveness).
    pub pid: u32,
    pub _reserved: u32,
    /// u1, m/s².
    pub thrust: f64,
    /// u2, rad/s².
    pub moment: f64,
}

/// World → launcher, a few times a second: how far the run is. The launcher needs the
/// phase to tell a death during start-up (the run cannot start) from one during the run (the
/// world removes the agent), and keeps the last figures for a summary if the world is lost.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::StatusMsg")]
#[repr(C)]
pub struct StatusMsg {
    pub tick: u64,
    pub ticks_total: u64,
    pub sim_time_s: f64,
    /// A [`RunPhase`] as `u32`.
    pub phase: u32,
    /// Start-up: agents (and planner) that have reported ready, of `expected`.
    pub ready: u32,
    pub expected: u32,
    pub _reserved: u32,
    /// Formation error at `tick` (NaN before the first tick), m.
    pub formation_error_m: f64,
}

/// Where a run is, as the world reports it to the launcher. Phases only move forward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u32)]
pub enum RunPhase {
    /// Waiting for every agent (and the planner) to report ready.
    StartingUp = 0,
    /// Every process is ready and tick 0 has begun.
    Ticking = 1,
    /// The tick loop is over; the world is writing its report.
    Finished = 2,
}

impl TryFrom<u32> for RunPhase {
    type Error = u32;

    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            0 => Ok(Self::StartingUp),
            1 => Ok(Self::Ticking),
            2 => Ok(Self::Finished),
            other => Err(other),
        }
    }
}

/// CLOCK_MONOTONIC now, ns: comparable across the processes of one host.
#[must_use]
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// `clock` now, ns; one of the clocks Linux always has.
pub(crate) fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; the callers pass clocks that
    // exist on every Linux (CLOCK_MONOTONIC, CLOCK_THREAD_CPUTIME_ID).
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The first frame after a replacement planner said Ready: it plans from this frame on and
/// ignores any earlier one it may have caught.
pub const SCAN_FLAG_RESYNC: u32 = 1;

/// The most beams a scan frame carries (0.25° over 180°).
pub const MAX_BEAMS: usize = 721;

/// World → planner: one laser frame from the flock's centroid (SPEC §3).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("vtolflock::ScanMsg")]
#[repr(C)]
pub struct ScanMsg {
    pub tick: u64,
    pub send_ns: u64,
    /// Simulation time of the frame, s.
    pub time_s: f64,
    /// Laser pose: `[x, y, heading]`, m and rad.
    pub pose: [f64; 3],
    /// The waypoint the flock's reference is flying to, m: a replacement planner resumes
    /// planning from it (it was checked for clearance when it was planned).
    pub waypoint: [f64; 2],
    pub beam_count: u32,
    /// [`SCAN_FLAG_RESYNC`] or 0.
    pub flags: u32,
    /// Ranges, m; the first `beam_count` are valid; no return reads the maximum range.
    pub ranges: [f32; MAX_BEAMS],
}

/// Agents a [`SnapshotMsg`] carries at most (the first ones in id order).
pub const SNAPSHOT_AGENTS: usize = 256;
/// Fault events a [`SnapshotMsg`] carries: the newest ones.
pub const SNAPSHOT_EVENTS: usize = 8;
/// [`SnapshotMsg::event_agent`] of a planner event.
pub const SNAPSHOT_PLANNER: u32 = u32::MAX;
/// [`SnapshotMsg::flags`]: the scenario tracks a reference (`reference` is valid).
pub const SNAPSHOT_FLAG_REFERENCE: u32 = 1;
/// [`SnapshotMsg::flags`]: a waypoint has been received (`waypoint` is valid).
pub const SNAPSHOT_FLAG_WAYPOINT: u32 = 2;
/// [`SnapshotMsg::flags`]: a laser frame has been cast (`scan_*` are valid).
pub const SNAPSHOT_FLAG_SCAN: u32 = 4;

/// World → viewers (`vtolflock view`, `ps`, `echo`): where the run is, a few times a second of
/// wall time. Read only by tools; nothing of the run waits for it.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("vtolflock::SnapshotMsg")]
#[repr(C)]
pub struct SnapshotMsg {
    pub tick: u64,
    pub ticks_total: u64,
    pub send_ns: u64,
    pub sim_time_s: f64,
    /// Simulated seconds per wall second of the tick loop so far.
    pub real_time_factor: f64,
    /// The last tick's wall time from its first sense sample to its last command, µs.
    pub tick_latency_us: f64,
    pub formation_error_m: f64,
    /// NaN without a reference.
    pub centroid_error_m: f64,
    pub velocity_disagreement_m_s: f64,
    /// r_d, m.
    pub reference: [f64; 2],
    /// The planner's newest waypoint, m.
    pub waypoint: [f64; 2],
    /// The newest laser frame's pose `[x, y, heading]`, m and rad, and field of view, rad.
    pub scan_pose: [f64; 3],
    pub scan_fov_rad: f64,
    /// A [`RunPhase`] as `u32`.
    pub phase: u32,
    /// `SNAPSHOT_FLAG_*`.
    pub flags: u32,
    /// Agents in the scenario (`ids`, `alive` and `pose` hold the first
    /// min(agents, [`SNAPSHOT_AGENTS`])).
    pub agents: u32,
    pub beam_count: u32,
    /// Events logged so far; the newest min(events, [`SNAPSHOT_EVENTS`]) are in `event_*`,
    /// event e at slot e % [`SNAPSHOT_EVENTS`].
    pub events: u32,
    pub pid: u32,
    pub event_tick: [u64; SNAPSHOT_EVENTS],
    /// Agent id, or [`SNAPSHOT_PLANNER`].
    pub event_agent: [u32; SNAPSHOT_EVENTS],
    /// 0 died, 1 frozen, 2 restarted, 3 rejoined.
    pub event_cause: [u32; SNAPSHOT_EVENTS],
    pub ids: [u32; SNAPSHOT_AGENTS],
    /// One bit per agent index: in the flock.
    pub alive: [u64; SNAPSHOT_AGENTS / 64],
    /// `[x, y, θ]` per agent, m and rad.
    pub pose: [[f64; 3]; SNAPSHOT_AGENTS],
    /// The newest laser frame's first `beam_count` ranges, m.
    pub ranges: [f32; MAX_BEAMS],
}

impl SnapshotMsg {
    /// All zeros: no agents, no events.
    #[must_use]
    pub fn empty() -> Self {
        Self {
            tick: 0,
            ticks_total: 0,
            send_ns: 0,
            sim_time_s: 0.0,
            real_time_factor: f64::NAN,
            tick_latency_us: f64::NAN,
            formation_error_m: f64::NAN,
            centroid_error_m: f64::NAN,
            velocity_disagreement_m_s: f64::NAN,
            reference: [0.0; 2],
            waypoint: [0.0; 2],
            scan_pose: [0.0; 3],
            scan_fov_rad: 0.0,
            phase: 0,
            flags: 0,
            agents: 0,
            beam_count: 0,
            events: 0,
            pid: 0,
            event_tick: [0; SNAPSHOT_EVENTS],
            event_agent: [0; SNAPSHOT_EVENTS],
            event_cause: [0; SNAPSHOT_EVENTS],
            ids: [0; SNAPSHOT_AGENTS],
            alive: [0; SNAPSHOT_AGENTS / 64],
            pose: [[0.0; 3]; SNAPSHOT_AGENTS],
            ranges: [0.0; MAX_BEAMS],
        }
    }

    /// Whether agent index `i` is in the flock.
    #[must_use]
    pub fn is_alive(&self, i: usize) -> bool {
        i < SNAPSHOT_AGENTS && self.alive[i / 64] & (1 << (i % 64)) != 0
    }
}

/// Planner → agents and world: the waypoint the reference follows from tick `tick` on.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::WaypointMsg")]
#[repr(C)]
pub struct WaypointMsg {
    pub tick: u64,
    pub send_ns: u64,
    /// Waypoint, m.
    pub target: [f64; 2],
    /// 1 once the planner considers the goal reached.
    pub goal_reached: u32,
    /// Planner frames so far whose seek direction was refused (the planner turned instead;
    /// see `planner::fce_goal`).
    pub refused_steps: u32,
    /// The planner's process id (the world watches it for liveness).
    pub pid: u32,
    pub _reserved: u32,
}

/// [`FaultRequestMsg::target`] on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FaultTargetCode {
    /// The agent named by `agent_id`.
    Agent = 0,
    World = 1,
    Planner = 2,
}

impl TryFrom<u32> for FaultTargetCode {
    type Error = u32;

    fn try_from(v: u32) -> Result<Self, u32> {
        match v {
            0 => Ok(Self::Agent),
            1 => Ok(Self::World),
            2 => Ok(Self::Planner),
            other => Err(other),
        }
    }
}

/// World → launcher: carry out a process fault now (the world waits for `FaultDone`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("vtolflock::FaultRequestMsg")]
#[repr(C)]
pub struct FaultRequestMsg {
    /// Numbers the requests of a run, from 1; the launcher acknowledges the latest.
    pub seq: u64,
    pub tick: u64,
    /// A [`FaultCode`]: `kill`, `stop`, `cont`, `restart` as 0..=3.
    pub kind: u32,
    /// A [`TargetCode`]: 0 an agent (`agent_id`), 1 the world, 2 the planner.
    pub target: u32,
    pub agent_id: u32,
    pub _reserved: u32,
    /// A stopped world: continue it after this long, ms (0: not at all).
    pub wall_ms: u64,
}

impl FaultRequestMsg {
    /// What the request asks for: the fault's kind and target, or the code this build does
    /// not know.
    ///
    /// # Errors
    /// The unknown kind or target code.
    pub fn decode(
        &self,
    ) -> Result<(crate::scenario::FaultKind, crate::scenario::FaultTarget), u32> {
        use crate::scenario::{FaultKind, FaultTarget};
        let kind = FaultKind::try_from(self.kind)?;
        let target = match FaultTargetCode::try_from(self.target)? {
            FaultTargetCode::Agent => FaultTarget::Agent(self.agent_id),
            FaultTargetCode::World => FaultTarget::World,
            FaultTargetCode::Planner => FaultTarget::Planner,
        };
        Ok((kind, target))
    }
}

/// `bench lockstep`'s bare skeleton: the world's sample to an agent and the agent's answer,
/// 64 bytes like a small sense sample. No law reads it; it only has to cross.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vtolflock::SkeletonMsg")]
#[repr(C)]
pub struct SkeletonMsg {
    /// The tick; [`SKELETON_READY`] in an agent's first answer.
    pub tick: u64,
    pub agent_id: u32,
    /// [`SKELETON_FLAG_STOP`] ends the agent.
    pub flags: u32,
    pub state: [f64; 6],
}

/// [`SkeletonMsg::tick`] of an agent's first answer: its ports are up.
pub const SKELETON_READY: u64 = u64::MAX;
/// [`SkeletonMsg::flags`]: the run is over.
pub const SKELETON_FLAG_STOP: u32 = 1;
