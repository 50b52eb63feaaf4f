//! The agent's machine driven directly with scripted samples and wake-ups.

use super::*;
use std::collections::VecDeque;
use vtolflock_common::messages::REMOVED_WORDS;
use vtolflock_common::scenario::PAPER_TOML;

/// The paper's five agents, in one wake-up chain (1 → 2 → … → 5 → world).
fn chained() -> Scenario {
    let text =
        format!("{PAPER_TOML}\n[transport]\nwake = \"chain\"\nchains = 1\npin_cpus = false\n");
    Scenario::from_toml_str(&text, "<test>").expect("scenario")
}

fn sense(s: &Scenario, index: usize, tick: u64, flags: u32, removed: &[usize]) -> SenseMsg {
    let a = &s.agents[index];
    let mut mask = [0u64; REMOVED_WORDS];
    for &r in removed {
        mask[r / 64] |= 1 << (r % 64);
    }
    SenseMsg {
        tick,
        send_ns: 0,
        agent_id: a.id,
        flags,
        state: [a.position[0], a.position[1], 0.0, 0.0, 0.0, 0.0],
        removed: mask,
        reference: [0.0; 6],
    }
}

fn terms(from: u32, tick: u64) -> NeighbourMsg {
    NeighbourMsg {
        tick,
        send_ns: 0,
        sender_id: from,
        _reserved: 0,
        position_error: [0.1, -0.2],
        velocity_error: [0.0, 0.3],
        virtual_velocity_error: [0.05, 0.0],
    }
}

struct Agent {
    m: AgentMachine,
    out: Vec<AgentAction>,
}

impl Agent {
    fn new(s: &Scenario, id: u32) -> Self {
        Self {
            m: AgentMachine::new(s, id, 4242).expect("machine"),
            out: Vec::new(),
        }
    }

    fn feed(&mut self, input: AgentInput<'_>) -> Vec<AgentAction> {
        self.m
            .handle(input, &mut self.out)
            .expect("no protocol error");
        std::mem::take(&mut self.out)
    }

    fn tick_token(&mut self) -> Vec<AgentAction> {
        self.feed(AgentInput::Tick { count: 1 })
    }

    /// Every graph neighbour's terms of `tick`.
    fn neighbours_sent(&mut self, tick: u64) {
        for (slot, &nid) in self.m.graph_neighbour_ids().to_vec().iter().enumerate() {
            let msg = terms(nid, tick);
            self.feed(AgentInput::Neighbour { slot, msg: &msg });
        }
    }
}

fn commands(acts: &[AgentAction]) -> Vec<u64> {
    acts.iter()
        .filter_map(|a| match a {
            AgentAction::Command(c) => Some(c.tick),
            _ => None,
        })
        .collect()
}

#[test]
fn a_tick_runs_for_its_token_not_for_its_sample_and_hands_on_down_the_chain() {
    let s = chained();
    let mut a = Agent::new(&s, 2);
    let msg = sense(&s, 1, 0, 0, &[]);
    assert!(a.feed(AgentInput::Sense(&msg)).is_empty(), "no token yet");
    assert!(!a.m.has_work());
    let acts = a.tick_token();
    assert_eq!(commands(&acts), [0]);
    // The terms first: the world steps once it holds the command (AgentAction::Neighbour).
    assert!(matches!(acts[0], AgentAction::Neighbour(n) if n.tick == 0 && n.sender_id == 2));
    assert!(matches!(acts[1], AgentAction::Command(c) if c.tick == 0));
    // Agent 2 (index 1) wakes agent 3 (index 2).
    assert_eq!(acts.last(), Some(&AgentAction::WakeAgent { index: 2 }));
    assert_eq!(a.m.counters().ticks, 1);
    // A token without a sample is dropped, not kept for later.
    assert!(a.tick_token().is_empty());
    a.neighbours_sent(0);
    let msg = sense(&s, 1, 1, 0, &[]);
    a.feed(AgentInput::Sense(&msg));
    assert_eq!(commands(&a.tick_token()), [1]);
}

#[test]
fn the_chain_goes_round_members_out_of_the_flock_and_its_tail_wakes_the_world() {
    let s = chained();
    let mut a = Agent::new(&s, 2);
    // Agents 3 and 4 (indices 2, 3) are out: agent 2 hands on to agent 5 (index 4).
    let msg = sense(&s, 1, 0, 0, &[2, 3]);
    a.feed(AgentInput::Sense(&msg));
    assert_eq!(
        a.tick_token().last(),
        Some(&AgentAction::WakeAgent { index: 4 })
    );
    let mut tail = Agent::new(&s, 5);
    let msg = sense(&s, 4, 0, 0, &[]);
    tail.feed(AgentInput::Sense(&msg));
    assert_eq!(
        tail.tick_token().last(),
        Some(&AgentAction::WakeWorld(Signal::Command))
    );
}

#[test]
fn a_removed_agent_asks_to_rejoin_and_runs_no_stale_tick() {
    let s = chained();
    let mut a = Agent::new(&s, 3);
    // Frozen at tick 4: its sample of tick 4 and the world's notice wait in its queue.
    let stale = sense(&s, 2, 4, 0, &[]);
    let notice = sense(&s, 2, 4, SENSE_FLAG_REMOVED, &[2]);
    a.feed(AgentInput::Sense(&stale));
    a.feed(AgentInput::Sense(&notice));
    let acts = a.tick_token();
    assert_eq!(
        commands(&acts),
        [u64::MAX],
        "a Ready sentinel, no command of tick 4"
    );
    assert!(acts.contains(&AgentAction::WakeWorld(Signal::Ready)));
    assert_eq!(a.m.counters().rejoins, 1);
    assert_eq!(a.m.counters().ticks, 0);
}

#[test]
fn a_newcomer_s_first_tick_answers_the_world_directly() {
    let s = chained();
    let mut a = Agent::new(&s, 2);
    let welcome = sense(&s, 1, 9, SENSE_FLAG_WELCOME, &[1]);
    a.neighbours_sent(8);
    a.feed(AgentInput::Sense(&welcome));
    let acts = a.tick_token();
    assert_eq!(commands(&acts), [9]);
    assert_eq!(acts.last(), Some(&AgentAction::WakeWorld(Signal::Command)));
}

#[test]
fn messages_from_strangers_and_non_finite_ones_are_dropped_and_counted() {
    let s = chained();
    let mut a = Agent::new(&s, 1);
    // Slot 0 belongs to agent 2; a message there from agent 5 is a stranger's.
    let stranger = terms(5, 0);
    a.feed(AgentInput::Neighbour {
        slot: 0,
        msg: &stranger,
    });
    let mut nan = terms(2, 0);
    nan.velocity_error[1] = f64::NAN;
    a.feed(AgentInput::Neighbour { slot: 0, msg: &nan });
    let msg = sense(&s, 0, 0, 0, &[]);
    a.feed(AgentInput::Sense(&msg));
    a.tick_token();
    let c = a.m.counters();
    assert_eq!((c.ignored_strangers, c.dropped_non_finite), (1, 1));
}

#[test]
fn the_stop_sample_ends_the_agent() {
    let s = chained();
    let mut a = Agent::new(&s, 4);
    let stop = sense(&s, 3, 20, SENSE_FLAG_STOP, &[]);
    a.feed(AgentInput::Sense(&stop));
    assert_eq!(a.tick_token(), [AgentAction::Stop]);
    assert!(a.m.is_stopped());
}

#[test]
fn queues_keep_only_what_the_services_buffer_the_oldest_goes_first() {
    let s = chained();
    let mut a = Agent::new(&s, 2);
    // Three samples while frozen: the subscriber keeps the newest two (ticks 5 and 6).
    for t in 4..7 {
        let msg = sense(&s, 1, t, 0, &[]);
        a.feed(AgentInput::Sense(&msg));
    }
    a.neighbours_sent(4);
    a.neighbours_sent(5);
    let acts = a.tick_token();
    assert_eq!(commands(&acts), [5]);
}

/// A neighbour's terms that differ from tick to tick, so using the wrong tick shows.
fn terms_of_tick(from: u32, tick: u64) -> NeighbourMsg {
    let x = tick as f64 * 1e-3 + f64::from(from) * 1e-4;
    NeighbourMsg {
        position_error: [x, -x],
        ..terms(from, tick)
    }
}

#[test]
fn a_driver_that_leaves_later_ticks_in_the_ports_gets_the_same_ticks() {
    let s = chained();
    // Agent 2's neighbours on the paper's graph, one a tick ahead, one behind (as in a
    // chain, the predecessor has run tick k when this agent's turn comes, the successor not).
    let mut eager = Agent::new(&s, 2);
    let mut hinted = Agent::new(&s, 2);
    let ids = eager.m.graph_neighbour_ids().to_vec();
    assert!(ids.len() >= 2, "{ids:?}");
    let mut ports: Vec<VecDeque<NeighbourMsg>> = vec![VecDeque::new(); ids.len()];
    let mut eager_ports = ports.clone();
    let mut left_in_port = 0;
    for k in 0..30u64 {
        for (slot, &nid) in ids.iter().enumerate() {
            let sent = if slot == 0 { Some(k) } else { k.checked_sub(1) };
            if let Some(t) = sent {
                ports[slot].push_back(terms_of_tick(nid, t));
                eager_ports[slot].push_back(terms_of_tick(nid, t));
            }
        }
        let msg = sense(&s, 1, k, 0, &[]);
        eager.feed(AgentInput::Sense(&msg));
        hinted.feed(AgentInput::Sense(&msg));
        for slot in 0..ids.len() {
            while let Some(m) = eager_ports[slot].pop_front() {
                eager.feed(AgentInput::Neighbour { slot, msg: &m });
            }
            while hinted.m.awaits_neighbour(slot)
                && let Some(m) = ports[slot].pop_front()
            {
                hinted.feed(AgentInput::Neighbour { slot, msg: &m });
            }
            if k > 0 {
                assert!(!hinted.m.awaits_neighbour(slot), "tick {k} slot {slot}");
            }
            left_in_port += ports[slot].len();
        }
        let (a, b) = (eager.tick_token(), hinted.tick_token());
        assert_eq!(commands(&a), [k]);
        assert_eq!(a, b, "tick {k}");
    }
    assert!(
        left_in_port >= 29,
        "the ahead neighbour's tick k waited in its port"
    );
}

#[test]
fn in_real_time_every_port_is_read_to_the_end() {
    let text = PAPER_TOML.replace("mode = \"lockstep\"", "mode = \"realtime\"");
    let s = Scenario::from_toml_str(&text, "<test>").expect("scenario");
    let mut a = Agent::new(&s, 2);
    let msg = sense(&s, 1, 5, 0, &[]);
    a.feed(AgentInput::Sense(&msg));
    let nid = a.m.graph_neighbour_ids()[0];
    a.feed(AgentInput::Neighbour {
        slot: 0,
        msg: &terms(nid, 4),
    });
    assert!(
        a.m.awaits_neighbour(0),
        "the newest message counts, not tick k−1's"
    );
}
