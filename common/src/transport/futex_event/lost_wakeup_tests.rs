//! iceoryx2-cal's event state machine (`event/common.rs`, 0.10) can leave a sleeping listener
//! deaf: a notifier marks the event NOTIFIED after its post, and every later notifier that
//! sees the mark skips its post. When the listener's drain consumed the post before the mark
//! landed and the listener then went to sleep, the mark stands over an empty word, so no
//! notifier posts again and the listener sleeps for good. A CI run hung so (a skeleton
//! world, blocked in its wait, deaf even to its watchdog's notices). Here the interleaving is
//! forced through the trigger's test seams, on real iceoryx2 ports of the futex service.

use super::seam;
use crate::role::Role;
use crate::run::RunId;
use crate::services::{self, EventPorts, IpcFutex, ServiceError};
use iceoryx2::prelude::EventId;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::Duration;

/// A wait with nothing notified.
const QUIET: Duration = Duration::from_millis(100);

/// Long enough for any step on a loaded machine; only a stranded listener takes it.
const STEP: Duration = Duration::from_secs(20);

fn step<T>(rx: &Receiver<T>, what: &str) -> T {
    rx.recv_timeout(STEP)
        .unwrap_or_else(|e| panic!("{what}: nothing within {STEP:?} ({e})"))
}

/// A one-shot hook: the first call sends `tell`, then waits for `until`.
fn once(tell: Sender<()>, until: Receiver<()>) -> impl FnMut() {
    let mut armed = Some((tell, until));
    move || {
        if let Some((tell, until)) = armed.take() {
            let _ = tell.send(());
            let _ = until.recv_timeout(STEP);
        }
    }
}

#[test]
fn a_notifier_that_marks_after_its_post_was_drained_leaves_no_listener_deaf() {
    let run = RunId::fresh();
    run.create_dir().expect("run dir");
    let averted_before = super::strandings_averted();
    let (ready_tx, ready_rx) = channel();
    let (primed_tx, primed_rx) = channel::<()>();
    let (in_drain_tx, in_drain_rx) = channel();
    let (posted_tx, posted_rx) = channel();
    let (sleeping_tx, sleeping_rx) = channel();
    let (mark_tx, mark_rx) = channel();
    let (go_tx, go_rx) = channel::<u32>();
    let (done_tx, done_rx) = channel::<u32>();
    let (batch_tx, batch_rx) = channel::<Vec<usize>>();
    let (finish_tx, finish_rx) = channel::<()>();
    let (quiet_tx, quiet_rx) = channel();

    let listener_run = run.clone();
    let listener = std::thread::spawn(move || -> Result<(), ServiceError> {
        let node = services::node::<IpcFutex>(&listener_run, Role::Tool("listener"))?;
        let listener = services::planner_wake(&node)?.listener()?;
        let _ = ready_tx.send(());
        let _ = primed_rx.recv_timeout(STEP);
        // The drain after the primed wake-up waits for the notifier's post of id 2.
        seam::set(&seam::BEFORE_EMPTY, once(in_drain_tx, posted_rx));
        seam::set(&seam::BEFORE_SLEEP, move || {
            let _ = sleeping_tx.send(());
        });
        // Until id 3 is seen (a wait may also return with nothing: a spurious wake-up).
        for _ in 0..16 {
            let mut ids = Vec::new();
            listener
                .blocking_wait(|e| ids.push(e.id.as_value()))
                .map_err(|e| services::port_err("test wake")(&e))?;
            let last = ids.contains(&3);
            let _ = batch_tx.send(ids);
            if last {
                break;
            }
        }
        // With nothing notified the wait sleeps its time out (the waiter reads the real
        // state, not a byte that happens to say NOTIFIED).
        let started = std::time::Instant::now();
        let seen = listener
            .timed_wait(|_| {}, QUIET)
            .map_err(|e| services::port_err("test wake")(&e))?;
        let _ = quiet_tx.send((seen, started.elapsed()));
        Ok(())
    });
    step(&ready_rx, "the listener's ports");

    let notifier_run = run.clone();
    let notifier = std::thread::spawn(move || -> Result<(), ServiceError> {
        let node = services::node::<IpcFutex>(&notifier_run, Role::Tool("notifier"))?;
        let notifier = services::planner_wake(&node)?.notifier()?;
        let notify = |id: usize| {
            notifier
                .notify_with_custom_event_id(EventId::new(id))
                .map_err(|e| services::port_err("test wake")(&e))
        };
        // Post and mark: the event is NOTIFIED with one post pending.
        notify(1)?;
        let _ = primed_tx.send(());
        // Id 2's post lands while the listener drains; its mark waits until it sleeps.
        let _ = go_rx.recv_timeout(STEP);
        seam::set(&seam::AFTER_POST, once(posted_tx, mark_rx));
        notify(2)?;
        let _ = done_tx.send(2);
        // The mark now stands: iceoryx2 skips this post.
        let _ = go_rx.recv_timeout(STEP);
        notify(3)?;
        let _ = done_tx.send(3);
        let _ = finish_rx.recv_timeout(STEP);
        Ok(())
    });

    step(&in_drain_rx, "the listener's drain");
    let _ = go_tx.send(2);
    let first = step(&batch_rx, "the first wake-up");
    assert_eq!(first, vec![1, 2], "one drain takes the primed id and id 2");
    step(&sleeping_rx, "the listener's next sleep");
    let _ = mark_tx.send(());
    assert_eq!(step(&done_rx, "id 2's notify"), 2);
    let _ = go_tx.send(3);
    assert_eq!(step(&done_rx, "id 3's notify"), 3);
    let mut seen = Vec::new();
    while !seen.contains(&3) {
        match batch_rx.recv_timeout(STEP) {
            Ok(ids) => seen.extend(ids),
            Err(_) => panic!("the listener never woke for id 3: stranded (seen {seen:?})"),
        }
    }
    assert!(
        super::strandings_averted() > averted_before,
        "the wait that returned on the mark was not counted"
    );
    let (quiet_seen, quiet_took) = step(&quiet_rx, "the quiet wait");
    assert_eq!(quiet_seen, 0);
    assert!(
        quiet_took >= QUIET,
        "a wait with nothing notified took {quiet_took:?}"
    );
    let _ = finish_tx.send(());
    listener.join().expect("listener").expect("listener ports");
    notifier.join().expect("notifier").expect("notifier ports");
    let _ = run.remove_all();
    assert!(run.leftovers().is_empty());
}
