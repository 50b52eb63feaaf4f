//! The world's side of a mission: laser frames out to the planner process, waypoints in,
//! and what happens when the planner is lost or comes back.

use crate::engine::WorldEngine;
use crate::mission::MissionMonitor;
use crate::process::{WATCHDOG, WorldError};
use crate::report::{FaultCause, PlannerEvent};
use std::time::{Duration, Instant};
use vtolflock_common::events::Signal;
use vtolflock_common::messages::{MAX_BEAMS, SCAN_FLAG_RESYNC, ScanMsg, WaypointMsg, monotonic_ns};
use vtolflock_common::services::{self, Ipc, port_err};

/// The world's side of a mission: laser frames out, waypoints in.
pub(crate) struct MissionLink {
    pub(crate) monitor: MissionMonitor,
    pub(crate) scans: iceoryx2::port::publisher::Publisher<Ipc, ScanMsg, ()>,
    pub(crate) planner: iceoryx2::port::notifier::Notifier<Ipc>,
    pub(crate) waypoints: iceoryx2::port::subscriber::Subscriber<Ipc, WaypointMsg, ()>,
    pub(crate) period: u64,
    pub(crate) goal: [f64; 2],
    pub(crate) stop_at_goal: bool,
    pub(crate) planner_ready: bool,
    /// The planner's process, from its Ready sentinel.
    pub(crate) pid: i32,
    /// The planner died or froze: the flock keeps its last reference, and frames go out
    /// unanswered until a planner shows signs of life again.
    pub(crate) lost: bool,
    /// A scripted restart or continue: wait for the planner at the first frame from here.
    pub(crate) expected_at: Option<u64>,
    pub(crate) events: Vec<PlannerEvent>,
    pub(crate) liveness: Duration,
    pub(crate) rate_hz: f64,
    /// The planner is back: flag the next frame, from which a replacement starts.
    pub(crate) resync: bool,
    /// Since it was lost, something came from a planner.
    pub(crate) alive_seen: bool,
}

impl MissionLink {
    pub(crate) fn lose(&mut self, tick: u64, cause: FaultCause, detection_ms: f64) {
        if self.lost {
            return;
        }
        self.lost = true;
        self.alive_seen = false;
        tracing::warn!(
            tick,
            %cause,
            detection_ms,
            "planner lost; the flock keeps its last reference"
        );
        self.events.push(PlannerEvent {
            cause,
            tick,
            at_s: vtolflock_common::math::tick_time(tick, self.rate_hz),
            detection_ms,
        });
    }

    /// Reads the waypoint queue; returns the target of the frame of tick `k` if it is in.
    /// Anything from a planner (a Ready sentinel or any waypoint) is a sign of life, which
    /// brings a lost one back: at once, or at its scripted tick.
    fn drain(&mut self, k: u64) -> Result<Option<[f64; 2]>, WorldError> {
        let mut answer = None;
        while let Some(w) = self
            .waypoints
            .receive()
            .map_err(|e| port_err("waypoint")(&e))?
        {
            let w = *w.payload();
            if w.tick == u64::MAX {
                self.pid = w.pid as i32;
            }
            self.alive_seen = true;
            if w.tick == k && w.target.iter().all(|v| v.is_finite()) {
                self.monitor.set_refused_steps(u64::from(w.refused_steps));
                answer = Some(w.target);
            }
        }
        if self.lost && self.alive_seen && self.expected_at.is_none_or(|t| t <= k) {
            self.lost = false;
            self.expected_at = None;
            // A replacement plans from the next frame on, never from one it caught earlier.
            self.resync = true;
            tracing::info!(tick = k, "planner back");
            self.events.push(PlannerEvent {
                cause: FaultCause::Rejoined,
                tick: k,
                at_s: vtolflock_common::math::tick_time(k, self.rate_hz),
                detection_ms: 0.0,
            });
        }
        Ok(answer)
    }

    /// Sends the frame of tick `k` and waits for the planner's waypoint for it (lockstep:
    /// the agents apply it at this same tick). `None`: no planner, keep the last reference.
    pub(crate) fn exchange(
        &mut self,
        k: u64,
        engine: &WorldEngine,
        listener: &iceoryx2::port::listener::Listener<Ipc>,
        node: &iceoryx2::node::Node<Ipc>,
        timeout: Duration,
    ) -> Result<Option<[f64; 2]>, WorldError> {
        if self.lost {
            let started = Instant::now();
            self.drain(k)?;
            // A scripted comeback lands at its frame: wait for the planner's sign of life.
            while self.lost && self.expected_at.is_some_and(|t| t <= k) {
                if started.elapsed() > timeout || node.wait(Duration::ZERO).is_err() {
                    tracing::warn!(tick = k, "the planner did not come back");
                    self.expected_at = None;
                    break;
                }
                services::wait_events(listener, |_| {}, WATCHDOG, "world wake")?;
                self.drain(k)?;
            }
        }
        let r = engine.reference_point();
        let c = crate::mission::centroid(engine.states(), engine.offsets());
        let heading = crate::mission::laser_heading([r.velocity.x, r.velocity.y], c, self.goal);
        let (pose, ranges) = self
            .monitor
            .scan(engine.states(), engine.offsets(), heading);
        let sample = self.scans.loan_uninit().map_err(|e| port_err("scan")(&e))?;
        let mut msg = ScanMsg {
            tick: k,
            send_ns: monotonic_ns(),
            time_s: engine.time(),
            pose: [pose.position.x, pose.position.y, pose.heading_rad],
            waypoint: {
                let t = engine.tracker_state();
                [t[4], t[5]]
            },
            beam_count: ranges.len() as u32,
            flags: if std::mem::take(&mut self.resync) {
                SCAN_FLAG_RESYNC
            } else {
                0
            },
            ranges: [0.0; MAX_BEAMS],
        };
        msg.ranges[..ranges.len()].copy_from_slice(ranges);
        sample
            .write_payload(msg)
            .send()
            .map_err(|e| port_err("scan")(&e))?;
        let _ = self.planner.notify_with_custom_event_id(Signal::Scan.id());
        if self.lost {
            return Ok(None);
        }
        let started = Instant::now();
        loop {
            if let Some(target) = self.drain(k)? {
                return Ok(Some(target));
            }
            services::wait_events(listener, |_| {}, WATCHDOG, "world wake")?;
            if node.wait(Duration::ZERO).is_err() {
                return Err(WorldError::PlannerHung { tick: k, timeout });
            }
            let ms = started.elapsed().as_secs_f64() * 1e3;
            if !services::pid_alive(self.pid) {
                self.lose(k, FaultCause::Died, ms);
                return Ok(None);
            }
            if started.elapsed() > self.liveness {
                self.lose(k, FaultCause::Frozen, ms);
                return Ok(None);
            }
        }
    }
}
