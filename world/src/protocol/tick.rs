//! The order of a tick: faults, rejoins, the planner's frame, the sense samples, the step;
//! and the end of the run.

use super::planner::PlannerLink;
use super::{STATUS_EVERY_NS, Stage, WARMUP_TICKS, WorldAction, WorldError, WorldMachine, faults};
use crate::event_log::LoggedEvent;
use crate::report::{FaultEvent, Outcome};
use vtolflock_common::messages::{RunPhase, SENSE_FLAG_STOP, SenseMsg};

impl WorldMachine {
    /// Moves on as far as the inputs so far allow.
    pub(super) fn advance(
        &mut self,
        now_ns: u64,
        out: &mut Vec<WorldAction>,
    ) -> Result<(), WorldError> {
        loop {
            match self.stage.clone() {
                Stage::StartingUp { .. } => {
                    let all = self.ready.iter().all(|r| *r)
                        && self.planner.as_ref().is_none_or(|p| p.ready);
                    if !all {
                        self.startup_progress(now_ns, out);
                        return Ok(());
                    }
                    if let Some(p) = &mut self.planner {
                        tracing::debug!(pid = p.pid, "planner ready");
                    }
                    // The pids from the Ready sentinels: the world watches these.
                    out.push(self.status(RunPhase::Ticking, 0, self.expected(), f64::NAN));
                    self.loop_started_ns = now_ns;
                    self.last_status_ns = now_ns;
                    if self.ticks == 0 {
                        self.finish(Outcome::Completed, now_ns, out);
                        continue;
                    }
                    self.begin_tick(now_ns, out);
                }
                Stage::Fault { .. } | Stage::Waypoint { .. } | Stage::Sleep { .. } => {
                    return Ok(());
                }
                Stage::Rejoin { i, .. } => {
                    if !self.members.has_join(i) {
                        return Ok(());
                    }
                    self.next_rejoin_from(i + 1, now_ns, out);
                }
                Stage::FrameSettled => self.after_frame(now_ns, out),
                Stage::PlannerBack { .. } => {
                    let k = self.k;
                    let waiting = self.planner.as_mut().is_some_and(|p| {
                        p.maybe_back(k);
                        p.awaits_comeback(k)
                    });
                    if waiting {
                        return Ok(());
                    }
                    self.send_frame(now_ns, out);
                }
                Stage::Collect => {
                    if self.pending > 0 {
                        return Ok(());
                    }
                    self.close_collect(&[], now_ns, out);
                }
                Stage::Done => return Ok(()),
            }
        }
    }

    pub(super) fn faults_at_k(&self) -> Vec<&vtolflock_common::scenario::Fault> {
        self.s.process_faults_at(self.k).collect()
    }

    /// Tick k begins: its scripted process faults first.
    pub(super) fn begin_tick(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        self.request_fault(0, now_ns, out);
    }

    pub(super) fn request_fault(&mut self, index: usize, now_ns: u64, out: &mut Vec<WorldAction>) {
        let Some(f) = self.s.process_faults_at(self.k).nth(index).copied() else {
            self.start_rejoins(now_ns, out);
            return;
        };
        self.fault_seq += 1;
        tracing::info!(
            tick = self.k,
            kind = %f.kind.as_str(),
            target = %f.target,
            "fault"
        );
        out.push(WorldAction::FaultRequest(faults::request(
            &f,
            self.fault_seq,
        )));
        self.stage = Stage::Fault {
            index,
            since_ns: now_ns,
        };
    }

    pub(super) fn fault_done(&mut self, index: usize, now_ns: u64, out: &mut Vec<WorldAction>) {
        let Some(f) = self.s.process_faults_at(self.k).nth(index).copied() else {
            return;
        };
        if let Some(event) = faults::apply(
            &f,
            &self.s,
            &mut self.engine,
            &mut self.members,
            self.planner.as_mut(),
        ) {
            self.log_agent_event(event, out);
        }
        self.request_fault(index + 1, now_ns, out);
    }

    /// Expected rejoins (scripted restarts and continues) happen at their tick exactly: wait
    /// for each newcomer's Ready, so the run is the same every time.
    pub(super) fn start_rejoins(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        self.next_rejoin_from(0, now_ns, out);
    }

    /// Waits for the first agent from index `from` on whose scripted rejoin is due now and
    /// whose Ready is not in yet; with none left, lets the newcomers in.
    pub(super) fn next_rejoin_from(
        &mut self,
        from: usize,
        now_ns: u64,
        out: &mut Vec<WorldAction>,
    ) {
        let mut due = self.members.expected_due(self.k);
        due.sort_unstable();
        if let Some(&i) = due
            .iter()
            .find(|&&i| i >= from && !self.members.has_join(i))
        {
            self.stage = Stage::Rejoin {
                i,
                since_ns: now_ns,
            };
            return;
        }
        self.admit(out);
        self.mission_frame(now_ns, out);
    }

    pub(super) fn admit(&mut self, out: &mut Vec<WorldAction>) {
        for (i, event) in self.members.admit(self.k, &self.s, &mut self.engine) {
            tracing::info!(
                agent = self.ids[i],
                tick = self.k,
                "agent rejoined the flock"
            );
            if let Some(d) = &mut self.realtime {
                d.last_heard[i] = self.k;
            }
            self.log_agent_event(event, out);
        }
    }

    pub(super) fn mission_frame(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        let k = self.k;
        let Some(p) = self.planner.as_mut().filter(|p| p.frame_due(k)) else {
            self.after_frame(now_ns, out);
            return;
        };
        if p.lost {
            p.maybe_back(k);
            if p.awaits_comeback(k) {
                self.stage = Stage::PlannerBack { since_ns: now_ns };
                return;
            }
        }
        self.send_frame(now_ns, out);
    }

    pub(super) fn send_frame(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        let k = self.k;
        let Some(p) = &mut self.planner else {
            self.after_frame(now_ns, out);
            return;
        };
        *self.scan = p.frame(k, &self.engine);
        out.push(WorldAction::Scan);
        out.push(WorldAction::WakePlanner);
        if p.lost {
            self.log_planner_events(out);
            self.after_frame(now_ns, out);
        } else {
            self.stage = Stage::Waypoint { since_ns: now_ns };
        }
    }

    pub(super) fn after_frame(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        self.log_planner_events(out);
        let k = self.k;
        match &mut self.realtime {
            Some(d) if k >= WARMUP_TICKS => {
                // Tick k starts at t0 + k·dt (absolute, so lateness never drifts), t0 set
                // so that the first tick past the warm-up starts now.
                let origin = *d
                    .origin_ns
                    .get_or_insert(now_ns.saturating_sub(d.period_ns.saturating_mul(k)));
                let start = origin + d.period_ns.saturating_mul(k);
                if now_ns < start {
                    self.stage = Stage::Sleep { until_ns: start };
                } else {
                    self.begin_collect(start, now_ns, out);
                }
            }
            // Lockstep, and the warm-up of real time: the tick starts when the last ended.
            _ => self.begin_collect(now_ns, now_ns, out),
        }
    }

    /// The commands of tick k are in (or held): step, measure, report, next tick.
    pub(super) fn end_tick(&mut self, now_ns: u64, out: &mut Vec<WorldAction>) {
        if self.stage != Stage::Collect {
            return;
        }
        self.tick_hop.record_since(self.tick_started_ns, now_ns);
        if let Err(d) = self.engine.step(&self.inputs) {
            self.finish(Outcome::Diverged(d), now_ns, out);
            return;
        }
        if let Some(p) = &mut self.planner
            && p.monitor.observe(
                self.engine.time(),
                self.engine.states(),
                self.engine.offsets(),
            )
            && p.stop_at_goal
        {
            self.finish(Outcome::Completed, now_ns, out);
            return;
        }
        let k = self.k;
        let since_status = now_ns.saturating_sub(self.last_status_ns);
        // Every 256 ticks at most every 100 ms, and at least once a second at slow rates
        // (the launcher takes a world silent for a minute as hung).
        if (k.is_multiple_of(256) && since_status >= STATUS_EVERY_NS)
            || since_status >= 10 * STATUS_EVERY_NS
        {
            self.last_status_ns = now_ns;
            out.push(self.status(
                RunPhase::Ticking,
                k + 1,
                self.expected(),
                self.engine.formation_error(),
            ));
        }
        self.k += 1;
        if self.k >= self.ticks {
            self.finish(Outcome::Completed, now_ns, out);
        } else {
            self.begin_tick(now_ns, out);
        }
    }

    /// Stops the planner (a frame of tick `u64::MAX`) and the agents (a sense sample
    /// flagged STOP, and a wake-up each).
    pub(super) fn finish(&mut self, outcome: Outcome, now_ns: u64, out: &mut Vec<WorldAction>) {
        if self.stage == Stage::Done {
            return;
        }
        self.outcome = Some(outcome);
        self.loop_ended_ns = Some(now_ns);
        self.log_planner_events(out);
        if self.planner.is_some() {
            *self.scan = PlannerLink::stop_frame(self.engine.time());
            out.push(WorldAction::Scan);
            out.push(WorldAction::WakePlanner);
        }
        for i in 0..self.ids.len() {
            out.push(WorldAction::Sense {
                index: i,
                msg: SenseMsg {
                    tick: self.engine.tick(),
                    send_ns: 0,
                    agent_id: self.ids[i],
                    flags: SENSE_FLAG_STOP,
                    state: self.engine.states()[i].to_array(),
                    removed: self.members.removed,
                    reference: [0.0; 6],
                },
            });
        }
        for i in 0..self.ids.len() {
            out.push(WorldAction::WakeAgent { index: i });
        }
        out.push(self.status(
            RunPhase::Finished,
            self.engine.tick(),
            self.expected(),
            self.engine.formation_error(),
        ));
        self.stage = Stage::Done;
    }

    pub(super) fn log_agent_event(&mut self, event: FaultEvent, out: &mut Vec<WorldAction>) {
        out.push(WorldAction::Log(LoggedEvent::Agent(event.clone())));
        self.faults.push(event);
    }

    pub(super) fn log_planner_events(&mut self, out: &mut Vec<WorldAction>) {
        let Some(p) = &self.planner else { return };
        for e in &p.events()[self.planner_events_logged..] {
            out.push(WorldAction::Log(LoggedEvent::Planner(e.clone())));
        }
        self.planner_events_logged = p.events().len();
    }
}
