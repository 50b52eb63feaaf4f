//! World role: VTOL dynamics, RK4, laser, metrics.

pub mod laser;
