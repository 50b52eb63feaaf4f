//! Streaming FCE for a moving laser: push each scan with the heading it was taken at, get the
//! free direction in the world frame. This is what every closed-loop FCE planner runs per scan;
//! it allocates only in [`FceStepper::new`].
//!
//! # Incremental, uncentred
//! A new scan replaces one row of `M`, so only one row (and column) of the Gram matrix
//! `G = M Mᵀ` changes: `n` dot products of `m` beams per scan instead of `n(n+1)/2`. The
//! direction needs no `m`-long eigenvector either: with `G u = λ u`, `‖u‖ = 1`,
//! `E = Mᵀ u / √λ` (since `‖Mᵀ u‖² = uᵀ G u = λ`), so
//! `d = Σ_k E_k (cos a_k, sin a_k) = Σ_i u_i p_i / √λ` with `p_i = Σ_k M_ik (cos a_k, sin a_k)`,
//! computed once per row when it arrives. The top `u` comes from power iteration started at the
//! last scan's `u` ([`super::small_eigen::top_eigenpair`]), which moves little from one scan to
//! the next. The sign rule is the batch solver's: `d_x > 0`, or `Σ_k E_k ≥ 0` when `d_x = 0`
//! (`Σ_k E_k = Σ_i u_i s_i / √λ`, `s_i` the row sums).
//!
//! # Centred
//! Mean-centring changes every row whenever one arrives, so the centred variant hands the window
//! to the batch [`FceSolver`] each scan. It is the comparison variant, not the default.

use nalgebra::Vector2;

use super::small_eigen::{TopEigenScratch, top_eigenpair};
use super::{Centring, FceParams, FceSolver};

/// Streaming FCE; see the module docs.
#[derive(Debug, Clone)]
pub struct FceStepper {
    params: FceParams,
    beams: usize,
    capacity: usize,
    cos_sin: Vec<(f64, f64)>,
    /// Ring of the last `capacity` scans, row-major; slot `i` is row `i`.
    rows: Vec<f32>,
    /// The same rows in f64, converted once as they arrive, for the dot products.
    rows_f64: Vec<f64>,
    /// Per slot: `p_i = Σ_k M_ik (cos a_k, sin a_k)`, robot frame.
    projections: Vec<Vector2<f64>>,
    /// Per slot: `s_i = Σ_k M_ik`.
    sums: Vec<f64>,
    /// Per slot: every range finite.
    finite: Vec<bool>,
    /// `G = M Mᵀ` over slots, `capacity × capacity`, row-major.
    gram: Vec<f64>,
    /// The packed `len × len` copy handed to the eigen-solver.
    packed: Vec<f64>,
    /// The last top eigenvector of `G` (per slot): the next start.
    top: Vec<f64>,
    scratch: TopEigenScratch,
    solver: FceSolver,
    len: usize,
    next: usize,
}

/// One FCE step's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FceStep {
    /// Unit free direction `d / ‖d‖` in the world frame (x right, y up).
    pub direction_world: Vector2<f64>,
    /// `d` in the robot frame of the latest scan (not normalised).
    pub direction_robot: Vector2<f64>,
    /// Top eigenvalue of the window's (co)variance, m².
    pub eigenvalue: f64,
}

impl FceStepper {
    /// A stepper for scans whose beam `k` is at `beam_angles_rad[k]` relative to the heading
    /// (for our laser: `LaserParams::beam_angle_rad`).
    #[must_use]
    pub fn new(params: FceParams, beam_angles_rad: &[f64]) -> Self {
        let n = params.window_len.max(1);
        let beams = beam_angles_rad.len();
        Self {
            params,
            beams,
            capacity: n,
            cos_sin: beam_angles_rad.iter().map(|a| (a.cos(), a.sin())).collect(),
            rows: vec![0.0; n * beams],
            rows_f64: vec![0.0; n * beams],
            projections: vec![Vector2::zeros(); n],
            sums: vec![0.0; n],
            finite: vec![true; n],
            gram: vec![0.0; n * n],
            packed: vec![0.0; n * n],
            top: vec![0.0; n],
            scratch: TopEigenScratch::new(n),
            solver: FceSolver::new(n, beam_angles_rad),
            len: 0,
            next: 0,
        }
    }

    /// Adds a scan taken at `heading_rad` and returns the free direction, or `None` when the
    /// scan has the wrong length (it is then not added) or the window gives no direction: a
    /// non-finite range in the window, a zero window, or, centred, fewer than 2 scans (see
    /// [`FceSolver::top_eigenvector`]). Works on a partly filled window.
    pub fn step(&mut self, scan: &[f32], heading_rad: f64) -> Option<FceStep> {
        if scan.len() != self.beams || self.beams == 0 {
            return None;
        }
        self.push(scan);
        let (d, eigenvalue) = match self.params.centring {
            Centring::Uncentred => self.uncentred()?,
            Centring::MeanCentred => {
                let rows = &self.rows[..self.len * self.beams];
                let top = self.solver.top_eigenvector(rows, Centring::MeanCentred)?;
                (top.direction, top.eigenvalue)
            }
        };
        let norm = d.norm();
        if norm.is_nan() || norm <= 0.0 {
            return None;
        }
        let (s, c) = heading_rad.sin_cos();
        let world = Vector2::new(c * d.x - s * d.y, s * d.x + c * d.y) / norm;
        Some(FceStep {
            direction_world: world,
            direction_robot: d,
            eigenvalue,
        })
    }

    /// Forgets the window.
    pub fn reset(&mut self) {
        self.len = 0;
        self.next = 0;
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

    /// The held scans as rows, row-major, in slot order (the order does not change `C`).
    #[must_use]
    pub fn rows(&self) -> &[f32] {
        &self.rows[..self.len * self.beams]
    }

    /// Writes the scan into the next slot and updates that slot's row and column of `G`.
    fn push(&mut self, scan: &[f32]) {
        let (m, j) = (self.beams, self.next);
        self.rows[j * m..(j + 1) * m].copy_from_slice(scan);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        let row = &mut self.rows_f64[j * m..(j + 1) * m];
        for (x, &r) in row.iter_mut().zip(scan) {
            *x = f64::from(r);
        }
        let row = &self.rows_f64[j * m..(j + 1) * m];
        let mut p = Vector2::zeros();
        let mut sum = 0.0;
        for (&r, &(c, s)) in row.iter().zip(&self.cos_sin) {
            p += Vector2::new(r * c, r * s);
            sum += r;
        }
        self.projections[j] = p;
        self.sums[j] = sum;
        self.finite[j] = sum.is_finite() && p.x.is_finite() && p.y.is_finite();
        for i in 0..self.len {
            let other = &self.rows_f64[i * m..(i + 1) * m];
            let dot = dot(row, other);
            self.gram[j * self.capacity + i] = dot;
            self.gram[i * self.capacity + j] = dot;
        }
        // The new slot's start: the mean of the others (the top vector of similar scans is
        // nearly uniform), or 1 in an empty window.
        let others = self.len - 1;
        self.top[j] = if others == 0 {
            1.0
        } else {
            (0..self.len)
                .filter(|&i| i != j)
                .map(|i| self.top[i])
                .sum::<f64>()
                / others as f64
        };
    }

    /// `d` (robot frame, oriented) and the eigenvalue of `Mᵀ M / n`, from `G`.
    fn uncentred(&mut self) -> Option<(Vector2<f64>, f64)> {
        let n = self.len;
        if self.finite[..n].iter().any(|f| !f) {
            return None;
        }
        for i in 0..n {
            let from = &self.gram[i * self.capacity..i * self.capacity + n];
            self.packed[i * n..(i + 1) * n].copy_from_slice(from);
        }
        let lambda = top_eigenpair(&self.packed, n, &mut self.top, &mut self.scratch)?;
        let trace: f64 = (0..n).map(|i| self.packed[i * n + i].max(0.0)).sum();
        if lambda.is_nan() || lambda <= 1e-12 * trace.max(f64::MIN_POSITIVE) {
            return None;
        }
        let root = lambda.sqrt();
        let u = &mut self.top[..n];
        let mut d: Vector2<f64> = u
            .iter()
            .zip(&self.projections)
            .map(|(ui, p)| p * *ui)
            .sum::<Vector2<f64>>()
            / root;
        let flip = if d.x != 0.0 {
            d.x < 0.0
        } else {
            u.iter().zip(&self.sums).map(|(ui, s)| ui * s).sum::<f64>() < 0.0
        };
        if flip {
            u.iter_mut().for_each(|v| *v = -*v);
            d = -d;
        }
        Some((d, lambda / n as f64))
    }
}

/// `Σ a_k b_k`, four independent sums so the compiler can vectorise it.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}
