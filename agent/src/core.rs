//! One agent's whole per-tick logic without transport: the neighbour slots, the command
//! filter and the law. The agent process and the in-process simulator both drive it.

use crate::control::{CommandFilter, ErrorTerms, Exchange, LawInputs, LawOutput, step};
use crate::exchange::{ExchangeError, NeighbourSlots, Received};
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
    #[error("agent {id}: the law gave a non-finite value at tick {tick}")]
    NonFinite { id: u32, tick: u64 },
}

#[derive(Debug, Clone)]
pub struct AgentCore {
    id: u32,
    offset: [f64; 2],
    neighbour_ids: Vec<u32>,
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
        Ok(Self {
            id,
            offset: s.agents[index].offset,
            slots: NeighbourSlots::new(neighbour_ids.len()),
            neighbour_ids,
            filter: CommandFilter::default(),
            controller: s.controller,
            vehicle: s.vehicle,
            reference: s.reference.clone(),
            tracker: s.reference_tracker(),
            rate_hz: s.rate_hz,
            realtime: s.mode == vtolflock_common::scenario::Mode::Realtime,
        })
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
        Some(slot)
    }

    /// Stores what neighbour `from` published at `tick`.
    ///
    /// # Errors
    /// [`AgentCoreError::NotANeighbour`]; the message is then ignored.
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
        self.slots.accept(slot, Received { tick, terms });
        Ok(())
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
    /// A missing neighbour message of tick−1, or a non-finite output.
    pub fn tick(&mut self, tick: u64, sensed: &VehicleState) -> Result<LawOutput, AgentCoreError> {
        let exchange = if tick == 0 {
            Exchange::First
        } else if self.realtime {
            Exchange::Received(self.slots.gather_latest(tick))
        } else {
            Exchange::Received(self.slots.gather(tick)?)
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
            dt: 1.0 / self.rate_hz,
        };
        let out = step(sensed, exchange, &law, &mut self.filter);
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
