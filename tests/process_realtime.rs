//! Real-time mode with real processes: the world ticks on the wall clock and holds each
//! agent's latest command; late commands are counted, never waited for.
//!
//! These tests check what real time guarantees whatever the machine's load (issue 14): the
//! pacing, the accounting of misses, held commands, a clean end. How few deadlines a machine
//! misses is a measurement, in `vtolflock bench scale` and docs/benchmarks.md. The flock
//! starts in formation (`paper-realtime.toml`), so held commands cannot upset it: in lockstep
//! it holds 2.5e-4 m even when sampled at 20 Hz.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

const IN_FORMATION: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-realtime.toml");

/// Misses add up per agent, and the rate is over every agent-tick against the clock (the
/// warm-up's two ticks, collected as in lockstep, cannot miss).
fn assert_misses_add_up(s: &serde_json::Value) {
    let rt = &s["realtime"];
    let per_agent: u64 = rt["misses"]
        .as_object()
        .expect("misses by id")
        .values()
        .map(|v| v.as_u64().expect("count"))
        .sum();
    assert_eq!(rt["total_misses"].as_u64(), Some(per_agent), "{rt}");
    let warmup = rt["warmup_ticks"].as_u64().expect("warm-up ticks");
    let ticks = s["ticks"].as_u64().expect("ticks");
    assert_eq!(warmup, ticks.min(2), "{rt}");
    let ticks = (ticks - warmup) as f64;
    let rate = rt["miss_rate"].as_f64().expect("rate");
    assert!(
        (rate - per_agent as f64 / (ticks * 5.0)).abs() < 1e-12,
        "{rt}"
    );
}

#[test]
fn a_realtime_run_keeps_to_the_wall_clock_counts_its_misses_and_holds_formation() {
    let sb = Sandbox::new("rt");
    let s = support::success_json(sb.run(
        &["run", IN_FORMATION, "--duration-s", "3", "--format", "json"],
        Duration::from_secs(120),
    ));
    assert_eq!(s["mode"], "realtime");
    assert_eq!(s["outcome"], "completed");
    // Every tick happens, none is skipped to catch up.
    assert_eq!(s["ticks"], 3000);
    // Tick k starts at t0 + k·dt on an absolute deadline: the loop cannot run ahead of the
    // clock, however idle the machine.
    let wall = s["wall_time_s"].as_f64().expect("wall");
    assert!(wall >= 2.99, "3 s of real time took {wall} s");
    assert_misses_add_up(&s);
    assert_eq!(s["faults"], serde_json::json!([]), "nobody is lost");
    let error = s["formation_error_final"].as_f64().expect("error");
    assert!(error < 0.05, "formation error {error}");
    let centroid = s["centroid_error_final"].as_f64().expect("centroid");
    assert!(centroid < 0.1, "centroid error {centroid}");
    assert_clean(&sb, &s);
}

/// An agent 3 ms late at every tick of a 1 ms period misses about two deadlines in three.
/// The world holds its previous command instead of waiting or zeroing it: with zero thrust
/// on missed ticks the flock would fall (about 13 m in 2 s), with held hover commands it flies
/// on its reference.
#[test]
fn a_slowed_agent_shows_up_as_counted_misses_with_held_commands_not_as_a_hang() {
    let sb = Sandbox::new("rtslow");
    let s = support::success_json(sb.run(
        &[
            "run",
            IN_FORMATION,
            "--duration-s",
            "2",
            "--format",
            "json",
            "--agent-arg=--test-delay-us=3000",
        ],
        Duration::from_secs(60),
    ));
    assert_eq!(s["outcome"], "completed");
    let rt = &s["realtime"];
    let total = rt["total_misses"].as_u64().expect("misses");
    assert!(total > 1000, "misses: {rt}");
    for id in 1..=5 {
        assert!(
            rt["misses"][id.to_string()].as_u64().expect("per agent") > 0,
            "{rt}"
        );
    }
    assert_misses_add_up(&s);
    // Slow is not frozen: answers keep coming, so nobody is removed.
    assert_eq!(s["faults"], serde_json::json!([]));
    let centroid = s["centroid_error_final"].as_f64().expect("centroid");
    assert!(
        centroid < 0.1,
        "the flock fell or drifted: centroid error {centroid}"
    );
    assert_clean(&sb, &s);
}

/// The paper's own start in real time: a violent transient. Whether it survives depends on
/// the machine, so the test asserts what does not: a warning before, a clean end, and if it
/// diverges, an error that names the held commands.
#[test]
fn the_paper_start_in_real_time_is_warned_about_and_ends_cleanly_either_way() {
    let sb = Sandbox::new("rtpaper");
    let out = sb.run(
        &[
            "run",
            "--mode",
            "realtime",
            "--duration-s",
            "4",
            "--format",
            "json",
        ],
        Duration::from_secs(120),
    );
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        stderr.contains("real time: the flock starts 12.3 m from its formation")
            && stderr.contains("paper-realtime.toml"),
        "{stderr}"
    );
    let s = json(&out);
    match out.status.code() {
        Some(0) => assert_eq!(s["outcome"], "completed"),
        Some(3) => {
            assert_eq!(s["outcome"], "diverged");
            let missed = s["realtime"]["total_misses"].as_u64().expect("misses");
            if missed > 0 {
                assert!(stderr.contains("missed their deadline"), "{stderr}");
            }
        }
        other => panic!("exit {other:?}; stderr:\n{stderr}"),
    }
    assert_misses_add_up(&s);
    assert_clean(&sb, &s);
}
