//! One iceoryx2 namespace per run: a shared-memory prefix and a root directory, both derived
//! from the run id, and their removal afterwards.

use iceoryx2::prelude::*;
use std::path::{Path as StdPath, PathBuf};

/// Every run's shared-memory files start with this, then the run id.
pub const SHM_PREFIX_BASE: &str = "vtf_";
/// Directory under which each run gets `<base>/<run id>/`; overridable for tests and CI.
pub const RUN_BASE_ENV: &str = "VTOLFLOCK_RUN_BASE";
const SHM_DIR: &str = "/dev/shm";
/// Longest unix socket path Linux accepts (sun_path less its NUL).
const UNIX_SOCKET_PATH_MAX: usize = 107;

/// `p<launcher pid>t<hex>`: unique per launch, and tells whose run it is. The hex part is
/// this process's run count (two digits, more only past 255) and 24 bits of the clock (µs),
/// so it keeps one length: the id appears twice in every event socket's path (directory and
/// prefix), whose 107 bytes it would otherwise outgrow as a process makes more runs.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunId(String);

#[derive(Debug, thiserror::Error)]
pub enum RunIdError {
    #[error("run id {value:?} is not of the form p<pid>t<hex>")]
    Malformed { value: String },
}

#[derive(Debug, thiserror::Error)]
pub enum NamespaceError {
    #[error("cannot create the run directory {path}")]
    Dir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("iceoryx2 refused the namespace name {value:?} ({what})")]
    Name { value: String, what: &'static str },
    #[error(
        "run directory {path} is too long for iceoryx2's unix sockets ({len} + {overhead} > {max} bytes); set ${RUN_BASE_ENV} to a shorter directory"
    )]
    PathTooLong {
        path: PathBuf,
        len: usize,
        overhead: usize,
        max: usize,
    },
}

impl RunId {
    /// A fresh id for a run launched by this process.
    #[must_use]
    pub fn fresh() -> Self {
        use std::sync::atomic::{AtomicU32, Ordering};
        static SEQ: AtomicU32 = AtomicU32::new(0);
        let micros = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros())
            .unwrap_or(0);
        let seq = SEQ.fetch_add(1, Ordering::Relaxed);
        // The count alone makes ids of one process unique (a wider count is a longer id);
        // the clock tells a reused pid's runs from a dead process's leftovers.
        Self(format!(
            "p{}t{seq:02x}{:06x}",
            std::process::id(),
            micros & 0xff_ffff
        ))
    }

    /// # Errors
    /// [`RunIdError::Malformed`].
    pub fn parse(value: &str) -> Result<Self, RunIdError> {
        let bad = || RunIdError::Malformed {
            value: value.to_string(),
        };
        let rest = value.strip_prefix('p').ok_or_else(bad)?;
        let (pid, hex) = rest.split_once('t').ok_or_else(bad)?;
        if pid.is_empty()
            || !pid.bytes().all(|b| b.is_ascii_digit())
            || hex.is_empty()
            || !hex.bytes().all(|b| b.is_ascii_hexdigit())
        {
            return Err(bad());
        }
        Ok(Self(value.to_string()))
    }

    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The pid of the launcher that made this id.
    #[must_use]
    pub fn launcher_pid(&self) -> Option<i32> {
        self.0.strip_prefix('p')?.split_once('t')?.0.parse().ok()
    }

    /// `vtf_<id>_`: the iceoryx2 prefix, the real isolator of POSIX shm names.
    #[must_use]
    pub fn shm_prefix(&self) -> String {
        format!("{SHM_PREFIX_BASE}{}_", self.0)
    }

    /// `<base>/<id>`, base from `$VTOLFLOCK_RUN_BASE` or `/tmp/vtolflock` (kept short: the
    /// iceoryx2 root inside it also holds unix sockets, whose paths are limited to 107 bytes).
    #[must_use]
    pub fn dir(&self) -> PathBuf {
        run_base().join(&self.0)
    }

    /// The iceoryx2 root inside the run directory (one letter: its event sockets' paths are
    /// limited).
    #[must_use]
    pub fn iceoryx_root(&self) -> PathBuf {
        self.dir().join("i")
    }

    /// Where agent `id` leaves its latency histograms when it exits.
    #[must_use]
    pub fn agent_latency_path(&self, id: u32) -> PathBuf {
        self.dir().join(format!("latency-agent-{id}.postcard"))
    }

    /// Where the world appends each fault event as it happens (postcard records, each
    /// behind its length as a little-endian `u32`): what the launcher can still report if
    /// the world dies before it writes its report.
    #[must_use]
    pub fn events_path(&self) -> PathBuf {
        self.dir().join("events.postcard")
    }

    /// What the launcher tells tools about the run (`vtolflock ps`): JSON.
    #[must_use]
    pub fn info_path(&self) -> PathBuf {
        self.dir().join("run.json")
    }

    /// The run's resolved scenario as the children get it (postcard), for tools that open
    /// its services with the same sizes.
    #[must_use]
    pub fn scenario_path(&self) -> PathBuf {
        self.dir().join("scenario.postcard")
    }

    /// `<run dir>/config/iceoryx2.toml`: the run's iceoryx2 config, where `iox2` started in
    /// the run directory finds it (iceoryx2 reads `config/iceoryx2.toml` of the working
    /// directory first).
    #[must_use]
    pub fn iceoryx_config_file(&self) -> PathBuf {
        self.dir().join("config").join("iceoryx2.toml")
    }

    /// Where the world leaves its report for the launcher.
    #[must_use]
    pub fn report_path(&self) -> PathBuf {
        self.dir().join("report.postcard")
    }

    /// Creates the run directory (0700: only this user may open the run's files).
    ///
    /// # Errors
    /// [`NamespaceError::Dir`], or [`NamespaceError::PathTooLong`] for a base directory too
    /// deep for iceoryx2's sockets.
    pub fn create_dir(&self) -> Result<(), NamespaceError> {
        use std::os::unix::fs::DirBuilderExt;
        self.iceoryx_config()?;
        let path = self.iceoryx_root();
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(&path)
            .map_err(|source| NamespaceError::Dir { path, source })
    }

    /// The iceoryx2 config every node of this run is built with.
    ///
    /// # Errors
    /// [`NamespaceError::Name`] if the prefix or path is not acceptable to iceoryx2.
    pub fn iceoryx_config(&self) -> Result<Config, NamespaceError> {
        check_socket_room(&self.iceoryx_root(), &self.shm_prefix())?;
        let mut cfg = Config::default();
        let prefix = self.shm_prefix();
        cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| NamespaceError::Name {
            value: prefix.clone(),
            what: "shm prefix",
        })?;
        let root = format!("{}/", self.iceoryx_root().display());
        let path = Path::new(root.as_bytes()).map_err(|_| NamespaceError::Name {
            value: root.clone(),
            what: "root path",
        })?;
        cfg.global.set_root_path(&path);
        // By default every node creation and every node drop looks for dead nodes: it lists
        // all nodes of the namespace and decodes each one's details (a TOML file holding its
        // whole config), O(N²) over a run's start and end: at N = 256, 30 s of start-up on a
        // 2-vCPU VM. A run is one launcher's, which cleans up dead nodes explicitly whenever
        // it reaps a child (and before a restart), and removes the namespace at the end.
        cfg.global.node.cleanup_dead_nodes_on_creation = false;
        cfg.global.node.cleanup_dead_nodes_on_destruction = false;
        Ok(cfg)
    }

    /// Takes group and other permissions off every `/dev/shm` file of this run; returns the
    /// files changed. iceoryx2 creates its node-counter segment (`…node.<version>.global_mgmt`)
    /// with global access (0666) by design, for domains shared between users; a run is one
    /// user's, so the launcher calls this right after the run's first node exists, before any
    /// child starts.
    ///
    /// # Errors
    /// The file and the OS error of a `chmod` that failed.
    pub fn restrict_shm_permissions(&self) -> Result<Vec<PathBuf>, (PathBuf, std::io::Error)> {
        use std::os::unix::fs::PermissionsExt;
        let mut changed = Vec::new();
        for f in shm_files_with_prefix(&self.shm_prefix()) {
            let Ok(meta) = std::fs::metadata(&f) else {
                continue;
            };
            let mode = meta.permissions().mode();
            if mode & 0o077 != 0 {
                std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode & 0o700))
                    .map_err(|e| (f.clone(), e))?;
                changed.push(f);
            }
        }
        Ok(changed)
    }

    /// Everything of this run still on disk: its `/dev/shm` files and its directory.
    #[must_use]
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut out = shm_files_with_prefix(&self.shm_prefix());
        let dir = self.dir();
        if dir.exists() {
            out.push(dir);
        }
        out
    }

    /// Removes the run's shm files and directory; returns what it removed.
    #[must_use]
    pub fn remove_all(&self) -> Vec<PathBuf> {
        let mut removed = Vec::new();
        for f in shm_files_with_prefix(&self.shm_prefix()) {
            if std::fs::remove_file(&f).is_ok() {
                removed.push(f);
            }
        }
        let dir = self.dir();
        if dir.exists() && std::fs::remove_dir_all(&dir).is_ok() {
            removed.push(dir);
        }
        removed
    }
}

/// A fresh run whose files go when it goes out of scope, also on a panic: for code that
/// makes a run's shared files without a launcher to remove them (tests, above all).
#[derive(Debug)]
pub struct ScratchRun(RunId);

impl ScratchRun {
    #[must_use]
    pub fn new() -> Self {
        Self(RunId::fresh())
    }
}

impl Default for ScratchRun {
    fn default() -> Self {
        Self::new()
    }
}

impl std::ops::Deref for ScratchRun {
    type Target = RunId;

    fn deref(&self) -> &RunId {
        &self.0
    }
}

impl Drop for ScratchRun {
    fn drop(&mut self) {
        let _ = self.0.remove_all();
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Writes `bytes` to `path` readable by this user only (0600), through a temporary name
/// and a rename, so that a reader never sees half a file.
///
/// # Errors
/// The OS error of the write or the rename.
pub fn write_private(path: &StdPath, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(&tmp)?;
    f.write_all(bytes)?;
    drop(f);
    std::fs::rename(&tmp, path)
}

/// Event sockets are `<root>/<prefix><u128 in decimal>.event`, and sun_path holds 107 bytes.
fn check_socket_room(root: &StdPath, prefix: &str) -> Result<(), NamespaceError> {
    let len = root.as_os_str().len() + 1;
    let overhead = prefix.len() + 39 + ".event".len();
    if len + overhead > UNIX_SOCKET_PATH_MAX {
        return Err(NamespaceError::PathTooLong {
            path: root.to_path_buf(),
            len,
            overhead,
            max: UNIX_SOCKET_PATH_MAX,
        });
    }
    Ok(())
}

fn run_base() -> PathBuf {
    std::env::var_os(RUN_BASE_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp/vtolflock"))
}

/// glibc keeps a named POSIX semaphore `/<name>` as `/dev/shm/sem.<name>`.
const NAMED_SEMAPHORE_PREFIX: &str = "sem.";

/// The shm name of a `/dev/shm` entry: the file name, less glibc's `sem.` for a named
/// semaphore, so that a run's semaphores count as its files (none of iceoryx2 0.10's
/// service types creates one: the semaphore event is unnamed, inside a segment; but a
/// leaked `sem.*` file is the classic leak, and removal by prefix should catch it too).
fn shm_name(file_name: &str) -> &str {
    file_name
        .strip_prefix(NAMED_SEMAPHORE_PREFIX)
        .unwrap_or(file_name)
}

fn shm_files_with_prefix(prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
        return Vec::new();
    };
    let mut out: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| shm_name(n).starts_with(prefix))
        })
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}

fn pid_alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks existence and permission; it sends nothing.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Every run with files on this host (in `/dev/shm` or under the run base) that `pick`
/// accepts.
fn runs_on_disk(pick: impl Fn(&RunId) -> bool) -> Vec<RunId> {
    let mut ids: Vec<RunId> = Vec::new();
    let mut consider = |name: &str| {
        if let Ok(id) = RunId::parse(name)
            && pick(&id)
            && !ids.contains(&id)
        {
            ids.push(id);
        }
    };
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for e in entries.flatten() {
            if let Some((id, _)) = e
                .file_name()
                .to_str()
                .and_then(|n| shm_name(n).strip_prefix(SHM_PREFIX_BASE))
                .and_then(|rest| rest.split_once('_'))
            {
                consider(id);
            }
        }
    }
    if let Ok(entries) = std::fs::read_dir(run_base()) {
        for e in entries.flatten() {
            if let Some(name) = e.file_name().to_str() {
                consider(name);
            }
        }
    }
    ids
}

/// Runs whose launcher is gone but whose files remain (a crashed or SIGKILLed launcher).
#[must_use]
pub fn stale_runs() -> Vec<RunId> {
    runs_on_disk(|id| id.launcher_pid().is_some_and(|p| !pid_alive(p)))
}

/// Runs whose launcher is still alive, newest first (by the hex time in the id... and, as
/// ids of one launcher share its pid, by the directory's modification time).
#[must_use]
pub fn live_runs() -> Vec<RunId> {
    let mut runs = runs_on_disk(|id| id.launcher_pid().is_some_and(pid_alive));
    let mtime = |id: &RunId| std::fs::metadata(id.dir()).and_then(|m| m.modified()).ok();
    runs.sort_by_key(|id| std::cmp::Reverse(mtime(id)));
    runs
}

/// Runs launched by process `pid` that still have files on this host.
#[must_use]
pub fn runs_launched_by(pid: u32) -> Vec<RunId> {
    runs_on_disk(|id| id.launcher_pid() == i32::try_from(pid).ok())
}

/// Whether `path` is inside this run's namespace (for tests' leak checks).
#[must_use]
pub fn belongs_to(id: &RunId, path: &StdPath) -> bool {
    path.starts_with(id.dir())
        || path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| shm_name(n).starts_with(&id.shm_prefix()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scratch_run_takes_its_files_with_it_also_on_a_panic() {
        let id = {
            let run = ScratchRun::new();
            let f = crate::shm_map::path(&run, "scratch");
            std::fs::write(&f, b"x").expect("shm file");
            assert_eq!(run.leftovers(), vec![f]);
            (*run).clone()
        };
        assert!(id.leftovers().is_empty(), "dropped, removed");
        let panicked = std::panic::catch_unwind(|| {
            let run = ScratchRun::new();
            std::fs::write(crate::shm_map::path(&run, "scratch"), b"x").expect("shm file");
            panic!("{}", *run);
        });
        let shown = panicked.expect_err("it panicked");
        let id = shown.downcast_ref::<String>().expect("the run id").clone();
        assert!(
            shm_files_with_prefix(&RunId(id).shm_prefix()).is_empty(),
            "removed while unwinding"
        );
    }

    #[test]
    fn run_ids_parse_and_name_their_launcher() {
        let id = RunId::fresh();
        assert_eq!(RunId::parse(id.as_str()).expect("own format"), id);
        assert_eq!(id.launcher_pid(), Some(std::process::id() as i32));
        assert!(id.shm_prefix().starts_with("vtf_p"));
        assert_ne!(RunId::fresh(), RunId::fresh());
        for bad in ["", "p12", "x12t3", "p12tzz", "pt1", "p1t"] {
            assert!(RunId::parse(bad).is_err(), "{bad}");
        }
    }

    /// A process's hundredth run has an id as long as its first (a bench makes dozens), and
    /// under the default base even a 7-digit pid leaves room for the event sockets.
    #[test]
    fn run_ids_keep_their_length_and_fit_the_socket_paths() {
        let ids: Vec<RunId> = (0..100).map(|_| RunId::fresh()).collect();
        let len = ids[0].as_str().len();
        assert!(ids.iter().all(|id| id.as_str().len() == len), "{ids:?}");
        let unique: std::collections::HashSet<&RunId> = ids.iter().collect();
        assert_eq!(unique.len(), ids.len());
        let pid = std::process::id().to_string();
        let widest = RunId(ids[99].as_str().replacen(&pid, "4194304", 1));
        let root = PathBuf::from("/tmp/vtolflock")
            .join(widest.as_str())
            .join("i");
        assert!(
            check_socket_room(&root, &widest.shm_prefix()).is_ok(),
            "{widest:?}"
        );
    }

    #[test]
    fn too_deep_a_base_is_refused_clearly() {
        let prefix = RunId::fresh().shm_prefix();
        assert!(check_socket_room(StdPath::new("/tmp/vtolflock/p1t2/i"), &prefix).is_ok());
        let long = PathBuf::from("/tmp/".to_string() + &"d".repeat(60));
        let err = check_socket_room(&long, &prefix).expect_err("too long");
        assert!(matches!(err, NamespaceError::PathTooLong { .. }));
        assert!(err.to_string().contains(RUN_BASE_ENV));
    }

    /// A named semaphore of the run (`/dev/shm/sem.<prefix>…`) is the run's file: listed as
    /// a leftover, removed with the rest, and found as a stale run's.
    #[test]
    fn named_semaphores_of_a_run_are_its_files() {
        let id = RunId::fresh();
        let name = std::ffi::CString::new(format!("/{}probe", id.shm_prefix())).expect("name");
        // SAFETY: a valid NUL-terminated name; the returned handle is closed below.
        let sem = unsafe { libc::sem_open(name.as_ptr(), libc::O_CREAT | libc::O_EXCL, 0o600, 0) };
        assert_ne!(sem, libc::SEM_FAILED, "{}", std::io::Error::last_os_error());
        // SAFETY: `sem` is the open semaphore from above.
        unsafe { libc::sem_close(sem) };
        let file = PathBuf::from(format!("{SHM_DIR}/sem.{}probe", id.shm_prefix()));
        assert!(file.exists(), "{}", file.display());
        assert_eq!(id.leftovers(), vec![file.clone()]);
        assert!(belongs_to(&id, &file));
        assert!(runs_launched_by(std::process::id()).contains(&id));
        assert_eq!(id.remove_all(), vec![file.clone()]);
        assert!(!file.exists());
        assert!(id.leftovers().is_empty());
    }

    #[test]
    fn config_carries_prefix_and_root() {
        let id = RunId::fresh();
        let cfg = id.iceoryx_config().expect("config");
        assert_eq!(cfg.global.prefix.as_bytes(), id.shm_prefix().as_bytes());
        assert!(
            cfg.global
                .root_path()
                .as_bytes()
                .starts_with(id.iceoryx_root().display().to_string().as_bytes())
        );
    }
}
