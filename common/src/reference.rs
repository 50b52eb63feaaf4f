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
            Self::Hover { position } => ReferencePoint {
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
