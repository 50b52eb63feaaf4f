//! Scalar and vector aliases used across the workspace, and angle helpers.

/// Positions in the world plane, metres (x right, y up).
pub type Point2 = nalgebra::Point2<f64>;
/// Displacements, velocities and accelerations in the world plane.
pub type Vector2 = nalgebra::Vector2<f64>;

/// Maps an angle into (−π, π].
#[must_use]
pub fn wrap_angle(angle_rad: f64) -> f64 {
    use std::f64::consts::PI;
    let wrapped = (angle_rad + PI).rem_euclid(2.0 * PI) - PI;
    // rem_euclid gives [−π, π); the spec's interval is (−π, π].
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// Simulation time of tick `k` at `rate_hz`: t = k / rate, computed from the integer tick so
/// that time never accumulates rounding.
#[must_use]
pub fn tick_time(tick: u64, rate_hz: f64) -> f64 {
    tick as f64 / rate_hz
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn wrap_maps_into_half_open_interval() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-5.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(4.0 * PI + 0.25) - 0.25).abs() < 1e-12);
        assert_eq!(wrap_angle(0.0), 0.0);
    }

    #[test]
    fn tick_time_is_exact_for_integer_ticks() {
        assert_eq!(tick_time(20_000, 1000.0), 20.0);
        assert_eq!(tick_time(5_000, 1000.0), 5.0);
    }
}
