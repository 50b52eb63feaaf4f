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

/// Computes a snapshot over the agents flagged `alive` (allocating; the world's tick loop uses
/// [`MetricsScratch::snapshot`]).
#[must_use]
pub fn snapshot(
    states: &[VehicleState],
    offsets: &[[f64; 2]],
    alive: &[bool],
    reference: Option<[f64; 2]>,
) -> Snapshot {
    MetricsScratch::default().snapshot(states, offsets, alive, reference)
}

/// The buffers a [`Snapshot`] is computed in, kept from tick to tick, so that the world's
/// metrics allocate nothing per tick (they made up to four allocations a tick).
#[derive(Debug, Default)]
pub struct MetricsScratch {
    shifted: Vec<[f64; 2]>,
    velocities: Vec<[f64; 2]>,
    /// Each point set's order by distance from its mean, kept from tick to tick: it barely
    /// changes, so the next tick sorts it in about n steps ([`sort_far_first`]).
    shifted_by_r: Vec<(f64, usize)>,
    velocities_by_r: Vec<(f64, usize)>,
}

impl MetricsScratch {
    /// [`snapshot`], in these buffers.
    pub fn snapshot(
        &mut self,
        states: &[VehicleState],
        offsets: &[[f64; 2]],
        alive: &[bool],
        reference: Option<[f64; 2]>,
    ) -> Snapshot {
        self.shifted.clear();
        self.velocities.clear();
        let (mut cx, mut cy) = (0.0, 0.0);
        for i in (0..states.len()).filter(|&i| alive[i]) {
            let (si, pi) = (&states[i], offsets[i]);
            let d = [si.x - pi[0], si.y - pi[1]];
            cx += d[0];
            cy += d[1];
            self.shifted.push(d);
            self.velocities.push([si.vx, si.vy]);
        }
        let n = self.shifted.len();
        let centroid_error = match (reference, n) {
            (Some(r), n) if n > 0 => Some((cx / n as f64 - r[0]).hypot(cy / n as f64 - r[1])),
            _ => None,
        };
        Snapshot {
            formation_error: max_pair_sq(&self.shifted, &mut self.shifted_by_r).sqrt(),
            centroid_error,
            velocity_disagreement: max_pair_sq(&self.velocities, &mut self.velocities_by_r).sqrt(),
        }
    }
}

/// Squared distance of two points, written once so that every path computes a pair alike
/// (`a − b` and `b − a` differ only in sign, so either order gives the same bits).
fn pair_sq(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (fx, fy) = (a[0] - b[0], a[1] - b[1]);
    fx * fx + fy * fy
}

/// The largest [`pair_sq`] over all pairs (0 for fewer than two points): the value, bit for
/// bit, of the all-pairs loop [`max_pair_sq_all`], without visiting every pair.
///
/// The all-pairs loop was the world's largest O(N²) cost per tick (16 % of its CPU at
/// N = 256). Here the points are sorted by their distance r from their mean; a pair can
/// only be farther apart than r_i + r_j (the triangle inequality), so once that bound falls
/// below the best pair found, no later pair can beat it. The bound is widened by 1e-9
/// (relative) for rounding, far beyond the few ulps of error in r and in the pair values,
/// and only skipped pairs depend on it: every value that counts is a [`pair_sq`] as the
/// loop computes it, and a max over the same values is the same bits. Non-finite points
/// (a diverged run) take the all-pairs loop, whose NaN handling they then keep. Any order
/// from the farthest point down gives the same result (the pairs skipped cannot beat it),
/// so `by_r` may hold the last call's order as a head start: if it has an entry per point,
/// its indices are taken as they are and only the distances are new.
fn max_pair_sq(points: &[[f64; 2]], by_r: &mut Vec<(f64, usize)>) -> f64 {
    const SMALL: usize = 16;
    const SLACK: f64 = 1.0 + 1e-9;
    let n = points.len();
    if n <= SMALL || points.iter().flatten().any(|v| !v.is_finite()) {
        return max_pair_sq_all(points);
    }
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
    let c = [sx / n as f64, sy / n as f64];
    let from_mean = |p: [f64; 2]| distance(p[0] - c[0], p[1] - c[1]);
    if by_r.len() == n {
        for e in by_r.iter_mut() {
            e.0 = from_mean(points[e.1]);
        }
    } else {
        by_r.clear();
        by_r.extend(points.iter().enumerate().map(|(i, &p)| (from_mean(p), i)));
    }
    sort_far_first(by_r);
    // A real pair to start from: the point farthest from the mean against every other.
    let far = points[by_r[0].1];
    let mut best = points.iter().fold(0.0_f64, |m, &p| m.max(pair_sq(far, p)));
    let mut best_d = best.sqrt();
    for x in 0..n {
        let (rx, i) = by_r[x];
        let next = by_r.get(x + 1).map_or(0.0, |v| v.0);
        if (rx + next) * SLACK < best_d {
            break;
        }
        for &(ry, j) in &by_r[x + 1..] {
            if (rx + ry) * SLACK < best_d {
                break;
            }
            let v = pair_sq(points[i], points[j]);
            if v > best {
                best = v;
                best_d = best.sqrt();
            }
        }
    }
    best
}

/// `dx.hypot(dy)` within an ulp or two, without `hypot`'s cost where the squares neither
/// overflow nor lose bits below the normal range; the pruning's bound allows 1e-9.
fn distance(dx: f64, dy: f64) -> f64 {
    let sq = dx * dx + dy * dy;
    if (1e-290..f64::INFINITY).contains(&sq) {
        sq.sqrt()
    } else {
        dx.hypot(dy)
    }
}

/// Sorts by distance, largest first, starting from the order `v` is in: insertion, which
/// takes about n steps on last tick's order, and the full sort if it gets far past that
/// (the first tick, a flock that reshuffles).
fn sort_far_first(v: &mut [(f64, usize)]) {
    let budget = 8 * v.len();
    let mut moves = 0;
    for i in 1..v.len() {
        let mut j = i;
        while j > 0 && v[j - 1].0.total_cmp(&v[j].0).is_lt() {
            v.swap(j - 1, j);
            j -= 1;
            moves += 1;
        }
        if moves > budget {
            v.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
            return;
        }
    }
}

/// The largest [`pair_sq`] over all pairs i < j, starting from 0 (`f64::max` passes over
/// NaN values).
fn max_pair_sq_all(points: &[[f64; 2]]) -> f64 {
    let mut best = 0.0_f64;
    for (i, &a) in points.iter().enumerate() {
        for &b in &points[i + 1..] {
            best = best.max(pair_sq(a, b));
        }
    }
    best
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

    /// A small deterministic generator (splitmix64), so that the test needs no crate.
    struct Mix(u64);
    impl Mix {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// The pruned search gives the all-pairs loop's bits on every shape the flock makes and
    /// on the worst ones for pruning: a circle (every point on the rim), duplicates, a line,
    /// a tight cluster far from the origin (the converged formation), and mixed scales.
    #[test]
    fn pruned_max_pair_equals_all_pairs_bit_for_bit() {
        let mut g = Mix(7);
        for case in 0..600 {
            let n: usize = [17, 20, 33, 100, 256][case % 5];
            let shape = (case / 5) % 6;
            let scale = [1e-9, 1e-3, 1.0, 1e3][(case / 30) % 4];
            let points: Vec<[f64; 2]> = (0..n)
                .map(|i| {
                    let (u, v) = (g.unit(), g.unit());
                    match shape {
                        0 => [u * scale, v * scale],
                        1 => {
                            let a = i as f64 / n as f64 * std::f64::consts::TAU;
                            [a.cos() * scale, a.sin() * scale]
                        }
                        2 => [(i % 3) as f64 * scale, 0.5 * scale],
                        3 => [u * scale, 2.0 * u * scale + 1.0],
                        4 => [1e3 + u * scale * 1e-6, -7.0 + v * scale * 1e-6],
                        _ => [(u - 0.5) * scale * 10f64.powi((i % 7) as i32), v],
                    }
                })
                .collect();
            let (fast, all) = (
                max_pair_sq(&points, &mut Vec::new()),
                max_pair_sq_all(&points),
            );
            assert_eq!(
                fast.to_bits(),
                all.to_bits(),
                "case {case}: {fast} vs {all}"
            );
        }
        // Identical points, and a single NaN (the all-pairs loop's own handling).
        assert_eq!(max_pair_sq(&[[3.0, 4.0]; 40], &mut Vec::new()), 0.0);
        let mut nan: Vec<[f64; 2]> = (0..40).map(|i| [f64::from(i), 0.0]).collect();
        nan[5][1] = f64::NAN;
        assert_eq!(
            max_pair_sq(&nan, &mut Vec::new()).to_bits(),
            max_pair_sq_all(&nan).to_bits()
        );
    }

    /// With the order kept from call to call, as the world's scratch keeps it: a flock that
    /// drifts, one that turns inside out (the full sort's fallback), and sets of another size.
    #[test]
    fn pruned_max_pair_from_the_last_order_equals_all_pairs() {
        let mut g = Mix(11);
        let mut by_r = Vec::new();
        let mut points: Vec<[f64; 2]> = (0..100).map(|_| [g.unit(), g.unit()]).collect();
        for step in 0..300 {
            match step % 50 {
                // Inside out: the farthest point becomes the nearest.
                17 => points
                    .iter_mut()
                    .for_each(|p| *p = [1.0 / (p[0] + 0.01), -p[1]]),
                // Another flock size: the kept order no longer fits.
                33 => points.truncate(points.len() - 3),
                _ => points.iter_mut().for_each(|p| {
                    p[0] += 0.01 * (g.unit() - 0.5);
                    p[1] += 0.01 * (g.unit() - 0.5);
                }),
            }
            let (fast, all) = (max_pair_sq(&points, &mut by_r), max_pair_sq_all(&points));
            assert_eq!(
                fast.to_bits(),
                all.to_bits(),
                "step {step}: {fast} vs {all}"
            );
            assert!(
                by_r.windows(2).all(|w| w[0].0 >= w[1].0),
                "step {step}: not far first"
            );
        }
    }

    #[test]
    fn distance_is_hypot_to_an_ulp_from_tiny_to_huge() {
        for (dx, dy) in [
            (3.0, 4.0),
            (1e-300, 1e-300),
            (1e200, 1.0),
            (0.0, 0.0),
            (-2.5e-150, 7e-151),
        ] {
            let (d, h) = (distance(dx, dy), f64::hypot(dx, dy));
            assert!(
                (d - h).abs() <= 2.0 * f64::EPSILON * h,
                "{dx:e}, {dy:e}: {d:e} vs {h:e}"
            );
        }
    }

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
