//! The paper scenario's continuous-time closed loop (law, command filter and plant as one
//! ODE), integrated by Dormand–Prince 5(4) to a tight tolerance: the ground truth that the
//! discrete runs of `vtolflock sim` / `vtolflock sweep` converge to as the rate rises.
//!
//!     cargo run --release --example continuous_time [-- SCENARIO.toml|paper [RTOL [T_END]]]
//!
//! The integrator is tests/closed_loop/mod.rs, written from SPEC §2 alone (no code shared with
//! the agent or the world); tests/continuous_time.rs holds it to SPEC's figures.

#[path = "../../tests/closed_loop/mod.rs"]
mod closed_loop;

use vtolflock_common::scenario::Scenario;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let s = match args.first().map(String::as_str) {
        Some(p) if p != "paper" => Scenario::from_path(std::path::Path::new(p))?,
        _ => Scenario::paper()?,
    };
    let rtol: f64 = args.get(1).map_or(Ok(1e-12), |v| v.parse())?;
    let t_end: f64 = args.get(2).map_or(Ok(20.0), |v| v.parse())?;
    let started = std::time::Instant::now();
    let samples: Vec<f64> = [5.0, 10.0, 20.0]
        .into_iter()
        .filter(|&t| t <= t_end)
        .collect();
    let tr = closed_loop::integrate(&s, t_end, rtol, 1e-3, &[0.05, 0.01, 1e-3], &samples);
    println!(
        "scenario {:?}, continuous time, Dormand–Prince 5(4), rtol {rtol:e}, to {t_end} s: {} steps ({} rejected) in {:.2} s",
        s.name,
        tr.accepted_steps,
        tr.rejected_steps,
        started.elapsed().as_secs_f64()
    );
    for (t, e, c) in &tr.samples {
        let c = c.map_or("-".to_string(), |c| format!("{c:.4e} m"));
        println!("  at t = {t:>4} s: formation error {e:.4e} m, centroid error {c}");
    }
    for (thr, t) in &tr.below_from {
        let t = t.map_or("never".to_string(), |t| format!("{t:.4} s"));
        println!("  below {thr} m for good from {t}");
    }
    let turns: Vec<String> = tr.final_turns.iter().map(|v| format!("{v:.4}")).collect();
    println!("  final θ / 2π per agent: [{}]", turns.join(", "));
    println!(
        "  velocity disagreement at the end: {:.3e} m/s; mean velocity ({:.4}, {:.4}) m/s",
        tr.final_velocity_disagreement, tr.final_mean_velocity[0], tr.final_mean_velocity[1]
    );
    Ok(())
}
