//! Picks, per neighbour, the message of tick k−1 out of whatever has arrived (SPEC §2, "one
//! round per tick"). A fast neighbour may already have published tick k; that one is kept
//! for the next tick, never used early.

use crate::control::ErrorTerms;

/// A neighbour's message as it arrived: the tick it was computed at and its error terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    pub tick: u64,
    pub terms: ErrorTerms,
}

/// Why the values for a tick could not be assembled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ExchangeError {
    #[error(
        "no message of tick {tick} from neighbour #{neighbour} (the last one seen is of tick {last:?})"
    )]
    Missing {
        neighbour: usize,
        tick: u64,
        last: Option<u64>,
    },
}

/// A neighbour whose message of a tick is not there, and was not refused either.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissingMessage {
    /// Its position in the sorted neighbour list.
    pub neighbour: usize,
    /// The tick whose message is missing.
    pub tick: u64,
    /// The newest tick seen from it.
    pub last: Option<u64>,
}

/// Two slots per neighbour: enough, since at tick k only ticks k−1 and k can be unread.
#[derive(Debug, Clone)]
pub struct NeighbourSlots {
    slots: Vec<[Option<Received>; 2]>,
    /// Per neighbour, the newest tick whose message arrived and was refused (non-finite).
    refused: Vec<Option<u64>>,
    gathered: Vec<ErrorTerms>,
    /// The tick of each message in `gathered` (what the protocol's invariants are checked on).
    gathered_ticks: Vec<u64>,
}

impl NeighbourSlots {
    #[must_use]
    pub fn new(neighbours: usize) -> Self {
        Self {
            slots: vec![[None, None]; neighbours],
            refused: vec![None; neighbours],
            gathered: Vec::with_capacity(neighbours),
            gathered_ticks: Vec::with_capacity(neighbours),
        }
    }

    /// Forgets neighbour number `neighbour`; later ones move down one place.
    pub fn remove(&mut self, neighbour: usize) {
        if neighbour < self.slots.len() {
            self.slots.remove(neighbour);
            self.refused.remove(neighbour);
        }
    }

    /// Makes room for a neighbour that (re)joined at position `neighbour`; it has sent nothing.
    pub fn insert(&mut self, neighbour: usize) {
        let at = neighbour.min(self.slots.len());
        self.slots.insert(at, [None, None]);
        self.refused.insert(at, None);
    }

    /// Stores a message from neighbour number `neighbour` (its position in the sorted
    /// neighbour list) in place of the older slot. One older than both is dropped: late
    /// (delayed) messages never push out newer ones, so the two slots always hold the two
    /// newest seen, whatever order they came in.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn accept(&mut self, neighbour: usize, msg: Received) {
        let pair = &mut self.slots[neighbour];
        let older = match (&pair[0], &pair[1]) {
            (None, _) => 0,
            (_, None) => 1,
            (Some(a), Some(b)) => {
                let older = usize::from(b.tick < a.tick);
                if pair[older].is_some_and(|o| msg.tick <= o.tick) {
                    return;
                }
                older
            }
        };
        pair[older] = Some(msg);
    }

    /// Neighbour number `neighbour`'s message of `tick` came and was refused.
    pub fn refuse(&mut self, neighbour: usize, tick: u64) {
        if let Some(r) = self.refused.get_mut(neighbour) {
            *r = Some(r.map_or(tick, |t| t.max(tick)));
        }
    }

    /// The first neighbour whose tick-(k−1) message is neither in nor refused.
    #[must_use]
    pub fn first_missing_unrefused(&self, tick: u64) -> Option<MissingMessage> {
        let want = tick.wrapping_sub(1);
        self.slots
            .iter()
            .zip(&self.refused)
            .enumerate()
            .find(|(_, (pair, refused))| {
                !pair.iter().flatten().any(|m| m.tick == want) && **refused != Some(want)
            })
            .map(|(neighbour, (pair, _))| MissingMessage {
                neighbour,
                tick: want,
                last: pair.iter().flatten().map(|m| m.tick).max(),
            })
    }

    /// Whether neighbour number `neighbour`'s message of `tick` is in.
    #[must_use]
    pub fn holds(&self, neighbour: usize, tick: u64) -> bool {
        self.slots
            .get(neighbour)
            .is_some_and(|pair| pair.iter().flatten().any(|m| m.tick == tick))
    }

    /// Whether every neighbour's tick-(k−1) message is in.
    #[must_use]
    pub fn complete(&self, tick: u64) -> bool {
        let want = tick.wrapping_sub(1);
        (0..self.slots.len()).all(|n| self.holds(n, want))
    }

    /// The tick-(k−1) terms of every neighbour, in neighbour order.
    ///
    /// # Errors
    /// [`ExchangeError::Missing`] for the first neighbour without one.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn gather(&mut self, tick: u64) -> Result<&[ErrorTerms], ExchangeError> {
        let want = tick.wrapping_sub(1);
        self.gathered.clear();
        self.gathered_ticks.clear();
        for (neighbour, pair) in self.slots.iter().enumerate() {
            match pair.iter().flatten().find(|m| m.tick == want) {
                Some(m) => {
                    self.gathered.push(m.terms);
                    self.gathered_ticks.push(m.tick);
                }
                None => {
                    let last = pair.iter().flatten().map(|m| m.tick).max();
                    return Err(ExchangeError::Missing {
                        neighbour,
                        tick: want,
                        last,
                    });
                }
            }
        }
        Ok(&self.gathered)
    }

    /// Real-time mode: for each neighbour the newest terms older than `tick`, however old;
    /// a neighbour that has sent nothing yet is left out (its edge counts from its first
    /// message on).
    pub fn gather_latest(&mut self, tick: u64) -> &[ErrorTerms] {
        self.gathered.clear();
        self.gathered_ticks.clear();
        for pair in &self.slots {
            if let Some(m) = pair
                .iter()
                .flatten()
                .filter(|m| m.tick < tick)
                .max_by_key(|m| m.tick)
            {
                self.gathered.push(m.terms);
                self.gathered_ticks.push(m.tick);
            }
        }
        &self.gathered
    }

    /// The ticks of the messages the last gather used, in neighbour order.
    #[must_use]
    pub fn gathered_ticks(&self) -> &[u64] {
        &self.gathered_ticks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(tick: u64, x: f64) -> Received {
        Received {
            tick,
            terms: ErrorTerms {
                position_error: [x, 0.0],
                ..ErrorTerms::default()
            },
        }
    }

    #[test]
    fn uses_previous_tick_even_when_current_already_arrived() {
        let mut s = NeighbourSlots::new(2);
        s.accept(0, msg(4, 4.0));
        s.accept(1, msg(4, 40.0));
        s.accept(0, msg(5, 5.0)); // neighbour 0 is already a tick ahead
        let got = s.gather(5).expect("both have tick 4");
        assert_eq!(got[0].position_error[0], 4.0);
        assert_eq!(got[1].position_error[0], 40.0);
        s.accept(1, msg(5, 50.0));
        let got = s.gather(6).expect("both have tick 5");
        assert_eq!(
            (got[0].position_error[0], got[1].position_error[0]),
            (5.0, 50.0)
        );
    }

    #[test]
    fn realtime_gather_takes_the_newest_older_message() {
        let mut s = NeighbourSlots::new(3);
        s.accept(0, msg(3, 3.0));
        s.accept(0, msg(5, 5.0));
        s.accept(1, msg(7, 7.0)); // not older than tick 7: left out
        let got = s.gather_latest(7);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].position_error[0], 5.0);
    }

    #[test]
    fn a_late_message_never_pushes_out_newer_ones() {
        let mut s = NeighbourSlots::new(1);
        s.accept(0, msg(10, 10.0));
        s.accept(0, msg(11, 11.0));
        s.accept(0, msg(5, 5.0)); // released late by a delay fault
        assert_eq!(s.gather_latest(12)[0].position_error[0], 11.0);
        assert_eq!(
            s.gather(11).expect("tick 10 kept")[0].position_error[0],
            10.0
        );
    }

    #[test]
    fn a_refused_message_is_told_apart_from_a_missing_one() {
        let mut s = NeighbourSlots::new(2);
        s.accept(0, msg(3, 3.0));
        s.accept(1, msg(3, 30.0));
        s.accept(0, msg(4, 4.0));
        s.refuse(1, 4); // neighbour 1's tick-4 message came as NaN
        assert!(!s.complete(5));
        assert_eq!(s.first_missing_unrefused(5), None);
        // At tick 6 neither neighbour has sent tick 5, and nothing was refused.
        assert_eq!(
            s.first_missing_unrefused(6),
            Some(MissingMessage {
                neighbour: 0,
                tick: 5,
                last: Some(4)
            })
        );
        s.remove(0);
        assert_eq!(
            s.first_missing_unrefused(6),
            Some(MissingMessage {
                neighbour: 0,
                tick: 5,
                last: Some(3)
            }),
            "the refusal record moves with its neighbour"
        );
    }

    #[test]
    fn missing_message_is_reported() {
        let mut s = NeighbourSlots::new(1);
        s.accept(0, msg(2, 0.0));
        assert_eq!(
            s.gather(5),
            Err(ExchangeError::Missing {
                neighbour: 0,
                tick: 4,
                last: Some(2)
            })
        );
    }
}
