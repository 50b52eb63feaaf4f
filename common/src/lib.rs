//! Shared by every role: payloads, service names, the iceoryx2 set-up, scenarios, maths.
//!
//! Functions an agent runs in every turn carry `#[unsafe(link_section =
//! ".text.hot.vtolflock")]`: the binary's link keeps them together (`deploy/build.rs`), so a
//! turn, which starts with a cold TLB after each context switch, touches fewer pages of code.
//! Mark a function so only if it runs in every turn.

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
