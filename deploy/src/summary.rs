//! The run summary: a stable JSON contract (documented in the README) and its text form.

use serde::Serialize;
use std::collections::BTreeMap;
use vtolflock_common::scenario::Scenario;
use vtolflock_world::report::{FaultCause, Outcome, RunReport};

#[derive(Debug, Serialize)]
pub struct FinalState {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub vx: f64,
    pub vy: f64,
    pub omega: f64,
}

#[derive(Debug, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub mode: &'static str,
    /// `processes` (vtolflock run) or `in-process` (vtolflock sim).
    pub runner: &'static str,
    /// The iceoryx2 service type the processes ran on (`ipc` or `ipc-futex`); null in-process.
    pub transport: Option<&'static str>,
    /// Where the sense records, terms and commands went (`ports` or `table`); null
    /// in-process.
    pub samples: Option<&'static str>,
    /// How the processes woke each other (`chain`, `broadcast` or `gang`, as `auto`
    /// resolved for this N and machine); null in-process.
    pub wake: Option<&'static str>,
    pub agents: usize,
    /// One per agent, ascending id; in-process runs repeat the simulator's own pid.
    pub agent_pids: Vec<u32>,
    pub world_pid: u32,
    /// The first planner process (missions run as processes); null otherwise.
    pub planner_pid: Option<u32>,
    /// The run's iceoryx2 namespace id (`vtf_<run_id>_` in /dev/shm); null in-process.
    pub run_id: Option<String>,
    pub rate_hz: f64,
    pub ticks: u64,
    pub sim_time_s: f64,
    /// The whole command, start-up and clean-up included, s.
    pub wall_time_s: f64,
    /// The tick loop alone, from the first tick to the last, s.
    pub tick_loop_wall_s: f64,
    /// Outside the tick loop: start-up (spawning, scenario hand-over, waiting for every
    /// process to be ready) and the end (reaping, clean-up): wall_time_s − tick_loop_wall_s, s.
    pub startup_wall_s: f64,
    /// sim_time_s / tick_loop_wall_s: how much faster than real time the ticks ran (null
    /// when the loop took no measurable time).
    pub real_time_factor: Option<f64>,
    pub lambda2: f64,
    /// `completed`, `diverged`, `interrupted` or `failed`.
    pub outcome: &'static str,
    /// Why a `failed` run could not go on (a process lost during start-up, the world
    /// killed); null otherwise. The figures of a failed run are what the launcher knew:
    /// ticks reached, the events the world had logged, the last formation error.
    pub failure: Option<String>,
    pub diverged_at_s: Option<f64>,
    pub divergence: Option<String>,
    pub formation_error_final: f64,
    /// Keys "5", "10", "20" (seconds), where the run reached them.
    pub formation_error_at: BTreeMap<String, f64>,
    pub centroid_error_final: Option<f64>,
    pub velocity_disagreement_final: f64,
    /// Keys "0.05", "0.01" and "0.001" (metres): seconds, or null if never for good.
    pub time_to_formation: BTreeMap<String, Option<f64>>,
    /// Null for a failed run (no final states).
    pub final_state_hash: Option<String>,
    pub final_states: Vec<FinalState>,
    /// With a `[mission]`: {goal_reached, time_to_goal_s, min_clearance_m, collisions,
    /// path_length_m, refused_steps}; null otherwise.
    pub mission: Option<vtolflock_world::mission::MissionSummary>,
    /// Agents lost and taken back during the run: [{agent_id, cause (died, frozen,
    /// restarted, rejoined), tick, at_s, detection_ms, detection_ticks, survivors, connected,
    /// lambda2}]; the formation figures above are over the agents in the flock at the end.
    pub faults: Vec<vtolflock_world::report::FaultEvent>,
    /// The planner lost and taken back: [{cause, tick, at_s, detection_ms}].
    pub planner_faults: Vec<vtolflock_world::report::PlannerEvent>,
    /// Processes the launcher started again: [{role, old_pid, new_pid, reason (policy,
    /// scripted), at_wall_s}]; empty in-process.
    pub restarts: Vec<crate::launcher::Restart>,
    /// Scripted process faults carried out: [{tick, at_s, kind, target, pid}], in order;
    /// a fault planned after the world was killed is not here (in-process: every scripted
    /// process fault, pid null).
    pub injected_faults: Vec<crate::launcher::Injected>,
    /// {dropped_non_finite, ignored_strangers, link_dropped, link_delayed,
    /// rejoin_requests, stale_neighbour_ticks, samples_lost}, summed over the agents
    /// (processes: from the agents that exited cleanly; samples_lost also the world's, and
    /// only on the sample table), and clamped_commands: commands the actuator limits clamped.
    pub counters: CountersSummary,
    /// Per hop (`sense`, `neighbour`, `command`, `tick`): {count, p50_us, p90_us, p99_us,
    /// p999_us, max_us}; null in-process.
    pub latency: Option<vtolflock_world::report::LatencyReport>,
    /// CPU time per tick, µs, from the end of the first tick on: {world_us_per_tick,
    /// agent_us_per_tick (mean), agent_max_us_per_tick}; null in-process.
    pub cpu: Option<vtolflock_world::report::CpuReport>,
    /// Real-time runs: {misses (per agent id), total_misses, miss_rate, overruns,
    /// warmup_ticks}; else null.
    pub realtime: Option<RealtimeSummary>,
    /// `run --verify`: {sim_final_state_hash, matches}, the in-process simulator's run of the
    /// same scenario beside this one; null otherwise.
    pub verify: Option<VerifySummary>,
    /// Multi-host runs (`run --host`): every agent with its host; null on one host.
    pub hosts: Option<Vec<AgentHost>>,
    /// Multi-host runs: the world host's bridge (traffic, network hop, round trip, CPU, RSS).
    pub bridge: Option<vtolflock_bridge::process::BridgeReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct VerifySummary {
    pub sim_final_state_hash: String,
    /// Final-state hash and every final state bit-identical.
    pub matches: bool,
}

#[derive(Debug, Serialize)]
pub struct CountersSummary {
    #[serde(flatten)]
    pub agents: vtolflock_world::report::AgentCounters,
    pub clamped_commands: u64,
}

#[derive(Debug, Serialize)]
pub struct RealtimeSummary {
    /// Ticks whose command missed its deadline, by agent id.
    pub misses: BTreeMap<String, u64>,
    pub total_misses: u64,
    /// total_misses / (ticks against the clock · agents).
    pub miss_rate: f64,
    /// Ticks the world itself started more than a period late.
    pub overruns: u64,
    /// The first ticks, collected as in lockstep before the clock started: no deadline, so
    /// never a miss.
    pub warmup_ticks: u64,
}

/// Multi-host runs: one agent and the host it ran on.
#[derive(Debug, Clone, Serialize)]
pub struct AgentHost {
    pub id: u32,
    pub host: String,
}

pub struct RunContext {
    pub runner: &'static str,
    pub agent_pids: Vec<u32>,
    pub world_pid: u32,
    pub planner_pid: Option<u32>,
    pub run_id: Option<String>,
    pub wall_time_s: f64,
    pub restarts: Vec<crate::launcher::Restart>,
    pub injected: Vec<crate::launcher::Injected>,
    /// The wake-up the processes were handed ([`crate::launcher::Launched::wake`]); `None`
    /// in-process.
    pub wake: Option<vtolflock_common::wake::WakeStrategy>,
}

#[must_use]
pub fn build(s: &Scenario, r: &RunReport, ctx: RunContext) -> Summary {
    let outcome = r.outcome.name();
    let (diverged_at_s, divergence) = match &r.outcome {
        Outcome::Diverged(d) => (Some(d.at_s), Some(d.to_string())),
        _ => (None, None),
    };
    let failure = match &r.outcome {
        Outcome::Failed(cause) => Some(cause.clone()),
        _ => None,
    };
    Summary {
        scenario: s.name.clone(),
        mode: s.mode.as_str(),
        runner: ctx.runner,
        transport: (ctx.runner == "processes").then(|| s.transport.kind.as_str()),
        samples: (ctx.runner == "processes").then(|| s.transport.samples.as_str()),
        wake: ctx.wake.map(vtolflock_common::wake::WakeStrategy::as_str),
        agents: s.agents.len(),
        agent_pids: ctx.agent_pids,
        world_pid: ctx.world_pid,
        planner_pid: ctx.planner_pid,
        run_id: ctx.run_id,
        rate_hz: s.rate_hz,
        ticks: r.ticks,
        sim_time_s: r.sim_time_s,
        wall_time_s: ctx.wall_time_s,
        tick_loop_wall_s: r.tick_loop_wall_s,
        startup_wall_s: (ctx.wall_time_s - r.tick_loop_wall_s).max(0.0),
        real_time_factor: (r.tick_loop_wall_s > 0.0).then(|| r.sim_time_s / r.tick_loop_wall_s),
        lambda2: s.graph.algebraic_connectivity(),
        outcome,
        failure,
        diverged_at_s,
        divergence,
        formation_error_final: r.metrics.formation_error_final,
        formation_error_at: r.metrics.formation_error_at_keyed(),
        centroid_error_final: r.metrics.centroid_error_final,
        velocity_disagreement_final: r.metrics.velocity_disagreement_final,
        time_to_formation: r.metrics.time_to_formation_keyed(),
        final_state_hash: (!r.final_states.is_empty()).then(|| r.final_state_hash()),
        final_states: r
            .final_states
            .iter()
            .map(|(id, s)| FinalState {
                id: *id,
                x: s.x,
                y: s.y,
                theta: s.theta,
                vx: s.vx,
                vy: s.vy,
                omega: s.omega,
            })
            .collect(),
        mission: r.mission.clone(),
        faults: r.faults.clone(),
        planner_faults: r.planner_faults.clone(),
        restarts: ctx.restarts,
        injected_faults: ctx.injected,
        counters: CountersSummary {
            agents: r.counters.unwrap_or_default(),
            clamped_commands: r.clamped_commands.iter().sum(),
        },
        latency: r.latency.clone(),
        cpu: r.cpu,
        verify: None,
        hosts: None,
        bridge: None,
        realtime: r.realtime.as_ref().map(|rt| {
            let total: u64 = rt.misses.iter().sum();
            RealtimeSummary {
                misses: s
                    .agents
                    .iter()
                    .zip(&rt.misses)
                    .map(|(a, m)| (a.id.to_string(), *m))
                    .collect(),
                total_misses: total,
                miss_rate: total as f64 / (rt.ticks.max(1) as f64 * s.agents.len().max(1) as f64),
                overruns: rt.overruns,
                warmup_ticks: rt.warmup_ticks,
            }
        }),
    }
}

impl Summary {
    /// The human-readable form printed by `run` and `sim` in text mode.
    #[must_use]
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut o = String::new();
        let opt = |v: Option<f64>, unit: &str| {
            v.map_or("never".to_string(), |x| format!("{x:.3} {unit}"))
        };
        let _ = writeln!(
            o,
            "scenario       {} ({}, {}{}, {} agents, {} Hz)",
            self.scenario,
            self.mode,
            self.runner,
            self.transport
                .map(|t| format!(" on {t}"))
                .unwrap_or_default()
                + match self.samples {
                    Some("table") => ", samples in a table",
                    _ => "",
                }
                + &self
                    .wake
                    .map(|w| format!(", {w} wake-ups"))
                    .unwrap_or_default(),
            self.agents,
            self.rate_hz
        );
        let _ = writeln!(
            o,
            "outcome        {}{}",
            self.outcome,
            self.divergence
                .as_ref()
                .or(self.failure.as_ref())
                .map(|d| format!(": {d}"))
                .unwrap_or_default()
        );
        let speed = self
            .real_time_factor
            .map_or("unmeasured".to_string(), |f| format!("{f:.1}x real time"));
        let _ = writeln!(
            o,
            "time           {:.3} s simulated in {:.3} s of tick loop ({speed}), {} ticks",
            self.sim_time_s, self.tick_loop_wall_s, self.ticks
        );
        let _ = writeln!(
            o,
            "                 start-up and clean-up {:.3} s, {:.3} s wall in all",
            self.startup_wall_s, self.wall_time_s
        );
        let _ = writeln!(o, "graph          lambda2 = {:.4}", self.lambda2);
        if self.formation_error_final.is_finite() {
            let _ = writeln!(
                o,
                "formation      error {:.3e} m at the end",
                self.formation_error_final
            );
        } else {
            let _ = writeln!(o, "formation      error unknown (the run was lost)");
        }
        let mut at: Vec<(&String, &f64)> = self.formation_error_at.iter().collect();
        at.sort_by(|a, b| {
            a.0.parse::<f64>()
                .unwrap_or(0.0)
                .total_cmp(&b.0.parse::<f64>().unwrap_or(0.0))
        });
        for (t, e) in at {
            let _ = writeln!(o, "                 at t = {t:>2} s: {e:.3e} m");
        }
        for (thr, t) in self.time_to_formation.iter().rev() {
            let _ = writeln!(
                o,
                "                 below {thr} m for good from {}",
                opt(*t, "s")
            );
        }
        let _ = writeln!(
            o,
            "centroid       error {}",
            self.centroid_error_final
                .map_or("n/a (no reference)".into(), |e| format!("{e:.3e} m"))
        );
        if self.velocity_disagreement_final.is_finite() {
            let _ = writeln!(
                o,
                "velocities     disagreement {:.3e} m/s",
                self.velocity_disagreement_final
            );
        }
        if let Some(rt) = &self.realtime {
            let _ = writeln!(
                o,
                "deadlines      {} missed commands ({:.4} % of agent-ticks), {} world overruns, \
                 after {} warm-up ticks",
                rt.total_misses,
                100.0 * rt.miss_rate,
                rt.overruns,
                rt.warmup_ticks
            );
        }
        if let Some(l) = &self.latency {
            for (hop, h) in [
                ("sense", l.sense),
                ("neighbour", l.neighbour),
                ("command", l.command),
                ("tick", l.tick),
                ("network", l.network),
            ] {
                if let Some(h) = h {
                    let _ = writeln!(
                        o,
                        "latency        {hop:<9} p50 {:7.1} us  p99 {:7.1} us  max {:8.1} us  ({} samples)",
                        h.p50_us, h.p99_us, h.max_us, h.count
                    );
                }
            }
        }
        if let Some(c) = &self.cpu {
            let us = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
            let _ = writeln!(
                o,
                "cpu per tick   world {} us, agents {} us mean, {} us max",
                us(c.world_us_per_tick),
                us(c.agent_us_per_tick),
                us(c.agent_max_us_per_tick)
            );
        }
        for f in &self.faults {
            let what = match f.cause {
                FaultCause::Died => "died",
                FaultCause::Frozen => "froze",
                FaultCause::Restarted => "restarted",
                FaultCause::Rejoined => "rejoined",
            };
            let _ = writeln!(
                o,
                "fault          agent {} {what} at t = {:.3} s (tick {}), detected in {:.1} ms; flock {:?}, connected {}, lambda2 = {:.4}",
                f.agent_id, f.at_s, f.tick, f.detection_ms, f.survivors, f.connected, f.lambda2
            );
        }
        for f in &self.planner_faults {
            let _ = writeln!(
                o,
                "fault          planner {} at t = {:.3} s (tick {}), detected in {:.1} ms",
                f.cause, f.at_s, f.tick, f.detection_ms
            );
        }
        for f in &self.injected_faults {
            let _ = writeln!(
                o,
                "injected       {} {} at t = {:.3} s (tick {}){}",
                f.kind,
                f.target,
                f.at_s,
                f.tick,
                f.pid.map_or(String::new(), |p| format!(", pid {p}"))
            );
        }
        for r in &self.restarts {
            let _ = writeln!(
                o,
                "restart        {} (pid {} -> {}, {}) at {:.2} s wall",
                r.role, r.old_pid, r.new_pid, r.reason, r.at_wall_s
            );
        }
        let c = &self.counters;
        if c.agents != vtolflock_world::report::AgentCounters::default() || c.clamped_commands > 0 {
            let _ = writeln!(
                o,
                "counters       {} non-finite dropped, {} from strangers, {} lost and {} delayed by link faults, {} clamped commands, {} rejoin requests, {} stale neighbour ticks, {} samples lost in the table",
                c.agents.dropped_non_finite,
                c.agents.ignored_strangers,
                c.agents.link_dropped,
                c.agents.link_delayed,
                c.clamped_commands,
                c.agents.rejoin_requests,
                c.agents.stale_neighbour_ticks,
                c.agents.samples_lost
            );
        }
        if let Some(m) = &self.mission {
            let _ = writeln!(
                o,
                "mission        goal {} {}, {} collisions, min clearance {:.3} m, path {:.2} m, {} refused planner steps",
                if m.goal_reached {
                    "reached"
                } else {
                    "NOT reached"
                },
                m.time_to_goal_s
                    .map_or(String::new(), |t| format!("at {t:.2} s")),
                m.collisions,
                m.min_clearance_m,
                m.path_length_m,
                m.refused_steps
            );
        }
        let _ = writeln!(
            o,
            "processes      world pid {}, agent pids {:?}",
            self.world_pid, self.agent_pids
        );
        if let Some(hosts) = &self.hosts {
            let mut names: Vec<&str> = hosts.iter().map(|a| a.host.as_str()).collect();
            names.dedup();
            names.sort_unstable();
            names.dedup();
            for name in names {
                let ids: Vec<u32> = hosts
                    .iter()
                    .filter(|a| a.host == name)
                    .map(|a| a.id)
                    .collect();
                let _ = writeln!(o, "host           {name}: agents {ids:?}");
            }
        }
        if let Some(b) = &self.bridge {
            let hop = |h: &Option<vtolflock_common::latency::HopStats>| {
                h.map_or("-".to_string(), |h| {
                    format!(
                        "p50 {:7.1} us  p99 {:8.1} us  ({} samples)",
                        h.p50_us, h.p99_us, h.count
                    )
                })
            };
            let _ = writeln!(o, "bridge         network  {}", hop(&b.network));
            let _ = writeln!(
                o,
                "bridge         round trip (sense out, command back) {}",
                hop(&b.round_trip)
            );
            let _ = writeln!(
                o,
                "bridge         {} batches out, {} in, {} KiB out, CPU {} ms, max RSS {} KiB{}",
                b.batches_out,
                b.batches_in,
                b.bytes_out / 1024,
                b.cpu_ms,
                b.max_rss_kib,
                if b.lost.is_empty() {
                    String::new()
                } else {
                    format!(", lost hosts {:?}", b.lost)
                }
            );
        }
        let _ = writeln!(
            o,
            "final state    {}",
            self.final_state_hash
                .as_ref()
                .map_or("unknown (the run was lost)".to_string(), |h| format!(
                    "hash {h}"
                ))
        );
        if let Some(v) = &self.verify {
            let _ = writeln!(
                o,
                "verify         vtolflock sim gives hash {}: {}",
                v.sim_final_state_hash,
                if v.matches {
                    "bit-identical"
                } else {
                    "MISMATCH"
                }
            );
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::scenario::Overrides;

    /// Issue 14, item 8: the real-time factor is the tick loop's; start-up is reported
    /// beside it (it was folded in: "0.0x real time" for a short run with a long start-up).
    #[test]
    fn the_real_time_factor_is_the_tick_loops_and_start_up_is_reported_apart() {
        let s = Scenario::paper()
            .expect("paper")
            .with_overrides(&Overrides {
                duration_s: Some(0.5),
                ..Default::default()
            })
            .expect("0.5 s");
        let mut report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        // 0.5 s simulated in 0.25 s of tick loop, inside 10.25 s of wall time.
        report.tick_loop_wall_s = 0.25;
        let summary = build(
            &s,
            &report,
            RunContext {
                runner: "processes",
                agent_pids: vec![1; s.agents.len()],
                world_pid: 1,
                planner_pid: None,
                run_id: None,
                wall_time_s: 10.25,
                restarts: Vec::new(),
                injected: Vec::new(),
                wake: None,
            },
        );
        let text = summary.to_text();
        assert!(text.contains("(2.0x real time)"), "{text}");
        assert!(text.contains("start-up and clean-up 10.000 s"), "{text}");
        let json = serde_json::to_value(&summary).expect("json");
        assert_eq!(json["real_time_factor"], 2.0, "{json}");
        assert_eq!(json["tick_loop_wall_s"], 0.25, "{json}");
        assert_eq!(json["startup_wall_s"], 10.0, "{json}");
        assert_eq!(json["wall_time_s"], 10.25, "{json}");
    }
}
