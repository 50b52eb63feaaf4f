//! The undirected communication graph and its spectral figures.

use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

/// An undirected graph on agents `0..n` (indices, not ids), unit weights (a_ij ∈ {0, 1}).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Graph {
    n: usize,
    /// Each edge once, as `(i, j)` with `i < j`, sorted.
    edges: Vec<(usize, usize)>,
}

impl Graph {
    /// Builds a graph from index pairs; duplicates and orientation are normalised away.
    /// Self-loops and indices `>= n` are the caller's to refuse (scenario validation does).
    #[must_use]
    pub fn from_edges(n: usize, pairs: impl IntoIterator<Item = (usize, usize)>) -> Self {
        let mut edges: Vec<(usize, usize)> = pairs
            .into_iter()
            .filter(|&(i, j)| i != j && i < n && j < n)
            .map(|(i, j)| (i.min(j), i.max(j)))
            .collect();
        edges.sort_unstable();
        edges.dedup();
        Self { n, edges }
    }

    /// The cycle 0-1-…-(n−1)-0.
    #[must_use]
    pub fn ring(n: usize) -> Self {
        Self::from_edges(n, (0..n).map(|i| (i, (i + 1) % n)))
    }

    /// Every pair connected.
    #[must_use]
    pub fn complete(n: usize) -> Self {
        Self::from_edges(n, (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))))
    }

    /// Each agent linked to its `k` nearest others by `points` (ties by index), symmetrised by
    /// union, so every degree is at least `k`.
    #[must_use]
    pub fn k_nearest(points: &[[f64; 2]], k: usize) -> Self {
        let n = points.len();
        let mut pairs = Vec::with_capacity(n * k);
        let mut order: Vec<usize> = Vec::with_capacity(n);
        for i in 0..n {
            order.clear();
            order.extend((0..n).filter(|&j| j != i));
            let d2 = |j: usize| {
                let (dx, dy) = (points[j][0] - points[i][0], points[j][1] - points[i][1]);
                dx * dx + dy * dy
            };
            order.sort_by(|&a, &b| d2(a).total_cmp(&d2(b)).then(a.cmp(&b)));
            pairs.extend(order.iter().take(k).map(|&j| (i, j)));
        }
        Self::from_edges(n, pairs)
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.n
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    #[must_use]
    pub fn edges(&self) -> &[(usize, usize)] {
        &self.edges
    }

    /// Neighbours of `i`, ascending.
    #[must_use]
    pub fn neighbours(&self, i: usize) -> Vec<usize> {
        let mut out: Vec<usize> = self
            .edges
            .iter()
            .filter_map(|&(a, b)| {
                if a == i {
                    Some(b)
                } else if b == i {
                    Some(a)
                } else {
                    None
                }
            })
            .collect();
        out.sort_unstable();
        out
    }

    #[must_use]
    pub fn degree(&self, i: usize) -> usize {
        self.edges
            .iter()
            .filter(|&&(a, b)| a == i || b == i)
            .count()
    }

    /// The graph without the vertices in `removed` (indices kept, their edges dropped).
    #[must_use]
    pub fn without(&self, removed: &[usize]) -> Self {
        Self {
            n: self.n,
            edges: self
                .edges
                .iter()
                .copied()
                .filter(|(a, b)| !removed.contains(a) && !removed.contains(b))
                .collect(),
        }
    }

    /// The Laplacian L = D − A.
    #[must_use]
    pub fn laplacian(&self) -> DMatrix<f64> {
        let mut l = DMatrix::zeros(self.n, self.n);
        for &(i, j) in &self.edges {
            l[(i, j)] -= 1.0;
            l[(j, i)] -= 1.0;
            l[(i, i)] += 1.0;
            l[(j, j)] += 1.0;
        }
        l
    }

    /// The incidence matrix B (n × m), edge (i, j) as +1 at i and −1 at j; L = B Bᵀ.
    #[must_use]
    pub fn incidence(&self) -> DMatrix<f64> {
        let mut b = DMatrix::zeros(self.n, self.edges.len());
        for (e, &(i, j)) in self.edges.iter().enumerate() {
            b[(i, e)] = 1.0;
            b[(j, e)] = -1.0;
        }
        b
    }

    fn laplacian_eigenvalues(&self) -> Vec<f64> {
        let mut ev: Vec<f64> = SymmetricEigen::new(self.laplacian())
            .eigenvalues
            .iter()
            .copied()
            .collect();
        ev.sort_by(f64::total_cmp);
        ev
    }

    /// Algebraic connectivity λ2, the second-smallest Laplacian eigenvalue; > 0 iff connected.
    /// `keep` restricts the graph to those vertices first (the survivors of a fault).
    #[must_use]
    pub fn algebraic_connectivity(&self) -> f64 {
        // nalgebra refuses the eigen-decomposition of an empty matrix; one vertex has only λ1.
        if self.len() < 2 {
            return 0.0;
        }
        let ev = self.laplacian_eigenvalues();
        ev.get(1).copied().unwrap_or(0.0).max(0.0)
    }

    /// λ2 of the subgraph induced by `keep` (indices into this graph).
    #[must_use]
    pub fn algebraic_connectivity_of(&self, keep: &[usize]) -> f64 {
        let index_of = |v: usize| keep.iter().position(|&k| k == v);
        let sub = Graph::from_edges(
            keep.len(),
            self.edges
                .iter()
                .filter_map(|&(a, b)| Some((index_of(a)?, index_of(b)?))),
        );
        sub.algebraic_connectivity()
    }

    /// ‖B‖₂, the spectral norm of the incidence matrix: √λmax(L).
    #[must_use]
    pub fn incidence_norm(&self) -> f64 {
        self.laplacian_eigenvalues()
            .last()
            .copied()
            .unwrap_or(0.0)
            .max(0.0)
            .sqrt()
    }

    /// Number of connected components (isolated vertices count).
    #[must_use]
    pub fn components(&self) -> usize {
        let mut parent: Vec<usize> = (0..self.n).collect();
        fn root(p: &mut [usize], mut v: usize) -> usize {
            while p[v] != v {
                p[v] = p[p[v]];
                v = p[v];
            }
            v
        }
        for &(a, b) in &self.edges {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent[ra] = rb;
        }
        (0..self.n).filter(|&v| root(&mut parent, v) == v).count()
    }

    #[must_use]
    pub fn is_connected(&self) -> bool {
        self.n > 0 && self.components() == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's Fig 2 graph, agents 1..5 as indices 0..4.
    fn paper() -> Graph {
        Graph::from_edges(5, [(0, 1), (0, 2), (1, 3), (1, 4), (2, 4), (3, 4)])
    }

    #[test]
    fn paper_graph_spectral_figures() {
        let g = paper();
        assert!(
            (g.algebraic_connectivity() - 1.382).abs() < 5e-4,
            "{}",
            g.algebraic_connectivity()
        );
        assert!(
            (g.incidence_norm() - 2.149).abs() < 5e-4,
            "{}",
            g.incidence_norm()
        );
        // ‖B‖₂ from the incidence matrix itself agrees with √λmax(L).
        let sv = g.incidence().singular_values().max();
        assert!((sv - g.incidence_norm()).abs() < 1e-9);
    }

    #[test]
    fn removing_agent_5_leaves_a_path_with_lambda2_0_586() {
        let g = paper();
        let l2 = g.algebraic_connectivity_of(&[0, 1, 2, 3]);
        assert!((l2 - 0.586).abs() < 5e-4, "{l2}");
        assert!(g.without(&[4]).neighbours(0) == vec![1, 2]);
    }

    #[test]
    fn laplacian_rows_sum_to_zero_and_incidence_factors_it() {
        for g in [
            paper(),
            Graph::ring(7),
            Graph::complete(4),
            Graph::k_nearest(&[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [6.0, 1.0]], 1),
        ] {
            let l = g.laplacian();
            for r in 0..g.len() {
                assert_eq!(l.row(r).sum(), 0.0);
            }
            let b = g.incidence();
            assert!((&b * b.transpose() - &l).norm() < 1e-12);
        }
    }

    #[test]
    fn connectivity_matches_lambda2() {
        let split = Graph::k_nearest(&[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [6.0, 0.0]], 1);
        assert_eq!(split.components(), 2);
        assert!(split.algebraic_connectivity() < 1e-12);
        assert!(!split.is_connected());
        let ring = Graph::ring(6);
        assert!(ring.is_connected());
        // λ2 of C_n is 2 − 2cos(2π/n).
        let expect = 2.0 - 2.0 * (2.0 * std::f64::consts::PI / 6.0).cos();
        assert!((ring.algebraic_connectivity() - expect).abs() < 1e-9);
        // λ2 of K_n is n.
        assert!((Graph::complete(5).algebraic_connectivity() - 5.0).abs() < 1e-9);
    }

    #[test]
    fn edges_are_normalised() {
        let g = Graph::from_edges(3, [(2, 0), (0, 2), (1, 1), (0, 1)]);
        assert_eq!(g.edges(), &[(0, 1), (0, 2)]);
        assert_eq!(g.degree(0), 2);
        assert_eq!(g.neighbours(2), vec![0]);
    }
}
