//! The world process: steps the vehicles in lockstep with the agents' commands.
//!
//! Tick k: publish every agent's sense sample, wake every agent, collect one command per
//! live agent for tick k, step. Waiting is event-driven on the world's listener; the timeout
//! only serves the watchdog (termination signals and vanished agents).

use crate::engine::WorldEngine;
use crate::event_log::EventLog;
use crate::fault_link::{apply_fault, drain_joins, tell_removed, wait_fault_done};
use crate::membership::Membership;
use crate::mission::MissionMonitor;
use crate::planner_link::MissionLink;
use crate::report::{FaultCause, LatencyReport, Outcome, RealtimeReport, RunReport};
use std::time::{Duration, Instant};
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::events::Signal;
use vtolflock_common::latency::{HopRecorder, LatencyError};
use vtolflock_common::messages::{
    CommandStatus, FaultCode, FaultRequestMsg, MAX_BEAMS, RunPhase, SENSE_FLAG_STOP,
    SENSE_FLAG_WELCOME, ScanMsg, SenseMsg, StatusMsg, is_removed, monotonic_ns,
};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::Mode;
use vtolflock_common::services::{self, ServiceError, Sizing, port_err};
use vtolflock_common::vehicle::Inputs;
use vtolflock_common::wake::{WakePlan, pin_to_cpu};

/// Real time: share of the period by which a tick's commands must be in.
const COMMAND_BUDGET: f64 = 0.8;

/// How long the world blocks before it checks on missing agents and termination requests.
pub(crate) const WATCHDOG: Duration = Duration::from_millis(20);

#[derive(Debug, Clone)]
pub struct WorldOptions {
    pub bootstrap_timeout: Duration,
    /// How long to wait for every agent's Ready before giving up.
    pub ready_timeout: Duration,
    /// A tick whose commands take longer than this (wall time) fails the run as hung.
    pub tick_timeout: Duration,
}

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Bootstrap(#[from] BootstrapError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("agents {missing:?} did not report ready within {timeout:?}")]
    NotReady {
        missing: Vec<u32>,
        timeout: Duration,
    },
    #[error("tick {tick}: no command from agents {missing:?} within {timeout:?}")]
    Hung {
        tick: u64,
        missing: Vec<u32>,
        timeout: Duration,
    },
    #[error("agent {id} failed at tick {tick} (see its log)")]
    AgentFailed { id: u32, tick: u64 },
    #[error(transparent)]
    Latency(#[from] LatencyError),
    #[error("mission map: {0}")]
    Map(#[from] vtolflock_common::map::MapFileError),
    #[error("the planner did not report ready within {0:?}")]
    PlannerNotReady(Duration),
    #[error("tick {tick}: no waypoint from the planner within {timeout:?}")]
    PlannerHung { tick: u64, timeout: Duration },
    #[error("cannot write the report to {path}: {detail}")]
    Report { path: String, detail: String },
    #[error(
        "tick {tick}: the launcher did not carry out the {kind} fault on {target} within {timeout:?}"
    )]
    FaultNotDone {
        tick: u64,
        kind: &'static str,
        target: String,
        timeout: Duration,
    },
}

/// Runs the world of run `run` to the end and leaves the report in the run directory.
///
/// # Errors
/// [`WorldError`]; a diverged run is not an error (it is the report's outcome).
pub fn run(run: &RunId, opts: &WorldOptions) -> Result<RunReport, WorldError> {
    let node = services::node::<services::Ipc>(run, Role::World)?;
    let _ = node.wait(Duration::ZERO);
    let (scenario, bootstrap) = receive_scenario(&node, opts.bootstrap_timeout)?;
    let realtime = scenario.mode == Mode::Realtime;
    let sizing = Sizing::of(&scenario);
    let plan = WakePlan::new(scenario.agents.len(), &scenario.transport);
    if let Some(cpu) = plan.world_cpu()
        && let Err(e) = pin_to_cpu(cpu)
    {
        tracing::warn!("world: cannot pin to CPU {cpu} ({e}); running unpinned");
    }
    let ids: Vec<u32> = scenario.agents.iter().map(|a| a.id).collect();
    let n = ids.len();

    let mut sense = Vec::with_capacity(n);
    let mut wake = Vec::with_capacity(n);
    for &id in &ids {
        sense.push(
            services::sense(&node, sizing, id)?
                .publisher_builder()
                .create()
                .map_err(|e| port_err("sense")(&e))?,
        );
        wake.push(
            services::agent_wake(&node, sizing, id)?
                .notifier_builder()
                .create()
                .map_err(|e| port_err("agent wake")(&e))?,
        );
    }
    let commands = services::command(&node, sizing)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err("command")(&e))?;
    let listener = services::world_wake(&node, sizing)?
        .listener_builder()
        .create()
        .map_err(|e| port_err("world wake")(&e))?;
    let status = services::status(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| port_err("status")(&e))?;
    let fault_requests = services::fault_request(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| port_err("fault")(&e))?;
    let mut mission = match &scenario.mission {
        Some(m) => Some(MissionLink {
            monitor: MissionMonitor::new(m, n)?,
            scans: services::scan(&node)?
                .publisher_builder()
                .create()
                .map_err(|e| port_err("scan")(&e))?,
            planner: services::planner_wake(&node)?
                .notifier_builder()
                .create()
                .map_err(|e| port_err("planner wake")(&e))?,
            waypoints: services::waypoint(&node, sizing)?
                .subscriber_builder()
                .create()
                .map_err(|e| port_err("waypoint")(&e))?,
            period: m.scan_period_ticks(scenario.rate_hz),
            goal: m.goal,
            stop_at_goal: m.stop_at_goal,
            planner_ready: false,
            pid: 0,
            lost: false,
            expected_at: None,
            events: Vec::new(),
            liveness: Duration::from_millis(scenario.liveness_deadline_ms),
            rate_hz: scenario.rate_hz,
            resync: false,
            alive_seen: false,
        }),
        None => None,
    };
    bootstrap.announce_ready()?;

    // Ready: one sentinel command (tick u64::MAX) per agent.
    let mut ready = vec![false; n];
    // From the Ready sentinels: the world watches these for liveness.
    let mut pids = vec![0i32; n];
    let deadline = Instant::now() + opts.ready_timeout;
    let all_ready = |ready: &[bool], mission: &Option<MissionLink>| {
        ready.iter().all(|r| *r) && mission.as_ref().is_none_or(|m| m.planner_ready)
    };
    let ticks = scenario.ticks();
    let expected = n + usize::from(mission.is_some());
    let report_status = |phase: RunPhase, tick: u64, time_s: f64, ready: usize, error_m: f64| {
        let _ = status.send_copy(StatusMsg {
            tick,
            ticks_total: ticks,
            sim_time_s: time_s,
            phase: phase as u32,
            ready: ready as u32,
            expected: expected as u32,
            _reserved: 0,
            formation_error_m: error_m,
        });
    };
    let count_ready = |ready: &[bool], mission: &Option<MissionLink>| {
        ready.iter().filter(|r| **r).count()
            + usize::from(mission.as_ref().is_some_and(|m| m.planner_ready))
    };
    let mut last_progress: Option<(Instant, usize)> = None;
    while !all_ready(&ready, &mission) {
        // Start-up progress for the launcher: on every change, and at least every 250 ms.
        let now_ready = count_ready(&ready, &mission);
        if last_progress.is_none_or(|(at, count)| {
            count != now_ready || at.elapsed() >= Duration::from_millis(250)
        }) {
            report_status(RunPhase::StartingUp, 0, 0.0, now_ready, f64::NAN);
            last_progress = Some((Instant::now(), now_ready));
        }
        while let Some(s) = commands.receive().map_err(|e| port_err("command")(&e))? {
            if let Ok(i) = ids.binary_search(&s.payload().agent_id) {
                ready[i] = true;
                pids[i] = s.payload().pid as i32;
            }
        }
        if let Some(m) = &mut mission {
            while let Some(w) = m
                .waypoints
                .receive()
                .map_err(|e| port_err("waypoint")(&e))?
            {
                if w.payload().tick == u64::MAX {
                    m.planner_ready = true;
                    m.pid = w.payload().pid as i32;
                }
            }
        }
        if all_ready(&ready, &mission) {
            break;
        }
        if mission.as_ref().is_some_and(|m| !m.planner_ready) && Instant::now() > deadline {
            return Err(WorldError::PlannerNotReady(opts.ready_timeout));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() || node.wait(Duration::ZERO).is_err() {
            let missing = ids
                .iter()
                .zip(&ready)
                .filter(|(_, r)| !**r)
                .map(|(id, _)| *id)
                .collect();
            return Err(WorldError::NotReady {
                missing,
                timeout: opts.ready_timeout,
            });
        }
        services::wait_events(
            &listener,
            |_| {},
            left.min(Duration::from_millis(100)),
            "world wake",
        )?;
    }

    let mut engine = WorldEngine::new(&scenario, scenario.reference_tracker());
    // Before tick 0: from here on a lost agent is removed, not a failed start-up.
    report_status(RunPhase::Ticking, 0, 0.0, expected, f64::NAN);
    // Real time holds each agent's newest command. Before its first one: hover thrust, not a
    // free fall (lockstep never reads this: every command of a tick is in before the step).
    let hover = Inputs {
        thrust: scenario.vehicle.gravity,
        moment: 0.0,
    };
    let mut inputs = vec![if realtime { hover } else { Inputs::default() }; n];
    // Real time: the tick of the command each agent's held input came from.
    let mut held_tick: Vec<Option<u64>> = vec![None; n];
    let mut answered = vec![false; n];
    let mut last_status = Instant::now();
    let status_every = Duration::from_millis(100);
    let mut outcome = Outcome::Completed;
    let spin = scenario.transport.spin();
    let mut members = Membership::new(n, pids);
    let mut command_hop = HopRecorder::new()?;
    let period = Duration::from_secs_f64(scenario.dt());
    let mut rt = RealtimeReport {
        misses: vec![0; n],
        overruns: 0,
        ticks: 0,
    };
    // Real time: the last tick at which anything came from each agent, late or not; an
    // agent that is slow is not frozen, one that says nothing is.
    let mut last_heard = vec![0u64; n];
    let mut tick_hop = HopRecorder::new()?;
    let freeze_deadline = Duration::from_millis(scenario.liveness_deadline_ms);
    let mut faults = EventLog::new(Some(&run.events_path()));
    let mut planner_events_logged = 0;
    let mut fault_seq = 0u64;
    let loop_started = Instant::now();
    let loop_started_ns = monotonic_ns();

    'ticks: for k in 0..ticks {
        for f in scenario.process_faults_at(k) {
            fault_seq += 1;
            tracing::info!(tick = k, kind = f.kind.as_str(), target = %f.target, "fault");
            // `process_faults_at` yields process faults only, and each has a code.
            let Ok(code) = FaultCode::try_from(f.kind) else {
                tracing::error!(tick = k, kind = f.kind.as_str(), "not a process fault");
                continue;
            };
            let request =
                FaultRequestMsg::new(fault_seq, k, code, f.target, f.wall_ms.unwrap_or(0));
            fault_requests
                .send_copy(request)
                .map_err(|e| port_err("fault")(&e))?;
            bootstrap.notify_launcher(Signal::Fault)?;
            wait_fault_done(&listener, &node, f, opts.tick_timeout)?;
            if let Some(event) = apply_fault(f, &scenario, &mut engine, &mut members, &mut mission)
            {
                faults.push(event);
            }
        }
        // Expected rejoins (scripted restarts and continues) happen at their tick exactly:
        // wait here for the newcomer's Ready, so the run stays the same every time.
        for i in members.expected_due(k) {
            let started = Instant::now();
            while !members.has_join(i) {
                drain_joins(&commands, &ids, &mut members, &engine)?;
                if members.has_join(i) {
                    break;
                }
                if started.elapsed() > opts.tick_timeout || node.wait(Duration::ZERO).is_err() {
                    tracing::warn!(
                        agent = ids[i],
                        tick = k,
                        "the restarted agent did not come back"
                    );
                    break;
                }
                services::wait_events(&listener, |_| {}, WATCHDOG, "world wake")?;
            }
        }
        for (i, event) in members.admit(k, &scenario, &mut engine) {
            tracing::info!(agent = ids[i], tick = k, "agent rejoined the flock");
            last_heard[i] = k;
            faults.push(event);
        }
        if let Some(m) = &mut mission
            && k % m.period == 0
            && let Some(target) = m.exchange(k, &engine, &listener, &node, opts.tick_timeout)?
        {
            engine.set_waypoint(target);
        }
        if let Some(m) = &mission {
            for e in &m.events[planner_events_logged..] {
                faults.note_planner(e);
            }
            planner_events_logged = m.events.len();
        }
        // Chains on other CPUs first: their wake-up takes longest to land, and they can run
        // while this CPU serves its own chain. Each chain's samples precede its Tick.
        // Real time: tick k starts at loop_start + k·dt (absolute, so lateness never drifts).
        let collect_deadline = if realtime {
            let start_at = loop_started + period.mul_f64(k as f64);
            // Socket timeouts have scheduler-tick granularity (ms); the tick start needs the
            // high-resolution timer: an absolute-deadline sleep, which cannot drift.
            sleep_until(loop_started_ns + (period.as_nanos() as u64).saturating_mul(k));
            if Instant::now() > start_at + period {
                rt.overruns += 1;
            }
            Some(start_at + period.mul_f64(COMMAND_BUDGET))
        } else {
            None
        };
        let tick_start_ns = monotonic_ns();
        let states = engine.states();
        let tracker = engine.tracker_state();
        for chain in plan.chains().iter().rev() {
            for &i in chain.iter().filter(|&&i| engine.alive()[i]) {
                let welcome = members.is_welcome(i);
                let msg = SenseMsg {
                    tick: k,
                    send_ns: monotonic_ns(),
                    agent_id: ids[i],
                    flags: if welcome { SENSE_FLAG_WELCOME } else { 0 },
                    state: states[i].to_array(),
                    removed: members.removed,
                    reference: tracker,
                };
                sense[i]
                    .loan_uninit()
                    .map_err(|e| port_err("sense")(&e))?
                    .write_payload(msg)
                    .send()
                    .map_err(|e| port_err("sense")(&e))?;
            }
            // The chain starts at its first member in the flock; a newcomer is woken on its
            // own (the chain goes round it this tick, it answers the world directly).
            let in_chain = |i: usize| engine.alive()[i] && !is_removed(&members.removed, i);
            if let Some(&head) = chain.iter().find(|&&i| in_chain(i)) {
                wake[head]
                    .notify_with_custom_event_id(Signal::Tick.id())
                    .map_err(|e| port_err("agent wake")(&e))?;
            }
            for &i in chain.iter().filter(|&&i| members.is_welcome(i)) {
                wake[i]
                    .notify_with_custom_event_id(Signal::Tick.id())
                    .map_err(|e| port_err("agent wake")(&e))?;
            }
        }
        let welcome_now: Vec<usize> = (0..n).filter(|&i| members.is_welcome(i)).collect();
        // Newcomers count for their neighbours from the next tick on, when their first
        // message (of this tick) is there to be read.
        members.welcomed();
        answered.iter_mut().for_each(|a| *a = false);
        let mut pending = engine.alive().iter().filter(|a| **a).count();
        let tick_started = Instant::now();
        while pending > 0 {
            if collect_deadline.is_some_and(|d| Instant::now() >= d) {
                break;
            }
            while let Some(s) = commands.receive().map_err(|e| port_err("command")(&e))? {
                let c = *s.payload();
                let Ok(i) = ids.binary_search(&c.agent_id) else {
                    continue;
                };
                if c.tick == u64::MAX {
                    members.request_join(i, c.pid as i32, engine.alive()[i]);
                    continue;
                }
                last_heard[i] = k;
                if realtime
                    && c.tick < k
                    && engine.alive()[i]
                    && held_tick[i].is_none_or(|t| c.tick > t)
                    && CommandStatus::from_u32(c.status) == Some(CommandStatus::Ok)
                {
                    // Late for its own tick, but the newest this agent has sent: hold it from
                    // now on instead of an older one (still a miss for tick k).
                    inputs[i] = Inputs {
                        thrust: c.thrust,
                        moment: c.moment,
                    };
                    held_tick[i] = Some(c.tick);
                    continue;
                }
                if c.tick != k || answered[i] || !engine.alive()[i] {
                    continue;
                }
                held_tick[i] = Some(k);
                command_hop.record_since(c.send_ns, monotonic_ns());
                match CommandStatus::from_u32(c.status) {
                    Some(CommandStatus::Ok) => {
                        inputs[i] = Inputs {
                            thrust: c.thrust,
                            moment: c.moment,
                        };
                        answered[i] = true;
                        pending -= 1;
                    }
                    Some(CommandStatus::Diverged) => {
                        outcome = Outcome::Diverged(engine.agent_diverged(i));
                        break 'ticks;
                    }
                    Some(CommandStatus::Failed) | None => {
                        return Err(WorldError::AgentFailed {
                            id: c.agent_id,
                            tick: k,
                        });
                    }
                }
            }
            if pending == 0 {
                break;
            }
            if let Some(d) = collect_deadline {
                // Poll until the commands are in or the budget is spent: a blocking wait's
                // timeout would overshoot a sub-millisecond budget by a scheduler tick.
                let left = d.saturating_duration_since(Instant::now());
                services::spin_then_wait(&listener, |_| {}, left, Duration::ZERO, "world wake")?;
                continue;
            }
            // NotifierDead: iceoryx2's dead-node cleanup (run by the launcher as it reaps a
            // child) found a notifier of a dead process: look at once, not at the watchdog.
            let mut node_died = false;
            let woke = services::spin_then_wait(
                &listener,
                |e| node_died |= Signal::from(e.id) == Signal::NotifierDead,
                spin,
                WATCHDOG,
                "world wake",
            )?;
            if node_died {
                tracing::debug!(tick = k, "world: a notifier died");
            }
            if woke == 0 || node_died {
                tracing::debug!(tick = k, pending, "world idle");
                // An agent whose process is gone will never answer, and one that has not
                // answered within the liveness deadline is taken as frozen: remove either at
                // this tick (the failsafe). A frozen agent is told so; if it is continued, it
                // asks to rejoin.
                let overdue = tick_started.elapsed() > freeze_deadline;
                // In a chain only the first member still owing its command can be frozen;
                // those after it are waiting for its hand-over.
                let blockers: Vec<usize> = plan
                    .chains()
                    .iter()
                    .filter_map(|c| {
                        c.iter().copied().find(|&i| {
                            engine.alive()[i] && !answered[i] && !welcome_now.contains(&i)
                        })
                    })
                    .chain(welcome_now.iter().copied())
                    .collect();
                let mut removed_now = false;
                for i in 0..n {
                    let dead = !services::pid_alive(members.pids[i]);
                    let frozen = overdue && blockers.contains(&i);
                    if engine.alive()[i] && !answered[i] && (dead || frozen) {
                        let cause = if dead {
                            FaultCause::Died
                        } else {
                            FaultCause::Frozen
                        };
                        let ms = tick_started.elapsed().as_secs_f64() * 1e3;
                        let event = members.remove(i, k, cause, ms, &scenario, &mut engine);
                        tell_removed(&sense[i], &wake[i], ids[i], k, &members);
                        pending -= 1;
                        tracing::warn!(
                            agent = ids[i],
                            tick = k,
                            detection_ms = ms,
                            connected = event.connected,
                            lambda2 = event.lambda2,
                            cause = ?event.cause,
                            "agent lost; removed from the flock"
                        );
                        faults.push(event);
                        let cleaned = node.try_cleanup_dead_nodes();
                        tracing::debug!(?cleaned, "dead nodes cleaned");
                        removed_now = true;
                    }
                }
                if removed_now {
                    // A chain may have stopped at the lost agent: wake whoever is next in
                    // line. A second wake-up of one already running is harmless: a token
                    // without a sample is dropped, and the data of tick k+1 depends only on
                    // tick k, which is complete before any sample of k+1 goes out.
                    for chain in plan.chains().iter().filter(|c| c.len() > 1) {
                        if let Some(&i) = chain.iter().find(|&&i| {
                            engine.alive()[i] && !answered[i] && !welcome_now.contains(&i)
                        }) {
                            let _ = wake[i].notify_with_custom_event_id(Signal::Tick.id());
                        }
                    }
                }
                if node.wait(Duration::ZERO).is_err() {
                    outcome = Outcome::Interrupted;
                    break 'ticks;
                }
                if tick_started.elapsed() > opts.tick_timeout {
                    let missing = ids
                        .iter()
                        .zip(&answered)
                        .filter(|(_, a)| !**a)
                        .map(|(id, _)| *id)
                        .collect();
                    return Err(WorldError::Hung {
                        tick: k,
                        missing,
                        timeout: opts.tick_timeout,
                    });
                }
            }
        }
        if realtime {
            // Missing commands: the last one is held (zero-order hold) and the miss counted;
            // a dead process is removed, and so is one silent for the liveness deadline.
            for i in 0..n {
                if !engine.alive()[i] || answered[i] {
                    continue;
                }
                rt.misses[i] += 1;
                let silent = k.saturating_sub(last_heard[i]);
                let dead = !services::pid_alive(members.pids[i]);
                if dead || silent >= scenario.liveness_deadline_ticks {
                    let cause = if dead {
                        FaultCause::Died
                    } else {
                        FaultCause::Frozen
                    };
                    let ms = silent as f64 * scenario.dt() * 1e3;
                    let mut event = members.remove(i, k, cause, ms, &scenario, &mut engine);
                    tell_removed(&sense[i], &wake[i], ids[i], k, &members);
                    event.detection_ticks = silent;
                    faults.push(event);
                }
            }
        }
        tick_hop.record_since(tick_start_ns, monotonic_ns());
        if let Err(d) = engine.step(&inputs) {
            outcome = Outcome::Diverged(d);
            break;
        }
        if let Some(m) = &mut mission
            && m.monitor
                .observe(engine.time(), engine.states(), engine.offsets())
            && m.stop_at_goal
        {
            break;
        }
        if k % 256 == 0 && last_status.elapsed() >= status_every {
            last_status = Instant::now();
            report_status(
                RunPhase::Ticking,
                k + 1,
                engine.time(),
                expected,
                engine.formation_error(),
            );
            if node.wait(Duration::ZERO).is_err() {
                outcome = Outcome::Interrupted;
                break;
            }
        }
    }

    // Stop the planner (a frame of tick u64::MAX) and the agents (a sense sample flagged STOP).
    if let Some(m) = &mission
        && let Ok(sample) = m.scans.loan_uninit()
    {
        let stop = ScanMsg {
            tick: u64::MAX,
            send_ns: monotonic_ns(),
            time_s: engine.time(),
            pose: [0.0; 3],
            waypoint: [0.0; 2],
            beam_count: 0,
            flags: 0,
            ranges: [0.0; MAX_BEAMS],
        };
        let _ = sample.write_payload(stop).send();
        let _ = m.planner.notify_with_custom_event_id(Signal::Scan.id());
    }
    for (i, publisher) in sense.iter().enumerate() {
        let msg = SenseMsg {
            tick: engine.tick(),
            send_ns: monotonic_ns(),
            agent_id: ids[i],
            flags: SENSE_FLAG_STOP,
            state: engine.states()[i].to_array(),
            removed: members.removed,
            reference: [0.0; 6],
        };
        if let Ok(s) = publisher.loan_uninit() {
            let _ = s.write_payload(msg).send();
        }
    }
    for w in &wake {
        let _ = w.notify_with_custom_event_id(Signal::Tick.id());
    }
    report_status(
        RunPhase::Finished,
        engine.tick(),
        engine.time(),
        expected,
        engine.formation_error(),
    );
    let loop_wall = loop_started.elapsed();
    let mut report = engine.finish(outcome);
    report.tick_loop_wall_s = loop_wall.as_secs_f64();
    if let Some(m) = &mut mission {
        report.planner_faults = std::mem::take(&mut m.events);
    }
    report.mission = mission.map(|m| m.monitor.summary());
    report.faults = faults.into_events();
    if realtime {
        rt.ticks = report.ticks;
        report.realtime = Some(rt);
    }
    report.latency = Some(LatencyReport {
        command: Some(command_hop.stats()),
        tick: Some(tick_hop.stats()),
        ..LatencyReport::default()
    });
    write_report(run, &report)?;
    Ok(report)
}

/// Written to a temporary name and renamed, so the launcher never reads half a report.
fn write_report(run: &RunId, report: &RunReport) -> Result<(), WorldError> {
    let path = run.report_path();
    let err = |detail: String| WorldError::Report {
        path: path.display().to_string(),
        detail,
    };
    let bytes = postcard::to_allocvec(report).map_err(|e| err(e.to_string()))?;
    vtolflock_common::run::write_private(&path, &bytes).map_err(|e| err(e.to_string()))
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute; returns at once if past).
fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; TIMER_ABSTIME with CLOCK_MONOTONIC; EINTR just returns early,
    // and the caller's next check handles it.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}
