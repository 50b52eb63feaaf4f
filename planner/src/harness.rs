//! Runs one planner on one problem and measures it: time, peak heap, metrics, validity.

use std::time::Instant;

use nalgebra::Point2;
use serde::Serialize;

use crate::alloc;
use crate::checker::CollisionChecker;
use crate::metrics::{PathMetrics, path_metrics};
use crate::problem::{Planner, Problem};

/// The record of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunRecord {
    /// Planner name.
    pub planner: &'static str,
    /// Seed used.
    pub seed: u64,
    /// True when a path was found (and, for FCE, the goal region reached).
    pub success: bool,
    /// The planner's error message when it failed.
    pub error: Option<String>,
    /// The path (m); empty on failure.
    #[serde(skip)]
    pub path: Vec<Point2<f64>>,
    /// Metrics of the path (zeros on failure).
    pub metrics: PathMetrics,
    /// Wall-clock time of `plan`, µs.
    pub time_us: f64,
    /// Peak heap above the level before `plan`, bytes; `None` without a registered
    /// [`alloc::CountingAlloc`].
    pub peak_bytes: Option<u64>,
    /// Work counter of the planner (expansions, steps, iterations, samples).
    pub iterations: usize,
    /// FCE only: steps whose seek direction was refused ([`crate::Plan::refused_steps`]), also
    /// when the step budget ran out.
    pub refused_steps: usize,
    /// FCE only: time spent simulating the laser inside `plan`, µs.
    pub laser_time_us: f64,
    /// `time_us` less `laser_time_us`: the planner's own work, µs.
    pub planning_time_us: f64,
    /// Index of the first path segment that the shared checker finds in collision.
    pub first_colliding_segment: Option<usize>,
}

/// Runs `planner` once and measures it.
#[must_use]
pub fn run(
    planner: &dyn Planner,
    checker: &CollisionChecker,
    problem: &Problem,
    seed: u64,
) -> RunRecord {
    let base = alloc::reset_peak();
    let t0 = Instant::now();
    let result = planner.plan(checker, problem, seed);
    let time_us = t0.elapsed().as_secs_f64() * 1e6;
    let peak = alloc::peak_bytes().saturating_sub(base);
    let peak_bytes = alloc::is_registered().then_some(peak as u64);
    match result {
        Ok(plan) => RunRecord {
            planner: planner.name(),
            seed,
            success: true,
            error: None,
            metrics: path_metrics(&plan.path),
            first_colliding_segment: checker.first_collision(&plan.path),
            path: plan.path,
            time_us,
            peak_bytes,
            iterations: plan.iterations,
            refused_steps: plan.refused_steps,
            laser_time_us: plan.laser_time_us,
            planning_time_us: (time_us - plan.laser_time_us).max(0.0),
        },
        Err(e) => RunRecord {
            refused_steps: match e {
                crate::PlanError::StepLimit { refused_steps, .. } => refused_steps,
                _ => 0,
            },
            planner: planner.name(),
            seed,
            success: false,
            error: Some(e.to_string()),
            path: Vec::new(),
            metrics: PathMetrics::default(),
            time_us,
            peak_bytes,
            iterations: 0,
            laser_time_us: 0.0,
            planning_time_us: time_us,
            first_colliding_segment: None,
        },
    }
}

/// Median of a slice (mean of the middle two for an even length); `None` when empty or any is NaN.
#[must_use]
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[1.0, f64::NAN]), None);
    }
}
