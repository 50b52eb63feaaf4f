//! Planar VTOL dynamics (SPEC §1) and the classic RK4 step the world integrates them with.

use vtolflock_common::scenario::VehicleParams;
use vtolflock_common::vehicle::{Inputs, VehicleState};

/// Time derivative of the state under held inputs: paper eq 1 with erratum (−u1 sin θ).
///
/// ẍ = −u1 sin θ + ε u2 cos θ,  ÿ = u1 cos θ + ε u2 sin θ − g,  θ̈ = u2.
#[must_use]
pub fn derivative(s: &VehicleState, u: &Inputs, p: &VehicleParams) -> VehicleState {
    let (sin, cos) = s.theta.sin_cos();
    VehicleState {
        x: s.vx,
        y: s.vy,
        theta: s.omega,
        vx: -u.thrust * sin + p.epsilon * u.moment * cos,
        vy: u.thrust * cos + p.epsilon * u.moment * sin - p.gravity,
        omega: u.moment,
    }
}

fn axpy(s: &VehicleState, h: f64, d: &VehicleState) -> VehicleState {
    VehicleState {
        x: s.x + h * d.x,
        y: s.y + h * d.y,
        theta: s.theta + h * d.theta,
        vx: s.vx + h * d.vx,
        vy: s.vy + h * d.vy,
        omega: s.omega + h * d.omega,
    }
}

/// One classic fourth-order Runge–Kutta step of length `dt` with the inputs held (ZOH).
#[must_use]
pub fn rk4_step(s: &VehicleState, u: &Inputs, p: &VehicleParams, dt: f64) -> VehicleState {
    let k1 = derivative(s, u, p);
    let k2 = derivative(&axpy(s, dt / 2.0, &k1), u, p);
    let k3 = derivative(&axpy(s, dt / 2.0, &k2), u, p);
    let k4 = derivative(&axpy(s, dt, &k3), u, p);
    let w = dt / 6.0;
    VehicleState {
        x: s.x + w * (k1.x + 2.0 * k2.x + 2.0 * k3.x + k4.x),
        y: s.y + w * (k1.y + 2.0 * k2.y + 2.0 * k3.y + k4.y),
        theta: s.theta + w * (k1.theta + 2.0 * k2.theta + 2.0 * k3.theta + k4.theta),
        vx: s.vx + w * (k1.vx + 2.0 * k2.vx + 2.0 * k3.vx + k4.vx),
        vy: s.vy + w * (k1.vy + 2.0 * k2.vy + 2.0 * k3.vy + k4.vy),
        omega: s.omega + w * (k1.omega + 2.0 * k2.omega + 2.0 * k3.omega + k4.omega),
    }
}

/// The flat outputs of paper eq 2: `z = x − ε sin θ`, `ζ = y + ε (cos θ − 1)` and their rates
/// `ż = vx − ε ω cos θ`, `ζ̇ = vy − ε ω sin θ`. Returns `([z, ζ], [ż, ζ̇])`.
#[must_use]
pub fn flat_outputs(s: &VehicleState, epsilon: f64) -> ([f64; 2], [f64; 2]) {
    let (sin, cos) = s.theta.sin_cos();
    (
        [s.x - epsilon * sin, s.y + epsilon * (cos - 1.0)],
        [
            s.vx - epsilon * s.omega * cos,
            s.vy - epsilon * s.omega * sin,
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: VehicleParams = VehicleParams {
        epsilon: 0.1,
        gravity: 9.81,
        thrust_limits: None,
        moment_limit: None,
    };

    #[test]
    fn free_fall_matches_closed_form() {
        let mut s = VehicleState::at_rest(1.0, 100.0);
        let u = Inputs::default();
        for _ in 0..1000 {
            s = rk4_step(&s, &u, &P, 1e-3);
        }
        // RK4 is exact on a quadratic: y = y0 − g t²/2 at t = 1.
        assert!((s.y - (100.0 - 9.81 / 2.0)).abs() < 1e-9, "{}", s.y);
        assert!((s.vy + 9.81).abs() < 1e-9);
        assert_eq!(s.x, 1.0);
        assert_eq!(s.theta, 0.0);
    }

    #[test]
    fn hover_is_an_equilibrium() {
        let s0 = VehicleState::at_rest(3.0, 7.0);
        let u = Inputs {
            thrust: P.gravity,
            moment: 0.0,
        };
        let mut s = s0;
        for _ in 0..5000 {
            s = rk4_step(&s, &u, &P, 1e-3);
        }
        assert_eq!(s, s0);
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        // A rolling, thrusting vehicle: nonlinear in θ.
        let s0 = VehicleState {
            x: 0.0,
            y: 0.0,
            theta: 0.3,
            vx: 1.0,
            vy: -0.5,
            omega: 0.8,
        };
        let u = Inputs {
            thrust: 12.0,
            moment: 1.5,
        };
        let run = |steps: usize| {
            let dt = 1.0 / steps as f64;
            let mut s = s0;
            for _ in 0..steps {
                s = rk4_step(&s, &u, &P, dt);
            }
            s
        };
        let exact = run(4096);
        let err = |n| {
            let s = run(n);
            ((s.x - exact.x).powi(2) + (s.y - exact.y).powi(2)).sqrt()
        };
        let (e1, e2, e3) = (err(32), err(64), err(128));
        let (o1, o2) = ((e1 / e2).log2(), (e2 / e3).log2());
        assert!(
            (o1 - 4.0).abs() < 0.3 && (o2 - 4.0).abs() < 0.3,
            "orders {o1} {o2}"
        );
    }

    #[test]
    fn transform_identities_of_eq_2_and_3() {
        // z̈ = −ũ sin θ and ζ̈ = ũ cos θ − g with ũ = u1 − ε ω², checked by differentiating
        // the flat outputs along the exact dynamics.
        let s = VehicleState {
            x: 0.4,
            y: -1.0,
            theta: 0.7,
            vx: 0.3,
            vy: 1.1,
            omega: -1.3,
        };
        let u = Inputs {
            thrust: 11.0,
            moment: 2.2,
        };
        let d = derivative(&s, &u, &P);
        let (q, qd) = flat_outputs(&s, P.epsilon);
        let (sin, cos) = s.theta.sin_cos();
        // ż, ζ̇ from the chain rule agree with the formulae.
        assert!((qd[0] - (d.x - P.epsilon * cos * d.theta)).abs() < 1e-12);
        assert!((qd[1] - (d.y - P.epsilon * sin * d.theta)).abs() < 1e-12);
        let h = 1e-6;
        let ahead = flat_outputs(&axpy(&s, h, &d), P.epsilon);
        let behind = flat_outputs(&axpy(&s, -h, &d), P.epsilon);
        let zdd = (ahead.1[0] - behind.1[0]) / (2.0 * h);
        let cdd = (ahead.1[1] - behind.1[1]) / (2.0 * h);
        let u_tilde = u.thrust - P.epsilon * s.omega * s.omega;
        assert!(
            (zdd + u_tilde * sin).abs() < 1e-6,
            "z̈ {zdd} vs {}",
            -u_tilde * sin
        );
        assert!((cdd - (u_tilde * cos - P.gravity)).abs() < 1e-6);
        // And the positions: z − x = −ε sin θ.
        assert!((q[0] - (s.x - P.epsilon * sin)).abs() < 1e-15);
    }
}
