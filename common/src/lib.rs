//! Shared by every role: payloads, service names, the iceoryx2 set-up, scenarios, maths.

pub mod map;
