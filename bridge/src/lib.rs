//! The bridge between hosts (issue 11): the pure route plan ([`plan`]) and the process that
//! carries it out over iceoryx2 on its host and Zenoh between hosts ([`process`]), and what
//! it keeps for a far host while a partition cuts the link ([`resync`]).

pub mod plan;
pub mod process;
pub mod resync;
