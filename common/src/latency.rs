//! Per-hop latency from the payloads' CLOCK_MONOTONIC send stamps, in HDR histograms that
//! are sized at start-up, so recording on the tick path never allocates.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use serde::{Deserialize, Serialize};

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

/// One hop's histogram, in ns.
#[derive(Debug, Clone)]
pub struct HopRecorder {
    hist: Histogram<u64>,
}

impl HopRecorder {
    /// # Errors
    /// Never for these fixed bounds; kept typed for symmetry.
    pub fn new() -> Result<Self, LatencyError> {
        Histogram::new_with_bounds(1, MAX_NS, SIGNIFICANT_DIGITS)
            .map(|hist| Self { hist })
            .map_err(|e| LatencyError::Create(format!("{e:?}")))
    }

    /// Records `now − send_ns` (0 if the clocks disagree).
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn record_since(&mut self, send_ns: u64, now_ns: u64) {
        self.hist
            .saturating_record(now_ns.saturating_sub(send_ns).max(1));
    }

    pub fn merge(&mut self, other: &HopRecorder) {
        // Same bounds on both sides, so adding cannot fail.
        let _ = self.hist.add(&other.hist);
    }

    /// # Errors
    /// [`LatencyError::Codec`].
    pub fn to_bytes(&self) -> Result<Vec<u8>, LatencyError> {
        let mut out = Vec::new();
        V2Serializer::new()
            .serialize(&self.hist, &mut out)
            .map_err(|e| LatencyError::Codec(format!("{e:?}")))?;
        Ok(out)
    }

    /// # Errors
    /// [`LatencyError::Codec`] for bytes that are not an HDR V2 histogram.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LatencyError> {
        let hist: Histogram<u64> = Deserializer::new()
            .deserialize(&mut &bytes[..])
            .map_err(|e| LatencyError::Codec(format!("{e:?}")))?;
        Ok(Self { hist })
    }

    #[must_use]
    pub fn stats(&self) -> HopStats {
        let us = |ns: u64| ns as f64 / 1e3;
        HopStats {
            count: self.hist.len(),
            p50_us: us(self.hist.value_at_quantile(0.5)),
            p90_us: us(self.hist.value_at_quantile(0.9)),
            p99_us: us(self.hist.value_at_quantile(0.99)),
            p999_us: us(self.hist.value_at_quantile(0.999)),
            max_us: us(self.hist.max()),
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
}
