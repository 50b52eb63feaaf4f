//! Issue 11: one flock on two "hosts" — two network namespaces joined by a veth pair, each
//! with its own mount namespace and its own tmpfs on /dev/shm and the run directory
//! (`deploy/two-hosts.sh`), so only Zenoh over the veth carries data between them.
//!
//! Where network namespaces cannot be made (not root, no `ip`, no `unshare`), each test says
//! why and returns.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

const BIN: &str = env!("CARGO_BIN_EXE_vtolflock");

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Why two hosts cannot be made here, if they cannot.
fn unsupported() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root: ip netns needs CAP_SYS_ADMIN".into());
    }
    let probe = format!("vtf-probe-{}", std::process::id());
    let made = Command::new("ip").args(["netns", "add", &probe]).output();
    let _ = Command::new("ip").args(["netns", "del", &probe]).output();
    match made {
        Ok(o) if o.status.success() => {}
        Ok(o) => {
            return Some(format!(
                "ip netns add refused: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            ));
        }
        Err(e) => return Some(format!("no `ip` command: {e}")),
    }
    if Command::new("unshare").arg("--version").output().is_err() {
        return Some("no `unshare` command".into());
    }
    None
}

macro_rules! need_netns {
    () => {
        if let Some(why) = unsupported() {
            eprintln!("skipped: two hosts in network namespaces cannot be made here: {why}");
            return;
        }
    };
}

/// A scratch directory of this test process, removed with the value.
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scratch(name: &str) -> Scratch {
    static N: AtomicU32 = AtomicU32::new(0);
    let d = std::env::temp_dir().join(format!(
        "vtf-two-hosts-{}-{}-{name}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).expect("scratch dir");
    Scratch(d)
}

/// A scenario file written into its own scratch directory, which goes with it.
struct ScenarioFile {
    path: PathBuf,
    _dir: Scratch,
}

impl ScenarioFile {
    fn write(name: &str, text: &str) -> Self {
        let dir = scratch(name);
        let path = dir.join("scenario.toml");
        std::fs::write(&path, text).expect("write scenario");
        Self { path, _dir: dir }
    }
}

impl std::ops::Deref for ScenarioFile {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<std::ffi::OsStr> for ScenarioFile {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.path.as_os_str()
    }
}

struct TwoHosts {
    out: Output,
    summary: Option<serde_json::Value>,
    /// "a: …", "b: …": what each host's /dev/shm and run directory held after its launcher.
    leftovers: String,
}

fn two_hosts(scenario: &Path, flags: &[&str], env: &[(&str, &str)]) -> TwoHosts {
    let dir = scratch("run");
    let summary = dir.join("summary.json");
    let leftovers = dir.join("leftovers");
    let mut cmd = Command::new(root().join("deploy/two-hosts.sh"));
    cmd.current_dir(root())
        .arg(scenario)
        .args(flags)
        .arg("--summary-json")
        .arg(&summary)
        .env("VTOLFLOCK", BIN)
        .env("LEFTOVERS", &leftovers);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("two-hosts.sh runs");
    let summary = std::fs::read_to_string(&summary)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let leftovers = std::fs::read_to_string(&leftovers).unwrap_or_default();
    TwoHosts {
        out,
        summary,
        leftovers,
    }
}

/// Both hosts reported, and neither left anything in its /dev/shm or run directory.
fn assert_nothing_left(r: &TwoHosts) {
    let lines: Vec<&str> = r.leftovers.lines().collect();
    assert_eq!(
        lines.len(),
        2,
        "each host reports its leftovers: {:?}",
        r.leftovers
    );
    for l in lines {
        let (_, files) = l.split_once(':').expect("host: files");
        assert!(files.trim().is_empty(), "left behind: {l}");
    }
}

fn stderr(r: &TwoHosts) -> String {
    String::from_utf8_lossy(&r.out.stderr).into_owned()
}

fn sim_hash(scenario: &Path, flags: &[&str]) -> String {
    let out = Command::new(BIN)
        .arg("sim")
        .arg(scenario)
        .args(["--format", "json"])
        .args(flags)
        .output()
        .expect("sim runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("sim json");
    v["final_state_hash"].as_str().expect("hash").to_string()
}

/// A copy of the split paper scenario with `top` keys added and `tail` appended.
fn variant(name: &str, top: &str, tail: &str) -> ScenarioFile {
    let text = std::fs::read_to_string(root().join("deploy/scenarios/paper-two-hosts.toml"))
        .expect("paper-two-hosts.toml");
    let text = text.replacen(
        "name = \"paper-two-hosts\"",
        &format!("name = \"paper-two-hosts\"\n{top}"),
        1,
    ) + tail;
    // 250 Hz keeps the tests short (faults land on ticks computed from the file's rate).
    let text = text.replacen("rate_hz = 1000.0", "rate_hz = 250.0", 1);
    ScenarioFile::write(name, &text)
}

#[test]
fn the_paper_split_three_and_two_ends_with_the_sims_hash() {
    need_netns!();
    let scenario = root().join("deploy/scenarios/paper-two-hosts.toml");
    let flags = ["--duration-s", "3"];
    let r = two_hosts(&scenario, &flags, &[]);
    assert!(r.out.status.success(), "{}", stderr(&r));
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed");
    assert_eq!(
        s["final_state_hash"].as_str(),
        Some(sim_hash(&scenario, &flags).as_str())
    );
    // Every agent with its host: the partition puts 1 and 3 on b (edges 1-2 and 3-5 cross).
    let hosts: Vec<(u64, String)> = s["hosts"]
        .as_array()
        .expect("hosts")
        .iter()
        .map(|a| {
            (
                a["id"].as_u64().unwrap(),
                a["host"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let on = |h: &str| {
        hosts
            .iter()
            .filter(|(_, x)| x == h)
            .map(|(i, _)| *i)
            .collect::<Vec<_>>()
    };
    assert_eq!(on("a"), vec![2, 4, 5]);
    assert_eq!(on("b"), vec![1, 3]);
    // The far agents' samples went through the bridge: every tick, both ways.
    let b = &s["bridge"];
    assert!(
        b["round_trip"]["count"].as_u64().unwrap() >= 2 * 3000,
        "{b}"
    );
    assert!(
        stderr(&r).contains("[b] outcome        completed"),
        "{}",
        stderr(&r)
    );
    assert_nothing_left(&r);
}

/// The bridge runs on either service type: with datagram events (`ipc`) as with the default
/// futex words, the split run ends with the sim's hash.
#[test]
fn the_split_paper_on_datagram_events_ends_with_the_sims_hash_too() {
    need_netns!();
    let scenario = root().join("deploy/scenarios/paper-two-hosts.toml");
    let flags = ["--duration-s", "2"];
    let with_ipc = ["--duration-s", "2", "--transport", "ipc"];
    let r = two_hosts(&scenario, &with_ipc, &[]);
    assert!(r.out.status.success(), "{}", stderr(&r));
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["transport"], "ipc");
    assert_eq!(
        s["final_state_hash"].as_str(),
        Some(sim_hash(&scenario, &flags).as_str())
    );
    assert_nothing_left(&r);
}

/// The part of a 1,000-agent layout that fits on this machine: 256 agents, 128 per host,
/// placed by graph partition, end a short lockstep run with the sim's hash.
#[test]
fn two_hundred_fifty_six_agents_over_two_hosts_end_with_the_sims_hash() {
    need_netns!();
    let text = std::fs::read_to_string(root().join("deploy/scenarios/swarm-256.toml"))
        .expect("swarm-256.toml")
        + "\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/10.77.0.1:7447\"\nworld = true\nagent_count = 128\n\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7447\"\nagent_count = 128\n";
    let scenario = ScenarioFile::write("swarm-256", &text);
    let flags = ["--duration-s", "0.05"];
    let r = two_hosts(&scenario, &flags, &[]);
    assert!(r.out.status.success(), "{}", stderr(&r));
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["ticks"], 50);
    let on_b = s["hosts"]
        .as_array()
        .expect("hosts")
        .iter()
        .filter(|a| a["host"] == "b")
        .count();
    assert_eq!(on_b, 128);
    assert_eq!(
        s["final_state_hash"].as_str(),
        Some(sim_hash(&scenario, &flags).as_str())
    );
    assert_nothing_left(&r);
}

#[test]
fn with_the_link_down_nothing_arrives_and_the_error_names_the_host() {
    need_netns!();
    // Host b's end of the veth stays down: the hosts share no memory, so the world's host
    // hears nothing of b's agents and says which host it could not reach.
    let scenario = root().join("deploy/scenarios/paper-two-hosts.toml");
    let r = two_hosts(
        &scenario,
        &["--duration-s", "1"],
        &[("BRIDGE_OFF", "1"), ("VTOLFLOCK_CONNECT_TIMEOUT_S", "3")],
    );
    assert!(!r.out.status.success());
    let err = stderr(&r);
    assert!(
        err.contains("host \"b\" at tcp/10.77.0.2:7447 did not answer"),
        "{err}"
    );
    assert!(
        err.contains("host \"a\" at tcp/10.77.0.1:7447 did not answer"),
        "{err}"
    );
    assert_nothing_left(&r);
}

#[test]
fn a_partition_at_8_s_removes_the_far_agents_and_the_near_ones_hold_formation() {
    need_netns!();
    let scenario = variant(
        "partition",
        "liveness_deadline_ms = 500",
        "\n[[faults]]\nat_s = 8.0\nkind = \"partition\"\ntarget = \"host:b\"\n",
    );
    let r = two_hosts(&scenario, &["--duration-s", "11"], &[]);
    let err = stderr(&r);
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed", "{err}");
    let faults = s["faults"].as_array().expect("faults");
    let mut lost: Vec<u64> = faults
        .iter()
        .map(|f| f["agent_id"].as_u64().unwrap())
        .collect();
    lost.sort_unstable();
    assert_eq!(lost, vec![1, 3], "{faults:?}");
    for f in faults {
        assert_eq!(f["cause"], "frozen", "{f}");
        assert!(f["at_s"].as_f64().unwrap() >= 8.0, "{f}");
    }
    // The near triangle 2-4-5 is connected and holds its shape.
    assert!(
        s["formation_error_final"].as_f64().unwrap() < 1e-3,
        "{}",
        s["formation_error_final"]
    );
    // The far host lost the world and stopped its agents fail-safe; it ended too.
    assert!(err.contains("lost the world's host \"a\""), "{err}");
    assert!(err.contains("[b] outcome        failed"), "{err}");
    assert_nothing_left(&r);
}

/// A cut shorter than the agent host's link deadline: the world removes the far agents as
/// frozen, and once the link is back they read their REMOVED samples and rejoin, as an
/// agent stopped and continued does; the far host ends with the run, not fail-safe.
#[test]
fn after_a_one_second_partition_the_far_agents_rejoin() {
    need_netns!();
    let scenario = variant(
        "partition-back",
        "liveness_deadline_ms = 500\nlink_deadline_ms = 10000",
        "\n[[faults]]\nat_s = 8.0\nkind = \"partition\"\ntarget = \"host:b\"\nduration_s = 1.0\n",
    );
    let r = two_hosts(&scenario, &["--duration-s", "20"], &[]);
    let err = stderr(&r);
    assert!(r.out.status.success(), "{err}");
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed", "{err}");
    let events: Vec<(u64, String, f64)> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .map(|f| {
            (
                f["agent_id"].as_u64().unwrap(),
                f["cause"].as_str().unwrap().to_string(),
                f["at_s"].as_f64().unwrap(),
            )
        })
        .collect();
    for id in [1, 3] {
        let of = |cause: &str| {
            events
                .iter()
                .find(|(a, c, _)| *a == id && c == cause)
                .map(|e| e.2)
        };
        let frozen = of("frozen").unwrap_or_else(|| panic!("agent {id} not lost: {events:?}"));
        let back = of("rejoined").unwrap_or_else(|| panic!("agent {id} not back: {events:?}"));
        assert!(frozen >= 8.0 && (9.0..12.0).contains(&back), "{events:?}");
    }
    // Back in formation after the rejoin's transient (as after a stop and continue).
    assert!(
        s["formation_error_final"].as_f64().unwrap() < 1e-3,
        "{}",
        s["formation_error_final"]
    );
    let last = s["faults"]
        .as_array()
        .and_then(|f| f.last())
        .expect("events");
    assert_eq!(
        last["survivors"].as_array().map(Vec::len),
        Some(5),
        "the whole flock is back: {last}"
    );
    assert!(err.contains("link back"), "{err}");
    assert!(err.contains("[b] outcome        completed"), "{err}");
    assert_nothing_left(&r);
}

/// A crashed bridge is a cut link: SIGKILL of host b's bridge mid-run. Its agents lose their
/// stand-in world and stop fail-safe, its launcher reports the bridge's death; the world's
/// host removes agents 1 and 3 as frozen and flies on; nothing is left on either host.
#[test]
fn a_killed_bridge_loses_the_far_agents_and_both_hosts_end_clean() {
    need_netns!();
    let scenario = variant("kill-bridge", "liveness_deadline_ms = 500", "");
    let r = two_hosts(
        &scenario,
        // Long enough that the kill lands mid-run on a fast machine too; with the far
        // agents out the near three run the rest in a few seconds.
        &["--duration-s", "120"],
        &[("KILL_BRIDGE_AFTER_S", "2")],
    );
    let err = stderr(&r);
    assert!(r.out.status.success(), "{err}");
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed", "{err}");
    let mut lost: Vec<(u64, String)> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .map(|f| {
            (
                f["agent_id"].as_u64().unwrap(),
                f["cause"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    lost.sort();
    assert_eq!(
        lost,
        vec![(1, "frozen".into()), (3, "frozen".into())],
        "{err}"
    );
    assert!(err.contains("killing host b's bridge"), "{err}");
    assert!(
        err.contains("[b] outcome        failed: the bridge was killed by SIGKILL"),
        "{err}"
    );
    assert!(err.contains("agents stopped fail-safe"), "{err}");
    assert_nothing_left(&r);
}

/// Whether this kernel has the netem qdisc (some VM kernels are built without it).
fn netem_missing() -> Option<String> {
    let ns = format!("vtf-netem-{}", std::process::id());
    let _ = Command::new("ip").args(["netns", "add", &ns]).output();
    let out = Command::new("ip")
        .args([
            "netns", "exec", &ns, "tc", "qdisc", "add", "dev", "lo", "root", "netem",
        ])
        .args(["delay", "2ms"])
        .output();
    let _ = Command::new("ip").args(["netns", "del", &ns]).output();
    match out {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Err(e) => Some(format!("no `tc`: {e}")),
    }
}

#[test]
fn real_time_at_100_hz_over_a_2_ms_link_crosses_every_tick() {
    need_netns!();
    // 2 ms each way: `tc netem` on both ends of the veth where the kernel has it, and the
    // scenario's own link delay fault (the bridge holds every batch 2 ms each way) always,
    // so the test means the same on a kernel without netem.
    let text = std::fs::read_to_string(root().join("deploy/scenarios/paper-realtime.toml"))
        .expect("paper-realtime.toml")
        + "\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/10.77.0.1:7447\"\nagents = [1, 2, 3]\n\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7447\"\nagents = [4, 5]\n"
        + "\n[[faults]]\nat_s = 0.0\nkind = \"delay\"\ntarget = \"host:b\"\ndelay_ms = 2\n";
    let scenario = ScenarioFile::write("realtime", &text);
    let netem: &[(&str, &str)] = match netem_missing() {
        None => &[("NETEM_DELAY_MS", "2")],
        Some(why) => {
            eprintln!("no tc netem here ({why}); the bridge's delay fault alone adds the 2 ms");
            &[]
        }
    };
    let r = two_hosts(&scenario, &["--rate-hz", "100", "--duration-s", "3"], netem);
    let err = stderr(&r);
    assert!(r.out.status.success(), "{err}");
    let s = r.summary.as_ref().expect("summary");
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["mode"], "realtime");
    // Every batch is held 2 ms on each way: no sense-to-command round trip over the link can
    // be shorter than 4 ms, and the bridge measured it as its own hop.
    let rt = &s["bridge"]["round_trip"];
    assert!(rt["count"].as_u64().unwrap() > 100, "{rt}");
    assert!(rt["p50_us"].as_f64().unwrap() >= 4000.0, "{rt}");
    assert!(s["bridge"]["network"]["p50_us"].as_f64().unwrap() >= 2000.0);
    // ... and the world's latency histograms carry it as a hop of their own.
    assert!(
        s["latency"]["network"]["p50_us"].as_f64().unwrap() >= 2000.0,
        "{s}"
    );
    assert!(s["latency"]["command"]["count"].as_u64().unwrap() > 0);
    assert_nothing_left(&r);
}

#[test]
fn the_interface_taken_down_mid_run_loses_the_far_agents_and_both_hosts_end_clean() {
    need_netns!();
    // Host b's veth goes down 2 s (wall) into the run: no fault scripted, a real cut.
    let scenario = variant("cut", "liveness_deadline_ms = 500", "");
    let r = two_hosts(&scenario, &["--duration-s", "30"], &[("CUT_AFTER_S", "2")]);
    let err = stderr(&r);
    let s = r.summary.as_ref().expect("world host's summary");
    assert_eq!(s["outcome"], "completed", "{err}");
    let mut lost: Vec<u64> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .map(|f| f["agent_id"].as_u64().unwrap())
        .collect();
    lost.sort_unstable();
    assert_eq!(lost, vec![1, 3], "{}", s["faults"]);
    assert!(s["formation_error_final"].as_f64().unwrap() < 1e-3);
    assert!(err.contains("lost the world's host \"a\""), "{err}");
    assert!(err.contains("[b] outcome        failed"), "{err}");
    assert_nothing_left(&r);
}

#[test]
fn sigterm_to_the_script_stops_both_hosts_and_leaves_nothing() {
    need_netns!();
    // A 120 s run stopped a few seconds in: the script hands the signal to both hosts'
    // launchers (its own wrappers would die of it and leave them running), and each stops
    // its processes and empties its namespace before the script exits.
    let dir = scratch("sigterm");
    let leftovers = dir.join("leftovers");
    // A path of this test's own, so that the launchers it started can be told from the other
    // tests' (they run in parallel).
    let scenario = variant("sigterm", "", "");
    let mut child = Command::new(root().join("deploy/two-hosts.sh"))
        .current_dir(root())
        .arg(&scenario)
        .args(["--duration-s", "120"])
        .env("VTOLFLOCK", BIN)
        .env("LEFTOVERS", &leftovers)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("two-hosts.sh starts");
    let script = child.id();
    // Once the world's host is ticking (its launcher says so on stderr), not during start-up.
    let (ticking, seen) = std::sync::mpsc::channel();
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains("ticking") {
                let _ = ticking.send(());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let started = seen.recv_timeout(std::time::Duration::from_secs(120));
    std::thread::sleep(std::time::Duration::from_millis(500));
    // SAFETY: a signal to the child this test started, by its pid.
    assert_eq!(unsafe { libc::kill(script as i32, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().expect("the script ends");
    let err = reader.join().expect("stderr reader");
    assert!(started.is_ok(), "the world's host never ticked: {err}");
    assert_eq!(out.status.code(), Some(130), "{err}");
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(
        summary.contains("outcome        interrupted"),
        "{summary}\n{err}"
    );
    let left = std::fs::read_to_string(&leftovers).unwrap_or_default();
    assert_nothing_left(&TwoHosts {
        out,
        summary: None,
        leftovers: left,
    });
    let netns = Command::new("ip")
        .args(["netns", "list"])
        .output()
        .expect("ip");
    let netns = String::from_utf8_lossy(&netns.stdout);
    assert!(
        !netns.contains(&format!("-{script}")),
        "namespaces left: {netns}"
    );
    // No launcher of this script is left: none runs this test's scenario file.
    let ps = Command::new("pgrep")
        .args([
            "-f",
            &format!("run {} .*--host", regex_escape(&scenario.to_string_lossy())),
        ])
        .output()
        .expect("pgrep");
    assert!(
        ps.stdout.is_empty(),
        "launchers left: {}",
        String::from_utf8_lossy(&ps.stdout)
    );
}

/// `s` as a literal in an extended regular expression.
fn regex_escape(s: &str) -> String {
    s.chars()
        .flat_map(|c| {
            let special = "\\.+*?()|[]{}^$".contains(c);
            special
                .then_some('\\')
                .into_iter()
                .chain(std::iter::once(c))
        })
        .collect()
}
