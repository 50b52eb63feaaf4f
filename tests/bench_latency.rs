//! `vtolflock bench latency` as a real process, small: every row of the table is there, every
//! figure finite and ordered, and the baselines' peers and namespaces are gone afterwards.
//! No timing assertions: the figures depend on the machine.

mod support;

use std::time::Duration;
use support::{DescendantWatch, Sandbox, json};

fn assert_stats(what: &str, s: &serde_json::Value) {
    let get = |k: &str| {
        s[k].as_f64()
            .unwrap_or_else(|| panic!("{what}: {k} missing in {s}"))
    };
    for k in ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"] {
        assert!(get(k).is_finite() && get(k) > 0.0, "{what}: {k} in {s}");
    }
    assert!(s["count"].as_u64().unwrap_or(0) > 0, "{what}: {s}");
    assert!(
        get("p50_us") <= get("p90_us")
            && get("p90_us") <= get("p99_us")
            && get("p99_us") <= get("p999_us")
            && get("p999_us") <= get("max_us"),
        "{what}: percentiles out of order: {s}"
    );
}

#[test]
fn bench_latency_reports_every_row_and_leaves_nothing() {
    // Orphans of the benches' processes (a peer's or an agent's child left behind) are
    // reparented here instead of to init, so the check at the end finds them however briefly
    // their parent lived. This binary has this one test, so every child is the benches'.
    // SAFETY: prctl with PR_SET_CHILD_SUBREAPER only sets a flag of this process.
    assert_eq!(unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1) }, 0);
    let sb = Sandbox::new("benchlat");
    let out_json = sb.files.join("latency.json");
    let child = sb
        .command(&[
            "bench",
            "latency",
            "--agents",
            "1,5",
            "--ticks",
            "300",
            "--samples",
            "300",
            "--warmup",
            "30",
            "--format",
            "json",
            "--json",
            out_json.to_str().expect("utf8 path"),
        ])
        .spawn()
        .expect("spawn");
    let pid = child.id();
    let watch = DescendantWatch::start(pid);
    let out = support::wait_with_timeout(child, Duration::from_secs(120));
    let mut started = watch.finish();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "stderr:\n{stderr}");
    let doc = json(&out);
    // The file holds the same document as stdout.
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&out_json).expect("--json file")).expect("JSON");
    assert_eq!(file, doc);

    let framework = doc["framework"].as_array().expect("framework rows");
    assert_eq!(framework.len(), 4, "{doc}");
    let runs = [
        (1u64, "blocking", 0),
        (1, "spinning", 50),
        (5, "blocking", 0),
        (5, "spinning", 50),
    ];
    for (row, (n, wait, spin)) in framework.iter().zip(runs) {
        assert_eq!(row["agents"], n);
        assert_eq!(row["wait"], wait, "{row}");
        assert_eq!(row["spin_us"], spin, "{row}");
        for hop in ["sense", "command", "tick"] {
            assert_stats(&format!("N={n} {hop}"), &row["hops"][hop]);
        }
        if n == 1 {
            assert!(row["hops"]["neighbour"].is_null(), "{row}");
        } else {
            assert_stats(&format!("N={n} neighbour"), &row["hops"]["neighbour"]);
        }
    }

    let baselines = doc["baselines"].as_array().expect("baseline rows");
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let placements: &[&str] = if cpus > 1 {
        &["unpinned", "same-cpu", "across-cpus"]
    } else {
        &["unpinned", "same-cpu"]
    };
    for transport in ["iceoryx2-event", "iceoryx2-poll", "unix-datagram"] {
        for placement in placements {
            let row = baselines
                .iter()
                .find(|b| b["transport"] == *transport && b["placement"] == *placement)
                .unwrap_or_else(|| panic!("no {transport} {placement} row in {doc}"));
            let what = format!("{transport} {placement}");
            assert_stats(&what, &row["one_way"]);
            assert_stats(&what, &row["rtt_half"]);
            // Two one-way samples per recorded round trip.
            assert_eq!(row["one_way"]["count"], 600, "{what}");
            let ratio = row["neighbour_ratio"]["5"].as_f64().expect("ratio to N=5");
            assert!(ratio.is_finite() && ratio > 0.0, "{what}: {ratio}");
            // Like with like: the N = 5 run that waits as this baseline does.
            let wait = if transport == "iceoryx2-poll" {
                "spinning"
            } else {
                "blocking"
            };
            assert_eq!(row["wait"], wait, "{what}");
            let same = framework
                .iter()
                .find(|f| f["agents"] == 5 && f["wait"] == wait)
                .expect("N = 5 run");
            let want = same["hops"]["neighbour"]["p50_us"].as_f64().expect("p50")
                / row["one_way"]["p50_us"].as_f64().expect("p50");
            assert!(
                (ratio - want).abs() <= 1e-9 * want,
                "{what}: {ratio} vs {want}"
            );
            assert_eq!(row["cpus"].is_null(), *placement == "unpinned", "{what}");
        }
    }
    assert_eq!(baselines.len(), 3 * placements.len());

    // Text mode prints the same rows as one markdown table.
    let text_child = sb
        .command(&[
            "bench",
            "latency",
            "--agents",
            "5",
            "--ticks",
            "200",
            "--samples",
            "50",
            "--warmup",
            "5",
        ])
        .spawn()
        .expect("spawn");
    let text_pid = text_child.id();
    let watch = DescendantWatch::start(text_pid);
    let text = support::wait_with_timeout(text_child, Duration::from_secs(120));
    started.extend(watch.finish());
    assert!(
        text.status.success(),
        "{}",
        String::from_utf8_lossy(&text.stderr)
    );
    let table = String::from_utf8_lossy(&text.stdout).to_string();
    let rows = table.lines().filter(|l| l.starts_with("| ")).count();
    // Header, 4 hops for each of the two waits, the baselines; every row names its wait.
    assert_eq!(rows, 1 + 2 * 4 + 3 * placements.len(), "{table}");
    assert!(
        table.contains("| framework N=5 | blocking | neighbour")
            && table.contains("| framework N=5 | spin 50 µs, then block | neighbour")
            && table.contains("| iceoryx2 publish, busy-poll | busy-poll (yield) | one-way"),
        "{table}"
    );
    // Not a terminal: no progress bar.
    assert!(!String::from_utf8_lossy(&text.stderr).contains('\r'));

    // Nothing left: no namespace, no shm file of either run, no peer or role process. The
    // processes were recorded while the benches ran: the benches have been reaped by now, so
    // whatever they left would have been reparented and is no child of theirs any more.
    sb.assert_empty();
    for p in [pid, text_pid] {
        let left = shm_files_of(p);
        assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    }
    // Both benches start worlds, agents and ping-pong peers.
    assert!(started.len() >= 2 * 4, "seen: {started:?}");
    support::assert_gone(&started);
    support::assert_no_orphans();
}

/// `/dev/shm` files of the runs launched by process `pid` (run ids are `p<pid>t<hex>`).
fn shm_files_of(pid: u32) -> Vec<String> {
    let prefix = format!("vtf_p{pid}t");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}
