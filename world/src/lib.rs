//! World role: VTOL dynamics, RK4, the lockstep engine, laser, metrics and the world process.

pub mod dynamics;
pub mod engine;
pub mod event_log;
pub mod laser;
pub mod membership;
pub mod metrics;
pub mod mission;
pub mod process;
pub mod protocol;
pub mod record;
pub mod report;
pub mod wake_order;
