//! Issue 12: the planner commands worked only from the repository's root.
//!
//! `plan-bench` read `data/maps` relative to the working directory, so anywhere else it failed,
//! and printed the cause twice with no hint: `data/maps/room1.map: cannot read: No such file or
//! directory (os error 2): No such file or directory (os error 2)`. `fce-log --format json`
//! printed the text table and `plan --format text` printed JSON. Each test here runs the binary
//! in an empty directory outside the repository.

mod support;

use std::path::Path;
use std::time::Duration;
use support::Sandbox;

const LONG: Duration = Duration::from_secs(240);

fn run_in(sb: &Sandbox, args: &[&str]) -> std::process::Output {
    let child = sb
        .command(args)
        .current_dir(&sb.files)
        .spawn()
        .expect("spawn vtolflock");
    support::wait_with_timeout(child, LONG)
}

fn stdout(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}; stderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every key of a JSON value, at any depth.
fn keys(v: &serde_json::Value, out: &mut std::collections::BTreeSet<String>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                out.insert(k.clone());
                keys(v, out);
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|v| keys(v, out)),
        _ => {}
    }
}

#[test]
fn plan_bench_prints_both_tables_and_writes_its_files_from_an_empty_directory() {
    let sb = Sandbox::new("pbench");
    let text = stdout(&run_in(&sb, &["plan-bench", "--seeds", "1"]));
    for room in ["### room1", "### room2"] {
        assert!(text.contains(room), "{text}");
    }
    assert!(text.contains("| fce | 1/1 |"), "{text}");
    for f in ["room1.png", "room2.png", "plan-bench.json"] {
        let p = sb.files.join("plan-bench-out").join(f);
        assert!(
            std::fs::metadata(&p).is_ok_and(|m| m.len() > 0),
            "{}",
            p.display()
        );
    }
}

#[test]
fn plan_bench_json_is_one_document_with_every_field_documented() {
    let sb = Sandbox::new("pbjson");
    let out = run_in(
        &sb,
        &[
            "plan-bench",
            "--seeds",
            "1",
            "--out",
            "o",
            "--format",
            "json",
        ],
    );
    let doc: serde_json::Value = serde_json::from_str(&stdout(&out)).expect("one JSON document");
    let rooms = doc["rooms"].as_array().expect("rooms");
    assert_eq!(rooms.len(), 2);
    assert_eq!(rooms[0]["map"], "<embedded data/maps/room1.map>");
    let fce = &rooms[1]["summary"][0];
    assert_eq!(fce["planner"], "fce");
    assert_eq!(fce["solved"], 1);
    assert!(rooms[0]["runs"][0].get("collisions").is_none(), "renamed");
    // docs/planners.md describes every key that the document has.
    let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/planners.md"))
        .expect("docs/planners.md");
    let mut all = std::collections::BTreeSet::new();
    keys(&doc, &mut all);
    let missing: Vec<_> = all
        .iter()
        .filter(|k| !docs.contains(&format!("`{k}`")))
        .collect();
    assert!(
        missing.is_empty(),
        "undocumented plan-bench.json fields: {missing:?}"
    );
}

#[test]
fn a_missing_maps_directory_names_the_file_once_and_gives_a_hint() {
    let sb = Sandbox::new("pbmiss");
    let out = run_in(&sb, &["plan-bench", "--maps", "no-such-dir"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-dir/room1.map: cannot read"), "{err}");
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
    assert!(
        err.contains("without --maps the rooms built into the binary"),
        "{err}"
    );
    assert!(err.contains("current directory"), "{err}");
}

#[test]
fn fce_log_runs_the_built_in_logs_and_honours_json() {
    let sb = Sandbox::new("fcelog");
    let text = stdout(&run_in(&sb, &["fce-log"]));
    assert!(
        text.contains("csail-corrected.log.gz: 406 scans of 361 beams"),
        "{text}"
    );
    assert!(
        text.contains("intel-corrected.log.gz: 910 scans of 180 beams"),
        "{text}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&stdout(&run_in(&sb, &["fce-log", "--format", "json"])))
            .expect("JSON");
    let logs = json.as_array().expect("array");
    assert_eq!(logs.len(), 2);
    assert_eq!(logs[0]["centrings"][0]["centring"], "uncentred");
    assert!(sb.files.join("csail-corrected.fce.png").exists());
}

#[test]
fn plan_text_is_a_table_and_json_is_rows() {
    let sb = Sandbox::new("plan");
    let args = [
        "plan",
        "--set",
        "arena2",
        "--sample",
        "4",
        "--planner",
        "fce",
    ];
    let text = stdout(&run_in(&sb, &args));
    assert!(text.contains("| fce | 4/4 |"), "{text}");
    assert!(serde_json::from_str::<serde_json::Value>(&text).is_err());
    let mut json_args = args.to_vec();
    json_args.extend(["--format", "json"]);
    let rows: serde_json::Value =
        serde_json::from_str(&stdout(&run_in(&sb, &json_args))).expect("rows");
    assert_eq!(rows.as_array().expect("array").len(), 4);
    assert_eq!(rows[0]["success"], true);
}

#[test]
fn a_scenario_map_is_read_relative_to_the_scenario_file() {
    let sb = Sandbox::new("scenrel");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    // files/s/mission.toml names ../m/room.map; the command runs in files/elsewhere.
    for d in ["s", "m", "elsewhere"] {
        std::fs::create_dir_all(sb.files.join(d)).expect("dir");
    }
    std::fs::copy(
        root.join("data/maps/room2.map"),
        sb.files.join("m/room.map"),
    )
    .expect("copy map");
    let text = std::fs::read_to_string(root.join("deploy/scenarios/room-mission.toml"))
        .expect("scenario")
        .replace("\"../../data/maps/room2.map\"", "\"../m/room.map\"");
    std::fs::write(sb.files.join("s/mission.toml"), text).expect("write");
    let child = sb
        .command(&[
            "sim",
            "../s/mission.toml",
            "--duration-s",
            "1",
            "--format",
            "json",
        ])
        .current_dir(sb.files.join("elsewhere"))
        .spawn()
        .expect("spawn");
    let s = support::success_json(support::wait_with_timeout(child, LONG));
    assert_eq!(s["outcome"], "completed", "{s}");
}

#[test]
fn every_shipped_scenario_checks_from_another_directory() {
    let sb = Sandbox::new("scenall");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("scenarios") {
        let path = e.expect("entry").path();
        if path.extension().is_some_and(|x| x == "toml") {
            let p = path.to_str().expect("utf-8 path");
            stdout(&run_in(&sb, &["scenario", "check", p]));
            n += 1;
        }
    }
    assert!(n >= 2, "{n} scenarios");
}
