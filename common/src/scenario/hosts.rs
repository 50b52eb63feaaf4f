//! `[[hosts]]`: one flock over several machines (issue 11).
//!
//! Each entry names a host, its Zenoh endpoint and the agents it runs (a list of ids, or a
//! count that [`partition`] fills so that few graph edges cross hosts). The world (and the
//! planner) live on one host. Without the table the scenario runs on one host as before.
//!
//! Everything here is pure: the table as written ([`HostEntry`]), its validation into
//! [`Hosts`], the placement helper and the crossing edges that `scenario check` reports.

use crate::graph::Graph;
use serde::{Deserialize, Serialize};

/// One `[[hosts]]` entry as written.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// `[a-z0-9_-]+`: it is a segment of the Zenoh keys.
    pub name: String,
    /// Where this host's bridge listens, `tcp/<ip>:<port>`.
    pub endpoint: String,
    /// The world (and the planner) run here. Default: the first host.
    #[serde(default)]
    pub world: bool,
    /// The agent ids this host runs.
    pub agents: Option<Vec<u32>>,
    /// Instead of `agents`: how many agents, placed by graph partition.
    pub agent_count: Option<usize>,
}

/// A validated host.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Host {
    pub name: String,
    /// The Zenoh locator, `tcp/<ip>:<port>`.
    pub endpoint: String,
}

/// A validated `[[hosts]]` table.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hosts {
    pub hosts: Vec<Host>,
    /// Index into `hosts` of the world's host.
    pub world: usize,
    /// By agent index (the graph's vertex): the index of its host.
    pub host_of: Vec<usize>,
}

/// Why a `[[hosts]]` table (or a `--host` name) was refused; every variant names the host.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HostProblem {
    #[error("host name {name:?} must be non-empty and of a-z, 0-9, '_' and '-' only")]
    BadName { name: String },
    #[error("host {name:?} appears twice")]
    DuplicateName { name: String },
    #[error(
        "host {host:?}: endpoint {endpoint:?} is not `tcp/<ip>:<port>` (TCP on an explicit address; no scouting)"
    )]
    BadEndpoint { host: String, endpoint: String },
    #[error("hosts {first:?} and {second:?} both listen on {endpoint:?}")]
    SharedEndpoint {
        first: String,
        second: String,
        endpoint: String,
    },
    #[error("agent {id} is claimed by two hosts, {first:?} and {second:?}")]
    ClaimedTwice {
        id: u32,
        first: String,
        second: String,
    },
    #[error("host {host:?} names agent {id}, which is not in the scenario")]
    UnknownAgent { host: String, id: u32 },
    #[error("agent {id} is on no host; add it to a host's `agents`")]
    Unplaced { id: u32 },
    #[error("hosts {first:?} and {second:?} both say world = true; the world lives on one host")]
    TwoWorlds { first: String, second: String },
    #[error("host {host:?}: give either `agents` or `agent_count`")]
    AgentsOrCount { host: String },
    #[error("host {host:?}: every host gives `agents`, or every host gives `agent_count`")]
    Mixed { host: String },
    #[error("the hosts' agent_count add up to {sum}, the scenario has {agents} agents")]
    CountMismatch { sum: usize, agents: usize },
    #[error("host {name:?} is not in the scenario's [[hosts]] table (hosts: {known})")]
    UnknownHost { name: String, known: String },
    #[error("the scenario has no [[hosts]] table; --host {name:?} needs one")]
    NoTable { name: String },
    #[error("wake = \"chain\" cannot cross hosts; use \"broadcast\" (or \"auto\") with [[hosts]]")]
    ChainAcrossHosts,
    #[error(
        "wake = \"gang\" cannot cross hosts (its agents share a futex word); use \"broadcast\" (or \"auto\") with [[hosts]]"
    )]
    GangAcrossHosts,
    #[error(
        "samples = \"table\" cannot cross hosts (the table is one host's shared memory); use \"ports\" with [[hosts]]"
    )]
    TableAcrossHosts,
}

/// The host part of an endpoint, checked: `tcp/<ip>:<port>`.
#[must_use]
pub fn endpoint_addr(endpoint: &str) -> Option<std::net::SocketAddr> {
    endpoint.strip_prefix("tcp/")?.parse().ok()
}

fn good_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

/// Validates the table against the scenario's agents (ids sorted, vertex i is `ids[i]`) and
/// graph. `Ok(None)` for an empty table. The error carries the index of the entry at fault
/// (for the file's line) where there is one.
///
/// # Errors
/// The first [`HostProblem`] found, with the entry's index.
pub fn resolve(
    entries: &[HostEntry],
    ids: &[u32],
    graph: &Graph,
) -> Result<Option<Hosts>, (Option<usize>, HostProblem)> {
    if entries.is_empty() {
        return Ok(None);
    }
    let mut hosts: Vec<Host> = Vec::with_capacity(entries.len());
    let mut world: Option<usize> = None;
    for (h, e) in entries.iter().enumerate() {
        if !good_name(&e.name) {
            return Err((
                Some(h),
                HostProblem::BadName {
                    name: e.name.clone(),
                },
            ));
        }
        if hosts.iter().any(|o| o.name == e.name) {
            return Err((
                Some(h),
                HostProblem::DuplicateName {
                    name: e.name.clone(),
                },
            ));
        }
        let Some(addr) = endpoint_addr(&e.endpoint) else {
            return Err((
                Some(h),
                HostProblem::BadEndpoint {
                    host: e.name.clone(),
                    endpoint: e.endpoint.clone(),
                },
            ));
        };
        if let Some(o) = hosts
            .iter()
            .find(|o| endpoint_addr(&o.endpoint) == Some(addr))
        {
            return Err((
                Some(h),
                HostProblem::SharedEndpoint {
                    first: o.name.clone(),
                    second: e.name.clone(),
                    endpoint: e.endpoint.clone(),
                },
            ));
        }
        if e.world {
            if let Some(w) = world {
                return Err((
                    Some(h),
                    HostProblem::TwoWorlds {
                        first: entries[w].name.clone(),
                        second: e.name.clone(),
                    },
                ));
            }
            world = Some(h);
        }
        if e.agents.is_some() == e.agent_count.is_some() {
            return Err((
                Some(h),
                HostProblem::AgentsOrCount {
                    host: e.name.clone(),
                },
            ));
        }
        if e.agents.is_some() != entries[0].agents.is_some() {
            return Err((
                Some(h),
                HostProblem::Mixed {
                    host: e.name.clone(),
                },
            ));
        }
        hosts.push(Host {
            name: e.name.clone(),
            endpoint: e.endpoint.clone(),
        });
    }
    let host_of = if entries[0].agents.is_some() {
        let mut host_of: Vec<Option<usize>> = vec![None; ids.len()];
        for (h, e) in entries.iter().enumerate() {
            for &id in e.agents.iter().flatten() {
                let Ok(i) = ids.binary_search(&id) else {
                    return Err((
                        Some(h),
                        HostProblem::UnknownAgent {
                            host: e.name.clone(),
                            id,
                        },
                    ));
                };
                if let Some(first) = host_of[i] {
                    return Err((
                        Some(h),
                        HostProblem::ClaimedTwice {
                            id,
                            first: entries[first].name.clone(),
                            second: e.name.clone(),
                        },
                    ));
                }
                host_of[i] = Some(h);
            }
        }
        let mut out = Vec::with_capacity(ids.len());
        for (i, h) in host_of.into_iter().enumerate() {
            out.push(h.ok_or((None, HostProblem::Unplaced { id: ids[i] }))?);
        }
        out
    } else {
        let counts: Vec<usize> = entries.iter().map(|e| e.agent_count.unwrap_or(0)).collect();
        let sum: usize = counts.iter().sum();
        if sum != ids.len() {
            return Err((
                None,
                HostProblem::CountMismatch {
                    sum,
                    agents: ids.len(),
                },
            ));
        }
        partition(graph, &counts)
    };
    Ok(Some(Hosts {
        hosts,
        world: world.unwrap_or(0),
        host_of,
    }))
}

impl Hosts {
    /// The index of host `name`.
    ///
    /// # Errors
    /// [`HostProblem::UnknownHost`] listing the names there are.
    pub fn index_of(&self, name: &str) -> Result<usize, HostProblem> {
        self.hosts
            .iter()
            .position(|h| h.name == name)
            .ok_or_else(|| HostProblem::UnknownHost {
                name: name.to_string(),
                known: self
                    .hosts
                    .iter()
                    .map(|h| h.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Agent indices on host `h`, ascending.
    #[must_use]
    pub fn agents_on(&self, h: usize) -> Vec<usize> {
        (0..self.host_of.len())
            .filter(|&i| self.host_of[i] == h)
            .collect()
    }

    /// Graph edges (vertex pairs, as in the graph) whose ends are on different hosts.
    #[must_use]
    pub fn crossing_edges(&self, graph: &Graph) -> Vec<(usize, usize)> {
        crossing(graph, &self.host_of)
    }

    /// The world's host.
    #[must_use]
    pub fn world_host(&self) -> &Host {
        &self.hosts[self.world]
    }
}

fn crossing(graph: &Graph, host_of: &[usize]) -> Vec<(usize, usize)> {
    graph
        .edges()
        .iter()
        .copied()
        .filter(|&(a, b)| host_of[a] != host_of[b])
        .collect()
}

/// Places the graph's vertices on hosts with `counts[h]` vertices each (the counts sum to
/// the vertex count), so that few edges cross: the vertices are ordered by the graph's
/// Fiedler vector (the eigenvector of λ2, whose sign pattern is the classic spectral
/// bisection) and the hosts filled in that order, then pairs of vertices on different hosts
/// are swapped while a swap lowers the crossing count. Deterministic: ties go to the lowest
/// index.
///
/// ```
/// use vtolflock_common::graph::Graph;
/// use vtolflock_common::scenario::hosts::partition;
/// // Two triangles joined by one edge: the cut is that edge.
/// let g = Graph::from_edges(6, [(0, 1), (1, 2), (0, 2), (2, 3), (3, 4), (4, 5), (3, 5)]);
/// let place = partition(&g, &[3, 3]);
/// let cut = g.edges().iter().filter(|&&(a, b)| place[a] != place[b]).count();
/// assert_eq!(cut, 1);
/// ```
#[must_use]
pub fn partition(graph: &Graph, counts: &[usize]) -> Vec<usize> {
    let n = graph.len();
    let adj: Vec<Vec<usize>> = (0..n).map(|i| graph.neighbours(i)).collect();
    let mut order: Vec<usize> = (0..n).collect();
    if n >= 2 {
        let eig = nalgebra::SymmetricEigen::new(graph.laplacian());
        let mut by_value: Vec<usize> = (0..n).collect();
        by_value.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let fiedler = eig.eigenvectors.column(by_value[1]);
        // The eigenvector's sign is arbitrary: orient it so that vertex 0 comes first.
        let sign = if fiedler[0] > 0.0 { -1.0 } else { 1.0 };
        order.sort_by(|&a, &b| {
            (sign * fiedler[a])
                .total_cmp(&(sign * fiedler[b]))
                .then(a.cmp(&b))
        });
    }
    // Small graphs also try every breadth-first order (swaps alone stop in local optima).
    let mut starts = vec![order];
    if n <= 64 {
        starts.extend((0..n).map(|root| bfs_order(&adj, root)));
    }
    let mut best: Option<(usize, Vec<usize>)> = None;
    for order in starts {
        let mut place = vec![0; n];
        let mut next = order.iter();
        for (h, &c) in counts.iter().enumerate() {
            for &v in next.by_ref().take(c) {
                place[v] = h;
            }
        }
        refine(&adj, &mut place);
        let cut = crossing(graph, &place).len();
        if best.as_ref().is_none_or(|(b, _)| cut < *b) {
            best = Some((cut, place));
        }
    }
    best.map(|(_, p)| p).unwrap_or_default()
}

/// Vertices in breadth-first order from `root`, then from the lowest unvisited, and so on.
fn bfs_order(adj: &[Vec<usize>], root: usize) -> Vec<usize> {
    let n = adj.len();
    let mut order = Vec::with_capacity(n);
    let mut seen = vec![false; n];
    for start in std::iter::once(root).chain(0..n) {
        if seen[start] {
            continue;
        }
        seen[start] = true;
        let mut queue = std::collections::VecDeque::from([start]);
        while let Some(v) = queue.pop_front() {
            order.push(v);
            for &w in &adj[v] {
                if !seen[w] {
                    seen[w] = true;
                    queue.push_back(w);
                }
            }
        }
    }
    order
}

/// Swaps pairs of vertices on different hosts while a swap lowers the crossing count.
fn refine(adj: &[Vec<usize>], place: &mut [usize]) {
    let n = adj.len();
    // Gain of moving v to host h: edges it would stop crossing minus those it would start.
    let external = |place: &[usize], v: usize, h: usize| -> i64 {
        adj[v]
            .iter()
            .map(|&w| match (place[w] == h, place[w] == place[v]) {
                (true, _) => 1,
                (_, true) => -1,
                _ => 0,
            })
            .sum()
    };
    for _pass in 0..8 {
        let mut improved = false;
        for u in 0..n {
            for v in u + 1..n {
                let (hu, hv) = (place[u], place[v]);
                if hu == hv {
                    continue;
                }
                let joined = i64::from(adj[u].contains(&v));
                let gain = external(place, u, hv) + external(place, v, hu) - 2 * joined;
                if gain > 0 {
                    place[u] = hv;
                    place[v] = hu;
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(name: &str, endpoint: &str, agents: &[u32]) -> HostEntry {
        HostEntry {
            name: name.into(),
            endpoint: endpoint.into(),
            world: false,
            agents: Some(agents.to_vec()),
            agent_count: None,
        }
    }

    fn paper_graph() -> Graph {
        Graph::from_edges(5, [(0, 1), (0, 2), (1, 3), (1, 4), (2, 4), (3, 4)])
    }

    #[test]
    fn an_explicit_split_crosses_the_edges_between_its_sides() {
        let e = [
            entry("a", "tcp/10.0.0.1:7447", &[1, 2, 3]),
            entry("b", "tcp/10.0.0.2:7447", &[4, 5]),
        ];
        let h = resolve(&e, &[1, 2, 3, 4, 5], &paper_graph())
            .unwrap()
            .unwrap();
        assert_eq!(h.host_of, vec![0, 0, 0, 1, 1]);
        assert_eq!(h.world, 0);
        // 2-4, 2-5, 3-5 cross; 1-2, 1-3 and 4-5 do not.
        assert_eq!(
            h.crossing_edges(&paper_graph()),
            vec![(1, 3), (1, 4), (2, 4)]
        );
    }

    #[test]
    fn an_agent_on_two_hosts_is_refused_naming_both() {
        let e = [
            entry("a", "tcp/10.0.0.1:7447", &[1, 2, 3]),
            entry("b", "tcp/10.0.0.2:7447", &[3, 4, 5]),
        ];
        let err = resolve(&e, &[1, 2, 3, 4, 5], &paper_graph()).unwrap_err();
        assert_eq!(
            err,
            (
                Some(1),
                HostProblem::ClaimedTwice {
                    id: 3,
                    first: "a".into(),
                    second: "b".into()
                }
            )
        );
    }

    #[test]
    fn bad_endpoints_and_names_and_gaps_are_refused() {
        let ids = [1, 2, 3, 4, 5];
        let g = paper_graph();
        let bad = [entry("a", "10.0.0.1:7447", &[1, 2, 3, 4, 5])];
        assert!(matches!(
            resolve(&bad, &ids, &g),
            Err((Some(0), HostProblem::BadEndpoint { .. }))
        ));
        let bad = [entry("A/x", "tcp/10.0.0.1:7447", &[1, 2, 3, 4, 5])];
        assert!(matches!(
            resolve(&bad, &ids, &g),
            Err((Some(0), HostProblem::BadName { .. }))
        ));
        let gap = [
            entry("a", "tcp/10.0.0.1:7447", &[1, 2]),
            entry("b", "tcp/10.0.0.2:7447", &[4, 5]),
        ];
        assert_eq!(
            resolve(&gap, &ids, &g).unwrap_err(),
            (None, HostProblem::Unplaced { id: 3 })
        );
        let same = [
            entry("a", "tcp/10.0.0.1:7447", &[1, 2, 3]),
            entry("b", "tcp/10.0.0.1:7447", &[4, 5]),
        ];
        assert!(matches!(
            resolve(&same, &ids, &g),
            Err((Some(1), HostProblem::SharedEndpoint { .. }))
        ));
    }

    #[test]
    fn an_unknown_host_name_lists_the_known_ones() {
        let e = [
            entry("a", "tcp/10.0.0.1:7447", &[1, 2, 3]),
            entry("b", "tcp/10.0.0.2:7447", &[4, 5]),
        ];
        let h = resolve(&e, &[1, 2, 3, 4, 5], &paper_graph())
            .unwrap()
            .unwrap();
        assert_eq!(h.index_of("b"), Ok(1));
        assert_eq!(
            h.index_of("c").unwrap_err().to_string(),
            "host \"c\" is not in the scenario's [[hosts]] table (hosts: a, b)"
        );
    }

    #[test]
    fn the_partition_of_a_ring_cuts_two_edges() {
        let g = Graph::ring(16);
        let place = partition(&g, &[8, 8]);
        assert_eq!(crossing(&g, &place).len(), 2);
        assert_eq!(place.iter().filter(|&&h| h == 0).count(), 8);
    }

    #[test]
    fn the_partition_keeps_the_counts_and_cuts_a_grid_straight_across() {
        // An 8 × 32 grid numbered row by row, so that a split by index cuts along the long
        // side (32 edges); the cut across the short side crosses 8.
        let (rows, cols) = (8, 32);
        let mut edges = Vec::new();
        let at = |r: usize, c: usize| r * cols + c;
        for r in 0..rows {
            for c in 0..cols {
                if r + 1 < rows {
                    edges.push((at(r, c), at(r + 1, c)));
                }
                if c + 1 < cols {
                    edges.push((at(r, c), at(r, c + 1)));
                }
            }
        }
        let g = Graph::from_edges(rows * cols, edges);
        let by_index: Vec<usize> = (0..rows * cols).map(|i| i / 128).collect();
        assert_eq!(crossing(&g, &by_index).len(), 32);
        let place = partition(&g, &[128, 128]);
        assert_eq!(place.iter().filter(|&&h| h == 1).count(), 128);
        assert_eq!(crossing(&g, &place).len(), 8);
    }

    #[test]
    fn the_paper_graph_split_three_two_finds_the_least_cut() {
        // Brute force over every 3 + 2 split of the paper's five agents.
        let g = paper_graph();
        let mut best = usize::MAX;
        for a in 0..5 {
            for b in a + 1..5 {
                let place: Vec<usize> = (0..5).map(|i| usize::from(i == a || i == b)).collect();
                best = best.min(crossing(&g, &place).len());
            }
        }
        let place = partition(&g, &[3, 2]);
        assert_eq!(crossing(&g, &place).len(), best);
    }
}
