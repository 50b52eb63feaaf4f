//! The world process: moves bytes between iceoryx2 and the [`WorldMachine`], which makes
//! every decision of the tick protocol. This loop only publishes what the machine says,
//! notifies whom it says, waits as it says, and hands back what arrived.

use crate::event_log::EventLog;
use crate::protocol::{Wait, WorldAction, WorldError, WorldInput, WorldMachine, WorldTimeouts};
use crate::record::snapshot::Snapshotter;
use crate::record::{RecordError, RecordOptions, Recorder};
use crate::report::RunReport;
use crate::wake_order;
use std::time::Duration;
use vtolflock_common::bootstrap::{BootstrapError, receive_scenario};
use vtolflock_common::cpu::TickCpu;
use vtolflock_common::events::Signal;
use vtolflock_common::gang::{Gang, MAX_GANGS, groups_in};
use vtolflock_common::mailbox::{Channels, Inbox, Outbox, SampleTable};
use vtolflock_common::messages::{CommandMsg, SenseMsg, monotonic_ns};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{self, EventPorts, PubSubPorts, ServiceError, Sizing, port_err};
use vtolflock_common::spin::AdaptiveSpin;
use vtolflock_common::transport::TransportService;
use vtolflock_common::wake::pin_to_cpu;

#[derive(Debug, Clone)]
pub struct WorldOptions {
    pub bootstrap_timeout: Duration,
    /// How long to wait for every agent's Ready before giving up.
    pub ready_timeout: Duration,
    /// A tick whose commands take longer than this (wall time) fails the run as hung.
    pub tick_timeout: Duration,
    /// Record the run to MCAP (`run --record`).
    pub record: Option<RecordOptions>,
    /// Test hook: at this tick stop doing anything (a world hung outside its loop's waits,
    /// deaf to SIGTERM), for the launcher's silence check.
    pub test_hang_at_tick: Option<u64>,
}

/// How long the world blocks before it checks on missing agents and termination requests.
pub const WATCHDOG: Duration = Duration::from_millis(20);

#[derive(Debug, thiserror::Error)]
pub enum WorldProcessError {
    #[error(transparent)]
    Bootstrap(#[from] BootstrapError),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Protocol(#[from] WorldError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("cannot open the gang wake-up segment: {0}")]
    Gang(std::io::Error),
    #[error("cannot open the run's sample table: {0}")]
    Table(std::io::Error),
    #[error("cannot write the report to {path}: {detail}")]
    Report { path: String, detail: String },
}

/// Runs the world of run `run` to the end and leaves the report in the run directory.
///
/// # Errors
/// [`WorldProcessError`]; a diverged run is not an error (it is the report's outcome).
pub fn run<S: TransportService>(
    run: &RunId,
    opts: &WorldOptions,
) -> Result<RunReport, WorldProcessError> {
    let node = services::node::<S>(run, Role::World)?;
    let _ = node.wait(Duration::ZERO);
    let (scenario, bootstrap) = receive_scenario(&node, opts.bootstrap_timeout)?;
    let sizing = Sizing::of(&scenario);
    let timeouts = WorldTimeouts {
        ready_ns: opts.ready_timeout.as_nanos() as u64,
        tick_ns: opts.tick_timeout.as_nanos() as u64,
        watchdog_ns: WATCHDOG.as_nanos() as u64,
    };
    let mut machine = WorldMachine::new(&scenario, timeouts, monotonic_ns())?;
    // Before the pin, while this thread may still use every CPU the process may: the
    // recorder's writer thread goes to those the chains leave free (N = 5 on 2 CPUs: one
    // chain, so the whole second CPU), else anywhere, never queued behind the world alone.
    let mut recorder = match &opts.record {
        Some(o) => Some(Recorder::create_beside(
            &scenario,
            o.clone(),
            &machine.plan().pinned_cpus(),
        )?),
        None => None,
    };
    if let Some(cpu) = machine.plan().world_cpu()
        && let Err(e) = pin_to_cpu(cpu)
    {
        tracing::warn!("world: cannot pin to CPU {cpu} ({e}); running unpinned");
    }
    let ids: Vec<u32> = scenario.agents.iter().map(|a| a.id).collect();
    let table = SampleTable::open_if_used(run, &scenario).map_err(WorldProcessError::Table)?;
    let channels = Channels {
        node: &node,
        sizing,
        table: table.as_ref(),
    };
    let mut sense: Vec<Outbox<'_, S, SenseMsg>> = Vec::with_capacity(ids.len());
    let mut wake = Vec::with_capacity(ids.len());
    let mut commands: Vec<Inbox<'_, S, CommandMsg>> = Vec::with_capacity(ids.len());
    for (index, &id) in ids.iter().enumerate() {
        commands.push(channels.command_in(index, id)?);
        sense.push(channels.sense_out(index, id)?);
        wake.push(services::agent_wake(&node, sizing, id)?.notifier()?);
    }
    let listener = services::world_wake(&node, sizing)?.listener()?;
    let gang = match machine.plan().is_gang() {
        true => Some(Gang::open(run).map_err(WorldProcessError::Gang)?),
        false => None,
    };
    // Gang: the groups woken by this drain of actions, one bit each, and the count of
    // answers before the command ports were last read.
    let mut due_gangs: u64 = 0;
    // Gang: the turns each group's coming wake-up hands out ([`Gang::due`]).
    let mut turns = [0_u32; MAX_GANGS];
    let mut arrivals_before_read: u32 = 0;
    let status = services::status(&node)?.publisher()?;
    let fault_requests = services::fault_request(&node)?.publisher()?;
    let mission_ports = match &scenario.mission {
        Some(_) => Some((
            services::scan(&node)?.publisher()?,
            services::planner_wake(&node)?.notifier()?,
            services::waypoint(&node, sizing)?.subscriber()?,
        )),
        None => None,
    };
    let snapshots = services::snapshot(&node)?.publisher()?;
    let mut snap = Snapshotter::new(&scenario);
    bootstrap.announce_ready()?;

    let mut events = EventLog::new(Some(&run.events_path()));
    // Sized for the busiest tick (every sample, every wake-up, the stop): no growth per tick.
    let mut out: Vec<WorldAction> = Vec::with_capacity(4 * ids.len() + 16);
    let mut gone: Vec<i32> = Vec::new();
    machine.start(monotonic_ns(), &mut out);
    if let Some(r) = &mut recorder {
        r.observe(&machine, None, &out, monotonic_ns());
    }
    let mut waits: u64 = 0;
    let mut cpu = TickCpu::new();
    let mut adaptive = AdaptiveSpin::new(scenario.transport.spin());
    loop {
        cpu.start_after_first(machine.tick());
        if let Some(g) = &gang {
            let mut due = 0_u64;
            for (action, group) in wake_order::first_part(machine.plan(), &out) {
                match action {
                    WorldAction::Sense { index, msg } => publish_sense(&sense[*index], msg)?,
                    WorldAction::WakeAgent { .. } => {
                        due |= 1 << group;
                        turns[group] += 1;
                    }
                    _ => {}
                }
            }
            groups_in(due).for_each(|group| {
                g.due(group, std::mem::take(&mut turns[group]));
                g.wake_one_to_relay(group);
            });
        }
        // Read in place, then cleared: the actions are 256 bytes each.
        for action in wake_order::rest(machine.plan(), &out) {
            match action {
                WorldAction::Sense { index, msg } => publish_sense(&sense[*index], msg)?,
                WorldAction::WakeAgent { index } => match machine.plan().gang_of(*index) {
                    // A gang member takes its group's next bump, below, as its turn.
                    Some(g) => {
                        due_gangs |= 1 << g;
                        turns[g] += 1;
                    }
                    None => {
                        let _ = wake[*index].notify_with_custom_event_id(Signal::Tick.id());
                    }
                },
                WorldAction::Scan => {
                    if let Some((scans, _, _)) = &mission_ports {
                        let msg = vtolflock_common::messages::ScanMsg {
                            send_ns: monotonic_ns(),
                            ..*machine.scan()
                        };
                        scans
                            .loan_uninit()
                            .map_err(|e| port_err("scan")(&e))?
                            .write_payload(msg)
                            .send()
                            .map_err(|e| port_err("scan")(&e))?;
                    }
                }
                WorldAction::WakePlanner => {
                    if let Some((_, planner, _)) = &mission_ports {
                        let _ = planner.notify_with_custom_event_id(Signal::Scan.id());
                    }
                }
                WorldAction::FaultRequest(req) => {
                    fault_requests
                        .send_copy(*req)
                        .map_err(|e| port_err("fault")(&e))?;
                    bootstrap.notify_launcher(Signal::Fault)?;
                }
                WorldAction::Status(m) => {
                    let _ = status.send_copy(*m);
                }
                WorldAction::CleanupDeadNodes => {
                    let cleaned = node.try_cleanup_dead_nodes();
                    tracing::debug!(?cleaned, "dead nodes cleaned");
                }
                WorldAction::Log(e) => events.append(e),
            }
        }
        out.clear();
        if let Some(g) = &gang {
            // The groups on the world's own CPU: the others were woken first, above.
            groups_in(due_gangs).for_each(|group| {
                g.due(group, std::mem::take(&mut turns[group]));
                g.wake(group);
            });
            due_gangs = 0;
        }
        let now = monotonic_ns();
        if snap.due(now) {
            publish_snapshot(&snapshots, snap.fill(&machine, now));
        }
        if opts.test_hang_at_tick == Some(machine.tick()) {
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
        let wait = machine.wait(now);
        let (until_ns, max_spin) = match wait {
            Wait::Finished => break,
            Wait::Sleep { until_ns } => {
                sleep_until(until_ns);
                step(
                    &mut machine,
                    &mut recorder,
                    &mut snap,
                    WorldInput::Timeout { gone: &[] },
                    monotonic_ns(),
                    &mut out,
                )?;
                continue;
            }
            // A real-time budget. On a futex the wait sleeps until an agent's wake-up or
            // the budget's end; on datagrams, whose timeouts are coarse, it polls to the end.
            // (Polling on a futex too doubled the switches of its CPU's chain: every agent
            // queued behind the yielding world, at N = 256 a 5–6 ms tick for 3.5 ms of work.)
            Wait::Poll { until_ns } if !S::PRECISE_TIMED_WAIT => (until_ns, None),
            Wait::Poll { until_ns } => (until_ns, Some(scenario.transport.spin())),
            Wait::Events { until_ns, spin_ns } => (until_ns, Some(Duration::from_nanos(spin_ns))),
        };
        let left = Duration::from_nanos(until_ns.saturating_sub(now));
        // (poll, block): an adaptive poll of at most `max` then a timed block, or a poll of
        // all the time left.
        let (mut spin, mut block) = match max_spin {
            Some(max) => (adaptive.budget(machine.tick()).min(max), left),
            None => (left, Duration::ZERO),
        };
        // Gang: the answer that completes the tick wakes the world; if all are in already,
        // nobody will, so look without sleeping.
        if let (Some(g), Some(owed)) = (&gang, machine.commands_owed())
            && g.expect(arrivals_before_read, owed)
        {
            (spin, block) = (Duration::ZERO, Duration::ZERO);
        }
        let (mut fault_done, mut node_died) = (false, false);
        let woke = services::spin_then_wait(
            &listener,
            |e| match Signal::from(e.id) {
                Signal::FaultDone => fault_done = true,
                Signal::NotifierDead => node_died = true,
                _ => {}
            },
            spin,
            block,
            "world wake",
        )?;
        if max_spin.is_some() {
            adaptive.record(spin, woke.caught);
        }
        let woke = woke.seen;
        if let Some(g) = &gang {
            arrivals_before_read = g.arrivals();
        }
        let mut received = 0;
        if fault_done {
            received += 1;
            step(
                &mut machine,
                &mut recorder,
                &mut snap,
                WorldInput::FaultDone,
                monotonic_ns(),
                &mut out,
            )?;
        }
        for (i, inbox) in commands.iter_mut().enumerate() {
            while machine.awaits_command_from(i)
                && let Some(c) = inbox.receive()?
            {
                received += 1;
                step(
                    &mut machine,
                    &mut recorder,
                    &mut snap,
                    WorldInput::Command(&c),
                    monotonic_ns(),
                    &mut out,
                )?;
            }
        }
        if let Some((_, _, waypoints)) = &mission_ports {
            while let Some(w) = waypoints.receive().map_err(|e| port_err("waypoint")(&e))? {
                received += 1;
                step(
                    &mut machine,
                    &mut recorder,
                    &mut snap,
                    WorldInput::Waypoint(w.payload()),
                    monotonic_ns(),
                    &mut out,
                )?;
            }
        }
        let now = monotonic_ns();
        // Nothing arrived (or iceoryx2 reported a dead notifier): time for the machine to
        // look at missing processes, its deadlines and termination requests.
        let idle = (woke == 0 && received == 0) || node_died || now >= until_ns;
        waits += u64::from(idle);
        // A termination request is looked for when idle, and every 256 ticks when busy.
        let terminate =
            (idle || machine.tick().is_multiple_of(256)) && node.wait(Duration::ZERO).is_err();
        if terminate || idle {
            gone.clear();
            if !terminate {
                gone.extend(machine.watched_pids().filter(|&p| !services::pid_alive(p)));
            }
            let input = if terminate {
                WorldInput::Terminate
            } else {
                WorldInput::Timeout { gone: &gone }
            };
            step(&mut machine, &mut recorder, &mut snap, input, now, &mut out)?;
        }
    }
    tracing::debug!(waits, "world: tick loop done");
    let averted = vtolflock_common::transport::strandings_averted();
    if averted > 0 {
        tracing::info!(
            averted,
            "world: waits that found iceoryx2's lost wake-up and did not sleep through it"
        );
    }
    let loop_wall = machine.tick_loop_wall_ns(monotonic_ns());
    let world_cpu = cpu.per_tick_ns(machine.tick());
    publish_snapshot(&snapshots, snap.fill(&machine, monotonic_ns()));
    let mut report = machine.into_report(loop_wall);
    report.counters = Some(crate::report::AgentCounters {
        samples_lost: commands.iter().map(Inbox::lost).sum(),
        ..crate::report::AgentCounters::default()
    });
    report.cpu = Some(crate::report::CpuReport {
        world_us_per_tick: world_cpu.map(|ns| ns / 1e3),
        agent_us_per_tick: None,
        agent_max_us_per_tick: None,
    });
    let recorded = recorder.map(|r| r.finish(Some(&report)));
    // The report first: a failed recording fails the world's exit, not the run it recorded.
    write_report(run, &report)?;
    if let Some(Err(e)) = recorded {
        return Err(e.into());
    }
    Ok(report)
}

/// One input through the machine, shown to the recorder and the snapshot.
fn step(
    machine: &mut WorldMachine,
    recorder: &mut Option<Recorder>,
    snap: &mut Snapshotter,
    input: WorldInput<'_>,
    now_ns: u64,
    out: &mut Vec<WorldAction>,
) -> Result<(), WorldError> {
    let from = out.len();
    let result = crate::record::handle(machine, recorder.as_mut(), input, now_ns, out);
    snap.observe(machine, &input, &out[from..], now_ns);
    result
}

/// Publishes a sense sample, stamped now. A stop or a removal notice (nonzero flags) to a
/// vanished agent may fail: nobody reads it.
fn publish_sense<S: TransportService>(
    out: &Outbox<'_, S, SenseMsg>,
    msg: &SenseMsg,
) -> Result<(), ServiceError> {
    let msg = SenseMsg {
        send_ns: monotonic_ns(),
        ..*msg
    };
    match out.send(msg) {
        Err(e) if msg.flags == 0 => Err(e),
        _ => Ok(()),
    }
}

/// Publishes a snapshot; a failure costs the viewers a frame, never the run.
fn publish_snapshot<S: TransportService>(
    port: &iceoryx2::port::publisher::Publisher<S, vtolflock_common::messages::SnapshotMsg, ()>,
    msg: &vtolflock_common::messages::SnapshotMsg,
) {
    if let Ok(sample) = port.loan_uninit() {
        let _ = sample.write_payload(*msg).send();
    }
}

/// Written to a temporary name and renamed, so the launcher never reads half a report.
fn write_report(run: &RunId, report: &RunReport) -> Result<(), WorldProcessError> {
    let path = run.report_path();
    let err = |detail: String| WorldProcessError::Report {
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
    // and the machine's next check handles it.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}
