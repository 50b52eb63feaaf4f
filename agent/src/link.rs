//! The scripted `drop` and `delay` faults on what one agent receives: seeded, and decided
//! per message from (seed, fault, receiver, sender, tick) alone, so a rerun drops and
//! delays exactly the same messages whatever order they were read in.

use crate::exchange::Received;
use vtolflock_common::scenario::{Fault, FaultKind, Scenario, link_draw};

/// What the link does with one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Deliver,
    Drop,
    /// Hand it over at the start of this tick instead.
    DelayUntil(u64),
}

/// Counts of what the link faults did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    pub dropped: u64,
    pub delayed: u64,
}

/// This agent's link faults and the messages they hold back.
#[derive(Debug, Clone, Default)]
pub struct FaultyLink {
    seed: u64,
    receiver: u32,
    faults: Vec<(usize, Fault)>,
    /// (release tick, sender, message), in arrival order.
    held: Vec<(u64, u32, Received)>,
    counters: LinkCounters,
}

impl FaultyLink {
    #[must_use]
    pub fn new(s: &Scenario, receiver: u32) -> Self {
        Self {
            seed: s.seed,
            receiver,
            faults: s.link_faults_of(receiver).map(|(i, f)| (i, *f)).collect(),
            held: Vec::new(),
            counters: LinkCounters::default(),
        }
    }

    /// Whether any link fault is scripted for this agent (then the law takes each
    /// neighbour's newest message, as the exact tick-(k−1) one may be missing).
    #[must_use]
    pub fn is_faulty(&self) -> bool {
        !self.faults.is_empty()
    }

    #[must_use]
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    /// The verdict on `sender`'s message of tick `tick` (normally read at tick + 1).
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn judge(&mut self, sender: u32, tick: u64) -> Verdict {
        let mut verdict = Verdict::Deliver;
        for &(index, f) in &self.faults {
            if !f.active_at(tick) {
                continue;
            }
            match f.kind {
                FaultKind::Drop
                    if link_draw(self.seed, index, self.receiver, sender, tick) < f.probability =>
                {
                    self.counters.dropped += 1;
                    return Verdict::Drop;
                }
                FaultKind::Delay => {
                    let until = tick + 1 + f.delay_ticks;
                    verdict = match verdict {
                        Verdict::DelayUntil(t) => Verdict::DelayUntil(t.max(until)),
                        _ => Verdict::DelayUntil(until),
                    };
                }
                _ => {}
            }
        }
        if matches!(verdict, Verdict::DelayUntil(_)) {
            self.counters.delayed += 1;
        }
        verdict
    }

    pub fn hold(&mut self, until: u64, sender: u32, msg: Received) {
        self.held.push((until, sender, msg));
    }

    /// Hands over, in arrival order, every held message due by `tick`.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn release(&mut self, tick: u64, mut deliver: impl FnMut(u32, Received)) {
        if self.held.is_empty() {
            return;
        }
        let mut i = 0;
        while i < self.held.len() {
            if self.held[i].0 <= tick {
                let (_, sender, msg) = self.held.remove(i);
                deliver(sender, msg);
            } else {
                i += 1;
            }
        }
    }

    /// Forgets what a neighbour that left had in flight.
    pub fn forget(&mut self, sender: u32) {
        self.held.retain(|h| h.1 != sender);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ErrorTerms;

    fn scenario(extra: &str) -> Scenario {
        let text = format!(
            "{}\n[[faults]]\nat_s = 0.01\n{extra}\n",
            vtolflock_common::scenario::PAPER_TOML
        );
        Scenario::from_toml_str(&text, "t.toml").expect("valid")
    }

    #[test]
    fn drop_loses_the_scripted_share_inside_its_window_only() {
        let s =
            scenario("kind = \"drop\"\ntarget = \"agent:1\"\nprobability = 0.3\nduration_s = 5.0");
        let mut link = FaultyLink::new(&s, 1);
        let mut dropped_in: u32 = 0;
        for t in 0..5010 {
            let v = link.judge(2, t);
            if !(10..5010).contains(&t) {
                assert_eq!(v, Verdict::Deliver, "tick {t} is outside the window");
            } else if v == Verdict::Drop {
                dropped_in += 1;
            }
        }
        let share = f64::from(dropped_in) / 5000.0;
        assert!((share - 0.3).abs() < 0.03, "{share}");
        assert_eq!(link.counters().dropped, u64::from(dropped_in));
        let mut again = FaultyLink::new(&s, 1);
        let rerun: Vec<Verdict> = (0..5010).map(|t| again.judge(2, t)).collect();
        let mut third = FaultyLink::new(&s, 1);
        assert_eq!(
            rerun,
            (0..5010).map(|t| third.judge(2, t)).collect::<Vec<_>>()
        );
        assert!(!FaultyLink::new(&s, 2).is_faulty(), "only agent 1 is hit");
    }

    #[test]
    fn delayed_messages_come_out_late_and_in_order() {
        let s = scenario("kind = \"delay\"\ntarget = \"agent:1\"\ndelay_ticks = 3");
        let mut link = FaultyLink::new(&s, 1);
        for t in 10..13 {
            let Verdict::DelayUntil(until) = link.judge(2, t) else {
                panic!("tick {t} should be delayed");
            };
            assert_eq!(until, t + 4, "read at t+1 normally, 3 ticks later now");
            let terms = ErrorTerms {
                position_error: [t as f64, 0.0],
                ..ErrorTerms::default()
            };
            link.hold(until, 2, Received { tick: t, terms });
        }
        let mut out = Vec::new();
        link.release(14, |_, m| out.push(m.tick));
        assert_eq!(out, [10]);
        link.release(20, |_, m| out.push(m.tick));
        assert_eq!(out, [10, 11, 12]);
        assert_eq!(link.counters().delayed, 3);
    }
}
