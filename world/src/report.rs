//! What a run hands back: outcome, metrics, final states and the series for the figures.

use crate::metrics::MetricsSummary;
use serde::{Deserialize, Serialize};
use vtolflock_common::vehicle::VehicleState;

/// Why a run was stopped as diverged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DivergenceCause {
    NonFiniteState,
    NonFiniteCommand,
    OutOfBounds { distance_m: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Divergence {
    pub tick: u64,
    pub at_s: f64,
    pub agent_id: u32,
    pub cause: DivergenceCause,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "diverged at t = {:.3} s (tick {}): agent {} ",
            self.at_s, self.tick, self.agent_id
        )?;
        match self.cause {
            DivergenceCause::NonFiniteState => write!(f, "reached a non-finite state"),
            DivergenceCause::NonFiniteCommand => write!(f, "computed a non-finite command"),
            DivergenceCause::OutOfBounds { distance_m } => {
                write!(
                    f,
                    "is {distance_m:.3e} m from the reference, beyond divergence_radius_m"
                )
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    Completed,
    Diverged(Divergence),
    /// Stopped early on request (Ctrl-C), at the tick reached.
    Interrupted,
    /// The run could not go on (a process died during start-up, the world died): the
    /// launcher's account of what happened. Only the launcher produces it.
    Failed(String),
}

impl Outcome {
    /// The summary's name of the outcome.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Diverged(_) => "diverged",
            Self::Interrupted => "interrupted",
            Self::Failed(_) => "failed",
        }
    }
}

/// Decimated history for the figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Series {
    pub ids: Vec<u32>,
    pub times: Vec<f64>,
    /// Per sample, per agent: `[x, y, vx, vy, θ]` (θ unwrapped, rad).
    pub agents: Vec<Vec<[f64; 5]>>,
    /// Per sample: the reference centroid r_d, if tracking.
    pub reference: Vec<Option<[f64; 2]>>,
    pub formation_error: Vec<f64>,
}

impl Series {
    #[must_use]
    pub fn new(ids: Vec<u32>, capacity: usize) -> Self {
        Self {
            ids,
            times: Vec::with_capacity(capacity),
            agents: Vec::with_capacity(capacity),
            reference: Vec::with_capacity(capacity),
            formation_error: Vec::with_capacity(capacity),
        }
    }

    pub fn push(
        &mut self,
        t: f64,
        states: &[VehicleState],
        reference: Option<[f64; 2]>,
        formation_error: f64,
    ) {
        self.times.push(t);
        self.agents.push(
            states
                .iter()
                .map(|s| [s.x, s.y, s.vx, s.vy, s.theta])
                .collect(),
        );
        self.reference.push(reference);
        self.formation_error.push(formation_error);
    }
}

/// Latency of each hop of the tick, µs percentiles; `None` where nothing was recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct LatencyReport {
    /// World → agent sense sample.
    pub sense: Option<vtolflock_common::latency::HopStats>,
    /// Agent → neighbour error terms.
    pub neighbour: Option<vtolflock_common::latency::HopStats>,
    /// Agent → world command.
    pub command: Option<vtolflock_common::latency::HopStats>,
    /// The whole tick: the world's first sense publish to the last command received.
    pub tick: Option<vtolflock_common::latency::HopStats>,
    /// Over several hosts: one bridge to the other, one way (from the world host's bridge;
    /// meaningful where the hosts share a clock). Null on one host.
    #[serde(default)]
    pub network: Option<vtolflock_common::latency::HopStats>,
}

/// Real-time mode: commands that missed their tick's deadline, and the world's own overruns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealtimeReport {
    /// Per agent (scenario order): ticks whose command was not in by the deadline.
    pub misses: Vec<u64>,
    /// Ticks the world started later than one period after their deadline.
    pub overruns: u64,
    /// Ticks run against the clock (after the warm-up).
    pub ticks: u64,
    /// Ticks collected as in lockstep before the clock started
    /// ([`crate::protocol::WARMUP_TICKS`]).
    #[serde(default)]
    pub warmup_ticks: u64,
}

/// Why an agent was removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultCause {
    /// Its process was gone.
    Died,
    /// Alive but silent past the liveness deadline (SIGSTOP, a hang).
    Frozen,
    /// Taken out by a scripted restart (the world asked for it).
    Restarted,
    /// Came back: a restarted process, or a frozen one that was continued.
    Rejoined,
}

impl FaultCause {
    /// The summary's name of the cause (`died`, `frozen`, `restarted`, `rejoined`).
    /// The name the JSON summary uses: `died`, `frozen`, `restarted`, `rejoined`.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Died => "died",
            Self::Frozen => "frozen",
            Self::Restarted => "restarted",
            Self::Rejoined => "rejoined",
        }
    }
}

impl std::fmt::Display for FaultCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An agent lost, or taken back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultEvent {
    pub agent_id: u32,
    pub cause: FaultCause,
    /// The tick whose command never came; the agent is removed from it on.
    pub tick: u64,
    pub at_s: f64,
    /// Wall time from the start of that tick to the detection, ms (0 in-process).
    pub detection_ms: f64,
    /// Ticks from the fault to its detection (real time: the misses; 0 in lockstep, where
    /// the world waits at the tick).
    pub detection_ticks: u64,
    /// Ids of the agents still flying.
    pub survivors: Vec<u32>,
    /// Whether the survivors' graph is still connected, and its λ2.
    pub connected: bool,
    pub lambda2: f64,
}

impl FaultEvent {
    /// The event for agent `index` removed at `tick`, with the survivors' graph figures.
    #[must_use]
    pub fn new(
        s: &vtolflock_common::scenario::Scenario,
        alive: &[bool],
        index: usize,
        tick: u64,
        detection_ms: f64,
    ) -> Self {
        let keep: Vec<usize> = (0..alive.len()).filter(|&i| alive[i]).collect();
        let lambda2 = s.graph.algebraic_connectivity_of(&keep);
        Self {
            agent_id: s.agents[index].id,
            cause: FaultCause::Died,
            tick,
            at_s: vtolflock_common::math::tick_time(tick, s.rate_hz),
            detection_ms,
            detection_ticks: 0,
            survivors: keep.iter().map(|&i| s.agents[i].id).collect(),
            connected: keep.len() <= 1 || lambda2 > 1e-9,
            lambda2,
        }
    }
}

/// The planner lost or taken back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerEvent {
    pub cause: FaultCause,
    pub tick: u64,
    pub at_s: f64,
    pub detection_ms: f64,
}

/// Summed over every agent (and the world, for [`Self::samples_lost`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentCounters {
    /// Received payloads with a NaN or an infinity, dropped before they reached any state.
    pub dropped_non_finite: u64,
    /// Messages whose sender was not the neighbour the service belongs to.
    pub ignored_strangers: u64,
    /// Neighbour messages lost to a scripted `drop`.
    pub link_dropped: u64,
    /// Neighbour messages held back by a scripted `delay`.
    pub link_delayed: u64,
    /// Times an agent taken out while frozen asked to rejoin.
    pub rejoin_requests: u64,
    /// Lockstep agent ticks that ran on a neighbour's older values, its previous message
    /// refused or lost.
    pub stale_neighbour_ticks: u64,
    /// Sense records, neighbour terms and commands the sample table's readers lost: a ring
    /// that lapped a reader while it was stopped, or a record a writer died writing. The
    /// world's command readers count too; 0 on ports, whose overflow iceoryx2 does not count.
    pub samples_lost: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub ticks: u64,
    /// Wall time of the tick loop alone (start-up excluded), s; set by whoever drove it.
    pub tick_loop_wall_s: f64,
    pub sim_time_s: f64,
    pub outcome: Outcome,
    pub metrics: MetricsSummary,
    /// (id, state), ascending id.
    pub final_states: Vec<(u32, VehicleState)>,
    /// With a mission: goal, collisions, clearance, path length.
    pub mission: Option<crate::mission::MissionSummary>,
    /// Agents lost and taken back during the run, in order.
    pub faults: Vec<FaultEvent>,
    /// The planner lost and taken back, in order (missions only).
    pub planner_faults: Vec<PlannerEvent>,
    /// Commands the actuator limits clamped, per agent in id order.
    pub clamped_commands: Vec<u64>,
    /// Messages the agents refused or the link faults dropped (processes: from the agents'
    /// exit files; in-process: from the cores).
    pub counters: Option<AgentCounters>,
    /// Per-hop latency (processes only).
    pub latency: Option<LatencyReport>,
    /// Deadline accounting of a real-time run.
    pub realtime: Option<RealtimeReport>,
    /// CPU time per tick of the world and the agents (processes only).
    pub cpu: Option<CpuReport>,
    pub series: Series,
}

/// What a tick costs each process in CPU time (see `vtolflock_common::cpu`): from the end
/// of its first tick to its last, ÷ the ticks between, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CpuReport {
    /// The world's tick loop (its main thread; the recorder's writer thread is not in it).
    pub world_us_per_tick: Option<f64>,
    /// Mean over the agents that left an exit file.
    pub agent_us_per_tick: Option<f64>,
    /// The busiest of them.
    pub agent_max_us_per_tick: Option<f64>,
}

impl RunReport {
    /// What the launcher knows of a run whose world left no report: how far it got (from the
    /// world's last status), the events the world had logged, and why it ended. Metrics it
    /// cannot know are NaN (null in JSON).
    #[must_use]
    pub fn lost(
        s: &vtolflock_common::scenario::Scenario,
        cause: String,
        ticks: u64,
        formation_error: f64,
        faults: Vec<FaultEvent>,
        planner_faults: Vec<PlannerEvent>,
    ) -> Self {
        Self {
            ticks,
            tick_loop_wall_s: f64::NAN,
            sim_time_s: vtolflock_common::math::tick_time(ticks, s.rate_hz),
            outcome: Outcome::Failed(cause),
            metrics: MetricsSummary {
                formation_error_final: formation_error,
                formation_error_at: Vec::new(),
                centroid_error_final: None,
                velocity_disagreement_final: f64::NAN,
                time_to_formation: crate::metrics::FORMATION_THRESHOLDS_M
                    .iter()
                    .map(|t| (*t, None))
                    .collect(),
            },
            final_states: Vec::new(),
            mission: None,
            faults,
            planner_faults,
            clamped_commands: Vec::new(),
            counters: None,
            latency: None,
            realtime: None,
            cpu: None,
            series: Series::new(s.agents.iter().map(|a| a.id).collect(), 0),
        }
    }

    /// FNV-1a 64 over the bit patterns of (id, x, y, θ, vx, vy, ω) of every final state, in id
    /// order: equal hashes mean bit-identical final states.
    #[must_use]
    pub fn final_state_hash(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u64::from(*b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for (id, s) in &self.final_states {
            eat(&id.to_le_bytes());
            for v in s.to_array() {
                eat(&v.to_bits().to_le_bytes());
            }
        }
        format!("{h:016x}")
    }
}
