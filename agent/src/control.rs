//! The distributed backstepping formation law of SPEC §2 (Zhao et al. §3, corrected).
//!
//! Pure: own sensed state, own offset, the reference and the neighbours' published errors in;
//! the inputs and this agent's own published errors out.

use vtolflock_common::math::wrap_angle;
use vtolflock_common::reference::ReferencePoint;
use vtolflock_common::scenario::{ControllerParams, FilterSampling, Scenario, VehicleParams};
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
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn is_finite(&self) -> bool {
        self.position_error
            .iter()
            .chain(&self.velocity_error)
            .chain(&self.virtual_velocity_error)
            .all(|v| v.is_finite())
    }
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

/// (L q)_i = deg_i · q_i − Σ_j q_j over the given neighbour values, summed in their order.
fn laplacian(
    own: [f64; 2],
    neighbours: &[ErrorTerms],
    pick: fn(&ErrorTerms) -> [f64; 2],
) -> [f64; 2] {
    let deg = neighbours.len() as f64;
    let mut out = [deg * own[0], deg * own[1]];
    for m in neighbours {
        let v = pick(m);
        out[0] -= v[0];
        out[1] -= v[1];
    }
    out
}

/// Computes this tick's inputs and advances the command filter.
///
/// `neighbours` are the terms of this agent's neighbours, in ascending neighbour id: at tick
/// k > 0 what each published at tick k−1; at tick 0 each one's own tick-0 terms, from
/// [`initial_terms`] (SPEC §2, "Exchange"). Then
/// (L q)_i = deg_i · q_i(k) − Σ_j q_j for q ∈ {z̃1, ż̃1, z̃2}; the sum runs in the order
/// given, so every process and the in-process simulator add in the same order.
#[must_use]
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn step(
    own: &VehicleState,
    neighbours: &[ErrorTerms],
    law: &LawInputs<'_>,
    filter: &mut CommandFilter,
) -> LawOutput {
    let p = law.controller;
    let eps = law.vehicle.epsilon;
    let g = law.vehicle.gravity;
    let (sin, cos) = own.theta.sin_cos();
    // Paper eq 2: the flat outputs (z, ζ) and their rates.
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
    let l_e1 = laplacian(e1, neighbours, |m| m.position_error);
    let l_e1_dot = laplacian(e1_dot, neighbours, |m| m.velocity_error);
    let mut e2 = [0.0; 2];
    for a in 0..2 {
        e2[a] = q_dot[a] - ref_vel[a] - beta[a] * e1[a] - l_e1[a];
    }
    let l_e2 = laplacian(e2, neighbours, |m| m.virtual_velocity_error);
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
    let (next_angle, next_rate) = CommandFilter::advance(angle, rate, attitude_demand, p, law.dt);
    // θf'' and θf' as u2 sees them over this tick (see `FilterSampling`).
    let (filter_accel, filter_rate) = match p.filter_sampling {
        FilterSampling::StartOfTick => (
            CommandFilter::acceleration(angle, rate, attitude_demand, p),
            rate,
        ),
        FilterSampling::TickAverage => ((next_rate - rate) / law.dt, (next_angle - angle) / law.dt),
    };
    let [b3, b4] = p.attitude_gain;
    // Erratum F5: eq 30 gains the θ̃ feedback term.
    let moment = filter_accel
        - (b3 + b4) * (own.omega - filter_rate)
        - b3 * b4 * wrap_angle(own.theta - angle);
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

/// What every agent of `s` publishes at tick 0, indexed like `s.agents`, computed from the
/// scenario alone (SPEC §2, "Exchange": at k = 0 the neighbours' k−1 values are their own
/// tick-0 values).
///
/// z̃1 and ż̃1 of agent j need only its initial state, its offset and the reference; z̃2_j
/// needs (L z̃1)_j, so the z̃1 of j's neighbours: two hops. The second pass is the law itself
/// on the first pass's z̃1, so the result is bit for bit what agent j computes at tick 0.
/// The whole graph counts: no process fault can land on tick 0 (the validator moves them to
/// tick 1 at the earliest), so the flock starts whole.
#[must_use]
pub fn initial_terms(s: &Scenario) -> Vec<ErrorTerms> {
    let reference = match s.reference_tracker() {
        Some(t) => t.point(),
        None => s.reference.at(0.0),
    };
    let law = |offset| LawInputs {
        controller: &s.controller,
        vehicle: &s.vehicle,
        offset,
        reference,
        tracking: s.reference.is_tracking(),
        dt: s.dt(),
    };
    // Pass 1: z̃1 and ż̃1 (no neighbour enters them); z̃2 here is without (L z̃1), unused.
    let first: Vec<ErrorTerms> = s
        .agents
        .iter()
        .map(|a| {
            step(
                &a.initial_state(),
                &[],
                &law(a.offset),
                &mut CommandFilter::default(),
            )
            .published
        })
        .collect();
    let mut neighbour_terms = Vec::new();
    s.agents
        .iter()
        .enumerate()
        .map(|(j, a)| {
            neighbour_terms.clear();
            neighbour_terms.extend(s.graph.neighbours(j).iter().map(|&m| first[m]));
            step(
                &a.initial_state(),
                &neighbour_terms,
                &law(a.offset),
                &mut CommandFilter::default(),
            )
            .published
        })
        .collect()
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
        let out = step(&own, &[], &law(&c, &v, [-1.0, 1.0], reference), &mut f);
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
        let out = step(&own, &[], &law(&c, &v, [0.0, 0.0], reference), &mut f);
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
            &[neighbour],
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
        let out = step(&own, &[], &l, &mut f);
        assert_eq!(out.published.position_error, [0.0, 0.0]);
        assert!((out.inputs.thrust - v.gravity).abs() < 1e-12);
        let _ = Vector2::zeros();
    }

    /// Every term of the law at once, against SPEC §2 evaluated by hand (the intermediate
    /// values are in the comments, to 8 digits): a sinusoid reference, so r̈_d ≠ 0 (erratum
    /// F3), and two neighbours with non-zero z̃1, ż̃1 and z̃2, so (L z̃1), (L ż̃1) and (L z̃2)
    /// all count.
    #[test]
    fn sinusoid_reference_and_neighbour_terms_match_the_hand_computation() {
        let (c, v) = (ControllerParams::default(), VehicleParams::default());
        // r_d(t) = (2, 3) + (1, 2) sin(0.5 t + 0.3) at t = 1.2: sin 0.9 = 0.78332691,
        // cos 0.9 = 0.62160997.
        let reference = Reference::Sinusoid {
            center: [2.0, 3.0],
            amplitude: [1.0, 2.0],
            omega: 0.5,
            phase: 0.3,
        }
        .at(1.2);
        let own = VehicleState {
            x: 0.3,
            y: -0.2,
            theta: 0.1,
            vx: 0.5,
            vy: -0.25,
            omega: 0.4,
        };
        let terms = |e1: [f64; 2], e1_dot: [f64; 2], e2: [f64; 2]| ErrorTerms {
            position_error: e1,
            velocity_error: e1_dot,
            virtual_velocity_error: e2,
        };
        let neighbours = [
            terms([0.2, -0.1], [0.05, 0.3], [-0.4, 0.25]),
            terms([-0.3, 0.6], [-0.2, 0.1], [0.15, -0.35]),
        ];
        let mut f = CommandFilter::default();
        let out = step(
            &own,
            &neighbours,
            &law(&c, &v, [1.0, -1.0], reference),
            &mut f,
        );
        let close = |got: f64, want: f64, what: &str| {
            assert!((got - want).abs() < 1e-12, "{what}: got {got}, want {want}");
        };
        // (z, ζ) = (0.3 − 0.1 sin 0.1, −0.2 + 0.1 (cos 0.1 − 1)) = (0.29001666, −0.20049958);
        // z̃1 = r_d + p − (z, ζ) = (2.78332691 + 1, 4.56665382 − 1) − (z, ζ).
        close(
            out.published.position_error[0],
            3.493_310_251_292_166,
            "z̃1.x",
        );
        close(
            out.published.position_error[1],
            3.767_153_402_727_164,
            "z̃1.y",
        );
        // (ż, ζ̇) = (0.5 − 0.04 cos 0.1, −0.25 − 0.04 sin 0.1); ṙ_d = (0.31080498, 0.62160997).
        close(
            out.published.velocity_error[0],
            -0.149_394_849_253_546_7,
            "ż̃1.x",
        );
        close(
            out.published.velocity_error[1],
            0.875_603_304_936_537_7,
            "ż̃1.y",
        );
        // (L z̃1) = 2 z̃1 − (0.2 − 0.3, −0.1 + 0.6) = (7.08662050, 7.03430681);
        // z̃2 = (ż, ζ̇) − ṙ_d − 1.1 z̃1 − (L z̃1).
        close(
            out.published.virtual_velocity_error[0],
            -10.779_866_929_752_167,
            "z̃2.x",
        );
        close(
            out.published.virtual_velocity_error[1],
            -12.053_778_853_390_746,
            "z̃2.y",
        );
        // r̈_d = −(1, 2)·0.25·0.78332691 = (−0.19583173, −0.39166345);
        // (L ż̃1) = 2 ż̃1 − (−0.15, 0.4) = (−0.14878970, 1.35120661);
        // (L z̃2) = 2 z̃2 − (−0.25, −0.1) = (−21.30973386, −24.00755771);
        // a = r̈_d + 1.1 ż̃1 + (L ż̃1) − (L z̃2) − 1.1 z̃2 = (32.65863172, 39.18942124);
        // θ̄ = atan2(−32.65863172, 39.18942124 + 9.81).
        close(out.attitude_demand, -0.587_894_522_401_532, "θ̄");
        // u1 = √(δ² + (γ + g)²) + ε ω² = 58.88573263 + 0.016.
        close(out.inputs.thrust, 58.901_732_630_454_25, "u1");
        // The filter starts at rest on θ̄, so θf'' = θf' = 0 in both samplings:
        // u2 = −(β3 + β4) ω − β3 β4 wrap(θ − θ̄) = −1.6 − 4 (0.1 + 0.58789452).
        close(out.inputs.moment, -4.351_578_089_606_127, "u2");
    }

    /// Both samplings of the command filter in u2 against the exact solution of the filter's
    /// linear ODE over one tick (θ̄ held, |θ̄ − θf| < π): with x = θf − θ̄, x(0) = x0,
    /// ẋ(0) = v0 and ωn = 40, ζf = 1, x(t) = (x0 + (v0 + ωn x0) t) e^(−ωn t).
    #[test]
    fn both_filter_samplings_match_the_exact_filter_over_a_tick() {
        // ε = 0 and an agent at rest on its slot: a = 0, so θ̄ = 0 exactly and u1 = g.
        let v = VehicleParams {
            epsilon: 0.0,
            ..VehicleParams::default()
        };
        let reference = Reference::Hover {
            position: [0.0, 0.0],
        }
        .at(0.0);
        let own = VehicleState {
            theta: 0.05,
            omega: 0.2,
            ..VehicleState::default()
        };
        // `law` ticks at dt = 1 ms.
        let (x0, v0) = (0.3, -2.0);
        let run = |sampling| {
            let c = ControllerParams {
                filter_sampling: sampling,
                ..ControllerParams::default()
            };
            let mut f = CommandFilter {
                angle: Some(x0),
                rate: v0,
            };
            let out = step(&own, &[], &law(&c, &v, [0.0, 0.0], reference), &mut f);
            assert_eq!(out.attitude_demand, 0.0);
            out.inputs.moment
        };
        // Start of tick: θf'' = −ωn² x0 − 2 ωn v0 = −480 + 160, θf' = v0;
        // u2 = −320 − 4 (0.2 + 2) − 4 (0.05 − 0.3) = −327.8.
        let start = run(FilterSampling::StartOfTick);
        assert!((start + 327.8).abs() < 1e-12, "start of tick: {start}");
        // Averages: (ẋ(dt) − v0)/dt = −305.894654, (x(dt) − x0)/dt = −2.155273863;
        // u2 = −305.894654 − 4 (0.2 + 2.155273863) + 1 = −314.3157494 (exact filter; RK4's
        // local error at ωn·dt = 0.04 is far below the tolerance).
        let average = run(FilterSampling::TickAverage);
        assert!(
            (average + 314.315_749_417).abs() < 1e-4,
            "tick average: {average}"
        );
    }

    /// SPEC §2 "Exchange": the tick-0 terms of the paper's agents, two hops computed by hand
    /// (z̃2_j = −ṙ_d − β z̃1_j − (L z̃1)_j with ż = 0, ṙ_d = (0, 2.5)), and the θ̄(0) each
    /// agent then demands, against the figures of the independent check: with the neighbours'
    /// real terms [−167, 62, −86, −167, −53]°, not the [−6, 2, −23, −14, −23]° of zeroed
    /// Laplacian terms.
    #[test]
    fn tick_0_runs_on_the_neighbours_real_tick_0_terms() {
        let s = Scenario::paper().expect("paper");
        let init = initial_terms(&s);
        let want_e2 = [
            [1.617_96, 0.915_8],
            [21.424_7, -21.033_8],
            [-12.617_86, -5.284_2],
            [-5.499_9, -4.064],
            [-32.425_01, -29.233_8],
        ];
        for (i, w) in want_e2.iter().enumerate() {
            let got = init[i].virtual_velocity_error;
            assert!(
                (got[0] - w[0]).abs() < 1e-12 && (got[1] - w[1]).abs() < 1e-12,
                "agent {}: z̃2(0) = {got:?}, want {w:?}",
                i + 1
            );
            assert_eq!(init[i].velocity_error, [0.0, 2.5]);
        }
        let want_deg = [-167.133, 61.854, -85.712, -166.454, -53.171];
        for (i, a) in s.agents.iter().enumerate() {
            let n: Vec<ErrorTerms> = s.graph.neighbours(i).iter().map(|&j| init[j]).collect();
            let l = LawInputs {
                controller: &s.controller,
                vehicle: &s.vehicle,
                offset: a.offset,
                reference: s.reference.at(0.0),
                tracking: true,
                dt: s.dt(),
            };
            let mut f = CommandFilter::default();
            let out = step(&a.initial_state(), &n, &l, &mut f);
            assert_eq!(
                out.published, init[i],
                "agent {}: its own tick-0 terms",
                a.id
            );
            let deg = out.attitude_demand.to_degrees();
            assert!(
                (deg - want_deg[i]).abs() < 5e-4,
                "agent {}: θ̄(0) = {deg:.3}°, want {}°",
                a.id,
                want_deg[i]
            );
        }
    }
}
