//! The recording's writer thread: from the batches the tick loop hands over, the state
//! hashes, the JSON messages, zstd and the MCAP file.
//!
//! Why a thread: the world writes a tick's record after that tick's last command and before
//! the next tick's sense samples, so in the tick loop every microsecond of hashing,
//! formatting and compressing is on the lockstep chain's critical path (measured: 15–32 % of
//! the real-time factor at N = 5). Here it overlaps the agents' share of the tick instead.
//!
//! **When the writer falls behind**, the tick loop waits: the queue holds [`QUEUE_BATCHES`]
//! batches, and handing over one more blocks until the writer has taken one. A lockstep run
//! only slows down (its results do not depend on wall time), and nothing is dropped, which
//! a recording `replay --verify` checks tick by tick must not do. A real-time run would miss
//! deadlines instead while the queue is full; its slack is the queue, several simulated
//! seconds at the default rate. Batches are recycled (sent back once written), so waiting
//! is the only way the writer can slow the run: it never makes it allocate.
//!
//! **Errors.** A failed write ends the thread with a [`RecordError`] naming the file; the
//! tick loop sees the queue closed at its next hand-over, warns once with that error and
//! goes on without recording (the run is worth more than its recording), and
//! [`Handle::finish`] returns the error. A panic of the thread is an error too, not a panic
//! of the world.

use super::batch::{Batch, Item, RunEnd};
use super::json::{self, Flock};
use super::schema::{self, ChannelDef};
use super::{
    CHUNK_BYTES, METADATA, RecordError, RecordOptions, SCENARIO_ATTACHMENT, part_path, state_hash,
};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender};
use std::thread::JoinHandle;
use vtolflock_common::scenario::Scenario;

/// Batches handed over and not yet written before the tick loop waits for the writer: with
/// a batch per 100 ticks or less, about a simulated second at 1 kHz.
pub const QUEUE_BATCHES: usize = 8;

/// A file that counts how far it has been written (for `--record-split-mb`).
struct Counted {
    inner: BufWriter<std::fs::File>,
    pos: u64,
    end: Arc<AtomicU64>,
}

impl Write for Counted {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.end.fetch_max(self.pos, Ordering::Relaxed);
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
    bytes: Arc<AtomicU64>,
}

/// The file side of a recording. Made (and its first file opened) by the tick loop's
/// thread, so that a file that cannot be created fails `Recorder::create`; then it lives
/// in the writer thread.
pub struct FileWriter {
    scenario: Scenario,
    opts: RecordOptions,
    every: u64,
    ids: Vec<u32>,
    edges: Vec<(usize, usize)>,
    part: Option<Part>,
    part_index: u32,
    buf: String,
    messages: u64,
    last_tick: Option<u64>,
}

impl FileWriter {
    /// Opens the first file: header, schemas and channels, metadata, the scenario, the map.
    ///
    /// # Errors
    /// [`RecordError`]: the file cannot be created or its header written.
    pub fn create(s: &Scenario, opts: RecordOptions, every: u64) -> Result<Self, RecordError> {
        let mut w = Self {
            ids: s.agents.iter().map(|a| a.id).collect(),
            edges: s.graph.edges().to_vec(),
            scenario: s.clone(),
            opts,
            every,
            part: None,
            part_index: 0,
            buf: String::with_capacity(64 * 1024),
            messages: 0,
            last_tick: None,
        };
        w.open_part()?;
        Ok(w)
    }

    fn paths(&self) -> Vec<PathBuf> {
        (0..=self.part_index)
            .map(|p| part_path(&self.opts.path, p))
            .collect()
    }

    fn open_part(&mut self) -> Result<(), RecordError> {
        let path = part_path(&self.opts.path, self.part_index);
        let file = std::fs::File::create(&path).map_err(|io| RecordError::Create {
            path: path.clone(),
            io,
        })?;
        let bytes = Arc::new(AtomicU64::new(0));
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
            // Level 1, not zstd's default 3: for these small JSON messages it compressed
            // both faster (the writer thread's CPU is what recording costs a saturated
            // machine) and smaller (paper 1.45 MB against 1.51 MB, swarm-20 full rate 19.3
            // against 21.4 MB).
            .compression_level(1)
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
        self.write_map()
    }

    fn t_ns(&self, tick: u64) -> u64 {
        (vtolflock_common::math::tick_time(tick, self.scenario.rate_hz) * 1e9).round() as u64
    }

    /// Writes `self.buf` on channel `def` at simulated time `t_ns`.
    fn emit(&mut self, def: &ChannelDef, t_ns: u64) -> Result<(), RecordError> {
        let Some(part) = &mut self.part else {
            return Ok(());
        };
        let Some(at) = schema::ALL.iter().position(|c| c.topic == def.topic) else {
            return Ok(());
        };
        let header = mcap::records::MessageHeader {
            channel_id: part.channels[at],
            sequence: self.messages as u32,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.messages += 1;
        part.writer
            .write_to_known_channel(&header, self.buf.as_bytes())
            .map_err(|e| RecordError::Write {
                path: part.path.clone(),
                detail: e.to_string(),
            })
    }

    /// Writes one batch; true once it held the run's end (the files are then complete).
    ///
    /// # Errors
    /// [`RecordError::Write`] of the file that failed.
    pub fn write(&mut self, b: &Batch) -> Result<bool, RecordError> {
        let n = self.ids.len();
        let (mut states, mut alive, mut scans) = (0, 0, 0);
        for item in &b.items {
            match item {
                Item::Tick { tick, view } => {
                    let s = &b.states[states..states + n];
                    states += n;
                    let t_ns = self.t_ns(*tick);
                    json::hash(&mut self.buf, *tick, state_hash(&self.ids, s));
                    self.emit(&schema::HASH, t_ns)?;
                    self.last_tick = Some(*tick);
                    if let Some(view) = view {
                        let ids = std::mem::take(&mut self.ids);
                        let f = Flock {
                            tick: *tick,
                            t_ns,
                            ids: &ids,
                            states: s,
                            alive: &b.alive[alive..alive + n],
                            view,
                        };
                        alive += n;
                        let written = self.view_frame(&f);
                        self.ids = ids;
                        written?;
                    }
                }
                Item::Waypoint { tick, target } => {
                    let t_ns = self.t_ns(*tick);
                    json::point(&mut self.buf, t_ns, *target);
                    self.emit(&schema::WAYPOINT, t_ns)?;
                }
                Item::Scan => {
                    let scan = &b.scans[scans];
                    scans += 1;
                    if let Some(m) = &self.scenario.mission {
                        let t_ns = self.t_ns(scan.tick);
                        json::scan(&mut self.buf, t_ns, scan, m.laser().fov_rad);
                        self.emit(&schema::LASER, t_ns)?;
                    }
                }
                Item::Event(e) => {
                    let t_ns = self.t_ns(json::event_tick(e));
                    json::log_line(&mut self.buf, t_ns, e);
                    self.emit(&schema::EVENTS, t_ns)?;
                    if let Ok(raw) = serde_json::to_string(e) {
                        self.buf.clear();
                        self.buf.push_str(&raw);
                        self.emit(&schema::FAULTS, t_ns)?;
                    }
                }
                Item::Flush => {
                    self.flush()?;
                    self.maybe_split()?;
                }
                Item::End(end) => {
                    if let Some(end) = end {
                        let t_ns = self.last_tick.map_or(0, |k| self.t_ns(k));
                        json::run_end(&mut self.buf, end);
                        self.emit(&schema::SUMMARY, t_ns)?;
                    }
                    self.close_part()?;
                    return Ok(true);
                }
            }
        }
        Ok(false)
    }

    fn view_frame(&mut self, f: &Flock<'_>) -> Result<(), RecordError> {
        json::scene(&mut self.buf, f, &self.edges);
        self.emit(&schema::SCENE, f.t_ns)?;
        json::poses(&mut self.buf, f);
        self.emit(&schema::POSES, f.t_ns)?;
        if let Some(r) = f.view.reference {
            json::point(&mut self.buf, f.t_ns, r);
            self.emit(&schema::REFERENCE, f.t_ns)?;
        }
        json::states(&mut self.buf, f);
        self.emit(&schema::STATES, f.t_ns)?;
        json::errors(&mut self.buf, f);
        self.emit(&schema::ERRORS, f.t_ns)?;
        if let Some(h) = &f.view.hops {
            json::latency(&mut self.buf, f.tick, h);
            self.emit(&schema::LATENCY, f.t_ns)?;
        }
        Ok(())
    }

    fn write_map(&mut self) -> Result<(), RecordError> {
        let Some(mission) = &self.scenario.mission else {
            return Ok(());
        };
        match mission.load_map() {
            Ok(grid) => {
                json::map(&mut self.buf, &grid);
                self.emit(&schema::MAP, 0)
            }
            Err(e) => {
                tracing::warn!("recording: no map ({e})");
                Ok(())
            }
        }
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        match &mut self.part {
            Some(p) => p.writer.flush().map_err(|e| RecordError::Write {
                path: p.path.clone(),
                detail: e.to_string(),
            }),
            None => Ok(()),
        }
    }

    fn maybe_split(&mut self) -> Result<(), RecordError> {
        let Some(limit) = self.opts.split_bytes else {
            return Ok(());
        };
        if self
            .part
            .as_ref()
            .is_none_or(|p| p.bytes.load(Ordering::Relaxed) < limit)
        {
            return Ok(());
        }
        self.close_part()?;
        self.part_index += 1;
        self.open_part()
    }

    /// Writes the open file's summary section and footer.
    fn close_part(&mut self) -> Result<(), RecordError> {
        match self.part.take() {
            Some(mut p) => {
                p.writer.finish().map_err(|e| RecordError::Write {
                    path: p.path.clone(),
                    detail: format!("finishing the file: {e}"),
                })?;
                Ok(())
            }
            None => Ok(()),
        }
    }
}

/// The writer thread's body: batches in, written, sent back to be refilled.
fn run(
    mut w: FileWriter,
    cpus: Option<Vec<usize>>,
    queue: Receiver<Batch>,
    spent: Sender<Batch>,
) -> Result<Vec<PathBuf>, RecordError> {
    leave_the_chain(cpus.as_deref());
    while let Ok(mut b) = queue.recv() {
        if w.write(&b)? {
            return Ok(w.paths());
        }
        b.clear();
        // The tick loop may have gone (it only ends through `End`, but a batch sent back
        // then is garbage anyway).
        let _ = spent.send(b);
    }
    // The handle went without an `End` (it always sends one): finish the file still.
    w.close_part()?;
    Ok(w.paths())
}

/// The writer's time slice, ns: the longest the fair scheduler takes (Linux 6.12 and later
/// clamp a custom slice to 0.1–100 ms; earlier kernels ignore it).
const WRITER_SLICE_NS: u64 = 100_000_000;

/// Out of the lockstep chain's way, without giving up the writer's fair share of the CPU.
///
/// The thread starts with the world's scheduling, SCHED_FIFO under `run --rt`, where it
/// would preempt the chain: it goes back to the normal scheduler. There, with a long time
/// slice: EEVDF gives a task a virtual deadline a slice ahead, so a chain process woken
/// while the writer runs has the earlier deadline and preempts it at once. With the default
/// slice it may wait out part of the writer's (measured: recording cost 4–10 % of the real-time
/// factor at N = 5; with the long slice, none measurable). A higher nice value did as well
/// on a quiet machine, but shrinks the writer's share: on a loaded one it could not keep up,
/// and the tick loop would wait for it. And on `cpus` (those the chains leave free), if
/// given: a writer on a chain's CPU takes turns with it.
fn leave_the_chain(cpus: Option<&[usize]>) {
    let attr = libc::sched_attr {
        size: std::mem::size_of::<libc::sched_attr>() as u32,
        sched_policy: libc::SCHED_OTHER as u32,
        sched_flags: 0,
        sched_nice: 0,
        sched_priority: 0,
        sched_runtime: WRITER_SLICE_NS,
        sched_deadline: 0,
        sched_period: 0,
    };
    // SAFETY: a valid, initialised sched_attr of the size given; pid 0 is the calling
    // thread. The kernel only reads it.
    let set = unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &raw const attr, 0) };
    if set != 0 {
        let normal = libc::sched_param { sched_priority: 0 };
        // SAFETY: as above; a refusal leaves the thread as it is.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &normal) };
    }
    if let Some(cpus) = cpus
        && let Err(e) = vtolflock_common::rt::set_affinity(cpus)
    {
        tracing::debug!("recording: the writer stays on the world's CPUs ({e})");
    }
}

/// The tick loop's end of the writer thread.
pub struct Handle {
    /// The batch the tick loop fills.
    filling: Batch,
    queue: Option<SyncSender<Batch>>,
    spent: Receiver<Batch>,
    thread: Option<JoinHandle<Result<Vec<PathBuf>, RecordError>>>,
    path: PathBuf,
    /// The writer stopped before the end: its error (warned once), for `finish`.
    failed: Option<RecordError>,
}

impl Handle {
    /// Starts the writer thread on `w`, on `cpus` if given (else where the caller may run).
    ///
    /// # Errors
    /// [`RecordError::Thread`]: the thread cannot be started.
    pub fn spawn(w: FileWriter, cpus: Option<Vec<usize>>) -> Result<Self, RecordError> {
        let path = w.opts.path.clone();
        let (queue, from_loop) = std::sync::mpsc::sync_channel(QUEUE_BATCHES);
        let (to_loop, spent) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("record".into())
            .spawn(move || run(w, cpus, from_loop, to_loop))
            .map_err(|io| RecordError::Thread {
                path: path.clone(),
                io,
            })?;
        Ok(Self {
            filling: Batch::default(),
            queue: Some(queue),
            spent,
            thread: Some(thread),
            path,
            failed: None,
        })
    }

    /// The batch to append to.
    pub fn batch(&mut self) -> &mut Batch {
        &mut self.filling
    }

    /// Whether the writer has stopped (a write failed): nothing more is recorded.
    #[must_use]
    pub fn stopped(&self) -> bool {
        self.queue.is_none()
    }

    /// Hands the filled batch to the writer, waiting while its queue is full, and goes on
    /// with an empty one (a written batch sent back, or a new one while none has come back).
    pub fn hand_over(&mut self) {
        if self.filling.is_empty() {
            return;
        }
        let Some(queue) = &self.queue else {
            self.filling.clear();
            return;
        };
        let next = self.spent.try_recv().unwrap_or_default();
        let full = std::mem::replace(&mut self.filling, next);
        if queue.send(full).is_err() {
            self.writer_stopped();
        }
    }

    /// The writer hung up early: it failed. Its error is warned now and kept for `finish`.
    fn writer_stopped(&mut self) {
        self.queue = None;
        self.filling = Batch::default();
        let e = match self.join() {
            Err(e) => e,
            Ok(_) => RecordError::Write {
                path: self.path.clone(),
                detail: "the writer thread ended before the run".into(),
            },
        };
        tracing::warn!("{e}; recording stopped, the run goes on");
        self.failed = Some(e);
    }

    fn join(&mut self) -> Result<Vec<PathBuf>, RecordError> {
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(RecordError::Panicked {
                path: self.path.clone(),
            }),
            None => Ok(Vec::new()),
        }
    }

    /// Hands over the rest and the run's end, waits for the writer to write it all and
    /// finish the files, and returns their paths.
    ///
    /// # Errors
    /// The writer's [`RecordError`], if a write failed at any time during the run.
    pub fn finish(mut self, end: Option<RunEnd>) -> Result<Vec<PathBuf>, RecordError> {
        self.close(end)
    }

    fn close(&mut self, end: Option<RunEnd>) -> Result<Vec<PathBuf>, RecordError> {
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        if self.thread.is_none() {
            return Ok(Vec::new());
        }
        self.filling.items.push(Item::End(end));
        self.hand_over();
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        self.queue = None;
        self.join()
    }
}

impl Drop for Handle {
    /// Dropped without `finish` (an error ended the run): the files are still finished.
    fn drop(&mut self) {
        if let Err(e) = self.close(None) {
            tracing::warn!("{e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::RecordRate;
    use crate::record::batch::View;
    use crate::record::read::Recording;
    use vtolflock_common::vehicle::VehicleState;

    fn options(path: PathBuf) -> RecordOptions {
        RecordOptions {
            path,
            rate: RecordRate::Hz(50.0),
            split_bytes: None,
            runner: "in-process".into(),
        }
    }

    /// Ticks `ticks` of `s`'s agents at rest where the scenario puts them, moved by `tick`
    /// mm each tick (so every hash differs), a view frame every 20th and a flush every 1000th.
    fn fill(h: &mut Handle, s: &Scenario, ticks: std::ops::Range<u64>) {
        for k in ticks {
            let states: Vec<VehicleState> = s
                .agents
                .iter()
                .map(|a| VehicleState::at_rest(a.position[0] + k as f64 * 1e-3, a.position[1]))
                .collect();
            let alive = vec![true; states.len()];
            let view = k.is_multiple_of(20).then_some(View {
                metrics: crate::metrics::Snapshot::default(),
                reference: None,
                waypoint: None,
                hops: None,
            });
            h.batch().tick(k, &states, &alive, view);
            if k.is_multiple_of(1000) {
                h.batch().items.push(Item::Flush);
            }
            if h.batch().ticks >= 100 {
                h.hand_over();
            }
        }
    }

    #[test]
    fn batches_are_written_in_order_across_hand_overs() {
        let s = Scenario::paper().expect("paper");
        let dir = std::env::temp_dir().join(format!("vtolflock-writer-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("order.mcap");
        let w = FileWriter::create(&s, options(path.clone()), 20).expect("create");
        let mut h = Handle::spawn(w, None).expect("spawn");
        fill(&mut h, &s, 0..2_501);
        let files = h
            .finish(Some(RunEnd {
                outcome: "completed".into(),
                ticks: 2_500,
                final_state_hash: "0".into(),
            }))
            .expect("finish");
        assert_eq!(files, vec![path.clone()]);
        let rec = Recording::read(&path).expect("read");
        assert!(rec.finished);
        let hashes = rec.hashes().expect("hashes");
        assert_eq!(hashes.len(), 2_501);
        let ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
        for (i, &(tick, hash)) in hashes.iter().enumerate() {
            assert_eq!(tick, i as u64);
            let states: Vec<VehicleState> = s
                .agents
                .iter()
                .map(|a| VehicleState::at_rest(a.position[0] + tick as f64 * 1e-3, a.position[1]))
                .collect();
            assert_eq!(hash, state_hash(&ids, &states), "tick {tick}");
        }
        assert_eq!(rec.on("/flock/scene").count(), 126);
        assert_eq!(rec.on("/run/summary").count(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The writer fails mid-run (the second file of a split cannot be created: a directory
    /// has its name): the tick loop is not blocked by the dead writer, `finish` returns the
    /// error with the file's name, and the first file is complete.
    #[test]
    fn a_writer_that_fails_is_an_error_naming_the_file_not_a_stall() {
        let s = Scenario::paper().expect("paper");
        let dir = std::env::temp_dir().join(format!("vtolflock-fail-{}", std::process::id()));
        let path = dir.join("run.mcap");
        let blocked = part_path(&path, 1);
        std::fs::create_dir_all(&blocked).expect("dir");
        let mut opts = options(path.clone());
        opts.split_bytes = Some(1);
        let w = FileWriter::create(&s, opts, 20).expect("create");
        let mut h = Handle::spawn(w, None).expect("spawn");
        // Far more batches than the queue holds: with the writer gone, none may wait.
        fill(&mut h, &s, 0..50_000);
        h.hand_over();
        assert!(h.stopped(), "the writer has failed and stopped");
        let err = h
            .finish(None)
            .expect_err("a file that cannot be created is an error");
        assert!(matches!(err, RecordError::Create { .. }), "{err:?}");
        let text = err.to_string();
        assert!(text.contains(&blocked.display().to_string()), "{text}");
        let first = Recording::read(&path).expect("the first file");
        assert!(first.finished, "{:?}", first.cut);
        assert_eq!(first.hashes().expect("hashes").len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A file whose header cannot be written fails at once, before any thread, naming it.
    #[test]
    fn a_sink_that_refuses_the_header_fails_create() {
        let s = Scenario::paper().expect("paper");
        let err = FileWriter::create(&s, options("/dev/full".into()), 20)
            .err()
            .expect("a full disk refuses the header");
        assert!(err.to_string().contains("/dev/full"), "{err}");
    }
}
