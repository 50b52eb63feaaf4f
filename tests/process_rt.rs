//! `run --rt`: the world and agents really run on SCHED_FIFO at the requested priority and on
//! the requested CPUs (read from the kernel while they run, not from a log), the real-time
//! run still keeps its formation; and where the system refuses real-time scheduling there
//! is exactly one warning and the run goes on.

mod support;

use std::os::unix::process::CommandExt;
use std::time::Duration;
use support::{Sandbox, assert_clean, is_role, json, wait_for_children, wait_with_timeout};

/// Whether this test process may use SCHED_FIFO (found out on a scratch thread).
fn fifo_permitted() -> bool {
    std::thread::spawn(|| {
        let param = libc::sched_param { sched_priority: 1 };
        // SAFETY: pid 0 is this scratch thread, which ends right after.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

/// (SCHED_* policy, priority) of `pid`.
type Policy = (i32, i32);

fn policy_of(pid: u32) -> Option<Policy> {
    // SAFETY: reads another process's scheduling settings into a struct we own.
    unsafe {
        let policy = libc::sched_getscheduler(pid as i32);
        let mut param = libc::sched_param { sched_priority: 0 };
        (policy >= 0 && libc::sched_getparam(pid as i32, &mut param) == 0)
            .then_some((policy, param.sched_priority))
    }
}

fn affinity_of(pid: u32) -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is valid; the kernel fills it for `pid`.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(pid as i32, std::mem::size_of::<libc::cpu_set_t>(), &mut set)
            != 0
        {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

fn warnings(stderr: &[u8]) -> Vec<String> {
    String::from_utf8_lossy(stderr)
        .lines()
        .filter(|l| l.contains("WARN"))
        .map(str::to_string)
        .collect()
}

/// The two real-time runs of this file, one at a time: the other run's processes on the same
/// two CPUs would be load the formation check below does not allow for.
static ONE_RUN_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn rt_children_run_sched_fifo_on_their_cpus_and_keep_the_formation() {
    let _alone = ONE_RUN_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let sb = Sandbox::new("rt");
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    // The last CPU: a set that differs from the default affinity on any multi-CPU machine.
    let cpu = (cpus - 1).to_string();
    let child = sb
        .command(&[
            "run",
            "--mode",
            "realtime",
            "--duration-s",
            "8",
            "--rt",
            "--rt-priority",
            "12",
            "--rt-cpus",
            &cpu,
            "--format",
            "json",
        ])
        .spawn()
        .expect("spawn");
    let launcher = child.id();
    let roles = wait_for_children(launcher, 6, |a| is_role(a, "world") || is_role(a, "agent"));
    // The roles apply --rt first thing; give them a moment past their start.
    std::thread::sleep(Duration::from_millis(1500));
    let permitted = fifo_permitted();
    let seen: Vec<_> = roles
        .iter()
        .map(|&p| (p, policy_of(p), affinity_of(p)))
        .collect();
    let out = wait_with_timeout(child, Duration::from_secs(90));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "stderr:\n{stderr}");
    for (pid, policy, affinity) in &seen {
        if permitted {
            assert_eq!(
                *policy,
                Some((libc::SCHED_FIFO, 12)),
                "pid {pid}; stderr:\n{stderr}"
            );
        } else {
            assert_eq!(policy.map(|p| p.0), Some(libc::SCHED_OTHER), "pid {pid}");
        }
        assert_eq!(affinity, &vec![cpus - 1], "pid {pid}");
    }
    // The launcher itself stays on the normal scheduler and keeps all CPUs.
    let s = json(&out);
    assert_eq!(s["mode"], "realtime");
    assert_eq!(s["outcome"], "completed");
    // Lockstep: 7.2e-5 m at 8 s (below 1e-3 m from 6.73 s). Real time holds late commands,
    // so the figure depends on scheduling: a bound for the formation, not for the digits.
    let end = s["formation_error_final"].as_f64().expect("error at 8 s");
    assert!(end < 5e-3, "formation error at 8 s: {end}");
    let miss = s["realtime"]["miss_rate"].as_f64().expect("miss rate");
    assert!(miss < 0.05, "{}", s["realtime"]);
    if permitted {
        assert!(warnings(&out.stderr).is_empty(), "stderr:\n{stderr}");
    }
    assert_clean(&sb, &s);
}

/// Without CAP_SYS_NICE and with RLIMIT_RTPRIO 0 (what a normal user has), SCHED_FIFO is
/// refused: one warning from the launcher, none from the six children, and the run completes.
#[test]
fn a_refused_rt_is_one_warning_and_the_run_goes_on() {
    let setpriv = ["/usr/bin/setpriv", "/bin/setpriv"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists());
    let sb = Sandbox::new("rtno");
    let args = ["run", "--rt", "--duration-s", "2", "--format", "json"];
    let mut cmd = sb.command(&args);
    if fifo_permitted() {
        let Some(setpriv) = setpriv else {
            eprintln!("skipped: FIFO is permitted here and setpriv is missing to drop it");
            return;
        };
        // setpriv drops CAP_SYS_NICE, then runs vtolflock with the sandbox's settings.
        cmd = std::process::Command::new(setpriv);
        cmd.args([
            "--inh-caps=-sys_nice",
            "--bounding-set=-sys_nice",
            support::BIN,
        ])
        .args(args)
        .env("VTOLFLOCK_RUN_BASE", &sb.base)
        .env("RUST_LOG", "warn")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    }
    // SAFETY: setrlimit in the child before exec only lowers its own limit.
    unsafe {
        cmd.pre_exec(|| {
            let zero = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            libc::setrlimit(libc::RLIMIT_RTPRIO, &zero);
            Ok(())
        });
    }
    let out = wait_with_timeout(cmd.spawn().expect("spawn"), Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "stderr:\n{stderr}");
    let w = warnings(&out.stderr);
    assert_eq!(
        w.len(),
        1,
        "exactly one warning expected; stderr:\n{stderr}"
    );
    assert!(
        w[0].contains("SCHED_FIFO priority 10 refused")
            && w[0].contains("CAP_SYS_NICE")
            && w[0].contains("normal scheduler"),
        "{}",
        w[0]
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "completed");
    assert_clean(&sb, &s);
}
