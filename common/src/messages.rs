//! The payloads that cross process boundaries: `#[repr(C)]`, fixed size, zero-copy.
//! Every one carries the tick it belongs to and its sender.

use crate::scenario::{FaultKind, FaultTarget};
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
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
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
    /// Planner steps refused so far (no free direction).
    pub refused_steps: u32,
    /// The planner's process id (the world watches it for liveness).
    pub pid: u32,
    pub _reserved: u32,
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
    /// Request number `seq`, at `tick`: do `kind` to `target`.
    #[must_use]
    pub fn new(seq: u64, tick: u64, kind: FaultCode, target: FaultTarget, wall_ms: u64) -> Self {
        Self {
            seq,
            tick,
            kind: kind.into(),
            target: TargetCode::of(target).into(),
            agent_id: target.agent_id().unwrap_or(0),
            _reserved: 0,
            wall_ms,
        }
    }

    /// What to do, decoded.
    ///
    /// # Errors
    /// [`UnknownCode`] for a code this build does not know (a sender of another build).
    pub fn fault_code(&self) -> Result<FaultCode, UnknownCode> {
        FaultCode::try_from(self.kind)
    }

    /// To whom, decoded (with `agent_id` for an agent).
    ///
    /// # Errors
    /// [`UnknownCode`] for a target code this build does not know.
    pub fn fault_target(&self) -> Result<FaultTarget, UnknownCode> {
        Ok(match TargetCode::try_from(self.target)? {
            TargetCode::Agent => FaultTarget::Agent(self.agent_id),
            TargetCode::World => FaultTarget::World,
            TargetCode::Planner => FaultTarget::Planner,
        })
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

/// A wire code that no variant of this build has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {field} code {value}")]
pub struct UnknownCode {
    /// The field: `fault kind` or `fault target`.
    pub field: &'static str,
    pub value: u32,
}

/// [`FaultRequestMsg::kind`]: the process faults, as the launcher carries them out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum FaultCode {
    /// SIGKILL.
    Kill = 0,
    /// SIGSTOP.
    Stop = 1,
    /// SIGCONT.
    Cont = 2,
    /// SIGKILL, then a fresh process.
    Restart = 3,
}

impl FaultCode {
    pub const ALL: [Self; 4] = [Self::Kill, Self::Stop, Self::Cont, Self::Restart];

    /// The scenario's name of the fault.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        FaultKind::from(self).as_str()
    }
}

impl From<FaultCode> for u32 {
    fn from(c: FaultCode) -> Self {
        c as u32
    }
}

impl TryFrom<u32> for FaultCode {
    type Error = UnknownCode;

    fn try_from(value: u32) -> Result<Self, Self::Error> {
        Self::ALL
            .into_iter()
            .find(|c| *c as u32 == value)
            .ok_or(UnknownCode {
                field: "fault kind",
                value,
            })
    }
}

impl From<FaultCode> for FaultKind {
    fn from(c: FaultCode) -> Self {
        match c {
            FaultCode::Kill => Self::Kill,
            FaultCode::Stop => Self::Stop,
            FaultCode::Cont => Self::Cont,
            FaultCode::Restart => Self::Restart,
        }
    }
}

/// Only process faults have a wire code; a link fault (`drop`, `delay`) is the error.
impl TryFrom<FaultKind> for FaultCode {
    type Error = FaultKind;

    fn try_from(k: FaultKind) -> Result<Self, Self::Error> {
        match k {
            FaultKind::Kill => Ok(Self::Kill),
            FaultKind::Stop => Ok(Self::Stop),
            FaultKind::Cont => Ok(Self::Cont),
            FaultKind::Restart => Ok(Self::Restart),
            FaultKind::Drop | FaultKind::Delay => Err(k),
        }
    }
}

/// [`FaultRequestMsg::target`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum TargetCode {
    /// The agent in [`FaultRequestMsg::agent_id`].
    Agent = 0,
    World = 1,
    Planner = 2,
}

impl TargetCode {
    pub const ALL: [Self; 3] = [Self::Agent, Self::World, Self::Planner];

    #[must_use]
    pub fn of(target: FaultTarget) -> Self {
        match target {
            FaultTarget::Agent(_) => Self::Agent,
            FaultTarget::World => Self::World,
            FaultTarget::Planner => Self::Planner,
        }
    }
}

impl From<TargetCode> for u32 {
    fn from(c: TargetCode) -> Self {
        c as u32
    }
}

impl TryFrom<u32> for TargetCode {
    type Error = UnknownCode;

    fn try_from(value: u32) -> Result<Self, Self::Error> {
        Self::ALL
            .into_iter()
            .find(|c| *c as u32 == value)
            .ok_or(UnknownCode {
                field: "fault target",
                value,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The codes are wire format: their values must not move.
    #[test]
    fn fault_codes_are_fixed_and_round_trip() {
        let codes: Vec<u32> = FaultCode::ALL.iter().map(|&c| c.into()).collect();
        assert_eq!(codes, [0, 1, 2, 3]);
        let targets: Vec<u32> = TargetCode::ALL.iter().map(|&c| c.into()).collect();
        assert_eq!(targets, [0, 1, 2]);
        for c in FaultCode::ALL {
            assert_eq!(FaultCode::try_from(u32::from(c)), Ok(c));
            assert_eq!(FaultCode::try_from(FaultKind::from(c)), Ok(c));
        }
        assert_eq!(
            FaultCode::try_from(4),
            Err(UnknownCode {
                field: "fault kind",
                value: 4
            })
        );
        assert_eq!(FaultCode::try_from(FaultKind::Drop), Err(FaultKind::Drop));
        assert!(TargetCode::try_from(3).is_err());
        for target in [
            FaultTarget::Agent(7),
            FaultTarget::World,
            FaultTarget::Planner,
        ] {
            let m = FaultRequestMsg::new(1, 2, FaultCode::Restart, target, 0);
            assert_eq!(m.fault_target(), Ok(target));
            assert_eq!(m.fault_code(), Ok(FaultCode::Restart));
        }
        let bad = FaultRequestMsg {
            kind: 9,
            ..FaultRequestMsg::new(1, 2, FaultCode::Kill, FaultTarget::World, 0)
        };
        assert_eq!(
            bad.fault_code().map_err(|e| e.to_string()),
            Err("unknown fault kind code 9".into())
        );
    }
}
