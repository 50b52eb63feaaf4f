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

/// Issue 14 (noticed while fixing item 6): a SIGKILLed `chaos` left its running trial behind,
/// a launcher with its world and agents flying on. The trial's launcher now gets a SIGTERM
/// when chaos dies and ends like an interrupted run: every process gone, every file removed.
#[test]
fn a_killed_chaos_takes_its_running_trial_with_it() {
    let sb = Sandbox::new("chaoskill");
    // Real time, so a trial lasts its 600 s whatever the machine.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper-realtime.toml"
    ))
    .expect("paper-realtime")
    .replace("duration_s = 20.0", "duration_s = 600.0");
    let long = sb.files.join("long.toml");
    std::fs::write(&long, text).expect("write");
    let child = sb
        .command(&[
            "chaos",
            long.to_str().expect("path"),
            "--trials",
            "3",
            "--timeout-s",
            "300",
        ])
        .spawn()
        .expect("spawn chaos");
    let chaos = child.id();
    let trial = support::wait_for_children(chaos, 1, |a| support::is_role(a, "run"))[0];
    let flock = support::wait_for_children(trial, 6, |a| {
        support::is_role(a, "world") || support::is_role(a, "agent")
    });
    // SAFETY: our own child, not yet reaped.
    unsafe { libc::kill(chaos as i32, libc::SIGKILL) };
    let _ = support::wait_with_timeout(child, Duration::from_secs(10));
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let running = |pids: &[u32]| {
        pids.iter()
            .copied()
            .filter(|&p| support::is_our_process(p))
            .collect::<Vec<_>>()
    };
    let mut all = flock.clone();
    all.push(trial);
    while !running(&all).is_empty() {
        assert!(
            std::time::Instant::now() < deadline,
            "still running after chaos was killed: {:?}",
            running(&all)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // The trial's launcher removed its run before it exited.
    sb.assert_empty();
    let prefix = format!("vtf_p{trial}t");
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .expect("shm")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    assert!(left.is_empty(), "shm left by the trial: {left:?}");
}
