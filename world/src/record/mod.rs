//! Recording a run to MCAP, and the world's live snapshot.
//!
//! Both drivers of the [`WorldMachine`] (the world process and the in-process simulator) hand
//! every input through [`handle`], which calls the machine and then shows the [`Recorder`]
//! what went in, what came out and where the machine is now. The recorder only reads: a
//! lockstep run's hashes are the same with and without it. When a tick completes it writes,
//! from the machine's engine, the state hash of that tick (every tick) and, every k-th tick
//! (`--record-rate`, 50 Hz of simulated time by default), the view channels: the flock as a
//! `foxglove.SceneUpdate`, the poses, the reference, the states and errors and the world's
//! hop latencies. Laser frames, waypoints and fault events are written as they happen; the
//! map once. So `run --record` and `sim --record` of one scenario hold the same messages, but
//! for wall-time figures (latency, detection times) and the runner in the metadata.
//!
//! The file is written as it goes: chunks of at most [`CHUNK_BYTES`], zstd-compressed, and
//! each simulated second the open chunk is closed and flushed, so a run that is killed
//! leaves a file that reads up to its last second (`read::Recording` reads such a file to
//! its cut). At the end the summary section (indexes, statistics) is written.

pub mod read;
pub mod schema;
pub mod snapshot;

use crate::event_log::LoggedEvent;
use crate::protocol::{WorldAction, WorldError, WorldInput, WorldMachine};
use crate::report::RunReport;
use schema::ChannelDef;
use std::cell::Cell;
use std::fmt::Write as _;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::vehicle::VehicleState;

/// Uncompressed bytes of one chunk: small enough that compressing it (≈ 1 ms) is no
/// noticeable stall of a tick, large enough to compress well.
pub const CHUNK_BYTES: u64 = 256 * 1024;
/// The default rate of the view channels, Hz of simulated time.
pub const DEFAULT_VIEW_HZ: f64 = 50.0;
/// The metadata record's name.
pub const METADATA: &str = "vtolflock";
/// The attachment with the exact scenario (postcard, as the launcher hands it over).
pub const SCENARIO_ATTACHMENT: &str = "scenario.postcard";
/// More agents than this get no id labels in the scene (they would cover the flock).
const LABELLED_AGENTS: usize = 32;

/// How often the view channels are written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RecordRate {
    /// About this many frames per simulated second (every round(rate_hz / hz) ticks).
    Hz(f64),
    /// Every tick.
    Full,
}

impl RecordRate {
    /// Ticks between two view frames at `rate_hz`.
    #[must_use]
    pub fn every_ticks(self, rate_hz: f64) -> u64 {
        match self {
            Self::Full => 1,
            Self::Hz(hz) => ((rate_hz / hz).round() as u64).max(1),
        }
    }
}

impl std::fmt::Display for RecordRate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Full => f.write_str("full"),
            Self::Hz(hz) => write!(f, "{hz}"),
        }
    }
}

impl std::str::FromStr for RecordRate {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s == "full" {
            return Ok(Self::Full);
        }
        match s.parse::<f64>() {
            Ok(hz) if hz > 0.0 && hz <= 100_000.0 => Ok(Self::Hz(hz)),
            _ => Err(format!(
                "must be `full` or a rate inside (0, 100000] Hz, got {s:?}"
            )),
        }
    }
}

/// What a recording is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    pub path: PathBuf,
    pub rate: RecordRate,
    /// Start a new file once one holds this many bytes (`--record-split-mb`).
    pub split_bytes: Option<u64>,
    /// `processes` or `in-process`.
    pub runner: String,
}

impl RecordOptions {
    /// The arguments that hand these options to a world process.
    #[must_use]
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--record".into(),
            self.path.display().to_string(),
            "--record-rate".into(),
            self.rate.to_string(),
        ];
        if let Some(b) = self.split_bytes {
            a.push("--record-split-mb".into());
            a.push(format!("{}", b as f64 / 1e6));
        }
        a
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create the recording {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write the recording {path}: {detail}")]
    Write { path: PathBuf, detail: String },
}

/// The path of part `part` of a split recording: `run.mcap`, `run-001.mcap`, ...
#[must_use]
pub fn part_path(path: &Path, part: u32) -> PathBuf {
    if part == 0 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let ext = path
        .extension()
        .map_or_else(|| "mcap".into(), |s| s.to_string_lossy().into_owned());
    path.with_file_name(format!("{stem}-{part:03}.{ext}"))
}

/// A file that counts how far it has been written (for `--record-split-mb`).
struct Counted {
    inner: BufWriter<std::fs::File>,
    pos: u64,
    end: Rc<Cell<u64>>,
}

impl Write for Counted {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        if self.pos > self.end.get() {
            self.end.set(self.pos);
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for Counted {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        Ok(self.pos)
    }
}

/// One open file of the recording.
struct Part {
    writer: mcap::Writer<Counted>,
    path: PathBuf,
    channels: [u16; schema::ALL.len()],
    bytes: Rc<Cell<u64>>,
}

/// FNV-1a 64 over the bit patterns of (id, x, y, θ, vx, vy, ω) of every state, in id order:
/// [`RunReport::final_state_hash`] of the same states.
#[must_use]
pub fn state_hash(ids: &[u32], states: &[VehicleState]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for (id, s) in ids.iter().zip(states) {
        eat(&id.to_le_bytes());
        for v in s.to_array() {
            eat(&v.to_bits().to_le_bytes());
        }
    }
    h
}

/// Hands `input` to the machine, then shows the recorder (if any) what happened.
///
/// # Errors
/// The machine's.
pub fn handle(
    machine: &mut WorldMachine,
    recorder: Option<&mut Recorder>,
    input: WorldInput<'_>,
    now_ns: u64,
    out: &mut Vec<WorldAction>,
) -> Result<(), WorldError> {
    let from = out.len();
    let result = machine.handle(input, now_ns, out);
    if let Some(r) = recorder {
        r.observe(machine, Some(&input), &out[from..], now_ns);
    }
    result
}

/// Writes a run to MCAP as the machine goes (see the module doc).
pub struct Recorder {
    opts: RecordOptions,
    scenario: Scenario,
    part: Option<Part>,
    part_index: u32,
    every: u64,
    flush_every: u64,
    /// The engine tick last written (None before the first).
    last_tick: Option<u64>,
    buf: String,
    /// World-side hop latencies since the last view frame, ns.
    command_max_ns: u64,
    command_sum_ns: u64,
    commands: u64,
    tick_max_ns: u64,
    tick_started_ns: Option<u64>,
    /// Hashes kept in memory instead of a file (`replay --verify`).
    hashes: Option<Vec<(u64, u64)>>,
    waypoint: Option<[f64; 2]>,
    edges: Vec<(usize, usize)>,
    /// A write failed: recording stopped (warned once), the run goes on.
    failed: bool,
    messages: u64,
}

impl Recorder {
    /// A recorder writing `opts.path` for scenario `s` (the resolved one the processes get).
    ///
    /// # Errors
    /// [`RecordError`]: the file cannot be created or its header written.
    pub fn create(s: &Scenario, opts: RecordOptions) -> Result<Self, RecordError> {
        let mut r = Self::new(s, opts);
        r.open_part()?;
        Ok(r)
    }

    /// A recorder that writes no file and keeps every tick's state hash (`replay --verify`).
    #[must_use]
    pub fn hashes_only(s: &Scenario) -> Self {
        let mut r = Self::new(
            s,
            RecordOptions {
                path: PathBuf::new(),
                rate: RecordRate::Hz(DEFAULT_VIEW_HZ),
                split_bytes: None,
                runner: "in-process".into(),
            },
        );
        r.hashes = Some(Vec::with_capacity(s.ticks() as usize + 1));
        r
    }

    fn new(s: &Scenario, opts: RecordOptions) -> Self {
        Self {
            every: opts.rate.every_ticks(s.rate_hz),
            flush_every: (s.rate_hz.round() as u64).max(1),
            opts,
            scenario: s.clone(),
            part: None,
            part_index: 0,
            last_tick: None,
            buf: String::with_capacity(64 * 1024),
            command_max_ns: 0,
            command_sum_ns: 0,
            commands: 0,
            tick_max_ns: 0,
            tick_started_ns: None,
            hashes: None,
            waypoint: None,
            edges: s.graph.edges().to_vec(),
            failed: false,
            messages: 0,
        }
    }

    /// The hashes kept by [`Recorder::hashes_only`]: (tick, hash).
    #[must_use]
    pub fn hashes(&self) -> &[(u64, u64)] {
        self.hashes.as_deref().unwrap_or(&[])
    }

    /// The files written so far.
    #[must_use]
    pub fn paths(&self) -> Vec<PathBuf> {
        (0..=self.part_index)
            .map(|p| part_path(&self.opts.path, p))
            .collect()
    }

    fn open_part(&mut self) -> Result<(), RecordError> {
        let path = part_path(&self.opts.path, self.part_index);
        let file = std::fs::File::create(&path).map_err(|source| RecordError::Create {
            path: path.clone(),
            source,
        })?;
        let bytes = Rc::new(Cell::new(0));
        let counted = Counted {
            inner: BufWriter::with_capacity(64 * 1024, file),
            pos: 0,
            end: bytes.clone(),
        };
        let werr = |e: mcap::McapError| RecordError::Write {
            path: path.clone(),
            detail: e.to_string(),
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(format!("vtolflock {}", env!("CARGO_PKG_VERSION")))
            .create(counted)
            .map_err(werr)?;
        let mut channels = [0u16; schema::ALL.len()];
        for (slot, def) in channels.iter_mut().zip(schema::ALL.iter()) {
            let data = schema::json_schema(def).to_string();
            let sid = writer
                .add_schema(def.schema, "jsonschema", data.as_bytes())
                .map_err(werr)?;
            *slot = writer
                .add_channel(sid, def.topic, "json", &Default::default())
                .map_err(werr)?;
        }
        let mut meta = std::collections::BTreeMap::new();
        let s = &self.scenario;
        meta.insert("scenario".to_string(), s.name.clone());
        meta.insert("seed".to_string(), s.seed.to_string());
        meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
        meta.insert("runner".to_string(), self.opts.runner.clone());
        meta.insert("rate_hz".to_string(), s.rate_hz.to_string());
        meta.insert("agents".to_string(), s.agents.len().to_string());
        meta.insert("ticks".to_string(), s.ticks().to_string());
        meta.insert("record_rate".to_string(), self.opts.rate.to_string());
        meta.insert("view_every_ticks".to_string(), self.every.to_string());
        meta.insert("part".to_string(), self.part_index.to_string());
        match toml::to_string(s) {
            Ok(text) => {
                meta.insert("scenario_toml".to_string(), text);
            }
            Err(e) => tracing::debug!("the scenario has no TOML form here: {e}"),
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA.to_string(),
                metadata: meta,
            })
            .map_err(werr)?;
        if let Ok(bytes) = s.to_bytes() {
            writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: SCENARIO_ATTACHMENT.to_string(),
                    media_type: "application/x-postcard".to_string(),
                    data: bytes.into(),
                })
                .map_err(werr)?;
        }
        self.part = Some(Part {
            writer,
            path,
            channels,
            bytes,
        });
        self.write_map();
        Ok(())
    }

    /// Shows the recorder the machine after an input (`None`: after `start`) and the actions
    /// it caused.
    pub fn observe(
        &mut self,
        m: &WorldMachine,
        input: Option<&WorldInput<'_>>,
        actions: &[WorldAction],
        now_ns: u64,
    ) {
        if self.failed {
            return;
        }
        match input {
            Some(WorldInput::Command(c)) if c.tick != u64::MAX => {
                let lat = now_ns.saturating_sub(c.send_ns);
                self.command_max_ns = self.command_max_ns.max(lat);
                self.command_sum_ns += lat;
                self.commands += 1;
            }
            Some(WorldInput::Waypoint(w)) if w.tick != u64::MAX => {
                self.waypoint = Some(w.target);
                self.write_waypoint(w.tick, w.target);
            }
            _ => {}
        }
        // A tick completed (its last command came in): written before the actions, which
        // already belong to the next tick (its sense samples, its laser frame).
        let e = m.engine();
        if self.last_tick.is_none_or(|t| e.tick() > t) {
            if let Some(t0) = self.tick_started_ns.take() {
                self.tick_max_ns = self.tick_max_ns.max(now_ns.saturating_sub(t0));
            }
            self.on_tick(m);
            self.last_tick = Some(e.tick());
        }
        for a in actions {
            match a {
                WorldAction::Sense { .. } if self.tick_started_ns.is_none() => {
                    self.tick_started_ns = Some(now_ns);
                }
                WorldAction::Scan => self.write_scan(m),
                WorldAction::Log(e) => self.write_event(m, e),
                _ => {}
            }
        }
    }

    fn on_tick(&mut self, m: &WorldMachine) {
        let e = m.engine();
        let k = e.tick();
        let hash = state_hash(e.ids(), e.states());
        if let Some(h) = &mut self.hashes {
            h.push((k, hash));
            return;
        }
        let t_ns = self.t_ns(k);
        self.buf.clear();
        let _ = write!(self.buf, r#"{{"tick":{k},"hash":"{hash:016x}"}}"#);
        self.emit(&schema::HASH, t_ns);
        if k.is_multiple_of(self.every) || m.wait(0) == crate::protocol::Wait::Finished {
            self.view_frame(m);
        }
        if k.is_multiple_of(self.flush_every) {
            self.flush();
            self.maybe_split();
        }
    }

    fn t_ns(&self, tick: u64) -> u64 {
        (vtolflock_common::math::tick_time(tick, self.scenario.rate_hz) * 1e9).round() as u64
    }

    /// Writes `self.buf` on channel `def` at simulated time `t_ns`.
    fn emit(&mut self, def: &ChannelDef, t_ns: u64) {
        let Some(part) = &mut self.part else { return };
        let Some(at) = schema::ALL.iter().position(|c| c.topic == def.topic) else {
            return;
        };
        let header = mcap::records::MessageHeader {
            channel_id: part.channels[at],
            sequence: self.messages as u32,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.messages += 1;
        if let Err(e) = part
            .writer
            .write_to_known_channel(&header, self.buf.as_bytes())
        {
            self.fail(&e.to_string());
        }
    }

    fn fail(&mut self, detail: &str) {
        let path = self
            .part
            .as_ref()
            .map_or_else(String::new, |p| p.path.display().to_string());
        tracing::warn!("recording to {path} stopped: {detail}; the run goes on");
        self.failed = true;
        self.part = None;
    }

    fn flush(&mut self) {
        if let Some(p) = &mut self.part
            && let Err(e) = p.writer.flush()
        {
            self.fail(&e.to_string());
        }
    }

    fn maybe_split(&mut self) {
        let Some(limit) = self.opts.split_bytes else {
            return;
        };
        if self.part.as_ref().is_none_or(|p| p.bytes.get() < limit) {
            return;
        }
        self.close_part();
        self.part_index += 1;
        if let Err(e) = self.open_part() {
            self.fail(&e.to_string());
        }
    }

    fn close_part(&mut self) {
        if let Some(mut p) = self.part.take()
            && let Err(e) = p.writer.finish()
        {
            tracing::warn!("finishing the recording {}: {e}", p.path.display());
        }
    }

    /// Writes the run's end and the summary section; the files are complete after this.
    pub fn finish(&mut self, report: Option<&RunReport>) {
        if self.part.is_none() {
            return;
        }
        let t_ns = self.last_tick.map_or(0, |k| self.t_ns(k));
        if let Some(r) = report {
            self.buf.clear();
            let outcome = match &r.outcome {
                crate::report::Outcome::Completed => "completed".to_string(),
                crate::report::Outcome::Diverged(d) => format!("diverged: {d}"),
                crate::report::Outcome::Interrupted => "interrupted".to_string(),
                crate::report::Outcome::Failed(c) => format!("failed: {c}"),
            };
            let _ = write!(
                self.buf,
                r#"{{"outcome":{},"ticks":{},"final_state_hash":"{}"}}"#,
                serde_json::Value::String(outcome),
                r.ticks,
                r.final_state_hash()
            );
            self.emit(&schema::SUMMARY, t_ns);
        }
        self.close_part();
    }

    fn write_waypoint(&mut self, tick: u64, target: [f64; 2]) {
        let t_ns = self.t_ns(tick);
        self.buf.clear();
        self.buf.push('{');
        stamp(&mut self.buf, t_ns);
        let _ = write!(self.buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
        pose(&mut self.buf, target[0], target[1], 0.0);
        self.buf.push('}');
        self.emit(&schema::WAYPOINT, t_ns);
    }

    fn write_scan(&mut self, m: &WorldMachine) {
        if self.hashes.is_some() {
            return;
        }
        let scan = m.scan();
        let Some(mission) = &self.scenario.mission else {
            return;
        };
        let half = mission.laser().fov_rad / 2.0;
        let n = (scan.beam_count as usize).min(scan.ranges.len());
        let t_ns = self.t_ns(scan.tick);
        self.buf.clear();
        self.buf.push('{');
        stamp(&mut self.buf, t_ns);
        let _ = write!(self.buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
        pose(&mut self.buf, scan.pose[0], scan.pose[1], scan.pose[2]);
        let _ = write!(
            self.buf,
            r#","start_angle":{},"end_angle":{},"ranges":["#,
            -half, half
        );
        for (i, r) in scan.ranges[..n].iter().enumerate() {
            if i > 0 {
                self.buf.push(',');
            }
            num(&mut self.buf, f64::from(*r), 3);
        }
        self.buf.push_str(r#"],"intensities":[]}"#);
        self.emit(&schema::LASER, t_ns);
    }

    fn write_event(&mut self, m: &WorldMachine, e: &LoggedEvent) {
        if self.hashes.is_some() {
            return;
        }
        let (tick, text) = match e {
            LoggedEvent::Agent(f) => (
                f.tick,
                format!(
                    "agent {} {} at tick {} (t = {:.3} s); survivors {:?}, connected {}, lambda2 {:.4}",
                    f.agent_id, f.cause, f.tick, f.at_s, f.survivors, f.connected, f.lambda2
                ),
            ),
            LoggedEvent::Planner(p) => (
                p.tick,
                format!(
                    "planner {} at tick {} (t = {:.3} s)",
                    p.cause, p.tick, p.at_s
                ),
            ),
        };
        let _ = m;
        let t_ns = self.t_ns(tick);
        let lost = matches!(
            e,
            LoggedEvent::Agent(crate::report::FaultEvent {
                cause: crate::report::FaultCause::Died | crate::report::FaultCause::Frozen,
                ..
            }) | LoggedEvent::Planner(crate::report::PlannerEvent {
                cause: crate::report::FaultCause::Died | crate::report::FaultCause::Frozen,
                ..
            })
        );
        self.buf.clear();
        self.buf.push('{');
        stamp(&mut self.buf, t_ns);
        let _ = write!(
            self.buf,
            r#","level":{},"message":{},"name":"world","file":"","line":0}}"#,
            if lost { 3 } else { 2 },
            serde_json::Value::String(text)
        );
        self.emit(&schema::EVENTS, t_ns);
        if let Ok(raw) = serde_json::to_string(e) {
            self.buf.clear();
            self.buf.push_str(&raw);
            self.emit(&schema::FAULTS, t_ns);
        }
    }

    fn write_map(&mut self) {
        let Some(mission) = &self.scenario.mission else {
            return;
        };
        let grid = match mission.load_map() {
            Ok(g) => g,
            Err(e) => {
                tracing::warn!("recording: no map ({e})");
                return;
            }
        };
        let cells: Vec<u8> = grid
            .blocked_flags()
            .iter()
            .map(|&b| if b { 100 } else { 0 })
            .collect();
        let o = grid.origin_m();
        self.buf.clear();
        self.buf.push('{');
        stamp(&mut self.buf, 0);
        let _ = write!(self.buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
        pose(&mut self.buf, o.x, o.y, 0.0);
        let res = grid.resolution_m();
        let _ = write!(
            self.buf,
            r#","column_count":{},"cell_size":{{"x":{res},"y":{res}}},"row_stride":{},"cell_stride":1,"fields":[{{"name":"occupied","offset":0,"type":1}}],"data":""#,
            grid.width(),
            grid.width()
        );
        base64(&mut self.buf, &cells);
        self.buf.push_str("\"}");
        self.emit(&schema::MAP, 0);
    }

    fn view_frame(&mut self, m: &WorldMachine) {
        let e = m.engine();
        let k = e.tick();
        let t_ns = self.t_ns(k);
        let (ids, states, alive) = (e.ids(), e.states(), e.alive());
        let metrics = e.metrics_now();
        let reference = self
            .scenario
            .reference
            .is_tracking()
            .then(|| e.reference_point().position);

        // The scene: agents, headings, edges, reference, waypoint.
        self.buf.clear();
        self.buf.push_str(r#"{"deletions":[],"entities":[{"#);
        stamp(&mut self.buf, t_ns);
        let _ = write!(
            self.buf,
            r#","frame_id":"{}","id":"flock","lifetime":{{"sec":0,"nsec":0}},"frame_locked":false,"spheres":["#,
            schema::FRAME
        );
        let mut first = true;
        for (s, &a) in states.iter().zip(alive) {
            comma(&mut self.buf, &mut first);
            let c = if a {
                (0.12, 0.47, 0.71, 1.0)
            } else {
                (0.6, 0.6, 0.6, 0.5)
            };
            sphere(&mut self.buf, s.x, s.y, 0.3, c);
        }
        if let Some(r) = reference {
            comma(&mut self.buf, &mut first);
            sphere(&mut self.buf, r.x, r.y, 0.2, (0.84, 0.15, 0.16, 1.0));
        }
        if let Some(w) = self.waypoint {
            comma(&mut self.buf, &mut first);
            sphere(&mut self.buf, w[0], w[1], 0.25, (0.17, 0.63, 0.17, 1.0));
        }
        self.buf.push_str(r#"],"arrows":["#);
        let mut first = true;
        for (s, _) in states.iter().zip(alive).filter(|(_, a)| **a) {
            comma(&mut self.buf, &mut first);
            self.buf.push_str(r#"{"pose":"#);
            // The body's thrust axis is its +y at θ = 0 (upright): heading θ + π/2.
            pose(
                &mut self.buf,
                s.x,
                s.y,
                s.theta + std::f64::consts::FRAC_PI_2,
            );
            self.buf.push_str(
                r#","shaft_length":0.5,"shaft_diameter":0.06,"head_length":0.2,"head_diameter":0.15,"color":{"r":1,"g":0.5,"b":0.05,"a":1}}"#,
            );
        }
        self.buf.push_str(
            r#"],"lines":[{"type":2,"pose":{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}},"thickness":0.04,"scale_invariant":false,"color":{"r":0.3,"g":0.3,"b":0.3,"a":0.8},"points":["#,
        );
        let mut first = true;
        for &(i, j) in &self.edges {
            if !(alive[i] && alive[j]) {
                continue;
            }
            for s in [&states[i], &states[j]] {
                comma(&mut self.buf, &mut first);
                self.buf.push_str(r#"{"x":"#);
                num(&mut self.buf, s.x, 4);
                self.buf.push_str(r#","y":"#);
                num(&mut self.buf, s.y, 4);
                self.buf.push_str(r#","z":0}"#);
            }
        }
        self.buf.push_str(r#"]}],"texts":["#);
        if ids.len() <= LABELLED_AGENTS {
            let mut first = true;
            for (id, s) in ids.iter().zip(states) {
                comma(&mut self.buf, &mut first);
                self.buf.push_str(r#"{"pose":"#);
                pose(&mut self.buf, s.x + 0.3, s.y + 0.3, 0.0);
                let _ = write!(
                    self.buf,
                    r#","billboard":true,"font_size":14,"scale_invariant":true,"color":{{"r":0,"g":0,"b":0,"a":1}},"text":"{id}"}}"#
                );
            }
        }
        self.buf.push_str("]}]}");
        self.emit(&schema::SCENE, t_ns);

        // Poses of the flock.
        self.buf.clear();
        self.buf.push('{');
        stamp(&mut self.buf, t_ns);
        let _ = write!(self.buf, r#","frame_id":"{}","poses":["#, schema::FRAME);
        let mut first = true;
        for (s, _) in states.iter().zip(alive).filter(|(_, a)| **a) {
            comma(&mut self.buf, &mut first);
            pose(
                &mut self.buf,
                s.x,
                s.y,
                s.theta + std::f64::consts::FRAC_PI_2,
            );
        }
        self.buf.push_str("]}");
        self.emit(&schema::POSES, t_ns);

        if let Some(r) = reference {
            self.buf.clear();
            self.buf.push('{');
            stamp(&mut self.buf, t_ns);
            let _ = write!(self.buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
            pose(&mut self.buf, r.x, r.y, 0.0);
            self.buf.push('}');
            self.emit(&schema::REFERENCE, t_ns);
        }

        // States, full precision (the figures are drawn from them).
        self.buf.clear();
        let _ = write!(
            self.buf,
            r#"{{"tick":{k},"t":{},"ids":{ids:?},"alive":{alive:?},"states":["#,
            t_ns as f64 / 1e9
        );
        let mut first = true;
        for s in states {
            comma(&mut self.buf, &mut first);
            let a = s.to_array();
            let _ = write!(
                self.buf,
                "[{:?},{:?},{:?},{:?},{:?},{:?}]",
                a[0], a[1], a[2], a[3], a[4], a[5]
            );
        }
        self.buf.push_str(r#"],"reference":"#);
        match reference {
            Some(r) => {
                let _ = write!(self.buf, "[{:?},{:?}]", r.x, r.y);
            }
            None => self.buf.push_str("null"),
        }
        self.buf.push_str(r#","formation_error":"#);
        num_exact(&mut self.buf, metrics.formation_error);
        self.buf.push('}');
        self.emit(&schema::STATES, t_ns);

        self.buf.clear();
        let _ = write!(self.buf, r#"{{"tick":{k},"t":{},"#, t_ns as f64 / 1e9);
        self.buf.push_str(r#""formation_error":"#);
        num_exact(&mut self.buf, metrics.formation_error);
        self.buf.push_str(r#","centroid_error":"#);
        match metrics.centroid_error {
            Some(c) => num_exact(&mut self.buf, c),
            None => self.buf.push_str("null"),
        }
        self.buf.push_str(r#","velocity_disagreement":"#);
        num_exact(&mut self.buf, metrics.velocity_disagreement);
        let _ = write!(
            self.buf,
            r#","alive":{}}}"#,
            alive.iter().filter(|a| **a).count()
        );
        self.emit(&schema::ERRORS, t_ns);

        if self.opts.runner == "processes" {
            self.buf.clear();
            let mean = self.command_sum_ns as f64 / self.commands.max(1) as f64;
            let _ = write!(
                self.buf,
                r#"{{"tick":{k},"commands":{},"command_max_us":{:.1},"command_mean_us":{:.1},"tick_max_us":{:.1}}}"#,
                self.commands,
                self.command_max_ns as f64 / 1e3,
                mean / 1e3,
                self.tick_max_ns as f64 / 1e3
            );
            self.emit(&schema::LATENCY, t_ns);
        }
        self.command_max_ns = 0;
        self.command_sum_ns = 0;
        self.commands = 0;
        self.tick_max_ns = 0;
    }
}

impl Drop for Recorder {
    /// A recorder dropped without [`Recorder::finish`] (an error ended the run) still writes
    /// the summary section.
    fn drop(&mut self) {
        self.close_part();
    }
}

fn comma(buf: &mut String, first: &mut bool) {
    if !*first {
        buf.push(',');
    }
    *first = false;
}

/// `"timestamp":{"sec":..,"nsec":..}`
fn stamp(buf: &mut String, t_ns: u64) {
    let _ = write!(
        buf,
        r#""timestamp":{{"sec":{},"nsec":{}}}"#,
        t_ns / 1_000_000_000,
        t_ns % 1_000_000_000
    );
}

/// A `foxglove.Pose` in the plane: position (x, y, 0), rotation `yaw` about +z.
fn pose(buf: &mut String, x: f64, y: f64, yaw: f64) {
    let (s, c) = (yaw / 2.0).sin_cos();
    buf.push_str(r#"{"position":{"x":"#);
    num(buf, x, 4);
    buf.push_str(r#","y":"#);
    num(buf, y, 4);
    buf.push_str(r#","z":0},"orientation":{"x":0,"y":0,"z":"#);
    num(buf, s, 5);
    buf.push_str(r#","w":"#);
    num(buf, c, 5);
    buf.push_str("}}");
}

fn sphere(buf: &mut String, x: f64, y: f64, d: f64, (r, g, b, a): (f64, f64, f64, f64)) {
    buf.push_str(r#"{"pose":"#);
    pose(buf, x, y, 0.0);
    let _ = write!(
        buf,
        r#","size":{{"x":{d},"y":{d},"z":{d}}},"color":{{"r":{r},"g":{g},"b":{b},"a":{a}}}}}"#
    );
}

/// A number with `decimals` (at most 9) decimals, `null` if not finite (JSON has no NaN).
///
/// Written as the integer `round(v · 10^decimals)` with the point put in: the view frames'
/// coordinates are most of what a recording formats, and `{v:.4}` (exact decimal expansion,
/// often its slow bignum fallback) took a seventh of `sim --record`'s time. Halfway cases
/// may round the other way than `{v:.4}` would; the state hashes and the exact states
/// (`num_exact`) are not formatted here.
fn num(buf: &mut String, v: f64, decimals: usize) {
    const SCALE: [u64; 10] = [
        1,
        10,
        100,
        1_000,
        10_000,
        100_000,
        1_000_000,
        10_000_000,
        100_000_000,
        1_000_000_000,
    ];
    if !v.is_finite() {
        buf.push_str("null");
        return;
    }
    let Some(&scale) = SCALE.get(decimals) else {
        let _ = write!(buf, "{v:.decimals$}");
        return;
    };
    let x = (v.abs() * scale as f64).round();
    if x >= 9.0e15 {
        let _ = write!(buf, "{v:.decimals$}");
        return;
    }
    let n = x as u64;
    if v < 0.0 && n != 0 {
        buf.push('-');
    }
    let _ = write!(buf, "{}", n / scale);
    if decimals > 0 {
        let _ = write!(buf, ".{:0decimals$}", n % scale);
    }
}

/// A number that reads back bit for bit, `null` if not finite.
fn num_exact(buf: &mut String, v: f64) {
    if v.is_finite() {
        let _ = write!(buf, "{v:?}");
    } else {
        buf.push_str("null");
    }
}

/// Standard base64 with padding (RFC 4648 §4), appended to `buf`.
fn base64(buf: &mut String, bytes: &[u8]) {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                buf.push(ABC[((n >> (18 - 6 * i)) & 63) as usize] as char);
            } else {
                buf.push('=');
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn num_writes_what_fixed_precision_formatting_does() {
        let mut rng = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        let mut cases = vec![
            0.0, -0.0, 1.0, -1.0, 0.5, 12.345_678, -0.000_01, 1e-7, 99.999_99,
        ];
        for _ in 0..20_000 {
            let m = (next() >> 11) as f64 / (1u64 << 53) as f64;
            let e = (next() % 16) as i32 - 8;
            let sign = if next() % 2 == 0 { 1.0 } else { -1.0 };
            cases.push(sign * m * 10f64.powi(e));
        }
        for v in cases {
            for d in [0, 1, 3, 4, 5, 9] {
                let mut got = String::new();
                num(&mut got, v, d);
                let want = format!("{v:.d$}");
                if got == want || want == format!("-{got}") {
                    continue; // the same, or `{:.d}`'s negative zero ("-0.000")
                }
                // Else one unit of the last decimal apart at most: a halfway case, or
                // v · 10^d rounded in binary.
                let digits = |t: &str| t.replace('.', "").parse::<i128>().unwrap();
                assert!(
                    (digits(&got) - digits(&want)).abs() <= 1,
                    "{v} {d}: {got} vs {want}"
                );
                assert_eq!(
                    got.find('.').map(|i| got.len() - i),
                    want.find('.').map(|i| want.len() - i)
                );
            }
        }
        let mut s = String::new();
        num(&mut s, f64::NAN, 4);
        assert_eq!(s, "null");
    }

    #[test]
    fn base64_matches_rfc_4648_vectors() {
        for (raw, want) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut s = String::new();
            base64(&mut s, raw.as_bytes());
            assert_eq!(s, want, "{raw:?}");
        }
    }

    #[test]
    fn record_rate_parses_and_names_what_it_refuses() {
        assert_eq!("full".parse::<RecordRate>(), Ok(RecordRate::Full));
        assert_eq!("50".parse::<RecordRate>(), Ok(RecordRate::Hz(50.0)));
        let err = "0".parse::<RecordRate>().expect_err("refused");
        assert!(err.contains("got \"0\""), "{err}");
        assert!("nan".parse::<RecordRate>().is_err());
        assert_eq!(RecordRate::Hz(50.0).every_ticks(1000.0), 20);
        assert_eq!(RecordRate::Hz(3000.0).every_ticks(1000.0), 1);
        assert_eq!(RecordRate::Full.every_ticks(1000.0), 1);
    }

    #[test]
    fn split_parts_are_numbered_beside_the_first() {
        let p = Path::new("/tmp/x/run.mcap");
        assert_eq!(part_path(p, 0), p);
        assert_eq!(part_path(p, 2), Path::new("/tmp/x/run-002.mcap"));
    }

    #[test]
    fn state_hash_is_the_final_state_hash() {
        let s = Scenario::paper().expect("paper");
        let states: Vec<VehicleState> = s
            .agents
            .iter()
            .map(|a| VehicleState::at_rest(a.position[0], a.position[1]))
            .collect();
        let ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
        let mut r = RunReport::lost(&s, String::new(), 0, 0.0, Vec::new(), Vec::new());
        r.final_states = ids.iter().copied().zip(states.iter().copied()).collect();
        assert_eq!(
            format!("{:016x}", state_hash(&ids, &states)),
            r.final_state_hash()
        );
    }
}
