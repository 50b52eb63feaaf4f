//! Gang plans: which of a drain's actions the world carries out first.
//!
//! A group pinned to another CPU than the world's sits idle from its last answer until
//! its wake-up lands, while the world's CPU still has the world's work and then its own
//! group's. So the world publishes the other CPUs' samples and wakes their groups first,
//! and only then its own CPU's; the world's CPU has the same work in either order.

use crate::protocol::WorldAction;
use vtolflock_common::wake::WakePlan;

/// The group of a relaying group ([`WakePlan::gang_relays`]) whose agent `action` is for (a
/// sample or a wake-up): such actions are carried out first.
fn relaying_group(plan: &WakePlan, action: &WorldAction) -> Option<usize> {
    // Unpinned, or all on the world's CPU: nothing goes first.
    if !plan.any_gang_relays() {
        return None;
    }
    let index = match *action {
        WorldAction::Sense { index, .. } | WorldAction::WakeAgent { index } => index,
        _ => return None,
    };
    plan.gang_of(index).filter(|&g| plan.gang_relays(g))
}

/// The drain's part that goes first, in its order, each action with its group: the samples
/// and wake-ups of the relaying groups' agents. The driver publishes the samples and wakes
/// each group that has a wake-up here once they are all out, so each agent's samples stay in
/// order and a group's wake-up follows them. The drain is read in place, twice with
/// [`rest`]: moving its 256-byte actions into a second list and closing the gaps cost the
/// world 5 % of its instructions a tick at N = 100.
pub fn first_part<'a>(
    plan: &'a WakePlan,
    drain: &'a [WorldAction],
) -> impl Iterator<Item = (&'a WorldAction, usize)> + 'a {
    drain
        .iter()
        .filter_map(move |a| relaying_group(plan, a).map(|g| (a, g)))
}

/// The rest of the drain, in its order: everything [`first_part`] leaves.
pub fn rest<'a>(
    plan: &'a WakePlan,
    drain: &'a [WorldAction],
) -> impl Iterator<Item = &'a WorldAction> + 'a {
    drain
        .iter()
        .filter(move |a| relaying_group(plan, a).is_none())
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

    /// The drain as the world's loop reads it: the part that goes first, the groups it
    /// wakes (bit g for group g), and the rest.
    fn split(plan: &WakePlan, drain: &[WorldAction]) -> (Vec<WorldAction>, u64, Vec<WorldAction>) {
        let mut due = 0_u64;
        let early = first_part(plan, drain)
            .map(|(a, g)| {
                if matches!(a, WorldAction::WakeAgent { .. }) {
                    due |= 1 << g;
                }
                a.clone()
            })
            .collect();
        (early, due, rest(plan, drain).cloned().collect())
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
        let (early, due, out) = split(&plan, &out);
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
        let (early, due, out) = split(&plan, &[sense(3, 9), sense(0, 9)]);
        assert_eq!(due, 0);
        assert_eq!(early, vec![sense(3, 9)]);
        assert_eq!(out, vec![sense(0, 9)]);
    }

    #[test]
    fn nothing_moves_when_no_group_is_on_another_cpu() {
        for plan in [gang_plan(4, 2, 2, false), gang_plan(4, 2, 1, true)] {
            assert!(!plan.any_gang_relays());
            let drain = [sense(3, 1), WorldAction::WakeAgent { index: 3 }];
            let (early, due, out) = split(&plan, &drain);
            assert_eq!(due, 0);
            assert!(early.is_empty());
            assert_eq!(out, drain);
        }
    }
}
