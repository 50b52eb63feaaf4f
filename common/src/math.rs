//! Scalar and vector aliases used across the workspace, and angle helpers.

/// Positions in the world plane, metres (x right, y up).
pub type Point2 = nalgebra::Point2<f64>;
/// Displacements, velocities and accelerations in the world plane.
pub type Vector2 = nalgebra::Vector2<f64>;

/// Maps an angle into (−π, π].
#[must_use]
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn wrap_angle(angle_rad: f64) -> f64 {
    use std::f64::consts::PI;
    let wrapped = rem_two_pi(angle_rad + PI) - PI;
    // The remainder is in [−π, π) after the shift; the spec's interval is (−π, π].
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// `x.rem_euclid(2π)`, bit for bit, without the `fmod` call for an `x` within a period of
/// [0, 2π): the agent's law wraps five angles a tick, and `fmod` (compiler-builtins' software
/// one) was about 580 of the turn's 4 500 instructions. The remainder `fmod` computes is
/// exact, and in these ranges it is `x` itself or `x − 2π`, which is exact by Sterbenz's
/// lemma, so every result is the same as `rem_euclid`'s.
#[inline]
fn rem_two_pi(x: f64) -> f64 {
    let period = 2.0 * std::f64::consts::PI;
    if (0.0..period).contains(&x) {
        x
    } else if -period < x && x < 0.0 {
        // fmod gives x itself (|x| < 2π), which rem_euclid moves up by one period.
        x + period
    } else if (period..2.0 * period).contains(&x) {
        x - period
    } else {
        x.rem_euclid(period)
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

    /// The fast paths of `rem_two_pi` must not move a single bit: every lockstep hash
    /// depends on the law's wrapped angles.
    #[test]
    fn rem_two_pi_is_rem_euclid_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let period = 2.0 * PI;
        let same = |x: f64| {
            let (fast, slow) = (rem_two_pi(x), x.rem_euclid(period));
            assert!(
                fast.to_bits() == slow.to_bits() || (fast.is_nan() && slow.is_nan()),
                "x = {x:e} ({:#x}): {fast:e} against rem_euclid's {slow:e}",
                x.to_bits()
            );
        };
        // The edges of each range, and their neighbours one ulp away.
        let edges = [
            0.0,
            period,
            2.0 * period,
            3.0 * period,
            PI,
            1e-300,
            f64::MIN_POSITIVE,
        ];
        for e in edges.into_iter().flat_map(|e| [e, -e]) {
            for x in [e, e.next_up(), e.next_down()] {
                same(x);
            }
        }
        for x in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            5e-324,
            -5e-324,
            1e17,
            -1e300,
        ] {
            same(x);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200_000 {
            // Mostly inside the fast ranges, some well outside them.
            let scale = [1.0, 4.0, 20.0, 1e6][rng.random_range(0..4)];
            same(rng.random_range(-scale * period..scale * period));
        }
    }

    #[test]
    fn tick_time_is_exact_for_integer_ticks() {
        assert_eq!(tick_time(20_000, 1000.0), 20.0);
        assert_eq!(tick_time(5_000, 1000.0), 5.0);
    }
}
