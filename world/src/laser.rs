//! Simulated 2-D laser of the world process (SPEC §3).
//!
//! The pure scan lives in [`vtolflock_common::map::laser`] so the planner library can use the very
//! same code in its closed-loop FCE runs; this module is the world's name for it. Beam `k` points
//! at `heading − 90° + 0.5° · k` with the defaults (180°, 361 beams, 5 m); a beam with no return
//! reads the maximum range.
//!
//! ```
//! use vtolflock_common::map::OccupancyGrid;
//! use vtolflock_world::laser::{LaserParams, Pose2, scan};
//! // 20 m × 20 m of 0.1 m cells, open except a wall whose face is at x = 12 m.
//! let grid = OccupancyGrid::from_fn(200, 200, 0.1, |c| c.x >= 120).unwrap();
//! let params = LaserParams::default();
//! let mut ranges = [0.0_f32; 361];
//! scan(&grid, Pose2::new(10.0, 10.0, 0.0), &params, &mut ranges).unwrap();
//! assert_eq!(ranges[180], 2.0); // straight ahead
//! assert_eq!(ranges[0], 5.0); // 90° right: nothing within 5 m
//! ```

pub use vtolflock_common::map::laser::{LaserParams, Pose2, ScanError, scan};

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::map::OccupancyGrid;

    /// 20 m × 20 m of 0.1 m cells; a wall fills x ≥ 12 m (its face is at x = 12 m exactly).
    fn wall_grid() -> OccupancyGrid {
        OccupancyGrid::from_fn(200, 200, 0.1, |c| c.x >= 120).unwrap()
    }

    fn ranges_at(pose: Pose2) -> [f32; 361] {
        let mut out = [0.0_f32; 361];
        scan(&wall_grid(), pose, &LaserParams::default(), &mut out).unwrap();
        out
    }

    #[test]
    fn beam_k_is_at_heading_minus_90_plus_half_degree_k() {
        let p = LaserParams::default();
        assert_eq!(p.beam_count, 361);
        assert!((p.increment_rad() - 0.5f64.to_radians()).abs() < 1e-15);
        for k in [0, 1, 90, 180, 270, 360] {
            let want = (-90.0 + 0.5 * k as f64).to_radians();
            assert!((p.beam_angle_rad(k) - want).abs() < 1e-14, "beam {k}");
        }
    }

    #[test]
    fn wall_ahead_at_two_metres_reads_d_over_cos() {
        // Robot at x = 10 m facing +x; the face is 2 m ahead, so beam k reads 2 / cos(a_k) while
        // that is within 5 m, i.e. |a_k| ≤ acos(0.4) = 66.42°, and 5 m beyond.
        let r = ranges_at(Pose2::new(10.0, 10.0, 0.0));
        for (k, &got) in r.iter().enumerate() {
            let a = (-90.0 + 0.5 * k as f64).to_radians();
            let want = if a.cos() * 5.0 >= 2.0 {
                2.0 / a.cos()
            } else {
                5.0
            };
            assert!(
                (f64::from(got) - want).abs() <= 1e-6 * want,
                "beam {k} at {:.1}°: got {got}, want {want}",
                a.to_degrees()
            );
        }
        assert_eq!(r[180], 2.0);
        // 60° left of ahead (beam 300): 2 / cos 60° = 4 m.
        assert!((r[300] - 4.0).abs() < 1e-6, "{}", r[300]);
    }

    #[test]
    fn rotated_heading_rotates_the_scan() {
        // Facing +y (90°) at the same spot: the wall is to the right, on beam 0 (heading − 90°).
        let r = ranges_at(Pose2::new(10.0, 10.0, std::f64::consts::FRAC_PI_2));
        assert!((r[0] - 2.0).abs() < 1e-6, "{}", r[0]);
        // Beam 60 is 60° right of ahead = 30° from +x: 2 / cos 30°.
        let want = 2.0 / 30f64.to_radians().cos();
        assert!((f64::from(r[60]) - want).abs() < 1e-6, "{}", r[60]);
        // Beam 360 looks at −x: 10 m of free space, so no return within 5 m.
        assert_eq!(r[360], 5.0);
    }

    #[test]
    fn configurable_geometry_and_buffer_checks() {
        let p = LaserParams {
            fov_rad: std::f64::consts::FRAC_PI_2,
            beam_count: 3,
            max_range_m: 3.0,
        };
        let mut out = [0.0_f32; 3];
        scan(&wall_grid(), Pose2::new(10.0, 10.0, 0.0), &p, &mut out).unwrap();
        let diag = 2.0 * std::f64::consts::SQRT_2;
        assert!((f64::from(out[0]) - diag).abs() < 1e-6 && (f64::from(out[2]) - diag).abs() < 1e-6);
        assert_eq!(out[1], 2.0);
        let mut short = [0.0_f32; 2];
        assert_eq!(
            scan(&wall_grid(), Pose2::new(1.0, 1.0, 0.0), &p, &mut short),
            Err(ScanError::BufferLength {
                expected: 3,
                found: 2
            })
        );
        assert!(matches!(
            scan(&wall_grid(), Pose2::new(f64::NAN, 1.0, 0.0), &p, &mut out),
            Err(ScanError::NonFinitePose { .. })
        ));
    }
}
