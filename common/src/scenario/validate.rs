//! File → [`Scenario`], with errors that name the file, line and key.

use super::file::{
    AgentEntry, FormationShape, GraphKind, GraphSection, MissionSection, ReferenceKind,
    ReferenceSection, ScenarioFile, SwarmSection,
};
use super::locate::{Seg, dotted, key_at, line_at, line_of};
use super::{
    AgentSpec, Fault, FaultKind, FaultTarget, MAX_AGENTS_CEILING, Mission, Scenario, Supervisor,
};
use crate::graph::Graph;
use crate::reference::Reference;
use rand::{Rng, SeedableRng};

/// Why a scenario was refused.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{file}: cannot read the scenario")]
    Read {
        file: String,
        source: std::io::Error,
    },
    /// TOML syntax, a wrong type, a missing key or an unknown key, as the TOML parser saw it;
    /// `key` is the dotted key of the value (or table) it points at, where there is one.
    #[error("{file}:{line}: {}{message}", key.as_ref().map(|k| format!("`{k}`: ")).unwrap_or_default())]
    Syntax {
        file: String,
        line: usize,
        key: Option<String>,
        message: String,
    },
    /// The file parsed but breaks a rule.
    #[error("{file}{}: `{key}`: {problem}", line.map(|l| format!(":{l}")).unwrap_or_default())]
    Invalid {
        file: String,
        line: Option<usize>,
        key: String,
        problem: Problem,
    },
}

/// The rule a value breaks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    #[error("must be a finite number, got {value}")]
    NonFinite { value: f64 },
    #[error("must be {rule}, got {value}")]
    OutOfRange { rule: &'static str, value: f64 },
    #[error("duplicate agent id {id}")]
    DuplicateId { id: u32 },
    #[error("names agent {id}, which is not in the scenario")]
    UnknownAgent { id: u32 },
    #[error("joins agent {id} to itself")]
    SelfLoop { id: u32 },
    #[error(
        "the graph is disconnected: {components} components, λ2 = {lambda2:.3e}; every agent needs a path to every other"
    )]
    Disconnected { components: usize, lambda2: f64 },
    #[error("{count} agents exceed max_agents = {max}")]
    TooManyAgents { count: usize, max: usize },
    #[error("is required when {when}")]
    Missing { when: &'static str },
    #[error("does not apply when {when}")]
    NotApplicable { when: &'static str },
    #[error("give either [[agents]] or [swarm], not both")]
    AgentsAndSwarm,
    #[error("no agents: give [[agents]] entries or a [swarm] section")]
    NoAgents,
    #[error("this mode is not implemented yet")]
    Unsupported,
    #[error("no such file: {path}")]
    NoSuchFile { path: String },
    #[error("{detail}")]
    BadMap { detail: String },
    #[error("({x}, {y}) is inside an obstacle or off the map")]
    Blocked { x: f64, y: f64 },
    #[error("a {kind} fault cannot target {target}: {why}")]
    BadFaultTarget {
        kind: &'static str,
        target: String,
        why: &'static str,
    },
    #[error("target {target:?} is not \"agent:N\", \"world\" or \"planner\"")]
    BadTarget { target: String },
    #[error("{target} already has a {other} fault at this tick")]
    FaultClash { target: String, other: &'static str },
    #[error(transparent)]
    Host(Box<super::hosts::HostProblem>),
}

struct Checker<'a> {
    text: &'a str,
    file: &'a str,
}

impl Checker<'_> {
    fn err(&self, path: &[Seg], problem: Problem) -> ScenarioError {
        ScenarioError::Invalid {
            file: self.file.to_string(),
            line: line_of(self.text, path),
            key: dotted(path),
            problem,
        }
    }

    fn finite(&self, path: &[Seg], value: f64) -> Result<f64, ScenarioError> {
        if value.is_finite() {
            Ok(value)
        } else {
            Err(self.err(path, Problem::NonFinite { value }))
        }
    }

    fn finite2(&self, path: &[Seg], v: [f64; 2]) -> Result<[f64; 2], ScenarioError> {
        for (i, x) in v.iter().enumerate() {
            let mut p = path.to_vec();
            p.push(Seg::Index(i));
            self.finite(&p, *x)?;
        }
        Ok(v)
    }

    /// Written as "inside" so that NaN fails.
    fn positive(&self, path: &[Seg], value: f64) -> Result<f64, ScenarioError> {
        self.finite(path, value)?;
        if value > 0.0 {
            Ok(value)
        } else {
            Err(self.err(path, Problem::OutOfRange { rule: "> 0", value }))
        }
    }

    fn non_negative(&self, path: &[Seg], value: f64) -> Result<f64, ScenarioError> {
        self.finite(path, value)?;
        if value >= 0.0 {
            Ok(value)
        } else {
            Err(self.err(
                path,
                Problem::OutOfRange {
                    rule: ">= 0",
                    value,
                },
            ))
        }
    }
}

pub(super) fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
    let raw: ScenarioFile = toml::from_str(text).map_err(|e| ScenarioError::Syntax {
        file: origin.to_string(),
        line: e.span().map(|s| line_at(text, s.start)).unwrap_or(1),
        key: e.span().and_then(|s| key_at(text, s.start)),
        message: e.message().trim_end().to_string(),
    })?;
    let c = Checker { text, file: origin };
    let scenario = resolve(&c, raw)?;
    check_runtime(&scenario).map_err(|(key, problem)| c.err(&[Seg::Key(key)], problem))?;
    Ok(scenario)
}

/// A top-level key the rules of [`check_runtime`] cover, as written in the file and as the
/// command-line flag that overrides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct RuntimeKey {
    pub key: &'static str,
    pub flag: &'static str,
}

pub(super) const RATE_HZ: RuntimeKey = RuntimeKey {
    key: "rate_hz",
    flag: "--rate-hz",
};
pub(super) const DURATION_S: RuntimeKey = RuntimeKey {
    key: "duration_s",
    flag: "--duration-s",
};

/// Rules on the resolved scenario that overrides can break again: the key that breaks one,
/// and how.
pub(super) fn check_runtime(s: &Scenario) -> Result<(), (&'static str, Problem)> {
    if !(s.rate_hz.is_finite() && s.rate_hz >= 1.0 && s.rate_hz <= 100_000.0) {
        return Err((
            RATE_HZ.key,
            Problem::OutOfRange {
                rule: "inside [1, 100000] Hz",
                value: s.rate_hz,
            },
        ));
    }
    if !(s.duration_s.is_finite() && s.duration_s > 0.0 && s.duration_s <= 86_400.0) {
        return Err((
            DURATION_S.key,
            Problem::OutOfRange {
                rule: "inside (0, 86400] s",
                value: s.duration_s,
            },
        ));
    }
    Ok(())
}

fn resolve(c: &Checker<'_>, raw: ScenarioFile) -> Result<Scenario, ScenarioError> {
    use Seg::Key;
    c.finite(&[Key("rate_hz")], raw.rate_hz)?;
    c.finite(&[Key("duration_s")], raw.duration_s)?;
    c.positive(&[Key("divergence_radius_m")], raw.divergence_radius_m)?;
    if !(1..=MAX_AGENTS_CEILING).contains(&raw.max_agents) {
        return Err(c.err(
            &[Key("max_agents")],
            Problem::OutOfRange {
                rule: "inside [1, 1024]",
                value: raw.max_agents as f64,
            },
        ));
    }
    let v = raw.vehicle;
    c.non_negative(&[Key("vehicle"), Key("epsilon")], v.epsilon)?;
    c.finite(&[Key("vehicle"), Key("gravity")], v.gravity)?;
    if let Some(t) = v.thrust_limits {
        let at = [Key("vehicle"), Key("thrust_limits")];
        c.finite2(&at, t)?;
        if t[0] >= t[1] {
            return Err(c.err(
                &at,
                Problem::OutOfRange {
                    rule: "[min, max] with min < max",
                    value: t[1],
                },
            ));
        }
    }
    if let Some(m) = v.moment_limit {
        c.positive(&[Key("vehicle"), Key("moment_limit")], m)?;
    }
    let k = raw.controller;
    let ctl = |name| [Key("controller"), Key(name)];
    for (name, pair) in [
        ("position_gain", k.position_gain),
        ("attitude_gain", k.attitude_gain),
        ("consensus_gain", k.consensus_gain),
    ] {
        c.finite2(&ctl(name), pair)?;
        for (i, x) in pair.iter().enumerate() {
            c.positive(&[Key("controller"), Key(name), Seg::Index(i)], *x)?;
        }
    }
    c.non_negative(&ctl("velocity_error_gain"), k.velocity_error_gain)?;
    c.positive(&ctl("filter_natural_frequency"), k.filter_natural_frequency)?;
    c.positive(&ctl("filter_damping"), k.filter_damping)?;

    let reference = resolve_reference(c, &raw.reference)?;
    let mission = match &raw.mission {
        Some(m) => Some(resolve_mission(c, m, &reference)?),
        None if matches!(reference, Reference::Planner { .. }) => {
            return Err(c.err(
                &[Key("reference"), Key("kind")],
                Problem::Missing {
                    when: "kind = \"planner\" (add a [mission] section)",
                },
            ));
        }
        None => None,
    };
    let agents = resolve_agents(c, &raw)?;
    if agents.len() > raw.max_agents {
        let path: &[Seg] = if raw.swarm.is_some() {
            &[Key("swarm"), Key("count")]
        } else {
            &[Key("agents")]
        };
        return Err(c.err(
            path,
            Problem::TooManyAgents {
                count: agents.len(),
                max: raw.max_agents,
            },
        ));
    }
    let graph = resolve_graph(c, &raw.graph, &agents)?;
    let faults = resolve_faults(c, &raw, &agents)?;
    let ids: Vec<u32> = agents.iter().map(|a| a.id).collect();
    let hosts = super::hosts::resolve(&raw.hosts, &ids, &graph).map_err(|(at, problem)| {
        let path = match at {
            Some(i) => vec![Key("hosts"), Seg::Index(i)],
            None => vec![Key("hosts")],
        };
        c.err(&path, Problem::Host(Box::new(problem)))
    })?;
    if let Some(h) = &hosts {
        // The world's launcher carries out process faults on its own children only.
        for (k, f) in faults.iter().enumerate() {
            if let FaultTarget::Agent(id) = f.target
                && f.kind.is_process_fault()
                && let Some(i) = ids.iter().position(|&a| a == id)
                && h.host_of[i] != h.world
            {
                let at = raw
                    .faults
                    .iter()
                    .position(|e| e.target == format!("agent:{id}"))
                    .unwrap_or(k);
                return Err(c.err(
                    &[Key("faults"), Seg::Index(at), Key("target")],
                    Problem::BadFaultTarget {
                        kind: f.kind.as_str(),
                        target: format!("agent:{id}"),
                        why: "process faults are carried out on the world's host only, and this agent runs on another (use a partition of its host)",
                    },
                ));
            }
        }
    }
    let mut transport = raw.transport;
    if hosts.is_some() {
        // A wake-up chain would hand each tick from process to process across the link.
        match transport.wake {
            crate::wake::WakeStrategy::Chain => {
                return Err(c.err(
                    &[Key("transport"), Key("wake")],
                    Problem::Host(Box::new(super::hosts::HostProblem::ChainAcrossHosts)),
                ));
            }
            crate::wake::WakeStrategy::Auto => {
                transport.wake = crate::wake::WakeStrategy::Broadcast;
            }
            crate::wake::WakeStrategy::Gang => {
                return Err(c.err(
                    &[Key("transport"), Key("wake")],
                    Problem::Host(Box::new(super::hosts::HostProblem::GangAcrossHosts)),
                ));
            }
            crate::wake::WakeStrategy::Broadcast => {}
        }
        if transport.samples == crate::mailbox::SamplePath::Table {
            return Err(c.err(
                &[Key("transport"), Key("samples")],
                Problem::Host(Box::new(super::hosts::HostProblem::TableAcrossHosts)),
            ));
        }
    }
    transport.samples = transport.samples.resolved(hosts.is_some());
    if transport.wake == crate::wake::WakeStrategy::Gang {
        if transport.kind != crate::transport::TransportKind::IpcFutex {
            return Err(c.err(
                &[Key("transport"), Key("wake")],
                Problem::NotApplicable {
                    when: "kind = \"ipc\": a gang sleeps on a futex word (use kind = \"ipc-futex\")",
                },
            ));
        }
        // The rule below spells the limit out.
        const _: () = assert!(crate::gang::MAX_GANGS == 64);
        if transport.chains > crate::gang::MAX_GANGS {
            return Err(c.err(
                &[Key("transport"), Key("chains")],
                Problem::OutOfRange {
                    rule: "at most 64 groups with wake = \"gang\"",
                    value: transport.chains as f64,
                },
            ));
        }
    }
    Ok(Scenario {
        name: raw.name,
        mode: raw.mode,
        rate_hz: raw.rate_hz,
        duration_s: raw.duration_s,
        seed: raw.seed,
        vehicle: v,
        controller: k,
        reference,
        agents,
        graph,
        divergence_radius_m: raw.divergence_radius_m,
        transport,
        mission,
        faults,
        liveness_deadline_ms: raw.liveness_deadline_ms.max(1),
        link_deadline_ms: raw
            .link_deadline_ms
            .unwrap_or(raw.liveness_deadline_ms.saturating_mul(3))
            .max(1),
        liveness_deadline_ticks: raw.liveness_deadline_ticks.max(1),
        failsafe: raw.failsafe,
        supervisor: Supervisor {
            restart: raw.supervisor.restart,
            max_restarts: raw.supervisor.max_restarts,
            backoff_initial_ms: raw.supervisor.backoff_initial_ms,
            backoff_max_ms: raw.supervisor.backoff_max_ms,
        },
        hosts,
    })
}

fn resolve_reference(c: &Checker<'_>, r: &ReferenceSection) -> Result<Reference, ScenarioError> {
    use Seg::Key;
    let (when, allowed): (&'static str, &[&str]) = match r.kind {
        ReferenceKind::Sinusoid => (
            "kind = \"sinusoid\"",
            &["center", "amplitude", "omega", "phase"],
        ),
        ReferenceKind::ConstantVelocity => ("kind = \"constant_velocity\"", &["start", "velocity"]),
        ReferenceKind::Hover => ("kind = \"hover\"", &["position"]),
        ReferenceKind::Planner => ("kind = \"planner\"", &["start"]),
        ReferenceKind::None => ("kind = \"none\"", &[]),
    };
    let present = [
        ("center", r.center.is_some()),
        ("amplitude", r.amplitude.is_some()),
        ("omega", r.omega.is_some()),
        ("phase", r.phase.is_some()),
        ("start", r.start.is_some()),
        ("velocity", r.velocity.is_some()),
        ("position", r.position.is_some()),
    ];
    if let Some((name, _)) = present
        .iter()
        .find(|(name, p)| *p && !allowed.contains(name))
    {
        return Err(c.err(
            &[Key("reference"), Key(name)],
            Problem::NotApplicable { when },
        ));
    }
    let need2 = |name: &'static str, v: Option<[f64; 2]>| match v {
        Some(v) => c.finite2(&[Key("reference"), Key(name)], v),
        None => Err(c.err(&[Key("reference"), Key(name)], Problem::Missing { when })),
    };
    Ok(match r.kind {
        ReferenceKind::Sinusoid => {
            let omega = match r.omega {
                Some(w) => c.finite(&[Key("reference"), Key("omega")], w)?,
                None => {
                    return Err(c.err(&[Key("reference"), Key("omega")], Problem::Missing { when }));
                }
            };
            Reference::Sinusoid {
                center: need2("center", r.center)?,
                amplitude: need2("amplitude", r.amplitude)?,
                omega,
                phase: c.finite(&[Key("reference"), Key("phase")], r.phase.unwrap_or(0.0))?,
            }
        }
        ReferenceKind::ConstantVelocity => Reference::ConstantVelocity {
            start: need2("start", r.start)?,
            velocity: need2("velocity", r.velocity)?,
        },
        ReferenceKind::Hover => Reference::Hover {
            position: need2("position", r.position)?,
        },
        ReferenceKind::Planner => Reference::Planner {
            start: need2("start", r.start)?,
        },
        ReferenceKind::None => Reference::None,
    })
}

fn resolve_faults(
    c: &Checker<'_>,
    raw: &ScenarioFile,
    agents: &[AgentSpec],
) -> Result<Vec<Fault>, ScenarioError> {
    use Seg::{Index, Key};
    let mut out: Vec<Fault> = Vec::with_capacity(raw.faults.len());
    let ticks_of = |s: f64| (s * raw.rate_hz).round() as u64;
    for (i, f) in raw.faults.iter().enumerate() {
        let at = |k| [Key("faults"), Index(i), Key(k)];
        let at_s = c.non_negative(&at("at_s"), f.at_s)?;
        if at_s > raw.duration_s {
            return Err(c.err(
                &at("at_s"),
                Problem::OutOfRange {
                    rule: "inside [0, duration_s]",
                    value: at_s,
                },
            ));
        }
        let host_target = f.target.strip_prefix("host:").map(|name| {
            raw.hosts
                .iter()
                .position(|h| h.name == name)
                .map(|h| FaultTarget::Host(h as u32))
        });
        let target = match host_target {
            Some(Some(t)) => t,
            Some(None) => {
                let known: Vec<&str> = raw.hosts.iter().map(|h| h.name.as_str()).collect();
                return Err(c.err(
                    &at("target"),
                    Problem::Host(Box::new(super::hosts::HostProblem::UnknownHost {
                        name: f.target["host:".len()..].to_string(),
                        known: known.join(", "),
                    })),
                ));
            }
            None => FaultTarget::parse(&f.target).ok_or_else(|| {
                c.err(
                    &at("target"),
                    Problem::BadTarget {
                        target: f.target.clone(),
                    },
                )
            })?,
        };
        let bad_target = |why| {
            c.err(
                &at("target"),
                Problem::BadFaultTarget {
                    kind: f.kind.as_str(),
                    target: f.target.clone(),
                    why,
                },
            )
        };
        match target {
            FaultTarget::Agent(id) if agents.binary_search_by_key(&id, |a| a.id).is_err() => {
                return Err(c.err(&at("target"), Problem::UnknownAgent { id }));
            }
            FaultTarget::Planner if raw.mission.is_none() => {
                return Err(bad_target("there is no planner without a [mission]"));
            }
            FaultTarget::World if f.kind == FaultKind::Restart => {
                return Err(bad_target(
                    "the world holds the simulation's state; it cannot be restarted",
                ));
            }
            FaultTarget::World if f.kind == FaultKind::Cont => {
                return Err(bad_target(
                    "a stopped world cannot ask for its own continuation; give the stop a duration_s",
                ));
            }
            FaultTarget::Host(_) if !matches!(f.kind, FaultKind::Partition | FaultKind::Delay) => {
                return Err(bad_target(
                    "only a partition or a delay acts on a host's link",
                ));
            }
            FaultTarget::Agent(_) | FaultTarget::World | FaultTarget::Planner
                if f.kind == FaultKind::Partition =>
            {
                return Err(bad_target(
                    "a partition cuts a host's link: target \"host:NAME\"",
                ));
            }
            FaultTarget::World | FaultTarget::Planner if !f.kind.is_process_fault() => {
                return Err(bad_target(
                    "drop and delay act on an agent's received messages",
                ));
            }
            _ => {}
        }
        let not_applicable = |key, when| Err(c.err(&at(key), Problem::NotApplicable { when }));
        let duration = match f.duration_s {
            Some(d) => Some(c.non_negative(&at("duration_s"), d)?),
            None => None,
        };
        if f.probability.is_some() && f.kind != FaultKind::Drop {
            return not_applicable("probability", "kind is not \"drop\"");
        }
        let host = matches!(target, FaultTarget::Host(_));
        if f.delay_ticks.is_some() && (f.kind != FaultKind::Delay || host) {
            return not_applicable("delay_ticks", "kind is not \"delay\" of an agent");
        }
        if f.delay_ms.is_some() && !(f.kind == FaultKind::Delay && host) {
            return not_applicable("delay_ms", "kind is not \"delay\" of a host:NAME");
        }
        if host && f.kind == FaultKind::Delay && f.delay_ms.is_none() {
            return Err(c.err(
                &at("delay_ms"),
                Problem::Missing {
                    when: "a delay targets a host",
                },
            ));
        }
        if duration.is_some() && matches!(f.kind, FaultKind::Kill | FaultKind::Cont) {
            return not_applicable("duration_s", "kind is \"kill\" or \"cont\"");
        }
        let probability = f.probability.unwrap_or(1.0);
        if !(probability > 0.0 && probability <= 1.0) {
            return Err(c.err(
                &at("probability"),
                Problem::OutOfRange {
                    rule: "inside (0, 1]",
                    value: probability,
                },
            ));
        }
        let delay_ticks = match (f.kind, f.delay_ticks) {
            (FaultKind::Delay, None) if !host => {
                return Err(c.err(
                    &at("delay_ticks"),
                    Problem::Missing {
                        when: "kind = \"delay\"",
                    },
                ));
            }
            (_, Some(0)) => {
                return Err(c.err(
                    &at("delay_ticks"),
                    Problem::OutOfRange {
                        rule: ">= 1",
                        value: 0.0,
                    },
                ));
            }
            (_, d) => d.unwrap_or(0),
        };
        if f.kind == FaultKind::Stop && target == FaultTarget::World && duration.is_none() {
            return Err(c.err(
                &at("duration_s"),
                Problem::Missing {
                    when: "a stop targets the world (it cannot be continued otherwise)",
                },
            ));
        }
        // Tick 0 is the first the agent would run; at least one tick must happen.
        let tick = ticks_of(at_s).max(1);
        let mut fault = Fault {
            tick,
            kind: f.kind,
            target,
            duration_ticks: None,
            probability,
            delay_ticks,
            wall_ms: None,
        };
        let mut extra = None;
        match (f.kind, target, duration) {
            (FaultKind::Stop, FaultTarget::World, Some(d)) => {
                fault.wall_ms = Some((d * 1e3).round() as u64);
            }
            (FaultKind::Stop, _, Some(d)) => {
                extra = Some(Fault {
                    tick: tick + ticks_of(d).max(1),
                    kind: FaultKind::Cont,
                    ..fault
                });
            }
            (FaultKind::Restart, _, d) => {
                fault.duration_ticks = Some(ticks_of(d.unwrap_or(0.0)).max(1));
            }
            (FaultKind::Drop | FaultKind::Delay | FaultKind::Partition, _, d) => {
                fault.duration_ticks = d.map(|d| ticks_of(d).max(1));
                // A host link's delay is wall time (the bridge holds each batch).
                fault.wall_ms = f.delay_ms;
            }
            _ => {}
        }
        for new in std::iter::once(fault).chain(extra) {
            if let Some(o) = out
                .iter()
                .find(|o| o.tick == new.tick && o.target == new.target && o.kind.is_process_fault())
                && new.kind.is_process_fault()
            {
                return Err(c.err(
                    &at("at_s"),
                    Problem::FaultClash {
                        target: new.target.to_string(),
                        other: o.kind.as_str(),
                    },
                ));
            }
            out.push(new);
        }
    }
    out.sort_by_key(|f| f.tick);
    Ok(out)
}

fn resolve_mission(
    c: &Checker<'_>,
    m: &MissionSection,
    reference: &Reference,
) -> Result<Mission, ScenarioError> {
    use Seg::Key;
    let at = |k| [Key("mission"), Key(k)];
    let Reference::Planner { start } = *reference else {
        return Err(c.err(
            &[Key("reference"), Key("kind")],
            Problem::OutOfRange {
                rule: "\"planner\" when a [mission] is given",
                value: f64::NAN,
            },
        ));
    };
    let base = std::path::Path::new(c.file)
        .parent()
        .unwrap_or(std::path::Path::new("."));
    let map_path = base.join(&m.map);
    let map_path = map_path.canonicalize().map_err(|_| {
        c.err(
            &at("map"),
            Problem::NoSuchFile {
                path: map_path.display().to_string(),
            },
        )
    })?;
    let mission = Mission {
        map_path,
        resolution_m: c.positive(&at("resolution_m"), m.resolution_m)?,
        goal: c.finite2(&at("goal"), m.goal)?,
        goal_radius_m: c.positive(&at("goal_radius_m"), m.goal_radius_m)?,
        speed_m_s: c.positive(&at("speed_m_s"), m.speed_m_s)?,
        goal_bias: c.non_negative(&at("goal_bias"), m.goal_bias)?,
        clearance_m: c.non_negative(&at("clearance_m"), m.clearance_m)?,
        scan_rate_hz: c.positive(&at("scan_rate_hz"), m.scan_rate_hz)?,
        centred: m.centred,
        stop_at_goal: m.stop_at_goal,
        tracker: m.tracker,
        laser_fov_rad: c
            .positive(
                &[Key("mission"), Key("laser"), Key("fov_deg")],
                m.laser.fov_deg,
            )?
            .to_radians(),
        laser_beams: m.laser.beams,
        laser_range_m: c.positive(
            &[Key("mission"), Key("laser"), Key("range_m")],
            m.laser.range_m,
        )?,
    };
    if !(2..=crate::messages::MAX_BEAMS).contains(&m.laser.beams) {
        return Err(c.err(
            &[Key("mission"), Key("laser"), Key("beams")],
            Problem::OutOfRange {
                rule: "inside [2, 721]",
                value: m.laser.beams as f64,
            },
        ));
    }
    if m.laser.fov_deg > 360.0 {
        return Err(c.err(
            &[Key("mission"), Key("laser"), Key("fov_deg")],
            Problem::OutOfRange {
                rule: "inside (0, 360]",
                value: m.laser.fov_deg,
            },
        ));
    }
    if mission.goal_bias > 1.0 {
        return Err(c.err(
            &at("goal_bias"),
            Problem::OutOfRange {
                rule: "inside [0, 1]",
                value: mission.goal_bias,
            },
        ));
    }
    for (k, v) in [
        ("natural_frequency", m.tracker.natural_frequency),
        ("max_acceleration", m.tracker.max_acceleration),
        ("max_speed", m.tracker.max_speed),
    ] {
        c.positive(&[Key("mission"), Key("tracker"), Key(k)], v)?;
    }
    let grid = mission.load_map().map_err(|e| {
        c.err(
            &at("map"),
            Problem::BadMap {
                detail: with_causes(&e),
            },
        )
    })?;
    let free = |p: [f64; 2]| !grid.is_blocked_at(nalgebra::Point2::new(p[0], p[1]));
    if !free(mission.goal) {
        return Err(c.err(
            &at("goal"),
            Problem::Blocked {
                x: mission.goal[0],
                y: mission.goal[1],
            },
        ));
    }
    if !free(start) {
        return Err(c.err(
            &[Key("reference"), Key("start")],
            Problem::Blocked {
                x: start[0],
                y: start[1],
            },
        ));
    }
    Ok(mission)
}

fn resolve_agents(c: &Checker<'_>, raw: &ScenarioFile) -> Result<Vec<AgentSpec>, ScenarioError> {
    use Seg::{Index, Key};
    match (&raw.swarm, raw.agents.is_empty()) {
        (Some(_), false) => Err(c.err(&[Key("swarm")], Problem::AgentsAndSwarm)),
        (None, true) => Err(c.err(&[], Problem::NoAgents)),
        (Some(s), true) => generate_swarm(c, s, raw.seed, raw.max_agents),
        (None, false) => {
            let mut out: Vec<AgentSpec> = Vec::with_capacity(raw.agents.len());
            for (
                i,
                AgentEntry {
                    id,
                    position,
                    offset,
                    velocity,
                },
            ) in raw.agents.iter().enumerate()
            {
                let at = |k| [Key("agents"), Index(i), Key(k)];
                if out.iter().any(|a| a.id == *id) {
                    return Err(c.err(&at("id"), Problem::DuplicateId { id: *id }));
                }
                out.push(AgentSpec {
                    id: *id,
                    position: c.finite2(&at("position"), *position)?,
                    offset: c.finite2(&at("offset"), *offset)?,
                    velocity: c.finite2(&at("velocity"), *velocity)?,
                });
            }
            out.sort_by_key(|a| a.id);
            Ok(out)
        }
    }
}

fn generate_swarm(
    c: &Checker<'_>,
    s: &SwarmSection,
    seed: u64,
    max_agents: usize,
) -> Result<Vec<AgentSpec>, ScenarioError> {
    use Seg::Key;
    let at = |k| [Key("swarm"), Key(k)];
    if s.count == 0 {
        return Err(c.err(
            &at("count"),
            Problem::OutOfRange {
                rule: ">= 1",
                value: 0.0,
            },
        ));
    }
    if s.count > max_agents {
        return Err(c.err(
            &at("count"),
            Problem::TooManyAgents {
                count: s.count,
                max: max_agents,
            },
        ));
    }
    let spacing = c.positive(&at("spacing_m"), s.spacing_m)?;
    let spread = c.non_negative(&at("start_spread_m"), s.start_spread_m)?;
    let speed = c.non_negative(&at("start_speed_spread"), s.start_speed_spread)?;
    let center = c.finite2(&at("start_center"), s.start_center)?;
    let n = s.count;
    let offsets: Vec<[f64; 2]> = match s.formation {
        FormationShape::Circle => {
            // Chord between neighbouring slots equals `spacing`.
            let radius = if n == 1 {
                0.0
            } else {
                spacing / (2.0 * (std::f64::consts::PI / n as f64).sin())
            };
            (0..n)
                .map(|i| {
                    let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
                    [radius * a.cos(), radius * a.sin()]
                })
                .collect()
        }
        FormationShape::Grid => {
            let cols = (n as f64).sqrt().ceil() as usize;
            let rows = n.div_ceil(cols);
            let (cx, cy) = ((cols - 1) as f64 / 2.0, (rows - 1) as f64 / 2.0);
            (0..n)
                .map(|i| {
                    [
                        ((i % cols) as f64 - cx) * spacing,
                        ((i / cols) as f64 - cy) * spacing,
                    ]
                })
                .collect()
        }
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = |half: f64| {
        if half > 0.0 {
            rng.random_range(-half..=half)
        } else {
            0.0
        }
    };
    Ok(offsets
        .iter()
        .enumerate()
        .map(|(i, off)| {
            let position = [
                center[0] + off[0] + uniform(spread),
                center[1] + off[1] + uniform(spread),
            ];
            let velocity = [uniform(speed), uniform(speed)];
            AgentSpec {
                id: i as u32 + 1,
                position,
                velocity,
                offset: *off,
            }
        })
        .collect())
}

fn resolve_graph(
    c: &Checker<'_>,
    g: &GraphSection,
    agents: &[AgentSpec],
) -> Result<Graph, ScenarioError> {
    use Seg::{Index, Key};
    let n = agents.len();
    let index_of = |id: u32| agents.binary_search_by_key(&id, |a| a.id).ok();
    let graph = match g.kind {
        GraphKind::Edges => {
            if g.k.is_some() {
                return Err(c.err(
                    &[Key("graph"), Key("k")],
                    Problem::NotApplicable {
                        when: "kind = \"edges\"",
                    },
                ));
            }
            let Some(edges) = &g.edges else {
                return Err(c.err(
                    &[Key("graph"), Key("edges")],
                    Problem::Missing {
                        when: "kind = \"edges\"",
                    },
                ));
            };
            let mut pairs = Vec::with_capacity(edges.len());
            for (e, [a, b]) in edges.iter().enumerate() {
                let at = |side| [Key("graph"), Key("edges"), Index(e), Index(side)];
                if a == b {
                    return Err(c.err(&at(0), Problem::SelfLoop { id: *a }));
                }
                let ia =
                    index_of(*a).ok_or_else(|| c.err(&at(0), Problem::UnknownAgent { id: *a }))?;
                let ib =
                    index_of(*b).ok_or_else(|| c.err(&at(1), Problem::UnknownAgent { id: *b }))?;
                pairs.push((ia, ib));
            }
            Graph::from_edges(n, pairs)
        }
        GraphKind::Ring | GraphKind::Complete => {
            let when = if g.kind == GraphKind::Ring {
                "kind = \"ring\""
            } else {
                "kind = \"complete\""
            };
            if g.edges.is_some() {
                return Err(c.err(
                    &[Key("graph"), Key("edges")],
                    Problem::NotApplicable { when },
                ));
            }
            if g.k.is_some() {
                return Err(c.err(&[Key("graph"), Key("k")], Problem::NotApplicable { when }));
            }
            if g.kind == GraphKind::Ring {
                Graph::ring(n)
            } else {
                Graph::complete(n)
            }
        }
        GraphKind::KNearest => {
            if g.edges.is_some() {
                return Err(c.err(
                    &[Key("graph"), Key("edges")],
                    Problem::NotApplicable {
                        when: "kind = \"k_nearest\"",
                    },
                ));
            }
            let k = g.k.ok_or_else(|| {
                c.err(
                    &[Key("graph"), Key("k")],
                    Problem::Missing {
                        when: "kind = \"k_nearest\"",
                    },
                )
            })?;
            if k == 0 || k >= n.max(2) {
                return Err(c.err(
                    &[Key("graph"), Key("k")],
                    Problem::OutOfRange {
                        rule: "inside [1, N-1]",
                        value: k as f64,
                    },
                ));
            }
            let offsets: Vec<[f64; 2]> = agents.iter().map(|a| a.offset).collect();
            Graph::k_nearest(&offsets, k)
        }
    };
    if n > 1 && !graph.is_connected() {
        return Err(c.err(
            &[Key("graph")],
            Problem::Disconnected {
                components: graph.components(),
                lambda2: graph.algebraic_connectivity(),
            },
        ));
    }
    Ok(graph)
}

/// An error's message followed by its causes, `: `-separated (the scenario error keeps the
/// map's error as text).
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}
