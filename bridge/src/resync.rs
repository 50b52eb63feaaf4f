//! What the world's host keeps for a far host while a partition cuts its link, and hands it
//! once the link is back: pure, tested without IPC.
//!
//! A cut link drops everything, as a real one would; but the far agents then wait for a tick
//! that never comes. So for each far host the bridge keeps the newest of what decides the far
//! side's next step: each far agent's newest sense sample (and one wake-up for it), each
//! crossing neighbour's newest terms, the newest waypoint and the world's end. On the first
//! batch after the link is mended these go out first, in the order the tick protocol reads
//! them (terms and waypoints before the sense samples that run on them). A far agent that
//! the world removed meanwhile (as frozen, after `liveness_deadline_ms`) thus reads its
//! REMOVED sample and asks to rejoin, under the same rules as an agent stopped and continued.
//! One removed in no time (a short cut) simply runs the tick it was waiting for.

use vtolflock_common::remote::Frame;

/// The held frames of one far host.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Held {
    neighbours: Vec<Frame>,
    waypoint: Option<Frame>,
    senses: Vec<Frame>,
    /// Agents owed a wake-up (one is enough: only the newest sample is there to read).
    ticks: Vec<u32>,
    world_ended: bool,
}

impl Held {
    /// Keeps `frame`, meant for the cut host, if it still matters once the link is back.
    pub fn hold(&mut self, frame: &Frame) {
        match frame {
            Frame::Sense(s) => {
                replace_or_push(
                    &mut self.senses,
                    frame,
                    |f| matches!(f, Frame::Sense(o) if o.agent_id == s.agent_id),
                );
            }
            Frame::Tick { agent_id, .. } => {
                if !self.ticks.contains(agent_id) {
                    self.ticks.push(*agent_id);
                }
            }
            Frame::Neighbour(n) => {
                replace_or_push(
                    &mut self.neighbours,
                    frame,
                    |f| matches!(f, Frame::Neighbour(o) if o.sender_id == n.sender_id),
                );
            }
            Frame::Waypoint(_) => self.waypoint = Some(frame.clone()),
            Frame::WorldEnded => self.world_ended = true,
            // Past commands and signals are the far side's, and heartbeats say nothing late.
            Frame::Command(_) | Frame::WorldSignal { .. } | Frame::Heartbeat => {}
        }
    }

    /// Whether nothing is held.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// The held frames in sending order; empties the hold.
    #[must_use]
    pub fn take(&mut self) -> Vec<Frame> {
        let held = std::mem::take(self);
        let mut out = held.neighbours;
        out.extend(held.waypoint);
        out.extend(held.senses);
        out.extend(
            held.ticks
                .into_iter()
                .map(|agent_id| Frame::Tick { agent_id, count: 1 }),
        );
        if held.world_ended {
            out.push(Frame::WorldEnded);
        }
        out
    }
}

fn replace_or_push(list: &mut Vec<Frame>, frame: &Frame, same: impl Fn(&Frame) -> bool) {
    match list.iter_mut().find(|f| same(f)) {
        Some(old) => *old = frame.clone(),
        None => list.push(frame.clone()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::remote::{Neighbour, Sense, Waypoint};

    fn sense(agent_id: u32, tick: u64, flags: u32) -> Frame {
        Frame::Sense(Sense {
            tick,
            send_ns: 0,
            agent_id,
            flags,
            state: [0.0; 6],
            removed: Default::default(),
            reference: [0.0; 6],
        })
    }

    fn terms(sender_id: u32, tick: u64) -> Frame {
        Frame::Neighbour(Neighbour {
            tick,
            send_ns: 0,
            sender_id,
            position_error: [0.0; 2],
            velocity_error: [0.0; 2],
            virtual_velocity_error: [0.0; 2],
        })
    }

    fn waypoint(tick: u64) -> Frame {
        Frame::Waypoint(Waypoint {
            tick,
            send_ns: 0,
            target: [tick as f64, 0.0],
            goal_reached: 0,
            refused_steps: 0,
            pid: 1,
        })
    }

    #[test]
    fn keeps_the_newest_per_agent_and_sends_terms_before_the_samples_that_use_them() {
        let mut h = Held::default();
        assert!(h.is_empty());
        for f in [
            terms(2, 7),
            sense(1, 8, 0),
            Frame::Tick {
                agent_id: 1,
                count: 1,
            },
            Frame::Heartbeat,
            waypoint(3),
            sense(3, 8, 0),
            Frame::Tick {
                agent_id: 3,
                count: 1,
            },
            // The world removed agent 1 meanwhile: its REMOVED sample replaces tick 8's.
            sense(1, 9, 4),
            Frame::Tick {
                agent_id: 1,
                count: 1,
            },
            terms(2, 8),
            waypoint(4),
        ] {
            h.hold(&f);
        }
        assert!(!h.is_empty());
        assert_eq!(
            h.take(),
            vec![
                terms(2, 8),
                waypoint(4),
                sense(1, 9, 4),
                sense(3, 8, 0),
                Frame::Tick {
                    agent_id: 1,
                    count: 1
                },
                Frame::Tick {
                    agent_id: 3,
                    count: 1
                },
            ]
        );
        assert!(h.is_empty(), "take empties the hold");
    }

    #[test]
    fn the_worlds_end_is_kept_and_goes_last() {
        let mut h = Held::default();
        h.hold(&Frame::WorldEnded);
        h.hold(&sense(5, 2, 1));
        assert_eq!(h.take(), vec![sense(5, 2, 1), Frame::WorldEnded]);
    }
}
