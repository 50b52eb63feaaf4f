//! The planner issue's closed loop with real processes: world (laser), planner (FCE) and
//! five agents cross a room map to the goal.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

#[test]
fn room_mission_reaches_the_goal_without_collisions_and_matches_the_simulator() {
    let sb = Sandbox::new("mission");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/room-mission.toml");
    let s = support::success_json(sb.run(
        &["run", scenario, "--format", "json"],
        Duration::from_secs(300),
    ));
    let m = &s["mission"];
    assert_eq!(m["goal_reached"], true, "{m}");
    assert_eq!(m["collisions"], 0, "{m}");
    assert!(m["min_clearance_m"].as_f64().expect("clearance") > 0.0);
    assert!(m["path_length_m"].as_f64().expect("length") > 5.0, "{m}");
    assert_clean(&sb, &s);
    // The planner in the loop is as deterministic as the rest: same run in one process.
    let sim = json(&sb.run(
        &["sim", scenario, "--format", "json"],
        Duration::from_secs(300),
    ));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
    assert_eq!(sim["mission"], s["mission"]);
}

/// room-mission with a fault on the planner appended; the map path made absolute, as the
/// variant lives in the sandbox.
fn mission_variant(sb: &Sandbox, name: &str, fault: &str) -> std::path::PathBuf {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let text = std::fs::read_to_string(format!("{root}/deploy/scenarios/room-mission.toml"))
        .expect("read")
        .replace(
            "\"../../data/maps/room2.map\"",
            &format!("\"{root}/data/maps/room2.map\""),
        );
    let path = sb.files.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{text}\n[[faults]]\nat_s = 5.0\n{fault}\n")).expect("write");
    path
}

#[test]
fn a_planner_killed_mid_run_leaves_the_flock_on_its_last_reference() {
    let sb = Sandbox::new("pkill");
    let file = mission_variant(&sb, "pkill", "kind = \"kill\"\ntarget = \"planner\"");
    let path = file.to_str().expect("path");
    let s =
        support::success_json(sb.run(&["run", path, "--format", "json"], Duration::from_secs(300)));
    let p = &s["planner_faults"];
    assert_eq!(p[0]["cause"], "died", "{p}");
    assert_eq!(p[0]["tick"], 5000);
    assert_eq!(p.as_array().expect("events").len(), 1);
    // The flock flew on to the last waypoint and holds formation there, short of the goal.
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["mission"]["goal_reached"], false);
    assert_eq!(s["mission"]["collisions"], 0);
    let end = s["formation_error_final"].as_f64().expect("error");
    assert!(end < 1e-3, "{end}");
    let v = s["velocity_disagreement_final"].as_f64().expect("v");
    assert!(v < 1e-3, "the flock moves as one: {v}");
    assert_clean(&sb, &s);
    let sim = json(&sb.run(&["sim", path, "--format", "json"], Duration::from_secs(300)));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
}

#[test]
fn a_restarted_planner_picks_up_where_the_flock_is_and_reaches_the_goal() {
    let sb = Sandbox::new("prestart");
    let file = mission_variant(
        &sb,
        "prestart",
        "kind = \"restart\"\ntarget = \"planner\"\nduration_s = 1.0",
    );
    let path = file.to_str().expect("path");
    let s =
        support::success_json(sb.run(&["run", path, "--format", "json"], Duration::from_secs(300)));
    assert_eq!(
        support::causes(&s["planner_faults"]),
        ["restarted", "rejoined"]
    );
    assert_eq!(s["planner_faults"][1]["tick"], 6000);
    assert_eq!(s["mission"]["goal_reached"], true, "{}", s["mission"]);
    assert_eq!(s["mission"]["collisions"], 0);
    assert_clean(&sb, &s);
    let sim = json(&sb.run(&["sim", path, "--format", "json"], Duration::from_secs(300)));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
}
