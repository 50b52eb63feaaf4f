//! What the tick loop hands the writer thread: a stretch of the run copied out of the
//! machine, in the order it happened.
//!
//! The tick loop's share of recording is this copy: a tick's states (N × 48 bytes, for the
//! hash and the view frame) and, on a view frame's tick, its alive flags and a few figures.
//! Everything else (the hash, the JSON, zstd, the file) happens in the writer thread from
//! these. A batch's vectors keep their capacity: the writer sends each batch back once it is
//! written, and the tick loop refills it, so a run allocates a handful of batches at its
//! start and none after.

use crate::event_log::LoggedEvent;
use crate::metrics::Snapshot;
use vtolflock_common::messages::ScanMsg;
use vtolflock_common::vehicle::VehicleState;

/// The world's hop latencies since the last view frame, ns (a run of processes).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Hops {
    pub commands: u64,
    pub command_max_ns: u64,
    pub command_sum_ns: u64,
    pub tick_max_ns: u64,
}

impl Hops {
    pub fn command(&mut self, latency_ns: u64) {
        self.command_max_ns = self.command_max_ns.max(latency_ns);
        self.command_sum_ns += latency_ns;
        self.commands += 1;
    }
}

/// A view frame's figures beside the states and alive flags.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub metrics: Snapshot,
    /// r_d, if the scenario tracks a reference.
    pub reference: Option<[f64; 2]>,
    /// The waypoint the planner sent last.
    pub waypoint: Option<[f64; 2]>,
    /// `None` in-process: no hops to time, no `/latency`.
    pub hops: Option<Hops>,
}

/// How the run ended, for `/run/summary`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunEnd {
    pub outcome: String,
    pub ticks: u64,
    pub final_state_hash: String,
}

/// One thing to write, in the order the machine did it.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// Tick `tick` completed: its states are the batch's next N states and, with a view
    /// frame, its alive flags the batch's next N flags (N: the scenario's agents).
    Tick {
        tick: u64,
        view: Option<View>,
    },
    Waypoint {
        tick: u64,
        target: [f64; 2],
    },
    /// The batch's next laser frame.
    Scan,
    Event(LoggedEvent),
    /// A simulated second is complete: close the open chunk and write it out (so that a
    /// killed world leaves it on disk), then start the next file if this one is full.
    Flush,
    /// The run is over (`None`: ended by an error): the summary message and section.
    End(Option<RunEnd>),
}

/// A stretch of the run: items, and the data they refer to in order.
#[derive(Debug, Default)]
pub struct Batch {
    pub items: Vec<Item>,
    pub states: Vec<VehicleState>,
    pub alive: Vec<bool>,
    pub scans: Vec<ScanMsg>,
    /// `Item::Tick`s in `items`.
    pub ticks: usize,
}

impl Batch {
    /// Empties the batch, keeping its capacity.
    pub fn clear(&mut self) {
        self.items.clear();
        self.states.clear();
        self.alive.clear();
        self.scans.clear();
        self.ticks = 0;
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Appends tick `tick`: its states and, with a view frame, its alive flags.
    pub fn tick(&mut self, tick: u64, states: &[VehicleState], alive: &[bool], view: Option<View>) {
        self.states.extend_from_slice(states);
        if view.is_some() {
            self.alive.extend_from_slice(alive);
        }
        self.items.push(Item::Tick { tick, view });
        self.ticks += 1;
    }

    pub fn scan(&mut self, scan: &ScanMsg) {
        self.scans.push(*scan);
        self.items.push(Item::Scan);
    }
}
