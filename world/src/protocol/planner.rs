//! The world's side of a mission, without ports: which frame goes out, which waypoint
//! answers it, and when the planner counts as lost or back.
//!
//! The frame of tick k goes out before any sense sample of tick k, and in lockstep the world
//! waits for its waypoint, so world and agents apply it at the same tick. A planner that dies
//! or stays silent past the liveness deadline is lost: frames go out unanswered and the flock
//! keeps its last reference. Anything from a planner afterwards (a replacement's Ready, a
//! continued one's answers) is a sign of life, which brings it back at the next frame (or at
//! its scripted tick); that first frame is flagged RESYNC, and a replacement plans on from it.

use crate::engine::WorldEngine;
use crate::mission::{MissionMonitor, centroid, laser_heading};
use crate::report::{FaultCause, PlannerEvent};
use vtolflock_common::messages::{MAX_BEAMS, SCAN_FLAG_RESYNC, ScanMsg, WaypointMsg};
use vtolflock_common::scenario::Mission;

pub struct PlannerLink {
    pub(crate) monitor: MissionMonitor,
    /// Ticks between frames.
    pub(crate) period: u64,
    pub(crate) stop_at_goal: bool,
    goal: [f64; 2],
    /// Its Ready sentinel is in (start-up).
    pub(crate) ready: bool,
    /// The planner's process, from its Ready sentinel.
    pub(crate) pid: i32,
    /// Died or froze: frames go out unanswered until a planner shows signs of life.
    pub(crate) lost: bool,
    /// A scripted restart or continue: wait for the planner at the first frame from here.
    pub(crate) expected_at: Option<u64>,
    events: Vec<PlannerEvent>,
    rate_hz: f64,
    /// Back: flag the next frame, from which a replacement starts.
    resync: bool,
    /// Since it was lost, something came from a planner.
    alive_seen: bool,
}

impl PlannerLink {
    #[must_use]
    pub fn new(monitor: MissionMonitor, m: &Mission, rate_hz: f64) -> Self {
        Self {
            monitor,
            period: m.scan_period_ticks(rate_hz),
            stop_at_goal: m.stop_at_goal,
            goal: m.goal,
            ready: false,
            pid: 0,
            lost: false,
            expected_at: None,
            events: Vec::new(),
            rate_hz,
            resync: false,
            alive_seen: false,
        }
    }

    /// Whether tick `k` sends a frame.
    #[must_use]
    pub fn frame_due(&self, k: u64) -> bool {
        k.is_multiple_of(self.period)
    }

    /// Takes the planner as lost at tick `tick` (no effect if it already is).
    pub fn lose(&mut self, tick: u64, cause: FaultCause, detection_ms: f64) {
        if self.lost {
            return;
        }
        self.lost = true;
        self.alive_seen = false;
        tracing::warn!(
            tick,
            cause = %cause.as_str(),
            detection_ms,
            "planner lost; the flock keeps its last reference"
        );
        self.event(cause, tick, detection_ms);
    }

    fn event(&mut self, cause: FaultCause, tick: u64, detection_ms: f64) {
        self.events.push(PlannerEvent {
            cause,
            tick,
            at_s: vtolflock_common::math::tick_time(tick, self.rate_hz),
            detection_ms,
        });
    }

    /// Any waypoint message: its sentinel names the process; everything is a sign of life.
    /// Returns the target if it answers the frame of tick `frame` (`None` outside a wait).
    pub fn receive(&mut self, w: &WaypointMsg, frame: Option<u64>) -> Option<[f64; 2]> {
        if w.tick == u64::MAX {
            self.pid = w.pid as i32;
            self.ready = true;
        }
        self.alive_seen = true;
        if frame == Some(w.tick) && w.target.iter().all(|v| v.is_finite()) {
            self.monitor.set_refused_steps(u64::from(w.refused_steps));
            return Some(w.target);
        }
        None
    }

    /// At a frame: a lost planner that has shown signs of life is back, unless its scripted
    /// comeback is still ahead. Returns whether it came back now.
    pub fn maybe_back(&mut self, k: u64) -> bool {
        if self.lost && self.alive_seen && self.expected_at.is_none_or(|t| t <= k) {
            self.lost = false;
            self.expected_at = None;
            // A replacement plans from the next frame on, never from one it caught earlier.
            self.resync = true;
            tracing::info!(tick = k, "planner back");
            self.event(FaultCause::Rejoined, k, 0.0);
            return true;
        }
        false
    }

    /// Whether the world must wait at frame `k` for a scripted comeback.
    #[must_use]
    pub fn awaits_comeback(&self, k: u64) -> bool {
        self.lost && self.expected_at.is_some_and(|t| t <= k)
    }

    /// The laser frame of tick `k`, from the flock's centroid.
    pub fn frame(&mut self, k: u64, engine: &WorldEngine) -> ScanMsg {
        let r = engine.reference_point();
        let c = centroid(engine.states(), engine.offsets());
        let heading = laser_heading([r.velocity.x, r.velocity.y], c, self.goal);
        let (pose, ranges) = self
            .monitor
            .scan(engine.states(), engine.offsets(), heading);
        let t = engine.tracker_state();
        let mut msg = ScanMsg {
            tick: k,
            send_ns: 0,
            time_s: engine.time(),
            pose: [pose.position.x, pose.position.y, pose.heading_rad],
            waypoint: [t[4], t[5]],
            beam_count: ranges.len() as u32,
            flags: if std::mem::take(&mut self.resync) {
                SCAN_FLAG_RESYNC
            } else {
                0
            },
            ranges: [0.0; MAX_BEAMS],
        };
        msg.ranges[..ranges.len()].copy_from_slice(ranges);
        msg
    }

    /// The frame that tells the planner the run is over.
    #[must_use]
    pub fn stop_frame(time_s: f64) -> ScanMsg {
        ScanMsg {
            tick: u64::MAX,
            send_ns: 0,
            time_s,
            pose: [0.0; 3],
            waypoint: [0.0; 2],
            beam_count: 0,
            flags: 0,
            ranges: [0.0; MAX_BEAMS],
        }
    }

    #[must_use]
    pub fn events(&self) -> &[PlannerEvent] {
        &self.events
    }

    #[must_use]
    pub fn into_parts(self) -> (MissionMonitor, Vec<PlannerEvent>) {
        (self.monitor, self.events)
    }
}
