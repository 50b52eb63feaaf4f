//! The world's lockstep state: N vehicles stepped by RK4, checked, measured and recorded.
//! The world process and the in-process simulator both drive this one type.

use crate::dynamics::rk4_step;
use crate::metrics::{MetricsLog, MetricsScratch};
use crate::report::{Divergence, DivergenceCause, Outcome, RunReport, Series};
use vtolflock_common::math::tick_time;
use vtolflock_common::reference::{Reference, ReferencePoint, ReferenceTracker};
use vtolflock_common::scenario::{Failsafe, Scenario, VehicleParams};
use vtolflock_common::vehicle::{Inputs, VehicleState};

/// Samples kept for the figures, at most; the recording interval follows from it.
const MAX_SERIES_SAMPLES: u64 = 2000;

pub struct WorldEngine {
    vehicle: VehicleParams,
    dt: f64,
    rate_hz: f64,
    reference: Reference,
    /// With a mission: the same tracker every agent runs, for metrics and the laser heading.
    tracker: Option<ReferenceTracker>,
    divergence_radius_m: f64,
    ids: Vec<u32>,
    offsets: Vec<[f64; 2]>,
    states: Vec<VehicleState>,
    alive: Vec<bool>,
    failsafe: Failsafe,
    /// Commands the actuator limits clamped, per agent.
    clamped: Vec<u64>,
    tick: u64,
    metrics: MetricsLog,
    scratch: MetricsScratch,
    series: Series,
    record_every: u64,
}

impl WorldEngine {
    /// `tracker`: the mission's reference tracker, as the agents build it.
    #[must_use]
    pub fn new(s: &Scenario, tracker: Option<ReferenceTracker>) -> Self {
        let states: Vec<VehicleState> = s.agents.iter().map(|a| a.initial_state()).collect();
        let n = states.len();
        let mut engine = Self {
            vehicle: s.vehicle,
            dt: s.dt(),
            rate_hz: s.rate_hz,
            reference: s.reference.clone(),
            tracker,
            divergence_radius_m: s.divergence_radius_m,
            ids: s.agents.iter().map(|a| a.id).collect(),
            offsets: s.agents.iter().map(|a| a.offset).collect(),
            states,
            alive: vec![true; n],
            failsafe: s.failsafe,
            clamped: vec![0; n],
            tick: 0,
            metrics: MetricsLog::new(s.rate_hz),
            scratch: MetricsScratch::default(),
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

    /// r_d, ṙ_d, r̈_d at the current tick.
    #[must_use]
    pub fn reference_point(&self) -> ReferencePoint {
        match &self.tracker {
            Some(t) => t.point(),
            None => self.reference.at(self.time()),
        }
    }

    /// Points the mission's reference at a new waypoint from this tick on.
    pub fn set_waypoint(&mut self, target: [f64; 2]) {
        if let Some(t) = &mut self.tracker {
            t.set_target(target);
        }
    }

    #[must_use]
    pub fn offsets(&self) -> &[[f64; 2]] {
        &self.offsets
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
                if self.failsafe == Failsafe::Hover {
                    let s = &self.states[i];
                    let (u, _) = self.vehicle.saturate(hover_failsafe(s, &self.vehicle));
                    let next = rk4_step(s, &u, &self.vehicle, self.dt);
                    // Out of the flock: neither measured nor a reason to stop the run.
                    if next.is_finite() {
                        self.states[i] = next;
                    }
                }
                continue;
            }
            if !u.is_finite() {
                return Err(self.divergence(i, DivergenceCause::NonFiniteCommand));
            }
            let (u, clamped) = self.vehicle.saturate(*u);
            self.clamped[i] += u64::from(clamped);
            let next = rk4_step(&self.states[i], &u, &self.vehicle, self.dt);
            if !next.is_finite() {
                return Err(self.divergence(i, DivergenceCause::NonFiniteState));
            }
            let (dx, dy) = (next.x - centre[0], next.y - centre[1]);
            // Squared, to spare a hypot per vehicle and tick; a NaN counts as out of bounds.
            let (d_sq, radius) = (dx * dx + dy * dy, self.divergence_radius_m);
            if d_sq.is_nan() || d_sq > radius * radius {
                return Err(self.divergence(
                    i,
                    DivergenceCause::OutOfBounds {
                        distance_m: dx.hypot(dy),
                    },
                ));
            }
            self.states[i] = next;
        }
        if let Some(t) = &mut self.tracker {
            t.advance(self.dt);
        }
        self.tick = next_tick;
        self.observe();
        Ok(())
    }

    /// Removes agent `index` (its process died): its vehicle stops being integrated and
    /// measured from this tick on.
    pub fn remove(&mut self, index: usize) {
        if let Some(a) = self.alive.get_mut(index) {
            *a = false;
        }
    }

    /// Takes agent `index` back (it rejoined): its vehicle goes on from where it was left.
    pub fn readmit(&mut self, index: usize) {
        if let Some(a) = self.alive.get_mut(index) {
            *a = true;
        }
    }

    #[must_use]
    pub fn alive(&self) -> &[bool] {
        &self.alive
    }

    /// The mission's reference tracker state (`ReferenceTracker::to_array`), zeros without.
    #[must_use]
    pub fn tracker_state(&self) -> [f64; 6] {
        self.tracker
            .as_ref()
            .map_or([0.0; 6], ReferenceTracker::to_array)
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
        let p = match &self.tracker {
            Some(t) => t.point().position,
            None => self.reference.at(tick_time(tick, self.rate_hz)).position,
        };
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

    fn reference_now(&self) -> Option<[f64; 2]> {
        self.reference.is_tracking().then(|| {
            let p = self.reference_point().position;
            [p.x, p.y]
        })
    }

    fn observe(&mut self) {
        let r = self.reference_now();
        let snap = self
            .scratch
            .snapshot(&self.states, &self.offsets, &self.alive, r);
        self.metrics.record(self.tick, snap);
        if self.tick.is_multiple_of(self.record_every) {
            self.series
                .push(self.time(), &self.states, r, snap.formation_error);
        }
    }

    /// Formation, centroid and velocity figures at the current tick (over the agents in the
    /// flock).
    #[must_use]
    pub fn metrics_now(&self) -> crate::metrics::Snapshot {
        self.metrics.last()
    }

    /// Formation error at the current tick (over the agents in the flock), m.
    #[must_use]
    pub fn formation_error(&self) -> f64 {
        self.metrics.last().formation_error
    }

    /// Ends the run and hands over everything measured.
    #[must_use]
    pub fn finish(mut self, outcome: Outcome) -> RunReport {
        if !self.tick.is_multiple_of(self.record_every) {
            let r = self.reference_now();
            let snap = self
                .scratch
                .snapshot(&self.states, &self.offsets, &self.alive, r);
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
            mission: None,
            faults: Vec::new(),
            planner_faults: Vec::new(),
            clamped_commands: self.clamped,
            counters: None,
            latency: None,
            realtime: None,
            cpu: None,
        }
    }
}

/// The onboard fallback of a lost agent's vehicle: level the attitude (a PD moment, 5 rad/s
/// critically damped) and carry its weight (u = g / cos θ, with cos θ kept ≥ 0.2).
fn hover_failsafe(s: &VehicleState, v: &VehicleParams) -> Inputs {
    const KP: f64 = 25.0;
    const KD: f64 = 10.0;
    Inputs {
        thrust: v.gravity / s.theta.cos().max(0.2),
        moment: -KP * vtolflock_common::math::wrap_angle(s.theta) - KD * s.omega,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actuator_limits_clamp_and_count_only_what_is_out_of_range() {
        let text = vtolflock_common::scenario::PAPER_TOML.replace(
            "[vehicle]",
            "[vehicle]\nthrust_limits = [0.0, 12.0]\nmoment_limit = 5.0",
        );
        let s = Scenario::from_toml_str(&text, "limits.toml").expect("valid");
        let mut limited = WorldEngine::new(&s, None);
        let mut free = WorldEngine::new(&Scenario::paper().expect("paper"), None);
        let within = Inputs {
            thrust: 9.81,
            moment: 1.0,
        };
        let beyond = Inputs {
            thrust: 30.0,
            moment: -40.0,
        };
        let clamped = Inputs {
            thrust: 12.0,
            moment: -5.0,
        };
        let n = s.agents.len();
        let mut u = vec![within; n];
        u[1] = beyond;
        limited.step(&u).expect("step");
        u[1] = clamped;
        free.step(&u).expect("step");
        assert_eq!(
            limited.states(),
            free.states(),
            "a clamped command acts as the limit itself"
        );
        let r = limited.finish(Outcome::Completed);
        assert_eq!(r.clamped_commands, [0, 1, 0, 0, 0]);
    }

    #[test]
    fn a_lost_vehicle_is_parked_or_levelled_by_the_failsafe() {
        let mut s = Scenario::paper().expect("paper");
        let hover = |s: &Scenario| {
            let mut e = WorldEngine::new(s, None);
            e.states[0].theta = 0.4;
            e.states[0].omega = -1.0;
            e.states[0].vx = 0.5;
            e.remove(0);
            let start = e.states[0];
            let u = vec![Inputs::default(); s.agents.len()];
            let mut at = Vec::new();
            for k in 1..=4000 {
                e.step(&u).expect("step");
                if k % 2000 == 0 {
                    at.push(e.states[0]);
                }
            }
            (start, at[0], at[1])
        };
        let (start, _, parked) = hover(&s);
        assert_eq!(start, parked, "removed: not integrated");
        s.failsafe = Failsafe::Hover;
        let (_, at2, at4) = hover(&s);
        assert!(
            at4.theta.abs() < 1e-3 && at4.omega.abs() < 1e-3,
            "levelled: {at4:?}"
        );
        assert!(at4.vy.abs() < 0.05, "carries its weight: {at4:?}");
        assert!(
            (at4.vx - at2.vx).abs() < 1e-3 && (at4.x - at2.x - 2.0 * at2.vx).abs() < 1e-2,
            "then drifts at a constant velocity: {at2:?} {at4:?}"
        );
    }
}
