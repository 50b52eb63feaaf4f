//! The desired centroid trajectory r_d(t) and its derivatives (SPEC §2, paper §4).

use crate::math::Vector2;
use serde::{Deserialize, Serialize};

/// r_d, ṙ_d and r̈_d at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferencePoint {
    pub position: Vector2,
    pub velocity: Vector2,
    pub acceleration: Vector2,
}

/// What the flock's centroid should do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Reference {
    /// `r_d(t) = center + amplitude · sin(omega·t + phase)`, per axis. The paper's scenario is
    /// center (5, 10), amplitude (0, 2.5), omega 1 rad/s.
    Sinusoid {
        center: [f64; 2],
        amplitude: [f64; 2],
        /// rad/s
        omega: f64,
        /// rad
        #[serde(default)]
        phase: f64,
    },
    /// `r_d(t) = start + velocity · t`.
    ConstantVelocity { start: [f64; 2], velocity: [f64; 2] },
    /// `r_d(t) = position`.
    Hover { position: [f64; 2] },
    /// Flocking without a reference (the paper's first objective): the law drops r_d and the
    /// β terms, and only the neighbour consensus remains.
    None,
    /// The planner's waypoints, through a [`ReferenceTracker`] starting at `start`
    /// (`at` gives that start, at rest).
    Planner { start: [f64; 2] },
}

impl Reference {
    /// The paper's sinusoid, §4.
    #[must_use]
    pub fn paper() -> Self {
        Self::Sinusoid {
            center: [5.0, 10.0],
            amplitude: [0.0, 2.5],
            omega: 1.0,
            phase: 0.0,
        }
    }

    /// Whether the law tracks a reference at all.
    #[must_use]
    pub fn is_tracking(&self) -> bool {
        !matches!(self, Self::None)
    }

    /// r_d, ṙ_d, r̈_d at time `t` (s). `None` gives zeros.
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn at(&self, t: f64) -> ReferencePoint {
        match *self {
            Self::Sinusoid {
                center,
                amplitude,
                omega,
                phase,
            } => {
                let (s, c) = (omega * t + phase).sin_cos();
                let a = Vector2::from(amplitude);
                ReferencePoint {
                    position: Vector2::from(center) + a * s,
                    velocity: a * (omega * c),
                    acceleration: a * (-omega * omega * s),
                }
            }
            Self::ConstantVelocity { start, velocity } => ReferencePoint {
                position: Vector2::from(start) + Vector2::from(velocity) * t,
                velocity: Vector2::from(velocity),
                acceleration: Vector2::zeros(),
            },
            Self::Hover { position } | Self::Planner { start: position } => ReferencePoint {
                position: Vector2::from(position),
                velocity: Vector2::zeros(),
                acceleration: Vector2::zeros(),
            },
            Self::None => ReferencePoint {
                position: Vector2::zeros(),
                velocity: Vector2::zeros(),
                acceleration: Vector2::zeros(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_reference_matches_its_closed_form() {
        let r = Reference::paper();
        let p = r.at(std::f64::consts::FRAC_PI_2);
        assert!((p.position - Vector2::new(5.0, 12.5)).norm() < 1e-12);
        assert!(p.velocity.norm() < 1e-12);
        assert!((p.acceleration - Vector2::new(0.0, -2.5)).norm() < 1e-12);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let r = Reference::Sinusoid {
            center: [1.0, 2.0],
            amplitude: [0.7, 2.5],
            omega: 1.3,
            phase: 0.2,
        };
        let (t, h) = (0.9, 1e-5);
        let fd_v = (r.at(t + h).position - r.at(t - h).position) / (2.0 * h);
        let fd_a = (r.at(t + h).velocity - r.at(t - h).velocity) / (2.0 * h);
        assert!((fd_v - r.at(t).velocity).norm() < 1e-8);
        assert!((fd_a - r.at(t).acceleration).norm() < 1e-8);
    }
}

/// Turns the planner's waypoints into a reference with bounded derivatives: a critically
/// damped second-order follower of the latest waypoint, its acceleration and speed clamped.
/// World, agents and the in-process simulator each run one, fed the same waypoints at the
/// same ticks, so all of them see the same r_d, ṙ_d, r̈_d bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerParams {
    /// Natural frequency of the follower, rad/s. Default 1.5.
    pub natural_frequency: f64,
    /// Largest |r̈_d|, m/s². Default 1.0.
    pub max_acceleration: f64,
    /// Largest |ṙ_d|, m/s. Default 1.0.
    pub max_speed: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            natural_frequency: 1.5,
            max_acceleration: 1.0,
            max_speed: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceTracker {
    params: TrackerParams,
    position: Vector2,
    velocity: Vector2,
    target: Vector2,
}

fn clamp_norm(v: Vector2, max: f64) -> Vector2 {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

impl ReferenceTracker {
    /// At rest at `start`, aiming at it.
    #[must_use]
    pub fn new(start: [f64; 2], params: TrackerParams) -> Self {
        let p = Vector2::from(start);
        Self {
            params,
            position: p,
            velocity: Vector2::zeros(),
            target: p,
        }
    }

    pub fn set_target(&mut self, target: [f64; 2]) {
        self.target = Vector2::from(target);
    }

    /// Position, velocity and target as `[x, y, vx, vy, tx, ty]`: what a rejoining agent
    /// needs to run the same reference as everyone else.
    #[must_use]
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.position.x,
            self.position.y,
            self.velocity.x,
            self.velocity.y,
            self.target.x,
            self.target.y,
        ]
    }

    #[must_use]
    pub fn params(&self) -> TrackerParams {
        self.params
    }

    /// The tracker [`Self::to_array`] described.
    #[must_use]
    pub fn from_array(a: [f64; 6], params: TrackerParams) -> Self {
        Self {
            params,
            position: Vector2::new(a[0], a[1]),
            velocity: Vector2::new(a[2], a[3]),
            target: Vector2::new(a[4], a[5]),
        }
    }

    fn acceleration(&self) -> Vector2 {
        let w = self.params.natural_frequency;
        clamp_norm(
            (self.target - self.position) * (w * w) - self.velocity * (2.0 * w),
            self.params.max_acceleration,
        )
    }

    /// r_d, ṙ_d, r̈_d now; r̈_d is held over the next step.
    #[must_use]
    pub fn point(&self) -> ReferencePoint {
        ReferencePoint {
            position: self.position,
            velocity: self.velocity,
            acceleration: self.acceleration(),
        }
    }

    /// Moves on by `dt` with the acceleration of [`Self::point`] held.
    pub fn advance(&mut self, dt: f64) {
        let a = self.acceleration();
        let v = clamp_norm(self.velocity + a * dt, self.params.max_speed);
        self.position += (self.velocity + v) * (dt / 2.0);
        self.velocity = v;
    }
}

#[cfg(test)]
mod tracker_tests {
    use super::*;

    #[test]
    fn tracker_reaches_its_target_with_bounded_derivatives() {
        let p = TrackerParams::default();
        let mut t = ReferenceTracker::new([0.0, 0.0], p);
        t.set_target([3.0, 4.0]);
        let mut max_v = 0.0_f64;
        let mut max_a = 0.0_f64;
        for _ in 0..30_000 {
            let r = t.point();
            max_v = max_v.max(r.velocity.norm());
            max_a = max_a.max(r.acceleration.norm());
            t.advance(1e-3);
        }
        assert!((t.point().position - Vector2::new(3.0, 4.0)).norm() < 1e-3);
        assert!(
            max_v <= p.max_speed + 1e-12 && max_a <= p.max_acceleration + 1e-12,
            "{max_v} {max_a}"
        );
        assert!(
            max_v > 0.5 * p.max_speed,
            "the speed limit is actually reached on a 5 m move"
        );
    }

    #[test]
    fn tracker_at_its_target_stays_put() {
        let mut t = ReferenceTracker::new([1.0, 2.0], TrackerParams::default());
        for _ in 0..1000 {
            t.advance(1e-3);
        }
        assert_eq!(t.point().position, Vector2::new(1.0, 2.0));
        assert_eq!(t.point().acceleration, Vector2::zeros());
    }
}
