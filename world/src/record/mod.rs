//! Recording a run to MCAP, and the world's live snapshot.
//!
//! Both drivers of the [`WorldMachine`] (the world process and the in-process simulator) hand
//! every input through [`handle`], which calls the machine and then shows the [`Recorder`]
//! what went in, what came out and where the machine is now. The recorder only reads: a
//! lockstep run's hashes are the same with and without it. When a tick completes it records,
//! from the machine's engine, the state hash of that tick (every tick) and, every k-th tick
//! (`--record-rate`, 50 Hz of simulated time by default), the view channels: the flock as a
//! `foxglove.SceneUpdate`, the poses, the reference, the states and errors and the world's
//! hop latencies. Laser frames, waypoints and fault events are recorded as they happen; the
//! map once. So `run --record` and `sim --record` of one scenario hold the same messages, but
//! for wall-time figures (latency, detection times) and the runner in the metadata.
//!
//! In the tick loop the recorder only copies: each tick's states, and on a view frame's tick
//! the alive flags and a few figures, into a [`batch::Batch`]. It hands a batch to the
//! writer thread ([`writer`]) every 100 ticks or so and at each simulated second; the thread
//! hashes, formats, compresses and writes. Its queue is bounded: when the writer falls
//! behind, the tick loop waits (nothing is dropped; see `writer` for why).
//!
//! The file is written as it goes: chunks of at most [`CHUNK_BYTES`], zstd-compressed, and
//! each simulated second the open chunk is closed and flushed, so a run that is killed
//! leaves a file that reads up to its last second on disk (`read::Recording` reads such a
//! file to its cut). At the end the summary section (indexes, statistics) is written.

mod batch;
mod json;
pub mod read;
pub mod schema;
pub mod snapshot;
mod writer;

use crate::protocol::{Wait, WorldAction, WorldError, WorldInput, WorldMachine};
use crate::report::{Outcome, RunReport};
use batch::{Hops, Item, RunEnd, View};
use std::path::{Path, PathBuf};
use vtolflock_common::scenario::Scenario;
use vtolflock_common::vehicle::VehicleState;

/// Uncompressed bytes of one chunk: large enough to compress well, small enough that a
/// killed run loses little besides the open chunk (compressing it, ≈ 1 ms, is the writer
/// thread's, not the tick loop's).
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
    // The io errors are in the message and not also the `source` (named `io`): a chain
    // printed in full would say them twice.
    #[error("cannot create the recording {path}: {io}")]
    Create { path: PathBuf, io: std::io::Error },
    #[error("cannot write the recording {path}: {detail}")]
    Write { path: PathBuf, detail: String },
    #[error("cannot start the writer thread of the recording {path}: {io}")]
    Thread { path: PathBuf, io: std::io::Error },
    #[error("the writer thread of the recording {path} panicked; the file ends where it stopped")]
    Panicked { path: PathBuf },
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

/// Ticks per batch at most, and states per batch (N × ticks) at most: a hand-over (one
/// wake-up of the writer) per 100 ticks is nothing beside 100 ticks' hand-offs, and a batch
/// of a large flock stays under a megabyte.
const BATCH_TICKS: usize = 100;
const BATCH_STATES: usize = 16 * 1024;

/// Where the recorder's records go.
enum Sink {
    /// To the writer thread and the file.
    File(Box<writer::Handle>),
    /// Only every tick's state hash, kept in memory (`replay --verify`).
    Hashes(Vec<(u64, u64)>),
}

/// Records a run as the machine goes (see the module doc): the tick loop's side.
pub struct Recorder {
    sink: Sink,
    every: u64,
    flush_every: u64,
    batch_ticks: usize,
    /// The engine tick last recorded (None before the first).
    last_tick: Option<u64>,
    /// World-side hop latencies since the last view frame.
    hops: Hops,
    tick_started_ns: Option<u64>,
    /// The latency channel is a run of processes' (in-process there are no hops to time).
    processes: bool,
    tracking: bool,
    waypoint: Option<[f64; 2]>,
    /// The batch is due to be handed over once this input's actions are in it.
    due: bool,
}

impl Recorder {
    /// A recorder writing `opts.path` for scenario `s` (the resolved one the processes get).
    ///
    /// Its writer thread runs on the CPUs the calling thread may use now.
    ///
    /// # Errors
    /// [`RecordError`]: the file cannot be created or its header written, or the writer
    /// thread cannot be started.
    pub fn create(s: &Scenario, opts: RecordOptions) -> Result<Self, RecordError> {
        Self::create_on(s, opts, None)
    }

    /// As [`Recorder::create`], the writer thread kept off the CPUs of `busy` (indices as
    /// `wake::pin_to_cpu` takes them: the chains' of the world's wake plan) while the
    /// calling thread may use others. Call it before pinning the caller.
    ///
    /// # Errors
    /// As [`Recorder::create`].
    pub fn create_beside(
        s: &Scenario,
        opts: RecordOptions,
        busy: &[usize],
    ) -> Result<Self, RecordError> {
        let allowed = vtolflock_common::rt::allowed_cpus().unwrap_or_default();
        let taken: Vec<usize> = busy
            .iter()
            .filter_map(|&i| vtolflock_common::rt::nth_cpu(&allowed, i))
            .collect();
        let free: Vec<usize> = allowed
            .iter()
            .copied()
            .filter(|c| !taken.contains(c))
            .collect();
        Self::create_on(s, opts, (!free.is_empty()).then_some(free))
    }

    fn create_on(
        s: &Scenario,
        opts: RecordOptions,
        cpus: Option<Vec<usize>>,
    ) -> Result<Self, RecordError> {
        let every = opts.rate.every_ticks(s.rate_hz);
        let processes = opts.runner == "processes";
        let handle = writer::Handle::spawn(writer::FileWriter::create(s, opts, every)?, cpus)?;
        let handle = Box::new(handle);
        let mut r = Self::new(s, Sink::File(handle), every);
        r.processes = processes;
        Ok(r)
    }

    /// A recorder that writes no file and keeps every tick's state hash (`replay --verify`).
    #[must_use]
    pub fn hashes_only(s: &Scenario) -> Self {
        let hashes = Vec::with_capacity(s.ticks() as usize + 1);
        Self::new(
            s,
            Sink::Hashes(hashes),
            RecordRate::Hz(DEFAULT_VIEW_HZ).every_ticks(s.rate_hz),
        )
    }

    fn new(s: &Scenario, sink: Sink, every: u64) -> Self {
        Self {
            sink,
            every,
            flush_every: (s.rate_hz.round() as u64).max(1),
            batch_ticks: (BATCH_STATES / s.agents.len().max(1)).clamp(1, BATCH_TICKS),
            last_tick: None,
            hops: Hops::default(),
            tick_started_ns: None,
            processes: false,
            tracking: s.reference.is_tracking(),
            waypoint: None,
            due: false,
        }
    }

    /// The hashes kept by [`Recorder::hashes_only`]: (tick, hash).
    #[must_use]
    pub fn hashes(&self) -> &[(u64, u64)] {
        match &self.sink {
            Sink::Hashes(h) => h,
            Sink::File(_) => &[],
        }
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
        if let Sink::File(h) = &self.sink
            && h.stopped()
        {
            return;
        }
        match input {
            Some(WorldInput::Command(c)) if c.tick != u64::MAX => {
                self.hops.command(now_ns.saturating_sub(c.send_ns));
            }
            Some(WorldInput::Waypoint(w)) if w.tick != u64::MAX => {
                self.waypoint = Some(w.target);
                if let Sink::File(h) = &mut self.sink {
                    h.batch().items.push(Item::Waypoint {
                        tick: w.tick,
                        target: w.target,
                    });
                }
            }
            _ => {}
        }
        // A tick completed (its last command came in): recorded before the actions, which
        // already belong to the next tick (its sense samples, its laser frame).
        let e = m.engine();
        if self.last_tick.is_none_or(|t| e.tick() > t) {
            if let Some(t0) = self.tick_started_ns.take() {
                self.hops.tick_max_ns = self.hops.tick_max_ns.max(now_ns.saturating_sub(t0));
            }
            self.on_tick(m);
            self.last_tick = Some(e.tick());
        }
        let Sink::File(h) = &mut self.sink else {
            return;
        };
        for a in actions {
            match a {
                WorldAction::Sense { .. } if self.tick_started_ns.is_none() => {
                    self.tick_started_ns = Some(now_ns);
                }
                WorldAction::Scan => h.batch().scan(m.scan()),
                WorldAction::Log(e) => h.batch().items.push(Item::Event(e.clone())),
                _ => {}
            }
        }
        if std::mem::take(&mut self.due) {
            h.hand_over();
        }
    }

    fn on_tick(&mut self, m: &WorldMachine) {
        let e = m.engine();
        let k = e.tick();
        let h = match &mut self.sink {
            Sink::Hashes(h) => {
                h.push((k, state_hash(e.ids(), e.states())));
                return;
            }
            Sink::File(h) => h,
        };
        let view = (k.is_multiple_of(self.every) || m.wait(0) == Wait::Finished).then(|| View {
            metrics: e.metrics_now(),
            reference: self.tracking.then(|| {
                let p = e.reference_point().position;
                [p.x, p.y]
            }),
            waypoint: self.waypoint,
            hops: self.processes.then_some(self.hops),
        });
        if view.is_some() {
            self.hops = Hops::default();
        }
        let b = h.batch();
        b.tick(k, e.states(), e.alive(), view);
        if k.is_multiple_of(self.flush_every) {
            b.items.push(Item::Flush);
            self.due = true;
        }
        self.due |= b.ticks >= self.batch_ticks;
    }

    /// Records the run's end, waits for the writer to write everything and finish the files
    /// (their summary sections), and returns the files written.
    ///
    /// # Errors
    /// The writer's [`RecordError`] (naming the file) if any write failed during the run:
    /// the recording then ends where it failed.
    pub fn finish(self, report: Option<&RunReport>) -> Result<Vec<PathBuf>, RecordError> {
        let Sink::File(h) = self.sink else {
            return Ok(Vec::new());
        };
        let h = *h;
        h.finish(report.map(|r| RunEnd {
            outcome: match &r.outcome {
                Outcome::Completed => "completed".to_string(),
                Outcome::Diverged(d) => format!("diverged: {d}"),
                Outcome::Interrupted => "interrupted".to_string(),
                Outcome::Failed(c) => format!("failed: {c}"),
            },
            ticks: r.ticks,
            final_state_hash: r.final_state_hash(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
