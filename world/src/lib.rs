//! World role: VTOL dynamics, RK4, the lockstep engine, laser, metrics and the world process.

pub mod dynamics;
pub mod engine;
pub mod event_log;
mod fault_link;
pub mod laser;
pub mod membership;
pub mod metrics;
pub mod mission;
mod planner_link;
pub mod process;
pub mod report;
