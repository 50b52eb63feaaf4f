//! The world's lockstep state: N vehicles stepped by RK4, checked, measured and recorded.
//! The world process and the in-process simulator both drive this one type.

use crate::dynamics::rk4_step;
use crate::metrics::{MetricsLog, snapshot};
use crate::report::{Divergence, DivergenceCause, Outcome, RunReport, Series};
use vtolflock_common::math::tick_time;
use vtolflock_common::reference::Reference;
use vtolflock_common::scenario::{Scenario, VehicleParams};
use vtolflock_common::vehicle::{Inputs, VehicleState};

/// Samples kept for the figures, at most; the recording interval follows from it.
const MAX_SERIES_SAMPLES: u64 = 2000;

pub struct WorldEngine {
    vehicle: VehicleParams,
    dt: f64,
    rate_hz: f64,
    reference: Reference,
    divergence_radius_m: f64,
    ids: Vec<u32>,
    offsets: Vec<[f64; 2]>,
    states: Vec<VehicleState>,
    alive: Vec<bool>,
    tick: u64,
    metrics: MetricsLog,
    series: Series,
    record_every: u64,
}

impl WorldEngine {
    #[must_use]
    pub fn new(s: &Scenario) -> Self {
        let states: Vec<VehicleState> = s
            .agents
            .iter()
            .map(|a| VehicleState {
                vx: a.velocity[0],
                vy: a.velocity[1],
                ..VehicleState::at_rest(a.position[0], a.position[1])
            })
            .collect();
        let n = states.len();
        let mut engine = Self {
            vehicle: s.vehicle,
            dt: s.dt(),
            rate_hz: s.rate_hz,
            reference: s.reference.clone(),
            divergence_radius_m: s.divergence_radius_m,
            ids: s.agents.iter().map(|a| a.id).collect(),
            offsets: s.agents.iter().map(|a| a.offset).collect(),
            states,
            alive: vec![true; n],
            tick: 0,
            metrics: MetricsLog::new(s.rate_hz),
            series: Series::new(
                s.agents.iter().map(|a| a.id).collect(),
                (s.ticks() / MAX_SERIES_SAMPLES + 1) as usize,
            ),
            record_every: (s.ticks() / MAX_SERIES_SAMPLES).max(1),
        };
        engine.observe();
        engine
    }

    #[must_use]
    pub fn tick(&self) -> u64 {
        self.tick
    }

    #[must_use]
    pub fn time(&self) -> f64 {
        tick_time(self.tick, self.rate_hz)
    }

    #[must_use]
    pub fn states(&self) -> &[VehicleState] {
        &self.states
    }

    #[must_use]
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Steps every vehicle by one tick with the inputs held (ZOH), in agent order.
    ///
    /// # Errors
    /// [`Divergence`] when a state leaves the finite numbers or the divergence radius; the
    /// engine then stays at the last good tick.
    pub fn step(&mut self, inputs: &[Inputs]) -> Result<(), Divergence> {
        let next_tick = self.tick + 1;
        let centre = self.reference_centre(next_tick);
        for (i, u) in inputs.iter().enumerate().take(self.states.len()) {
            if !self.alive[i] {
                continue;
            }
            if !u.is_finite() {
                return Err(self.divergence(i, DivergenceCause::NonFiniteCommand));
            }
            let next = rk4_step(&self.states[i], u, &self.vehicle, self.dt);
            if !next.is_finite() {
                return Err(self.divergence(i, DivergenceCause::NonFiniteState));
            }
            let distance = (next.x - centre[0]).hypot(next.y - centre[1]);
            // Written so that a NaN distance counts as out of bounds.
            if distance.is_nan() || distance > self.divergence_radius_m {
                return Err(self.divergence(
                    i,
                    DivergenceCause::OutOfBounds {
                        distance_m: distance,
                    },
                ));
            }
            self.states[i] = next;
        }
        self.tick = next_tick;
        self.observe();
        Ok(())
    }

    /// The divergence an agent reported itself (its law produced a non-finite value).
    #[must_use]
    pub fn agent_diverged(&self, index: usize) -> Divergence {
        self.divergence(index, DivergenceCause::NonFiniteCommand)
    }

    fn divergence(&self, index: usize, cause: DivergenceCause) -> Divergence {
        Divergence {
            tick: self.tick,
            at_s: self.time(),
            agent_id: self.ids[index],
            cause,
        }
    }

    fn reference_centre(&self, tick: u64) -> [f64; 2] {
        let p = self.reference.at(tick_time(tick, self.rate_hz)).position;
        if self.reference.is_tracking() {
            [p.x, p.y]
        } else {
            self.centroid()
        }
    }

    fn centroid(&self) -> [f64; 2] {
        let n = self.states.len().max(1) as f64;
        let (sx, sy) = self
            .states
            .iter()
            .fold((0.0, 0.0), |(a, b), s| (a + s.x, b + s.y));
        [sx / n, sy / n]
    }

    fn observe(&mut self) {
        let r = self.reference.is_tracking().then(|| {
            let p = self.reference.at(self.time()).position;
            [p.x, p.y]
        });
        let snap = snapshot(&self.states, &self.offsets, &self.alive, r);
        self.metrics.record(self.tick, snap);
        if self.tick.is_multiple_of(self.record_every) {
            self.series
                .push(self.time(), &self.states, r, snap.formation_error);
        }
    }

    /// Ends the run and hands over everything measured.
    #[must_use]
    pub fn finish(mut self, outcome: Outcome) -> RunReport {
        if !self.tick.is_multiple_of(self.record_every) {
            let r = self.reference.is_tracking().then(|| {
                let p = self.reference.at(self.time()).position;
                [p.x, p.y]
            });
            let snap = snapshot(&self.states, &self.offsets, &self.alive, r);
            self.series
                .push(self.time(), &self.states, r, snap.formation_error);
        }
        RunReport {
            ticks: self.tick,
            tick_loop_wall_s: 0.0,
            sim_time_s: self.time(),
            outcome,
            metrics: self.metrics.summary(),
            final_states: self
                .ids
                .iter()
                .copied()
                .zip(self.states.iter().copied())
                .collect(),
            series: self.series,
        }
    }
}
