//! `vtolflock bench lockstep` as a real process, small (N = 2, short runs): the hand-off
//! floors, both bare skeletons and the framework row are there and tick, the table has its
//! shape, and no peer, skeleton agent or namespace is left afterwards, also after Ctrl-C.
//! No timing assertions: the figures depend on the machine.

mod support;

use std::time::{Duration, Instant};
use support::{Sandbox, json};

fn positive(what: &str, v: &serde_json::Value) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: not a number: {v}"));
    assert!(x.is_finite() && x > 0.0, "{what}: {x}");
    x
}

/// Processes still running with an argument naming a run of `pid` (`--run-id p<pid>t…`):
/// peers left behind would have been re-parented, so `children_of` would miss them.
fn processes_of_runs_of(pid: u32) -> Vec<(u32, Vec<String>)> {
    let tag = format!("p{pid}t");
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let args = support::cmdline(p);
        if args.iter().any(|a| a.starts_with(&tag)) && support::is_our_process(p) {
            out.push((p, args));
        }
    }
    out
}

fn shm_files_of(pid: u32) -> Vec<String> {
    let prefix = format!("vtf_p{pid}t");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix) || n.starts_with(&format!("sem.{prefix}")))
                .collect()
        })
        .unwrap_or_default()
}

fn assert_nothing_left(sb: &Sandbox, pid: u32) {
    sb.assert_empty();
    assert!(
        shm_files_of(pid).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files_of(pid)
    );
    let procs = processes_of_runs_of(pid);
    assert!(procs.is_empty(), "processes left: {procs:?}");
}

/// Runs `vtolflock bench BENCH ARGS --format json` to success: its pid and document.
fn bench_json(sb: &Sandbox, bench: &str, args: &[&str]) -> (u32, serde_json::Value) {
    let mut all = vec!["bench", bench];
    all.extend_from_slice(args);
    all.extend(["--format", "json"]);
    let child = sb
        .command(&all)
        // The phases on stderr: a run that hangs says where.
        .env("RUST_LOG", "info")
        .spawn()
        .expect("spawn");
    let pid = child.id();
    let out = support::wait_with_timeout(child, Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "stderr:\n{stderr}");
    (pid, json(&out))
}

/// The processes cannot use more CPU time than the CPUs have in the tick's wall (a little
/// slack: each process's account starts at its own first timed tick, and the world's holds
/// the stop broadcast after the last).
fn at_most_one_busy(busy: &serde_json::Value) {
    let b = positive("CPU busy", busy);
    assert!(b <= 1.25, "busy {b}");
}

/// Each of the two runs of `--repeat 2` is there, and the median lies between them.
fn within_runs(median: f64, runs: &serde_json::Value) {
    let runs: Vec<f64> = runs
        .as_array()
        .unwrap_or_else(|| panic!("no runs: {runs}"))
        .iter()
        .map(|v| positive("a run's ticks/s", v))
        .collect();
    assert_eq!(runs.len(), 2, "{runs:?}");
    let (lo, hi) = (runs[0].min(runs[1]), runs[0].max(runs[1]));
    assert!(
        lo * (1.0 - 1e-9) <= median && median <= hi * (1.0 + 1e-9),
        "{median} outside {runs:?}"
    );
}

#[test]
fn bench_lockstep_prints_floors_and_framework_and_leaves_nothing() {
    let sb = Sandbox::new("benchlock");
    let out_json = sb.files.join("lockstep.json");
    let (pid, doc) = bench_json(
        &sb,
        "lockstep",
        &[
            "--agents",
            "2",
            "--ticks",
            "300",
            "--repeat",
            "2",
            "--handoff-samples",
            "300",
            "--handoff-warmup",
            "30",
            "--json",
            out_json.to_str().expect("utf8 path"),
        ],
    );
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&out_json).expect("--json file")).expect("JSON");
    assert_eq!(file, doc);

    assert!(doc["machine"]["cpus"].as_u64().unwrap_or(0) >= 1, "{doc}");
    // How idle CPUs wait, read from this machine: a driver's name or its absence.
    let idle = doc["machine"]["cpu_idle"].as_str().unwrap_or("");
    assert!(
        idle.starts_with("cpuidle ") || idle == "no cpuidle driver",
        "{doc}"
    );
    assert_eq!(doc["load_1min"].as_array().map(Vec::len), Some(2));
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let placements: &[&str] = if cpus > 1 {
        &["same-cpu", "across-cpus"]
    } else {
        &["same-cpu"]
    };
    let handoff = doc["handoff"].as_array().expect("handoff rows");
    assert_eq!(handoff.len(), 2 * placements.len(), "{doc}");
    for mechanism in ["futex", "pipe"] {
        for placement in placements {
            let h = handoff
                .iter()
                .find(|h| h["mechanism"] == mechanism && h["placement"] == *placement)
                .unwrap_or_else(|| panic!("no {mechanism} {placement} hand-off in {doc}"));
            assert_eq!(h["one_way"]["count"], 600, "{h}");
            let p50 = positive("p50", &h["one_way"]["p50_us"]);
            assert!(p50 <= positive("p99", &h["one_way"]["p99_us"]), "{h}");
        }
    }

    // Five skeletons per wait among the rows (N = 2: `ipc` polls 50 µs, `ipc-futex`
    // blocks), each waiting as the rows it is compared with: datagram and futex broadcast,
    // futex woken in the framework's chains and in its gangs, and the gangs over a table.
    let skeletons = doc["skeletons"].as_array().expect("skeleton rows");
    assert_eq!(skeletons.len(), 10, "{doc}");
    for spin in [0, 50] {
        for (transport, wake) in [
            ("ipc", "broadcast"),
            ("ipc-futex", "broadcast"),
            ("ipc-futex", "chain"),
            ("ipc-futex", "gang"),
            ("ipc-futex", "gang_table"),
        ] {
            let s = skeletons
                .iter()
                .find(|s| s["transport"] == transport && s["wake"] == wake && s["spin_us"] == spin)
                .unwrap_or_else(|| {
                    panic!("no {transport} {wake} skeleton with spin {spin} in {doc}")
                });
            assert_eq!(s["agents"], 2);
            // At least 500 ticks, whatever --ticks asks.
            assert!(s["ticks"].as_u64().unwrap_or(0) >= 500, "{s}");
            let rate = positive("skeleton ticks/s", &s["ticks_per_s"]);
            within_runs(rate, &s["ticks_per_s_runs"]);
            positive("skeleton wall", &s["loop_wall_s"]);
            positive("skeleton world CPU", &s["world_cpu_us"]);
            positive("skeleton agent CPU", &s["agent_cpu_us"]);
            at_most_one_busy(&s["cpu_busy"]);
        }
    }

    // By default a framework row per transport, each run on the transport it names.
    let rows = doc["rows"].as_array().expect("framework rows");
    assert_eq!(rows.len(), 2, "{doc}");
    for (r, transport) in rows.iter().zip(["ipc", "ipc-futex"]) {
        assert_eq!(r["agents"], 2);
        assert_eq!(r["transport"], transport);
        assert_eq!(r["transport_used"], transport);
        for k in [
            "ticks_per_s",
            "tick_wall_us",
            "vs_datagram_skeleton",
            "vs_futex_skeleton",
            "vs_chain_skeleton",
            "vs_gang_skeleton",
            "tick_cost_per_agent_handoffs",
            "tick_cost_per_agent_pipe_handoffs",
            "world_cpu_us",
            "agent_cpu_us",
            "agent_max_cpu_us",
        ] {
            positive(k, &r[k]);
        }
        at_most_one_busy(&r["cpu_busy"]);
        within_runs(
            r["ticks_per_s"].as_f64().expect("ticks/s"),
            &r["ticks_per_s_runs"],
        );
        // A ratio is the median of the two rounds' ratios (the upper one, as the bench's
        // median of an even count), not the ratio of the medians.
        for (key, transport, wake) in [
            ("vs_datagram_skeleton", "ipc", "broadcast"),
            ("vs_futex_skeleton", "ipc-futex", "broadcast"),
            ("vs_chain_skeleton", "ipc-futex", "chain"),
            ("vs_gang_skeleton", "ipc-futex", "gang"),
        ] {
            let s = skeletons
                .iter()
                .find(|s| {
                    s["transport"] == transport && s["wake"] == wake && s["spin_us"] == r["spin_us"]
                })
                .unwrap_or_else(|| panic!("no {transport} {wake} skeleton for {r}"));
            let runs = |v: &serde_json::Value| -> Vec<f64> {
                v.as_array()
                    .expect("runs")
                    .iter()
                    .map(|x| x.as_f64().expect("ticks/s"))
                    .collect()
            };
            let (fw, sk) = (runs(&r["ticks_per_s_runs"]), runs(&s["ticks_per_s_runs"]));
            let paired = (fw[0] / sk[0]).max(fw[1] / sk[1]);
            let got = r[key].as_f64().expect("ratio");
            assert!(
                (got - paired).abs() <= 1e-9 * paired,
                "{key} = {got}, the rounds' ratios give {paired}: {r} against {s}"
            );
        }
        assert!(
            r["agent_max_cpu_us"].as_f64() >= r["agent_cpu_us"].as_f64(),
            "{r}"
        );
        // One thread cannot use more CPU than the tick's wall time (the world's CPU time
        // also holds the stop broadcast after the last tick: a little slack).
        let wall = r["tick_wall_us"].as_f64().expect("wall");
        assert!(
            r["world_cpu_us"].as_f64().expect("cpu") <= 1.2 * wall,
            "{r}"
        );
    }
    assert_nothing_left(&sb, pid);

    // Text mode: the floors above one table, a row per transport asked for, equal cells.
    let text_child = sb
        .command(&[
            "bench",
            "lockstep",
            "--agents",
            "2",
            "--ticks",
            "300",
            "--repeat",
            "2",
            "--handoff-samples",
            "50",
            "--handoff-warmup",
            "5",
            "--transport",
            "both",
        ])
        .env("RUST_LOG", "info")
        .spawn()
        .expect("spawn");
    let text_pid = text_child.id();
    let text = support::wait_with_timeout(text_child, Duration::from_secs(180));
    assert!(
        text.status.success(),
        "{}",
        String::from_utf8_lossy(&text.stderr)
    );
    let table = String::from_utf8_lossy(&text.stdout).to_string();
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("hand-off floor"))
            .count(),
        2 * placements.len(),
        "{table}"
    );
    // Three tables: speed, CPU time per tick (a header and a row per transport each), and
    // each run's figures (a row per framework row and per skeleton, two runs each).
    let (speed, rest) = table
        .split_once("CPU time per tick")
        .unwrap_or_else(|| panic!("no CPU table: {table}"));
    let (cpu, runs) = rest
        .split_once("Each run's ticks/s")
        .unwrap_or_else(|| panic!("no table of runs: {table}"));
    let runs: Vec<&str> = runs.lines().filter(|l| l.starts_with("| ")).collect();
    assert_eq!(runs.len(), 1 + 2 + 10, "{table}");
    for row in &runs[1..] {
        let last = row.trim_end_matches('|').rsplit('|').next().unwrap_or("");
        let figures: Vec<&str> = last.split(',').map(str::trim).collect();
        assert!(
            figures.len() == 2
                && figures
                    .iter()
                    .all(|f| f.parse::<f64>().is_ok_and(|v| v > 0.0)),
            "two runs' ticks/s in {row:?}: {table}"
        );
    }
    for t in [speed, cpu] {
        let rows: Vec<&str> = t.lines().filter(|l| l.starts_with("| ")).collect();
        assert_eq!(rows.len(), 1 + 2, "{table}");
        let cells = rows[0].matches('|').count();
        assert!(
            rows.iter().all(|r| r.matches('|').count() == cells),
            "{table}"
        );
        assert!(rows.iter().any(|r| r.contains("| ipc-futex")), "{table}");
    }
    assert_nothing_left(&sb, text_pid);
}

/// Ctrl-C in the middle of a skeleton: the bench stops, its agents are gone and so is the
/// namespace.
#[test]
fn an_interrupted_bench_leaves_nothing() {
    let sb = Sandbox::new("benchint");
    let mut child = sb
        .command(&[
            "bench",
            "lockstep",
            "--agents",
            "4",
            "--ticks",
            "100000000",
            "--repeat",
            "1",
            "--handoff-samples",
            "10",
            "--handoff-warmup",
            "1",
            "--floors-only",
        ])
        .spawn()
        .expect("spawn");
    let pid = child.id();
    // Wait until the first skeleton's agents are up and ticking.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let agents = support::children_of(pid)
            .into_iter()
            .filter(|&c| support::cmdline(c).iter().any(|a| a == "skeleton-agent"))
            .count();
        if agents == 4 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the skeleton's agents did not start"
        );
        assert!(
            child.try_wait().expect("try_wait").is_none(),
            "bench ended early"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: the pid of our own unreaped child.
    unsafe { libc::kill(pid as i32, libc::SIGINT) };
    let out = support::wait_with_timeout(child, Duration::from_secs(30));
    assert!(
        !out.status.success(),
        "an interrupted bench reported success"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_nothing_left(&sb, pid);
}

/// The chain, gang and gang table skeletons at a size where a chain has members after its head and a
/// group more than one member (N = 20: one chain or group per CPU, or one of 20): every
/// tick completes. (A chain member that answered a sample its predecessor had not yet
/// handed on woke the world early, and the tick never ended; a gang's world that lost an
/// arrival would sleep until the watchdog killed the run.)
#[test]
fn the_chain_and_gang_skeletons_hand_every_tick_to_every_member() {
    let sb = Sandbox::new("benchchain");
    let (pid, doc) = bench_json(
        &sb,
        "lockstep",
        &[
            "--agents",
            "20",
            "--ticks",
            "600",
            "--repeat",
            "1",
            "--handoff-samples",
            "10",
            "--handoff-warmup",
            "1",
            "--transport",
            "ipc-futex",
            "--floors-only",
        ],
    );
    for wake in ["chain", "gang", "gang_table"] {
        let s = doc["skeletons"]
            .as_array()
            .expect("skeleton rows")
            .iter()
            .find(|s| s["wake"] == wake)
            .unwrap_or_else(|| panic!("no {wake} skeleton in {doc}"));
        assert_eq!(s["agents"], 20, "{s}");
        assert_eq!(s["transport"], "ipc-futex", "{s}");
        assert_eq!(s["ticks"], 600, "{s}");
        positive("skeleton ticks/s", &s["ticks_per_s"]);
        positive("skeleton agent CPU", &s["agent_cpu_us"]);
    }
    assert_nothing_left(&sb, pid);
}

/// `--wake gang` beside the default `--transport both`: a gang sleeps on a futex word, so
/// the bench runs its `ipc-futex` row, pinned, and none on datagrams. How many groups a
/// flock this small gets (one, or one per CPU up to N) turns on the launcher's measurement of
/// this machine's cross-CPU wake-up (`WakePlan::small_flock_chains`, tested in
/// `common/src/wake.rs`), so the test checks the range only.
#[test]
fn a_gang_row_runs_on_futex_words_only() {
    let sb = Sandbox::new("benchgang");
    let (pid, doc) = bench_json(
        &sb,
        "lockstep",
        &[
            "--agents",
            "2",
            "--wake",
            "gang",
            "--ticks",
            "300",
            "--repeat",
            "1",
            "--handoff-samples",
            "10",
            "--handoff-warmup",
            "1",
        ],
    );
    let rows = doc["rows"].as_array().expect("framework rows");
    assert_eq!(rows.len(), 1, "{doc}");
    let r = &rows[0];
    assert_eq!(r["transport"], "ipc-futex", "{r}");
    assert_eq!(r["transport_used"], "ipc-futex", "{r}");
    assert_eq!(r["wake"], "gang", "{r}");
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let groups = r["chains"].as_u64().expect("a group count") as usize;
    assert!((1..=cpus.min(2)).contains(&groups), "{r}");
    assert_eq!(r["pinned"], true, "{r}");
    positive("gang ticks/s", &r["ticks_per_s"]);
    assert_nothing_left(&sb, pid);
}

/// `bench exchange`: the three chain skeletons of each N (no terms, pub/sub, blackboard)
/// tick through their run, checking every neighbour's tick k−1 terms, beside the floor; no
/// process or namespace is left.
#[test]
fn bench_exchange_runs_the_three_exchanges_and_leaves_nothing() {
    let sb = Sandbox::new("benchexch");
    let (pid, doc) = bench_json(
        &sb,
        "exchange",
        &[
            "--agents",
            "5",
            "--ticks",
            "600",
            "--repeat",
            "1",
            "--handoff-samples",
            "50",
            "--handoff-warmup",
            "5",
        ],
    );
    positive("hand-off p50", &doc["handoff"]["p50_us"]);
    let rows = doc["rows"].as_array().expect("rows");
    let exchanges: Vec<&str> = rows.iter().filter_map(|r| r["exchange"].as_str()).collect();
    assert_eq!(exchanges, ["none", "pubsub", "blackboard"], "{doc}");
    for r in rows {
        assert_eq!(r["agents"], 5, "{r}");
        assert_eq!(r["ticks"], 600, "{r}");
        for k in [
            "ticks_per_s",
            "vs_no_terms",
            "tick_cost_per_agent_handoffs",
            "world_cpu_us",
            "agent_cpu_us",
        ] {
            positive(k, &r[k]);
        }
    }
    assert_nothing_left(&sb, pid);
}
