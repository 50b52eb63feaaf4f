//! Who a process is: one type for node names, log text and QoS choices, so that no two
//! places spell a role differently (the launcher wrote "agent 3" where node names are
//! "agent-3", and QoS was chosen by testing the string's prefix).

/// The role of a process of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    World,
    /// The agent with this id (not its index).
    Agent(u32),
    Planner,
    Launcher,
    /// The bridge to the other hosts of a multi-host run (issue 11).
    Bridge,
    /// A process outside the flock (benchmark peers, tests), named by what it is; its node
    /// name is this text, which must be a valid iceoryx2 node name.
    Tool(&'static str),
}

impl Role {
    /// The iceoryx2 node name: `world`, `agent-3`, `planner`, `launcher`, `bridge`, or the tool's name.
    #[must_use]
    pub fn node_name(self) -> String {
        match self {
            Self::World => "world".into(),
            Self::Agent(id) => format!("agent-{id}"),
            Self::Planner => "planner".into(),
            Self::Launcher => "launcher".into(),
            Self::Bridge => "bridge".into(),
            Self::Tool(name) => name.into(),
        }
    }

    /// The role of node name `name` ([`Self::node_name`] read back); `None` for a name no
    /// flock role has (tools included: their names are not reserved).
    #[must_use]
    pub fn from_node_name(name: &str) -> Option<Self> {
        match name {
            "world" => Some(Self::World),
            "planner" => Some(Self::Planner),
            "launcher" => Some(Self::Launcher),
            "bridge" => Some(Self::Bridge),
            _ => name
                .strip_prefix("agent-")
                .filter(|n| !n.starts_with('+'))
                .and_then(|n| n.parse().ok())
                .map(Self::Agent),
        }
    }

    /// The agent id, for an agent.
    #[must_use]
    pub fn agent_id(self) -> Option<u32> {
        match self {
            Self::Agent(id) => Some(id),
            _ => None,
        }
    }
}

/// "world", "agent 3", "planner", "launcher", "bridge", or the tool's name: for logs and reports.
impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::World => f.write_str("world"),
            Self::Agent(id) => write!(f, "agent {id}"),
            Self::Planner => f.write_str("planner"),
            Self::Launcher => f.write_str("launcher"),
            Self::Bridge => f.write_str("bridge"),
            Self::Tool(name) => f.write_str(name),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_names_read_back_and_display_for_people() {
        for r in [
            Role::World,
            Role::Agent(0),
            Role::Agent(17),
            Role::Planner,
            Role::Launcher,
            Role::Bridge,
        ] {
            assert_eq!(Role::from_node_name(&r.node_name()), Some(r));
        }
        assert_eq!(Role::Agent(3).node_name(), "agent-3");
        assert_eq!(Role::Agent(3).to_string(), "agent 3");
        assert_eq!(Role::Tool("bench-peer").node_name(), "bench-peer");
        for bad in ["agent 3", "agent-", "agent-x", "agent-+1", "bench-peer", ""] {
            assert_eq!(Role::from_node_name(bad), None, "{bad}");
        }
    }
}
