//! The continuous-time closed loop of SPEC §2 — law, command filter and plant as one ODE — and
//! a Dormand–Prince 5(4) integrator with adaptive steps to integrate it tightly.
//!
//! Written from SPEC §2 on its own, sharing no code with `agent::control` or `world`: the
//! check of the discrete implementation must not be the implementation. Only the scenario's
//! numbers (initial states, offsets, graph, gains, r_d(t)) come from the workspace.
//!
//! In continuous time the exchange has no delay: every (L q)_i uses the neighbours' values
//! at the same instant. The filter starts at θf(0) = θ̄(0), θf'(0) = 0, with θ̄(0) from the
//! neighbours' real terms (SPEC §2, "Exchange").

#![allow(dead_code)]

use std::f64::consts::PI;
use vtolflock_common::scenario::Scenario;

/// Per agent: x, y, θ, vx, vy, ω, θf, θf'.
const PER_AGENT: usize = 8;

/// Maps an angle into (−π, π].
fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// The closed loop of one scenario.
pub struct ClosedLoop {
    n: usize,
    neighbours: Vec<Vec<usize>>,
    offsets: Vec<[f64; 2]>,
    s: Scenario,
}

/// What the law asks for at one instant, per agent.
struct Demand {
    /// θ̄, rad.
    attitude: Vec<f64>,
    /// u1, m/s².
    thrust: Vec<f64>,
}

impl ClosedLoop {
    pub fn new(s: &Scenario) -> Self {
        let n = s.agents.len();
        let mut neighbours = vec![Vec::new(); n];
        for &(a, b) in s.graph.edges() {
            neighbours[a].push(b);
            neighbours[b].push(a);
        }
        Self {
            n,
            neighbours,
            offsets: s.agents.iter().map(|a| a.offset).collect(),
            s: s.clone(),
        }
    }

    /// r_d, ṙ_d, r̈_d at t (zero without a reference).
    fn reference(&self, t: f64) -> [[f64; 2]; 3] {
        let r = self.s.reference.at(t);
        [
            [r.position.x, r.position.y],
            [r.velocity.x, r.velocity.y],
            [r.acceleration.x, r.acceleration.y],
        ]
    }

    /// SPEC §2's position loop at time t on state y: θ̄ and u1 of every agent.
    fn demand(&self, t: f64, y: &[f64]) -> Demand {
        let c = &self.s.controller;
        let (eps, g) = (self.s.vehicle.epsilon, self.s.vehicle.gravity);
        let tracking = self.s.reference.is_tracking();
        let [rd, rd_dot, rd_ddot] = self.reference(t);
        let (beta, beta5) = if tracking {
            (c.position_gain, c.velocity_error_gain)
        } else {
            ([0.0; 2], 0.0)
        };
        let n = self.n;
        let mut e1 = vec![[0.0; 2]; n];
        let mut e1d = vec![[0.0; 2]; n];
        let mut qd = vec![[0.0; 2]; n];
        for i in 0..n {
            let a = &y[i * PER_AGENT..];
            let (x, yy, th, vx, vy, om) = (a[0], a[1], a[2], a[3], a[4], a[5]);
            let z = [x - eps * th.sin(), yy + eps * (th.cos() - 1.0)];
            qd[i] = [vx - eps * om * th.cos(), vy - eps * om * th.sin()];
            for k in 0..2 {
                e1[i][k] = rd[k] + self.offsets[i][k] - z[k];
                e1d[i][k] = rd_dot[k] - qd[i][k];
            }
        }
        let lap = |v: &[[f64; 2]], i: usize| {
            let mut out = [0.0; 2];
            for &j in &self.neighbours[i] {
                out[0] += v[i][0] - v[j][0];
                out[1] += v[i][1] - v[j][1];
            }
            out
        };
        let mut e2 = vec![[0.0; 2]; n];
        for i in 0..n {
            let l = lap(&e1, i);
            for k in 0..2 {
                e2[i][k] = qd[i][k] - rd_dot[k] - beta[k] * e1[i][k] - l[k];
            }
        }
        let mut attitude = vec![0.0; n];
        let mut thrust = vec![0.0; n];
        for i in 0..n {
            let (l1d, l2) = (lap(&e1d, i), lap(&e2, i));
            let mut acc = [0.0; 2];
            for k in 0..2 {
                acc[k] = rd_ddot[k] + beta[k] * e1d[i][k] + l1d[k]
                    - c.consensus_gain[k] * l2[k]
                    - beta5 * e2[i][k];
            }
            let om = y[i * PER_AGENT + 5];
            attitude[i] = (-acc[0]).atan2(acc[1] + g);
            thrust[i] = (acc[0] * acc[0] + (acc[1] + g) * (acc[1] + g)).sqrt() + eps * om * om;
        }
        Demand { attitude, thrust }
    }

    /// The initial state: the scenario's agents, the filters on θ̄(0) and at rest.
    pub fn initial_state(&self) -> Vec<f64> {
        let mut y = vec![0.0; self.n * PER_AGENT];
        for (i, a) in self.s.agents.iter().enumerate() {
            y[i * PER_AGENT..i * PER_AGENT + 6].copy_from_slice(&[
                a.position[0],
                a.position[1],
                0.0,
                a.velocity[0],
                a.velocity[1],
                0.0,
            ]);
        }
        let d = self.demand(0.0, &y);
        for i in 0..self.n {
            y[i * PER_AGENT + 6] = d.attitude[i];
        }
        y
    }

    /// ẏ = f(t, y): SPEC §1's plant under SPEC §2's law and command filter.
    pub fn rhs(&self, t: f64, y: &[f64], dy: &mut [f64]) {
        let c = &self.s.controller;
        let (eps, g) = (self.s.vehicle.epsilon, self.s.vehicle.gravity);
        let d = self.demand(t, y);
        let wn = c.filter_natural_frequency;
        let [b3, b4] = c.attitude_gain;
        for i in 0..self.n {
            let a = &y[i * PER_AGENT..(i + 1) * PER_AGENT];
            let (th, vx, vy, om, thf, thf_d) = (a[2], a[3], a[4], a[5], a[6], a[7]);
            let thf_dd = wn * wn * wrap(d.attitude[i] - thf) - 2.0 * c.filter_damping * wn * thf_d;
            let u2 = thf_dd - (b3 + b4) * (om - thf_d) - b3 * b4 * wrap(th - thf);
            let u1 = d.thrust[i];
            let o = &mut dy[i * PER_AGENT..(i + 1) * PER_AGENT];
            o[0] = vx;
            o[1] = vy;
            o[2] = om;
            o[3] = -u1 * th.sin() + eps * u2 * th.cos();
            o[4] = u1 * th.cos() + eps * u2 * th.sin() - g;
            o[5] = u2;
            o[6] = thf_d;
            o[7] = thf_dd;
        }
    }

    /// SPEC's metrics on true positions: formation error, and centroid error (if tracking).
    pub fn metrics(&self, t: f64, y: &[f64]) -> (f64, Option<f64>) {
        let mut worst: f64 = 0.0;
        let (mut cx, mut cy) = (0.0, 0.0);
        for i in 0..self.n {
            let (xi, yi) = (y[i * PER_AGENT], y[i * PER_AGENT + 1]);
            cx += xi - self.offsets[i][0];
            cy += yi - self.offsets[i][1];
            for j in i + 1..self.n {
                let (xj, yj) = (y[j * PER_AGENT], y[j * PER_AGENT + 1]);
                let dx = (xi - xj) - (self.offsets[i][0] - self.offsets[j][0]);
                let dy = (yi - yj) - (self.offsets[i][1] - self.offsets[j][1]);
                worst = worst.max(dx.hypot(dy));
            }
        }
        let centroid = self.s.reference.is_tracking().then(|| {
            let [rd, _, _] = self.reference(t);
            (cx / self.n as f64 - rd[0]).hypot(cy / self.n as f64 - rd[1])
        });
        (worst, centroid)
    }

    pub fn agents(&self) -> usize {
        self.n
    }
}

/// What one integration found.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// (threshold m, last time the formation error went below it and stayed, s).
    pub below_from: Vec<(f64, Option<f64>)>,
    /// (t, formation error m, centroid error m) at each requested sample time.
    pub samples: Vec<(f64, f64, Option<f64>)>,
    /// θ of every agent at the end, in turns (θ / 2π).
    pub final_turns: Vec<f64>,
    /// Velocity disagreement max |v_i − v_j| at the end, m/s.
    pub final_velocity_disagreement: f64,
    /// The flock's mean velocity at the end, m/s.
    pub final_mean_velocity: [f64; 2],
    pub accepted_steps: u64,
    pub rejected_steps: u64,
}

// Dormand–Prince 5(4) tableau (Dormand & Prince 1980; Hairer, Nørsett & Wanner, Table 5.2).
const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// 5th-order weights (the last row of A: the method is FSAL) minus the 4th-order ones.
const E: [f64; 7] = [
    35.0 / 384.0 - 5179.0 / 57600.0,
    0.0,
    500.0 / 1113.0 - 7571.0 / 16695.0,
    125.0 / 192.0 - 393.0 / 640.0,
    -2187.0 / 6784.0 + 92097.0 / 339200.0,
    11.0 / 84.0 - 187.0 / 2100.0,
    -1.0 / 40.0,
];

/// Integrates the closed loop of `s` from 0 to `t_end` with Dormand–Prince 5(4), local error
/// per component below `rtol · max(|y|, |y_new|) + atol` (atol = rtol), steps at most
/// `max_step` long and landing exactly on each of `sample_times`. Formation thresholds are
/// crossed between accepted steps; the crossing is interpolated linearly (steps are far
/// shorter than the error's time scale).
pub fn integrate(
    s: &Scenario,
    t_end: f64,
    rtol: f64,
    max_step: f64,
    thresholds: &[f64],
    sample_times: &[f64],
) -> Trajectory {
    let sys = ClosedLoop::new(s);
    let dim = sys.agents() * PER_AGENT;
    let mut y = sys.initial_state();
    let mut k: Vec<Vec<f64>> = vec![vec![0.0; dim]; 7];
    let mut stage = vec![0.0; dim];
    let mut y_new = vec![0.0; dim];
    let (mut t, mut h) = (0.0_f64, 1e-6_f64);
    sys.rhs(t, &y, &mut k[0]);
    let mut below_from: Vec<Option<f64>> = vec![None; thresholds.len()];
    let (mut err_prev, _) = sys.metrics(t, &y);
    for (b, &thr) in below_from.iter_mut().zip(thresholds) {
        if err_prev < thr {
            *b = Some(0.0);
        }
    }
    let mut samples = Vec::new();
    let mut pending: Vec<f64> = sample_times.to_vec();
    pending.sort_by(f64::total_cmp);
    let (mut accepted, mut rejected) = (0u64, 0u64);
    while t < t_end {
        let next_stop = pending.first().copied().unwrap_or(t_end).min(t_end);
        let lands = t + h >= next_stop;
        let step = if lands {
            next_stop - t
        } else {
            h.min(max_step)
        };
        for s_i in 1..7 {
            for d in 0..dim {
                let mut acc = y[d];
                for (j, kj) in k.iter().enumerate().take(s_i) {
                    acc += step * A[s_i][j] * kj[d];
                }
                stage[d] = acc;
            }
            sys.rhs(t + C[s_i] * step, &stage, &mut k[s_i]);
            if s_i == 6 {
                y_new.copy_from_slice(&stage);
            }
        }
        let mut err: f64 = 0.0;
        for d in 0..dim {
            let mut e = 0.0;
            for (j, kj) in k.iter().enumerate() {
                e += E[j] * kj[d];
            }
            let scale = rtol * (1.0 + y[d].abs().max(y_new[d].abs()));
            err = err.max((step * e).abs() / scale);
        }
        if err <= 1.0 {
            accepted += 1;
            let t_new = if lands { next_stop } else { t + step };
            let (e_new, c_new) = sys.metrics(t_new, &y_new);
            for (b, &thr) in below_from.iter_mut().zip(thresholds) {
                if e_new >= thr {
                    *b = None;
                } else if b.is_none() {
                    // Crossed down inside this step.
                    let f = if err_prev > e_new {
                        (err_prev - thr) / (err_prev - e_new)
                    } else {
                        1.0
                    };
                    *b = Some(t + f.clamp(0.0, 1.0) * (t_new - t));
                }
            }
            err_prev = e_new;
            if lands && !pending.is_empty() && next_stop == pending[0] {
                samples.push((next_stop, e_new, c_new));
                pending.remove(0);
            }
            t = t_new;
            y.copy_from_slice(&y_new);
            // First same as last: f(t_new, y_new) is the next step's first stage.
            k.swap(0, 6);
        } else {
            rejected += 1;
        }
        // Standard controller: safety 0.9, growth in [0.2, 5].
        let factor = if err == 0.0 {
            5.0
        } else {
            (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
        };
        h = (step * factor).min(max_step);
    }
    let n = sys.agents();
    let final_turns = (0..n).map(|i| y[i * PER_AGENT + 2] / (2.0 * PI)).collect();
    let mut vdis: f64 = 0.0;
    let mut mean = [0.0; 2];
    for i in 0..n {
        mean[0] += y[i * PER_AGENT + 3] / n as f64;
        mean[1] += y[i * PER_AGENT + 4] / n as f64;
        for j in i + 1..n {
            let dvx = y[i * PER_AGENT + 3] - y[j * PER_AGENT + 3];
            let dvy = y[i * PER_AGENT + 4] - y[j * PER_AGENT + 4];
            vdis = vdis.max(dvx.hypot(dvy));
        }
    }
    Trajectory {
        below_from: thresholds.iter().copied().zip(below_from).collect(),
        samples,
        final_turns,
        final_velocity_disagreement: vdis,
        final_mean_velocity: mean,
        accepted_steps: accepted,
        rejected_steps: rejected,
    }
}
