//! Real-time scheduling of the role processes (`vtolflock run --rt`): SCHED_FIFO at one
//! priority, and a set of CPUs.
//!
//! **One priority for every role.** Every busy loop of the transport hands the CPU on with
//! `sched_yield` (`services::spin_then_wait`: agents and the world up to 50 µs, and on the
//! datagram kind the real-time world's command collection up to 0.8·dt of every tick), and
//! under SCHED_FIFO a yield reaches only
//! tasks of the *same* priority. A world above its agents would therefore starve every agent
//! on its CPU for its whole collection poll (the commands it waits for could not be computed);
//! agents above the world would hold the world's tick start back for their spins. At one
//! priority every yield works, and all roles together stay above every normal (CFS) task,
//! which is what `--rt` is for. Nothing can starve for good: every spin is bounded, and the
//! kernel keeps part of each CPU for normal tasks (`sched_rt_runtime_us`, 95 % by default), so
//! the launcher (left on normal scheduling) still reaps and supervises.
//!
//! **CPU set.** [`apply`] restricts the process to the requested CPUs first; the wake plan's
//! per-chain pinning (`wake::pin_to_cpu`) then picks its CPU by index inside that set.

use std::io;

/// Default SCHED_FIFO priority: above every normal task, below the kernel's own real-time
/// threads (threaded IRQs run at 50, watchdog and migration threads at 99).
pub const DEFAULT_PRIORITY: i32 = 10;

/// Largest CPU number a `cpu_set_t` holds.
const CPU_SET_CAPACITY: usize = libc::CPU_SETSIZE as usize;

/// What a role process asks of the scheduler.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtRequest {
    /// SCHED_FIFO priority (1–99); `None`: keep the normal scheduler.
    pub fifo_priority: Option<i32>,
    /// CPUs the process may run on (sorted, unique); `None`: leave the affinity alone.
    pub cpus: Option<Vec<usize>>,
}

/// Why a part of an [`RtRequest`] did not take. The caller warns and goes on without it.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// The priority is outside what SCHED_FIFO accepts.
    #[error("SCHED_FIFO priority {priority} is not inside {min}..={max}")]
    PriorityRange { priority: i32, min: i32, max: i32 },
    /// The kernel refused SCHED_FIFO (EPERM without CAP_SYS_NICE or enough RLIMIT_RTPRIO).
    #[error(
        "SCHED_FIFO priority {priority} refused: {source}{}",
        permission_hint(.source, *.priority, *.rtprio_limit)
    )]
    Scheduler {
        priority: i32,
        source: io::Error,
        /// The soft RLIMIT_RTPRIO when refused (`None`: unlimited or unreadable).
        rtprio_limit: Option<u64>,
    },
    /// A requested CPU is outside the set this process may use (cpuset, offline CPU).
    #[error(
        "CPU {cpu} is not available (this process may use CPUs {})",
        format_cpu_list(.allowed)
    )]
    CpuUnavailable { cpu: usize, allowed: Vec<usize> },
    /// The kernel refused the affinity.
    #[error("cannot restrict to CPUs {}: {source}", format_cpu_list(.cpus))]
    Affinity { cpus: Vec<usize>, source: io::Error },
}

fn permission_hint(source: &io::Error, priority: i32, limit: Option<u64>) -> String {
    if source.raw_os_error() != Some(libc::EPERM) {
        return String::new();
    }
    let limit = limit.map_or("unlimited".to_string(), |l| l.to_string());
    format!(
        " (needs CAP_SYS_NICE, or RLIMIT_RTPRIO of at least {priority}: it is {limit}, see `ulimit -r`)"
    )
}

/// Why a CPU list (`0,2-3`) was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CpuListError {
    #[error("CPU list is empty")]
    Empty,
    #[error("CPU list {text:?}: {item:?} is neither a CPU number nor a range a-b")]
    Item { text: String, item: String },
    #[error("CPU list {text:?}: range {item:?} runs backwards")]
    Backwards { text: String, item: String },
    #[error("CPU list {text:?}: CPU {cpu} is beyond the largest CPU number {max}")]
    TooLarge {
        text: String,
        cpu: usize,
        max: usize,
    },
}

/// A CPU list as `taskset -c` and `/sys/devices/system/cpu/online` write it: `0`, `0,2`,
/// `0-3,6`. Sorted, duplicates removed.
///
/// ```
/// use vtolflock_common::rt::parse_cpu_list;
/// assert_eq!(parse_cpu_list("3,0-1,1").unwrap(), vec![0, 1, 3]);
/// assert!(parse_cpu_list("1-0").is_err());
/// ```
///
/// # Errors
/// [`CpuListError`].
pub fn parse_cpu_list(text: &str) -> Result<Vec<usize>, CpuListError> {
    let mut cpus = Vec::new();
    let item_err = |item: &str| CpuListError::Item {
        text: text.to_string(),
        item: item.to_string(),
    };
    for item in text.split(',').map(str::trim) {
        if item.is_empty() {
            continue;
        }
        let (lo, hi) = match item.split_once('-') {
            Some((a, b)) => (a.trim(), b.trim()),
            None => (item, item),
        };
        let lo: usize = lo.parse().map_err(|_| item_err(item))?;
        let hi: usize = hi.parse().map_err(|_| item_err(item))?;
        if hi < lo {
            return Err(CpuListError::Backwards {
                text: text.to_string(),
                item: item.to_string(),
            });
        }
        if hi >= CPU_SET_CAPACITY {
            return Err(CpuListError::TooLarge {
                text: text.to_string(),
                cpu: hi,
                max: CPU_SET_CAPACITY - 1,
            });
        }
        cpus.extend(lo..=hi);
    }
    if cpus.is_empty() {
        return Err(CpuListError::Empty);
    }
    cpus.sort_unstable();
    cpus.dedup();
    Ok(cpus)
}

/// The inverse of [`parse_cpu_list`], with runs folded into ranges.
///
/// ```
/// use vtolflock_common::rt::format_cpu_list;
/// assert_eq!(format_cpu_list(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
/// ```
#[must_use]
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// The CPU the wake plan's `index` maps to inside `allowed`: the `index`-th, modulo their
/// count (`None` for an empty set).
///
/// ```
/// use vtolflock_common::rt::nth_cpu;
/// assert_eq!(nth_cpu(&[0, 1], 1), Some(1));
/// assert_eq!(nth_cpu(&[3], 1), Some(3));
/// ```
#[must_use]
pub fn nth_cpu(allowed: &[usize], index: usize) -> Option<usize> {
    (!allowed.is_empty()).then(|| allowed[index % allowed.len()])
}

/// The CPUs the calling thread may run on (its affinity mask).
///
/// # Errors
/// The OS error of `sched_getaffinity`.
pub fn allowed_cpus() -> io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity fills the set we own
    // and CPU_ISSET only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok((0..CPU_SET_CAPACITY)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

/// Restricts the calling thread (and what it spawns from now on) to `cpus`.
///
/// # Errors
/// The OS error of `sched_setaffinity` (EINVAL when no CPU of the set is usable).
pub fn set_affinity(cpus: &[usize]) -> io::Result<()> {
    if cpus.iter().any(|&c| c >= CPU_SET_CAPACITY) {
        return Err(io::Error::from_raw_os_error(libc::EINVAL));
    }
    // SAFETY: as in `allowed_cpus`; every index was checked against the set's capacity.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// The soft RLIMIT_RTPRIO (`None`: unlimited or unreadable).
#[must_use]
pub fn rtprio_limit() -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the struct we own.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) } == 0;
    (ok && lim.rlim_cur != libc::RLIM_INFINITY).then_some(lim.rlim_cur)
}

/// Checks `priority` against SCHED_FIFO's range.
///
/// # Errors
/// [`RtError::PriorityRange`].
pub fn check_priority(priority: i32) -> Result<(), RtError> {
    // SAFETY: these two calls have no preconditions.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    if (min..=max).contains(&priority) {
        Ok(())
    } else {
        Err(RtError::PriorityRange { priority, min, max })
    }
}

/// Puts the calling thread (and what it spawns from now on) on SCHED_FIFO at `priority`.
///
/// # Errors
/// [`RtError::PriorityRange`], or [`RtError::Scheduler`] with the OS error (EPERM where
/// the system does not allow real-time scheduling).
pub fn set_fifo(priority: i32) -> Result<(), RtError> {
    check_priority(priority)?;
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; the param struct is ours and valid.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(RtError::Scheduler {
            priority,
            source: io::Error::last_os_error(),
            rtprio_limit: rtprio_limit(),
        });
    }
    Ok(())
}

/// Scheduling policy and priority of thread or process `pid` (0: the calling thread), as
/// `(libc::SCHED_*, priority)`.
///
/// # Errors
/// The OS error (ESRCH for a pid that is gone).
pub fn scheduler_of(pid: i32) -> io::Result<(i32, i32)> {
    // SAFETY: sched_getscheduler and sched_getparam only read the target's settings into the
    // struct we own.
    unsafe {
        let policy = libc::sched_getscheduler(pid);
        if policy < 0 {
            return Err(io::Error::last_os_error());
        }
        let mut param = libc::sched_param { sched_priority: 0 };
        if libc::sched_getparam(pid, &mut param) != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok((policy, param.sched_priority))
    }
}

/// Applies `req` to the calling thread: the CPU set first (so the process never runs
/// real-time on a CPU it is about to leave), then SCHED_FIFO. Each part is tried on its own;
/// returns what did not take, empty when everything did.
#[must_use]
pub fn apply(req: &RtRequest) -> Vec<RtError> {
    let mut problems = Vec::new();
    if let Some(cpus) = &req.cpus {
        let allowed = allowed_cpus().unwrap_or_default();
        if let Some(&cpu) = cpus.iter().find(|c| !allowed.contains(c)) {
            problems.push(RtError::CpuUnavailable { cpu, allowed });
        } else if let Err(source) = set_affinity(cpus) {
            problems.push(RtError::Affinity {
                cpus: cpus.clone(),
                source,
            });
        }
    }
    if let Some(p) = req.fifo_priority
        && let Err(e) = set_fifo(p)
    {
        problems.push(e);
    }
    problems
}

/// What [`apply`] would refuse, found out on a scratch thread, so that the caller itself
/// stays on its normal scheduler and CPUs. The launcher probes once and warns once, instead of
/// every child warning on its own.
#[must_use]
pub fn probe(req: &RtRequest) -> Vec<RtError> {
    let req = req.clone();
    std::thread::spawn(move || apply(&req))
        .join()
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_and_print_both_ways() {
        assert_eq!(parse_cpu_list("0").expect("one"), vec![0]);
        assert_eq!(
            parse_cpu_list(" 0-2, 5 ").expect("spaces"),
            vec![0, 1, 2, 5]
        );
        assert_eq!(parse_cpu_list("1,1,0").expect("dups"), vec![0, 1]);
        for list in [vec![0], vec![0, 1], vec![0, 2, 3, 4, 9]] {
            assert_eq!(
                parse_cpu_list(&format_cpu_list(&list)).expect("round trip"),
                list
            );
        }
        assert_eq!(parse_cpu_list(""), Err(CpuListError::Empty));
        assert!(matches!(
            parse_cpu_list("0,x"),
            Err(CpuListError::Item { item, .. }) if item == "x"
        ));
        assert!(matches!(
            parse_cpu_list("3-1"),
            Err(CpuListError::Backwards { .. })
        ));
        assert!(matches!(
            parse_cpu_list("0-5000"),
            Err(CpuListError::TooLarge { cpu: 5000, .. })
        ));
    }

    #[test]
    fn wake_plan_indices_map_into_the_set() {
        assert_eq!(nth_cpu(&[0, 1], 0), Some(0));
        assert_eq!(nth_cpu(&[0, 1], 3), Some(1));
        assert_eq!(nth_cpu(&[2, 5], 1), Some(5));
        assert_eq!(nth_cpu(&[], 0), None);
    }

    /// The warning a user sees where real-time scheduling is not allowed (the path a root
    /// test run cannot reach by itself; `tests/process_rt.rs` drives it for real).
    #[test]
    fn a_refused_fifo_explains_what_is_missing() {
        let e = RtError::Scheduler {
            priority: 10,
            source: io::Error::from_raw_os_error(libc::EPERM),
            rtprio_limit: Some(0),
        };
        let text = e.to_string();
        assert!(
            text.starts_with("SCHED_FIFO priority 10 refused: "),
            "{text}"
        );
        assert!(text.contains("CAP_SYS_NICE"), "{text}");
        assert!(
            text.contains("RLIMIT_RTPRIO of at least 10: it is 0"),
            "{text}"
        );
        // Other errors get no permission hint.
        let other = RtError::Scheduler {
            priority: 10,
            source: io::Error::from_raw_os_error(libc::EINVAL),
            rtprio_limit: None,
        };
        assert!(!other.to_string().contains("CAP_SYS_NICE"));
        let cpu = RtError::CpuUnavailable {
            cpu: 7,
            allowed: vec![0, 1],
        };
        assert_eq!(
            cpu.to_string(),
            "CPU 7 is not available (this process may use CPUs 0-1)"
        );
    }

    #[test]
    fn priorities_outside_the_range_are_refused_before_the_kernel() {
        assert!(matches!(
            set_fifo(0),
            Err(RtError::PriorityRange { priority: 0, .. })
        ));
        assert!(matches!(set_fifo(100), Err(RtError::PriorityRange { .. })));
        assert!(check_priority(DEFAULT_PRIORITY).is_ok());
    }

    /// The probe runs on a scratch thread: whatever it finds, the caller's own scheduling and
    /// CPUs are untouched. Where FIFO is allowed (root here), it reports nothing.
    #[test]
    fn probing_leaves_the_caller_alone() {
        let before = (
            scheduler_of(0).expect("policy"),
            allowed_cpus().expect("cpus"),
        );
        let first = *before.1.first().expect("a CPU");
        let problems = probe(&RtRequest {
            fifo_priority: Some(DEFAULT_PRIORITY),
            cpus: Some(vec![first]),
        });
        for p in &problems {
            // Only a refusal by the system is acceptable, with its explanation.
            assert!(
                matches!(p, RtError::Scheduler { .. }),
                "unexpected problem: {p}"
            );
        }
        assert_eq!(
            (
                scheduler_of(0).expect("policy"),
                allowed_cpus().expect("cpus")
            ),
            before
        );
        let missing = probe(&RtRequest {
            fifo_priority: None,
            cpus: Some(vec![CPU_SET_CAPACITY - 1]),
        });
        assert!(
            matches!(missing.as_slice(), [RtError::CpuUnavailable { .. }]),
            "{missing:?}"
        );
    }

    #[test]
    fn applying_on_a_thread_really_switches_it_where_allowed() {
        std::thread::spawn(|| {
            let problems = apply(&RtRequest {
                fifo_priority: Some(3),
                cpus: None,
            });
            let (policy, prio) = scheduler_of(0).expect("policy");
            if problems.is_empty() {
                assert_eq!((policy, prio), (libc::SCHED_FIFO, 3));
            } else {
                assert_eq!(policy, libc::SCHED_OTHER);
            }
        })
        .join()
        .expect("thread");
    }
}
