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
    assert_eq!(t["process_leaks"], 0, "{t}");
    let mut world_killed = 0;
    for trial in trials {
        let outcome = trial["outcome"].as_str().expect("outcome");
        assert!(["completed", "world-killed"].contains(&outcome), "{trial}");
        assert_eq!(trial["leftover_files"], 0, "{trial}");
        assert_eq!(
            trial["leftover_processes"],
            serde_json::json!([]),
            "{trial}"
        );
        // A row says what happened (issue 14): the faults carried out and the flock left by
        // them, never the faults planned after the world was killed.
        let done: Vec<&str> = trial["faults"]
            .as_array()
            .expect("faults")
            .iter()
            .map(|f| f.as_str().expect("fault"))
            .collect();
        let planned = trial["planned"].as_array().expect("planned").len();
        assert!(done.len() <= planned, "{trial}");
        let survivors = trial["survivors"].as_array().expect("survivors");
        for f in &done {
            if let Some(id) = f
                .strip_prefix("kill agent:")
                .and_then(|r| r.split(' ').next())
            {
                let id: u64 = id.parse().expect("agent id");
                assert!(
                    !survivors.iter().any(|s| s.as_u64() == Some(id)),
                    "agent {id} was killed but is listed as a survivor: {trial}"
                );
            }
        }
        if outcome == "world-killed" {
            world_killed += 1;
            assert!(
                done.last().is_some_and(|f| f.starts_with("kill world")),
                "nothing can happen after the world's death: {trial}"
            );
            assert!(trial["converged"].is_null(), "{trial}");
        } else {
            assert_eq!(
                done.len(),
                planned,
                "a completed trial carries out every fault: {trial}"
            );
        }
    }
    assert!(world_killed > 0, "seed 1's ten trials include a world kill");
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
