//! Scripted faults with real processes: agent 5 of the paper scenario dies by SIGKILL at
//! t = 8 s; the world removes it, its neighbours drop the edge, the other four keep their
//! formation, and the run is still bit-identical to the in-process simulator.

mod support;

use std::time::Duration;
use support::{Sandbox, assert_clean, json};

#[test]
fn agent_5_killed_at_8_s_leaves_four_in_formation() {
    let sb = Sandbox::new("kill5");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-kill5.toml");
    let out = sb.run(
        &["run", scenario, "--format", "json"],
        Duration::from_secs(180),
    );
    assert!(
        out.status.success(),
        "stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = json(&out);
    assert_eq!(s["outcome"], "completed");
    let at20 = s["formation_error_at"]["20"]
        .as_f64()
        .expect("error at 20 s");
    assert!(at20 < 1e-3, "survivors' formation error at 20 s: {at20}");
    let f = &s["faults"][0];
    assert_eq!(f["agent_id"], 5);
    assert_eq!(f["tick"], 8000);
    assert_eq!(f["connected"], true);
    assert!((f["lambda2"].as_f64().expect("lambda2") - 0.586).abs() < 1e-3);
    assert_eq!(f["survivors"], serde_json::json!([1, 2, 3, 4]));
    assert_clean(&sb, &s);
    let sim = json(&sb.run(
        &["sim", scenario, "--format", "json"],
        Duration::from_secs(60),
    ));
    assert_eq!(sim["final_state_hash"], s["final_state_hash"]);
}
