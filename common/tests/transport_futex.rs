//! The futex service type ([`IpcFutex`]) across real processes: what works, what does not,
//! and what it leaves on disk. The other side of each exchange is this test binary run
//! again as a child (`CHILD_ENV` names its part), so every port lives in another process.

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use vtolflock_common::events::Signal;
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::services::{self, EventPorts, Ipc, IpcFutex, ServiceError, Sizing};

/// Set in a child: which part to play.
const CHILD_ENV: &str = "VTF_TRANSPORT_TEST_CHILD";
/// Set in a child: the run id of the parent's namespace.
const RUN_ENV: &str = "VTF_TRANSPORT_TEST_RUN";
/// Samples (and notifications) the publishing child sends.
const SAMPLES: u64 = 200;
const DATA: &str = "vtolflock/test/data";

#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("vtolflock::test::Datum")]
#[repr(C)]
struct Datum {
    seq: u64,
    pid: u32,
    _pad: u32,
}

fn sizing() -> Sizing {
    Sizing {
        agents: 1,
        max_degree: 0,
    }
}

fn data_service(node: &Node<IpcFutex>) -> services::PubSub<IpcFutex, Datum> {
    let name: ServiceName = DATA.try_into().expect("service name");
    node.service_builder(&name)
        .publish_subscribe::<Datum>()
        .subscriber_max_buffer_size(SAMPLES as usize + 1)
        .open_or_create()
        .expect("data service")
}

/// Aborts the whole test binary if a test hangs (a lost wake-up would block forever).
struct Watchdog(std::sync::mpsc::Sender<()>);

impl Watchdog {
    fn new(what: &'static str, limit: Duration) -> Self {
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        std::thread::spawn(move || {
            if rx.recv_timeout(limit) == Err(std::sync::mpsc::RecvTimeoutError::Timeout) {
                eprintln!("{what}: no progress within {limit:?}");
                std::process::abort();
            }
        });
        Self(tx)
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        let _ = self.0.send(());
    }
}

/// A namespace and the children playing in it; `Drop` kills (by pid) and reaps the
/// children and removes the namespace, pass or fail.
struct Scene {
    run: RunId,
    children: Vec<Child>,
}

impl Scene {
    fn new() -> Self {
        let run = RunId::fresh();
        run.create_dir().expect("run dir");
        Self {
            run,
            children: Vec::new(),
        }
    }

    fn spawn(&mut self, part: &str) -> usize {
        let exe = std::env::current_exe().expect("test binary");
        let child = Command::new(exe)
            .args([
                "child_process",
                "--exact",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, part)
            .env(RUN_ENV, self.run.as_str())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("spawn child");
        self.children.push(child);
        self.children.len() - 1
    }

    fn pid(&self, child: usize) -> i32 {
        self.children[child].id() as i32
    }

    /// Waits for the child to exit (up to `limit`); how it ended.
    fn wait(&mut self, child: usize, limit: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + limit;
        loop {
            if let Ok(Some(st)) = self.children[child].try_wait() {
                return Some(st);
            }
            if Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// This run's files in `/dev/shm` and under its directory, for inspection.
    fn files(&self) -> (Vec<String>, Vec<PathBuf>) {
        let shm = std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.contains(&self.run.shm_prefix()))
                    .collect()
            })
            .unwrap_or_default();
        let mut root = Vec::new();
        let mut stack = vec![self.run.dir()];
        while let Some(dir) = stack.pop() {
            for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    root.push(p);
                }
            }
        }
        (shm, root)
    }
}

impl Drop for Scene {
    fn drop(&mut self) {
        for c in &mut self.children {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
        let _ = self.run.remove_all();
    }
}

/// Waits on `listener` (timed waits, `slice` each) until `done` says so or `limit` passes;
/// counts every activation by id.
fn collect(
    listener: &Listener<IpcFutex>,
    counts: &mut BTreeMap<usize, u64>,
    slice: Duration,
    limit: Duration,
    mut done: impl FnMut(&BTreeMap<usize, u64>) -> bool,
) -> bool {
    let deadline = Instant::now() + limit;
    while !done(counts) {
        if Instant::now() > deadline {
            return false;
        }
        services::wait_events(
            listener,
            |e| *counts.entry(e.id.as_value()).or_default() += e.count,
            slice,
            "test listener",
        )
        .expect("timed wait");
    }
    true
}

/// The child side: `publish` sends [`SAMPLES`] samples, each with a notification of id
/// `seq mod (MAX_ID + 1)`; `hold` announces itself with Ready and sleeps until killed;
/// `block` waits in `blocking_wait` until SIGTERM ends the wait, then exits with 42.
#[test]
fn child_process() {
    let Ok(part) = std::env::var(CHILD_ENV) else {
        return;
    };
    let run = RunId::parse(&std::env::var(RUN_ENV).expect("run id")).expect("run id");
    let node = services::node::<IpcFutex>(&run, Role::Agent(0)).expect("child node");
    let wake = services::world_wake(&node, sizing()).expect("world wake");
    let notifier = wake.notifier_builder().create().expect("notifier");
    match part.as_str() {
        "publish" => {
            let publisher = data_service(&node)
                .publisher_builder()
                .create()
                .expect("publisher");
            for seq in 0..SAMPLES {
                publisher
                    .send_copy(Datum {
                        seq,
                        pid: std::process::id(),
                        _pad: 0,
                    })
                    .expect("send");
                let id = seq as usize % (Signal::MAX_ID + 1);
                notifier
                    .notify_with_custom_event_id(EventId::new(id))
                    .expect("notify");
            }
            std::process::exit(0);
        }
        "hold" => {
            notifier
                .notify_with_custom_event_id(Signal::Ready.id())
                .expect("notify");
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
        "block" => {
            let listener = services::agent_wake(&node, sizing(), 0)
                .expect("agent wake")
                .listener_builder()
                .create()
                .expect("listener");
            // iceoryx2 installs its SIGINT/SIGTERM handler on the first `Node::wait`, not at
            // node creation; without it SIGTERM simply kills the process.
            let _ = node.wait(Duration::ZERO);
            // A signal interrupts a wait only in the thread it is delivered to, and this
            // process is a test harness whose main thread is not this one: tell the parent
            // which thread to signal (a role process waits on its main thread).
            // SAFETY: gettid has no preconditions.
            let tid = unsafe { libc::gettid() };
            std::fs::write(run.dir().join("block.tid"), tid.to_string()).expect("tid file");
            notifier
                .notify_with_custom_event_id(Signal::Ready.id())
                .expect("notify");
            let woken =
                services::block_events(&listener, |_| {}, "agent wake").expect("blocking wait");
            assert_eq!(woken, services::Woken::Signal);
            assert!(
                node.wait(Duration::ZERO).is_err(),
                "woke without a termination request"
            );
            std::process::exit(42);
        }
        other => panic!("unknown part {other}"),
    }
}

#[test]
fn samples_and_every_event_id_cross_processes() {
    let _w = Watchdog::new("samples_and_every_event_id", Duration::from_secs(60));
    let mut scene = Scene::new();
    let node = services::node::<IpcFutex>(&scene.run, Role::World).expect("node");
    let subscriber = data_service(&node)
        .subscriber_builder()
        .create()
        .expect("subscriber");
    let listener = services::world_wake(&node, sizing())
        .expect("world wake")
        .listener_builder()
        .create()
        .expect("listener");
    let child = scene.spawn("publish");
    // The first wake-up through a futex sleep; the rest with timed waits.
    let mut counts = BTreeMap::new();
    let woken = services::block_events(
        &listener,
        |e| *counts.entry(e.id.as_value()).or_default() += e.count,
        "world wake",
    )
    .expect("blocking wait");
    assert!(
        matches!(woken, services::Woken::Events(n) if n > 0),
        "{woken:?}"
    );
    assert!(!counts.is_empty(), "woke without an event");
    let all = collect(
        &listener,
        &mut counts,
        Duration::from_millis(50),
        Duration::from_secs(20),
        |c| c.values().sum::<u64>() == SAMPLES,
    );
    assert!(all, "events by id: {counts:?}");
    // Every id 0..=MAX_ID arrived, as often as it was sent.
    for id in 0..=Signal::MAX_ID {
        let sent = (0..SAMPLES)
            .filter(|s| *s as usize % (Signal::MAX_ID + 1) == id)
            .count() as u64;
        assert_eq!(
            counts.get(&id).copied().unwrap_or(0),
            sent,
            "id {id}: {counts:?}"
        );
    }
    let mut seqs = Vec::new();
    while let Some(s) = subscriber.receive().expect("receive") {
        assert_eq!(s.payload().pid as i32, scene.pid(child));
        seqs.push(s.payload().seq);
    }
    assert_eq!(seqs, (0..SAMPLES).collect::<Vec<_>>());
    let status = scene
        .wait(child, Duration::from_secs(10))
        .expect("child ended");
    assert_eq!(status.code(), Some(0), "{status}");

    // Nothing more: try_wait returns at once with nothing, so do the zero and short timeouts.
    let mut extra = 0;
    assert_eq!(listener.try_wait(|_| extra += 1).expect("try_wait"), 0);
    let started = Instant::now();
    assert_eq!(
        listener
            .timed_wait(|_| extra += 1, Duration::ZERO)
            .expect("zero timeout"),
        0
    );
    assert!(
        started.elapsed() < Duration::from_secs(1),
        "{:?}",
        started.elapsed()
    );
    let started = Instant::now();
    assert_eq!(
        listener
            .timed_wait(|_| extra += 1, Duration::from_millis(50))
            .expect("timed wait"),
        0
    );
    let waited = started.elapsed();
    assert!(
        waited >= Duration::from_millis(50) && waited < Duration::from_secs(5),
        "{waited:?}"
    );
    assert_eq!(extra, 0);

    // Files: the run's prefix on every shm file, no named semaphore, no event socket.
    let (shm, root) = scene.files();
    eprintln!("futex run: /dev/shm: {shm:?}\nrun dir: {root:?}");
    assert!(
        shm.iter().all(|f| f.starts_with(&scene.run.shm_prefix())),
        "{shm:?}"
    );
    assert!(!shm.iter().any(|f| f.starts_with("sem.")), "{shm:?}");
    assert!(
        !root
            .iter()
            .any(|p| p.extension().is_some_and(|e| e == "event")),
        "{root:?}"
    );
    drop((subscriber, listener, node));
    let run = scene.run.clone();
    drop(scene);
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

#[test]
fn a_killed_notifier_is_reported_dead_and_its_port_freed_by_cleanup() {
    let _w = Watchdog::new("a_killed_notifier", Duration::from_secs(60));
    let mut scene = Scene::new();
    let node = services::node::<IpcFutex>(&scene.run, Role::World).expect("node");
    let wake = services::world_wake(&node, sizing()).expect("world wake");
    let listener = wake.listener_builder().create().expect("listener");
    let child = scene.spawn("hold");
    let mut counts = BTreeMap::new();
    let ready = Signal::Ready.id().as_value();
    assert!(
        collect(
            &listener,
            &mut counts,
            Duration::from_millis(50),
            Duration::from_secs(20),
            |c| { c.contains_key(&ready) }
        ),
        "no Ready from the child: {counts:?}"
    );
    // Fill the service's notifier slots beside the child's.
    let mut ours = Vec::new();
    let full = loop {
        match wake.notifier_builder().create() {
            Ok(n) => ours.push(n),
            Err(e) => break e,
        }
        assert!(ours.len() < 64, "no notifier limit");
    };
    assert_eq!(
        full,
        iceoryx2::port::notifier::NotifierCreateError::ExceedsMaxSupportedNotifiers
    );
    // SAFETY: the pid of our own unreaped child.
    assert_eq!(unsafe { libc::kill(scene.pid(child), libc::SIGKILL) }, 0);
    let status = scene
        .wait(child, Duration::from_secs(10))
        .expect("child ended");
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&status),
        Some(libc::SIGKILL)
    );
    // Dead, but its port is held until someone cleans up.
    assert!(wake.notifier_builder().create().is_err());
    counts.clear();
    let dead = Signal::NotifierDead.id().as_value();
    let mut extra = 0;
    listener.try_wait(|_| extra += 1).expect("try_wait");
    assert_eq!(extra, 0, "a dead event before the cleanup");
    let cleaned = node.try_cleanup_dead_nodes();
    assert_eq!(cleaned.cleanups, 1, "{cleaned:?}");
    assert!(
        collect(
            &listener,
            &mut counts,
            Duration::from_millis(20),
            Duration::from_secs(5),
            |c| { c.contains_key(&dead) }
        ),
        "no NotifierDead after the cleanup: {counts:?}"
    );
    assert!(
        wake.notifier_builder().create().is_ok(),
        "the dead port was not freed"
    );
}

#[test]
fn a_termination_signal_ends_a_blocking_wait() {
    let _w = Watchdog::new("a_termination_signal", Duration::from_secs(60));
    let mut scene = Scene::new();
    let node = services::node::<IpcFutex>(&scene.run, Role::World).expect("node");
    let listener = services::world_wake(&node, sizing())
        .expect("world wake")
        .listener_builder()
        .create()
        .expect("listener");
    let child = scene.spawn("block");
    let mut counts = BTreeMap::new();
    let ready = Signal::Ready.id().as_value();
    assert!(collect(
        &listener,
        &mut counts,
        Duration::from_millis(50),
        Duration::from_secs(20),
        |c| c.contains_key(&ready)
    ));
    let tid: i32 = std::fs::read_to_string(scene.run.dir().join("block.tid"))
        .expect("tid file")
        .parse()
        .expect("tid");
    // Again and again: the first may land before the child is inside sem_wait.
    let deadline = Instant::now() + Duration::from_secs(10);
    let code = loop {
        // SAFETY: a thread of our own unreaped child.
        unsafe { libc::syscall(libc::SYS_tgkill, scene.pid(child), tid, libc::SIGTERM) };
        if let Some(status) = scene.wait(child, Duration::from_millis(100)) {
            eprintln!("blocking child ended: {status}");
            break status.code();
        }
        if Instant::now() > deadline {
            break None;
        }
    };
    assert_eq!(code, Some(42), "the blocking wait did not end on SIGTERM");
}

/// Two runs with the same service names do not see each other's nodes or notifications.
#[test]
fn runs_stay_isolated() {
    let a = Scene::new();
    let b = Scene::new();
    let node_a = services::node::<IpcFutex>(&a.run, Role::World).expect("node a");
    let node_b = services::node::<IpcFutex>(&b.run, Role::Agent(0)).expect("node b");
    let listener = services::world_wake(&node_a, sizing())
        .expect("a")
        .listener_builder()
        .create()
        .expect("listener");
    let notifier = services::world_wake(&node_b, sizing())
        .expect("b")
        .notifier_builder()
        .create()
        .expect("notifier");
    assert_eq!(
        notifier.notify().expect("notify"),
        0,
        "b's notifier reached a listener"
    );
    let mut seen = 0;
    listener
        .timed_wait(|_| seen += 1, Duration::from_millis(20))
        .expect("wait");
    assert_eq!(seen, 0);
    let mut names = Vec::new();
    let _ = Node::<IpcFutex>::list(node_a.config(), |state| {
        if let NodeState::Alive(v) = &state {
            use iceoryx2::node::NodeView;
            if let Some(d) = v.details() {
                names.push(d.name().as_str().to_string());
            }
        }
        CallbackProgression::Continue
    });
    assert_eq!(names, vec!["world".to_string()]);
    assert_eq!(services::node_pid(&node_b, Role::World), None);
    drop((listener, notifier, node_a, node_b));
    let (ra, rb) = (a.run.clone(), b.run.clone());
    drop((a, b));
    assert!(ra.leftovers().is_empty() && rb.leftovers().is_empty());
}

/// The compile-fail example in `vtolflock_common::transport` is the same function with
/// [`IpcFutex`]: here it compiles and attaches, so only the event type stops it there.
#[test]
fn a_datagram_listener_attaches_to_a_waitset() -> Result<(), ServiceError> {
    let scene = Scene::new();
    let node = services::node::<Ipc>(&scene.run, Role::World)?;
    let listener = services::world_wake(&node, sizing())?.listener()?;
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .expect("datagram waitset");
    let guard = waitset.attach_notification(&listener);
    assert!(guard.as_ref().err().is_none(), "{:?}", guard.as_ref().err());
    // A WaitSet of the futex type exists, and serves timers, just no futex listener.
    let futex_waitset = WaitSetBuilder::new()
        .create::<IpcFutex>()
        .expect("futex waitset");
    let interval = futex_waitset
        .attach_interval(Duration::from_millis(1))
        .expect("interval");
    let mut ticked = false;
    futex_waitset
        .wait_and_process_once_with_timeout(
            |id| {
                ticked |= id.has_event_from(&interval);
                CallbackProgression::Stop
            },
            Duration::from_secs(2),
        )
        .expect("waitset");
    assert!(ticked);
    Ok(())
}

/// A timed wait on the futex type sleeps in the kernel: it costs next to no CPU while nothing
/// arrives (iceoryx2-cal's semaphore event spent 4–5 ms of CPU on a 20 ms wait here, yielding
/// in a loop). The figures of both kinds are printed (`cargo test -- --nocapture`).
#[test]
fn a_timed_wait_sleeps_in_the_kernel() {
    fn thread_cpu() -> Duration {
        let mut t = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: a valid timespec out-pointer.
        unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
        Duration::new(t.tv_sec as u64, t.tv_nsec as u32)
    }
    let scene = Scene::new();
    let futex = services::node::<IpcFutex>(&scene.run, Role::World).expect("node");
    let datagram = services::node::<Ipc>(&scene.run, Role::Planner).expect("node");
    let fl = services::planner_wake(&futex)
        .expect("futex planner wake")
        .listener_builder()
        .create()
        .expect("futex listener");
    let scene2 = Scene::new();
    let datagram2 = services::node::<Ipc>(&scene2.run, Role::World).expect("node");
    let dl = services::planner_wake(&datagram2)
        .expect("datagram planner wake")
        .listener_builder()
        .create()
        .expect("datagram listener");
    drop(datagram);
    for wait in [
        Duration::from_millis(1),
        Duration::from_millis(20),
        Duration::from_millis(100),
    ] {
        let (c0, t0) = (thread_cpu(), Instant::now());
        fl.timed_wait(|_| {}, wait).expect("futex wait");
        let (futex_cpu, futex_wall) = (thread_cpu() - c0, t0.elapsed());
        let (c0, t0) = (thread_cpu(), Instant::now());
        dl.timed_wait(|_| {}, wait).expect("datagram wait");
        let (dgram_cpu, dgram_wall) = (thread_cpu() - c0, t0.elapsed());
        eprintln!(
            "timed_wait({wait:?}) with nothing: futex {futex_cpu:?} CPU in {futex_wall:?}; datagram {dgram_cpu:?} CPU in {dgram_wall:?}"
        );
        assert!(
            futex_wall >= wait,
            "returned early: {futex_wall:?} < {wait:?}"
        );
        assert!(
            futex_cpu < Duration::from_millis(2),
            "a {wait:?} timed wait spent {futex_cpu:?} of CPU"
        );
    }
}
