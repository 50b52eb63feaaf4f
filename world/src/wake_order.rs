//! Gang plans: which of a drain's actions the world carries out first.
//!
//! A group pinned to another CPU than the world's sits idle from its last answer until
//! its wake-up lands, while the world's CPU still has the world's work and then its own
//! group's. So the world publishes the other CPUs' samples and wakes their groups first,
//! and only then its own CPU's; the world's CPU has the same work in either order.

use crate::protocol::WorldAction;
use vtolflock_common::wake::WakePlan;

/// Moves the samples and wake-ups of the agents in relaying groups
/// ([`WakePlan::gang_relays`]) from `out` to `early`, each list keeping its order, and
/// returns the groups to wake once `early`'s samples are out (bit g for group g). Each
/// agent's samples stay in order, and a group's wake-up still follows its samples.
pub fn take_other_cpus_first(
    plan: &WakePlan,
    out: &mut Vec<WorldAction>,
    early: &mut Vec<WorldAction>,
) -> u64 {
    early.clear();
    // Unpinned, or all on the world's CPU: nothing to look at in every drain.
    if !plan.any_gang_relays() {
        return 0;
    }
    let relaying = |index: usize| plan.gang_of(index).filter(|&g| plan.gang_relays(g));
    let mut due = 0_u64;
    out.retain(|action| {
        let (index, wake) = match *action {
            WorldAction::Sense { index, .. } => (index, false),
            WorldAction::WakeAgent { index } => (index, true),
            _ => return true,
        };
        let Some(group) = relaying(index) else {
            return true;
        };
        if wake {
            due |= 1 << group;
        }
        early.push(action.clone());
        false
    });
    due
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
        let mut out = vec![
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
        let mut early = vec![WorldAction::Scan];
        let due = take_other_cpus_first(&plan, &mut out, &mut early);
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
        let mut out = vec![sense(3, 9), sense(0, 9)];
        let mut early = Vec::new();
        assert_eq!(take_other_cpus_first(&plan, &mut out, &mut early), 0);
        assert_eq!(early, vec![sense(3, 9)]);
        assert_eq!(out, vec![sense(0, 9)]);
    }

    #[test]
    fn nothing_moves_when_no_group_is_on_another_cpu() {
        for plan in [gang_plan(4, 2, 2, false), gang_plan(4, 2, 1, true)] {
            assert!(!plan.any_gang_relays());
            let mut out = vec![sense(3, 1), WorldAction::WakeAgent { index: 3 }];
            let before = out.clone();
            let mut early = Vec::new();
            assert_eq!(take_other_cpus_first(&plan, &mut out, &mut early), 0);
            assert!(early.is_empty());
            assert_eq!(out, before);
        }
    }
}
