//! The world's machine driven directly, with scripted inputs and a fake clock: no process, no
//! iceoryx2. Each test plays one part of the protocol and checks the actions it causes.

use super::*;
use vtolflock_common::messages::{
    FaultTargetCode, RunPhase, SENSE_FLAG_REMOVED, SENSE_FLAG_STOP, SENSE_FLAG_WELCOME, is_removed,
};
use vtolflock_common::scenario::{FaultKind, PAPER_TOML};

const MS_NS: u64 = 1_000_000;

/// The paper's scenario for `ticks` ticks at 1 kHz; `extra`: top-level keys (before the
/// first table) and then tables, split at the first `[`.
fn scenario(ticks: u64, extra: &str) -> Scenario {
    let (top, tables) = extra.find('[').map_or((extra, ""), |at| extra.split_at(at));
    let text = PAPER_TOML
        .replace(
            "duration_s = 20.0",
            &format!("duration_s = {}", ticks as f64 / 1000.0),
        )
        .replace("max_agents = 256", &format!("max_agents = 256\n{top}"));
    Scenario::from_toml_str(&format!("{text}\n{tables}"), "<test>").expect("scenario")
}

fn pid(i: usize) -> u32 {
    100 + i as u32
}

fn ready_msg(i: usize, pid: u32) -> CommandMsg {
    CommandMsg {
        tick: u64::MAX,
        send_ns: 0,
        agent_id: i as u32 + 1,
        status: CommandStatus::Ok as u32,
        pid,
        _reserved: 0,
        thrust: 0.0,
        moment: 0.0,
    }
}

fn command(i: usize, tick: u64) -> CommandMsg {
    CommandMsg {
        tick,
        thrust: 9.81,
        ..ready_msg(i, pid(i))
    }
}

struct Harness {
    m: WorldMachine,
    now: u64,
    out: Vec<WorldAction>,
}

impl Harness {
    fn new(s: &Scenario) -> Self {
        let mut m = WorldMachine::new(s, WorldTimeouts::default(), 0).expect("machine");
        let mut out = Vec::new();
        m.start(0, &mut out);
        Self { m, now: 0, out }
    }

    fn input(&mut self, input: WorldInput<'_>) -> Vec<WorldAction> {
        self.m
            .handle(input, self.now, &mut self.out)
            .expect("no protocol error");
        std::mem::take(&mut self.out)
    }

    fn all_ready(&mut self, n: usize) -> Vec<WorldAction> {
        let mut acts = Vec::new();
        for i in 0..n {
            acts.extend(self.input(WorldInput::Command(&ready_msg(i, pid(i)))));
        }
        acts
    }

    fn answer(&mut self, agents: &[usize], tick: u64) -> Vec<WorldAction> {
        let mut acts = Vec::new();
        for &i in agents {
            acts.extend(self.input(WorldInput::Command(&command(i, tick))));
        }
        acts
    }

    fn timeout_after(&mut self, ns: u64, gone: &[i32]) -> Vec<WorldAction> {
        self.now += ns;
        self.input(WorldInput::Timeout { gone })
    }
}

fn senses(acts: &[WorldAction]) -> Vec<(usize, u64, u32)> {
    acts.iter()
        .filter_map(|a| match a {
            WorldAction::Sense { index, msg } => Some((*index, msg.tick, msg.flags)),
            _ => None,
        })
        .collect()
}

fn woken(acts: &[WorldAction]) -> Vec<usize> {
    acts.iter()
        .filter_map(|a| match a {
            WorldAction::WakeAgent { index } => Some(*index),
            _ => None,
        })
        .collect()
}

fn logged(acts: &[WorldAction]) -> Vec<(u32, FaultCause, u64)> {
    acts.iter()
        .filter_map(|a| match a {
            WorldAction::Log(LoggedEvent::Agent(e)) => Some((e.agent_id, e.cause, e.tick)),
            _ => None,
        })
        .collect()
}

const ALL: [usize; 5] = [0, 1, 2, 3, 4];

#[test]
fn tick_0_starts_only_once_every_agent_is_ready_and_a_tick_only_once_every_command_is_in() {
    let s = scenario(3, "[transport]\nwake = \"broadcast\"");
    let mut h = Harness::new(&s);
    let mut acts = Vec::new();
    for i in 0..4 {
        acts.extend(h.input(WorldInput::Command(&ready_msg(i, pid(i)))));
    }
    assert!(senses(&acts).is_empty(), "no tick before the fifth Ready");
    assert!(matches!(h.m.wait(0), Wait::Events { .. }));
    let acts = h.input(WorldInput::Command(&ready_msg(4, pid(4))));
    let status: Vec<u32> = acts
        .iter()
        .filter_map(|a| match a {
            WorldAction::Status(m) => Some(m.phase),
            _ => None,
        })
        .collect();
    assert_eq!(status, [RunPhase::Ticking as u32]);
    let mut out = senses(&acts);
    out.sort_unstable();
    assert_eq!(out, ALL.map(|i| (i, 0, 0)));
    // Broadcast: every agent is woken by the world.
    let mut w = woken(&acts);
    w.sort_unstable();
    assert_eq!(w, ALL);
    // Four commands of tick 0 and one of a wrong tick: still tick 0.
    let acts = h.answer(&[0, 1, 2, 3], 0);
    assert!(senses(&acts).is_empty());
    assert!(
        senses(&h.answer(&[4], 7)).is_empty(),
        "a command of another tick"
    );
    let acts = h.answer(&[4], 0);
    assert_eq!(senses(&acts).len(), 5);
    assert!(senses(&acts).iter().all(|&(_, t, _)| t == 1));
    assert_eq!(h.m.engine().tick(), 1);
    // The last tick: the run ends with a STOP to everyone.
    h.answer(&ALL, 1);
    h.now = 3_000;
    let acts = h.answer(&ALL, 2);
    assert!(senses(&acts).iter().all(|&(_, _, f)| f == SENSE_FLAG_STOP));
    assert_eq!(h.m.wait(h.now), Wait::Finished);
    // The tick loop ends with the last tick, not when the driver has told everyone to stop.
    assert_eq!(h.m.tick_loop_wall_ns(h.now + 400_000_000), 3_000);
    let report = h.m.into_report(0);
    assert_eq!(report.ticks, 3);
    assert_eq!(report.outcome, Outcome::Completed);
}

#[test]
fn a_dead_agent_is_removed_at_the_tick_it_fails_to_answer_and_its_neighbours_are_told() {
    let s = scenario(10, "");
    let mut h = Harness::new(&s);
    h.all_ready(5);
    h.answer(&[0, 1, 3, 4], 0);
    // The watchdog finds agent 3's process gone.
    assert_eq!(h.m.watched_pids().collect::<Vec<_>>(), [pid(2) as i32]);
    let acts = h.timeout_after(20 * MS_NS, &[pid(2) as i32]);
    assert_eq!(logged(&acts), [(3, FaultCause::Died, 0)]);
    assert!(acts.contains(&WorldAction::CleanupDeadNodes));
    let s_out = senses(&acts);
    assert!(s_out.contains(&(2, 0, SENSE_FLAG_REMOVED)), "{s_out:?}");
    // Tick 1 goes to the four others, with agent 3 in the removed mask.
    let tick1: Vec<_> = acts
        .iter()
        .filter_map(|a| match a {
            WorldAction::Sense { index, msg } if msg.tick == 1 => Some((*index, msg.removed)),
            _ => None,
        })
        .collect();
    assert_eq!(tick1.len(), 4);
    assert!(tick1.iter().all(|(i, mask)| *i != 2 && is_removed(mask, 2)));
    // Only the four answer tick 1.
    let acts = h.answer(&[0, 1, 3, 4], 1);
    assert_eq!(senses(&acts).len(), 4);
}

#[test]
fn a_silent_agent_is_removed_as_frozen_only_after_the_liveness_deadline() {
    let s = scenario(10, "liveness_deadline_ms = 300");
    let mut h = Harness::new(&s);
    h.all_ready(5);
    h.answer(&[0, 1, 2, 3], 0);
    let acts = h.timeout_after(200 * MS_NS, &[]);
    assert!(logged(&acts).is_empty(), "200 ms is not frozen");
    let acts = h.timeout_after(150 * MS_NS, &[]);
    assert_eq!(logged(&acts), [(5, FaultCause::Frozen, 0)]);
    assert_eq!(senses(&acts).iter().filter(|s| s.1 == 1).count(), 4);
}

#[test]
fn a_tick_that_never_completes_is_a_hang_not_a_wait_forever() {
    let s = scenario(10, "liveness_deadline_ms = 20000");
    let mut h = Harness::new(&s);
    h.all_ready(5);
    h.answer(&[0, 1, 2, 3], 0);
    h.now += 11_000 * MS_NS;
    let err =
        h.m.handle(WorldInput::Timeout { gone: &[] }, h.now, &mut h.out)
            .expect_err("hung");
    assert!(
        matches!(&err, WorldError::Hung { tick: 0, missing, .. } if missing == &[5]),
        "{err}"
    );
}

#[test]
fn a_scripted_fault_waits_for_the_launcher_and_a_restart_rejoins_at_its_tick() {
    let s = scenario(
        10,
        "[[faults]]\nat_s = 0.002\nkind = \"restart\"\ntarget = \"agent:2\"\nduration_s = 0.003\n",
    );
    let mut h = Harness::new(&s);
    h.all_ready(5);
    h.answer(&ALL, 0);
    let acts = h.answer(&ALL, 1);
    let requests: Vec<_> = acts
        .iter()
        .filter_map(|a| match a {
            WorldAction::FaultRequest(r) => Some(*r),
            _ => None,
        })
        .collect();
    assert_eq!(requests.len(), 1);
    assert_eq!(requests[0].tick, 2);
    assert_eq!(requests[0].kind, FaultKind::Restart as u32);
    assert_eq!(requests[0].target, FaultTargetCode::Agent as u32);
    assert_eq!(requests[0].agent_id, 2);
    assert!(senses(&acts).is_empty(), "tick 2 waits for the launcher");
    let acts = h.input(WorldInput::FaultDone);
    assert_eq!(logged(&acts), [(2, FaultCause::Restarted, 2)]);
    assert_eq!(senses(&acts).len(), 4, "agent 2 is out until it rejoins");
    h.answer(&[0, 2, 3, 4], 2);
    // The newcomer rejoins at tick 5 on its neighbours' terms of tick 4, so its subscribers
    // must exist before tick 4's samples go out: the world waits for its Ready at tick 4.
    let acts = h.answer(&[0, 2, 3, 4], 3);
    assert!(
        senses(&acts).is_empty(),
        "tick 4 waits for the restarted agent"
    );
    let acts = h.input(WorldInput::Command(&ready_msg(1, 777)));
    assert!(logged(&acts).is_empty(), "not in before its tick");
    assert_eq!(senses(&acts).len(), 4);
    let acts = h.answer(&[0, 2, 3, 4], 4);
    assert_eq!(logged(&acts), [(2, FaultCause::Rejoined, 5)]);
    let tick5 = senses(&acts);
    assert_eq!(tick5.len(), 5);
    assert!(tick5.contains(&(1, 5, SENSE_FLAG_WELCOME)));
    // The newcomer is woken on its own, besides the heads of the chains.
    assert_eq!(woken(&acts).iter().filter(|&&i| i == 1).count(), 1);
}

#[test]
fn an_agent_s_own_ready_repeated_is_no_join_request() {
    let s = scenario(10, "");
    let mut h = Harness::new(&s);
    h.all_ready(5);
    // Agent 1's live process repeats its Ready mid-run: nothing happens at the next tick.
    h.input(WorldInput::Command(&ready_msg(0, pid(0))));
    let acts = h.answer(&ALL, 0);
    assert!(logged(&acts).is_empty());
    assert!(senses(&acts).iter().all(|&(_, t, f)| t == 1 && f == 0));
}

#[test]
fn an_agent_that_reports_divergence_ends_the_run_as_diverged() {
    let s = scenario(10, "");
    let mut h = Harness::new(&s);
    h.all_ready(5);
    let bad = CommandMsg {
        status: CommandStatus::Diverged as u32,
        ..command(3, 0)
    };
    let acts = h.input(WorldInput::Command(&bad));
    assert!(senses(&acts).iter().all(|&(_, _, f)| f == SENSE_FLAG_STOP));
    assert_eq!(h.m.wait(h.now), Wait::Finished);
    assert!(matches!(h.m.into_report(0).outcome, Outcome::Diverged(d) if d.agent_id == 4));
}

#[test]
fn a_termination_request_ends_a_run_as_interrupted_and_fails_a_start_up() {
    let s = scenario(100, "");
    let mut h = Harness::new(&s);
    let err =
        h.m.handle(WorldInput::Terminate, 0, &mut h.out)
            .expect_err("terminated during start-up");
    assert!(matches!(
        err,
        WorldError::TerminatedDuringStartup {
            ready: 0,
            expected: 5
        }
    ));
    let mut h = Harness::new(&s);
    h.all_ready(5);
    h.answer(&ALL, 0);
    let acts = h.input(WorldInput::Terminate);
    assert_eq!(
        senses(&acts)
            .iter()
            .filter(|s| s.2 == SENSE_FLAG_STOP)
            .count(),
        5
    );
    assert_eq!(h.m.into_report(0).outcome, Outcome::Interrupted);
}

#[test]
fn real_time_counts_misses_holds_commands_and_never_waits_past_the_budget() {
    let s = scenario(WARMUP_TICKS + 4, "")
        .with_overrides(&vtolflock_common::scenario::Overrides {
            mode: Some(Mode::Realtime),
            ..Default::default()
        })
        .expect("real time");
    let mut h = Harness::new(&s);
    h.all_ready(5);
    // The warm-up collects as lockstep does: no budget, every command however late.
    for k in 0..WARMUP_TICKS {
        assert!(
            matches!(h.m.wait(h.now), Wait::Events { .. }),
            "warm-up tick {k} waits for its commands"
        );
        h.answer(&[0, 1, 2], k);
        let acts = h.timeout_after(5 * MS_NS, &[]);
        assert!(senses(&acts).is_empty(), "tick {k} still collects");
        assert_eq!(senses(&h.answer(&[3, 4], k)).len(), 5, "tick {k} closed");
    }
    // The clock starts with the next tick, at once; its commands are due 0.8 ms later.
    let t0 = h.now;
    let w = WARMUP_TICKS;
    assert_eq!(
        h.m.wait(h.now),
        Wait::Poll {
            until_ns: t0 + 800_000
        }
    );
    h.answer(&[0, 1, 2], w);
    let acts = h.timeout_after(800_000, &[]);
    // The budget is spent: the next tick is scheduled at t0 + 1 ms, with nothing waited for.
    assert!(senses(&acts).is_empty());
    assert_eq!(
        h.m.wait(h.now),
        Wait::Sleep {
            until_ns: t0 + MS_NS
        }
    );
    h.now = t0 + MS_NS;
    let acts = h.input(WorldInput::Timeout { gone: &[] });
    assert_eq!(senses(&acts).len(), 5);
    // Late commands of tick w arrive during tick w + 1: held, still misses of tick w + 1.
    h.answer(&[3, 4], w);
    h.timeout_after(800_000, &[]);
    h.now = t0 + 2 * MS_NS;
    h.input(WorldInput::Timeout { gone: &[] });
    h.answer(&ALL, w + 2);
    h.now = t0 + 3 * MS_NS;
    h.input(WorldInput::Timeout { gone: &[] });
    h.answer(&ALL, w + 3);
    assert_eq!(h.m.wait(h.now), Wait::Finished);
    let rt = h.m.into_report(0).realtime.expect("real-time report");
    assert_eq!(rt.misses, [1, 1, 1, 2, 2]);
    assert_eq!(
        (rt.ticks, rt.warmup_ticks, rt.overruns),
        (4, WARMUP_TICKS, 0)
    );
}

/// The launcher takes a world silent for a minute as hung, so a slow lockstep flock (here
/// 600 ms a tick) still reports at least once a second, not only every 256 ticks; a fast one
/// (1 ms a tick) at most every 100 ms.
#[test]
fn status_goes_out_at_least_every_second_and_at_most_every_100_ms() {
    let statuses = |tick_ns: u64| {
        let s = scenario(2000, "");
        let mut h = Harness::new(&s);
        h.all_ready(5);
        let mut sent = 0;
        for k in 0..2000 {
            h.now += tick_ns;
            let acts = h.answer(&ALL, k);
            sent += acts
                .iter()
                .filter(
                    |a| matches!(a, WorldAction::Status(m) if m.phase == RunPhase::Ticking as u32),
                )
                .count();
        }
        sent
    };
    // 2000 ticks of 600 ms (20 min): one a second or two ticks.
    assert_eq!(statuses(600 * MS_NS), 1000);
    // 2000 ticks of 1 ms (2 s): on the 256-tick boundaries 100 ms apart, 7 of them.
    let fast = statuses(MS_NS);
    assert!((6..=8).contains(&fast), "{fast}");
}

#[test]
fn the_read_hint_leaves_only_ports_whose_command_of_the_tick_is_in() {
    let s = scenario(3, "[transport]\nwake = \"broadcast\"");
    let mut h = Harness::new(&s);
    assert!(
        (0..5).all(|i| h.m.awaits_command_from(i)),
        "start-up: every Ready is read"
    );
    h.all_ready(5);
    assert!(
        (0..5).all(|i| h.m.awaits_command_from(i)),
        "tick 0 collects"
    );
    h.answer(&[0, 3], 0);
    let awaited: Vec<bool> = (0..5).map(|i| h.m.awaits_command_from(i)).collect();
    assert_eq!(awaited, [false, true, true, false, true]);
    // A command of another tick answers nothing: that port is still read.
    h.answer(&[1], 5);
    assert!(h.m.awaits_command_from(1));
    h.answer(&[1, 2, 4], 0);
    assert_eq!(h.m.engine().tick(), 1);
    assert!(
        (0..5).all(|i| h.m.awaits_command_from(i)),
        "tick 1 collects from everyone again"
    );
}
