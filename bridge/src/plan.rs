//! What one host's bridge forwards, from the scenario alone: pure, tested without IPC.
//!
//! Only what crosses: on the world's host, the sense samples and wake-ups of agents that run
//! elsewhere (and, in, their commands); on an agent host, its agents' commands (and, in, their
//! sense samples); on both, the neighbour terms of edges whose ends are on different hosts,
//! and the planner's waypoints to every host with agents.

use vtolflock_common::scenario::Scenario;
use vtolflock_common::scenario::hosts::Hosts;

/// The routes of the bridge of host `me`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RoutePlan {
    pub me: usize,
    /// Whether the world runs on this host.
    pub world_here: bool,
    pub world_host: usize,
    /// World's host only: agents elsewhere, (id, host), ascending id.
    pub remote_agents: Vec<(u32, usize)>,
    /// Agent hosts only: this host's agents (their sense in, commands out), ascending.
    pub local_agents: Vec<u32>,
    /// This host's agents with neighbours elsewhere: (id, hosts that need its terms).
    pub neighbours_out: Vec<(u32, Vec<usize>)>,
    /// Agents elsewhere whose terms a neighbour here reads (this bridge publishes them).
    pub neighbours_in: Vec<u32>,
    /// Hosts this bridge talks to, ascending.
    pub peers: Vec<usize>,
    /// Whether waypoints cross (a mission).
    pub waypoints: bool,
}

/// Why no plan can be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    #[error("the scenario has no [[hosts]] table: a bridge has nothing to join")]
    NoHosts,
    #[error(transparent)]
    Host(#[from] vtolflock_common::scenario::hosts::HostProblem),
}

impl RoutePlan {
    /// The plan of host `name`.
    ///
    /// # Errors
    /// [`PlanError`] without a hosts table or for a name not in it.
    pub fn new(s: &Scenario, name: &str) -> Result<Self, PlanError> {
        let hosts: &Hosts = s.hosts.as_ref().ok_or(PlanError::NoHosts)?;
        let me = hosts.index_of(name)?;
        let world_host = hosts.world;
        let world_here = me == world_host;
        let id = |i: usize| s.agents[i].id;
        let remote_agents = if world_here {
            (0..s.agents.len())
                .filter(|&i| hosts.host_of[i] != me)
                .map(|i| (id(i), hosts.host_of[i]))
                .collect()
        } else {
            Vec::new()
        };
        let local_agents: Vec<u32> = if world_here {
            Vec::new()
        } else {
            hosts.agents_on(me).into_iter().map(id).collect()
        };
        let mut neighbours_out: Vec<(u32, Vec<usize>)> = Vec::new();
        let mut neighbours_in: Vec<u32> = Vec::new();
        for i in 0..s.agents.len() {
            let far: Vec<usize> = s
                .graph
                .neighbours(i)
                .into_iter()
                .map(|j| hosts.host_of[j])
                .filter(|&h| h != hosts.host_of[i])
                .collect();
            if hosts.host_of[i] == me {
                let mut to = far;
                to.sort_unstable();
                to.dedup();
                if !to.is_empty() {
                    neighbours_out.push((id(i), to));
                }
            } else if s
                .graph
                .neighbours(i)
                .into_iter()
                .any(|j| hosts.host_of[j] == me)
            {
                neighbours_in.push(id(i));
            }
        }
        let mut peers: Vec<usize> = remote_agents.iter().map(|&(_, h)| h).collect();
        if !world_here {
            peers.push(world_host);
        }
        peers.extend(neighbours_out.iter().flat_map(|(_, to)| to.iter().copied()));
        peers.sort_unstable();
        peers.dedup();
        Ok(Self {
            me,
            world_here,
            world_host,
            remote_agents,
            local_agents,
            neighbours_out,
            neighbours_in,
            peers,
            waypoints: s.mission.is_some(),
        })
    }

    /// The host of remote agent `id` (world's host only).
    #[must_use]
    pub fn host_of_remote(&self, id: u32) -> Option<usize> {
        self.remote_agents
            .binary_search_by_key(&id, |&(a, _)| a)
            .ok()
            .map(|at| self.remote_agents[at].1)
    }

    /// The hosts that need agent `id`'s neighbour terms.
    #[must_use]
    pub fn neighbour_targets(&self, id: u32) -> &[usize] {
        self.neighbours_out
            .iter()
            .find(|(a, _)| *a == id)
            .map_or(&[], |(_, to)| to.as_slice())
    }

    /// The hosts that get waypoints from here: every peer with agents (world's host only).
    #[must_use]
    pub fn waypoint_targets(&self) -> Vec<usize> {
        if !(self.world_here && self.waypoints) {
            return Vec::new();
        }
        let mut to: Vec<usize> = self.remote_agents.iter().map(|&(_, h)| h).collect();
        to.dedup();
        to
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split() -> Scenario {
        let text = vtolflock_common::scenario::PAPER_TOML.to_string()
            + r#"
[[hosts]]
name = "a"
endpoint = "tcp/10.0.0.1:7447"
agents = [2, 4, 5]

[[hosts]]
name = "b"
endpoint = "tcp/10.0.0.2:7447"
agents = [1, 3]
"#;
        Scenario::from_toml_str(&text, "split").unwrap()
    }

    #[test]
    fn the_world_s_host_forwards_only_the_far_agents_and_the_crossing_edges() {
        // Paper edges 1-2, 1-3, 2-4, 2-5, 3-5, 4-5; crossing: 1-2 and 3-5.
        let p = RoutePlan::new(&split(), "a").unwrap();
        assert!(p.world_here);
        assert_eq!(p.remote_agents, vec![(1, 1), (3, 1)]);
        assert!(p.local_agents.is_empty());
        assert_eq!(p.neighbours_out, vec![(2, vec![1]), (5, vec![1])]);
        assert_eq!(p.neighbours_in, vec![1, 3]);
        assert_eq!(p.peers, vec![1]);
        assert_eq!(p.host_of_remote(3), Some(1));
        assert_eq!(p.host_of_remote(4), None);
    }

    #[test]
    fn an_agent_host_forwards_its_commands_and_its_crossing_terms() {
        let p = RoutePlan::new(&split(), "b").unwrap();
        assert!(!p.world_here);
        assert!(p.remote_agents.is_empty());
        assert_eq!(p.local_agents, vec![1, 3]);
        assert_eq!(p.neighbours_out, vec![(1, vec![0]), (3, vec![0])]);
        assert_eq!(p.neighbours_in, vec![2, 5]);
        assert_eq!(p.peers, vec![0]);
        assert_eq!(p.neighbour_targets(1), &[0]);
        assert!(p.neighbour_targets(2).is_empty());
    }

    #[test]
    fn a_host_not_in_the_table_is_named() {
        let e = RoutePlan::new(&split(), "c").unwrap_err();
        assert_eq!(
            e.to_string(),
            "host \"c\" is not in the scenario's [[hosts]] table (hosts: a, b)"
        );
        let one = Scenario::paper().unwrap();
        assert_eq!(RoutePlan::new(&one, "a").unwrap_err(), PlanError::NoHosts);
    }
}
