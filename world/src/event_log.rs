//! Fault events as they happen, kept in memory for the report and appended to a file in the
//! run directory, so that a launcher whose world was killed can still say what happened.
//! Events are rare (a handful per run), so each one is written and flushed at once.

use crate::report::{FaultEvent, PlannerEvent};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// One record of the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum LoggedEvent {
    Agent(FaultEvent),
    Planner(PlannerEvent),
}

/// The run's event file, appended to as events happen.
#[derive(Debug, Default)]
pub struct EventLog {
    file: Option<std::fs::File>,
}

impl EventLog {
    /// Appends to `path` (created, 0600); without a path, a log that keeps nothing.
    #[must_use]
    pub fn new(path: Option<&Path>) -> Self {
        let file = path.and_then(|p| {
            use std::os::unix::fs::OpenOptionsExt;
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .mode(0o600)
                .open(p)
                .map_err(|e| tracing::warn!("cannot keep fault events in {}: {e}", p.display()))
                .ok()
        });
        Self { file }
    }

    /// Appends one record; a failure costs only the crash account, never the run.
    pub fn append(&mut self, event: &LoggedEvent) {
        let Some(f) = &mut self.file else { return };
        let Ok(bytes) = postcard::to_allocvec(event) else {
            return;
        };
        let len = (bytes.len() as u32).to_le_bytes();
        // One write per record: a record cut by a crash is only ever the last one.
        let mut record = Vec::with_capacity(4 + bytes.len());
        record.extend_from_slice(&len);
        record.extend_from_slice(&bytes);
        if let Err(e) = f.write_all(&record) {
            tracing::warn!("cannot append a fault event: {e}");
            self.file = None;
        }
    }
}

/// Every whole record of an event file, in order; a cut last record is left out.
#[must_use]
pub fn read_events(path: &Path) -> Vec<LoggedEvent> {
    let Ok(bytes) = std::fs::read(path) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut rest = bytes.as_slice();
    while rest.len() >= 4 {
        let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let Some(record) = rest.get(4..4 + len) else {
            break;
        };
        match postcard::from_bytes(record) {
            Ok(e) => out.push(e),
            Err(_) => break,
        }
        rest = &rest[4 + len..];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::FaultCause;

    fn event(id: u32) -> FaultEvent {
        FaultEvent {
            agent_id: id,
            cause: FaultCause::Died,
            tick: 10 * u64::from(id),
            at_s: 0.01 * f64::from(id),
            detection_ms: 3.5,
            detection_ticks: 0,
            survivors: vec![1, 2],
            connected: true,
            lambda2: 0.5,
        }
    }

    #[test]
    fn events_read_back_in_order_and_a_cut_record_is_left_out() {
        let dir = std::env::temp_dir().join(format!("vtf-eventlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("events.postcard");
        let _ = std::fs::remove_file(&path);
        let mut log = EventLog::new(Some(&path));
        let planner = PlannerEvent {
            cause: FaultCause::Died,
            tick: 7,
            at_s: 0.007,
            detection_ms: 50.0,
        };
        log.append(&LoggedEvent::Agent(event(3)));
        log.append(&LoggedEvent::Planner(planner.clone()));
        log.append(&LoggedEvent::Agent(event(4)));
        let read = read_events(&path);
        assert_eq!(
            read,
            vec![
                LoggedEvent::Agent(event(3)),
                LoggedEvent::Planner(planner),
                LoggedEvent::Agent(event(4))
            ]
        );
        // A crash in the middle of the last write: the whole records before it survive.
        let bytes = std::fs::read(&path).expect("read");
        std::fs::write(&path, &bytes[..bytes.len() - 3]).expect("cut");
        assert_eq!(read_events(&path).len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
