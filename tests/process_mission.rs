//! The planner issue's closed loop with real processes: world (laser), planner (FCE) and
//! five agents cross a room map to the goal.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

#[test]
fn room_mission_reaches_the_goal_without_collisions_and_matches_the_simulator() {
    let sb = Sandbox::new("mission");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/room-mission.toml");
    let out = sb.run(
        &["run", scenario, "--format", "json"],
        Duration::from_secs(300),
    );
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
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
