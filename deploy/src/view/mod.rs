//! The live view: one page on localhost (its HTML, script and style are in the binary: no
//! CDN), fed by Server-Sent Events at [`FRAME_HZ`].
//!
//! Threads, none of which the run waits for:
//! - a reader subscribes to the world's snapshot service (history 1, buffer 1, safe
//!   overflow: the world overwrites, never waits) and keeps the newest as JSON;
//! - an acceptor serves `GET /` (the page), `/scenario` (ids, offsets, edges, the map),
//!   `/state` (the newest snapshot), `/events` (the stream);
//! - one thread per stream writes the newest snapshot at most [`FRAME_HZ`] times a second.
//!   A slow browser blocks only its own thread, on its own socket, and skips to the newest
//!   frame when it can write again: it loses frames, the run loses nothing.
//!
//! HTTP is hand-written on `std::net` (a request line and headers in, a response out): four
//! GET routes need no framework, and a crate (tiny_http, axum) would add threads or an async
//! runtime and their build time for nothing we use.

use anyhow::{Context, Result};
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use vtolflock_common::messages::{
    RunPhase, SNAPSHOT_AGENTS, SNAPSHOT_EVENTS, SNAPSHOT_FLAG_REFERENCE, SNAPSHOT_FLAG_SCAN,
    SNAPSHOT_FLAG_WAYPOINT, SNAPSHOT_PLANNER, SnapshotMsg,
};
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::services::{self, PubSubPorts};
use vtolflock_common::transport::{Ipc, IpcFutex, TransportKind, TransportService};
use vtolflock_world::record::snapshot::cause_name;

/// Frames per second of the stream.
pub const FRAME_HZ: u64 = 25;
const PAGE: &str = include_str!("page.html");

/// The newest snapshot as JSON, with a sequence number; `ended` once the run is over.
#[derive(Default)]
struct Latest {
    seq: u64,
    json: String,
    ended: bool,
    /// Every event seen, for agents' states and the page's list.
    events: Vec<serde_json::Value>,
    events_seen: u32,
}

/// A running view: dropped, it stops its threads and joins them.
pub struct ViewServer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl ViewServer {
    /// Serves the view of run `run` (scenario `s`) on `addr` (port 0: any free one).
    ///
    /// # Errors
    /// The address cannot be bound.
    pub fn start(run: &RunId, s: &Scenario, addr: SocketAddr) -> Result<Self> {
        let listener =
            TcpListener::bind(addr).with_context(|| format!("`--view-addr`: binding {addr}"))?;
        let addr = listener.local_addr()?;
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let latest = Arc::new(Mutex::new(Latest::default()));
        let statics = Arc::new(scenario_json(s).to_string());
        let mut threads = Vec::new();
        {
            let (run, stop, latest) = (run.clone(), stop.clone(), latest.clone());
            let ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
            let kind = s.transport.kind;
            threads.push(
                std::thread::Builder::new()
                    .name("view-reader".into())
                    .spawn(move || match kind {
                        TransportKind::Ipc => read_snapshots::<Ipc>(&run, &ids, &stop, &latest),
                        TransportKind::IpcFutex => {
                            read_snapshots::<IpcFutex>(&run, &ids, &stop, &latest);
                        }
                    })?,
            );
        }
        {
            let stop = stop.clone();
            threads.push(
                std::thread::Builder::new()
                    .name("view-http".into())
                    .spawn(move || accept(&listener, &stop, &latest, &statics))?,
            );
        }
        Ok(Self {
            addr,
            stop,
            threads,
        })
    }

    #[must_use]
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// Waits until the run is over (the reader saw the end), or `stop` is set.
    pub fn wait_for_end(&self, interrupted: &dyn Fn() -> bool) {
        while !self.stop.load(Ordering::Relaxed) && !interrupted() {
            std::thread::sleep(Duration::from_millis(100));
            if self.threads.first().is_some_and(|t| t.is_finished()) {
                // The reader ends with the run; give the streams a moment to say so.
                std::thread::sleep(Duration::from_millis(500));
                return;
            }
        }
    }
}

impl Drop for ViewServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// What the page draws that does not change: ids, offsets, edges, the map.
fn scenario_json(s: &Scenario) -> serde_json::Value {
    let map = s.mission.as_ref().and_then(|m| {
        let g = m.load_map().ok()?;
        let blocked: String = g
            .blocked_flags()
            .iter()
            .map(|&b| if b { '1' } else { '0' })
            .collect();
        Some(serde_json::json!({
            "width": g.width(), "height": g.height(), "resolution_m": g.resolution_m(),
            "origin": [g.origin_m().x, g.origin_m().y], "blocked": blocked,
        }))
    });
    serde_json::json!({
        "name": s.name,
        "rate_hz": s.rate_hz,
        "duration_s": s.duration_s,
        "mode": s.mode.as_str(),
        "ids": s.agents.iter().map(|a| a.id).collect::<Vec<_>>(),
        "offsets": s.agents.iter().map(|a| a.offset).collect::<Vec<_>>(),
        "edges": s.graph.edges(),
        "map": map,
        "goal": s.mission.as_ref().map(|m| m.goal),
    })
}

/// A snapshot as the page and `echo` read it.
#[must_use]
pub fn snapshot_json(m: &SnapshotMsg) -> serde_json::Value {
    let finite = |v: f64| v.is_finite().then_some(v);
    let n = (m.agents as usize).min(SNAPSHOT_AGENTS);
    let agents: Vec<serde_json::Value> = (0..n)
        .map(|i| {
            serde_json::json!({
                "id": m.ids[i], "x": m.pose[i][0], "y": m.pose[i][1], "theta": m.pose[i][2],
                "alive": m.is_alive(i),
            })
        })
        .collect();
    let shown = (m.events as usize).min(SNAPSHOT_EVENTS);
    let events: Vec<serde_json::Value> = (m.events as usize - shown..m.events as usize)
        .map(|e| {
            let slot = e % SNAPSHOT_EVENTS;
            serde_json::json!({
                "seq": e,
                "tick": m.event_tick[slot],
                "agent": (m.event_agent[slot] != SNAPSHOT_PLANNER).then_some(m.event_agent[slot]),
                "cause": cause_name(m.event_cause[slot]),
            })
        })
        .collect();
    let phase = match RunPhase::try_from(m.phase) {
        Ok(RunPhase::StartingUp) => "starting up",
        Ok(RunPhase::Ticking) => "ticking",
        _ => "finished",
    };
    let beams = (m.beam_count as usize).min(m.ranges.len());
    serde_json::json!({
        "tick": m.tick,
        "ticks_total": m.ticks_total,
        "t": m.sim_time_s,
        "phase": phase,
        "world_pid": m.pid,
        "real_time_factor": finite(m.real_time_factor),
        "tick_latency_us": finite(m.tick_latency_us),
        "formation_error": finite(m.formation_error_m),
        "centroid_error": finite(m.centroid_error_m),
        "velocity_disagreement": finite(m.velocity_disagreement_m_s),
        "reference": (m.flags & SNAPSHOT_FLAG_REFERENCE != 0).then_some(m.reference),
        "waypoint": (m.flags & SNAPSHOT_FLAG_WAYPOINT != 0).then_some(m.waypoint),
        "scan": (m.flags & SNAPSHOT_FLAG_SCAN != 0).then(|| serde_json::json!({
            "pose": m.scan_pose, "fov_rad": m.scan_fov_rad,
            "ranges": m.ranges[..beams].iter().map(|r| (f64::from(*r) * 1e3).round() / 1e3).collect::<Vec<_>>(),
        })),
        "agents": agents,
        "agents_alive": (0..n).filter(|&i| m.is_alive(i)).count(),
        "events_total": m.events,
        "events": events,
    })
}

fn read_snapshots<S: TransportService>(
    run: &RunId,
    ids: &[u32],
    stop: &AtomicBool,
    latest: &Mutex<Latest>,
) {
    let result = (|| -> Result<()> {
        let node = services::node::<S>(run, Role::Tool("view"))?;
        let sub = services::snapshot(&node)?.subscriber()?;
        let launcher = run.launcher_pid().unwrap_or(0);
        let period = Duration::from_millis(1000 / FRAME_HZ);
        while !stop.load(Ordering::Relaxed) {
            let mut newest = None;
            while let Ok(Some(s)) = sub.receive() {
                newest = Some(*s.payload());
            }
            if let Some(m) = newest {
                let mut j = snapshot_json(&m);
                let mut l = latest.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
                // Events the world logged since the last frame (the ring holds the newest).
                if let Some(evs) = j["events"].as_array() {
                    for e in evs {
                        if e["seq"]
                            .as_u64()
                            .is_some_and(|s| s >= u64::from(l.events_seen))
                        {
                            l.events.push(e.clone());
                        }
                    }
                }
                l.events_seen = m.events;
                j["events"] = serde_json::Value::Array(l.events.clone());
                // Agents' states: alive, lost, or rejoined (back after a loss).
                if let Some(agents) = j["agents"].as_array_mut() {
                    for a in agents.iter_mut() {
                        let id = a["id"].as_u64();
                        let last = l
                            .events
                            .iter()
                            .rev()
                            .find(|e| e["agent"].as_u64() == id)
                            .and_then(|e| e["cause"].as_str());
                        let state = match (a["alive"].as_bool(), last) {
                            (Some(false), _) => "lost",
                            (Some(true), Some("rejoined")) => "rejoined",
                            _ => "alive",
                        };
                        a["state"] = state.into();
                    }
                }
                let finished = j["phase"] == "finished";
                l.seq += 1;
                l.json = j.to_string();
                if finished {
                    l.ended = true;
                    return Ok(());
                }
            }
            if !services::pid_alive(launcher) || !run.dir().exists() {
                if let Ok(mut l) = latest.lock() {
                    l.ended = true;
                }
                return Ok(());
            }
            std::thread::sleep(period);
        }
        let _ = ids;
        Ok(())
    })();
    if let Err(e) = result {
        tracing::warn!("view: cannot read the run's snapshots: {e:#}");
        if let Ok(mut l) = latest.lock() {
            l.ended = true;
        }
    }
}

fn accept(
    listener: &TcpListener,
    stop: &Arc<AtomicBool>,
    latest: &Arc<Mutex<Latest>>,
    statics: &Arc<String>,
) {
    let mut streams: Vec<std::thread::JoinHandle<()>> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((conn, _)) => {
                let (stop, latest, statics) = (stop.clone(), latest.clone(), statics.clone());
                if let Ok(h) =
                    std::thread::Builder::new()
                        .name("view-conn".into())
                        .spawn(move || {
                            let _ = serve(conn, &stop, &latest, &statics);
                        })
                {
                    streams.push(h);
                }
                streams.retain(|h| !h.is_finished());
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    for h in streams {
        let _ = h.join();
    }
}

fn respond(conn: &mut TcpStream, status: &str, ctype: &str, body: &[u8]) -> std::io::Result<()> {
    write!(
        conn,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    conn.write_all(body)
}

fn serve(
    mut conn: TcpStream,
    stop: &AtomicBool,
    latest: &Mutex<Latest>,
    statics: &str,
) -> std::io::Result<()> {
    conn.set_nonblocking(false)?;
    conn.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut reader = BufReader::new(conn.try_clone()?);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    // Headers are read and ignored.
    let mut header = String::new();
    while reader.read_line(&mut header)? > 2 {
        header.clear();
    }
    let target = line.split_whitespace().nth(1).unwrap_or("/");
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let frames: Option<u64> = query
        .split('&')
        .find_map(|kv| kv.strip_prefix("frames="))
        .and_then(|n| n.parse().ok());
    if !line.starts_with("GET ") {
        return respond(
            &mut conn,
            "405 Method Not Allowed",
            "text/plain",
            b"GET only\n",
        );
    }
    match path {
        "/" | "/index.html" => respond(
            &mut conn,
            "200 OK",
            "text/html; charset=utf-8",
            PAGE.as_bytes(),
        ),
        "/scenario" => respond(&mut conn, "200 OK", "application/json", statics.as_bytes()),
        "/state" => {
            let body = latest.lock().map(|l| l.json.clone()).unwrap_or_default();
            let body = if body.is_empty() {
                "null".to_string()
            } else {
                body
            };
            respond(&mut conn, "200 OK", "application/json", body.as_bytes())
        }
        "/events" => stream(conn, stop, latest, frames),
        _ => respond(&mut conn, "404 Not Found", "text/plain", b"not found\n"),
    }
}

/// Server-Sent Events: `event: frame` with the newest snapshot, at most [`FRAME_HZ`] a
/// second, and `event: end` once the run is over. With `frames`: that many frames, then
/// `event: pause` and the stream closes (`/events?frames=N`, for a headless browser).
fn stream(
    mut conn: TcpStream,
    stop: &AtomicBool,
    latest: &Mutex<Latest>,
    frames: Option<u64>,
) -> std::io::Result<()> {
    let mut count = 0;
    conn.set_write_timeout(Some(Duration::from_secs(10)))?;
    write!(
        conn,
        "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nConnection: keep-alive\r\n\r\nretry: 1000\n\n"
    )?;
    let period = Duration::from_millis(1000 / FRAME_HZ);
    let mut sent = 0;
    let mut last_beat = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let (frame, ended) = match latest.lock() {
            Ok(l) => ((l.seq != sent).then(|| (l.seq, l.json.clone())), l.ended),
            Err(_) => (None, true),
        };
        if let Some((seq, json)) = frame {
            write!(conn, "event: frame\ndata: {json}\n\n")?;
            sent = seq;
            count += 1;
            if frames.is_some_and(|n| count >= n) {
                conn.write_all(b"event: pause\ndata: {}\n\n")?;
                return Ok(());
            }
            last_beat = Instant::now();
        } else if last_beat.elapsed() > Duration::from_secs(5) {
            conn.write_all(b": keep-alive\n\n")?;
            last_beat = Instant::now();
        }
        if ended {
            conn.write_all(b"event: end\ndata: {}\n\n")?;
            return Ok(());
        }
        std::thread::sleep(period);
    }
    Ok(())
}
