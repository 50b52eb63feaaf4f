//! The TOML file as written: every section optional where a default makes sense.

use super::{ControllerParams, Mode, VehicleParams};
use serde::{Deserialize, Serialize};

/// Top level of a scenario file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    #[serde(default)]
    pub mode: Mode,
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    #[serde(default = "default_duration_s")]
    pub duration_s: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_max_agents")]
    pub max_agents: usize,
    #[serde(default = "default_divergence_radius_m")]
    pub divergence_radius_m: f64,
    #[serde(default)]
    pub vehicle: VehicleParams,
    #[serde(default)]
    pub controller: ControllerParams,
    #[serde(default)]
    pub transport: crate::wake::TransportParams,
    pub reference: ReferenceSection,
    pub graph: GraphSection,
    #[serde(default)]
    pub agents: Vec<AgentEntry>,
    pub swarm: Option<SwarmSection>,
    pub mission: Option<MissionSection>,
    #[serde(default)]
    pub faults: Vec<FaultEntry>,
    /// Default 2000.
    #[serde(default = "default_liveness_deadline_ms")]
    pub liveness_deadline_ms: u64,
    /// `[[hosts]]`: an agent host that hears nothing from the world's host this long stops
    /// its agents fail-safe. Default 3 × `liveness_deadline_ms`.
    pub link_deadline_ms: Option<u64>,
    /// Real time: consecutive missed ticks after which an agent is taken as frozen. Default 500.
    #[serde(default = "default_liveness_deadline_ticks")]
    pub liveness_deadline_ticks: u64,
    /// What happens to the vehicle of an agent that is lost. Default `remove`.
    #[serde(default)]
    pub failsafe: super::Failsafe,
    #[serde(default)]
    pub supervisor: SupervisorSection,
    /// Several hosts (issue 11); none: one host.
    #[serde(default)]
    pub hosts: Vec<super::hosts::HostEntry>,
}

fn default_liveness_deadline_ms() -> u64 {
    2000
}
fn default_liveness_deadline_ticks() -> u64 {
    500
}

/// One `[[faults]]` entry: something done to a process, or to what an agent receives, at a
/// simulation time.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FaultEntry {
    /// Simulation time, s; the fault lands on tick round(at_s · rate).
    pub at_s: f64,
    pub kind: super::FaultKind,
    /// `agent:N`, `world` or `planner`.
    pub target: String,
    /// How long it lasts, s: `stop` (then `cont`), `restart` (the outage), `drop` and `delay`
    /// (the window; default to the end of the run). For a stopped world this is wall time:
    /// simulated time stands still while the world is stopped.
    pub duration_s: Option<f64>,
    /// `drop`: the chance that each message is lost. Default 1.
    pub probability: Option<f64>,
    /// `delay`: ticks by which each message arrives late.
    pub delay_ticks: Option<u64>,
    /// `delay` of a host's link (`host:NAME`): wall time each crossing batch is held, each
    /// way, ms.
    pub delay_ms: Option<u64>,
}

/// `[supervisor]`: what the launcher does when a child process ends before the run does.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorSection {
    pub restart: super::RestartPolicy,
    /// Restarts per process, at most. Default 3.
    pub max_restarts: u32,
    /// Wait before the first restart, ms; doubled for each further one. Default 100.
    pub backoff_initial_ms: u64,
    /// Longest wait between restarts, ms. Default 2000.
    pub backoff_max_ms: u64,
}

impl Default for SupervisorSection {
    fn default() -> Self {
        Self {
            restart: super::RestartPolicy::Never,
            max_restarts: 3,
            backoff_initial_ms: 100,
            backoff_max_ms: 2000,
        }
    }
}

/// `[mission]`: fly the flock across a map to a goal, steered by the FCE planner process.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MissionSection {
    /// Map file (Moving AI `.map` or vtolflock map), relative to the scenario file.
    pub map: String,
    /// Metres per cell for maps that do not state it. Default 0.05.
    #[serde(default = "default_resolution_m")]
    pub resolution_m: f64,
    pub goal: [f64; 2],
    #[serde(default = "default_goal_radius_m")]
    pub goal_radius_m: f64,
    /// Reference speed along the planned path, m/s. Default 0.5.
    #[serde(default = "default_speed")]
    pub speed_m_s: f64,
    /// Weight of the goal direction against FCE's, in [0, 1]. Default 0.5.
    #[serde(default = "default_goal_bias")]
    pub goal_bias: f64,
    /// Free space every planned segment keeps around it, m. Default 0.6.
    #[serde(default = "default_clearance_m")]
    pub clearance_m: f64,
    /// Laser frames per second. Default 20.
    #[serde(default = "default_scan_rate_hz")]
    pub scan_rate_hz: f64,
    /// Mean-centre the scan window before PCA. Default false (see docs/planners.md).
    #[serde(default)]
    pub centred: bool,
    /// End the run once the centroid is in the goal region. Default true.
    #[serde(default = "default_true")]
    pub stop_at_goal: bool,
    #[serde(default)]
    pub tracker: crate::reference::TrackerParams,
    #[serde(default)]
    pub laser: LaserSection,
}

/// `[mission.laser]`: the simulated laser of the world (SPEC §3).
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaserSection {
    /// Field of view, degrees. Default 180.
    pub fov_deg: f64,
    /// Beams across the field, both ends included. Default 361 (0.5° apart).
    pub beams: usize,
    /// Maximum range, m; no return reads this. Default 5.
    pub range_m: f64,
}

impl Default for LaserSection {
    fn default() -> Self {
        Self {
            fov_deg: 180.0,
            beams: 361,
            range_m: 5.0,
        }
    }
}

fn default_resolution_m() -> f64 {
    0.05
}
fn default_goal_radius_m() -> f64 {
    0.5
}
fn default_speed() -> f64 {
    0.5
}
fn default_goal_bias() -> f64 {
    0.5
}
fn default_clearance_m() -> f64 {
    0.6
}
fn default_scan_rate_hz() -> f64 {
    20.0
}
fn default_true() -> bool {
    true
}

fn default_rate_hz() -> f64 {
    1000.0
}
fn default_duration_s() -> f64 {
    20.0
}
fn default_max_agents() -> usize {
    256
}
fn default_divergence_radius_m() -> f64 {
    1000.0
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceKind {
    Sinusoid,
    ConstantVelocity,
    Hover,
    None,
    Planner,
}

/// `[reference]`: which fields apply depends on `kind`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSection {
    pub kind: ReferenceKind,
    pub center: Option<[f64; 2]>,
    pub amplitude: Option<[f64; 2]>,
    pub omega: Option<f64>,
    pub phase: Option<f64>,
    pub start: Option<[f64; 2]>,
    pub velocity: Option<[f64; 2]>,
    pub position: Option<[f64; 2]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GraphKind {
    Edges,
    Ring,
    Complete,
    KNearest,
}

/// `[graph]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GraphSection {
    pub kind: GraphKind,
    /// For `edges`: pairs of agent ids.
    pub edges: Option<Vec<[u32; 2]>>,
    /// For `k_nearest`: each agent's number of nearest neighbours by formation offset.
    pub k: Option<usize>,
}

/// One `[[agents]]` entry.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AgentEntry {
    pub id: u32,
    pub position: [f64; 2],
    pub offset: [f64; 2],
    #[serde(default)]
    pub velocity: [f64; 2],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FormationShape {
    /// Offsets on a regular polygon.
    Circle,
    /// Offsets on a square grid, row by row.
    Grid,
}

/// `[swarm]`: generates `count` agents (ids 1..=count) so that large N needs no list.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SwarmSection {
    pub count: usize,
    #[serde(default = "default_formation")]
    pub formation: FormationShape,
    /// Distance between neighbouring formation slots, m.
    #[serde(default = "default_spacing_m")]
    pub spacing_m: f64,
    /// Where the agents start: each at `start_center + offset + U(−spread, spread)²`.
    #[serde(default)]
    pub start_center: [f64; 2],
    /// Half-width of the seeded uniform start perturbation, m.
    #[serde(default = "default_spread_m")]
    pub start_spread_m: f64,
    /// Half-width of the seeded uniform initial velocity, m/s (0: at rest).
    #[serde(default)]
    pub start_speed_spread: f64,
}

fn default_formation() -> FormationShape {
    FormationShape::Circle
}
fn default_spacing_m() -> f64 {
    1.5
}
fn default_spread_m() -> f64 {
    1.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Failsafe, FaultKind, PAPER_TOML, RestartPolicy};

    /// Every key the parser accepts, as dotted paths: a file with every optional field set,
    /// written out. Naming each field here means a new one fails to compile until it is added.
    fn every_key() -> Vec<String> {
        let file = ScenarioFile {
            name: "all".into(),
            mode: Mode::Lockstep,
            rate_hz: 1.0,
            duration_s: 1.0,
            seed: 1,
            max_agents: 1,
            divergence_radius_m: 1.0,
            vehicle: VehicleParams {
                epsilon: 0.1,
                gravity: 9.81,
                thrust_limits: Some([0.0, 1.0]),
                moment_limit: Some(1.0),
            },
            controller: ControllerParams::default(),
            transport: crate::wake::TransportParams {
                spin_us: Some(1),
                world_group_extra: Some(1),
                tail_spin_us: Some(1),
                ..Default::default()
            },
            reference: ReferenceSection {
                kind: ReferenceKind::Sinusoid,
                center: Some([0.0; 2]),
                amplitude: Some([0.0; 2]),
                omega: Some(1.0),
                phase: Some(0.0),
                start: Some([0.0; 2]),
                velocity: Some([0.0; 2]),
                position: Some([0.0; 2]),
            },
            graph: GraphSection {
                kind: GraphKind::Edges,
                edges: Some(vec![[1, 2]]),
                k: Some(1),
            },
            agents: vec![AgentEntry {
                id: 1,
                position: [0.0; 2],
                offset: [0.0; 2],
                velocity: [0.0; 2],
            }],
            swarm: Some(SwarmSection {
                count: 1,
                formation: FormationShape::Circle,
                spacing_m: 1.0,
                start_center: [0.0; 2],
                start_spread_m: 0.0,
                start_speed_spread: 0.0,
            }),
            mission: Some(MissionSection {
                map: "m".into(),
                resolution_m: 0.05,
                goal: [0.0; 2],
                goal_radius_m: 0.5,
                speed_m_s: 0.5,
                goal_bias: 0.5,
                clearance_m: 0.6,
                scan_rate_hz: 20.0,
                centred: false,
                stop_at_goal: true,
                tracker: crate::reference::TrackerParams::default(),
                laser: LaserSection::default(),
            }),
            faults: vec![FaultEntry {
                at_s: 1.0,
                kind: FaultKind::Kill,
                target: "agent:1".into(),
                duration_s: Some(1.0),
                probability: Some(1.0),
                delay_ticks: Some(1),
                delay_ms: Some(1),
            }],
            liveness_deadline_ms: 1,
            link_deadline_ms: Some(1),
            liveness_deadline_ticks: 1,
            failsafe: Failsafe::Remove,
            supervisor: SupervisorSection {
                restart: RestartPolicy::Never,
                ..Default::default()
            },
            hosts: vec![super::super::hosts::HostEntry {
                name: "a".into(),
                endpoint: "tcp/10.0.0.1:7447".into(),
                world: true,
                agents: Some(vec![1]),
                agent_count: Some(1),
            }],
        };
        let text = toml::to_string(&file).expect("serialises");
        let table: toml::Table = toml::from_str(&text).expect("parses back");
        let mut keys = Vec::new();
        fn walk(prefix: &str, value: &toml::Value, keys: &mut Vec<String>) {
            let tables: Vec<&toml::Table> = match value {
                toml::Value::Table(t) => vec![t],
                toml::Value::Array(a) => a.iter().filter_map(toml::Value::as_table).collect(),
                _ => Vec::new(),
            };
            for t in tables {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, keys);
                    keys.push(key);
                }
            }
        }
        walk("", &toml::Value::Table(table), &mut keys);
        keys.sort();
        keys.dedup();
        keys
    }

    /// Issue 14, item 9: `scenario show` (the embedded scenario) shows every key and section
    /// the parser accepts, set or commented out, so that none is a secret.
    #[test]
    fn the_shown_scenario_names_every_key_the_parser_accepts() {
        let keys = every_key();
        assert!(keys.len() > 60, "{keys:?}");
        let missing: Vec<&String> = keys
            .iter()
            .filter(|key| {
                let leaf = key.rsplit('.').next().unwrap_or(key);
                let header = [format!("[{key}]"), format!("[[{key}]]")];
                let is_section = PAPER_TOML.lines().any(|l| {
                    header
                        .iter()
                        .any(|h| l.trim_start_matches("# ").starts_with(h))
                });
                let is_key = PAPER_TOML.lines().any(|l| {
                    l.trim_start_matches("# ")
                        .starts_with(&format!("{leaf} = "))
                }) || PAPER_TOML.contains(&format!("{{{leaf}"))
                    || PAPER_TOML.contains(&format!(", {leaf}}}"));
                !is_section && !is_key
            })
            .collect();
        assert!(missing.is_empty(), "not shown: {missing:?}");
    }
}
