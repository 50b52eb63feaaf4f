//! One agent's whole per-tick logic without transport: the neighbour slots, the command
//! filter and the law. The agent process and the in-process simulator both drive it.

use crate::control::{CommandFilter, ErrorTerms, LawInputs, LawOutput, initial_terms, step};
use crate::exchange::{ExchangeError, NeighbourSlots, Received};
use crate::link::{FaultyLink, LinkCounters, Verdict};
use vtolflock_common::math::tick_time;
use vtolflock_common::reference::{Reference, ReferenceTracker};
use vtolflock_common::scenario::{ControllerParams, Scenario, VehicleParams};
use vtolflock_common::vehicle::VehicleState;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AgentCoreError {
    #[error("agent id {id} is not in the scenario")]
    UnknownId { id: u32 },
    #[error("agent {me} got a message from {from}, which is not its neighbour")]
    NotANeighbour { me: u32, from: u32 },
    #[error(transparent)]
    Exchange(#[from] ExchangeError),
    #[error(
        "agent {id}, tick {tick}: lockstep protocol error: no message of tick {wanted} from neighbour {neighbour} ({}). In lockstep every neighbour publishes tick k−1 before the world steps; rather than run on older values, the run stops",
        last.map_or("none seen".to_string(), |t| format!("newest seen: tick {t}"))
    )]
    MissingNeighbour {
        id: u32,
        tick: u64,
        neighbour: u32,
        wanted: u64,
        last: Option<u64>,
    },
    #[error("agent {id}: the law gave a non-finite value at tick {tick}")]
    NonFinite { id: u32, tick: u64 },
}

#[derive(Debug, Clone)]
pub struct AgentCore {
    id: u32,
    offset: [f64; 2],
    /// Every neighbour the scenario's graph gives this agent.
    graph_neighbour_ids: Vec<u32>,
    /// Those still in the flock, ascending.
    neighbour_ids: Vec<u32>,
    /// What each graph neighbour publishes at tick 0, from the scenario ([`initial_terms`]):
    /// the values this agent's tick 0 runs on.
    initial: Vec<ErrorTerms>,
    /// The tick-0 values of the neighbours in `neighbour_ids` (scratch, sized once).
    initial_present: Vec<ErrorTerms>,
    slots: NeighbourSlots,
    filter: CommandFilter,
    controller: ControllerParams,
    vehicle: VehicleParams,
    reference: Reference,
    /// With a mission: the planner's waypoints smoothed into r_d, ṙ_d, r̈_d.
    tracker: Option<ReferenceTracker>,
    rate_hz: f64,
    /// Real-time mode: neighbours' latest terms instead of exactly tick k−1's.
    realtime: bool,
    /// The tick this agent (re)joined at: its command filter starts there, from a θ̄ built
    /// on its neighbours' terms of the tick before (tick 0: their tick-0 terms).
    first_tick: u64,
    link: FaultyLink,
    /// Lockstep ticks run with some neighbour's older values because its k−1 message was
    /// refused as non-finite (a missing one ends the run instead).
    stale_ticks: u64,
    /// The last tick the law ran for: in real time an agent that falls behind skips to the
    /// newest sample, and its filter and tracker must then cover every tick skipped.
    last_tick: Option<u64>,
    /// Whether the last tick's neighbour terms came from messages (not from the scenario).
    last_from_messages: bool,
}

impl AgentCore {
    /// # Errors
    /// [`AgentCoreError::UnknownId`].
    pub fn new(s: &Scenario, id: u32) -> Result<Self, AgentCoreError> {
        let index = s.index_of(id).ok_or(AgentCoreError::UnknownId { id })?;
        let neighbour_ids: Vec<u32> = s
            .graph
            .neighbours(index)
            .iter()
            .map(|&j| s.agents[j].id)
            .collect();
        let all = initial_terms(s);
        let initial = s.graph.neighbours(index).iter().map(|&j| all[j]).collect();
        Ok(Self {
            id,
            offset: s.agents[index].offset,
            slots: NeighbourSlots::new(neighbour_ids.len()),
            initial,
            initial_present: Vec::with_capacity(neighbour_ids.len()),
            graph_neighbour_ids: neighbour_ids.clone(),
            neighbour_ids,
            filter: CommandFilter::default(),
            controller: s.controller,
            vehicle: s.vehicle,
            reference: s.reference.clone(),
            tracker: s.reference_tracker(),
            rate_hz: s.rate_hz,
            realtime: s.mode == vtolflock_common::scenario::Mode::Realtime,
            first_tick: 0,
            link: FaultyLink::new(s, id),
            stale_ticks: 0,
            last_tick: None,
            last_from_messages: false,
        })
    }

    /// Starts afresh at tick `tick` after a restart or a freeze: a new command filter, the
    /// neighbours in `present` only, and (on a mission) the reference tracker in `reference`
    /// (see `ReferenceTracker::to_array`).
    ///
    /// Of the neighbour values, only those of tick `tick − 1` and later count from now on:
    /// the first tick runs on the neighbours' tick−1 terms like any other (the world lets a
    /// newcomer in only once its subscribers were there when they were published, see
    /// `world::membership`), so its filter restarts from a θ̄ built with its neighbours'
    /// real terms. Anything older is from before it left.
    pub fn rejoin(&mut self, tick: u64, present: impl Fn(u32) -> bool, reference: [f64; 6]) {
        self.filter = CommandFilter::default();
        self.neighbour_ids = self
            .graph_neighbour_ids
            .iter()
            .copied()
            .filter(|&j| present(j))
            .collect();
        self.slots = NeighbourSlots::new(self.neighbour_ids.len());
        if let Some(t) = &mut self.tracker {
            *t = ReferenceTracker::from_array(reference, t.params());
        }
        self.first_tick = tick;
        self.last_tick = None;
    }

    /// Every neighbour the graph gives this agent, present or not.
    #[must_use]
    pub fn graph_neighbour_ids(&self) -> &[u32] {
        &self.graph_neighbour_ids
    }

    /// Adds the edge to graph neighbour `id` back (it rejoined); its values count from its
    /// first message on. Returns false if it is not a graph neighbour or already present.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn add_neighbour(&mut self, id: u32) -> bool {
        if self.graph_neighbour_ids.binary_search(&id).is_err() {
            return false;
        }
        match self.neighbour_ids.binary_search(&id) {
            Ok(_) => false,
            Err(slot) => {
                self.neighbour_ids.insert(slot, id);
                self.slots.insert(slot);
                true
            }
        }
    }

    /// The ticks of the neighbour messages the last tick ran on, in neighbour order (empty
    /// at tick 0, which runs on values computed from the scenario).
    #[must_use]
    pub fn used_message_ticks(&self) -> &[u64] {
        if self.last_from_messages {
            self.slots.gathered_ticks()
        } else {
            &[]
        }
    }

    /// Lockstep ticks that had to use a neighbour's older values.
    #[must_use]
    pub fn stale_ticks(&self) -> u64 {
        self.stale_ticks
    }

    /// Whether the law takes each neighbour's newest message rather than exactly the one of
    /// tick k−1 (real time, or scripted link faults on this agent).
    #[must_use]
    pub fn takes_newest(&self) -> bool {
        self.realtime || self.link.is_faulty()
    }

    /// Whether neighbour `from`'s message of `tick` is in, ready for the law.
    #[must_use]
    pub fn holds(&self, from: u32, tick: u64) -> bool {
        self.neighbour_ids
            .binary_search(&from)
            .is_ok_and(|slot| self.slots.holds(slot, tick))
    }

    /// What the scripted link faults did so far.
    #[must_use]
    pub fn link_counters(&self) -> LinkCounters {
        self.link.counters()
    }

    #[must_use]
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Neighbour ids, ascending: the order of the Laplacian sums.
    #[must_use]
    pub fn neighbour_ids(&self) -> &[u32] {
        &self.neighbour_ids
    }

    /// Drops the edge to `id` (the world removed it); the Laplacian runs over the rest from the
    /// next tick on. Returns the slot it had, if it was a neighbour.
    pub fn remove_neighbour(&mut self, id: u32) -> Option<usize> {
        let slot = self.neighbour_ids.binary_search(&id).ok()?;
        self.neighbour_ids.remove(slot);
        self.slots.remove(slot);
        self.link.forget(id);
        Some(slot)
    }

    /// Stores what neighbour `from` published at `tick`.
    ///
    /// # Errors
    /// [`AgentCoreError::NotANeighbour`]; the message is then ignored.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn accept(
        &mut self,
        from: u32,
        tick: u64,
        terms: ErrorTerms,
    ) -> Result<(), AgentCoreError> {
        let slot = self
            .neighbour_ids
            .binary_search(&from)
            .map_err(|_| AgentCoreError::NotANeighbour { me: self.id, from })?;
        if tick.saturating_add(1) < self.first_tick {
            // From before this agent rejoined.
            return Ok(());
        }
        let msg = Received { tick, terms };
        match self.link.judge(from, tick) {
            Verdict::Deliver => self.slots.accept(slot, msg),
            Verdict::Drop => {}
            Verdict::DelayUntil(until) => self.link.hold(until, from, msg),
        }
        Ok(())
    }

    /// Neighbour `from`'s message of `tick` arrived and was refused (non-finite). In lockstep
    /// the tick after runs on that neighbour's older values, counted as a stale tick; a
    /// message that never came is a protocol error instead.
    pub fn refuse(&mut self, from: u32, tick: u64) {
        if let Ok(slot) = self.neighbour_ids.binary_search(&from) {
            self.slots.refuse(slot, tick);
        }
    }

    /// Points the reference at the planner's waypoint (from this tick on).
    pub fn set_waypoint(&mut self, target: [f64; 2]) {
        if let Some(t) = &mut self.tracker {
            t.set_target(target);
        }
    }

    /// Runs the law for tick `tick` on the sensed state.
    ///
    /// # Errors
    /// [`AgentCoreError::MissingNeighbour`] in lockstep when a neighbour's message of
    /// tick−1 never came; a non-finite output.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn tick(&mut self, tick: u64, sensed: &VehicleState) -> Result<LawOutput, AgentCoreError> {
        let (ids, slots, first) = (&self.neighbour_ids, &mut self.slots, self.first_tick);
        self.link.release(tick, |from, msg| {
            if let Ok(slot) = ids.binary_search(&from)
                && msg.tick.saturating_add(1) >= first
            {
                slots.accept(slot, msg);
            }
        });
        self.last_from_messages = tick != 0;
        let neighbours: &[ErrorTerms] = if tick == 0 {
            // SPEC §2: at k = 0 the neighbours' k−1 values are their own tick-0 values.
            self.initial_present.clear();
            for (j, terms) in self.graph_neighbour_ids.iter().zip(&self.initial) {
                if self.neighbour_ids.binary_search(j).is_ok() {
                    self.initial_present.push(*terms);
                }
            }
            &self.initial_present
        } else if self.takes_newest() {
            self.slots.gather_latest(tick)
        } else if self.slots.complete(tick) {
            self.slots.gather(tick)?
        } else if let Some(missing) = self.slots.first_missing_unrefused(tick) {
            return Err(AgentCoreError::MissingNeighbour {
                id: self.id,
                tick,
                neighbour: self.neighbour_ids[missing.neighbour],
                wanted: missing.tick,
                last: missing.last,
            });
        } else {
            // A neighbour's message of k−1 came and was refused (non-finite): go on with
            // its newest values, and count it.
            self.stale_ticks += 1;
            self.slots.gather_latest(tick)
        };
        let law = LawInputs {
            controller: &self.controller,
            vehicle: &self.vehicle,
            offset: self.offset,
            reference: match &self.tracker {
                Some(t) => t.point(),
                None => self.reference.at(tick_time(tick, self.rate_hz)),
            },
            tracking: self.reference.is_tracking(),
            // One tick in lockstep; in real time every tick since the last one run, so that a
            // late agent's command filter and tracker keep up with the clock.
            dt: self.last_tick.filter(|&l| tick > l).map_or(1, |l| tick - l) as f64 / self.rate_hz,
        };
        self.last_tick = Some(tick);
        let out = step(sensed, neighbours, &law, &mut self.filter);
        if let Some(t) = &mut self.tracker {
            t.advance(law.dt);
        }
        if out.inputs.is_finite() && out.published.is_finite() {
            Ok(out)
        } else {
            Err(AgentCoreError::NonFinite { id: self.id, tick })
        }
    }
}
