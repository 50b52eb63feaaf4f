//! Scripted faults with real processes: agent 5 of the paper scenario dies by SIGKILL at
//! t = 8 s; the world removes it, its neighbours drop the edge, the other four keep their
//! formation, and the run is still bit-identical to the in-process simulator.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

#[test]
fn agent_5_killed_at_8_s_leaves_four_in_formation() {
    let sb = Sandbox::new("kill5");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let out = sb.run(
        &["run", scenario, "--format", "json"],
        Duration::from_secs(180),
    );
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "completed");
    let at20 = s["formation_error_at"]["20"]
        .as_f64()
        .expect("error at 20 s");
    assert!(at20 < 1e-3, "survivors' formation error at 20 s: {at20}");
    let f = &s["faults"][0];
    assert_eq!(f["agent_id"], 5);
    assert_eq!(f["tick"], 8000);
    assert_eq!(f["connected"], true);
    assert!((f["lambda2"].as_f64().expect("lambda2") - 0.586).abs() < 1e-3);
    assert_eq!(f["survivors"], serde_json::json!([1, 2, 3, 4]));
    assert_clean(&sb, &s);
    let sim = json(&sb.run(
        &["sim", scenario, "--format", "json"],
        Duration::from_secs(60),
    ));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
}

#[test]
fn a_killed_world_makes_every_agent_exit_and_leaves_nothing() {
    let sb = Sandbox::new("world");
    let child = sb
        .command(&["run", "--duration-s", "600"])
        .spawn()
        .expect("spawn");
    let launcher = child.id();
    let world = support::wait_for_children(launcher, 1, |a| support::is_role(a, "world"))[0];
    let agents = support::wait_for_children(launcher, 5, |a| support::is_role(a, "agent"));
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: the world is this test's grandchild, found by parent pid above.
    unsafe { libc::kill(world as i32, libc::SIGKILL) };
    let killed = std::time::Instant::now();
    // Every agent notices within its watchdog (50 ms) plus scheduling; allow a generous bound.
    while agents.iter().any(|&a| support::is_our_process(a)) {
        assert!(
            killed.elapsed() < Duration::from_secs(5),
            "agents still running after the world died"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = support::wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("is gone") && stderr.contains("left no report"),
        "{stderr}"
    );
    sb.assert_empty();
    assert!(support::children_of(launcher).is_empty());
    let prefix = format!("vtf_p{launcher}t");
    assert!(
        std::fs::read_dir("/dev/shm")
            .expect("shm")
            .flatten()
            .all(|e| !e.file_name().to_string_lossy().starts_with(&prefix))
    );
}

#[test]
fn a_frozen_agent_is_detected_and_the_run_does_not_hang() {
    let sb = Sandbox::new("freeze");
    let file = support::paper_variant(
        &sb,
        "freeze",
        "max_agents = 256",
        "max_agents = 256\nliveness_deadline_ms = 300",
    );
    let child = sb
        .command(&["run", file.to_str().expect("path"), "--format", "json"])
        .spawn()
        .expect("spawn");
    let launcher = child.id();
    let agent = support::wait_for_children(launcher, 1, |a| support::is_agent(a, 3))[0];
    std::thread::sleep(Duration::from_millis(100));
    // SAFETY: our grandchild, found by parent pid and arguments above.
    unsafe { libc::kill(agent as i32, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(800));
    // Continued after it was removed: it must not rejoin and must still exit at the end.
    unsafe { libc::kill(agent as i32, libc::SIGCONT) };
    let out = support::wait_with_timeout(child, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "completed");
    let f = &s["faults"][0];
    assert_eq!(f["agent_id"], 3);
    assert_eq!(f["cause"], "frozen");
    assert!(f["detection_ms"].as_f64().expect("latency") >= 300.0);
    assert_eq!(s["faults"].as_array().expect("faults").len(), 1);
    assert_clean(&sb, &s);
}
