//! What crosses hosts (issue 11): the bridge's frames, their postcard encoding and the Zenoh
//! keys they travel on. Like [`crate::services`] for iceoryx2, this is the only place that
//! names a Zenoh key.
//!
//! Each bridge sends everything for one far host as a [`Batch`] on the key
//! `vtf/<run>/<to>/<from>` (host names), one `put` per batch: one key per direction of a
//! link, so that the order in which frames were read on one host is the order in which they
//! are published on the other. The tick protocol needs that order: a neighbour's tick k−1
//! terms must be in the far agent's subscriber before the sense sample of tick k that makes it
//! run (`docs/architecture.md`, "Across hosts").
//!
//! The payloads mirror the `#[repr(C)]` messages field by field (postcard, no padding, no
//! layout assumption between builds); send stamps stay the sender's CLOCK_MONOTONIC.

use crate::messages::{CommandMsg, NeighbourMsg, REMOVED_WORDS, SenseMsg, WaypointMsg};
use serde::{Deserialize, Serialize};

/// Bumped whenever a frame changes; a bridge refuses batches of another version.
pub const WIRE_VERSION: u32 = 1;

/// The key a bridge of host `from` publishes its batches for host `to` on.
#[must_use]
pub fn link_key(run: &str, to: &str, from: &str) -> String {
    format!("vtf/{run}/{to}/{from}")
}

/// The key expression host `to` subscribes to: batches from every other host.
#[must_use]
pub fn inbox_key(run: &str, to: &str) -> String {
    format!("vtf/{run}/{to}/*")
}

/// The run's Zenoh scope: both launchers derive it from the same scenario (and flags), so
/// two runs of different scenarios never read each other, and a host started with other
/// flags is never heard (its bridge then reports the far host unreachable).
#[must_use]
pub fn run_scope(scenario_bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in scenario_bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// One bridge → another: frames in the order they were read, and how the sender is doing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Batch {
    pub version: u32,
    /// The sending host's index in the scenario's `[[hosts]]`.
    pub from: u32,
    /// Numbers the batches of one sender from 0, so a gap (never on TCP) is seen.
    pub seq: u64,
    /// The sender's CLOCK_MONOTONIC when it published the batch, ns.
    pub sent_ns: u64,
    pub frames: Vec<Frame>,
}

/// One thing that crosses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Frame {
    /// The world's host → an agent's host: tick k's sense sample (STOP, REMOVED and WELCOME
    /// flags and the removed-agents bitmask included: membership rides on it).
    Sense(Sense),
    /// World's host → agent's host: wake agent `agent_id` with this many `Tick`s.
    Tick { agent_id: u32, count: u64 },
    /// An agent on the sender's host → its neighbours on the receiver's host.
    Neighbour(Neighbour),
    /// An agent on the sender's host → the world (Ready sentinels too).
    Command(Command),
    /// Agents' host → world's host: these `world/wake` signals (event id, count).
    WorldSignal { id: u32, count: u64 },
    /// The planner (on the world's host) → the agents.
    Waypoint(Waypoint),
    /// Nothing else to say: I am alive (sent every heartbeat period).
    Heartbeat,
    /// The world's host: the world has ended; the far bridges stop once their agents have
    /// read everything before this.
    WorldEnded,
}

/// [`SenseMsg`] on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sense {
    pub tick: u64,
    pub send_ns: u64,
    pub agent_id: u32,
    pub flags: u32,
    pub state: [f64; 6],
    pub removed: [u64; REMOVED_WORDS],
    pub reference: [f64; 6],
}

impl From<&SenseMsg> for Sense {
    fn from(m: &SenseMsg) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            agent_id: m.agent_id,
            flags: m.flags,
            state: m.state,
            removed: m.removed,
            reference: m.reference,
        }
    }
}

impl From<&Sense> for SenseMsg {
    fn from(m: &Sense) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            agent_id: m.agent_id,
            flags: m.flags,
            state: m.state,
            removed: m.removed,
            reference: m.reference,
        }
    }
}

/// [`NeighbourMsg`] on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Neighbour {
    pub tick: u64,
    pub send_ns: u64,
    pub sender_id: u32,
    pub position_error: [f64; 2],
    pub velocity_error: [f64; 2],
    pub virtual_velocity_error: [f64; 2],
}

impl From<&NeighbourMsg> for Neighbour {
    fn from(m: &NeighbourMsg) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            sender_id: m.sender_id,
            position_error: m.position_error,
            velocity_error: m.velocity_error,
            virtual_velocity_error: m.virtual_velocity_error,
        }
    }
}

impl From<&Neighbour> for NeighbourMsg {
    fn from(m: &Neighbour) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            sender_id: m.sender_id,
            _reserved: 0,
            position_error: m.position_error,
            velocity_error: m.velocity_error,
            virtual_velocity_error: m.virtual_velocity_error,
        }
    }
}

/// [`CommandMsg`] on the wire. The pid is the agent's on its own host: the receiving bridge
/// puts its own in its place, so the world watches the bridge (the link) for liveness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    pub tick: u64,
    pub send_ns: u64,
    pub agent_id: u32,
    pub status: u32,
    pub pid: u32,
    pub thrust: f64,
    pub moment: f64,
}

impl From<&CommandMsg> for Command {
    fn from(m: &CommandMsg) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            agent_id: m.agent_id,
            status: m.status,
            pid: m.pid,
            thrust: m.thrust,
            moment: m.moment,
        }
    }
}

impl Command {
    /// The local message, with `pid` as the sender's.
    #[must_use]
    pub fn to_msg(&self, pid: u32) -> CommandMsg {
        CommandMsg {
            tick: self.tick,
            send_ns: self.send_ns,
            agent_id: self.agent_id,
            status: self.status,
            pid,
            _reserved: 0,
            thrust: self.thrust,
            moment: self.moment,
        }
    }
}

/// [`WaypointMsg`] on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Waypoint {
    pub tick: u64,
    pub send_ns: u64,
    pub target: [f64; 2],
    pub goal_reached: u32,
    pub refused_steps: u32,
    pub pid: u32,
}

impl From<&WaypointMsg> for Waypoint {
    fn from(m: &WaypointMsg) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            target: m.target,
            goal_reached: m.goal_reached,
            refused_steps: m.refused_steps,
            pid: m.pid,
        }
    }
}

impl From<&Waypoint> for WaypointMsg {
    fn from(m: &Waypoint) -> Self {
        Self {
            tick: m.tick,
            send_ns: m.send_ns,
            target: m.target,
            goal_reached: m.goal_reached,
            refused_steps: m.refused_steps,
            pid: m.pid,
            _reserved: 0,
        }
    }
}

/// Why a batch was refused.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("a batch that is not postcard of this build: {0}")]
    Decode(#[from] postcard::Error),
    #[error("a batch of wire version {got} (this build speaks {WIRE_VERSION})")]
    Version { got: u32 },
}

impl Batch {
    /// postcard bytes.
    ///
    /// # Errors
    /// Only if serialisation itself fails (it does not for these types).
    pub fn to_bytes(&self) -> Result<Vec<u8>, postcard::Error> {
        postcard::to_allocvec(self)
    }

    /// # Errors
    /// [`WireError`] for bytes of another build or version.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, WireError> {
        let b: Self = postcard::from_bytes(bytes)?;
        if b.version != WIRE_VERSION {
            return Err(WireError::Version { got: b.version });
        }
        Ok(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_comes_back_bit_for_bit() {
        let sense = SenseMsg {
            tick: 7,
            send_ns: 11,
            agent_id: 4,
            flags: crate::messages::SENSE_FLAG_REMOVED,
            state: [1.0, -2.5, 0.1, f64::MIN_POSITIVE, 3.0, -0.0],
            removed: [5; REMOVED_WORDS],
            reference: [0.5; 6],
        };
        let n = NeighbourMsg {
            tick: 6,
            send_ns: 12,
            sender_id: 2,
            _reserved: 0,
            position_error: [0.1, 0.2],
            velocity_error: [0.3, 0.4],
            virtual_velocity_error: [1e-300, -7.0],
        };
        let b = Batch {
            version: WIRE_VERSION,
            from: 1,
            seq: 3,
            sent_ns: 99,
            frames: vec![Frame::Neighbour((&n).into()), Frame::Sense((&sense).into())],
        };
        let back = Batch::from_bytes(&b.to_bytes().unwrap()).unwrap();
        assert_eq!(back, b);
        let (Frame::Neighbour(n2), Frame::Sense(s2)) = (&back.frames[0], &back.frames[1]) else {
            panic!("{back:?}")
        };
        assert_eq!(NeighbourMsg::from(n2), n);
        assert_eq!(SenseMsg::from(s2), sense);
    }

    #[test]
    fn a_batch_of_another_version_is_refused() {
        let b = Batch {
            version: WIRE_VERSION + 1,
            from: 0,
            seq: 0,
            sent_ns: 0,
            frames: vec![Frame::Heartbeat],
        };
        assert!(matches!(
            Batch::from_bytes(&b.to_bytes().unwrap()),
            Err(WireError::Version { .. })
        ));
    }

    #[test]
    fn keys_are_scoped_by_run_and_direction() {
        assert_eq!(link_key("ab12", "b", "a"), "vtf/ab12/b/a");
        assert_eq!(inbox_key("ab12", "b"), "vtf/ab12/b/*");
        assert_ne!(run_scope(b"x"), run_scope(b"y"));
    }
}
