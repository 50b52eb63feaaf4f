//! The table of a table skeleton ([`super::bench_floor::SkeletonWake::GangTable`]): one
//! shared-memory file per run with a row per agent, in place of the iceoryx2 sample ports of
//! the gang skeleton. The world writes agent i's sample into row i's sense line and bumps the
//! group's gang word; the agent reads it, writes its answer into its own line of the row and
//! counts itself in. Nothing is loaned, queued or freed: a turn touches two lines.
//!
//! Each line has one writer. Its stamp is written last with `Release` and read first with
//! `Acquire`, so a reader that sees a stamp sees the values written before it; the lockstep
//! makes the rest safe: the world writes tick k + 1's sample only after every tick-k answer is
//! in, that is after the agent is done reading tick k's.
//!
//! The file is `/dev/shm/<run prefix>skeleton-table` ([`vtolflock_common::shm_map`]): the
//! floor's guard removes it with the run's other files.

use std::io;
use std::sync::atomic::{AtomicU64, Ordering};
use vtolflock_common::run::RunId;
use vtolflock_common::shm_map::{self, Creation, ShmMap};

/// A stamp no write has made: a new file reads as zeros.
const EMPTY: u64 = 0;

/// One writer's record: a stamp (the tick + 1; [`EMPTY`] before the first write), flags and
/// six values, alone on its cache line.
#[repr(C, align(64))]
struct Line {
    stamp: AtomicU64,
    flags: AtomicU64,
    values: [AtomicU64; 6],
}

/// An agent's row: the world's sample and the agent's answer.
#[repr(C)]
struct Row {
    sense: Line,
    answer: Line,
}

/// What a line held when it was read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    pub tick: u64,
    pub flags: u64,
    pub values: [f64; 6],
}

/// A run's table, mapped.
#[derive(Debug)]
pub struct Table {
    map: ShmMap,
    rows: usize,
}

impl Table {
    /// Opens the run's table of `rows` rows, making it if this process is the first.
    ///
    /// # Errors
    /// The OS error of opening, sizing or mapping it, with its path.
    pub fn open(run: &RunId, rows: usize) -> io::Result<Self> {
        let len = rows.max(1) * size_of::<Row>();
        let map = ShmMap::open(&shm_map::path(run, "skeleton-table"), len, Creation::Either)?;
        Ok(Self { map, rows })
    }

    fn row(&self, i: usize) -> &Row {
        assert!(i < self.rows, "table row {i} of {}", self.rows);
        // SAFETY: row i lies inside the page-aligned mapping of `rows` rows (checked above),
        // is 64-byte aligned, and holds only atomics, for which any bytes are valid.
        unsafe { &*self.map.as_ptr().cast::<Row>().add(i) }
    }

    /// The world's tick-`tick` sample for agent `i`.
    pub fn put_sense(&self, i: usize, r: &Record) {
        put(&self.row(i).sense, r);
    }

    /// Agent `i`'s sample, if one was written.
    #[must_use]
    pub fn sense(&self, i: usize) -> Option<Record> {
        get(&self.row(i).sense)
    }

    /// Agent `i`'s answer.
    pub fn put_answer(&self, i: usize, r: &Record) {
        put(&self.row(i).answer, r);
    }

    /// The tick of agent `i`'s last answer, if it answered.
    #[must_use]
    pub fn answer_tick(&self, i: usize) -> Option<u64> {
        stamp_tick(self.row(i).answer.stamp.load(Ordering::Acquire))
    }
}

fn stamp_tick(stamp: u64) -> Option<u64> {
    (stamp != EMPTY).then(|| stamp - 1)
}

fn put(line: &Line, r: &Record) {
    line.flags.store(r.flags, Ordering::Relaxed);
    for (slot, v) in line.values.iter().zip(r.values) {
        slot.store(v.to_bits(), Ordering::Relaxed);
    }
    line.stamp.store(r.tick.wrapping_add(1), Ordering::Release);
}

fn get(line: &Line) -> Option<Record> {
    let tick = stamp_tick(line.stamp.load(Ordering::Acquire))?;
    Some(Record {
        tick,
        flags: line.flags.load(Ordering::Relaxed),
        values: line
            .values
            .each_ref()
            .map(|v| f64::from_bits(v.load(Ordering::Relaxed))),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::run::ScratchRun;

    #[test]
    fn each_line_shows_its_last_write_to_every_opener() {
        let run = &ScratchRun::new();
        let world = Table::open(run, 3).expect("world");
        let agent = Table::open(run, 3).expect("agent");
        assert_eq!(size_of::<Row>(), 128, "two lines a row");
        assert_eq!(agent.sense(1), None, "a new table holds nothing");
        assert_eq!(world.answer_tick(1), None);
        let r = Record {
            tick: 0,
            flags: 1,
            values: [0.5, -1.0, 2.0, 0.0, 3.25, f64::MAX],
        };
        world.put_sense(1, &r);
        assert_eq!(agent.sense(1), Some(r), "tick 0 is a stamp, not emptiness");
        assert_eq!(agent.sense(0), None, "rows are apart");
        agent.put_answer(1, &Record { tick: 7, ..r });
        assert_eq!(world.answer_tick(1), Some(7));
        drop((world, agent));
        assert_eq!(run.leftovers().len(), 1, "one file, under the run's prefix");
    }

    #[test]
    #[should_panic(expected = "table row 3 of 3")]
    fn a_row_past_the_end_is_refused() {
        let run = ScratchRun::new();
        let t = Table::open(&run, 3).expect("table");
        let _ = t.sense(3);
    }
}
