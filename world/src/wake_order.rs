//! Gang plans: which of a drain's actions the world carries out first.
//!
//! A group pinned to another CPU than the world's sits idle from its last answer until
//! its wake-up lands, while the world's CPU still has the world's work and then its own
//! group's. So the world publishes the other CPUs' samples and wakes their groups first,
//! and only then its own CPU's; the world's CPU has the same work in either order.

use crate::protocol::WorldAction;
use vtolflock_common::wake::WakePlan;

/// Whether a drain's `action` is carried out first: the sample or the wake-up of an agent in
/// a relaying group ([`WakePlan::gang_relays`]). `Some((group, wakes))`, `wakes` for the
/// wake-up; the driver wakes the groups once all their samples of the drain are out. Taken
/// in the drain's order, each agent's samples stay in order and a group's wake-up follows
/// them. A predicate, not a split into two lists: the driver reads the drain twice in
/// place, where moving its 256-byte actions into a second list and closing the gaps cost the
/// world 5 % of its instructions a tick at N = 100.
#[must_use]
pub fn goes_first(plan: &WakePlan, action: &WorldAction) -> Option<(usize, bool)> {
    // Unpinned, or all on the world's CPU: nothing goes first.
    if !plan.any_gang_relays() {
        return None;
    }
    let (index, wakes) = match *action {
        WorldAction::Sense { index, .. } => (index, false),
        WorldAction::WakeAgent { index } => (index, true),
        _ => return None,
    };
    plan.gang_of(index)
        .filter(|&g| plan.gang_relays(g))
        .map(|g| (g, wakes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::messages::{REMOVED_WORDS, SenseMsg};
    use vtolflock_common::wake::{TransportParams, WakeStrategy};

    fn sense(index: usize, tick: u64) -> WorldAction {
        WorldAction::Sense {
            index,
            msg: SenseMsg {
                tick,
                send_ns: 0,
                agent_id: index as u32 + 1,
                flags: 0,
                state: [0.0; 6],
                removed: [0; REMOVED_WORDS],
                reference: [0.0; 6],
            },
        }
    }

    /// The drain as the world's loop reads it: the part that goes first, the rest, and the
    /// groups the first part wakes.
    fn split(plan: &WakePlan, drain: &[WorldAction]) -> (Vec<WorldAction>, Vec<WorldAction>, u64) {
        let (mut early, mut rest, mut due) = (Vec::new(), Vec::new(), 0_u64);
        for action in drain {
            match goes_first(plan, action) {
                Some((group, wakes)) => {
                    if wakes {
                        due |= 1 << group;
                    }
                    early.push(action.clone());
                }
                None => rest.push(action.clone()),
            }
        }
        (early, rest, due)
    }

    fn gang_plan(n: usize, groups: usize, cpus: usize, pin_cpus: bool) -> WakePlan {
        let t = TransportParams {
            wake: WakeStrategy::Gang,
            chains: groups,
            cpus,
            pin_cpus,
            // Equal groups: agents 0 and 1 on the world's CPU whatever a wake-up costs here.
            world_group_extra: Some(0),
            ..TransportParams::default()
        };
        WakePlan::new(n, &t)
    }

    #[test]
    fn the_other_cpus_samples_and_wake_ups_come_out_first_in_their_order() {
        // Four agents, two groups on two CPUs: agents 2 and 3 are on the world's other CPU.
        let plan = gang_plan(4, 2, 2, true);
        assert!(plan.gang_relays(1) && !plan.gang_relays(0) && plan.any_gang_relays());
        let out = vec![
            sense(0, 7),
            sense(2, 7),
            WorldAction::WakePlanner,
            sense(3, 7),
            sense(2, 8),
            WorldAction::WakeAgent { index: 0 },
            WorldAction::WakeAgent { index: 2 },
            WorldAction::WakeAgent { index: 3 },
            sense(1, 7),
        ];
        let (early, out, due) = split(&plan, &out);
        assert_eq!(due, 0b10);
        assert_eq!(
            early,
            vec![
                sense(2, 7),
                sense(3, 7),
                sense(2, 8),
                WorldAction::WakeAgent { index: 2 },
                WorldAction::WakeAgent { index: 3 },
            ]
        );
        assert_eq!(
            out,
            vec![
                sense(0, 7),
                WorldAction::WakePlanner,
                WorldAction::WakeAgent { index: 0 },
                sense(1, 7),
            ]
        );
    }

    #[test]
    fn a_sample_without_a_wake_up_is_taken_and_wakes_no_group() {
        // A removal notice to agent 3 alone: out first, but nobody's turn.
        let plan = gang_plan(4, 2, 2, true);
        let (early, out, due) = split(&plan, &[sense(3, 9), sense(0, 9)]);
        assert_eq!(due, 0);
        assert_eq!(early, vec![sense(3, 9)]);
        assert_eq!(out, vec![sense(0, 9)]);
    }

    #[test]
    fn nothing_moves_when_no_group_is_on_another_cpu() {
        for plan in [gang_plan(4, 2, 2, false), gang_plan(4, 2, 1, true)] {
            assert!(!plan.any_gang_relays());
            let drain = [sense(3, 1), WorldAction::WakeAgent { index: 3 }];
            let (early, out, due) = split(&plan, &drain);
            assert_eq!(due, 0);
            assert!(early.is_empty());
            assert_eq!(out, drain);
        }
    }
}
