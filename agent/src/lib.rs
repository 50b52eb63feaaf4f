//! Agent role: the distributed formation law, the neighbour exchange and the agent process.

pub mod control;
pub mod core;
pub mod exchange;
pub mod link;
pub mod process;
pub mod protocol;
