//! Shared by every role: payloads, service names, the iceoryx2 set-up, scenarios, maths.

pub mod bootstrap;
pub mod cpu;
pub mod events;
pub mod futex;
pub mod gang;
pub mod graph;
pub mod handoff;
pub mod latency;
pub mod mailbox;
pub mod map;
pub mod math;
pub mod messages;
pub mod procfs;
pub mod reference;
pub mod remote;
pub mod role;
pub mod rt;
pub mod run;
pub mod scenario;
pub mod services;
pub mod shm_map;
pub mod spin;
pub mod table;
pub mod transport;
pub mod vehicle;
pub mod wake;
