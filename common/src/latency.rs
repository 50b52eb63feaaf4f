//! Per-hop latency from the payloads' CLOCK_MONOTONIC send stamps, in HDR histograms that
//! are sized at start-up, so recording on the tick path never allocates.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// Highest latency tracked, ns (10 s); above it values saturate.
const MAX_NS: u64 = 10_000_000_000;

/// Significant decimal digits kept: a recorded value is exact to within 1 % (HDR's
/// guarantee; here at most 1/128 ≈ 0.8 %: 7.8 µs ± 0.06 µs, 3 ms ± 24 µs). Three digits
/// (0.1 %) need 25 600 counters instead of 3 584 (200 KiB instead of 28 KiB per histogram,
/// and a 230 KiB buffer to serialise each one when the process exits), for a precision the
/// microsecond jitter of the hops never uses.
const SIGNIFICANT_DIGITS: u8 = 2;

#[derive(Debug, thiserror::Error)]
pub enum LatencyError {
    #[error("histogram bounds: {0}")]
    Create(String),
    #[error("histogram bytes: {0}")]
    Codec(String),
}

/// Values a recorder holds before it adds them to its histogram. The histogram's code and
/// counters lie on pages of their own (28 KiB of counters), which a turn that records into
/// them walks in from a cold TLB; in batches they are touched once in this many records.
const BATCH: usize = 32;

/// One hop's histogram, in ns.
#[derive(Debug, Clone)]
pub struct HopRecorder {
    hist: Histogram<u64>,
    /// Recorded, not yet in `hist`: the first `pending_len`.
    pending: [u64; BATCH],
    pending_len: usize,
}

impl HopRecorder {
    /// # Errors
    /// Never for these fixed bounds; kept typed for symmetry.
    pub fn new() -> Result<Self, LatencyError> {
        Histogram::new_with_bounds(1, MAX_NS, SIGNIFICANT_DIGITS)
            .map(Self::from_histogram)
            .map_err(|e| LatencyError::Create(format!("{e:?}")))
    }

    fn from_histogram(hist: Histogram<u64>) -> Self {
        Self {
            hist,
            pending: [0; BATCH],
            pending_len: 0,
        }
    }

    /// Records `now − send_ns` (0 if the clocks disagree).
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn record_since(&mut self, send_ns: u64, now_ns: u64) {
        self.pending[self.pending_len] = now_ns.saturating_sub(send_ns).max(1);
        self.pending_len += 1;
        if self.pending_len == BATCH {
            self.flush();
        }
    }

    #[cold]
    fn flush(&mut self) {
        for &ns in &self.pending[..self.pending_len] {
            self.hist.saturating_record(ns);
        }
        self.pending_len = 0;
    }

    /// The histogram with every value recorded so far.
    fn settled(&self) -> Cow<'_, Histogram<u64>> {
        if self.pending_len == 0 {
            return Cow::Borrowed(&self.hist);
        }
        let mut hist = self.hist.clone();
        for &ns in &self.pending[..self.pending_len] {
            hist.saturating_record(ns);
        }
        Cow::Owned(hist)
    }

    pub fn merge(&mut self, other: &HopRecorder) {
        self.flush();
        // Same bounds on both sides, so adding cannot fail.
        let _ = self.hist.add(&*other.settled());
    }

    /// # Errors
    /// [`LatencyError::Codec`].
    pub fn to_bytes(&self) -> Result<Vec<u8>, LatencyError> {
        let mut out = Vec::new();
        V2Serializer::new()
            .serialize(&*self.settled(), &mut out)
            .map_err(|e| LatencyError::Codec(format!("{e:?}")))?;
        Ok(out)
    }

    /// # Errors
    /// [`LatencyError::Codec`] for bytes that are not an HDR V2 histogram.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LatencyError> {
        let hist: Histogram<u64> = Deserializer::new()
            .deserialize(&mut &bytes[..])
            .map_err(|e| LatencyError::Codec(format!("{e:?}")))?;
        Ok(Self::from_histogram(hist))
    }

    #[must_use]
    pub fn stats(&self) -> HopStats {
        let us = |ns: u64| ns as f64 / 1e3;
        let hist = self.settled();
        HopStats {
            count: hist.len(),
            p50_us: us(hist.value_at_quantile(0.5)),
            p90_us: us(hist.value_at_quantile(0.9)),
            p99_us: us(hist.value_at_quantile(0.99)),
            p999_us: us(hist.value_at_quantile(0.999)),
            max_us: us(hist.max()),
        }
    }
}

/// What the summary shows of one hop, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HopStats {
    pub count: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

/// What an agent leaves in the run directory when it exits: its counters and its two hops
/// (serialised histograms; empty if they could not be written).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct AgentExitFile {
    pub dropped_non_finite: u64,
    pub ignored_strangers: u64,
    pub link_dropped: u64,
    pub link_delayed: u64,
    pub rejoins: u64,
    pub stale_ticks: u64,
    /// Records its sense and neighbour readers lost in the sample table ([`crate::mailbox::Inbox::lost`]).
    pub samples_lost: u64,
    /// CPU time per tick from the end of the first tick on (see [`crate::cpu::TickCpu`]).
    pub cpu_ns_per_tick: Option<f64>,
    pub sense: Vec<u8>,
    pub neighbour: Vec<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_ordered_and_survive_a_round_trip() {
        let mut r = HopRecorder::new().expect("bounds");
        for i in 1..=1000u64 {
            r.record_since(0, i * 1000);
        }
        let s = r.stats();
        assert_eq!(s.count, 1000);
        // Within the histogram's resolution (1 %, see SIGNIFICANT_DIGITS).
        assert!((s.p50_us - 500.0).abs() <= 5.0, "{s:?}");
        assert!(
            s.p50_us <= s.p90_us
                && s.p90_us <= s.p99_us
                && s.p99_us <= s.p999_us
                && s.p999_us <= s.max_us
        );
        let back = HopRecorder::from_bytes(&r.to_bytes().expect("encode")).expect("decode");
        assert_eq!(back.stats(), s);
        let mut merged = back.clone();
        merged.merge(&r);
        assert_eq!(merged.stats().count, 2000);
        // A send stamp later than now counts as the smallest latency, not a panic.
        r.record_since(10, 5);
        assert_eq!(r.stats().count, 1001);
    }

    /// Values still in a batch count for every reader, as if recorded one by one.
    #[test]
    fn every_reader_sees_the_values_a_batch_still_holds() {
        for n in [0, 1, BATCH - 1, BATCH, BATCH + 1, 3 * BATCH + 7] {
            let mut batched = HopRecorder::new().expect("bounds");
            let mut direct =
                Histogram::<u64>::new_with_bounds(1, MAX_NS, SIGNIFICANT_DIGITS).expect("bounds");
            for i in 0..n as u64 {
                let ns = 1_000 + i * 7_919 % 50_000;
                batched.record_since(0, ns);
                direct.saturating_record(ns);
            }
            let want = HopRecorder::from_histogram(direct.clone()).stats();
            assert_eq!(want.count, n as u64);
            assert_eq!(batched.stats(), want, "n = {n}");
            let decoded =
                HopRecorder::from_bytes(&batched.to_bytes().expect("encode")).expect("decode");
            assert_eq!(decoded.stats(), want, "n = {n}: bytes");
            // Both sides of a merge may hold a batch.
            let mut merged = batched.clone();
            merged.record_since(0, 123_456);
            merged.merge(&batched);
            direct.add(direct.clone()).expect("same bounds");
            direct.saturating_record(123_456);
            assert_eq!(
                merged.stats(),
                HopRecorder::from_histogram(direct).stats(),
                "n = {n}: merge"
            );
        }
    }
}
