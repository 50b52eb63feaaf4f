//! Issue 10: recording to MCAP, replay and verify, the live view, and `ps`, `echo`, `hz`.
//!
//! Each test runs the real binary in its own run base and checks that nothing of the run is
//! left behind: a recording is read back with the same reader `replay` uses, a tampered one
//! must fail `--verify` at the tampered tick, a world killed by SIGKILL must leave a file
//! that still reads, and the tools must see a live run without disturbing it.

mod support;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use support::{Sandbox, json};
use vtolflock_world::record::read::Recording;

fn scenario(name: &str) -> String {
    format!("{}/scenarios/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &Path) -> Recording {
    Recording::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Write, read back, verify: the hashes of `sim --record` are every tick's, the last is the
/// summary's final-state hash, and `replay --verify` re-runs them bit for bit. The same run
/// as processes records the same hashes and the same events.
#[test]
fn a_recording_round_trips_and_processes_record_what_the_simulator_does() {
    let sb = Sandbox::new("rec");
    let kill5 = scenario("paper-kill5.toml");
    let (sim_file, run_file) = (sb.files.join("sim.mcap"), sb.files.join("run.mcap"));
    let common = ["--duration-s", "10", "--format", "json", "--record"];
    let sim = json(
        &sb.run(
            &[
                &["sim", &kill5][..],
                &common,
                &[sim_file.to_str().expect("path")],
            ]
            .concat(),
            Duration::from_secs(120),
        ),
    );
    let run = json(
        &sb.run(
            &[
                &["run", &kill5][..],
                &common,
                &[run_file.to_str().expect("path")],
            ]
            .concat(),
            Duration::from_secs(180),
        ),
    );
    assert_eq!(sim["final_state_hash"], run["final_state_hash"]);

    let (s, r) = (read(&sim_file), read(&run_file));
    for rec in [&s, &r] {
        assert!(rec.finished && rec.cut.is_none(), "{:?}", rec.cut);
        let hashes = rec.hashes().expect("hashes");
        assert_eq!(hashes.len(), 10_001, "one per tick, 0 to 10000");
        assert!(hashes.iter().enumerate().all(|(i, h)| h.0 == i as u64));
        assert_eq!(
            format!("{:016x}", hashes[10_000].1),
            sim["final_state_hash"].as_str().expect("hash")
        );
        assert_eq!(rec.metadata["scenario"], "paper-kill5");
        assert!(rec.metadata["scenario_toml"].contains("paper-kill5"));
        let events = rec.json_on("/flock/faults").expect("events");
        assert_eq!(events.len(), 1, "{events:?}");
        assert_eq!(events[0]["Agent"]["agent_id"], 5);
        assert_eq!(events[0]["Agent"]["tick"], 8000);
        // View channels at 50 Hz of 1 kHz: every 20th tick.
        assert_eq!(rec.on("/flock/scene").count(), 501);
        let scene: serde_json::Value =
            serde_json::from_slice(&rec.on("/flock/scene").last().expect("scene").data)
                .expect("json");
        let entity = &scene["entities"][0];
        assert_eq!(entity["spheres"].as_array().map(Vec::len), Some(5 + 1));
        assert_eq!(
            entity["arrows"].as_array().map(Vec::len),
            Some(4),
            "agent 5 is lost"
        );
    }
    assert_eq!(s.metadata["runner"], "in-process");
    assert_eq!(r.metadata["runner"], "processes");
    assert_eq!(s.hashes().expect("sim"), r.hashes().expect("run"));
    assert_eq!(r.on("/latency").count(), 501);
    assert_eq!(
        s.on("/latency").count(),
        0,
        "in-process there are no hops to time"
    );

    let v = support::success_json(replay(&sb, &run_file, &["--verify", "--format", "json"]));
    assert_eq!(v["verify"]["hashes"], 10_001);
    assert!(v["verify"]["mismatch"].is_null());
    let info = json(&replay(&sb, &sim_file, &["info", "--format", "json"]));
    assert_eq!(info["info"]["scenario"], "paper-kill5");
    assert_eq!(info["info"]["complete"], true);
    assert_eq!(info["info"]["last_tick"], 10_000);
    assert_eq!(info["info"]["outcome"], "completed");
    let plots = sb.files.join("plots");
    let out = sb.run(
        &[
            "replay",
            run_file.to_str().expect("path"),
            "--plots",
            plots.to_str().expect("path"),
        ],
        Duration::from_secs(120),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::read_dir(&plots).expect("plots").count() >= 5);
    support::assert_clean(&sb, &run);
}

/// `vtolflock replay FILE ARGS...` in the sandbox.
fn replay(sb: &Sandbox, file: &Path, args: &[&str]) -> std::process::Output {
    let mut argv = vec!["replay", file.to_str().expect("path")];
    argv.extend_from_slice(args);
    sb.run(&argv, Duration::from_secs(120))
}

/// Copies `from` to `to`, changing the state hash of `tick`.
fn tamper(from: &Path, to: &Path, tick: u64) {
    let bytes = std::fs::read(from).expect("read");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(to).expect("create"),
    ))
    .expect("writer");
    for record in mcap::read::ChunkFlattener::new(&bytes).expect("reader") {
        match record.expect("record") {
            mcap::records::Record::Metadata(m) => w.write_metadata(&m).expect("metadata"),
            mcap::records::Record::Attachment { header, data, .. } => w
                .attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .expect("attachment"),
            _ => {}
        }
    }
    for m in mcap::MessageStream::new(&bytes).expect("messages") {
        let mut m = m.expect("message");
        if m.channel.topic == "/state_hash" {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            if v["tick"] == tick {
                v["hash"] = "0123456789abcdef".into();
                m.data = serde_json::to_vec(&v).expect("json").into();
            }
        }
        w.write(&m).expect("write");
    }
    w.finish().expect("finish");
}

#[test]
fn a_tampered_recording_fails_verify_at_the_tampered_tick() {
    let sb = Sandbox::new("tamper");
    let good = sb.files.join("good.mcap");
    let bad = sb.files.join("bad.mcap");
    let out = sb.run(
        &[
            "sim",
            "--duration-s",
            "3",
            "--record",
            good.to_str().expect("path"),
        ],
        Duration::from_secs(60),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    tamper(&good, &bad, 1234);
    let out = sb.run(
        &[
            "replay",
            bad.to_str().expect("path"),
            "--verify",
            "--format",
            "json",
        ],
        Duration::from_secs(60),
    );
    assert_eq!(out.status.code(), Some(1));
    let v = json(&out);
    assert_eq!(v["verify"]["mismatch"]["tick"], 1234, "{v}");
    assert_eq!(v["verify"]["mismatch"]["recorded"], "0123456789abcdef");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("first at tick 1234"), "{stderr}");
    // The untouched copy verifies (the tamper changed only that one hash).
    let out = sb.run(
        &["replay", good.to_str().expect("path"), "--verify"],
        Duration::from_secs(60),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("bit-identical"), "{text}");
    sb.assert_empty();
}

/// The world is SIGKILLed mid-run: its file has no summary section but reads up to its last
/// flushed second, and what it holds verifies.
#[test]
fn a_recording_cut_by_sigkill_of_the_world_still_reads_and_verifies() {
    let sb = Sandbox::new("cut");
    let file = sb.files.join("cut.mcap");
    let mut run = sb.start(&[
        "run",
        "--duration-s",
        "600",
        "--format",
        "json",
        "--record",
        file.to_str().expect("path"),
    ]);
    let world = support::wait_for_children(run.pid(), 1, |a| support::is_role(a, "world"))[0];
    run.wait_for(support::TICKING, Duration::from_secs(60));
    // Until a few simulated seconds are on disk (a chunk is flushed every second).
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(&file).map_or(0, |m| m.len()) < 100_000 {
        assert!(Instant::now() < deadline, "the recording does not grow");
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: the world is this test's grandchild, found by parent pid above.
    unsafe { libc::kill(world as i32, libc::SIGKILL) };
    let out = run.finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(1));
    let rec = read(&file);
    assert!(!rec.finished, "a killed writer wrote no summary section");
    let hashes = rec.hashes().expect("hashes");
    assert!(hashes.len() > 1000, "{} hashes", hashes.len());
    assert!(hashes.iter().enumerate().all(|(i, h)| h.0 == i as u64));
    let v = support::success_json(replay(&sb, &file, &["--verify", "--format", "json"]));
    assert_eq!(v["verify"]["hashes"], hashes.len());
    assert_eq!(v["info"], serde_json::Value::Null);
    let info = json(&replay(&sb, &file, &["info", "--format", "json"]));
    assert_eq!(info["info"]["complete"], false);
    sb.assert_empty();
}

fn http_get(url: &str, path: &str) -> String {
    let addr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();
    let mut conn = TcpStream::connect(&addr).expect("connect");
    conn.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    write!(conn, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n").expect("request");
    let mut body = String::new();
    conn.read_to_string(&mut body).expect("response");
    body
}

/// Frames of the view's stream, read over HTTP.
fn stream_frames(url: &str, n: usize) -> Vec<serde_json::Value> {
    let addr = url.trim_start_matches("http://").trim_end_matches('/');
    let mut conn = TcpStream::connect(addr).expect("connect");
    conn.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    write!(conn, "GET /events HTTP/1.1\r\nHost: {addr}\r\n\r\n").expect("request");
    let mut frames = Vec::new();
    let mut reader = BufReader::new(conn);
    let mut line = String::new();
    while frames.len() < n {
        line.clear();
        if reader.read_line(&mut line).expect("read") == 0 {
            break;
        }
        if let Some(data) = line.strip_prefix("data: ")
            && data.starts_with("{\"agents\"")
        {
            frames.push(serde_json::from_str(data).expect("frame json"));
        }
    }
    frames
}

fn view_url(stderr: &str) -> String {
    let at = stderr.find("live view at http://").expect("url logged");
    stderr[at + "live view at ".len()..]
        .split_whitespace()
        .next()
        .expect("url")
        .to_string()
}

/// `run --view`: the page, the scenario and the stream over HTTP; then, where Chromium is
/// installed, the page in a real headless browser, which must have drawn every agent.
#[test]
fn the_view_serves_its_page_and_stream_and_a_browser_draws_the_agents() {
    let sb = Sandbox::new("view");
    let mut run = sb.start(&[
        "run",
        &scenario("paper-kill5.toml"),
        "--duration-s",
        "3000",
        "--format",
        "json",
        "--view",
    ]);
    run.wait_for(support::TICKING, Duration::from_secs(60));
    run.wait_for("live view at", Duration::from_secs(10));
    let url = view_url(&run.stderr());
    let page = http_get(&url, "/");
    assert!(page.starts_with("HTTP/1.1 200"), "{page}");
    assert!(page.contains("<canvas id=\"map\"") && page.contains("EventSource"));
    assert!(!page.contains("src=\"http"), "no external assets");
    let statics = http_get(&url, "/scenario");
    let body = &statics[statics.find("\r\n\r\n").expect("body") + 4..];
    let s: serde_json::Value = serde_json::from_str(body).expect("scenario json");
    assert_eq!(s["ids"], serde_json::json!([1, 2, 3, 4, 5]));
    let started = Instant::now();
    let frames = stream_frames(&url, 30);
    let took = started.elapsed().as_secs_f64();
    assert_eq!(frames.len(), 30);
    // 25 frames a second: 30 take more than 1 s (and far less than 10).
    assert!(took > 0.9 && took < 10.0, "{took} s");
    let last = frames.last().expect("frame");
    assert_eq!(last["agents"].as_array().map(Vec::len), Some(5));
    assert!(
        frames
            .windows(2)
            .all(|w| w[1]["tick"].as_u64() >= w[0]["tick"].as_u64())
    );
    assert!(last["tick"].as_u64().expect("tick") > 0);

    match which("chromium").or_else(|| which("chromium-browser")) {
        None => eprintln!(
            "chromium is not installed: the page was checked over HTTP only (apt-get install chromium)"
        ),
        Some(chromium) => {
            let profile = sb.files.join("chromium");
            let dom = std::process::Command::new(chromium)
                .args([
                    "--headless",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-background-networking",
                    "--no-first-run",
                    &format!("--user-data-dir={}", profile.display()),
                    "--virtual-time-budget=2000",
                    "--dump-dom",
                    &format!("{url}?frames=40"),
                ])
                .output()
                .expect("chromium");
            let dom = String::from_utf8_lossy(&dom.stdout);
            assert!(dom.contains("id=\"agents-drawn\">5<"), "{dom}");
            assert!(dom.contains("(ticking)"), "{dom}");
        }
    }
    // SAFETY: the launcher is our child.
    unsafe { libc::kill(run.pid() as i32, libc::SIGINT) };
    let out = run.finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(130));
    support::assert_clean(&sb, &json(&out));
}

fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(name))
        .find(|p| p.is_file())
}

#[test]
fn ps_echo_and_hz_see_a_live_run() {
    let sb = Sandbox::new("ps");
    let mut run = sb.start(&["run", "--duration-s", "3000", "--format", "json"]);
    run.wait_for(support::TICKING, Duration::from_secs(60));
    let ps = json(&sb.run(&["ps", "--format", "json"], Duration::from_secs(30)));
    let rows = ps.as_array().expect("rows");
    assert_eq!(rows.len(), 1, "{ps}");
    let row = &rows[0];
    let id = row["run_id"].as_str().expect("run id").to_string();
    assert_eq!(row["scenario"], "paper");
    assert_eq!(row["agents"], 5);
    assert_eq!(row["agents_alive"], 5);
    assert_eq!(row["launcher_pid"], run.pid());
    assert!(row["tick"].as_u64().expect("tick") > 0, "{row}");
    assert!(
        row["real_time_factor"].as_f64().expect("rtf") > 0.0,
        "{row}"
    );
    let text = sb.run(&["ps"], Duration::from_secs(30));
    assert!(String::from_utf8_lossy(&text.stdout).contains(&id));

    let out = sb.run(
        &["echo", &id, "sense/3", "--count", "5"],
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), 5);
    assert!(lines.iter().all(|l| l["agent_id"] == 3));
    assert!(
        lines
            .windows(2)
            .all(|w| w[1]["tick"].as_u64() > w[0]["tick"].as_u64())
    );

    let out = sb.run(
        &[
            "hz",
            "latest",
            "command",
            "--count",
            "1",
            "--window-s",
            "0.5",
            "--format",
            "json",
        ],
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let hz: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).expect("json line");
    // Five agents' commands at thousands of ticks a second.
    assert!(hz["hz"].as_f64().expect("hz") > 500.0, "{hz}");

    let out = sb.run(&["echo", &id, "sense/9"], Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("topic \"sense/9\"") && err.contains("sense/1"),
        "{err}"
    );

    // The iceoryx2 config iox2 reads from the run directory.
    let cfg = sb.base.join(&id).join("config").join("iceoryx2.toml");
    let text = std::fs::read_to_string(&cfg).expect("iceoryx2.toml");
    assert!(text.contains(&format!("vtf_{id}_")), "{text}");

    // SAFETY: the launcher is our child.
    unsafe { libc::kill(run.pid() as i32, libc::SIGINT) };
    let out = run.finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(130));
    let summary = json(&out);
    assert_eq!(
        summary["samples"], "table",
        "echo read the default sample table"
    );
    support::assert_clean(&sb, &summary);
    let out = sb.run(&["ps", "--format", "json"], Duration::from_secs(30));
    assert_eq!(json(&out), serde_json::json!([]));
}

/// `echo` reads the sense records, terms and commands wherever the run sends them: the test
/// above reads them from the default sample table's rings (a reader of its own beside the
/// agents' and the world's), this one from iceoryx2 ports (`--samples ports`).
#[test]
fn echo_reads_a_ports_runs_samples_from_its_services() {
    let sb = Sandbox::new("echoports");
    let mut run = sb.start(&[
        "run",
        "--duration-s",
        "3000",
        "--samples",
        "ports",
        "--format",
        "json",
    ]);
    run.wait_for(support::TICKING, Duration::from_secs(60));
    let lines = |topic: &str, field: &str| -> Vec<serde_json::Value> {
        let out = sb.run(
            &["echo", "latest", topic, "--count", "4"],
            Duration::from_secs(30),
        );
        assert!(
            out.status.success(),
            "{topic}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("a JSON line"))
            .collect();
        assert_eq!(v.len(), 4, "{topic}: {v:?}");
        assert!(
            v.windows(2)
                .all(|w| w[1]["tick"].as_u64() > w[0]["tick"].as_u64()),
            "{topic}: ticks go up: {v:?}"
        );
        assert!(v.iter().all(|l| l[field] == 3), "{topic}: {v:?}");
        v
    };
    lines("sense/3", "agent_id");
    lines("neighbour/3", "sender_id");
    lines("command/3", "agent_id");
    // SAFETY: the launcher is our child.
    unsafe { libc::kill(run.pid() as i32, libc::SIGINT) };
    let out = run.finish(Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(130));
    let summary = json(&out);
    assert_eq!(summary["samples"], "ports");
    support::assert_clean(&sb, &summary);
}

/// `plan-bench` draws a bar on a terminal (a pty from `script`, with the logs quietened to
/// `warn`, which must not hide it) and the tables still print whole; piped, or with `--format
/// json`, it draws none.
#[test]
fn plan_bench_shows_a_bar_on_a_terminal_and_none_when_piped() {
    let sb = Sandbox::new("pb");
    let run_in = |args: &[&str]| {
        let child = sb
            .command(args)
            .current_dir(&sb.files)
            .spawn()
            .expect("spawn vtolflock");
        support::wait_with_timeout(child, Duration::from_secs(240))
    };
    let out = run_in(&["plan-bench", "--seeds", "1", "--out", "piped"]);
    assert!(out.status.success());
    let (o, e) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(o.contains("| astar | 1/1 |"), "{o}");
    assert!(
        !o.contains("planner runs") && !e.contains("planner runs"),
        "{e}"
    );
    let out = run_in(&[
        "plan-bench",
        "--seeds",
        "1",
        "--out",
        "json",
        "--format",
        "json",
    ]);
    assert!(out.status.success());
    assert!(!String::from_utf8_lossy(&out.stderr).contains("planner runs"));
    json(&out);

    let Some(script) = which("script") else {
        eprintln!("`script` (util-linux) is missing: the bar on a terminal is not checked");
        return;
    };
    let cmd = format!("{} plan-bench --seeds 1 --out tty", support::BIN);
    let child = std::process::Command::new(script)
        .args(["-qec", &cmd, "/dev/null"])
        .current_dir(&sb.files)
        .env("VTOLFLOCK_RUN_BASE", &sb.base)
        .env("RUST_LOG", "warn")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn script");
    let out = support::wait_with_timeout(child, Duration::from_secs(240));
    assert!(out.status.success(), "{out:?}");
    let tty = String::from_utf8_lossy(&out.stdout);
    assert!(tty.contains(" planner runs"), "{tty}");
    // Both tables, each row on a line of its own: the bar printed around them.
    for room in ["### room1:", "### room2:"] {
        assert!(tty.contains(room), "{tty}");
    }
    assert_eq!(
        tty.lines()
            .filter(|l| l.starts_with("| astar | 1/1 |"))
            .count(),
        2,
        "{tty}"
    );
    sb.assert_empty();
}
