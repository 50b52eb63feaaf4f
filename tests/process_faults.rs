//! Faults with real processes and real signals: agents killed, frozen, continued and
//! restarted (scripted and by the restart policy), lossy and late links, hostile payloads
//! and a killed world. After each, nothing is left behind.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

#[test]
fn agent_5_killed_at_8_s_leaves_four_in_formation() {
    let sb = Sandbox::new("kill5");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let s = support::success_json(sb.run(
        &["run", scenario, "--format", "json"],
        Duration::from_secs(180),
    ));
    assert_eq!(s["outcome"], "completed");
    let at20 = s["formation_error_at"]["20"]
        .as_f64()
        .expect("error at 20 s");
    // The four survivors, as `vtolflock sim` gives them (bit-identical, checked below).
    support::assert_near(
        "survivors' formation error at 20 s",
        at20,
        1.199e-7,
        support::LOCKSTEP_MARGIN,
    );
    support::assert_near(
        "survivors' centroid error at 20 s",
        s["centroid_error_final"].as_f64().expect("centroid"),
        5.351e-4,
        support::LOCKSTEP_MARGIN,
    );
    assert_eq!(s["counters"]["stale_neighbour_ticks"], 0);
    // The rings are sized for lockstep: a flock that only loses an agent loses no record.
    assert_eq!(s["counters"]["samples_lost"], 0, "{s}");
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

/// Issue 14: a killed world used to leave stdout empty even with `--format json`. The
/// launcher now prints what it knows: outcome failed, the cause, the ticks reached, the pids.
#[test]
fn a_killed_world_makes_every_agent_exit_leaves_nothing_and_still_gets_a_summary() {
    let sb = Sandbox::new("world");
    let mut run = sb.start(&["run", "--duration-s", "600", "--format", "json"]);
    let launcher = run.pid();
    let world = support::wait_for_children(launcher, 1, |a| support::is_role(a, "world"))[0];
    let agents = support::wait_for_children(launcher, 5, |a| support::is_role(a, "agent"));
    let mut procs = support::process_ids(&agents);
    procs.extend(support::process_ids(&[world, launcher]));
    run.wait_for(support::TICKING, Duration::from_secs(60));
    // Some ticks in, so that the summary has progress to report.
    std::thread::sleep(Duration::from_millis(400));
    // SAFETY: the world is this test's grandchild, found by parent pid above.
    unsafe { libc::kill(world as i32, libc::SIGKILL) };
    let killed = std::time::Instant::now();
    // Every agent notices within its watchdog (20 ms) plus scheduling; allow a generous bound.
    while agents.iter().any(|&a| support::is_our_process(a)) {
        assert!(
            killed.elapsed() < Duration::from_secs(5),
            "agents still running after the world died"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = run.finish(Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let s = json(&out);
    assert_eq!(s["outcome"], "failed");
    let failure = s["failure"].as_str().expect("failure");
    assert!(
        failure.contains(&format!("the world (pid {world}) was killed by SIGKILL"))
            && failure.contains("left no report"),
        "{failure}"
    );
    sb.assert_empty();
    support::assert_gone(&procs);
    let prefix = format!("vtf_p{launcher}t");
    assert!(
        std::fs::read_dir("/dev/shm")
            .expect("shm")
            .flatten()
            .all(|e| !e.file_name().to_string_lossy().starts_with(&prefix))
    );
    assert!(stderr.contains(&format!("error: {failure}")), "{stderr}");
    assert!(s["ticks"].as_u64().expect("ticks") > 0, "{s}");
    assert_eq!(s["world_pid"], world);
    let mut pids: Vec<u64> = agents.iter().map(|&p| u64::from(p)).collect();
    pids.sort_unstable();
    let mut reported: Vec<u64> = s["agent_pids"]
        .as_array()
        .expect("pids")
        .iter()
        .map(|p| p.as_u64().expect("pid"))
        .collect();
    reported.sort_unstable();
    assert_eq!(reported, pids);
    assert_clean(&sb, &s);
}

/// Formation error at 60 s of the paper scenario started on its slots
/// (`support::paper_in_formation`), rejoin or not.
const IN_FORMATION_AT_60_S: f64 = 1.911e-7;

/// Starts a 60 s run of `file` and sends `signal` to agent `id` once the run is ticking;
/// returns the launcher and the agent's pid.
fn signal_agent_once_ticking(
    sb: &Sandbox,
    file: &std::path::Path,
    id: u32,
    signal: i32,
) -> (std::process::Child, u32) {
    let child = sb
        .command(&[
            "run",
            file.to_str().expect("path"),
            "--duration-s",
            "60",
            "--format",
            "json",
        ])
        .spawn()
        .expect("spawn");
    let agent = support::wait_for_children(child.id(), 1, |a| support::is_agent(a, id))[0];
    support::wait_until_ticking(agent, 3000);
    // SAFETY: our grandchild, found by parent pid and arguments above.
    unsafe { libc::kill(agent as i32, signal) };
    (child, agent)
}

#[test]
fn a_frozen_agent_is_detected_and_rejoins_when_continued() {
    let sb = Sandbox::new("freeze");
    let file = support::paper_in_formation(
        &sb,
        "freeze",
        "max_agents = 256",
        "max_agents = 256\nliveness_deadline_ms = 300",
    );
    let (child, agent) = signal_agent_once_ticking(&sb, &file, 3, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(600));
    // Continued after it was removed: it reads the world's notice and asks to rejoin.
    unsafe { libc::kill(agent as i32, libc::SIGCONT) };
    let s = support::success_json(support::wait_with_timeout(child, Duration::from_secs(60)));
    assert_eq!(s["outcome"], "completed");
    let faults = s["faults"].as_array().expect("faults");
    assert_eq!(
        support::causes(&s["faults"]),
        ["frozen", "rejoined"],
        "{faults:?}"
    );
    assert!(faults.iter().all(|f| f["agent_id"] == 3));
    assert!(faults[0]["detection_ms"].as_f64().expect("latency") >= 300.0);
    assert_eq!(faults[1]["survivors"], serde_json::json!([1, 2, 3, 4, 5]));
    assert_eq!(s["counters"]["rejoin_requests"], 1);
    // Whenever the rejoin lands (wall time), the flock is back on the law's steady state at
    // 60 s (the same run in `vtolflock sim`, rejoins scripted anywhere in 1-20 s: 1.911e-7 m).
    let end = s["formation_error_final"].as_f64().expect("error");
    support::assert_near(
        "formation after the rejoin",
        end,
        IN_FORMATION_AT_60_S,
        0.05,
    );
    assert_eq!(s["counters"]["stale_neighbour_ticks"], 0);
    assert_clean(&sb, &s);
}

/// deploy/scenarios/paper-chaos.toml: a scripted restart, a stop and continue, a lossy link
/// and a late link. Everyone is back in formation at the end, and the run is the simulator's
/// bit for bit: on the default sample table here, over iceoryx2 ports below.
#[test]
fn scripted_restart_stop_drop_and_delay_rejoin_and_match_the_simulator() {
    chaos_run_matches_the_simulator("script", &[], "table");
}

/// The same chaos run with its sense records, terms and commands over iceoryx2 ports
/// (`--samples ports`) instead of the default sample table: the restart, the stop, the lossy
/// and the late link happen as on the table, and the run is the simulator's bit for bit.
#[test]
fn iceoryx2_ports_carry_the_chaos_run_bit_for_bit() {
    chaos_run_matches_the_simulator("portschaos", &["--samples", "ports"], "ports");
}

/// paper-chaos.toml run with `extra` arguments, whose samples must go over `samples`.
fn chaos_run_matches_the_simulator(name: &str, extra: &[&str], samples: &str) {
    let sb = Sandbox::new(name);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-chaos.toml");
    let mut args = vec!["run", path, "--format", "json"];
    args.extend_from_slice(extra);
    let s = support::success_json(sb.run(&args, Duration::from_secs(120)));
    assert_eq!(s["samples"], samples, "{s}");
    let at = |id, cause: &str, tick| (id, cause.to_string(), tick);
    assert_eq!(
        support::fault_events(&s),
        [
            at(3, "restarted", 4000),
            at(3, "rejoined", 4500),
            at(2, "frozen", 6000),
            at(2, "rejoined", 7000)
        ]
    );
    assert_eq!(s["restarts"][0]["reason"], "scripted");
    let c = &s["counters"];
    assert!(c["link_dropped"].as_u64().expect("dropped") > 0, "{c}");
    assert!(c["link_delayed"].as_u64().expect("delayed") > 0, "{c}");
    let at20 = s["formation_error_at"]["20"].as_f64().expect("error");
    support::assert_near(
        "formation at 20 s",
        at20,
        9.438e-8,
        support::LOCKSTEP_MARGIN,
    );
    assert_eq!(c["stale_neighbour_ticks"], 0, "{c}");
    // Agent 2's readers sat still for a second of its neighbours' terms: the table counts
    // what the rings lapped it by; iceoryx2 drops a port's overflow uncounted.
    let lost = c["samples_lost"].as_u64().expect("samples lost");
    match samples {
        "table" => assert!(lost > 0, "{c}"),
        _ => assert_eq!(lost, 0, "{c}"),
    }
    assert_clean(&sb, &s);
    let sim = json(&sb.run(&["sim", path, "--format", "json"], Duration::from_secs(60)));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
    assert_eq!(sim["counters"]["link_dropped"], c["link_dropped"]);
    assert_eq!(sim["counters"]["link_delayed"], c["link_delayed"]);
}

#[test]
fn the_restart_policy_brings_a_killed_agent_back() {
    let sb = Sandbox::new("policy");
    let file = support::paper_in_formation(
        &sb,
        "policy",
        "max_agents = 256",
        "max_agents = 256\n\n[supervisor]\nrestart = \"on-failure\"\nbackoff_initial_ms = 50\n",
    );
    let (child, agent) = signal_agent_once_ticking(&sb, &file, 2, libc::SIGKILL);
    let s = support::success_json(support::wait_with_timeout(child, Duration::from_secs(60)));
    let r = &s["restarts"][0];
    assert_eq!(r["role"], "agent 2");
    assert_eq!(r["reason"], "policy");
    assert_eq!(r["old_pid"], agent);
    assert_eq!(support::causes(&s["faults"]), ["died", "rejoined"], "{s}");
    let end = s["formation_error_final"].as_f64().expect("error");
    support::assert_near(
        "formation after the restart",
        end,
        IN_FORMATION_AT_60_S,
        0.05,
    );
    assert_eq!(s["counters"]["stale_neighbour_ticks"], 0);
    assert_clean(&sb, &s);
}

#[test]
fn a_nan_from_every_neighbour_is_dropped_and_never_integrated() {
    let sb = Sandbox::new("nan");
    // Every agent publishes a NaN at tick 3000: each of its neighbours must drop it.
    let s = support::success_json(sb.run(
        &[
            "run",
            "--format",
            "json",
            "--agent-arg=--test-nan-at-tick",
            "--agent-arg=3000",
        ],
        Duration::from_secs(120),
    ));
    // The paper graph has 6 edges: 12 directed messages carry the NaN.
    assert_eq!(s["counters"]["dropped_non_finite"], 12);
    assert_eq!(s["counters"]["stale_neighbour_ticks"], 5, "one per agent");
    assert_eq!(s["outcome"], "completed");
    for st in s["final_states"].as_array().expect("states") {
        for k in ["x", "y", "theta", "vx", "vy", "omega"] {
            assert!(st[k].as_f64().is_some_and(f64::is_finite), "{st}");
        }
    }
    // One tick on older values at t = 3.001 s: the law's figures hardly move.
    let at20 = s["formation_error_at"]["20"].as_f64().expect("error");
    support::assert_near(
        "formation at 20 s",
        at20,
        support::PAPER_FORMATION_AT_20_S,
        support::LOCKSTEP_MARGIN,
    );
    assert_clean(&sb, &s);
}

/// In lockstep every neighbour publishes tick k−1 before the world steps, so a message that
/// never comes is a protocol error: the run stops, loudly, instead of running on older values
/// (agent/src/core.rs). Every agent stays silent towards its neighbours at tick 3000.
#[test]
fn a_lost_neighbour_message_in_lockstep_stops_the_run_loudly() {
    let sb = Sandbox::new("silent");
    let child = sb
        .command(&[
            "run",
            "--format",
            "json",
            "--agent-arg=--test-silent-at-tick",
            "--agent-arg=3000",
        ])
        .spawn()
        .expect("spawn");
    let launcher = child.id();
    let roles = support::wait_for_children(launcher, 6, |a| {
        support::is_role(a, "agent") || support::is_role(a, "world")
    });
    let procs = support::process_ids(&roles);
    let out = support::wait_with_timeout(child, Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr
            .contains("tick 3001: lockstep protocol error: no message of tick 3000 from neighbour")
            && stderr.contains("newest seen: tick 2999"),
        "{stderr}"
    );
    // The world ends on the agents' protocol error without a report; the launcher says so.
    let s = json(&out);
    assert_eq!(s["outcome"], "failed", "{s}");
    sb.assert_empty();
    support::assert_gone(&procs);
}

/// A world stuck outside its loop (it neither ticks, nor sends status, nor hears SIGTERM)
/// would keep the launcher waiting for ever: after the silence limit (shortened here from
/// 60 s) the launcher kills it, and the summary names why. Nothing of the run is left.
#[test]
fn a_world_that_hangs_is_killed_after_its_silence_and_the_summary_says_so() {
    let sb = Sandbox::new("whang");
    let out = sb.run(
        &[
            "run",
            "--duration-s",
            "2",
            "--format",
            "json",
            "--world-arg=--test-hang-at-tick",
            "--world-arg=300",
            "--world-silence-ms",
            "1500",
        ],
        Duration::from_secs(60),
    );
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "failed", "{s}");
    // 1.5 s once the world has reported; a world so starved that it never reported at all
    // gets a second more per agent (6.5 s here) and is killed with that figure instead.
    let cause = s["failure"].as_str().unwrap_or_default();
    assert!(
        (cause.contains("sent no status for 1.5 s") || cause.contains("sent no status for 6.5 s"))
            && cause.contains("killed as hung"),
        "{s}"
    );
    assert_clean(&sb, &s);
}

/// A run that outlives its test's timeout fails the test, and the run, killed, leaves nothing
/// in `/dev/shm` (it cannot clean up after itself; the test support does).
#[test]
fn a_run_killed_at_its_tests_timeout_leaves_no_shared_memory() {
    let sb = Sandbox::new("tkill");
    let child = sb
        .command(&[
            "run",
            "--duration-s",
            "30",
            "--world-arg=--test-hang-at-tick",
            "--world-arg=50",
        ])
        .spawn()
        .expect("spawn");
    let prefix = format!("vtf_p{}t", child.id());
    let of_run = || support::shm_files_starting(&prefix);
    // Until the run has shared memory to leave.
    let started = std::time::Instant::now();
    while of_run().is_empty() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the run made no shared memory"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let timed_out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        support::wait_with_timeout(child, Duration::from_secs(3))
    }));
    assert!(timed_out.is_err(), "the hung run ended by itself");
    let left = of_run();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

/// A scripted world kill at 5 s: every agent stops, and the summary (issue 14) says what
/// happened: the faults carried out up to the world's death, not the one planned after it.
#[test]
fn a_scripted_world_kill_stops_every_agent_and_says_so() {
    let sb = Sandbox::new("wkill");
    let file = support::paper_variant(&sb, "wkill", "max_agents = 256", "max_agents = 256");
    let mut text = std::fs::read_to_string(&file).expect("read");
    text.push_str(
        "\n[[faults]]\nat_s = 2.0\nkind = \"kill\"\ntarget = \"agent:4\"\n\
         \n[[faults]]\nat_s = 5.0\nkind = \"kill\"\ntarget = \"world\"\n\
         \n[[faults]]\nat_s = 6.0\nkind = \"kill\"\ntarget = \"agent:2\"\n",
    );
    std::fs::write(&file, text).expect("write");
    let mut run = sb.start(&["run", file.to_str().expect("path"), "--format", "json"]);
    let launcher = run.pid();
    let started = support::wait_for_children(launcher, 6, |a| {
        support::is_role(a, "agent") || support::is_role(a, "world")
    });
    let procs = support::process_ids(&started);
    run.wait_for(support::TICKING, Duration::from_secs(60));
    let out = run.finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("killed by the scripted fault at t = 5.000 s")
            && stderr.contains("is gone"),
        "{stderr}"
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "failed");
    assert_eq!(s["ticks"], 5000);
    let injected: Vec<(String, String, u64)> = s["injected_faults"]
        .as_array()
        .expect("injected")
        .iter()
        .map(|f| {
            (
                f["kind"].as_str().expect("kind").to_string(),
                f["target"].as_str().expect("target").to_string(),
                f["tick"].as_u64().expect("tick"),
            )
        })
        .collect();
    assert_eq!(
        injected,
        [
            ("kill".into(), "agent:4".into(), 2000),
            ("kill".into(), "world".into(), 5000)
        ]
    );
    // The world logged agent 4's loss before it died.
    assert_eq!(support::fault_events(&s), [(4, "died".to_string(), 2000)]);
    assert_eq!(s["faults"][0]["survivors"], serde_json::json!([1, 2, 3, 5]));
    sb.assert_empty();
    support::assert_gone(&procs);
}

/// Twenty agents woken by per-CPU chains: a kill, a restart and a freeze inside a chain are
/// routed around (the world wakes whoever is next in line, the agents skip members out of the
/// flock), and the run is still the simulator's bit for bit.
#[test]
fn faults_inside_wake_up_chains_are_routed_around() {
    let sb = Sandbox::new("chain");
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/swarm-20.toml");
    let text = std::fs::read_to_string(root).expect("read").replace(
        "duration_s = 10.0",
        "duration_s = 8.0\nliveness_deadline_ms = 300",
    );
    let file = sb.files.join("chain.toml");
    std::fs::write(
        &file,
        format!(
            "{text}\n[transport]\nwake = \"chain\"\n\
             [[faults]]\nat_s = 1.0\nkind = \"kill\"\ntarget = \"agent:7\"\n\
             [[faults]]\nat_s = 2.0\nkind = \"restart\"\ntarget = \"agent:12\"\nduration_s = 0.5\n\
             [[faults]]\nat_s = 3.0\nkind = \"stop\"\ntarget = \"agent:1\"\nduration_s = 1.0\n"
        ),
    )
    .expect("write");
    let path = file.to_str().expect("path");
    let s =
        support::success_json(sb.run(&["run", path, "--format", "json"], Duration::from_secs(120)));
    let events: Vec<(u64, String)> = support::fault_events(&s)
        .into_iter()
        .map(|(id, cause, _)| (id, cause))
        .collect();
    let at = |id, cause: &str| (id, cause.to_string());
    assert_eq!(
        events,
        [
            at(7, "died"),
            at(12, "restarted"),
            at(12, "rejoined"),
            at(1, "frozen"),
            at(1, "rejoined")
        ],
        "only the frozen agent is frozen, not the ones waiting behind it in its chain"
    );
    assert_eq!(s["counters"]["stale_neighbour_ticks"], 0);
    assert_clean(&sb, &s);
    let sim = json(&sb.run(&["sim", path, "--format", "json"], Duration::from_secs(60)));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
}
