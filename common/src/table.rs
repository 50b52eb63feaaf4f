//! The sample table (`[transport] samples = "table"`): the tick's hot samples (the world's
//! sense records, the agents' neighbour terms and commands) in one shared-memory file of the
//! run, written in place, instead of an iceoryx2 service per agent and kind.
//!
//! Why: the gang skeleton of `bench lockstep`, whose agents each read one iceoryx2 sample and
//! loan one, cost an agent 8.0 µs of CPU a tick at N = 100 and 11.2 µs at N = 256; the same
//! skeleton over a table of rows, 5.7 and 5.3 µs, and its world a third
//! (docs/performance-log.md). Each iceoryx2 port a turn touches brings its own segments,
//! connection and sample headers into the cache; with 128 processes a CPU, that is what
//! grows with N.
//!
//! Each channel is a [`Ring`]: one writer, any number of readers, each reader with its own
//! cursor in its own memory, and the oldest record overwritten when a reader falls behind by
//! the ring's capacity, which is the service's buffer size (`subscriber_max_buffer_size` with
//! safe overflow): a reader loses what an iceoryx2 subscriber of the same buffer would. A
//! reader starts at the ring's head, as a new subscriber without history does, so a
//! restarted process reads only what is written after it opened; a writer continues at the
//! head it finds, so the readers of a restarted writer read on. A slot is a seqlock: its
//! sequence is odd while it is written, and a read that overlaps a write (or finds the slot
//! of a writer that died writing it) is dropped, as a lost record. One difference: iceoryx2
//! discards a dead publisher's unread samples once a subscriber sees it gone, while a ring
//! keeps a dead writer's unread records (at most its capacity) for its readers; every
//! reader matches each record by its tick, as it must for a late record anyway, so an old
//! one is ignored either way.
//!
//! The file is `/dev/shm/<run prefix>samples` ([`crate::shm_map`]): the run's clean-up by
//! prefix removes it with iceoryx2's files.

use crate::messages::{CommandMsg, NeighbourMsg, SenseMsg};
use crate::run::RunId;
use crate::shm_map::{self, Creation, ShmMap};
use std::io;
use std::marker::PhantomData;
use std::mem::{MaybeUninit, align_of, size_of};
use std::sync::atomic::{AtomicU64, Ordering, fence};

/// Records of the world's sense service per agent (its subscriber buffer).
pub const SENSE_SLOTS: usize = 2;
/// Records of an agent's neighbour service: at tick k at most ticks k−1 and k are unread.
pub const NEIGHBOUR_SLOTS: usize = 4;
/// Records of an agent's command service.
pub const COMMAND_SLOTS: usize = 4;

const LINE: usize = 64;

/// A payload the table may carry: copied as whole 8-byte words.
///
/// # Safety
/// `#[repr(C)]`, a size that is a multiple of 8, alignment 8, no padding bytes (every
/// byte of a value is initialised), and no pointers: the bytes of a value read back in
/// another process are that value.
pub unsafe trait TableRecord: Copy + 'static {}

// SAFETY: #[repr(C)] structs of u64/f64 fields and u32 pairs, no padding (crate::messages).
unsafe impl TableRecord for SenseMsg {}
// SAFETY: as above.
unsafe impl TableRecord for NeighbourMsg {}
// SAFETY: as above.
unsafe impl TableRecord for CommandMsg {}

const fn words_of<T>() -> usize {
    size_of::<T>() / 8
}

/// Bytes of one slot of `T`: its sequence word and the record, whole lines.
const fn slot_bytes<T>() -> usize {
    (8 + size_of::<T>()).div_ceil(LINE) * LINE
}

/// Bytes of a ring of `slots` records of `T`: the head's line, then the slots.
const fn ring_bytes<T>(slots: usize) -> usize {
    LINE + slots * slot_bytes::<T>()
}

const SENSE_RING: usize = ring_bytes::<SenseMsg>(SENSE_SLOTS);
const NEIGHBOUR_RING: usize = ring_bytes::<NeighbourMsg>(NEIGHBOUR_SLOTS);
const COMMAND_RING: usize = ring_bytes::<CommandMsg>(COMMAND_SLOTS);
/// One agent's three rings, side by side.
const ROW: usize = SENSE_RING + NEIGHBOUR_RING + COMMAND_RING;

/// A run's table, mapped: a row of three rings per agent (by scenario index).
#[derive(Debug)]
pub struct SampleTable {
    map: ShmMap,
    agents: usize,
}

impl SampleTable {
    /// Opens the run's table for `agents` agents, making it if this process is the first
    /// (the world and the agents start in any order; a new file is all zeros: empty rings).
    ///
    /// # Errors
    /// The OS error of opening, sizing or mapping it, with its path.
    pub fn open(run: &RunId, agents: usize) -> io::Result<Self> {
        Self::open_as(run, agents, Creation::Either)
    }

    /// The table of run `run` if its `scenario`'s samples go through one (`[transport]
    /// samples`), opened as [`Self::open`] does; `None` on ports.
    ///
    /// # Errors
    /// As [`Self::open`].
    pub fn open_if_used(
        run: &RunId,
        scenario: &crate::scenario::Scenario,
    ) -> io::Result<Option<Self>> {
        match scenario.transport.samples.uses_table() {
            true => Self::open(run, scenario.agents.len()).map(Some),
            false => Ok(None),
        }
    }

    /// Opens the table of a run that has made it, for a tool that looks on: a run that has
    /// ended is an error, never a new file left behind.
    ///
    /// # Errors
    /// As [`Self::open`], and `NotFound` when the run has no table.
    pub fn open_existing(run: &RunId, agents: usize) -> io::Result<Self> {
        Self::open_as(run, agents, Creation::Existing)
    }

    fn open_as(run: &RunId, agents: usize, how: Creation) -> io::Result<Self> {
        let len = agents.max(1) * ROW;
        let map = ShmMap::open(&shm_map::path(run, "samples"), len, how)?;
        Ok(Self { map, agents })
    }

    /// The world's sense records to agent `index`.
    #[must_use]
    pub fn sense(&self, index: usize) -> Ring<'_, SenseMsg> {
        self.ring(index, 0, SENSE_SLOTS)
    }

    /// Agent `index`'s neighbour terms.
    #[must_use]
    pub fn neighbour(&self, index: usize) -> Ring<'_, NeighbourMsg> {
        self.ring(index, SENSE_RING, NEIGHBOUR_SLOTS)
    }

    /// Agent `index`'s commands to the world.
    #[must_use]
    pub fn command(&self, index: usize) -> Ring<'_, CommandMsg> {
        self.ring(index, SENSE_RING + NEIGHBOUR_RING, COMMAND_SLOTS)
    }

    fn ring<T: TableRecord>(&self, index: usize, offset: usize, slots: usize) -> Ring<'_, T> {
        assert!(
            index < self.agents,
            "sample table row {index} of {}",
            self.agents
        );
        let () = Ring::<T>::FITS;
        // SAFETY: the ring lies inside row `index` of the mapping (checked above), at a
        // multiple of 64 bytes from its page-aligned start; it is read and written only
        // through the atomics of `Ring`, and lives as long as `self`.
        let base = unsafe { self.map.as_ptr().add(index * ROW + offset) };
        Ring {
            base,
            slots,
            _table: PhantomData,
        }
    }
}

/// One channel of the table: a head and `slots` seqlocked slots of `T`.
#[derive(Debug, Clone, Copy)]
pub struct Ring<'t, T> {
    base: *mut u8,
    slots: usize,
    _table: PhantomData<&'t T>,
}

// SAFETY: the ring is memory of a mapping that outlives 't, touched only through atomics.
unsafe impl<T> Send for Ring<'_, T> {}

impl<T: TableRecord> Ring<'_, T> {
    /// Whole 8-byte words, 8-aligned: the copies read and write `u64`s in place.
    const FITS: () = assert!(size_of::<T>().is_multiple_of(8) && align_of::<T>() == 8);

    fn word(&self, offset_bytes: usize) -> &AtomicU64 {
        // SAFETY: every offset used is inside the ring's bytes and 8-aligned; an AtomicU64
        // accepts any bits; the mapping outlives the ring's lifetime.
        unsafe { &*self.base.add(offset_bytes).cast::<AtomicU64>() }
    }

    fn head(&self) -> &AtomicU64 {
        self.word(0)
    }

    /// Slot of record number `n`: its sequence word and its first data word's offset.
    fn slot(&self, n: u64) -> (&AtomicU64, usize) {
        let at = LINE + (n % self.slots as u64) as usize * slot_bytes::<T>();
        (self.word(at), at + 8)
    }

    /// Records written so far (the next one's number).
    #[must_use]
    pub fn written(&self) -> u64 {
        self.head().load(Ordering::Acquire)
    }

    /// Writes `record` as the next one, over the oldest. One writer at a time per ring.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn push(&self, record: &T) {
        let n = self.head().load(Ordering::Acquire);
        let (seq, data) = self.slot(n);
        seq.store(2 * n + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        let words = std::ptr::from_ref(record).cast::<u64>();
        for w in 0..words_of::<T>() {
            // SAFETY: `record` is `words_of::<T>()` whole initialised words (TableRecord).
            let v = unsafe { words.add(w).read() };
            self.word(data + 8 * w).store(v, Ordering::Relaxed);
        }
        seq.store(2 * n + 2, Ordering::Release);
        self.head().store(n + 1, Ordering::Release);
    }

    /// A reader that will read the records written from now on.
    #[must_use]
    pub fn reader(&self) -> RingReader {
        RingReader {
            next: self.written(),
            lost: 0,
        }
    }

    /// Record number `n`, if it is still in its slot, whole.
    fn read(&self, n: u64) -> Option<T> {
        let (seq, data) = self.slot(n);
        let before = seq.load(Ordering::Acquire);
        if before != 2 * n + 2 {
            return None;
        }
        let mut out = MaybeUninit::<T>::uninit();
        let words = out.as_mut_ptr().cast::<u64>();
        for w in 0..words_of::<T>() {
            let v = self.word(data + 8 * w).load(Ordering::Relaxed);
            // SAFETY: inside `out`, which is `words_of::<T>()` words long and 8-aligned.
            unsafe { words.add(w).write(v) };
        }
        fence(Ordering::Acquire);
        if seq.load(Ordering::Relaxed) != before {
            return None;
        }
        // SAFETY: every word was written, from a record `push` wrote whole (the sequence
        // was the same even value before and after the copy), and a TableRecord's bytes
        // are its value.
        Some(unsafe { out.assume_init() })
    }
}

/// A reader's place in one ring: the number of the next record it reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RingReader {
    next: u64,
    lost: u64,
}

impl RingReader {
    /// The next record of `ring` not yet read, skipping those overwritten since (counted in
    /// [`Self::lost`]); `None` when it has read all that is written.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn take<T: TableRecord>(&mut self, ring: &Ring<'_, T>) -> Option<T> {
        loop {
            // Read again each time round: a writer that laps this reader during the loop
            // leaves newer records behind the ones it overwrote.
            let written = ring.written();
            if self.next >= written {
                return None;
            }
            let oldest = written.saturating_sub(ring.slots as u64);
            if self.next < oldest {
                self.lost += oldest - self.next;
                self.next = oldest;
            }
            let n = self.next;
            self.next += 1;
            match ring.read(n) {
                Some(r) => return Some(r),
                None => self.lost += 1,
            }
        }
    }

    /// Records this reader never got: overwritten before it looked, or torn.
    #[must_use]
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::ScratchRun;

    fn command(tick: u64) -> CommandMsg {
        CommandMsg {
            tick,
            send_ns: 7,
            agent_id: 3,
            status: 0,
            pid: 42,
            _reserved: 0,
            thrust: tick as f64 * 0.5,
            moment: -1.25,
        }
    }

    #[test]
    fn rows_and_rings_do_not_overlap_and_slots_are_whole_lines() {
        assert_eq!(slot_bytes::<CommandMsg>() % LINE, 0);
        assert!(slot_bytes::<SenseMsg>() >= 8 + size_of::<SenseMsg>());
        assert_eq!(ROW % LINE, 0);
        let run = ScratchRun::new();
        let t = SampleTable::open(&run, 3).expect("table");
        for i in 0..3 {
            t.command(i).push(&command(i as u64));
            t.neighbour(i).push(&NeighbourMsg {
                tick: 10 + i as u64,
                send_ns: 0,
                sender_id: i as u32,
                _reserved: 0,
                position_error: [1.0, 2.0],
                velocity_error: [3.0, 4.0],
                virtual_velocity_error: [5.0, f64::MIN_POSITIVE],
            });
        }
        for i in 0..3 {
            let mut r = RingReader { next: 0, lost: 0 };
            assert_eq!(r.take(&t.command(i)), Some(command(i as u64)));
            let mut r = RingReader { next: 0, lost: 0 };
            let n = r.take(&t.neighbour(i)).expect("terms");
            assert_eq!((n.tick, n.sender_id), (10 + i as u64, i as u32));
            assert_eq!(t.sense(i).written(), 0, "nothing in the sense ring");
        }
    }

    #[test]
    fn a_reader_gets_each_record_once_in_order_from_another_opener() {
        let run = ScratchRun::new();
        let writer = SampleTable::open(&run, 2).expect("writer");
        let reader_side = SampleTable::open(&run, 2).expect("reader");
        let ring = reader_side.command(1);
        let mut r = ring.reader();
        assert_eq!(r.take(&ring), None, "empty");
        for k in 0..3 {
            writer.command(1).push(&command(k));
        }
        let got: Vec<u64> = std::iter::from_fn(|| r.take(&ring))
            .map(|c| c.tick)
            .collect();
        assert_eq!(got, [0, 1, 2]);
        assert_eq!(r.take(&ring), None, "each once");
        assert_eq!(r.lost(), 0);
    }

    #[test]
    fn a_slow_reader_loses_the_oldest_as_a_full_subscriber_buffer_does() {
        let run = ScratchRun::new();
        let t = SampleTable::open(&run, 1).expect("table");
        let ring = t.command(0);
        let mut r = ring.reader();
        for k in 0..(COMMAND_SLOTS as u64 + 3) {
            ring.push(&command(k));
        }
        let got: Vec<u64> = std::iter::from_fn(|| r.take(&ring))
            .map(|c| c.tick)
            .collect();
        assert_eq!(got, [3, 4, 5, 6], "the newest COMMAND_SLOTS");
        assert_eq!(r.lost(), 3);
    }

    #[test]
    fn a_new_reader_starts_at_the_head_and_a_new_writer_continues_there() {
        let run = ScratchRun::new();
        let t = SampleTable::open(&run, 1).expect("table");
        t.sense(0).push(&SenseMsg {
            tick: 1,
            send_ns: 0,
            agent_id: 0,
            flags: 0,
            state: [0.0; 6],
            removed: [0; crate::messages::REMOVED_WORDS],
            reference: [0.0; 6],
        });
        let ring = t.command(0);
        ring.push(&command(0));
        let mut old = ring.reader();
        ring.push(&command(1));
        // A restarted process: another mapping, a new reader and a new writer.
        let again = SampleTable::open(&run, 1).expect("reopened");
        let mut new = again.command(0).reader();
        assert_eq!(new.take(&again.command(0)), None, "no history");
        again.command(0).push(&command(2));
        assert_eq!(new.take(&again.command(0)).map(|c| c.tick), Some(2));
        let got: Vec<u64> = std::iter::from_fn(|| old.take(&ring))
            .map(|c| c.tick)
            .collect();
        assert_eq!(got, [1, 2], "the old reader reads on across the new writer");
    }

    #[test]
    fn a_slot_left_half_written_is_lost_not_read() {
        let run = ScratchRun::new();
        let t = SampleTable::open(&run, 1).expect("table");
        let ring = t.command(0);
        let mut r = ring.reader();
        ring.push(&command(0));
        ring.push(&command(1));
        // A writer that died inside `push` of record 1: its slot's sequence left odd.
        ring.slot(1).0.store(3, Ordering::Relaxed);
        assert_eq!(r.take(&ring).map(|c| c.tick), Some(0));
        assert_eq!(r.take(&ring), None);
        assert_eq!(r.lost(), 1);
    }

    #[test]
    fn readers_racing_a_writer_never_see_a_torn_record() {
        let run = ScratchRun::new();
        let t = std::sync::Arc::new(SampleTable::open(&run, 1).expect("table"));
        let writer = std::sync::Arc::clone(&t);
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop = std::sync::Arc::clone(&done);
        let w = std::thread::spawn(move || {
            for k in 0..200_000u64 {
                writer.command(0).push(&command(k));
            }
            stop.store(true, Ordering::SeqCst);
        });
        let ring = t.command(0);
        let mut r = RingReader { next: 0, lost: 0 };
        let (mut seen, mut last) = (0u64, None::<u64>);
        while !done.load(Ordering::SeqCst) || ring.written() > r.next {
            while let Some(c) = r.take(&ring) {
                assert_eq!(c, command(c.tick), "a record whole");
                assert!(last.is_none_or(|l| c.tick > l), "in order");
                last = Some(c.tick);
                seen += 1;
            }
        }
        w.join().expect("writer");
        assert_eq!(
            seen + r.lost(),
            200_000,
            "every record read or counted lost"
        );
        assert_eq!(last, Some(199_999));
    }

    #[test]
    fn a_tool_opens_only_a_table_that_is_there() {
        let run = ScratchRun::new();
        let err = SampleTable::open_existing(&run, 2).expect_err("no table yet");
        assert_eq!(err.kind(), io::ErrorKind::NotFound);
        assert!(run.leftovers().is_empty(), "the look made no file");
        let t = SampleTable::open(&run, 2).expect("made");
        t.command(1).push(&command(5));
        let tool = SampleTable::open_existing(&run, 2).expect("there now");
        assert_eq!(tool.command(1).written(), 1);
    }

    #[test]
    #[should_panic(expected = "sample table row 2 of 2")]
    fn a_row_past_the_end_is_refused() {
        let run = ScratchRun::new();
        let t = SampleTable::open(&run, 2).expect("table");
        let _ = t.command(2);
    }
}
