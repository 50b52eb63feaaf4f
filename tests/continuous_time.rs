//! The discrete loop against the continuous-time closed loop (issue 13).
//!
//! `closed_loop` integrates law, command filter and plant as one ODE (Dormand–Prince 5(4),
//! rtol 1e-12), written from SPEC §2 alone. It must reach SPEC's ground truth; the discrete
//! runs of `vtolflock sim` must land within stated bands of it and of SPEC's figures for the
//! chosen filter sampling. The bands are about the figures' last printed digit: a run that
//! starts the filter from the wrong angle (below 0.05 m from 2.6 s) or drops a term of the
//! law misses them by far.

#[path = "closed_loop/mod.rs"]
mod closed_loop;

use std::process::Command;
use vtolflock_common::scenario::Scenario;

const BIN: &str = env!("CARGO_BIN_EXE_vtolflock");

/// `vtolflock sim [ARGS] --format json`, which must succeed.
fn sim(args: &[&str]) -> serde_json::Value {
    let out = Command::new(BIN)
        .arg("sim")
        .args(args)
        .args(["--format", "json"])
        .env("RUST_LOG", "warn")
        .output()
        .expect("run vtolflock sim");
    assert!(
        out.status.success(),
        "vtolflock sim {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("summary JSON")
}

fn below(summary: &serde_json::Value, threshold: &str) -> f64 {
    summary["time_to_formation"][threshold]
        .as_f64()
        .unwrap_or_else(|| panic!("never below {threshold} m: {summary}"))
}

fn within(what: &str, got: f64, want: f64, band: f64) {
    assert!(
        (got - want).abs() <= band,
        "{what}: {got}, want {want} ± {band}"
    );
}

#[test]
fn the_continuous_closed_loop_reaches_specs_figures() {
    let s = Scenario::paper().expect("paper");
    let tr = closed_loop::integrate(&s, 10.0, 1e-12, 1e-3, &[0.05, 0.01, 1e-3], &[5.0, 10.0]);
    let from = |i: usize| tr.below_from[i].1.expect("reached");
    // SPEC §2, "Expected behaviour": 4.763 s, 5.571 s, 6.718 s.
    within("below 0.05 m from (s)", from(0), 4.763, 5e-4);
    within("below 0.01 m from (s)", from(1), 5.571, 5e-4);
    within("below 1e-3 m from (s)", from(2), 6.718, 5e-4);
    let (t5, e5, c5) = tr.samples[0];
    let (t10, e10, c10) = tr.samples[1];
    assert_eq!((t5, t10), (5.0, 10.0));
    // 3.12e−2 m and 1.63e−6 m; centroid 2.316 m and 0.0237 m.
    within("formation error at 5 s (m)", e5, 3.12e-2, 5e-5);
    within("formation error at 10 s (m)", e10, 1.63e-6, 5e-9);
    within(
        "centroid error at 5 s (m)",
        c5.expect("tracking"),
        2.316,
        5e-4,
    );
    within(
        "centroid error at 10 s (m)",
        c10.expect("tracking"),
        0.0237,
        5e-5,
    );
    // Every agent ends having turned −2 full turns.
    for (i, turns) in tr.final_turns.iter().enumerate() {
        within(&format!("agent {} turns", i + 1), *turns, -2.0, 0.01);
    }
}

/// Issue 13, done when: `vtolflock sim --rate-hz 16000` reaches 0.05 m within 0.15 s of the
/// continuous 4.763 s. With the tick-average sampling it is within 1 ms of it.
#[test]
fn sim_at_16_khz_lands_on_the_continuous_transient() {
    let s = Scenario::paper().expect("paper");
    let tr = closed_loop::integrate(&s, 8.0, 1e-12, 1e-3, &[0.05, 0.01], &[5.0]);
    let (ct05, ct01) = (
        tr.below_from[0].1.expect("reached"),
        tr.below_from[1].1.expect("reached"),
    );
    let d = sim(&["--rate-hz", "16000", "--duration-s", "8"]);
    within(
        "16 kHz, below 0.05 m from (s)",
        below(&d, "0.05"),
        ct05,
        0.15,
    );
    within(
        "16 kHz, below 0.05 m from (s)",
        below(&d, "0.05"),
        ct05,
        1e-3,
    );
    within(
        "16 kHz, below 0.01 m from (s)",
        below(&d, "0.01"),
        ct01,
        1e-3,
    );
    let e5 = d["formation_error_at"]["5"].as_f64().expect("at 5 s");
    within("16 kHz, error at 5 s (m)", e5, tr.samples[0].1, 2e-4);
    for st in d["final_states"].as_array().expect("states") {
        let turns = st["theta"].as_f64().expect("theta") / std::f64::consts::TAU;
        within(&format!("agent {} turns", st["id"]), turns, -2.0, 0.01);
    }
}

/// 1 kHz, both samplings of the filter in u2, against SPEC's figures for each: tick average
/// 4.761 s (0.05 m), 5.576 s (0.01 m), 3.11e−2 m at 5 s; start of tick 7.37 s (0.05 m).
#[test]
fn the_1_khz_transient_matches_spec_for_both_filter_samplings() {
    let d = sim(&["--duration-s", "10"]);
    within(
        "tick average, below 0.05 m from (s)",
        below(&d, "0.05"),
        4.761,
        2e-3,
    );
    within(
        "tick average, below 0.01 m from (s)",
        below(&d, "0.01"),
        5.576,
        2e-3,
    );
    let e5 = d["formation_error_at"]["5"].as_f64().expect("at 5 s");
    within("tick average, error at 5 s (m)", e5, 3.11e-2, 1e-4);

    let dir = std::env::temp_dir().join(format!("vtf-sampling-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join("start-of-tick.toml");
    let text = vtolflock_common::scenario::PAPER_TOML.replacen(
        "filter_sampling = \"tick_average\"",
        "filter_sampling = \"start_of_tick\"",
        1,
    );
    std::fs::write(&file, text).expect("write scenario");
    let d = sim(&[file.to_str().expect("path"), "--duration-s", "12"]);
    let _ = std::fs::remove_dir_all(&dir);
    within(
        "start of tick, below 0.05 m from (s)",
        below(&d, "0.05"),
        7.37,
        5e-3,
    );
}

/// Flocking without a reference (deploy/scenarios/flocking.toml): only the consensus terms
/// remain. The velocities agree as in continuous time; the shape keeps a first-order bias
/// from the one-tick exchange while the flock drifts (≈ 0.4·|v|·dt: 2.0e−2 m at 1 kHz and
/// 50 m/s), which continuous time does not have (2.8e−8 m).
#[test]
fn flocking_without_a_reference_agrees_on_one_velocity() {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/flocking.toml");
    let s = Scenario::from_path(std::path::Path::new(file)).expect("flocking.toml");
    assert!(!s.reference.is_tracking());
    let tr = closed_loop::integrate(&s, 20.0, 1e-12, 1e-3, &[], &[]);
    let d = sim(&[file]);
    let v = d["velocity_disagreement_final"].as_f64().expect("velocity");
    // 3.3e−8 m/s at 1 kHz, 3.1e−8 m/s in continuous time.
    assert!(v < 1e-7, "velocity disagreement at 20 s: {v} m/s");
    within(
        "continuous velocity disagreement (m/s)",
        tr.final_velocity_disagreement,
        3.1e-8,
        5e-9,
    );
    let states = d["final_states"].as_array().expect("states");
    let n = states.len() as f64;
    let mean = |k: &str| states.iter().map(|s| s[k].as_f64().expect(k)).sum::<f64>() / n;
    // The common velocity the flock settles on: (−46.52, 17.28) m/s at 1 kHz, (−47.01,
    // 17.01) in continuous time; 1 % apart, the transient's first-order error.
    let [cvx, cvy] = tr.final_mean_velocity;
    within("common vx (m/s)", mean("vx"), cvx, 0.01 * cvx.hypot(cvy));
    within("common vy (m/s)", mean("vy"), cvy, 0.01 * cvx.hypot(cvy));
    let shape = d["formation_error_final"].as_f64().expect("formation");
    let bias = 0.4 * cvx.hypot(cvy) * s.dt();
    within("shape at 20 s (m)", shape, bias, 0.25 * bias);
    assert!(d["centroid_error_final"].is_null(), "no reference: {d}");
}
