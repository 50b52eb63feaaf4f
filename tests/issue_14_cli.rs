//! Issue 14: user traps of the command line, seen from outside, with the real binary.
//!
//! - An output path that cannot be written (`--summary-json`, `--plots`, `--json`, `--out`)
//!   was found only after the run, and the results were lost; now every command refuses it at
//!   once, exit 1, before anything starts.
//! - `--rt-cpus` naming a CPU the machine does not give this process only warned.
//! - Log lines carried ANSI colour into pipes and files, and Rust Debug text in their fields
//!   (`kind=Some(Kill)`).

mod support;

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};
use support::Sandbox;

/// Runs `args` in a process group of its own; `None` if still running after `limit` (then
/// the whole group is killed: `chaos`'s trials too).
fn run_within(sb: &Sandbox, args: &[&str], limit: Duration) -> Option<Output> {
    use std::os::unix::process::CommandExt;
    let mut child = sb
        .command(args)
        .process_group(0)
        .spawn()
        .expect("spawn vtolflock");
    let deadline = Instant::now() + limit;
    while child.try_wait().expect("try_wait").is_none() {
        if Instant::now() > deadline {
            // SAFETY: kill(2) on the group this test created; no memory is involved.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Some(child.wait_with_output().expect("output"))
}

/// Every output flag of every command, each given a path it cannot write, with work behind
/// it that would take minutes: each must fail within seconds, exit 1, naming the flag and the
/// path, with nothing on stdout and no run started.
#[test]
fn an_output_path_that_cannot_be_written_fails_before_anything_starts() {
    let sb = Sandbox::new("outputs");
    let a_file = sb.files.join("a-file");
    std::fs::write(&a_file, "x").expect("write");
    // 86 400 s at 1 kHz: hours as processes, minutes in-process.
    let long = sb.files.join("long.toml");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../common/src/scenario/paper.toml"
    ))
    .expect("paper.toml")
    .replacen("duration_s = 20.0", "duration_s = 86400.0", 1);
    std::fs::write(&long, text).expect("write");
    let long = long.to_str().expect("path");
    let dir = sb.files.to_str().expect("path");
    let under_file = a_file.join("sub");
    let under_file = under_file.to_str().expect("path");
    let a_file = a_file.to_str().expect("path");
    let cases: &[(&[&str], &str, &str)] = &[
        (
            &["run", long, "--summary-json", "/nonexistent/x.json"],
            "--summary-json",
            "/nonexistent/x.json",
        ),
        (&["run", long, "--summary-json", dir], "--summary-json", dir),
        (&["run", long, "--plots", a_file], "--plots", a_file),
        (&["sim", long, "--plots", under_file], "--plots", under_file),
        (
            &["sim", long, "--summary-json", "/nonexistent/x.json"],
            "--summary-json",
            "/nonexistent/x.json",
        ),
        (&["plot", long, "--out", a_file], "--out", a_file),
        (
            &[
                "bench",
                "lockstep",
                "--agents",
                "5",
                "--ticks",
                "50000000",
                "--repeat",
                "1",
                "--json",
                "/nonexistent/x.json",
            ],
            "--json",
            "/nonexistent/x.json",
        ),
        (
            &[
                "bench", "scale", "--agents", "1", "--ticks", "50000000", "--out", a_file,
            ],
            "--out",
            a_file,
        ),
        (
            &[
                "bench", "scale", "--agents", "1", "--ticks", "50000000", "--out", dir, "--json",
                dir,
            ],
            "--json",
            dir,
        ),
        (
            &[
                "bench",
                "latency",
                "--agents",
                "1",
                "--ticks",
                "50000000",
                "--json",
                "/nonexistent/x.json",
            ],
            "--json",
            "/nonexistent/x.json",
        ),
        (
            &[
                "chaos",
                long,
                "--trials",
                "1000",
                "--json",
                "/nonexistent/x.json",
            ],
            "--json",
            "/nonexistent/x.json",
        ),
    ];
    let mut wrong = Vec::new();
    for (args, flag, path) in cases {
        let started = Instant::now();
        let Some(out) = run_within(&sb, args, Duration::from_secs(15)) else {
            wrong.push(format!("{args:?}: still running after 15 s"));
            // What the killed launcher left, so that the next case starts clean.
            for e in std::fs::read_dir(&sb.base).expect("run base").flatten() {
                let _ = std::fs::remove_dir_all(e.path());
            }
            continue;
        };
        let stderr = String::from_utf8_lossy(&out.stderr);
        let named = format!("error: {flag} {path}: ");
        if out.status.code() != Some(1) || !stderr.contains(&named) || !out.stdout.is_empty() {
            wrong.push(format!(
                "{args:?}: exit {:?} after {:?}; stderr:\n{stderr}",
                out.status.code(),
                started.elapsed()
            ));
        }
        sb.assert_empty();
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert_eq!(
        std::fs::read(sb.files.join("a-file")).expect("read"),
        b"x",
        "the file in the way is left alone"
    );
    assert!(!Path::new("/nonexistent").exists());
}

/// A CPU outside the set this process may use is an error naming it and the set, before
/// any process starts (it was a warning, and the run went on unpinned).
#[test]
fn an_impossible_rt_cpu_list_is_an_error() {
    let sb = Sandbox::new("rtcpus");
    let allowed = allowed_cpus();
    let cpu = allowed.iter().max().map_or(0, |c| c + 1);
    let out = run_within(
        &sb,
        &["run", "--duration-s", "0.5", "--rt-cpus", &cpu.to_string()],
        Duration::from_secs(30),
    )
    .expect("ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    assert!(
        stderr.contains(&format!(
            "error: --rt-cpus {cpu}: CPU {cpu} is not available"
        )),
        "{stderr}"
    );
    assert!(out.stdout.is_empty(), "no run, no summary");
    sb.assert_empty();
}

/// The CPUs this test may run on (`Cpus_allowed_list` of /proc/self/status).
fn allowed_cpus() -> Vec<usize> {
    let status = std::fs::read_to_string("/proc/self/status").expect("status");
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .expect("Cpus_allowed_list")
        .trim();
    list.split(',')
        .flat_map(|item| {
            let (a, b) = item.split_once('-').unwrap_or((item, item));
            let (a, b): (usize, usize) = (a.parse().expect("cpu"), b.parse().expect("cpu"));
            a..=b
        })
        .collect()
}

/// stderr to a pipe: plain text, no ANSI escapes (a warning is logged to prove there is text).
#[test]
fn logs_to_a_pipe_carry_no_colour() {
    let sb = Sandbox::new("colour");
    let out = run_within(
        &sb,
        &["sim", "--duration-s", "0.05", "--rt-cpus", "0"],
        Duration::from_secs(30),
    )
    .expect("ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stderr:\n{stderr}");
    assert!(stderr.contains("WARN"), "a warning was logged: {stderr}");
    assert!(
        !stderr.contains("\x1b["),
        "ANSI escapes in a pipe: {stderr:?}"
    );
}

/// A scripted kill logs its kind and the world its cause as words, not Rust Debug text.
#[test]
fn log_fields_read_as_words_not_debug_text() {
    let sb = Sandbox::new("fields");
    let kill5 = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let mut cmd = sb.command(&["run", kill5, "--duration-s", "9", "--format", "json"]);
    cmd.env("RUST_LOG", "info");
    let child = cmd.spawn().expect("spawn");
    let out = support::wait_with_timeout(child, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "stderr:\n{stderr}");
    let fault = stderr
        .lines()
        .find(|l| l.contains("carrying out a scripted fault"))
        .unwrap_or_else(|| panic!("no fault line in:\n{stderr}"));
    assert!(fault.contains("kind=kill"), "{fault}");
    let lost = stderr
        .lines()
        .find(|l| l.contains("agent lost"))
        .unwrap_or_else(|| panic!("no removal line in:\n{stderr}"));
    assert!(lost.contains("cause=died"), "{lost}");
    for debug in ["Some(", "None", "Kill", "Died", " {"] {
        assert!(
            !fault.contains(debug) && !lost.contains(debug),
            "{debug:?} in:\n{fault}\n{lost}"
        );
    }
}
