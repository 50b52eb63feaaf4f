//! Shared by every role: payloads, service names, the iceoryx2 set-up, scenarios, maths.

pub mod graph;
pub mod map;
pub mod math;
pub mod reference;
pub mod scenario;
pub mod vehicle;
