//! The core issue's process tests: real world and agent processes over iceoryx2.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json, paper_variant};

const LONG: Duration = Duration::from_secs(180);

#[test]
fn paper_scenario_converges_in_separate_processes_and_matches_the_simulator() {
    let sb = Sandbox::new("paper");
    let out = sb.run(&["run", "--format", "json"], LONG);
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let first = json(&out);
    assert_eq!(first["outcome"], "completed");
    assert_eq!(first["runner"], "processes");
    assert_eq!(first["ticks"], 20_000);
    let at20 = first["formation_error_at"]["20"]
        .as_f64()
        .expect("error at 20 s");
    support::assert_near(
        "formation error at 20 s",
        at20,
        support::PAPER_FORMATION_AT_20_S,
        support::LOCKSTEP_MARGIN,
    );
    support::assert_near(
        "centroid error at 20 s",
        first["centroid_error_final"].as_f64().expect("centroid"),
        support::PAPER_CENTROID_AT_20_S,
        support::LOCKSTEP_MARGIN,
    );
    // The transient too (SPEC: 4.761 s at 1 kHz with the tick-average sampling).
    let t05 = first["time_to_formation"]["0.05"].as_f64().expect("0.05 m");
    assert!((t05 - 4.761).abs() < 2e-3, "below 0.05 m from {t05} s");
    // In lockstep every tick ran on exactly the neighbours' k−1 messages.
    support::assert_no_counters(&first);
    // Every hop's latency is there, finite and ordered.
    for hop in ["sense", "neighbour", "command", "tick"] {
        let h = &first["latency"][hop];
        let v = |k: &str| {
            h[k].as_f64()
                .unwrap_or_else(|| panic!("latency.{hop}.{k}: {h}"))
        };
        assert!(h["count"].as_u64().expect("count") >= 20_000, "{hop}: {h}");
        assert!(
            v("p50_us") > 0.0 && v("p50_us") <= v("p90_us") && v("p90_us") <= v("p99_us"),
            "{hop}: {h}"
        );
        assert!(
            v("p99_us") <= v("p999_us") && v("p999_us") <= v("max_us") && v("max_us").is_finite(),
            "{hop}: {h}"
        );
    }

    // Distinct processes: five agents, a world, none of them this test.
    let mut pids: Vec<u64> = first["agent_pids"]
        .as_array()
        .expect("pids")
        .iter()
        .map(|p| p.as_u64().expect("pid"))
        .collect();
    assert_eq!(pids.len(), 5);
    pids.push(first["world_pid"].as_u64().expect("world pid"));
    pids.push(u64::from(std::process::id()));
    let n = pids.len();
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(pids.len(), n, "pids are not distinct: {pids:?}");
    assert_clean(&sb, &first);

    // A rerun is bit-identical, and so is the in-process simulator.
    let again = json(&sb.run(&["run", "--format", "json"], LONG));
    assert_eq!(again["final_state_hash"], first["final_state_hash"]);
    assert_eq!(again["final_states"], first["final_states"]);
    assert_clean(&sb, &again);
    let sim = json(&sb.run(&["sim", "--format", "json"], LONG));
    assert_eq!(sim["runner"], "in-process");
    assert_eq!(sim["final_state_hash"], first["final_state_hash"]);
    assert_eq!(sim["final_states"], first["final_states"]);
}

/// `run --verify` runs `vtolflock sim` beside the processes and compares the final states bit
/// for bit: equal on the paper scenario; a run whose agents drop a NaN from their neighbours
/// at tick 1000 (so tick 1001 runs on older values, which the simulator never does) differs,
/// and the exit status says so.
#[test]
fn run_verify_compares_with_the_simulator_and_fails_on_a_difference() {
    let sb = Sandbox::new("verify");
    let out = sb.run(
        &["run", "--verify", "--duration-s", "5", "--format", "json"],
        LONG,
    );
    let s = support::success_json(out);
    assert_eq!(s["verify"]["matches"], true, "{}", s["verify"]);
    assert_eq!(s["verify"]["sim_final_state_hash"], s["final_state_hash"]);
    assert_clean(&sb, &s);

    let out = sb.run(
        &[
            "run",
            "--verify",
            "--duration-s",
            "5",
            "--format",
            "json",
            "--agent-arg=--test-nan-at-tick",
            "--agent-arg=1000",
        ],
        LONG,
    );
    assert_eq!(
        out.status.code(),
        Some(4),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["verify"]["matches"], false, "{}", s["verify"]);
    assert_ne!(s["verify"]["sim_final_state_hash"], s["final_state_hash"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--verify: the processes ended with"),
        "{stderr}"
    );
    assert_clean(&sb, &s);
    assert!(
        !sb.run(&["run", "--verify", "--mode", "realtime"], LONG)
            .status
            .success(),
        "real time cannot be verified"
    );
}

#[test]
fn paper_attitude_gains_are_reported_as_diverged_not_hung() {
    let sb = Sandbox::new("diverge");
    let file = paper_variant(
        &sb,
        "paper-gains",
        "attitude_gain = [2.0, 2.0]",
        "attitude_gain = [0.5, 0.5]",
    );
    let summary = sb.files.join("summary.json");
    let out = sb.run(
        &[
            "run",
            file.to_str().expect("path"),
            "--format",
            "json",
            "--summary-json",
            summary.to_str().expect("path"),
        ],
        LONG,
    );
    assert_eq!(
        out.status.code(),
        Some(3),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("diverged at t = "), "{stderr}");
    let s = json(&out);
    assert_eq!(s["outcome"], "diverged");
    let at = s["diverged_at_s"].as_f64().expect("diverged_at_s");
    assert!(at > 0.5 && at < 10.0, "diverged at {at} s");
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&summary).expect("summary file")).expect("json");
    assert_eq!(written, s);
    assert_clean(&sb, &s);
}

#[test]
fn interrupt_stops_every_process_and_cleans_up() {
    let sb = Sandbox::new("sigint");
    let child = sb
        .command(&["run", "--format", "json", "--duration-s", "600"])
        .spawn()
        .expect("spawn");
    let pid = child.id() as i32;
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: the pid of our own child, not yet reaped.
    unsafe { libc::kill(pid, libc::SIGINT) };
    let out = support::wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(
        out.status.code(),
        Some(130),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "interrupted");
    assert!(s["ticks"].as_u64().expect("ticks") > 0);
    assert_clean(&sb, &s);
}

#[test]
fn an_agent_killed_from_outside_is_removed_and_the_run_goes_on() {
    let sb = Sandbox::new("kill");
    let child = sb
        .command(&["run", "--duration-s", "8", "--format", "json"])
        .spawn()
        .expect("spawn");
    let launcher = child.id();
    let agent = support::wait_for_children(launcher, 1, |a| support::is_role(a, "agent"))[0];
    // Once it ticks: killed before its Ready, it would leave the world waiting for it
    // (seen on a loaded machine with a fixed 150 ms sleep).
    support::wait_until_ticking(agent, 300);
    // SAFETY: a process this test's child spawned; checked by parent pid above.
    unsafe { libc::kill(agent as i32, libc::SIGKILL) };
    let out = support::wait_with_timeout(child, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "completed");
    let faults = s["faults"].as_array().expect("faults");
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert_eq!(
        faults[0]["survivors"].as_array().expect("survivors").len(),
        4
    );
    assert!(faults[0]["detection_ms"].as_f64().expect("latency") < 1000.0);
    assert!(
        s["agent_pids"]
            .as_array()
            .expect("pids")
            .iter()
            .any(|p| p.as_u64() == Some(u64::from(agent)))
    );
    assert_clean(&sb, &s);
}
