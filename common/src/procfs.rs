//! What `/proc/<pid>/stat` says of a process: its state letter and its parent. The command
//! name (field 2) is in parentheses and may hold spaces or parentheses itself, so the fields
//! are read after the last `)`.

/// The fields after the command name: state, parent, process group, ... (`None` if there is
/// no such process).
fn fields_after_comm(pid: u32) -> Option<Vec<String>> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit(')').next()?;
    Some(rest.split_whitespace().map(str::to_owned).collect())
}

/// The state letter of process `pid` (`R`, `S`, `D`, `T` stopped, `t` traced, `Z` zombie, ...).
#[must_use]
pub fn state(pid: u32) -> Option<char> {
    fields_after_comm(pid)?.first()?.chars().next()
}

/// Whether `pid` is stopped by a signal (SIGSTOP) or by a tracer.
#[must_use]
pub fn is_stopped(pid: u32) -> bool {
    matches!(state(pid), Some('T' | 't'))
}

/// Whether `pid` has exited and waits to be reaped.
#[must_use]
pub fn is_zombie(pid: u32) -> bool {
    state(pid) == Some('Z')
}

/// The parent of process `pid`.
#[must_use]
pub fn parent(pid: u32) -> Option<u32> {
    fields_after_comm(pid)?.get(1)?.parse().ok()
}

/// The live (not zombie) children of `parent`.
#[must_use]
pub fn children_of(parent_pid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<u32>().ok())
        .filter(|&pid| parent(pid) == Some(parent_pid) && !is_zombie(pid))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_is_seen_running_then_stopped_then_as_a_zombie() {
        let me = std::process::id();
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep");
        let pid = child.id();
        assert_eq!(parent(pid), Some(me));
        assert!(
            !is_stopped(pid) && !is_zombie(pid),
            "state {:?}",
            state(pid)
        );
        assert!(children_of(me).contains(&pid));
        // SAFETY: the pid of our own unreaped child.
        unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
        let wait = |what: fn(u32) -> bool| {
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
            while !what(pid) {
                assert!(
                    std::time::Instant::now() < deadline,
                    "state {:?}",
                    state(pid)
                );
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
        };
        wait(is_stopped);
        child.kill().expect("kill");
        wait(is_zombie);
        assert!(!children_of(me).contains(&pid), "a zombie is no live child");
        child.wait().expect("reap");
        assert_eq!(state(pid), None);
    }
}
