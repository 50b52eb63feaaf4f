//! Flock metrics of SPEC §2, on true positions, updated once per tick.

use serde::{Deserialize, Serialize};
use vtolflock_common::vehicle::VehicleState;

/// The thresholds whose time to formation the summary reports, m.
pub const FORMATION_THRESHOLDS_M: [f64; 3] = [0.05, 0.01, 0.001];
/// The instants whose formation error the summary reports, s.
pub const FORMATION_SAMPLE_TIMES_S: [f64; 3] = [5.0, 10.0, 20.0];

/// One tick's figures.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Snapshot {
    /// max_{i,j} |(p_i − p_j) − (P_i − P_j)|, m.
    pub formation_error: f64,
    /// |mean(p) − mean(P) − r_d|, m (`None` without a reference).
    pub centroid_error: Option<f64>,
    /// max_{i,j} |v_i − v_j|, m/s.
    pub velocity_disagreement: f64,
}

/// Computes a snapshot over the agents flagged `alive`.
#[must_use]
pub fn snapshot(
    states: &[VehicleState],
    offsets: &[[f64; 2]],
    alive: &[bool],
    reference: Option<[f64; 2]>,
) -> Snapshot {
    // O(N²) pairs every tick: compare squared distances, take one square root at the end.
    let mut formation_sq = 0.0_f64;
    let mut velocity_sq = 0.0_f64;
    let (mut cx, mut cy, mut n) = (0.0, 0.0, 0usize);
    for i in (0..states.len()).filter(|&i| alive[i]) {
        let (si, pi) = (&states[i], offsets[i]);
        let (di_x, di_y) = (si.x - pi[0], si.y - pi[1]);
        cx += di_x;
        cy += di_y;
        n += 1;
        for j in (i + 1..states.len()).filter(|&j| alive[j]) {
            let (sj, pj) = (&states[j], offsets[j]);
            let (fx, fy) = (di_x - (sj.x - pj[0]), di_y - (sj.y - pj[1]));
            formation_sq = formation_sq.max(fx * fx + fy * fy);
            let (vx, vy) = (si.vx - sj.vx, si.vy - sj.vy);
            velocity_sq = velocity_sq.max(vx * vx + vy * vy);
        }
    }
    let centroid_error = match (reference, n) {
        (Some(r), n) if n > 0 => Some((cx / n as f64 - r[0]).hypot(cy / n as f64 - r[1])),
        _ => None,
    };
    Snapshot {
        formation_error: formation_sq.sqrt(),
        centroid_error,
        velocity_disagreement: velocity_sq.sqrt(),
    }
}

/// Accumulates what the summary needs from the per-tick snapshots.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MetricsLog {
    rate_hz: f64,
    /// Per threshold: the time the error last went below it and stayed, if it is below now.
    below_since: Vec<Option<f64>>,
    at_samples: Vec<(f64, f64)>,
    last: Snapshot,
}

/// The summary's metric fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsSummary {
    pub formation_error_final: f64,
    /// (t, error) for each of [`FORMATION_SAMPLE_TIMES_S`] the run reached.
    pub formation_error_at: Vec<(f64, f64)>,
    pub centroid_error_final: Option<f64>,
    pub velocity_disagreement_final: f64,
    /// (threshold, seconds or None) for each of [`FORMATION_THRESHOLDS_M`].
    pub time_to_formation: Vec<(f64, Option<f64>)>,
}

impl MetricsSummary {
    /// [`Self::formation_error_at`] keyed by the time as the summaries write it (`"5"`).
    #[must_use]
    pub fn formation_error_at_keyed(&self) -> std::collections::BTreeMap<String, f64> {
        self.formation_error_at
            .iter()
            .map(|(t, e)| (format!("{t}"), *e))
            .collect()
    }

    /// [`Self::time_to_formation`] keyed by the threshold as the summaries write it (`"0.05"`).
    #[must_use]
    pub fn time_to_formation_keyed(&self) -> std::collections::BTreeMap<String, Option<f64>> {
        self.time_to_formation
            .iter()
            .map(|(thr, t)| (format!("{thr}"), *t))
            .collect()
    }
}

impl MetricsLog {
    #[must_use]
    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            below_since: vec![None; FORMATION_THRESHOLDS_M.len()],
            at_samples: Vec::new(),
            last: Snapshot::default(),
        }
    }

    /// Records the snapshot of the state at tick `tick`.
    pub fn record(&mut self, tick: u64, snap: Snapshot) {
        let t = vtolflock_common::math::tick_time(tick, self.rate_hz);
        for (since, thr) in self.below_since.iter_mut().zip(FORMATION_THRESHOLDS_M) {
            if snap.formation_error < thr {
                since.get_or_insert(t);
            } else {
                *since = None;
            }
        }
        for ts in FORMATION_SAMPLE_TIMES_S {
            if tick == (ts * self.rate_hz).round() as u64 {
                self.at_samples.push((ts, snap.formation_error));
            }
        }
        self.last = snap;
    }

    /// The latest snapshot recorded.
    #[must_use]
    pub fn last(&self) -> Snapshot {
        self.last
    }

    #[must_use]
    pub fn summary(&self) -> MetricsSummary {
        MetricsSummary {
            formation_error_final: self.last.formation_error,
            formation_error_at: self.at_samples.clone(),
            centroid_error_final: self.last.centroid_error,
            velocity_disagreement_final: self.last.velocity_disagreement,
            time_to_formation: FORMATION_THRESHOLDS_M
                .iter()
                .copied()
                .zip(self.below_since.iter().copied())
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshot_of_a_perfect_formation_is_zero() {
        let offsets = [[0.0, 1.0], [1.0, 0.0], [-1.0, -1.0]];
        let states: Vec<VehicleState> = offsets
            .iter()
            .map(|o| VehicleState {
                x: o[0] + 5.0,
                y: o[1] + 2.0,
                vx: 1.0,
                ..VehicleState::default()
            })
            .collect();
        let s = snapshot(&states, &offsets, &[true; 3], Some([5.0, 2.0]));
        assert_eq!(s.formation_error, 0.0);
        assert_eq!(s.velocity_disagreement, 0.0);
        assert!(s.centroid_error.expect("reference").abs() < 1e-15);
    }

    #[test]
    fn snapshot_measures_worst_pair_and_skips_dead() {
        let offsets = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        let mut states: Vec<VehicleState> = offsets
            .iter()
            .map(|o| VehicleState::at_rest(o[0], o[1]))
            .collect();
        states[1].y = 0.3;
        states[2].x = 100.0;
        states[2].vx = 7.0;
        let all = snapshot(&states, &offsets, &[true; 3], None);
        assert!((all.formation_error - 98.0_f64.hypot(0.3)).abs() < 1e-12);
        assert_eq!(all.velocity_disagreement, 7.0);
        let two = snapshot(&states, &offsets, &[true, true, false], None);
        assert!((two.formation_error - 0.3).abs() < 1e-12);
        assert_eq!(two.velocity_disagreement, 0.0);
        assert_eq!(two.centroid_error, None);
    }

    #[test]
    fn time_to_formation_is_the_last_entry_below() {
        let mut log = MetricsLog::new(10.0);
        for (k, e) in [1.0, 0.04, 0.2, 0.04, 0.03, 0.005, 0.004, 0.0009]
            .iter()
            .enumerate()
        {
            log.record(
                k as u64,
                Snapshot {
                    formation_error: *e,
                    ..Snapshot::default()
                },
            );
        }
        let s = log.summary();
        assert_eq!(
            s.time_to_formation,
            vec![(0.05, Some(0.3)), (0.01, Some(0.5)), (0.001, Some(0.7))]
        );
        assert_eq!(s.formation_error_final, 0.0009);
    }
}
