//! The planar VTOL state shared by world, agents and reports.

use serde::{Deserialize, Serialize};

/// Full state of one planar VTOL (SPEC §1): position and velocity in metres and m/s, roll
/// `theta` (θ, rad) and roll rate `omega` (ω, rad/s). θ is not wrapped: a vehicle that loops
/// twice reads about 4π.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VehicleState {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub vx: f64,
    pub vy: f64,
    pub omega: f64,
}

impl VehicleState {
    /// At rest at `(x, y)`, level.
    #[must_use]
    pub fn at_rest(x: f64, y: f64) -> Self {
        Self {
            x,
            y,
            ..Self::default()
        }
    }

    /// The state as the array the payloads carry: `[x, y, θ, vx, vy, ω]`.
    #[must_use]
    pub fn to_array(&self) -> [f64; 6] {
        [self.x, self.y, self.theta, self.vx, self.vy, self.omega]
    }

    #[must_use]
    pub fn from_array(a: [f64; 6]) -> Self {
        Self {
            x: a[0],
            y: a[1],
            theta: a[2],
            vx: a[3],
            vy: a[4],
            omega: a[5],
        }
    }

    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// Thrust `u1` (m/s², mass-normalised) and rolling moment `u2` (rad/s²) of SPEC §1.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Inputs {
    pub thrust: f64,
    pub moment: f64,
}

impl Inputs {
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn is_finite(&self) -> bool {
        self.thrust.is_finite() && self.moment.is_finite()
    }
}
