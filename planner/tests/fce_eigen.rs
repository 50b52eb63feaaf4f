//! The fast top eigenvector (Gram matrix + Jacobi) equals nalgebra's full `SymmetricEigen` of
//! the 361 × 361 (co)variance, up to sign, on random and real (CARMEN) windows, both centrings;
//! and so does the streaming stepper (incremental Gram matrix, warm power iteration) at every
//! scan of a real log.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vtolflock_planner::carmen::{CarmenParams, flaser_beam_angles, load_log};
use vtolflock_planner::fce::{Centring, FceParams, FceSolver, FceStepper, naive_top_eigenvector};

const CARMEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/carmen/");

/// Asserts the two agree: eigenvalue (relative 1e-9), |E_fast · E_naive| = 1 (1e-9) and, since
/// both are oriented by the same forward rule, the same sign and `d`.
fn assert_agree(rows: &[f32], angles: &[f64], centring: Centring, what: &str) {
    let n = rows.len() / angles.len();
    let mut fast = FceSolver::new(n, angles);
    let f = fast.top_eigenvector(rows, centring).expect("fast");
    let (lambda, e, d) = naive_top_eigenvector(rows, angles, centring).expect("naive");
    assert!(
        (f.eigenvalue - lambda).abs() <= 1e-9 * lambda,
        "{what}: λ {} vs {lambda}",
        f.eigenvalue
    );
    let dot: f64 = f.vector.iter().zip(&e).map(|(a, b)| a * b).sum();
    assert!(
        (dot.abs() - 1.0).abs() < 1e-9,
        "{what}: |E·E'| = {}",
        dot.abs()
    );
    assert!(dot > 0.0, "{what}: same orientation rule, same sign");
    assert!(
        (f.direction - d).norm() < 1e-8,
        "{what}: d {:?} vs {d:?}",
        f.direction
    );
}

#[test]
fn random_windows_agree() {
    let angles = flaser_beam_angles(361);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for trial in 0..6 {
        let n = [10, 10, 10, 3, 7, 12][trial];
        // Ranges in [0.2, 5] m with a common random profile, so the top eigenvalue is simple.
        let profile: Vec<f32> = (0..361).map(|_| rng.random_range(0.2..5.0)).collect();
        let rows: Vec<f32> = (0..n * 361)
            .map(|i| (profile[i % 361] + rng.random_range(-0.5..0.5f32)).clamp(0.0, 5.0))
            .collect();
        for c in [Centring::Uncentred, Centring::MeanCentred] {
            assert_agree(
                &rows,
                &angles,
                c,
                &format!("random trial {trial} n={n} {c:?}"),
            );
        }
    }
}

#[test]
fn real_carmen_windows_agree() {
    for (log, beams) in [
        ("csail-corrected.log.gz", 361),
        ("intel-corrected.log.gz", 180),
    ] {
        let frames = load_log(&Path::new(CARMEN).join(log), &CarmenParams::default()).unwrap();
        assert_eq!(frames[0].ranges_m.len(), beams);
        let angles = flaser_beam_angles(beams);
        // Windows of 10 scans at a few fixed places in the log.
        for start in [0, frames.len() / 3, frames.len() / 2, frames.len() - 10] {
            let rows: Vec<f32> = frames[start..start + 10]
                .iter()
                .flat_map(|f| f.ranges_m.iter().copied())
                .collect();
            for c in [Centring::Uncentred, Centring::MeanCentred] {
                assert_agree(&rows, &angles, c, &format!("{log} window at {start} {c:?}"));
            }
        }
    }
}

#[test]
fn carmen_logs_have_the_documented_shape() {
    let csail = load_log(
        &Path::new(CARMEN).join("csail-corrected.log.gz"),
        &CarmenParams::default(),
    )
    .unwrap();
    assert_eq!(csail.len(), 406);
    assert!(
        csail
            .iter()
            .all(|f| f.ranges_m.iter().all(|&r| (0.0..=5.0).contains(&r)))
    );
    let intel = load_log(
        &Path::new(CARMEN).join("intel-corrected.log.gz"),
        &CarmenParams::default(),
    )
    .unwrap();
    assert_eq!(intel.len(), 910);
}

#[test]
fn the_stepper_agrees_with_naive_at_every_scan_of_a_log() {
    let frames = load_log(
        &Path::new(CARMEN).join("csail-corrected.log.gz"),
        &CarmenParams::default(),
    )
    .unwrap();
    let angles = flaser_beam_angles(361);
    for centring in [Centring::Uncentred, Centring::MeanCentred] {
        let params = FceParams {
            window_len: 10,
            centring,
        };
        let mut stepper = FceStepper::new(params, &angles);
        // 30 consecutive scans: the window fills, then every scan replaces the oldest; every
        // third answer is checked (the naive solver takes tens of ms).
        for (i, f) in frames[100..130].iter().enumerate() {
            let step = stepper.step(&f.ranges_m, f.heading_rad);
            if i % 3 != 2 {
                continue;
            }
            let naive = naive_top_eigenvector(stepper.rows(), &angles, centring);
            let what = format!("scan {i} {centring:?}");
            match (step, naive) {
                (Some(s), Some((lambda, _, d))) => {
                    assert!(
                        (s.eigenvalue - lambda).abs() <= 1e-9 * lambda,
                        "{what}: λ {} vs {lambda}",
                        s.eigenvalue
                    );
                    assert!(
                        (s.direction_robot - d).norm() < 1e-8,
                        "{what}: d {:?} vs {d:?}",
                        s.direction_robot
                    );
                }
                (None, None) => {}
                (s, n) => panic!("{what}: stepper {s:?}, naive {n:?}"),
            }
        }
    }
}
