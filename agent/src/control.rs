//! The distributed backstepping formation law of SPEC §2 (Zhao et al. §3, corrected).
//!
//! Pure: own sensed state, own offset, the reference and the neighbours' published errors in;
//! the inputs and this agent's own published errors out.

use vtolflock_common::math::wrap_angle;
use vtolflock_common::reference::ReferencePoint;
use vtolflock_common::scenario::{ControllerParams, VehicleParams};
use vtolflock_common::vehicle::{Inputs, VehicleState};

/// What an agent publishes to its neighbours each tick, from its own state of that tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorTerms {
    /// z̃1 = r_d + p_i − (z_i, ζ_i) (paper eq 13 with erratum F1: +p_i), m.
    pub position_error: [f64; 2],
    /// ż̃1 = ṙ_d − (ż_i, ζ̇_i), m/s.
    pub velocity_error: [f64; 2],
    /// z̃2 = (ż_i, ζ̇_i) − ṙ_d − β z̃1 − (L z̃1)_i, m/s.
    pub virtual_velocity_error: [f64; 2],
}

impl ErrorTerms {
    #[must_use]
    pub fn is_finite(&self) -> bool {
        self.position_error
            .iter()
            .chain(&self.velocity_error)
            .chain(&self.virtual_velocity_error)
            .all(|v| v.is_finite())
    }
}

/// Which neighbour values the Laplacian terms use at this tick.
#[derive(Debug, Clone, Copy)]
pub enum Exchange<'a> {
    /// The first tick: neighbours' values are taken equal to the agent's own, so every
    /// `(L ·)_i` term is exactly zero.
    First,
    /// The values each neighbour published at tick k−1, in ascending neighbour id.
    Received(&'a [ErrorTerms]),
}

/// The second-order attitude command filter (dynamic surface control), SPEC §2:
/// θf'' = ωn² wrap(θ̄ − θf) − 2 ζf ωn θf'.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandFilter {
    /// θf, rad; `None` until the first tick sets it to θ̄(0).
    angle: Option<f64>,
    /// θf', rad/s.
    rate: f64,
}

impl CommandFilter {
    fn acceleration(angle: f64, rate: f64, target: f64, p: &ControllerParams) -> f64 {
        let wn = p.filter_natural_frequency;
        wn * wn * wrap_angle(target - angle) - 2.0 * p.filter_damping * wn * rate
    }

    /// One RK4 step of the filter with θ̄ held.
    fn advance(angle: f64, rate: f64, target: f64, p: &ControllerParams, dt: f64) -> (f64, f64) {
        let f = |a: f64, r: f64| (r, Self::acceleration(a, r, target, p));
        let k1 = f(angle, rate);
        let k2 = f(angle + dt / 2.0 * k1.0, rate + dt / 2.0 * k1.1);
        let k3 = f(angle + dt / 2.0 * k2.0, rate + dt / 2.0 * k2.1);
        let k4 = f(angle + dt * k3.0, rate + dt * k3.1);
        (
            angle + dt / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0),
            rate + dt / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1),
        )
    }
}

/// Everything one tick of the law needs besides the state and the neighbours.
#[derive(Debug, Clone, Copy)]
pub struct LawInputs<'a> {
    pub controller: &'a ControllerParams,
    pub vehicle: &'a VehicleParams,
    /// Formation offset p_i, m.
    pub offset: [f64; 2],
    /// r_d, ṙ_d, r̈_d at this tick's time.
    pub reference: ReferencePoint,
    /// False for flocking without a reference: r_d and the β terms drop out (SPEC §2).
    pub tracking: bool,
    /// Tick length, s (the filter advances by one step per tick).
    pub dt: f64,
}

/// One tick's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    pub inputs: Inputs,
    /// Published to the neighbours for their tick k+1.
    pub published: ErrorTerms,
    /// θ̄, the attitude the position loop asks for, rad (for diagnostics).
    pub attitude_demand: f64,
}

/// Computes this tick's inputs and advances the command filter.
///
/// (L q)_i = deg_i · q_i(k) − Σ_j q_j(k−1) for q ∈ {z̃1, ż̃1, z̃2}; the sum runs in the order
/// of `neighbours`, so every process and the in-process simulator add in the same order.
#[must_use]
pub fn step(
    own: &VehicleState,
    exchange: Exchange<'_>,
    law: &LawInputs<'_>,
    filter: &mut CommandFilter,
) -> LawOutput {
    let p = law.controller;
    let eps = law.vehicle.epsilon;
    let g = law.vehicle.gravity;
    let (sin, cos) = own.theta.sin_cos();
    let q = [own.x - eps * sin, own.y + eps * (cos - 1.0)];
    let q_dot = [
        own.vx - eps * own.omega * cos,
        own.vy - eps * own.omega * sin,
    ];
    let r = law.reference;
    let (beta, beta5, ref_pos, ref_vel, ref_acc) = if law.tracking {
        (
            p.position_gain,
            p.velocity_error_gain,
            [r.position.x, r.position.y],
            [r.velocity.x, r.velocity.y],
            [r.acceleration.x, r.acceleration.y],
        )
    } else {
        ([0.0; 2], 0.0, [0.0; 2], [0.0; 2], [0.0; 2])
    };

    let mut e1 = [0.0; 2];
    let mut e1_dot = [0.0; 2];
    for a in 0..2 {
        e1[a] = ref_pos[a] + law.offset[a] - q[a];
        e1_dot[a] = ref_vel[a] - q_dot[a];
    }
    let laplacian = |own: [f64; 2], pick: fn(&ErrorTerms) -> [f64; 2]| -> [f64; 2] {
        match exchange {
            Exchange::First => [0.0; 2],
            Exchange::Received(n) => {
                let deg = n.len() as f64;
                let mut out = [deg * own[0], deg * own[1]];
                for m in n {
                    let v = pick(m);
                    out[0] -= v[0];
                    out[1] -= v[1];
                }
                out
            }
        }
    };
    let l_e1 = laplacian(e1, |m| m.position_error);
    let l_e1_dot = laplacian(e1_dot, |m| m.velocity_error);
    let mut e2 = [0.0; 2];
    for a in 0..2 {
        e2[a] = q_dot[a] - ref_vel[a] - beta[a] * e1[a] - l_e1[a];
    }
    let l_e2 = laplacian(e2, |m| m.virtual_velocity_error);
    // Paper eqs 13/14 with errata F2 (−β5 z̃2) and F3 (r̈_d feed-forward).
    let mut accel = [0.0; 2];
    for a in 0..2 {
        accel[a] = ref_acc[a] + beta[a] * e1_dot[a] + l_e1_dot[a]
            - p.consensus_gain[a] * l_e2[a]
            - beta5 * e2[a];
    }
    let (delta, gamma) = (accel[0], accel[1]);
    // Erratum F4: eq 18 misses the +g.
    let thrust_flat = (delta * delta + (gamma + g) * (gamma + g)).sqrt();
    let attitude_demand = (-delta).atan2(gamma + g);

    let angle = *filter.angle.get_or_insert(attitude_demand);
    let rate = filter.rate;
    let filter_accel = CommandFilter::acceleration(angle, rate, attitude_demand, p);
    let [b3, b4] = p.attitude_gain;
    // Erratum F5: eq 30 gains the θ̃ feedback term.
    let moment =
        filter_accel - (b3 + b4) * (own.omega - rate) - b3 * b4 * wrap_angle(own.theta - angle);
    let (next_angle, next_rate) = CommandFilter::advance(angle, rate, attitude_demand, p, law.dt);
    filter.angle = Some(next_angle);
    filter.rate = next_rate;

    LawOutput {
        inputs: Inputs {
            thrust: thrust_flat + eps * own.omega * own.omega,
            moment,
        },
        published: ErrorTerms {
            position_error: e1,
            velocity_error: e1_dot,
            virtual_velocity_error: e2,
        },
        attitude_demand,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::math::Vector2;
    use vtolflock_common::reference::Reference;

    fn law<'a>(
        c: &'a ControllerParams,
        v: &'a VehicleParams,
        offset: [f64; 2],
        reference: ReferencePoint,
    ) -> LawInputs<'a> {
        LawInputs {
            controller: c,
            vehicle: v,
            offset,
            reference,
            tracking: true,
            dt: 1e-3,
        }
    }

    #[test]
    fn agent_on_its_slot_hovers() {
        let (c, v) = (ControllerParams::default(), VehicleParams::default());
        let reference = Reference::Hover {
            position: [5.0, 10.0],
        }
        .at(0.0);
        let own = VehicleState::at_rest(4.0, 11.0);
        let mut f = CommandFilter::default();
        let out = step(
            &own,
            Exchange::First,
            &law(&c, &v, [-1.0, 1.0], reference),
            &mut f,
        );
        assert!((out.inputs.thrust - v.gravity).abs() < 1e-12);
        assert!(out.inputs.moment.abs() < 1e-12);
        assert_eq!(out.published.position_error, [0.0, 0.0]);
        assert_eq!(out.attitude_demand, 0.0);
    }

    #[test]
    fn position_error_pulls_towards_the_slot() {
        let (c, v) = (ControllerParams::default(), VehicleParams::default());
        let reference = Reference::Hover {
            position: [0.0, 0.0],
        }
        .at(0.0);
        // Agent 1 m left of its slot: it must tilt right (θ̄ < 0 gives ẍ > 0) and push.
        let own = VehicleState::at_rest(-1.0, 0.0);
        let mut f = CommandFilter::default();
        let out = step(
            &own,
            Exchange::First,
            &law(&c, &v, [0.0, 0.0], reference),
            &mut f,
        );
        assert!(out.attitude_demand < 0.0);
        assert_eq!(out.published.position_error, [1.0, 0.0]);
        // δ = β5·β1·e1 + β·ė1 … here ė1 = 0: δ = −β1 e2·… > 0 ⇒ θ̄ = atan2(−δ, g).
        let delta = -((c.velocity_error_gain) * (-(c.position_gain[0]) * 1.0));
        assert!((out.attitude_demand - (-delta).atan2(v.gravity)).abs() < 1e-12);
    }

    #[test]
    fn laplacian_uses_own_current_and_neighbours_previous_values() {
        let (c, v) = (ControllerParams::default(), VehicleParams::default());
        let reference = Reference::Hover {
            position: [0.0, 0.0],
        }
        .at(0.0);
        let own = VehicleState::at_rest(0.0, 0.0);
        let neighbour = ErrorTerms {
            position_error: [0.5, 0.0],
            ..ErrorTerms::default()
        };
        let mut f = CommandFilter::default();
        let out = step(
            &own,
            Exchange::Received(&[neighbour]),
            &law(&c, &v, [0.0, 0.0], reference),
            &mut f,
        );
        // (L e1) = 1·0 − 0.5 = −0.5 ⇒ e2.x = 0 − 0 − β1·0 + 0.5.
        assert!((out.published.virtual_velocity_error[0] - 0.5).abs() < 1e-15);
    }

    #[test]
    fn filter_tracks_a_step_in_the_demand() {
        let p = ControllerParams::default();
        let (mut a, mut r) = (0.0, 0.0);
        for _ in 0..1000 {
            (a, r) = CommandFilter::advance(a, r, 0.5, &p, 1e-3);
        }
        // Critically damped at ωn = 40: settled to 1e-6 well within 1 s.
        assert!((a - 0.5).abs() < 1e-6 && r.abs() < 1e-4, "{a} {r}");
    }

    #[test]
    fn flocking_mode_ignores_the_reference() {
        let (c, v) = (ControllerParams::default(), VehicleParams::default());
        let far = Reference::Hover {
            position: [100.0, 100.0],
        }
        .at(0.0);
        let own = VehicleState::at_rest(0.0, 0.0);
        let mut f = CommandFilter::default();
        let mut l = law(&c, &v, [0.0, 0.0], far);
        l.tracking = false;
        let out = step(&own, Exchange::First, &l, &mut f);
        assert_eq!(out.published.position_error, [0.0, 0.0]);
        assert!((out.inputs.thrust - v.gravity).abs() < 1e-12);
        let _ = Vector2::zeros();
    }
}
