//! FCE offline on a recorded log: the paper's Fig 6 comparison.
//!
//! Recorded scans do not respond to FCE's choice (open loop), so the only fair comparison is of
//! directions. For each window of `n` consecutive scans ending at frame `i`:
//! - the **FCE heading** is the recorded heading `θ_i` plus the angle of `d` (robot frame);
//! - the **recorded heading** is the direction of travel from pose `i` to the first later pose
//!   at least `lookahead_m` away (frames with no such pose are skipped);
//! - the **turn** at `i` is the angle between the travel direction arriving at `i` (from the
//!   last pose at least `lookahead_m` behind) and the one leaving it. A window is on a
//!   **straight** when the turn is below `straight_max_deg`, at a **corner** when it is above
//!   `corner_min_deg`, and in a transition otherwise.
//!
//! The **integrated FCE path** starts at the first window's pose and advances, frame by frame, by
//! the recorded distance between frames along the FCE heading (Algorithm 2 integrates `d`).

use nalgebra::{Point2, Vector2};
use serde::Serialize;

use crate::carmen::{LaserFrame, flaser_beam_angles};
use crate::fce::{FceParams, FceSolver, ScanWindow};
use crate::harness::median;

/// Parameters of the comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fig6Params {
    /// FCE window and centring. Default [`FceParams::default`].
    pub fce: FceParams,
    /// Path distance ahead/behind that defines the travel direction, m. Default 1.0.
    pub lookahead_m: f64,
    /// Below this turn a window is on a straight, degrees. Default 10.
    pub straight_max_deg: f64,
    /// Above this turn a window is at a corner, degrees. Default 30.
    pub corner_min_deg: f64,
}

impl Default for Fig6Params {
    fn default() -> Self {
        Self {
            fce: FceParams::default(),
            lookahead_m: 1.0,
            straight_max_deg: 10.0,
            corner_min_deg: 30.0,
        }
    }
}

/// Where a window lies on the recorded path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Stretch {
    /// Turn below `straight_max_deg`.
    Straight,
    /// Turn above `corner_min_deg`.
    Corner,
    /// In between.
    Transition,
}

/// One window's comparison.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WindowResult {
    /// Index of the window's last frame.
    pub frame: usize,
    /// FCE heading, rad (world).
    pub fce_heading_rad: f64,
    /// Recorded travel heading, rad (world).
    pub recorded_heading_rad: f64,
    /// `wrap(fce − recorded)`, rad, in (−π, π].
    pub error_rad: f64,
    /// Recorded turn at the frame, rad.
    pub turn_rad: f64,
    /// Straight, corner or transition.
    pub stretch: Stretch,
}

/// Error statistics of a set of windows, degrees of |error|.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ErrorStats {
    /// Windows counted.
    pub count: usize,
    /// Mean |error|, degrees.
    pub mean_deg: f64,
    /// Median |error|, degrees.
    pub median_deg: f64,
    /// 90th percentile |error|, degrees (nearest rank).
    pub p90_deg: f64,
}

/// The full comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fig6Report {
    /// Per-window results.
    pub windows: Vec<WindowResult>,
    /// Windows on straights.
    pub straight: ErrorStats,
    /// Windows at corners.
    pub corner: ErrorStats,
    /// All compared windows.
    pub all: ErrorStats,
    /// Windows for which FCE gave no direction (degenerate window).
    pub undefined: usize,
    /// Recorded positions, m.
    #[serde(skip)]
    pub recorded_path: Vec<Point2<f64>>,
    /// Integrated FCE positions, m.
    #[serde(skip)]
    pub fce_path: Vec<Point2<f64>>,
}

fn wrap(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let r = (a + pi).rem_euclid(2.0 * pi) - pi;
    if r <= -pi { r + 2.0 * pi } else { r }
}

fn stats(errors_rad: impl Iterator<Item = f64>) -> ErrorStats {
    let mut deg: Vec<f64> = errors_rad.map(|e| e.abs().to_degrees()).collect();
    if deg.is_empty() {
        return ErrorStats::default();
    }
    deg.sort_by(f64::total_cmp);
    let n = deg.len();
    let rank = ((0.9 * n as f64).ceil() as usize).clamp(1, n) - 1;
    ErrorStats {
        count: n,
        mean_deg: deg.iter().sum::<f64>() / n as f64,
        median_deg: median(&deg).unwrap_or(0.0),
        p90_deg: deg[rank],
    }
}

/// Compares FCE directions with the recorded trajectory. Frames must share one beam count.
#[must_use]
pub fn compare(frames: &[LaserFrame], params: &Fig6Params) -> Fig6Report {
    let beams = frames.first().map_or(0, |f| f.ranges_m.len());
    let angles = flaser_beam_angles(beams);
    let n = params.fce.window_len.max(1);
    let mut solver = FceSolver::new(n, &angles);
    let mut window = ScanWindow::new(n, beams);
    let pos: Vec<Point2<f64>> = frames.iter().map(|f| Point2::new(f.x_m, f.y_m)).collect();
    // Cumulative path distance.
    let mut s = vec![0.0; frames.len()];
    for i in 1..frames.len() {
        s[i] = s[i - 1] + (pos[i] - pos[i - 1]).norm();
    }
    let ahead = |i: usize| -> Option<Vector2<f64>> {
        let j = (i..frames.len()).find(|&j| s[j] - s[i] >= params.lookahead_m)?;
        Some(pos[j] - pos[i])
    };
    let behind = |i: usize| -> Option<Vector2<f64>> {
        let j = (0..=i).rev().find(|&j| s[i] - s[j] >= params.lookahead_m)?;
        Some(pos[i] - pos[j])
    };
    let mut windows = Vec::new();
    let mut undefined = 0;
    let mut fce_path = Vec::new();
    let mut fce_heading: Option<f64> = None;
    for (i, f) in frames.iter().enumerate() {
        window.push(&f.ranges_m);
        if !window.is_full() {
            continue;
        }
        let here = solver
            .top_eigenvector(window.rows(), params.fce.centring)
            .map(|t| f.heading_rad + t.direction.y.atan2(t.direction.x));
        if here.is_none() {
            undefined += 1;
        }
        if fce_path.is_empty() {
            fce_path.push(pos[i]);
        } else if let (Some(h), Some(&last)) = (fce_heading, fce_path.last()) {
            let step = (pos[i] - pos[i - 1]).norm();
            fce_path.push(last + Vector2::new(h.cos(), h.sin()) * step);
        }
        fce_heading = here.or(fce_heading);
        let (Some(h), Some(a)) = (here, ahead(i)) else {
            continue;
        };
        let recorded = a.y.atan2(a.x);
        let turn = behind(i).map_or(0.0, |b| wrap(recorded - b.y.atan2(b.x)).abs());
        let stretch = if turn < params.straight_max_deg.to_radians() {
            Stretch::Straight
        } else if turn > params.corner_min_deg.to_radians() {
            Stretch::Corner
        } else {
            Stretch::Transition
        };
        windows.push(WindowResult {
            frame: i,
            fce_heading_rad: wrap(h),
            recorded_heading_rad: recorded,
            error_rad: wrap(h - recorded),
            turn_rad: turn,
            stretch,
        });
    }
    let of = |k: Stretch| {
        stats(
            windows
                .iter()
                .filter(move |w| w.stretch == k)
                .map(|w| w.error_rad),
        )
    };
    Fig6Report {
        straight: of(Stretch::Straight),
        corner: of(Stretch::Corner),
        all: stats(windows.iter().map(|w| w.error_rad)),
        windows,
        undefined,
        recorded_path: pos,
        fce_path,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_is_half_open() {
        let pi = std::f64::consts::PI;
        assert!((wrap(3.0 * pi) - pi).abs() < 1e-12);
        assert!((wrap(-pi) - pi).abs() < 1e-12);
        assert!((wrap(0.5) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn corridor_straight_has_small_error() {
        // A robot driving +x down a corridor 2 m wide: left and right beams short, the forward
        // ones long. FCE (uncentred) must point forward, so the error on this straight is small.
        let angles = flaser_beam_angles(181);
        let frames: Vec<LaserFrame> = (0..40)
            .map(|i| LaserFrame {
                line: i + 1,
                ranges_m: angles
                    .iter()
                    .map(|a| (1.0 / a.sin().abs().max(1e-3)).min(5.0) as f32)
                    .collect(),
                x_m: 0.1 * i as f64,
                y_m: 0.0,
                heading_rad: 0.0,
                timestamp_s: i as f64,
            })
            .collect();
        let r = compare(&frames, &Fig6Params::default());
        assert!(r.straight.count > 0);
        assert_eq!(r.corner.count, 0);
        assert!(r.straight.mean_deg < 1e-6, "{:?}", r.straight);
        assert_eq!(r.fce_path.len(), 31);
        assert!((r.fce_path[30].x - 3.9).abs() < 1e-9);
    }
}
