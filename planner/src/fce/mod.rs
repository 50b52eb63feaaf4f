//! Free-configuration eigenspaces (FCE; Zaheer & Gulrez 2015, Algorithms 1–2; SPEC §3).
//!
//! The last `n` scans are the rows of `M` (n × m, m beams). FCE takes the top eigenvector `E` of
//! the beams' m × m (co)variance and reads it as a direction: `d = Σ_k E_k (cos a_k, sin a_k)`,
//! with `a_k` the angle of beam `k` relative to the heading. The names `M`, `E` and `d` follow
//! the paper.
//!
//! # Fast and naive
//! `X` is `M`, mean-centred per beam or not ([`Centring`]). The m × m matrix `C = Xᵀ X / s` has
//! rank ≤ n. If `G u = λ u` for the n × n Gram matrix `G = X Xᵀ`, then `C (Xᵀ u) = (λ / s) Xᵀ u`,
//! so `E = Xᵀ u / ‖Xᵀ u‖`. [`FceSolver`] forms `G` (n²m/2 multiply-adds), diagonalises it by
//! cyclic Jacobi rotations in preallocated buffers, and maps the top `u` back: no m × m matrix
//! and no allocation per call. [`naive_top_eigenvector`] builds `C` and calls nalgebra's
//! `SymmetricEigen`; it exists for tests and the benchmark.
//!
//! # Sign
//! An eigenvector is defined up to sign. We choose the sign that makes `d` point forward
//! (`d_x > 0` in the robot frame; if `d_x = 0`, `Σ E_k ≥ 0`).
//!
//! # Centring
//! - [`Centring::Uncentred`] (default): `C` is the second moment `Mᵀ M / n`. All entries of `M`
//!   are ≥ 0, so by Perron–Frobenius `E ≥ 0` and `E` is close to the normalised mean range
//!   profile: `d` leans toward long, free beams. This is the paper's "free configuration"
//!   reading, it is defined for a static scene, and it is what the closed-loop planner needs.
//! - [`Centring::MeanCentred`]: `C` is the sample covariance (÷ (n − 1)). `E` then follows the
//!   beams whose range changes most over the window, which is where the scene changes, not where
//!   it is free; for a robot standing still it is noise, and for identical scans it is undefined
//!   ([`FceSolver::top_eigenvector`] returns `None`).
//!
//! Both are reported by the `fce-log` and `plan-bench` commands; docs/planners.md has the numbers.
//!
//! # Plain FCE and the goal planner
//! This module is plain FCE: a direction from scans, no goal. [`FceSolver`] (a whole window at
//! once) drives the paper's Fig 6 comparison on recorded logs ([`crate::fig6`], `vtolflock
//! fce-log`); [`FceStepper`] (one scan at a time, incremental) feeds the goal-seeking planner
//! [`crate::fce_goal`].

use nalgebra::{DMatrix, SymmetricEigen, Vector2};

mod small_eigen;
mod stepper;

use small_eigen::jacobi_eigen;
pub use stepper::{FceStep, FceStepper};

/// How the scan window is centred before the eigen-analysis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Centring {
    /// Second moment `Mᵀ M / n`: no centring (default; see the module docs).
    #[default]
    Uncentred,
    /// Sample covariance: subtract each beam's mean over the window, divide by `n − 1`.
    MeanCentred,
}

impl Centring {
    /// `uncentred` or `centred`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Uncentred => "uncentred",
            Self::MeanCentred => "centred",
        }
    }
}

/// FCE parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FceParams {
    /// Window length `n`: scans kept as rows of `M`. Default 10 (SPEC §3).
    pub window_len: usize,
    /// Centring of `M`. Default [`Centring::Uncentred`].
    pub centring: Centring,
}

impl Default for FceParams {
    fn default() -> Self {
        Self {
            window_len: 10,
            centring: Centring::Uncentred,
        }
    }
}

/// The top eigenpair of the window's (co)variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopEigen<'a> {
    /// Largest eigenvalue of `C`, m².
    pub eigenvalue: f64,
    /// Unit eigenvector `E` (one entry per beam), sign chosen so that `d` points forward.
    pub vector: &'a [f64],
    /// `d = Σ_k E_k (cos a_k, sin a_k)`, robot frame (x forward, y left), dimensionless.
    pub direction: Vector2<f64>,
}

/// A ring buffer of the last `n` scans.
#[derive(Debug, Clone)]
pub struct ScanWindow {
    beams: usize,
    capacity: usize,
    rows: Vec<f32>,
    len: usize,
    next: usize,
}

impl ScanWindow {
    /// An empty window of `capacity` scans of `beams` ranges.
    #[must_use]
    pub fn new(capacity: usize, beams: usize) -> Self {
        Self {
            beams,
            capacity,
            rows: vec![0.0; capacity * beams],
            len: 0,
            next: 0,
        }
    }

    /// Adds a scan, dropping the oldest when full. A scan of the wrong length is ignored and
    /// reported as `false`.
    pub fn push(&mut self, scan: &[f32]) -> bool {
        if scan.len() != self.beams || self.capacity == 0 {
            return false;
        }
        let at = self.next * self.beams;
        self.rows[at..at + self.beams].copy_from_slice(scan);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        true
    }

    /// Scans held.
    #[must_use]
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no scan is held.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// True when the window holds `capacity` scans.
    #[must_use]
    pub fn is_full(&self) -> bool {
        self.len == self.capacity
    }

    /// Forgets every scan.
    pub fn clear(&mut self) {
        self.len = 0;
        self.next = 0;
    }

    /// The held scans as rows, row-major, in storage order (the order does not change `C`).
    #[must_use]
    pub fn rows(&self) -> &[f32] {
        &self.rows[..self.len * self.beams]
    }

    /// Beams per scan.
    #[must_use]
    pub fn beams(&self) -> usize {
        self.beams
    }
}

/// The fast FCE solver: Gram matrix + Jacobi, all buffers allocated once.
#[derive(Debug, Clone)]
pub struct FceSolver {
    max_rows: usize,
    beams: usize,
    cos_sin: Vec<(f64, f64)>,
    x: Vec<f64>,
    gram: Vec<f64>,
    evecs: Vec<f64>,
    e: Vec<f64>,
}

impl FceSolver {
    /// A solver for windows of up to `max_rows` scans whose beam `k` is at `beam_angles_rad[k]`
    /// relative to the heading.
    #[must_use]
    pub fn new(max_rows: usize, beam_angles_rad: &[f64]) -> Self {
        let beams = beam_angles_rad.len();
        Self {
            max_rows,
            beams,
            cos_sin: beam_angles_rad.iter().map(|a| (a.cos(), a.sin())).collect(),
            x: vec![0.0; max_rows * beams],
            gram: vec![0.0; max_rows * max_rows],
            evecs: vec![0.0; max_rows * max_rows],
            e: vec![0.0; beams],
        }
    }

    /// Beams per scan.
    #[must_use]
    pub fn beams(&self) -> usize {
        self.beams
    }

    /// The top eigenpair of the (co)variance of `rows` (row-major, `beams` per row, at most
    /// `max_rows` rows), or `None` when there are fewer than 2 rows (1 uncentred), more than
    /// `max_rows`, a length mismatch, a non-finite range, or a zero matrix.
    pub fn top_eigenvector(&mut self, rows: &[f32], centring: Centring) -> Option<TopEigen<'_>> {
        let m = self.beams;
        if m == 0 || !rows.len().is_multiple_of(m) {
            return None;
        }
        let n = rows.len() / m;
        let min_rows = match centring {
            Centring::Uncentred => 1,
            Centring::MeanCentred => 2,
        };
        if n < min_rows || n > self.max_rows {
            return None;
        }
        let x = &mut self.x[..n * m];
        for (xi, &r) in x.iter_mut().zip(rows) {
            *xi = f64::from(r);
        }
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        if centring == Centring::MeanCentred {
            for k in 0..m {
                let mean = (0..n).map(|i| x[i * m + k]).sum::<f64>() / n as f64;
                for i in 0..n {
                    x[i * m + k] -= mean;
                }
            }
        }
        let scale = match centring {
            Centring::Uncentred => n as f64,
            Centring::MeanCentred => (n - 1) as f64,
        };
        // G = X Xᵀ (n × n, symmetric).
        let g = &mut self.gram[..n * n];
        for i in 0..n {
            let xi = &x[i * m..(i + 1) * m];
            for j in i..n {
                let xj = &x[j * m..(j + 1) * m];
                let dot: f64 = xi.iter().zip(xj).map(|(a, b)| a * b).sum();
                g[i * n + j] = dot;
                g[j * n + i] = dot;
            }
        }
        let v = &mut self.evecs[..n * n];
        jacobi_eigen(g, v, n);
        let (top, lambda) = (0..n)
            .map(|i| (i, g[i * n + i]))
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        let trace: f64 = (0..n).map(|i| g[i * n + i].max(0.0)).sum();
        if lambda.is_nan() || lambda <= 1e-12 * trace.max(f64::MIN_POSITIVE) {
            return None;
        }
        // E = Xᵀ u / ‖Xᵀ u‖.
        let e = &mut self.e;
        e.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            let ui = v[i * n + top];
            let xi = &x[i * m..(i + 1) * m];
            for (ek, xk) in e.iter_mut().zip(xi) {
                *ek += ui * xk;
            }
        }
        let norm = e.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm.is_nan() || norm <= 0.0 {
            return None;
        }
        e.iter_mut().for_each(|v| *v /= norm);
        let direction = orient(e, &self.cos_sin);
        Some(TopEigen {
            eigenvalue: lambda / scale,
            vector: &self.e,
            direction,
        })
    }
}

/// Flips `e` in place so that `d` points forward, and returns `d`.
fn orient(e: &mut [f64], cos_sin: &[(f64, f64)]) -> Vector2<f64> {
    let mut d = Vector2::zeros();
    for (ek, (c, s)) in e.iter().zip(cos_sin) {
        d += Vector2::new(ek * c, ek * s);
    }
    let flip = if d.x != 0.0 {
        d.x < 0.0
    } else {
        e.iter().sum::<f64>() < 0.0
    };
    if flip {
        e.iter_mut().for_each(|v| *v = -*v);
        d = -d;
    }
    d
}

/// The naive reference: builds the m × m `C` and runs nalgebra's full `SymmetricEigen`. Returns
/// the top eigenvalue, the unit eigenvector (sign as for the fast solver) and `d`; `None` in the
/// same cases as [`FceSolver::top_eigenvector`].
#[must_use]
pub fn naive_top_eigenvector(
    rows: &[f32],
    beam_angles_rad: &[f64],
    centring: Centring,
) -> Option<(f64, Vec<f64>, Vector2<f64>)> {
    let m = beam_angles_rad.len();
    if m == 0 || !rows.len().is_multiple_of(m) {
        return None;
    }
    let n = rows.len() / m;
    let min_rows = match centring {
        Centring::Uncentred => 1,
        Centring::MeanCentred => 2,
    };
    if n < min_rows {
        return None;
    }
    let mut x = DMatrix::from_row_iterator(n, m, rows.iter().map(|&r| f64::from(r)));
    let scale = match centring {
        Centring::Uncentred => n as f64,
        Centring::MeanCentred => {
            for k in 0..m {
                let mean = x.column(k).mean();
                x.column_mut(k).add_scalar_mut(-mean);
            }
            (n - 1) as f64
        }
    };
    let c = x.transpose() * &x / scale;
    let eig = SymmetricEigen::new(c);
    let (top, &lambda) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    if lambda.is_nan() || lambda <= 0.0 {
        return None;
    }
    let mut e: Vec<f64> = eig.eigenvectors.column(top).iter().copied().collect();
    let cos_sin: Vec<(f64, f64)> = beam_angles_rad.iter().map(|a| (a.cos(), a.sin())).collect();
    let d = orient(&mut e, &cos_sin);
    Some((lambda, e, d))
}

/// The beam angles of a laser: `start_rad + k · increment_rad`, `k = 0..count`.
#[must_use]
pub fn beam_angles(start_rad: f64, increment_rad: f64, count: usize) -> Vec<f64> {
    (0..count)
        .map(|k| start_rad + k as f64 * increment_rad)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uncentred_points_to_the_long_beams() {
        // Three beams at −90°, 0°, +90°: long on the left, short elsewhere.
        let angles = beam_angles(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2, 3);
        let rows = [1.0f32, 1.0, 5.0, 1.0, 1.2, 5.0];
        let mut s = FceSolver::new(10, &angles);
        let top = s.top_eigenvector(&rows, Centring::Uncentred).unwrap();
        assert!(top.vector.iter().all(|&e| e > 0.0));
        assert!(
            top.direction.y > 0.0 && top.direction.x > 0.0,
            "{:?}",
            top.direction
        );
    }

    #[test]
    fn identical_scans_have_no_centred_direction() {
        let angles = beam_angles(-1.0, 0.5, 5);
        let rows = [2.0f32; 15];
        let mut s = FceSolver::new(10, &angles);
        assert!(s.top_eigenvector(&rows, Centring::MeanCentred).is_none());
        assert!(s.top_eigenvector(&rows, Centring::Uncentred).is_some());
        assert!(
            s.top_eigenvector(&rows[..4], Centring::Uncentred).is_none(),
            "length"
        );
        assert!(
            s.top_eigenvector(&[2.0; 55], Centring::Uncentred).is_none(),
            "too many rows"
        );
    }

    #[test]
    fn window_rings() {
        let mut w = ScanWindow::new(2, 2);
        assert!(w.push(&[1.0, 2.0]) && w.push(&[3.0, 4.0]) && w.push(&[5.0, 6.0]));
        assert!(!w.push(&[1.0]));
        assert!(w.is_full());
        assert_eq!(w.rows(), &[5.0, 6.0, 3.0, 4.0]);
    }
}
