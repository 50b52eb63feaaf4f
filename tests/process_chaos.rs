//! A CI-sized chaos run: ten seeded trials of random kills and freezes (one of them kills the
//! world), each a real run. None may hang, fail or leave anything behind, and every flock of
//! connected survivors converges.

mod support;

use std::time::Duration;
use support::{Sandbox, json};

#[test]
fn ten_seeded_chaos_trials_end_cleanly() {
    let sb = Sandbox::new("chaos");
    let report = sb.files.join("chaos.json");
    let out = sb.run(
        &[
            "chaos",
            "--trials",
            "10",
            "--seed",
            "1",
            "--timeout-s",
            "60",
            "--json",
            report.to_str().expect("path"),
        ],
        Duration::from_secs(600),
    );
    assert!(
        out.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&report).expect("chaos wrote its JSON");
    let r: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let t = &r["totals"];
    assert_eq!(t["trials"], 10);
    assert_eq!(t["hangs"], 0, "{t}");
    assert_eq!(t["leaks"], 0, "{t}");
    assert_eq!(t["failed"], 0, "{t}");
    assert_eq!(t["converged_trials"], t["connected_trials"], "{t}");
    let trials = r["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 10);
    for trial in trials {
        let outcome = trial["outcome"].as_str().expect("outcome");
        assert!(["completed", "world-killed"].contains(&outcome), "{trial}");
        assert_eq!(trial["leftover_files"], 0, "{trial}");
    }
    // Each trial's detection of a killed agent is the world's 20 ms watchdog plus scheduling.
    let died = t["died_detection_ms"].as_array().expect("some agent died");
    assert!(died[0].as_f64().expect("p50") > 0.0);
    // The same seed gives the same faults.
    let again = json(&sb.run(
        &["chaos", "--trials", "2", "--seed", "1", "--format", "json"],
        Duration::from_secs(300),
    ));
    assert_eq!(again["trials"][0]["faults"], trials[0]["faults"]);
    assert_eq!(again["trials"][1]["faults"], trials[1]["faults"]);
    sb.assert_empty();
}
