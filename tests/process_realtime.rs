//! Real-time mode with real processes: the world ticks on the wall clock and holds each
//! agent's latest command; late commands are counted, never waited for.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

#[test]
fn realtime_paper_run_reaches_the_formation() {
    let sb = Sandbox::new("rt");
    let out = sb.run(
        &["run", "--mode", "realtime", "--format", "json"],
        Duration::from_secs(120),
    );
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["mode"], "realtime");
    let at20 = s["formation_error_at"]["20"]
        .as_f64()
        .expect("error at 20 s");
    // Lockstep gives 9.3e-8 m; real time holds late commands, whose count depends on the
    // machine's load, so this stays a bound for the formation, not the law's digits.
    assert!(at20 < 1e-3, "formation error at 20 s: {at20}");
    // Wall-clock pacing: 20 s of simulation take about 20 s.
    let wall = s["wall_time_s"].as_f64().expect("wall");
    assert!(wall > 19.0, "a real-time run finished in {wall} s");
    let rt = &s["realtime"];
    assert!(rt["miss_rate"].as_f64().expect("miss rate") < 0.05, "{rt}");
    assert_clean(&sb, &s);
}

#[test]
fn a_slowed_agent_shows_up_as_counted_misses_not_as_a_hang() {
    let sb = Sandbox::new("rtslow");
    let out = sb.run(
        &[
            "run",
            "--mode",
            "realtime",
            "--duration-s",
            "2",
            "--format",
            "json",
            "--agent-arg=--test-delay-us=3000",
        ],
        Duration::from_secs(60),
    );
    // Held commands 3 ticks old may or may not keep the flock stable; either way the run ends.
    assert!(
        matches!(out.status.code(), Some(0) | Some(3)),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    let rt = &s["realtime"];
    let total = rt["total_misses"].as_u64().expect("misses");
    assert!(total > 1000, "misses: {rt}");
    for id in 1..=5 {
        assert!(
            rt["misses"][id.to_string()].as_u64().expect("per agent") > 0,
            "{rt}"
        );
    }
    assert_clean(&sb, &s);
}
