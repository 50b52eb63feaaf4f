//! Path metrics (SPEC §3): length, turning and OMPL's smoothness.
//!
//! At each interior vertex `i` with incoming and outgoing segments of lengths `a`, `b` and a
//! heading change `Δθ_i ∈ [0, π]`, the discrete curvature is `k_i = 2 Δθ_i / (a + b)` (rad/m).
//! This is OMPL's `PathGeometric::smoothness` term: OMPL writes `2 (π − θ) / (a + b)` with `θ`
//! the interior angle, and `π − θ = Δθ`. Zero-length segments are skipped.
//!
//! - `turning_max_rad_per_m = max_i k_i`: the sharpest turn per unit length;
//! - `turning_total_rad = Σ_i Δθ_i`: the total absolute heading change;
//! - `smoothness_per_m2 = Σ_i k_i²` (OMPL; depends on vertex density, so compare with care).

use nalgebra::{Point2, Vector2};
use serde::Serialize;

/// Metrics of one polyline.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PathMetrics {
    /// Σ segment lengths, m.
    pub length_m: f64,
    /// Largest discrete curvature `2 Δθ / (a + b)`, rad/m.
    pub turning_max_rad_per_m: f64,
    /// Σ |Δθ|, rad.
    pub turning_total_rad: f64,
    /// OMPL smoothness Σ k², 1/m².
    pub smoothness_per_m2: f64,
}

/// Metrics of a polyline (empty or single-point paths give all zeros).
#[must_use]
pub fn path_metrics(path: &[Point2<f64>]) -> PathMetrics {
    let mut m = PathMetrics::default();
    let mut prev: Option<Vector2<f64>> = None;
    for w in path.windows(2) {
        let seg = w[1] - w[0];
        let len = seg.norm();
        if len == 0.0 {
            continue;
        }
        m.length_m += len;
        if let Some(p) = prev {
            let a = p.norm();
            let cross = p.x * seg.y - p.y * seg.x;
            let dot = p.dot(&seg);
            let dtheta = cross.atan2(dot).abs();
            let k = 2.0 * dtheta / (a + len);
            m.turning_total_rad += dtheta;
            m.turning_max_rad_per_m = m.turning_max_rad_per_m.max(k);
            m.smoothness_per_m2 += k * k;
        }
        prev = Some(seg);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn right_angle_turn_hand_computed() {
        // (0,0) → (2,0) → (2,1): one 90° turn, a = 2, b = 1: k = 2·(π/2)/3 = π/3.
        let m = path_metrics(&[
            Point2::new(0.0, 0.0),
            Point2::new(2.0, 0.0),
            Point2::new(2.0, 1.0),
        ]);
        assert!((m.length_m - 3.0).abs() < 1e-15);
        assert!((m.turning_total_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert!((m.turning_max_rad_per_m - std::f64::consts::FRAC_PI_3).abs() < 1e-15);
        assert!((m.smoothness_per_m2 - std::f64::consts::FRAC_PI_3.powi(2)).abs() < 1e-15);
    }

    #[test]
    fn straight_and_duplicate_points_do_not_turn() {
        let m = path_metrics(&[
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(1.0, 1.0),
            Point2::new(3.0, 3.0),
        ]);
        assert!((m.length_m - 3.0 * 2f64.sqrt()).abs() < 1e-12);
        assert!(m.turning_total_rad.abs() < 1e-15);
        assert_eq!(path_metrics(&[]), PathMetrics::default());
    }

    #[test]
    fn zig_zag_turns_add_up() {
        // 45° up, then 45° down: one 90° turn; then back up: another.
        let p = [(0.0, 0.0), (1.0, 1.0), (2.0, 0.0), (3.0, 1.0)].map(|(x, y)| Point2::new(x, y));
        let m = path_metrics(&p);
        assert!((m.turning_total_rad - std::f64::consts::PI).abs() < 1e-12);
    }
}
