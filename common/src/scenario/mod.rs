//! Scenarios: the TOML file a user writes, and the validated configuration every process runs.
//!
//! [`file`] mirrors the TOML text; [`validate`] turns it into a [`Scenario`], refusing bad
//! input with the file, line and dotted key. The launcher validates once and hands the
//! [`Scenario`] to every child as postcard bytes, so all processes run the same numbers.

mod faults;
mod file;
pub mod hosts;
mod locate;
mod validate;

pub use faults::{Fault, FaultKind, FaultTarget, RestartPolicy, Supervisor, link_draw};
pub use file::ScenarioFile;
pub use validate::{Problem, ScenarioError};

use crate::graph::Graph;
use crate::reference::Reference;
use serde::{Deserialize, Serialize};

/// The paper's scenario (Zhao et al. §4), embedded so that `vtolflock run` needs no file.
pub const PAPER_TOML: &str = include_str!("paper.toml");

/// The largest N any scenario may ask for, whatever its `max_agents` says: event ids and
/// per-service port limits are sized from N, and beyond this the world's file descriptors
/// (about 15 per agent) outgrow common limits.
pub const MAX_AGENTS_CEILING: usize = 1024;

/// What the world does with the vehicle of an agent that is lost (dead, frozen or restarting),
/// until it rejoins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Failsafe {
    /// Taken out of the simulation: no longer integrated or measured; a rejoining agent finds
    /// it where it was lost.
    #[default]
    Remove,
    /// An onboard fallback holds it level: thrust g/cos θ (clamped to the actuator limits)
    /// and a PD moment on the attitude; it drifts with the velocity it had. Not measured.
    Hover,
}

/// How the world advances time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The world steps only when every live agent has answered tick k: deterministic.
    #[default]
    Lockstep,
    /// The world steps on the wall clock and holds each agent's latest command.
    Realtime,
}

impl Mode {
    #[must_use]
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }
}

/// Vehicle constants (SPEC §1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Roll-moment coupling ε (dimensionless), paper eq 1. Default 0.1.
    pub epsilon: f64,
    /// Gravity g, m/s². Default 9.81.
    pub gravity: f64,
    /// Actuator limits on the thrust u, [min, max] in m/s² (thrust per unit mass). Off by
    /// default; commands outside are clamped and counted.
    pub thrust_limits: Option<[f64; 2]>,
    /// Actuator limit on |τ|, the roll moment per unit inertia, rad/s². Off by default.
    pub moment_limit: Option<f64>,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            epsilon: 0.1,
            gravity: 9.81,
            thrust_limits: None,
            moment_limit: None,
        }
    }
}

impl VehicleParams {
    /// The inputs the actuators can deliver, and whether they had to be clamped.
    #[must_use]
    pub fn saturate(&self, u: crate::vehicle::Inputs) -> (crate::vehicle::Inputs, bool) {
        let mut out = u;
        if let Some([lo, hi]) = self.thrust_limits {
            out.thrust = u.thrust.clamp(lo, hi);
        }
        if let Some(m) = self.moment_limit {
            out.moment = u.moment.clamp(-m, m);
        }
        // NaN compares unequal: a non-finite command is not "clamped", it is refused later.
        let clamped = out.thrust != u.thrust && !u.thrust.is_nan()
            || out.moment != u.moment && !u.moment.is_nan();
        (out, clamped)
    }
}

/// Gains of the distributed backstepping law (SPEC §2, paper eqs 13/14/18/30 with errata).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// β = (β1, β2): position-error gain per axis, 1/s. Default (1.1, 1.1).
    pub position_gain: [f64; 2],
    /// (β3, β4): attitude-loop gains, 1/s. Default (2, 2); the paper's 0.5 diverges (SPEC §2).
    pub attitude_gain: [f64; 2],
    /// β5: gain on the virtual-velocity error z̃2 (erratum F2), 1/s. Default 1.1.
    pub velocity_error_gain: f64,
    /// r = (r1, r2): neighbour-consensus gain on z̃2 per axis. Default (1, 1).
    pub consensus_gain: [f64; 2],
    /// ωn of the attitude command filter, rad/s. Default 40.
    pub filter_natural_frequency: f64,
    /// ζf of the attitude command filter. Default 1 (critically damped).
    pub filter_damping: f64,
    /// Which θf'' and θf' the moment u2 uses over a tick (paper eq 30, erratum F5). Default
    /// `tick_average`. Scenario key `controller.filter_sampling`.
    pub filter_sampling: FilterSampling,
}

/// How the moment u2 = θf'' − (β3 + β4)(ω − θf') − β3 β4 wrap(θ − θf) (paper eq 30 with
/// erratum F5) samples the attitude command filter over one tick, the filter being advanced
/// by one RK4 step per tick with θ̄ held (SPEC §2).
///
/// The moment is held over the tick (zero-order hold), so what it should carry is the
/// filter's behaviour *over* the tick, not at its first instant; see docs/science.md for the
/// rate sweep of both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterSampling {
    /// θf'' ≈ (θf'(k+1) − θf'(k))/dt and θf' ≈ (θf(k+1) − θf(k))/dt, both from the tick's RK4
    /// step: the filter's averages over the tick (SPEC §2, "Better discretisation"). The
    /// θ̃ term keeps θf(k). At 1 kHz the transient is within a few ms of continuous time.
    #[default]
    TickAverage,
    /// θf'' and θf' as they are at the start of the tick, held over it: first-order in dt,
    /// and at 1 kHz the transient lands about 2.6 s late (7.37 s to 0.05 m against 4.76 s).
    StartOfTick,
}

impl FilterSampling {
    /// The scenario spelling.
    #[must_use]
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::TickAverage => "tick_average",
            Self::StartOfTick => "start_of_tick",
        }
    }
}

/// Spelled out in a TOML file (the error names the key, the allowed values and what was
/// given); a variant index in the postcard bytes children receive.
impl<'de> Deserialize<'de> for FilterSampling {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        const ALL: [FilterSampling; 2] = [FilterSampling::TickAverage, FilterSampling::StartOfTick];
        if d.is_human_readable() {
            let text = String::deserialize(d)?;
            ALL.into_iter().find(|v| v.as_str() == text).ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "`controller.filter_sampling`: must be \"tick_average\" or \"start_of_tick\", got {text:?}"
                ))
            })
        } else {
            let index = u32::deserialize(d)?;
            ALL.get(index as usize).copied().ok_or_else(|| {
                serde::de::Error::custom(format!("filter_sampling: no variant {index}"))
            })
        }
    }
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            position_gain: [1.1, 1.1],
            attitude_gain: [2.0, 2.0],
            velocity_error_gain: 1.1,
            consensus_gain: [1.0, 1.0],
            filter_natural_frequency: 40.0,
            filter_damping: 1.0,
            filter_sampling: FilterSampling::TickAverage,
        }
    }
}

/// One agent: its id, where it starts and where it sits in the formation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentSpec {
    pub id: u32,
    /// Initial position, m.
    pub position: [f64; 2],
    /// Initial velocity, m/s.
    pub velocity: [f64; 2],
    /// Formation offset p_i from the centroid, m.
    pub offset: [f64; 2],
}

impl AgentSpec {
    /// The state it starts in: at its position with its velocity, level, not rolling.
    #[must_use]
    pub fn initial_state(&self) -> crate::vehicle::VehicleState {
        crate::vehicle::VehicleState {
            vx: self.velocity[0],
            vy: self.velocity[1],
            ..crate::vehicle::VehicleState::at_rest(self.position[0], self.position[1])
        }
    }
}

/// A validated scenario: what every process runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub name: String,
    pub mode: Mode,
    /// World integration rate, Hz; dt = 1 / rate.
    pub rate_hz: f64,
    pub duration_s: f64,
    pub seed: u64,
    pub vehicle: VehicleParams,
    pub controller: ControllerParams,
    pub reference: Reference,
    /// Sorted by id; the graph's vertex `i` is `agents[i]`.
    pub agents: Vec<AgentSpec>,
    pub graph: Graph,
    /// A run stops as diverged once any agent is farther than this from the reference
    /// centroid (or from the origin without one), m.
    pub divergence_radius_m: f64,
    /// How the processes wake each other; changes speed, never results.
    pub transport: crate::wake::TransportParams,
    /// A map, a goal and the FCE planner in the loop; `None` for free flight.
    pub mission: Option<Mission>,
    /// Scripted faults, sorted by tick.
    pub faults: Vec<Fault>,
    /// A live agent that has not answered a tick within this much wall time is taken as
    /// frozen and removed, ms. Wall time, so it is the one rule that is not deterministic:
    /// keep it well above any honest tick.
    pub liveness_deadline_ms: u64,
    /// `[[hosts]]`: how long an agent host waits for a silent world's host before it stops
    /// its agents fail-safe, ms. Longer than `liveness_deadline_ms` (3× by default), so that
    /// a link back in time finds the far agents, removed as frozen, there to rejoin.
    pub link_deadline_ms: u64,
    /// Real time: this many consecutive missed ticks also make an agent frozen.
    pub liveness_deadline_ticks: u64,
    /// What the world does with the vehicle of a lost agent.
    pub failsafe: Failsafe,
    /// The launcher's restart policy.
    pub supervisor: Supervisor,
    /// `[[hosts]]`: which host runs which agent (`None`: all on one host).
    pub hosts: Option<hosts::Hosts>,
}

impl Scenario {
    /// The process faults due at the start of tick `tick`.
    pub fn process_faults_at(&self, tick: u64) -> impl Iterator<Item = &Fault> {
        self.faults
            .iter()
            .filter(move |f| f.tick == tick && f.kind.is_process_fault())
    }

    /// The link faults aimed at agent `id`, with their index in [`Self::faults`] (their seed).
    pub fn link_faults_of(&self, id: u32) -> impl Iterator<Item = (usize, &Fault)> {
        self.faults
            .iter()
            .enumerate()
            .filter(move |(_, f)| !f.kind.is_process_fault() && f.target == FaultTarget::Agent(id))
    }
}

/// A validated `[mission]`; the map path is absolute, so every process loads the same file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mission {
    pub map_path: std::path::PathBuf,
    pub resolution_m: f64,
    pub goal: [f64; 2],
    pub goal_radius_m: f64,
    pub speed_m_s: f64,
    pub goal_bias: f64,
    pub clearance_m: f64,
    pub scan_rate_hz: f64,
    pub centred: bool,
    pub stop_at_goal: bool,
    pub tracker: crate::reference::TrackerParams,
    /// Field of view (rad), beam count and range (m) of the world's laser.
    pub laser_fov_rad: f64,
    pub laser_beams: usize,
    pub laser_range_m: f64,
}

impl Mission {
    /// Loads the mission's map.
    ///
    /// # Errors
    /// [`crate::map::MapFileError`] naming the file.
    pub fn load_map(&self) -> Result<crate::map::OccupancyGrid, crate::map::MapFileError> {
        crate::map::load_map(&self.map_path, self.resolution_m).map(|(g, _)| g)
    }

    /// The world's laser.
    #[must_use]
    pub fn laser(&self) -> crate::map::LaserParams {
        crate::map::LaserParams {
            fov_rad: self.laser_fov_rad,
            beam_count: self.laser_beams,
            max_range_m: self.laser_range_m,
        }
    }

    /// Ticks between laser frames at `rate_hz`.
    #[must_use]
    pub fn scan_period_ticks(&self, rate_hz: f64) -> u64 {
        ((rate_hz / self.scan_rate_hz).round() as u64).max(1)
    }
}

impl Scenario {
    /// The embedded paper scenario.
    ///
    /// # Errors
    /// Never in a correct build; the embedded file is covered by tests.
    pub fn paper() -> Result<Self, ScenarioError> {
        Self::from_toml_str(PAPER_TOML, "<embedded paper.toml>")
    }

    /// Parses and validates TOML text; `origin` names it in errors (a path, usually).
    ///
    /// # Errors
    /// [`ScenarioError`] naming the origin, line and key of the first problem found.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        validate::from_toml_str(text, origin)
    }

    /// Reads and validates a file.
    ///
    /// # Errors
    /// [`ScenarioError::Read`] or any validation error.
    pub fn from_path(path: &std::path::Path) -> Result<Self, ScenarioError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            file: origin.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &origin)
    }

    /// The tracker a mission's reference runs through (`None` without a mission). Every
    /// process builds its own from the same scenario, so all agree bit for bit.
    #[must_use]
    pub fn reference_tracker(&self) -> Option<crate::reference::ReferenceTracker> {
        match (&self.reference, &self.mission) {
            (Reference::Planner { start }, Some(m)) => {
                Some(crate::reference::ReferenceTracker::new(*start, m.tracker))
            }
            _ => None,
        }
    }

    /// dt = 1 / rate, s.
    #[must_use]
    pub fn dt(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Number of world steps: round(duration · rate).
    #[must_use]
    pub fn ticks(&self) -> u64 {
        (self.duration_s * self.rate_hz).round() as u64
    }

    /// Formation error of the start, max over i, j of |(x_i − x_j) − (p_i − p_j)|, m: how
    /// far the flock starts from its shape (paper: 12.3 m), the size of the transient to come.
    #[must_use]
    pub fn initial_formation_error(&self) -> f64 {
        let mut worst = 0.0_f64;
        for (i, a) in self.agents.iter().enumerate() {
            for b in &self.agents[i + 1..] {
                let dx = (a.position[0] - b.position[0]) - (a.offset[0] - b.offset[0]);
                let dy = (a.position[1] - b.position[1]) - (a.offset[1] - b.offset[1]);
                worst = worst.max(dx.hypot(dy));
            }
        }
        worst
    }

    /// Index of the agent with this id.
    #[must_use]
    pub fn index_of(&self, id: u32) -> Option<usize> {
        self.agents.binary_search_by_key(&id, |a| a.id).ok()
    }

    /// The same scenario with its fields overridden, re-checked.
    ///
    /// # Errors
    /// [`ScenarioError::Invalid`] when an override breaks a rule.
    pub fn with_overrides(mut self, o: &Overrides) -> Result<Self, ScenarioError> {
        if let Some(v) = o.duration_s {
            self.duration_s = v;
        }
        if let Some(v) = o.rate_hz {
            self.rate_hz = v;
        }
        if let Some(v) = o.mode {
            self.mode = v;
        }
        if let Some(v) = o.seed {
            self.seed = v;
        }
        // The file passed these rules, so a broken one is an override's: name its flag.
        validate::check_runtime(&self).map_err(|(key, problem)| {
            let flag = [validate::RATE_HZ, validate::DURATION_S]
                .into_iter()
                .find(|k| k.key == key)
                .map_or(key, |k| k.flag);
            ScenarioError::Invalid {
                file: "command line".to_string(),
                line: None,
                key: flag.to_string(),
                problem,
            }
        })?;
        Ok(self)
    }

    /// postcard bytes, as handed to child processes.
    ///
    /// # Errors
    /// Only if serialisation itself fails (it does not for these types).
    pub fn to_bytes(&self) -> Result<Vec<u8>, postcard::Error> {
        postcard::to_allocvec(self)
    }

    /// # Errors
    /// [`postcard::Error`] for bytes that are not a scenario of this build.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, postcard::Error> {
        postcard::from_bytes(bytes)
    }
}

/// Command-line overrides of scenario fields, applied after validation and re-checked.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub duration_s: Option<f64>,
    pub rate_hz: Option<f64>,
    pub mode: Option<Mode>,
    pub seed: Option<u64>,
}
