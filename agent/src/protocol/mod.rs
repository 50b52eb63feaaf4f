//! One agent's side of the tick protocol as a state machine without I/O (sans-IO).
//!
//! [`AgentMachine`] decides when this agent runs a tick (one per Tick token with its sense
//! sample), which neighbour messages count, when it leaves and rejoins the flock, and whom it
//! wakes next. It makes no IPC call and reads no clock: the agent process
//! (`crate::process`) hands it what arrived on its iceoryx2 ports and carries out its
//! [`AgentAction`]s; `vtolflock sim` does the same over in-memory queues; tests drive it with
//! scripted inputs. The numbers themselves come from [`AgentCore`].
//!
//! The machine keeps what arrived in queues as deep as the services' subscriber buffers
//! (sense 2, neighbour 4, waypoint 4; the oldest sample goes when one is full, as iceoryx2's
//! safe overflow does), so a driver may hand samples over as soon as they arrive.

use crate::control::ErrorTerms;
use crate::core::{AgentCore, AgentCoreError};
use std::collections::VecDeque;
use vtolflock_common::events::Signal;
use vtolflock_common::messages::{
    CommandMsg, CommandStatus, NeighbourMsg, REMOVED_WORDS, SENSE_FLAG_REMOVED, SENSE_FLAG_STOP,
    SENSE_FLAG_WELCOME, SenseMsg, WaypointMsg, is_removed,
};
use vtolflock_common::scenario::{Mode, Scenario};
use vtolflock_common::vehicle::VehicleState;
use vtolflock_common::wake::{Next, WakePlan};

/// Depths of the queues, as the services' subscriber buffers (`common::services`).
const SENSE_DEPTH: usize = 2;
const NEIGHBOUR_DEPTH: usize = 4;
const WAYPOINT_DEPTH: usize = 4;

/// What arrived, as the driver tells it.
#[derive(Debug, Clone, Copy)]
pub enum AgentInput<'a> {
    /// A sample of this agent's sense service.
    Sense(&'a SenseMsg),
    /// A sample of graph neighbour `slot`'s neighbour service (slot: the index in
    /// [`AgentMachine::graph_neighbour_ids`]).
    Neighbour { slot: usize, msg: &'a NeighbourMsg },
    /// A sample of the waypoint service.
    Waypoint(&'a WaypointMsg),
    /// `count` Tick notifications on this agent's wake event.
    Tick { count: u64 },
}

/// What the driver must do, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AgentAction {
    /// Publish this agent's error terms of a tick to its neighbours. It comes before the
    /// tick's [`Self::Command`] and must go out first, in a sample of its own: iceoryx2 0.10
    /// delivers a sample to its subscribers one connection after another, so a world that
    /// holds the command may step before a neighbour's copy of a shared sample has landed.
    /// Only terms whose send has returned before the command's begins are sure to be in
    /// every neighbour's queue once the world has the command (docs/performance-log.md, "One
    /// sample a turn").
    Neighbour(NeighbourMsg),
    /// Publish on the command service (a command, or a Ready sentinel of tick `u64::MAX`).
    Command(CommandMsg),
    /// Hand the tick on: notify agent `index`'s wake event with Tick.
    WakeAgent { index: usize },
    /// Notify the world's wake event with this signal.
    WakeWorld(Signal),
    /// The world ended the run: exit.
    Stop,
}

/// Counters reported at exit, never logged per tick.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct AgentCounters {
    pub ticks: u64,
    pub dropped_non_finite: u64,
    pub ignored_strangers: u64,
    /// Real time: sense samples passed over because a newer one was waiting.
    pub skipped_ticks: u64,
    /// Times the world took this agent out and it asked to rejoin.
    pub rejoins: u64,
}

pub struct AgentMachine {
    core: AgentCore,
    id: u32,
    index: usize,
    pid: u32,
    plan: WakePlan,
    realtime: bool,
    /// Every agent id of the scenario, ascending: an id's position is its index, which the
    /// removed-agents mask is by.
    all_ids: Vec<u32>,
    /// Agent index of each graph neighbour.
    neighbour_index: Vec<usize>,
    sense: VecDeque<SenseMsg>,
    inbox: Vec<VecDeque<NeighbourMsg>>,
    waypoints: VecDeque<WaypointMsg>,
    /// Per graph neighbour: a message of its first tick back, held until it counts.
    early: Vec<Option<(u64, ErrorTerms)>>,
    /// The next sense sample, looked at ahead of its token.
    lookahead: Option<SenseMsg>,
    pending_waypoint: Option<WaypointMsg>,
    tokens: u64,
    counters: AgentCounters,
    last_tick: u64,
    /// The removed-agents mask of the last tick run.
    last_mask: [u64; REMOVED_WORDS],
    stopped: bool,
}

impl AgentMachine {
    /// The machine of agent `id` in scenario `s` (transport resolved), in process `pid`.
    ///
    /// # Errors
    /// [`AgentCoreError::UnknownId`].
    pub fn new(s: &Scenario, id: u32, pid: u32) -> Result<Self, AgentCoreError> {
        let core = AgentCore::new(s, id)?;
        let index = s.index_of(id).ok_or(AgentCoreError::UnknownId { id })?;
        let neighbour_index: Vec<usize> = core
            .graph_neighbour_ids()
            .iter()
            .filter_map(|&j| s.index_of(j))
            .collect();
        let degree = neighbour_index.len();
        Ok(Self {
            id,
            index,
            pid,
            plan: WakePlan::new(s.agents.len(), &s.transport),
            realtime: s.mode == Mode::Realtime,
            sense: VecDeque::with_capacity(SENSE_DEPTH + 1),
            inbox: (0..degree)
                .map(|_| VecDeque::with_capacity(NEIGHBOUR_DEPTH + 1))
                .collect(),
            waypoints: VecDeque::with_capacity(WAYPOINT_DEPTH + 1),
            early: vec![None; degree],
            all_ids: s.agents.iter().map(|a| a.id).collect(),
            neighbour_index,
            lookahead: None,
            pending_waypoint: None,
            tokens: 0,
            counters: AgentCounters::default(),
            last_tick: 0,
            last_mask: [0; REMOVED_WORDS],
            stopped: false,
            core,
        })
    }

    /// The Ready sentinel: all ports exist, so every neighbour's tick-0 message will reach
    /// this agent. Also the request to rejoin.
    pub fn ready(&self, out: &mut Vec<AgentAction>) {
        out.push(AgentAction::Command(self.command(
            u64::MAX,
            CommandStatus::Ok,
            0.0,
            0.0,
        )));
        out.push(AgentAction::WakeWorld(Signal::Ready));
    }

    /// Graph neighbours in slot order (the driver's subscribers follow it).
    #[must_use]
    pub fn graph_neighbour_ids(&self) -> &[u32] {
        self.core.graph_neighbour_ids()
    }

    #[must_use]
    pub fn core(&self) -> &AgentCore {
        &self.core
    }

    #[must_use]
    pub fn counters(&self) -> AgentCounters {
        self.counters
    }

    /// The last tick this agent ran.
    #[must_use]
    pub fn last_tick(&self) -> u64 {
        self.last_tick
    }

    /// The process this machine runs in.
    #[must_use]
    pub fn pid(&self) -> u32 {
        self.pid
    }

    /// The removed-agents mask of the sense sample the last tick ran on.
    #[must_use]
    pub fn last_mask(&self) -> &[u64; REMOVED_WORDS] {
        &self.last_mask
    }

    /// Whether the world has ended the run.
    #[must_use]
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// Whether a Tick token is waiting for its sense sample.
    #[must_use]
    pub fn has_work(&self) -> bool {
        self.tokens > 0 && (self.lookahead.is_some() || !self.sense.is_empty())
    }

    /// Whether the driver should read on from neighbour `slot`'s port before the next Tick.
    /// In lockstep, once that neighbour's message of the tick before the next sense sample
    /// is in, anything else it sent is of a later tick and may wait in the port: reading
    /// each port to its empty end looked at cold shared memory twice more a tick (6.25
    /// reads a tick instead of 4, docs/performance-log.md). A hint only: handing everything over
    /// at once gives the same ticks (the in-memory driver does so).
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn awaits_neighbour(&self, slot: usize) -> bool {
        if self.core.takes_newest() {
            return true;
        }
        let Some(next) = self.lookahead.as_ref().or(self.sense.front()) else {
            return true;
        };
        let want = next.tick.wrapping_sub(1);
        let Some(&nid) = self.core.graph_neighbour_ids().get(slot) else {
            return true;
        };
        // An early message may have gone into the core at the last tick already.
        let have = self.core.holds(nid, want)
            || self.inbox.get(slot).is_some_and(|q| {
                // The two slices' iterators inline; `VecDeque::iter` stayed a call into
                // a cold page.
                let (front, back) = q.as_slices();
                let sent = |m: &NeighbourMsg| m.tick == want && m.sender_id == nid;
                front.iter().any(sent) || back.iter().any(sent)
            });
        next.flags != 0 || !have
    }

    /// Hands over one input; the actions it causes are appended to `out`.
    ///
    /// # Errors
    /// A protocol error of the core (a missing neighbour message of tick k−1 in lockstep,
    /// a neighbour message that does not fit); a Failed command has been sent first.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn handle(
        &mut self,
        input: AgentInput<'_>,
        out: &mut Vec<AgentAction>,
    ) -> Result<(), AgentCoreError> {
        match input {
            AgentInput::Sense(m) => push_bounded(&mut self.sense, *m, SENSE_DEPTH),
            AgentInput::Neighbour { slot, msg } => {
                if let Some(q) = self.inbox.get_mut(slot) {
                    push_bounded(q, *msg, NEIGHBOUR_DEPTH);
                }
            }
            AgentInput::Waypoint(w) => push_bounded(&mut self.waypoints, *w, WAYPOINT_DEPTH),
            AgentInput::Tick { count } => {
                self.tokens += count;
                self.run_ticks(out)?;
            }
        }
        Ok(())
    }

    fn next_sense(&mut self) -> Option<SenseMsg> {
        self.lookahead.take().or_else(|| self.sense.pop_front())
    }

    /// One tick per Tick token. In a chain a sense sample may already be waiting before the
    /// predecessor has finished that tick, and using it early would hand the tick on twice:
    /// the token, not the sample's presence, says when it is this agent's turn.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    fn run_ticks(&mut self, out: &mut Vec<AgentAction>) -> Result<(), AgentCoreError> {
        while self.tokens > 0 && !self.stopped {
            let Some(mut msg) = self.next_sense() else {
                // A token without a sample (a second wake-up after a removal) is dropped.
                self.tokens = 0;
                break;
            };
            self.tokens -= 1;
            // One sample of lookahead: behind a tick this process was frozen in may wait the
            // world's notice that it was taken out; the stale tick is then not run. A sample
            // of the next tick waits for its own token.
            if let Some(peek) = self.sense.pop_front() {
                if peek.flags & (SENSE_FLAG_REMOVED | SENSE_FLAG_STOP) != 0 {
                    msg = peek;
                    self.tokens = self.tokens.saturating_sub(1);
                } else {
                    self.lookahead = Some(peek);
                }
            }
            if self.realtime {
                // Behind the wall clock: only the newest tick matters.
                while let Some(newer) = self.lookahead.take().or_else(|| self.sense.pop_front()) {
                    msg = newer;
                    self.tokens = self.tokens.saturating_sub(1);
                    self.counters.skipped_ticks += 1;
                }
            }
            self.run_tick(&msg, out)?;
        }
        Ok(())
    }

    fn run_tick(
        &mut self,
        msg: &SenseMsg,
        out: &mut Vec<AgentAction>,
    ) -> Result<(), AgentCoreError> {
        if msg.flags & SENSE_FLAG_STOP != 0 {
            self.stopped = true;
            out.push(AgentAction::Stop);
            return Ok(());
        }
        if msg.flags & SENSE_FLAG_REMOVED != 0 {
            // Taken out while frozen: ask to rejoin, and wait for the welcome.
            self.counters.rejoins += 1;
            tracing::warn!(
                id = self.id,
                tick = msg.tick,
                "taken out of the flock; asking to rejoin"
            );
            self.ready(out);
            return Ok(());
        }
        let mask = msg.removed;
        let present_index = |j: usize| !is_removed(&mask, j);
        if msg.flags & SENSE_FLAG_WELCOME != 0 {
            let ids = &self.all_ids;
            let present = |nid: u32| ids.binary_search(&nid).is_ok_and(present_index);
            self.core.rejoin(msg.tick, present, msg.reference);
            tracing::info!(id = self.id, tick = msg.tick, "joined the flock");
        }
        // Neighbours the world removed drop out, and those it took back come in again, with
        // whatever they already sent for their first tick back.
        for slot in 0..self.neighbour_index.len() {
            let nid = self.core.graph_neighbour_ids()[slot];
            if present_index(self.neighbour_index[slot]) {
                if self.core.add_neighbour(nid)
                    && let Some((t, terms)) = self.early[slot].take()
                {
                    self.core.accept(nid, t, terms)?;
                }
            } else {
                self.core.remove_neighbour(nid);
                self.early[slot] = None;
            }
        }
        let state = VehicleState::from_array(msg.state);
        if !state.is_finite() {
            self.counters.dropped_non_finite += 1;
            return Ok(());
        }
        self.take_neighbour_messages(msg.tick)?;
        let tick = msg.tick;
        // The world waits for the planner's waypoint of tick k before it publishes sense k,
        // so it is here now; one of a later tick waits for its tick.
        while let Some(w) = self.waypoints.pop_front() {
            if w.tick != u64::MAX && w.target.iter().all(|v| v.is_finite()) {
                self.pending_waypoint = Some(w);
            }
        }
        if let Some(w) = self.pending_waypoint.filter(|w| w.tick <= tick) {
            self.core.set_waypoint(w.target);
            self.pending_waypoint = None;
        }
        self.last_tick = tick;
        self.last_mask = mask;
        match self.core.tick(tick, &state) {
            Ok(law) => {
                let p = law.published;
                out.push(AgentAction::Neighbour(NeighbourMsg {
                    tick,
                    send_ns: 0,
                    sender_id: self.id,
                    _reserved: 0,
                    position_error: p.position_error,
                    velocity_error: p.velocity_error,
                    virtual_velocity_error: p.virtual_velocity_error,
                }));
                out.push(AgentAction::Command(self.command(
                    tick,
                    CommandStatus::Ok,
                    law.inputs.thrust,
                    law.inputs.moment,
                )));
                // A newcomer's first tick goes straight to the world: the chain went round
                // it. Otherwise the next agent of this chain still in the flock, or the world.
                let next = if msg.flags & SENSE_FLAG_WELCOME != 0 {
                    Next::World
                } else {
                    self.plan.next_present(self.index, present_index)
                };
                out.push(match next {
                    Next::Agent(j) => AgentAction::WakeAgent { index: j },
                    Next::World => AgentAction::WakeWorld(Signal::Command),
                });
                self.counters.ticks += 1;
                Ok(())
            }
            Err(AgentCoreError::NonFinite { .. }) => {
                out.push(AgentAction::Command(self.command(
                    tick,
                    CommandStatus::Diverged,
                    f64::NAN,
                    f64::NAN,
                )));
                out.push(AgentAction::WakeWorld(Signal::Command));
                Ok(())
            }
            Err(e) => {
                out.push(AgentAction::Command(self.command(
                    tick,
                    CommandStatus::Failed,
                    f64::NAN,
                    f64::NAN,
                )));
                out.push(AgentAction::WakeWorld(Signal::Command));
                Err(e)
            }
        }
    }

    /// The neighbour messages that arrived, checked where they enter: non-finite ones and
    /// strangers' are dropped and counted.
    fn take_neighbour_messages(&mut self, tick: u64) -> Result<(), AgentCoreError> {
        for slot in 0..self.inbox.len() {
            let nid = self.core.graph_neighbour_ids()[slot];
            while let Some(m) = self.inbox[slot].pop_front() {
                if m.sender_id != nid {
                    self.counters.ignored_strangers += 1;
                    continue;
                }
                if !m.is_finite() {
                    // It came and was refused: in lockstep the next tick runs on this
                    // neighbour's older values (a stale tick), not a protocol error.
                    self.counters.dropped_non_finite += 1;
                    self.core.refuse(nid, m.tick);
                    continue;
                }
                let terms = ErrorTerms {
                    position_error: m.position_error,
                    velocity_error: m.velocity_error,
                    virtual_velocity_error: m.virtual_velocity_error,
                };
                if self.core.neighbour_ids().binary_search(&nid).is_err() {
                    // From a neighbour not (yet) back: one of its first tick back counts once
                    // it is; anything older is from before it left.
                    if m.tick >= tick && m.tick != u64::MAX {
                        self.early[slot] = Some((m.tick, terms));
                    }
                    continue;
                }
                self.core.accept(nid, m.tick, terms)?;
            }
        }
        Ok(())
    }

    fn command(&self, tick: u64, status: CommandStatus, thrust: f64, moment: f64) -> CommandMsg {
        CommandMsg {
            tick,
            send_ns: 0,
            agent_id: self.id,
            status: status as u32,
            pid: self.pid,
            _reserved: 0,
            thrust,
            moment,
        }
    }
}

/// Appends `v`, dropping the oldest entry when `q` is at `depth` (iceoryx2's safe overflow).
fn push_bounded<T>(q: &mut VecDeque<T>, v: T, depth: usize) {
    if q.len() >= depth {
        q.pop_front();
    }
    q.push_back(v);
}

#[cfg(test)]
mod tests;
