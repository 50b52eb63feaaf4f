//! The world's side of the tick protocol as a state machine without I/O (sans-IO).
//!
//! [`WorldMachine`] owns every decision of a run: when tick k starts, which sense samples and
//! wake-ups go out, which command answers which tick, when an agent is lost or let back in,
//! when the planner is waited for, when the run ends. It makes no IPC call and reads no
//! clock: a driver hands it inputs ([`WorldInput`]) with the time, carries out the actions it
//! returns ([`WorldAction`]) and waits as [`WorldMachine::wait`] says. The world process
//! (`crate::process`) drives it over iceoryx2; `vtolflock sim` drives it, with the agents' and
//! the planner's machines, over in-memory queues; tests drive it with scripted inputs.
//!
//! Lockstep tick k:
//! 1. the process faults scripted for tick k, one at a time, each carried out by the
//!    launcher (a [`WorldAction::FaultRequest`], answered by [`WorldInput::FaultDone`]);
//! 2. scripted rejoins due at k: wait for the newcomer's Ready; then let in every newcomer;
//! 3. with a mission, on a frame tick: the laser frame, and (unless the planner is lost) the
//!    wait for its waypoint of tick k;
//! 4. real time only: sleep until t0 + k·dt;
//! 5. every agent's sense sample, and a Tick to each chain's first member still in the flock;
//! 6. collect one command per agent of the flock (lockstep: all of them; a lost one is
//!    removed at its watchdog; real time: until 0.8·dt, the rest held and counted);
//! 7. step the vehicles, measure, report progress.

mod collect;
pub mod faults;
pub mod planner;
mod startup;
mod tick;

use crate::engine::WorldEngine;
use crate::event_log::LoggedEvent;
use crate::membership::Membership;
use crate::mission::MissionMonitor;
use crate::report::{FaultCause, FaultEvent, LatencyReport, Outcome, RealtimeReport, RunReport};
use planner::PlannerLink;
use vtolflock_common::latency::{HopRecorder, LatencyError};
use vtolflock_common::messages::{
    CommandMsg, CommandStatus, FaultRequestMsg, ScanMsg, SenseMsg, StatusMsg, WaypointMsg,
};
use vtolflock_common::scenario::{Mode, Scenario};
use vtolflock_common::vehicle::Inputs;
use vtolflock_common::wake::WakePlan;

/// Real time: share of the period by which a tick's commands must be in.
const COMMAND_BUDGET: f64 = 0.8;

/// Real time: the ticks run before the clock starts, collected as in lockstep (every
/// command in, the liveness watchdog), with the deadlines from the tick after. A process's
/// first turns pay its page faults and its ports' first connections: in lockstep at N = 256,
/// tick 0 took 26 ms and tick 1 8 ms against 6–7 ms from then on; under deadlines those two
/// ticks, and the catch-up behind them, cost the first one to three ticks of every agent's
/// commands (docs/performance-log.md, "A gang skeleton, and a warm-up before the real-time
/// clock").
pub const WARMUP_TICKS: u64 = 2;
/// Progress reports at most this often, ns.
const STATUS_EVERY_NS: u64 = 100_000_000;
/// Start-up progress at least this often, ns.
const STARTUP_PROGRESS_NS: u64 = 250_000_000;
const MS: f64 = 1e6;

/// How long the world waits for what, ns (wall time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorldTimeouts {
    /// For every agent's (and the planner's) Ready.
    pub ready_ns: u64,
    /// A tick whose commands (or waypoint, or fault) take longer fails the run as hung.
    pub tick_ns: u64,
    /// How long the world blocks before it checks on missing agents.
    pub watchdog_ns: u64,
}

impl Default for WorldTimeouts {
    fn default() -> Self {
        Self {
            ready_ns: 60_000_000_000,
            tick_ns: 10_000_000_000,
            watchdog_ns: 20_000_000,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("agents {missing:?} did not report ready within {timeout_s} s")]
    NotReady { missing: Vec<u32>, timeout_s: f64 },
    #[error("the planner did not report ready within {timeout_s} s")]
    PlannerNotReady { timeout_s: f64 },
    #[error(
        "stopped by a termination signal during start-up ({ready} of {expected} processes ready)"
    )]
    TerminatedDuringStartup { ready: usize, expected: usize },
    #[error("tick {tick}: no command from agents {missing:?} within {timeout_s} s")]
    Hung {
        tick: u64,
        missing: Vec<u32>,
        timeout_s: f64,
    },
    #[error("agent {id} failed at tick {tick} (see its log)")]
    AgentFailed { id: u32, tick: u64 },
    #[error(
        "tick {tick}: the launcher did not carry out the {kind} fault on {target} within {timeout_s} s"
    )]
    FaultNotDone {
        tick: u64,
        kind: &'static str,
        target: String,
        timeout_s: f64,
    },
    #[error(transparent)]
    Latency(#[from] LatencyError),
    #[error("mission map: {0}")]
    Map(#[from] vtolflock_common::map::MapFileError),
}

/// What happened, as the driver tells it.
#[derive(Debug, Clone, Copy)]
pub enum WorldInput<'a> {
    /// A sample from the command service: an agent's command, or a Ready sentinel (tick
    /// `u64::MAX`: a new process for that agent, or one asking to rejoin).
    Command(&'a CommandMsg),
    /// A sample from the waypoint service (tick `u64::MAX`: the planner's Ready).
    Waypoint(&'a WaypointMsg),
    /// The launcher carried out the outstanding fault request.
    FaultDone,
    /// The wait ended with nothing more to hand over, or there is a reason to look now
    /// (iceoryx2 reported a notifier of a dead process). `gone`: the processes of
    /// [`WorldMachine::watched_pids`] that no longer exist. The machine checks its own
    /// deadlines, so an early one is harmless.
    Timeout { gone: &'a [i32] },
    /// SIGINT or SIGTERM.
    Terminate,
}

/// What the driver must do, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum WorldAction {
    /// Publish `msg` on agent `index`'s sense service.
    Sense { index: usize, msg: SenseMsg },
    /// Notify agent `index`'s wake event with Tick.
    WakeAgent { index: usize },
    /// Publish [`WorldMachine::scan`] on the scan service.
    Scan,
    /// Notify the planner's wake event with Scan.
    WakePlanner,
    /// Publish on the fault service and wake the launcher with Fault.
    FaultRequest(FaultRequestMsg),
    /// Publish on the status service.
    Status(StatusMsg),
    /// Run iceoryx2's dead-node cleanup (an agent was found dead).
    CleanupDeadNodes,
    /// Keep this event where the launcher finds it if the world dies.
    Log(LoggedEvent),
}

/// How the driver waits for the next input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Block for input until `until_ns` (then [`WorldInput::Timeout`]), polling the first
    /// `spin_ns` before blocking.
    Events { until_ns: u64, spin_ns: u64 },
    /// Poll for input until `until_ns`, never blocking past it (a real-time budget).
    Poll { until_ns: u64 },
    /// Sleep until `until_ns` without reading input (the start of a real-time tick).
    Sleep { until_ns: u64 },
    /// The run is over: take the report.
    Finished,
}

#[derive(Debug, Clone, PartialEq)]
enum Stage {
    StartingUp {
        deadline_ns: u64,
    },
    /// Waiting for the launcher to carry out process fault `index` of tick k's list.
    Fault {
        index: usize,
        since_ns: u64,
    },
    /// A scripted rejoin of agent `i` is due at tick k: waiting for its Ready.
    Rejoin {
        i: usize,
        since_ns: u64,
    },
    /// A scripted comeback of the planner is due at this frame.
    PlannerBack {
        since_ns: u64,
    },
    /// Waiting for the planner's waypoint of tick k.
    Waypoint {
        since_ns: u64,
    },
    /// The frame of tick k is settled (answered, or the planner is lost): the sense samples
    /// go out next.
    FrameSettled,
    /// Real time: tick k starts at `until_ns`.
    Sleep {
        until_ns: u64,
    },
    Collect,
    Done,
}

/// Real-time deadline accounting.
#[derive(Debug, Clone)]
struct Deadlines {
    period_ns: u64,
    report: RealtimeReport,
    /// The last tick anything came from each agent, late or not: a slow agent is not a
    /// frozen one, a silent one is.
    last_heard: Vec<u64>,
    /// The tick of the command each agent's held input came from.
    held_tick: Vec<Option<u64>>,
    /// The end of tick k's command budget.
    collect_until_ns: u64,
    /// t0 of the schedule (tick k starts at t0 + k·dt), fixed when the warm-up ends.
    origin_ns: Option<u64>,
}

pub struct WorldMachine {
    s: Scenario,
    ids: Vec<u32>,
    plan: WakePlan,
    engine: WorldEngine,
    members: Membership,
    planner: Option<PlannerLink>,
    scan: Box<ScanMsg>,
    timeouts: WorldTimeouts,
    freeze_ns: u64,
    spin_ns: u64,
    realtime: Option<Deadlines>,
    stage: Stage,
    k: u64,
    ticks: u64,
    inputs: Vec<Inputs>,
    answered: Vec<bool>,
    ready: Vec<bool>,
    /// Newcomers let in at tick k (woken on their own, the chain going round them).
    welcome_now: Vec<usize>,
    pending: usize,
    tick_started_ns: u64,
    loop_started_ns: u64,
    /// When the run reached its outcome (the last tick's end, a divergence, a stop).
    loop_ended_ns: Option<u64>,
    last_status_ns: u64,
    last_progress: Option<(u64, usize)>,
    fault_seq: u64,
    faults: Vec<FaultEvent>,
    planner_events_logged: usize,
    outcome: Option<Outcome>,
    command_hop: HopRecorder,
    tick_hop: HopRecorder,
}

impl WorldMachine {
    /// A machine for scenario `s` (with its transport resolved, as every process has it),
    /// starting up at `now_ns`.
    ///
    /// # Errors
    /// The mission map, or a histogram that cannot be made.
    pub fn new(s: &Scenario, timeouts: WorldTimeouts, now_ns: u64) -> Result<Self, WorldError> {
        let n = s.agents.len();
        let realtime = (s.mode == Mode::Realtime).then(|| Deadlines {
            period_ns: (1e9 / s.rate_hz).round() as u64,
            report: RealtimeReport {
                misses: vec![0; n],
                overruns: 0,
                ticks: 0,
                warmup_ticks: 0,
            },
            last_heard: vec![0; n],
            held_tick: vec![None; n],
            collect_until_ns: 0,
            origin_ns: None,
        });
        let planner = match &s.mission {
            Some(m) => Some(PlannerLink::new(MissionMonitor::new(m, n)?, m, s.rate_hz)),
            None => None,
        };
        // Real time holds each agent's newest command; before its first one, hover thrust
        // rather than a free fall. Lockstep never reads these: every command of a tick is in
        // before the step.
        let hover = Inputs {
            thrust: s.vehicle.gravity,
            moment: 0.0,
        };
        let inputs = vec![
            if realtime.is_some() {
                hover
            } else {
                Inputs::default()
            };
            n
        ];
        Ok(Self {
            ids: s.agents.iter().map(|a| a.id).collect(),
            plan: WakePlan::new(n, &s.transport),
            engine: WorldEngine::new(s, s.reference_tracker()),
            members: Membership::new(n, vec![0; n]),
            planner,
            scan: Box::new(PlannerLink::stop_frame(0.0)),
            timeouts,
            freeze_ns: s.liveness_deadline_ms.saturating_mul(1_000_000),
            spin_ns: s.transport.spin().as_nanos() as u64,
            realtime,
            stage: Stage::StartingUp {
                deadline_ns: now_ns + timeouts.ready_ns,
            },
            k: 0,
            ticks: s.ticks(),
            inputs,
            answered: vec![false; n],
            ready: vec![false; n],
            welcome_now: Vec::with_capacity(n),
            pending: 0,
            tick_started_ns: now_ns,
            loop_started_ns: now_ns,
            loop_ended_ns: None,
            last_status_ns: now_ns,
            last_progress: None,
            fault_seq: 0,
            faults: Vec::new(),
            planner_events_logged: 0,
            outcome: None,
            command_hop: HopRecorder::new()?,
            tick_hop: HopRecorder::new()?,
            s: s.clone(),
        })
    }

    /// The first actions: start-up progress.
    pub fn start(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        self.startup_progress(now_ns, out);
    }

    /// The wake plan every process of the run computes alike.
    #[must_use]
    pub fn plan(&self) -> &WakePlan {
        &self.plan
    }

    /// The commands of the tick being collected that are not in yet (`None`: not
    /// collecting). A gang driver waits for that many answers ([`vtolflock_common::gang`]).
    /// A hint, as [`Self::awaits_command_from`] is.
    #[must_use]
    pub fn commands_owed(&self) -> Option<usize> {
        (self.stage == Stage::Collect).then_some(self.pending)
    }

    /// Whether the driver should read on from agent `i`'s command port now: not once its
    /// command of the tick being collected is in. It sends nothing more before its next
    /// sense sample, and whatever else is there (a new process's Ready) may wait a tick in
    /// the port. At two wake-ups a tick (a chain per CPU) reading every port on each cost
    /// the world two reads of an empty port per agent, each a look at cold shared memory.
    /// A hint only: handing everything over at once gives the same run (the in-memory
    /// driver does so).
    #[must_use]
    pub fn awaits_command_from(&self, i: usize) -> bool {
        !(self.stage == Stage::Collect && self.answered.get(i).copied().unwrap_or(false))
    }

    /// The laser frame a [`WorldAction::Scan`] publishes.
    #[must_use]
    pub fn scan(&self) -> &ScanMsg {
        &self.scan
    }

    #[must_use]
    pub fn engine(&self) -> &WorldEngine {
        &self.engine
    }

    /// The tick the machine is at.
    #[must_use]
    pub fn tick(&self) -> u64 {
        self.k
    }

    /// The processes whose end the machine would act on now: the agents of the flock that
    /// owe this tick's command, and the planner while a waypoint is awaited.
    pub fn watched_pids(&self) -> impl Iterator<Item = i32> + '_ {
        let agents = (0..self.ids.len())
            .filter(|&i| {
                matches!(self.stage, Stage::Collect) && self.engine.alive()[i] && !self.answered[i]
            })
            .map(|i| self.members.pids[i]);
        let planner = self
            .planner
            .as_ref()
            .filter(|_| matches!(self.stage, Stage::Waypoint { .. }))
            .map(|p| p.pid);
        agents.chain(planner).filter(|&p| p > 0)
    }

    /// How to wait for the next input.
    #[must_use]
    pub fn wait(&self, now_ns: u64) -> Wait {
        let watchdog = now_ns + self.timeouts.watchdog_ns;
        match &self.stage {
            Stage::Done => Wait::Finished,
            Stage::Sleep { until_ns } => Wait::Sleep {
                until_ns: *until_ns,
            },
            Stage::Collect => match self.deadlines() {
                Some(d) => Wait::Poll {
                    until_ns: d.collect_until_ns,
                },
                None => Wait::Events {
                    until_ns: watchdog,
                    spin_ns: self.spin_ns,
                },
            },
            Stage::StartingUp { deadline_ns } => Wait::Events {
                // At least every 100 ms, for the start-up progress.
                until_ns: (*deadline_ns).min(now_ns + 100_000_000),
                spin_ns: 0,
            },
            _ => Wait::Events {
                until_ns: watchdog,
                spin_ns: 0,
            },
        }
    }

    /// Hands over one input at `now_ns`; the actions it causes are appended to `out`.
    ///
    /// # Errors
    /// [`WorldError`]: a start-up that does not complete, a hung tick, an agent that failed,
    /// a fault the launcher did not carry out.
    pub fn handle(
        &mut self,
        input: WorldInput<'_>,
        now_ns: u64,
        out: &mut Vec<WorldAction>,
    ) -> Result<(), WorldError> {
        match input {
            WorldInput::Command(c) => self.on_command(c, now_ns, out)?,
            WorldInput::Waypoint(w) => self.on_waypoint(w),
            WorldInput::FaultDone => {
                if let Stage::Fault { index, .. } = self.stage {
                    self.fault_done(index, now_ns, out);
                }
            }
            WorldInput::Timeout { gone } => self.on_timeout(gone, now_ns, out)?,
            WorldInput::Terminate => self.on_terminate(now_ns, out)?,
        }
        self.advance(now_ns, out)
    }

    /// The run's report, once [`Wait::Finished`].
    #[must_use]
    pub fn into_report(self, tick_loop_wall_ns: u64) -> RunReport {
        let outcome = self.outcome.unwrap_or(Outcome::Completed);
        let mut report = self.engine.finish(outcome);
        report.tick_loop_wall_s = tick_loop_wall_ns as f64 / 1e9;
        if let Some(p) = self.planner {
            let (monitor, events) = p.into_parts();
            report.planner_faults = events;
            report.mission = Some(monitor.summary());
        }
        report.faults = self.faults;
        if let Some(mut d) = self.realtime {
            d.report.warmup_ticks = report.ticks.min(WARMUP_TICKS);
            d.report.ticks = report.ticks - d.report.warmup_ticks;
            report.realtime = Some(d.report);
        }
        report.latency = Some(LatencyReport {
            command: Some(self.command_hop.stats()),
            tick: Some(self.tick_hop.stats()),
            ..LatencyReport::default()
        });
        report
    }

    /// Real time, past the warm-up: tick k's deadlines; `None` in lockstep and while the
    /// warm-up's ticks collect as lockstep does.
    fn deadlines(&self) -> Option<&Deadlines> {
        self.realtime.as_ref().filter(|_| self.k >= WARMUP_TICKS)
    }

    /// When tick 0 began (the driver's clock), ns.
    #[must_use]
    pub fn loop_started_ns(&self) -> u64 {
        self.loop_started_ns
    }

    /// The tick loop's wall time: from tick 0's start to the outcome (or to `now_ns` if there
    /// is none yet). Telling the agents to stop is not part of it: their exits (a few ms each,
    /// exit files and port clean-up, competing with the world for the CPUs) took ~0.4 s of
    /// what was counted as the tick loop at N = 256, and a bench of 500 ticks would have
    /// charged that to the ticks.
    #[must_use]
    pub fn tick_loop_wall_ns(&self, now_ns: u64) -> u64 {
        self.loop_ended_ns
            .unwrap_or(now_ns)
            .saturating_sub(self.loop_started_ns)
    }

    fn on_command(
        &mut self,
        c: &CommandMsg,
        now_ns: u64,
        out: &mut Vec<WorldAction>,
    ) -> Result<(), WorldError> {
        let Ok(i) = self.ids.binary_search(&c.agent_id) else {
            return Ok(());
        };
        if c.tick == u64::MAX {
            if let Stage::StartingUp { .. } = self.stage {
                self.ready[i] = true;
                self.members.pids[i] = c.pid as i32;
            } else {
                // The first tick whose sense samples had not gone out when this was seen: a
                // new process's subscribers hold its neighbours' messages from there on.
                let seen_before = match self.stage {
                    Stage::Collect | Stage::Done => self.k + 1,
                    _ => self.k,
                };
                self.members
                    .request_join(i, c.pid as i32, self.engine.alive()[i], seen_before);
            }
            return Ok(());
        }
        let k = self.k;
        if matches!(self.stage, Stage::StartingUp { .. } | Stage::Done) {
            return Ok(());
        }
        if let Some(d) = &mut self.realtime {
            d.last_heard[i] = k;
            if c.tick < k
                && self.engine.alive()[i]
                && d.held_tick[i].is_none_or(|t| c.tick > t)
                && CommandStatus::from_u32(c.status) == Some(CommandStatus::Ok)
            {
                // Late for its own tick but the newest this agent has sent: hold it from
                // now on instead of an older one (still a miss for tick k).
                self.inputs[i] = Inputs {
                    thrust: c.thrust,
                    moment: c.moment,
                };
                d.held_tick[i] = Some(c.tick);
                return Ok(());
            }
        }
        if c.tick != k
            || self.stage != Stage::Collect
            || self.answered[i]
            || !self.engine.alive()[i]
        {
            return Ok(());
        }
        if let Some(d) = &mut self.realtime {
            d.held_tick[i] = Some(k);
        }
        self.command_hop.record_since(c.send_ns, now_ns);
        match CommandStatus::from_u32(c.status) {
            Some(CommandStatus::Ok) => {
                self.inputs[i] = Inputs {
                    thrust: c.thrust,
                    moment: c.moment,
                };
                self.answered[i] = true;
                self.pending -= 1;
            }
            Some(CommandStatus::Diverged) => {
                let d = self.engine.agent_diverged(i);
                self.finish(Outcome::Diverged(d), now_ns, out);
            }
            Some(CommandStatus::Failed) | None => {
                return Err(WorldError::AgentFailed {
                    id: c.agent_id,
                    tick: k,
                });
            }
        }
        Ok(())
    }

    fn on_waypoint(&mut self, w: &WaypointMsg) {
        let frame = matches!(self.stage, Stage::Waypoint { .. }).then_some(self.k);
        let Some(p) = &mut self.planner else { return };
        if let Some(target) = p.receive(w, frame) {
            self.engine.set_waypoint(target);
            self.stage = Stage::FrameSettled;
        }
    }

    fn on_timeout(
        &mut self,
        gone: &[i32],
        now_ns: u64,
        out: &mut Vec<WorldAction>,
    ) -> Result<(), WorldError> {
        match self.stage.clone() {
            Stage::StartingUp { deadline_ns } => {
                self.startup_progress(now_ns, out);
                if now_ns >= deadline_ns {
                    return Err(self.not_ready());
                }
            }
            Stage::Fault { index, since_ns } => {
                if now_ns.saturating_sub(since_ns) > self.timeouts.tick_ns {
                    let f = self.faults_at_k()[index];
                    return Err(WorldError::FaultNotDone {
                        tick: f.tick,
                        kind: f.kind.as_str(),
                        target: f.target.to_string(),
                        timeout_s: self.timeouts.tick_ns as f64 / 1e9,
                    });
                }
            }
            Stage::Rejoin { i, since_ns } => {
                if now_ns.saturating_sub(since_ns) > self.timeouts.tick_ns {
                    tracing::warn!(
                        agent = self.ids[i],
                        tick = self.k,
                        "the restarted agent did not come back"
                    );
                    self.next_rejoin_from(i + 1, now_ns, out);
                }
            }
            Stage::PlannerBack { since_ns } => {
                if now_ns.saturating_sub(since_ns) > self.timeouts.tick_ns {
                    tracing::warn!(tick = self.k, "the planner did not come back");
                    if let Some(p) = &mut self.planner {
                        p.expected_at = None;
                    }
                }
            }
            Stage::Waypoint { since_ns } => {
                let waited = now_ns.saturating_sub(since_ns);
                let ms = waited as f64 / MS;
                let k = self.k;
                let freeze_ns = self.freeze_ns;
                if let Some(p) = &mut self.planner {
                    if gone.contains(&p.pid) {
                        p.lose(k, FaultCause::Died, ms);
                        self.stage = Stage::FrameSettled;
                    } else if waited > freeze_ns {
                        p.lose(k, FaultCause::Frozen, ms);
                        self.stage = Stage::FrameSettled;
                    }
                }
            }
            Stage::Sleep { until_ns } => {
                if now_ns >= until_ns {
                    self.begin_collect(until_ns, now_ns, out);
                }
            }
            Stage::Collect => match self.deadlines() {
                Some(d) if now_ns >= d.collect_until_ns => self.close_collect(gone, now_ns, out),
                Some(_) => {}
                None => {
                    self.check_missing(gone, now_ns, out);
                    if self.stage == Stage::Collect
                        && now_ns.saturating_sub(self.tick_started_ns) > self.timeouts.tick_ns
                        && self.pending > 0
                    {
                        let missing = (0..self.ids.len())
                            .filter(|&i| self.engine.alive()[i] && !self.answered[i])
                            .map(|i| self.ids[i])
                            .collect();
                        return Err(WorldError::Hung {
                            tick: self.k,
                            missing,
                            timeout_s: self.timeouts.tick_ns as f64 / 1e9,
                        });
                    }
                }
            },
            Stage::FrameSettled | Stage::Done => {}
        }
        Ok(())
    }

    fn on_terminate(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) -> Result<(), WorldError> {
        match self.stage {
            Stage::StartingUp { .. } => Err(WorldError::TerminatedDuringStartup {
                ready: self.count_ready(),
                expected: self.expected(),
            }),
            Stage::Done => Ok(()),
            _ => {
                self.finish(Outcome::Interrupted, now_ns, out);
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests;
