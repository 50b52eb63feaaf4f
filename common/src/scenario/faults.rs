//! Scripted faults and the supervisor's restart policy, as every process runs them.
//!
//! Process faults (kill, stop, cont, restart) are carried out by the launcher when the world
//! asks for them at the start of their tick, before any sense sample of that tick is out, so
//! they land on the same tick every run. Link faults (drop, delay) act in the receiving
//! agent, seeded, so a lockstep run with them is bit-identical when rerun.

use serde::{Deserialize, Serialize};

/// What a `[[faults]]` entry does. The discriminants are the codes of
/// `FaultRequestMsg::kind` on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum FaultKind {
    /// SIGKILL.
    Kill = 0,
    /// SIGSTOP (frozen); with `duration_s`, continued after it.
    Stop = 1,
    /// SIGCONT.
    Cont = 2,
    /// SIGKILL, then a fresh process that rejoins after `duration_s` (default: the next tick).
    Restart = 3,
    /// The target agent loses each received neighbour message with `probability`.
    Drop = 4,
    /// The target agent receives each neighbour message `delay_ticks` late.
    Delay = 5,
    /// The link to the target host (`host:NAME`) is cut for `duration_s` (default: to the
    /// end): the world's bridge drops everything both ways from the fault's tick on.
    Partition = 6,
}

impl TryFrom<u32> for FaultKind {
    type Error = u32;

    fn try_from(v: u32) -> Result<Self, u32> {
        [
            Self::Kill,
            Self::Stop,
            Self::Cont,
            Self::Restart,
            Self::Drop,
            Self::Delay,
            Self::Partition,
        ]
        .into_iter()
        .find(|k| *k as u32 == v)
        .ok_or(v)
    }
}

impl FaultKind {
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Kill => "kill",
            Self::Stop => "stop",
            Self::Cont => "cont",
            Self::Restart => "restart",
            Self::Drop => "drop",
            Self::Delay => "delay",
            Self::Partition => "partition",
        }
    }

    /// Faults the launcher carries out on a process (the others act on messages).
    #[must_use]
    pub fn is_process_fault(self) -> bool {
        !matches!(self, Self::Drop | Self::Delay | Self::Partition)
    }
}

/// Which process a fault is aimed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaultTarget {
    Agent(u32),
    World,
    Planner,
    /// A host of `[[hosts]]`, by index (link faults).
    Host(u32),
}

impl FaultTarget {
    /// The agent's id, for an agent.
    #[must_use]
    pub fn agent_id(self) -> Option<u32> {
        match self {
            Self::Agent(id) => Some(id),
            _ => None,
        }
    }

    /// `agent:N`, `world` or `planner`.
    #[must_use]
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "world" => Some(Self::World),
            "planner" => Some(Self::Planner),
            _ => text
                .strip_prefix("agent:")
                .and_then(|n| n.parse().ok())
                .map(Self::Agent),
        }
    }
}

impl std::fmt::Display for FaultTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Agent(id) => write!(f, "agent:{id}"),
            Self::World => f.write_str("world"),
            Self::Planner => f.write_str("planner"),
            Self::Host(h) => write!(f, "host:{h}"),
        }
    }
}

/// A validated fault. A `stop` with a duration is stored as a `stop` and a `cont`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    /// The tick at whose start it happens: round(at_s · rate), at least 1.
    pub tick: u64,
    pub kind: FaultKind,
    pub target: FaultTarget,
    /// Restart: ticks until the new process rejoins (at least 1). Drop and delay: the length
    /// of the window (`None`: to the end).
    pub duration_ticks: Option<u64>,
    /// Drop: the chance each message is lost.
    pub probability: f64,
    /// Delay: ticks each message arrives late.
    pub delay_ticks: u64,
    /// A stopped world: wall time until the launcher continues it, ms. A delay of a host's
    /// link: how long each crossing batch is held, each way, ms.
    pub wall_ms: Option<u64>,
}

impl Fault {
    /// Whether a link fault is in force at `tick`.
    #[must_use]
    pub fn active_at(&self, tick: u64) -> bool {
        tick >= self.tick && self.duration_ticks.is_none_or(|d| tick < self.tick + d)
    }
}

/// `[supervisor] restart`: when the launcher restarts a child that ended early.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// A lost process stays lost (the default).
    #[default]
    Never,
    /// Restart a process that was killed by a signal or exited with an error.
    OnFailure,
    /// Restart a process whenever it ends before the run does.
    Always,
}

/// The validated `[supervisor]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Supervisor {
    pub restart: RestartPolicy,
    pub max_restarts: u32,
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
}

impl Default for Supervisor {
    fn default() -> Self {
        Self {
            restart: RestartPolicy::Never,
            max_restarts: 3,
            backoff_initial_ms: 100,
            backoff_max_ms: 2000,
        }
    }
}

impl Supervisor {
    /// Whether a child that ended with `failed` (signal or non-zero) after `restarts`
    /// restarts is started again.
    #[must_use]
    pub fn restarts(&self, failed: bool, restarts: u32) -> bool {
        restarts < self.max_restarts
            && match self.restart {
                RestartPolicy::Never => false,
                RestartPolicy::OnFailure => failed,
                RestartPolicy::Always => true,
            }
    }

    /// The wait before restart number `n` (0-based): doubling from the initial backoff, capped.
    #[must_use]
    pub fn backoff(&self, n: u32) -> std::time::Duration {
        let ms = self
            .backoff_initial_ms
            .saturating_mul(1u64 << n.min(32))
            .min(self.backoff_max_ms);
        std::time::Duration::from_millis(ms)
    }
}

/// A uniform number in [0, 1) fixed by its inputs alone, so a link fault's decision for a
/// message does not depend on the order messages are read in (splitmix64 finaliser).
#[must_use]
pub fn link_draw(seed: u64, fault: usize, receiver: u32, sender: u32, tick: u64) -> f64 {
    let mut z = seed
        ^ (fault as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (u64::from(receiver) << 32 | u64::from(sender)).wrapping_mul(0xBF58_476D_1CE4_E5B9)
        ^ tick.wrapping_mul(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_and_print_back() {
        for t in ["agent:5", "world", "planner"] {
            assert_eq!(FaultTarget::parse(t).expect(t).to_string(), t);
        }
        assert_eq!(FaultTarget::parse("agent:x"), None);
        assert_eq!(FaultTarget::parse("agent 5"), None);
    }

    #[test]
    fn backoff_doubles_up_to_the_cap() {
        let s = Supervisor {
            backoff_initial_ms: 100,
            backoff_max_ms: 500,
            ..Supervisor::default()
        };
        let ms: Vec<u128> = (0..5).map(|n| s.backoff(n).as_millis()).collect();
        assert_eq!(ms, [100, 200, 400, 500, 500]);
        assert_eq!(s.backoff(200).as_millis(), 500, "no overflow");
    }

    #[test]
    fn policies_decide_restarts() {
        let mut s = Supervisor::default();
        assert!(!s.restarts(true, 0));
        s.restart = RestartPolicy::OnFailure;
        assert!(s.restarts(true, 0) && !s.restarts(false, 0));
        assert!(!s.restarts(true, s.max_restarts), "the limit holds");
        s.restart = RestartPolicy::Always;
        assert!(s.restarts(false, 0));
    }

    #[test]
    fn link_draws_are_uniform_and_fixed_by_their_inputs() {
        let draws: Vec<f64> = (0..20_000).map(|t| link_draw(7, 0, 1, 2, t)).collect();
        assert!(draws.iter().all(|d| (0.0..1.0).contains(d)));
        let below = draws.iter().filter(|d| **d < 0.3).count() as f64 / draws.len() as f64;
        assert!((below - 0.3).abs() < 0.02, "{below}");
        assert_eq!(link_draw(7, 0, 1, 2, 5), draws[5]);
        assert_ne!(link_draw(8, 0, 1, 2, 5), draws[5]);
    }

    #[test]
    fn windows_end_where_they_say() {
        let f = Fault {
            tick: 10,
            kind: FaultKind::Drop,
            target: FaultTarget::Agent(1),
            duration_ticks: Some(5),
            probability: 1.0,
            delay_ticks: 0,
            wall_ms: None,
        };
        let active: Vec<u64> = (0..20).filter(|&t| f.active_at(t)).collect();
        assert_eq!(active, [10, 11, 12, 13, 14]);
    }
}
