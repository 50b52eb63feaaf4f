//! The world's live snapshot for tools (`vtolflock view`, `ps`, `echo`): filled from the
//! machine a few times a second of wall time, in a buffer made at start-up, so nothing is
//! allocated per tick.

use crate::event_log::LoggedEvent;
use crate::protocol::{WorldAction, WorldInput, WorldMachine};
use crate::report::FaultCause;
use vtolflock_common::messages::{
    RunPhase, SNAPSHOT_AGENTS, SNAPSHOT_EVENTS, SNAPSHOT_FLAG_REFERENCE, SNAPSHOT_FLAG_SCAN,
    SNAPSHOT_FLAG_WAYPOINT, SNAPSHOT_PLANNER, SnapshotMsg,
};
use vtolflock_common::scenario::Scenario;

/// Snapshots per second of wall time (a browser draws 20–30 frames a second).
pub const SNAPSHOT_HZ: u64 = 30;

/// The code of a cause in [`SnapshotMsg::event_cause`].
#[must_use]
pub fn cause_code(c: FaultCause) -> u32 {
    match c {
        FaultCause::Died => 0,
        FaultCause::Frozen => 1,
        FaultCause::Restarted => 2,
        FaultCause::Rejoined => 3,
    }
}

/// The name of a [`SnapshotMsg::event_cause`] code.
#[must_use]
pub fn cause_name(code: u32) -> &'static str {
    match code {
        0 => "died",
        1 => "frozen",
        2 => "restarted",
        3 => "rejoined",
        _ => "unknown",
    }
}

pub struct Snapshotter {
    msg: Box<SnapshotMsg>,
    every_ns: u64,
    next_ns: u64,
    tick_started_ns: Option<u64>,
    last_tick: u64,
    tracking: bool,
    fov_rad: f64,
}

impl Snapshotter {
    #[must_use]
    pub fn new(s: &Scenario) -> Self {
        let mut msg = Box::new(SnapshotMsg::empty());
        msg.agents = s.agents.len() as u32;
        msg.ticks_total = s.ticks();
        msg.pid = std::process::id();
        for (slot, a) in msg.ids.iter_mut().zip(&s.agents) {
            *slot = a.id;
        }
        Self {
            msg,
            every_ns: 1_000_000_000 / SNAPSHOT_HZ,
            next_ns: 0,
            tick_started_ns: None,
            last_tick: 0,
            tracking: s.reference.is_tracking(),
            fov_rad: s.mission.as_ref().map_or(0.0, |m| m.laser().fov_rad),
        }
    }

    /// Notes what the snapshot tells besides the engine's state: events, the waypoint, the
    /// tick's latency.
    pub fn observe(
        &mut self,
        m: &WorldMachine,
        input: &WorldInput<'_>,
        actions: &[WorldAction],
        now_ns: u64,
    ) {
        if let WorldInput::Waypoint(w) = input
            && w.tick != u64::MAX
        {
            self.msg.waypoint = w.target;
            self.msg.flags |= SNAPSHOT_FLAG_WAYPOINT;
        }
        // A completed tick first: the actions already belong to the next one.
        let k = m.engine().tick();
        if k > self.last_tick {
            if let Some(t0) = self.tick_started_ns.take() {
                self.msg.tick_latency_us = now_ns.saturating_sub(t0) as f64 / 1e3;
            }
            self.last_tick = k;
        }
        for a in actions {
            match a {
                WorldAction::Sense { .. } if self.tick_started_ns.is_none() => {
                    self.tick_started_ns = Some(now_ns);
                }
                WorldAction::Scan => self.msg.flags |= SNAPSHOT_FLAG_SCAN,
                WorldAction::Log(e) => {
                    let slot = self.msg.events as usize % SNAPSHOT_EVENTS;
                    let (tick, agent, cause) = match e {
                        LoggedEvent::Agent(f) => (f.tick, f.agent_id, f.cause),
                        LoggedEvent::Planner(p) => (p.tick, SNAPSHOT_PLANNER, p.cause),
                    };
                    self.msg.event_tick[slot] = tick;
                    self.msg.event_agent[slot] = agent;
                    self.msg.event_cause[slot] = cause_code(cause);
                    self.msg.events += 1;
                }
                WorldAction::Status(s) => self.msg.phase = s.phase,
                _ => {}
            }
        }
    }

    /// Whether a snapshot is due at `now_ns`.
    #[must_use]
    pub fn due(&self, now_ns: u64) -> bool {
        now_ns >= self.next_ns
    }

    /// The snapshot at `now_ns`, from the machine; the next is due a period later.
    pub fn fill(&mut self, m: &WorldMachine, now_ns: u64) -> &SnapshotMsg {
        self.next_ns = now_ns + self.every_ns;
        let e = m.engine();
        let msg = &mut *self.msg;
        msg.tick = e.tick();
        msg.sim_time_s = e.time();
        msg.send_ns = now_ns;
        let looped_s = now_ns.saturating_sub(m.loop_started_ns()) as f64 / 1e9;
        msg.real_time_factor = if msg.phase >= RunPhase::Ticking as u32 && looped_s > 0.0 {
            msg.sim_time_s / looped_s
        } else {
            f64::NAN
        };
        let snap = e.metrics_now();
        msg.formation_error_m = snap.formation_error;
        msg.centroid_error_m = snap.centroid_error.unwrap_or(f64::NAN);
        msg.velocity_disagreement_m_s = snap.velocity_disagreement;
        if self.tracking {
            let r = e.reference_point().position;
            msg.reference = [r.x, r.y];
            msg.flags |= SNAPSHOT_FLAG_REFERENCE;
        }
        msg.alive = [0; SNAPSHOT_AGENTS / 64];
        for (i, (s, &a)) in e
            .states()
            .iter()
            .zip(e.alive())
            .enumerate()
            .take(SNAPSHOT_AGENTS)
        {
            msg.pose[i] = [s.x, s.y, s.theta];
            if a {
                msg.alive[i / 64] |= 1 << (i % 64);
            }
        }
        if msg.flags & SNAPSHOT_FLAG_SCAN != 0 {
            let scan = m.scan();
            msg.scan_pose = scan.pose;
            msg.scan_fov_rad = self.fov_rad;
            msg.beam_count = scan.beam_count;
            msg.ranges = scan.ranges;
        }
        &self.msg
    }
}
