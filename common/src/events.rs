//! Event ids, typed: every notification in the system is one of these.

use iceoryx2::prelude::EventId;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// World → agent: tick k's sense sample is ready.
    Tick,
    /// Child → launcher: my config subscriber exists.
    Hello,
    /// Launcher → children: the config sample has been delivered.
    ConfigReady,
    /// Agent → world: my ports exist, I am ready for tick 0.
    Ready,
    /// Agent → world: my command for the current tick is published.
    Command,
    /// iceoryx2 → listeners: a notifier's node died (emitted on dead-node cleanup).
    NotifierDead,
    /// World → planner: a scan frame is ready.
    Scan,
    /// Planner → world: the waypoint for the latest frame is published.
    Waypoint,
    /// World → launcher: a fault request is published.
    Fault,
    /// Launcher → world: the fault request is carried out.
    FaultDone,
    /// Any id this build does not know.
    Unknown(usize),
}

impl Signal {
    #[must_use]
    pub fn id(self) -> EventId {
        EventId::new(match self {
            Self::Tick => 1,
            Self::Hello => 2,
            Self::ConfigReady => 3,
            Self::Ready => 4,
            Self::Command => 5,
            Self::NotifierDead => 6,
            Self::Scan => 7,
            Self::Waypoint => 8,
            Self::Fault => 9,
            Self::FaultDone => 10,
            Self::Unknown(v) => v,
        })
    }

    /// Largest id in use; services are sized to it.
    pub const MAX_ID: usize = 10;
}

impl From<EventId> for Signal {
    fn from(id: EventId) -> Self {
        match id.as_value() {
            1 => Self::Tick,
            2 => Self::Hello,
            3 => Self::ConfigReady,
            4 => Self::Ready,
            5 => Self::Command,
            6 => Self::NotifierDead,
            7 => Self::Scan,
            8 => Self::Waypoint,
            9 => Self::Fault,
            10 => Self::FaultDone,
            v => Self::Unknown(v),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_round_trip() {
        for s in [
            Signal::Tick,
            Signal::Hello,
            Signal::ConfigReady,
            Signal::Ready,
            Signal::Command,
            Signal::NotifierDead,
            Signal::Unknown(99),
        ] {
            assert_eq!(Signal::from(s.id()), s);
        }
        assert_eq!(Signal::from(EventId::new(0)), Signal::Unknown(0));
    }
}
