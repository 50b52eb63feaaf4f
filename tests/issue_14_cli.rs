//! Issue 14: user traps of the command line, seen from outside, with the real binary.
//!
//! - `--rt-cpus` naming a CPU the machine does not give this process only warned.

mod support;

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

