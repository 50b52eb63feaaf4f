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
    // CPU per tick: every process used some, the busiest agent at least the mean, and a
    // single thread no more than the wall time of a tick (plus the stop broadcast after it).
    let cpu = |k: &str| {
        first["cpu"][k]
            .as_f64()
            .unwrap_or_else(|| panic!("cpu.{k}: {}", first["cpu"]))
    };
    let wall_us = first["tick_loop_wall_s"].as_f64().expect("wall") * 1e6 / 20_000.0;
    assert!(cpu("world_us_per_tick") > 0.0 && cpu("agent_us_per_tick") > 0.0);
    assert!(cpu("agent_max_us_per_tick") >= cpu("agent_us_per_tick"));
    for k in ["world_us_per_tick", "agent_max_us_per_tick"] {
        assert!(
            cpu(k) <= 1.05 * wall_us,
            "{k}: {} µs of a {wall_us} µs tick",
            cpu(k)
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
    assert!(
        sim["cpu"].is_null(),
        "no processes, no per-process CPU: {}",
        sim["cpu"]
    );
    assert_eq!(sim["final_state_hash"], first["final_state_hash"]);
    assert_eq!(sim["final_states"], first["final_states"]);
}

/// Issue 9: the futex-word transport changes the wake-ups, never a number. The paper run
/// with agent 5 killed at 8 s (a fault, a removal, the survivors' graph) ends bit-identical
/// on `ipc-futex`, on `ipc` and in the simulator, and leaves nothing behind either way.
#[test]
fn both_transports_give_the_simulators_hash_faults_included() {
    let sb = Sandbox::new("transports");
    let kill5 = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let args = |t: &'static str| {
        [
            "run",
            kill5,
            "--duration-s",
            "10",
            "--transport",
            t,
            "--format",
            "json",
        ]
    };
    let futex = support::success_json(sb.run(&args("ipc-futex"), LONG));
    let datagram = support::success_json(sb.run(&args("ipc"), LONG));
    let sim = json(&sb.run(
        &["sim", kill5, "--duration-s", "10", "--format", "json"],
        LONG,
    ));
    assert_eq!(futex["transport"], "ipc-futex");
    assert_eq!(datagram["transport"], "ipc");
    assert_eq!(futex["samples"], "table", "the default on one host");
    assert_eq!(datagram["samples"], "table");
    assert_eq!(sim["transport"], serde_json::Value::Null);
    for s in [&futex, &datagram] {
        assert_eq!(
            s["final_state_hash"], sim["final_state_hash"],
            "{}",
            s["transport"]
        );
        assert_eq!(s["final_states"], sim["final_states"], "{}", s["transport"]);
        let faults = s["faults"].as_array().expect("faults");
        assert_eq!(faults.len(), 1, "{}", s["faults"]);
        assert_eq!(faults[0]["agent_id"], 5);
        assert_clean(&sb, s);
    }
}

/// Issue 9: where the sense records, terms and commands go changes where the bytes go,
/// never a number. The test above runs on the default, the sample table (rings in one
/// shared-memory file of the run); here the same run over iceoryx2 ports (`--samples
/// ports`, what a run across hosts uses) ends bit-identical to the simulator on futex gangs
/// and on datagram chains, says where its samples went, and leaves nothing behind.
#[test]
fn iceoryx2_ports_give_the_simulators_hash_on_both_transports() {
    let sb = Sandbox::new("ports");
    let kill5 = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let sim = json(&sb.run(
        &["sim", kill5, "--duration-s", "10", "--format", "json"],
        LONG,
    ));
    assert_eq!(sim["samples"], serde_json::Value::Null, "no IPC in-process");
    for transport in ["ipc-futex", "ipc"] {
        let s = support::success_json(sb.run(
            &[
                "run",
                kill5,
                "--duration-s",
                "10",
                "--transport",
                transport,
                "--samples",
                "ports",
                "--format",
                "json",
            ],
            LONG,
        ));
        assert_eq!(s["samples"], "ports", "{s}");
        assert_eq!(s["transport"], transport);
        assert_eq!(
            s["final_state_hash"], sim["final_state_hash"],
            "{transport}"
        );
        assert_eq!(s["final_states"], sim["final_states"], "{transport}");
        let faults = s["faults"].as_array().expect("faults");
        assert_eq!(faults.len(), 1, "{}", s["faults"]);
        assert_eq!(faults[0]["agent_id"], 5);
        assert_clean(&sb, &s);
    }
}

/// Issue 9: gang wake-ups (each CPU's agents on one futex word, the last answer waking the
/// world) change who wakes whom, never a number. The paper run with agent 5 killed at 8 s
/// (two groups on a 2-CPU machine: agents 1–3 and 4–5, one of them dying) ends bit-identical
/// to the simulator and leaves nothing behind; over datagrams the same file is refused with
/// the reason. The two groups are asked for: left to choose, a flock this small takes one
/// group on a machine whose cross-CPU wake-up is dear.
#[test]
fn gang_wake_ups_give_the_simulators_hash_faults_included() {
    let sb = Sandbox::new("gang");
    let kill5 = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let text = std::fs::read_to_string(kill5).expect("paper-kill5.toml");
    let file = sb.files.join("gang.toml");
    std::fs::write(
        &file,
        format!("{text}\n[transport]\nwake = \"gang\"\nchains = 2\n"),
    )
    .expect("write");
    let file = file.to_str().expect("utf-8 path");
    let gang = support::success_json(sb.run(
        &["run", file, "--duration-s", "10", "--format", "json"],
        LONG,
    ));
    let sim = json(&sb.run(
        &["sim", kill5, "--duration-s", "10", "--format", "json"],
        LONG,
    ));
    assert_eq!(gang["wake"], "gang");
    assert_eq!(gang["transport"], "ipc-futex");
    assert_eq!(gang["final_state_hash"], sim["final_state_hash"]);
    assert_eq!(gang["final_states"], sim["final_states"]);
    let faults = gang["faults"].as_array().expect("faults");
    assert_eq!(faults.len(), 1, "{}", gang["faults"]);
    assert_eq!(faults[0]["agent_id"], 5);
    support::assert_no_counters(&gang);
    assert_clean(&sb, &gang);

    let out = sb.run(
        &["run", file, "--transport", "ipc", "--duration-s", "1"],
        LONG,
    );
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--transport ipc") && stderr.contains("gang"),
        "{stderr}"
    );
    sb.assert_empty();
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
    let mut run = sb.start(&["run", "--format", "json", "--duration-s", "600"]);
    // Once ticking, however loaded the machine: an interrupt during start-up is another case.
    run.wait_for(support::TICKING, Duration::from_secs(60));
    // SAFETY: the pid of our own child, not yet reaped.
    unsafe { libc::kill(run.pid() as i32, libc::SIGINT) };
    let out = run.finish(Duration::from_secs(30));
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

/// Issue 14: the kill must land once the world is ticking (the launcher says so), not a
/// guessed 150 ms after the agent appears, which on a loaded machine is still start-up.
#[test]
fn an_agent_killed_once_the_run_is_ticking_is_removed_and_the_run_goes_on() {
    let sb = Sandbox::new("kill");
    let mut run = sb.start(&["run", "--duration-s", "8", "--format", "json"]);
    let agent = support::wait_for_children(run.pid(), 1, |a| support::is_agent(a, 3))[0];
    run.wait_for(support::TICKING, Duration::from_secs(60));
    // SAFETY: a process this test's child spawned; checked by parent pid above.
    unsafe { libc::kill(agent as i32, libc::SIGKILL) };
    let s = support::success_json(run.finish(Duration::from_secs(60)));
    assert_eq!(s["outcome"], "completed");
    let faults = s["faults"].as_array().expect("faults");
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert_eq!(faults[0]["agent_id"], 3);
    assert_eq!(faults[0]["cause"], "died");
    assert_eq!(faults[0]["survivors"], serde_json::json!([1, 2, 4, 5]));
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

/// Issue 14: an agent that died before it reported ready used to hang the run for the world's
/// 60 s ready timeout. Every agent here waits 4 s before it reports ready, so the kill lands
/// in start-up whatever the machine's load.
#[test]
fn an_agent_killed_before_it_is_ready_fails_the_run_at_once_naming_it_and_its_signal() {
    let sb = Sandbox::new("killstart");
    let mut run = sb.start(&[
        "run",
        "--duration-s",
        "5",
        "--format",
        "json",
        "--agent-arg=--test-startup-delay-ms=4000",
    ]);
    let launcher = run.pid();
    let agent = support::wait_for_children(launcher, 1, |a| support::is_agent(a, 2))[0];
    let all = support::wait_for_children(launcher, 6, |a| {
        support::is_role(a, "agent") || support::is_role(a, "world")
    });
    // SAFETY: a process this test's child spawned; checked by parent pid above.
    unsafe { libc::kill(agent as i32, libc::SIGKILL) };
    // Reported at once: the launcher reaps its children every 5 ms.
    run.wait_for("during start-up", Duration::from_secs(5));
    let out = run.finish(Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    let s = json(&out);
    assert_eq!(s["outcome"], "failed");
    let failure = s["failure"].as_str().expect("a failure");
    assert!(
        failure.contains(&format!("agent 2 (pid {agent})")) && failure.contains("SIGKILL"),
        "{failure}"
    );
    assert!(stderr.contains(&format!("error: {failure}")), "{stderr}");
    assert_eq!(s["ticks"], 0);
    assert!(s["final_state_hash"].is_null());
    for pid in all {
        assert!(
            !support::is_our_process(pid),
            "process {pid} is still running"
        );
    }
    assert!(support::shm_leftovers(s["run_id"].as_str().expect("id")).is_empty());
    sb.assert_empty();
}

/// With `[supervisor] restart = "on-failure"` the same death is a restart, and the run starts
/// with the replacement.
#[test]
fn with_a_restart_policy_an_agent_killed_before_it_is_ready_is_started_again() {
    let sb = Sandbox::new("restartstart");
    let file = support::paper_variant(
        &sb,
        "restart",
        "max_agents = 256",
        "max_agents = 256\n\n[supervisor]\nrestart = \"on-failure\"\nbackoff_initial_ms = 50\n",
    );
    let run = sb.start(&[
        "run",
        file.to_str().expect("path"),
        "--duration-s",
        "2",
        "--format",
        "json",
        "--agent-arg=--test-startup-delay-ms=2000",
    ]);
    let agent = support::wait_for_children(run.pid(), 1, |a| support::is_agent(a, 2))[0];
    // SAFETY: a process this test's child spawned; checked by parent pid above.
    unsafe { libc::kill(agent as i32, libc::SIGKILL) };
    let s = support::success_json(run.finish(Duration::from_secs(60)));
    assert_eq!(s["outcome"], "completed");
    let restarts = s["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    assert_eq!(restarts[0]["role"], "agent 2");
    assert_eq!(restarts[0]["old_pid"], agent);
    assert_eq!(restarts[0]["reason"], "policy");
    // It never flew before it was replaced: nothing was lost in flight.
    assert_eq!(s["faults"], serde_json::json!([]));
    assert_eq!(s["ticks"], 2000);
    assert_clean(&sb, &s);
}

/// Issue 14: iceoryx2 made the run's node counter in /dev/shm world-writable (0666). Every
/// file of a live run, in /dev/shm and in the run directory, is this user's alone.
#[test]
fn every_file_of_a_live_run_is_private_to_its_user() {
    use std::os::unix::fs::PermissionsExt;
    let sb = Sandbox::new("modes");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-realtime.toml");
    let mut run = sb.start(&["run", scenario, "--duration-s", "3", "--format", "json"]);
    run.wait_for(support::TICKING, Duration::from_secs(60));
    let dirs: Vec<_> = std::fs::read_dir(&sb.base)
        .expect("base")
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    let run_id = dirs[0]
        .file_name()
        .expect("name")
        .to_string_lossy()
        .to_string();
    let mode = |p: &std::path::Path| {
        std::fs::symlink_metadata(p)
            .map(|m| m.permissions().mode() & 0o777)
            .unwrap_or(0)
    };
    let shm = support::shm_leftovers(&run_id);
    assert!(shm.len() > 10, "a live run has its segments: {shm:?}");
    let mut open: Vec<String> = shm
        .iter()
        .filter(|p| mode(p) & 0o077 != 0)
        .map(|p| format!("{:o} {}", mode(p), p.display()))
        .collect();
    assert_eq!(mode(&dirs[0]), 0o700, "the run directory");
    // Inside the 0700 run directory nothing may be open to other users either.
    let mut stack = vec![dirs[0].clone()];
    let mut files = 0;
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            files += 1;
            if mode(&p) & 0o007 != 0 {
                open.push(format!("{:o} {}", mode(&p), p.display()));
            }
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
    assert!(files > 10, "the run directory holds iceoryx2's files");
    assert!(open.is_empty(), "files open to others: {open:#?}");
    let s = support::success_json(run.finish(Duration::from_secs(60)));
    assert_clean(&sb, &s);
}
