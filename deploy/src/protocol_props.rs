//! Property tests of the tick protocol: the three machines, driven by the in-process
//! simulator over random sequences of kills, freezes, continues, restarts, lossy and late
//! links, on straight and chained wake-ups. After every tick an agent runs, the invariants
//! of the protocol must hold:
//!
//! - the agent never runs on a neighbour's terms of its own tick k or later (lockstep with
//!   clean links: on exactly tick k−1);
//! - it never reads a neighbour the world has removed (none in the tick's removed mask);
//! - each agent process's ticks move forward.

use crate::sim::simulate_observed;
use proptest::prelude::*;
use std::collections::HashMap;
use vtolflock_common::messages::is_removed;
use vtolflock_common::scenario::{PAPER_TOML, Scenario};

/// One scripted fault of a case, as `[[faults]]` TOML.
#[derive(Debug, Clone)]
enum CaseFault {
    Kill {
        agent: u32,
        at_ms: u64,
    },
    Freeze {
        agent: u32,
        at_ms: u64,
        for_ms: Option<u64>,
    },
    Restart {
        agent: u32,
        at_ms: u64,
        for_ms: u64,
    },
    Drop {
        agent: u32,
        at_ms: u64,
        for_ms: u64,
        p: f64,
    },
    Delay {
        agent: u32,
        at_ms: u64,
        for_ms: u64,
        ticks: u64,
    },
}

impl CaseFault {
    fn agent(&self) -> u32 {
        match self {
            Self::Kill { agent, .. }
            | Self::Freeze { agent, .. }
            | Self::Restart { agent, .. }
            | Self::Drop { agent, .. }
            | Self::Delay { agent, .. } => *agent,
        }
    }

    fn is_link(&self) -> bool {
        matches!(self, Self::Drop { .. } | Self::Delay { .. })
    }

    fn toml(&self) -> String {
        let s = |ms: u64| ms as f64 / 1000.0;
        match *self {
            Self::Kill { agent, at_ms } => {
                format!(
                    "[[faults]]\nat_s = {}\nkind = \"kill\"\ntarget = \"agent:{agent}\"\n",
                    s(at_ms)
                )
            }
            Self::Freeze {
                agent,
                at_ms,
                for_ms,
            } => format!(
                "[[faults]]\nat_s = {}\nkind = \"stop\"\ntarget = \"agent:{agent}\"\n{}",
                s(at_ms),
                for_ms.map_or(String::new(), |d| format!("duration_s = {}\n", s(d)))
            ),
            Self::Restart {
                agent,
                at_ms,
                for_ms,
            } => format!(
                "[[faults]]\nat_s = {}\nkind = \"restart\"\ntarget = \"agent:{agent}\"\nduration_s = {}\n",
                s(at_ms),
                s(for_ms)
            ),
            Self::Drop {
                agent,
                at_ms,
                for_ms,
                p,
            } => format!(
                "[[faults]]\nat_s = {}\nkind = \"drop\"\ntarget = \"agent:{agent}\"\nduration_s = {}\nprobability = {p}\n",
                s(at_ms),
                s(for_ms)
            ),
            Self::Delay {
                agent,
                at_ms,
                for_ms,
                ticks,
            } => format!(
                "[[faults]]\nat_s = {}\nkind = \"delay\"\ntarget = \"agent:{agent}\"\nduration_s = {}\ndelay_ticks = {ticks}\n",
                s(at_ms),
                s(for_ms)
            ),
        }
    }
}

fn fault() -> impl Strategy<Value = CaseFault> {
    let agent = 1u32..=5;
    let at = 5u64..250;
    prop_oneof![
        (agent.clone(), at.clone()).prop_map(|(agent, at_ms)| CaseFault::Kill { agent, at_ms }),
        (agent.clone(), at.clone(), proptest::option::of(5u64..60)).prop_map(
            |(agent, at_ms, for_ms)| CaseFault::Freeze {
                agent,
                at_ms,
                for_ms
            }
        ),
        (agent.clone(), at.clone(), 1u64..40).prop_map(|(agent, at_ms, for_ms)| {
            CaseFault::Restart {
                agent,
                at_ms,
                for_ms,
            }
        }),
        (agent.clone(), at.clone(), 5u64..80, 0.1f64..0.9).prop_map(|(agent, at_ms, for_ms, p)| {
            CaseFault::Drop {
                agent,
                at_ms,
                for_ms,
                p,
            }
        }),
        (agent, at, 5u64..80, 1u64..6).prop_map(|(agent, at_ms, for_ms, ticks)| {
            CaseFault::Delay {
                agent,
                at_ms,
                for_ms,
                ticks,
            }
        }),
    ]
}

/// Up to four faults, at most one process fault per agent (the validator refuses clashes).
fn faults() -> impl Strategy<Value = Vec<CaseFault>> {
    proptest::collection::vec(fault(), 0..5).prop_map(|fs| {
        let mut seen = Vec::new();
        fs.into_iter()
            .filter(|f| {
                if f.is_link() {
                    return true;
                }
                let fresh = !seen.contains(&f.agent());
                seen.push(f.agent());
                fresh
            })
            .collect()
    })
}

/// The paper's flock for 0.3 s at 1 kHz, with a short liveness deadline (a freeze is found
/// in the run), the faults, and one chain or per-agent wake-ups.
fn scenario(faults: &[CaseFault], chained: bool, seed: u64) -> Option<Scenario> {
    let mut text = PAPER_TOML
        .replace("duration_s = 20.0", "duration_s = 0.3")
        .replace("seed = 1", &format!("seed = {seed}"))
        .replace(
            "max_agents = 256",
            "max_agents = 256\nliveness_deadline_ms = 30",
        );
    text.push('\n');
    for f in faults {
        text.push_str(&f.toml());
    }
    if chained {
        text.push_str("[transport]\nwake = \"chain\"\nchains = 2\npin_cpus = false\n");
    }
    // A generated script the validator refuses (two faults on one tick) is no case.
    Scenario::from_toml_str(&text, "<proptest>").ok()
}

proptest! {
    // A fixed seed: the same sequences on every run (change it to search elsewhere).
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_9a7e),
        ..ProptestConfig::default()
    })]

    #[test]
    fn the_protocol_s_invariants_hold_under_random_faults(
        faults in faults(),
        chained in any::<bool>(),
        seed in 1u64..1000,
    ) {
        let Some(s) = scenario(&faults, chained, seed) else {
            return Err(TestCaseError::reject("faults on one tick"));
        };
        let links_clean = !faults.iter().any(CaseFault::is_link);
        let ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
        // Per agent process (a restart is a new machine, with its own pid): ticks run, last tick.
        let mut seen: HashMap<(usize, u32), (u64, u64)> = HashMap::new();
        let mut violations: Vec<String> = Vec::new();
        let report = simulate_observed(&s, |_| {}, |i, m| {
            let (ran, k) = (m.counters().ticks, m.last_tick());
            let before = seen.insert((i, m.pid()), (ran, k));
            // A wake-up that ran no tick (a removal notice, the stop) has nothing to check.
            if before.is_some_and(|(r, _)| r == ran) || ran == 0 {
                return;
            }
            if let Some((_, t)) = before && k <= t {
                violations.push(format!("agent {} went from tick {t} back to {k}", ids[i]));
            }
            for &t in m.core().used_message_ticks() {
                if t >= k || (links_clean && t != k - 1) {
                    violations.push(format!("agent {} at tick {k} ran on terms of tick {t}", ids[i]));
                }
            }
            for &j in m.core().neighbour_ids() {
                if let Some(jx) = s.index_of(j)
                    && is_removed(m.last_mask(), jx)
                {
                    violations.push(format!("agent {} at tick {k} reads removed agent {j}", ids[i]));
                }
            }
        });
        // A script may end the run early (a diverged rejoin); it must never break the rules.
        prop_assert!(report.is_ok(), "{:?}", report.err());
        prop_assert!(violations.is_empty(), "{violations:#?}");
    }
}
