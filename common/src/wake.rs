//! Who wakes whom in a lockstep tick, and on which CPU each process runs.
//!
//! On a VM a wake-up across CPUs costs ~30 µs and one on the same CPU a few µs, so the
//! default is a wake-up *chain* per CPU: the world wakes the head of each chain, every
//! agent wakes its successor after publishing, and each chain's tail wakes the world. The
//! exchange uses tick k−1 values, so the order within a tick cannot change any number.

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The largest flock that [`WakeStrategy::Auto`] may broadcast to, or keep in one chain.
pub const SMALL_FLOCK: usize = 16;

/// An agent's tick on the VMs of docs/performance-log.md (its CPU time, wake-up included:
/// 5.5–10 µs at N = 5; 5.7 µs in docs/benchmarks.md), for [`WakePlan::small_flock_chains`].
pub const AGENT_TICK: Duration = Duration::from_micros(8);

/// How the world and agents wake each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WakeStrategy {
    /// Chosen by N, the wait, the transport and the machine (docs/performance-log.md): up to 16
    /// agents that poll, broadcast; otherwise on `ipc-futex` a gang per CPU, on `ipc` a
    /// chain per CPU, except that a small flock on a machine whose cross-CPU wake-up costs
    /// more than the agents it would move gets one gang or chain
    /// ([`WakePlan::small_flock_chains`]).
    #[default]
    Auto,
    /// One wake-up chain per CPU (see the module doc).
    Chain,
    /// The world wakes every agent; every agent wakes the world.
    Broadcast,
    /// The world wakes each CPU's group of agents with one `FUTEX_WAKE` on a word they all
    /// sleep on, and the last answer of the tick wakes the world ([`crate::gang`]): no
    /// agent wakes another, and the world makes one wake-up call per group, not per agent.
    /// `ipc-futex` only, one host only.
    Gang,
}

impl WakeStrategy {
    /// The name a scenario gives it.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Chain => "chain",
            Self::Broadcast => "broadcast",
            Self::Gang => "gang",
        }
    }
}

/// `[transport]` of a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransportParams {
    /// The iceoryx2 service type: `ipc` (unix-datagram events) or `ipc-futex` (a futex word
    /// in shared memory), see [`crate::transport`]. Default `ipc-futex`.
    pub kind: crate::transport::TransportKind,
    /// Default `auto`.
    pub wake: WakeStrategy,
    /// Number of chains (with `gang`: of groups); 0 picks by N and, for a small flock, by
    /// what a cross-CPU wake-up costs here (see [`WakePlan::small_flock_chains`]).
    /// Default 0.
    pub chains: usize,
    /// Pin chain c (and its agents) to CPU c mod #CPUs, the world to CPU 0, counted inside
    /// the processes' CPU set (see [`pin_to_cpu`]). Default true.
    pub pin_cpus: bool,
    /// CPUs to plan for; 0 = the launcher's count (`run --rt-cpus`: the size of that set).
    /// Resolved once by the launcher, so that every process (pinned or not) computes the same
    /// plan.
    pub cpus: usize,
    /// Before blocking on a wake-up, poll for it up to this long (yielding between polls),
    /// µs; a process whose polls keep missing stops polling, and probes again now and then
    /// ([`crate::spin::AdaptiveSpin`]). Default: 0 on `ipc-futex` (blocking: a recording
    /// run's writer thread needs the CPU time a poll would take); on `ipc` 50 up to 64
    /// agents, 0 above (a chain member waits most of the tick for its predecessor on the same
    /// CPU, and a poll there only takes that CPU from the others).
    pub spin_us: Option<u64>,
    /// Where the sense records, neighbour terms and commands go: `ports` (an iceoryx2
    /// service per agent and kind) or `table` (rings in one shared-memory file of the run,
    /// [`crate::table`]; one host only). Default `auto`: the table on one host, ports with
    /// `[[hosts]]`.
    pub samples: crate::mailbox::SamplePath,
    /// Chains or gangs pinned one per CPU: how many agents the world's CPU's chain or group
    /// takes beyond each of the others' ([`WakePlan::world_group_extra_for`]). Default: for
    /// gangs, from what a cross-CPU wake-up costs here, measured once by the launcher; 0 for
    /// chains and where the plan has no group per CPU.
    pub world_group_extra: Option<usize>,
    /// Gangs in lockstep: the group's last member to answer a tick polls for its group's
    /// next wake-up up to this long (yielding between polls), µs, before it blocks, as the
    /// adaptive `spin_us` poll does. Its CPU has nothing else left to run by then, so the
    /// poll takes nobody's time, and it keeps the CPU from idling: on a VM an idle vCPU
    /// halts, and a wake-up sent to it waits for the host to run it again (a cross-CPU
    /// futex hand-off 30 µs on the 2-vCPU guest of docs/benchmarks.md, against 3 µs on one
    /// CPU). A relaying group's poller also spares the world that wake-up's syscall
    /// ([`crate::gang::Gang::wake_one_to_relay`]). Default: 1000 in lockstep, 0 in real time
    /// (a paced tick's next wake-up is most of a period away).
    pub tail_spin_us: Option<u64>,
}

/// [`TransportParams::tail_spin_us`]'s default in lockstep, µs: room for the world's serial
/// part and the other CPU's last turns (the world alone 210–290 µs of CPU a tick at N = 256
/// on the 2-vCPU guest; 3000 µs there measured no different, docs/performance-log.md).
pub const LOCKSTEP_TAIL_SPIN_US: u64 = 1000;

impl TransportParams {
    /// The poll of a gang's last answer before its next wait ([`Self::tail_spin_us`]), in
    /// lockstep or in real time.
    #[must_use]
    pub fn tail_spin(&self, lockstep: bool) -> std::time::Duration {
        let default = if lockstep { LOCKSTEP_TAIL_SPIN_US } else { 0 };
        std::time::Duration::from_micros(self.tail_spin_us.unwrap_or(default))
    }

    /// The spin budget (after [`Self::resolved`]; 0 if unresolved and unset).
    #[must_use]
    pub fn spin(&self) -> std::time::Duration {
        std::time::Duration::from_micros(self.spin_us.unwrap_or(0))
    }

    /// Fixes `chains` and `cpus` to concrete values for `n` agents on this machine.
    #[must_use]
    pub fn resolved(mut self, n: usize) -> Self {
        if self.cpus == 0 {
            self.cpus = available_cpus();
        }
        if self.spin_us.is_none() {
            // On a quiet 2-vCPU VM a 50 µs poll made N = 5 3.5× faster on futex wake-ups, but
            // the polls then fill both CPUs, and `--record`'s writer thread, which needs about
            // 5 µs of CPU a tick, cost 24 % of the real-time factor instead of 4 % (issue 10
            // allows 10 %): futex wake-ups block unless asked (docs/performance-log.md). Datagram
            // wake-ups keep their measured 50 µs, now adaptive.
            self.spin_us = Some(match self.kind {
                crate::transport::TransportKind::IpcFutex => 0,
                crate::transport::TransportKind::Ipc if n <= 64 => 50,
                crate::transport::TransportKind::Ipc => 0,
            });
        }
        if self.wake == WakeStrategy::Auto {
            // A small flock that polls is fastest woken all at once (the poll catches the
            // wake-up on either CPU); one that blocks, in gangs on futex words, else in
            // chains (docs/performance-log.md).
            self.wake = if n <= SMALL_FLOCK && self.spin_us.unwrap_or(0) > 0 {
                WakeStrategy::Broadcast
            } else if self.kind == crate::transport::TransportKind::IpcFutex {
                WakeStrategy::Gang
            } else {
                WakeStrategy::Chain
            };
        }
        if self.chains == 0 {
            let per_cpu = WakePlan::auto_chains(n, self.cpus);
            // A small flock split over the CPUs, in chains or in gangs, pays two cross-CPU
            // wake-ups a tick (out to the other CPU's agents, back from the last of them).
            let small = n <= SMALL_FLOCK
                && matches!(self.wake, WakeStrategy::Chain | WakeStrategy::Gang)
                && per_cpu > 1;
            self.chains = if small {
                // Measured only where there is a choice to make (not on one CPU).
                WakePlan::small_flock_chains(n, self.cpus, crate::handoff::cross_cpu_extra())
            } else {
                per_cpu
            };
            if self.wake == WakeStrategy::Gang {
                self.chains = self.chains.min(crate::gang::MAX_GANGS);
            }
        }
        if self.world_group_extra.is_none() {
            // Only where every group has a CPU of its own (one that shares the world's wakes
            // no differently from the world's own), and for gangs: on chains the measured
            // rounds went either way (docs/performance-log.md).
            let apart = self.pin_cpus
                && self.wake == WakeStrategy::Gang
                && (2..=self.cpus).contains(&self.chains.min(n));
            let extra = match apart {
                true => crate::handoff::cross_cpu_extra().map(WakePlan::world_group_extra_for),
                false => None,
            };
            self.world_group_extra = Some(extra.unwrap_or(0));
        }
        self
    }
}

impl Default for TransportParams {
    fn default() -> Self {
        Self {
            kind: crate::transport::TransportKind::IpcFutex,
            wake: WakeStrategy::Auto,
            chains: 0,
            pin_cpus: true,
            cpus: 0,
            spin_us: None,
            samples: crate::mailbox::SamplePath::Auto,
            world_group_extra: None,
            tail_spin_us: None,
        }
    }
}

/// Where each agent (by index) sits in the wake-up order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WakePlan {
    /// Agent indices per chain, in wake order. Broadcast: one single-agent chain per agent.
    chains: Vec<Vec<usize>>,
    /// CPU of each chain, when pinning.
    cpus: Vec<Option<usize>>,
    pinned: bool,
    /// Per agent index: (chain, position in it). An agent looks itself up every tick, and a
    /// scan of its chain read up to 1 KiB (128 indices at N = 256).
    place: Vec<(usize, usize)>,
    /// Gang: each agent's group (contiguous blocks, as chains are cut); empty otherwise.
    gang_of: Vec<usize>,
    /// Gang: bit g set when group g is pinned to another CPU than the world's
    /// ([`Self::gang_relays`]).
    relaying_groups: u64,
}

/// What one agent does after publishing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Wake this agent (index).
    Agent(usize),
    /// Wake the world.
    World,
}

impl WakePlan {
    /// Chains above [`SMALL_FLOCK`] agents on `cpus` CPUs: one per CPU.
    #[must_use]
    pub fn auto_chains(n: usize, cpus: usize) -> usize {
        cpus.clamp(1, n.max(1))
    }

    /// Chains for a small flock of `n` on `cpus` CPUs, given what a wake-up across CPUs
    /// costs beyond one on the same CPU (`None`: unknown). A chain per CPU runs the agents
    /// side by side but adds two cross-CPU wake-ups per tick (to the other chains' heads and
    /// back from their tails); one chain runs them in turn on one CPU. So: a chain per CPU
    /// when the turns it takes out of the longest series, at [`AGENT_TICK`] each, outweigh
    /// those two wake-ups. Measured: 34 µs extra on one VM (one chain up to 16 agents),
    /// 3.5–5.8 µs on another, where a chain per CPU ran the paper's N = 5 1.5× as fast as one
    /// chain and 1.2× as fast as broadcast (docs/performance-log.md).
    #[must_use]
    pub fn small_flock_chains(n: usize, cpus: usize, cross_cpu_extra: Option<Duration>) -> usize {
        let per_cpu = Self::auto_chains(n, cpus);
        let Some(extra) = cross_cpu_extra else {
            return 1;
        };
        let turns_saved = n - n.div_ceil(per_cpu);
        if AGENT_TICK * turns_saved as u32 > 2 * extra {
            per_cpu
        } else {
            1
        }
    }

    /// Agents the world's CPU's chain or group takes beyond each other one, given what a
    /// wake-up across CPUs costs beyond one on the same CPU. A group on another CPU starts
    /// its tick one such wake-up late (the world's, or its relay's, reaches it from CPU 0)
    /// and, when it answers last, ends it one later (its last answer wakes the world across);
    /// the world's own group pays neither. So the world's group takes the turns, at
    /// [`AGENT_TICK`] each, of those two wake-ups. Measured on the 2-vCPU VM at N = 100 in
    /// gangs (docs/performance-log.md): 54 + 46 ran 1.075× as fast as 50 + 50 (median of
    /// six alternated rounds), 58 + 42 1.06×, 62 + 38 1.01×, and 46 + 54 slower.
    #[must_use]
    pub fn world_group_extra_for(cross_cpu_extra: Duration) -> usize {
        (2.0 * cross_cpu_extra.as_secs_f64() / AGENT_TICK.as_secs_f64()).round() as usize
    }

    /// The plan for `n` agents; `t` should be [`TransportParams::resolved`].
    #[must_use]
    pub fn new(n: usize, t: &TransportParams) -> Self {
        let cpus = if t.cpus == 0 {
            available_cpus()
        } else {
            t.cpus
        };
        let t = &t.resolved(n);
        let extra = t.world_group_extra.unwrap_or(0);
        let chains: Vec<Vec<usize>> = match t.wake {
            WakeStrategy::Broadcast | WakeStrategy::Auto | WakeStrategy::Gang => {
                (0..n).map(|i| vec![i]).collect()
            }
            WakeStrategy::Chain => {
                let k = if t.chains == 0 {
                    Self::auto_chains(n, cpus)
                } else {
                    t.chains
                };
                blocks(n, k, extra).map(Iterator::collect).collect()
            }
        };
        let gang_of: Vec<usize> = if t.wake == WakeStrategy::Gang {
            let k = t.chains.min(crate::gang::MAX_GANGS);
            blocks(n, k, extra)
                .enumerate()
                .flat_map(|(g, block)| block.map(move |_| g))
                .collect()
        } else {
            Vec::new()
        };
        let pinned = t.pin_cpus && matches!(t.wake, WakeStrategy::Chain | WakeStrategy::Gang);
        // Chain c, or group c, runs on CPU c mod cpus; the world on the first chain's.
        let cpu_of = |c: usize| c % cpus.max(1);
        // A gang's singleton chain c is agent c, pinned with its group.
        let cpus_of = chains
            .iter()
            .enumerate()
            .map(|(c, _)| pinned.then_some(cpu_of(gang_of.get(c).copied().unwrap_or(c))))
            .collect();
        let relaying_groups = match gang_of.last() {
            Some(&last) if pinned => (0..=last)
                .filter(|&g| cpu_of(g) != cpu_of(0))
                .fold(0, |mask, g| mask | 1 << g),
            _ => 0,
        };
        let mut place = vec![(0, 0); n];
        for (c, chain) in chains.iter().enumerate() {
            for (p, &a) in chain.iter().enumerate() {
                place[a] = (c, p);
            }
        }
        Self {
            chains,
            cpus: cpus_of,
            pinned,
            place,
            gang_of,
            relaying_groups,
        }
    }

    /// Gang: agent `agent`'s group, the word it sleeps on ([`crate::gang::Gang`]); `None` for
    /// the other strategies.
    #[must_use]
    pub fn gang_of(&self, agent: usize) -> Option<usize> {
        self.gang_of.get(agent).copied()
    }

    /// Gang: whether the world leaves group `g`'s wake-up to a member of it
    /// ([`crate::gang::Gang::wake_one_to_relay`]): when the group is pinned to another CPU
    /// than the world's, so that one wake-up, not one per member, crosses the CPUs.
    #[must_use]
    pub fn gang_relays(&self, g: usize) -> bool {
        g < crate::gang::MAX_GANGS && self.relaying_groups & (1 << g) != 0
    }

    /// Gang: whether any group's wake-up is passed on by a member ([`Self::gang_relays`]).
    #[must_use]
    pub fn any_gang_relays(&self) -> bool {
        self.relaying_groups != 0
    }

    /// Whether this is a gang plan.
    #[must_use]
    pub fn is_gang(&self) -> bool {
        !self.gang_of.is_empty()
    }

    /// Agents per group (gang) or per chain, the world's CPU's first.
    #[must_use]
    pub fn block_sizes(&self) -> Vec<usize> {
        match self.gang_of.last() {
            Some(&last) => (0..=last)
                .map(|g| self.gang_of.iter().filter(|&&x| x == g).count())
                .collect(),
            None => self.chains.iter().map(Vec::len).collect(),
        }
    }

    /// Agent indices per chain, in wake order.
    #[must_use]
    pub fn chains(&self) -> &[Vec<usize>] {
        &self.chains
    }

    /// The agents the world wakes at the start of a tick.
    #[must_use]
    pub fn heads(&self) -> Vec<usize> {
        self.chains
            .iter()
            .filter_map(|c| c.first().copied())
            .collect()
    }

    /// How many wake-ups the world waits for per tick (one per chain tail).
    #[must_use]
    pub fn tails(&self) -> usize {
        self.chains.len()
    }

    #[must_use]
    pub fn next(&self, agent: usize) -> Next {
        self.next_present(agent, |_| true)
    }

    /// Whom agent `agent` hands the tick on to when only the agents `present` take part:
    /// the next present member of its chain, or the world.
    #[must_use]
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn next_present(&self, agent: usize, present: impl Fn(usize) -> bool) -> Next {
        let Some(&(c, p)) = self.place.get(agent) else {
            return Next::World;
        };
        self.chains[c][p + 1..]
            .iter()
            .find(|&&a| present(a))
            .map_or(Next::World, |&a| Next::Agent(a))
    }

    /// The CPU to pin this agent to, if pinning.
    #[must_use]
    pub fn cpu_of_agent(&self, agent: usize) -> Option<usize> {
        self.place.get(agent).and_then(|&(c, _)| self.cpus[c])
    }

    /// The CPU indices the chains are pinned to (as [`pin_to_cpu`] takes them; the world's
    /// is the first chain's), each once; empty when not pinning.
    #[must_use]
    pub fn pinned_cpus(&self) -> Vec<usize> {
        let mut c: Vec<usize> = self.cpus.iter().flatten().copied().collect();
        c.sort_unstable();
        c.dedup();
        c
    }

    /// The world's CPU, if pinning: the first chain's.
    #[must_use]
    pub fn world_cpu(&self) -> Option<usize> {
        self.pinned.then_some(0)
    }
}

/// Agents 0..n cut into `k` contiguous blocks (k clamped to 1..=n): the first, on the
/// world's CPU, `extra` agents longer than the others (at most as long as leaves each other
/// block one), the others alike to within one, the longer ones first.
fn blocks(n: usize, k: usize, extra: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let k = k.clamp(1, n.max(1));
    let extra = extra.min(n.saturating_sub(k));
    // The others share what the first block's extra leaves, as evenly as whole agents go;
    // the first takes its extra and an even share.
    let even = (n - extra) / k;
    let left = (n - extra) % k;
    let len = move |b: usize| even + usize::from(b < left) + if b == 0 { extra } else { 0 };
    let mut start = 0;
    (0..k).filter(move |_| n > 0).map(move |b| {
        let block = start..start + len(b);
        start = block.end;
        block
    })
}

/// Number of CPUs this process may run on.
#[must_use]
pub fn available_cpus() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// Pins the calling process to the wake plan's CPU `index`: the `index`-th (modulo their
/// count) of the CPUs the process may run on now. On an unrestricted machine that is CPU
/// `index`; a process started inside a CPU set (`run --rt-cpus`, a cpuset cgroup) stays in it,
/// chain c going to the set's c-th CPU.
///
/// # Errors
/// The OS error, for example when a cgroup excludes that CPU; the caller warns and goes on.
pub fn pin_to_cpu(index: usize) -> std::io::Result<()> {
    let allowed = crate::rt::allowed_cpus()?;
    let cpu = crate::rt::nth_cpu(&allowed, index)
        .ok_or_else(|| std::io::Error::from_raw_os_error(libc::EINVAL))?;
    crate::rt::set_affinity(&[cpu])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tail_poll_is_on_in_lockstep_and_off_in_real_time_unless_given() {
        let us = Duration::from_micros;
        let auto = TransportParams::default();
        assert_eq!(auto.tail_spin(true), us(LOCKSTEP_TAIL_SPIN_US));
        assert_eq!(auto.tail_spin(false), Duration::ZERO);
        let given = TransportParams {
            tail_spin_us: Some(7),
            ..TransportParams::default()
        };
        assert_eq!(
            (given.tail_spin(true), given.tail_spin(false)),
            (us(7), us(7))
        );
    }

    #[test]
    fn a_gang_plan_groups_contiguous_blocks_pinned_one_per_cpu() {
        // A group per CPU asked for: left to choose, a flock this small may get one group
        // on this machine (`auto_plan_follows_the_measurements`).
        let t = TransportParams {
            wake: WakeStrategy::Gang,
            cpus: 2,
            chains: 2,
            world_group_extra: Some(0),
            ..TransportParams::default()
        };
        let plan = WakePlan::new(7, &t);
        assert!(plan.is_gang());
        let groups: Vec<_> = (0..7).map(|i| plan.gang_of(i).expect("grouped")).collect();
        assert_eq!(groups, [0, 0, 0, 0, 1, 1, 1]);
        let cpus: Vec<_> = (0..7).map(|i| plan.cpu_of_agent(i)).collect();
        assert_eq!(cpus, groups.iter().map(|&g| Some(g)).collect::<Vec<_>>());
        assert_eq!(plan.world_cpu(), Some(0));
        // Every agent is woken by the world and answers it: no agent wakes another.
        assert_eq!(plan.heads(), (0..7).collect::<Vec<_>>());
        assert!((0..7).all(|i| plan.next(i) == Next::World));
        // The world (CPU 0) wakes its own CPU's group whole, and one member of the other.
        assert_eq!((plan.gang_relays(0), plan.gang_relays(1)), (false, true));
        // Three groups asked for on two CPUs: the third shares CPU 0.
        let three = WakePlan::new(9, &TransportParams { chains: 3, ..t });
        assert_eq!(three.gang_of(8), Some(2));
        assert_eq!(three.cpu_of_agent(8), Some(0));
        assert_eq!(
            (0..3).map(|g| three.gang_relays(g)).collect::<Vec<_>>(),
            [false, true, false]
        );
        // Unpinned, the groups stay and nobody is pinned.
        let free = WakePlan::new(
            9,
            &TransportParams {
                pin_cpus: false,
                ..t
            },
        );
        assert_eq!(free.gang_of(8), Some(1));
        assert_eq!(free.cpu_of_agent(8), None);
        assert_eq!(free.world_cpu(), None);
        assert!(
            !free.gang_relays(1),
            "unpinned, no group is known to be elsewhere"
        );
        // Other strategies have no groups.
        let chain = WakePlan::new(
            9,
            &TransportParams {
                wake: WakeStrategy::Chain,
                ..t
            },
        );
        assert!(!chain.is_gang());
        assert_eq!(chain.gang_of(0), None);
    }

    #[test]
    fn the_world_cpus_group_takes_the_turns_of_two_cross_cpu_wake_ups() {
        let us = Duration::from_micros;
        // 2 × 30 µs at 8 µs a turn: 7.5 turns, rounded.
        assert_eq!(WakePlan::world_group_extra_for(us(30)), 8);
        assert_eq!(WakePlan::world_group_extra_for(us(3)), 1);
        assert_eq!(WakePlan::world_group_extra_for(Duration::ZERO), 0);
        let plan = |n, wake, cpus, extra| {
            WakePlan::new(
                n,
                &TransportParams {
                    wake,
                    cpus,
                    chains: cpus,
                    world_group_extra: Some(extra),
                    ..TransportParams::default()
                },
            )
        };
        for wake in [WakeStrategy::Gang, WakeStrategy::Chain] {
            let p = plan(100, wake, 2, 8);
            assert_eq!(p.block_sizes(), [54, 46], "{wake:?}");
            // Contiguous, in order, every agent once: the first 54 with the world on CPU 0.
            let cpus: Vec<_> = (0..100).map(|i| p.cpu_of_agent(i)).collect();
            assert!(
                cpus[..54].iter().all(|&c| c == Some(0)),
                "{wake:?}: {cpus:?}"
            );
            assert!(
                cpus[54..].iter().all(|&c| c == Some(1)),
                "{wake:?}: {cpus:?}"
            );
            // Each other block keeps one agent at least; the rest goes evenly, longer first.
            assert_eq!(plan(7, wake, 2, 100).block_sizes(), [6, 1], "{wake:?}");
            assert_eq!(
                plan(100, wake, 3, 8).block_sizes(),
                [39, 31, 30],
                "{wake:?}"
            );
            assert_eq!(plan(7, wake, 3, 0).block_sizes(), [3, 2, 2], "{wake:?}");
            assert_eq!(plan(2, wake, 4, 3).block_sizes(), [1, 1], "{wake:?}");
        }
        let chains = plan(100, WakeStrategy::Chain, 2, 8);
        let order: Vec<usize> = chains.chains().concat();
        assert_eq!(order, (0..100).collect::<Vec<_>>());
        // Left to the launcher: only a plan with a group per CPU, pinned, gets an extra,
        // and a value given is kept.
        let auto = |wake, pin_cpus, chains| {
            TransportParams {
                wake,
                pin_cpus,
                chains,
                cpus: 2,
                ..TransportParams::default()
            }
            .resolved(100)
            .world_group_extra
        };
        let measured = crate::handoff::cross_cpu_extra().map_or(0, WakePlan::world_group_extra_for);
        assert_eq!(auto(WakeStrategy::Gang, true, 2), Some(measured));
        assert_eq!(auto(WakeStrategy::Chain, true, 2), Some(0), "given only");
        assert_eq!(auto(WakeStrategy::Gang, false, 2), Some(0));
        assert_eq!(auto(WakeStrategy::Broadcast, true, 0), Some(0));
        assert_eq!(
            auto(WakeStrategy::Gang, true, 3),
            Some(0),
            "a group shares CPU 0"
        );
        let given = TransportParams {
            world_group_extra: Some(5),
            ..TransportParams::default()
        };
        assert_eq!(given.resolved(100).world_group_extra, Some(5));
    }

    #[test]
    fn every_agent_is_woken_exactly_once_per_tick() {
        for (n, wake, chains) in [
            (5, WakeStrategy::Chain, 0),
            (100, WakeStrategy::Chain, 0),
            (7, WakeStrategy::Chain, 3),
            (6, WakeStrategy::Broadcast, 0),
            (1, WakeStrategy::Chain, 4),
            (100, WakeStrategy::Gang, 0),
        ] {
            let plan = WakePlan::new(
                n,
                &TransportParams {
                    wake,
                    chains,
                    pin_cpus: true,
                    cpus: 2,
                    spin_us: None,
                    ..TransportParams::default()
                },
            );
            let mut woken = vec![0; n];
            let mut tails = 0;
            for head in plan.heads() {
                let mut a = head;
                loop {
                    woken[a] += 1;
                    match plan.next(a) {
                        Next::Agent(b) => a = b,
                        Next::World => {
                            tails += 1;
                            break;
                        }
                    }
                }
            }
            assert!(woken.iter().all(|&w| w == 1), "{n} {wake:?}: {woken:?}");
            assert_eq!(tails, plan.tails());
        }
    }

    #[test]
    fn auto_plan_follows_the_measurements() {
        let auto = TransportParams {
            cpus: 2,
            ..TransportParams::default()
        };
        // Futex wake-ups block, so every flock is woken in gangs, a pinned one per CPU; a
        // small flock only where the machine's cross-CPU wake-up costs less than the turns
        // that splitting it saves, as for chains.
        for n in [100, 256] {
            let t = auto.resolved(n);
            assert_eq!(
                (t.spin_us, t.wake, t.chains),
                (Some(0), WakeStrategy::Gang, 2),
                "{n}"
            );
        }
        let small = auto.resolved(5);
        assert_eq!((small.spin_us, small.wake), (Some(0), WakeStrategy::Gang));
        let expected = WakePlan::small_flock_chains(5, 2, crate::handoff::cross_cpu_extra());
        assert_eq!(small.chains, expected);
        let plan = WakePlan::new(5, &auto);
        assert_eq!(plan.cpu_of_agent(4), Some(expected - 1));
        let big = WakePlan::new(100, &auto);
        assert!(big.is_gang());
        let extra = crate::handoff::cross_cpu_extra().map_or(0, WakePlan::world_group_extra_for);
        let world_group = 50 + extra.div_ceil(2);
        assert_eq!(big.block_sizes(), [world_group, 100 - world_group]);
        assert_eq!(big.gang_of(49), Some(0));
        assert_eq!(big.cpu_of_agent(99), Some(1));
        // Datagram wake-ups poll 50 µs up to 64 agents; a small flock that polls is broadcast.
        let datagram = TransportParams {
            kind: crate::transport::TransportKind::Ipc,
            ..auto
        };
        assert_eq!(datagram.resolved(5).spin_us, Some(50));
        assert_eq!(datagram.resolved(100).spin_us, Some(0));
        let small = WakePlan::new(5, &datagram);
        assert_eq!(small.heads(), vec![0, 1, 2, 3, 4]);
        assert_eq!(small.world_cpu(), None);
        // A small flock on datagrams that blocks: chains, one or one per CPU, as the
        // machine's cross-CPU wake-up says.
        let blocking = TransportParams {
            spin_us: Some(0),
            ..datagram
        };
        assert_eq!(blocking.resolved(5).wake, WakeStrategy::Chain);
        let expected = WakePlan::small_flock_chains(5, 2, crate::handoff::cross_cpu_extra());
        assert_eq!(blocking.resolved(5).chains, expected);
        // Large flocks on datagrams: a pinned chain per CPU, no spinning, whatever the machine.
        let big = WakePlan::new(100, &datagram);
        assert_eq!(big.heads(), vec![0, 50]);
        assert_eq!(big.cpu_of_agent(99), Some(1));
        // An explicit chain count wins.
        let one = WakePlan::new(
            5,
            &TransportParams {
                wake: WakeStrategy::Chain,
                chains: 1,
                ..auto
            },
        );
        assert_eq!(one.heads(), vec![0]);
        assert!((0..5).all(|a| one.cpu_of_agent(a) == Some(0)));
        // Explicit settings win over the automatic ones.
        let fixed = TransportParams {
            spin_us: Some(7),
            ..auto
        }
        .resolved(5);
        assert_eq!(fixed.spin_us, Some(7));
    }

    #[test]
    fn a_small_flock_gets_a_chain_per_cpu_only_where_cross_cpu_wake_ups_are_cheap() {
        let us = Duration::from_micros;
        // The VM where a cross-CPU hand-off cost 35 µs against 1.1 µs: one chain.
        assert_eq!(WakePlan::small_flock_chains(5, 2, Some(us(34))), 1);
        assert_eq!(WakePlan::small_flock_chains(16, 2, Some(us(34))), 1);
        // The one where it cost 7.5 against 3.8 µs: a chain per CPU.
        assert_eq!(WakePlan::small_flock_chains(5, 2, Some(us(3))), 2);
        assert_eq!(WakePlan::small_flock_chains(16, 4, Some(us(3))), 4);
        // Nothing to split, or nothing known: one chain.
        assert_eq!(WakePlan::small_flock_chains(1, 2, Some(Duration::ZERO)), 1);
        assert_eq!(WakePlan::small_flock_chains(5, 1, Some(Duration::ZERO)), 1);
        assert_eq!(WakePlan::small_flock_chains(5, 2, None), 1);
        // At the break-even point: two turns saved (5 agents in chains of 2 and 3) at 8 µs
        // against two wake-ups of 8 µs extra: not worth it; a little less extra is.
        assert_eq!(WakePlan::small_flock_chains(5, 2, Some(us(8))), 1);
        assert_eq!(WakePlan::small_flock_chains(5, 2, Some(us(7))), 2);
    }
}
