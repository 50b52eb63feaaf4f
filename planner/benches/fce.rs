//! FCE step on a 10 × 361 window: fast (Gram + Jacobi) against naive (361 × 361 covariance +
//! nalgebra `SymmetricEigen`), and the streaming stepper (one new scan into a full window:
//! one Gram row, warm power iteration). Prints medians; targets: fast ≤ 50 µs and ≥ 100× faster.
//!
//! `cargo bench -p vtolflock-planner --bench fce`

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use vtolflock_planner::carmen::{CarmenParams, flaser_beam_angles, load_log};
use vtolflock_planner::fce::{Centring, FceParams, FceSolver, FceStepper, naive_top_eigenvector};

fn median_us(mut f: impl FnMut(), reps: usize, inner: usize) -> f64 {
    let mut v: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..inner {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / inner as f64
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/carmen/csail-corrected.log.gz");
    let frames = load_log(&log, &CarmenParams::default())?;
    let angles = flaser_beam_angles(361);
    let start = frames.len() / 2;
    let rows: Vec<f32> = frames[start..start + 10]
        .iter()
        .flat_map(|f| f.ranges_m.iter().copied())
        .collect();
    println!(
        "FCE step, 10 × 361 window from csail-corrected (frames {start}..{})",
        start + 10
    );
    println!("| centring | fast median µs | naive median µs | speed-up |");
    println!("|---|---|---|---|");
    for c in [Centring::Uncentred, Centring::MeanCentred] {
        let mut solver = FceSolver::new(10, &angles);
        let fast = median_us(
            || {
                black_box(
                    solver
                        .top_eigenvector(black_box(&rows), c)
                        .map(|t| t.direction),
                );
            },
            31,
            200,
        );
        let naive = median_us(
            || {
                black_box(naive_top_eigenvector(black_box(&rows), &angles, c));
            },
            7,
            1,
        );
        println!(
            "| {} | {fast:.2} | {naive:.0} | {:.0}× |",
            c.name(),
            naive / fast
        );
    }
    // The stepper: every call pushes the next scan of the log (cycling over 200 frames), with
    // its window full.
    println!("\n| centring | stepper median µs per scan |");
    println!("|---|---|");
    let scans: Vec<(&[f32], f64)> = frames[100..300]
        .iter()
        .map(|f| (f.ranges_m.as_slice(), f.heading_rad))
        .collect();
    for c in [Centring::Uncentred, Centring::MeanCentred] {
        let params = FceParams {
            window_len: 10,
            centring: c,
        };
        let mut stepper = FceStepper::new(params, &angles);
        let mut next = 0;
        let per_scan = median_us(
            || {
                let (r, h) = scans[next % scans.len()];
                next += 1;
                black_box(stepper.step(black_box(r), h).map(|s| s.direction_world));
            },
            31,
            200,
        );
        println!("| {} | {per_scan:.2} |", c.name());
    }
    Ok(())
}
